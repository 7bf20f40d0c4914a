"""The ``sysid`` command line: argument parsing, progress and errors; no math.

Each command reads its inputs through ``sysid``/``experiments``, calls pure
functions and writes outputs atomically. Bad input (:class:`sysid.errors.InputError`)
ends in one line on stderr and exit code 2.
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
JsonOpt = Annotated[bool, typer.Option("--json", help="Print one JSON object on stdout.")]
QuietOpt = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar or messages on stderr.")]
LogFsOpt = Annotated[Optional[str], typer.Option(
    "--fs", metavar="HZ", help="The controller's sample rate [Hz] behind the log's stamps (overrides \\[experiment] fs); "
                               "default: the rate the stamps follow.")]


def _read_logs(paths, map_=None, meta=None, joint=None, torque_constant=None, quiet=False, what="reading logs", fs=None):
    """Read logs with the common mapping flags (``--map``, ``--meta``, ``--joint``, ``--torque-constant``,
    ``--fs``)."""
    from sysid.logs import read_log

    joint = _flag_number("--joint", joint, int)
    kt = _flag_number("--torque-constant", torque_constant, float, " [N m/A]")
    read = []
    with progress(what, total=len(paths), quiet=quiet) as advance:
        for p in paths:
            read.append(read_log(p, maps=map_, meta=meta, joint=joint, torque_constant=kt, fs=fs))
            advance()
    return read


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
        f"sample rate {info.fs:.6g} Hz  (dt {info.dt:.6g} s, "
        + (f"declared; the stamps' line fit gives {info.dt_fit:.6g} +- {info.dt_se:.2g} s)" if info.fs_declared
           else f"+- {info.dt_se:.2g} s, line fit of stamp time against clock slot)"),
        f"jitter      max {100 * info.jitter_max:.3g} %  std {100 * info.jitter_std:.3g} %  of dt (stamps about the clock)",
        f"clock       {info.slots} slots, {info.dropped_samples} dropped samples"
        + (f" (longest run {info.longest_dropped_run} at t = {info.longest_dropped_run_at:.6g} s)"
           if info.dropped_samples else "")
        + f", {info.double_stamps} double stamps resolved"
        + (f", {info.ambiguous_stamps} left out (their stamps cannot tell their slot)" if info.ambiguous_stamps else ""),
        f"sidecar     {info.sidecar or '(none)'}" + (f"  tables: {', '.join(info.tables)}" if info.tables else ""),
    ]
    if info.torque_unit:
        out.append(f"torque      {info.torque_unit}")
    if info.gear_ratio is not None:
        out.append(f"gear ratio  {info.gear_ratio:g}")
    tr = info.travel
    if tr is not None:
        if tr["moving"]:
            out.append(f"travel      motor/load {tr['ratio']:.5g} below {tr['band_hz']:g} Hz (motor {tr['motor_travel']:.4g} rad, "
                       f"load {tr['load_travel']:.4g} rad, correlation {tr['correlation']:.4f})")
        else:
            out.append(f"travel      the joint hardly moves below {tr['band_hz']:g} Hz (load {tr['load_travel']:.3g} rad, "
                       f"correlation {tr['correlation']:.2f}): no travel ratio")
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
    gear_ratio: GearOpt = None,
    joint: JointOpt = None,
    torque_constant: KtOpt = None,
    fs: LogFsOpt = None,
    json_: JsonOpt = False,
) -> None:
    """What is in a log: duration, sample rate, jitter, signals and ranges, the multisine period and lines,
    the motor/load travel ratio and the sign conventions."""
    from sysid.info import summarize_log

    (read,) = _read_logs([log], map_, meta, joint, torque_constant, quiet=True, fs=fs)
    info = summarize_log(read, R=gear_ratio)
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
    else:
        say(f"wrote {csv_path} ({n_periods} x {ms.samples_per_period} samples) and {sidecar_path(Path(csv_path))}: "
            f"{ms.lines.size} lines {ms.f[0]:.6g}-{ms.f[-1]:.6g} Hz, rms {ms.rms:.6g} N m, crest factor {ms.crest_factor:.3f}",
            quiet)


# ---------------------------------------------------------------- simulate (foundation, evaluation)
# `sysid simulate SCENARIO`: one sub-command per scenario. A new scenario is one
# `@simulate_app.command(NAME)` function that takes `BenchOpts`-style options, builds its
# `sysid.simulator.SimLog` through the library and hands it to `_write_simlog`.
simulate_app = typer.Typer(
    no_args_is_help=True,
    help="Bench simulator: write a log and its sidecar (with a truth table of every setting used) like a real bench would.",
)
app.add_typer(simulate_app, name="simulate")

SimOut = Annotated[Path, typer.Option("--out", "-o", help="Log file: .csv, .csv.gz or .parquet; sidecar LOG.toml next to it.")]
PlantOpt = Annotated[str, typer.Option("--plant", help="paper (Table 1, R = 1) | cobot (R = 101, harmonic drive).")]
SetOpt = Annotated[Optional[list[str]], typer.Option("--set", metavar="NAME=VALUE", help="Override a plant or bench setting (repeatable), e.g. K=80, delay_samples=2, motor_coulomb=0.02, hysteresis=1.5.")]
CurveOpt = Annotated[Optional[str], typer.Option("--curve", help="Stiffness curve: linear | cubic | three-segment (default: the plant's).")]
FsOpt = Annotated[Optional[str], typer.Option("--fs", metavar="HZ", help="Sample rate [Hz] (default: paper 10000, cobot 4000).")]
SeedOpt = Annotated[str, typer.Option("--seed", metavar="INT", help="Seed of every random stream (bit-reproducible output).")]
DelayOpt = Annotated[Optional[str], typer.Option("--delay-samples", metavar="N", help="Actuation delay in samples (default 1).")]
TsNoiseOpt = Annotated[Optional[str], typer.Option("--tau-s-noise", metavar="NM", help="Torque-sensor noise std [N m].")]
CurNoiseOpt = Annotated[Optional[str], typer.Option("--current-noise", metavar="NM", help="Current-loop torque noise std [N m].")]
JitterOpt = Annotated[Optional[str], typer.Option("--jitter", metavar="REL", help="Timestamp jitter: max relative deviation of a time step (default 0.15 with --columns vendor, else 0).")]
IdealOpt = Annotated[bool, typer.Option("--ideal", help="Every non-ideal effect off: the model's equations only.")]
ColumnsOpt = Annotated[str, typer.Option("--columns", help="canonical (SI, canonical names) | vendor (q[0] counts, ms, mNm, 100 columns).")]
AngleUnitOpt = Annotated[str, typer.Option("--angle-unit", help="vendor columns: counts (24-bit multi-turn) | deg.")]
NoSignalsOpt = Annotated[bool, typer.Option("--no-signals-table", help="vendor columns: leave the signals table out of the sidecar (read with --map).")]
ExcFileOpt = Annotated[Optional[Path], typer.Option("--excitation", help="Multisine from `sysid excite` (CSV with sidecar) instead of the built-in design.")]
PeriodsOpt = Annotated[str, typer.Option("--periods", metavar="N", help="Periods per realization, transient ones included.")]
TransientOpt = Annotated[str, typer.Option("--transient-periods", metavar="N", help="Transient periods at the start of each realization.")]
RealOpt = Annotated[str, typer.Option("--realizations", metavar="N", help="Realizations (new random phases each).")]
MsSamplesOpt = Annotated[str, typer.Option("--samples", metavar="N", help="Built-in multisine: period in samples.")]
FminOpt = Annotated[str, typer.Option("--fmin", metavar="HZ", help="Built-in multisine: lowest line [Hz].")]
FmaxOpt = Annotated[str, typer.Option("--fmax", metavar="HZ", help="Built-in multisine: highest line [Hz].")]
GridOpt = Annotated[str, typer.Option("--grid", help="Built-in multisine: full | odd | random-odd.")]
RmsOpt = Annotated[str, typer.Option("--rms", metavar="NM", help="Built-in multisine: rms [N m].")]
TorqueDecOpt = Annotated[str, typer.Option("--torque-decimals", metavar="N", help="Logger resolution of torques: decimals in N m.")]
AngleDecOpt = Annotated[str, typer.Option("--angle-decimals", metavar="N", help="Logger resolution of angles: decimals in rad.")]


StampsOpt = Annotated[str, typer.Option("--stamps", help="Timestamp model: uniform (--jitter) | logger (a robot's "
                                      "logging thread: late-early stamp pairs, heavy-tailed jitter, dropped samples).")]
DropOpt = Annotated[Optional[str], typer.Option("--drop-rate", metavar="FRAC", help="--stamps logger: fraction of "
                                                "the clock's slots without a sample (default 0.015).")]


def _sim_bench(plant, set_, curve, fs, seed, delay, ts_noise, cur_noise, jitter, ideal_, stamps="uniform", drop_rate=None,
               bench=None):
    """BenchConfig from the common simulate options (parsing only; the library validates).
    ``bench(seed)`` builds the base bench instead of ``--plant``'s."""
    from sysid import simulator as sim

    if plant not in sim.PLANTS:
        raise InputError(f"--plant {plant!r}: expected one of {', '.join(sim.PLANTS)}")
    seed_v = _flag_number("--seed", seed, int)
    fs_v = _flag_number("--fs", fs, float, " [Hz]")
    if bench is not None:
        base = bench(seed_v)
    else:
        base = sim.paper_bench(seed=seed_v) if plant == "paper" else sim.cobot_bench(seed=seed_v)
    if fs_v is not None:
        base = base.replace(fs=fs_v)
    if ideal_:
        base = sim.ideal(base)
    if stamps not in sim.STAMP_MODELS:
        raise InputError(f"--stamps {stamps!r}: expected one of {', '.join(sim.STAMP_MODELS)}")
    if drop_rate is not None and stamps != "logger":
        raise InputError(f"--drop-rate {drop_rate}: needs --stamps logger")
    if stamps == "logger":
        # measured on a real cobot's logs: 1.5-2.7 % of the slots empty, 0.7-2.3 % late-early pairs
        base = base.replace(stamps="logger", drop_rate=0.015, late_rate=0.007)
    values = {}
    for entry in set_ or []:
        name, eq, text = str(entry).partition("=")
        if not eq or not name.strip():
            raise InputError(f"--set {entry!r}: expected NAME=VALUE")
        values[name.strip()] = _flag_number(f"--set {name.strip()}", text.strip(), float)
    for flag, key, text, kind in (
        ("--delay-samples", "delay_samples", delay, int),
        ("--tau-s-noise", "tau_s_noise", ts_noise, float),
        ("--current-noise", "current_noise", cur_noise, float),
        ("--jitter", "jitter", jitter, float),
        ("--drop-rate", "drop_rate", drop_rate, float),
    ):
        v = _flag_number(flag, text, kind)
        if v is not None:
            values[key] = v
    return sim.with_overrides(base, values, curve_kind=curve)


