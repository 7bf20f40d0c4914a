"""Reading experiment logs (CSV, gzip CSV, Parquet) into canonical SI signals.

A log has one row per sample. Columns are mapped to canonical signals
(:data:`sysid.units.SIGNAL_KIND`) by, in rising priority: a column already
named like the signal (taken as SI), the sidecar TOML's ``[signals]`` table,
and ``--map SIGNAL=[-]COLUMN[:UNIT]`` entries (a leading ``-`` negates the
column; ``{joint}`` in a column name is filled from the joint number). The
sidecar is ``LOG.toml`` next to the log unless a path is given. Reading never
changes the input file. The conventions these follow are in docs/log-conventions.md.
"""

from __future__ import annotations

import csv
import difflib
import gzip
import hashlib
import io
import threading
import tomllib
import warnings
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Iterable, Mapping, Sequence

import numpy as np
import pandas as pd

from .clock import SampleClock, reconstruct_clock, step_range
from .errors import InputError
from .units import CURRENT_UNIT, SIGNAL_KIND, unit_factor

__all__ = [
    "Log",
    "SignalSource",
    "parse_map",
    "sidecar_path",
    "read_sidecar",
    "read_log",
    "read_columns",
    "sha256_file",
    "MIN_SAMPLES",
]

#: Fewest rows a log may have.
MIN_SAMPLES = 16

_LOG_SUFFIXES = (".csv.gz", ".csv", ".parquet", ".pq")


@dataclass(frozen=True)
class SignalSource:
    """Where a canonical signal came from: column name and unit as given, and whether the
    column is negated (an encoder or a sensor that counts the other way)."""

    column: str
    unit: str | None = None
    negate: bool = False

    def describe(self) -> str:
        return ("-" if self.negate else "") + f"{self.column}" + (f" [{self.unit}]" if self.unit else "")

    def spec(self) -> str:
        """The ``[-]COLUMN[:UNIT]`` text of a ``--map`` entry."""
        return ("-" if self.negate else "") + self.column + (f":{self.unit}" if self.unit else "")

    def flipped(self) -> "SignalSource":
        """The same column with the opposite sign."""
        return replace(self, negate=not self.negate)


