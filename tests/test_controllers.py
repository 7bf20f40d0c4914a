"""Controllers: per-sample, whole-log and state-space forms agree; discretization; sidecar tables."""

from __future__ import annotations

import math

import numpy as np
import pytest
import tomllib
from hypothesis import given, settings
from hypothesis import strategies as st

from experiments.controllers import (
    DISCRETIZATIONS,
    INPUTS,
    ControllerSpec,
    Nominal,
    PIDGains,
    build_controller,
    continuous_frf,
    discrete_frf,
)
from sysid.errors import InputError
from sysid.model import PAPER_TABLE1

VARIANTS = [("conv1", False), ("conv1", True), ("conv2", False), ("prop", False), ("prop", True)]
COBOT = Nominal(J_M=1.2e-4, J_L=2.1, D_M=5e-4, D_L=3.0, R=101.0)


def spec_for(method, dob, disc="tustin", order=2, nominal=None, K_n=None, T=1e-4):
    nominal = nominal or Nominal.from_params(PAPER_TABLE1)
    return ControllerSpec(
        method=method,
        motor_dob=dob,
        sample_time=T,
        delay_samples=1,
        discretization=disc,
        pid=PIDGains(3.0, 300.0, 0.01, 3e-4),
        tau_q=0.02,
        order=order,
        K_n=K_n if K_n is not None else 2.0 * PAPER_TABLE1.K,
        nominal=nominal,
    )


