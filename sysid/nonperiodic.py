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
    "excited_band",
    "nonperiodic_notes",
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


#: Differences taken of an angle before the local fit (a free joint's angles integrate twice).
ANGLE_DIFFERENCES = 2
#: Roughness of the input spectrum (median over the excited band of std / mean of ``|U|^2`` over an
#: LPM window) below which it counts as smooth (a sweep): the local model then leaves the
#: transient out. Random inputs give about 0.9, sweeps about 0.01.
SMOOTH_INPUT_ROUGHNESS = 0.3
#: Excited band: lines whose input power is within this many dB of the strongest line within a decade.
EXCITED_DB = 20.0


def excited_band(u: np.ndarray, fs: float, db: float = EXCITED_DB) -> tuple[float, float]:
    """The band where the input has power [Hz]: ``(fmin, fmax)``.

    The input's power spectral density (Welch, Hann segments of a tenth of the record) at each
    frequency is compared with the strongest density within a decade either side; the band is
    the run of frequencies within ``db`` of it that holds the most power, from the last
    frequency below it (0 when it starts at the lowest). The comparison within a decade keeps the
    whole sweep of a log chirp (density falling as 1/f) and stops at the roll-off of filtered
    noise (a 4th-order low-pass at 300 Hz: at about 450 Hz, the Welch density's resolution of
    about 0.5 Hz included) and at a sweep's top.
    """
    from scipy.signal import welch

    u = np.asarray(u, dtype=float)
    nper = max(64, 2 ** int(math.floor(math.log2(max(len(u) // 10, 64)))))
    f, S = welch(u - u.mean(), fs=fs, nperseg=min(nper, len(u)))
    f, S = f[1:], S[1:]
    if not np.any(S > 0):
        raise InputError("tau_m: the input has no power at any frequency; expected an excitation")
    lf = np.log10(f)
    ref = np.array([S[(lf >= x - 1.0) & (lf <= x + 1.0)].max() for x in lf])
    ok = S >= ref * 10.0 ** (-db / 10.0)
    # the widest run of excited frequencies
    edges = np.flatnonzero(np.diff(np.concatenate([[0], ok.astype(int), [0]])))
    runs = edges.reshape(-1, 2)
    a, b = max(runs, key=lambda ab: float(np.sum(S[ab[0] : ab[1]])))
    lo = float(f[a - 1]) if a > 0 else 0.0  # the last frequency below the band: lines above it
    hi = float(f[b]) if b < len(f) else float(fs / 2)
    return lo, hi


def _differenced(x: np.ndarray, order: int, keep: int) -> np.ndarray:
    """``order``-th backward difference of ``x``, its last ``keep`` samples."""
    for _ in range(order):
        x = np.diff(x)
    return x[len(x) - keep :]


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
    differences: Sequence[int] | None = None,
    transient: bool | None = None,
    measured_torques: np.ndarray | None = None,
) -> FRFData:
    """Local polynomial method: transient- and leakage-robust FRF of arbitrary excitation.

    The DFT of the whole record is taken. Around each estimation bin ``k``,
    over ``r = -n..n``, ``Y(k+r) = G_k(r) U(k+r) + T_k(r) + V(k+r)`` with
    ``G_k`` and ``T_k`` polynomials of ``degree`` in ``r``; least squares
    gives ``G = G_k(0)``, the residuals the noise covariance (dof
    ``q = 2n + 1 - 2 (degree + 1)``), and ``cov(G) = C_V [(K^H K)^-1]_00``.
    With ``reference`` (closed loop), ``[Y, U]`` are regressed on ``r`` and
    ``G = G_yr / G_ur`` with its linearized (errors-in-variables) covariance.

    The transient term ``T`` is a rational function with the system's poles. A free-running
    joint's angles integrate the torque twice: their transient has a double pole at DC, grows
    as ``1/k`` and ``1/k^2`` toward the lowest lines and there outweighs ``G U`` by about
    ``2 pi k``, which no local polynomial follows (the FRF of the angles is then biased at the
    lowest lines, and its noise estimate holds the misfit). So the angles are differenced
    (``differences``, twice by default) before the DFT: the local fit then sees the angular
    accelerations, whose transient is that of a system without the integrators, and ``G`` and
    its covariance are divided by ``(1 - exp(-j 2 pi f / fs))^d`` afterwards. The record loses
    the first ``max(d)`` samples of every signal (the differences are not circular).

    A swept sine's spectrum is smooth, not random (``|U|^2`` varies by about 1 % over a window
    where a random input's varies by 90 %, ``meta["input_roughness"]`` over the lines of
    :func:`excited_band`): its local ``U(k+r)`` is nearly a polynomial, and ``G U`` and ``T``
    are not told apart reliably. With ``transient=None`` the estimator then fits
    ``G`` alone (``meta["transient_term"] = False``), which is unbiased when the record begins and
    ends with the joint at rest (a zero tail after the sweep; the angles' rigid-body drift is
    removed by the differences).

    Parameters
    ----------
    u, y, fs
        Input [N m], outputs, sample rate [Hz].
    degree : int
        Polynomial degree (2 as in Pintelon and Schoukens).
    half_width : int, optional
        ``n``; default ``degree + 4`` (``q = 7`` for degree 2) with the transient term,
        ``degree + 3`` without; with measured torques the smallest ``n`` with ``q >= 7``.
    step : int, optional
        Distance between estimation bins; default ``2 n + 1`` (windows do not
        overlap, so the estimates at different lines are independent).
    reference : ndarray, optional
        Injected excitation ``r`` of a closed-loop log.
    f_range : (float, float), optional
        Band of the estimation lines [Hz].
    differences : sequence of int, optional
        Differences taken of each output before the DFT; default :data:`ANGLE_DIFFERENCES` for
        the angles (outputs named ``theta_*``), 0 for the rest.
    transient : bool, optional
        Fit the transient term; default (None) unless the input's spectrum is smooth.
    measured_torques : ndarray, shape (N,) or (N, ns), optional
        Measured signals of torques that act on the plant besides the input (the motor friction's
        ``sign(omega_M)``, :func:`sysid.log_frf.friction_signal`). Each enters the local model with
        its own polynomial FRF, a nuisance: ``Y = G U + sum_j G_j S_j + T + V``, so that ``G`` is
        the FRF with those torques held out rather than a best linear approximation that absorbs
        them (on the cobot joint with Coulomb friction and noise excitation: D_M +160 % and J_M
        +0.08 % as a BLA). Friction torque ``-F_c s`` acts where the input does, so its FRF is
        that of the input but for the actuator. The default half width grows with ``ns`` so that
        ``q`` stays 7 or 8.
    """
    u = np.asarray(u, dtype=float)
    y, outputs = as_outputs(y, outputs)
    degree = int(degree)
    if degree < 0:
        raise InputError(f"degree: {degree}, expected >= 0")
    ny = y.shape[1]
    if differences is None:
        differences = [ANGLE_DIFFERENCES if str(o).startswith("theta") else 0 for o in outputs]
    differences = [int(d) for d in differences]
    if len(differences) != ny or any(d < 0 or d > 3 for d in differences):
        raise InputError(f"differences: {differences!r}, expected one integer 0-3 per output ({ny})")
    if reference is not None:
        xin = np.asarray(reference, dtype=float)
        zout = np.concatenate([y, u[:, None]], axis=1)
        dz = differences + [0]
    else:
        xin = u
        zout = y
        dz = differences
    dmax = max(dz)
    N = len(u) - dmax
    if N < 16:
        raise InputError(f"the log holds {len(u)} samples, too short for the LPM")
    zout = np.column_stack([_differenced(zout[:, j], d, N) for j, d in enumerate(dz)])
    xin = xin[dmax:]
    # the mean only touches the DC bin, which no window reaches; removed to keep the numbers small
    Xf = np.fft.rfft(xin - xin.mean()) / math.sqrt(N)
    Zf = np.fft.rfft(zout - zout.mean(axis=0), axis=0) / math.sqrt(N)
    nb = len(Xf)
    f_all = np.arange(nb) * fs / N
    zk = np.exp(-2j * np.pi * f_all / fs)

    if measured_torques is not None:
        mt = np.asarray(measured_torques, dtype=float)
        mt = mt.reshape(len(mt), -1)
        if mt.shape[0] != len(u):
            raise InputError(f"measured_torques: {mt.shape[0]} samples, expected {len(u)} (those of the input)")
        mt = mt[dmax:]
        Sf = np.fft.rfft(mt - mt.mean(axis=0), axis=0) / math.sqrt(N)  # (nb, ns)
    else:
        Sf = np.zeros((len(Xf), 0), dtype=complex)
    ns = Sf.shape[1]

    def local_fit(with_t: bool):
        npar = (1 + ns + (1 if with_t else 0)) * (degree + 1)
        # default: q = 2n + 1 - npar of 7 or 8 (n = degree + 4 with the transient term, degree + 3 without)
        n = int(math.ceil((npar + 6) / 2)) if half_width is None else int(half_width)
        nw = 2 * n + 1
        q = nw - npar
        if q < 1:
            raise InputError(f"half_width: {n} leaves no degree of freedom for degree {degree}; expected >= {degree + 1}")
        stp = nw if step is None else int(step)
        if stp < 1:
            raise InputError(f"step: {stp}, expected >= 1")
        centers = np.arange(max(n, 1), nb - 1 - n, stp)
        centers = centers[_band(f_all[centers], f_range)]
        if centers.size == 0:
            raise InputError(f"f_range: {f_range!r} holds no frequency line (or the log is too short for the LPM window)")
        r = np.arange(-n, n + 1)
        idx = centers[:, None] + r[None, :]  # (nc, nw)
        rn = (r / n)[:, None] ** np.arange(degree + 1)[None, :]  # (nw, degree+1)
        Xw = Xf[idx]  # (nc, nw)
        scale = np.sqrt((np.abs(Xw) ** 2).mean(axis=1))  # conditioning
        scale = np.where(scale > 0, scale, 1.0)
        blocks = [(Xw / scale[:, None])[:, :, None] * rn[None]]
        for j in range(ns):  # a measured torque: its own local FRF, a nuisance
            Sw = Sf[idx, j]
            sc = np.sqrt((np.abs(Sw) ** 2).mean(axis=1))
            blocks.append((Sw / np.where(sc > 0, sc, 1.0)[:, None])[:, :, None] * rn[None])
        if with_t:
            blocks.append(np.broadcast_to(rn, (len(centers),) + rn.shape))
        Kmat = np.concatenate(blocks, axis=2)  # (nc, nw, npar)
        Kp = np.linalg.pinv(Kmat)  # (nc, npar, nw)
        g00 = np.real(np.einsum("cw,cw->c", Kp[:, 0, :], Kp[:, 0, :].conj())) / scale**2
        return dict(n=n, q=q, step=stp, centers=centers, idx=idx, Kmat=Kmat, Kp=Kp, g00=g00, scale=scale, Xw=Xw)

    fit = local_fit(True)
    # roughness of the input spectrum where it has power: the spread of |U|^2 over each window
    # over its mean, about 0.9 for a random input (|U|^2 exponential), about 0.01 for a sweep
    p_w = np.abs(fit["Xw"]) ** 2
    lo, hi = excited_band(xin, fs)
    fc = f_all[fit["centers"]]
    judged = (fc > lo) & (fc <= hi)
    with np.errstate(invalid="ignore", divide="ignore"):
        cv = p_w.std(axis=1) / p_w.mean(axis=1)
    roughness = float(np.nanmedian(cv[judged] if judged.any() else cv))
    smooth = roughness < SMOOTH_INPUT_ROUGHNESS
    with_t = (not smooth) if transient is None else bool(transient)
    if not with_t:
        fit = local_fit(False)
    centers, idx, Kmat, Kp, g00, scale, q = (fit[k] for k in ("centers", "idx", "Kmat", "Kp", "g00", "scale", "q"))
    Zw = Zf[idx]  # (nc, nw, nz)
    theta = Kp @ Zw  # (nc, npar, nz)
    E = Zw - Kmat @ theta
    C = np.einsum("cwi,cwj->cij", E, E.conj()) / q  # (nc, nz, nz)
    # back from the differenced signals: divide by (1 - z^-1)^d per output
    dd = np.stack([(1.0 - zk[centers]) ** d for d in dz], axis=1)  # (nc, nz)
    Gd = theta[:, 0, :] / scale[:, None]
    Gz = Gd / dd
    covz = C * g00[:, None, None] / (dd[:, :, None] * dd.conj()[:, None, :])
    Sxx = (np.abs(fit["Xw"]) ** 2).mean(axis=1)
    if reference is None:
        G = Gz
        cov = covz
        sig = np.abs(Gd) ** 2 * Sxx[:, None]
        noise = diag_real(C)
    else:
        Gu = Gz[:, ny]
        G = Gz[:, :ny] / Gu[:, None]
        J = np.concatenate([np.broadcast_to(np.eye(ny), (len(centers), ny, ny)), -G[:, :, None]], axis=2)
        cov = J @ covz @ np.conj(np.swapaxes(J, 1, 2)) / (np.abs(Gu) ** 2)[:, None, None]
        sig = np.abs(Gd[:, :ny]) ** 2 * Sxx[:, None]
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
            "half_width": fit["n"],
            "step": fit["step"],
            "lpm_dof": q,
            "record_samples": N,
            "differences": {str(o): int(d) for o, d in zip(outputs, differences)},
            "transient_term": with_t,
            "measured_torques": ns,
            "input_roughness": roughness,
            "input_spectrum": "smooth (a sweep)" if smooth else "random",
            "snr_db": line_snr_db(G, noise_var, outputs),
            "excitation_signal": "r" if reference is not None else "tau_m",
        }
    )
    return FRFData(
        f=f_all[centers], outputs=outputs, G=G, cov=cov, dof=q, noise_var=noise_var, coherence=coh,
        input="tau_m", method="closed-loop" if reference is not None else "lpm", sources=tuple(sources), meta=info,
    )


def nonperiodic_notes(frf: FRFData) -> list[str]:
    """What a user of a non-periodic FRF should be told: the band chosen from the input's power, a
    sweep fitted without the transient term, and the friction a position loop brings to the fore."""
    meta = frf.meta or {}
    notes = []
    sel = meta.get("selection", {})
    if sel.get("band_source") == "input power" and meta.get("excited_band_source") == "sweep design":
        lo, hi = sel["band_hz"]
        notes.append(f"non-periodic log: the lines where the input has power, {frf.f[0]:.4g}-{frf.f[-1]:.4g} Hz, are "
                     f"used (within the sidecar's sweep, {lo:.4g}-{hi:.4g} Hz: below its start the input holds only "
                     "the onset's spread; --band FMIN:FMAX overrides)")
    elif sel.get("band_source") == "input power":
        hi = sel["band_hz"][1]
        notes.append(f"non-periodic log: the lines where the input has power, {frf.f[0]:.4g}-{frf.f[-1]:.4g} Hz, are "
                     f"used (input within {EXCITED_DB:g} dB of its strongest line within a decade up to {hi:.4g} Hz; "
                     "--band FMIN:FMAX overrides)")
    if meta.get("measured_friction"):
        notes.append("the motor friction is held out of the FRF as a measured input (sign(omega_M) from theta_m, its "
                     "own local FRF in the LPM): J_M, D_M and the rest are those of the linear plant, not of a best "
                     "linear approximation that shows the friction as damping; its size F_c is not estimated on a "
                     "non-periodic log, nor is the load's friction held out")
    if meta.get("estimator") == "lpm" and meta.get("transient_term") is False:
        notes.append("the input's spectrum is smooth (a sweep): the LPM fits the FRF without a transient term, which "
                     "assumes the joint at rest at the start and the end of the record (end the sweep with a zero tail "
                     "of a few decay times of the resonance)")
    if meta.get("estimator") in ("lpm", "h1") and frf.method == "closed-loop":
        notes.append("non-periodic log in closed loop: a position loop keeps the joint near its start, so it moves "
                     "slowly and its friction (not estimated on non-periodic logs) weighs far more than on a joint "
                     "running free; if the fit fails or reports model error, excite open loop with the joint "
                     "running free (docs/identification.md, non-periodic excitation)")
    return notes
