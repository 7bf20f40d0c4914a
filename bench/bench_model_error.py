"""Uncertainty when the model is not the whole truth (issue 14): coverage with model error.

Studies, each printing its figures and PASS/FAIL against the issue's targets:

1. ``quadratic``: the paper bench with gear damping that grows with the torsion rate
   (``gear_damping_quadratic``, a torque ``c |d dtheta/dt| d dtheta/dt`` the two-mass model does not
   have), 2 realizations of 8 periods: over RUNS logs the 95 % intervals of J_M, J_L and K must cover
   the truth in 88-99 % and every fit must say that its uncertainty includes model error. The
   damping's truth is not defined here (the bench's damping is partly in the torsion, which the
   model has no term for): D_M and D_L are printed, not judged.
2. ``hysteresis``: the independent bench of the issue (``sysid simulate``, R 100, 2 kHz, 240
   log-spaced lines 0.5-400 Hz, white current-loop noise, encoders of 2^17 and 2^19 counts) with
   the cobot's 2 N m torsion hysteresis left in: an effect the model lacks, on a bench built apart.
3. ``adequate``: the independent bench without hysteresis (the issue's bench): the model is
   adequate there and the reported uncertainty must stay the noise's (sd/spread 0.7-1.4).

4. ``bound``: the independent bench with one excitation and new noise in every run: the spread of
   the FRF over the runs is its actual error at each line, against the estimator's own noise
   estimate (per band), and the spread of the fit against the Cramer-Rao bound from each. The
   bound from the actual error covariance is one the spread cannot beat (up to the bias of a
   sample covariance of RUNS - 1 dof, about sqrt(RUNS - 1) / sqrt(RUNS - 4) in stddev).

    .venv/bin/python bench/bench_model_error.py [quadratic|hysteresis|adequate|bound|all] [--runs 50]
"""

from __future__ import annotations

import argparse
import math
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit_mc import _paper_log, _summary  # noqa: E402

from sysid.log_fit import fit_logs  # noqa: E402
from sysid.logs import read_log  # noqa: E402
from sysid.model import PAPER_TABLE1  # noqa: E402

NAMES = ("J_M", "J_L", "D_M", "D_L", "K")
JUDGED = ("J_M", "J_L", "K")
INDEPENDENT = {"J_M": 1.2e-4, "J_L": 2.1, "D_M": 5.0e-4, "D_L": 3.0, "K": 2.4e4}
SYSID = str(Path(sys.executable).parent / "sysid")


def independent_log(folder: Path, seed: int, hysteresis: float = 0.0, excitation_seed: int | None = None) -> Path:
    """The issue's independent bench, built with the command line as a user would."""
    es = seed if excitation_seed is None else excitation_seed
    ms, log = folder / f"ms{es}.csv", folder / f"ind{seed}.csv"
    if not ms.exists():
        subprocess.run([SYSID, "excite", "--fs", "2000", "--period", "2", "--fmin", "0.5", "--fmax", "400", "--lines", "240",
                        "--spacing", "log", "--rms", "0.3", "--seed", str(es), "-o", str(ms), "-q"], check=True)
    subprocess.run([SYSID, "simulate", "multisine", "-o", str(log), "--excitation", str(ms), "--periods", "10",
                    "--transient-periods", "1", "--realizations", "1", "--plant", "cobot", "--curve", "linear",
                    "--set", "R=100", "--set", "motor_coulomb=0", "--set", "motor_static=0", "--set", "ripple_amplitude=0",
                    "--set", "current_bandwidth=0", "--current-noise", "0.01", "--set", "counts_m=131072",
                    "--set", "counts_l=524288", "--tau-s-noise", "0.05", "--set", "tau_s_offset=0.1",
                    "--set", f"hysteresis={hysteresis}", "--fs", "2000", "--delay-samples", "1", "--seed", str(seed), "-q"],
                   check=True)
    return log


