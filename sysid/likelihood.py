"""The fit's likelihood: whitened residuals, the SML cost and the covariances of the estimate.

:class:`FitProblem` is the weighted least-squares problem of the frequency-domain maximum likelihood
(sample ML when the noise covariance is a sample covariance): whitened residuals and Jacobian of
the log-parametrized model. Around it: the SML correction factors (:func:`sml_factors`), the
expected cost, the Cramer-Rao bound, the per-line residual test (:class:`ResidualCheck`), the
sandwich covariance and the per-line scores. The derivations: docs/identification.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .frf_data import FRFData
from .model import OUTPUTS, TwoMassParams
from .stats import chi2_sf_even, f_sf_even
from .twomass import FIT_NAMES, model_frf, model_jacobian, sampled_frf

__all__ = [
    "ResidualCheck",
    "cramer_rao",
    "error_cramer_rao",
    "model_prediction",
    "sml_factors",
    "expected_cost",
]
LINEAR_NAMES = ("delay", "k_ground")  # linear (scaled); all others, lag included, log-parametrized (positive)


# --------------------------------------------------------------------------- noise statistics
def sml_factors(dof: int | None, ny: int) -> tuple[float, float]:
    """SML factors ``(a, b)``: ``E[S^-1] = a I`` and ``E[S^-2] = b I`` for a sample covariance.

    ``dof`` None means the covariance is exact (``a = b = 1``). Requires ``dof > ny + 1``.
    """
    if dof is None:
        return 1.0, 1.0
    n, p = float(dof), float(ny)
    if n - p - 1 <= 0:
        raise InputError(
            f"FRF covariance: dof = {dof} with {ny} outputs; a sample-covariance fit needs dof > {ny + 1} "
            f"(at least {ny + 3} periods or realizations)"
        )
    return n / (n - p), n**3 / ((n - p - 1) * (n - p) * (n - p + 1))


def expected_cost(n_lines: int, ny: int, n_free: int, dof: int | None) -> tuple[float, float]:
    """Expected value and standard deviation of the cost at the optimum (see module notes).

    The standard deviation neglects the fitted parameters (they change it by O(n_free / N)).
    """
    a, b = sml_factors(dof, ny)
    N = n_lines * ny
    mean = a * N - (b / a) * n_free / 2.0
    if dof is None:
        var = (2.0 * N - n_free) / 2.0
    else:
        # per line q = (n p / (n - p + 1)) F(2p, 2(n - p + 1))
        n, p = float(dof), float(ny)
        d1, d2 = 2 * p, 2 * (n - p + 1)
        c = n * p / (n - p + 1)
        var_f = 2 * d2**2 * (d1 + d2 - 2) / (d1 * (d2 - 2) ** 2 * (d2 - 4)) if d2 > 4 else math.inf
        var = n_lines * c * c * var_f
    return mean, math.sqrt(var)


def _whitener(cov: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Inverse Cholesky factors ``L_k^-1`` (nf, ny, ny) of the per-line covariances."""
    cov = np.asarray(cov, dtype=complex)
    herm = 0.5 * (cov + np.conj(np.swapaxes(cov, -1, -2)))
    diag = np.real(np.diagonal(herm, axis1=-2, axis2=-1))
    bad = ~np.all(np.isfinite(herm.reshape(len(f), -1)), axis=1) | np.any(diag <= 0, axis=1)
    if np.any(bad):
        k = int(np.argmax(bad))
        raise InputError(
            f"FRF covariance at {f[k]:.6g} Hz: variances {diag[k].tolist()} are not finite and positive "
            "(a fit needs the noise (co)variance at every line)"
        )
    try:
        L = np.linalg.cholesky(herm)
    except np.linalg.LinAlgError:
        eig = np.linalg.eigvalsh(herm)
        k = int(np.argmin(eig.min(axis=1)))
        raise InputError(
            f"FRF covariance at {f[k]:.6g} Hz is not positive definite (smallest eigenvalue {eig[k].min():.3g}); "
            "outputs may be exact copies of each other"
        ) from None
    eye = np.broadcast_to(np.eye(cov.shape[-1]), cov.shape)
    return np.linalg.solve(L, eye)


