"""Does a log follow the model's conventions? Signs, gear ratio, time unit, torque unit.

The two-mass model takes ``theta_l`` to turn with ``theta_m / R`` (the torsion is
``theta_m / R - theta_l``), ``tau_s`` to grow with the torsion and ``tau_m`` to accelerate
the motor forwards. Real loggers often count one encoder the other way or log a current
instead of a torque; these checks read that from the data and say which signal runs
against the convention and how to map it the other way (``--map SIGNAL=-COLUMN``). They
only ever report: nothing here changes a log. See docs/log-conventions.md.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from .excitation import excited_lines, line_power
from .logs import Log
from .longfft import irfft, rfft
from .units import CURRENT_UNIT, UNITS

__all__ = [
    "TravelRatio",
    "SignCheck",
    "travel_ratio",
    "sign_checks",
    "gear_ratio_note",
    "time_unit_note",
    "current_note",
    "closed_loop_note",
    "log_notes",
    "logs_notes",
    "reference_candidates",
    "reference_hint",
    "LOW_HZ",
    "RATIO_TOLERANCE",
]

#: Upper edge of the "low frequency" band [Hz] where a joint moves as one rigid body
#: (well below the first anti-resonance of robot joints and motor benches).
LOW_HZ = 2.0
#: Least |correlation| of the low-passed angles for the joint to count as moving.
MOVING_CORRELATION = 0.95
#: Relative disagreement between the travel ratio and the given gear ratio that is reported.
RATIO_TOLERANCE = 0.05
#: Share of the lines that must agree for an FRF sign test to decide (and 1 - it to decide the other way).
_MAJORITY = 0.75
#: Fewest excited lines for the FRF sign tests (a majority of one or two lines says little).
_MIN_LINES = 4
#: Sample rates [Hz] a controller's log plausibly has (LARA8 robot logs 250-500 Hz, drives and
#: benches 1-20 kHz); outside, the time column's unit is named (a column in ms read as s).
_PLAUSIBLE_FS = (10.0, 1e5)
_LIKELY_FS = (10.0, 1e5)


@dataclass(frozen=True)
class TravelRatio:
    """Motor against load angle travel where the joint moves.

    Attributes
    ----------
    ratio : float
        Least-squares slope of the low-passed ``theta_m`` on the low-passed ``theta_l`` [-]:
        the gear ratio the data show, negative when the encoders count opposite ways.
    correlation : float
        Correlation of the two low-passed angles (near +-1 when the joint moves).
    motor_travel, load_travel : float
        Range of the low-passed angles [rad].
    band_hz : float
        Upper edge of the low-pass [Hz].
    moving : bool
        Whether the joint moved enough for the ratio to mean something.
    """

    ratio: float
    correlation: float
    motor_travel: float
    load_travel: float
    band_hz: float
    moving: bool

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class SignCheck:
    """A signal the data show running against the model's convention.

    Attributes
    ----------
    signal : str
        The canonical signal to flip (``theta_l``, ``theta_m``, ``tau_m`` or ``tau_s``).
    evidence : str
        What the data show.
    flip : str
        The ``--map`` entry that flips it.
    alternative : str
        Another entry that would also restore the convention, when the data cannot tell
        which one counts the other way (empty otherwise).
    """

    signal: str
    evidence: str
    flip: str
    alternative: str = ""

    def to_dict(self) -> dict:
        return {**asdict(self), "message": self.message}

    @property
    def message(self) -> str:
        alt = f" (or, if it is the other signal that counts the other way, {self.alternative})" if self.alternative else ""
        return f"sign: {self.evidence}; flip {self.signal} with {self.flip}{alt}"


def _low_passed(x: np.ndarray, dt: float, f_cut: float) -> np.ndarray:
    """``x`` without its mean and without content above ``f_cut`` [Hz]; ``x`` (n,) or signals in
    rows (k, n), each on its own.

    Zero-phase, by FFT, with the gain of a second-order Butterworth low-pass run forwards and
    backwards, ``1 / (1 + (f / f_cut)^4)``: the straight line through the end samples is taken out
    first (so that the record wraps around without a step) and put back after. Written with an FFT
    (:mod:`sysid.longfft`, whose rows of a long record go to threads of their own) rather than
    scipy.signal, whose import alone takes longer than these checks.
    """
    x = np.asarray(x, dtype=float)
    n = x.shape[-1]
    if n < 16 or f_cut * 2.0 * dt >= 1.0:
        return x - np.mean(x, axis=-1, keepdims=True)
    # the same operations as x[0] + (x[-1] - x[0]) * arange(n) / (n - 1), in place: on a long
    # record every fresh temporary costs its page faults
    line = np.broadcast_to(np.arange(n, dtype=float), x.shape).copy()
    line *= (x[..., -1] - x[..., 0])[..., None]
    line /= n - 1
    line += x[..., :1]
    return _filtered_about(x, line, dt, f_cut)


def _filtered_about(x: np.ndarray, line: np.ndarray, dt: float, f_cut: float) -> np.ndarray:
    """``x - line`` through the gain ``1 / (1 + (f / f_cut)^4)``, ``line`` put back, the mean out."""
    n = x.shape[-1]
    spec = rfft(np.subtract(x, line))
    f = np.fft.rfftfreq(n, dt)
    f /= f_cut
    f **= 4
    f += 1.0
    spec /= f
    del f
    y = irfft(spec, n)
    del spec
    y += line
    y -= np.mean(y, axis=-1, keepdims=True)
    return y


#: The rate, in multiples of the checks' band, at which :func:`_low_band` looks at a long record.
CHECK_RATE = 500.0


def _low_band(x: np.ndarray, dt: float, f_cut: float) -> np.ndarray:
    """``x`` (n,) or rows (k, n) as :func:`_low_passed` gives them, at a lower rate where the record
    is long: the straight line through the end samples taken out (so that the record wraps around
    without a step, as there) from means over blocks of ``q`` samples (``1 / (q dt)`` at least
    :data:`CHECK_RATE` times ``f_cut``) and put back after the low-pass.
    What the checks take from them, on a 600 s log at 10 kHz: the travel ratio and correlation
    within 1e-8 of the full rate's, the travel ranges within 4e-6, in 0.065 s instead of 1.5 s
    (two FFTs of the whole record per signal were most of what the checks took). The rows are
    the low-passed signals at the new sample interval ``q dt``. ``x`` may be a list of 1-D signals of
    one length, the rows: then only their block means are stacked, not the records."""
    rows = list(x) if isinstance(x, (list, tuple)) else None
    if rows is None:
        x = np.asarray(x, dtype=float)
    n = len(rows[0]) if rows is not None else x.shape[-1]
    q = max(1, int(1.0 / (dt * CHECK_RATE * f_cut)))
    if q == 1 or n < 16 * q:
        return _low_passed(np.stack(rows) if rows is not None else x, dt, f_cut)
    m = n // q
    centers = np.arange(m) * q + (q - 1) / 2.0  # the line's mean over a block is its value there
    if rows is not None:  # row by row, the same operations as on the stacked rows
        first = np.array([[float(r[0])] for r in rows])
        last = np.array([[float(r[-1])] for r in rows])
        line = first + (last - first) / (n - 1) * centers
        means = np.stack([np.asarray(r[: m * q], dtype=float).reshape(m, q).mean(axis=-1) for r in rows])
    else:
        line = x[..., :1] + (x[..., -1:] - x[..., :1]) / (n - 1) * centers
        means = x[..., : m * q].reshape(x.shape[:-1] + (m, q)).mean(axis=-1)
    return _filtered_about(means, line, dt * q, f_cut)


def _band(log: Log) -> float:
    return min(LOW_HZ, 0.05 * log.fs)


def travel_ratio(log: Log) -> TravelRatio | None:
    """The motor/load travel ratio of a log with both angles (None without them)."""
    if not log.has("theta_m", "theta_l"):
        return None
    f_cut = _band(log)
    m, lo = _low_band([log.signal("theta_m"), log.signal("theta_l")], log.dt, f_cut)
    mm, ll = float(np.dot(m, m)), float(np.dot(lo, lo))
    if mm <= 0 or ll <= 0:
        return TravelRatio(math.nan, 0.0, float(np.ptp(m)), float(np.ptp(lo)), f_cut, False)
    ml = float(np.dot(m, lo))
    corr = ml / math.sqrt(mm * ll)
    return TravelRatio(ml / ll, corr, float(np.ptp(m)), float(np.ptp(lo)), f_cut, abs(corr) >= MOVING_CORRELATION)


def gear_ratio_note(travel: TravelRatio | None, R: float | None) -> str | None:
    """A warning when the joint moves at a travel ratio other than the given gear ratio."""
    if travel is None or not travel.moving or R is None or not travel.ratio == travel.ratio:
        return None
    r = abs(travel.ratio)
    if abs(r / R - 1.0) <= RATIO_TOLERANCE:
        return None
    return (f"gear ratio: the motor angle travels {r:.4g} times the load angle "
            f"({travel.motor_travel:.4g} against {travel.load_travel:.4g} rad below {travel.band_hz:g} Hz), "
            f"but R = {R:g} was given; check the gear ratio (--gear-ratio, [experiment] R) and the encoders' units")


def _flip(log: Log, name: str) -> str:
    return f"--map {name}={log.sources[name].flipped().spec()}"


def _lowest_lines_sign(G_m: np.ndarray, G_l: np.ndarray, R: float) -> int:
    """+1 / -1 when ``R G_l / G_m`` at the two lowest lines looks like the rigid-body ratio
    ``+-K / (K - J_L w^2)`` (magnitude near 1 and not falling with frequency), else 0."""
    if G_m.size < 2:
        return 0
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = R * G_l[:2] / G_m[:2]
    a1, a2 = np.abs(rho)
    if not (np.all(np.isfinite(rho)) and 0.5 <= a1 <= 2.0 and a2 >= 0.95 * a1):
        return 0
    if abs(rho[0].imag) > abs(rho[0].real):
        return 0
    return 1 if rho[0].real > 0 else -1


def _majority(values: np.ndarray) -> int:
    """+1 when most values are positive, -1 when most are negative, 0 when undecided."""
    values = values[np.isfinite(values)]
    if values.size == 0:
        return 0
    share = float(np.mean(values > 0))
    return 1 if share >= _MAJORITY else (-1 if share <= 1.0 - _MAJORITY else 0)


def _rigid_lines(cols: dict, R: float) -> np.ndarray:
    """Indices of the lowest lines where the joint moves as one body: ``|R theta_l / theta_m|`` near 1
    from the lowest line up (just the lowest three without ``theta_l``). There the motor is a mass,
    ``theta_m / tau_m = -1 / (J w^2)``, before any delay or current loop turns the phase much."""
    G_m = cols["theta_m"]
    if "theta_l" not in cols:
        return np.arange(min(3, G_m.size))
    with np.errstate(divide="ignore", invalid="ignore"):
        a = np.abs(R * cols["theta_l"] / G_m)
    ok = (a >= 0.7) & (a <= 1.4)
    n = int(np.argmin(ok)) if not ok.all() else ok.size
    return np.arange(n)


def _motor_follows_torque(cols: dict, R: float) -> int:
    """+1 when ``tau_m`` accelerates the motor forwards at the rigid-body lines, -1 when backwards."""
    idx = _rigid_lines(cols, R)
    if idx.size == 0:
        return 0
    g = cols["theta_m"][idx]
    score = float(np.mean(-g.real / np.abs(g)))  # +1: exactly the mass line
    return 1 if score > 0.5 else (-1 if score < -0.5 else 0)


def _frf_columns(frf, names) -> dict:
    """The FRF columns, when the FRF is a plant's: measured with an excitation (a multisine, or the
    reference ``r``), not the response to the controller's own torque (that shows the controller)."""
    meta = getattr(frf, "meta", {}) or {}
    if (frf.method != "closed-loop" and "samples_per_period" not in meta) or len(frf.f) < _MIN_LINES:
        return {}
    return {o: np.asarray(frf.G)[:, j] for j, o in enumerate(frf.outputs) if o in names}


