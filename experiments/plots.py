"""Figures and report pages of the evaluation stage (the paper's Figs. 10-12 and 14).

* :func:`kn_figure`: for one K_n / K ratio, (a) T_S_ref -> T_S and (b) d_L -> T_S of Conv1,
  Conv2 (at that ratio) and Prop as magnitude [dB] and phase [deg] against frequency [Hz],
  and (c) their joint torque [N m] against time [s] under the 1 Hz load disturbance
  (Figs. 10-12);
* :func:`time_figure`: joint-torque time responses of chosen variants, e.g. K_n = 5 K with the
  motor-side DOB on Conv1 and Prop as in the paper's experiment (Fig. 14);
* :func:`twin_figure`: logged against predicted joint torque (how well the digital twin matches
  the bench);
* :func:`variant_rows`, :func:`replay_rows`: the tables of the report;
* :func:`evaluation_pages`: all of the above as :class:`sysid.report.Page` objects for
  :func:`sysid.report.write_report` (``sysid`` itself never imports ``experiments``).

Inputs are the analysis results of :mod:`experiments.analysis` (:class:`LoopAnalysis`: ``f_hz``,
``ts_ref``, ``ts_dl``, ``method``, ``motor_dob``, ``kn_ratio``, margins) and the time responses
of :mod:`experiments.closedloop` (:class:`Response`: ``t``, ``tau_s``, ``diverged``), keyed by
:func:`variant_key`. Figures are built without pyplot and returned with their axes.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import matplotlib as mpl
import numpy as np

from sysid.plots import PAGE_SIZE, RC, envelope as _envelope, new_figure
from sysid.report import Page, TextBlock, text_pages

__all__ = [
    "METHOD_LABELS",
    "variant_key",
    "variant_label",
    "kn_figure",
    "time_figure",
    "twin_figure",
    "variant_rows",
    "replay_rows",
    "evaluation_pages",
    "pages_from_evaluation",
]

#: Legend names of the paper (Figs. 10-12) with the project's method names.
METHOD_LABELS = {
    "conv1": "w/o DOB (Conv1)",
    "conv2": "w/ ConvFlt DOB (Conv2)",
    "prop": "w/ PropFlt DOB (Prop)",
}

_STYLE = {
    "conv1": {"color": "tab:green", "linestyle": "-"},
    "conv2": {"color": "tab:red", "linestyle": "--"},
    "prop": {"color": "tab:blue", "linestyle": "-."},
}


def _ratio(x) -> float | None:
    return None if x is None else round(float(x), 9)


def variant_key(variant) -> tuple:
    """``(method, motor_dob, kn_ratio)`` of a variant (``kn_ratio`` None where K_n is not used)."""
    kn = variant.kn_ratio if variant.method == "conv2" else None
    return (variant.method, bool(variant.motor_dob), _ratio(kn))


def variant_label(variant) -> str:
    """Legend text: the paper's name, ``+ motor DOB`` and ``K_n = r K`` where they apply."""
    method, dob, kn = variant_key(variant)
    text = METHOD_LABELS.get(method, method)
    if dob:
        text += " + motor-side DOB"
    if kn is not None:
        text += f", K_n = {kn:g} K"
    return text


def _pick(variants: Sequence, kn_ratio: float, motor_dob: bool | Mapping = False) -> list:
    """Conv1, Conv2 at ``kn_ratio`` and Prop; ``motor_dob`` a bool or a per-method mapping."""
    want = _ratio(kn_ratio)
    out = []
    for method in ("conv1", "conv2", "prop"):
        dob = motor_dob.get(method, False) if isinstance(motor_dob, Mapping) else bool(motor_dob)
        dob = dob and method != "conv2"
        for v in variants:
            m, d, k = variant_key(v)
            if m == method and d == dob and (k == want or method != "conv2"):
                out.append(v)
                break
    return out


def _db(x) -> np.ndarray:
    with np.errstate(divide="ignore"):
        return 20.0 * np.log10(np.abs(x))


