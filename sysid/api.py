"""The Python API: what the command line does, as functions that return result objects.

``sysid.read_log``, ``sysid.info``, ``sysid.frf``, ``sysid.fit``, ``sysid.stiffness`` and
``sysid.simulate`` (re-exported by the package) read their inputs, call the pure computation of
the modules by subject and return frozen dataclasses whose ``.to_dict()`` is the object the
command's ``--json`` prints (without ``out``, the file the command wrote) and whose ``.plot()``
returns ``(fig, axes)``. The command line (``sysid_cli.py``) is argument parsing, progress, messages
and file writing around these calls. Bad input raises :class:`sysid.errors.InputError` with the
one-line message the command prints; messages name the command-line flag of a parameter
(``--gear-ratio`` for ``R``). Heavy modules are imported inside the functions, so that
``import sysid`` stays light.
"""

from __future__ import annotations

import inspect
import math
from dataclasses import replace
from pathlib import Path
from typing import Callable, Mapping, Sequence

from .errors import InputError

__all__ = ["read_log", "info", "frf", "fit", "stiffness", "simulate", "SCENARIOS", "parse_number",
           "bench_simulation"]

#: Scenarios of :func:`simulate` (``sysid simulate SCENARIO``); the closed-loop ones with the
#: joint-torque controllers, ``disturbance`` and ``reference``, are :func:`experiments.simulate`'s.
SCENARIOS = ("multisine", "position-hold", "noise", "chirp", "stiffness", "moving-joint", "fleet")

_READ_OPTIONS = ("map", "meta", "joint", "torque_constant", "fs")


def parse_number(flag: str, text, kind=float, unit: str = ""):
    """``text`` as a number of ``kind`` (int or float); None stays None.

    A value that is not one raises :class:`InputError` naming ``flag`` and what was expected
    (``unit``, e.g. ``" [Hz]"``, is quoted in the message). Numbers pass through (an int where an
    int is expected, any real number where a float is).
    """
    if text is None:
        return None
    if kind is int and isinstance(text, float) and text.is_integer():
        text = int(text)
    try:
        if kind is int and isinstance(text, float):
            raise ValueError
        value = kind(text)
    except (TypeError, ValueError):
        what = "an integer" if kind is int else "a number"
        raise InputError(f"{flag} {text!r}: expected {what}{unit}") from None
    return value


# ---------------------------------------------------------------- reading
def read_log(path, map=None, meta=None, joint=None, fs=None, torque_constant=None):
    """Read a log into canonical SI signals (``sysid info`` and every command that reads logs).

    Parameters
    ----------
    path : str or Path
        CSV (``.csv``, ``.csv.gz``) or Parquet log; its sidecar ``LOG.toml`` is read when present.
    map : str or sequence of str, optional
        ``SIGNAL=[-]COLUMN[:UNIT]`` entries (``--map``) over the sidecar's ``[signals]`` table; a
        leading ``-`` negates the column, ``{joint}`` in COLUMN is filled from ``joint``.
    meta : str or Path, optional
        Sidecar TOML instead of ``LOG.toml`` next to the log.
    joint : int, optional
        Joint number for ``{joint}`` in mapped column names (over ``[experiment] joint``).
    fs : float, optional
        The controller's sample rate [Hz] behind the stamps (over ``[experiment] fs``); default
        the rate the stamps follow.
    torque_constant : float, optional
        K_t [N m/A] for torques logged as a current in A (over ``[experiment] torque_constant``;
        without it K_t = 1 and the fitted parameters are per N m/A).

    Returns
    -------
    sysid.logs.Log
        Signals on the sample clock in SI units (angles [rad], torques [N m], time [s]).

    Raises
    ------
    InputError
        A missing file, column, unit or a bad value; the message names file, column and row.
    """
    from .logs import read_log as _read

    maps = [map] if isinstance(map, str) else (list(map) if map is not None else None)
    return _read(path, maps=maps, meta=meta, joint=parse_number("--joint", joint, int),
                 torque_constant=parse_number("--torque-constant", torque_constant, float, " [N m/A]"), fs=fs)


def _is_log(obj) -> bool:
    from .logs import Log

    return isinstance(obj, Log)


def read_logs(logs, read: dict, progress: Callable[[], None] | None = None) -> list:
    """Logs from paths (read with ``read``'s options) or :class:`~sysid.logs.Log` objects."""
    if isinstance(logs, (str, Path)) or _is_log(logs):
        logs = [logs]
    logs = list(logs)
    if not logs:
        raise InputError("no log given")
    given = [k for k in _READ_OPTIONS if read.get(k) is not None and read.get(k) != ()]
    out = []
    for lg in logs:
        if _is_log(lg):
            if given:
                raise InputError(f"{lg.path}: already read; {', '.join(given)} apply to logs given as paths")
            out.append(lg)
        elif isinstance(lg, (str, Path)):
            out.append(read_log(lg, **read))
        else:
            raise InputError(f"{lg!r}: expected a log path or a sysid Log")
        if progress is not None:
            progress()
    return out


