"""Multi-page PDF reports from result objects (the report I/O edge of the library).

One entry point, :func:`write_report`: give it what a command has in hand (logs, FRFs, a fit
result, a stiffness result, parameter files, evaluation pages) and it writes, atomically,

1. a summary page: the files analysed and their SHA-256, the parameter table with standard
   deviations and 95 % intervals, model adequacy (normalized cost against its expected value,
   fit % per FRF, the residual test) and every warning of every stage;
2. the logs' signals against time (:func:`sysid.plots.log_overview`, three logs a page);
3. Bode plots of the measured FRFs with noise and distortion levels and the model (Figs. 3-4);
4. the normalized fit residuals with their 95 % band;
5. the stiffness curve K(dtheta) with branches, mid-line, bands and fitted models;
6. pages supplied by the caller (:class:`Page`), e.g. the evaluation pages of
   :func:`experiments.plots.evaluation_pages` (``sysid`` never imports ``experiments``);
7. a provenance page: tool version, command line, inputs with hashes, date, and the
   provenance recorded in the parameter files read.

Where a page needs data the inputs do not carry, the page says so instead of inventing it.
:func:`write_fleet_report` writes the fleet report of ``sysid batch --report`` on the same pages
machinery (:func:`write_pages`).
The PDF carries Title, Author, Creator, Subject, Keywords and CreationDate metadata; under
``SOURCE_DATE_EPOCH`` the same inputs give the same bytes (fixed dates, TrueType fonts whose
subset names hash integer glyph ids only, no timestamps in the pages).
"""

from __future__ import annotations

import datetime as _dt
import math
import os
import platform
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import matplotlib as mpl
import numpy as np
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from .fileio import atomic_path, now_iso, provenance as _provenance, tool_version
from .frf_data import FRFData
from .logs import sha256_file
from .model import PARAMETER_NAMES, TwoMassParams, antiresonance_hz, resonance_hz
from .plots import PAGE_SIZE, RC, bode_frf, fit_residuals, log_overview, model_params, stiffness_curve
from .units import parameter_units

__all__ = ["Page", "TextBlock", "write_report", "write_pages", "write_fleet_report", "fleet_pages", "report_pages",
           "text_pages", "parameter_rows", "PARAMETER_UNITS"]

#: Units of the parameters as printed in the tables (SI; see :func:`sysid.units.parameter_units`).
PARAMETER_UNITS = parameter_units()

#: Units of the stiffness models' coefficients (sysid.stiffness_models).
_STIFFNESS_UNITS = {"k": "N m/rad", "k1": "N m/rad", "k3": "N m/rad^3", "K1": "N m/rad", "K2": "N m/rad",
                    "K3": "N m/rad", "T1": "N m", "T2": "N m", "edf": "-", "lam": "-"}

_Z95 = 1.959963984540054
_BODY_PT = 8.5
_LINE_PT = 11.5
_MONO = "DejaVu Sans Mono"
_LOGS_PER_PAGE = 3
_WRAP = 140


@dataclass(frozen=True)
class Page:
    """One page of a report.

    Attributes
    ----------
    title : str
        Page title (also listed in the report's contents on the summary page).
    build : callable
        ``build() -> Figure``; called once when the page is written, the figure is closed after.
    warnings : tuple of str
        Warnings to list on the summary page (e.g. a replay mismatch).
    """

    title: str
    build: Callable[[], Figure]
    warnings: tuple = ()


@dataclass(frozen=True)
class TextBlock:
    """A heading and its lines on a text page.

    ``lines`` are printed in a monospace font (tables) unless ``wrap`` is True, then each
    line is a paragraph wrapped to the page width.
    """

    heading: str
    lines: tuple = ()
    wrap: bool = False


# --------------------------------------------------------------------------- text pages
def _layout_lines(blocks: Sequence[TextBlock]) -> list[tuple[str, str]]:
    """Flatten blocks into (kind, text) lines: kind 'h' heading, 'm' monospace, 'p' paragraph."""
    out: list[tuple[str, str]] = []
    for b in blocks:
        if out:
            out.append(("m", ""))
        out.append(("h", b.heading))
        for line in b.lines:
            line = str(line)
            if b.wrap:
                wrapped = textwrap.wrap(line, _WRAP, subsequent_indent="    ") or [""]
                out.extend(("p", w) for w in wrapped)
            else:
                chunks = [line[i : i + _WRAP + 20] for i in range(0, max(len(line), 1), _WRAP + 20)]
                out.extend(("m", c) for c in chunks)
    return out


def text_pages(title: str, blocks: Sequence[TextBlock], figsize=PAGE_SIZE) -> list[Page]:
    """Text content laid out on as many pages as it needs (titles get "(continued)")."""
    lines = _layout_lines(blocks)
    height_pt = figsize[1] * 72.0
    per_page = max(int((height_pt - 120.0) / _LINE_PT), 10)
    chunks = [lines[i : i + per_page] for i in range(0, max(len(lines), 1), per_page)] or [[]]
    pages = []
    for i, chunk in enumerate(chunks):
        t = title if i == 0 else f"{title} (continued)"
        pages.append(Page(t, lambda t=t, chunk=chunk: _text_figure(t, chunk, figsize)))
    return pages


