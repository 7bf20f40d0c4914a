"""Figures of the identification stage: FRF Bode plots, fit residuals, stiffness curve, fleet trends.

Every function takes result objects (:class:`~sysid.frf_data.FRFData`, a fit result or a
:class:`~sysid.model.TwoMassParams`, a stiffness result or a ``[stiffness]`` table) and
returns ``(fig, axes)``: a :class:`matplotlib.figure.Figure` built without pyplot (no
global figure manager, nothing shown, nothing saved) and its axes, so that a caller can
restyle or save it. :mod:`sysid.report` puts them on the pages of the PDF report.

Style (:data:`RC`, :data:`PAGE_SIZE`): A4 landscape, all text at least 8 pt; measured data
black solid, models blue dashed, noise levels grey dotted, distortion levels grey dash-dot
(the paper's Figs. 3-4). Frequencies in Hz on a log axis, magnitudes in dB, phases in degrees.
"""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.figure import Figure
from scipy import stats

from .decimate import envelope
from .frf_data import FRFData
from .model import TwoMassParams, antiresonance_hz, resonance_hz
from .stiffness_models import cubic_torque, three_segment_tangent, three_segment_torque

__all__ = [
    "PAGE_SIZE",
    "RC",
    "OUTPUT_LABELS",
    "new_figure",
    "model_params",
    "model_response",
    "bode_frf",
    "residual_band",
    "normalized_residuals",
    "fit_residuals",
    "stiffness_curve",
    "envelope",
    "log_overview",
    "fleet_joint_type",
]

#: Page size of report figures [in]: A4 landscape.
PAGE_SIZE = (11.69, 8.27)

#: Matplotlib settings of every figure here: fonts >= 8 pt, TrueType fonts in PDF (text
#: extractable, no Type 3), no timestamps or random ids anywhere.
RC = {
    "font.size": 9.0,
    "axes.titlesize": 10.0,
    "axes.labelsize": 9.0,
    "xtick.labelsize": 8.0,
    "ytick.labelsize": 8.0,
    "legend.fontsize": 8.0,
    "figure.titlesize": 13.0,
    "pdf.fonttype": 42,
    "axes.grid": True,
    "grid.alpha": 0.35,
    "grid.linewidth": 0.5,
    "lines.linewidth": 1.1,
    "axes.formatter.useoffset": False,
}

#: Display names and units of the FRFs from T_M: (title, unit of the magnitude).
OUTPUT_LABELS = {
    "theta_m": ("T_M -> theta_M (motor angle)", "rad/(N m)"),
    "theta_l": ("T_M -> theta_L (load angle)", "rad/(N m)"),
    "tau_s": ("T_M -> T_S (joint torque)", "(N m)/(N m)"),
}

_MEASURED = {"color": "black", "linestyle": "-", "linewidth": 1.0}
_MODEL = {"color": "tab:blue", "linestyle": "--", "linewidth": 1.4}
_NOISE = {"color": "0.45", "linestyle": ":", "linewidth": 1.0}
_DIST = {"color": "0.6", "linestyle": "-.", "linewidth": 1.0}


def new_figure(figsize=PAGE_SIZE, title: str | None = None) -> Figure:
    """A pyplot-free Figure with constrained layout and the report style; optional suptitle."""
    with mpl.rc_context(RC):
        fig = Figure(figsize=figsize, layout="constrained")
        if title:
            fig.suptitle(title, fontweight="bold")
    return fig


def model_params(source) -> TwoMassParams | None:
    """The two-mass parameters carried by ``source``.

    ``source`` is a :class:`TwoMassParams`, a fit result (attribute ``params``), a
    :class:`~sysid.params.ParamFile` with a complete ``[parameters]`` table, or None.
    Returns None when there is no complete model.
    """
    if source is None:
        return None
    if isinstance(source, TwoMassParams):
        return source
    p = getattr(source, "params", None)
    if isinstance(p, TwoMassParams):
        return p
    if hasattr(source, "has_model") and hasattr(source, "two_mass"):
        return source.two_mass() if source.has_model() else None
    raise TypeError(f"model_params: cannot take a model from {type(source).__name__}")


