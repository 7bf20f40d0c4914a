"""The evaluation stage: replay logged experiments and compare the controllers (``sysid evaluate``).

:func:`evaluate_logs` takes closed-loop logs (already read, :class:`sysid.logs.Log`) and an
identified plant, and returns an :class:`Evaluation`:

* **replay** of each log through the controller its sidecar names
  (:mod:`experiments.replay`), with a diagnosis when it does not match;
* **disturbance** d_L recovered from each log with the identified load-side model;
* **variants**: every controller (Conv1, Conv2 at each K_n ratio, Prop, each with and
  without the motor-side DOB where defined) in closed loop with the identified plant: the
  linear analysis of :mod:`experiments.analysis` (poles, margins, bandwidth, frequency
  responses T_S_ref -> T_S and d_L -> T_S) and the time response to the log's disturbance
  (linear discrete loop, or the bench simulator with the identified K(dtheta) curve);
* **twin**: the prediction for the controller that actually ran set against the log.

:func:`evaluate_paper` runs the paper's setting without a log (Table 1, the documented gains of
:mod:`experiments.paper`, K_n in {0.2, 1, 5} K): the data of Figs. 10-12 (a, b, c), the Fig. 14
experiment on the paper bench (friction, delay, current loop, quantization, noise) and the
paper's qualitative claims checked in the frequency and the time domain.

Pure computation; the result keeps every array a report needs (no plotting here).
"""

from __future__ import annotations

import math
import os
from concurrent.futures import ThreadPoolExecutor
from contextlib import nullcontext
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np

from experiments import paper as _paper
from experiments.analysis import LoopAnalysis, analyze, default_grid
from experiments.closedloop import (
    Response,
    SineGrid,
    bench_response,
    disturbance_signal,
    linear_response,
    sine_response,
)
from experiments.controllers import ControllerSpec
from experiments.replay import (
    DisturbanceEstimate,
    ReplayResult,
    SineBasis,
    estimate_disturbance,
    fit_sine,
    replay,
    replay_inputs,
)
from sysid.errors import InputError
from sysid.model import TwoMassParams

if TYPE_CHECKING:  # the simulator is imported where a bench runs: the linear path does without it
    from sysid import simulator as sim

__all__ = [
    "DEFAULT_KN_RATIOS",
    "VariantResult",
    "TwinComparison",
    "LogEvaluation",
    "Claim",
    "Evaluation",
    "variant_specs",
    "evaluate_variants",
    "evaluate_logs",
    "evaluate_paper",
    "parse_kn_ratios",
    "curve_from_stiffness_table",
]

DEFAULT_KN_RATIOS = (0.2, 1.0, 5.0)
#: Records longer than this (100 s at 10 kHz) keep, of each variant's time response, only the
#: samples its figures draw (each block's min and max of the joint torque): the full responses
#: of a 600 s log would hold 96 MB per variant.
KEEP_SAMPLES = 1_000_000
#: From this many samples on, the variants' linear loops run side by side on the machine's cores.
PARALLEL_SAMPLES = 200_000


def parse_kn_ratios(text: str) -> tuple[float, ...]:
    """``"0.2,1,5"`` -> (0.2, 1.0, 5.0); an :class:`InputError` naming ``--kn-ratios`` otherwise."""
    out = []
    for part in str(text).split(","):
        part = part.strip()
        if not part:
            continue
        try:
            v = float(part)
        except ValueError:
            raise InputError(f"--kn-ratios {text!r}: {part!r} is not a number; expected e.g. 0.2,1,5") from None
        if not (math.isfinite(v) and v > 0):
            raise InputError(f"--kn-ratios {text!r}: {part!r} must be a finite number > 0")
        out.append(v)
    if not out:
        raise InputError(f"--kn-ratios {text!r}: expected at least one ratio, e.g. 0.2,1,5")
    return tuple(out)


# ------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class VariantResult:
    """One controller variant in closed loop with the plant.

    Attributes
    ----------
    analysis : LoopAnalysis
        Linear discrete analysis: poles, margins, bandwidth, ``f_hz``, ``ts_ref``, ``ts_dl``.
    response : Response
        Time response to the disturbance (and reference) of the evaluation.
    model : str
        ``"linear"`` (discrete linear loop) or ``"bench"`` (simulator with K(dtheta)).
    time_gain : float
        Amplitude of the joint torque's component at the disturbance frequency in the time
        response (sine fit over the response's window) over the disturbance amplitude [-]:
        the attenuation as the time response shows it (inf when diverged).
    """

    analysis: LoopAnalysis
    response: Response
    model: str = "linear"
    time_gain: float = math.nan

    @property
    def spec(self) -> ControllerSpec:
        return self.analysis.spec

    @property
    def method(self) -> str:
        return self.analysis.spec.method

    @property
    def motor_dob(self) -> bool:
        return self.analysis.spec.motor_dob

    @property
    def kn_ratio(self) -> float | None:
        return self.analysis.kn_ratio

    @property
    def label(self) -> str:
        name = {"conv1": "Conv1", "conv2": "Conv2", "prop": "Prop"}[self.method]
        if self.method == "conv2":
            name += f" (K_n = {self.kn_ratio:g} K)"
        if self.motor_dob:
            name += " + motor DOB"
        return name

    @property
    def attenuation_db(self) -> float:
        """20 log10 |T_S/d_L| at the disturbance frequency [dB]."""
        g = self.analysis.dl_to_ts_gain
        return 20.0 * math.log10(g) if g > 0 else -math.inf

    def to_json(self) -> dict:
        a = self.analysis
        return {
            "method": self.method,
            "motor_dob": self.motor_dob,
            "kn_ratio": self.kn_ratio,
            "K_n": a.spec.K_n if self.method == "conv2" else None,
            "stable": a.stable,
            "bandwidth_hz": a.bandwidth_hz,
            "dl_to_ts_gain": a.dl_to_ts_gain,
            "attenuation_db": self.attenuation_db,
            "dl_to_ts_gain_time": self.time_gain,
            "rms_tau_s": self.response.rms_tau_s,
            "peak_tau_s": self.response.peak_tau_s,
            "gain_margin_db": a.gain_margin_db,
            "phase_margin_deg": a.phase_margin_deg,
            "spectral_radius": a.spectral_radius,
            "diverged": self.response.diverged,
            "saturation": self.response.saturation,
            "time_unstable": self.response.unstable,
            "time_model": self.model,
        }


