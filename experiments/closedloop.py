"""Closed-loop bench experiments with the joint-torque controllers (paper Sec. 4-5).

Two kinds of closed-loop runs:

* **Bench experiments** (:func:`disturbance_experiment`, :func:`reference_experiment`):
  the bench simulator (:mod:`sysid.simulator`: stiffness curve, friction, delay, current
  loop, quantization, sensor noise) with a controller's state-space realization
  (:meth:`experiments.controllers.Controller.lti`) stepped inside the simulator kernel.
  They return a :class:`sysid.simulator.SimLog` whose sidecar carries the ``[controller]``
  table (docs/controllers.md), a ``[disturbance]`` (and ``[reference]``) table and ``[truth]``.
  The paper's experiment is joint torque 0 N m control under a 1 Hz sinusoidal load
  disturbance d_L.
* **Counterfactual runs** (:func:`linear_response`, :func:`bench_response`): a controller
  variant with an identified plant under a given disturbance: the linear discrete loop of
  :func:`experiments.analysis.closed_loop` (the same loop whose poles, margins and
  frequency responses the analysis reports) stepped by a compiled loop, or the bench
  simulator with an ideal bench and a given stiffness curve K(dtheta).

Units: torques [N m], angles [rad], time [s], frequencies [Hz].
"""

from __future__ import annotations

import math
import weakref
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numba import njit

from experiments.analysis import closed_loop
from experiments.controllers import ControllerSpec, Nominal, PIDGains, build_controller
from sysid.decimate import MAX_POINTS, envelope_index
from sysid.errors import InputError
from sysid.model import TwoMassParams

if TYPE_CHECKING:  # the simulator is imported where a bench runs: the linear path does without it
    from sysid import simulator as sim

__all__ = [
    "DIVERGED",
    "disturbance_signal",
    "disturbance_table",
    "reference_signal",
    "reference_table",
    "bench_spec",
    "spec_for_bench",
    "disturbance_experiment",
    "reference_experiment",
    "Response",
    "linear_response",
    "SineGrid",
    "sine_response",
    "lti_output",
    "bench_response",
]

#: A counterfactual run stops when the joint torque exceeds this many times the
#: disturbance amplitude (plus 1 N m): the loop has diverged.
DIVERGED = 1e6

#: A bench run whose command exceeds the drive torque limit in more than this share of its
#: samples is in a limit cycle at the limit: an unstable loop on a torque-limited bench.
SATURATED_SHARE = 0.25

_REFERENCE_KINDS = ("step", "sine", "square")


def _positive(name: str, value, strict: bool = True) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name} = {value!r}: expected a number") from None
    if not math.isfinite(v) or v < 0 or (strict and v == 0):
        raise InputError(f"{name} = {value!r}: expected a finite number {'>' if strict else '>='} 0")
    return v


def disturbance_signal(n: int, fs: float, amplitude: float, freq_hz: float, phase: float = 0.0) -> np.ndarray:
    """Sinusoidal load disturbance ``amplitude sin(2 pi freq_hz t + phase)`` per row, ``t = k / fs`` [N m]."""
    t = np.arange(int(n)) / float(fs)
    return float(amplitude) * np.sin(2.0 * np.pi * float(freq_hz) * t + float(phase))


def disturbance_table(amplitude: float, freq_hz: float, phase: float = 0.0) -> dict:
    """The sidecar ``[disturbance]`` table: a sine on the logged ``d_l`` [N m, Hz, rad]."""
    return {
        "kind": "sine",
        "signal": "d_l",
        "amplitude": float(amplitude),
        "freq_hz": float(freq_hz),
        "phase": float(phase),
    }


def reference_signal(
    n: int, fs: float, kind: str = "step", amplitude: float = 0.1, freq_hz: float = 1.0, start: float = 0.1
) -> np.ndarray:
    """Joint torque reference per row [N m].

    ``step``: 0 before ``start`` [s], ``amplitude`` after; ``sine``:
    ``amplitude sin(2 pi freq_hz (t - start))`` after ``start``; ``square``: a
    square wave of ``freq_hz`` between 0 and ``amplitude`` after ``start``.
    """
    if kind not in _REFERENCE_KINDS:
        raise InputError(f"reference kind {kind!r}: expected one of {', '.join(_REFERENCE_KINDS)}")
    t = np.arange(int(n)) / float(fs)
    on = t >= start
    if kind == "step":
        return np.where(on, float(amplitude), 0.0)
    tt = t - start
    if kind == "sine":
        return np.where(on, float(amplitude) * np.sin(2.0 * np.pi * freq_hz * tt), 0.0)
    return np.where(on & (np.floor(2.0 * freq_hz * tt) % 2 == 0), float(amplitude), 0.0)


