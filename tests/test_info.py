"""`sysid info`: summary of simulated bench logs, with and without the sidecar's [excitation]."""

from __future__ import annotations

import json
import math

import numpy as np
import pandas as pd
import pytest

from sysid.errors import InputError
from sysid.excitation import design_multisine
from sysid.fileio import write_csv, write_toml
from sysid.loginfo import guess_spacing, summarize_log
from sysid.logs import read_log
from sysid.simulator import multisine_run, paper_bench, vendor_frame

FS = 2000.0


@pytest.fixture(scope="module")
def bench_run():
    """Open-loop multisine on the paper's bench: 2 realizations x 4 periods of 0.25 s (random-odd, 1-400 Hz)."""
    ms = design_multisine(FS, 500, 4.0, 400.0, grid="random-odd", phases="schroeder", rms=0.3, seed=5)
    run = multisine_run(paper_bench(fs=FS, seed=3), ms, periods=4, transient_periods=1, realizations=2)
    return ms, run


def _write(tmp_path, frame, meta, name="run"):
    csv = tmp_path / f"{name}.csv"
    write_csv(csv, frame)
    if meta is not None:
        write_toml(tmp_path / f"{name}.toml", meta)
    return csv


def test_info_from_sidecar(tmp_path, bench_run):
    ms, run = bench_run
    csv = _write(tmp_path, run.frame, run.meta)
    info = summarize_log(read_log(csv))
    n = len(run.frame)
    assert info.rows == n == 2 * 4 * 500
    assert info.fs == pytest.approx(FS, rel=1e-9) and info.duration == pytest.approx(n / FS, rel=1e-9)
    assert {"excitation", "truth", "signals", "experiment"} <= set(info.tables)
    m = info.multisine
    assert m.source == "sidecar" and m.signal == "tau_m" and m.grid == "random-odd" and m.spacing == "linear"
    assert m.samples_per_period == 500 and m.period == pytest.approx(0.25)
    assert m.periods_in_log == pytest.approx(8.0) and m.realizations == 2 and m.transient_periods == 1
    assert m.lines == tuple(ms.lines) and m.n_lines == ms.lines.size
    assert m.f_min == pytest.approx(ms.f[0]) and m.f_max == pytest.approx(ms.f[-1])
    # signal statistics are those of the log
    by = {s.name: s for s in info.signals}
    tau = run.frame["tau_m"].to_numpy()
    assert by["tau_m"].rms == pytest.approx(math.sqrt(np.mean(tau**2)), rel=1e-6)
    assert by["theta_l"].min == pytest.approx(run.frame["theta_l"].min(), abs=1e-9)
    assert info.gear_ratio == 1.0


def test_info_detects_the_multisine_without_sidecar(tmp_path, bench_run):
    """The detected period and lines equal the design, across two realizations with different phases."""
    ms, run = bench_run
    csv = _write(tmp_path, run.frame, None)
    info = summarize_log(read_log(csv))
    m = info.multisine
    assert m is not None and m.source == "detected" and m.signal == "tau_m"
    assert m.samples_per_period == 500 and m.lines == tuple(ms.lines)
    assert m.grid == "random-odd" and m.periods_in_log == pytest.approx(8.0)


def test_info_detects_from_r_in_closed_loop_style_log(tmp_path):
    """A log carrying `r` (and a non-integer number of periods, a start-up ramp and noise in tau_m)."""
    ms = design_multisine(FS, 400, 5.0, 300.0, n_lines=40, spacing="log", phases="random", seed=1)
    rng = np.random.default_rng(0)
    r = np.concatenate([np.zeros(150), ms.signal(6)[:2100]])
    t = np.arange(r.size) / FS
    frame = pd.DataFrame({"t": t, "r": r, "tau_m": r + 0.05 * rng.standard_normal(r.size)})
    info = summarize_log(read_log(_write(tmp_path, frame, None)))
    m = info.multisine
    assert m.signal == "r" and m.samples_per_period == 400 and m.lines == tuple(ms.lines)
    assert m.spacing == "log" and m.grid == "full"
    assert m.periods_in_log == pytest.approx(r.size / 400)


