"""Grey-box fit of the two-mass model to measured FRFs (frequency-domain ML / SML).

The estimator
-------------
At every line ``k`` the measured FRF vector ``G_k`` (outputs of :class:`~sysid.frf_data.FRFData`)
differs from the model by ``e_k(theta) = G_k - G(theta, s_k) exp(-s_k tau)``. With circular
complex Gaussian errors of covariance ``C_k`` (correlated across outputs: torque ripple and
friction enter every output), the negative log-likelihood is, up to constants, the cost

    V(theta) = sum_k e_k^H C_k^-1 e_k,

which is minimised by Levenberg-Marquardt on the whitened residuals ``L_k^-1 e_k``
(``C_k = L_k L_k^H``), stacked as real and imaginary parts times sqrt(2) so that each real
residual has unit variance. The parameters are ``log J_M, log J_L, log D_M, log D_L, log K``
(positive by construction) and the delay ``tau`` in units of ``1 / (2 pi f_max)``.

Sample maximum likelihood (SML)
-------------------------------
When ``C_k`` is a sample covariance with ``n = frf.dof`` degrees of freedom (``n`` = periods - 1)
it is ``C^1/2 S C^1/2`` with ``n S`` complex Wishart ``CW_p(n, I)``, ``p`` = number of outputs,
independent of the sample mean ``G_k``. The complex Wishart moments

    E[S^-1]  = a I,   a = n / (n - p)
    E[S^-2]  = b I,   b = n^3 / ((n - p - 1)(n - p)(n - p + 1))

give, after linearising the estimator around the truth and averaging over many lines:

* expected cost ``E[V] = a N - (b / a) n_theta / 2`` (``N`` = lines x outputs); for known ``C``
  (``a = b = 1``) this is ``N - n_theta / 2`` (``2 V`` is chi-square with ``2 N - n_theta`` dof);
* the Gauss-Newton inverse ``(J^T J)^-1`` evaluated with ``C_hat`` is about ``CRB / a``, while the
  true covariance of the estimate is ``(b / a^2) CRB``; the reported covariance is therefore
  ``(b / a) (J^T J)^-1``, with ``b / a = n^2 / ((n - p)^2 - 1)`` (``(M - 1) / (M - 3)`` for one
  output, Pintelon and Schoukens' SML result);
* the efficiency loss of SML against the Cramer-Rao bound with known noise is
  ``sqrt(b) / a = sqrt(n (n - p) / ((n - p)^2 - 1))`` in standard deviation.

Best linear approximation with stochastic distortion
----------------------------------------------------
When ``frf.cov_noise`` is given (several realizations whose spread exceeds the noise), the fit
weights with the noise covariance, as SML, but reports the sandwich covariance
``A^-1 (J^T S J) A^-1`` with ``S`` from the residuals (:func:`_sandwich`, method "sml-bla"). The
same sandwich serves every FRF estimated from periodic logs (``meta["estimator"]``): the local
polynomial's noise estimate at the lowest lines carries the leakage of the angles' random walk
(a 1/f^2 spectrum a quadratic does not follow), which made the SML covariance of D_L 1.46 times
the 50-run spread on a bench without friction and cogging (1.23 with the sandwich). Most
of the spread between realizations is a realization-dependent operating point the nuisance
terms absorb (on the paper bench, cogging's spring to ground differs with the angle held): fits
of single realizations have a normalized cost of 1 against the noise alone, while their spread
exceeds the noise several times. Weights that counted that spread as noise lost efficiency; any
genuine distortion left shows in the normalized cost and is covered by the sandwich. The
sandwich corrects each line's residual for its leverage (HC2): where a few lines carry a
parameter (D_M and J_M at the lowest lines) the fit shrinks their residuals, and the uncorrected
estimator reported 0.67 of D_M's variance on 14 lines, and on the cobot bench 0.66 of D_M's
spread as its stddev (0.70 with the correction).

Per-line residual test: ``q_k = e_k^H C_hat_k^-1 e_k`` is a complex Hotelling T^2 with
``q (n - p + 1) / (n p) ~ F(2 p, 2 (n - p + 1))`` (``2 q ~ chi2(2 p)`` for known ``C``).

Model errors that bias the fit, and what is done about them
-----------------------------------------------------------
* Delay: actuation, computation and the zero-order hold (half a sample) are one pure delay,
  estimated by default; leaving it out biases the damping (the cost shows it).
* Current loop: a first-order lag ``1 / (1 + s lag)`` is a delay in phase but droops in magnitude;
  at high SNR it biases J_M and the damping. ``estimate_lag=True`` (or ``fix={"lag": ...}``)
  models it; it is reported in the ``[fit]`` table.
* Cogging (detent) torque ``-A sin(n theta_M + phi)``: around the angle ``theta_0`` it holds,
  its best linear approximation is a spring to ground at the motor, ``k_g = A n cos(n theta_0 + phi)
  exp(-n^2 sigma^2 / 2)`` for a Gaussian motion of rms ``sigma`` (Bussgang), of either sign. The
  model's denominator becomes ``D(s) + k_g (J_L s^2 + D_L s + K)`` (numerators unchanged); at the
  lowest lines it changes ``|theta_M / T_M|`` by ``k_g / (J w^2)``, which biases the inertias by
  many standard deviations when the SNR is high. ``estimate_ground`` models it (default: when the
  likelihood ratio calls for it, like the lag); it is reported in the ``[fit]`` table. A motor
  that travels several cogging periods (a fast motor behind a large gear ratio) sees cogging as
  a nonlinear distortion instead, which on the cobot joint doubled J_M's spread: :func:`fit_logs`
  scans the orders it travels three periods of and models those the data call for as torques
  of known shape ``sin``/``cos(n theta_M)`` (:func:`_cogging_scan`).
* Coulomb friction: the best linear approximation of ``F_c sign(omega)`` is viscous damping,
  ``F_c sqrt(2/pi) / sigma_omega`` for a Gaussian velocity (Bussgang), so D_M comes out too large
  (on the paper bench at 0.2 N m rms +20 % to +160 % depending on F_c, on a cobot joint +230 %).
  :func:`fit_logs` estimates the friction ``F(omega) = (F_c + dF exp(-(omega/v_s)^2)) sign(omega)``
  of each side (the Stribeck term only when the data call for it) from the motor and the load
  equations of the period-averaged log (:func:`friction_estimate`: the harmonics of
  ``sign(omega)`` separate it from the viscous damping, which the FRF at the excited lines
  cannot). The final fit models it as a known torque on the plant: with ``H`` the measured FRF
  from the motor torque to ``F(omega)``, the motor side enters as ``-P_M H``, the load side as
  ``G_dL H`` (:class:`TorqueTerm`), and the friction's uncertainty is propagated into the
  covariance of all parameters. Compensating the motor torque in the time domain instead
  (``tau_m - F(omega(t + delay))``) hinged on timing: a friction step misplaced by ``dt`` is a
  torque ``~ 2 F_c delta(omega) alpha dt``, which the fit takes for inertia; on the cobot joint
  half a sample moved J_M by 8 standard deviations and its 50-run spread stayed at 3 times its
  noise bound. The friction signals take the velocity from the angle by the central or the
  fourth-order difference, whichever errs less on the log (:func:`sample_velocity`), since the
  crossings decide their pattern. The Stribeck term
  is tried again in the FRF fit, which determines friction far better than the regression
  (:func:`_stribeck_scan`), and its velocity is fitted there (:func:`_stribeck_refine`): a
  velocity left on a grid point a factor 1.8 off mis-shapes the term, and the error, a different
  one in each realization, put D_M outside its 95 % interval in 14 % of the cobot bench's logs.

Initial values come from the data only: resonance and anti-resonance from the extrema of
``|theta_M / T_M| w^2`` (or the resonance of the other outputs), the total inertia from the
magnitude level, damping and delay from a coarse grid of the cost; a multi-start over the
inertia split, stiffness and delay follows when the local fit is poor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from dataclasses import replace as _replace
from functools import cached_property

import numpy as np

from .conventions import logs_notes
from .errors import ConvergenceError, InputError
from .frf_data import FRFData, take_lines
from .leakage import leakage_apply, leakage_rows
from .lm import levenberg_marquardt  # not scipy.optimize: its import costs more than a fit
from .log_frf import fill_dropped_periodic, frf_from_logs, steady_records

from .model import OUTPUTS, PARAMETER_NAMES, TwoMassParams
from .params import ParamFile
from .stats import NORMAL_975, chi2_sf_even, f_sf_even
from .uncertainty import BAND_CUT, Uncertainty, assess
from .units import parameter_units

__all__ = [
    "FIT_NAMES",
    "FIXABLE_NAMES",
    "FitResult",
    "ResidualCheck",
    "fit_two_mass",
    "initial_guess",
    "model_frf",
    "model_jacobian",
    "sampled_frf",
    "fitted_frf",
    "ALIASES",
    "cramer_rao",
    "sml_factors",
    "expected_cost",
    "parse_fix",
    "synthetic_frf",
    "CoulombEstimate",
    "TorqueTerm",
    "plant_frf",
    "friction_estimate",
    "fit_logs",
    "with_model_error",
]

#: Names a fit can estimate or fix, in order: the physical parameters and the delay [s].
FIT_NAMES = PARAMETER_NAMES + ("delay",)
#: Also fixable or (``estimate_lag``) estimable: the time constant ``lag`` [s] of a first-order
#: actuator (current-loop) lag ``1 / (1 + s lag)``, reported in the ``[fit]`` table.
#: ``k_ground`` [N m/rad] is a stiffness from the motor to ground, of either sign (the linear part of
#: cogging), fixable or (``estimate_ground``) estimable, reported in the ``[fit]`` table.
FIXABLE_NAMES = FIT_NAMES + ("lag", "k_ground")
#: Nuisance terms of the fit model that are not two-mass parameters.
EXTRA_NAMES = ("lag", "k_ground")
_LINEAR = ("delay", "k_ground")  # linear (scaled); all others, lag included, log-parametrized (positive)

_MAX_NFEV = 400
_SCREEN_NFEV = 25
_CORR_WARN = 0.995
_REL_SD_WARN = 0.3


# --------------------------------------------------------------------------- model and Jacobian
def _poly(p: dict, R: float, s: np.ndarray):
    """Denominator D(s) of eq. (8) and its derivatives with respect to J_M, J_L, D_M, D_L, K.

    With a motor stiffness to ground ``p["k_ground"]`` the denominator gains
    ``k_ground (J_L s^2 + D_L s + K)``, and ``dD`` then has a ``k_ground`` entry too.
    """
    JM, JL, DM, DL, K = (p[n] for n in PARAMETER_NAMES)
    R2 = R * R
    s2, s3 = s * s, s * s * s
    D = s * (JM * JL * s3 + (JL * DM + JM * DL) * s2 + (K * JM + K * JL / R2 + DM * DL) * s + K * DM + K * DL / R2)
    dD = {
        "J_M": s * (JL * s3 + DL * s2 + K * s),
        "J_L": s * (JM * s3 + DM * s2 + K * s / R2),
        "D_M": s * (JL * s2 + DL * s + K),
        "D_L": s * (JM * s2 + DM * s + K / R2),
        "K": s * ((JM + JL / R2) * s + DM + DL / R2),
    }
    kg = float(p.get("k_ground", 0.0))
    load = JL * s2 + DL * s + K
    dD["k_ground"] = load
    if kg:
        D = D + kg * load
        dD["J_L"] = dD["J_L"] + kg * s2
        dD["D_L"] = dD["D_L"] + kg * s
        dD["K"] = dD["K"] + kg
    return D, dD


def _numerators(p: dict, R: float, s: np.ndarray, output: str):
    """Numerator of T_M -> ``output`` and its nonzero parameter derivatives."""
    JL, DL, K = p["J_L"], p["D_L"], p["K"]
    s2 = s * s
    if output == "theta_m":
        return JL * s2 + DL * s + K, {"J_L": s2, "D_L": s, "K": np.ones_like(s)}
    if output == "theta_l":
        return np.full_like(s, K / R), {"K": np.full_like(s, 1.0 / R)}
    if output == "tau_s":
        return (K / R) * (JL * s2 + DL * s), {"J_L": (K / R) * s2, "D_L": (K / R) * s, "K": (JL * s2 + DL * s) / R}
    raise InputError(f"output {output!r}: expected one of {', '.join(OUTPUTS)}")


def _load_numerators(p: dict, R: float, s: np.ndarray, output: str):
    """Numerator of d_L -> ``output`` (a load torque opposing the load, eqs. 6, 7, 13) and its
    nonzero parameter derivatives (``k_ground`` included)."""
    JM, DM, K = p["J_M"], p["D_M"], p["K"]
    kg = float(p.get("k_ground", 0.0))
    s2 = s * s
    one = np.ones_like(s)
    if output == "theta_m":
        return np.full_like(s, -K / R), {"K": -one / R}
    if output == "theta_l":
        return -(JM * s2 + DM * s + kg + K / (R * R)), {"J_M": -s2, "D_M": -s, "k_ground": -one, "K": -one / (R * R)}
    if output == "tau_s":
        m = JM * s2 + DM * s + kg
        return K * m, {"J_M": K * s2, "D_M": K * s, "k_ground": K * one, "K": m}
    raise InputError(f"output {output!r}: expected one of {', '.join(OUTPUTS)}")


def plant_frf(values: dict, R: float, f_hz: np.ndarray, outputs=OUTPUTS, source: str = "motor", jacobian: bool = False):
    """The mechanics alone, without actuator (no delay, lag or hold): from a torque on the motor
    (``source="motor"``, eqs. 4, 5, 12) or a load torque ``d_L`` (``"load"``, eqs. 6, 7, 13).

    Friction acts there: on the plant directly, not through the drive. Returns ``G`` (nf, ny)
    and, with ``jacobian``, ``dG / dvalue`` for the physical parameters and ``k_ground``.
    """
    s = 2j * np.pi * np.asarray(f_hz, dtype=float)
    D, dD = _poly(values, R, s)
    numerators = _numerators if source == "motor" else _load_numerators
    parts = [numerators(values, R, s, out) for out in outputs]
    inv = (1.0 / D)[:, None]
    G = np.stack([N for N, _ in parts], axis=-1) * inv
    if not jacobian:
        return G
    zero = np.zeros_like(s)
    dG = {}
    for name in PARAMETER_NAMES + ("k_ground",):
        d = -G * dD[name][:, None]
        if any(name in dd for _, dd in parts):  # a numerator depends on the parameter
            d += np.stack([dd.get(name, zero) for _, dd in parts], axis=-1)
        dG[name] = d * inv
    return G, dG


def model_frf(values: dict, R: float, f_hz: np.ndarray, outputs=OUTPUTS, jacobian: bool = False):
    """Model FRF with input delay, optionally with its derivatives.

    Parameters
    ----------
    values : dict
        ``J_M, J_L`` [kg m^2], ``D_M, D_L`` [N m s/rad], ``K`` [N m/rad], ``delay`` [s], optional
        ``lag`` [s] (first-order actuator lag ``1 / (1 + s lag)``) and ``k_ground`` [N m/rad]
        (motor stiffness to ground).
    R : float
        Gear ratio.
    f_hz : array_like
        Frequencies [Hz].
    outputs : sequence of str
        Outputs, subset of ``("theta_m", "theta_l", "tau_s")``.
    jacobian : bool
        Also return ``dG / dvalue`` for every name of :data:`FIXABLE_NAMES`.

    Returns
    -------
    G : ndarray, complex, shape (nf, ny)
    dG : dict name -> ndarray (nf, ny), only when ``jacobian`` is True.
    """
    f_hz = np.asarray(f_hz, dtype=float)
    s = 2j * np.pi * f_hz
    lag = float(values.get("lag", 0.0))
    act = np.exp(-s * float(values.get("delay", 0.0)))
    if lag:
        act = act / (1.0 + s * lag)
    act = act[:, None]
    if not jacobian:
        return plant_frf(values, R, f_hz, outputs) * act
    g, dg = plant_frf(values, R, f_hz, outputs, jacobian=True)
    G = g * act
    dG = {n: d * act for n, d in dg.items()}
    dG["delay"] = -s[:, None] * G
    dG["lag"] = -s[:, None] * G / (1.0 + s[:, None] * lag)
    return G, dG


def model_jacobian(values: dict, R: float, f_hz: np.ndarray, outputs=OUTPUTS) -> dict:
    """``dG / dvalue`` of :func:`model_frf` for every name of :data:`FIT_NAMES` (nf, ny) each."""
    return model_frf(values, R, f_hz, outputs, jacobian=True)[1]


#: Aliases summed each side by :func:`sampled_frf` (the terms fall off as 1/k^3).
ALIASES = 6


def fitted_frf(
    params: TwoMassParams, f_hz, outputs=OUTPUTS, lag: float = 0.0, fs: float | None = None, k_ground: float = 0.0
) -> np.ndarray:
    """The fitted model's FRF at ``f_hz`` [Hz], shape (nf, ny), as :func:`fit_two_mass` fits it.

    ``params.delay`` is the effective delay (the hold's half sample included), ``lag`` the
    actuator lag [s], ``k_ground`` the motor stiffness to ground [N m/rad] and ``fs`` [Hz], when
    given, selects the exact sampled-data (ZOH) model. A parameter file carries them in its
    ``[fit]`` table (``actuator_lag``, ``motor_ground_stiffness``, ``fs``).
    """
    v = {**params.as_dict(), "lag": float(lag), "k_ground": float(k_ground)}
    if fs:
        v["delay"] = v["delay"] - 0.5 / fs
        return sampled_frf(v, params.R, np.asarray(f_hz, dtype=float), fs, tuple(outputs))
    return model_frf(v, params.R, np.asarray(f_hz, dtype=float), tuple(outputs))


def sampled_frf(values: dict, R: float, f_hz: np.ndarray, fs: float, outputs=OUTPUTS, jacobian: bool = False):
    """FRF of the sampled-data system: zero-order hold, continuous plant, sampled outputs.

    ``G_d(f) = sum_k G(f + k fs) Z(f + k fs)`` with ``Z(nu) = (1 - exp(-j 2 pi f / fs)) / (j 2 pi nu / fs)``
    (Poisson sum, ``|k| <= ALIASES``); ``values["delay"]`` is then the delay before the hold
    (actuation, computation), without the half sample the hold adds. This is the exact response of
    a digital controller's command to its sampled sensors; :func:`model_frf` with the delay plus
    half a sample approximates it to O((f / fs)^2).
    """
    f_hz = np.asarray(f_hz, dtype=float)
    k = np.arange(-ALIASES, ALIASES + 1, dtype=float)
    F = f_hz[None, :] + k[:, None] * fs  # (nk, nf)
    zoh = (1 - np.exp(-2j * np.pi * f_hz / fs))[None, :] / (2j * np.pi * F / fs)
    out = model_frf(values, R, F.ravel(), outputs, jacobian=jacobian)
    nk, nf = F.shape
    if not jacobian:
        return np.sum(out.reshape(nk, nf, -1) * zoh[:, :, None], axis=0)
    G, dG = out
    G = np.sum(G.reshape(nk, nf, -1) * zoh[:, :, None], axis=0)
    return G, {n: np.sum(d.reshape(nk, nf, -1) * zoh[:, :, None], axis=0) for n, d in dG.items()}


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
    values = {**params.as_dict(), "lag": lag, "k_ground": k_ground}
    if fs:
        values["delay"] -= 0.5 / fs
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


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_two_mass`.

    Attributes
    ----------
    params : TwoMassParams
        Estimates (SI; delay [s]), fixed values included.
    stddev : dict
        One standard deviation of every name of :data:`FIT_NAMES` (0 for fixed ones), SI units.
    cov : ndarray (n_free, n_free)
        Covariance of the free parameters in their units, order ``names``.
    names : tuple of str
        Free parameters.
    correlation : ndarray (n_free, n_free)
    fixed : dict
        Fixed parameters and their values.
    cost, expected_cost, cost_std : float
        ``V = sum e^H C^-1 e`` at the optimum, its expected value and spread for an adequate model.
    normalized_cost : float
        ``cost / expected_cost`` (about 1 when model and noise levels are adequate).
    fit_percent : dict
        Per output ``100 (1 - RMS_k |G_meas - G_model| / |G_meas|)``.
    residual_check : ResidualCheck
    warnings : list of str
    converged : bool
    n_iter : int
        Function evaluations of the final local fit.
    frf : FRFData
        The data fitted.
    dof : int or None
        Degrees of freedom of the covariance weighting (None: taken as exact).
    method : str
        Estimator description.
    starts : int
        Number of starting points tried.
    initial : TwoMassParams
        The data-driven starting point (best of the candidates).
    friction : CoulombEstimate or None
        Motor Coulomb friction, when estimated from logs (:func:`fit_logs`).
    lag : float
        Actuator lag time constant [s] (0 unless estimated or fixed); its stddev is ``stddev["lag"]``.
    fs : float or None
        Sample rate [Hz] of the sampled-data (zero-order hold) model, None for the continuous one.
    k_ground : float
        Motor stiffness to ground [N m/rad] (0 unless estimated or fixed); stddev ``stddev["k_ground"]``.
    torques : dict
        Coefficient name -> ``(value, stddev)`` [N m] of the :class:`TorqueTerm` torques fitted
        (friction ``coulomb_m``, ``stribeck_m``, ``coulomb_l``, ...; cogging ``cogging6_sin``, ...).
    torque_terms : tuple of TorqueTerm
        Those torques' terms (their measured FRFs), as the fit modelled them.
    covariance : str
        ``"model"``: ``(b / a) (J^T J)^-1`` from the noise covariance (SML); ``"sandwich"``: from
        the residuals (:func:`_sandwich`), for FRFs estimated from logs.
    """

    params: TwoMassParams
    stddev: dict
    cov: np.ndarray
    names: tuple
    correlation: np.ndarray
    fixed: dict
    cost: float
    expected_cost: float
    cost_std: float
    normalized_cost: float
    fit_percent: dict
    residual_check: ResidualCheck
    warnings: list
    converged: bool
    n_iter: int
    frf: FRFData
    dof: int | None = None
    method: str = "ml"
    starts: int = 1
    initial: TwoMassParams | None = None
    friction: "CoulombEstimate | None" = None
    lag: float = 0.0
    friction_load: "CoulombEstimate | None" = None
    fs: float | None = None
    k_ground: float = 0.0
    torques: dict = field(default_factory=dict)
    torque_terms: tuple = ()
    covariance: str = "model"
    #: the input is a measured signal (continuous model, delay of either sign)
    measured_input: bool = False
    #: which uncertainty ``stddev`` is and why (:func:`with_model_error`); None: the fit's own
    uncertainty: "Uncertainty | None" = None
    #: the automatic cogging scan: ``{"tried": [orders], "found": [orders], "motor_range": rad}``
    #: (empty when not run)
    cogging_scan: dict = field(default_factory=dict)
    #: the whitened problem and its optimum (for score tests of further terms)
    problem: tuple = field(default=(), repr=False, compare=False)

    @property
    def per_amp(self) -> bool:
        """True when the torque was a current without a torque constant (K_t = 1): the inertias,
        damping and stiffness are then per N m/A."""
        return isinstance(self.frf.meta, dict) and self.frf.meta.get("torque_unit") == "A"

    @property
    def units(self) -> dict:
        """Units of the parameters as reported (``... per N m/A`` when :attr:`per_amp`)."""
        return parameter_units(self.per_amp)

    def interval95(self) -> dict:
        """95 % confidence intervals (normal approximation) for every parameter, SI units."""
        z = NORMAL_975
        values = self.params.as_dict()
        return {n: (values[n] - z * self.stddev[n], values[n] + z * self.stddev[n]) for n in FIT_NAMES}

    def model(self) -> np.ndarray:
        """Model FRF at the data's lines (nf, ny), as fitted (sampled-data model when ``fs``)."""
        return fitted_frf(self.params, self.frf.f, self.frf.outputs, lag=self.lag, fs=self.fs, k_ground=self.k_ground)

    def fit_table(self) -> dict:
        """The ``[fit]`` table of the parameter file."""
        table = {
            "method": self.method,
            "outputs": list(self.frf.outputs),
            "lines": int(len(self.frf.f)),
            "band_hz": [float(self.frf.f[0]), float(self.frf.f[-1])],
            "dof": int(self.dof) if self.dof is not None else -1,
            "cost": float(self.cost),
            "expected_cost": float(self.expected_cost),
            "normalized_cost": float(self.normalized_cost),
            "fit_percent": {k: float(v) for k, v in self.fit_percent.items()},
            "converged": bool(self.converged),
            "function_evaluations": int(self.n_iter),
            "model": "sampled-zoh" if self.fs else "continuous",
            "input": "measured" if self.measured_input else "command",
            "covariance": self.covariance,
            "starts": int(self.starts),
            "fixed": {k: float(v) for k, v in self.fixed.items()},
            "residual_check": self.residual_check.summary(),
            "warnings": list(self.warnings),
        }
        if self.fs:
            table["fs"] = float(self.fs)
            table["delay_before_hold"] = float(self.params.delay - 0.5 / self.fs)
        if self.lag or "lag" in self.stddev:  # estimated or fixed: the model needs it
            table["actuator_lag"] = float(self.lag)
            table["actuator_lag_stddev"] = float(self.stddev.get("lag", 0.0))
        if self.k_ground or "k_ground" in self.stddev:
            table["motor_ground_stiffness"] = float(self.k_ground)
            table["motor_ground_stiffness_stddev"] = float(self.stddev.get("k_ground", 0.0))
        if self.friction is not None:
            table["friction"] = self.friction.as_table()
        if self.friction_load is not None:
            table["friction_load"] = self.friction_load.as_table()
        if self.torques:
            table["torques"] = {n: {"value": v, "stddev": sd} for n, (v, sd) in self.torques.items()}
        if self.uncertainty is not None:
            table["uncertainty"] = self.uncertainty.to_dict()
        if self.cogging_scan:
            table["cogging_scan"] = {k: [int(n) for n in v] if isinstance(v, list) else float(v)
                                     for k, v in self.cogging_scan.items()}
        return table

    def units_table(self) -> dict:
        """The ``[units]`` table of the parameter file: each parameter's unit, and the torque's."""
        table = {n: u for n, u in self.units.items() if n in FIT_NAMES}
        table["torque"] = ("A (a current, no torque constant: K_t = 1, the parameters are per N m/A)"
                           if self.per_amp else "N m")
        return table

    def correlation_table(self) -> dict:
        return {"names": list(self.names), "matrix": [[float(x) for x in row] for row in self.correlation]}

    def to_paramfile(self, provenance: dict | None = None) -> ParamFile:
        """The parameter file (docs/file-formats.md) with ``[fit]`` and ``[correlation]`` tables."""
        values = self.params.as_dict()
        return ParamFile(
            R=self.params.R,
            parameters={n: float(values[n]) for n in FIT_NAMES},
            stddev={n: float(self.stddev[n]) for n in FIT_NAMES},
            provenance=dict(provenance or {}),
            tables={"fit": self.fit_table(), "correlation": self.correlation_table(), "units": self.units_table()},
        )


# --------------------------------------------------------------------------- helpers
def parse_fix(entries) -> dict:
    """Parse ``NAME=VALUE`` strings (``--fix K=93.6``) into a dict of SI floats."""
    out: dict = {}
    for entry in entries or ():
        if "=" not in entry:
            raise InputError(f"--fix {entry!r}: expected NAME=VALUE with NAME one of {', '.join(FIXABLE_NAMES)}")
        name, text = (x.strip() for x in entry.split("=", 1))
        if name not in FIXABLE_NAMES:
            raise InputError(f"--fix {entry!r}: unknown parameter {name!r}, expected one of {', '.join(FIXABLE_NAMES)}")
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"--fix {entry!r}: {text!r} is not a number") from None
        out[name] = value
    return out


