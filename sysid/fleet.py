"""Fleet analysis of a batch's results table: drift over the dates and outlier joints.

Joints are keyed by the sidecars' ``robot`` and ``joint``; a joint type is a ``joint`` value (the
same axis of every robot). For each joint type and parameter:

- **drift**: the common linear trend over the dates, fitted within joints (each joint its own
  level, one slope for the type: ordinary least squares on the values minus their joint's means,
  so that the spread between joints does not enter the slope), in units per year and relative
  to the fleet's level (the mean level of the joints that are not outliers);
- **outliers**: each joint's level (its mean after removing the trend, at the reference date, the
  first date) against the other joints of its type, by the generalized extreme Studentized
  deviate test (Rosner 1983; family-wise false-alarm rate ``OUTLIER_ALPHA`` per joint type and
  parameter, valid for the few joints of a small fleet where a median and MAD are not). A joint
  the test singles out is flagged when it lies outside the fleet's band (the test's critical
  value times the spread of the other joints) by more than ``OUTLIER_Z`` times its own standard
  uncertainty ``u`` (from the fits' standard deviations of its logs): a joint whose distance the
  measurement's own noise could explain is not flagged.

Only rows with status ok enter. Pure computation: the table in, frozen dataclasses out.
"""

from __future__ import annotations

import datetime as _dt
import math
from dataclasses import asdict, dataclass

import numpy as np
import pandas as pd

__all__ = ["FLEET_PARAMETERS", "OUTLIER_ALPHA", "OUTLIER_Z", "esd_outliers", "Drift", "JointCheck", "FleetAnalysis", "analyse_fleet",
           "decimal_year"]

#: Parameters the fleet analysis follows: the stiffness and the friction (viscous and Coulomb).
FLEET_PARAMETERS = ("K", "D_M", "D_L", "coulomb_m", "coulomb_l")

#: Family-wise false-alarm probability of the outlier test, per joint type and parameter.
OUTLIER_ALPHA = 0.01
#: A joint is flagged when outside the fleet's band by more than this many of its own standard uncertainties.
OUTLIER_Z = 2.0

#: Fewest joints of a type for a spread (and so outlier flags).
MIN_JOINTS = 5


