"""Time-stepping kernel of the bench simulator (numba, cached compilation).

This module holds only the compiled inner loop; :mod:`sysid.simulator` builds
its inputs from a :class:`sysid.simulator.BenchConfig` and is the public API.

The plant (the paper's eqs. 1-3, with the non-ideal effects of the simulator) has
eight continuous states, integrated with classic RK4 in ``nsub`` equal substeps
per controller sample (a substep in which a friction switches is redone in
:data:`SWITCH_REFINE` steps):

    x = [theta_M, omega_M, theta_L, omega_L, T_act, h, theta_P, omega_P]

``T_act`` is the torque the current loop delivers (first-order lag of the
command), ``h`` in [-1, 1] the hysteresis branch state (Dahl-type: it moves
with the torsion, not with time, so the band is rate independent). ``theta_P``,
``omega_P`` belong to an optional payload: an inertia ``J_P`` on the load side
behind a spring ``K_P`` and a damper ``D_P`` (a second, higher resonance the
two-mass model lacks; ``J_P = 0``: no payload, the states stay at zero). The
load encoder and the torque sensor stay on the load itself.

A kinematic (transmission) error ``e(theta_M, theta_L)`` [rad, load side] is a sum
of sines in either angle; the spring sees ``theta_M / R - theta_L - e`` and, the
gear being lossless apart from it, passes ``T_S (1/R - de/dtheta_M)`` back to the
motor and ``T_S (1 + de/dtheta_L)`` to the load.

Parameter vector ``p`` (all SI, float64), indices ``P_*`` below.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["N_PARAMS", "run_kernel", "curve_torque_array"]

(
    P_JM,
    P_JL,
    P_DM,
    P_DL,
    P_R,
    P_KIND,  # 0 linear, 1 cubic, 2 three-segment
    P_C1,  # linear K | cubic k1 | K1
    P_C2,  # cubic k3 | K2
    P_C3,  # K3
    P_T1,
    P_T2,
    P_HYST,  # full width of the hysteresis band [N m]
    P_HWIDTH,  # torsion over which the branch switches (Dahl constant) [rad]
    P_LOST,  # full width of the lost-motion dead band [rad]
    P_CGEAR,  # gear damping [N m s/rad] on d(dtheta)/dt
    P_FCM,  # motor Coulomb [N m]
    P_FSM,  # motor static (Stribeck peak) [N m]
    P_VSM,  # motor Stribeck velocity [rad/s]
    P_VCM,  # motor tanh smoothing velocity [rad/s]
    P_FCL,  # load Coulomb [N m]
    P_FSL,
    P_VSL,
    P_VCL,
    P_WCUR,  # current-loop bandwidth [rad/s], 0 = ideal
    P_RIPA,  # ripple amplitude [N m]
    P_RIPN,  # ripple periods per motor revolution
    P_RIPP,  # ripple phase [rad]
    P_LOCK,  # 1 = load side held at theta_L = 0
    P_CPRM,  # motor encoder counts per revolution, 0 = not quantized
    P_CPRL,
    P_OFFM,  # encoder offsets [rad]
    P_OFFL,
    P_TSOFF,  # torque-sensor offset [N m]
    P_TLIM,  # drive torque limit on the command [N m], 0 = none
    P_GRAV,  # gravity torque amplitude on the load [N m]: G sin(theta_L + phase)
    P_GPHASE,  # its phase [rad]
) = range(36)
#: Kinematic-error terms: KE_TERMS slots of (side 0 motor / 1 load, order, amplitude [rad], phase [rad]).
KE_TERMS = 4
P_KE = 36
#: Quadratic gear damping [N m s^2/rad^2] on d(dtheta)/dt |d(dtheta)/dt|, after the kinematic-error slots.
P_CQUAD = P_KE + 4 * KE_TERMS
#: Payload inertia [kg m^2], its spring [N m/rad] and damper [N m s/rad] to the load (0: none).
P_JP = P_CQUAD + 1
P_KP = P_CQUAD + 2
P_DP = P_CQUAD + 3
N_PARAMS = P_CQUAD + 4

TWO_PI = 2.0 * math.pi


@njit(cache=True, inline="always", error_model="numpy")
def _curve(p, d):
    """Spring torque of the backbone curve at torsion ``d`` [rad] (lost motion excluded)."""
    kind = p[P_KIND]
    if kind == 0.0:
        return p[P_C1] * d
    if kind == 1.0:
        return p[P_C1] * d + p[P_C2] * d * d * d
    # three-segment, odd-symmetric, inverse of the catalog dtheta(T)
    K1 = p[P_C1]
    K2 = p[P_C2]
    K3 = p[P_C3]
    T1 = p[P_T1]
    T2 = p[P_T2]
    a = abs(d)
    d1 = T1 / K1
    d2 = d1 + (T2 - T1) / K2
    if a <= d1:
        t = K1 * a
    elif a <= d2:
        t = T1 + K2 * (a - d1)
    else:
        t = T2 + K3 * (a - d2)
    return t if d >= 0.0 else -t


@njit(cache=True, inline="always", error_model="numpy")
def _dead(p, d):
    """Torsion after the lost-motion dead band; flag 1.0 when in contact."""
    half = 0.5 * p[P_LOST]
    if half <= 0.0:
        return d, 1.0
    if d > half:
        return d - half, 1.0
    if d < -half:
        return d + half, 1.0
    return 0.0, 0.0


@njit(cache=True, inline="always", error_model="numpy")
def _kinematic_error(p, thm, thl):
    """Kinematic error [rad] and its derivatives in theta_M and theta_L."""
    e = 0.0
    em = 0.0
    el = 0.0
    for i in range(KE_TERMS):
        j = P_KE + 4 * i
        a = p[j + 2]
        if a == 0.0:
            continue
        n = p[j + 1]
        if p[j] == 0.0:
            arg = n * thm + p[j + 3]
            e += a * math.sin(arg)
            em += a * n * math.cos(arg)
        else:
            arg = n * thl + p[j + 3]
            e += a * math.sin(arg)
            el += a * n * math.cos(arg)
    return e, em, el


@njit(cache=True, inline="always", error_model="numpy")
def _elastic(p, thm, wm, thl, wl):
    """Elastic torsion and its rate (kinematic error removed), and de/dtheta_M, de/dtheta_L."""
    R = p[P_R]
    e, em, el = _kinematic_error(p, thm, thl)
    return thm / R - thl - e, wm / R - wl - em * wm - el * wl, em, el


@njit(cache=True, inline="always", error_model="numpy")
def _joint_torque(p, thm, wm, thl, wl, h):
    """Torque transmitted by the gear (what the torque sensor sees) [N m]."""
    d, dd, _, _ = _elastic(p, thm, wm, thl, wl)
    de, contact = _dead(p, d)
    return contact * (_curve(p, de) + 0.5 * p[P_HYST] * h + (p[P_CGEAR] + p[P_CQUAD] * abs(dd)) * dd)


@njit(cache=True, inline="always", error_model="numpy")
def _friction(w, fc, fs, vs, vc):
    if fc == 0.0 and fs == 0.0:
        return 0.0
    level = fc
    if vs > 0.0 and fs != fc:
        level = fc + (fs - fc) * math.exp(-(w / vs) * (w / vs))
    x = w / vc
    # tanh(x) rounds to exactly +-1.0 in float64 beyond |x| = 19.1: skip the call there
    if x > 20.0:
        return level
    if x < -20.0:
        return -level
    return level * math.tanh(x)


@njit(cache=True, inline="always", error_model="numpy")
def _rhs(p, x0, x1, x2, x3, x4, x5, x6, x7, u, dl):
    """Time derivative of the eight states for command ``u`` and load torque ``dl``."""
    R = p[P_R]
    lock = p[P_LOCK] != 0.0
    if lock:
        x2 = 0.0
        x3 = 0.0
    d, dd, em, el = _elastic(p, x0, x1, x2, x3)
    de, contact = _dead(p, d)
    ts = contact * (_curve(p, de) + 0.5 * p[P_HYST] * x5 + (p[P_CGEAR] + p[P_CQUAD] * abs(dd)) * dd)
    rip = 0.0
    if p[P_RIPA] != 0.0:
        rip = -p[P_RIPA] * math.sin(p[P_RIPN] * x0 + p[P_RIPP])
    fm = _friction(x1, p[P_FCM], p[P_FSM], p[P_VSM], p[P_VCM])
    dw_m = (x4 + rip - (ts / R - ts * em) - p[P_DM] * x1 - fm) / p[P_JM]
    tp = 0.0
    dw_p = 0.0
    if p[P_JP] != 0.0:
        tp = p[P_KP] * (x2 - x6) + p[P_DP] * (x3 - x7)
        dw_p = tp / p[P_JP]
    if lock:
        dth_l = 0.0
        dw_l = 0.0
    else:
        fl = _friction(x3, p[P_FCL], p[P_FSL], p[P_VSL], p[P_VCL])
        grav = p[P_GRAV] * math.sin(x2 + p[P_GPHASE]) if p[P_GRAV] != 0.0 else 0.0
        dth_l = x3
        dw_l = (ts * (1.0 + el) - p[P_DL] * x3 - dl - grav - fl - tp) / p[P_JL]
    wc = p[P_WCUR]
    di = wc * (u - x4) if wc > 0.0 else 0.0
    dh = 0.0
    if p[P_HYST] != 0.0:
        dd = contact * dd
        dh = (dd - x5 * abs(dd)) / p[P_HWIDTH]
    return x1, dw_m, dth_l, dw_l, di, dh, x7, dw_p


#: RK4 steps a substep is split into where a friction switches (:func:`_switches`).
SWITCH_REFINE = 8


@njit(cache=True, inline="always", error_model="numpy")
def _switches(w0, w1, fc, fst, vc):
    """Whether friction of Coulomb ``fc`` / static ``fst`` and tanh width ``vc`` switches over a
    substep from velocity ``w0`` to ``w1``: a sign change, or its tanh changing by more than 0.1
    (a joint held at rest, in the tanh's linear part, is not refined)."""
    if fc == 0.0 and fst == 0.0:
        return False
    if w0 * w1 < 0.0:
        return True
    if abs(w0) > 20.0 * vc and abs(w1) > 20.0 * vc:  # both on the flat part
        return False
    return abs(math.tanh(w1 / vc) - math.tanh(w0 / vc)) > 0.1


@njit(cache=True, error_model="numpy")
def _rk4(p, x0, x1, x2, x3, x4, x5, x6, x7, u, dl, dt, lock):
    """One classic RK4 step of length ``dt`` (hysteresis state clipped to [-1, 1], load held
    when locked)."""
    a0, a1, a2, a3, a4, a5, a6, a7 = _rhs(p, x0, x1, x2, x3, x4, x5, x6, x7, u, dl)
    h = 0.5 * dt
    b0, b1, b2, b3, b4, b5, b6, b7 = _rhs(p, x0 + h * a0, x1 + h * a1, x2 + h * a2, x3 + h * a3, x4 + h * a4, x5 + h * a5,
                                          x6 + h * a6, x7 + h * a7, u, dl)
    c0, c1, c2, c3, c4, c5, c6, c7 = _rhs(p, x0 + h * b0, x1 + h * b1, x2 + h * b2, x3 + h * b3, x4 + h * b4, x5 + h * b5,
                                          x6 + h * b6, x7 + h * b7, u, dl)
    e0, e1, e2, e3, e4, e5, e6, e7 = _rhs(p, x0 + dt * c0, x1 + dt * c1, x2 + dt * c2, x3 + dt * c3, x4 + dt * c4,
                                          x5 + dt * c5, x6 + dt * c6, x7 + dt * c7, u, dl)
    s = dt / 6.0
    y0 = x0 + s * (a0 + 2.0 * b0 + 2.0 * c0 + e0)
    y1 = x1 + s * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
    y2 = x2 + s * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
    y3 = x3 + s * (a3 + 2.0 * b3 + 2.0 * c3 + e3)
    y4 = x4 + s * (a4 + 2.0 * b4 + 2.0 * c4 + e4)
    y5 = min(1.0, max(-1.0, x5 + s * (a5 + 2.0 * b5 + 2.0 * c5 + e5)))
    y6 = x6 + s * (a6 + 2.0 * b6 + 2.0 * c6 + e6)
    y7 = x7 + s * (a7 + 2.0 * b7 + 2.0 * c7 + e7)
    if lock:
        y2 = 0.0
        y3 = 0.0
    return y0, y1, y2, y3, y4, y5, y6, y7


@njit(cache=True, inline="always", error_model="numpy")
def _quantize(theta, offset, cpr):
    v = theta + offset
    if cpr <= 0.0:
        return v
    step = TWO_PI / cpr
    return math.floor(v / step) * step


@njit(cache=True, error_model="numpy")
def run_kernel(p, n, nsub, fs, delay, tau_ff, ext, d_l, i_noise, s_noise, Ac, Bc, Cc, Dc, out, states):
    """Simulate ``n`` controller samples.

    Parameters
    ----------
    p : (N_PARAMS,) float64
        Plant and sensor parameters (indices ``P_*``).
    n, nsub : int
        Samples and RK4 substeps per sample.
    fs : float
        Sample rate [Hz].
    delay : int
        Actuation delay [samples]: the command of row k acts over [k+delay, k+delay+1).
    tau_ff : (n,) float64
        Feedforward torque added to the controller output [N m].
    ext : (n, 6) float64
        Controller input signals per row in :data:`sysid.lti.CONTROLLER_INPUTS`
        order; columns 1-3 (tau_s, theta_m, theta_l) are overwritten by the
        measurements.
    d_l : (n,) float64
        Load disturbance torque held over each sample [N m].
    i_noise, s_noise : (n,) float64
        Current-loop torque noise and torque-sensor noise per sample [N m].
    Ac, Bc, Cc, Dc : float64 arrays
        Controller (nc, nc), (nc, 6), (nc,), (6,); nc may be 0.
    out : (n, 4) float64
        Written: command tau_m, measured tau_s, measured theta_m, theta_l.
    states : (n, 7) float64
        Written: true theta_M, omega_M, theta_L, omega_L, T_S, T_act, h at each sample instant.
    """
    p = (p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], p[8], p[9], p[10], p[11], p[12], p[13], p[14], p[15], p[16], p[17], p[18], p[19], p[20], p[21], p[22], p[23], p[24], p[25], p[26], p[27], p[28], p[29], p[30], p[31], p[32], p[33], p[34], p[35], p[36], p[37], p[38], p[39], p[40], p[41], p[42], p[43], p[44], p[45], p[46], p[47], p[48], p[49], p[50], p[51], p[52], p[53], p[54], p[55])  # parameters as a tuple: constants in registers for the inner loop
    dt = 1.0 / fs / nsub
    nc = Ac.shape[0]
    xc = np.zeros(nc)
    xn = np.zeros(nc)
    m = np.zeros(6)
    x0 = 0.0
    x1 = 0.0
    x2 = 0.0
    x3 = 0.0
    x4 = 0.0
    x5 = 0.0
    x6 = 0.0
    x7 = 0.0
    lock = p[P_LOCK] != 0.0
    tlim = p[P_TLIM]
    ideal_current = p[P_WCUR] <= 0.0
    for k in range(n):
        # sensors sampled at t_k
        ts = _joint_torque(p, x0, x1, x2, x3, x5)
        states[k, 0] = x0
        states[k, 1] = x1
        states[k, 2] = x2
        states[k, 3] = x3
        states[k, 4] = ts
        states[k, 5] = x4
        states[k, 6] = x5
        ts_meas = ts + p[P_TSOFF] + s_noise[k]
        thm_meas = _quantize(x0, p[P_OFFM], p[P_CPRM])
        thl_meas = _quantize(x2, p[P_OFFL], p[P_CPRL])
        # controller step
        for j in range(6):
            m[j] = ext[k, j]
        m[1] = ts_meas
        m[2] = thm_meas
        m[3] = thl_meas
        y = tau_ff[k]
        for j in range(6):
            y += Dc[j] * m[j]
        for i in range(nc):
            y += Cc[i] * xc[i]
        for i in range(nc):
            acc = 0.0
            for j in range(nc):
                acc += Ac[i, j] * xc[j]
            for j in range(6):
                acc += Bc[i, j] * m[j]
            xn[i] = acc
        for i in range(nc):
            xc[i] = xn[i]
        out[k, 0] = y
        out[k, 1] = ts_meas
        out[k, 2] = thm_meas
        out[k, 3] = thl_meas
        # the command that acts over [t_k, t_k+1): computed at row k - delay, held (ZOH)
        u = out[k - delay, 0] if k >= delay else 0.0
        if tlim > 0.0:  # the drive saturates the command it receives (the log keeps the command)
            if u > tlim:
                u = tlim
            elif u < -tlim:
                u = -tlim
        u += i_noise[k]
        if ideal_current:
            x4 = u
        dl = d_l[k]
        for _ in range(nsub):
            y0, y1, y2, y3, y4, y5, y6, y7 = _rk4(p, x0, x1, x2, x3, x4, x5, x6, x7, u, dl, dt, lock)
            if _switches(x1, y1, p[P_FCM], p[P_FSM], p[P_VCM]) or _switches(x3, y3, p[P_FCL], p[P_FSL], p[P_VCL]):
                # the friction switches inside this substep: RK4 across the switch (a tanh of width
                # smoothing_velocity, passed in tens of microseconds) misplaces its impulse by up
                # to a third of the step, a jitter of the friction's effect of ~1 %; redone in
                # SWITCH_REFINE steps
                y0, y1, y2, y3, y4, y5, y6, y7 = x0, x1, x2, x3, x4, x5, x6, x7
                for _ in range(SWITCH_REFINE):
                    y0, y1, y2, y3, y4, y5, y6, y7 = _rk4(p, y0, y1, y2, y3, y4, y5, y6, y7, u, dl, dt / SWITCH_REFINE, lock)
            x0, x1, x2, x3, x4, x5, x6, x7 = y0, y1, y2, y3, y4, y5, y6, y7


@njit(cache=True, error_model="numpy")
def curve_torque_array(p, d):
    """Static spring torque (backbone with lost motion, no hysteresis) at torsions ``d`` [rad]."""
    out = np.empty(d.shape[0])
    for i in range(d.shape[0]):
        de, contact = _dead(p, d[i])
        out[i] = contact * _curve(p, de)
    return out