def model_response(source):
    """``(params, response)`` of the model carried by ``source``, or ``(None, None)``.

    ``response(f_hz, outputs)`` is the model as fitted: with the actuator lag and the exact
    sampled-data (ZOH) response when the fit used them, taken from a fit result (``lag``,
    ``fs``, ``k_ground``) or from a parameter file's ``[fit]`` table (``actuator_lag``, ``fs``,
    ``motor_ground_stiffness``); a bare
    :class:`TwoMassParams` gives the continuous model with its delay.
    """
    from .twomass import fitted_frf

    p = model_params(source)
    if p is None:
        return None, None
    lag, fs, kg = 0.0, None, 0.0
    if hasattr(source, "lag") and hasattr(source, "fs"):
        lag, fs, kg = float(source.lag or 0.0), source.fs, float(getattr(source, "k_ground", 0.0) or 0.0)
    elif isinstance(getattr(source, "tables", None), dict) and isinstance(source.tables.get("fit"), dict):
        table = source.tables["fit"]
        lag = float(table.get("actuator_lag", 0.0))
        kg = float(table.get("motor_ground_stiffness", 0.0))
        fs = table.get("fs") if table.get("model") == "sampled-zoh" else None
    return p, (lambda f, outputs: fitted_frf(p, f, outputs, lag=lag, fs=fs, k_ground=kg))


def _db(x: np.ndarray) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def _phase_deg(G: np.ndarray) -> np.ndarray:
    """Unwrapped phase [deg], on the branch of its first value in (-180, 180]."""
    return np.degrees(np.unwrap(np.angle(G)))


def _dense_grid(f: np.ndarray, n: int = 600) -> np.ndarray:
    lo, hi = float(np.min(f)), float(np.max(f))
    return np.geomspace(lo, hi, n) if hi > lo else np.array([lo])