def info(log, R: float | None = None, map=None, meta=None, joint=None, fs=None, torque_constant=None):
    """What is in a log (``sysid info``): duration, sample rate and jitter, signals and their ranges,
    the multisine period and lines, the motor/load travel ratio and the sign conventions.

    Parameters
    ----------
    log : str, Path or sysid.logs.Log
        A log path (read with the options of :func:`read_log`) or a log already read.
    R : float, optional
        Gear ratio to check the data against (``--gear-ratio``; default the sidecar's).

    Returns
    -------
    sysid.loginfo.LogInfo
        ``.to_dict()`` is what ``sysid info --json`` prints.
    """
    from .loginfo import summarize_log

    (lg,) = read_logs(log, dict(map=map, meta=meta, joint=joint, fs=fs, torque_constant=torque_constant))
    return summarize_log(lg, R=R)


# ---------------------------------------------------------------- frf
def _band(band, flag: str = "--band"):
    """A band ``"FMIN:FMAX"`` or ``(fmin, fmax)`` [Hz] as a checked pair; None stays None."""
    from .frf_data import parse_band

    if band is None:
        return None
    if isinstance(band, str):
        return parse_band(band, flag)
    try:
        lo, hi = (float(v) for v in band)
    except (TypeError, ValueError):
        raise InputError(f"{flag} {band!r}: expected FMIN:FMAX in Hz or a pair (fmin, fmax)") from None
    return parse_band(f"{lo!r}:{hi!r}", flag)


def _exclude(exclude) -> list:
    if exclude is None:
        return []
    if isinstance(exclude, str) or (len(exclude) == 2 and all(isinstance(v, (int, float)) for v in exclude)):
        exclude = [exclude]
    return [_band(e, "--exclude") for e in exclude]


def band_options(band=None, exclude=()) -> dict:
    """``band`` and ``exclude`` (strings ``FMIN:FMAX`` or pairs [Hz]) as the options of the FRF and the fit."""
    out = {}
    if band is not None:
        out["band"] = _band(band)
    ex = _exclude(exclude)
    if ex:
        out["exclude"] = ex
    return out


def frf(logs, band=None, exclude=(), method: str = "auto", outputs=None, transient_periods=None,
        R: float | None = None, map=None, meta=None, joint=None, fs=None, torque_constant=None,
        progress: Callable[[], None] | None = None):
    """Nonparametric FRFs from the motor torque to theta_m, theta_l, tau_s (``sysid frf``).

    Parameters
    ----------
    logs : path, Log, or sequence of them
        Multisine logs of one experiment design; several are realizations combined into one best
        linear approximation. Paths are read with the options of :func:`read_log`.
    band : str or (float, float), optional
        ``"FMIN:FMAX"`` [Hz]: keep only these lines (either side may be empty).
    exclude : str, (float, float) or sequence of them
        ``FMIN:FMAX`` ranges [Hz] whose lines are left out.
    method : str
        ``auto``, ``periodic``, ``h1``, ``lpm`` or ``closed-loop``.
    outputs : str or sequence of str, optional
        Among ``theta_m``, ``theta_l``, ``tau_s`` (comma-separated or a list; default: those logged).
    transient_periods : int, optional
        Leading periods dropped per realization (default: the sidecar's, else detected).
    R : float, optional
        Gear ratio (``--gear-ratio``; default the sidecar's).
    progress : callable, optional
        Called after each log is read.

    Returns
    -------
    sysid.frf_data.FRFData
        ``G`` [rad/(N m)] for angles and [-] for ``tau_s``, its covariance, noise and distortion
        levels; ``notes`` holds the convention remarks. ``.to_dict()`` is what ``sysid frf --json``
        prints (without ``out``), ``.plot()`` the Bode plot.
    """
    from .conventions import logs_notes, reference_candidates, reference_hint
    from .log_frf import frf_from_logs
    from .logs import read_columns

    options = band_options(band, exclude)
    outs = None
    if outputs:
        outs = [o.strip() for entry in ([outputs] if isinstance(outputs, str) else outputs)
                for o in str(entry).split(",") if o.strip()]
    read = read_logs(logs, dict(map=map, meta=meta, joint=joint, fs=fs, torque_constant=torque_constant), progress)
    if R is not None:
        options["gear_ratio"] = float(R)
    data = frf_from_logs(read, outputs=outs, transient_periods=transient_periods, method=method, **options)
    gear = R if R is not None else read[0].gear_ratio
    notes = list(logs_notes(read, gear, data))
    wanted = reference_candidates(read[0], data)
    hint = reference_hint(read[0], data, read_columns(read[0], wanted)) if wanted else None
    if hint:
        notes.append(hint)
    return replace(data, notes=tuple(notes))


# ---------------------------------------------------------------- fit
def fit_options(R=None, band=None, exclude=(), delay: bool = True, friction: bool = True, lag=None, ground=None,
                cogging=(), scan_cogging: bool = True, fix=None, map=None, meta=None, joint=None, fs=None,
                torque_constant=None):
    """The :class:`sysid.fitjob.FitOptions` of :func:`fit`'s keyword options (checked)."""
    from .fitjob import FitOptions

    if isinstance(fix, Mapping):
        fix = [f"{k}={float(v)!r}" for k, v in fix.items()]
    elif isinstance(fix, str):
        fix = [fix]
    if isinstance(cogging, int):
        cogging = [cogging]
    options = FitOptions(
        gear_ratio=parse_number("--gear-ratio", R, float), no_delay=not delay, no_friction=not friction, lag=lag,
        ground=ground, cogging=tuple(parse_number("--cogging", c, int) for c in cogging or ()),
        scan_cogging=scan_cogging, fix=tuple(fix or ()), maps=tuple([map] if isinstance(map, str) else map or ()),
        meta=meta, joint=parse_number("--joint", joint, int),
        torque_constant=parse_number("--torque-constant", torque_constant, float, " [N m/A]"), fs=fs,
        band=_band(band), exclude=tuple(_exclude(exclude)),
    )
    options.check()
    return options


