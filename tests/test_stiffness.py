"""Stiffness curve K(dtheta): model functions, the analysis on synthetic loops and on
bench-simulator sweeps (quantized encoders, sensor noise and offsets), uncertainties
against Monte Carlo spread, monotone fits (hypothesis), and ``sysid stiffness``."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as hs

from sysid import simulator as sim
from sysid.branches import detect_branches
from sysid.errors import InputError
from sysid.fileio import write_csv, write_toml
from sysid.model import TwoMassParams
from sysid.params import ParamFile, read_params, write_params
from sysid.stiffness_analysis import stiffness_from_arrays, stiffness_from_log, torsion
from sysid.stiffness_check import cross_check, excited_range
from sysid.stiffness_models import MODEL_NAMES, fit_models, three_segment_dtheta, three_segment_tangent, three_segment_torque

SIZE20 = dict(K1=1.3e4, K2=1.8e4, K3=2.5e4, T1=7.0, T2=25.0)
SIZE14 = dict(K1=4.7e3, K2=6.1e3, K3=7.1e3, T1=2.0, T2=6.9)


# ---------------------------------------------------------------- model functions
def test_three_segment_inverse_tangent_and_simulator_agree():
    T = np.linspace(-40, 40, 801)
    d = three_segment_dtheta(T, **SIZE20)
    assert np.allclose(three_segment_torque(d, **SIZE20), T, atol=1e-9)
    # catalog form: dtheta(T1) = T1/K1, dtheta(T2) = T1/K1 + (T2-T1)/K2
    assert three_segment_dtheta(7.0, **SIZE20) == pytest.approx(7.0 / 1.3e4)
    assert three_segment_dtheta(-25.0, **SIZE20) == pytest.approx(-(7.0 / 1.3e4 + 18.0 / 1.8e4))
    # tangent against central differences away from the kinks
    u = np.linspace(-2e-3, 2e-3, 97)
    h = 1e-9
    num = (three_segment_torque(u + h, **SIZE20) - three_segment_torque(u - h, **SIZE20)) / (2 * h)
    assert np.allclose(three_segment_tangent(u, **SIZE20), num, rtol=1e-6)
    # the simulator's independent implementation of the same catalog curve
    curve = sim.StiffnessCurve.three_segment(**SIZE20)
    assert np.allclose(sim.curve_torque(curve, u), three_segment_torque(u, **SIZE20), rtol=1e-12, atol=1e-12)


def test_torsion_rejects_bad_gear_ratio():
    with pytest.raises(InputError, match="gear ratio"):
        torsion([0.0], [0.0], 0.0)


# ---------------------------------------------------------------- synthetic loops (own generator)
def play_loop(finv, tmax, H=0.0, R=1.0, fs=1000.0, period=20.0, cycles=2, noise=0.02,
              counts_l=2**20, counts_m=2**17, t_off=0.3, th_off=0.01, seed=0):
    """Triangular torque sweep through a stop/play hysteresis operator of torque width H.

    Load-side encoder at an arbitrary absolute angle, both encoders quantized
    (floor), torque sensor with white noise and an offset. Returns
    (theta_m, theta_l, tau_s, true dtheta).
    """
    rng = np.random.default_rng(seed)
    n = int(cycles * period * fs)
    t = np.arange(n) / fs
    ph = (t / period + 0.25) % 1.0
    rising = ph < 0.5
    tau = tmax * np.where(rising, -1 + 4 * ph, 3 - 4 * ph)
    top = finv(tmax - H / 2)
    dth = np.where(rising, np.maximum(-top, finv(tau - H / 2)), np.minimum(top, finv(tau + H / 2)))
    ql, qm = 2 * np.pi / counts_l, 2 * np.pi / counts_m
    thl = np.floor((1.234 + 2e-6 * rng.standard_normal(n)) / ql) * ql
    thm = np.floor(R * (dth + th_off + thl) / qm) * qm
    return thm, thl, tau + t_off + noise * rng.standard_normal(n), dth


@pytest.mark.parametrize("R", [1.0, 100.0])
def test_synthetic_three_segment_loop(R):
    finv = lambda T: three_segment_dtheta(T, **SIZE20)  # noqa: E731
    H = 1.0
    counts_m = 2**20 if R == 1.0 else 2**17  # motor-side resolution at the load: 6e-6 and 5e-7 rad
    thm, thl, tau, _ = play_loop(finv, 35.0, H=H, R=R, counts_m=counts_m)
    res = stiffness_from_arrays([(torsion(thm, thl, R), tau, 1e-3)], R=R)
    assert res.model.name == "three-segment"
    c = res.model.coefficients
    for k in ("K1", "K2", "K3"):
        assert c[k] == pytest.approx(SIZE20[k], rel=0.02)
    for k in ("T1", "T2"):
        assert c[k] == pytest.approx(SIZE20[k], rel=0.03)
    assert res.hysteresis_torque == pytest.approx(H, rel=0.05)
    # the play loop's torsion width at zero torque is 2 finv(H/2)
    assert res.lost_motion == pytest.approx(2 * finv(H / 2), rel=0.05)
    off = res.offsets[0]
    q = 2 * np.pi / counts_m / R + 2 * np.pi / 2**20  # torsion resolution [rad]
    # encoder offset 0.01 rad: the floor quantization shifts readings by up to one count
    assert off["dtheta0"] == pytest.approx(0.01, abs=q)
    assert off["tau0"] == pytest.approx(0.3, abs=SIZE20["K1"] * q / 2)


def test_offsets_are_estimated_from_an_asymmetric_sweep():
    """A curved loop swept further one way than the other: the centre is found by symmetry."""
    finv = lambda T: three_segment_dtheta(T, **SIZE20)  # noqa: E731
    thm, thl, tau, _ = play_loop(finv, 35.0, H=0.5)
    # keep only torques above -20 N m: the loop is no longer symmetric about the middle of its span
    keep = tau > -20.0 + 0.3
    # a clipped triangle keeps its order in time; drop the clipped parts (the log stays contiguous in
    # spirit: the analysis only uses the samples' values and order)
    x = torsion(thm, thl, 1.0)
    x = np.where(keep, x, np.nan)
    y = np.where(keep, tau, np.nan)
    ok = np.isfinite(x)
    res = stiffness_from_arrays([(x[ok], y[ok], 1e-3)])
    assert res.offsets[0]["identified"]
    assert res.offsets[0]["tau0"] == pytest.approx(0.3, abs=0.05)
    assert res.offsets[0]["dtheta0"] == pytest.approx(0.01, abs=2 * np.pi / 2**17 + 2 * np.pi / 2**20)
    assert res.model.coefficients["K1"] == pytest.approx(1.3e4, rel=0.03)


def test_reported_stddev_matches_monte_carlo_spread():
    finv = lambda T: three_segment_dtheta(T, **SIZE20)  # noqa: E731
    est, sds = [], []
    for seed in range(16):
        thm, thl, tau, _ = play_loop(finv, 35.0, H=0.6, period=10.0, cycles=2, noise=0.3,
                                     counts_l=2**24, counts_m=2**22, seed=seed)
        res = stiffness_from_arrays([(torsion(thm, thl, 1.0), tau, 1e-3)], model="three-segment", bins=120)
        est.append([res.model.coefficients[k] for k in ("K1", "K2", "T1")] + [res.hysteresis_torque, res.lost_motion])
        sds.append([res.model.stddev[k] for k in ("K1", "K2", "T1")]
                   + [res.hysteresis_torque_stddev, res.lost_motion_stddev])
    spread = np.std(est, axis=0, ddof=1)
    reported = np.mean(sds, axis=0)
    # 16 runs: the sample std is within a factor 0.6..1.5 of the truth at ~95 %
    ratio = reported / spread
    print("reported/spread", ratio)
    assert np.all(ratio > 0.5) and np.all(ratio < 2.0), ratio
    # and the estimates are unbiased at that level
    truth = np.array([SIZE20["K1"], SIZE20["K2"], SIZE20["T1"], 0.6, 2 * finv(0.3)])
    assert np.all(np.abs(np.mean(est, axis=0) - truth) < 3 * spread / math.sqrt(len(est)) + 1e-3 * truth)


@settings(max_examples=30, deadline=None)
@given(
    incr=hs.lists(hs.floats(0.0, 5.0), min_size=20, max_size=60),
    skew=hs.floats(-0.5, 0.5),
)
def test_fits_to_a_monotone_torque_are_monotone(incr, skew):
    y = np.cumsum(np.asarray(incr))
    if y[-1] - y[0] <= 1e-6:
        y = y + np.linspace(0, 1, len(y))
    n = len(y)
    u = np.linspace(-1e-3, 1e-3, n) * (1 + skew * np.linspace(0, 1, n)) ** 2 - 0.0
    u = np.sort(u)
    y = y - np.interp(0.0, u, y)
    grid = np.linspace(u.min(), u.max(), 401)
    for m in fit_models(u, y):
        tau = m.torque(grid)
        assert np.all(np.diff(tau) >= -1e-9 * (1 + np.max(np.abs(tau)))), m.name
        assert np.all(m.tangent(grid) >= -1e-9 * (1 + np.max(np.abs(m.tangent(grid))))), m.name


# ---------------------------------------------------------------- bench-simulator sweeps
def _plant(R):
    if R == 1.0:
        return TwoMassParams(J_M=0.01, J_L=2.1, D_M=0.05, D_L=3.0, K=1.3e4, R=1.0)
    return TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5e-4, D_L=3.0, K=1.3e4, R=R)


def sim_sweep(curve, R, amplitude, seed=1, period=20.0, cycles=3, **changes):
    cfg = sim.cobot_bench(fs=1000.0, plant=_plant(R), curve=curve, encoder_offset_m=0.3,
                          encoder_offset_l=1.1, tau_s_offset=0.4, seed=seed, **changes)
    return sim.stiffness_sweep(cfg, amplitude=amplitude / R, cycles=cycles, period=period)


def write_vendor(tmp_path, slog, name="sweep"):
    """The sweep as a vendor log: encoders in 24-bit multi-turn counts, torques in mN m."""
    frame, signals = sim.vendor_frame(slog.frame, n_extra=8)
    meta = dict(slog.meta)
    meta["signals"] = signals
    path = tmp_path / f"{name}.csv"
    write_csv(path, frame)
    write_toml(tmp_path / f"{name}.toml", meta)
    return path


def tangent_rms(res, truth):
    u = res.curve["dtheta"].to_numpy()
    k = three_segment_tangent(u, **truth)
    return float(np.sqrt(np.mean((res.curve["k_tangent"].to_numpy() / k - 1.0) ** 2)))


@pytest.mark.parametrize("R, truth, amp, H", [(100.0, SIZE20, 35.0, 1.0), (1.0, SIZE14, 10.0, 0.3)])
def test_simulated_three_segment_sweep(tmp_path, R, truth, amp, H):
    curve = sim.StiffnessCurve.three_segment(**truth, hysteresis=H, hysteresis_width=2e-5)
    slog = sim_sweep(curve, R, amp)
    from sysid.logs import read_log

    log = read_log(write_vendor(tmp_path, slog))  # load encoder in counts via the sidecar's map
    assert log.sources["theta_l"].unit.startswith("counts:")
    res = stiffness_from_log(log)
    assert res.R == R
    assert res.model.name == "three-segment"
    c = res.model.coefficients
    for k in ("K1", "K2", "K3"):
        assert c[k] == pytest.approx(truth[k], rel=0.05), k
    for k in ("T1", "T2"):
        assert c[k] == pytest.approx(truth[k], rel=0.10), k
    assert tangent_rms(res, truth) < 0.05
    lo, hi = res.dtheta_range
    top = three_segment_dtheta(amp, **truth)
    assert lo < -0.8 * top and hi > 0.8 * top
    # the band contains the truth over most of the range
    k_true = three_segment_tangent(res.curve["dtheta"], **truth)
    inside = (res.curve["k_tangent_lo"] <= k_true * 1.01) & (k_true * 0.99 <= res.curve["k_tangent_hi"])
    assert inside.mean() > 0.9
    assert res.offsets[0]["tau0"] == pytest.approx(0.4, abs=0.05)
    # no gear damping in the simulator: the partly switched Dahl state near small reversals
    # (stick-slip ringing) must not pass for a rate-proportional torque
    assert not res.rate_removed


def test_hysteresis_put_into_the_simulator_is_measured():
    curve = sim.StiffnessCurve.three_segment(**SIZE20, hysteresis=1.5, hysteresis_width=2e-5)
    slog = sim_sweep(curve, 1.0, 35.0)
    f = slog.frame
    res = stiffness_from_arrays([(torsion(f.theta_m, f.theta_l, 1.0), f.tau_s.to_numpy(), 1e-3)])
    assert res.hysteresis_torque == pytest.approx(1.5, rel=0.10)
    assert res.hysteresis_torque_stddev < 0.1
    # width at zero torque of a band H around the curve: about H / K1
    assert res.lost_motion == pytest.approx(1.5 / SIZE20["K1"], rel=0.10)


def test_hysteresis_at_r100_equals_the_band_the_simulated_branch_state_realised():
    """At R = 100 the locked motor side's stick-slip makes small torsion reversals that switch the
    Dahl branch state partly: the loop really is narrower than the nominal band. The measured width
    must match the width the simulator's own state h produced near dtheta = 0."""
    curve = sim.StiffnessCurve.linear(1.5e4, hysteresis=0.5, hysteresis_width=2e-5)
    slog = sim_sweep(curve, 100.0, 30.0, seed=3)
    f = slog.frame
    x = torsion(f.theta_m, f.theta_l, 100.0)
    res = stiffness_from_arrays([(x, f.tau_s.to_numpy(), 1e-3)], R=100.0)
    states = slog.result.states
    xt = states["theta_m"].to_numpy() / 100.0 - states["theta_l"].to_numpy()
    br = detect_branches(x, 1e-3)
    near = np.abs(xt - 0.0) < 1.5e-4
    h = states["h"].to_numpy()
    # torque width of the band the state produced: (H / 2) (mean h loading - mean h unloading)
    realised = 0.5 * 0.5 * (h[near & (br.label > 0)].mean() - h[near & (br.label < 0)].mean())
    assert realised < 0.49  # the effect is there
    assert res.hysteresis_torque == pytest.approx(realised, rel=0.10)


