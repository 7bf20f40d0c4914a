"""Throughput of `sysid batch` against one `sysid fit` process per log, on a simulated fleet.

Writes a fleet of simulated joint logs (`sysid simulate fleet`: 25 robots x 2 joints x 4 dates =
200 logs of 5 s at 2 kHz), then times

- one `sysid fit LOG` process per log, run one after another (what a shell loop does: one core);
- `sysid batch FOLDER --jobs 1` and `--jobs N` (N = the CPUs, default), optionally `--dask local`.

Prints for each: wall time, logs per second, CPU seconds per log (user + system of the process
and all its children, so the batch's workers count), and the ratios: the batch's logs per second
per core over the single processes' (target >= 1.5), and jobs N over jobs 1 (near-linear: N).
The batch's table is checked to equal the single fits' parameter files.

    .venv/bin/python bench/bench_batch.py [--logs 200] [--keep DIR] [--dask]
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
import tomllib
from pathlib import Path


def _timed(cmd: list[str], env: dict) -> tuple[float, float]:
    """Wall and CPU seconds (user + system, children included) of one command."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    subprocess.run(cmd, check=False, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=200, help="Logs in the fleet (a multiple of 8: robots x 2 joints x 4 dates).")
    ap.add_argument("--jobs", type=int, default=None, help="Workers of the parallel batch (default: the CPUs).")
    ap.add_argument("--keep", type=Path, help="Folder to write (and keep) the fleet and the outputs in.")
    ap.add_argument("--dask", action="store_true", help="Also time --dask local.")
    args = ap.parse_args()
    from sysid.batch import default_jobs, read_results, row_from_params

    jobs = args.jobs or default_jobs()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_batch_"))
    root.mkdir(parents=True, exist_ok=True)
    # a user's machine keeps compiled bytecode (some shells set PYTHONDONTWRITEBYTECODE)
    env = {k: v for k, v in os.environ.items() if k != "PYTHONDONTWRITEBYTECODE"}
    sysid = [sys.executable, "-c", "import sysid_cli; sysid_cli.main()"]
    fleet = root / "fleet"
    robots = max(args.logs // 8, 1)
    if not fleet.exists():
        t = time.perf_counter()
        subprocess.run([*sysid, "simulate", "fleet", "--out", str(fleet), "--robots", str(robots), "--joints", "2",
                        "--dates", "4", "--quiet"], check=True, env=env)
        print(f"simulated {robots * 8} logs into {fleet} in {time.perf_counter() - t:.1f} s")
    logs = sorted(fleet.rglob("*.csv.gz"))
    n = len(logs)
    subprocess.run([*sysid, "fit", str(logs[0]), "--out", str(root / "warm.params.toml"), "--quiet"], check=True, env=env)

    singles = root / "single"
    singles.mkdir(exist_ok=True)
    wall_s = cpu_s = 0.0
    for log in logs:
        name = f"{log.parent.name}__{log.name.split('.')[0]}"
        w, c = _timed([*sysid, "fit", str(log), "--out", str(singles / f"{name}.params.toml"), "--quiet"], env)
        wall_s, cpu_s = wall_s + w, cpu_s + c
    rate_s = n / wall_s
    print(f"{n} single `sysid fit` processes, one after another: {wall_s:.1f} s wall, {rate_s:.3g} logs/s, "
          f"{cpu_s / n:.3f} CPU s per log")

    results = {}
    runs = [("jobs 1", ["--jobs", "1"], 1), (f"jobs {jobs}", ["--jobs", str(jobs)], jobs)]
    if args.dask:
        runs.append((f"dask local, {jobs} workers", ["--jobs", str(jobs), "--dask", "local"], jobs))
    for label, flags, cores in runs:
        out = root / ("out_" + label.replace(" ", "_").replace(",", ""))
        w, c = _timed([*sysid, "batch", str(fleet), "--out", str(out), "--quiet", *flags], env)
        results[label] = (w, c, cores, out)
        print(f"sysid batch {label}: {w:.1f} s wall, {n / w:.3g} logs/s ({n / w / cores:.3g} per core), "
              f"{c / n:.3f} CPU s per log; per core {n / w / cores / rate_s:.2f} x the single processes")
    w1 = results["jobs 1"][0]
    wn = results[f"jobs {jobs}"][0]
    print(f"jobs {jobs} over jobs 1: {w1 / wn:.2f} x the logs per second (linear: {jobs}); "
          f"CPU per log single/batch: {cpu_s / results[f'jobs {jobs}'][1]:.2f} x")

    # the batch's rows are the single fits' parameter files
    table = read_results(results[f"jobs {jobs}"][3]).set_index("params")
    differ = 0
    for p in sorted(singles.glob("*.params.toml")):
        row = row_from_params(tomllib.loads(p.read_text()))
        got = table.loc[f"params/{p.name}"]
        differ += any(not (v == got[k] or (v != v and got[k] != got[k])) for k, v in row.items() if k != "warnings")
    print(f"rows that differ from their single fit: {differ} of {n}")
    for label, (_w, _c, _cores, out) in results.items():
        if label != f"jobs {jobs}":
            from sysid.batch import equal_tables

            print(f"table of {label} equals jobs {jobs}'s: {equal_tables(read_results(out), read_results(results[f'jobs {jobs}'][3]))}")


if __name__ == "__main__":
    main()
