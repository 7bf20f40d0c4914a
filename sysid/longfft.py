"""Real FFTs of whole records: numpy's for short ones, :mod:`scipy.fft` for long ones.

A record of ``P`` periods of a multisine has ``P`` as a factor of its length, often a large prime
(149 periods of 20 000 samples), where numpy's FFT runs Bluestein's algorithm single-threaded:
scipy's pocketfft is faster there and splits the columns of a 2-D array over threads. Its import
costs more than the FFT of a short record, so records below :data:`LONG` samples keep numpy's.
Both are the same discrete Fourier transform (they differ by rounding, ~1e-16 of the norm).
"""

from __future__ import annotations

import numpy as np

__all__ = ["rfft", "irfft", "LONG"]

#: Records of at least this many samples along the transformed axis go to scipy.fft.
LONG = 1 << 18
#: Threads scipy.fft may use (-1: one per core).
WORKERS = -1


def rfft(x: np.ndarray, n: int | None = None, axis: int = -1) -> np.ndarray:
    """:func:`numpy.fft.rfft`, by :func:`scipy.fft.rfft` for long records."""
    x = np.asarray(x)
    if (n if n is not None else x.shape[axis]) < LONG:
        return np.fft.rfft(x, n, axis=axis)
    import scipy.fft

    return scipy.fft.rfft(x, n, axis=axis, workers=WORKERS)


def irfft(X: np.ndarray, n: int | None = None, axis: int = -1) -> np.ndarray:
    """:func:`numpy.fft.irfft`, by :func:`scipy.fft.irfft` for long records."""
    X = np.asarray(X)
    if (n if n is not None else 2 * (X.shape[axis] - 1)) < LONG:
        return np.fft.irfft(X, n, axis=axis)
    import scipy.fft

    return scipy.fft.irfft(X, n, axis=axis, workers=WORKERS)
