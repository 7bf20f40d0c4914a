"""Stiffness model shapes K(dtheta), their fits to a mid-line, and the choice between them.

Shapes: ``linear``, ``cubic`` (k1 u + k3 u^3), ``three-segment`` (K1 <= K2 <= K3, T1, T2, odd
symmetric) and an odd monotone penalised B-spline (``spline``), each fitted monotone with its
coefficients' covariance (:class:`StiffnessModel`); ``auto`` takes the smallest BIC, and a
softening three-segment fit the data would prefer is refused with the reason.
Units: torsion [rad], torque [N m], stiffness [N m/rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.interpolate import BSpline
from scipy.optimize import minimize, nnls


__all__ = [
    "MODEL_NAMES",
    "StiffnessModel",
    "three_segment_torque",
    "three_segment_dtheta",
    "three_segment_tangent",
    "cubic_torque",
    "fit_linear",
    "fit_cubic",
    "fit_three_segment",
    "fit_spline",
    "fit_models",
    "softening_refusal",
]


#: Model names accepted by ``model=`` (plus ``"auto"``).
MODEL_NAMES = ("linear", "cubic", "three-segment", "spline")
#: Monte Carlo draws for the confidence bands.
BAND_DRAWS = 400


# ---------------------------------------------------------------- model functions
def three_segment_torque(u, K1: float, K2: float, K3: float, T1: float, T2: float) -> np.ndarray:
    """Catalog three-segment curve: torque [N m] at torsion ``u`` [rad].

    Odd symmetric; ``dtheta(T) = T/K1`` for ``|T| <= T1``, ``T1/K1 + (T-T1)/K2``
    up to ``T2``, then ``+ (T-T2)/K3``. Slopes K [N m/rad], thresholds T [N m].
    """
    u = np.asarray(u, dtype=float)
    th1 = T1 / K1
    th2 = th1 + (T2 - T1) / K2
    a = np.abs(u)
    t = K1 * np.minimum(a, th1) + K2 * np.clip(a - th1, 0.0, th2 - th1) + K3 * np.maximum(a - th2, 0.0)
    return np.sign(u) * t


def three_segment_dtheta(T, K1: float, K2: float, K3: float, T1: float, T2: float) -> np.ndarray:
    """Inverse of :func:`three_segment_torque`: torsion [rad] at torque ``T`` [N m]."""
    T = np.asarray(T, dtype=float)
    a = np.abs(T)
    d = np.minimum(a, T1) / K1 + np.clip(a - T1, 0.0, T2 - T1) / K2 + np.maximum(a - T2, 0.0) / K3
    return np.sign(T) * d


def three_segment_tangent(u, K1: float, K2: float, K3: float, T1: float, T2: float) -> np.ndarray:
    """Tangent stiffness [N m/rad] of the three-segment curve at torsion ``u`` [rad]."""
    a = np.abs(np.asarray(u, dtype=float))
    th1 = T1 / K1
    th2 = th1 + (T2 - T1) / K2
    return np.where(a < th1, K1, np.where(a < th2, K2, K3)).astype(float)


def cubic_torque(u, k1: float, k3: float) -> np.ndarray:
    """Cubic curve ``k1 u + k3 u^3`` [N m] at torsion ``u`` [rad]."""
    u = np.asarray(u, dtype=float)
    return k1 * u + k3 * u**3


# ---------------------------------------------------------------- fitted models
@dataclass(frozen=True)
class StiffnessModel:
    """A stiffness model fitted to the mid-line.

    Attributes
    ----------
    name : str
        One of :data:`MODEL_NAMES`.
    coefficients, stddev : dict
        Named coefficients in SI (slopes N m/rad, torques N m, ``k3`` N m/rad^3)
        and one standard deviation each (the spline reports ``edf`` and ``lam``
        and no stddev).
    theta : ndarray
        Internal parameter vector used by ``torque_fn`` / ``tangent_fn``.
    cov : ndarray
        Covariance of ``theta``.
    n_params : float
        Number of parameters (effective degrees of freedom for the spline).
    rss : float
        Residual sum of squares on the mid-line points [N^2 m^2].
    n_points : int
        Mid-line points fitted.
    aic, bic : float
        Information criteria (filled by :func:`fit_models`; nan before).
    """

    name: str
    coefficients: dict
    stddev: dict
    theta: np.ndarray
    cov: np.ndarray
    n_params: float
    rss: float
    n_points: int
    torque_fn: Callable = field(repr=False, compare=False)
    tangent_fn: Callable = field(repr=False, compare=False)
    aic: float = float("nan")
    bic: float = float("nan")
    extra: dict = field(default_factory=dict, compare=False)

    def torque(self, u) -> np.ndarray:
        """Mid-line torque [N m] at centred torsion ``u`` [rad]."""
        return self.torque_fn(np.asarray(u, dtype=float), self.theta)

    def tangent(self, u) -> np.ndarray:
        """Tangent stiffness [N m/rad] at centred torsion ``u`` [rad]."""
        return self.tangent_fn(np.asarray(u, dtype=float), self.theta)

    def secant(self, u) -> np.ndarray:
        """Secant stiffness ``f(u)/u`` [N m/rad]; the tangent at ``u = 0``."""
        u = np.asarray(u, dtype=float)
        return _secant(u, self.torque(u), self.tangent(np.zeros(1))[0])

    def draws(self, n: int = BAND_DRAWS, seed: int = 0) -> np.ndarray:
        """Parameter vectors drawn from N(theta, cov) (fixed seed: reproducible bands)."""
        rng = np.random.default_rng(seed)
        cov = np.asarray(self.cov, dtype=float)
        if not np.all(np.isfinite(cov)):
            return np.repeat(self.theta[None, :], n, axis=0)
        w, V = np.linalg.eigh(0.5 * (cov + cov.T))
        w = np.clip(w, 0.0, None)
        z = rng.standard_normal((n, len(self.theta)))
        return self.theta[None, :] + (z * np.sqrt(w)) @ V.T

    def with_scores(self, aic: float, bic: float) -> "StiffnessModel":
        from dataclasses import replace

        return replace(self, aic=float(aic), bic=float(bic))


def _secant(u: np.ndarray, tau: np.ndarray, k0: float) -> np.ndarray:
    out = np.empty_like(np.asarray(tau, dtype=float))
    small = np.abs(u) < 1e-12
    out[~small] = tau[~small] / u[~small]
    out[small] = k0
    return out


def _sigma2(rss: float, n: int, p: float) -> float:
    return rss / max(n - p, 1.0)


def lag1(r: np.ndarray) -> float:
    r = np.asarray(r, dtype=float) - np.mean(r)
    den = float(np.dot(r, r))
    if len(r) < 4 or den <= 0:
        return 0.0
    return float(np.clip(np.dot(r[1:], r[:-1]) / den, 0.0, 0.95))


def corr_inflation(r: np.ndarray) -> float:
    """Variance inflation (1 + rho) / (1 - rho) for lag-1 correlated residuals."""
    rho = lag1(r)
    return (1.0 + rho) / (1.0 - rho)


def fit_linear(u, y) -> StiffnessModel:
    """Fit ``tau = k u`` (k >= 0) to mid-line points ``u`` [rad], ``y`` [N m]."""
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    sxx = float(np.dot(u, u))
    k = max(float(np.dot(u, y)) / sxx, 0.0)
    r = y - k * u
    rss = float(np.dot(r, r))
    var = _sigma2(rss, len(u), 1) / sxx * corr_inflation(r[np.argsort(u, kind="stable")])
    return StiffnessModel(
        name="linear",
        coefficients={"k": k},
        stddev={"k": math.sqrt(var)},
        theta=np.array([k]),
        cov=np.array([[var]]),
        n_params=1,
        rss=rss,
        n_points=len(u),
        torque_fn=lambda x, th: th[..., 0:1] * x if np.ndim(th) > 1 else th[0] * x,
        tangent_fn=lambda x, th: th[..., 0:1] * np.ones_like(x) if np.ndim(th) > 1 else th[0] * np.ones_like(x),
    )


def _cubic_tau(x, th):
    th = np.asarray(th)
    if th.ndim > 1:
        return th[:, 0:1] * x + th[:, 1:2] * x**3
    return th[0] * x + th[1] * x**3


def _cubic_k(x, th):
    th = np.asarray(th)
    if th.ndim > 1:
        return th[:, 0:1] + 3.0 * th[:, 1:2] * x**2
    return th[0] + 3.0 * th[1] * x**2


def fit_cubic(u, y) -> StiffnessModel:
    """Fit ``tau = k1 u + k3 u^3`` monotone over the data: k1 >= 0 and k1 + 3 k3 U^2 >= 0.

    The tangent ``k1 + 3 k3 u^2`` is monotone in ``u^2``, so non-negative at
    ``u = 0`` and at ``U = max |u|`` means non-negative over the range; fitted
    by NNLS on those two end-point tangents.
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    U = float(np.max(np.abs(u)))
    phi2 = u**3 / (3.0 * U * U)
    A = np.column_stack([u - phi2, phi2])
    (alpha, beta), _ = nnls(A, y)
    k1 = alpha
    k3 = (beta - alpha) / (3.0 * U * U)
    r = y - (k1 * u + k3 * u**3)
    rss = float(np.dot(r, r))
    X = np.column_stack([u, u**3])
    cov = _sigma2(rss, len(u), 2) * np.linalg.inv(X.T @ X) * corr_inflation(r[np.argsort(u, kind="stable")])
    sd = np.sqrt(np.diag(cov))
    return StiffnessModel(
        name="cubic",
        coefficients={"k1": float(k1), "k3": float(k3)},
        stddev={"k1": float(sd[0]), "k3": float(sd[1])},
        theta=np.array([k1, k3], float),
        cov=cov,
        n_params=2,
        rss=rss,
        n_points=len(u),
        torque_fn=_cubic_tau,
        tangent_fn=_cubic_k,
    )