def bode_frf(
    frf: FRFData,
    model=None,
    *,
    outputs: Sequence[str] | None = None,
    figsize=PAGE_SIZE,
    title: str | None = "Measured frequency responses and fitted two-mass model",
):
    """Bode plots of measured FRFs with their noise and distortion levels and a model.

    In the style of the paper's Figs. 3-4: frequency [Hz] on a log axis, magnitude [dB] and
    phase [deg]; measured black solid, model blue dashed (evaluated on a dense grid, input
    delay included), noise standard deviation grey dotted and distortion standard deviation
    grey dash-dot (as magnitudes in dB of the same unit). Resonance and anti-resonance of the
    model are marked. With a model, the measured phase is drawn on the model's 360-degree branch
    (model phase plus the principal angle of G / G_model), so noisy lines do not throw the
    unwrapped phase off by turns; without one it is unwrapped along the lines.

    Parameters
    ----------
    frf : FRFData
        Measured FRFs from ``T_M``.
    model : TwoMassParams, fit result or ParamFile, optional
        The model to overlay (see :func:`model_params`).
    outputs : sequence of str, optional
        Which FRFs to draw (default all of ``frf.outputs``), one column each.
    figsize : (float, float)
        Figure size [in].
    title : str or None
        Figure title.

    Returns
    -------
    fig : Figure
    axes : ndarray of Axes, shape (2, n_outputs)
        Row 0 magnitude, row 1 phase.
    """
    outputs = tuple(outputs or frf.outputs)
    p, response = model_response(model)
    f = np.asarray(frf.f, dtype=float)
    fd = _dense_grid(f)
    Gm = response(fd, outputs) if p is not None else None
    fig = new_figure(figsize, title)
    with mpl.rc_context(RC):
        axes = np.atleast_2d(fig.subplots(2, len(outputs), sharex="col", squeeze=False))
        for j, out in enumerate(outputs):
            col = frf.column(out)
            label, unit = OUTPUT_LABELS.get(out, (f"T_M -> {out}", "-"))
            G = np.asarray(frf.G[:, col])
            am, ap = axes[0, j], axes[1, j]
            am.semilogx(f, _db(G), label="measured", **_MEASURED)
            if frf.noise_var is not None:
                am.semilogx(f, _db(np.sqrt(np.asarray(frf.noise_var)[:, col])), label="noise level (std)", **_NOISE)
            else:
                am.plot([], [], label="noise level: not in the input", **_NOISE)
            if frf.dist_var is not None:
                am.semilogx(
                    f, _db(np.sqrt(np.asarray(frf.dist_var)[:, col])), label="distortion level (std)", **_DIST
                )
            else:
                am.plot([], [], label="distortion level: not in the input (needs several realizations)", **_DIST)
            if Gm is None:
                ap.semilogx(f, _phase_deg(G), label="measured", **_MEASURED)
            else:
                gm = Gm[:, j]
                phm = _phase_deg(gm)
                # measured phase on the model's branch: model phase at the line plus the principal
                # angle of G / G_model (no unwrapping through noise-dominated lines)
                gl = response(f, (out,))[:, 0]
                base = np.degrees(np.angle(gl))
                base = base + 360.0 * np.round((np.interp(f, fd, phm) - base) / 360.0)
                ap.semilogx(f, base + np.degrees(np.angle(G / gl)), label="measured", **_MEASURED)
                am.semilogx(fd, _db(gm), label="two-mass model", **_MODEL)
                ap.semilogx(fd, phm, label="two-mass model", **_MODEL)
                for fx, name, ls in ((antiresonance_hz(p), "model anti-resonance", ":"), (resonance_hz(p), "model resonance", "-")):
                    if f[0] <= fx <= f[-1]:
                        am.axvline(fx, color="tab:red", linewidth=0.7, alpha=0.6, linestyle=ls, label=f"{name} {fx:.4g} Hz")
            am.set_title(label)
            am.set_ylabel(f"magnitude [dB re 1 {unit}]")
            am.set_xlabel("frequency [Hz]")
            ap.set_ylabel("phase [deg]")
            ap.set_xlabel("frequency [Hz]")
            am.legend(loc="lower left")
            ap.legend(loc="lower left")
    return fig, axes


def residual_band(dof: int | None, ny: int = 1, level: float = 0.95) -> tuple[float, float]:
    """Central ``level`` interval of a normalized residual ``q = e^H C^-1 e`` over ``ny`` outputs.

    For an exact covariance ``2 q ~ chi2(2 ny)``; for a sample covariance with ``dof``
    degrees of freedom ``q (dof - ny + 1) / (dof ny) ~ F(2 ny, 2 (dof - ny + 1))``
    (complex Hotelling T^2). Returns ``(low, high)``; the mean of ``q`` is about ``ny``.
    """
    lo_p, hi_p = (1 - level) / 2, (1 + level) / 2
    if dof is None:
        return float(stats.chi2.ppf(lo_p, 2 * ny) / 2), float(stats.chi2.ppf(hi_p, 2 * ny) / 2)
    n, p = float(dof), float(ny)
    c = n * p / (n - p + 1)
    d1, d2 = 2 * p, 2 * (n - p + 1)
    return float(c * stats.f.ppf(lo_p, d1, d2)), float(c * stats.f.ppf(hi_p, d1, d2))


def normalized_residuals(frf: FRFData, model) -> np.ndarray:
    """Per-output normalized residuals ``|G - G_model|^2 / var(G)`` at the lines, shape (nf, ny).

    ``var(G)`` is the diagonal of ``frf.cov``; for an adequate model each value follows the
    distribution of :func:`residual_band` with ``ny = 1``.
    """
    p, response = model_response(model)
    if p is None:
        raise ValueError("normalized_residuals: a complete two-mass model is needed")
    G = np.asarray(frf.G)
    Gm = response(np.asarray(frf.f, dtype=float), frf.outputs)
    var = np.real(np.diagonal(np.asarray(frf.cov), axis1=1, axis2=2))
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.abs(G - Gm) ** 2 / var


