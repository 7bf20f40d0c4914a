"""Replay of logged closed-loop experiments through the controller reconstructions.

A closed-loop log holds, row by row, the sensors sampled at k (``tau_s``,
``theta_m``, ``theta_l``, optionally ``tau_ref``) and the motor torque command
``tau_m`` computed from them (docs/controllers.md). Replaying the sensors through the
controller the sidecar's ``[controller]`` table names must give back the logged
command: on logs of our own simulator the residual is at the level of the
log's number format (10 significant digits in CSV), far below any real
difference between the firmware and its description.

When the residual is not at that level, :func:`diagnose` refits candidate
changes of the controller -- each gain and nominal parameter scaled by a fitted
factor, signs of inputs or of the command flipped, the command shifted by whole
samples, another method, the motor-side DOB switched, the other discretization
or filter order -- and names the change that explains the log.

Everything here is pure computation on arrays, DataFrames and
:class:`experiments.controllers.ControllerSpec` (no file reading, no printing).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import pandas as pd
from scipy.optimize import minimize_scalar

from experiments.controllers import ControllerSpec, build_controller
from sysid.errors import InputError

__all__ = [
    "MATCH_RTOL",
    "FLOOR_FACTOR",
    "EXPLAIN_RTOL",
    "significant_digits",
    "fixed_decimals",
    "rounding_floor",
    "implementation_floor",
    "ReplayInputs",
    "Candidate",
    "CandidateFit",
    "Diagnosis",
    "ReplayResult",
    "replay_inputs",
    "reconstruct",
    "residual_stats",
    "candidates",
    "diagnose",
    "replay",
    "DisturbanceEstimate",
    "SineBasis",
    "fit_sine",
    "estimate_disturbance",
]

#: Floor of the match tolerance, relative to the RMS command (float64 rounding).
#: Controllers with poles at z = 1 (the PID's integrator, Conv2's 1 / (1 - Q)) let two
#: exact implementations drift apart with the log's length (1e-9 of the command after
#: 2 s, 3e-7 after 10 s for Conv2 at 10 kHz); that part of the floor is measured on each
#: log (:func:`implementation_floor`).
MATCH_RTOL = 1e-10
#: The match tolerance is at least this many times the residual that the log's
#: number format alone causes (see :func:`rounding_floor`).
FLOOR_FACTOR = 5.0
#: A candidate change explains a log when its refitted residual is below the match
#: tolerance or this fraction of the RMS command, whichever is larger.
EXPLAIN_RTOL = 1e-6

#: Range of the fitted factors for scaled gains and parameters.
_FACTOR_RANGE = (0.02, 50.0)
#: Largest command shift, in samples, that the diagnosis tries.
_MAX_SHIFT = 5
#: Samples of the log used to screen the candidates (all of them re-checked on the full log).
_SCREEN_SAMPLES = 4000


@dataclass(frozen=True)
class ReplayInputs:
    """The signals a replay reads from a log, in SI.

    Attributes
    ----------
    tau_ref, tau_s : ndarray
        Joint torque reference (zeros when the log has none) and sensor [N m].
    theta_m, theta_l : ndarray
        Motor- and load-side angles [rad].
    tau_m : ndarray
        Logged motor torque command [N m].
    dt : float
        Sample period of the log [s].
    present : ndarray of bool or None
        Samples the logger wrote (False: a dropped sample's slot, filled by interpolation); the
        residuals are taken over these only. None: all.
    """

    tau_ref: np.ndarray
    tau_s: np.ndarray
    theta_m: np.ndarray
    theta_l: np.ndarray
    tau_m: np.ndarray
    dt: float
    present: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.tau_m)

    def head(self, n: int) -> "ReplayInputs":
        """The first ``n`` samples."""
        return ReplayInputs(
            self.tau_ref[:n], self.tau_s[:n], self.theta_m[:n], self.theta_l[:n], self.tau_m[:n], self.dt,
            None if self.present is None else self.present[:n],
        )


def replay_inputs(frame: pd.DataFrame, dt: float, name: str = "log", present=None) -> ReplayInputs:
    """Collect the replay signals from a log's canonical DataFrame.

    ``tau_ref`` is taken as 0 when absent. ``present`` marks the rows the logger wrote (the
    log's :attr:`sysid.logs.Log.present`; None: all). Raises :class:`InputError` naming the
    log and the missing signal.
    """
    need = ("tau_m", "tau_s", "theta_m", "theta_l")
    missing = [s for s in need if s not in frame.columns]
    if missing:
        raise InputError(
            f"{name}: signal {missing[0]!r} is needed for the replay but not in the log "
            f"(have {', '.join(frame.columns)}); map a column with --map {missing[0]}=COLUMN[:UNIT]"
        )
    n = len(frame)
    tau_ref = frame["tau_ref"].to_numpy(dtype=float) if "tau_ref" in frame.columns else np.zeros(n)
    return ReplayInputs(
        tau_ref=tau_ref,
        tau_s=frame["tau_s"].to_numpy(dtype=float),
        theta_m=frame["theta_m"].to_numpy(dtype=float),
        theta_l=frame["theta_l"].to_numpy(dtype=float),
        tau_m=frame["tau_m"].to_numpy(dtype=float),
        dt=float(dt),
        present=None if present is None or np.all(present) else np.asarray(present, dtype=bool),
    )


def reconstruct(spec: ControllerSpec, x: ReplayInputs) -> np.ndarray:
    """The command [N m] the controller ``spec`` computes from the logged sensors."""
    return build_controller(spec).run(x.tau_ref, x.tau_s, x.theta_m, x.theta_l)


def residual_stats(logged: np.ndarray, command: np.ndarray, present=None) -> tuple[float, float]:
    """RMS and maximum absolute residual ``logged - command`` [N m] over the ``present`` samples
    (None: all); inf when non-finite."""
    r = np.asarray(logged, dtype=float) - np.asarray(command, dtype=float)
    if present is not None:
        r = r[np.asarray(present, dtype=bool)]
    if r.size == 0 or not np.all(np.isfinite(r)):
        return math.inf, math.inf
    peak = float(max(np.max(r), -np.min(r)))  # max |r| without the temporary of np.abs
    r *= r  # in place: the squares np.mean(r * r) would make
    return float(np.sqrt(np.mean(r))), peak


def _scale(tau_m: np.ndarray) -> float:
    s = float(np.sqrt(np.mean(np.square(tau_m)))) if len(tau_m) else 0.0
    return s if s > 0 else 1.0


def significant_digits(values: np.ndarray, sample: int = 400) -> int:
    """Significant decimal digits a column was written with (17: full float64).

    The fewest digits ``d`` (3 to 17) such that printing each of a sample of the
    nonzero values with ``%.{d}g`` gives the value back exactly.
    """
    v = _sample(values, sample)
    if v.size == 0:
        return 17
    for d in range(3, 17):
        fmt = f"%.{d}g"
        if all(float(fmt % x) == x for x in v):
            return d
    return 17


def fixed_decimals(values: np.ndarray, sample: int = 400) -> int | None:
    """Decimals a column was rounded to (values on a ``10^-k`` grid), None when none up to 15."""
    v = _sample(values, sample)
    if v.size == 0:
        return None
    top = float(np.max(np.abs(v)))
    for k in range(0, 16):
        y = v * 10.0**k
        if top * 10.0**k > 1e14:
            return None
        if np.all(np.abs(y - np.round(y)) <= 1e-3):
            return k
    return None


#: Samples per block of :func:`_sample`'s search for the ranks it takes.
_SAMPLE_BLOCK = 1 << 16


def _sample(values, sample: int) -> np.ndarray:
    """``sample`` of the finite nonzero values, evenly spread over them (all when fewer): the
    ranks ``linspace(0, count - 1, sample)`` among them, found block by block (no copy of a
    long record's finite nonzero values)."""
    v = np.asarray(values, dtype=float)
    if v.size <= 4 * _SAMPLE_BLOCK:
        v = v[np.isfinite(v) & (v != 0.0)]
        if v.size > sample:
            v = v[np.linspace(0, v.size - 1, sample).astype(int)]
        return v
    counts = np.array([np.count_nonzero(np.isfinite(b) & (b != 0.0))
                       for b in (v[i : i + _SAMPLE_BLOCK] for i in range(0, v.size, _SAMPLE_BLOCK))])
    total = int(counts.sum())
    if total <= sample:
        return v[np.isfinite(v) & (v != 0.0)]
    ranks = np.linspace(0, total - 1, sample).astype(int)
    before = np.cumsum(counts) - counts  # finite nonzero values before each block
    block = np.searchsorted(before, ranks, side="right") - 1
    out = np.empty(sample)
    for b in np.unique(block):
        chunk = v[b * _SAMPLE_BLOCK : (b + 1) * _SAMPLE_BLOCK]
        keep = np.flatnonzero(np.isfinite(chunk) & (chunk != 0.0))
        sel = block == b
        out[sel] = chunk[keep[ranks[sel] - before[b]]]
    return out


def _constant_spacing(values: np.ndarray, digits: int, decimals: int | None) -> float | None:
    """``10 ** -decimals`` when that is the resolution of :func:`_spacing` at every nonzero value,
    else None.

    It is when every value is below half of ``10 ** (digits - decimals)``: the significant-digit
    grid is then nowhere coarser than the fixed one (``floor(log10 |v|) <= digits - decimals - 1``,
    with the margin for a ``log10`` rounded up).
    """
    if digits < 17 and decimals is not None and values.size:
        fixed = 10.0**-decimals
        top = float(np.maximum(np.max(values), -np.min(values)))  # NaN: not constant
        if top < 0.5 * 10.0 ** (digits - decimals) and float(np.power(10.0, float(-decimals))) == fixed:
            return fixed
    return None


def _spacing(values: np.ndarray, digits: int, decimals: int | None) -> np.ndarray:
    """Resolution at each value: the coarser of the significant-digit and the fixed-decimal grid.

    (In place on one work array: ``10 ** (floor(log10 |v|) - digits + 1)``, 0 at zeros; a constant
    without a logarithm per sample where :func:`_constant_spacing` says so.)
    """
    values = np.asarray(values, dtype=float)
    c = _constant_spacing(values, digits, decimals)
    if c is not None:
        return np.full(values.shape, c)
    a = np.abs(values)
    if digits < 17:
        zero = ~(a > 0)  # zeros and NaNs: no grid
        sp = np.where(zero, 1.0, a)
        np.log10(sp, out=sp)
        np.floor(sp, out=sp)
        sp -= digits
        sp += 1
        np.power(10.0, sp, out=sp)
        sp[zero] = 0.0
        del a
    else:
        sp = np.spacing(a, out=a)
    if decimals is not None:
        np.maximum(sp, 10.0**-decimals, out=sp)
    return sp


def _value_draws(columns, rng: np.random.Generator) -> np.ndarray:
    """One uniform draw in [-0.5, 0.5) per distinct value of the concatenated ``columns``, in the
    order of the sorted distinct values, spread back to every sample.

    The same as ``rng.uniform(-0.5, 0.5, len(u))[inv]`` with ``u, inv = np.unique(values,
    return_inverse=True)`` (NaNs one value, as there), with fewer temporaries of the record's
    size: a sort permutation, the sorted values, the draws in sorted order (each distinct value's
    draw repeated over its run).

    Exact zeros, when they are many (e.g. a reference column that is 0 throughout), are one value:
    they are sorted as a single 0, and every zero gets its draw. The draws are the same, and the sort does not meet
    millions of equal keys (which cost quicksort several times a sort of distinct values).
    """
    v = np.concatenate(columns)
    zero = v == 0.0
    n_zero = int(np.count_nonzero(zero))
    if n_zero > len(v) // 16:  # many: worth the compaction
        keep = ~zero
        w = np.empty(len(v) - n_zero + 1)
        w[:-1] = v[keep]  # (numpy's compress into an out array is 20 times slower)
        w[-1] = 0.0
        dw = _sorted_draws(w, rng)
        draw = v  # free: the draws go there
        draw[keep] = dw[:-1]
        draw[zero] = dw[-1]
        return draw
    del zero
    return _sorted_draws(v, rng)


#: Samples per block of :func:`_sorted_draws`' passes over the sorted order.
_DRAW_BLOCK = 1 << 18


def _sorted_draws(v: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """The draws of :func:`_value_draws` for the values ``v`` (which it overwrites with them).

    One sort permutation of the record's size and one flag per sample (where a distinct value
    starts in sorted order); the sorted values are gathered a block at a time, so that no other
    array of the record's size is made: fresh memory costs system time on a long record as
    much as the arithmetic.
    """
    n = len(v)
    if n == 0:
        return v
    perm = np.argsort(v, kind="quicksort")
    last = v[perm[-1]]
    nan_from = int(np.searchsorted(v, last, side="left", sorter=perm)) if np.isnan(last) else n  # NaNs: one value
    step = min(_DRAW_BLOCK, n)
    buf = np.empty(step + 1)
    mask = np.empty(n, dtype=bool)
    mask[0] = True
    for i in range(0, n, step):  # mask[k]: the k-th sorted value differs from the one before
        j = min(i + step, n)
        b = buf[: j - i + 1]
        if i:
            np.take(v, perm[i - 1 : j], out=b)
            np.not_equal(b[1:], b[:-1], out=mask[i:j])
        else:
            np.take(v, perm[:j], out=b[1:])
            np.not_equal(b[2:], b[1:-1], out=mask[1:j])
    if nan_from < n:  # every NaN after the first continues its value
        mask[nan_from] = True
        mask[nan_from + 1 :] = False
    del buf
    u = rng.uniform(-0.5, 0.5, int(np.count_nonzero(mask)))
    ids = np.empty(step, dtype=np.intp)
    at = -1  # number of the distinct value before the block
    for i in range(0, n, step):  # the values are no longer read: their array takes the draws
        j = min(i + step, n)
        k = ids[: j - i]
        np.cumsum(mask[i:j], out=k)
        k += at
        at = int(k[-1])
        v[perm[i:j]] = u[k]
    return v


_KIND = {"tau_ref": "torque", "tau_s": "torque", "tau_m": "torque", "theta_m": "angle", "theta_l": "angle"}


def implementation_floor(spec: ControllerSpec, x: ReplayInputs, command: np.ndarray | None = None) -> float:
    """RMS difference [N m] between two exact implementations of ``spec`` on this log.

    The replay's second-order sections (:meth:`Controller.run`) against the block
    state space (:meth:`Controller.lti`, the form the simulator and many firmwares step):
    the floating-point level of this controller on this log.
    """
    from experiments.closedloop import lti_output

    ctl = build_controller(spec)
    sos = ctl.run(x.tau_ref, x.tau_s, x.theta_m, x.theta_l) if command is None else command
    ss = lti_output(ctl.lti(), (x.tau_ref, x.tau_s, x.theta_m, x.theta_l))
    d = ss - sos
    if not np.all(np.isfinite(d)):
        return math.inf
    return float(np.sqrt(np.mean(d * d))) if len(d) else 0.0


def rounding_floor(
    spec: ControllerSpec, x: ReplayInputs, resolution: dict | None = None, seed: int = 0,
    command: np.ndarray | None = None,
) -> tuple[float, dict]:
    """RMS residual [N m] that the log's number format alone causes in a replay.

    Each column's resolution is the coarser of its significant digits
    (:func:`significant_digits`) and its fixed decimals (:func:`fixed_decimals`, or
    the sidecar's ``[experiment] log_resolution`` table ``{angle, torque}`` [rad, N m]
    when given). The sensor columns are perturbed by uniform errors of one half of
    their resolution (one draw per distinct value of a kind, as rounding is a function
    of the value), the controller run again, and the RMS change of the command combined
    with the logged command's own rounding.

    ``command``: the controller's command on the logged sensors (:func:`reconstruct`), when the
    caller has it.

    Returns
    -------
    floor : float
        [N m].
    digits : dict
        Per column: ``(significant digits, fixed decimals or None)``.
    """
    cols = {"tau_ref": x.tau_ref, "tau_s": x.tau_s, "theta_m": x.theta_m, "theta_l": x.theta_l, "tau_m": x.tau_m}
    res = resolution if isinstance(resolution, dict) else {}
    spacing, digits = {}, {}
    for k, v in cols.items():
        d, dec = significant_digits(v), fixed_decimals(v)
        digits[k] = (d, dec)
        r = res.get(_KIND[k])
        r = float(r) if isinstance(r, (int, float)) and math.isfinite(r) and r > 0 else None
        c = 0.0 if not v.any() else _constant_spacing(v, d, dec)  # all zeros: written exactly
        if c is not None:  # one number for the column (0 at its zeros, see below)
            spacing[k] = c if r is None or c == 0.0 else max(c, r)
            continue
        sp = _spacing(v, d, dec)
        if r is not None:
            np.maximum(sp, r, out=sp)
        sp[v == 0.0] = 0.0  # a zero is written exactly
        spacing[k] = sp
    sp = spacing.pop("tau_m")
    if not len(x):
        r_tm = 0.0
    elif isinstance(sp, float):
        r_tm = math.sqrt(sp * sp * np.count_nonzero(x.tau_m) / len(x) / 12.0)
    else:
        r_tm = float(np.sqrt(np.mean(sp**2) / 12.0))
    del sp
    rng = np.random.default_rng(seed)
    ctl = build_controller(spec)
    base = ctl.run(x.tau_ref, x.tau_s, x.theta_m, x.theta_l) if command is None else command
    # The rounding error is a function of the value: the same draw for equal values, also
    # across columns of one kind (two encoders on one grid read equal angles, and their
    # rounding cancels in the torsion), piecewise constant on quantized columns, white on
    # noisy ones.
    names = [k for k in cols if k != "tau_m"]
    pert = {}
    for kind in ("torque", "angle"):
        group = [k for k in names if _KIND[k] == kind]
        draw = _value_draws([cols[k] for k in group], rng)
        at = 0
        for k in group:
            n_k = len(cols[k])
            sp = spacing.pop(k)
            if isinstance(sp, float):  # the draws become the perturbed column, in place
                p = draw[at : at + n_k]
                p *= sp
                p[cols[k] == 0.0] *= 0.0  # a zero is written exactly (0 * draw, as below)
            else:  # the spacing becomes the perturbed column: cols[k] + draw * spacing, in place
                p = sp
                p *= draw[at : at + n_k]
            p += cols[k]
            pert[k] = p
            at += n_k
        del draw
    pert = [pert.pop(k) for k in names]
    out = ctl.run(*pert)
    del pert
    out -= base
    r_in = float(np.sqrt(np.mean(out * out))) if len(base) else 0.0
    return math.hypot(r_in, r_tm), digits


# ------------------------------------------------------------------ candidate changes
@dataclass(frozen=True)
class Candidate:
    """A change of the controller that might explain a log.

    Attributes
    ----------
    name : str
        Short identifier, e.g. ``"pid.kp"``, ``"sign.tau_s"``, ``"shift"``, ``"method"``.
    kind : str
        ``"factor"`` (a parameter scaled by a fitted factor), ``"sign"`` (an input or
        the command negated), ``"shift"`` (the command shifted by whole samples) or
        ``"swap"`` (another discrete setting).
    apply : callable
        ``apply(value) -> (spec, sign_in, sign_out, shift)``: the changed controller,
        the input signs (tau_ref, tau_s, theta_m, theta_l), the command sign and the
        command shift in samples.
    describe : callable
        ``describe(value) -> str``, one line saying what the change is.
    values : tuple
        Values to try (discrete kinds); for ``"factor"`` the fit decides.
    """

    name: str
    kind: str
    apply: Callable
    describe: Callable
    values: tuple = ()


@dataclass(frozen=True)
class CandidateFit:
    """One candidate refitted against the log."""

    name: str
    kind: str
    value: object
    rms_residual: float
    max_residual: float
    description: str


@dataclass(frozen=True)
class Diagnosis:
    """What explains a log whose replay does not match.

    Attributes
    ----------
    explained : bool
        True when one candidate brings the residual to the explain level.
    best : CandidateFit or None
        The best-fitting candidate.
    ties : tuple of CandidateFit
        Other candidates that explain the log as well (within 2x of the best
        residual, e.g. a flipped torque-sensor sign and a flipped command sign are
        the same change when the reference is 0).
    ranked : tuple of CandidateFit
        All candidates tried, best first.
    message : str
        One line for the report.
    """

    explained: bool
    best: CandidateFit | None
    ties: tuple
    ranked: tuple
    message: str


def _replace(obj, **changes):
    if hasattr(obj, "replace") and callable(obj.replace):
        try:
            return obj.replace(**changes)
        except TypeError:
            pass
    return dataclasses.replace(obj, **changes)


_IDENTITY_SIGNS = (1.0, 1.0, 1.0, 1.0)


def _factor_candidate(spec: ControllerSpec, path: str) -> Candidate | None:
    """Scale ``spec.<path>`` (``"pid.kp"``, ``"nominal.J_M"``, ``"tau_q"``, ``"K_n"``)."""
    head, _, leaf = path.partition(".")
    if leaf:
        owner = getattr(spec, head)
        base = getattr(owner, leaf)
    else:
        base = getattr(spec, head)
    if base is None or not math.isfinite(float(base)) or float(base) == 0.0:
        return None
    base = float(base)

    def apply(factor, base=base):
        if leaf:
            new = spec.replace(**{head: _replace(getattr(spec, head), **{leaf: base * factor})})
        else:
            new = spec.replace(**{head: base * factor})
        return new, _IDENTITY_SIGNS, 1.0, 0

    def describe(factor, base=base):
        return f"{path} = {base * factor:.6g} instead of the sidecar's {base:.6g} (x{factor:.4g})"

    return Candidate(path, "factor", apply, describe)


_SIGN_INPUTS = ("tau_ref", "tau_s", "theta_m", "theta_l")


def candidates(spec: ControllerSpec, has_reference: bool = True) -> list[Candidate]:
    """The candidate changes that apply to ``spec``.

    Parameters
    ----------
    spec : ControllerSpec
        The controller the sidecar names.
    has_reference : bool
        Whether the log's ``tau_ref`` is not identically 0 (its sign is only
        observable then).
    """
    out: list[Candidate] = []
    paths = ["pid.kp", "pid.ki", "pid.kd", "pid.tau_d"]
    has_dob = spec.method in ("conv2", "prop") or bool(spec.motor_dob)
    if has_dob:
        paths.append("tau_q")
    if spec.method == "conv2":
        paths += ["K_n", "nominal.J_M", "nominal.D_M"]
    elif spec.method == "prop":
        paths += ["nominal.J_M", "nominal.D_M", "nominal.J_L", "nominal.D_L"]
    if spec.motor_dob and spec.method != "conv2":
        for p in ("nominal.J_M", "nominal.D_M"):
            if p not in paths:
                paths.append(p)
    for p in paths:
        c = _factor_candidate(spec, p)
        if c is not None:
            out.append(c)

    # signs of the inputs and of the command
    for i, name in enumerate(_SIGN_INPUTS):
        if name == "tau_ref" and not has_reference:
            continue
        if name == "tau_s" and spec.method == "conv2":
            continue  # conv2 does not read the torque sensor
        signs = tuple(-1.0 if j == i else 1.0 for j in range(4))
        out.append(
            Candidate(
                f"sign.{name}",
                "sign",
                lambda _v, signs=signs: (spec, signs, 1.0, 0),
                lambda _v, name=name: f"the sign of the {name} input is flipped",
                (True,),
            )
        )
    out.append(
        Candidate(
            "sign.command",
            "sign",
            lambda _v: (spec, _IDENTITY_SIGNS, -1.0, 0),
            lambda _v: "the sign of the motor torque command is flipped",
            (True,),
        )
    )

    # the command shifted by whole samples (an extra or missing delay)
    shifts = tuple(n for n in range(-_MAX_SHIFT, _MAX_SHIFT + 1) if n != 0)
    out.append(
        Candidate(
            "shift",
            "shift",
            lambda n: (spec, _IDENTITY_SIGNS, 1.0, int(n)),
            lambda n: (
                f"the logged command lags the reconstruction by {n} sample{'s' if abs(n) != 1 else ''} (a delay)"
                if n > 0
                else f"the logged command leads the reconstruction by {-n} sample{'s' if abs(n) != 1 else ''}"
            ),
            shifts,
        )
    )

    # other discrete settings
    methods = [m for m in ("conv1", "conv2", "prop") if m != spec.method]
    for m in methods:
        if m == "conv2" and spec.K_n is None:
            continue
        out.append(
            Candidate(
                "method",
                "swap",
                lambda m, spec=spec: (
                    spec.replace(method=m, motor_dob=bool(spec.motor_dob) and m != "conv2"),
                    _IDENTITY_SIGNS,
                    1.0,
                    0,
                ),
                lambda m: f"method = {m!r} instead of the sidecar's {spec.method!r}",
                (m,),
            )
        )
    if spec.method != "conv2":
        out.append(
            Candidate(
                "motor_dob",
                "swap",
                lambda v: (spec.replace(motor_dob=bool(v)), _IDENTITY_SIGNS, 1.0, 0),
                lambda v: f"motor_dob = {str(bool(v)).lower()} instead of the sidecar's {str(bool(spec.motor_dob)).lower()}",
                (not spec.motor_dob,),
            )
        )
    other = "backward-euler" if spec.discretization == "tustin" else "tustin"
    out.append(
        Candidate(
            "discretization",
            "swap",
            lambda v: (spec.replace(discretization=v), _IDENTITY_SIGNS, 1.0, 0),
            lambda v: f"discretization = {v!r} instead of the sidecar's {spec.discretization!r}",
            (other,),
        )
    )
    if has_dob:
        orders = tuple(o for o in (1, 2, 3) if o != spec.order)
        out.append(
            Candidate(
                "order",
                "swap",
                lambda v: (spec.replace(order=int(v)), _IDENTITY_SIGNS, 1.0, 0),
                lambda v: f"Q-filter order = {v} instead of the sidecar's {spec.order}",
                orders,
            )
        )
    return out


def _evaluate(cand: Candidate, value, x: ReplayInputs) -> tuple[float, float]:
    """Residual of the log against the candidate's command."""
    try:
        spec, sin, sout, shift = cand.apply(value)
        cmd = build_controller(spec).run(sin[0] * x.tau_ref, sin[1] * x.tau_s, sin[2] * x.theta_m, sin[3] * x.theta_l)
    except (InputError, ValueError, ZeroDivisionError, np.linalg.LinAlgError, FloatingPointError):
        return math.inf, math.inf
    cmd = sout * np.asarray(cmd, dtype=float)
    logged, have = x.tau_m, x.present
    if shift > 0:  # logged[k] = cmd[k - shift]
        return residual_stats(logged[shift:], cmd[:-shift], None if have is None else have[shift:])
    if shift < 0:
        return residual_stats(logged[:shift], cmd[-shift:], None if have is None else have[:shift])
    return residual_stats(logged, cmd, have)


def _fit_factor(cand: Candidate, x: ReplayInputs) -> tuple[float, float, float]:
    """Fitted factor, RMS and max residual: a log-spaced grid, then Brent around the best point."""
    lo, hi = math.log(_FACTOR_RANGE[0]), math.log(_FACTOR_RANGE[1])
    grid = np.linspace(lo, hi, 17)
    rms = np.array([_evaluate(cand, math.exp(g), x)[0] for g in grid])
    i = int(np.argmin(rms))
    if not math.isfinite(rms[i]):
        return 1.0, math.inf, math.inf
    a, b = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    res = minimize_scalar(
        lambda g: _evaluate(cand, math.exp(g), x)[0],
        bounds=(a, b),
        method="bounded",
        options={"xatol": 1e-10, "maxiter": 200},
    )
    g = float(res.x) if res.fun <= rms[i] else float(grid[i])
    r, m = _evaluate(cand, math.exp(g), x)
    return math.exp(g), r, m


def _fit(cand: Candidate, x: ReplayInputs) -> CandidateFit:
    if cand.kind == "factor":
        value, r, m = _fit_factor(cand, x)
    else:
        best = (math.inf, math.inf, None)
        for v in cand.values:
            r, m = _evaluate(cand, v, x)
            if r < best[0] or best[2] is None:
                best = (r, m, v)
        r, m, value = best
    return CandidateFit(cand.name, cand.kind, value, r, m, cand.describe(value))


def diagnose(
    spec: ControllerSpec, x: ReplayInputs, rms_residual: float | None = None, tolerance: float = 0.0
) -> Diagnosis:
    """Name the change of the controller that explains a log that does not replay.

    Each candidate of :func:`candidates` is refitted on the first samples of the
    log (a screen), the five best again on the whole log.

    Parameters
    ----------
    spec : ControllerSpec
        The controller the sidecar names.
    x : ReplayInputs
        The logged signals.
    rms_residual : float, optional
        The replay's RMS residual [N m] with ``spec`` as given (for the message).
    tolerance : float
        The replay's match tolerance [N m]; a candidate explains the log when its
        residual is below ``max(tolerance, EXPLAIN_RTOL * RMS command)``.
    """
    scale = _scale(x.tau_m)
    level = max(float(tolerance), EXPLAIN_RTOL * scale)
    has_ref = bool(np.any(x.tau_ref != 0.0))
    cands = candidates(spec, has_reference=has_ref)
    screen = x.head(_SCREEN_SAMPLES) if len(x) > 2 * _SCREEN_SAMPLES else x
    fits = [(_fit(c, screen), c) for c in cands]
    fits.sort(key=lambda fc: fc[0].rms_residual)
    if screen is not x:
        top = [_fit(c, x) for _, c in fits[:5]]
        rest = [f for f, _ in fits[5:]]
        top.sort(key=lambda f: f.rms_residual)
        ranked = top + rest
    else:
        ranked = [f for f, _ in fits]
    best = ranked[0] if ranked else None
    explained = best is not None and best.rms_residual <= level
    ties: tuple = ()
    if explained:
        ties = tuple(
            f
            for f in ranked[1:]
            if f.rms_residual <= max(2.0 * best.rms_residual, 1e-3 * level)
        )
    before = "" if rms_residual is None else f"residual {rms_residual:.3g} N m with the sidecar's controller; "
    if explained:
        also = "".join(f"; equally: {t.description}" for t in ties)
        message = (
            f"{before}explained by: {best.description} (residual then {best.rms_residual:.3g} N m){also}"
        )
    elif best is not None:
        message = (
            f"{before}not explained by a single change; closest: {best.description} "
            f"(residual {best.rms_residual:.3g} N m, {best.rms_residual / scale:.2g} of the command RMS)"
        )
    else:
        message = f"{before}no candidate changes to try"
    return Diagnosis(explained, best, ties, tuple(ranked), message)


@dataclass(frozen=True)
class ReplayResult:
    """A log replayed through its controller's reconstruction.

    Attributes
    ----------
    log : str
        Name of the log.
    method : str
        The sidecar's controller method.
    motor_dob : bool
        The sidecar's motor-side DOB flag.
    rms_residual, max_residual : float
        RMS and largest absolute ``tau_m(logged) - tau_m(reconstructed)`` [N m].
    scale : float
        RMS of the logged command [N m].
    match : bool
        ``rms_residual <= tolerance``.
    tolerance : float
        ``max(MATCH_RTOL * scale, FLOOR_FACTOR * floor)`` [N m].
    floor : float
        RMS residual expected from the log's number format and floating point [N m]
        (:func:`rounding_floor`, :func:`implementation_floor`).
    digits : dict
        Per column, the significant digits and fixed decimals it was written with.
    command : ndarray
        The reconstructed command [N m].
    diagnosis : Diagnosis or None
        When the replay does not match (and a diagnosis was asked for).
    notes : tuple of str
        Remarks (e.g. the sidecar's sample time differs from the log's).
    """

    log: str
    method: str
    motor_dob: bool
    rms_residual: float
    max_residual: float
    scale: float
    match: bool
    command: np.ndarray = field(repr=False)
    tolerance: float = 0.0
    floor: float = 0.0
    digits: dict = field(default_factory=dict)
    diagnosis: Diagnosis | None = None
    notes: tuple = ()

    @property
    def relative_residual(self) -> float:
        """RMS residual relative to the RMS command [-]."""
        return self.rms_residual / self.scale

    def to_json(self) -> dict:
        out = {
            "log": self.log,
            "method": self.method,
            "motor_dob": self.motor_dob,
            "rms_residual": self.rms_residual,
            "max_residual": self.max_residual,
            "relative_residual": self.relative_residual,
            "match": self.match,
            "tolerance": self.tolerance,
            "format_floor": self.floor,
        }
        if self.diagnosis is not None:
            d = self.diagnosis
            out["diagnosis"] = {
                "explained": d.explained,
                "change": None if d.best is None else d.best.name,
                "value": None if d.best is None else _plain(d.best.value),
                "message": d.message,
                "ties": [t.name for t in d.ties],
            }
        if self.notes:
            out["notes"] = list(self.notes)
        return out


def _plain(v):
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v)
    return v if v is None or isinstance(v, str) else str(v)


def replay(
    spec: ControllerSpec,
    x: ReplayInputs,
    name: str = "log",
    diagnose_mismatch: bool = True,
    resolution: dict | None = None,
) -> ReplayResult:
    """Replay a log's sensors through ``spec`` and compare with its logged command.

    The replay matches when the RMS residual is below the tolerance
    ``max(MATCH_RTOL * RMS command, FLOOR_FACTOR * floor)``, where ``floor`` combines the
    residual that the log's number format alone causes (:func:`rounding_floor`: the
    logger's decimals propagated through the controller) and the floating-point
    disagreement of two exact implementations of the controller on this log
    (:func:`implementation_floor`).

    Parameters
    ----------
    spec : ControllerSpec
        The controller the log's sidecar names.
    x : ReplayInputs
        Logged signals (see :func:`replay_inputs`).
    name : str
        Name of the log for the result.
    diagnose_mismatch : bool
        Run :func:`diagnose` when the replay does not match.
    resolution : dict, optional
        The log's resolution ``{"angle": rad, "torque": N m}`` (the sidecar's
        ``[experiment] log_resolution``), see :func:`rounding_floor`.
    """
    notes = []
    if x.dt > 0 and abs(spec.sample_time - x.dt) > 1e-3 * x.dt:
        notes.append(
            f"the sidecar's sample_time {spec.sample_time:.6g} s differs from the log's period {x.dt:.6g} s; "
            "the controller is discretized at the sidecar's"
        )
    command = np.asarray(reconstruct(spec, x), dtype=float)
    rms, mx = residual_stats(x.tau_m, command, x.present)
    scale = _scale(x.tau_m)
    floor_format, digits = rounding_floor(spec, x, resolution, command=command)
    floor = math.hypot(floor_format, implementation_floor(spec, x, command))
    tolerance = max(MATCH_RTOL * scale, FLOOR_FACTOR * floor)
    match = bool(rms <= tolerance)
    diag = None
    if not match and diagnose_mismatch:
        diag = diagnose(spec, x, rms, tolerance)
    return ReplayResult(
        log=name,
        method=spec.method,
        motor_dob=bool(spec.motor_dob),
        rms_residual=rms,
        max_residual=mx,
        scale=scale,
        match=match,
        command=command,
        tolerance=tolerance,
        floor=floor,
        digits=digits,
        diagnosis=diag,
        notes=tuple(notes),
    )


# ------------------------------------------------------------------ load disturbance from a log
@dataclass(frozen=True)
class DisturbanceEstimate:
    """The load disturbance recovered from a log with the load-side model.

    ``d_L = T_S - (J_L s^2 + D_L s) theta_L`` (paper eq. 2), every signal
    low-passed by the same zero-phase Butterworth filter (offline, so no phase lag),
    the derivatives by central differences.

    Attributes
    ----------
    t : ndarray
        Time from the first sample [s].
    d_hat : ndarray
        Recovered disturbance [N m] (includes load-side friction and the torque
        sensor's offset, which the model leaves out).
    freq_hz, amplitude, phase, offset : float
        Sine fitted to ``d_hat``: ``offset + amplitude sin(2 pi freq_hz t + phase)``
        [Hz, N m, rad, N m].
    cutoff_hz : float
        Cut-off of the low-pass [Hz].
    d_logged : ndarray or None
        The log's ``d_l`` [N m] when present.
    rms_error : float or None
        RMS of ``d_hat`` minus the equally filtered logged ``d_l`` [N m], away from
        the edges (``valid``); None without ``d_l``.
    rms_logged : float or None
        RMS of the filtered logged ``d_l`` over the same samples [N m].
    valid : slice
        Samples away from the filter's edge transients.
    rms_error_centered : float or None
        ``rms_error`` after removing the mean error (the torque sensor's offset) [N m].
    """

    t: np.ndarray
    d_hat: np.ndarray
    freq_hz: float
    amplitude: float
    phase: float
    offset: float
    cutoff_hz: float
    d_logged: np.ndarray | None = None
    rms_error: float | None = None
    rms_logged: float | None = None
    valid: slice = field(default_factory=lambda: slice(None))
    rms_error_centered: float | None = None

    @property
    def relative_error(self) -> float | None:
        """``rms_error / rms_logged`` [-], None without a logged ``d_l``."""
        if self.rms_error is None or not self.rms_logged:
            return None
        return self.rms_error / self.rms_logged

    def to_json(self) -> dict:
        return {
            "freq_hz": self.freq_hz,
            "amplitude": self.amplitude,
            "phase": self.phase,
            "offset": self.offset,
            "cutoff_hz": self.cutoff_hz,
            "rms_error": self.rms_error,
            "rms_error_centered": self.rms_error_centered,
            "relative_error": self.relative_error,
        }


class SineBasis:
    """The centred sine and cosine of ``2 pi freq_hz t`` and their Gram matrix: the least-squares
    sine ``a sin + b cos + offset`` of any signal on this time grid (:meth:`fit`).

    Centring the sine and cosine projects out the constant and leaves a 2 x 2 system (well
    conditioned once the record spans a fair part of a period), whose solution is the
    least-squares one. This replaces ``numpy.linalg.lstsq`` on the ``n x 3`` design, whose SVD
    and copies cost several times the sines themselves on long records; and one basis serves
    every signal on the same grid at the same frequency (the controller variants' responses).
    A nearly singular system (a record far shorter than the period, a zero frequency) goes to
    ``lstsq``.

    ``buffers``: two arrays like ``t`` to hold the sine and cosine (reused over the trial
    frequencies of a search: a fresh array of a long record costs its page faults again).
    """

    def __init__(self, t: np.ndarray, freq_hz: float, buffers=None):
        t = np.asarray(t, dtype=float)
        s, c = (np.empty_like(t), np.empty_like(t)) if buffers is None else buffers
        np.multiply(t, 2.0 * np.pi * freq_hz, out=c)
        np.sin(c, out=s)
        np.cos(c, out=c)
        self.t, self.freq_hz = t, float(freq_hz)
        self.ms, self.mc = (float(s.mean()), float(c.mean())) if len(t) else (0.0, 0.0)
        s -= self.ms
        c -= self.mc
        self.s, self.c = s, c
        self.sss, self.scc, self.ssc = float(s @ s), float(c @ c), float(s @ c)
        self.det = self.sss * self.scc - self.ssc * self.ssc
        self.singular = not self.det > 1e-6 * self.sss * self.scc

    def fit(self, y: np.ndarray, y_mean: float | None = None, centred: bool = False, work=None):
        """``(a, b, offset, sse)`` of ``y`` (``y_mean``: its mean; ``centred``: ``y`` is already
        minus its mean). ``work`` (an array like ``t``) asks for the residual sum of squares
        ``sse`` (else None), computed there."""
        y = np.asarray(y, dtype=float)
        if y_mean is None:
            y_mean = float(y.mean()) if len(y) else 0.0
        if self.singular:
            return self._lstsq(y + y_mean if centred else y, work is not None)
        s, c = self.s, self.c
        if centred:
            ssy, scy = float(s @ y), float(c @ y)
        else:  # s . (y - mean) without the copy
            ssy, scy = float(s @ y) - y_mean * float(s.sum()), float(c @ y) - y_mean * float(c.sum())
        a = (self.scc * ssy - self.ssc * scy) / self.det
        b = (self.sss * scy - self.ssc * ssy) / self.det
        off = y_mean - a * self.ms - b * self.mc
        if work is None:
            return a, b, off, None
        r = work  # minus the residual, a s + b c - (y - mean), in blocks: no temporary of the record's size
        step = 1 << 16
        for i in range(0, len(r), step):
            j = i + step
            ri = r[i:j]
            np.multiply(s[i:j], a, out=ri)
            ri -= y[i:j]
            if not centred:
                ri += y_mean
            ri += b * c[i:j]
        return a, b, off, float(r @ r)

    def _lstsq(self, y: np.ndarray, sse: bool):
        D = np.column_stack([self.s + self.ms, self.c + self.mc, np.ones_like(self.t)])
        (a, b, off), *_ = np.linalg.lstsq(D, y, rcond=None)
        if not sse:
            return float(a), float(b), float(off), None
        r = y - D @ np.array([a, b, off])
        return float(a), float(b), float(off), float(r @ r)


#: Samples per block of :class:`_GridSums` (the record is a matrix of blocks times this).
_GRID_BLOCK = 4096
#: A time grid is uniform for :class:`_GridSums` when no stamp is further than this many sample
#: periods from ``t0 + k h`` (float64 stamps of a clock are within about 1e-9 of them).
_GRID_TOL = 1e-8
#: Periodogram peaks of the zero-padded record within this factor of the largest are checked on
#: the record's own bins (:func:`_peak_bin`); more candidates than :data:`_PEAK_CANDIDATES` and
#: the record's own periodogram is computed.
_PEAK_SHARE = 0.5
_PEAK_CANDIDATES = 64


class _GridSums:
    """Sums over a uniform grid ``t_k = t0 + k h`` at any angular frequency ``w``:
    ``sum y_k exp(i w t_k)`` and ``sum t_k y_k exp(i w t_k)`` of one signal ``y`` and the same
    sums of ones, without evaluating a sine per sample.

    With ``k = m B + j`` (blocks of :data:`_GRID_BLOCK` samples),
    ``exp(i w t_k) = exp(i w (t0 + m B h)) exp(i w j h)``: the signal as an ``M x B`` matrix
    times the ``B`` phasors of one block (one matrix product, a pass over the record), then
    weighted by the ``M`` block phasors. The phasors are products of two exponentials of
    float64 arguments: within a few units of 1e-16 of ``exp(i w t_k)``, as accurate as
    ``numpy.sin`` of the rounded argument ``w t_k``.
    """

    def __init__(self, t0: float, h: float, y: np.ndarray, block: int = _GRID_BLOCK):
        n = len(y)
        self.t0, self.h, self.n = float(t0), float(h), n
        self.B = B = min(block, max(n, 1))
        self.M = M = n // B
        self.Y = y[: M * B].reshape(M, B)
        self.tail = y[M * B :]
        self.j = np.arange(B, dtype=float)
        self.m = np.arange(M, dtype=float)
        self.k_tail = np.arange(M * B, n, dtype=float)

    def _block(self, w: float):
        j, m = self.j, self.m
        E = np.exp(1j * (w * self.h) * j)  # phasors within a block
        P = np.exp(1j * (w * self.t0 + (w * self.h * self.B) * m))  # block phasors
        tm = self.t0 + (self.h * self.B) * m  # block start times
        return E, P, tm

    def signal(self, w: float) -> tuple[complex, complex]:
        """``(sum y exp(i w t), sum t y exp(i w t))``."""
        E, P, tm = self._block(w)
        W = np.empty((self.B, 4))
        W[:, 0], W[:, 1] = E.real, E.imag
        W[:, 2], W[:, 3] = self.j * E.real, self.j * E.imag
        G = self.Y @ W if self.M else np.zeros((0, 4))
        inner = G[:, 0] + 1j * G[:, 1]
        inner_j = G[:, 2] + 1j * G[:, 3]
        s0 = complex(P @ inner)
        s1 = complex(P @ (tm * inner + self.h * inner_j))
        if len(self.tail):
            tk = self.t0 + self.h * self.k_tail
            e = np.exp(1j * w * tk)
            s0 += complex(self.tail @ e)
            s1 += complex((tk * self.tail) @ e)
        return s0, s1

    def ones(self, w: float) -> tuple[complex, complex]:
        """``(sum exp(i w t), sum t exp(i w t))``."""
        E, P, tm = self._block(w)
        se, sje = E.sum(), self.j @ E
        s0 = complex(P.sum() * se) if self.M else 0j
        s1 = complex(P @ (tm * se + self.h * sje)) if self.M else 0j
        if len(self.tail):
            tk = self.t0 + self.h * self.k_tail
            e = np.exp(1j * w * tk)
            s0 += complex(e.sum())
            s1 += complex(tk @ e)
        return s0, s1


def _uniform_grid(t: np.ndarray) -> tuple[float, float] | None:
    """``(t0, h)`` when ``t`` is ``t0 + k h`` to :data:`_GRID_TOL` of a period, else None."""
    n = len(t)
    if n < 2:
        return None
    t0 = float(t[0])
    h = (float(t[-1]) - t0) / (n - 1)
    if not (h > 0 and math.isfinite(h)):
        return None
    step = 1 << 18
    for i in range(0, n, step):
        k = np.arange(i, min(i + step, n), dtype=float)
        if not np.max(np.abs(t[i : i + step] - (t0 + h * k))) <= _GRID_TOL * h:
            return None
    return t0, h


def _explained(g: _GridSums, w: float, n: int, y_sum: float) -> tuple[float, float]:
    """``(E, dE/dw)``: the sum of squares of ``y`` (centred) that the least-squares sine at the
    angular frequency ``w`` explains, and its derivative; ``sse = sum yc^2 - E``.

    The centred sine and cosine of :class:`SineBasis` in closed form from the grid sums: their
    Gram matrix ``G`` and products ``u`` with ``y``; ``E = u' G^-1 u`` and
    ``dE = 2 v' du - v' dG v`` with ``v = G^-1 u`` (the fitted sine and cosine amplitudes).
    """
    Q, R1 = g.signal(w)
    Z0, T1 = g.ones(w)
    Z2, T2 = g.ones(2.0 * w)
    Sc, Ss = Z0.real, Z0.imag  # sums of the cosine and the sine
    dSc, dSs = -T1.imag, T1.real
    cc, ss, sc = 0.5 * (n + Z2.real), 0.5 * (n - Z2.real), 0.5 * Z2.imag
    dcc, dss, dsc = -T2.imag, T2.imag, T2.real
    sss, scc, ssc = ss - Ss * Ss / n, cc - Sc * Sc / n, sc - Ss * Sc / n
    dsss, dscc = dss - 2.0 * Ss * dSs / n, dcc - 2.0 * Sc * dSc / n
    dssc = dsc - (dSs * Sc + Ss * dSc) / n
    ssy, scy = Q.imag - Ss * y_sum / n, Q.real - Sc * y_sum / n
    dssy, dscy = R1.real - dSs * y_sum / n, -R1.imag - dSc * y_sum / n
    det = sss * scc - ssc * ssc
    a = (scc * ssy - ssc * scy) / det
    b = (sss * scy - ssc * ssy) / det
    E = a * ssy + b * scy
    dE = 2.0 * (a * dssy + b * dscy) - (a * a * dsss + 2.0 * a * b * dssc + b * b * dscc)
    return E, dE


def _peak_bin(yw: np.ndarray) -> int:
    """``argmax |rfft(yw)|`` over the bins ``k >= 1`` (the periodogram's largest peak).

    A record whose length has a large prime factor makes that FFT slow (Bluestein's
    algorithm; 1.2 s at 6 M samples against 0.14 s for a fast length): the record is
    transformed zero-padded to a fast length instead, whose spectrum samples the same
    transform a little more finely, and the record's own bins around every padded peak within
    :data:`_PEAK_SHARE` of the largest are computed exactly (:class:`_GridSums` at their
    frequencies); their largest is the peak. Too many candidates: the record's own FFT.
    """
    from scipy.fft import next_fast_len

    from sysid.longfft import rfft

    n = len(yw)
    L = next_fast_len(n, real=True)
    if L == n or n < 2 * _GRID_BLOCK:
        spec = np.abs(rfft(yw))
        spec[0] = 0.0
        return int(np.argmax(spec))
    spec = np.abs(rfft(yw, L))
    spec[0] = 0.0
    cand = np.flatnonzero(spec >= _PEAK_SHARE * spec.max())
    del spec
    ks = np.unique(np.clip(np.floor(cand * (n / L)).astype(np.int64)[:, None] + np.arange(-1, 3), 1, n // 2))
    if len(ks) > _PEAK_CANDIDATES:
        spec = np.abs(rfft(yw))
        spec[0] = 0.0
        return int(np.argmax(spec))
    g = _GridSums(0.0, 1.0, yw)
    mags = [abs(g.signal(-2.0 * np.pi * k / n)[0]) for k in ks]
    return int(ks[int(np.argmax(mags))])


def _frequency_search(t, yc, k: int, df: float, buffers, work) -> float:
    """The least-squares frequency in ``[(k - 1) df, (k + 1) df]`` (at least ``df / 4``): a
    bounded minimization of the residual sum of squares.

    On a uniform grid the residual is ``sum yc^2 - E`` with ``E`` the explained sum of squares in
    closed form from the grid's sums (:func:`_explained`, a pass over the record per trial
    frequency, no sines): the bounded search on ``-E`` to 1e-5 of a bin, then the root of
    ``dE/df`` by Brent's root finder next to it, to the last bits of the frequency (the residual
    itself is flat there: its minimum is defined to about 1e-13 of a bin by rounding). Otherwise,
    or without a sign change of the derivative there: the bounded search on the residual
    computed from the sines of every trial frequency, to 1e-10 of a bin.
    """
    from scipy.optimize import brentq

    lo, hi = max((k - 1) * df, 0.25 * df), (k + 1) * df
    grid = _uniform_grid(t) if len(t) >= 2 * _GRID_BLOCK else None
    if grid is not None:
        g = _GridSums(grid[0], grid[1], yc)
        n, y_sum = len(yc), float(yc.sum())
        ex = lambda f: _explained(g, 2.0 * np.pi * f, n, y_sum)  # noqa: E731
        res = minimize_scalar(lambda f: -ex(f)[0], bounds=(lo, hi), method="bounded", options={"xatol": 1e-5 * df})
        w = 1e-4 * df + 1e-7 * abs(res.x)  # beyond the search's tolerance (it adds sqrt(eps) |f|)
        a, b = max(lo, res.x - w), min(hi, res.x + w)
        if ex(a)[1] > 0 > ex(b)[1]:
            f = float(brentq(lambda f: ex(f)[1], a, b, xtol=1e-15 * b, rtol=4.0 * np.finfo(float).eps, maxiter=200))
            return f, g
    res = minimize_scalar(
        lambda f: SineBasis(t, f, buffers).fit(yc, 0.0, centred=True, work=work)[3],
        bounds=(lo, hi),
        method="bounded",
        options={"xatol": 1e-10 * df},
    )
    return float(res.x), None


def _grid_fit(g: _GridSums, w: float, n: int, y_sum: float):
    """``(a, b, mean sin, mean cos)`` of the least-squares ``a sin + b cos + offset`` of ``y``
    (the grid sums' signal) at the angular frequency ``w``, in closed form from the grid sums as
    in :func:`_explained` (the numbers of :meth:`SineBasis.fit` to the sums' rounding), or None
    where :class:`SineBasis` would take its ``lstsq`` (a nearly singular system)."""
    Q, _ = g.signal(w)
    Z0, _ = g.ones(w)
    Z2, _ = g.ones(2.0 * w)
    Sc, Ss = Z0.real, Z0.imag
    cc, ss, sc = 0.5 * (n + Z2.real), 0.5 * (n - Z2.real), 0.5 * Z2.imag
    sss, scc, ssc = ss - Ss * Ss / n, cc - Sc * Sc / n, sc - Ss * Sc / n
    det = sss * scc - ssc * ssc
    if not det > 1e-6 * sss * scc:
        return None
    ssy, scy = Q.imag - Ss * y_sum / n, Q.real - Sc * y_sum / n
    return (scc * ssy - ssc * scy) / det, (sss * scy - ssc * ssy) / det, Ss / n, Sc / n


def _hanning(n: int) -> np.ndarray:
    """``numpy.hanning(n)``, its formula ``0.5 + 0.5 cos(pi k / (n - 1))`` (``k = 1 - n, 3 - n, ...,
    n - 1``) computed in place in one array (numpy's makes four temporaries of the record's size)."""
    if n <= 1:
        return np.hanning(n)
    w = np.arange(1 - n, n, 2).astype(float)
    w *= np.pi
    w /= n - 1
    np.cos(w, out=w)
    w *= 0.5
    w += 0.5
    return w


def fit_sine(
    t: np.ndarray, y: np.ndarray, freq_hz: float | None = None, basis: SineBasis | None = None
) -> tuple[float, float, float, float]:
    """Least-squares sine ``offset + amplitude sin(2 pi f t + phase)``.

    Without ``freq_hz`` the frequency is the least-squares one near the largest periodogram
    peak (Hann window, DC excluded): within a bin of it, where the sum of squares the sine
    explains is largest (:func:`_frequency_search`). ``basis`` (a :class:`SineBasis` of ``t``
    at ``freq_hz``) saves computing the sines again for another signal on the same grid.

    Returns
    -------
    freq_hz, amplitude, phase, offset : float
        [Hz], [units of y], [rad], [units of y].
    """
    t = np.asarray(t, dtype=float)
    y = np.asarray(y, dtype=float)
    if freq_hz is None:
        n = len(y)
        dt = float(np.median(np.diff(t)))
        y_mean = float(y.mean())
        yc = y - y_mean
        yw = _hanning(n)
        yw *= yc
        k = _peak_bin(yw)
        del yw
        df = 1.0 / (n * dt)
        if k == 0:
            return 0.0, 0.0, 0.0, y_mean
        buffers = (np.empty_like(t), np.empty_like(t))
        work = np.empty_like(t)
        freq_hz, g = _frequency_search(t, yc, k, df, buffers, work)
        del work
        # on a uniform grid the coefficients come from the search's grid sums: no sines of the record
        fit = None if g is None else _grid_fit(g, 2.0 * np.pi * freq_hz, n, float(yc.sum()))
        if fit is not None:
            a, b, ms, mc = fit
            c = y_mean - a * ms - b * mc
        else:
            a, b, c, _ = SineBasis(t, freq_hz, buffers).fit(yc, y_mean, centred=True)
    else:
        if basis is None or basis.freq_hz != float(freq_hz) or basis.t is not t and not np.array_equal(basis.t, t):
            basis = SineBasis(t, freq_hz)
        a, b, c, _ = basis.fit(y)
    return float(freq_hz), float(np.hypot(a, b)), float(np.arctan2(b, a)), float(c)


def estimate_disturbance(
    t: np.ndarray,
    tau_s: np.ndarray,
    theta_l: np.ndarray,
    J_L: float,
    D_L: float,
    d_l: np.ndarray | None = None,
    cutoff_hz: float = 30.0,
    freq_hz: float | None = None,
) -> DisturbanceEstimate:
    """Recover the load disturbance d_L [N m] from a log's torque sensor and load encoder.

    Parameters
    ----------
    t : ndarray
        Time [s] (regular sampling assumed; the median step is used).
    tau_s, theta_l : ndarray
        Joint torque [N m] and load-side angle [rad].
    J_L, D_L : float
        Identified load inertia [kg m^2] and load viscous friction [N m s/rad].
    d_l : ndarray, optional
        The applied disturbance [N m], when the log has it, for comparison.
    cutoff_hz : float
        Cut-off of the 4th-order zero-phase Butterworth low-pass [Hz]; keep it
        well above the disturbance and below the encoder-noise region.
    freq_hz : float, optional
        Disturbance frequency [Hz] for the sine fit (estimated when None).
    """
    from scipy.signal import butter, sosfiltfilt

    t = np.asarray(t, dtype=float)
    n = len(t)
    dt = float(np.median(np.diff(t)))
    fs = 1.0 / dt
    if not 0.0 < cutoff_hz < 0.5 * fs:
        raise InputError(f"disturbance cut-off {cutoff_hz!r} Hz: expected between 0 and the Nyquist frequency {0.5 * fs:g} Hz")
    if n < 64:
        raise InputError(f"disturbance estimate: {n} samples, expected at least 64")
    sos = butter(4, cutoff_hz, fs=fs, output="sos")
    padlen = min(n - 1, int(3 * fs / cutoff_hz))
    lp = lambda y: sosfiltfilt(sos, np.asarray(y, dtype=float), padlen=padlen)  # noqa: E731
    th = lp(theta_l - theta_l[0])
    ts = lp(tau_s)
    vel = np.gradient(th, dt)
    acc = np.empty_like(th)
    a = acc[1:-1]  # (th[2:] - 2 th[1:-1] + th[:-2]) / dt^2, in place (no temporaries of the record)
    np.multiply(th[1:-1], 2.0, out=a)
    np.subtract(th[2:], a, out=a)
    a += th[:-2]
    a /= dt * dt
    acc[0], acc[-1] = acc[1], acc[-2]
    # d_hat = ts - J_L acc - D_L vel, in place over the filtered torque
    acc *= J_L
    d_hat = ts
    d_hat -= acc
    vel *= D_L
    d_hat -= vel
    del acc, vel, a
    tt = t - t[0]
    edge = min(int(2 * fs / cutoff_hz), n // 4)
    valid = slice(edge, n - edge)
    f, amp, ph, off = fit_sine(tt[valid], d_hat[valid], freq_hz)
    rms_error = rms_logged = rms_centered = None
    d_logged = None
    if d_l is not None:
        d_logged = np.asarray(d_l, dtype=float)
        ref = lp(d_logged)
        err = d_hat[valid] - ref[valid]
        rms_error = float(np.sqrt(np.mean(err * err)))
        err = err - err.mean()
        rms_centered = float(np.sqrt(np.mean(err * err)))
        rms_logged = float(np.sqrt(np.mean(ref[valid] ** 2)))
    return DisturbanceEstimate(
        tt, d_hat, f, amp, ph, off, float(cutoff_hz), d_logged, rms_error, rms_logged, valid, rms_centered
    )