def _text_figure(title: str, lines: list[tuple[str, str]], figsize) -> Figure:
    with mpl.rc_context(RC):
        fig = Figure(figsize=figsize)
        fig.suptitle(title, fontweight="bold", y=0.97)
        height_pt = figsize[1] * 72.0
        y = 1.0 - 70.0 / height_pt
        step = _LINE_PT / height_pt
        for kind, text in lines:
            if kind == "h":
                fig.text(0.04, y, text, fontsize=10.5, fontweight="bold", va="top")
            elif kind == "p":
                fig.text(0.05, y, text, fontsize=_BODY_PT, va="top")
            elif text:
                fig.text(0.05, y, text, fontsize=_BODY_PT, family=_MONO, va="top")
            y -= step
    return fig


# --------------------------------------------------------------------------- tables
def _fmt(x, digits: int = 5) -> str:
    if x is None:
        return "-"
    try:
        v = float(x)
    except (TypeError, ValueError):
        return str(x)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.{digits}g}"


def parameter_rows(values: dict, stddev: dict, R: float | None = None, units: dict | None = None) -> list[str]:
    """The parameter table as fixed-width lines: name, value, stddev, relative stddev, 95 % interval, unit.

    The interval is ``value +- 1.96 stddev`` (normal approximation); a parameter without a
    standard deviation says so. ``units`` overrides :data:`PARAMETER_UNITS` (e.g. the ``per N m/A``
    units of a fit whose torque was a current without a torque constant).
    """
    units = {**PARAMETER_UNITS, **(units or {})}
    head = f"{'parameter':<10}{'value':>14}{'stddev':>14}{'rel. sd':>10}   {'95 % interval':<31}{'unit':<12}"
    rows = [head, "-" * len(head)]
    names = [n for n in PARAMETER_NAMES + ("delay",) if n in values] + sorted(
        n for n in values if n not in PARAMETER_NAMES + ("delay",)
    )
    for n in names:
        v = float(values[n])
        unit = units.get(n, "")
        if n in stddev and stddev[n] is not None:
            sd = float(stddev[n])
            rel = f"{100 * sd / abs(v):.2g} %" if v != 0 else "-"
            if sd == 0:
                interval, rel = "(fixed)", "-"
            else:
                interval = f"[{_fmt(v - _Z95 * sd)}, {_fmt(v + _Z95 * sd)}]"
            rows.append(f"{n:<10}{_fmt(v, 6):>14}{_fmt(sd, 3):>14}{rel:>10}   {interval:<31}{unit:<12}")
        else:
            rows.append(f"{n:<10}{_fmt(v, 6):>14}{'n/a':>14}{'-':>10}   {'(no stddev in the input)':<31}{unit:<12}")
    if R is not None:
        rows.append(f"{'R':<10}{_fmt(R, 6):>14}{'(given)':>14}{'':>10}   {'':<31}{'-':<12}")
    return rows


def _fit_table(fit, params) -> dict | None:
    """The ``[fit]`` information, from a fit result or from a parameter file's table."""
    if fit is not None and hasattr(fit, "fit_table"):
        return fit.fit_table()
    if params is not None:
        t = params.tables.get("fit")
        return t if isinstance(t, dict) else None
    return None


def _adequacy_lines(fit, params) -> list[str]:
    table = _fit_table(fit, params)
    if table is None:
        return ["No fit information in the input: model adequacy cannot be judged here."]
    lines = []
    nc, ec = table.get("normalized_cost"), table.get("expected_cost")
    cost = table.get("cost")
    spread = getattr(fit, "cost_std", None) if fit is not None else table.get("cost_std")
    if nc is not None:
        s = f"normalized cost {_fmt(nc, 4)} (expected 1 for an adequate model"
        if ec is not None and cost is not None:
            s += f"; cost {_fmt(cost, 6)} against expected {_fmt(ec, 6)}"
            if spread is not None:
                s += f" +- {_fmt(spread, 3)}"
        lines.append(s + ")")
    fp = table.get("fit_percent") or {}
    if fp:
        lines.append("fit per FRF: " + ", ".join(f"{k} {float(v):.2f} %" for k, v in fp.items()))
    rc = table.get("residual_check") or {}
    if rc:
        verdict = "adequate" if rc.get("adequate") else "NOT adequate"
        flagged = rc.get("flagged_hz") or []
        lines.append(
            f"residual test: {verdict}; {len(flagged)} flagged lines; neighbour-correlation z = {_fmt(rc.get('lag1_z'), 3)}"
        )
    unc = table.get("uncertainty") or {}
    if unc.get("verdict"):
        what = "model error included" if unc.get("reported") == "model-error" else "noise only"
        lines.append(f"uncertainty reported ({what}): {unc['verdict']}")
    facts = []
    for key, label in (("method", "estimator"), ("lines", "lines"), ("band_hz", "band [Hz]"), ("dof", "covariance dof"),
                       ("starts", "starting points"), ("converged", "converged")):
        if key in table:
            val = table[key]
            if key == "band_hz" and isinstance(val, (list, tuple)) and len(val) == 2:
                val = f"{_fmt(val[0], 4)} - {_fmt(val[1], 4)}"
            if key == "dof" and val == -1:
                val = "exact covariance"
            facts.append(f"{label}: {val}")
    if facts:
        lines.append("; ".join(facts))
    return lines


