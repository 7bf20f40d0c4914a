"""Periodic multisine excitation: design, crest-factor minimization, period detection.

A multisine of period ``N`` samples at sample rate ``fs`` [Hz] is

    x[n] = sum_k A_k cos(2 pi k n / N + phi_k),    n = 0 .. N-1,

with excited lines ``k`` (integer FFT bins, frequency ``k fs / N`` [Hz]), peak
amplitudes ``A_k`` [N m] and phases ``phi_k`` [rad]. Its rms is
``sqrt(sum A_k^2 / 2)``. Because every line falls on a bin of the period, an
integer number of periods has no leakage.

Grids: ``"full"`` excites every eligible bin, ``"odd"`` odd bins only (even
bins then detect even-order nonlinear distortion), ``"random-odd"`` odd bins
with one random line left out of every group of consecutive odd lines (the
omitted odd bins detect odd-order distortion).

The sidecar ``[excitation]`` table (docs/file-formats.md and the simulator) is written by
:meth:`Multisine.to_table` and read by :meth:`Multisine.from_table`.

The design and analysis functions are pure. The two I/O helpers at the end
(:func:`write_excitation`, :func:`read_excitation_csv`) go through
:mod:`sysid.fileio` and :mod:`sysid.logs`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from .errors import InputError

__all__ = [
    "Multisine",
    "design_multisine",
    "select_lines",
    "schroeder_phases",
    "minimize_crest",
    "crest_factor",
    "detect_period",
    "guess_grid",
    "excited_lines",
    "far_above",
    "line_power",
    "write_excitation",
    "read_excitation_csv",
    "GRIDS",
    "SPACINGS",
    "PHASES",
    "CRESTS",
]

GRIDS = ("full", "odd", "random-odd")
SPACINGS = ("linear", "log")
PHASES = ("random", "schroeder")
CRESTS = ("none", "clip", "lp")

_TWO_PI = 2.0 * math.pi


def crest_factor(x) -> float:
    """Crest factor ``max|x| / rms(x)`` of a sampled signal (dimensionless).

    The mean is not removed. Returns ``nan`` for an all-zero or empty signal.
    """
    x = np.asarray(x, dtype=float)
    if x.size == 0:
        return float("nan")
    rms = math.sqrt(float(np.mean(x * x)))
    if rms == 0.0:
        return float("nan")
    return float(np.max(np.abs(x)) / rms)


def _synthesize(n: int, lines: np.ndarray, amplitudes: np.ndarray, phases: np.ndarray) -> np.ndarray:
    """One period (``n`` samples) of ``sum A cos(2 pi k t / n + phi)`` by inverse real FFT."""
    spec = np.zeros(n // 2 + 1, dtype=complex)
    spec[lines] = 0.5 * n * amplitudes * np.exp(1j * phases)
    return np.fft.irfft(spec, n)


@dataclass(frozen=True, eq=False)
class Multisine:
    """A periodic multisine (one realization).

    Attributes
    ----------
    fs : float
        Sample rate [Hz].
    samples_per_period : int
        Period ``N`` [samples].
    lines : ndarray of int
        Excited FFT bins ``k`` (strictly increasing, ``1 <= k < N/2``); frequency ``k fs / N`` [Hz].
    amplitudes : ndarray of float
        Peak amplitude of each line [N m].
    phases : ndarray of float
        Phase of each line [rad] (cosine convention).
    grid : str
        ``"full"``, ``"odd"`` or ``"random-odd"``: how the lines were chosen.
    """

    fs: float
    samples_per_period: int
    lines: np.ndarray
    amplitudes: np.ndarray
    phases: np.ndarray
    grid: str = "full"

    def __post_init__(self):
        fs = float(self.fs)
        if not (math.isfinite(fs) and fs > 0):
            raise InputError(f"multisine fs: {self.fs!r} Hz, expected a positive finite sample rate")
        n = self.samples_per_period
        if isinstance(n, float) and n.is_integer():
            n = int(n)
        if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 4:
            raise InputError(f"multisine samples_per_period: {self.samples_per_period!r}, expected an integer >= 4")
        n = int(n)
        lines = np.asarray(self.lines)
        if lines.ndim != 1 or lines.size == 0:
            raise InputError(f"multisine lines: expected a non-empty list of bin indices, got shape {lines.shape}")
        if lines.dtype.kind == "f":
            if not np.all(np.isfinite(lines)) or not np.all(lines == np.round(lines)):
                raise InputError("multisine lines: expected integer bin indices")
        elif lines.dtype.kind not in "iu":
            raise InputError(f"multisine lines: expected integer bin indices, got {lines.dtype}")
        lines = lines.astype(np.int64)
        if lines[0] < 1 or lines[-1] >= (n + 1) // 2 or np.any(np.diff(lines) <= 0):
            raise InputError(
                f"multisine lines: expected strictly increasing bins in [1, {(n + 1) // 2 - 1}] "
                f"for a period of {n} samples, got {lines[0]}..{lines[-1]}"
            )
        amps = np.asarray(self.amplitudes, dtype=float)
        phases = np.asarray(self.phases, dtype=float)
        for name, arr in (("amplitudes", amps), ("phases", phases)):
            if arr.shape != lines.shape:
                raise InputError(f"multisine {name}: {arr.size} values for {lines.size} lines, expected one per line")
            if not np.all(np.isfinite(arr)):
                raise InputError(f"multisine {name}: expected finite values")
        if np.any(amps < 0):
            raise InputError("multisine amplitudes: expected amplitudes >= 0")
        if self.grid not in GRIDS:
            raise InputError(f"multisine grid: {self.grid!r}, expected one of {', '.join(GRIDS)}")
        for name, arr in (("lines", lines), ("amplitudes", amps), ("phases", phases)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "fs", fs)
        object.__setattr__(self, "samples_per_period", n)

    def __eq__(self, other):
        if not isinstance(other, Multisine):
            return NotImplemented
        return (
            self.fs == other.fs
            and self.samples_per_period == other.samples_per_period
            and self.grid == other.grid
            and np.array_equal(self.lines, other.lines)
            and np.array_equal(self.amplitudes, other.amplitudes)
            and np.array_equal(self.phases, other.phases)
        )

    __hash__ = None

    # -------------------------------------------------------------- properties
    @property
    def f(self) -> np.ndarray:
        """Line frequencies [Hz]."""
        return self.lines * (self.fs / self.samples_per_period)

    @property
    def period(self) -> float:
        """Period [s]."""
        return self.samples_per_period / self.fs

    @property
    def df(self) -> float:
        """Frequency resolution ``fs / N`` [Hz]."""
        return self.fs / self.samples_per_period

    @property
    def rms(self) -> float:
        """Signal rms [N m] (exact: ``sqrt(sum A^2 / 2)``)."""
        return math.sqrt(0.5 * float(np.sum(self.amplitudes**2)))

    @property
    def crest_factor(self) -> float:
        """Crest factor of one sampled period (dimensionless)."""
        return crest_factor(self.signal(1))

    # -------------------------------------------------------------- signals
    def signal(self, periods: int = 1) -> np.ndarray:
        """The sampled signal [N m], ``periods * N`` samples starting at phase 0."""
        if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) or periods < 1:
            raise InputError(f"periods: {periods!r}, expected an integer >= 1")
        one = _synthesize(self.samples_per_period, self.lines, self.amplitudes, self.phases)
        return np.tile(one, int(periods))

    def time(self, periods: int = 1) -> np.ndarray:
        """Sample times [s] matching :meth:`signal`."""
        return np.arange(int(periods) * self.samples_per_period) / self.fs

    def with_phases(self, phases) -> "Multisine":
        """The same lines and amplitudes with other phases [rad]."""
        return Multisine(self.fs, self.samples_per_period, self.lines, self.amplitudes, np.asarray(phases, float), self.grid)

    # -------------------------------------------------------------- sidecar
    def to_table(self, signal: str | None = None) -> dict:
        """The sidecar ``[excitation]`` table of this realization.

        Parameters
        ----------
        signal : str, optional
            The logged signal that carries the multisine (``"tau_m"`` open loop,
            ``"r"`` closed loop or an excitation file).
        """
        table = {"kind": "multisine"}
        if signal is not None:
            table["signal"] = str(signal)
        table.update(
            fs=float(self.fs),
            samples_per_period=int(self.samples_per_period),
            grid=self.grid,
            lines=[int(k) for k in self.lines],
            amplitudes=[float(a) for a in self.amplitudes],
            phases=[float(p) for p in self.phases],
        )
        return table

    @classmethod
    def from_table(cls, table: dict, realization: int = 0, where: str = "[excitation]") -> "Multisine":
        """Build from a sidecar ``[excitation]`` table.

        ``phases`` may be a flat list (one realization) or a list of lists (one
        per realization); ``realization`` picks one of the latter.
        ``where`` prefixes error messages (e.g. ``"run.toml [excitation]"``).
        """
        if not isinstance(table, dict):
            raise InputError(f"{where}: expected a table, got {type(table).__name__}")
        kind = table.get("kind", "multisine")
        if kind != "multisine":
            raise InputError(f"{where} kind: {kind!r}, expected 'multisine'")
        for key in ("fs", "samples_per_period", "lines", "amplitudes", "phases"):
            if key not in table:
                raise InputError(f"{where}: key {key!r} is missing")
        phases = table["phases"]
        if not isinstance(phases, (list, tuple)) or len(phases) == 0:
            raise InputError(f"{where} phases: expected a list of phases [rad] or a list of such lists")
        if isinstance(phases[0], (list, tuple)):
            if not isinstance(realization, int) or not 0 <= realization < len(phases):
                raise InputError(f"{where} phases: realization {realization!r} asked, the table has {len(phases)}")
            phases = phases[realization]
        elif realization != 0:
            raise InputError(f"{where} phases: realization {realization!r} asked, the table has one")
        fs = table["fs"]
        n = table["samples_per_period"]
        if isinstance(fs, bool) or not isinstance(fs, (int, float)):
            raise InputError(f"{where} fs: {fs!r}, expected a number [Hz]")
        if isinstance(n, bool) or not isinstance(n, int):
            raise InputError(f"{where} samples_per_period: {n!r}, expected an integer")
        try:
            lines = np.asarray(table["lines"], dtype=float)
            amps = np.asarray(table["amplitudes"], dtype=float)
            ph = np.asarray(phases, dtype=float)
        except (TypeError, ValueError):
            raise InputError(f"{where}: lines, amplitudes and phases must be lists of numbers") from None
        try:
            return cls(float(fs), n, lines, amps, ph, str(table.get("grid", "full")))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None


# ---------------------------------------------------------------- line selection
def _eligible_bins(fs: float, n: int, fmin: float, fmax: float) -> np.ndarray:
    df = fs / n
    kmin = max(1, math.ceil(fmin / df - 1e-9))
    kmax = min(math.floor(fmax / df + 1e-9), (n + 1) // 2 - 1)
    return np.arange(kmin, kmax + 1, dtype=np.int64)


def _pick_linear(cand: np.ndarray, m: int) -> np.ndarray:
    idx = np.round(np.linspace(0, cand.size - 1, m)).astype(int)
    return cand[idx]


def _pick_log(cand: np.ndarray, m: int) -> np.ndarray:
    """``m`` distinct bins from ``cand``, as close to log spacing as the bins allow.

    Where log spacing is finer than the bin spacing (at the bottom), consecutive
    bins are taken instead.
    """
    if m == 1:
        return cand[:1]
    targets = np.exp(np.linspace(math.log(cand[0]), math.log(cand[-1]), m))
    pos = np.searchsorted(cand, targets)
    pos = np.clip(pos, 1, cand.size - 1)
    nearer_left = (targets - cand[pos - 1]) <= (cand[pos] - targets)
    nearest = np.where(nearer_left, pos - 1, pos)
    out = np.empty(m, dtype=int)
    prev = -1
    for i in range(m):
        j = min(max(int(nearest[i]), prev + 1), cand.size - m + i)
        out[i] = j
        prev = j
    return cand[out]


def _drop_random_odd(lines: np.ndarray, group: int, rng: np.random.Generator) -> np.ndarray:
    """Leave out one random line in each complete group of ``group`` consecutive lines."""
    keep = np.ones(lines.size, dtype=bool)
    for g in range(lines.size // group):
        keep[g * group + int(rng.integers(group))] = False
    return lines[keep]


def select_lines(
    fs: float,
    samples_per_period: int,
    fmin: float,
    fmax: float,
    n_lines: int | None = None,
    grid: str = "full",
    spacing: str = "linear",
    group: int = 3,
    seed=None,
) -> np.ndarray:
    """Excited bins of a multisine design (see :func:`design_multisine`).

    Returns
    -------
    ndarray of int
        Strictly increasing bins ``k`` with ``fmin <= k fs / N <= fmax``.

    Raises
    ------
    InputError
        When fewer bins are available than asked for (the message says how many).
    """
    rng = np.random.default_rng(seed)
    cand = _eligible_bins(fs, samples_per_period, fmin, fmax)
    if grid in ("odd", "random-odd"):
        cand = cand[cand % 2 == 1]
    df = fs / samples_per_period
    kind = "odd " if grid != "full" else ""
    if cand.size == 0:
        raise InputError(
            f"--fmin {fmin:g} / --fmax {fmax:g}: no {kind}bin lies in [{fmin:g}, {fmax:g}] Hz at a resolution of "
            f"{df:g} Hz (fs / samples per period); widen the band or lengthen the period"
        )

    def excited(m: int) -> int:
        return m - m // group if grid == "random-odd" else m

    max_excited = excited(cand.size)
    if n_lines is None:
        if spacing == "log":
            raise InputError("--lines: log spacing needs a number of lines")
        m = cand.size
    else:
        if n_lines > max_excited:
            raise InputError(
                f"--lines {n_lines}: only {max_excited} {kind}lines are available between {fmin:g} and {fmax:g} Hz "
                f"at a resolution of {df:g} Hz"
                + (f" (one in {group} left out as detection line)" if grid == "random-odd" else "")
                + "; ask for fewer lines, a wider band or a longer period"
            )
        # smallest candidate count that leaves exactly n_lines excited
        m = n_lines
        while excited(m) < n_lines:
            m += 1
    chosen = cand if m == cand.size else (_pick_log(cand, m) if spacing == "log" else _pick_linear(cand, m))
    if grid == "random-odd":
        chosen = _drop_random_odd(chosen, group, rng)
    return chosen


# ---------------------------------------------------------------- phases
def schroeder_phases(lines, amplitudes, by: str = "bins") -> np.ndarray:
    """Schroeder phases [rad] for lines ``k`` with amplitudes ``A`` (any spacing, any spectrum).

    ``phi_i = -2 pi sum_{l<i} p_l (x_i - x_l)`` with power fractions
    ``p_l = A_l^2 / sum A^2``, where ``x`` is the bin ``k`` (``by="bins"``: the
    instantaneous frequency sweeps the band once per period, dwelling at each
    line in proportion to its power) or the line's index (``by="index"``:
    Schroeder's original formula for harmonic lines, which sweeps within the
    envelope period ``N / d`` of lines spaced ``d`` bins apart). For a flat
    spectrum on consecutive bins both are the classic ``-pi k (k - 1) / F``.
    :func:`design_multisine` uses whichever gives the lower crest factor.
    """
    if by not in ("bins", "index"):
        raise InputError(f"schroeder_phases by={by!r}: expected 'bins' or 'index'")
    a2 = np.asarray(amplitudes, dtype=float) ** 2
    k = np.asarray(lines, dtype=float) if by == "bins" else np.arange(1.0, a2.size + 1.0)
    p = a2 / a2.sum()
    # sum_{l<i} p_l (x_i - x_l) = x_i * P_i - S_i with P, S exclusive cumulative sums
    cp = np.concatenate(([0.0], np.cumsum(p)[:-1]))
    cs = np.concatenate(([0.0], np.cumsum(p * k)[:-1]))
    return np.mod(-_TWO_PI * (k * cp - cs), _TWO_PI)


def _lp_objective(theta, n, lines, amps, p):
    """``log(mean x^p) / p`` and its gradient with respect to the phases."""
    x = _synthesize(n, lines, amps, theta)
    m = np.max(np.abs(x))
    u = x / m
    up1 = u ** (p - 1)
    s = float(np.dot(up1, u))
    value = math.log(s / n) / p + math.log(m)
    # d/dphi_k sum u^p = p/m sum u^(p-1) dx/dphi_k, dx/dphi_k = -A_k sin(2 pi k n/N + phi_k)
    g = np.fft.rfft(up1)[lines]
    dsum = -(p / m) * amps * np.imag(np.exp(1j * theta) * np.conj(g))
    return value, dsum / (p * s / m)


def _minimize_lp(ms: Multisine, p_max: int, maxiter: int) -> np.ndarray:
    from scipy.optimize import minimize

    n, lines, amps = ms.samples_per_period, ms.lines, ms.amplitudes
    theta = ms.phases.astype(float).copy()
    best, best_cf = theta.copy(), crest_factor(_synthesize(n, lines, amps, theta))
    p = 4
    while p <= p_max:
        res = minimize(
            _lp_objective, theta, args=(n, lines, amps, p), jac=True, method="L-BFGS-B", options={"maxiter": maxiter}
        )
        theta = res.x
        cf = crest_factor(_synthesize(n, lines, amps, theta))
        if cf < best_cf:
            best, best_cf = theta.copy(), cf
        p *= 2
    return best


def _minimize_clip(ms: Multisine, iterations: int, stage: int = 50, depth: float = 0.85) -> np.ndarray:
    """Van der Ouderaa style: clip the peaks, keep the phases of the clipped signal, restore amplitudes.

    Clipping is at a fixed level (``depth`` times the best crest factor so far,
    times the rms); every ``stage`` iterations the search restarts from the
    best phases with a level lowered accordingly.
    """
    n, lines, amps = ms.samples_per_period, ms.lines, ms.amplitudes
    rms = ms.rms
    theta = ms.phases.astype(float).copy()
    best, best_cf = theta.copy(), ms.crest_factor
    level = depth * best_cf * rms
    for i in range(iterations):
        x = _synthesize(n, lines, amps, theta)
        cf = crest_factor(x)
        if cf < best_cf:
            best, best_cf = theta.copy(), cf
        if i % stage == stage - 1:
            level = depth * best_cf * rms
            theta = best.copy()
            x = _synthesize(n, lines, amps, theta)
        theta = np.angle(np.fft.rfft(np.clip(x, -level, level))[lines])
    return best


def minimize_crest(ms: Multisine, method: str = "lp", iterations: int | None = None, p_max: int = 256) -> Multisine:
    """Lower the crest factor by changing the phases only.

    The amplitude spectrum is kept exactly (the result is rebuilt from the same
    amplitudes); the returned multisine never has a higher crest factor than
    the one given.

    Parameters
    ----------
    ms : Multisine
        Starting point (Schroeder phases are a good one).
    method : {"lp", "clip"}
        ``"lp"``: minimize the Lp norm of the signal over the phases (analytic
        gradient, L-BFGS) for p = 4, 8, ... ``p_max``, which tends to the peak
        value. ``"clip"``: iterative clipping of the peaks and restoration of
        the amplitude spectrum (Van der Ouderaa et al., 1988).
    iterations : int, optional
        L-BFGS iterations per p (default 100), or clipping iterations (default 1000).
    p_max : int
        Largest p of the Lp method.
    """
    if method == "lp":
        phases = _minimize_lp(ms, p_max, 100 if iterations is None else iterations)
    elif method == "clip":
        phases = _minimize_clip(ms, 1000 if iterations is None else iterations)
    else:
        raise InputError(f"--crest {method!r}: expected one of {', '.join(CRESTS)}")
    out = ms.with_phases(np.mod(phases, _TWO_PI))
    return out if out.crest_factor <= ms.crest_factor else ms


def _check_choice(flag: str, value, choices) -> None:
    if value not in choices:
        raise InputError(f"{flag} {value!r}: expected one of {', '.join(choices)}")


def _check_positive(flag: str, value, unit: str = "") -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{flag} {value!r}: expected a number{unit}") from None
    if not (math.isfinite(v) and v > 0):
        raise InputError(f"{flag} {value!r}: expected a positive finite number{unit}")
    return v


def design_multisine(
    fs: float,
    samples_per_period: int,
    fmin: float,
    fmax: float,
    n_lines: int | None = None,
    grid: str = "full",
    spacing: str = "linear",
    phases: str = "random",
    crest: str = "none",
    rms: float = 1.0,
    seed=None,
    amplitude: Callable[[np.ndarray], np.ndarray] | Sequence[float] | None = None,
    group: int = 3,
) -> Multisine:
    """Design a periodic multisine.

    Parameters
    ----------
    fs : float
        Sample rate [Hz].
    samples_per_period : int
        Period ``N`` [samples]; the frequency resolution is ``fs / N`` [Hz].
    fmin, fmax : float
        Band [Hz]; lines are the bins ``k`` with ``fmin <= k fs / N <= fmax``
        (DC and Nyquist excluded).
    n_lines : int, optional
        Number of excited lines. Default: every eligible bin of the grid
        (linear spacing only). With ``"linear"`` spacing the lines are evenly
        spaced among the eligible bins; with ``"log"`` they are log-spaced and
        distinct: at the bottom, where log spacing is finer than the bins,
        consecutive bins are used. Asking for more lines than there are bins is
        an error that says how many there are.
    grid : {"full", "odd", "random-odd"}
        ``"odd"`` keeps odd bins; ``"random-odd"`` also leaves out one random
        line in each group of ``group`` consecutive odd lines (detection lines
        for odd nonlinear distortion; even bins detect even distortion).
    spacing : {"linear", "log"}
    phases : {"random", "schroeder"}
        Uniform random phases in [0, 2 pi) or Schroeder phases (of the two
        forms of :func:`schroeder_phases`, the one with the lower crest factor).
    crest : {"none", "clip", "lp"}
        Crest-factor minimization over the phases (see :func:`minimize_crest`),
        started from the ``phases`` choice; amplitudes are untouched.
    rms : float
        Signal rms [N m]; the amplitudes are scaled to it.
    seed : int, optional
        Seed of the random line omission and the random phases.
    amplitude : callable or sequence, optional
        Amplitude spectrum shape: a function of frequency [Hz] or one value per
        line; scaled to ``rms``. Default flat.
    group : int
        Size of the random-odd groups (3 or 4 are usual).

    Returns
    -------
    Multisine
    """
    fs = _check_positive("--fs", fs, " [Hz]")
    if isinstance(samples_per_period, bool) or not isinstance(samples_per_period, (int, np.integer)):
        raise InputError(f"--samples {samples_per_period!r}: expected an integer number of samples per period")
    if samples_per_period < 4:
        raise InputError(f"--samples {samples_per_period}: expected at least 4 samples per period")
    n = int(samples_per_period)
    try:
        fmin, fmax = float(fmin), float(fmax)
    except (TypeError, ValueError):
        raise InputError(f"--fmin/--fmax {fmin!r}/{fmax!r}: expected numbers [Hz]") from None
    if not (math.isfinite(fmin) and fmin >= 0):
        raise InputError(f"--fmin {fmin:g}: expected a frequency >= 0 Hz")
    if not (math.isfinite(fmax) and fmax > fmin):
        raise InputError(f"--fmax {fmax:g}: expected a frequency above --fmin {fmin:g} Hz")
    if fmax > fs / 2:
        raise InputError(f"--fmax {fmax:g}: above the Nyquist frequency {fs / 2:g} Hz of --fs {fs:g}")
    if n_lines is not None and (isinstance(n_lines, bool) or not isinstance(n_lines, (int, np.integer)) or n_lines < 1):
        raise InputError(f"--lines {n_lines!r}: expected a positive integer")
    _check_choice("--grid", grid, GRIDS)
    _check_choice("--spacing", spacing, SPACINGS)
    _check_choice("--phases", phases, PHASES)
    _check_choice("--crest", crest, CRESTS)
    rms = _check_positive("--rms", rms, " [N m]")
    if isinstance(group, bool) or not isinstance(group, (int, np.integer)) or group < 2:
        raise InputError(f"group {group!r}: expected an integer >= 2")

    rng = np.random.default_rng(seed)
    lines = select_lines(fs, n, fmin, fmax, n_lines, grid, spacing, int(group), rng)
    f = lines * (fs / n)
    if amplitude is None:
        shape = np.ones(lines.size)
    elif callable(amplitude):
        shape = np.broadcast_to(np.asarray(amplitude(f), dtype=float), lines.shape).copy()
    else:
        shape = np.asarray(amplitude, dtype=float)
        if shape.shape != lines.shape:
            raise InputError(f"amplitude: {shape.size} values for {lines.size} lines, expected one per line")
    if not np.all(np.isfinite(shape)) or np.any(shape < 0) or not np.any(shape > 0):
        raise InputError("amplitude: expected finite, non-negative values, not all zero")
    amps = shape * (rms / math.sqrt(0.5 * float(np.sum(shape**2))))
    if phases == "random":
        ph = rng.uniform(0.0, _TWO_PI, lines.size)
        ms = Multisine(fs, n, lines, amps, ph, grid)
    else:
        ms = min(
            (Multisine(fs, n, lines, amps, schroeder_phases(lines, amps, by), grid) for by in ("bins", "index")),
            key=lambda m: m.crest_factor,
        )
    if crest != "none":
        ms = minimize_crest(ms, crest)
    return ms


# ---------------------------------------------------------------- analysis of logs
def guess_grid(lines, fmin_bin: int | None = None, fmax_bin: int | None = None) -> str:
    """Guess the grid type of a set of excited bins.

    ``"full"`` when even bins are excited, ``"random-odd"`` when only odd bins
    are and odd bins inside the band are left out in a scattered way, ``"odd"``
    otherwise.
    """
    k = np.asarray(lines, dtype=np.int64)
    if k.size == 0:
        return "full"
    if np.any(k % 2 == 0):
        return "full"
    lo = int(k[0]) if fmin_bin is None else fmin_bin
    hi = int(k[-1]) if fmax_bin is None else fmax_bin
    # odd steps between consecutive excited odd lines: 2 = none skipped
    steps = np.diff(k) // 2
    if k.size >= 6 and np.any(steps == 1) and np.any(steps == 2) and np.mean(steps > 1) > 0.1:
        return "random-odd"
    del lo, hi
    return "odd"


#: Least drop [dB] between the excited lines and the rest of a spectrum's content above the noise.
FAR_ABOVE_DB = 10.0


def detect_period(x, dt: float, max_period: int | None = None, threshold: float = 0.5):
    """Find the period and the excited lines of a periodic excitation.

    Parameters
    ----------
    x : array_like
        The signal (e.g. ``r`` or ``tau_m``), uniformly sampled.
    dt : float
        Sample period [s] (only checked; periods are returned in samples).
    max_period : int, optional
        Longest period considered [samples]; default half the signal length
        (two periods are needed to see a repetition).
    threshold : float
        Least normalized autocorrelation at the period (0..1).

    Returns
    -------
    samples_per_period : int or None
        None when the signal is not periodic.
    lines : ndarray of int
        Excited bins relative to that period (``f = k / (N dt)``): bins whose
        energy in the period-averaged spectrum is far above the noise floor and
        far above the rest of the spectrum (:func:`excited_lines`).

    Notes
    -----
    The period is the smallest lag past the autocorrelation's main lobe whose
    normalized autocorrelation is within 10 % of the largest one; the
    normalization over the overlapping part makes a transient at the start and
    a non-integer number of periods cost only a little correlation. The
    integer period is then refined by least squares among the lags next to it
    (differences of samples one or more periods apart, over the multiples that
    still correlate, the first period left out when the log is long enough).
    The lines
    come from the average over the whole periods at the end of the signal; the
    noise floor from the spread between periods (or, with a single period, the
    median bin energy).
    """
    x = np.asarray(x, dtype=float)
    empty = np.zeros(0, dtype=np.int64)
    if not (math.isfinite(float(dt)) and dt > 0):
        raise InputError(f"dt {dt!r}: expected a positive sample period [s]")
    n = x.size
    if n < 8 or not np.all(np.isfinite(x)):
        return None, empty
    x = x - x.mean()
    energy = np.cumsum(x * x)
    if energy[-1] <= 0.0 or math.sqrt(energy[-1] / n) <= 1e-12 * (np.max(np.abs(x)) + 1e-300):
        return None, empty
    lmax = n // 2 if max_period is None else min(int(max_period), n - 2)
    if lmax < 2:
        return None, empty
    nfft = 1 << int(math.ceil(math.log2(2 * n)))
    spec = np.fft.rfft(x, nfft)
    acf = np.fft.irfft(spec * np.conj(spec), nfft)[: lmax + 1]
    lags = np.arange(lmax + 1)
    # energies of the two overlapping parts x[0:n-L] and x[L:n]
    e_head = energy[n - 1 - lags]
    e_tail = energy[-1] - np.concatenate(([0.0], energy[: lmax]))
    with np.errstate(invalid="ignore", divide="ignore"):
        r = acf / np.sqrt(e_head * e_tail)
    r = np.nan_to_num(r, nan=0.0)
    below = np.nonzero(r[1:] <= 0.0)[0]
    if below.size == 0:
        return None, empty  # never decorrelates: drift or DC, not a periodic excitation
    start = int(below[0]) + 1
    if start >= lmax:
        return None, empty
    seg = r[start:]
    top = float(seg.max())
    overlap = n - (start + int(np.argmax(seg)))
    # significance: about overlap / start independent samples (start = width of the main lobe), so a
    # smooth aperiodic signal (a random walk) does not pass for two periods of a slow sine
    if top < max(threshold, 6.0 / math.sqrt(max(overlap, 1)), 2.5 / math.sqrt(max(overlap / start, 1e-9))):
        return None, empty
    cand = np.nonzero(seg >= 0.9 * top)[0]
    # the first cluster of high lags: take its maximum
    first = cand[0]
    end = first
    while end + 1 < seg.size and seg[end + 1] >= 0.9 * top:
        end += 1
    period = start + first + int(np.argmax(seg[first : end + 1]))
    period = _refine_period(x, period, r)
    return period, excited_lines(x, period)


def _refine_period(x: np.ndarray, period: int, r: np.ndarray, span: int = 3, max_lags: int = 8) -> int:
    """Least-squares integer period near ``period``.

    Minimizes the mean squared difference between samples one, two, ...
    periods apart, summed over the multiples ``m P`` that still correlate
    (normalized autocorrelation, ``r`` up to lag ``r.size - 1`` and computed
    beyond, at least 0.8 times the one at ``P``; at most ``max_lags``; a log of
    several realizations with new phases does not repeat across them). For a
    single periodic signal in white noise this is the fold residual, the
    maximum-likelihood period; the multiples pin slow signals down far better
    than the autocorrelation at one lag.
    """
    # leave out up to one period at the start (a transient), keeping two or more periods of the
    # longest candidate in the first window (else hi_lim below would cut the true period off)
    x = x[min(period, max(0, x.size - 2 * (period + span))) :]
    n = x.size

    def corr(lag: int) -> float:
        if lag < r.size:
            return float(r[lag])
        u, v = x[:-lag], x[lag:]
        den = math.sqrt(float(np.dot(u, u)) * float(np.dot(v, v)))
        return float(np.dot(u, v)) / den if den > 0 else 0.0

    lmax = r.size - 1
    r1 = float(r[period])
    multiples = [m for m in range(1, min(n // period, max_lags + 1)) if m == 1 or corr(m * period) >= 0.8 * r1]
    weights = {m: n - m * period for m in multiples}
    cache: dict[int, float] = {}

    def cost(p: int) -> float:
        if p not in cache:
            total = 0.0
            for m in multiples:
                lag = m * p
                if lag >= n:
                    return math.inf
                d = x[lag:] - x[:-lag]
                total += weights[m] * float(np.dot(d, d)) / d.size
            cache[p] = total
        return cache[p]

    lo_lim, hi_lim = 2, max(2, min(lmax, n // 2))
    best = period
    while True:  # hill-climb over windows of +-span until the best lies inside one
        window = range(max(lo_lim, best - span), min(hi_lim, best + span) + 1)
        new = min(window, key=cost)
        if new == best or abs(new - period) > 50 * span:
            return new
        best = new


def far_above(power, candidates, gap_db: float = FAR_ABOVE_DB) -> np.ndarray:
    """The candidate bins that stand far above the rest of them, as a user reads a spectrum.

    Sorted by level, the candidates' levels are cut at the largest drop between neighbours when it
    is at least ``gap_db`` and what lies below is "the rest": no fewer bins than above the cut, and
    filling at least half of the other bins between the lowest and the highest bin above it. The
    bins above the cut are kept (all of them otherwise). A measured current holds the excitation's
    lines and, tens of dB lower but still above the noise, the loop's response at every other bin:
    only the first are the excitation. A design with lines of unequal amplitudes keeps them all.

    Parameters
    ----------
    power : array_like
        Power of every bin (any unit of power).
    candidates : array_like of int
        Indices into ``power`` already above the noise.
    gap_db : float
        Least drop [dB] that separates excited lines from the rest.
    """
    cand = np.asarray(candidates, dtype=np.int64)
    if cand.size < 2:
        return cand
    level = 10.0 * np.log10(np.maximum(np.asarray(power, dtype=float)[cand], 1e-300))
    order = np.argsort(level)[::-1]
    drops = level[order[:-1]] - level[order[1:]]
    i = int(np.argmax(drops))
    if drops[i] < gap_db:
        return cand
    upper, lower = cand[order[: i + 1]], cand[order[i + 1 :]]
    lo, hi = int(upper.min()), int(upper.max())
    others = hi - lo + 1 - upper.size
    inside = int(np.count_nonzero((lower > lo) & (lower < hi)))
    if lower.size < upper.size or others == 0 or inside < 0.5 * others:
        return cand
    return np.sort(upper)


def line_power(x, period: int) -> tuple[np.ndarray, float]:
    """Power of the period-averaged spectrum at bins 1 .. period/2 - 1 and its noise floor.

    Averages the whole periods at the end of ``x`` (leaving out the earliest one when there are three
    or more); the floor is the median over bins of the mean's variance across periods (with one period,
    the median bin power), at least 1e-12 of the largest power.
    """
    x = np.asarray(x, dtype=float)
    m = x.size // period
    if m < 1:
        return np.zeros(0), 0.0
    if m >= 3:
        m -= 1  # the earliest whole period may still hold a start-up transient
    blocks = x[x.size - m * period :].reshape(m, period)
    spectra = np.fft.rfft(blocks, axis=1)[:, 1 : (period + 1) // 2]
    mean = spectra.mean(axis=0)
    power = np.abs(mean) ** 2
    if power.size == 0:
        return power, 0.0
    if m >= 2:
        # variance of the mean per bin, averaged over bins: a robust floor
        var = np.sum(np.abs(spectra - mean) ** 2, axis=0) / (m - 1) / m
        floor = float(np.median(var))
    else:
        floor = float(np.median(power))
    return power, max(floor, 1e-12 * float(power.max()))


def excited_lines(x, period: int, ratio: float = 100.0) -> np.ndarray:
    """Bins excited in a signal of known period [samples].

    The bins of the period-averaged spectrum (:func:`line_power`) whose power exceeds ``ratio``
    times the noise floor, and of those the ones far above the rest (:func:`far_above`).
    """
    power, floor = line_power(x, period)
    if power.size == 0:
        return np.zeros(0, dtype=np.int64)
    above = np.nonzero(power > ratio * floor)[0]
    return (far_above(power, above) + 1).astype(np.int64)


# ---------------------------------------------------------------- I/O helpers
def write_excitation(
    path: str | Path, multisine: Multisine, periods: int = 1, signal: str = "r", extra: dict | None = None
) -> tuple[Path, Path]:
    """Write ``periods`` periods as CSV (columns ``t`` [s], ``r`` [N m]) and its sidecar TOML.

    The sidecar (``LOG.toml`` next to the CSV) holds the ``[excitation]`` table
    (with ``periods``, one realization starting at row 0) plus the tables of
    ``extra`` (e.g. ``provenance``). Both files are written atomically.
    Returns the CSV and sidecar paths.
    """
    import pandas as pd

    from .fileio import write_csv, write_toml
    from .logs import sidecar_path

    path = Path(path)
    if isinstance(periods, bool) or not isinstance(periods, (int, np.integer)) or periods < 1:
        raise InputError(f"--periods {periods!r}: expected an integer >= 1")
    table = multisine.to_table(signal=signal)
    table.update(periods=int(periods), transient_periods=0, realizations=1, start_samples=[0])
    frame = pd.DataFrame({"t": multisine.time(int(periods)), signal: multisine.signal(int(periods))})
    doc = {"excitation": table}
    if extra:
        doc.update(extra)
    side = sidecar_path(path)
    write_csv(path, frame, float_format="%.17g")
    write_toml(side, doc)
    return path, side


def read_excitation_csv(path: str | Path, realization: int = 0, meta: str | Path | None = None) -> Multisine:
    """Read an excitation file written by ``sysid excite`` (or any log with an ``[excitation]`` sidecar).

    The definition comes from the sidecar's ``[excitation]`` table; the CSV
    (columns ``t`` [s] and the table's ``signal``, default ``r`` [N m]) is
    checked against it: its sample period must match ``fs`` and its first
    period must match the definition.
    """
    from .logs import read_log

    log = read_log(path, meta=meta, min_samples=4)
    if "excitation" not in log.meta:
        raise InputError(f"{path}: no [excitation] table in its sidecar {log.meta_path or 'TOML (none found)'}")
    where = f"{log.meta_path} [excitation]"
    ms = Multisine.from_table(log.meta["excitation"], realization=realization, where=where)
    name = log.meta["excitation"].get("signal", "r")
    x = log.signal(name)
    if abs(log.dt * ms.fs - 1.0) > 1e-6:
        raise InputError(f"{path}: sample period {log.dt:.9g} s does not match {where} fs = {ms.fs:g} Hz")
    if x.size < ms.samples_per_period:
        raise InputError(
            f"{path}: {x.size} samples, expected at least one period of {ms.samples_per_period} ({where})"
        )
    one = ms.signal(1)
    err = float(np.max(np.abs(x[: one.size] - one)))
    if err > 1e-6 * float(np.max(np.abs(one))):
        raise InputError(f"{path}: column {name!r} does not match the multisine defined in {where} (max error {err:.3g})")
    return ms
