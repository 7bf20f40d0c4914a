"""Two-mass model of an elastic joint (paper eqs. 1-8, 12, 13).

Units (SI throughout): J_M [kg m^2] at the motor shaft, J_L [kg m^2] at the
load, D_M and D_L [N m s/rad] on their own sides, K [N m/rad] for the load-side
torsion ``dtheta = theta_M / R - theta_L``, delay [s] on the motor torque.
Frequencies are taken in Hz by the ``*_frf`` helpers and as complex Laplace
variables ``s`` [rad/s] by the transfer functions.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, replace
from typing import Mapping

import numpy as np

from .errors import InputError

__all__ = [
    "TwoMassParams",
    "PAPER_TABLE1",
    "PARAMETER_NAMES",
    "OUTPUTS",
    "denominator",
    "g_thm_tm",
    "g_thl_tm",
    "g_thm_dl",
    "g_thl_dl",
    "g_ts_tm",
    "g_ts_dl",
    "frf",
    "state_space",
    "ss_frf",
    "STATE_RATES",
    "resonance_hz",
    "antiresonance_hz",
]

#: Physical parameters a fit can estimate, in file order.
PARAMETER_NAMES = ("J_M", "J_L", "D_M", "D_L", "K")

#: Differentiation order of each state of :func:`state_space` (angle 0, velocity 1).
STATE_RATES = (0, 1, 0, 1)

#: Outputs of the torque-excited model, in the order :func:`frf` returns them.
OUTPUTS = ("theta_m", "theta_l", "tau_s")


@dataclass(frozen=True)
class TwoMassParams:
    """Parameters of the two-mass model.

    Attributes
    ----------
    J_M, J_L : float
        Motor-side inertia at the motor shaft and load-side inertia [kg m^2].
    D_M, D_L : float
        Viscous friction on the motor and the load side [N m s/rad].
    K : float
        Torsional stiffness for the load-side torsion angle [N m/rad].
    R : float
        Gear ratio (motor angle / load angle), 1 on the paper's bench.
    delay : float
        Input delay of the motor torque [s] (actuation, computation, ZOH); negative when the
        logged torque is a measured signal that lags the torque acting on the motor.
    """

    J_M: float
    J_L: float
    D_M: float
    D_L: float
    K: float
    R: float = 1.0
    delay: float = 0.0

    def __post_init__(self) -> None:
        for name in ("J_M", "J_L", "D_M", "D_L", "K", "R", "delay"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise InputError(f"parameter {name}: {value!r} is not a number") from None
            if not math.isfinite(value):
                raise InputError(f"parameter {name}: {value!r} is not finite")
            strict = name in ("J_M", "J_L", "K", "R")
            # a delay may be negative: a measured input (a current) can lag the instant the model's
            # input acts at
            if (value < 0 and name != "delay") or (strict and value == 0):
                rule = "> 0" if strict else ">= 0"
                raise InputError(f"parameter {name}: {value!r} must be {rule}")
            object.__setattr__(self, name, value)

    @classmethod
    def from_mapping(cls, values: Mapping[str, float], **overrides: float) -> "TwoMassParams":
        """Build from a mapping with keys J_M, J_L, D_M, D_L, K and optional R, delay."""
        merged = {**dict(values), **overrides}
        missing = [n for n in PARAMETER_NAMES if n not in merged]
        if missing:
            raise InputError(f"parameter {missing[0]}: missing (expected {', '.join(PARAMETER_NAMES)})")
        keys = PARAMETER_NAMES + ("R", "delay")
        return cls(**{k: merged[k] for k in keys if k in merged})

    def as_dict(self) -> dict[str, float]:
        return asdict(self)

    def replace(self, **changes: float) -> "TwoMassParams":
        return replace(self, **changes)


#: The paper's bench (Table 1), R = 1, no delay.
PAPER_TABLE1 = TwoMassParams(J_M=0.0020, J_L=0.0057, D_M=0.006, D_L=0.0859, K=93.6137, R=1.0)


def denominator(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """D(s) of eq. (8)."""
    s = np.asarray(s, dtype=complex)
    R2 = p.R * p.R
    return s * (
        p.J_M * p.J_L * s**3
        + (p.J_L * p.D_M + p.J_M * p.D_L) * s**2
        + (p.K * p.J_M + p.K * p.J_L / R2 + p.D_M * p.D_L) * s
        + (p.K * p.D_M + p.K * p.D_L / R2)
    )


def g_thm_tm(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """theta_M / T_M, eq. (4) [rad/(N m)]."""
    s = np.asarray(s, dtype=complex)
    return (p.J_L * s**2 + p.D_L * s + p.K) / denominator(p, s)


def g_thl_tm(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """theta_L / T_M, eq. (5) [rad/(N m)]."""
    return (p.K / p.R) / denominator(p, s)


def g_thm_dl(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """theta_M / d_L, eq. (6) [rad/(N m)]."""
    return -(p.K / p.R) / denominator(p, s)


def g_thl_dl(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """theta_L / d_L, eq. (7) [rad/(N m)]."""
    s = np.asarray(s, dtype=complex)
    return -(p.J_M * s**2 + p.D_M * s + p.K / p.R**2) / denominator(p, s)


def g_ts_tm(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """T_S / T_M, eq. (12) [-]."""
    s = np.asarray(s, dtype=complex)
    return (p.K / p.R) * (p.J_L * s + p.D_L) / (denominator(p, s) / s)


def g_ts_dl(p: TwoMassParams, s: np.ndarray) -> np.ndarray:
    """T_S / d_L, eq. (13) [-]."""
    s = np.asarray(s, dtype=complex)
    return p.K * (p.J_M * s + p.D_M) / (denominator(p, s) / s)


_FROM_TM = {"theta_m": g_thm_tm, "theta_l": g_thl_tm, "tau_s": g_ts_tm}


def frf(p: TwoMassParams, f_hz: np.ndarray, outputs=OUTPUTS, delay: bool = True) -> np.ndarray:
    """Frequency response from T_M to each output at ``f_hz`` [Hz].

    Returns a complex array of shape ``(len(f_hz), len(outputs))``; the input
    delay ``p.delay`` multiplies every column by ``exp(-s delay)`` unless
    ``delay`` is False.
    """
    f_hz = np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f_hz
    unknown = [o for o in outputs if o not in _FROM_TM]
    if unknown:
        raise InputError(f"output {unknown[0]!r}: expected one of {', '.join(_FROM_TM)}")
    cols = [_FROM_TM[o](p, s) for o in outputs]
    out = np.stack(cols, axis=-1)
    if delay and p.delay:
        out = out * np.exp(-s * p.delay)[..., None]
    return out


def state_space(p: TwoMassParams):
    """Continuous state-space form of eqs. (1)-(3).

    States ``[theta_M, omega_M, theta_L, omega_L]``, inputs ``[T_M, d_L]``,
    outputs ``[theta_M, theta_L, T_S]``. Returns ``(A, B, C, D)`` arrays.
    The input delay is not part of this form. Pass ``rates=STATE_RATES`` to
    :func:`ss_frf` for accurate evaluation at high frequency.
    """
    R, K = p.R, p.K
    A = np.array(
        [
            [0.0, 1.0, 0.0, 0.0],
            [-K / (R * R * p.J_M), -p.D_M / p.J_M, K / (R * p.J_M), 0.0],
            [0.0, 0.0, 0.0, 1.0],
            [K / (R * p.J_L), 0.0, -K / p.J_L, -p.D_L / p.J_L],
        ]
    )
    B = np.array([[0.0, 0.0], [1.0 / p.J_M, 0.0], [0.0, 0.0], [0.0, -1.0 / p.J_L]])
    C = np.array([[1.0, 0.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0], [K / R, 0.0, -K, 0.0]])
    D = np.zeros((3, 2))
    return A, B, C, D


def ss_frf(A, B, C, D, s: np.ndarray, rates: np.ndarray | None = None) -> np.ndarray:
    """Evaluate ``C (sI - A)^-1 B + D`` at each ``s``; shape ``(len(s), ny, nu)``.

    ``rates`` (optional, one integer per state) scales state i by ``|s|**rates[i]``
    before the solve (a similarity transform, so the result is unchanged):
    with ``rates = [0, 1, 0, 1]`` for the (angle, velocity) states of
    :func:`state_space`, outputs that fall off steeply (theta_M / d_L decays
    as 1/s^4) keep their digits at high frequency.
    """
    s = np.atleast_1d(np.asarray(s, dtype=complex))
    A = np.asarray(A, dtype=float)
    n = A.shape[0]
    eye = np.eye(n)
    rates = np.zeros(n) if rates is None else np.asarray(rates, dtype=float)
    out = np.empty((len(s), C.shape[0], B.shape[1]), dtype=complex)
    for i, si in enumerate(s):
        scale = np.abs(si) ** rates if np.abs(si) > 0 else np.ones(n)
        M = si * eye - A * (scale[None, :] / scale[:, None])
        X = np.linalg.solve(M, B / scale[:, None])
        out[i] = (C * scale[None, :]) @ X + D
    return out


def antiresonance_hz(p: TwoMassParams) -> float:
    """Anti-resonance of theta_M / T_M, sqrt(K / J_L) / (2 pi) [Hz]."""
    return math.sqrt(p.K / p.J_L) / (2 * math.pi)


def resonance_hz(p: TwoMassParams) -> float:
    """Resonance, sqrt(K / J_L + K / (R^2 J_M)) / (2 pi) [Hz]."""
    return math.sqrt(p.K / p.J_L + p.K / (p.R**2 * p.J_M)) / (2 * math.pi)