def _check_sim_out(out: Path) -> None:
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected a log file name")
    if not out.name.endswith((".csv", ".csv.gz", ".parquet")):
        raise InputError(f"--out {out}: expected a file name ending in .csv, .csv.gz or .parquet")


def _write_simlog(simlog, out: Path, columns: str = "canonical", angle_unit: str = "counts",
                  signals_table: bool = True, inputs=(), json_: bool = False, quiet: bool = False,
                  torque_decimals: str = "6", angle_decimals: str = "9") -> None:
    """Write a simulated log and its sidecar atomically, then report (shared by all scenarios)."""
    from sysid.fileio import atomic_path, provenance, write_csv, write_toml
    from sysid.logs import sidecar_path
    from sysid.simulator import round_log, vendor_frame

    if columns not in ("canonical", "vendor"):
        raise InputError(f"--columns {columns!r}: expected canonical or vendor")
    meta = dict(simlog.meta)
    tdec = _flag_number("--torque-decimals", torque_decimals, int)
    adec = _flag_number("--angle-decimals", angle_decimals, int)
    frame = round_log(simlog.frame, angle_decimals=adec, torque_decimals=tdec)
    meta["experiment"] = {**meta["experiment"], "log_resolution": {"t": 1e-9, "angle": 10.0**-adec, "torque": 10.0**-tdec}}
    if columns == "vendor":
        frame, signals = vendor_frame(frame, angle_unit=angle_unit, seed=int(meta["experiment"]["seed"]))
        meta["experiment"] = {**meta["experiment"], "columns": "vendor"}
        meta["signals"] = signals
    if columns == "vendor" and not signals_table:
        meta.pop("signals")
    ordered = {k: meta[k] for k in ("experiment", "signals", "excitation", "controller", "truth") if k in meta}
    ordered.update({k: v for k, v in meta.items() if k not in ordered})
    ordered["provenance"] = provenance(inputs)
    with progress(f"writing {out.name}", quiet=quiet):
        if out.name.endswith(".parquet"):
            with atomic_path(out) as tmp:
                frame.to_parquet(tmp, index=False)
        elif out.name.endswith(".gz"):
            # own gzip stream: no file name or time in the header, so reruns are byte-identical
            # (fileio.write_csv stores the random temporary name in the gzip header)
            import gzip
            import io

            with atomic_path(out) as tmp, open(tmp, "wb") as raw:
                with gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
                    with io.TextIOWrapper(gz, encoding="utf-8", newline="") as text:
                        frame.to_csv(text, index=False, float_format="%.10g")
        else:
            write_csv(out, frame)
    side = sidecar_path(out)
    write_toml(side, ordered)
    exp = ordered["experiment"]
    summary = {"log": str(out), "sidecar": str(side), "scenario": exp["scenario"], "samples": len(frame),
               "fs": exp["fs"], "duration": exp["duration"], "columns": list(map(str, frame.columns))[:12]}
    if json_:
        emit_json(summary)
    else:
        say(f"wrote {out} ({len(frame)} samples, {exp['duration']:.6g} s at {exp['fs']:g} Hz, "
            f"scenario {exp['scenario']}) and {side}", quiet)


def _sim_multisine_design(cfg, excitation, samples, fmin, fmax, grid, rms):
    """The multisine of a run: from ``--excitation`` (its fs must be the bench's) or designed here."""
    from sysid.excitation import design_multisine, read_excitation_csv

    if excitation is not None:
        return read_excitation_csv(excitation), [excitation]
    ms = design_multisine(
        cfg.fs, _flag_number("--samples", samples, int), _flag_number("--fmin", fmin, float, " [Hz]"),
        _flag_number("--fmax", fmax, float, " [Hz]"), grid=grid, rms=_flag_number("--rms", rms, float, " [N m]"),
        seed=cfg.seed,
    )
    return ms, []


