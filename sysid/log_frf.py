"""FRFs of logs: the estimation plan of each log and the FRF of one or several logs.

Reads what a log's sidecar says (excitation, realizations, transient periods, dropped samples),
picks the estimator (``method``), and combines the logs' realizations into one :class:`FRFData`;
also the steady records of the logs and their dropped samples filled (used by the fit's
time-domain signals).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
import pandas as pd

from .errors import InputError
from .frf_data import ESTIMATION_METHODS, FRFData, KNOWN_OUTPUTS, diag_real, line_snr_db, select_lines
from .nonperiodic import excited_band, frf_h1, frf_lpm
from .periodic import PeriodicParts, fill_from_periods, periodic_parts, periodic_result

__all__ = [
    "fill_dropped_periodic",
    "steady_records",
    "frf_from_log",
    "frf_from_logs",
    "default_outputs",
    "friction_signal",
    "measured_friction_of",
]


# ---------------------------------------------------------------------------- logs


def default_outputs(log) -> tuple:
    """theta_m, theta_l and tau_s, those the log has (in that order)."""
    outs = tuple(o for o in KNOWN_OUTPUTS if log.has(o))
    if not outs:
        raise InputError(
            f"{log.path.name}: none of the outputs {', '.join(KNOWN_OUTPUTS)} is in the log; "
            "map a column with --map theta_m=COLUMN[:UNIT]"
        )
    return outs


def _int_list(value, where: str) -> list[int]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return [int(value)]
    if not isinstance(value, (list, tuple)) or not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value
    ):
        raise InputError(f"{where}: {value!r}, expected an integer or a list of integers")
    return [int(v) for v in value]


@dataclass(frozen=True)
class _Plan:
    method: str  # periodic | closed-loop | h1 | lpm
    n_per: int | None
    lines: list | None
    periods: int | None
    starts: list | None
    transient: object
    reference: bool
    period_source: str
    fs: float
    grid: str | None
    transient_source: str
    check_transient: bool = False  # the sidecar's count: checked against the detector


def _plan(log, method: str, transient_periods, options: dict) -> _Plan:
    if method not in ESTIMATION_METHODS:
        raise InputError(f"method: {method!r}, expected one of {', '.join(ESTIMATION_METHODS)}")
    name = log.path.name
    where = f"{log.meta_path.name if log.meta_path else name} [excitation]"
    exc = log.table("excitation")
    signal = exc.get("signal", "tau_m")
    if signal not in ("tau_m", "r"):
        raise InputError(f"{where} signal: {signal!r}, expected 'tau_m' (open loop) or 'r' (closed loop)")
    # the injected excitation r, when logged, is the reference (docs/file-formats.md) unless the sidecar says tau_m
    closed = method == "closed-loop" or (method == "auto" and (signal == "r" or ("signal" not in exc and log.has("r"))))
    if closed and not log.has("r"):
        raise InputError(
            f"{name}: closed-loop estimation needs the injected excitation 'r', which is not in the log; "
            "map it with --map r=COLUMN[:UNIT]"
        )
    fs = float(log.fs)
    n_per = options.pop("samples_per_period", None)
    lines = options.pop("lines", None)
    periods = options.pop("periods", None)
    starts = options.pop("start_samples", None)
    period_source = "given" if n_per is not None else None
    transient_source = "given" if transient_periods is not None else "detected"
    if n_per is None and "samples_per_period" in exc:
        n_per = exc["samples_per_period"]
        if isinstance(n_per, bool) or not isinstance(n_per, int) or n_per < 4:
            raise InputError(f"{where} samples_per_period: {n_per!r}, expected an integer >= 4")
        period_source = "sidecar"
        if "fs" in exc:
            fx = exc["fs"]
            if isinstance(fx, bool) or not isinstance(fx, (int, float)) or not fx > 0:
                raise InputError(f"{where} fs: {fx!r}, expected a positive number [Hz]")
            if abs(fx / fs - 1.0) > 0.01:
                raise InputError(
                    f"{where} fs: {fx!r} Hz, but the log's time column gives {fs:.6g} Hz; expected the same"
                )
            fs = float(fx)
        if lines is None and "lines" in exc:
            lines = _int_list(exc["lines"], f"{where} lines")
        if periods is None and "periods" in exc:
            periods = _int_list(exc["periods"], f"{where} periods")[0]
        if starts is None and "start_samples" in exc:
            starts = _int_list(exc["start_samples"], f"{where} start_samples")
        elif starts is None and "realizations" in exc and periods is not None:
            # realizations back to back without a start list
            m = _int_list(exc["realizations"], f"{where} realizations")[0]
            starts = [i * periods * n_per for i in range(max(m, 1))]
        if transient_periods is None and "transient_periods" in exc:
            transient_source = "sidecar"
            transient_periods = _int_list(exc["transient_periods"], f"{where} transient_periods")
            if len(transient_periods) == 1:
                transient_periods = transient_periods[0]
    if n_per is None and method in ("auto", "periodic", "closed-loop"):
        from .excitation import detect_period

        x = log.signal("r" if closed else "tau_m")
        n_det, lines_det = detect_period(x, log.dt)
        if n_det is not None:
            n_per, period_source = int(n_det), "detected"
            if lines is None and len(lines_det):
                lines = [int(k) for k in lines_det]
    if period_source == "sidecar":
        x = log.signal("r" if closed else "tau_m")
        s0 = int(starts[-1]) if starts else 0
        count = int(periods) if periods is not None else (len(x) - s0) // n_per
        near = _other_period(x, n_per, s0, min(s0 + count * n_per, len(x))) if count >= 2 else None
        if near is not None:
            raise InputError(
                f"{where} samples_per_period: {n_per}, but the excitation ({'r' if closed else 'tau_m'}) repeats "
                f"every {near} samples; expected the period in samples"
            )
    if method == "periodic" and n_per is None:
        raise InputError(
            f"{name}: no excitation period: the sidecar has no [excitation] samples_per_period and none was "
            "detected in tau_m; use --method h1 or lpm for non-periodic logs"
        )
    if method == "auto":
        method = "closed-loop" if closed else ("periodic" if n_per is not None else "lpm")
    return _Plan(
        method=method, n_per=n_per, lines=lines, periods=periods, starts=starts, transient=transient_periods,
        reference=closed, period_source=period_source or "none", fs=fs, grid=exc.get("grid"),
        transient_source=transient_source, check_transient=transient_source == "sidecar",
    )


#: A period the excitation repeats at this many times better than at the declared one.
PERIOD_MISMATCH = 4.0
#: Misfit of the declared period (rms of the last two periods' difference over that of the signal)
#: above which the excitation's own period is looked for (:func:`_other_period`); a command repeats
#: exactly, a measured current to its noise.
PERIOD_SEARCH = 0.2


def _other_period(x: np.ndarray, n: int, start: int, end: int) -> int | None:
    """The period, other than the declared ``n``, at which the excitation ``x[start:end]`` repeats
    :data:`PERIOD_MISMATCH` times better (rms difference of the last two periods before ``end``),
    else None. A declared period one sample off (19999 for 20000) shifts each period by a sample,
    which a multisine's lines do not survive: ``n - 1`` and ``n + 1`` are tried first; where ``n``
    repeats worse than :data:`PERIOD_SEARCH` of the signal, the excitation's own period
    (:func:`sysid.excitation.detect_period`) too. The right period always differs least."""
    if end < 2 * (n + 1):
        return None

    def misfit(m: int) -> float:
        seg = np.asarray(x[end - 2 * m : end], dtype=float)
        d = seg[m:] - seg[:m]
        return float(np.sqrt(np.mean(d * d)))

    here = misfit(n)
    best = min((n - 1, n + 1), key=misfit)
    if PERIOD_MISMATCH * misfit(best) < here:
        return best
    seg = np.asarray(x[end - 2 * n : end], dtype=float)
    if not here > PERIOD_SEARCH * math.sqrt(2.0) * float(np.std(seg)):
        return None
    from .excitation import detect_period

    m, _ = detect_period(x[start:end], 1.0)
    if m is None or m == n or end - start < 2 * m or not PERIOD_MISMATCH * misfit(int(m)) < here:
        return None
    return int(m)


def _log_meta(log, plan: _Plan, options: dict) -> dict:
    R = options.pop("gear_ratio", None)
    if R is None:
        R = log.gear_ratio
    meta = {"period_source": plan.period_source, "tau_m": log.tau_m_kind}
    if R is not None:
        meta["R"] = float(R)
    if getattr(log, "per_amp", False):
        meta["torque_unit"] = "A"  # a current without a torque constant: the FRFs and the fit's parameters per A
    if plan.grid is not None:
        meta["grid"] = str(plan.grid)
    return meta


def _arrays(log, outputs):
    outputs = default_outputs(log) if outputs is None else tuple(outputs)
    for o in outputs:
        if o not in KNOWN_OUTPUTS:
            raise InputError(f"outputs: {o!r}, expected some of {', '.join(KNOWN_OUTPUTS)}")
    if len(set(outputs)) != len(outputs) or not outputs:
        raise InputError(f"outputs: {outputs!r}, expected distinct names")
    u = log.signal("tau_m")
    return u, [log.signal(o) for o in outputs], outputs


def frf_from_log(log, outputs=None, transient_periods=None, method: str = "auto", **options) -> FRFData:
    """FRFs from the motor torque ``tau_m`` to the outputs of one log.

    Parameters
    ----------
    log : sysid.logs.Log
        A log read with :func:`sysid.logs.read_log`.
    outputs : sequence of str, optional
        Default: ``theta_m``, ``theta_l`` and ``tau_s``, those logged.
    transient_periods : int or list of int, optional
        Leading periods to drop per realization; default the sidecar's
        ``[excitation] transient_periods``, else detected. A sidecar's count is
        checked: where the detector (:func:`detect_transient_periods`) sees the
        response still settling after it (a joint with friction can take several
        periods to reach its drift velocity), ``meta["transient_suggested"]``
        has its counts; they are not applied, since on a quiet bench the
        detector also flags remnants far below what matters, and every period
        dropped costs the noise estimate dof.
    method : str
        ``auto`` (periodic/BLA when the log is periodic, by the sidecar's
        ``[excitation]`` or detected; closed-loop when its excitation signal is
        ``r``; else LPM), ``periodic``, ``h1``, ``lpm`` or ``closed-loop``.
    **options
        ``samples_per_period``, ``lines``, ``periods``, ``start_samples``,
        ``detrend``, ``include_distortion`` (periodic); ``nperseg``,
        ``noverlap``, ``window`` (h1); ``degree``, ``half_width``, ``step``
        (lpm); ``f_range`` (h1, lpm); ``gear_ratio`` (recorded as ``meta["R"]``,
        default the sidecar's); ``band`` ``(fmin, fmax)`` [Hz] and ``exclude`` (a list of such
        pairs): the lines kept (:func:`select_lines`), any estimator.

    Returns
    -------
    FRFData
        ``meta`` holds ``R`` (when known), ``fs``, periods used and dropped,
        realizations, SNR and distortion levels.
    """
    options = dict(options)
    band, exclude = options.pop("band", None), options.pop("exclude", ())
    parts, plan, outputs, meta = _log_parts(log, outputs, transient_periods, method, options)
    if isinstance(parts, FRFData):
        return _select(parts, band, exclude)
    opts = meta.pop("_options")
    return select_lines(periodic_result(parts, fs=plan.fs, outputs=outputs, closed_loop=plan.method == "closed-loop",
                                         sources=(log.path.name,), meta=meta, **opts), band, exclude)


def _check_rate(log) -> None:
    """An FRF of a log whose stamps give a rate no controller logs at (a time column in ms read as
    s: 2.5 Hz for 2.5 kHz) is refused, unless ``--fs`` or ``[experiment] fs`` declares that rate:
    its lines and the fitted parameters would be off by the unit's factor."""
    from .conventions import time_unit_note

    clock = getattr(log, "clock", None)
    if clock is None or clock.declared_fs is not None:
        return
    note = time_unit_note(log)
    if note is not None:
        raise InputError(f"{log.path.name}: {note} (if the rate is right, declare it with --fs HZ)")


