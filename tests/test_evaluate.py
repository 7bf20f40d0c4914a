"""sysid evaluate: the paper scenario's qualitative results, evaluation of logs, JSON shape, CLI.

Truth: the paper's claims (docs/controllers.md, last section) where they hold with the documented gains, and the
documented departures (experiments/paper.py) where they do not; on an ideal bench log the
digital twin and the d_L recovery must reproduce the log.
"""

from __future__ import annotations

import json

import pytest

from experiments.closedloop import bench_spec, disturbance_experiment
from experiments.paper import HIGH_MARGIN_PID
from experiments.evaluation import (
    curve_from_stiffness_table,
    evaluate_logs,
    evaluate_paper,
    parse_kn_ratios,
)
from sysid import simulator as sim
from sysid.errors import InputError
from sysid.fileio import write_csv, write_toml
from sysid.logs import read_log

VARIANT_KEYS = {"method", "motor_dob", "kn_ratio", "stable", "bandwidth_hz", "dl_to_ts_gain", "rms_tau_s",
                "peak_tau_s", "gain_margin_db", "phase_margin_deg"}
REPLAY_KEYS = {"log", "method", "rms_residual", "max_residual", "match"}


@pytest.fixture(scope="module")
def paper_eval():
    return evaluate_paper(duration=3.0)


def test_paper_scenario_qualitative_results(paper_eval):
    """The paper's claims (docs/controllers.md) on the paper setting (experiments/paper.py gains), in the time domain."""
    ev = paper_eval
    c1, pr = ev.variant("conv1"), ev.variant("prop")
    c2 = {r: ev.variant("conv2", kn_ratio=r) for r in (0.2, 1.0, 5.0)}
    rms = lambda v: v.response.rms_tau_s  # noqa: E731
    # K_n = K: Conv2 and Prop alike, far better than Conv1 (Fig. 10c); the DOB leaves
    # |1 - Q(j 2 pi 1 Hz)| = 0.25 of the disturbance, so "far better" is about 4x here
    assert rms(c2[1.0]) == pytest.approx(rms(pr), rel=0.05)
    assert rms(c1) > 3.0 * rms(c2[1.0]) and rms(c1) > 3.0 * rms(pr)
    # 0.2 K: suppression degrades (Fig. 11c), bandwidth rises (Fig. 11a)
    assert rms(c2[0.2]) > rms(c2[1.0])
    assert c2[0.2].analysis.bandwidth_hz > c2[1.0].analysis.bandwidth_hz
    # 5 K: suppression improves and bandwidth falls (Fig. 12a, b), the time response is unstable
    assert c2[5.0].analysis.dl_to_ts_gain < c2[1.0].analysis.dl_to_ts_gain
    assert c2[5.0].analysis.bandwidth_hz < c2[1.0].analysis.bandwidth_hz
    assert not c2[5.0].analysis.stable and c2[5.0].response.diverged
    # ... and on the nonlinear bench (Fig. 14), while Conv1 and Prop with the motor DOB stay bounded
    bench = {v.method: v for v in ev.bench}
    assert bench["conv2"].response.unstable  # a limit cycle at the 3 N m drive limit
    assert not bench["conv1"].response.unstable and not bench["prop"].response.unstable
    assert bench["conv1"].response.saturation == 0.0 and bench["prop"].response.saturation < 0.01
    # the bench's 1 Hz component: Prop + motor DOB suppresses the disturbance ~4x better than Conv1
    assert bench["prop"].time_gain * 3.0 < bench["conv1"].time_gain
    assert all(c.holds for c in ev.claims), [c for c in ev.claims if not c.holds]
    assert {c.domain for c in ev.claims} == {"frequency", "time", "bench"}


def test_time_response_agrees_with_frequency_response(paper_eval):
    """The 1 Hz component of each stable linear time response is |T_S/d_L| of the analysis."""
    for v in paper_eval.variants:
        if v.analysis.stable:
            assert v.time_gain == pytest.approx(v.analysis.dl_to_ts_gain, rel=2e-3), v.label


def test_paper_scenario_high_margin_departure():
    """With more gain margin (experiments.paper.HIGH_MARGIN_PID, x12.5) Conv2 at 5 K stays stable,
    in the linear loop and on the bench: the Fig. 14 instability needs a loop whose gain margin
    is below K_n / K."""
    ev = evaluate_paper(duration=2.0, pid=HIGH_MARGIN_PID)
    c2 = ev.variant("conv2", kn_ratio=5.0)
    assert c2.analysis.stable and not c2.response.diverged
    assert 10 ** (ev.variant("conv2", kn_ratio=1.0).analysis.gain_margin_db / 20) > 5.0
    bench = {v.method: v for v in ev.bench}
    assert not bench["conv2"].response.diverged
    claims = {(c.claim, c.domain): c.holds for c in ev.claims}
    assert not claims[("K_n = 5 K: Conv2 goes unstable in the experiment (Fig. 14)", "bench")]