@pytest.mark.parametrize("R", [1.0, 100.0])
def test_linear_joint_gets_linear_and_cubic_joint_gets_cubic(R):
    lin = sim_sweep(sim.StiffnessCurve.linear(1.5e4, hysteresis=0.4, hysteresis_width=2e-5), R, 30.0, seed=5)
    cub = sim_sweep(sim.StiffnessCurve.cubic(1.0e4, 2.0e9, hysteresis=0.4, hysteresis_width=2e-5), R, 40.0, seed=6)
    out = {}
    for name, slog in (("linear", lin), ("cubic", cub)):
        f = slog.frame
        out[name] = stiffness_from_arrays([(torsion(f.theta_m, f.theta_l, R), f.tau_s.to_numpy(), 1e-3)], R=R)
    assert out["linear"].model.name == "linear"
    assert out["linear"].model.coefficients["k"] == pytest.approx(1.5e4, rel=0.01)
    assert out["cubic"].model.name == "cubic"
    assert out["cubic"].model.coefficients["k1"] == pytest.approx(1.0e4, rel=0.02)
    assert out["cubic"].model.coefficients["k3"] == pytest.approx(2.0e9, rel=0.05)
    # the alternatives are reported with their scores
    assert {a.name for a in out["cubic"].alternatives} == set(MODEL_NAMES)
    assert all(math.isfinite(a.bic) and math.isfinite(a.aic) for a in out["cubic"].alternatives)


