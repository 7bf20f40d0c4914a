"""The paper's simulation setting (Figs. 10-12, 14) with the gains this project chose.

The paper gives the plant (Table 1, R = 1) and the DOB time constant (0.02 s) but no PID gains
and no sample time. The project's choice:

=====================  ================  ===================================================
quantity               value             why
=====================  ================  ===================================================
plant                  Table 1, R = 1    J_M 0.002, J_L 0.0057 kg m^2, D_M 0.006,
                                         D_L 0.0859 N m s/rad, K 93.6137 N m/rad
                                         (resonance 40.0 Hz, anti-resonance 20.4 Hz)
sample time            1e-4 s            10 kHz, a usual joint-torque loop rate
delay                  1 sample          command computed at row k reaches the motor at k+1
discretization         Tustin
Q(s)                   1/(0.02 s + 1)^2  the paper's DOB time constant, n = 2
kp                     1.5               proportional part below the integral corner
ki                     1000 1/s          integral corner ki/kp = 667 rad/s (106 Hz): the
                                         loop is integral-dominated up to the resonance
kd                     0.04 s            phase lead over the 40 Hz resonance; sets the
                                         crossover above it
tau_d                  3e-4 s            derivative filter (530 Hz); high-frequency gain
                                         kp + kd/tau_d = 135 (sensor-noise amplification)
=====================  ================  ===================================================

With these gains (linear analysis, :mod:`experiments.analysis`): every nominal variant (Conv1,
Prop, each with and without the motor-side DOB, Conv2 at K_n = K) is stable with a phase margin
of 46.7 deg and a gain margin of 11.3 dB (x3.7), margins a control engineer would sign off.
|T_S/T_S_ref| first falls below 1/sqrt(2) at 23.5 Hz (a sag between the anti-resonance and the
resonance; the loop follows again above it).

How the gains were chosen: a grid over kp, ki, kd, tau_d (PID on Table 1, 10 kHz, 1 sample of
delay), keeping the sets whose nominal variants all have a phase margin >= 45 deg and a gain
margin between 8 and 12.5 dB, then the one with the smallest high-frequency gain among those on
which the paper's claims hold. The gain margin is what decides the Fig. 14 claim: K_n enters
Conv2 as a gain on the fed-back torque, T_S_hat = (K_n / K) T_S for a linear spring, so Conv2
loses stability once K_n / K exceeds the gain-margin factor of its K_n = K loop
(:func:`experiments.analysis.critical_kn_ratio`: 3.69 here). The paper's experiment going
unstable at K_n = 5 K therefore says its loop had less than 14 dB (x5) of gain margin.

What holds (run :func:`qualitative_checks`; numbers for these gains, all eight hold):

* K_n = K: Conv2 and Prop suppress the 1 Hz load disturbance alike (|T_S/d_L| 2.34e-4 and
  2.34e-4) and 4.0 times better than Conv1 (9.42e-4). The factor is what Q allows: the DOB
  leaves |1 - Q(j 2 pi 1 Hz)| = 0.25 of the disturbance with tau_Q = 0.02 s.
* Prop does not change with K_n: by construction (K_n is in none of its blocks).
* K_n = 0.2 K: Conv2's suppression degrades (1.18e-3, worse than Conv1) and its bandwidth rises
  (387 Hz vs 23.5 Hz): the fed-back torque is T_S_hat = 0.2 T_S, so |T_S/T_S_ref| is about 5
  at low frequency and the mid-band sag no longer reaches 1/sqrt(2).
* K_n = 5 K: Conv2's suppression improves (4.66e-5), its bandwidth falls (0 Hz: it follows only
  K/K_n = 0.2 of the reference) and the loop is unstable (spectral radius 1.041), as in Fig. 14.

Departure worth knowing: with more gain margin the Fig. 14 instability disappears.
:data:`HIGH_MARGIN_PID` (kp 3, ki 300, kd 0.01, tau_d 3e-4: phase margin 48 deg, gain margin
22 dB, |T_S/T_S_ref| >= 1/sqrt(2) up to 157 Hz) keeps Conv2 stable up to K_n = 12.6 K, and with
it the 0.2 K bandwidth falls (135 Hz vs 157 Hz): its crossover lies above the resonance and
moves down with the 0.2 times smaller loop gain. The paper's K_n claims are therefore claims
about loops of moderate gain margin, not about every PID.
"""

