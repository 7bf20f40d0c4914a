"""Nonparametric FRF estimators against known systems.

Truth: the zero-order-hold discretization of the two-mass state space
(:func:`sysid.model.state_space`), evaluated on the unit circle with
:func:`sysid.model.ss_frf`. Periodic steady state is synthesized exactly in the
frequency domain; transients by time-domain filtering from rest. Tolerances
come from the noise: a complex Gaussian error over an estimated variance with
``d`` degrees of freedom gives ``|e|^2 / var ~ F(2, 2d)``, and the whitened
error over the estimated covariance across ``p`` outputs has mean
``p d / (d - p)`` (complex Hotelling).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import stats
from scipy.signal import cont2discrete, lfilter, ss2tf

from sysid.errors import InputError
from sysid.model import PAPER_TABLE1, state_space, ss_frf
from sysid.nonperiodic import frf_h1, frf_lpm
from sysid.periodic import detect_transient_periods, frf_periodic

FS = 1000.0
SD = np.array([2e-6, 2e-6, 2e-4])  # white sensor noise per output (theta_m, theta_l, tau_s)
SD_COMMON = np.array([3e-6, -2e-6, 4e-4])  # gains of a noise common to all outputs


def plant(fs=FS, p=PAPER_TABLE1):
    A, B, C, D = state_space(p)
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B[:, :1], C, D[:, :1]), 1.0 / fs, "zoh")
    return Ad, Bd, Cd, Dd


def truth(f, fs=FS, p=PAPER_TABLE1):
    Ad, Bd, Cd, Dd = plant(fs, p)
    return ss_frf(Ad, Bd, Cd, Dd, np.exp(2j * np.pi * np.asarray(f) / fs))[:, :, 0]


def multisine(n, lines, rng, amp=0.05):
    U = np.zeros(n // 2 + 1, complex)
    U[lines] = amp * n / 2 * np.exp(2j * np.pi * rng.random(len(lines)))
    return np.fft.irfft(U, n)


def steady_state(u_period, fs=FS):
    """Exact periodic response of the discrete plant to one period of u (zero mean)."""
    n = len(u_period)
    U = np.fft.rfft(u_period)
    G = np.zeros((len(U), 3), complex)
    G[1:] = truth(np.arange(1, len(U)) * fs / n, fs)
    return np.fft.irfft(G * U[:, None], n, axis=0)


def from_rest(u, fs=FS):
    Ad, Bd, Cd, Dd = plant(fs)
    cols = []
    for i in range(3):
        b, a = ss2tf(Ad, Bd, Cd[i : i + 1], Dd[i : i + 1])
        cols.append(lfilter(b[0], a, u))
    return np.column_stack(cols)


def noise(rng, n, scale=1.0):
    """White sensor noise plus a coloured noise common to all outputs (correlated errors)."""
    common = lfilter([1.0], [1.0, -0.6], rng.standard_normal(n))
    return scale * (SD * rng.standard_normal((n, 3)) + np.outer(common, SD_COMMON))


def random_odd_lines(n, kmax, rng, group=4):
    odd = np.arange(1, kmax, 2)
    keep = np.ones(len(odd), bool)
    for g in range(0, len(odd), group):
        keep[g + rng.integers(min(group, len(odd) - g))] = False
    return odd[keep]


def f_fraction_ok(z, d, q=0.95):
    """Fraction of lines with z below the F(2, 2d) quantile, and its tolerance."""
    thr = stats.f.ppf(q, 2, 2 * d)
    frac = np.mean(z < thr, axis=0)
    tol = 4 * np.sqrt(q * (1 - q) / z.shape[0])
    return frac, tol


# ---------------------------------------------------------------- periodic


def test_periodic_estimate_matches_truth_within_reported_noise():
    rng = np.random.default_rng(1)
    n, P = 512, 8
    lines = random_odd_lines(n, 200, rng)
    u1 = multisine(n, lines, rng)
    u = np.tile(u1, P)
    y = np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P)
    fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
    # noise from the 4 (P - 1) nearest free bins of the record DFT, less the 3 leakage parameters
    assert fr.method == "periodic" and fr.dof == 4 * (P - 1) - 3
    assert fr.outputs == ("theta_m", "theta_l", "tau_s")
    np.testing.assert_allclose(fr.f, lines * FS / n)
    E = fr.G - truth(fr.f)
    z = np.abs(E) ** 2 / fr.noise_var
    frac, tol = f_fraction_ok(z, fr.dof)
    assert np.all(np.abs(frac - 0.95) < tol), frac
    # full covariance: whitened errors (Hotelling) have mean p d / (d - p)
    t2 = np.real(np.einsum("ki,kij,kj->k", E.conj(), np.linalg.inv(fr.cov), E))
    d, p = fr.dof, 3
    mean_t2 = p * d / (d - p)
    var_t2 = stats.f.var(2 * p, 2 * (d - p + 1)) * (p * d / (d - p + 1)) ** 2
    assert abs(t2.mean() - mean_t2) < 4 * np.sqrt(var_t2 / len(t2)), (t2.mean(), mean_t2)
    # the common noise makes the errors of theta_m and theta_l strongly correlated
    rho = fr.cov[:, 0, 1] / np.sqrt(fr.cov[:, 0, 0] * fr.cov[:, 1, 1]).real
    assert np.median(np.abs(rho)) > 0.5


def test_periodic_covariance_matches_monte_carlo():
    """Reported cov of the averaged G (divided by P) against the spread over 300 runs, noisy input too."""
    rng = np.random.default_rng(2)
    n, P, runs = 128, 6, 300
    lines = np.arange(3, 50, 2)
    u1 = multisine(n, lines, rng)
    y1 = steady_state(u1)
    Gs, covs = [], []
    for _ in range(runs):
        u = np.tile(u1, P) + 2e-3 * rng.standard_normal(n * P)  # errors-in-variables
        y = np.tile(y1, (P, 1)) + noise(rng, n * P)
        fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
        Gs.append(fr.G)
        covs.append(fr.cov)
    Gs = np.array(Gs)
    D = Gs - Gs.mean(axis=0)
    mc = np.einsum("rki,rkj->kij", D, D.conj()) / (runs - 1)
    rep = np.mean(covs, axis=0)
    ratio = np.real(np.einsum("kii->ki", rep)) / np.real(np.einsum("kii->ki", mc))
    # per line the MC variance has 2(runs-1) real dof: relative std ~ 0.058, the mean over 24 lines ~ 0.012
    assert np.all(np.abs(ratio.mean(axis=0) - 1) < 0.06), ratio.mean(axis=0)
    assert np.all(np.abs(np.log(ratio)) < 0.3)
    rc = rep[:, 0, 1] / np.sqrt(rep[:, 0, 0] * rep[:, 1, 1])
    mcc = mc[:, 0, 1] / np.sqrt(mc[:, 0, 0] * mc[:, 1, 1])
    assert np.max(np.abs(rc - mcc)) < 0.15
    # the estimate is unbiased despite the input noise (EIV): mean error well inside the MC std/sqrt(runs)
    bias = np.abs(Gs.mean(axis=0) - truth(lines * FS / n)) / np.sqrt(np.real(np.einsum("kii->ki", mc)) / runs)
    assert np.mean(bias**2) < 1.5


def test_transient_periods_detected_and_dropped():
    rng = np.random.default_rng(3)
    n, P = 1000, 8
    lines = np.arange(3, 300, 2)
    u1 = multisine(n, lines, rng)
    u = np.tile(u1, P)
    y = from_rest(u) + noise(rng, n * P)
    fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines)
    dropped = fr.meta["periods_dropped"][0]
    # the slowest mode decays by exp(-3.1) per 1 s period: from ~1e-3 rad to below the 2e-6 noise in 2-3 periods
    assert 2 <= dropped <= 3
    assert fr.meta["periods_used"] == [P - dropped]
    z = np.abs(fr.G - truth(fr.f)) ** 2 / fr.noise_var
    frac, tol = f_fraction_ok(z, fr.dof)
    assert np.all(frac > 0.95 - tol), frac
    # the local polynomial over the free bins absorbs a transient too (robust periodic LPM): keeping
    # the transient periods still gives estimates within their noise
    kept = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
    zk = np.abs(kept.G - truth(kept.f)) ** 2 / kept.noise_var
    frac_k, tol_k = f_fraction_ok(zk, kept.dof)
    assert np.all(frac_k > 0.95 - tol_k), frac_k


def test_steady_state_data_drops_no_period():
    drops = []
    for seed in range(6):
        rng = np.random.default_rng(100 + seed)
        n, P = 256, 6
        lines = np.arange(3, 100, 2)
        u1 = multisine(n, lines, rng)
        y = np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P)
        Z = np.fft.rfft(np.column_stack([np.tile(u1, P)[:, None], y]).reshape(P, n, 4), axis=1)[:, lines]
        drops.append(detect_transient_periods(Z)[0])
    assert drops == [0] * 6


def test_non_integer_number_of_periods_uses_whole_periods_only():
    rng = np.random.default_rng(4)
    n, P = 256, 5
    lines = np.arange(5, 100, 4)
    u1 = multisine(n, lines, rng)
    y1 = steady_state(u1)
    u = np.tile(u1, P + 1)[: int((P + 0.37) * n)]
    y = np.tile(y1, (P + 1, 1))[: len(u)] + noise(rng, len(u))
    fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
    assert fr.meta["periods_used"] == [P]
    ref = frf_periodic(u[: P * n], y[: P * n], fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
    np.testing.assert_array_equal(fr.G, ref.G)


def test_excited_lines_found_without_being_told():
    rng = np.random.default_rng(5)
    n, P = 256, 4
    lines = random_odd_lines(n, 100, rng)
    u1 = multisine(n, lines, rng)
    y = np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P)
    fr = frf_periodic(np.tile(u1, P), y, fs=FS, samples_per_period=n, transient_periods=0)
    assert fr.meta["lines"] == [int(k) for k in lines]


def test_leakage_map_gives_the_estimate_of_any_plant_driven_by_a_non_periodic_signal():
    """:func:`sysid.leakage.leakage_map` against the estimator itself and against time-domain
    filtering. x is a cogging-like signal of a drifting angle (not periodic: content in the bins
    between the lines). With P = 1 the map's sum is the estimator's FRF to x (the same algebra).
    Through a discrete plant (a pole and a resonance with 5 % damping, scipy's lfilter from rest,
    the first periods dropped) the estimator's FRF to the plant's output is the map evaluated at
    the plant on the record's bins; P at the line times the FRF to x, which takes P as flat over
    each line's bins, is wrong by hundreds of times more. What the map leaves out is the plant's
    memory of x before the record (a transient the leakage step does not remove where the plant's
    poles are sharper than the bins: with a pole at 0.99 the map's error is a tenth of the flat
    one's)."""
    from sysid.leakage import leakage_map

    rng = np.random.default_rng(12)
    n_per, P, drop = 500, 10, 4
    lines = np.arange(1, 60, 2)
    u = np.tile(multisine(n_per, lines, rng), P)
    t = np.arange(P * n_per)
    angle = 0.004 * t + 0.3 * np.cumsum(u) / n_per + 0.05 * np.cumsum(rng.standard_normal(len(t))) / 50
    x = np.column_stack([np.sin(8 * angle), np.sign(np.sin(3 * angle))])
    rec = slice(drop * n_per, P * n_per)
    bins, A, N = leakage_map(u[rec], x[rec], n_per, lines)
    assert N == (P - drop) * n_per and bins.shape == A.shape[:2] and np.all(bins[:, 0] == lines * (P - drop))
    plain = frf_periodic(u, x, fs=1.0, samples_per_period=n_per, lines=lines, transient_periods=drop, detrend=False)
    np.testing.assert_allclose(A.sum(axis=1), plain.G, rtol=1e-10, atol=1e-12 * np.abs(plain.G).max())
    # a plant driven by x: a pole and a resonance at 0.05 cycles per sample
    r, th = 0.95, 2 * np.pi * 0.05
    b, a = [0.01], np.convolve([1.0, -0.95], [1.0, -2 * r * np.cos(th), r * r])
    y = lfilter(b, a, x, axis=0)
    est = frf_periodic(u, y, fs=1.0, samples_per_period=n_per, lines=lines, transient_periods=drop, detrend=False)
    z = np.exp(2j * np.pi * bins / N)
    Pz = np.polyval(b, z) * z ** (len(a) - len(b)) / np.polyval(a, z)  # b(z^-1) / a(z^-1) on the bins
    mapped = np.einsum("le,leb->lb", Pz, A)
    flat = Pz[:, :1] * A.sum(axis=1)
    err_map = np.abs(mapped - est.G).max(axis=0)
    err_flat = np.abs(flat - est.G).max(axis=0)
    assert np.all(err_map < 0.01 * err_flat), (err_map, err_flat)
    assert np.all(err_map < 1e-3 * np.abs(est.G).max(axis=0)), err_map
    # outputs differenced before the leakage step: the map's weights per output (the plant's memory
    # of x before the record, which the leakage step sees differently, leaves 1.1e-3, 1.5e-3 here)
    for d in ((2, 1), (2, 2)):
        bins_d, A_d, _ = leakage_map(u[rec], x[rec], n_per, lines, differences=d)
        est_d = frf_periodic(u, y, fs=1.0, samples_per_period=n_per, lines=lines, transient_periods=drop, detrend=False,
                             differences=d)
        assert est_d.meta["differences"][0] == {"tau_m": 0, "theta_m": d[0], "theta_l": d[1]}
        mapped_d = np.stack([np.einsum("le,le->l", Pz, A_d[:, :, j, j]) for j in range(2)], axis=1)
        assert np.all(np.abs(mapped_d - est_d.G).max(axis=0) < 3e-3 * np.abs(est_d.G).max(axis=0))
    # differenced up to a line only (the estimator's extent): the map follows the estimator there
    # and above, and differs from the map differenced everywhere above that line
    from sysid.leakage import local_leakage
    from sysid.longfft import periods_rfft

    up = int(lines[len(lines) // 3])
    for d in ((2, 1), (2, 2)):
        _b, A_u, _ = leakage_map(u[rec], x[rec], n_per, lines, differences=d, upto=up)
        _b, A_all, _ = leakage_map(u[rec], x[rec], n_per, lines, differences=d)
        Pr = P - drop
        Xf = periods_rfft(np.column_stack([u[rec], x[rec]]), n_per)
        Z = local_leakage(Xf, lines * Pr, Pr, 2, [0, *d], Pr * n_per, upto=up * Pr)[0]
        for j in range(2):
            np.testing.assert_allclose(A_u[:, :, j, j].sum(axis=1), Z[:, 1 + j] / Z[:, 0], rtol=1e-9,
                                       atol=1e-12 * np.abs(Z[:, 1 + j] / Z[:, 0]).max())
        above = lines > up
        assert np.array_equal(A_u[~above], A_all[~above]) and not np.allclose(A_u[above], A_all[above])


def _log_multisine(rng, n_per: int, P: int):
    """A 40-line log-spaced multisine of random phases (rms 0.3), ``P`` periods of ``n_per``
    samples, and its lines."""
    lines = np.unique(np.round(np.geomspace(1, 120, 40)).astype(int))
    k = np.arange(n_per)
    u1 = sum(np.cos(2 * np.pi * line * k / n_per + rng.uniform(0, 2 * np.pi)) for line in lines)
    return np.tile(u1 * 0.3 / u1.std(), P), lines


def test_noise_covariance_at_the_lowest_lines_of_a_free_joint():
    """A free joint (the motor angle a double integrator of the torque, the load angle behind a
    resonance, a torque sensor) with white torque noise at the input: the angles' noise and their
    random walk's leakage grow towards DC as 1 / f^4, which the local polynomial over a line's
    free bins did not follow at the lowest lines (noise variance 5.1 times the spread over 60 runs
    at the 5 lowest lines). Differenced twice (chosen by the estimator) the angles' noise is flat:
    the estimator's noise variance over the actual spread of G is 1 at the lowest lines and
    above, within 4 standard errors of a variance from 60 runs (0.23 over the 5 lowest lines)."""
    rng = np.random.default_rng(3)
    n_per, P, drop, runs = 400, 8, 2, 60
    u, lines = _log_multisine(rng, n_per, P)
    r, th = 0.97, 2 * np.pi * 0.06
    res_b, res_a = [1 - 2 * r * np.cos(th) + r * r], [1.0, -2 * r * np.cos(th), r * r]
    G, C = [], []
    for _ in range(runs):
        w = 0.05 * rng.standard_normal(len(u))
        m = lfilter([1e-3], [1.0, -2.0, 1.0], u + w)
        y = np.column_stack([m + 1e-4 * rng.standard_normal(len(u)),
                             lfilter(res_b, res_a, m) + 1e-4 * rng.standard_normal(len(u)),
                             u + w + 0.02 * rng.standard_normal(len(u))])
        fr = frf_periodic(u, y, fs=1.0, samples_per_period=n_per, lines=lines, transient_periods=drop,
                          outputs=["theta_m", "theta_l", "tau_s"])
        G.append(fr.G)
        C.append(fr.cov)
    assert fr.meta["differences"][0] == {"tau_m": 0, "theta_m": 2, "theta_l": 2, "tau_s": 0}
    D = np.array(G) - np.mean(G, axis=0)
    actual = np.einsum("rki,rki->ki", D, D.conj()).real / (runs - 1)
    ratio = np.einsum("kii->ki", np.mean(C, axis=0)).real / actual
    tol = 4.0 / np.sqrt(5 * (runs - 1))
    assert np.all(np.abs(ratio[:5].mean(axis=0) - 1.0) < tol), ratio[:5].mean(axis=0)
    # the median of the other lines' ratios (a median's standard error is 1.25 that of a mean)
    tol_rest = 4.0 * 1.25 / np.sqrt((len(lines) - 5) * (runs - 1))
    assert np.all(np.abs(np.median(ratio[5:], axis=0) - 1.0) < tol_rest), np.median(ratio[5:], axis=0)


def test_differences_stop_where_they_would_tilt_one_signal_against_another():
    """A motor angle that is a double integrator of the torque below a crossover (line 6.4 of the
    period) and flat against it above (as the motor angle against the shaft torque above the
    anti-resonance), both driven by the same torque noise, with small sensor noise. The angle is
    differenced twice for its lowest lines; differenced at every line, the difference tilts it
    against the torque over each line's free bins, takes their correlation down and puts the
    estimated covariance far above the actual one in the direction where only the sensors' noise
    is (largest generalized eigenvalue, median over the lines 15-120: 5.4 in a run of this test).
    The estimator stops differencing near the crossover, and that eigenvalue stays near 1 (1.3):
    with 40 runs the eigenvalues of two shapes that agree scatter by about 2 sqrt(2 / 39) = 0.45."""
    rng = np.random.default_rng(3)
    n_per, P, drop, runs = 400, 8, 2, 40
    u, lines = _log_multisine(rng, n_per, P)
    out = {"extent": ([], []), "everywhere": ([], [])}
    for _ in range(runs):
        tq = u + 0.05 * rng.standard_normal(len(u))
        m = lfilter([1e-3], [1.0, -2.0, 1.0], tq) + 0.1 * tq
        y = np.column_stack([m + 1e-4 * rng.standard_normal(len(u)), tq + 2e-3 * rng.standard_normal(len(u))])
        kw = dict(fs=1.0, samples_per_period=n_per, lines=lines, transient_periods=drop, outputs=["theta_m", "tau_s"])
        fr = frf_periodic(u, y, **kw)
        fa = frf_periodic(u, y, differences=[2, 0], **kw)
        for key, e in (("extent", fr), ("everywhere", fa)):
            out[key][0].append(e.G)
            out[key][1].append(e.cov)
    assert fr.meta["differences"][0] == {"tau_m": 0, "theta_m": 2, "tau_s": 0}
    assert fr.meta["differenced_up_to_hz"][0] * n_per < 20 and fa.meta["differenced_up_to_hz"] == [None]
    top = lines >= 15
    largest = {}
    for key, (G, C) in out.items():
        D = np.array(G) - np.mean(G, axis=0)
        actual = np.einsum("rki,rkj->kij", D, D.conj()) / (runs - 1)
        own = np.mean(C, axis=0)
        geig = [np.max(np.real(np.linalg.eigvals(np.linalg.solve(actual[i], own[i])))) for i in np.flatnonzero(top)]
        largest[key] = float(np.median(geig))
    assert largest["extent"] < 1 + 2 * 0.45 < largest["everywhere"], largest


def test_linear_drift_of_the_angles_is_removed():
    """A constant velocity (ramp in both angles): removed as a ramp, and the local leakage term absorbs it too."""
    rng = np.random.default_rng(6)
    n, P = 256, 6
    lines = np.arange(3, 100, 2)
    u1 = multisine(n, lines, rng)
    y = np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P)
    ramp = 0.2 * np.arange(n * P) / FS  # 0.2 rad/s
    y[:, 0] += ramp
    y[:, 1] += ramp
    fr = frf_periodic(np.tile(u1, P), y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0)
    z = np.abs(fr.G - truth(fr.f)) ** 2 / fr.noise_var
    frac, tol = f_fraction_ok(z, fr.dof)
    assert np.all(np.abs(frac - 0.95) < tol)
    assert fr.meta["drift_removed"] == [["theta_m", "theta_l"]]
    raw = frf_periodic(np.tile(u1, P), y, fs=FS, samples_per_period=n, lines=lines, transient_periods=0, detrend=False)
    zr = np.abs(raw.G - truth(raw.f)) ** 2 / raw.noise_var
    frac_r, tol_r = f_fraction_ok(zr, raw.dof)
    assert np.all(np.abs(frac_r - 0.95) < tol_r)


@settings(max_examples=25, deadline=None)
@given(c=st.floats(1e-3, 1e3), seed=st.integers(0, 2**16))
def test_frf_invariant_to_input_scaling(c, seed):
    rng = np.random.default_rng(seed)
    n, P = 128, 4
    lines = np.arange(3, 40, 2)
    u1 = multisine(n, lines, rng)
    u = np.tile(u1, P) + 1e-3 * rng.standard_normal(n * P)
    y = np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P)
    a = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines)
    # a larger excitation of a linear system scales input, output and noise: same G, same cov
    b = frf_periodic(c * u, c * y, fs=FS, samples_per_period=n, lines=lines)
    np.testing.assert_allclose(b.G, a.G, rtol=1e-9)
    np.testing.assert_allclose(b.cov, a.cov, rtol=1e-9, atol=1e-12 * np.abs(a.cov).max())
    assert b.meta["periods_dropped"] == a.meta["periods_dropped"]
    # the input in other units: G / c, cov / c^2
    s = frf_periodic(c * u, y, fs=FS, samples_per_period=n, lines=lines)
    np.testing.assert_allclose(s.G, a.G / c, rtol=1e-9)
    np.testing.assert_allclose(s.cov, a.cov / c**2, rtol=1e-9, atol=1e-12 * np.abs(a.cov).max() / c**2)
    for fn in (frf_h1, frf_lpm):
        h = fn(u, y, fs=FS)
        hs = fn(c * u, c * y, fs=FS)
        np.testing.assert_allclose(hs.G, h.G, rtol=1e-8)
        np.testing.assert_allclose(hs.noise_var, h.noise_var, rtol=1e-7)