def _response_for(responses: Mapping | None, v):
    if not responses:
        return None
    return responses.get(variant_key(v))


def _bounded_ylim(ax, bounded: Sequence[np.ndarray], growing: bool, margin: float = 1.0) -> None:
    """Keep the y range on the bounded signals when another one grows without bound.

    ``margin`` pads the range by that fraction of its span on each side; a diverging curve
    then leaves the axes instead of flattening the others to a line.
    """
    vals = [v[np.isfinite(v)] for v in bounded]
    vals = [v for v in vals if v.size]
    if not growing or not vals:
        return
    lo = min(float(v.min()) for v in vals)
    hi = max(float(v.max()) for v in vals)
    span = hi - lo if hi > lo else max(abs(hi), 1e-12)
    ax.set_ylim(lo - margin * span, hi + margin * span)


def _time_panel(ax, items, disturbance_hz: float | None) -> None:
    bounded, growing = [], False
    for label, resp, style in items:
        t, y = _envelope(np.asarray(resp.t, float), np.asarray(resp.tau_s, float))
        if getattr(resp, "diverged", False):
            finite = np.flatnonzero(np.isfinite(y))
            t_end = t[finite[-1]] if finite.size else t[0]
            label = f"{label}: UNSTABLE (diverged at {t_end:.3g} s)"
            ax.axvline(t_end, color=style.get("color", "0.3"), linestyle=":", linewidth=0.9)
            growing = True
        else:
            bounded.append(y)
        ax.plot(t, y, label=label, **style)
    _bounded_ylim(ax, bounded, growing)
    what = f"{disturbance_hz:g} Hz sinusoidal load disturbance" if disturbance_hz else "the load disturbance"
    ax.set_title(f"(c) Time response of the joint torque T_S to {what}")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("joint torque T_S [N m]")


def kn_figure(
    variants: Sequence,
    kn_ratio: float,
    responses: Mapping | None = None,
    *,
    motor_dob: bool | Mapping = False,
    disturbance_hz: float | None = 1.0,
    figsize=PAGE_SIZE,
    title: str | None = None,
):
    """The paper's Figs. 10-12 for one K_n / K ratio.

    Parameters
    ----------
    variants : sequence of LoopAnalysis
        Analysed variants (:func:`experiments.analysis.sweep`); Conv1, Conv2 at ``kn_ratio`` and
        Prop are drawn.
    kn_ratio : float
        K_n / K of Conv2 on this page.
    responses : mapping, optional
        :func:`variant_key` -> time response (``t`` [s], ``tau_s`` [N m], ``diverged``) for panel (c);
        without it panel (c) says that the input holds no time responses.
    motor_dob : bool or mapping
        Draw the variants with the motor-side DOB (per method when a mapping).
    disturbance_hz : float or None
        Frequency of the load disturbance [Hz], marked on panel (b).

    Returns
    -------
    fig : Figure
    axes : dict with keys ``a_mag``, ``a_phase``, ``b_mag``, ``b_phase``, ``c``
    """
    chosen = _pick(variants, kn_ratio, motor_dob)
    title = title or f"Joint-torque control with K_n = {kn_ratio:g} K (paper Figs. 10-12)"
    fig = new_figure(figsize, title)
    with mpl.rc_context(RC):
        gs = fig.add_gridspec(3, 2, height_ratios=(1.0, 0.7, 1.0))
        ax = {
            "a_mag": fig.add_subplot(gs[0, 0]),
            "b_mag": fig.add_subplot(gs[0, 1]),
        }
        ax["a_phase"] = fig.add_subplot(gs[1, 0], sharex=ax["a_mag"])
        ax["b_phase"] = fig.add_subplot(gs[1, 1], sharex=ax["b_mag"])
        ax["c"] = fig.add_subplot(gs[2, :])
        for v in chosen:
            style = {**_STYLE.get(v.method, {}), "linewidth": 1.2}
            lab = variant_label(v)
            f = np.asarray(v.f_hz, float)
            for key, H in (("a", v.ts_ref), ("b", v.ts_dl)):
                ax[f"{key}_mag"].semilogx(f, _db(H), label=lab, **style)
                ax[f"{key}_phase"].semilogx(f, np.degrees(np.unwrap(np.angle(H))), label=lab, **style)
        if disturbance_hz:
            ax["b_mag"].axvline(disturbance_hz, color="0.5", linewidth=0.8, linestyle=":",
                                label=f"disturbance {disturbance_hz:g} Hz")
        ax["a_mag"].axhline(-3.01, color="0.6", linewidth=0.7, linestyle=":", label="-3 dB (bandwidth)")
        ax["a_mag"].set_title("(a) Reference T_S_ref -> joint torque T_S")
        ax["b_mag"].set_title("(b) Load disturbance d_L -> joint torque T_S")
        for key in ("a", "b"):
            ax[f"{key}_mag"].set_ylabel("magnitude [dB]")
            ax[f"{key}_phase"].set_ylabel("phase [deg]")
            for part in ("mag", "phase"):
                ax[f"{key}_{part}"].set_xlabel("frequency [Hz]")
                ax[f"{key}_{part}"].legend(loc="lower left")
        items = []
        for v in chosen:
            r = _response_for(responses, v)
            if r is not None:
                items.append((variant_label(v), r, {**_STYLE.get(v.method, {}), "linewidth": 1.1}))
        if items:
            _time_panel(ax["c"], items, disturbance_hz)
            ax["c"].legend(loc="upper right")
        else:
            _time_panel(ax["c"], [], disturbance_hz)
            ax["c"].plot([], [], label="no time responses in the input")
            ax["c"].legend(loc="upper right")
            ax["c"].text(0.5, 0.5, "the evaluation given holds no time responses", transform=ax["c"].transAxes,
                         ha="center", va="center")
    return fig, ax