def _model_term_lines(fit, params) -> list[str]:
    """The fit's terms beside the two-mass parameters: actuator lag, ground stiffness, friction, torques."""
    table = _fit_table(fit, params)
    if table is None:
        return []
    lines = []
    if "actuator_lag" in table:
        lines.append(f"actuator (current-loop) lag {_fmt(table['actuator_lag'], 4)} +- "
                     f"{_fmt(table.get('actuator_lag_stddev'), 2)} s")
    if "motor_ground_stiffness" in table:
        lines.append(f"motor stiffness to ground {_fmt(table['motor_ground_stiffness'], 4)} +- "
                     f"{_fmt(table.get('motor_ground_stiffness_stddev'), 2)} N m/rad (the linear part of cogging)")
    for key, side in (("friction", "motor"), ("friction_load", "load")):
        fr = table.get(key)
        if not isinstance(fr, dict):
            continue
        k = "m" if side == "motor" else "l"
        s = (f"{side} Coulomb friction {_fmt(fr.get(f'coulomb_{k}'), 4)} +- {_fmt(fr.get(f'coulomb_{k}_stddev'), 2)} N m, "
             f"worth {_fmt(fr.get('d_equivalent'), 3)} N m s/rad of damping at velocity rms "
             f"{_fmt(fr.get(f'sigma_omega_{k}'), 3)} rad/s")
        if f"stribeck_{k}" in fr:
            s += (f"; Stribeck +{_fmt(fr[f'stribeck_{k}'], 3)} +- {_fmt(fr.get(f'stribeck_{k}_stddev'), 2)} N m "
                  f"below {_fmt(fr.get(f'stribeck_velocity_{k}'), 3)}"
                  + (f" +- {_fmt(fr[f'stribeck_velocity_{k}_stddev'], 2)}" if fr.get(f"stribeck_velocity_{k}_stddev") else "")
                  + " rad/s")
        lines.append(s + ("; modelled in the fit" if fr.get("compensated") else "; not significant, left out"))
    for name, entry in (table.get("torques") or {}).items():
        if name.startswith("cogging") and isinstance(entry, dict):
            order, _, part = name[len("cogging"):].partition("_")
            lines.append(f"cogging order {order}, {part} term {_fmt(entry.get('value'), 3)} +- "
                         f"{_fmt(entry.get('stddev'), 2)} N m")
    scan = table.get("cogging_scan")
    if isinstance(scan, dict) and "tried" in scan:
        from .scans import cogging_scan_text

        lines.append(cogging_scan_text(scan))
    return lines



def _frf_lines(frf: FRFData) -> list[str]:
    """Key facts of the FRF estimate (:func:`sysid.frf_data.frf_summary`), one line each."""
    from .frf_data import frf_summary

    out = []
    for key, value in frf_summary(frf).items():
        if value is None or key == "sources":
            continue
        if isinstance(value, dict):
            value = ", ".join(f"{k} {_fmt(v, 4) if not isinstance(v, dict) else _dict_text(v)}" for k, v in value.items())
        elif isinstance(value, (list, tuple)):
            value = ", ".join(_fmt(v, 5) for v in value)
        elif isinstance(value, float):
            value = _fmt(value, 6)
        out.append(f"{key.replace('_', ' ')}: {value}")
    short = [x for x in out if len(x) <= 40]
    return (["; ".join(short)] if short else []) + [x for x in out if len(x) > 40]


def _dict_text(d: dict) -> str:
    return "(" + ", ".join(f"{k} {_fmt(v, 4)}" for k, v in d.items()) + ")"


def _log_lines(logs) -> list[str]:
    rows = []
    for log in logs:
        rows.append(
            f"{Path(log.path).name}  sha256 {log.sha256}  {len(log.data)} rows  fs {_fmt(log.fs, 6)} Hz  "
            f"duration {_fmt(log.duration, 5)} s  jitter max {100 * log.jitter:.1f} %"
        )
        rows.append(f"    signals: {', '.join(c for c in log.data.columns if c != 't')}")
        if getattr(log, "meta_path", None) is not None and Path(log.meta_path).is_file():
            rows.append(f"    sidecar {Path(log.meta_path).name}  sha256 {sha256_file(Path(log.meta_path))}")
    return rows


def _input_lines(prov: dict, params_list, frf, logs=()) -> list[str]:
    rows = []
    for item in prov.get("inputs", []):
        rows.append(f"{item.get('file', '?')}  sha256 {item.get('sha256', '?')}")
    seen = {r.split()[0] for r in rows} | {Path(log.path).name for log in logs}
    if frf is not None:
        for s in frf.sources:
            if Path(str(s)).name not in seen:
                rows.append(f"{Path(str(s)).name}  (FRF source; hash not carried by the FRF data)")
    for label, pf in params_list:
        for item in (pf.provenance or {}).get("inputs", []) if pf is not None else []:
            rows.append(f"  {label} was computed from {item.get('file', '?')}  sha256 {item.get('sha256', '?')}")
    return rows


