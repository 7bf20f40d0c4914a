"""Atomic file output and provenance records (the I/O edge of the library).

Every output is written to a temporary file in the target folder and renamed
into place, so a failed command leaves nothing half-written.
"""

from __future__ import annotations

import datetime as _dt
import gzip
import os
import sys
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterable

import tomli_w

from .errors import InputError
from .logs import sha256_file

__all__ = ["atomic_path", "write_text", "write_bytes", "write_toml", "write_csv", "provenance", "now_iso", "tool_version"]


def _unwritable(target: Path, err: OSError) -> InputError:
    for parent in Path(target).parents:  # a file where a folder of the path should be (OS: "File exists")
        if parent.exists():
            if not parent.is_dir():
                return InputError(f"{target}: cannot write the output there ({parent} is a file, not a folder)")
            break
    return InputError(f"{target}: cannot write the output there ({err.strerror or err})")


@contextmanager
def atomic_path(target: str | Path, suffix: str = ""):
    """Yield a temporary path next to ``target``; rename it onto ``target`` on success. A target
    that cannot be written (a folder, a path under a file, a place without permission) is an
    :class:`InputError` naming it; the temporary file is removed."""
    target = Path(target)
    if target.is_dir():
        raise InputError(f"{target}: is a folder; expected the name of a file to write")
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=suffix or ".tmp", dir=target.parent)
    except OSError as err:
        raise _unwritable(target, err) from None
    os.close(fd)
    tmp = Path(tmp)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes owner-only files; outputs get the usual mode
    try:
        yield tmp
        try:
            os.replace(tmp, target)
        except OSError as err:
            raise _unwritable(target, err) from None
    finally:
        if tmp.exists():
            tmp.unlink()


def write_bytes(target: str | Path, data: bytes) -> Path:
    with atomic_path(target) as tmp:
        tmp.write_bytes(data)
    return Path(target)


def write_text(target: str | Path, text: str) -> Path:
    return write_bytes(target, text.encode("utf-8"))


def write_toml(target: str | Path, doc: dict) -> Path:
    return write_bytes(target, tomli_w.dumps(doc).encode("utf-8"))


def write_csv(target: str | Path, frame, float_format: str = "%.10g") -> Path:
    """Write a DataFrame as CSV (gzip-compressed when the name ends in .gz)."""
    target = Path(target)
    if target.name.endswith(".gz"):
        # gzip.compress writes no file name and mtime 0: byte-reproducible (pandas' gzip
        # would record the temporary file's name in the header)
        text = frame.to_csv(index=False, float_format=float_format)
        return write_bytes(target, gzip.compress(text.encode("utf-8"), mtime=0))
    with atomic_path(target) as tmp:
        frame.to_csv(tmp, index=False, float_format=float_format)
    return target


def tool_version() -> str:
    try:
        from importlib.metadata import version

        return version("twomass-sysid")
    except Exception:
        return "unknown"


def now_iso() -> str:
    """Current UTC time, or SOURCE_DATE_EPOCH when set (reproducible builds)."""
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = (
        _dt.datetime.fromtimestamp(int(epoch), tz=_dt.timezone.utc)
        if epoch
        else _dt.datetime.now(tz=_dt.timezone.utc).replace(microsecond=0)
    )
    return when.isoformat().replace("+00:00", "Z")


def provenance(inputs: Iterable[str | Path] = (), command: list[str] | None = None, hashes: dict | None = None) -> dict:
    """The ``[provenance]`` table: tool version, inputs with SHA-256, date, command line.

    ``hashes`` maps input paths to SHA-256 digests already computed (e.g. ``Log.sha256``)
    so that large logs are not read twice.
    """
    files = [Path(p) for p in inputs]
    known = {str(Path(k)): v for k, v in (hashes or {}).items()}
    argv = command if command is not None else ["sysid", *sys.argv[1:]]
    return {
        "tool": "twomass-sysid",
        "version": tool_version(),
        "date": now_iso(),
        "command": " ".join(argv),
        "inputs": [{"file": p.name, "sha256": known.get(str(p)) or sha256_file(p)} for p in files],
    }
