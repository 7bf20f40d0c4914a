"""Cost of `sysid fit`, `frf`, `stiffness` and `evaluate` on long logs, as ratios to reading the file.

For each log length (60 s, 600 s, 3600 s at 10 kHz) and format (CSV, Parquet) it simulates the logs
with `sysid simulate` (under a folder in /tmp, never in the repository): a periodic multisine (two
realizations of 2 s periods, for `fit` and `frf`), a slow torsion sweep (for `stiffness`) and the
paper's disturbance experiment (for `evaluate`, with the parameters of a fit of a short multisine
log). Then it measures, each in a fresh process, a bare read of the file (`python -c` importing
pandas and reading it whole: `read_csv` or `read_parquet`) and each command on the log of its kind:
wall time and peak memory (the child's peak resident set, from `getrusage` in a wrapper process
whose only child is the command). It prints per size and format: the read's time and memory, each
command's time and memory and their ratios to the read of the same file. The bounds of issue 16
are <= 4 x the read's time and <= 2 x its memory.

Timings on a loaded machine vary; the ratios are measured side by side in one run, and the load
average (`os.getloadavg`) is printed with each row.

    .venv/bin/python bench/bench_long_logs.py [--sizes 60,600,3600] [--formats csv,parquet]
        [--commands fit,frf,stiffness,evaluate] [--dir DIR] [--runs N]

``--dir`` keeps the simulated logs there for later runs (default: a new folder under /tmp, kept
too, its path printed; the logs of an hour take about 2 GB as CSV).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

FS = 10000.0
#: Multisine period in samples (2 s at 10 kHz) and realizations per log.
SAMPLES = 20000
REALIZATIONS = 2
#: Torsion sweep cycle [s].
SWEEP_PERIOD = 10.0
COMMANDS = ("fit", "frf", "stiffness", "evaluate")
#: Which simulated log each command reads.
KIND_OF = {"fit": "multisine", "frf": "multisine", "stiffness": "stiffness", "evaluate": "disturbance"}
BOUND_TIME, BOUND_MEM = 4.0, 2.0

#: Runs ``argv`` as its only child; prints wall time [s], the child's peak RSS [kB] and its exit code.
_WRAPPER = r"""
import resource, subprocess, sys, time
t = time.perf_counter()
rc = subprocess.call(sys.argv[1:], stdout=subprocess.DEVNULL)
wall = time.perf_counter() - t
print(wall, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, rc)
"""

_READ = {
    "parquet": "import pandas as pd, sys; pd.read_parquet(sys.argv[1])",
    "csv": "import pandas as pd, sys; pd.read_csv(sys.argv[1])",
}


def sysid_exe() -> str:
    """The `sysid` console script of this interpreter's environment."""
    exe = Path(sys.executable).with_name("sysid")
    return str(exe) if exe.exists() else "sysid"


def measure(argv: list[str], cwd: Path, log: Path) -> tuple[float, float]:
    """Wall time [s] and peak memory [MB] of ``argv`` run in a fresh process; its stderr goes to ``log``."""
    with open(log, "w") as err:
        out = subprocess.run([sys.executable, "-c", _WRAPPER, *argv], cwd=cwd, stderr=err,
                             stdout=subprocess.PIPE, text=True, check=True).stdout.split()
    wall, rss, rc = float(out[0]), float(out[1]), int(out[2])
    if rc != 0:
        raise SystemExit(f"{' '.join(argv)} failed (exit {rc}); see {log}")
    return wall, rss / 1024.0


def simulate(kind: str, seconds: int, path: Path) -> None:
    """``sysid simulate KIND`` of ``seconds`` at 10 kHz into ``path`` (and its sidecar)."""
    exe = sysid_exe()
    if kind == "multisine":
        periods = int(round(seconds * FS / SAMPLES / REALIZATIONS))
        args = ["multisine", "--periods", str(periods), "--realizations", str(REALIZATIONS), "--samples", str(SAMPLES)]
    elif kind == "stiffness":
        args = ["stiffness", "--cycles", str(max(1, int(round(seconds / SWEEP_PERIOD)))), "--period", str(SWEEP_PERIOD),
                "--fs", str(FS)]
    else:
        args = ["disturbance", "--duration", str(seconds), "--fs", str(FS)]
    subprocess.run(["nice", "-n", "5", exe, "simulate", *args, "--out", str(path), "-q"], check=True)


def to_csv(parquet: Path, csv: Path) -> None:
    """The Parquet log's table as CSV (same values; the sidecar ``LOG.toml`` is shared)."""
    import pyarrow.csv as pc
    import pyarrow.parquet as pq

    tmp = csv.with_name(csv.name + ".part")
    pc.write_csv(pq.read_table(parquet), tmp)
    tmp.replace(csv)