def _check_fix(fix: dict) -> dict:
    fixed = {}
    for name, value in (fix or {}).items():
        if name not in FIXABLE_NAMES:
            raise InputError(f"fix: unknown parameter {name!r}, expected one of {', '.join(FIXABLE_NAMES)}")
        v = float(value)
        if name == "k_ground":  # a spring to ground of either sign
            if not math.isfinite(v):
                raise InputError(f"fix: k_ground = {value!r} must be finite")
            fixed[name] = v
            continue
        if not math.isfinite(v) or v < 0 or (v == 0 and name in ("J_M", "J_L", "K")):
            rule = "> 0" if name in ("J_M", "J_L", "K") else ">= 0"
            raise InputError(f"fix: {name} = {value!r} must be finite and {rule}")
        if v == 0 and name in ("D_M", "D_L"):
            raise InputError(f"fix: {name} = 0 cannot be fitted around (log parametrization); use a small value > 0")
        fixed[name] = v
    return fixed


@dataclass(frozen=True)
class TorqueTerm:
    """A torque of known shape and unknown size acting on the plant (friction, cogging).

    The torque is ``h @ coef``, ``h`` basis signals of the log (``sign(omega)``, a Stribeck
    shape, ``sin``/``cos(n theta_M)``), and acts on the plant directly, not through the drive:
    the measured FRF is ``G - (P_M h) @ coef`` for a torque on the motor (opposing the drive) and
    ``G + (G_dL h) @ coef`` for one on the load (:func:`plant_frf`; ``d_L`` opposes the load),
    where ``(P h)`` is the estimator's FRF from the motor torque to the basis signals as they
    reach each output through the plant ``P``. That is linear in ``P`` on the record's bins
    (:func:`sysid.leakage.leakage_map`): ``groups`` holds, per group of basis signals, the bin
    frequencies ``fu`` [Hz] (nu,), per line the indices ``idx`` (nf, ne) into them and the
    weights ``A`` (nb_g, nf, ne), so that basis ``b`` reaches the outputs as
    ``sum_e A[b, :, e] P(fu[idx[:, e]])``. Terms measured at the lines alone
    (:meth:`at_lines`: ``P`` taken as flat over each line's bins) have one entry per line. The
    coefficients ``names`` are parameters of the fit (linear), started at ``coef``. The measured
    FRFs carry the realization's own nonlinear pattern, which separates Coulomb friction from
    viscous damping even at the excited lines alone.
    """

    side: str
    names: tuple
    coef: np.ndarray  # (nb,) start values [N m]
    groups: tuple  # ((fu, idx, A), ...); column 0 of idx: the line itself
    exact: bool = False  # on the bins (else P at the line: the screening and the fits before the last)

    @classmethod
    def at_lines(cls, side: str, names, coef, f: np.ndarray, H: np.ndarray) -> "TorqueTerm":
        """A term whose basis FRFs ``H`` (nf, nb) act at the lines ``f`` [Hz] alone."""
        f = np.asarray(f, dtype=float)
        H = np.asarray(H, dtype=complex).reshape(len(f), -1)
        return cls(side, tuple(names), np.asarray(coef, dtype=float), ((f, np.arange(len(f))[:, None], H.T[:, :, None]),))

    @property
    def H(self) -> np.ndarray:
        """The basis signals' FRFs themselves (nf, nb), with ``P = 1``."""
        return np.concatenate([A.sum(axis=2).T for _fu, _idx, A in self.groups], axis=1)

    @cached_property
    def _evaluated(self) -> tuple:
        """The groups :meth:`columns` evaluates: the bins, or (not ``exact``) each line alone with
        its bins' weights summed (``P`` flat over them), derived once."""
        if self.exact:
            return self.groups
        return tuple((fu[idx[:, 0]], np.arange(len(idx))[:, None], A.sum(axis=2, keepdims=True))
                     for fu, idx, A in self.groups)

    def take(self, keep: np.ndarray) -> "TorqueTerm":
        """The term at the lines where the boolean ``keep`` (nf,) is True."""
        keep = np.asarray(keep, dtype=bool)
        return _replace(self, groups=tuple((fu, idx[keep], A[:, keep]) for fu, idx, A in self.groups))

    def head(self, nb: int) -> tuple:
        """The groups of the first ``nb`` basis signals."""
        out = []
        for fu, idx, A in self.groups:
            if nb <= 0:
                break
            out.append((fu, idx, A[:nb]))
            nb -= len(A)
        return tuple(out)

    def columns(self, values: dict, R: float, outputs, jacobian: bool = False):
        """``(P h)`` (nf, ny, nb) at the plant ``values``, and with ``jacobian`` its derivatives
        (name -> (nf, ny, nb)) for the names of :func:`plant_frf`."""
        T, dT = [], []
        names = PARAMETER_NAMES + ("k_ground",)
        for fu, idx, A in self._evaluated:
            out = plant_frf(values, R, fu, outputs, source=self.side, jacobian=jacobian)
            P = out[0] if jacobian else out
            T.append(np.einsum("bfe,fey->fyb", A, P[idx]))
            if jacobian:
                D = np.stack([out[1][n] for n in names], axis=-1)  # (nu, ny, np)
                dT.append(np.einsum("bfe,feyp->pfyb", A, D[idx]))
        T = np.concatenate(T, axis=-1)
        if not jacobian:
            return T
        dT = np.concatenate(dT, axis=-1)
        return T, {n: dT[i] for i, n in enumerate(names)}

    def model_term(self, values: dict, R: float, outputs, jacobian: bool = False):
        """The term added to the model FRF (nf, ny) at ``values`` (which hold the coefficients),
        and with ``jacobian`` its derivatives: plant parameters, then coefficients."""
        c = np.array([values.get(n, c0) for n, c0 in zip(self.names, self.coef)])
        sign = -1.0 if self.side == "motor" else 1.0
        if not jacobian:
            return sign * (self.columns(values, R, outputs) @ c)
        T, dT = self.columns(values, R, outputs, jacobian=True)
        d = {n: sign * (v @ c) for n, v in dT.items()}
        d.update({n: sign * T[:, :, b] for b, n in enumerate(self.names)})
        return sign * (T @ c), d


