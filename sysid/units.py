"""Unit parsing and conversion to SI for log columns.

Units by kind: time ``s ms us ns datetime`` (ISO 8601 text, read as integer nanoseconds); angle ``rad deg rev counts:N`` (N counts
per revolution); torque ``Nm mNm``; angular velocity ``rad/s deg/s rev/s rpm``
and ``counts:N/s``. Every factor multiplies a raw value into SI.
"""

from __future__ import annotations

import math

from .errors import InputError

__all__ = ["SIGNAL_KIND", "UNITS", "unit_factor", "to_si", "from_si"]

#: The kind of unit each canonical signal takes.
SIGNAL_KIND = {
    "t": "time",
    "tau_m": "torque",
    "tau_s": "torque",
    "tau_ref": "torque",
    "d_l": "torque",
    "r": "torque",
    "theta_m": "angle",
    "theta_l": "angle",
    "omega_m": "velocity",
    "omega_l": "velocity",
}

#: ``datetime`` stamps are parsed to integer nanoseconds (:func:`sysid.logs.read_log`), hence its factor.
_TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "datetime": 1e-9}
_ANGLE = {"rad": 1.0, "deg": math.pi / 180.0, "rev": 2.0 * math.pi}
_TORQUE = {"Nm": 1.0, "mNm": 1e-3}
_VELOCITY = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rev/s": 2.0 * math.pi, "rpm": 2.0 * math.pi / 60.0}

UNITS = {"time": _TIME, "angle": _ANGLE, "torque": _TORQUE, "velocity": _VELOCITY}
_SI = {"time": "s", "angle": "rad", "torque": "Nm", "velocity": "rad/s"}


def _counts(spec: str, where: str) -> float:
    try:
        n = float(spec)
    except ValueError:
        n = float("nan")
    if not math.isfinite(n) or n <= 0:
        raise InputError(f"{where}: 'counts:{spec}' needs a positive number of counts per revolution")
    return 2.0 * math.pi / n


def unit_factor(signal: str, unit: str | None, where: str = "") -> float:
    """Factor that turns a value in ``unit`` into SI for ``signal``.

    ``where`` prefixes the error message (e.g. the file and the map entry).
    """
    where = where or f"signal {signal}"
    kind = SIGNAL_KIND.get(signal)
    if kind is None:
        raise InputError(f"{where}: unknown signal {signal!r}; expected one of {', '.join(SIGNAL_KIND)}")
    if unit is None or unit == "":
        return 1.0
    table = UNITS[kind]
    if unit in table:
        return table[unit]
    if kind == "angle" and unit.startswith("counts:"):
        return _counts(unit[len("counts:"):], where)
    if kind == "velocity" and unit.startswith("counts:") and unit.endswith("/s"):
        return _counts(unit[len("counts:"):-2], where)
    if unit == "counts":
        raise InputError(f"{where}: unit 'counts' needs the counts per revolution, e.g. 'counts:16777216' for 24 bits")
    choices = ", ".join(list(table) + (["counts:N"] if kind == "angle" else []))
    raise InputError(f"{where}: unknown {kind} unit {unit!r}; expected one of {choices}")


def to_si(signal: str, unit: str | None, values):
    """Convert raw ``values`` in ``unit`` into SI."""
    return values * unit_factor(signal, unit)


def from_si(signal: str, unit: str | None, values):
    """Convert SI ``values`` into ``unit`` (inverse of :func:`to_si`)."""
    return values / unit_factor(signal, unit)
