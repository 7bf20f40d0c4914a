"""Bench simulator against the paper's equations and its own specification.

Truths used: the closed-form transfer functions of :mod:`sysid.model` turned
into the exact sampled (zero-order-hold) response by the Poisson sum, the
catalog forms of the stiffness curves, python-control interconnections for
closed loop, and the set statistics of the sensor effects.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sysid.errors import InputError
from sysid.model import PAPER_TABLE1, frf, g_thl_dl, g_ts_dl, state_space
from sysid.simulator import (
    COBOT_PLANT,
    BenchConfig,
    Friction,
    StiffnessCurve,
    catalog_curve,
    curve_torque,
    ideal_bench,
    paper_bench,
    position_hold_controller,
    position_hold_gains,
    simulate,
    stiffness_sweep,
    three_segment_dtheta,
)

FS = 10000.0
N_PER = 2000  # 0.2 s period, 5 Hz resolution
LINES = np.array([1, 2, 3, 4, 5, 7, 8, 9, 11, 16, 24, 40, 60, 100])  # 5 ... 500 Hz


def _settle_periods(p, n_per=N_PER, fs=FS, digits=9):
    """Periods until the slowest decaying mode of the plant is down by 10^-digits."""
    A = state_space(p)[0]
    sigma = min(-ev.real for ev in np.linalg.eigvals(A) if -ev.real > 1e-9)
    return int(math.ceil(digits * math.log(10) / sigma * fs / n_per))


def _multisine(lines=LINES, n_per=N_PER, amp=0.05, seed=3):
    rng = np.random.default_rng(seed)
    ph = rng.uniform(0, 2 * np.pi, len(lines))
    k = np.arange(n_per)
    return sum(amp * np.cos(2 * np.pi * l * k / n_per + p) for l, p in zip(lines, ph))


def _spectrum(x, n_per, lines):
    """DFT of the last period at the given bins."""
    return np.fft.rfft(np.asarray(x)[-n_per:])[lines]


def _zoh_poisson(g, f, fs, delay_samples=0, lag_hz=0.0, terms=400):
    """Exact sampled response of a strictly proper G(s) behind a ZOH (Poisson sum).

    ``sum_m G(j w_m) (1 - exp(-j w_m T)) / (j w_m T)``, ``w_m = 2 pi (f + m fs)``,
    times the whole-sample delay ``exp(-j w T d)`` (periodic in fs) and an
    optional first-order lag behind the hold.
    """
    T = 1.0 / fs
    total = np.zeros(len(f), dtype=complex)
    for m in range(-terms, terms + 1):
        fm = f + m * fs
        s = 2j * np.pi * fm
        hold = (1 - np.exp(-s * T)) / (s * T)
        lag = 1.0 / (1 + s / (2 * np.pi * lag_hz)) if lag_hz else 1.0
        total += g(fm) * hold * lag
    return total * np.exp(-2j * np.pi * f * T * delay_samples)


@pytest.mark.parametrize("delay_samples, lag_hz", [(0, 0.0), (2, 0.0), (1, 1500.0)])
def test_linear_ideal_bench_matches_model_frf(delay_samples, lag_hz):
    p = PAPER_TABLE1
    cfg = ideal_bench(p, fs=FS, delay_samples=delay_samples, current_bandwidth=lag_hz)
    u1 = _multisine()
    n_per_total = _settle_periods(p) + 1
    res = simulate(cfg, n_per_total * N_PER, tau_ff=np.tile(u1, n_per_total))
    U = _spectrum(res.frame["tau_m"], N_PER, LINES)
    f = LINES * FS / N_PER
    for j, name in enumerate(("theta_m", "theta_l", "tau_s")):
        Y = _spectrum(res.frame[name], N_PER, LINES)
        expect = _zoh_poisson(lambda fm: frf(p, fm, outputs=(name,), delay=False)[:, 0], f, FS, delay_samples, lag_hz)
        rel = np.abs(Y / U - expect) / np.abs(expect)
        assert rel.max() < 1e-6, (name, rel.max())
    # the commanded torque in the log is exactly the open-loop input
    np.testing.assert_array_equal(res.frame["tau_m"].to_numpy()[:N_PER], u1)


def test_low_frequency_response_is_model_frf_with_half_sample_hold():
    """Below 100 Hz the sampled response is the model's FRF with delay (d + 1/2) T."""
    p = PAPER_TABLE1
    d = 1
    cfg = ideal_bench(p, fs=FS, delay_samples=d)
    lines = np.array([1, 2, 3, 5, 7, 8, 9, 11, 16])  # 5 ... 80 Hz
    u1 = _multisine(lines)
    n = _settle_periods(p) + 1
    res = simulate(cfg, n * N_PER, tau_ff=np.tile(u1, n))
    U = _spectrum(res.frame["tau_m"], N_PER, lines)
    f = lines * FS / N_PER
    G = frf(p.replace(delay=(d + 0.5) / FS), f)
    for j, name in enumerate(("theta_m", "theta_l", "tau_s")):
        H = _spectrum(res.frame[name], N_PER, lines) / U
        # hold amplitude droop (w T)^2 / 24 plus aliasing of the 1/s^2 tail, both < 2e-4 here
        assert np.max(np.abs(H / G[:, j] - 1)) < 2e-3


