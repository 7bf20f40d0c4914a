"""Grey-box fit: model and Jacobian against independent forms, estimator against synthetic data
with known parameters and known noise, reported uncertainty against Monte Carlo spread."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sysid.errors import ConvergenceError, InputError
from sysid.fit_result import parse_fix
from sysid.frf_data import FRFData
from sysid.frf_fit import fit_two_mass, synthetic_frf
from sysid.likelihood import cramer_rao, expected_cost, sml_factors
from sysid.model import PAPER_TABLE1, TwoMassParams, ss_frf, state_space
from sysid.params import loads_params, dumps_params
from sysid.twomass import FIT_NAMES, model_frf, model_jacobian

PAPER = PAPER_TABLE1.replace(delay=1.5e-4)
COBOT = TwoMassParams(J_M=1.2e-4, J_L=1.1, D_M=4e-4, D_L=2.0, K=1.2e4, R=100.0, delay=7.5e-4)
F_PAPER = np.arange(2.0, 200.0, 1.0)
F_COBOT = np.arange(1.0, 150.0, 1.0)
OUT2 = ("theta_m", "theta_l")
OUT3 = ("theta_m", "theta_l", "tau_s")


def _vec(p: TwoMassParams) -> np.ndarray:
    return np.array([getattr(p, n) for n in FIT_NAMES])


# ------------------------------------------------------------------ model and Jacobian
@pytest.mark.parametrize("p", [PAPER, COBOT])
def test_model_frf_matches_state_space(p):
    f = np.array([0.7, 5.0, 21.0, 40.0, 333.0])
    s = 2j * np.pi * f
    A, B, C, D = state_space(p)
    H = ss_frf(A, B, C, D, s)[:, :, 0] * np.exp(-s * p.delay)[:, None]
    G = model_frf(p.as_dict(), p.R, f, OUT3)
    np.testing.assert_allclose(G, H, rtol=1e-9)


@pytest.mark.parametrize("p", [PAPER, COBOT])
def test_jacobian_matches_finite_differences(p):
    f = np.array([1.0, 15.0, 22.0, 41.0, 120.0])
    v = p.as_dict()
    dG = model_jacobian(v, p.R, f, OUT3)
    for name in FIT_NAMES:
        h = 1e-6 * (v[name] if v[name] else 1e-4)
        up, dn = dict(v), dict(v)
        up[name] += h
        dn[name] -= h
        fd = (model_frf(up, p.R, f, OUT3) - model_frf(dn, p.R, f, OUT3)) / (2 * h)
        np.testing.assert_allclose(dG[name], fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max(), err_msg=name)


def test_ground_stiffness_model_against_the_impedance_matrix():
    """A motor stiffness to ground k_g: solve the 2x2 mechanical impedance matrix directly."""
    f = np.array([0.5, 3.0, 20.0, 40.0, 150.0])
    for p, kg in ((PAPER, 0.8), (COBOT, -3e-3)):
        s = 2j * np.pi * f
        G = model_frf({**p.as_dict(), "k_ground": kg}, p.R, f, OUT3)
        for k, sk in enumerate(s):
            Z = np.array([[p.J_M * sk**2 + p.D_M * sk + kg + p.K / p.R**2, -p.K / p.R],
                          [-p.K / p.R, p.J_L * sk**2 + p.D_L * sk + p.K]])
            th = np.linalg.solve(Z, np.array([1.0, 0.0])) * np.exp(-sk * p.delay)
            want = [th[0], th[1], p.K * (th[0] / p.R - th[1])]
            np.testing.assert_allclose(G[k], want, rtol=1e-9)
        v = {**p.as_dict(), "k_ground": kg}
        dG = model_jacobian(v, p.R, f, OUT3)
        for name in FIT_NAMES[:5] + ("k_ground",):
            h = 1e-6 * abs(v[name])
            up, dn = {**v, name: v[name] + h}, {**v, name: v[name] - h}
            fd = (model_frf(up, p.R, f, OUT3) - model_frf(dn, p.R, f, OUT3)) / (2 * h)
            np.testing.assert_allclose(dG[name], fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max(), err_msg=name)


def test_ground_stiffness_kept_only_when_the_data_call_for_it():
    """Cogging-like spring to ground: estimated when the likelihood ratio calls for it (and then
    recovered within its stddev, the inertias unbiased), left out when it is not in the data."""
    rng = np.random.default_rng(31)
    kg = 0.03  # 2.5 % of J w^2 at the first line (2 Hz)
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=45, periods=None, rng=rng)
    G_kg = model_frf({**PAPER.as_dict(), "k_ground": kg}, 1.0, F_PAPER, OUT2)
    G0 = model_frf(PAPER.as_dict(), 1.0, F_PAPER, OUT2)
    with_kg = FRFData(f=data.f, outputs=data.outputs, G=data.G - G0 + G_kg, cov=data.cov, dof=None)
    plain = fit_two_mass(with_kg, 1.0)
    r = fit_two_mass(with_kg, 1.0, estimate_ground=None)
    assert plain.cost - r.cost > 5  # the likelihood ratio's threshold (known noise: a = 1)
    assert "k_ground" in r.names and abs(r.k_ground - kg) < 4 * r.stddev["k_ground"]
    sd = np.array([r.stddev[n] for n in FIT_NAMES])
    assert np.all(np.abs(_vec(r.params) - _vec(PAPER)) < 4 * sd)
    t = r.fit_table()
    assert t["motor_ground_stiffness"] == pytest.approx(r.k_ground) and t["motor_ground_stiffness_stddev"] > 0
    np.testing.assert_allclose(r.model(), model_frf({**r.params.as_dict(), "k_ground": r.k_ground}, 1.0, F_PAPER, OUT2))
    assert "k_ground" not in fit_two_mass(data, 1.0, estimate_ground=None).names
    fixed = fit_two_mass(with_kg, 1.0, fix={"k_ground": kg})
    assert fixed.k_ground == kg and fixed.fixed == {"k_ground": kg}


def test_sandwich_covariance_is_right_when_the_weights_are_wrong():
    """Weights off by a factor 4 at every other line (as noise weights are where distortion adds to
    the noise): the weighted fit stays consistent, and as a BLA (cov_noise given: weights) its
    reported stddev (residual-based sandwich) matches the Monte Carlo spread; the naive inverse does not."""
    from dataclasses import replace

    rng = np.random.default_rng(41)
    runs = 80
    wrong = np.where(np.arange(len(F_PAPER)) % 2 == 0, 4.0, 0.25)[:, None, None]
    est, sds = [], []
    for _ in range(runs):
        data, C = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=30, periods=None, rng=rng)
        bla = replace(data, cov=C, cov_noise=C * wrong)
        r = fit_two_mass(bla, 1.0)
        assert r.method == "ml-bla"
        est.append(_vec(r.params))
        sds.append([r.stddev[n] for n in FIT_NAMES])
    est, sds = np.array(est), np.array(sds)
    spread = est.std(axis=0, ddof=1)
    ratio = np.median(sds, axis=0) / spread
    tol = 4 / math.sqrt(2 * runs)
    assert np.all(np.abs(ratio - 1) < tol + 0.1), ratio  # + the residual estimator's O(n/N) and median bias
    z = (est - _vec(PAPER)) / sds
    assert np.all(np.abs(z.mean(axis=0)) < 4 / math.sqrt(runs)), z.mean(axis=0)
    # the covariance the weights alone imply understates the spread by about 40 %
    data, C = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=30, periods=None, rng=rng)
    alone = fit_two_mass(replace(data, cov=C * wrong), 1.0)
    assert np.all(np.array([alone.stddev[n] for n in FIT_NAMES]) / spread < 0.75)


def test_sandwich_variance_is_unbiased_where_few_lines_carry_a_parameter():
    """14 log-spaced lines: a few lines carry D_M and J_M (high leverage), whose residuals the fit
    shrinks. With the leverage correction the mean reported variance over 200 runs matches the
    Cramer-Rao variance of the true noise (which the spread attains); the uncorrected White
    estimator gives 0.67 of it for D_M here."""
    from dataclasses import replace

    rng = np.random.default_rng(7)
    f = np.geomspace(3.0, 250.0, 14)
    runs = 200
    var = []
    for _ in range(runs):
        data, C = synthetic_frf(PAPER, f, OUT2, snr_db=50, periods=None, rng=rng)
        r = fit_two_mass(replace(data, meta={**data.meta, "estimator": "periodic"}), 1.0)
        assert r.covariance == "sandwich"
        var.append([r.stddev[n] ** 2 for n in FIT_NAMES])
    crb = np.diag(cramer_rao(PAPER, f, C, OUT2))[: len(FIT_NAMES)]
    ratio = np.mean(var, axis=0) / crb
    assert np.all(np.abs(ratio - 1) < 0.1), ratio


# ------------------------------------------------------------------ sample-covariance statistics
@pytest.mark.parametrize("n,p", [(5, 1), (9, 2), (11, 3)])
def test_sml_factors_match_complex_wishart(n, p):
    rng = np.random.default_rng(10 + n)
    T = 40000
    X = (rng.standard_normal((T, n, p)) + 1j * rng.standard_normal((T, n, p))) / math.sqrt(2)
    S = np.einsum("tki,tkj->tij", X.conj(), X) / n
    Si = np.linalg.inv(S)
    a_mc = np.real(np.trace(Si, axis1=1, axis2=2)) / p
    b_mc = np.real(np.trace(Si @ Si, axis1=1, axis2=2)) / p
    a, b = sml_factors(n, p)
    # tolerances: 5 standard errors of the Monte Carlo means
    assert abs(a_mc.mean() - a) < 5 * a_mc.std() / math.sqrt(T)
    assert abs(b_mc.mean() - b) < 5 * b_mc.std() / math.sqrt(T)


def test_sml_needs_enough_dof():
    with pytest.raises(InputError, match="dof"):
        sml_factors(3, 2)


# ------------------------------------------------------------------ point estimates
@pytest.mark.parametrize("p,f", [(PAPER, F_PAPER), (COBOT, F_COBOT)])
@pytest.mark.parametrize("outputs", [OUT2, OUT3, ("theta_m",), ("theta_l", "tau_s")])
def test_recovers_parameters_from_automatic_start(p, f, outputs):
    data, _ = synthetic_frf(p, f, outputs, snr_db=80.0, periods=None, rng=np.random.default_rng(1))
    r = fit_two_mass(data, p.R)
    assert r.converged
    # the start comes from the data, not from the truth
    assert np.max(np.abs(_vec(r.initial) / _vec(p) - 1)) > 1e-3
    est, true = _vec(r.params), _vec(p)
    sd = np.array([r.stddev[n] for n in FIT_NAMES])
    assert np.all(np.abs(est - true) < 6 * sd), (est, true, sd)
    assert np.all(sd < 1e-3 * np.abs(true))
    assert r.params.R == p.R
    assert 0.8 < r.normalized_cost < 1.2
    assert min(r.fit_percent.values()) > 99.0


def test_robustness_grid_small():
    """Delay 0-3 samples, fs 1-20 kHz, line SNR 20-60 dB: converges from the automatic start."""
    rng = np.random.default_rng(7)
    for fs, delay, snr in [(1000, 3, 20), (20000, 0, 60), (10000, 1, 20), (2000, 2, 40), (5000, 3, 60)]:
        for p0 in (PAPER_TABLE1, COBOT):
            p = p0.replace(delay=delay / fs)
            fr = math.sqrt(p.K / p.J_L + p.K / (p.R**2 * p.J_M)) / (2 * math.pi)
            f = np.arange(1.0, min(fs / 4, 8 * fr), 1.0)
            data, _ = synthetic_frf(p, f, OUT2, snr_db=snr, periods=8, rng=rng)
            r = fit_two_mass(data, p.R)
            est, true = _vec(r.params), _vec(p)
            sd = np.array([r.stddev[n] for n in FIT_NAMES])
            ok = (np.abs(est - true) < 6 * sd) | (sd == 0)
            assert ok.all(), (fs, delay, snr, est, true, sd)


def test_fix_and_no_delay():
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(3))
    r = fit_two_mass(data, 1.0, fix={"K": 93.6137})
    assert r.params.K == 93.6137 and r.stddev["K"] == 0.0 and "K" not in r.names
    assert r.fixed == {"K": 93.6137}
    assert r.cov.shape == (5, 5)
    r0 = fit_two_mass(data, 1.0, estimate_delay=False)
    assert r0.params.delay == 0.0 and "delay" not in r0.names
    # leaving out a real delay of 1.5 samples biases the damping and the cost shows it
    assert r0.normalized_cost > 3
    assert any("normalized cost" in w for w in r0.warnings)


def test_negative_delay_estimate_is_fixed_at_zero():
    p = PAPER_TABLE1  # no delay
    rng = np.random.default_rng(4)
    seen = 0
    for _ in range(6):
        data, _ = synthetic_frf(p, F_PAPER, OUT2, snr_db=30, periods=10, rng=rng)
        r = fit_two_mass(data, 1.0)
        assert r.params.delay >= 0
        if "delay" not in r.names:
            seen += 1
            assert r.fixed["delay"] == 0.0
    assert seen >= 1  # about half the realizations estimate tau < 0


# ------------------------------------------------------------------ calibration (small Monte Carlo)
@pytest.mark.parametrize("periods", [10, None])
def test_reported_stddev_matches_monte_carlo(periods):
    rng = np.random.default_rng(20 if periods else 21)
    runs = 120
    est, sds, costs = [], [], []
    for _ in range(runs):
        data, C = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=30, periods=periods, rng=rng)
        r = fit_two_mass(data, 1.0)
        est.append(_vec(r.params))
        sds.append([r.stddev[n] for n in FIT_NAMES])
        costs.append(r.cost)
    est, sds = np.array(est), np.array(sds)
    z = (est - _vec(PAPER)) / sds
    # the std of z is 1 within its sampling error 1/sqrt(2 runs) (4 sigma)
    tol = 4 / math.sqrt(2 * runs)
    assert np.all(np.abs(z.std(axis=0, ddof=1) - 1) < tol), z.std(axis=0, ddof=1)
    # no bias beyond the sampling error of the mean (4 sigma)
    assert np.all(np.abs(z.mean(axis=0)) < 4 / math.sqrt(runs)), z.mean(axis=0)
    coverage = np.mean(np.abs(z) < 1.96, axis=0)
    assert np.all(coverage > 0.95 - 4 * math.sqrt(0.95 * 0.05 / runs))
    # expected cost
    mean, sd = expected_cost(len(F_PAPER), 2, len(FIT_NAMES), data.dof)
    assert abs(np.mean(costs) - mean) < 4 * sd / math.sqrt(runs)
    assert 0.6 < np.std(costs) / sd < 1.4
    # efficiency: spread against the Cramer-Rao bound of the true noise; SML loses sqrt(b)/a
    crb = np.sqrt(np.diag(cramer_rao(PAPER, F_PAPER, C, OUT2)))
    a, b = sml_factors(data.dof, 2)
    ratio = est.std(axis=0, ddof=1) / (crb * math.sqrt(b) / a)
    assert np.all(np.abs(ratio - 1) < tol), ratio


def test_residual_p_values_are_uniform_for_an_adequate_model():
    data, _ = synthetic_frf(COBOT, np.arange(1.0, 400.0, 0.5), OUT3, snr_db=40, periods=8, rng=np.random.default_rng(8))
    r = fit_two_mass(data, COBOT.R)
    pv = r.residual_check.p_value
    n = len(pv)
    for level in (0.05, 0.2, 0.5):
        assert abs(np.mean(pv < level) - level) < 4 * math.sqrt(level * (1 - level) / n)
    assert abs(r.residual_check.lag1_z) < 4
    assert r.residual_check.adequate and not r.warnings


# ------------------------------------------------------------------ adequacy and identifiability warnings
def test_unmodelled_resonance_is_flagged():
    rng = np.random.default_rng(9)
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=40, periods=10, rng=rng)
    # a lightly damped extra mode at 120 Hz the two-mass model does not have
    s = 2j * np.pi * data.f
    w0, z0 = 2 * np.pi * 120, 0.02
    extra = 1 + 0.15 * (s**2) / (s**2 + 2 * z0 * w0 * s + w0**2)
    bad = FRFData(f=data.f, outputs=data.outputs, G=data.G * extra[:, None], cov=data.cov, dof=data.dof)
    r = fit_two_mass(bad, 1.0)
    assert r.normalized_cost > 2
    flagged = np.array(r.residual_check.flagged_hz)
    assert len(flagged) and np.any(np.abs(flagged - 120) < 10)
    assert not r.residual_check.adequate
    assert any("unmodelled" in w for w in r.warnings)


def test_no_lines_near_resonance_warns():
    # band below the anti-resonance (20 Hz) and resonance (40 Hz): still determined at 40 dB, with a warning
    data, _ = synthetic_frf(PAPER, np.arange(1.0, 16.0, 0.5), OUT2, snr_db=40, periods=None, rng=np.random.default_rng(2))
    r = fit_two_mass(data, 1.0)
    assert any("resonance at" in w for w in r.warnings) and any("anti-resonance" in w for w in r.warnings)
    sd = np.array([r.stddev[n] for n in FIT_NAMES])
    assert np.all(np.abs(_vec(r.params) - _vec(PAPER)) < 6 * sd)
    # a band far below at 20 dB: not identifiable, said so by warnings or by an error, never silently
    for seed in range(3):
        data, _ = synthetic_frf(PAPER, np.arange(1.0, 6.0, 0.5), OUT2, snr_db=20, periods=None,
                                rng=np.random.default_rng(seed))
        try:
            r = fit_two_mass(data, 1.0)
        except ConvergenceError as exc:
            assert "not identifiable" in str(exc) and "--fix" in str(exc)
            continue
        assert any("poorly identifiable" in w for w in r.warnings)
        assert any("almost fully correlated" in w for w in r.warnings)


def test_not_converged_is_an_error():
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(5))
    with pytest.raises(ConvergenceError, match="did not converge"):
        fit_two_mass(data, 1.0, max_nfev=1, multistart=False)


# ------------------------------------------------------------------ bad input
def test_bad_inputs():
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(6))
    with pytest.raises(InputError, match="gear ratio"):
        fit_two_mass(data, 0.0)
    with pytest.raises(InputError, match="unknown parameter 'Q'"):
        fit_two_mass(data, 1.0, fix={"Q": 1.0})
    with pytest.raises(InputError, match="K = -1"):
        fit_two_mass(data, 1.0, fix={"K": -1})
    cov = data.cov.copy()
    cov[7] = 0
    with pytest.raises(InputError, match=r"covariance at 9 Hz"):
        fit_two_mass(FRFData(f=data.f, outputs=data.outputs, G=data.G, cov=cov, dof=9), 1.0)
    singular = np.ones_like(data.cov) * data.cov[:, :1, :1]
    with pytest.raises(InputError, match="not positive definite"):
        fit_two_mass(FRFData(f=data.f, outputs=data.outputs, G=data.G, cov=singular, dof=9), 1.0)
    with pytest.raises(InputError, match="dof = 2"):
        fit_two_mass(FRFData(f=data.f, outputs=data.outputs, G=data.G, cov=data.cov, dof=2), 1.0)


def test_parse_fix():
    assert parse_fix(["K=93.6", " delay = 1e-4"]) == {"K": 93.6, "delay": 1e-4}
    for bad, msg in [("K", "NAME=VALUE"), ("X=1", "unknown parameter"), ("K=abc", "not a number")]:
        with pytest.raises(InputError, match=msg):
            parse_fix([bad])


# ------------------------------------------------------------------ parameter file
def test_paramfile_round_trip():
    data, _ = synthetic_frf(COBOT, F_COBOT, OUT3, snr_db=40, periods=10, rng=np.random.default_rng(11))
    r = fit_two_mass(data, COBOT.R, fix={"D_M": 4e-4})
    pf = r.to_paramfile({"tool": "twomass-sysid", "inputs": []})
    text = dumps_params(pf)
    back = loads_params(text)
    assert back.R == 100.0
    assert set(back.parameters) == set(FIT_NAMES) and set(back.stddev) == set(FIT_NAMES)
    assert back.two_mass().K == pytest.approx(r.params.K, rel=1e-15)
    assert back.stddev["D_M"] == 0.0
    fit = back.tables["fit"]
    assert fit["dof"] == 9 and fit["fixed"] == {"D_M": 4e-4}
    assert fit["normalized_cost"] == pytest.approx(r.normalized_cost)
    assert set(fit["fit_percent"]) == set(OUT3)
    corr = back.tables["correlation"]
    assert corr["names"] == list(r.names)
    m = np.array(corr["matrix"])
    np.testing.assert_allclose(np.diag(m), 1.0)
    np.testing.assert_allclose(m, m.T)
    lo, hi = r.interval95()["K"]
    assert lo < r.params.K < hi


# ------------------------------------------------------------------ end to end on bench-simulator logs
import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
from pathlib import Path  # noqa: E402

from sysid.fileio import write_csv, write_toml  # noqa: E402

SYSID = [sys.executable, "-c", "import sysid_cli; sysid_cli.main()"]
COBOT_SIM = TwoMassParams(J_M=1.0e-4, J_L=1.0, D_M=3e-4, D_L=1.5, K=1.0e4, R=100.0)


def _run(args, cwd):
    """The installed entry point in a subprocess: exit code and stderr as a user sees them."""
    return subprocess.run(SYSID + [str(a) for a in args], cwd=cwd, capture_output=True, text=True, timeout=120)


def _invoke(args, cwd, monkeypatch):
    """The typer app in-process (faster); InputError surfaces as ``result.exception``."""
    from typer.testing import CliRunner

    import sysid_cli as cli

    monkeypatch.chdir(cwd)
    return CliRunner().invoke(cli.app, [str(a) for a in args])


def _paper_log(folder: Path, rms: float = 0.5, seed: int = 1) -> Path:
    from sysid.excitation import design_multisine
    from sysid.simulator import multisine_run, paper_bench

    ms = design_multisine(10000.0, 10000, 1.0, 300.0, spacing="log", n_lines=150, rms=rms, seed=seed)
    sl = multisine_run(paper_bench(seed=seed), ms, periods=8, transient_periods=1, realizations=2)
    write_csv(folder / "paper.csv", sl.frame)
    write_toml(folder / "paper.toml", sl.meta)
    return folder / "paper.csv"


def _cobot_vendor_log(folder: Path, rms: float = 0.3, seed: int = 2) -> tuple[Path, list[str]]:
    from sysid.excitation import design_multisine
    from sysid.simulator import cobot_bench, multisine_run, vendor_frame

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=rms, seed=seed)
    cfg = cobot_bench(fs=2000.0, seed=seed, plant=COBOT_SIM, curve=None)
    sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=2)
    frame, signals = vendor_frame(sl.frame, angle_unit="deg")
    meta = {k: v for k, v in sl.meta.items() if k != "signals"}  # the mapping comes from --map
    write_csv(folder / "joint3.csv", frame)
    write_toml(folder / "joint3.toml", meta)
    maps = []
    for sig, col in signals.items():
        maps += ["--map", f"{sig}={col}"]
    return folder / "joint3.csv", maps


@pytest.fixture(scope="module")
def paper_log(tmp_path_factory):
    return _paper_log(tmp_path_factory.mktemp("paper"))


@pytest.fixture(scope="module")
def cobot_log(tmp_path_factory):
    return _cobot_vendor_log(tmp_path_factory.mktemp("cobot"))


def _check_bounds(values: dict, truth: TwoMassParams):
    for n, tol in (("J_M", 0.01), ("J_L", 0.01), ("K", 0.01), ("D_M", 0.10), ("D_L", 0.10)):
        assert abs(values[n] / getattr(truth, n) - 1) < tol, (n, values[n], getattr(truth, n))


def test_cli_paper_bench_acceptance(paper_log):
    from sysid.params import read_params

    log = paper_log
    tmp_path = log.parent
    before = log.read_bytes()
    r = _run(["fit", log.name, "--out", "p.toml", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    doc = json.loads(r.stdout)
    assert {"parameters", "stddev", "R", "fit"} <= set(doc)
    assert doc["R"] == 1.0
    _check_bounds(doc["parameters"], PAPER_TABLE1)
    # ZOH (half a sample) + 1 sample actuation + ~1 sample of current-loop lag (1.5 kHz): the delay
    # holds all of it unless the lag is estimated (kept when the data call for it)
    lag = doc["fit"].get("actuator_lag", 0.0)
    assert 2.0e-4 < doc["parameters"]["delay"] + lag < 3.0e-4
    if lag:
        assert abs(lag - 1 / (2 * math.pi * 1500)) < 0.1e-4 and abs(doc["parameters"]["delay"] - 1.5e-4) < 0.1e-4
    assert doc["fit"]["friction"]["compensated"]
    pf = read_params(tmp_path / "p.toml")
    assert pf.provenance["inputs"][0]["file"] == "paper.csv" and len(pf.provenance["inputs"][0]["sha256"]) == 64
    assert pf.stddev.keys() == pf.parameters.keys()
    assert "normalized cost" in r.stderr and "95 % interval" in r.stderr
    assert log.read_bytes() == before


def test_cli_cobot_vendor_log_acceptance(cobot_log, monkeypatch):
    log, maps = cobot_log
    tmp_path = log.parent
    r = _invoke(["fit", log.name, *maps, "--out", "j3.toml", "--json", "--quiet"], tmp_path, monkeypatch)
    assert r.exit_code == 0, r.exception
    assert r.stderr == ""
    doc = json.loads(r.stdout)
    assert doc["R"] == 100.0  # from the sidecar's [experiment]
    _check_bounds(doc["parameters"], COBOT_SIM)


def test_coulomb_friction_is_the_damping_bias_and_is_compensated(tmp_path):
    """Coulomb friction F_c sign(v) seen through a linear fit is viscous damping: for a Gaussian
    velocity its best linear approximation (Bussgang) is F_c sqrt(2/pi) / sigma_v. A linearly spaced
    multisine of many lines gives a nearly Gaussian velocity (a log-spaced one does not: its few large
    low lines make the excess about 25 % larger)."""
    from sysid.excitation import design_multisine
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log
    from sysid.simulator import Friction, cobot_bench, multisine_run

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="linear", n_lines=120, rms=0.3, seed=2)
    fric = Friction(coulomb=0.02, smoothing_velocity=0.02)
    cfg = cobot_bench(fs=2000.0, seed=2, plant=COBOT_SIM, curve=None, motor_friction=fric)
    sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=2)
    write_csv(tmp_path / "lin.csv", sl.frame)
    write_toml(tmp_path / "lin.toml", sl.meta)
    lg = read_log(tmp_path / "lin.csv")
    raw = fit_logs([lg], 100.0, friction=False)
    comp = fit_logs([lg], 100.0)
    fr = comp.friction
    assert fr.compensated and fr.coulomb > 10 * fr.stddev
    assert abs(fr.coulomb - 0.02) < 4 * fr.stddev + 0.02 * 0.02  # the bench's Coulomb level
    excess = raw.params.D_M - COBOT_SIM.D_M
    assert excess == pytest.approx(fr.d_equivalent, rel=0.1)
    assert abs(comp.params.D_M / COBOT_SIM.D_M - 1) < 0.05
    assert abs(raw.params.D_M / COBOT_SIM.D_M - 1) > 1.0  # without compensation D_M more than doubles
    assert comp.method.endswith("+coulomb") and comp.stddev["D_M"] > 0


def test_cli_fit_frf_csv_and_bad_input(tmp_path, monkeypatch):
    from dataclasses import replace

    from sysid.frfio import write_frf_csv

    data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(12))
    write_frf_csv(tmp_path / "withR.csv", data)
    r = _invoke(["fit", "withR.csv", "--out", "w.toml", "--json", "--quiet"], tmp_path, monkeypatch)
    assert r.exit_code == 0 and json.loads(r.stdout)["R"] == 1.0  # R from the FRF file
    data = replace(data, meta={})
    write_frf_csv(tmp_path / "frf.csv", data)
    # as the user sees it: one line, exit code 2, nothing written
    r = _run(["fit", "frf.csv", "--out", "f.toml", "--json", "--quiet"], tmp_path)
    assert r.returncode == 2 and "--gear-ratio" in r.stderr and r.stderr.count("\n") == 1
    assert r.stderr.startswith("sysid: error: ") and r.stdout == ""
    assert not (tmp_path / "f.toml").exists()
    r = _invoke(["fit", "frf.csv", "--gear-ratio", "1", "--fix", "K=93.6137", "--out", "f.toml", "--json", "--quiet"],
                tmp_path, monkeypatch)
    assert r.exit_code == 0, r.exception
    doc = json.loads(r.stdout)
    direct = fit_two_mass(data, 1.0, fix={"K": 93.6137})
    for n in FIT_NAMES:
        assert doc["parameters"][n] == pytest.approx(getattr(direct.params, n), rel=1e-6)
    assert doc["stddev"]["K"] == 0.0 and doc["fit"]["fixed"] == {"K": 93.6137}
    for args, msg in [
        (["fit", "frf.csv", "--gear-ratio", "1", "--fix", "Q=2"], "unknown parameter 'Q'"),
        (["fit", "frf.csv", "--gear-ratio", "1", "--out", "frf.csv"], "overwrite an input"),
        (["fit", "nope.csv", "--gear-ratio", "1"], "nope.csv"),
        (["fit", "frf.csv", "--gear-ratio", "1", "--no-delay", "--fix", "delay=1e-4"], "--no-delay"),
        (["fit", "frf.csv", "withR.csv", "--gear-ratio", "1"], "one FRF CSV"),
    ]:
        r = _invoke(args, tmp_path, monkeypatch)
        assert isinstance(r.exception, InputError), (args, r.exception)
        assert msg in str(r.exception) and "\n" not in str(r.exception)


def test_actuator_lag_estimated_when_asked():
    """A current loop 1 / (1 + s lag) is a delay in phase but droops in magnitude: unmodelled it biases
    the fit at high SNR (and the cost says so); estimated, it is recovered with its stddev."""
    data, _ = synthetic_frf(PAPER, F_PAPER, OUT3, snr_db=50, periods=None, rng=np.random.default_rng(13))
    lag = 1.06e-4
    s = 2j * np.pi * data.f
    lagged = FRFData(f=data.f, outputs=data.outputs, G=data.G / (1 + s * lag)[:, None], cov=data.cov, dof=None)
    plain = fit_two_mass(lagged, 1.0)
    assert plain.cost > plain.expected_cost + 6 * plain.cost_std and any("normalized cost" in w for w in plain.warnings)
    r = fit_two_mass(lagged, 1.0, estimate_lag=True)
    assert "lag" in r.names and abs(r.lag - lag) < 5 * r.stddev["lag"]
    assert abs(r.params.delay - PAPER.delay) < 5 * r.stddev["delay"]
    sd = np.array([r.stddev[n] for n in FIT_NAMES])
    assert np.all(np.abs(_vec(r.params) - _vec(PAPER)) < 5 * sd)
    assert 0.85 < r.normalized_cost < 1.15
    table = r.fit_table()
    assert table["actuator_lag"] == pytest.approx(r.lag) and table["actuator_lag_stddev"] > 0
    # a known lag can be fixed instead
    rf = fit_two_mass(lagged, 1.0, fix={"lag": lag})
    assert rf.fixed == {"lag": lag} and rf.lag == lag and 0.85 < rf.normalized_cost < 1.15


def test_load_friction_is_compensated_in_the_frf(paper_log):
    """The paper bench has load-side Coulomb friction too (1 mN m): it shows as D_L excess of about
    F_c sqrt(2/pi) / sigma_omega_L (log-spaced multisine: not Gaussian, up to ~25 % more); it is taken
    out of the FRF as F_c G_dL H (H the FRF of sign(omega_L))."""
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log

    lg = read_log(paper_log)
    raw = fit_logs([lg], 1.0, friction=False)
    comp = fit_logs([lg], 1.0)
    load = comp.friction_load
    assert load is not None and load.compensated and load.coulomb > 5 * load.stddev
    assert abs(load.coulomb - 0.001) < 4 * load.stddev + 0.1 * 0.001
    excess = raw.params.D_L - PAPER_TABLE1.D_L
    assert 0.8 < excess / load.d_equivalent < 1.5
    assert abs(comp.params.D_L - PAPER_TABLE1.D_L) < abs(excess) / 3
    assert comp.method.endswith("+coulomb+coulomb-load")
    assert comp.fit_table()["friction_load"]["coulomb_l"] == pytest.approx(load.coulomb)


@pytest.mark.parametrize("p,fs", [(PAPER_TABLE1, 1000.0), (COBOT, 2000.0)])
def test_sampled_frf_is_the_zoh_discretization(p, fs):
    """Poisson sum of the hold against the exact ZOH discretization of the state space (scipy)."""
    from scipy.signal import cont2discrete

    A, B, C, D = state_space(p)
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B[:, :1], C, D[:, :1]), 1 / fs, method="zoh")
    f = np.array([0.5, 7.0, 33.0, 120.0, 0.3 * fs])
    d = 2  # whole samples of delay before the hold
    z = np.exp(2j * np.pi * f / fs)
    H = ss_frf(Ad, Bd, Cd, Dd, z)[:, :, 0] * (z ** -d)[:, None]
    from sysid.twomass import sampled_frf

    G = sampled_frf({**p.as_dict(), "delay": d / fs}, p.R, f, fs, OUT3)
    # the neglected aliases (|k| > 6) fall off as 1/k^3
    np.testing.assert_allclose(G, H, rtol=3e-4)


# ------------------------------------------------------------------ torques of known shape (friction, cogging)
def test_plant_frf_from_the_load_matches_the_disturbance_transfer_functions():
    """plant_frf(source="load") against eqs. 6, 7, 13 of the model module and, with a spring to
    ground, against the impedance matrix solved directly; its Jacobian against finite differences."""
    from sysid.model import g_thl_dl, g_thm_dl, g_ts_dl
    from sysid.twomass import plant_frf

    f = np.array([0.5, 3.0, 20.0, 40.0, 150.0])
    s = 2j * np.pi * f
    for p in (PAPER, COBOT):
        G = plant_frf(p.as_dict(), p.R, f, OUT3, source="load")
        np.testing.assert_allclose(G, np.column_stack([g_thm_dl(p, s), g_thl_dl(p, s), g_ts_dl(p, s)]), rtol=1e-10)
        kg = 0.02 * p.K / p.R**2
        v = {**p.as_dict(), "k_ground": kg}
        G = plant_frf(v, p.R, f, OUT3, source="load")
        for k, sk in enumerate(s):
            Z = np.array([[p.J_M * sk**2 + p.D_M * sk + kg + p.K / p.R**2, -p.K / p.R],
                          [-p.K / p.R, p.J_L * sk**2 + p.D_L * sk + p.K]])
            th = np.linalg.solve(Z, np.array([0.0, -1.0]))  # d_L opposes the load
            np.testing.assert_allclose(G[k], [th[0], th[1], p.K * (th[0] / p.R - th[1])], rtol=1e-9)
        _, dG = plant_frf(v, p.R, f, OUT3, source="load", jacobian=True)
        for name in FIT_NAMES[:5] + ("k_ground",):
            h = 1e-6 * abs(v[name])
            fd = (plant_frf({**v, name: v[name] + h}, p.R, f, OUT3, source="load")
                  - plant_frf({**v, name: v[name] - h}, p.R, f, OUT3, source="load")) / (2 * h)
            np.testing.assert_allclose(dG[name], fd, rtol=1e-6, atol=1e-9 * np.abs(fd).max(), err_msg=name)


def _friction_like_H(rng, f):
    """A measured-FRF-like H of a friction signal: a damping-like part plus a realization's pattern."""
    g = model_frf(PAPER.as_dict(), 1.0, f, ("theta_m",))[:, 0]
    s = 2j * np.pi * f
    return 2.0 * s * g + 0.3 * np.abs(s * g) * (rng.standard_normal(len(f)) + 1j * rng.standard_normal(len(f)))