def fit(logs_or_frf, R: float | None = None, band=None, exclude=(), *, delay: bool = True, friction: bool = True,
        lag: bool | None = None, ground: bool | None = None, cogging=(), scan_cogging: bool = True, fix=None,
        map=None, meta=None, joint=None, fs=None, torque_constant=None, options=None,
        progress: Callable[[], None] | None = None, command: Sequence[str] | None = None):
    """Grey-box fit of the two-mass model J_M, J_L, D_M, D_L, K and the delay (``sysid fit``).

    The same fit as ``sysid fit`` and every row of ``sysid batch`` (:mod:`sysid.fitjob`): from logs
    the FRF is estimated and the friction and cogging torques are modelled with it; an FRF is
    fitted as it is. The uncertainty includes the model error the data show.

    Parameters
    ----------
    logs_or_frf : path, Log, FRFData, or sequence of paths or logs
        Multisine logs (several combine into one FRF), one FRF CSV (``sysid frf`` output or a
        foreign FRF), or an :class:`~sysid.frf_data.FRFData`.
    R : float, optional
        Gear ratio (``--gear-ratio``; default the sidecar's, or an FRF's ``meta["R"]``).
    band, exclude : optional
        ``"FMIN:FMAX"`` [Hz] (or pairs): fit only the lines in ``band``, leave out those in
        ``exclude``.
    delay, friction : bool
        Estimate the input delay [s] (False: fixed at 0); model the motor and load friction (logs).
    lag, ground : bool or None
        Estimate a first-order actuator lag [s] / a motor stiffness to ground [N m/rad] (True),
        not (False), or as the data call for it (None, a likelihood-ratio test).
    cogging : int or sequence of int
        Cogging orders per motor revolution to model (logs).
    scan_cogging : bool
        Look for further cogging orders in the data (logs).
    fix : mapping or sequence of str, optional
        Parameters held at a value: ``{"K": 93.6}`` or ``["K=93.6"]`` (SI units, delay [s]).
    map, meta, joint, fs, torque_constant : optional
        How log paths are read (:func:`read_log`).
    options : sysid.fitjob.FitOptions, optional
        All of the above as one object (as ``sysid fit`` and ``sysid batch`` pass them); then the
        keyword options above must be left at their defaults.
    progress : callable, optional
        Called after each log is read.
    command : sequence of str, optional
        Command line recorded in the parameter file's provenance (default: this process's).

    Returns
    -------
    sysid.fitjob.FitRun
        ``.params`` (:class:`~sysid.model.TwoMassParams`, SI), ``.stddev``, ``.result`` (the full
        :class:`~sysid.fit_result.FitResult`), ``.paramfile`` (what ``sysid fit --out`` writes). Its
        ``.to_dict()`` is what ``sysid fit --json`` prints (without ``out``).

    Raises
    ------
    InputError
        Bad input or options (one line naming the file or the flag), no gear ratio.
    """
    from .fitjob import FitOptions, fit_data, read_inputs
    from .frf_data import FRFData

    keywords = dict(R=R, band=band, exclude=exclude, delay=delay, friction=friction, lag=lag, ground=ground,
                    cogging=cogging, scan_cogging=scan_cogging, fix=fix, map=map, meta=meta, joint=joint, fs=fs,
                    torque_constant=torque_constant)
    if options is None:
        options = fit_options(**keywords)
    else:
        defaults = {k: p.default for k, p in inspect.signature(fit_options).parameters.items()}
        changed = [k for k in keywords if keywords[k] != defaults[k] and not (k == "exclude" and not keywords[k])]
        if changed:
            raise InputError(f"fit: options= with {', '.join(changed)}: give the options one way")
        if not isinstance(options, FitOptions):
            raise InputError(f"options {options!r}: expected a sysid.fitjob.FitOptions")
        options.check()
    data = logs_or_frf
    if isinstance(data, FRFData):
        if any(getattr(options, k) not in (None, ()) for k in ("maps", "meta", "joint", "torque_constant", "fs")):
            raise InputError("map, meta, joint, torque_constant and fs apply to logs, not to an FRF")
        return fit_data(data, options, (), command=command)
    items = [data] if isinstance(data, (str, Path)) or _is_log(data) else list(data)
    if not items:
        raise InputError("no log given")
    if all(isinstance(p, (str, Path)) for p in items):
        paths = [Path(p) for p in items]
        read, used = read_inputs(paths, options, progress)
        return fit_data(read, options, used, command=command, where=str(paths[0]))
    read = dict(map=options.maps, meta=options.meta, joint=options.joint, torque_constant=options.torque_constant,
                fs=options.fs)
    logs = read_logs(items, read, progress)
    used = [lg.path for lg in logs] + [lg.meta_path for lg in logs if lg.meta_path is not None]
    return fit_data(logs, options, used, command=command)