def cramer_rao(
    params: TwoMassParams, f_hz, cov, outputs=OUTPUTS, free=FIT_NAMES, lag: float = 0.0, k_ground: float = 0.0,
    torques=(), fs: float | None = None,
) -> np.ndarray:
    """Cramer-Rao bound of the ``free`` parameters (their units, not logs) for known noise.

    Parameters
    ----------
    params : TwoMassParams
        True parameters (incl. delay [s]).
    f_hz : array_like, shape (nf,)
        Lines [Hz].
    cov : ndarray, complex, shape (nf, ny, ny)
        True covariance of the measured FRF at each line.
    outputs, free : sequence of str
        FRF outputs and the estimated parameters (names of :data:`FIXABLE_NAMES`).
    lag, k_ground : float
        Actuator lag [s] and motor stiffness to ground [N m/rad] of the true model.
    torques : sequence of TorqueTerm
        Torques of known shape in the model, at their ``coef`` (their names may be in ``free``).
    fs : float, optional
        Sample rate of the sampled-data (ZOH) model; ``params.delay`` is then the effective delay.

    Returns
    -------
    ndarray (n_free, n_free): covariance lower bound.
    """
    f_hz = np.asarray(f_hz, dtype=float)
    Linv = _whitener(cov, f_hz)
    values = _model_values(params, lag, k_ground, fs)
    if fs:
        dG = sampled_frf(values, params.R, f_hz, fs, outputs, jacobian=True)[1]
    else:
        dG = model_jacobian(values, params.R, f_hz, outputs)
    for term in torques:
        _, dt = term.model_term(values, params.R, outputs, jacobian=True)
        dG = {n: d + dt[n] if n in dt else d for n, d in dG.items()}
        dG.update({n: dt[n] for n in term.names})
    cols = []
    for name in free:
        w = np.einsum("kij,kj->ki", Linv, dG[name]).ravel()
        cols.append(np.sqrt(2.0) * np.concatenate([w.real, w.imag]))
    J = np.stack(cols, axis=1)
    return np.linalg.inv(J.T @ J)


def _model_values(params: TwoMassParams, lag: float, k_ground: float, fs: float | None) -> dict:
    """The model's values as the fit holds them: with ``fs`` the delay before the hold (the
    effective ``params.delay`` less the hold's half sample)."""
    values = {**params.as_dict(), "lag": float(lag), "k_ground": float(k_ground)}
    if fs:
        values["delay"] -= 0.5 / fs
    return values


def model_prediction(
    params: TwoMassParams, f_hz, outputs=OUTPUTS, lag: float = 0.0, k_ground: float = 0.0, torques=(),
    fs: float | None = None, coef: dict | None = None,
) -> np.ndarray:
    """The FRF (nf, ny) of the model the fit fits (two-mass, lag, ground stiffness, sampled with
    ``fs``), with the ``torques`` (:class:`TorqueTerm`) at the coefficients ``coef`` (name ->
    value; a name not given at the term's own ``coef``); the arguments as for :func:`cramer_rao`."""
    f_hz = np.asarray(f_hz, dtype=float)
    values = {**_model_values(params, lag, k_ground, fs), **(coef or {})}
    G = sampled_frf(values, params.R, f_hz, fs, outputs) if fs else model_frf(values, params.R, f_hz, outputs)
    for term in torques:
        G = G + term.model_term(values, params.R, outputs)
    return G


