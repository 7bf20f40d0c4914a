"""The sample clock behind a log's stamps: slots, period, dropped samples, double stamps.

Truth comes from outside the reader: stamps built here on a known clock, the simulator's
record of the slots it dropped, and the real logs' own documentation (tests/data/README.md).
"""

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sysid.clock import reconstruct_clock
from sysid.errors import InputError
from sysid.logs import read_log

DATA = Path(__file__).parent / "data"
LARA8_J1 = ["t=Timestamp:s", "theta_m=encoder_motorinc_1:counts:16777216", "theta_l=encoder_loadinc_1:counts:16777216",
            "tau_m=target_joint_torque_1", "tau_s=joint_torque_current_1"]
LARA8_J3 = [m.replace("_1", "_3") for m in LARA8_J1]


def _uniform_stamps(n, jitter, rng):
    """Stamps +-jitter/2 about a clock of period 1 (each step within +-jitter of the period)."""
    t = np.arange(n) + rng.uniform(-0.5, 0.5, n) * jitter
    return t - t[0]


def test_line_fit_period_under_uniform_jitter_beats_the_median_step():
    """+-15 % step jitter over 20000 samples: the line's period is within a few of its standard
    errors, and that standard error is the least-squares one for uniform stamp noise."""
    rng = np.random.default_rng(4)
    n, jitter = 20000, 0.15
    med, fit = [], []
    for _ in range(6):
        t = _uniform_stamps(n, jitter, rng)
        c = reconstruct_clock(t)
        assert c.dropped == 0 and c.double_stamps == 0
        np.testing.assert_array_equal(c.slots, np.arange(n))
        # uniform stamps of width jitter: sd jitter / sqrt(12); the slope's se is sd / sqrt(Sxx)
        se = jitter / math.sqrt(12) / math.sqrt(n * (n * n - 1) / 12)
        assert c.period_se == pytest.approx(se, rel=0.1)
        assert abs(c.period_fit - 1) < 4 * se
        fit.append(abs(c.period_fit - 1))
        med.append(abs(np.median(np.diff(t)) - 1))
    assert max(fit) < 3e-7 and max(fit) * 100 < np.median(med)


def _logger_stamps(n, seed, drop_rate=0.02, late_rate=0.007):
    from sysid.simulator import _logger_stamps

    off, kept = _logger_stamps(np.random.default_rng(seed), n, drop_rate, late_rate)
    return (np.arange(n) + off)[kept], np.flatnonzero(kept)


def test_logger_stamps_get_their_slots_back():
    """Late-early pairs, heavy-tailed jitter and 2 % dropped: every sample back in its slot except
    the few whose stamps cannot tell their slot, which are left out."""
    t, truth = _logger_stamps(40000, seed=1)
    for fs in (None, 1.0):
        c = reconstruct_clock(t - t[0], fs=fs)
        wrong = np.count_nonzero(c.slots != truth[c.kept])
        assert wrong <= 2, wrong
        # a stamp late by more than 0.75 periods next to an empty slot cannot tell its slot: left out
        assert c.ambiguous <= 10
        assert c.n_slots == 40000 and c.dropped == 40000 - t.size + c.ambiguous
        assert abs(c.period_fit - 1) < 5 * c.period_se + 1e-9
        assert c.double_stamps == pytest.approx(0.007 * 40000, rel=0.25)


def test_declared_rate_that_the_stamps_do_not_follow_is_refused():
    t = np.arange(200) * 4e-3
    with pytest.raises(InputError, match="stamps follow a clock of 250 Hz.*declares 300 Hz"):
        reconstruct_clock(t, fs=300.0, where="run.csv: column 't'")
    # a 1 kHz clock of which every fourth sample was logged: consistent, but three quarters dropped
    with pytest.raises(InputError, match="597 of 797 clock slots of 0.001 s hold no sample.*is --fs the logger's rate"):
        reconstruct_clock(t, fs=1000.0, where="run.csv: column 't'")


def test_more_than_a_quarter_of_the_slots_empty_is_refused():
    t = np.sort(np.random.default_rng(0).choice(4000, 2000, replace=False)).astype(float)
    with pytest.raises(InputError, match="hold no sample"):
        reconstruct_clock(t - t[0], fs=1.0)


# ---------------------------------------------------------------- time units


def _write(path, frame):
    frame.to_csv(path, index=False)
    return path


