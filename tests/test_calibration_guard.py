"""Guards of the reported uncertainty: a 10 % error in a reported stddev must fail here.

A plain Monte Carlo needs thousands of fits to tell a stddev 10 % off from a right one (the
sampling error of a variance from R runs is sqrt(2 / R)). The error of each run is therefore
compared with its own first-order part, computed here from the known noise draw and the true
model (``d = J^+ e``, whose variance is exactly the Cramer-Rao bound): ``z^2 - (d / sd_crb)^2``
has mean 0 for a calibrated stddev and ``1 / (1 + eps)^2 - 1`` for one off by ``eps``, with a
sampling error far below that of ``z^2`` alone. The covariance from the residuals (sandwich) is an
estimate of its own in every run, noisy where a few lines carry a parameter (D_M at the lowest
lines); its variance is compared with the same sandwich built from the known errors at the truth
(``A^-1 (sum_k Re a_k a_k^H / 2) A^-1``, ``a_k = J_k^H W_k e_k``, whose mean is exactly the bound),
which shares that noise: the difference has mean 0 for a calibrated sandwich, ``(1 + eps)^2 - 1``
for one off by ``eps``. Both plus the same spread check. The tolerance comes from the runs' own
spread and must stay below the 0.17 a 10 % error makes, or the test fails.
"""

import math
from dataclasses import replace

import numpy as np
import pytest

from sysid.frf_fit import fit_two_mass, synthetic_frf
from sysid.likelihood import cramer_rao
from sysid.model import PAPER_TABLE1
from sysid.twomass import FIT_NAMES, model_frf, model_jacobian

TRUTH = PAPER_TABLE1.replace(delay=1.0e-4)
F = np.geomspace(3.0, 200.0, 60)
OUT2 = ("theta_m", "theta_l")
#: a stddev 10 % off moves the statistic by at least 1 - 1 / 1.1^2 = 0.17
DETECT = 0.17


def _first_order_error(data, C):
    """The Gauss-Newton step from the truth with the true weights, ``(Re J^H W J)^-1 Re J^H W e``
    (SI), and the diagonal of the sandwich from the same errors (see the module notes)."""
    values = {**TRUTH.as_dict(), "lag": 0.0, "k_ground": 0.0}
    G0 = model_frf(values, TRUTH.R, F, OUT2)
    e = data.G - G0
    dG = model_jacobian(values, TRUTH.R, F, OUT2)
    Ci = np.linalg.inv(C)
    J = np.stack([dG[n] for n in FIT_NAMES], axis=-1)  # (nf, ny, np)
    A_inv = np.linalg.inv(np.real(np.einsum("kip,kij,kjq->pq", J.conj(), Ci, J)))
    a = np.einsum("kip,kij,kj->kp", J.conj(), Ci, e)  # per line
    meat = 0.5 * np.real(np.einsum("kp,kq->pq", a, a.conj()))
    return A_inv @ np.real(a.sum(axis=0)), np.diag(A_inv @ meat @ A_inv)


@pytest.mark.parametrize("estimator", ["ml", "sandwich"])
def test_reported_stddev_is_within_a_few_percent_of_the_estimators_spread(estimator):
    rng = np.random.default_rng(11 if estimator == "ml" else 12)
    # the sandwich is an estimate of its own: more runs (500 put 4 standard errors of D_M at 0.09)
    runs = 60 if estimator == "ml" else 500
    truth = np.array([getattr(TRUTH, n) for n in FIT_NAMES])
    d_stat = []
    crb = None
    for _ in range(runs):
        data, C = synthetic_frf(TRUTH, F, OUT2, snr_db=30, periods=None, rng=rng)
        if estimator == "sandwich":  # a BLA's noise covariance given: the covariance from the residuals
            data = replace(data, cov_noise=data.cov)
        if crb is None:
            crb = np.sqrt(np.diag(cramer_rao(TRUTH, F, C, OUT2)))
        r = fit_two_mass(data, TRUTH.R, start=TRUTH, multistart=False)
        assert r.covariance == ("sandwich" if estimator == "sandwich" else "model")
        est = np.array([getattr(r.params, n) for n in FIT_NAMES])
        sd = np.array([r.stddev[n] for n in FIT_NAMES])
        lin, oracle = _first_order_error(data, C)
        if estimator == "ml":
            d_stat.append(((est - truth) / sd) ** 2 - (lin / crb) ** 2)
        else:
            # the sandwich's variance against the sandwich of the known errors (mean: the bound),
            # and the estimates' spread against its first-order part (the bound) as above
            d_stat.append((sd**2 - oracle) / crb**2 + ((est - truth) / crb) ** 2 - (lin / crb) ** 2)
    d_stat = np.array(d_stat)
    mean = d_stat.mean(axis=0)
    se = d_stat.std(axis=0, ddof=1) / math.sqrt(runs)
    tol = 4 * se
    # the run count makes the test sharp enough to see a 10 % error in every stddev ...
    assert np.all(tol < DETECT - 0.03), dict(zip(FIT_NAMES, tol))
    # ... and a calibrated stddev passes
    assert np.all(np.abs(mean) < tol + 0.02), dict(zip(FIT_NAMES, mean))