def _log_parts(log, outputs, transient_periods, method, options):
    _check_rate(log)
    plan = _plan(log, method, transient_periods, options)
    meta = _log_meta(log, plan, options)
    friction = options.pop("measured_friction", True)
    u, ycols, outputs = _arrays(log, outputs)  # the periodic estimator takes the columns as they are
    r = log.signal("r") if plan.reference else None
    src = (log.path.name,)
    periodic_keys = ("detrend", "include_distortion")
    try:
        if plan.method in ("periodic", "closed-loop") and plan.n_per is not None:
            include = options.pop("include_distortion", None)
            detrend = options.pop("detrend", True)
            _no_more(options, log)
            parts = periodic_parts(
                u, ycols, samples_per_period=plan.n_per, lines=plan.lines, periods=plan.periods,
                start_samples=plan.starts, transient_periods=plan.transient, reference=r, detrend=detrend,
                check_transient=plan.check_transient, present=log.present if log.dropped else None,
            )
            parts = replace(parts, transient_source=plan.transient_source)
            meta["_options"] = {"include_distortion": include}
            return parts, plan, outputs, meta
        for k in periodic_keys:
            options.pop(k, None)
        y = np.column_stack(ycols)
        del ycols
        meta["excited_band_hz"] = list(excited_band(r if r is not None else u, plan.fs))
        sweep = _sweep_design(log)
        if sweep is not None:
            # a sweep's design says where it has power: below its start the input holds only the
            # onset's spread, where friction and the transient shape the response, not the drive
            lo, hi = meta["excited_band_hz"]
            meta["excited_band_hz"] = [max(lo, sweep[0]), min(hi, sweep[1])]
            meta["excited_band_source"] = "sweep design"
        if plan.method == "h1":
            keys = ("nperseg", "noverlap", "window", "f_range")
            kw = {k: options.pop(k) for k in keys if k in options}
            _no_more(options, log)
            return frf_h1(u, y, fs=plan.fs, outputs=outputs, sources=src, meta=meta,
                          present=log.present if log.dropped else None, **kw), plan, outputs, meta
        if log.dropped:
            # the LPM takes one DFT of the record: the longest stretch without a dropped sample when it
            # holds at least half the log, else the whole record with the dropped samples filled
            a, b = max(log.gap_free_segments(), key=lambda ab: ab[1] - ab[0])
            if 2 * (b - a) >= len(u):
                u, y, r = u[a:b], y[a:b], (r[a:b] if r is not None else None)
                meta["gap_free_segment"] = [a, b]
            else:
                meta["filled_samples"] = int(log.dropped)
        keys = ("degree", "half_width", "step", "f_range", "differences", "transient")
        kw = {k: options.pop(k) for k in keys if k in options}
        measured = _measured_friction(log, plan, friction, meta)
        if measured is not None and "gap_free_segment" in meta:
            a, b = meta["gap_free_segment"]
            measured = measured[a:b]
        _no_more(options, log)
        return frf_lpm(u, y, fs=plan.fs, reference=r, outputs=outputs, sources=src, meta=meta,
                       measured_torques=measured, **kw), plan, outputs, meta
    except InputError as exc:
        raise InputError(f"{log.path.name}: {exc}") from None