def test_integer_epoch_nanoseconds_keep_their_precision(tmp_path):
    """ns since 1970 as integers: the reader subtracts the first stamp in integers. Through float64
    seconds a 1.8e9 s stamp keeps only ~0.24 us; the period then is good to ~1e-12 instead."""
    rng = np.random.default_rng(2)
    n = 4000
    rel = np.round((np.arange(n) + rng.uniform(-0.05, 0.05, n)) * 500_000).astype(np.int64)  # 2 kHz, ns
    epoch = np.int64(1_800_000_000_123_456_789)
    base = pd.DataFrame({"tau_m": np.sin(np.arange(n) * 0.01)})
    p_abs = _write(tmp_path / "epoch.csv", base.assign(stamp_ns=epoch + rel))
    p_rel = _write(tmp_path / "rel.csv", base.assign(stamp_ns=rel))
    a = read_log(p_abs, maps=["t=stamp_ns:ns"])
    b = read_log(p_rel, maps=["t=stamp_ns:ns"])
    assert a.dt == b.dt  # bit for bit: the epoch offset is gone before any float arithmetic
    np.testing.assert_array_equal(a.stamps, b.stamps)
    assert a.stamps[0] == 0.0 and a.dt == pytest.approx(5e-4, rel=1e-6)
    np.testing.assert_allclose(np.diff(a.stamps), np.diff(rel) * 1e-9, rtol=0, atol=1e-15)


def test_iso_8601_stamps_by_unit_and_recognized(tmp_path):
    n = 500
    start = pd.Timestamp("2024-11-30 20:53:20")
    stamps = [(start + pd.Timedelta(microseconds=1000 * i + (7 if i % 3 else 0))).strftime("%Y-%m-%d %H:%M:%S.%f")
              for i in range(n)]
    p = _write(tmp_path / "iso.csv", pd.DataFrame({"when": stamps, "tau_m": np.cos(np.arange(n) * 0.02)}))
    by_unit = read_log(p, maps=["t=when:datetime"])
    recognized = read_log(p, maps=["t=when"])
    for log in (by_unit, recognized):
        assert log.fs == pytest.approx(1000.0, rel=1e-5)
        assert log.stamps[0] == 0.0 and log.stamps[1] == pytest.approx(1.007e-3, abs=1e-12)
    bad = stamps.copy()
    bad[9] = "2024-11-30 25:00:00"
    q = _write(tmp_path / "bad_iso.csv", pd.DataFrame({"when": bad, "tau_m": np.zeros(n)}))
    with pytest.raises(InputError, match="row 10 \\(file line 11\\): '2024-11-30 25:00:00' is not an ISO 8601"):
        read_log(q, maps=["t=when:datetime"])


def test_fs_from_flag_and_sidecar(tmp_path, cli_run):
    n = 400
    t = (np.arange(n) + np.random.default_rng(1).uniform(-0.1, 0.1, n)) * 1e-3
    p = _write(tmp_path / "run.csv", pd.DataFrame({"t": t, "tau_m": np.sin(np.arange(n) * 0.1)}))
    assert read_log(p, fs=1000).dt == 1e-3
    (tmp_path / "run.toml").write_text("[experiment]\nfs = 1000.0\n")
    assert read_log(p).dt == 1e-3 and read_log(p).clock.declared_fs == 1000.0
    code, out, err = cli_run(["info", p, "--fs", "1000", "--json"])
    assert code == 0, err
    info = json.loads(out)
    assert info["fs"] == 1000.0 and info["fs_declared"] == 1000.0 and abs(info["dt_fit"] / 1e-3 - 1) < 1e-4
    before = sorted(x.name for x in tmp_path.iterdir())
    code, out, err = cli_run(["info", p, "--fs", "800"])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "declares 800 Hz" in err
    code, out, err = cli_run(["info", p, "--fs", "fast"])
    assert code == 2 and "--fs: fs = 'fast'; expected a positive sample rate" in err
    assert sorted(x.name for x in tmp_path.iterdir()) == before


# ---------------------------------------------------------------- real logs


def test_lara8_jogging_log_250_hz_with_its_empty_slots(cli_run):
    """The log's documentation (from the source's README): a 4 ms clock; on a 4 ms grid about 19
    slots hold no sample and 8 hold two stamps. A late-early pair leaves one of those empty slots,
    which the reader gives back to the late stamp: dropped + double stamps is the grid's count."""
    code, out, err = cli_run(["info", DATA / "lara8_jogging.csv.gz", "--json"] + [x for m in LARA8_J1 for x in ("--map", m)])
    assert code == 0, err
    info = json.loads(out)
    assert info["fs"] == pytest.approx(250.0, rel=1e-3)
    assert info["rows"] == 1239
    assert info["slots"] == info["rows"] + info["dropped_samples"] - info["ambiguous_stamps"]
    assert abs(info["double_stamps"] - 8) <= 1
    assert abs(info["dropped_samples"] - info["ambiguous_stamps"] + info["double_stamps"] - 19) <= 1
    assert 1 <= info["longest_dropped_run"] <= 3 and info["longest_dropped_run_at"] is not None
    code, text, err = cli_run(["info", DATA / "lara8_jogging.csv.gz"] + [x for m in LARA8_J1 for x in ("--map", m)])
    assert code == 0 and f"{info['dropped_samples']} dropped samples" in text and "double stamps" in text