# ---------------------------------------------------------------- realizations, BLA




def test_bla_separates_odd_distortion_from_noise():
    """Random-phase realizations of a cubic (odd) Wiener system: distortion at odd lines only."""
    rng = np.random.default_rng(7)
    n, P, M = 512, 6, 6
    lines = random_odd_lines(n, 120, rng)
    u_all, y_all, starts = [], [], []
    for m in range(M):
        u1 = multisine(n, lines, rng)
        y1 = steady_state(u1)
        scale = np.abs(y1).max(axis=0)
        y1 = y1 + 0.3 * y1**3 / scale**2  # odd static nonlinearity (periodic: no noise)
        starts.append(m * n * P)
        u_all.append(np.tile(u1, P))
        y_all.append(np.tile(y1, (P, 1)) + noise(rng, n * P))
    u, y = np.concatenate(u_all), np.concatenate(y_all)
    fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, start_samples=starts)
    assert fr.method == "bla" and fr.meta["realizations"] == M
    assert fr.dof == M * (4 * (P - 1) - 3)
    info = fr.meta["distortion"]
    assert info["distortion_significant"] and info["distortion_in_cov"]
    # distortion dominates the noise here, and the total variance is what the realizations scatter by
    assert np.median(fr.dist_var / fr.noise_var) > 3
    np.testing.assert_allclose(np.real(np.einsum("kii->ki", fr.cov)), fr.noise_var + fr.dist_var, rtol=1e-12)
    levels = fr.meta["distortion_levels"]
    for out in fr.outputs:
        assert levels[out]["odd_to_noise_db"] > 10  # odd nonlinearity: odd detection lines well above noise
        assert abs(levels[out]["even_to_noise_db"]) < 1.5  # nothing at the even lines


