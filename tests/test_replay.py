"""Replay of closed-loop logs, mismatch diagnosis and d_L recovery (experiments/replay.py).

Truth: logs of the bench simulator with known controllers; a "firmware" that differs from
its sidecar in one known way, which the diagnosis must name.
"""

from __future__ import annotations

import numpy as np
import pytest

from experiments.closedloop import disturbance_experiment
from experiments.controllers import build_controller
from experiments.paper import paper_spec
from experiments.replay import (
    ReplayInputs,
    estimate_disturbance,
    fit_sine,
    fixed_decimals,
    replay,
    replay_inputs,
    significant_digits,
)
from sysid import simulator as sim
from sysid.errors import InputError
from sysid.fileio import write_csv
from sysid.lti import DiscreteLTI
from sysid.logs import read_log

RES = {"angle": 1e-9, "torque": 1e-6}


def _bench_log(spec, duration=0.6, ideal=False, **changes):
    cfg = sim.paper_bench(**changes)
    if ideal:
        cfg = sim.ideal(cfg).replace(delay_samples=1)
    return disturbance_experiment(cfg, spec, duration=duration, amplitude=0.5, freq_hz=1.0)


def _inputs(frame, tau_m=None):
    x = replay_inputs(frame, 1e-4)
    if tau_m is not None:
        x = ReplayInputs(x.tau_ref, x.tau_s, x.theta_m, x.theta_l, np.asarray(tau_m, dtype=float), x.dt)
    return x


def _closed_loop_with(firmware_lti: DiscreteLTI, duration=0.6):
    """A closed-loop paper-bench run whose controller is the given state space."""
    cfg = sim.paper_bench()
    n = int(duration * cfg.fs)
    d = 0.5 * np.sin(2 * np.pi * np.arange(n) / cfg.fs)
    return sim.simulate(cfg, n, controller=firmware_lti, tau_ref=np.zeros(n), d_l=d).frame


VARIANTS = [("conv1", False, 1.0), ("conv1", True, 1.0), ("conv2", False, 1.0), ("conv2", False, 0.2),
            ("prop", False, 1.0), ("prop", True, 1.0)]


@pytest.mark.parametrize("method,mdob,kn", VARIANTS)
def test_replay_of_own_logs_is_exact(method, mdob, kn, tmp_path):
    spec = paper_spec(method, mdob, kn)
    log = _bench_log(spec)
    # in memory (float64): floating-point level
    r0 = replay(spec, _inputs(log.frame), "mem", diagnose_mismatch=False)
    assert r0.match
    assert r0.relative_residual < 1e-8
    # through the file as the simulator writes it (1 urad... 1 nrad, 1 uN m resolution)
    path = tmp_path / "log.csv.gz"
    write_csv(path, sim.round_log(log.frame))
    rl = read_log(path)
    r = replay(spec, replay_inputs(rl.data, rl.dt, "log"), "log", diagnose_mismatch=False, resolution=RES)
    assert r.match, (r.rms_residual, r.tolerance)
    # the residual is what the format explains: within a factor 5 of the predicted floor
    assert r.floor / 5 < r.rms_residual < r.floor * 5
    assert r.tolerance < 2e-3 * r.scale


def test_format_detection():
    x = np.round(np.random.default_rng(1).normal(0, 0.1, 500), 6)
    assert fixed_decimals(x) == 6
    y = np.array([float("%.10g" % v) for v in np.random.default_rng(2).normal(0, 3, 500)])
    assert significant_digits(y) == 10
    assert significant_digits(np.random.default_rng(3).normal(size=100)) == 17


def test_format_sample_block_by_block_is_the_plain_one(monkeypatch):
    """The values the format detection looks at (evenly spread over the finite nonzero ones),
    found block by block on a long record, are those of the plain selection."""
    from experiments import replay as rp

    monkeypatch.setattr(rp, "_SAMPLE_BLOCK", 64)
    rng = np.random.default_rng(4)
    for v in (rng.normal(size=5000), np.r_[np.zeros(4000), rng.normal(size=30)], np.zeros(3000),
              np.where(rng.uniform(size=6000) < 0.6, 0.0, np.round(rng.normal(size=6000), 3)),
              np.r_[np.full(900, np.nan), rng.normal(size=2000), np.full(700, np.inf), np.zeros(500)]):
        plain = v[np.isfinite(v) & (v != 0.0)]
        for k in (400, 7, 1):
            want = plain[np.linspace(0, plain.size - 1, k).astype(int)] if plain.size > k else plain
            assert np.array_equal(rp._sample(v, k), want)