@dataclass(frozen=True, eq=False)
class TwinComparison:
    """The digital twin's prediction for the controller that ran, set against the log.

    Attributes
    ----------
    t : ndarray
        Time [s].
    predicted, logged : ndarray
        Joint torque predicted by the identified plant in closed loop with the reconstructed
        controller under the log's disturbance, and the logged sensor torque [N m].
    rms_error : float
        RMS of ``predicted - logged`` [N m].
    rms_error_centered : float
        The same after removing each signal's mean (the torque sensor's offset) [N m].
    rms_logged : float
        RMS of the logged torque about its mean [N m].
    rms_error_filtered, rms_logged_filtered : float
        The centered error and the logged RMS after the same zero-phase low-pass on both
        (``cutoff_hz``): the torque sensor's noise removed [N m].
    cutoff_hz : float
        Cut-off of that low-pass [Hz].
    phasor_predicted, phasor_logged : complex
        The joint torque's component at the disturbance frequency (sine fit,
        ``a sin + b cos`` as ``a + j b``) [N m]: robust to sensor noise.
    model : str
        ``"linear"`` or ``"bench"``.
    disturbance : str
        Which disturbance drove the twin: ``"logged d_l"`` or ``"fitted sine"``.
    """

    t: np.ndarray
    predicted: np.ndarray
    logged: np.ndarray
    rms_error: float
    rms_error_centered: float
    rms_logged: float
    rms_error_filtered: float
    rms_logged_filtered: float
    cutoff_hz: float
    model: str
    disturbance: str
    phasor_predicted: complex = complex("nan")
    phasor_logged: complex = complex("nan")

    @property
    def phasor_error(self) -> float:
        """|predicted - logged| / |logged| of the components at the disturbance frequency [-]."""
        return abs(self.phasor_predicted - self.phasor_logged) / abs(self.phasor_logged) if self.phasor_logged else math.inf

    @property
    def relative_error(self) -> float:
        """``rms_error_filtered / rms_logged_filtered`` [-] (sensor noise and offset removed)."""
        return self.rms_error_filtered / self.rms_logged_filtered if self.rms_logged_filtered > 0 else math.inf

    def to_json(self) -> dict:
        return {
            "rms_error": self.rms_error,
            "rms_error_centered": self.rms_error_centered,
            "rms_logged": self.rms_logged,
            "rms_error_filtered": self.rms_error_filtered,
            "rms_logged_filtered": self.rms_logged_filtered,
            "cutoff_hz": self.cutoff_hz,
            "relative_error": self.relative_error,
            "amplitude_predicted": abs(self.phasor_predicted),
            "amplitude_logged": abs(self.phasor_logged),
            "phasor_error": self.phasor_error,
            "model": self.model,
            "disturbance": self.disturbance,
        }


@dataclass(frozen=True, eq=False)
class LogEvaluation:
    """Everything the evaluation found in one log."""

    name: str
    spec: ControllerSpec
    replay: ReplayResult
    disturbance: DisturbanceEstimate | None
    twin: TwinComparison | None
    disturbance_hz: float
    disturbance_amplitude: float
    disturbance_source: str

    def to_json(self) -> dict:
        out = {
            "log": self.name,
            "controller": self.spec.label,
            "disturbance_hz": self.disturbance_hz,
            "disturbance_amplitude": self.disturbance_amplitude,
            "disturbance_source": self.disturbance_source,
            "replay": self.replay.to_json(),
        }
        if self.disturbance is not None:
            out["disturbance_estimate"] = self.disturbance.to_json()
        if self.twin is not None:
            out["twin"] = self.twin.to_json()
        return out


@dataclass(frozen=True)
class Claim:
    """One of the paper's qualitative results, checked here."""

    claim: str
    holds: bool
    detail: str
    domain: str = "frequency"

    def to_json(self) -> dict:
        return {"claim": self.claim, "holds": self.holds, "detail": self.detail, "domain": self.domain}