def fit_residuals(
    frf: FRFData,
    model,
    *,
    residual_check=None,
    figsize=PAGE_SIZE,
    title: str | None = "Fit residuals normalized by the measured noise",
):
    """Normalized fit residuals per output with their 95 % band.

    One panel per output shows ``|G - G_model|^2 / var(G)`` [-] against frequency [Hz] (log-log)
    with the 2.5 / 97.5 % quantiles expected for an adequate model (:func:`residual_band`,
    using ``frf.dof``). When ``residual_check`` (the fit's per-line test over all outputs
    jointly, attributes ``f``, ``q``, ``flagged_hz``) is given, a last panel shows it with its
    band and the flagged lines.

    Returns
    -------
    fig : Figure
    axes : ndarray of Axes, shape (n_panels,)
    """
    r = normalized_residuals(frf, model)
    f = np.asarray(frf.f, dtype=float)
    ny = len(frf.outputs)
    panels = ny + (1 if residual_check is not None else 0)
    fig = new_figure(figsize, title)
    with mpl.rc_context(RC):
        axes = np.atleast_1d(fig.subplots(panels, 1, sharex=True, squeeze=False)[:, 0])
        lo, hi = residual_band(frf.dof, 1)
        for j, out in enumerate(frf.outputs):
            ax = axes[j]
            label = OUTPUT_LABELS.get(out, (out, ""))[0]
            rj = r[:, j]
            outside = float(np.mean((rj < lo) | (rj > hi))) * 100 if len(rj) else 0.0
            ax.loglog(f, rj, ".", color="black", markersize=3, label=f"normalized residual ({outside:.1f} % outside band)")
            ax.axhline(1.0, color="tab:blue", linestyle="--", linewidth=1.0, label="expected mean (1)")
            ax.fill_between(f, lo, hi, color="0.85", label="95 % band of an adequate model", zorder=0)
            ax.set_ylabel("|e|^2 / var [-]")
            ax.set_title(label)
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0))
            ax.set_xlabel("frequency [Hz]")
        if residual_check is not None:
            ax = axes[-1]
            fq, q = np.asarray(residual_check.f, dtype=float), np.asarray(residual_check.q, dtype=float)
            qlo, qhi = residual_band(frf.dof, ny)
            ax.loglog(fq, q, ".", color="black", markersize=3, label="joint residual e^H C^-1 e")
            ax.fill_between(fq, qlo, qhi, color="0.85", label="95 % band", zorder=0)
            flagged = np.asarray(getattr(residual_check, "flagged_hz", ()), dtype=float)
            if flagged.size:
                qf = np.interp(flagged, fq, q)
                ax.loglog(flagged, qf, "o", markerfacecolor="none", color="tab:red", label="flagged lines")
            ax.set_ylabel("q [-]")
            ax.set_title("All outputs jointly (per-line test for unmodelled dynamics)")
            ax.set_xlabel("frequency [Hz]")
            ax.legend(loc="upper left", bbox_to_anchor=(1.005, 1.0))
    return fig, axes