def _warnings(fit, params, stiffness, stiffness_params, frf, pages, notes) -> list[str]:
    out: list[str] = []

    def add(source, items):
        for w in items or ():
            text = f"[{source}] {w}"
            if text not in out:
                out.append(text)

    if fit is not None:
        add("fit", getattr(fit, "warnings", ()))
    else:
        t = _fit_table(None, params)
        if t:
            add("fit", t.get("warnings", ()))
    if frf is not None and isinstance(frf.meta, dict):
        add("frf", frf.meta.get("warnings", ()))
    tables = [stiffness.to_table()] if stiffness is not None else [
        pf.tables["stiffness"] for pf in (stiffness_params, params)
        if pf is not None and isinstance(pf.tables.get("stiffness"), dict)]
    for t in tables[:1]:
        add("stiffness", t.get("warnings", ()))
        add("stiffness", [f"refused: {w}" for w in t.get("refused", ())])
        add("stiffness", t.get("notes", ()))
        cc = t.get("cross_check")
        if isinstance(cc, dict) and not cc.get("agree", True):
            add("stiffness", [f"the FRF fit's K {_fmt(cc.get('K_fit'))} and the K(dtheta) curve's mean "
                              f"{_fmt(cc.get('K_curve'))} N m/rad disagree (z = {_fmt(cc.get('z'), 3)})"])
        offsets = t.get("offsets") or []
        if any(isinstance(o, dict) and not o.get("identified", True) for o in offsets):
            add("stiffness", ["the curve has no point of symmetry: the torsion and torque offsets were taken at the "
                              "middle of the span, not identified"])
    for p in pages:
        add(p.title, p.warnings)
    add("report", notes)
    return out


# --------------------------------------------------------------------------- pages
def _stiffness_table(stiffness_params, params):
    for pf in (stiffness_params, params):
        if pf is not None and isinstance(pf.tables.get("stiffness"), dict):
            return pf.tables["stiffness"]
    return None


def _model_lines(p: TwoMassParams | None) -> list[str]:
    if p is None:
        return []
    return [
        f"anti-resonance sqrt(K/J_L)/2pi = {antiresonance_hz(p):.4g} Hz, "
        f"resonance sqrt(K/J_L + K/(R^2 J_M))/2pi = {resonance_hz(p):.4g} Hz, R = {_fmt(p.R, 6)}"
    ]


def _stiffness_lines(stiffness, table) -> list[str]:
    src = stiffness.to_table() if stiffness is not None else table
    if src is None:
        return []
    get = src.get

    lines = []
    kinds = get("log_kinds") or []
    if kinds and isinstance(kinds[0], dict):
        k = kinds[0]
        lines.append(f"log kind: {k.get('kind')} (load travel {_fmt(k.get('load_span'), 3)} rad, joint torque from the "
                     f"{'motor current' if k.get('tau_s') == 'current' else 'torque sensor'}): {k.get('consequence')}")
    ke = get("kinematic_error")
    if isinstance(ke, dict) and ke.get("estimated"):
        terms = ", ".join(f"{t.get('side')} {_fmt(t.get('order'), 3)}/turn {_fmt(float(t.get('amplitude')) * 1e6, 3)}"
                          for t in ke.get("terms", []))
        lines.append(f"kinematic error removed: peak {_fmt(float(ke.get('peak')) * 1e6, 3)} urad, rms "
                     f"{_fmt(float(ke.get('rms')) * 1e6, 3)} urad ({terms or 'no order above the noise'} [urad])")
    elif isinstance(ke, dict):
        lines.append(f"kinematic error not estimated: {ke.get('reason')}")
    fr = get("friction")
    if isinstance(fr, dict):
        lines.append(f"friction in the current-based torque (removed): Coulomb {_fmt(fr.get('coulomb'), 4)} +- "
                     f"{_fmt(fr.get('coulomb_stddev'), 2)} N m, viscous "
                     + (f"{_fmt(fr.get('viscous'), 4)} +- {_fmt(fr.get('viscous_stddev'), 2)} N m s/rad"
                        if fr.get("viscous_identified") else "not separable (one speed)"))
    model = get("model")
    if model is not None and not isinstance(model, str):
        model = getattr(model, "name", str(model))
    if model is not None:
        lines.append(f"chosen stiffness model: {model}")
    coeffs, sds = get("coefficients") or {}, get("stddev") or {}
    if isinstance(coeffs, dict) and coeffs:
        for k, v in coeffs.items():
            sd = sds.get(k) if isinstance(sds, dict) else None
            unit = _STIFFNESS_UNITS.get(k, "")
            lines.append(f"  {k:<6} = {_fmt(v, 6):>12} {unit:<12}" + (f"  +- {_fmt(sd, 3)} (1 sd)" if sd is not None else ""))
    for key, label, unit in (("hysteresis_torque", "hysteresis (torque width at dtheta = 0)", "N m"),
                             ("lost_motion", "lost motion (dtheta width at zero torque)", "rad"),
                             ("rate_coefficient", "rate term c of T_S = f(dtheta) + c d(dtheta)/dt", "N m s/rad")):
        v = get(key)
        if v is not None and not isinstance(v, (dict, list)):
            sd = get(f"{key}_stddev")
            lines.append(f"{label}: {_fmt(v, 4)}" + (f" +- {_fmt(sd, 2)}" if sd is not None else "") + f" {unit}")
    rng = get("dtheta_range")
    if isinstance(rng, (list, tuple)) and len(rng) == 2:
        lines.append(f"torsion range supported by both branches: {_fmt(rng[0], 4)} .. {_fmt(rng[1], 4)} rad")
    alts = get("alternatives") or []
    if alts:
        lines.append("alternatives: " + ", ".join(
            f"{a.get('model')} (BIC {_fmt(a.get('bic'), 5)})" for a in alts if isinstance(a, dict)))
    cc = get("cross_check")
    if isinstance(cc, dict):
        lines.append(
            f"cross-check with the FRF fit: K_fit {_fmt(cc.get('K_fit'))} +- {_fmt(cc.get('K_fit_stddev'), 2)}, "
            f"curve {_fmt(cc.get('K_curve'))} +- {_fmt(cc.get('K_curve_stddev'), 2)} N m/rad, z = {_fmt(cc.get('z'), 3)}: "
            + ("agree" if cc.get("agree") else "DISAGREE"))
    return lines