# ---------------------------------------------------------------- stiffness
def _range(value, flag: str = "--range") -> tuple[float, float]:
    """A centred torsion range ``"LO:HI"`` or ``(lo, hi)`` [rad], LO < HI."""
    if isinstance(value, str):
        lo, sep, hi = value.partition(":")
    else:
        try:
            lo, hi = value
        except (TypeError, ValueError):
            lo = hi = None
        sep = ":"
    try:
        a, b = float(lo), float(hi)
    except (TypeError, ValueError):
        a = b = float("nan")
    if not sep or not (math.isfinite(a) and math.isfinite(b)) or not a < b:
        raise InputError(f"{flag} {value!r}: expected LO:HI in rad with LO < HI (centred torsion, e.g. -5e-4:5e-4)")
    return a, b


def _paramfile(obj, require_model: bool = True):
    """A :class:`~sysid.params.ParamFile` from a path, a ParamFile or a :class:`~sysid.fitjob.FitRun`."""
    from .fitjob import FitRun
    from .params import ParamFile, read_params

    if obj is None or isinstance(obj, ParamFile):
        return obj
    if isinstance(obj, FitRun):
        return obj.paramfile
    if isinstance(obj, (str, Path)):
        return read_params(obj, require_model=require_model)
    raise InputError(f"{obj!r}: expected a parameter file (path), a ParamFile or a fit result")


def stiffness_options(model: str = "auto", points: int = 61, tau_s: str | None = None, dtheta_range=None):
    """Check the options of :func:`stiffness` before anything is read; returns ``(points, dtheta_range)``."""
    from .stiffness_models import MODEL_NAMES

    if model != "auto" and model not in MODEL_NAMES:
        raise InputError(f"--model {model!r}: expected auto or one of {', '.join(MODEL_NAMES)}")
    points = parse_number("--points", points, int)
    if not 11 <= points <= 1001:
        raise InputError(f"--points {points}: expected 11 to 1001")
    if tau_s is not None and tau_s not in ("sensor", "current"):
        raise InputError(f"--tau-s {tau_s!r}: expected sensor or current")
    return points, (_range(dtheta_range) if dtheta_range is not None else None)


def stiffness(logs, R: float | None = None, model: str = "auto", *, params=None, dtheta_range=None, range_log=None,
              points: int = 61, kinematic_error: bool = True, tau_s: str | None = None, map=None, meta=None,
              joint=None, fs=None, torque_constant=None, progress: Callable[[], None] | None = None):
    """The stiffness curve K(dtheta), hysteresis, lost motion and stiffness models (``sysid stiffness``).

    Parameters
    ----------
    logs : path, Log, or sequence of them
        Torsion sweeps (load held) or moving-joint logs with ``theta_m``, ``theta_l``, ``tau_s``.
    R : float, optional
        Gear ratio (``--gear-ratio``); default the sidecar's, else that of ``params``, else 1.
    model : str
        ``linear``, ``cubic``, ``three-segment``, ``spline`` or ``auto`` (the smallest BIC).
    params : path, ParamFile or FitRun, optional
        A fit of the same joint: its K [N m/rad] is cross-checked against the curve over the
        torsion range the multisine excited.
    dtheta_range : str or (float, float), optional
        That centred torsion range [rad] (``--range``); default the one ``params`` records.
    range_log : path or Log, optional
        A multisine log whose sensor torque gives the excited torsion range (``--range-log``).
    points : int
        Points of the dtheta/tau/k lookup table (11-1001).
    kinematic_error : bool
        Moving joint: remove the gear's kinematic error from the torsion.
    tau_s : str, optional
        ``sensor`` or ``current``: where the joint torque comes from (over ``[experiment] tau_s``).
    map, meta, joint, fs, torque_constant : optional
        How log paths are read (:func:`read_log`).

    Returns
    -------
    sysid.stiffness_analysis.StiffnessResult
        ``.to_dict()`` is what ``sysid stiffness --json`` prints; ``.to_table()`` the parameter
        file's ``[stiffness]`` table; ``.plot()`` the curve.
    """
    from . import stiffness_analysis as sa
    from . import stiffness_check as sc

    points, rng = stiffness_options(model, points, tau_s, dtheta_range)
    items = [logs] if isinstance(logs, (str, Path)) or _is_log(logs) else list(logs)
    if meta is not None and len(items) > 1:
        raise InputError("--meta applies to one log; give each log its own sidecar LOG.toml")
    fitfile = _paramfile(params)
    logs = items
    read = read_logs(logs, dict(map=map, meta=meta, joint=joint, fs=fs, torque_constant=torque_constant), progress)
    R = parse_number("--gear-ratio", R, float)
    if R is None and all(sa.log_gear_ratio(lg) is None for lg in read):
        R = fitfile.R if fitfile is not None else 1.0
    result = sa.stiffness_from_logs(read, R=R, model=model, kinematic_error=kinematic_error, tau_s=tau_s)
    if fitfile is not None:
        K_fit = fitfile.parameters.get("K")
        if K_fit is None:
            raise InputError(f"{params}: [parameters] K is missing; the cross-check needs the fitted K")
        fit_table = fitfile.tables.get("fit")
        recorded = fit_table.get("dtheta_range") if isinstance(fit_table, dict) else None
        K_sd = fitfile.stddev.get("K", 0.0)
        name = Path(params).name if isinstance(params, (str, Path)) else "the fit"
        check = None
        if range_log is not None:
            rl = range_log if _is_log(range_log) else read_log(range_log)
            samples = sc.excited_range(result, rl.signal("tau_s"))
            check = sc.cross_check(result, K_fit, K_sd, samples=samples, range_source=f"torque of {Path(rl.path).name}")
        elif rng is not None:
            check = sc.cross_check(result, K_fit, K_sd, dtheta_range=rng, range_source="--range")
        elif recorded is not None:
            check = sc.cross_check(result, K_fit, K_sd, dtheta_range=tuple(recorded), range_source=f"{name} [fit]")
        if check is not None:
            result = result.with_cross_check(check)
    return replace(result, points=points)


