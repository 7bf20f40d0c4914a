"""The periodic (multisine) FRF estimator: realizations, transient periods, distortion.

Per realization of whole periods: transient periods detected and dropped, dropped samples filled
from the other periods, drift removed, leakage and noise from the free bins (robust periodic LPM);
the realizations combined into a best linear approximation, with the stochastic distortion from
their spread or from the odd detection lines. How the estimators work: docs/identification.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from .errors import InputError
from .excitation import far_above
from .frf_data import FRFData, as_outputs, diag_real, herm_outer, line_snr_db, range_stats
from .leakage import choose_differences, differenced_extent, local_leakage, without_drift
from .longfft import periods_rfft, rfft_many

__all__ = [
    "frf_periodic",
    "detect_transient_periods",
]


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
    differences: tuple = ()  # (ns,) difference order of each signal [u, (r), y...] before the leakage step
    differenced_upto: int | None = None  # the highest line (of ``lines``) the differences are applied at (None: all)


#: A steady period with more of its samples dropped than this fraction is left out of the record.
MAX_FILLED_FRACTION = 0.05


def fill_from_periods(seg: np.ndarray, have: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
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
    differences=None,
) -> _Realization:
    """x: (P * n_per, ns) with columns [u, (r), y...]; n_in = 1 (u) or 2 (u, r). ``transient``
    periods are dropped (None: detected); with ``check``, the detector's count is recorded too.
    ``present`` (P * n_per,) marks the samples logged (None: all); the others are filled from the
    same phase of the other steady periods, or their period is left out. ``differences`` (ns,)
    the difference order of each signal before the leakage step (None: chosen per signal,
    :func:`sysid.leakage.choose_differences`)."""
    ns = x.shape[1]
    seg = x[: P * n_per].reshape(P, n_per, ns)
    suggested = 0
    if transient is None or check:
        # per-period spectra at the lines, a signal at a time (the spectra of every bin of one signal
        # at once, not of all: the same transforms)
        Z = np.stack([rfft_many(seg[:, :, j], axis=1)[:, lines] for j in range(ns)], axis=-1)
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
        steady, keep, filled = fill_from_periods(steady, present[: P * n_per].reshape(P, n_per)[dropped:])
        left_out = tuple(int(k) + dropped for k in np.flatnonzero(~keep))
        Pu = steady.shape[0]
        frac = filled / (Pu * n_per)
    used = steady.reshape(Pu * n_per, ns)
    # x is periodic_parts' own copy of the signals (or filled, a new array), each realization's rows its own
    used, drift = without_drift(used, Pu, n_per, inplace=True) if detrend else (used, np.zeros(ns, bool))
    # DFT of the whole steady-state record: the excited lines sit at bins Pu*k; the bins between
    # them hold only noise and leakage (drift, transient remainder), which is smooth in frequency:
    # a local polynomial over the neighbouring free bins estimates the leakage at the line (removed)
    # and the noise (co)variance of every signal there (Pintelon and Schoukens, robust periodic LPM)
    Xf = periods_rfft(used, n_per)  # indexed at the bins of the local polynomials only
    # the detrended copy of the record: its spectrum is all that is needed from here (x is this
    # realization's own block, freed here when the caller holds no reference to it)
    del used, steady, seg, x
    det_list = [(name, np.asarray(bins, dtype=int)) for name, bins in det_bins.items() if len(bins)]
    centers = np.concatenate([lines] + [bins for _, bins in det_list]) * Pu
    # each signal differenced as often as makes its noise and leakage flat over the free bins of
    # the lowest lines (twice for the angles of a free joint, none for a torque)
    n_rec = Pu * n_per
    # (given orders: at every line); chosen ones at the lowest lines, and higher up only as far as
    # they make the joint noise covariance smaller (sysid.leakage.differenced_extent)
    if differences is None:
        diffs = choose_differences(Xf, lines * Pu, Pu, degree, n_rec)
        upto = differenced_extent(Xf, lines * Pu, Pu, degree, diffs, n_rec)
    else:
        diffs, upto = np.asarray(differences, dtype=int), None
    Zc, Sig, q0, dof = local_leakage(Xf, centers, Pu, degree, diffs, n_rec, upto=upto)
    nl = len(lines)
    if frac:
        # a filled sample carries no noise of its own: the free bins hold the noise of the logged
        # samples only, and fewer independent noise samples stand behind the covariance
        Sig = Sig / (1.0 - frac)
        dof = max(int(round(dof * (1.0 - frac))), 1)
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
        differences=tuple(int(d) for d in diffs), differenced_upto=None if upto is None else int(upto) // Pu,
    )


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
    noise_var = diag_real(cov_n)
    dof = int(sum(r.dof for r in reals))
    coherence = np.mean([r.coherence for r in reals], axis=0)
    info: dict = {}
    dist_var = cov_noise = None
    cov = cov_n
    if M >= 2:
        D = Gm - G
        cov_t = herm_outer(D) / (M * (M - 1))
        total_var = diag_real(cov_t)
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
    differences: Sequence[int] | None = None,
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
    differences : sequence of int, optional
        Difference order of each output (0-3) before the leakage step, the input's 0; default:
        chosen per signal and realization (:func:`sysid.leakage.choose_differences`; twice for
        the angles of a free joint), recorded in ``meta["differences"]``, and applied from the
        lowest lines up as far as they make the joint noise covariance smaller
        (:func:`sysid.leakage.differenced_extent`, ``meta["differenced_up_to_hz"]``); given
        orders apply at every line.

    Returns
    -------
    FRFData
        Method ``periodic`` (one realization), ``bla`` (several) or
        ``closed-loop``; ``cov`` is the covariance of the averaged ``G``.
    """
    y, outputs = as_outputs(y, outputs)
    parts = periodic_parts(
        u, y, samples_per_period=samples_per_period, lines=lines, periods=periods, start_samples=start_samples,
        transient_periods=transient_periods, reference=reference, detrend=detrend, differences=differences,
    )
    return periodic_result(parts, fs=fs, outputs=outputs, include_distortion=include_distortion,
                            closed_loop=reference is not None, sources=sources, meta=meta)