def report_pages(
    *,
    logs: Sequence = (),
    frf: FRFData | None = None,
    fit=None,
    stiffness=None,
    params=None,
    stiffness_params=None,
    pages: Sequence[Page] = (),
    inputs: Sequence[str | Path] = (),
    title: str = "Elastic joint identification report",
    command: Sequence[str] | None = None,
    notes: Sequence[str] = (),
    figsize=PAGE_SIZE,
) -> list[Page]:
    """The pages of a report, in order, without writing anything (see :func:`write_report`)."""
    if fit is not None and frf is None:
        frf = getattr(fit, "frf", None)
    logs, pages, notes = list(logs), list(pages), list(notes)
    model_src = fit if fit is not None else params  # keeps the fitted lag and sampled-data model
    model = model_params(model_src)
    prov = _provenance([Path(p) for p in inputs], list(command) if command is not None else None)

    body: list[Page] = []
    for i in range(0, len(logs), _LOGS_PER_PAGE):
        chunk = list(logs[i : i + _LOGS_PER_PAGE])
        suffix = f" ({i // _LOGS_PER_PAGE + 1})" if len(logs) > _LOGS_PER_PAGE else ""
        body.append(Page(f"Logs analysed{suffix}", lambda chunk=chunk: log_overview(chunk, figsize=figsize)[0]))
    if frf is not None:
        if model is None:
            notes.append("no complete two-mass model in the input: the Bode page shows measured FRFs only")
        body.append(Page("Measured FRFs and model", lambda: bode_frf(frf, model_src, figsize=figsize)[0]))
        if frf.noise_var is None and frf.dist_var is None:
            notes.append("the FRF data carry no separate noise or distortion levels")
        if model is not None:
            check = getattr(fit, "residual_check", None) if fit is not None else None
            body.append(
                Page("Fit residuals", lambda: fit_residuals(frf, model_src, residual_check=check, figsize=figsize)[0])
            )
        else:
            notes.append("no model: the fit-residual page is omitted")
    elif model is not None:
        notes.append("no FRF data in the input: Bode and residual pages are omitted (give --frf FRF.csv)")
    stable = _stiffness_table(stiffness_params, params)
    if stiffness is not None or stable is not None:
        src = stiffness if stiffness is not None else stable
        if stiffness is None:
            notes.append("stiffness from a parameter file: branches, mid-line and bands are not in the file; "
                         "the page shows its lookup table and model")
        k_fit = None
        if model is not None:
            sd = fit.stddev if fit is not None else (params.stddev if params is not None else {})
            k_fit = (model.K, float(sd.get("K", 0.0)))
            ks = (stiffness.curve["k_tangent"].to_numpy() if stiffness is not None
                  else np.asarray((stable.get("table") or {}).get("k", []), dtype=float))
            ks = ks[np.isfinite(ks)]
            if ks.size and not (ks.min() / 3.0 <= model.K <= ks.max() * 3.0):
                notes.append(f"the fitted K = {model.K:.4g} N m/rad lies far outside the K(dtheta) curve's "
                             f"{ks.min():.4g} .. {ks.max():.4g} N m/rad: different joints or units? "
                             "(not drawn on the stiffness page)")
                k_fit = None
        body.append(Page("Stiffness curve", lambda: stiffness_curve(src, K_fit=k_fit, figsize=figsize)[0]))
    body.extend(pages)

    params_list = [(label, pf) for label, pf in (("parameter file", params), ("stiffness file", stiffness_params))
                   if pf is not None]
    warn = _warnings(fit, params, stiffness, stiffness_params, frf, pages, notes)

    blocks = [TextBlock("Report", (f"{title}", f"generated {prov['date']} by twomass-sysid {prov['version']}"))]
    files = _log_lines(logs) + _input_lines(prov, params_list, frf, logs)
    blocks.append(TextBlock("What was analysed (files and SHA-256)", tuple(files) or ("no input files were named",)))
    if fit is not None:
        values, sd, R = fit.params.as_dict(), dict(fit.stddev), fit.params.R
        values.pop("R", None)
    elif params is not None and params.parameters:
        values, sd, R = dict(params.parameters), dict(params.stddev), params.R
    else:
        values = None
    if values is not None:
        if fit is not None and hasattr(fit, "units"):
            units, torque = fit.units, fit.units_table().get("torque", "N m")
        else:
            table = params.tables.get("units") if params is not None else None
            units = {k: str(v) for k, v in table.items()} if isinstance(table, dict) else {}
            torque = units.pop("torque", "N m")
        rows = parameter_rows(values, sd, R, units)
        if torque != "N m":
            rows.append(f"torque logged as {torque}")
        rows += _model_lines(model)
        corr = getattr(fit, "correlation", None) if fit is not None else None
        names = getattr(fit, "names", None) if fit is not None else None
        if corr is None and params is not None and isinstance(params.tables.get("correlation"), dict):
            corr, names = params.tables["correlation"].get("matrix"), params.tables["correlation"].get("names")
        if corr is not None and names:
            corr = np.asarray(corr, dtype=float)
            rows.append("")
            w = max(9, max(len(str(n)) for n in names) + 2)
            rows.append(f"{'correlation':<{w}}" + "".join(f"{n:>{w}}" for n in names))
            for n, row in zip(names, corr):
                rows.append(f"{n:<{w}}" + "".join(f"{x:>{w}.3f}" for x in row))
        blocks.append(TextBlock("Two-mass parameters (1 sd; 95 % interval = value +- 1.96 sd)", tuple(rows)))
        terms = _model_term_lines(fit, params)
        if terms:
            blocks.append(TextBlock("Fit model terms beside the two-mass parameters", tuple(terms), wrap=True))
    else:
        blocks.append(TextBlock("Two-mass parameters", ("no parameters in the input",)))
    if frf is not None:
        blocks.append(TextBlock("FRF data (estimator, periods, noise and distortion levels)", tuple(_frf_lines(frf)),
                                wrap=True))
    blocks.append(TextBlock("Model adequacy", tuple(_adequacy_lines(fit, params)), wrap=True))
    slines = _stiffness_lines(stiffness, stable)
    if slines:
        blocks.append(TextBlock("Stiffness", tuple(slines)))
    blocks.append(TextBlock(f"Warnings ({len(warn)})", tuple(warn) or ("none",), wrap=True))

    prov_lines = [
        f"tool: twomass-sysid {prov['version']} (python {platform.python_version()}, matplotlib {mpl.__version__}, "
        f"numpy {np.__version__})",
        f"date: {prov['date']}",
        f"command: {prov['command']}",
    ]
    prov_lines += [f"input: {i['file']}  sha256 {i['sha256']}" for i in prov["inputs"]]
    prov_lines += [f"log: {Path(log.path).name}  sha256 {log.sha256}" for log in logs]
    for label, pf in params_list:
        pv = pf.provenance or {}
        if pv:
            prov_lines.append(f"{label} provenance: {pv.get('tool', '?')} {pv.get('version', '?')}, "
                              f"date {pv.get('date', '?')}, command: {pv.get('command', '?')}")
        else:
            prov_lines.append(f"{label}: carries no [provenance] table")
    provenance_pages = text_pages("Provenance", [TextBlock("Provenance", tuple(prov_lines), wrap=True)], figsize)

    # contents: titles of the pages that follow the summary (page numbers known after pagination)
    draft = tuple(p.title for p in body + provenance_pages)
    summary_draft = text_pages("Summary", blocks + [TextBlock("Contents", draft)], figsize)
    first = len(summary_draft) + 1
    contents = []
    for i, p in enumerate(body + provenance_pages):
        contents.append(f"page {first + i:>3}  {p.title}")
    summary = text_pages("Summary", blocks + [TextBlock("Contents", tuple(contents))], figsize)
    return summary + body + provenance_pages


