"""Uncertainty of a fit whose model is not the whole truth, and the adequacy verdict in words.

When the residual test of a fit (:class:`sysid.likelihood.ResidualCheck`) finds the model adequate, the
covariance the fit reports (from the noise, or from the residuals line by line) holds. When it
fails, the misfit is model error: a smooth function of frequency that the estimate follows
wherever the band puts it. Two things then enter the reported uncertainty:

* a residual-based covariance that allows for residuals correlated between neighbouring lines
  (a heteroscedasticity- and autocorrelation-consistent sandwich: the lines' scores with the
  Bartlett weights of Newey and West, the number of lags from the scores' lag-1 correlation by
  Andrews' AR(1) rule);
* a band-sensitivity check: refits with the top and with the bottom quarter of the lines left
  out. For an adequate model the shift of a nested refit has the variance ``sd_sub^2 - sd^2``;
  whatever a shift has beyond that is model error, and the largest such excess variance is
  added to the reported variance.

:func:`assess` returns the stddevs to report and an :class:`Uncertainty` that says which one is
reported and why, and what the adequacy test found, in words.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BAND_CUT", "BandCheck", "Uncertainty", "hac_covariance", "hac_lags", "misfit_ranges", "assess"]

#: Share of the lines each band-sensitivity refit leaves out (at the top, then at the bottom).
BAND_CUT = 0.25
#: Share of the excess cost the reported misfit ranges account for.
MISFIT_SHARE = 0.6


@dataclass(frozen=True)
class BandCheck:
    """One refit of the band-sensitivity check.

    Attributes
    ----------
    label : str
        ``"top left out"`` or ``"bottom left out"``.
    band_hz : tuple of float
        Lowest and highest line of the refit [Hz].
    values, stddev : dict
        The refit's estimates and its stddevs (SI), by name; empty when the refit failed.
    excess_sd : dict
        Per name, ``sqrt(max(shift^2 - (sd_sub^2 - sd^2), 0))``: the shift beyond what the noise
        explains for nested bands (SI).
    error : str
        Why the refit failed ("" when it did not).
    """

    label: str
    band_hz: tuple
    values: dict = field(default_factory=dict)
    stddev: dict = field(default_factory=dict)
    excess_sd: dict = field(default_factory=dict)
    error: str = ""

    def to_dict(self) -> dict:
        out = {"label": self.label, "band_hz": [float(v) for v in self.band_hz]}
        if self.error:
            out["error"] = self.error
        else:
            out["values"] = {k: float(v) for k, v in self.values.items()}
            out["excess_sd"] = {k: float(v) for k, v in self.excess_sd.items()}
        return out


@dataclass(frozen=True)
class Uncertainty:
    """Which uncertainty a fit reports, and why.

    Attributes
    ----------
    kind : str
        ``"noise"`` (the model is adequate: the fit's own covariance) or ``"model-error"``
        (adequacy test failed: correlated-residual covariance plus the band spread).
    reason : str
        One sentence why.
    noise_ratio : float
        The rms of the whitened residuals over that of the noise, ``sqrt(normalized cost)``.
    misfit_hz : tuple of (float, float, float)
        Ranges ``(f_lo, f_hi, share)`` [Hz] where the misfit sits, largest share of the excess
        cost first (empty for an adequate model).
    stddev_noise : dict
        The stddevs the fit computed from the residuals line by line (or the noise), SI.
    stddev_correlated : dict
        From the residuals with the correlation between neighbouring lines (model error only).
    band_sd : dict
        The model-error stddev from the band check, added in quadrature (model error only).
    lags : int
        Neighbouring lines the correlated covariance spans.
    checks : tuple of BandCheck
    relative_percent : dict
        The reported stddev of J_M, J_L, K (those estimated) in % of the estimate.
    estimates : dict
        Those parameters' estimates (SI).
    """

    kind: str
    reason: str
    noise_ratio: float
    misfit_hz: tuple = ()
    stddev_noise: dict = field(default_factory=dict)
    stddev_correlated: dict = field(default_factory=dict)
    band_sd: dict = field(default_factory=dict)
    lags: int = 0
    checks: tuple = ()
    relative_percent: dict = field(default_factory=dict)
    estimates: dict = field(default_factory=dict)

    @property
    def verdict(self) -> str:
        """The adequacy test's finding and the uncertainty reported, as a control engineer reads it."""
        rel = ", ".join(f"{n} {v:.2g} %" for n, v in self.relative_percent.items())
        if self.kind == "noise":
            return (f"the model explains the data to the noise (residuals {self.noise_ratio:.2g} times the noise); "
                    f"the uncertainty reported is the noise's: {rel} (1 stddev)")
        where = " and ".join(f"{lo:.3g}-{hi:.3g} Hz" for lo, hi, _ in self.misfit_hz[:3])
        share = sum(s for _, _, s in self.misfit_hz[:3])
        noise = ", ".join(f"{n} {100 * self.stddev_noise[n] / abs(v):.2g} %" for n, v in self.estimates.items())
        return (f"the model explains the data to {self.noise_ratio:.3g} times the noise; the misfit is at {where} "
                f"({100 * share:.0f} % of the excess); uncertainty with the model error included: {rel} "
                f"(1 stddev; the noise alone would give {noise})")

    def to_dict(self) -> dict:
        out = {
            "reported": self.kind,
            "reason": self.reason,
            "verdict": self.verdict,
            "residual_to_noise": float(self.noise_ratio),
            "relative_percent": {k: float(v) for k, v in self.relative_percent.items()},
            "stddev_noise": {k: float(v) for k, v in self.stddev_noise.items()},
        }
        if self.kind != "noise":
            out.update({
                "misfit_hz": [[float(lo), float(hi), float(s)] for lo, hi, s in self.misfit_hz],
                "stddev_correlated": {k: float(v) for k, v in self.stddev_correlated.items()},
                "band_sd": {k: float(v) for k, v in self.band_sd.items()},
                "correlated_lines": int(self.lags),
                "band_checks": [c.to_dict() for c in self.checks],
            })
        return out


def hac_lags(scores: np.ndarray) -> int:
    """Bartlett-kernel lags for the scores (nf, n) by Andrews' AR(1) plug-in rule.

    ``L = 1.1447 (alpha nf)^(1/3)``, ``alpha = 4 rho^2 / (1 - rho^2)^2``, ``rho`` the lag-1
    autocorrelation of the scores over the lines (pooled over the parameters, each scaled to
    unit variance), clipped to [0, 0.95]; at most a quarter of the lines.
    """
    nf = scores.shape[0]
    if nf < 4:
        return 0
    s = scores - scores.mean(axis=0)
    s = s / np.maximum(np.sqrt(np.mean(s**2, axis=0)), 1e-300)
    rho = float(np.sum(s[1:] * s[:-1]) / max(np.sum(s[:-1] ** 2), 1e-300))
    rho = min(max(rho, 0.0), 0.95)
    alpha = 4 * rho**2 / (1 - rho**2) ** 2
    return int(min(math.ceil(1.1447 * (alpha * nf) ** (1 / 3)), nf // 4))


def hac_covariance(A_inv: np.ndarray, scores: np.ndarray, lags: int) -> np.ndarray:
    """``A^-1 M A^-1`` with ``M = sum_k sum_l w(|k - l|) s_k s_l^T`` (real scores ``s`` (nf, n),
    Bartlett weights ``w(d) = 1 - d / (lags + 1)``): consistent for errors correlated over up to
    ``lags`` neighbouring lines, and positive semi-definite."""
    M = scores.T @ scores
    for d in range(1, lags + 1):
        w = 1.0 - d / (lags + 1.0)
        C = scores[d:].T @ scores[:-d]
        M = M + w * (C + C.T)
    cov = A_inv @ M @ A_inv
    return 0.5 * (cov + cov.T)


def misfit_ranges(f: np.ndarray, excess: np.ndarray, share: float = MISFIT_SHARE, gap: int = 2) -> tuple:
    """Frequency ranges holding ``share`` of the excess cost ``excess`` (nf,) >= 0.

    The lines of largest excess are taken until they hold ``share`` of the total (with every line
    as large as the last one taken); neighbours (at
    most ``gap`` lines apart) form one range. Returns ``((f_lo, f_hi, share), ...)``, largest first.
    """
    f = np.asarray(f, dtype=float)
    e = np.clip(np.asarray(excess, dtype=float), 0.0, None)
    total = float(e.sum())
    if total <= 0:
        return ()
    order = np.argsort(e)[::-1]
    n_take = int(np.searchsorted(np.cumsum(e[order]), share * total) + 1)
    chosen = np.flatnonzero(e >= e[order[min(n_take, len(e)) - 1]])  # ties in or out together
    ranges, start, prev = [], chosen[0], chosen[0]
    for k in chosen[1:]:
        if k - prev > gap:
            ranges.append((start, prev))
            start = k
        prev = k
    ranges.append((start, prev))
    out = [(float(f[a]), float(f[b]), float(e[a : b + 1].sum() / total)) for a, b in ranges]
    return tuple(sorted(out, key=lambda t: -t[2]))


def _relative(values: dict, stddev: dict) -> dict:
    return {n: 100.0 * stddev[n] / abs(values[n]) for n in ("J_M", "J_L", "K") if stddev.get(n, 0) > 0 and values[n]}


def _estimates(values: dict, stddev: dict) -> dict:
    return {n: float(values[n]) for n in _relative(values, stddev)}


def assess(values: dict, names: tuple, stddev: dict, *, adequate: bool, normalized_cost: float, f: np.ndarray,
           excess: np.ndarray, A_inv: np.ndarray, scores: np.ndarray, to_si: np.ndarray, refits=()):
    """The stddevs to report and the :class:`Uncertainty` behind them.

    Parameters
    ----------
    values : dict
        The fit's estimates (SI) by name.
    names : tuple of str
        The free parameters, in the order of ``A_inv`` and ``scores``.
    stddev : dict
        The fit's own stddevs (SI), by name.
    adequate : bool
        The residual test's verdict.
    normalized_cost : float
    f, excess : ndarray (nf,)
        Lines [Hz] and each line's cost in excess of its expectation.
    A_inv : ndarray (n, n)
        Inverse Gauss-Newton information in the fit's internal coordinates.
    scores : ndarray (nf, n)
        Real-stacked per-line scores in those coordinates.
    to_si : ndarray (n,)
        Factors from the internal coordinates to SI.
    refits : iterable of (label, callable)
        Band-sensitivity refits; each callable returns ``(band_hz, values, stddev)`` or raises.

    Returns
    -------
    (stddev, cov or None, Uncertainty): the stddevs to report (SI, all of ``stddev``'s names),
    the covariance of ``names`` in SI (None: keep the fit's) and the account.
    """
    ratio = math.sqrt(max(normalized_cost, 0.0))
    if adequate:
        u = Uncertainty("noise", "the residual test finds the model adequate: the residuals are noise",
                        ratio, stddev_noise=dict(stddev), relative_percent=_relative(values, stddev),
                        estimates=_estimates(values, stddev))
        return dict(stddev), None, u
    lags = hac_lags(scores)
    cov_x = hac_covariance(A_inv, scores, lags)
    cov = cov_x * np.outer(to_si, to_si)
    sd_c = {n: max(math.sqrt(max(cov[i, i], 0.0)), stddev[n]) for i, n in enumerate(names)}
    checks, band_var = [], {n: 0.0 for n in names}
    for label, refit in refits:
        try:
            band, v_sub, sd_sub = refit()
        except Exception as exc:  # noqa: BLE001 - a failed refit is reported, it does not stop the fit
            from .errors import ConvergenceError, InputError

            if not isinstance(exc, (ConvergenceError, InputError, np.linalg.LinAlgError)):
                raise
            checks.append(BandCheck(label, (), error=str(exc)))
            continue
        excess_sd = {}
        for n in names:
            if n not in v_sub:
                continue
            explained = max(sd_sub.get(n, 0.0) ** 2 - stddev[n] ** 2, 0.0)
            e2 = max((v_sub[n] - values[n]) ** 2 - explained, 0.0)
            excess_sd[n] = math.sqrt(e2)
            band_var[n] = max(band_var[n], e2)
        checks.append(BandCheck(label, tuple(band), {n: v_sub[n] for n in names if n in v_sub},
                                {n: sd_sub[n] for n in names if n in sd_sub}, excess_sd))
    band_sd = {n: math.sqrt(v) for n, v in band_var.items()}
    total = {n: math.hypot(sd_c[n], band_sd[n]) for n in names}
    out = dict(stddev)
    out.update(total)
    sd_cov = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd_cov, sd_cov)
    sd_new = np.array([total[n] for n in names])
    cov_total = corr * np.outer(sd_new, sd_new)
    reason = ("the residual test fails (residuals above the noise or correlated between lines): the model "
              "leaves something out, so the stddevs come from the residuals with their correlation between "
              f"neighbouring lines ({lags} lines) plus the spread of refits with the band's ends left out")
    u = Uncertainty("model-error", reason, ratio, misfit_ranges(f, excess), stddev_noise=dict(stddev),
                    stddev_correlated=sd_c, band_sd=band_sd, lags=lags, checks=tuple(checks),
                    relative_percent=_relative(values, out), estimates=_estimates(values, out))
    return out, cov_total, u
