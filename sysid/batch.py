"""The identification over many logs (a fleet of joints): one fit per log, one results table.

Each log is fitted by :func:`sysid.fitjob.fit_files` with the same :class:`~sysid.fitjob.FitOptions`
(each log's sidecar still applies), in a worker: a local process pool (:func:`run_pool`) or Dask
distributed workers (:func:`run_dask`). A worker returns a :class:`BatchItem` (the table row and
the parameter file's text) and never raises for a bad log: the row says ``status = "error"`` and
carries the one-line message. The parent process writes every output (atomically), so Dask
workers need to read the logs (a shared file system) but not to write anywhere. This module is
the batch's I/O edge: it finds the logs, and reads and writes the tables and parameter files.

Table (``results.csv`` / ``results.parquet``), one row per log: :data:`COLUMNS`.
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import time
import traceback
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator, Sequence

import numpy as np
import pandas as pd

from .errors import ConvergenceError, InputError
from .fitjob import FitOptions, fit_files

__all__ = [
    "COLUMNS", "PARAMETERS", "BatchItem", "BatchTask", "find_logs", "fit_task", "row_from_params", "results_frame",
    "read_results", "write_results", "resume_split", "run_pool", "run_dask", "write_params_text", "default_jobs",
    "merge", "equal_tables", "run_batch", "BatchSummary",
]

#: Parameters of the table, each with a ``_sd`` column: the model's, the input delay [s], the
#: actuator lag [s], the motor stiffness to ground [N m/rad], and the Coulomb friction of the
#: motor and the load side [N m] (NaN where the fit did not estimate them).
PARAMETERS = ("J_M", "J_L", "D_M", "D_L", "K", "delay", "lag", "k_ground", "coulomb_m", "coulomb_l")

#: The sidecar's ``[experiment]`` keys copied into the table (text; empty when not given).
EXPERIMENT_KEYS = ("robot", "joint", "date")

#: Columns of the results table, in order.
COLUMNS = (
    ("file", "sha256", "status", "error") + EXPERIMENT_KEYS + ("R",)
    + tuple(c for p in PARAMETERS for c in (p, f"{p}_sd")) + ("normalized_cost", "warnings", "params")
)

#: Separator of the warnings in the table's one text cell.
WARNING_SEPARATOR = " | "

_TEXT = ("file", "sha256", "status", "error") + EXPERIMENT_KEYS + ("warnings", "params")


@dataclass(frozen=True)
class BatchTask:
    """One log to fit: its path and the name of its parameter file (``params/NAME.params.toml``)."""

    path: Path
    name: str


@dataclass(frozen=True)
class BatchItem:
    """What a worker returns for one log.

    Attributes
    ----------
    row : dict
        The table row (:data:`COLUMNS`).
    params_text : str or None
        The parameter file (TOML text) of an ok fit.
    detail : str or None
        The traceback of an unexpected error (a bug rather than a bad log), for the user to report.
    """

    row: dict
    params_text: str | None = None
    detail: str | None = None

    def to_dict(self) -> dict:
        return {"row": dict(self.row), "params_text": self.params_text, "detail": self.detail}


def default_jobs() -> int:
    """Workers by default: the CPUs this process may use."""
    try:
        return max(len(os.sched_getaffinity(0)), 1)
    except AttributeError:  # not on Linux
        return max(os.cpu_count() or 1, 1)


# --------------------------------------------------------------------------- inputs
def _is_log_name(name: str) -> bool:
    from .logs import _LOG_SUFFIXES

    low = name.lower()
    return low.endswith(_LOG_SUFFIXES) and not low.endswith((".frf.csv", ".frf.csv.gz")) and not name.startswith(".")


def _stem(name: str) -> str:
    return name.split(".")[0]


def find_logs(inputs: Sequence[Path], exclude: Path | None = None) -> list[BatchTask]:
    """The logs of ``LOG_OR_DIR...``: files as given, folders searched recursively (sorted).

    A folder's logs are the files ending in ``.csv``, ``.csv.gz``, ``.parquet`` or ``.pq`` (not
    ``*.frf.csv``, hidden files or anything under ``exclude``, the batch's own output folder).
    Parameter-file names are the log names without suffix; logs found in sub-folders are named
    by their path below the folder given (``robot7/j3.csv`` -> ``robot7__j3``).

    Raises
    ------
    InputError
        A path that does not exist, a folder without logs, or two logs that would get the same name.
    """
    tasks: list[BatchTask] = []
    ex = Path(exclude).resolve() if exclude is not None else None
    for given in inputs:
        given = Path(given)
        if given.is_dir():
            found = []
            for p in sorted(given.rglob("*")):
                if not p.is_file() or not _is_log_name(p.name):
                    continue
                rel = p.relative_to(given)
                if any(part.startswith(".") for part in rel.parts):
                    continue
                if ex is not None and (p.resolve() == ex or ex in p.resolve().parents):
                    continue
                found.append(BatchTask(p, "__".join([*rel.parts[:-1], _stem(rel.name)])))
            if not found:
                raise InputError(f"{given}: no logs (*.csv, *.csv.gz, *.parquet) in this folder")
            tasks += found
        elif given.exists():
            tasks.append(BatchTask(given, _stem(given.name)))
        else:
            raise InputError(f"{given}: file or folder not found")
    seen: dict[str, Path] = {}
    resolved: set[Path] = set()
    unique = []
    for t in tasks:
        if t.path.resolve() in resolved:
            continue  # the same log given twice (a file and its folder)
        if t.name in seen:
            raise InputError(f"{t.path}: its parameter file would be params/{t.name}.params.toml, as that of "
                             f"{seen[t.name]}; give the folder above both, or rename one")
        seen[t.name] = t.path
        resolved.add(t.path.resolve())
        unique.append(t)
    return unique


# --------------------------------------------------------------------------- the worker
def _text(value) -> str | None:
    if value is None:
        return None
    if isinstance(value, (_dt.date, _dt.datetime)):
        return value.isoformat()
    return str(value)


def _experiment(path: Path, options: FitOptions, meta: dict | None = None) -> dict:
    """``robot``, ``joint``, ``date`` of the sidecar (also for a log that could not be read); ``--joint`` over
    the sidecar's joint."""
    if meta is None:
        from .logs import read_sidecar, sidecar_path

        side = Path(options.meta) if options.meta is not None else sidecar_path(path)
        try:
            meta = read_sidecar(side) if side.is_file() else {}
        except InputError:
            meta = {}
    exp = meta.get("experiment", {}) if isinstance(meta.get("experiment", {}), dict) else {}
    found = {k: _text(exp.get(k)) for k in EXPERIMENT_KEYS}
    if options.joint is not None:  # --joint picks the joint of a multi-joint log
        found["joint"] = str(options.joint)
    return found


