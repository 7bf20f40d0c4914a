"""FRF files: write and read :class:`sysid.frf_data.FRFData` as CSV (the I/O edge of the FRF stage).

Format ``sysid.frf/1``: a CSV file (gzip-compressed when the name ends in
``.gz``) whose first lines are a TOML header, each line prefixed by ``# ``::

    # schema = "sysid.frf/1"
    # input = "tau_m"
    # method = "bla"
    # dof = 14                      (absent: the covariance is taken as exact)
    # outputs = ["theta_m", "theta_l", "tau_s"]
    # sources = ["run1.csv"]
    # [meta]                        (R [-], fs [Hz], periods used/dropped, SNR, ...)
    # R = 1.0
    f_hz,theta_m_re,theta_m_im,...

Columns: ``f_hz`` [Hz], then per output ``<out>_re``, ``<out>_im`` (FRF
[rad/(N m)] for angles, [-] for ``tau_s``), ``<out>_mag_db`` (dB of the
magnitude in those units), ``<out>_phase_deg`` [deg], ``<out>_noise_std``,
``<out>_dist_std`` (standard deviations of ``G``, same unit as ``G``),
``<out>_coherence`` [-], ``<out>_noise_var``, ``<out>_dist_var`` (the
variances, so that a round trip is exact), then the full per-line covariance
of ``G`` across outputs: ``cov_<a>_<a>_re`` for each output and
``cov_<a>_<b>_re``, ``cov_<a>_<b>_im`` for each pair ``a`` before ``b``
(``cov[k, a, b] = E[dG_a conj(dG_b)]``); when the FRF is a best linear
approximation with its distortion in ``cov``, the same for the noise-only
covariance ``cov_noise`` as ``noisecov_<a>_<b>_re``/``_im``. Empty cells are missing values.
Numbers are written with 17 significant digits: reading gives back the same
floats.

A foreign FRF (measured elsewhere) may be a plain CSV without the header:
``f_hz`` and per output ``<out>_re``/``<out>_im`` (or ``<out>_mag_db`` and
``<out>_phase_deg``) and an uncertainty, ``<out>_noise_std`` (optionally
``<out>_dist_std``) or the ``cov_*`` columns. Outputs are the names
``theta_m``, ``theta_l``, ``tau_s`` found with their FRF columns. Without a
``dof`` the covariance is taken as exact.
"""

from __future__ import annotations

import gzip
import io
import json
import math
import tomllib
from pathlib import Path

import numpy as np
import pandas as pd

from .errors import InputError
from .fileio import write_bytes
from .frf_data import FRFData

__all__ = ["FRF_SCHEMA", "write_frf_csv", "read_frf_csv", "frf_frame", "is_frf_csv"]

FRF_SCHEMA = "sysid.frf/1"
_KNOWN = ("theta_m", "theta_l", "tau_s")