def _metadata(title: str, subject: str, keywords: str) -> dict:
    epoch = os.environ.get("SOURCE_DATE_EPOCH")
    when = (
        _dt.datetime.fromtimestamp(int(epoch), tz=_dt.timezone.utc)
        if epoch
        else _dt.datetime.now(tz=_dt.timezone.utc).replace(microsecond=0)
    )
    who = f"twomass-sysid {tool_version()}"
    return {
        "Title": title,
        "Author": who,
        "Creator": who,
        "Subject": subject,
        "Keywords": keywords,
        "CreationDate": when,
        "ModDate": when,
    }


def write_report(
    path: str | Path,
    *,
    logs: Sequence = (),
    frf: FRFData | None = None,
    fit=None,
    stiffness=None,
    params=None,
    stiffness_params=None,
    pages: Sequence[Page] = (),
    inputs: Sequence[str | Path] = (),
    title: str = "Elastic joint identification report",
    subject: str = "Two-mass model identification, stiffness curve and joint-torque controller evaluation",
    command: Sequence[str] | None = None,
    notes: Sequence[str] = (),
    figsize=PAGE_SIZE,
) -> Path:
    """Write a multi-page PDF report atomically.

    Parameters
    ----------
    path : path-like
        The PDF to write (temporary file, then rename).
    logs : sequence of :class:`~sysid.logs.Log`
        Logs analysed (listed with their SHA-256, rows, sample rate, duration).
    frf : FRFData, optional
        Measured FRFs (Bode and residual pages). Taken from ``fit.frf`` when omitted.
    fit : fit result, optional
        A :class:`sysid.fit_result.FitResult`: parameters, stddev, correlation, adequacy, warnings.
    stiffness : stiffness result, optional
        Result of :func:`sysid.stiffness_analysis.stiffness_from_log` (curve page).
    params : ParamFile, optional
        A parameter file read from disk: used for the parameter table, model, ``[fit]`` and
        ``[stiffness]`` tables when no result object is given.
    stiffness_params : ParamFile, optional
        A parameter file with a ``[stiffness]`` table (``sysid report --stiffness``).
    pages : sequence of Page
        Further pages (e.g. :func:`experiments.plots.evaluation_pages`), after the stiffness page.
    inputs : sequence of path-like
        Input files to list with their SHA-256 (FRF CSV, parameter files, ...).
    title, subject : str
        PDF title (also on the summary page) and subject.
    command : sequence of str, optional
        Command line to record (default: ``sysid`` and the process arguments).
    notes : sequence of str
        Extra remarks listed with the warnings.
    figsize : (float, float)
        Page size [in] (A4 landscape by default).

    Returns
    -------
    Path of the written report.
    """
    all_pages = report_pages(
        logs=logs, frf=frf, fit=fit, stiffness=stiffness, params=params, stiffness_params=stiffness_params,
        pages=pages, inputs=inputs, title=title, command=command, notes=notes, figsize=figsize,
    )
    return write_pages(path, all_pages, title, subject,
                       "system identification; two-mass model; elastic joint; FRF; stiffness; "
                       "disturbance observer; joint torque control")