def row_from_params(doc: dict) -> dict:
    """The table's parameter columns of a parameter file (as :meth:`ParamFile.to_doc` or read from TOML).

    The same function turns a worker's fit and a ``sysid fit --out`` file into a row, so the two
    can be compared column by column.
    """
    par, sd, fit = doc.get("parameters", {}), doc.get("stddev", {}), doc.get("fit", {})
    row = {"R": float(doc["model"]["R"])}
    for p in ("J_M", "J_L", "D_M", "D_L", "K", "delay"):
        row[p], row[f"{p}_sd"] = float(par.get(p, math.nan)), float(sd.get(p, math.nan))
    extras = {"lag": ("actuator_lag", "actuator_lag_stddev"),
              "k_ground": ("motor_ground_stiffness", "motor_ground_stiffness_stddev")}
    for p, (key, key_sd) in extras.items():
        row[p], row[f"{p}_sd"] = float(fit.get(key, math.nan)), float(fit.get(key_sd, math.nan))
    for p, table in (("coulomb_m", "friction"), ("coulomb_l", "friction_load")):
        t = fit.get(table, {})
        row[p], row[f"{p}_sd"] = float(t.get(p, math.nan)), float(t.get(f"{p}_stddev", math.nan))
    row["normalized_cost"] = float(fit.get("normalized_cost", math.nan))
    row["warnings"] = WARNING_SEPARATOR.join(str(w) for w in fit.get("warnings", ()))
    return row


def _sha256(path: Path) -> str | None:
    from .logs import sha256_file

    try:
        return sha256_file(path)
    except OSError:
        return None