def _toml_safe(obj):
    """Plain TOML-serializable values: numpy scalars to Python, None dropped, tuples to lists."""
    if isinstance(obj, dict):
        return {str(k): _toml_safe(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, (list, tuple, np.ndarray)):
        return [_toml_safe(v) for v in (obj.tolist() if isinstance(obj, np.ndarray) else obj) if v is not None]
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return float(obj)
    if isinstance(obj, Path):
        return str(obj)
    if isinstance(obj, str):
        return obj
    return str(obj)


def _toml_value(v) -> str:
    """One TOML value on one line (arrays and tables inline)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, dict):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(x)}" for k, x in v.items()) + "}"
    raise TypeError(f"not a TOML value: {v!r}")


def _toml_key(k: str) -> str:
    return k if k and all(c.isalnum() or c in "_-" for c in k) else json.dumps(k)


def _header_lines(head: dict) -> list[str]:
    """Top-level keys, then each table as ``[name]`` with one ``key = value`` line per entry."""
    lines, tables = [], []
    for k, v in head.items():
        (tables if isinstance(v, dict) else lines).append((k, v))
    out = [f"{_toml_key(k)} = {_toml_value(v)}" for k, v in lines]
    for name, table in tables:
        out.append(f"[{_toml_key(name)}]")
        out.extend(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items())
    return out


def frf_frame(frf: FRFData) -> pd.DataFrame:
    """The CSV columns of an FRF as a DataFrame (see the module docstring)."""
    nf = len(frf.f)
    cols: dict[str, np.ndarray] = {"f_hz": np.asarray(frf.f, dtype=float)}
    nan = np.full(nf, np.nan)
    cov_diag = np.real(np.einsum("kii->ki", frf.cov))
    for j, out in enumerate(frf.outputs):
        g = frf.G[:, j]
        with np.errstate(divide="ignore"):
            cols[f"{out}_re"] = g.real
            cols[f"{out}_im"] = g.imag
            cols[f"{out}_mag_db"] = 20 * np.log10(np.abs(g))
            cols[f"{out}_phase_deg"] = np.degrees(np.angle(g))
        nv = frf.noise_var[:, j] if frf.noise_var is not None else cov_diag[:, j]
        dv = frf.dist_var[:, j] if frf.dist_var is not None else nan
        cols[f"{out}_noise_std"] = np.sqrt(nv)
        cols[f"{out}_dist_std"] = np.sqrt(dv)
        cols[f"{out}_coherence"] = frf.coherence[:, j] if frf.coherence is not None else nan
        cols[f"{out}_noise_var"] = np.asarray(nv, dtype=float)
        cols[f"{out}_dist_var"] = np.asarray(dv, dtype=float)
    ny = len(frf.outputs)
    for prefix, C in (("cov", frf.cov), ("noisecov", frf.cov_noise)):
        if C is None:
            continue
        for a in range(ny):
            for b in range(a, ny):
                name = f"{prefix}_{frf.outputs[a]}_{frf.outputs[b]}"
                cols[f"{name}_re"] = C[:, a, b].real
                if b != a:
                    cols[f"{name}_im"] = C[:, a, b].imag
    return pd.DataFrame(cols)


def _read_cov(path: Path, frame: pd.DataFrame, outputs: tuple, prefix: str) -> np.ndarray:
    """The per-line Hermitian covariance from the ``<prefix>_<a>_<b>_re/_im`` columns."""
    nf, ny = len(frame), len(outputs)
    cov = np.zeros((nf, ny, ny), complex)
    for a in range(ny):
        for b in range(a, ny):
            name = f"{prefix}_{outputs[a]}_{outputs[b]}"
            re = _finite(path, f"{name}_re", _column(path, frame, f"{name}_re"))
            if a == b:
                cov[:, a, a] = _finite(path, f"{name}_re", re, positive=True)
            else:
                im = _finite(path, f"{name}_im", _column(path, frame, f"{name}_im"))
                cov[:, a, b] = re + 1j * im
                cov[:, b, a] = re - 1j * im
    return cov


def write_frf_csv(path: str | Path, frf: FRFData) -> Path:
    """Write an FRF file atomically (format ``sysid.frf/1``, gzip when the name ends in ``.gz``)."""
    path = Path(path)
    head = {
        "schema": FRF_SCHEMA,
        "input": frf.input,
        "method": frf.method,
        "dof": frf.dof,
        "outputs": list(frf.outputs),
        "sources": list(frf.sources),
        "meta": frf.meta or {},
    }
    header = "".join(f"# {line}\n" for line in _header_lines(_toml_safe(head)))
    body = frf_frame(frf).to_csv(index=False, float_format="%.17g", lineterminator="\n")
    data = (header + body).encode("utf-8")
    if path.name.endswith(".gz"):
        data = gzip.compress(data, mtime=0)
    return write_bytes(path, data)


def _read_text(path: Path) -> str:
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if not path.is_file():
        raise InputError(f"{path}: not a file")
    try:
        raw = path.read_bytes()
        if path.name.endswith(".gz") or raw[:2] == b"\x1f\x8b":
            raw = gzip.decompress(raw)
        return raw.decode("utf-8-sig")
    except (OSError, EOFError, gzip.BadGzipFile) as exc:
        raise InputError(f"{path}: cannot read ({exc})") from None
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text CSV file (not UTF-8)") from None


def _column(path: Path, frame: pd.DataFrame, name: str, required: bool = True) -> np.ndarray | None:
    if name not in frame.columns:
        if required:
            raise InputError(f"{path}: column {name!r} is missing")
        return None
    raw = frame[name]
    values = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=float)
    bad = np.isnan(values) & raw.notna().to_numpy()
    if bad.any():
        i = int(np.argmax(bad))
        raise InputError(f"{path}: column {name!r} row {i + 1}: {raw.iloc[i]!r} is not a number")
    return values


def _finite(path: Path, name: str, values: np.ndarray, positive: bool = False, nonneg: bool = False) -> np.ndarray:
    bad = ~np.isfinite(values)
    if positive:
        bad |= ~(values > 0)
    if nonneg:
        bad |= ~(values >= 0)
    if bad.any():
        i = int(np.argmax(bad))
        rule = "a positive number" if positive else ("a number >= 0" if nonneg else "a finite number")
        raise InputError(f"{path}: column {name!r} row {i + 1}: {values[i]!r}, expected {rule}")
    return values


def _optional(path: Path, frame, name: str, nonneg: bool = True) -> np.ndarray | None:
    v = _column(path, frame, name, required=False)
    if v is None or np.all(np.isnan(v)):
        return None
    return _finite(path, name, v, nonneg=nonneg)


def read_frf_csv(path: str | Path) -> FRFData:
    """Read an FRF file written by :func:`write_frf_csv` or a foreign FRF CSV.

    Raises
    ------
    InputError
        When the file is missing or malformed, or a needed column is missing
        or holds a bad value; the message names the file, column and row.
    """
    path = Path(path)
    text = _read_text(path)
    lines = text.splitlines(keepends=True)
    n_head = 0
    while n_head < len(lines) and lines[n_head].startswith("#"):
        n_head += 1
    head: dict = {}
    if n_head:
        toml_text = "".join(ln[2:] if ln.startswith("# ") else ln[1:] for ln in lines[:n_head])
        try:
            head = tomllib.loads(toml_text)
        except tomllib.TOMLDecodeError as exc:
            raise InputError(f"{path}: header (lines starting with '#') is not valid TOML ({exc})") from None
        schema = head.get("schema")
        if schema is not None and schema != FRF_SCHEMA:
            raise InputError(f"{path}: header schema {schema!r}, expected {FRF_SCHEMA!r}")
    body = "".join(lines[n_head:])
    if not body.strip():
        raise InputError(f"{path}: no CSV header line, expected columns f_hz, <output>_re, <output>_im, ...")
    try:
        frame = pd.read_csv(io.StringIO(body), skipinitialspace=True)
    except (pd.errors.ParserError, ValueError) as exc:
        raise InputError(f"{path}: cannot parse as CSV ({str(exc).splitlines()[0]})") from None
    frame.columns = [str(c).strip() for c in frame.columns]
    dup = frame.columns[frame.columns.duplicated()]
    if len(dup):
        raise InputError(f"{path}: column {dup[0]!r} appears more than once")
    if len(frame) == 0:
        raise InputError(f"{path}: no data rows, expected one row per frequency line")

    f = _finite(path, "f_hz", _column(path, frame, "f_hz"), positive=True)
    if np.any(np.diff(f) <= 0):
        i = int(np.argmax(np.diff(f) <= 0)) + 1
        raise InputError(f"{path}: column 'f_hz' row {i + 1}: {f[i]!r} Hz does not increase; expected increasing lines")

    outputs = head.get("outputs")
    if outputs is not None:
        if not isinstance(outputs, list) or not outputs or not all(isinstance(o, str) for o in outputs):
            raise InputError(f"{path}: header outputs {outputs!r}, expected a list of output names")
        outputs = tuple(outputs)
    else:
        cols = set(frame.columns)
        outputs = tuple(o for o in _KNOWN if any(f"{o}_{s}" in cols for s in ("re", "im", "mag_db", "phase_deg")))
        if not outputs:
            raise InputError(
                f"{path}: no FRF columns; expected {{output}}_re and {{output}}_im (or _mag_db and _phase_deg) "
                f"for some of {', '.join(_KNOWN)}, e.g. 'theta_m_re'"
            )
    nf, ny = len(f), len(outputs)
    G = np.empty((nf, ny), complex)
    for j, o in enumerate(outputs):
        polar = f"{o}_re" not in frame.columns and f"{o}_im" not in frame.columns
        if not polar:
            re = _finite(path, f"{o}_re", _column(path, frame, f"{o}_re"))
            im = _finite(path, f"{o}_im", _column(path, frame, f"{o}_im"))
            G[:, j] = re + 1j * im
        else:
            mag = _finite(path, f"{o}_mag_db", _column(path, frame, f"{o}_mag_db"))
            ph = _finite(path, f"{o}_phase_deg", _column(path, frame, f"{o}_phase_deg"))
            G[:, j] = 10 ** (mag / 20) * np.exp(1j * np.radians(ph))

    noise_var = np.full((nf, ny), np.nan)
    dist_var = np.full((nf, ny), np.nan)
    coherence = np.full((nf, ny), np.nan)
    def variance(name: str):
        """``NAME_var`` when written (exact round trip), else ``NAME_std`` squared, else None."""
        v = _optional(path, frame, f"{name}_var")
        if v is None:
            sd = _optional(path, frame, f"{name}_std")
            v = sd**2 if sd is not None else None
        return v

    for j, o in enumerate(outputs):
        nv = variance(f"{o}_noise")
        if nv is not None:
            noise_var[:, j] = nv
        dv = variance(f"{o}_dist")
        if dv is not None:
            dist_var[:, j] = dv
        c = _optional(path, frame, f"{o}_coherence")
        if c is not None:
            coherence[:, j] = c

    cov_names = [f"cov_{o}_{o}_re" for o in outputs]
    have_cov = all(c in frame.columns for c in cov_names)
    if have_cov:
        cov = _read_cov(path, frame, outputs, "cov")
    else:
        for j, o in enumerate(outputs):
            if np.all(np.isnan(noise_var[:, j])):
                raise InputError(
                    f"{path}: column {o + '_noise_std'!r} is missing: the fit needs the uncertainty of each FRF "
                    f"(a {o}_noise_std column, or the covariance columns cov_<a>_<b>_re/_im)"
                )
            _finite(path, f"{o}_noise_std", np.sqrt(noise_var[:, j]), positive=True)
        total = noise_var + np.nan_to_num(dist_var, nan=0.0)
        cov = np.einsum("ki,ij->kij", total, np.eye(ny)).astype(complex)
    if np.all(np.isnan(noise_var)):
        noise_var = np.real(np.einsum("kii->ki", cov)).copy()
    noise_var = np.where(np.isnan(noise_var), np.real(np.einsum("kii->ki", cov)), noise_var)

    dof = head.get("dof")
    if dof is not None and (isinstance(dof, bool) or not isinstance(dof, int) or dof < 1):
        raise InputError(f"{path}: header dof {dof!r}, expected a positive integer")
    meta = head.get("meta", {})
    if not isinstance(meta, dict):
        raise InputError(f"{path}: header meta {meta!r}, expected a table")
    sources = head.get("sources", [path.name])
    return FRFData(
        f=f,
        outputs=outputs,
        G=G,
        cov=cov,
        dof=dof,
        noise_var=noise_var,
        dist_var=None if np.all(np.isnan(dist_var)) else dist_var,
        cov_noise=(_read_cov(path, frame, outputs, "noisecov")
                   if f"noisecov_{outputs[0]}_{outputs[0]}_re" in frame.columns else None),
        coherence=None if np.all(np.isnan(coherence)) else coherence,
        input=str(head.get("input", "tau_m")),
        method=str(head.get("method", "external")),
        sources=tuple(str(s) for s in sources),
        meta=dict(meta),
    )


def is_frf_csv(path: str | Path) -> bool:
    """Whether a file looks like an FRF CSV (this format or a foreign one) rather than a log.

    Decided by its first lines only: a ``sysid.frf/1`` header, or a first
    column ``f_hz`` together with some ``<output>_re`` or ``<output>_mag_db`` column.
    """
    path = Path(path)
    if not path.is_file() or not path.name.lower().endswith((".csv", ".csv.gz")):
        return False
    opener = gzip.open if path.name.lower().endswith(".gz") else open
    try:
        with opener(path, "rt", encoding="utf-8", errors="replace") as fh:
            line = fh.readline()
            while line.startswith("#"):
                if line.replace(" ", "").startswith(f'#schema="{FRF_SCHEMA}"'):
                    return True
                line = fh.readline()
    except (OSError, EOFError):
        return False
    cols = [c.strip().strip('"') for c in line.strip().split(",")]
    return bool(cols) and cols[0] == "f_hz" and any(
        c == f"{o}_{s}" for c in cols for o in _KNOWN for s in ("re", "mag_db")
    )