def _ts_basis(a: np.ndarray, th1: float, th2: float) -> np.ndarray:
    return np.column_stack([np.minimum(a, th1), np.clip(a - th1, 0.0, th2 - th1), np.maximum(a - th2, 0.0)])


def _ts_unpack(th):
    """(K1, K2, K3, th1, th2) from one internal theta or a stack of them (one per row)."""
    th = np.asarray(th, float)
    if th.ndim > 1:
        return tuple(th[:, i : i + 1] for i in range(5))
    return tuple(th)


def _ts_tau(x, th):
    """Three-segment torque from internal theta = (K1, K2, K3, th1, th2) (breakpoints in rad)."""
    K1, K2, K3, b1, b2 = _ts_unpack(th)
    a = np.abs(x)
    b1 = np.maximum(b1, 0.0)
    b2 = np.maximum(b2, b1)
    t = K1 * np.minimum(a, b1) + K2 * np.clip(a - b1, 0.0, b2 - b1) + K3 * np.maximum(a - b2, 0.0)
    return np.sign(x) * t


def _ts_k(x, th):
    K1, K2, K3, b1, b2 = _ts_unpack(th)
    a = np.abs(x)
    return np.where(a < b1, K1, np.where(a < b2, K2, K3)) * np.ones_like(a)