def _diag(spec_sidecar, frame):
    r = replay(spec_sidecar, _inputs(frame), "log")
    assert not r.match
    assert r.diagnosis is not None and r.diagnosis.explained, r.diagnosis.message
    return r.diagnosis


def test_gain_mismatch_named():
    spec = paper_spec("prop")
    fw = spec.replace(pid=spec.pid.__class__(kp=spec.pid.kp * 1.1, ki=spec.pid.ki, kd=spec.pid.kd, tau_d=spec.pid.tau_d))
    frame = _closed_loop_with(build_controller(fw).lti())
    d = _diag(spec, frame)
    assert d.best.name == "pid.kp"
    assert d.best.value == pytest.approx(1.1, rel=1e-5)
    assert "kp" in d.message


def test_nominal_mismatch_named():
    spec = paper_spec("prop")
    fw = spec.replace(nominal=spec.nominal.__class__(J_M=spec.nominal.J_M, J_L=spec.nominal.J_L * 1.5,
                                                     D_M=spec.nominal.D_M, D_L=spec.nominal.D_L, R=1.0))
    d = _diag(spec, _closed_loop_with(build_controller(fw).lti()))
    assert d.best.name == "nominal.J_L"
    assert d.best.value == pytest.approx(1.5, rel=1e-5)


def test_kn_mismatch_named():
    spec = paper_spec("conv2", kn_ratio=1.0)
    fw = spec.replace(K_n=spec.K_n * 0.8)
    d = _diag(spec, _closed_loop_with(build_controller(fw).lti()))
    assert d.best.name == "K_n"
    assert d.best.value == pytest.approx(0.8, rel=1e-5)


def test_delay_mismatch_named():
    """Firmware with one more sample between the sensors and the command it logs."""
    spec = paper_spec("conv1")
    c = build_controller(spec).lti()
    n = c.n_states
    A = np.block([[c.A, np.zeros((n, 1))], [c.C, np.zeros((1, 1))]])
    B = np.vstack([c.B, c.D])
    C = np.hstack([np.zeros((1, n)), np.ones((1, 1))])
    fw = DiscreteLTI(A, B, C, np.zeros_like(c.D), c.inputs, c.sample_time)
    d = _diag(spec, _closed_loop_with(fw))
    assert d.best.name == "shift" and d.best.value == 1
    assert "lags" in d.message


def test_sign_mismatches_named():
    spec = paper_spec("prop")
    frame = _bench_log(spec).frame
    # a logger that writes the command with the opposite sign convention
    d = _diag(spec, frame.assign(tau_m=-frame["tau_m"]))
    assert d.best.name == "sign.command"
    # a firmware whose load encoder counts the other way (only the DOB's velocity path sees it)
    fw = build_controller(spec).run(frame.tau_ref, frame.tau_s, frame.theta_m, -frame.theta_l)
    d = _diag(spec, frame.assign(tau_m=fw))
    assert d.best.name == "sign.theta_l"


def test_method_and_motor_dob_mismatch_named():
    spec = paper_spec("prop", motor_dob=True)
    frame = _bench_log(spec).frame
    d = _diag(spec.replace(motor_dob=False), frame)
    assert d.best.name == "motor_dob" and d.best.value is True
    d = _diag(paper_spec("conv1", motor_dob=True), frame)
    assert d.best.name == "method" and d.best.value == "prop"


def test_unexplained_mismatch_is_not_named():
    spec = paper_spec("prop")
    frame = _bench_log(spec).frame
    noisy = frame["tau_m"] + np.random.default_rng(0).normal(0, 0.01, len(frame))
    r = replay(spec, _inputs(frame, noisy), "log")
    assert not r.match and not r.diagnosis.explained
    assert "not explained" in r.diagnosis.message


def test_fit_sine():
    t = np.arange(20000) / 1e4
    y = 0.3 + 0.7 * np.sin(2 * np.pi * 1.37 * t + 0.4)
    f, a, ph, off = fit_sine(t, y)
    assert (f, a, ph, off) == pytest.approx((1.37, 0.7, 0.4, 0.3), rel=1e-6, abs=1e-8)


