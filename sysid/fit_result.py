"""The result of a grey-box fit (:class:`FitResult`) and the parsing of fixed parameters.

A :class:`FitResult` holds the estimates, their covariance, the residual test, the warnings
and the torque terms; ``fit_table()`` is the ``[fit]`` table of the parameter file,
``to_paramfile()`` the parameter file.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .errors import InputError
from .frf_data import FRFData
from .friction import CoulombEstimate
from .likelihood import ResidualCheck
from .model import TwoMassParams
from .params import ParamFile
from .stats import NORMAL_975
from .twomass import FIT_NAMES, FIXABLE_NAMES, fitted_frf
from .uncertainty import Uncertainty
from .units import parameter_units

__all__ = [
    "FitResult",
    "parse_fix",
]


@dataclass(frozen=True)
class FitResult:
    """Result of :func:`fit_two_mass`.

    Attributes
    ----------
    params : TwoMassParams
        Estimates (SI; delay [s]), fixed values included.
    stddev : dict
        One standard deviation of every name of :data:`FIT_NAMES` (0 for fixed ones), SI units.
    cov : ndarray (n_free, n_free)
        Covariance of the free parameters in their units, order ``names``.
    names : tuple of str
        Free parameters.
    correlation : ndarray (n_free, n_free)
    fixed : dict
        Fixed parameters and their values.
    cost, expected_cost, cost_std : float
        ``V = sum e^H C^-1 e`` at the optimum, its expected value and spread for an adequate model.
    normalized_cost : float
        ``cost / expected_cost`` (about 1 when model and noise levels are adequate).
    fit_percent : dict
        Per output ``100 (1 - RMS_k |G_meas - G_model| / |G_meas|)``.
    residual_check : ResidualCheck
    warnings : list of str
    converged : bool
    n_iter : int
        Function evaluations of the final local fit.
    frf : FRFData
        The data fitted.
    dof : int or None
        Degrees of freedom of the covariance weighting (None: taken as exact).
    method : str
        Estimator description.
    starts : int
        Number of starting points tried.
    initial : TwoMassParams
        The data-driven starting point (best of the candidates).
    friction : CoulombEstimate or None
        Motor Coulomb friction, when estimated from logs (:func:`fit_logs`).
    lag : float
        Actuator lag time constant [s] (0 unless estimated or fixed); its stddev is ``stddev["lag"]``.
    fs : float or None
        Sample rate [Hz] of the sampled-data (zero-order hold) model, None for the continuous one.
    k_ground : float
        Motor stiffness to ground [N m/rad] (0 unless estimated or fixed); stddev ``stddev["k_ground"]``.
    torques : dict
        Coefficient name -> ``(value, stddev)`` [N m] of the :class:`TorqueTerm` torques fitted
        (friction ``coulomb_m``, ``stribeck_m``, ``coulomb_l``, ...; cogging ``cogging6_sin``, ...).
    torque_terms : tuple of TorqueTerm
        Those torques' terms (their measured FRFs), as the fit modelled them.
    covariance : str
        ``"model"``: ``(b / a) (J^T J)^-1`` from the noise covariance (SML); ``"sandwich"``: from
        the residuals (:func:`sandwich_cov`), for FRFs estimated from logs.
    """

    params: TwoMassParams
    stddev: dict
    cov: np.ndarray
    names: tuple
    correlation: np.ndarray
    fixed: dict
    cost: float
    expected_cost: float
    cost_std: float
    normalized_cost: float
    fit_percent: dict
    residual_check: ResidualCheck
    warnings: list
    converged: bool
    n_iter: int
    frf: FRFData
    dof: int | None = None
    method: str = "ml"
    starts: int = 1
    initial: TwoMassParams | None = None
    friction: "CoulombEstimate | None" = None
    lag: float = 0.0
    friction_load: "CoulombEstimate | None" = None
    fs: float | None = None
    k_ground: float = 0.0
    torques: dict = field(default_factory=dict)
    torque_terms: tuple = ()
    covariance: str = "model"
    #: the input is a measured signal (continuous model, delay of either sign)
    measured_input: bool = False
    #: which uncertainty ``stddev`` is and why (:func:`with_model_error`); None: the fit's own
    uncertainty: "Uncertainty | None" = None
    #: the automatic cogging scan: ``{"tried": [orders], "found": [orders], "motor_range": rad}``
    #: (empty when not run)
    cogging_scan: dict = field(default_factory=dict)
    #: the whitened problem and its optimum (for score tests of further terms)
    problem: tuple = field(default=(), repr=False, compare=False)

    @property
    def per_amp(self) -> bool:
        """True when the torque was a current without a torque constant (K_t = 1): the inertias,
        damping and stiffness are then per N m/A."""
        return isinstance(self.frf.meta, dict) and self.frf.meta.get("torque_unit") == "A"

    @property
    def units(self) -> dict:
        """Units of the parameters as reported (``... per N m/A`` when :attr:`per_amp`)."""
        return parameter_units(self.per_amp)

    def interval95(self) -> dict:
        """95 % confidence intervals (normal approximation) for every parameter, SI units."""
        z = NORMAL_975
        values = self.params.as_dict()
        return {n: (values[n] - z * self.stddev[n], values[n] + z * self.stddev[n]) for n in FIT_NAMES}

    def model(self) -> np.ndarray:
        """Model FRF at the data's lines (nf, ny), as fitted (sampled-data model when ``fs``)."""
        return fitted_frf(self.params, self.frf.f, self.frf.outputs, lag=self.lag, fs=self.fs, k_ground=self.k_ground)

    def fit_table(self) -> dict:
        """The ``[fit]`` table of the parameter file."""
        table = {
            "method": self.method,
            "outputs": list(self.frf.outputs),
            "lines": int(len(self.frf.f)),
            "band_hz": [float(self.frf.f[0]), float(self.frf.f[-1])],
            "dof": int(self.dof) if self.dof is not None else -1,
            "cost": float(self.cost),
            "expected_cost": float(self.expected_cost),
            "normalized_cost": float(self.normalized_cost),
            "fit_percent": {k: float(v) for k, v in self.fit_percent.items()},
            "converged": bool(self.converged),
            "function_evaluations": int(self.n_iter),
            "model": "sampled-zoh" if self.fs else "continuous",
            "input": "measured" if self.measured_input else "command",
            "covariance": self.covariance,
            "starts": int(self.starts),
            "fixed": {k: float(v) for k, v in self.fixed.items()},
            "residual_check": self.residual_check.summary(),
            "warnings": list(self.warnings),
        }
        if self.fs:
            table["fs"] = float(self.fs)
            table["delay_before_hold"] = float(self.params.delay - 0.5 / self.fs)
        if self.lag or "lag" in self.stddev:  # estimated or fixed: the model needs it
            table["actuator_lag"] = float(self.lag)
            table["actuator_lag_stddev"] = float(self.stddev.get("lag", 0.0))
        if self.k_ground or "k_ground" in self.stddev:
            table["motor_ground_stiffness"] = float(self.k_ground)
            table["motor_ground_stiffness_stddev"] = float(self.stddev.get("k_ground", 0.0))
        if self.friction is not None:
            table["friction"] = self.friction.as_table()
        if self.friction_load is not None:
            table["friction_load"] = self.friction_load.as_table()
        if self.torques:
            table["torques"] = {n: {"value": v, "stddev": sd} for n, (v, sd) in self.torques.items()}
        if self.uncertainty is not None:
            table["uncertainty"] = self.uncertainty.to_dict()
        if self.cogging_scan:
            table["cogging_scan"] = {k: [int(n) for n in v] if isinstance(v, list) else float(v)
                                     for k, v in self.cogging_scan.items()}
        return table

    def units_table(self) -> dict:
        """The ``[units]`` table of the parameter file: each parameter's unit, and the torque's."""
        table = {n: u for n, u in self.units.items() if n in FIT_NAMES}
        table["torque"] = ("A (a current, no torque constant: K_t = 1, the parameters are per N m/A)"
                           if self.per_amp else "N m")
        return table

    def correlation_table(self) -> dict:
        return {"names": list(self.names), "matrix": [[float(x) for x in row] for row in self.correlation]}

    def to_paramfile(self, provenance: dict | None = None) -> ParamFile:
        """The parameter file (docs/file-formats.md) with ``[fit]`` and ``[correlation]`` tables."""
        values = self.params.as_dict()
        return ParamFile(
            R=self.params.R,
            parameters={n: float(values[n]) for n in FIT_NAMES},
            stddev={n: float(self.stddev[n]) for n in FIT_NAMES},
            provenance=dict(provenance or {}),
            tables={"fit": self.fit_table(), "correlation": self.correlation_table(), "units": self.units_table()},
        )