def _sweep_design(log):
    """``(fmin, fmax)`` [Hz] of a chirp's sidecar ``[excitation]`` (``kind = "chirp"``), else None."""
    exc = log.table("excitation")
    if exc.get("kind") != "chirp":
        return None
    where = f"{log.meta_path.name if log.meta_path else log.path.name} [excitation]"
    vals = []
    for k in ("fmin", "fmax"):
        v = exc.get(k)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not (math.isfinite(v) and v >= 0):
            raise InputError(f"{where} {k}: {v!r}, expected a frequency >= 0 [Hz] (the sweep's design)")
        vals.append(float(v))
    if not vals[0] < vals[1]:
        raise InputError(f"{where} fmin, fmax: {vals[0]:g}, {vals[1]:g} Hz, expected fmin < fmax")
    return tuple(vals)


def friction_signal(log, fs: float, f_max: float) -> np.ndarray:
    """The motor friction's measured shape on a non-periodic log: ``sign(omega_M)`` of the velocity
    from ``theta_m`` (:func:`sysid.friction.friction_velocity`, band edge ``f_max`` [Hz]) under the
    triangle weight of the double integrator (:func:`sysid.friction.sign_triangle_mean`)."""
    from .friction import friction_velocity, sign_triangle_mean

    return sign_triangle_mean(friction_velocity(log.signal("theta_m"), 1.0 / fs, min(f_max, 0.2 * fs)))