def time_figure(
    items: Sequence[tuple[str, object]],
    *,
    disturbance_hz: float | None = 1.0,
    figsize=PAGE_SIZE,
    title: str | None = "Time response of the joint torque with K_n = 5 K (paper Fig. 14)",
):
    """Joint-torque time responses, one line each (the paper's Fig. 14).

    Parameters
    ----------
    items : sequence of (label, response)
        Responses with ``t`` [s], ``tau_s`` [N m] and ``diverged``; a diverged one is marked
        UNSTABLE in the legend.

    Returns
    -------
    fig : Figure
    axes : ndarray of one Axes
    """
    fig = new_figure(figsize, title)
    with mpl.rc_context(RC):
        ax = fig.subplots()
        styled = []
        for i, (label, resp) in enumerate(items):
            method = next((m for m in _STYLE if m in label.lower()), None)
            style = dict(_STYLE.get(method, {"color": f"C{i}"}))
            styled.append((label, resp, {**style, "linewidth": 1.1}))
        _time_panel(ax, styled, disturbance_hz)
        ax.set_title("Joint torque T_S under the load disturbance")
        if not styled:
            ax.plot([], [], label="no time responses in the input")
        ax.legend(loc="upper right")
    return fig, np.array([ax])


def twin_figure(
    t,
    logged,
    predicted,
    *,
    name: str = "log",
    figsize=PAGE_SIZE,
    title: str | None = "Logged against predicted joint torque (digital twin)",
):
    """Joint torque logged on the bench against the prediction of the identified closed loop.

    Upper panel both signals [N m] against time [s], lower panel their difference [N m]
    with its RMS in the legend.

    Returns
    -------
    fig : Figure
    axes : ndarray of Axes, shape (2,)
    """
    t = np.asarray(t, float)
    logged = np.asarray(logged, float)
    predicted = np.asarray(predicted, float)
    fig = new_figure(figsize, title)
    with mpl.rc_context(RC):
        a0, a1 = fig.subplots(2, 1, sharex=True, height_ratios=(2.0, 1.0))
        a0.plot(*_envelope(t, logged), color="black", linewidth=1.0, label=f"logged T_S ({name})")
        (pred_line,) = a0.plot(*_envelope(t, predicted), color="tab:blue", linestyle="--", linewidth=1.2,
                               label="predicted T_S")
        diff = logged - predicted
        finite = np.isfinite(diff)
        rms = float(np.sqrt(np.mean(diff[finite] ** 2))) if finite.any() else math.nan
        # a prediction that runs away (the identified loop is unstable, the bench was not)
        scale = float(np.nanmax(np.abs(logged))) if np.isfinite(logged).any() else 0.0
        away = np.flatnonzero(~np.isfinite(predicted) | (np.abs(predicted) > 10.0 * scale + 1e-12))
        label = "predicted T_S"
        if away.size and scale > 0:
            label += f" (runs away from {t[away[0]]:.3g} s: unstable with the identified plant)"
            for ax in (a0, a1):
                ax.axvline(t[away[0]], color="tab:red", linestyle=":", linewidth=0.9)
        pred_line.set_label(label)
        a1.plot(*_envelope(t, diff), color="0.3", linewidth=0.8, label=f"logged - predicted (RMS {rms:.3g} N m)")
        if away.size and scale > 0:
            _bounded_ylim(a0, [logged], True)
            _bounded_ylim(a1, [logged - np.mean(logged[np.isfinite(logged)])], True)
        a0.set_title(f"{name}: joint torque")
        a1.set_title("Prediction error")
        a0.set_ylabel("joint torque T_S [N m]")
        a1.set_ylabel("difference [N m]")
        for ax in (a0, a1):
            ax.set_xlabel("time [s]")
            ax.legend(loc="upper right")
    return fig, np.array([a0, a1])


