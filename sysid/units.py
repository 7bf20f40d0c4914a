"""Unit parsing and conversion to SI for log columns.

Units by kind: time ``s ms us ns datetime`` (ISO 8601
text, read as integer nanoseconds); angle ``rad deg rev counts:N`` (N counts
per revolution); torque ``Nm mNm``, and ``A`` for a motor current standing for a
torque (``tau_m``, ``r``, ``tau_ref``: :data:`CURRENT_SIGNALS`); angular velocity
``rad/s deg/s rev/s rpm`` and ``counts:N/s``. Every factor multiplies a raw value
into SI; a current's factor is 1 here (the torque constant is the log reader's).
"""

from __future__ import annotations

import math

from .errors import InputError

__all__ = ["SIGNAL_KIND", "UNITS", "CURRENT_SIGNALS", "CURRENT_UNIT", "PARAMETER_UNITS", "parameter_units",
           "unit_factor", "to_si", "from_si"]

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

#: ``datetime`` stamps (ISO 8601 text) have no scale: :func:`sysid.logs.read_log` parses them.
_TIME = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9, "datetime": None}
_ANGLE = {"rad": 1.0, "deg": math.pi / 180.0, "rev": 2.0 * math.pi}
_TORQUE = {"Nm": 1.0, "mNm": 1e-3}
_VELOCITY = {"rad/s": 1.0, "deg/s": math.pi / 180.0, "rev/s": 2.0 * math.pi, "rpm": 2.0 * math.pi / 60.0}

#: Signals that may be logged as a motor current [A] standing for a torque.
CURRENT_SIGNALS = ("tau_m", "r", "tau_ref")
#: The unit of a motor current.
CURRENT_UNIT = "A"

#: Units of the two-mass parameters (and the delay, the gear ratio) in SI.
PARAMETER_UNITS = {
    "J_M": "kg m^2",
    "J_L": "kg m^2",
    "D_M": "N m s/rad",
    "D_L": "N m s/rad",
    "K": "N m/rad",
    "delay": "s",
    "R": "-",
}
#: Parameters whose unit carries the torque's (all but the delay and R).
_TORQUE_SCALED = ("J_M", "J_L", "D_M", "D_L", "K")


def parameter_units(per_amp: bool = False) -> dict:
    """Units of the parameters; with ``per_amp`` (torque logged as a current without a torque
    constant, K_t = 1) the torque-scaled ones read ``... per N m/A``."""
    if not per_amp:
        return dict(PARAMETER_UNITS)
    return {k: f"{u} per N m/A" if k in _TORQUE_SCALED else u for k, u in PARAMETER_UNITS.items()}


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
    """Factor that turns a value in ``unit`` into SI for ``signal`` (None for ``datetime``: ISO 8601
    stamps have no scale, the log reader parses them).

    ``where`` prefixes the error message (e.g. the file and the map entry).
    """
    where = where or f"signal {signal}"
    kind = SIGNAL_KIND.get(signal)
    if kind is None:
        raise InputError(f"{where}: unknown signal {signal!r}; expected one of {', '.join(SIGNAL_KIND)}")
    if unit is None or unit == "":
        return 1.0
    table = UNITS[kind]
    if unit == CURRENT_UNIT and kind == "torque":
        if signal in CURRENT_SIGNALS:
            return 1.0
        raise InputError(
            f"{where}: unit 'A' (a motor current) applies to {', '.join(CURRENT_SIGNALS)}, not to {signal}; "
            f"expected one of {', '.join(table)}"
        )
    if unit in table:
        return table[unit]
    if kind == "angle" and unit.startswith("counts:"):
        return _counts(unit[len("counts:"):], where)
    if kind == "velocity" and unit.startswith("counts:") and unit.endswith("/s"):
        return _counts(unit[len("counts:"):-2], where)
    if unit == "counts":
        raise InputError(f"{where}: unit 'counts' needs the counts per revolution, e.g. 'counts:16777216' for 24 bits")
    extra = ["counts:N"] if kind == "angle" else ([CURRENT_UNIT] if signal in CURRENT_SIGNALS else [])
    choices = ", ".join(list(table) + extra)
    raise InputError(f"{where}: unknown {kind} unit {unit!r}; expected one of {choices}")


def _scale(signal: str, unit: str | None) -> float:
    factor = unit_factor(signal, unit)
    if factor is None:
        raise InputError(f"signal {signal}: unit {unit!r} has no scale (ISO 8601 stamps are parsed by the log reader)")
    return factor


def to_si(signal: str, unit: str | None, values):
    """Convert raw ``values`` in ``unit`` into SI."""
    return values * _scale(signal, unit)


def from_si(signal: str, unit: str | None, values):
    """Convert SI ``values`` into ``unit`` (inverse of :func:`to_si`)."""
    return values / _scale(signal, unit)