@simulate_app.command("multisine")
def simulate_multisine_cmd(
    out: SimOut,
    excitation: ExcFileOpt = None,
    periods: PeriodsOpt = "4",
    transient_periods: TransientOpt = "1",
    realizations: RealOpt = "2",
    samples: MsSamplesOpt = "20000",
    fmin: FminOpt = "1",
    fmax: FmaxOpt = "500",
    grid: GridOpt = "random-odd",
    rms: RmsOpt = "0.2",
    plant: PlantOpt = "paper",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Open-loop multisine torque excitation (identification log)."""
    from sysid.simulator import multisine_run

    _check_sim_out(out)
    if jitter is None and columns == "vendor" and stamps == "uniform":
        jitter = "0.15"  # a vendor logger's timestamps jitter
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    ms, inputs = _sim_multisine_design(cfg, excitation, samples, fmin, fmax, grid, rms)
    if excitation is not None and fs is None and ms.fs != cfg.fs:
        cfg = cfg.replace(fs=ms.fs)  # the bench runs at the excitation file's rate unless --fs says otherwise
    check_outputs_differ(inputs, [out])
    with progress("simulating", quiet=quiet):
        simlog = multisine_run(
            cfg, ms, periods=_flag_number("--periods", periods, int),
            transient_periods=_flag_number("--transient-periods", transient_periods, int),
            realizations=_flag_number("--realizations", realizations, int),
        )
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, inputs, json_, quiet,
                  torque_decimals, angle_decimals)


@simulate_app.command("position-hold")
def simulate_position_hold_cmd(
    out: SimOut,
    bandwidth: Annotated[str, typer.Option("--bandwidth", metavar="HZ", help="Position-loop bandwidth [Hz] (sets kp, kd).")] = "5",
    kp: Annotated[Optional[str], typer.Option("--kp", metavar="NM/RAD", help="Proportional gain (overrides --bandwidth).")] = None,
    kd: Annotated[Optional[str], typer.Option("--kd", metavar="NMS/RAD", help="Derivative gain (overrides --bandwidth).")] = None,
    ki: Annotated[str, typer.Option("--ki", metavar="NM/RAD/S", help="Integral gain (0: PD).")] = "0",
    tau_d: Annotated[Optional[str], typer.Option("--tau-d", metavar="S", help="Derivative filter time constant in s.")] = None,
    excitation: ExcFileOpt = None,
    periods: PeriodsOpt = "4",
    transient_periods: TransientOpt = "1",
    realizations: RealOpt = "2",
    samples: MsSamplesOpt = "20000",
    fmin: FminOpt = "1",
    fmax: FmaxOpt = "500",
    grid: GridOpt = "random-odd",
    rms: RmsOpt = "0.2",
    plant: PlantOpt = "paper",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Closed-loop identification: a PD/PID loop on theta_M holds the joint, the multisine is added as r."""
    from sysid.simulator import multisine_run, position_hold_gains, position_hold_table

    _check_sim_out(out)
    if jitter is None and columns == "vendor" and stamps == "uniform":
        jitter = "0.15"  # a vendor logger's timestamps jitter
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    ms, inputs = _sim_multisine_design(cfg, excitation, samples, fmin, fmax, grid, rms)
    if excitation is not None and fs is None and ms.fs != cfg.fs:
        cfg = cfg.replace(fs=ms.fs)  # the bench runs at the excitation file's rate unless --fs says otherwise
    check_outputs_differ(inputs, [out])
    gains = position_hold_gains(cfg.plant, _flag_number("--bandwidth", bandwidth, float, " [Hz]"))
    for flag, key, text in (("--kp", "kp", kp), ("--kd", "kd", kd), ("--ki", "ki", ki), ("--tau-d", "tau_d", tau_d)):
        v = _flag_number(flag, text, float)
        if v is not None:
            gains[key] = v
    ctrl, table = position_hold_table(cfg, **gains)
    with progress("simulating", quiet=quiet):
        simlog = multisine_run(
            cfg, ms, periods=_flag_number("--periods", periods, int),
            transient_periods=_flag_number("--transient-periods", transient_periods, int),
            realizations=_flag_number("--realizations", realizations, int), controller=ctrl, controller_table=table,
        )
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, inputs, json_, quiet,
                  torque_decimals, angle_decimals)


DurationOpt = Annotated[str, typer.Option("--duration", metavar="S", help="Length of the excitation \\[s].")]
PositionLoopOpt = Annotated[str, typer.Option("--position-loop", metavar="HZ", help="Bandwidth of a PD position loop "
                                              "on theta_M that holds the joint, the excitation added as r [Hz]; 0: open "
                                              "loop, the joint runs free.")]


def _nonperiodic_sim(excitation, cfg, position_loop, out, columns, angle_unit, no_signals_table, torque_decimals,
                     angle_decimals, json_, quiet) -> None:
    """Shared tail of the noise and chirp scenarios: optional position loop, run, write."""
    from sysid.simulator import nonperiodic_run, position_hold_gains, position_hold_table

    bw = _flag_number("--position-loop", position_loop, float, " [Hz]")
    if bw is not None and bw < 0:
        raise InputError(f"--position-loop {position_loop}: expected a bandwidth >= 0 [Hz]")
    ctrl = table = None
    if bw:
        ctrl, table = position_hold_table(cfg, **position_hold_gains(cfg.plant, bw))
    with progress("simulating", quiet=quiet):
        simlog = nonperiodic_run(cfg, excitation, controller=ctrl, controller_table=table)
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, (), json_, quiet, torque_decimals,
                  angle_decimals)


