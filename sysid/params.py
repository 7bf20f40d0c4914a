"""Parameter files (schema ``sysid.params/1``, TOML): build, validate, read, write.

Layout (docs/file-formats.md)::

    schema = "sysid.params/1"
    [model]        structure, R
    [parameters]   J_M, J_L, D_M, D_L, K [SI], delay [s]
    [stddev]       one standard deviation, same keys and units
    [provenance]   tool version, inputs and their SHA-256, date, command line

Further tables (``[fit]``, ``[correlation]``, ``[stiffness]``, ...) are kept
as given. Writing then reading then writing gives the same bytes.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import tomli_w

from .errors import InputError
from .fileio import write_bytes
from .model import PARAMETER_NAMES, TwoMassParams

__all__ = ["SCHEMA", "ParamFile", "read_params", "write_params", "dumps_params", "loads_params"]

SCHEMA = "sysid.params/1"
_KEYS = PARAMETER_NAMES + ("delay",)


@dataclass(frozen=True)
class ParamFile:
    """Contents of a parameter file.

    ``parameters`` and ``stddev`` hold SI values keyed as in :data:`sysid.model.PARAMETER_NAMES`
    plus ``delay`` [s]. ``tables`` holds every other table (``fit``, ``stiffness``, ...).
    """

    R: float
    parameters: dict = field(default_factory=dict)
    stddev: dict = field(default_factory=dict)
    structure: str = "two-mass"
    provenance: dict = field(default_factory=dict)
    tables: dict = field(default_factory=dict)

    def two_mass(self) -> TwoMassParams:
        """The model parameters as a :class:`~sysid.model.TwoMassParams`."""
        return TwoMassParams.from_mapping(self.parameters, R=self.R)

    def has_model(self) -> bool:
        return all(k in self.parameters for k in PARAMETER_NAMES)

    @property
    def per_amp(self) -> bool:
        """True when the parameters are per N m/A (``[units] torque`` is a current: fitted from a
        torque logged in A without a torque constant)."""
        units = self.tables.get("units")
        return isinstance(units, dict) and str(units.get("torque", "")).startswith("A")

    def si_plant(self, source: str = "parameter file") -> TwoMassParams:
        """:meth:`two_mass` for a controller, which needs SI values; InputError when :attr:`per_amp`."""
        if self.per_amp:
            raise InputError(
                f"{source}: the parameters are per N m/A ([units] torque: a current fitted without a torque "
                "constant), the controllers need them in SI; refit with --torque-constant KT [N m/A]"
            )
        return self.two_mass()

    def to_doc(self) -> dict:
        doc: dict = {"schema": SCHEMA, "model": {"structure": self.structure, "R": float(self.R)}}
        if self.parameters:
            doc["parameters"] = {k: float(v) for k, v in self.parameters.items()}
        if self.stddev:
            doc["stddev"] = {k: float(v) for k, v in self.stddev.items()}
        for name, table in self.tables.items():
            doc[name] = table
        if self.provenance:
            doc["provenance"] = self.provenance
        return doc


def _check_value(where: str, key: str, value, allow_zero: bool, signed: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} = {value!r} is not a number") from None
    if not math.isfinite(v):
        raise InputError(f"{where}: {key} = {value!r} is not finite")
    if (v < 0 and not signed) or (v == 0 and not allow_zero):
        raise InputError(f"{where}: {key} = {value!r} must be {'>= 0' if allow_zero else '> 0'}")
    return v


def from_doc(doc: dict, source: str = "parameter file", require_model: bool = True) -> ParamFile:
    """Validate a parsed TOML document and build a :class:`ParamFile`."""
    schema = doc.get("schema")
    if schema != SCHEMA:
        raise InputError(f"{source}: schema = {schema!r}, expected {SCHEMA!r}")
    model = doc.get("model")
    if not isinstance(model, dict) or "R" not in model:
        raise InputError(f"{source}: [model] table with the gear ratio R is missing")
    R = _check_value(f"{source} [model]", "R", model["R"], allow_zero=False)
    params = doc.get("parameters", {})
    stddev = doc.get("stddev", {})
    if not isinstance(params, dict) or not isinstance(stddev, dict):
        raise InputError(f"{source}: [parameters] and [stddev] must be tables")
    if require_model:
        for key in PARAMETER_NAMES:
            if key not in params:
                raise InputError(f"{source} [parameters]: {key} is missing")
    checked = {}
    for key, value in params.items():
        checked[key] = _check_value(f"{source} [parameters]", key, value, allow_zero=key not in ("J_M", "J_L", "K"),
                                    signed=key == "delay")  # a measured input's delay may be negative
    sd = {key: _check_value(f"{source} [stddev]", key, v, allow_zero=True) for key, v in stddev.items()}
    reserved = {"schema", "model", "parameters", "stddev", "provenance"}
    tables = {k: v for k, v in doc.items() if k not in reserved}
    return ParamFile(
        R=R,
        parameters=checked,
        stddev=sd,
        structure=str(model.get("structure", "two-mass")),
        provenance=doc.get("provenance", {}),
        tables=tables,
    )


def dumps_params(pf: ParamFile) -> str:
    return tomli_w.dumps(pf.to_doc())


def loads_params(text: str, source: str = "parameter file", require_model: bool = True) -> ParamFile:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise InputError(f"{source}: not valid TOML ({exc})") from None
    return from_doc(doc, source, require_model)


def read_params(path: str | Path, require_model: bool = True) -> ParamFile:
    """Read and validate a parameter file; ``require_model=False`` accepts stiffness-only files."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: parameter file not found")
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a TOML text file") from None
    return loads_params(text, str(path), require_model)


def write_params(path: str | Path, pf: ParamFile) -> Path:
    """Write atomically; validates first so that nothing invalid reaches disk."""
    text = dumps_params(pf)
    loads_params(text, str(path), require_model=pf.has_model())
    return write_bytes(path, text.encode("utf-8"))