@dataclass(frozen=True)
class Log:
    """A log read into SI units.

    Attributes
    ----------
    path : Path
        The file read.
    data : pandas.DataFrame
        Canonical signals in SI (``t`` in s, angles in rad, torques in N m), one row per slot of the
        reconstructed sample clock: ``t`` is the slot's clock time, and a slot without a sample
        (a dropped sample, ``present`` False) holds values interpolated from its neighbours.
    sources : dict
        Signal name -> :class:`SignalSource` it was read from.
    meta : dict
        The sidecar TOML (all tables, ``[signals]`` included), empty if none.
    meta_path : Path or None
        The sidecar read, if any.
    dt : float
        Nominal sample period [s]: the declared ``1/fs``, else the slope of the robust line of
        stamp time against clock slot (:func:`sysid.clock.reconstruct_clock`).
    jitter : float
        Largest distance of a stamp from its slot's clock time, relative to ``dt``.
    jitter_std : float
        Standard deviation of the stamps about the clock, relative to ``dt``.
    sha256 : str
        SHA-256 of the file's bytes.
    n_columns : int
        Columns in the file (mapped or not).
    torque_constant : float or None
        K_t [N m/A] applied to the signals logged as a motor current (unit ``A``); None when
        none is or when it was not given (then K_t = 1: see :attr:`per_amp`).
    torque_constant_unused : float or None
        A K_t given (``--torque-constant`` or ``[experiment] torque_constant``) for a log with no
        signal in A: it scales nothing (:func:`sysid.conventions.current_note` says so).
    joint : int or None
        The joint number filled into ``{joint}`` of the mapped column names.
    columns : tuple of str
        The file's column names (mapped or not).
    clock : SampleClock or None
        The reconstructed clock (slots, fitted period and its standard error, dropped samples,
        double stamps); None for a log built in memory on a regular grid.
    stamps : numpy.ndarray or None
        The time stamps as read [s], one per sample kept (``t`` of the rows where ``present``).
    """

    path: Path
    data: pd.DataFrame
    sources: dict
    meta: dict
    meta_path: Path | None
    dt: float
    jitter: float
    jitter_std: float
    sha256: str
    n_columns: int = 0
    torque_constant: float | None = None
    joint: int | None = None
    columns: tuple = ()
    torque_constant_unused: float | None = None

    @property
    def current_signals(self) -> tuple:
        """Signals logged as a motor current (unit ``A``)."""
        return tuple(k for k, src in self.sources.items() if src.unit == CURRENT_UNIT)

    @property
    def per_amp(self) -> bool:
        """True when ``tau_m`` is a current without a torque constant (K_t = 1): the identified
        inertias, damping and stiffness are then per N m/A (``r`` in A alone does not scale them:
        it cancels in the closed-loop FRF)."""
        return "tau_m" in self.current_signals and self.torque_constant is None
    clock: SampleClock | None = None
    stamps: np.ndarray | None = None

    @property
    def present(self) -> np.ndarray:
        """Boolean mask over the rows: True where the logger wrote a sample (False: a dropped
        sample's slot, filled by interpolation)."""
        if self.clock is None:
            return np.ones(len(self.data), dtype=bool)
        return self.clock.present

    @property
    def dropped(self) -> int:
        """Empty slots of the clock (dropped samples)."""
        return 0 if self.clock is None else self.clock.dropped

    @property
    def samples(self) -> int:
        """Samples the file holds (rows read)."""
        return len(self.data) - self.dropped + (0 if self.clock is None else self.clock.ambiguous)

    def gap_free_segments(self, min_length: int = 1) -> list[tuple[int, int]]:
        """Row ranges ``(start, stop)`` without a dropped sample, at least ``min_length`` rows long."""
        present = self.present
        edges = np.flatnonzero(np.diff(np.concatenate([[0], present.astype(np.int8), [0]])))
        return [(int(a), int(b)) for a, b in zip(edges[::2], edges[1::2]) if b - a >= min_length]

    @property
    def fs(self) -> float:
        """Nominal sample rate [Hz]."""
        return 1.0 / self.dt

    @property
    def duration(self) -> float:
        """Time from the first to the last sample plus one period [s]."""
        t = self.data["t"].to_numpy()
        return float(t[-1] - t[0] + self.dt)

    def has(self, *signals: str) -> bool:
        return all(s in self.data.columns for s in signals)

    def signal(self, name: str) -> np.ndarray:
        """A signal as a float array; a clear error when the log lacks it."""
        if name not in self.data.columns:
            have = ", ".join(self.data.columns)
            raise InputError(
                f"{self.path.name}: signal {name!r} is needed but not in the log (have {have}); "
                f"map a column with --map {name}=COLUMN[:UNIT]"
            )
        return self.data[name].to_numpy()

    @property
    def sidecar_name(self) -> str:
        """The sidecar's file name, as messages name it ("sidecar" when there is none)."""
        return self.meta_path.name if self.meta_path is not None else "sidecar"

    def table(self, name: str) -> dict:
        """A sidecar table (empty dict when absent)."""
        value = self.meta.get(name, {})
        return value if isinstance(value, dict) else {}

    @property
    def gear_ratio(self) -> float | None:
        """Gear ratio from the sidecar (``[experiment] R`` / ``gear_ratio``, ``[model] R``,
        ``[truth] R``, ``[controller.nominal] R``), or None."""
        for tname in ("experiment", "model", "controller"):
            t = self.table(tname)
            if tname == "controller":
                t = t.get("nominal", {}) if isinstance(t.get("nominal", {}), dict) else {}
            for key in ("R", "gear_ratio"):
                if key in t:
                    value = t[key]
                    if isinstance(value, bool) or not isinstance(value, (int, float)):
                        table = "controller.nominal" if tname == "controller" else tname
                        raise InputError(f"{self.sidecar_name}: [{table}] {key} = {value!r}; "
                                         "expected a number (the gear ratio)")
                    return float(value)
        return None

    def _experiment_choice(self, key: str, choices: tuple[str, ...]) -> str:
        value = self.table("experiment").get(key, choices[0])
        if value not in choices:
            raise InputError(
                f"{self.sidecar_name}: [experiment] {key} = {value!r}; expected one of {', '.join(map(repr, choices))}"
            )
        return value

    @property
    def tau_m_kind(self) -> str:
        """``"command"`` (a held command, zero-order hold between samples; the default) or
        ``"measured"`` (the sample of a continuous signal, e.g. a measured current), from
        ``[experiment] tau_m``."""
        return self._experiment_choice("tau_m", ("command", "measured"))

    @property
    def tau_s_kind(self) -> str:
        """``"sensor"`` (a joint torque sensor at the gear's output; the default) or ``"current"``
        (a joint torque computed from the motor current, carrying the motor's friction), from
        ``[experiment] tau_s``."""
        return self._experiment_choice("tau_s", ("sensor", "current"))

    def plot(self, **kwargs):
        """Torques [N m] and angles [rad] against time (:func:`sysid.plots.log_overview`); returns
        ``(fig, axes)``."""
        from .plots import log_overview

        return log_overview([self], **kwargs)


