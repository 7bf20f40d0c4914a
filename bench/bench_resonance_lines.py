"""Where D_M's uncertainty goes wrong on the quiet paper bench: the resonance's lines (issue 14).

The paper bench without friction and cogging (current-loop noise, sensor noise, quantized
encoders; resonance 40 Hz, 1 Hz wide), a new excitation and new noise in every run, each log read
as a user's is (its sidecar declares one transient period). Each run's FRF is compared with the
same excitation simulated noise free (five transient periods dropped), which gives its actual
error at every line. The runs' FRFs are then fitted (the two-mass model with the lag) three ways:

- ``own``: with their own covariance (what ``sysid fit`` does);
- ``actual``: with the actual error covariance of each line over the runs (about the truth), at
  every line: the best per-line covariance there can be;
- ``shuffled``: the truth plus the actual errors, each line's error taken from another run (so the
  errors keep their per-line distribution but lose their correlation between lines), with the
  actual covariance.

Printed per parameter: the reported stddev over the spread of the estimates (median; 1 when
calibrated) and the coverage of the 95 % intervals, and the correlation of theta_M's errors
between the lines at 36-44 Hz. When ``actual`` is off and ``shuffled`` is not, what is missing is
the errors' correlation between neighbouring lines, which no per-line covariance can carry.

    .venv/bin/python bench/bench_resonance_lines.py [--runs 40] [--transient N]

``--transient N`` drops N periods instead of the sidecar's count; ``--no-quantization`` and
``--current-noise X`` change the bench (diagnoses).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from sysid.excitation import design_multisine
from sysid.frf_fit import fit_two_mass
from sysid.log_frf import frf_from_log
from sysid.logs import Log
from sysid.model import PAPER_TABLE1
from sysid.periodic import frf_periodic
from sysid.simulator import Friction, multisine_run, paper_bench

FS = 10000.0
OUTPUTS = ("theta_m", "theta_l", "tau_s")
NAMES = ("J_M", "J_L", "D_M", "D_L", "K")
QUIET = dict(motor_friction=Friction(), load_friction=Friction(), ripple_amplitude=0.0, current_bandwidth=1500.0,
             delay_samples=1)


def _log(run) -> Log:
    frame = run.frame
    dt = float(np.median(np.diff(frame["t"].to_numpy())))
    return Log(path=Path("run.csv"), data=frame, sources={}, meta=run.meta, meta_path=None, dt=dt, jitter=0.0,
               jitter_std=0.0, sha256="")


def runs(n: int, transient: int | None, quantized: bool = True, current_noise: float | None = None):
    """Per seed the FRF of the noisy log and the noise-free FRF of the same excitation."""
    out = []
    for seed in range(300, 300 + n):
        ms = design_multisine(FS, int(FS), 1.0, 300.0, spacing="log", n_lines=150, rms=0.5, seed=seed)
        changes = {} if quantized else {"counts_m": 0, "counts_l": 0}
        if current_noise is not None:
            changes["current_noise"] = current_noise
        noisy = multisine_run(paper_bench(fs=FS, seed=seed, **QUIET, **changes), ms, periods=8, transient_periods=1,
                              realizations=2)
        fr = frf_from_log(_log(noisy), outputs=OUTPUTS, transient_periods=transient)
        clean = multisine_run(paper_bench(fs=FS, seed=seed, current_noise=0.0, tau_s_noise=0.0, counts_m=0, counts_l=0,
                                          **QUIET), ms, periods=8, transient_periods=1, realizations=2)
        y = np.column_stack([clean.frame[c].to_numpy() for c in OUTPUTS])
        truth = frf_periodic(clean.frame["tau_m"].to_numpy(), y, fs=FS, samples_per_period=int(FS), lines=ms.lines,
                             transient_periods=5, outputs=OUTPUTS, start_samples=[0, 8 * int(FS)])
        out.append((fr, truth))
    return out


def _calibration(label, frfs):
    truth = np.array([getattr(PAPER_TABLE1, n) for n in NAMES])
    res = [fit_two_mass(fr, 1.0, estimate_lag=True) for fr in frfs]
    est = np.array([[getattr(r.params, n) for n in NAMES] for r in res])
    sd = np.array([[r.stddev[n] for n in NAMES] for r in res])
    ratio = np.median(sd, axis=0) / est.std(axis=0, ddof=1)
    cover = np.mean(np.abs(est - truth) / sd < 1.96, axis=0)
    print(f"  {label:9s} " + "  ".join(f"{n} {r:.2f} / {c:.2f}" for n, r, c in zip(NAMES, ratio, cover)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=40)
    ap.add_argument("--transient", type=int, default=None)
    ap.add_argument("--no-quantization", action="store_true", help="encoders not quantized (a diagnosis)")
    ap.add_argument("--current-noise", type=float, default=None, help="the bench's current-loop noise (a diagnosis)")
    args = ap.parse_args()
    t0 = time.perf_counter()
    pairs = runs(args.runs, args.transient, not args.no_quantization, args.current_noise)
    frs = [fr for fr, _ in pairs]
    E = np.array([fr.G - tr.G for fr, tr in pairs])  # (runs, lines, outputs)
    A = np.einsum("rki,rkl->kil", E, E.conj()) / len(E)
    rng = np.random.default_rng(0)
    R, K = E.shape[:2]
    Es = E[np.array([rng.permutation(R) for _ in range(K)]).T, np.arange(K)[None, :]]
    print(f"quiet paper bench, {args.runs} runs ({time.perf_counter() - t0:.0f} s to simulate and estimate); "
          f"periods dropped {sorted({d for fr in frs for d in fr.meta['periods_dropped']})}")
    print("  per parameter: reported stddev / spread (median) / coverage of the 95 % intervals")
    _calibration("own", frs)
    _calibration("actual", [replace(fr, cov=A) for fr in frs])
    _calibration("shuffled", [replace(fr, G=tr.G + e, cov=A) for (fr, tr), e in zip(pairs, Es)])
    f = frs[0].f
    k = np.flatnonzero((f >= 36) & (f <= 44))
    e = E[:, k, 0]
    c = (e.conj().T @ e) / R
    d = np.sqrt(np.real(np.diag(c)))
    corr = np.real(c / np.outer(d, d))
    off = corr[~np.eye(len(k), dtype=bool)]
    print(f"  theta_M's errors between the lines at 36-44 Hz: correlation (real part) {off.min():+.2f} .. {off.max():+.2f}, "
          f"rms {np.sqrt(np.mean(off**2)):.2f} (sampling error of one {1 / np.sqrt(R):.2f})")


if __name__ == "__main__":
    main()
