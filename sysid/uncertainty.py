"""Uncertainty of a fit whose model is not the whole truth, and the adequacy verdict in words.

When the residual test of a fit (:class:`sysid.likelihood.ResidualCheck`) finds the model adequate, the
covariance the fit reports (from the noise, or from the residuals line by line) holds. When it
fails, the residuals hold a misfit: a smooth function of frequency, the same in every experiment
on the bench, on top of the errors that differ between experiments (noise, the stochastic
nonlinear distortion of a random-phase multisine). The two do different things to the estimates:

* the errors that differ between experiments spread the estimates. Their covariance comes from
  the residuals, with the misfit taken out: each output's residuals minus a local quadratic over
  neighbouring lines (:func:`smooth_out`), weighed by the Jacobian. A covariance from the residuals line by line counts
  the misfit as error of every line, as if it were drawn anew in each experiment; where the
  misfit is many times the noise that overstates the spread many times over, because the
  part of the misfit the parameters can absorb is already absorbed, and what is left over is
  mostly orthogonal to them.
* the misfit biases the estimates, by the same amount in every experiment. A band-sensitivity
  check measures that: refits with the top and with the bottom quarter of the lines left out.
  The random part alone gives the shift of a nested refit a variance (first order, from the
  lines each refit keeps); a shift significant against it (``|z| > 1.96``) is the misfit's
  pull, by its excess variance. A misfit that moves the estimates the way noise does would move
  the full band's estimate by ``sd^2 / var(shift)`` of that excess; a misfit confined to the
  lines left out moves it by the excess itself: the smaller of the two is taken. The two refits
  leave out different lines, so their parts add.

* a misfit that an effect the two-mass model lacks would make (a damping in the torsion, a
  mode behind the load or the motor at a misfit range away from the modes) pulls the estimates
  where it sits and, through the balance of the lines, everywhere: a band refit sees that pull
  only as far as it leaves out the lines it comes from, and where the misfit sits at the modes it
  leaves out nothing. The fit is therefore also extended, to first order, by each such term
  (:func:`extension_pull`); the term that explains most of the excess cost, when it explains at
  least :data:`EXTENSION_SHARE` of it, says what the misfit is, and the shift of the estimates
  when the term is added is its pull, counted like a refit's shift (beyond what the random part
  explains). Of the two measures of the same pull, the larger is taken.

The reported variance is the random part plus the misfit's part. :func:`assess` returns the
stddevs to report and an :class:`Uncertainty` that says which one is reported and why, and what
the adequacy test found, in words.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BAND_CUT", "EXTENSION_SHARE", "BandCheck", "Extension", "Uncertainty", "hac_lags", "misfit_ranges",
           "white_meat", "extension_pull", "pick_extension", "extended_residual", "assess"]

#: Share of the lines each band-sensitivity refit leaves out (at the top, then at the bottom).
BAND_CUT = 0.25
#: A refit's shift counts as the misfit's pull when its square exceeds this many times the
#: variance the random part explains (1.96^2: significant at 5 %).
SIGNIFICANT_Z2 = 1.96**2
#: Share of the excess cost the reported misfit ranges account for.
MISFIT_SHARE = 0.6
#: Share of the excess cost a model extension must explain (to first order) to be taken for what
#: the misfit is: at least half, so that its shift is the pull of most of the misfit, not of a
#: term that fits a small part of it.
EXTENSION_SHARE = 0.5


def _hz_range(lo: float, hi: float) -> str:
    """``"73-81 Hz"``, or ``"81 Hz"`` for a range of one line (at the printed precision)."""
    a, b = f"{lo:.3g}", f"{hi:.3g}"
    return f"{a} Hz" if a == b else f"{a}-{b} Hz"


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
    noise_sd : dict
        Per name, the stddev ``sqrt(sd_sub^2 - sd^2)`` the random part alone gives the shift (SI).
    excess_sd : dict
        Per name, the misfit's pull on the full band's estimate this refit finds (SI): 0 unless
        the shift is significant against ``noise_sd``.
    error : str
        Why the refit failed ("" when it did not).
    """

    label: str
    band_hz: tuple
    values: dict = field(default_factory=dict)
    stddev: dict = field(default_factory=dict)
    excess_sd: dict = field(default_factory=dict)
    noise_sd: dict = field(default_factory=dict)
    error: str = ""

    def to_dict(self) -> dict:
        out = {"label": self.label, "band_hz": [float(v) for v in self.band_hz]}
        if self.error:
            out["error"] = self.error
        else:
            out["values"] = {k: float(v) for k, v in self.values.items()}
            out["noise_sd"] = {k: float(v) for k, v in self.noise_sd.items()}
            out["excess_sd"] = {k: float(v) for k, v in self.excess_sd.items()}
        return out