# --------------------------------------------------------------------------- stiffness
def _table_models(table: Mapping) -> dict:
    """Torque and tangent functions of the models named in a ``[stiffness]`` table (from coefficients)."""
    def make(name, c):
        if name == "linear" and "k" in c:
            k = float(c["k"])
            return (lambda u: k * u), (lambda u: np.full_like(u, k))
        if name == "cubic" and {"k1", "k3"} <= set(c):
            k1, k3 = float(c["k1"]), float(c["k3"])
            return (lambda u: cubic_torque(u, k1, k3)), (lambda u: k1 + 3 * k3 * u**2)
        if name == "three-segment" and {"K1", "K2", "K3", "T1", "T2"} <= set(c):
            a = [float(c[n]) for n in ("K1", "K2", "K3", "T1", "T2")]
            return (lambda u: three_segment_torque(u, *a)), (lambda u: three_segment_tangent(u, *a))
        return None

    out = {}
    entries = list(table.get("alternatives") or [])
    if not any(e.get("model") == table.get("model") for e in entries):
        entries.insert(0, {"model": table.get("model"), "coefficients": table.get("coefficients", {})})
    for e in entries:
        fns = make(e.get("model"), e.get("coefficients") or {})
        if fns is not None:
            out[e["model"]] = fns
    return out