@simulate_app.command("noise")
def simulate_noise_cmd(
    out: SimOut,
    duration: DurationOpt = "40",
    cutoff: Annotated[str, typer.Option("--cutoff", metavar="HZ", help="Butterworth low-pass corner [Hz].")] = "300",
    order: Annotated[str, typer.Option("--order", metavar="N", help="Butterworth order.")] = "4",
    rms: RmsOpt = "0.3",
    position_loop: PositionLoopOpt = "0",
    plant: PlantOpt = "cobot",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: Annotated[Optional[str], typer.Option("--fs", metavar="HZ", help="Sample rate [Hz] (default 2000).")] = "2000",
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Band-limited noise torque (white noise through a Butterworth low-pass): a non-periodic identification log."""
    from sysid.random_excitation import NoiseExcitation

    _check_sim_out(out)
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    exc = NoiseExcitation(fs=cfg.fs, duration=_flag_number("--duration", duration, float, " [s]"),
                          cutoff=_flag_number("--cutoff", cutoff, float, " [Hz]"), order=_flag_number("--order", order, int),
                          rms=_flag_number("--rms", rms, float, " [N m]"), seed=cfg.seed)
    _nonperiodic_sim(exc, cfg, position_loop, out, columns, angle_unit, no_signals_table, torque_decimals,
                     angle_decimals, json_, quiet)


@simulate_app.command("chirp")
def simulate_chirp_cmd(
    out: SimOut,
    duration: DurationOpt = "40",
    fmin: Annotated[str, typer.Option("--fmin", metavar="HZ", help="Start frequency of the sweep [Hz].")] = "0.5",
    fmax: Annotated[str, typer.Option("--fmax", metavar="HZ", help="End frequency of the sweep [Hz].")] = "300",
    sweep: Annotated[str, typer.Option("--sweep", help="log (the same time per octave) | linear.")] = "log",
    tail: Annotated[str, typer.Option("--tail", metavar="S", help="Zero input after the sweep \\[s].")] = "0",
    rms: RmsOpt = "0.3",
    position_loop: PositionLoopOpt = "0",
    plant: PlantOpt = "cobot",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: Annotated[Optional[str], typer.Option("--fs", metavar="HZ", help="Sample rate [Hz] (default 2000).")] = "2000",
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Swept-sine (chirp) torque: a non-periodic identification log."""
    from sysid.random_excitation import ChirpExcitation

    _check_sim_out(out)
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    exc = ChirpExcitation(fs=cfg.fs, duration=_flag_number("--duration", duration, float, " [s]"),
                          fmin=_flag_number("--fmin", fmin, float, " [Hz]"), fmax=_flag_number("--fmax", fmax, float, " [Hz]"),
                          rms=_flag_number("--rms", rms, float, " [N m]"), sweep=sweep,
                          tail=_flag_number("--tail", tail, float, " [s]"))
    _nonperiodic_sim(exc, cfg, position_loop, out, columns, angle_unit, no_signals_table, torque_decimals,
                     angle_decimals, json_, quiet)


@simulate_app.command("stiffness")
def simulate_stiffness_cmd(
    out: SimOut,
    amplitude: Annotated[Optional[str], typer.Option("--amplitude", metavar="NM", help="Peak motor torque [N m] (default: reaches about 1.5 T2 or 0.05 rad).")] = None,
    cycles: Annotated[str, typer.Option("--cycles", metavar="N", help="Triangular sweep cycles.")] = "3",
    period: Annotated[str, typer.Option("--period", metavar="S", help="Duration of one cycle in s.")] = "10",
    ramp: Annotated[str, typer.Option("--ramp", metavar="S", help="Corner rounding of the sweep in s.")] = "0.2",
    plant: PlantOpt = "cobot",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Load side held, slow triangular motor-torque sweep (loading and unloading branches)."""
    from sysid.simulator import default_sweep_amplitude, stiffness_sweep

    _check_sim_out(out)
    if jitter is None and columns == "vendor" and stamps == "uniform":
        jitter = "0.15"  # a vendor logger's timestamps jitter
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    amp = _flag_number("--amplitude", amplitude, float, " [N m]")
    with progress("simulating", quiet=quiet):
        simlog = stiffness_sweep(
            cfg, amp if amp is not None else default_sweep_amplitude(cfg), cycles=_flag_number("--cycles", cycles, int),
            period=_flag_number("--period", period, float, " [s]"), ramp=_flag_number("--ramp", ramp, float, " [s]"),
        )
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, (), json_, quiet,
                  torque_decimals, angle_decimals)


@simulate_app.command("moving-joint")
def simulate_moving_joint_cmd(
    out: SimOut,
    range_: Annotated[str, typer.Option("--range", metavar="LO:HI", help="Joint angles the sweep goes between \\[rad] (LO < 0 < HI).")] = "-2.6:2.6",
    speeds: Annotated[str, typer.Option("--speeds", metavar="V,...", help="One up-and-down cycle per joint speed \\[rad/s].")] = "0.2,0.4",
    gravity: Annotated[str, typer.Option("--gravity", metavar="NM", help="Gravity torque amplitude on the load \\[N m].")] = "65",
    gravity_phase: Annotated[str, typer.Option("--gravity-phase", metavar="RAD", help="Gravity torque G sin(theta_L + phase): the pose of the proximal joints.")] = "0",
    tau_s: Annotated[str, typer.Option("--tau-s", help="current (joint torque from the motor current) | sensor (torque sensor at the output).")] = "current",
    no_kinematic_error: Annotated[bool, typer.Option("--no-kinematic-error", help="A gear without kinematic error.")] = False,
    set_: SetOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = None,
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """A LARA8-like joint (R 101, CSF-25 curve, kinematic error, motor friction) swept slowly through its range under gravity."""
    from sysid import simulator as sim

    _check_sim_out(out)
    lo, sep, hi = range_.partition(":")
    lo_v = _flag_number("--range", lo, float, " [rad]") if sep else None
    hi_v = _flag_number("--range", hi, float, " [rad]") if sep else None
    if lo_v is None or hi_v is None:
        raise InputError(f"--range {range_!r}: expected LO:HI in rad")
    try:
        speed_v = tuple(float(v) for v in speeds.split(","))
    except ValueError:
        raise InputError(f"--speeds {speeds!r}: expected joint speeds in rad/s separated by commas") from None
    if jitter is None and columns == "vendor":
        jitter = "0.15"
    g = _flag_number("--gravity", gravity, float, " [N m]")
    ph = _flag_number("--gravity-phase", gravity_phase, float, " [rad]")

    def bench(seed_v):
        cfg = sim.lara8_like_bench(seed=seed_v, gravity=g, gravity_phase=ph)
        return cfg.replace(kinematic_error=()) if no_kinematic_error else cfg

    cfg = _sim_bench("cobot", set_, None, fs, seed, None, tau_s_noise, current_noise, jitter, False, stamps, drop_rate,
                     bench=bench)
    with progress("simulating", quiet=quiet):
        simlog = sim.moving_joint_sweep(cfg, lo=lo_v, hi=hi_v, speeds=speed_v, tau_s=tau_s)
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, (), json_, quiet,
                  torque_decimals, angle_decimals)


# simulate disturbance / reference (evaluation): closed loop with the joint-torque controllers
CtrlOpt = Annotated[str, typer.Option("--controller", help="conv1 (PID) | conv2 (torsion-angle DOB) | prop (filtered DOB).")]
MotorDobOpt = Annotated[bool, typer.Option("--motor-dob", help="Add the motor-side DOB (conv1, prop).")]
KnRatioOpt = Annotated[str, typer.Option("--kn-ratio", metavar="X", help="Conv2's nominal stiffness K_n = X * K.")]
DurationOpt = Annotated[str, typer.Option("--duration", metavar="S", help="Length of the log \\[s].")]
PidOpt = Annotated[Optional[str], typer.Option("--pid", metavar="KP,KI,KD,TAU_D", help="PID gains (default: the paper setting's, experiments/paper.py).")]
TauQOpt = Annotated[str, typer.Option("--tau-q", metavar="S", help="DOB time constant of Q(s) \\[s].")]


def _sim_controller(cfg, controller, motor_dob, kn_ratio, pid, tau_q):
    from experiments.closedloop import bench_spec
    from experiments.controllers import PIDGains

    gains = None
    if pid is not None:
        parts = [p.strip() for p in str(pid).split(",")]
        if len(parts) != 4:
            raise InputError(f"--pid {pid!r}: expected four numbers KP,KI,KD,TAU_D")
        gains = PIDGains(*(_flag_number("--pid", p, float) for p in parts))
    if controller not in ("conv1", "conv2", "prop"):
        raise InputError(f"--controller {controller!r}: expected conv1, conv2 or prop")
    return bench_spec(cfg, controller, motor_dob, _flag_number("--kn-ratio", kn_ratio, float),
                      pid=gains, tau_q=_flag_number("--tau-q", tau_q, float, " [s]"))


@simulate_app.command("disturbance")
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
    plant: PlantOpt = "paper",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = "0",
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """The paper's experiment: joint torque 0 N m control under a sinusoidal load disturbance d_L."""
    from experiments.closedloop import disturbance_experiment

    _check_sim_out(out)
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    spec = _sim_controller(cfg, controller, motor_dob, kn_ratio, pid, tau_q)
    simlog = disturbance_experiment(
        cfg, spec, duration=_flag_number("--duration", duration, float, " [s]"),
        amplitude=_flag_number("--amplitude", amplitude, float, " [N m]"), freq_hz=_flag_number("--freq", freq, float, " [Hz]"),
    )
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, (), json_, quiet,
                  torque_decimals, angle_decimals)


@simulate_app.command("reference")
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
    plant: PlantOpt = "paper",
    set_: SetOpt = None,
    curve: CurveOpt = None,
    fs: FsOpt = None,
    seed: SeedOpt = "0",
    delay_samples: DelayOpt = None,
    tau_s_noise: TsNoiseOpt = None,
    current_noise: CurNoiseOpt = None,
    jitter: JitterOpt = "0",
    stamps: StampsOpt = "uniform",
    drop_rate: DropOpt = None,
    ideal_: IdealOpt = False,
    columns: ColumnsOpt = "canonical",
    angle_unit: AngleUnitOpt = "counts",
    no_signals_table: NoSignalsOpt = False,
    torque_decimals: TorqueDecOpt = "6",
    angle_decimals: AngleDecOpt = "9",
    json_: JsonOpt = False,
    quiet: QuietOpt = False,
) -> None:
    """Reference following: joint torque reference step, sine or square wave in closed loop."""
    from experiments.closedloop import reference_experiment

    _check_sim_out(out)
    cfg = _sim_bench(plant, set_, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal_, stamps, drop_rate)
    spec = _sim_controller(cfg, controller, motor_dob, kn_ratio, pid, tau_q)
    simlog = reference_experiment(
        cfg, spec, duration=_flag_number("--duration", duration, float, " [s]"), kind=kind,
        amplitude=_flag_number("--amplitude", amplitude, float, " [N m]"), freq_hz=_flag_number("--freq", freq, float, " [Hz]"),
        start=_flag_number("--start", start, float, " [s]"),
        disturbance_amplitude=_flag_number("--disturbance", disturbance, float, " [N m]"),
    )
    _write_simlog(simlog, out, columns, angle_unit, not no_signals_table, (), json_, quiet,
                  torque_decimals, angle_decimals)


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
    no_outliers: Annotated[bool, typer.Option("--no-outliers", help="Plant no outlier.")] = False,
    periods: Annotated[str, typer.Option("--periods", metavar="N", help="Multisine periods per log (the first transient).")] = "5",
    fmt: Annotated[str, typer.Option("--format", help="csv.gz | csv | parquet.")] = "csv.gz",
    seed: SeedOpt = "0",
    quiet: QuietOpt = False,
) -> None:
    """A fleet of robot joints logged at several dates: per-joint spread, stiffness and friction drifting, planted outliers."""
    import datetime as dt
    import time

    from sysid.fleetsim import FleetSpec, fleet_dates, fleet_multisine, fleet_plan, parse_outlier, simulate_fleet_log

    if fmt not in ("csv.gz", "csv", "parquet"):
        raise InputError(f"--format {fmt!r}: expected csv.gz, csv or parquet")
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out}: exists and is not a folder")
    try:
        first = dt.date.fromisoformat(start)
    except ValueError:
        raise InputError(f"--start {start!r}: expected a date YYYY-MM-DD") from None
    when = fleet_dates(first, _flag_number("--dates", dates, int), _flag_number("--every-months", every, int))
    if no_outliers and outlier:
        raise InputError("--outlier with --no-outliers: give one of them")
    spec = FleetSpec(
        robots=_flag_number("--robots", robots, int), joints=_flag_number("--joints", joints, int), dates=tuple(when),
        spread=_flag_number("--spread", spread, float), k_drift=_flag_number("--k-drift", k_drift, float),
        friction_drift=_flag_number("--friction-drift", friction_drift, float),
        damping_drift=_flag_number("--damping-drift", damping_drift, float),
        outliers=tuple(parse_outlier(o) for o in outlier or ()), seed=_flag_number("--seed", seed, int),
    )
    if not no_outliers:
        spec = spec.default_outliers()
    n_periods = _flag_number("--periods", periods, int)
    plan = fleet_plan(spec)
    ms = fleet_multisine()
    t0 = time.perf_counter()
    with progress("simulating the fleet", total=len(plan), quiet=quiet) as advance:
        for entry in plan:
            simlog = simulate_fleet_log(entry, ms, periods=n_periods)
            _write_simlog(simlog, out / entry.robot / f"{entry.name}.{fmt}", quiet=True, torque_decimals="5",
                          angle_decimals="8")
            advance()
    planted = ", ".join(f"{o.robot} joint {o.joint} {o.parameter} x {o.factor:g}" for o in spec.outliers) or "none"
    say(f"wrote {len(plan)} logs ({spec.robots} robots x {spec.joints} joints x {len(when)} dates) into {out}/ "
        f"in {time.perf_counter() - t0:.1f} s; outliers planted: {planted}", quiet)