def error_cramer_rao(params: TwoMassParams, f_hz, errors, outputs=OUTPUTS, **model) -> tuple[np.ndarray, np.ndarray]:
    """Cramer-Rao bound from the actual error of an FRF over Monte Carlo runs.

    ``errors`` (runs, nf, ny) are the runs' FRFs less what the model predicts at the truth (or the
    FRFs themselves, when every run has the same excitation: only their spread counts). Their
    sample covariance per line about the runs' mean ``S`` (``n = runs - 1`` dof) is the actual error
    covariance, whatever the estimator claims about its own noise. A complex Wishart ``S`` has
    ``E[S^-1] = n / (n - ny) C^-1``: the information from ``S`` is too large by that factor on
    average, so the bound of :func:`cramer_rao` from ``S`` is multiplied by ``n / (n - ny)``. ``model`` as for :func:`cramer_rao` (``free``,
    ``lag``, ``k_ground``, ``torques``, ``fs``). Returns ``(bound, S)``: the bound (n_free, n_free)
    and the covariance (nf, ny, ny).
    """
    E = np.asarray(errors, dtype=complex)
    runs, _nf, ny = E.shape
    n = runs - 1
    if n <= ny + 1:
        raise InputError(f"error covariance: {runs} runs for {ny} outputs; the bound needs at least {ny + 3} runs")
    D = E - E.mean(axis=0)
    S = np.einsum("rki,rkj->kij", D, D.conj()) / n
    return cramer_rao(params, f_hz, S, outputs, **model) * sml_factors(n, ny)[0], S


# --------------------------------------------------------------------------- results
@dataclass(frozen=True)
class ResidualCheck:
    """Per-line normalized residuals and a test for unmodelled dynamics.

    Attributes
    ----------
    f : ndarray (nf,)
        Lines [Hz].
    q : ndarray (nf,)
        ``e_k^H C_k^-1 e_k`` at each line (expected ``a * ny``).
    p_value : ndarray (nf,)
        Probability of a ``q`` at least this large under an adequate model.
    flagged_hz : tuple of float
        Lines in clusters of improbable residuals (three neighbours with p < 0.01, or one with
        p below the Bonferroni level 0.001 / nf).
    lag1_z : float
        z-score of the correlation of whitened residuals between neighbouring lines (white: N(0, 1)).
    adequate : bool
        No flagged line and ``|lag1_z| < 4``.
    """

    f: np.ndarray
    q: np.ndarray
    p_value: np.ndarray
    flagged_hz: tuple
    lag1_z: float
    adequate: bool

    def summary(self) -> dict:
        return {
            "adequate": bool(self.adequate),
            "flagged_hz": [float(x) for x in self.flagged_hz],
            "lag1_z": float(self.lag1_z),
        }