def reference_table(kind: str, amplitude: float, freq_hz: float, start: float) -> dict:
    """The sidecar ``[reference]`` table of a reference-following run [N m, Hz, s]."""
    return {"kind": kind, "signal": "tau_ref", "amplitude": float(amplitude), "freq_hz": float(freq_hz), "start": float(start)}


def bench_spec(
    config: sim.BenchConfig,
    method: str = "prop",
    motor_dob: bool = False,
    kn_ratio: float = 1.0,
    pid: PIDGains | None = None,
    tau_q: float = 0.02,
    order: int = 2,
    discretization: str = "tustin",
) -> ControllerSpec:
    """A controller for ``config``: nominal parameters = the bench's plant, K_n = kn_ratio * K.

    K is the small-signal stiffness of the bench's curve; the PID defaults to the paper
    setting's documented gains (:data:`experiments.paper.PAPER_PID`).
    """
    from experiments.paper import PAPER_PID

    kn_ratio = _positive("kn-ratio", kn_ratio)
    return ControllerSpec(
        method=method,
        motor_dob=bool(motor_dob),
        sample_time=1.0 / config.fs,
        delay_samples=config.delay_samples,
        discretization=discretization,
        pid=PAPER_PID if pid is None else pid,
        tau_q=tau_q,
        order=order,
        K_n=kn_ratio * config.stiffness.k0,
        nominal=Nominal.from_params(config.plant),
    )


def spec_for_bench(spec: ControllerSpec, config: sim.BenchConfig) -> ControllerSpec:
    """The controller as it runs on ``config``: its sample time ``1 / fs`` and the bench's delay."""
    return spec.replace(sample_time=1.0 / config.fs, delay_samples=config.delay_samples)


def _closed_loop_log(config, spec, n, tau_ref, d_l, scenario, extra):
    from sysid import simulator as sim

    spec = spec_for_bench(spec, config)
    ctrl = build_controller(spec).lti()
    res = sim.simulate(config, n, controller=ctrl, tau_ref=tau_ref, d_l=d_l)
    meta = sim.sidecar(res, scenario, controller=spec.to_table())
    meta.update(extra)
    meta["truth"] = meta.pop("truth")  # keep [truth] last
    return sim.SimLog(frame=res.frame, meta=meta, result=res)


def disturbance_experiment(
    config: sim.BenchConfig,
    spec: ControllerSpec,
    duration: float = 3.0,
    amplitude: float = 0.5,
    freq_hz: float = 1.0,
    phase: float = 0.0,
) -> sim.SimLog:
    """The paper's experiment: joint torque 0 N m control under a sinusoidal load disturbance.

    Parameters
    ----------
    config : sysid.simulator.BenchConfig
        The bench (plant, stiffness curve, friction, delay, sensors).
    spec : ControllerSpec
        The controller; its sample time and delay are set to the bench's.
    duration : float
        Length of the log [s].
    amplitude, freq_hz, phase : float
        The disturbance d_L [N m, Hz, rad].

    Returns
    -------
    sysid.simulator.SimLog
        Log frame with ``t, tau_m, tau_s, theta_m, theta_l, tau_ref, d_l`` and the sidecar
        tables ``experiment, signals, controller, disturbance, truth``.
    """
    duration = _positive("duration", duration)
    amplitude = _positive("amplitude", amplitude, strict=False)
    freq_hz = _positive("freq", freq_hz)
    if freq_hz >= 0.5 * config.fs:
        raise InputError(f"freq = {freq_hz!r} Hz: expected below the Nyquist frequency {0.5 * config.fs:g} Hz")
    n = int(round(duration * config.fs))
    if n < 16:
        raise InputError(f"duration = {duration!r} s: expected at least 16 samples at {config.fs:g} Hz")
    d = disturbance_signal(n, config.fs, amplitude, freq_hz, phase)
    extra = {"disturbance": disturbance_table(amplitude, freq_hz, phase)}
    return _closed_loop_log(config, spec, n, np.zeros(n), d, "disturbance", extra)


