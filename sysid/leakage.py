"""Leakage maps: the local-polynomial estimate of leakage at the excited lines as a linear map.

The periodic estimator's leakage estimate (a local polynomial over the free bins next to each
line) is linear in the record; these functions give that map (``leakage_map``) as rows that can
be applied to any signal of the same record (``leakage_rows``, ``leakage_apply``), so that torque
terms of the fit see the same leakage as the measured FRF.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from .longfft import periods_rfft


__all__ = [
    "leakage_map",
    "leakage_apply",
    "leakage_rows",
    "local_leakage",
    "applied_differences",
    "choose_differences",
    "differenced_extent",
    "difference_factors",
]


def without_drift(used: np.ndarray, Pu: int, n_per: int, inplace: bool = False):
    """``used`` (Pu * n_per, ns) with the drift ramp removed where it is significant, and the mask;
    with ``inplace`` the ramp is taken out of ``used`` itself, a column at a time (the same values
    as the new array, without a whole record's temporaries).

    Drift (e.g. the angles' random walk under friction and torque noise) is not periodic; its
    increment over the record leaks into every bin of the record's DFT as ~1/m. The increment over
    Pu - 1 periods is exactly x[n + (Pu-1) N] - x[n] (the periodic part cancels); removed as a ramp
    for the signals where it stands far above its noise (not for white-noise signals).
    """
    ns = used.shape[1]
    w = max(1, min(n_per // 8, 256))
    d = used[(Pu - 1) * n_per : (Pu - 1) * n_per + w] - used[:w]
    J = d.mean(axis=0) * Pu / (Pu - 1)
    s2 = d.var(axis=0, ddof=1) / w if w > 1 else np.zeros(ns)
    with np.errstate(divide="ignore", invalid="ignore"):
        t2 = np.where(s2 > 0, J**2 / s2, np.where(J != 0, np.inf, 0.0))
    drift = t2 > 25.0
    if drift.any():
        ramp = np.arange(Pu * n_per, dtype=float) / (Pu * n_per)
        if not inplace:
            return used - np.where(drift, J, 0.0)[None, :] * ramp[:, None], drift
        for j in np.flatnonzero(drift):
            used[:, j] -= J[j] * ramp
    return used, drift


def _leakage_weights(nbin: int, centers: np.ndarray, P: int, degree: int):
    """The local polynomial of :func:`local_leakage`: per centre the offsets of its ``n_o`` free
    bins (nc, n_o), the regressor ``K`` (nc, n_o, degree + 1), its pseudo-inverse ``Kp`` and
    ``dof``. The same for every signal and realization of a design: the last few are kept."""
    return _weights_of(int(nbin), np.asarray(centers, dtype=np.int64).tobytes(), int(P), int(degree))


@lru_cache(maxsize=8)
def _weights_of(nbin: int, centers_bytes: bytes, P: int, degree: int):
    centers = np.frombuffer(centers_bytes, dtype=np.int64)
    n_o = max(4 * (P - 1), degree + 5)
    dof = n_o - degree - 1
    W = 2 * P
    half = np.arange(1, 4 * P + n_o)
    cand = np.concatenate([-half, half])
    cand = cand[cand % P != 0]
    cand = cand[np.argsort(np.abs(cand) + 0.1 * (cand < 0), kind="stable")]
    base = np.sort(cand[:n_o])
    offs = np.broadcast_to(base, (len(centers), n_o)).copy()
    bad = (centers + base.min() < 1) | (centers + base.max() > nbin - 2)
    for i in np.flatnonzero(bad):  # near DC or Nyquist: the nearest free bins inside the band
        bins = np.arange(1, nbin - 1)
        bins = bins[(bins % P) != 0]
        near = bins[np.argsort(np.abs(bins - centers[i]), kind="stable")[:n_o]]
        offs[i] = np.sort(near - centers[i])
    K = (offs[:, :, None] / W) ** np.arange(degree + 1)[None, None, :]  # (nc, n_o, degree+1)
    Kp = np.linalg.pinv(K)
    for a in (offs, K, Kp):
        a.setflags(write=False)  # shared by the callers
    return offs, K, Kp, dof


#: Difference orders :func:`choose_differences` tries per signal (none, once, twice).
DIFFERENCE_ORDERS = (0, 1, 2)
#: The lowest lines that choose the difference order: where the free bins span a wide range of
#: frequency around the line, so that a noise spectrum steep in frequency (or a leakage the local
#: polynomial cannot follow) shows.
CHOICE_LINES = 8


#: A noise estimate below this share of the signal's power at its lines is round-off (an ideal
#: command): :func:`differenced_extent` leaves that signal out of its comparison.
ROUND_OFF = 1e-16


def difference_factors(bins, N: int, order) -> np.ndarray:
    """``(1 - exp(-2 pi j b / N))^d`` at ``bins`` (any shape) for each order ``d`` of ``order``
    (trailing axis): the spectrum of the ``d``-th circular backward difference over that of the
    signal, on the DFT of ``N`` samples. A 2-D ``order`` (nc, k) gives the orders per centre
    (the first axis of ``bins``)."""
    order = np.atleast_1d(np.asarray(order, dtype=int))
    bins = np.asarray(bins, dtype=float)
    z = 1.0 - np.exp(-2j * np.pi * bins / N)
    if order.ndim == 2:  # per centre (nc, k): bins (nc,) or (nc, n_o)
        order = order.reshape(order.shape[:1] + (1,) * (bins.ndim - 1) + order.shape[1:])
    return z[..., None] ** order


def local_leakage(Xf: np.ndarray, centers: np.ndarray, P: int, degree: int, differences=None, N: int | None = None,
                  upto=None):
    """Leakage-corrected values and noise covariance at bins ``centers`` of a record DFT.

    ``Xf`` (nbin, ns) is the DFT of ``P`` whole periods (``N`` samples, default ``2 (nbin - 1)``;
    an array or a :class:`sysid.longfft.PeriodSpectrum`, indexed at the bins used);
    ``centers`` are multiples of ``P``. For each centre the nearest ``n_o = max(4 (P - 1),
    degree + 5)`` bins that are not multiples of ``P`` (no excitation, no distortion) are fitted
    by a polynomial of ``degree`` in the bin offset; its value at the centre is the leakage,
    removed. With ``differences`` (ns,) the spectrum of signal ``i`` is first multiplied by
    ``(1 - exp(-2 pi j b / N))^d_i`` (its ``d_i``-th circular difference, exact for the periodic
    part): a free joint's angles integrate the torque noise twice, so their noise and their
    leakage (a random walk's) grow towards DC as ``1 / f^4``, which the polynomial cannot follow
    where the free bins span a wide range of frequency (the lowest lines); their second
    difference has a flat noise and a smooth leakage. The values and the covariance are divided
    back. With ``upto`` (a bin) the signals are differenced at the centres up to it only
    (:func:`differenced_extent`). Returns ``(Z, Sig, q0, dof)``: corrected values (nc, ns), the noise covariance of one
    bin across signals (nc, ns, ns) from the residuals with ``dof = n_o - degree - 1``, and
    ``q0`` (nc,), the variance factor of the subtracted leakage estimate (the corrected value has
    noise covariance ``(1 + q0) Sig``).
    """
    offs, K, Kp, dof = _leakage_weights(Xf.shape[0], centers, P, degree)
    bins = centers[:, None] + offs
    Xn = Xf[bins]  # (nc, n_o, ns)
    Xc = Xf[centers]
    dc = None
    if differences is not None and upto is not None:
        differences = applied_differences(centers, differences, upto)
    if differences is not None and np.any(np.asarray(differences) != 0):
        N = 2 * (Xf.shape[0] - 1) if N is None else int(N)
        Xn = Xn * difference_factors(bins, N, differences)
        dc = difference_factors(centers, N, differences)  # (nc, ns)
        Xc = Xc * dc
    theta = Kp @ Xn
    E = Xn - K @ theta
    q0 = np.real(np.einsum("kj,kj->k", Kp[:, 0, :], Kp[:, 0, :].conj()))
    Z = Xc - theta[:, 0, :]
    if dc is not None:
        Z = Z / dc
    Sig = np.einsum("kji,kjl->kil", E, E.conj()) / dof
    if dc is not None:
        Sig = Sig / (dc[:, :, None] * dc.conj()[:, None, :])
    return Z, Sig, q0, dof


def choose_differences(Xf: np.ndarray, centers: np.ndarray, P: int, degree: int, N: int | None = None,
                       orders=DIFFERENCE_ORDERS, n_lines: int = CHOICE_LINES) -> np.ndarray:
    """Per signal of ``Xf`` (nbin, ns) the difference order of :func:`local_leakage` whose noise
    estimate at the lowest ``n_lines`` of ``centers`` is smallest (geometric mean over them).

    A noise spectrum that changes over a line's free bins, or a leakage the polynomial does not
    follow, makes the estimate at the line too large whichever way it is off (the mean of a convex
    spectrum over the bins exceeds its value at the line; what the polynomial misses adds): the
    order whose differenced spectrum is flattest and smoothest there gives the smallest one. A
    signal without noise (an ideal command) keeps order 0.
    """
    low = np.sort(np.asarray(centers))[: max(1, n_lines)]
    ns = Xf.shape[1]
    score = np.full((len(orders), ns), np.inf)
    for i, d in enumerate(orders):
        _Z, Sig, _q0, _dof = local_leakage(Xf, low, P, degree, np.full(ns, d), N)
        v = np.real(np.einsum("kii->ki", Sig))
        with np.errstate(divide="ignore"):
            score[i] = np.mean(np.log(np.maximum(v, 1e-300)), axis=0)
    tiny = np.all(score < np.log(1e-250), axis=0)
    best = np.asarray(orders)[np.argmin(score, axis=0)]
    return np.where(tiny, 0, best).astype(int)


def applied_differences(centers, differences, upto) -> np.ndarray:
    """The orders per centre (nc, ns): ``differences`` (ns,) at the centres up to bin ``upto``
    (None: at all), none above."""
    centers = np.asarray(centers)
    d = np.broadcast_to(np.asarray(differences, dtype=int), (len(centers), len(np.atleast_1d(differences))))
    if upto is None:
        return np.array(d)
    return np.where((centers <= upto)[:, None], d, 0)


def differenced_extent(Xf: np.ndarray, centers: np.ndarray, P: int, degree: int, differences, N: int | None = None,
                       block: int = CHOICE_LINES):
    """The highest of ``centers`` up to which the chosen ``differences`` (ns,) are applied (None: no
    signal differenced).

    The difference order is chosen where the free bins of a line span a wide range of frequency
    (the lowest lines), for the shape of each signal's own spectrum there. Higher up a difference
    only tilts the differenced signals over a line's free bins by ``(b / c)^d`` against the
    others, and where the ratio of two signals' noise is flat there (the motor angle against the
    shaft torque above the anti-resonance, both driven by the current-loop noise) that tilt takes
    their correlation down, and with it the noise covariance up in the direction where only the
    sensors' noise is (on the independent bench at the resonance: the largest generalized
    eigenvalue of the estimated covariance over the actual one 2.7 undifferenced, 5.2
    differenced). So the lines are taken in blocks of ``block`` from the lowest: the first block
    (where the orders were chosen) is differenced, and each further block while the joint noise
    covariance of the signals differenced is smaller there than undifferenced (mean log
    determinant over the block's lines)."""
    d = np.asarray(differences, dtype=int)
    if not np.any(d != 0):
        return None
    c = np.sort(np.asarray(centers))
    upto = c[min(block, len(c)) - 1]
    for start in range(block, len(c), block):
        part = c[start : start + block]
        s0 = local_leakage(Xf, part, P, degree, np.zeros_like(d), N)[1]
        s1 = local_leakage(Xf, part, P, degree, d, N)[1]
        # a signal without noise (an ideal command, its noise estimate at round-off) does not count
        level = np.mean(np.abs(np.asarray(Xf[part])) ** 2, axis=0)
        keep = np.all(np.real(np.einsum("kii->ki", s0)) > ROUND_OFF * level, axis=0)
        if not np.any(keep):
            return int(c[-1])
        idx = np.flatnonzero(keep)
        l0 = np.linalg.slogdet(s0[:, idx][:, :, idx])[1]
        l1 = np.linalg.slogdet(s1[:, idx][:, :, idx])[1]
        if not np.mean(l1) < np.mean(l0):
            break
        upto = part[-1]
    return int(upto)


def leakage_map(u: np.ndarray, x: np.ndarray, n_per: int, lines, degree: int = 2, differences=None, input_difference: int = 0,
                upto=None):
    """The periodic estimator's FRF from ``u`` to signals ``x`` as a linear map of their spectra.

    ``u`` (N,) and ``x`` (N, nb) are one realization's steady-state record (whole periods of
    ``n_per`` samples, transient dropped). At line ``l`` (bin ``c = P lines[l]`` of the record
    DFT) the estimator gives ``(X(c) - sum_j k_j X(c + o_j)) / U_c`` (:func:`local_leakage`:
    the local polynomial's leakage at ``c``; ``U_c`` is ``u``'s leakage-corrected line, its drift
    removed as in the estimator). That is linear in ``X``, so for a signal whose spectrum reaches
    an output multiplied by ``P(nu)`` (a plant driven by ``x``) the output's share of the FRF is
    ``sum_e A[l, e] P(bins[l, e] / N)``, bin frequencies in cycles per sample: exact for any
    ``P``, where ``P(nu_c) sum_e A[l, e]`` is exact only for a ``P`` that is flat over the
    line's bins. ``x`` is taken as it is (no drift removal: bounded signals such as friction
    and cogging shapes). With ``differences`` (ny,), the difference orders the estimator used for
    the outputs (and ``input_difference`` for ``u``), the weights of the bins around the line
    differ per output (``k_j D(c + o_j)^d / D(c)^d``): ``A`` gains a last axis (ny); ``upto`` the
    highest line they were applied at (``meta["differenced_up_to_hz"]``; None: every line). Returns
    ``bins`` (nl, ne) int, ``A`` (nl, ne, nb) (or (nl, ne, nb, ny)) complex and ``N``.
    """
    return leakage_apply(leakage_rows(u, n_per, lines, degree, differences, input_difference, upto), x)


def leakage_apply(rows, x: np.ndarray):
    """:func:`leakage_map` from the input's rows (:func:`leakage_rows`) and signals ``x`` (N, nb)."""
    bins, w, N, n_per = rows
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    X = periods_rfft(x[:N], n_per)[bins]  # (nl, ne, nb)
    if w.ndim == 3:  # per output
        return bins, w[:, :, None, :] * X[:, :, :, None], N
    return bins, w[:, :, None] * X, N


def leakage_rows(u: np.ndarray, n_per: int, lines, degree: int = 2, differences=None, input_difference: int = 0,
                 upto=None):
    """The part of :func:`leakage_map` that depends on ``u`` alone (the same for every signal):
    ``bins`` (nl, ne), the weights ``w`` (nl, ne) (with ``differences``: (nl, ne, ny)) with
    ``A = w X[bins]``, ``N`` and ``n_per``. ``upto``: the differences applied at the lines up to
    that line (of ``lines``) only (the estimator's :func:`differenced_extent`; None: at all)."""
    u = np.asarray(u, dtype=float)
    N = len(u) - len(u) % n_per
    P = N // n_per
    lines = np.asarray(lines, dtype=int)
    uu, _ = without_drift(u[:N, None], P, n_per)
    Xu = periods_rfft(uu, n_per)  # (nbin, 1)
    centers = lines * P
    offs, _K, _Kp, _dof = _leakage_weights(Xu.shape[0], centers, P, degree)
    upto = None if upto is None else int(upto) * P  # the bin of that line in the record
    Uc = local_leakage(Xu, centers, P, degree, [int(input_difference)], N, upto=upto)[0][:, 0]
    k0 = _Kp[:, 0, :]  # (nl, n_o)
    bins = np.concatenate([centers[:, None], centers[:, None] + offs], axis=1)
    if differences is None:
        w = np.concatenate([np.ones((len(centers), 1)), -k0], axis=1) / Uc[:, None]
        return bins, w, N, n_per
    d = applied_differences(centers, differences, upto)  # (nl, ny)
    ratio = difference_factors(bins[:, 1:], N, d) / difference_factors(centers, N, d)[:, None, :]  # (nl, n_o, ny)
    w = np.concatenate([np.ones((len(centers), 1, d.shape[1])), -k0[:, :, None] * ratio], axis=1) / Uc[:, None, None]
    return bins, w, N, n_per
