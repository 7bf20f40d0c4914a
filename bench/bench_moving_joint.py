"""Benchmark: stiffness of a moving joint under gravity, over seeds (the acceptance figures).

Each seed simulates a LARA8-like joint (R 101, CSF-25 three-segment curve K1 31000, K2
50000, K3 57000 N m/rad, T1 14, T2 48 N m, 2 N m hysteresis, 24-bit encoders) swept twice
through +-2.6 rad under gravity, at two poses of the proximal joints (gravity phases 0 and
a random 0.8-2.0 rad) and at two speeds per sweep (0.2 and 0.4 rad/s). The gear has a
kinematic error (orders 2 and 4 per motor turn, 1 per output turn, random phases) whose
amplitudes add up to the torsion at 10 % of the rated torque, and the joint torque comes
from the motor current (``tau_s = "current"``), which carries the motor's Coulomb
(8.08 N m at the joint) and viscous (R^2 D_M = 5.10 N m s/rad) friction. Prints each
seed's K1, K2, K3, T1, T2 and friction, and the largest errors against the truth.

    .venv/bin/python bench/bench_moving_joint.py [--seeds 20] [--poses 2] [--tau-s current|sensor]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

# the regression's matrix products are small: BLAS threads only contend on a busy machine
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sysid import simulator as sim  # noqa: E402
from sysid.fileio import write_csv, write_toml  # noqa: E402
from sysid.logs import read_log  # noqa: E402
from sysid.stiffness_analysis import stiffness_from_logs  # noqa: E402

TRUTH = {"K1": 3.1e4, "K2": 5.0e4, "K3": 5.7e4, "T1": 14.0, "T2": 48.0}
LIMITS = {"K1": 0.05, "K2": 0.05, "K3": 0.05, "T1": 0.10, "T2": 0.10, "coulomb": 0.10, "viscous": 0.10}


def seed_logs(folder: Path, seed: int, poses: int, tau_s: str):
    """Write the seed's logs (one per pose) with sidecars; return their paths and the friction truth."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x6D6A]))
    phases = [0.0, float(rng.uniform(0.8, 2.0))][:poses]
    base = sim.lara8_like_bench(seed=seed)
    ke = tuple(sim.KinematicErrorTerm(t.side, t.order, t.amplitude, float(rng.uniform(0, 2 * np.pi)))
               for t in base.kinematic_error)
    paths, truth = [], None
    for i, ph in enumerate(phases):
        cfg = base.replace(seed=1000 * seed + i, gravity_phase=ph, kinematic_error=ke)
        slog = sim.moving_joint_sweep(cfg, tau_s=tau_s)
        path = folder / f"s{seed}_{i}.csv"
        write_csv(path, slog.frame)
        write_toml(folder / f"s{seed}_{i}.toml", slog.meta)
        paths.append(path)
        truth = slog.meta["truth"]["friction_in_current"]
    return paths, truth


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--poses", type=int, default=2, choices=(1, 2))
    ap.add_argument("--tau-s", default="current", choices=("current", "sensor"))
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in range(args.seeds):
            paths, ftruth = seed_logs(Path(tmp), seed, args.poses, args.tau_s)
            t0 = time.perf_counter()
            res = stiffness_from_logs([read_log(p) for p in paths])
            took = time.perf_counter() - t0
            c = res.model.coefficients
            err = {k: c.get(k, np.nan) / v - 1.0 for k, v in TRUTH.items()}
            err.update({f"sd_{k}": res.model.stddev.get(k, np.nan) / v for k, v in TRUTH.items()})
            line = f"seed {seed:2d} {res.model.name}: " + ", ".join(f"{k} {c.get(k, np.nan):.5g}" for k in TRUTH)
            if res.friction is not None:
                err["coulomb"] = res.friction.coulomb / ftruth["coulomb"][0] - 1.0
                err["viscous"] = res.friction.viscous / ftruth["viscous"] - 1.0
                line += f"; friction Coulomb {res.friction.coulomb:.4g} N m, viscous {res.friction.viscous:.4g} N m s/rad"
            line += (f"; KE peak {res.kinematic_error.peak * 1e6:.3g} urad; hysteresis {res.hysteresis_torque:.3g} N m"
                     f" ({took:.1f} s)")
            print(line, flush=True)
            rows.append(err)
    print(f"\n{args.seeds} seeds, {args.poses} pose(s), tau_s = {args.tau_s}: largest |error| against the truth")
    ok = True
    for k, lim in LIMITS.items():
        v = np.array([r.get(k, np.nan) for r in rows], float)
        if np.all(np.isnan(v)):
            continue
        worst = float(np.nanmax(np.abs(v)))
        ok &= worst <= lim
        print(f"  {k:8s} max {100 * worst:5.2f} %  mean {100 * np.nanmean(v):+5.2f} %  sd {100 * np.nanstd(v):4.2f} %"
              f"  (limit {100 * lim:.0f} %) {'ok' if worst <= lim else 'EXCEEDED'}")
    print("all within the limits" if ok else "SOME LIMIT EXCEEDED")
    print("reported standard deviation against the spread over the seeds (relative to the truth):")
    for k in TRUTH:
        v = np.array([r[k] for r in rows], float)
        sd = np.array([r[f"sd_{k}"] for r in rows], float)
        print(f"  {k:8s} reported {100 * np.nanmean(sd):.3f} %, spread {100 * np.nanstd(v, ddof=1):.3f} %")


if __name__ == "__main__":
    main()
