"""Cross-check of the stiffness curve with the stiffness K of the FRF fit.

The fit's K is a small-signal stiffness; :func:`cross_check` compares it with the curve's tangent
stiffness averaged over a torsion range, given or visited by the identification log (its torque
through the inverse curve, :func:`excited_range`). Units: torsion [rad], torque [N m],
stiffness [N m/rad].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError
from .stiffness_analysis import StiffnessResult

__all__ = [
    "CrossCheck",
    "excited_range",
    "cross_check",
]


# ---------------------------------------------------------------- cross-check with the FRF fit
@dataclass(frozen=True)
class CrossCheck:
    """Small-signal K of the grey-box fit against the K(dtheta) curve.

    Attributes
    ----------
    K_fit, K_fit_stddev : float
        From the parameter file [N m/rad].
    K_curve, K_curve_stddev : float
        Tangent stiffness averaged over ``dtheta_range`` [N m/rad].
    dtheta_range : tuple
        Centred torsion range averaged over [rad].
    range_source : str
        Where the range came from.
    z : float
        ``(K_fit - K_curve) / sqrt(sd_fit^2 + sd_curve^2)``.
    agree : bool
        ``|z| <= 2``.
    """

    K_fit: float
    K_fit_stddev: float
    K_curve: float
    K_curve_stddev: float
    dtheta_range: tuple
    range_source: str
    z: float
    agree: bool

    def to_dict(self) -> dict:
        return {
            "K_fit": self.K_fit,
            "K_fit_stddev": self.K_fit_stddev,
            "K_curve": self.K_curve,
            "K_curve_stddev": self.K_curve_stddev,
            "dtheta_range": list(self.dtheta_range),
            "range_source": self.range_source,
            "z": self.z,
            "agree": self.agree,
        }


def _inverse(result: StiffnessResult, tau: np.ndarray) -> np.ndarray:
    lo, hi = result.dtheta_range
    u = np.linspace(lo, hi, 2001)
    t = result.model.torque(u)
    t = np.maximum.accumulate(t)
    k_lo, k_hi = (max(float(v), 1e-300) for v in result.model.tangent(np.array([lo, hi])))
    out = np.interp(tau, t, u)
    out = np.where(tau < t[0], lo + (tau - t[0]) / k_lo, out)
    return np.where(tau > t[-1], hi + (tau - t[-1]) / k_hi, out)


def excited_range(result: StiffnessResult, tau_s: np.ndarray, tau0: float | None = None) -> np.ndarray:
    """Centred torsion [rad] a log visited, from its sensor torque [N m] through the inverse curve.

    The sensor offset ``tau0`` defaults to the one estimated from the (first)
    sweep; encoder offsets of the other log are not needed.
    """
    t0 = result.offsets[0]["tau0"] if tau0 is None else tau0
    return _inverse(result, np.asarray(tau_s, float) - t0)


def cross_check(
    result: StiffnessResult,
    K_fit: float,
    K_fit_stddev: float,
    dtheta_range: tuple[float, float] | None = None,
    samples: np.ndarray | None = None,
    range_source: str = "given",
) -> CrossCheck:
    """Compare a small-signal K [N m/rad] with the tangent stiffness averaged over a torsion range.

    Either ``dtheta_range`` (uniform average over [lo, hi], the chord slope) or
    ``samples`` (centred torsion values a multisine visited; the average of the
    tangent over their distribution) is given. The curve's uncertainty is the
    spread of that average over the coefficients' covariance.
    """
    if samples is not None:
        samples = np.asarray(samples, float)
        lo, hi = float(np.percentile(samples, 0.5)), float(np.percentile(samples, 99.5))
        hist, edges = np.histogram(np.clip(samples, lo, hi), bins=64, range=(lo, hi) if hi > lo else None)
        u = 0.5 * (edges[1:] + edges[:-1])
        w = hist / hist.sum()
    elif dtheta_range is not None:
        lo, hi = sorted(float(v) for v in dtheta_range)
        u = np.linspace(lo, hi, 201) if hi > lo else np.array([lo])
        w = np.full(len(u), 1.0 / len(u))
    else:
        raise InputError("cross-check: give the torsion range (--range LO:HI) or a multisine log")
    rlo, rhi = result.dtheta_range
    if lo < rlo - 0.05 * (rhi - rlo) or hi > rhi + 0.05 * (rhi - rlo):
        raise InputError(
            f"cross-check range [{lo:.4g}, {hi:.4g}] rad lies outside the torsion range the sweep supports "
            f"[{rlo:.4g}, {rhi:.4g}] rad"
        )
    m = result.model
    K_curve = float(np.dot(w, m.tangent(u)))
    draws = np.atleast_2d(m.tangent_fn(u, m.draws()))
    sd_curve = float(np.std(draws @ w))
    den = math.hypot(float(K_fit_stddev), sd_curve)
    z = (float(K_fit) - K_curve) / den if den > 0 else float("inf")
    return CrossCheck(
        K_fit=float(K_fit),
        K_fit_stddev=float(K_fit_stddev),
        K_curve=K_curve,
        K_curve_stddev=sd_curve,
        dtheta_range=(lo, hi),
        range_source=range_source,
        z=float(z),
        agree=bool(abs(z) <= 2.0),
    )
