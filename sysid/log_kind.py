"""What kind of stiffness log this is: a locked-load sweep, a moving joint under a load, or neither.

The kind decides the analysis. With the load held, the kinematic error is a constant (part of
the encoder offset) and the branches follow the torque's rise and fall; a joint that moves
through its range carries the gear's kinematic error in its encoder torsion, and a
current-based torque carries friction in the direction of motion, both of which are fitted
and removed (:mod:`sysid.moving_joint`). A log in between (the load moves a little, the
motor turns less than once) gives neither a held torsion nor the angles a kinematic error
can be learned from.

Units: angles [rad], torque [N m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LOCKED", "MOVING", "NEITHER", "LogKind", "classify"]

LOCKED = "locked-load sweep"
MOVING = "moving joint"
NEITHER = "neither"

#: A moving joint's load travels at least this many times the torsion span.
MOVING_RATIO = 10.0


@dataclass(frozen=True)
class LogKind:
    """Kind of a log and the figures it was told from.

    Attributes
    ----------
    kind : str
        :data:`LOCKED`, :data:`MOVING` or :data:`NEITHER`.
    load_span : float
        Load-angle travel (0.5 to 99.5 percentile) [rad].
    motor_turns : float
        Motor-angle travel in turns.
    torsion_span : float
        Encoder-torsion travel [rad].
    torque_span : float
        Joint-torque travel (0.5 to 99.5 percentile) [N m].
    tau_s : str
        ``"sensor"`` or ``"current"``: where the joint torque comes from.
    consequence : str
        What the kind means for the result.
    ratio_seen : float
        Motor angle over load angle as the log shows it (least squares), nan when the load
        hardly moved.
    """

    kind: str
    load_span: float
    motor_turns: float
    torsion_span: float
    torque_span: float
    tau_s: str
    consequence: str
    ratio_seen: float = float("nan")

    def to_dict(self) -> dict:
        return {"kind": self.kind, "load_span": self.load_span, "motor_turns": self.motor_turns,
                "torsion_span": self.torsion_span, "torque_span": self.torque_span, "tau_s": self.tau_s,
                "consequence": self.consequence,
                "ratio_seen": self.ratio_seen if math.isfinite(self.ratio_seen) else float("nan")}


def _span(v, work: np.ndarray | None = None) -> float:
    """The 0.5 to 99.5 percentile span of ``v``; with ``work`` (an array of ``v``'s size), found
    in it (one work array for all the spans, not a fresh copy of the record for each)."""
    v = np.asarray(v, float)
    if work is None or work.shape != v.shape:
        lo, hi = np.percentile(v, [0.5, 99.5])
    else:
        np.copyto(work, v)
        lo, hi = np.percentile(work, [0.5, 99.5], overwrite_input=True)
    return float(hi - lo)


def classify(dtheta, tau, theta_m, theta_l, tau_s: str = "sensor", R: float = 1.0) -> LogKind:
    """Tell a log's kind from its torsion [rad], torque [N m] and angles [rad].

    Held: the load travels no more than twice the torsion, or the motor no more than twice
    its share of the torsion (a held motor with the load flexing). Moving: the load travels at
    least :data:`MOVING_RATIO` times the torsion and the motor at least one turn.
    """
    work = np.empty(np.shape(theta_l))
    ls, ts, qs = _span(theta_l, work), _span(dtheta, work), _span(tau, work)
    ms = _span(theta_m, work)
    turns = ms / (2 * math.pi)
    current = tau_s == "current"
    ratio = float("nan")
    if ls > 0:
        thl = np.subtract(theta_l, np.mean(theta_l), out=work)  # np.asarray(theta_l, float) - np.mean(theta_l)
        thm = np.asarray(theta_m, float) - np.mean(theta_m)
        ratio = float(thm @ thl / (thl @ thl))
    if ls <= 2.0 * ts or ms <= 2.0 * R * ts:
        kind = LOCKED
        what = ("the kinematic error is a constant (in the encoder offset); the branches follow the torque's rise "
                "and fall")
        what += (", and their width holds the motor's friction as well as the gear's hysteresis (a current-based "
                 "torque on a held load cannot tell them apart)" if current else ", and their width is the gear's "
                 "hysteresis")
    elif ls >= MOVING_RATIO * ts and turns >= 1.0:
        kind = MOVING
        what = ("the kinematic error in the encoder torsion is estimated and removed; the branches follow the "
                "torsion's rise and fall")
        what += ("; the friction in the current-based torque (Coulomb and viscous, by the direction of motion) is "
                 "fitted and removed, and the elastic curve fitted to what remains" if current else
                 "; the torque sensor at the output carries no motor friction")
    else:
        kind = NEITHER
        what = (f"the load moved {ls:.3g} rad ({turns:.2g} motor turns) against a torsion of {ts:.3g} rad: neither "
                "held (a locked-load sweep) nor moved through its range (a moving joint whose kinematic error can be "
                "learned)")
    return LogKind(kind=kind, load_span=ls, motor_turns=turns, torsion_span=ts, torque_span=qs, tau_s=tau_s,
                   consequence=what, ratio_seen=ratio)
