"""The ``sysid`` command line: argument parsing, progress, messages and output files; no math.

Each command calls the Python API (:mod:`sysid.api`: ``sysid.read_log``, ``sysid.info``,
``sysid.frf``, ``sysid.fit``, ``sysid.stiffness``, ``sysid.simulate``; :mod:`experiments.api`:
``experiments.evaluate``, ``experiments.simulate``), prints the result's ``.to_dict()`` for
``--json`` or its text summary (:mod:`sysid.text`), and writes outputs atomically. Bad input
(:class:`sysid.errors.InputError`) ends in one line on stderr and exit code 2.
"""

from __future__ import annotations

import functools
import inspect
import json
import math
import sys
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Optional

import typer

from sysid.api import parse_number as _flag_number
from sysid.errors import ConvergenceError, InputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    help="Identify and evaluate elastic robot joints (two-mass model, stiffness curve, DOB joint-torque control).",
)


def Flag(*decls, **kw):
    """``typer.Option`` for a flag: no value type in its help row (typer would print ``<bool>``)."""
    return typer.Option(*decls, metavar="", **kw)


def _version(value: bool) -> None:
    """``--version``: the installed package's version, then exit."""
    if value:
        from sysid.fileio import tool_version

        typer.echo(f"sysid (twomass-sysid) {tool_version()}")
        raise typer.Exit()


@app.callback()
def _root(version: Annotated[bool, Flag("--version", callback=_version, is_eager=True,
                                        help="Print the installed version and exit.")] = False) -> None:
    """The program's own options (--version); its help is the app's."""


# ---------------------------------------------------------------- common options
MapOpt = Annotated[
    Optional[list[str]],
    typer.Option("--map", help="SIGNAL=\\[-]COLUMN\\[:UNIT], repeatable (a leading - negates the column; "
                 "{joint} in COLUMN is filled from --joint); overrides the sidecar's \\[signals] table."),
]
JointOpt = Annotated[Optional[str], typer.Option("--joint", metavar="N", help="Joint number filled into {joint} of mapped column names (overrides \\[experiment] joint).")]
KtOpt = Annotated[Optional[str], typer.Option("--torque-constant", metavar="KT", help="Torque constant [N m/A] for signals mapped in A (overrides \\[experiment] torque_constant; without it K_t = 1 and the parameters are per N m/A).")]
MetaOpt = Annotated[Optional[Path], typer.Option("--meta", help="Sidecar TOML (default: LOG.toml next to LOG).")]
GearOpt = Annotated[Optional[float], typer.Option("--gear-ratio", help="Gear ratio R (overrides the sidecar).")]
OutOpt = Annotated[Optional[Path], typer.Option("--out", "-o", help="Output file.")]
ReportOpt = Annotated[Optional[Path], typer.Option("--report", help="Also write a PDF report to this file.")]
BandOpt = Annotated[Optional[str], typer.Option("--band", metavar="FMIN:FMAX",
                                                 help="Use only the lines from FMIN to FMAX [Hz] (either may be empty).")]
ExcludeOpt = Annotated[Optional[list[str]], typer.Option("--exclude", metavar="FMIN:FMAX",
                                                         help="Leave out the lines from FMIN to FMAX [Hz], repeatable.")]
JsonOpt = Annotated[bool, Flag("--json", help="Print one JSON object on stdout.")]
QuietOpt = Annotated[bool, Flag("--quiet", "-q", help="No progress bar or messages on stderr.")]
LogFsOpt = Annotated[Optional[str], typer.Option(
    "--fs", metavar="HZ", help="The controller's sample rate [Hz] behind the log's stamps (overrides \\[experiment] fs); "
                               "default: the rate the stamps follow.")]


def _read_logs(paths, map_=None, meta=None, joint=None, torque_constant=None, quiet=False, what="reading logs", fs=None):
    """Read logs with the common mapping flags (``--map``, ``--meta``, ``--joint``, ``--torque-constant``,
    ``--fs``), as the API does (:func:`sysid.api.read_logs`), with a progress bar."""
    from sysid.api import read_logs

    read = dict(map=map_, meta=meta, joint=joint, torque_constant=torque_constant, fs=fs)
    with progress(what, total=len(paths), quiet=quiet) as advance:
        return read_logs(paths, read, advance) if paths else []


def _warn_conventions(logs, R, quiet: bool = False) -> tuple:
    """Print the logs' convention remarks (signs, gear ratio, time unit, torque unit) as warnings."""
    from sysid.conventions import logs_notes

    notes = logs_notes(logs, R)
    for note in notes:
        say(f"warning: {note}", quiet)
    return notes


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


def check_pdf(path: Optional[Path], flag: str = "--report") -> None:
    """A report's file name must end in .pdf (a PDF written as report.txt opens as nothing)."""
    if path is not None and Path(path).suffix.lower() != ".pdf":
        raise InputError(f"{flag} {path}: expected a file name ending in .pdf (the report is a PDF)")


def check_outputs_differ(inputs, outputs, folders: bool = False) -> None:
    """Refuse to write an output onto one of the inputs or a log's sidecar (inputs are never
    modified), or (unless the outputs are ``folders``) onto a folder, before any work is done."""
    from sysid.logs import sidecar_path

    ins = set()
    for p in map(Path, inputs):
        ins.add(p.resolve())
        if sidecar_path(p).is_file():  # a log's sidecar (LOG.toml beside it) is read with it: an input too
            ins.add(sidecar_path(p).resolve())
    for out in outputs:
        if out is not None and Path(out).resolve() in ins:
            raise InputError(f"{out}: output would overwrite an input file; choose another --out")
        if out is not None and not folders and Path(out).is_dir():
            raise InputError(f"{out}: is a folder; expected the name of a file to write")


def _with_flags(table, into: str, build, defaults=None, omit=()):
    """A decorator giving a command the flags of ``table`` after its own; it receives
    ``build(values, rows)`` as its ``into`` argument.

    ``table`` rows are (parameter name, typer annotation, default, key); ``defaults`` changes some
    defaults and ``omit`` leaves rows out. The wrapper's signature is what typer reads; called from
    Python (as ``demo`` does), the flags left out take their defaults.
    """
    rows = [(name, ann, (defaults or {}).get(name, default), key) for name, ann, default, key in table
            if name not in omit]
    unknown = set(defaults or {}).union(omit) - {row[0] for row in table}
    if unknown:
        raise ValueError(f"{into}: no flags {sorted(unknown)}")

    def decorate(command):
        sig = inspect.signature(command, eval_str=True)
        own = [p for p in sig.parameters.values() if p.name != into]
        extra = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=ann)
                 for name, ann, default, _key in rows]

        @functools.wraps(command)
        def wrapper(**kwargs):
            values = {name: kwargs.pop(name, default) for name, _ann, default, _key in rows}
            return command(**{into: build(values, rows)}, **kwargs)

        params = own + extra
        wrapper.__signature__ = sig.replace(parameters=params)
        wrapper.__annotations__ = {p.name: p.annotation for p in params}
        return wrapper

    return decorate


# ---------------------------------------------------------------- info (foundation)
@app.command("info")
def info_cmd(
    log: Annotated[Path, typer.Argument(help="Log file (CSV, CSV.gz or Parquet).")],
    map_: MapOpt = None,
    meta: MetaOpt = None,
    gear_ratio: GearOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    json_: JsonOpt = False,
) -> None:
    """What is in a log: duration, sample rate, jitter, signals and ranges, the multisine period and lines,
    the motor/load travel ratio and the sign conventions."""
    from sysid.api import info
    from sysid.text import info_text

    summary = info(log, R=gear_ratio, map=map_, meta=meta, joint=joint, torque_constant=torque_constant, fs=fs)
    if json_:
        emit_json(summary.to_dict())
    else:
        typer.echo(info_text(summary))


