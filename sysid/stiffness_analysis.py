"""The stiffness curve K(dtheta) from torsion and joint torque: cells, branches, centre, dead band.

The torsion is ``dtheta = theta_M / R - theta_L`` [rad] and the joint torque ``tau_s`` [N m].
From the loading and unloading branches (:mod:`sysid.branches`) per torsion cell, the offsets
(centre of the odd curve), the rate-dependent part, the mid-line, a lost-motion dead band,
hysteresis and lost motion; then the models of :mod:`sysid.stiffness_models` fitted to the
mid-line, with tangent and secant stiffness bands (:class:`StiffnessResult`). The steps in
detail: docs/stiffness.md. Units: torsion [rad], torque [N m], stiffness [N m/rad], time [s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import pandas as pd
from scipy.optimize import minimize_scalar

from .branches import settled_labels, detect_branches
from .current_friction import CurrentFriction
from .errors import InputError
from .kinematic_error import KinematicError
from .log_kind import LOCKED, MOVING, NEITHER, classify
from .moving_joint import MotionLog, fit_moving_joint, joint_motion
from .stiffness_models import (
    MODEL_NAMES, StiffnessModel, corr_inflation, fit_models, lag1, select_model, softening_refusal, with_dead_band,
)

if TYPE_CHECKING:  # annotations only
    from .stiffness_check import CrossCheck

__all__ = [
    "StiffnessResult",
    "torsion",
    "stiffness_from_arrays",
    "stiffness_from_log",
    "stiffness_from_logs",
    "log_gear_ratio",
]


#: Number of torsion bins of the mid-line.
DEFAULT_BINS = 160
#: Fewest samples in a (bin, branch) cell for it to count.
MIN_CELL = 3


def _dead_band(g: np.ndarray, m: np.ndarray) -> tuple[float, float]:
    """Half-width [rad] of a lost-motion dead band of the odd mid-line, and its stddev.

    A quadratic fitted to the folded mid-line between 3 % and 25 % of its largest
    torque is extrapolated to zero torque; a curve through the origin gives 0.
    """
    a = np.abs(g)
    yf = np.where(g < 0, -m, m)
    ymax = float(np.max(yf))
    sel = (yf > 0.03 * ymax) & (yf < 0.25 * ymax)
    if sel.sum() < 8 or not ymax > 0:
        return 0.0, float("inf")
    X = np.column_stack([np.ones(sel.sum()), a[sel], a[sel] ** 2])
    coef, *_ = np.linalg.lstsq(X, yf[sel], rcond=None)
    r = yf[sel] - X @ coef
    # the correlation along the torsion angle (sorted by |u| the two sides interleave)
    side = np.where(g[sel] < 0, -1.0, 1.0)
    cov = float(r @ r) / max(sel.sum() - 3, 1) * np.linalg.pinv(X.T @ X) * corr_inflation(
        (side * r)[np.argsort(g[sel], kind="stable")])
    c0, c1, c2 = coef
    if not c1 > 0:
        return 0.0, float("inf")
    b = -c0 / c1
    for _ in range(20):  # Newton on c0 + c1 b + c2 b^2 = 0 from the linear root
        d = c1 + 2.0 * c2 * b
        if d <= 0:
            return 0.0, float("inf")
        b -= (c0 + c1 * b + c2 * b * b) / d
    grad = -np.array([1.0, b, b * b]) / (c1 + 2.0 * c2 * b)
    return float(b), float(math.sqrt(max(grad @ cov @ grad, 0.0)))


def _check_spring(g: np.ndarray, m: np.ndarray) -> None:
    """The mid-line must rise with the torsion: a clear error for a sign slip or no spring at all."""
    gc = g - g.mean()
    mc = m - m.mean()
    sxx, sxy, syy = float(gc @ gc), float(gc @ mc), float(mc @ mc)
    if not syy > 0 or not sxx > 0:
        raise InputError("the joint torque tau_s does not change over the torsion sweep; expected a spring torque")
    k = sxy / sxx
    r2 = sxy * sxy / (sxx * syy)
    if k < 0 and r2 > 0.5:
        raise InputError(
            f"the joint torque tau_s falls as the torsion dtheta = theta_m/R - theta_l rises (slope {k:.4g} N m/rad); "
            "expected a rising spring torque: check the sign of the torque sensor or of an encoder (--map ... or the sidecar)"
        )
    if r2 < 0.5:
        raise InputError(
            f"the joint torque tau_s does not follow the torsion dtheta = theta_m/R - theta_l (R^2 = {r2:.2f} of a "
            "straight line); expected a torsion sweep with the torque sensor on the same joint"
        )


# ---------------------------------------------------------------- branches and offsets
def torsion(theta_m, theta_l, R: float) -> np.ndarray:
    """``dtheta = theta_M / R - theta_L`` [rad] (R > 0)."""
    if not (R > 0 and math.isfinite(R)):
        raise InputError(f"gear ratio R = {R!r}: expected a positive finite number")
    x = np.divide(np.asarray(theta_m, float), R)
    return np.subtract(x, np.asarray(theta_l, float), out=x)  # in place: one array of the record's size


#: Samples per block of :func:`_cell_stats` (its temporaries stay this size, not the record's).
_BLOCK = 1 << 16
#: The sums of :func:`_cell_stats` beyond the counts: all nine of the settled cells, the first three of the others.
_SUMS = ("x", "y", "r", "xx", "xy", "xr", "yr", "rr", "yy")
_MEANS = _SUMS[:3]


def _add_sums(cell: np.ndarray, weights: list, L: int, sums: dict, pair: np.ndarray) -> None:
    """Adds into ``sums`` the count and each weight's sum per cell (``cell`` in ``0..L``, ``L`` the
    cell of samples that belong to none), each sum in sample order (``numpy.add.at``).

    ``weights`` are (name, array) pairs; two at a time go into ``pair`` (a complex work array of
    the block's size) as its real and imaginary parts, summed by one complex ``add.at`` into
    ``sums[name1, name2]``: a complex sum adds the two parts apart, each rounded as a sum of its
    own, and one ``add.at`` of pairs takes 0.67 of the time of two. (Sums over the runs of equal
    cell, ``reduceat``, would take a fifth of the time and round less, but differ in the last bits,
    which the centre's and the three-segment fit's optimizers carry up to 1e-8 in the stddevs.)"""
    sums["n"] += np.bincount(cell, minlength=L + 1)
    for j in range(0, len(weights), 2):
        if j + 1 < len(weights):
            (ka, wa), (kb, wb) = weights[j], weights[j + 1]
            c = pair[: len(wa)]
            c.real = wa
            c.imag = wb
            np.add.at(sums.setdefault((ka, kb), np.zeros(L + 1, dtype=complex)), cell, c)
        else:
            k, w = weights[j]
            np.add.at(sums.setdefault(k, np.zeros(L + 1)), cell, w)


def _unpaired(sums: dict, L: int, nb: int) -> dict:
    """The sums of :func:`_add_sums` by name, of the ``L`` cells as (bin, branch) arrays."""
    out = {}
    for k, v in sums.items():
        if isinstance(k, tuple):
            out[k[0]], out[k[1]] = v.real.copy(), v.imag.copy()
        else:
            out[k] = v
    return {k: v[:L].reshape(nb, 2) for k, v in out.items()}


def _cell_stats(x, y, r, label, edges, settled=None, y0: float = 0.0):
    """Per (bin, branch) counts and sums over uniform ``edges`` of ``x``, ``y - y0`` and ``r``;
    branch index 0 = unloading, 1 = loading: ``(S, Sc)``.

    ``S`` holds the counts ``n`` and the sums of x, y and r (zeros when ``r`` is None) of the
    cells of ``label``; ``Sc`` (None without ``settled``) the counts and all nine sums (x, y, r
    and the products xx, xy, xr, yr, rr, yy) of the cells of the labels ``settled``, in the same
    pass. The record is taken in blocks of :data:`_BLOCK` samples (its temporaries stay that
    size, in the cache), each added into the sums in sample order (:func:`_add_sums`, samples
    outside the cells into one cell more, dropped at the end): the same sums as one ``bincount``
    over the whole record, bit for bit.
    """
    nb = len(edges) - 1
    width = (edges[-1] - edges[0]) / nb
    L = 2 * nb
    S = {"n": np.zeros(L + 1, dtype=np.int64)}
    Sc = None if settled is None else {"n": np.zeros(L + 1, dtype=np.int64)}
    pair = np.empty(min(_BLOCK, len(x)), dtype=complex)
    for i in range(0, len(x), _BLOCK):
        xb = x[i : i + _BLOCK]
        yb = y[i : i + _BLOCK] - y0 if y0 else y[i : i + _BLOCK]
        t = (xb - edges[0]) * (1.0 / width)
        inside = (t >= 0) & (t < nb)  # floor(t) in 0..nb-1 (NaN in neither)
        with np.errstate(invalid="ignore"):  # a NaN's or far sample's cast is masked out below
            b2 = t.astype(np.int64)  # floor(t) where t >= 0
        b2 *= 2
        del t
        rb = r[i : i + _BLOCK] if r is not None else None
        for lab, sums in ((label, S), (settled, Sc)):
            if sums is None:
                continue
            lb = lab[i : i + _BLOCK]
            cell = b2 + (lb > 0)
            cell[~(inside & (lb != 0))] = L
            w = [("x", xb), ("y", yb)]
            if rb is not None:
                w.append(("r", rb))
            if sums is Sc:
                w += [("xx", xb * xb), ("xy", xb * yb), ("xr", xb * rb), ("yr", yb * rb), ("rr", rb * rb),
                      ("yy", yb * yb)]
            _add_sums(cell, w, L, sums, pair)
    S = _unpaired(S, L, nb)
    if r is None:
        S["r"] = np.zeros_like(S["x"])
    return S, (None if Sc is None else _unpaired(Sc, L, nb))


def _add_stats(a, b):
    return {k: a[k] + b[k] for k in a}


def _rate_coefficient(S, rate_noise_var: float = 0.0) -> tuple[float, float, bool]:
    """Pooled within-cell fit of ``y = a_cell + k_cell x + c r``: (c, stddev c, identifiable).

    ``c`` is identifiable only when the rate varies within cells well beyond the
    noise of the rate estimate (``rate_noise_var`` [rad^2/s^2]); otherwise the
    errors in the measured torsion (quantization, whose error is correlated in
    time) bias it and it is returned as 0 with infinite stddev.
    """
    n = S["n"]
    ok = n >= MIN_CELL
    nn = np.where(ok, n, 1.0)
    cxx = S["xx"] - S["x"] ** 2 / nn
    cxy = S["xy"] - S["x"] * S["y"] / nn
    cxr = S["xr"] - S["x"] * S["r"] / nn
    cyr = S["yr"] - S["y"] * S["r"] / nn
    crr = S["rr"] - S["r"] ** 2 / nn
    cyy = S["yy"] - S["y"] ** 2 / nn
    scale = np.max(np.abs(S["xx"][ok] / nn[ok])) if ok.any() else 1.0
    hasx = ok & (cxx > 1e-12 * scale)
    cxx_s = np.where(hasx, cxx, 1.0)
    rr = np.where(ok, crr - np.where(hasx, cxr**2 / cxx_s, 0.0), 0.0)
    yr = np.where(ok, cyr - np.where(hasx, cxy * cxr / cxx_s, 0.0), 0.0)
    yy = np.where(ok, cyy - np.where(hasx, cxy**2 / cxx_s, 0.0), 0.0)
    Srr, Syr = float(rr.sum()), float(yr.sum())
    n_used = float(np.sum(np.where(ok, n, 0.0)))
    if not Srr > 0 or Srr < 10.0 * rate_noise_var * n_used:
        return 0.0, float("inf"), False
    # errors in the rate regressor attenuate c: remove the rate-noise part of its spread
    Srr = Srr - rate_noise_var * n_used
    c = Syr / Srr
    dof = float(np.sum(np.where(ok, n - 2 - hasx, 0.0))) - 1.0
    s2 = max(float(yy.sum()) - c * Syr, 0.0) / max(dof, 1.0)
    return c, math.sqrt(s2 / Srr), True


def _branch_curves(S, c: float):
    """Corrected cell means per branch: lists of (x, y, n) arrays, unloading then loading."""
    out = []
    for j in (0, 1):
        n = S["n"][:, j]
        ok = n >= MIN_CELL
        xm = S["x"][ok, j] / n[ok]
        ym = (S["y"][ok, j] - c * S["r"][ok, j]) / n[ok]
        out.append((xm, ym, n[ok]))
    return out


def _midline(curves, centres):
    """Mid-line and half-width at bin centres covered by both branches."""
    (xd, yd, _), (xu, yu, _) = curves
    if len(xd) < 2 or len(xu) < 2:
        return np.array([]), np.array([]), np.array([])
    lo = max(xd.min(), xu.min())
    hi = min(xd.max(), xu.max())
    g = centres[(centres >= lo) & (centres <= hi)]
    od, ou = np.argsort(xd), np.argsort(xu)
    yd_g = np.interp(g, xd[od], yd[od])
    yu_g = np.interp(g, xu[ou], yu[ou])
    return g, 0.5 * (yu_g + yd_g), 0.5 * (yu_g - yd_g)


def _centre(g: np.ndarray, m: np.ndarray) -> tuple[float, float, bool]:
    """Centre of point symmetry of the mid-line: (dtheta0, tau0, identified)."""
    gmin, gmax = float(g.min()), float(g.max())
    span = gmax - gmin
    mid = 0.5 * (gmin + gmax)

    def mismatch(t0):
        refl = 2.0 * t0 - g
        ok = (refl >= gmin) & (refl <= gmax)
        if ok.sum() < max(8, 0.3 * len(g)):
            return np.inf, np.nan, 0
        s = m[ok] + np.interp(refl[ok], g, m)
        return float(np.var(s)), 0.5 * float(np.mean(s)), int(ok.sum())

    cands = mid + np.linspace(-0.25, 0.25, 101) * span
    vals = np.array([mismatch(t)[0] for t in cands])
    finite = np.isfinite(vals)
    if not finite.any():
        return mid, float(np.interp(mid, g, m)), False
    cap = 10.0 * float(np.max(vals[finite])) + 1e-300
    i = int(np.argmin(np.where(finite, vals, np.inf)))
    a = cands[max(i - 1, 0)]
    b = cands[min(i + 1, len(cands) - 1)]
    res = minimize_scalar(lambda t: min(mismatch(t)[0], cap), bounds=(a, b), method="bounded",
                          options={"xatol": span * 1e-6})
    t_best = float(res.x) if res.fun <= vals[i] else float(cands[i])
    _, tau_best, _ = mismatch(t_best)
    # a straight line is symmetric about every point of it: no centre to find
    if _is_curved(g, m):
        return t_best, tau_best, True
    return mid, float(np.interp(mid, g, m)), False


def _is_curved(g: np.ndarray, m: np.ndarray) -> bool:
    """Whether the mid-line departs from a straight line (BIC, degree 1 against 5).

    The noise level is that of the degree-5 residuals, the point count reduced
    for their lag-1 correlation.
    """
    z = (g - g.mean()) / (0.5 * (g.max() - g.min()))
    n = len(z)
    rss = []
    for deg in (1, 5):
        V = np.vander(z, deg + 1)
        coef, *_ = np.linalg.lstsq(V, m, rcond=None)
        r = m - V @ coef
        rss.append(float(r @ r))
    s2 = max(rss[1] / max(n - 6, 1), 1e-300)
    rho = lag1(r)
    n_eff = max(n * (1.0 - rho) / (1.0 + rho), 8.0)
    bic1 = (n_eff / n) * rss[0] / s2 + 2 * math.log(n_eff)
    bic5 = (n_eff / n) * rss[1] / s2 + 6 * math.log(n_eff)
    return bic5 + 10.0 < bic1


def _local_value(x, y, at: float, half: float, lo: float | None = None, hi: float | None = None):
    """Local linear fit y = a + b (x - at) on points within ``half`` of ``at`` (or in [lo, hi]): (a, sd a, b)."""
    lo = at - half if lo is None else lo
    hi = at + half if hi is None else hi
    sel = (x >= lo) & (x <= hi)
    if sel.sum() < 3:
        idx = np.argsort(np.abs(x - at))[:3]
        sel = np.zeros(len(x), bool)
        sel[idx] = True
    X = np.column_stack([np.ones(sel.sum()), x[sel] - at])
    coef, *_ = np.linalg.lstsq(X, y[sel], rcond=None)
    r = y[sel] - X @ coef
    dof = max(sel.sum() - 2, 1)
    cov = float(r @ r) / dof * np.linalg.pinv(X.T @ X) * corr_inflation(r)
    return float(coef[0]), math.sqrt(max(cov[0, 0], 0.0)), float(coef[1]), cov


# ---------------------------------------------------------------- result
@dataclass(frozen=True)
class StiffnessResult:
    """Stiffness analysis of one or more torsion sweeps.

    Attributes
    ----------
    model : StiffnessModel
        The model chosen (by ``auto`` or by the caller).
    alternatives : tuple of StiffnessModel
        Every model fitted, with AIC and BIC.
    selection : str
        ``"auto (BIC)"`` or ``"requested"``.
    R : float
        Gear ratio used.
    offsets : list of dict
        Per log: ``dtheta0`` [rad], ``tau0`` [N m], ``identified`` (False when
        the curve is straight and the middle of the span was taken).
    hysteresis_torque, hysteresis_torque_stddev : float
        Torque width of the loop at dtheta = 0 [N m].
    lost_motion, lost_motion_stddev : float
        Torsion width of the loop at zero torque [rad].
    rate_coefficient, rate_coefficient_stddev : float
        ``c`` of ``T_S = f(dtheta) + c d(dtheta)/dt`` [N m s/rad].
    rate_removed : bool
        Whether ``c`` was identifiable and significant (|c| > 3 sd) and removed from the
        branches before they are averaged into the mid-line. The hysteresis and
        lost motion are measured on the branches as logged (a quasi-static sweep
        cannot tell a rate-proportional torque from a hysteresis band).
    dtheta_range : tuple
        Centred torsion range [rad] covered by both branches.
    midline : DataFrame
        ``dtheta`` [rad], ``tau`` [N m], ``half_width`` [N m] of the mid-line.
    branches : DataFrame
        ``branch`` (+1 loading, -1 unloading), ``dtheta``, ``tau``, ``n``.
    curve : DataFrame
        On a grid over the range: ``dtheta``, ``tau``, ``k_tangent``,
        ``k_tangent_lo``, ``k_tangent_hi``, ``k_secant``, ``k_secant_lo``,
        ``k_secant_hi`` (95 % bands) [N m/rad].
    n_samples : int
        Samples on either branch.
    warnings : tuple of str
        What limits the result (e.g. a segment the sweep hardly reaches).
    cross_check : CrossCheck or None
        Set by :meth:`with_cross_check`.
    log_kinds : tuple of LogKind
        Per log, what kind of stiffness log it is and what follows for the result.
    tau_s_kind : str
        ``"sensor"`` (torque sensor at the output) or ``"current"`` (from the motor current).
    width : str
        What the width between the branches is: ``"hysteresis"`` or, for a current-based
        torque on a held load, ``"hysteresis and friction"``.
    kinematic_error : KinematicError or None
        The kinematic error estimated and removed (moving joint) or why not.
    friction : CurrentFriction or None
        Friction fitted in a current-based torque on a moving joint and removed.
    refused : tuple of str
        Physically impossible results the data seemed to call for, and why each was refused.
    hysteresis_measured : float
        The loop's width as measured before the ``>= 0`` rule [N m].
    notes : tuple of str
        What the data could not separate (e.g. part of a load-side kinematic error).
    """

    model: StiffnessModel
    alternatives: tuple
    selection: str
    R: float
    offsets: list
    hysteresis_torque: float
    hysteresis_torque_stddev: float
    lost_motion: float
    lost_motion_stddev: float
    rate_coefficient: float
    rate_coefficient_stddev: float
    rate_removed: bool
    dtheta_range: tuple
    midline: pd.DataFrame
    branches: pd.DataFrame
    curve: pd.DataFrame
    n_samples: int
    warnings: tuple = ()
    cross_check: "CrossCheck | None" = None
    log_kinds: tuple = ()
    tau_s_kind: str = "sensor"
    width: str = "hysteresis"
    kinematic_error: "KinematicError | None" = None
    friction: "CurrentFriction | None" = None
    refused: tuple = ()
    hysteresis_measured: float = float("nan")
    notes: tuple = ()
    #: points of the lookup table that :meth:`to_table` and :meth:`to_dict` write by default
    points: int = 61

    def with_cross_check(self, check: "CrossCheck") -> "StiffnessResult":
        """The same result carrying a cross-check with the FRF fit (written into :meth:`to_table`)."""
        from dataclasses import replace

        return replace(self, cross_check=check)

    def lookup(self, points: int = 61) -> pd.DataFrame:
        """Lookup table on ``points`` points over the supported range.

        Columns ``dtheta`` [rad], ``tau`` [N m], ``k`` (tangent) [N m/rad], ``k_lo``, ``k_hi``
        (95 % band of the tangent), ``k_secant``, ``k_secant_lo``, ``k_secant_hi`` [N m/rad].
        """
        lo, hi = self.dtheta_range
        u = np.linspace(lo, hi, int(points))
        klo, khi, slo, shi = _bands(self.model, u)
        return pd.DataFrame({
            "dtheta": u, "tau": self.model.torque(u), "k": self.model.tangent(u), "k_lo": klo, "k_hi": khi,
            "k_secant": self.model.secant(u), "k_secant_lo": slo, "k_secant_hi": shi,
        })

    def model_summary(self, m: StiffnessModel) -> dict:
        return {"model": m.name, "coefficients": dict(m.coefficients), "stddev": dict(m.stddev),
                "n_params": float(m.n_params), "rss": m.rss, "aic": m.aic, "bic": m.bic}

    def to_table(self, points: int | None = None) -> dict:
        """The ``[stiffness]`` table of the parameter file (TOML-ready), its lookup table on ``points``
        points (default :attr:`points`)."""
        points = self.points if points is None else points
        t = self.lookup(points)
        table = {
            "model": self.model.name,
            "selection": self.selection,
            "coefficients": {k: float(v) for k, v in self.model.coefficients.items()},
            "stddev": {k: float(v) for k, v in self.model.stddev.items()},
            "hysteresis_torque": float(self.hysteresis_torque),
            "hysteresis_torque_stddev": float(self.hysteresis_torque_stddev),
            "lost_motion": float(self.lost_motion),
            "lost_motion_stddev": float(self.lost_motion_stddev),
            "rate_coefficient": float(self.rate_coefficient),
            "rate_coefficient_stddev": _finite(self.rate_coefficient_stddev),
            "rate_removed": bool(self.rate_removed),
            "dtheta_range": [float(v) for v in self.dtheta_range],
            "offsets": [{k: (bool(v) if isinstance(v, (bool, np.bool_)) else float(v)) for k, v in o.items()}
                        for o in self.offsets],
            "table": {c: [float(v) for v in t[c]] for c in ("dtheta", "tau", "k", "k_lo", "k_hi")},
            "alternatives": [
                {"model": m.name, "n_params": float(m.n_params), "aic": _finite(m.aic), "bic": _finite(m.bic),
                 "coefficients": {k: float(v) for k, v in m.coefficients.items()}}
                for m in self.alternatives
            ],
        }
        if self.model.name == "spline":
            table["spline"] = {"degree": 3, **self.model.extra}
        table["tau_s"] = self.tau_s_kind
        table["width"] = self.width
        table["hysteresis_measured"] = _finite(self.hysteresis_measured)
        if self.log_kinds:
            table["log_kind"] = self.log_kinds[0].kind
            table["log_kinds"] = [k.to_dict() for k in self.log_kinds]
        if self.kinematic_error is not None:
            table["kinematic_error"] = self.kinematic_error.to_dict()
        if self.friction is not None:
            table["friction"] = self.friction.to_dict()
        table["refused"] = list(self.refused)
        table["notes"] = list(self.notes)
        table["warnings"] = list(self.warnings)
        if self.cross_check is not None:
            table["cross_check"] = self.cross_check.to_dict()
        return table

    def to_json(self, points: int | None = None) -> dict:
        """Keys ``model``, ``coefficients``, ``stddev``, ``hysteresis_torque``, ``lost_motion``,
        ``table`` and more (``alternatives``, ``offsets``, ``dtheta_range``, ``rate_coefficient``, ...)."""
        points = self.points if points is None else points
        doc = self.to_table(points)
        doc["alternatives"] = [self.model_summary(m) for m in self.alternatives]
        t = self.lookup(points)
        doc["secant"] = {c: t[c].tolist() for c in ("k_secant", "k_secant_lo", "k_secant_hi")}
        doc["R"] = self.R
        doc["n_samples"] = self.n_samples
        return doc

    def to_dict(self) -> dict:
        """What ``sysid stiffness --json`` prints (:meth:`to_json` on :attr:`points` points)."""
        return self.to_json()

    def plot(self, **kwargs):
        """Joint torque against torsion and K(dtheta) (:func:`sysid.plots.stiffness_curve`);
        returns ``(fig, axes)``."""
        from .plots import stiffness_curve

        return stiffness_curve(self, **kwargs)


def _finite(v: float) -> float:
    v = float(v)
    return v if math.isfinite(v) else float("nan")


# ---------------------------------------------------------------- analysis
def _bands(model: StiffnessModel, u: np.ndarray):
    th = model.draws()
    k = np.atleast_2d(model.tangent_fn(u, th))
    tau = np.atleast_2d(model.torque_fn(u, th))
    k0 = np.atleast_2d(model.tangent_fn(np.zeros(1), th))[:, :1]
    with np.errstate(divide="ignore", invalid="ignore"):
        sec = np.where(np.abs(u) > 1e-12, tau / np.where(np.abs(u) > 1e-12, u, 1.0), k0)
    klo, khi = np.percentile(k, [2.5, 97.5], axis=0)
    slo, shi = np.percentile(sec, [2.5, 97.5], axis=0)
    return klo, khi, slo, shi


def stiffness_from_arrays(
    segments: Sequence[tuple[np.ndarray, np.ndarray, float]],
    R: float = 1.0,
    model: str = "auto",
    bins: int = DEFAULT_BINS,
) -> StiffnessResult:
    """Analyse torsion sweeps given as arrays.

    Parameters
    ----------
    segments : sequence of (dtheta, tau, dt)
        Per log: raw torsion [rad] (with its unknown encoder offset), sensor
        torque [N m] (with its offset) and sample period [s].
    R : float
        Gear ratio (recorded in the result; the torsion is already load side).
    model : str
        ``auto`` or one of :data:`MODEL_NAMES`.
    bins : int
        Torsion bins of the mid-line.

    Raises
    ------
    InputError
        When the sweep does not cover enough torsion on both branches.
    """
    if model != "auto" and model not in MODEL_NAMES:
        raise InputError(f"--model {model!r}: expected auto or one of {', '.join(MODEL_NAMES)}")
    prepared = []
    offsets = []
    n_total = sum(len(seg[0]) for seg in segments)
    bins = int(np.clip(n_total // 40, 16, bins))  # a few samples per cell and branch at least
    for i, (x, y, dt) in enumerate(segments):
        x = np.asarray(x, float)
        y = np.asarray(y, float)
        br = detect_branches(x, dt)
        lo, hi = br.span  # np.percentile(x, [0.1, 99.9])
        edges = np.linspace(lo, hi, bins + 1)
        S, _ = _cell_stats(x, y, None, br.label, edges)
        g, m, _ = _midline(_branch_curves(S, 0.0), 0.5 * (edges[1:] + edges[:-1]))
        if len(g) < 12:
            raise InputError(
                f"log {i + 1}: only {len(g)} torsion bins are covered by both loading and unloading; "
                "expected a sweep that goes up and back down over the torsion range"
            )
        t0, y0, ident = _centre(g, m)
        offsets.append({"dtheta0": t0, "tau0": y0, "identified": ident})
        prepared.append((x - t0, y, y0, br))  # y - y0 taken a block at a time in the sums
    spans = [tuple(np.percentile(p[0], [0.1, 99.9])) for p in prepared]
    lo = min(float(s[0]) for s in spans)
    hi = max(float(s[1]) for s in spans)
    edges = np.linspace(lo, hi, bins + 1)
    centres = 0.5 * (edges[1:] + edges[:-1])
    S = None
    Sc = None
    nvar = 0.0
    for (x, y, y0, br), span in zip(prepared, spans):
        s, sc = _cell_stats(x, y, br.rate, br.label, edges, settled=settled_labels(x, br, span=span), y0=y0)
        S = s if S is None else _add_stats(S, s)
        Sc = sc if Sc is None else _add_stats(Sc, sc)
        nvar = max(nvar, br.rate_noise_var)
    c, c_sd, c_ident = _rate_coefficient(Sc, nvar)
    removed = bool(c_ident and abs(c) > 3.0 * c_sd)
    curves = _branch_curves(S, c if removed else 0.0)
    g, mline, half = _midline(curves, centres)
    if len(g) < 12:
        raise InputError(f"only {len(g)} torsion bins are covered by both branches; expected a wider sweep")
    _check_spring(g, mline)

    bdb, bdb_sd = _dead_band(g, mline)
    if not (bdb > 3.0 * bdb_sd and bdb > 0.5 * (edges[1] - edges[0])):
        bdb, bdb_sd = 0.0, 0.0
    if bdb > 0:
        keep = np.abs(g) > bdb
        ug = np.sign(g[keep]) * (np.abs(g[keep]) - bdb)
        alts = tuple(with_dead_band(m, bdb, bdb_sd) for m in fit_models(ug, mline[keep]))
    else:
        alts = fit_models(g, mline)
    if model == "auto":
        chosen = select_model(alts)
        selection = "auto (BIC)"
    else:
        chosen = next(a for a in alts if a.name == model)
        selection = "requested"
    refused = []
    ts_model = next((a for a in alts if a.name == "three-segment"), None)
    if ts_model is not None:
        if bdb > 0:
            why = softening_refusal(ug, mline[keep], ts_model)
        else:
            why = softening_refusal(g, mline, ts_model)
        if why:
            refused.append(why)

    # hysteresis (torque width at dtheta = 0), lost motion (torsion width at zero torque), from the
    # branches as measured: path-dependent hysteresis (a Dahl-type branch state switched partly by
    # small reversals) correlates with the rate within cells, so c is not removed from the width
    (xd, yd, nd), (xu, yu, nu) = _branch_curves(S, 0.0)
    halfwin = max(3.0 * (edges[1] - edges[0]), 0.04 * (g.max() - g.min()))
    if bdb > 0:  # inside a dead band both branches carry no torque: measure at its edges
        widths = []
        for side in (1.0, -1.0):
            # skip the bin that straddles the edge, extrapolate to the edge
            bw = edges[1] - edges[0]
            lo_, hi_ = sorted((side * (bdb + bw), side * (bdb + bw + 2.0 * halfwin)))
            tu, tu_sd, _, _ = _local_value(xu, yu, side * bdb, 0.0, lo_, hi_)
            td, td_sd, _, _ = _local_value(xd, yd, side * bdb, 0.0, lo_, hi_)
            widths.append((tu - td, math.hypot(tu_sd, td_sd)))
        H = 0.5 * (widths[0][0] + widths[1][0])
        H_sd = 0.5 * math.hypot(widths[0][1], widths[1][1])
    else:
        tu, tu_sd, _, _ = _local_value(xu, yu, 0.0, halfwin)
        td, td_sd, _, _ = _local_value(xd, yd, 0.0, halfwin)
        H = tu - td
        H_sd = math.hypot(tu_sd, td_sd)
    # the loading branch reaches zero torque from below, the unloading one from above:
    # extrapolate each from its own side (a dead band in between carries no torque)
    tmax = float(np.max(np.abs(mline)))
    lm = []
    for xb, yb, side in ((xu, yu, -1.0), (xd, yd, 1.0)):
        lo_, hi_ = sorted((0.0, side * 0.08 * tmax))
        sel = (yb >= lo_) & (yb <= hi_) & (side * xb > bdb) & (yb != 0.0)
        a, a_sd, _, _ = _local_value(yb[sel], xb[sel], 0.0, 0.0, lo_, hi_) if sel.sum() >= 3 else (0.0, np.inf, 0, 0)
        lm.append((a, a_sd))
    L = lm[1][0] - lm[0][0]
    L_sd = math.hypot(lm[0][1], lm[1][1])
    H_measured = H
    if H < 0:  # the loading branch below the unloading one: no passive gear does that
        if H < -3.0 * H_sd:
            refused.append(
                f"a hysteresis of {H:.4g} +- {H_sd:.2g} N m (the loading branch below the unloading one) is refused: "
                "a passive gear's loop has a width >= 0; reported as 0. Likely causes: a moving joint read as a "
                "locked sweep, a lag between the torque and the encoders, or friction the branches do not follow"
            )
        H = 0.0
        L = max(L, 0.0)

    u = np.linspace(g.min(), g.max(), 201)
    klo, khi, slo, shi = _bands(chosen, u)
    curve = pd.DataFrame(
        {
            "dtheta": u,
            "tau": chosen.torque(u),
            "k_tangent": chosen.tangent(u),
            "k_tangent_lo": klo,
            "k_tangent_hi": khi,
            "k_secant": chosen.secant(u),
            "k_secant_lo": slo,
            "k_secant_hi": shi,
        }
    )
    branches = pd.concat(
        [
            pd.DataFrame({"branch": -1, "dtheta": xd, "tau": yd, "n": nd}),
            pd.DataFrame({"branch": 1, "dtheta": xu, "tau": yu, "n": nu}),
        ],
        ignore_index=True,
    )
    return StiffnessResult(
        model=chosen,
        alternatives=alts,
        selection=selection,
        R=float(R),
        offsets=offsets,
        hysteresis_torque=float(H),
        hysteresis_torque_stddev=float(H_sd),
        lost_motion=float(L),
        lost_motion_stddev=float(L_sd),
        rate_coefficient=float(c),
        rate_coefficient_stddev=float(c_sd),
        rate_removed=removed,
        dtheta_range=(float(g.min()), float(g.max())),
        midline=pd.DataFrame({"dtheta": g, "tau": mline, "half_width": half}),
        branches=branches,
        curve=curve,
        n_samples=int(S["n"].sum()),
        warnings=tuple(_warnings(chosen, g, c_ident, offsets)),
        refused=tuple(refused),
        hysteresis_measured=float(H_measured),
    )


def _warnings(m: StiffnessModel, g: np.ndarray, c_ident: bool, offsets: list) -> list[str]:
    out = []
    U = float(np.max(np.abs(g)))
    first = next((k for k in ("k", "k1", "K1") if k in m.stddev), None)
    if first is not None and m.coefficients[first] > 0 and m.stddev[first] > 0.2 * m.coefficients[first]:
        out.append(f"the data determine the stiffness only to +-{100 * m.stddev[first] / m.coefficients[first]:.0f} % "
                   f"({first} = {m.coefficients[first]:.4g} +- {m.stddev[first]:.2g} N m/rad): the torsion swept "
                   f"{2 * U:.3g} rad, too little for a curve")
    if m.name == "three-segment":
        b1, b2 = m.theta[3], m.theta[4]
        if b2 > 0.9 * U:
            out.append(f"the sweep barely passes T2 (torsion {b2:.3g} of {U:.3g} rad): K3 and T2 rest on few points")
        if b1 < 0.1 * U:
            out.append(f"T1 lies within 10 % of the centre (torsion {b1:.3g} rad): K1 rests on few points")
    if len(g) < 40:
        out.append(f"only {len(g)} mid-line points: a longer or wider sweep would give a finer curve")
    if not c_ident:
        out.append("the rate-dependent part c d(dtheta)/dt is not identifiable from this sweep (too little rate "
                   "variation away from reversals); kept at 0")
    return out


def log_gear_ratio(log) -> float | None:
    """The gear ratio a log's sidecar records (``Log.gear_ratio``, else ``[truth] R``), or None."""
    r = log.gear_ratio
    if r is None:
        r = log.table("truth").get("R")
    return float(r) if r is not None else None


def _log_gear_ratio(log, R: float | None) -> float:
    if R is not None:
        return float(R)
    r = log_gear_ratio(log)
    return r if r is not None else 1.0


def stiffness_from_logs(
    logs: Sequence,
    R: float | None = None,
    model: str = "auto",
    bins: int = DEFAULT_BINS,
    kinematic_error: bool = True,
    tau_s: str | None = None,
) -> StiffnessResult:
    """Analyse one or more logs (:class:`sysid.logs.Log`) with ``theta_m``, ``theta_l``, ``tau_s``.

    ``R`` overrides the sidecar's gear ratio; without either, R = 1. Each log gets its own
    encoder and sensor offsets. Each log's kind (:func:`sysid.log_kind.classify`) decides
    the analysis: a locked-load sweep goes straight to the branches; on a moving joint the
    kinematic error (unless ``kinematic_error`` is False) and, for a current-based torque,
    the friction are fitted jointly with the curve (:func:`sysid.moving_joint.fit_moving_joint`)
    and removed first. ``tau_s`` (``"sensor"`` or ``"current"``) overrides the sidecar's
    ``[experiment] tau_s``.

    Raises
    ------
    InputError
        A log that is neither kind, logs of different kinds or torque sources, or a sweep
        that does not cover enough torsion on both branches.
    """
    if tau_s is not None and tau_s not in ("sensor", "current"):
        raise InputError(f"--tau-s {tau_s!r}: expected sensor or current")
    segs, ratios, kinds, raw = [], [], [], []
    for log in logs:
        r = _log_gear_ratio(log, R)
        ratios.append(r)
        # the samples the logger wrote (a dropped sample's slot holds an interpolated value)
        keep = log.present
        thm_all, thl_all = log.signal("theta_m"), log.signal("theta_l")
        if bool(keep.all()):  # the log's own arrays, not copies of the whole record
            keep = slice(None)
        thm, thl = thm_all[keep], thl_all[keep]
        x = torsion(thm, thl, r)
        y = log.signal("tau_s")[keep]
        kind = classify(x, y, thm, thl, tau_s or log.tau_s_kind, R=r)
        seen = kind.ratio_seen
        if kind.kind != LOCKED and abs(seen / r - 1.0) > 0.02 and kind.load_span > 20.0 * float(np.ptp(thm / seen - thl)):
            raise InputError(
                f"{log.path.name}: the motor and load angles advance at a ratio of {seen:.4g}, not the gear ratio "
                f"R = {r:g}: the torsion theta_m/R - theta_l then grows with the joint angle; check the joint's "
                f"ratio (--gear-ratio {seen:.4g}?) or the encoders' columns"
            )
        if kind.kind == NEITHER:
            raise InputError(
                f"{log.path.name}: not a stiffness log: {kind.consequence}; expected a locked-load sweep (load held, "
                "torque up and back down) or a joint moved through its range under gravity or a load"
            )
        del thm, thl
        kinds.append(kind)
        segs.append((x, y, log.dt))
        raw.append((thm_all, keep))
    if len(set(ratios)) > 1:
        raise InputError(f"the logs have different gear ratios {sorted(set(ratios))}; give --gear-ratio or analyse them apart")
    for name, values in (("kinds", {k.kind for k in kinds}), ("torque sources (tau_s)", {k.tau_s for k in kinds})):
        if len(values) > 1:
            raise InputError(f"the logs are of different {name} ({', '.join(sorted(values))}); analyse them apart")
    current = kinds[0].tau_s == "current"
    extra = {"log_kinds": tuple(kinds), "tau_s_kind": kinds[0].tau_s}
    try:
        if kinds[0].kind == MOVING:
            mlogs = []
            for (x, y, dt), (thm_all, keep), log in zip(segs, raw, logs):
                # rates on the full clock (the slots of dropped samples interpolated), then the samples logged
                w, acc, fast = (v[keep] for v in joint_motion(thm_all, ratios[0], dt))
                thl = log.signal("theta_l")[keep]
                mlogs.append(MotionLog(x=x, y=y, theta_m=thm_all[keep], theta_l=thl, dt=dt, omega=w, alpha=acc,
                                       R=ratios[0], accel=fast))
            fit = fit_moving_joint(mlogs, current=current, kinematic=kinematic_error)
            res = stiffness_from_arrays(fit.corrected, R=ratios[0], model=model, bins=bins)
            extra.update(kinematic_error=fit.kinematic_error, friction=fit.friction, notes=fit.notes)
            warn = list(res.warnings)
            span = float(np.ptp(res.midline["dtheta"]))
            if fit.kinematic_error.peak > 0.5 * span:
                warn.append(f"the kinematic error found (peak {fit.kinematic_error.peak:.3g} rad) is as large as the "
                            f"torsion swept ({span:.3g} rad): the joint regression is not to be trusted (a resonating "
                            "drive, a torque that does not belong to this joint?)")
            if not any(np.ptp(np.sign(c[1] - o["tau0"])) > 0 for c, o in zip(fit.corrected, res.offsets)):
                warn.append("the joint torque does not change sign over the sweep: the curve's centre lies outside "
                            "the data and the thresholds T1, T2 count from a centre found by symmetry")
            extra["warnings"] = tuple(warn)
        else:
            res = stiffness_from_arrays(segs, R=ratios[0], model=model, bins=bins)
            extra["kinematic_error"] = KinematicError(
                estimated=False, reason="the load is held: the kinematic error is a constant, part of the encoder offset")
            if current:
                extra["width"] = "hysteresis and friction"
                extra["warnings"] = tuple(res.warnings) + (
                    "the joint torque comes from the motor current and the load is held: the width between the "
                    "branches holds the motor's friction as well as the gear's hysteresis",)
    except InputError as exc:
        if len(logs) == 1:
            raise InputError(f"{logs[0].path.name}: {kinds[0].kind}: {exc}") from None
        raise InputError(f"{kinds[0].kind}: {exc}") from None
    from dataclasses import replace

    return replace(res, **extra)


def stiffness_from_log(log, R: float | None = None, model: str = "auto", bins: int = DEFAULT_BINS,
                       kinematic_error: bool = True, tau_s: str | None = None) -> StiffnessResult:
    """Analyse one log; see :func:`stiffness_from_logs`."""
    return stiffness_from_logs([log], R=R, model=model, bins=bins, kinematic_error=kinematic_error, tau_s=tau_s)