def test_load_disturbance_response_matches_g_ts_dl_and_g_thl_dl():
    p = PAPER_TABLE1
    cfg = ideal_bench(p, fs=FS, delay_samples=1)
    d1 = _multisine(amp=0.02, seed=5)
    n = _settle_periods(p) + 1
    res = simulate(cfg, n * N_PER, d_l=np.tile(d1, n))
    assert "d_l" in res.frame.columns
    D = _spectrum(res.frame["d_l"], N_PER, LINES)
    f = LINES * FS / N_PER
    for name, g in (("tau_s", g_ts_dl), ("theta_l", g_thl_dl)):
        H = _spectrum(res.frame[name], N_PER, LINES) / D
        # d_L enters behind its own hold and without the actuation delay
        expect = _zoh_poisson(lambda fm: g(p, 2j * np.pi * fm), f, FS)
        assert np.max(np.abs(H / expect - 1)) < 1e-6, name


def test_cobot_plant_at_gear_ratio_101():
    p = COBOT_PLANT
    fs = 4000.0
    n_per = 800
    lines = np.array([1, 2, 3, 4, 5, 6, 7, 9, 12, 20, 40])  # 5 ... 200 Hz
    cfg = ideal_bench(p, fs=fs, delay_samples=1)
    u1 = _multisine(lines, n_per, amp=0.02)
    n = _settle_periods(p, n_per, fs) + 1
    res = simulate(cfg, n * n_per, tau_ff=np.tile(u1, n))
    U = _spectrum(res.frame["tau_m"], n_per, lines)
    f = lines * fs / n_per
    for name in ("theta_m", "theta_l", "tau_s"):
        H = _spectrum(res.frame[name], n_per, lines) / U
        expect = _zoh_poisson(lambda fm: frf(p, fm, outputs=(name,), delay=False)[:, 0], f, fs, 1)
        assert np.max(np.abs(H / expect - 1)) < 1e-6, name


# ---------------------------------------------------------------- stiffness curves


def test_cubic_curve_closed_form():
    c = StiffnessCurve.cubic(k1=90.0, k3=4.0e5)
    d = np.linspace(-0.05, 0.05, 101)
    np.testing.assert_allclose(curve_torque(c, d), 90.0 * d + 4.0e5 * d**3, rtol=1e-14, atol=1e-15)


@settings(max_examples=60, deadline=None)
@given(st.floats(-150.0, 150.0))
def test_three_segment_is_inverse_of_catalog_form(T):
    c = catalog_curve(hysteresis=0.0)
    d = three_segment_dtheta(c, T)
    assert curve_torque(c, d) == pytest.approx(T, rel=1e-12, abs=1e-10)


@settings(max_examples=40, deadline=None)
@given(
    st.floats(0.5, 50.0), st.floats(1.1, 5.0), st.floats(1e3, 1e5), st.floats(1e3, 1e5), st.floats(1e3, 1e5),
    st.floats(0.0, 1e-3),
)
def test_three_segment_curve_is_odd_continuous_and_monotone(T1, ratio, K1, K2, K3, lost):
    c = StiffnessCurve.three_segment(T1=T1, T2=ratio * T1, K1=K1, K2=K2, K3=K3, lost_motion=lost)
    d = np.linspace(0.0, 3 * float(three_segment_dtheta(c, c.T2)) + lost, 2001)
    t = curve_torque(c, d)
    np.testing.assert_array_equal(curve_torque(c, -d), -t)
    assert np.all(np.diff(t) >= 0)
    # continuity at the segment ends: the slope never exceeds the stiffest segment
    assert np.max(np.diff(t) / np.diff(d)) <= max(K1, K2, K3) * (1 + 1e-9)


def test_three_segment_catalog_values():
    c = StiffnessCurve.three_segment(T1=10.0, T2=30.0, K1=1e4, K2=2e4, K3=4e4)
    # hand-derived: dtheta(T1) = 1e-3, dtheta(T2) = 1e-3 + 1e-3 = 2e-3, dtheta(50) = 2e-3 + 5e-4
    d = np.array([5e-4, 1e-3, 1.5e-3, 2e-3, 2.5e-3])
    np.testing.assert_allclose(curve_torque(c, d), [5.0, 10.0, 20.0, 30.0, 50.0], rtol=1e-13)
    np.testing.assert_allclose(curve_torque(c, -d), -curve_torque(c, d), rtol=0)