def reference_experiment(
    config: sim.BenchConfig,
    spec: ControllerSpec,
    duration: float = 1.0,
    kind: str = "step",
    amplitude: float = 0.1,
    freq_hz: float = 1.0,
    start: float = 0.1,
    disturbance_amplitude: float = 0.0,
    disturbance_hz: float = 1.0,
) -> sim.SimLog:
    """Reference following: the joint torque reference ``tau_ref`` a step, sine or square wave.

    Optionally with a sinusoidal load disturbance as well. Sidecar tables
    ``experiment, signals, controller, reference, [disturbance], truth``.
    """
    duration = _positive("duration", duration)
    amplitude = _positive("amplitude", amplitude, strict=False)
    freq_hz = _positive("freq", freq_hz)
    start = _positive("start", start, strict=False)
    n = int(round(duration * config.fs))
    if n < 16:
        raise InputError(f"duration = {duration!r} s: expected at least 16 samples at {config.fs:g} Hz")
    ref = reference_signal(n, config.fs, kind, amplitude, freq_hz, start)
    extra = {"reference": reference_table(kind, amplitude, freq_hz, start)}
    d = None
    if disturbance_amplitude:
        d = disturbance_signal(n, config.fs, disturbance_amplitude, disturbance_hz)
        extra["disturbance"] = disturbance_table(disturbance_amplitude, disturbance_hz)
    return _closed_loop_log(config, spec, n, ref, d, "reference", extra)


# ------------------------------------------------------------------ counterfactual runs
@dataclass(frozen=True)
class Response:
    """Time response of a closed loop.

    Attributes
    ----------
    t : ndarray
        Time [s], ``k * sample_time``.
    tau_s : ndarray
        Joint torque [N m] (NaN after divergence).
    tau_m : ndarray
        Motor torque command [N m] (NaN after divergence).
    diverged : bool
        The joint torque exceeded :data:`DIVERGED` times the input scale.
    rms_tau_s, peak_tau_s : float
        RMS and peak |T_S| [N m] over ``window`` (inf when diverged).
    window : slice
        Samples the figures are taken over (after the start transient, see the callers).
    saturation : float
        Share of the ``window`` samples whose command exceeds the bench's drive torque
        limit (0 without a limit, and for the linear loop).
    """

    t: np.ndarray
    tau_s: np.ndarray
    tau_m: np.ndarray
    diverged: bool
    rms_tau_s: float
    peak_tau_s: float
    window: slice
    saturation: float = 0.0
    #: Samples of the run when ``t``, ``tau_s`` and ``tau_m`` hold only those of its joint
    #: torque's min/max envelope (:meth:`for_figures`); None when they hold every sample.
    samples: int | None = None

    def for_figures(self, max_points: int = MAX_POINTS) -> "Response":
        """This response with ``t``, ``tau_s`` and ``tau_m`` at the samples of the joint torque's
        min/max envelope (:func:`sysid.decimate.envelope_index`, at most about ``max_points``):
        the curve a figure draws, the same as from every sample. The figures of the run (RMS,
        peak, saturation, divergence) stay those of the whole run; ``window`` then spans the kept
        samples. A response that short already is returned as it is.
        """
        idx = envelope_index(self.tau_s, max_points)
        if idx is None:
            return self
        return Response(self.t[idx], self.tau_s[idx], self.tau_m[idx], self.diverged, self.rms_tau_s,
                        self.peak_tau_s, slice(None), self.saturation, len(self.t))

    @property
    def unstable(self) -> bool:
        """Diverged, or held in a limit cycle at the drive torque limit (saturated in more than
        :data:`SATURATED_SHARE` of the window): how an unstable loop shows on a bench whose
        drive limits the torque."""
        return self.diverged or self.saturation > SATURATED_SHARE