@dataclass(frozen=True)
class PeriodicParts:
    reals: list
    lines: np.ndarray
    det_bins: dict
    n_per: int
    starts: list
    lines_source: str
    transient_source: str


def periodic_parts(
    u, y, *, samples_per_period, lines, periods, start_samples, transient_periods, reference, detrend,
    check_transient: bool = False, present=None, differences=None,
) -> PeriodicParts:
    u = np.asarray(u, dtype=float)
    N = len(u)
    try:
        n_per = int(samples_per_period)
    except (TypeError, ValueError):
        raise InputError(f"samples_per_period: {samples_per_period!r}, expected an integer >= 4") from None
    if n_per < 4 or n_per != samples_per_period:
        raise InputError(f"samples_per_period: {samples_per_period!r}, expected an integer >= 4")
    # y: (N, ny), or its columns (a list of (N,) arrays: no stacked copy of the record is needed)
    ycols = [np.asarray(c, dtype=float) for c in y] if isinstance(y, (list, tuple)) else [y[:, j] for j in range(y.shape[1])]
    if any(len(c) != N for c in ycols) or (reference is not None and len(reference) != N):
        raise ValueError("u, y and reference must have the same length")
    # the signals [u, (r), y...] as columns; each realization gets its own copy of its rows
    # (_realization_block), made when it is estimated and freed after its record DFT
    cols = [u]
    if reference is not None:
        cols.append(np.asarray(reference, dtype=float))
    cols.extend(ycols)
    n_in = 2 if reference is not None else 1
    if differences is not None:
        differences = [int(d) for d in differences]
        if len(differences) != len(ycols) or any(d < 0 or d > 3 for d in differences):
            raise InputError(f"differences: {differences!r}, expected one integer 0-3 per output ({len(ycols)})")
        differences = [0] * n_in + differences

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
        seg = cols[ref_col][starts[0] : starts[0] + counts[0] * n_per].reshape(counts[0], n_per)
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
        _one_realization(_realization_block(cols, s, P * n_per), n_per, P, lines, n_in, t, detrend, det_bins,
                         check=check_transient,
                         present=None if present is None else np.asarray(present, bool)[s : s + P * n_per],
                         differences=differences)
        for s, P, t in zip(starts, counts, trans)
    ]
    tsrc = "detected" if all(t is None for t in trans) else "given"
    return PeriodicParts(reals, lines, det_bins, n_per, starts, lines_source, tsrc)


def _realization_block(cols: list, start: int, n: int) -> np.ndarray:
    """Rows ``start:start + n`` of the signals ``cols`` as one (n, ns) array of its own (C order, as
    the drift estimate's sums over rows expect)."""
    out = np.empty((n, len(cols)))
    for j, c in enumerate(cols):
        out[:, j] = c[start : start + n]
    return out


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


def periodic_result(
    parts: PeriodicParts, *, fs, outputs, include_distortion, closed_loop, sources=(), meta=None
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
            "differences": [dict(zip(["tau_m", "r"][: len(r.differences) - len(outputs)] + list(outputs), r.differences))
                            for r in reals],
            # the highest line [Hz] each realization's differences are applied at (None: every line)
            "differenced_up_to_hz": [None if r.differenced_upto is None else float(r.differenced_upto * fs / n_per)
                                     for r in reals],
            "input_snr_db": range_stats(np.mean([r.input_snr for r in reals], axis=0)),
            "snr_db": line_snr_db(G, noise_var, outputs),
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