def test_torque_coefficients_are_fitted_with_calibrated_uncertainty():
    """Data = model - P_M H c (Coulomb friction through its measured FRF): over 60 noise realizations
    the fit recovers c and the plant without bias, and the reported stddevs match the spread."""
    from dataclasses import replace

    from sysid.torque_terms import TorqueTerm
    from sysid.twomass import plant_frf

    rng = np.random.default_rng(51)
    H = _friction_like_H(rng, F_PAPER)
    c_true = 0.004
    P = plant_frf(PAPER.as_dict(), 1.0, F_PAPER, OUT2)
    runs = 60
    est, sds = [], []
    for _ in range(runs):
        data, _ = synthetic_frf(PAPER, F_PAPER, OUT2, snr_db=35, periods=10, rng=rng)
        data = replace(data, G=data.G - P * (H * c_true)[:, None])
        term = TorqueTerm.at_lines("motor", ("coulomb_m",), [0.5 * c_true], F_PAPER, H[:, None])
        r = fit_two_mass(data, 1.0, friction=[term])
        est.append(list(_vec(r.params)) + [r.torques["coulomb_m"][0]])
        sds.append([r.stddev[n] for n in FIT_NAMES] + [r.torques["coulomb_m"][1]])
    est, sds = np.array(est), np.array(sds)
    z = (est - np.append(_vec(PAPER), c_true)) / sds
    tol = 4 / math.sqrt(2 * runs)
    assert np.all(np.abs(z.std(axis=0, ddof=1) - 1) < tol), z.std(axis=0, ddof=1)
    assert np.all(np.abs(z.mean(axis=0)) < 4 / math.sqrt(runs)), z.mean(axis=0)
    # without the torque in the model the same data put the friction into the damping
    plain = fit_two_mass(data, 1.0)
    assert abs(plain.params.D_M - PAPER.D_M) > 5 * plain.stddev["D_M"]


