"""Figures of sysid.plots checked by structure (labels, lines, bands), not by pixels.

The inputs are real results: FRFs of the two-mass model with complex Gaussian noise of known
variance, fitted with sysid.frf_fit; a stiffness sweep analysed with sysid.stiffness_analysis.
"""

import dataclasses

import numpy as np

from sysid.params import dumps_params, loads_params
from sysid.twomass import fitted_frf
import pytest
from matplotlib.figure import Figure
from matplotlib.text import Text

from sysid.frf_data import FRFData
from sysid.frf_fit import fit_two_mass
from sysid.model import PAPER_TABLE1, frf as model_frf
from sysid.params import ParamFile
from sysid.plots import (
    bode_frf,
    model_response,
    fit_residuals,
    normalized_residuals,
    residual_band,
    stiffness_curve,
)
from sysid.stiffness_analysis import stiffness_from_arrays
from sysid.stiffness_models import three_segment_torque

OUTS = ("theta_m", "theta_l", "tau_s")
SMALL = (7.0, 5.0)


def noisy_frf(seed=0, nf=60, rel=0.02, periods=None, plant=PAPER_TABLE1.replace(delay=1e-4)):
    """Model FRF plus circular complex noise of std ``rel |G|``; with ``periods`` the covariance
    is the sample covariance of the mean over that many periods (dof = periods - 1)."""
    rng = np.random.default_rng(seed)
    f = np.geomspace(2.0, 400.0, nf)
    G0 = model_frf(plant, f, OUTS)
    sd = rel * np.abs(G0)
    if periods is None:
        G = G0 + sd * (rng.standard_normal(G0.shape) + 1j * rng.standard_normal(G0.shape)) / np.sqrt(2)
        cov = np.zeros((nf, 3, 3), complex)
        cov[:, np.arange(3), np.arange(3)] = sd**2
        dof = None
    else:
        per = sd * np.sqrt(periods) * (rng.standard_normal((periods, *G0.shape))
                                      + 1j * rng.standard_normal((periods, *G0.shape))) / np.sqrt(2)
        G = G0 + per.mean(axis=0)
        d = per - per.mean(axis=0)
        cov = np.einsum("pki,pkj->kij", d, d.conj()) / (periods - 1) / periods
        dof = periods - 1
    var = np.real(np.diagonal(cov, axis1=1, axis2=2)).copy()
    return FRFData(f=f, outputs=OUTS, G=G, cov=cov, dof=dof, noise_var=var, dist_var=0.1 * var,
                   sources=("synthetic.csv",), meta={"fs": 10000.0})


def sweep_result(seed=0):
    """A three-segment torsion sweep with hysteresis and sensor noise through the real analysis."""
    rng = np.random.default_rng(seed)
    dt, n = 1e-3, 12000
    t = np.arange(n) * dt
    dth = (4 * np.abs((t / 4.0) % 1 - 0.5) - 1) * 2.5e-3
    tau = three_segment_torque(dth, 1.3e4, 1.8e4, 2.5e4, 7.0, 25.0) + 0.5 * np.sign(np.gradient(dth)) \
        + 0.05 * rng.standard_normal(n)
    return stiffness_from_arrays([(dth + 1e-4, tau + 0.3, dt)], R=100.0)


@pytest.fixture(scope="module")
def fitted():
    frf = noisy_frf()
    return frf, fit_two_mass(frf, 1.0)


@pytest.fixture(scope="module")
def swept():
    return sweep_result()


def assert_labelled(fig):
    assert isinstance(fig, Figure)
    axes = fig.get_axes()
    assert axes
    assert fig.get_suptitle().strip()
    for ax in axes:
        assert ax.get_xlabel().strip(), f"axes {ax.get_title()!r} has no x label"
        assert ax.get_ylabel().strip(), f"axes {ax.get_title()!r} has no y label"
        assert ax.get_legend() is not None, f"axes {ax.get_title()!r} has no legend"
        for label in (ax.get_xlabel(), ax.get_ylabel()):
            assert "[" in label and "]" in label, f"label {label!r} names no unit"
    sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_text().strip()]
    assert min(sizes) >= 8.0


