"""Terminal summaries of the results: the text the commands print on stderr (or stdout for ``info``).

Presentation only: each function takes a result of :mod:`sysid.api` (or its ``to_dict()``) and
returns lines of text; the numbers come from the result, nothing is computed here.
"""

from __future__ import annotations

import math

__all__ = ["info_text", "frf_text", "fit_text", "stiffness_text"]


def info_text(info) -> str:
    """The terminal summary of ``sysid info``: a :class:`sysid.loginfo.LogInfo` as lines of text."""
    out = [
        f"file        {info.file}",
        f"rows        {info.rows}  ({info.columns} columns in the file)",
        f"duration    {info.duration:.6g} s",
        f"sample rate {info.fs:.6g} Hz  (dt {info.dt:.6g} s, "
        + (f"declared; the stamps' line fit gives {info.dt_fit:.6g} +- {info.dt_se:.2g} s)" if info.fs_declared
           else f"+- {info.dt_se:.2g} s, line fit of stamp time against clock slot)"),
        f"jitter      max {100 * info.jitter_max:.3g} %  std {100 * info.jitter_std:.3g} %  of dt (stamps about the clock)",
        f"clock       {info.slots} slots, {info.dropped_samples} dropped samples"
        + (f" (longest run {info.longest_dropped_run} at t = {info.longest_dropped_run_at:.6g} s)"
           if info.dropped_samples else "")
        + f", {info.double_stamps} double stamps resolved"
        + (f", {info.ambiguous_stamps} left out (their stamps cannot tell their slot)" if info.ambiguous_stamps else ""),
        f"sidecar     {info.sidecar or '(none)'}" + (f"  tables: {', '.join(info.tables)}" if info.tables else ""),
    ]
    if info.torque_unit:
        out.append(f"torque      {info.torque_unit}")
    if info.gear_ratio is not None:
        out.append(f"gear ratio  {info.gear_ratio:g}")
    tr = info.travel
    if tr is not None:
        if tr["moving"]:
            out.append(f"travel      motor/load {tr['ratio']:.5g} below {tr['band_hz']:g} Hz (motor {tr['motor_travel']:.4g} rad, "
                       f"load {tr['load_travel']:.4g} rad, correlation {tr['correlation']:.4f})")
        else:
            out.append(f"travel      the joint hardly moves below {tr['band_hz']:g} Hz (load {tr['load_travel']:.3g} rad, "
                       f"correlation {tr['correlation']:.2f}): no travel ratio")
    out.append("signals")
    width = max(len(s.name) for s in info.signals)
    for s in info.signals:
        src = s.column + (f" [{s.unit}]" if s.unit else "")
        out.append(
            f"  {s.name:<{width}}  min {s.min:<12.6g} max {s.max:<12.6g} mean {s.mean:<12.6g} rms {s.rms:<12.6g} <- {src}"
        )
    ms = info.multisine
    if ms is None:
        out.append("multisine   none found (no [excitation] in the sidecar; r and tau_m are not periodic)")
    else:
        how = "from the sidecar" if ms.source == "sidecar" else "detected"
        out.append(f"multisine   {how}, in {ms.signal}")
        out.append(f"  period    {ms.period:.6g} s = {ms.samples_per_period} samples; {ms.periods_in_log:.4g} period{'' if ms.periods_in_log == 1 else 's'} in the log")
        extra = [f"{k} {v}" for k, v in (("periods", ms.periods), ("transient", ms.transient_periods),
                                           ("realizations", ms.realizations)) if v is not None]
        if extra:
            out.append(f"  sidecar   {', '.join(extra)}")
        out.append(f"  lines     {ms.n_lines} from {ms.f_min:.6g} to {ms.f_max:.6g} Hz, {ms.grid} grid, {ms.spacing} spacing")
    for note in info.notes:
        out.append(f"note: {note}")
    return "\n".join(out)


def _dropped_text(summary: dict) -> list:
    """How the FRF dealt with the log's dropped samples (docs/log-timing.md), as summary lines."""
    out = []
    filled, left = summary.get("filled_samples"), summary.get("periods_left_out")
    if "segments_with_gaps_left_out" in summary:
        out.append(f"  dropped samples: {summary['segments_with_gaps_left_out']} Welch segments with a gap left out")
    elif "gap_free_segment" in summary:
        a, b = summary["gap_free_segment"]
        out.append(f"  dropped samples: the longest stretch without one used, rows {a}-{b - 1}")
    elif isinstance(filled, int):
        out.append(f"  dropped samples: {filled} filled by interpolation (no long stretch without one)")
    elif filled:
        out.append(f"  dropped samples: {sum(filled)} filled from the same phase of the other periods"
                   + (f"; periods left out for their gaps: {left}" if left and any(left) else ""))
    return out