class _Problem:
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
        self.linear = set(_LINEAR) | {n for term in self.friction for n in term.names}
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


def _smooth3(y: np.ndarray) -> np.ndarray:
    if len(y) < 3:
        return y
    pad = np.concatenate([y[:1], y, y[-1:]])
    return np.median(np.stack([pad[:-2], pad[1:-1], pad[2:]]), axis=0)


def _modal_candidates(frf: FRFData) -> list[tuple[float, float]]:
    """Candidate (anti-resonance, resonance) pairs [rad/s] from the magnitude of the data."""
    f = np.asarray(frf.f, dtype=float)
    w = 2 * np.pi * f
    out = []
    if "theta_m" in frf.outputs:
        y = _smooth3(np.log(np.abs(frf.G[:, frf.column("theta_m")]) * w**2))
        i_max = int(np.argmax(y))
        if 0 < i_max:
            i_min = int(np.argmin(y[: i_max + 1]))
            if i_min < i_max:
                out.append((w[i_min], w[i_max]))
        # a notch followed by a peak elsewhere (noisy data, or the peak beyond the band)
        i_min = int(np.argmin(y))
        if i_min < len(y) - 1:
            j = i_min + int(np.argmax(y[i_min:]))
            out.append((w[i_min], w[j] if j > i_min else w[i_min] * 1.5))
    for name in ("theta_l", "tau_s"):
        if name in frf.outputs:
            power = 4 if name == "theta_l" else 2
            y = _smooth3(np.log(np.abs(frf.G[:, frf.column(name)]) * w**power))
            i_max = int(np.argmax(y))
            wr = w[i_max]
            for ratio in (1.2, 2.0, 5.0):
                out.append((wr / math.sqrt(ratio), wr))
    # keep distinct pairs
    uniq = []
    for wa, wr in out:
        if wr > wa > 0 and not any(abs(wa / u[0] - 1) < 1e-3 and abs(wr / u[1] - 1) < 1e-3 for u in uniq):
            uniq.append((float(wa), float(wr)))
    return uniq


def _physical(wa: float, wr: float, zeta_a: float, zeta_r: float, R: float, J_tot: float = 1.0) -> dict:
    """Parameters with anti-resonance ``wa``, resonance ``wr`` [rad/s], damping ratios and total inertia."""
    r = wr**2 / wa**2 - 1.0  # J_L / (R^2 J_M)
    J_M = J_tot / (1.0 + r)
    J_L = R * R * (J_tot - J_M)
    K = wa**2 * J_L
    D_L = 2 * zeta_a * wa * J_L
    # load-referred masses m1 = R^2 J_M, m2 = J_L; elastic-mode damping 2 zeta_r wr
    m1, m2 = R * R * J_M, J_L
    c_modal = 2 * zeta_r * wr * m1 * m2 * (m1 + m2)
    c1 = max((c_modal - D_L * m1 * m1) / (m2 * m2), 1e-3 * c_modal / (m2 * m2))
    return {"J_M": J_M, "J_L": J_L, "D_M": c1 / (R * R), "D_L": D_L, "K": K}


def _scaled_level(prob: _Problem, values: dict) -> dict:
    """Scale all parameters (J, D, K alike) so that the model magnitude matches the data."""
    G = model_frf(values, prob.R, prob.f, prob.outputs)
    ratio = np.log(np.abs(G)) - np.log(np.abs(prob.G))
    c = math.exp(float(np.median(ratio)))
    out = dict(values)
    for n in PARAMETER_NAMES:
        out[n] = values[n] * c
    return out


