"""Non-periodic excitation: band-limited noise and swept sines (chirps).

Many users excite a joint with filtered noise or a chirp rather than a multisine. Neither is an
integer number of periods, so their FRFs come from the non-periodic estimators
(:mod:`sysid.nonperiodic`). The signals here are what the simulator drives its benches with
(``sysid simulate noise`` and ``sysid simulate chirp``); their sidecar ``[excitation]`` table
(:meth:`NoiseExcitation.to_table`, :meth:`ChirpExcitation.to_table`) records the design and has
no ``samples_per_period``, so the FRF estimator treats the log as non-periodic.

Both are pure functions of their settings and a seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .errors import InputError

__all__ = ["NoiseExcitation", "ChirpExcitation", "SWEEPS"]

#: Sweep laws of :class:`ChirpExcitation`.
SWEEPS = ("log", "linear")


def _positive(name: str, value, integer: bool = False) -> float:
    if isinstance(value, bool):
        raise InputError(f"parameter {name}: {value!r}, expected a positive number")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"parameter {name}: {value!r}, expected a positive number") from None
    if not (math.isfinite(v) and v > 0) or (integer and v != int(v)):
        raise InputError(f"parameter {name}: {value!r}, expected a positive {'integer' if integer else 'finite number'}")
    return v


@dataclass(frozen=True)
class NoiseExcitation:
    """Gaussian white noise through a Butterworth low-pass, scaled to an rms.

    Attributes
    ----------
    fs : float
        Sample rate [Hz].
    duration : float
        Length [s].
    cutoff : float
        Low-pass corner (-3 dB) [Hz], below ``fs / 2``.
    order : int
        Butterworth order (4: the power falls 80 dB per decade above the corner).
    rms : float
        Root mean square of the signal [N m].
    seed : int
        Seed of the noise.
    """

    fs: float
    duration: float
    cutoff: float = 300.0
    order: int = 4
    rms: float = 0.3
    seed: int = 0

    def __post_init__(self) -> None:
        fs = _positive("fs", self.fs)
        _positive("duration", self.duration)
        _positive("order", self.order, integer=True)
        _positive("rms", self.rms)
        if not 0 < _positive("cutoff", self.cutoff) < fs / 2:
            raise InputError(f"parameter cutoff: {self.cutoff!r} Hz, expected below fs / 2 = {fs / 2:g} Hz")
        if self.samples < 64:
            raise InputError(f"parameter duration: {self.duration!r} s gives {self.samples} samples, expected >= 64")

    @property
    def samples(self) -> int:
        return int(round(self.duration * self.fs))

    def signal(self) -> np.ndarray:
        """The excitation, one value per sample [N m]."""
        from scipy.signal import butter, sosfilt

        n = self.samples
        rng = np.random.default_rng(np.random.SeedSequence([int(self.seed), 0x6E6F]))
        settle = int(math.ceil(20 * self.fs / self.cutoff))  # the filter's start transient, left out
        sos = butter(int(self.order), self.cutoff, fs=self.fs, output="sos")
        x = sosfilt(sos, rng.standard_normal(n + settle))[settle:]
        return x * (self.rms / x.std())

    def to_table(self) -> dict:
        """The sidecar ``[excitation]`` table (no period: a non-periodic log)."""
        return {"kind": "noise", "signal": "tau_m", "fs": float(self.fs), "samples": self.samples,
                "filter": "butterworth", "order": int(self.order), "cutoff": float(self.cutoff),
                "rms": float(self.rms), "seed": int(self.seed)}


@dataclass(frozen=True)
class ChirpExcitation:
    """A swept sine from ``fmin`` to ``fmax`` over ``duration``, then ``tail`` seconds of zero input.

    ``sweep="log"``: the frequency grows exponentially (the same time per octave, the input's
    power density falling as 1/f); ``"linear"``: at a constant rate. The amplitude is
    ``sqrt(2) rms`` during the sweep. The zero tail lets the joint's vibration decay before the
    record ends.

    Attributes
    ----------
    fs, duration : float
        Sample rate [Hz], length of the sweep [s] (the tail comes on top).
    fmin, fmax : float
        Start and end frequency [Hz], ``0 < fmin < fmax < fs / 2``.
    rms : float
        Root mean square during the sweep [N m].
    sweep : str
        ``"log"`` or ``"linear"``.
    tail : float
        Seconds of zero input after the sweep (default 0).
    """

    fs: float
    duration: float
    fmin: float = 0.5
    fmax: float = 300.0
    rms: float = 0.3
    sweep: str = "log"
    tail: float = 0.0

    def __post_init__(self) -> None:
        fs = _positive("fs", self.fs)
        _positive("duration", self.duration)
        _positive("rms", self.rms)
        lo, hi = _positive("fmin", self.fmin), _positive("fmax", self.fmax)
        if not lo < hi < fs / 2:
            raise InputError(f"parameters fmin, fmax: {lo:g}, {hi:g} Hz, expected 0 < fmin < fmax < fs / 2 = {fs / 2:g} Hz")
        if self.sweep not in SWEEPS:
            raise InputError(f"parameter sweep: {self.sweep!r}, expected one of {', '.join(SWEEPS)}")
        t = float(self.tail)
        if not (math.isfinite(t) and t >= 0):
            raise InputError(f"parameter tail: {self.tail!r}, expected a non-negative number of seconds")
        if int(round(self.duration * fs)) < 64:
            raise InputError(f"parameter duration: {self.duration!r} s, expected at least 64 samples")

    @property
    def samples(self) -> int:
        return int(round(self.duration * self.fs)) + int(round(self.tail * self.fs))

    def signal(self) -> np.ndarray:
        """The excitation, one value per sample [N m]."""
        from scipy.signal import chirp

        m = int(round(self.duration * self.fs))
        t = np.arange(m) / self.fs
        method = "logarithmic" if self.sweep == "log" else "linear"
        x = math.sqrt(2.0) * self.rms * chirp(t, self.fmin, self.duration, self.fmax, method=method, phi=-90.0)
        return np.concatenate([x, np.zeros(self.samples - m)])

    def to_table(self) -> dict:
        """The sidecar ``[excitation]`` table (no period: a non-periodic log)."""
        return {"kind": "chirp", "signal": "tau_m", "fs": float(self.fs), "samples": self.samples,
                "sweep": self.sweep, "fmin": float(self.fmin), "fmax": float(self.fmax),
                "duration": float(self.duration), "tail": float(self.tail), "rms": float(self.rms)}
