"""Closed-loop analysis against an independent continuous interconnection (python-control),
a time-domain simulation, margins by definition, and the paper's qualitative results."""

from __future__ import annotations

import math

import control
import warnings
import numpy as np
import pytest
from scipy.linalg import expm

from experiments.analysis import analyze, closed_loop, closed_loop_frf, critical_kn_ratio, sweep
from experiments.controllers import ControllerSpec, Nominal, PIDGains, build_controller
from experiments.paper import HIGH_MARGIN_PID, PAPER_PID, PAPER_PLANT, paper_spec, paper_sweep, qualitative_checks
from sysid.errors import InputError
from sysid.model import TwoMassParams, state_space

VARIANTS = [("conv1", False), ("conv1", True), ("conv2", False), ("prop", False), ("prop", True)]
FAST_PID = PIDGains(5.0, 300.0, 0.1 / 3.0, 1e-4)  # gain margin 13.6 dB < 14 dB (x5)


def _tf(num, den):
    return control.tf(list(num), list(den))


def continuous_loop(plant: TwoMassParams, spec: ControllerSpec):
    """The block diagrams of docs/controllers.md written with python-control, with the sampled loop's delay
    as a Pade approximation: (delay_samples + 1/2) T on the command (the ZOH's half sample) and
    T/2 on the held disturbance."""
    A, B, C, D = state_space(plant)
    T = spec.sample_time
    P = control.ss(A, B, C, D, inputs=["tm_p", "dl_p"], outputs=["th_m", "th_l", "ts"], name="plant")
    dm = control.tf(*control.pade((spec.delay_samples + 0.5) * T, 3), inputs="tm", outputs="tm_p", name="dm")
    dd = control.tf(*control.pade(0.5 * T, 3), inputs="dl", outputs="dl_p", name="dd")
    g, n, tau = spec.pid, spec.nominal, spec.tau_q
    s = control.tf("s")
    Q = 1 / (tau * s + 1) ** spec.order
    pid = g.kp + g.ki / s + g.kd * s / (g.tau_d * s + 1)
    systems = [P, dm, dd]
    terms = ["tm0"]
    if spec.method == "conv2":
        R, Kn = n.R, spec.K_n
        systems.append(control.tf([Kn / R], [1], inputs="th_m", outputs="a1", name="ka"))
        systems.append(control.tf([-Kn], [1], inputs="th_l", outputs="a2", name="kb"))
        systems.append(control.summing_junction(["a1", "a2"], "tshat", name="sh"))
        systems.append(control.summing_junction(["r", "-tshat"], "e", name="se"))
        pinv = (n.J_M * s**2 + n.D_M * s + Kn / R**2) / (Kn / R)
        qp = control.minreal(Q * pinv, verbose=False)
        systems.append(control.tf(qp, inputs="tshat", outputs="qp", name="qp"))
        systems.append(control.tf(Q, inputs="tm", outputs="qtm", name="qtm"))
        systems.append(control.summing_junction(["qp", "-qtm"], "dhat", name="sd"))
        terms.append("-dhat")
    else:
        systems.append(control.summing_junction(["r", "-ts"], "e", name="se"))
    if spec.method == "prop":
        systems.append(control.tf(Q, inputs="ts", outputs="qs", name="qs"))
        ql = control.minreal(Q * (n.J_L * s**2 + n.D_L * s), verbose=False)
        systems.append(control.tf(ql, inputs="th_l", outputs="ql", name="ql"))
        systems.append(control.summing_junction(["qs", "-ql"], "dlhat", name="sdl"))
        F = n.R * (n.J_M * s + n.D_M) / (n.J_L * s + n.D_L)
        systems.append(control.tf(F, inputs="dlhat", outputs="fd", name="F"))
        terms.append("-fd")
    if spec.motor_dob:
        systems.append(control.tf([-1.0 / n.R], [1], inputs="ts", outputs="tsr", name="kr"))
        systems.append(control.summing_junction(["tm", "tsr"], "wq", name="sw"))
        systems.append(control.tf(Q, inputs="wq", outputs="mq", name="mq"))
        qm = control.minreal(Q * (n.J_M * s**2 + n.D_M * s), verbose=False)
        systems.append(control.tf(qm, inputs="th_m", outputs="mqm", name="mqm"))
        systems.append(control.summing_junction(["mq", "-mqm"], "dmhat", name="sdm"))
        terms.append("dmhat")
    systems.append(control.tf(pid, inputs="e", outputs="tm0", name="pid"))
    systems.append(control.summing_junction(terms, "tm", name="stm"))
    with warnings.catch_warnings():  # the angles are unused outputs for some controllers
        warnings.simplefilter("ignore", UserWarning)
        return control.interconnect(systems, inplist=["r", "dl"], outlist=["ts"])