def test_lost_motion_dead_band():
    c = StiffnessCurve.linear(100.0, lost_motion=2e-3)
    d = np.array([-3e-3, -1e-3, -5e-4, 0.0, 9.99e-4, 1.5e-3, 3e-3])
    np.testing.assert_allclose(curve_torque(c, d), [-0.2, 0, 0, 0, 0, 0.05, 0.2], atol=1e-15)


def test_stiffness_sweep_follows_catalog_curve():
    """Load held, slow sweep: the measured pairs lie on the catalog dtheta(T) without hysteresis."""
    curve = catalog_curve(hysteresis=0.0)
    cfg = ideal_bench(COBOT_PLANT, fs=1000.0, curve=curve)
    log = stiffness_sweep(cfg, amplitude=0.7, cycles=1, period=8.0, ramp=0.2)
    fr = log.frame
    assert np.all(fr["theta_l"] == 0.0)
    dth = fr["theta_m"].to_numpy() / COBOT_PLANT.R
    expect = three_segment_dtheta(curve, fr["tau_s"].to_numpy())
    assert np.max(np.abs(fr["tau_s"])) > 60.0  # the sweep reaches the third segment (T2 = 48)
    # residual dynamics of the locked motor side (22 Hz, lightly damped) stay tiny at this slow rate
    assert np.max(np.abs(dth - expect)) < 2e-6 * 1 + 1e-3 * np.max(np.abs(expect))
    # quasi-static balance: joint torque = R * (motor torque - motor viscous friction)
    st_ = log.result.states
    balance = COBOT_PLANT.R * (fr["tau_m"] - COBOT_PLANT.D_M * st_["omega_m"])
    assert np.max(np.abs(st_["tau_s"] - balance)) < 0.01 * np.max(np.abs(balance))
    assert log.meta["truth"]["stiffness"]["kind"] == "three-segment"
    assert log.meta["truth"]["load_lock"] is True


def test_hysteresis_band_width_and_rate_independence():
    H = 2.0
    curve = catalog_curve(hysteresis=H)
    bands = []
    for period in (8.0, 4.0):
        cfg = ideal_bench(COBOT_PLANT, fs=1000.0, curve=curve)
        log = stiffness_sweep(cfg, amplitude=0.5, cycles=2, period=period, ramp=0.2)
        st_ = log.result.states
        dth = st_["theta_m"].to_numpy() / COBOT_PLANT.R
        ts = st_["tau_s"].to_numpy()
        backbone = curve_torque(curve, dth)
        second = np.arange(len(ts)) >= len(ts) // 2  # second cycle: branches switched
        rising = np.gradient(dth) > 0
        far = np.abs(backbone) < 20.0  # away from the reversal points at the sweep ends
        up = (ts - backbone)[second & rising & far]
        down = (ts - backbone)[second & ~rising & far]
        assert np.allclose(up, H / 2, atol=0.02 * H)
        assert np.allclose(down, -H / 2, atol=0.02 * H)
        bands.append(np.median(up) - np.median(down))
    assert bands[0] == pytest.approx(H, rel=0.01)
    assert bands[1] == pytest.approx(bands[0], rel=0.005)


# ---------------------------------------------------------------- sensors and noise


def test_quantization_offsets_and_sensor_noise_statistics():
    cfg = ideal_bench(
        PAPER_TABLE1,
        counts_m=2**12,
        counts_l=2**10,
        encoder_offset_m=0.01,
        encoder_offset_l=-0.02,
        tau_s_noise=0.01,
        tau_s_offset=0.05,
        seed=11,
    )
    n = 40000
    u = 0.3 * np.sin(2 * np.pi * 3 * np.arange(n) / FS)
    res = simulate(cfg, n, tau_ff=u)
    st_ = res.states
    for side, counts, off in (("m", 2**12, 0.01), ("l", 2**10, -0.02)):
        q = 2 * np.pi / counts
        true = st_[f"theta_{side}"].to_numpy()
        meas = res.frame[f"theta_{side}"].to_numpy()
        np.testing.assert_allclose(meas, np.floor((true + off) / q) * q, rtol=0, atol=1e-12)
        err = true + off - meas
        assert err.min() >= -1e-12 and err.max() < q
        # the motion crosses hundreds of counts: error close to uniform on [0, q)
        assert np.mean(err) == pytest.approx(q / 2, rel=0.05)
        assert np.std(err) == pytest.approx(q / math.sqrt(12), rel=0.05)
    e = res.frame["tau_s"].to_numpy() - st_["tau_s"].to_numpy() - 0.05
    sigma = 0.01
    assert abs(e.mean()) < 4 * sigma / math.sqrt(n)
    assert abs(e.std() / sigma - 1) < 4 / math.sqrt(2 * n)
    assert abs(np.corrcoef(e[1:], e[:-1])[0, 1]) < 4 / math.sqrt(n)