# ---------------------------------------------------------------- frf (identification)
def _band_options(band, exclude) -> dict:
    """``--band`` and ``--exclude`` as the ``band`` and ``exclude`` options of the FRF and the fit."""
    from sysid.frf_data import parse_band

    out = {}
    if band is not None:
        out["band"] = parse_band(band, "--band")
    if exclude:
        out["exclude"] = [parse_band(e, "--exclude") for e in exclude]
    return out


def _frf_compute(logs: list[Path], outputs=None, method: str = "auto", transient_periods=None, gear_ratio=None,
                 map_=None, meta=None, quiet: bool = False, joint=None, torque_constant=None, fs=None, band=None,
                 exclude=None):
    """Read logs and estimate one FRF; returns ``(FRFData, files used, convention notes)``."""
    from sysid.conventions import logs_notes, reference_candidates, reference_hint
    from sysid.log_frf import frf_from_logs
    from sysid.logs import read_columns

    outs = None
    if outputs:
        outs = [o.strip() for entry in outputs for o in str(entry).split(",") if o.strip()]
    read = _read_logs(logs, map_, meta, joint, torque_constant, quiet, fs=fs)
    options = {} if gear_ratio is None else {"gear_ratio": float(gear_ratio)}
    options.update(_band_options(band, exclude))
    frf = frf_from_logs(read, outputs=outs, transient_periods=transient_periods, method=method, **options)
    used = list(logs) + [lg.meta_path for lg in read if lg.meta_path is not None]
    R = gear_ratio if gear_ratio is not None else read[0].gear_ratio
    notes = list(logs_notes(read, R, frf))
    wanted = reference_candidates(read[0], frf)
    hint = reference_hint(read[0], frf, read_columns(read[0], wanted)) if wanted else None
    if hint:
        notes.append(hint)
    return frf, list(dict.fromkeys(used)), notes


def _dropped_text(summary: dict) -> list:
    """How the FRF dealt with the log's dropped samples (docs/log-timing.md), as summary lines."""
    out = []
    filled, left = summary.get("filled_samples"), summary.get("periods_left_out")
    if "segments_with_gaps_left_out" in summary:
        out.append(f"  dropped samples: {summary['segments_with_gaps_left_out']} Welch segments with a gap left out")
    elif "gap_free_segment" in summary:
        a, b = summary["gap_free_segment"]
        out.append(f"  dropped samples: the longest stretch without one used, rows {a}-{b - 1}")
    elif isinstance(filled, int):
        out.append(f"  dropped samples: {filled} filled by interpolation (no long stretch without one)")
    elif filled:
        out.append(f"  dropped samples: {sum(filled)} filled from the same phase of the other periods"
                   + (f"; periods left out for their gaps: {left}" if left and any(left) else ""))
    return out


def _frf_text(summary: dict) -> str:
    """A few lines for stderr from :func:`sysid.frf_data.frf_summary`."""
    est = summary.get("estimator") or summary["method"]
    lines = [f"FRF {summary['method']} ({est}) from {', '.join(summary['sources'])}: {summary['lines']} lines "
             f"{summary['f_min_hz']:.4g}-{summary['f_max_hz']:.4g} Hz, outputs {', '.join(summary['outputs'])}, "
             f"dof {summary['dof'] if summary['dof'] is not None else 'exact'}"]
    if "periods_used" in summary:
        lines.append(f"  period {summary['samples_per_period']} samples ({summary.get('period_source', '?')}); "
                     f"{summary['realizations']} realization(s); periods used {summary['periods_used']}, "
                     f"transient periods dropped {summary['periods_dropped']} ({summary.get('transient_source')})")
        if summary.get("transient_suggested"):
            lines.append(f"  the periods after the declared transient still differ from the steady state beyond the noise "
                         f"(detector: {summary['transient_suggested']} transient); if the response is slow to settle, "
                         f"declare more ([excitation] transient_periods in the sidecar, or --transient-periods)")
    if "segments" in summary:
        lines.append(f"  {summary['segments']} Welch segments")
    lines += _dropped_text(summary)
    snr = summary.get("snr_db", {})
    if snr:
        lines.append("  line SNR [dB]: " + ", ".join(
            f"{o} {v['min']:.1f}..{v['max']:.1f} (median {v['median']:.1f})" for o, v in snr.items() if v))
    levels = summary.get("distortion_levels", {})
    if levels:
        parts = []
        for o, v in levels.items():
            bits = [f"{k} {v[k + '_to_noise_db']:+.1f} dB" for k in ("odd", "even") if k + "_to_noise_db" in v]
            parts.append(f"{o} " + " / ".join(bits))
        lines.append("  detection lines over noise: " + "; ".join(parts))
    d2n = summary.get("distortion_to_noise_db")
    if d2n:
        txt = ", ".join(f"{o} {v:+.1f} dB" if v is not None else f"{o} none" for o, v in d2n.items())
        lines.append(f"  nonlinear distortion / noise variance: {txt}; "
                     f"{'included in' if summary.get('distortion_in_cov') else 'not significant, not in'} the covariance")
    lines.extend(f"warning: {n}" for n in summary.get("notes", ()))
    return "\n".join(lines)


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
    from sysid.frf_data import frf_summary
    from sysid.frfio import write_frf_csv

    out = out if out is not None else Path(logs[0].name.split(".")[0] + ".frf.csv")
    if out.is_dir():
        raise InputError(f"--out {out}: is a folder, expected a file name ending in .csv or .csv.gz")
    if not out.name.endswith((".csv", ".csv.gz")):
        raise InputError(f"--out {out}: expected a file name ending in .csv or .csv.gz")
    check_outputs_differ(logs + ([meta] if meta else []), [out, report])
    _band_options(band, exclude)  # a bad flag fails before the logs are read
    frf, used, notes = _frf_compute(logs, outputs, method, transient_periods, gear_ratio, map_, meta, quiet,
                                    joint, torque_constant, fs=fs, band=band, exclude=exclude)
    write_frf_csv(out, frf)
    _report_hook(report, inputs=used, quiet=quiet or json_, frf=frf, title="Frequency response functions")
    summary = {**frf_summary(frf), "notes": notes}
    if json_:
        emit_json({**summary, "out": str(out)})
    say(_frf_text(summary), quiet)
    say(f"wrote {out}", quiet)