def signals(n=4000, T=1e-4, R=1.0, seed=0):
    """Torque-control-like signals: slow sines, a reference step, sensor noise, encoder-sized angles."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * T
    theta_l = 0.02 * np.sin(2 * np.pi * 1.3 * t) + 1e-5 * rng.standard_normal(n)
    tau_s = 0.5 * np.sin(2 * np.pi * 3.0 * t) + 0.01 * rng.standard_normal(n)
    theta_m = R * (theta_l + tau_s / 90.0) + 1e-5 * rng.standard_normal(n)
    tau_ref = np.where(t > 0.1, 1.0, 0.0)
    return tau_ref, tau_s, theta_m, theta_l


@pytest.mark.parametrize("disc", DISCRETIZATIONS)
@pytest.mark.parametrize("order", [2, 5])  # 5: 1/(1 - Q) has complex-pair sections
@pytest.mark.parametrize("method,dob", VARIANTS)
def test_step_run_lti_agree(method, dob, disc, order):
    spec = spec_for(method, dob, disc, order)
    ctl = build_controller(spec)
    u = signals()
    y_step = np.array([ctl.step(*(a[k] for a in u)) for k in range(len(u[0]))])
    y_run = ctl.run(*u)
    y_lti = ctl.lti().run(np.column_stack(u))
    scale = np.max(np.abs(y_step))
    assert scale > 1e-3
    # The forms round differently (run: sosfilt of 1/(1 - Q); step: the loop solved per sample) and
    # the DOB loop integrates the rounding: ~1e-13 relative for n = 2, up to ~3e-12 for n = 5.
    np.testing.assert_allclose(y_run, y_step, rtol=0, atol=5e-12 * scale)
    np.testing.assert_allclose(y_lti, y_step, rtol=0, atol=1e-11 * scale)
    # reset returns to the zero state
    ctl.reset()
    assert ctl.step(*(a[0] for a in u)) == pytest.approx(y_step[0], rel=1e-15, abs=1e-300)


@pytest.mark.parametrize("disc", DISCRETIZATIONS)
@pytest.mark.parametrize("order", [2, 5])
@pytest.mark.parametrize("method,dob", VARIANTS)
def test_compiled_run_is_the_sosfilt_chain_bit_for_bit(method, dob, disc, order):
    """run (one compiled pass) gives the numbers of run_filters (scipy.signal.sosfilt per block and
    for 1 / (1 - Q)) exactly: the same operations in the same order, also with scalar inputs."""
    spec = spec_for(method, dob, disc, order)
    ctl = build_controller(spec)
    u = signals(n=3000, seed=3)
    assert np.array_equal(ctl.run(*u), ctl.run_filters(*u))
    half = (0.0, u[1], 0.25, u[3])
    assert np.array_equal(ctl.run(*half), ctl.run_filters(*half))
    assert np.array_equal(ctl.run(*u), ctl.run(*u))  # no state kept between runs


@pytest.mark.parametrize("method,dob", VARIANTS)
def test_gear_ratio_cobot(method, dob):
    """R = 101 nominal: the three forms still agree (T_S/R, K_n/R and the F filter scale with R)."""
    spec = spec_for(method, dob, nominal=COBOT, K_n=2.4e4)
    ctl = build_controller(spec)
    u = signals(3000, R=COBOT.R, seed=3)
    y_step = np.array([ctl.step(*(a[k] for a in u)) for k in range(len(u[0]))])
    scale = np.max(np.abs(y_step))
    np.testing.assert_allclose(ctl.run(*u), y_step, rtol=0, atol=1e-12 * scale)
    np.testing.assert_allclose(ctl.lti().run(np.column_stack(u)), y_step, rtol=0, atol=1e-11 * scale)


@pytest.mark.parametrize("order", [2, 3, 4])
@pytest.mark.parametrize("method,dob", VARIANTS)
def test_tustin_is_warped_continuous(method, dob, order):
    """The discrete FRF at f equals the continuous one at the Tustin-warped frequency."""
    spec = spec_for(method, dob, "tustin", order)
    T = spec.sample_time
    # from 0.5 Hz: below, evaluating the sections at z = exp(j w T) near z = 1 itself loses digits
    # (1 - 1/z ~ w T = 3e-4 at 0.5 Hz) and the 1/(1 - Q) loop amplifies it to ~1e-8
    f = np.geomspace(0.5, 0.45 / T, 60)
    fw = np.tan(np.pi * f * T) / (np.pi * T)
    d, c = discrete_frf(spec, f), continuous_frf(spec, fw)
    for name in INPUTS:
        if np.all(c[name] == 0):
            assert np.all(d[name] == 0)
            continue
        np.testing.assert_allclose(d[name], c[name], rtol=1e-8, err_msg=name)


@pytest.mark.parametrize("method,dob", VARIANTS)
def test_backward_euler_is_continuous_at_mapped_s(method, dob):
    spec = spec_for(method, dob, "backward-euler")
    T = spec.sample_time
    f = np.geomspace(0.5, 0.45 / T, 40)
    z = np.exp(2j * np.pi * f * T)
    s = (1 - 1 / z) / T
    from experiments.controllers import _network_frf, continuous_blocks  # the s-domain network at s

    c = _network_frf(continuous_blocks(spec), s)
    d = discrete_frf(spec, f)
    for name in INPUTS:
        if np.all(c[name] == 0):
            continue
        np.testing.assert_allclose(d[name], c[name], rtol=1e-8, err_msg=name)


def test_continuous_controller_matches_design_equations():
    """Hand-written formulas of docs/controllers.md (not the block network) at a few s."""
    p = PAPER_TABLE1
    f = np.array([0.3, 4.0, 40.0, 400.0])
    s = 2j * np.pi * f
    g = PIDGains(3.0, 300.0, 0.01, 3e-4)
    C = g.kp + g.ki / s + g.kd * s / (g.tau_d * s + 1)
    Q = 1 / (0.02 * s + 1) ** 2
    Kn, R = 2.0 * p.K, 1.0
    # conv2: T_M = C (r - Kn dth) - Q (Pn^-1 Kn dth - T_M)  ->  T_M (1 - Q) = C r - (C + Q Pn^-1) Kn dth
    pinv = (p.J_M * s**2 + p.D_M * s + Kn / R**2) / (Kn / R)
    c2 = continuous_frf(spec_for("conv2", False, K_n=Kn), f)
    np.testing.assert_allclose(c2["tau_ref"], C / (1 - Q), rtol=1e-12)
    np.testing.assert_allclose(c2["theta_m"], -(C + Q * pinv) * Kn / R / (1 - Q), rtol=1e-12)
    np.testing.assert_allclose(c2["theta_l"], (C + Q * pinv) * Kn / (1 - Q), rtol=1e-12)
    # prop: T_M = C (r - T_S) - F Q (T_S - (J_L s + D_L) s theta_L)
    F = R * (p.J_M * s + p.D_M) / (p.J_L * s + p.D_L)
    pr = continuous_frf(spec_for("prop", False), f)
    np.testing.assert_allclose(pr["tau_s"], -C - F * Q, rtol=1e-12)
    np.testing.assert_allclose(pr["theta_l"], F * Q * (p.J_L * s + p.D_L) * s, rtol=1e-12)
    assert np.all(pr["theta_m"] == 0)
    # conv1 + motor DOB: T_M = C (r - T_S) + Q (T_M - T_S/R - (J_M s^2 + D_M s) theta_M)
    md = continuous_frf(spec_for("conv1", True), f)
    np.testing.assert_allclose(md["tau_ref"], C / (1 - Q), rtol=1e-12)
    np.testing.assert_allclose(md["tau_s"], (-C - Q / R) / (1 - Q), rtol=1e-12)
    np.testing.assert_allclose(md["theta_m"], -Q * (p.J_M * s**2 + p.D_M * s) / (1 - Q), rtol=1e-12)


def test_controller_stable_except_integrators():
    """Blocks in sections: every pole of the realization is inside the unit circle or exactly an integrator."""
    for method, dob in VARIANTS:
        A = build_controller(spec_for(method, dob, order=4)).lti().A
        mags = np.abs(np.linalg.eigvals(A))
        assert np.all(mags < 1.0 + 1e-12), (method, dob, mags.max())


def test_long_log_run_stays_bounded():
    """600 000 samples (60 s at 10 kHz) of a bounded input: the DOB's integrating loop does not drift apart."""
    ctl = build_controller(spec_for("prop", True))
    n = 600_000
    u = signals(n, seed=5)
    y = ctl.run(*u)
    assert np.all(np.isfinite(y))
    # the first 4000 samples are what the short test compared with step
    ref = build_controller(spec_for("prop", True)).run(*(a[:4000] for a in u))
    np.testing.assert_array_equal(y[:4000], ref)