def _frf(sysc, f):
    return sysc.frequency_response(2 * np.pi * np.asarray(f)).complex[0]  # (n_inputs, n_f)


@pytest.mark.parametrize("method,dob,kn", [v + (1.0,) for v in VARIANTS] + [("conv2", False, 0.2), ("conv2", False, 5.0)])
def test_discrete_loop_matches_continuous_interconnection(method, dob, kn):
    spec = paper_spec(method, dob, kn)
    f = np.geomspace(0.1, 100.0, 50)  # well below the 5 kHz Nyquist frequency
    t_ref, t_dl = closed_loop_frf(PAPER_PLANT, spec, f)
    H = _frf(continuous_loop(PAPER_PLANT, spec), f)
    np.testing.assert_allclose(t_ref, H[0], rtol=0.01)
    np.testing.assert_allclose(t_dl, H[1], rtol=0.01)


def test_cobot_gear_ratio_loop_matches_continuous():
    plant = TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5e-4, D_L=3.0, K=2.4e4, R=101.0)
    base = ControllerSpec(
        "prop", True, 1e-4, 1, "tustin", PIDGains(0.05, 5.0, 0.0, 0.0), 0.02, 2, plant.K, Nominal.from_params(plant)
    )
    f = np.geomspace(0.1, 100.0, 30)
    for spec in (base, base.replace(method="conv2", motor_dob=False), base.replace(method="conv1")):
        t_ref, t_dl = closed_loop_frf(plant, spec, f)
        H = _frf(continuous_loop(plant, spec), f)
        np.testing.assert_allclose(t_ref, H[0], rtol=0.01, err_msg=spec.label)
        np.testing.assert_allclose(t_dl, H[1], rtol=0.01, err_msg=spec.label)


def _zoh(plant, T):
    A, B, _, _ = state_space(plant)
    M = np.zeros((6, 6))
    M[:4, :4], M[:4, 4:] = A * T, B * T
    E = expm(M)
    return E[:4, :4], E[:4, 4:]


def simulate(plant, spec, d_amp, f_d, n, tau_ref=0.0):
    """Time-domain loop: plant by exact ZOH (expm), controller per sample, command delayed."""
    Ad, Bd = _zoh(plant, spec.sample_time)
    ctl = build_controller(spec)
    x = np.zeros(4)
    queue = [0.0] * spec.delay_samples
    ts = np.empty(n)
    t = np.arange(n) * spec.sample_time
    for k in range(n):
        th_m, th_l = x[0], x[2]
        ts[k] = plant.K * (th_m / plant.R - th_l)
        cmd = ctl.step(tau_ref, ts[k], th_m, th_l)
        queue.append(cmd)
        u = queue.pop(0)
        x = Ad @ x + Bd @ np.array([u, d_amp * math.sin(2 * math.pi * f_d * t[k])])
    return t, ts