class FitProblem:
    """Whitened residuals of one FRF data set for a set of free parameters."""

    def __init__(self, frf: FRFData, R: float, free: tuple, fixed: dict, fs: float | None = None, friction=()):
        self.friction = tuple(friction)
        self.fs = fs
        self.f = np.asarray(frf.f, dtype=float)
        self.G = np.asarray(frf.G, dtype=complex)
        self.outputs = tuple(frf.outputs)
        self.R = float(R)
        self.free = free
        self.fixed = dict(fixed)
        self.Linv = _whitener(frf.cov, self.f)
        self.tau_scale = 1.0 / (2 * math.pi * self.f[-1])
        # a stiffness unit: the dynamic stiffness |T_M / output| at the first line (J w^2 for an angle)
        self.scales = {"delay": self.tau_scale, "k_ground": 1.0 / abs(self.G[0, 0])}
        # torque coefficients: in units of the torque whose FRF term is as large as the data's
        for term in self.friction:
            level = term.H
            for b, n in enumerate(term.names):
                self.scales[n] = 1.0 / max(float(np.median(np.abs(level[:, b]))), 1e-300)
        self.linear = set(LINEAR_NAMES) | {n for term in self.friction for n in term.names}
        self.WG = np.einsum("kij,kj->ki", self.Linv, self.G)

    def values(self, x: np.ndarray) -> dict:
        v = dict(self.fixed)
        for name, xi in zip(self.free, x):
            v[name] = xi * self.scales[name] if name in self.linear else math.exp(xi)
        return v

    def to_x(self, values: dict) -> np.ndarray:
        # a positive parameter a degenerate fit drove to exp(-inf) = 0 (a lag the data do not
        # determine) restarts from the smallest positive number instead of failing
        return np.array(
            [values.get(n, 0.0) / self.scales[n] if n in self.linear else math.log(max(values[n], 1e-300)) for n in self.free],
            dtype=float,
        )

    def _stack(self, w: np.ndarray) -> np.ndarray:
        w = w.ravel()
        return np.sqrt(2.0) * np.concatenate([w.real, w.imag])

    def model(self, values: dict, jacobian: bool = False):
        if self.fs:
            out = sampled_frf(values, self.R, self.f, self.fs, self.outputs, jacobian=jacobian)
        else:
            out = model_frf(values, self.R, self.f, self.outputs, jacobian=jacobian)
        if not self.friction:
            return out
        G, dG = out if jacobian else (out, None)
        for term in self.friction:
            if not jacobian:
                G = G + term.model_term(values, self.R, self.outputs)
                continue
            t, dt = term.model_term(values, self.R, self.outputs, jacobian=True)
            G = G + t
            dG = {n: d + dt[n] if n in dt else d for n, d in dG.items()}
            dG.update({n: dt[n] for n in term.names})
        return (G, dG) if jacobian else G

    def residual(self, x: np.ndarray) -> np.ndarray:
        # a trial step far outside the physical range (overflow) gets a huge residual: LM rejects it
        try:
            with np.errstate(over="raise", invalid="raise", divide="raise"):
                G = self.model(self.values(x))
                r = self._stack(self.WG - np.einsum("kij,kj->ki", self.Linv, G))
        except (OverflowError, FloatingPointError, ZeroDivisionError):
            return np.full(2 * self.WG.size, 1e100)
        return r

    def jac(self, x: np.ndarray) -> np.ndarray:
        v = self.values(x)
        _, dG = self.model(v, jacobian=True)
        cols = []
        for name in self.free:
            scale = self.scales[name] if name in self.linear else v[name]
            cols.append(-self._stack(np.einsum("kij,kj->ki", self.Linv, dG[name] * scale)))
        return np.stack(cols, axis=1)


def check_residuals(prob: FitProblem, values: dict, dof: int | None) -> ResidualCheck:
    ny = len(prob.outputs)
    G = prob.model(values)
    w = prob.WG - np.einsum("kij,kj->ki", prob.Linv, G)
    q = np.sum(np.abs(w) ** 2, axis=1)
    if dof is None:
        pv = chi2_sf_even(2 * q, 2 * ny)
    else:
        n, p = float(dof), float(ny)
        pv = f_sf_even(q * (n - p + 1) / (n * p), 2 * p, 2 * (n - p + 1))
    nf = len(q)
    low = pv < 0.01
    cluster = np.zeros(nf, dtype=bool)
    if nf >= 3:
        run = low[:-2] & low[1:-1] & low[2:]
        for k in np.flatnonzero(run):
            cluster[k : k + 3] = True
    single = pv < 0.001 / max(nf, 1)
    flagged = cluster | single
    # whiteness across frequency: correlation of neighbouring whitened residuals (real-stacked)
    if nf >= 4:
        a = np.concatenate([w[:-1].real.ravel(), w[:-1].imag.ravel()])
        b = np.concatenate([w[1:].real.ravel(), w[1:].imag.ravel()])
        rho = float(np.dot(a, b) / math.sqrt(np.dot(a, a) * np.dot(b, b)))
        z = rho * math.sqrt(len(a))
    else:
        z = 0.0
    return ResidualCheck(
        f=prob.f.copy(),
        q=q,
        p_value=pv,
        flagged_hz=tuple(float(x) for x in prob.f[flagged]),
        lag1_z=z,
        adequate=bool(not np.any(flagged) and abs(z) < 4.0),
    )