def stiffness_curve(
    stiffness,
    *,
    K_fit: tuple[float, float] | None = None,
    figsize=PAGE_SIZE,
    title: str | None = "Torsion-angle-dependent stiffness K(dtheta)",
):
    """Joint torque against torsion angle and the stiffness K(dtheta).

    Left panel: T_S [N m] against the centred torsion dtheta [mrad]: loading and unloading
    branches, the mid-line curve and every fitted model (the chosen one thicker). Right panel:
    tangent stiffness dT/d(dtheta) and secant stiffness T/dtheta [N m/rad] of the chosen model
    with their 95 % bands, and the tangent stiffness of the alternative models.

    Parameters
    ----------
    stiffness : StiffnessResult or mapping
        A result of :func:`sysid.stiffness_analysis.stiffness_from_log`, or the ``[stiffness]`` table of a
        parameter file; a table carries no branches, mid-line or bands, so the page then shows its
        lookup table and the models rebuilt from their coefficients, and says so.
    K_fit : (float, float), optional
        Small-signal stiffness of the grey-box fit and its standard deviation [N m/rad], drawn
        on the stiffness panel with its 95 % band for comparison.

    When a moving joint's kinematic error was estimated, a third panel below shows it over
    one motor turn and over the load angle [urad], each order's amplitude in the legend.

    Returns
    -------
    fig : Figure
    axes : ndarray of Axes, shape (2,), or (3,) with the kinematic-error panel
    """
    fig = new_figure(figsize, title)
    mrad = 1e3
    palette = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown")
    ke = stiffness.get("kinematic_error") if isinstance(stiffness, Mapping) else (
        stiffness.kinematic_error.to_dict() if getattr(stiffness, "kinematic_error", None) is not None else None)
    has_ke = isinstance(ke, Mapping) and bool(ke.get("terms"))
    with mpl.rc_context(RC):
        if has_ke:
            gs = fig.add_gridspec(2, 2, height_ratios=(3, 2))
            at, ak = fig.add_subplot(gs[0, 0]), fig.add_subplot(gs[0, 1])
            ae = fig.add_subplot(gs[1, :])
        else:
            at, ak = np.atleast_1d(fig.subplots(1, 2, squeeze=False)[0])
        if isinstance(stiffness, Mapping):
            table = stiffness.get("table") or {}
            chosen = stiffness.get("model")
            d = np.asarray(table.get("dtheta", []), dtype=float)
            if d.size:
                at.plot(d * mrad, np.asarray(table["tau"], float), "o", color="black", markersize=2.5,
                        label=f"lookup table of the file ({chosen})")
                ak.plot(d * mrad, np.asarray(table["k"], float), "o", color="black", markersize=2.5,
                        label="tangent stiffness, lookup table")
                u = np.linspace(float(d.min()), float(d.max()), 400)
                for (name, (tau_fn, k_fn)), color in zip(_table_models(stiffness).items(), palette):
                    lw, lab = (1.8, f"{name} model (chosen)") if name == chosen else (1.0, f"{name} model")
                    at.plot(u * mrad, tau_fn(u), "--", color=color, linewidth=lw, label=lab)
                    ak.plot(u * mrad, k_fn(u), "--", color=color, linewidth=lw, label=lab)
            fig.suptitle(f"{title or 'Stiffness'}\n(from a parameter file: branches, mid-line and confidence bands "
                         "are not stored there)", fontweight="bold")
        else:
            br = stiffness.branches
            for code, name, color in ((1, "loading branch", "tab:red"), (-1, "unloading branch", "tab:cyan")):
                b = br[br["branch"] == code]
                if len(b):
                    at.plot(b["dtheta"].to_numpy() * mrad, b["tau"].to_numpy(), ".", color=color, markersize=3, label=name)
            ml = stiffness.midline
            at.plot(ml["dtheta"].to_numpy() * mrad, ml["tau"].to_numpy(), color="black", label="mid-line curve")
            c = stiffness.curve
            u = c["dtheta"].to_numpy()
            chosen = stiffness.model.name
            models = [stiffness.model] + [m for m in stiffness.alternatives if m.name != chosen]
            for m, color in zip(models, palette):
                lw, lab = (1.8, f"{m.name} model (chosen, BIC {m.bic:.1f})") if m.name == chosen else (1.0, f"{m.name} model (BIC {m.bic:.1f})")
                at.plot(u * mrad, m.torque(u), "--", color=color, linewidth=lw, label=lab)
                if m.name != chosen:
                    ak.plot(u * mrad, m.tangent(u), "--", color=color, linewidth=1.0, label=f"{m.name} model tangent")
            ak.plot(u * mrad, c["k_tangent"], color="black", label=f"tangent stiffness ({chosen})")
            ak.fill_between(u * mrad, c["k_tangent_lo"], c["k_tangent_hi"], color="black", alpha=0.15,
                            label="tangent 95 % band")
            ak.plot(u * mrad, c["k_secant"], color="0.45", linestyle="-.", label=f"secant stiffness ({chosen})")
            ak.fill_between(u * mrad, c["k_secant_lo"], c["k_secant_hi"], color="0.45", alpha=0.12,
                            label="secant 95 % band")
        if K_fit is not None:
            k, sd = (float(x) for x in K_fit)
            ak.axhline(k, color="tab:red", linewidth=1.0, label=f"small-signal K of the FRF fit {k:.4g} N m/rad")
            if sd > 0:
                ak.axhspan(k - 1.96 * sd, k + 1.96 * sd, color="tab:red", alpha=0.12, label="FRF fit 95 % interval")
        at.set_xlabel("torsion angle dtheta (offset removed) [mrad]")
        at.set_ylabel("joint torque T_S [N m]")
        at.set_title("Joint torque against torsion angle")
        ak.set_xlabel("torsion angle dtheta (offset removed) [mrad]")
        ak.set_ylabel("stiffness [N m/rad]")
        ak.set_title("Tangent and secant stiffness")
        for ax in (at, ak):
            if ax.get_legend_handles_labels()[0]:
                ax.legend(loc="best")
            else:
                ax.text(0.5, 0.5, "no curve data in the input", transform=ax.transAxes, ha="center", va="center")
        if has_ke:
            _kinematic_error_panel(ae, ke)
            return fig, np.array([at, ak, ae])
    return fig, np.array([at, ak])