def sign_checks(log: Log, R: float | None = None, frf=None, travel: TravelRatio | None = None) -> tuple:
    """The mapped signals of ``log`` that run against the model's sign convention.

    Parameters
    ----------
    log : Log
    R : float, optional
        Gear ratio (default the sidecar's; the sign tests need only its sign, > 0).
    frf : sysid.frf_data.FRFData, optional
        The FRFs from ``tau_m`` of this log's experiment; they add the test against ``tau_m`` (at
        the lowest lines, where the joint moves as one body, the motor is a mass:
        ``theta_m / tau_m`` is near ``-1 / (J w^2)``), the torque sensor's test at every line and,
        where the angles hardly move at low frequency, the load's sign from the lowest lines.
    travel : TravelRatio, optional
        :func:`travel_ratio` of the log, when already computed.

    Returns
    -------
    tuple of SignCheck
    """
    R = R if R is not None else (log.gear_ratio or 1.0)
    out: list[SignCheck] = []
    travel = travel if travel is not None else travel_ratio(log)
    cols = _frf_columns(frf, ("theta_m", "theta_l", "tau_s")) if frf is not None else {}
    s_ml, how = 0, ""
    if travel is not None and travel.moving:
        s_ml = 1 if travel.ratio > 0 else -1
        how = (f"the motor/load travel ratio is {travel.ratio:.4g} below {travel.band_hz:g} Hz "
               f"(correlation {travel.correlation:.3f})")
    elif "theta_m" in cols and "theta_l" in cols and log.has("theta_m", "theta_l"):
        s_ml = _lowest_lines_sign(cols["theta_m"], cols["theta_l"], R)
        rho = R * cols["theta_l"][0] / cols["theta_m"][0] if s_ml else 0
        how = f"R theta_l / theta_m at the lowest line ({frf.f[0]:.4g} Hz) is {rho.real:.3g}" if s_ml else ""
    s_mt = 0
    if "theta_m" in cols and log.has("tau_m", "theta_m"):
        s_mt = _motor_follows_torque(cols, R)
    if s_ml < 0:
        ev = f"theta_l runs against theta_m / R: {how}"
        if s_mt > 0:
            out.append(SignCheck("theta_l", ev + "; theta_m follows tau_m", _flip(log, "theta_l")))
        elif s_mt < 0:
            out.append(SignCheck("theta_m", ev + "; theta_m also runs against tau_m (the torque decelerates "
                                 "the motor at the lowest lines), theta_l follows tau_m", _flip(log, "theta_m")))
        else:
            out.append(SignCheck("theta_l", ev, _flip(log, "theta_l"), _flip(log, "theta_m")))
    elif s_mt < 0 and log.has("tau_m"):
        ev = ("theta_m runs against tau_m (the torque decelerates the motor at the lowest lines, where the joint "
              "moves as one body)" + (", theta_l with it" if s_ml > 0 else ""))
        alt = _flip(log, "theta_m") + (" and " + _flip(log, "theta_l") if log.has("theta_l") else "")
        out.append(SignCheck("tau_m", ev, _flip(log, "tau_m"), alt))
    # the torsion's sign needs to know which angle is the flipped one
    load_sign = -1 if (s_ml < 0 and s_mt > 0) else 1
    motor_sign = -1 if (s_ml < 0 and s_mt < 0) else 1
    if (log.has("tau_s", "theta_m", "theta_l") and log.tau_s_kind == "sensor" and s_ml != 0
            and not (s_ml < 0 and s_mt == 0)):
        s_ts = _torque_sign(log, R, motor_sign, load_sign, cols)
        if s_ts < 0:
            out.append(SignCheck("tau_s", "tau_s runs against the torsion theta_m / R - theta_l", _flip(log, "tau_s")))
    return tuple(out)