def test_disturbance_gain_matches_time_simulation():
    spec = paper_spec("prop", True)
    res = analyze(PAPER_PLANT, spec, disturbance_hz=5.0)
    t, ts = simulate(PAPER_PLANT, spec, 1.0, 5.0, 16000)
    sel = t > 0.8  # transient over (slowest pole radius 0.9985: 0.07 s)
    X = np.column_stack([np.sin(2 * np.pi * 5.0 * t[sel]), np.cos(2 * np.pi * 5.0 * t[sel])])
    coef, *_ = np.linalg.lstsq(X, ts[sel], rcond=None)
    assert np.hypot(*coef) == pytest.approx(res.dl_to_ts_gain, rel=2e-3)


def test_instability_seen_in_time_domain():
    unstable = paper_spec("conv2", False, 5.0).replace(pid=FAST_PID)
    stable = paper_spec("conv2", False, 5.0).replace(pid=HIGH_MARGIN_PID)
    assert not analyze(PAPER_PLANT, unstable).stable
    assert analyze(PAPER_PLANT, stable).stable
    _, ts_u = simulate(PAPER_PLANT, unstable, 0.1, 1.0, 6000)
    _, ts_s = simulate(PAPER_PLANT, stable, 0.1, 1.0, 6000)
    assert np.max(np.abs(ts_u[-500:])) > 1e3 * np.max(np.abs(ts_u[:500]))
    assert np.max(np.abs(ts_s[-2000:])) < 0.01


def _spectral_radius(A):
    w = np.linalg.eigvals(A)
    w = w[np.abs(w - 1.0) > 1e-6]  # the rigid-body angle
    return np.max(np.abs(w))


@pytest.mark.parametrize("method,dob", VARIANTS)
def test_margins_by_definition_and_python_control(method, dob):
    spec = paper_spec(method, dob, 1.0)
    res = analyze(PAPER_PLANT, spec)
    cl = closed_loop(PAPER_PLANT, spec)
    Al, Bl, Cl, Dl = cl.loop
    # closing the broken loop gives the closed loop's poles (Q's repeated poles are defective
    # eigenvalues: rounding splits them by ~sqrt(eps), hence 1e-5)
    np.testing.assert_allclose(
        np.sort(np.abs(np.linalg.eigvals(Al - Bl @ Cl))), np.sort(np.abs(np.linalg.eigvals(cl.A))), atol=1e-5
    )
    # gain margin: scaling the loop by that factor puts a pole on the unit circle
    k = 10 ** (res.gain_margin_db / 20)
    assert _spectral_radius(Al - 0.999 * k * Bl @ Cl) < 1.0 < _spectral_radius(Al - 1.001 * k * Bl @ Cl)
    # python-control's own margin search on the same discrete loop, from its frequency response
    # on a dense grid (its default 'poly' route expands a 15th-order polynomial and is unusable)
    w = 2 * np.pi * np.geomspace(0.01, 4900.0, 5000)
    gm, pm, _, wpc, wgc, _ = control.stability_margins(control.frd(control.ss(Al, Bl, Cl, Dl, spec.sample_time), w))
    assert 20 * math.log10(gm) == pytest.approx(res.gain_margin_db, abs=0.05)
    assert pm == pytest.approx(res.phase_margin_deg, abs=0.1)
    assert wgc / (2 * math.pi) == pytest.approx(res.phase_margin_hz, rel=1e-3)
    assert wpc / (2 * math.pi) == pytest.approx(res.gain_margin_hz, rel=1e-3)


def test_bandwidth_definition():
    for spec in (paper_spec("conv1"), paper_spec("conv2", False, 0.2)):
        res = analyze(PAPER_PLANT, spec)
        t, _ = closed_loop_frf(PAPER_PLANT, spec, [res.bandwidth_hz])
        assert abs(t[0]) == pytest.approx(1 / math.sqrt(2), rel=1e-6)
        assert np.all(np.abs(res.ts_ref[res.f_hz < res.bandwidth_hz]) >= 1 / math.sqrt(2))
    # a loop that follows 1/5 of its reference is slow: bandwidth 0
    assert analyze(PAPER_PLANT, paper_spec("conv2", False, 5.0)).bandwidth_hz == 0.0