@dataclass(frozen=True)
class Extension:
    """The model extension that explains most of the misfit, to first order.

    Attributes
    ----------
    label : str
        What the term is, in words ("a damping in the torsion", "a mode at 150 Hz behind the load
        (damping ratio 0.02)").
    share : float
        The share of the excess cost the term explains (first order).
    shift : dict
        Per name, the shift of the estimate when the term is added (SI, first order).
    noise_sd : dict
        Per name, the stddev the random part alone gives that shift (SI).
    excess_sd : dict
        Per name, the misfit's pull the term finds (SI): 0 unless the shift is significant against
        ``noise_sd``, or when the term explains less than :data:`EXTENSION_SHARE` of the excess.
    """

    label: str
    share: float
    shift: dict = field(default_factory=dict)
    noise_sd: dict = field(default_factory=dict)
    excess_sd: dict = field(default_factory=dict)

    @property
    def used(self) -> bool:
        return self.share >= EXTENSION_SHARE

    def to_dict(self) -> dict:
        return {"term": self.label, "explains": float(self.share), "used": self.used,
                "shift": {k: float(v) for k, v in self.shift.items()},
                "noise_sd": {k: float(v) for k, v in self.noise_sd.items()},
                "excess_sd": {k: float(v) for k, v in self.excess_sd.items()}}