def test_bode_structure_and_model_curve(fitted):
    frf, fit = fitted
    fig, axes = bode_frf(frf, fit, figsize=SMALL)
    assert axes.shape == (2, 3)
    assert_labelled(fig)
    for j, out in enumerate(OUTS):
        mag = {ln.get_label(): ln for ln in axes[0, j].get_lines()}
        assert {"measured", "two-mass model", "noise level (std)", "distortion level (std)"} <= set(mag)
        assert mag["measured"].get_color() == "black" and mag["measured"].get_linestyle() == "-"
        assert mag["two-mass model"].get_linestyle() == "--"
        # the dashed curve is the fitted model itself as fitted (delay, lag, sampled-data model), in dB
        fm, ym = mag["two-mass model"].get_data()
        as_fitted = fitted_frf(fit.params, fm, (out,), lag=fit.lag, fs=fit.fs)[:, 0]
        np.testing.assert_allclose(ym, 20 * np.log10(np.abs(as_fitted)), rtol=1e-12)
        # the noise level is the measured noise std in dB
        _, yn = mag["noise level (std)"].get_data()
        np.testing.assert_allclose(yn, 10 * np.log10(frf.noise_var[:, j]), rtol=1e-12)
        # model phase on the branch of the measured phase: they agree within a few degrees
        ph = {ln.get_label(): ln for ln in axes[1, j].get_lines()}
        fmp, ymp = ph["two-mass model"].get_data()
        fme, yme = ph["measured"].get_data()
        assert np.max(np.abs(np.interp(fme, fmp, ymp) - yme)) < 10.0
        # and the drawn measured phase is the phase of G (up to whole turns)
        turns = (yme - np.degrees(np.angle(frf.G[:, j]))) / 360.0
        np.testing.assert_allclose(turns, np.round(turns), atol=1e-9)
    labels = [ln.get_label() for ln in axes[0, 0].get_lines()]
    assert any(lab.startswith("model resonance 40") for lab in labels)
    assert any(lab.startswith("model anti-resonance 20.4") for lab in labels)


def test_bode_without_model_draws_measured_only(fitted):
    frf, _ = fitted
    fig, axes = bode_frf(frf, None, outputs=("theta_l",), figsize=SMALL)
    assert axes.shape == (2, 1)
    assert_labelled(fig)
    assert "two-mass model" not in [ln.get_label() for ln in axes[0, 0].get_lines()]
    # data the input does not carry is named in the legend, not drawn
    bare = type(frf)(f=frf.f, outputs=frf.outputs, G=frf.G, cov=frf.cov)
    fig, axes = bode_frf(bare, None, figsize=SMALL)
    labels = [t.get_text() for t in axes[0, 0].get_legend().get_texts()]
    assert "noise level: not in the input" in labels and any(lab.startswith("distortion level: not in") for lab in labels)


@pytest.mark.parametrize("dof, ny", [(None, 1), (None, 3), (5, 1), (7, 3)])
def test_residual_band_matches_simulation(dof, ny):
    """The 95 % band of e^H C^-1 e against Monte Carlo of sample means and sample covariances."""
    rng = np.random.default_rng(3)
    n_mc = 40000
    if dof is None:
        e = (rng.standard_normal((n_mc, ny)) + 1j * rng.standard_normal((n_mc, ny))) / np.sqrt(2)
        q = np.sum(np.abs(e) ** 2, axis=1)
    else:
        P = dof + 1
        x = (rng.standard_normal((n_mc, P, ny)) + 1j * rng.standard_normal((n_mc, P, ny))) / np.sqrt(2)
        m = x.mean(axis=1)
        d = x - m[:, None, :]
        C = np.einsum("npi,npj->nij", d, d.conj()) / (P - 1) / P  # covariance of the mean
        q = np.real(np.einsum("ni,nij,nj->n", m.conj(), np.linalg.inv(C), m))
    lo, hi = residual_band(dof, ny)
    # binomial sd of a 2.5 % tail with 40000 draws is 0.08 %
    assert abs(np.mean(q < lo) - 0.025) < 0.004
    assert abs(np.mean(q > hi) - 0.025) < 0.004


def test_fit_residuals_panels_and_band(fitted):
    frf, fit = fitted
    fig, axes = fit_residuals(frf, fit, residual_check=fit.residual_check, figsize=SMALL)
    assert len(axes) == 4
    assert_labelled(fig)
    r = normalized_residuals(frf, fit)
    assert r.shape == (len(frf.f), 3)
    lo, hi = residual_band(None, 1)
    outside = np.mean((r < lo) | (r > hi))
    # 180 residuals of an adequate model: 5 % expected outside, binomial sd 1.6 %
    assert 0.005 < outside < 0.11
    # a wrong model (K 20 % off) leaves most residuals far above the band
    wrong = fit.params.replace(K=fit.params.K * 1.2)
    assert np.mean(normalized_residuals(frf, wrong) > hi) > 0.5


