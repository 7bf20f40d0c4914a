"""The periodic FRF at the lines of a lightly damped resonance, against a noise-free simulation.

The paper bench without friction and cogging (current-loop noise, sensor noise, quantized
encoders), one excitation, new noise in every run. The truth is the same bench noise free, with
five transient periods dropped (the resonance's transient decays by a factor 21 per period).
Per line, over the runs, the error of the estimate must be unbiased and its mean square must be
the variance the estimator reports (``noise_var``), within the sampling error of the runs.

Away from the resonance this holds. At the resonance (40.0 Hz, 3 dB bandwidth 1 Hz, narrower
than the 4 Hz of free bins the local polynomial spans) it does not, which is what biases D_M on
this bench (docs/identification.md, "What biases D_M on the quiet paper bench"): after the one
declared transient period the resonance's transient remainder is a fixed error of several
actual standard deviations, the polynomial cannot follow it and its misfit inflates the noise
estimate there 20-50 times; with the transient gone, the noise estimate at the peak line is 3
times too small and at its flanks 2-3 times too large (the current noise's response has the
resonance's narrow peak, and the free bins average it). The test at the resonance is marked as
an expected failure (strict: it reports when a fix makes it pass).
"""

import numpy as np
import pytest

from sysid.excitation import design_multisine
from sysid.periodic import frf_periodic
from sysid.simulator import Friction, multisine_run, paper_bench

FS = 10000.0
RUNS = 30
OUTPUTS = ("theta_m", "theta_l", "tau_s")
#: a calibrated line's mean square error over its variance is Gamma(RUNS, 1/RUNS): with 30 runs
#: below 0.45 or above 2.2 with probability below 1e-4 per line
RATIO_RANGE = (0.45, 2.2)
#: RUNS |mean error|^2 / (mean square spread about it) is about exponential(1): above 12 with
#: probability 6e-6 per line
BIAS_LIMIT = 12.0


def _bench_frfs():
    ms = design_multisine(FS, int(FS), 1.0, 300.0, spacing="log", n_lines=150, rms=0.5, seed=3)
    quiet = dict(motor_friction=Friction(), load_friction=Friction(), ripple_amplitude=0.0)

    def frf(cfg, transient):
        sl = multisine_run(cfg, ms, periods=8, transient_periods=1, realizations=1)
        y = np.column_stack([sl.frame[c].to_numpy() for c in OUTPUTS])
        return frf_periodic(sl.frame["tau_m"].to_numpy(), y, fs=FS, samples_per_period=int(FS), lines=ms.lines,
                            transient_periods=transient, outputs=OUTPUTS)

    truth = frf(paper_bench(fs=FS, seed=0, current_noise=0.0, tau_s_noise=0.0, counts_m=0, counts_l=0, **quiet), 5)
    runs = [frf(paper_bench(fs=FS, seed=100 + k, **quiet), 1) for k in range(RUNS)]
    return truth, runs


@pytest.fixture(scope="module")
def bench_frfs():
    return _bench_frfs()


def _line_checks(truth, runs, band):
    sel = (truth.f >= band[0]) & (truth.f <= band[1])
    E = np.array([r.G[sel] - truth.G[sel] for r in runs])  # (runs, lines, outputs)
    V = np.array([r.noise_var[sel] for r in runs])
    ratio = (np.abs(E) ** 2).mean(axis=0) / V.mean(axis=0)
    mean = E.mean(axis=0)
    bias = len(runs) * np.abs(mean) ** 2 / (np.abs(E - mean) ** 2).mean(axis=0)
    return truth.f[sel], ratio, bias


def _assert_calibrated(f, ratio, bias):
    lo, hi = RATIO_RANGE
    bad = [(float(fk), [round(float(v), 2) for v in r], [round(float(b), 1) for b in bb])
           for fk, r, bb in zip(f, ratio, bias) if np.any((r < lo) | (r > hi) | (bb > BIAS_LIMIT))]
    assert not bad, f"lines (Hz, mean square error / noise_var per output, bias statistic per output): {bad}"


def test_lines_away_from_the_resonance_are_unbiased_with_the_reported_variance(bench_frfs):
    truth, runs = bench_frfs
    for band in ((5.0, 30.0), (60.0, 200.0)):
        _assert_calibrated(*_line_checks(truth, runs, band))


@pytest.mark.xfail(strict=True, reason="resonance narrower than the local polynomial's free bins: transient "
                   "remainder after the declared period, noise variance averaged over the peak (not yet fixed)")
def test_lines_at_a_lightly_damped_resonance_are_unbiased_with_the_reported_variance(bench_frfs):
    truth, runs = bench_frfs
    _assert_calibrated(*_line_checks(truth, runs, (37.0, 43.0)))