@dataclass(frozen=True, eq=False)
class Evaluation:
    """Result of ``sysid evaluate``.

    Attributes
    ----------
    scenario : str
        ``"logs"`` or ``"paper"``.
    plant : TwoMassParams
        The plant the variants ran with (identified or Table 1).
    base : ControllerSpec
        Sample time, delay, PID, Q and nominal parameters shared by the variants.
    disturbance_hz, disturbance_amplitude : float
        The sinusoidal load disturbance of the time responses [Hz, N m].
    kn_ratios : tuple of float
        K_n / K of the Conv2 variants.
    logs : tuple of LogEvaluation
    variants : tuple of VariantResult
    bench : tuple of VariantResult
        Paper scenario: the Fig. 14 experiment (motor-side DOB on Conv1 and Prop, Conv2 at
        K_n = 5 K) on the paper bench simulator; empty otherwise.
    claims : tuple of Claim
        The paper's qualitative results (when the ratios 0.2, 1, 5 are evaluated).
    stiffness : str or None
        The K(dtheta) curve the time responses used, if any.
    notes : tuple of str
    conventions : tuple of str
        The logs' convention remarks.
    """

    scenario: str
    plant: TwoMassParams
    base: ControllerSpec
    disturbance_hz: float
    disturbance_amplitude: float
    kn_ratios: tuple
    logs: tuple = ()
    variants: tuple = ()
    bench: tuple = ()
    claims: tuple = ()
    stiffness: str | None = None
    notes: tuple = ()
    #: the logs' convention remarks (signs, gear ratio, units; :func:`sysid.conventions.logs_notes`),
    #: which the command prints as warnings (not part of :meth:`to_dict`)
    conventions: tuple = ()

    @property
    def replays(self) -> tuple:
        return tuple(le.replay for le in self.logs)

    def variant(self, method: str, motor_dob: bool = False, kn_ratio: float | None = None) -> VariantResult:
        """The variant with these settings (``kn_ratio`` only for conv2)."""
        for v in self.variants:
            if v.method == method and v.motor_dob == motor_dob and (
                method != "conv2" or (kn_ratio is not None and math.isclose(v.kn_ratio, kn_ratio))
            ):
                return v
        raise KeyError(f"no variant {method} motor_dob={motor_dob} kn_ratio={kn_ratio}")

    def figure(self, kn_ratio: float, motor_dob: bool = False) -> tuple[VariantResult, ...]:
        """(Conv1, Conv2 at ``kn_ratio``, Prop): the curves of one of Figs. 10-12."""
        return (
            self.variant("conv1", motor_dob),
            self.variant("conv2", False, kn_ratio),
            self.variant("prop", motor_dob),
        )

    def to_json(self) -> dict:
        p = self.plant
        out = {
            "scenario": self.scenario,
            "disturbance_hz": self.disturbance_hz,
            "disturbance_amplitude": self.disturbance_amplitude,
            "replay": [le.replay.to_json() for le in self.logs],
            "variants": [v.to_json() for v in self.variants],
            "plant": {"J_M": p.J_M, "J_L": p.J_L, "D_M": p.D_M, "D_L": p.D_L, "K": p.K, "R": p.R},
            "controller": self.base.to_table(),
            "kn_ratios": list(self.kn_ratios),
            "logs": [le.to_json() for le in self.logs],
            "claims": [c.to_json() for c in self.claims],
            "stiffness": self.stiffness,
            "notes": list(self.notes),
        }
        if self.bench:
            out["bench"] = [v.to_json() for v in self.bench]
        return out

    def to_dict(self) -> dict:
        """The object ``sysid evaluate --json`` prints (the same as :meth:`to_json`)."""
        return self.to_json()

    def plot(self, kn_ratio: float | None = None, motor_dob: bool = False, **kwargs):
        """The paper's Figs. 10-12 for one K_n / K ratio (default: the first evaluated).

        Delegates to :func:`experiments.plots.kn_figure`; returns ``(fig, axes)``.
        """
        from experiments.plots import kn_figure, variant_key

        if kn_ratio is None:
            kn_ratio = self.kn_ratios[0]
        responses = {variant_key(v.analysis): v.response for v in self.variants}
        return kn_figure([v.analysis for v in self.variants], kn_ratio, responses, motor_dob=motor_dob,
                         disturbance_hz=self.disturbance_hz, **kwargs)

    def table(self) -> str:
        """A human-readable summary (for stderr)."""
        lines = []
        if self.logs:
            width = max(len("method"), *(len(le.spec.label) for le in self.logs)) + 2
            lines.append(f"replay{'':32s}{'method':<{width}s}rms resid   max resid  verdict")
            for le in self.logs:
                r = le.replay
                verdict = "match" if r.match else "MISMATCH"
                lines.append(
                    f"  {le.name[:36]:<36s}{le.spec.label:<{width}s}{r.rms_residual:9.3g}  {r.max_residual:10.3g}  {verdict}"
                )
                if r.diagnosis is not None:
                    lines.append(f"    -> {r.diagnosis.message}")
                if le.disturbance is not None:
                    d = le.disturbance
                    cmp = (
                        ""
                        if d.relative_error is None
                        else f", vs logged d_l: rms error {100 * d.relative_error:.2g} %"
                        f" ({100 * d.rms_error_centered / d.rms_logged:.2g} % without the mean: sensor offset)"
                    )
                    lines.append(
                        f"    d_L recovered: {d.amplitude:.4g} N m at {d.freq_hz:.4g} Hz{cmp}"
                    )
                if le.twin is not None and not math.isfinite(le.twin.rms_error_filtered):
                    lines.append(
                        "    twin (linear): the prediction diverges: the identified plant with this controller is an "
                        "unstable linear loop (the bench's torque limit and friction keep the log bounded)"
                    )
                elif le.twin is not None:
                    tw = le.twin
                    lines.append(
                        f"    twin ({tw.model}): predicted vs logged tau_s below {tw.cutoff_hz:g} Hz: rms error "
                        f"{tw.rms_error_filtered:.3g} N m = {100 * tw.relative_error:.3g} % of {tw.rms_logged_filtered:.3g} N m "
                        f"(raw, with sensor noise and offset: {tw.rms_error:.3g} N m); at {le.disturbance_hz:g} Hz: "
                        f"{abs(tw.phasor_predicted):.3g} vs {abs(tw.phasor_logged):.3g} N m, "
                        f"error {100 * tw.phasor_error:.3g} %"
                    )
        lines.append(
            f"variants at d_L = {self.disturbance_amplitude:.4g} N m, {self.disturbance_hz:.4g} Hz "
            f"(plant K = {self.plant.K:.5g} N m/rad{', curve ' + self.stiffness if self.stiffness else ''})"
        )
        lines.append(
            "  variant                        stable  BW [Hz]  |TS/dL|   (time)     rms TS     peak TS    GM [dB]  PM [deg]"
        )
        for v in self.variants + self.bench:
            j = v.to_json()
            tag = " [bench]" if v in self.bench else ""
            lines.append(
                f"  {(v.label + tag)[:30]:<30s} {'yes' if j['stable'] else 'NO ':<6s} {j['bandwidth_hz']:8.3g} "
                f"{j['dl_to_ts_gain']:9.3g} {j['dl_to_ts_gain_time']:9.3g} {j['rms_tau_s']:10.3g} {j['peak_tau_s']:10.3g} "
                f"{j['gain_margin_db']:8.3g} {j['phase_margin_deg']:8.3g}"
            )
        if self.claims:
            lines.append("paper's qualitative results")
            for c in self.claims:
                lines.append(f"  [{'holds' if c.holds else 'DOES NOT HOLD'}] {c.claim} ({c.domain}): {c.detail}")
        for n in self.notes:
            lines.append(f"note: {n}")
        return "\n".join(lines)