def test_critical_kn_ratio_brackets_instability():
    spec = paper_spec("conv2", False, 1.0)
    r = critical_kn_ratio(PAPER_PLANT, spec, rtol=1e-4)
    assert analyze(PAPER_PLANT, spec.replace(K_n=r * 0.999 * PAPER_PLANT.K)).stable
    assert not analyze(PAPER_PLANT, spec.replace(K_n=r * 1.001 * PAPER_PLANT.K)).stable
    # about the gain-margin factor of the nominal loop (K_n scales the fed-back torque)
    gm = analyze(PAPER_PLANT, spec).gain_margin_db
    assert 20 * math.log10(r) == pytest.approx(gm, abs=1.0)


def test_sweep_variants_and_bad_input():
    res = sweep(PAPER_PLANT, paper_spec(), kn_ratios=(0.5, 2.0))
    labels = [(r.method, r.motor_dob, r.kn_ratio) for r in res]
    assert labels == [
        ("conv1", False, None),
        ("conv1", True, None),
        ("conv2", False, 0.5),
        ("conv2", False, 2.0),
        ("prop", False, None),
        ("prop", True, None),
    ]
    assert res[3].spec.K_n == pytest.approx(2.0 * PAPER_PLANT.K)
    assert set(res[0].summary()) >= {"method", "motor_dob", "kn_ratio", "stable", "bandwidth_hz", "dl_to_ts_gain"}
    with pytest.raises(InputError, match="K_n ratio"):
        sweep(PAPER_PLANT, paper_spec(), kn_ratios=(-1.0,))
    with pytest.raises(InputError, match="disturbance_hz"):
        analyze(PAPER_PLANT, paper_spec(), disturbance_hz=6000.0)


def test_paper_qualitative_results():
    checks = qualitative_checks(paper_sweep())
    assert len(checks) == 8
    for check in checks:
        assert check.holds, (check.claim, check.detail)
    # the documented PID's margins (experiments/paper.py): PM >= 45 deg, GM between 8 and 12.5 dB
    for r in paper_sweep():
        if r.kn_ratio in (None, 1.0):
            assert r.stable and r.phase_margin_deg >= 45 and 8 <= r.gain_margin_db <= 12.5, r.summary()
    assert PAPER_PID == PIDGains(1.5, 1000.0, 0.04, 3e-4)
    # Fig. 14 is a gain-margin matter: Conv2 fails where K_n/K passes the K_n = K loop's gain-margin factor
    c2 = analyze(PAPER_PLANT, paper_spec("conv2", False, 1.0))
    crit = critical_kn_ratio(PAPER_PLANT, c2.spec)
    assert crit == pytest.approx(10 ** (c2.gain_margin_db / 20), rel=0.05) and 1 < crit < 5


def test_high_margin_pid_departs_as_documented():
    """With 22 dB of gain margin Conv2 survives K_n = 5 K and its 0.2 K bandwidth falls (paper.py, docs/paper.md)."""
    spec = lambda m, r: paper_spec(m, False, r).replace(pid=HIGH_MARGIN_PID)  # noqa: E731
    nominal = analyze(PAPER_PLANT, spec("conv2", 1.0))
    assert nominal.stable and nominal.gain_margin_db > 20
    assert analyze(PAPER_PLANT, spec("conv2", 5.0)).stable
    assert analyze(PAPER_PLANT, spec("conv2", 0.2)).bandwidth_hz < nominal.bandwidth_hz
    # and a faster PID with less than 14 dB of margin goes unstable at 5 K again
    assert not analyze(PAPER_PLANT, paper_spec("conv2", False, 5.0).replace(pid=FAST_PID)).stable
    assert analyze(PAPER_PLANT, paper_spec("conv2", False, 1.0).replace(pid=FAST_PID)).stable


def test_qualitative_checks_on_another_grid():
    """The claims do not depend on the frequency grid the sweep was run on."""
    checks = qualitative_checks(paper_sweep(f_hz=np.logspace(-1, 3.5, 300)))
    assert all(c.holds for c in checks), [(c.claim, c.detail) for c in checks if not c.holds]
