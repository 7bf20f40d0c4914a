"""The sample clock behind a log's time stamps: each sample's slot and the nominal period.

A real logger stamps samples from a thread that runs beside a regular controller clock: the
stamps jitter, a late stamp may be followed by an early one (two stamps near one clock slot and
none in the slot before), and samples go missing (slots without a sample).
:func:`reconstruct_clock` gives every sample an integer slot on the regular clock and fits the
period as the slope of a robust straight line of time against slot. The median step would be
biased by the jitter's and the drops' asymmetry; the line uses every stamp.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["SampleClock", "reconstruct_clock", "step_range", "MAX_GAP_FRACTION", "MAX_DROP_FRACTION", "PERIOD_TOLERANCE"]

#: A run of empty slots longer than this fraction of the clock's slots is a gap nothing can bridge.
MAX_GAP_FRACTION = 0.1
#: More empty slots than this fraction of all slots: the stamps do not follow one clock.
MAX_DROP_FRACTION = 0.25
#: A declared rate whose period differs from the stamps' by more than this (relative) is refused.
PERIOD_TOLERANCE = 0.02

#: Huber threshold of the stamp residuals [periods]: a stamp further off than this from its slot
#: counts as an outlier (a logging-thread stall) in the slot assignment and the line fit.
_HUBER = 0.25


@dataclass(frozen=True)
class SampleClock:
    """The regular clock reconstructed from a log's stamps.

    Attributes
    ----------
    period : float
        Nominal sample period [s] the analyses use: the declared ``1/fs`` when given, else the fitted
        period.
    period_fit : float
        Slope of the robust straight-line fit of stamp time against slot [s].
    period_se : float
        Standard error of ``period_fit`` [s].
    declared_fs : float or None
        The controller rate declared (``--fs`` / ``[experiment] fs``) [Hz], or None.
    offset : float
        Clock time of slot 0 relative to the first stamp [s] (the line's intercept).
    slots : numpy.ndarray of int64
        Slot of each sample kept (strictly increasing, the first is 0); a property, made on access
        when every stamp has its own slot (``stored_slots`` None: the slots are ``0 .. count - 1``).
    stored_slots : numpy.ndarray of int64 or None
        The slots as assigned, or None when every stamp has its own slot (a regular log: not held,
        6 M stamps are 48 MB).
    count : int
        Samples kept.
    residual : numpy.ndarray
        Each kept stamp minus its slot's clock time, relative to ``period``.
    kept : numpy.ndarray of bool
        One per stamp given: False for a stamp that cannot tell its slot (between a slot it would be
        early for and an empty slot before it that it would be late for); its sample is left out and
        its slot counts as dropped, rather than risk a sample at the wrong time.
    double_stamps : int
        Slots that hold two or more stamps when each stamp goes to its nearest slot (a late stamp
        followed by an early one); the assignment moves the late one into the empty slot before.
    dropped : int
        Empty slots between the first and the last sample (dropped samples).
    longest_gap : int
        Longest run of consecutive empty slots.
    longest_gap_slot : int
        First empty slot of that run (-1 when nothing was dropped).
    """

    period: float
    period_fit: float
    period_se: float
    declared_fs: float | None
    offset: float
    stored_slots: np.ndarray | None
    residual: np.ndarray
    kept: np.ndarray
    double_stamps: int
    dropped: int
    longest_gap: int
    longest_gap_slot: int
    count: int

    @property
    def slots(self) -> np.ndarray:
        """Slot of each sample kept (made on access for a clock of consecutive slots)."""
        if self.stored_slots is not None:
            return self.stored_slots
        return np.arange(self.count, dtype=np.int64)

    @property
    def ambiguous(self) -> int:
        """Samples left out because their stamps could not tell their slot."""
        return int(np.count_nonzero(~self.kept))

    @property
    def n_slots(self) -> int:
        """Slots from the first to the last sample."""
        return self.count if self.stored_slots is None else int(self.stored_slots[-1]) + 1

    @property
    def present(self) -> np.ndarray:
        """Boolean mask over the slots: True where a sample was logged."""
        if self.count == self.n_slots:  # every slot holds a sample (strictly increasing slots from 0)
            return np.ones(self.n_slots, dtype=bool)
        mask = np.zeros(self.n_slots, dtype=bool)
        mask[self.slots] = True
        return mask

    @property
    def jitter_max(self) -> float:
        """Largest distance of a stamp from its slot's clock time, relative to the period."""
        return _peak(self.residual)

    @property
    def jitter_std(self) -> float:
        """Standard deviation of the stamps about the clock, relative to the period."""
        return _std(self.residual)


def _peak(x: np.ndarray) -> float:
    """``max |x|`` (NaN if any is NaN) without the temporary of ``np.abs`` (``abs``: all zeros give
    0, not the -0.0 of ``-min``)."""
    return abs(float(np.maximum(np.max(x), -np.min(x))))


#: Stamps per piece in the line fit's passes: each pass goes over the stamps a piece at a time, in
#: cache and without record-long temporaries (on 6 M stamps the whole-array passes took 0.3-0.6 s,
#: mostly in touching fresh memory, as long as the log's read).
_PIECE = 1 << 16


def _pieces(slots: np.ndarray | None, x: np.ndarray, scale: float, s0: float, line: tuple[float, float] | None = None):
    """``(s, d, r)`` a piece at a time: the slots as floats (``None``: slots ``0 .. n - 1``) less
    ``s0``, the stamps' distances from their slots ``d = x / scale - slot``, and (with ``line =
    (a, c)``) the residuals ``d - a - c (slot - s0)`` (else None)."""
    n = x.size
    for i in range(0, n, _PIECE):
        j = min(n, i + _PIECE)
        s = np.arange(i, j, dtype=float) if slots is None else slots[i:j].astype(float)
        d = x[i:j] / scale if scale != 1.0 else x[i:j].copy()
        d -= s
        s -= s0
        r = None
        if line is not None:
            r = d - line[0]
            r -= line[1] * s
        yield s, d, r


def step_range(t: np.ndarray) -> tuple[float, float]:
    """Smallest and largest step of ``t`` (``(inf, -inf)`` for fewer than two stamps), a piece of
    :data:`_PIECE` stamps at a time (no record-long array of steps)."""
    lo, hi = math.inf, -math.inf
    for i in range(0, t.size - 1, _PIECE):
        d = np.diff(t[i : min(t.size, i + _PIECE + 1)])
        lo, hi = min(lo, float(d.min())), max(hi, float(d.max()))
    return lo, hi


def _std(x: np.ndarray) -> float:
    """``numpy.std(x)``, a piece at a time: the mean, then the centred squares."""
    n = x.size
    if n == 0:
        return float("nan")
    m = math.fsum(float(np.sum(x[i : i + _PIECE])) for i in range(0, n, _PIECE)) / n
    ss = math.fsum(float(np.dot(d, d)) for d in (x[i : i + _PIECE] - m for i in range(0, n, _PIECE)))
    return math.sqrt(ss / n)


def _weights(r: np.ndarray) -> np.ndarray:
    """Huber weights of residuals ``r``."""
    return np.minimum(1.0, _HUBER / np.maximum(np.abs(r), 1e-300))


def _line(slots: np.ndarray | None, x: np.ndarray, scale: float = 1.0) -> tuple[float, float, float]:
    """Robust (Huber) line ``x / scale = a + b * slot`` with ``x / scale`` in nominal periods:
    ``(a, b, se_b)``; ``slots`` None for slots ``0 .. x.size - 1``.

    Iteratively reweighted least squares: two parameters over up to a million stamps, where
    :func:`scipy.optimize.least_squares` with a Huber loss took most of a log's read time. The
    weights come from the previous line's residuals (unit weights at first); while every residual
    is inside the Huber threshold the weights stay 1 and the next iteration would give the same
    line. The line is fitted to the stamps' distances from their slots, ``x - slot = a + (b - 1)
    slot``: nominal periods make ``b`` near 1, and the products of slots and distances keep the
    digits that sums of slots times stamps lose a piece at a time (on 6 M regular stamps those put
    ``b`` 3e-15 off, 9e-9 periods at the record's end). Every pass goes a piece of :data:`_PIECE`
    stamps at a time (:func:`_pieces`), the means in one pass and the centred products in the next.
    """
    n = x.size
    s_mean = (n - 1) / 2.0 if slots is None else float(slots.mean())
    sxx = math.fsum(float(np.dot(s, s)) for s, _, _ in _pieces(slots, x, scale, s_mean))
    prev = None  # the previous line (a, c) whose residuals give the weights; None: unit weights
    a = c = 0.0
    for _ in range(50):
        sw, sws, swd = [], [], []
        for s, d, r in _pieces(slots, x, scale, s_mean, prev):
            if r is None:
                sw.append(float(s.size))
                sws.append(float(np.sum(s)))
                swd.append(float(np.sum(d)))
            else:
                w = _weights(r)
                sw.append(float(np.sum(w)))
                sws.append(float(np.dot(w, s)))
                swd.append(float(np.dot(w, d)))
        sw = math.fsum(sw)
        ms, md = math.fsum(sws) / sw, math.fsum(swd) / sw
        num, den = [], []
        for s, d, r in _pieces(slots, x, scale, s_mean, prev):
            s -= ms
            ws = s if r is None else s * _weights(r)
            num.append(float(np.dot(ws, d - md)))
            den.append(float(np.dot(ws, s)))
        c_new = math.fsum(num) / math.fsum(den)
        a_new = md - c_new * ms
        done = abs(c_new - c) <= 1e-15 * abs(1.0 + c_new) and abs(a_new - a) <= 1e-12
        a, c = a_new, c_new
        if max(_peak(r) for _, _, r in _pieces(slots, x, scale, s_mean, (a, c))) <= _HUBER:
            prev = None  # all weights 1: the next iteration would return this line
            break
        prev = (a, c)
        if done:
            break
    # the Huber M-estimate's variance: E[psi^2] / E[psi']^2 / Sxx, at the final line's residuals
    psi2, inside = [], []
    for _, _, r in _pieces(slots, x, scale, s_mean, (a, c)):
        psi = r if prev is None else np.clip(r, -_HUBER, _HUBER)  # every residual inside: psi = r
        psi2.append(float(np.dot(psi, psi)))
        inside.append(r.size if prev is None else int(np.count_nonzero(np.abs(r) <= _HUBER)))
    psi2_mean, inside_frac = math.fsum(psi2) / n, sum(inside) / n
    b = 1.0 + c
    a -= c * s_mean  # intercept at slot 0 (of x - slot, and so of x)
    if sxx <= 0 or inside_frac <= 0:
        return a, b, float("nan")
    return a, b, math.sqrt(psi2_mean / inside_frac**2 / sxx)


#: How early [periods] a stamp may be and still belong to its slot; anything later than 1 - _EARLY
#: goes to the next slot unless that is taken. A logging thread stamps a sample when it gets it:
#: late, seldom early (a real cobot's logs: most stamps within 0.04 periods of their slot, the
#: others up to 1.2 periods late), so a stamp 0.6 periods late next to an empty slot is more
#: likely late than early.
_EARLY = 0.25
#: A stamp this much early [periods] or more, next to an empty slot before it, cannot tell its slot.
_AMBIGUOUS = 0.1
#: Weight of a new on-time stamp in the running estimate of the stamps' phase against the clock.
_PHASE_GAIN = 0.1


def _assign(x: np.ndarray) -> np.ndarray:
    """Strictly increasing integer slots for stamps ``x`` [periods from the first stamp].

    A sequential tracker: each stamp goes to the slot nearest to it after the running phase of the
    stamps against the clock is removed (followed from on-time stamps only, so it neither drifts with
    a rough period nor jumps at a late stamp). When a stamp's slot is already taken by the sample
    before, that sample was stamped late: it moves back into the free slot before it; otherwise (no
    free slot) the new sample takes the next slot. Written as a loop because each slot depends on the
    one before; it runs only for logs whose steps are not all one slot.
    """
    n = x.size
    slots = np.empty(n, dtype=np.int64)
    xs = x.tolist()
    phase = 0.0
    prev2, prev = -(1 << 62), 0
    slots[0] = 0
    for i in range(1, n):
        xi = xs[i]
        s = int(math.floor(xi - phase + _EARLY))
        if s <= prev:
            late = xs[i - 1] - phase - (prev - 1)
            if prev - 1 > prev2 and late < 1.0 + _HUBER:
                slots[i - 1] = prev - 1  # the sample before was stamped late
                prev = prev - 1
            if s <= prev:
                s = prev + 1
        r = xi - s - phase
        if -_HUBER < r < _HUBER:
            phase += _PHASE_GAIN * r
        slots[i] = s
        prev2, prev = prev, s
    return slots


def reconstruct_clock(stamps: np.ndarray, fs: float | None = None, where: str = "time", row=None,
                      steps: tuple[float, float] | None = None) -> SampleClock:
    """Slots and period of the regular clock behind a log's stamps.

    Parameters
    ----------
    stamps : numpy.ndarray
        Sample times relative to the first sample [s], strictly increasing.
    fs : float, optional
        The controller's rate [Hz] when known; it starts the slot assignment and is the period the
        analyses use. Without it the period is the fitted slope.
    where : str
        Prefix of error messages (the file and the time column).
    row : callable, optional
        ``row(i)`` names sample ``i`` (0-based) in messages, e.g. with its file line.
    steps : (float, float), optional
        The smallest and the largest step (:func:`step_range`), when the caller has them.

    Returns
    -------
    SampleClock

    Raises
    ------
    InputError
        When the declared rate disagrees with the stamps by more than :data:`PERIOD_TOLERANCE`, when
        more than :data:`MAX_DROP_FRACTION` of the slots are empty, or when one run of empty slots is
        longer than :data:`MAX_GAP_FRACTION` of the record (a gap nothing can bridge).
    """
    row = row if row is not None else (lambda i: f"sample {i}")
    t = np.asarray(stamps, dtype=float)
    lo, hi = step_range(t) if steps is None else steps
    T0 = 1.0 / fs if fs is not None else float(np.median(np.diff(t)))
    # every |step / T0 - 1| < 0.5, from the extreme steps (division and subtraction are monotonic)
    if t.size < 2 or (hi / T0 - 1.0 < 0.5 and -(lo / T0 - 1.0) < 0.5):
        slots = None  # every step is one slot (0 .. n - 1): nothing dropped or to resolve
        a, b, se = _line(None, t, T0)
    else:
        x0 = t / T0
        slots = _assign(x0)
        a, b, se = _line(slots, x0)
        slots = _assign(x0 / b)  # once more with the fitted period (a declared or median one may be rough)
        a, b, se = _line(slots, x0)
        del x0
    period_fit, period_se = b * T0, se * T0
    if fs is not None and abs(period_fit * fs - 1.0) > PERIOD_TOLERANCE:
        raise InputError(
            f"{where}: the stamps follow a clock of {1.0 / period_fit:.6g} Hz (period {period_fit:.6g} s), "
            f"but --fs / [experiment] fs declares {fs:g} Hz; expected the two to agree within {100 * PERIOD_TOLERANCE:g} %"
        )
    period = 1.0 / fs if fs is not None else period_fit
    offset = a * T0
    residual = np.empty_like(t)  # (t - offset - slot * period) / period, a piece at a time
    for i in range(0, t.size, _PIECE):
        j = min(t.size, i + _PIECE)
        r = residual[i:j]
        np.subtract(t[i:j], offset, out=r)
        r -= (np.arange(i, j) if slots is None else slots[i:j]) * period
        r /= period
    regular = slots is None or slots[-1] == slots.size - 1  # one slot per stamp (slots strictly increase): no gap
    if regular and _peak(residual) < 0.49:
        double = 0  # each stamp nearest its own slot
    else:
        nearest = np.round((t - offset) / period).astype(np.int64)
        double = int(np.count_nonzero(np.bincount(nearest - nearest.min()) > 1))
    # a stamp more than _AMBIGUOUS early for its slot, with the slot before it empty, may as well be
    # a late stamp of that slot: its sample is left out (its slot then counts as dropped)
    kept = np.ones(t.size, dtype=bool)
    if not regular:
        kept[1:-1] = ~((residual[1:-1] < -_AMBIGUOUS) & (slots[1:-1] - 1 > slots[:-2]))
        slots, residual = slots[kept], residual[kept]
    count = t.size if slots is None else int(slots.size)
    n_slots = t.size if slots is None else int(slots[-1]) + 1
    gaps = np.diff(slots) - 1 if not regular else np.zeros(0, dtype=np.int64)
    dropped = int(gaps.sum())
    if gaps.size and gaps.max() > 0:
        k = int(np.argmax(gaps))
        longest, at = int(gaps[k]), int(slots[k] + 1)
    else:
        k, longest, at = -1, 0, -1
    consecutive = slots is None or (regular and slots[0] == 0)  # slots 0 .. n - 1: not held (the property makes them)
    clock = SampleClock(
        period=period, period_fit=period_fit, period_se=period_se, declared_fs=fs, offset=offset,
        stored_slots=None if consecutive else slots, residual=residual, kept=kept, double_stamps=double,
        dropped=dropped, longest_gap=longest, longest_gap_slot=at, count=count,
    )
    if dropped > MAX_DROP_FRACTION * n_slots:
        raise InputError(
            f"{where}: {dropped} of {n_slots} clock slots of {period:.6g} s hold no sample "
            f"({100 * dropped / n_slots:.3g} %); expected at most {100 * MAX_DROP_FRACTION:g} % dropped "
            "(is --fs the logger's rate?)"
        )
    if longest > MAX_GAP_FRACTION * n_slots:
        rows = np.flatnonzero(kept)
        raise InputError(
            f"{where}: {longest} empty slots ({longest * period:.6g} s) between {row(rows[k])} and {row(rows[k + 1])} "
            f"in a record of {n_slots} slots; a gap longer than {100 * MAX_GAP_FRACTION:g} % of the record cannot be "
            "bridged (split the log there)"
        )
    return clock

