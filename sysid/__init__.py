"""sysid: identify elastic robot joints from their logs.

The Python API offers what the command line does (docs/api.md)::

    import sysid
    log = sysid.read_log("run1.csv.gz")          # canonical SI signals; the sidecar run1.toml applies
    fit = sysid.fit([log])                       # two-mass fit: fit.params, fit.stddev, fit.to_dict()
    frf = sysid.frf([log], band=(2, 200))        # FRFData; sysid.fit(frf) fits it
    st = sysid.stiffness("sweep.csv.gz")         # StiffnessResult: K(dtheta), hysteresis, lost motion
    sim = sysid.simulate("multisine", seed=1)    # a simulated log: sim.write("bench.csv.gz")

Every result's ``.to_dict()`` is the object the command's ``--json`` prints and ``.plot()``
returns ``(fig, axes)``. Bad input raises :class:`InputError` with the command's one-line message.
The evaluation of joint-torque controllers is ``experiments.evaluate``. The result types are
imported when first used, so that ``import sysid`` stays light.
"""

from __future__ import annotations

from .api import fit, frf, info, read_log, simulate, stiffness
from .errors import ConvergenceError, InputError

__all__ = [
    "read_log", "info", "frf", "fit", "stiffness", "simulate",
    "Log", "LogInfo", "FRFData", "FitRun", "FitOptions", "FitResult", "StiffnessResult", "SimLog", "SimFleet",
    "TwoMassParams", "ParamFile", "InputError", "ConvergenceError", "sample_logs_dir",
]

#: The result and data types, by the module that defines them (imported on first use).
_LAZY = {
    "Log": "logs", "LogInfo": "loginfo", "FRFData": "frf_data", "FitRun": "fitjob", "FitOptions": "fitjob",
    "FitResult": "fit_result", "StiffnessResult": "stiffness_analysis", "SimLog": "simulator", "SimFleet": "fleetsim",
    "TwoMassParams": "model", "ParamFile": "params", "sample_logs_dir": "resources",
}


def __getattr__(name: str):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module 'sysid' has no attribute {name!r}")


def __dir__():
    return sorted(set(globals()) | set(__all__))