@njit(cache=True)
def _lsim(A, B, C, D, U, limit, Y):  # pragma: no cover - compiled
    n = A.shape[0]
    x = np.zeros(n)
    xn = np.zeros(n)
    N = U.shape[0]
    nu = U.shape[1]
    ny = C.shape[0]
    for k in range(N):
        for i in range(ny):
            acc = 0.0
            for j in range(n):
                acc += C[i, j] * x[j]
            for j in range(nu):
                acc += D[i, j] * U[k, j]
            Y[k, i] = acc
        if not abs(Y[k, 0]) < limit:  # also stops on NaN
            return k
        for i in range(n):
            acc = 0.0
            for j in range(n):
                acc += A[i, j] * x[j]
            for j in range(nu):
                acc += B[i, j] * U[k, j]
            xn[i] = acc
        for i in range(n):
            x[i] = xn[i]
    return N


@njit(cache=True, nogil=True)
def _lsim_cols(Mt, us, limit, ys):  # pragma: no cover - compiled
    """:func:`_lsim` on input and output columns, the rows of ``[[C, D], [A, B]]`` summed side by side.

    ``us`` and ``ys`` are tuples of 1-D arrays (the inputs, the outputs to write); ``Mt`` is
    ``[[C, D], [A, B]]`` transposed (a row per column of ``[x, u]``). Every output and state is
    the same sum as in :func:`_lsim`, term by term in the same order, so the same number; but
    the sums of all rows advance together, one column at a time (a vector operation), instead
    of one row's chain of additions after another, and no input matrix is stacked.
    """
    ncol, nrow = Mt.shape
    nu, ny = len(us), len(ys)
    n = nrow - ny
    z = np.zeros(ncol)
    acc = np.empty(nrow)
    N = us[0].shape[0]
    for k in range(N):
        for j in range(nu):
            z[n + j] = us[j][k]
        for i in range(nrow):
            acc[i] = 0.0
        for j in range(ncol):
            zj = z[j]
            for i in range(nrow):
                acc[i] += Mt[j, i] * zj
        for i in range(ny):
            ys[i][k] = acc[i]
        if not abs(acc[0]) < limit:  # also stops on NaN
            return k
        for i in range(n):
            z[i] = acc[ny + i]
    return N


def _inputs(*columns) -> tuple:
    """Input columns for :func:`_lsim_cols`: contiguous float64, as read-only views (one array
    type for the compiled tuple, whether a column came writable or not; no copy)."""
    out = []
    for c in columns:
        v = np.ascontiguousarray(np.asarray(c, dtype=float)).view()
        v.flags.writeable = False
        out.append(v)
    return tuple(out)


def _stacked_t(A, B, C, D) -> np.ndarray:
    """``[[C, D], [A, B]]`` transposed, contiguous (the matrix of :func:`_lsim_cols`)."""
    return np.ascontiguousarray(np.vstack([np.hstack([C, D]), np.hstack([A, B])]).T, dtype=float)


def lti_output(lti, U) -> np.ndarray:
    """Output of a :class:`sysid.lti.DiscreteLTI` (single output) over input rows ``U`` (N, n_inputs),
    or over a sequence of input columns (each N samples; no stacked copy).

    The same recursion as :meth:`sysid.lti.DiscreteLTI.run` and the simulator's kernel
    (``y = C x + D u``, then ``x = A x + B u``, zero initial state), compiled.
    """
    if isinstance(U, np.ndarray):
        U = np.asarray(U, dtype=float).reshape(len(U), -1)
        cols = _inputs(*(U[:, j] for j in range(U.shape[1])))
    else:
        cols = _inputs(*U)
    y = np.full(len(cols[0]), np.nan)
    _lsim_cols(_stacked_t(lti.A, lti.B, lti.C, lti.D), cols, np.inf, (y,))
    return y


def _stats(tau_s: np.ndarray, window: slice, diverged: bool) -> tuple[float, float]:
    if diverged:
        return math.inf, math.inf
    w = tau_s[window]
    if w.size == 0:
        w = tau_s
    return float(np.sqrt(np.dot(w, w) / w.size)), _peak(w)  # no temporaries of the record's size


def _peak(x) -> float:
    """``max |x|`` (NaN if any is NaN) without the temporary of ``np.abs``; 0 when empty."""
    x = np.asarray(x)
    return float(np.maximum(np.max(x), -np.min(x))) if x.size else 0.0


def _limit(tau_ref, d_l) -> float:
    scale = max(_peak(tau_ref), _peak(d_l))
    return DIVERGED * (scale + 1.0)


#: The time axes of the responses in use, by (samples, sample time): the variants of one
#: evaluation share one array instead of holding a copy each (6 M samples: 48 MB a copy).
_TIME_AXES: "weakref.WeakValueDictionary[tuple[int, float], np.ndarray]" = weakref.WeakValueDictionary()


