"""Linear closed-loop analysis of the discretized joint-torque controllers with a two-mass plant.

The discrete loop, at the controller's sample time T [s]:

* plant: :func:`sysid.model.state_space` (linear stiffness K) discretized by zero-order hold,
  inputs T_M and d_L (both held over a sample: d_L enters the continuous plant and is treated
  like the command, so ``d_L -> T_S`` is the response to a held disturbance), outputs
  theta_M, theta_L, T_S sampled at the sample instants;
* ``spec.delay_samples`` samples of input delay: the command computed from the sensors of row k
  is applied over [k + d, k + d + 1) T;
* the controller realization :meth:`experiments.controllers.Controller.lti`.

The plant's own ``delay`` field is not used: the sampled loop's delay is ``delay_samples``
(plus the zero-order hold), as docs/controllers.md describes.

Stability: the closed loop is stable when every pole that the joint torque or the command can
see lies inside the unit circle. Every controller here reads the angles only through the
torsion ``theta_M / R - theta_L`` or through velocities, so the rigid-body angle of the joint
(``theta_M = R theta_L`` = const) is a pole at z = 1 that no torque sees; it is reported in
``ignored_poles`` and not counted (a torque controller does not hold a position).

Gain and phase margins break the loop at the plant input: ``L(z)`` is minus the transfer from
the delayed command at the plant input back to the command, so the closed loop is
``1 / (1 + L)``. Bandwidth is the lowest frequency at which ``|T_S / T_S_ref|`` is below
``1 / sqrt(2)`` (absolute: a loop whose low-frequency gain is already below that has bandwidth 0).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np
from scipy import optimize as _opt
from scipy import signal as _signal

from sysid.errors import InputError
from sysid.model import TwoMassParams, state_space

from .controllers import INPUTS, METHODS, ControllerSpec, build_controller

__all__ = [
    "ClosedLoop",
    "LoopAnalysis",
    "closed_loop",
    "closed_loop_frf",
    "analyze",
    "sweep",
    "default_grid",
    "critical_kn_ratio",
]

_SQRT_HALF = 1.0 / math.sqrt(2.0)


@dataclass(frozen=True, eq=False)
class ClosedLoop:
    """Discrete closed loop ``x+ = A x + B u``, ``y = C x + D u`` at ``sample_time`` [s].

    Inputs ``u = (tau_ref, d_L)`` [N m]; outputs ``y = (T_S, T_M_cmd)`` [N m]; ``state_names``
    labels the states (plant, delay line, controller). ``loop`` = (A, B, C, D) of the open
    loop broken at the plant input, with output ``-`` (command returning to the plant input),
    so that ``L = C (zI - A)^-1 B + D`` and the loop is ``1 / (1 + L)``.
    """

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: np.ndarray
    loop: tuple
    sample_time: float
    n_plant: int
    state_names: tuple


@functools.lru_cache(maxsize=128)
def _zoh_plant(plant: TwoMassParams, T: float):
    """ZOH discretization (cached: a pure function of two frozen values; sweeps reuse it)."""
    A, B, C, D = state_space(plant)
    out = _signal.cont2discrete((A, B, C, D), T, method="zoh")[:4]
    for arr in out:
        arr.setflags(write=False)
    return out


def closed_loop(plant: TwoMassParams, spec: ControllerSpec) -> ClosedLoop:
    """Assemble the discrete closed loop of ``plant`` with the controller of ``spec``."""
    T = spec.sample_time
    Ap, Bp, Cp, _ = _zoh_plant(plant, T)  # outputs theta_m, theta_l, T_S
    ctl = build_controller(spec).lti()
    Ac, Bc, Cc, Dc = ctl.A, ctl.B, ctl.C, ctl.D
    # controller inputs (tau_ref, tau_s, theta_m, theta_l) from plant outputs (theta_m, theta_l, T_S)
    S = np.zeros((len(INPUTS), 3))
    S[INPUTS.index("tau_s"), 2] = 1.0
    S[INPUTS.index("theta_m"), 0] = 1.0
    S[INPUTS.index("theta_l"), 1] = 1.0
    Bc_y = Bc @ S  # controller state from plant output
    Dc_y = Dc @ S
    Bc_r = Bc[:, [INPUTS.index("tau_ref")]]
    Dc_r = Dc[:, [INPUTS.index("tau_ref")]]
    npl, nc, nd = Ap.shape[0], Ac.shape[0], spec.delay_samples
    n = npl + nd + nc
    ip, idl, ic = slice(0, npl), slice(npl, npl + nd), slice(npl + nd, n)
    A = np.zeros((n, n))
    B = np.zeros((n, 2))
    # command at k: cmd = Cc xc + Dc_y Cp xp + Dc_r r
    cmd_x = np.zeros((1, n))
    cmd_x[:, ic] = Cc
    cmd_x[:, ip] = Dc_y @ Cp
    cmd_r = Dc_r
    # plant input u_m: cmd delayed by nd samples
    if nd == 0:
        um_x, um_r = cmd_x, cmd_r
    else:
        um_x = np.zeros((1, n))
        um_x[0, npl + nd - 1] = 1.0
        um_r = np.zeros((1, 1))
        A[npl, :] += cmd_x[0]
        B[npl, 0] += cmd_r[0, 0]
        for i in range(1, nd):
            A[npl + i, npl + i - 1] = 1.0
    A[ip, :] += Bp[:, [0]] @ um_x
    A[ip, ip] += Ap
    B[ip, [0]] += Bp[:, [0]] @ um_r
    B[ip, 1] += Bp[:, 1]
    A[ic, ic] += Ac
    A[ic, ip] += Bc_y @ Cp
    B[ic, [0]] += Bc_r
    C = np.zeros((2, n))
    C[0, ip] = Cp[2]
    C[1] = cmd_x[0]
    D = np.zeros((2, 2))
    D[1, 0] = cmd_r[0, 0]
    # open loop at the plant input: v -> plant -> controller (r = 0) -> delay -> -(output)
    nl = npl + nc + nd
    Al = np.zeros((nl, nl))
    Bl = np.zeros((nl, 1))
    Al[:npl, :npl] = Ap
    Bl[:npl, 0] = Bp[:, 0]
    jc = slice(npl, npl + nc)
    Al[jc, jc] = Ac
    Al[jc, :npl] = Bc_y @ Cp
    out_x = np.zeros((1, nl))
    out_x[:, jc] = Cc
    out_x[:, :npl] = Dc_y @ Cp
    if nd == 0:
        Cl = -out_x
    else:
        j0 = npl + nc
        Al[j0, :] += out_x[0]
        for i in range(1, nd):
            Al[j0 + i, j0 + i - 1] = 1.0
        Cl = np.zeros((1, nl))
        Cl[0, j0 + nd - 1] = -1.0
    names = ("theta_m", "omega_m", "theta_l", "omega_l") + tuple(f"delay{i}" for i in range(nd)) + tuple(
        f"ctl{i}" for i in range(nc)
    )
    return ClosedLoop(A, B, C, D, (Al, Bl, Cl, np.zeros((1, 1))), T, npl, names)


def _ss_eval(A, B, C, D, z):
    z = np.atleast_1d(np.asarray(z, dtype=complex))
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n) - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B.astype(complex), (len(z),) + B.shape))
    return C[None] @ X + D[None]


def closed_loop_frf(plant: TwoMassParams, spec: ControllerSpec, f_hz) -> tuple[np.ndarray, np.ndarray]:
    """Complex responses ``T_S / T_S_ref`` and ``T_S / d_L`` [-] of the discrete loop at ``f_hz`` [Hz]."""
    cl = closed_loop(plant, spec)
    z = np.exp(2j * np.pi * np.asarray(f_hz, dtype=float) * cl.sample_time)
    H = _ss_eval(cl.A, cl.B, cl.C, cl.D, z)
    return H[:, 0, 0], H[:, 0, 1]


def default_grid(sample_time: float, n: int = 1000, f_min: float = 0.01) -> np.ndarray:
    """Log-spaced frequencies [Hz] from ``f_min`` to 0.98 of the Nyquist frequency."""
    return np.geomspace(f_min, 0.98 * 0.5 / sample_time, n)


@dataclass(frozen=True, eq=False)
class LoopAnalysis:
    """Linear analysis of one controller variant with one plant.

    Attributes
    ----------
    spec : ControllerSpec
    plant : TwoMassParams
    kn_ratio : float or None
        K_n / plant.K for conv2, else None.
    f_hz : ndarray
        Frequency grid [Hz].
    ts_ref, ts_dl : ndarray
        Complex ``T_S / T_S_ref`` and ``T_S / d_L`` [-] on ``f_hz``.
    loop : ndarray
        Complex open loop ``L`` at the plant input on ``f_hz``.
    poles : ndarray
        Closed-loop poles (z-plane) that a torque sees.
    ignored_poles : ndarray
        Poles at z = 1 no torque sees (the rigid-body angle), not counted for stability.
    stable : bool
        All ``poles`` strictly inside the unit circle.
    spectral_radius : float
        max |poles|.
    gain_margin_db, gain_margin_hz : float
        Smallest |gain margin| over the phase crossovers (signed, dB; inf if none) and where.
    phase_margin_deg, phase_margin_hz : float
        Smallest phase margin over the gain crossovers [deg] (inf if none) and where.
    bandwidth_hz : float
        Lowest frequency with |T_S / T_S_ref| < 1/sqrt(2) [Hz] (0 if already below at the
        lowest grid frequency, the top of the grid if never).
    disturbance_hz : float
        Frequency of ``dl_to_ts_gain`` [Hz].
    dl_to_ts_gain : float
        |T_S / d_L| at ``disturbance_hz`` [-].
    ts_ref_dc : float
        |T_S / T_S_ref| at the lowest grid frequency [-].
    """

    spec: ControllerSpec
    plant: TwoMassParams
    kn_ratio: float | None
    f_hz: np.ndarray
    ts_ref: np.ndarray
    ts_dl: np.ndarray
    loop: np.ndarray
    poles: np.ndarray
    ignored_poles: np.ndarray
    stable: bool
    spectral_radius: float
    gain_margin_db: float
    gain_margin_hz: float
    phase_margin_deg: float
    phase_margin_hz: float
    bandwidth_hz: float
    disturbance_hz: float
    dl_to_ts_gain: float
    ts_ref_dc: float

    @property
    def method(self) -> str:
        return self.spec.method

    @property
    def motor_dob(self) -> bool:
        return self.spec.motor_dob

    def summary(self) -> dict:
        """Scalars as a plain dict (the ``variants`` entries of ``sysid evaluate --json``)."""
        return {
            "method": self.spec.method,
            "motor_dob": self.spec.motor_dob,
            "kn_ratio": self.kn_ratio,
            "stable": self.stable,
            "spectral_radius": self.spectral_radius,
            "bandwidth_hz": self.bandwidth_hz,
            "dl_to_ts_gain": self.dl_to_ts_gain,
            "gain_margin_db": self.gain_margin_db,
            "gain_margin_hz": self.gain_margin_hz,
            "phase_margin_deg": self.phase_margin_deg,
            "phase_margin_hz": self.phase_margin_hz,
        }


def _split_poles(cl: ClosedLoop):
    w, V = np.linalg.eig(cl.A)
    scale = np.linalg.norm(cl.C, axis=1)
    keep = np.ones(len(w), dtype=bool)
    for i, lam in enumerate(w):
        if abs(lam - 1.0) < 1e-6:
            v = V[:, i] / np.linalg.norm(V[:, i])
            seen = np.abs(cl.C @ v) / np.where(scale > 0, scale, 1.0)
            if np.all(seen < 1e-7):
                keep[i] = False
    return w[keep], w[~keep]


def _refine(fun, f_lo, f_hi):
    try:
        return _opt.brentq(fun, f_lo, f_hi, xtol=1e-10 * f_hi, rtol=1e-12)
    except ValueError:
        return 0.5 * (f_lo + f_hi)


def _margins(cl: ClosedLoop, f_hz: np.ndarray):
    Al, Bl, Cl, Dl = cl.loop
    T = cl.sample_time

    def L(f):
        return _ss_eval(Al, Bl, Cl, Dl, np.exp(2j * np.pi * np.atleast_1d(f) * T))[:, 0, 0]

    Lg = L(f_hz)
    gm_db, gm_hz = math.inf, math.nan
    im = Lg.imag
    for i in np.nonzero(np.sign(im[:-1]) * np.sign(im[1:]) < 0)[0]:
        if Lg[i].real < 0 or Lg[i + 1].real < 0:
            f0 = _refine(lambda f: L(f)[0].imag, f_hz[i], f_hz[i + 1])
            val = L(f0)[0]
            if val.real < 0:
                db = -20.0 * math.log10(abs(val))
                if abs(db) < abs(gm_db):
                    gm_db, gm_hz = db, f0
    pm_deg, pm_hz = math.inf, math.nan
    mag = np.abs(Lg) - 1.0
    for i in np.nonzero(np.sign(mag[:-1]) * np.sign(mag[1:]) < 0)[0]:
        f0 = _refine(lambda f: abs(L(f)[0]) - 1.0, f_hz[i], f_hz[i + 1])
        pm = 180.0 + math.degrees(np.angle(L(f0)[0]))
        pm = (pm + 180.0) % 360.0 - 180.0
        if pm < pm_deg:
            pm_deg, pm_hz = pm, f0
    return Lg, gm_db, gm_hz, pm_deg, pm_hz


def analyze(
    plant: TwoMassParams,
    spec: ControllerSpec,
    f_hz=None,
    disturbance_hz: float = 1.0,
    kn_ratio: float | None = None,
) -> LoopAnalysis:
    """Closed-loop analysis of ``spec`` with ``plant``.

    Parameters
    ----------
    plant : TwoMassParams
        The plant (linear stiffness K [N m/rad]); its ``delay`` is not used (see module doc).
    spec : ControllerSpec
    f_hz : array_like, optional
        Frequency grid [Hz], increasing; default :func:`default_grid`.
    disturbance_hz : float
        Frequency [Hz] at which ``dl_to_ts_gain`` is evaluated.
    kn_ratio : float, optional
        Label stored in the result (default K_n / plant.K for conv2).
    """
    if not (isinstance(disturbance_hz, (int, float)) and 0 < disturbance_hz < 0.5 / spec.sample_time):
        raise InputError(f"disturbance_hz = {disturbance_hz!r}: expected a frequency between 0 and the Nyquist frequency")
    f = default_grid(spec.sample_time) if f_hz is None else np.asarray(f_hz, dtype=float)
    if f.ndim != 1 or len(f) < 2 or np.any(np.diff(f) <= 0) or f[0] <= 0:
        raise InputError("f_hz: expected an increasing grid of at least 2 positive frequencies [Hz]")
    cl = closed_loop(plant, spec)
    z = np.exp(2j * np.pi * f * spec.sample_time)
    H = _ss_eval(cl.A, cl.B, cl.C, cl.D, z)
    ts_ref, ts_dl = H[:, 0, 0], H[:, 0, 1]
    poles, ignored = _split_poles(cl)
    radius = float(np.max(np.abs(poles))) if len(poles) else 0.0
    Lg, gm_db, gm_hz, pm_deg, pm_hz = _margins(cl, f)
    mag = np.abs(ts_ref)
    below = np.nonzero(mag < _SQRT_HALF)[0]
    if len(below) == 0:
        bw = float(f[-1])
    elif below[0] == 0:
        bw = 0.0
    else:
        i = below[0]

        def g(x):
            zz = np.exp(2j * np.pi * np.atleast_1d(x) * spec.sample_time)
            return abs(_ss_eval(cl.A, cl.B[:, [0]], cl.C[[0]], cl.D[[0]][:, [0]], zz)[0, 0, 0]) - _SQRT_HALF

        bw = float(_refine(g, f[i - 1], f[i]))
    zd = np.exp(2j * np.pi * disturbance_hz * spec.sample_time)
    dl_gain = float(abs(_ss_eval(cl.A, cl.B[:, [1]], cl.C[[0]], cl.D[[0]][:, [1]], zd)[0, 0, 0]))
    if kn_ratio is None and spec.method == "conv2":
        kn_ratio = spec.K_n / plant.K
    return LoopAnalysis(
        spec=spec,
        plant=plant,
        kn_ratio=kn_ratio,
        f_hz=f,
        ts_ref=ts_ref,
        ts_dl=ts_dl,
        loop=Lg,
        poles=poles,
        ignored_poles=ignored,
        stable=bool(radius < 1.0),
        spectral_radius=radius,
        gain_margin_db=float(gm_db),
        gain_margin_hz=float(gm_hz),
        phase_margin_deg=float(pm_deg),
        phase_margin_hz=float(pm_hz),
        bandwidth_hz=bw,
        disturbance_hz=float(disturbance_hz),
        dl_to_ts_gain=dl_gain,
        ts_ref_dc=float(mag[0]),
    )


def sweep(
    plant: TwoMassParams,
    base: ControllerSpec,
    kn_ratios=(0.2, 1.0, 5.0),
    methods=METHODS,
    motor_dob=(False, True),
    f_hz=None,
    disturbance_hz: float = 1.0,
    every_ratio: bool = False,
) -> tuple[LoopAnalysis, ...]:
    """Analyse every variant: each method, with and without the motor-side DOB, conv2 at each ratio.

    ``K_n = ratio * plant.K``. The motor-side DOB is skipped for conv2 (it is refused there).
    Conv1 and Prop do not use K_n and are analysed once (``kn_ratio = None``) unless
    ``every_ratio`` is True, in which case they are repeated for each ratio (labelled with it).
    ``base`` supplies sample time, delay, discretization, PID, Q and nominal parameters.
    """
    out = []
    ratios = [float(r) for r in kn_ratios]
    for r in ratios:
        if not (math.isfinite(r) and r > 0):
            raise InputError(f"K_n ratio {r!r}: expected a number > 0")
    for method in methods:
        for dob in motor_dob:
            if dob and method == "conv2":
                continue
            if method == "conv2":
                for r in ratios:
                    spec = base.replace(method=method, motor_dob=dob, K_n=r * plant.K)
                    out.append(analyze(plant, spec, f_hz, disturbance_hz, kn_ratio=r))
            else:
                spec = base.replace(method=method, motor_dob=dob)
                res = analyze(plant, spec, f_hz, disturbance_hz)
                if every_ratio:
                    out.extend(
                        LoopAnalysis(**{**res.__dict__, "kn_ratio": r}) for r in ratios
                    )
                else:
                    out.append(res)
    return tuple(out)


def critical_kn_ratio(
    plant: TwoMassParams,
    spec: ControllerSpec,
    lo: float = 1.0,
    hi: float = 100.0,
    rtol: float = 1e-3,
) -> float:
    """Smallest K_n / K above ``lo`` at which Conv2 with ``spec``'s settings loses stability.

    Bisection on the closed-loop spectral radius (assumes one crossing in ``[lo, hi]``, the case
    for the two-mass loop: K_n / K scales the torsion-torque feedback, so the loop fails once the
    ratio exceeds roughly the gain margin factor). Returns ``inf`` if still stable at ``hi``.
    """
    def stable(r):
        cl = closed_loop(plant, spec.replace(method="conv2", motor_dob=False, K_n=r * plant.K))
        poles, _ = _split_poles(cl)
        return bool(np.max(np.abs(poles)) < 1.0)

    if not stable(lo):
        return float(lo)
    if stable(hi):
        return math.inf
    while hi / lo > 1.0 + rtol:
        mid = math.sqrt(lo * hi)
        if stable(mid):
            lo = mid
        else:
            hi = mid
    return float(math.sqrt(lo * hi))