def test_bla_covariance_with_distortion_matches_monte_carlo():
    """cov = noise + distortion variance of the BLA against the spread over 40 independent experiments."""
    rng = np.random.default_rng(17)
    n, P, M = 256, 4, 4
    lines = random_odd_lines(n, 60, rng)
    scale = np.array([0.02, 0.01, 1.5])  # fixed: the nonlinearity must not depend on the data
    Gs, covs = [], []
    for _ in range(40):
        u_all, y_all = [], []
        for _m in range(M):
            u1 = multisine(n, lines, rng)
            y1 = steady_state(u1)
            y1 = y1 + 0.3 * y1**3 / scale**2
            u_all.append(np.tile(u1, P))
            y_all.append(np.tile(y1, (P, 1)) + noise(rng, n * P))
        fr = frf_periodic(np.concatenate(u_all), np.concatenate(y_all), fs=FS, samples_per_period=n, lines=lines,
                          start_samples=[m * n * P for m in range(M)])
        assert fr.meta["distortion"]["distortion_in_cov"]
        Gs.append(fr.G)
        covs.append(np.real(np.einsum("kii->ki", fr.cov)))
    mc = np.array(Gs).var(axis=0, ddof=1)
    ratio = np.median(np.mean(covs, axis=0) / mc, axis=0)
    assert np.all(np.abs(ratio - 1) < 0.25), ratio