def _fill_joint(column: str, joint, where: str) -> str:
    if "{" not in column and "}" not in column:
        return column
    if column.replace("{joint}", "").count("{") or column.replace("{joint}", "").count("}"):
        raise InputError(f"{where}: braces in the column name; the only placeholder is {{joint}}")
    if joint is None:
        raise InputError(f"{where}: the column name has {{joint}}; give the joint with --joint N "
                         "(or [experiment] joint in the sidecar)")
    return column.replace("{joint}", str(_joint_number(joint, f"{where}: joint")))


def parse_map(
    entries: Iterable[str] | Mapping[str, str] | None, joint: int | None = None, source: str | None = None
) -> dict[str, SignalSource]:
    """Parse ``SIGNAL=[-]COLUMN[:UNIT]`` entries (or a ``[signals]`` table; ``source`` names the
    sidecar it comes from in messages).

    The unit is everything after the first colon, so ``theta_m=enc:counts:16777216``
    maps column ``enc`` in counts of 2^24 per revolution. A leading ``-`` negates the
    column (``theta_l=-enc_load``); ``{joint}`` in the column name is replaced by ``joint``.
    """
    out: dict[str, SignalSource] = {}
    if entries is None:
        return out
    items = entries.items() if isinstance(entries, Mapping) else []
    if not isinstance(entries, Mapping):
        parsed = []
        for entry in entries:
            signal, eq, rest = str(entry).partition("=")
            if not eq or not signal.strip() or not rest.strip():
                raise InputError(f"--map {entry!r}: expected SIGNAL=[-]COLUMN[:UNIT]")
            if any(sig == signal.strip() for sig, _ in parsed):
                raise InputError(f"--map {entry!r}: signal {signal.strip()!r} is mapped twice; give it once")
            parsed.append((signal.strip(), rest.strip()))
        items = parsed
    table = isinstance(entries, Mapping)
    for signal, spec in items:
        where = f"{source or 'sidecar'}: [signals] {signal} = {spec!r}" if table else f"--map {signal}={spec}"
        if not isinstance(spec, str):
            raise InputError(f"{source or 'sidecar'}: [signals] {signal}: expected a string '[-]COLUMN[:UNIT]', got {spec!r}")
        column, _, unit = spec.partition(":")
        unit = unit or None
        unit_factor(signal, unit, where)  # validates signal and unit
        negate = column.startswith("-")
        column = column[1:].strip() if negate else column
        if not column:
            raise InputError(f"{where}: the column name is empty")
        out[signal] = SignalSource(_fill_joint(column, joint, where), unit, negate)
    return out


def sidecar_path(log_path: Path) -> Path:
    """``LOG.toml`` next to ``LOG.csv`` / ``LOG.csv.gz`` / ``LOG.parquet``."""
    name = log_path.name
    for suf in _LOG_SUFFIXES:
        if name.endswith(suf):
            return log_path.with_name(name[: -len(suf)] + ".toml")
    return log_path.with_suffix(".toml")


def read_sidecar(path: Path) -> dict:
    """Read a sidecar TOML; a clear error when it is missing or malformed."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: sidecar file not found")
    try:
        with open(path, "rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{path}: not valid TOML ({exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not valid TOML (not UTF-8 text)") from None


def sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for chunk in iter(lambda: fh.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def _csv_text(path: Path, whole: bool) -> str:
    """The CSV file's first line, or all of it, as text (gzip-compressed or plain)."""
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rt", newline="", encoding="utf-8-sig") as fh:
            return fh.read() if whole else fh.readline()
    except (OSError, UnicodeDecodeError, EOFError) as exc:
        raise InputError(f"{path}: cannot read as CSV text ({exc})") from None


def _csv_header(path: Path) -> list[str]:
    line = _csv_text(path, whole=False)
    if not line.strip():
        raise InputError(f"{path}: empty file, expected a CSV header line")
    return next(csv.reader(io.StringIO(line)))


def _is_parquet(path: Path) -> bool:
    return path.suffix.lower() in (".parquet", ".pq")


def _nearest(column: str, names: Sequence[str], n: int = 3) -> str:
    """``; nearest: 'a', 'b'`` from the header (case-insensitive), or ``""``."""
    lower = {}
    for name in names:
        lower.setdefault(name.lower(), name)
    close = difflib.get_close_matches(column.lower(), list(lower), n=n, cutoff=0.6)
    return ("; nearest: " + ", ".join(repr(lower[c]) for c in close)) if close else ""