def fit_task(task: BatchTask, options: FitOptions, command: Sequence[str] | None = None) -> BatchItem:
    """Fit one log as ``sysid fit LOG`` would (the worker's function); a bad log gives an error row.

    Parameters
    ----------
    task : BatchTask
    options : FitOptions
        The batch's fit options (each log's sidecar applies on top, as in ``sysid fit``).
    command : sequence of str, optional
        The batch's command line, recorded in the parameter file's provenance.
    """
    from .params import dumps_params

    path = Path(task.path)
    base = {"file": str(path), "params": None}
    try:
        run = fit_files([path], options, command=command)
    except (InputError, ConvergenceError) as exc:
        message = " ".join(str(exc).split())  # one line
        row = {**base, "sha256": _sha256(path), "status": "error", "error": message, **_experiment(path, options)}
        return BatchItem(row=row)
    except Exception as exc:  # a bug, not a bad log: the batch goes on, the traceback is kept
        message = f"internal error: {type(exc).__name__}: {' '.join(str(exc).split())}"
        row = {**base, "sha256": _sha256(path), "status": "error", "error": message, **_experiment(path, options)}
        return BatchItem(row=row, detail=traceback.format_exc())
    log = run.logs[0] if run.logs else None
    row = {**base, "sha256": log.sha256 if log is not None else _sha256(path), "status": "ok", "error": None,
           **_experiment(path, options, log.meta if log is not None else None),
           **row_from_params(run.paramfile.to_doc()), "params": f"params/{task.name}.params.toml"}
    return BatchItem(row=row, params_text=dumps_params(run.paramfile))


def _warm_worker() -> None:
    """Import the fit's modules once per worker process (not once per log); one FFT thread per
    worker, since the pool already has a worker per core."""
    import sysid.log_fit  # noqa: F401
    import sysid.longfft
    import sysid.log_frf  # noqa: F401
    import sysid.logs  # noqa: F401
    import sysid.params  # noqa: F401

    sysid.longfft.WORKERS = 1


# --------------------------------------------------------------------------- engines
def run_pool(tasks: Sequence[BatchTask], options: FitOptions, jobs: int,
             command: Sequence[str] | None = None) -> Iterator[tuple[int, BatchItem]]:
    """Fit the tasks in a local pool of ``jobs`` processes; yields ``(index, item)`` as they finish.

    Workers are started with ``spawn`` (no state inherited from the parent's threads) and import
    the fit once each. At most two tasks per worker are queued, so stopping the batch loses only
    those in flight.
    """
    import multiprocessing

    jobs = max(int(jobs), 1)
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_warm_worker) as pool:
        pending = {}
        queue = list(enumerate(tasks))[::-1]
        try:
            while queue or pending:
                while queue and len(pending) < 2 * jobs:
                    i, task = queue.pop()
                    pending[pool.submit(fit_task, task, options, command)] = i
                done, _ = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield pending.pop(fut), fut.result()
        except BaseException:
            for fut in pending:
                fut.cancel()
            raise


