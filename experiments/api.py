"""The Python API of the evaluation stage: ``experiments.evaluate`` and ``experiments.simulate``.

:func:`evaluate` is ``sysid evaluate``: it reads the inputs (logs, parameter files), runs
:func:`experiments.evaluation.evaluate_logs` or :func:`~experiments.evaluation.evaluate_paper` and
returns the :class:`~experiments.evaluation.Evaluation` whose ``.to_dict()`` is what
``--json`` prints. :func:`simulate` adds the closed-loop scenarios with the joint-torque
controllers (``disturbance``, ``reference``) to :func:`sysid.simulate`.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Callable, Sequence

from sysid.api import _is_log, _paramfile, bench_simulation, parse_number, read_logs
from sysid.errors import InputError

__all__ = ["evaluate", "simulate", "CLOSED_LOOP_SCENARIOS"]

#: The scenarios :func:`simulate` runs itself (the others go to :func:`sysid.simulate`).
CLOSED_LOOP_SCENARIOS = ("disturbance", "reference")


def _plant(params):
    """The identified plant (:class:`~sysid.model.TwoMassParams`) of a path, ParamFile, FitRun or plant."""
    from sysid.model import TwoMassParams

    if isinstance(params, TwoMassParams):
        return params
    return _paramfile(params).si_plant(str(params) if isinstance(params, (str, Path)) else "--params")


def _curve(stiffness, plant, params=None):
    """``(K(dtheta) curve, its name)`` of a parameter file with ``[stiffness]`` or a StiffnessResult."""
    from experiments.evaluation import curve_from_stiffness_table
    from sysid.stiffness_analysis import StiffnessResult

    if isinstance(stiffness, StiffnessResult):
        table, R, where, name = stiffness.to_table(), stiffness.R, "the stiffness result", "the stiffness result"
    else:
        sf = _paramfile(stiffness, require_model=False)
        table, R = sf.tables.get("stiffness"), sf.R
        where = str(stiffness) if isinstance(stiffness, (str, Path)) else "the parameter file"
        name = Path(stiffness).name if isinstance(stiffness, (str, Path)) else "the parameter file"
        if not isinstance(table, dict):
            raise InputError(f"{where}: no [stiffness] table (expected the output of `sysid stiffness`)")
    if not math.isclose(R, plant.R, rel_tol=1e-9):
        of = f" of {params}" if isinstance(params, (str, Path)) else ""
        raise InputError(f"{where}: [model] R = {R:g} but the plant{of} has R = {plant.R:g}; "
                         "the K(dtheta) curve must come from the same joint")
    curve = curve_from_stiffness_table(table, where=f"{where} [stiffness]")
    return curve, f"{table.get('model', '?')} from {name}"


def evaluate(logs=None, params=None, *, stiffness=None, kn_ratios: Sequence[float] | str = (0.2, 1.0, 5.0),
             scenario: str | None = None, dl_cutoff: float = 30.0, diagnose: bool = True, duration: float = 3.0,
             amplitude: float = 0.5, freq: float = 1.0, map=None, meta=None, joint=None, fs=None,
             torque_constant=None, progress: Callable[..., None] | None = None):
    """Replay logged experiments through each controller's reconstruction and compare the
    controllers with the identified plant (``sysid evaluate``).

    Parameters
    ----------
    logs : path, Log, or sequence of them, optional
        Closed-loop logs whose sidecars carry a ``[controller]`` table (docs/controllers.md).
    params : path, ParamFile, FitRun or TwoMassParams
        The identified plant (required with logs).
    stiffness : path, ParamFile or StiffnessResult, optional
        A K(dtheta) curve of the same joint: the time responses then run on the bench simulator
        with it (otherwise on the linear discrete loop).
    kn_ratios : sequence of float or str
        K_n / K of the Conv2 variants (``"0.2,1,5"`` as on the command line).
    scenario : str, optional
        ``"paper"``: the paper's setting without a log (Table 1, the documented gains).
    dl_cutoff : float
        Low-pass of the d_L recovery [Hz].
    diagnose : bool
        Search for the change that explains a mismatching replay.
    duration, amplitude, freq : float
        ``scenario="paper"``: length [s], load disturbance amplitude [N m] and frequency [Hz].
    map, meta, joint, fs, torque_constant : optional
        How log paths are read (:func:`sysid.read_log`).
    progress : callable, optional
        Called as ``progress()`` after each step (``len(logs) + 4 + len(kn_ratios)`` steps).

    Returns
    -------
    experiments.evaluation.Evaluation
        ``.to_dict()`` is what ``sysid evaluate --json`` prints, ``.table()`` its text summary,
        ``.plot(kn_ratio)`` the paper's Figs. 10-12.
    """
    from experiments.evaluation import evaluate_logs, evaluate_paper, parse_kn_ratios
    from sysid.conventions import logs_notes

    ratios = parse_kn_ratios(kn_ratios if isinstance(kn_ratios, str) else ",".join(str(r) for r in kn_ratios))
    if scenario is not None:
        if scenario != "paper":
            raise InputError(f"--scenario {scenario!r}: expected 'paper'")
        if logs:
            raise InputError("--scenario paper runs without logs; give either LOG... or --scenario paper")
        return evaluate_paper(ratios, duration=parse_number("--duration", duration, float, " [s]"),
                              amplitude=parse_number("--amplitude", amplitude, float, " [N m]"),
                              freq_hz=parse_number("--freq", freq, float, " [Hz]"))
    if not logs:
        raise InputError("evaluate: give one or more LOG files (with a [controller] sidecar), or --scenario paper")
    if params is None:
        raise InputError("evaluate: --params PARAMS (the identified plant, a sysid.params/1 file) is required with logs")
    items = [logs] if isinstance(logs, (str, Path)) or _is_log(logs) else list(logs)
    if meta is not None and len(items) > 1:
        raise InputError("--meta applies to one log; give each log its LOG.toml sidecar instead")
    plant = _plant(params)
    curve, curve_name = _curve(stiffness, plant, params) if stiffness is not None else (None, None)
    read = read_logs(items, dict(map=map, meta=meta, joint=joint, fs=fs, torque_constant=torque_constant))
    ev = evaluate_logs(read, plant, ratios, curve=curve, curve_name=curve_name,
                       dl_cutoff_hz=parse_number("--dl-cutoff", dl_cutoff, float, " [Hz]"), diagnose=diagnose,
                       progress=progress)
    return replace(ev, conventions=tuple(logs_notes(read, plant.R)))


def _pid(pid):
    from experiments.controllers import PIDGains

    if pid is None or isinstance(pid, PIDGains):
        return pid
    parts = [p.strip() for p in pid.split(",")] if isinstance(pid, str) else list(pid)
    if len(parts) != 4:
        raise InputError(f"--pid {pid!r}: expected four numbers KP,KI,KD,TAU_D")
    return PIDGains(*(parse_number("--pid", p, float) for p in parts))


def simulate(scenario: str, *, controller: str = "prop", motor_dob: bool = False, kn_ratio: float = 1.0,
             duration: float | None = None, amplitude: float | None = None, freq: float = 1.0, pid=None,
             tau_q: float = 0.02, kind: str = "step", start: float = 0.1, disturbance: float = 0.0,
             plant: str = "paper", jitter: float | None = 0.0, **options):
    """The bench simulator with the closed-loop scenarios (``sysid simulate disturbance|reference``).

    Parameters
    ----------
    scenario : str
        ``disturbance`` (the paper's experiment: joint torque 0 N m control under a sinusoidal
        load disturbance d_L) or ``reference`` (a joint torque reference step, sine or square);
        every other scenario is passed to :func:`sysid.simulate`.
    controller : str
        ``conv1`` (PID), ``conv2`` (torsion-angle DOB) or ``prop`` (filtered DOB).
    motor_dob : bool
        Add the motor-side DOB (conv1, prop).
    kn_ratio : float
        Conv2's nominal stiffness K_n = kn_ratio * K.
    duration : float, optional
        Length of the log [s] (default 3 for disturbance, 1 for reference).
    amplitude : float, optional
        Load disturbance amplitude [N m] (disturbance, default 0.5) or joint torque reference
        amplitude [N m] (reference, default 0.1).
    freq : float
        Disturbance frequency, or the frequency of a sine or square reference [Hz].
    pid : str, sequence of 4 floats or PIDGains, optional
        ``KP,KI,KD,TAU_D`` (default: the paper setting's gains, :mod:`experiments.paper`).
    tau_q : float
        DOB time constant of Q(s) [s].
    kind, start, disturbance : optional
        Reference: ``step``, ``sine`` or ``square``; the time it starts [s]; a 1 Hz load
        disturbance of this amplitude [N m] on top.
    plant, jitter, **options
        The bench options of :func:`sysid.simulate` (``jitter`` defaults to 0 here).

    Returns
    -------
    sysid.simulator.SimLog
    """
    from experiments.closedloop import bench_spec, disturbance_experiment, reference_experiment
    import sysid.api

    if scenario not in CLOSED_LOOP_SCENARIOS:
        return sysid.api.simulate(scenario, plant=plant, jitter=jitter, **options)
    if controller not in ("conv1", "conv2", "prop"):
        raise InputError(f"--controller {controller!r}: expected conv1, conv2 or prop")
    gains = _pid(pid)
    own = ("kind", "start", "disturbance")
    if scenario == "disturbance":
        given = [k for k, v, d in zip(own, (kind, start, disturbance), ("step", 0.1, 0.0)) if v != d]
        if given:
            raise InputError(f"scenario 'disturbance': {', '.join(given)} apply to the reference scenario")
    duration = (3.0 if scenario == "disturbance" else 1.0) if duration is None else duration
    amplitude = (0.5 if scenario == "disturbance" else 0.1) if amplitude is None else amplitude

    def run(cfg):
        spec = bench_spec(cfg, controller, motor_dob, parse_number("--kn-ratio", kn_ratio, float), pid=gains,
                          tau_q=parse_number("--tau-q", tau_q, float, " [s]"))
        common = dict(duration=parse_number("--duration", duration, float, " [s]"),
                      amplitude=parse_number("--amplitude", amplitude, float, " [N m]"),
                      freq_hz=parse_number("--freq", freq, float, " [Hz]"))
        if scenario == "disturbance":
            return disturbance_experiment(cfg, spec, **common)
        return reference_experiment(cfg, spec, kind=kind, start=parse_number("--start", start, float, " [s]"),
                                    disturbance_amplitude=parse_number("--disturbance", disturbance, float, " [N m]"),
                                    **common)

    return bench_simulation(run, plant=plant, jitter=jitter, **options)