def initial_guess(frf: FRFData, R: float, delay_max: float | None = None) -> list[dict]:
    """Starting values from the data only, best first (by the weighted cost).

    Resonance and anti-resonance from the extrema of the magnitude, the total inertia from its
    level, damping ratios and delay from a coarse grid of the cost.

    Returns
    -------
    list of dict with keys of :data:`FIT_NAMES` (SI), at most six, best first.
    """
    prob = _Problem(frf, R, FIT_NAMES, {})
    fs = frf.meta.get("fs") if isinstance(frf.meta, dict) else None
    if delay_max is None:
        delay_max = 6.0 / float(fs) if fs else 2.0 / float(frf.f[-1])
    delays = np.linspace(0.0, delay_max, 49)
    s = 2j * np.pi * prob.f
    phasors = np.exp(-s[None, :] * delays[:, None])  # (nd, nf)
    scored = []
    for wa, wr in _modal_candidates(frf):
        for za in (0.02, 0.08, 0.3):
            for zr in (0.02, 0.08, 0.3):
                v = _scaled_level(prob, {**_physical(wa, wr, za, zr, R), "delay": 0.0})
                G0 = model_frf(v, R, prob.f, prob.outputs)
                WG0 = np.einsum("kij,kj->ki", prob.Linv, G0)
                # cost over the delay grid, vectorized: |WG - WG0 e^{-s tau}|^2
                diff = prob.WG[None] - WG0[None] * phasors[:, :, None]
                costs = np.sum(np.abs(diff) ** 2, axis=(1, 2))
                i = int(np.argmin(costs))
                scored.append((float(costs[i]), {**v, "delay": float(delays[i])}))
    if not scored:
        raise ConvergenceError("no starting values: the FRF shows neither a resonance nor an anti-resonance")
    scored.sort(key=lambda t: t[0])
    return [v for _, v in scored[:6]]


def _fit_percent(G: np.ndarray, Gm: np.ndarray, outputs) -> dict:
    rel = np.abs(G - Gm) / np.abs(G)
    return {o: float(100.0 * (1.0 - np.sqrt(np.mean(rel[:, j] ** 2)))) for j, o in enumerate(outputs)}


def _residual_check(prob: _Problem, values: dict, dof: int | None) -> ResidualCheck:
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


def _run_lm(prob: _Problem, start: dict, max_nfev: int):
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
    fixed = _check_fix(fix)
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
        k = int(np.argmax(~np.isfinite(frf.G).all(axis=1) | (frf.G == 0).any(axis=1)))
        raise InputError(f"FRF at {f[k]:.6g} Hz: value {frf.G[k].tolist()} is not finite and nonzero")
    if 2 * len(f) * ny <= len(free) + 1:
        raise InputError(f"FRF: {len(f)} lines x {ny} outputs are too few to fit {len(free)} parameters")
    # a BLA whose realizations scatter beyond the noise: noise weights, covariance from the residuals;
    # and from the residuals too for any FRF estimated from periodic logs (see the module notes)
    bla = frf.cov_noise is not None
    robust = bla or (isinstance(frf.meta, dict) and frf.meta.get("estimator") == "periodic")
    dof = frf.dof
    a, b = sml_factors(dof, ny)
    data = _replace(frf, cov=frf.cov_noise, cov_noise=None) if bla else frf

    prob = _Problem(data, R, free, fixed, fs=fs_model, friction=friction)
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
        prob = _Problem(data, R, free, fixed, fs=fs_model, friction=friction)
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
            cov_x = _sandwich(prob, best.x, Jr)
    except np.linalg.LinAlgError:
        names = _unidentifiable(info, free)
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
    check = _residual_check(prob, values, dof)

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
        if n in _LINEAR:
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


def _unidentifiable(info: np.ndarray, free) -> tuple:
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


def _sandwich(prob: _Problem, x: np.ndarray, Jr: np.ndarray) -> np.ndarray:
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