# ------------------------------------------------------------------ variants
def _basis(t: np.ndarray, freq_hz: float, basis: SineBasis | None) -> SineBasis:
    """``basis`` when it is that of ``t`` at ``freq_hz``, else a new one."""
    if basis is not None and basis.freq_hz == float(freq_hz) and (basis.t is t or np.array_equal(basis.t, t)):
        return basis
    return SineBasis(t, freq_hz)


def _time_gain(resp: Response, freq_hz: float, amplitude: float, basis: SineBasis | None = None):
    """``(|T_S| at freq_hz in a time response over the disturbance amplitude [-], the sine basis
    used)``; ``basis`` is reused when it is that of the response's window at ``freq_hz``."""
    if resp.diverged:
        return math.inf, basis
    if not amplitude:
        return math.nan, basis
    t, y = resp.t[resp.window], resp.tau_s[resp.window]
    if len(t) < 16:
        return math.nan, basis
    basis = _basis(t, freq_hz, basis)
    return fit_sine(t, y, freq_hz, basis=basis)[1] / abs(amplitude), basis


def variant_specs(base: ControllerSpec, plant: TwoMassParams, kn_ratios: Sequence[float]) -> list[tuple[ControllerSpec, float | None]]:
    """Conv1, Conv1 + motor DOB, Conv2 at each ratio (K_n = ratio * plant.K), Prop, Prop + motor DOB."""
    out: list[tuple[ControllerSpec, float | None]] = []
    for method in ("conv1", "conv2", "prop"):
        if method == "conv2":
            for r in kn_ratios:
                out.append((base.replace(method="conv2", motor_dob=False, K_n=float(r) * plant.K), float(r)))
        else:
            for dob in (False, True):
                out.append((base.replace(method=method, motor_dob=dob), None))
    return out