# ---------------------------------------------------------------- simulate
def _bench(plant, set, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal, stamps, drop_rate,
           base=None):
    """The :class:`~sysid.simulator.BenchConfig` of the common simulate options.

    ``base(seed)`` builds the base bench instead of ``plant``'s.
    """
    from . import simulator as sim

    if plant not in sim.PLANTS:
        raise InputError(f"--plant {plant!r}: expected one of {', '.join(sim.PLANTS)}")
    seed_v = parse_number("--seed", seed, int)
    fs_v = parse_number("--fs", fs, float, " [Hz]")
    if base is not None:
        cfg = base(seed_v)
    else:
        cfg = sim.paper_bench(seed=seed_v) if plant == "paper" else sim.cobot_bench(seed=seed_v)
    if fs_v is not None:
        cfg = cfg.replace(fs=fs_v)
    if ideal:
        cfg = sim.ideal(cfg)
    if stamps not in sim.STAMP_MODELS:
        raise InputError(f"--stamps {stamps!r}: expected one of {', '.join(sim.STAMP_MODELS)}")
    if drop_rate is not None and stamps != "logger":
        raise InputError(f"--drop-rate {drop_rate}: needs --stamps logger")
    if stamps == "logger":
        # measured on a real cobot's logs: 1.5-2.7 % of the slots empty, 0.7-2.3 % late-early pairs
        cfg = cfg.replace(stamps="logger", drop_rate=0.015, late_rate=0.007)
    values = {}
    if isinstance(set, Mapping):
        pairs = [(str(k).strip(), v) for k, v in set.items()]
    else:
        pairs = []
        for entry in set or ():
            name, eq, text = str(entry).partition("=")
            if not eq or not name.strip():
                raise InputError(f"--set {entry!r}: expected NAME=VALUE")
            pairs.append((name.strip(), text.strip()))
    for name, value in pairs:
        values[name] = parse_number(f"--set {name}", value, float)
    for flag, key, value, kind in (
        ("--delay-samples", "delay_samples", delay_samples, int),
        ("--tau-s-noise", "tau_s_noise", tau_s_noise, float),
        ("--current-noise", "current_noise", current_noise, float),
        ("--jitter", "jitter", jitter, float),
        ("--drop-rate", "drop_rate", drop_rate, float),
    ):
        v = parse_number(flag, value, kind)
        if v is not None:
            values[key] = v
    return sim.with_overrides(cfg, values, curve_kind=curve)


def _finish(simlog, columns: str, angle_unit: str, signals_table: bool, torque_decimals, angle_decimals):
    """:func:`sysid.simulator.as_logged` with the decimals parsed."""
    from .simulator import as_logged

    return as_logged(simlog, columns, angle_unit, signals_table,
                     parse_number("--torque-decimals", torque_decimals, int),
                     parse_number("--angle-decimals", angle_decimals, int))


def bench_simulation(run: Callable, *, plant: str = "paper", set=None, curve=None, fs=None, seed=0,
                     delay_samples=None, tau_s_noise=None, current_noise=None, jitter=None, stamps: str = "uniform",
                     drop_rate=None, ideal: bool = False, columns: str = "canonical", angle_unit: str = "counts",
                     signals_table: bool = True, torque_decimals=6, angle_decimals=9, base=None):
    """Run ``run(config)`` (a scenario returning a :class:`~sysid.simulator.SimLog`) on the bench of
    the common options and return its log as the logger writes it (the body of :func:`simulate`).

    ``base(seed)`` builds the base bench instead of ``plant``'s.
    """
    cfg = _bench(plant, set, curve, fs, seed, delay_samples, tau_s_noise, current_noise, jitter, ideal, stamps,
                 drop_rate, base)
    return _finish(run(cfg), columns, angle_unit, signals_table, torque_decimals, angle_decimals)


def _multisine(cfg, excitation, samples, fmin, fmax, grid, rms):
    """The multisine of a run: from ``excitation`` (a ``sysid excite`` CSV or a Multisine) or designed here."""
    from .excitation import Multisine, design_multisine, read_excitation_csv

    if isinstance(excitation, Multisine):
        return excitation, ()
    if excitation is not None:
        return read_excitation_csv(excitation), (Path(excitation),)
    ms = design_multisine(
        cfg.fs, parse_number("--samples", samples, int), parse_number("--fmin", fmin, float, " [Hz]"),
        parse_number("--fmax", fmax, float, " [Hz]"), grid=grid, rms=parse_number("--rms", rms, float, " [N m]"),
        seed=cfg.seed,
    )
    return ms, ()