def _kinematic_error_panel(ax, ke: Mapping) -> None:
    """The kinematic error's motor-side part over one motor turn and its load-side part over the
    load angle (as a fraction of one output turn), in urad."""
    phase = np.linspace(0.0, 2 * np.pi, 721)
    urad = 1e6
    for side, label, color in (("motor", "motor-side part over one motor turn", "tab:blue"),
                               ("load", "load-side part over one output turn", "tab:green")):
        terms = [t for t in ke.get("terms", []) if t.get("side") == side]
        if not terms:
            continue
        e = sum(float(t["sin"]) * np.sin(float(t["order"]) * phase) + float(t["cos"]) * np.cos(float(t["order"]) * phase)
                for t in terms)
        orders = ", ".join(f"{float(t['order']):g}/turn {float(t['amplitude']) * urad:.3g}" for t in terms)
        ax.plot(phase / (2 * np.pi), e * urad, color=color, label=f"{label} (amplitudes [urad]: {orders})")
    ax.set_xlabel("angle [turns of that side's shaft]")
    ax.set_ylabel("kinematic error [urad]")
    ax.set_title(f"Kinematic error removed from the torsion: peak {float(ke.get('peak', 0.0)) * urad:.3g} urad, "
                 f"rms {float(ke.get('rms', 0.0)) * urad:.3g} urad over the log")
    ax.legend(loc="best")


# --------------------------------------------------------------------------- logs

def log_overview(
    logs: Sequence,
    *,
    figsize=PAGE_SIZE,
    title: str | None = "Logs analysed: signals against time",
):
    """Signals of up to a few logs against time: torques [N m] left, angles [rad] right, one row per log.

    Torques: ``tau_m``, ``tau_s``, ``tau_ref``, ``d_l``, ``r`` where present; angles: ``theta_m / R``
    (load side, with the log's gear ratio) and ``theta_l``. Long logs are drawn as their min/max
    envelope (:func:`envelope`).

    Parameters
    ----------
    logs : sequence of :class:`sysid.logs.Log`

    Returns
    -------
    fig : Figure
    axes : ndarray of Axes, shape (n_logs, 2)
    """
    fig = new_figure(figsize, title)
    torque_sig = ("tau_m", "tau_s", "tau_ref", "d_l", "r")
    with mpl.rc_context(RC):
        axes = fig.subplots(max(len(logs), 1), 2, squeeze=False)
        for i, log in enumerate(logs):
            data = log.data
            t = data["t"].to_numpy()
            at, aa = axes[i]
            for name in torque_sig:
                if name in data.columns:
                    at.plot(*envelope(t, data[name].to_numpy()), linewidth=0.7, label=name)
            R = log.gear_ratio or 1.0
            if "theta_m" in data.columns:
                aa.plot(*envelope(t, data["theta_m"].to_numpy() / R), linewidth=0.7,
                        label="theta_m / R" if R != 1 else "theta_m")
            if "theta_l" in data.columns:
                aa.plot(*envelope(t, data["theta_l"].to_numpy()), linewidth=0.7, label="theta_l")
            name = Path(log.path).name
            at.set_title(f"{name}: torques")
            aa.set_title(f"{name}: angles" + (f" (R = {R:g})" if R != 1 else ""))
            at.set_ylabel("torque [N m]")
            aa.set_ylabel("angle [rad]")
            for ax in (at, aa):
                ax.set_xlabel("time [s]")
                if not ax.get_legend_handles_labels()[0]:
                    ax.plot([], [], label="no such signals in the log")
                ax.legend(loc="upper right")
    return fig, axes


# --------------------------------------------------------------------------- fleet
#: Display names and units of the fleet's parameters.
FLEET_LABELS = {
    "K": ("K", "N m/rad"),
    "D_M": ("D_M", "N m s/rad"),
    "D_L": ("D_L", "N m s/rad"),
    "coulomb_m": ("Coulomb F_c,M", "N m"),
    "coulomb_l": ("Coulomb F_c,L", "N m"),
}

_Z95 = 1.959963984540054