def evaluate_variants(
    plant: TwoMassParams,
    base: ControllerSpec,
    kn_ratios: Sequence[float],
    d_l: np.ndarray,
    disturbance_hz: float,
    tau_ref: np.ndarray | None = None,
    bench: sim.BenchConfig | None = None,
    f_hz: np.ndarray | None = None,
    window: slice = slice(None),
    amplitude: float | None = None,
    sine_basis: SineBasis | None = None,
    keep_samples: int | None = None,
    sine_grid: SineGrid | None = None,
) -> tuple[VariantResult, ...]:
    """Every variant with ``plant``: linear analysis plus the time response to ``d_l``.

    Parameters
    ----------
    plant : TwoMassParams
        Plant of the analysis (linear K) and of the linear time response.
    base : ControllerSpec
        Shared settings (sample time, delay, PID, Q, nominal).
    kn_ratios : sequence of float
        K_n / plant.K for Conv2.
    d_l : ndarray
        Load disturbance per sample [N m].
    disturbance_hz : float
        Frequency of ``dl_to_ts_gain`` [Hz].
    tau_ref : ndarray, optional
        Joint torque reference per sample [N m] (0 when absent).
    bench : BenchConfig, optional
        When given, time responses come from this bench (e.g. with a K(dtheta) curve).
    f_hz : ndarray, optional
        Frequency grid of the stored responses [Hz] (default that of the analysis; margins
        and bandwidth are refined between grid points, so a coarser grid loses little).
    window : slice
        Samples over which RMS and peak joint torque are taken.
    amplitude : float, optional
        Amplitude of the sinusoidal disturbance [N m] for ``time_gain`` (default: max |d_l|).
    sine_basis : SineBasis, optional
        The sines of the responses' window at ``disturbance_hz``, when the caller has them (the
        time gains' sine fits share one basis).
    keep_samples : int, optional
        Responses longer than this keep only the samples their figures draw
        (:meth:`~experiments.closedloop.Response.for_figures`), once their figures are taken.
    sine_grid : SineGrid, optional
        ``d_l`` is ``sine_grid.signal(amplitude)`` (then ``d_l`` may be None): the linear loops
        without a reference run by :func:`~experiments.closedloop.sine_response` (the recursion
        through the start transient, the loop's steady state after it).
    """
    if sine_grid is not None and d_l is None:
        if amplitude is None:
            raise ValueError("evaluate_variants: a sine_grid needs its amplitude")
        n_d = sine_grid.n
    else:
        n_d = len(d_l)
    amp = float(np.max(np.abs(d_l))) if amplitude is None and n_d else (amplitude or 0.0)
    f = default_grid(base.sample_time) if f_hz is None else f_hz
    out = []
    basis = sine_basis
    specs = variant_specs(base, plant, kn_ratios)
    model = "linear" if bench is None else "bench"
    parallel = bench is None and n_d >= PARALLEL_SAMPLES
    if bench is None and tau_ref is None and sine_grid is not None:
        # a few transients' worth of recursion each: one after the other, holding one record at a time
        run = lambda spec: sine_response(plant, spec, amp, sine_grid, window=window)  # noqa: E731
        parallel = False
    else:
        if d_l is None:
            d_l = sine_grid.signal(amp)
        if bench is None:
            run = lambda spec: linear_response(plant, spec, tau_ref, d_l, window=window)  # noqa: E731
        else:
            run = lambda spec: bench_response(bench, spec, tau_ref, d_l, window=window)  # noqa: E731
    workers = min(len(specs), os.cpu_count() or 1) if parallel else 1
    with ThreadPoolExecutor(workers) if workers > 1 else nullcontext() as pool:
        # the linear loops' runs release the GIL: on a long record they run side by side, in order
        runs = [pool.submit(run, spec) for spec, _ in specs] if pool is not None else None
        for i, (spec, ratio) in enumerate(specs):
            a = analyze(plant, spec, f, disturbance_hz, kn_ratio=ratio)
            resp = runs[i].result() if runs is not None else run(spec)
            if runs is not None:
                runs[i] = None
            gain, basis = _time_gain(resp, disturbance_hz, amp, basis)
            if keep_samples is not None and len(resp.t) > keep_samples:
                resp = resp.for_figures()
            out.append(VariantResult(a, resp, model, gain))
    return tuple(out)


def _time_claims(variants: Sequence[VariantResult], d_l: np.ndarray, bench: Sequence[VariantResult] = ()) -> list[Claim]:
    """The paper's claims on the time responses to the 1 Hz disturbance ``d_l`` [N m] (Figs. 10-12 c, 14)."""
    pick = {}
    for v in variants:
        if not v.motor_dob:
            pick[(v.method, v.kn_ratio)] = v
    need = [("conv1", None), ("prop", None)] + [("conv2", r) for r in (0.2, 1.0, 5.0)]
    if not all(k in pick for k in need):
        return []
    rms = {k: pick[k].response.rms_tau_s for k in need}
    prop = pick[("prop", None)]
    others = [
        linear_response(
            prop.analysis.plant, prop.spec.replace(K_n=r * prop.analysis.plant.K), None, d_l, window=prop.response.window
        ).rms_tau_s
        for r in (0.2, 5.0)
    ]
    c1, pr = rms[("conv1", None)], rms[("prop", None)]
    c2 = {r: rms[("conv2", r)] for r in (0.2, 1.0, 5.0)}
    out = [
        Claim(
            "K_n = K: Conv2 and Prop suppress the 1 Hz load disturbance alike",
            abs(c2[1.0] / pr - 1.0) < 0.1,
            f"rms T_S conv2 {c2[1.0]:.4g} N m, prop {pr:.4g} N m",
            "time",
        ),
        Claim(
            "K_n = K: both far better than Conv1",
            3.0 * c2[1.0] < c1 and 3.0 * pr < c1,
            f"rms T_S conv1 {c1:.4g} N m = {c1 / c2[1.0]:.2f} x conv2, {c1 / pr:.2f} x prop",
            "time",
        ),
        Claim(
            "Prop does not change with K_n",
            all(o == pr for o in others),
            f"rms T_S of Prop built with K_n = 0.2 K, K, 5 K: {others[0]:.6g}, {pr:.6g}, {others[1]:.6g} N m",
            "time",
        ),
        Claim(
            "K_n = 0.2 K: Conv2's suppression degrades",
            c2[0.2] > c2[1.0],
            f"rms T_S {c2[0.2]:.4g} N m vs {c2[1.0]:.4g} N m at K_n = K",
            "time",
        ),
        Claim(
            "K_n = 5 K: Conv2's time response is unstable (Fig. 12c)",
            pick[("conv2", 5.0)].response.diverged,
            (
                "diverged in the linear discrete loop"
                if pick[("conv2", 5.0)].response.diverged
                else f"bounded: rms T_S {c2[5.0]:.4g} N m vs {c2[1.0]:.4g} N m at K_n = K"
            )
            + f" (closed-loop spectral radius {pick[('conv2', 5.0)].analysis.spectral_radius:.4f})",
            "time",
        ),
    ]
    for v in bench:
        if v.method == "conv2":
            out.append(
                Claim(
                    f"K_n = {v.kn_ratio:g} K: Conv2 goes unstable in the experiment (Fig. 14)",
                    v.response.unstable,
                    (
                        "diverged on the paper bench (friction, delay, current loop, quantization, noise)"
                        if v.response.diverged
                        else f"limit cycle at the bench's drive torque limit: the command exceeds it in "
                        f"{100 * v.response.saturation:.0f} % of the samples"
                        if v.response.unstable
                        else f"stays bounded on the paper bench (friction, delay, current loop, quantization, noise): "
                        f"peak T_S {v.response.peak_tau_s:.3g} N m"
                    ),
                    "bench",
                )
            )
    return out