def _time_axis(n: int, sample_time: float) -> np.ndarray:
    """``np.arange(n) * sample_time``, read-only, shared while any response holds it."""
    key = (int(n), float(sample_time))
    t = _TIME_AXES.get(key)
    if t is None:
        t = np.arange(n) * sample_time
        t.setflags(write=False)
        _TIME_AXES[key] = t
    return t


def linear_response(
    plant: TwoMassParams,
    spec: ControllerSpec,
    tau_ref: np.ndarray | None = None,
    d_l: np.ndarray | None = None,
    n: int | None = None,
    window: slice = slice(None),
) -> Response:
    """Time response of the linear discrete loop of :func:`experiments.analysis.closed_loop`.

    The plant is ``plant`` with its linear stiffness K, discretized by zero-order hold at
    ``spec.sample_time`` (d_L held over each sample too), ``spec.delay_samples`` of delay;
    zero initial state. Exactly the loop whose poles and frequency responses the analysis
    reports.

    Parameters
    ----------
    plant : TwoMassParams
    spec : ControllerSpec
    tau_ref, d_l : ndarray, optional
        Joint torque reference and load disturbance per sample [N m] (zeros when absent).
    n : int, optional
        Samples (default the length of the given signals).
    window : slice
        Samples over which RMS and peak are taken.
    """
    if n is None:
        n = len(tau_ref) if tau_ref is not None else (len(d_l) if d_l is not None else 0)
    n = int(n)
    if n < 1:
        raise InputError("linear_response: give tau_ref, d_l or n (at least one sample)")
    ref = None if tau_ref is None else np.asarray(tau_ref, dtype=float)
    dl = None if d_l is None else np.asarray(d_l, dtype=float)
    if (ref is not None and ref.shape != (n,)) or (dl is not None and dl.shape != (n,)):
        raise InputError(f"linear_response: tau_ref and d_l must have {n} samples")
    cl = closed_loop(plant, spec)
    if cl.C.shape[0] != 2 or cl.B.shape[1] != 2:
        raise InputError(f"linear_response: the closed loop has {cl.B.shape[1]} inputs and {cl.C.shape[0]} outputs, expected 2 and 2")
    # an input that is absent (zero throughout) is left out with its column of B and D: its terms
    # add exact zeros to every sum, so the numbers are those with it
    given = [j for j, u in enumerate((ref, dl)) if u is not None]
    if not given:  # no input: the zero response
        given, dl = [1], np.zeros(n)
    us = [u for u in (ref, dl) if u is not None]
    y0, y1 = np.empty(n), np.empty(n)  # written up to where the run stops; the rest is set to NaN below
    limit = _limit(np.zeros(1) if ref is None else ref, np.zeros(1) if dl is None else dl)
    k = _lsim_cols(_stacked_t(cl.A, cl.B[:, given], cl.C, cl.D[:, given]), _inputs(*us), limit, (y0, y1))
    diverged = k < n
    if diverged:
        y0[k:] = np.nan
        y1[k:] = np.nan
    t = _time_axis(n, spec.sample_time)
    rms, peak = _stats(y0, window, diverged)
    return Response(t, y0, y1, bool(diverged), rms, peak, window)


class SineGrid:
    """The sines of :func:`disturbance_signal`: ``sin`` and ``cos`` of ``2 pi freq_hz t + phase``
    at ``t = k / fs``, ``k < n``, computed by the same expression (``amplitude * sin`` is that
    signal, bit for bit). The variants of one evaluation share them (:func:`sine_response`)."""

    def __init__(self, n: int, fs: float, freq_hz: float, phase: float = 0.0):
        t = np.arange(int(n)) / float(fs)
        arg = 2.0 * np.pi * float(freq_hz) * t + float(phase)
        del t
        self.sin = np.sin(arg)
        self.cos = np.cos(arg, out=arg)
        self.n, self.fs, self.freq_hz, self.phase = int(n), float(fs), float(freq_hz), float(phase)

    def signal(self, amplitude: float, stop: int | None = None) -> np.ndarray:
        """``disturbance_signal(n, fs, amplitude, freq_hz, phase)`` (its first ``stop`` samples)."""
        return float(amplitude) * self.sin[:stop]


