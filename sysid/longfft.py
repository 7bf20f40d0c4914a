"""Real FFTs of whole records: numpy's for short ones, :mod:`scipy.fft` for long ones.

A record of ``P`` periods of a multisine has ``P`` as a factor of its length, often a large prime
(149 periods of 20 000 samples), where numpy's FFT runs Bluestein's algorithm single-threaded:
scipy's pocketfft is faster there and splits the columns of a 2-D array over threads. Its import
costs more than the FFT of a short record, so records below :data:`LONG` samples keep numpy's.
Both are the same discrete Fourier transform (they differ by rounding, ~1e-16 of the norm).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

__all__ = ["rfft", "rfft_many", "irfft", "periods_rfft", "PeriodSpectrum", "LONG"]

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


def rfft_many(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """:func:`numpy.fft.rfft` along ``axis`` of an array of many short transforms (a record's
    periods): by :func:`scipy.fft.rfft`, the transforms split over threads, when the array holds
    at least :data:`LONG` samples."""
    x = np.asarray(x)
    if x.size < LONG:
        return np.fft.rfft(x, axis=axis)
    import scipy.fft

    return scipy.fft.rfft(x, axis=axis, workers=WORKERS)


def irfft(X: np.ndarray, n: int | None = None, axis: int = -1) -> np.ndarray:
    """:func:`numpy.fft.irfft`, by :func:`scipy.fft.irfft` for long records."""
    X = np.asarray(X)
    if (n if n is not None else 2 * (X.shape[axis] - 1)) < LONG:
        return np.fft.irfft(X, n, axis=axis)
    import scipy.fft

    return scipy.fft.irfft(X, n, axis=axis, workers=WORKERS)


def _slow_factor_sum(n: int) -> int:
    """The sum of ``n``'s prime factors of at least :data:`SLOW_PRIME`, with their multiplicity."""
    total, p = 0, 2
    while p * p <= n:
        while n % p == 0:
            total += p if p >= SLOW_PRIME else 0
            n //= p
        p += 1
    return total + (n if n >= SLOW_PRIME else 0)


#: Primes from which pocketfft's pass costs about ``p`` operations a sample; the decomposition's
#: matrix product costs about ``P`` a sample, at a smaller constant (BLAS); it is taken while ``P``
#: is at most DECOMPOSE_RATIO times the sum of those factors, and for at most MAX_DECOMPOSED periods.
SLOW_PRIME = 11
DECOMPOSE_RATIO = 4
MAX_DECOMPOSED = 4096


def decomposable(N: int, n_per: int) -> bool:
    """Whether the record's DFT is faster by :func:`periods_rfft` than by one FFT of length ``N``:
    whole periods whose count ``P`` is made of large primes (pocketfft's pass for a prime ``p``
    costs ``~p N``; the decomposition's DFT across periods is a matrix product, done by BLAS, of
    ``~P N``). One column of 20 000-sample periods, decomposition against pocketfft (load 2.8):
    149 periods 0.066 against 0.135 s, 298 = 2 x 149 0.16 against 0.38 s, 447 = 3 x 149 0.47
    against 0.92 s, 1009 0.53 against 3.9 s; but 899 = 29 x 31 (an hour's realization) 1.5
    against 0.68 s and 1799 = 7 x 257 8.8 against 5.6 s, where the matrix product of ``P^2``
    outgrows the passes of the factors."""
    if N < LONG or n_per < 2 or N % n_per:
        return False
    P = N // n_per
    return P <= MAX_DECOMPOSED and 0 < P <= DECOMPOSE_RATIO * _slow_factor_sum(P)


