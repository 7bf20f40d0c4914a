"""How is a long signal thinned for a figure: the samples of each block's minimum and maximum.

A figure of a few thousand points shows a record of millions as well as the whole record does,
when each block of samples keeps its lowest and its highest one (peaks, envelopes and a
divergence stay visible). Pure numpy, so that the computation stages can keep only what their
figures draw (:mod:`sysid.plots` draws it).
"""

from __future__ import annotations

import math
import warnings

import numpy as np

__all__ = ["MAX_POINTS", "envelope_index", "envelope"]

#: Points of a figure's curve (about: two per block, and the samples after the last whole block).
MAX_POINTS = 4000


def envelope_index(y: np.ndarray, max_points: int = MAX_POINTS) -> np.ndarray | None:
    """Indices of the samples of ``y`` that its min/max envelope keeps, in time order.

    Per block of ``ceil(2 n / max_points)`` samples: the index of its minimum and of its
    maximum, the earlier one first (NaNs are skipped; a block of NaNs keeps its first sample
    twice), then every sample after the last whole block. None when ``n <= max_points``: all
    are kept.
    """
    y = np.asarray(y)
    n = len(y)
    if n <= max_points:
        return None
    block = int(math.ceil(2 * n / max_points))
    m = n // block
    yb = y[: m * block].reshape(m, block)
    if np.isnan(np.min(yb)):  # NaNs (after a divergence): skipped by the extremes
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            i_lo = np.argmin(np.where(np.isnan(yb), np.inf, yb), axis=1)
            i_hi = np.argmax(np.where(np.isnan(yb), -np.inf, yb), axis=1)
    else:
        i_lo, i_hi = np.argmin(yb, axis=1), np.argmax(yb, axis=1)
    base = np.arange(m) * block
    first = i_lo <= i_hi
    idx = np.empty(2 * m, dtype=np.intp)
    idx[0::2] = base + np.where(first, i_lo, i_hi)
    idx[1::2] = base + np.where(first, i_hi, i_lo)
    return np.concatenate([idx, np.arange(m * block, n)])


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS):
    """``(t, y)`` at the samples of :func:`envelope_index` (as they are when ``n <= max_points``).

    A block's extremes are its samples: where a block holds NaNs (after a divergence) and finite
    values, the finite extremes; a block of NaNs gives NaN (a gap in the line).
    """
    idx = envelope_index(y, max_points)
    if idx is None:
        return t, y
    return t[idx], y[idx]