def test_cogging_is_recovered_from_a_cobot_log_and_bad_orders_are_refused(tmp_path, monkeypatch):
    """The cobot bench's 8th-order cogging (2 mN m, -A sin(8 theta_M) on the drive, i.e. a resisting
    +A sin) comes back within its stddev when the order is given, and the scan finds it."""
    from sysid.excitation import design_multisine
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log
    from sysid.scans import COGGING_SCAN_MAX
    from sysid.simulator import cobot_bench, multisine_run

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.3, seed=4)
    cfg = cobot_bench(fs=2000.0, seed=4, plant=COBOT_SIM, curve=None)
    sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=2)
    write_csv(tmp_path / "cog.csv", sl.frame)
    write_toml(tmp_path / "cog.toml", sl.meta)
    log = read_log(tmp_path / "cog.csv")
    r = fit_logs([log], 100.0, cogging_orders=(8,))
    (a, sa), (b, sb) = r.torques["cogging8_sin"], r.torques["cogging8_cos"]
    assert abs(a - cfg.ripple_amplitude) < 4 * sa and abs(b) < 4 * sb
    assert r.fit_table()["torques"]["cogging8_sin"]["stddev"] == pytest.approx(sa)
    # the scan (default) finds the order itself and gives the same torque
    found = fit_logs([log], 100.0)
    assert found.cogging_scan["found"] == [8] and found.cogging_scan["tried"][-1] == COGGING_SCAN_MAX
    assert found.fit_table()["cogging_scan"]["found"] == [8] and "cogging-scan" in found.method
    assert found.torques["cogging8_sin"][0] == pytest.approx(a, abs=sa) and abs(found.torques["cogging8_cos"][0]) < 4 * sb
    assert not any(n.startswith("cogging") for n in fit_logs([log], 100.0, scan_cogging=False).torques)
    # two logs of the same design (other phases) combine: the scan runs on their four realizations
    ms2 = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.3, seed=5)
    sl2 = multisine_run(cobot_bench(fs=2000.0, seed=5, plant=COBOT_SIM, curve=None), ms2, periods=8, transient_periods=1,
                        realizations=2)
    write_csv(tmp_path / "cog2.csv", sl2.frame)
    write_toml(tmp_path / "cog2.toml", sl2.meta)
    both = fit_logs([log, read_log(tmp_path / "cog2.csv")], 100.0)
    assert both.cogging_scan["found"] == [8] and both.frf.meta["realizations"] == 4
    assert abs(both.torques["cogging8_sin"][0] - cfg.ripple_amplitude) < 4 * both.torques["cogging8_sin"][1]
    res = _run(["fit", "cog.csv", "--out", "scan.toml"], tmp_path)
    assert res.returncode == 0 and "cogging scan: orders 1-24 per motor revolution tried" in res.stderr, res.stderr
    assert "found: 8" in res.stderr and "cogging order 8:" in res.stderr
    for args, what in ((["--cogging", "0"], "positive order"), (["--cogging", "6"], "needs logs")):
        frf_csv = tmp_path / "x.frf.csv"
        if what == "needs logs":
            from sysid.frfio import write_frf_csv

            write_frf_csv(frf_csv, synthetic_frf(PAPER, F_PAPER, OUT2, rng=np.random.default_rng(1))[0])
        target = frf_csv if what == "needs logs" else tmp_path / "cog.csv"
        res = _run(["fit", target, "--gear-ratio", "100", *args, "--out", "o.toml", "--quiet"], tmp_path)
        assert res.returncode == 2 and what in res.stderr and "Traceback" not in res.stderr, res.stderr
        assert not (tmp_path / "o.toml").exists()