def test_lara8_application_log_2_ms(cli_run):
    code, out, err = cli_run(["info", DATA / "lara8_application.csv.gz", "--json"] + [x for m in LARA8_J3 for x in ("--map", m)])
    assert code == 0, err
    info = json.loads(out)
    assert info["dt"] == pytest.approx(2e-3, rel=1e-3) and info["rows"] == 216


def test_kul_bench_log_2500_hz_from_integer_microseconds(cli_run):
    maps = ["t=time_us:us", "tau_m=iq_A", "theta_m=theta_motor_rad", "theta_l=theta_load_rad", "r=iq_ref_A"]
    code, out, err = cli_run(["info", DATA / "kul_motorbench_oddodd.csv.gz", "--json"] + [x for m in maps for x in ("--map", m)])
    assert code == 0, err
    info = json.loads(out)
    assert info["fs"] == pytest.approx(2500.0, rel=1e-12) and info["dropped_samples"] == 0
    assert info["jitter_max"] < 1e-9


# ---------------------------------------------------------------- the simulator's logger


def test_simulated_logger_log_reads_back_its_dropped_slots(tmp_path, cli_run):
    code, out, err = cli_run(["simulate", "multisine", "--plant", "cobot", "--stamps", "logger", "--drop-rate", "0.02",
                              "--samples", "1000", "--periods", "4", "--realizations", "1", "--fs", "2000",
                              "--out", tmp_path / "sim.csv", "--quiet"])
    assert code == 0, err
    log = read_log(tmp_path / "sim.csv")
    truth = log.table("truth")
    assert truth["stamps"] == "logger" and truth["drop_rate"] == 0.02
    assert log.dropped - log.clock.ambiguous == truth["dropped_samples"] == len(truth["dropped_slots"])
    empty = np.flatnonzero(~log.present)
    assert set(truth["dropped_slots"]) <= set(empty.tolist())
    assert len(empty) - len(truth["dropped_slots"]) == log.clock.ambiguous <= 2  # stamps that cannot tell their slot
    assert 0.01 < log.dropped / len(log.data) < 0.03
    code, out, err = cli_run(["simulate", "multisine", "--drop-rate", "0.02", "--out", tmp_path / "x.csv"])
    assert code == 2 and "--drop-rate 0.02: needs --stamps logger" in err


# ---------------------------------------------------------------- analyses on logs with dropped samples


def _cobot_multisine(tmp_path, name, drop_rate=0.0, seed=5, periods=7):
    from sysid.excitation import design_multisine
    from sysid.fileio import write_csv, write_toml
    from sysid.simulator import cobot_bench, multisine_run

    ms = design_multisine(2000.0, 1000, 2.0, 200.0, spacing="log", n_lines=60, rms=0.3, seed=seed)
    changes = {"stamps": "logger", "drop_rate": drop_rate, "late_rate": 0.007}
    cfg = cobot_bench(fs=2000.0, seed=seed, curve=None, **changes)
    sl = multisine_run(cfg, ms, periods=periods, transient_periods=2, realizations=1)
    write_csv(tmp_path / f"{name}.csv", sl.frame)
    write_toml(tmp_path / f"{name}.toml", sl.meta)
    return tmp_path / f"{name}.csv", sl