def _need_dask() -> None:
    """A clear error when Dask distributed (the ``[dask]`` extra) is not installed."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise InputError("--dask: Dask distributed is not installed; install the extra: pip install \".[dask]\"") from None


def run_dask(tasks: Sequence[BatchTask], options: FitOptions, address: str, jobs: int,
             command: Sequence[str] | None = None) -> Iterator[tuple[int, BatchItem]]:
    """Fit the tasks on Dask distributed; yields ``(index, item)`` as they finish.

    ``address`` ``"local"`` starts a local cluster of ``jobs`` single-threaded worker processes for
    the batch's duration; any other value is the address of a running scheduler
    (``tcp://host:8786``), whose workers must be able to read the logs' paths.
    """
    _need_dask()
    from distributed import Client, LocalCluster, as_completed

    cluster = None
    try:
        if address == "local":
            cluster = LocalCluster(n_workers=max(int(jobs), 1), threads_per_worker=1, processes=True,
                                   dashboard_address=None)
            client = Client(cluster)
        else:
            try:
                client = Client(address, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise InputError(f"--dask {address}: cannot reach a Dask scheduler ({' '.join(str(exc).split())})") from None
        with client:
            futures = {client.submit(fit_task, task, options, command, pure=False): i for i, task in enumerate(tasks)}
            try:
                for fut in as_completed(futures):
                    yield futures[fut], fut.result()
            except BaseException:
                client.cancel(list(futures))
                raise
    finally:
        if cluster is not None:
            cluster.close()


# --------------------------------------------------------------------------- the table
def results_frame(rows: Iterable[dict]) -> pd.DataFrame:
    """The results table from rows: the columns of :data:`COLUMNS`, text as str or None, numbers as float."""
    frame = pd.DataFrame(list(rows), columns=list(COLUMNS))
    for c in COLUMNS:
        if c in _TEXT:
            col = frame[c].astype(object)
            frame[c] = col.where(col.notna() & (col != ""), None)  # empty text is None (a CSV cannot tell them apart)
        else:
            frame[c] = pd.to_numeric(frame[c], errors="coerce").astype(float)
    return frame


def read_results(folder: Path) -> pd.DataFrame | None:
    """The table a previous batch wrote in ``folder`` (Parquet, else CSV), or None."""
    folder = Path(folder)
    pq, csv = folder / "results.parquet", folder / "results.csv"
    try:
        if pq.is_file():
            frame = pd.read_parquet(pq)
        elif csv.is_file():
            frame = pd.read_csv(csv, dtype={c: object for c in _TEXT}, keep_default_na=False, na_values={
                c: [""] for c in COLUMNS})
        else:
            return None
    except Exception as exc:  # pyarrow and pandas raise many types for a damaged file
        raise InputError(f"{folder}/results: cannot read the previous results ({' '.join(str(exc).split())}); "
                         "move it away or run without --resume") from None
    missing = [c for c in ("file", "sha256", "status") if c not in frame.columns]
    if missing:
        raise InputError(f"{folder}/results: no column {missing[0]!r}; not a table written by sysid batch")
    return results_frame(frame.to_dict("records"))


def resume_split(tasks: Sequence[BatchTask], hashes: Sequence[str | None], previous: pd.DataFrame | None):
    """What ``--resume`` does with the previous table: the tasks to fit and the rows to keep.

    A task whose SHA-256 has an ok row is not fitted again: that row is reused under the task's
    path and parameter-file name (a folder moved or renamed since is still recognised by content).
    Every other task is fitted: a new log, a log whose bytes changed, a log whose row was an error.
    Previous rows of logs that are not in this batch stay in the table (several folders can be
    batched into one table in turn), unless their row was reused.

    Returns
    -------
    todo : list of int
        Indices of the tasks to fit.
    reused : dict
        Task index -> its row taken from ``previous`` (``file`` and ``params`` set to this task's).
    kept : pandas.DataFrame
        The previous rows of logs not in this batch.
    """
    if previous is None or previous.empty:
        return list(range(len(tasks))), {}, results_frame([])
    records = previous.to_dict("records")
    by_sha: dict = {}
    for k, r in enumerate(records):
        if r["status"] == "ok" and r["sha256"]:
            by_sha.setdefault(r["sha256"], []).append(k)
    todo, reused, consumed = [], {}, set()
    for i, (task, digest) in enumerate(zip(tasks, hashes)):
        found = by_sha.get(digest, []) if digest else []
        if not found:
            todo.append(i)
            continue
        k = next((k for k in found if records[k]["file"] == str(task.path)), found[0])
        consumed.add(k)
        reused[i] = {**records[k], "file": str(task.path), "params": f"params/{task.name}.params.toml",
                     "previous_params": records[k]["params"]}
    current = {str(t.path) for t in tasks}
    kept = [r for k, r in enumerate(records) if k not in consumed and r["file"] not in current]
    return todo, reused, results_frame(kept)


def write_results(folder: Path, frame: pd.DataFrame) -> tuple[Path, Path]:
    """Write ``results.csv`` and ``results.parquet`` atomically (floats to full precision in the CSV)."""
    from .fileio import atomic_path

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    csv, pq = folder / "results.csv", folder / "results.parquet"
    with atomic_path(pq, suffix=".parquet") as tmp:
        frame.to_parquet(tmp, index=False)
    with atomic_path(csv, suffix=".csv") as tmp:
        frame.to_csv(tmp, index=False, float_format="%.17g")
    return csv, pq


def write_params_text(folder: Path, item: BatchItem) -> Path | None:
    """Write an ok item's parameter file to ``folder/params/NAME.params.toml`` (atomically)."""
    from .fileio import write_bytes

    if item.params_text is None or not item.row.get("params"):
        return None
    return write_bytes(Path(folder) / item.row["params"], item.params_text.encode("utf-8"))


def merge(kept: pd.DataFrame | None, rows_by_index: dict) -> pd.DataFrame:
    """The previous rows kept by ``--resume``, then this batch's rows in the order of its tasks
    (the table does not depend on which worker finished first)."""
    new = results_frame(rows_by_index[i] for i in sorted(rows_by_index))
    if kept is None or kept.empty:
        return new
    return pd.concat([kept, new], ignore_index=True)[list(COLUMNS)]


def equal_tables(a: pd.DataFrame, b: pd.DataFrame) -> bool:
    """Same rows, same values (NaN equal to NaN): the check that two engines agree."""
    if list(a.columns) != list(b.columns) or len(a) != len(b):
        return False
    for c in a.columns:
        x, y = a[c].to_numpy(), b[c].to_numpy()
        if c in _TEXT:
            if [v if v is not None else None for v in x] != [v if v is not None else None for v in y]:
                return False
        elif not np.array_equal(x.astype(float), y.astype(float), equal_nan=True):
            return False
    return True


# --------------------------------------------------------------------------- the whole batch
@dataclass(frozen=True)
class BatchSummary:
    """Result of :func:`run_batch`.

    Attributes
    ----------
    table : pandas.DataFrame
        The table written (previous rows kept by ``resume`` first, then this batch's logs in order).
    logs, fitted, reused, failed : int
        This batch's logs; how many were fitted now, taken from the previous table, and have an error row.
    errors : tuple of (str, str)
        ``(file, message)`` of this batch's error rows.
    elapsed : float
        Wall time of the fits [s].
    csv, parquet : Path
        The table's files.
    """

    table: pd.DataFrame
    logs: int
    fitted: int
    reused: int
    failed: int
    errors: tuple
    elapsed: float
    csv: Path
    parquet: Path

    def to_dict(self) -> dict:
        """The counts, errors and files (the rows are in the table's files)."""
        return {"logs": self.logs, "fitted": self.fitted, "reused": self.reused, "failed": self.failed,
                "errors": [{"file": f, "error": e} for f, e in self.errors], "elapsed_s": self.elapsed,
                "rows": int(len(self.table)), "csv": str(self.csv), "parquet": str(self.parquet)}


def run_batch(inputs: Sequence[Path], out: Path, options: FitOptions = FitOptions(), jobs: int | None = None,
              dask: str | None = None, resume: bool = False, command: Sequence[str] | None = None,
              on_start=None, on_item=None, checkpoint: float = 10.0) -> BatchSummary:
    """Fit every log of ``inputs`` and write the table and the parameter files into ``out``.

    Parameters
    ----------
    inputs : sequence of Path
        Logs and folders (:func:`find_logs`).
    out : Path
        Output folder: ``results.csv``, ``results.parquet``, ``params/``.
    options : FitOptions
        The fit's options, for every log.
    jobs : int, optional
        Worker processes (pool) or Dask workers of ``dask="local"``; default :func:`default_jobs`.
    dask : str, optional
        ``"local"`` or a scheduler address: run on Dask (:func:`run_dask`); None: the local pool.
    resume : bool
        Keep the ok rows of the table in ``out`` and fit only the other logs (:func:`resume_split`).
    command : sequence of str, optional
        The command line recorded in the parameter files.
    on_start : callable, optional
        ``on_start(to_fit, reused)`` once the logs are known.
    on_item : callable, optional
        ``on_item(item)`` after each log is fitted (progress).
    checkpoint : float
        The table is rewritten every this many seconds while the batch runs [s], so a stopped
        batch keeps its rows (``resume``). On KeyboardInterrupt it is written, then re-raised.

    Raises
    ------
    InputError
        Bad inputs (missing path, clashing names, an unreadable previous table), before any fit.
    """
    from .fileio import write_bytes

    out = Path(out)
    if dask is not None:
        _need_dask()
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    tasks = find_logs(inputs, exclude=out)
    previous = read_results(out) if resume else None
    hashes = [None] * len(tasks)
    if previous is not None:
        from .logs import sha256_file

        hashes = [sha256_file(t.path) for t in tasks]
    todo, reused, kept = resume_split(tasks, hashes, previous)
    if on_start is not None:
        on_start(len(todo), len(reused))
    rows: dict = {}
    for i, row in reused.items():
        old = out / str(row.pop("previous_params") or "")
        if row["params"] and old.is_file() and old != out / row["params"]:
            write_bytes(out / row["params"], old.read_bytes())
        rows[i] = row
    run = [tasks[i] for i in todo]
    n_jobs = default_jobs() if jobs is None else int(jobs)
    engine = run_dask(run, options, dask, n_jobs, command) if dask is not None else run_pool(run, options, n_jobs, command)
    start = saved = time.perf_counter()
    try:
        for k, item in engine:
            rows[todo[k]] = item.row
            write_params_text(out, item)
            if on_item is not None:
                on_item(item)
            if time.perf_counter() - saved > checkpoint:
                write_results(out, merge(kept, rows))
                saved = time.perf_counter()
    except KeyboardInterrupt:
        write_results(out, merge(kept, rows))
        raise
    elapsed = time.perf_counter() - start
    table = merge(kept, rows)
    csv, pq = write_results(out, table)
    errors = tuple((rows[i]["file"], rows[i]["error"]) for i in sorted(rows) if rows[i]["status"] != "ok")
    return BatchSummary(table=table, logs=len(tasks), fitted=len(run), reused=len(reused), failed=len(errors),
                        errors=errors, elapsed=elapsed, csv=csv, parquet=pq)
