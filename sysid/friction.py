"""Friction from the logs: velocity estimates, Coulomb crossings, Stribeck shapes and the regression.

The friction signals a fit models: the velocity from the angle (central or fourth-order
difference, :func:`sample_velocity`), the crossings of zero velocity with the friction's kink
(:class:`Kink`), the sample means of ``sign(omega)`` and of Stribeck shapes over each sample's
interval (:func:`sign_triangle_mean`, :func:`triangle_mean`); and the regression of Coulomb (and
Stribeck) friction on the period-averaged motor and load equations (:func:`friction_estimate`,
:class:`CoulombEstimate`). Velocities [rad/s], torques [N m].
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from dataclasses import replace as _replace

import numpy as np

from .frf_data import FRFData
from .model import TwoMassParams

__all__ = [
    "CoulombEstimate",
    "friction_estimate",
]


# --------------------------------------------------------------------------- friction
#: Stribeck velocities tried, relative to the velocity rms (the profile of the friction regression).
STRIBECK_GRID = (0.003, 0.01, 0.03, 0.1, 0.3, 1.0)
#: t-value a Stribeck term needs to be kept (a scan over the grid: well beyond chance).
STRIBECK_T = 5.0
#: Velocity (in Stribeck velocities) above which the Stribeck shape counts as zero (``exp(-49)``).
STRIBECK_SUPPORT = 7.0


@dataclass(frozen=True)
class CoulombEstimate:
    """Friction on one side estimated from a periodic log, and its use.

    The friction torque is ``F(omega) = (F_c + dF exp(-(omega / v_s)^2)) sign(omega)``: Coulomb
    ``F_c`` and, when the data call for it, a Stribeck term of height ``dF`` (static friction
    ``F_c + dF``) and velocity ``v_s``.

    Attributes
    ----------
    coulomb : float
        Coulomb friction torque F_c [N m].
    stddev : float
        Its standard deviation [N m] (least squares, residual-based).
    sigma_omega : float
        Standard deviation of the velocity during the excitation [rad/s].
    d_equivalent : float
        Damping a linear fit attributes to this friction [N m s/rad], the Bussgang gain
        ``E[F'(omega)]`` for a Gaussian velocity: ``F_c sqrt(2/pi) / sigma`` for the Coulomb part
        and ``dF sqrt(2/pi) v_s^2 / (sigma (2 sigma^2 + v_s^2))`` for the Stribeck part.
    compensated : bool
        Whether the friction is in the fit's model (:class:`TorqueTerm`: ``-P_M H`` for the motor
        side, ``G_dL H`` for the load side, ``H`` the measured FRF of ``F(omega)``).
    side : str
        ``"motor"`` or ``"load"``.
    stribeck, stribeck_stddev : float
        ``dF`` and its standard deviation [N m] (0 without a Stribeck term).
    stribeck_velocity : float
        ``v_s`` [rad/s] (0 without a Stribeck term).
    stribeck_velocity_stddev : float
        Its standard deviation [rad/s] when fitted in the FRF fit (0 on the regression's grid).
    d_stddev : float
        Standard deviation of ``d_equivalent`` from the friction parameters' covariance: what an
        error in the modelled friction leaves as damping in the FRF.
    coef_cov : ndarray
        Covariance of ``(F_c, dF)`` (of ``(F_c,)`` without a Stribeck term).
    """

    coulomb: float
    stddev: float
    sigma_omega: float
    d_equivalent: float
    compensated: bool
    side: str = "motor"
    stribeck: float = 0.0
    stribeck_stddev: float = 0.0
    stribeck_velocity: float = 0.0
    d_stddev: float = 0.0
    stribeck_velocity_stddev: float = 0.0
    coef_cov: np.ndarray | None = None

    def basis(self, omega: np.ndarray) -> np.ndarray:
        """The friction's basis signals (n, nb): ``sign``, then the Stribeck shape when kept."""
        omega = np.asarray(omega, dtype=float)
        cols = [np.sign(omega)]
        if self.stribeck_velocity > 0:
            cols.append(np.sign(omega) * np.exp(-((omega / self.stribeck_velocity) ** 2)))
        return np.column_stack(cols)

    @property
    def coefficients(self) -> np.ndarray:
        """``(F_c,)`` or ``(F_c, dF)``: the coefficients of :meth:`basis`."""
        return np.array([self.coulomb, self.stribeck][: 2 if self.stribeck_velocity > 0 else 1])

    @property
    def names(self) -> tuple:
        """Parameter names of the coefficients in a fit: ``coulomb_m``, ``stribeck_m`` (``_l`` on the load)."""
        k = "m" if self.side == "motor" else "l"
        return (f"coulomb_{k}", f"stribeck_{k}")[: len(self.coefficients)]

    def torque(self, omega: np.ndarray) -> np.ndarray:
        """``F(omega)`` [N m]."""
        omega = np.asarray(omega, dtype=float)
        level = self.coulomb
        if self.stribeck_velocity > 0:
            level = level + self.stribeck * np.exp(-((omega / self.stribeck_velocity) ** 2))
        return level * np.sign(omega)

    @property
    def significant(self) -> bool:
        """Worth modelling: Coulomb above 3 stddev, or a Stribeck term (kept only when significant)."""
        return self.coulomb > 3 * self.stddev or self.stribeck_velocity > 0

    def as_table(self) -> dict:
        k = "m" if self.side == "motor" else "l"
        table = {
            "model": f"{'stribeck' if self.stribeck_velocity > 0 else 'coulomb'}-{self.side}",
            f"coulomb_{k}": float(self.coulomb),
            f"coulomb_{k}_stddev": float(self.stddev),
            f"sigma_omega_{k}": float(self.sigma_omega),
            "d_equivalent": float(self.d_equivalent),
            "d_equivalent_stddev": float(self.d_stddev),
            "compensated": bool(self.compensated),
        }
        if self.stribeck_velocity > 0:
            table[f"stribeck_{k}"] = float(self.stribeck)
            table[f"stribeck_{k}_stddev"] = float(self.stribeck_stddev)
            table[f"stribeck_velocity_{k}"] = float(self.stribeck_velocity)
            table[f"stribeck_velocity_{k}_stddev"] = float(self.stribeck_velocity_stddev)
        return table


def _periodic_average(x: np.ndarray, start: int, n_per: int, first: int, last: int) -> np.ndarray:
    """Mean over periods ``first..last-1`` from sample ``start``, along the last axis."""
    seg = x[..., start + first * n_per : start + last * n_per]
    return seg.reshape(*x.shape[:-1], last - first, n_per).mean(axis=-2)


def _fft_derivative(x: np.ndarray, dt: float, order: int) -> np.ndarray:
    n = len(x)
    X = np.fft.rfft(x)
    w = 2 * np.pi * np.fft.rfftfreq(n, dt)
    D = (1j * w) ** order
    if n % 2 == 0:
        D[-1] = 0.0
    return np.fft.irfft(X * D, n)


def _actuate(x: np.ndarray, delay: float, lag: float, dt: float) -> np.ndarray:
    """A periodic signal through the actuator ``exp(-s delay) / (1 + s lag)`` (exact for periodic
    signals: DFT of the period)."""
    n = len(x)
    s = 2j * np.pi * np.fft.rfftfreq(n, dt)
    X = np.fft.rfft(x) * np.exp(-s * delay) / (1.0 + s * lag)
    if n % 2 == 0:
        X[-1] = X[-1].real
    return np.fft.irfft(X, n)


@dataclass(frozen=True)
class _Periods:
    """One realization's period averages for the friction regression."""

    omega: np.ndarray  # period-averaged velocity (n_per,)
    X: np.ndarray  # DFT bins 1..kmax of [alpha, omega]
    Y: np.ndarray  # DFT bins of the equation's left side
    kmax: int


def friction_skipped(logs) -> list:
    """Why the friction regression (:func:`friction_estimate`) cannot use each log: a reason, or ""."""
    out = []
    for log in logs:
        exc = log.table("excitation")
        if not log.has("tau_s"):
            out.append("no tau_s in the log (the regression needs the joint torque sensor)")
        elif not isinstance(exc.get("samples_per_period"), int):
            out.append("no [excitation] samples_per_period in the sidecar (it needs the declared period)")
        elif exc.get("signal", "tau_m") != "tau_m":
            out.append("the excitation is in r (closed loop); the regression needs it in tau_m")
        else:
            periods = int(exc.get("periods", len(log.data) // exc["samples_per_period"]))
            trans = exc.get("transient_periods", 1)
            trans = max(trans) if isinstance(trans, (list, tuple)) and trans else trans
            out.append("fewer than 3 steady periods per realization" if periods - int(trans) < 3 else "")
    return out


def _friction_periods(log, R: float, delay: float, f_max: float | None, side: str, lag: float = 0.0,
                      transient=None):
    """Per realization of a periodic log: :class:`_Periods`, or []; ``transient`` the periods to
    drop per realization (default the sidecar's)."""
    angle = "theta_m" if side == "motor" else "theta_l"
    if not log.has("tau_m", "tau_s", angle):
        return []
    exc = log.table("excitation")
    n_per = exc.get("samples_per_period")
    if not isinstance(n_per, int) or exc.get("signal", "tau_m") != "tau_m":
        return []
    periods = int(exc.get("periods", len(log.data) // n_per))
    starts = exc.get("start_samples", [0])
    given = exc.get("transient_periods", 1) if transient is None else transient
    given = list(given) if isinstance(given, (list, tuple)) else [given] * len(starts)
    dt = float(log.dt)
    f_max = 0.1 / dt if f_max is None else float(f_max)
    kmax = max(2, min(n_per // 2 - 1, int(f_max * n_per * dt)))
    tm, ts, th = log.signal("tau_m"), log.signal("tau_s"), log.signal(angle)
    out = []
    for s0, trans in zip(starts, given):
        s0, trans = int(s0), int(trans)
        if s0 + periods * n_per > len(th) or periods - trans < 3:
            continue
        a = _periodic_average(th, s0, n_per, trans, periods - 1)
        b = _periodic_average(th, s0, n_per, trans + 1, periods)  # one period later
        v0 = float(np.mean(b - a)) / (n_per * dt)  # drift velocity
        per = _periodic_average(th, s0, n_per, trans, periods) - v0 * np.arange(n_per) * dt
        omega = _fft_derivative(per, dt, 1) + v0
        alpha = _fft_derivative(per, dt, 2)
        um = _actuate(_periodic_average(tm, s0, n_per, trans, periods), delay, lag, dt)
        us = _periodic_average(ts, s0, n_per, trans, periods)
        y = um - us / R if side == "motor" else us
        X = np.fft.rfft(np.column_stack([alpha, omega, y]), axis=0)[1 : kmax + 1] / n_per  # no DC: offsets
        out.append(_Periods(omega, X[:, :2], X[:, 2], kmax))
    return out


#: Points per sample interval at which friction signals are evaluated and averaged.
SUBSAMPLES = 8


def angle_quantum(theta: np.ndarray, n: int = 20000) -> float:
    """The logged angle's resolution [rad]: the smallest step between its distinct values (of
    the first ``n`` samples; steps below 1e-12 of the largest angle are rounding), the encoder's
    quantum for a quantized angle, about 0 for an unquantized one."""
    x = np.asarray(theta, dtype=float)[:n]
    d = np.diff(np.unique(x))
    d = d[d > 1e-12 * max(float(np.max(np.abs(x))) if len(x) else 0.0, 1e-300)]
    return float(np.min(d)) if len(d) else 0.0


def sample_velocity(theta: np.ndarray, dt: float, f_max: float | None = None) -> np.ndarray:
    """Velocity at the samples from a logged angle, for the friction signals.

    Where the velocity crosses zero decides the friction's pattern. The central difference
    attenuates a component at ``f`` by ``sin(w dt) / (w dt)``, about ``(w dt)^2 / 6``: 3.7 % at
    150 Hz and 2 kHz, which shifted the crossings and left J_M and D_M of a noise-free cobot bench
    0.0045 % and 0.39 % high. The fourth-order difference ``(-x[k+2] + 8 x[k+1] - 8 x[k-1] +
    x[k-2]) / (12 dt)`` (0.4 % there; second order at the two ends) leaves what the true
    velocity leaves (0.003 %, 0.2 %), but its noise from the angle's quantum ``q`` is larger: the
    two add ``0.18 q / dt`` in quadrature (variance ``130/144`` against ``1/2`` of ``q^2 / (12
    dt^2)``). It is used when the central difference's error at the band edge ``f_max`` [Hz],
    ``(w dt)^2 / 6`` times the velocity's rms, exceeds that; otherwise (and without ``f_max``)
    the central difference: on a slow paper bench at 5-10 kHz and 0.05 N m the quantization
    dominates and the fourth-order stencil had put D_M 16 % low instead of 9 %.
    """
    return _sample_velocity(theta, dt, f_max)[0]


_CENTRAL = {-1: -0.5, 1: 0.5}
#: Velocities below this fraction of the kink's slope change (:attr:`Kink.jump`) after the stencil
#: correction are rounding, taken as zero (:func:`friction_velocity`).
_REST_TOL = 1e-10
_FOURTH = {-2: 1 / 12, -1: -8 / 12, 1: 8 / 12, 2: -1 / 12}


def _central_difference(x: np.ndarray) -> np.ndarray:
    """``np.gradient(x)`` (unit spacing, first order at the ends), the same operations written into
    its output: numpy's makes a whole-record temporary on the way."""
    if len(x) < 2:
        return np.gradient(x)  # too short: numpy says so
    om = np.empty_like(x)
    np.subtract(x[2:], x[:-2], out=om[1:-1])
    om[1:-1] /= 2.0
    om[0] = x[1] - x[0]
    om[-1] = x[-1] - x[-2]
    return om


def _sample_velocity(theta: np.ndarray, dt: float, f_max: float | None = None):
    """:func:`sample_velocity` and its stencil (offset -> weight, times ``1 / dt``)."""
    x = np.asarray(theta, dtype=float)
    om = _central_difference(x)
    om /= dt
    if len(x) < 5 or f_max is None:
        return om, _CENTRAL
    truncation = (2 * math.pi * f_max * dt) ** 2 / 6 * float(np.std(om))
    if truncation <= 0.18 * angle_quantum(x) / dt:
        return om, _CENTRAL
    # (x[:-4] - x[4:] + 8 (x[3:-1] - x[1:-3])) / (12 dt), the same operations a piece at a time
    # into om (its buffers reused: a whole record's temporaries are fresh pages)
    m = len(x) - 4
    for s in range(0, m, PIECE):
        e = min(s + PIECE, m)
        eight = np.subtract(x[s + 3 : e + 3], x[s + 1 : e + 1])
        eight *= 8.0
        fourth = np.subtract(x[s:e], x[s + 4 : e + 4], out=om[s + 2 : e + 2])
        fourth += eight
        fourth /= 12.0 * dt
    return om, _FOURTH


def friction_velocity(theta: np.ndarray, dt: float, f_max: float | None = None, kink: "Kink | None" = None) -> np.ndarray:
    """:func:`sample_velocity` with the stencil's error at the friction's kinks removed.

    Where the velocity crosses zero the friction flips, and the velocity has the friction's
    V-shaped part ``+-V(t - t_c)`` (:class:`Kink`); a difference stencil (weights ``w_j``) across
    it errs by ``+-(sum_j w_j Theta(i + j - t_c) - V(i - t_c))`` at sample ``i``, ``Theta`` the
    integral of ``V``, which moves the crossings: on the noise-free cobot bench J_M came out
    0.0009 % high with the plain stencil and 0.0001 % with the true velocity. The crossings and
    the correction are iterated twice (the error falls about ten times per pass).
    """
    om0, stencil = _sample_velocity(theta, dt, f_max)
    if kink is None or len(om0) < 5:
        return om0
    om = om0
    offsets = np.array(list(stencil), dtype=float)
    weights = np.array([stencil[j] for j in stencil])
    reach = int(np.max(np.abs(offsets))) + 2  # the Stribeck part of V is curved a little further
    corr, out = np.empty_like(om0), np.empty_like(om0)  # reused by both passes (no fresh pages)
    for _ in range(2):
        k, xc, sv, a, _ = _crossings(om, kink)
        tc = k + xc
        corr.fill(0.0)
        for i0 in range(1 - reach, reach + 1):
            i = k + i0
            ok = (i >= reach) & (i < len(om) - reach)
            u = i[:, None] + offsets[None, :] - tc[:, None]
            err = sv * (kink.theta(u, a[:, None]) @ weights - kink.v(i - tc, a))
            np.add.at(corr, i[ok], err[ok])
        om = np.subtract(om0, corr, out=out)
        # a sample the stencil saw at rest (an angle that did not change, om0 = 0) keeps its zero
        # where the correction is rounding alone (a Coulomb kink's one-sided stencils are exact
        # for its quadratic, so their error is zero but for ~1e-16 of the kink): otherwise its
        # sign, and with it the friction's basis there, would follow the rounding of the kink's
        # parameters, and a change of 1e-14 in J_M moved the fit by 0.1 stddev
        om[np.abs(om, out=corr) <= _REST_TOL * kink.jump] = 0.0
    return om


def interval_mean(shape, omega: np.ndarray, sub: int = SUBSAMPLES) -> np.ndarray:
    """``shape(omega)`` averaged over each sample interval (``omega`` linear between samples).

    Friction ``F(omega(t))`` acts in continuous time and jumps where the velocity crosses zero,
    between samples. Sampled as ``F(omega_k)`` its spectrum carries the jump train's aliases
    (on the cobot joint ~8 % of the friction's FRF at 150 Hz, 2 kHz); the interval mean is the
    signal through a box filter, whose zeros at the multiples of the sample rate remove them,
    leaving the known in-band factor ``sinc(f / fs)`` (divided out by the callers).
    """
    omega = np.asarray(omega, dtype=float)
    prev = np.concatenate([omega[:1], omega[:-1]])
    nxt = np.concatenate([omega[1:], omega[-1:]])
    out = np.zeros_like(omega)
    for j in range(sub):
        u = (j + 0.5) / sub - 0.5  # offset in samples, in (-0.5, 0.5)
        om = omega + u * (omega - prev) if u < 0 else omega + u * (nxt - omega)
        out += shape(om)
    return out / sub


def _cubic(a, b, c, d):
    """Coefficients ``(c0, c1, c2, c3)`` in ``x`` of the cubic through ``a, b, c, d`` at ``x = -1, 0, 1, 2``."""
    return b, -a / 3 - b / 2 + c - d / 6, a / 2 - b + c / 2, -a / 6 + b / 2 - c / 2 + d / 6


@dataclass(frozen=True)
class Kink:
    """The friction's part of the velocity around a crossing, in units of one sample.

    Where the velocity crosses zero (at ``t_c``) the friction ``F(|omega|)`` flips and the velocity
    gains ``+-V(u)``, ``u = (t - t_c) / dt``, V-shaped: ``V(u) = (dt / J) int_0^|u| F`` with the
    velocity ``omega ~ a s`` through the crossing (``a`` its change per sample), i.e.
    ``coulomb |u| + stribeck (v / a) (sqrt(pi) / 2) erf(a |u| / v)``: the slope changes by
    ``2 F(0) dt / J`` at the crossing and by ``2 F_c dt / J`` a few ``v / a`` later.
    ``coulomb``, ``stribeck`` are ``F_c dt / J`` and ``dF dt / J`` [rad/s per sample], ``velocity``
    ``v_s`` [rad/s].
    """

    coulomb: float
    stribeck: float = 0.0
    velocity: float = 0.0

    @property
    def _curved(self) -> bool:
        return self.stribeck > 0 and self.velocity > 0

    def v(self, u, a):
        """``V(u)`` for slopes ``a`` [rad/s per sample] (broadcast)."""
        au = np.abs(u)
        out = self.coulomb * au
        if self._curved:
            b = np.abs(a) / self.velocity
            out = out + self.stribeck * (math.sqrt(math.pi) / 2) * _erf(b * au) / b
        return out

    def theta(self, u, a):
        """``int_0^u V`` (odd in ``u``)."""
        au = np.abs(u)
        out = self.coulomb * au**2 / 2
        if self._curved:
            b = np.abs(a) / self.velocity
            out = out + self.stribeck * (math.sqrt(math.pi) / 2) / b * (au * _erf(b * au) + (np.exp(-((b * au) ** 2)) - 1) / (b * math.sqrt(math.pi)))
        return np.sign(u) * out

    @property
    def jump(self) -> float:
        """The change of the slope at the crossing, ``2 F(0) dt / J``."""
        return 2.0 * (self.coulomb + max(self.stribeck, 0.0))


def _erf(x):
    """The error function, elementwise (on the few samples around crossings; scipy.special is
    not imported on the fit's path, its import costs more than a fit)."""
    return np.vectorize(math.erf, otypes=[float])(x) if np.ndim(x) else math.erf(float(x))


#: Samples per piece of the whole-record passes of :func:`_intervals` (and of the velocity's
#: stencil): a piece's temporaries are reused from the heap, where a whole record's are fresh pages.
PIECE = 1 << 20


def _intervals(w: np.ndarray, test) -> np.ndarray:
    """``test(w[:-1], w[1:])``, a boolean per interval ``[k, k + 1]``, evaluated a piece at a time."""
    n = len(w) - 1
    if n <= 0:
        return np.zeros(0, dtype=bool)
    return np.concatenate([test(w[s : min(s + PIECE, n)], w[s + 1 : min(s + PIECE, n) + 1]) for s in range(0, n, PIECE)])


def _sign_changes(w: np.ndarray) -> np.ndarray:
    """The intervals ``k`` where ``w[k] * w[k + 1] < 0``."""
    return np.flatnonzero(_intervals(w, lambda a, b: a * b < 0))


def _padded(w: np.ndarray, i: np.ndarray) -> np.ndarray:
    """``w`` at indices ``i`` from -1 to ``len(w)``, the end samples repeated beyond the ends."""
    return w[np.clip(i, 0, len(w) - 1)]


def _crossings(w: np.ndarray, kink: Kink | None):
    """Where the velocity crosses zero between samples. Between samples the velocity is the cubic
    through the four samples around the interval ``[k, k+1]`` (``x`` in [0, 1]), and at a
    crossing the friction's kink is added.

    At a crossing the friction torque flips: the velocity is steeper before the crossing than
    after. Interpolating through it puts the crossing late; on the cobot bench the linear
    interpolation was 0.013 samples late on average (0.025 rms), the cubic 0.009 (0.016). There
    the velocity is modelled as a cubic of its smooth part (the friction's V-shaped part
    :class:`Kink` removed from the four samples) plus that part, the crossing ``x_c`` found by
    Newton on the cubic and iterated with it (0.001 late, 0.004 rms).

    Returns ``(k, xc, sv, a, q)``: the crossing intervals ``k``, the crossings ``xc`` in them,
    the sign ``sv`` of the friction part there (+1 for a downward crossing, scaled down where
    the kink is limited), the velocity's change ``a`` over the interval and the cubic's
    coefficients ``q`` of the smooth part there.
    """
    k = _sign_changes(w)
    win = np.stack([_padded(w, k - 1), w[k], w[k + 1], _padded(w, k + 2)], axis=1)  # samples k-1 .. k+2
    sv = np.sign(w[k])
    a = np.abs(w[k + 1] - w[k])
    x = w[k] / (w[k] - w[k + 1]) if len(k) else np.zeros(0)
    if kink is None or not len(k):
        q = _cubic(*win.T)
        return k, _cubic_root(q, x) if len(k) else x, sv, a, q
    # the friction's part may change the slope by less than the change over the interval, or the
    # motion would turn back (the joint sticks: outside this model); scaled down where it would
    scale = np.minimum(1.0, 0.9 * a / max(kink.jump, 1e-300))
    # start: the kinked line through the two samples, ks x^2 + (w1 - w0 - ks) x + w0 = 0
    ks = sv * kink.jump * scale
    w0, w1 = w[k], w[k + 1]
    qb = w1 - w0 - ks
    disc = np.sqrt(np.maximum(qb * qb - 4.0 * ks * w0, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(ks != 0, (-qb - np.sign(qb) * disc) / (2.0 * np.where(ks != 0, ks, 1.0)), x)
        r2 = np.where(r != 0, w0 / (ks * np.where(r != 0, r, 1.0)), x)  # the other root (Vieta)
    x = np.where((r >= 0) & (r <= 1), r, np.where((r2 >= 0) & (r2 <= 1), r2, x))
    J = np.array([-1.0, 0.0, 1.0, 2.0])
    sv_eff = sv * scale
    for _ in range(3):
        smooth = win - sv_eff[:, None] * kink.v(J[None, :] - x[:, None], a[:, None])
        q = _cubic(*smooth.T)
        x = _cubic_root(q, x)
    return k, x, sv_eff, a, q


def _cubic_root(q, x):
    """Newton on the cubic ``q`` (coefficients) from ``x``, kept in [0, 1]."""
    q0, q1, q2, q3 = q
    for _ in range(4):
        p = q0 + x * (q1 + x * (q2 + x * q3))
        dp = q1 + x * (2 * q2 + 3 * x * q3)
        x = np.clip(x - np.where(dp != 0, p / np.where(dp != 0, dp, 1.0), 0.0), 0.0, 1.0)
    return x


def sign_triangle_mean(omega: np.ndarray, kink: Kink | None = None) -> np.ndarray:
    """``sign(omega(t))`` under the triangle weight ``1 - |t - t_k| / dt`` of the two intervals
    around each sample, exactly, with the crossings of :func:`_crossings`.

    The basis of a torque that acts in continuous time on the motor: the sampled angle of a
    double integrator ``theta'' = s(t)`` obeys exactly ``theta_(k+1) - 2 theta_k + theta_(k-1) =
    dt^2 s_k`` with ``s_k`` this mean, so at a line ``Theta = -S / (w^2 sinc^2(f / fs))``: the
    aliases of the friction's jumps that the motor folds into the sampled angles are accounted for
    (``sinc^2`` divided out by :func:`build_torque_terms`). The box mean of one interval
    (:func:`interval_mean`) is exact only for a single integrator.
    """
    w = np.asarray(omega, dtype=float)
    out = np.sign(w)
    k, x, _, _, _ = _crossings(w, kink)
    sk, sk1 = np.sign(w[k]), np.sign(w[k + 1])  # before the adds below change out there
    # interval [k, k+1] with the crossing at x: weight 1 - x' towards t_k, x' towards t_(k+1);
    # without a crossing each end would get half its own sign (already in ``out``)
    np.add.at(out, k, sk * (x - x**2 / 2) + sk1 * (1 - x) ** 2 / 2 - sk / 2)
    np.add.at(out, k + 1, sk * x**2 / 2 + sk1 * (1 - x**2) / 2 - sk1 / 2)
    return out


#: Intervals per piece in which :func:`triangle_mean` evaluates its shape: the sub-samples of a
#: piece stay in the cache (on a 10-minute log at 10 kHz, about twice as fast as over the whole
#: log at once); the arithmetic per interval is the same.
TRIANGLE_CHUNK = 1 << 17


def triangle_mean(shape, omega: np.ndarray, sub: int = SUBSAMPLES, kink: Kink | None = None,
                  support: float | None = None) -> np.ndarray:
    """``shape(omega(t))`` under the triangle weight of :func:`sign_triangle_mean`, by ``sub``
    sub-samples of each interval on the velocity of :func:`_crossings`. With ``support``,
    ``shape`` is taken as zero where the velocity stays above it in magnitude: only intervals
    with an end below it (or a crossing) are evaluated (a Stribeck shape of velocity ``v`` is
    ``exp(-49)`` at ``7 v``; on a fast motor that is a few % of the intervals). A ``shape`` that
    returns rows (m, len) gives m means (m, n) from one pass; ``shape`` acts elementwise (it is
    evaluated on :data:`TRIANGLE_CHUNK` intervals at a time)."""
    w = np.asarray(omega, dtype=float)
    n = len(w)
    k, xc, sv, a, q = _crossings(w, kink)
    if support is not None:
        near = _intervals(w, lambda a, b: np.minimum(np.abs(a), np.abs(b)) < support)
        near[k] = True
        idx = np.flatnonzero(near)
    else:
        idx = np.arange(n - 1)
    at = np.searchsorted(idx, k)  # the crossing intervals among idx (increasing)
    out = None
    for s in range(0, max(len(idx), 1), TRIANGLE_CHUNK):
        ii = idx[s : s + TRIANGLE_CHUNK]
        c0, c1, c2, c3 = (np.array(v) for v in _cubic(_padded(w, ii - 1), w[ii], w[ii + 1], _padded(w, ii + 2)))
        lo, hi = np.searchsorted(at, [s, s + len(ii)])
        loc = at[lo:hi] - s
        if hi > lo:
            c0[loc], c1[loc], c2[loc], c3[loc] = (c[lo:hi] for c in q)
        left = right = None  # the intervals' shares of their left and right samples
        for j in range(sub):
            x = (j + 0.5) / sub
            v = c0 + x * (c1 + x * (c2 + x * c3))
            if kink is not None and hi > lo:
                v[loc] += sv[lo:hi] * kink.v(x - xc[lo:hi], a[lo:hi])
            v = shape(v)
            if left is None:
                left, right = np.zeros_like(v), np.zeros_like(v)
            left += (1.0 - x) * v
            right += x * v
        if out is None:
            out = np.zeros(left.shape[:-1] + (n,))
        out[..., ii] += left  # ii increasing and unique: plain fancy-index adds
        out[..., ii + 1] += right
    out /= sub
    out[..., 0] *= 2.0  # the end samples have one interval only
    out[..., -1] *= 2.0
    return out


def _shape_bins(parts, shape) -> np.ndarray:
    """DFT bins (1..kmax of each realization, stacked) of ``shape(omega)``, continuous-time
    (interval mean, the hold's sinc divided out)."""
    out = []
    for p in parts:
        X = np.fft.rfft(interval_mean(shape, p.omega))[1 : p.kmax + 1] / len(p.omega)
        out.append(X / np.sinc(np.arange(1, p.kmax + 1) / len(p.omega)))
    return np.concatenate(out)


def _weighted_ls(A: np.ndarray, y: np.ndarray, w: np.ndarray):
    """Complex weighted least squares as a real problem: ``(coef, residual, cost, dof, cov)``."""
    Aw, yw = A * w[:, None], y * w
    Ar, yr = np.vstack([Aw.real, Aw.imag]), np.concatenate([yw.real, yw.imag])
    coef, *_ = np.linalg.lstsq(Ar, yr, rcond=None)
    res = yr - Ar @ coef
    dof = max(len(yr) - Ar.shape[1], 1)
    cost = float(res @ res)
    cov = cost / dof * np.linalg.inv(Ar.T @ Ar)
    return coef, y - A @ coef, cost, dof, cov


def friction_estimate(
    logs, R: float, delay: float = 0.0, f_max=None, side: str = "motor", lag: float = 0.0, transient=None
) -> CoulombEstimate | None:
    """Estimate the friction of one side from periodic multisine logs with a torque sensor.

    On the period average of each realization (transient periods dropped) of every log, the motor
    equation ``A T_M - T_S / R = J_M alpha + D_M omega + F(omega) + c``, ``A = exp(-s delay) /
    (1 + s lag)`` the actuator of the fit (delay and current-loop lag), (or, with
    ``side="load"``, the load equation ``T_S = J_L alpha_L + D_L omega_L + F(omega_L) + c``: open
    loop, no applied load torque) is solved by linear least squares in the frequency domain, on
    the DFT bins up to ``f_max`` [Hz] (default: a tenth of each log's sample rate), where the
    pure-delay picture of actuation and current loop is accurate; ``c`` (sensor offsets) stays in
    the DC bin, left out. ``omega`` and ``alpha`` are exact derivatives of the periodic angle (a
    constant drift velocity kept). ``sign(omega)`` is not proportional to ``omega``; its harmonics
    separate F_c from the viscous damping.

    Weights come from the smoothed residual power of a first pass (the equation error grows with
    frequency: encoder noise in alpha, current-loop lag). A Stribeck term
    ``dF exp(-(omega / v_s)^2) sign(omega)`` is then tried for ``v_s`` on :data:`STRIBECK_GRID`
    times the velocity rms (profile least squares) and kept when the best one has ``dF > 0`` at
    a t-value above :data:`STRIBECK_T`.

    Parameters
    ----------
    logs : Log or sequence of Log
    f_max : float or sequence of float, optional
        Per log.
    transient : sequence, optional
        Per log, the transient periods of each realization (those the FRF dropped); default the
        sidecar's ``transient_periods``.

    Returns
    -------
    CoulombEstimate, or None when no log has ``tau_m``, ``tau_s``, the angle and a periodic
    ``[excitation]`` with ``samples_per_period``.
    """
    logs = [logs] if not isinstance(logs, (list, tuple)) else list(logs)
    f_maxes = list(f_max) if isinstance(f_max, (list, tuple)) else [f_max] * len(logs)
    trans = list(transient) if transient is not None else [None] * len(logs)
    parts = [p for lg, fm, tr in zip(logs, f_maxes, trans) for p in _friction_periods(lg, R, delay, fm, side, lag, tr)]
    if not parts:
        return None
    A = np.vstack([p.X for p in parts])
    y = np.concatenate([p.Y for p in parts])
    A = np.column_stack([A, _shape_bins(parts, np.sign)])  # alpha, omega, sign: F_c is column 2
    w = _ls_weights(A, y)
    sw = float(np.std(np.concatenate([p.omega for p in parts])))
    # a Stribeck term: the best velocity of the grid, kept at t > STRIBECK_T with dF > 0
    vs = 0.0
    if sw > 0:
        trials = []
        for rel in STRIBECK_GRID:
            col = _shape_bins(parts, lambda om, v=rel * sw: np.sign(om) * np.exp(-((om / v) ** 2)))
            c2, _, cost2, _, cov2 = _weighted_ls(np.column_stack([A, col]), y, w)
            trials.append((cost2, rel * sw, col, c2[3], math.sqrt(cov2[3, 3])))
        cost2, v, col, dF, sd = min(trials, key=lambda t: t[0])
        if dF > STRIBECK_T * sd:
            vs, A = v, np.column_stack([A, col])
    n_fric = A.shape[1] - 2
    coef, _, _, _, cov = _weighted_ls(A, y, w)
    fc = coef[2 : 2 + n_fric]
    Fc, sd_c = float(fc[0]), float(math.sqrt(cov[2, 2]))
    g = _bussgang_gains(sw, vs)
    C_f = cov[2 : 2 + n_fric, 2 : 2 + n_fric]
    return CoulombEstimate(
        coulomb=Fc, stddev=sd_c, sigma_omega=sw, d_equivalent=float(g @ fc), compensated=False, side=side,
        stribeck=float(fc[1]) if vs > 0 else 0.0, stribeck_stddev=float(math.sqrt(cov[3, 3])) if vs > 0 else 0.0,
        stribeck_velocity=float(vs), d_stddev=float(math.sqrt(g @ C_f @ g)), coef_cov=np.array(C_f),
    )


def _bussgang_gains(sigma: float, stribeck_velocity: float = 0.0) -> np.ndarray:
    """Damping a linear fit sees per unit of each friction coefficient, ``E[dh/domega]`` for a
    Gaussian velocity of rms ``sigma``: ``sqrt(2/pi) / sigma`` for ``sign``, and
    ``sqrt(2/pi) v^2 / (sigma (2 sigma^2 + v^2))`` for the Stribeck shape (when ``v > 0``)."""
    g = [math.sqrt(2 / math.pi) / sigma if sigma > 0 else math.inf]
    if stribeck_velocity > 0:
        v = stribeck_velocity
        g.append(math.sqrt(2 / math.pi) * v**2 / (sigma * (2 * sigma**2 + v**2)))
    return np.array(g)


def _ls_weights(A: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Weights from the smoothed residual power of two passes (the equation error grows with
    frequency: encoder noise in alpha, current-loop lag)."""
    w = np.ones(len(y))
    for _ in range(2):
        _, res, *_ = _weighted_ls(A, y, w)
        power = np.abs(res) ** 2
        k = min(31, len(power))
        smooth = np.convolve(np.pad(power, (k // 2, k - 1 - k // 2), mode="edge"), np.ones(k) / k, mode="valid")
        w = 1.0 / np.sqrt(np.maximum(smooth, 1e-300))
    return w


def fitted_friction(est: CoulombEstimate, torques: dict) -> CoulombEstimate:
    """The friction estimate with the fit's coefficients (marked as modelled)."""
    c = np.array([torques[n][0] for n in est.names])
    sd = np.array([torques[n][1] for n in est.names])
    g = _bussgang_gains(est.sigma_omega, est.stribeck_velocity)
    return _replace(
        est, coulomb=float(c[0]), stddev=float(sd[0]), d_equivalent=float(g @ c), d_stddev=float(math.sqrt(np.sum((g * sd) ** 2))),
        stribeck=float(c[1]) if len(c) > 1 else 0.0, stribeck_stddev=float(sd[1]) if len(c) > 1 else 0.0, compensated=True,
    )


def kinked_velocities(logs, frf: FRFData, est: CoulombEstimate, coulomb: float, dF: float, v: float, params):
    """Per log the friction's kink at the crossings (:class:`Kink`, with the Stribeck part of
    height ``dF`` and velocity ``v``) and the friction velocity placed with it."""
    angle = "theta_m" if est.side == "motor" else "theta_l"
    kinks = [kink_of(_replace(est, coulomb=coulomb, stribeck=max(dF, 0.0), stribeck_velocity=v), params, lg.dt) for lg in logs]
    return kinks, [friction_velocity(lg.signal(angle), lg.dt, frf.f[-1], kn) for lg, kn in zip(logs, kinks)]


def stribeck_shapes(omega: np.ndarray, velocities, out: np.ndarray | None = None) -> np.ndarray:
    """``sign(omega) exp(-(omega / v)^2)`` for each ``v``, rows (len(velocities), n); into ``out``
    when given (a buffer reused over a long log's pieces)."""
    w2, sg = omega**2, np.sign(omega)
    if out is None or out.shape != (len(velocities), len(omega)):
        out = np.empty((len(velocities), len(omega)))
    for j, v in enumerate(velocities):
        # exponents clipped at -50 (exp -50 ~ 2e-22): underflow to subnormals is slow
        np.exp(np.maximum(w2 * (-1.0 / v**2), -50.0), out=out[j])
        out[j] *= sg
    return out


def _stribeck_dlnv(omega: np.ndarray, v: float) -> np.ndarray:
    """``d/d ln v`` of the Stribeck shape: ``sign(omega) exp(-(omega / v)^2) 2 (omega / v)^2``."""
    u2 = (omega / v) ** 2
    return np.sign(omega) * np.exp(np.maximum(-u2, -50.0)) * 2.0 * u2


def stribeck_pair(omega: np.ndarray, v: float) -> np.ndarray:
    """The Stribeck shape and its ``d/d ln v`` (:func:`_stribeck_dlnv`), rows (2, n)."""
    u2 = (omega / v) ** 2
    out = np.empty((2, len(omega)))
    np.exp(np.maximum(-u2, -50.0), out=out[0])
    out[0] *= np.sign(omega)
    np.multiply(out[0], 2.0 * u2, out=out[1])
    return out


def stribeck_signal(omega: np.ndarray, v: float, kink: Kink | None = None) -> np.ndarray:
    """The Stribeck shape of velocity ``v`` under the triangle weight (:func:`triangle_mean`)."""
    return triangle_mean(lambda om: stribeck_shapes(om, [v])[0], omega, kink=kink, support=STRIBECK_SUPPORT * v)


def kink_of(est: CoulombEstimate, params: TwoMassParams, dt: float) -> Kink | None:
    """``est``'s friction as the velocity's kink at a crossing (:class:`Kink`), with J_M or J_L."""
    J = params.J_M if est.side == "motor" else params.J_L
    if not J > 0 or est.coulomb <= 0:
        return None
    return Kink(est.coulomb * dt / J, max(est.stribeck, 0.0) * dt / J, est.stribeck_velocity)
