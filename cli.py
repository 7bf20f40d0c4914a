"""The ``sysid`` command line: argument parsing, progress and errors; no math.

Each command reads its inputs through ``sysid``/``experiments``, calls pure
functions and writes outputs atomically. Bad input (:class:`sysid.errors.InputError`)
ends in one line on stderr and exit code 2.
"""

from __future__ import annotations

import json
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer

from sysid.errors import ConvergenceError, InputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Identify and evaluate elastic robot joints (two-mass model, stiffness curve, DOB joint-torque control).",
)

# ---------------------------------------------------------------- common options
MapOpt = Annotated[
    Optional[list[str]],
    typer.Option("--map", help="SIGNAL=COLUMN[:UNIT], repeatable; overrides the sidecar's [signals]."),
]
MetaOpt = Annotated[Optional[Path], typer.Option("--meta", help="Sidecar TOML (default: LOG.toml next to LOG).")]
GearOpt = Annotated[Optional[float], typer.Option("--gear-ratio", help="Gear ratio R (overrides the sidecar).")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output file.")]
ReportOpt = Annotated[Optional[Path], typer.Option("--report", help="Also write a PDF report to this file.")]
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or messages on stderr.")]


def say(message: str, quiet: bool = False) -> None:
    """A message for the user, on stderr (stdout is kept for --json)."""
    if not quiet:
        typer.echo(message, err=True)


def emit_json(obj) -> None:
    """Print one JSON object on stdout (non-finite floats become null)."""
    typer.echo(json.dumps(_json_safe(obj), indent=2, sort_keys=False))


def _json_safe(obj):
    import math

    import numpy as np

    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        v = float(obj)
        return v if math.isfinite(v) else None
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


@contextmanager
def progress(description: str, total: float | None = None, quiet: bool = False):
    """A rich progress bar on stderr; a no-op when quiet or stderr is not a terminal.

    Yields a callable ``advance(n=1)``.
    """
    if quiet or not sys.stderr.isatty():
        yield lambda n=1: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn

    with Progress(
        TextColumn("{task.description}"), BarColumn(), TimeElapsedColumn(), console=Console(stderr=True), transient=True
    ) as bar:
        task = bar.add_task(description, total=total)
        yield lambda n=1: bar.advance(task, n)


def check_outputs_differ(inputs, outputs) -> None:
    """Refuse to write an output onto one of the inputs (inputs are never modified)."""
    ins = {Path(p).resolve() for p in inputs}
    for out in outputs:
        if out is not None and Path(out).resolve() in ins:
            raise InputError(f"{out}: output would overwrite an input file; choose another --out")


# ---------------------------------------------------------------- info (foundation)
# ---------------------------------------------------------------- excite (foundation)
# ---------------------------------------------------------------- simulate (foundation, evaluation)
# ---------------------------------------------------------------- frf (identification)
# ---------------------------------------------------------------- fit (identification)
# ---------------------------------------------------------------- stiffness
# ---------------------------------------------------------------- evaluate
# ---------------------------------------------------------------- report, export
# ---------------------------------------------------------------- demo


def main() -> None:
    """Console entry point: bad input becomes one line and exit code 2."""
    try:
        app()
    except InputError as exc:
        typer.echo(f"sysid: error: {exc}", err=True)
        sys.exit(2)
    except ConvergenceError as exc:
        typer.echo(f"sysid: failed: {exc}", err=True)
        sys.exit(1)


if __name__ == "__main__":
    main()
