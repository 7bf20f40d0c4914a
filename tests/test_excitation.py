"""Multisine design, crest-factor minimization, period detection, sidecar round trip, `sysid excite`."""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
import tomli_w
from hypothesis import HealthCheck, assume, event, given, settings
from hypothesis import strategies as st

from sysid.errors import InputError
from sysid.excitation import (
    Multisine,
    crest_factor,
    design_multisine,
    detect_period,
    guess_grid,
    minimize_crest,
    read_excitation_csv,
    schroeder_phases,
    write_excitation,
)

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def _line_spectrum(ms: Multisine):
    """Amplitudes and phases at the lines, measured by an FFT of one period (independent of the synthesis)."""
    x = ms.signal(1)
    n = ms.samples_per_period
    X = np.fft.fft(x)[ms.lines] * 2.0 / n
    return np.abs(X), np.angle(X)


@st.composite
def designs(draw):
    fs = draw(st.sampled_from([1000.0, 2000.0, 10000.0]))
    n = draw(st.integers(64, 4096))
    df = fs / n
    kmax = (n + 1) // 2 - 1
    k1 = draw(st.integers(1, max(1, kmax // 2)))
    k2 = draw(st.integers(k1 + 8, kmax)) if k1 + 8 <= kmax else kmax
    assume(k2 > k1)
    # band edges between bins, or exactly on them
    fmin = (k1 - draw(st.sampled_from([0.0, 0.5]))) * df
    fmax = (k2 + draw(st.sampled_from([0.0, 0.4]))) * df
    fmax = min(fmax, fs / 2)
    grid = draw(st.sampled_from(["full", "odd", "random-odd"]))
    spacing = draw(st.sampled_from(["linear", "log"]))
    avail = sum(1 for k in range(k1, k2 + 1) if grid == "full" or k % 2 == 1)
    if grid == "random-odd":
        avail -= avail // 3
    assume(avail >= 1)
    n_lines = draw(st.one_of(st.none(), st.integers(1, avail))) if spacing == "linear" else draw(st.integers(1, avail))
    return dict(
        fs=fs, samples_per_period=n, fmin=fmin, fmax=fmax, n_lines=n_lines, grid=grid, spacing=spacing,
        phases=draw(st.sampled_from(["random", "schroeder"])), rms=draw(st.floats(1e-3, 1e3)),
        seed=draw(st.integers(0, 2**32 - 1)),
    )


@FAST
@given(designs())
def test_design_laws(kw):
    ms = design_multisine(**kw)
    x = ms.signal(1)
    # rms as requested, in the sampled signal
    assert math.sqrt(np.mean(x**2)) == pytest.approx(kw["rms"], rel=1e-9)
    # lines in the band, on the grid, distinct and increasing
    f = ms.f
    assert np.all(f >= kw["fmin"] - 1e-9) and np.all(f <= kw["fmax"] + 1e-9)
    assert np.all(np.diff(ms.lines) > 0) and ms.lines[0] >= 1 and ms.lines[-1] < ms.samples_per_period / 2
    if kw["grid"] != "full":
        assert np.all(ms.lines % 2 == 1)
    if kw["n_lines"] is not None:
        assert ms.lines.size == kw["n_lines"]
    # the signal carries exactly the designed line spectrum and nothing else
    amp, _ = _line_spectrum(ms)
    np.testing.assert_allclose(amp, ms.amplitudes, rtol=1e-9, atol=1e-12 * kw["rms"])
    X = np.fft.rfft(x)
    off = np.ones(X.size, bool)
    off[ms.lines] = False
    assert np.max(np.abs(X[off])) < 1e-9 * np.max(np.abs(X))
    # periodic: two periods are the first repeated
    np.testing.assert_array_equal(ms.signal(2)[: ms.samples_per_period], ms.signal(2)[ms.samples_per_period :])


@FAST
@given(st.integers(200, 3000), st.integers(0, 2**32 - 1), st.sampled_from([3, 4]))
def test_random_odd_leaves_one_detection_line_per_group(n, seed, group):
    fs = 1000.0
    ms = design_multisine(fs, n, 0.0, fs / 2, grid="random-odd", seed=seed, group=group)
    odd = np.arange(1, (n + 1) // 2, 2)
    excited = set(ms.lines.tolist())
    assert not any(k % 2 == 0 for k in excited)  # even bins detect even distortion
    full_groups = odd.size // group
    for g in range(full_groups):
        members = odd[g * group : (g + 1) * group]
        assert sum(k in excited for k in members) == group - 1  # exactly one odd detection line
    assert all(k in excited for k in odd[full_groups * group :])
    assert guess_grid(ms.lines) == "random-odd"


def test_random_odd_with_n_lines_excites_exactly_n():
    for n_lines in (1, 2, 3, 50, 200):
        ms = design_multisine(10000, 10000, 1, 1000, n_lines=n_lines, grid="random-odd", spacing="log", seed=1)
        assert ms.lines.size == n_lines


def test_log_spacing_is_log_at_the_top_and_dense_at_the_bottom():
    ms = design_multisine(10000, 10000, 1, 1000, n_lines=200, spacing="log")
    k = ms.lines
    assert k[0] == 1 and k[-1] == 1000 and k.size == 200
    # where log spacing is finer than a bin the lines are consecutive bins
    assert np.all(np.diff(k[:20]) == 1)
    # at the top the ratio of neighbours is the same: (1000 / k_i) ** (1 / (200 - i)) per step
    ratios = k[-50:][1:] / k[-50:][:-1]
    assert np.std(ratios) / np.mean(ratios) < 0.01
    assert guess_grid(k) == "full"


def test_too_many_lines_says_how_many_there_are():
    with pytest.raises(InputError, match=r"--lines 300: only 250 odd lines"):
        design_multisine(1000, 1000, 1, 500, n_lines=300, grid="odd", spacing="log")
    with pytest.raises(InputError, match=r"--lines 20: only 10 lines .* resolution of 1 Hz"):
        design_multisine(1000, 1000, 1, 10, n_lines=20)


@pytest.mark.parametrize(
    "kw, pattern",
    [
        (dict(fs=-1.0), r"--fs"),
        (dict(fmax=600.0), r"--fmax 600: above the Nyquist"),
        (dict(fmin=5.0, fmax=4.0), r"--fmax 4: expected a frequency above --fmin"),
        (dict(grid="even"), r"--grid 'even'"),
        (dict(spacing="exp"), r"--spacing 'exp'"),
        (dict(phases="zero"), r"--phases 'zero'"),
        (dict(crest="min"), r"--crest 'min'"),
        (dict(rms=0.0), r"--rms"),
        (dict(n_lines=0), r"--lines 0"),
        (dict(samples_per_period=2), r"--samples 2"),
        (dict(fmin=0.1, fmax=0.5), r"no bin lies in"),
    ],
)
def test_bad_design_arguments_name_the_flag(kw, pattern):
    args = dict(fs=1000.0, samples_per_period=1000, fmin=1.0, fmax=100.0) | kw
    with pytest.raises(InputError, match=pattern):
        design_multisine(**args)


def test_schroeder_is_the_classic_formula_on_consecutive_flat_lines():
    F = 57
    k = np.arange(1, F + 1)
    classic = -np.pi * k * (k - 1) / F
    for by in ("bins", "index"):
        phi = schroeder_phases(k, np.ones(F), by=by)
        np.testing.assert_allclose(np.exp(1j * phi), np.exp(1j * classic), atol=1e-12)
    # on lines spaced d bins apart the index form is the classic one (the envelope repeats every N / d)
    phi = schroeder_phases(2 * k + 1, np.ones(F), by="index")
    np.testing.assert_allclose(np.exp(1j * phi), np.exp(1j * classic), atol=1e-12)


@settings(max_examples=15, deadline=None)
@given(st.integers(10, 150), st.integers(0, 2**32 - 1))
def test_schroeder_crest_below_random_on_average(n_lines, seed):
    # Schroeder's low-crest property holds for flat amplitudes on a uniform grid (random phases give a crest
    # factor near sqrt(2 ln N)); on a grid of uneven steps (56 lines over 1023 bins: steps of 18 and 19) it
    # does not, so the band is chosen to make every step the same
    fs, n = 1000.0, 2048
    step = (n // 2 - 2) // (n_lines - 1)
    f_max = (1 + step * (n_lines - 1)) * fs / n
    design = design_multisine(fs, n, fs / n, f_max, n_lines=n_lines, phases="schroeder")
    assert np.unique(np.diff(design.lines)).tolist() == [step]
    rand = [
        design_multisine(fs, n, fs / n, f_max, n_lines=n_lines, phases="random", seed=seed + i).crest_factor
        for i in range(10)
    ]
    assert design.crest_factor < np.mean(rand)


@settings(max_examples=8, deadline=None)
@given(
    st.integers(5, 40),
    st.sampled_from(["lp", "clip"]),
    st.sampled_from(["random", "schroeder"]),
    st.integers(0, 2**32 - 1),
    st.booleans(),
)
def test_crest_minimization_keeps_the_amplitude_spectrum_and_lowers_the_crest(n_lines, method, start, seed, shaped):
    n = 256
    amplitude = (lambda f: 1.0 / (1.0 + f / 50.0)) if shaped else None
    ms = design_multisine(1000.0, n, 1.0, 400.0, n_lines=n_lines, phases=start, seed=seed, amplitude=amplitude)
    out = minimize_crest(ms, method, iterations=20 if method == "lp" else 200, p_max=32)
    # the amplitude spectrum is untouched (same stored amplitudes, and measured so in the signal)
    np.testing.assert_array_equal(out.amplitudes, ms.amplitudes)
    np.testing.assert_array_equal(out.lines, ms.lines)
    amp, _ = _line_spectrum(out)
    np.testing.assert_allclose(amp, ms.amplitudes, rtol=1e-9, atol=1e-12)
    assert math.sqrt(np.mean(out.signal() ** 2)) == pytest.approx(ms.rms, rel=1e-9)
    assert out.crest_factor <= ms.crest_factor + 1e-12


def test_crest_minimization_beats_schroeder_on_a_log_multisine():
    ms = design_multisine(10000, 2000, 5, 1000, n_lines=60, spacing="log", phases="schroeder")
    for method, iterations in (("lp", 40), ("clip", 400)):
        out = minimize_crest(ms, method, iterations=iterations, p_max=64)
        assert out.crest_factor < 0.8 * ms.crest_factor, method
        np.testing.assert_array_equal(out.amplitudes, ms.amplitudes)
    # through design_multisine (default effort)
    out = design_multisine(10000, 2000, 5, 1000, n_lines=60, spacing="log", phases="schroeder", crest="clip")
    assert out.crest_factor < 0.8 * ms.crest_factor


def test_crest_factor_function():
    t = np.arange(1000) / 1000
    assert crest_factor(np.sin(2 * np.pi * 5 * t)) == pytest.approx(math.sqrt(2), rel=1e-6)
    assert crest_factor(np.ones(10)) == 1.0
    assert math.isnan(crest_factor(np.zeros(10)))


# ---------------------------------------------------------------- period detection
@st.composite
def periodic_logs(draw):
    n = draw(st.integers(60, 3000))
    grid = draw(st.sampled_from(["full", "odd", "random-odd"]))
    kmax = (n + 1) // 2 - 1
    hi = draw(st.integers(min(8, kmax), kmax))
    ms = design_multisine(1.0, n, 0.0, hi / n, grid=grid, seed=draw(st.integers(0, 2**32 - 1)))
    periods = draw(st.floats(2.3, 6.0)) if draw(st.booleans()) else float(draw(st.integers(3, 6)))
    transient = draw(st.integers(0, n // 2))
    noise = draw(st.sampled_from([0.0, 0.01, 0.1, 0.3]))
    seed = draw(st.integers(0, 2**32 - 1))
    return ms, periods, transient, noise, seed


@settings(max_examples=60, deadline=None)
@given(periodic_logs())
def test_detect_period_recovers_period_and_lines(case):
    ms, periods, transient, noise, seed = case
    n = ms.samples_per_period
    rng = np.random.default_rng(seed)
    body = np.resize(ms.signal(1), int(periods * n))  # non-integer number of periods
    # start-up transient: something else for a while (here a decaying unrelated noise burst)
    head = rng.standard_normal(transient) * np.exp(-np.arange(transient) / max(transient / 3, 1))
    x = np.concatenate([head, body]) + noise * ms.rms * rng.standard_normal(transient + body.size)
    # the true period is N / gcd(N, lines): a multisine on even bins only repeats every N / 2
    g = math.gcd(n, *[int(k) for k in ms.lines])
    period, lines = detect_period(x, 1e-4)
    # Is the period resolvable to the sample? Misfolding by one sample costs the fold residual
    # b = (mean squared sample-to-sample step) * P * sum_m (m - mean m)^2 over the M periods, while noise
    # moves the residual difference of neighbouring candidates by about sigma^2 sqrt(n) + 2 sigma sqrt(b).
    P = n // g
    sig = noise * ms.rms
    steps = np.mean(np.diff(ms.signal(2)) ** 2)
    mm = np.arange(x.size // P)
    b = steps * P * np.sum((mm - mm.mean()) ** 2)
    spread = sig**2 * math.sqrt(x.size) + 2 * sig * math.sqrt(b)
    if b > 10 * spread:
        event("period exact")
        assert period == P
    else:  # slow signal in much noise: the error is of the order sqrt(spread / b) samples
        event("period near")
        assert period is not None and abs(period - P) <= max(3, 4 * math.sqrt(spread / b))
    # line detection, when the per-line SNR of the period average is high enough to promise it
    m = (x.size // period) - (1 if x.size // period >= 3 else 0)
    snr = period * np.min(ms.amplitudes) ** 2 * m / (4 * (noise * ms.rms) ** 2) if noise else np.inf
    if snr > 1e4 and transient <= x.size - (x.size // period) * period + (period if x.size // period >= 3 else 0):
        event("lines checked")
        np.testing.assert_array_equal(lines, ms.lines // g)


@settings(max_examples=30, deadline=None)
@given(st.integers(100, 20000), st.integers(0, 2**32 - 1), st.sampled_from(["white", "walk", "chirp"]))
def test_detect_period_finds_none_in_aperiodic_signals(n, seed, kind):
    rng = np.random.default_rng(seed)
    if kind == "white":
        x = rng.standard_normal(n)
    elif kind == "walk":
        x = np.cumsum(rng.standard_normal(n))
    else:
        t = np.arange(n) / n
        x = np.sin(2 * np.pi * (2 + 0.2 * n * t) * t) + 0.01 * rng.standard_normal(n)
    period, lines = detect_period(x, 1e-3)
    assert period is None and lines.size == 0


def test_detect_period_constant_and_short():
    assert detect_period(np.ones(1000), 1e-3)[0] is None
    assert detect_period(np.zeros(3), 1e-3)[0] is None
    with pytest.raises(InputError, match="dt"):
        detect_period(np.ones(100), 0.0)


def test_detect_period_respects_max_period():
    ms = design_multisine(1000.0, 500, 1.0, 200.0, seed=2)
    x = ms.signal(4)
    assert detect_period(x, 1e-3)[0] == 500
    assert detect_period(x, 1e-3, max_period=400)[0] is None


# ---------------------------------------------------------------- sidecar table
@FAST
@given(designs())
def test_table_round_trip_through_toml(kw):
    ms = design_multisine(**kw)
    table = ms.to_table(signal="tau_m")
    assert set(table) == {"kind", "signal", "fs", "samples_per_period", "grid", "lines", "amplitudes", "phases"}
    back = Multisine.from_table(tomllib.loads(tomli_w.dumps({"excitation": table}))["excitation"])
    assert back == ms
    np.testing.assert_array_equal(back.signal(1), ms.signal(1))


def test_from_table_nested_phases_picks_the_realization():
    a = design_multisine(1000.0, 200, 1.0, 100.0, seed=1)
    b = a.with_phases(design_multisine(1000.0, 200, 1.0, 100.0, seed=2).phases)
    table = a.to_table("tau_m") | {
        "phases": [list(a.phases), list(b.phases)], "periods": 8, "transient_periods": 1, "realizations": 2,
        "start_samples": [0, 1600],
    }
    assert Multisine.from_table(table) == a
    assert Multisine.from_table(table, realization=1) == b
    with pytest.raises(InputError, match="realization 2"):
        Multisine.from_table(table, realization=2)


@pytest.mark.parametrize(
    "change, pattern",
    [
        (dict(lines=None), "key 'lines' is missing"),
        (dict(kind="chirp"), "kind: 'chirp'"),
        (dict(samples_per_period=200.5), "samples_per_period"),
        (dict(amplitudes=[1.0]), "amplitudes: 1 values"),
        (dict(lines=[0, 1, 2]), "lines: expected strictly increasing"),
        (dict(phases=["a"]), "lists of numbers"),
        (dict(grid="weird"), "grid"),
    ],
)
def test_from_table_bad_tables(change, pattern):
    table = design_multisine(1000.0, 200, 1.0, 10.0, seed=1).to_table()
    for k, v in change.items():
        if v is None:
            del table[k]
        else:
            table[k] = v
    with pytest.raises(InputError, match=pattern) as info:
        Multisine.from_table(table, where="x.toml [excitation]")
    assert str(info.value).startswith("x.toml [excitation]")


def test_write_and_read_excitation(tmp_path):
    ms = design_multisine(2000.0, 400, 5.0, 500.0, grid="odd", phases="schroeder")
    csv, side = write_excitation(tmp_path / "ms.csv", ms, periods=3)
    assert side == tmp_path / "ms.toml"
    back = read_excitation_csv(csv)
    assert back == ms
    doc = tomllib.loads(side.read_text())
    assert doc["excitation"]["periods"] == 3 and doc["excitation"]["signal"] == "r"
    # a CSV that does not match its sidecar is refused
    text = csv.read_text().splitlines()
    text[5] = text[5].split(",")[0] + ",123.0"
    csv.write_text("\n".join(text) + "\n")
    with pytest.raises(InputError, match="does not match"):
        read_excitation_csv(csv)


# ---------------------------------------------------------------- CLI
def test_cli_excite_writes_csv_and_sidecar(tmp_path, cli_run):
    out = tmp_path / "exc.csv"
    code, stdout, err = cli_run(
        ["excite", "--fs", "5000", "--period", "0.4", "--fmin", "5", "--fmax", "1000", "--lines", "60",
         "--grid", "random-odd", "--spacing", "log", "--phases", "schroeder", "--crest", "clip", "--rms", "2.5",
         "--periods", "4", "--seed", "7", "--out", out, "--json"]
    )
    assert code == 0, err
    import json

    summary = json.loads(stdout)
    assert summary["n_lines"] == 60 and summary["samples_per_period"] == 2000 and summary["periods"] == 4
    ms = read_excitation_csv(out)
    assert ms.lines.size == 60 and ms.grid == "random-odd" and np.all(ms.lines % 2 == 1)
    assert ms.rms == pytest.approx(2.5, rel=1e-12) and summary["crest_factor"] == pytest.approx(ms.crest_factor)
    import pandas as pd

    frame = pd.read_csv(out)
    assert list(frame.columns) == ["t", "r"] and len(frame) == 8000
    np.testing.assert_allclose(frame["r"].to_numpy(), ms.signal(4), atol=1e-12)
    doc = tomllib.loads((tmp_path / "exc.toml").read_text())
    assert "provenance" in doc and doc["excitation"]["samples_per_period"] == 2000
    # the same seed gives the same file
    out2 = tmp_path / "exc2.csv"
    cli_run(["excite", "--fs", "5000", "--period", "0.4", "--fmin", "5", "--fmax", "1000", "--lines", "60",
             "--grid", "random-odd", "--spacing", "log", "--phases", "schroeder", "--crest", "clip", "--rms", "2.5",
             "--periods", "4", "--seed", "7", "--out", out2, "--quiet"])
    assert out2.read_bytes() == out.read_bytes()


@pytest.mark.parametrize(
    "args, flag",
    [
        (["--fs", "abc"], "--fs"),
        (["--fs", "-10"], "--fs"),
        (["--period", "0.12345"], "--period"),
        (["--period", "1", "--samples", "100"], "--samples"),
        (["--samples", "1.5"], "--samples"),
        (["--fmax", "6000"], "--fmax"),
        (["--fmin", "x"], "--fmin"),
        (["--lines", "5000"], "--lines 5000"),
        (["--grid", "even"], "--grid"),
        (["--spacing", "exp"], "--spacing"),
        (["--phases", "zero"], "--phases"),
        (["--crest", "max"], "--crest"),
        (["--rms", "-1"], "--rms"),
        (["--periods", "0"], "--periods"),
        (["--seed", "s"], "--seed"),
        (["--out", "x.txt"], "--out"),
        (["--spacing", "log"], "--lines"),
    ],
)
def test_cli_excite_bad_flags_exit_2_one_line(tmp_path, cli_run, args, flag):
    out = ["--out", tmp_path / "e.csv"] if "--out" not in args else []
    code, stdout, err = cli_run(["excite", *args, *out])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sysid: error:") and flag in lines[0], err
    assert list(tmp_path.iterdir()) == []


def test_detect_period_across_realizations_with_new_phases():
    """Simulator-style logs: two realizations of 4 periods, the second with fresh random phases.

    The signal repeats within a realization but not across: the period must still come out exact
    (folding everything together, as a single-realization ML estimator does, picks N - 1 for seed 5).
    """
    ms = design_multisine(10000.0, 5000, 2.0, 1000.0, n_lines=150, spacing="log", grid="random-odd",
                          phases="schroeder", rms=0.2, seed=4)
    for seed in range(8):
        rng = np.random.default_rng(seed)
        x = np.concatenate([ms.signal(4), ms.with_phases(rng.uniform(0, 2 * np.pi, ms.lines.size)).signal(4)])
        period, lines = detect_period(x, 1e-4)
        assert period == 5000, seed
        np.testing.assert_array_equal(lines, ms.lines)
