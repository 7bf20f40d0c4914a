"""Monte Carlo calibration, efficiency and robustness of the grey-box fit (issue 3).

Three studies, each printing its figures and PASS/FAIL against the issue's targets:

1. ``synthetic``: 50 noise realizations of FRF data of the model with a known, correlated
   (common torque-like + independent sensor) noise covariance, estimated from M periods
   (sample covariance, SML). Per parameter: reported stddev / spread of the estimates
   (target 0.7-1.4), coverage of the 95 % intervals (88-99 %), spread / Cramer-Rao bound from the
   true noise covariance (<= 1.3; SML itself loses sqrt(b)/a, printed).
2. ``bench``: the same on 50 bench-simulator logs (``--plant paper``: noise, quantization, delay,
   current loop, friction, cogging; ``--plant cobot``: the R = 100 joint at 2 kHz; new seed each)
   through the full pipeline (FRF, friction regression, fit with the friction torques, the
   Stribeck trial and the cogging scan; ``--cogging N`` gives an order). Two Cramer-Rao bounds of
   the fit's model (sampled two-mass model, lag, ground stiffness, the torques through their
   measured FRFs, all free), at the truth, averaged over the runs (variances):
   ``spread/CRB`` (judged: the spread must not beat it beyond its sampling error, nor exceed 1.3
   times it) is from the FRF's actual error over the runs, each run's FRF less the model's
   prediction at the truth (the torques at their mean fitted coefficients), through
   ``sysid.likelihood.error_cramer_rao`` (the bound study of ``bench_model_error.py`` uses the
   same); ``spread/CRBest`` (printed, not judged) is from each run's own noise covariance as the
   FRF estimator reports it. The latter is not a bound of the estimator that ran: the estimator's
   variances are right, but its covariance's shape across the outputs is not (too large in the
   directions only the sensors' noise is in, where the current-loop noise dominates), and the fit,
   whose stddevs are residual-based, can beat a bound from it (the cobot bench does).
3. ``grid``: robustness; delay 0-3 samples x fs 1-20 kHz x line SNR 20-60 dB (synthetic, both
   plants, random seeds) plus the bench simulator at every fs and delay: the fit must converge from
   its automatic start; failures are counted and listed, never hidden.

   ``--stamps jitter`` stamps the bench logs with +-15 % uniform step jitter (the simulator's
   ``jitter = 0.15``), ``--stamps logger`` with a robot logger's stamps (late-early pairs, heavy-tailed
   jitter, 2 % of the slots dropped): the sample clock is reconstructed from the stamps and the
   targets are those of clean logs. ``--period median`` takes the period as the median step, as the
   reader did before the clock was reconstructed (the issue's "before" figure).
    .venv/bin/python bench/bench_fit_mc.py [synthetic|bench|grid|all] [--runs 50] [--plant paper|cobot]
        [--cogging N] [--variant default|nofric|noripple|noripple-nofric] [--stamps clean|jitter|logger]
        [--period clock|median] [--fs HZ]
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy import stats

from sysid.errors import ConvergenceError
from sysid.frf_fit import fit_two_mass, synthetic_frf
from sysid.likelihood import cramer_rao, error_cramer_rao, model_prediction, sml_factors
from sysid.log_fit import fit_logs
from sysid.model import PAPER_TABLE1, TwoMassParams
from sysid.twomass import FIT_NAMES

COBOT = TwoMassParams(J_M=1.0e-4, J_L=1.0, D_M=3e-4, D_L=1.5, K=1.0e4, R=100.0)


def bound_floor(runs: int) -> float:
    """How far a spread over ``runs`` runs may fall below a bound by its sampling error alone:
    1 less 3 of its relative stddevs ``1 / sqrt(2 (runs - 1))``."""
    return 1.0 - 3.0 / math.sqrt(2.0 * (runs - 1))


def _summary(label: str, est: np.ndarray, sds: np.ndarray, truth: np.ndarray, crb: np.ndarray, names, eff=None,
             bound_label: str = "spread/CRB", judge_ratio: bool = True, shown=None) -> bool:
    """Per parameter bias, sd/spread, coverage and spread / ``crb`` (judged), with PASS/FAIL;
    ``shown`` ``(label, ratios)``: a further column, printed and not judged."""
    runs = len(est)
    spread = est.std(axis=0, ddof=1)
    ratio = np.median(sds, axis=0) / spread
    z = (est - truth) / sds
    cover = np.mean(np.abs(z) < stats.norm.ppf(0.975), axis=0)
    eff_crb = spread / crb if crb is not None else np.zeros_like(spread)  # None: no bound to compare with
    bias = (est.mean(axis=0) - truth) / truth
    # a bound the spread cannot beat: spread / CRB below 1 only by the spread's sampling error
    floor = bound_floor(runs)
    print(f"\n{label}: {runs} runs")
    print(f"  {'param':<6} {'bias %':>9} {'bias/se':>8} {'sd/spread':>10} {'cover95':>8} {'(95 % CI)':>13} {bound_label:>11}"
          + (f" {shown[0]:>11}" if shown is not None else ""))
    ok = True
    for i, n in enumerate(names):
        se = spread[i] / math.sqrt(runs)
        # coverage counts are binomial: with 50 runs 50/50 is likely even at a 96 % rate; the check is
        # whether the Clopper-Pearson interval of the rate meets the target range 0.88-0.99
        k = int(round(cover[i] * runs))
        lo = stats.beta.ppf(0.025, k, runs - k + 1) if k > 0 else 0.0
        hi = stats.beta.ppf(0.975, k + 1, runs - k) if k < runs else 1.0
        good = ((0.7 <= ratio[i] <= 1.4 or not judge_ratio) and hi >= 0.88 and lo <= 0.99
                and (crb is None or floor <= eff_crb[i] <= 1.3))
        ok &= good
        print(f"  {n:<6} {100 * bias[i]:>9.4f} {(est.mean(axis=0)[i] - truth[i]) / se:>8.2f} {ratio[i]:>10.3f} "
              f"{cover[i]:>8.2f} {f'({lo:.2f}-{hi:.2f})':>13} {eff_crb[i]:>11.3f}"
              + (f" {shown[1][i]:>11.3f}" if shown is not None else "") + f"  {'ok' if good else 'FAIL'}")
    if eff is not None:
        print(f"  (SML with this dof loses sqrt(b)/a = {eff:.3f} in stddev against the known-noise CRB)")
    rules = ("sd/spread 0.7-1.4, " if judge_ratio else "") + "coverage rate consistent with 0.88-0.99" + (
        f", spread/CRB {floor:.2f}-1.3 (the bound not beaten beyond the spread's sampling error)" if crb is not None else "")
    print(f"  {label}: {'PASS' if ok else 'FAIL'} ({rules})")
    return ok


def synthetic(runs: int, seed: int = 1) -> bool:
    ok = True
    for name, p, f, outs, M in (
        ("paper, theta_m+theta_l, M=10", PAPER_TABLE1.replace(delay=1.5e-4), np.arange(1.0, 300.0, 1.0), ("theta_m", "theta_l"), 10),
        ("cobot, 3 outputs, M=16", COBOT.replace(delay=9e-4), np.arange(1.0, 150.0, 1.0), ("theta_m", "theta_l", "tau_s"), 16),
    ):
        rng = np.random.default_rng(seed)
        est, sds = [], []
        t = time.perf_counter()
        for _ in range(runs):
            data, C = synthetic_frf(p, f, outs, snr_db=30, periods=M, rng=rng)
            r = fit_two_mass(data, p.R)
            est.append([getattr(r.params, n) for n in FIT_NAMES])
            sds.append([r.stddev[n] for n in FIT_NAMES])
        dt = (time.perf_counter() - t) / runs
        crb = np.sqrt(np.diag(cramer_rao(p, f, C, outs)))
        a, b = sml_factors(M - 1, len(outs))
        truth = np.array([getattr(p, n) for n in FIT_NAMES])
        ok &= _summary(f"synthetic {name} ({dt * 1e3:.0f} ms/fit)", np.array(est), np.array(sds), truth, crb, FIT_NAMES,
                       eff=math.sqrt(b) / a)
    return ok


def _undeclare_fs(meta: dict) -> None:
    """A sidecar without the sample rate, as a real logger's: the period comes from the stamps."""
    for table in ("experiment", "excitation"):
        meta.get(table, {}).pop("fs", None)