class PeriodSpectrum:
    """The real DFT of a record of ``P`` whole periods (``N = P n_per`` samples), indexable like
    the array ``rfft(x, axis=0)`` (bins along the first axis, ``shape[0] = N // 2 + 1``) but
    held in the period decomposition: ``Z[j, r, l] = X_j(P l + r)`` for signal ``j`` and
    ``r <= P // 2`` (the other residues by conjugate symmetry), so that a few bins cost a gather,
    not a whole array."""

    def __init__(self, Z: np.ndarray, P: int, n_per: int, squeeze: bool):
        self._Z, self._P, self._n = Z, P, n_per
        self._squeeze = squeeze
        N = P * n_per
        self.shape = (N // 2 + 1,) + (() if squeeze else Z.shape[:1])

    def __len__(self) -> int:
        return self.shape[0]

    def __getitem__(self, bins):
        k = np.asarray(bins)
        if k.dtype.kind not in "iu":
            raise TypeError("PeriodSpectrum is indexed by integer bins")
        P, n = self._P, self._n
        if k.size and k.min() < 0:
            k = np.where(k < 0, k + self.shape[0], k)
        l, r = np.divmod(k, P)
        mirror = r > P // 2
        flip = mirror.any()
        if flip:
            r = np.where(mirror, P - r, r)
            l = np.where(mirror, (n - l - 1) % n, l)
        flat = r * n + l  # the bins' places in each signal's (h, n_per) block
        ns = self._Z.shape[0]
        out = np.empty(k.shape + (ns,), dtype=complex)
        for j in range(ns):
            out[..., j] = self._Z[j].reshape(-1)[flat]
        if flip:
            out[mirror] = np.conj(out[mirror])
        return out[..., 0] if self._squeeze else out


@lru_cache(maxsize=2)
def _twiddle(P: int, n_per: int) -> np.ndarray:
    """``exp(-2 pi i r m / N)`` (h, n_per) of :func:`periods_rfft`: the same for every signal and
    realization of a design, the latest kept."""
    r = np.arange(P // 2 + 1)[:, None]
    m = np.arange(n_per)[None, :]
    out = np.exp((-2j * np.pi / (P * n_per)) * (r * m % (P * n_per)))
    out.setflags(write=False)
    return out


def periods_rfft(x: np.ndarray, n_per: int):
    """``rfft(x, axis=0)`` of a record of whole periods of ``n_per`` samples (``x`` (N,) or (N, ns)).

    When the period count ``P`` is made of large primes (:func:`decomposable`: 149 periods of a
    10-minute log), by the period decomposition (Cooley-Tukey with the factors ``P`` and
    ``n_per``): ``X(P l + r) = sum_m exp(-2 pi i (P l + r) m / N) Y_r(m)`` with ``Y_r(m) =
    sum_p x(p n_per + m) exp(-2 pi i r p / P)``, the DFT across the periods as a matrix product
    (residues ``r <= P / 2``; the others are their conjugates for a real record) and the FFT of
    length ``n_per`` after the twiddle: on three columns of 149 periods of 20 000 samples 0.21 s
    against pocketfft's 0.28 s (load 3), the same transform (they differ by rounding, ~1e-15 of
    the norm). A signal at a time, its periods copied contiguous for the product and its spectrum
    in a block of its own for the twiddle and the FFT: four columns 0.23 s against 0.51 s for the
    product over strided columns and the FFT along a strided axis (the same values, bit for bit). Returns a :class:`PeriodSpectrum` then, else the array of :func:`rfft`.
    """
    x = np.asarray(x, dtype=float)
    N = x.shape[0]
    if not decomposable(N, n_per):
        return rfft(x, axis=0)
    import scipy.fft

    squeeze = x.ndim == 1
    ns = 1 if squeeze else int(np.prod(x.shape[1:]))
    P = N // n_per
    h = P // 2 + 1
    ang = (2.0 * np.pi / P) * (np.outer(np.arange(h), np.arange(P)) % P)  # reduced: exact angles
    CS = np.vstack([np.cos(ang), -np.sin(ang)])  # (2h, P)
    # a signal at a time: its periods copied contiguous (for BLAS), the DFT across the periods as
    # one matrix product, then the twiddle and the FFT over a period in place in that signal's
    # own (h, n_per) block; the same products and transforms as over all signals at once
    xp = x.reshape(P, n_per, ns)
    tw = _twiddle(P, n_per)
    Z = np.empty((ns, h, n_per), dtype=complex)
    buf = np.empty((P, n_per)) if ns > 1 else None
    for j in range(ns):
        if buf is not None:
            np.copyto(buf, xp[:, :, j])
        Y = CS @ (buf if buf is not None else xp[:, :, 0])
        Zj = Z[j]
        Zj.real = Y[:h]
        Zj.imag = Y[h:]
        del Y
        Zj *= tw
        out = scipy.fft.fft(Zj, axis=1, workers=WORKERS, overwrite_x=True)
        if out is not Zj and not np.shares_memory(out, Zj):
            Zj[...] = out
        del out
    return PeriodSpectrum(Z, P, n_per, squeeze)
