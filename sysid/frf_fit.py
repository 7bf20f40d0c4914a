"""The grey-box fit of the two-mass model to an FRF, its refits, and synthetic FRF data.

:func:`fit_two_mass` runs Levenberg-Marquardt from the start values (multi-start when the local
fit is poor), keeps the lag and the spring to ground when the likelihood ratio calls for them,
and reports the covariance; :func:`with_model_error` gives the uncertainty with model error
when the residual test fails (residual-based, plus the spread of refits with the band's edges
left out); :func:`synthetic_frf` makes FRF data of the model with
known correlated noise (tests and benches).
"""

from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from .errors import ConvergenceError, InputError
from .fit_result import FitResult, check_fix
from .frf_data import FRFData, take_lines
from .likelihood import (
    FitProblem, LINEAR_NAMES, check_residuals, expected_cost, line_scores, sandwich_cov, sml_factors,
    unidentifiable,
)
from .lm import levenberg_marquardt  # not scipy.optimize: its import costs more than a fit
from .model import OUTPUTS, PARAMETER_NAMES, TwoMassParams
from .start_values import initial_guess
from .twomass import EXTRA_NAMES, FIT_NAMES, FIXABLE_NAMES, model_frf
from .uncertainty import BAND_CUT, EXTENSION_SHARE, assess, extended_residual, misfit_ranges, pick_extension, smooth_out

__all__ = [
    "fit_two_mass",
    "synthetic_frf",
    "with_model_error",
]


_MAX_NFEV = 400
_SCREEN_NFEV = 25
_CORR_WARN = 0.995
_REL_SD_WARN = 0.3


def _fit_percent(G: np.ndarray, Gm: np.ndarray, outputs) -> dict:
    rel = np.abs(G - Gm) / np.abs(G)
    return {o: float(100.0 * (1.0 - np.sqrt(np.mean(rel[:, j] ** 2)))) for j, o in enumerate(outputs)}


