"""Crest factor of a 200-line log-spaced multisine: random, Schroeder and minimized phases.

Design: fs = 10 kHz, period N = 10000 samples (1 s, 1 Hz resolution), 200
log-spaced lines from 1 to 1000 Hz on the full grid, flat amplitudes, rms 1 N m.
Random phases: the mean (and spread) over 20 seeds, and seed 0. Minimized:
both methods of ``sysid.excitation.minimize_crest`` started from Schroeder phases.

Run: ``.venv/bin/python bench/bench_crest.py``
"""

from __future__ import annotations

import time

import numpy as np

from sysid.excitation import design_multisine

FS, N, FMIN, FMAX, LINES = 10000.0, 10000, 1.0, 1000.0, 200


def design(**kw):
    return design_multisine(FS, N, FMIN, FMAX, n_lines=LINES, spacing="log", **kw)


def main() -> None:
    print(f"multisine: {LINES} log-spaced lines {FMIN:g}-{FMAX:g} Hz, fs {FS:g} Hz, N {N} (1 Hz resolution), flat")
    rand = np.array([design(phases="random", seed=s).crest_factor for s in range(20)])
    print(f"random phases     crest factor {rand.mean():.3f} (mean of 20 seeds, min {rand.min():.3f}, "
          f"max {rand.max():.3f}; seed 0: {rand[0]:.3f})")
    sch = design(phases="schroeder")
    print(f"Schroeder phases  crest factor {sch.crest_factor:.3f}")
    for method in ("clip", "lp"):
        t0 = time.perf_counter()
        ms = design(phases="schroeder", crest=method)
        dt = time.perf_counter() - t0
        assert np.array_equal(ms.amplitudes, sch.amplitudes)
        print(f"minimized ({method:4s})  crest factor {ms.crest_factor:.3f}  ({dt:.2f} s)")


if __name__ == "__main__":
    main()