def _resolve_sources(path: Path, header: Sequence[str], mapping: dict[str, SignalSource]) -> dict[str, SignalSource]:
    names = [h.strip() for h in header]
    if len(names) == 1:  # one column: another separator (a European ';' CSV, a tab-separated export)?
        sep = next((c for c in (";", "\t", "|") if c in names[0]), None)
        if sep is not None:
            shown = "tab" if sep == "\t" else repr(sep)
            raise InputError(f"{path}: the header is one column holding {shown} ({names[0][:60]!r}); expected "
                             "comma-separated values (convert the file, e.g. pandas.read_csv(sep=...).to_csv)")
    sources: dict[str, SignalSource] = {}
    for signal in SIGNAL_KIND:
        if signal in names:
            sources[signal] = SignalSource(signal, None)
    sources.update(mapping)
    for signal, src in list(sources.items()):
        if src.negate and src.column not in names and "-" + src.column in names:
            sources[signal] = src = SignalSource("-" + src.column, src.unit)  # a header name that begins with '-'
        count = names.count(src.column)
        if count == 0:
            raise InputError(f"{path}: column {src.column!r} (for signal {signal}) not found in the header "
                             f"({len(names)} columns){_nearest(src.column, names)}")
        if count > 1:
            raise InputError(f"{path}: column {src.column!r} (for signal {signal}) appears {count} times in the header")
    if "t" not in sources:
        timed = [n for n in names if any(w in n.lower() for w in ("time", "stamp"))][:3]
        hint = f" (the header has {', '.join(map(repr, timed))})" if timed else ""
        raise InputError(f"{path}: no time column; expected a column 't' [s] or --map t=COLUMN[:UNIT]{hint}")
    used = [s.column for s in sources.values()]
    for col in set(used):
        if used.count(col) > 1:
            sigs = [k for k, v in sources.items() if v.column == col]
            raise InputError(f"{path}: column {col!r} is mapped to more than one signal ({', '.join(sigs)})")
    return sources


def _cell(value) -> str:
    """A cell as the user wrote it: text quoted, numbers plain, an empty cell named."""
    if isinstance(value, str):
        return repr(value)
    try:
        v = float(value)
    except (TypeError, ValueError):
        return repr(value)
    return "an empty or NaN cell" if v != v else repr(v)


def _where(column: str, i: int) -> str:
    """Column and data row (1 = the first row under the header, i.e. file line 2)."""
    return f"column {column!r} row {i + 1} (file line {i + 2})"


def _numeric(path: Path, raw: pd.Series, column: str) -> np.ndarray:
    """A column as float64; names the first non-numeric, NaN or inf row."""
    if raw.dtype.kind in "iuf":
        values = raw.to_numpy(dtype=float)
        bad = ~np.isfinite(values)
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{path}: {_where(column, i)}: {_cell(raw.iloc[i])} is not a finite number")
        return values
    coerced = pd.to_numeric(raw, errors="coerce")
    values = coerced.to_numpy(dtype=float)
    bad = ~np.isfinite(values)
    i = int(np.argmax(bad))
    raise InputError(f"{path}: {_where(column, i)}: {_cell(raw.iloc[i])} is not a finite number")


#: Fast-path values must lie strictly inside +-2**53: there an integer cell parses to the same float
#: whether pandas reads its column as integers (then cast) or as floats.
_EXACT_INT = 2.0**53


def _read_csv_fast(path: Path, header: Sequence[str], columns: list[str], min_samples: int) -> dict | None:
    """The used CSV columns as finite float64 arrays in one pass, or None for the general path to decide.

    The common case, a clean log, is read with every used column declared float64 (no type inference,
    no second pass) and without ``skipinitialspace`` (the float parser skips leading blanks itself);
    with all columns used it passes no ``usecols``, which lets pandas parse the file in parallel.
    Anything unusual (a cell that is not a finite number, blanks around a header name, too few rows,
    rows with extra fields, integers beyond 2**53, any parser warning) returns None: the general path
    then reads the file as before and gives the same values or the same error. When this returns
    arrays (column name -> array) they are bit-identical to the general path's.
    """
    if any(h != h.strip() for h in header):
        return None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # a warning would print lines of its own: let the general path see it
            frame = pd.read_csv(
                path,
                usecols=None if list(header) == columns else columns,
                dtype=dict.fromkeys(columns, "float64"),
                engine="c",
            )
    except Exception:  # any parse failure: the general path names it
        return None
    if len(frame) < min_samples or not frame.index.equals(pd.RangeIndex(len(frame))) or list(frame.columns) != columns:
        return None  # too short, or pandas took a first column as the index (rows with extra fields)
    out = {}
    for col in columns:
        values = frame[col].to_numpy()
        # min/max are NaN when a NaN is present, so these comparisons also reject NaN and inf
        if values.dtype != np.float64 or not (-_EXACT_INT < values.min() and values.max() < _EXACT_INT):
            return None
        out[col] = values
    return out


