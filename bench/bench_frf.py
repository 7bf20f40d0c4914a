"""FRF figures of issue 3 (performance): prints wall times of the FRF stage on a 60 s, 10 kHz log.

A paper-bench multisine log (600 000 rows: 20 000-sample periods, 15 periods x 2 realizations,
333 lines 1.5-500 Hz) is simulated and written as CSV once; then timed:

1. ``pandas.read_csv`` of that CSV (the reference the issue compares ``sysid fit`` with),
2. ``read_log`` (pandas read plus the log checks),
3. ``frf_from_log`` (periodic BLA, robust local polynomial noise estimate) - the FRF time,
4. ``frf_from_log(method="lpm")`` and ``method="h1"`` on the same log (non-periodic estimators),
5. ``write_frf_csv`` and ``read_frf_csv`` of the result.

``sysid fit`` must finish in under 3 s including the CSV read; the FRF share is item 3.
Run: ``.venv/bin/python bench/bench_frf.py`` (other engineers' load on the shared 2-core
machine inflates the figures; the best of 3 runs is printed).
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import pandas as pd

from sysid import simulator as sim
from sysid.excitation import design_multisine
from sysid.fileio import write_csv, write_toml
from sysid.frfio import read_frf_csv, write_frf_csv
from sysid.log_frf import frf_from_log
from sysid.logs import read_log


def _best(fn, repeat: int = 3):
    best, out = float("inf"), None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main() -> None:
    fs = 10000.0
    ms = design_multisine(fs, 20000, 1.0, 500.0, grid="random-odd", rms=0.2, seed=1)
    t0 = time.perf_counter()
    run = sim.multisine_run(sim.paper_bench(fs=fs, seed=1), ms, periods=15, transient_periods=1, realizations=2)
    t_sim = time.perf_counter() - t0
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "bench60.csv"
        write_csv(path, run.frame)
        write_toml(path.with_suffix(".toml"), run.meta)
        size = path.stat().st_size / 1e6
        _, t_pd = _best(lambda: pd.read_csv(path))
        log, t_read = _best(lambda: read_log(path))
        frf, t_frf = _best(lambda: frf_from_log(log))
        _, t_lpm = _best(lambda: frf_from_log(log, method="lpm"))
        _, t_h1 = _best(lambda: frf_from_log(log, method="h1"))
        out = Path(tmp) / "bench60.frf.csv"
        _, t_w = _best(lambda: write_frf_csv(out, frf))
        _, t_r = _best(lambda: read_frf_csv(out))
    print(f"log: {len(run.frame)} rows, {len(run.frame.columns)} columns, {size:.1f} MB CSV "
          f"(simulated in {t_sim:.2f} s)")
    print(f"FRF: {frf.method}, {len(frf.f)} lines, {frf.meta['realizations']} realizations x "
          f"{frf.meta['periods_used']} periods used, dof {frf.dof}")
    print(f"pandas.read_csv          {t_pd:7.3f} s")
    print(f"read_log                 {t_read:7.3f} s")
    print(f"frf_from_log (periodic)  {t_frf:7.3f} s")
    print(f"frf_from_log (lpm)       {t_lpm:7.3f} s")
    print(f"frf_from_log (h1)        {t_h1:7.3f} s")
    print(f"write_frf_csv            {t_w:7.3f} s")
    print(f"read_frf_csv             {t_r:7.3f} s")
    print(f"read_log + periodic FRF  {t_read + t_frf:7.3f} s (budget of sysid fit end to end: 3 s)")


if __name__ == "__main__":
    main()
