"""Uncertainty when the model is not the whole truth (issue 14): coverage with model error.

Studies, each printing its figures and PASS/FAIL against the issue's targets:

1. ``quadratic``: the paper bench with gear damping that grows with the torsion rate
   (``gear_damping_quadratic``, a torque ``c |d dtheta/dt| d dtheta/dt`` the two-mass model does not
   have), 2 realizations of 8 periods: over RUNS logs the 95 % intervals of J_M, J_L and K must cover
   the truth in 88-99 %, the median reported stddev must be 0.7-1.4 times the rms error about the
   truth (the spread is not the error when a bias is the same in every log), and every fit must
   say that its uncertainty includes model error. A damping leaves the undamped modes and the
   rigid-body inertia alone, so J_M, J_L and K are the plant's; the damping's truth is not
   defined (the bench's damping is partly in the torsion, amplitude dependent, which the model
   has no term for): D_M and D_L are printed, not judged.
1b. ``payload``: the paper bench with a payload (``--payload`` share of J_L) behind a spring,
   resonating at ``--payload-hz`` inside the band: a second resonance. The truth is the
   rigid-payload limit (the FRF's low-frequency limit: the payload adds its inertia to the
   load's; the first modes of the three-mass chain give the same J_M, J_L + J_P and K to 2e-4).
   J_M and K are judged; J_L is not: the two-mass J_L is the load's effective inertia
   ``J_L + J_P / (1 - (f / f_P)^2)``, which varies over the band, and no value of it is the
   bench's.
2. ``hysteresis``: the independent bench of the issue (``sysid simulate``, R 100, 2 kHz, 240
   log-spaced lines 0.5-400 Hz, white current-loop noise, encoders of 2^17 and 2^19 counts) with
   the cobot's 2 N m torsion hysteresis left in: an effect the model lacks, on a bench built apart.
3. ``adequate``: the independent bench without hysteresis (the issue's bench): the model is
   adequate there and the reported uncertainty must stay the noise's (sd/spread 0.7-1.4).

4. ``bound``: the independent bench with one excitation and new noise in every run: the spread of
   the FRF over the runs is its actual error at each line, against the estimator's own noise
   estimate (per band: the variances, and the shape across outputs as generalized eigenvalues),
   and the spread of the fit against the Cramer-Rao bound from each. Both must be bounds the
   spread cannot beat up to its sampling error. The bound from the actual error covariance
   (``sysid.likelihood.error_cramer_rao``, shared with ``bench_fit_mc.py bench``) is corrected for
   the bias of a sample covariance's inverse: with RUNS - 1 dof and ny outputs the information is
   too large by (RUNS - 1) / (RUNS - 1 - ny) on average. The estimator's own covariance is not a
   bound: its shape across the outputs is wrong where the current-loop noise dominates (too large
   in the directions only the sensors' noise is in), so the fit can beat it.

``--cache DIR`` keeps each run's fit before the model-error step (a pickle per run) and reuses it,
so that a change of the model-error step is measured on the same logs in seconds.

    .venv/bin/python bench/bench_model_error.py [quadratic|payload|hysteresis|adequate|bound|all] [--runs 50]
        [--cache DIR]
"""

from __future__ import annotations

import argparse
import math
import pickle
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from bench_fit_mc import _paper_log, _summary, bound_floor  # noqa: E402

from sysid.frf_fit import with_model_error  # noqa: E402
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


def _fit(make, folder: Path, seed: int, R: float, cache: Path | None):
    """The fit of run ``seed`` without the model-error step (from ``cache`` when stored there), and
    with it: the same as ``fit_logs(...)`` with its default ``model_error=True``."""
    stored = cache / f"{seed}.pkl" if cache is not None else None
    if stored is not None and stored.exists():
        r = pickle.loads(stored.read_bytes())
    else:
        path = make(folder, seed)
        r = fit_logs([read_log(path)], R, model_error=False)
        path.unlink()
        if stored is not None:
            stored.parent.mkdir(parents=True, exist_ok=True)
            stored.write_bytes(pickle.dumps(r))
    return with_model_error(r)