# ---------------------------------------------------------------- excite (foundation)
@app.command("excite")
def excite_cmd(
    fs: Annotated[str, typer.Option("--fs", metavar="HZ", help="Sample rate [Hz].")] = "10000",
    period: Annotated[Optional[str], typer.Option("--period", metavar="S", help="Period \\[s] (default 1 s).")] = None,
    samples: Annotated[Optional[str], typer.Option("--samples", metavar="N", help="Period \\[samples] (instead of --period).")] = None,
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
    out: Annotated[Path, typer.Option("--out", "-o", help="CSV file (columns t \\[s], r \\[N m]); sidecar TOML next to it.")] = Path("multisine.csv"),
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Design a multisine and write it as CSV for the bench, with its definition (excitation table) in the sidecar."""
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
    say(f"wrote {csv_path} ({n_periods} x {ms.samples_per_period} samples) and {sidecar_path(Path(csv_path))}: "
        f"{ms.lines.size} lines {ms.f[0]:.6g}-{ms.f[-1]:.6g} Hz, rms {ms.rms:.6g} N m, crest factor {ms.crest_factor:.3f}",
        quiet)


# ---------------------------------------------------------------- simulate (foundation, evaluation)
# `sysid simulate SCENARIO`: one sub-command per scenario over `sysid.simulate` (open loop) and
# `experiments.simulate` (the joint-torque controllers). The bench options every scenario shares are
# declared once (SIM_FLAGS, given by `with_sim_flags`), the built-in multisine's once
# (MULTISINE_FLAGS); a new scenario is one `@simulate_app.command(NAME)` function that hands its
# simulation to `_simulate`.
simulate_app = typer.Typer(
    no_args_is_help=True,
    help="Bench simulator: write a log and its sidecar (with a truth table of every setting used) like a real bench would.",
)
app.add_typer(simulate_app, name="simulate")

SimOut = Annotated[Path, typer.Option("--out", "-o", help="Log file: .csv, .csv.gz or .parquet; sidecar LOG.toml next to it.")]
SeedOpt = Annotated[str, typer.Option("--seed", metavar="INT", help="Seed of every random stream (bit-reproducible output).")]

#: The bench options of every ``sysid simulate`` scenario, declared once: (parameter name, typer
#: annotation, default, keyword of :func:`sysid.simulate`). A scenario takes them through
#: :func:`with_sim_flags` (which may change a default or leave some out).
SIM_FLAGS = (
    ("plant", Annotated[str, typer.Option("--plant", help="paper (Table 1, R = 1) | cobot (R = 101, harmonic drive).")], "paper", "plant"),
    ("set_", Annotated[Optional[list[str]], typer.Option("--set", metavar="NAME=VALUE", help="Override a plant or bench setting (repeatable), e.g. K=80, delay_samples=2, motor_coulomb=0.02, hysteresis=1.5.")], None, "set"),
    ("curve", Annotated[Optional[str], typer.Option("--curve", help="Stiffness curve: linear | cubic | three-segment (default: the plant's).")], None, "curve"),
    ("fs", Annotated[Optional[str], typer.Option("--fs", metavar="HZ", help="Sample rate [Hz] (default: paper 10000, cobot 4000).")], None, "fs"),
    ("seed", SeedOpt, "0", "seed"),
    ("delay_samples", Annotated[Optional[str], typer.Option("--delay-samples", metavar="N", help="Actuation delay in samples (default 1).")], None, "delay_samples"),
    ("tau_s_noise", Annotated[Optional[str], typer.Option("--tau-s-noise", metavar="NM", help="Torque-sensor noise std [N m].")], None, "tau_s_noise"),
    ("current_noise", Annotated[Optional[str], typer.Option("--current-noise", metavar="NM", help="Current-loop torque noise std [N m].")], None, "current_noise"),
    ("jitter", Annotated[Optional[str], typer.Option("--jitter", metavar="REL", help="Timestamp jitter: max relative deviation of a time step (default 0.15 with --columns vendor, else 0).")], None, "jitter"),
    ("stamps", Annotated[str, typer.Option("--stamps", help="Timestamp model: uniform (--jitter) | logger (a robot's "
                                           "logging thread: late-early stamp pairs, heavy-tailed jitter, dropped samples).")], "uniform", "stamps"),
    ("drop_rate", Annotated[Optional[str], typer.Option("--drop-rate", metavar="FRAC", help="--stamps logger: fraction of "
                                                         "the clock's slots without a sample (default 0.015).")], None, "drop_rate"),
    ("ideal_", Annotated[bool, Flag("--ideal", help="Every non-ideal effect off: the model's equations only.")], False, "ideal"),
    ("columns", Annotated[str, typer.Option("--columns", help="canonical (SI, canonical names) | vendor (q[0] counts, ms, mNm, 100 columns).")], "canonical", "columns"),
    ("angle_unit", Annotated[str, typer.Option("--angle-unit", help="vendor columns: counts (24-bit multi-turn) | deg.")], "counts", "angle_unit"),
    ("no_signals_table", Annotated[bool, Flag("--no-signals-table", help="vendor columns: leave the signals table out of the sidecar (read with --map).")], False, "no_signals_table"),
    ("torque_decimals", Annotated[str, typer.Option("--torque-decimals", metavar="N", help="Logger resolution of torques: decimals in N m.")], "6", "torque_decimals"),
    ("angle_decimals", Annotated[str, typer.Option("--angle-decimals", metavar="N", help="Logger resolution of angles: decimals in rad.")], "9", "angle_decimals"),
)

#: The built-in multisine's options (multisine and position-hold), entries as in SIM_FLAGS.
MULTISINE_FLAGS = (
    ("excitation", Annotated[Optional[Path], typer.Option("--excitation", help="Multisine from `sysid excite` (CSV with sidecar) instead of the built-in design.")], None, "excitation"),
    ("periods", Annotated[str, typer.Option("--periods", metavar="N", help="Periods per realization, transient ones included.")], "4", "periods"),
    ("transient_periods", Annotated[str, typer.Option("--transient-periods", metavar="N", help="Transient periods at the start of each realization.")], "1", "transient_periods"),
    ("realizations", Annotated[str, typer.Option("--realizations", metavar="N", help="Realizations (new random phases each).")], "2", "realizations"),
    ("samples", Annotated[str, typer.Option("--samples", metavar="N", help="Built-in multisine: period in samples.")], "20000", "samples"),
    ("fmin", Annotated[str, typer.Option("--fmin", metavar="HZ", help="Built-in multisine: lowest line [Hz].")], "1", "fmin"),
    ("fmax", Annotated[str, typer.Option("--fmax", metavar="HZ", help="Built-in multisine: highest line [Hz].")], "500", "fmax"),
    ("grid", Annotated[str, typer.Option("--grid", help="Built-in multisine: full | odd | random-odd.")], "random-odd", "grid"),
    ("rms", Annotated[str, typer.Option("--rms", metavar="NM", help="Built-in multisine: rms [N m].")], "0.2", "rms"),
)


def _sim_keywords(flags: dict, rows) -> dict:
    """The parsed flag values as keywords of :func:`sysid.simulate` (``--no-signals-table`` as ``signals_table``)."""
    out = {key: flags[name] for name, _ann, _default, key in rows}
    if "no_signals_table" in out:
        out["signals_table"] = not out.pop("no_signals_table")
    return out


def with_sim_flags(omit=(), **defaults):
    """Give a simulate command the bench options (:data:`SIM_FLAGS`) after its own, with other
    ``defaults`` or some left out (``omit``); it receives them as ``bench`` (keywords of
    :func:`sysid.simulate`)."""
    return _with_flags(SIM_FLAGS, "bench", _sim_keywords, defaults, omit)


def with_multisine_flags(command):
    """Give a simulate command the built-in multisine's options (:data:`MULTISINE_FLAGS`), received as
    ``multisine`` (keywords of :func:`sysid.simulate`)."""
    return _with_flags(MULTISINE_FLAGS, "multisine", _sim_keywords)(command)


def _simulate(make, out: Path, json_: bool, quiet: bool, inputs=()) -> None:
    """Run ``make()`` (a simulation returning a SimLog), write the log and its sidecar, report."""
    from sysid.simio import check_log_name

    check_log_name(out)
    check_outputs_differ([p for p in inputs if p is not None], [out])
    with progress("simulating", quiet=quiet):
        simlog = make()
    with progress(f"writing {out.name}", quiet=quiet):
        path, side = simlog.write(out)
    summary = {"log": str(path), "sidecar": str(side), **simlog.to_dict()}
    if json_:
        emit_json(summary)
    say(f"wrote {path} ({summary['samples']} samples, {summary['duration']:.6g} s at {summary['fs']:g} Hz, "
        f"scenario {summary['scenario']}) and {side}", quiet)


@simulate_app.command("multisine")
@with_sim_flags()
@with_multisine_flags
def simulate_multisine_cmd(out: SimOut, json_: JsonOpt = False, quiet: QuietOpt = False, *, multisine, bench) -> None:
    """Open-loop multisine torque excitation (identification log)."""
    from sysid.api import simulate

    _simulate(lambda: simulate("multisine", **multisine, **bench), out, json_, quiet, [multisine["excitation"]])


@simulate_app.command("position-hold")
@with_sim_flags()
@with_multisine_flags
def simulate_position_hold_cmd(
    out: SimOut,
    bandwidth: Annotated[str, typer.Option("--bandwidth", metavar="HZ", help="Position-loop bandwidth [Hz] (sets kp, kd).")] = "5",
    kp: Annotated[Optional[str], typer.Option("--kp", metavar="NM/RAD", help="Proportional gain (overrides --bandwidth).")] = None,
    kd: Annotated[Optional[str], typer.Option("--kd", metavar="NMS/RAD", help="Derivative gain (overrides --bandwidth).")] = None,
    ki: Annotated[str, typer.Option("--ki", metavar="NM/RAD/S", help="Integral gain (0: PD).")] = "0",
    tau_d: Annotated[Optional[str], typer.Option("--tau-d", metavar="S", help="Derivative filter time constant in s.")] = None,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    multisine,
    bench,
) -> None:
    """Closed-loop identification: a PD/PID loop on theta_M holds the joint, the multisine is added as r."""
    from sysid.api import simulate

    gains = dict(bandwidth=bandwidth, kp=kp, kd=kd, ki=ki, tau_d=tau_d)
    _simulate(lambda: simulate("position-hold", **gains, **multisine, **bench), out, json_, quiet,
              [multisine["excitation"]])


#: The options of the non-periodic excitations (noise and chirp), entries as in SIM_FLAGS.
NONPERIODIC_FLAGS = (
    ("duration", Annotated[str, typer.Option("--duration", metavar="S", help="Length of the excitation \\[s].")], "40", "duration"),
    ("rms", Annotated[str, typer.Option("--rms", metavar="NM", help="rms of the excitation [N m].")], "0.3", "rms"),
    ("position_loop", Annotated[str, typer.Option("--position-loop", metavar="HZ", help="Bandwidth of a PD position loop "
                                                  "on theta_M that holds the joint, the excitation added as r [Hz]; 0: open "
                                                  "loop, the joint runs free.")], "0", "position_loop"),
)


def with_nonperiodic_flags(command):
    """Give a simulate command the non-periodic excitations' options (:data:`NONPERIODIC_FLAGS`),
    received as ``excitation`` (keywords of :func:`sysid.simulate`)."""
    return _with_flags(NONPERIODIC_FLAGS, "excitation", _sim_keywords)(command)


@simulate_app.command("noise")
@with_sim_flags(plant="cobot", fs="2000")
@with_nonperiodic_flags
def simulate_noise_cmd(
    out: SimOut,
    cutoff: Annotated[str, typer.Option("--cutoff", metavar="HZ", help="Butterworth low-pass corner [Hz].")] = "300",
    order: Annotated[str, typer.Option("--order", metavar="N", help="Butterworth order.")] = "4",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    excitation,
    bench,
) -> None:
    """Band-limited noise torque (white noise through a Butterworth low-pass): a non-periodic identification log."""
    from sysid.api import simulate

    _simulate(lambda: simulate("noise", cutoff=cutoff, order=order, **excitation, **bench), out, json_, quiet)


@simulate_app.command("chirp")
@with_sim_flags(plant="cobot", fs="2000")
@with_nonperiodic_flags
def simulate_chirp_cmd(
    out: SimOut,
    fmin: Annotated[str, typer.Option("--fmin", metavar="HZ", help="Start frequency of the sweep [Hz].")] = "0.5",
    fmax: Annotated[str, typer.Option("--fmax", metavar="HZ", help="End frequency of the sweep [Hz].")] = "300",
    sweep: Annotated[str, typer.Option("--sweep", help="log (the same time per octave) | linear.")] = "log",
    tail: Annotated[str, typer.Option("--tail", metavar="S", help="Zero input after the sweep \\[s].")] = "0",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    excitation,
    bench,
) -> None:
    """Swept-sine (chirp) torque: a non-periodic identification log."""
    from sysid.api import simulate

    _simulate(lambda: simulate("chirp", fmin=fmin, fmax=fmax, sweep=sweep, tail=tail, **excitation, **bench),
              out, json_, quiet)


@simulate_app.command("stiffness")
@with_sim_flags(plant="cobot")
def simulate_stiffness_cmd(
    out: SimOut,
    amplitude: Annotated[Optional[str], typer.Option("--amplitude", metavar="NM", help="Peak motor torque [N m] (default: reaches about 1.5 T2 or 0.05 rad).")] = None,
    cycles: Annotated[str, typer.Option("--cycles", metavar="N", help="Triangular sweep cycles.")] = "3",
    period: Annotated[str, typer.Option("--period", metavar="S", help="Duration of one cycle in s.")] = "10",
    ramp: Annotated[str, typer.Option("--ramp", metavar="S", help="Corner rounding of the sweep in s.")] = "0.2",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    bench,
) -> None:
    """Load side held, slow triangular motor-torque sweep (loading and unloading branches)."""
    from sysid.api import simulate

    _simulate(lambda: simulate("stiffness", amplitude=amplitude, cycles=cycles, period=period, ramp=ramp, **bench),
              out, json_, quiet)


@simulate_app.command("moving-joint")
@with_sim_flags(omit=("plant", "curve", "delay_samples", "ideal_"))
def simulate_moving_joint_cmd(
    out: SimOut,
    range_: Annotated[str, typer.Option("--range", metavar="LO:HI", help="Joint angles the sweep goes between \\[rad] (LO < 0 < HI).")] = "-2.6:2.6",
    speeds: Annotated[str, typer.Option("--speeds", metavar="V,...", help="One up-and-down cycle per joint speed \\[rad/s].")] = "0.2,0.4",
    gravity: Annotated[str, typer.Option("--gravity", metavar="NM", help="Gravity torque amplitude on the load \\[N m].")] = "65",
    gravity_phase: Annotated[str, typer.Option("--gravity-phase", metavar="RAD", help="Gravity torque G sin(theta_L + phase): the pose of the proximal joints.")] = "0",
    tau_s: Annotated[str, typer.Option("--tau-s", help="current (joint torque from the motor current) | sensor (torque sensor at the output).")] = "current",
    no_kinematic_error: Annotated[bool, Flag("--no-kinematic-error", help="A gear without kinematic error.")] = False,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    bench,
) -> None:
    """A LARA8-like joint (R 101, CSF-25 curve, kinematic error, motor friction) swept slowly through its range under gravity."""
    from sysid.api import simulate

    _simulate(lambda: simulate("moving-joint", range=range_, speeds=speeds, gravity=gravity, gravity_phase=gravity_phase,
                               tau_s=tau_s, kinematic_error=not no_kinematic_error, plant=None, **bench),
              out, json_, quiet)


# simulate disturbance / reference (evaluation): closed loop with the joint-torque controllers
CtrlOpt = Annotated[str, typer.Option("--controller", help="conv1 (PID) | conv2 (torsion-angle DOB) | prop (filtered DOB).")]
MotorDobOpt = Annotated[bool, Flag("--motor-dob", help="Add the motor-side DOB (conv1, prop).")]
KnRatioOpt = Annotated[str, typer.Option("--kn-ratio", metavar="X", help="Conv2's nominal stiffness K_n = X * K.")]
DurationOpt = Annotated[str, typer.Option("--duration", metavar="S", help="Length of the log \\[s].")]
PidOpt = Annotated[Optional[str], typer.Option("--pid", metavar="KP,KI,KD,TAU_D", help="PID gains (default: the paper setting's, experiments/paper.py).")]
TauQOpt = Annotated[str, typer.Option("--tau-q", metavar="S", help="DOB time constant of Q(s) \\[s].")]


@simulate_app.command("disturbance")
@with_sim_flags(jitter="0")
def simulate_disturbance_cmd(
    out: SimOut,
    controller: CtrlOpt = "prop",
    motor_dob: MotorDobOpt = False,
    kn_ratio: KnRatioOpt = "1",
    duration: DurationOpt = "3",
    amplitude: Annotated[str, typer.Option("--amplitude", metavar="NM", help="Load disturbance amplitude [N m].")] = "0.5",
    freq: Annotated[str, typer.Option("--freq", metavar="HZ", help="Load disturbance frequency [Hz].")] = "1",
    pid: PidOpt = None,
    tau_q: TauQOpt = "0.02",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    bench,
) -> None:
    """The paper's experiment: joint torque 0 N m control under a sinusoidal load disturbance d_L."""
    import experiments

    _simulate(lambda: experiments.simulate("disturbance", controller=controller, motor_dob=motor_dob, kn_ratio=kn_ratio,
                                           duration=duration, amplitude=amplitude, freq=freq, pid=pid, tau_q=tau_q,
                                           **bench), out, json_, quiet)


@simulate_app.command("reference")
@with_sim_flags(jitter="0")
def simulate_reference_cmd(
    out: SimOut,
    controller: CtrlOpt = "prop",
    motor_dob: MotorDobOpt = False,
    kn_ratio: KnRatioOpt = "1",
    duration: DurationOpt = "1",
    kind: Annotated[str, typer.Option("--kind", help="Reference: step | sine | square.")] = "step",
    amplitude: Annotated[str, typer.Option("--amplitude", metavar="NM", help="Joint torque reference amplitude [N m].")] = "0.1",
    freq: Annotated[str, typer.Option("--freq", metavar="HZ", help="Frequency of a sine or square reference [Hz].")] = "1",
    start: Annotated[str, typer.Option("--start", metavar="S", help="Time the reference starts \\[s].")] = "0.1",
    disturbance: Annotated[str, typer.Option("--disturbance", metavar="NM", help="Also a 1 Hz load disturbance of this amplitude [N m].")] = "0",
    pid: PidOpt = None,
    tau_q: TauQOpt = "0.02",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    bench,
) -> None:
    """Reference following: joint torque reference step, sine or square wave in closed loop."""
    import experiments

    _simulate(lambda: experiments.simulate("reference", controller=controller, motor_dob=motor_dob, kn_ratio=kn_ratio,
                                           duration=duration, kind=kind, amplitude=amplitude, freq=freq, start=start,
                                           disturbance=disturbance, pid=pid, tau_q=tau_q, **bench),
              out, json_, quiet)


@simulate_app.command("fleet")
def simulate_fleet_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder: ROBOT/jJOINT_DATE.csv.gz with their sidecars.")],
    robots: Annotated[str, typer.Option("--robots", metavar="N", help="Robots (R01, R02, ...).")] = "6",
    joints: Annotated[str, typer.Option("--joints", metavar="N", help="Joint types per robot (1-3).")] = "3",
    dates: Annotated[str, typer.Option("--dates", metavar="N", help="Dates every joint is logged at.")] = "4",
    start: Annotated[str, typer.Option("--start", metavar="YYYY-MM-DD", help="The first date.")] = "2024-01-15",
    every: Annotated[str, typer.Option("--every-months", metavar="N", help="Months between dates.")] = "6",
    spread: Annotated[str, typer.Option("--spread", metavar="REL", help="Relative spread of each parameter between joints of a type.")] = "0.03",
    k_drift: Annotated[str, typer.Option("--k-drift", metavar="REL", help="Relative change of K per year.")] = "-0.01",
    friction_drift: Annotated[str, typer.Option("--friction-drift", metavar="REL", help="Relative change of the motor Coulomb friction per year.")] = "0.10",
    damping_drift: Annotated[str, typer.Option("--damping-drift", metavar="REL", help="Relative change of D_M and D_L per year.")] = "0.05",
    outlier: Annotated[Optional[list[str]], typer.Option("--outlier", metavar="ROBOT:JOINT:PARAM=FACTOR",
                                                         help="Plant an outlier (PARAM: K, D_M, D_L, coulomb_m), repeatable; "
                                                         "default: R02:1:K=0.8 and the last robot's last joint coulomb_m=2.")] = None,
    no_outliers: Annotated[bool, Flag("--no-outliers", help="Plant no outlier.")] = False,
    periods: Annotated[str, typer.Option("--periods", metavar="N", help="Multisine periods per log (the first transient).")] = "5",
    fmt: Annotated[str, typer.Option("--format", help="csv.gz | csv | parquet.")] = "csv.gz",
    seed: SeedOpt = "0",
    quiet: QuietOpt = False,
) -> None:
    """A fleet of robot joints logged at several dates: per-joint spread, stiffness and friction drifting, planted outliers."""
    import time

    from sysid.api import simulate

    if no_outliers and outlier:
        raise InputError("--outlier with --no-outliers: give one of them")
    fleet = simulate("fleet", robots=robots, joints=joints, dates=dates, start=start, every_months=every, spread=spread,
                     k_drift=k_drift, friction_drift=friction_drift, damping_drift=damping_drift,
                     outliers=() if no_outliers else (outlier or None), periods=periods, seed=seed)
    spec = fleet.spec
    t0 = time.perf_counter()
    with progress("simulating the fleet", total=len(fleet.plan()), quiet=quiet) as advance:
        written = fleet.write(out, fmt, progress=advance)
    planted = ", ".join(f"{o.robot} joint {o.joint} {o.parameter} x {o.factor:g}" for o in spec.outliers) or "none"
    say(f"wrote {len(written)} logs ({spec.robots} robots x {spec.joints} joints x {len(spec.dates)} dates) into {out}/ "
        f"in {time.perf_counter() - t0:.1f} s; outliers planted: {planted}", quiet)


