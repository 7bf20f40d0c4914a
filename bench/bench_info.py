"""Wall time and peak memory of ``sysid info`` on a 60 s, 10 kHz multisine log.

The log comes from the bench simulator (``sysid simulate multisine``: paper
bench, 10 realizations x 6 periods of 1 s, 334 random-odd lines 1-1000 Hz,
+-15 % timestamp jitter; 600 000 rows, 5 columns, about 33 MB of CSV).
``sysid info`` then runs as a separate process, with and without the sidecar
(without it the multisine is detected from ``tau_m``); wall time is the best of
``--repeat`` runs, peak memory is the child's maximum resident set size
(``os.wait4``). An in-process breakdown (read_log / summarize_log, with the
tracemalloc peak of the summary) follows.

Run: ``.venv/bin/python bench/bench_info.py [--repeat 3] [--keep DIR]``
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
import tracemalloc
from pathlib import Path


def _sysid() -> list[str]:
    exe = Path(sys.executable).with_name("sysid")
    return [str(exe)] if exe.exists() else [sys.executable, "-c", "import sysid_cli; sysid_cli.main()"]


def _run(args: list[str]) -> tuple[float, float]:
    """Wall time [s] and max RSS [MB] of one child process."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    err = proc.stderr.read().decode()
    proc.stderr.close()
    proc.returncode = os.waitstatus_to_exitcode(status)
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(args)} failed ({proc.returncode}): {err}")
    return wall, usage.ru_maxrss / 1024.0  # ru_maxrss is in KiB on Linux


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--keep", type=Path, default=None, help="write the log into this folder and keep it")
    opts = ap.parse_args()
    folder = opts.keep or Path(tempfile.mkdtemp(prefix="bench_info_"))
    folder.mkdir(parents=True, exist_ok=True)
    log = folder / "ms60.csv"
    try:
        if not log.exists():
            t0 = time.perf_counter()
            _run(_sysid() + ["simulate", "multisine", "--samples", "10000", "--periods", "6", "--realizations", "10",
                             "--fmin", "1", "--fmax", "1000", "--jitter", "0.15", "--seed", "0", "--out", str(log)])
            print(f"made {log.name}: {log.stat().st_size / 1e6:.1f} MB in {time.perf_counter() - t0:.1f} s (simulator)")
        empty = folder / "empty.toml"
        empty.write_text("")
        for label, extra in (("with sidecar", []), ("detected (no [excitation])", ["--meta", str(empty)])):
            runs = [_run(_sysid() + ["info", str(log), *extra]) for _ in range(opts.repeat)]
            wall = min(r[0] for r in runs)
            rss = max(r[1] for r in runs)
            print(f"sysid info, {label:27s}: wall {wall:.2f} s (best of {opts.repeat}), peak RSS {rss:.0f} MB")
        t0 = time.perf_counter()
        _run(_sysid() + ["--help"])
        print(f"  (process start-up alone, sysid --help: {time.perf_counter() - t0:.2f} s)")

        from sysid.loginfo import summarize_log
        from sysid.logs import read_log

        t0 = time.perf_counter()
        lg = read_log(log, meta=empty)
        t1 = time.perf_counter()
        tracemalloc.start()
        info = summarize_log(lg)
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        t2 = time.perf_counter()
        ms = info.multisine
        print(f"in process: read_log {t1 - t0:.2f} s, summarize_log (detection) {t2 - t1:.2f} s, "
              f"tracemalloc peak of the summary {peak / 1e6:.0f} MB")
        print(f"  detected: period {ms.samples_per_period} samples, {ms.n_lines} lines, "
              f"{ms.f_min:.4g}-{ms.f_max:.4g} Hz, {ms.grid}")
    finally:
        if opts.keep is None:
            shutil.rmtree(folder, ignore_errors=True)


if __name__ == "__main__":
    main()