def _paper_log(folder: Path, seed: int, rms: float = 0.5, fs: float = 10000.0, delay_samples: int = 1, period_s: float = 1.0,
               declare_fs: bool = True, **bench_changes):
    from sysid.excitation import design_multisine
    from sysid.fileio import write_csv, write_toml
    from sysid.logs import read_log
    from sysid.simulator import multisine_run, paper_bench

    n = int(round(period_s * fs))
    fmax = min(300.0, fs / 8)
    n_lines = min(150, int(fmax * period_s) - 1)
    ms = design_multisine(fs, n, 1.0 / period_s, fmax, spacing="log", n_lines=n_lines, rms=rms, seed=seed)
    kw = {"current_bandwidth": min(1500.0, fs / 4), **bench_changes}
    cfg = paper_bench(fs=fs, seed=seed, delay_samples=delay_samples, **kw)
    sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=2)
    if not declare_fs:
        _undeclare_fs(sl.meta)
    path = folder / f"paper_{seed}.csv"
    write_csv(path, sl.frame)
    write_toml(folder / f"paper_{seed}.toml", sl.meta)
    return read_log(path)


def _cobot_log(folder: Path, seed: int, rms: float = 0.3, declare_fs: bool = True, **bench_changes):
    """The R = 100 cobot joint at 2 kHz (linear spring: the small-signal K is then the truth)."""
    from sysid.excitation import design_multisine
    from sysid.fileio import write_csv, write_toml
    from sysid.logs import read_log
    from sysid.simulator import cobot_bench, multisine_run

    ms = design_multisine(2000.0, 2000, 1.0, 150.0, spacing="log", n_lines=120, rms=rms, seed=seed)
    cfg = cobot_bench(fs=2000.0, seed=seed, plant=COBOT, curve=None, **bench_changes)
    # the resonance decays with 2 J_L / D_L = 1.3 s and the drift velocity under friction settles
    # over 3-4 periods of 1 s: 4 transient periods, 8 steady ones (with 1 of 8 declared, the
    # estimator drops 3-4 itself, and what remains of the resonance's transient left J_L and K
    # covering 84 %)
    sl = multisine_run(cfg, ms, periods=12, transient_periods=4, realizations=2)
    if not declare_fs:
        _undeclare_fs(sl.meta)
    path = folder / f"cobot_{seed}.csv"
    write_csv(path, sl.frame)
    write_toml(folder / f"cobot_{seed}.toml", sl.meta)
    return read_log(path)


