"""Closed-loop figures of issue 5 (performance): prints wall times.

1. A closed-loop bench simulation of 60 s at 10 kHz with the nonlinear plant (cubic stiffness
   curve with hysteresis, friction, current loop, quantization, noise) and 8 RK4 substeps,
   the controller (Prop + motor-side DOB) stepped inside the simulator kernel. Target < 2 s.
2. ``evaluate_logs`` on a 10 s closed-loop log with 50 K_n ratios (replay, d_L recovery,
   twin, 54 variants: linear analysis and time response each). Target < 10 s. Also with a
   K(dtheta) curve (``--stiffness``), where every time response runs on the bench simulator.

Run: ``.venv/bin/python bench/bench_closedloop.py`` (the machine's load inflates the figures).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from experiments.closedloop import bench_spec, disturbance_experiment, spec_for_bench
from experiments.controllers import build_controller
from experiments.evaluation import evaluate_logs
from sysid import simulator as sim
from sysid.logs import Log


def _timed(fn):
    """Wall time [s]; the process CPU time of the last call is kept in ``_timed.cpu``."""
    t0, c0 = time.perf_counter(), time.process_time()
    out = fn()
    _timed.cpu = time.process_time() - c0
    return out, time.perf_counter() - t0


def main() -> None:
    base = sim.paper_bench(seed=1)
    cfg = base.replace(curve=sim.StiffnessCurve.cubic(base.plant.K, 2.0e5, hysteresis=0.01, hysteresis_width=1e-4),
                       substeps=8)
    spec = bench_spec(cfg, "prop", motor_dob=True)
    _, first = _timed(lambda: disturbance_experiment(cfg, spec, duration=0.01))
    log60, t60 = _timed(lambda: disturbance_experiment(cfg, spec, duration=60.0))
    n = len(log60.frame)
    print(f"closed loop 60 s at 10 kHz, nonlinear plant, {cfg.substeps} substeps, prop + motor DOB: "
          f"{t60:.3f} s wall, {_timed.cpu:.3f} s CPU ({n} samples; first call incl. JIT/cache load {first:.3f} s)"
          "  [target < 2 s]")
    ctrl = build_controller(spec_for_bench(spec, cfg)).lti()
    t_sim, c_sim = [], []
    for _ in range(3):
        _, t = _timed(lambda: sim.simulate(cfg, n, controller=ctrl, tau_ref=np.zeros(n), d_l=log60.frame["d_l"].to_numpy()))
        t_sim.append(t)
        c_sim.append(_timed.cpu)
    print(f"  of which sysid.simulator.simulate (the numba kernel and its frame): best of 3 {min(t_sim):.3f} s wall, "
          f"{min(c_sim):.3f} s CPU")

    log10 = disturbance_experiment(base, bench_spec(base, "conv2", kn_ratio=1.0), duration=10.0)
    lg = Log(path=Path("bench10s.csv"), data=log10.frame, sources={}, meta=log10.meta,
             meta_path=None, dt=1.0 / base.fs, jitter=0.0, jitter_std=0.0, sha256="")
    ratios = tuple(np.geomspace(0.1, 10.0, 50))
    evaluate_logs([lg], base.plant, (1.0,))  # warm up caches
    ev, t_sweep = _timed(lambda: evaluate_logs([lg], base.plant, ratios))
    print(f"evaluate 10 s log, {len(ratios)} K_n ratios ({len(ev.variants)} variants): {t_sweep:.3f} s wall, "
          f"{_timed.cpu:.3f} s CPU  [target < 10 s]")
    unstable = [v.kn_ratio for v in ev.variants if v.method == "conv2" and not v.analysis.stable]
    print(f"  conv2 unstable from K_n/K = {min(unstable):.3g}" if unstable else "  conv2 stable at every ratio")
    curve = sim.StiffnessCurve.cubic(base.plant.K, 2.0e5)
    ev, t_curve = _timed(lambda: evaluate_logs([lg], base.plant, ratios, curve=curve, curve_name="cubic"))
    print(f"  the same with --stiffness (time responses on the bench simulator, cubic K(dtheta), 4 substeps): "
          f"{t_curve:.3f} s wall, {_timed.cpu:.3f} s CPU")


if __name__ == "__main__":
    main()