def test_paper_json_shape(paper_eval):
    doc = paper_eval.to_json()
    assert doc["disturbance_hz"] == 1.0 and doc["replay"] == []
    assert len(doc["variants"]) == 7  # conv1 x2, conv2 x3, prop x2
    for v in doc["variants"]:
        assert VARIANT_KEYS <= set(v)
    json.dumps(doc)  # plain types only (non-finite handled by the CLI)
    # the arrays for Figs. 10-12 a, b, c are in the result
    fig = paper_eval.figure(5.0)
    assert [v.method for v in fig] == ["conv1", "conv2", "prop"]
    a = fig[1].analysis
    assert a.f_hz.shape == a.ts_ref.shape == a.ts_dl.shape
    assert fig[1].response.t.shape == fig[1].response.tau_s.shape == (30000,)


@pytest.fixture(scope="module")
def ideal_log(tmp_path_factory):
    d = tmp_path_factory.mktemp("ev")
    cfg = sim.ideal(sim.paper_bench()).replace(delay_samples=1)
    log = disturbance_experiment(cfg, bench_spec(cfg, "prop", motor_dob=True), duration=1.5)
    path = d / "prop.csv.gz"
    write_csv(path, sim.round_log(log.frame))
    meta = dict(log.meta)
    meta["experiment"] = {**meta["experiment"], "log_resolution": {"angle": 1e-9, "torque": 1e-6}}
    write_toml(d / "prop.toml", meta)
    params = d / "params.toml"
    p = sim.PAPER_TABLE1
    params.write_text(
        'schema = "sysid.params/1"\n[model]\nstructure = "two-mass"\nR = 1.0\n[parameters]\n'
        f"J_M = {p.J_M}\nJ_L = {p.J_L}\nD_M = {p.D_M}\nD_L = {p.D_L}\nK = {p.K}\ndelay = 0.0001\n"
    )
    return path, params


def test_evaluate_logs_ideal_bench(ideal_log):
    path, _ = ideal_log
    ev = evaluate_logs([read_log(path)], sim.PAPER_TABLE1, (0.2, 1.0, 5.0))
    le = ev.logs[0]
    assert le.replay.match
    assert le.disturbance_source == "sidecar" and le.disturbance_hz == 1.0
    assert le.disturbance.relative_error < 1e-3
    # the twin is the same loop: only the log's rounding separates them
    assert le.twin.relative_error < 1e-3
    assert len(ev.variants) == 7 and ev.base.method == "prop"
    doc = ev.to_json()
    assert REPLAY_KEYS <= set(doc["replay"][0])