def test_bla_of_linear_system_reports_no_distortion():
    rng = np.random.default_rng(8)
    n, P, M = 256, 5, 4
    lines = random_odd_lines(n, 100, rng)
    u_all, y_all = [], []
    for _ in range(M):
        u1 = multisine(n, lines, rng)
        u_all.append(np.tile(u1, P))
        y_all.append(np.tile(steady_state(u1), (P, 1)) + noise(rng, n * P))
    fr = frf_periodic(
        np.concatenate(u_all), np.concatenate(y_all), fs=FS, samples_per_period=n, lines=lines,
        start_samples=[m * n * P for m in range(M)],
    )
    assert not fr.meta["distortion"]["distortion_significant"]
    assert np.allclose(np.real(np.einsum("kii->ki", fr.cov)), fr.noise_var)
    for out in fr.outputs:
        assert abs(fr.meta["distortion_levels"][out]["odd_to_noise_db"]) < 1.5
    z = np.abs(fr.G - truth(fr.f)) ** 2 / fr.noise_var
    frac, tol = f_fraction_ok(z, fr.dof)
    assert np.all(np.abs(frac - 0.95) < tol)


# ---------------------------------------------------------------- non-periodic


def test_h1_and_lpm_on_noise_excitation_match_truth_and_monte_carlo():
    rng = np.random.default_rng(9)
    N, runs = 2**13, 40
    u = 0.05 * rng.standard_normal(N)
    y0 = from_rest(u)
    res = {"h1": [], "lpm": []}
    for _ in range(runs):
        y = y0 + noise(rng, N)
        res["h1"].append(frf_h1(u, y, fs=FS, nperseg=512))
        res["lpm"].append(frf_lpm(u, y, fs=FS))
    for name, frs in res.items():
        f = frs[0].f
        band = (f > 5) & (f < 400)  # H1 window leakage matters only near DC
        Gs = np.array([fr.G for fr in frs])[:, band]
        rep = np.mean([fr.noise_var for fr in frs], axis=0)[band]
        mc = np.var(Gs, axis=0, ddof=1)
        ratio = np.median(rep / mc, axis=0)
        assert np.all(np.abs(ratio - 1) < 0.25), (name, ratio)
        z = np.abs(Gs[0] - truth(f[band])) ** 2 / frs[0].noise_var[band]
        frac, tol = f_fraction_ok(z, frs[0].dof)
        assert np.all(np.abs(frac - 0.95) < tol + 0.03), (name, frac)
        coh = frs[0].coherence[band]
        assert np.all((coh >= 0) & (coh <= 1))
        assert np.median(coh[frs[0].f[band] < 50]) > 0.9  # the angles fall as 1/f^2 under white sensor noise
        if name == "h1":  # var(H1) = |G|^2 (1 - coh) / (coh n_eff)
            pred = np.abs(frs[0].G[band]) ** 2 * (1 - coh) / (coh * frs[0].meta["n_eff"])
            assert np.all(np.abs(np.median(pred / frs[0].noise_var[band], axis=0) - 1) < 0.1)


