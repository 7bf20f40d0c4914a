"""What is in a log: a pure summary of a :class:`sysid.logs.Log` (``sysid info``).

:func:`summarize_log` takes a log already read and returns a frozen
:class:`LogInfo` (``.to_dict()`` for JSON). Printing is the command line's job.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .conventions import log_notes, travel_ratio
from .errors import InputError
from .excitation import Multisine, detect_period, guess_grid
from .logs import Log

__all__ = ["SignalSummary", "MultisineSummary", "LogInfo", "summarize_log", "guess_spacing"]


@dataclass(frozen=True)
class SignalSummary:
    """Range and level of one canonical signal (SI units of the signal)."""

    name: str
    column: str
    unit: str | None
    min: float
    max: float
    mean: float
    rms: float


@dataclass(frozen=True)
class MultisineSummary:
    """The periodic excitation of a log.

    Attributes
    ----------
    source : str
        ``"sidecar"`` (from ``[excitation]``) or ``"detected"`` (from the signal).
    signal : str
        The logged signal carrying the multisine.
    samples_per_period : int
    period : float
        Period [s].
    periods_in_log : float
        Rows divided by the period (need not be whole).
    n_lines : int
    f_min, f_max : float
        Lowest and highest excited frequency [Hz].
    grid : str
        ``full | odd | random-odd`` (a guess when detected).
    spacing : str
        ``linear | log | irregular`` (a guess from the lines).
    lines : tuple of int
        Excited bins (frequency ``k / period``).
    realizations, transient_periods, periods : int or None
        From the sidecar when it says.
    """

    source: str
    signal: str
    samples_per_period: int
    period: float
    periods_in_log: float
    n_lines: int
    f_min: float
    f_max: float
    grid: str
    spacing: str
    lines: tuple
    realizations: int | None = None
    transient_periods: int | None = None
    periods: int | None = None


@dataclass(frozen=True)
class LogInfo:
    """Summary of a log.

    Attributes
    ----------
    file : str
    rows : int
        Samples in the file.
    columns : int
        Columns in the file (mapped or not).
    duration : float
        [s], first to last sample plus one period.
    fs : float
        Nominal sample rate [Hz]: declared, else from the line fit of stamp time against clock slot.
    dt : float
        Nominal sample period [s].
    dt_fit, dt_se : float
        The line fit's period and its standard error [s].
    fs_declared : float or None
        The rate declared by ``--fs`` or ``[experiment] fs`` [Hz].
    jitter_max, jitter_std : float
        Largest and standard deviation of the stamps' distance from the reconstructed clock, relative
        to ``dt``.
    slots : int
        Slots of the clock from the first to the last sample.
    dropped_samples : int
        Empty slots (samples the logger dropped).
    longest_dropped_run : int
        Longest run of consecutive empty slots.
    longest_dropped_run_at : float or None
        Clock time of that run's first empty slot [s] (None when nothing was dropped).
    double_stamps : int
        Slots that hold two stamps when each stamp goes to its nearest slot (a late stamp followed by
        an early one; the late one is given the empty slot before).
    ambiguous_stamps : int
        Samples left out because their stamps could not tell their slot (counted in
        ``dropped_samples``).
    signals : tuple of SignalSummary
    tables : tuple of str
        Sidecar tables present.
    sidecar : str or None
    gear_ratio : float or None
    multisine : MultisineSummary or None
    notes : tuple of str
        Remarks (e.g. sidecar and log disagree, a signal against the sign convention, a gear ratio
        the data contradict: :func:`sysid.conventions.log_notes`).
    travel : dict or None
        Motor/load angle travel (:class:`sysid.conventions.TravelRatio` as a dict) when both angles
        are logged.
    torque_unit : str
        ``""`` for torques in N m; otherwise what the torque signals are (a current in A, with or
        without a torque constant).
    """

    file: str
    rows: int
    columns: int
    duration: float
    fs: float
    dt: float
    jitter_max: float
    jitter_std: float
    signals: tuple
    tables: tuple
    sidecar: str | None
    gear_ratio: float | None
    multisine: MultisineSummary | None
    notes: tuple = field(default_factory=tuple)
    dt_fit: float | None = None
    dt_se: float | None = None
    fs_declared: float | None = None
    slots: int = 0
    dropped_samples: int = 0
    longest_dropped_run: int = 0
    longest_dropped_run_at: float | None = None
    double_stamps: int = 0
    ambiguous_stamps: int = 0
    travel: dict | None = None
    torque_unit: str = ""

    def to_dict(self) -> dict:
        """Plain dict (lists, floats, None) for JSON."""
        d = asdict(self)
        d["signals"] = [asdict(s) for s in self.signals]
        d["tables"] = list(self.tables)
        d["notes"] = list(self.notes)
        if self.multisine is not None:
            d["multisine"]["lines"] = list(self.multisine.lines)
        return d


def guess_spacing(lines) -> str:
    """``"linear"`` (even steps, odd-grid gaps allowed), ``"log"`` (steps growing with
    frequency) or ``"irregular"``, from excited bins."""
    k = np.asarray(lines, dtype=float)
    if k.size < 3:
        return "linear"
    d = np.diff(k)
    base = float(np.min(d))
    # random-odd grids leave out lines: steps of 1x, 2x or 3x the base are still linear
    if np.all(d <= 3 * base + 1e-9) and np.allclose(d / base, np.round(d / base)):
        return "linear"
    # log spacing: in the upper half the steps grow in proportion to frequency
    q = max(1, d.size // 4)
    d_hi, d_mid = float(np.mean(d[-q:])), float(np.mean(d[-2 * q : -q])) if d.size >= 2 * q else float(d[0])
    k_hi, k_mid = float(np.mean(k[-q:])), float(np.mean(k[-2 * q - 1 : -q - 1]))
    if d_hi > 2 * base and math.log(d_hi / d_mid) > 0.5 * math.log(k_hi / k_mid):
        return "log"
    return "irregular"


def _signal_summaries(log: Log) -> tuple:
    out = []
    for name in log.data.columns:
        x = log.data[name].to_numpy()
        src = log.sources.get(name)
        out.append(
            SignalSummary(
                name=name,
                column=src.column if src is not None else name,
                unit=src.unit if src is not None else None,
                min=float(np.min(x)),
                max=float(np.max(x)),
                mean=float(np.mean(x)),
                rms=float(math.sqrt(np.mean(x * x))),
            )
        )
    return tuple(out)


def _int_or_none(table: dict, key: str):
    v = table.get(key)
    return int(v) if isinstance(v, int) and not isinstance(v, bool) else None


def _from_sidecar(log: Log, table: dict, notes: list) -> MultisineSummary:
    where = f"{log.meta_path.name if log.meta_path else 'sidecar'} [excitation]"
    ms = Multisine.from_table(table, where=where)
    signal = str(table.get("signal", "tau_m" if "tau_m" in log.data.columns else "r"))
    if abs(ms.fs * log.dt - 1.0) > 1e-3:
        notes.append(f"[excitation] fs = {ms.fs:g} Hz but the log is sampled at {log.fs:g} Hz")
    if signal not in log.data.columns:
        notes.append(f"[excitation] signal {signal!r} is not in the log")
    f = ms.f
    return MultisineSummary(
        source="sidecar",
        signal=signal,
        samples_per_period=ms.samples_per_period,
        period=ms.period,
        periods_in_log=len(log.data) / ms.samples_per_period,
        n_lines=int(ms.lines.size),
        f_min=float(f[0]),
        f_max=float(f[-1]),
        grid=ms.grid,
        spacing=guess_spacing(ms.lines),
        lines=tuple(int(k) for k in ms.lines),
        realizations=_int_or_none(table, "realizations"),
        transient_periods=_int_or_none(table, "transient_periods"),
        periods=_int_or_none(table, "periods"),
    )


def _detected(log: Log) -> MultisineSummary | None:
    for name in ("r", "tau_m"):
        if name not in log.data.columns:
            continue
        x = log.data[name].to_numpy()
        period, lines = detect_period(x, log.dt)
        if period is None or lines.size == 0:
            continue
        f = lines / (period * log.dt)
        return MultisineSummary(
            source="detected",
            signal=name,
            samples_per_period=int(period),
            period=float(period * log.dt),
            periods_in_log=len(x) / period,
            n_lines=int(lines.size),
            f_min=float(f[0]),
            f_max=float(f[-1]),
            grid=guess_grid(lines),
            spacing=guess_spacing(lines),
            lines=tuple(int(k) for k in lines),
        )
    return None


def _torque_unit(log: Log) -> str:
    cur = log.current_signals
    if not cur:
        return ""
    if log.torque_constant is not None:
        return f"{', '.join(cur)} in A times K_t = {log.torque_constant:g} N m/A"
    if not log.per_amp:
        return f"{', '.join(cur)} in A, no torque constant (K_t = 1)"
    return f"{', '.join(cur)} in A, no torque constant (K_t = 1): parameters per N m/A"


def summarize_log(log: Log, detect: bool = True, R: float | None = None) -> LogInfo:
    """Summarize a log: size, timing, signals, sidecar tables, multisine.

    Parameters
    ----------
    log : Log
        As returned by :func:`sysid.logs.read_log`.
    detect : bool
        Without an ``[excitation]`` sidecar table, look for a periodic
        excitation in ``r``, then ``tau_m`` (:func:`sysid.excitation.detect_period`).
    R : float, optional
        Gear ratio to check the data against (default the sidecar's).

    Raises
    ------
    InputError
        When the sidecar's ``[excitation]`` table is malformed.
    """
    notes: list[str] = []
    table = log.meta.get("excitation")
    multisine = None
    if isinstance(table, dict) and table.get("kind", "multisine") == "multisine":
        multisine = _from_sidecar(log, table, notes)
    elif table is not None and not isinstance(table, dict):
        raise InputError(f"{log.meta_path}: [excitation] must be a table")
    elif detect:
        multisine = _detected(log)
    clock = log.clock
    timing = {}
    if clock is not None:
        timing = dict(
            dt_fit=float(clock.period_fit), dt_se=float(clock.period_se), fs_declared=clock.declared_fs,
            slots=int(clock.n_slots), dropped_samples=int(clock.dropped), longest_dropped_run=int(clock.longest_gap),
            longest_dropped_run_at=(float(log.data["t"].iloc[clock.longest_gap_slot]) if clock.longest_gap else None),
            double_stamps=int(clock.double_stamps), ambiguous_stamps=clock.ambiguous,
        )
    else:
        timing = dict(dt_fit=float(log.dt), dt_se=0.0, slots=int(len(log.data)))
    R = R if R is not None else log.gear_ratio
    travel = travel_ratio(log)
    notes.extend(log_notes(log, R, travel=travel))
    return LogInfo(
        file=str(log.path),
        rows=int(log.samples),
        columns=int(log.n_columns),
        duration=float(log.duration),
        fs=float(log.fs),
        dt=float(log.dt),
        jitter_max=float(log.jitter),
        jitter_std=float(log.jitter_std),
        signals=_signal_summaries(log),
        tables=tuple(k for k, v in log.meta.items() if isinstance(v, dict)),
        sidecar=str(log.meta_path) if log.meta_path is not None else None,
        gear_ratio=R,
        multisine=multisine,
        notes=tuple(notes),
        **timing,
        travel=travel.to_dict() if travel is not None else None,
        torque_unit=_torque_unit(log),
    )