from __future__ import annotations

from dataclasses import dataclass

from sysid.model import PAPER_TABLE1, TwoMassParams

from .analysis import LoopAnalysis, analyze, critical_kn_ratio, sweep
from .controllers import ControllerSpec, Nominal, PIDGains

__all__ = [
    "PAPER_PLANT",
    "PAPER_PID",
    "HIGH_MARGIN_PID",
    "PAPER_SAMPLE_TIME",
    "PAPER_DELAY_SAMPLES",
    "PAPER_TAU_Q",
    "PAPER_ORDER",
    "PAPER_KN_RATIOS",
    "PAPER_DISTURBANCE_HZ",
    "paper_spec",
    "paper_sweep",
    "Check",
    "qualitative_checks",
]

PAPER_PLANT: TwoMassParams = PAPER_TABLE1
PAPER_PID = PIDGains(kp=1.5, ki=1000.0, kd=0.04, tau_d=3e-4)
#: A PID with more gain margin (22 dB) on which two of the paper's K_n claims do not hold.
HIGH_MARGIN_PID = PIDGains(kp=3.0, ki=300.0, kd=0.01, tau_d=3e-4)
PAPER_SAMPLE_TIME = 1e-4
PAPER_DELAY_SAMPLES = 1
PAPER_TAU_Q = 0.02
PAPER_ORDER = 2
PAPER_KN_RATIOS = (0.2, 1.0, 5.0)
PAPER_DISTURBANCE_HZ = 1.0


def paper_spec(method: str = "prop", motor_dob: bool = False, kn_ratio: float = 1.0, plant: TwoMassParams = PAPER_PLANT) -> ControllerSpec:
    """The paper setting's controller: nominal parameters = ``plant``, K_n = kn_ratio * plant.K."""
    return ControllerSpec(
        method=method,
        motor_dob=motor_dob,
        sample_time=PAPER_SAMPLE_TIME,
        delay_samples=PAPER_DELAY_SAMPLES,
        discretization="tustin",
        pid=PAPER_PID,
        tau_q=PAPER_TAU_Q,
        order=PAPER_ORDER,
        K_n=kn_ratio * plant.K,
        nominal=Nominal.from_params(plant),
    )


def paper_sweep(kn_ratios=PAPER_KN_RATIOS, f_hz=None, every_ratio: bool = False) -> tuple[LoopAnalysis, ...]:
    """Every variant of the paper setting (see :func:`experiments.analysis.sweep`)."""
    return sweep(
        PAPER_PLANT, paper_spec(), kn_ratios, f_hz=f_hz, disturbance_hz=PAPER_DISTURBANCE_HZ, every_ratio=every_ratio
    )


@dataclass(frozen=True)
class Check:
    """One of the paper's qualitative claims: whether it holds here and the numbers behind it."""

    claim: str
    holds: bool
    detail: str