def test_current_noise_reaches_the_motor_not_the_log():
    sigma = 0.02
    cfg = ideal_bench(PAPER_TABLE1, current_noise=sigma, seed=4)
    n = 20000
    res = simulate(cfg, n, tau_ff=np.zeros(n))
    assert np.all(res.frame["tau_m"] == 0.0)  # the log holds the command
    # ideal current loop: the torque held over sample k is command + noise
    e = res.states["tau_act"].to_numpy()[1:]
    assert abs(e.std() / sigma - 1) < 4 / math.sqrt(2 * n)
    assert np.std(res.states["omega_m"]) > 0


def test_ripple_acts_on_the_motor():
    amp, order = 0.05, 6.0
    base = ideal_bench(PAPER_TABLE1)
    n = 5000
    u = np.full(n, 0.3)
    a = simulate(base, n, tau_ff=u)
    b = simulate(base.replace(ripple_amplitude=amp, ripple_order=order), n, tau_ff=u)
    np.testing.assert_array_equal(a.frame["tau_m"], b.frame["tau_m"])
    assert not np.allclose(a.states["omega_m"], b.states["omega_m"])


def test_friction_stops_a_small_torque():
    fr = Friction(coulomb=0.05, smoothing_velocity=1e-3)
    cfg = ideal_bench(PAPER_TABLE1, motor_friction=fr)
    n = 20000
    res = simulate(cfg, n, tau_ff=np.full(n, 0.03))  # below the breakaway torque
    free = simulate(ideal_bench(PAPER_TABLE1), n, tau_ff=np.full(n, 0.03))
    # creeps at most at the smoothing velocity instead of accelerating freely
    assert abs(res.states["omega_m"].iloc[-1]) < 2e-3
    assert abs(free.states["omega_m"].iloc[-1]) > 0.1


def test_friction_switches_are_integrated_as_finely_as_a_fine_simulation():
    """Coulomb friction under a multisine on the cobot joint (R = 100, 2 kHz): with the default 8
    substeps the trajectory matches a simulation 16 times finer. RK4 across a friction switch (a
    tanh of 0.02 rad/s passed in ~20 us) had misplaced each switch's impulse, which drifted the
    angle by 0.02 rad in 6 s (0.1 rad in 12 s) and changed the friction's FRF by 1 %."""
    from sysid.excitation import design_multisine
    from sysid.model import TwoMassParams
    from sysid.simulator import cobot_bench

    plant = TwoMassParams(J_M=1.0e-4, J_L=1.0, D_M=3e-4, D_L=1.5, K=1.0e4, R=100.0)
    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=0.3, seed=5)
    u = ms.signal(periods=6)
    quiet = dict(plant=plant, curve=None, current_noise=0.0, counts_m=0, counts_l=0, tau_s_noise=0.0, ripple_amplitude=0.0,
                 motor_friction=Friction(coulomb=0.02, smoothing_velocity=0.02))
    coarse = simulate(cobot_bench(fs=2000.0, seed=1, **quiet), len(u), tau_ff=u)
    fine = simulate(cobot_bench(fs=32000.0, seed=1, delay_samples=16, substeps=8, **quiet), 16 * len(u), tau_ff=np.repeat(u, 16))
    th_c = coarse.states["theta_m"].to_numpy()
    th_f = fine.states["theta_m"].to_numpy()[::16]
    assert np.max(np.abs(th_c - th_f)) < 2e-4 * np.std(th_c)  # 0.02 % of the motion (before: 0.7 %)


def test_same_seed_same_output_bit_for_bit():
    cfg = paper_bench(seed=42, jitter=0.15)
    n = 5000
    u = _multisine(n_per=1000).repeat(1)
    u = np.tile(u, 5)
    a = simulate(cfg, n, tau_ff=u)
    b = simulate(cfg, n, tau_ff=u)
    c = simulate(cfg.replace(seed=43), n, tau_ff=u)
    assert a.frame.equals(b.frame)
    assert not a.frame["tau_s"].equals(c.frame["tau_s"])
    assert a.truth["seed"] == 42


def test_jitter_moves_timestamps_not_physics():
    cfg = paper_bench(seed=1)
    n = 20000
    u = np.tile(_multisine(n_per=1000), 20)
    a = simulate(cfg, n, tau_ff=u)
    b = simulate(cfg.replace(jitter=0.15), n, tau_ff=u)
    for name in ("tau_m", "tau_s", "theta_m", "theta_l"):
        np.testing.assert_array_equal(a.frame[name], b.frame[name])
    steps = np.diff(b.frame["t"].to_numpy()) * FS - 1
    assert steps.max() <= 0.15 and steps.min() >= -0.15
    assert steps.max() > 0.12 and steps.min() < -0.12  # the full band is used
    np.testing.assert_allclose(b.frame["t"] - a.frame["t"], 0, atol=0.075 / FS)