def _run_lm(prob: FitProblem, start: dict, max_nfev: int):
    x0 = prob.to_x(start)
    try:
        sol = levenberg_marquardt(prob.residual, x0, prob.jac, max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    except (ValueError, FloatingPointError, np.linalg.LinAlgError):
        return None
    if not np.all(np.isfinite(sol.x)) or not np.isfinite(sol.cost):
        return None
    return sol


def _cluster_hz(f: np.ndarray) -> str:
    return ", ".join(f"{x:.4g}" for x in f[:6]) + (" ..." if len(f) > 6 else "")


# --------------------------------------------------------------------------- the fit
def fit_two_mass(
    frf: FRFData,
    R: float,
    fix: dict | None = None,
    estimate_delay: bool = True,
    *,
    max_nfev: int = _MAX_NFEV,
    multistart: bool = True,
    start: "TwoMassParams | FitResult | None" = None,
    estimate_lag: bool | None = False,
    sampled: bool | None = None,
    estimate_ground: bool | None = False,
    friction=(),
    measured_input: bool | None = None,
) -> FitResult:
    """Fit J_M, J_L, D_M, D_L, K (and the input delay) to measured FRFs.

    Parameters
    ----------
    frf : FRFData
        Measured FRFs from the motor torque with their per-line covariance across outputs
        (``frf.dof`` degrees of freedom, None for an exact covariance).
    R : float
        Gear ratio (known, not fitted).
    fix : dict, optional
        Parameters held at given values (SI units, ``delay`` in s), e.g. ``{"K": 93.6}``.
    estimate_delay : bool
        Estimate a pure input delay ``exp(-s tau)`` common to all outputs; if False the delay is
        fixed (at ``fix["delay"]`` or 0).
    max_nfev : int
        Function evaluations allowed to each local Levenberg-Marquardt run.
    multistart : bool
        Try further automatic starting points when the first local fit is poor.
    estimate_lag : bool or None
        Also estimate the time constant ``lag`` [s] of a first-order actuator lag ``1 / (1 + s lag)``
        (a current loop); otherwise it is fixed (at ``fix["lag"]`` or 0). None: decide from the data,
        keeping the lag only when it lowers the cost by more than ``5 a`` (likelihood ratio, about
        p < 0.002 for one parameter; ``a`` the SML factor) and is determined to 50 %. The pure delay absorbs the
        lag's phase but not its magnitude droop, ``1 / sqrt(1 + (w lag)^2)``, which at high SNR
        biases J_M and the damping.
    estimate_ground : bool or None
        Also estimate ``k_ground`` [N m/rad], a stiffness from the motor to ground of either sign
        (the best linear approximation of cogging torque around the angle held); otherwise fixed
        (at ``fix["k_ground"]`` or 0). None: decide from the data by the same likelihood-ratio rule
        as the lag (after the lag is decided).
    sampled : bool, optional
        Fit the exact sampled-data response (zero-order hold, :func:`sampled_frf`) instead of the
        continuous model with a delay; default: when ``frf.meta["fs"]`` (the log's sample rate) is
        known. The reported ``delay`` stays the effective one (delay before the hold + half a sample),
        the one :func:`sysid.model.frf` needs; ``[fit]`` also gives the delay before the hold.
    start : TwoMassParams or FitResult, optional
        A starting point from an earlier fit of related data (e.g. the same log before friction
        compensation); a FitResult also gives its lag and ``k_ground``. It is tried first; the
        data-driven starts follow when it fits poorly.
    friction : sequence of TorqueTerm
        Torques of known shape on the plant (friction, cogging) whose coefficients are fitted
        with the other parameters (reported in ``torques``).
    measured_input : bool, optional
        The input is the sample of a continuous signal (a measured current), not a held command:
        the model is the continuous one (no hold) with a delay of either sign. Default: from
        ``frf.meta["tau_m"]`` (``"measured"``, the log's ``[experiment] tau_m``).

    Returns
    -------
    FitResult

    Raises
    ------
    InputError
        Bad data (covariance not positive definite, too few lines or dof, bad ``fix``).
    ConvergenceError
        No local fit converged, or a free parameter is not identifiable (singular information).
    """
    if estimate_lag is None or estimate_ground is None:
        return _select_extras(frf, R, start, estimate_lag, estimate_ground, fix=fix, estimate_delay=estimate_delay,
                              max_nfev=max_nfev, multistart=multistart, sampled=sampled, friction=friction,
                              measured_input=measured_input)
    try:
        R = float(R)
    except (TypeError, ValueError):
        raise InputError(f"gear ratio R = {R!r} is not a number") from None
    if not math.isfinite(R) or R <= 0:
        raise InputError(f"gear ratio R = {R!r} must be finite and > 0")
    fixed = check_fix(fix)
    fs_meta = frf.meta.get("fs") if isinstance(frf.meta, dict) else None
    if measured_input is None:
        measured_input = isinstance(frf.meta, dict) and frf.meta.get("tau_m") == "measured"
    if sampled and not fs_meta:
        raise InputError("sampled fit: the FRF has no sample rate (meta 'fs'); fit the continuous model")
    if sampled and measured_input:
        raise InputError("sampled fit: the input is measured ([experiment] tau_m = \"measured\"), not held between "
                         "samples; fit the continuous model")
    fs_model = float(fs_meta) if (sampled is None or sampled) and fs_meta and not measured_input else None
    # a held command acts after it is computed; a measured input may lag the torque it samples
    delay_floor = -math.inf if measured_input else 0.0
    half = 0.5 / fs_model if fs_model else 0.0  # the hold's half sample, inside the sampled model
    reported_fixed = dict(fixed)
    if "delay" in fixed:
        fixed["delay"] = fixed["delay"] - half
    if not estimate_delay:
        fixed.setdefault("delay", 0.0)
        reported_fixed.setdefault("delay", half)
    if not estimate_lag:
        fixed.setdefault("lag", 0.0)
    if not estimate_ground:
        fixed.setdefault("k_ground", 0.0)
    friction = tuple(friction)
    torque_names = tuple(n for term in friction for n in term.names)
    torque_start = {n: float(c) for term in friction for n, c in zip(term.names, term.coef)}
    free = tuple(n for n in FIXABLE_NAMES if n not in fixed) + torque_names
    if not free:
        raise InputError("fix: every parameter is fixed; nothing to fit")
    unknown = [o for o in frf.outputs if o not in OUTPUTS]
    if unknown:
        raise InputError(f"FRF output {unknown[0]!r}: expected a subset of {', '.join(OUTPUTS)}")
    f = np.asarray(frf.f, dtype=float)
    ny = len(frf.outputs)
    if len(f) == 0 or np.any(~np.isfinite(f)) or np.any(f <= 0) or np.any(np.diff(f) <= 0):
        raise InputError("FRF frequencies: expected positive, finite, strictly increasing lines (no DC)")
    if not np.all(np.isfinite(frf.G)) or np.any(frf.G == 0):
        bad = ~np.isfinite(frf.G) | (frf.G == 0)
        k, j = (int(i) for i in np.argwhere(bad)[0])
        src = f"{', '.join(frf.sources)}: " if frf.sources else ""
        out, zero = frf.outputs[j], int(np.count_nonzero(frf.G[:, j] == 0))
        why = (f" at {zero} of {len(f)} lines: is {out} logged, and does it move (a held load's angle does not)?"
               if zero else "")
        raise InputError(f"{src}FRF {out}/tau_m at {f[k]:.6g} Hz is {complex(frf.G[k, j]):.6g}; expected finite and "
                         f"nonzero{why}")
    if 2 * len(f) * ny <= len(free) + 1:
        raise InputError(f"FRF: {len(f)} lines x {ny} outputs are too few to fit {len(free)} parameters")
    # a BLA whose realizations scatter beyond the noise: noise weights, covariance from the residuals;
    # and from the residuals too for any FRF estimated from periodic logs (see the module notes)
    bla = frf.cov_noise is not None
    robust = bla or (isinstance(frf.meta, dict) and frf.meta.get("estimator") == "periodic")
    dof = frf.dof
    a, b = sml_factors(dof, ny)
    data = _replace(frf, cov=frf.cov_noise, cov_noise=None) if bla else frf

    prob = FitProblem(data, R, free, fixed, fs=fs_model, friction=friction)
    e_mean, e_std = expected_cost(len(f), ny, len(free), dof)
    threshold = e_mean + 5 * e_std + 0.05 * e_mean
    lag0 = 0.5 / (2 * math.pi * f[-1])  # lag start; the sign of a lag is barely identifiable: lag > 0 by construction

    def _with_lag(v: dict) -> dict:
        if "lag" not in free or v.get("lag", 0.0) > 0:
            return v
        return {**v, "lag": lag0, "delay": max(v.get("delay", 0.0) - lag0, 0.0) if "delay" in free else v["delay"]}

    starts, first_sol = [], None
    if start is not None:
        p_start = start.params if isinstance(start, FitResult) else start
        warm = {n: getattr(p_start, n) for n in FIT_NAMES}
        warm["delay"] = max(warm["delay"] - half, delay_floor)
        if isinstance(start, FitResult):
            warm.update(lag=start.lag, k_ground=start.k_ground)
        if isinstance(start, FitResult):
            warm.update({n: v for n, (v, _) in start.torques.items() if n in torque_start})
        starts.append(_with_lag({**torque_start, **warm, **fixed}))
        first_sol = _run_lm(prob, starts[0], max_nfev)
        if multistart and (first_sol is None or first_sol.status <= 0 or first_sol.cost > threshold):
            starts += [_with_lag({**torque_start, **v, "delay": max(v["delay"] - half, delay_floor), **fixed})
                       for v in initial_guess(data, R)]
    else:
        starts = [_with_lag({**torque_start, **v, "delay": max(v["delay"] - half, delay_floor), **fixed})
                  for v in initial_guess(data, R)]

    # 1) the best data-driven start, fully; 2) if its cost is improbable for an adequate model, the
    # other starts and a grid over K and the inertia split, each screened with a short run; the best
    # screened point is then polished. Starts that reach the same cost (to 1e-6) confirm the minimum.
    tried = 1
    best = first_sol if first_sol is not None else _run_lm(prob, starts[0], max_nfev)
    best = best if best is not None and best.status > 0 else None
    if multistart and (best is None or best.cost > threshold):
        screened = [best] if best is not None else []
        for start in starts[1:]:
            tried += 1
            sol = _run_lm(prob, start, _SCREEN_NFEV)
            if sol is not None:
                screened.append(sol)
        costs = sorted(sol.cost for sol in screened if sol.status > 0)
        confirmed = len(costs) >= 2 and costs[1] - costs[0] <= 1e-6 * costs[0]
        if not confirmed:
            base = prob.values(min(screened, key=lambda sol: sol.cost).x) if screened else starts[0]
            for kf in (0.5, 2.0):
                for sf in (0.3, 3.0):
                    start = {**base, "K": base["K"] * kf, "J_M": base["J_M"] / sf, **fixed}  # base has lag
                    tried += 1
                    sol = _run_lm(prob, start, _SCREEN_NFEV)
                    if sol is not None:
                        screened.append(sol)
        if screened:
            top = min(screened, key=lambda sol: sol.cost)
            if top is not best:
                polished = _run_lm(prob, prob.values(top.x), max_nfev)
                if polished is not None and polished.status > 0 and (best is None or polished.cost < best.cost):
                    best = polished
    if best is None:
        raise ConvergenceError(
            f"the fit did not converge from {tried} automatic starting points "
            f"({len(f)} lines {f[0]:.4g}-{f[-1]:.4g} Hz); check the excited band and the data"
        )

    warnings: list[str] = []
    values = prob.values(best.x)
    held_msg = ("non-causal for a held command: if the logged torque is a measured signal (a current), declare "
            "[experiment] tau_m = \"measured\" in the sidecar, and the continuous model is fitted with a delay of "
            "either sign; otherwise check that input and outputs are aligned")
    for name, what in (("delay", held_msg), ("lag", "a lead, not a lag")):
        if name not in free or values[name] >= 0 or (name == "delay" and measured_input):
            continue
        Jd = prob.jac(best.x)
        k = free.index(name)
        try:
            var = np.linalg.inv(Jd.T @ Jd)[k, k] * b / a
            sd_neg = math.sqrt(var) * prob.scales[name] if var > 0 else math.inf  # <= 0: a singular information
        except np.linalg.LinAlgError:
            sd_neg = math.inf
        held = half if name == "delay" else 0.0  # the reported delay carries the hold's half sample
        if values[name] < -3 * sd_neg and held:
            warnings.append(
                f"delay estimate {values[name] + held:.3g} s (stddev {sd_neg:.2g} s) is significantly below the "
                f"zero-order hold's half sample ({what}); refitted with the delay fixed at {held:.3g} s, the "
                "hold's half sample (no delay before the hold)"
            )
        elif values[name] < -3 * sd_neg:
            warnings.append(
                f"{name} estimate {values[name]:.3g} s (stddev {sd_neg:.2g} s) is significantly negative "
                f"({what}); refitted with {name} fixed at 0"
            )
        fixed[name] = 0.0
        reported_fixed[name] = held
        free = tuple(n for n in free if n != name)
        prob = FitProblem(data, R, free, fixed, fs=fs_model, friction=friction)
        sol = _run_lm(prob, {**values, name: 0.0}, max_nfev)
        if sol is None or sol.status <= 0:
            raise ConvergenceError(f"the fit with {name} fixed at 0 did not converge")
        best = sol
        values = prob.values(best.x)
        e_mean, e_std = expected_cost(len(f), ny, len(free), dof)

    Jr = prob.jac(best.x)
    info = Jr.T @ Jr
    try:
        cond = np.linalg.cond(info)
        if not np.isfinite(cond) or cond > 1e14:
            raise np.linalg.LinAlgError
        cov_x = np.linalg.inv(info) * (b / a)
        if robust:
            cov_x = sandwich_cov(prob, best.x, Jr)
    except np.linalg.LinAlgError:
        names = unidentifiable(info, free)
        what = (f"{names[0]} is not identifiable" if len(names) == 1 else
                f"{', '.join(names[:-1])} and {names[-1]} are not identifiable separately")
        raise ConvergenceError(
            f"the information matrix is singular: {what} from these lines ({f[0]:.4g}-{f[-1]:.4g} Hz); "
            f"fix {'it' if len(names) == 1 else 'one'} with --fix {names[0]}=VALUE, or check the log's signs "
            "and the excited band"
        ) from None
    # from log / scaled parameters to SI units
    scale = np.array([prob.scales[n] if n in prob.linear else values[n] for n in free])
    cov = cov_x * np.outer(scale, scale)
    sd = np.sqrt(np.diag(cov))
    corr = cov / np.outer(sd, sd)
    stddev = {n: 0.0 for n in FIT_NAMES}
    if estimate_lag or "lag" in reported_fixed:
        stddev["lag"] = 0.0
    if estimate_ground or "k_ground" in reported_fixed:
        stddev["k_ground"] = 0.0
    stddev_t = {n: float(v) for n, v in zip(free, sd) if n in torque_start}
    stddev.update({n: float(v) for n, v in zip(free, sd) if n not in torque_start})

    params = TwoMassParams(**{n: values[n] for n in PARAMETER_NAMES}, R=R, delay=max(values["delay"] + half, delay_floor))
    cost = float(best.cost)  # the solver's cost = 0.5 sum r^2 = sum |w|^2 = V
    norm_cost = cost / e_mean
    Gm = prob.model(values)
    fitp = _fit_percent(np.asarray(frf.G), Gm, frf.outputs)
    check = check_residuals(prob, values, dof)

    # ---- warnings: identifiability, adequacy
    f_a = math.sqrt(params.K / params.J_L) / (2 * math.pi)
    f_r = math.sqrt(params.K / params.J_L + params.K / (R * R * params.J_M)) / (2 * math.pi)
    for label, fx in (("resonance", f_r), ("anti-resonance", f_a)):
        near = np.any(np.abs(f / fx - 1.0) < 0.15)
        if not near:
            warnings.append(
                f"no excited line within 15 % of the {label} at {fx:.4g} Hz (band {f[0]:.4g}-{f[-1]:.4g} Hz): "
                "K and the inertia split are poorly determined"
            )
    for n, v in zip(free, sd):
        if n == "k_ground" or n in torque_start:  # may be 0; whether needed is not this check's call
            continue
        ref = abs(values[n])
        if n in LINEAR_NAMES:
            ref = max(ref, 1.0 / (2 * math.pi * f[-1]))
        if v > _REL_SD_WARN * ref:
            warnings.append(f"{n} is poorly identifiable from these data: stddev {v:.3g} vs estimate {values[n]:.3g}")
    for i in range(len(free)):
        for j in range(i + 1, len(free)):
            if abs(corr[i, j]) > _CORR_WARN:
                warnings.append(f"{free[i]} and {free[j]} are almost fully correlated (r = {corr[i, j]:.4f})")
    if cost > e_mean + 4 * e_std:
        warnings.append(
            f"normalized cost {norm_cost:.3g} is far above 1 (expected {e_mean:.4g} +- {e_std:.3g}): "
            "unmodelled dynamics or underestimated noise"
        )
    if check.flagged_hz:
        warnings.append(
            f"residuals exceed the noise at {len(check.flagged_hz)} lines ({_cluster_hz(np.array(check.flagged_hz))} Hz): "
            "possible unmodelled dynamics there"
        )
    if abs(check.lag1_z) >= 4.0:
        warnings.append(f"residuals are correlated between neighbouring lines (z = {check.lag1_z:.3g}): model error")

    return FitResult(
        params=params,
        stddev=stddev,
        cov=cov,
        names=free,
        correlation=corr,
        fixed=dict(reported_fixed),
        cost=cost,
        expected_cost=e_mean,
        cost_std=e_std,
        normalized_cost=norm_cost,
        fit_percent=fitp,
        residual_check=check,
        warnings=warnings,
        converged=True,
        n_iter=int(best.nfev),
        frf=frf,
        dof=dof,
        method=("sml" if dof is not None else "ml") + ("-bla" if bla else ""),
        starts=tried,
        initial=TwoMassParams(**{n: starts[0][n] for n in PARAMETER_NAMES}, R=R, delay=starts[0]["delay"] + half),
        lag=float(values.get("lag", 0.0)),
        fs=fs_model,
        k_ground=float(values.get("k_ground", 0.0)),
        torques={n: (float(values[n]), float(stddev_t[n])) for n in torque_names},
        torque_terms=friction,
        covariance="sandwich" if robust else "model",
        measured_input=bool(measured_input),
        problem=(prob, best.x),
    )


def _free_values(res: FitResult) -> tuple[dict, dict]:
    """Estimates and stddevs (SI, as reported) of every free parameter of ``res``, torques included."""
    values = {**res.params.as_dict(), "lag": res.lag, "k_ground": res.k_ground}
    values.update({n: v for n, (v, _) in res.torques.items()})
    sd = dict(res.stddev)
    sd.update({n: s for n, (_, s) in res.torques.items()})
    return {n: values[n] for n in res.names}, {n: sd[n] for n in res.names}


def _refit_lines(res: FitResult, keep: np.ndarray) -> FitResult:
    """``res``'s model refitted at the lines where ``keep`` is True, from its optimum; the lag and
    the ground stiffness decided again by the data of those lines (as an analysis of that band
    alone would), unless fixed."""
    fix = dict(res.fixed)
    if "delay" in fix:  # the effective delay, the hold's half sample included
        fix["delay"] = res.params.delay
    return fit_two_mass(take_lines(res.frf, keep), res.params.R, fix=fix, start=res, multistart=False,
                        estimate_lag=None, estimate_ground=None,
                        friction=[t.take(keep) for t in res.torque_terms], measured_input=res.measured_input,
                        sampled=res.fs is not None)


def _line_info(Jr: np.ndarray, nf: int) -> np.ndarray:
    """Each line's share ``J_k^T J_k`` (nf, n, n) of the Gauss-Newton information ``Jr^T Jr``
    (``Jr`` real-stacked: the real parts of every line's outputs, then the imaginary parts)."""
    half = Jr.shape[0] // 2
    re, im = Jr[:half].reshape(nf, -1, Jr.shape[1]), Jr[half:].reshape(nf, -1, Jr.shape[1])
    return np.einsum("kip,kiq->kpq", re, re) + np.einsum("kip,kiq->kpq", im, im)


#: Damping ratios of the mode a misfit range is tried as (a grid: the extension is linear in the
#: mode's inertia only).
MODE_ZETAS = (0.01, 0.02, 0.05, 0.1, 0.2)


def _extensions(prob, x: np.ndarray, p: TwoMassParams, ranges) -> list:
    """Candidate extensions of the two-mass model for the misfit, as ``(label, E)`` with ``E`` the
    derivatives of the whitened, real-stacked residuals with respect to the term at 0
    (:func:`sysid.uncertainty.assess`):

    * a damping in the torsion, ``K -> K + D_S s`` (the model's damping is to ground at each side;
      a damping that grows with the torsion rate, or a structural one, is a misfit at the modes);
    * at each misfit range away from the modes (its geometric centre outside 0.75 times the
      anti-resonance to 1.25 times the resonance), a mode behind the load or the motor: an inertia
      ``J_P`` on a spring, resonating at ``f_0`` with damping ratio ``zeta``, turns that side's
      inertia into ``J + J_P - J_P phi(s)``, ``phi = s^2 / (s^2 + 2 zeta w_0 s + w_0^2)``: its
      rigid limit is the model's inertia, its tail below ``f_0`` the effective inertia a payload
      gives the modes. ``f_0`` on five points over the range, ``zeta`` on :data:`MODE_ZETAS`.
    """
    vals = prob.values(x)
    _G, dG = prob.model(vals, jacobian=True)
    s = 2j * np.pi * prob.f

    def column(d):
        w = np.einsum("kij,kj->ki", prob.Linv, d).ravel()
        return (-math.sqrt(2.0) * np.concatenate([w.real, w.imag]))[:, None]

    out = [("a damping in the torsion", column(dG["K"] * s[:, None]) * vals["K"])] if "K" in dG else []
    f_a = math.sqrt(p.K / p.J_L) / (2 * math.pi)
    f_r = math.sqrt(p.K / p.J_L + p.K / (p.R**2 * p.J_M)) / (2 * math.pi)
    for lo, hi, _share in ranges:
        if 0.75 * f_a <= math.sqrt(lo * hi) <= 1.25 * f_r:
            continue
        for f0 in np.unique(np.geomspace(lo, hi, 5)):
            w0 = 2 * math.pi * f0
            for zeta in MODE_ZETAS:
                phi = (s * s / (s * s + 2 * zeta * w0 * s + w0 * w0))[:, None]
                for side, name in (("load", "J_L"), ("motor", "J_M")):
                    if name not in dG:
                        continue
                    label = f"a mode at {f0:.3g} Hz behind the {side} (damping ratio {zeta:g})"
                    out.append((label, column(-dG[name] * phi) * vals[name]))
    return out


def with_model_error(res: FitResult) -> FitResult:
    """``res`` with the uncertainty that includes model error when its residual test fails
    (:mod:`sysid.uncertainty`), and in any case the account of which uncertainty it reports.

    For an adequate model the stddevs stay the fit's own. Otherwise they add the part of the
    residuals that differs between experiments (each output's residuals with a local quadratic
    over neighbouring lines taken out, :func:`sysid.uncertainty.smooth_out`) and the pull of the
    misfit, from refits with the top and the bottom :data:`sysid.uncertainty.BAND_CUT` of the
    lines left out beyond what that part explains, or, when larger, from the shift the term that
    explains most of the misfit makes when the model is extended by it (:func:`_extensions`).
    """
    prob, x = res.problem
    values, sd = _free_values(res)
    Jr = prob.jac(x)
    a = sml_factors(res.dof, len(res.frf.outputs))[0]
    excess = res.residual_check.q - a * len(res.frf.outputs)
    r0, picked, r_scores = prob.residual(x), None, None
    if not res.residual_check.adequate:
        A_inv = np.linalg.inv(Jr.T @ Jr)
        # the term that explains most of the misfit; when it explains most of it, the random part
        # comes from the extended fit's residuals (the real stacking doubles the excess)
        picked = pick_extension(_extensions(prob, x, res.params, misfit_ranges(res.frf.f, excess)), Jr, r0, A_inv,
                                2.0 * float(np.sum(excess)))
        if picked is not None and picked[1] >= EXTENSION_SHARE:
            r_scores = extended_residual(Jr, r0, picked[2])
    A_inv, g = line_scores(prob, x, Jr, residual=r_scores)
    g_random = (line_scores(prob, x, Jr, residual_map=smooth_out, residual=r_scores)[1]
                if not res.residual_check.adequate else None)
    pv = prob.values(x)
    to_si = np.array([prob.scales[n] if n in prob.linear else pv[n] for n in res.names])
    nf = len(res.frf.f)
    cut = max(1, int(round(BAND_CUT * nf)))

    def refit(keep):
        def run():
            r = _refit_lines(res, keep)
            v, s = _free_values(r)
            return (float(r.frf.f[0]), float(r.frf.f[-1])), v, s, keep
        return run

    # the band's ends, but never the lines that carry the modes (within 25 % of the anti-resonance
    # and the resonance): a refit without them measures their identifiability, not model error
    p = res.params
    f_a = math.sqrt(p.K / p.J_L) / (2 * math.pi)
    f_r = math.sqrt(p.K / p.J_L + p.K / (p.R**2 * p.J_M)) / (2 * math.pi)
    f = res.frf.f
    top = f <= max(f[nf - cut - 1], 1.25 * f_r)
    bottom = f >= min(f[cut], 0.75 * f_a)
    sd_new, cov, u = assess(values, res.names, sd, adequate=res.residual_check.adequate,
                            normalized_cost=res.normalized_cost, f=res.frf.f, excess=excess, A_inv=A_inv,
                            scores=math.sqrt(2.0) * g.real, to_si=to_si,
                            random_scores=None if g_random is None else math.sqrt(2.0) * g_random.real,
                            line_info=_line_info(Jr, nf), extension=picked,
                            refits=[(label, refit(keep)) for label, keep in (("top left out", top), ("bottom left out", bottom))
                                    if 0 < np.sum(~keep) and np.sum(keep) > len(res.names)])
    if cov is None:
        return _replace(res, uncertainty=u)
    stddev = {n: (sd_new[n] if n in sd_new else v) for n, v in res.stddev.items()}
    torques = {n: (v, sd_new.get(n, s)) for n, (v, s) in res.torques.items()}
    d = np.sqrt(np.diag(cov))
    return _replace(res, stddev=stddev, torques=torques, cov=cov, correlation=cov / np.outer(d, d), uncertainty=u,
                    covariance=res.covariance + "+model-error")


def _select_extras(frf, R, start, estimate_lag, estimate_ground, *, fix, **kw) -> FitResult:
    """The fit with the lag and ``k_ground`` each kept only when the data call for it (None flags).

    First the model with neither undecided term; then, one at a time (lag first), the model with it
    added, started from the current fit. A term is kept when it lowers the cost by more than
    ``5 a`` (likelihood ratio ``2 dV > 10``, about p < 0.002 for one parameter; ``a`` the SML
    factor); the lag must also be determined to 50 % (its sign is barely identifiable).
    """
    fix = dict(fix or {})
    flags = {"lag": estimate_lag, "k_ground": estimate_ground}
    decided = {n: bool(v) for n, v in flags.items()}
    cur = fit_two_mass(frf, R, fix=fix, start=start, estimate_lag=decided["lag"], estimate_ground=decided["k_ground"], **kw)
    a_lr = sml_factors(frf.dof, len(frf.outputs))[0]
    for name in EXTRA_NAMES:
        if flags[name] is not None or name in fix:
            continue
        trial = {**decided, name: True}
        # nested in the current model and started at its optimum: a local fit suffices
        try:
            alt = fit_two_mass(frf, R, fix=fix, start=cur, estimate_lag=trial["lag"], estimate_ground=trial["k_ground"],
                               **{**kw, "multistart": False})
        except ConvergenceError:
            continue
        determined = name != "lag" or 0 < alt.stddev.get("lag", math.inf) < 0.5 * alt.lag
        if cur.cost - alt.cost > 5.0 * a_lr and determined:
            cur, decided = alt, trial
    return cur


# --------------------------------------------------------------------------- synthetic data
def synthetic_frf(
    params: TwoMassParams,
    f_hz,
    outputs=("theta_m", "theta_l"),
    snr_db: float = 40.0,
    periods: int | None = 10,
    common: float = 0.5,
    rng: np.random.Generator | None = None,
) -> tuple[FRFData, np.ndarray]:
    """FRF data of the model with correlated complex Gaussian noise, for Monte Carlo studies.

    The error of the averaged FRF at each line has the covariance
    ``C = 10^(-snr/10) (common g g^H + (1 - common) diag |g|^2)`` (``g`` the true FRF vector):
    a part common to all outputs, like torque ripple, and independent sensor noise; the line SNR
    is ``snr_db`` on every output. With ``periods = M`` the data are the mean of ``M`` noisy
    periods and ``cov`` their sample covariance / M (``dof = M - 1``); with None the true ``C``.

    Returns
    -------
    (FRFData, true_cov) with ``true_cov`` of shape (nf, ny, ny).
    """
    rng = np.random.default_rng() if rng is None else rng
    f_hz = np.asarray(f_hz, dtype=float)
    g = model_frf(params.as_dict(), params.R, f_hz, outputs)
    var = 10.0 ** (-snr_db / 10.0)
    C = var * (common * g[:, :, None] * np.conj(g[:, None, :]) + (1 - common) * np.einsum("ki,ij->kij", np.abs(g) ** 2, np.eye(len(outputs))))
    L = np.linalg.cholesky(C)
    nf, ny = g.shape
    if periods is None:
        z = (rng.standard_normal((nf, ny)) + 1j * rng.standard_normal((nf, ny))) / np.sqrt(2)
        G = g + np.einsum("kij,kj->ki", L, z)
        return FRFData(f=f_hz, outputs=tuple(outputs), G=G, cov=C, dof=None, meta={"R": params.R}), C
    M = int(periods)
    z = (rng.standard_normal((M, nf, ny)) + 1j * rng.standard_normal((M, nf, ny))) / np.sqrt(2)
    Gp = g[None] + np.sqrt(M) * np.einsum("kij,mkj->mki", L, z)
    G = Gp.mean(axis=0)
    d = Gp - G[None]
    S = np.einsum("mki,mkj->kij", d, np.conj(d)) / (M - 1) / M
    return FRFData(f=f_hz, outputs=tuple(outputs), G=G, cov=S, dof=M - 1, meta={"R": params.R}), C


def refit_from(frf: FRFData, R: float, previous: FitResult, **kw) -> FitResult:
    """Fit of related data (friction now in the model) from the previous optimum; the automatic
    multi-start only if that local fit fails (a start this close makes it redundant)."""
    try:
        return fit_two_mass(frf, R, start=previous, multistart=False, **kw)
    except ConvergenceError:
        return fit_two_mass(frf, R, start=previous, **kw)