def qualitative_checks(results: tuple[LoopAnalysis, ...] | None = None, far_better: float = 3.0) -> tuple[Check, ...]:
    """Check the paper's claims (docs/controllers.md) on a paper sweep (without the motor-side DOB).

    ``far_better`` is the factor by which |T_S/d_L| at 1 Hz must be smaller than Conv1's
    (the ideal with Q's time constant 0.02 s is |1 - Q(j 2 pi)| = 0.25, a factor 4).
    """
    res = paper_sweep() if results is None else results
    pick = {(r.method, r.kn_ratio): r for r in res if not r.motor_dob}
    c1, pr = pick[("conv1", None)], pick[("prop", None)]
    c2 = {k: pick[("conv2", k)] for k in (0.2, 1.0, 5.0)}
    g = lambda r: r.dl_to_ts_gain  # noqa: E731
    checks = []
    ratio_alike = g(c2[1.0]) / g(pr)
    checks.append(
        Check(
            "K_n = K: Conv2 and Prop suppress the 1 Hz load disturbance alike",
            abs(ratio_alike - 1.0) < 0.1,
            f"|T_S/d_L|(1 Hz): conv2 {g(c2[1.0]):.4g}, prop {g(pr):.4g} (ratio {ratio_alike:.3f})",
        )
    )
    checks.append(
        Check(
            "K_n = K: both far better than Conv1",
            g(c2[1.0]) * far_better < g(c1) and g(pr) * far_better < g(c1),
            f"conv1 {g(c1):.4g}: conv1/conv2 = {g(c1) / g(c2[1.0]):.2f}, conv1/prop = {g(c1) / g(pr):.2f}",
        )
    )
    # on Prop's own grid and disturbance frequency, so that the comparison below may be exact
    others = [
        analyze(PAPER_PLANT, pr.spec.replace(K_n=k * PAPER_PLANT.K), f_hz=pr.f_hz, disturbance_hz=pr.disturbance_hz)
        for k in (0.2, 5.0)
    ]
    same = all(
        o.dl_to_ts_gain == pr.dl_to_ts_gain and o.bandwidth_hz == pr.bandwidth_hz and o.stable == pr.stable
        for o in others
    )
    checks.append(
        Check(
            "Prop does not change with K_n",
            same,
            "Prop at K_n = 0.2 K, K, 5 K: |T_S/d_L|(1 Hz) "
            + ", ".join(f"{o.dl_to_ts_gain:.4g}" for o in (others[0], pr, others[1]))
            + "; K_n is in none of its blocks",
        )
    )
    checks.append(
        Check(
            "K_n = 0.2 K: Conv2's bandwidth rises",
            c2[0.2].bandwidth_hz > c2[1.0].bandwidth_hz,
            f"bandwidth {c2[0.2].bandwidth_hz:.1f} Hz vs {c2[1.0].bandwidth_hz:.1f} Hz at K_n = K; "
            f"|T_S/T_S_ref| at low frequency {c2[0.2].ts_ref_dc:.3f} = K/K_n",
        )
    )
    checks.append(
        Check(
            "K_n = 0.2 K: Conv2's suppression degrades",
            g(c2[0.2]) > g(c2[1.0]),
            f"|T_S/d_L|(1 Hz) {g(c2[0.2]):.4g} vs {g(c2[1.0]):.4g}",
        )
    )
    checks.append(
        Check(
            "K_n = 5 K: Conv2's suppression improves",
            g(c2[5.0]) < g(c2[1.0]),
            f"|T_S/d_L|(1 Hz) {g(c2[5.0]):.4g} vs {g(c2[1.0]):.4g}",
        )
    )
    checks.append(
        Check(
            "K_n = 5 K: Conv2's bandwidth falls",
            c2[5.0].bandwidth_hz < c2[1.0].bandwidth_hz,
            f"bandwidth {c2[5.0].bandwidth_hz:.1f} Hz vs {c2[1.0].bandwidth_hz:.1f} Hz "
            f"(|T_S/T_S_ref| at low frequency {c2[5.0].ts_ref_dc:.3f} = K/K_n)",
        )
    )
    crit = critical_kn_ratio(PAPER_PLANT, c2[1.0].spec)
    checks.append(
        Check(
            "K_n = 5 K: Conv2 goes unstable (Fig. 14 experiment)",
            not c2[5.0].stable,
            f"linear loop spectral radius {c2[5.0].spectral_radius:.6f}; Conv2 loses stability at "
            f"K_n/K = {crit:.2f}, about the gain margin factor of the K_n = K loop "
            f"({c2[1.0].gain_margin_db:.1f} dB = x{10 ** (c2[1.0].gain_margin_db / 20):.1f})",
        )
    )
    return tuple(checks)