def test_unseeded_run_records_its_seed_and_reproduces():
    cfg = paper_bench(seed=None)
    u = np.zeros(2000)
    a = simulate(cfg, 2000, tau_ff=u)
    b = simulate(cfg.replace(seed=a.truth["seed"]), 2000, tau_ff=u)
    assert a.frame.equals(b.frame)


# ---------------------------------------------------------------- closed loop


def test_kernel_steps_the_controller_like_the_reference_recursion():
    p = PAPER_TABLE1
    g = position_hold_gains(p)
    ctrl = position_hold_controller(g["kp"], g["kd"], fs=FS, ki=20.0, tau_d=g["tau_d"])
    cfg = paper_bench(seed=2)
    n = 20000
    r = np.tile(_multisine(n_per=1000, amp=0.1), 20)
    res = simulate(cfg, n, controller=ctrl, r=r)
    fr = res.frame
    cols = {"theta_ref": np.zeros(n), "theta_m": fr["theta_m"].to_numpy(), "r": fr["r"].to_numpy()}
    U = np.column_stack([cols[name] for name in ctrl.inputs])
    np.testing.assert_allclose(fr["tau_m"].to_numpy(), ctrl.run(U), rtol=1e-12, atol=1e-12)
    assert np.max(np.abs(fr["theta_m"])) < 0.05  # the loop holds the joint


def test_position_hold_closed_loop_matches_python_control():
    control = pytest.importorskip("control")
    p = PAPER_TABLE1
    T = 1.0 / FS
    d = 1
    g = position_hold_gains(p, bandwidth_hz=5.0)
    ctrl = position_hold_controller(g["kp"], g["kd"], fs=FS, tau_d=g["tau_d"])
    cfg = ideal_bench(p, fs=FS, delay_samples=d)
    r1 = _multisine(amp=0.05)
    n = 10  # settled to 1e-9: checked against the slowest closed-loop pole below
    res = simulate(cfg, n * N_PER, controller=ctrl, r=np.tile(r1, n))
    R_ = _spectrum(res.frame["r"], N_PER, LINES)
    H = {name: _spectrum(res.frame[name], N_PER, LINES) / R_ for name in ("theta_m", "tau_m")}

    # independent interconnection: ZOH plant with delay, Tustin PD, negative feedback on theta_M
    A, B, C, D = state_space(p)
    plant = control.sample_system(control.ss(A, B[:, :1], C[:1], D[:1, :1]), T, method="zoh")
    # state-space throughout: transfer-function polynomials with poles near z = 1 lose digits
    delay = control.ss(control.tf([1.0], [1.0] + [0.0] * d, T))
    s = control.tf("s")
    pd_c = g["kp"] + g["kd"] * s / (g["tau_d"] * s + 1)
    pd_d = control.ss(control.sample_system(pd_c, T, method="tustin"))
    P = plant * delay
    theta_r = control.feedback(P, pd_d)  # theta_M / r
    tau_r = control.feedback(control.ss([], [], [], [[1.0]], T), pd_d * P)  # T_M / r
    slowest = max(abs(theta_r.poles()))
    assert (n - 1) * N_PER * math.log(slowest) < math.log(1e-9)
    w = 2 * np.pi * LINES * FS / N_PER
    for name, sys_ in (("theta_m", theta_r), ("tau_m", tau_r)):
        ref = np.asarray(sys_(np.exp(1j * w * T))).ravel()
        assert np.max(np.abs(H[name] / ref - 1)) < 1e-6, name


def test_controller_sample_time_must_match():
    ctrl = position_hold_controller(1.0, 0.01, fs=1000.0)
    with pytest.raises(InputError, match="sample_time"):
        simulate(ideal_bench(), 100, controller=ctrl, r=np.zeros(100))


# ---------------------------------------------------------------- bad input


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(substeps=0), "substeps"),
        (dict(delay_samples=-1), "delay_samples"),
        (dict(counts_m=1.5), "counts_m"),
        (dict(tau_s_noise=-1.0), "tau_s_noise"),
        (dict(jitter=0.7), "jitter"),
        (dict(fs=0.0), "fs"),
        (dict(seed=-3), "seed"),
    ],
)
def test_bad_config_names_the_parameter(kwargs, match):
    with pytest.raises(InputError, match=match):
        BenchConfig(**kwargs)


def test_bad_curves_and_signals():
    with pytest.raises(InputError, match="T2"):
        StiffnessCurve.three_segment(T1=10.0, T2=5.0, K1=1.0, K2=1.0, K3=1.0)
    with pytest.raises(InputError, match="kind"):
        StiffnessCurve(kind="quartic")
    with pytest.raises(InputError, match="tau_ff"):
        simulate(ideal_bench(), 100, tau_ff=np.zeros(99))
    with pytest.raises(InputError, match="d_l"):
        simulate(ideal_bench(), 3, d_l=[0.0, np.nan, 0.0])