# ---------------------------------------------------------------- fit (identification)
def _fit_text(res, interval) -> str:
    """Human-readable table of a :class:`sysid.fit_result.FitResult`."""
    from sysid.twomass import FIT_NAMES

    units = res.units
    values = res.params.as_dict()
    lines = [f"two-mass fit, R = {res.params.R:g}, {len(res.frf.f)} lines {res.frf.f[0]:.4g}-{res.frf.f[-1]:.4g} Hz, "
             f"outputs {', '.join(res.frf.outputs)}, {res.method.upper()} (dof {res.dof if res.dof is not None else 'exact'})"]
    if res.per_amp:
        lines.append("  torque logged as a current [A] without a torque constant (K_t = 1): J_M, J_L, D_M, D_L, K "
                     "are per N m/A; multiply by K_t [N m/A] for SI (or refit with --torque-constant KT)")
    lines.append(f"  {'name':<6} {'value':>12} {'stddev':>11} {'rel %':>7}   {'95 % interval':<27} unit")
    for n in FIT_NAMES:
        v, sd = values[n], res.stddev[n]
        if n in res.fixed:
            lines.append(f"  {n:<6} {v:>12.6g} {'fixed':>11} {'':>7}   {'':<27} {units[n]}")
            continue
        rel = 100 * sd / abs(v) if v else float("inf")
        lo, hi = interval[n]
        lines.append(f"  {n:<6} {v:>12.6g} {sd:>11.3g} {rel:>7.3g}   [{lo:.6g}, {hi:.6g}]".ljust(60) + f" {units[n]}")
    lines.append(f"  cost {res.cost:.6g}, expected {res.expected_cost:.6g} +- {res.cost_std:.3g}: "
                 f"normalized cost {res.normalized_cost:.4g} (about 1 when the model is adequate)")
    lines.append("  fit " + ", ".join(f"{k} {v:.2f} %" for k, v in res.fit_percent.items())
                 + f"; residual check {'passed' if res.residual_check.adequate else 'FAILED'}")
    if res.uncertainty is not None:
        lines.append(f"  uncertainty: {res.uncertainty.verdict}")
    if "lag" in res.stddev:
        lines.append(f"  actuator lag {res.lag:.4g} s" + (" (fixed)" if "lag" in res.fixed else f" +- {res.stddev['lag']:.2g} s"))
    if "k_ground" in res.stddev:
        lines.append(f"  motor stiffness to ground {res.k_ground:.4g} {units['K']}"
                     + (" (fixed)" if "k_ground" in res.fixed else f" +- {res.stddev['k_ground']:.2g} {units['K']}"))
    for side, fr in (("motor", res.friction), ("load", getattr(res, "friction_load", None))):
        if fr is None:
            continue
        v_sd = f" +- {fr.stribeck_velocity_stddev:.2g}" if fr.stribeck_velocity_stddev > 0 else ""
        stribeck = (f", Stribeck +{fr.stribeck:.3g} +- {fr.stribeck_stddev:.2g} N m below {fr.stribeck_velocity:.3g}{v_sd} rad/s"
                    if fr.stribeck_velocity > 0 else "")
        lines.append(f"  {side} Coulomb friction {fr.coulomb:.4g} +- {fr.stddev:.2g} N m{stribeck} (velocity rms "
                     f"{fr.sigma_omega:.3g} rad/s, worth {fr.d_equivalent:.3g} N m s/rad of damping): "
                     + ("modelled in the fit" if fr.compensated else "not significant, left out"))
    cog = sorted({int(n[len("cogging"):].split("_")[0]) for n in res.torques if n.startswith("cogging")})
    for n in cog:
        (a, sa), (b, sb) = res.torques[f"cogging{n}_sin"], res.torques[f"cogging{n}_cos"]
        lines.append(f"  cogging order {n}: {a:.3g} +- {sa:.2g} sin + {b:.3g} +- {sb:.2g} cos N m "
                     f"(amplitude {math.hypot(a, b):.3g} N m)")
    if res.cogging_scan:
        from sysid.scans import cogging_scan_text

        lines.append("  " + cogging_scan_text(res.cogging_scan))
    lines.extend(f"warning: {w}" for w in res.warnings)
    return "\n".join(lines)


