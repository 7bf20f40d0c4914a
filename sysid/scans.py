"""The cogging and Stribeck scans of a fit of logs: which torque terms the data call for.

The cogging scan ranks the orders the motor travels several periods of by a robust score test
and keeps those whose refit clears the threshold; the Stribeck scan ranks a Stribeck term on a
grid of velocities the same way, refines the velocity in the FRF fit and keeps the term when its
t-value calls for it.
"""

from __future__ import annotations

import math
from dataclasses import replace as _replace

import numpy as np

from .errors import ConvergenceError
from .fit_result import FitResult
from .frf_data import FRFData
from .frf_fit import refit_from
from .friction import (
    CoulombEstimate, STRIBECK_SUPPORT, STRIBECK_T, kinked_velocities, sample_velocity, sign_triangle_mean,
    stribeck_pair, stribeck_shapes, triangle_mean,
)
from .log_frf import steady_records
from .torque_terms import (TorqueSpec, TorqueTerm, basis_columns, build_torque_terms, cogging_spec, log_counts,
                           realization_rows)

__all__ = [
    "COGGING_SCAN_MAX",
    "COGGING_SCAN_P",
    "COGGING_SCAN_TERMS",
    "COGGING_SCAN_PERIODS",
    "cogging_scan_text",
    "STRIBECK_SCAN_GRID",
    "STRIBECK_SCORE_T",
    "STRIBECK_PRE_T",
    "STRIBECK_REFINE_STEPS",
    "STRIBECK_REFINE_TOL",
]
#: Stribeck velocities the FRF fit's scan ranks, relative to the velocity rms (a factor 1.8 apart).
STRIBECK_SCAN_GRID = tuple(float(v) for v in np.geomspace(0.003, 1.0, 11))
#: Robust score statistic (as a t-value) at which the best velocity is refitted (the refit's
#: t-value then decides): the score at dF = 0 is weaker evidence than the refit's t.
STRIBECK_SCORE_T = 3.0
#: t-value of a Stribeck candidate's height at its grid velocity (the estimator's FRFs) below which
#: its velocity is not refined (the refinement's t-value decides, at STRIBECK_T).
STRIBECK_PRE_T = 3.5
#: Gauss-Newton steps on ``ln v_s`` (:func:`_stribeck_refine`), and the step that counts as converged.
STRIBECK_REFINE_STEPS = 4
STRIBECK_REFINE_TOL = 0.02


#: Highest cogging order (per motor revolution) the automatic scan tries.
COGGING_SCAN_MAX = 24
#: Family-wise false-alarm probability of the cogging scan (over all orders tried).
COGGING_SCAN_P = 0.002
#: At most this many cogging orders are added by the scan.
COGGING_SCAN_TERMS = 3
#: Cogging periods the motor must travel (over its angle range) for an order to be scanned: over
#: less, ``sin``/``cos(n theta_M)`` are a smooth local function of the angle, any
#: position-dependent torque (a spring to ground and its curvature) rather than cogging.
COGGING_SCAN_PERIODS = 3


def cogging_scan_text(scan: dict) -> str:
    """One line on the fit's cogging scan (``[fit] cogging_scan``): orders tried and found."""
    rng = scan.get("motor_range")
    where = f" (motor range {rng:.3g} rad)" if isinstance(rng, (int, float)) else ""
    if not scan.get("tried"):
        return (f"cogging scan: no order up to {COGGING_SCAN_MAX} per motor revolution has {COGGING_SCAN_PERIODS} periods "
                f"in the motor's range{where}; cogging there acts as the ground stiffness")
    found = ", ".join(str(n) for n in scan.get("found") or []) or "none"
    return f"cogging scan: orders {scan['tried'][0]}-{scan['tried'][-1]} per motor revolution tried{where}, found: {found}"