def _read_parquet_fast(pf, columns: list[str], tcol: str, min_samples: int) -> dict | None:
    """The used Parquet columns as arrays, a row group at a time into one array per column, or None
    for the general path (pandas) to decide.

    The common case: every used column a number column without nulls and with finite values. The
    signals become float64 (as the general path casts them), an integer time column stays int64
    (the stamps are differenced as integers). The memory is that of the arrays and one row group,
    where the general path holds the Arrow table, pandas' frame and the arrays at once. Anything
    else (text or date stamps, nulls, NaN or inf, unsigned 64-bit integers, too few rows) returns
    None; when this returns arrays they are equal to the general path's.
    """
    import pyarrow as pa

    try:
        schema = pf.schema_arrow
        n = pf.metadata.num_rows
        kinds = {}
        for c in columns:
            typ = schema.field(c).type
            if pa.types.is_floating(typ) or (pa.types.is_integer(typ) and c != tcol):
                kinds[c] = np.float64
            elif pa.types.is_integer(typ) and not pa.types.is_uint64(typ):
                kinds[c] = np.int64
            else:
                return None
        if n < min_samples:
            return None
        out = {c: np.empty(n, dtype=kinds[c]) for c in columns}
        pos = 0
        for g in range(pf.num_row_groups):
            table = pf.read_row_group(g, columns=columns)
            rows = table.num_rows
            for c in columns:
                col = table.column(c)
                if col.null_count:
                    return None
                at = pos
                for chunk in col.chunks:
                    values = chunk.to_numpy(zero_copy_only=False)
                    # min and max are NaN when a NaN is present: this also rejects NaN and inf
                    if values.size and kinds[c] is np.float64 and not (np.isfinite(values.min()) and np.isfinite(values.max())):
                        return None
                    out[c][at : at + values.size] = values
                    at += values.size
            pos += rows
            del table
        return out if pos == n else None
    except Exception:  # any read failure: the general path names it
        return None


def _read_frame(path: Path, columns: list[str]) -> pd.DataFrame:
    """The used columns as pandas reads them (Parquet or CSV), types inferred; bad files as InputError."""
    try:
        if _is_parquet(path):
            return pd.read_parquet(path, columns=columns)
        # low_memory=False: a column with a bad cell is read in one piece (no DtypeWarning),
        # and _numeric names the cell
        return pd.read_csv(path, usecols=columns, engine="c", skipinitialspace=True, low_memory=False)
    except (ValueError, pd.errors.ParserError, UnicodeDecodeError, EOFError, OSError) as exc:
        raise InputError(f"{path}: cannot parse ({str(exc).splitlines()[0]})") from None


def _hash_in_background(path: Path):
    """Start hashing ``path`` in a thread (hashlib releases the GIL); return a callable giving the hex digest."""
    result: dict = {}

    def work():
        try:
            result["hex"] = sha256_file(path)
        except BaseException as exc:  # re-raised by the caller
            result["exc"] = exc

    thread = threading.Thread(target=work, name="sysid-sha256", daemon=True)
    thread.start()

    def digest() -> str:
        thread.join()
        if "exc" in result:
            raise result["exc"]
        return result["hex"]

    return digest


def _declared_fs(value, where: str) -> float:
    """A declared controller rate [Hz] (``--fs`` or ``[experiment] fs``), checked."""
    try:
        fs = float(value)
    except (TypeError, ValueError):
        fs = float("nan")
    if isinstance(value, bool) or not np.isfinite(fs) or fs <= 0:
        raise InputError(f"{where}: fs = {value!r}; expected a positive sample rate [Hz]")
    return fs


#: An ISO 8601 date and time at the start of a cell ("2024-11-30 20:53:20.000000", "2024-11-30T20:53:20Z").
_ISO = r"^\s*\d{4}-\d{2}-\d{2}[T ]\d{2}:\d{2}"