# ------------------------------------------------------------------ paper scenario
def evaluate_paper(
    kn_ratios: Sequence[float] = _paper.PAPER_KN_RATIOS,
    duration: float = 3.0,
    amplitude: float = 0.5,
    freq_hz: float = _paper.PAPER_DISTURBANCE_HZ,
    with_bench: bool = True,
    seed: int = 0,
    settle: float = 1.0,
    pid=None,
) -> Evaluation:
    """The paper's setting without a log (``sysid evaluate --scenario paper``).

    Table 1 plant, the documented gains and sample time of :mod:`experiments.paper`,
    tau_Q = 0.02 s. Time responses: joint torque 0 N m control under
    ``amplitude sin(2 pi freq_hz t)`` for ``duration`` s in the linear discrete loop
    (Figs. 10-12 c) and, with ``with_bench``, the Fig. 14 experiment (motor-side DOB on
    Conv1 and Prop, Conv2 at the largest ratio) on the paper bench simulator.
    RMS and peak joint torque are taken after ``settle`` s (the start transient of the
    integrators and Q filters left out). ``pid`` (a :class:`PIDGains`) replaces the
    documented gains, e.g. :data:`experiments.paper.HIGH_MARGIN_PID`.
    """
    from sysid import simulator as sim

    plant = _paper.PAPER_PLANT
    base = _paper.paper_spec("conv1", False, 1.0)
    if pid is not None:
        base = base.replace(pid=pid)
    fs = 1.0 / base.sample_time
    n = int(round(duration * fs))
    d = disturbance_signal(n, fs, amplitude, freq_hz)
    window = slice(min(int(round(settle * fs)), n - 1), None)
    variants = evaluate_variants(plant, base, kn_ratios, d, freq_hz, window=window, amplitude=amplitude)
    bench_runs: list[VariantResult] = []
    if with_bench:
        # the sensor offset is left out: the torque loops would hold the true torque at minus the
        # offset, which hides the disturbance response the figure compares
        cfg = sim.paper_bench(fs=fs, seed=seed).replace(delay_samples=base.delay_samples, tau_s_offset=0.0)
        f = default_grid(base.sample_time)
        top = max(kn_ratios)
        for spec, ratio in (
            (base.replace(method="conv1", motor_dob=True), None),
            (base.replace(method="conv2", motor_dob=False, K_n=top * plant.K), top),
            (base.replace(method="prop", motor_dob=True), None),
        ):
            a = analyze(plant, spec, f, freq_hz, kn_ratio=ratio)
            resp = bench_response(cfg, spec, None, d, window=window)
            bench_runs.append(VariantResult(a, resp, "bench", _time_gain(resp, freq_hz, amplitude)[0]))
    claims = [Claim(c.claim, c.holds, c.detail, "frequency") for c in _paper_claims(variants, kn_ratios)]
    claims += _time_claims(variants, d, bench_runs)
    return Evaluation(
        scenario="paper",
        plant=plant,
        base=base,
        disturbance_hz=float(freq_hz),
        disturbance_amplitude=float(amplitude),
        kn_ratios=tuple(float(r) for r in kn_ratios),
        variants=variants,
        bench=tuple(bench_runs),
        claims=tuple(claims),
        notes=(
            "paper setting: Table 1 plant, gains of experiments/paper.py"
            + ("; the [bench] rows (Fig. 14) ran on the paper bench simulator without the sensor offset" if with_bench else ""),
            f"rms_tau_s and peak_tau_s over t >= {settle:g} s of {duration:g} s",
        ),
    )


def _paper_claims(variants: Sequence[VariantResult], kn_ratios) -> tuple:
    if not all(any(math.isclose(r, k) for r in kn_ratios) for k in (0.2, 1.0, 5.0)):
        return ()
    results = tuple(
        v.analysis for v in variants if not v.motor_dob and (v.method != "conv2" or v.kn_ratio in (0.2, 1.0, 5.0))
    )
    return _paper.qualitative_checks(results)


# ------------------------------------------------------------------ logs
def curve_from_stiffness_table(table: dict, where: str = "[stiffness]") -> sim.StiffnessCurve:
    """A simulator curve from a parameter file's ``[stiffness]`` table.

    Uses the fitted model's coefficients (``linear`` k, ``cubic`` k1 k3,
    ``three-segment`` K1 K2 K3 T1 T2); for any other model (e.g. ``spline``) a cubic is
    fitted by least squares to the table's ``dtheta``/``tau`` points.
    """
    from sysid import simulator as sim

    if not isinstance(table, dict):
        raise InputError(f"{where}: expected a table")
    model = table.get("model", table.get("selected"))
    coef = table.get("coefficients", {})
    if isinstance(model, dict):  # {name = ..., coefficients = {...}}
        coef = model.get("coefficients", coef)
        model = model.get("name")
    coef = coef if isinstance(coef, dict) else {}
    try:
        if model == "linear" and ("k" in coef or "K" in coef):
            return sim.StiffnessCurve.linear(float(coef.get("k", coef.get("K"))))
        if model == "cubic" and {"k1", "k3"} <= set(coef):
            return sim.StiffnessCurve.cubic(float(coef["k1"]), float(coef["k3"]))
        if model == "three-segment" and {"K1", "K2", "K3", "T1", "T2"} <= set(coef):
            return sim.StiffnessCurve.three_segment(*(float(coef[k]) for k in ("T1", "T2", "K1", "K2", "K3")))
    except (TypeError, ValueError) as exc:
        raise InputError(f"{where}: coefficients of model {model!r} are not valid ({exc})") from None
    pts = table.get("table", table)
    u = pts.get("dtheta") if isinstance(pts, dict) else None
    y = pts.get("tau") if isinstance(pts, dict) else None
    if u is None or y is None or len(u) != len(y) or len(u) < 3:
        raise InputError(
            f"{where}: expected model coefficients (linear K, cubic k1 k3, three-segment K1 K2 K3 T1 T2) "
            "or dtheta/tau lists of equal length"
        )
    u = np.asarray(u, dtype=float)
    y = np.asarray(y, dtype=float)
    M = np.column_stack([u, u**3])
    (k1, k3), *_ = np.linalg.lstsq(M, y, rcond=None)
    if k1 <= 0:
        raise InputError(f"{where}: the dtheta/tau table does not describe a stiffening spring (slope {k1:g})")
    return sim.StiffnessCurve.cubic(float(k1), float(max(k3, 0.0)))