def write_pages(path: str | Path, pages: Sequence[Page], title: str, subject: str, keywords: str) -> Path:
    """Write pages as one PDF atomically, with metadata, a footer and page numbers on every page."""
    meta = _metadata(title, subject, keywords)
    footer = f"{title} | twomass-sysid {tool_version()} | {now_iso()}"
    path = Path(path)
    with atomic_path(path, suffix=".pdf") as tmp:
        with mpl.rc_context(RC), PdfPages(tmp, metadata=meta) as pdf:
            n = len(pages)
            for i, page in enumerate(pages, start=1):
                fig = page.build()
                if not isinstance(fig, Figure):
                    raise TypeError(f"page {page.title!r}: build() returned {type(fig).__name__}, expected a Figure")
                engine = fig.get_layout_engine()
                if engine is not None and hasattr(engine, "set"):
                    try:
                        engine.set(rect=(0.0, 0.03, 1.0, 0.97))
                    except TypeError:
                        pass
                fig.text(0.01, 0.008, footer, fontsize=8, color="0.35", ha="left", va="bottom")
                fig.text(0.99, 0.008, f"page {i} of {n}", fontsize=8, color="0.35", ha="right", va="bottom")
                pdf.savefig(fig)
    return path


# --------------------------------------------------------------------------- fleet report
def _pm(value: float, sd: float, digits: int = 5) -> str:
    return f"{_fmt(value, digits)} +- {_fmt(sd, 2)}"