def test_stiffness_curve_from_result(swept):
    fig, axes = stiffness_curve(swept, K_fit=(1.3e4, 100.0), figsize=SMALL)
    assert len(axes) == 2
    assert_labelled(fig)
    left = [ln.get_label() for ln in axes[0].get_lines()]
    assert {"loading branch", "unloading branch", "mid-line curve"} <= set(left)
    assert sum("model" in lab for lab in left) == len(swept.alternatives)
    assert any("(chosen" in lab and swept.model.name in lab for lab in left)
    right = {ln.get_label(): ln for ln in axes[1].get_lines()}
    # the tangent curve is the result's, in mrad on x
    x, y = right[f"tangent stiffness ({swept.model.name})"].get_data()
    np.testing.assert_allclose(x, swept.curve["dtheta"].to_numpy() * 1e3)
    np.testing.assert_allclose(y, swept.curve["k_tangent"].to_numpy())
    assert len(axes[1].collections) == 2  # tangent and secant bands
    legend = [t.get_text() for t in axes[1].get_legend().get_texts()]
    assert "FRF fit 95 % interval" in legend and any(t.startswith("small-signal K") for t in legend)


def test_stiffness_curve_from_file_table(swept):
    table = ParamFile(R=100.0, tables={"stiffness": swept.to_table()}).tables["stiffness"]
    fig, axes = stiffness_curve(table, figsize=SMALL)
    assert_labelled(fig)
    assert "not stored" in fig.get_suptitle()
    names = [ln.get_label() for ln in axes[0].get_lines()]
    # models rebuilt from their coefficients (the spline has none to rebuild from)
    assert any(n.startswith("three-segment model") for n in names)
    x, y = axes[1].get_lines()[0].get_data()
    np.testing.assert_allclose(y, table["table"]["k"])


# --------------------------------------------------------------------------- evaluation figures
@pytest.fixture(scope="module")
def paper_eval():
    """The paper setting analysed by experiments.analysis, time responses by experiments.closedloop."""
    from experiments.analysis import default_grid
    from experiments.closedloop import disturbance_signal, linear_response
    from experiments.paper import PAPER_PLANT, paper_sweep
    from experiments.plots import variant_key

    variants = paper_sweep(f_hz=default_grid(1e-4, n=200))
    dl = disturbance_signal(6000, 1e4, 0.5, 1.0)
    responses = {variant_key(v): linear_response(PAPER_PLANT, v.spec, d_l=dl) for v in variants}
    return variants, responses


def test_kn_figure_structure(paper_eval):
    from experiments.plots import kn_figure

    variants, responses = paper_eval
    fig, ax = kn_figure(variants, 5.0, responses, figsize=SMALL)
    assert_labelled(fig)
    assert set(ax) == {"a_mag", "a_phase", "b_mag", "b_phase", "c"}
    labels = [ln.get_label() for ln in ax["a_mag"].get_lines()]
    assert labels[:3] == ["w/o DOB (Conv1)", "w/ ConvFlt DOB (Conv2), K_n = 5 K", "w/ PropFlt DOB (Prop)"]
    conv2 = next(v for v in variants if v.method == "conv2" and v.kn_ratio == 5.0)
    f, y = ax["b_mag"].get_lines()[1].get_data()
    np.testing.assert_allclose(y, 20 * np.log10(np.abs(conv2.ts_dl)))
    # panel (c) holds one time response per method, the response's own samples
    curves = [ln for ln in ax["c"].get_lines() if not ln.get_label().startswith("_")]
    assert len(curves) == 3
    t, ts = curves[1].get_data()
    truth = responses[("conv2", False, 5.0)]
    # drawn as its min/max envelope: samples of the response, its extremes kept
    idx = np.round(t / 1e-4).astype(int)
    np.testing.assert_array_equal(ts, truth.tau_s[idx])
    assert np.nanmax(ts) == np.nanmax(truth.tau_s) and np.nanmin(ts) == np.nanmin(truth.tau_s)
    assert ("UNSTABLE" in curves[1].get_label()) == truth.diverged


def test_kn_figure_without_time_responses_says_so(paper_eval):
    from experiments.plots import kn_figure

    variants, _ = paper_eval
    fig, ax = kn_figure(variants, 1.0, None, figsize=SMALL)
    assert_labelled(fig)
    assert any("holds no time responses" in t.get_text() for t in ax["c"].texts)


