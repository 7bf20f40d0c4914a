"""Monte Carlo of the fit on non-periodic logs: band-limited noise and chirp on the cobot joint.

Each run simulates the cobot bench of ``sysid simulate noise`` / ``sysid simulate chirp`` (R 101,
2 kHz, linear spring without hysteresis so that K is the truth, motor friction, cogging, current
loop, quantized encoders, torque-sensor noise; the joint running free, open loop) with a new seed,
writes the log, reads it back and fits it as ``sysid fit`` does (the band chosen from the input's
power unless ``--band`` is given). Printed per parameter: bias, reported stddev over the spread,
coverage of the 95 % intervals with its Clopper-Pearson interval and the largest error; PASS
when J_M, J_L and K are within 1 % in every run and their coverage is consistent with 88-99 %.

    .venv/bin/python bench/bench_nonperiodic.py [noise|chirp|all] [--runs 30] [--band FMIN:FMAX]
        [--position-loop HZ] [--hysteresis NM] [--no-friction] [--save FILE.npz]
"""

from __future__ import annotations

import argparse
import math
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np
from scipy import stats

from sysid.errors import ConvergenceError
from sysid.fileio import write_csv, write_toml
from sysid.frf_data import parse_band
from sysid.log_fit import fit_logs
from sysid.logs import read_log
from sysid.random_excitation import ChirpExcitation, NoiseExcitation
from sysid.simulator import Friction, StiffnessCurve, cobot_bench, nonperiodic_run, position_hold_gains, position_hold_table
from sysid.twomass import PARAMETER_NAMES

FS = 2000.0
#: Parameters the issue's targets are for (the damping takes up the friction's equivalent viscous part).
JUDGED = ("J_M", "J_L", "K")


def _log(folder: Path, kind: str, seed: int, position_loop: float, hysteresis: float, friction: bool = True):
    cfg = cobot_bench(fs=FS, seed=seed)
    if not friction:
        cfg = cfg.replace(motor_friction=Friction())
    cfg = cfg.replace(curve=StiffnessCurve.linear(cfg.plant.K, hysteresis=hysteresis, hysteresis_width=2e-5)
                      if hysteresis else None)
    if kind == "noise":
        exc = NoiseExcitation(fs=FS, duration=40.0, cutoff=300.0, order=4, rms=0.3, seed=seed)
    else:
        exc = ChirpExcitation(fs=FS, duration=35.0, fmin=0.5, fmax=300.0, rms=0.3, tail=5.0)
    ctrl = table = None
    if position_loop:
        ctrl, table = position_hold_table(cfg, **position_hold_gains(cfg.plant, position_loop))
    sl = nonperiodic_run(cfg, exc, controller=ctrl, controller_table=table)
    path = folder / f"{kind}_{seed}.csv"
    write_csv(path, sl.frame)
    write_toml(folder / f"{kind}_{seed}.toml", sl.meta)
    return read_log(path), cfg.plant


