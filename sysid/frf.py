"""Nonparametric frequency response functions from logs.

The result type :class:`FRFData` is the contract between FRF estimation, the
grey-box fit and the reports.

Estimators (Pintelon and Schoukens, *System Identification: A Frequency
Domain Approach*, 2nd ed., chapters 2, 3 and 7):

``periodic``
    Multisine logs with an integer number of periods per realization.
    Transient periods are dropped (detected from the per-period spectra when
    the sidecar does not say), a significant drift of the angles is removed as
    a ramp, and the DFT of the remaining ``P`` whole periods puts the excited
    lines at bins ``P k`` free of leakage: ``G = Y(Pk) / U(Pk)`` (the mean of
    the per-period spectra). The bins between the lines carry only noise and
    leakage (drift, a transient remainder), which is smooth in frequency: a
    local polynomial (degree 2) over the ``4 (P - 1)`` nearest free bins gives
    the leakage at the line (subtracted) and, from its residuals, the noise
    covariance of all signals at the line (robust periodic LPM, Pintelon and
    Schoukens ch. 7). The covariance of ``G`` is the linearized
    errors-in-variables one, ``J C J^H / |U|^2`` with ``J = [-G, I]`` and ``C``
    the joint noise covariance of ``[u, y]``, so noise on the input enters
    and noise common to the outputs shows as off-diagonal covariance. This
    replaced the spread of the per-period spectra, which leakage of drifting
    angles and of closed-loop noise inflated (1.5-7x against Monte Carlo on
    the bench simulator).
``bla``
    Several realizations (random phases): the best linear approximation is
    the mean of the per-realization FRFs; the noise variance comes from each
    realization's free bins (above), the total variance from the spread over
    the realizations, and the difference is the variance of the stochastic
    nonlinear distortions (``dist_var``, per line). It enters ``cov`` when
    it is significant over the band (``meta["distortion"]``). On an odd grid
    the output at the non-excited odd and even bins of the band, relative to
    the noise there, gives the odd and even distortion levels
    (``meta["distortion_levels"]``, about 0 dB without distortion). With one
    realization of such a grid the odd detection lines' excess over the noise,
    smoothed over neighbours and divided by ``|U|^2``, is the distortion
    variance at the excited lines (``dist_var``); it enters ``cov`` when
    significant (``meta["distortion"]["source"]``).
``closed-loop``
    The excitation is the injected signal ``r``: ``G = S_YR / S_UR`` (ratio of
    cross spectra with the reference), which feedback of the noise does not
    bias. Periodic ``r`` uses the periodic estimator (the ratio at the lines
    of the record DFT, where ``r`` alone is excited), non-periodic ``r`` the
    LPM with ``r`` as regressor (``G = G_yr / G_ur``) or the Welch form of
    :func:`frf_h1`.
``h1``
    Welch cross spectra ``G = S_YU / S_UU`` with coherence, for non-periodic
    excitation (chirp, noise, normal operation).
``lpm``
    Local polynomial method: at each line, ``G`` and the transient/leakage
    term are local polynomials (degree 2) over a window of neighbouring DFT
    bins; the residuals give the noise covariance.

Covariance convention (what the fit needs): ``FRFData.cov[k]`` is the
covariance matrix of the *estimate* ``G[k]`` across outputs (already that of
the average over the periods; for a BLA the per-realization covariances summed
and divided by ``M**2``). ``dof`` is the number of independent complex noise
samples behind that sample covariance: ``4 (P - 1) - 3`` per realization of
``P`` used periods (free bins less the local polynomial's parameters), summed
over realizations; ``2 n + 1 - 2 (degree + 1)`` for the LPM; the equivalent
number of Welch segments minus one for H1. A fit doing sample maximum
likelihood corrects its cost with ``dof``. Where the input SNR at a line is
low (closed loop inside the loop bandwidth, ``meta["input_snr_db"]``) the
linearization no longer holds and ``cov`` is conservative there.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace
from functools import lru_cache
from typing import Sequence

import numpy as np
import pandas as pd

from .errors import InputError
from .excitation import far_above

__all__ = [
    "FRFData",
    "ESTIMATION_METHODS",
    "frf_periodic",
    "frf_h1",
    "fill_dropped_periodic",
    "steady_records",
    "frf_lpm",
    "frf_from_log",
    "frf_from_logs",
    "detect_transient_periods",
    "default_outputs",
    "frf_summary",
    "parse_band",
    "select_lines",
    "take_lines",
    "line_mask",
]

#: Values of ``method`` accepted by :func:`frf_from_log` (``auto`` chooses).
ESTIMATION_METHODS = ("auto", "periodic", "h1", "lpm", "closed-loop")

_KNOWN_OUTPUTS = ("theta_m", "theta_l", "tau_s")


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

    def __post_init__(self) -> None:
        nf, ny = len(self.f), len(self.outputs)
        if self.G.shape != (nf, ny):
            raise ValueError(f"G has shape {self.G.shape}, expected {(nf, ny)}")
        if self.cov.shape != (nf, ny, ny):
            raise ValueError(f"cov has shape {self.cov.shape}, expected {(nf, ny, ny)}")

    def column(self, output: str) -> int:
        return self.outputs.index(output)


# ---------------------------------------------------------------------------- helpers


def _as_outputs(y: np.ndarray, outputs: Sequence[str] | None) -> tuple[np.ndarray, tuple]:
    y = np.asarray(y, dtype=float)
    if y.ndim == 1:
        y = y[:, None]
    if outputs is None:
        outputs = tuple(_KNOWN_OUTPUTS[: y.shape[1]]) if y.shape[1] <= 3 else tuple(f"y{i}" for i in range(y.shape[1]))
    outputs = tuple(outputs)
    if len(outputs) != y.shape[1]:
        raise ValueError(f"outputs names {len(outputs)} signals, y has {y.shape[1]} columns")
    return y, outputs


def _herm_outer(V: np.ndarray) -> np.ndarray:
    """Sum over axis 0 of v v^H; V shape (n, nk, ny) -> (nk, ny, ny)."""
    return np.einsum("pki,pkj->kij", V, V.conj())


def _diag_real(cov: np.ndarray) -> np.ndarray:
    return np.real(np.einsum("kii->ki", cov)).copy()


def _stats(values: np.ndarray) -> dict:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return {}
    return {"min": float(v.min()), "median": float(np.median(v)), "max": float(v.max())}


def _snr_db(G: np.ndarray, var: np.ndarray, outputs: tuple) -> dict:
    with np.errstate(divide="ignore", invalid="ignore"):
        snr = 10.0 * np.log10(np.abs(G) ** 2 / var)
    return {out: _stats(snr[:, j]) for j, out in enumerate(outputs)}


def detect_transient_periods(Z: np.ndarray, max_drop: int | None = None) -> tuple[int, list[float]]:
    """Number of leading periods that differ from the steady state.

    Parameters
    ----------
    Z : ndarray, complex, shape (P, nk, ns)
        Spectra of each period at the excited lines for ``ns`` signals (any units).
    max_drop : int, optional
        Most periods that may be dropped; default ``P - 2``.

    Returns
    -------
    n_drop : int
        Leading periods whose distance from the mean of the last half of the
        periods exceeds what the noise (estimated from that last half) explains.
    scores : list of float
        The normalized distance of each period (about 1 for a steady-state
        period, much larger during a transient).

    Notes
    -----
    The reference is the mean of the last ``H = max(2, P // 2)`` periods; the
    noise variance per line and signal is their sample variance. For a
    steady-state period outside the reference the expected squared distance
    is ``(1 + 1/H)`` times that variance; per signal the distances are summed
    over the lines and divided by this expectation, and the largest ratio over
    the signals is the score. A period is a transient while its score exceeds
    ``1 + max(0.5, 6 sqrt(2 / ((H - 1) n_eff)))`` with ``n_eff`` the effective
    number of lines (scores of periods inside the reference are ``(H - 1)/H``
    on average).
    """
    Z = np.asarray(Z)
    P = Z.shape[0]
    if P < 3:
        return 0, [1.0] * P
    H = max(2, P // 2)
    ref = Z[-H:].mean(axis=0)
    s2 = (np.abs(Z[-H:] - ref) ** 2).sum(axis=0) / (H - 1)  # (nk, ns)
    d = (np.abs(Z - ref) ** 2).sum(axis=1)  # (P, ns)
    level = (np.abs(ref) ** 2).sum(axis=0)
    denom = np.maximum((1.0 + 1.0 / H) * s2.sum(axis=0), 1e-24 * level + 1e-300)
    scores = (d / denom).max(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        n_eff = s2.sum(axis=0) ** 2 / (s2**2).sum(axis=0)
    n_eff = np.nanmin(np.where(np.isfinite(n_eff) & (n_eff > 0), n_eff, np.inf))
    if not np.isfinite(n_eff):
        n_eff = Z.shape[1]
    threshold = 1.0 + max(0.5, 6.0 * math.sqrt(2.0 / ((H - 1) * n_eff)))
    limit = P - H if max_drop is None else min(max_drop, P - 2)
    n_drop = 0
    while n_drop < limit and scores[n_drop] > threshold:
        n_drop += 1
    return n_drop, [float(s) for s in scores]


def _excited_lines(X: np.ndarray, rel: float = 1e-3) -> np.ndarray:
    """Bins (1..N/2-1) whose mean spectrum over periods stands out (above the noise, and far above
    the rest: :func:`sysid.excitation.far_above`); X shape (P, nbin)."""
    Xm = X.mean(axis=0)
    mag2 = np.abs(Xm) ** 2
    nb = len(Xm)
    P = X.shape[0]
    noise = (np.abs(X - Xm) ** 2).sum(axis=0) / max(P - 1, 1) / P
    ok = (mag2 > (rel**2) * mag2[1 : nb - 1].max()) & (mag2 > 100.0 * noise)
    ok[0] = False
    ok[-1] = False
    return far_above(mag2, np.flatnonzero(ok))


# ---------------------------------------------------------------------------- periodic


@dataclass(frozen=True)
class _Realization:
    G: np.ndarray  # (nk, ny)
    cov: np.ndarray  # (nk, ny, ny) covariance of G (of the mean over periods)
    coherence: np.ndarray  # (nk, ny)
    periods: int  # used
    dropped: int
    scores: list
    det_level: dict  # output -> {"odd": (Ybar2, noise2), "even": ...}
    drift: np.ndarray  # (ns,) bool: drift ramps removed per signal [u, (r), y...]
    dof: int  # noise bins behind cov
    input_snr: np.ndarray  # (nk,) dB, |U|^2 over the input noise at each line
    exc_level: np.ndarray  # (ny,) mean |Ybar|^2 at the excited lines
    u2: np.ndarray | None = None  # (nk,) |U|^2 at the lines (record DFT, leakage removed)
    suggested: int = 0  # transient periods the detector sees where a count was given
    filled: int = 0  # dropped samples filled from the same phase of the other periods
    left_out: tuple = ()  # steady periods (0-based in the realization) left out for their gaps


#: A steady period with more of its samples dropped than this fraction is left out of the record.
MAX_FILLED_FRACTION = 0.05


def _fill_from_periods(seg: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """Dropped samples of steady periods filled from the same phase of the other periods.

    ``seg`` (P, n_per, ns) steady periods, ``have`` (P, n_per) True where a sample was logged. A
    period with more than :data:`MAX_FILLED_FRACTION` of its samples dropped is left out, and so
    are the periods on the shorter side of it (the record stays contiguous). An empty slot gets the
    linear interpolation between its logged neighbours plus the mean error of that interpolation at
    the same phase of the other periods, so the excitation's fast content comes from the other
    periods and drift, noise and a slow transient from the neighbours (a phase dropped in every
    period gets the interpolation alone). Returns the periods kept, their mask in the input and
    the number of samples filled.
    """
    good = (~have).mean(axis=1) <= MAX_FILLED_FRACTION
    # the longest run of consecutive good periods: joining periods across a left-out one would put
    # the drift over the period left out as a step into the record
    edges = np.flatnonzero(np.diff(np.concatenate([[0], good.astype(np.int8), [0]])))
    runs = list(zip(edges[::2], edges[1::2]))
    keep = np.zeros_like(good)
    if runs:
        a, b = max(runs, key=lambda ab: ab[1] - ab[0])
        keep[a:b] = True
    if keep.sum() < 2:
        raise InputError(
            f"{int((~good).sum())} of {len(good)} steady-state periods have more than "
            f"{100 * MAX_FILLED_FRACTION:g} % of their samples dropped, leaving no 2 consecutive periods; "
            "nothing can bridge these gaps"
        )
    seg, have = seg[keep].copy(), have[keep]
    # linear interpolation between the logged neighbours, plus the error that interpolation makes
    # at the same phase of the other periods (where the sample and the same neighbours were logged):
    # exact for the periodic part (the excitation's fast content that interpolation misses near
    # Nyquist), while drift and noise come from the neighbours. Only logged samples enter, so
    # filling filled data changes nothing.
    P, n_per, ns = seg.shape
    out = seg.reshape(-1, ns)
    flat_have = have.reshape(-1)
    at, empty = np.flatnonzero(flat_have), np.flatnonzero(~flat_have)
    j = np.searchsorted(at, empty)
    R = at[np.minimum(j, at.size - 1)]
    L = at[np.maximum(j - 1, 0)]
    L = np.where(j == 0, R, L)
    R = np.where(j == at.size, L, R)
    w = np.where(R > L, (empty - L) / np.maximum(R - L, 1), 0.0)[:, None]
    fill = (1.0 - w) * out[L] + w * out[R]
    corr = np.zeros_like(fill)
    count = np.zeros(empty.size)
    p_of = empty // n_per
    for q in range(P):
        shift = (q - p_of) * n_per
        eq, lq, rq = empty + shift, L + shift, R + shift
        ok = (q != p_of) & (lq >= 0) & (rq < out.shape[0])
        ok[ok] &= flat_have[eq[ok]] & flat_have[lq[ok]] & flat_have[rq[ok]]
        idx = np.flatnonzero(ok)
        corr[idx] += out[eq[idx]] - ((1.0 - w[idx]) * out[lq[idx]] + w[idx] * out[rq[idx]])
        count[idx] += 1
    out[empty] = fill + corr / np.maximum(count, 1)[:, None]
    return out.reshape(seg.shape), keep, int(empty.size)


def _one_realization(
    x: np.ndarray, n_per: int, P: int, lines: np.ndarray, n_in: int, transient: int | None, detrend: bool,
    det_bins: dict, degree: int = 2, check: bool = False, present: np.ndarray | None = None,
) -> _Realization:
    """x: (P * n_per, ns) with columns [u, (r), y...]; n_in = 1 (u) or 2 (u, r). ``transient``
    periods are dropped (None: detected); with ``check``, the detector's count is recorded too.
    ``present`` (P * n_per,) marks the samples logged (None: all); the others are filled from the
    same phase of the other steady periods, or their period is left out."""
    ns = x.shape[1]
    seg = x[: P * n_per].reshape(P, n_per, ns)
    suggested = 0
    if transient is None or check:
        Z = np.fft.rfft(seg, axis=1)[:, lines, :]  # per-period spectra at the lines
        detected, scores = detect_transient_periods(Z)
        dropped = detected if transient is None else int(transient)
        suggested = detected if transient is not None else 0
    else:
        dropped, scores = int(transient), []
    Pu = P - dropped
    if Pu < 2:
        raise InputError(
            f"only {Pu} steady-state period(s) after dropping {dropped} transient period(s); "
            "need at least 2 to estimate the noise"
        )
    steady = seg[dropped:]
    filled, left_out, frac = 0, (), 0.0
    if present is not None and not present[dropped * n_per : P * n_per].all():
        steady, keep, filled = _fill_from_periods(steady, present[: P * n_per].reshape(P, n_per)[dropped:])
        left_out = tuple(int(k) + dropped for k in np.flatnonzero(~keep))
        Pu = steady.shape[0]
        frac = filled / (Pu * n_per)
    used = steady.reshape(Pu * n_per, ns)
    used, drift = _without_drift(used, Pu, n_per) if detrend else (used, np.zeros(ns, bool))
    # DFT of the whole steady-state record: the excited lines sit at bins Pu*k; the bins between
    # them hold only noise and leakage (drift, transient remainder), which is smooth in frequency:
    # a local polynomial over the neighbouring free bins estimates the leakage at the line (removed)
    # and the noise (co)variance of every signal there (Pintelon and Schoukens, robust periodic LPM)
    Xf = np.fft.rfft(used, axis=0)
    det_list = [(name, np.asarray(bins, dtype=int)) for name, bins in det_bins.items() if len(bins)]
    centers = np.concatenate([lines] + [bins for _, bins in det_list]) * Pu
    Zc, Sig, q0, dof = _local_leakage(Xf, centers, Pu, degree)
    if frac:
        # a filled sample carries no noise of its own: the free bins hold the noise of the logged
        # samples only, and fewer independent noise samples stand behind the covariance
        Sig = Sig / (1.0 - frac)
        dof = max(int(round(dof * (1.0 - frac))), 1)
    nl = len(lines)
    U = Zc[:nl, 0]
    Y = Zc[:nl, n_in:]
    G = Y / U[:, None]  # = S_YR / S_UR for a periodic reference r (zero at the bins between lines)
    # errors-in-variables: dG = (dY - G dU) / U, with the joint noise covariance of [u, (r), y]
    Jm = np.zeros((nl, Y.shape[1], ns), complex)
    Jm[:, :, 0] = -G
    Jm[:, :, n_in:] = np.eye(Y.shape[1])
    cov = (Jm @ Sig[:nl] @ np.conj(np.swapaxes(Jm, 1, 2))) * ((1.0 + q0[:nl]) / np.abs(U) ** 2)[:, None, None]
    sig = np.abs(Y) ** 2
    noise_y = np.real(np.einsum("kii->ki", Sig[:nl]))[:, n_in:] * (1.0 + q0[:nl, None])
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = np.where(sig > 0, np.maximum(sig - noise_y, 0.0) / sig, 0.0)
    u_noise = np.real(Sig[:nl, 0, 0]) * (1.0 + q0[:nl])
    with np.errstate(divide="ignore"):
        input_snr = 10 * np.log10(np.abs(U) ** 2 / u_noise)  # inf for a noise-free command
    det = {}
    start = nl
    for name, bins in det_list:
        sl = slice(start, start + len(bins))
        start += len(bins)
        noise = np.real(np.einsum("kii->ki", Sig[sl]))[:, n_in:] * (1.0 + q0[sl, None])
        det[name] = (np.abs(Zc[sl, n_in:]) ** 2, noise)  # per line (nbins, ny)
    return _Realization(
        G=G, cov=cov, coherence=np.clip(coh, 0.0, 1.0), periods=Pu, dropped=dropped, scores=scores,
        det_level=det, exc_level=(np.abs(Y / Pu) ** 2).mean(axis=0), drift=drift, dof=dof, input_snr=input_snr,
        suggested=suggested, filled=filled, left_out=left_out, u2=np.abs(U) ** 2,
    )


def _without_drift(used: np.ndarray, Pu: int, n_per: int):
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
    """The local polynomial of :func:`_local_leakage`: per centre the offsets of its ``n_o`` free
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


def _local_leakage(Xf: np.ndarray, centers: np.ndarray, P: int, degree: int):
    """Leakage-corrected values and noise covariance at bins ``centers`` of a record DFT.

    ``Xf`` (nbin, ns) is the DFT of ``P`` whole periods; ``centers`` are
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
    DFT) the estimator gives ``(X(c) - sum_j k_j X(c + o_j)) / U_c`` (:func:`_local_leakage`:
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
    bins, w, N = rows
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    return bins, w[:, :, None] * np.fft.rfft(x[:N], axis=0)[bins], N


def leakage_rows(u: np.ndarray, n_per: int, lines, degree: int = 2):
    """The part of :func:`leakage_map` that depends on ``u`` alone (the same for every signal):
    ``bins`` (nl, ne), the weights ``w`` (nl, ne) with ``A = w X[bins]``, and ``N``."""
    u = np.asarray(u, dtype=float)
    N = len(u) - len(u) % n_per
    P = N // n_per
    lines = np.asarray(lines, dtype=int)
    uu, _ = _without_drift(u[:N, None], P, n_per)
    Xu = np.fft.rfft(uu[:, 0])
    centers = lines * P
    offs, _K, Kp, _dof = _leakage_weights(len(Xu), centers, P, degree)
    k0 = Kp[:, 0, :]  # (nl, n_o)
    Uc = Xu[centers] - np.einsum("kj,kj->k", k0, Xu[centers[:, None] + offs])
    bins = np.concatenate([centers[:, None], centers[:, None] + offs], axis=1)
    w = np.concatenate([np.ones((len(centers), 1)), -k0], axis=1) / Uc[:, None]
    return bins, w, N


def _detection_bins(lines: np.ndarray, n_per: int) -> dict:
    """Non-excited bins inside the excited band, split by parity (odd grids only)."""
    if len(lines) < 2 or not np.all(lines % 2 == 1):
        return {}
    band = np.arange(lines.min(), lines.max() + 1)
    free = np.setdiff1d(band, lines)
    free = free[(free > 0) & (free < n_per // 2)]
    return {"odd": free[free % 2 == 1], "even": free[free % 2 == 0]}


#: Half-width, in lines, of the window the relative distortion covariance is averaged over.
DIST_SMOOTH_LINES = 5


def _smoothed_distortion(excess: np.ndarray, G: np.ndarray, half: int = DIST_SMOOTH_LINES) -> np.ndarray:
    """Distortion variance of the BLA ``G`` (nl, ny), smooth over the lines, from ``excess``, the
    realizations' spread of ``G`` less its noise variance at each line.

    With few realizations the per-line spread has ``M - 1`` dof (an exponential variable for
    ``M = 2``). The stochastic distortions of a plant driven through its input are, relative to
    ``|G|^2``, smooth in frequency, so the spread in excess of the noise is fitted by a constant
    relative level over ``2 half + 1`` neighbouring lines (the ratio of sums
    ``c = sum excess / sum |G|^2``: lines where ``G`` is small, anti-resonances, whose relative
    spread is large and erratic, count little), clipped at 0 and scaled back by ``|G|^2``.
    """
    nl, ny = G.shape
    g2 = np.abs(G) ** 2

    def window_sum(x):
        csum = np.concatenate([np.zeros((1, ny)), np.cumsum(x, axis=0)])
        lo = np.clip(np.arange(nl) - half, 0, nl)
        hi = np.clip(np.arange(nl) + half + 1, 0, nl)
        return csum[hi] - csum[lo]

    with np.errstate(invalid="ignore", divide="ignore"):
        level = window_sum(excess) / window_sum(g2)
    return np.maximum(np.where(np.isfinite(level), level, 0.0), 0.0) * g2


def _detection_distortion(real: _Realization, lines: np.ndarray, det_bins: dict, half: int = DIST_SMOOTH_LINES):
    """Stochastic distortion variance of ``G`` (nl, ny) at the excited ``lines`` of one realization,
    from the output at the odd detection lines, and its z-score (ny,) against noise alone.

    An odd nonlinearity driven by an odd multisine puts its contributions at odd bins, excited or
    not, at a level smooth in frequency: the power at the odd detection lines in excess of the
    noise there, averaged over ``2 half + 1`` neighbouring detection lines and taken at the nearest
    excited lines, estimates the distortion's variance at those (Pintelon and Schoukens, the BLA
    from one realization); divided by ``|U|^2`` it is that of ``G``. None when the grid has no
    odd detection lines.
    """
    if "odd" not in real.det_level or real.u2 is None or len(det_bins.get("odd", ())) < 3:
        return None, None
    y2, noise = real.det_level["odd"]  # (nd, ny)
    bins = np.asarray(det_bins["odd"], dtype=float)
    nd, ny = y2.shape
    ratio = y2 / np.maximum(noise, 1e-300)
    d = float(real.dof)
    # |Z|^2 over the noise estimate (d dof) is F(2, 2d) without distortion
    mean_f, sd_f = d / (d - 1.0), math.sqrt(d**3 / ((d - 1) ** 2 * (d - 2))) if d > 2 else math.inf
    z = (ratio.mean(axis=0) - mean_f) / (sd_f / math.sqrt(nd))
    excess = y2 - noise * mean_f
    csum = np.concatenate([np.zeros((1, ny)), np.cumsum(excess, axis=0)])
    lo, hi = np.clip(np.arange(nd) - half, 0, nd), np.clip(np.arange(nd) + half + 1, 0, nd)
    smooth = np.maximum((csum[hi] - csum[lo]) / (hi - lo)[:, None], 0.0)
    at_lines = np.stack([np.interp(lines, bins, smooth[:, j]) for j in range(ny)], axis=1)
    return at_lines / real.u2[:, None], z


def _combine(reals: list[_Realization], include_distortion: bool | None, ny: int, lines=None, det_bins=None):
    """BLA over realizations: G, cov, dof, noise_var, dist_var, coherence, info, cov_noise."""
    M = len(reals)
    Gm = np.stack([r.G for r in reals])
    covm = np.stack([r.cov for r in reals])
    G = Gm.mean(axis=0)
    cov_n = covm.sum(axis=0) / M**2
    noise_var = _diag_real(cov_n)
    dof = int(sum(r.dof for r in reals))
    coherence = np.mean([r.coherence for r in reals], axis=0)
    info: dict = {}
    dist_var = cov_noise = None
    cov = cov_n
    if M >= 2:
        D = Gm - G
        cov_t = _herm_outer(D) / (M * (M - 1))
        total_var = _diag_real(cov_t)
        # the covariance of the stochastic distortions of the BLA estimate: total - noise, smoothed
        # over neighbouring lines relative to G
        dist_var = _smoothed_distortion(total_var - noise_var, G)
        # is there distortion at all?  mean of total/noise over the lines is about
        # d/(d-1) (d = pooled noise dof) without distortion, with std 1/sqrt((M-1) n_lines)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = total_var / noise_var
        ratio = np.where(np.isfinite(ratio), ratio, np.nan)
        mean_ratio = np.nanmean(ratio, axis=0)
        nl = np.sum(np.isfinite(ratio), axis=0)
        expected = dof / max(dof - 1, 0.5)
        z = (mean_ratio - expected) * np.sqrt((M - 1) * np.maximum(nl, 1))
        significant = bool(np.any(z > 4.0))
        include = significant if include_distortion is None else bool(include_distortion)
        if include:
            cov = cov_n + np.einsum("ki,ij->kij", dist_var, np.eye(ny))
            cov_noise = cov_n
        info = {
            "total_to_noise_ratio": [float(v) for v in mean_ratio],
            "distortion_z": [float(v) for v in z],
            "distortion_significant": significant,
            "distortion_in_cov": include,
            "dist_dof": M - 1,
        }
    elif lines is not None and det_bins:
        dist, z = _detection_distortion(reals[0], np.asarray(lines), det_bins)
        if dist is not None:
            significant = bool(np.any(z > 4.0))
            include = significant if include_distortion is None else bool(include_distortion)
            dist_var = dist
            if include:
                # one realization: the distortion is part of the error the fit must weight with, and
                # the residual test judges the model against noise and distortion together
                cov = cov_n + np.einsum("ki,ij->kij", dist_var, np.eye(ny))
            info = {
                "source": "odd detection lines",
                "distortion_z": [float(v) for v in z],
                "distortion_significant": significant,
                "distortion_in_cov": include,
            }
    return G, cov, dof, noise_var, dist_var, coherence, info, cov_noise


def frf_periodic(
    u: np.ndarray,
    y: np.ndarray,
    *,
    fs: float,
    samples_per_period: int,
    lines: Sequence[int] | None = None,
    outputs: Sequence[str] | None = None,
    periods: int | None = None,
    start_samples: Sequence[int] | None = None,
    transient_periods: int | Sequence[int] | None = None,
    reference: np.ndarray | None = None,
    detrend: bool = True,
    include_distortion: bool | None = None,
    sources: Sequence[str] = (),
    meta: dict | None = None,
) -> FRFData:
    """FRF of periodic (multisine) data, one or several realizations.

    Parameters
    ----------
    u : ndarray, shape (N,)
        Input, the motor torque [N m].
    y : ndarray, shape (N,) or (N, ny)
        Outputs (angles [rad], joint torque [N m]).
    fs : float
        Sample rate [Hz].
    samples_per_period : int
        Period of the excitation in samples.
    lines : sequence of int, optional
        Excited DFT bins of one period (frequency ``k fs / samples_per_period``);
        default: the bins where the reference (``r`` or ``u``) stands out.
    outputs : sequence of str, optional
        Names of the columns of ``y``.
    periods : int, optional
        Periods per realization, transient included; default: all whole
        periods from each start (a non-integer remainder is not used).
    start_samples : sequence of int, optional
        First sample of each realization; default ``[0]``.
    transient_periods : int or sequence of int, optional
        Leading periods to drop per realization; default: detected with
        :func:`detect_transient_periods`.
    reference : ndarray, shape (N,), optional
        The injected excitation ``r`` of a closed-loop experiment; then
        ``G = S_YR / S_UR`` (method ``closed-loop``).
    detrend : bool
        Remove each period's drift ramp (its increment over the period,
        ``x[n + N] - x[n]``, which the periodic part does not change) before
        the DFT: a non-periodic drift of the angles otherwise leaks into every
        line.
    include_distortion : bool, optional
        Add the nonlinear-distortion variance to ``cov`` (several realizations
        only). Default: when it is significant (``meta["distortion"]``).
    sources, meta
        Recorded in the result.

    Returns
    -------
    FRFData
        Method ``periodic`` (one realization), ``bla`` (several) or
        ``closed-loop``; ``cov`` is the covariance of the averaged ``G``.
    """
    y, outputs = _as_outputs(y, outputs)
    parts = _periodic_parts(
        u, y, samples_per_period=samples_per_period, lines=lines, periods=periods, start_samples=start_samples,
        transient_periods=transient_periods, reference=reference, detrend=detrend,
    )
    return _periodic_result(parts, fs=fs, outputs=outputs, include_distortion=include_distortion,
                            closed_loop=reference is not None, sources=sources, meta=meta)


@dataclass(frozen=True)
class _PeriodicParts:
    reals: list
    lines: np.ndarray
    det_bins: dict
    n_per: int
    starts: list
    lines_source: str
    transient_source: str


def _periodic_parts(
    u, y, *, samples_per_period, lines, periods, start_samples, transient_periods, reference, detrend,
    check_transient: bool = False, present=None,
) -> _PeriodicParts:
    u = np.asarray(u, dtype=float)
    N = len(u)
    try:
        n_per = int(samples_per_period)
    except (TypeError, ValueError):
        raise InputError(f"samples_per_period: {samples_per_period!r}, expected an integer >= 4") from None
    if n_per < 4 or n_per != samples_per_period:
        raise InputError(f"samples_per_period: {samples_per_period!r}, expected an integer >= 4")
    if y.shape[0] != N or (reference is not None and len(reference) != N):
        raise ValueError("u, y and reference must have the same length")
    cols = [u[:, None]]
    if reference is not None:
        cols.append(np.asarray(reference, dtype=float)[:, None])
    cols.append(y)
    x = np.concatenate(cols, axis=1)
    n_in = 2 if reference is not None else 1

    starts = [0] if start_samples is None else [int(s) for s in start_samples]
    if not starts or any(s < 0 or s >= N for s in starts) or sorted(starts) != starts:
        raise InputError(f"start_samples: {starts!r}, expected increasing sample indices below {N}")
    counts = []
    for i, s in enumerate(starts):
        end = starts[i + 1] if i + 1 < len(starts) else N
        avail = (end - s) // n_per
        P = avail if periods is None else min(int(periods), avail)
        if P < 2:
            raise InputError(
                f"realization {i + 1} (from sample {s}): {avail} whole period(s) of {n_per} samples in the log, "
                "expected at least 2"
            )
        counts.append(P)
    if transient_periods is None or np.ndim(transient_periods) == 0:
        trans = [transient_periods] * len(starts)
    else:
        trans = list(transient_periods)
        if len(trans) != len(starts):
            raise InputError(f"transient_periods: {len(trans)} values for {len(starts)} realizations")
    for t, P in zip(trans, counts):
        if t is not None and not 0 <= int(t) <= P - 2:
            raise InputError(f"transient_periods: {t!r}, expected 0..{P - 2} (of {P} periods, 2 must remain)")

    if lines is None:
        ref_col = 1 if reference is not None else 0
        seg = x[starts[0] : starts[0] + counts[0] * n_per, ref_col].reshape(counts[0], n_per)
        lines = _excited_lines(np.fft.rfft(seg, axis=1)[counts[0] // 2 :])
        lines_source = "detected"
    else:
        lines_source = "given"
    lines = np.asarray(lines, dtype=int)
    if lines.size == 0:
        raise InputError("no excited lines found in the excitation")
    if lines.min() < 1 or lines.max() >= n_per / 2 or np.any(np.diff(lines) <= 0):
        raise InputError(
            f"lines: expected increasing bins between 1 and {(n_per - 1) // 2} (DC and Nyquist excluded), "
            f"got {lines.min()}..{lines.max()}"
        )
    det_bins = _detection_bins(lines, n_per)
    reals = [
        _one_realization(x[s : s + P * n_per], n_per, P, lines, n_in, t, detrend, det_bins, check=check_transient,
                         present=None if present is None else np.asarray(present, bool)[s : s + P * n_per])
        for s, P, t in zip(starts, counts, trans)
    ]
    tsrc = "detected" if all(t is None for t in trans) else "given"
    return _PeriodicParts(reals, lines, det_bins, n_per, starts, lines_source, tsrc)


def _distortion_levels(reals: list, outputs) -> dict:
    """Output levels at the odd and even detection lines relative to the noise there.

    Per line the mean over realizations of ``|Y|^2`` (record DFT, leakage
    removed) over the pooled noise variance there is ``F(2M, 2d)``-distributed without
    distortion (``d`` pooled noise dof); the level is the median of that ratio
    over the lines divided by the median of ``F(2M, 2d)``, in dB: about 0 dB
    without distortion, robust to the 1/f^2 spread of the angle spectra.
    ``*_to_excited_db`` is the mean power at the detection lines relative to
    the mean power at the excited lines.
    """
    from .stats import f_median_even

    M = len(reals)
    d = sum(r.dof for r in reals)
    levels = {}
    for j, out in enumerate(outputs):
        entry = {}
        exc = float(np.mean([r.exc_level[j] for r in reals]))
        for name in ("odd", "even"):
            got = [r.det_level[name] for r in reals if name in r.det_level]
            if not got:
                continue
            sig = np.mean([g[0][:, j] for g in got], axis=0)
            noise = np.mean([g[1][:, j] for g in got], axis=0)
            ok = noise > 0
            if ok.any():
                med = float(np.median(sig[ok] / noise[ok])) / f_median_even(2 * M, 2 * d)
                entry[f"{name}_to_noise_db"] = float(10 * np.log10(med)) if med > 0 else -math.inf
            if exc > 0 and sig.mean() > 0:
                entry[f"{name}_to_excited_db"] = float(10 * np.log10(sig.mean() / exc))
            entry[f"{name}_lines"] = int(len(sig))
        if entry:
            levels[out] = entry
    return levels


def _periodic_result(
    parts: _PeriodicParts, *, fs, outputs, include_distortion, closed_loop, sources=(), meta=None
) -> FRFData:
    reals, lines, det_bins, n_per = parts.reals, parts.lines, parts.det_bins, parts.n_per
    ny = len(outputs)
    G, cov, dof, noise_var, dist_var, coherence, dinfo, cov_noise = _combine(reals, include_distortion, ny, lines, det_bins)
    f = lines * (fs / n_per)
    M = len(reals)
    method = "closed-loop" if closed_loop else ("bla" if M > 1 else "periodic")
    levels = _distortion_levels(reals, outputs)
    info = dict(meta or {})
    info.update(
        {
            "estimator": "periodic",
            "fs": float(fs),
            "samples_per_period": n_per,
            "lines": [int(k) for k in lines],
            "lines_source": parts.lines_source,
            "realizations": M,
            "start_samples": parts.starts,
            "periods_used": [r.periods for r in reals],
            "periods_dropped": [r.dropped for r in reals],
            **({"filled_samples": [r.filled for r in reals], "periods_left_out": [list(r.left_out) for r in reals]}
               if any(r.filled or r.left_out for r in reals) else {}),
            **({"transient_suggested": [max(r.dropped, r.suggested) for r in reals]}
               if any(r.suggested > r.dropped for r in reals) else {}),
            "transient_source": parts.transient_source,
            "transient_scores": [r.scores for r in reals],
            "drift_removed": [[o for o, d in zip(outputs, r.drift[-len(outputs):]) if d] for r in reals],
            "input_snr_db": _stats(np.mean([r.input_snr for r in reals], axis=0)),
            "snr_db": _snr_db(G, noise_var, outputs),
            "excitation_signal": "r" if closed_loop else "tau_m",
        }
    )
    if dinfo:
        info["distortion"] = dinfo
    if levels:
        info["distortion_levels"] = levels
        info["detection_lines"] = {k: int(len(v)) for k, v in det_bins.items()}
    return FRFData(
        f=f, outputs=tuple(outputs), G=G, cov=cov, dof=dof, noise_var=noise_var, dist_var=dist_var,
        coherence=coherence, cov_noise=cov_noise, input="tau_m", method=method, sources=tuple(sources), meta=info,
    )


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
    y, outputs = _as_outputs(y, outputs)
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
    SigV = _herm_outer(V) / (nseg - 1)
    n_eff = nseg / _welch_dof_factor(w, step, nseg)
    cov = SigV * (Sxx / (n_eff * np.abs(Sxu) ** 2))[:, None, None]
    noise_var = _diag_real(cov)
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
            "snr_db": _snr_db(G, noise_var, outputs),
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
    y, outputs = _as_outputs(y, outputs)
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
        noise = _diag_real(C)
    else:
        Gu = Gz[:, ny]
        G = Gz[:, :ny] / Gu[:, None]
        J = np.concatenate([np.broadcast_to(np.eye(ny), (len(centers), ny, ny)), -G[:, :, None]], axis=2)
        cov = J @ covz @ np.conj(np.swapaxes(J, 1, 2)) / (np.abs(Gu) ** 2)[:, None, None]
        sig = np.abs(Gz[:, :ny]) ** 2 * Sxx[:, None]
        noise = _diag_real(C)[:, :ny]
    with np.errstate(invalid="ignore", divide="ignore"):
        coh = sig / (sig + noise)
    noise_var = _diag_real(cov)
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
            "snr_db": _snr_db(G, noise_var, outputs),
            "excitation_signal": "r" if reference is not None else "tau_m",
        }
    )
    return FRFData(
        f=f_all[centers], outputs=outputs, G=G, cov=cov, dof=q, noise_var=noise_var, coherence=coh,
        input="tau_m", method="closed-loop" if reference is not None else "lpm", sources=tuple(sources), meta=info,
    )


# ---------------------------------------------------------------------------- logs


def default_outputs(log) -> tuple:
    """theta_m, theta_l and tau_s, those the log has (in that order)."""
    outs = tuple(o for o in _KNOWN_OUTPUTS if log.has(o))
    if not outs:
        raise InputError(
            f"{log.path.name}: none of the outputs {', '.join(_KNOWN_OUTPUTS)} is in the log; "
            "map a column with --map theta_m=COLUMN[:UNIT]"
        )
    return outs


def _int_list(value, where: str) -> list[int]:
    if isinstance(value, (int, np.integer)) and not isinstance(value, bool):
        return [int(value)]
    if not isinstance(value, (list, tuple)) or not all(
        isinstance(v, (int, np.integer)) and not isinstance(v, bool) for v in value
    ):
        raise InputError(f"{where}: {value!r}, expected an integer or a list of integers")
    return [int(v) for v in value]


@dataclass(frozen=True)
class _Plan:
    method: str  # periodic | closed-loop | h1 | lpm
    n_per: int | None
    lines: list | None
    periods: int | None
    starts: list | None
    transient: object
    reference: bool
    period_source: str
    fs: float
    grid: str | None
    transient_source: str
    check_transient: bool = False  # the sidecar's count: checked against the detector


def _plan(log, method: str, transient_periods, options: dict) -> _Plan:
    if method not in ESTIMATION_METHODS:
        raise InputError(f"method: {method!r}, expected one of {', '.join(ESTIMATION_METHODS)}")
    name = log.path.name
    where = f"{log.meta_path.name if log.meta_path else name} [excitation]"
    exc = log.table("excitation")
    signal = exc.get("signal", "tau_m")
    if signal not in ("tau_m", "r"):
        raise InputError(f"{where} signal: {signal!r}, expected 'tau_m' (open loop) or 'r' (closed loop)")
    # the injected excitation r, when logged, is the reference (docs/file-formats.md) unless the sidecar says tau_m
    closed = method == "closed-loop" or (method == "auto" and (signal == "r" or ("signal" not in exc and log.has("r"))))
    if closed and not log.has("r"):
        raise InputError(
            f"{name}: closed-loop estimation needs the injected excitation 'r', which is not in the log; "
            "map it with --map r=COLUMN[:UNIT]"
        )
    fs = float(log.fs)
    n_per = options.pop("samples_per_period", None)
    lines = options.pop("lines", None)
    periods = options.pop("periods", None)
    starts = options.pop("start_samples", None)
    period_source = "given" if n_per is not None else None
    transient_source = "given" if transient_periods is not None else "detected"
    if n_per is None and "samples_per_period" in exc:
        n_per = exc["samples_per_period"]
        if isinstance(n_per, bool) or not isinstance(n_per, int) or n_per < 4:
            raise InputError(f"{where} samples_per_period: {n_per!r}, expected an integer >= 4")
        period_source = "sidecar"
        if "fs" in exc:
            fx = exc["fs"]
            if isinstance(fx, bool) or not isinstance(fx, (int, float)) or not fx > 0:
                raise InputError(f"{where} fs: {fx!r}, expected a positive number [Hz]")
            if abs(fx / fs - 1.0) > 0.01:
                raise InputError(
                    f"{where} fs: {fx!r} Hz, but the log's time column gives {fs:.6g} Hz; expected the same"
                )
            fs = float(fx)
        if lines is None and "lines" in exc:
            lines = _int_list(exc["lines"], f"{where} lines")
        if periods is None and "periods" in exc:
            periods = _int_list(exc["periods"], f"{where} periods")[0]
        if starts is None and "start_samples" in exc:
            starts = _int_list(exc["start_samples"], f"{where} start_samples")
        elif starts is None and "realizations" in exc and periods is not None:
            # realizations back to back without a start list
            m = _int_list(exc["realizations"], f"{where} realizations")[0]
            starts = [i * periods * n_per for i in range(max(m, 1))]
        if transient_periods is None and "transient_periods" in exc:
            transient_source = "sidecar"
            transient_periods = _int_list(exc["transient_periods"], f"{where} transient_periods")
            if len(transient_periods) == 1:
                transient_periods = transient_periods[0]
    if n_per is None and method in ("auto", "periodic", "closed-loop"):
        from .excitation import detect_period

        x = log.signal("r" if closed else "tau_m")
        n_det, lines_det = detect_period(x, log.dt)
        if n_det is not None:
            n_per, period_source = int(n_det), "detected"
            if lines is None and len(lines_det):
                lines = [int(k) for k in lines_det]
    if method == "periodic" and n_per is None:
        raise InputError(
            f"{name}: no excitation period: the sidecar has no [excitation] samples_per_period and none was "
            "detected in tau_m; use --method h1 or lpm for non-periodic logs"
        )
    if method == "auto":
        method = "closed-loop" if closed else ("periodic" if n_per is not None else "lpm")
    return _Plan(
        method=method, n_per=n_per, lines=lines, periods=periods, starts=starts, transient=transient_periods,
        reference=closed, period_source=period_source or "none", fs=fs, grid=exc.get("grid"),
        transient_source=transient_source, check_transient=transient_source == "sidecar",
    )


def _log_meta(log, plan: _Plan, options: dict) -> dict:
    R = options.pop("gear_ratio", None)
    if R is None:
        R = log.gear_ratio
    meta = {"period_source": plan.period_source, "tau_m": log.tau_m_kind}
    if R is not None:
        meta["R"] = float(R)
    if getattr(log, "per_amp", False):
        meta["torque_unit"] = "A"  # a current without a torque constant: the FRFs and the fit's parameters per A
    if plan.grid is not None:
        meta["grid"] = str(plan.grid)
    return meta


def _arrays(log, outputs):
    outputs = default_outputs(log) if outputs is None else tuple(outputs)
    for o in outputs:
        if o not in _KNOWN_OUTPUTS:
            raise InputError(f"outputs: {o!r}, expected some of {', '.join(_KNOWN_OUTPUTS)}")
    if len(set(outputs)) != len(outputs) or not outputs:
        raise InputError(f"outputs: {outputs!r}, expected distinct names")
    u = log.signal("tau_m")
    y = np.column_stack([log.signal(o) for o in outputs])
    return u, y, outputs


def frf_from_log(log, outputs=None, transient_periods=None, method: str = "auto", **options) -> FRFData:
    """FRFs from the motor torque ``tau_m`` to the outputs of one log.

    Parameters
    ----------
    log : sysid.logs.Log
        A log read with :func:`sysid.logs.read_log`.
    outputs : sequence of str, optional
        Default: ``theta_m``, ``theta_l`` and ``tau_s``, those logged.
    transient_periods : int or list of int, optional
        Leading periods to drop per realization; default the sidecar's
        ``[excitation] transient_periods``, else detected. A sidecar's count is
        checked: where the detector (:func:`detect_transient_periods`) sees the
        response still settling after it (a joint with friction can take several
        periods to reach its drift velocity), ``meta["transient_suggested"]``
        has its counts; they are not applied, since on a quiet bench the
        detector also flags remnants far below what matters, and every period
        dropped costs the noise estimate dof.
    method : str
        ``auto`` (periodic/BLA when the log is periodic, by the sidecar's
        ``[excitation]`` or detected; closed-loop when its excitation signal is
        ``r``; else LPM), ``periodic``, ``h1``, ``lpm`` or ``closed-loop``.
    **options
        ``samples_per_period``, ``lines``, ``periods``, ``start_samples``,
        ``detrend``, ``include_distortion`` (periodic); ``nperseg``,
        ``noverlap``, ``window`` (h1); ``degree``, ``half_width``, ``step``
        (lpm); ``f_range`` (h1, lpm); ``gear_ratio`` (recorded as ``meta["R"]``,
        default the sidecar's); ``band`` ``(fmin, fmax)`` [Hz] and ``exclude`` (a list of such
        pairs): the lines kept (:func:`select_lines`), any estimator.

    Returns
    -------
    FRFData
        ``meta`` holds ``R`` (when known), ``fs``, periods used and dropped,
        realizations, SNR and distortion levels.
    """
    options = dict(options)
    band, exclude = options.pop("band", None), options.pop("exclude", ())
    parts, plan, outputs, meta = _log_parts(log, outputs, transient_periods, method, options)
    if isinstance(parts, FRFData):
        return select_lines(parts, band, exclude)
    opts = meta.pop("_options")
    return select_lines(_periodic_result(parts, fs=plan.fs, outputs=outputs, closed_loop=plan.method == "closed-loop",
                                         sources=(log.path.name,), meta=meta, **opts), band, exclude)


def _log_parts(log, outputs, transient_periods, method, options):
    plan = _plan(log, method, transient_periods, options)
    meta = _log_meta(log, plan, options)
    u, y, outputs = _arrays(log, outputs)
    r = log.signal("r") if plan.reference else None
    src = (log.path.name,)
    periodic_keys = ("detrend", "include_distortion")
    try:
        if plan.method in ("periodic", "closed-loop") and plan.n_per is not None:
            include = options.pop("include_distortion", None)
            detrend = options.pop("detrend", True)
            _no_more(options, log)
            parts = _periodic_parts(
                u, y, samples_per_period=plan.n_per, lines=plan.lines, periods=plan.periods,
                start_samples=plan.starts, transient_periods=plan.transient, reference=r, detrend=detrend,
                check_transient=plan.check_transient, present=log.present if log.dropped else None,
            )
            parts = replace(parts, transient_source=plan.transient_source)
            meta["_options"] = {"include_distortion": include}
            return parts, plan, outputs, meta
        for k in periodic_keys:
            options.pop(k, None)
        if plan.method == "h1":
            keys = ("nperseg", "noverlap", "window", "f_range")
            kw = {k: options.pop(k) for k in keys if k in options}
            _no_more(options, log)
            return frf_h1(u, y, fs=plan.fs, outputs=outputs, sources=src, meta=meta,
                          present=log.present if log.dropped else None, **kw), plan, outputs, meta
        if log.dropped:
            # the LPM takes one DFT of the record: the longest stretch without a dropped sample when it
            # holds at least half the log, else the whole record with the dropped samples filled
            a, b = max(log.gap_free_segments(), key=lambda ab: ab[1] - ab[0])
            if 2 * (b - a) >= len(u):
                u, y, r = u[a:b], y[a:b], (r[a:b] if r is not None else None)
                meta["gap_free_segment"] = [a, b]
            else:
                meta["filled_samples"] = int(log.dropped)
        keys = ("degree", "half_width", "step", "f_range")
        kw = {k: options.pop(k) for k in keys if k in options}
        _no_more(options, log)
        return frf_lpm(u, y, fs=plan.fs, reference=r, outputs=outputs, sources=src, meta=meta, **kw), plan, outputs, meta
    except InputError as exc:
        raise InputError(f"{log.path.name}: {exc}") from None


def _no_more(options: dict, log) -> None:
    if options:
        raise InputError(f"option {next(iter(options))!r} does not apply to this estimator")


def frf_from_logs(logs, outputs=None, transient_periods=None, method: str = "auto", **options) -> FRFData:
    """One FRF from several logs of the same experiment design.

    Periodic logs: every realization of every log enters one best linear
    approximation (noise variance from the periods, total variance from the
    realizations). They must share the period and the excited lines.
    Non-periodic logs: the estimates on a common frequency grid are averaged
    (``cov`` summed and divided by ``M**2``, ``dof`` summed).

    Parameters are those of :func:`frf_from_log`; ``transient_periods`` may
    also give one value (or list) per log.
    """
    logs = list(logs)
    if not logs:
        raise InputError("no log given")
    if len(logs) == 1:
        return frf_from_log(logs[0], outputs, transient_periods, method, **options)
    options = dict(options)
    band, exclude = options.pop("band", None), options.pop("exclude", ())
    return select_lines(_frf_of_logs(logs, outputs, transient_periods, method, options), band, exclude)


def _frf_of_logs(logs, outputs, transient_periods, method, options) -> FRFData:
    # transient periods per log (a sequence of per-log values) or one value for all
    per_log_transient = (list(transient_periods) if isinstance(transient_periods, (list, tuple))
                         and len(transient_periods) == len(logs) and all(np.ndim(t) == 1 for t in transient_periods)
                         else [transient_periods] * len(logs))
    kinds = {bool(getattr(lg, "per_amp", False)) for lg in logs}
    if len(kinds) > 1:
        odd = next(lg for lg in logs if getattr(lg, "per_amp", False) != getattr(logs[0], "per_amp", False))
        raise InputError(f"{odd.path.name}: its torque is {'a current in A without' if odd.per_amp else 'in N m, with'} "
                         f"a torque constant, unlike {logs[0].path.name}; give --torque-constant for all of them")
    results = [_log_parts(lg, outputs, t, method, dict(options)) for lg, t in zip(logs, per_log_transient)]
    first_parts, first_plan, outs, meta0 = results[0]
    sources = tuple(lg.path.name for lg in logs)
    for (parts, plan, o, _m), lg in zip(results[1:], logs[1:]):
        if o != outs:
            raise InputError(f"{lg.path.name}: outputs {o} differ from {outs} of {logs[0].path.name}")
        if _m.get("tau_m") != meta0.get("tau_m"):
            raise InputError(f"{lg.path.name}: [experiment] tau_m = {_m.get('tau_m')!r} differs from "
                             f"{meta0.get('tau_m')!r} of {logs[0].path.name}; expected one kind of input")
        if isinstance(parts, FRFData) != isinstance(first_parts, FRFData) or plan.method != first_plan.method:
            raise InputError(f"{lg.path.name}: estimator {plan.method} differs from {first_plan.method} of "
                             f"{logs[0].path.name}; pass --method to choose one")
    if not isinstance(first_parts, FRFData):
        f0 = first_parts.lines * (first_plan.fs / first_parts.n_per)
        reals = []
        per_log = []
        for (parts, plan, _o, _m), lg in zip(results, logs):
            f = parts.lines * (plan.fs / parts.n_per)
            if f.shape != f0.shape or not np.allclose(f, f0, rtol=1e-9, atol=0):
                raise InputError(
                    f"{lg.path.name}: excited lines differ from those of {logs[0].path.name}; "
                    "only logs with the same multisine grid can be combined"
                )
            reals.extend(parts.reals)
            per_log.append({"file": lg.path.name, "realizations": len(parts.reals),
                            "periods_used": [r.periods for r in parts.reals],
                            "periods_dropped": [r.dropped for r in parts.reals]})
        merged = _PeriodicParts(
            reals, first_parts.lines, first_parts.det_bins, first_parts.n_per,
            [s for (p, *_r) in results for s in p.starts], first_parts.lines_source, first_parts.transient_source,
        )
        opts = meta0.pop("_options")
        meta0["logs"] = per_log
        return _periodic_result(merged, fs=first_plan.fs, outputs=outs, closed_loop=first_plan.method == "closed-loop",
                                sources=sources, meta=meta0, **opts)
    frfs = [r[0] for r in results]
    f0 = frfs[0].f
    for fr, lg in zip(frfs[1:], logs[1:]):
        if fr.f.shape != f0.shape or not np.allclose(fr.f, f0, rtol=1e-9, atol=0):
            raise InputError(f"{lg.path.name}: frequency grid differs from that of {logs[0].path.name} "
                             "(same length and sample rate needed to combine non-periodic logs)")
    M = len(frfs)
    G = np.mean([fr.G for fr in frfs], axis=0)
    cov = np.sum([fr.cov for fr in frfs], axis=0) / M**2
    coh = np.mean([fr.coherence for fr in frfs], axis=0) if all(fr.coherence is not None for fr in frfs) else None
    meta = dict(frfs[0].meta)
    meta["records"] = M
    noise_var = _diag_real(cov)
    meta["snr_db"] = _snr_db(G, noise_var, outs)
    return FRFData(
        f=f0, outputs=outs, G=G, cov=cov, dof=int(sum(fr.dof for fr in frfs)), noise_var=noise_var,
        coherence=coh, input="tau_m", method=frfs[0].method, sources=sources, meta=meta,
    )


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
        meta["snr_db"] = _snr_db(cut(frf.G), noise_var, tuple(frf.outputs))
    return replace(frf, f=cut(frf.f), G=cut(frf.G), cov=cut(frf.cov), noise_var=noise_var, dist_var=cut(frf.dist_var),
                   coherence=cut(frf.coherence), cov_noise=cut(frf.cov_noise), meta=meta)


def steady_records(meta: dict, n_logs: int) -> list | None:
    """Per realization of a periodic FRF (``meta`` its :attr:`FRFData.meta`) of ``n_logs`` logs:
    ``(log index, first sample of its steady periods, steady periods, rows used)``; the rows leave
    out the periods the estimator left out for their gaps. None when it is not a periodic estimate
    of these logs."""
    m = meta if isinstance(meta, dict) else {}
    if m.get("estimator") != "periodic" or "start_samples" not in m:
        return None
    counts = [e["realizations"] for e in m["logs"]] if "logs" in m else [len(m["start_samples"])]
    if len(counts) != n_logs or sum(counts) != len(m["start_samples"]):
        return None
    n_per = int(m["samples_per_period"])
    left = m.get("periods_left_out", [[] for _ in m["start_samples"]])
    out = []
    owner = [k for k, c in enumerate(counts) for _ in range(c)]
    for j, k in enumerate(owner):
        first = int(m["periods_dropped"][j])
        a = int(m["start_samples"][j]) + first * n_per
        steady = int(m["periods_used"][j]) + len(left[j])
        kept = [p for p in range(first, first + steady) if p not in left[j]]
        rows = np.concatenate([np.arange(n_per) + int(m["start_samples"][j]) + p * n_per for p in kept])
        out.append((k, a, steady, rows))
    return out


def fill_dropped_periodic(logs, frf: FRFData) -> list:
    """The logs with their dropped samples filled as the periodic ``frf`` filled them.

    Each realization's steady periods get :func:`_fill_from_periods` (the same phase of the other
    periods), so an analysis of the time signals (the fit's friction and cogging signals) sees the
    data the FRF saw. Logs without dropped samples, or a non-periodic ``frf``, come back unchanged.
    """
    logs = list(logs)
    recs = steady_records(frf.meta, len(logs))
    if recs is None or not any(lg.dropped for lg in logs):
        return logs
    n_per = int(frf.meta["samples_per_period"])
    values = {k: logs[k].data.to_numpy(dtype=float, copy=True) for k in {r[0] for r in recs} if logs[k].dropped}
    for k, a, steady, _rows in recs:
        if k not in values:
            continue
        b = a + steady * n_per
        have = logs[k].present[a:b].reshape(steady, n_per)
        if have.all():
            continue
        seg = values[k][a:b].reshape(steady, n_per, -1)
        filled, keep, _n = _fill_from_periods(seg, have)
        seg[keep] = filled
        values[k][a:b] = seg.reshape(steady * n_per, -1)
    out = []
    for k, lg in enumerate(logs):
        if k in values:
            data = pd.DataFrame(values[k], columns=lg.data.columns)
            data["t"] = lg.data["t"].to_numpy()
            lg = replace(lg, data=data)
        out.append(lg)
    return out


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
        out["distortion_to_noise_db"] = {
            o: (float(10 * np.log10(np.nanmean(ratio[:, j]))) if np.nanmean(ratio[:, j]) > 0 else None)
            for j, o in enumerate(frf.outputs)
        }
        out["distortion_in_cov"] = bool(m.get("distortion", {}).get("distortion_in_cov", False))
    return out