def test_several_logs_with_their_own_offsets():
    curve = sim.StiffnessCurve.three_segment(**SIZE14, hysteresis=0.2, hysteresis_width=2e-5)
    a = sim_sweep(curve, 1.0, 10.0, seed=2, cycles=2)
    cfg = sim.cobot_bench(fs=1000.0, plant=_plant(1.0), curve=curve, encoder_offset_m=-0.7,
                          encoder_offset_l=0.2, tau_s_offset=-0.3, seed=4)
    b = sim.stiffness_sweep(cfg, amplitude=8.0, cycles=2, period=20.0)
    segs = [(torsion(s.frame.theta_m, s.frame.theta_l, 1.0), s.frame.tau_s.to_numpy(), 1e-3) for s in (a, b)]
    res = stiffness_from_arrays(segs)
    assert [round(o["tau0"], 1) for o in res.offsets] == [0.4, -0.3]
    assert res.model.name == "three-segment"
    assert res.model.coefficients["K1"] == pytest.approx(SIZE14["K1"], rel=0.05)


def test_cross_check_with_the_small_signal_k():
    curve = sim.StiffnessCurve.three_segment(**SIZE20, hysteresis=0.5, hysteresis_width=2e-5)
    slog = sim_sweep(curve, 1.0, 35.0)
    f = slog.frame
    res = stiffness_from_arrays([(torsion(f.theta_m, f.theta_l, 1.0), f.tau_s.to_numpy(), 1e-3)])
    # a multisine within the first segment: the curve's K there is K1
    ok = cross_check(res, 1.3e4, 200.0, dtheta_range=(-3e-4, 3e-4))
    assert ok.agree and ok.K_curve == pytest.approx(1.3e4, rel=0.01)
    # spanning into the second segment the mean tangent is between K1 and K2 (chord slope)
    wide = cross_check(res, 1.3e4, 200.0, dtheta_range=(-1e-3, 1e-3))
    chord = three_segment_torque(1e-3, **SIZE20) / 1e-3
    assert wide.K_curve == pytest.approx(chord, rel=0.01)
    assert not wide.agree and wide.z < -2
    # the range from a multisine log's torque, through the inverse curve
    tau = 0.4 + 5.0 * np.sin(np.linspace(0, 60, 5000))
    samples = excited_range(res, tau)
    assert samples.max() == pytest.approx(5.0 / 1.3e4, rel=0.02)
    from_log = cross_check(res, 1.3e4, 200.0, samples=samples)
    assert from_log.agree
    with pytest.raises(InputError, match="outside"):
        cross_check(res, 1.3e4, 200.0, dtheta_range=(-1e-2, 1e-2))


