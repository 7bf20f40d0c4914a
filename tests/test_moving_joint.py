"""Stiffness on a moving joint: the simulator's gravity sweep with a kinematic error and a
current-based torque (against its truth), the kind of a log, physically valid models, and the
command line."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sysid import kinematic_error as ke
from sysid import simulator as sim
from sysid.errors import InputError
from sysid.fileio import write_csv, write_toml
from sysid.log_kind import LOCKED, MOVING, NEITHER, classify
from sysid.logs import read_log
from sysid.params import read_params
from sysid.plots import stiffness_curve
from sysid.stiffness_analysis import stiffness_from_arrays, stiffness_from_log, stiffness_from_logs, torsion
from sysid.stiffness_models import fit_models, fit_three_segment, softening_refusal, three_segment_torque

CSF25 = dict(K1=3.1e4, K2=5.0e4, K3=5.7e4, T1=14.0, T2=48.0)
SLOW = dict(speeds=(0.2, 0.4))  # the sweep speeds of the bench [rad/s]


def write(tmp_path, slog, name):
    path = tmp_path / f"{name}.csv"
    write_csv(path, slog.frame)
    write_toml(tmp_path / f"{name}.toml", slog.meta)
    return path


def poses(tmp_path, seed, phases=(0.0, 1.3), tau_s="current", fs=500.0, **changes):
    """One log per pose of the proximal joints (gravity phase), kinematic-error phases from the seed."""
    rng = np.random.default_rng(seed)
    base = sim.lara8_like_bench(fs=fs, seed=seed, **changes)
    terms = tuple(sim.KinematicErrorTerm(t.side, t.order, t.amplitude, float(rng.uniform(0, 2 * np.pi)))
                  for t in base.kinematic_error)
    out = []
    for i, ph in enumerate(phases):
        cfg = base.replace(seed=100 * seed + i, gravity_phase=ph, kinematic_error=terms)
        slog = sim.moving_joint_sweep(cfg, tau_s=tau_s, **SLOW)
        out.append((write(tmp_path, slog, f"s{seed}_{tau_s}_{i}"), slog))
    return out


# ---------------------------------------------------------------- the simulator's physics
def test_the_spring_sees_the_torsion_without_the_kinematic_error():
    cfg = sim.lara8_like_bench(fs=500.0, seed=0, curve=sim.catalog_curve(hysteresis=0.0), counts_m=0, counts_l=0)
    slog = sim.moving_joint_sweep(cfg, lo=-1.0, hi=1.0, speeds=(0.5,), tau_s="sensor")
    s = slog.result.states
    e = sim.kinematic_error(cfg.kinematic_error, s["theta_m"], s["theta_l"])
    elastic = s["theta_m"] / cfg.plant.R - s["theta_l"] - e
    np.testing.assert_allclose(s["tau_s"], sim.curve_torque(cfg.curve, elastic.to_numpy()), atol=1e-6)
    # the encoders see the error: their torsion differs from the elastic one by e (offsets aside)
    f = slog.frame
    x = f["theta_m"] / cfg.plant.R - f["theta_l"] - (cfg.encoder_offset_m / cfg.plant.R - cfg.encoder_offset_l)
    np.testing.assert_allclose(x - elastic, e, atol=1e-9)
    assert np.ptp(e) > 0.3 * 0.1 * sim.RATED_TORQUE / 3.1e4


def test_the_current_based_torque_carries_the_motor_friction():
    cfg = sim.lara8_like_bench(fs=500.0, seed=1)
    slog = sim.moving_joint_sweep(cfg, lo=-1.0, hi=1.0, speeds=(0.4,))
    s, f = slog.result.states, slog.frame
    R = cfg.plant.R
    w = np.gradient(s["theta_m"].to_numpy() / R, 1 / cfg.fs)
    steady = np.abs(np.abs(w) - 0.4) < 0.01
    # current torque minus the spring's torque: friction by direction (the noise and offset aside)
    diff = f["tau_s"].to_numpy() - s["tau_s"].to_numpy() - cfg.tau_s_offset
    truth = slog.meta["truth"]["friction_in_current"]
    level = truth["coulomb"][0] + truth["viscous"] * 0.4
    assert np.mean(diff[steady & (w > 0)]) == pytest.approx(level, rel=0.05)
    assert np.mean(diff[steady & (w < 0)]) == pytest.approx(-level, rel=0.05)
    assert slog.meta["experiment"]["tau_s"] == "current"


# ---------------------------------------------------------------- the estimates against the truth
@pytest.fixture(scope="module")
def two_poses(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("moving")
    return {seed: poses(tmp, seed) for seed in (1, 2)}


@pytest.mark.parametrize("seed", [1, 2])
def test_moving_joint_curve_kinematic_error_and_friction(two_poses, seed):
    logs = two_poses[seed]
    res = stiffness_from_logs([read_log(p) for p, _ in logs])
    assert res.log_kinds[0].kind == MOVING and res.tau_s_kind == "current"
    assert res.model.name == "three-segment"
    c = res.model.coefficients
    for k in ("K1", "K2", "K3"):
        assert c[k] == pytest.approx(CSF25[k], rel=0.05), k
    for k in ("T1", "T2"):
        assert c[k] == pytest.approx(CSF25[k], rel=0.10), k
    truth = logs[0][1].meta["truth"]
    fr = truth["friction_in_current"]
    assert res.friction.viscous_identified
    assert res.friction.coulomb == pytest.approx(fr["coulomb"][0], rel=0.10)
    assert res.friction.viscous == pytest.approx(fr["viscous"], rel=0.10)
    # every simulated order found with its amplitude, and no other order of size
    found = {(t.side, t.order): t.amplitude for t in res.kinematic_error.terms}
    for t in truth["kinematic_error"]:
        assert found[(t["side"], t["order"])] == pytest.approx(t["amplitude"], rel=0.2, abs=3e-6)
    others = [a for k, a in found.items() if k not in {(t["side"], t["order"]) for t in truth["kinematic_error"]}]
    assert all(a < 1e-5 for a in others)
    assert c["K1"] <= c["K2"] <= c["K3"] and res.hysteresis_torque >= 0
    doc = res.to_json()  # what --json prints and the parameter file's table holds
    assert doc["log_kind"] == MOVING and doc["tau_s"] == "current" and doc["width"] == "hysteresis"
    assert doc["kinematic_error"]["estimated"] and doc["kinematic_error"]["peak"] > 1e-4
    assert doc["friction"]["coulomb"] == pytest.approx(res.friction.coulomb)


def test_one_pose_says_what_it_cannot_separate_and_the_page_shows_the_error(two_poses):
    res = stiffness_from_log(read_log(two_poses[1][0][0]))
    assert any("in phase with the torque" in n for n in res.notes)
    load = [t for t in res.kinematic_error.terms if t.side == "load" and t.order == 1.0]
    assert not load or load[0].partial
    fig, axes = stiffness_curve(res)
    assert len(axes) == 3 and "Kinematic error" in axes[2].get_title()
    assert any("2/turn" in ln.get_label() for ln in axes[2].get_lines())
    fig2, axes2 = stiffness_curve(res.to_table())  # from a parameter file's table
    assert len(axes2) == 3


def test_sensor_torque_on_a_moving_joint(tmp_path):
    """A torque sensor at the output carries no motor friction; a gear whose error is all on the motor
    side needs one pose only."""
    motor_only = tuple(t for t in sim.lara8_like_bench().kinematic_error if t.side == "motor")
    logs = poses(tmp_path, 3, phases=(0.0,), tau_s="sensor", kinematic_error=motor_only)
    res = stiffness_from_logs([read_log(p) for p, _ in logs])
    assert res.friction is None and res.tau_s_kind == "sensor" and res.kinematic_error.estimated
    for k in ("K1", "K2", "K3"):
        assert res.model.coefficients[k] == pytest.approx(CSF25[k], rel=0.05), k


# ---------------------------------------------------------------- kinds of logs
def test_log_kinds(tmp_path):
    lock = sim.stiffness_sweep(sim.cobot_bench(fs=1000.0), amplitude=0.5, cycles=1, period=10.0)
    f = lock.frame
    R = 101.0
    kind = classify(torsion(f.theta_m, f.theta_l, R), f.tau_s, f.theta_m, f.theta_l, R=R)
    assert kind.kind == LOCKED and "hysteresis" in kind.consequence
    res = stiffness_from_log(read_log(write(tmp_path, lock, "lock")), tau_s="current")
    assert res.width == "hysteresis and friction" and not res.kinematic_error.estimated
    # a joint that moves a little: neither held nor swept through its range
    n = 4000
    thl = 0.01 * np.sin(np.linspace(0, 6, n))
    x = 1e-4 * np.sin(np.linspace(0, 9, n))
    assert classify(x, 3e4 * x, R * (thl + x), thl, R=R).kind == NEITHER


def test_a_log_that_is_neither_kind_and_a_wrong_ratio_are_refused(tmp_path):
    cfg = sim.lara8_like_bench(fs=500.0, seed=4)
    slog = sim.moving_joint_sweep(cfg, lo=-0.004, hi=0.004, speeds=(0.01,), settle=0.2)
    path = write(tmp_path, slog, "wiggle")
    with pytest.raises(InputError, match="not a stiffness log.*neither held"):
        stiffness_from_log(read_log(path))
    moving = write(tmp_path, sim.moving_joint_sweep(cfg, lo=-0.5, hi=0.5, speeds=(0.5,)), "moving")
    with pytest.raises(InputError, match="ratio of 101.*--gear-ratio"):
        stiffness_from_log(read_log(moving), R=121.0)


# ---------------------------------------------------------------- physically valid models
def test_a_softening_three_segment_fit_is_refused_and_says_why():
    soft = dict(K1=3.5e4, K2=1.6e4, K3=6.0e4, T1=14.0, T2=30.0)
    u = np.linspace(-2.5e-3, 2.5e-3, 161)
    rng = np.random.default_rng(0)
    y = three_segment_torque(u, **soft) + rng.normal(0, 0.05, len(u))
    m = next(a for a in fit_models(u, y) if a.name == "three-segment")
    c = m.coefficients
    assert c["K1"] <= c["K2"] <= c["K3"]
    free = fit_three_segment(u, y, stiffening=False).coefficients
    assert free["K2"] == pytest.approx(soft["K2"], rel=0.05)  # the data do call for it
    why = softening_refusal(u, y, m)
    assert "refused" in why and "K2" in why and "K1 <= K2 <= K3" in why
    # a stiffening curve gives no refusal
    y2 = three_segment_torque(u, **CSF25) + rng.normal(0, 0.05, len(u))
    m2 = next(a for a in fit_models(u, y2) if a.name == "three-segment")
    assert softening_refusal(u, y2, m2) == ""


def test_a_negative_hysteresis_is_refused():
    """Branches swapped (the loading one below the unloading one, as a moving joint read as a
    locked sweep can give): the width is refused and reported as 0."""
    n, fs = 40000, 1000.0
    t = np.arange(n) / fs
    ph = (t / 20.0 + 0.25) % 1.0
    rising = ph < 0.5
    x = 1.5e-3 * np.where(rising, -1 + 4 * ph, 3 - 4 * ph)
    y = three_segment_torque(x, **CSF25) + np.where(rising, -3.0, 3.0)
    y = y + np.random.default_rng(1).normal(0, 0.05, n)
    res = stiffness_from_arrays([(x, y, 1 / fs)])
    assert res.hysteresis_torque == 0.0 and res.hysteresis_measured == pytest.approx(-6.0, rel=0.05)
    assert any("hysteresis" in r and "refused" in r for r in res.refused)


# ---------------------------------------------------------------- the pieces
def test_fourier_columns_and_evaluation_agree():
    thm, thl = np.linspace(0, 60, 500), np.linspace(-2, 2, 500)
    terms = (ke.KinematicErrorTerm("motor", 2.0, 3e-5, -1e-5, math.hypot(3e-5, 1e-5), 0.0),
             ke.KinematicErrorTerm("load", 1.0, 0.0, 2e-5, 2e-5, 0.0))
    e = ke.KinematicError(estimated=True, terms=terms).evaluate(thm, thl)
    Phi = ke.fourier_columns(thm, thl, [("motor", 2.0), ("load", 1.0)])
    np.testing.assert_allclose(e, Phi @ np.array([3e-5, -1e-5, 0.0, 2e-5]), rtol=1e-12)
    assert not set(ke.decoy_orders()) & set(ke.MOTOR_ORDERS)
    keep, level = ke.select_orders({("motor", 2.0): 1e-4, ("motor", 3.0): 2e-7}, {("motor", 2.5): 1e-7})
    assert keep == [("motor", 2.0)] and level == pytest.approx(1e-7)


# ---------------------------------------------------------------- command line and report
def test_cli_simulate_moving_joint(tmp_path, cli_run):
    path = tmp_path / "m.csv"
    code, stdout, stderr = cli_run(["simulate", "moving-joint", "--out", path, "--range", "-0.5:0.5", "--speeds", "0.5",
                                    "--fs", "500", "--gravity", "40", "--json"])
    assert code == 0, stderr
    assert json.loads(stdout)["scenario"] == "moving-joint"
    log = read_log(path)
    assert log.tau_s_kind == "current"
    truth = log.table("truth")
    assert truth["gravity"]["amplitude"] == 40.0 and len(truth["kinematic_error"]) == 3
    assert truth["friction_in_current"]["viscous"] == pytest.approx(101.0**2 * 5e-4)
    code, _, stderr = cli_run(["simulate", "moving-joint", "--out", tmp_path / "x.csv", "--range", "0.5:1"])
    assert code == 2 and "lo < 0 < hi" in stderr


def test_cli_stiffness_of_a_moving_joint(two_poses, tmp_path, cli_run):
    a, b = (p for p, _ in two_poses[1])
    out = tmp_path / "p.toml"
    # the flag overrides the sidecar (a current-based torque): read as a torque sensor, no friction is
    # fitted; and the kinematic error is left in
    code, stdout, stderr = cli_run(["stiffness", a, b, "--json", "--tau-s", "sensor", "--no-kinematic-error",
                                    "--out", out])
    assert code == 0, stderr
    doc = json.loads(stdout)
    assert doc["log_kind"] == MOVING and doc["tau_s"] == "sensor"
    assert "friction" not in doc and not doc["kinematic_error"]["estimated"]
    assert read_params(out, require_model=False).tables["stiffness"]["log_kind"] == MOVING
    code, _, stderr = cli_run(["stiffness", a, "--tau-s", "torque"])
    assert code == 2 and "--tau-s" in stderr
