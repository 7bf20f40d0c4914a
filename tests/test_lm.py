"""The numpy-only Levenberg-Marquardt solver against closed-form minima and scipy's MINPACK LM."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
from scipy import optimize

from sysid.lm import LMResult, levenberg_marquardt


def rosen(x):
    return np.array([10.0 * (x[1] - x[0] ** 2), 1.0 - x[0]])


def rosen_jac(x):
    return np.array([[-20.0 * x[0], 10.0], [-1.0, 0.0]])


def scipy_lm(fun, x0, jac, max_nfev=400):
    """The call sysid.frf_fit makes."""
    return optimize.least_squares(
        fun, x0, jac=jac, method="lm", x_scale="jac", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10
    )


# ----------------------------------------------------------------------------- decay fit
T = np.linspace(0.0, 4.0, 200)
TRUE = np.array([2.5, 1.3, 0.4])  # y = a exp(-b t) + c


def decay_data(seed=0, sigma=0.02):
    return TRUE[0] * np.exp(-TRUE[1] * T) + TRUE[2] + sigma * np.random.default_rng(seed).standard_normal(T.size)


def decay_problem(y):
    def fun(x):
        return x[0] * np.exp(-x[1] * T) + x[2] - y

    def jac(x):
        e = np.exp(-x[1] * T)
        return np.stack([e, -x[0] * T * e, np.ones_like(T)], axis=1)

    return fun, jac


def test_rosenbrock_from_the_classic_start():
    res = levenberg_marquardt(rosen, [-1.2, 1.0], rosen_jac)
    assert isinstance(res, LMResult)
    assert res.status > 0 and res.success
    np.testing.assert_allclose(res.x, [1.0, 1.0], rtol=0, atol=1e-8)
    assert res.cost < 1e-20
    assert res.nfev <= 40 and res.njev <= res.nfev


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_exponential_decay_matches_scipy(seed):
    fun, jac = decay_problem(decay_data(seed))
    x0 = np.array([1.0, 0.5, 0.0])
    ours = levenberg_marquardt(fun, x0, jac)
    ref = scipy_lm(fun, x0, jac)
    assert ours.status > 0 and ref.status > 0
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-7)
    np.testing.assert_allclose(ours.cost, ref.cost, rtol=1e-10)
    np.testing.assert_allclose(ours.cost, 0.5 * np.sum(fun(ours.x) ** 2), rtol=1e-14)
    # and it is the least-squares minimum: the gradient J^T r vanishes
    g = jac(ours.x).T @ fun(ours.x)
    assert np.max(np.abs(g)) < 1e-8


@pytest.mark.parametrize("max_nfev", [1, 2, 3, 5])
def test_max_nfev_bounds_the_residual_evaluations(max_nfev):
    # Rosenbrock needs about 20 evaluations; every iteration evaluates the residual once, so the
    # bound holds exactly (scipy's MINPACK takes 2 for max_nfev=1)
    calls = []

    def fun(x):
        calls.append(x.copy())
        return rosen(x)

    res = levenberg_marquardt(fun, [-1.2, 1.0], rosen_jac, max_nfev=max_nfev)
    assert res.status == 0 and not res.success
    assert res.nfev == len(calls) <= max_nfev
    assert res.cost <= 0.5 * np.sum(rosen(np.array([-1.2, 1.0])) ** 2)
    np.testing.assert_allclose(res.cost, 0.5 * np.sum(rosen(res.x) ** 2), rtol=1e-14)


def test_overflow_sentinel_is_a_rejected_step():
    # fitting y = a exp(-b t) from b = 30: the Gauss-Newton step goes to b ~ -4000 where exp
    # overflows; the residual then returns 1e100, as sysid.likelihood's does
    t = np.linspace(0.0, 10.0, 50)
    y = 2.0 * np.exp(-0.3 * t)
    hits = []

    def fun(x):
        with np.errstate(over="raise", invalid="raise"):
            try:
                return x[0] * np.exp(-x[1] * t) - y
            except FloatingPointError:
                hits.append(x.copy())
                return np.full(t.size, 1e100)

    def jac(x):
        e = np.exp(-x[1] * t)
        return np.stack([e, -x[0] * t * e], axis=1)

    res = levenberg_marquardt(fun, [1.0, 30.0], jac)
    assert hits, "the test must reach the overflow region"
    assert res.status > 0
    np.testing.assert_allclose(res.x, [2.0, 0.3], rtol=1e-8)
    assert res.cost < 1e-20


def test_sentinel_disc_on_the_first_step_of_rosenbrock():
    # a 1e100 residual in a disc around where the first step from (-1.2, 1) lands: the solver
    # takes a shorter step and goes on to the minimum. (A wall across the valley would stop it at
    # the wall, as it would MINPACK: the sentinel only says "not here".)
    seen = []
    levenberg_marquardt(lambda x: seen.append(x.copy()) or rosen(x), [-1.2, 1.0], rosen_jac, max_nfev=2)
    first = seen[1]
    hits = []

    def fun(x):
        if np.hypot(*(x - first)) < 0.1:
            hits.append(x.copy())
            return np.full(2, 1e100)
        return rosen(x)

    res = levenberg_marquardt(fun, [-1.2, 1.0], rosen_jac)
    assert hits
    assert res.status > 0
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-8)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_residual_at_x0_is_a_negative_status(bad):
    def fun(x):
        r = rosen(x)
        r[0] = bad
        return r

    res = levenberg_marquardt(fun, [-1.2, 1.0], rosen_jac)
    assert res.status < 0 and not res.success
    assert res.nfev == 1 and res.njev == 0
    np.testing.assert_array_equal(res.x, [-1.2, 1.0])
    assert res.cost == np.inf
    assert "x0" in res.message


def test_non_finite_jacobian_at_x0_is_a_negative_status():
    res = levenberg_marquardt(rosen, [-1.2, 1.0], lambda x: np.full((2, 2), np.nan))
    assert res.status == -1 and res.njev == 1


def test_non_finite_jacobian_at_a_trial_point_rejects_it():
    # the Jacobian is NaN (the residual is not) in a disc around the first accepted point: that
    # point is rejected like an overflow, not kept as the new iterate
    seen = []
    levenberg_marquardt(rosen, [-1.2, 1.0], lambda x: seen.append(x.copy()) or rosen_jac(x))
    first = seen[1]
    nan_at = []

    def jac(x):
        if np.hypot(*(x - first)) < 0.1:
            nan_at.append(x.copy())
            return np.full((2, 2), np.nan)
        return rosen_jac(x)

    res = levenberg_marquardt(rosen, [-1.2, 1.0], jac)
    assert nan_at
    assert res.status > 0
    np.testing.assert_allclose(res.x, [1.0, 1.0], atol=1e-8)


@pytest.mark.parametrize("m", [30, 5000])  # 5000: the QR by row blocks
def test_linear_problem_reaches_lstsq_and_gtol_holds_at_the_minimum(m):
    rng = np.random.default_rng(3)
    A = rng.standard_normal((m, 4)) * [1.0, 1e3, 1e-3, 10.0]
    b = rng.standard_normal(m)
    x_ls = np.linalg.lstsq(A, b, rcond=None)[0]
    res = levenberg_marquardt(lambda x: A @ x - b, np.zeros(4), lambda x: A)
    assert res.status > 0
    # ftol = 1e-10 on the cost stops the large-residual case with x a little short of exact
    np.testing.assert_allclose(res.x, x_ls, rtol=1e-8)
    at_min = levenberg_marquardt(lambda x: A @ x - b, x_ls, lambda x: A)
    assert at_min.status == 1 and at_min.nfev == 1  # gtol before any step


def test_zero_residual_at_x0_is_gtol():
    res = levenberg_marquardt(rosen, [1.0, 1.0], rosen_jac)
    assert res.status == 1 and res.cost == 0.0 and res.nfev == 1


def test_rank_deficient_jacobian_is_handled():
    # r depends on x0 + x1 only: J has rank 1 everywhere; the damped step is still defined
    def fun(x):
        s = x[0] + x[1]
        return np.array([s - 1.0, 2.0 * (s - 1.0), np.sin(s - 1.0)])

    def jac(x):
        c = np.array([1.0, 2.0, np.cos(x[0] + x[1] - 1.0)])
        return np.stack([c, c], axis=1)

    res = levenberg_marquardt(fun, [3.0, -0.5], jac)
    assert res.status > 0
    np.testing.assert_allclose(res.x.sum(), 1.0, atol=1e-9)


@pytest.mark.parametrize(
    "kwargs, x0, match",
    [
        ({}, [[1.0, 2.0]], "x0"),
        ({}, [], "x0"),
        ({"xtol": -1.0}, [0.0, 0.0], "xtol"),
        ({"ftol": np.nan}, [0.0, 0.0], "ftol"),
        ({"max_nfev": 0}, [0.0, 0.0], "max_nfev"),
    ],
)
def test_bad_arguments_raise_value_error(kwargs, x0, match):
    with pytest.raises(ValueError, match=match):
        levenberg_marquardt(rosen, x0, rosen_jac, **kwargs)


def test_fewer_residuals_than_parameters_raise_value_error():
    with pytest.raises(ValueError, match="residuals"):
        levenberg_marquardt(lambda x: np.array([x.sum()]), [0.0, 0.0], lambda x: np.ones((1, 2)))


def test_jacobian_of_wrong_shape_raises_value_error():
    with pytest.raises(ValueError, match="jac"):
        levenberg_marquardt(rosen, [0.0, 0.0], lambda x: np.ones((2, 3)))


def test_result_is_frozen():
    res = levenberg_marquardt(rosen, [-1.2, 1.0], rosen_jac)
    with pytest.raises(AttributeError):
        res.status = 5


def test_imports_only_numpy():
    code = "import sys, sysid.lm; print(sorted({m.split('.')[0] for m in sys.modules} & {'scipy', 'pandas', 'matplotlib'}))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


# ----------------------------------------------------------------------------- the real use
def fit_problem(seed):
    from sysid.frf_fit import synthetic_frf
    from sysid.likelihood import FitProblem
    from sysid.model import PAPER_TABLE1
    from sysid.start_values import initial_guess
    from sysid.twomass import FIT_NAMES

    p = PAPER_TABLE1.replace(delay=1.5e-4)
    data, _ = synthetic_frf(
        p, np.arange(1.0, 300.0, 1.0), ("theta_m", "theta_l"), snr_db=30, periods=10, rng=np.random.default_rng(seed)
    )
    fixed = {"lag": 0.0}
    prob = FitProblem(data, 1.0, tuple(FIT_NAMES), fixed)
    starts = [prob.to_x({**start, **fixed}) for start in initial_guess(data, 1.0)]
    return prob, starts


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_two_mass_fit_matches_scipy(seed):
    prob, starts = fit_problem(seed)
    x0 = starts[0]
    ours = levenberg_marquardt(prob.residual, x0, prob.jac)
    ref = scipy_lm(prob.residual, x0, prob.jac)
    print(f"seed {seed}: nfev ours {ours.nfev} (njev {ours.njev}), scipy {ref.nfev} (njev {ref.njev})")
    assert ours.status > 0 and ref.status > 0
    np.testing.assert_allclose(ours.x, ref.x, rtol=1e-6)
    np.testing.assert_allclose(ours.cost, ref.cost, rtol=1e-9)
    assert ours.nfev <= 2 * ref.nfev


def test_two_mass_fit_from_every_start_with_the_screening_budget():
    # sysid.frf_fit screens up to six starts with max_nfev=25: converge where scipy does, to its cost
    prob, starts = fit_problem(4)
    assert len(starts) > 1
    for x0 in starts:
        ours = levenberg_marquardt(prob.residual, x0, prob.jac, max_nfev=25)
        ref = scipy_lm(prob.residual, x0, prob.jac, max_nfev=25)
        assert ours.nfev <= 25
        if ref.status > 0:
            assert ours.status > 0
            np.testing.assert_allclose(ours.cost, ref.cost, rtol=1e-9)