def _multisine_run(fs_given: bool, excitation=None, periods=4, transient_periods=1, realizations=2, samples=20000,
                   fmin=1.0, fmax=500.0, grid="random-odd", rms=0.2, hold=None):
    """The runner of the multisine scenario (and of position-hold: ``hold``, the gains' options)."""
    from .simulator import multisine_run, position_hold_gains, position_hold_table

    def run(cfg):
        ms, inputs = _multisine(cfg, excitation, samples, fmin, fmax, grid, rms)
        if excitation is not None and not fs_given and ms.fs != cfg.fs:
            cfg = cfg.replace(fs=ms.fs)  # the bench runs at the excitation file's rate unless fs says otherwise
        extra = {}
        if hold is not None:
            gains = position_hold_gains(cfg.plant, parse_number("--bandwidth", hold["bandwidth"], float, " [Hz]"))
            for key in ("kp", "kd", "ki", "tau_d"):
                v = parse_number(f"--{key.replace('_', '-')}", hold[key], float)
                if v is not None:
                    gains[key] = v
            extra["controller"], extra["controller_table"] = position_hold_table(cfg, **gains)
        simlog = multisine_run(
            cfg, ms, periods=parse_number("--periods", periods, int),
            transient_periods=parse_number("--transient-periods", transient_periods, int),
            realizations=parse_number("--realizations", realizations, int), **extra,
        )
        return replace(simlog, inputs=tuple(inputs))

    return run


def _position_hold_run(fs_given: bool, bandwidth=5.0, kp=None, kd=None, ki=0.0, tau_d=None, **multisine):
    """The runner of the position-hold scenario: a PD/PID loop on theta_M, the multisine added as r."""
    _scenario_options("position-hold", _multisine_run, multisine, _position_hold_run)
    return _multisine_run(fs_given, **multisine, hold=dict(bandwidth=bandwidth, kp=kp, kd=kd, ki=ki, tau_d=tau_d))


def _vendor_jitter(jitter, columns, stamps):
    return 0.15 if jitter is None and columns == "vendor" and stamps == "uniform" else jitter  # a vendor logger's stamps


def simulate(scenario: str, *, plant: str | None = None, set=None, curve=None, fs=None, seed=0, delay_samples=None,
             tau_s_noise=None, current_noise=None, jitter=None, stamps: str = "uniform", drop_rate=None,
             ideal: bool = False, columns: str = "canonical", angle_unit: str = "counts", signals_table: bool = True,
             torque_decimals=6, angle_decimals=9, **options):
    """The bench simulator (``sysid simulate SCENARIO``): a log and its sidecar as a real bench writes them.

    Parameters
    ----------
    scenario : str
        ``multisine`` (open-loop identification), ``position-hold`` (closed-loop identification),
        ``noise`` and ``chirp`` (non-periodic identification: band-limited noise, a swept sine),
        ``stiffness`` (load held, triangular torque sweep), ``moving-joint`` (a LARA8-like joint
        swept through its range under gravity) or ``fleet`` (many joints at several dates). The
        closed-loop scenarios ``disturbance`` and ``reference`` are :func:`experiments.simulate`'s.
    plant : str, optional
        ``paper`` (Table 1, R = 1) or ``cobot`` (R = 101); default ``cobot`` for ``stiffness``,
        ``paper`` otherwise (``moving-joint`` has its own joint).
    set : mapping or sequence of str, optional
        Plant or bench settings: ``{"K": 80}`` or ``["K=80"]`` (SI units).
    curve : str, optional
        Stiffness curve ``linear``, ``cubic`` or ``three-segment`` (default: the plant's).
    fs : float, optional
        Sample rate [Hz] (default: paper 10000, cobot 4000).
    seed : int
        Seed of every random stream (bit-reproducible output).
    delay_samples : int, optional
        Actuation delay [samples] (default 1).
    tau_s_noise, current_noise : float, optional
        Torque-sensor and current-loop noise std [N m].
    jitter : float, optional
        Timestamps' maximum relative deviation of a time step (default 0.15 with vendor columns
        and uniform stamps, else 0).
    stamps : str
        ``uniform`` or ``logger`` (late-early pairs, heavy-tailed jitter, dropped samples).
    drop_rate : float, optional
        ``stamps="logger"``: fraction of the clock's slots without a sample (default 0.015).
    ideal : bool
        Every non-ideal effect off.
    columns : str
        ``canonical`` (SI, canonical names) or ``vendor`` (encoder counts, ms, mN m, 100 columns).
    angle_unit : str
        Vendor columns: ``counts`` or ``deg``.
    signals_table : bool
        Vendor columns: write the ``[signals]`` table into the sidecar (False: read with ``map``).
    torque_decimals, angle_decimals : int
        The logger's resolution: decimals in N m and rad.
    **options
        The scenario's own options, named as its flags (``sysid simulate SCENARIO --help``):
        multisine ``excitation, periods, transient_periods, realizations, samples, fmin, fmax, grid,
        rms``; position-hold those and ``bandwidth, kp, kd, ki, tau_d``; noise ``duration, cutoff, order,
        rms, position_loop``; chirp ``duration, fmin, fmax, sweep, tail, rms, position_loop``; stiffness ``amplitude,
        cycles, period, ramp``; moving-joint ``range, speeds, gravity, gravity_phase, tau_s,
        kinematic_error``; fleet ``robots, joints, dates, start, every_months, spread, k_drift,
        friction_drift, damping_drift, outliers, periods``.

    Returns
    -------
    sysid.simulator.SimLog
        The frame as written and its sidecar tables (``truth`` holds every setting used);
        ``.write(path)`` writes both, ``.to_dict()`` is what ``--json`` prints (without the
        paths). For ``fleet`` a :class:`sysid.fleetsim.SimFleet` (``.logs()``, ``.write(folder)``).
    """
    common = dict(set=set, curve=curve, fs=fs, seed=seed, delay_samples=delay_samples, tau_s_noise=tau_s_noise,
                  current_noise=current_noise, stamps=stamps, drop_rate=drop_rate, ideal=ideal, columns=columns,
                  angle_unit=angle_unit, signals_table=signals_table, torque_decimals=torque_decimals,
                  angle_decimals=angle_decimals)
    if scenario in ("disturbance", "reference"):
        raise InputError(f"scenario {scenario!r}: the closed loop with the joint-torque controllers is "
                         f"experiments.simulate({scenario!r}, ...)")
    if scenario == "fleet":
        bench = dict(common, plant=plant, jitter=jitter)
        defaults = dict(set=None, curve=None, fs=None, seed=seed, delay_samples=None, tau_s_noise=None,
                        current_noise=None, stamps="uniform", drop_rate=None, ideal=False, columns="canonical",
                        angle_unit="counts", signals_table=True, torque_decimals=6, angle_decimals=9, plant=None,
                        jitter=None)
        odd = [k for k in bench if bench[k] != defaults[k]]
        if odd:
            raise InputError(f"scenario 'fleet': {', '.join(odd)} do not apply (each joint type has its bench)")
        return _fleet(seed=seed, **options)
    runners = {"multisine": _scenario_multisine, "position-hold": _scenario_position_hold,
               "noise": _scenario_nonperiodic("noise", _noise_run), "chirp": _scenario_nonperiodic("chirp", _chirp_run),
               "stiffness": _scenario_stiffness, "moving-joint": _scenario_moving_joint}
    if scenario not in runners:
        raise InputError(f"scenario {scenario!r}: expected one of {', '.join(SCENARIOS)} "
                         "(disturbance and reference: experiments.simulate)")
    return runners[scenario](plant, jitter, common, options)


