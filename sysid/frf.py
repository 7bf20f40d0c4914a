"""Nonparametric frequency response functions from logs.

The result type :class:`FRFData` is the contract between FRF estimation, the
grey-box fit and the reports.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["FRFData"]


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
        Degrees of freedom behind ``cov`` (e.g. periods - 1 or realizations - 1),
        None when ``cov`` is taken as exact.
    noise_var : ndarray, shape (nf, ny) or None
        Noise-only variance of ``G``.
    dist_var : ndarray, shape (nf, ny) or None
        Variance from nonlinear distortion (best linear approximation), when known.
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
    """

    f: np.ndarray
    outputs: tuple
    G: np.ndarray
    cov: np.ndarray
    dof: int | None = None
    noise_var: np.ndarray | None = None
    dist_var: np.ndarray | None = None
    coherence: np.ndarray | None = None
    input: str = "tau_m"
    method: str = "periodic"
    sources: tuple = ()
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        nf, ny = len(self.f), len(self.outputs)
        if self.G.shape != (nf, ny):
            raise ValueError(f"G has shape {self.G.shape}, expected {(nf, ny)}")
        if self.cov.shape != (nf, ny, ny):
            raise ValueError(f"cov has shape {self.cov.shape}, expected {(nf, ny, ny)}")

    def column(self, output: str) -> int:
        return self.outputs.index(output)
