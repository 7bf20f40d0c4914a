"""The fit of multisine logs: FRF, friction, torque terms, scans and the final fit in order.

:func:`fit_logs` estimates the FRF of the logs and the motor and load friction, fits the model with
the friction and cogging torques, runs the Stribeck and cogging scans, refits with the exact torque
terms, attaches the friction to the result and reports the uncertainty with model error where the
residual test fails (:func:`sysid.frf_fit.with_model_error`).
"""

from __future__ import annotations

from dataclasses import replace as _replace

from .conventions import logs_notes
from .errors import ConvergenceError, InputError
from .fit_result import FitResult
from .frf_fit import fit_two_mass, refit_from, with_model_error
from .friction import CoulombEstimate, fitted_friction, friction_estimate, friction_skipped
from .log_frf import fill_dropped_periodic, frf_from_logs
from .nonperiodic import nonperiodic_notes
from .scans import run_cogging_scan, run_stribeck_scan
from .torque_terms import build_torque_terms, cogging_spec, dropped_per_log, exact_terms, friction_spec, realization_rows

__all__ = [
    "fit_logs",
]


def fit_logs(
    logs,
    R: float,
    fix: dict | None = None,
    estimate_delay: bool = True,
    friction: bool = True,
    estimate_lag: bool | None = None,
    estimate_ground: bool | None = None,
    cogging_orders=(),
    scan_cogging: bool = True,
    model_error: bool = True,
    **frf_options,
) -> FitResult:
    """FRFs from multisine logs (:func:`sysid.log_frf.frf_from_logs`) and the grey-box fit.

    With ``friction`` (default) and periodic logs with a torque sensor, the friction of each side
    (Coulomb, and Stribeck when the data call for it) is estimated after a first fit
    (:func:`friction_estimate`, with that fit's actuator) and, when significant, enters the final
    fit as a torque of known shape (:class:`TorqueTerm`): the FRFs of its basis signals from the
    motor torque are measured from the log, and its coefficients are fitted with the other
    parameters, started at the regression's values. The measured FRFs carry the realization's
    own nonlinear pattern, which pins the friction down far better than the regression (on the
    cobot joint 4 times, on the paper bench 2.5 times) and separates it from the viscous damping.
    Without it, the best linear approximation of a plant with Coulomb friction shows the friction
    as extra viscous damping ``F_c sqrt(2/pi) / sigma_omega``. ``cogging_orders`` (per motor
    revolution, from the motor's data sheet) add cogging torques ``a sin(n theta_M) + b cos(n
    theta_M)`` the same way. With ``scan_cogging`` (default) further cogging orders are looked
    for in the data (:func:`run_cogging_scan`: orders up to :data:`COGGING_SCAN_MAX` of which the
    motor travels :data:`COGGING_SCAN_PERIODS` periods). A Stribeck term of each modelled
    friction side is tried in the FRF fit (:func:`run_stribeck_scan`), where friction is better
    determined than in the regression, and its velocity is fitted there.

    Parameters
    ----------
    logs : sequence of sysid.logs.Log
    R, fix, estimate_delay, estimate_lag, estimate_ground : see :func:`fit_two_mass`; the lag and
        ``k_ground`` are decided (None) on the first fit, and what it left out is tried again in
        the final fit.
    friction : bool
    cogging_orders : sequence of int
    scan_cogging : bool
    model_error : bool
        Report the uncertainty with the model error included when the residual test fails
        (:func:`with_model_error`).
    **frf_options : passed to :func:`sysid.log_frf.frf_from_logs`.
    """
    logs = list(logs)
    orders = tuple(int(n) for n in cogging_orders)
    if any(n < 1 for n in orders):
        raise InputError(f"cogging orders {list(orders)}: expected positive integers (per motor revolution)")
    # a non-periodic log's LPM holds the measured motor friction out (sysid.nonperiodic.frf_lpm)
    frf_options = dict(frf_options)
    frf_options.setdefault("measured_friction", bool(friction))
    frf = frf_from_logs(logs, **frf_options)
    notes = list(logs_notes(logs, R, frf)) + nonperiodic_notes(frf)
    if friction and not frf.meta.get("measured_friction"):  # held out of the FRF instead: its note says so
        notes += [f"friction not estimated: {why}" for why in dict.fromkeys(friction_skipped(logs)) if why]
    try:
        result = _fit_logs(logs, frf, R, fix, estimate_delay, friction, estimate_lag, estimate_ground, orders,
                           scan_cogging, frf_options)
    except ConvergenceError as exc:
        # the remarks that explain a failed fit: the signs, or a log that is no identification log
        why = [n for n in notes if "sign: " in n or "closed-loop log" in n]
        if not why:
            raise
        raise ConvergenceError(f"{exc}; {'; '.join(why)}") from None
    if model_error:
        result = with_model_error(result)
    return _replace(result, warnings=notes + list(result.warnings))