def test_lpm_removes_the_transient_of_a_short_record():
    """From rest, short record: H1 leaks, the LPM's local transient term absorbs it."""
    rng = np.random.default_rng(10)
    N = 3000
    u = 0.05 * rng.standard_normal(N)
    y = from_rest(u) + 0.2 * noise(rng, N)
    fl = frf_lpm(u, y, fs=FS, f_range=(5, 300))
    z = np.abs(fl.G - truth(fl.f)) ** 2 / fl.noise_var
    frac, tol = f_fraction_ok(z, fl.dof)
    assert np.all(frac > 0.95 - tol - 0.03), frac
    # without the transient term (degree 2 polynomial in G only) the errors are larger than the noise
    fh = frf_h1(u, y, fs=FS, nperseg=N // 4, f_range=(5, 300))
    zh = np.abs(fh.G - truth(fh.f)) ** 2 / fh.noise_var
    assert np.median(zh) > np.median(z)


# ---------------------------------------------------------------- closed loop


def closed_loop(r, rng, fs=FS, kp=30.0, kd=0.5, enc_noise=5e-5, torque_noise=0.3):
    """Position loop on theta_m (PD, u = r - C theta_m_meas), exact circular steady state.

    The torque noise enters at the plant input (current-loop noise), the encoder
    noise on the fed-back angle: both make u correlated with the output noise.
    """
    N = len(r)
    k = np.arange(N // 2 + 1)
    z = np.exp(2j * np.pi * k / N)
    G = np.zeros((len(k), 3), complex)
    G[1:] = truth(k[1:] * fs / N, fs)
    C = kp + kd * fs * (1 - 1 / z)
    W = np.fft.rfft(torque_noise * rng.standard_normal(N))
    Nm = np.fft.rfft(enc_noise * rng.standard_normal(N))
    R = np.fft.rfft(r)
    U = (R - C * (G[:, 0] * W + Nm)) / (1 + C * G[:, 0])  # commanded torque
    Y = G * (U + W)[:, None]
    Y[:, 0] += Nm
    U[0] = Y[0] = 0
    u = np.fft.irfft(U, N)
    y = np.fft.irfft(Y, N, axis=0) + SD * rng.standard_normal((N, 3))
    return u, y


def test_closed_loop_reference_estimate_unbiased_h1_biased():
    rng = np.random.default_rng(12)
    n, P = 500, 10
    lines = np.arange(1, 100, 2)
    r = np.tile(multisine(n, lines, rng, amp=0.02), P)
    u, y = closed_loop(r, rng)
    fr = frf_periodic(u, y, fs=FS, samples_per_period=n, lines=lines, reference=r, transient_periods=0)
    assert fr.method == "closed-loop"
    G0 = truth(fr.f)
    z = np.abs(fr.G - G0) ** 2 / fr.noise_var
    frac, tol = f_fraction_ok(z, fr.dof)
    assert np.all(np.abs(frac - 0.95) < tol), frac
    # the naive H1 with the command as input is pulled toward -1/C where the loop noise dominates
    h1 = frf_h1(u, y, fs=FS, nperseg=n, noverlap=0)
    kk = np.searchsorted(h1.f, fr.f)
    zh = np.abs(h1.G[kk] - G0) ** 2 / h1.noise_var[kk]
    assert np.median(zh[:15, 0]) > 20  # lines below 30 Hz, inside the position loop's bandwidth


# ---------------------------------------------------------------- bench simulator logs

from pathlib import Path  # noqa: E402

from sysid import simulator as sim  # noqa: E402
from sysid.excitation import design_multisine  # noqa: E402
from sysid.log_frf import frf_from_log, frf_from_logs  # noqa: E402
from sysid.logs import Log, read_log  # noqa: E402

SIM_FS = 2000.0


def as_log(simlog, name: str) -> Log:
    """The simulated frame and sidecar as a :class:`Log` (what read_log returns, without the file round trip)."""
    frame = simlog.frame
    dt = float(np.median(np.diff(frame["t"].to_numpy())))
    return Log(path=Path(name), data=frame, sources={}, meta=simlog.meta, meta_path=None, dt=dt, jitter=0.0,
               jitter_std=0.0, sha256="")


def linear_bench(seed, **changes):
    """The paper bench (delay, current loop, noise, quantization, ripple) without Coulomb friction."""
    return sim.paper_bench(fs=SIM_FS, seed=seed, motor_friction=sim.Friction(), load_friction=sim.Friction(), **changes)


def test_simulator_open_loop_covariance_matches_monte_carlo():
    ms = design_multisine(SIM_FS, 2000, 2, 200, grid="random-odd", rms=0.05, seed=3)
    frs = []
    for seed in range(12):
        cfg = sim.ideal(linear_bench(seed + 10)).replace(current_noise=0.2, tau_s_noise=0.005)
        frs.append(frf_from_log(as_log(sim.multisine_run(cfg, ms, periods=5, transient_periods=1, realizations=1), "x.csv")))
    assert frs[0].method == "periodic" and frs[0].meta["periods_dropped"] == [1]
    assert frs[0].meta["transient_source"] == "sidecar" and frs[0].meta["period_source"] == "sidecar"
    G = np.array([f.G for f in frs])
    mc = G.var(axis=0, ddof=1)  # 11 dof per line
    rep = np.mean([f.noise_var for f in frs], axis=0)
    ratio = np.median(rep / mc, axis=0)
    # median over ~65 lines of a ratio whose MC part has relative std 0.3: +-15 % at 4 sigma
    assert np.all(np.abs(ratio - 1) < 0.2), ratio


def test_closed_loop_position_hold_agrees_with_open_loop_and_h1_is_biased():
    """Same joint, open loop and held by a 20 Hz position loop with r added to its command."""
    ms = design_multisine(SIM_FS, 2000, 2, 200, grid="random-odd", rms=0.05, seed=3)
    cfg_o = linear_bench(1, current_noise=0.1)
    cfg_c = cfg_o.replace(seed=101)
    ctrl, table = sim.position_hold_table(cfg_c, **sim.position_hold_gains(cfg_c.plant, 20.0))
    ol = as_log(sim.multisine_run(cfg_o, ms, periods=13, transient_periods=1, realizations=1), "ol.csv")
    cl = as_log(sim.multisine_run(cfg_c, ms, periods=13, transient_periods=1, realizations=1, controller=ctrl,
                                  controller_table=table), "cl.csv")
    fo = frf_from_log(ol)
    fc = frf_from_log(cl)
    assert fo.method == "periodic" and fc.method == "closed-loop" and fc.meta["excitation_signal"] == "r"
    bare = Log(**{**cl.__dict__, "meta": {}})  # no sidecar: r is logged, so it is the reference
    fb = frf_from_log(bare)
    assert fb.method == "closed-loop" and fb.meta["period_source"] == "detected" and fb.meta["lines"] == fc.meta["lines"]
    zb = np.abs(fb.G - fc.G) ** 2 / (fb.noise_var + fc.noise_var)  # mostly the same data: well inside the noise
    assert np.median(zb) < 0.5
    np.testing.assert_array_equal(fc.f, fo.f)
    z = np.abs(fo.G - fc.G) ** 2 / (fo.noise_var + fc.noise_var)
    q = stats.f.ppf(0.99, 2, 2 * min(fo.dof, fc.dof))
    assert np.all(np.mean(z < q, axis=0) > 0.88), np.mean(z < q, axis=0)
    low = fc.f < 20.0  # inside the position loop's bandwidth the loop feeds the noise back into tau_m
    assert low.sum() >= 5
    ratio_cl = np.median(np.abs(fc.G[low]) / np.abs(fo.G[low]), axis=0)
    assert np.all(np.abs(ratio_cl - 1) < 0.25), ratio_cl  # input SNR down to -15 dB at the lowest lines
    # naive H1 with tau_m as the input on the closed-loop log: pulled towards -1/C, about half the size
    fh = frf_from_log(cl, method="h1", nperseg=2000, noverlap=0)
    kk = np.searchsorted(fh.f, fc.f[low])
    ratio_h1 = np.median(np.abs(fh.G[kk]) / np.abs(fo.G[low]), axis=0)
    assert np.all(ratio_h1 < 0.7), ratio_h1
    zh = np.abs(fh.G[kk] - fo.G[low]) ** 2 / (fo.noise_var[low] + fh.noise_var[kk])
    assert np.mean(zh) > 4 * np.mean(z[low])


def test_bla_separates_distortion_of_cubic_stiffness_from_noise():
    ms = design_multisine(SIM_FS, 2000, 2, 200, grid="random-odd", rms=0.2, seed=3)
    base = sim.ideal(linear_bench(5)).replace(current_noise=0.01, tau_s_noise=0.005)
    lin = frf_from_log(as_log(sim.multisine_run(base, ms, periods=4, transient_periods=1, realizations=4), "lin.csv"))
    cub_cfg = base.replace(curve=sim.StiffnessCurve.cubic(93.6137, 2e5))  # k3 dtheta^2 / k1 ~ 0.35 at the peak
    cub = frf_from_log(as_log(sim.multisine_run(cub_cfg, ms, periods=4, transient_periods=1, realizations=4), "cub.csv"))
    assert lin.method == cub.method == "bla" and cub.meta["realizations"] == 4
    assert not lin.meta["distortion"]["distortion_significant"]
    assert cub.meta["distortion"]["distortion_significant"] and cub.meta["distortion"]["distortion_in_cov"]
    assert np.all(np.median(cub.dist_var / cub.noise_var, axis=0) > 10)
    assert np.all(np.median(lin.dist_var / lin.noise_var, axis=0) < 0.5)
    for out in cub.outputs:
        lv, cv = lin.meta["distortion_levels"][out], cub.meta["distortion_levels"][out]
        assert abs(lv["odd_to_noise_db"]) < 1.5 and abs(lv["even_to_noise_db"]) < 1.5
        assert cv["odd_to_noise_db"] > 10 and cv["odd_to_noise_db"] > cv["even_to_noise_db"] + 5


def test_log_files_auto_method_and_several_logs(tmp_path):
    from sysid.fileio import write_csv, write_toml

    ms = design_multisine(SIM_FS, 1000, 2, 200, grid="random-odd", rms=0.1, seed=4)
    paths = []
    for seed in (1, 2):
        run = sim.multisine_run(linear_bench(seed), ms, periods=4, transient_periods=1, realizations=1)
        p = tmp_path / f"run{seed}.csv"
        write_csv(p, run.frame)
        write_toml(tmp_path / f"run{seed}.toml", run.meta)
        paths.append(p)
    logs = [read_log(p) for p in paths]
    one = frf_from_log(logs[0])
    assert one.method == "periodic" and one.meta["R"] == 1.0 and one.sources == ("run1.csv",)
    both = frf_from_logs(logs)
    assert both.method == "bla" and both.meta["realizations"] == 2 and both.sources == ("run1.csv", "run2.csv")
    np.testing.assert_allclose(both.G, (one.G + frf_from_log(logs[1]).G) / 2, rtol=1e-12)
    # without the sidecar the period, the lines and the transient are detected
    bare = tmp_path / "bare.csv"
    write_csv(bare, sim.multisine_run(linear_bench(1), ms, periods=4, transient_periods=1, realizations=1).frame)
    det = frf_from_log(read_log(bare))
    assert det.meta["period_source"] == "detected" and det.meta["samples_per_period"] == 1000
    assert det.meta["lines"] == [int(k) for k in ms.lines]
    assert det.meta["transient_source"] == "detected" and det.meta["periods_dropped"][0] >= 1
    z = np.abs(det.G - one.G) ** 2 / (det.noise_var + one.noise_var)
    assert np.median(z) < 2
    # noise excitation, no sidecar: the LPM
    rng = np.random.default_rng(0)
    noise_run = sim.simulate(linear_bench(3), 8000, tau_ff=0.1 * rng.standard_normal(8000))
    nb = tmp_path / "noise.csv"
    write_csv(nb, noise_run.frame)
    lp = frf_from_log(read_log(nb))
    # the motor friction's sign(omega_M) is a second input: 9 local parameters, 17 lines, q = 8
    assert lp.method == "lpm" and lp.dof == 8 and lp.meta["measured_torques"] == 1
    assert frf_from_log(read_log(nb), measured_friction=False).dof == 7
    with pytest.raises(InputError, match="no excitation period"):
        frf_from_log(read_log(nb), method="periodic")
    with pytest.raises(InputError, match="'r'"):
        frf_from_log(read_log(nb), method="closed-loop")
    with pytest.raises(InputError, match="method"):
        frf_from_log(read_log(nb), method="magic")
    other = tmp_path / "other.csv"
    ms2 = design_multisine(SIM_FS, 500, 4, 200, grid="odd", rms=0.1, seed=4)
    run = sim.multisine_run(linear_bench(1), ms2, periods=3, transient_periods=1, realizations=1)
    write_csv(other, run.frame)
    write_toml(tmp_path / "other.toml", run.meta)
    with pytest.raises(InputError, match="other.csv: excited lines differ"):
        frf_from_logs([logs[0], read_log(other)])


def test_closed_loop_noise_reference_lpm_and_h1_unbiased_naive_biased():
    """Non-periodic r (noise) injected into the position loop: estimators with r as reference."""
    rng = np.random.default_rng(13)
    N = 2**14
    r = 0.3 * rng.standard_normal(N)
    u, y = closed_loop(r, rng, torque_noise=0.15)
    lo = (5.0, 30.0)  # inside the loop bandwidth, where the feedback of the noise matters
    for fn, kw in ((frf_lpm, {}), (frf_h1, {"nperseg": 1024})):
        ref = fn(u, y, fs=FS, reference=r, f_range=lo, **kw)
        naive = fn(u, y, fs=FS, f_range=lo, **kw)
        assert ref.method == "closed-loop" and naive.method in ("lpm", "h1")
        G0 = truth(ref.f)
        z = np.abs(ref.G - G0) ** 2 / ref.noise_var
        frac, tol = f_fraction_ok(z, ref.dof)
        assert np.all(frac > 0.95 - tol - 0.05), (fn.__name__, frac)
        ratio = np.median(np.abs(naive.G) / np.abs(truth(naive.f)), axis=0)
        # |G_yr / G_ur| carries a second-order bias of a few % from the noise on G_ur (inside the
        # stated uncertainty, checked above); the naive estimate is pulled towards -1/C beyond it
        ratio_ref = np.median(np.abs(ref.G) / np.abs(G0), axis=0)
        assert np.all(ratio < ratio_ref - 0.03), (fn.__name__, ratio_ref, ratio)


def test_sidecar_transient_count_is_checked_and_explicit_counts_per_log():
    """A log that declares fewer transient periods than it has: the cobot joint under friction
    settles to its drift velocity over several periods; the estimator drops what the sidecar
    says and records what the detector sees (not applied: on the quiet paper bench it flags
    remnants that cost more dof than they bias). A per-log list of counts is used as given. On
    the linear bench with enough declared periods there is no suggestion."""
    from sysid.model import TwoMassParams

    plant = TwoMassParams(J_M=1.0e-4, J_L=1.0, D_M=3e-4, D_L=1.5, K=1.0e4, R=100.0)
    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.3, seed=101)
    run = sim.multisine_run(sim.cobot_bench(fs=2000.0, seed=101, plant=plant, curve=None), ms, periods=8,
                            transient_periods=1, realizations=2)
    fr = frf_from_log(as_log(run, "cobot.csv"))
    assert fr.meta["periods_dropped"] == [1, 1] and fr.meta["transient_source"] == "sidecar"
    assert min(fr.meta["transient_suggested"]) >= 2
    given = frf_from_logs([as_log(run, "a.csv"), as_log(run, "b.csv")], transient_periods=[[1, 2], [3, 1]])
    assert given.meta["periods_dropped"] == [1, 2, 3, 1] and given.meta["transient_source"] == "given"
    lin = sim.multisine_run(linear_bench(3), design_multisine(SIM_FS, 1000, 2, 200, grid="random-odd", rms=0.1, seed=4),
                            periods=8, transient_periods=3, realizations=1)
    fl = frf_from_log(as_log(lin, "lin.csv"))
    assert fl.meta["periods_dropped"] == [3] and "transient_suggested" not in fl.meta