def frf_text(summary: dict) -> str:
    """A few lines for stderr from :func:`sysid.frf_data.frf_summary`."""
    est = summary.get("estimator") or summary["method"]
    method = summary["method"] if est == summary["method"] else f"{summary['method']} ({est})"
    lines = [f"FRF {method} from {', '.join(summary['sources'])}: {summary['lines']} lines "
             f"{summary['f_min_hz']:.4g}-{summary['f_max_hz']:.4g} Hz, outputs {', '.join(summary['outputs'])}, "
             f"dof {summary['dof'] if summary['dof'] is not None else 'exact'}"]
    if "periods_used" in summary:
        lines.append(f"  period {summary['samples_per_period']} samples ({summary.get('period_source', '?')}); "
                     f"{summary['realizations']} realization(s); periods used {summary['periods_used']}, "
                     f"transient periods dropped {summary['periods_dropped']} ({summary.get('transient_source')})")
        if summary.get("transient_suggested"):
            lines.append(f"  the periods after the declared transient still differ from the steady state beyond the noise "
                         f"(detector: {summary['transient_suggested']} transient); if the response is slow to settle, "
                         f"declare more ([excitation] transient_periods in the sidecar, or --transient-periods)")
    if "segments" in summary:
        lines.append(f"  {summary['segments']} Welch segments")
    lines += _dropped_text(summary)
    snr = summary.get("snr_db", {})
    if snr:
        lines.append("  line SNR [dB]: " + ", ".join(
            f"{o} {v['min']:.1f}..{v['max']:.1f} (median {v['median']:.1f})" for o, v in snr.items() if v))
    levels = summary.get("distortion_levels", {})
    if levels:
        parts = []
        for o, v in levels.items():
            bits = [f"{k} {v[k + '_to_noise_db']:+.1f} dB" for k in ("odd", "even") if k + "_to_noise_db" in v]
            parts.append(f"{o} " + " / ".join(bits))
        lines.append("  detection lines over noise: " + "; ".join(parts))
    d2n = summary.get("distortion_to_noise_db")
    if d2n:
        txt = ", ".join(f"{o} {v:+.1f} dB" if v is not None else f"{o} none" for o, v in d2n.items())
        lines.append(f"  nonlinear distortion / noise variance: {txt}; "
                     f"{'included in' if summary.get('distortion_in_cov') else 'not significant, not in'} the covariance")
    lines.extend(f"warning: {n}" for n in summary.get("notes", ()))
    return "\n".join(lines)


def fit_text(res, interval) -> str:
    """Human-readable table of a :class:`sysid.fit_result.FitResult`."""
    from .twomass import FIT_NAMES

    units = res.units
    values = res.params.as_dict()
    lines = [f"two-mass fit, R = {res.params.R:g}, {len(res.frf.f)} lines {res.frf.f[0]:.4g}-{res.frf.f[-1]:.4g} Hz, "
             f"outputs {', '.join(res.frf.outputs)}, {res.method.upper()} (dof {res.dof if res.dof is not None else 'exact'})"]
    if res.per_amp:
        lines.append("  torque logged as a current [A] without a torque constant (K_t = 1): J_M, J_L, D_M, D_L, K "
                     "are per N m/A; multiply by K_t [N m/A] for SI (or refit with --torque-constant KT)")
    lines.append(f"  {'name':<6} {'value':>12} {'stddev':>11} {'rel %':>7}   {'95 % interval':<27} unit")
    for n in FIT_NAMES:
        v, sd = values[n], res.stddev[n]
        if n in res.fixed:
            lines.append(f"  {n:<6} {v:>12.6g} {'fixed':>11} {'':>7}   {'':<27} {units[n]}")
            continue
        rel = 100 * sd / abs(v) if v else float("inf")
        lo, hi = interval[n]
        lines.append(f"  {n:<6} {v:>12.6g} {sd:>11.3g} {rel:>7.3g}   [{lo:.6g}, {hi:.6g}]".ljust(60) + f" {units[n]}")
    lines.append(f"  cost {res.cost:.6g}, expected {res.expected_cost:.6g} +- {res.cost_std:.3g}: "
                 f"normalized cost {res.normalized_cost:.4g} (about 1 when the model is adequate)")
    lines.append("  fit " + ", ".join(f"{k} {v:.2f} %" for k, v in res.fit_percent.items())
                 + f"; residual check {'passed' if res.residual_check.adequate else 'FAILED'}")
    if res.uncertainty is not None:
        lines.append(f"  uncertainty: {res.uncertainty.verdict}")
    if "lag" in res.stddev:
        lines.append(f"  actuator lag {res.lag:.4g} s" + (" (fixed)" if "lag" in res.fixed else f" +- {res.stddev['lag']:.2g} s"))
    if "k_ground" in res.stddev:
        lines.append(f"  motor stiffness to ground {res.k_ground:.4g} {units['K']}"
                     + (" (fixed)" if "k_ground" in res.fixed else f" +- {res.stddev['k_ground']:.2g} {units['K']}"))
    for side, fr in (("motor", res.friction), ("load", getattr(res, "friction_load", None))):
        if fr is None:
            continue
        v_sd = f" +- {fr.stribeck_velocity_stddev:.2g}" if fr.stribeck_velocity_stddev > 0 else ""
        stribeck = (f", Stribeck +{fr.stribeck:.3g} +- {fr.stribeck_stddev:.2g} N m below {fr.stribeck_velocity:.3g}{v_sd} rad/s"
                    if fr.stribeck_velocity > 0 else "")
        lines.append(f"  {side} Coulomb friction {fr.coulomb:.4g} +- {fr.stddev:.2g} N m{stribeck} (velocity rms "
                     f"{fr.sigma_omega:.3g} rad/s, worth {fr.d_equivalent:.3g} N m s/rad of damping): "
                     + ("modelled in the fit" if fr.compensated else "not significant, left out"))
    cog = sorted({int(n[len("cogging"):].split("_")[0]) for n in res.torques if n.startswith("cogging")})
    for n in cog:
        (a, sa), (b, sb) = res.torques[f"cogging{n}_sin"], res.torques[f"cogging{n}_cos"]
        lines.append(f"  cogging order {n}: {a:.3g} +- {sa:.2g} sin + {b:.3g} +- {sb:.2g} cos N m "
                     f"(amplitude {math.hypot(a, b):.3g} N m)")
    if res.cogging_scan:
        from .scans import cogging_scan_text

        lines.append("  " + cogging_scan_text(res.cogging_scan))
    lines.extend(f"warning: {w}" for w in res.warnings)
    return "\n".join(lines)