def measured_friction_of(log) -> np.ndarray:
    """:func:`friction_signal` of a log as its non-periodic FRF measured it (band edge where its
    ``tau_m`` has power)."""
    fs = float(log.fs)
    return friction_signal(log, fs, excited_band(log.signal("tau_m"), fs)[1])


def _measured_friction(log, plan: _Plan, given, meta: dict):
    """The measured torque signals the open-loop LPM holds out (option ``measured_friction``:
    True by default, False to leave them out, or an array given by the caller, the shape of
    another log's friction, or a list of one): the motor's ``sign(omega_M)`` when the log has
    ``theta_m``, else None."""
    if isinstance(given, (list, tuple)) and len(given) == 1:
        given = given[0]
    if plan.reference or given is False or given is None:
        return None
    if given is True:
        if not log.has("theta_m"):
            return None
        given = measured_friction_of(log)
    meta["measured_friction"] = "motor: sign(omega_M)"
    return np.asarray(given, dtype=float)


def _select(frf: FRFData, band, exclude) -> FRFData:
    """:func:`select_lines`; a non-periodic FRF without a given band keeps the lines where the input
    has power (``meta["excited_band_hz"]``, :func:`sysid.nonperiodic.excited_band`), and
    ``meta["selection"]["band_source"]`` says which (``"input power"`` or ``"given"``)."""
    auto = band is None and "excited_band_hz" in frf.meta
    if auto:
        band = tuple(frf.meta["excited_band_hz"])
    out = select_lines(frf, band, exclude)
    if band is not None:
        out.meta["selection"]["band_source"] = "input power" if auto else "given"
    return out


