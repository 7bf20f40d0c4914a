"""Friction held in a joint torque computed from the motor current.

A drive's "joint torque" from its current is ``R K_t i``: the torque the gear carries plus
what the motor and the gear's input lose to friction, ``F_c sign(w) + F_v w`` at the joint
velocity ``w``. On a moving joint the friction follows the direction of motion and can be
fitted and removed; the elastic curve is fitted to what remains. This module holds the
friction's columns and its result; the joint regression is :mod:`sysid.moving_joint`.

Units: torque [N m] at the joint, velocity [rad/s] at the joint.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["CurrentFriction", "friction_columns", "speed_spread"]

#: Speeds spread less than this ratio (90th over 10th percentile of |w|) cannot tell F_v from F_c.
MIN_SPEED_RATIO = 1.4


@dataclass(frozen=True)
class CurrentFriction:
    """Coulomb and viscous friction in a current-based joint torque.

    Attributes
    ----------
    coulomb, coulomb_stddev : float
        ``F_c`` [N m]: the torque's step between the two directions of motion is ``2 F_c``.
    viscous, viscous_stddev : float
        ``F_v`` [N m s/rad]; 0 with infinite stddev when the log has one speed only.
    viscous_identified : bool
        Whether the speeds varied enough to tell ``F_v`` from ``F_c``.
    speeds : tuple
        10th and 90th percentile of |w| over the samples used [rad/s].
    level_at_speed : float
        ``F_c + F_v w`` at the median speed [N m] (what the log determines in any case).
    inertia, inertia_stddev : float
        The motor's inertia seen at the joint, ``R^2 J_M`` [kg m^2]: the current also
        accelerates the rotor.
    """

    coulomb: float
    coulomb_stddev: float
    viscous: float
    viscous_stddev: float
    viscous_identified: bool
    speeds: tuple
    level_at_speed: float
    inertia: float = 0.0
    inertia_stddev: float = float("inf")

    def torque(self, omega) -> np.ndarray:
        """Friction torque [N m] at joint velocity ``omega`` [rad/s]."""
        w = np.asarray(omega, float)
        return self.coulomb * np.sign(w) + self.viscous * w

    def to_dict(self) -> dict:
        return {"coulomb": self.coulomb, "coulomb_stddev": _finite(self.coulomb_stddev),
                "viscous": self.viscous, "viscous_stddev": _finite(self.viscous_stddev),
                "viscous_identified": self.viscous_identified, "speeds": [float(v) for v in self.speeds],
                "level_at_speed": self.level_at_speed, "inertia": self.inertia,
                "inertia_stddev": _finite(self.inertia_stddev)}


def _finite(v: float) -> float:
    v = float(v)
    return v if math.isfinite(v) else float("nan")


def speed_spread(omega) -> tuple[float, float]:
    """10th and 90th percentile of ``|omega|`` [rad/s]."""
    a = np.abs(np.asarray(omega, float))
    lo, hi = np.percentile(a, [10, 90])
    return float(lo), float(hi)


def friction_columns(omega, viscous: bool) -> np.ndarray:
    """Columns ``sign(w)`` and (with ``viscous``) ``w`` of the friction torque."""
    w = np.asarray(omega, float)
    cols = [np.sign(w)] + ([w] if viscous else [])
    return np.column_stack(cols)