def _log_name(log) -> str:
    return getattr(log, "path", None).name if getattr(log, "path", None) is not None else "log"


def _disturbance_of(log, est: DisturbanceEstimate | None) -> tuple[float, float, float, str]:
    """(freq_hz, amplitude, phase, source) from the sidecar's [disturbance], else the estimate."""
    t = log.table("disturbance")
    if t.get("kind", "sine") == "sine" and "freq_hz" in t and "amplitude" in t:
        try:
            return float(t["freq_hz"]), float(t["amplitude"]), float(t.get("phase", 0.0)), "sidecar"
        except (TypeError, ValueError):
            raise InputError(f"{_log_name(log)}: [disturbance] freq_hz/amplitude/phase must be numbers") from None
    if est is not None and est.freq_hz > 0:
        return est.freq_hz, est.amplitude, est.phase, "estimated"
    raise InputError(
        f"{_log_name(log)}: no [disturbance] table in the sidecar and no disturbance could be estimated; "
        "give --params with J_L and D_L"
    )


#: Relative difference between the controller's sample time and the log's clock above which the
#: replay is refused (a log written at another rate than the controller ran).
SAMPLE_TIME_TOLERANCE = 0.01


def evaluate_logs(
    logs: Sequence,
    plant: TwoMassParams,
    kn_ratios: Sequence[float] = DEFAULT_KN_RATIOS,
    curve: sim.StiffnessCurve | None = None,
    curve_name: str | None = None,
    dl_cutoff_hz: float = 30.0,
    diagnose: bool = True,
    progress=None,
) -> Evaluation:
    """Evaluate closed-loop logs with an identified plant.

    Parameters
    ----------
    logs : sequence of sysid.logs.Log
        Closed-loop logs whose sidecars have a ``[controller]`` table (docs/controllers.md).
    plant : TwoMassParams
        The identified plant (``--params``).
    kn_ratios : sequence of float
        K_n / K of the Conv2 variants.
    curve : sysid.simulator.StiffnessCurve, optional
        Identified K(dtheta) (``--stiffness``); the time responses then run on the bench
        simulator with this curve (otherwise on the linear discrete loop).
    curve_name : str, optional
        How to name the curve in the result.
    dl_cutoff_hz : float
        Low-pass of the d_L recovery [Hz].
    diagnose : bool
        Diagnose replays that do not match.
    progress : callable, optional
        ``progress(n)`` called as work advances (one unit per log and per variant).
    """
    if not logs:
        raise InputError("evaluate: give at least one log, or --scenario paper")
    tick = progress or (lambda n=1: None)
    evals = []
    first = None
    basis = None  # the sines at the disturbance frequency on the first log's time grid
    for log in logs:
        name = _log_name(log)
        table = log.table("controller")
        if not table:
            raise InputError(f"{name}: the sidecar has no [controller] table (docs/controllers.md); the replay needs it")
        spec = ControllerSpec.from_table(table, where=f"{name} sidecar")
        if abs(spec.sample_time / log.dt - 1.0) > SAMPLE_TIME_TOLERANCE:
            raise InputError(
                f"{name} sidecar [controller] sample_time: {spec.sample_time:g} s, but the log's clock runs at "
                f"{log.dt:.6g} s ({1.0 / log.dt:.6g} Hz); the replay steps the controller once per logged sample: "
                "expected the controller's own sample time"
            )
        if first is None:
            first = (log, spec)
        x = replay_inputs(log.data, log.dt, name, present=log.present)
        resolution = log.table("experiment").get("log_resolution")
        rep = replay(spec, x, name, diagnose_mismatch=diagnose, resolution=resolution)
        est = None
        if log.has("tau_s", "theta_l"):
            d_logged = log.signal("d_l") if log.has("d_l") else None
            est = estimate_disturbance(
                log.signal("t"), log.signal("tau_s"), log.signal("theta_l"), plant.J_L, plant.D_L,
                d_logged, cutoff_hz=dl_cutoff_hz,
            )
        f_d, amp, phase, source = _disturbance_of(log, est)
        n = len(x)
        if log.has("d_l"):
            d_twin, d_src = log.signal("d_l"), "logged d_l"
        else:
            d_twin, d_src = disturbance_signal(n, 1.0 / spec.sample_time, amp, f_d, phase), "fitted sine"
        ref = x.tau_ref if np.any(x.tau_ref) else None
        if curve is None:
            resp = linear_response(plant, spec, ref, d_twin)
            model = "linear"
        else:
            cfg = _twin_bench(plant, curve, spec)
            resp = bench_response(cfg, spec, ref, d_twin)
            model = "bench"
        logged = x.tau_s
        pred = resp.tau_s
        err = pred - logged
        ok = np.isfinite(err) & log.present  # dropped samples' slots hold interpolated values: not compared
        any_ok = bool(ok.any())
        if ok.all():  # the same numbers without the copies of the record that indexing by ok makes
            ok = slice(None)
        rms_err = float(np.sqrt(np.mean(err[ok] ** 2))) if any_ok else math.inf
        p_ok, l_ok = pred[ok], logged[ok]
        centered = (p_ok - p_ok.mean()) - (l_ok - l_ok.mean())
        del p_ok, l_ok
        rms_c = float(np.sqrt(np.mean(centered**2))) if any_ok else math.inf
        if not np.isfinite(err).all():
            rms_err = rms_c = math.inf
        rms_logged = float(np.std(logged))
        rms_f, rms_lf = _filtered_error(pred, logged, 1.0 / log.dt, dl_cutoff_hz)
        basis = _basis(resp.t, f_d, basis) if f_d > 0 else basis
        twin = TwinComparison(
            resp.t, pred, logged, rms_err, rms_c, rms_logged, rms_f, rms_lf, dl_cutoff_hz, model, d_src,
            _phasor(resp.t, pred, f_d, basis), _phasor(resp.t, logged, f_d, basis),
        )
        evals.append(LogEvaluation(name, spec, rep, est, twin, f_d, amp, source))
        del resp, err, ok, centered, d_twin  # the whole-record temporaries (the twin keeps what it needs)
        tick(1)
    log0, spec0 = first
    le0 = evals[0]
    n0 = len(log0.data)
    fs0 = 1.0 / spec0.sample_time
    bench = _twin_bench(plant, curve, spec0) if curve is not None else None
    if bench is None and n0 >= PARALLEL_SAMPLES:  # the linear loops' steady state after their transient
        grid = SineGrid(n0, fs0, le0.disturbance_hz)
        d0 = None
    else:
        grid = None
        d0 = disturbance_signal(n0, fs0, le0.disturbance_amplitude, le0.disturbance_hz)
    variants = evaluate_variants(
        plant, spec0, kn_ratios, d0, le0.disturbance_hz, bench=bench, amplitude=le0.disturbance_amplitude,
        sine_basis=basis, keep_samples=KEEP_SAMPLES, sine_grid=grid,
    )
    del grid
    tick(len(variants))
    notes = []
    hz = {round(le.disturbance_hz, 6) for le in evals}
    if len(hz) > 1:
        notes.append(
            f"the logs' disturbances differ ({', '.join(f'{h:g}' for h in sorted(hz))} Hz); "
            f"the variants use the first log's ({le0.disturbance_hz:g} Hz)"
        )
    claims: list[Claim] = []  # the paper's claims belong to its setting: --scenario paper
    return Evaluation(
        scenario="logs",
        plant=plant,
        base=spec0,
        disturbance_hz=le0.disturbance_hz,
        disturbance_amplitude=le0.disturbance_amplitude,
        kn_ratios=tuple(float(r) for r in kn_ratios),
        logs=tuple(evals),
        variants=variants,
        claims=tuple(claims),
        stiffness=curve_name if curve is not None else None,
        notes=tuple(notes),
    )