def _no_more(options: dict, log) -> None:
    if options:
        raise InputError(f"option {next(iter(options))!r} does not apply to this estimator")


def frf_from_logs(logs, outputs=None, transient_periods=None, method: str = "auto", **options) -> FRFData:
    """One FRF from several logs of the same experiment design.

    Periodic logs: every realization of every log enters one best linear
    approximation (noise variance from the periods, total variance from the
    realizations). They must share the period and the excited lines.
    Non-periodic logs: the estimates on a common frequency grid are averaged
    (``cov`` summed and divided by ``M**2``, ``dof`` summed).

    Parameters are those of :func:`frf_from_log`; ``transient_periods`` may
    also give one value (or list) per log.
    """
    logs = list(logs)
    if not logs:
        raise InputError("no log given")
    if len(logs) == 1:
        return frf_from_log(logs[0], outputs, transient_periods, method, **options)
    options = dict(options)
    band, exclude = options.pop("band", None), options.pop("exclude", ())
    return _select(_frf_of_logs(logs, outputs, transient_periods, method, options), band, exclude)


def _frf_of_logs(logs, outputs, transient_periods, method, options) -> FRFData:
    # transient periods per log (a sequence of per-log values) or one value for all
    per_log_transient = (list(transient_periods) if isinstance(transient_periods, (list, tuple))
                         and len(transient_periods) == len(logs) and all(np.ndim(t) == 1 for t in transient_periods)
                         else [transient_periods] * len(logs))
    kinds = {bool(getattr(lg, "per_amp", False)) for lg in logs}
    if len(kinds) > 1:
        odd = next(lg for lg in logs if getattr(lg, "per_amp", False) != getattr(logs[0], "per_amp", False))
        raise InputError(f"{odd.path.name}: its torque is {'a current in A without' if odd.per_amp else 'in N m, with'} "
                         f"a torque constant, unlike {logs[0].path.name}; give --torque-constant for all of them")
    given = options.pop("measured_friction", True)
    per_log_friction = list(given) if isinstance(given, (list, tuple)) else [given] * len(logs)
    if len(per_log_friction) != len(logs):
        raise InputError(f"measured_friction: {len(per_log_friction)} signals for {len(logs)} logs; expected one per log")
    results = [_log_parts(lg, outputs, t, method, dict(options, measured_friction=mf))
               for lg, t, mf in zip(logs, per_log_transient, per_log_friction)]
    first_parts, first_plan, outs, meta0 = results[0]
    sources = tuple(lg.path.name for lg in logs)
    for (parts, plan, o, _m), lg in zip(results[1:], logs[1:]):
        if o != outs:
            raise InputError(f"{lg.path.name}: outputs {o} differ from {outs} of {logs[0].path.name}")
        if _m.get("tau_m") != meta0.get("tau_m"):
            raise InputError(f"{lg.path.name}: [experiment] tau_m = {_m.get('tau_m')!r} differs from "
                             f"{meta0.get('tau_m')!r} of {logs[0].path.name}; expected one kind of input")
        if isinstance(parts, FRFData) != isinstance(first_parts, FRFData) or plan.method != first_plan.method:
            raise InputError(f"{lg.path.name}: estimator {plan.method} differs from {first_plan.method} of "
                             f"{logs[0].path.name}; pass --method to choose one")
    if not isinstance(first_parts, FRFData):
        f0 = first_parts.lines * (first_plan.fs / first_parts.n_per)
        reals = []
        per_log = []
        for (parts, plan, _o, _m), lg in zip(results, logs):
            f = parts.lines * (plan.fs / parts.n_per)
            if f.shape != f0.shape or not np.allclose(f, f0, rtol=1e-9, atol=0):
                raise InputError(
                    f"{lg.path.name}: excited lines differ from those of {logs[0].path.name}; "
                    "only logs with the same multisine grid can be combined"
                )
            reals.extend(parts.reals)
            per_log.append({"file": lg.path.name, "realizations": len(parts.reals),
                            "periods_used": [r.periods for r in parts.reals],
                            "periods_dropped": [r.dropped for r in parts.reals]})
        merged = PeriodicParts(
            reals, first_parts.lines, first_parts.det_bins, first_parts.n_per,
            [s for (p, *_r) in results for s in p.starts], first_parts.lines_source, first_parts.transient_source,
        )
        opts = meta0.pop("_options")
        meta0["logs"] = per_log
        return periodic_result(merged, fs=first_plan.fs, outputs=outs, closed_loop=first_plan.method == "closed-loop",
                                sources=sources, meta=meta0, **opts)
    frfs = [r[0] for r in results]
    f0 = frfs[0].f
    for fr, lg in zip(frfs[1:], logs[1:]):
        if fr.f.shape != f0.shape or not np.allclose(fr.f, f0, rtol=1e-9, atol=0):
            raise InputError(f"{lg.path.name}: frequency grid differs from that of {logs[0].path.name} "
                             "(same length and sample rate needed to combine non-periodic logs)")
    M = len(frfs)
    G = np.mean([fr.G for fr in frfs], axis=0)
    cov = np.sum([fr.cov for fr in frfs], axis=0) / M**2
    coh = np.mean([fr.coherence for fr in frfs], axis=0) if all(fr.coherence is not None for fr in frfs) else None
    meta = dict(frfs[0].meta)
    meta["records"] = M
    if all("excited_band_hz" in fr.meta for fr in frfs):  # the lines every log excites
        meta["excited_band_hz"] = [max(fr.meta["excited_band_hz"][0] for fr in frfs),
                                   min(fr.meta["excited_band_hz"][1] for fr in frfs)]
    noise_var = diag_real(cov)
    meta["snr_db"] = line_snr_db(G, noise_var, outs)
    return FRFData(
        f=f0, outputs=outs, G=G, cov=cov, dof=int(sum(fr.dof for fr in frfs)), noise_var=noise_var,
        coherence=coh, input="tau_m", method=frfs[0].method, sources=sources, meta=meta,
    )