#: Slopes in terms of non-negative increments: K = _STIFFEN @ d, d >= 0 gives 0 <= K1 <= K2 <= K3.
_STIFFEN = np.tril(np.ones((3, 3)))


def fit_three_segment(u, y, stiffening: bool = True) -> StiffnessModel:
    """Fit the catalog three-segment model (T1, T2; 0 <= K1 <= K2 <= K3) to mid-line points.

    A harmonic drive stiffens with the load, so by default the slopes are
    constrained to rise: they are the cumulative sums of non-negative increments
    (``stiffening=False`` only keeps them non-negative, to see what the data
    would choose). The odd curve is fitted to the folded points ``(|u|, sign(u) y)``. For given
    breakpoints ``th1 < th2`` [rad] the slopes follow from NNLS; the breakpoints
    minimise the profiled residual (grid, then Nelder-Mead). Covariance from the
    analytic Jacobian in (K1, K2, K3, th1, th2), mapped to (T1, T2) by the delta
    method.
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    a = np.abs(u)
    s = np.where(u < 0, -1.0, 1.0)
    yf = s * y
    U = float(np.max(a))

    def profile(b):
        b1, b2 = float(b[0]), float(b[1])
        if not (0.0 < b1 < b2 < U):
            return np.inf, None
        A = _ts_basis(a, b1, b2)
        if stiffening:
            d, rn = nnls(A @ _STIFFEN, yf)
            return rn * rn, _STIFFEN @ d
        k, rn = nnls(A, yf)
        return rn * rn, k

    grid = np.linspace(0.04, 0.96, 24) * U
    best = (np.inf, None)
    for i, b1 in enumerate(grid):
        for b2 in grid[i + 1 :]:
            val, _ = profile((b1, b2))
            if val < best[0]:
                best = (val, (b1, b2))
    res = minimize(
        lambda b: profile(b)[0],
        np.array(best[1]),
        method="Nelder-Mead",
        options={"xatol": U * 1e-5, "fatol": 0.0, "maxiter": 400},
    )
    b = res.x if np.isfinite(res.fun) and res.fun <= best[0] else np.array(best[1])
    rss, k = profile(b)
    K1, K2, K3 = (float(v) for v in k)
    b1, b2 = float(b[0]), float(b[1])
    theta = np.array([K1, K2, K3, b1, b2])
    r = yf - _ts_basis(a, b1, b2) @ k
    # Jacobian in (K1, K2, K3, b1, b2)
    J = np.column_stack([_ts_basis(a, b1, b2), (K1 - K2) * (a > b1), (K2 - K3) * (a > b2)])
    # the residuals' correlation along the torsion angle, each side in its own order: sorted by |u| the
    # two sides' points interleave and the lag-1 correlation of either vanishes (with AR(1) errors of
    # 0.5 along u the stddevs came out 0.63-0.67 of the true ones; tests/test_stiffness_guard.py)
    s2 = _sigma2(rss, len(u), 5) * corr_inflation((s * r)[np.argsort(u, kind="stable")])
    try:
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            cov = s2 * np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        cov = np.full((5, 5), np.inf)
    # catalog parameters T1 = K1 b1, T2 = T1 + K2 (b2 - b1)
    G = np.array(
        [
            [1, 0, 0, 0, 0],
            [0, 1, 0, 0, 0],
            [0, 0, 1, 0, 0],
            [b1, 0, 0, K1, 0],
            [b1, b2 - b1, 0, K1 - K2, K2],
        ],
        float,
    )
    names = ("K1", "K2", "K3", "T1", "T2")
    vals = (K1, K2, K3, K1 * b1, K1 * b1 + K2 * (b2 - b1))
    if np.all(np.isfinite(cov)):
        with np.errstate(over="ignore", invalid="ignore"):
            cc = G @ cov @ G.T
        sd = np.sqrt(np.clip(np.nan_to_num(np.diag(cc), nan=np.inf), 0.0, None))
    else:  # breakpoints not identifiable (e.g. equal slopes): no finite uncertainty
        sd = np.full(5, np.inf)
    return StiffnessModel(
        name="three-segment",
        coefficients={n: float(v) for n, v in zip(names, vals)},
        stddev={n: float(v) for n, v in zip(names, sd)},
        theta=theta,
        cov=cov,
        n_params=5,
        rss=float(rss),
        n_points=len(u),
        torque_fn=_ts_tau,
        tangent_fn=_ts_k,
    )


def _spline_parts(U: float, nseg: int):
    """Odd B-spline basis on [-U, U]: knots and the map from free increments to coefficients."""
    deg = 3
    h = 2.0 * U / nseg
    knots = -U + h * np.arange(-deg, nseg + deg + 1)
    nb = nseg + deg  # odd when nseg is even
    mid = nb // 2
    m = nb - mid - 1
    M = np.zeros((nb, m))
    for j in range(m):
        M[mid + 1 + j :, j] = 1.0
        M[: mid - j, j] = -1.0  # mirror: c[mid - 1 - i] = -c[mid + 1 + i]
    return knots, M


def fit_spline(u, y, nseg: int = 24) -> StiffnessModel:
    """Odd, monotone penalised cubic B-spline (P-spline) fitted to mid-line points.

    Coefficients are antisymmetric about the centre (odd curve) and
    non-decreasing (monotone curve: a B-spline with non-decreasing coefficients
    is non-decreasing), parametrised by non-negative increments and fitted by
    NNLS with a second-difference penalty. The penalty weight minimises GCV; the
    effective degrees of freedom ``edf`` count as parameters in AIC/BIC.
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    U = float(np.max(np.abs(u))) * (1.0 + 1e-9)
    nseg = int(nseg) + (int(nseg) % 2)
    knots, M = _spline_parts(U, nseg)
    B = BSpline.design_matrix(np.clip(u, -U, U), knots, 3).toarray()
    A = B @ M
    nb = M.shape[0]
    D = np.diff(np.eye(nb), 2, axis=0) @ M
    AtA, Aty, DtD = A.T @ A, A.T @ y, D.T @ D
    n = len(u)
    scale = np.trace(AtA) / max(np.trace(DtD), 1e-300)
    best = None
    for lg in np.linspace(-8, 4, 37):
        lam = scale * 10.0**lg
        H = np.linalg.solve(AtA + lam * DtD, np.eye(len(Aty)))
        d = H @ Aty
        r = y - A @ d
        edf = float(np.trace(H @ AtA))
        gcv = n * float(r @ r) / max(n - edf, 1e-9) ** 2
        if best is None or gcv < best[0]:
            best = (gcv, lam, edf, H)
    _, lam, edf, H = best
    d, _ = nnls(np.vstack([A, math.sqrt(lam) * D]), np.concatenate([y, np.zeros(D.shape[0])]))
    r = y - A @ d
    rss = float(r @ r)
    s2 = _sigma2(rss, n, edf) * corr_inflation(r)
    cov = s2 * H @ AtA @ H

    def tau_fn(x, th):
        th = np.asarray(th, float)
        Bx = BSpline.design_matrix(np.clip(np.ravel(x), -U, U), knots, 3).toarray() @ M
        if th.ndim > 1:
            return th @ Bx.T
        return (Bx @ th).reshape(np.shape(x))

    dbasis = BSpline(knots, np.eye(M.shape[0]), 3).derivative()

    def k_fn(x, th):
        th = np.asarray(th, float)
        Dx = dbasis(np.clip(np.ravel(x), -U, U)) @ M  # (nx, free increments)
        if th.ndim > 1:
            return th @ Dx.T
        return (Dx @ th).reshape(np.shape(x))

    return StiffnessModel(
        name="spline",
        coefficients={"edf": edf, "lam": float(lam)},
        stddev={},
        theta=d,
        cov=cov,
        n_params=edf,
        rss=rss,
        n_points=n,
        torque_fn=tau_fn,
        tangent_fn=k_fn,
        extra={"knots": knots.tolist(), "bspline_coefficients": (M @ d).tolist()},
    )