def _stamps(path: Path, raw, src: SignalSource, own: bool = False) -> tuple[np.ndarray, float]:
    """Time stamps as seconds since the first one, and the first stamp [s] (0 for epoch-like stamps).

    Integer stamps (e.g. nanoseconds since 1970) are differenced in integers before scaling, and ISO
    8601 text is parsed to integer nanoseconds, so no precision is lost to a large epoch offset;
    their ``t`` then starts at 0. Float stamps keep their origin. ``own``: ``raw`` is a float array
    of the reader's own that nothing else uses, which then becomes the relative stamps.
    """
    column = src.column
    where = f"{path}: column {column!r}"
    if src.negate:
        raise InputError(f"{where}: the time column cannot be negated (t=-{column}); map it as t={column}")
    series = raw if isinstance(raw, pd.Series) else None
    values = raw.to_numpy() if series is not None else np.asarray(raw)
    text = values.dtype.kind in "OUS" or (series is not None and pd.api.types.is_string_dtype(series.dtype))
    if src.unit == "datetime" or (text and src.unit is None and series.astype(str).str.match(_ISO).iloc[0]):
        if series is None:
            series = pd.Series(values)
        try:
            parsed = pd.to_datetime(series, format="ISO8601", utc=True)
        except (ValueError, TypeError):
            parsed = pd.to_datetime(series, format="ISO8601", utc=True, errors="coerce")
        bad = parsed.isna().to_numpy()
        if bad.any():
            i = int(np.argmax(bad))
            raise InputError(f"{path}: {_where(column, i)}: {_cell(series.iloc[i])} is not an ISO 8601 date and time "
                             "(e.g. '2024-11-30 20:53:20.000000')")
        ns = parsed.dt.tz_localize(None).to_numpy(dtype="datetime64[ns]").astype(np.int64)
        return (ns - ns[0]).astype(float) * 1e-9, 0.0
    factor = unit_factor("t", src.unit, where)
    if values.dtype.kind in "iu":
        ints = values.astype(np.int64)
        return (ints - ints[0]).astype(float) * factor, 0.0
    t = _numeric(path, series, column) if series is not None else values
    head = t[:4096]  # float stamps in seconds tell at once that they are not whole numbers
    whole = bool(np.all(head == np.round(head)) and np.all(t == np.round(t)) and np.max(np.abs(t)) < 2.0**53)
    first = float(t[0])
    # the reader's own array (a fast path's, not a frame's column) becomes the relative stamps in place
    rel = np.subtract(t, first, out=t if own and t.flags.writeable else None)
    if factor != 1.0:
        rel *= factor
    if whole:
        return rel, 0.0  # whole numbers (an integer column read as floats): as integers
    return rel, first * factor


def _time_checks(path: Path, t: np.ndarray, column: str, fs: float | None) -> SampleClock:
    """The sample clock behind strictly increasing stamps ``t`` [s]; bad time as InputError."""
    steps = step_range(t)
    if t.size > 1 and not steps[0] > 0:  # a step back or none: name the first
        steps = np.diff(t)
        back = steps < 0
        if back.any():
            i = int(np.argmax(back)) + 1
            raise InputError(
                f"{path}: {_where(column, i)}: time goes backwards by {-steps[i - 1]:.6g} s "
                f"(previous row {i} (file line {i + 1})); expected increasing time"
            )
        i = int(np.argmax(steps == 0)) + 1
        raise InputError(
            f"{path}: {_where(column, i)}: time repeats the previous row's stamp "
            f"(row {i}, file line {i + 1}); expected strictly increasing time"
        )
    return reconstruct_clock(t, fs=fs, where=f"{path}: column {column!r}",
                             row=lambda i: f"row {i + 1} (file line {i + 2})", steps=steps)


def _on_clock(values: np.ndarray, clock: SampleClock) -> np.ndarray:
    """A signal on every slot of the clock: the samples where logged, cubic interpolation between."""
    if clock.dropped == 0:
        return values
    from scipy.interpolate import make_interp_spline

    out = np.empty(clock.n_slots)
    out[clock.slots] = values
    empty = ~clock.present
    k = min(3, values.size - 1)
    out[empty] = make_interp_spline(clock.slots.astype(float), values, k=k)(np.flatnonzero(empty).astype(float))
    return out


#: Bytes of a CSV file the field check looks at in one piece (whole lines; a line longer is read whole).
FIELD_CHECK_CHUNK = 1 << 22


def _check_fields(path: Path, n_header: int, chunk: int = FIELD_CHECK_CHUNK) -> None:
    """Every data line has as many fields as the header; else name the first file line that does not.

    pandas would drop a trailing extra field, shift the values of a row with one in the middle, or fill
    a short row with NaN in columns not used: each a silent misreading. The commas of every line are
    counted on the bytes, ``chunk`` bytes of whole lines at a time (the memory stays that of a chunk
    however long the log); only lines with a quote go through the csv module.
    """
    opener = gzip.open if path.name.endswith(".gz") else open
    try:
        with opener(path, "rb") as fh:
            carry, first = b"", 0  # the partial line after the last newline; file line index of its line
            while True:
                data = fh.read(chunk)
                buf = carry + data if carry else data
                cut = buf.rfind(b"\n") + 1 if data else len(buf)
                if data and cut == 0:  # no newline yet: a line longer than a chunk
                    carry = buf
                    continue
                first += _check_piece(path, buf[:cut], first, n_header, final=not data)
                carry = buf[cut:]
                if not data:
                    return
    except (OSError, EOFError) as exc:
        raise InputError(f"{path}: cannot read as CSV text ({exc})") from None