# ---------------------------------------------------------------- frf (identification)
@app.command("frf")
def frf_cmd(
    logs: Annotated[list[Path], typer.Argument(help="Logs; several are realizations combined into one BLA.")],
    out: Annotated[Optional[Path], typer.Option("--out", "-o", help="FRF CSV (default: FIRST_LOG.frf.csv here).")] = None,
    outputs: Annotated[Optional[list[str]], typer.Option(
        "--outputs", help="Outputs among theta_m, theta_l, tau_s (comma-separated or repeated; default: those logged).")] = None,
    method: Annotated[str, typer.Option("--method", help="auto | periodic | h1 | lpm | closed-loop.")] = "auto",
    transient_periods: Annotated[Optional[int], typer.Option(
        "--transient-periods", help="Leading periods to drop per realization (default: sidecar, else detected).")] = None,
    gear_ratio: GearOpt = None,
    band: BandOpt = None,
    exclude: ExcludeOpt = None,
    report: ReportOpt = None,
    map_: MapOpt = None,
    meta: MetaOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Nonparametric FRFs tau_m -> theta_m, theta_l, tau_s with noise and distortion levels -> CSV."""
    from sysid.api import band_options
    from sysid.api import frf as estimate_frf
    from sysid.frfio import write_frf_csv
    from sysid.text import frf_text

    out = out if out is not None else Path(logs[0].name.split(".")[0] + ".frf.csv")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected a file name ending in .csv or .csv.gz")
    if not out.name.endswith((".csv", ".csv.gz")):
        raise InputError(f"--out {out}: expected a file name ending in .csv or .csv.gz")
    check_outputs_differ(logs + ([meta] if meta else []), [out, report])
    check_pdf(report)
    band_options(band, exclude)  # a bad flag fails before the logs are read
    read = _read_logs(logs, map_, meta, joint, torque_constant, quiet, fs=fs)
    frf = estimate_frf(read, band=band, exclude=exclude, method=method, outputs=outputs,
                       transient_periods=transient_periods, R=gear_ratio)
    write_frf_csv(out, frf)
    used = list(dict.fromkeys(list(logs) + [lg.meta_path for lg in read if lg.meta_path is not None]))
    _report_hook(report, inputs=used, quiet=quiet, frf=frf, title="Frequency response functions")
    summary = frf.to_dict()
    if json_:
        emit_json({**summary, "out": str(out)})
    say(frf_text(summary), quiet)
    say(f"wrote {out}", quiet)


# ---------------------------------------------------------------- fit (identification)
# ---------------------------------------------------------------- the fit's flags (fit and batch)
#: The flags of ``sysid fit`` that decide one log's fit, declared once: ``sysid fit`` and ``sysid
#: batch`` (where they apply to every log) both take them through :func:`with_fit_flags`, and they
#: reach :func:`sysid.fitjob.fit_files` as one :class:`sysid.fitjob.FitOptions`. Entries: (parameter
#: name, typer annotation, default, FitOptions field). A new fit flag is one entry here, a field of
#: FitOptions and its use in fit_files.
FIT_FLAGS = (
    ("gear_ratio", GearOpt, None, "gear_ratio"),
    ("no_delay", Annotated[bool, Flag("--no-delay", help="Do not estimate the input delay (fix it at 0).")], False, "no_delay"),
    ("no_friction", Annotated[bool, Flag("--no-friction",
                                         help="Logs: do not estimate and model the motor and load friction.")], False, "no_friction"),
    ("lag", Annotated[Optional[bool], Flag("--lag/--no-lag", help="Estimate a first-order actuator (current-loop) "
                                           "lag 1/(1 + s lag) or not; default: kept when the data call for it "
                                           "(likelihood ratio); or give it with --fix lag=SECONDS.")], None, "lag"),
    ("ground", Annotated[Optional[bool], Flag("--ground/--no-ground", help="Estimate a motor stiffness to ground "
                                              "k_ground (the linear part of cogging torque) or not; default: kept "
                                              "when the data call for it (likelihood ratio); or --fix k_ground=N_M_PER_RAD.")], None, "ground"),
    ("cogging", Annotated[Optional[list[int]], typer.Option("--cogging", metavar="ORDER",
                                                            help="Logs: model a cogging torque of this order per motor "
                                                            "revolution (data sheet: slots and poles), repeatable.")], None, "cogging"),
    ("scan_cogging", Annotated[bool, Flag("--scan-cogging/--no-scan-cogging",
                                          help="Logs: look for cogging orders up to 24 per motor revolution "
                                          "(those of which the motor travels 3 periods) and model those the "
                                          "data call for.")], True, "scan_cogging"),
    ("fix", Annotated[Optional[list[str]], typer.Option("--fix", metavar="NAME=VALUE",
                                                        help="Hold a parameter (SI units, delay in s), repeatable.")], None, "fix"),
    ("map_", MapOpt, None, "maps"),
    ("meta", MetaOpt, None, "meta"),
    ("joint", JointOpt, None, "joint"),
    ("torque_constant", KtOpt, None, "torque_constant"),
    ("fs", LogFsOpt, None, "fs"),
    ("band", BandOpt, None, "band"),
    ("exclude", ExcludeOpt, None, "exclude"),
)


def _fit_options(flags: dict):
    """The :class:`sysid.fitjob.FitOptions` of the parsed FIT_FLAGS values (numbers given as text parsed here)."""
    from sysid.fitjob import FitOptions

    flags = dict(flags, joint=_flag_number("--joint", flags["joint"], int),
                 torque_constant=_flag_number("--torque-constant", flags["torque_constant"], float, " [N m/A]"))
    return FitOptions(**{field: flags[name] for name, _ann, _default, field in FIT_FLAGS})


def with_fit_flags(command):
    """Give a command the fit's flags (:data:`FIT_FLAGS`) after its own; it receives them as ``options``
    (a :class:`sysid.fitjob.FitOptions`)."""
    return _with_flags(FIT_FLAGS, "options", lambda values, rows: _fit_options(values))(command)


@app.command("fit")
@with_fit_flags
def fit_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="Multisine logs (several combine into one FRF) or one FRF CSV.")],
    out: Annotated[Optional[Path], typer.Option("--out", "-o",
                                                help="Parameter file (default: FIRST_INPUT.params.toml here).")] = None,
    report: ReportOpt = None,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    options,
) -> None:
    """Grey-box fit of J_M, J_L, D_M, D_L, K (and the delay) to FRFs -> parameter file (schema sysid.params/1)."""
    from sysid.api import fit
    from sysid.params import write_params
    from sysid.text import fit_text

    options.check()
    out = out if out is not None else Path(inputs[0].name.split(".")[0] + ".params.toml")
    check_outputs_differ(list(inputs) + ([Path(options.meta)] if options.meta else []), [out, report])
    check_pdf(report)
    with progress("reading and fitting", total=len(inputs), quiet=quiet) as advance:
        run = fit(inputs, options=options, progress=advance)
    res, pf = run.result, run.paramfile
    write_params(out, pf)
    _report_hook(report, inputs=run.used, quiet=quiet, logs=run.logs, fit=res, params=pf, title="Two-mass fit")
    if json_:
        emit_json({**run.to_dict(), "out": str(out)})
    say(fit_text(res, res.interval95()), quiet)
    say(f"wrote {out}", quiet)
    return res  # for callers such as demo; the console ignores it


# ---------------------------------------------------------------- batch (fleets)
class _BatchProgress:
    """Progress of a batch on stderr: done, failed, rate and time left.

    A rich bar on a terminal; otherwise (a log file, CI) one line every ``every`` seconds.
    """

    def __init__(self, total: int, quiet: bool, every: float = 10.0):
        import time

        self.total, self.quiet, self.every = total, quiet, every
        self.done = self.failed = 0
        self.start = self.last = time.perf_counter()
        self._bar = self._task = None

    def __enter__(self):
        if not self.quiet and sys.stderr.isatty() and self.total:
            from rich.console import Console
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self._bar = Progress(TextColumn("batch"), BarColumn(), MofNCompleteColumn(),
                                 TextColumn("{task.fields[failed]} failed, {task.fields[rate]}"), TextColumn("left"),
                                 TimeRemainingColumn(), console=Console(stderr=True), transient=True)
            self._bar.__enter__()
            self._task = self._bar.add_task("batch", total=self.total, failed=0, rate="-")
        return self

    def __exit__(self, *exc):
        if self._bar is not None:
            self._bar.__exit__(*exc)
        return False

    def rate(self) -> float:
        import time

        elapsed = time.perf_counter() - self.start
        return self.done / elapsed if elapsed > 0 else 0.0

    def line(self) -> str:
        rate = self.rate()
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        left_txt = f"about {left:.0f} s left" if math.isfinite(left) else "time left unknown"
        return f"batch: {self.done}/{self.total} done, {self.failed} failed, {rate:.3g} logs/s, {left_txt}"

    def advance(self, ok: bool) -> None:
        import time

        self.done += 1
        self.failed += 0 if ok else 1
        if self._bar is not None:
            self._bar.update(self._task, advance=1, failed=self.failed, rate=f"{self.rate():.3g} logs/s")
        elif not self.quiet and time.perf_counter() - self.last >= self.every:
            self.last = time.perf_counter()
            say(self.line())


@app.command("batch")
@with_fit_flags
def batch_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="Logs, or folders searched for logs (*.csv, *.csv.gz, *.parquet).")],
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder: results.csv, results.parquet, params/NAME.params.toml.")],
    jobs: Annotated[Optional[str], typer.Option("--jobs", "-j", metavar="N",
                                                help="Worker processes (default: the CPU count).")] = None,
    dask: Annotated[Optional[str], typer.Option("--dask", metavar="local|ADDRESS",
                                                help="Run on Dask distributed: a local cluster of --jobs workers, or "
                                                "the scheduler at ADDRESS (its workers must see the logs' paths). "
                                                "Needs the \\[dask] extra.")] = None,
    resume: Annotated[bool, Flag("--resume", help="Skip logs whose SHA-256 has an ok row in --out's results; "
                                 "keep those rows.")] = False,
    report: Annotated[Optional[Path], typer.Option("--report", help="Also write the fleet report (PDF): parameters "
                                                   "per joint over the dates, the fleet's distribution, outliers.")] = None,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
    *,
    options,
) -> None:
    """The fit of every log (a fleet of joints), in parallel or on Dask -> one results table and parameter files.

    The fit's flags apply to every log; each log's sidecar still applies. A bad log is a row with status error and its message; the batch goes on. Exit code 1 when some log failed.
    """
    from sysid.batch import default_jobs, run_batch

    options.check()
    n_jobs = _flag_number("--jobs", jobs, int) if jobs is not None else None
    if n_jobs is not None and n_jobs < 1:
        raise InputError(f"--jobs {jobs}: expected an integer >= 1")
    check_outputs_differ([p for p in inputs if p.is_file()], [out / "results.csv", out / "results.parquet", report])
    check_pdf(report)
    command = ["sysid", *sys.argv[1:]]
    bars: list = []

    def started(to_fit: int, reused: int) -> None:
        if resume:
            say(f"resume: {reused} of {to_fit + reused} logs already have an ok row, {to_fit} to fit", quiet)
        bars.append(_BatchProgress(to_fit, quiet).__enter__())

    def fitted(item) -> None:
        if item.detail is not None:
            say(f"{item.row['file']}: {item.row['error']}\n{item.detail}")
        bars[0].advance(item.row["status"] == "ok")

    try:
        summary = run_batch(inputs, out, options, jobs=n_jobs, dask=dask, resume=resume, command=command,
                            on_start=started, on_item=fitted)
    except KeyboardInterrupt:
        done = bars[0].done if bars else 0
        say(f"batch: stopped after {done} logs; their rows are in {out}/results.csv (continue with --resume)")
        raise typer.Exit(130)
    finally:
        if bars:
            bars[0].__exit__(None, None, None)
    rate = summary.fitted / summary.elapsed if summary.elapsed > 0 else 0.0
    engine = f"Dask {dask}" if dask is not None else f"{n_jobs or default_jobs()} worker processes"
    say(f"batch: {summary.fitted} logs fitted in {summary.elapsed:.1f} s ({rate:.3g} logs/s, {engine}), {summary.reused} "
        f"kept from the previous table; {summary.logs - summary.failed} ok, {summary.failed} error; the table has "
        f"{len(summary.table)} rows", quiet)
    for file, message in summary.errors:
        say(f"  error: {message}" if file in message else f"  error: {file}: {message}", quiet)
    if report is not None:
        from sysid.fleet import analyse_fleet
        from sysid.report import write_fleet_report

        analysis = analyse_fleet(summary.table)
        path = write_fleet_report(report, analysis, inputs=[summary.csv], command=command)
        say(f"wrote {path}", quiet)
    say(f"wrote {summary.csv}, {summary.parquet} and {out / 'params'}/", quiet)
    if json_:
        doc = summary.to_dict()
        if report is not None:
            doc.update(report=str(report), drifts=[d.to_dict() for d in analysis.drifts],
                       outliers=[c.to_dict() for c in analysis.outliers])
        emit_json(doc)
    if summary.failed:
        raise typer.Exit(1)


# ---------------------------------------------------------------- stiffness
@app.command("stiffness")
def stiffness_cmd(
    logs: Annotated[list[Path], typer.Argument(help="Torsion sweep logs (theta_m, theta_l, tau_s).")],
    gear_ratio: GearOpt = None,
    model: Annotated[
        str, typer.Option("--model", help="linear | cubic | three-segment | spline | auto (BIC, default).")
    ] = "auto",
    params: Annotated[
        Optional[Path], typer.Option("--params", help="Parameter file from `sysid fit`: keep it, add \\[stiffness], cross-check K.")
    ] = None,
    range_: Annotated[
        Optional[str], typer.Option("--range", help="Centred torsion range LO:HI \\[rad] the multisine excited (cross-check).")
    ] = None,
    range_log: Annotated[
        Optional[Path], typer.Option("--range-log", help="Multisine log whose sensor torque gives the excited torsion range (its own sidecar).")
    ] = None,
    points: Annotated[int, typer.Option("--points", help="Points of the dtheta/tau/k lookup table (11-1001).")] = 61,
    no_kinematic_error: Annotated[
        bool, Flag("--no-kinematic-error", help="Moving joint: leave the gear's kinematic error in the torsion.")
    ] = False,
    tau_s: Annotated[
        Optional[str], typer.Option("--tau-s", help="sensor (torque sensor at the output) | current (from the motor current); overrides \\[experiment] tau_s.")
    ] = None,
    out: OutOpt = None,
    report: ReportOpt = None,
    json_: JsonOpt = False,
    map_: MapOpt = None,
    meta: MetaOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """K(dtheta) curve, hysteresis, lost motion and stiffness models -> \\[stiffness] table of a parameter file."""
    from sysid.api import stiffness as analyse
    from sysid.api import stiffness_options
    from sysid.fileio import provenance
    from sysid.params import ParamFile, read_params, write_params
    from sysid.stiffness_analysis import log_gear_ratio
    from sysid.text import stiffness_text

    stiffness_options(model, points, tau_s, range_)  # bad flags fail before anything is read
    if meta is not None and len(logs) > 1:
        raise InputError("--meta applies to one log; give each log its own sidecar LOG.toml")
    inputs = list(logs) + [p for p in (params, range_log, meta) if p is not None]
    check_outputs_differ(inputs, [out, report])
    check_pdf(report)
    fitfile = read_params(params) if params is not None else None
    read = _read_logs(logs, map_, meta, joint, torque_constant, quiet, fs=fs)
    with progress("stiffness", total=1, quiet=quiet) as advance:
        result = analyse(read, R=gear_ratio, model=model, params=params, dtheta_range=range_, range_log=range_log,
                         points=points, kinematic_error=not no_kinematic_error, tau_s=tau_s)
        advance()
    r_note = ""
    if gear_ratio is None and all(log_gear_ratio(lg) is None for lg in read):
        r_note = f" (no --gear-ratio, no R in the sidecar: {'from ' + params.name if fitfile else 'assumed'})"
    _warn_conventions(read, result.R, quiet)
    check = result.cross_check
    if fitfile is not None and abs(fitfile.R - result.R) > 1e-9 * result.R:
        if out is not None:  # one parameter file holds one joint: nothing is written
            raise InputError(f"{params}: R = {fitfile.R:g}, but the sweep's R = {result.R:g}; a parameter file holds "
                             "one joint (give the sweep's --gear-ratio, or write the curve without --params)")
        say(f"stiffness: warning: {params.name} has R = {fitfile.R:g}, the sweep R = {result.R:g}", quiet)
    if fitfile is not None and check is None:
        say("stiffness: no torsion range for the cross-check with the fitted K (give --range LO:HI or --range-log LOG)", quiet)
    if out is not None:
        table = result.to_table(points)
        prov = provenance(inputs, hashes={str(lg.path): lg.sha256 for lg in read})
        if fitfile is not None:
            pf = ParamFile(R=fitfile.R, parameters=dict(fitfile.parameters), stddev=dict(fitfile.stddev),
                           structure=fitfile.structure, provenance=prov,
                           tables={**fitfile.tables, "stiffness": table})
        else:
            pf = ParamFile(R=result.R, provenance=prov, tables={"stiffness": table})
        write_params(out, pf)
    _report_hook(report, inputs=inputs, quiet=quiet, logs=read, stiffness=result, params=fitfile)
    if json_:
        emit_json(result.to_dict())
    say(stiffness_text(result, len(logs), r_note, check, out), quiet)
    return result  # for callers such as demo; the console ignores it


# ---------------------------------------------------------------- evaluate
def _evaluate(logs=None, params=None, stiffness=None, kn_ratios="0.2,1,5", scenario=None, dl_cutoff="30",
              diagnose=True, duration="3", amplitude="0.5", freq="1", map_=None, meta=None, quiet=False, joint=None,
              torque_constant=None, fs=None):
    """:func:`experiments.evaluate` with a progress bar and the logs' convention warnings; returns
    ``(Evaluation, files read)`` (the files for --report hooks)."""
    import experiments
    from experiments.evaluation import parse_kn_ratios

    ratios = parse_kn_ratios(kn_ratios)
    total = None if scenario is not None else len(logs or ()) + 2 * 2 + len(ratios)
    with progress("paper scenario" if scenario is not None else "evaluating", total=total, quiet=quiet) as advance:
        ev = experiments.evaluate(logs, params, stiffness=stiffness, kn_ratios=ratios, scenario=scenario,
                                  dl_cutoff=dl_cutoff, diagnose=diagnose, duration=duration, amplitude=amplitude,
                                  freq=freq, map=map_, meta=meta, joint=joint, torque_constant=torque_constant, fs=fs,
                                  progress=advance)
    for note in ev.conventions:
        say(f"warning: {note}", quiet)
    files = [] if scenario is not None else list(logs) + [p for p in (params, stiffness) if p is not None]
    return ev, files


@app.command("evaluate")
def evaluate_cmd(
    logs: Annotated[Optional[list[Path]], typer.Argument(help="Closed-loop logs whose sidecars carry a \\[controller] table.")] = None,
    params: Annotated[Optional[Path], typer.Option("--params", help="Identified plant (parameter file from `sysid fit`).")] = None,
    stiffness: Annotated[Optional[Path], typer.Option("--stiffness", help="Parameter file with a \\[stiffness] table: time responses on the bench simulator with that K(dtheta).")] = None,
    kn_ratios: Annotated[str, typer.Option("--kn-ratios", metavar="R1,R2,...", help="Conv2 variants: K_n / K ratios.")] = "0.2,1,5",
    scenario: Annotated[Optional[str], typer.Option("--scenario", help="paper: the paper's setting without a log (Table 1, documented gains).")] = None,
    dl_cutoff: Annotated[str, typer.Option("--dl-cutoff", metavar="HZ", help="Low-pass of the d_L recovery [Hz].")] = "30",
    no_diagnose: Annotated[bool, Flag("--no-diagnose", help="Do not search for the change that explains a mismatching replay.")] = False,
    duration: Annotated[str, typer.Option("--duration", metavar="S", help="--scenario paper: length of the time responses \\[s].")] = "3",
    amplitude: Annotated[str, typer.Option("--amplitude", metavar="NM", help="--scenario paper: load disturbance amplitude [N m].")] = "0.5",
    freq: Annotated[str, typer.Option("--freq", metavar="HZ", help="--scenario paper: load disturbance frequency [Hz].")] = "1",
    map_: MapOpt = None,
    meta: MetaOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    report: ReportOpt = None,
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Replay logged experiments through each controller's reconstruction and compare the controllers."""
    check_outputs_differ([p for p in (*(logs or []), params, stiffness, meta) if p is not None], [report])
    check_pdf(report)
    ev, files = _evaluate(logs, params, stiffness, kn_ratios, scenario, dl_cutoff, not no_diagnose,
                          duration, amplitude, freq, map_, meta, quiet, joint, torque_constant, fs=fs)
    if report is not None and params is not None:
        from sysid.params import read_params

        extra = {"params": read_params(params)}
        if stiffness is not None:
            extra["stiffness_params"] = read_params(stiffness, require_model=False)
    else:
        extra = {}
    _report_hook(report, inputs=files, quiet=quiet, evaluation=ev, **extra)
    if json_:
        emit_json(ev.to_dict())
    say(ev.table(), quiet)


# ---------------------------------------------------------------- report, export
def _report_hook(report: Optional[Path], inputs=(), quiet: bool = False, evaluation=None, **objects) -> None:
    """``--report FILE.pdf`` of frf / fit / stiffness / evaluate: the PDF of what the command has in hand.

    ``objects`` go to :func:`sysid.report.write_report` (``logs``, ``frf``, ``fit``, ``stiffness``,
    ``params``, ``stiffness_params``, ``pages``, ``title``); ``evaluation`` (an
    :class:`experiments.evaluation.Evaluation`) adds its pages. ``inputs`` are the files read (listed
    with their SHA-256). Does nothing when ``report`` is None.
    """
    if report is None:
        return
    from sysid.report import write_report

    inputs = [Path(p) for p in inputs if p is not None]
    check_outputs_differ(inputs, [report])
    pages = list(objects.pop("pages", ()))
    if evaluation is not None:
        from experiments.plots import pages_from_evaluation

        pages += pages_from_evaluation(evaluation)
    logs = objects.pop("logs", ())
    log_paths = {Path(lg.path).resolve() for lg in logs}
    files = [p for p in dict.fromkeys(inputs) if p.resolve() not in log_paths]
    write_report(report, logs=logs, pages=pages, inputs=files, **objects)
    say(f"wrote {report}", quiet)


@app.command("report")
def report_cmd(
    logs: Annotated[Optional[list[Path]], typer.Argument(help="Logs analysed (listed with their SHA-256).")] = None,
    frf: Annotated[Optional[Path], typer.Option("--frf", help="FRF CSV from `sysid frf` (Bode and residual pages).")] = None,
    params: Annotated[
        Optional[Path], typer.Option("--params", help="Parameter file from `sysid fit` (\\[parameters], \\[fit], ...).")
    ] = None,
    stiffness: Annotated[
        Optional[Path], typer.Option("--stiffness", help="Parameter file with a \\[stiffness] table (`sysid stiffness`).")
    ] = None,
    evaluation: Annotated[
        Optional[list[Path]],
        typer.Option("--evaluation", help="Closed-loop log to evaluate with the --params plant (repeatable): "
                                          "Figs. 10-12 and 14 pages, replay and variant tables."),
    ] = None,
    scenario: Annotated[
        Optional[str], typer.Option("--scenario", help="paper: add the evaluation of the paper's setting (Table 1).")
    ] = None,
    title: Annotated[str, typer.Option("--title", help="Report title (PDF metadata and first page).")] = (
        "Elastic joint identification report"
    ),
    out: Annotated[Path, typer.Option("--out", "-o", help="The PDF to write.")] = Path("report.pdf"),
    map_: MapOpt = None,
    meta: MetaOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """PDF report from files already produced: FRF CSV, parameter files, logs (and evaluations run now)."""
    from sysid.params import read_params
    from sysid.report import write_report

    if frf is None and params is None and stiffness is None and not logs and not evaluation and scenario is None:
        raise InputError("report: nothing to report; give --frf, --params, --stiffness, --evaluation, --scenario or logs")
    if evaluation and scenario is not None:
        raise InputError("report: give --evaluation LOG... or --scenario paper, not both")
    inputs = [p for p in (frf, params, stiffness) if p is not None]
    check_outputs_differ(inputs + list(logs or []) + list(evaluation or []), [out])
    check_pdf(out, "--out")
    pages = []
    if evaluation or scenario is not None:
        from experiments.plots import pages_from_evaluation

        ev, files = _evaluate(evaluation, params, stiffness, scenario=scenario, quiet=quiet)
        pages = pages_from_evaluation(ev)
        inputs += [p for p in files if p not in inputs]
    frf_data = None
    if frf is not None:
        from sysid.frfio import read_frf_csv

        frf_data = read_frf_csv(frf)
    pf = read_params(params, require_model=False) if params is not None else None
    sf = read_params(stiffness, require_model=False) if stiffness is not None else None
    if sf is not None and not isinstance(sf.tables.get("stiffness"), dict):
        raise InputError(f"{stiffness}: no [stiffness] table; expected a parameter file written by `sysid stiffness`")
    read = _read_logs(logs or [], map_, meta, joint, torque_constant, quiet, fs=fs)
    path = write_report(out, logs=read, frf=frf_data, params=pf, stiffness_params=sf, pages=pages, inputs=inputs,
                        title=title)
    say(f"wrote {path}", quiet)


@app.command("export")
def export_cmd(
    params: Annotated[Path, typer.Argument(help="Parameter file (sysid.params/1): the nominal J_M, J_L, D_M, D_L, K, R.")],
    sample_time: Annotated[float, typer.Option("--sample-time", help="Controller sample time, s.")],
    fmt: Annotated[str, typer.Option("--format", help="json | c-header.")] = "json",
    controller: Annotated[
        str, typer.Option("--controller", help="conv1 | conv2 | prop | motor-dob (= conv1 with the motor-side DOB).")
    ] = "prop",
    motor_dob: Annotated[bool, Flag("--motor-dob", help="Add the motor-side DOB (conv1, prop).")] = False,
    kn: Annotated[
        Optional[float], typer.Option("--kn", help="Conv2's nominal stiffness K_n, N m/rad (default: K of PARAMS).")
    ] = None,
    pid: Annotated[Optional[str], typer.Option("--pid", help="PID gains kp,ki,kd,tau_d (units -, 1/s, s, s).")] = None,
    kp: Annotated[Optional[float], typer.Option("--kp", help="Proportional gain, - (instead of --pid).")] = None,
    ki: Annotated[float, typer.Option("--ki", help="Integral gain, 1/s (with --kp).")] = 0.0,
    kd: Annotated[float, typer.Option("--kd", help="Derivative gain, s (with --kp).")] = 0.0,
    tau_d: Annotated[float, typer.Option("--tau-d", help="Derivative filter time constant, s (with --kp).")] = 0.0,
    tau_q: Annotated[float, typer.Option("--tau-q", help="Q filter time constant, s.")] = 0.02,
    order: Annotated[int, typer.Option("--order", help="Q filter order n (2 to 6).")] = 2,
    discretization: Annotated[str, typer.Option("--discretization", help="tustin | backward-euler.")] = "tustin",
    delay_samples: Annotated[int, typer.Option("--delay-samples", help="Command delay in samples (recorded in the export).")] = 1,
    out: OutOpt = None,
    quiet: QuietOpt = False,
) -> None:
    """Controller-ready filter coefficients (second-order sections per block) as JSON or a C header."""
    from experiments.controllers import PIDGains
    from experiments.export import FORMATS, export_document, export_spec, parse_pid, to_c_header, to_json
    from sysid.fileio import provenance, write_text
    from sysid.params import read_params

    if fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: expected one of {', '.join(FORMATS)}")
    if pid is not None and kp is not None:
        raise InputError("--pid and --kp: give the PID gains one way, not both")
    gains = parse_pid(pid) if pid is not None else None
    if kp is not None:
        try:
            gains = PIDGains(kp, ki, kd, tau_d)
        except InputError as exc:
            raise InputError(f"--kp/--ki/--kd/--tau-d: {exc}") from None
    check_outputs_differ([params], [out])
    pf = read_params(params)
    spec = export_spec(
        pf.si_plant(str(params)), sample_time, controller, gains, kn, motor_dob, tau_q, order, discretization, delay_samples
    )
    doc = export_document(spec, {"R": pf.R, **pf.parameters}, provenance([params]))
    text = to_json(doc) if fmt == "json" else to_c_header(doc)
    if out is None:
        typer.echo(text, nl=False)
    else:
        write_text(out, text)
        say(f"wrote {out} ({spec.label}, {sum(len(b['sections']) for b in doc['blocks'])} sections)", quiet)


# ---------------------------------------------------------------- demo
@app.command("demo")
def demo_cmd(
    out: Annotated[Path, typer.Option("--out", "-o", help="Folder for everything the demo writes.")] = Path("demo_out"),
    samples: Annotated[
        Optional[Path], typer.Option("--samples", help="Folder of the sample logs (default: the shipped sample_logs/).")
    ] = None,
    quiet: QuietOpt = False,
) -> None:
    """The whole pipeline on sample_logs/: info, frf, fit, stiffness, evaluate, report (prints where the PDF is)."""
    import time

    from experiments.plots import pages_from_evaluation
    from sysid.fileio import write_text
    from sysid.frfio import read_frf_csv
    from sysid.logs import read_log
    from sysid.params import read_params
    from sysid.report import write_report

    from sysid.resources import sample_logs_dir

    src = samples if samples is not None else sample_logs_dir()
    multisine, sweep = src / "paper_multisine.csv.gz", src / "stiffness_sweep.csv.gz"
    closed = sorted(src.glob("disturbance_*.csv.gz"))
    for need in (multisine, sweep):
        if not need.is_file():
            raise InputError(f"{need}: sample log not found (regenerate it with `bash sample_logs/regenerate.sh` "
                             "in a checkout, or give --samples FOLDER)")
    if not closed:
        raise InputError(f"{src}: no disturbance_*.csv.gz closed-loop sample logs")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    check_outputs_differ([multisine, sweep, *closed], [out], folders=True)
    out.mkdir(parents=True, exist_ok=True)
    frf_csv, params, stiff = out / "frf.csv", out / "params.toml", out / "stiffness.toml"
    start = time.perf_counter()

    def step(n: int, what: str) -> None:
        say(f"\n== {n}/6 {what}  (at {time.perf_counter() - start:.1f} s)", quiet)

    step(1, f"sysid info {multisine.name}")
    if not quiet:
        from sysid.api import info
        from sysid.text import info_text

        say(info_text(info(multisine)))
    step(2, f"sysid frf {multisine.name} --out {frf_csv}")
    frf_cmd(logs=[multisine], out=frf_csv, quiet=quiet)
    step(3, f"sysid fit {multisine.name} --out {params}")
    fit = fit_cmd(inputs=[multisine], out=params, quiet=quiet)
    step(4, f"sysid stiffness {sweep.name} --out {stiff}")
    stiffness = stiffness_cmd(logs=[sweep], out=stiff, quiet=quiet)
    step(5, f"sysid evaluate disturbance_*.csv.gz ({len(closed)} logs) --params {params}")
    ev, _files = _evaluate(closed, params, quiet=quiet)
    write_text(out / "evaluation.json", json.dumps(_json_safe(ev.to_dict()), indent=2) + "\n")
    say(ev.table(), quiet)
    step(6, "sysid report")
    report = write_report(
        out / "report.pdf",
        logs=[read_log(p) for p in (multisine, sweep)],
        frf=read_frf_csv(frf_csv),
        fit=fit,
        params=read_params(params),
        stiffness=stiffness,
        pages=pages_from_evaluation(ev),
        inputs=[frf_csv, params, stiff, *closed],
        title="sysid demo: the paper's bench and a cobot joint (synthetic sample logs)",
    )
    say(f"\ndemo done in {time.perf_counter() - start:.1f} s; outputs in {out}/", quiet)
    typer.echo(f"report: {report}")




def _click_errors():
    """Usage-error types of the click that typer runs on (vendored in newer typer)."""
    try:
        from typer._click.exceptions import ClickException, UsageError
    except ImportError:  # typer releases that depend on click itself
        from click.exceptions import ClickException, UsageError
    return UsageError, ClickException


def main() -> None:
    """Console entry point: bad input (InputError or a usage error) becomes one line and exit code 2."""
    UsageError, ClickException = _click_errors()
    try:
        code = app(standalone_mode=False)
    except InputError as exc:
        typer.echo(f"sysid: error: {exc}", err=True)
        sys.exit(2)
    except UsageError as exc:
        ctx = getattr(exc, "ctx", None)
        if ctx is not None and not exc.format_message().strip():  # no arguments: show the help
            typer.echo(ctx.get_help())
            sys.exit(0)
        # the subcommand's name ("batch: ..."), not the program's again after "sysid: error:"
        where = f"{ctx.command_path.partition(' ')[2] or ctx.command_path}: " if ctx is not None else ""
        typer.echo(f"sysid: error: {where}{exc.format_message()}".replace("\n", " "), err=True)
        sys.exit(2)
    except ClickException as exc:
        typer.echo(f"sysid: error: {exc.format_message()}".replace("\n", " "), err=True)
        sys.exit(getattr(exc, "exit_code", 1))
    except typer.Abort:
        typer.echo("sysid: aborted", err=True)
        sys.exit(1)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except ConvergenceError as exc:
        typer.echo(f"sysid: failed: {exc}", err=True)
        sys.exit(1)
    sys.exit(code if isinstance(code, int) else 0)


if __name__ == "__main__":
    main()