def line_scores(prob: _Problem, x: np.ndarray, Jr: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(A^-1, g)``: the inverse Gauss-Newton information ``(J^T J)^-1`` (in ``x``) and each
    line's score ``g_k = J_k^H (I - H_kk / 2)^(-1/2) r_k`` (nf, n_x) complex, with the leverage
    correction HC2 of :func:`_sandwich`; the real-stacked score of line ``k`` is ``sqrt(2) Re g_k``."""
    nf, ny = prob.WG.shape
    half = nf * ny
    n = Jr.shape[1]
    Jc = (Jr[:half] + 1j * Jr[half:]).reshape(nf, ny, n)
    r = prob.residual(x)
    rc = ((r[:half] + 1j * r[half:]) / math.sqrt(2.0)).reshape(nf, ny)  # whitened complex residuals
    A_inv = np.linalg.inv(Jr.T @ Jr)
    # leverage correction (HC2): the residuals of line k have covariance I - H_kk / 2 (complex
    # form of the hat matrix's block), smaller than the errors' where a few lines carry a
    # parameter (D_M at the lowest lines); scaling by (I - H_kk / 2)^(-1/2) undoes that shrinkage
    Hk = 0.5 * np.einsum("kip,pq,kjq->kij", Jc, A_inv, Jc.conj())
    lam, V = np.linalg.eigh(np.eye(ny)[None] - Hk)
    shrink = np.einsum("kij,kj,klj->kil", V, np.clip(lam, 1e-6, None) ** -0.5, V.conj())
    g = np.einsum("kip,ki->kp", Jc.conj(), np.einsum("kij,kj->ki", shrink, rc))
    return A_inv, g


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


def with_model_error(res: FitResult) -> FitResult:
    """``res`` with the uncertainty that includes model error when its residual test fails
    (:mod:`sysid.uncertainty`), and in any case the account of which uncertainty it reports.

    For an adequate model the stddevs stay the fit's own. Otherwise they come from the
    residuals with their correlation between neighbouring lines, plus the spread of refits
    with the top and the bottom :data:`sysid.uncertainty.BAND_CUT` of the lines left out
    beyond what the noise explains.
    """
    prob, x = res.problem
    values, sd = _free_values(res)
    Jr = prob.jac(x)
    A_inv, g = line_scores(prob, x, Jr)
    pv = prob.values(x)
    to_si = np.array([prob.scales[n] if n in prob.linear else pv[n] for n in res.names])
    a = sml_factors(res.dof, len(res.frf.outputs))[0]
    excess = res.residual_check.q - a * len(res.frf.outputs)
    nf = len(res.frf.f)
    cut = max(1, int(round(BAND_CUT * nf)))

    def refit(keep):
        def run():
            r = _refit_lines(res, keep)
            v, s = _free_values(r)
            return (float(r.frf.f[0]), float(r.frf.f[-1])), v, s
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


# --------------------------------------------------------------------------- friction
#: Stribeck velocities tried, relative to the velocity rms (the profile of the friction regression).
STRIBECK_GRID = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
#: t-value a Stribeck term needs to be kept (a scan over the grid: well beyond chance).
STRIBECK_T = 5.0
#: Stribeck velocities the FRF fit's scan ranks, relative to the velocity rms (a factor 1.8 apart).
STRIBECK_SCAN_GRID = tuple(float(v) for v in np.geomspace(0.003, 1.0, 11))
#: Robust score statistic (as a t-value) at which the best velocity is refitted (the refit's
#: t-value then decides): the score at dF = 0 is weaker evidence than the refit's t.
STRIBECK_SCORE_T = 3.0
#: t-value of a Stribeck candidate's height at its grid velocity (the estimator's FRFs) below which
#: its velocity is not refined (the refinement's t-value decides, at STRIBECK_T).
STRIBECK_PRE_T = 3.5
#: Velocity (in Stribeck velocities) above which the Stribeck shape counts as zero (``exp(-49)``).
STRIBECK_SUPPORT = 7.0
#: Gauss-Newton steps on ``ln v_s`` (:func:`_stribeck_refine`), and the step that counts as converged.
STRIBECK_REFINE_STEPS = 4
STRIBECK_REFINE_TOL = 0.02


@dataclass(frozen=True)
class CoulombEstimate:
    """Friction on one side estimated from a periodic log, and its use.

    The friction torque is ``F(omega) = (F_c + dF exp(-(omega / v_s)^2)) sign(omega)``: Coulomb
    ``F_c`` and, when the data call for it, a Stribeck term of height ``dF`` (static friction
    ``F_c + dF``) and velocity ``v_s``.

    Attributes
    ----------
    coulomb : float
        Coulomb friction torque F_c [N m].
    stddev : float
        Its standard deviation [N m] (least squares, residual-based).
    sigma_omega : float
        Standard deviation of the velocity during the excitation [rad/s].
    d_equivalent : float
        Damping a linear fit attributes to this friction [N m s/rad], the Bussgang gain
        ``E[F'(omega)]`` for a Gaussian velocity: ``F_c sqrt(2/pi) / sigma`` for the Coulomb part
        and ``dF sqrt(2/pi) v_s^2 / (sigma (2 sigma^2 + v_s^2))`` for the Stribeck part.
    compensated : bool
        Whether the friction is in the fit's model (:class:`TorqueTerm`: ``-P_M H`` for the motor
        side, ``G_dL H`` for the load side, ``H`` the measured FRF of ``F(omega)``).
    side : str
        ``"motor"`` or ``"load"``.
    stribeck, stribeck_stddev : float
        ``dF`` and its standard deviation [N m] (0 without a Stribeck term).
    stribeck_velocity : float
        ``v_s`` [rad/s] (0 without a Stribeck term).
    stribeck_velocity_stddev : float
        Its standard deviation [rad/s] when fitted in the FRF fit (0 on the regression's grid).
    d_stddev : float
        Standard deviation of ``d_equivalent`` from the friction parameters' covariance: what an
        error in the modelled friction leaves as damping in the FRF.
    coef_cov : ndarray
        Covariance of ``(F_c, dF)`` (of ``(F_c,)`` without a Stribeck term).
    """

    coulomb: float
    stddev: float
    sigma_omega: float
    d_equivalent: float
    compensated: bool
    side: str = "motor"
    stribeck: float = 0.0
    stribeck_stddev: float = 0.0
    stribeck_velocity: float = 0.0
    d_stddev: float = 0.0
    stribeck_velocity_stddev: float = 0.0
    coef_cov: np.ndarray | None = None

    def basis(self, omega: np.ndarray) -> np.ndarray:
        """The friction's basis signals (n, nb): ``sign``, then the Stribeck shape when kept."""
        omega = np.asarray(omega, dtype=float)
        cols = [np.sign(omega)]
        if self.stribeck_velocity > 0:
            cols.append(np.sign(omega) * np.exp(-((omega / self.stribeck_velocity) ** 2)))
        return np.column_stack(cols)

    @property
    def coefficients(self) -> np.ndarray:
        """``(F_c,)`` or ``(F_c, dF)``: the coefficients of :meth:`basis`."""
        return np.array([self.coulomb, self.stribeck][: 2 if self.stribeck_velocity > 0 else 1])

    @property
    def names(self) -> tuple:
        """Parameter names of the coefficients in a fit: ``coulomb_m``, ``stribeck_m`` (``_l`` on the load)."""
        k = "m" if self.side == "motor" else "l"
        return (f"coulomb_{k}", f"stribeck_{k}")[: len(self.coefficients)]

    def torque(self, omega: np.ndarray) -> np.ndarray:
        """``F(omega)`` [N m]."""
        omega = np.asarray(omega, dtype=float)
        level = self.coulomb
        if self.stribeck_velocity > 0:
            level = level + self.stribeck * np.exp(-((omega / self.stribeck_velocity) ** 2))
        return level * np.sign(omega)

    @property
    def significant(self) -> bool:
        """Worth modelling: Coulomb above 3 stddev, or a Stribeck term (kept only when significant)."""
        return self.coulomb > 3 * self.stddev or self.stribeck_velocity > 0

    def as_table(self) -> dict:
        k = "m" if self.side == "motor" else "l"
        table = {
            "model": f"{'stribeck' if self.stribeck_velocity > 0 else 'coulomb'}-{self.side}",
            f"coulomb_{k}": float(self.coulomb),
            f"coulomb_{k}_stddev": float(self.stddev),
            f"sigma_omega_{k}": float(self.sigma_omega),
            "d_equivalent": float(self.d_equivalent),
            "d_equivalent_stddev": float(self.d_stddev),
            "compensated": bool(self.compensated),
        }
        if self.stribeck_velocity > 0:
            table[f"stribeck_{k}"] = float(self.stribeck)
            table[f"stribeck_{k}_stddev"] = float(self.stribeck_stddev)
            table[f"stribeck_velocity_{k}"] = float(self.stribeck_velocity)
            table[f"stribeck_velocity_{k}_stddev"] = float(self.stribeck_velocity_stddev)
        return table


def _periodic_average(x: np.ndarray, start: int, n_per: int, first: int, last: int) -> np.ndarray:
    """Mean over periods ``first..last-1`` from sample ``start``, along the last axis."""
    seg = x[..., start + first * n_per : start + last * n_per]
    return seg.reshape(*x.shape[:-1], last - first, n_per).mean(axis=-2)


def _fft_derivative(x: np.ndarray, dt: float, order: int) -> np.ndarray:
    n = len(x)
    X = np.fft.rfft(x)
    w = 2 * np.pi * np.fft.rfftfreq(n, dt)
    D = (1j * w) ** order
    if n % 2 == 0:
        D[-1] = 0.0
    return np.fft.irfft(X * D, n)


def _actuate(x: np.ndarray, delay: float, lag: float, dt: float) -> np.ndarray:
    """A periodic signal through the actuator ``exp(-s delay) / (1 + s lag)`` (exact for periodic
    signals: DFT of the period)."""
    n = len(x)
    s = 2j * np.pi * np.fft.rfftfreq(n, dt)
    X = np.fft.rfft(x) * np.exp(-s * delay) / (1.0 + s * lag)
    if n % 2 == 0:
        X[-1] = X[-1].real
    return np.fft.irfft(X, n)


@dataclass(frozen=True)
class _Periods:
    """One realization's period averages for the friction regression."""

    omega: np.ndarray  # period-averaged velocity (n_per,)
    X: np.ndarray  # DFT bins 1..kmax of [alpha, omega]
    Y: np.ndarray  # DFT bins of the equation's left side
    kmax: int


def _friction_skipped(logs) -> list:
    """Why the friction regression (:func:`friction_estimate`) cannot use each log: a reason, or ""."""
    out = []
    for log in logs:
        exc = log.table("excitation")
        if not log.has("tau_s"):
            out.append("no tau_s in the log (the regression needs the joint torque sensor)")
        elif not isinstance(exc.get("samples_per_period"), int):
            out.append("no [excitation] samples_per_period in the sidecar (it needs the declared period)")
        elif exc.get("signal", "tau_m") != "tau_m":
            out.append("the excitation is in r (closed loop); the regression needs it in tau_m")
        else:
            periods = int(exc.get("periods", len(log.data) // exc["samples_per_period"]))
            trans = exc.get("transient_periods", 1)
            trans = max(trans) if isinstance(trans, (list, tuple)) and trans else trans
            out.append("fewer than 3 steady periods per realization" if periods - int(trans) < 3 else "")
    return out


def _friction_periods(log, R: float, delay: float, f_max: float | None, side: str, lag: float = 0.0,
                      transient=None):
    """Per realization of a periodic log: :class:`_Periods`, or []; ``transient`` the periods to
    drop per realization (default the sidecar's)."""
    angle = "theta_m" if side == "motor" else "theta_l"
    if not log.has("tau_m", "tau_s", angle):
        return []
    exc = log.table("excitation")
    n_per = exc.get("samples_per_period")
    if not isinstance(n_per, int) or exc.get("signal", "tau_m") != "tau_m":
        return []
    periods = int(exc.get("periods", len(log.data) // n_per))
    starts = exc.get("start_samples", [0])
    given = exc.get("transient_periods", 1) if transient is None else transient
    given = list(given) if isinstance(given, (list, tuple)) else [given] * len(starts)
    dt = float(log.dt)
    f_max = 0.1 / dt if f_max is None else float(f_max)
    kmax = max(2, min(n_per // 2 - 1, int(f_max * n_per * dt)))
    tm, ts, th = log.signal("tau_m"), log.signal("tau_s"), log.signal(angle)
    out = []
    for s0, trans in zip(starts, given):
        s0, trans = int(s0), int(trans)
        if s0 + periods * n_per > len(th) or periods - trans < 3:
            continue
        a = _periodic_average(th, s0, n_per, trans, periods - 1)
        b = _periodic_average(th, s0, n_per, trans + 1, periods)  # one period later
        v0 = float(np.mean(b - a)) / (n_per * dt)  # drift velocity
        per = _periodic_average(th, s0, n_per, trans, periods) - v0 * np.arange(n_per) * dt
        omega = _fft_derivative(per, dt, 1) + v0
        alpha = _fft_derivative(per, dt, 2)
        um = _actuate(_periodic_average(tm, s0, n_per, trans, periods), delay, lag, dt)
        us = _periodic_average(ts, s0, n_per, trans, periods)
        y = um - us / R if side == "motor" else us
        X = np.fft.rfft(np.column_stack([alpha, omega, y]), axis=0)[1 : kmax + 1] / n_per  # no DC: offsets
        out.append(_Periods(omega, X[:, :2], X[:, 2], kmax))
    return out


#: Points per sample interval at which friction signals are evaluated and averaged.
SUBSAMPLES = 8


def angle_quantum(theta: np.ndarray, n: int = 20000) -> float:
    """The logged angle's resolution [rad]: the smallest step between its distinct values (of
    the first ``n`` samples; steps below 1e-12 of the largest angle are rounding), the encoder's
    quantum for a quantized angle, about 0 for an unquantized one."""
    x = np.asarray(theta, dtype=float)[:n]
    d = np.diff(np.unique(x))
    d = d[d > 1e-12 * max(float(np.max(np.abs(x))) if len(x) else 0.0, 1e-300)]
    return float(np.min(d)) if len(d) else 0.0


def sample_velocity(theta: np.ndarray, dt: float, f_max: float | None = None) -> np.ndarray:
    """Velocity at the samples from a logged angle, for the friction signals.

    Where the velocity crosses zero decides the friction's pattern. The central difference
    attenuates a component at ``f`` by ``sin(w dt) / (w dt)``, about ``(w dt)^2 / 6``: 3.7 % at
    150 Hz and 2 kHz, which shifted the crossings and left J_M and D_M of a noise-free cobot bench
    0.0045 % and 0.39 % high. The fourth-order difference ``(-x[k+2] + 8 x[k+1] - 8 x[k-1] +
    x[k-2]) / (12 dt)`` (0.4 % there; second order at the two ends) leaves what the true
    velocity leaves (0.003 %, 0.2 %), but its noise from the angle's quantum ``q`` is larger: the
    two add ``0.18 q / dt`` in quadrature (variance ``130/144`` against ``1/2`` of ``q^2 / (12
    dt^2)``). It is used when the central difference's error at the band edge ``f_max`` [Hz],
    ``(w dt)^2 / 6`` times the velocity's rms, exceeds that; otherwise (and without ``f_max``)
    the central difference: on a slow paper bench at 5-10 kHz and 0.05 N m the quantization
    dominates and the fourth-order stencil had put D_M 16 % low instead of 9 %.
    """
    return _sample_velocity(theta, dt, f_max)[0]


_CENTRAL = {-1: -0.5, 1: 0.5}
_FOURTH = {-2: 1 / 12, -1: -8 / 12, 1: 8 / 12, 2: -1 / 12}


def _sample_velocity(theta: np.ndarray, dt: float, f_max: float | None = None):
    """:func:`sample_velocity` and its stencil (offset -> weight, times ``1 / dt``)."""
    x = np.asarray(theta, dtype=float)
    om = np.gradient(x) / dt
    if len(x) < 5 or f_max is None:
        return om, _CENTRAL
    truncation = (2 * math.pi * f_max * dt) ** 2 / 6 * float(np.std(om))
    if truncation <= 0.18 * angle_quantum(x) / dt:
        return om, _CENTRAL
    om[2:-2] = (x[:-4] - x[4:] + 8.0 * (x[3:-1] - x[1:-3])) / (12.0 * dt)
    return om, _FOURTH


def friction_velocity(theta: np.ndarray, dt: float, f_max: float | None = None, kink: "Kink | None" = None) -> np.ndarray:
    """:func:`sample_velocity` with the stencil's error at the friction's kinks removed.

    Where the velocity crosses zero the friction flips, and the velocity has the friction's
    V-shaped part ``+-V(t - t_c)`` (:class:`Kink`); a difference stencil (weights ``w_j``) across
    it errs by ``+-(sum_j w_j Theta(i + j - t_c) - V(i - t_c))`` at sample ``i``, ``Theta`` the
    integral of ``V``, which moves the crossings: on the noise-free cobot bench J_M came out
    0.0009 % high with the plain stencil and 0.0001 % with the true velocity. The crossings and
    the correction are iterated twice (the error falls about ten times per pass).
    """
    om0, stencil = _sample_velocity(theta, dt, f_max)
    if kink is None or len(om0) < 5:
        return om0
    om = om0
    offsets = np.array(list(stencil), dtype=float)
    weights = np.array([stencil[j] for j in stencil])
    reach = int(np.max(np.abs(offsets))) + 2  # the Stribeck part of V is curved a little further
    for _ in range(2):
        k, xc, sv, a, _ = _crossings(om, kink)
        tc = k + xc
        corr = np.zeros_like(om)
        for i0 in range(1 - reach, reach + 1):
            i = k + i0
            ok = (i >= reach) & (i < len(om) - reach)
            u = i[:, None] + offsets[None, :] - tc[:, None]
            err = sv * (kink.theta(u, a[:, None]) @ weights - kink.v(i - tc, a))
            np.add.at(corr, i[ok], err[ok])
        om = om0 - corr
    return om


def interval_mean(shape, omega: np.ndarray, sub: int = SUBSAMPLES) -> np.ndarray:
    """``shape(omega)`` averaged over each sample interval (``omega`` linear between samples).

    Friction ``F(omega(t))`` acts in continuous time and jumps where the velocity crosses zero,
    between samples. Sampled as ``F(omega_k)`` its spectrum carries the jump train's aliases
    (on the cobot joint ~8 % of the friction's FRF at 150 Hz, 2 kHz); the interval mean is the
    signal through a box filter, whose zeros at the multiples of the sample rate remove them,
    leaving the known in-band factor ``sinc(f / fs)`` (divided out by the callers).
    """
    omega = np.asarray(omega, dtype=float)
    prev = np.concatenate([omega[:1], omega[:-1]])
    nxt = np.concatenate([omega[1:], omega[-1:]])
    out = np.zeros_like(omega)
    for j in range(sub):
        u = (j + 0.5) / sub - 0.5  # offset in samples, in (-0.5, 0.5)
        om = omega + u * (omega - prev) if u < 0 else omega + u * (nxt - omega)
        out += shape(om)
    return out / sub


def _cubic(a, b, c, d):
    """Coefficients ``(c0, c1, c2, c3)`` in ``x`` of the cubic through ``a, b, c, d`` at ``x = -1, 0, 1, 2``."""
    return b, -a / 3 - b / 2 + c - d / 6, a / 2 - b + c / 2, -a / 6 + b / 2 - c / 2 + d / 6


@dataclass(frozen=True)
class Kink:
    """The friction's part of the velocity around a crossing, in units of one sample.

    Where the velocity crosses zero (at ``t_c``) the friction ``F(|omega|)`` flips and the velocity
    gains ``+-V(u)``, ``u = (t - t_c) / dt``, V-shaped: ``V(u) = (dt / J) int_0^|u| F`` with the
    velocity ``omega ~ a s`` through the crossing (``a`` its change per sample), i.e.
    ``coulomb |u| + stribeck (v / a) (sqrt(pi) / 2) erf(a |u| / v)``: the slope changes by
    ``2 F(0) dt / J`` at the crossing and by ``2 F_c dt / J`` a few ``v / a`` later.
    ``coulomb``, ``stribeck`` are ``F_c dt / J`` and ``dF dt / J`` [rad/s per sample], ``velocity``
    ``v_s`` [rad/s].
    """

    coulomb: float
    stribeck: float = 0.0
    velocity: float = 0.0

    @property
    def _curved(self) -> bool:
        return self.stribeck > 0 and self.velocity > 0

    def v(self, u, a):
        """``V(u)`` for slopes ``a`` [rad/s per sample] (broadcast)."""
        au = np.abs(u)
        out = self.coulomb * au
        if self._curved:
            b = np.abs(a) / self.velocity
            out = out + self.stribeck * (math.sqrt(math.pi) / 2) * _erf(b * au) / b
        return out

    def theta(self, u, a):
        """``int_0^u V`` (odd in ``u``)."""
        au = np.abs(u)
        out = self.coulomb * au**2 / 2
        if self._curved:
            b = np.abs(a) / self.velocity
            out = out + self.stribeck * (math.sqrt(math.pi) / 2) / b * (au * _erf(b * au) + (np.exp(-((b * au) ** 2)) - 1) / (b * math.sqrt(math.pi)))
        return np.sign(u) * out

    @property
    def jump(self) -> float:
        """The change of the slope at the crossing, ``2 F(0) dt / J``."""
        return 2.0 * (self.coulomb + max(self.stribeck, 0.0))


def _erf(x):
    """The error function, elementwise (on the few samples around crossings; scipy.special is
    not imported on the fit's path, its import costs more than a fit)."""
    return np.vectorize(math.erf, otypes=[float])(x) if np.ndim(x) else math.erf(float(x))


def _crossings(w: np.ndarray, kink: Kink | None):
    """Where the velocity crosses zero between samples. Between samples the velocity is the cubic
    through the four samples around the interval ``[k, k+1]`` (``x`` in [0, 1]), and at a
    crossing the friction's kink is added.

    At a crossing the friction torque flips: the velocity is steeper before the crossing than
    after. Interpolating through it puts the crossing late; on the cobot bench the linear
    interpolation was 0.013 samples late on average (0.025 rms), the cubic 0.009 (0.016). There
    the velocity is modelled as a cubic of its smooth part (the friction's V-shaped part
    :class:`Kink` removed from the four samples) plus that part, the crossing ``x_c`` found by
    Newton on the cubic and iterated with it (0.001 late, 0.004 rms).

    Returns ``(k, xc, sv, a, q)``: the crossing intervals ``k``, the crossings ``xc`` in them,
    the sign ``sv`` of the friction part there (+1 for a downward crossing, scaled down where
    the kink is limited), the velocity's change ``a`` over the interval and the cubic's
    coefficients ``q`` of the smooth part there.
    """
    k = np.nonzero(w[:-1] * w[1:] < 0)[0]
    pad = np.concatenate([w[:1], w, w[-1:]])
    win = np.stack([pad[k], pad[k + 1], pad[k + 2], pad[k + 3]], axis=1)  # samples k-1 .. k+2
    sv = np.sign(w[k])
    a = np.abs(w[k + 1] - w[k])
    x = w[k] / (w[k] - w[k + 1]) if len(k) else np.zeros(0)
    if kink is None or not len(k):
        q = _cubic(*win.T)
        return k, _cubic_root(q, x) if len(k) else x, sv, a, q
    # the friction's part may change the slope by less than the change over the interval, or the
    # motion would turn back (the joint sticks: outside this model); scaled down where it would
    scale = np.minimum(1.0, 0.9 * a / max(kink.jump, 1e-300))
    # start: the kinked line through the two samples, ks x^2 + (w1 - w0 - ks) x + w0 = 0
    ks = sv * kink.jump * scale
    w0, w1 = w[k], w[k + 1]
    qb = w1 - w0 - ks
    disc = np.sqrt(np.maximum(qb * qb - 4.0 * ks * w0, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(ks != 0, (-qb - np.sign(qb) * disc) / (2.0 * np.where(ks != 0, ks, 1.0)), x)
        r2 = np.where(r != 0, w0 / (ks * np.where(r != 0, r, 1.0)), x)  # the other root (Vieta)
    x = np.where((r >= 0) & (r <= 1), r, np.where((r2 >= 0) & (r2 <= 1), r2, x))
    J = np.array([-1.0, 0.0, 1.0, 2.0])
    sv_eff = sv * scale
    for _ in range(3):
        smooth = win - sv_eff[:, None] * kink.v(J[None, :] - x[:, None], a[:, None])
        q = _cubic(*smooth.T)
        x = _cubic_root(q, x)
    return k, x, sv_eff, a, q


def _cubic_root(q, x):
    """Newton on the cubic ``q`` (coefficients) from ``x``, kept in [0, 1]."""
    q0, q1, q2, q3 = q
    for _ in range(4):
        p = q0 + x * (q1 + x * (q2 + x * q3))
        dp = q1 + x * (2 * q2 + 3 * x * q3)
        x = np.clip(x - np.where(dp != 0, p / np.where(dp != 0, dp, 1.0), 0.0), 0.0, 1.0)
    return x


def sign_triangle_mean(omega: np.ndarray, kink: Kink | None = None) -> np.ndarray:
    """``sign(omega(t))`` under the triangle weight ``1 - |t - t_k| / dt`` of the two intervals
    around each sample, exactly, with the crossings of :func:`_crossings`.

    The basis of a torque that acts in continuous time on the motor: the sampled angle of a
    double integrator ``theta'' = s(t)`` obeys exactly ``theta_(k+1) - 2 theta_k + theta_(k-1) =
    dt^2 s_k`` with ``s_k`` this mean, so at a line ``Theta = -S / (w^2 sinc^2(f / fs))``: the
    aliases of the friction's jumps that the motor folds into the sampled angles are accounted for
    (``sinc^2`` divided out by :func:`_torque_terms`). The box mean of one interval
    (:func:`interval_mean`) is exact only for a single integrator.
    """
    w = np.asarray(omega, dtype=float)
    s = np.sign(w)
    out = s.copy()
    k, x, _, _, _ = _crossings(w, kink)
    sk, sk1 = s[k], s[k + 1]
    # interval [k, k+1] with the crossing at x: weight 1 - x' towards t_k, x' towards t_(k+1);
    # without a crossing each end would get half its own sign (already in ``out``)
    np.add.at(out, k, sk * (x - x**2 / 2) + sk1 * (1 - x) ** 2 / 2 - sk / 2)
    np.add.at(out, k + 1, sk * x**2 / 2 + sk1 * (1 - x**2) / 2 - sk1 / 2)
    return out


def triangle_mean(shape, omega: np.ndarray, sub: int = SUBSAMPLES, kink: Kink | None = None,
                  support: float | None = None) -> np.ndarray:
    """``shape(omega(t))`` under the triangle weight of :func:`sign_triangle_mean`, by ``sub``
    sub-samples of each interval on the velocity of :func:`_crossings`. With ``support``,
    ``shape`` is taken as zero where the velocity stays above it in magnitude: only intervals
    with an end below it (or a crossing) are evaluated (a Stribeck shape of velocity ``v`` is
    ``exp(-49)`` at ``7 v``; on a fast motor that is a few % of the intervals). A ``shape`` that
    returns rows (m, len) gives m means (m, n) from one pass."""
    w = np.asarray(omega, dtype=float)
    n = len(w)
    k, xc, sv, a, q = _crossings(w, kink)
    if support is not None:
        near = np.minimum(np.abs(w[:-1]), np.abs(w[1:])) < support
        near[k] = True
        idx = np.flatnonzero(near)
    else:
        idx = np.arange(n - 1)
    pad = np.concatenate([w[:1], w, w[-1:]])
    c0, c1, c2, c3 = (np.array(v) for v in _cubic(pad[idx], pad[idx + 1], pad[idx + 2], pad[idx + 3]))
    at = np.searchsorted(idx, k)  # the crossing intervals among idx
    if len(k):
        c0[at], c1[at], c2[at], c3[at] = q
    left = right = None  # the intervals' shares of their left and right samples
    for j in range(sub):
        x = (j + 0.5) / sub
        v = c0 + x * (c1 + x * (c2 + x * c3))
        if kink is not None and len(k):
            v[at] += sv * kink.v(x - xc, a)
        v = shape(v)
        if left is None:
            left, right = np.zeros_like(v), np.zeros_like(v)
        left += (1.0 - x) * v
        right += x * v
    out = np.zeros(left.shape[:-1] + (n,))
    out[..., idx] += left  # idx increasing and unique: plain fancy-index adds
    out[..., idx + 1] += right
    out /= sub
    out[..., 0] *= 2.0  # the end samples have one interval only
    out[..., -1] *= 2.0
    return out


def _shape_bins(parts, shape) -> np.ndarray:
    """DFT bins (1..kmax of each realization, stacked) of ``shape(omega)``, continuous-time
    (interval mean, the hold's sinc divided out)."""
    out = []
    for p in parts:
        X = np.fft.rfft(interval_mean(shape, p.omega))[1 : p.kmax + 1] / len(p.omega)
        out.append(X / np.sinc(np.arange(1, p.kmax + 1) / len(p.omega)))
    return np.concatenate(out)


def _weighted_ls(A: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Complex weighted least squares as a real problem: ``(coef, residual, cost, dof, cov)``."""
    Aw, yw = A * w[:, None], y * w
    Ar, yr = np.vstack([Aw.real, Aw.imag]), np.concatenate([yw.real, yw.imag])
    coef, *_ = np.linalg.lstsq(Ar, yr, rcond=None)
    res = yr - Ar @ coef
    dof = max(len(yr) - Ar.shape[1], 1)
    cost = float(res @ res)
    cov = cost / dof * np.linalg.inv(Ar.T @ Ar)
    return coef, y - A @ coef, cost, dof, cov


def friction_estimate(
    logs, R: float, delay: float = 0.0, f_max=None, side: str = "motor", lag: float = 0.0, transient=None
) -> CoulombEstimate | None:
    """Estimate the friction of one side from periodic multisine logs with a torque sensor.

    On the period average of each realization (transient periods dropped) of every log, the motor
    equation ``A T_M - T_S / R = J_M alpha + D_M omega + F(omega) + c``, ``A = exp(-s delay) /
    (1 + s lag)`` the actuator of the fit (delay and current-loop lag), (or, with
    ``side="load"``, the load equation ``T_S = J_L alpha_L + D_L omega_L + F(omega_L) + c``: open
    loop, no applied load torque) is solved by linear least squares in the frequency domain, on
    the DFT bins up to ``f_max`` [Hz] (default: a tenth of each log's sample rate), where the
    pure-delay picture of actuation and current loop is accurate; ``c`` (sensor offsets) stays in
    the DC bin, left out. ``omega`` and ``alpha`` are exact derivatives of the periodic angle (a
    constant drift velocity kept). ``sign(omega)`` is not proportional to ``omega``; its harmonics
    separate F_c from the viscous damping.

    Weights come from the smoothed residual power of a first pass (the equation error grows with
    frequency: encoder noise in alpha, current-loop lag). A Stribeck term
    ``dF exp(-(omega / v_s)^2) sign(omega)`` is then tried for ``v_s`` on :data:`STRIBECK_GRID`
    times the velocity rms (profile least squares) and kept when the best one has ``dF > 0`` at
    a t-value above :data:`STRIBECK_T`.

    Parameters
    ----------
    logs : Log or sequence of Log
    f_max : float or sequence of float, optional
        Per log.
    transient : sequence, optional
        Per log, the transient periods of each realization (those the FRF dropped); default the
        sidecar's ``transient_periods``.

    Returns
    -------
    CoulombEstimate, or None when no log has ``tau_m``, ``tau_s``, the angle and a periodic
    ``[excitation]`` with ``samples_per_period``.
    """
    logs = [logs] if not isinstance(logs, (list, tuple)) else list(logs)
    f_maxes = list(f_max) if isinstance(f_max, (list, tuple)) else [f_max] * len(logs)
    trans = list(transient) if transient is not None else [None] * len(logs)
    parts = [p for lg, fm, tr in zip(logs, f_maxes, trans) for p in _friction_periods(lg, R, delay, fm, side, lag, tr)]
    if not parts:
        return None
    A = np.vstack([p.X for p in parts])
    y = np.concatenate([p.Y for p in parts])
    A = np.column_stack([A, _shape_bins(parts, np.sign)])  # alpha, omega, sign: F_c is column 2
    w = _ls_weights(A, y)
    sw = float(np.std(np.concatenate([p.omega for p in parts])))
    # a Stribeck term: the best velocity of the grid, kept at t > STRIBECK_T with dF > 0
    vs = 0.0
    if sw > 0:
        trials = []
        for rel in STRIBECK_GRID:
            col = _shape_bins(parts, lambda om, v=rel * sw: np.sign(om) * np.exp(-((om / v) ** 2)))
            c2, _, cost2, _, cov2 = _weighted_ls(np.column_stack([A, col]), y, w)
            trials.append((cost2, rel * sw, col, c2[3], math.sqrt(cov2[3, 3])))
        cost2, v, col, dF, sd = min(trials, key=lambda t: t[0])
        if dF > STRIBECK_T * sd:
            vs, A = v, np.column_stack([A, col])
    n_fric = A.shape[1] - 2
    coef, _, _, _, cov = _weighted_ls(A, y, w)
    fc = coef[2 : 2 + n_fric]
    Fc, sd_c = float(fc[0]), float(math.sqrt(cov[2, 2]))
    g = _bussgang_gains(sw, vs)
    C_f = cov[2 : 2 + n_fric, 2 : 2 + n_fric]
    return CoulombEstimate(
        coulomb=Fc, stddev=sd_c, sigma_omega=sw, d_equivalent=float(g @ fc), compensated=False, side=side,
        stribeck=float(fc[1]) if vs > 0 else 0.0, stribeck_stddev=float(math.sqrt(cov[3, 3])) if vs > 0 else 0.0,
        stribeck_velocity=float(vs), d_stddev=float(math.sqrt(g @ C_f @ g)), coef_cov=np.array(C_f),
    )


def _bussgang_gains(sigma: float, stribeck_velocity: float = 0.0) -> np.ndarray:
    """Damping a linear fit sees per unit of each friction coefficient, ``E[dh/domega]`` for a
    Gaussian velocity of rms ``sigma``: ``sqrt(2/pi) / sigma`` for ``sign``, and
    ``sqrt(2/pi) v^2 / (sigma (2 sigma^2 + v^2))`` for the Stribeck shape (when ``v > 0``)."""
    g = [math.sqrt(2 / math.pi) / sigma if sigma > 0 else math.inf]
    if stribeck_velocity > 0:
        v = stribeck_velocity
        g.append(math.sqrt(2 / math.pi) * v**2 / (sigma * (2 * sigma**2 + v**2)))
    return np.array(g)


def _ls_weights(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Weights from the smoothed residual power of two passes (the equation error grows with
    frequency: encoder noise in alpha, current-loop lag)."""
    w = np.ones(len(y))
    for _ in range(2):
        _, res, *_ = _weighted_ls(A, y, w)
        power = np.abs(res) ** 2
        k = min(31, len(power))
        smooth = np.convolve(np.pad(power, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, mode="valid")
        w = 1.0 / np.sqrt(np.maximum(smooth, 1e-300))
    return w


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
    for in the data (:func:`_cogging_scan`: orders up to :data:`COGGING_SCAN_MAX` of which the
    motor travels :data:`COGGING_SCAN_PERIODS` periods). A Stribeck term of each modelled
    friction side is tried in the FRF fit (:func:`_stribeck_scan`), where friction is better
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
    frf = frf_from_logs(logs, **frf_options)
    notes = list(logs_notes(logs, R, frf))
    if friction:
        notes += [f"friction not estimated: {why}" for why in dict.fromkeys(_friction_skipped(logs)) if why]
    try:
        result = _fit_logs(logs, frf, R, fix, estimate_delay, friction, estimate_lag, estimate_ground, orders,
                           scan_cogging, frf_options)
    except ConvergenceError as exc:
        signs = [n for n in notes if "sign: " in n]
        if not signs:
            raise
        raise ConvergenceError(f"{exc}; {'; '.join(signs)}") from None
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
        dropped = _dropped_per_log(frf, len(logs))
        motor = friction_estimate(logs, R, first.params.delay, f_max=f_max, lag=first.lag, transient=dropped)
        load = friction_estimate(logs, R, 0.0, f_max=f_max, side="load", transient=dropped)
    modelled = [e for e in (motor, load) if e is not None and e.significant]
    specs = [_friction_spec(logs, e, float(frf.f[-1]), first.params) for e in modelled] + ([_cogging_spec(logs, orders)] if orders else [])
    terms = _torque_terms(logs, specs, frf, frf_options) if specs else []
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
        result, modelled, terms = _stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, **kw)
    scan = {}
    if scan_cogging and all("theta_m" in lg.data for lg in logs):
        # each scan sees the other's term unmodelled: a Stribeck bump can pass for cogging and
        # cogging can hide a Stribeck term, so the Stribeck scan goes first and again after cogging is found
        result, terms, scan = _cogging_scan(logs, frf, frf_options, R, result, terms, orders, **kw)
        if scan.get("found") and modelled:
            result, modelled, terms = _stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, **kw)
    if any(idx.shape[1] > 1 for t in result.torque_terms for _fu, idx, _A in t.groups):
        # the decisions were made with the torques' FRFs at the lines; the last fit has them on the bins
        result = _refit(frf, R, result, friction=_exact_terms(result), **kw)
    if scan:
        result = _replace(result, cogging_scan=scan, method=result.method + ("+cogging-scan" if scan["found"] else ""))
    for est in (motor, load):
        if est is not None:
            kept = [m for m in modelled if m.side == est.side]
            fitted = bool(kept) and bool(terms)
            result = _attach(result, _fitted_friction(kept[0], result.torques) if fitted else est)
    return result


def _fitted_friction(est: CoulombEstimate, torques: dict) -> CoulombEstimate:
    """The friction estimate with the fit's coefficients (marked as modelled)."""
    c = np.array([torques[n][0] for n in est.names])
    sd = np.array([torques[n][1] for n in est.names])
    g = _bussgang_gains(est.sigma_omega, est.stribeck_velocity)
    return _replace(
        est, coulomb=float(c[0]), stddev=float(sd[0]), d_equivalent=float(g @ c), d_stddev=float(math.sqrt(np.sum((g * sd) ** 2))),
        stribeck=float(c[1]) if len(c) > 1 else 0.0, stribeck_stddev=float(sd[1]) if len(c) > 1 else 0.0, compensated=True,
    )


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


def _quick_frf(logs, frf: FRFData, signals) -> np.ndarray | None:
    """FRFs (nf, ns) from ``tau_m`` to extra signals of the logs, at ``frf``'s lines, on its
    realizations and steady periods: period averages, their DFT at the lines over that of
    ``tau_m``, averaged over the realizations (no leakage or noise estimate: for ranking
    candidates). ``signals[k]`` (ns, n_k), rows the signals, belongs to ``logs[k]``. None when
    ``frf`` is not a periodic estimate of these logs."""
    m = frf.meta if isinstance(frf.meta, dict) else {}
    counts = _log_counts(m, len(logs))
    if counts is None:
        return None
    n_per, lines = int(m["samples_per_period"]), np.asarray(m["lines"], dtype=int)
    H = []
    for k, _a, _steady, rows in steady_records(m, len(logs)):
        u = logs[k].signal("tau_m")[rows].reshape(-1, n_per).mean(axis=0)
        x = signals[k][:, rows].reshape(signals[k].shape[0], -1, n_per).mean(axis=1)
        H.append((np.fft.rfft(x, axis=-1)[:, lines] / np.fft.rfft(u)[lines]).T)
    return np.mean(H, axis=0)


def _cogging_scan(logs, frf, frf_options, R, result, terms, orders, **kw):
    """Cogging torques found in the data: orders ``n`` (per motor revolution, up to
    :data:`COGGING_SCAN_MAX`) of which the motor travels :data:`COGGING_SCAN_PERIODS` periods in
    every log, ranked by a robust score test (:func:`_score_stats`) on quick FRFs of
    ``sin``/``cos(n theta_M)``; the best is refitted with its measured FRFs and kept when its
    Wald statistic clears the same threshold (chi2(2) at :data:`COGGING_SCAN_P` over all orders
    tried), up to :data:`COGGING_SCAN_TERMS` orders."""
    span = min(float(np.ptp(lg.signal("theta_m"))) for lg in logs)
    n_min = max(1, math.ceil(COGGING_SCAN_PERIODS * 2 * math.pi / span)) if span > 0 else COGGING_SCAN_MAX + 1
    cands = [n for n in range(n_min, COGGING_SCAN_MAX + 1) if n not in orders]
    none = {"tried": [], "found": [], "motor_range": span}
    if not cands:
        return result, terms, none
    Hq = _quick_frf(logs, frf, [_harmonics(lg.signal("theta_m"), cands) for lg in logs])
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
        new = _torque_terms(logs, [_cogging_spec(logs, (n,))], frf, frf_options)
        if not new:
            break
        try:
            alt = _refit(frf, R, result, friction=list(terms) + new, **kw)
        except ConvergenceError:
            break
        if _wald(alt, new[0].names) <= threshold:
            break
        result, terms = alt, list(terms) + new
        found.append(n)
    return result, terms, {"tried": cands, "found": sorted(found), "motor_range": span}


def _stribeck_scan(logs, frf, frf_options, R, result, modelled, terms, **kw):
    """Stribeck terms decided in the FRF fit, where friction is far better determined than in
    the regression (on the cobot joint its Coulomb level 15 times).

    For each modelled side without one, ``v_s`` on :data:`STRIBECK_SCAN_GRID` times the velocity
    rms is ranked by a robust score test on quick FRFs of the shape; the best, when its statistic
    exceeds ``STRIBECK_SCORE_T^2``, is refitted, its velocity refined in the fit
    (:func:`_stribeck_refine`, on the estimator's FRFs at the end), and the term kept at a t-value
    above :data:`STRIBECK_T` with ``dF > 0``. A term already modelled (from the regression's coarse grid) has its velocity
    refined the same way. The score test only picks what to refit: the refit's t-value decides.
    """
    modelled = list(modelled)
    for i, est in enumerate(list(modelled)):
        if est.sigma_omega <= 0:
            continue
        if est.stribeck_velocity > 0:
            try:
                result, terms, modelled[i], _ = _stribeck_refine(logs, frf, frf_options, R, result, terms, est, **kw)
            except ConvergenceError:
                pass
            continue
        cands = [_replace(est, stribeck_velocity=rel * est.sigma_omega, stribeck=0.0) for rel in STRIBECK_SCAN_GRID]
        angle = "theta_m" if est.side == "motor" else "theta_l"
        Hq = _quick_frf(logs, frf, [_stribeck_shapes(sample_velocity(lg.signal(angle), lg.dt, frf.f[-1]), [c.stribeck_velocity for c in cands])
                                    for lg in logs])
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
                                       cand.stribeck_velocity, result.params)
            friction = [TorqueTerm(est.side, cand.names, np.append([result.torques[n][0] for n in t.names], 0.0),
                                   measured.head(2)) if t.names == est.names else t for t in terms]
            alt = _refit(frf, R, result, friction=friction, **kw)
            dF, sd = alt.torques[cand.names[1]]
            if not dF > STRIBECK_PRE_T * sd:
                continue
            refined = _stribeck_refine(logs, frf, frf_options, R, alt, friction, cand, trial_only=True, **kw)
        except ConvergenceError:
            continue
        if refined is None:
            continue
        alt, friction, cand, t_value = refined
        if t_value > STRIBECK_T:
            result, modelled[i], terms = alt, cand, friction
    return result, modelled, terms


def _stribeck_refine(logs, frf, frf_options, R, result, terms, est: CoulombEstimate, trial_only: bool = False, **kw):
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
    kinks, omegas = _kinked_velocities(logs, frf, est, coulomb, dF_now, v, result.params)
    fs = float(frf.meta.get("fs", 1.0 / logs[0].dt)) if isinstance(frf.meta, dict) else 1.0 / logs[0].dt

    def signals(v: float):
        """Per log the shape and its derivative (n, 2)."""
        return [triangle_mean(lambda w: _stribeck_pair(w, v), om, kink=kn, support=STRIBECK_SUPPORT * v).T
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
            trial = _refit(frf, R, result, friction=with_shape(quick, True), **kw)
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
    # measured at the refined velocity, the crossings placed with the fitted height
    basis = _stribeck_basis(logs, frf, frf_options, est, coulomb, dF_now, v, result.params)
    # whether there is a Stribeck term at all is judged at the refined v_s, its height's t-value
    # with v_s given (under dF = 0 the velocity does not exist; the grid scan's threshold covers
    # having picked the best one)
    cond = _refit(frf, R, result, friction=with_shape(basis, False, measured=True), **kw)
    dF, sd = cond.torques[est.names[1]]
    t_value = dF / sd if sd > 0 else 0.0
    if trial_only and not t_value > STRIBECK_T:
        return None  # a candidate the decision rejects
    # the final fit keeps the derivative (its coefficient ~0 at the refined v_s), so that the
    # velocity's uncertainty is in the covariance: without it dF's stddev was a third of its
    # spread on the strong-bump bench (dF and v_s are strongly correlated)
    friction = with_shape(basis, True, measured=True)
    final = _refit(frf, R, result, friction=friction, **kw)
    dF, (g, sd_g) = final.torques[est.names[1]][0], final.torques[name_dv]
    if dF > 0:
        v *= math.exp(float(np.clip(g / dF, -1.0, 1.0)))
    refined = _replace(est, stribeck_velocity=v, stribeck_velocity_stddev=v * sd_g / dF if dF > 0 else 0.0)
    return final, friction, refined, t_value


def _kinked_velocities(logs, frf: FRFData, est: CoulombEstimate, coulomb: float, dF: float, v: float, params):
    """Per log the friction's kink at the crossings (:class:`Kink`, with the Stribeck part of
    height ``dF`` and velocity ``v``) and the friction velocity placed with it."""
    angle = "theta_m" if est.side == "motor" else "theta_l"
    kinks = [_kink(_replace(est, coulomb=coulomb, stribeck=max(dF, 0.0), stribeck_velocity=v), params, lg.dt) for lg in logs]
    return kinks, [friction_velocity(lg.signal(angle), lg.dt, frf.f[-1], kn) for lg, kn in zip(logs, kinks)]


def _stribeck_basis(logs, frf: FRFData, frf_options: dict, est: CoulombEstimate, coulomb: float, dF: float, v: float,
                    params) -> TorqueTerm:
    """The Coulomb basis, the Stribeck shape of velocity ``v`` and its ``d/d ln v``, measured as
    the estimator of ``frf`` measures the outputs (:func:`_torque_terms`), the crossings placed
    with the kink of ``coulomb`` and ``dF``: the velocity's slope changes by ``2 (F_c + dF) dt / J``
    there, and crossings placed with the Coulomb kink alone (a candidate starts at dF = 0) left
    J_M 0.3 stddev high on the cobot bench."""
    kinks, omegas = _kinked_velocities(logs, frf, est, coulomb, dF, v, params)
    names = est.names + (est.names[1] + "_dlnv",)
    signals = [np.column_stack([sign_triangle_mean(om, kn),
                                triangle_mean(lambda w: _stribeck_pair(w, v), om, kink=kn, support=STRIBECK_SUPPORT * v).T])
               for om, kn in zip(omegas, kinks)]
    new = _torque_terms(logs, [_TorqueSpec(est.side, names, np.zeros(3), signals, (True,) * 3)], frf, frf_options)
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


def _stribeck_shapes(omega: np.ndarray, velocities) -> np.ndarray:
    """``sign(omega) exp(-(omega / v)^2)`` for each ``v``, rows (len(velocities), n)."""
    w2, sg = omega**2, np.sign(omega)
    out = np.empty((len(velocities), len(omega)))
    for j, v in enumerate(velocities):
        # exponents clipped at -50 (exp -50 ~ 2e-22): underflow to subnormals is slow
        np.exp(np.maximum(w2 * (-1.0 / v**2), -50.0), out=out[j])
        out[j] *= sg
    return out


def _stribeck_dlnv(omega: np.ndarray, v: float) -> np.ndarray:
    """``d/d ln v`` of the Stribeck shape: ``sign(omega) exp(-(omega / v)^2) 2 (omega / v)^2``."""
    u2 = (omega / v) ** 2
    return np.sign(omega) * np.exp(np.maximum(-u2, -50.0)) * 2.0 * u2


def _stribeck_pair(omega: np.ndarray, v: float) -> np.ndarray:
    """The Stribeck shape and its ``d/d ln v`` (:func:`_stribeck_dlnv`), rows (2, n)."""
    u2 = (omega / v) ** 2
    out = np.empty((2, len(omega)))
    np.exp(np.maximum(-u2, -50.0), out=out[0])
    out[0] *= np.sign(omega)
    np.multiply(out[0], 2.0 * u2, out=out[1])
    return out


def _stribeck_signal(omega: np.ndarray, v: float, kink: Kink | None = None) -> np.ndarray:
    """The Stribeck shape of velocity ``v`` under the triangle weight (:func:`triangle_mean`)."""
    return triangle_mean(lambda om: _stribeck_shapes(om, [v])[0], omega, kink=kink, support=STRIBECK_SUPPORT * v)


def _kink(est: CoulombEstimate, params: TwoMassParams, dt: float) -> Kink | None:
    """``est``'s friction as the velocity's kink at a crossing (:class:`Kink`), with J_M or J_L."""
    J = params.J_M if est.side == "motor" else params.J_L
    if not J > 0 or est.coulomb <= 0:
        return None
    return Kink(est.coulomb * dt / J, max(est.stribeck, 0.0) * dt / J, est.stribeck_velocity)


@dataclass(frozen=True)
class _TorqueSpec:
    """A torque to model: its side, coefficient names, start values and basis signals per log."""

    side: str
    names: tuple
    coef: np.ndarray
    signals: list  # per log: (n, nb) basis signals
    boxed: tuple  # per basis: a triangle mean (:func:`triangle_mean`; sinc^2 to divide out)


def _friction_spec(logs, est: CoulombEstimate, f_max: float, params: TwoMassParams) -> _TorqueSpec:
    """Friction of ``est``'s side: ``basis(omega)`` under the triangle weight; ``f_max`` the band
    edge [Hz] (:func:`sample_velocity`), ``params`` the inertias for the friction's kink."""
    angle = "theta_m" if est.side == "motor" else "theta_l"
    nb = len(est.coefficients)
    signals = []
    for lg in logs:
        kink = _kink(est, params, lg.dt)
        omega = friction_velocity(lg.signal(angle), lg.dt, f_max, kink)
        cols = [sign_triangle_mean(omega, kink)]  # the Coulomb basis exactly; the Stribeck shape by sub-samples
        cols += [_stribeck_signal(omega, est.stribeck_velocity, kink)] if nb > 1 else []
        signals.append(np.column_stack(cols))
    return _TorqueSpec(est.side, est.names, est.coefficients, signals, (True,) * nb)


def _cogging_spec(logs, orders) -> _TorqueSpec:
    """Cogging torque ``a_n sin(n theta_M) + b_n cos(n theta_M)`` of the given orders (per motor revolution)."""
    names = tuple(f"cogging{n}_{f}" for n in orders for f in ("sin", "cos"))
    signals = [np.column_stack([f(n * lg.signal("theta_m")) for n in orders for f in (np.sin, np.cos)]) for lg in logs]
    return _TorqueSpec("motor", names, np.zeros(len(names)), signals, (False,) * len(names))


def _log_counts(m: dict, n_logs: int) -> list | None:
    """Realizations per log of a periodic FRF's ``meta`` (None when it is not one of ``n_logs`` logs)."""
    if m.get("estimator") != "periodic" or "start_samples" not in m:
        return None
    counts = [e["realizations"] for e in m["logs"]] if "logs" in m else [len(m["start_samples"])]
    return counts if len(counts) == n_logs and sum(counts) == len(m["start_samples"]) else None


def _dropped_per_log(frf: FRFData, n_logs: int) -> list | None:
    """The transient periods ``frf`` dropped, per log and realization: the FRFs of the torque
    signals and the friction regression use the same (the estimator's detection would judge
    other signals differently)."""
    m = frf.meta if isinstance(frf.meta, dict) else {}
    counts = _log_counts(m, n_logs)
    if counts is None or "periods_dropped" not in m:
        return None
    starts = np.cumsum([0] + counts)
    return [[int(d) for d in m["periods_dropped"][a:b]] for a, b in zip(starts[:-1], starts[1:])]


def _torque_terms(logs, specs, frf: FRFData, frf_options: dict) -> list:
    """:class:`TorqueTerm` of each spec, measured as the estimator of ``frf`` measures the outputs.

    A periodic ``frf``: each realization's record (its steady periods) through
    :func:`sysid.leakage.leakage_map`, the realizations averaged, so that the term is exact on the
    record's bins. Where a basis signal is not periodic (cogging of a drifting motor, friction)
    its content in the bins around a line enters the estimator's leakage step there through the
    plant, which at the lowest lines changes steeply from bin to bin; evaluated at the line alone,
    that left J_M 1.5 stddev high on a noise-free cobot bench. Otherwise the basis signals go
    through the estimator in place of the outputs (at most three per pass), at the lines. Empty
    when the lines differ.
    """
    m = frf.meta if isinstance(frf.meta, dict) else {}
    counts = _log_counts(m, len(logs))
    if counts is not None:
        rows = _realization_rows(logs, m, counts)
        return [_binned_term(sp, m, rows) for sp in specs]
    signals = [(i, b) for i, sp in enumerate(specs) for b in range(len(sp.names))]
    H = {}
    slots = ("theta_m", "theta_l", "tau_s")  # carriers of the basis signals through the estimator
    for start in range(0, len(signals), len(slots)):
        chunk = signals[start : start + len(slots)]
        marked = []
        for k, lg in enumerate(logs):
            data = lg.data[[c for c in ("t", "tau_m", "r") if c in lg.data]].copy()
            for slot, (i, b) in zip(slots, chunk):
                data[slot] = specs[i].signals[k][:, b]
            marked.append(_replace(lg, data=data))
        fr = frf_from_logs(marked, outputs=slots[: len(chunk)], **frf_options)
        if fr.f.shape != frf.f.shape or not np.allclose(fr.f, frf.f):
            return []
        fs = float(fr.meta.get("fs", 1.0 / logs[0].dt))
        for j, (i, b) in enumerate(chunk):
            H[i, b] = fr.G[:, j] / np.sinc(fr.f / fs) ** 2 if specs[i].boxed[b] else fr.G[:, j]
    return [TorqueTerm.at_lines(sp.side, sp.names, sp.coef, frf.f, np.column_stack([H[i, b] for b in range(len(sp.names))]))
            for i, sp in enumerate(specs)]


def _realization_rows(logs, m: dict, counts: list) -> list:
    """Per realization of a periodic FRF (``m`` its meta): its log, its record and the estimator's
    rows (:func:`sysid.leakage.leakage_rows`), shared by every basis signal."""
    n_per, lines = int(m["samples_per_period"]), np.asarray(m["lines"], dtype=int)
    out = []
    for k, a, _steady, rows in steady_records(m, len(logs)):
        rec = slice(int(rows[0]), int(rows[-1]) + 1) if rows[-1] - rows[0] + 1 == rows.size else rows
        out.append((k, rec, leakage_rows(logs[k].signal("tau_m")[rec], n_per, lines)))
    return out


def _binned_term(sp: "_TorqueSpec", m: dict, rows: list) -> TorqueTerm:
    """``sp``'s term on the record bins of a periodic FRF's realizations (``m`` its meta, ``rows``
    from :func:`_realization_rows`)."""
    fs = float(m["fs"])
    boxed = np.array(sp.boxed, dtype=bool)
    freqs, weights = [], []
    for k, rec, row in rows:
        bins, A, N = leakage_apply(row, sp.signals[k][rec])
        A[:, :, boxed] /= np.sinc(bins / N)[:, :, None] ** 2
        freqs.append(bins * (fs / N))
        weights.append(A)
    fu, inv = np.unique(np.concatenate(freqs, axis=1), return_inverse=True)
    idx = inv.reshape(len(freqs[0]), -1)
    A = np.concatenate(weights, axis=1).transpose(2, 0, 1) / len(weights)  # (nb, nf, ne): mean over realizations
    return TorqueTerm(sp.side, sp.names, sp.coef, ((fu, idx, A),))


#: The error a term on the bins may leave at a line by taking ``P`` as flat over some of them,
#: in noise standard deviations there (summed bound, at the fitted coefficients plus 3 stddev).
EXACT_TOL = 0.01


def _exact_terms(result: FitResult, tol: float = EXACT_TOL) -> list:
    """``result``'s torque terms evaluated on the record's bins (:class:`TorqueTerm` ``exact``).

    Per line only the bins whose share ``c A_e (P(f_e) - P(f_line))`` (whitened, at the fit's
    plant and coefficients ``|c| + 3 sd``) matters are kept; the others are folded into the line,
    as long as the sum of their shares stays below ``tol``: on the paper bench that leaves one or
    two bins of a line's hundreds, on the cobot joint (a drifting motor, cogging) most of them.
    """
    prob, x = result.problem
    values = prob.values(x)
    out = []
    for t in result.torque_terms:
        scale = np.array([abs(result.torques[n][0]) + 3.0 * result.torques[n][1] for n in t.names])
        groups, b0 = [], 0
        for fu, idx, A in t.groups:
            nb = len(A)
            if idx.shape[1] == 1:
                groups.append((fu, idx, A))
                b0 += nb
                continue
            P = plant_frf(values, prob.R, fu, prob.outputs, source=t.side)
            dP = P[idx] - P[idx[:, :1]]  # (nf, ne, ny)
            share = np.linalg.norm(np.einsum("kij,kej->kei", prob.Linv, dP), axis=2)  # (nf, ne)
            share = share * np.max(np.abs(A) * scale[b0 : b0 + nb, None, None], axis=0)
            order = np.argsort(share[:, 1:], axis=1) + 1
            drop = np.cumsum(np.take_along_axis(share, order, axis=1), axis=1) <= tol
            keep = [order[l][~drop[l]] for l in range(len(idx))]
            ne = 1 + max(len(k) for k in keep)
            idx2 = np.repeat(idx[:, :1], ne, axis=1)
            A2 = np.zeros((nb, len(idx), ne), dtype=complex)
            A2[:, :, 0] = A.sum(axis=2)
            for l, k in enumerate(keep):
                idx2[l, 1 : 1 + len(k)] = idx[l, k]
                A2[:, l, 1 : 1 + len(k)] = A[:, l, k]
                A2[:, l, 0] -= A[:, l, k].sum(axis=1)
            used, inv = np.unique(idx2, return_inverse=True)
            groups.append((fu[used], inv.reshape(idx2.shape), A2))
            b0 += nb
        out.append(_replace(t, groups=tuple(groups), exact=True))
    return out


def _refit(frf: FRFData, R: float, previous: FitResult, **kw) -> FitResult:
    """Fit of related data (friction now in the model) from the previous optimum; the automatic
    multi-start only if that local fit fails (a start this close makes it redundant)."""
    try:
        return fit_two_mass(frf, R, start=previous, multistart=False, **kw)
    except ConvergenceError:
        return fit_two_mass(frf, R, start=previous, **kw)


def _attach(res: FitResult, est: CoulombEstimate) -> FitResult:
    """Attach a friction estimate (``compensated``: modelled in the fit, ``+coulomb`` in the method)."""
    field_name = "friction" if est.side == "motor" else "friction_load"
    if not est.compensated:
        return _replace(res, **{field_name: est})
    tag = "+coulomb" if est.side == "motor" else "+coulomb-load"
    method = res.method if tag in res.method else res.method + tag
    return _replace(res, method=method, **{field_name: est})