def _scenario_options(scenario: str, func: Callable, options: dict, *more: Callable) -> None:
    """Refuse an option that none of the runner factories ``func``, ``more`` takes."""

    known = [p.name for f in (func, *more) for p in inspect.signature(f).parameters.values()
             if p.name not in ("fs_given", "hold") and p.kind is not p.VAR_KEYWORD]
    odd = [k for k in options if k not in known]
    if odd:
        raise InputError(f"scenario {scenario!r}: unknown option {odd[0]!r}; expected one of {', '.join(known)}")


def _scenario_multisine(plant, jitter, common, options):
    _scenario_options("multisine", _multisine_run, options)
    run = _multisine_run(common["fs"] is not None, **options)
    return bench_simulation(run, plant=plant or "paper",
                            jitter=_vendor_jitter(jitter, common["columns"], common["stamps"]), **common)


def _scenario_position_hold(plant, jitter, common, options):
    run = _position_hold_run(common["fs"] is not None, **options)
    return bench_simulation(run, plant=plant or "paper",
                            jitter=_vendor_jitter(jitter, common["columns"], common["stamps"]), **common)


def _nonperiodic_run(kind: str, position_loop=0.0, **design):
    """The runner of the noise and chirp scenarios: the excitation open loop, or added as r to a PD
    position loop of ``position_loop`` Hz."""
    from .random_excitation import ChirpExcitation, NoiseExcitation
    from .simulator import nonperiodic_run, position_hold_gains, position_hold_table

    units = {"duration": (float, " [s]"), "cutoff": (float, " [Hz]"), "order": (int, ""), "rms": (float, " [N m]"),
             "fmin": (float, " [Hz]"), "fmax": (float, " [Hz]"), "tail": (float, " [s]")}
    values = {k: (parse_number(f"--{k}", v, *units[k]) if k in units else v) for k, v in design.items()}
    bw = parse_number("--position-loop", position_loop, float, " [Hz]")
    if bw < 0:
        raise InputError(f"--position-loop {position_loop}: expected a bandwidth >= 0 [Hz]")

    def run(cfg):
        exc = (NoiseExcitation(fs=cfg.fs, seed=cfg.seed, **values) if kind == "noise"
               else ChirpExcitation(fs=cfg.fs, **values))
        ctrl = table = None
        if bw:
            ctrl, table = position_hold_table(cfg, **position_hold_gains(cfg.plant, bw))
        return nonperiodic_run(cfg, exc, controller=ctrl, controller_table=table)

    return run


def _noise_run(duration=40.0, cutoff=300.0, order=4, rms=0.3, position_loop=0.0):
    return _nonperiodic_run("noise", position_loop, duration=duration, cutoff=cutoff, order=order, rms=rms)