DOCUMENTED_TABLE = """
[controller]
method = "prop"            # conv1 | conv2 | prop
motor_dob = false
sample_time = 1e-4
delay_samples = 1
discretization = "tustin"
[controller.pid]
kp = 2.0
ki = 100.0
kd = 0.002
tau_d = 0.001
[controller.dob]
tau_q = 0.02
order = 2
K_n = 93.6137              # conv2
[controller.nominal]
J_M = 0.002
J_L = 0.0057
D_M = 0.006
D_L = 0.0859
R = 1.0
"""


def test_from_table_design_example_and_round_trip():
    table = tomllib.loads(DOCUMENTED_TABLE)["controller"]
    spec = ControllerSpec.from_table(table, "run.toml")
    assert spec.method == "prop" and spec.pid.kd == 0.002 and spec.K_n == 93.6137
    assert spec.nominal == Nominal(0.002, 0.0057, 0.006, 0.0859, 1.0)
    assert ControllerSpec.from_table(spec.to_table(), "x") == spec
    assert spec.to_table() == table
    c2 = spec.replace(method="conv2")
    assert ControllerSpec.from_table(c2.to_table()) == c2


@settings(max_examples=40, deadline=None)
@given(
    method=st.sampled_from(["conv1", "conv2", "prop"]),
    dob=st.booleans(),
    T=st.floats(1e-5, 1e-2),
    delay=st.integers(0, 5),
    kp=st.floats(0.0, 100.0),
    ki=st.floats(0.0, 1e4),
    tau_q=st.floats(1e-4, 1.0),
    order=st.integers(2, 6),
)
def test_table_round_trip_property(method, dob, T, delay, kp, ki, tau_q, order):
    if method == "conv2":
        dob = False
    spec = ControllerSpec(
        method, dob, T, delay, "backward-euler", PIDGains(kp + 0.1, ki, 0.0, 0.0), tau_q, order, 50.0,
        Nominal(1e-3, 2e-3, 0.0, 1e-2, 3.0),
    )
    assert ControllerSpec.from_table(spec.to_table()) == spec