def test_torques_on_the_record_bins_leave_no_inertia_bias_on_a_quiet_cobot_bench(tmp_path, monkeypatch):
    """A quiet cobot bench (fine encoders, little current noise) with Coulomb friction and 8th-order
    cogging: the motor drifts, so neither torque is periodic, and their content in the bins around
    a line reaches the outputs through the plant, which at the lowest lines changes steeply from
    bin to bin. With the torques' FRFs taken at the lines alone J_M came out 1.5 stddev high; on
    the record's bins (the last fit) it is within half a stddev. The other parameters are held to
    3 stddev: their z-values are noise (seeds 5-10: rms 1.1 for J_L and D_L with the angles' noise
    estimated on their second differences; before that, 3 of those 6 seeds had one beyond 0.75,
    up to 2.2)."""
    from sysid import log_fit
    from sysid.excitation import design_multisine
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log
    from sysid.simulator import Friction, cobot_bench, multisine_run

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.3, seed=5)
    cfg = cobot_bench(fs=2000.0, seed=5, plant=COBOT_SIM, curve=None, current_noise=1e-5, counts_m=2**40, counts_l=2**40,
                      tau_s_noise=1e-4, motor_friction=Friction(coulomb=0.02, smoothing_velocity=0.02))
    sl = multisine_run(cfg, ms, periods=12, transient_periods=4, realizations=2)
    write_csv(tmp_path / "quiet.csv", sl.frame)
    write_toml(tmp_path / "quiet.toml", sl.meta)
    log = read_log(tmp_path / "quiet.csv")
    r = fit_logs([log], 100.0)
    assert r.cogging_scan["found"] == [8] and all(t.exact for t in r.torque_terms)
    z = {n: (getattr(r.params, n) - getattr(COBOT_SIM, n)) / r.stddev[n] for n in ("J_M", "J_L", "D_M", "D_L")}
    assert all(abs(v) < 3.0 for v in z.values()), z
    assert abs(z["J_M"]) < 0.5, z
    monkeypatch.setattr(log_fit, "exact_terms", lambda res: list(res.torque_terms))
    flat = fit_logs([log], 100.0)
    assert (flat.params.J_M - COBOT_SIM.J_M) / flat.stddev["J_M"] > 1.0


