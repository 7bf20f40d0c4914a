"""Closed-loop bench experiments and counterfactual runs (experiments/closedloop.py).

Independent truths: the simulator's RK4 integration of the continuous plant against the
zero-order-hold discretization of the analysis; steady-state sine amplitudes against the
loop's frequency response; the closed-loop poles against divergence in time.
"""

from __future__ import annotations

import tomllib

import numpy as np
import pytest

from experiments.analysis import analyze, closed_loop_frf, critical_kn_ratio
from experiments.closedloop import (
    bench_response,
    bench_spec,
    disturbance_experiment,
    disturbance_signal,
    linear_response,
    reference_experiment,
)
from experiments.controllers import ControllerSpec
from experiments.paper import paper_spec
from experiments.replay import fit_sine
from sysid import simulator as sim
from sysid.errors import InputError

P = sim.PAPER_TABLE1
FS = 1e4


@pytest.mark.parametrize("method,mdob,kn", [("conv1", False, 1.0), ("conv2", False, 0.2), ("prop", True, 1.0)])
def test_linear_loop_equals_bench_simulator(method, mdob, kn):
    """ZOH-discretized loop (analysis) and RK4-integrated bench (simulator kernel) agree."""
    spec = paper_spec(method, mdob, kn)
    n = 20000
    d = disturbance_signal(n, FS, 0.5, 1.0)
    a = linear_response(P, spec, d_l=d)
    b = bench_response(sim.ideal_bench(P, delay_samples=spec.delay_samples), spec, d_l=d)
    assert not a.diverged and not b.diverged
    scale = np.max(np.abs(a.tau_s))
    assert np.max(np.abs(a.tau_s - b.tau_s)) < 1e-8 * scale
    assert np.max(np.abs(a.tau_m - b.tau_m)) < 1e-8 * np.max(np.abs(a.tau_m))


@pytest.mark.parametrize("method,kn", [("conv1", 1.0), ("conv2", 1.0), ("conv2", 0.2), ("prop", 1.0)])
def test_steady_state_matches_frequency_response(method, kn):
    """The bench's steady-state amplitude and phase at 1 Hz is |T_S/d_L| of the analysis."""
    spec = paper_spec(method, False, kn)
    n = 30000
    d = disturbance_signal(n, FS, 0.5, 1.0)
    b = bench_response(sim.ideal_bench(P, delay_samples=1), spec, d_l=d)
    t = b.t[10000:]
    f, amp, ph, off = fit_sine(t, b.tau_s[10000:], freq_hz=1.0)
    g = closed_loop_frf(P, spec, [1.0])[1][0]
    assert amp == pytest.approx(0.5 * abs(g), rel=2e-3)
    assert np.angle(np.exp(1j * (ph - np.angle(g)))) == pytest.approx(0.0, abs=2e-3)


def test_divergence_beyond_the_critical_ratio():
    base = paper_spec("conv2", False, 1.0)
    crit = critical_kn_ratio(P, base)
    assert 1.5 < crit < 50.0
    d = disturbance_signal(30000, FS, 0.5, 1.0)
    stable = linear_response(P, base.replace(K_n=0.9 * crit * P.K), d_l=d)
    unstable = linear_response(P, base.replace(K_n=1.2 * crit * P.K), d_l=d)
    assert not stable.diverged and np.isfinite(stable.rms_tau_s)
    assert not analyze(P, base.replace(K_n=1.2 * crit * P.K)).stable
    assert unstable.diverged and unstable.rms_tau_s == np.inf
    bench = bench_response(sim.ideal_bench(P, delay_samples=1), base.replace(K_n=1.2 * crit * P.K), d_l=d)
    assert bench.diverged


def test_disturbance_experiment_log_and_sidecar():
    cfg = sim.paper_bench()
    spec = bench_spec(cfg, "conv2", kn_ratio=5.0)
    log = disturbance_experiment(cfg, spec, duration=0.5, amplitude=0.3, freq_hz=2.0, phase=0.1)
    f = log.frame
    assert list(f.columns[:5]) == ["t", "tau_m", "tau_s", "theta_m", "theta_l"]
    assert np.allclose(f.d_l, 0.3 * np.sin(2 * np.pi * 2.0 * np.arange(len(f)) / cfg.fs + 0.1), atol=1e-15)
    assert np.all(f.tau_ref == 0.0)
    meta = log.meta
    back = ControllerSpec.from_table(meta["controller"], "test")
    assert back == spec
    assert meta["controller"]["dob"]["K_n"] == pytest.approx(5 * P.K)
    assert meta["disturbance"] == {"kind": "sine", "signal": "d_l", "amplitude": 0.3, "freq_hz": 2.0, "phase": 0.1}
    assert meta["truth"]["K"] == P.K and list(meta)[-1] == "truth"
    assert meta["experiment"]["scenario"] == "disturbance"


def test_reference_following_step():
    cfg = sim.ideal(sim.paper_bench()).replace(delay_samples=1)
    spec = bench_spec(cfg, "prop")
    log = reference_experiment(cfg, spec, duration=1.0, kind="step", amplitude=0.2, start=0.1)
    f = log.frame
    assert f.tau_ref.iloc[0] == 0 and f.tau_ref.iloc[-1] == 0.2
    # integral action: the joint torque settles on the reference
    assert f.tau_s.iloc[-1000:].mean() == pytest.approx(0.2, rel=1e-3)
    assert log.meta["reference"]["kind"] == "step"


def test_bad_arguments():
    cfg = sim.paper_bench()
    spec = bench_spec(cfg, "prop")
    with pytest.raises(InputError, match="freq"):
        disturbance_experiment(cfg, spec, freq_hz=6000.0)
    with pytest.raises(InputError, match="duration"):
        disturbance_experiment(cfg, spec, duration=-1)
    with pytest.raises(InputError, match="reference kind"):
        reference_experiment(cfg, spec, kind="ramp")
    with pytest.raises(InputError, match="kn-ratio"):
        bench_spec(cfg, "conv2", kn_ratio=0.0)


def test_cli_simulate_disturbance(tmp_path, cli_run):
    out = tmp_path / "d.csv.gz"
    code, _, err = cli_run(["simulate", "disturbance", "--out", out, "--controller", "conv2",
                            "--kn-ratio", "5", "--duration", "0.2", "--quiet"])
    assert code == 0, err
    meta = tomllib.loads((tmp_path / "d.toml").read_text())
    assert meta["controller"]["method"] == "conv2" and meta["disturbance"]["freq_hz"] == 1.0
    code, _, err = cli_run(["simulate", "disturbance", "--out", tmp_path / "e.csv", "--controller", "pid"])
    assert code == 2 and err.count("\n") == 1 and "--controller" in err
    assert not (tmp_path / "e.csv").exists()