# ---------------------------------------------------------------- overrides, vendor logs, CLI

import subprocess  # noqa: E402
import sys  # noqa: E402
import tomllib  # noqa: E402
from pathlib import Path  # noqa: E402

from sysid.simulator import ideal, vendor_frame, with_overrides  # noqa: E402

SYSID = Path(sys.executable).with_name("sysid")
ROOT = Path(__file__).resolve().parents[1]


def test_overrides_and_ideal():
    cfg = with_overrides(paper_bench(), {"K": 80.0, "delay_samples": 2, "motor_coulomb": 0.03, "hysteresis": 0.1})
    assert cfg.plant.K == 80.0 and cfg.stiffness.K == 80.0 and cfg.stiffness.hysteresis == 0.1
    assert cfg.delay_samples == 2 and cfg.motor_friction.coulomb == 0.03
    three = with_overrides(paper_bench(), {"T1": 1.0, "T2": 3.0, "K1": 50.0, "K2": 80.0, "K3": 100.0}, "three-segment")
    assert three.stiffness.coefficients == {"T1": 1.0, "T2": 3.0, "K1": 50.0, "K2": 80.0, "K3": 100.0}
    assert three.truth()["K"] == 50.0  # small-signal stiffness of the curve in use
    with pytest.raises(InputError, match="--set FOO"):
        with_overrides(paper_bench(), {"FOO": 1.0})
    with pytest.raises(InputError, match="integer"):
        with_overrides(paper_bench(), {"delay_samples": 1.5})
    hyst = with_overrides(paper_bench(), {"hysteresis": 0.2})
    clean = ideal(hyst)
    assert hyst.stiffness.hysteresis == 0.2 and clean.stiffness.hysteresis == 0.0
    assert clean.delay_samples == 0 and clean.counts_m == 0 and clean.tau_s_noise == 0 and clean.motor_friction.coulomb == 0


def test_vendor_frame_reads_back_through_the_map(tmp_path):
    from sysid.fileio import write_csv
    from sysid.logs import read_log

    cfg = paper_bench(seed=3, jitter=0.15, counts_m=2**14, counts_l=2**14)
    n = 3000
    res = simulate(cfg, n, tau_ff=np.tile(_multisine(n_per=1000), 3), d_l=np.zeros(n))
    frame, signals = vendor_frame(res.frame, angle_unit="counts", n_extra=20)
    assert frame.columns[0] == "" and len(frame.columns) == 1 + 1 + 2 + 3 + 20
    assert frame["q[0]"].dtype.kind == "i"
    path = tmp_path / "vendor.csv"
    write_csv(path, frame)
    log = read_log(path, maps=[f"{k}={v}" for k, v in signals.items()])
    for name in ("tau_m", "tau_s", "d_l"):
        np.testing.assert_allclose(log.data[name], res.frame[name], rtol=1e-9, atol=1e-12)
    # 2^14 counts divide the 2^24 raw counts: the angles come back exactly (to float rounding)
    for name in ("theta_m", "theta_l"):
        np.testing.assert_allclose(log.data[name], res.frame[name], rtol=0, atol=1e-12)
    np.testing.assert_allclose(log.stamps, res.frame["t"], rtol=0, atol=1e-9)  # ms with 10 digits
    # t is the reconstructed clock: the simulator's regular grid, to the line fit's error
    np.testing.assert_allclose(log.data["t"], np.arange(n) / cfg.fs, rtol=0, atol=0.01 / cfg.fs)
    assert 0.06 < log.jitter <= 0.075 + 0.01  # stamps +-jitter/2 about the clock


