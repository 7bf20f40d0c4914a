"""Loading and unloading branches of a torsion signal, from its turning points.

A zig-zag detector with a noise-scaled threshold finds the turning points of the torsion
(or of any slowly swept signal); samples between two turning points belong to the branch
of that direction, those just after a reversal are the change-over and belong to neither.

Units: torsion [rad], time [s], rates [rad/s].
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["TRANSITION_FRACTION", "Branches", "detect_branches", "settled_labels"]

#: Fraction of the torsion span after a turning point treated as branch transition.
TRANSITION_FRACTION = 0.03


@dataclass(frozen=True)
class Branches:
    """Branch labels of a torsion signal.

    Attributes
    ----------
    label : ndarray of int8
        +1 loading (torsion increasing), -1 unloading, 0 transition / unused.
    rate : ndarray
        Smoothed ``d(dtheta)/dt`` [rad/s].
    turns : ndarray of int
        Sample indices of the turning points.
    threshold : float
        Reversal threshold used [rad].
    rate_noise_var : float
        Variance of the noise of ``rate`` [rad^2/s^2]: robust variance of the
        rate minus a four times smoother rate, on labelled samples.
    span : tuple of float or None
        The 0.1 and 99.9 percentiles of the torsion the labels were found on [rad].
    """

    label: np.ndarray
    rate: np.ndarray
    turns: np.ndarray
    threshold: float
    rate_noise_var: float = 0.0
    span: tuple | None = None


def _robust_sigma(x: np.ndarray) -> float:
    d2 = np.diff(x, 2)
    if len(d2) == 0:
        return 0.0
    return 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / math.sqrt(6.0)


def _quantum(x: np.ndarray) -> float:
    """Quantization step of a slowly moving quantized signal (0 when most samples change).

    The 90th percentile of the non-zero steps when at least half of the steps are zero:
    then nearly every non-zero step is one count of the coarser encoder or less.
    """
    d = np.diff(x)
    np.abs(d, out=d)
    nz = d[d > 0]
    if len(nz) == 0 or len(nz) > 0.5 * len(d):
        return 0.0
    del d
    return float(np.percentile(nz, 90, overwrite_input=True))  # nz is a copy of its own


def _zigzag(x: list, delta: float) -> list:
    """Indices of turning points: extremes followed by a reversal of at least ``delta``."""
    n = len(x)
    turns = [0]
    hi = lo = x[0]
    hi_i = lo_i = 0
    direction = 0
    ext = x[0]
    ext_i = 0
    for i in range(1, n):
        v = x[i]
        if direction == 0:
            if v > hi:
                hi, hi_i = v, i
            elif v < lo:
                lo, lo_i = v, i
            if hi - lo >= delta:
                if hi_i > lo_i:
                    direction, ext, ext_i = 1, hi, hi_i
                    if lo_i > 0:
                        turns.append(lo_i)
                else:
                    direction, ext, ext_i = -1, lo, lo_i
                    if hi_i > 0:
                        turns.append(hi_i)
        elif direction > 0:
            if v > ext:
                ext, ext_i = v, i
            elif ext - v >= delta:
                turns.append(ext_i)
                direction, ext, ext_i = -1, v, i
        else:
            if v < ext:
                ext, ext_i = v, i
            elif v - ext >= delta:
                turns.append(ext_i)
                direction, ext, ext_i = 1, v, i
    if turns[-1] != n - 1:
        turns.append(n - 1)
    return turns


def _smoothed_rate(x: np.ndarray, h: int, dt: float) -> np.ndarray:
    """Difference of the means of the next and the previous ``h`` samples over ``h dt``."""
    return _RateWindows(x, h).rate(h, dt)


class _RateWindows:
    """:func:`_smoothed_rate` for several windows ``h`` from one running sum.

    The record ``x - x[0]`` is padded with ``H`` zeros in front and ``H`` copies of its last value
    behind, and summed once; the rate over any ``h <= H`` is then three shifted slices of that sum.
    The padding only adds zeros before and repeats the same values after, so the sums at the
    indices a window ``h`` reads are those of its own padded record, bit for bit.
    """

    def __init__(self, x: np.ndarray, H: int):
        n = len(x)
        self.x, self.n, self.H = x, n, int(max(1, min(H, n // 4)))
        H = self.H
        cs = np.empty(n + 2 * H + 1)
        cs[: H + 1] = 0.0
        np.subtract(x, x[0], out=cs[H + 1 : n + H + 1])
        cs[n + H + 1 :] = x[-1] - x[0]
        np.cumsum(cs, out=cs)  # cs[j] = sum of the first j padded samples
        self.cs = cs

    def rate(self, h: int, dt: float, out: np.ndarray | None = None) -> np.ndarray:
        n = self.n
        h = int(max(1, min(h, n // 4)))
        if h > self.H:  # pragma: no cover - callers size H for their largest window
            return _RateWindows(self.x, h).rate(h, dt, out)
        o = self.H - h  # the padded record of window h starts o samples into this one
        cs = self.cs[o:]
        # (mean of the next h samples - mean of the previous h samples, this one included) / (h dt)
        out = np.empty(n) if out is None else out
        np.multiply(cs[h + 1 : n + h + 1], 2.0, out=out)
        np.subtract(cs[2 * h + 1 : n + 2 * h + 1], out, out=out)
        out += cs[1 : n + 1]
        out /= h * h * dt
        return out


def detect_branches(dtheta, dt: float, transition: float = TRANSITION_FRACTION) -> Branches:
    """Loading / unloading labels from the turning points of ``dtheta`` [rad].

    Parameters
    ----------
    dtheta : array
        Torsion [rad], one value per sample.
    dt : float
        Sample period [s].
    transition : float
        Samples within this fraction of the torsion span of the last turning
        point are the change-over between branches and get label 0.
    """
    x = np.asarray(dtheta, float)
    n = len(x)
    lo, hi = np.percentile(x, [0.1, 99.9])
    span = float(hi - lo)
    if not span > 0:
        raise InputError("the torsion dtheta does not change; a stiffness curve needs a torsion sweep")
    m = max(1, n // 20000)
    nd = n // m
    xd = x[: nd * m].reshape(nd, m).mean(axis=1)
    delta = max(6.0 * _robust_sigma(xd), 0.01 * span, 2.5 * _quantum(x))
    turns_d = _zigzag(xd.tolist(), delta)
    turns = np.minimum(np.asarray(turns_d) * m + m // 2, n - 1)
    turns[0] = 0
    turns[-1] = n - 1
    xt = xd[np.asarray(turns_d)]
    label = _segment_labels(x, turns, xt, transition * span)
    seglen = np.median(np.diff(turns)) if len(turns) > 1 else n
    rate, noise = _rate_and_noise(x, dt, int(max(2, seglen // 50)), int(max(2, seglen // 8)), label != 0)
    return Branches(label=label, rate=rate, turns=turns, threshold=float(delta), rate_noise_var=noise, span=(lo, hi))


def _segment_labels(x: np.ndarray, turns: np.ndarray, xt: np.ndarray, near: float) -> np.ndarray:
    """The direction (+1, -1) of each sample's segment between turning points, 0 within ``near``
    of the segment's start level ``xt[j]`` (but in the first segment: the log's first sample is
    not a reversal). Segment ``j`` holds the samples ``turns[j] <= k < turns[j + 1]``, the last
    one the last sample too. A block of :data:`_BLOCK` samples at a time: no segment index or
    distance array of the record's size."""
    n = len(x)
    direction = np.sign(np.diff(xt)).astype(np.int8)
    starts = xt[:-1]
    ends = np.append(turns[1:-1], n)  # segment j ends before ends[j]
    last = len(turns) - 2
    label = np.empty(n, dtype=np.int8)
    for lo in range(0, n, _BLOCK):
        hi = min(lo + _BLOCK, n)
        j0, j1 = (min(int(j), last) for j in np.searchsorted(turns, [lo, hi - 1], side="right") - 1)
        counts = np.minimum(ends[j0 : j1 + 1], hi) - np.maximum(turns[j0 : j1 + 1], lo)
        seg = np.repeat(np.arange(j0, j1 + 1), np.maximum(counts, 0))
        lb = direction[seg]
        dist = np.abs(x[lo:hi] - starts[seg])
        close = dist < near
        close &= seg > 0
        lb[close] = 0
        label[lo:hi] = lb
    return label