_FITTERS = {"linear": fit_linear, "cubic": fit_cubic, "three-segment": fit_three_segment, "spline": fit_spline}


def fit_models(u, y, names: Sequence[str] = MODEL_NAMES) -> tuple[StiffnessModel, ...]:
    """Fit the named models to mid-line points and score them.

    The noise variance is taken from the most flexible model (the spline's
    residuals over its residual degrees of freedom); the number of points is
    reduced to ``n_eff = n (1 - rho) / (1 + rho)`` for the lag-1 correlation
    ``rho`` of those residuals. Then ``AIC = (n_eff/n) RSS/s2 + 2 p`` and
    ``BIC = (n_eff/n) RSS/s2 + p ln n_eff``.
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    order = np.argsort(u)
    u, y = u[order], y[order]
    fitted = {name: _FITTERS[name](u, y) for name in names}
    score = _scorer(u, y, fitted.get("spline"))
    return tuple(score(fitted[name]) for name in names)


def _scorer(u: np.ndarray, y: np.ndarray, ref: StiffnessModel | None = None) -> Callable:
    """A function giving a model fitted to sorted points (u, y) its AIC and BIC (see :func:`fit_models`)."""
    ref = ref or fit_spline(u, y)
    r_ref = y - ref.torque(u)
    n = len(u)
    s2 = max(ref.rss / max(n - ref.n_params, 1.0), 1e-300)
    rho = lag1(r_ref)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), 2.0)

    def score(m: StiffnessModel) -> StiffnessModel:
        chi = (n_eff / n) * m.rss / s2
        return m.with_scores(chi + 2.0 * m.n_params, chi + m.n_params * math.log(n_eff))

    return score


#: BIC advantage above which a refused (unphysical) model is said to be what the data call for.
REFUSAL_MARGIN = 10.0


def softening_refusal(u, y, chosen: StiffnessModel) -> str:
    """Why the unconstrained three-segment fit is refused, when the data favour a softening segment.

    Empty when the free fit already stiffens or is not better than the constrained one by
    :data:`REFUSAL_MARGIN` in BIC. ``chosen`` is the constrained three-segment model (scored).
    """
    u = np.asarray(u, float)
    y = np.asarray(y, float)
    order = np.argsort(u)
    u, y = u[order], y[order]
    free = _scorer(u, y)(fit_three_segment(u, y, stiffening=False))
    c = free.coefficients
    soft = [f"{b} {c[b]:.4g} < {a} {c[a]:.4g}" for a, b in (("K1", "K2"), ("K2", "K3")) if c[b] < 0.98 * c[a]]
    if not soft or not free.bic < chosen.bic - REFUSAL_MARGIN:
        return ""
    return (f"a three-segment curve with {', '.join(soft)} N m/rad fits better (BIC {free.bic:.1f} against "
            f"{chosen.bic:.1f}) but is refused: a harmonic drive stiffens with the load (K1 <= K2 <= K3); the "
            "constrained fit is used. A softening segment in the data points to friction or a kinematic error "
            "left in the branches, or a torque and torsion that do not belong together")


def with_dead_band(m: StiffnessModel, b: float, b_sd: float) -> StiffnessModel:
    """The model with a dead band of half-width ``b`` [rad] at the origin (coefficient ``dead_band`` = 2 b)."""
    from dataclasses import replace

    def shift(x):
        x = np.asarray(x, float)
        return np.sign(x) * np.maximum(np.abs(x) - b, 0.0)

    tau_fn, k_fn = m.torque_fn, m.tangent_fn
    return replace(
        m,
        coefficients={**m.coefficients, "dead_band": 2.0 * b},
        stddev={**m.stddev, "dead_band": 2.0 * b_sd} if m.stddev or m.name != "spline" else {"dead_band": 2.0 * b_sd},
        torque_fn=lambda x, th: tau_fn(shift(x), th),
        tangent_fn=lambda x, th: k_fn(shift(x), th) * (np.abs(np.asarray(x, float)) > b),
        extra={**m.extra, "dead_band": 2.0 * b},
    )


def select_model(alts: Sequence[StiffnessModel], margin: float = 2.0) -> StiffnessModel:
    """Smallest BIC; the spline only when it beats every parametric model by ``margin``."""
    param = [a for a in alts if a.name != "spline"]
    best = min(param, key=lambda a: a.bic) if param else None
    spl = [a for a in alts if a.name == "spline"]
    if best is None or (spl and spl[0].bic < best.bic - margin):
        return spl[0]
    return best