def test_time_figure_marks_divergence_and_envelope_keeps_peaks():
    from experiments.closedloop import Response
    from experiments.plots import time_figure
    from sysid.plots import envelope as _envelope

    t = np.arange(50000) * 1e-4
    y = np.sin(2 * np.pi * t) * np.exp(t)
    y[40000:] = np.nan
    resp = Response(t, y, y, True, np.inf, np.inf, slice(None))
    fig, axes = time_figure([("w/ ConvFlt DOB (Conv2), K_n = 5 K", resp)], figsize=SMALL)
    assert_labelled(fig)
    curves = [ln for ln in axes[0].get_lines() if not ln.get_label().startswith("_")]
    assert "UNSTABLE (diverged at 4 s)" in curves[0].get_label()
    te, ye = _envelope(t, y)
    assert len(te) <= 4100 and np.nanmax(ye) == np.nanmax(y) and np.nanmin(ye) == np.nanmin(y)
    assert np.all(np.diff(te) >= 0)


def test_twin_figure():
    from experiments.plots import twin_figure

    t = np.linspace(0, 1, 500)
    fig, axes = twin_figure(t, np.sin(t), np.sin(t) + 0.01, name="prop_5K.csv", figsize=SMALL)
    assert_labelled(fig)
    assert "RMS 0.01 N m" in axes[1].get_lines()[0].get_label()


def test_log_overview(tmp_path):
    import pandas as pd

    from sysid.logs import read_log
    from sysid.plots import log_overview

    n = 30000
    t = np.arange(n) * 1e-3
    frame = pd.DataFrame({"t": t, "tau_m": np.sin(t), "tau_s": np.cos(t), "theta_m": 100 * t, "theta_l": 0.9 * t})
    frame.to_csv(tmp_path / "a.csv", index=False)
    (tmp_path / "a.toml").write_text("[experiment]\nR = 100.0\n")
    frame[["t", "tau_m"]].to_csv(tmp_path / "b.csv", index=False)
    logs = [read_log(tmp_path / "a.csv"), read_log(tmp_path / "b.csv")]
    fig, axes = log_overview(logs, figsize=SMALL)
    assert axes.shape == (2, 2)
    assert_labelled(fig)
    angles = {ln.get_label(): ln for ln in axes[0, 1].get_lines()}
    x, y = angles["theta_m / R"].get_data()
    assert len(x) <= 4100 and y.max() == pytest.approx(t.max())  # load side, envelope keeps the end
    assert [ln.get_label() for ln in axes[1, 1].get_lines()] == ["no such signals in the log"]


def test_runaway_curves_keep_the_bounded_ones_readable():
    from experiments.closedloop import Response
    from experiments.plots import time_figure, twin_figure

    t = np.arange(5000) * 1e-4
    calm = 0.01 * np.sin(2 * np.pi * t)
    wild = calm * np.exp(40 * t)
    wild[3000:] = np.nan
    items = [("w/ PropFlt DOB (Prop)", Response(t, calm, calm, False, 0.01, 0.01, slice(None))),
             ("w/ ConvFlt DOB (Conv2)", Response(t, wild, wild, True, np.inf, np.inf, slice(None)))]
    fig, axes = time_figure(items, figsize=SMALL)
    lo, hi = axes[0].get_ylim()
    assert -0.05 < lo <= 0.0 and 0.01 < hi < 0.05  # the stable response (0 .. 0.01 N m) fills the axes
    fig, axes = twin_figure(t, calm, np.where(np.isnan(wild), 1e6, wild), figsize=SMALL)
    assert_labelled(fig)
    labels = [ln.get_label() for ln in axes[0].get_lines()]
    assert any("predicted T_S (runs away from" in lab for lab in labels)
    assert axes[0].get_ylim()[1] < 0.05


def test_model_from_a_parameter_file_is_the_model_as_fitted(fitted):
    """A report built from files draws the same model as one built from the fit (lag, ZOH model kept)."""
    frf, _ = fitted
    frf = dataclasses.replace(frf, meta={**frf.meta, "fs": 10000.0})  # sampled-data model
    fit = fit_two_mass(frf, 1.0, fix={"lag": 1e-4})  # and an actuator lag
    assert fit.fs == 10000.0 and fit.lag == 1e-4
    pf = loads_params(dumps_params(fit.to_paramfile({})))
    np.testing.assert_allclose(normalized_residuals(frf, pf), normalized_residuals(frf, fit), rtol=1e-9)
    np.testing.assert_allclose(model_response(pf)[1](frf.f, frf.outputs), fit.model(), rtol=1e-9)
