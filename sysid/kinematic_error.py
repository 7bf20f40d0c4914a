"""Kinematic (transmission) error of a gear as a Fourier series in the motor and load angles.

On a moving harmonic drive the encoder torsion ``theta_M / R - theta_L`` holds, besides the
elastic torsion, a position-dependent footprint: twice per wave-generator turn and its
harmonics (orders in theta_M) and once per output turn (orders in theta_L), of the order of
an arc minute (Tuttle and Seering 1996; Gandhi and Ghorbel 2002). This module builds the
Fourier columns, picks the orders the data support and holds the fitted error; the joint
regression that separates it from the torque-dependent torsion is
:mod:`sysid.moving_joint`.

Units: angles and the error [rad] (the error on the load side, like the torsion).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "MOTOR_ORDERS",
    "LOAD_ORDERS",
    "KinematicErrorTerm",
    "KinematicError",
    "fourier_columns",
    "decoy_orders",
    "select_orders",
]

#: Candidate orders in the motor angle (per motor turn): the wave generator's 2 and harmonics, and 1.
MOTOR_ORDERS = (1.0, 2.0, 3.0, 4.0, 6.0, 8.0)
#: Candidate orders in the load angle (per output turn).
LOAD_ORDERS = (1.0, 2.0)
#: An order is kept when its amplitude exceeds this many times the rms amplitude of the decoys.
DECOY_FACTOR = 5.0


@dataclass(frozen=True)
class KinematicErrorTerm:
    """One fitted order: ``s sin(order theta) + c cos(order theta)`` [rad].

    Attributes
    ----------
    side : str
        ``"motor"`` (theta_M) or ``"load"`` (theta_L).
    order : float
        Periods per turn of that side's angle.
    sin, cos : float
        Coefficients [rad].
    amplitude, amplitude_stddev : float
        ``hypot(sin, cos)`` and its standard deviation [rad].
    partial : bool
        Only the part of a load-side order that the data separate from the torsion was fitted
        (the rest cannot be told from the gravity torque's torsion; see ``note``).
    note : str
        Why the term is partial, else empty.
    """

    side: str
    order: float
    sin: float
    cos: float
    amplitude: float
    amplitude_stddev: float
    partial: bool = False
    note: str = ""

    def to_dict(self) -> dict:
        return {"side": self.side, "order": self.order, "sin": self.sin, "cos": self.cos,
                "amplitude": self.amplitude, "amplitude_stddev": self.amplitude_stddev,
                "partial": self.partial, "note": self.note}


@dataclass(frozen=True)
class KinematicError:
    """The kinematic error found in a moving-joint log (or why none was estimated).

    Attributes
    ----------
    estimated : bool
        Whether it was estimated and removed from the torsion.
    terms : tuple of KinematicErrorTerm
        The orders kept.
    peak : float
        Largest ``|e|`` over the logged angles [rad].
    rms : float
        Root mean square of ``e`` over the logged samples [rad].
    decoy_rms : float
        Rms amplitude of the non-physical decoy orders (the noise floor of an order) [rad].
    candidates : dict
        Amplitude [rad] of every candidate order tried, keyed ``"motor 2"``, ``"load 1"``, ...
    reason : str
        Why it was not estimated (locked load, ``--no-kinematic-error``) or a remark.
    """

    estimated: bool
    terms: tuple = ()
    peak: float = 0.0
    rms: float = 0.0
    decoy_rms: float = float("nan")
    candidates: dict = field(default_factory=dict)
    reason: str = ""

    def evaluate(self, theta_m, theta_l) -> np.ndarray:
        """The error [rad] at motor and load angles [rad]."""
        thm = np.asarray(theta_m, float)
        thl = np.asarray(theta_l, float)
        e = np.zeros(np.broadcast(thm, thl).shape)
        for t in self.terms:
            a = t.order * (thm if t.side == "motor" else thl)
            e = e + t.sin * np.sin(a) + t.cos * np.cos(a)
        return e

    def to_dict(self) -> dict:
        return {"estimated": self.estimated, "terms": [t.to_dict() for t in self.terms],
                "peak": self.peak, "rms": self.rms, "decoy_rms": _finite(self.decoy_rms),
                "candidates": {k: float(v) for k, v in self.candidates.items()}, "reason": self.reason}


def _finite(v: float) -> float:
    v = float(v)
    return v if math.isfinite(v) else float("nan")


def fourier_columns(theta_m, theta_l, orders: list[tuple[str, float]]) -> np.ndarray:
    """Columns ``sin(n theta), cos(n theta)`` per ``(side, order)`` (two per entry, in order)."""
    thm = np.asarray(theta_m, float)
    thl = np.asarray(theta_l, float)
    cols = []
    for side, n in orders:
        a = n * (thm if side == "motor" else thl)
        cols += [np.sin(a), np.cos(a)]
    return np.column_stack(cols) if cols else np.zeros((len(thm), 0))


def decoy_orders(orders=MOTOR_ORDERS) -> tuple[float, ...]:
    """Half-integer motor orders next to the candidates: no gear has an error there, so their
    fitted amplitudes measure what noise and model error put into any order."""
    return tuple(sorted({n + 0.5 for n in orders} | {max(n - 0.5, 0.5) for n in orders} - set(orders)))


def select_orders(amplitudes: dict, decoys: dict, floor: float = 0.0) -> tuple[list, float]:
    """Candidate ``(side, order)`` keys whose amplitude beats the decoys' rms by :data:`DECOY_FACTOR`.

    Parameters
    ----------
    amplitudes : dict
        ``{(side, order): amplitude}`` [rad] of the candidates.
    decoys : dict
        ``{(side, order): amplitude}`` [rad] of the decoy orders, fitted alongside.
    floor : float
        Smallest amplitude worth removing [rad] (e.g. the encoders' quantum).

    Returns
    -------
    (list of keys, decoy rms)
    """
    d = np.array(list(decoys.values()), float)
    level = float(np.sqrt(np.mean(d * d))) if len(d) else 0.0
    keep = [k for k, a in amplitudes.items() if a > DECOY_FACTOR * level and a > floor]
    return keep, level