def _fit_sine_lstsq(t, y, freq_hz):
    """The plain least squares on the n x 3 design that fit_sine's 2 x 2 solution replaces."""
    w = 2.0 * np.pi * freq_hz
    D = np.column_stack([np.sin(w * t), np.cos(w * t), np.ones_like(t)])
    (a, b, c), *_ = np.linalg.lstsq(D, y, rcond=None)
    r = y - D @ np.array([a, b, c])
    return float(np.hypot(a, b)), float(np.arctan2(b, a)), float(c), float(r @ r)


@pytest.mark.parametrize("freq, duration", [(1.0, 60.0), (1.37, 2.0), (1.0, 0.3), (0.01, 0.3), (0.0, 1.0)])
def test_fit_sine_equals_lstsq(freq, duration):
    """The centred 2 x 2 normal equations give lstsq's sine (and its residual), from many periods
    down to a record far shorter than one period, and at zero frequency (where fit_sine hands
    over to lstsq)."""
    from experiments.replay import SineBasis

    rng = np.random.default_rng(3)
    n = 6000
    t = np.sort(rng.uniform(0.0, duration, n))
    y = 0.2 + 0.8 * np.sin(2 * np.pi * freq * t + 1.1) + rng.normal(0.0, 0.05, n)
    amp, ph, off, sse = _fit_sine_lstsq(t, y, freq)
    f, a, p, o = fit_sine(t, y, freq)
    assert (a, p, o) == pytest.approx((amp, ph, off), rel=1e-9, abs=1e-12)
    basis = SineBasis(t, freq)
    m = float(y.mean())
    for yy, mean, centred in ((y, None, False), (y - m, m, True)):
        assert basis.fit(yy, mean, centred, work=np.empty_like(t))[3] == pytest.approx(sse, rel=1e-9)
    assert fit_sine(t, 2.0 * y, freq, basis=basis)[1] == pytest.approx(2.0 * amp, rel=1e-9)


def test_disturbance_recovery_ideal_bench():
    spec = paper_spec("prop")
    log = _bench_log(spec, duration=2.0, ideal=True)
    f = log.frame
    p = sim.PAPER_TABLE1
    est = estimate_disturbance(f.t, f.tau_s, f.theta_l, p.J_L, p.D_L, f.d_l)
    # only the 30 Hz low-pass on both sides and the central differences stand between them
    assert est.relative_error < 1e-3
    assert est.freq_hz == pytest.approx(1.0, rel=1e-4)
    assert est.amplitude == pytest.approx(0.5, rel=1e-3)


def test_disturbance_recovery_noisy_bench():
    """Paper bench (noise, quantization, offset, motor friction; load friction off): the error
    is the sensor offset (a mean) plus filtered noise."""
    spec = paper_spec("conv1")
    log = _bench_log(spec, duration=2.0, load_friction=sim.Friction())
    f = log.frame
    p = sim.PAPER_TABLE1
    est = estimate_disturbance(f.t, f.tau_s, f.theta_l, p.J_L, p.D_L, f.d_l)
    assert est.offset == pytest.approx(0.02, abs=2e-3)  # the sensor's offset
    # 5 mN m white sensor noise through a 30 Hz low-pass at 10 kHz: ~0.4 mN m rms
    assert est.rms_error_centered < 3 * 0.005 * np.sqrt(30 / 5000)
    # with load Coulomb friction the estimate includes it (the model leaves it out)
    log2 = _bench_log(spec, duration=2.0)
    est2 = estimate_disturbance(log2.frame.t, log2.frame.tau_s, log2.frame.theta_l, p.J_L, p.D_L, log2.frame.d_l)
    assert est2.rms_error_centered > 2 * est.rms_error_centered


def test_bad_input():
    import pandas as pd

    with pytest.raises(InputError, match="theta_l"):
        replay_inputs(pd.DataFrame({"t": [0.0], "tau_m": [0.0], "tau_s": [0.0], "theta_m": [0.0]}), 1e-4, "x.csv")
    with pytest.raises(InputError, match="cut-off"):
        estimate_disturbance(np.arange(100) / 1e4, np.zeros(100), np.zeros(100), 1.0, 0.0, cutoff_hz=6000.0)