def _fmt(x, spec: str = ".4g") -> str:
    if x is None:
        return "-"
    if isinstance(x, (bool, np.bool_)):
        return "yes" if x else "NO"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return format(v, spec)


def variant_rows(variants: Sequence, responses: Mapping | None = None, suffix: str = "") -> list[str]:
    """Fixed-width table of every variant: stability, bandwidth, |T_S/d_L|, margins, RMS/peak torque."""
    head = (f"{'variant':<52}{'stable':>7}{'bandwidth':>11}{'|T_S/d_L|':>11}{'GM':>9}{'PM':>9}"
            f"{'RMS T_S':>10}{'peak T_S':>10}")
    units = f"{'':<52}{'':>7}{'[Hz]':>11}{'[-]':>11}{'[dB]':>9}{'[deg]':>9}{'[N m]':>10}{'[N m]':>10}"
    rows = [head, units, "-" * len(head)]
    for v in variants:
        r = _response_for(responses, v)
        rms = getattr(r, "rms_tau_s", None) if r is not None else None
        peak = getattr(r, "peak_tau_s", None) if r is not None else None
        rows.append(
            f"{(variant_label(v) + suffix):<52}{_fmt(v.stable):>7}{_fmt(v.bandwidth_hz, '.1f'):>11}{_fmt(v.dl_to_ts_gain, '.3e'):>11}"
            f"{_fmt(v.gain_margin_db, '.1f'):>9}{_fmt(v.phase_margin_deg, '.1f'):>9}{_fmt(rms, '.3g'):>10}{_fmt(peak, '.3g'):>10}"
        )
    return rows


def replay_rows(replay: Sequence) -> list[str]:
    """Fixed-width replay table: log, method, RMS and maximum residual [N m], verdict.

    Each entry is a mapping or object with ``log``, ``method``, ``rms_residual``,
    ``max_residual``, ``match`` and optionally ``diagnosis`` (what differs).
    """
    head = f"{'log':<36}{'controller':<34}{'RMS residual':>14}{'max residual':>14}{'match':>7}"
    rows = [head, f"{'':<36}{'':<34}{'[N m]':>14}{'[N m]':>14}", "-" * len(head)]

    def get(e, k):
        return e.get(k) if isinstance(e, Mapping) else getattr(e, k, None)

    for e in replay:
        rows.append(
            f"{str(get(e, 'log')):<36}{str(get(e, 'method')):<34}{_fmt(get(e, 'rms_residual'), '.3e'):>14}"
            f"{_fmt(get(e, 'max_residual'), '.3e'):>14}{_fmt(bool(get(e, 'match'))):>7}"
        )
        diag = get(e, "diagnosis")
        if diag:
            rows.append(f"    {diag}")
    return rows