def _torque_sign(log: Log, R: float, motor_sign: int, load_sign: int, cols: dict) -> int:
    """Sign of ``tau_s`` against the torsion (the angles' signs corrected as found): from the FRFs
    (``tau_s / torsion`` is about K + j w D, its real part positive at every line, and the input's
    delay cancels in the ratio), else from the low-passed signals when they correlate."""
    if {"theta_m", "theta_l", "tau_s"} <= set(cols):
        with np.errstate(divide="ignore", invalid="ignore"):
            k = cols["tau_s"] / (motor_sign * cols["theta_m"] / R - load_sign * cols["theta_l"])
        return _majority(k.real)
    f_cut = _band(log)
    dth, ts = _low_band([motor_sign * log.signal("theta_m") / R - load_sign * log.signal("theta_l"),
                         log.signal("tau_s")], log.dt, f_cut)
    den = math.sqrt(float(np.dot(dth, dth)) * float(np.dot(ts, ts)))
    corr = float(np.dot(dth, ts)) / den if den > 0 else 0.0
    return 1 if corr >= 0.9 else (-1 if corr <= -0.9 else 0)


def time_unit_note(log: Log) -> str | None:
    """A warning when the time column's unit gives an implausible sample rate, naming the likely unit."""
    src = log.sources.get("t")
    fs = log.fs
    if src is None or _PLAUSIBLE_FS[0] <= fs <= _PLAUSIBLE_FS[1]:
        return None
    scales = {u: f for u, f in UNITS["time"].items() if isinstance(f, (int, float))}  # stamps have no scale
    given = scales.get(src.unit or "s")
    if given is None:
        return None
    best = None
    for unit, factor in scales.items():
        rate = fs * given / factor  # the rate if the column's numbers were in this unit
        if _LIKELY_FS[0] <= rate <= _LIKELY_FS[1]:
            score = abs(math.log10(rate / 1e3)) - (1.0 if src.column.lower().endswith(unit) else 0.0)
            if best is None or score < best[0]:
                best = (score, unit, rate)
    what = f"time column {src.column!r}" + (f" in {src.unit}" if src.unit else " without a unit (read as s)")
    hint = (f"; if it is in {best[1]} ({best[2]:.6g} Hz), map it with --map t={src.column}:{best[1]}"
            if best is not None else "; check its unit")
    return f"{what} gives a sample rate of {fs:.6g} Hz, which no controller logs at{hint}"


