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
]


def without_drift(used: np.ndarray, Pu: int, n_per: int):
    """``used`` (Pu * n_per, ns) with the drift ramp removed where it is significant, and the mask.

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
        used = used - np.where(drift, J, 0.0)[None, :] * ramp[:, None]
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


def local_leakage(Xf: np.ndarray, centers: np.ndarray, P: int, degree: int):
    """Leakage-corrected values and noise covariance at bins ``centers`` of a record DFT.

    ``Xf`` (nbin, ns) is the DFT of ``P`` whole periods (an array or a
    :class:`sysid.longfft.PeriodSpectrum`, indexed at the bins used); ``centers`` are
    multiples of ``P``. For each centre the nearest ``n_o = max(4 (P - 1),
    degree + 5)`` bins that are not multiples of ``P`` (no excitation, no
    distortion) are fitted by a polynomial of ``degree`` in the bin offset;
    its value at the centre is the leakage, removed. Returns ``(Z, Sig, q0,
    dof)``: corrected values (nc, ns), the noise covariance of one bin across
    signals (nc, ns, ns) from the residuals with ``dof = n_o - degree - 1``,
    and ``q0`` (nc,), the variance factor of the subtracted leakage estimate
    (the corrected value has noise covariance ``(1 + q0) Sig``).
    """
    offs, K, Kp, dof = _leakage_weights(Xf.shape[0], centers, P, degree)
    Xn = Xf[centers[:, None] + offs]  # (nc, n_o, ns)
    theta = Kp @ Xn
    E = Xn - K @ theta
    Sig = np.einsum("kji,kjl->kil", E, E.conj()) / dof
    q0 = np.real(np.einsum("kj,kj->k", Kp[:, 0, :], Kp[:, 0, :].conj()))
    Z = Xf[centers] - theta[:, 0, :]
    return Z, Sig, q0, dof


def leakage_map(u: np.ndarray, x: np.ndarray, n_per: int, lines, degree: int = 2):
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
    and cogging shapes). Returns ``bins`` (nl, ne) int, ``A`` (nl, ne, nb) complex and ``N``.
    """
    return leakage_apply(leakage_rows(u, n_per, lines, degree), x)


def leakage_apply(rows, x: np.ndarray):
    """:func:`leakage_map` from the input's rows (:func:`leakage_rows`) and signals ``x`` (N, nb)."""
    bins, w, N, n_per = rows
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    return bins, w[:, :, None] * periods_rfft(x[:N], n_per)[bins], N


def leakage_rows(u: np.ndarray, n_per: int, lines, degree: int = 2):
    """The part of :func:`leakage_map` that depends on ``u`` alone (the same for every signal):
    ``bins`` (nl, ne), the weights ``w`` (nl, ne) with ``A = w X[bins]``, ``N`` and ``n_per``."""
    u = np.asarray(u, dtype=float)
    N = len(u) - len(u) % n_per
    P = N // n_per
    lines = np.asarray(lines, dtype=int)
    uu, _ = without_drift(u[:N, None], P, n_per)
    Xu = periods_rfft(uu[:, 0], n_per)
    centers = lines * P
    offs, _K, Kp, _dof = _leakage_weights(len(Xu), centers, P, degree)
    k0 = Kp[:, 0, :]  # (nl, n_o)
    Uc = Xu[centers] - np.einsum("kj,kj->k", k0, Xu[centers[:, None] + offs])
    bins = np.concatenate([centers[:, None], centers[:, None] + offs], axis=1)
    w = np.concatenate([np.ones((len(centers), 1)), -k0], axis=1) / Uc[:, None]
    return bins, w, N, n_per