def evaluation_pages(
    variants: Sequence,
    responses: Mapping | None = None,
    *,
    kn_ratios: Sequence[float] = (0.2, 1.0, 5.0),
    experiment: Sequence[tuple[str, object]] | None = None,
    replay: Sequence = (),
    twins: Sequence[tuple[str, object, object, object]] = (),
    disturbance_hz: float | None = 1.0,
    checks: Sequence = (),
    settings: Sequence[str] = (),
    notes: Sequence[str] = (),
    bench: Sequence[tuple[object, object]] = (),
    figsize=PAGE_SIZE,
) -> list[Page]:
    """Report pages of an evaluation, for :func:`sysid.report.write_report` (``pages=``).

    Parameters
    ----------
    variants : sequence of LoopAnalysis
        Every analysed variant.
    responses : mapping, optional
        :func:`variant_key` -> time response of that variant under the load disturbance.
    kn_ratios : sequence of float
        One Figs. 10-12 page per K_n / K ratio present among the Conv2 variants.
    experiment : sequence of (label, response), optional
        The Fig. 14 page (K_n = 5 K); by default the K_n = 5 K responses of Conv1 and Prop with
        the motor-side DOB and of Conv2, when ``responses`` holds them.
    replay : sequence
        Replay entries (see :func:`replay_rows`); a mismatch becomes a summary warning.
    twins : sequence of (name, t, logged T_S, predicted T_S)
        One page per log comparing the bench with the prediction.
    checks : sequence
        The paper's qualitative claims (objects with ``claim``, ``holds``, ``detail``).
    settings : sequence of str
        Lines describing the plant and the controller settings (printed with the tables).
    notes : sequence of str
        Remarks of the evaluation, printed with the tables.
    bench : sequence of (LoopAnalysis, response)
        Runs on the bench simulator (the Fig. 14 experiment), tabulated apart.
    """
    pages: list[Page] = []
    present = {variant_key(v)[2] for v in variants if v.method == "conv2"}
    for r in kn_ratios:
        if _ratio(r) in present:
            pages.append(Page(
                f"Evaluation, K_n = {r:g} K (Figs. 10-12)",
                lambda r=r: kn_figure(variants, r, responses, disturbance_hz=disturbance_hz, figsize=figsize)[0],
            ))
    if experiment is None and responses:
        items = []
        for v in _pick(variants, 5.0, {"conv1": True, "prop": True}):
            resp = _response_for(responses, v)
            if resp is not None:
                items.append((variant_label(v), resp))
        experiment = items or None
    if experiment:
        pages.append(Page("Time response with K_n = 5 K (Fig. 14)",
                          lambda: time_figure(experiment, disturbance_hz=disturbance_hz, figsize=figsize)[0]))
    for name, t, logged, predicted in twins:
        pages.append(Page(f"Digital twin: {name}",
                          lambda n=name, t=t, a=logged, b=predicted: twin_figure(t, a, b, name=n, figsize=figsize)[0]))
    warnings: list[str] = []
    for e in replay:
        match = e.get("match") if isinstance(e, Mapping) else getattr(e, "match", True)
        if not match:
            log = e.get("log") if isinstance(e, Mapping) else getattr(e, "log", "?")
            diag = e.get("diagnosis") if isinstance(e, Mapping) else getattr(e, "diagnosis", None)
            warnings.append(f"replay of {log}: the logged motor torque does not match the controller its sidecar names"
                            + (f" ({diag})" if diag else ""))
    for v in variants:
        if not v.stable:
            warnings.append(f"{variant_label(v)} is unstable with the identified plant")
    blocks = []
    if settings:
        blocks.append(TextBlock("Plant and controller settings", tuple(settings)))
    blocks.append(TextBlock("Variants (linear discrete loop with the plant)", tuple(variant_rows(variants, responses))))
    if bench:
        rows = variant_rows([a for a, _ in bench], {variant_key(a): r for a, r in bench}, suffix=" [bench]")
        blocks.append(TextBlock("Bench simulator runs (stability and margins of the linear loop; RMS/peak as run)",
                                tuple(rows)))
    if replay:
        blocks.append(TextBlock("Replay of the logged experiments", tuple(replay_rows(replay))))
    else:
        blocks.append(TextBlock("Replay of the logged experiments", ("no logged experiments were replayed",)))
    if checks:
        blocks.append(TextBlock("The paper's qualitative claims", tuple(
            f"[{'holds' if c.holds else 'does NOT hold'}] {c.claim}"
            + (f" ({c.domain})" if getattr(c, "domain", None) else "") + f": {c.detail}" for c in checks), wrap=True))
    if notes:
        blocks.append(TextBlock("Notes", tuple(notes), wrap=True))
    tables = text_pages("Evaluation tables", blocks, figsize)
    tables = [Page(p.title, p.build, tuple(warnings) if i == 0 else ()) for i, p in enumerate(tables)]
    return tables + pages