def _fit_logs(logs, frf, R, fix, estimate_delay, friction, estimate_lag, estimate_ground, orders, scan_cogging,
              frf_options) -> FitResult:
    """:func:`fit_logs` after the FRF: the first fit, the torque terms and the final fit."""
    # the time-domain signals below (friction, cogging) see the dropped samples as the FRF filled them
    logs = fill_dropped_periodic(logs, frf)
    # with torques to model, the first fit's cost carries them: it is improbable for every log with
    # friction, and a multi-start would screen starts for nothing (on the logs of the benchmarks
    # it found the local optimum again, at 4-5 times the cost); the multi-start is decided once
    # the torques are in the model (below)
    torques = bool(friction or orders or scan_cogging)
    first = fit_two_mass(frf, R, fix=fix, estimate_delay=estimate_delay, estimate_lag=estimate_lag,
                         estimate_ground=estimate_ground, multistart=not torques)
    if not torques:
        return first
    # the final fit keeps what the first kept and tries again what it left out: strong friction,
    # not yet modelled in the first fit, can hide the lag from the likelihood ratio (a cobot log
    # kept no lag and had J_M 0.2 % high)
    extras = {f"estimate_{k}": flag if flag is not None else (True if name in first.names else None)
              for k, name, flag in (("lag", "lag", estimate_lag), ("ground", "k_ground", estimate_ground))}
    motor = load = None
    if friction:
        f_max = [min(float(frf.f[-1]), 0.2 / lg.dt) for lg in logs]
        dropped = dropped_per_log(frf, len(logs))
        motor = friction_estimate(logs, R, first.params.delay, f_max=f_max, lag=first.lag, transient=dropped)
        load = friction_estimate(logs, R, 0.0, f_max=f_max, side="load", transient=dropped)
    modelled = [e for e in (motor, load) if e is not None and e.significant]
    specs = [friction_spec(logs, e, float(frf.f[-1]), first.params) for e in modelled] + ([cogging_spec(logs, orders)] if orders else [])
    # the estimator's rows of each realization's record, shared by every torque term measured below
    cogging_scanned = scan_cogging and all("theta_m" in lg.data for lg in logs)
    rows = realization_rows(logs, frf) if specs or cogging_scanned else None
    terms = build_torque_terms(logs, specs, frf, frf_options, rows=rows) if specs else []
    del specs  # their whole-log basis signals are measured: not kept through the refits and scans
    if orders and not terms:
        raise InputError("cogging: the logs' FRF grids differ; model cogging on logs of one experiment design")
    # from the first fit, and from the data-driven starts as well where the cost is still improbable
    if terms:
        result = fit_two_mass(frf, R, start=first, fix=fix, estimate_delay=estimate_delay, friction=terms, **extras)
    else:
        result = fit_two_mass(frf, R, start=first, fix=fix, estimate_delay=estimate_delay,
                              estimate_lag="lag" in first.names, estimate_ground="k_ground" in first.names)
    # further terms, each decided in the FRF fit by a robust score test, then a refit that must
    # determine it; the refits keep the lag and ground decisions made so far
    kw = {"fix": fix, "estimate_delay": estimate_delay,
          "estimate_lag": "lag" in result.names, "estimate_ground": "k_ground" in result.names}
    if modelled and terms:
        result, modelled, terms = run_stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, rows=rows, **kw)
    scan = {}
    if cogging_scanned:
        # each scan sees the other's term unmodelled: a Stribeck bump can pass for cogging and
        # cogging can hide a Stribeck term, so the Stribeck scan goes first and again after cogging is found
        result, terms, scan = run_cogging_scan(logs, frf, frf_options, R, result, terms, orders, rows=rows, **kw)
        if scan.get("found") and modelled:
            result, modelled, terms = run_stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, rows=rows, **kw)
    if any(idx.shape[1] > 1 for t in result.torque_terms for _fu, idx, _A in t.groups):
        # the decisions were made with the torques' FRFs at the lines; the last fit has them on the bins
        result = refit_from(frf, R, result, friction=exact_terms(result), **kw)
    if scan:
        result = _replace(result, cogging_scan=scan, method=result.method + ("+cogging-scan" if scan["found"] else ""))
    for est in (motor, load):
        if est is not None:
            kept = [m for m in modelled if m.side == est.side]
            fitted = bool(kept) and bool(terms)
            result = _attach(result, fitted_friction(kept[0], result.torques) if fitted else est)
    return result


def _attach(res: FitResult, est: CoulombEstimate) -> FitResult:
    """Attach a friction estimate (``compensated``: modelled in the fit, ``+coulomb`` in the method)."""
    field_name = "friction" if est.side == "motor" else "friction_load"
    if not est.compensated:
        return _replace(res, **{field_name: est})
    tag = "+coulomb" if est.side == "motor" else "+coulomb-load"
    method = res.method if tag in res.method else res.method + tag
    return _replace(res, method=method, **{field_name: est})
