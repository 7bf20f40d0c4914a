"""Bench simulator: logs like a real elastic-joint bench, with known truth.

The plant is the two-mass model of the paper's eqs. 1-3 made nonlinear and
non-ideal the way hardware is: a selectable torsion stiffness curve (linear,
cubic, harmonic-drive three-segment) with optional rate-independent hysteresis
and lost motion, gear damping, motor and load friction (Coulomb, Stribeck,
viscous), an actuation delay in whole samples with zero-order hold, a
first-order current loop with torque noise, torque ripple periodic in the
motor angle, quantized encoders with offsets, a noisy torque sensor with
offset, and logging-thread timestamp jitter. It is integrated with RK4 in
``substeps`` substeps per controller sample by the numba kernel of
:mod:`sysid.simkernel`; controllers are stepped inside that kernel.

Row k of the output holds the sensors sampled at ``t_k = k / fs`` and the
command ``tau_m`` computed from them; that command acts on the motor over
``[t_{k+d}, t_{k+d+1})``, ``d = delay_samples``. For a linear ideal bench the
sampled response therefore equals the zero-order-hold discretization of
:func:`sysid.model.state_space` times ``z^-d``, which below Nyquist is close to
:func:`sysid.model.frf` with a delay of ``(d + 1/2) / fs``.

Units are SI: torques [N m], angles [rad], time [s], frequencies [Hz].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np
import pandas as pd

from . import simkernel as _k
from .errors import InputError
from .lti import CONTROLLER_INPUTS, DiscreteLTI
from .model import PAPER_TABLE1, TwoMassParams

__all__ = [
    "StiffnessCurve",
    "Friction",
    "KinematicErrorTerm",
    "kinematic_error",
    "moving_joint_sweep",
    "lara8_like_bench",
    "BenchConfig",
    "SimResult",
    "SimLog",
    "as_logged",
    "COBOT_PLANT",
    "PLANTS",
    "ideal_bench",
    "ideal",
    "with_overrides",
    "OVERRIDE_KEYS",
    "paper_bench",
    "cobot_bench",
    "catalog_curve",
    "curve_torque",
    "three_segment_dtheta",
    "friction_torque",
    "simulate",
    "position_hold_gains",
    "position_hold_controller",
    "position_hold_table",
    "default_sweep_amplitude",
    "multisine_run",
    "nonperiodic_run",
    "stiffness_sweep",
    "sidecar",
    "vendor_frame",
    "round_log",
    "VENDOR_COUNTS",
]

#: A cobot joint (gear ratio 101, harmonic drive), the example of docs/file-formats.md.
COBOT_PLANT = TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5.0e-4, D_L=3.0, K=2.4e4, R=101.0)

#: Plants by name (``sysid simulate --plant``).
PLANTS = {"paper": PAPER_TABLE1, "cobot": COBOT_PLANT}
#: Stamp models of :class:`BenchConfig`: a uniform jitter, or a real robot's logging thread.
STAMP_MODELS = ("uniform", "logger")

#: Counts per revolution of the vendor log's raw encoder columns (24-bit, multi-turn).
VENDOR_COUNTS = 2**24

_KINDS = ("linear", "cubic", "three-segment")


def _finite(name: str, value, minimum: float | None = 0.0, strict: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"parameter {name}: {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"parameter {name}: {value!r} is not finite")
    if minimum is not None and (v < minimum or (strict and v == minimum)):
        raise InputError(f"parameter {name}: {value!r} must be {'>' if strict else '>='} {minimum:g}")
    return v


@dataclass(frozen=True)
class StiffnessCurve:
    """Torsion stiffness of the gear: spring torque as a function of dtheta.

    Attributes
    ----------
    kind : str
        ``"linear"`` (T = K dtheta), ``"cubic"`` (T = k1 dtheta + k3 dtheta^3) or
        ``"three-segment"`` (harmonic-drive catalog model, below).
    K : float
        Linear stiffness [N m/rad] (``linear``).
    k1, k3 : float
        Cubic coefficients [N m/rad], [N m/rad^3] (``cubic``).
    T1, T2 : float
        Torque thresholds 0 < T1 < T2 [N m] (``three-segment``).
    K1, K2, K3 : float
        Slopes of the three segments [N m/rad] (``three-segment``). The catalog
        gives the torsion as a function of torque, odd-symmetric:
        ``dtheta = T/K1`` for ``|T| <= T1``, ``T1/K1 + (T - T1)/K2`` up to T2,
        then ``+ (T - T2)/K3``; the simulator uses its inverse.
    hysteresis : float
        Full width of the hysteresis torque band [N m]: loading and unloading
        branches lie ``hysteresis`` apart once switched. The branch state follows
        a Dahl-type law ``dh/d(dtheta) = (1 - h sign(d dtheta/dt)) / hysteresis_width``,
        so the band depends on the path of the torsion, not on its rate.
    hysteresis_width : float
        Torsion over which the branch switches (e-folding) after a reversal [rad].
    lost_motion : float
        Full width of a dead band in dtheta [rad]: no torque is transmitted while
        ``|dtheta| < lost_motion / 2``, and the curve starts at its edges.
    """

    kind: str = "linear"
    K: float = 0.0
    k1: float = 0.0
    k3: float = 0.0
    T1: float = 0.0
    T2: float = 0.0
    K1: float = 0.0
    K2: float = 0.0
    K3: float = 0.0
    hysteresis: float = 0.0
    hysteresis_width: float = 2.0e-4
    lost_motion: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise InputError(f"stiffness curve kind {self.kind!r}: expected one of {', '.join(_KINDS)}")
        for name in ("K", "k1", "k3", "T1", "T2", "K1", "K2", "K3", "hysteresis", "lost_motion"):
            object.__setattr__(self, name, _finite(f"stiffness {name}", getattr(self, name)))
        object.__setattr__(
            self, "hysteresis_width", _finite("stiffness hysteresis_width", self.hysteresis_width, strict=True)
        )
        if self.kind == "linear" and self.K <= 0:
            raise InputError(f"stiffness K: {self.K!r} must be > 0 for a linear curve")
        if self.kind == "cubic" and self.k1 <= 0:
            raise InputError(f"stiffness k1: {self.k1!r} must be > 0 for a cubic curve")
        if self.kind == "three-segment":
            for name in ("K1", "K2", "K3", "T1"):
                if getattr(self, name) <= 0:
                    raise InputError(f"stiffness {name}: {getattr(self, name)!r} must be > 0 for a three-segment curve")
            if not self.T2 > self.T1:
                raise InputError(f"stiffness T2: {self.T2!r} must be > T1 = {self.T1!r}")

    @classmethod
    def linear(cls, K: float, **extra) -> "StiffnessCurve":
        return cls(kind="linear", K=K, **extra)

    @classmethod
    def cubic(cls, k1: float, k3: float, **extra) -> "StiffnessCurve":
        return cls(kind="cubic", k1=k1, k3=k3, **extra)

    @classmethod
    def three_segment(cls, T1: float, T2: float, K1: float, K2: float, K3: float, **extra) -> "StiffnessCurve":
        return cls(kind="three-segment", T1=T1, T2=T2, K1=K1, K2=K2, K3=K3, **extra)

    @property
    def coefficients(self) -> dict[str, float]:
        """The coefficients that define this kind."""
        names = {"linear": ("K",), "cubic": ("k1", "k3"), "three-segment": ("T1", "T2", "K1", "K2", "K3")}[self.kind]
        return {n: getattr(self, n) for n in names}

    @property
    def k0(self) -> float:
        """Small-signal stiffness at dtheta = 0 (outside lost motion) [N m/rad]."""
        return {"linear": self.K, "cubic": self.k1, "three-segment": self.K1}[self.kind]

    def as_dict(self) -> dict:
        """Flat table for the sidecar: kind, its coefficients, hysteresis, lost motion."""
        d = {"kind": self.kind, **self.coefficients, "hysteresis": self.hysteresis}
        if self.hysteresis:
            d["hysteresis_width"] = self.hysteresis_width
        d["lost_motion"] = self.lost_motion
        return d


@dataclass(frozen=True)
class Friction:
    """Coulomb (optionally Stribeck) friction torque on one side [N m].

    ``F(w) = (coulomb + (static - coulomb) exp(-(w / stribeck_velocity)^2)) tanh(w / smoothing_velocity)``;
    ``static = None`` means equal to ``coulomb`` (plain smoothed Coulomb).
    Viscous friction is the plant's D_M / D_L.
    """

    coulomb: float = 0.0
    static: float | None = None
    stribeck_velocity: float = 0.05
    smoothing_velocity: float = 0.01

    def __post_init__(self) -> None:
        object.__setattr__(self, "coulomb", _finite("friction coulomb", self.coulomb))
        if self.static is not None:
            object.__setattr__(self, "static", _finite("friction static", self.static))
        for name in ("stribeck_velocity", "smoothing_velocity"):
            object.__setattr__(self, name, _finite(f"friction {name}", getattr(self, name), strict=True))

    @property
    def static_level(self) -> float:
        return self.coulomb if self.static is None else self.static

    def as_dict(self) -> dict:
        return {
            "coulomb": self.coulomb,
            "static": self.static_level,
            "stribeck_velocity": self.stribeck_velocity,
            "smoothing_velocity": self.smoothing_velocity,
        }


@dataclass(frozen=True)
class KinematicErrorTerm:
    """One sine of the gear's kinematic (transmission) error, load side [rad].

    ``amplitude * sin(order * theta + phase)`` with ``theta`` the motor angle
    (``side = "motor"``: a harmonic drive's wave generator gives order 2 and its
    harmonics) or the load angle (``side = "load"``: order 1 once per output turn).
    """

    side: str
    order: float
    amplitude: float
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.side not in ("motor", "load"):
            raise InputError(f"kinematic error side {self.side!r}: expected 'motor' or 'load'")
        object.__setattr__(self, "order", _finite("kinematic error order", self.order, strict=True))
        object.__setattr__(self, "amplitude", _finite("kinematic error amplitude", self.amplitude))
        object.__setattr__(self, "phase", _finite("kinematic error phase", self.phase, minimum=None))

    def as_dict(self) -> dict:
        return {"side": self.side, "order": self.order, "amplitude": self.amplitude, "phase": self.phase}


@dataclass(frozen=True)
class BenchConfig:
    """Everything the simulated bench is made of.

    Attributes
    ----------
    plant : TwoMassParams
        Inertias, viscous friction, gear ratio; ``plant.K`` is the torsion
        stiffness unless ``curve`` is given. ``plant.delay`` is ignored: the
        actuation delay is ``delay_samples``.
    curve : StiffnessCurve or None
        Torsion stiffness curve; None means linear with ``plant.K``.
    gear_damping : float
        Internal gear damping on d(dtheta)/dt [N m s/rad], part of the measured joint torque.
    gear_damping_quadratic : float
        Gear damping that grows with the torsion rate: a torque ``c |d(dtheta)/dt| d(dtheta)/dt``
        [N m s^2/rad^2] (turbulent or squeeze-film loss; at the resonance its equivalent viscous
        damping grows with the amplitude), which the two-mass model does not have.
    payload_inertia, payload_stiffness, payload_damping : float
        A payload on the load side [kg m^2] behind a spring [N m/rad] and a damper [N m s/rad]: a
        second, higher resonance the two-mass model does not have (the load encoder and the torque
        sensor stay on the load). 0 inertia: no payload. Far below its resonance the payload moves
        with the load, whose inertia is then ``J_L + payload_inertia``.
    motor_friction, load_friction : Friction
        Coulomb/Stribeck friction on the motor and the load side.
    delay_samples : int
        Samples between computing a command (row k) and applying it.
    current_bandwidth : float
        Current-loop bandwidth [Hz] (first-order lag); 0 means an ideal current loop.
    current_noise : float
        Standard deviation of the white torque noise the current loop adds, held over each sample [N m].
    ripple_amplitude, ripple_order, ripple_phase : float
        Torque ripple (cogging) ``-amplitude * sin(order * theta_M + phase)`` [N m] acting on the
        motor; phase 0 puts a stable detent at theta_M = 0, where the bench starts.
    counts_m, counts_l : int
        Encoder counts per revolution, motor and load side; 0 means not quantized.
        The reading is ``floor((theta + offset) / q) * q`` with ``q = 2 pi / counts``.
    encoder_offset_m, encoder_offset_l : float
        Encoder zero offsets [rad].
    tau_s_noise, tau_s_offset : float
        Torque-sensor white noise standard deviation and offset [N m].
    substeps : int
        RK4 substeps per controller sample.
    fs : float
        Controller (and log) sample rate [Hz].
    seed : int or None
        Seed of the numpy Generator for every random stream; None draws one (recorded in the truth).
    load_lock : bool
        Load side held at theta_L = 0 (stiffness sweep).
    jitter : float
        Logging-thread timestamp jitter: each time step deviates by up to ``jitter``
        (relative, e.g. 0.15) from ``1/fs``; the physics stays on the regular grid.
    stamps : str
        ``"uniform"`` (the ``jitter`` above) or ``"logger"``: a real robot's non-real-time logging
        thread, measured on a cobot's logs: stamps about 1 % of the period off their slot with a
        heavy (Student t) tail, a fraction ``late_rate`` of the samples stamped 0.55-0.85 periods
        late (a late stamp followed by an on-time one: two stamps nearest one slot, none in the slot
        before), and a fraction ``drop_rate`` of the slots without a sample (runs of one to a few).
        The physics stays on the regular grid; the first and last slot are always logged.
    drop_rate, late_rate : float
        Fractions of dropped slots and of late stamps of the ``"logger"`` model (0 to 0.2).
    torque_limit : float
        Drive torque limit [N m]: the applied command is clipped to +-torque_limit
        (the logged tau_m is the command before the limit); 0 means no limit.
    gravity, gravity_phase : float
        Gravity torque on the load ``gravity * sin(theta_L + gravity_phase)`` [N m, rad].
    kinematic_error : tuple of KinematicErrorTerm
        The gear's kinematic error (at most four terms); the spring sees the
        torsion without it, the encoders see it.
    """

    plant: TwoMassParams = PAPER_TABLE1
    curve: StiffnessCurve | None = None
    gear_damping: float = 0.0
    gear_damping_quadratic: float = 0.0
    payload_inertia: float = 0.0
    payload_stiffness: float = 0.0
    payload_damping: float = 0.0
    motor_friction: Friction = field(default_factory=Friction)
    load_friction: Friction = field(default_factory=Friction)
    delay_samples: int = 0
    current_bandwidth: float = 0.0
    current_noise: float = 0.0
    ripple_amplitude: float = 0.0
    ripple_order: float = 0.0
    ripple_phase: float = 0.0
    counts_m: int = 0
    counts_l: int = 0
    encoder_offset_m: float = 0.0
    encoder_offset_l: float = 0.0
    tau_s_noise: float = 0.0
    tau_s_offset: float = 0.0
    substeps: int = 8
    fs: float = 10000.0
    seed: int | None = 0
    load_lock: bool = False
    jitter: float = 0.0
    torque_limit: float = 0.0
    gravity: float = 0.0
    gravity_phase: float = 0.0
    kinematic_error: tuple = ()
    stamps: str = "uniform"
    drop_rate: float = 0.0
    late_rate: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.plant, TwoMassParams):
            raise InputError(f"parameter plant: expected TwoMassParams, got {type(self.plant).__name__}")
        for name in ("gear_damping", "gear_damping_quadratic", "payload_inertia", "payload_stiffness", "payload_damping",
                     "current_bandwidth", "current_noise", "ripple_amplitude", "tau_s_noise", "torque_limit"):
            object.__setattr__(self, name, _finite(name, getattr(self, name)))
        for name in ("ripple_order", "ripple_phase", "encoder_offset_m", "encoder_offset_l", "tau_s_offset"):
            object.__setattr__(self, name, _finite(name, getattr(self, name), minimum=None))
        object.__setattr__(self, "fs", _finite("fs", self.fs, strict=True))
        for name, lo in (("delay_samples", 0), ("counts_m", 0), ("counts_l", 0), ("substeps", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"parameter {name}: {v!r} must be an integer >= {lo}")
            object.__setattr__(self, name, int(v))
        j = _finite("jitter", self.jitter)
        if j >= 0.5:
            raise InputError(f"parameter jitter: {j!r} must be < 0.5 (relative deviation of a time step)")
        object.__setattr__(self, "jitter", j)
        if self.stamps not in STAMP_MODELS:
            raise InputError(f"parameter stamps: {self.stamps!r}; expected one of {', '.join(STAMP_MODELS)}")
        for name in ("drop_rate", "late_rate"):
            v = _finite(name, getattr(self, name))
            if v > 0.2:
                raise InputError(f"parameter {name}: {v!r} must be at most 0.2 (a fraction of the samples)")
            if v and self.stamps != "logger":
                raise InputError(f"parameter {name}: {v!r} needs stamps = 'logger' (the uniform model drops nothing)")
            object.__setattr__(self, name, v)
        object.__setattr__(self, "load_lock", bool(self.load_lock))
        object.__setattr__(self, "gravity", _finite("gravity", self.gravity, minimum=None))
        object.__setattr__(self, "gravity_phase", _finite("gravity_phase", self.gravity_phase, minimum=None))
        ke = tuple(self.kinematic_error)
        if len(ke) > _k.KE_TERMS or not all(isinstance(t, KinematicErrorTerm) for t in ke):
            raise InputError(f"parameter kinematic_error: expected at most {_k.KE_TERMS} KinematicErrorTerm")
        object.__setattr__(self, "kinematic_error", ke)
        if self.seed is not None:
            if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
                raise InputError(f"parameter seed: {self.seed!r} must be a non-negative integer or None")
            object.__setattr__(self, "seed", int(self.seed))
        if self.payload_inertia and not self.payload_stiffness:
            raise InputError("parameter payload_stiffness: a payload needs a spring > 0 N m/rad to the load")
        if self.current_bandwidth and self.current_bandwidth * 2 * math.pi / (self.fs * self.substeps) > 1.0:
            raise InputError(
                f"parameter current_bandwidth: {self.current_bandwidth:g} Hz is too fast for fs*substeps = "
                f"{self.fs * self.substeps:g} Hz; raise substeps"
            )

    @property
    def stiffness(self) -> StiffnessCurve:
        """The torsion curve in use (``curve`` or linear with ``plant.K``)."""
        return self.curve if self.curve is not None else StiffnessCurve.linear(self.plant.K)

    def replace(self, **changes) -> "BenchConfig":
        return replace(self, **changes)

    def truth(self) -> dict:
        """Everything the simulator uses, as a TOML-ready table."""
        p = self.plant
        t = {
            "J_M": p.J_M,
            "J_L": p.J_L,
            "D_M": p.D_M,
            "D_L": p.D_L,
            "K": self.stiffness.k0,
            "R": p.R,
            "delay_samples": self.delay_samples,
            "delay": self.delay_samples / self.fs,
            "delay_zoh": (self.delay_samples + 0.5) / self.fs,
            "fs": self.fs,
            "substeps": self.substeps,
            "integrator": "rk4",
            "gear_damping": self.gear_damping,
            "current_bandwidth": self.current_bandwidth,
            "current_noise": self.current_noise,
            "ripple_amplitude": self.ripple_amplitude,
            "ripple_order": self.ripple_order,
            "ripple_phase": self.ripple_phase,
            "counts_m": self.counts_m,
            "counts_l": self.counts_l,
            "encoder_offset_m": self.encoder_offset_m,
            "encoder_offset_l": self.encoder_offset_l,
            "tau_s_noise": self.tau_s_noise,
            "tau_s_offset": self.tau_s_offset,
            "load_lock": self.load_lock,
            "jitter": self.jitter,
            "torque_limit": self.torque_limit,
            "stiffness": self.stiffness.as_dict(),
            "motor_friction": self.motor_friction.as_dict(),
            "load_friction": self.load_friction.as_dict(),
        }
        if self.gear_damping_quadratic:  # only when used: the shipped logs' truth tables stay as they were
            t["gear_damping_quadratic"] = self.gear_damping_quadratic
        if self.payload_inertia:
            t["payload"] = {"inertia": self.payload_inertia, "stiffness": self.payload_stiffness,
                            "damping": self.payload_damping}
        if self.gravity:
            t["gravity"] = {"amplitude": self.gravity, "phase": self.gravity_phase}
        if self.kinematic_error:
            t["kinematic_error"] = [term.as_dict() for term in self.kinematic_error]
        if self.stamps != "uniform":
            t.update(stamps=self.stamps, drop_rate=self.drop_rate, late_rate=self.late_rate)
        if self.seed is not None:
            t["seed"] = self.seed
        return t


def ideal_bench(plant: TwoMassParams = PAPER_TABLE1, fs: float = 10000.0, **changes) -> BenchConfig:
    """A linear bench with every non-ideal effect off (the model's equations only)."""
    return BenchConfig(plant=plant, fs=fs, **changes)


def paper_bench(fs: float = 10000.0, seed: int | None = 0, **changes) -> BenchConfig:
    """The paper's motor bench (Table 1, R = 1) with realistic hardware effects.

    One sample of actuation delay, a 1.5 kHz current loop with 2 mN m noise,
    6th-order cogging ripple of 1 mN m, motor Coulomb friction 2 mN m, load
    Coulomb 1 mN m, 2^18 / 2^20 counts per revolution, torque sensor noise
    5 mN m with a 20 mN m offset, and a 3 N m drive torque limit (the peak torque
    of a servo motor of this inertia; an unstable loop saturates there instead of
    diverging, as on the bench of the paper's Fig. 14).

    The rigid-body mode of the open-loop bench is free: under excitation its
    angles drift by a few mrad per period (cogging and friction rectify part of
    the vibration), as on a real free-running bench.
    """
    base = dict(
        plant=PAPER_TABLE1,
        delay_samples=1,
        current_bandwidth=1500.0,
        current_noise=0.002,
        ripple_amplitude=0.001,
        ripple_order=6.0,
        motor_friction=Friction(coulomb=0.002, smoothing_velocity=0.01),
        load_friction=Friction(coulomb=0.001, smoothing_velocity=0.01),
        counts_m=2**18,
        counts_l=2**20,
        tau_s_noise=0.005,
        tau_s_offset=0.02,
        torque_limit=3.0,
        fs=fs,
        seed=seed,
    )
    base.update(changes)
    return BenchConfig(**base)


def catalog_curve(hysteresis: float = 2.0, lost_motion: float = 0.0) -> StiffnessCurve:
    """A harmonic-drive-like three-segment curve (load side, size-25 class, ratio 100)."""
    return StiffnessCurve.three_segment(
        T1=14.0, T2=48.0, K1=3.1e4, K2=5.0e4, K3=5.7e4, hysteresis=hysteresis, hysteresis_width=2e-5,
        lost_motion=lost_motion,
    )


def cobot_bench(fs: float = 4000.0, seed: int | None = 0, **changes) -> BenchConfig:
    """A cobot joint (R = 101, harmonic drive with the catalog three-segment curve)."""
    base = dict(
        plant=COBOT_PLANT,
        curve=catalog_curve(),
        delay_samples=1,
        current_bandwidth=1000.0,
        current_noise=0.001,
        ripple_amplitude=0.002,
        ripple_order=8.0,
        motor_friction=Friction(coulomb=0.02, static=0.03, stribeck_velocity=0.5, smoothing_velocity=0.02),
        load_friction=Friction(),
        counts_m=2**17,
        counts_l=2**19,
        tau_s_noise=0.1,
        tau_s_offset=0.5,
        fs=fs,
        seed=seed,
    )
    base.update(changes)
    return BenchConfig(**base)


_PLANT_KEYS = ("J_M", "J_L", "D_M", "D_L", "K", "R")
_INT_KEYS = ("delay_samples", "counts_m", "counts_l", "substeps", "seed")
_CONFIG_KEYS = (
    "gear_damping", "gear_damping_quadratic", "payload_inertia", "payload_stiffness", "payload_damping",
    "current_bandwidth", "current_noise", "ripple_amplitude", "ripple_order", "ripple_phase",
    "encoder_offset_m", "encoder_offset_l", "tau_s_noise", "tau_s_offset", "fs", "jitter", "torque_limit",
    "drop_rate", "late_rate",
) + _INT_KEYS
_FRICTION_KEYS = ("coulomb", "static", "stribeck_velocity", "smoothing_velocity")
_CURVE_KEYS = ("K1", "K2", "K3", "T1", "T2", "k1", "k3", "hysteresis", "hysteresis_width", "lost_motion")

#: Names :func:`with_overrides` accepts.
OVERRIDE_KEYS = (
    _PLANT_KEYS
    + _CONFIG_KEYS
    + tuple(f"motor_{k}" for k in _FRICTION_KEYS)
    + tuple(f"load_{k}" for k in _FRICTION_KEYS)
    + _CURVE_KEYS
    + ("load_lock",)
)


def ideal(config: BenchConfig) -> BenchConfig:
    """The same plant and stiffness curve with every non-ideal effect off.

    No friction besides D_M / D_L, no delay, ideal current loop without noise,
    no ripple, no quantization, offsets, sensor noise or jitter; the curve loses
    hysteresis and lost motion.
    """
    curve = config.curve
    if curve is not None:
        curve = replace(curve, hysteresis=0.0, lost_motion=0.0)
    return BenchConfig(
        plant=config.plant, curve=curve, fs=config.fs, substeps=config.substeps, seed=config.seed,
        load_lock=config.load_lock,
    )


def with_overrides(config: BenchConfig, values: Mapping[str, float], curve_kind: str | None = None) -> BenchConfig:
    """A copy of ``config`` with named settings changed (``sysid simulate --set NAME=VALUE``).

    Names: plant parameters ``J_M J_L D_M D_L K R``; bench settings
    (``delay_samples``, ``current_bandwidth`` [Hz], ``tau_s_noise`` [N m], ...);
    friction as ``motor_coulomb``, ``load_static``, ...; stiffness-curve
    coefficients ``K1 K2 K3 T1 T2 k1 k3 hysteresis hysteresis_width lost_motion``.
    ``K`` sets the plant's stiffness and, for a linear curve, the curve's.
    ``curve_kind`` switches the curve (``linear`` uses the plant's K; ``cubic``
    starts from ``k1 = K``, ``k3 = 0``; ``three-segment`` from :func:`catalog_curve`).
    """
    values = dict(values)
    unknown = [k for k in values if k not in OVERRIDE_KEYS]
    if unknown:
        raise InputError(f"--set {unknown[0]}: unknown setting; expected one of {', '.join(OVERRIDE_KEYS)}")
    plant = config.plant.replace(**{k: values[k] for k in _PLANT_KEYS if k in values})
    curve = config.curve
    extras = {}
    if curve is not None:
        extras = {k: getattr(curve, k) for k in ("hysteresis", "hysteresis_width", "lost_motion")}
    kind = curve_kind or (curve.kind if curve is not None else "linear")
    if kind not in _KINDS:
        raise InputError(f"--curve {kind!r}: expected one of {', '.join(_KINDS)}")
    if curve is None or curve.kind != kind:
        if kind == "linear":
            curve = StiffnessCurve.linear(plant.K, **extras)
        elif kind == "cubic":
            curve = StiffnessCurve.cubic(plant.K, 0.0, **extras)
        else:
            curve = replace(catalog_curve(), **extras) if extras else catalog_curve()
    if kind == "linear":
        curve = replace(curve, K=plant.K)
    curve_changes = {k: values[k] for k in _CURVE_KEYS if k in values}
    if curve_changes:
        curve = replace(curve, **curve_changes)
    if kind == "linear" and curve.hysteresis == 0 and curve.lost_motion == 0:
        curve = None  # plain linear: the plant's K
    friction = {}
    for side, fr in (("motor", config.motor_friction), ("load", config.load_friction)):
        ch = {k: values[f"{side}_{k}"] for k in _FRICTION_KEYS if f"{side}_{k}" in values}
        friction[f"{side}_friction"] = replace(fr, **ch) if ch else fr
    changes = {}
    for k in _CONFIG_KEYS:
        if k in values:
            v = values[k]
            if k in _INT_KEYS:
                if float(v) != int(float(v)):
                    raise InputError(f"--set {k}={v!r}: expected an integer")
                v = int(float(v))
            changes[k] = v
    if "load_lock" in values:
        changes["load_lock"] = bool(values["load_lock"])
    return replace(config, plant=plant, curve=curve, **friction, **changes)


def _param_vector(cfg: BenchConfig) -> np.ndarray:
    p = np.zeros(_k.N_PARAMS)
    pl = cfg.plant
    c = cfg.stiffness
    p[_k.P_JM], p[_k.P_JL], p[_k.P_DM], p[_k.P_DL], p[_k.P_R] = pl.J_M, pl.J_L, pl.D_M, pl.D_L, pl.R
    _fill_curve(p, c)
    p[_k.P_CGEAR] = cfg.gear_damping
    p[_k.P_CQUAD] = cfg.gear_damping_quadratic
    p[_k.P_JP], p[_k.P_KP], p[_k.P_DP] = cfg.payload_inertia, cfg.payload_stiffness, cfg.payload_damping
    for side, fr in (("M", cfg.motor_friction), ("L", cfg.load_friction)):
        p[getattr(_k, f"P_FC{side}")] = fr.coulomb
        p[getattr(_k, f"P_FS{side}")] = fr.static_level
        p[getattr(_k, f"P_VS{side}")] = fr.stribeck_velocity
        p[getattr(_k, f"P_VC{side}")] = fr.smoothing_velocity
    p[_k.P_WCUR] = 2 * math.pi * cfg.current_bandwidth
    p[_k.P_RIPA], p[_k.P_RIPN], p[_k.P_RIPP] = cfg.ripple_amplitude, cfg.ripple_order, cfg.ripple_phase
    p[_k.P_LOCK] = 1.0 if cfg.load_lock else 0.0
    p[_k.P_CPRM], p[_k.P_CPRL] = cfg.counts_m, cfg.counts_l
    p[_k.P_OFFM], p[_k.P_OFFL] = cfg.encoder_offset_m, cfg.encoder_offset_l
    p[_k.P_TSOFF] = cfg.tau_s_offset
    p[_k.P_TLIM] = cfg.torque_limit
    p[_k.P_GRAV], p[_k.P_GPHASE] = cfg.gravity, cfg.gravity_phase
    for i, term in enumerate(cfg.kinematic_error):
        j = _k.P_KE + 4 * i
        p[j : j + 4] = (0.0 if term.side == "motor" else 1.0, term.order, term.amplitude, term.phase)
    return p


def _fill_curve(p: np.ndarray, c: StiffnessCurve) -> None:
    p[_k.P_KIND] = float(_KINDS.index(c.kind))
    if c.kind == "linear":
        p[_k.P_C1] = c.K
    elif c.kind == "cubic":
        p[_k.P_C1], p[_k.P_C2] = c.k1, c.k3
    else:
        p[_k.P_C1], p[_k.P_C2], p[_k.P_C3], p[_k.P_T1], p[_k.P_T2] = c.K1, c.K2, c.K3, c.T1, c.T2
    p[_k.P_HYST], p[_k.P_HWIDTH], p[_k.P_LOST] = c.hysteresis, c.hysteresis_width, c.lost_motion


def curve_torque(curve: StiffnessCurve, dtheta) -> np.ndarray:
    """Static spring torque of ``curve`` at torsions ``dtheta`` [rad] -> [N m].

    The backbone curve with its lost motion; the hysteresis band (``+-hysteresis/2``
    around it, depending on the branch) is not included.
    """
    p = np.zeros(_k.N_PARAMS)
    _fill_curve(p, curve)
    d = np.asarray(dtheta, dtype=float)
    return _k.curve_torque_array(p, np.ascontiguousarray(d.ravel())).reshape(d.shape)


def friction_torque(friction: Friction, omega) -> np.ndarray:
    """Coulomb / Stribeck friction torque [N m] at velocities ``omega`` [rad/s] (viscous part excluded)."""
    w = np.asarray(omega, dtype=float)
    level = np.full_like(w, friction.coulomb)
    if friction.static_level != friction.coulomb:
        level = friction.coulomb + (friction.static_level - friction.coulomb) * np.exp(-((w / friction.stribeck_velocity) ** 2))
    return level * np.tanh(w / friction.smoothing_velocity)


def three_segment_dtheta(curve: StiffnessCurve, torque) -> np.ndarray:
    """The catalog form: torsion [rad] as a function of torque [N m] (lost motion excluded)."""
    if curve.kind != "three-segment":
        raise InputError(f"stiffness curve kind {curve.kind!r}: three_segment_dtheta needs 'three-segment'")
    T = np.asarray(torque, dtype=float)
    a = np.abs(T)
    d = np.where(
        a <= curve.T1,
        a / curve.K1,
        np.where(
            a <= curve.T2,
            curve.T1 / curve.K1 + (a - curve.T1) / curve.K2,
            curve.T1 / curve.K1 + (curve.T2 - curve.T1) / curve.K2 + (a - curve.T2) / curve.K3,
        ),
    )
    return np.sign(T) * d


@dataclass(frozen=True)
class SimResult:
    """Output of :func:`simulate`.

    Attributes
    ----------
    frame : pandas.DataFrame
        The log in canonical signals, SI: ``t`` [s] (with jitter when set),
        ``tau_m`` (the command computed at each row) [N m], ``tau_s`` (measured)
        [N m], ``theta_m``, ``theta_l`` (quantized, with offsets) [rad], and
        ``r``, ``tau_ref``, ``d_l`` [N m] where they were given.
    truth : dict
        Every setting the simulator used (TOML-ready), see :meth:`BenchConfig.truth`.
    states : pandas.DataFrame
        True plant states at the sample instants: ``theta_m``, ``omega_m``,
        ``theta_l``, ``omega_l``, ``tau_s`` (transmitted torque, no sensor
        effects), ``tau_act`` (current-loop output torque; with an ideal current loop
        the torque held over the previous sample), ``h`` (hysteresis branch, -1 ... 1).
    """

    frame: pd.DataFrame
    truth: dict
    states: pd.DataFrame


def _per_sample(name: str, values, n: int) -> np.ndarray | None:
    if values is None:
        return None
    a = np.asarray(values, dtype=float)
    if a.ndim == 0:
        a = np.full(n, float(a))
    if a.shape != (n,):
        raise InputError(f"parameter {name}: expected {n} samples (one per row), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        i = int(np.argmax(~np.isfinite(a)))
        raise InputError(f"parameter {name}: sample {i} is {a[i]!r}, expected a finite number")
    return np.ascontiguousarray(a)


def _controller_arrays(controller: DiscreteLTI | None, fs: float):
    if controller is None:
        return np.zeros((0, 0)), np.zeros((0, 6)), np.zeros(0), np.zeros(6), ()
    if not isinstance(controller, DiscreteLTI):
        raise InputError(f"parameter controller: expected a DiscreteLTI, got {type(controller).__name__}")
    if not math.isclose(controller.sample_time * fs, 1.0, rel_tol=1e-9):
        raise InputError(
            f"parameter controller: sample_time {controller.sample_time:g} s does not match the bench's 1/fs = {1 / fs:g} s"
        )
    nc = controller.n_states
    B = np.zeros((nc, 6))
    D = np.zeros(6)
    for j, name in enumerate(controller.inputs):
        col = CONTROLLER_INPUTS.index(name)
        B[:, col] += controller.B[:, j]
        D[col] += controller.D[0, j]
    return (
        np.ascontiguousarray(controller.A),
        B,
        np.ascontiguousarray(controller.C[0]),
        D,
        controller.inputs,
    )


def _streams(seed: int, n: int, cfg: BenchConfig):
    """Independent random streams (current noise, sensor noise, jitter, logger) from one seed.

    Returns the noises, each slot's stamp offset [s] and the mask of slots logged.
    """
    gens = [np.random.default_rng(s) for s in np.random.SeedSequence(seed).spawn(4)]
    i_noise = gens[0].standard_normal(n) * cfg.current_noise if cfg.current_noise else np.zeros(n)
    s_noise = gens[1].standard_normal(n) * cfg.tau_s_noise if cfg.tau_s_noise else np.zeros(n)
    if cfg.stamps == "logger":
        stamp, kept = _logger_stamps(gens[3], n, cfg.drop_rate, cfg.late_rate)
        return i_noise, s_noise, stamp / cfg.fs, kept
    # +-jitter/2 on each stamp keeps every step within +-jitter of 1/fs
    stamp = gens[2].uniform(-0.5, 0.5, n) * cfg.jitter / cfg.fs if cfg.jitter else np.zeros(n)
    return i_noise, s_noise, stamp, np.ones(n, dtype=bool)


#: Runs of dropped slots: a run continues with this probability (mean run 1 / (1 - p) slots).
_DROP_RUN_CONTINUE = 0.3


def _logger_stamps(rng: np.random.Generator, n: int, drop_rate: float, late_rate: float):
    """Stamp offsets [periods] and logged-slot mask of the ``"logger"`` stamp model."""
    core = 0.01 * rng.standard_t(3, n)
    offset = np.clip(core, -0.1, 0.1)
    late = rng.random(n) < late_rate
    late[-1] = False
    offset[late] = rng.uniform(0.55, 0.85, int(late.sum()))
    offset[np.flatnonzero(late) + 1] = np.clip(offset[np.flatnonzero(late) + 1], -0.1, 0.1)  # on time after a late one
    kept = np.ones(n, dtype=bool)
    if drop_rate > 0:
        mean_run = 1.0 / (1.0 - _DROP_RUN_CONTINUE)
        starts = np.flatnonzero(rng.random(n) < drop_rate / mean_run)
        lengths = rng.geometric(1.0 - _DROP_RUN_CONTINUE, starts.size)
        for a, m in zip(starts, lengths):
            kept[a : a + m] = False
        kept[0] = kept[-1] = True
    return offset, kept


def simulate(
    config: BenchConfig,
    n_samples: int,
    controller: DiscreteLTI | None = None,
    tau_ff=None,
    r=None,
    tau_ref=None,
    theta_ref=None,
    d_l=None,
) -> SimResult:
    """Run the bench for ``n_samples`` controller samples.

    Parameters
    ----------
    config : BenchConfig
        The bench.
    n_samples : int
        Rows of the log.
    controller : DiscreteLTI, optional
        Closed loop: at each row the controller reads its ``inputs`` (tau_ref,
        measured tau_s, quantized theta_m and theta_l, r, theta_ref) and its
        output plus ``tau_ff`` is the command. None: open loop, the command is ``tau_ff``.
    tau_ff : array (n_samples,), optional
        Feedforward / open-loop motor torque command per row [N m].
    r : array, optional
        Injected excitation [N m], a controller input and logged as ``r``.
    tau_ref : array, optional
        Joint torque reference [N m], a controller input and logged.
    theta_ref : array, optional
        Motor position reference [rad], a controller input (not logged).
    d_l : array, optional
        Load disturbance torque per row [N m] (held over the sample), logged.

    Returns
    -------
    SimResult
        The log frame, the truth table and the true states.
    """
    if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) or n_samples < 1:
        raise InputError(f"parameter n_samples: {n_samples!r} must be a positive integer")
    n = int(n_samples)
    cfg = config
    signals = {
        name: _per_sample(name, v, n)
        for name, v in (("tau_ff", tau_ff), ("r", r), ("tau_ref", tau_ref), ("theta_ref", theta_ref), ("d_l", d_l))
    }
    Ac, Bc, Cc, Dc, inputs = _controller_arrays(controller, cfg.fs)
    for name in inputs:
        if name in ("r", "tau_ref") and signals[name] is None:
            raise InputError(f"parameter {name}: the controller reads {name!r}; give it to simulate()")
    zeros = np.zeros(n)
    ext = np.zeros((n, 6))
    for j, name in enumerate(CONTROLLER_INPUTS):
        if name in signals and signals[name] is not None:
            ext[:, j] = signals[name]
    seed = cfg.seed if cfg.seed is not None else int(np.random.SeedSequence().entropy % (2**63))
    i_noise, s_noise, stamp, kept = _streams(seed, n, cfg)
    out = np.empty((n, 4))
    states = np.empty((n, 7))
    _k.run_kernel(
        _param_vector(cfg),
        n,
        cfg.substeps,
        cfg.fs,
        cfg.delay_samples,
        signals["tau_ff"] if signals["tau_ff"] is not None else zeros,
        ext,
        signals["d_l"] if signals["d_l"] is not None else zeros,
        i_noise,
        s_noise,
        Ac,
        Bc,
        Cc,
        Dc,
        out,
        states,
    )
    t = np.arange(n) / cfg.fs + stamp
    frame = {"t": t, "tau_m": out[:, 0], "tau_s": out[:, 1], "theta_m": out[:, 2], "theta_l": out[:, 3]}
    for name in ("tau_ref", "d_l", "r"):
        if signals[name] is not None:
            frame[name] = signals[name]
    truth = cfg.truth()
    truth["seed"] = seed
    st = pd.DataFrame(states, columns=["theta_m", "omega_m", "theta_l", "omega_l", "tau_s", "tau_act", "h"])
    frame = pd.DataFrame(frame)
    if not kept.all():
        # the logger dropped these slots: their rows are not in the log (the physics ran through them)
        truth["dropped_samples"] = int(n - kept.sum())
        truth["dropped_slots"] = [int(k) for k in np.flatnonzero(~kept)]
        frame = frame[kept].reset_index(drop=True)
        st = st[kept].reset_index(drop=True)
    return SimResult(frame=frame, truth=truth, states=st)


# ---------------------------------------------------------------- controllers


def position_hold_gains(plant: TwoMassParams, bandwidth_hz: float = 5.0, damping: float = 0.7) -> dict:
    """PD gains placing the rigid-body position loop on theta_M at ``bandwidth_hz``.

    Total inertia at the motor ``J = J_M + J_L / R^2``: ``kp = J w^2`` [N m/rad],
    ``kd = 2 damping J w`` [N m s/rad], derivative filter ``tau_d = 1 / (20 w)`` [s].
    """
    bw = _finite("bandwidth_hz", bandwidth_hz, strict=True)
    z = _finite("damping", damping, strict=True)
    J = plant.J_M + plant.J_L / plant.R**2
    w = 2 * math.pi * bw
    return {"kp": J * w * w, "ki": 0.0, "kd": 2 * z * J * w, "tau_d": 1.0 / (20 * w)}


def position_hold_controller(
    kp: float, kd: float, fs: float, ki: float = 0.0, tau_d: float = 1e-3, discretization: str = "tustin"
) -> DiscreteLTI:
    """The closed-loop identification controller: PID on theta_M plus the injected ``r``.

    ``T_M = C(s) (theta_ref - theta_M) + r`` with
    ``C(s) = kp + ki / s + kd s / (tau_d s + 1)``, discretized at ``1/fs``
    (``"tustin"`` or ``"backward-euler"``). Inputs ``("theta_ref", "theta_m", "r")``.
    """
    kp = _finite("kp", kp)
    kd = _finite("kd", kd)
    ki = _finite("ki", ki)
    tau_d = _finite("tau_d", tau_d, strict=True)
    fs = _finite("fs", fs, strict=True)
    # continuous realization from e: integrator xi (if ki), derivative-filter state xf
    A = [[-1.0 / tau_d]]
    B = [[1.0 / tau_d]]
    C = [[-kd / tau_d]]
    D = kp + kd / tau_d
    if ki:
        A = [[0.0, 0.0], [0.0, -1.0 / tau_d]]
        B = [[1.0], [1.0 / tau_d]]
        C = [[ki, -kd / tau_d]]
    A, B, C = np.array(A), np.array(B), np.array(C)
    Ad, Bd, Cd, Dd = _discretize(A, B, C, np.array([[D]]), 1.0 / fs, discretization)
    return DiscreteLTI(
        A=Ad,
        B=np.hstack([Bd, -Bd, np.zeros_like(Bd)]),
        C=Cd,
        D=np.hstack([Dd, -Dd, np.ones_like(Dd)]),
        inputs=("theta_ref", "theta_m", "r"),
        sample_time=1.0 / fs,
    )


def position_hold_table(
    config: BenchConfig, kp: float, kd: float, ki: float = 0.0, tau_d: float = 1e-3, discretization: str = "tustin"
) -> tuple[DiscreteLTI, dict]:
    """The position-hold controller for ``config`` and its sidecar ``[controller]`` table."""
    ctrl = position_hold_controller(kp, kd, config.fs, ki=ki, tau_d=tau_d, discretization=discretization)
    table = {
        "method": "position-hold",
        "feedback": "theta_m",
        "theta_ref": 0.0,
        "sample_time": 1.0 / config.fs,
        "delay_samples": config.delay_samples,
        "discretization": discretization,
        "pid": {"kp": float(kp), "ki": float(ki), "kd": float(kd), "tau_d": float(tau_d)},
    }
    return ctrl, table


def _discretize(A, B, C, D, T, method):
    n = A.shape[0]
    eye = np.eye(n)
    if method == "tustin":
        M = np.linalg.inv(eye - A * T / 2)
        Ad = M @ (eye + A * T / 2)
        Bd = M @ B * T
        Cd = C @ M
        Dd = D + C @ M @ B * (T / 2)
        return Ad, Bd, Cd, Dd
    if method == "backward-euler":
        M = np.linalg.inv(eye - A * T)
        return M, M @ B * T, C @ M, D + C @ M @ B * T
    raise InputError(f"discretization {method!r}: expected 'tustin' or 'backward-euler'")


# ---------------------------------------------------------------- scenarios


@dataclass(frozen=True)
class SimLog:
    """A simulated experiment ready to write: the log frame and its sidecar tables.

    Attributes
    ----------
    frame : pandas.DataFrame
        Canonical signals in SI (see :class:`SimResult`).
    meta : dict
        Sidecar tables: ``experiment``, ``signals``, ``excitation`` (multisine
        runs), ``controller`` (closed loop), ``truth``.
    result : SimResult
        The underlying simulation (true states included).
    inputs : tuple of Path
        Files the simulation read (an excitation CSV), for the sidecar's provenance.
    """

    frame: pd.DataFrame
    meta: dict
    result: SimResult
    inputs: tuple = ()

    def to_dict(self) -> dict:
        """What ``sysid simulate SCENARIO --json`` prints without ``log`` and ``sidecar`` (the paths
        written): ``scenario``, ``samples``, ``fs`` [Hz], ``duration`` [s] and the first 12 ``columns``."""
        exp = self.meta["experiment"]
        return {"scenario": exp["scenario"], "samples": len(self.frame), "fs": exp["fs"], "duration": exp["duration"],
                "columns": list(map(str, self.frame.columns))[:12]}

    def write(self, path):
        """Write the log and its sidecar ``LOG.toml`` atomically (:func:`sysid.simio.write_simlog`);
        returns ``(log path, sidecar path)``."""
        from .simio import write_simlog

        return write_simlog(path, self)


def sidecar(result: SimResult, scenario: str, excitation: dict | None = None, controller: dict | None = None) -> dict:
    """Sidecar tables for a simulated log (docs/file-formats.md and the ``[excitation]`` contract)."""
    frame = result.frame
    truth = result.truth
    fs = float(truth["fs"])
    meta = {
        "experiment": {
            "scenario": scenario,
            "synthetic": True,
            "R": float(truth["R"]),
            "fs": fs,
            "duration": len(frame) / fs,
            "samples": len(frame),
            "seed": int(truth["seed"]),
        },
        "signals": {name: name for name in frame.columns},
    }
    if excitation is not None:
        meta["excitation"] = excitation
    if controller is not None:
        meta["controller"] = controller
    meta["truth"] = truth
    return meta


def _realization_phases(ms, realizations: int, seed: int) -> list[np.ndarray]:
    """Phases per realization: the design's for the first, then fresh random ones."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6D73]))
    phases = [np.asarray(ms.phases, dtype=float)]
    for _ in range(1, realizations):
        phases.append(rng.uniform(0.0, 2 * math.pi, len(ms.lines)))
    return phases


def multisine_run(
    config: BenchConfig,
    multisine,
    periods: int = 4,
    transient_periods: int = 1,
    realizations: int = 2,
    controller: DiscreteLTI | None = None,
    controller_table: dict | None = None,
    theta_ref=None,
    scenario: str | None = None,
) -> SimLog:
    """A multisine identification experiment, open or closed loop.

    Each realization (new random phases, the first keeps the design's) runs
    ``periods`` periods back to back, the first ``transient_periods`` of which
    are transient; the realizations follow each other without a pause.
    Open loop (``controller=None``) the multisine is the command ``tau_m``;
    closed loop it is injected as ``r`` (the controller must read ``r``) and
    the log carries both ``r`` and the total command ``tau_m``.

    Parameters
    ----------
    config : BenchConfig
    multisine : sysid.excitation.Multisine
        One period's design (``fs`` must equal ``config.fs``).
    periods, transient_periods, realizations : int
    controller : DiscreteLTI, optional
    controller_table : dict, optional
        The sidecar ``[controller]`` table for a closed-loop run.
    theta_ref : array, optional
        Position reference for the controller [rad].
    scenario : str, optional
        Name recorded in ``[experiment] scenario`` (default ``multisine`` or ``position-hold``).
    """
    ms = multisine
    for name, v, lo in (("periods", periods, 1), ("transient_periods", transient_periods, 0), ("realizations", realizations, 1)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise InputError(f"parameter {name}: {v!r} must be an integer >= {lo}")
    if transient_periods >= periods:
        raise InputError(f"parameter transient_periods: {transient_periods} must be < periods = {periods}")
    if not math.isclose(float(ms.fs), config.fs, rel_tol=1e-12):
        raise InputError(f"excitation fs: {ms.fs:g} Hz differs from the bench's fs = {config.fs:g} Hz")
    seed = config.seed if config.seed is not None else int(np.random.SeedSequence().entropy % (2**63))
    config = config.replace(seed=seed)
    N = int(ms.samples_per_period)
    phases = _realization_phases(ms, realizations, seed)
    pieces = [ms.with_phases(ph).signal(periods=periods) for ph in phases]
    u = np.concatenate(pieces)
    n = len(u)
    if controller is None:
        res = simulate(config, n, tau_ff=u)
        signal = "tau_m"
    else:
        res = simulate(config, n, controller=controller, r=u, theta_ref=theta_ref)
        signal = "r"
    table = dict(ms.to_table())
    table.update(
        {
            "kind": "multisine",
            "signal": signal,
            "fs": float(ms.fs),
            "samples_per_period": N,
            "periods": int(periods),
            "transient_periods": int(transient_periods),
            "realizations": int(realizations),
            "phases": [list(map(float, ph)) for ph in phases],
            "start_samples": [i * periods * N for i in range(realizations)],
        }
    )
    name = scenario or ("multisine" if controller is None else "position-hold")
    meta = sidecar(res, name, excitation=table, controller=controller_table)
    return SimLog(frame=res.frame, meta=meta, result=res)


def nonperiodic_run(
    config: BenchConfig,
    excitation,
    controller: DiscreteLTI | None = None,
    controller_table: dict | None = None,
    scenario: str | None = None,
) -> SimLog:
    """An experiment with non-periodic excitation (band-limited noise or a chirp), open or closed loop.

    Parameters
    ----------
    config : BenchConfig
    excitation : sysid.random_excitation.NoiseExcitation or ChirpExcitation
        The signal (its ``fs`` must equal ``config.fs``); open loop it is the command ``tau_m``,
        closed loop it is injected as ``r`` (the controller must read ``r``).
    controller : DiscreteLTI, optional
        E.g. :func:`position_hold_table`'s position loop, which keeps a free-running joint near
        its start instead of drifting.
    controller_table : dict, optional
        The sidecar ``[controller]`` table.
    scenario : str, optional
        Name recorded in ``[experiment] scenario`` (default the excitation's kind).
    """
    if not math.isclose(float(excitation.fs), config.fs, rel_tol=1e-12):
        raise InputError(f"excitation fs: {excitation.fs:g} Hz differs from the bench's fs = {config.fs:g} Hz")
    seed = config.seed if config.seed is not None else int(np.random.SeedSequence().entropy % (2**63))
    config = config.replace(seed=seed)
    u = excitation.signal()
    table = dict(excitation.to_table())
    if controller is None:
        res = simulate(config, len(u), tau_ff=u)
    else:
        res = simulate(config, len(u), controller=controller, r=u)
        table["signal"] = "r"
    meta = sidecar(res, scenario or table["kind"], excitation=table, controller=controller_table)
    return SimLog(frame=res.frame, meta=meta, result=res)


def default_sweep_amplitude(config: BenchConfig) -> float:
    """Motor torque [N m] a stiffness sweep needs: 1.5 T2 on a three-segment curve, else 0.05 rad of torsion."""
    c = config.stiffness
    joint = 1.5 * c.T2 if c.kind == "three-segment" else float(curve_torque(c, 0.05 + c.lost_motion / 2))
    return joint / config.plant.R


def stiffness_sweep(
    config: BenchConfig, amplitude: float, cycles: int = 3, period: float = 10.0, ramp: float = 0.0
) -> SimLog:
    """Load side held, slow triangular motor-torque sweep with loading and unloading branches.

    The command goes 0 -> +amplitude -> -amplitude -> 0 in each of ``cycles``
    cycles of ``period`` seconds [N m, s]. ``ramp`` > 0 rounds the corners
    over that many seconds (less ringing of the locked motor side).
    """
    amplitude = _finite("amplitude", amplitude, strict=True)
    period = _finite("period", period, strict=True)
    if isinstance(cycles, bool) or not isinstance(cycles, (int, np.integer)) or cycles < 1:
        raise InputError(f"parameter cycles: {cycles!r} must be an integer >= 1")
    cfg = config.replace(load_lock=True)
    n = int(round(cycles * period * cfg.fs))
    t = np.arange(n) / cfg.fs
    phase = (t / period) % 1.0
    tri = np.where(phase < 0.25, 4 * phase, np.where(phase < 0.75, 2 - 4 * phase, 4 * phase - 4))
    u = amplitude * tri
    if ramp > 0:
        w = max(1, int(round(ramp * cfg.fs)))
        kernel = np.ones(w) / w
        u = np.convolve(np.concatenate([np.zeros(w), u]), kernel, mode="full")[w : w + n]
    res = simulate(cfg, n, tau_ff=u)
    meta = sidecar(res, "stiffness")
    meta["experiment"].update({"sweep": "triangular", "amplitude": amplitude, "cycles": int(cycles), "period": period})
    return SimLog(frame=res.frame, meta=meta, result=res)


def kinematic_error(terms: Sequence[KinematicErrorTerm], theta_m, theta_l) -> np.ndarray:
    """The kinematic error [rad, load side] of ``terms`` at motor and load angles [rad]."""
    thm = np.asarray(theta_m, dtype=float)
    thl = np.asarray(theta_l, dtype=float)
    e = np.zeros(np.broadcast(thm, thl).shape)
    for t in terms:
        e = e + t.amplitude * np.sin(t.order * (thm if t.side == "motor" else thl) + t.phase)
    return e


#: Rated torque [N m] of the CSF-25-like gear of :func:`lara8_like_bench` (ratio 100 class).
RATED_TORQUE = 67.0


def lara8_like_bench(fs: float = 1000.0, seed: int | None = 0, **changes) -> BenchConfig:
    """A cobot joint like a LARA8 joint 3, moving under gravity.

    R = 101, the CSF-25 catalog three-segment curve (K1 31000, K2 50000, K3 57000 N m/rad,
    T1 14, T2 48 N m) with a 2 N m hysteresis band, 24-bit encoders on both sides, a
    Stribeck motor friction of 8 N m at the joint (0.08 N m at the motor), gravity 65 N m,
    and a kinematic error (twice and four times per wave-generator turn, once per output
    turn) whose amplitudes add up to the torsion at 10 % of the rated torque (0.22 mrad).
    The controller runs at the log's rate ``fs``: below about 500 Hz its PD loop, with one
    sample of delay, rings at the joint's resonance.
    """
    scale = 0.1 * RATED_TORQUE / 3.1e4
    base = dict(
        curve=catalog_curve(hysteresis=2.0),
        current_bandwidth=300.0,
        current_noise=0.002,
        motor_friction=Friction(coulomb=0.08, static=0.1, stribeck_velocity=0.5, smoothing_velocity=0.05),
        load_friction=Friction(coulomb=1.0, smoothing_velocity=0.002),
        counts_m=VENDOR_COUNTS,
        counts_l=VENDOR_COUNTS,
        tau_s_noise=0.3,
        tau_s_offset=0.8,
        gravity=65.0,
        kinematic_error=(
            KinematicErrorTerm("motor", 2.0, 0.45 * scale, 0.3),
            KinematicErrorTerm("motor", 4.0, 0.12 * scale, 1.1),
            KinematicErrorTerm("load", 1.0, 0.43 * scale, 0.7),
        ),
    )
    base.update(changes)
    return cobot_bench(fs=fs, seed=seed, **base)


def _sweep_path(lo: float, hi: float, speeds: Sequence[float], fs: float, turn: float, settle: float):
    """Joint angle, rate and acceleration of a sweep 0 -> hi -> lo -> hi ... -> 0 [rad, rad/s, rad/s^2]:
    one up-and-down cycle per speed, corners rounded over ``turn`` s (raised-cosine speed change)."""
    legs = [(hi, speeds[0])]
    for v in speeds:
        legs += [(lo, v), (hi, v)]
    legs.append((0.0, speeds[-1]))
    v_parts = [np.zeros(int(round(settle * fs)))]
    pos = 0.0
    nt = max(2, int(round(turn * fs)))
    ramp = 0.5 - 0.5 * np.cos(np.pi * (np.arange(nt) + 0.5) / nt)
    for target, v in legs:
        dist = target - pos
        sgn = 1.0 if dist > 0 else -1.0
        n_const = max(0, int(round((abs(dist) - v * turn) / v * fs)))  # the two half ramps cover v * turn
        prof = np.concatenate([ramp, np.ones(n_const), ramp[::-1]]) * sgn * v
        # scale so that the leg ends exactly at its target
        prof *= abs(dist) / max(abs(prof.sum()) / fs, 1e-300)
        v_parts.append(prof)
        pos = target
    v_parts.append(np.zeros(int(round(settle * fs))))
    w = np.concatenate(v_parts)
    q = np.concatenate([[0.0], np.cumsum(w)[:-1]]) / fs
    a = np.gradient(w) * fs
    return q, w, a


def moving_joint_sweep(
    config: BenchConfig,
    lo: float = -2.6,
    hi: float = 2.6,
    speeds: Sequence[float] = (0.2, 0.4),
    tau_s: str = "current",
    bandwidth_hz: float = 5.0,
    turn: float = 0.4,
    settle: float = 1.0,
) -> SimLog:
    """The joint sweeps slowly through its range under gravity (``config.gravity``), position controlled.

    The motor follows ``R q(t)``, ``q`` going 0 -> hi -> lo -> hi -> ... -> 0 [rad], one
    up-and-down cycle per speed in ``speeds`` [rad/s], with a PD loop on theta_M at
    ``bandwidth_hz`` and the gravity torque of the reference as feedforward. ``tau_s =
    "current"`` logs the joint torque a drive computes from its motor current, ``R T_act``
    plus the current measurement's noise (``tau_s_noise``) and offset (``tau_s_offset``),
    which carries the motor's friction and inertia; ``"sensor"`` logs the torque sensor at
    the gear's output. The sidecar's truth adds the friction the current carries at the
    joint (``friction_in_current``: Coulomb level at the sweep speeds [N m], viscous
    ``R^2 D_M`` [N m s/rad]).
    """
    if tau_s not in ("current", "sensor"):
        raise InputError(f"parameter tau_s: {tau_s!r}; expected 'current' or 'sensor'")
    lo = _finite("lo", lo, minimum=None)
    hi = _finite("hi", hi, minimum=None)
    if not lo < 0.0 < hi:
        raise InputError(f"sweep range {lo:g} .. {hi:g} rad: expected lo < 0 < hi (the sweep starts at 0)")
    speeds = tuple(_finite("speed", v, strict=True) for v in speeds)
    if not speeds:
        raise InputError("parameter speeds: expected at least one sweep speed [rad/s]")
    cfg = config.replace(load_lock=False)
    R = cfg.plant.R
    seed = cfg.seed if cfg.seed is not None else int(np.random.SeedSequence().entropy % (2**63))
    cfg = cfg.replace(seed=seed)
    q, w, _ = _sweep_path(lo, hi, speeds, cfg.fs, turn, settle)
    n = len(q)
    gains = position_hold_gains(cfg.plant, bandwidth_hz)
    ctrl, table = position_hold_table(cfg, gains["kp"], gains["kd"], tau_d=gains["tau_d"])
    ff = cfg.gravity * np.sin(q + cfg.gravity_phase) / R
    res = simulate(cfg, n, controller=ctrl, tau_ff=ff, r=np.zeros(n), theta_ref=R * q)
    frame = res.frame.drop(columns=["r"])
    if tau_s == "current":
        rng = np.random.default_rng(np.random.SeedSequence([seed, 0x637572]))
        m = len(frame)  # the rows the logger kept
        frame["tau_s"] = R * res.states["tau_act"].to_numpy() + cfg.tau_s_offset + cfg.tau_s_noise * rng.standard_normal(m)
    res = replace(res, frame=frame)
    meta = sidecar(res, "moving-joint", controller={**table, "theta_ref": "sweep"})
    meta["experiment"].update({
        "tau_s": tau_s, "sweep": "moving-joint", "range": [lo, hi], "speeds": list(speeds),
    })
    fm = cfg.motor_friction
    levels = [float(friction_torque(fm, np.array([R * v]))[0]) * R for v in speeds]
    meta["truth"]["friction_in_current"] = {
        "coulomb": levels, "viscous": R * R * cfg.plant.D_M, "speeds": list(speeds),
        "note": "Coulomb level at each sweep speed and viscous R^2 D_M, joint side",
    }
    return SimLog(frame=frame, meta=meta, result=res)


# ---------------------------------------------------------------- writing resolution

_KIND_OF = {"t": "time", "theta_m": "angle", "theta_l": "angle"}


def as_logged(simlog: SimLog, columns: str = "canonical", angle_unit: str = "counts", signals_table: bool = True,
              torque_decimals: int = 6, angle_decimals: int = 9) -> SimLog:
    """A simulated log as its logger writes it: rounded (:func:`round_log`; the resolution goes into
    ``[experiment] log_resolution``), in ``canonical`` or ``vendor`` columns (:func:`vendor_frame`;
    ``signals_table=False`` leaves the vendor mapping out of the sidecar), sidecar tables ordered."""
    if columns not in ("canonical", "vendor"):
        raise InputError(f"--columns {columns!r}: expected canonical or vendor")
    meta = dict(simlog.meta)
    frame = round_log(simlog.frame, angle_decimals=angle_decimals, torque_decimals=torque_decimals)
    meta["experiment"] = {**meta["experiment"], "log_resolution": {"t": 1e-9, "angle": 10.0**-angle_decimals,
                                                                   "torque": 10.0**-torque_decimals}}
    if columns == "vendor":
        frame, signals = vendor_frame(frame, angle_unit=angle_unit, seed=int(meta["experiment"]["seed"]))
        meta["experiment"] = {**meta["experiment"], "columns": "vendor"}
        meta["signals"] = signals
    if columns == "vendor" and not signals_table:
        meta.pop("signals")
    ordered = {k: meta[k] for k in ("experiment", "signals", "excitation", "controller", "truth") if k in meta}
    ordered.update({k: v for k, v in meta.items() if k not in ordered})
    return replace(simlog, frame=frame, meta=ordered)


def round_log(frame: pd.DataFrame, time_decimals: int = 9, angle_decimals: int = 9, torque_decimals: int = 6) -> pd.DataFrame:
    """Round a canonical log to the resolution its logger writes (decimals in SI units).

    Defaults: time 1 ns, angles 1 nrad, torques 1 uN m, far below the simulated
    sensor effects; coarser values shrink files (the rounding is a logger
    resolution, uniform error of half a unit at most).
    """
    out = {}
    for name in frame.columns:
        kind = _KIND_OF.get(name, "torque")
        dec = {"time": time_decimals, "angle": angle_decimals, "torque": torque_decimals}[kind]
        if isinstance(dec, bool) or not isinstance(dec, (int, np.integer)) or not 0 <= dec <= 15:
            raise InputError(f"parameter {kind}_decimals: {dec!r} must be an integer from 0 to 15")
        out[name] = np.round(frame[name].to_numpy(dtype=float), int(dec))
    return pd.DataFrame(out)


# ---------------------------------------------------------------- vendor-style logs


def vendor_frame(
    frame: pd.DataFrame,
    angle_unit: str = "counts",
    n_extra: int = 95,
    seed: int = 0,
) -> tuple[pd.DataFrame, dict]:
    """Rewrite a canonical log the way a robot vendor's logger writes it.

    An unnamed leading index column, time in ms (``timestamp``), angles in raw
    24-bit multi-turn counts (``q[0]`` motor, ``q[1]`` load, integers) or in
    degrees (``angle_unit="deg"``), torques in mN m (``tau_cmd[0]``,
    ``tau_J[0]``, ...), and ``n_extra`` irrelevant columns. Returns the frame
    and the ``[signals]`` table that maps it back (``COLUMN:UNIT``).
    """
    if angle_unit not in ("counts", "deg"):
        raise InputError(f"angle unit {angle_unit!r}: expected 'counts' or 'deg'")
    n = len(frame)
    rng = np.random.default_rng(np.random.SeedSequence([int(seed), 0x76656E]))
    cols: dict[str, np.ndarray] = {"": np.arange(n)}
    cols["timestamp"] = frame["t"].to_numpy() * 1e3
    signals = {"t": "timestamp:ms"}
    torque_names = {"tau_m": "tau_cmd[0]", "tau_s": "tau_J[0]", "tau_ref": "tau_J_d[0]", "d_l": "tau_ext[0]", "r": "tau_exc[0]"}
    for i, sig in enumerate(("theta_m", "theta_l")):
        name = f"q[{i}]"
        v = frame[sig].to_numpy()
        if angle_unit == "counts":
            cols[name] = np.floor(v / (2 * math.pi) * VENDOR_COUNTS + 0.5).astype(np.int64)
            signals[sig] = f"{name}:counts:{VENDOR_COUNTS}"
        else:
            cols[name] = np.degrees(v)
            signals[sig] = f"{name}:deg"
    for sig, name in torque_names.items():
        if sig in frame.columns:
            cols[name] = frame[sig].to_numpy() * 1e3
            signals[sig] = f"{name}:mNm"
    k = 0
    extra_kinds = ("dq", "temp", "status", "i_q", "q_other")
    while k < n_extra:
        kind = extra_kinds[k % len(extra_kinds)]
        j = k // len(extra_kinds)
        if kind == "dq":
            cols[f"dq[{j}]"] = np.round(rng.normal(0, 1e-3, n), 6)
        elif kind == "temp":
            cols[f"temp[{j}]"] = np.round(35.0 + j + np.linspace(0, 0.5, n), 2)
        elif kind == "status":
            cols[f"status[{j}]"] = np.full(n, 0x10 + j, dtype=np.int64)
        elif kind == "i_q":
            cols[f"i_q[{j}]"] = np.round(rng.normal(0, 0.01, n), 5)
        else:
            cols[f"q[{j + 2}]"] = np.full(n, int(rng.integers(0, VENDOR_COUNTS * 4)), dtype=np.int64)
        k += 1
    return pd.DataFrame(cols), signals
