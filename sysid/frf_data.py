"""The FRF estimate and its lines: :class:`FRFData`, line selection and summary.

:class:`FRFData` is the contract between FRF estimation, the grey-box fit and the reports; this
module also picks lines by band (``parse_band``, ``line_mask``, ``select_lines``, ``take_lines``)
and summarises an estimate (``frf_summary``). Frequencies [Hz], FRFs in SI units per N m.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from typing import Sequence

import numpy as np

from .errors import InputError

__all__ = [
    "FRFData",
    "ESTIMATION_METHODS",
    "frf_summary",
    "parse_band",
    "select_lines",
    "take_lines",
    "line_mask",
]


#: Values of ``method`` accepted by :func:`frf_from_log` (``auto`` chooses).
ESTIMATION_METHODS = ("auto", "periodic", "h1", "lpm", "closed-loop")

KNOWN_OUTPUTS = ("theta_m", "theta_l", "tau_s")


@dataclass(frozen=True)
class FRFData:
    """FRFs from the motor torque to one or more outputs at a set of lines.

    Attributes
    ----------
    f : ndarray, shape (nf,)
        Frequencies of the lines [Hz], increasing, no DC.
    outputs : tuple of str
        Output signals, a subset of ``("theta_m", "theta_l", "tau_s")``, in column order.
    G : ndarray, complex, shape (nf, ny)
        FRF output / input: [rad/(N m)] for angles, [-] for ``tau_s``.
    cov : ndarray, complex, shape (nf, ny, ny)
        Hermitian covariance of ``G`` at each line to weight a fit with: noise
        plus, when several realizations allow it, nonlinear distortion.
    dof : int or None
        Degrees of freedom behind ``cov``: independent complex noise samples of
        the sample covariance (see the module docstring), None when ``cov`` is
        taken as exact.
    noise_var : ndarray, shape (nf, ny) or None
        Noise-only variance of ``G``.
    dist_var : ndarray, shape (nf, ny) or None
        Variance from nonlinear distortion (best linear approximation), when known: the diagonal
        of the smoothed distortion covariance whose diagonal ``cov`` includes.
    cov_noise : ndarray, complex, shape (nf, ny, ny) or None
        When the distortion is in ``cov``: the noise-only covariance of ``G`` across outputs
        (``dof``). A fit weights with it and takes the covariance of its estimates from its
        residuals (sandwich), because the realizations' spread is largely a realization-dependent
        operating point (cogging's spring around the angle held) that the fit absorbs.
    coherence : ndarray, shape (nf, ny) or None
        Magnitude-squared coherence (non-periodic estimates).
    input : str
        Input signal, ``"tau_m"``.
    method : str
        ``"periodic"``, ``"bla"``, ``"h1"``, ``"lpm"`` or ``"closed-loop"``.
    sources : tuple of str
        File names the FRF came from.
    meta : dict
        Anything else worth keeping: ``R``, ``fs``, periods used and dropped, ...
    notes : tuple of str
        Remarks on the logs' conventions (signs, units, gear ratio, the reference ``r``) that
        :func:`sysid.frf` found; not written to an FRF file.
    """

    f: np.ndarray
    outputs: tuple
    G: np.ndarray
    cov: np.ndarray
    dof: int | None = None
    noise_var: np.ndarray | None = None
    dist_var: np.ndarray | None = None
    coherence: np.ndarray | None = None
    cov_noise: np.ndarray | None = None
    input: str = "tau_m"
    method: str = "periodic"
    sources: tuple = ()
    meta: dict = field(default_factory=dict)
    notes: tuple = ()

    def __post_init__(self) -> None:
        nf, ny = len(self.f), len(self.outputs)
        if self.G.shape != (nf, ny):
            raise ValueError(f"G has shape {self.G.shape}, expected {(nf, ny)}")
        if self.cov.shape != (nf, ny, ny):
            raise ValueError(f"cov has shape {self.cov.shape}, expected {(nf, ny, ny)}")
        # Exactly Hermitian, as an FRF file holds it (its upper triangle), so that a fit of the FRF in memory
        # and of the FRF read back from its file weight the lines identically, not only to rounding.
        object.__setattr__(self, "cov", hermitian_from_upper(self.cov))
        if self.cov_noise is not None:
            object.__setattr__(self, "cov_noise", hermitian_from_upper(self.cov_noise))

    def column(self, output: str) -> int:
        return self.outputs.index(output)

    def to_dict(self) -> dict:
        """What ``sysid frf --json`` prints without ``out``: :func:`frf_summary` and the ``notes``."""
        return {**frf_summary(self), "notes": list(self.notes)}

    def plot(self, model=None, **kwargs):
        """Bode plot with the noise and distortion levels (and a model, e.g. a fit result):
        :func:`sysid.plots.bode_frf`; returns ``(fig, axes)``."""
        from .plots import bode_frf

        return bode_frf(self, model, **kwargs)


# ---------------------------------------------------------------------------- helpers


def as_outputs(y: np.ndarray, outputs: Sequence[str] | None) -> tuple[np.ndarray, tuple]:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if outputs is None:
        outputs = tuple(KNOWN_OUTPUTS[: y.shape[1]]) if y.shape[1] <= 3 else tuple(f"y{i}" for i in range(y.shape[1]))
    outputs = tuple(outputs)
    if len(outputs) != y.shape[1]:
        raise ValueError(f"outputs names {len(outputs)} signals, y has {y.shape[1]} columns")
    return y, outputs


def hermitian_from_upper(C: np.ndarray) -> np.ndarray:
    """The Hermitian matrices (..., n, n) whose upper triangle is ``C``'s, with a real diagonal."""
    C = np.asarray(C)
    upper = np.triu(C, 1)
    return upper + np.conj(np.swapaxes(upper, -1, -2)) + np.real(np.einsum("...ii->...i", C))[..., None] * np.eye(C.shape[-1])


def herm_outer(V: np.ndarray) -> np.ndarray:
    """Sum over axis 0 of v v^H; V shape (n, nk, ny) -> (nk, ny, ny)."""
    return np.einsum("pki,pkj->kij", V, V.conj())


def diag_real(cov: np.ndarray) -> np.ndarray:
    return np.real(np.einsum("kii->ki", cov)).copy()


def range_stats(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {}
    return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}


def line_snr_db(G: np.ndarray, var: np.ndarray, outputs: tuple) -> dict:
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = 10.0 * np.log10(np.abs(G) ** 2 / var)
    return {out: range_stats(snr[:, j]) for j, out in enumerate(outputs)}


def parse_band(text: str, flag: str = "--band") -> tuple[float, float]:
    """``"FMIN:FMAX"`` [Hz] as a pair of floats, ``0 <= FMIN < FMAX`` (either side may be empty:
    open)."""
    lo, sep, hi = str(text).partition(":")
    try:
        a = float(lo) if lo.strip() else 0.0
        b = float(hi) if hi.strip() else math.inf
    except ValueError:
        a = b = math.nan
    if not sep or not (a >= 0 and b > a) or math.isnan(b):
        raise InputError(f"{flag} {text!r}: expected FMIN:FMAX in Hz with 0 <= FMIN < FMAX (e.g. 13:150)")
    return a, b


def line_mask(f: np.ndarray, band=None, exclude=()) -> np.ndarray:
    """Lines of ``f`` [Hz] inside ``band`` ``(fmin, fmax)`` (inclusive, None: all) and outside every
    ``exclude`` range (inclusive)."""
    f = np.asarray(f, dtype=float)
    keep = np.ones(len(f), dtype=bool)
    if band is not None:
        keep &= (f >= band[0]) & (f <= band[1])
    for lo, hi in exclude or ():
        keep &= ~((f >= lo) & (f <= hi))
    return keep


def select_lines(frf: FRFData, band=None, exclude=()) -> FRFData:
    """``frf`` at the lines in ``band`` and outside ``exclude`` (``(fmin, fmax)`` pairs [Hz]).

    Every per-line array is cut; a periodic estimate's ``meta["lines"]`` (the bins the FRFs of
    other signals of the same logs are taken at) follows, while the noise and distortion
    estimates stay those of the whole record (the free bins between the lines do not depend on
    which lines are kept). ``meta["selection"]`` records the band, the exclusions and the lines
    left out. Raises :class:`InputError` when no line remains.
    """
    exclude = [tuple(map(float, e)) for e in (exclude or ())]
    if band is None and not exclude:
        return frf
    keep = line_mask(frf.f, band, exclude)
    if keep.sum() < 1:
        what = (f"band {band[0]:g}:{band[1]:g} Hz" if band is not None else "the band") + "".join(
            f", excluding {lo:g}:{hi:g} Hz" for lo, hi in exclude)
        raise InputError(f"{what}: none of the {len(frf.f)} lines ({frf.f[0]:.4g}-{frf.f[-1]:.4g} Hz) remains")
    out = take_lines(frf, keep)
    prev = frf.meta.get("selection", {})
    sel = {"exclude_hz": prev.get("exclude_hz", []) + [[lo, hi] for lo, hi in exclude],
           "lines_left_out": int(prev.get("lines_left_out", 0) + (~keep).sum())}
    if band is not None or "band_hz" in prev:
        sel["band_hz"] = [float(band[0]), float(band[1])] if band is not None else prev["band_hz"]
    out.meta["selection"] = sel
    return out


def take_lines(frf: FRFData, keep: np.ndarray) -> FRFData:
    """``frf`` at the lines where the boolean ``keep`` (nf,) is True (see :func:`select_lines`)."""
    keep = np.asarray(keep, dtype=bool)

    def cut(a):
        return None if a is None else np.asarray(a)[keep]

    meta = dict(frf.meta)
    if "lines" in meta and len(meta["lines"]) == len(frf.f):
        meta["lines"] = [int(k) for k, ok in zip(meta["lines"], keep) if ok]
    noise_var = cut(frf.noise_var)
    if noise_var is not None:
        meta["snr_db"] = line_snr_db(cut(frf.G), noise_var, tuple(frf.outputs))
    return replace(frf, f=cut(frf.f), G=cut(frf.G), cov=cut(frf.cov), noise_var=noise_var, dist_var=cut(frf.dist_var),
                   coherence=cut(frf.coherence), cov_noise=cut(frf.cov_noise), meta=meta)


def frf_summary(frf: FRFData) -> dict:
    """A short summary for messages and ``--json``: lines, band, periods, SNR, distortion."""
    m = frf.meta
    out = {
        "method": frf.method,
        "estimator": m.get("estimator"),
        "outputs": list(frf.outputs),
        "lines": int(len(frf.f)),
        "f_min_hz": float(frf.f[0]) if len(frf.f) else None,
        "f_max_hz": float(frf.f[-1]) if len(frf.f) else None,
        "dof": frf.dof,
        "sources": list(frf.sources),
    }
    for key in ("R", "torque_unit", "fs", "samples_per_period", "period_source", "realizations", "periods_used",
                "periods_dropped", "transient_source", "transient_suggested", "segments", "records", "snr_db",
                "distortion_levels", "filled_samples", "periods_left_out", "segments_with_gaps_left_out",
                "gap_free_segment", "selection"):
        if key in m:
            out[key] = m[key]
    if frf.dist_var is not None:
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = frf.dist_var / frf.noise_var
        # np.nanmean without its warning for a column of NaN (no line with a noise estimate)
        means = [float(v.mean()) if v.size else float("nan") for v in (r[~np.isnan(r)] for r in ratio.T)]
        out["distortion_to_noise_db"] = {
            o: (float(10 * np.log10(m)) if m > 0 else None) for o, m in zip(frf.outputs, means)
        }
        out["distortion_in_cov"] = bool(m.get("distortion", {}).get("distortion_in_cov", False))
    return out
