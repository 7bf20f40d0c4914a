"""Writing simulated logs: the log file and its sidecar, as a bench's logger writes them (I/O edge).

:func:`write_simlog` writes a :class:`sysid.simulator.SimLog` (``.csv``, ``.csv.gz`` or
``.parquet``) and its sidecar ``LOG.toml`` with the provenance, each atomically.
"""

from __future__ import annotations

from pathlib import Path

from .errors import InputError

__all__ = ["LOG_SUFFIXES", "check_log_name", "write_simlog"]

#: File names a simulated log may have.
LOG_SUFFIXES = (".csv", ".csv.gz", ".parquet")


def check_log_name(path: Path, flag: str = "--out") -> None:
    """Refuse a folder or a name that is not a log file (before anything is simulated)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{flag} {path}: is a folder, expected a log file name")
    if not path.name.endswith(LOG_SUFFIXES):
        raise InputError(f"{flag} {path}: expected a file name ending in .csv, .csv.gz or .parquet")


def write_simlog(path, simlog) -> tuple[Path, Path]:
    """Write ``simlog``'s frame to ``path`` and its sidecar tables to ``LOG.toml`` next to it.

    Parameters
    ----------
    path : str or Path
        ``.csv``, ``.csv.gz`` (gzip without name or time in the header, so that reruns are
        byte-identical) or ``.parquet``.
    simlog : sysid.simulator.SimLog
        As :func:`sysid.simulate` returns it; ``[provenance]`` (tool, date, ``simlog.inputs``
        with their SHA-256) is added to the sidecar.

    Returns
    -------
    (Path, Path)
        The log and the sidecar written.
    """
    from .fileio import atomic_path, provenance, write_csv, write_toml
    from .logs import sidecar_path

    path = Path(path)
    check_log_name(path)
    frame = simlog.frame
    tables = {**simlog.meta, "provenance": provenance(simlog.inputs)}
    if path.name.endswith(".parquet"):
        with atomic_path(path) as tmp:
            frame.to_parquet(tmp, index=False)
    elif path.name.endswith(".gz"):
        # own gzip stream: no file name or time in the header, so reruns are byte-identical
        # (fileio.write_csv stores the random temporary name in the gzip header)
        import gzip
        import io

        with atomic_path(path) as tmp, open(tmp, "wb") as raw:
            with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
                with io.TextIOWrapper(gz, encoding="utf-8", newline="") as text:
                    frame.to_csv(text, index=False, float_format="%.10g")
    else:
        write_csv(path, frame)
    side = sidecar_path(path)
    write_toml(side, tables)
    return path, side