def _rate_and_noise(x: np.ndarray, dt: float, h0: int, hmax: int, use: np.ndarray) -> tuple[np.ndarray, float]:
    """Smoothed rate with the shortest window (from ``h0``, doubling up to ``hmax``) whose
    noise variance (robust variance of the rate minus the rate over twice the window)
    is below 5 % of the rate's variance; returns the rate and that noise variance."""
    h = max(1, h0)
    top = 2 * h
    while top <= hmax:  # the largest window the doubling can reach
        top *= 2
    windows = _RateWindows(x, top)
    rate = windows.rate(h, dt)
    r2 = np.empty_like(rate)
    if not use.any():
        return rate, 0.0
    while True:
        windows.rate(2 * h, dt, out=r2)
        # the used samples' values gathered a block at a time into r2 itself (no work array of the
        # record's size; the rate over 2 h is computed again below if the doubling goes on)
        d = _gathered_difference(rate, r2, use, r2)
        # the median absolute deviation, in place on the gathered copy (a median does not depend on
        # the order the partition leaves)
        d -= np.median(d, overwrite_input=True)
        np.abs(d, out=d)
        noise = (1.4826 * float(np.median(d, overwrite_input=True))) ** 2
        del d
        spread = _variance_in_place(_gathered_difference(rate, None, use, r2))  # np.var(rate[use])
        if noise <= 0.05 * spread or 2 * h > hmax:
            return rate, noise
        h = 2 * h
        windows.rate(h, dt, out=rate)