def stiffness_text(result, n_logs: int, r_note: str, check, out) -> str:
    """The terminal summary of `sysid stiffness`."""
    m = result.model
    coef = ", ".join(f"{k} = {v:.5g}" + (f" +- {m.stddev[k]:.2g}" if k in m.stddev else "") for k, v in m.coefficients.items())
    lo, hi = result.dtheta_range
    kind = result.log_kinds[0] if result.log_kinds else None
    lines = [
        f"stiffness: {n_logs} log(s), R = {result.R:g}{r_note}, {result.n_samples} samples on the branches, "
        f"torsion range {lo:.4g} .. {hi:.4g} rad",
    ]
    if kind is not None:
        lines.append(f"  log kind: {kind.kind} (load travel {kind.load_span:.3g} rad, {kind.motor_turns:.3g} motor turns, "
                     f"joint torque from the {'motor current' if result.tau_s_kind == 'current' else 'torque sensor'}): "
                     f"{kind.consequence}")
    ke_ = result.kinematic_error
    if ke_ is not None and ke_.estimated:
        terms = ", ".join(f"{t.side} {t.order:g}/turn {t.amplitude * 1e6:.3g} urad" for t in ke_.terms) or "none"
        lines.append(f"  kinematic error removed: peak {ke_.peak * 1e6:.3g} urad, rms {ke_.rms * 1e6:.3g} urad ({terms}; "
                     f"noise floor of an order {ke_.decoy_rms * 1e6:.2g} urad)")
    elif ke_ is not None:
        lines.append(f"  kinematic error: not estimated ({ke_.reason})")
    if result.friction is not None:
        f = result.friction
        visc = (f"viscous {f.viscous:.4g} +- {f.viscous_stddev:.2g} N m s/rad" if f.viscous_identified
                else "viscous not separable (one speed)")
        lines.append(f"  friction in the current-based torque (removed): Coulomb {f.coulomb:.4g} +- {f.coulomb_stddev:.2g} N m, "
                     f"{visc}; {f.level_at_speed:.4g} N m at the median speed")
    lines += [
        f"  model {m.name} ({result.selection}): {coef}",
        "  alternatives: " + ", ".join(f"{a.name} BIC {a.bic:.1f}" for a in result.alternatives),
        f"  {result.width} {result.hysteresis_torque:.4g} +- {result.hysteresis_torque_stddev:.2g} N m, "
        f"lost motion {result.lost_motion:.4g} rad"
        + (f" +- {result.lost_motion_stddev:.2g} rad" if math.isfinite(result.lost_motion_stddev) else " (its stddev not identified)"),
        "  offsets: " + "; ".join(
            f"dtheta0 {o['dtheta0']:.6g} rad, tau0 {o['tau0']:.4g} N m" + ("" if o["identified"] else " (centre taken at mid-span)")
            for o in result.offsets),
        f"  rate term c = {result.rate_coefficient:.4g} N m s/rad"
        + (" (removed)" if result.rate_removed
           else " (not identifiable: taken as 0)" if result.rate_coefficient == 0.0
           else " (not significant: not removed from the torque)"),
        *(f"  refused: {w}" for w in result.refused),
        *(f"  note: {w}" for w in result.notes),
        *(f"  warning: {w}" for w in result.warnings),
    ]
    if check is not None:
        lines.append(
            f"  cross-check: fitted K {check.K_fit:.5g} +- {check.K_fit_stddev:.2g}, curve over "
            f"[{check.dtheta_range[0]:.3g}, {check.dtheta_range[1]:.3g}] rad ({check.range_source}) "
            f"{check.K_curve:.5g} +- {check.K_curve_stddev:.2g} N m/rad: z = {check.z:.2f}, "
            + ("agree" if check.agree else "DISAGREE") + " within 2 sigma"
        )
    if out is not None:
        lines.append(f"  wrote {out}")
    return "\n".join(lines)