@pytest.mark.parametrize("block", [None, 7])
def test_rounding_floor_fast_path_equals_the_plain_one(block, monkeypatch):
    """The rounding floor's in-place resolutions and its one-draw-per-value map against the plain
    formulas and np.unique, bit for bit (so the floor itself is the one of the plain code)."""
    from experiments import replay as rp
    from experiments.replay import _spacing, _value_draws

    if block is not None:  # the sorted order visited in blocks of 7 (NaN runs and zeros across blocks)
        monkeypatch.setattr(rp, "_DRAW_BLOCK", block)
    rng = np.random.default_rng(2)
    for v in (np.round(rng.normal(size=5000), 4), rng.normal(size=5000) * 1e-7,
              np.array([0.0, -0.0, 1e-300, -5e20, 3.3, np.nan, np.inf, -np.inf])):
        a = np.abs(v)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.floor(np.log10(np.where(a > 0, a, 1.0)))
        for d, dec in ((3, None), (10, None), (17, None), (6, 4)):
            want = np.where(a > 0, 10.0 ** (e - d + 1), 0.0) if d < 17 else np.spacing(a)
            if dec is not None:
                want = np.maximum(want, 10.0**-dec)
            assert np.array_equal(_spacing(v, d, dec), want, equal_nan=True)
    for cols in ([np.round(rng.normal(size=3000), 2), np.zeros(3000)],
                 [np.zeros(4000), np.where(rng.uniform(size=3000) < 0.3, -0.0, np.round(rng.normal(size=3000), 3)),
                  np.array([np.nan, 0.0, 2.5])],  # mostly zeros: sorted as one zero
                 [np.array([0.0, -0.0, 1.0, np.nan, -1.0, np.nan, 2.0]), np.array([1.0, np.nan, 0.0])],
                 [np.r_[np.round(rng.normal(size=50), 1), np.full(17, np.nan)], np.array([np.nan, 0.5])],
                 [np.array([]), np.array([])]):
        u, inv = np.unique(np.concatenate(cols), return_inverse=True)
        want = np.random.default_rng(7).uniform(-0.5, 0.5, len(u))[inv]
        assert np.array_equal(_value_draws(cols, np.random.default_rng(7)), want)


def _plain_rounding_floor(spec, x, resolution, seed=0):
    """The rounding floor by its definition, with no shortcut: each column's spacing from the
    formula at every sample, np.unique's one draw per distinct value of a kind, the controller as
    the chain of scipy sosfilt calls."""
    cols = {"tau_ref": x.tau_ref, "tau_s": x.tau_s, "theta_m": x.theta_m, "theta_l": x.theta_l, "tau_m": x.tau_m}
    kind = {"tau_ref": "torque", "tau_s": "torque", "tau_m": "torque", "theta_m": "angle", "theta_l": "angle"}
    sp = {}
    for k, v in cols.items():
        d, dec = significant_digits(v), fixed_decimals(v)
        a = np.abs(v)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = np.floor(np.log10(np.where(a > 0, a, 1.0)))
        s = np.where(a > 0, 10.0 ** (e - d + 1), 0.0) if d < 17 else np.spacing(a)
        if dec is not None:
            s = np.maximum(s, 10.0**-dec)
        s = np.maximum(s, resolution[kind[k]])
        sp[k] = np.where(v == 0.0, 0.0, s)
    r_tm = np.sqrt(np.mean(sp["tau_m"] ** 2) / 12.0)
    rng = np.random.default_rng(seed)
    pert = {}
    for group in (("tau_ref", "tau_s"), ("theta_m", "theta_l")):
        u, inv = np.unique(np.concatenate([cols[k] for k in group]), return_inverse=True)
        draw = rng.uniform(-0.5, 0.5, len(u))[inv]
        for i, k in enumerate(group):
            pert[k] = cols[k] + sp[k] * draw[i * len(x) : (i + 1) * len(x)]
    ctl = build_controller(spec)
    base = ctl.run_filters(x.tau_ref, x.tau_s, x.theta_m, x.theta_l)
    out = ctl.run_filters(*(pert[k] for k in ("tau_ref", "tau_s", "theta_m", "theta_l"))) - base
    return float(np.hypot(np.sqrt(np.mean(out**2)), r_tm))


@pytest.mark.parametrize("method,mdob", [("conv1", False), ("prop", True), ("conv2", False)])
def test_rounding_floor_is_its_plain_definition(method, mdob, tmp_path):
    """rounding_floor (constant spacings without a logarithm per sample, the draws written in place
    over the sorted values, the compiled controller) gives the floor of the plain definition: the
    same to the last bits (a column of one spacing sums its squares in closed form)."""
    from experiments.replay import rounding_floor

    spec = paper_spec(method, mdob, 1.0)
    path = tmp_path / "log.csv.gz"
    write_csv(path, sim.round_log(_bench_log(spec).frame))
    rl = read_log(path)
    x = replay_inputs(rl.data, rl.dt, "log")
    for res in (RES, {"angle": 1e-12, "torque": 1e-12}, {"angle": 1e-6, "torque": 1e-3}):
        want = _plain_rounding_floor(spec, x, res)
        assert rounding_floor(spec, x, res)[0] == pytest.approx(want, rel=1e-14, abs=0)