def steady_records(meta: dict, n_logs: int) -> list | None:
    """Per realization of a periodic FRF (``meta`` its :attr:`FRFData.meta`) of ``n_logs`` logs:
    ``(log index, first sample of its steady periods, steady periods, rows used)``; the rows leave
    out the periods the estimator left out for their gaps. None when it is not a periodic estimate
    of these logs."""
    m = meta if isinstance(meta, dict) else {}
    if m.get("estimator") != "periodic" or "start_samples" not in m:
        return None
    counts = [e["realizations"] for e in m["logs"]] if "logs" in m else [len(m["start_samples"])]
    if len(counts) != n_logs or sum(counts) != len(m["start_samples"]):
        return None
    n_per = int(m["samples_per_period"])
    left = m.get("periods_left_out", [[] for _ in m["start_samples"]])
    out = []
    owner = [k for k, c in enumerate(counts) for _ in range(c)]
    for j, k in enumerate(owner):
        first = int(m["periods_dropped"][j])
        a = int(m["start_samples"][j]) + first * n_per
        steady = int(m["periods_used"][j]) + len(left[j])
        kept = [p for p in range(first, first + steady) if p not in left[j]]
        rows = np.concatenate([np.arange(n_per) + int(m["start_samples"][j]) + p * n_per for p in kept])
        out.append((k, a, steady, rows))
    return out


