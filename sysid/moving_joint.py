"""Joint regression of a moving joint's torsion: elastic curve, kinematic error, friction, hysteresis.

On a joint that moves under gravity or a load, the measured torque and encoder torsion are

    y = tau0 + f(x - x0 - e(theta_M, theta_L)) + F_c sign(w) + F_v w + J a + (H / 2) b

with ``f`` the elastic curve (here a cubic B-spline, a stand-in for the models the stiffness
stage fits afterwards), ``e`` the kinematic error (:mod:`sysid.kinematic_error`), the
friction terms only when the torque comes from the motor current
(:mod:`sysid.current_friction`) with the motor's inertia ``J`` seen at the joint times the
joint acceleration ``a`` (the kinematic error makes the drive vibrate), ``b`` the branch of the torsion (+1 loading, -1
unloading) and ``H`` the hysteresis band. All are fitted together by nonlinear least
squares (Levenberg-Marquardt, ``F_c, F_v, J, H >= 0``); every log has its
own offsets. A load-side order of the kinematic error in phase with the torque a single
gravity pose produces is a function of the torsion itself and cannot be told from the
curve: only the part the data separate is fitted, and the result says so.

Units: angles and torsion [rad], torque [N m], joint velocity [rad/s], time [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import BSpline

from . import kinematic_error as ke
from .branches import detect_branches
from .current_friction import MIN_SPEED_RATIO, CurrentFriction, friction_columns, speed_spread
from .errors import InputError

__all__ = ["MotionLog", "MovingJointFit", "joint_motion", "fit_moving_joint"]

#: Samples slower than this fraction of the 95th-percentile speed are left out (stiction, reversals).
SLOW_FRACTION = 0.25
#: A load-side direction is fitted when at least this fraction of it is not explained by the other columns.
SEPARABLE = 0.1
#: Segments of the B-spline stand-in of the elastic curve.
SPLINE_SEGMENTS = 12
#: Samples the regression works on at most (every k-th sample, k kept below aliasing of the orders).
MAX_SAMPLES = 20000


@dataclass(frozen=True)
class MotionLog:
    """One log's signals for the joint regression.

    Attributes
    ----------
    x : ndarray
        Encoder torsion ``theta_M / R - theta_L`` [rad] (with its offset).
    y : ndarray
        Joint torque [N m] (with its offset).
    theta_m, theta_l : ndarray
        Motor and load angles [rad].
    dt : float
        Sample period [s].
    omega, alpha : ndarray
        Joint velocity [rad/s] and acceleration [rad/s^2] (Savitzky-Golay from theta_M / R).
    R : float
        Gear ratio.
    accel : ndarray or None
        Joint acceleration over a few samples [rad/s^2], resolving the vibration the kinematic
        error excites (for the motor's inertia in a current-based torque); None: ``alpha``.
    """

    x: np.ndarray
    y: np.ndarray
    theta_m: np.ndarray
    theta_l: np.ndarray
    dt: float
    omega: np.ndarray
    alpha: np.ndarray
    R: float
    accel: np.ndarray | None = None


def joint_motion(theta_m, R: float, dt: float, window: float = 0.1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Joint velocity, smoothed and fast acceleration [rad/s, rad/s^2] from the motor angle [rad].

    Quadratic Savitzky-Golay over ``window`` seconds for the velocity and the smoothed
    acceleration, over 5 samples for the fast one (the motor encoder resolves the joint R
    times finer than the load encoder).
    """
    q = np.asarray(theta_m, float) / R
    n = len(q)
    w = int(max(7, round(window / dt))) | 1
    w = min(w, n - 1 if n % 2 == 0 else n)
    if w < 5:
        g = np.gradient(q, dt)
        a = np.gradient(g, dt)
        return g, a, a
    from scipy.signal import savgol_filter  # here: scipy.signal's import costs a locked sweep's analysis 0.5 s

    return (savgol_filter(q, w, 2, deriv=1, delta=dt), savgol_filter(q, w, 2, deriv=2, delta=dt),
            savgol_filter(q, 5, 2, deriv=2, delta=dt))


@dataclass(frozen=True)
class MovingJointFit:
    """The regression's result.

    Attributes
    ----------
    kinematic_error : KinematicError
        Orders kept, coefficients, peak and rms [rad].
    friction : CurrentFriction or None
        Friction in a current-based torque (None for a torque sensor).
    hysteresis, hysteresis_stddev : float
        Band ``H`` [N m] between the torsion's branches (>= 0).
    corrected : list of (x, y, dt)
        Per log, the samples used, in time order: torsion without the kinematic error [rad]
        and torque without the friction [N m].
    used : list of ndarray of bool
        Per log, which samples were used (moving, not accelerating).
    residual_rms : float
        Rms residual of the regression [N m].
    notes : tuple of str
        What the data could not separate, and what follows.
    """

    kinematic_error: ke.KinematicError
    friction: CurrentFriction | None
    hysteresis: float
    hysteresis_stddev: float
    corrected: list
    used: list
    residual_rms: float
    notes: tuple = field(default_factory=tuple)


def _select(m: MotionLog) -> np.ndarray:
    """Samples of steady motion: faster than a quarter of the top speed, not in a speed change."""
    s = np.abs(m.omega)
    top = float(np.percentile(s, 95))
    fast = s > SLOW_FRACTION * top
    if fast.sum() < 10:
        return fast
    a = m.alpha[fast]
    sig = 1.4826 * float(np.median(np.abs(a - np.median(a))))
    return fast & (np.abs(m.alpha) < 4.0 * sig + 1e-12 * top)


def _spline(lo: float, hi: float):
    h = (hi - lo) / SPLINE_SEGMENTS
    knots = lo + h * np.arange(-3, SPLINE_SEGMENTS + 4)
    nb = SPLINE_SEGMENTS + 3
    return knots, nb, BSpline(knots, np.eye(nb), 3).derivative()


def _branch_sign(x: np.ndarray, dt: float) -> np.ndarray:
    """+1 / -1 / 0 branch of the torsion (zig-zag turning points of ``x``)."""
    try:
        return detect_branches(x, dt).label.astype(float)
    except InputError:  # a torsion that does not change: no branches
        return np.zeros(len(x))


def _smooth(x: np.ndarray, n: int) -> np.ndarray:
    n = int(max(1, min(n, len(x) // 4)))
    if n <= 1:
        return x
    k = np.ones(n) / n
    pad = np.concatenate([np.full(n, x[0]), x, np.full(n, x[-1])])
    return np.convolve(pad, k, mode="same")[n:-n]


class _Problem:
    """Columns and parameter layout of the regression over several logs."""

    def __init__(self, logs, used, orders, load_maps, friction_kind, branch):
        self.logs = logs
        self.orders = orders  # [(side, order)], motor ones first
        self.load_maps = load_maps  # {(side, order): (2, k) map from k free to (sin, cos)}
        self.friction_kind = friction_kind  # None, "coulomb" or "coulomb+viscous"
        self.x = np.concatenate([lg.x[u] for lg, u in zip(logs, used)])
        self.y = np.concatenate([lg.y[u] for lg, u in zip(logs, used)])
        self.which = np.concatenate([np.full(int(u.sum()), i) for i, u in enumerate(used)])
        thm = np.concatenate([lg.theta_m[u] for lg, u in zip(logs, used)])
        thl = np.concatenate([lg.theta_l[u] for lg, u in zip(logs, used)])
        self.theta_l = thl
        w = np.concatenate([lg.omega[u] for lg, u in zip(logs, used)])
        acc = np.concatenate([(lg.accel if lg.accel is not None else lg.alpha)[u] for lg, u in zip(logs, used)])
        self.b = np.concatenate([bb[u] for bb, u in zip(branch, used)])
        Phi = ke.fourier_columns(thm, thl, orders)
        maps = []
        for side, n in orders:
            maps.append(load_maps.get((side, n), np.eye(2)))
        self.maps = maps
        blocks = [Phi[:, 2 * i : 2 * i + 2] @ M for i, M in enumerate(maps)]
        self.Phi = np.column_stack(blocks) if blocks else np.zeros((len(self.x), 0))
        self.F = (np.column_stack([friction_columns(w, friction_kind == "coulomb+viscous"), acc]) if friction_kind
                  else np.zeros((len(self.x), 0)))
        lo, hi = np.percentile(self.x, [0.0, 100.0])
        pad = 0.05 * (hi - lo) + 1e-12
        self.knots, self.nb, self.dbasis = _spline(lo - pad, hi + pad)
        self.nlog = len(logs)
        nk = self.Phi.shape[1]
        nf = self.F.shape[1]
        self.sl = {
            "c": slice(0, self.nb),
            "a": slice(self.nb, self.nb + nk),
            "f": slice(self.nb + nk, self.nb + nk + nf),
            "h": slice(self.nb + nk + nf, self.nb + nk + nf + 1),
            "t0": slice(self.nb + nk + nf + 1, self.nb + nk + nf + self.nlog),
            "x0": slice(self.nb + nk + nf + self.nlog, self.nb + nk + nf + 2 * self.nlog - 1),
        }
        self.n_par = self.nb + nk + nf + 2 * self.nlog - 1
        self.lo_u, self.hi_u = float(self.knots[3]), float(self.knots[self.nb])  # the spline's base interval

    def u(self, p):
        x0 = np.concatenate([[0.0], p[self.sl["x0"]]])[self.which]
        return np.clip(self.x - x0 - self.Phi @ p[self.sl["a"]], self.lo_u, self.hi_u)

    def model(self, p):
        u = self.u(p)
        B = BSpline.design_matrix(u, self.knots, 3).toarray()
        t0 = np.concatenate([[0.0], p[self.sl["t0"]]])[self.which]
        m = B @ p[self.sl["c"]] + self.F @ p[self.sl["f"]] + 0.5 * p[self.sl["h"]][0] * self.b + t0
        return m, B, u

    def residual(self, p):
        return self.model(p)[0] - self.y

    def jac(self, p):
        m, B, u = self.model(p)
        g = self.dbasis(u) @ p[self.sl["c"]]
        J = np.empty((len(u), self.n_par))
        J[:, self.sl["c"]] = B
        J[:, self.sl["a"]] = -g[:, None] * self.Phi
        J[:, self.sl["f"]] = self.F
        J[:, self.sl["h"]] = 0.5 * self.b[:, None]
        for i in range(1, self.nlog):
            on = (self.which == i).astype(float)
            J[:, self.sl["t0"].start + i - 1] = on
            J[:, self.sl["x0"].start + i - 1] = -g * on
        return J

    def bounds(self):
        lo = np.full(self.n_par, -np.inf)
        lo[self.sl["f"]] = 0.0
        lo[self.sl["h"]] = 0.0
        return lo, np.full(self.n_par, np.inf)


def _inflation(r: np.ndarray, which: np.ndarray) -> float:
    """Variance inflation of a mean from correlated residuals: block-mean variance against white."""
    out = []
    for i in np.unique(which):
        ri = r[which == i]
        blk = int(max(1, len(ri) // 200))
        if blk < 2:
            continue
        nb = len(ri) // blk
        means = ri[: nb * blk].reshape(nb, blk).mean(axis=1)
        v = float(np.var(ri))
        if v > 0:
            out.append(float(np.var(means)) * blk / v)
    return float(max(1.0, np.mean(out))) if out else 1.0


def _solve(prob: _Problem, p0: np.ndarray, iterations: int = 40):
    """Levenberg-Marquardt on the normal equations of the column-scaled Jacobian, with the
    bounds (friction and band >= 0) by projection; returns (p, residual, covariance)."""
    lo, _ = prob.bounds()
    bounded = np.isfinite(lo)
    p = np.where(bounded, np.maximum(p0, 0.0), p0)
    r = prob.residual(p)
    cost = float(r @ r)
    lam = 1e-4
    J = prob.jac(p)
    for _ in range(iterations):
        d = np.sqrt(np.sum(J * J, axis=0))
        d[d == 0] = 1.0
        Js = J / d
        A = Js.T @ Js
        g = Js.T @ r
        improved = False
        for _ in range(12):
            M = A + lam * np.diag(np.diag(A)) + 1e-12 * np.eye(len(g))
            step = -np.linalg.solve(M, g) / d
            if not np.all(np.isfinite(step)):
                lam *= 4.0
                continue
            p_new = p + step
            p_new[bounded] = np.maximum(p_new[bounded], 0.0)
            r_new = prob.residual(p_new)
            c_new = float(r_new @ r_new)
            if c_new < cost:
                improved = True
                break
            lam *= 4.0
        if not improved:
            break
        done = cost - c_new <= 1e-8 * cost
        p, r, cost = p_new, r_new, c_new
        lam = max(lam / 3.0, 1e-9)
        J = prob.jac(p)
        if done:
            break
    s2 = cost / max(len(r) - prob.n_par, 1)
    d = np.sqrt(np.sum(J * J, axis=0))
    d[d == 0] = 1.0
    Js = J / d
    cov = np.linalg.pinv(Js.T @ Js, rcond=1e-12) / np.outer(d, d) * s2 * _inflation(r, prob.which)
    return p, r, cov


def _start(prob: _Problem) -> np.ndarray:
    """Linear start: curve, friction, band and torque offsets with no kinematic error."""
    p = np.zeros(prob.n_par)
    B = BSpline.design_matrix(np.clip(prob.x, prob.lo_u, prob.hi_u), prob.knots, 3).toarray()
    cols = [B, prob.F, 0.5 * prob.b[:, None]]
    for i in range(1, prob.nlog):
        cols.append((prob.which == i).astype(float)[:, None])
    A = np.column_stack(cols)
    coef, *_ = np.linalg.lstsq(A, prob.y, rcond=None)
    p[prob.sl["c"]] = coef[: prob.nb]
    k = prob.nb
    nf = prob.F.shape[1]
    p[prob.sl["f"]] = np.maximum(coef[k : k + nf], 0.0)
    p[prob.sl["h"]] = max(coef[k + nf], 0.0)
    p[prob.sl["t0"]] = coef[k + nf + 1 :]
    return p


def _load_maps(prob: _Problem, p: np.ndarray, load_orders) -> tuple[dict, list]:
    """For each load-side order, the directions (in sin/cos) the data separate from the rest."""
    maps, notes = {}, []
    u = prob.u(p)
    g = prob.dbasis(u) @ p[prob.sl["c"]]
    J = prob.jac(p)
    keep = np.ones(J.shape[1], bool)
    keep[prob.sl["a"]] = False
    others = J[:, keep]
    thm = np.zeros(len(u))
    for key in load_orders:
        L = -g[:, None] * ke.fourier_columns(thm, prob.theta_l, [key])
        coef, *_ = np.linalg.lstsq(others, L, rcond=None)
        Lr = L - others @ coef
        A = L.T @ L
        Bm = Lr.T @ Lr
        # generalized eigenproblem Bm v = lam A v: lam = the part of direction v the others leave
        w, V = np.linalg.eig(np.linalg.solve(A, Bm))
        w = np.real(w)
        V = np.real(V)
        ok = w >= SEPARABLE
        if ok.all():
            continue
        if not ok.any():
            maps[key] = np.zeros((2, 0))
            notes.append(f"the load-side order {key[1]:g} of the kinematic error cannot be told from the torsion "
                         "the load produces in this log: not fitted")
        else:
            v = V[:, ok]
            maps[key] = v / np.linalg.norm(v, axis=0)
            notes.append(f"the part of the load-side order {key[1]:g} of the kinematic error in phase with the torque "
                         "cannot be told from the torsion the load produces (a single gravity pose): it stays in the "
                         "curve; a second sweep at another pose of the proximal joints separates it")
    return maps, notes


def fit_moving_joint(
    logs: list[MotionLog],
    current: bool,
    kinematic: bool = True,
    motor_orders=ke.MOTOR_ORDERS,
    load_orders=ke.LOAD_ORDERS,
    quantum: float = 0.0,
) -> MovingJointFit:
    """Fit curve, kinematic error, friction (``current``) and hysteresis to moving-joint logs.

    Parameters
    ----------
    logs : list of MotionLog
        One entry per log (the same joint).
    current : bool
        The torque comes from the motor current: fit ``F_c sign(w) + F_v w``.
    kinematic : bool
        Estimate and remove the kinematic error (False: ``--no-kinematic-error``).
    motor_orders, load_orders : sequence of float
        Candidate orders per motor / load turn.
    quantum : float
        Torsion resolution of the encoders [rad]: smaller error amplitudes are not removed.
    """
    used = [_select(m) for m in logs]
    notes = []
    if sum(int(u.sum()) for u in used) < 500:
        raise InputError(f"only {sum(int(u.sum()) for u in used)} samples of steady motion; expected a slow sweep "
                         "through the joint's range (at least 500 samples faster than a quarter of the top speed)")
    # work on every k-th sample: the highest candidate order stays below 0.4 times the rate
    n_used = sum(int(u.sum()) for u in used)
    top = max((float(np.percentile(np.abs(m.omega[u]), 99)) * m.R * max(motor_orders) / (2 * math.pi) * m.dt
               for m, u in zip(logs, used) if u.any()), default=0.0)
    stride = int(max(1, min(n_used // MAX_SAMPLES, math.floor(0.4 / top) if top > 0 else n_used)))
    if stride > 1:
        for u in used:
            keep = np.zeros(len(u), bool)
            keep[::stride] = True
            u &= keep
    used_all = [_select(m) for m in logs]
    # friction: Coulomb always, viscous when the speeds vary enough
    fkind = None
    speeds = (float("nan"), float("nan"))
    w_all = np.concatenate([m.omega[u] for m, u in zip(logs, used)])
    if current and min(np.mean(w_all > 0), np.mean(w_all < 0)) < 0.05:
        current = False
        notes.append("the joint moved one way only: the friction in the current-based torque cannot be told from "
                     "the torque's offset and stays in it (sweep back and forth to separate it)")
    if current:
        speeds = speed_spread(w_all)
        fkind = "coulomb+viscous" if speeds[1] > MIN_SPEED_RATIO * speeds[0] else "coulomb"
        if fkind == "coulomb":
            notes.append(f"one sweep speed only ({speeds[0]:.3g}-{speeds[1]:.3g} rad/s): viscous and Coulomb friction "
                         "are not told apart; the friction is given as its level at that speed")
    # first branch labels from the torsion smoothed over about a motor turn (the motor-side error averages out)
    branch = []
    for m, u in zip(logs, used):
        sp = float(np.median(np.abs(m.omega[u]))) if u.any() else 0.0
        n_turn = int(round(2 * math.pi / (m.R * sp) / m.dt)) if sp > 0 else 1
        branch.append(_branch_sign(_smooth(m.x, 2 * n_turn), m.dt))
    orders = []
    decoys = []
    if kinematic:
        orders = [("motor", float(n)) for n in motor_orders]
        decoys = [("motor", float(n)) for n in ke.decoy_orders(motor_orders)]
    lorders = [("load", float(n)) for n in load_orders] if kinematic else []

    def build(ords, maps, br):
        return _Problem(logs, used, ords, maps, fkind, br)

    # start without the kinematic error, find which load-side directions are separable
    base = build([], {}, branch)
    p_base = _start(base)
    p_base, _, _ = _solve(base, p_base)
    maps, sep_notes = _load_maps(base, p_base, lorders) if lorders else ({}, [])
    cand = orders + decoys + [k for k in lorders if maps.get(k, np.eye(2)).shape[1] > 0]
    kerr = ke.KinematicError(estimated=False, reason="--no-kinematic-error" if not kinematic else "")
    final_orders: list = []
    if cand:
        prob = build(cand, maps, branch)
        p, _, cov = _solve(prob, _carry(prob, base, p_base))
        amps, sds = _amplitudes(prob, p, cov)
        cands = {k: amps[k] for k in orders}
        dec = {k: amps[k] for k in decoys}
        keep, level = ke.select_orders(cands, dec, floor=quantum)
        for k in lorders:
            if k in amps and amps[k] > 4.0 * sds[k] and amps[k] > quantum:
                keep.append(k)
        final_orders = [k for k in cand if k in keep]
        candidates = {f"{s} {n:g}": float(a) for (s, n), a in amps.items() if (s, n) not in decoys}
        notes += sep_notes
        kerr = ke.KinematicError(estimated=True, decoy_rms=level, candidates=candidates)
    # the final fit: kept orders, branches from the torsion without the kinematic error
    prob = build(final_orders, maps, branch)
    p, r, cov = _solve(prob, _carry(prob, base, p_base))
    for _ in range(2):
        e_all = [_evaluate(prob, p, m.theta_m, m.theta_l) for m in logs]
        branch = [_branch_sign(m.x - e, m.dt) for m, e in zip(logs, e_all)]
        prob = build(final_orders, maps, branch)
        p, r, cov = _solve(prob, p)
    terms = []
    if final_orders:
        amps, sds = _amplitudes(prob, p, cov)
        i = 0
        for (side, n), M in zip(prob.orders, prob.maps):
            k = M.shape[1]
            sc = M @ p[prob.sl["a"]][i : i + k]
            i += k
            terms.append(ke.KinematicErrorTerm(side=side, order=n, sin=float(sc[0]), cos=float(sc[1]),
                                               amplitude=float(amps[(side, n)]), amplitude_stddev=float(sds[(side, n)]),
                                               partial=M.shape[1] < 2,
                                               note="in-phase part not separable" if M.shape[1] < 2 else ""))
    if kinematic:
        kerr = ke.KinematicError(estimated=True, terms=tuple(terms), decoy_rms=kerr.decoy_rms,
                                 candidates=kerr.candidates,
                                 reason="" if terms else "no order beat the noise floor of the decoy orders")
        e_all = np.concatenate([kerr.evaluate(m.theta_m[u], m.theta_l[u]) for m, u in zip(logs, used)])
        if len(e_all):
            kerr = ke.KinematicError(estimated=True, terms=kerr.terms, peak=float(np.max(np.abs(e_all))),
                                     rms=float(np.sqrt(np.mean(e_all**2))), decoy_rms=kerr.decoy_rms,
                                     candidates=kerr.candidates, reason=kerr.reason)
    fr = None
    if current:
        f = p[prob.sl["f"]]
        fsd = np.sqrt(np.clip(np.diag(cov)[prob.sl["f"]], 0, None))
        visc = fkind == "coulomb+viscous"
        inertia, inertia_sd = float(f[-1]), float(fsd[-1])
        med = float(np.median(np.abs(np.concatenate([m.omega[u] for m, u in zip(logs, used)]))))
        fr = CurrentFriction(coulomb=float(f[0]), coulomb_stddev=float(fsd[0]),
                             viscous=float(f[1]) if visc else 0.0, viscous_stddev=float(fsd[1]) if visc else float("inf"),
                             viscous_identified=visc, speeds=speeds,
                             level_at_speed=float(f[0] + (f[1] * med if visc else 0.0)),
                             inertia=inertia, inertia_stddev=inertia_sd)
    H = float(p[prob.sl["h"]][0])
    H_sd = float(math.sqrt(max(cov[prob.sl["h"], prob.sl["h"]][0, 0], 0.0)))
    corrected = []
    for m, u in zip(logs, used_all):
        e = kerr.evaluate(m.theta_m, m.theta_l) if kerr.terms else 0.0
        yc = m.y - (fr.torque(m.omega) + fr.inertia * (m.accel if m.accel is not None else m.alpha)
                    if fr is not None else 0.0)
        corrected.append(((m.x - e)[u], yc[u], m.dt))
    return MovingJointFit(kinematic_error=kerr, friction=fr, hysteresis=H, hysteresis_stddev=H_sd,
                          corrected=corrected, used=used_all, residual_rms=float(np.sqrt(np.mean(r * r))),
                          notes=tuple(notes))


def _carry(prob: _Problem, base: _Problem, p_base: np.ndarray) -> np.ndarray:
    """Start values for ``prob`` from a fit of ``base`` without kinematic error (its error terms 0)."""
    p0 = np.zeros(prob.n_par)
    for key in ("c", "f", "h", "t0", "x0"):
        p0[prob.sl[key]] = p_base[base.sl[key]]
    return p0


def _amplitudes(prob: _Problem, p, cov):
    amps, sds = {}, {}
    i0 = prob.sl["a"].start
    i = 0
    for key, M in zip(prob.orders, prob.maps):
        k = M.shape[1]
        sc = M @ p[i0 + i : i0 + i + k]
        C = M @ cov[i0 + i : i0 + i + k, i0 + i : i0 + i + k] @ M.T
        a = float(np.hypot(sc[0], sc[1]))
        g = sc / a if a > 0 else np.array([1.0, 0.0]) / math.sqrt(2)
        amps[key] = a
        sds[key] = float(math.sqrt(max(g @ C @ g, 0.0)))
        i += k
    return amps, sds


def _evaluate(prob: _Problem, p, theta_m, theta_l) -> np.ndarray:
    Phi = ke.fourier_columns(theta_m, theta_l, prob.orders)
    blocks = [Phi[:, 2 * i : 2 * i + 2] @ M for i, M in enumerate(prob.maps)]
    if not blocks:
        return np.zeros(len(theta_m))
    return np.column_stack(blocks) @ p[prob.sl["a"]]
