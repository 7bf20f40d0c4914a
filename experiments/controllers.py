"""Joint-torque controllers of the evaluation stage (docs/controllers.md): Conv1, Conv2, Prop, motor-side DOB.

All controllers map the measured signals of sample k, ``(tau_ref, tau_s, theta_m, theta_l)``
(joint torque reference and sensor [N m], motor and load angles [rad]), to the motor torque
command T_M [N m] of the same row. In the Laplace domain (nominal parameters suffix n):

    e      = T_S_ref - T_S_fb,   T_M0 = C(s) e,   C(s) = kp + ki / s + kd s / (tau_d s + 1)
    Q(s)   = 1 / (tau_Q s + 1)^n
    conv1  T_S_fb = T_S,                       T_M = T_M0
    conv2  T_S_fb = T_S_hat = K_n (theta_M / R - theta_L)
           d_hat  = Q [P_n^-1 T_S_hat - T_M],  P_n = (K_n / R) / (J_Mn s^2 + D_Mn s + K_n / R^2)
           T_M    = T_M0 - d_hat
    prop   T_S_fb = T_S,   d_L_hat = Q [T_S - (J_Ln s + D_Ln) s theta_L]
           T_M    = T_M0 - F(s) d_L_hat,       F(s) = R (J_Mn s + D_Mn) / (J_Ln s + D_Ln)   (eq. 17)
    motor-side DOB (conv1, prop):  d_M_hat = Q [T_M - T_S / R - (J_Mn s^2 + D_Mn s) theta_M],
           added to the command: T_M <- T_M + d_M_hat, where the T_M inside Q is the final
           command of the same sample (the algebraic loop is solved exactly).

Every controller is a small *network of blocks*; each block is a cascade of first- and
second-order sections obtained by discretizing its continuous sections one by one (Tustin or
backward Euler, both substitutions ``s = f(z)``, so the cascade is exactly the discretized
image of the continuous transfer function). A block's input is a linear combination of the
measured signals, of earlier blocks' outputs, and (for at most one block, the DOB's Q on the
command) of the command itself. The command is a linear combination of block outputs.

The blocks, in firmware order:

========  ===================================  ==========================================
block      continuous transfer function         input
========  ===================================  ==========================================
pid        C(s)                                 e = tau_ref - T_S_fb
q_pinv     Q(s) P_n(s)^-1          (conv2)      T_S_hat
q_tm       Q(s)                    (conv2)      T_M                        (loop)
q_ts       Q(s)                    (prop)       tau_s
q_l        Q(s) (J_Ln s^2 + D_Ln s)  (prop)     theta_l
f          F(s)                    (prop)       q_ts - q_l  (= d_L_hat)
mdob_q     Q(s)                    (motor DOB)  T_M - tau_s / R            (loop)
mdob_qm    Q(s) (J_Mn s^2 + D_Mn s)  (motor DOB) theta_m
========  ===================================  ==========================================

Commands: conv1 ``T_M = pid``; conv2 ``T_M = pid - q_pinv + q_tm``; prop ``T_M = pid - f``;
the motor-side DOB adds ``+ mdob_q - mdob_qm``. All block states start at zero (the controller
is switched on at row 0).

Sections are run in direct form II transposed (the form of :func:`scipy.signal.sosfilt`)::

    y  = b0 w + s1
    s1 = b1 w - a1 y + s2
    s2 = b2 w - a2 y

The motor-side DOB on Conv2 is refused: Conv2's DOB already acts on the motor input, and two
Q loops on the same command give 1 / (1 - 2 Q), a controller with a right-half-plane pole.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Mapping

import numpy as np
from numba import njit

from sysid.errors import InputError
from sysid.lti import DiscreteLTI

__all__ = [
    "METHODS",
    "DISCRETIZATIONS",
    "INPUTS",
    "PIDGains",
    "Nominal",
    "ControllerSpec",
    "Block",
    "Network",
    "Controller",
    "build_controller",
    "continuous_blocks",
    "discrete_blocks",
    "continuous_frf",
    "discrete_frf",
    "discretize_section",
]

METHODS = ("conv1", "conv2", "prop")
DISCRETIZATIONS = ("tustin", "backward-euler")
#: Measured inputs of every controller, in the order of :meth:`Controller.step`.
INPUTS = ("tau_ref", "tau_s", "theta_m", "theta_l")


# --------------------------------------------------------------------------- specification
def _number(where: str, key: str, value, *, minimum: float | None = 0.0, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise InputError(f"{where} {key} = {value!r}: expected a number")
    v = float(value)
    if not math.isfinite(v):
        raise InputError(f"{where} {key} = {value!r}: expected a finite number")
    if minimum is not None and (v < minimum or (strict and v == minimum)):
        raise InputError(f"{where} {key} = {value!r}: expected a number {'>' if strict else '>='} {minimum:g}")
    return v


def _integer(where: str, key: str, value, minimum: int, maximum: int) -> int:
    if isinstance(value, bool):
        raise InputError(f"{where} {key} = {value!r}: expected an integer")
    if isinstance(value, (float, np.floating)) and float(value).is_integer():
        value = int(value)
    if not isinstance(value, (int, np.integer)) or not minimum <= int(value) <= maximum:
        raise InputError(f"{where} {key} = {value!r}: expected an integer from {minimum} to {maximum}")
    return int(value)


@dataclass(frozen=True)
class PIDGains:
    """PID gains of C(s) = kp + ki / s + kd s / (tau_d s + 1), from torque error [N m] to torque [N m].

    Attributes
    ----------
    kp : float
        Proportional gain [-].
    ki : float
        Integral gain [1/s].
    kd : float
        Derivative gain [s].
    tau_d : float
        Time constant of the derivative filter [s]; > 0 when kd > 0.
    """

    kp: float
    ki: float = 0.0
    kd: float = 0.0
    tau_d: float = 0.0

    def __post_init__(self) -> None:
        where = "[controller.pid]"
        for key in ("kp", "ki", "kd", "tau_d"):
            object.__setattr__(self, key, _number(where, key, getattr(self, key)))
        if self.kd > 0 and self.tau_d == 0:
            raise InputError(f"{where} tau_d = 0.0: expected tau_d > 0 when kd > 0 (a derivative needs its filter)")
        if self.kp == self.ki == self.kd == 0:
            raise InputError(f"{where}: kp, ki and kd are all 0: expected at least one gain > 0")

    def to_table(self) -> dict:
        return {"kp": self.kp, "ki": self.ki, "kd": self.kd, "tau_d": self.tau_d}


@dataclass(frozen=True)
class Nominal:
    """Nominal parameters the DOBs use: J_M, J_L [kg m^2], D_M, D_L [N m s/rad], gear ratio R [-]."""

    J_M: float
    J_L: float
    D_M: float
    D_L: float
    R: float = 1.0

    def __post_init__(self) -> None:
        where = "[controller.nominal]"
        for key in ("J_M", "J_L", "D_M", "D_L", "R"):
            strict = key in ("J_M", "J_L", "R")
            object.__setattr__(self, key, _number(where, key, getattr(self, key), strict=strict))

    @classmethod
    def from_params(cls, p) -> "Nominal":
        """From a :class:`sysid.model.TwoMassParams` (or anything with those attributes)."""
        return cls(J_M=p.J_M, J_L=p.J_L, D_M=p.D_M, D_L=p.D_L, R=p.R)

    def to_table(self) -> dict:
        return {"J_M": self.J_M, "J_L": self.J_L, "D_M": self.D_M, "D_L": self.D_L, "R": self.R}


_TOP_KEYS = ("method", "motor_dob", "sample_time", "delay_samples", "discretization", "pid", "dob", "nominal")
_DOB_KEYS = ("tau_q", "order", "K_n")


@dataclass(frozen=True)
class ControllerSpec:
    """Everything that defines a controller: the sidecar's ``[controller]`` table (docs/controllers.md).

    Attributes
    ----------
    method : {"conv1", "conv2", "prop"}
    motor_dob : bool
        Add the motor-side DOB (conv1 and prop only).
    sample_time : float
        Controller period [s].
    delay_samples : int
        Samples between the row whose sensors computed a command and the row at which the command
        reaches the motor (used by the closed-loop analysis and simulation, not by the controller).
    discretization : {"tustin", "backward-euler"}
    pid : PIDGains
    tau_q : float
        Time constant of Q(s) = 1 / (tau_q s + 1)^order [s].
    order : int
        Order n of Q (2 to 6; 2 is the least that makes every DOB block proper).
    K_n : float or None
        Nominal stiffness [N m/rad] of Conv2's torsion-angle DOB; required for conv2 only.
    nominal : Nominal or None
        Nominal plant; required whenever a DOB is used.
    """

    method: str
    motor_dob: bool
    sample_time: float
    delay_samples: int
    discretization: str
    pid: PIDGains
    tau_q: float = 0.02
    order: int = 2
    K_n: float | None = None
    nominal: Nominal | None = None

    def __post_init__(self) -> None:
        where = "[controller]"
        if self.method not in METHODS:
            raise InputError(f"{where} method = {self.method!r}: expected one of {', '.join(METHODS)}")
        if not isinstance(self.motor_dob, (bool, np.bool_)):
            raise InputError(f"{where} motor_dob = {self.motor_dob!r}: expected true or false")
        object.__setattr__(self, "motor_dob", bool(self.motor_dob))
        if self.motor_dob and self.method == "conv2":
            raise InputError(
                f"{where} motor_dob = true with method = 'conv2': expected the motor-side DOB on conv1 or prop only "
                "(conv2's DOB already acts on the motor input)"
            )
        object.__setattr__(self, "sample_time", _number(where, "sample_time", self.sample_time, strict=True))
        object.__setattr__(self, "delay_samples", _integer(where, "delay_samples", self.delay_samples, 0, 1000))
        if self.discretization not in DISCRETIZATIONS:
            raise InputError(
                f"{where} discretization = {self.discretization!r}: expected one of {', '.join(DISCRETIZATIONS)}"
            )
        if not isinstance(self.pid, PIDGains):
            raise InputError(f"{where}.pid: expected a table with kp, ki, kd, tau_d")
        object.__setattr__(self, "tau_q", _number(f"{where}.dob", "tau_q", self.tau_q, strict=True))
        object.__setattr__(self, "order", _integer(f"{where}.dob", "order", self.order, 2, 6))
        if self.method == "conv2":
            if self.K_n is None:
                raise InputError(f"{where}.dob K_n is missing: expected the nominal stiffness [N m/rad] for conv2")
        if self.K_n is not None:
            object.__setattr__(self, "K_n", _number(f"{where}.dob", "K_n", self.K_n, strict=True))
        if self.uses_dob and self.nominal is None:
            raise InputError(
                f"{where}.nominal is missing: expected J_M, J_L, D_M, D_L, R for method = {self.method!r}"
                + (" with the motor-side DOB" if self.motor_dob else "")
            )
        if self.nominal is not None and not isinstance(self.nominal, Nominal):
            raise InputError(f"{where}.nominal: expected a table with J_M, J_L, D_M, D_L, R")

    @property
    def uses_dob(self) -> bool:
        return self.method != "conv1" or self.motor_dob

    @property
    def label(self) -> str:
        """Short human-readable name, e.g. ``"conv2 (K_n = 468 N m/rad)"`` or ``"prop + motor DOB"``."""
        text = self.method + (" + motor DOB" if self.motor_dob else "")
        if self.method == "conv2":
            text += f" (K_n = {self.K_n:.4g} N m/rad)"
        return text

    def replace(self, **changes) -> "ControllerSpec":
        """A copy with some fields changed (validated again)."""
        return replace(self, **changes)

    @classmethod
    def from_table(cls, controller_table: Mapping, where: str = "sidecar") -> "ControllerSpec":
        """Build from a sidecar's ``[controller]`` table; errors name ``where`` and the key.

        Defaults: ``motor_dob = false``, ``delay_samples = 1``, ``discretization = "tustin"``,
        ``[controller.dob] tau_q = 0.02, order = 2``.
        """
        t = controller_table
        if not isinstance(t, Mapping):
            raise InputError(f"{where}: [controller] is not a table")
        try:
            for key in t:
                if key not in _TOP_KEYS:
                    raise InputError(f"[controller] {key}: unknown key, expected one of {', '.join(_TOP_KEYS)}")
            for key in ("method", "sample_time", "pid"):
                if key not in t:
                    raise InputError(f"[controller] {key} is missing")
            pid_t = t["pid"]
            if not isinstance(pid_t, Mapping):
                raise InputError(f"[controller] pid = {pid_t!r}: expected a table [controller.pid]")
            for key in pid_t:
                if key not in ("kp", "ki", "kd", "tau_d"):
                    raise InputError(f"[controller.pid] {key}: unknown key, expected kp, ki, kd, tau_d")
            if "kp" not in pid_t:
                raise InputError("[controller.pid] kp is missing")
            pid = PIDGains(**{k: pid_t[k] for k in ("kp", "ki", "kd", "tau_d") if k in pid_t})
            dob_t = t.get("dob", {})
            if not isinstance(dob_t, Mapping):
                raise InputError(f"[controller] dob = {dob_t!r}: expected a table [controller.dob]")
            for key in dob_t:
                if key not in _DOB_KEYS:
                    raise InputError(f"[controller.dob] {key}: unknown key, expected one of {', '.join(_DOB_KEYS)}")
            nominal = None
            if "nominal" in t:
                nom_t = t["nominal"]
                if not isinstance(nom_t, Mapping):
                    raise InputError(f"[controller] nominal = {nom_t!r}: expected a table [controller.nominal]")
                keys = ("J_M", "J_L", "D_M", "D_L", "R")
                for key in nom_t:
                    if key not in keys:
                        raise InputError(f"[controller.nominal] {key}: unknown key, expected one of {', '.join(keys)}")
                for key in keys[:4]:
                    if key not in nom_t:
                        raise InputError(f"[controller.nominal] {key} is missing")
                nominal = Nominal(**{k: nom_t[k] for k in keys if k in nom_t})
            return cls(
                method=t["method"],
                motor_dob=t.get("motor_dob", False),
                sample_time=t["sample_time"],
                delay_samples=t.get("delay_samples", 1),
                discretization=t.get("discretization", "tustin"),
                pid=pid,
                tau_q=dob_t.get("tau_q", 0.02),
                order=dob_t.get("order", 2),
                K_n=dob_t.get("K_n"),
                nominal=nominal,
            )
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
        except TypeError as exc:  # e.g. a string where a table was expected
            raise InputError(f"{where}: [controller] malformed ({exc})") from None

    def to_table(self) -> dict:
        """The ``[controller]`` table (inverse of :meth:`from_table`)."""
        dob: dict = {"tau_q": self.tau_q, "order": self.order}
        if self.K_n is not None:
            dob["K_n"] = self.K_n
        table = {
            "method": self.method,
            "motor_dob": self.motor_dob,
            "sample_time": self.sample_time,
            "delay_samples": self.delay_samples,
            "discretization": self.discretization,
            "pid": self.pid.to_table(),
            "dob": dob,
        }
        if self.nominal is not None:
            table["nominal"] = self.nominal.to_table()
        return table


# --------------------------------------------------------------------------- blocks
@dataclass(frozen=True)
class Block:
    """One block of a controller network.

    Attributes
    ----------
    name : str
    sections : tuple of (num, den)
        Continuous blocks: polynomials in s (highest power first, length 3, degree <= 2).
        Discrete blocks: rows ``(b0, b1, b2, 1, a1, a2)`` of a second-order-section array in
        powers of z^-1 (first-order sections have b2 = a2 = 0).
    inputs : dict
        The block input as a linear combination: keys are names from :data:`INPUTS`, earlier
        blocks' names, or ``"T_M"`` (the command of the same sample).
    description : str
        What the block is, with units.
    """

    name: str
    sections: tuple
    inputs: dict
    description: str = ""

    @property
    def sos(self) -> np.ndarray:
        """Discrete blocks: the (n_sections, 6) array of :func:`scipy.signal.sosfilt`."""
        return np.array(self.sections, dtype=float).reshape(-1, 6)


@dataclass(frozen=True)
class Network:
    """Blocks in firmware order and the command ``T_M = sum(command[name] * y[name])``.

    ``domain`` is ``"s"`` (continuous sections) or ``"z"`` (discrete second-order sections at
    ``sample_time`` [s]). ``loop`` names the block whose input contains ``T_M`` (or is None).
    """

    blocks: tuple
    command: dict
    domain: str
    sample_time: float | None = None
    loop: str | None = None

    def block(self, name: str) -> Block:
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(name)


def _pid_sections(g: PIDGains) -> tuple:
    if g.kd > 0:
        # kp + ki/s + kd s/(tau_d s + 1) over the common denominator s (tau_d s + 1)
        num = (g.kp * g.tau_d + g.kd, g.kp + g.ki * g.tau_d, g.ki)
        if g.ki > 0:
            return ((num, (g.tau_d, 1.0, 0.0)),)
        # no integrator: ((kp tau_d + kd) s + kp) / (tau_d s + 1)
        return (((0.0, g.kp * g.tau_d + g.kd, g.kp), (0.0, g.tau_d, 1.0)),)
    if g.ki > 0:
        return (((0.0, g.kp, g.ki), (0.0, 1.0, 0.0)),)
    return (((0.0, 0.0, g.kp), (0.0, 0.0, 1.0)),)


def _q_sections(tau: float, order: int, head=None) -> tuple:
    """Q(s) = 1/(tau s + 1)^order, optionally times a second-order numerator ``head``."""
    first = (0.0, 0.0, 1.0), (0.0, tau, 1.0)
    if head is None:
        return tuple([first] * order)
    second = tuple(float(c) for c in head), (tau * tau, 2.0 * tau, 1.0)
    return (second,) + tuple([first] * (order - 2))


def continuous_blocks(spec: ControllerSpec) -> Network:
    """The controller as a network of continuous blocks (see the module table).

    Each block's transfer function is the product of its sections ``num(s) / den(s)``.
    """
    blocks = []
    command: dict = {"pid": 1.0}
    loop = None
    n = spec.nominal
    if spec.method == "conv2":
        R, Kn = n.R, spec.K_n
        e = {"tau_ref": 1.0, "theta_m": -Kn / R, "theta_l": Kn}
    else:
        e = {"tau_ref": 1.0, "tau_s": -1.0}
    blocks.append(Block("pid", _pid_sections(spec.pid), e, "PID C(s) on the torque error [N m -> N m]"))
    if spec.method == "conv2":
        head = tuple(c * R / Kn for c in (n.J_M, n.D_M, Kn / R**2))
        blocks.append(
            Block(
                "q_pinv",
                _q_sections(spec.tau_q, spec.order, head),
                {"theta_m": Kn / R, "theta_l": -Kn},
                "Q(s) P_n(s)^-1 on T_S_hat = K_n (theta_m/R - theta_l) [N m -> N m]",
            )
        )
        blocks.append(Block("q_tm", _q_sections(spec.tau_q, spec.order), {"T_M": 1.0}, "Q(s) on the command T_M [N m]"))
        command.update({"q_pinv": -1.0, "q_tm": 1.0})
        loop = "q_tm"
    if spec.method == "prop":
        blocks.append(Block("q_ts", _q_sections(spec.tau_q, spec.order), {"tau_s": 1.0}, "Q(s) on tau_s [N m]"))
        blocks.append(
            Block(
                "q_l",
                _q_sections(spec.tau_q, spec.order, (n.J_L, n.D_L, 0.0)),
                {"theta_l": 1.0},
                "Q(s) (J_Ln s^2 + D_Ln s) on theta_l [rad -> N m]",
            )
        )
        blocks.append(
            Block(
                "f",
                (((0.0, n.R * n.J_M, n.R * n.D_M), (0.0, n.J_L, n.D_L)),),
                {"q_ts": 1.0, "q_l": -1.0},
                "filtered-DOB filter F(s) = R (J_Mn s + D_Mn)/(J_Ln s + D_Ln) on d_L_hat [N m -> N m]",
            )
        )
        command["f"] = -1.0
    if spec.motor_dob:
        blocks.append(
            Block(
                "mdob_q",
                _q_sections(spec.tau_q, spec.order),
                {"T_M": 1.0, "tau_s": -1.0 / n.R},
                "motor-side DOB: Q(s) on T_M - tau_s/R [N m]",
            )
        )
        blocks.append(
            Block(
                "mdob_qm",
                _q_sections(spec.tau_q, spec.order, (n.J_M, n.D_M, 0.0)),
                {"theta_m": 1.0},
                "motor-side DOB: Q(s) (J_Mn s^2 + D_Mn s) on theta_m [rad -> N m]",
            )
        )
        command.update({"mdob_q": 1.0, "mdob_qm": -1.0})
        loop = "mdob_q"
    return Network(tuple(blocks), command, "s", None, loop)


def _substitution(discretization: str, T: float):
    """s = c(z) / d(z) with c, d linear polynomials in z (highest power first)."""
    if discretization == "tustin":
        return np.array([2.0 / T, -2.0 / T]), np.array([1.0, 1.0])
    return np.array([1.0, -1.0]), np.array([T, 0.0])


def discretize_section(num, den, sample_time: float, discretization: str = "tustin") -> np.ndarray:
    """Discretize one continuous section ``num(s)/den(s)`` (degree <= 2) by substitution.

    Returns the row ``(b0, b1, b2, 1, a1, a2)`` in powers of z^-1. A section of degree m
    becomes a section of degree m in z (no spurious pole-zero pairs at z = -1).
    """
    num = np.asarray(num, dtype=float)
    den = np.asarray(den, dtype=float)
    num = np.concatenate([np.zeros(3 - len(num)), num])
    den = np.concatenate([np.zeros(3 - len(den)), den])
    deg = 2 if (num[0] or den[0]) else (1 if (num[1] or den[1]) else 0)
    c, d = _substitution(discretization, sample_time)

    def image(p):
        out = np.zeros(deg + 1)
        for k in range(deg + 1):  # coefficient of s^k
            coef = p[2 - k]
            if coef:
                term = np.array([1.0])
                for _ in range(k):
                    term = np.polymul(term, c)
                for _ in range(deg - k):
                    term = np.polymul(term, d)
                out = out + coef * term
        return out

    bz, az = image(num), image(den)
    if az[0] == 0:
        raise InputError("controller section: the discretized denominator is not causal")
    bz, az = bz / az[0], az / az[0]
    row = np.zeros(6)
    row[: deg + 1] = bz
    row[3 : 3 + deg + 1] = az
    return row


def discrete_blocks(spec: ControllerSpec) -> Network:
    """The controller as a network of discrete blocks (second-order sections) at the sample time."""
    cont = continuous_blocks(spec)
    blocks = tuple(
        Block(
            b.name,
            tuple(tuple(discretize_section(n, d, spec.sample_time, spec.discretization)) for n, d in b.sections),
            dict(b.inputs),
            b.description,
        )
        for b in cont.blocks
    )
    return Network(blocks, dict(cont.command), "z", spec.sample_time, cont.loop)


def _section_value(row, z):
    b0, b1, b2, _, a1, a2 = row
    zi = 1.0 / z
    return (b0 + b1 * zi + b2 * zi * zi) / (1.0 + a1 * zi + a2 * zi * zi)


def _network_frf(net: Network, x: np.ndarray) -> dict:
    """Responses input -> T_M of a network at complex points ``x`` (s or z)."""
    x = np.atleast_1d(np.asarray(x, dtype=complex))
    gains = {}
    for b in net.blocks:
        g = np.ones_like(x)
        for sec in b.sections:
            if net.domain == "s":
                num, den = sec
                g = g * np.polyval(num, x) / np.polyval(den, x)
            else:
                g = g * _section_value(sec, x)
        gains[b.name] = g
    out = {}
    for name in INPUTS:
        # response of every block output to a unit of input `name`, with T_M as unknown:
        # y_b = G_b (a_b + t_b T_M); T_M = sum c_b y_b  ->  both linear in T_M
        a_y, t_y = {}, {}
        for b in net.blocks:
            a = np.full_like(x, b.inputs.get(name, 0.0))
            t = np.full_like(x, b.inputs.get("T_M", 0.0))
            for src, w in b.inputs.items():
                if src in a_y:
                    a = a + w * a_y[src]
                    t = t + w * t_y[src]
            a_y[b.name], t_y[b.name] = gains[b.name] * a, gains[b.name] * t
        num = sum(c * a_y[k] for k, c in net.command.items())
        den = 1.0 - sum(c * t_y[k] for k, c in net.command.items())
        out[name] = num / den
    return out


def continuous_frf(spec: ControllerSpec, f_hz) -> dict:
    """Continuous controller responses input -> T_M at ``f_hz`` [Hz]: dict of complex arrays.

    Units: tau_ref, tau_s -> [N m / N m]; theta_m, theta_l -> [N m / rad].
    """
    return _network_frf(continuous_blocks(spec), 2j * np.pi * np.asarray(f_hz, dtype=float))


def discrete_frf(spec: ControllerSpec, f_hz) -> dict:
    """Discrete controller responses input -> T_M at ``f_hz`` [Hz] (z = exp(j 2 pi f T))."""
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * spec.sample_time)
    return _network_frf(discrete_blocks(spec), z)


# --------------------------------------------------------------------------- realization
def _section_ss(row):
    """Minimal DF2T state space of one section: (A, B, C, D)."""
    b0, b1, b2, _, a1, a2 = row
    if a2 == 0 and b2 == 0:
        if a1 == 0 and b1 == 0:
            return np.zeros((0, 0)), np.zeros((0, 1)), np.zeros((1, 0)), b0
        return np.array([[-a1]]), np.array([[b1 - a1 * b0]]), np.array([[1.0]]), b0
    A = np.array([[-a1, 1.0], [-a2, 0.0]])
    B = np.array([[b1 - a1 * b0], [b2 - a2 * b0]])
    return A, B, np.array([[1.0, 0.0]]), b0


def _cascade_ss(sos: np.ndarray):
    A = np.zeros((0, 0))
    B = np.zeros((0, 1))
    C = np.zeros((1, 0))
    D = 1.0
    for row in sos:
        a2, b2, c2, d2 = _section_ss(row)
        n1, n2 = A.shape[0], a2.shape[0]
        An = np.zeros((n1 + n2, n1 + n2))
        An[:n1, :n1] = A
        An[n1:, :n1] = b2 @ C
        An[n1:, n1:] = a2
        B = np.vstack([B, b2 * D])
        C = np.hstack([d2 * C, c2])
        A = An
        D = d2 * D
    return A, B, C, D


def _hloop_sos(spec: ControllerSpec) -> np.ndarray:
    """1 / (1 - Q(z)) as second-order sections, from the exact roots.

    Q1(z) = (c1 z + c0) / (p z - q) is one discretized 1/(tau s + 1); Q = Q1^n, and
    (p z - q)^n - (c1 z + c0)^n = prod_k ((p - w_k c1) z - (q + w_k c0)), w_k = exp(2 pi i k / n).
    """
    T, tau, n = spec.sample_time, spec.tau_q, spec.order
    row = discretize_section((0.0, 0.0, 1.0), (0.0, tau, 1.0), T, spec.discretization)
    # row = (b0, b1, 0, 1, a1, 0): Q1 = (b0 + b1 z^-1)/(1 + a1 z^-1) = (b0 z + b1)/(z + a1)
    c1, c0, p, q = row[0], row[1], 1.0, -row[4]
    w = np.exp(2j * np.pi * np.arange(n) / n)
    lin = [(p - wk * c1, -(q + wk * c0)) for wk in w]  # factor lin[0] z + lin[1]
    sections = []
    used = set()
    for k in range(n):
        if k in used:
            continue
        if abs(w[k].imag) < 1e-12:
            used.add(k)
            d1, d0 = lin[k][0].real, lin[k][1].real
            sections.append((p / d1, -q / d1, 0.0, 1.0, d0 / d1, 0.0))
        else:
            j = n - k  # conjugate partner
            used.update((k, j))
            den = np.real(np.polymul(lin[k], lin[j]))
            num = np.polymul((p, -q), (p, -q))
            sections.append(tuple(num / den[0]) + tuple(den / den[0]))
    return np.array(sections, dtype=float)


@njit(cache=True, nogil=True)
def _cascade(sos, z, lo, hi, x):  # pragma: no cover - compiled
    """Sections ``lo:hi`` of ``sos`` on one sample ``x`` (states ``z``): the arithmetic of
    :func:`scipy.signal.sosfilt`, term by term in its order."""
    for s in range(lo, hi):
        y = sos[s, 0] * x + z[s, 0]
        z[s, 0] = sos[s, 1] * x - sos[s, 4] * y + z[s, 1]
        z[s, 1] = sos[s, 2] * x - sos[s, 5] * y
        x = y
    return x


@njit(cache=True, nogil=True)
def _run_network(u0, u1, u2, u3, t_start, t_idx, t_coef, s_start, sos, gains, loop, out):  # pragma: no cover - compiled
    """:meth:`Controller.run_filters` sample by sample: the same sums in the same order.

    Blocks ``0 .. nb-1`` (the loop block last when ``loop``) read ``v`` (the four inputs, then
    the blocks' outputs) through the terms ``t_start[b]:t_start[b+1]`` and run the sections
    ``s_start[b]:s_start[b+1]``; with ``loop`` the sections after the last block's are
    ``H = 1 / (1 - Q)``.
    """
    nb = len(t_start) - 1
    nfree = nb - 1 if loop else nb
    z = np.zeros((sos.shape[0], 2))
    v = np.zeros(4 + nb)
    for k in range(len(out)):
        v[0], v[1], v[2], v[3] = u0[k], u1[k], u2[k], u3[k]
        acc = 0.0
        for b in range(nfree):
            w = 0.0
            for t in range(t_start[b], t_start[b + 1]):
                w += t_coef[t] * v[t_idx[t]]
            y = _cascade(sos, z, s_start[b], s_start[b + 1], w)
            v[4 + b] = y
            acc += gains[b] * y
        if loop:
            r = 0.0
            for t in range(t_start[nfree], t_start[nfree + 1]):
                r += t_coef[t] * v[t_idx[t]]
            r = 0.0 + r
            q = _cascade(sos, z, s_start[nfree], s_start[nfree + 1], r)
            acc = acc + gains[nfree] * q
            acc = _cascade(sos, z, s_start[nfree + 1], s_start[nfree + 2], acc)
        out[k] = acc


def _sensor_arrays(*signals):
    """The sensor inputs of :meth:`Controller.run` as 1-D float arrays and their common length
    (scalars broadcast); ValueError for other shapes."""
    arrays = [np.atleast_1d(np.asarray(a, dtype=float)) for a in signals]
    sizes = {a.size for a in arrays if a.size != 1}
    if len(sizes) > 1 or any(a.ndim != 1 for a in arrays):
        raise ValueError(f"run: inputs must be 1-D of one length (or scalars), got sizes {[a.size for a in arrays]}")
    return arrays, (sizes.pop() if sizes else 1)


class Controller:
    """A discretized controller (see :func:`build_controller`).

    Parameters
    ----------
    spec : ControllerSpec
    """

    def __init__(self, spec: ControllerSpec):
        self.spec = spec
        self.network = discrete_blocks(spec)
        self._sos = {b.name: b.sos for b in self.network.blocks}
        self._d = {name: float(np.prod(s[:, 0])) for name, s in self._sos.items()}
        self.reset()

    # -- per sample (firmware form) ------------------------------------------------
    def reset(self) -> None:
        """Set every section state to zero."""
        self._state = {name: np.zeros((len(s), 2)) for name, s in self._sos.items()}

    @staticmethod
    def _run_cascade(sos, st, w, update=True):
        y = w
        for i in range(len(sos)):
            b0, b1, b2, _, a1, a2 = sos[i]
            s1, s2 = st[i]
            out = b0 * y + s1
            if update:
                st[i, 0] = b1 * y - a1 * out + s2
                st[i, 1] = b2 * y - a2 * out
            y = out
        return y

    def step(self, tau_ref: float, tau_s: float, theta_m: float, theta_l: float) -> float:
        """One sample: sensors of row k [N m, N m, rad, rad] -> command T_M of row k [N m]."""
        values = {"tau_ref": tau_ref, "tau_s": tau_s, "theta_m": theta_m, "theta_l": theta_l}
        net = self.network
        acc = 0.0
        for b in net.blocks:
            if b.name == net.loop:
                continue
            w = sum(c * values[k] for k, c in b.inputs.items())
            y = self._run_cascade(self._sos[b.name], self._state[b.name], w)
            values[b.name] = y
            acc += net.command.get(b.name, 0.0) * y
        if net.loop is None:
            return float(acc)
        lb = net.block(net.loop)
        g = net.command[net.loop]
        c_tm = lb.inputs["T_M"]
        rest = sum(c * values[k] for k, c in lb.inputs.items() if k != "T_M")
        sos, st = self._sos[net.loop], self._state[net.loop]
        free = self._run_cascade(sos, st, 0.0, update=False)
        d = self._d[net.loop]
        # T_M = acc + g (free + d (c_tm T_M + rest))
        tm = (acc + g * (free + d * rest)) / (1.0 - g * d * c_tm)
        self._run_cascade(sos, st, c_tm * tm + rest)
        return float(tm)

    # -- whole log (compiled) --------------------------------------------------------
    def run(self, tau_ref, tau_s, theta_m, theta_l) -> np.ndarray:
        """Whole log from zero state: arrays of sensors -> command T_M [N m] (same as ``step``).

        The blocks' second-order sections in direct form II transposed, the form and the order of
        operations of :func:`scipy.signal.sosfilt`, and the algebraic loop solved as
        ``T_M = H [acc + g Q[rest]]`` with ``H = 1 / (1 - Q)`` (:func:`_hloop_sos`): the numbers
        of :meth:`run_filters`, bit for bit, in one compiled pass over the samples (no
        temporary of the record's size per block and filter).
        """
        arrays, n = _sensor_arrays(tau_ref, tau_s, theta_m, theta_l)
        if n == 0:
            return np.zeros(0)
        cols = []
        for a in arrays:
            v = np.ascontiguousarray(np.broadcast_to(a, (n,))).view()
            v.flags.writeable = False  # one array type for the compiled function, writable or not
            cols.append(v)
        out = np.empty(n)
        _run_network(cols[0], cols[1], cols[2], cols[3], *self._tables(), out)
        return out

    def _tables(self):
        """The network as the arrays of :func:`_run_network` (built once per controller)."""
        if getattr(self, "_compiled", None) is None:
            net = self.network
            order = [b for b in net.blocks if b.name != net.loop]
            if net.loop is not None:
                order.append(net.block(net.loop))
            slot = {k: i for i, k in enumerate(INPUTS)}
            slot.update({b.name: len(INPUTS) + i for i, b in enumerate(order)})
            t_start, t_idx, t_coef, s_start, rows = [0], [], [], [0], []
            for b in order:
                for k, c in b.inputs.items():
                    if k == "T_M":
                        continue
                    t_idx.append(slot[k])
                    t_coef.append(float(c))
                t_start.append(len(t_idx))
                rows.extend(self._sos[b.name])
                s_start.append(len(rows))
            loop = net.loop is not None
            if loop:
                lb = net.block(net.loop)
                g, c_tm = net.command[net.loop], lb.inputs["T_M"]
                if g * c_tm != 1.0:  # pragma: no cover - structure fixed by continuous_blocks
                    raise AssertionError("loop gain of the DOB must be +Q")
                rows.extend(_hloop_sos(self.spec))
                s_start.append(len(rows))
            gains = [float(net.command.get(b.name, 0.0)) for b in order]
            self._compiled = (
                np.array(t_start, dtype=np.int64), np.array(t_idx, dtype=np.int64), np.array(t_coef, dtype=float),
                np.array(s_start, dtype=np.int64), np.array(rows, dtype=float).reshape(-1, 6),
                np.array(gains, dtype=float), loop,
            )
        return self._compiled

    def run_filters(self, tau_ref, tau_s, theta_m, theta_l) -> np.ndarray:
        """:meth:`run` as a chain of :func:`scipy.signal.sosfilt` calls on whole arrays (the
        reference :meth:`run` is tested against)."""
        from scipy import signal as _signal

        arrays, n = _sensor_arrays(tau_ref, tau_s, theta_m, theta_l)
        if n == 0:
            return np.zeros(0)
        values = {k: np.broadcast_to(a, (n,)) for k, a in zip(INPUTS, arrays)}
        net = self.network
        acc = np.zeros(n)
        for b in net.blocks:
            if b.name == net.loop:
                continue
            w = sum(c * values[k] for k, c in b.inputs.items())
            y = _signal.sosfilt(self._sos[b.name], w)
            values[b.name] = y
            acc += net.command.get(b.name, 0.0) * y
        if net.loop is None:
            return acc
        lb = net.block(net.loop)
        g, c_tm = net.command[net.loop], lb.inputs["T_M"]
        if g * c_tm != 1.0:  # pragma: no cover - structure fixed by continuous_blocks
            raise AssertionError("loop gain of the DOB must be +Q")
        rest = np.zeros(n) + sum(c * values[k] for k, c in lb.inputs.items() if k != "T_M")
        # T_M = acc + g Q[c T_M + rest]  ->  T_M = H [acc + g Q[rest]],  H = 1/(1 - Q)
        base = acc + g * _signal.sosfilt(self._sos[net.loop], rest)
        return _signal.sosfilt(_hloop_sos(self.spec), base)

    # -- state space -----------------------------------------------------------------
    def lti(self) -> DiscreteLTI:
        """Block-diagonal state-space realization with the algebraic loop solved (zero initial state)."""
        net = self.network
        names = [b.name for b in net.blocks]
        ss = {b.name: _cascade_ss(b.sos) for b in net.blocks}
        nx = [ss[k][0].shape[0] for k in names]
        off = np.concatenate([[0], np.cumsum(nx)]).astype(int)
        N, m, nu = int(off[-1]), len(names), len(INPUTS)
        idx = {k: i for i, k in enumerate(names)}
        # unknowns v = (w_1..w_m, T_M); w = Ein u + Gw w + f T_M with Gw from block outputs
        # y_b = C_b x_b + D_b w_b; T_M = sum c_b y_b.
        Cy = np.zeros((m, N))
        Dy = np.zeros(m)
        for k in names:
            i = idx[k]
            Cy[i, off[i] : off[i + 1]] = ss[k][2][0]
            Dy[i] = ss[k][3]
        Ein = np.zeros((m, nu))
        Gy = np.zeros((m, m))  # w = Ein u + Gy y + f T_M
        f = np.zeros(m)
        for b in net.blocks:
            i = idx[b.name]
            for src, c in b.inputs.items():
                if src in INPUTS:
                    Ein[i, INPUTS.index(src)] += c
                elif src == "T_M":
                    f[i] += c
                else:
                    Gy[i, idx[src]] += c
        cvec = np.array([net.command.get(k, 0.0) for k in names])
        # y = Cy x + diag(Dy) w; w = Ein u + Gy y + f T_M; T_M = c.y
        M = np.zeros((2 * m + 1, 2 * m + 1))  # unknowns (w, y, T_M)
        rhs_x = np.zeros((2 * m + 1, N))
        rhs_u = np.zeros((2 * m + 1, nu))
        M[:m, :m] = np.eye(m)
        M[:m, m : 2 * m] = -Gy
        M[:m, 2 * m] = -f
        rhs_u[:m] = Ein
        M[m : 2 * m, :m] = -np.diag(Dy)
        M[m : 2 * m, m : 2 * m] = np.eye(m)
        rhs_x[m : 2 * m] = Cy
        M[2 * m, m : 2 * m] = -cvec
        M[2 * m, 2 * m] = 1.0
        Sx = np.linalg.solve(M, rhs_x)
        Su = np.linalg.solve(M, rhs_u)
        Wx, Wu = Sx[:m], Su[:m]
        A = np.zeros((N, N))
        B = np.zeros((N, nu))
        for k in names:
            i = idx[k]
            sl = slice(off[i], off[i + 1])
            Ab, Bb = ss[k][0], ss[k][1]
            A[sl, sl] += Ab
            A[sl] += Bb @ Wx[i : i + 1]
            B[sl] += Bb @ Wu[i : i + 1]
        return DiscreteLTI(A, B, Sx[2 * m : 2 * m + 1], Su[2 * m : 2 * m + 1], INPUTS, self.spec.sample_time)


def build_controller(spec: ControllerSpec) -> Controller:
    """The discretized controller of ``spec`` with ``step``, ``reset``, ``run`` and ``lti``."""
    return Controller(spec)