def _sse(t, y, f):
    """Residual sum of squares of the least-squares sine at ``f``, by the plain n x 3 lstsq."""
    return _fit_sine_lstsq(t, y, f)[3]


@pytest.mark.parametrize("n, freq", [(60013, 3.7), (200003, 1.0), (30000, 250.3)])
def test_fit_sine_frequency_is_the_least_squares_one(n, freq, monkeypatch):
    """Without a frequency, fit_sine finds the least-squares one: the derivative root of the
    explained sum of squares (grid sums) lies where the plain residual is smallest, below the
    residual a bounded search on the residual stops at; the phasor sums equal the direct ones,
    and the padded periodogram's peak is the record's own (lengths with large prime factors)."""
    from scipy.optimize import minimize_scalar

    from experiments.replay import SineBasis, _GridSums, _peak_bin

    rng = np.random.default_rng(5)
    t = 0.25 + np.arange(n) / 1e4
    y = 0.1 + 0.6 * np.sin(2 * np.pi * freq * t + 0.3) + rng.normal(0.0, 0.2, n)
    built = []
    init = SineBasis.__init__
    monkeypatch.setattr(SineBasis, "__init__", lambda self, *a, **k: built.append(1) or init(self, *a, **k))
    f, a, ph, off = fit_sine(t, y)
    monkeypatch.setattr(SineBasis, "__init__", init)
    assert len(built) == 0  # no sines of the record: the search and the final fit ran on the grid sums
    df = 1.0 / (n * 1e-4)
    assert abs(f - freq) < 0.1 * df
    yc = y - y.mean()
    sse = SineBasis(t, f).fit(yc, 0.0, centred=True, work=np.empty_like(t))[3]
    for step in (1e-9, 1e-7, 1e-5):  # (1e-14: the residual's own rounding)
        for g in (f - step * df, f + step * df):
            assert SineBasis(t, g).fit(yc, 0.0, centred=True, work=np.empty_like(t))[3] >= sse * (1 - 1e-14)
    old = minimize_scalar(lambda g: SineBasis(t, g).fit(yc, 0.0, centred=True, work=np.empty_like(t))[3],
                          bounds=(f - df, f + df), method="bounded", options={"xatol": 1e-10 * df}).x
    # the bounded search stops within its tolerance, sqrt(eps) |f| + xatol, and no lower
    assert abs(old - f) < 3.0 * (np.sqrt(np.finfo(float).eps) * f + 1e-10 * df)
    assert _sse(t, y, f) <= _sse(t, y, old) * (1 + 1e-15)
    assert (a, ph, off) == pytest.approx(_fit_sine_lstsq(t, y, f)[:3], rel=1e-9, abs=1e-12)
    # the grid sums against the direct ones
    gs = _GridSums(t[0], 1e-4, yc)
    w = 2 * np.pi * f
    e = np.exp(1j * w * t)
    assert gs.signal(w) == pytest.approx(((yc * e).sum(), (t * yc * e).sum()), rel=1e-12)
    assert gs.ones(w) == pytest.approx((e.sum(), (t * e).sum()), rel=1e-9, abs=1e-9 * n)
    yw = np.hanning(n) * yc
    spec = np.abs(np.fft.rfft(yw))
    spec[0] = 0.0
    assert _peak_bin(yw) == int(np.argmax(spec))


def test_fit_sine_on_an_irregular_grid_searches_the_residual():
    """Stamps off a uniform grid: the bounded search on the residual (no grid sums)."""
    from experiments.replay import _uniform_grid

    rng = np.random.default_rng(1)
    n = 20000
    t = np.arange(n) / 1e4 + rng.uniform(0, 3e-5, n)
    y = 0.6 * np.sin(2 * np.pi * 2.3 * t + 0.3) + rng.normal(0.0, 0.1, n)
    assert _uniform_grid(t) is None and _uniform_grid(np.arange(n) / 1e4) is not None
    f, a, ph, off = fit_sine(t, y)
    assert f == pytest.approx(2.3, rel=1e-3) and a == pytest.approx(0.6, rel=1e-2)
