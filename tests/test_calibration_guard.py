"""Guards of the reported uncertainty: a 10 % error in a reported stddev must fail here.

A plain Monte Carlo needs thousands of fits to tell a stddev 10 % off from a right one (the
sampling error of a variance from R runs is sqrt(2 / R)). The error of each run is therefore
compared with its own first-order part, computed here from the known noise draw and the true
model (``d = J^+ e``, whose variance is exactly the Cramer-Rao bound): ``z^2 - (d / sd_crb)^2``
has mean 0 for a calibrated stddev and ``1 / (1 + eps)^2 - 1`` for one off by ``eps``, with a
sampling error far below that of ``z^2`` alone. The covariance from the residuals (sandwich) is
checked by the mean of its variance over the bound (1 for an adequate model), plus the same
spread check. The tolerance comes from the runs' own spread and must stay below the 0.17 a 10 %
error makes, or the test fails.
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
    """The Gauss-Newton step from the truth with the true weights: ``(Re J^H W J)^-1 Re J^H W e`` (SI)."""
    values = {**TRUTH.as_dict(), "lag": 0.0, "k_ground": 0.0}
    G0 = model_frf(values, TRUTH.R, F, OUT2)
    e = data.G - G0
    dG = model_jacobian(values, TRUTH.R, F, OUT2)
    Ci = np.linalg.inv(C)
    J = np.stack([dG[n] for n in FIT_NAMES], axis=-1)  # (nf, ny, np)
    A = np.real(np.einsum("kip,kij,kjq->pq", J.conj(), Ci, J))
    b = np.real(np.einsum("kip,kij,kj->p", J.conj(), Ci, e))
    return np.linalg.solve(A, b)


@pytest.mark.parametrize("estimator", ["ml", "sandwich"])
def test_reported_stddev_is_within_a_few_percent_of_the_estimators_spread(estimator):
    rng = np.random.default_rng(11 if estimator == "ml" else 12)
    runs = 60 if estimator == "ml" else 300  # the sandwich is an estimate of its own: more runs
    truth = np.array([getattr(TRUTH, n) for n in FIT_NAMES])
    d_stat = []
    crb = None
    for _ in range(runs):
        data, C = synthetic_frf(TRUTH, F, OUT2, snr_db=30, periods=None, rng=rng)
        if estimator == "sandwich":  # an FRF of periodic logs: the covariance from the residuals
            data = replace(data, meta={**data.meta, "estimator": "periodic"})
        if crb is None:
            crb = np.sqrt(np.diag(cramer_rao(TRUTH, F, C, OUT2)))
        r = fit_two_mass(data, TRUTH.R, start=TRUTH, multistart=False)
        assert r.covariance == ("sandwich" if estimator == "sandwich" else "model")
        est = np.array([getattr(r.params, n) for n in FIT_NAMES])
        sd = np.array([r.stddev[n] for n in FIT_NAMES])
        lin = _first_order_error(data, C)
        if estimator == "ml":
            d_stat.append(((est - truth) / sd) ** 2 - (lin / crb) ** 2)
        else:
            # the sandwich's variance is an estimate of its own per run (noisy): its mean over the
            # runs against the bound, which it equals for an adequate model with these weights; and
            # the estimates' spread against its first-order part (the bound) as above, with sd = crb
            d_stat.append((sd / crb) ** 2 - 1.0 + ((est - truth) / crb) ** 2 - (lin / crb) ** 2)
    d_stat = np.array(d_stat)
    mean = d_stat.mean(axis=0)
    se = d_stat.std(axis=0, ddof=1) / math.sqrt(runs)
    tol = 4 * se
    # the sandwich's D_M rests on the few lowest lines: its per-run variance is too noisy for a fast
    # test at 10 % (bench/bench_fit_mc.py judges it); every other stddev is guarded here
    judged = [i for i, n in enumerate(FIT_NAMES) if estimator == "ml" or n != "D_M"]
    # the run count makes the test sharp enough to see a 10 % error ...
    assert np.all(tol[judged] < DETECT - 0.03), dict(zip(FIT_NAMES, tol))
    # ... and a calibrated stddev passes
    assert np.all(np.abs(mean[judged]) < tol[judged] + 0.02), dict(zip(FIT_NAMES, mean))