def _phasor(t: np.ndarray, y: np.ndarray, freq_hz: float, basis: SineBasis | None = None) -> complex:
    """Component of ``y`` at ``freq_hz`` as ``a + j b`` of ``a sin + b cos`` (least squares;
    ``basis``: the sines of ``t`` at ``freq_hz``, when at hand)."""
    if not np.all(np.isfinite(y)) or freq_hz <= 0:
        return complex("nan")
    _, amp, ph, _ = fit_sine(t, y, freq_hz, basis=basis)
    return complex(amp * math.cos(ph), amp * math.sin(ph))


def _filtered_error(pred: np.ndarray, logged: np.ndarray, fs: float, cutoff_hz: float) -> tuple[float, float]:
    """RMS of the low-passed, centered ``pred - logged`` and of the low-passed logged signal."""
    from scipy.signal import butter, sosfiltfilt

    if not np.all(np.isfinite(pred)):
        return math.inf, float(np.std(logged))
    n = len(logged)
    sos = butter(4, min(cutoff_hz, 0.45 * fs), fs=fs, output="sos")
    pad = min(n - 1, int(3 * fs / cutoff_hz))
    lp = lambda y: sosfiltfilt(sos, y - np.mean(y), padlen=pad)  # noqa: E731
    a, b = lp(np.asarray(pred, dtype=float)), lp(np.asarray(logged, dtype=float))
    edge = min(int(2 * fs / cutoff_hz), n // 4)
    sl = slice(edge, n - edge)
    return float(np.sqrt(np.mean((a[sl] - b[sl]) ** 2))), float(np.sqrt(np.mean(b[sl] ** 2)))


def _twin_bench(plant: TwoMassParams, curve: sim.StiffnessCurve | None, spec: ControllerSpec) -> sim.BenchConfig:
    """An ideal bench (no friction, noise, quantization) with the identified plant and curve."""
    from sysid import simulator as sim

    return sim.BenchConfig(
        plant=plant.replace(delay=0.0),
        curve=curve,
        delay_samples=spec.delay_samples,
        fs=1.0 / spec.sample_time,
        substeps=4,
        seed=0,
    )