def _bad(table_change, path=None):
    table = tomllib.loads(DOCUMENTED_TABLE)["controller"]
    target = table if path is None else table[path]
    table_change(target)
    return table


@pytest.mark.parametrize(
    "path,change,expect",
    [
        (None, lambda t: t.update(method="pid"), "method = 'pid'"),
        (None, lambda t: t.update(sample_time=0.0), "sample_time = 0.0"),
        (None, lambda t: t.update(sample_time="1e-4"), "sample_time = '1e-4'"),
        (None, lambda t: t.update(delay_samples=-1), "delay_samples = -1"),
        (None, lambda t: t.update(delay_samples=1.5), "delay_samples = 1.5"),
        (None, lambda t: t.update(discretization="zoh"), "discretization = 'zoh'"),
        (None, lambda t: t.update(motor_dob="yes"), "motor_dob = 'yes'"),
        (None, lambda t: t.update(method="conv2", motor_dob=True), "motor_dob = true with method = 'conv2'"),
        (None, lambda t: t.update(gain=3), "[controller] gain: unknown key"),
        (None, lambda t: t.pop("pid"), "[controller] pid is missing"),
        (None, lambda t: t.pop("nominal"), "[controller].nominal is missing"),
        ("pid", lambda t: t.update(kp=-1.0), "[controller.pid] kp = -1.0"),
        ("pid", lambda t: t.update(kp=math.nan), "[controller.pid] kp = nan"),
        ("pid", lambda t: t.update(tau_d=0.0), "[controller.pid] tau_d = 0.0"),
        ("pid", lambda t: t.update(kI=1.0), "[controller.pid] kI: unknown key"),
        ("dob", lambda t: t.update(order=1), "[controller].dob order = 1"),
        ("dob", lambda t: t.update(tau_q=-0.02), "[controller].dob tau_q = -0.02"),
        ("nominal", lambda t: t.update(J_M=0.0), "[controller.nominal] J_M = 0.0"),
        ("nominal", lambda t: t.pop("D_L"), "[controller.nominal] D_L is missing"),
    ],
)
def test_bad_tables_name_the_key(path, change, expect):
    table = _bad(change, path)
    with pytest.raises(InputError) as info:
        ControllerSpec.from_table(table, "run7.toml")
    msg = str(info.value)
    assert msg.startswith("run7.toml: ") and expect in msg, msg
    assert "\n" not in msg


def test_conv2_needs_kn_and_conv1_needs_no_nominal():
    table = tomllib.loads(DOCUMENTED_TABLE)["controller"]
    table["method"] = "conv2"
    del table["dob"]["K_n"]
    with pytest.raises(InputError, match=r"K_n is missing"):
        ControllerSpec.from_table(table, "a.toml")
    plain = {"method": "conv1", "sample_time": 1e-3, "pid": {"kp": 1.0}}
    spec = ControllerSpec.from_table(plain)
    assert spec.nominal is None and spec.delay_samples == 1 and spec.discretization == "tustin"
    assert build_controller(spec).run([1.0, 1.0], [0.0, 0.0], [0, 0], [0, 0]).tolist() == [1.0, 1.0]


def test_run_shapes():
    ctl = build_controller(spec_for("prop", True))
    assert ctl.run([], [], [], []).shape == (0,)
    one = ctl.run(1.0, 0.0, 0.0, 0.0)
    ctl.reset()
    assert one.shape == (1,) and one[0] == pytest.approx(ctl.step(1.0, 0.0, 0.0, 0.0), rel=1e-13)
    with pytest.raises(ValueError, match="one length"):
        ctl.run([1.0, 2.0], [0.0, 0.0, 0.0], 0.0, 0.0)