def _score_stats(result: FitResult, cands) -> tuple[np.ndarray, list]:
    """Heteroscedasticity-robust score (Lagrange multiplier) statistic of each candidate
    :class:`TorqueTerm`, chi2 with the term's coefficient count under the fitted model.

    The term's whitened columns ``Z`` are made orthogonal to the Jacobian (``Z~``); with the
    residual ``r`` at the optimum, the score is ``s = sum_k g_k``, ``g_k = Z~_k^T r_k`` over the
    lines ``k``, and the statistic ``s^T (sum_k g_k g_k^T)^-1 s`` (Wooldridge's robust LM test):
    valid whatever each line's error level, so distortion beyond the noise weights does not
    pass for a term. Also returns each term's coefficients to first order.
    """
    prob, x = result.problem
    J = prob.jac(x)
    r = prob.residual(x)
    Q, _ = np.linalg.qr(J)
    v = prob.values(x)
    nf, ny = prob.WG.shape
    half = nf * ny
    rr, ri = r[:half].reshape(nf, ny), r[half:].reshape(nf, ny)
    stats, coefs = [], []
    for t in cands:
        T = t.columns(v, prob.R, prob.outputs)
        Z = np.stack([prob._stack(np.einsum("kij,kj->ki", prob.Linv, T[:, :, b])) for b in range(T.shape[2])], axis=1)
        Z = Z - Q @ (Q.T @ Z)
        g = (np.einsum("kip,ki->kp", Z[:half].reshape(nf, ny, -1), rr)
             + np.einsum("kip,ki->kp", Z[half:].reshape(nf, ny, -1), ri))
        sc = g.sum(axis=0)
        try:
            stats.append(float(sc @ np.linalg.solve(g.T @ g, sc)))
            # the coefficients to first order: the term is -P H c on the motor (+ on the load)
            coefs.append((1.0 if t.side == "load" else -1.0) * np.linalg.solve(Z.T @ Z, sc))
        except np.linalg.LinAlgError:  # a signal that is zero at every line (a shape the motion never reaches)
            stats.append(0.0)
            coefs.append(np.zeros(Z.shape[1]))
    return np.array(stats), coefs


def _wald(result: FitResult, names) -> float:
    """Wald statistic of the fitted coefficients ``names`` against zero (the fit's covariance)."""
    idx = [result.names.index(n) for n in names]
    c = np.array([result.torques[n][0] for n in names])
    return float(c @ np.linalg.solve(result.cov[np.ix_(idx, idx)], c))


#: Samples per piece in which :func:`_quick_frf` evaluates signals given as functions.
QUICK_CHUNK = 1 << 19