def test_periodic_frf_fills_dropped_samples_from_the_other_periods(tmp_path):
    """The same run logged whole and with 2 % of the samples dropped: the FRFs differ by about the
    noise of the dropped samples (a small fraction of the FRF's own noise), the noise dof count the
    filled samples, and a period with a long gap is left out with those on its shorter side."""
    from sysid.log_frf import frf_from_log

    full_path, _ = _cobot_multisine(tmp_path, "full")
    drop_path, sl = _cobot_multisine(tmp_path, "drop", drop_rate=0.02)
    full, drop = read_log(full_path), read_log(drop_path)
    assert drop.dropped == sl.meta["truth"]["dropped_samples"] > 0 and len(drop.data) == len(full.data)
    a, b = frf_from_log(full), frf_from_log(drop)
    sd = np.sqrt(np.real(np.einsum("kii->ki", a.cov)))
    z = np.abs(b.G - a.G) / sd
    assert np.median(z) < 0.3 and np.max(z) < 2.0
    steady = drop.present[2000:]  # after the 2 transient periods of 1000 samples
    assert b.meta["filled_samples"] == [int(np.count_nonzero(~steady))]
    # the filled samples carry no noise of their own: dof scaled by the fraction logged (13 x 0.98 -> 13)
    assert b.dof == round(a.dof * np.mean(steady))
    # 60 consecutive slots of the fourth steady period missing (6 % of it): that period is left out
    frame = sl.frame.copy()
    t_slot = np.round(frame["t"].to_numpy() * 2000.0).astype(int)
    gap = (t_slot >= 5200) & (t_slot < 5260)
    from sysid.fileio import write_csv

    write_csv(tmp_path / "gap.csv", frame[~gap])
    (tmp_path / "gap.toml").write_text((tmp_path / "drop.toml").read_text())
    c = frf_from_log(read_log(tmp_path / "gap.csv"))
    # the record stays contiguous: the steady periods before the gap (2, 3, 4) are used
    assert c.meta["periods_left_out"] == [[5, 6]] and c.meta["periods_used"] == [3]
    assert np.median(np.abs(c.G - a.G) / sd) < 1.0


def test_stiffness_and_h1_use_only_logged_samples(tmp_path):
    from sysid.log_frf import frf_from_log

    path, _ = _cobot_multisine(tmp_path, "drop", drop_rate=0.02)
    log = read_log(path)
    h1 = frf_from_log(log, method="h1", nperseg=64)
    assert h1.meta["segments_with_gaps_left_out"] > 0
    lpm = frf_from_log(log, method="lpm")
    assert lpm.meta["filled_samples"] == log.dropped  # 2 % dropped: no stretch of half the log is gap-free


def test_a_clock_of_consecutive_slots_holds_no_slot_array():
    """Stamps one slot apart (with jitter) give slots 0 .. n - 1 made on access, not held (48 MB
    on 6 M stamps); the same slots, mask and count as stored ones. A clock with a dropped sample
    keeps its slots."""
    rng = np.random.default_rng(7)
    n, dt = 5000, 1e-3
    t = np.arange(n) * dt + rng.uniform(-0.1, 0.1, n) * dt
    t -= t[0]
    c = reconstruct_clock(t, fs=1 / dt)
    assert c.stored_slots is None and c.count == n == c.n_slots
    np.testing.assert_array_equal(c.slots, np.arange(n))
    assert c.present.dtype == bool and c.present.all() and c.present.size == n
    drop = reconstruct_clock(np.delete(t, 1234), fs=1 / dt)
    assert drop.stored_slots is not None and drop.dropped == 1 and drop.n_slots == n
    assert not drop.present[1234] and drop.present.sum() == n - 1 == drop.count


@pytest.mark.parametrize("dropped", [False, True])
def test_line_fit_in_pieces_is_the_huber_least_squares_line(dropped):
    """Over several of the line fit's pieces, with heavy jitter and stalls (outliers): the slope
    and intercept are those of scipy's Huber least squares on the same stamps and slots."""
    from scipy.optimize import least_squares

    from sysid import clock

    rng = np.random.default_rng(11)
    n = 3 * clock._PIECE + 123
    slots = np.arange(n)
    if dropped:
        slots = np.sort(rng.choice(int(1.02 * n), n, replace=False))
    x = 0.37 + 1.0003 * slots + rng.normal(0, 0.05, n)
    x[rng.choice(n, 200, replace=False)] += rng.uniform(0.5, 3.0, 200)  # stalls: late stamps
    a, b, _ = clock._line(slots if dropped else None, x)
    ref = least_squares(lambda p: (x - p[0] - p[1] * slots), [0.0, 1.0], loss="huber", f_scale=clock._HUBER,
                        x_scale=[1.0, 1e-6], xtol=1e-15, ftol=1e-15, gtol=1e-15)
    assert b == pytest.approx(ref.x[1], rel=1e-12, abs=0)
    assert a == pytest.approx(ref.x[0], abs=1e-9)


def test_period_of_an_hour_of_exact_stamps_keeps_its_digits():
    """36 M stamps of a 10 kHz clock as a logger writes them (k / fs rounded to doubles): the
    fitted period is 1e-4 s to 1e-15 and the jitter that of the doubles' rounding (< 1e-8
    periods). Summed a piece at a time, the products of slots and stamps put the slope 3e-15 off
    on 6 M stamps (1e-8 periods of jitter at the record's end); those of slots and the stamps'
    distances from them keep the digits."""
    n, fs = 36_000_000, 1e4
    t = np.arange(n) / fs
    c = reconstruct_clock(t, fs=fs)
    assert abs(c.period_fit * fs - 1) < 1e-15
    assert c.jitter_max < 1e-8