def test_cli_evaluate_json(ideal_log, cli_run):
    path, params = ideal_log
    code, out, err = cli_run(["evaluate", path, "--params", params, "--kn-ratios", "1,5", "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["replay"][0]["match"] is True and doc["replay"][0]["method"] == "prop"
    assert [v["kn_ratio"] for v in doc["variants"] if v["method"] == "conv2"] == [1.0, 5.0]
    assert "variant" in err  # the human table goes to stderr


@pytest.mark.parametrize(
    "args,needle",
    [
        (["evaluate"], "LOG"),
        (["evaluate", "LOG"], "--params"),
        (["evaluate", "--scenario", "other"], "--scenario"),
        (["evaluate", "--scenario", "paper", "--kn-ratios", "1,x"], "--kn-ratios"),
    ],
)
def test_cli_evaluate_bad_input(args, needle, ideal_log, cli_run):
    path, _ = ideal_log
    args = [str(path) if a == "LOG" else a for a in args]
    code, out, err = cli_run(args)
    assert code == 2
    assert err.strip().count("\n") == 0 and needle in err and "Traceback" not in err


def test_log_without_controller_table(tmp_path, ideal_log):
    path, params = ideal_log
    import shutil

    p2 = tmp_path / "bare.csv.gz"
    shutil.copy(path, p2)
    with pytest.raises(InputError, match=r"\[controller\]"):
        evaluate_logs([read_log(p2)], sim.PAPER_TABLE1)


def test_controller_at_another_rate_than_the_log_is_refused(tmp_path, ideal_log, cli_run):
    """A [controller] sample_time ten times the log's clock: the replay would step a 1 kHz
    controller at every 10 kHz sample; one line naming the sidecar's key and both rates."""
    import shutil

    import tomllib

    path, params = ideal_log
    log = tmp_path / "slow.csv.gz"
    shutil.copy(path, log)
    meta = tomllib.loads(path.with_name("prop.toml").read_text())
    meta["controller"]["sample_time"] = 10 * meta["controller"]["sample_time"]
    write_toml(tmp_path / "slow.toml", meta)
    code, out, err = cli_run(["evaluate", log, "--params", params])
    assert code == 2 and err.strip().count("\n") == 0, err
    assert "[controller] sample_time: 0.001 s" in err and "(10000 Hz)" in err, err


def test_parse_kn_ratios_and_curve_table():
    assert parse_kn_ratios("0.2, 1,5") == (0.2, 1.0, 5.0)
    with pytest.raises(InputError):
        parse_kn_ratios("0,1")
    c = curve_from_stiffness_table({"model": "three-segment",
                                    "coefficients": {"K1": 3e4, "K2": 5e4, "K3": 6e4, "T1": 10.0, "T2": 40.0}})
    assert c.kind == "three-segment"
    c = curve_from_stiffness_table({"model": "spline", "table": {"dtheta": [-1e-3, 0.0, 1e-3], "tau": [-30.0, 0.0, 30.0]}})
    assert c.kind == "cubic" and c.coefficients["k1"] == pytest.approx(3e4)
    with pytest.raises(InputError, match="stiffness"):
        curve_from_stiffness_table({"model": "spline"})


def test_evaluate_logs_with_stiffness_curve(ideal_log, tmp_path, cli_run):
    """--stiffness: time responses and twin on the bench simulator with the given curve; a linear
    curve at K reproduces the linear loop (RK4 bench vs ZOH loop)."""
    path, params = ideal_log
    p = sim.PAPER_TABLE1
    curve = curve_from_stiffness_table({"model": "linear", "coefficients": {"k": p.K}})
    ev = evaluate_logs([read_log(path)], p, (1.0,), curve=curve, curve_name="linear")
    assert ev.logs[0].twin.model == "bench" and ev.logs[0].twin.relative_error < 1e-3
    assert all(v.model == "bench" for v in ev.variants)
    lin = evaluate_logs([read_log(path)], p, (1.0,))
    for a, b in zip(ev.variants, lin.variants):
        assert a.response.rms_tau_s == pytest.approx(b.response.rms_tau_s, rel=1e-6)
    # through the CLI, from a parameter file's [stiffness] table (a stiffening cubic)
    sfile = tmp_path / "stiff.toml"
    sfile.write_text('schema = "sysid.params/1"\n[model]\nR = 1.0\n[stiffness]\nmodel = "cubic"\n'
                     f'[stiffness.coefficients]\nk1 = {p.K}\nk3 = 1.0e5\n')
    code, out, err = cli_run(["evaluate", path, "--params", params, "--stiffness", sfile,
                              "--kn-ratios", "1", "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["stiffness"].startswith("cubic") and doc["variants"][0]["time_model"] == "bench"


def test_disturbance_estimated_when_the_sidecar_has_none(ideal_log, tmp_path):
    """No [disturbance] table and no d_l column: frequency, amplitude and phase come from the
    recovered d_L, and the twin runs under that fitted sine."""
    import tomllib

    path, _ = ideal_log
    log = read_log(path)
    frame = log.data.drop(columns=["d_l"])
    meta = tomllib.loads(path.with_name("prop.toml").read_text())
    meta.pop("disturbance")
    meta["signals"].pop("d_l")
    p2 = tmp_path / "nod.csv.gz"
    write_csv(p2, frame)
    write_toml(tmp_path / "nod.toml", meta)
    ev = evaluate_logs([read_log(p2)], sim.PAPER_TABLE1, (1.0,))
    le = ev.logs[0]
    assert le.disturbance_source == "estimated" and le.twin.disturbance == "fitted sine"
    assert le.disturbance_hz == pytest.approx(1.0, rel=1e-3)
    assert le.disturbance_amplitude == pytest.approx(0.5, rel=1e-3)
    assert le.twin.relative_error < 0.01


def test_variants_side_by_side_and_thinned_are_the_same(monkeypatch):
    """The variants of a long record run on threads and keep only their figures' samples: their
    figures are those of the one-by-one run that keeps every sample."""
    import numpy as np

    from experiments import evaluation
    from experiments.closedloop import disturbance_signal
    from experiments.paper import PAPER_PLANT, paper_spec

    base = paper_spec("prop", False, 1.0)
    n = evaluation.PARALLEL_SAMPLES + 1000
    d = disturbance_signal(n, 1.0 / base.sample_time, 0.5, 1.0)
    fast = evaluation.evaluate_variants(PAPER_PLANT, base, (0.2, 1.0, 5.0), d, 1.0, amplitude=0.5,
                                        keep_samples=n - 1)
    monkeypatch.setattr(evaluation, "PARALLEL_SAMPLES", n + 1)
    plain = evaluation.evaluate_variants(PAPER_PLANT, base, (0.2, 1.0, 5.0), d, 1.0, amplitude=0.5)
    assert [v.to_json() for v in fast] == [v.to_json() for v in plain]
    for a, b in zip(fast, plain):
        assert a.response.samples == n and b.response.samples is None and len(b.response.t) == n
        assert len(a.response.t) <= 4100
        assert np.nanmax(a.response.tau_s) == np.nanmax(b.response.tau_s)
