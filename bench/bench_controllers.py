"""Benchmark: controllers and their linear analysis (issue 5).

Prints, on this machine:
* whole-log ``Controller.run`` (vectorized, sosfilt) on a 60 s log at 10 kHz for each variant,
  and the per-sample ``step`` rate (the firmware form, pure Python);
* one linear closed-loop analysis (poles, margins, bandwidth, FRFs on 1000 frequencies);
* the linear part of a 50-ratio K_n sweep (Conv2 at 50 K_n ratios).

Run: ``.venv/bin/python bench/bench_controllers.py``
"""

from __future__ import annotations

import time

import numpy as np

from experiments.analysis import analyze, sweep
from experiments.controllers import build_controller
from experiments.paper import PAPER_PLANT, paper_spec

VARIANTS = [("conv1", False), ("conv1", True), ("conv2", False), ("prop", False), ("prop", True)]


def best(fn, repeat=3):
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    n = 600_000  # 60 s at 10 kHz
    rng = np.random.default_rng(0)
    t = np.arange(n) * 1e-4
    theta_l = 0.05 * np.sin(2 * np.pi * 0.5 * t)
    tau_s = 0.2 * np.sin(2 * np.pi * 1.0 * t) + 0.01 * rng.standard_normal(n)
    u = (np.zeros(n), tau_s, theta_l + tau_s / PAPER_PLANT.K, theta_l)
    print("Controller.run, 60 s log at 10 kHz (600 000 samples):")
    for method, dob in VARIANTS:
        ctl = build_controller(paper_spec(method, dob, 5.0))
        dt = best(lambda: ctl.run(*u))
        print(f"  {ctl.spec.label:34s} {dt * 1e3:7.1f} ms")
    ctl = build_controller(paper_spec("prop", True))
    m = 20_000
    t0 = time.perf_counter()
    for k in range(m):
        ctl.step(0.0, tau_s[k], u[2][k], theta_l[k])
    dt = time.perf_counter() - t0
    print(f"Controller.step (prop + motor DOB, pure Python): {m / dt:,.0f} samples/s")
    dt = best(lambda: analyze(PAPER_PLANT, paper_spec("conv2", False, 1.0)))
    print(f"analyze (one variant, 1000 frequencies): {dt * 1e3:.1f} ms")
    ratios = np.geomspace(0.2, 5.0, 50)
    dt = best(lambda: sweep(PAPER_PLANT, paper_spec(), ratios, methods=("conv2",), motor_dob=(False,)), repeat=1)
    print(f"sweep, Conv2 at 50 K_n ratios (linear analysis): {dt:.2f} s")
    dt = best(lambda: sweep(PAPER_PLANT, paper_spec(), (0.2, 1.0, 5.0)), repeat=1)
    print(f"sweep, every variant at K_n in (0.2, 1, 5) K: {dt:.2f} s")


if __name__ == "__main__":
    main()
