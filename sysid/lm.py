"""A small Levenberg-Marquardt solver for nonlinear least squares, importing only numpy.

The fit minimises ``0.5 * sum(r(x)**2)`` for a few parameters (5-9) and a few hundred residuals;
importing ``scipy.optimize`` for that costs more than the solve, so this module does the same job
as ``scipy.optimize.least_squares(method="lm", x_scale="jac")`` with the same meaning of ``cost``
and ``status``.

Method
------
Moré's scaled Levenberg-Marquardt (Moré 1978, as in MINPACK's ``lmder``) with a damping
parameter ``lambda`` instead of a trust radius:

* scaling ``D = diag(d)``, ``d_j`` the Euclidean norm of column ``j`` of the Jacobian, kept as
  the running maximum over the iterations (MINPACK's ``mode = 1``, scipy's ``x_scale="jac"``);
  a zero column at the start gets ``d_j = 1``;
* step ``dx``: the least-squares solution of the augmented problem
  ``[J; sqrt(lambda) D] dx = [-r; 0]``, which is that of the small ``2n x n`` problem
  ``[R; sqrt(lambda) D] dx = [-Q^T r; 0]`` once ``J = Q R``. Per Jacobian: one QR of ``[J, r]``
  (``R`` and ``Q^T r`` without forming ``Q``) and the SVD ``R D^-1 = U diag(s) V^T`` (columns of
  norm <= 1); every ``lambda`` tried then costs two small products,
  ``D dx = -V diag(s / (s^2 + lambda)) U^T Q^T r``. ``J^T J`` is never formed, and a
  rank-deficient ``J`` is fine (``s = 0`` gives no step in that direction);
* gain ratio ``rho`` = actual / predicted relative reduction of ``|r|^2``; the step is accepted
  when ``rho >= 1e-4``. A trial point whose residual is not finite, or so large that
  ``|r_new| > 10 |r|`` (e.g. an overflow sentinel of ``1e100``), is a rejected step, and so is an
  accepted point whose Jacobian is not finite;
* ``lambda`` (starting at ``1e-4``, relative to the scaled problem whose columns have unit
  norm) by Nielsen's rule: after an accepted step ``lambda *= max(1/10, 1 - (2 rho - 1)^3)``,
  after a rejected one ``lambda *= nu, nu *= 2`` (``nu`` reset to 2 on acceptance). Nielsen's
  floor is 1/3; with 1/10 the damping fades faster near a minimum, as MINPACK's step turns
  Gauss-Newton inside its trust region. With 1/3 (and ``lambda = 1e-2`` at the start) the
  ill-conditioned directions of large-residual two-mass fits lagged, and ``ftol`` stopped them
  up to 1e-5 (relative) from MINPACK's ``x``; with these settings within 1e-7, at the same
  number of evaluations.

Stopping rules (MINPACK's; a tolerance below machine epsilon is raised to it)
-----------------------------------------------------------------------------
``gtol`` (status 1)
    the largest cosine of the angle between ``r`` and a column of ``J``,
    ``max_j |J_j^T r| / (|J_j| |r|)``, is at most ``gtol`` (also when ``r = 0``); tested before
    every new step.
``ftol`` (status 2)
    after a trial step, both the actual and the predicted relative reduction of ``|r|^2`` are at
    most ``ftol`` and ``rho <= 2``.
``xtol`` (status 3)
    after a trial step, ``|D dx| <= xtol |D x|`` (relative step in the scaled norm).
both ``ftol`` and ``xtol`` (status 4).
``max_nfev`` (status 0)
    ``max_nfev`` residual evaluations done (the one at ``x0`` included) without converging.
    Every iteration evaluates the residual once and the count is tested after each, so
    ``nfev <= max_nfev`` always (scipy's MINPACK may take one more: 2 for ``max_nfev=1``);
    ``x`` is then the best point found.
bad start (status -1)
    the residual or the Jacobian at ``x0`` is not finite; ``x0`` is returned with
    ``cost = inf``, no exception.

Wrong shapes (``x0`` not 1-D, fewer residuals than parameters, a Jacobian that is not
``(m, n)``), negative tolerances and ``max_nfev < 1`` raise ``ValueError``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["LMResult", "levenberg_marquardt"]

_EPS = float(np.finfo(float).eps)
_ACCEPT = 1e-4  # smallest gain ratio of an accepted step
_SHRINK = 0.1  # smallest factor of lambda after an accepted step (Nielsen: 1/3)
_LAMBDA0 = 1e-4  # initial damping relative to the scaled normal matrix (unit column norms)
_LAMBDA_MAX = 1e200  # damping cap: a step this damped is far below any xtol anyway
_QR_ROWS = 512  # row block of the tall QR (see _qr_r)

_MESSAGES = {
    -1: "the residual or the Jacobian at x0 is not finite",
    0: "the maximum number of function evaluations is exceeded",
    1: "gtol: the residual is orthogonal to the Jacobian columns",
    2: "ftol: the relative reduction of the cost is below ftol",
    3: "xtol: the relative step is below xtol",
    4: "ftol and xtol are both satisfied",
}


@dataclass(frozen=True, eq=False)
class LMResult:
    """Outcome of :func:`levenberg_marquardt`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The solution (the last accepted point).
    cost : float
        ``0.5 * sum(r(x)**2)``; ``inf`` for a bad start.
    status : int
        1 gtol, 2 ftol, 3 xtol, 4 ftol and xtol (converged); 0 ``max_nfev`` reached;
        -1 residual or Jacobian not finite at ``x0``.
    nfev, njev : int
        Residual and Jacobian evaluations.
    message : str
        ``status`` in words.
    """

    x: np.ndarray
    cost: float
    status: int
    nfev: int
    njev: int
    message: str

    @property
    def success(self) -> bool:
        """True when a convergence test was met (``status > 0``)."""
        return self.status > 0


def _finite(a: np.ndarray) -> bool:
    """All entries finite (a finite sum is the fast test; a huge but finite one is checked fully)."""
    return math.isfinite(float(np.sum(a))) or bool(np.all(np.isfinite(a)))


def _residual(fun, x: np.ndarray) -> np.ndarray | None:
    """``fun(x)`` as a 1-D float array, or None when it is not finite."""
    with np.errstate(all="ignore"):
        r = np.asarray(fun(x), dtype=float)
    if r.ndim != 1:
        raise ValueError(f"fun: residual must be a 1-D array, got shape {r.shape}")
    return r if _finite(r) else None


def _jacobian(jac, x: np.ndarray, shape: tuple) -> np.ndarray | None:
    """``jac(x)`` as an (m, n) float array, or None when it is not finite."""
    with np.errstate(all="ignore"):
        J = np.asarray(jac(x), dtype=float)
    if J.shape != shape:
        raise ValueError(f"jac: Jacobian must have shape {shape}, got {J.shape}")
    return J if _finite(J) else None


def _norm(v: np.ndarray) -> float:
    """Euclidean norm of a vector without overflow or underflow (like MINPACK's enorm)."""
    s = float(v @ v)
    if 1e-290 < s < math.inf:
        return math.sqrt(s)
    scale = float(np.max(np.abs(v))) if v.size else 0.0
    if scale == 0.0:
        return 0.0
    w = v / scale
    return math.sqrt(float(w @ w)) * scale


def _column_norms(a: np.ndarray) -> np.ndarray:
    """Euclidean norms of the columns of ``a``, without overflow or underflow."""
    out = np.sqrt(np.einsum("ij,ij->j", a, a))
    if np.all(np.isfinite(out)) and np.all((out > 1e-145) | (out == 0.0)):
        return out
    return np.array([_norm(a[:, j]) for j in range(a.shape[1])])


def _qr_r(a: np.ndarray) -> np.ndarray:
    """The ``R`` factor (``min(m, n) x n``) of a tall ``a``, by blocks of rows (TSQR).

    ``R`` of ``[a_1; a_2; ...]`` is ``R`` of ``[R_1; R_2; ...]``, and Householder QR by blocks is
    as stable as on the whole. Blocks of 512 rows stay in cache and below the size at which the
    BLAS runs a QR's matrix-vector products on several threads, whose wake-ups cost far more
    than the arithmetic for the fit's 500-2000 x 7 Jacobians: the LM calls of 16 synthetic fits
    took 0.46 s with one QR each on a busy 2-core machine and 0.13 s by blocks (MINPACK: 0.13 s).
    """
    m = a.shape[0]
    if m <= _QR_ROWS:
        return np.linalg.qr(a, mode="r")
    blocks = [np.linalg.qr(a[i : i + _QR_ROWS], mode="r") for i in range(0, m, _QR_ROWS)]
    return np.linalg.qr(np.vstack(blocks), mode="r")


def _gradient_cosine(R: np.ndarray, qtr: np.ndarray, colnorm: np.ndarray, fnorm: float) -> float:
    """``max_j |J_j^T r| / (|J_j| |r|)`` over the nonzero columns, from ``J = Q R``; 0 for ``r = 0``.

    ``J^T r = R^T (Q^T r)`` and the column norms of ``J`` are those of ``R``.
    """
    if fnorm == 0.0:
        return 0.0
    g = np.abs(R.T @ (qtr / fnorm))  # |g_j| <= |R_j|: no overflow
    nz = colnorm > 0.0
    return float(np.max(g[nz] / colnorm[nz])) if nz.any() else 0.0


def levenberg_marquardt(fun, x0, jac, *, max_nfev=400, xtol=1e-10, ftol=1e-10, gtol=1e-10) -> LMResult:
    """Minimise ``0.5 * sum(fun(x)**2)`` by scaled Levenberg-Marquardt.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> r``, the residual vector, shape (m,) with ``m >= n``. A non-finite or huge
        residual (e.g. ``1e100`` for an overflow) at a trial point rejects that step.
    x0 : array_like, shape (n,)
        Starting point.
    jac : callable
        ``jac(x) -> J``, the Jacobian ``dr/dx``, shape (m, n).
    max_nfev : int, optional
        Largest number of residual evaluations (including the one at ``x0``).
    xtol, ftol, gtol : float, optional
        Tolerances of the stopping rules in the module docstring (relative step in the scaled
        norm, relative reduction of the cost, cosine between ``r`` and the Jacobian columns).

    Returns
    -------
    LMResult
        ``x``, ``cost`` (``0.5 * sum(r**2)``), ``status`` as scipy's ``least_squares``
        (1 gtol, 2 ftol, 3 xtol, 4 both, 0 ``max_nfev``, -1 bad start), ``nfev``, ``njev``,
        ``message``.

    Raises
    ------
    ValueError
        ``x0`` is not 1-D, ``m < n``, the Jacobian has the wrong shape, a tolerance is
        negative or ``max_nfev < 1``.
    """
    x = np.array(x0, dtype=float)
    if x.ndim != 1 or x.size == 0:
        raise ValueError(f"x0: must be a non-empty 1-D array, got shape {x.shape}")
    for name, tol in (("xtol", xtol), ("ftol", ftol), ("gtol", gtol)):
        if not tol >= 0.0:
            raise ValueError(f"{name}: must be >= 0, got {tol}")
    if int(max_nfev) < 1:
        raise ValueError(f"max_nfev: must be >= 1, got {max_nfev}")
    xtol, ftol, gtol = (max(float(t), _EPS) for t in (xtol, ftol, gtol))
    n = x.size

    def result(status: int, cost: float) -> LMResult:
        return LMResult(x.copy(), float(cost), status, nfev, njev, _MESSAGES[status])

    r = _residual(fun, x)
    nfev, njev = 1, 0
    if r is not None and r.size < n:
        raise ValueError(f"fun: {r.size} residuals for {n} parameters; need at least as many residuals")
    J = None
    if r is not None:
        J = _jacobian(jac, x, (r.size, n))
        njev = 1
    if J is None:
        return result(-1, np.inf)

    fnorm = _norm(r)
    d = None
    lam, nu = _LAMBDA0, 2.0
    while True:
        # R and Q^T r from one QR of [J, r], without forming Q
        Rr = _qr_r(np.column_stack([J, r]))
        R, qtr = Rr[:n, :n], Rr[:n, n]
        colnorm = _column_norms(R)
        d = np.where(colnorm > 0.0, colnorm, 1.0) if d is None else np.maximum(d, colnorm)
        if _gradient_cosine(R, qtr, colnorm, fnorm) <= gtol:
            return result(1, 0.5 * fnorm * fnorm)
        if nfev >= max_nfev:
            return result(0, 0.5 * fnorm * fnorm)
        xnorm = _norm(d * x)
        # the damped problem in the scaled variables z = D dx: min |S z + qtr|^2 + lam |z|^2,
        # S = R D^-1 = U diag(s) V^T (columns of norm <= 1, so s <= sqrt(n)); for every lambda
        # its solution is z = -V diag(s / (s^2 + lam)) U^T qtr, the least-squares solution of
        # [S; sqrt(lam) I] z = [-qtr; 0]
        U, sv, Vt = np.linalg.svd(R / d)
        uq = U.T @ qtr
        while True:  # trial steps until one is accepted (the Jacobian is then re-evaluated)
            w = sv / (sv * sv + lam) * uq
            z = -(Vt.T @ w)
            dx = z / d
            pnorm = _norm(z)
            x_new = x + dx
            r_new = _residual(fun, x_new)
            nfev += 1
            fnorm_new = np.inf if r_new is None else _norm(r_new)
            # predicted reduction in MINPACK's cancellation-free form |J dx|^2 + 2 lam |D dx|^2
            # (equal to |r|^2 - |r + J dx|^2 for the LM step), relative to |r|^2
            jnorm, pf = _norm(sv * w) / fnorm, pnorm / fnorm  # |J dx| = |S z| = |s * w|
            prered = jnorm * jnorm + 2.0 * lam * pf * pf
            actred = 1.0 - (fnorm_new / fnorm) * (fnorm_new / fnorm) if 0.1 * fnorm_new < fnorm else -1.0
            rho = actred / prered if prered > 0.0 else 0.0
            ftol_met = abs(actred) <= ftol and prered <= ftol and rho <= 2.0
            xtol_met = pnorm <= xtol * xnorm
            accepted = rho >= _ACCEPT
            if ftol_met or xtol_met:
                if accepted:
                    x, fnorm = x_new, fnorm_new
                return result(4 if ftol_met and xtol_met else (2 if ftol_met else 3), 0.5 * fnorm * fnorm)
            if accepted and nfev >= max_nfev:
                x, fnorm = x_new, fnorm_new
                return result(0, 0.5 * fnorm * fnorm)
            # the Jacobian only where the iteration goes on; a non-finite one rejects the step
            J_new = _jacobian(jac, x_new, J.shape) if accepted else None
            njev += accepted
            if J_new is not None:
                x, r, J, fnorm = x_new, r_new, J_new, fnorm_new
                t = 2.0 * min(rho, 1.0) - 1.0  # the factor is 1/3 for every rho >= 1
                lam = max(lam * max(_SHRINK, 1.0 - t * t * t), _EPS * _EPS)
                nu = 2.0
                break
            lam = min(lam * nu, _LAMBDA_MAX)
            nu = min(2.0 * nu, 2.0**32)
            if nfev >= max_nfev:
                return result(0, 0.5 * fnorm * fnorm)