def fill_dropped_periodic(logs, frf: FRFData) -> list:
    """The logs with their dropped samples filled as the periodic ``frf`` filled them.

    Each realization's steady periods get :func:`fill_from_periods` (the same phase of the other
    periods), so an analysis of the time signals (the fit's friction and cogging signals) sees the
    data the FRF saw. Logs without dropped samples, or a non-periodic ``frf``, come back unchanged.
    """
    logs = list(logs)
    recs = steady_records(frf.meta, len(logs))
    if recs is None or not any(lg.dropped for lg in logs):
        return logs
    n_per = int(frf.meta["samples_per_period"])
    values = {k: logs[k].data.to_numpy(dtype=float, copy=True) for k in {r[0] for r in recs} if logs[k].dropped}
    for k, a, steady, _rows in recs:
        if k not in values:
            continue
        b = a + steady * n_per
        have = logs[k].present[a:b].reshape(steady, n_per)
        if have.all():
            continue
        seg = values[k][a:b].reshape(steady, n_per, -1)
        filled, keep, _n = fill_from_periods(seg, have)
        seg[keep] = filled
        values[k][a:b] = seg.reshape(steady * n_per, -1)
    out = []
    for k, lg in enumerate(logs):
        if k in values:
            data = pd.DataFrame(values[k], columns=lg.data.columns)
            data["t"] = lg.data["t"].to_numpy()
            lg = replace(lg, data=data)
        out.append(lg)
    return out
