"""One identification as ``sysid fit`` runs it: the options, the reading, the fit, the parameter file.

:class:`FitOptions` holds every option of ``sysid fit`` (log reading and fit alike) and
:func:`fit_files` runs one fit of one set of inputs with them. ``sysid fit`` calls it once;
``sysid batch`` calls it once per log in its workers, which is what makes a batch row equal a
single fit. An option added to the fit goes into :class:`FitOptions` (and its use into
:func:`fit_files`); the command line declares its flag once for both commands.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace as _replace
from pathlib import Path
from typing import Callable, Sequence

from .errors import InputError

__all__ = ["FitOptions", "FitRun", "fit_files", "fit_data", "read_inputs", "is_frf_input"]


@dataclass(frozen=True)
class FitOptions:
    """The options of one fit (``sysid fit`` flags), plain values so that they pickle to workers.

    Attributes
    ----------
    gear_ratio : float or None
        R; None: the sidecar's.
    no_delay, no_friction : bool
        Fix the input delay at 0; leave the friction out.
    lag, ground : bool or None
        Estimate the actuator lag / motor stiffness to ground (True), not (False), or decide from
        the data (None).
    cogging : tuple of int
        Cogging orders per motor revolution to model.
    scan_cogging : bool
        Look for further cogging orders in the data.
    fix : tuple of str
        ``NAME=VALUE`` entries (SI units, delay in s).
    maps : tuple of str
        ``SIGNAL=COLUMN[:UNIT]`` entries, over each log's sidecar ``[signals]``.
    meta : Path or None
        A sidecar for every log instead of each log's own.
    joint : int or None
        Joint number filled into ``{joint}`` of mapped column names (over ``[experiment] joint``).
    torque_constant : float or None
        K_t [N m/A] for signals mapped in A (over ``[experiment] torque_constant``).
    fs : float or None
        The controller's sample rate [Hz] behind the logs' stamps (over ``[experiment] fs``).
    band : str or (float, float) or None
        ``FMIN:FMAX`` [Hz]: only the lines in this band are fitted (``--band``).
    exclude : tuple
        ``FMIN:FMAX`` ranges [Hz] whose lines are left out (``--exclude``, repeatable).
    """

    gear_ratio: float | None = None
    no_delay: bool = False
    no_friction: bool = False
    lag: bool | None = None
    ground: bool | None = None
    cogging: tuple = ()
    scan_cogging: bool = True
    fix: tuple = ()
    maps: tuple = ()
    meta: Path | None = None
    joint: int | None = None
    torque_constant: float | None = None
    fs: float | None = None
    band: object = None
    exclude: tuple = ()

    def __post_init__(self) -> None:
        from .frf_data import parse_band

        if isinstance(self.band, str):
            object.__setattr__(self, "band", parse_band(self.band, "--band"))
        object.__setattr__(self, "exclude", tuple(parse_band(e, "--exclude") if isinstance(e, str) else tuple(e)
                                                  for e in (self.exclude or ())))
        if self.fs is not None:  # checked as the log reader checks it, before any log is read
            from .logs import _declared_fs

            object.__setattr__(self, "fs", _declared_fs(self.fs, "--fs"))
        # repeatable flags arrive as lists or None: tuples, so that options pickle and compare by value
        for name in ("cogging", "fix", "maps"):
            object.__setattr__(self, name, tuple(getattr(self, name) or ()))
        for name in ("no_delay", "no_friction", "scan_cogging"):
            object.__setattr__(self, name, bool(getattr(self, name)))

    def fixed(self) -> dict:
        """The ``--fix`` values, checked against the other options (one InputError line on a conflict)."""
        from .fit_result import parse_fix

        fixed = parse_fix(list(self.fix))
        if self.no_delay and "delay" in fixed and fixed["delay"] != 0:
            raise InputError(f"--no-delay with --fix delay={fixed['delay']:g}: give one of them")
        if self.lag is not None and "lag" in fixed:
            raise InputError(f"--lag with --fix lag={fixed['lag']:g}: estimate the lag or fix it, not both")
        if self.ground is not None and "k_ground" in fixed:
            raise InputError(f"--ground with --fix k_ground={fixed['k_ground']:g}: estimate it or fix it, not both")
        if any(n < 1 for n in self.cogging):
            raise InputError(f"--cogging {min(self.cogging)}: expected a positive order per motor revolution")
        if self.gear_ratio is not None and not self.gear_ratio > 0:
            raise InputError(f"--gear-ratio {self.gear_ratio!r}: expected a number > 0")
        return fixed

    def check(self) -> None:
        """Validate the options alone (before any input is read)."""
        self.fixed()


@dataclass(frozen=True)
class FitRun:
    """One fit as ``sysid fit`` runs it (:func:`fit_files`, :func:`fit_data`, :func:`sysid.fit`).

    Attributes
    ----------
    result : sysid.fit_result.FitResult
        The fit: estimates, covariance, residual check, the FRF fitted.
    paramfile : sysid.params.ParamFile
        The parameter file ``sysid fit --out`` writes (provenance included).
    logs : tuple of sysid.logs.Log
        The logs read (empty for an FRF).
    used : tuple of Path
        Every file read (inputs and sidecars), for provenance and reports.
    """

    result: object
    paramfile: object
    logs: tuple = ()
    used: tuple = field(default=())

    @property
    def params(self):
        """The estimates as :class:`sysid.model.TwoMassParams` (SI units; delay [s])."""
        return self.result.params

    @property
    def stddev(self) -> dict:
        """One standard deviation of each parameter, SI units (0 for a fixed one)."""
        return self.result.stddev

    @property
    def frf(self):
        """The :class:`~sysid.frf_data.FRFData` fitted (after the band and exclusions)."""
        return self.result.frf

    def to_dict(self) -> dict:
        """The object ``sysid fit --json`` prints, without ``out`` (the file the command wrote).

        Keys ``parameters``, ``stddev`` (SI units, delay [s]), ``R``, ``fit`` (the parameter
        file's ``[fit]`` table), ``correlation``, ``interval95`` and ``units``.
        """
        doc = self.paramfile.to_doc()
        return {
            "parameters": doc["parameters"], "stddev": doc["stddev"], "R": doc["model"]["R"], "fit": doc["fit"],
            "correlation": doc["correlation"],
            "interval95": {k: list(v) for k, v in self.result.interval95().items()}, "units": doc["units"],
        }

    def plot(self, kind: str = "bode", **kwargs):
        """The measured FRFs with the fitted model (``kind="bode"``, :func:`sysid.plots.bode_frf`) or
        the normalized residuals (``kind="residuals"``, :func:`sysid.plots.fit_residuals`).

        Returns ``(fig, axes)``.
        """
        from . import plots

        if kind == "bode":
            return plots.bode_frf(self.result.frf, self.result, **kwargs)
        if kind == "residuals":
            return plots.fit_residuals(self.result.frf, self.result, residual_check=self.result.residual_check,
                                       **kwargs)
        raise InputError(f"kind {kind!r}: expected bode or residuals")


def is_frf_input(path: Path) -> bool:
    """An FRF CSV (``sysid frf`` output or a foreign FRF) rather than a log: decided by its header."""
    from .frfio import is_frf_csv

    return is_frf_csv(Path(path))


def _log_options(options: FitOptions) -> bool:
    return bool(options.maps or options.meta or options.joint is not None or options.torque_constant is not None
                or options.fs is not None)


def read_inputs(inputs: Sequence[Path], options: FitOptions = FitOptions(),
                on_read: Callable[[], None] | None = None):
    """Read the inputs of a fit: ``(data, used)``, ``data`` a tuple of logs or one FRFData.

    Parameters
    ----------
    inputs : sequence of Path
        Multisine logs (several combine into one FRF) or one FRF CSV.
    options : FitOptions
        Its log-reading options apply to each log.
    on_read : callable, optional
        Called after each log is read (progress).

    Returns
    -------
    data : tuple of sysid.logs.Log or sysid.frf_data.FRFData
    used : list of Path
        The files read (inputs and sidecars).
    """
    inputs = [Path(p) for p in inputs]
    kinds = [is_frf_input(p) for p in inputs]
    if options.cogging and all(kinds):
        raise InputError(f"{inputs[0]}: --cogging needs logs (the motor angle), not an FRF CSV")
    if any(kinds) and not all(kinds):
        raise InputError(f"{inputs[kinds.index(True)]}: an FRF CSV cannot be combined with logs; fit one or the other")
    if all(kinds):
        from .frfio import read_frf_csv

        if len(inputs) > 1:
            raise InputError(f"{inputs[1]}: give one FRF CSV (combine logs with `sysid frf` first)")
        if _log_options(options):
            raise InputError(f"{inputs[0]}: --map, --meta, --joint, --torque-constant and --fs apply to logs, "
                             "not to an FRF CSV")
        return read_frf_csv(inputs[0]), inputs
    from .logs import read_log

    logs = []
    for p in inputs:
        logs.append(read_log(p, maps=list(options.maps), meta=options.meta, joint=options.joint,
                             torque_constant=options.torque_constant, fs=options.fs))
        if on_read is not None:
            on_read()
    return tuple(logs), inputs + [lg.meta_path for lg in logs if lg.meta_path is not None]


def fit_data(data, options: FitOptions = FitOptions(), used: Sequence[Path] = (),
             command: Sequence[str] | None = None, where: str | None = None) -> FitRun:
    """Fit the two-mass model to logs already read or to an FRF, as ``sysid fit`` does.

    Parameters
    ----------
    data : sequence of sysid.logs.Log, or sysid.frf_data.FRFData
        Multisine logs (combined into one FRF; their friction and cogging modelled) or an FRF.
    options : FitOptions
        The fit's options (its log-reading ones were applied when the logs were read).
    used : sequence of Path
        The files the data came from (recorded in the provenance).
    command : sequence of str, optional
        Command line recorded in the provenance (default: this process's).
    where : str, optional
        How to name an FRF without R in the message (default: its first source).

    Raises
    ------
    InputError
        Bad options, no gear ratio, or logs of different gear ratios (one line).
    """
    from .fileio import provenance
    from .frf_data import FRFData, select_lines
    from .frf_fit import fit_two_mass, with_model_error
    from .log_fit import fit_logs

    fixed = options.fixed()
    if isinstance(data, FRFData):
        logs = ()
        name = where or (data.sources[0] if data.sources else "the FRF")
        if options.cogging:
            raise InputError(f"{name}: --cogging needs logs (the motor angle), not an FRF")
        frf = select_lines(data, options.band, options.exclude)
        R = options.gear_ratio if options.gear_ratio is not None else frf.meta.get("R")
        missing = f"{name} has no R"
    else:
        logs = tuple(data)
        if not logs:
            raise InputError("no log given")
        R = options.gear_ratio if options.gear_ratio is not None else logs[0].gear_ratio
        missing = f"{logs[0].path}: no gear ratio in the sidecar ([experiment] R)"
        if options.gear_ratio is None:
            for lg in logs[1:]:
                if lg.gear_ratio is not None and R is not None and lg.gear_ratio != R:
                    raise InputError(f"{lg.path}: gear ratio {lg.gear_ratio:g} differs from {R:g} of {logs[0].path}")
    if R is None:
        raise InputError(f"{missing}; give --gear-ratio R")
    if not R > 0:
        raise InputError(f"--gear-ratio {R!r}: expected a number > 0")
    if not logs:
        res = with_model_error(fit_two_mass(frf, float(R), fix=fixed, estimate_delay=not options.no_delay,
                                            estimate_lag=options.lag, estimate_ground=options.ground))
        if not options.no_friction:  # the friction and cogging terms are measured from the logs' time signals
            res = _replace(res, warnings=["friction not estimated: an FRF holds no time signals, which the friction "
                                          "terms need (fit the logs themselves to model it)"]
                           + list(res.warnings))
    else:
        res = fit_logs(list(logs), float(R), fix=fixed, estimate_delay=not options.no_delay,
                       friction=not options.no_friction, estimate_lag=options.lag, estimate_ground=options.ground,
                       cogging_orders=tuple(options.cogging), scan_cogging=options.scan_cogging,
                       **({"band": options.band} if options.band is not None else {}),
                       **({"exclude": list(options.exclude)} if options.exclude else {}))
    known = {str(lg.path): lg.sha256 for lg in logs}
    used = list(dict.fromkeys(Path(p) for p in used))
    pf = res.to_paramfile(provenance(used, command=list(command) if command is not None else None, hashes=known))
    return FitRun(result=res, paramfile=pf, logs=logs, used=tuple(used))


def fit_files(inputs: Sequence[Path], options: FitOptions = FitOptions(),
              on_read: Callable[[], None] | None = None, command: Sequence[str] | None = None) -> FitRun:
    """Read the inputs and fit the two-mass model, as ``sysid fit INPUTS...`` does.

    Parameters
    ----------
    inputs : sequence of Path
        Multisine logs (several combine into one FRF) or one FRF CSV.
    options : FitOptions
    on_read : callable, optional
        Called after each log is read (progress).
    command : sequence of str, optional
        Command line recorded in the provenance (default: this process's).

    Raises
    ------
    InputError
        Bad inputs or options, one line naming the file or flag.
    """
    inputs = [Path(p) for p in inputs]
    options.fixed()
    data, used = read_inputs(inputs, options, on_read)
    return fit_data(data, options, used, command=command, where=str(inputs[0]))