#: Stamp models of the bench study: simulator settings.
STAMPS = {
    "clean": {},
    "jitter": {"jitter": 0.15},
    "logger": {"stamps": "logger", "drop_rate": 0.02, "late_rate": 0.007},
}


def _median_step_period(lg):
    """The log as the reader saw it before the clock was reconstructed: period = median step."""
    from dataclasses import replace

    return replace(lg, dt=float(np.median(np.diff(lg.stamps))))


def bench(runs: int, lag: bool = True, variant: str = "default", plant: str = "paper", cogging=(),
          stamps: str = "clean", period: str = "clock", fs: float | None = None) -> bool:
    """Full pipeline on bench-simulator logs. Diagnostic variants switch bench effects off:
    "nofric" the friction, "noripple" the cogging ripple (a position-dependent torque that acts
    as a spring to ground on the motor, outside the two-mass model), "noripple-nofric" both
    (what is left is noise, quantization, ZOH, delay and current loop). ``stamps`` and ``period``
    (see the module docstring) set the time stamps and how the period is read; ``fs`` the paper
    bench's rate [Hz]."""
    from sysid.simulator import Friction, cobot_bench

    # with stamps to reconstruct, the sidecar does not declare the rate: the period comes from the stamps
    changes = dict(STAMPS[stamps], declare_fs=stamps == "clean" and period == "clock")
    if fs is not None:
        if plant != "paper":
            raise SystemExit("--fs applies to the paper bench")
        changes["fs"] = fs
    if "nofric" in variant:
        changes.update(motor_friction=Friction(), load_friction=Friction())
    if "noripple" in variant:
        changes.update(ripple_amplitude=0.0)
    folder = Path(tempfile.mkdtemp(prefix="bench_fit_mc_"))
    est, sds, covs, lags, grounds, fric, found, stribeck, frfs = [], [], [], [], [], [], [], [], []
    t = time.perf_counter()
    truth_p, make = (PAPER_TABLE1, _paper_log) if plant == "paper" else (COBOT, _cobot_log)
    dropped, doubles, period_err, failures, kinds = [], [], [], [], []
    for seed in range(runs):
        lg = make(folder, seed + 100, **changes)
        true_fs = float(lg.meta["truth"]["fs"])
        if period == "median":
            lg = _median_step_period(lg)
        dropped.append(lg.dropped)
        doubles.append(lg.clock.double_stamps)
        period_err.append(lg.dt * true_fs - 1.0)
        try:
            r = fit_logs([lg], truth_p.R, estimate_lag=lag, friction="nofric" not in variant, cogging_orders=cogging)
        except ConvergenceError as exc:  # counted and listed, never hidden: the study then fails
            failures.append(f"seed {seed + 100} ({lg.dropped} dropped samples): {exc}")
            print(f"  FAILED {failures[-1]}", flush=True)
            continue
        lags.append(r.lag)
        kinds.append(r.uncertainty.kind if r.uncertainty is not None else "noise")
        grounds.append(r.k_ground)
        found.append(tuple(r.cogging_scan.get("found", ())))
        stribeck.append(any(n.startswith("stribeck") for n in r.torques))
        fric.append((r.torque_terms, r.torques, r.frf.meta.get("fs")))
        est.append([getattr(r.params, n) for n in FIT_NAMES])
        sds.append([r.stddev[n] for n in FIT_NAMES])
        # the FRF's noise covariance (without the distortion, which the fit's nuisance terms absorb)
        covs.append(r.frf.cov_noise if r.frf.cov_noise is not None else r.frf.cov)
        frfs.append(r.frf.G)
        f, outs = r.frf.f, r.frf.outputs
        lg.path.unlink()
    print(f"bench simulator: {(time.perf_counter() - t) / runs:.2f} s per run (simulate, write, read, FRF, friction, fit)")
    print(f"  uncertainty with model error included (residual test failed) in {kinds.count('model-error')} of {len(kinds)} fits")
    pe = np.abs(period_err)
    print(f"  stamps {stamps}, period {period}: dropped samples per log {np.mean(dropped):.0f} "
          f"(max {max(dropped)}), double stamps {np.mean(doubles):.0f}; |period error| median {np.median(pe):.2g}, "
          f"max {np.max(pe):.2g} of the period")
    est, sds = np.array(est), np.array(sds)
    # the delay of the bench is ZOH + actuation + current-loop lag: no exact truth; use the mean
    truth = np.array([getattr(truth_p, n) for n in FIT_NAMES[:5]] + [est[:, 5].mean()])
    p_true = truth_p.replace(delay=float(truth[5]))
    # The Cramer-Rao bound of each run from that run's noise covariance (the FRF's sample noise
    # covariance), averaged over the runs (variances), at the truth, for the model the fit uses:
    # the sampled-data two-mass model with its nuisance terms (lag, motor ground stiffness) at
    # their mean estimates and the torques of known shape (friction, cogging) with their measured
    # FRFs, all free. The torques' FRFs are data of the run, like the input spectrum. Also
    # printed: the bound without the torques (as if the friction were known), to show their cost.
    lag_true = float(np.mean(lags))
    bw = 1500.0 if plant == "paper" else cobot_bench(fs=2000.0).current_bandwidth  # the logs' current loops
    kg_true = float(np.mean(grounds))
    base_free = FIT_NAMES + (("lag",) if lag else ()) + (("k_ground",) if any(grounds) else ())
    full, known = [], []
    for C, (terms, torques, fs) in zip(covs, fric):
        names = tuple(n for t in terms for n in t.names)
        full.append(np.diag(cramer_rao(p_true, f, C, outs, free=base_free + names, lag=lag_true, k_ground=kg_true,
                                       torques=terms, fs=fs))[: len(FIT_NAMES)])
        known.append(np.diag(cramer_rao(p_true, f, C, outs, free=base_free, lag=lag_true, k_ground=kg_true,
                                        torques=terms, fs=fs))[: len(FIT_NAMES)])
    crb_var, known_var = np.mean(full, axis=0), np.mean(known, axis=0)
    # The bound the spread cannot beat: the same model's bound from the FRF's actual error over the
    # runs, each run's FRF less the model's prediction at the truth, whatever the estimator says
    # about its own noise. The nuisances (lag, ground stiffness, torque coefficients) are at their
    # mean estimates, the truth of each the same in every run; at each run's own estimates they
    # would take up part of that run's error (they are fitted with the two-mass parameters), and the
    # bound from what is left is beaten (paper bench: D_M 0.58). The bound above is not one either:
    # the estimator's noise covariance has the right variances but not the right shape across the
    # outputs (docs/identification.md, "The bound the spread cannot beat"), and the fit, whose
    # stddevs are residual-based, can beat a bound from it.
    coefs: dict = {}
    for _terms, torques, _fs in fric:
        for n, (v, _sd) in torques.items():
            coefs.setdefault(n, []).append(v)
    coef_true = {n: float(np.mean(v)) for n, v in coefs.items()}
    errors = [G - model_prediction(p_true, f, outs, lag=lag_true, k_ground=kg_true, torques=terms, fs=fs, coef=coef_true)
              for G, (terms, _torques, fs) in zip(frfs, fric)]
    actual_var = np.mean([np.diag(error_cramer_rao(p_true, f, errors, outs, free=base_free + tuple(n for t in terms for n in t.names),
                                                   lag=lag_true, k_ground=kg_true, torques=terms, fs=fs)[0])[: len(FIT_NAMES)]
                          for terms, _torques, fs in fric], axis=0)
    print("  (delay truth taken as the mean estimate: ZOH + 1 sample + current loop have no single exact value;"
          f" lag mean {np.mean(lags):.4g} s, bench 1/(2 pi {bw:g} Hz) = {1 / (2 * math.pi * bw):.4g} s;"
          f" k_ground kept in {np.mean(np.array(grounds) != 0):.0%} of the runs, mean {kg_true:.3g} N m/rad)")
    counts = {k: found.count(k) for k in sorted(set(found))}
    print("  cogging orders found by the scan (runs): " + ", ".join(f"{list(k) or 'none'}: {v}" for k, v in counts.items())
          + f"; a Stribeck term kept in {np.mean(stribeck):.0%} of the runs")
    for k in (0, 1):  # the inertias: what a biased period shows in first
        z = (est[:, k] - truth[k]) / sds[:, k]
        err = 100 * (est[:, k] / truth[k] - 1)
        print(f"  {FIT_NAMES[k]}: error {err.min():+.3f} .. {err.max():+.3f} %, z = (estimate - truth) / reported sd "
              f"{z.min():+.2f} .. {z.max():+.2f} (median |z| {np.median(np.abs(z)):.2f})")
    spread = est.std(axis=0, ddof=1)
    print("  spread / bound from the estimator's noise covariance with the torques known (not a bound, see above): "
          + ", ".join(f"{n} {v:.2f}" for n, v in zip(FIT_NAMES, spread / np.sqrt(known_var))))
    given = f", --cogging {' '.join(str(n) for n in cogging)}" if cogging else ""
    label = (f"bench simulator, {plant} ({variant}{given}, stamps {stamps}, period {period}), full pipeline, "
             f"lag {'estimated' if lag else 'not modelled'}")
    print("  spread/CRB: from the FRF's actual error over the runs (judged); spread/CRBest: from the "
          "estimator's own noise covariance (printed; not a bound of the estimator that ran)")
    ok = _summary(label, est, sds, truth, np.sqrt(actual_var), FIT_NAMES, bound_label="spread/CRB",
                  shown=("spread/CRBest", spread / np.sqrt(crb_var)))
    if failures:
        print(f"  {len(failures)} of {runs} runs failed to fit: FAIL")
    return ok and not failures