def unidentifiable(info: np.ndarray, free) -> tuple:
    """The free parameters that the information's weakest direction moves (its eigenvector of the
    smallest eigenvalue, after scaling the information to unit diagonal), the most moved first."""
    diag = np.diag(info)
    if not np.all(np.isfinite(info)) or np.any(diag <= 0):
        return (free[int(np.argmin(np.nan_to_num(diag, nan=-np.inf)))],)  # one the model does not depend on
    d = np.sqrt(diag)
    _w, v = np.linalg.eigh(info / np.outer(d, d))
    weak = np.abs(v[:, 0])
    order = np.argsort(weak)[::-1]
    return tuple(free[i] for i in order if weak[i] >= 0.3)


def sandwich_cov(prob: FitProblem, x: np.ndarray, Jr: np.ndarray) -> np.ndarray:
    """Covariance of the estimates (in ``x``) from the residuals, whatever the weights.

    The weighted least-squares estimate with whitened residuals ``r`` and Jacobian ``J`` has
    ``cov(x) = A^-1 (J^T S J) A^-1``, ``A = J^T J``, ``S = cov(r)``. In the real stacking of ``r``
    a per-line complex covariance ``C_k`` is ``S = [[Re C, -Im C], [Im C, Re C]]``, so
    ``J^T S J = Re sum_k J_k^H C_k J_k`` with ``J_k`` the complex Jacobian rows of line ``k``.
    ``C_k`` is estimated from ``r_k r_k^H`` (White's heteroscedasticity-consistent estimator with
    the leverage correction HC2 of MacKinnon and White: ``r_k`` scaled by ``(I - H_kk / 2)^-1/2``,
    ``H_kk`` the line's block of the hat matrix ``J A^-1 J^H``, which makes it unbiased for
    errors of equal covariance): consistent for errors independent across lines whatever their
    per-line covariance (noise and stochastic distortion alike), and blind to error components
    the parameters absorb.
    """
    A_inv, g = line_scores(prob, x, Jr)
    meat = np.real(g.T @ g.conj())
    cov_x = A_inv @ meat @ A_inv
    return 0.5 * (cov_x + cov_x.T)


def line_scores(prob: FitProblem, x: np.ndarray, Jr: np.ndarray, residual_map=None,
                residual: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(A^-1, g)``: the inverse Gauss-Newton information ``(J^T J)^-1`` (in ``x``) and each
    line's score ``g_k = J_k^H (I - H_kk / 2)^(-1/2) r_k`` (nf, n_x) complex, with the leverage
    correction HC2 of :func:`sandwich_cov`; the real-stacked score of line ``k`` is ``sqrt(2) Re g_k``.
    ``residual_map`` (optional) maps the corrected residuals (nf, ny) before the Jacobian weighs
    them (:func:`sysid.uncertainty.smooth_out`: the smooth misfit taken out); ``residual`` (optional)
    replaces the fit's real-stacked whitened residuals at ``x`` (those of an extended model)."""
    nf, ny = prob.WG.shape
    half = nf * ny
    n = Jr.shape[1]
    Jc = (Jr[:half] + 1j * Jr[half:]).reshape(nf, ny, n)
    r = prob.residual(x) if residual is None else residual
    rc = ((r[:half] + 1j * r[half:]) / math.sqrt(2.0)).reshape(nf, ny)  # whitened complex residuals
    A_inv = np.linalg.inv(Jr.T @ Jr)
    # leverage correction (HC2): the residuals of line k have covariance I - H_kk / 2 (complex
    # form of the hat matrix's block), smaller than the errors' where a few lines carry a
    # parameter (D_M at the lowest lines); scaling by (I - H_kk / 2)^(-1/2) undoes that shrinkage
    Hk = 0.5 * np.einsum("kip,pq,kjq->kij", Jc, A_inv, Jc.conj())
    lam, V = np.linalg.eigh(np.eye(ny)[None] - Hk)
    shrink = np.einsum("kij,kj,klj->kil", V, np.clip(lam, 1e-6, None) ** -0.5, V.conj())
    u = np.einsum("kij,kj->ki", shrink, rc)
    if residual_map is not None:
        u = residual_map(u)
    g = np.einsum("kip,ki->kp", Jc.conj(), u)
    return A_inv, g