# ---------------------------------------------------------------- the fit's flags (fit and batch)
#: The flags of ``sysid fit`` that decide one log's fit, declared once: ``sysid fit`` and ``sysid
#: batch`` (where they apply to every log) both take them through :func:`with_fit_flags`, and they
#: reach :func:`sysid.fitjob.fit_files` as one :class:`sysid.fitjob.FitOptions`. Entries: (parameter
#: name, typer annotation, default, FitOptions field). A new fit flag is one entry here, a field of
#: FitOptions and its use in fit_files.
FIT_FLAGS = (
    ("gear_ratio", GearOpt, None, "gear_ratio"),
    ("no_delay", Annotated[bool, typer.Option("--no-delay", help="Do not estimate the input delay (fix it at 0).")], False, "no_delay"),
    ("no_friction", Annotated[bool, typer.Option("--no-friction",
                                                 help="Logs: do not estimate and model the motor and load friction.")], False, "no_friction"),
    ("lag", Annotated[Optional[bool], typer.Option("--lag/--no-lag", help="Estimate a first-order actuator (current-loop) "
                                                   "lag 1/(1 + s lag) or not; default: kept when the data call for it "
                                                   "(likelihood ratio); or give it with --fix lag=SECONDS.")], None, "lag"),
    ("ground", Annotated[Optional[bool], typer.Option("--ground/--no-ground", help="Estimate a motor stiffness to ground "
                                                      "k_ground (the linear part of cogging torque) or not; default: kept "
                                                      "when the data call for it (likelihood ratio); or --fix k_ground=N_M_PER_RAD.")], None, "ground"),
    ("cogging", Annotated[Optional[list[int]], typer.Option("--cogging", metavar="ORDER",
                                                            help="Logs: model a cogging torque of this order per motor "
                                                            "revolution (data sheet: slots and poles), repeatable.")], None, "cogging"),
    ("scan_cogging", Annotated[bool, typer.Option("--scan-cogging/--no-scan-cogging",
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
    """Give a command the fit's flags (:data:`FIT_FLAGS`) after its own; it receives them as ``options``.

    The wrapper's signature is what typer reads; called from Python (as ``demo`` does), the fit
    flags left out take their defaults.
    """
    sig = inspect.signature(command, eval_str=True)
    own = [p for p in sig.parameters.values() if p.name != "options"]
    extra = [inspect.Parameter(name, inspect.Parameter.KEYWORD_ONLY, default=default, annotation=ann)
             for name, ann, default, _field in FIT_FLAGS]

    @functools.wraps(command)
    def wrapper(**kwargs):
        flags = {name: kwargs.pop(name, default) for name, _ann, default, _field in FIT_FLAGS}
        return command(options=_fit_options(flags), **kwargs)

    params = own + extra
    wrapper.__signature__ = sig.replace(parameters=params)
    wrapper.__annotations__ = {p.name: p.annotation for p in params}
    return wrapper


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
    from sysid.fitjob import fit_files
    from sysid.params import write_params

    options.check()
    out = out if out is not None else Path(inputs[0].name.split(".")[0] + ".params.toml")
    check_outputs_differ(inputs, [out, report])
    with progress("reading and fitting", total=len(inputs), quiet=quiet) as advance:
        run = fit_files(inputs, options, on_read=advance)
    res, pf = run.result, run.paramfile
    write_params(out, pf)
    _report_hook(report, inputs=run.used, quiet=quiet or json_, logs=run.logs, fit=res, params=pf, title="Two-mass fit")
    if json_:
        doc = pf.to_doc()
        emit_json({
            "parameters": doc["parameters"], "stddev": doc["stddev"], "R": doc["model"]["R"], "fit": doc["fit"],
            "correlation": doc["correlation"], "interval95": {k: list(v) for k, v in res.interval95().items()},
            "units": doc["units"], "out": str(out),
        })
    say(_fit_text(res, res.interval95()), quiet)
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
    resume: Annotated[bool, typer.Option("--resume", help="Skip logs whose SHA-256 has an ok row in --out's results; "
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
    if report is not None and report.suffix.lower() != ".pdf":
        raise InputError(f"--report {report}: expected a file name ending in .pdf")
    check_outputs_differ([p for p in inputs if p.is_file()], [out / "results.csv", out / "results.parquet", report])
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
def _parse_range(text: str) -> tuple[float, float]:
    lo, sep, hi = text.partition(":")
    try:
        a, b = float(lo), float(hi)
    except ValueError:
        a = b = float("nan")
    if not sep or not (a == a and b == b) or abs(a) == float("inf") or abs(b) == float("inf") or not a < b:
        raise InputError(f"--range {text!r}: expected LO:HI in rad with LO < HI (centred torsion, e.g. -5e-4:5e-4)")
    return a, b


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
        bool, typer.Option("--no-kinematic-error", help="Moving joint: leave the gear's kinematic error in the torsion.")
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
    from sysid.fileio import provenance
    from sysid.logs import read_log
    from sysid.params import ParamFile, read_params, write_params
    from sysid.stiffness_analysis import log_gear_ratio, stiffness_from_logs
    from sysid.stiffness_check import cross_check, excited_range
    from sysid.stiffness_models import MODEL_NAMES

    if model != "auto" and model not in MODEL_NAMES:
        raise InputError(f"--model {model!r}: expected auto or one of {', '.join(MODEL_NAMES)}")
    if not 11 <= points <= 1001:
        raise InputError(f"--points {points}: expected 11 to 1001")
    if tau_s is not None and tau_s not in ("sensor", "current"):
        raise InputError(f"--tau-s {tau_s!r}: expected sensor or current")
    if meta is not None and len(logs) > 1:
        raise InputError("--meta applies to one log; give each log its own sidecar LOG.toml")
    rng = _parse_range(range_) if range_ is not None else None
    inputs = list(logs) + [p for p in (params, range_log) if p is not None]
    check_outputs_differ(inputs, [out, report])
    fitfile = read_params(params) if params is not None else None
    read = _read_logs(logs, map_, meta, joint, torque_constant, quiet or json_, fs=fs)
    with progress("stiffness", total=1, quiet=quiet or json_) as advance:
        R = gear_ratio
        r_note = ""
        if R is None and all(log_gear_ratio(lg) is None for lg in read):
            R = fitfile.R if fitfile is not None else 1.0
            r_note = f" (no --gear-ratio, no R in the sidecar: {'from ' + params.name if fitfile else 'assumed'})"
        result = stiffness_from_logs(read, R=R, model=model, kinematic_error=not no_kinematic_error, tau_s=tau_s)
        advance()
    _warn_conventions(read, result.R, quiet or json_)
    check = None
    if fitfile is not None and abs(fitfile.R - result.R) > 1e-9 * result.R:
        say(f"stiffness: warning: {params.name} has R = {fitfile.R:g}, the sweep R = {result.R:g}", quiet or json_)
    if fitfile is not None:
        K_fit = fitfile.parameters.get("K")
        if K_fit is None:
            raise InputError(f"{params}: [parameters] K is missing; the cross-check needs the fitted K")
        recorded = fitfile.tables.get("fit", {}).get("dtheta_range") if isinstance(fitfile.tables.get("fit"), dict) else None
        K_sd = fitfile.stddev.get("K", 0.0)
        if range_log is not None:
            rl = read_log(range_log)
            samples = excited_range(result, rl.signal("tau_s"))
            check = cross_check(result, K_fit, K_sd, samples=samples, range_source=f"torque of {range_log.name}")
        elif rng is not None:
            check = cross_check(result, K_fit, K_sd, dtheta_range=rng, range_source="--range")
        elif recorded is not None:
            check = cross_check(result, K_fit, K_sd, dtheta_range=tuple(recorded), range_source=f"{params.name} [fit]")
        else:
            say("stiffness: no torsion range for the cross-check with the fitted K (give --range LO:HI or --range-log LOG)", quiet or json_)
    if check is not None:
        result = result.with_cross_check(check)
    table = result.to_table(points)
    if out is not None:
        prov = provenance(inputs, hashes={str(lg.path): lg.sha256 for lg in read})
        if fitfile is not None:
            pf = ParamFile(R=fitfile.R, parameters=dict(fitfile.parameters), stddev=dict(fitfile.stddev),
                           structure=fitfile.structure, provenance=prov,
                           tables={**fitfile.tables, "stiffness": table})
        else:
            pf = ParamFile(R=result.R, provenance=prov, tables={"stiffness": table})
        write_params(out, pf)
    _report_hook(report, inputs=inputs, quiet=quiet or json_, logs=read, stiffness=result, params=fitfile)
    if json_:
        emit_json(result.to_json(points))
        return result
    say(_stiffness_text(result, len(logs), r_note, check, out), quiet)
    return result  # for callers such as demo; the console ignores it


def _stiffness_text(result, n_logs: int, r_note: str, check, out) -> str:
    """The terminal summary of `sysid stiffness`."""
    m = result.model
    coef = ", ".join(f"{k} = {v:.5g}" + (f" +- {m.stddev[k]:.2g}" if k in m.stddev else "") for k, v in m.coefficients.items())
    lo, hi = result.dtheta_range
    kind = result.log_kinds[0] if result.log_kinds else None
    lines = [
        f"stiffness: {n_logs} log(s), R = {result.R:g}{r_note}, {result.n_samples} samples on the branches, "
        f"torsion range {lo:.4g} .. {hi:.4g} rad",
    ]
    if kind is not None:
        lines.append(f"  log kind: {kind.kind} (load travel {kind.load_span:.3g} rad, {kind.motor_turns:.3g} motor turns, "
                     f"joint torque from the {'motor current' if result.tau_s_kind == 'current' else 'torque sensor'}): "
                     f"{kind.consequence}")
    ke_ = result.kinematic_error
    if ke_ is not None and ke_.estimated:
        terms = ", ".join(f"{t.side} {t.order:g}/turn {t.amplitude * 1e6:.3g} urad" for t in ke_.terms) or "none"
        lines.append(f"  kinematic error removed: peak {ke_.peak * 1e6:.3g} urad, rms {ke_.rms * 1e6:.3g} urad ({terms}; "
                     f"noise floor of an order {ke_.decoy_rms * 1e6:.2g} urad)")
    elif ke_ is not None:
        lines.append(f"  kinematic error: not estimated ({ke_.reason})")
    if result.friction is not None:
        f = result.friction
        visc = (f"viscous {f.viscous:.4g} +- {f.viscous_stddev:.2g} N m s/rad" if f.viscous_identified
                else "viscous not separable (one speed)")
        lines.append(f"  friction in the current-based torque (removed): Coulomb {f.coulomb:.4g} +- {f.coulomb_stddev:.2g} N m, "
                     f"{visc}; {f.level_at_speed:.4g} N m at the median speed")
    lines += [
        f"  model {m.name} ({result.selection}): {coef}",
        "  alternatives: " + ", ".join(f"{a.name} BIC {a.bic:.1f}" for a in result.alternatives),
        f"  {result.width} {result.hysteresis_torque:.4g} +- {result.hysteresis_torque_stddev:.2g} N m, "
        f"lost motion {result.lost_motion:.4g} +- {result.lost_motion_stddev:.2g} rad",
        "  offsets: " + "; ".join(
            f"dtheta0 {o['dtheta0']:.6g} rad, tau0 {o['tau0']:.4g} N m" + ("" if o["identified"] else " (centre taken at mid-span)")
            for o in result.offsets),
        f"  rate term c = {result.rate_coefficient:.4g} N m s/rad"
        + (" (removed)" if result.rate_removed else " (not significant or not identifiable: kept at 0)"),
        *(f"  refused: {w}" for w in result.refused),
        *(f"  note: {w}" for w in result.notes),
        *(f"  warning: {w}" for w in result.warnings),
    ]
    if check is not None:
        lines.append(
            f"  cross-check: fitted K {check.K_fit:.5g} +- {check.K_fit_stddev:.2g}, curve over "
            f"[{check.dtheta_range[0]:.3g}, {check.dtheta_range[1]:.3g}] rad ({check.range_source}) "
            f"{check.K_curve:.5g} +- {check.K_curve_stddev:.2g} N m/rad: z = {check.z:.2f}, "
            + ("agree" if check.agree else "DISAGREE") + " within 2 sigma"
        )
    if out is not None:
        lines.append(f"  wrote {out}")
    return "\n".join(lines)


# ---------------------------------------------------------------- evaluate
def _evaluate_compute(logs=None, params=None, stiffness=None, kn_ratios="0.2,1,5", scenario=None,
                      dl_cutoff="30", diagnose=True, duration="3", amplitude="0.5", freq="1",
                      map_=None, meta=None, quiet=False, joint=None, torque_constant=None, fs=None):
    """Read inputs and run the evaluation; returns ``(Evaluation, files read)`` (also for --report hooks)."""
    from experiments.evaluate import curve_from_stiffness_table, evaluate_logs, evaluate_paper, parse_kn_ratios
    from sysid.params import read_params

    ratios = parse_kn_ratios(kn_ratios)
    if scenario is not None:
        if scenario != "paper":
            raise InputError(f"--scenario {scenario!r}: expected 'paper'")
        if logs:
            raise InputError("--scenario paper runs without logs; give either LOG... or --scenario paper")
        with progress("paper scenario", quiet=quiet):
            ev = evaluate_paper(ratios, duration=_flag_number("--duration", duration, float, " [s]"),
                                amplitude=_flag_number("--amplitude", amplitude, float, " [N m]"),
                                freq_hz=_flag_number("--freq", freq, float, " [Hz]"))
        return ev, []
    if not logs:
        raise InputError("evaluate: give one or more LOG files (with a [controller] sidecar), or --scenario paper")
    if params is None:
        raise InputError("evaluate: --params PARAMS (the identified plant, a sysid.params/1 file) is required with logs")
    if meta is not None and len(logs) > 1:
        raise InputError("--meta applies to one log; give each log its LOG.toml sidecar instead")
    pf = read_params(params)
    plant = pf.two_mass()
    files = [params]
    curve, curve_name = None, None
    if stiffness is not None:
        sf = read_params(stiffness, require_model=False)
        table = sf.tables.get("stiffness")
        if not isinstance(table, dict):
            raise InputError(f"{stiffness}: no [stiffness] table (expected the output of `sysid stiffness`)")
        if not math.isclose(sf.R, plant.R, rel_tol=1e-9):
            raise InputError(
                f"{stiffness}: [model] R = {sf.R:g} but the plant of {params} has R = {plant.R:g}; "
                "the K(dtheta) curve must come from the same joint"
            )
        curve = curve_from_stiffness_table(table, where=f"{stiffness} [stiffness]")
        curve_name = f"{table.get('model', '?')} from {Path(stiffness).name}"
        files.append(stiffness)
    read = _read_logs(logs, map_, meta, joint, torque_constant, quiet, fs=fs)
    _warn_conventions(read, plant.R, quiet)
    files = list(logs) + files
    n_work = len(read) + 2 * 2 + len(ratios)
    with progress("evaluating", total=n_work, quiet=quiet) as advance:
        ev = evaluate_logs(read, plant, ratios, curve=curve, curve_name=curve_name,
                           dl_cutoff_hz=_flag_number("--dl-cutoff", dl_cutoff, float, " [Hz]"),
                           diagnose=diagnose, progress=advance)
    return ev, files


@app.command("evaluate")
def evaluate_cmd(
    logs: Annotated[Optional[list[Path]], typer.Argument(help="Closed-loop logs whose sidecars carry a \\[controller] table.")] = None,
    params: Annotated[Optional[Path], typer.Option("--params", help="Identified plant (parameter file from `sysid fit`).")] = None,
    stiffness: Annotated[Optional[Path], typer.Option("--stiffness", help="Parameter file with a \\[stiffness] table: time responses on the bench simulator with that K(dtheta).")] = None,
    kn_ratios: Annotated[str, typer.Option("--kn-ratios", metavar="R1,R2,...", help="Conv2 variants: K_n / K ratios.")] = "0.2,1,5",
    scenario: Annotated[Optional[str], typer.Option("--scenario", help="paper: the paper's setting without a log (Table 1, documented gains).")] = None,
    dl_cutoff: Annotated[str, typer.Option("--dl-cutoff", metavar="HZ", help="Low-pass of the d_L recovery [Hz].")] = "30",
    no_diagnose: Annotated[bool, typer.Option("--no-diagnose", help="Do not search for the change that explains a mismatching replay.")] = False,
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
    ev, files = _evaluate_compute(logs, params, stiffness, kn_ratios, scenario, dl_cutoff, not no_diagnose,
                                  duration, amplitude, freq, map_, meta, quiet, joint, torque_constant, fs=fs)
    if report is not None and params is not None:
        from sysid.params import read_params

        extra = {"params": read_params(params)}
        if stiffness is not None:
            extra["stiffness_params"] = read_params(stiffness, require_model=False)
    else:
        extra = {}
    _report_hook(report, inputs=files, quiet=quiet or json_, evaluation=ev, **extra)
    if json_:
        emit_json(ev.to_json())
    say(ev.table(), quiet)


# ---------------------------------------------------------------- report, export
def _report_hook(report: Optional[Path], inputs=(), quiet: bool = False, evaluation=None, **objects) -> None:
    """``--report FILE.pdf`` of frf / fit / stiffness / evaluate: the PDF of what the command has in hand.

    ``objects`` go to :func:`sysid.report.write_report` (``logs``, ``frf``, ``fit``, ``stiffness``,
    ``params``, ``stiffness_params``, ``pages``, ``title``); ``evaluation`` (an
    :class:`experiments.evaluate.Evaluation`) adds its pages. ``inputs`` are the files read (listed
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
    pages = []
    if evaluation or scenario is not None:
        from experiments.plots import pages_from_evaluation

        ev, files = _evaluate_compute(evaluation, params, stiffness, scenario=scenario, quiet=quiet)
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
    motor_dob: Annotated[bool, typer.Option("--motor-dob", help="Add the motor-side DOB (conv1, prop).")] = False,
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
        pf.two_mass(), sample_time, controller, gains, kn, motor_dob, tau_q, order, discretization, delay_samples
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
    check_outputs_differ([multisine, sweep, *closed], [out])
    out.mkdir(parents=True, exist_ok=True)
    frf_csv, params, stiff = out / "frf.csv", out / "params.toml", out / "stiffness.toml"
    start = time.perf_counter()

    def step(n: int, what: str) -> None:
        say(f"\n== {n}/6 {what}  (at {time.perf_counter() - start:.1f} s)", quiet)

    step(1, f"sysid info {multisine.name}")
    if not quiet:
        from sysid.info import summarize_log

        say(_info_text(summarize_log(read_log(multisine))))
    step(2, f"sysid frf {multisine.name} --out {frf_csv}")
    frf_cmd(logs=[multisine], out=frf_csv, quiet=quiet)
    step(3, f"sysid fit {multisine.name} --out {params}")
    fit = fit_cmd(inputs=[multisine], out=params, quiet=quiet)
    step(4, f"sysid stiffness {sweep.name} --out {stiff}")
    stiffness = stiffness_cmd(logs=[sweep], out=stiff, quiet=quiet)
    step(5, f"sysid evaluate disturbance_*.csv.gz ({len(closed)} logs) --params {params}")
    ev, _files = _evaluate_compute(closed, params, quiet=quiet)
    write_text(out / "evaluation.json", json.dumps(_json_safe(ev.to_json()), indent=2) + "\n")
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
        where = f"{ctx.command_path}: " if ctx is not None else ""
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