#: :func:`sine_response` runs the recursion until the start transient's decaying part is below
#: this fraction of its initial size at the slowest decaying pole's rate, times
#: :data:`_TRANSIENT_MARGIN` (for the growth a non-normal loop can have before it decays), then
#: compares it with the steady state over one more period (at least :data:`_SEAM` samples).
_TRANSIENT_TOL = 1e-20
_TRANSIENT_MARGIN = 1.5
_SEAM = 2000
#: Over that period the recursion's difference from the steady state must be below this fraction
#: of the amplitude sample by sample (it is the recursion's rounding: 7e-8 of T_S, whose
#: K (theta_M - theta_L) cancels digits of two large angles), and its component at the frequency
#: below :data:`_SEAM_PHASOR` (the rounding averages to about 1e-9 over a period).
_SEAM_RTOL = 1e-6
_SEAM_PHASOR = 1e-8
#: A pole this close to z = 1 is held (the loop's rigid-body mode: the angles' common drift, which
#: no torque feeds back); farther from 1 and not below :data:`_DECAYING`, none is allowed.
_HELD = 1e-12
_DECAYING = 1.0 - 1e-9


def _steady_state(A, b, C, d, w: float) -> np.ndarray:
    """``C (e^{jw} I - A)^{-1} b + d``: the outputs' phasors of ``x+ = A x + b u``, ``y = C x + d u``
    under ``u = Im(e^{jwk})``, solved in float64 and refined with residuals in extended precision
    (``numpy.longdouble``) until the float64 result stops changing: ``e^{jw} I - A`` is ill
    conditioned where a pole is near the unit circle, and ``C x`` of T_S cancels digits."""
    n = A.shape[0]
    zl = np.exp(1j * np.clongdouble(w))
    Ml = zl * np.eye(n, dtype=np.clongdouble) - np.asarray(A, dtype=np.clongdouble)
    M = Ml.astype(complex)
    bl = np.asarray(b, dtype=np.clongdouble)
    Cl = np.asarray(C, dtype=np.clongdouble)
    X = np.linalg.solve(M, b.astype(complex)).astype(np.clongdouble)
    Y = (Cl @ X + d).astype(complex)
    for _ in range(10):
        X = X + np.linalg.solve(M, (bl - Ml @ X).astype(complex))
        Y_new = (Cl @ X + d).astype(complex)
        if np.array_equal(Y_new, Y):
            break
        Y = Y_new
    return Y