def pages_from_evaluation(evaluation, *, figsize=PAGE_SIZE) -> list[Page]:
    """Report pages of an :class:`experiments.evaluation.Evaluation` (``sysid evaluate --report``).

    Figs. 10-12 pages for each K_n ratio (linear discrete loop with the evaluation's plant), the
    Fig. 14 page from the bench runs (paper scenario) or else from the linear responses at
    K_n = 5 K, one digital-twin page per log, and the tables (settings, variants, replay with
    diagnoses, the paper's claims, notes). Use as ``write_report(path, pages=...)``.
    """
    ev = evaluation
    variants = [v.analysis for v in ev.variants]
    responses = {variant_key(v.analysis): v.response for v in ev.variants}
    experiment = None
    if ev.bench:
        experiment = [(f"{variant_label(v.analysis)} (bench simulator)", v.response) for v in ev.bench]
    replay = []
    twins = []
    for le in ev.logs:
        r = le.replay
        replay.append({
            "log": le.name, "method": le.spec.label, "rms_residual": r.rms_residual,
            "max_residual": r.max_residual, "match": r.match,
            "diagnosis": r.diagnosis.message if getattr(r, "diagnosis", None) is not None else None,
        })
        if le.twin is not None:
            twins.append((le.name, le.twin.t, le.twin.logged, le.twin.predicted))
    p = ev.plant
    b = ev.base
    settings = [
        f"scenario {ev.scenario}; plant J_M {p.J_M:.5g} kg m^2, J_L {p.J_L:.5g} kg m^2, D_M {p.D_M:.5g} N m s/rad, "
        f"D_L {p.D_L:.5g} N m s/rad, K {p.K:.5g} N m/rad, R {p.R:g}"
        + (f"; stiffness curve {ev.stiffness}" if ev.stiffness else ""),
        f"sample time {b.sample_time:g} s, delay {b.delay_samples} samples, {b.discretization}; "
        f"PID kp {b.pid.kp:g}, ki {b.pid.ki:g} 1/s, kd {b.pid.kd:g} s, tau_d {b.pid.tau_d:g} s; "
        f"Q: order {b.order}, tau_Q {b.tau_q:g} s",
        f"load disturbance {ev.disturbance_amplitude:g} N m at {ev.disturbance_hz:g} Hz; K_n / K ratios "
        + ", ".join(f"{r:g}" for r in ev.kn_ratios),
    ]
    return evaluation_pages(
        variants, responses, kn_ratios=ev.kn_ratios, experiment=experiment, replay=replay, twins=twins,
        disturbance_hz=ev.disturbance_hz, checks=ev.claims, settings=settings, notes=tuple(ev.notes),
        bench=[(v.analysis, v.response) for v in ev.bench], figsize=figsize,
    )