#: Samples per block of :func:`_gathered_difference`.
_BLOCK = 1 << 16


def _gathered_difference(a: np.ndarray, b: np.ndarray | None, use: np.ndarray, out: np.ndarray) -> np.ndarray:
    """``(a - b)[use]`` (``a[use]`` when ``b`` is None) into ``out`` (of ``use``'s count at least), a
    block at a time: the same values in the same order, without the difference of the whole record
    (nor the buffer of ``out``'s size that ``numpy.compress(use, a, out=out)`` fills first). ``out``
    may be ``b`` itself: a block's values go to places before or on the block, read already."""
    at = 0
    for i in range(0, len(a), _BLOCK):
        u = use[i : i + _BLOCK]
        k = int(np.count_nonzero(u))
        if k:
            ab = a[i : i + _BLOCK]
            out[at : at + k] = (ab - b[i : i + _BLOCK])[u] if b is not None else ab[u]
            at += k
    return out[:at]


def _variance_in_place(x: np.ndarray) -> float:
    """``numpy.var(x)`` of a contiguous 1-D float array, bit for bit, with ``x`` as its work array
    (numpy's steps: the pairwise sum over the count, then the squared deviations summed the same
    way; numpy makes a deviation array of the record's size)."""
    mean = np.add.reduce(x, axis=None, keepdims=True)
    mean /= x.size
    np.subtract(x, mean, out=x)
    np.multiply(x, x, out=x)
    return float(np.add.reduce(x, axis=None) / x.size)


def settled_labels(x: np.ndarray, br: Branches, fraction: float = TRANSITION_FRACTION, span=None) -> np.ndarray:
    """Branch labels kept only where the torsion has travelled ``fraction`` of its span since the
    smoothed rate last changed sign.

    Path-dependent (Dahl-type) hysteresis responds to every small reversal (ringing, stick-slip)
    by sliding toward the other branch, which within a cell correlates with the rate and would
    pass for a rate-proportional torque; a viscous term acts everywhere, also far from reversals.
    """
    lo, hi = np.percentile(x, [0.1, 99.9]) if span is None else span  # span: those of x, when at hand
    n = len(x)
    # the runs of one sign of the rate: where np.sign(rate) changes, found a block at a time
    change = [np.flatnonzero(np.diff(np.sign(br.rate[max(i - 1, 0) : i + _BLOCK]))) + max(i - 1, 0) + 1
              for i in range(0, n, _BLOCK)]
    starts = np.concatenate([[0], *change]).astype(np.int64)
    ends = np.append(starts[1:], n)
    level = x[starts]  # the torsion at the last sign change (at the first sample before the first)
    travel = fraction * (hi - lo)
    out = np.empty(n, dtype=np.int8)
    for i in range(0, n, _BLOCK):
        j = min(i + _BLOCK, n)
        j0, j1 = np.searchsorted(starts, [i, j - 1], side="right") - 1
        counts = np.minimum(ends[j0 : j1 + 1], j) - np.maximum(starts[j0 : j1 + 1], i)
        dist = np.abs(x[i:j] - np.repeat(level[j0 : j1 + 1], counts))
        out[i:j] = np.where(dist >= travel, br.label[i:j], 0)
    return out