def sine_response(plant: TwoMassParams, spec: ControllerSpec, amplitude: float, grid: SineGrid,
                  window: slice = slice(None)) -> Response:
    """:func:`linear_response` to the load disturbance ``grid.signal(amplitude)`` alone (no
    reference), for a long record: the recursion while the start transient lasts, then the
    loop's steady state to that sine.

    A loop whose poles are inside the unit circle, but for a pole at z = 1 (the rigid-body mode:
    held, not decaying), driven by ``amplitude sin(w k + phase)`` settles to
    ``Im(Y exp(j (w k + phase))) + c`` per output (``w = 2 pi freq_hz / fs`` per sample, ``Y``
    from :func:`_steady_state`, ``c`` what the held mode keeps of the start); what is left of the
    decaying transient after ``m`` samples is of the order ``rho^m`` (``rho`` the largest
    decaying pole). The response is the recursion's (the numbers of :func:`linear_response`) for
    ``k < m`` (:data:`_TRANSIENT_TOL`), and the steady state after it, ``c`` the mean difference
    over one period after ``m``, where the two are compared (:data:`_SEAM_RTOL`,
    :data:`_SEAM_PHASOR`). Where the loop has other poles, the record is too short for the saving
    or the comparison fails, it is :func:`linear_response` on the whole record.

    The steady state is the exact one of the recursion's matrices (to float64); the recursion run
    on carries its rounding besides (7e-8 of the joint torque's amplitude per sample on the
    benches' loops), which the RMS and the sine fit of a long record average away: they agree
    to about 1e-11 (tested).
    """
    n = grid.n
    whole = lambda: linear_response(plant, spec, None, grid.signal(amplitude), window=window)  # noqa: E731
    cl = closed_loop(plant, spec)
    lam = np.linalg.eigvals(cl.A) if cl.A.size else np.zeros(0)
    held = np.abs(lam - 1.0) < _HELD
    mag = np.abs(lam[~held])
    if not (np.all(mag < _DECAYING) and amplitude and math.isfinite(amplitude) and grid.freq_hz > 0):
        return whole()
    rho = float(mag.max()) if mag.size else 0.0
    m = _SEAM if rho == 0.0 else int(math.ceil(_TRANSIENT_MARGIN * math.log(_TRANSIENT_TOL) / math.log(rho))) + _SEAM
    period = max(_SEAM, int(round(grid.fs / grid.freq_hz)))
    if m + period > n // 4:
        return whole()
    w = 2.0 * np.pi * grid.freq_hz / grid.fs
    Y = _steady_state(cl.A, cl.B[:, 1], cl.C, cl.D[:, 1], w) * float(amplitude)
    limit = _limit(np.zeros(1), np.array([float(amplitude)]))
    if not np.all(np.isfinite(Y)) or not np.max(np.abs(Y)) < limit / 10.0:
        return whole()
    head = linear_response(plant, spec, None, grid.signal(amplitude, m + period))
    if head.diverged:
        return whole()
    seam = slice(m, m + period)
    S, Cs = grid.sin[seam], grid.cos[seam]
    G = np.array([[S @ S, S @ Cs], [S @ Cs, Cs @ Cs]])
    offsets = []
    for rec, Yi in ((head.tau_s, Y[0]), (head.tau_m, Y[1])):
        r = rec[seam] - (Yi.real * S + Yi.imag * Cs)
        c = float(r.mean()) if held.any() else 0.0
        r -= c
        ab = np.linalg.solve(G, np.array([S @ r, Cs @ r]))  # what of the difference is at the frequency
        if not (np.max(np.abs(r)) <= _SEAM_RTOL * abs(Yi) and np.hypot(*ab) <= _SEAM_PHASOR * abs(Yi)
                and abs(c) < limit / 10.0):
            return whole()
        offsets.append(c)
    y0, y1 = np.empty(n), np.empty(n)
    step = 1 << 16
    for y, Yi, c in ((y0, Y[0], offsets[0]), (y1, Y[1], offsets[1])):
        a, b = float(Yi.real), float(Yi.imag)
        for i in range(m, n, step):  # in blocks: no temporary of the record's size
            j = min(i + step, n)
            np.multiply(grid.sin[i:j], a, out=y[i:j])
            y[i:j] += b * grid.cos[i:j]
            if c:
                y[i:j] += c
    y0[:m], y1[:m] = head.tau_s[:m], head.tau_m[:m]
    del head
    rms, peak = _stats(y0, window, False)
    return Response(_time_axis(n, spec.sample_time), y0, y1, False, rms, peak, window)


def bench_response(
    config: sim.BenchConfig,
    spec: ControllerSpec,
    tau_ref: np.ndarray | None = None,
    d_l: np.ndarray | None = None,
    n: int | None = None,
    window: slice = slice(None),
) -> Response:
    """Time response on the bench simulator (nonlinear stiffness curve, friction, ...).

    The joint torque is the true transmitted torque (no sensor noise or offset);
    ``spec`` runs at the bench's sample time with the bench's delay.
    """
    from sysid import simulator as sim

    if n is None:
        n = len(tau_ref) if tau_ref is not None else (len(d_l) if d_l is not None else 0)
    n = int(n)
    spec = spec_for_bench(spec, config)
    ref = np.zeros(n) if tau_ref is None else np.asarray(tau_ref, dtype=float)
    res = sim.simulate(config, n, controller=build_controller(spec).lti(), tau_ref=ref, d_l=d_l)
    ts = res.states["tau_s"].to_numpy().copy()
    tm = res.frame["tau_m"].to_numpy().copy()
    bad = ~(np.abs(ts) < _limit(ref, np.zeros(1) if d_l is None else np.asarray(d_l)))
    diverged = bool(bad.any())
    if diverged:
        k = int(np.argmax(bad))
        ts[k:] = np.nan
        tm[k:] = np.nan
    rms, peak = _stats(ts, window, diverged)
    saturation = 0.0
    if config.torque_limit > 0 and not diverged:
        saturation = float(np.mean(np.abs(tm[window]) > config.torque_limit))
    return Response(np.arange(n) / config.fs, ts, tm, diverged, rms, peak, window, saturation)