def test_info_no_multisine_in_a_sweep(tmp_path):
    t = np.arange(4000) / FS
    frame = pd.DataFrame({"t": t, "tau_m": np.sin(2 * np.pi * 0.2 * t) * t})
    info = summarize_log(read_log(_write(tmp_path, frame, None)))
    assert info.multisine is None


def test_info_vendor_log_with_jitter(tmp_path, bench_run):
    """A vendor-style log: index column, 100 columns, counts, mN m, ms timestamps with +-10 % jitter."""
    ms, run = bench_run
    frame, signals = vendor_frame(run.frame, seed=1)
    rng = np.random.default_rng(2)
    dt_ms = 1e3 / FS
    frame["timestamp"] = frame["timestamp"] + rng.uniform(-0.1, 0.1, len(frame)) * dt_ms
    csv = _write(tmp_path, frame, {"signals": signals}, name="vendor")
    info = summarize_log(read_log(csv))
    assert info.columns == len(frame.columns) >= 100
    assert info.fs == pytest.approx(FS, rel=0.01)
    # stamps e uniform in +-0.1 of dt about the reconstructed clock: max near 0.1, std 0.1 / sqrt(3)
    assert 0.09 < info.jitter_max <= 0.1 + 5e-3
    assert info.jitter_std == pytest.approx(0.1 / math.sqrt(3), rel=0.05)
    by = {s.name: s for s in info.signals}
    assert by["theta_m"].column == "q[0]" and by["theta_m"].unit.startswith("counts:")
    assert by["tau_m"].unit == "mNm"
    assert info.multisine.source == "detected" and info.multisine.samples_per_period == 500


def test_bad_excitation_table_is_an_input_error(tmp_path, bench_run):
    ms, run = bench_run
    meta = dict(run.meta)
    meta["excitation"] = dict(meta["excitation"], lines=[0, 1])
    csv = _write(tmp_path, run.frame, meta)
    with pytest.raises(InputError, match=r"run.toml \[excitation\]"):
        summarize_log(read_log(csv))


def test_guess_spacing():
    assert guess_spacing(np.arange(1, 100, 2)) == "linear"
    assert guess_spacing(np.unique(np.round(np.geomspace(10, 5000, 60)).astype(int))) == "log"
    assert guess_spacing([1, 40, 41, 42, 80, 200, 201, 202, 203]) == "irregular"  # steps shrink at the top


def test_cli_info_json_and_text(tmp_path, bench_run, cli_run):
    ms, run = bench_run
    csv = _write(tmp_path, run.frame, run.meta)
    code, out, err = cli_run(["info", csv, "--json"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["rows"] == 4000 and doc["multisine"]["samples_per_period"] == 500
    assert doc["multisine"]["lines"] == [int(k) for k in ms.lines]
    assert {s["name"] for s in doc["signals"]} >= {"t", "tau_m", "tau_s", "theta_m", "theta_l"}
    code, out, err = cli_run(["info", csv])
    assert code == 0, err
    assert "period    0.25 s = 500 samples; 8 periods in the log" in out
    assert f"lines     {ms.lines.size} from" in out and "random-odd grid" in out


def test_cli_info_with_map_and_meta(tmp_path, bench_run, cli_run):
    ms, run = bench_run
    frame = run.frame.rename(columns={"tau_m": "cmd"})
    frame["cmd"] *= 1e3
    csv = _write(tmp_path, frame, None, name="renamed")
    meta = tmp_path / "elsewhere.toml"
    write_toml(meta, {"excitation": run.meta["excitation"]})
    code, out, err = cli_run(["info", csv, "--map", "tau_m=cmd:mNm", "--meta", meta, "--json"])
    assert code == 0, err
    doc = json.loads(out)
    tau = next(s for s in doc["signals"] if s["name"] == "tau_m")
    assert tau["column"] == "cmd" and tau["unit"] == "mNm"
    assert tau["max"] == pytest.approx(run.frame["tau_m"].max(), rel=1e-6)
    assert doc["multisine"]["source"] == "sidecar"
    code, out, err = cli_run(["info", csv, "--map", "tau_m=nope"])
    assert code == 2 and err.strip().count("\n") == 0 and "nope" in err
