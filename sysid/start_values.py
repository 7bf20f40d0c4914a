"""Start values of the fit from the data only: modal candidates and the initial guess.

Resonance and anti-resonance from the extrema of ``|theta_M / T_M| w^2`` (or the resonance of the
other outputs), the total inertia from the magnitude level, damping and delay from a coarse grid
of the cost (:func:`initial_guess`).
"""

from __future__ import annotations

import math

import numpy as np

from .errors import ConvergenceError
from .frf_data import FRFData
from .likelihood import FitProblem
from .model import PARAMETER_NAMES
from .twomass import FIT_NAMES, model_frf

__all__ = [
    "initial_guess",
]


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


def _scaled_level(prob: FitProblem, values: dict) -> dict:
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
    prob = FitProblem(frf, R, FIT_NAMES, {})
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
