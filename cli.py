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
def _info_text(info) -> str:
    """Human-readable form of a :class:`sysid.info.LogInfo`."""
    out = [
        f"file        {info.file}",
        f"rows        {info.rows}  ({info.columns} columns in the file)",
        f"duration    {info.duration:.6g} s",
        f"sample rate {info.fs:.6g} Hz  (dt {info.dt:.6g} s, median step)",
        f"jitter      max {100 * info.jitter_max:.3g} %  std {100 * info.jitter_std:.3g} %  of dt",
        f"sidecar     {info.sidecar or '(none)'}" + (f"  tables: {', '.join(info.tables)}" if info.tables else ""),
    ]
    if info.gear_ratio is not None:
        out.append(f"gear ratio  {info.gear_ratio:g}")
    out.append("signals")
    width = max(len(s.name) for s in info.signals)
    for s in info.signals:
        src = s.column + (f" [{s.unit}]" if s.unit else "")
        out.append(
            f"  {s.name:<{width}}  min {s.min:<12.6g} max {s.max:<12.6g} mean {s.mean:<12.6g} rms {s.rms:<12.6g} <- {src}"
        )
    ms = info.multisine
    if ms is None:
        out.append("multisine   none found (no [excitation] in the sidecar; r and tau_m are not periodic)")
    else:
        how = "from the sidecar" if ms.source == "sidecar" else "detected"
        out.append(f"multisine   {how}, in {ms.signal}")
        out.append(f"  period    {ms.period:.6g} s = {ms.samples_per_period} samples; {ms.periods_in_log:.4g} periods in the log")
        extra = [f"{k} {v}" for k, v in (("periods", ms.periods), ("transient", ms.transient_periods),
                                           ("realizations", ms.realizations)) if v is not None]
        if extra:
            out.append(f"  sidecar   {', '.join(extra)}")
        out.append(f"  lines     {ms.n_lines} from {ms.f_min:.6g} to {ms.f_max:.6g} Hz, {ms.grid} grid, {ms.spacing} spacing")
    for note in info.notes:
        out.append(f"note: {note}")
    return "\n".join(out)


@app.command("info")
def info_cmd(
    log: Annotated[Path, typer.Argument(help="Log file (CSV, CSV.gz or Parquet).")],
    map_: MapOpt = None,
    meta: MetaOpt = None,
    json_: JsonOpt = False,
) -> None:
    """What is in a log: duration, sample rate, jitter, signals and ranges, the multisine period and lines."""
    from sysid.info import summarize_log
    from sysid.logs import read_log

    info = summarize_log(read_log(log, maps=map_, meta=meta))
    if json_:
        emit_json(info.to_dict())
    else:
        typer.echo(_info_text(info))


# ---------------------------------------------------------------- excite (foundation)
def _flag_number(flag: str, text, kind=float, unit: str = ""):
    """Parse a numeric flag ourselves so a bad value is one InputError line naming the flag."""
    if text is None:
        return None
    try:
        value = kind(text)
    except (TypeError, ValueError):
        what = "an integer" if kind is int else "a number"
        raise InputError(f"{flag} {text!r}: expected {what}{unit}") from None
    return value