def log_path(folder: Path, kind: str, seconds: int, fmt: str) -> Path:
    """The log of ``kind`` and length, made on first use (Parquet simulated, CSV converted from it)."""
    pq_path = folder / f"{kind}{seconds}.parquet"
    if not pq_path.exists():
        t = time.perf_counter()
        simulate(kind, seconds, pq_path)
        print(f"# simulated {pq_path.name} in {time.perf_counter() - t:.0f} s", flush=True)
    if fmt == "parquet":
        return pq_path
    csv = folder / f"{kind}{seconds}.csv"
    if not csv.exists():
        to_csv(pq_path, csv)
    return csv


def params_file(folder: Path) -> Path:
    """Parameters for `sysid evaluate`: the fit of a 20 s multisine log of the same bench."""
    out = folder / "plant.params.toml"
    if not out.exists():
        log = log_path(folder, "multisine", 20, "parquet")
        subprocess.run([sysid_exe(), "fit", str(log), "-o", str(out), "-q"], check=True, cwd=folder)
    return out


def command_argv(cmd: str, log: Path, folder: Path) -> list[str]:
    exe = sysid_exe()
    out = folder / "out"
    out.mkdir(exist_ok=True)
    stem = log.name.replace(".", "_")
    if cmd == "fit":
        return [exe, "fit", str(log), "-o", str(out / f"{stem}.params.toml"), "-q"]
    if cmd == "frf":
        return [exe, "frf", str(log), "-o", str(out / f"{stem}.frf.csv"), "-q"]
    if cmd == "stiffness":
        return [exe, "stiffness", str(log), "-o", str(out / f"{stem}.stiffness.toml"), "-q"]
    return [exe, "evaluate", str(log), "--params", str(params_file(folder)), "-q"]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="60,600,3600", help="Log lengths [s], comma-separated (default 60,600,3600).")
    ap.add_argument("--formats", default="csv,parquet", help="csv, parquet or both (default both).")
    ap.add_argument("--commands", default=",".join(COMMANDS), help="Commands to measure (default all four).")
    ap.add_argument("--dir", type=Path, help="Folder for the simulated logs (kept; reused when they exist).")
    ap.add_argument("--runs", type=int, default=1, help="Runs of each measurement; the fastest is printed.")
    ap.add_argument("--json", type=Path, help="Also write the figures as JSON to this file.")
    args = ap.parse_args()
    sizes = [int(s) for s in args.sizes.split(",") if s]
    formats = [f.strip() for f in args.formats.split(",") if f.strip()]
    commands = [c.strip() for c in args.commands.split(",") if c.strip()]
    for c in commands:
        if c not in COMMANDS:
            ap.error(f"--commands: {c!r} is not one of {', '.join(COMMANDS)}")
    for f in formats:
        if f not in _READ:
            ap.error(f"--formats: {f!r} is not csv or parquet")
    folder = args.dir or Path(tempfile.mkdtemp(prefix="sysid_long_logs_", dir="/tmp"))
    folder.mkdir(parents=True, exist_ok=True)
    print(f"# logs in {folder}; {os.cpu_count()} cores; python {sys.version.split()[0]}")
    print(f"# bounds: command <= {BOUND_TIME:g} x read time and <= {BOUND_MEM:g} x read peak memory")
    header = (f"{'size':>5} {'fmt':>7} {'command':>9} {'rows':>9} {'MB file':>8} {'read s':>7} {'read MB':>8} "
              f"{'cmd s':>7} {'cmd MB':>8} {'t ratio':>7} {'m ratio':>7} {'missed':>8} {'load':>5}")
    print(header, flush=True)
    rows = []
    for seconds in sizes:
        for fmt in formats:
            reads = {}
            for cmd in commands:
                kind = KIND_OF[cmd]
                log = log_path(folder, kind, seconds, fmt)
                if cmd == "evaluate":
                    params_file(folder)
                if kind not in reads:
                    reads[kind] = min((measure([sys.executable, "-c", _READ[fmt], str(log)], folder,
                                               folder / "read.err") for _ in range(args.runs)), key=lambda m: m[0])
                rt, rm = reads[kind]
                ct, cm = min((measure(command_argv(cmd, log, folder), folder, folder / f"{cmd}.err")
                              for _ in range(args.runs)), key=lambda m: m[0])
                tr, mr = ct / rt, cm / rm
                ok = ",".join(w for w, bad in (("time", tr > BOUND_TIME), ("mem", mr > BOUND_MEM)) if bad) or "-"
                load = os.getloadavg()[0]
                n_rows = int(round(seconds * FS))
                print(f"{seconds:>5} {fmt:>7} {cmd:>9} {n_rows:>9} {log.stat().st_size / 1e6:>8.0f} {rt:>7.2f} {rm:>8.0f} "
                      f"{ct:>7.2f} {cm:>8.0f} {tr:>7.2f} {mr:>7.2f} {ok:>8} {load:>5.1f}", flush=True)
                rows.append({"seconds": seconds, "format": fmt, "command": cmd, "read_s": rt, "read_mb": rm,
                             "command_s": ct, "command_mb": cm, "time_ratio": tr, "memory_ratio": mr, "load": load})
    print("# missed: the bounds a command misses (time, mem), '-' when it meets both", flush=True)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
