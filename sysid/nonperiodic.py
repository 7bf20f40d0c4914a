"""Non-periodic FRF estimators: Welch H1 with coherence and the local polynomial method (LPM).

For excitation that is not an integer number of periods (chirp, noise, normal operation) and for
closed-loop logs with a non-periodic reference (``G = G_yr / G_ur``).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from .errors import InputError
from .frf_data import FRFData, as_outputs, diag_real, herm_outer, line_snr_db

__all__ = [
    "frf_h1",
    "frf_lpm",
]


# ---------------------------------------------------------------------------- non-periodic


def _band(f: np.ndarray, f_range) -> np.ndarray:
    ok = f > 0
    if f_range is not None:
        lo, hi = f_range
        ok &= (f >= lo) & (f <= hi)
    return ok


def _welch_dof_factor(w: np.ndarray, step: int, nseg: int) -> float:
    """Variance inflation of a Welch average from segment overlap (Welch 1967)."""
    n = len(w)
    total = 1.0
    e = float(np.sum(w**2))
    for j in range(1, nseg):
        shift = j * step
        if shift >= n:
            break
        rho = float(np.sum(w[: n - shift] * w[shift:])) / e
        total += 2.0 * (1.0 - j / nseg) * rho**2
    return total


def frf_h1(
    u: np.ndarray,
    y: np.ndarray,
    *,
    fs: float,
    nperseg: int | None = None,
    noverlap: int | None = None,
    window: str = "hann",
    reference: np.ndarray | None = None,
    f_range: tuple[float, float] | None = None,
    outputs: Sequence[str] | None = None,
    sources: Sequence[str] = (),
    meta: dict | None = None,
    present: np.ndarray | None = None,
) -> FRFData:
    """H1 estimate from Welch-averaged cross spectra, with coherence.

    ``G = S_XY / S_XU`` with ``X = u`` (H1) or ``X = r`` (closed loop,
    ``reference`` given). Each segment is linearly detrended and windowed.

    Parameters
    ----------
    u : ndarray, shape (N,)
        Input, the motor torque [N m].
    y : ndarray, shape (N,) or (N, ny)
        Outputs.
    fs : float
        Sample rate [Hz].
    nperseg : int, optional
        Segment length; default the largest power of two <= N / 8.
    noverlap : int, optional
        Overlap in samples; default ``nperseg // 2``.
    window : str
        Window name for :func:`scipy.signal.get_window`.
    reference : ndarray, optional
        Injected excitation ``r`` (closed-loop logs).
    f_range : (float, float), optional
        Keep lines in this band [Hz]; DC and Nyquist are always excluded.
    present : ndarray of bool, shape (N,), optional
        Samples logged (False: a dropped sample, filled). Only segments without a dropped sample
        are averaged when at least two are; otherwise all, filled, and ``meta["filled_samples"]``
        says how many samples were filled.

    Returns
    -------
    FRFData
        ``cov[k] = S_VV S_XX / (n_eff |S_XU|^2)`` with ``S_VV`` the residual
        (``Y - G U``) cross-spectral matrix and ``n_eff`` the number of
        segments corrected for overlap; ``dof = round(n_eff) - 1``.
    """
    from scipy.signal import detrend, get_window

    u = np.asarray(u, dtype=float)
    y, outputs = as_outputs(y, outputs)
    N = len(u)
    if nperseg is None:
        nperseg = 2 ** int(math.floor(math.log2(max(N // 8, 16))))
    nperseg = int(nperseg)
    if nperseg < 16 or nperseg > N:
        raise InputError(f"nperseg: {nperseg}, expected 16 <= nperseg <= {N} (the log length)")
    noverlap = nperseg // 2 if noverlap is None else int(noverlap)
    if not 0 <= noverlap < nperseg:
        raise InputError(f"noverlap: {noverlap}, expected 0 <= noverlap < nperseg ({nperseg})")
    step = nperseg - noverlap
    cols = [u[:, None]] + ([np.asarray(reference, dtype=float)[:, None]] if reference is not None else []) + [y]
    x = np.concatenate(cols, axis=1)
    n_in = len(cols) - 1
    segs = np.lib.stride_tricks.sliding_window_view(x, nperseg, axis=0)[::step]  # (nseg, ns, nperseg)
    nseg = segs.shape[0]
    if nseg < 2:
        raise InputError(f"nperseg: {nperseg} leaves {nseg} segment in {N} samples, expected at least 2")
    gap_info = {}
    if present is not None and not np.all(present):
        whole = np.lib.stride_tricks.sliding_window_view(np.asarray(present, bool), nperseg)[::step].all(axis=1)
        if whole.sum() >= 2:
            segs = segs[whole]
            gap_info = {"segments_with_gaps_left_out": int(nseg - whole.sum())}
            nseg = segs.shape[0]
        else:
            gap_info = {"filled_samples": int(np.count_nonzero(~np.asarray(present, bool)))}
    w = get_window(window, nperseg)
    X = np.fft.rfft(detrend(segs, axis=-1, type="linear") * w, axis=-1)  # (nseg, ns, nf)
    X = np.moveaxis(X, -1, 1)  # (nseg, nf, ns)
    f = np.fft.rfftfreq(nperseg, 1.0 / fs)
    keep = _band(f, f_range)
    keep[-1] = keep[-1] and (nperseg % 2 == 1)
    X = X[:, keep]
    f = f[keep]
    if f.size == 0:
        raise InputError(f"f_range: {f_range!r} holds no frequency line")
    U = X[:, :, 0]
    Xr = X[:, :, 1] if reference is not None else U
    Y = X[:, :, n_in:]
    Sxu = (U * Xr.conj()).mean(axis=0)
    Sxy = (Y * Xr.conj()[:, :, None]).mean(axis=0)
    Sxx = (np.abs(Xr) ** 2).mean(axis=0)
    Syy = (np.abs(Y) ** 2).mean(axis=0)
    G = Sxy / Sxu[:, None]
    V = Y - G[None] * U[:, :, None]
    SigV = herm_outer(V) / (nseg - 1)
    n_eff = nseg / _welch_dof_factor(w, step, nseg)
    cov = SigV * (Sxx / (n_eff * np.abs(Sxu) ** 2))[:, None, None]
    noise_var = diag_real(cov)
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.clip((np.abs(Sxy) ** 2 / (Sxx[:, None] * Syy)).real, 0.0, 1.0)
    info = dict(meta or {})
    info.update(
        {
            "estimator": "h1",
            "fs": float(fs),
            "nperseg": nperseg,
            "noverlap": noverlap,
            "window": window,
            "segments": nseg,
            **gap_info,
            "n_eff": float(n_eff),
            "snr_db": line_snr_db(G, noise_var, outputs),
            "excitation_signal": "r" if reference is not None else "tau_m",
        }
    )
    return FRFData(
        f=f, outputs=outputs, G=G, cov=cov, dof=max(int(round(n_eff)) - 1, 1), noise_var=noise_var,
        coherence=coh, input="tau_m", method="closed-loop" if reference is not None else "h1",
        sources=tuple(sources), meta=info,
    )


def frf_lpm(
    u: np.ndarray,
    y: np.ndarray,
    *,
    fs: float,
    degree: int = 2,
    half_width: int | None = None,
    step: int | None = None,
    reference: np.ndarray | None = None,
    f_range: tuple[float, float] | None = None,
    outputs: Sequence[str] | None = None,
    sources: Sequence[str] = (),
    meta: dict | None = None,
) -> FRFData:
    """Local polynomial method: transient- and leakage-robust FRF of arbitrary excitation.

    The DFT of the whole record is taken. Around each estimation bin ``k``,
    over ``r = -n..n``, ``Y(k+r) = G_k(r) U(k+r) + T_k(r) + V(k+r)`` with
    ``G_k`` and ``T_k`` polynomials of ``degree`` in ``r``; least squares
    gives ``G = G_k(0)``, the residuals the noise covariance (dof
    ``q = 2n + 1 - 2 (degree + 1)``), and ``cov(G) = C_V [(K^H K)^-1]_00``.
    With ``reference`` (closed loop), ``[Y, U]`` are regressed on ``r`` and
    ``G = G_yr / G_ur`` with its linearized (errors-in-variables) covariance.

    Parameters
    ----------
    u, y, fs
        Input [N m], outputs, sample rate [Hz].
    degree : int
        Polynomial degree (2 as in Pintelon and Schoukens).
    half_width : int, optional
        ``n``; default ``degree + 4`` (``q = 7`` for degree 2).
    step : int, optional
        Distance between estimation bins; default ``2 n + 1`` (windows do not
        overlap, so the estimates at different lines are independent).
    reference : ndarray, optional
        Injected excitation ``r`` of a closed-loop log.
    f_range : (float, float), optional
        Band of the estimation lines [Hz].
    """
    u = np.asarray(u, dtype=float)
    y, outputs = as_outputs(y, outputs)
    N = len(u)
    degree = int(degree)
    if degree < 0:
        raise InputError(f"degree: {degree}, expected >= 0")
    n = degree + 4 if half_width is None else int(half_width)
    npar = 2 * (degree + 1)
    nw = 2 * n + 1
    q = nw - npar
    if q < 1:
        raise InputError(f"half_width: {n} leaves no degree of freedom for degree {degree}; expected >= {degree + 1}")
    step = nw if step is None else int(step)
    if step < 1:
        raise InputError(f"step: {step}, expected >= 1")
    ny = y.shape[1]
    if reference is not None:
        xin = np.asarray(reference, dtype=float)
        zout = np.concatenate([y, u[:, None]], axis=1)
    else:
        xin = u
        zout = y
    # remove mean and linear trend from the whole record: not needed for correctness (T absorbs
    # it) but keeps the polynomial terms small at the lowest lines
    t = np.arange(N) - (N - 1) / 2.0
    def _detr(a):
        a = a - a.mean(axis=0)
        return a - np.outer(t, (t @ a) / (t @ t)) if a.ndim == 2 else a - t * (t @ a) / (t @ t)
    Xf = np.fft.rfft(_detr(xin)) / math.sqrt(N)
    Zf = np.fft.rfft(_detr(zout), axis=0) / math.sqrt(N)
    nb = len(Xf)
    f_all = np.arange(nb) * fs / N
    centers = np.arange(max(n, 1), nb - 1 - n, step)
    centers = centers[_band(f_all[centers], f_range)]
    if centers.size == 0:
        raise InputError(f"f_range: {f_range!r} holds no frequency line (or the log is too short for the LPM window)")
    r = np.arange(-n, n + 1)
    idx = centers[:, None] + r[None, :]  # (nc, nw)
    rn = (r / n)[:, None] ** np.arange(degree + 1)[None, :]  # (nw, degree+1)
    Xw = Xf[idx]  # (nc, nw)
    scale = np.sqrt((np.abs(Xw) ** 2).mean(axis=1))  # conditioning
    scale = np.where(scale > 0, scale, 1.0)
    Kmat = np.concatenate(
        [(Xw / scale[:, None])[:, :, None] * rn[None], np.broadcast_to(rn, (len(centers),) + rn.shape)], axis=2
    )  # (nc, nw, npar)
    Zw = Zf[idx]  # (nc, nw, nz)
    Kp = np.linalg.pinv(Kmat)  # (nc, npar, nw)
    theta = Kp @ Zw  # (nc, npar, nz)
    E = Zw - Kmat @ theta
    C = np.einsum("cwi,cwj->cij", E, E.conj()) / q  # (nc, nz, nz)
    g00 = np.real(np.einsum("cw,cw->c", Kp[:, 0, :], Kp[:, 0, :].conj())) / scale**2
    Gz = theta[:, 0, :] / scale[:, None]  # (nc, nz)
    covz = C * g00[:, None, None]
    Sxx = (np.abs(Xw) ** 2).mean(axis=1)
    if reference is None:
        G = Gz
        cov = covz
        sig = np.abs(G) ** 2 * Sxx[:, None]
        noise = diag_real(C)
    else:
        Gu = Gz[:, ny]
        G = Gz[:, :ny] / Gu[:, None]
        J = np.concatenate([np.broadcast_to(np.eye(ny), (len(centers), ny, ny)), -G[:, :, None]], axis=2)
        cov = J @ covz @ np.conj(np.swapaxes(J, 1, 2)) / (np.abs(Gu) ** 2)[:, None, None]
        sig = np.abs(Gz[:, :ny]) ** 2 * Sxx[:, None]
        noise = diag_real(C)[:, :ny]
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = sig / (sig + noise)
    noise_var = diag_real(cov)
    info = dict(meta or {})
    info.update(
        {
            "estimator": "lpm",
            "fs": float(fs),
            "degree": degree,
            "half_width": n,
            "step": step,
            "lpm_dof": q,
            "record_samples": N,
            "snr_db": line_snr_db(G, noise_var, outputs),
            "excitation_signal": "r" if reference is not None else "tau_m",
        }
    )
    return FRFData(
        f=f_all[centers], outputs=outputs, G=G, cov=cov, dof=q, noise_var=noise_var, coherence=coh,
        input="tau_m", method="closed-loop" if reference is not None else "lpm", sources=tuple(sources), meta=info,
    )