# --------------------------------------------------------------------------- helpers
def parse_fix(entries) -> dict:
    """Parse ``NAME=VALUE`` strings (``--fix K=93.6``) into a dict of SI floats."""
    out: dict = {}
    for entry in entries or ():
        if "=" not in entry:
            raise InputError(f"--fix {entry!r}: expected NAME=VALUE with NAME one of {', '.join(FIXABLE_NAMES)}")
        name, text = (x.strip() for x in entry.split("=", 1))
        if name not in FIXABLE_NAMES:
            raise InputError(f"--fix {entry!r}: unknown parameter {name!r}, expected one of {', '.join(FIXABLE_NAMES)}")
        try:
            value = float(text)
        except ValueError:
            raise InputError(f"--fix {entry!r}: {text!r} is not a number") from None
        out[name] = value
    return out


def check_fix(fix: dict) -> dict:
    fixed = {}
    for name, value in (fix or {}).items():
        if name not in FIXABLE_NAMES:
            raise InputError(f"fix: unknown parameter {name!r}, expected one of {', '.join(FIXABLE_NAMES)}")
        v = float(value)
        if name == "k_ground":  # a spring to ground of either sign
            if not math.isfinite(v):
                raise InputError(f"fix: k_ground = {value!r} must be finite")
            fixed[name] = v
            continue
        if not math.isfinite(v) or v < 0 or (v == 0 and name in ("J_M", "J_L", "K")):
            rule = "> 0" if name in ("J_M", "J_L", "K") else ">= 0"
            raise InputError(f"fix: {name} = {value!r} must be finite and {rule}")
        if v == 0 and name in ("D_M", "D_L"):
            raise InputError(f"fix: {name} = 0 cannot be fitted around (log parametrization); use a small value > 0")
        fixed[name] = v
    return fixed