def _quick_frf(logs, frf: FRFData, signals) -> np.ndarray | None:
    """FRFs (nf, ns) from ``tau_m`` to extra signals of the logs, at ``frf``'s lines, on its
    realizations and steady periods: period averages, their DFT at the lines over that of
    ``tau_m``, averaged over the realizations (no leakage or noise estimate: for ranking
    candidates). ``signals[k]`` belongs to ``logs[k]``: an array (ns, n_k), rows the signals, or a
    function of sample indices giving the signals there (ns, len); a function is evaluated a few
    periods at a time (:data:`QUICK_CHUNK` samples) and only on the steady periods, so that the
    memory is that of a piece, not of ``ns`` signals over the whole log. None when ``frf`` is not
    a periodic estimate of these logs."""
    m = frf.meta if isinstance(frf.meta, dict) else {}
    counts = log_counts(m, len(logs))
    if counts is None:
        return None
    n_per, lines = int(m["samples_per_period"]), np.asarray(m["lines"], dtype=int)
    H = []
    for k, _a, _steady, rows in steady_records(m, len(logs)):
        u = logs[k].signal("tau_m")[rows].reshape(-1, n_per).mean(axis=0)
        if callable(signals[k]):
            periods = rows.reshape(-1, n_per)
            step = max(1, QUICK_CHUNK // n_per)
            x = None
            for i in range(0, len(periods), step):
                part = signals[k](periods[i : i + step].ravel())
                part = part.reshape(part.shape[0], -1, n_per).sum(axis=1)
                x = part if x is None else x + part
            x = x / len(periods)
        else:
            x = signals[k][:, rows].reshape(signals[k].shape[0], -1, n_per).mean(axis=1)
        H.append((np.fft.rfft(x, axis=-1)[:, lines] / np.fft.rfft(u)[lines]).T)
    return np.mean(H, axis=0)


def run_cogging_scan(logs, frf, frf_options, R, result, terms, orders, rows=None, **kw):
    """Cogging torques found in the data: orders ``n`` (per motor revolution, up to
    :data:`COGGING_SCAN_MAX`) of which the motor travels :data:`COGGING_SCAN_PERIODS` periods in
    every log, ranked by a robust score test (:func:`_score_stats`) on quick FRFs of
    ``sin``/``cos(n theta_M)``; the best is refitted with its measured FRFs and kept when its
    Wald statistic clears the same threshold (chi2(2) at :data:`COGGING_SCAN_P` over all orders
    tried), up to :data:`COGGING_SCAN_TERMS` orders. ``rows``: the fit's
    :func:`sysid.torque_terms.realization_rows` (computed here when None)."""
    span = min(float(np.ptp(lg.signal("theta_m"))) for lg in logs)
    n_min = max(1, math.ceil(COGGING_SCAN_PERIODS * 2 * math.pi / span)) if span > 0 else COGGING_SCAN_MAX + 1
    cands = [n for n in range(n_min, COGGING_SCAN_MAX + 1) if n not in orders]
    none = {"tried": [], "found": [], "motor_range": span}
    if not cands:
        return result, terms, none
    Hq = _quick_frf(logs, frf, [lambda rows, th=lg.signal("theta_m"): _harmonics(th[rows], cands) for lg in logs])
    if Hq is None:
        return result, terms, {}
    threshold = 2.0 * math.log(len(cands) / COGGING_SCAN_P)  # chi2(2) tail exp(-x / 2), Bonferroni
    found = []
    while len(found) < COGGING_SCAN_TERMS and len(found) < len(cands):
        left = [i for i, n in enumerate(cands) if n not in found]
        stats, _ = _score_stats(result, [TorqueTerm.at_lines("motor", (), np.zeros(2), frf.f, Hq[:, 2 * i : 2 * i + 2]) for i in left])
        best = int(np.argmax(stats))
        if stats[best] <= threshold:
            break
        n = cands[left[best]]
        new = build_torque_terms(logs, [cogging_spec(logs, (n,))], frf, frf_options, rows=rows)
        if not new:
            break
        try:
            alt = refit_from(frf, R, result, friction=list(terms) + new, **kw)
        except ConvergenceError:
            break
        if _wald(alt, new[0].names) <= threshold:
            break
        result, terms = alt, list(terms) + new
        found.append(n)
    return result, terms, {"tried": cands, "found": sorted(found), "motor_range": span}


def run_stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, rows=None, **kw):
    """Stribeck terms decided in the FRF fit, where friction is far better determined than in
    the regression (on the cobot joint its Coulomb level 15 times).

    For each modelled side without one, ``v_s`` on :data:`STRIBECK_SCAN_GRID` times the velocity
    rms is ranked by a robust score test on quick FRFs of the shape; the best, when its statistic
    exceeds ``STRIBECK_SCORE_T^2``, is refitted, its velocity refined in the fit
    (:func:`_stribeck_refine`, on the estimator's FRFs at the end), and the term kept at a t-value
    above :data:`STRIBECK_T` with ``dF > 0``. A term already modelled (from the regression's coarse grid) has its velocity
    refined the same way. The score test only picks what to refit: the refit's t-value decides.
    ``rows``: the fit's :func:`sysid.torque_terms.realization_rows` (computed once when None).
    """
    if rows is None:
        rows = realization_rows(logs, frf)
    modelled = list(modelled)
    for i, est in enumerate(list(modelled)):
        if est.sigma_omega <= 0:
            continue
        if est.stribeck_velocity > 0:
            try:
                result, terms, modelled[i], _ = _stribeck_refine(logs, frf, frf_options, R, result, terms, est,
                                                                 rows=rows, **kw)
            except ConvergenceError:
                pass
            continue
        cands = [_replace(est, stribeck_velocity=rel * est.sigma_omega, stribeck=0.0) for rel in STRIBECK_SCAN_GRID]
        angle = "theta_m" if est.side == "motor" else "theta_l"
        velocities = [c.stribeck_velocity for c in cands]
        omegas = [sample_velocity(lg.signal(angle), lg.dt, frf.f[-1]) for lg in logs]
        buffer = [None]  # the pieces' shapes into one array, reused (the quick FRF keeps only their sums)

        def shapes(rows, om):
            buffer[0] = stribeck_shapes(om[rows], velocities, out=buffer[0])
            return buffer[0]

        Hq = _quick_frf(logs, frf, [lambda rows, om=om: shapes(rows, om) for om in omegas])
        del omegas  # a whole-log velocity per log: not kept through the candidate's refits below
        if Hq is None:
            continue
        stats, coefs = _score_stats(result, [TorqueTerm.at_lines(est.side, (), np.zeros(1), frf.f, Hq[:, j : j + 1]) for j in range(len(cands))])
        stats = np.where([c[0] > 0 for c in coefs], stats, 0.0)  # a static friction above Coulomb: dF > 0
        j = int(np.argmax(stats))
        if stats[j] <= STRIBECK_SCORE_T**2:
            continue
        # the candidate measured at its grid velocity (the estimator's FRFs): where its height's
        # t-value there stays below STRIBECK_PRE_T, the refinement is not tried (over 60 cobot logs
        # it raised the t-value of candidates below 4.5 by 1.7 at most, and none below 3.5 reached 5)
        cand = cands[j]
        try:
            measured = _stribeck_basis(logs, frf, frf_options, cand, result.torques[est.names[0]][0], 0.0,
                                       cand.stribeck_velocity, result.params, rows=rows, derivative=False)
            friction = [TorqueTerm(est.side, cand.names, np.append([result.torques[n][0] for n in t.names], 0.0),
                                   measured.head(2)) if t.names == est.names else t for t in terms]
            alt = refit_from(frf, R, result, friction=friction, **kw)
            dF, sd = alt.torques[cand.names[1]]
            if not dF > STRIBECK_PRE_T * sd:
                continue
            refined = _stribeck_refine(logs, frf, frf_options, R, alt, friction, cand, trial_only=True, rows=rows, **kw)
        except ConvergenceError:
            continue
        if refined is None:
            continue
        alt, friction, cand, t_value = refined
        if t_value > STRIBECK_T:
            result, modelled[i], terms = alt, cand, friction
    return result, modelled, terms


