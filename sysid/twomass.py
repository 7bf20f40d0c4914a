"""The two-mass model's FRFs as the fit evaluates them, with their Jacobians.

From a dict of parameter values (J_M, J_L, D_M, D_L, K, the delay and the optional lag and spring
to ground): the plant FRFs from the motor or load torque (:func:`plant_frf`), the fitted model
with delay and lag (:func:`model_frf`, :func:`model_jacobian`), its sampled (zero-order hold)
form with aliases (:func:`sampled_frf`) and that of a fit result (:func:`fitted_frf`).
Also the names a fit estimates or fixes. Frequencies [Hz], FRFs in rad/(N m) or N m/(N m).
"""

from __future__ import annotations

import numpy as np

from .errors import InputError
from .model import OUTPUTS, PARAMETER_NAMES, TwoMassParams

__all__ = [
    "FIT_NAMES",
    "FIXABLE_NAMES",
    "model_frf",
    "model_jacobian",
    "sampled_frf",
    "fitted_frf",
    "ALIASES",
    "plant_frf",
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