@pytest.mark.parametrize("seed", [5, 6])
def test_cogging_scan_finds_nothing_without_cogging_and_a_stribeck_bump_when_there_is_one(tmp_path, seed):
    """The same cobot joint without cogging: the scan over orders 1-24 adds no term (its
    false-alarm rate is 0.2 %). Its motor friction with a strong Stribeck bump (static 0.05 N m
    over Coulomb 0.02 N m below 3 rad/s, between grid points of the scan): the FRF fit keeps a
    Stribeck term and fits its velocity: velocity and height within 10 % (grid points are a factor
    1.8 apart), the Coulomb level within 4 standard deviations. On this bump the height's stddev is
    about half its spread (6 seeds: z-values of rms 2.2; a third without the velocity in the
    fit): 1 % of the crossings are slow (the drive barely beats the static friction, the joint
    nearly sticks), which no function of the velocity models; at 0.3 N m rms 4 % are, and v_s
    came out up to 8 standard deviations low."""
    from sysid.excitation import design_multisine
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log
    from sysid.simulator import Friction, cobot_bench, multisine_run

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.6, seed=seed)
    bump = Friction(coulomb=0.02, static=0.05, stribeck_velocity=3.0, smoothing_velocity=0.02)
    cfg = cobot_bench(fs=2000.0, seed=seed, plant=COBOT_SIM, curve=None, ripple_amplitude=0.0, motor_friction=bump)
    sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=2)
    write_csv(tmp_path / "nocog.csv", sl.frame)
    write_toml(tmp_path / "nocog.toml", sl.meta)
    r = fit_logs([read_log(tmp_path / "nocog.csv")], 100.0)
    assert r.cogging_scan["tried"][0] == 1 and r.cogging_scan["found"] == []
    assert not any(n.startswith("cogging") for n in r.torques)
    dF, sd = r.torques["stribeck_m"]
    fr = r.friction
    assert dF > 5 * sd and fr.compensated and fr.stribeck_velocity_stddev > 0
    assert abs(fr.stribeck_velocity / 3.0 - 1) < 0.1 and abs(dF / 0.03 - 1) < 0.1
    assert abs(fr.coulomb - 0.02) < 4 * fr.stddev
    _check_bounds(r.params.as_dict(), COBOT_SIM)