def current_note(log: Log) -> str | None:
    """What a torque logged as a current means for the results."""
    cur = log.current_signals
    if not cur:
        kt = log.torque_constant_unused
        if kt is None:
            return None
        return (f"a torque constant K_t = {kt:g} N m/A is given (--torque-constant or [experiment] torque_constant), "
                "but no signal is mapped in A: it scales nothing (map a current with its unit, e.g. --map tau_m=iq:A)")
    notes = []
    if log.torque_constant is None and not log.per_amp:
        notes.append(f"{', '.join(cur)} logged in A without a torque constant (K_t = 1) while tau_m is a torque; "
                     "give --torque-constant KT [N m/A] (or [experiment] torque_constant) to compare them")
    elif log.torque_constant is None:
        note = (f"{', '.join(cur)} logged in A without a torque constant: K_t = 1, so inertias, damping and "
                "stiffness are per N m/A; give --torque-constant KT [N m/A] (or [experiment] torque_constant) "
                "for SI values")
        if log.has("tau_s") and (log.sources["tau_s"].unit or "") != CURRENT_UNIT:
            note += "; tau_s is a torque [N m] while tau_m is per A, so the torque-sensor FRF mixes units"
        notes.append(note)
    if "tau_m" in cur and "tau_m" not in log.table("experiment"):
        notes.append("tau_m is a current in A, often the measured one: if it is not the held command, declare "
                     '[experiment] tau_m = "measured" in the sidecar (the fit\'s model follows it)')
    return "; ".join(notes) or None