def _study(label: str, runs: int, make, truth: dict, judged=JUDGED, expect_model_error: bool = True,
           R: float = 100.0, cache: Path | None = None) -> bool:
    folder = Path(tempfile.mkdtemp(prefix="bench_model_error_"))
    est, sds, noise_sds, kinds, verdicts, parts = [], [], [], [], [], []
    t = time.perf_counter()
    for seed in range(runs):
        r = _fit(make, folder, seed, R, cache)
        u = r.uncertainty
        est.append([getattr(r.params, n) for n in NAMES])
        sds.append([r.stddev[n] for n in NAMES])
        noise_sds.append([u.stddev_noise[n] for n in NAMES])
        kinds.append(u.kind)
        verdicts.append(u.verdict)
        parts.append([[u.stddev_random.get(n, math.nan), u.band_sd.get(n, math.nan)] for n in NAMES])
    print(f"\n{label}: {(time.perf_counter() - t) / runs:.1f} s per run")
    print(f"  uncertainty reported: model error included in {kinds.count('model-error')} of {runs} fits, noise only in "
          f"{kinds.count('noise')}; first verdict: {verdicts[0]}")
    est, sds, noise_sds = np.array(est), np.array(sds), np.array(noise_sds)
    tr = np.array([truth[n] for n in NAMES])
    z_noise = (est - tr) / noise_sds
    print("  coverage with the fit's own (noise / line-by-line) stddevs: "
          + ", ".join(f"{n} {np.mean(np.abs(z_noise[:, i]) < 1.96):.2f}" for i, n in enumerate(NAMES)))
    rms = np.sqrt(np.mean((est - tr) ** 2, axis=0))
    parts = np.array(parts)
    print("  median reported stddev / rms error: " + ", ".join(
        f"{n} {np.median(sds[:, i]) / rms[i]:.2f}" for i, n in enumerate(NAMES)))
    if kinds.count("model-error"):
        print("  median parts / rms error (random part, band check): " + ", ".join(
            f"{n} {np.nanmedian(parts[:, i, 0]) / rms[i]:.2f}, {np.nanmedian(parts[:, i, 1]) / rms[i]:.2f}"
            for i, n in enumerate(NAMES)))
    idx = [NAMES.index(n) for n in judged]
    ok = _summary(label + " (judged: " + ", ".join(judged) + ")", est[:, idx], sds[:, idx], tr[idx], None,
                  judged, bound_label="-", judge_ratio=not expect_model_error)
    if expect_model_error:
        # with a bias the same in every log the spread is not the error: the reported stddev is
        # judged against the rms error about the truth (0.7-1.4, as sd/spread on adequate benches)
        good = [0.7 <= np.median(sds[:, i]) / rms[i] <= 1.4 for i in idx]
        print("  reported stddev / rms error (0.7-1.4): " + ", ".join(
            f"{NAMES[i]} {np.median(sds[:, i]) / rms[i]:.2f} {'ok' if g else 'FAIL'}" for i, g in zip(idx, good)))
        ok &= all(good)
    others = [i for i in range(len(NAMES)) if i not in idx]
    if others:
        z = (est - tr) / sds
        print("  not judged: "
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
    from sysid.likelihood import cramer_rao, error_cramer_rao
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
    own = np.mean(own, axis=0)
    f, outs = r.frf.f, r.frf.outputs
    p = TwoMassParams(**INDEPENDENT, R=100.0, delay=float(est[:, -1].mean()))
    # one excitation: the FRFs' spread over the runs is their actual error
    crb_actual, actual = error_cramer_rao(p, f, G, outs, fs=r.fs)
    ratio = np.real(np.einsum("kii->ki", own)) / np.real(np.einsum("kii->ki", actual))
    print(f"\nindependent bench, one excitation, {runs} noise realizations: the FRF estimator's noise variance "
          "over the actual spread of G (median per band)")
    # the covariance across outputs: generalized eigenvalues of (own, actual) per line, smallest to
    # largest; all about 1 when the estimator's covariance has the actual one's shape (with RUNS - 1
    # dof of the actual one they scatter by about 1 +- 2 sqrt(ny / (RUNS - 1)))
    geig = np.array([np.sort(np.real(np.linalg.eigvals(np.linalg.solve(actual[k], own[k])))) for k in range(len(f))])
    bands_ok = True
    for lo, hi in ((0, 2), (2, 10), (10, 40), (40, 100), (100, 400)):
        m = (f >= lo) & (f < hi)
        med = np.median(ratio[m], axis=0)
        bands_ok &= bool(np.all((med > 0.8) & (med < 1.25)))
        print(f"  {lo:>3}-{hi:<3} Hz ({m.sum():>3} lines): " + ", ".join(f"{o} {v:.2f}" for o, v in zip(outs, med))
              + "; across outputs (generalized eigenvalues, median) " + " ".join(f"{v:.2f}" for v in np.median(geig[m], axis=0)))
    print(f"  the noise variance matches the scatter in every band (median 0.8-1.25): {'PASS' if bands_ok else 'FAIL'}")
    spread = est.std(axis=0, ddof=1)
    ok = bands_ok
    # the bound from the actual covariance is corrected for the bias of a sample covariance's inverse
    # (sysid.likelihood.error_cramer_rao)
    for label, bound_cov in (("the estimator's own noise covariance", cramer_rao(p, f, own, outs, fs=r.fs)),
                             ("the actual error covariance", crb_actual)):
        crb = np.sqrt(np.diag(bound_cov))
        print(f"  spread / CRB from {label}: " + ", ".join(f"{n} {v:.2f}" for n, v in zip(FIT_NAMES, spread / crb)))
        # a bound: the spread cannot beat it beyond its own sampling error
        slack = bound_floor(runs)
        good = bool(np.all(spread / crb >= slack))
        ok &= good
        print(f"  the spread does not beat the bound from {label} (>= {slack:.2f}): {'PASS' if good else 'FAIL'}")
    return ok


def payload_bench(share: float, f_p: float, zeta: float = 0.02) -> dict:
    """Payload settings: an inertia ``share * J_L`` on the paper bench's load, its own resonance
    (load held) at ``f_p`` [Hz] with damping ratio ``zeta``."""
    J_P = share * PAPER_TABLE1.J_L
    K_P = (2 * math.pi * f_p) ** 2 * J_P
    return {"payload_inertia": J_P, "payload_stiffness": K_P, "payload_damping": 2 * zeta * math.sqrt(K_P * J_P)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="all",
                    choices=("quadratic", "payload", "hysteresis", "adequate", "bound", "all"))
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--c2", type=float, default=1e-4, help="quadratic gear damping [N m s^2/rad^2]")
    ap.add_argument("--payload", type=float, default=0.01, help="payload inertia as a share of J_L")
    ap.add_argument("--payload-hz", type=float, default=150.0, help="payload resonance (load held) [Hz]")
    ap.add_argument("--cache", type=Path, default=None,
                    help="keep each run's fit (before the model-error step) in this folder and reuse it")
    args = ap.parse_args()

    def cache(name):
        return args.cache / name if args.cache is not None else None

    results = []
    if args.study in ("quadratic", "all"):
        results.append(_study(f"paper bench with quadratic gear damping c = {args.c2:g} N m s^2/rad^2", args.runs,
                              lambda d, s: _paper_log(d, s + 100, gear_damping_quadratic=args.c2).path, PAPER, R=1.0,
                              cache=cache(f"quadratic_{args.c2:g}")))
    if args.study in ("payload", "all"):
        pb = payload_bench(args.payload, args.payload_hz)
        # the truth of the two-mass model: the bench's parameters in the limit of a rigid payload
        # (the FRF's low-frequency limit), where the payload adds its inertia to the load's
        # (J_M and K; the first modes of the three-mass chain give the same J_M, J_L + J_P and K to
        # 2e-4). J_L is not judged: the two-mass J_L is the load's effective inertia
        # J_L + J_P / (1 - (f / f_P)^2), which varies over the band from J_L + J_P towards J_L,
        # and no value of it is the bench's
        truth = {**PAPER, "J_L": PAPER["J_L"] + pb["payload_inertia"]}
        results.append(_study(f"paper bench with a payload of {100 * args.payload:g} % of J_L resonating at "
                              f"{args.payload_hz:g} Hz", args.runs, lambda d, s: _paper_log(d, s + 100, **pb).path, truth,
                              judged=("J_M", "K"), R=1.0, cache=cache(f"payload_{args.payload:g}_{args.payload_hz:g}")))
    if args.study in ("hysteresis", "all"):
        results.append(_study("independent bench with 2 N m torsion hysteresis", args.runs,
                              lambda d, s: independent_log(d, s, hysteresis=2.0), INDEPENDENT, cache=cache("hysteresis")))
    if args.study in ("adequate", "all"):
        results.append(_study("independent bench (adequate model)", args.runs, independent_log, INDEPENDENT,
                              judged=NAMES, expect_model_error=False, cache=cache("adequate")))
    if args.study in ("bound", "all"):
        results.append(bound(min(args.runs, 30)))
    sys.exit(0 if all(results) else 1)


if __name__ == "__main__":
    main()