def _cli(args, cwd):
    return subprocess.run([str(SYSID), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=120)


def test_cli_multisine_log_sidecar_and_excitation_contract(tmp_path):
    from sysid.excitation import Multisine
    from sysid.logs import read_log

    r = _cli(["simulate", "multisine", "--samples", "2000", "--fmin", "5", "--fmax", "400", "--periods", "3",
              "--realizations", "2", "--seed", "7", "--out", "ms.csv.gz", "--quiet"], tmp_path)
    assert r.returncode == 0, r.stderr
    log = read_log(tmp_path / "ms.csv.gz")
    meta = log.meta
    assert list(meta)[:5] == ["experiment", "signals", "excitation", "truth", "provenance"]
    ex = meta["excitation"]
    for key in ("kind", "signal", "fs", "samples_per_period", "grid", "lines", "amplitudes", "periods",
                "transient_periods", "realizations", "phases", "start_samples"):
        assert key in ex, key
    assert ex["signal"] == "tau_m" and ex["periods"] == 3 and ex["realizations"] == 2
    assert ex["start_samples"] == [0, 6000] and len(ex["phases"]) == 2
    assert len(log.data) == 12000 and log.fs == pytest.approx(1e4)
    tau = log.signal("tau_m")
    for i, start in enumerate(ex["start_samples"]):
        ms = Multisine.from_table(ex, realization=i)
        np.testing.assert_allclose(tau[start : start + 2000], ms.signal(1), atol=5e-7)  # logged to 1e-6 N m
    assert not np.allclose(ex["phases"][0], ex["phases"][1])
    truth = meta["truth"]
    assert truth["R"] == 1.0 and truth["delay_samples"] == 1 and truth["seed"] == 7
    assert truth["stiffness"] == {"kind": "linear", "K": PAPER_TABLE1.K, "hysteresis": 0.0, "lost_motion": 0.0}
    assert meta["experiment"]["scenario"] == "multisine" and meta["experiment"]["seed"] == 7


def test_cli_position_hold_vendor_columns_and_excitation_file(tmp_path):
    from sysid.logs import read_log

    r = _cli(["excite", "--samples", "1000", "--fmin", "10", "--fmax", "300", "--grid", "odd", "--rms", "0.1",
              "--seed", "2", "--out", "exc.csv"], tmp_path)
    assert r.returncode == 0, r.stderr
    r = _cli(["simulate", "position-hold", "--excitation", "exc.csv", "--periods", "2", "--realizations", "1",
              "--columns", "vendor", "--angle-unit", "deg", "--no-signals-table", "--jitter", "0.15",
              "--out", "ph.csv", "--quiet"], tmp_path)
    assert r.returncode == 0, r.stderr
    meta = tomllib.loads((tmp_path / "ph.toml").read_text())
    assert "signals" not in meta
    assert meta["controller"]["method"] == "position-hold" and meta["controller"]["pid"]["kp"] > 0
    assert meta["excitation"]["signal"] == "r"
    with pytest.raises(InputError, match="time column"):
        read_log(tmp_path / "ph.csv")
    maps = ["t=timestamp:ms", "tau_m=tau_cmd[0]:mNm", "tau_s=tau_J[0]:mNm", "theta_m=q[0]:deg",
            "theta_l=q[1]:deg", "r=tau_exc[0]:mNm"]
    log = read_log(tmp_path / "ph.csv", maps=maps)
    assert log.n_columns > 90 and 0.06 < log.jitter <= 0.085  # stamps +-0.075 about the clock
    # closed loop: the total command differs from the injected multisine, the joint stays held
    r_, tau = log.signal("r"), log.signal("tau_m")
    assert np.std(tau - r_) > 0.01 * np.std(r_)
    assert np.max(np.abs(log.signal("theta_m"))) < 0.02


def test_cli_stiffness_and_bad_input_is_one_line(tmp_path):
    r = _cli(["simulate", "stiffness", "--fs", "1000", "--cycles", "1", "--period", "1", "--out", "s.csv",
              "--set", "hysteresis=1", "--json"], tmp_path)
    assert r.returncode == 0, r.stderr
    import json

    summary = json.loads(r.stdout)
    assert summary["scenario"] == "stiffness" and summary["samples"] == 1000
    meta = tomllib.loads((tmp_path / "s.toml").read_text())
    assert meta["truth"]["load_lock"] is True and meta["truth"]["stiffness"]["hysteresis"] == 1.0
    # as a user sees it: one line, exit 2, nothing written
    r = _cli(["simulate", "multisine", "--out", "x.csv", "--set", "FOO=1"], tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("sysid: error: --set FOO"), r.stderr
    # the other cases in-process (faster): the InputError that main() turns into that line
    from typer.testing import CliRunner

    import sysid_cli as cli

    for args, needle in (
        (["simulate", "multisine", "--out", "x.csv", "--plant", "robot"], "--plant"),
        (["simulate", "multisine", "--out", "x.txt"], "--out"),
        (["simulate", "multisine", "--out", "x.csv", "--periods", "two"], "--periods"),
        (["simulate", "multisine", "--out", "x.csv", "--fs", "4000", "--samples", "100", "--transient-periods", "4"], "transient_periods"),
        (["simulate", "stiffness", "--out", "x.csv", "--set", "T2=1", "--curve", "three-segment"], "T2"),
    ):
        res = CliRunner().invoke(cli.app, [a if a not in ("x.csv", "x.txt") else str(tmp_path / a) for a in args])
        assert isinstance(res.exception, InputError) and needle in str(res.exception), (args, res.exception)
        assert "\n" not in str(res.exception)
    assert not (tmp_path / "x.csv").exists() and not (tmp_path / "x.toml").exists()


def test_sample_logs_regenerate_bit_for_bit(tmp_path):
    """The stiffness sweep from sample_logs/regenerate.sh equals the shipped files byte for byte."""
    env = {**__import__("os").environ, "SYSID": str(SYSID)}
    r = subprocess.run(["bash", str(ROOT / "sample_logs" / "regenerate.sh"), str(tmp_path), "stiffness_sweep"],
                       capture_output=True, text=True, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    for name in ("stiffness_sweep.csv.gz", "stiffness_sweep.toml"):
        assert (tmp_path / name).read_bytes() == (ROOT / "sample_logs" / name).read_bytes(), name


def test_sample_multisine_log_is_the_paper_bench():
    from sysid.logs import read_log

    log = read_log(ROOT / "sample_logs" / "paper_multisine.csv.gz")
    truth, ex = log.meta["truth"], log.meta["excitation"]
    for k in ("J_M", "J_L", "D_M", "D_L", "K", "R"):
        assert truth[k] == getattr(PAPER_TABLE1, k)
    assert log.fs == pytest.approx(1e4) and truth["delay_samples"] == 1
    assert ex["grid"] == "random-odd" and ex["realizations"] >= 2
    f = np.array(ex["lines"]) * ex["fs"] / ex["samples_per_period"]
    assert f.min() <= 2.0 and f.max() >= 450.0
    assert np.sum(np.abs(f - 40.0) < 1.5) >= 2 and np.sum(np.abs(f - 20.4) < 1.5) >= 2
    # three steady periods per realization: what the fit's Coulomb-friction estimate needs
    assert ex["periods"] - ex["transient_periods"] >= 3
    # the bound on everything the tool ships in sample_logs/
    assert sum(p.stat().st_size for p in (ROOT / "sample_logs").glob("*")) < 5e6


def test_steady_velocity_balances_viscous_and_stribeck_friction():
    """Constant torque above breakaway: T = (D_M + D_L) w + F_M(w) + F_L(w) at the final velocity."""
    from scipy.optimize import brentq

    from sysid.simulator import friction_torque

    fm = Friction(coulomb=0.02, static=0.04, stribeck_velocity=0.3, smoothing_velocity=0.01)
    fl = Friction(coulomb=0.01, smoothing_velocity=0.02)
    p = PAPER_TABLE1
    cfg = ideal_bench(p, fs=2000.0, motor_friction=fm, load_friction=fl)
    T = 0.1
    n = 8000  # 4 s: rigid-body time constant (J_M + J_L) / (D_M + D_L) = 0.08 s
    res = simulate(cfg, n, tau_ff=np.full(n, T))
    w_end = res.states["omega_m"].iloc[-1]
    w_expect = brentq(lambda w: (p.D_M + p.D_L) * w + friction_torque(fm, w) + friction_torque(fl, w) - T, 1e-6, 10.0)
    assert w_end == pytest.approx(w_expect, rel=1e-6)
    assert res.states["omega_l"].iloc[-1] == pytest.approx(w_expect, rel=1e-6)


def test_gear_damping_matches_zoh_state_space():
    """Gear damping c d(dtheta)/dt: the sampled FRF equals scipy's ZOH discretization of the extended model."""
    from scipy.signal import cont2discrete

    p = PAPER_TABLE1
    c = 0.05
    R = p.R
    # eqs. (1)-(3) with T_S = K dtheta + c d(dtheta)/dt, derived here independently of the model module
    A = np.array([
        [0, 1, 0, 0],
        [-p.K / (R * R * p.J_M), -(p.D_M + c / R**2) / p.J_M, p.K / (R * p.J_M), c / (R * p.J_M)],
        [0, 0, 0, 1],
        [p.K / (R * p.J_L), c / (R * p.J_L), -p.K / p.J_L, -(p.D_L + c) / p.J_L],
    ])
    B = np.array([[0.0], [1 / p.J_M], [0.0], [0.0]])
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0], [p.K / R, c / R, -p.K, -c]])
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, np.zeros((3, 1))), 1 / FS, method="zoh")
    cfg = ideal_bench(p, fs=FS, gear_damping=c)
    u1 = _multisine()
    n = 30  # damping c shortens the settling: the resonance decays at ~ 15 /s
    assert max(abs(np.linalg.eigvals(Ad))[np.abs(np.linalg.eigvals(Ad) - 1) > 1e-9]) ** ((n - 1) * N_PER) < 1e-9
    res = simulate(cfg, n * N_PER, tau_ff=np.tile(u1, n))
    U = _spectrum(res.frame["tau_m"], N_PER, LINES)
    z = np.exp(2j * np.pi * LINES / N_PER)
    for j, name in enumerate(("theta_m", "theta_l", "tau_s")):
        expect = np.array([(Cd[j] @ np.linalg.solve(zk * np.eye(4) - Ad, Bd))[0] + Dd[j, 0] for zk in z])
        H = _spectrum(res.frame[name], N_PER, LINES) / U
        assert np.max(np.abs(H / expect - 1)) < 1e-6, name