def _check_piece(path: Path, raw: bytes, first: int, n_header: int, final: bool) -> int:
    """:func:`_check_fields` on ``raw``, whole lines from file line index ``first`` (0: the header);
    the last piece (``final``) may end without a newline. Returns the lines it held."""
    if not raw:
        return 0
    b = np.frombuffer(raw, dtype=np.uint8)
    nl = np.flatnonzero(b == 10)
    if final:
        starts = np.concatenate([[0], nl + 1])
        ends = np.concatenate([nl, [b.size]])
    else:  # every line ends with its newline
        starts = np.concatenate([[0], nl[:-1] + 1])
        ends = nl
    ends = ends - ((ends > starts) & (b[np.maximum(ends - 1, 0)] == 13))  # a CR before the LF
    # commas per line: the commas before each line's end, differenced (a look-up per line, not per comma)
    before = np.searchsorted(np.flatnonzero(b == 44), ends)
    fields = np.diff(before, prepend=0) + 1
    quoted = np.zeros(starts.size, dtype=bool)
    if 34 in b:
        quoted = np.diff(np.searchsorted(np.flatnonzero(b == 34), ends), prepend=0) > 0
    blank = ends == starts
    for i in np.flatnonzero((fields != n_header) & ~blank):
        k = first + int(i)
        if k == 0:
            continue  # the header, read by the csv module already (quoted names may hold commas)
        n = int(fields[i])
        if quoted[i]:
            line = raw[starts[i] : ends[i]].decode("utf-8", errors="replace")
            n = len(next(csv.reader([line])))
            if n == n_header:
                continue
        raise InputError(
            f"{path}: file line {k + 1} (row {k}) has {n} fields, expected {n_header} as in the header"
        )
    return int(starts.size)


def _joint_number(value, where: str) -> int | None:
    if value is None:
        return None
    try:
        n = int(value) if not isinstance(value, bool) and float(value) == int(float(value)) else None
    except (TypeError, ValueError):
        n = None
    if n is None or n < 0:
        raise InputError(f"{where} {value!r}: expected a joint number (a whole number >= 0)")
    return n


def _torque_constant(value, where: str) -> float | None:
    """K_t [N m/A] checked: a positive finite number, or None."""
    if value is None:
        return None
    try:
        kt = float(value) if not isinstance(value, bool) else float("nan")
    except (TypeError, ValueError):
        kt = float("nan")
    if not (kt > 0 and kt < float("inf")):
        raise InputError(f"{where} {value!r}: expected the torque constant, a positive number [N m/A]")
    return kt


