"""Wall times of the bench simulator (issue 2 figure): 60 s at 10 kHz, 8 RK4 substeps.

Prints:
  * a fresh process with an empty numba cache (import, compilation, simulation),
  * a fresh process with the cache filled by the first (import, cache load, simulation),
  * in-process repeated runs: open loop (multisine torque) and closed loop
    (position-hold PD controller stepped inside the kernel),
  * the whole command `sysid simulate multisine` writing the 60 s log (.csv.gz, .csv, .parquet)
    and its sidecar.

Usage: python bench/bench_simulate.py [--repeat N]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SECONDS = 60.0
FS = 10000.0

_CHILD = r"""
import time
t0 = time.perf_counter()
import numpy as np
from sysid.excitation import design_multisine
from sysid.simulator import multisine_run, paper_bench
cfg = paper_bench(fs={fs})
ms = design_multisine({fs}, 20000, 1.0, 500.0, grid="random-odd", rms=0.2, seed=0)
periods = int(round({seconds} * {fs} / 20000 / 2))
t1 = time.perf_counter()
log = multisine_run(cfg, ms, periods=periods, transient_periods=1, realizations=2)
t2 = time.perf_counter()
assert len(log.frame) == int({seconds} * {fs})
print(f"{{t2 - t0:.3f}} {{t2 - t1:.3f}}")
"""


def _child(cache_dir: str) -> tuple[float, float]:
    env = dict(os.environ, NUMBA_CACHE_DIR=cache_dir)
    code = _CHILD.format(fs=FS, seconds=SECONDS)
    out = subprocess.run([sys.executable, "-c", code], env=env, check=True, capture_output=True, text=True)
    total, sim = map(float, out.stdout.split())
    return total, sim


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3, help="in-process repetitions (best is printed)")
    args = ap.parse_args()
    n = int(SECONDS * FS)
    print(f"bench simulator: {SECONDS:g} s at {FS:g} Hz = {n} samples, 8 RK4 substeps (paper bench, all effects on)")
    print(f"machine: {os.cpu_count()} cores, load average {os.getloadavg()[0]:.2f} (shared machine: times are inflated)")

    with tempfile.TemporaryDirectory() as cache:
        total, sim = _child(cache)
        print(f"fresh process, empty numba cache : {total:6.2f} s total (compile + simulate {sim:.2f} s)")
        total, sim = _child(cache)
        print(f"fresh process, cached compilation: {total:6.2f} s total (simulate {sim:.2f} s)")

    import numpy as np

    from sysid.excitation import design_multisine
    from sysid.simulator import paper_bench, position_hold_controller, position_hold_gains, simulate

    cfg = paper_bench(fs=FS)
    ms = design_multisine(FS, 20000, 1.0, 500.0, grid="random-odd", rms=0.2, seed=0)
    u = np.tile(ms.signal(1), n // 20000)
    g = position_hold_gains(cfg.plant)
    ctrl = position_hold_controller(g["kp"], g["kd"], fs=FS, tau_d=g["tau_d"])
    simulate(cfg, 1000, tau_ff=u[:1000])
    simulate(cfg, 1000, controller=ctrl, r=u[:1000])
    best = {"open": [float("inf")] * 2, "closed": [float("inf")] * 2}
    for _ in range(args.repeat):
        for key, kwargs in (("open", dict(tau_ff=u)), ("closed", dict(controller=ctrl, r=u))):
            w0, c0 = time.perf_counter(), time.process_time()
            simulate(cfg, n, **kwargs)
            w, c = time.perf_counter() - w0, time.process_time() - c0
            best[key] = [min(best[key][0], w), min(best[key][1], c)]
    for key, label, limit in (("open", "open loop (multisine torque)", 10), ("closed", f"closed loop (PD, {ctrl.n_states} state)", 2)):
        w, c = best[key]
        print(f"in process, {label:30s}: {w:6.2f} s wall, {c:6.2f} s CPU (best of {args.repeat}; limit {limit} s)")

    sysid = Path(sys.executable).with_name("sysid")
    periods = int(round(SECONDS * FS / 20000 / 2))
    with tempfile.TemporaryDirectory() as tmp:
        for name in ("ms60.csv.gz", "ms60.csv", "ms60.parquet"):
            out = Path(tmp) / name
            cmd = [str(sysid), "simulate", "multisine", "--out", str(out), "--periods", str(periods), "--quiet"]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True)
            t1 = time.perf_counter()
            print(f"sysid simulate multisine --out {name:13s}: {t1 - t0:6.2f} s wall, {out.stat().st_size / 1e6:5.1f} MB")
    print("(the command's time beyond the simulation is pandas CSV formatting and gzip level 9)")


if __name__ == "__main__":
    main()