def decimal_year(value) -> float:
    """A date (``datetime.date`` or ISO text ``YYYY-MM-DD``) as a decimal year; NaN when absent or unreadable."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return math.nan
    if isinstance(value, str):
        try:
            value = _dt.date.fromisoformat(value.strip()[:10])
        except ValueError:
            return math.nan
    if isinstance(value, _dt.datetime):
        value = value.date()
    start = _dt.date(value.year, 1, 1)
    days = (_dt.date(value.year + 1, 1, 1) - start).days
    return value.year + (value - start).days / days


@dataclass(frozen=True)
class Drift:
    """The trend of one parameter over the dates for one joint type.

    Attributes
    ----------
    joint : str
        Joint type.
    parameter : str
    level : float
        The fleet's level at the reference date (parameter units): the mean of the joints the
        outlier test did not single out (the median when the type has too few joints for the test).
    slope, slope_sd : float
        Change per year and its standard deviation (parameter units per year); NaN without dates.
    relative, relative_sd : float
        ``slope / level`` and its standard deviation [1/year].
    joints, logs : int
        Joints and logs behind it.
    """

    joint: str
    parameter: str
    level: float
    slope: float
    slope_sd: float
    relative: float
    relative_sd: float
    joints: int
    logs: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class JointCheck:
    """One joint's parameter against its type's fleet.

    Attributes
    ----------
    robot, joint : str
    parameter : str
    level, level_sd : float
        The joint's level at the reference date (trend removed) and its standard uncertainty.
    centre, spread : float
        Mean and standard deviation of the levels of the type's joints the test did not single
        out (the fleet's normal joints).
    deviation : float
        ``(level - centre) / spread`` (NaN when the type has too few joints).
    band : float
        Half-width of the fleet's band in units of ``spread`` (the test's critical value).
    excess : float
        ``(|level - centre| - band spread) / level_sd``: how far outside the fleet's band in units of
        its own uncertainty (flagged above ``OUTLIER_Z`` when the test singles the joint out).
    flagged : bool
    logs : int
    """

    robot: str
    joint: str
    parameter: str
    level: float
    level_sd: float
    centre: float
    spread: float
    deviation: float
    band: float
    excess: float
    flagged: bool
    logs: int

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class FleetAnalysis:
    """Result of :func:`analyse_fleet`.

    Attributes
    ----------
    rows : pandas.DataFrame
        The ok rows with ``robot``, ``joint`` filled (the file name where a sidecar gave none) and
        ``year`` (decimal year of ``date``, NaN without).
    errors : pandas.DataFrame
        The rows with status error.
    reference_year : float
        The first date (decimal year); the levels refer to it (NaN without dates).
    drifts : tuple of Drift
    checks : tuple of JointCheck
    parameters : tuple of str
        The parameters analysed (those the table has values of).
    """

    rows: pd.DataFrame
    errors: pd.DataFrame
    reference_year: float
    drifts: tuple
    checks: tuple
    parameters: tuple

    @property
    def outliers(self) -> tuple:
        """The flagged checks."""
        return tuple(c for c in self.checks if c.flagged)

    def drift(self, joint: str, parameter: str) -> Drift | None:
        for d in self.drifts:
            if d.joint == joint and d.parameter == parameter:
                return d
        return None

    def joint_types(self) -> list[str]:
        return sorted({str(j) for j in self.rows["joint"]}, key=_natural)

    def to_dict(self) -> dict:
        return {"reference_year": self.reference_year, "logs": int(len(self.rows)), "errors": int(len(self.errors)),
                "drifts": [d.to_dict() for d in self.drifts], "outliers": [c.to_dict() for c in self.outliers],
                "checks": [c.to_dict() for c in self.checks]}


def _natural(text: str):
    """Sort key that puts joint 2 before joint 10."""
    return (0, int(text), "") if str(text).isdigit() else (1, 0, str(text))


def esd_outliers(x: np.ndarray, alpha: float = OUTLIER_ALPHA, max_outliers: int | None = None) -> tuple[list, float]:
    """Generalized ESD test (Rosner 1983): indices of the outliers of ``x`` and the last critical value.

    Up to ``max_outliers`` (default a third of the sample) extreme values are removed one by one;
    the number of outliers is the largest ``i`` whose statistic ``max |x - mean| / sd`` over the
    remaining values exceeds its critical value ``lambda_i`` (Student t quantiles).

    Returns
    -------
    outliers : list of int
        Indices into ``x``.
    critical : float
        ``lambda`` of the first step not rejected: the band, in standard deviations of the
        remaining values, outside of which a further value would have been an outlier.
    """
    from scipy import stats

    x = np.asarray(x, dtype=float)
    n = len(x)
    r_max = max(n // 3, 1) if max_outliers is None else int(max_outliers)
    idx = list(range(n))
    removed, found, lambdas = [], 0, []
    for i in range(1, r_max + 1):
        m = n - i + 1  # values remaining before this step
        if m < 3:
            break
        vals = x[idx]
        sd = float(np.std(vals, ddof=1))
        j = int(np.argmax(np.abs(vals - vals.mean())))
        stat = abs(vals[j] - vals.mean()) / sd if sd > 0 else 0.0
        p = 1.0 - alpha / (2.0 * m)
        t = float(stats.t.ppf(p, m - 2))
        lam = (m - 1) * t / math.sqrt((m - 2 + t * t) * m)
        lambdas.append(lam)
        if stat > lam:
            found = i
        removed.append(idx.pop(j))
    critical = lambdas[found] if found < len(lambdas) else (lambdas[-1] if lambdas else math.nan)
    return removed[:found], float(critical)


def _within_slope(years: np.ndarray, values: np.ndarray, groups: np.ndarray) -> tuple[float, float]:
    """One slope for all groups, each with its own intercept (least squares on the group-demeaned
    data; a few lines of numpy rather than a dummy-variable design); NaN where not determined."""
    t_dm, y_dm = years.copy(), values.copy()
    n_groups = 0
    for g in np.unique(groups):
        m = groups == g
        t_dm[m] -= years[m].mean()
        y_dm[m] -= values[m].mean()
        n_groups += 1
    sxx = float(t_dm @ t_dm)
    dof = len(values) - n_groups - 1
    if sxx <= 0 or not np.isfinite(sxx):
        return math.nan, math.nan
    slope = float(t_dm @ y_dm) / sxx
    if dof < 1:
        return slope, math.nan
    resid = y_dm - slope * t_dm
    return slope, math.sqrt(float(resid @ resid) / dof / sxx)


def analyse_fleet(table: pd.DataFrame, parameters=FLEET_PARAMETERS) -> FleetAnalysis:
    """Drift per joint type and parameter, and each joint's check against its type's fleet.

    Parameters
    ----------
    table : pandas.DataFrame
        A batch's results table (:data:`sysid.batch.COLUMNS`).
    parameters : sequence of str
        Columns to analyse (each with its ``_sd`` column); those without any value are left out.
    """
    ok = table[table["status"] == "ok"].copy()
    errors = table[table["status"] != "ok"].copy()
    ok["robot"] = [r if isinstance(r, str) and r else f for r, f in zip(ok["robot"], ok["file"])]
    ok["joint"] = [str(j) if isinstance(j, str) and j else "-" for j in ok["joint"]]
    ok["year"] = [decimal_year(d) for d in ok["date"]]
    ok = ok.reset_index(drop=True)
    years = ok["year"].to_numpy(dtype=float)
    ref = float(np.nanmin(years)) if np.isfinite(years).any() else math.nan
    params = tuple(p for p in parameters if p in ok.columns and np.isfinite(ok[p].to_numpy(dtype=float)).any())
    drifts, checks = [], []
    for jt in sorted(set(ok["joint"]), key=_natural):
        sub = ok[ok["joint"] == jt]
        for p in params:
            part = sub[np.isfinite(sub[p].to_numpy(dtype=float))]
            if part.empty:
                continue
            x = part[p].to_numpy(dtype=float)
            sd = part[f"{p}_sd"].to_numpy(dtype=float)
            t = part["year"].to_numpy(dtype=float)
            robots = part["robot"].to_numpy()
            dated = np.isfinite(t)
            slope, slope_sd = (_within_slope(t[dated] - ref, x[dated], robots[dated]) if dated.sum() > 1
                               else (math.nan, math.nan))
            trend = 0.0 if not np.isfinite(slope) else slope
            detrended = x - trend * np.where(dated, t - ref, 0.0)
            names = sorted(set(robots), key=_natural)
            levels = np.array([detrended[robots == r].mean() for r in names])
            level_sd = np.array([math.sqrt(np.nanmean(sd[robots == r] ** 2) / (robots == r).sum()) for r in names])
            enough = len(names) >= MIN_JOINTS
            suspects, band = esd_outliers(levels) if enough else ([], math.nan)
            normal = np.setdiff1d(np.arange(len(levels)), suspects)
            centre = float(np.mean(levels[normal])) if enough else float(np.median(levels))
            spread = float(np.std(levels[normal], ddof=1)) if enough else math.nan
            drifts.append(Drift(jt, p, centre, slope, slope_sd, slope / centre if centre else math.nan,
                                slope_sd / abs(centre) if centre else math.nan, len(names), len(part)))
            for k, (r, lv, lsd) in enumerate(zip(names, levels, level_sd)):
                dev = (lv - centre) / spread if spread > 0 else math.nan
                outside = abs(lv - centre) - band * spread if enough else math.nan
                excess = outside / lsd if lsd > 0 else (math.inf if outside > 0 else -math.inf)
                flagged = bool(k in suspects and excess > OUTLIER_Z)
                checks.append(JointCheck(str(r), jt, p, float(lv), float(lsd), centre, spread, float(dev),
                                         float(band), float(excess), flagged, int((robots == r).sum())))
    return FleetAnalysis(rows=ok, errors=errors.reset_index(drop=True), reference_year=ref, drifts=tuple(drifts),
                         checks=tuple(checks), parameters=params)