def _stribeck_refine(logs, frf, frf_options, R, result, terms, est: CoulombEstimate, trial_only: bool = False,
                     rows=None, **kw):
    """The Stribeck velocity of ``est``'s term fitted in the FRF fit (Gauss-Newton in ``ln v_s``).

    The model is linear in ``dF`` but not in ``v_s``; a grid point can be a factor 1.8 off, and
    the shape's error then biases ``F_c`` and ``D_M`` by a realization-dependent amount the
    covariance cannot see (on the cobot bench D_M's 95 % intervals covered 86 %). Each step adds
    the measured FRF of the shape's derivative, ``d/d ln v_s``, whose fitted coefficient ``g``
    (named ``stribeck_m_dlnv``, N m) gives the step ``g / dF``. The final fit keeps that term at
    the refined velocity, where ``g ~ 0``: the velocity's stddev is ``v_s sd(g) / dF`` and its
    uncertainty is in the covariance of the other parameters. Returns the fit, the terms, the
    friction estimate with the refined ``v_s`` and the t-value of ``dF`` at that ``v_s``; with
    ``trial_only`` (a candidate), None as soon as ``dF`` falls to zero or below.
    """
    side = est.side
    k = next(i for i, t in enumerate(terms) if t.names[:2] == est.names)
    name_dv = est.names[1] + "_dlnv"
    v = est.stribeck_velocity
    coulomb = result.torques[est.names[0]][0]
    dF_now = result.torques[est.names[1]][0] if est.names[1] in result.torques else est.stribeck
    kinks, omegas = kinked_velocities(logs, frf, est, coulomb, dF_now, v, result.params)
    fs = float(frf.meta.get("fs", 1.0 / logs[0].dt)) if isinstance(frf.meta, dict) else 1.0 / logs[0].dt

    def signals(v: float):
        """Per log the shape and its derivative (n, 2)."""
        return [triangle_mean(lambda w: stribeck_pair(w, v), om, kink=kn, support=STRIBECK_SUPPORT * v).T
                for om, kn in zip(omegas, kinks)]

    def with_shape(new: TorqueTerm, derivative: bool, measured: bool = False):
        """The friction term with ``new``'s shape (and derivative) and the current Coulomb basis,
        or (``measured``) ``new``'s Coulomb basis, shape and derivative."""
        names = est.names[1:] + ((name_dv,) if derivative else ())
        t = terms[k]
        coef = np.append([result.torques[n][0] for n in est.names], np.zeros(len(names) - 1))
        groups = new.head(1 + len(names)) if measured else t.head(1) + new.head(len(names))
        return terms[:k] + [TorqueTerm(side, t.names[:1] + names, coef, groups)] + terms[k + 1 :]

    # the steps on quick FRFs of the shapes (period averages: the step's direction needs no
    # leakage or noise estimate), the decision and the final fit on the estimator's FRFs
    for _ in range(STRIBECK_REFINE_STEPS):
        Hq = _quick_frf(logs, frf, [sig.T for sig in signals(v)])
        if Hq is None:
            break
        try:
            quick = TorqueTerm.at_lines(side, (), (), frf.f, Hq / np.sinc(frf.f / fs)[:, None] ** 2)
            trial = refit_from(frf, R, result, friction=with_shape(quick, True), **kw)
        except ConvergenceError:  # shape and derivative not separable (a velocity the motion hardly reaches)
            if trial_only:
                return None
            break
        dF, g = trial.torques[est.names[1]][0], trial.torques[name_dv][0]
        dF_now = dF
        if dF <= 0:
            if trial_only:
                return None  # no static friction above Coulomb there: the one-sided test rejects
            break
        step = float(np.clip(g / dF, -1.0, 1.0))
        v *= math.exp(step)
        if abs(step) < STRIBECK_REFINE_TOL:
            break
    omegas.clear()  # the quick steps' velocities freed: _stribeck_basis places its own crossings
    # measured at the refined velocity, the crossings placed with the fitted height
    basis = _stribeck_basis(logs, frf, frf_options, est, coulomb, dF_now, v, result.params, rows=rows)
    # whether there is a Stribeck term at all is judged at the refined v_s, its height's t-value
    # with v_s given (under dF = 0 the velocity does not exist; the grid scan's threshold covers
    # having picked the best one)
    cond = refit_from(frf, R, result, friction=with_shape(basis, False, measured=True), **kw)
    dF, sd = cond.torques[est.names[1]]
    t_value = dF / sd if sd > 0 else 0.0
    if trial_only and not t_value > STRIBECK_T:
        return None  # a candidate the decision rejects
    # the final fit keeps the derivative (its coefficient ~0 at the refined v_s), so that the
    # velocity's uncertainty is in the covariance: without it dF's stddev was a third of its
    # spread on the strong-bump bench (dF and v_s are strongly correlated)
    friction = with_shape(basis, True, measured=True)
    final = refit_from(frf, R, result, friction=friction, **kw)
    dF, (g, sd_g) = final.torques[est.names[1]][0], final.torques[name_dv]
    if dF > 0:
        v *= math.exp(float(np.clip(g / dF, -1.0, 1.0)))
    refined = _replace(est, stribeck_velocity=v, stribeck_velocity_stddev=v * sd_g / dF if dF > 0 else 0.0)
    return final, friction, refined, t_value