@app.command("excite")
def excite_cmd(
    fs: Annotated[str, typer.Option("--fs", metavar="HZ", help="Sample rate [Hz].")] = "10000",
    period: Annotated[Optional[str], typer.Option("--period", metavar="S", help="Period [s] (default 1 s).")] = None,
    samples: Annotated[Optional[str], typer.Option("--samples", metavar="N", help="Period [samples] (instead of --period).")] = None,
    fmin: Annotated[str, typer.Option("--fmin", metavar="HZ", help="Lowest line [Hz].")] = "1",
    fmax: Annotated[str, typer.Option("--fmax", metavar="HZ", help="Highest line [Hz].")] = "1000",
    lines: Annotated[Optional[str], typer.Option("--lines", metavar="N", help="Number of lines (default: every bin of the grid; needed for log spacing).")] = None,
    grid: Annotated[str, typer.Option("--grid", help="full | odd | random-odd.")] = "full",
    group: Annotated[str, typer.Option("--group", metavar="N", help="random-odd: one line left out per N odd lines.")] = "3",
    spacing: Annotated[str, typer.Option("--spacing", help="linear | log.")] = "linear",
    phases: Annotated[str, typer.Option("--phases", help="random | schroeder.")] = "random",
    crest: Annotated[str, typer.Option("--crest", help="Crest-factor minimization: none | clip | lp.")] = "none",
    rms: Annotated[str, typer.Option("--rms", metavar="NM", help="Signal rms [N m].")] = "1",
    periods: Annotated[str, typer.Option("--periods", metavar="N", help="Periods written to the CSV.")] = "1",
    seed: Annotated[Optional[str], typer.Option("--seed", metavar="INT", help="Seed of random phases and line omission.")] = None,
    out: Annotated[Path, typer.Option("--out", "-o", help="CSV file (columns t [s], r [N m]); sidecar TOML next to it.")] = Path("multisine.csv"),
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Design a multisine and write it as CSV for the bench, with its [excitation] definition in the sidecar."""
    from sysid.excitation import design_multisine, write_excitation
    from sysid.fileio import provenance
    from sysid.logs import sidecar_path

    fs_v = _flag_number("--fs", fs, float, " [Hz]")
    if period is not None and samples is not None:
        raise InputError("--period and --samples both given: give the period one way")
    if samples is not None:
        n = _flag_number("--samples", samples, int)
    else:
        per = _flag_number("--period", period if period is not None else "1", float, " [s]")
        if not per > 0 or not fs_v > 0:
            raise InputError(f"--period {per:g}: expected a positive period [s] (with a positive --fs)")
        exact = per * fs_v
        n = int(round(exact))
        if abs(exact - n) > 1e-6 * max(1.0, exact):
            raise InputError(f"--period {per:g} s at --fs {fs_v:g} Hz is {exact:.6g} samples; expected a whole number")
    n_periods = _flag_number("--periods", periods, int)
    if n_periods < 1:
        raise InputError(f"--periods {n_periods}: expected an integer >= 1")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected a CSV file name")
    if not out.name.endswith((".csv", ".csv.gz")):
        raise InputError(f"--out {out}: expected a file name ending in .csv or .csv.gz")
    ms = design_multisine(
        fs_v, n, _flag_number("--fmin", fmin, float, " [Hz]"), _flag_number("--fmax", fmax, float, " [Hz]"),
        n_lines=_flag_number("--lines", lines, int), grid=grid, spacing=spacing, phases=phases, crest=crest,
        rms=_flag_number("--rms", rms, float, " [N m]"), seed=_flag_number("--seed", seed, int),
        group=_flag_number("--group", group, int),
    )
    csv_path, side = write_excitation(out, ms, n_periods, signal="r", extra={"provenance": provenance()})
    summary = {
        "csv": str(csv_path), "sidecar": str(side), "fs": ms.fs, "samples_per_period": ms.samples_per_period,
        "period": ms.period, "periods": n_periods, "grid": ms.grid, "n_lines": int(ms.lines.size),
        "f_min": float(ms.f[0]), "f_max": float(ms.f[-1]), "rms": ms.rms, "crest_factor": ms.crest_factor,
    }
    if json_:
        emit_json(summary)
    else:
        say(f"wrote {csv_path} ({n_periods} x {ms.samples_per_period} samples) and {sidecar_path(Path(csv_path))}: "
            f"{ms.lines.size} lines {ms.f[0]:.6g}-{ms.f[-1]:.6g} Hz, rms {ms.rms:.6g} N m, crest factor {ms.crest_factor:.3f}",
            quiet)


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