def test_not_a_sweep_is_refused():
    rng = np.random.default_rng(0)
    x = 1e-4 * np.linspace(0, 1, 5000) + 1e-7 * rng.standard_normal(5000)  # goes one way only
    with pytest.raises(InputError, match="loading and unloading"):
        stiffness_from_arrays([(x, 1e4 * x, 1e-3)])
    with pytest.raises(InputError, match="does not change"):
        stiffness_from_arrays([(np.zeros(100), np.zeros(100), 1e-3)])
    with pytest.raises(InputError, match="--model"):
        stiffness_from_arrays([(x, x, 1e-3)], model="quintic")
    # a sign slip (torque sensor or encoder the other way round) and a torque that is not the spring's
    s = 1e-3 * np.sin(np.linspace(0, 20 * np.pi, 5000))
    with pytest.raises(InputError, match="falls as the torsion"):
        stiffness_from_arrays([(s, -1e4 * s, 1e-3)])
    with pytest.raises(InputError, match="does not follow"):
        stiffness_from_arrays([(s, rng.normal(0, 1, 5000), 1e-3)])
    # a short but real sweep still works (fewer bins)
    s = 1e-3 * np.sin(np.linspace(0, 4 * np.pi, 200))
    assert stiffness_from_arrays([(s, 1.3e4 * s, 1e-3)]).model.coefficients["k"] == pytest.approx(1.3e4)