#: Sidecar tables the tool reads, and the keys of ``[experiment]`` that change what it computes:
#: a table or key that is one typo away from one of them (and is none itself) is named.
SIDECAR_TABLES = ("experiment", "signals", "excitation", "controller", "disturbance", "provenance", "truth")
EXPERIMENT_KEYS = ("R", "gear_ratio", "fs", "torque_constant", "tau_m", "tau_s", "joint")
#: Other keys of ``[experiment]`` the tool or its simulator writes (never named as typos).
EXPERIMENT_OTHER = ("robot", "date", "vendor", "amplitude", "cycles", "duration", "log_resolution", "period",
                    "samples", "scenario", "seed", "sweep", "synthetic", "triangular", "angle", "kind", "range", "speeds",
                    "columns")


def sidecar_note(log: Log) -> str | None:
    """Tables and ``[experiment]`` keys of the sidecar that look like typos of ones the tool reads
    (``[signal]``, ``Rr = 101``): they are ignored, and the analysis runs without them."""
    import difflib

    meta = log.meta if isinstance(log.meta, dict) else {}
    typos = []
    for name in meta:
        if name not in SIDECAR_TABLES:
            near = difflib.get_close_matches(name, SIDECAR_TABLES, n=1, cutoff=0.75)
            if near:
                typos.append(f"[{name}] (did you mean [{near[0]}]?)")
    exp = meta.get("experiment") if isinstance(meta.get("experiment"), dict) else {}
    for key in exp:
        if key not in EXPERIMENT_KEYS and key not in EXPERIMENT_OTHER:
            near = difflib.get_close_matches(key, EXPERIMENT_KEYS, n=1, cutoff=0.6)
            if near:
                typos.append(f"[experiment] {key} (did you mean {near[0]}?)")
    if not typos:
        return None
    return f"{log.sidecar_name}: {', '.join(typos)} not read: ignored"