def _chirp_run(duration=40.0, fmin=0.5, fmax=300.0, sweep="log", tail=0.0, rms=0.3, position_loop=0.0):
    return _nonperiodic_run("chirp", position_loop, duration=duration, fmin=fmin, fmax=fmax, sweep=sweep, tail=tail,
                            rms=rms)


def _scenario_nonperiodic(kind: str, func: Callable):
    def scenario(plant, jitter, common, options):
        _scenario_options(kind, func, options)
        common = dict(common, fs=2000.0 if common["fs"] is None else common["fs"])  # the cobot logger's rate
        return bench_simulation(func(**options), plant=plant or "cobot",
                                jitter=_vendor_jitter(jitter, common["columns"], common["stamps"]), **common)

    return scenario


def _stiffness_run(amplitude=None, cycles=3, period=10.0, ramp=0.2):
    from .simulator import default_sweep_amplitude, stiffness_sweep

    def run(cfg):
        amp = parse_number("--amplitude", amplitude, float, " [N m]")
        return stiffness_sweep(cfg, amp if amp is not None else default_sweep_amplitude(cfg),
                               cycles=parse_number("--cycles", cycles, int),
                               period=parse_number("--period", period, float, " [s]"),
                               ramp=parse_number("--ramp", ramp, float, " [s]"))

    return run


def _scenario_stiffness(plant, jitter, common, options):
    _scenario_options("stiffness", _stiffness_run, options)
    return bench_simulation(_stiffness_run(**options), plant=plant or "cobot",
                            jitter=_vendor_jitter(jitter, common["columns"], common["stamps"]), **common)


def _moving_joint_run(range=(-2.6, 2.6), speeds=(0.2, 0.4), gravity=65.0, gravity_phase=0.0, tau_s="current",
                      kinematic_error=True):
    from . import simulator as sim

    lo, hi = _moving_range(range)
    if isinstance(speeds, str):
        try:
            speeds = tuple(float(v) for v in speeds.split(","))
        except ValueError:
            raise InputError(f"--speeds {speeds!r}: expected joint speeds in rad/s separated by commas") from None
    speed_v = tuple(parse_number("--speeds", v, float, " [rad/s]") for v in speeds)
    g = parse_number("--gravity", gravity, float, " [N m]")
    ph = parse_number("--gravity-phase", gravity_phase, float, " [rad]")

    def base(seed_v):
        cfg = sim.lara8_like_bench(seed=seed_v, gravity=g, gravity_phase=ph)
        return cfg if kinematic_error else cfg.replace(kinematic_error=())

    def run(cfg):
        return sim.moving_joint_sweep(cfg, lo=lo, hi=hi, speeds=speed_v, tau_s=tau_s)

    return run, base


def _moving_range(value) -> tuple[float, float]:
    if isinstance(value, str):
        lo, sep, hi = value.partition(":")
        lo_v = parse_number("--range", lo, float, " [rad]") if sep else None
        hi_v = parse_number("--range", hi, float, " [rad]") if sep else None
    else:
        try:
            lo_v, hi_v = (parse_number("--range", v, float, " [rad]") for v in value)
        except (TypeError, ValueError):
            lo_v = hi_v = None
    if lo_v is None or hi_v is None:
        raise InputError(f"--range {value!r}: expected LO:HI in rad")
    return lo_v, hi_v


def _scenario_moving_joint(plant, jitter, common, options):
    _scenario_options("moving-joint", _moving_joint_run, options)
    for name, default in (("plant", None), ("curve", None), ("delay_samples", None), ("ideal", False)):
        value = plant if name == "plant" else common[name]
        if value != default:
            raise InputError(f"scenario 'moving-joint': {name} does not apply (the joint is a LARA8-like one; "
                             "change it with set)")
    run, base = _moving_joint_run(**options)
    if jitter is None and common["columns"] == "vendor":
        jitter = 0.15
    return bench_simulation(run, plant="cobot", jitter=jitter, base=base, **common)


def _fleet(robots=6, joints=3, dates=4, start="2024-01-15", every_months=6, spread=0.03, k_drift=-0.01,
           friction_drift=0.10, damping_drift=0.05, outliers=None, periods=5, seed=0):
    import datetime as dt

    from .fleetsim import FleetOutlier, FleetSpec, SimFleet, fleet_dates, parse_outlier

    if isinstance(start, dt.date):
        first = start
    else:
        try:
            first = dt.date.fromisoformat(str(start))
        except ValueError:
            raise InputError(f"--start {start!r}: expected a date YYYY-MM-DD") from None
    when = fleet_dates(first, parse_number("--dates", dates, int), parse_number("--every-months", every_months, int))
    planted = () if outliers is None else tuple(o if isinstance(o, FleetOutlier) else parse_outlier(o)
                                                for o in ([outliers] if isinstance(outliers, str) else outliers))
    spec = FleetSpec(
        robots=parse_number("--robots", robots, int), joints=parse_number("--joints", joints, int), dates=tuple(when),
        spread=parse_number("--spread", spread, float), k_drift=parse_number("--k-drift", k_drift, float),
        friction_drift=parse_number("--friction-drift", friction_drift, float),
        damping_drift=parse_number("--damping-drift", damping_drift, float),
        outliers=planted, seed=parse_number("--seed", seed, int),
    )
    if outliers is None:
        spec = spec.default_outliers()
    return SimFleet(spec=spec, periods=parse_number("--periods", periods, int))