# ---------------------------------------------------------------- command line
@pytest.fixture(scope="module")
def sweep_files(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("stiff")
    curve = sim.StiffnessCurve.three_segment(**SIZE20, hysteresis=1.0, hysteresis_width=2e-5)
    slog = sim_sweep(curve, 100.0, 35.0, cycles=2)
    return tmp, write_vendor(tmp, slog)


def test_cli_json_and_parameter_file(sweep_files, cli_run):
    tmp, log = sweep_files
    out = tmp / "stiff.toml"
    before = log.read_bytes()
    code, stdout, stderr = cli_run(["stiffness", log, "--out", out, "--json", "--points", 41])
    assert code == 0, stderr
    doc = json.loads(stdout)
    for key in ("model", "coefficients", "stddev", "hysteresis_torque", "lost_motion", "table"):
        assert key in doc
    assert doc["model"] == "three-segment"
    assert set(doc["coefficients"]) == {"K1", "K2", "K3", "T1", "T2"}
    assert set(doc["stddev"]) == {"K1", "K2", "K3", "T1", "T2"}
    assert len(doc["table"]["dtheta"]) == 41 and len(doc["table"]["k"]) == 41
    assert doc["R"] == 100.0
    t = {k: np.array(v) for k, v in doc["table"].items()}
    assert np.all(t["k_lo"] <= t["k"] + 1e-9) and np.all(t["k"] <= t["k_hi"] + 1e-9)
    sec = np.array(doc["secant"]["k_secant"])
    nz = np.abs(t["dtheta"]) > 1e-6
    assert np.allclose(sec[nz], t["tau"][nz] / t["dtheta"][nz], rtol=1e-9)
    pf = read_params(out, require_model=False)
    table = pf.tables["stiffness"]
    assert table["model"] == "three-segment"
    assert np.all(np.diff(table["table"]["tau"]) > 0)
    assert table["coefficients"]["K1"] == pytest.approx(1.3e4, rel=0.05)
    assert pf.R == 100.0 and not pf.has_model()
    assert log.read_bytes() == before


def test_cli_keeps_the_fit_file_and_cross_checks(sweep_files, cli_run):
    tmp, log = sweep_files
    fit = tmp / "fit.toml"
    params = {"J_M": 1.2e-4, "J_L": 2.1, "D_M": 5e-4, "D_L": 3.0, "K": 1.31e4, "delay": 1e-3}
    write_params(fit, ParamFile(R=100.0, parameters=params, stddev={"K": 150.0}, tables={"fit": {"method": "x"}}))
    fit_bytes = fit.read_bytes()
    out = tmp / "fit_stiff.toml"
    code, stdout, stderr = cli_run(["stiffness", log, "--params", fit, "--range", "-3e-4:3e-4", "--out", out])
    assert code == 0, stderr
    assert stdout == ""
    assert "cross-check" in stderr and "agree" in stderr
    assert fit.read_bytes() == fit_bytes
    pf = read_params(out)
    assert pf.parameters == params and pf.tables["fit"] == {"method": "x"}
    assert pf.tables["stiffness"]["cross_check"]["agree"] is True


@pytest.mark.parametrize(
    "args, needle",
    [
        (["--model", "quartic"], "--model"),
        (["--range", "1:-1"], "--range"),
        (["--map", "tau_s=nope"], "nope"),
        (["--points", "3"], "--points"),
    ],
)
def test_cli_bad_input_is_one_line(sweep_files, cli_run, args, needle):
    tmp, log = sweep_files
    out = tmp / "never.toml"
    code, stdout, stderr = cli_run(["stiffness", log, *args, "--out", out])
    assert code == 2
    assert stderr.startswith("sysid: error:") and needle in stderr
    assert len(stderr.strip().splitlines()) == 1
    assert not out.exists()


def test_cli_refuses_to_overwrite_an_input(sweep_files, cli_run):
    tmp, log = sweep_files
    code, _, stderr = cli_run(["stiffness", log, "--out", log])
    assert code == 2 and "overwrite" in stderr


@pytest.mark.parametrize("R", [1.0, 100.0])
def test_lost_motion_dead_band_in_the_simulator(R):
    """The simulator's lost motion is a dead band of width L (no torque inside). The models carry it as
    ``dead_band``; the loop's torsion width at zero torque is L plus the hysteresis part H / K1."""
    L, H = 2e-4, 0.5
    curve = sim.StiffnessCurve.three_segment(**SIZE20, hysteresis=H, hysteresis_width=2e-5, lost_motion=L)
    slog = sim_sweep(curve, R, 35.0)
    f = slog.frame
    res = stiffness_from_arrays([(torsion(f.theta_m, f.theta_l, R), f.tau_s.to_numpy(), 1e-3)], R=R)
    c = res.model.coefficients
    assert res.model.name == "three-segment"
    assert c["dead_band"] == pytest.approx(L, rel=0.10)
    for k in ("K1", "K2", "K3"):
        assert c[k] == pytest.approx(SIZE20[k], rel=0.05), k
    for k in ("T1", "T2"):
        assert c[k] == pytest.approx(SIZE20[k], rel=0.10), k
    assert res.lost_motion == pytest.approx(L + H / SIZE20["K1"], rel=0.10)
    # no torque inside the band, the catalog curve outside it
    assert res.model.torque(np.array([0.5 * L * 0.9]))[0] == 0.0
    u = 0.5 * L + 3e-4
    assert res.model.torque(np.array([u]))[0] == pytest.approx(three_segment_torque(3e-4, **SIZE20), rel=0.05)


@pytest.mark.parametrize("c_true", [0.0, 30.0])
def test_rate_dependent_part_from_a_dithered_sweep(c_true):
    """Gear damping c d(dtheta)/dt in the simulator's joint torque: a 3 Hz dither on the slow sweep
    makes the rate vary within torsion cells, which identifies c; without damping c is not significant."""
    curve = sim.StiffnessCurve.three_segment(**SIZE20)
    cfg = sim.cobot_bench(fs=1000.0, plant=_plant(1.0), curve=curve, gear_damping=c_true, tau_s_offset=0.4,
                          seed=2, load_lock=True, counts_m=2**22, counts_l=2**22)
    n = 60000
    t = np.arange(n) / 1000.0
    ph = (t / 20.0) % 1.0
    tri = np.where(ph < 0.25, 4 * ph, np.where(ph < 0.75, 2 - 4 * ph, 4 * ph - 4))
    f = sim.simulate(cfg, n, tau_ff=30.0 * tri + 4.0 * np.sin(2 * np.pi * 3.0 * t)).frame
    res = stiffness_from_arrays([(torsion(f.theta_m, f.theta_l, 1.0), f.tau_s.to_numpy(), 1e-3)])
    if c_true:
        assert res.rate_removed
        assert res.rate_coefficient == pytest.approx(c_true, rel=0.10)
    else:
        assert not res.rate_removed
        assert abs(res.rate_coefficient) < 3 * res.rate_coefficient_stddev
    assert res.model.name == "three-segment"
    for k in ("K1", "K2", "K3"):
        assert res.model.coefficients[k] == pytest.approx(SIZE20[k], rel=0.05)


def test_cli_log_without_torque_sensor_is_refused(tmp_path, cli_run):
    import pandas as pd

    t = np.arange(200) * 1e-3
    path = tmp_path / "no_tau.csv"
    write_csv(path, pd.DataFrame({"t": t, "theta_m": np.sin(t), "theta_l": 0 * t}))
    code, stdout, stderr = cli_run(["stiffness", path, "--out", tmp_path / "x.toml"])
    assert code == 2 and "tau_s" in stderr and "no_tau.csv" in stderr
    assert len(stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x.toml").exists()


@settings(max_examples=8, deadline=None)
@given(
    slopes=hs.lists(hs.floats(2e3, 5e4), min_size=2, max_size=4),
    seed=hs.integers(0, 2**16),
    model=hs.sampled_from(["auto", *MODEL_NAMES]),
)
def test_whole_analysis_of_a_monotone_loop_gives_a_monotone_table(slopes, seed, model):
    """Any odd piecewise-linear monotone spring swept through a hysteresis loop: every model's
    table is non-decreasing in torque with non-negative tangent stiffness."""
    kinks = np.cumsum(np.full(len(slopes), 8.0))  # torque thresholds [N m]

    def finv(T):
        a = np.abs(T)
        d = np.zeros_like(a)
        lo = 0.0
        for k, hi in zip(slopes, list(kinks[:-1]) + [np.inf]):
            d += np.clip(a - lo, 0.0, hi - lo) / k
            lo = hi
        return np.sign(T) * d

    thm, thl, tau, _ = play_loop(finv, float(kinks[-1]) + 5.0, H=0.4, period=10.0, cycles=1, seed=seed)
    res = stiffness_from_arrays([(torsion(thm, thl, 1.0), tau, 1e-3)], model=model)
    t = res.lookup(101)
    assert np.all(np.diff(t["tau"]) >= -1e-9 * np.max(np.abs(t["tau"])))
    assert np.all(t["k"] >= -1e-9 * np.max(np.abs(t["k"])))  # zero at a constraint, up to rounding


def test_every_model_tangent_is_the_derivative_of_its_torque():
    rng = np.random.default_rng(3)
    u = np.linspace(-1.5e-3, 1.5e-3, 120)
    y = three_segment_torque(u, **SIZE20) + rng.normal(0, 0.02, len(u))
    x = np.linspace(-1.2e-3, 1.2e-3, 37)
    h = 1e-9
    for m in fit_models(u, y):
        num = (m.torque(x + h) - m.torque(x - h)) / (2 * h)
        if m.name == "three-segment":  # skip points next to its kinks
            b = m.theta[3:5]
            keep = np.min(np.abs(np.abs(x)[:, None] - b[None, :]), axis=1) > 2 * h
            x_ok, num = x[keep], num[keep]
        else:
            x_ok = x
        assert np.allclose(m.tangent(x_ok), num, rtol=1e-5), m.name
        # the vectorised form over parameter draws agrees with the single-vector form
        th = m.draws(4)
        assert np.allclose(m.tangent_fn(x, th)[0], m.tangent_fn(x, th[0]))
        assert np.allclose(m.torque_fn(x, th)[1], m.torque_fn(x, th[1]))


def test_cli_report(sweep_files, cli_run):
    tmp, log = sweep_files
    pdf = tmp / "stiff.pdf"
    code, _, stderr = cli_run(["stiffness", log, "--report", pdf, "--quiet"])
    assert code == 0, stderr
    assert pdf.read_bytes()[:5] == b"%PDF-"
    code, _, stderr = cli_run(["stiffness", log, "--report", log])
    assert code == 2 and "overwrite" in stderr


def test_block_cell_sums_and_rate_windows_equal_the_whole_record_ones(monkeypatch):
    """The stiffness analysis's fast paths against the plain whole-record computations they
    replace, bit for bit: the (bin, branch) sums in blocks (of the branch labels and, in the same
    pass, of the settled labels, with the torque's offset taken a block at a time) against one
    bincount, and the smoothed rates of the branch detector from one running sum against each
    window's own padded record."""
    from sysid import branches, stiffness_analysis as sa

    rng = np.random.default_rng(4)
    n = 50_001
    t = np.arange(n) * 1e-3
    x = 0.01 * np.abs((t / 7.0) % 2.0 - 1.0) + rng.normal(0.0, 2e-5, n)
    y = 3e4 * x + rng.normal(0.0, 0.1, n)
    br = detect_branches(x, 1e-3)
    settled = branches.settled_labels(x, br)
    # samples outside the edges on both sides, and a NaN torsion in a labelled sample
    edges = np.linspace(*np.percentile(x, [2.0, 97.0]), 81)
    xn = x.copy()
    xn[123] = np.nan
    nb = len(edges) - 1
    b = np.floor((xn - edges[0]) * (1.0 / ((edges[-1] - edges[0]) / nb)))

    def whole(label, y, full):
        ok = (label != 0) & (b >= 0) & (b < nb)
        idx = np.flatnonzero(ok)
        cell = b[idx].astype(np.int64) * 2 + (label[idx] > 0)
        xs, ys, rs = xn[idx], y[idx], br.rate[idx]
        ws = {"x": xs, "y": ys, "r": rs}
        if full:
            ws.update(xx=xs * xs, xy=xs * ys, xr=xs * rs, yr=ys * rs, rr=rs * rs, yy=ys * ys)
        want = {k: np.bincount(cell, weights=w, minlength=2 * nb).reshape(nb, 2) for k, w in ws.items()}
        want["n"] = np.bincount(cell, minlength=2 * nb).reshape(nb, 2)
        return want

    monkeypatch.setattr(sa, "_BLOCK", 4096)  # several blocks and a partial one
    S, Sc = sa._cell_stats(xn, y, br.rate, br.label, edges, settled=settled, y0=0.7)
    for got, want in ((S, whole(br.label, y - 0.7, False)), (Sc, whole(settled, y - 0.7, True))):
        assert sorted(got) == sorted(want)
        for k, v in want.items():
            assert np.array_equal(got[k], v), k
    assert S["n"].sum() > Sc["n"].sum() > 0.5 * n
    S, none = sa._cell_stats(xn, y, None, br.label, edges)
    want = whole(br.label, y, False)
    assert none is None and not S["r"].any()
    for k in ("n", "x", "y"):
        assert np.array_equal(S[k], want[k]), k

    for h in (1, 2, 7, 64, 500, n):  # the last one clamped to n // 4
        hh = int(max(1, min(h, n // 4)))
        xp = np.concatenate([np.zeros(hh + 1), x - x[0], np.full(hh, x[-1] - x[0])])
        cs = np.cumsum(xp)
        want = (cs[2 * hh + 1 : n + 2 * hh + 1] - 2.0 * cs[hh + 1 : n + hh + 1] + cs[1 : n + 1]) / (hh * hh * 1e-3)
        assert np.array_equal(branches._smoothed_rate(x, h, 1e-3), want)
        assert np.array_equal(branches._RateWindows(x, 2 * n).rate(h, 1e-3), want)


def test_settled_labels_count_the_travel_from_the_last_sign_change_of_the_rate():
    """Against the definition sample by sample: a label is kept where the torsion is at least
    ``fraction`` of its span away from its value at the rate's last sign change (the first sample
    before any change), also with the rate exactly 0 in places."""
    from sysid.branches import Branches, settled_labels

    rng = np.random.default_rng(11)
    n = 3000
    x = np.cumsum(rng.normal(size=n))
    rate = np.round(rng.normal(size=n).cumsum() / 20)  # runs of each sign, and zeros
    label = rng.choice(np.array([-1, 0, 1], dtype=np.int8), n)
    br = Branches(label=label, rate=rate, turns=np.array([0, n - 1]), threshold=0.0)
    lo, hi = np.percentile(x, [0.1, 99.9])
    last, want = 0, np.zeros(n, dtype=np.int8)
    for k in range(n):
        if k > 0 and np.sign(rate[k]) != np.sign(rate[k - 1]):
            last = k
        want[k] = label[k] if abs(x[k] - x[last]) >= 0.03 * (hi - lo) else 0
    got = settled_labels(x, br, 0.03)
    assert got.dtype == np.int8 and np.array_equal(got, want)


def test_the_rate_noise_pieces_are_numpys_bit_for_bit():
    """The gathered difference a block at a time and the variance in place of the branch
    detector's noise step give numpy's ``(a - b)[use]`` and ``numpy.var``, bit for bit."""
    from sysid import branches

    rng = np.random.default_rng(12)
    for n in (1, 1000, 3 * branches._BLOCK + 17):
        a, b = rng.normal(size=n) * 1e3, rng.normal(size=n)
        use = rng.random(n) < 0.8
        got = branches._gathered_difference(a, b, use, np.empty(int(use.sum())))
        assert np.array_equal(got, (a - b)[use])
        x = rng.normal(size=n) * 10.0 ** rng.uniform(-8, 8) + 3.0
        assert branches._variance_in_place(x.copy()) == float(np.var(x))


def test_segment_labels_and_rate_noise_equal_the_whole_record_ones(monkeypatch):
    """The branch detector's labels a block at a time against the segment index of the whole
    record (``numpy.repeat``), also with an empty segment and the last turn on the last sample,
    and its rate-noise doubling (worked in the second rate's array) against the plain steps:
    ``np.median`` and ``np.var`` of whole-record differences and gathers, bit for bit."""
    from sysid import branches

    monkeypatch.setattr(branches, "_BLOCK", 1000)
    rng = np.random.default_rng(13)
    n = 10_007
    x = np.cumsum(rng.normal(size=n))
    for turns in (np.array([0, 2500, 2500, 7000, n - 1]), np.array([0, 999, 1000, 4321, n - 1, n - 1]),
                  np.array([0, n - 1])):
        xt = rng.normal(size=len(turns)) * 30.0
        counts = np.diff(turns)
        counts[-1] += 1
        seg = np.repeat(np.arange(len(turns) - 1), counts)
        want = np.sign(np.diff(xt)).astype(np.int8)[seg]
        want[(np.abs(x - xt[:-1][seg]) < 12.0) & (seg > 0)] = 0
        got = branches._segment_labels(x, turns, xt, 12.0)
        assert got.dtype == np.int8 and np.array_equal(got, want)

    use = rng.random(n) < 0.9
    for h0, hmax in ((2, 2), (2, 40), (5, 300)):  # no doubling, and several
        h, rate = h0, branches._smoothed_rate(x, h0, 1e-3)
        while True:
            r2 = branches._smoothed_rate(x, 2 * h, 1e-3)
            d = (rate - r2)[use]
            noise = (1.4826 * float(np.median(np.abs(d - np.median(d))))) ** 2
            if noise <= 0.05 * float(np.var(rate[use])) or 2 * h > hmax:
                break
            h, rate = 2 * h, r2
        got_rate, got_noise = branches._rate_and_noise(x, 1e-3, h0, hmax, use)
        assert np.array_equal(got_rate, rate) and got_noise == noise


def test_the_log_kinds_spans_in_one_work_array_are_numpys_percentiles():
    """A span found in the one work array of all spans is numpy's percentile span of the signal, bit for bit,
    and leaves the signal as it was."""
    from sysid.log_kind import _span

    rng = np.random.default_rng(22)
    v = rng.normal(size=10_001) * 1e-3
    keep = v.copy()
    lo, hi = np.percentile(v, [0.5, 99.5])
    assert _span(v, np.empty(v.shape)) == float(hi - lo) == _span(v)
    assert np.array_equal(v, keep)