def _stribeck_basis(logs, frf: FRFData, frf_options: dict, est: CoulombEstimate, coulomb: float, dF: float, v: float,
                    params, rows=None, derivative: bool = True) -> TorqueTerm:
    """The Coulomb basis, the Stribeck shape of velocity ``v`` and (``derivative``) its ``d/d ln v``,
    measured as the estimator of ``frf`` measures the outputs (:func:`build_torque_terms`), the
    crossings placed with the kink of ``coulomb`` and ``dF``: the velocity's slope changes by ``2 (F_c
    + dF) dt / J`` there, and crossings placed with the Coulomb kink alone (a candidate starts at dF
    = 0) left J_M 0.3 stddev high on the cobot bench. Without ``derivative`` (a candidate's test,
    which uses the first two alone) the same two bases, bit for bit, at two thirds of the cost."""
    kinks, omegas = kinked_velocities(logs, frf, est, coulomb, dF, v, params)
    names = est.names + ((est.names[1] + "_dlnv",) if derivative else ())
    rows_of_pair = slice(None) if derivative else slice(0, 1)
    signals = [basis_columns(sign_triangle_mean(om, kn),
                             triangle_mean(lambda w: stribeck_pair(w, v)[rows_of_pair], om, kink=kn,
                                           support=STRIBECK_SUPPORT * v))
               for om, kn in zip(omegas, kinks)]
    del omegas  # only the signals are measured
    nb = len(names)
    new = build_torque_terms(logs, [TorqueSpec(est.side, names, np.zeros(nb), signals, (True,) * nb)], frf,
                             frf_options, rows=rows)
    if not new:
        raise ConvergenceError("Stribeck velocity: the logs' FRF grids differ")
    return new[0]


def _harmonics(theta: np.ndarray, orders) -> np.ndarray:
    """``sin(n theta)``, ``cos(n theta)`` for increasing ``orders``, rows (2 len(orders), n); the
    next order by the angle-addition rotation where orders are consecutive."""
    out = np.empty((2 * len(orders), len(theta)))
    c1, s1 = np.cos(theta), np.sin(theta)
    prev = None
    for i, n in enumerate(orders):
        sn, cn = out[2 * i], out[2 * i + 1]
        if prev is not None and n == prev + 1:
            ps, pc = out[2 * i - 2], out[2 * i - 1]
            np.multiply(ps, c1, out=sn)
            sn += pc * s1
            np.multiply(pc, c1, out=cn)
            cn -= ps * s1
        else:
            np.sin(n * theta, out=sn)
            np.cos(n * theta, out=cn)
        prev = n
    return out
