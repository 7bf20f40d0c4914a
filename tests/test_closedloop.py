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


@pytest.mark.parametrize("method,mdob,kn", [("conv1", False, 1.0), ("conv2", False, 1.0), ("prop", True, 1.0),
                                            ("conv2", False, 30.0)])
def test_linear_response_kernel_is_the_dense_recursion(method, mdob, kn):
    """The side-by-side kernel of linear_response gives the dense state-space recursion's numbers
    bit for bit (every sum term by term in the same order), also where the loop diverges."""
    from experiments.analysis import closed_loop
    from experiments.closedloop import _lsim

    spec = paper_spec(method, mdob, kn)
    n = 20000
    d = disturbance_signal(n, FS, 0.5, 1.0)
    ref = np.where(np.arange(n) > 5000, 0.2, 0.0)
    got = linear_response(P, spec, ref, d)
    cl = closed_loop(P, spec)
    Y = np.full((n, 2), np.nan)
    limit = 1e6 * (0.5 + 1.0)
    k = _lsim(np.ascontiguousarray(cl.A), np.ascontiguousarray(cl.B), np.ascontiguousarray(cl.C),
              np.ascontiguousarray(cl.D), np.ascontiguousarray(np.column_stack([ref, d])), limit, Y)
    Y[k:] = np.nan
    assert got.diverged == (k < n) == (kn == 30.0)
    assert np.array_equal(got.tau_s, Y[:, 0], equal_nan=True) and np.array_equal(got.tau_m, Y[:, 1], equal_nan=True)
    if not got.diverged:
        assert got.rms_tau_s == pytest.approx(np.sqrt(np.mean(Y[:, 0] ** 2)), rel=1e-14)
        assert got.peak_tau_s == np.max(np.abs(Y[:, 0]))
    # without a reference (the evaluation's variants) the kernel leaves that input out: the same
    # numbers as the dense recursion on a reference of zeros
    got = linear_response(P, spec, None, d)
    k = _lsim(np.ascontiguousarray(cl.A), np.ascontiguousarray(cl.B), np.ascontiguousarray(cl.C),
              np.ascontiguousarray(cl.D), np.ascontiguousarray(np.column_stack([np.zeros(n), d])), limit, Y)
    Y[k:] = np.nan
    assert got.diverged == (k < n)
    assert np.array_equal(got.tau_s, Y[:, 0], equal_nan=True) and np.array_equal(got.tau_m, Y[:, 1], equal_nan=True)


def test_response_for_figures_keeps_what_the_figure_draws():
    """A response thinned for figures holds the samples of its min/max envelope: the envelope
    drawn from it is the one drawn from every sample, each block's extremes among them, and the
    run's figures are unchanged."""
    from sysid.decimate import envelope, envelope_index

    spec = paper_spec("prop", False, 1.0)
    n = 90001
    rng = np.random.default_rng(0)
    d = disturbance_signal(n, FS, 0.5, 1.0) + rng.normal(0, 0.05, n)
    full = linear_response(P, spec, d_l=d)
    thin = full.for_figures(2000)
    assert thin.samples == n and len(thin.t) <= 2100
    assert (thin.rms_tau_s, thin.peak_tau_s, thin.diverged) == (full.rms_tau_s, full.peak_tau_s, full.diverged)
    for a, b in zip(envelope(full.t, full.tau_s, 2000), envelope(thin.t, thin.tau_s, 2000)):
        assert np.array_equal(a, b)
    idx = envelope_index(full.tau_s, 2000)
    assert np.all(np.diff(idx) >= 0)
    np.testing.assert_array_equal(thin.tau_m, full.tau_m[idx])
    block = int(np.ceil(2 * n / 2000))
    for i in (0, 17, n // block - 1):
        seg = full.tau_s[i * block:(i + 1) * block]
        kept = full.tau_s[idx[(idx >= i * block) & (idx < (i + 1) * block)]]
        assert kept.min() == seg.min() and kept.max() == seg.max()
    assert full.for_figures(n) is full


def test_envelope_of_a_diverged_signal():
    """NaN samples are skipped; a block of NaNs keeps a NaN (a gap), in time order."""
    from sysid.decimate import envelope

    t = np.arange(10000) * 1e-3
    y = np.sin(t) * np.exp(t / 3)
    y[7003:] = np.nan
    te, ye = envelope(t, y, 400)
    assert np.all(np.diff(te) >= 0)
    assert np.nanmax(ye) == np.nanmax(y) and np.nanmin(ye) == np.nanmin(y)
    assert np.isnan(ye[-1]) and np.isfinite(ye[te < 7.0]).all()


@pytest.mark.parametrize("phase", [0.0, 0.7])
def test_sine_response_is_the_recursion_to_its_rounding(phase):
    """sine_response (the recursion through the start transient, then the loop's steady state)
    against linear_response on the whole record, on every variant of an evaluation: the same
    samples through the transient, the same peak, RMS and sine-fit amplitude to 1e-10 (the
    recursion's rounding, which a long record averages), every sample within 1e-7 of the
    amplitude; the diverging loop (K_n = 5 K) is the recursion itself."""
    from experiments.closedloop import SineGrid, sine_response
    from experiments.evaluation import variant_specs

    n, amp = 300_000, 0.5
    grid = SineGrid(n, FS, 1.0, phase)
    d = disturbance_signal(n, FS, amp, 1.0, phase)
    assert np.array_equal(grid.signal(amp), d)
    fast_paths = 0
    for spec, _ in variant_specs(paper_spec("conv1", False, 1.0), P, (0.2, 1.0, 5.0)):
        want = linear_response(P, spec, None, d)
        got = sine_response(P, spec, amp, grid)
        assert got.diverged == want.diverged
        if want.diverged:
            assert np.array_equal(got.tau_s, want.tau_s, equal_nan=True)
            continue
        fast_paths += not np.array_equal(got.tau_s, want.tau_s)
        scale = np.max(np.abs(want.tau_s))
        assert np.max(np.abs(got.tau_s - want.tau_s)) <= 1e-7 * scale
        assert np.max(np.abs(got.tau_m - want.tau_m)) <= 1e-7 * np.max(np.abs(want.tau_m))
        assert np.array_equal(got.tau_s[:40000], want.tau_s[:40000])  # the transient is the recursion's
        assert got.peak_tau_s == want.peak_tau_s
        assert got.rms_tau_s == pytest.approx(want.rms_tau_s, rel=1e-10)
        a_got = fit_sine(got.t, got.tau_s, 1.0)[1]
        a_want = fit_sine(want.t, want.tau_s, 1.0)[1]
        assert a_got == pytest.approx(a_want, rel=1e-10)
    assert fast_paths == 6  # every stable variant took the steady state


def test_sine_response_falls_back_on_a_short_record():
    from experiments.closedloop import SineGrid, sine_response

    spec = paper_spec("prop", False, 1.0)
    grid = SineGrid(20_000, FS, 1.0)
    got = sine_response(P, spec, 0.5, grid)
    want = linear_response(P, spec, None, disturbance_signal(20_000, FS, 0.5, 1.0))
    assert np.array_equal(got.tau_s, want.tau_s) and got.rms_tau_s == want.rms_tau_s