def grid(seed: int = 3) -> bool:
    rng = np.random.default_rng(seed)
    n = fails = 0
    failures = []
    t = time.perf_counter()
    for pname, p0 in (("paper", PAPER_TABLE1), ("cobot", COBOT)):
        fr = math.sqrt(p0.K / p0.J_L + p0.K / (p0.R**2 * p0.J_M)) / (2 * math.pi)
        for fs in (1000.0, 2000.0, 5000.0, 10000.0, 20000.0):
            for d in (0, 1, 2, 3):
                for snr in (20, 30, 40, 50, 60):
                    for outs in (("theta_m", "theta_l"), ("theta_m", "theta_l", "tau_s"), ("theta_m",)):
                        p = p0.replace(delay=(d + 0.5) / fs)
                        f = np.arange(1.0, min(fs / 4, 10 * fr), 1.0)
                        data, _ = synthetic_frf(p, f, outs, snr_db=snr, periods=8, rng=rng)
                        n += 1
                        try:
                            r = fit_two_mass(data, p.R)
                            est = np.array([getattr(r.params, k) for k in FIT_NAMES])
                            sd = np.array([r.stddev[k] for k in FIT_NAMES])
                            tr = np.array([getattr(p, k) for k in FIT_NAMES])
                            z = np.abs(est - tr) / np.where(sd > 0, sd, np.inf)
                            if np.max(z) > 6:  # converged to a wrong minimum: a failure too
                                fails += 1
                                failures.append(f"{pname} fs={fs:g} d={d} snr={snr} {outs}: max |z| = {np.max(z):.1f}")
                        except ConvergenceError as exc:
                            fails += 1
                            failures.append(f"{pname} fs={fs:g} d={d} snr={snr} {outs}: {exc}")
    print(f"\nrobustness grid, synthetic: {n} cases, {fails} failures ({time.perf_counter() - t:.1f} s)")
    for line in failures:
        print("  FAILED", line)
    # the bench simulator at every sample rate and delay (line SNR set by the excitation level)
    folder = Path(tempfile.mkdtemp(prefix="bench_fit_grid_"))
    sim_fail = []
    m = 0
    for fs in (1000.0, 2000.0, 5000.0, 10000.0, 20000.0):
        for d in (0, 1, 2, 3):
            for rms in (0.05, 0.5):
                m += 1
                try:
                    lg = _paper_log(folder, 7 + d, rms=rms, fs=fs, delay_samples=d)
                    r = fit_logs([lg], 1.0)
                    errs = {k: getattr(r.params, k) / getattr(PAPER_TABLE1, k) - 1 for k in FIT_NAMES[:5]}
                    worst = max(errs, key=lambda k: abs(errs[k]))
                    print(f"  bench fs={fs:>6g} d={d} rms={rms:<4}: converged, delay {r.params.delay * fs:.2f} samples, "
                          f"worst {worst} {100 * errs[worst]:+.2f} %, normalized cost {r.normalized_cost:.3g}")
                except ConvergenceError as exc:
                    sim_fail.append(f"fs={fs:g} d={d} rms={rms}: {exc}")
    print(f"robustness grid, bench simulator: {m} cases, {len(sim_fail)} failures")
    for line in sim_fail:
        print("  FAILED", line)
    ok = fails == 0 and not sim_fail
    print(f"robustness: {'PASS' if ok else 'FAIL'}")
    return ok


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("study", nargs="?", default="all", choices=("synthetic", "bench", "grid", "all"))
    ap.add_argument("--runs", type=int, default=50)
    ap.add_argument("--no-lag", action="store_true", help="bench: do not estimate the current-loop lag")
    ap.add_argument("--cogging", type=int, action="append", default=[], metavar="N",
                    help="bench: model cogging of order N (per motor revolution; the cobot bench's is 8)")
    ap.add_argument("--plant", default="paper", choices=("paper", "cobot"),
                    help="bench: the paper bench (R = 1, 10 kHz) or the cobot joint (R = 100, 2 kHz)")
    ap.add_argument("--variant", default="default", choices=("default", "nofric", "noripple", "noripple-nofric"),
                    help="bench: switch friction and/or cogging ripple off (diagnostics)")
    ap.add_argument("--stamps", default="clean", choices=tuple(STAMPS),
                    help="bench: time stamps of the logs (clean, +-15 %% uniform step jitter, a robot logger's)")
    ap.add_argument("--period", default="clock", choices=("clock", "median"),
                    help="bench: the reconstructed clock's period, or the median step (the old reader)")
    ap.add_argument("--fs", type=float, default=None, help="bench, paper plant: sample rate [Hz] (default 10000)")
    args = ap.parse_args()
    results = []
    if args.study in ("synthetic", "all"):
        results.append(synthetic(args.runs))
    if args.study in ("bench", "all"):
        results.append(bench(args.runs, lag=not args.no_lag, variant=args.variant, plant=args.plant,
                             cogging=tuple(args.cogging), stamps=args.stamps, period=args.period, fs=args.fs))
    if args.study in ("grid", "all"):
        results.append(grid())
    sys.exit(0 if all(results) else 1)


if __name__ == "__main__":
    main()
