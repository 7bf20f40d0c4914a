"""Guards of the stiffness models' reported stddevs: a 10 % error in one must fail here.

The three-segment (K1, K2, K3, T1, T2) and cubic (k1, k3) fits to mid-line points along the
torsion angle, with noise of a known covariance added to a known curve: the white noise of the
bins' means, and errors correlated along the angle (AR(1), 0.5 from bin to bin), as a smooth
misfit leaves them. The truth of a stddev is that of the fit linearized at the true curve,
``P S P^T`` (``P`` the pseudo-inverse of the Jacobian, ``S`` the noise's covariance; mapped to T1
and T2 by the delta method), exact and without Monte Carlo noise; the reported variance, averaged
over the runs, must be within 0.12 of it (relative) with white noise: measured 0.99-1.04, at
least 5 of its standard errors inside. A stddev 10 % off puts the ratio at 0.80-0.84 or 1.20-1.26,
at least 0.04 outside, which the standard error (asserted below 0.015; 0.011-0.013 over 400 runs)
makes a chance below 0.3 % per parameter. With correlated
errors the models take the residuals' lag-1 correlation along the angle as a variance inflation
(``(1 + rho) / (1 - rho)``), an approximation there (ratios 0.90-1.03 measured): held within 0.2.
"""

import numpy as np

from sysid.stiffness_models import _ts_basis, fit_cubic, fit_three_segment, three_segment_torque

K1, K2, K3, T1, T2 = 1.3e4, 1.8e4, 2.5e4, 7.0, 25.0
B1 = T1 / K1
B2 = B1 + (T2 - T1) / K2
U = np.linspace(-1.6 * B2, 1.6 * B2, 120)  # 120 mid-line points, the analysis's default bins
K1C, K3C = 1.5e4, 4e7
RUNS = 400
SIGMA = 0.3  # N m
#: white noise: the reported variance within this of the truth (relative); a 10 % error in a
#: stddev moves the ratio by 1.1^2 - 1 = 0.21 or 1 - 1 / 1.1^2 = 0.17 of itself
WHITE_BOUND = 0.12
CORRELATED_BOUND = 0.2


def _noise_cov(rho: float) -> np.ndarray:
    i = np.arange(len(U))
    return SIGMA**2 * rho ** np.abs(np.subtract.outer(i, i))


def _draw(rng, rho: float) -> np.ndarray:
    e = np.empty(len(U))
    e[0] = rng.standard_normal() * SIGMA
    for k in range(1, len(U)):
        e[k] = rho * e[k - 1] + np.sqrt(1.0 - rho**2) * SIGMA * rng.standard_normal()
    return e


def _three_segment_truth(S: np.ndarray) -> np.ndarray:
    a, s = np.abs(U), np.sign(U)
    J = np.column_stack([_ts_basis(a, B1, B2), (K1 - K2) * (a > B1), (K2 - K3) * (a > B2)])
    P = np.linalg.pinv(J)
    C = P @ (S * np.outer(s, s)) @ P.T  # the folded points' noise is sign(u) times it
    G = np.array([[1, 0, 0, 0, 0], [0, 1, 0, 0, 0], [0, 0, 1, 0, 0], [B1, 0, 0, K1, 0], [B1, B2 - B1, 0, K1 - K2, K2]])
    return np.diag(G @ C @ G.T)


def _cubic_truth(S: np.ndarray) -> np.ndarray:
    P = np.linalg.pinv(np.column_stack([U, U**3]))
    return np.diag(P @ S @ P.T)


def _ratios(rho: float, seed: int, runs: int = RUNS):
    """Reported variance over the true one, averaged over the runs, and its standard error, for
    (K1, K2, K3, T1, T2, k1, k3)."""
    rng = np.random.default_rng(seed)
    S = _noise_cov(rho)
    truth = np.concatenate([_three_segment_truth(S), _cubic_truth(S)])
    y_ts = three_segment_torque(U, K1, K2, K3, T1, T2)
    y_c = K1C * U + K3C * U**3
    rep = []
    for _ in range(runs):
        m = fit_three_segment(U, y_ts + _draw(rng, rho))
        c = fit_cubic(U, y_c + _draw(rng, rho))
        rep.append([m.stddev[n] ** 2 for n in ("K1", "K2", "K3", "T1", "T2")] + [c.stddev["k1"] ** 2, c.stddev["k3"] ** 2])
    r = np.array(rep) / truth
    return r.mean(axis=0), r.std(axis=0, ddof=1) / np.sqrt(runs)


def test_reported_stddevs_of_the_stiffness_models_are_the_noise_s():
    ratio, se = _ratios(0.0, seed=1)
    assert np.all(se < 0.015), se
    assert np.all(np.abs(ratio - 1.0) < WHITE_BOUND), ratio


def test_errors_correlated_along_the_angle_inflate_the_stddevs():
    """Sorted by |u| (as the folded three-segment fit sorted them before) the two sides' points
    interleave and the correlation vanishes: the ratios were 0.39-0.45."""
    ratio, se = _ratios(0.5, seed=2, runs=200)
    assert np.all(se < 0.04), se
    assert np.all(np.abs(ratio - 1.0) < CORRELATED_BOUND), ratio