def closed_loop_note(log: Log) -> str | None:
    """A closed-loop log with no excitation (a ``[controller]`` table, no ``[excitation]``, no
    ``r``): an FRF of it is the controller's loop's, not the joint's, and sysid evaluate is its use."""
    if not log.table("controller") or log.table("excitation") or log.has("r"):
        return None
    return ("a closed-loop log ([controller] table) with no excitation ([excitation] table or r): its FRF is of "
            "the loop's response to the disturbance and noise, not the joint's; it is for sysid evaluate "
            "(identify the joint from a multisine log)")


def log_notes(log: Log, R: float | None = None, frf=None, travel: TravelRatio | None = None) -> tuple:
    """Every convention remark on one log (strings), for ``info``, ``frf`` and ``fit`` (with ``frf``,
    the FRF of the log: then also whether the log holds an identification experiment at all)."""
    R = R if R is not None else log.gear_ratio
    travel = travel if travel is not None else travel_ratio(log)
    notes = [sidecar_note(log), closed_loop_note(log) if frf is not None else None, time_unit_note(log),
             gear_ratio_note(travel, R), current_note(log)]
    notes += [c.message for c in sign_checks(log, R, frf, travel)]
    return tuple(n for n in notes if n)


def logs_notes(logs, R: float | None = None, frf=None) -> tuple:
    """:func:`log_notes` of several logs of one experiment, each remark once (with the file's
    name when there are several logs)."""
    logs = list(logs)
    out: list[str] = []
    for lg in logs:
        for note in log_notes(lg, R, frf):
            text = f"{lg.path.name}: {note}" if len(logs) > 1 else note
            if text not in out:
                out.append(text)
    return tuple(out)


#: Parts of a column name that suggest a commanded value (a reference, a set point).
_REFERENCE_WORDS = ("ref", "cmd", "command", "target", "set", "des", "demand")
#: The torque has "content at every line" when this many times the excited lines stand above its noise.
_EVERYWHERE = 3


def _bins(frf) -> np.ndarray | None:
    meta = frf.meta or {}
    n_per, fs = meta.get("samples_per_period"), meta.get("fs")
    if not n_per or not fs:
        return None
    return np.rint(np.asarray(frf.f) * n_per / fs).astype(np.int64)


def _torque_everywhere(log: Log, frf) -> tuple[int, int] | None:
    """(bins above the noise, bins) of ``tau_m`` when it has content far beyond the excited lines."""
    meta = frf.meta or {}
    bins = _bins(frf)
    if bins is None or log.has("r") or meta.get("excitation_signal") != "tau_m" or not log.has("tau_m"):
        return None
    power, floor = line_power(log.signal("tau_m"), int(meta["samples_per_period"]))
    above = int(np.count_nonzero(power > 100.0 * floor))
    return (above, int(power.size)) if above >= _EVERYWHERE * bins.size else None


def reference_candidates(log: Log, frf) -> list[str]:
    """Unmapped columns whose names suggest a commanded reference, when the FRF's excitation is a
    ``tau_m`` with content at every line (empty otherwise: nothing to read)."""
    if _torque_everywhere(log, frf) is None:
        return []
    used = {src.column for src in log.sources.values()}
    return [c for c in log.columns if c not in used and any(w in c.lower() for w in _REFERENCE_WORDS)][:12]


def reference_hint(log: Log, frf, columns: dict) -> str | None:
    """Suggest ``--map r=COLUMN`` when ``tau_m`` has content at every line and one of ``columns``
    (raw values of the candidates) carries exactly the excited lines, as a commanded reference does."""
    seen = _torque_everywhere(log, frf)
    if seen is None:
        return None
    bins = _bins(frf)
    n_per = int(frf.meta["samples_per_period"])
    unit = log.sources["tau_m"].unit
    for name, x in columns.items():
        k = excited_lines(x, n_per)
        if k.size and np.isin(bins, k).all() and k.size <= 1.5 * bins.size:
            return (f"tau_m has content above its noise at {seen[0]} of {seen[1]} lines, not only at the "
                    f"{bins.size} excited ones (a measured torque or current inside a loop); column {name!r} "
                    f"carries the excited lines like a commanded reference: map it with "
                    f"--map r={name}{':' + unit if unit else ''} (the FRF is then taken against r, "
                    "free of the input's noise)")
    return None