def fleet_pages(analysis, inputs: Sequence[str | Path] = (), command: Sequence[str] | None = None,
                figsize=PAGE_SIZE) -> list[Page]:
    """The pages of the fleet report (:func:`write_fleet_report`)."""
    from .fleet import OUTLIER_ALPHA, OUTLIER_Z
    from .plots import FLEET_LABELS, fleet_joint_type

    a = analysis
    rows = a.rows
    when = sorted({str(d) for d in rows["date"] if isinstance(d, str) and d})
    blocks = [TextBlock("Fleet", (
        f"logs          {len(rows) + len(a.errors)}: {len(rows)} ok, {len(a.errors)} error",
        f"joints        {rows.groupby(['robot', 'joint']).ngroups} ({rows['robot'].nunique()} robots, joint types "
        f"{', '.join(a.joint_types())})",
        f"dates         {len(when)}" + (f": {when[0]} to {when[-1]}" if when else " (no [experiment] date in the sidecars)"),
    ))]
    drift = [f"{'joint':<6} {'parameter':<22} {'fleet level':>14} {'drift per year':>26} {'relative':>20} "
             f"{'joints':>6} {'logs':>5}"]
    for d in a.drifts:
        name, unit = FLEET_LABELS.get(d.parameter, (d.parameter, ""))
        rel = f"{100 * d.relative:+.3f} +- {100 * d.relative_sd:.3f} %" if np.isfinite(d.relative) else "-"
        slope = _pm(d.slope, d.slope_sd, 4) if np.isfinite(d.slope) else "- (one date)"
        drift.append(f"{d.joint:<6} {name:<22} {_fmt(d.level):>14} {slope:>26} {rel:>20} {d.joints:>6} {d.logs:>5}")
    blocks.append(TextBlock("Drift over the dates (one slope per joint type, each joint its own level)", tuple(drift)))
    out = a.outliers
    lines = [f"{'robot':<10} {'joint':<6} {'parameter':<22} {'level':>24} {'fleet':>26} {'deviation':>10} "
             f"{'excess':>8} {'logs':>5}"]
    for c in out:
        name, _unit = FLEET_LABELS.get(c.parameter, (c.parameter, ""))
        lines.append(f"{c.robot:<10} {c.joint:<6} {name:<22} {_pm(c.level, c.level_sd):>24} "
                     f"{_pm(c.centre, c.spread):>26} {c.deviation:>+7.1f} sd {c.excess:>8.1f} {c.logs:>5}")
    if not out:
        lines.append("none")
    blocks.append(TextBlock(f"Outliers ({len(out)})", tuple(lines)))
    blocks.append(TextBlock("How outliers are found", (
        "Each joint's level (its mean over its logs after removing the fleet's drift, at the first date) is compared "
        "with the other joints of its type by the generalized extreme Studentized deviate test (false-alarm "
        f"probability {OUTLIER_ALPHA:g} per joint type and parameter). 'fleet' is the mean +- standard deviation of "
        "the joints the test did not single out, 'deviation' the joint's distance in those standard deviations. "
        f"A singled-out joint is flagged when it lies outside the fleet's band by more than {OUTLIER_Z:g} times its "
        "own standard uncertainty ('excess', in those uncertainties): a distance its own measurement noise could "
        "explain is not flagged. Joint types of fewer than 5 joints get no flags.",), wrap=True))
    if len(a.errors):
        blocks.append(TextBlock(f"Logs that failed ({len(a.errors)})",
                                tuple(f"{r.file}: {r.error}" for r in a.errors.itertuples())))
    prov = _provenance(inputs, command=list(command) if command is not None else None)
    blocks.append(TextBlock("Provenance", (f"tool        {prov['tool']} {prov['version']}", f"date        {prov['date']}",
                                           f"command     {prov['command']}",
                                           *[f"input       {i['file']}  sha256 {i['sha256']}" for i in prov["inputs"]])))
    pages = text_pages("Fleet report", blocks, figsize)
    for jt in a.joint_types():
        pages.append(Page(f"Joint {jt}: parameters over the dates and the fleet's distribution",
                          lambda jt=jt: fleet_joint_type(a, jt, figsize=figsize)[0]))
    flags = {(c.robot, c.joint, c.parameter) for c in out}
    params = [p for p in ("K", "D_M", "D_L", "coulomb_m") if p in a.parameters]
    table = [f"{'robot':<8} {'joint':<6} {'date':<11} " + " ".join(f"{p + ' +- 95 %':>25}" for p in params)
             + f" {'norm. cost':>10}"]
    for r in rows.sort_values(["joint", "robot", "year"], key=lambda col: col.astype(str)).itertuples():
        cells = []
        for p in params:
            v, sd = getattr(r, p), getattr(r, f"{p}_sd")
            mark = " *" if (r.robot, r.joint, p) in flags else "  "
            cells.append(f"{_fmt(v)} +- {_fmt(_Z95 * sd, 2)}{mark}".rjust(25))
        table.append(f"{str(r.robot):<8} {str(r.joint):<6} {str(r.date or '-'):<11} " + " ".join(cells)
                     + f" {_fmt(r.normalized_cost, 3):>10}")
    pages += text_pages("Per joint: the parameters at each date with their 95 % intervals (* flagged outlier)",
                        [TextBlock("Joints", tuple(table))], figsize)
    return pages


def write_fleet_report(path: str | Path, analysis, inputs: Sequence[str | Path] = (), command: Sequence[str] | None = None,
                       title: str = "Fleet report", figsize=PAGE_SIZE) -> Path:
    """Write the fleet report of a batch (:func:`sysid.fleet.analyse_fleet`) as a PDF, atomically.

    Pages: a summary (the fleet, the drift per joint type and parameter, the outliers, the logs
    that failed, provenance), one page per joint type (:func:`sysid.plots.fleet_joint_type`), and
    the per-joint table of the parameters with their 95 % intervals at each date.
    """
    pages = fleet_pages(analysis, inputs=inputs, command=command, figsize=figsize)
    return write_pages(path, pages, title, "Fleet of elastic joints: parameters over the dates, drift and outliers",
                       "system identification; two-mass model; fleet; drift; outliers")