def read_log(
    path: str | Path,
    maps: Iterable[str] | None = None,
    meta: str | Path | None = None,
    min_samples: int = MIN_SAMPLES,
    joint: int | None = None,
    torque_constant: float | None = None,
    fs: float | None = None,
) -> Log:
    """Read a log into canonical SI signals.

    Parameters
    ----------
    path : path-like
        CSV (optionally gzip-compressed, ``.csv.gz``) or Parquet file.
    maps : iterable of str, optional
        ``SIGNAL=[-]COLUMN[:UNIT]`` entries; they override the sidecar.
    meta : path-like, optional
        Sidecar TOML; default ``LOG.toml`` next to the log, if it exists.
    min_samples : int
        Fewest rows accepted.
    joint : int, optional
        Fills ``{joint}`` in mapped column names; default the sidecar's ``[experiment] joint``.
    torque_constant : float, optional
        K_t [N m/A] for signals logged as a motor current (unit ``A``); default the sidecar's
        ``[experiment] torque_constant``, else K_t = 1 (the parameters are then per N m/A).
    fs : float, optional
        The controller's sample rate [Hz] (``--fs``); it overrides the sidecar's ``[experiment] fs``.
        Without either the rate is the one the stamps follow.

    Raises
    ------
    InputError
        For every kind of bad input; the message names file, column and row.
    """
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    meta_path = Path(meta) if meta is not None else sidecar_path(path)
    if meta is not None or meta_path.is_file():
        meta_dict = read_sidecar(meta_path)
    else:
        meta_dict, meta_path = {}, None
    experiment = meta_dict.get("experiment", {}) if isinstance(meta_dict.get("experiment", {}), dict) else {}
    side = meta_path.name if meta_path is not None else "sidecar"  # as Log.sidecar_name
    where = f"{side} [experiment]"
    if joint is not None:
        joint = _joint_number(joint, "--joint")
    else:  # the sidecar's joint may be a name (fleet metadata): it must be a number only where {joint} needs one
        joint = experiment.get("joint")
    if torque_constant is not None:
        kt = _torque_constant(torque_constant, "--torque-constant")
    else:
        kt = _torque_constant(experiment.get("torque_constant"), f"{where} torque_constant")
    mapping = parse_map(meta_dict.get("signals", {}), joint, source=side)
    mapping.update(parse_map(list(maps or []), joint))

    if _is_parquet(path):
        try:
            import pyarrow.parquet as pq

            pf = pq.ParquetFile(path)
            header = list(pf.schema_arrow.names)
        except Exception as exc:  # pyarrow raises many types for a bad file
            raise InputError(f"{path}: cannot read as Parquet ({exc})") from None
    else:
        header = _csv_header(path)
    sources = _resolve_sources(path, header, mapping)
    names = [h.strip() for h in header]  # as _resolve_sources matched them
    columns = sorted({s.column for s in sources.values()}, key=names.index)

    digest = _hash_in_background(path)
    tcol = sources["t"].column
    if _is_parquet(path):
        raw = _read_parquet_fast(pf, columns, tcol, min_samples)
    else:
        raw = _read_csv_fast(path, header, columns, min_samples)
    if not _is_parquet(path) and (raw is None or list(header) != columns):
        # the fast path reading every column has had pandas count the fields of every line (a
        # line with more is a parser error, one with fewer a NaN): otherwise count them here
        _check_fields(path, len(header))
    fast = raw is not None
    if raw is None:
        frame = _read_frame(path, columns)
        if len(frame) < min_samples:
            raise InputError(f"{path}: {len(frame)} samples, expected at least {min_samples}")
        raw = {c: frame[c] if c == tcol else _numeric(path, frame[c], c) for c in columns}

    data = {}
    for signal, src in sources.items():
        if signal == "t":
            continue
        values = raw[src.column]
        factor = unit_factor(signal, src.unit, f"{path}: column {src.column!r}")
        if src.unit == CURRENT_UNIT and kt is not None:
            factor *= kt
        if src.negate:
            factor = -factor
        data[signal] = values * factor if factor != 1.0 else values
    # the Parquet fast path's time column is its own array, used by nothing else (unless a signal is
    # mapped to it too): the stamps in place
    own = fast and _is_parquet(path) and sum(src.column == tcol for src in sources.values()) == 1
    stamps, origin = _stamps(path, raw[tcol], sources["t"], own=own and raw[tcol].dtype == np.float64)
    side_fs = meta_dict.get("experiment", {}).get("fs") if isinstance(meta_dict.get("experiment"), dict) else None
    declared = (_declared_fs(fs, "--fs") if fs is not None
                else _declared_fs(side_fs, where) if side_fs is not None
                else None)
    clock = _time_checks(path, stamps, sources["t"].column, declared)
    every = clock.count == stamps.size  # every sample kept: no copies
    data = {k: _on_clock(v if every else v[clock.kept], clock) for k, v in data.items()}
    stamps = stamps if every else stamps[clock.kept]
    tt = np.arange(clock.n_slots, dtype=float)  # origin + offset + slot * period, in place
    tt *= clock.period
    tt += origin + clock.offset
    data["t"] = tt
    ordered = {k: data[k] for k in SIGNAL_KIND if k in data}
    return Log(
        path=path,
        data=pd.DataFrame(ordered, copy=False),  # the arrays as read or scaled: no second copy
        sources=sources,
        meta=meta_dict,
        meta_path=meta_path,
        dt=clock.period,
        jitter=clock.jitter_max,
        jitter_std=clock.jitter_std,
        sha256=digest(),
        n_columns=len(header),
        torque_constant=kt if any(src.unit == CURRENT_UNIT for src in sources.values()) else None,
        torque_constant_unused=None if any(src.unit == CURRENT_UNIT for src in sources.values()) else kt,
        joint=joint if isinstance(joint, int) and not isinstance(joint, bool) else None,
        columns=tuple(names),
        clock=clock,
        stamps=stamps if origin == 0.0 else origin + stamps,  # (0 + stamps: the same values)
    )


def read_columns(log: Log, columns: Sequence[str]) -> dict[str, np.ndarray]:
    """Further columns of a log's file, as raw floats (no unit, no sign), for checks that look
    beyond the mapping; a column that is not numeric is left out."""
    columns = [c for c in dict.fromkeys(columns) if c in log.columns]
    if not columns:
        return {}
    try:
        frame = _read_frame(log.path, columns)
    except InputError:  # these columns are optional: a file that does not parse them gives none
        return {}
    out = {}
    for c in columns:
        values = pd.to_numeric(frame[c], errors="coerce").to_numpy(dtype=float)
        if log.clock is not None and values.size == log.clock.kept.size:
            values = _on_clock(values[log.clock.kept], log.clock)  # one value per slot, as the log's signals
        if values.size == len(log.data) and np.all(np.isfinite(values)):
            out[c] = values
    return out