def test_velocity_stencil_of_the_friction_signals():
    """The fourth-order velocity of a sampled sine is within 0.5 % at 150 Hz, 2 kHz (the central
    difference: 3.7 %); a coarsely quantized angle keeps the central difference."""
    from sysid.friction import angle_quantum, sample_velocity

    fs, f = 2000.0, 150.0
    t = np.arange(400) / fs
    v = sample_velocity(np.sin(2 * np.pi * f * t), 1 / fs, f_max=f)[10:-10]
    assert np.max(np.abs(v / (2 * np.pi * f) - np.cos(2 * np.pi * f * t[10:-10]))) < 0.005
    c = np.gradient(np.sin(2 * np.pi * f * t), 1 / fs)[10:-10]
    assert np.max(np.abs(c / (2 * np.pi * f) - np.cos(2 * np.pi * f * t[10:-10]))) > 0.03
    # a coarse quantum makes the central difference's smaller noise worth more than its accuracy
    q = 2 * np.pi / 2**8
    coarse = np.floor(0.05 * np.sin(2 * np.pi * f * t) / q) * q
    assert angle_quantum(coarse) == pytest.approx(q)
    np.testing.assert_array_equal(sample_velocity(coarse, 1 / fs, f_max=f), np.gradient(coarse, 1 / fs))


