"""Speed of the numpy-only Levenberg-Marquardt (sysid.lm) against scipy's MINPACK LM.

For the two-mass fit problem sysid.frf_fit solves (synthetic FRF, 299 lines, two outputs, 30 dB,
six free parameters, from the automatic first start) and five noise seeds, prints the wall time
(best of N runs) and the residual / Jacobian evaluations of ``levenberg_marquardt`` and of
``scipy.optimize.least_squares(method="lm", x_scale="jac")``, and the import time of
``sysid.lm`` and of ``scipy.optimize`` in a fresh process (best of N; total and on top of numpy,
which sysid.frf_fit imports anyway).

    .venv/bin/python bench/bench_lm.py [--repeat 5]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time

import numpy as np


def fit_problem(seed: int):
    from sysid.frf_fit import synthetic_frf
    from sysid.likelihood import FitProblem
    from sysid.model import PAPER_TABLE1
    from sysid.start_values import initial_guess
    from sysid.twomass import FIT_NAMES

    p = PAPER_TABLE1.replace(delay=1.5e-4)
    data, _ = synthetic_frf(
        p, np.arange(1.0, 300.0, 1.0), ("theta_m", "theta_l"), snr_db=30, periods=10, rng=np.random.default_rng(seed)
    )
    fixed = {"lag": 0.0}
    prob = FitProblem(data, 1.0, tuple(FIT_NAMES), fixed)
    return prob, prob.to_x({**initial_guess(data, 1.0)[0], **fixed})


def best_time(call, repeat: int):
    best, out = np.inf, None
    for _ in range(repeat):
        t = time.perf_counter()
        out = call()
        best = min(best, time.perf_counter() - t)
    return best, out


def import_time(module: str, repeat: int, after_numpy: bool) -> float:
    pre = "import numpy; " if after_numpy else ""
    code = f"{pre}import time; t = time.perf_counter(); import {module}; print(time.perf_counter() - t)"
    return min(
        float(subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout)
        for _ in range(repeat)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=5, help="runs per figure; the best is printed")
    args = ap.parse_args()

    from scipy import optimize

    from sysid.lm import levenberg_marquardt

    print(f"two-mass fit problem, wall time best of {args.repeat}")
    print(f"{'seed':>4} {'lm ms':>8} {'nfev':>5} {'njev':>5} {'scipy ms':>9} {'nfev':>5} {'njev':>5} {'max rel dx':>11} {'rel dcost':>10}")
    totals = np.zeros(2)
    for seed in range(1, 6):
        prob, x0 = fit_problem(seed)
        t_lm, ours = best_time(lambda: levenberg_marquardt(prob.residual, x0, prob.jac, max_nfev=400), args.repeat)
        t_sp, ref = best_time(
            lambda: optimize.least_squares(
                prob.residual, x0, jac=prob.jac, method="lm", x_scale="jac", max_nfev=400, xtol=1e-10, ftol=1e-10
            ),
            args.repeat,
        )
        totals += (t_lm, t_sp)
        dx = float(np.max(np.abs(ours.x - ref.x) / np.abs(ref.x)))
        dc = abs(ours.cost - ref.cost) / ref.cost
        print(
            f"{seed:>4} {1e3 * t_lm:8.2f} {ours.nfev:5d} {ours.njev:5d} {1e3 * t_sp:9.2f} {ref.nfev:5d} {ref.njev:5d}"
            f" {dx:11.1e} {dc:10.1e}"
        )
    print(f" sum {1e3 * totals[0]:8.2f} {'':11} {1e3 * totals[1]:9.2f}")

    print(f"\nimport time in a fresh process, best of {args.repeat}")
    for module in ("sysid.lm", "scipy.optimize"):
        total = import_time(module, args.repeat, after_numpy=False)
        extra = import_time(module, args.repeat, after_numpy=True)
        print(f"  {module:15} {1e3 * total:7.1f} ms total, {1e3 * extra:7.1f} ms on top of numpy")


if __name__ == "__main__":
    main()