@dataclass(frozen=True)
class Uncertainty:
    """Which uncertainty a fit reports, and why.

    Attributes
    ----------
    kind : str
        ``"noise"`` (the model is adequate: the fit's own covariance) or ``"model-error"``
        (adequacy test failed: the random part of the residuals plus the misfit's pull from the band check).
    reason : str
        One sentence why.
    noise_ratio : float
        The rms of the whitened residuals over that of the noise, ``sqrt(normalized cost)``.
    misfit_hz : tuple of (float, float, float)
        Ranges ``(f_lo, f_hi, share)`` [Hz] where the misfit sits, largest share of the excess
        cost first (empty for an adequate model).
    stddev_noise : dict
        The stddevs the fit computed from the residuals line by line (or the noise), SI.
    stddev_random : dict
        The part of the errors that differs between experiments (noise, stochastic distortion),
        from the residuals with the smooth misfit taken out (model error only), SI.
    band_sd : dict
        The misfit's pull from the band check (model error only), SI.
    extension : Extension or None
        The model extension that explains most of the misfit (model error only; None when there
        is no candidate).
    misfit_sd : dict
        The misfit's part added in quadrature to the random part: the larger of ``band_sd`` and
        the extension's ``excess_sd`` (model error only), SI.
    lags : int
        Neighbouring lines over which the residuals are correlated (Andrews' rule on the
        scores' lag-1 correlation): a diagnostic of how smooth the misfit is.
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
    stddev_random: dict = field(default_factory=dict)
    band_sd: dict = field(default_factory=dict)
    extension: Extension | None = None
    misfit_sd: dict = field(default_factory=dict)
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
        where = " and ".join(_hz_range(lo, hi) for lo, hi, _ in self.misfit_hz[:3])
        share = sum(s for _, _, s in self.misfit_hz[:3])
        noise = ", ".join(f"{n} {100 * self.stddev_random[n] / abs(v):.2g} %" for n, v in self.estimates.items())
        what = ""
        if self.extension is not None and self.extension.used:
            what = f"; it is mostly what {self.extension.label} would make ({100 * self.extension.share:.0f} % of the excess)"
        return (f"the model explains the data to {self.noise_ratio:.3g} times the noise; the misfit is at {where} "
                f"({100 * share:.0f} % of the excess){what}; uncertainty with the model error included: {rel} "
                f"(1 stddev; its random part alone, noise and distortion, would give {noise})")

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
                "stddev_random": {k: float(v) for k, v in self.stddev_random.items()},
                "band_sd": {k: float(v) for k, v in self.band_sd.items()},
                "misfit_sd": {k: float(v) for k, v in self.misfit_sd.items()},
                "correlated_lines": int(self.lags),
                "band_checks": [c.to_dict() for c in self.checks],
            })
            if self.extension is not None:
                out["extension"] = self.extension.to_dict()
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


#: Half width [lines] of the local quadratic that takes the smooth misfit out of the scores.
SMOOTH_HALF_WIDTH = 3


def _local_quadratic(nf: int, half: int) -> np.ndarray:
    """Smoother matrix (nf, nf): row k fits a quadratic in the line index to the lines
    ``k - half .. k + half`` (the window shifted inside the band at its ends) and evaluates it at k."""
    S = np.zeros((nf, nf))
    width = min(2 * half + 1, nf)
    for k in range(nf):
        lo = min(max(k - half, 0), nf - width)
        idx = np.arange(lo, lo + width)
        X = np.vander(idx - k, min(3, width), increasing=True).astype(float)
        S[k, idx] = np.linalg.pinv(X)[0]
    return S


def smooth_out(x: np.ndarray, half: int | None = None) -> np.ndarray:
    """``x`` (nf, ...) over the lines minus a local quadratic in the line index over ``2 half + 1``
    lines (the window shifted inside the band at its ends), scaled by ``(1 - S_kk)^-1/2``, the
    smoother's own share: what is independent between lines keeps its variance, a function
    smooth over the window is gone."""
    half = SMOOTH_HALF_WIDTH if half is None else half
    nf = x.shape[0]
    if nf < 2 * half + 2:
        return x
    S = _local_quadratic(nf, half)
    scale = np.sqrt(np.clip(1.0 - np.diag(S), 1e-3, None)).reshape((nf,) + (1,) * (x.ndim - 1))
    return (x - np.tensordot(S, x, axes=1)) / scale


def white_meat(scores: np.ndarray) -> np.ndarray:
    """Each line's share ``e_k e_k^T`` (nf, n, n) of the meat of a sandwich covariance of the
    errors that vary from one experiment to the next: the outer products of the real scores
    (nf, n) with the smooth misfit taken out by :func:`smooth_out`.

    A misfit the model leaves is a smooth function of frequency and the same in every experiment;
    the errors that differ between experiments (noise, the stochastic nonlinear distortion of a
    random-phase multisine) are independent between lines. The latter keep their variance, the
    former is gone.
    """
    e = smooth_out(scores)
    return np.einsum("ki,kj->kij", e, e)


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


def _shift_variance(A_inv: np.ndarray, m: np.ndarray, kept: np.ndarray, line_info) -> np.ndarray:
    """Diagonal of the first-order covariance of ``x_sub - x`` from the random part alone: with
    ``c_k = A_sub^-1 [k kept] - A^-1``, ``sum_k c_k m_k c_k^T`` (internal coordinates)."""
    M, M_sub = m.sum(axis=0), m[kept].sum(axis=0)
    if line_info is None:  # the information shared out like the meat
        A_sub = np.linalg.pinv(A_inv) @ np.linalg.pinv(M) @ M_sub
    else:
        A_sub = line_info[kept].sum(axis=0)
    B = np.linalg.pinv(A_sub)
    C = B @ M_sub @ B - B @ M_sub @ A_inv - A_inv @ M_sub @ B + A_inv @ M @ A_inv
    return np.diag(C)


def extension_pull(J: np.ndarray, r: np.ndarray, A_inv: np.ndarray, E: np.ndarray) -> tuple:
    """First-order effect on a fit at its optimum of adding terms whose residual derivatives are
    the columns of ``E`` (nr, q).

    ``J`` (nr, n) and ``r`` (nr,) are the fit's whitened, real-stacked Jacobian and residuals
    (``J^T r = 0``), ``A_inv = (J^T J)^-1``. The extended least squares, linearized, gives the
    terms ``gamma = -G b`` with ``b = E^T r`` and ``G = (E^T (I - J A^-1 J^T) E)^-1``, and the
    parameters shift by ``delta = A^-1 J^T E G b``. Returns ``(gain, delta, var)``: the cost the
    terms take out, ``b^T G b``; ``delta``; and the diagonal of ``A^-1 J^T E G E^T J A^-1``, the
    variance of ``delta`` for errors of unit variance (Hausman's: the extended fit's variance less
    the fit's), all in the fit's internal coordinates.
    """
    E = np.asarray(E, dtype=float).reshape(len(r), -1)
    JtE = J.T @ E
    M_E = E.T @ E - JtE.T @ A_inv @ JtE
    G = np.linalg.pinv(M_E)
    b = E.T @ r
    H = A_inv @ JtE @ G
    return float(b @ G @ b), H @ b, np.einsum("ij,jk,ik->i", H, M_E, H)


def _relative(values: dict, stddev: dict) -> dict:
    return {n: 100.0 * stddev[n] / abs(values[n]) for n in ("J_M", "J_L", "K") if stddev.get(n, 0) > 0 and values[n]}


def _estimates(values: dict, stddev: dict) -> dict:
    return {n: float(values[n]) for n in _relative(values, stddev)}


def pick_extension(extensions, jac: np.ndarray, residual: np.ndarray, A_inv: np.ndarray, excess_total: float):
    """Of the candidate extensions ``(label, E)``, the one that takes out the most cost (first
    order, :func:`extension_pull`), as ``(label, share, E, delta, var)`` with ``share`` its part
    of ``excess_total`` (the excess cost in the residuals' units); None without candidates."""
    best = None
    for label, E in extensions:
        gain, delta, var = extension_pull(jac, residual, A_inv, E)
        if best is None or gain > best[1]:
            best = (label, gain, E, delta, var)
    if best is None:
        return None
    label, gain, E, delta, var = best
    return label, (min(gain / excess_total, 1.0) if excess_total > 0 else 0.0), E, delta, var


def extended_residual(jac: np.ndarray, residual: np.ndarray, E: np.ndarray) -> np.ndarray:
    """The residuals of the fit extended by the terms ``E``, to first order: ``residual`` less its
    projection on the columns of ``jac`` and ``E``."""
    JE = np.hstack([jac, np.asarray(E, dtype=float).reshape(len(residual), -1)])
    coef = np.linalg.lstsq(JE, residual, rcond=None)[0]
    return residual - JE @ coef


def _extension(picked, A_inv, *, cov_x, names, to_si) -> Extension | None:
    """The picked extension as an :class:`Extension`. Its shift counts like a refit's: only beyond
    1.96 times the stddev the random part gives it (the Hausman variance scaled, per parameter, as
    the random part scales the fit's own), and only when the term explains
    :data:`EXTENSION_SHARE` of the excess cost."""
    if picked is None:
        return None
    label, share, _E, delta, var = picked
    scale = np.diag(cov_x) / np.maximum(np.diag(A_inv), 1e-300)  # random part over the fit's own variance
    shift, noise_sd, excess_sd = {}, {}, {}
    for i, n in enumerate(names):
        d, v = float(delta[i] * to_si[i]), max(float(var[i] * scale[i]), 0.0) * to_si[i] ** 2
        shift[n], noise_sd[n] = d, math.sqrt(v)
        excess_sd[n] = math.sqrt(d * d - v) if share >= EXTENSION_SHARE and d * d > SIGNIFICANT_Z2 * v else 0.0
    return Extension(label, share, shift, noise_sd, excess_sd)


def assess(values: dict, names: tuple, stddev: dict, *, adequate: bool, normalized_cost: float, f: np.ndarray,
           excess: np.ndarray, A_inv: np.ndarray, scores: np.ndarray, to_si: np.ndarray, refits=(),
           random_scores: np.ndarray | None = None, line_info: np.ndarray | None = None,
           extension=None):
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
    random_scores : ndarray (nf, n), optional
        The lines' scores from the residuals with the smooth misfit taken out (:func:`smooth_out`
        of each output's residuals over the lines before the Jacobian weighs them: a misfit smooth
        in frequency can give scores that are not, where the Jacobian turns at a mode). The random
        part is the smaller of the covariance from these and from :func:`white_meat` of ``scores``.
    line_info : ndarray (nf, n, n), optional
        Each line's share ``J_k^T J_k`` of the information ``A`` (for the random part of a refit's
        shift); None: ``A`` shared out in proportion to the random part's meat.
    refits : iterable of (label, callable)
        Band-sensitivity refits; each callable returns ``(band_hz, values, stddev)`` or raises, or
        ``(band_hz, values, stddev, kept)`` with the mask (nf,) of the lines the refit kept.
    extension : tuple, optional
        The extension that explains most of the misfit, from :func:`pick_extension`; when it is used
        (:data:`EXTENSION_SHARE`), ``scores`` and ``random_scores`` should be those of the extended
        fit's residuals (:func:`extended_residual`), from which less misfit leaks into the random part.

    Returns
    -------
    (stddev, cov or None, Uncertainty): the stddevs to report (SI, all of ``stddev``'s names),
    the covariance of ``names`` in SI (None: keep the fit's) and the account.
    """
    ratio_cost = math.sqrt(max(normalized_cost, 0.0))
    if adequate:
        u = Uncertainty("noise", "the residual test finds the model adequate: the residuals are noise",
                        ratio_cost, stddev_noise=dict(stddev), relative_percent=_relative(values, stddev),
                        estimates=_estimates(values, stddev))
        return dict(stddev), None, u
    lags = hac_lags(scores)
    # the misfit taken out of the scores, or of the residuals before the Jacobian weighs them:
    # each leaves some of it in where the other does not (the Jacobian turns at a mode, the
    # misfit turns at a mode); both hold the random part, so the smaller is taken
    m = white_meat(scores)
    if random_scores is not None:
        m_r = np.einsum("ki,kj->kij", random_scores, random_scores)
        d_s, d_r = (np.diag(A_inv @ x.sum(axis=0) @ A_inv) for x in (m, m_r))
        if np.mean(np.log(np.maximum(d_r, 1e-300) / np.maximum(d_s, 1e-300))) < 0:
            m = m_r
    M = m.sum(axis=0)
    cov = A_inv @ M @ A_inv
    cov = 0.5 * (cov + cov.T) * np.outer(to_si, to_si)
    sd_w = {n: math.sqrt(max(cov[i, i], 0.0)) for i, n in enumerate(names)}
    checks, parts = [], {n: [] for n in names}
    for label, refit in refits:
        try:
            band, v_sub, sd_sub, *mask = refit()
        except Exception as exc:  # noqa: BLE001 - a failed refit is reported, it does not stop the fit
            from .errors import ConvergenceError, InputError

            if not isinstance(exc, (ConvergenceError, InputError, np.linalg.LinAlgError)):
                raise
            checks.append(BandCheck(label, (), error=str(exc)))
            continue
        kept = mask[0] if mask else (f >= band[0] * (1 - 1e-9)) & (f <= band[1] * (1 + 1e-9))
        dvar = _shift_variance(A_inv, m, kept, line_info) * to_si**2
        excess_sd, noise_sd = {}, {}
        for i, n in enumerate(names):
            if n not in v_sub:
                continue
            dv = max(float(dvar[i]), 0.0)  # the shift's variance for a model without error
            shift2 = (v_sub[n] - values[n]) ** 2
            noise_sd[n] = math.sqrt(dv)
            # only a shift the random part cannot explain (|z| > 1.96) counts: the excess of a shift
            # that is mostly noise is noise too, and adding it inflates the stddev of every fit
            e2 = shift2 - dv if shift2 > SIGNIFICANT_Z2 * dv else 0.0
            # under a misfit that moves the estimates like noise does, the full band's error is the
            # refit's excess scaled by sd^2 / dv; never more than the excess itself
            t = min(1.0, sd_w[n] ** 2 / dv) if dv > 0 else 1.0
            parts[n].append(e2 * t)
            excess_sd[n] = math.sqrt(max(e2, 0.0) * t)
        checks.append(BandCheck(label, tuple(band), {n: v_sub[n] for n in names if n in v_sub},
                                {n: sd_sub[n] for n in names if n in sd_sub}, excess_sd, noise_sd))
    band_sd = {n: math.sqrt(max(sum(v), 0.0)) for n, v in parts.items()}
    ext = _extension(extension, A_inv, cov_x=A_inv @ M @ A_inv, names=names, to_si=to_si)
    ext_sd = ext.excess_sd if ext is not None else {}
    # the band check and the extension measure the same pull, each only in part: the larger counts
    misfit_sd = {n: max(band_sd[n], ext_sd.get(n, 0.0)) for n in names}
    total = {n: math.hypot(sd_w[n], misfit_sd[n]) for n in names}
    out = dict(stddev)
    out.update(total)
    sd_cov = np.sqrt(np.maximum(np.diag(cov), 1e-300))
    corr = cov / np.outer(sd_cov, sd_cov)
    sd_new = np.array([total[n] for n in names])
    cov_total = corr * np.outer(sd_new, sd_new)
    reason = ("the residual test fails (residuals above the noise or correlated between lines): the model "
              "leaves something out. The stddevs add what varies between experiments (from the residuals' "
              "differences between neighbouring lines, which a smooth misfit does not enter) and what the "
              "misfit does to the estimates (from refits with the band's ends left out, and from the shift "
              "when the model is extended by the term that explains most of the misfit)")
    u = Uncertainty("model-error", reason, ratio_cost, misfit_ranges(f, excess), stddev_noise=dict(stddev),
                    stddev_random=sd_w, band_sd=band_sd, extension=ext, misfit_sd=misfit_sd, lags=lags,
                    checks=tuple(checks),
                    relative_percent=_relative(values, out), estimates=_estimates(values, out))
    return out, cov_total, u