def test_stribeck_velocity_derivative_basis():
    """The basis the Stribeck velocity is fitted with is d/d ln v of the shape (central
    difference in ln v), zero at zero velocity and negligible far above v."""
    from sysid.friction import _stribeck_dlnv, stribeck_shapes

    om = np.linspace(-5.0, 5.0, 1001)
    v, h = 0.7, 1e-5
    fd = (stribeck_shapes(om, [v * math.exp(h)])[0] - stribeck_shapes(om, [v * math.exp(-h)])[0]) / (2 * h)
    np.testing.assert_allclose(_stribeck_dlnv(om, v), fd, atol=1e-8)
    assert _stribeck_dlnv(np.array([0.0]), v)[0] == 0.0 and abs(_stribeck_dlnv(np.array([100.0]), v)[0]) < 1e-15


def test_triangle_means_and_friction_kinks():
    """The friction bases of the FRF fit: the triangle mean of sign(omega) in closed form matches
    a fine sub-sampling (with and without the kink), satisfies the double integrator's identity
    theta_(k+1) - 2 theta_k + theta_(k-1) = dt^2 s_k for a velocity that is linear between samples,
    finds a kinked crossing exactly where the linear interpolation is late, and the stencil
    correction at the kink recovers the velocity of a kinked trajectory."""
    from sysid.friction import Kink, _crossings, friction_velocity, sample_velocity, sign_triangle_mean, triangle_mean

    t = np.arange(400) * 0.01
    w = np.sin(3 * t) + 0.3 * np.sin(11 * t + 1)
    for kink in (None, Kink(0.025), Kink(0.02, 0.01, 0.3)):
        np.testing.assert_allclose(sign_triangle_mean(w, kink)[1:-1], triangle_mean(np.sign, w, sub=4000, kink=kink)[1:-1],
                                   atol=3e-4)
    # the friction's V: Theta' = V, V's slope F(0) dt / J at the crossing and F_c dt / J far from it
    kk = Kink(0.02, 0.01, 0.3)
    u, h = np.linspace(-4.0, 4.0, 81), 1e-6
    np.testing.assert_allclose((kk.theta(u + h, 0.5) - kk.theta(u - h, 0.5)) / (2 * h), kk.v(u, 0.5), atol=1e-7)
    assert kk.v(1e-6, 0.5) / 1e-6 == pytest.approx(0.03, rel=1e-4)
    assert (kk.v(40.0, 0.5) - kk.v(39.0, 0.5)) == pytest.approx(0.02, rel=1e-9)
    # double integrator theta'' = sign(omega(t)) for a linear omega (the cubic is then exact),
    # crossing upwards at t_c: theta = -t^2 / 2 + (t - t_c)_+^2, and its sampled second
    # difference (dt = 1) is the triangle mean
    n = 60
    w_lin = np.arange(n) * 0.37 - 11.3
    tc = 11.3 / 0.37
    kk = np.arange(n, dtype=float)
    th = -(kk**2) / 2 + np.maximum(kk - tc, 0.0) ** 2
    np.testing.assert_allclose(th[2:] - 2 * th[1:-1] + th[:-2], sign_triangle_mean(w_lin)[1:-1], atol=1e-12)
    # a crossing with a kink: the slope rises by 0.5 per sample after it
    for tc in (0.1, 0.37, 0.8):
        j = np.arange(-3, 5, dtype=float)
        wv = -2 * (j - tc) + 0.1 * (j - tc) ** 2 + 0.5 * np.maximum(j - tc, 0)
        k, x, _, _, _ = _crossings(wv, Kink(0.25))  # 0.25 per side
        assert k[0] + x[0] - 3 == pytest.approx(tc, abs=1e-3)
        assert k[0] + wv[k[0]] / (wv[k[0]] - wv[k[0] + 1]) - 3 > tc + 0.03  # the linear guess is late
    # the stencil at a kinked trajectory: theta with a slope change of the velocity at t_c
    dt, kink = 1e-3, 0.02  # rad/s per sample (the velocity falls by 0.05 per sample before, 0.03 after)
    tk = np.arange(200) * dt
    tc = 100.3 * dt
    om_true = -50.0 * (tk - tc) + (kink / dt) * np.maximum(tk - tc, 0.0)
    theta = -25.0 * (tk - tc) ** 2 + 0.5 * (kink / dt) * np.maximum(tk - tc, 0.0) ** 2
    plain = sample_velocity(theta, dt, f_max=300.0)
    fixed = friction_velocity(theta, dt, f_max=300.0, kink=Kink(kink / 2))
    near = slice(97, 104)
    assert np.max(np.abs(plain[near] - om_true[near])) > 0.02 * kink
    assert np.max(np.abs(fixed[near] - om_true[near])) < 0.01 * np.max(np.abs(plain[near] - om_true[near]))


