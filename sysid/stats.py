"""Tail probabilities of the chi-square and F distributions with even degrees of freedom.

The fit's residual test and the FRF's distortion levels need only these, always with even
degrees of freedom (complex data: two real dof per complex value), where both have closed forms
as finite sums. Importing ``scipy.special`` for them costs more than the fit itself, so they are
computed here with numpy alone.

* ``2q ~ chi2(2k)``: ``P(2q > x) = exp(-x/2) sum_{i<k} (x/2)^i / i!`` (Poisson sum).
* ``F ~ F(2m, 2a)``: ``P(F > f) = I_y(a, m)`` with ``y = a / (a + m f)``, and for integer ``m``
  ``I_y(a, m) = y^a sum_{j<m} [Gamma(a + j) / (Gamma(a) j!)] (1 - y)^j``.

The sums run in log space term by term, so large arguments underflow to 0 rather than overflow.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["chi2_sf_even", "f_sf_even", "f_median_even", "NORMAL_975"]

#: The 97.5 % quantile of the standard normal distribution (two-sided 95 % intervals).
NORMAL_975 = 1.959963984540054


def _halves(dof, name: str) -> int:
    d = float(dof)
    if d <= 0 or d != round(d) or round(d) % 2:
        raise ValueError(f"{name} = {dof!r}: expected a positive even integer")
    return int(round(d)) // 2


def chi2_sf_even(x, dof) -> np.ndarray:
    """``P(X > x)`` for ``X ~ chi2(dof)``, ``dof`` even (survival function)."""
    k = _halves(dof, "dof")
    h = 0.5 * np.maximum(np.asarray(x, dtype=float), 0.0)
    with np.errstate(divide="ignore"):
        log_h = np.log(h)
    total = np.zeros_like(h)
    log_term = -h  # i = 0
    for i in range(k):
        if i:
            log_term = log_term + log_h - math.log(i)
        total = total + np.exp(log_term)
    return np.minimum(np.where(h == 0, 1.0, total), 1.0)


def f_sf_even(f, dfn, dfd) -> np.ndarray:
    """``P(F > f)`` for ``F ~ F(dfn, dfd)``, both degrees of freedom even."""
    m, a = _halves(dfn, "dfn"), _halves(dfd, "dfd")
    f = np.maximum(np.asarray(f, dtype=float), 0.0)
    y = a / (a + m * f)
    with np.errstate(divide="ignore"):
        log_y, log_1my = np.log(y), np.log1p(-y)
    total = np.zeros_like(y)
    log_term = a * log_y  # j = 0
    for j in range(m):
        if j:
            log_term = log_term + math.log(a + j - 1) - math.log(j) + log_1my
        total = total + np.exp(log_term)
    return np.minimum(np.where(f == 0, 1.0, total), 1.0)


def f_median_even(dfn, dfd) -> float:
    """Median of ``F(dfn, dfd)`` (both even), by bisection on :func:`f_sf_even`."""
    lo, hi = 0.0, 1.0
    while f_sf_even(hi, dfn, dfd) > 0.5:
        lo, hi = hi, 2 * hi
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if f_sf_even(mid, dfn, dfd) > 0.5:
            lo = mid
        else:
            hi = mid
        if hi - lo <= 1e-15 * hi:
            break
    return 0.5 * (lo + hi)