def fleet_joint_type(analysis, joint: str, parameters: Sequence[str] | None = None, figsize=PAGE_SIZE):
    """One joint type of a fleet: each parameter over the dates, and the fleet's distribution.

    Left column: every joint's values against the date with 95 % intervals (grey; flagged joints
    red and labelled), the fleet's trend (blue: centre plus drift) and its outlier band (dashed).
    Right column: the joints' levels at the reference date as a histogram, the band and the
    flagged joints marked.

    Parameters
    ----------
    analysis : sysid.fleet.FleetAnalysis
    joint : str
        The joint type.
    parameters : sequence of str, optional
        Default: the analysis's parameters.

    Returns
    -------
    (Figure, ndarray of Axes (n_parameters, 2))
    """
    params = [p for p in (parameters or analysis.parameters) if analysis.drift(joint, p) is not None]
    rows = analysis.rows[analysis.rows["joint"] == joint]
    fig = new_figure(figsize, title=f"Fleet: joint {joint} ({rows['robot'].nunique()} joints, {len(rows)} logs)")
    with mpl.rc_context(RC):
        axes = np.atleast_2d(fig.subplots(max(len(params), 1), 2, squeeze=False, width_ratios=(2.2, 1.0)))
        ref = analysis.reference_year
        for ax_t, ax_d, p in zip(axes[:, 0], axes[:, 1], params):
            name, unit = FLEET_LABELS.get(p, (p, ""))
            checks = {c.robot: c for c in analysis.checks if c.joint == joint and c.parameter == p}
            flagged = {r for r, c in checks.items() if c.flagged}
            d = analysis.drift(joint, p)
            for robot, g in rows.groupby("robot", sort=True):
                g = g.sort_values("year")
                y, sd = g[p].to_numpy(dtype=float), g[f"{p}_sd"].to_numpy(dtype=float)
                t = g["year"].to_numpy(dtype=float)
                style = ({"color": "tab:red", "zorder": 3} if robot in flagged else {"color": "0.55", "zorder": 2})
                ax_t.errorbar(t, y, yerr=_Z95 * sd, marker="o", markersize=3, capsize=2, linewidth=0.8, **style)
                if robot in flagged and len(t):
                    ax_t.annotate(str(robot), (t[-1], y[-1]), xytext=(4, 0), textcoords="offset points",
                                  color="tab:red", fontsize=8, va="center")
            c0 = next(iter(checks.values()), None)
            years = rows["year"].to_numpy(dtype=float)
            if c0 is not None and np.isfinite(years).any():
                tt = np.array([np.nanmin(years), np.nanmax(years)])
                slope = d.slope if np.isfinite(d.slope) else 0.0
                centre = c0.centre + slope * (tt - ref)
                ax_t.plot(tt, centre, color="tab:blue", linewidth=1.4,
                          label=f"fleet trend {100 * d.relative:+.2f} +- {100 * d.relative_sd:.2f} %/year"
                          if np.isfinite(d.relative) else "fleet centre")
                if np.isfinite(c0.band) and np.isfinite(c0.spread):
                    for sign in (-1, 1):
                        ax_t.plot(tt, centre + sign * c0.band * c0.spread, color="tab:blue", linestyle="--", linewidth=0.9)
                ax_t.legend(loc="best")
            ax_t.set_ylabel(f"{name} [{unit}]" if unit else name)
            levels = np.array([c.level for c in checks.values()])
            if len(levels):
                ax_d.hist(levels, bins=min(max(len(levels) // 2, 5), 30), color="0.6", edgecolor="0.3")
                for c in checks.values():
                    if c.flagged:
                        ax_d.axvline(c.level, color="tab:red", linewidth=1.2)
                        ax_d.annotate(c.robot, (c.level, 0.9), xycoords=("data", "axes fraction"), color="tab:red",
                                      fontsize=8, rotation=90, va="top", ha="right")
                if c0 is not None and np.isfinite(c0.band) and np.isfinite(c0.spread):
                    for sign in (-1, 1):
                        ax_d.axvline(c0.centre + sign * c0.band * c0.spread, color="tab:blue", linestyle="--", linewidth=0.9)
            ax_d.set_xlabel(f"level at the first date [{unit}]" if unit else "level at the first date")
            ax_d.set_ylabel("joints")
        if len(params):
            axes[-1, 0].set_xlabel("date [year]")
    return fig, axes