def test_friction_velocity_at_rest_does_not_follow_the_rounding_of_the_kink():
    """A quantized angle that stands still (a zero central difference) next to a crossing keeps its
    zero velocity: the stencil correction there is rounding alone. The sign of the velocity, and so
    the friction basis, is the same for kinks 3e-15 apart (it flipped at a third of the samples at
    rest before, and moved a 10-minute log's fit by 0.1 stddev), and the velocity moves by rounding."""
    from sysid.friction import Kink, friction_velocity, sign_triangle_mean

    dt = 1e-4
    t = np.arange(200000) * dt
    rng = np.random.default_rng(3)
    q = 2 * np.pi / 2**16
    theta = 0.01 * np.sin(2 * np.pi * 2.0 * t) + 0.002 * np.sin(2 * np.pi * 37.0 * t + 1.0) + q * rng.normal(size=t.size)
    theta = q * np.round(theta / q)
    for c in (3e-5, 1e-4, 1e-3):
        k0, k1 = Kink(coulomb=c), Kink(coulomb=c * (1 + 3e-15))
        w0, w1 = friction_velocity(theta, dt, 500.0, k0), friction_velocity(theta, dt, 500.0, k1)
        assert np.sum(w0 == 0) > 0.1 * len(w0)  # many samples at rest
        assert np.array_equal(np.sign(w0), np.sign(w1))
        assert np.max(np.abs(w0 - w1)) < 1e-12 * np.max(np.abs(w0))
        np.testing.assert_allclose(sign_triangle_mean(w0, k0), sign_triangle_mean(w1, k1), rtol=0, atol=1e-9)


@pytest.mark.parametrize("seed", [106, 129])
def test_degenerate_stribeck_candidate_is_rejected_not_a_crash(tmp_path, seed):
    """On these paper-bench logs (pure Coulomb friction) the Stribeck scan's best candidate has a
    velocity the motion hardly reaches: its refinement steps are singular or drive the lag to 0.
    The candidate is dropped and the fit completes (it used to raise a math domain error)."""
    from sysid.excitation import design_multisine
    from sysid.log_fit import fit_logs
    from sysid.logs import read_log
    from sysid.simulator import multisine_run, paper_bench

    ms = design_multisine(10000.0, 10000, 1.0, 300.0, spacing="log", n_lines=150, rms=0.5, seed=seed)
    sl = multisine_run(paper_bench(fs=10000.0, seed=seed, delay_samples=1, current_bandwidth=1500.0), ms, periods=8,
                       transient_periods=1, realizations=2)
    write_csv(tmp_path / "p.csv", sl.frame)
    write_toml(tmp_path / "p.toml", sl.meta)
    r = fit_logs([read_log(tmp_path / "p.csv")], 1.0)
    _check_bounds(r.params.as_dict(), PAPER_TABLE1)


def test_bound_from_the_errors_of_runs_matches_the_bound_from_their_covariance():
    """The bound from a sample covariance of Monte Carlo errors (``error_cramer_rao``), corrected
    for the bias of its inverse, against the bound from the errors' true covariance: an offset
    common to every run does not count, and without the correction the bound is n / (n - ny) too
    small (the information n / (n - ny) = 1.29 too large here)."""
    from sysid.likelihood import error_cramer_rao, model_prediction
    from sysid.twomass import fitted_frf

    f = np.geomspace(2.0, 190.0, 60)
    np.testing.assert_allclose(model_prediction(PAPER, f, OUT2, lag=1e-4, fs=5000.0),
                               fitted_frf(PAPER, f, OUT2, lag=1e-4, fs=5000.0))
    G0 = model_frf(PAPER.as_dict(), 1.0, f, OUT2)
    # correlated noise, as a torque noise common to both angles plus sensor noise
    common = 0.02 * np.abs(G0)
    C = np.einsum("ki,kj->kij", common, common).astype(complex) + np.einsum("ki,ij->kij", (0.01 * np.abs(G0)) ** 2, np.eye(2))
    L = np.linalg.cholesky(C)
    info = np.diag(np.linalg.inv(cramer_rao(PAPER, f, C, OUT2)))
    rng = np.random.default_rng(3)
    runs, reps = 10, 200
    ratios = []
    for _ in range(reps):
        w = (rng.standard_normal((runs, len(f), 2)) + 1j * rng.standard_normal((runs, len(f), 2))) / math.sqrt(2)
        E = np.einsum("kij,rkj->rki", L, w) + 0.3 * G0  # the offset is a bias, not an error over the runs
        bound, S = error_cramer_rao(PAPER, f, E, OUT2)
        ratios.append(np.diag(np.linalg.inv(bound)) / info)
    ratios = np.array(ratios)
    mean, se = ratios.mean(axis=0), ratios.std(axis=0, ddof=1) / math.sqrt(reps)
    # the correction makes the information (the bound's inverse) unbiased: within 4 standard
    # errors of the reps, against the 29 % of an uncorrected one
    assert np.all(np.abs(mean - 1) < 4 * se), (mean, se)
    assert np.all(4 * se < 0.1)
    with pytest.raises(InputError, match="runs"):
        error_cramer_rao(PAPER, f, E[:4], OUT2)