def study(kind: str, runs: int, band=None, position_loop: float = 0.0, hysteresis: float = 0.0,
          friction: bool = True, save: str | None = None) -> bool:
    folder = Path(tempfile.mkdtemp(prefix="bench_nonperiodic_"))
    names = PARAMETER_NAMES
    est, sds, failures, reported, bands, seeds = [], [], [], Counter(), [], []
    t0 = time.perf_counter()
    truth = None
    for i in range(runs):
        seed = 300 + i
        lg, plant = _log(folder, kind, seed, position_loop, hysteresis, friction)
        truth = np.array([getattr(plant, n) for n in names])
        try:
            r = fit_logs([lg], plant.R, band=band)
        except ConvergenceError as exc:  # counted and listed, never hidden
            failures.append(f"seed {seed}: {exc}")
            print(f"  FAILED {failures[-1]}", flush=True)
            continue
        finally:
            lg.path.unlink()
        seeds.append(seed)
        est.append([getattr(r.params, n) for n in names])
        sds.append([r.stddev[n] for n in names])
        reported[r.uncertainty.kind if r.uncertainty is not None else "noise"] += 1
        bands.append((float(r.frf.f[0]), float(r.frf.f[-1])))
    est, sds = np.array(est), np.array(sds)
    if save:  # the runs themselves, for a closer look (errors per seed, z, bands)
        np.savez(save, names=np.array(names), truth=truth, est=est, sds=sds, seeds=np.array(seeds),
                 bands=np.array(bands), failures=np.array(failures, dtype=str))
    loop = f"position loop {position_loop:g} Hz" if position_loop else "open loop, the joint running free"
    print(f"\n{kind} bench ({loop}, torsion hysteresis {hysteresis:g} N m, motor friction {'on' if friction else 'off'}): {len(est)} of {runs} runs fitted, "
          f"{(time.perf_counter() - t0) / runs:.1f} s per run (simulate, write, read, FRF, fit; 2 shared cores)")
    if not len(est):
        print(f"  {kind}: FAIL (no run converged)")
        return False
    lo_b, hi_b = np.array(bands).min(axis=0)[0], np.array(bands).max(axis=0)[1]
    print(f"  band: {'given ' + f'{band[0]:g}-{band[1]:g} Hz' if band else 'from the input power'}; lines used "
          f"{lo_b:.3g}-{hi_b:.4g} Hz; uncertainty reported: {dict(reported)}")
    spread = est.std(axis=0, ddof=1)
    z = (est - truth) / sds
    cover = np.mean(np.abs(z) < stats.norm.ppf(0.975), axis=0)
    err = 100 * (est / truth - 1)
    print(f"  {'param':<6} {'bias %':>9} {'bias/se':>8} {'max|err| %':>10} {'sd/spread':>10} {'cover95':>8} {'(95 % CI)':>13}")
    ok = not failures
    n = len(est)
    for i, name in enumerate(names):
        k = int(round(cover[i] * n))
        lo = stats.beta.ppf(0.025, k, n - k + 1) if k > 0 else 0.0
        hi = stats.beta.ppf(0.975, k + 1, n - k) if k < n else 1.0
        ratio = np.median(sds[:, i]) / spread[i]
        judged = name in JUDGED
        good = np.max(np.abs(err[:, i])) < 1.0 and hi >= 0.88 and lo <= 0.99
        if judged:
            ok &= good
        se = spread[i] / math.sqrt(n)
        print(f"  {name:<6} {err[:, i].mean():>9.4f} {(est[:, i].mean() - truth[i]) / se:>8.2f} "
              f"{np.max(np.abs(err[:, i])):>10.3f} {ratio:>10.3f} {cover[i]:>8.2f} {f'({lo:.2f}-{hi:.2f})':>13}"
              f"  {('ok' if good else 'FAIL') if judged else '(not judged)'}")
    worst = np.argsort(-np.max(np.abs(err[:, [names.index(n) for n in JUDGED]]), axis=1))[:3]
    print("  largest errors: " + "; ".join(
        f"seed {seeds[w]}: " + ", ".join(f"{n} {err[w, names.index(n)]:+.3f} % (z {z[w, names.index(n)]:+.1f})" for n in JUDGED)
        for w in worst))
    for f in failures:
        print(f"  failed: {f}")
    print(f"  {kind}: {'PASS' if ok else 'FAIL'} (J_M, J_L, K within 1 % in every run; coverage consistent with "
          "0.88-0.99; every run converged)")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("which", nargs="?", default="all", choices=("noise", "chirp", "all"))
    ap.add_argument("--runs", type=int, default=30)
    ap.add_argument("--band", default=None, help="FMIN:FMAX [Hz] (default: from the input's power)")
    ap.add_argument("--position-loop", type=float, default=0.0, help="PD position loop bandwidth [Hz] (0: open loop)")
    ap.add_argument("--hysteresis", type=float, default=0.0, help="torsion hysteresis [N m] (model error)")
    ap.add_argument("--no-friction", action="store_true", help="the motor's Coulomb and Stribeck friction off")
    ap.add_argument("--save", default=None, help="write the runs (estimates, stddevs, seeds, bands) to this .npz "
                    "(with 'all': KIND_ prefixed to the file name)")
    a = ap.parse_args()
    band = parse_band(a.band) if a.band else None
    kinds = ("noise", "chirp") if a.which == "all" else (a.which,)
    def save_as(k):
        if not a.save or len(kinds) == 1:
            return a.save
        p = Path(a.save)
        return str(p.with_name(f"{k}_{p.name}"))

    results = [study(k, a.runs, band, a.position_loop, a.hysteresis, not a.no_friction, save_as(k)) for k in kinds]
    raise SystemExit(0 if all(results) else 1)


if __name__ == "__main__":
    main()