def _study(label: str, runs: int, make, truth: dict, judged=JUDGED, expect_model_error: bool = True) -> bool:
    folder = Path(tempfile.mkdtemp(prefix="bench_model_error_"))
    est, sds, noise_sds, kinds, verdicts = [], [], [], [], []
    t = time.perf_counter()
    for seed in range(runs):
        path = make(folder, seed)
        r = fit_logs([read_log(path)], 1.0 if truth is PAPER else 100.0)
        u = r.uncertainty
        est.append([getattr(r.params, n) for n in NAMES])
        sds.append([r.stddev[n] for n in NAMES])
        noise_sds.append([u.stddev_noise[n] for n in NAMES])
        kinds.append(u.kind)
        verdicts.append(u.verdict)
        path.unlink()
    print(f"\n{label}: {(time.perf_counter() - t) / runs:.1f} s per run")
    print(f"  uncertainty reported: model error included in {kinds.count('model-error')} of {runs} fits, noise only in "
          f"{kinds.count('noise')}; first verdict: {verdicts[0]}")
    est, sds, noise_sds = np.array(est), np.array(sds), np.array(noise_sds)
    tr = np.array([truth[n] for n in NAMES])
    z_noise = (est - tr) / noise_sds
    print("  coverage with the fit's own (noise / line-by-line) stddevs: "
          + ", ".join(f"{n} {np.mean(np.abs(z_noise[:, i]) < 1.96):.2f}" for i, n in enumerate(NAMES)))
    idx = [NAMES.index(n) for n in judged]
    ok = _summary(label + " (judged: " + ", ".join(judged) + ")", est[:, idx], sds[:, idx], tr[idx], None,
                  judged, bound_label="-", judge_ratio=not expect_model_error)
    others = [i for i in range(len(NAMES)) if i not in idx]
    if others:
        z = (est - tr) / sds
        print("  not judged (truth not defined for the model): "
              + ", ".join(f"{NAMES[i]} bias {100 * (est[:, i].mean() / tr[i] - 1):+.2f} %, cover {np.mean(np.abs(z[:, i]) < 1.96):.2f}"
                          for i in others))
    if expect_model_error:
        said = kinds.count("model-error") == runs
        print(f"  every fit says its uncertainty includes model error: {'yes' if said else 'NO'}")
        ok &= said
    return ok


PAPER = {n: getattr(PAPER_TABLE1, n) for n in NAMES}


def bound(runs: int) -> bool:
    """Spread of the fit against the bound from the estimator's noise estimate and from the FRF's
    actual error over runs of one excitation (see the module notes)."""
    from sysid.likelihood import cramer_rao
    from sysid.model import TwoMassParams
    from sysid.twomass import FIT_NAMES

    folder = Path(tempfile.mkdtemp(prefix="bench_bound_"))
    G, own, est = [], [], []
    for seed in range(runs):
        path = independent_log(folder, seed, excitation_seed=1)
        r = fit_logs([read_log(path)], 100.0, model_error=False)
        G.append(r.frf.G)
        own.append(r.frf.cov)
        est.append([getattr(r.params, n) for n in FIT_NAMES])
        path.unlink()
    G, est = np.array(G), np.array(est)
    D = G - G.mean(axis=0)
    actual = np.einsum("rki,rkj->kij", D, D.conj()) / (runs - 1)
    own = np.mean(own, axis=0)
    f, outs = r.frf.f, r.frf.outputs
    ratio = np.real(np.einsum("kii->ki", own)) / np.real(np.einsum("kii->ki", actual))
    print(f"\nindependent bench, one excitation, {runs} noise realizations: the FRF estimator's noise variance "
          "over the actual spread of G (median per band)")
    for lo, hi in ((0, 2), (2, 10), (10, 40), (40, 100), (100, 400)):
        m = (f >= lo) & (f < hi)
        print(f"  {lo:>3}-{hi:<3} Hz ({m.sum():>3} lines): " + ", ".join(f"{o} {v:.2f}" for o, v in zip(outs, np.median(ratio[m], axis=0))))
    p = TwoMassParams(**INDEPENDENT, R=100.0, delay=float(est[:, -1].mean()))
    spread = est.std(axis=0, ddof=1)
    ok = True
    for label, C in (("the estimator's own noise covariance", own), ("the actual error covariance", actual)):
        crb = np.sqrt(np.diag(cramer_rao(p, f, C, outs, fs=r.fs)))
        print(f"  spread / CRB from {label}: " + ", ".join(f"{n} {v:.2f}" for n, v in zip(FIT_NAMES, spread / crb)))
        if label.startswith("the actual"):
            # a bound: the spread cannot beat it beyond the sample covariance's own error
            slack = math.sqrt((runs - 4) / (runs - 1)) * (1 - 3 / math.sqrt(2 * runs))
            ok = bool(np.all(spread / crb >= slack))
            print(f"  the spread does not beat the bound from the actual error (>= {slack:.2f}): {'PASS' if ok else 'FAIL'}")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="all", choices=("quadratic", "hysteresis", "adequate", "bound", "all"))
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--c2", type=float, default=1e-4, help="quadratic gear damping [N m s^2/rad^2]")
    args = ap.parse_args()
    results = []
    if args.study in ("quadratic", "all"):
        results.append(_study(f"paper bench with quadratic gear damping c = {args.c2:g} N m s^2/rad^2", args.runs,
                              lambda d, s: _paper_log(d, s + 100, gear_damping_quadratic=args.c2).path, PAPER))
    if args.study in ("hysteresis", "all"):
        results.append(_study("independent bench with 2 N m torsion hysteresis", args.runs,
                              lambda d, s: independent_log(d, s, hysteresis=2.0), INDEPENDENT))
    if args.study in ("adequate", "all"):
        results.append(_study("independent bench (adequate model)", args.runs, independent_log, INDEPENDENT,
                              judged=NAMES, expect_model_error=False))
    if args.study in ("bound", "all"):
        results.append(bound(min(args.runs, 30)))
    sys.exit(0 if all(results) else 1)


if __name__ == "__main__":
    main()
