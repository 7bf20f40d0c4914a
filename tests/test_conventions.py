"""Log conventions: negated columns, currents and the torque constant, {joint}, sign and gear-ratio
checks, time-unit and reference hints; on simulated logs with known conventions and on real logs."""

from __future__ import annotations

import json
import math
import tomllib
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from sysid.conventions import (
    RATIO_TOLERANCE,
    gear_ratio_note,
    log_notes,
    reference_candidates,
    reference_hint,
    sign_checks,
    time_unit_note,
    travel_ratio,
)
from sysid.errors import InputError
from sysid.excitation import design_multisine, detect_period, excited_lines, far_above
from sysid.fileio import write_csv, write_toml
from sysid.frf_data import FRFData
from sysid.frf_fit import fit_two_mass
from sysid.likelihood import unidentifiable
from sysid.log_frf import frf_from_logs
from sysid.logs import parse_map, read_columns, read_log
from sysid.model import TwoMassParams
from sysid.simulator import multisine_run, paper_bench
from sysid.twomass import model_frf
from sysid.units import parameter_units, unit_factor

DATA = Path(__file__).parent / "data"
KUL = DATA / "kul_motorbench_oddodd.csv.gz"
KUL_MAP = ["t=time_us:us", "tau_m=iq_A:A", "r=iq_ref_A:A", "theta_m=theta_motor_rad", "theta_l=theta_load_rad"]
FS = 2000.0


def _kul_map(**changes):
    out = []
    for m in KUL_MAP:
        sig = m.split("=")[0]
        out.append(changes.pop(sig) if sig in changes else m)
    return out + [f"{k}={v}" for k, v in changes.items()]


@pytest.fixture(scope="module")
def kul():
    return read_log(KUL, maps=KUL_MAP)


def _flipped(log, *signals):
    """The log with these signals negated, as ``--map SIGNAL=-COLUMN`` reads them (without rereading)."""
    data = log.data.copy()
    for sig in signals:
        data[sig] = -data[sig]
    sources = {k: (v.flipped() if k in signals else v) for k, v in log.sources.items()}
    return replace(log, data=data, sources=sources)


@pytest.fixture(scope="module")
def bench_log(tmp_path_factory):
    """Open-loop multisine on the paper's bench (R = 1, torque sensor), written as a canonical log."""
    ms = design_multisine(FS, 1000, 2.0, 400.0, grid="odd", phases="schroeder", rms=0.3, seed=5)
    run = multisine_run(paper_bench(fs=FS, seed=3), ms, periods=5, transient_periods=1, realizations=1)
    d = tmp_path_factory.mktemp("bench")
    csv = d / "run.csv"
    write_csv(csv, run.frame)
    meta = {k: v for k, v in run.meta.items() if k != "signals"}
    write_toml(d / "run.toml", meta)
    return csv


# ---------------------------------------------------------------- mapping
def test_parse_map_negation_joint_and_current():
    m = parse_map(["theta_l=-enc_{joint}:counts:16777216", "tau_m=iq:A", "r=-ref"], joint=3)
    assert m["theta_l"].column == "enc_3" and m["theta_l"].negate and m["theta_l"].unit == "counts:16777216"
    assert m["theta_l"].spec() == "-enc_3:counts:16777216" and m["theta_l"].flipped().spec() == "enc_3:counts:16777216"
    assert m["tau_m"].unit == "A" and not m["tau_m"].negate and m["r"].negate
    assert parse_map({"theta_m": "-q[0]"})["theta_m"].describe() == "-q[0]"
    with pytest.raises(InputError, match=r"\{joint\}.*--joint"):
        parse_map(["theta_m=enc_{joint}"])
    with pytest.raises(InputError, match="column name is empty"):
        parse_map(["theta_m=-"])


def test_unit_a_only_for_torques_a_current_stands_for():
    assert unit_factor("tau_m", "A") == unit_factor("r", "A") == unit_factor("tau_ref", "A") == 1.0
    for sig in ("tau_s", "d_l"):
        with pytest.raises(InputError, match="unit 'A'.*tau_m, r, tau_ref"):
            unit_factor(sig, "A")
    with pytest.raises(InputError, match="expected one of Nm, mNm, A"):
        unit_factor("tau_m", "mA")
    assert parameter_units(True)["K"] == "N m/rad per N m/A" and parameter_units(True)["delay"] == "s"


def _small_log(tmp_path, meta=None):
    n = 200
    t = np.arange(n) * 1e-3
    frame = pd.DataFrame({"time": t, "iq": np.sin(50 * t), "enc_1": 0.01 * t, "enc_2": -0.02 * t,
                          "load_2": 0.5 * t, "-odd": t})
    p = tmp_path / "small.csv"
    frame.to_csv(p, index=False)
    if meta is not None:
        write_toml(tmp_path / "small.toml", meta)
    return p, frame


def test_read_log_negates_scales_currents_and_fills_the_joint(tmp_path):
    p, raw = _small_log(tmp_path, {"experiment": {"torque_constant": 0.5, "joint": 1}})
    maps = ["t=time", "tau_m=iq:A", "theta_m=-enc_{joint}", "theta_l=-odd"]
    log = read_log(p, maps=maps)  # joint and K_t from the sidecar
    np.testing.assert_array_equal(log.signal("theta_m"), -raw["enc_1"].to_numpy())
    np.testing.assert_allclose(log.signal("tau_m"), 0.5 * raw["iq"].to_numpy(), rtol=0, atol=0)
    np.testing.assert_array_equal(log.signal("theta_l"), raw["-odd"].to_numpy())  # a header name with a '-'
    assert log.torque_constant == 0.5 and not log.per_amp and log.joint == 1
    log = read_log(p, maps=maps, joint=2, torque_constant=2.0)  # the flags override the sidecar
    np.testing.assert_array_equal(log.signal("theta_m"), -raw["enc_2"].to_numpy())
    np.testing.assert_allclose(log.signal("tau_m"), 2.0 * raw["iq"].to_numpy(), rtol=0, atol=0)
    (tmp_path / "small.toml").unlink()
    log = read_log(p, maps=maps, joint=1)
    assert log.per_amp and log.torque_constant is None and log.current_signals == ("tau_m",)
    np.testing.assert_array_equal(log.signal("tau_m"), raw["iq"].to_numpy())
    assert set(read_columns(log, ["load_2", "nope"])) == {"load_2"}
    # a sidecar's joint may be a name (fleet metadata): fine until {joint} needs a number
    write_toml(tmp_path / "small.toml", {"experiment": {"joint": "A1"}})
    assert read_log(p, maps=["t=time", "theta_m=enc_1"]).joint is None
    with pytest.raises(InputError, match="joint 'A1': expected a joint number"):
        read_log(p, maps=["t=time", "theta_m=enc_{joint}"])


def test_missing_column_lists_the_nearest_header_names(tmp_path):
    p, _ = _small_log(tmp_path)
    with pytest.raises(InputError, match=r"column 'enc1' \(for signal theta_m\) not found in the header "
                                         r"\(6 columns\); nearest: 'enc_1', 'enc_2'"):
        read_log(p, maps=["t=time", "theta_m=enc1"])
    with pytest.raises(InputError, match=r"no time column; .* \(the header has 'time'\)"):
        read_log(p, maps=["theta_m=enc_1"])


# ---------------------------------------------------------------- excited lines
def test_far_above_keeps_the_excitation_not_the_loop_response():
    """A measured current: the multisine's lines plus, 25 dB lower, content at every other bin."""
    rng = np.random.default_rng(1)
    n, periods = 1000, 8
    lines = np.arange(5, 200, 6)
    spec = np.zeros(n // 2 + 1, complex)
    spec[lines] = np.exp(1j * rng.uniform(0, 2 * np.pi, lines.size))
    others = np.setdiff1d(np.arange(1, 400), lines)
    spec[others] = 10 ** (-25 / 20) * np.exp(1j * rng.uniform(0, 2 * np.pi, others.size))
    x = np.tile(np.fft.irfft(spec, n), periods) + 1e-6 * rng.standard_normal(n * periods)
    np.testing.assert_array_equal(excited_lines(x, n), lines)
    assert far_above(np.array([1.0, 0.5, 0.2]), np.arange(3)).size == 3  # no drop of 10 dB: all kept
    # a design of five lines at 0, -10, -20, -20, -20 dB on an odd grid: drops, but no "rest" below them
    power = np.zeros(20)
    power[[1, 3, 5, 7, 9]] = [1.0, 0.1, 0.01, 0.01, 0.01]
    np.testing.assert_array_equal(far_above(power, [1, 3, 5, 7, 9]), [1, 3, 5, 7, 9])


def test_kul_lines_from_the_measured_current_are_the_design(kul):
    """Without r the excited lines come from the measured current: the 60 lines 13, 17, ... 249 Hz."""
    period, lines = detect_period(kul.signal("tau_m"), kul.dt)
    assert period == 2500
    np.testing.assert_array_equal(lines, np.arange(13, 250, 4))  # bins of a 1 s period: Hz


# ---------------------------------------------------------------- signs
def test_kul_as_logged_names_theta_l_and_its_flip(kul):
    frf = frf_from_logs([kul])
    checks = sign_checks(kul, 1.0, frf)
    assert [c.signal for c in checks] == ["theta_l"]
    assert checks[0].flip == "--map theta_l=-theta_load_rad" and not checks[0].alternative
    # without the FRF (sysid info) the data cannot tell which encoder counts the other way
    (alone,) = sign_checks(kul, 1.0)
    assert alone.signal == "theta_l" and alone.alternative == "--map theta_m=-theta_motor_rad"
    tr = travel_ratio(kul)
    assert tr.moving and tr.ratio == pytest.approx(-1.0, abs=0.02)


@pytest.mark.parametrize("negate, signal", [
    (("theta_l",), None),
    (("theta_l", "theta_m"), "theta_m"),
    (("tau_m", "r"), "theta_m"),
    (("theta_l", "tau_m", "r"), "tau_m"),
])
def test_kul_each_flip_is_named(kul, negate, signal):
    log = _flipped(kul, *negate)
    checks = sign_checks(log, 1.0, frf_from_logs([log]))
    assert [c.signal for c in checks] == ([signal] if signal else [])


@pytest.mark.parametrize("negate, signal", [((), None), (("theta_l",), "theta_l"), (("theta_m",), "theta_m"),
                                            (("tau_s",), "tau_s"), (("tau_m",), "tau_m")])
def test_simulated_bench_signs(bench_log, negate, signal):
    """The simulator follows the model's convention: nothing is flagged, and a negated column is named."""
    maps = [f"{s}=-{s}" for s in negate]
    log = read_log(bench_log, maps=maps)
    checks = sign_checks(log, 1.0, frf_from_logs([log]))
    assert [c.signal for c in checks] == ([signal] if signal else [])
    if signal:
        assert checks[0].flip == f"--map {signal}={signal}"


@pytest.fixture(scope="module")
def cobot_hold_log(tmp_path_factory):
    """A bench set up differently: the cobot joint (R = 101) held by a position loop, multisine in r."""
    from conftest import run_cli

    out = tmp_path_factory.mktemp("cobot") / "hold.csv"
    code, _o, err = run_cli(["simulate", "position-hold", "--plant", "cobot", "--fs", "1000", "--samples", "500",
                             "--periods", "3", "--realizations", "1", "--fmin", "2", "--fmax", "200", "--seed", "7",
                             "--out", out, "--quiet"])
    assert code == 0, err
    return out


@pytest.mark.parametrize("negate, signal", [((), None), (("theta_l",), "theta_l"), (("theta_m",), "theta_m"),
                                            (("tau_s",), "tau_s"), (("tau_m",), "tau_m")])
def test_simulated_cobot_in_closed_loop_signs(cobot_hold_log, negate, signal):
    log = read_log(cobot_hold_log, maps=[f"{s}=-{s}" for s in negate])
    frf = frf_from_logs([log])
    assert frf.method == "closed-loop"
    assert [c.signal for c in sign_checks(log, None, frf)] == ([signal] if signal else [])


def _lara8_regular(tmp_path, name, dt):
    """The LARA8 log with its jittered stamps replaced by the controller's regular clock (the stamps
    are the sample clock's subject; here only the encoders matter, and they are untouched)."""
    frame = pd.read_csv(DATA / f"lara8_{name}.csv.gz")
    frame["Timestamp"] = np.arange(len(frame)) * dt
    p = tmp_path / f"lara8_{name}.csv"
    frame.to_csv(p, index=False)
    return p


LARA8_MAP = ["t=Timestamp:s", "theta_m=encoder_motorinc_{joint}:counts:16777216",
             "theta_l=encoder_loadinc_{joint}:counts:16777216", "tau_m=joint_torque_current_{joint}"]


def test_lara8_jogging_travel_ratio_and_gear_ratio_warning(tmp_path, cli_run):
    p = _lara8_regular(tmp_path, "jogging", 0.004)
    log = read_log(p, maps=LARA8_MAP, joint=1)
    tr = travel_ratio(log)
    assert tr.moving and tr.ratio == pytest.approx(121.0, rel=0.01)
    assert "travels 121 times" in gear_ratio_note(tr, 101.0) and gear_ratio_note(tr, 121.0) is None
    assert not travel_ratio(read_log(p, maps=LARA8_MAP, joint=3)).moving  # joint 3 stands still
    code, out, err = cli_run(["info", p, *[x for m in LARA8_MAP for x in ("--map", m)], "--joint", "1",
                              "--gear-ratio", "101", "--json"])
    assert code == 0, err
    info = json.loads(out)
    assert info["travel"]["ratio"] == pytest.approx(121.0, rel=0.01)
    assert any("travels 121 times" in n and "R = 101" in n for n in info["notes"])
    assert not any(n.startswith("sign:") for n in info["notes"])


def test_lara8_application_joints_move_at_their_ratios(tmp_path):
    p = _lara8_regular(tmp_path, "application", 0.002)
    travel = [travel_ratio(read_log(p, maps=LARA8_MAP, joint=j)) for j in range(1, 7)]
    assert all(t.moving for t in travel)
    # joints 3-6 move at the stated 101; joints 1-2, like joint 1 of the jogging log, at about 120
    assert [gear_ratio_note(t, 101.0) is None for t in travel] == [False, False, True, True, True, True]
    assert all(gear_ratio_note(t, 121.0) is None for t in travel[:2])


# ---------------------------------------------------------------- hints
def test_time_without_its_unit_names_the_likely_one():
    log = read_log(KUL, maps=_kul_map(t="t=time_us"))
    note = time_unit_note(log)
    assert "0.0025 Hz" in note and "--map t=time_us:us" in note and "2500 Hz" in note
    assert time_unit_note(read_log(KUL, maps=KUL_MAP)) is None


def test_a_kilohertz_log_with_its_time_a_thousand_times_off_is_refused_by_the_fits(tmp_path, cli_run):
    """The KU Leuven bench's integer microseconds read as ms give 2.5 Hz, within the old 1 Hz -
    1 MHz window: info names the likely unit; frf and fit refuse in one line and write nothing
    (their lines and parameters would be off by 1000); --fs confirming the rate lets them run."""
    maps = [x for m in _kul_map(t="t=time_us:ms") for x in ("--map", m)]
    code, out, err = cli_run(["info", KUL] + maps)
    assert code == 0 and "2.5 Hz, which no controller logs at" in out + err and "--map t=time_us:us" in out + err
    for cmd, name in (("frf", "frf.csv"), ("fit", "p.toml")):
        code, out, err = cli_run([cmd, KUL, "--gear-ratio", "1", "--out", tmp_path / name] + maps)
        assert code == 2 and len(err.strip().splitlines()) == 1 and "time_us:us" in err and "--fs" in err, err
        assert not (tmp_path / name).exists()
    code, out, err = cli_run(["frf", KUL, "--gear-ratio", "1", "--fs", "2.5", "--out", tmp_path / "frf.csv"] + maps)
    assert code == 0, err
    # the reverse: LARA8 stamps in s read as ms (250 kHz) are named too
    log = read_log(DATA / "lara8_jogging.csv.gz", maps=[m.replace("Timestamp:s", "Timestamp:ms") for m in LARA8_MAP],
                   joint=1)
    assert "which no controller logs at" in (time_unit_note(log) or "")


def test_measured_current_alone_suggests_the_reference(kul):
    log = replace(kul, data=kul.data.drop(columns="r"), sources={k: v for k, v in kul.sources.items() if k != "r"})
    frf = frf_from_logs([log])
    wanted = reference_candidates(log, frf)
    assert "iq_ref_A" in wanted
    hint = reference_hint(log, frf, read_columns(log, wanted))
    assert "--map r=iq_ref_A:A" in hint
    assert reference_candidates(kul, frf_from_logs([kul])) == []


def test_current_without_torque_constant_is_noted(kul):
    assert any("per N m/A" in n for n in log_notes(kul, 1.0))
    assert not any("per N m/A" in n for n in log_notes(replace(kul, torque_constant=0.1), 1.0))
    # a current is often the measured one: said until the sidecar declares what tau_m is
    assert any('[experiment] tau_m = "measured"' in n for n in log_notes(kul, 1.0))
    declared = replace(kul, meta={"experiment": {"tau_m": "measured"}})
    assert not any('[experiment] tau_m = "measured"' in n for n in log_notes(declared, 1.0))
    # r in A, tau_m a torque: the parameters keep their units (r cancels in the closed-loop FRF)
    nm = replace(kul, sources={**kul.sources, "tau_m": replace(kul.sources["tau_m"], unit="Nm")})
    assert not nm.per_amp and not any("per N m/A" in n for n in log_notes(nm, 1.0))
    assert any("r logged in A" in n and "while tau_m is a torque" in n for n in log_notes(nm, 1.0))


# ---------------------------------------------------------------- fit messages
def test_unidentifiable_names_the_parameter():
    rng = np.random.default_rng(0)
    J = rng.standard_normal((40, 4))
    J[:, 2] = 0.0  # the model does not depend on the third
    assert unidentifiable(J.T @ J, ("J_M", "J_L", "K", "delay")) == ("K",)
    J = rng.standard_normal((40, 4))
    J[:, 1] = 1e3 * J[:, 3]  # two parameters move the model alike, whatever their scales: both are named
    assert set(unidentifiable(J.T @ J, ("J_M", "J_L", "K", "delay"))) == {"J_L", "delay"}


def test_delay_below_the_hold_is_reported_one_way():
    """Data of the continuous model without delay, fitted with the sampled model (hold half a sample)."""
    p = TwoMassParams(J_M=1e-3, J_L=2e-3, D_M=1e-3, D_L=2e-3, K=50.0, R=1.0, delay=0.0)
    f = np.arange(5.0, 400.0, 5.0)
    G = model_frf(p.as_dict(), 1.0, f, ("theta_m", "theta_l"))
    cov = np.einsum("ki,ij->kij", 1e-8 * np.abs(G) ** 2, np.eye(2)).astype(complex)
    frf = FRFData(f=f, outputs=("theta_m", "theta_l"), G=G, cov=cov, dof=None, noise_var=np.real(np.einsum("kii->ki", cov)),
                  input="tau_m", method="periodic", sources=("synthetic",), meta={"fs": 1000.0})
    res = fit_two_mass(frf, 1.0)
    (w,) = [w for w in res.warnings if w.startswith("delay")]
    assert "fixed at 0.0005 s, the hold's half sample" in w
    assert res.fixed["delay"] == pytest.approx(5e-4) and res.params.delay == pytest.approx(5e-4)


# ---------------------------------------------------------------- through the command line
def test_cli_fit_kul_as_logged_names_the_sign(tmp_path, cli_run):
    out = tmp_path / "p.toml"
    code, _out, err = cli_run(["fit", KUL, *[x for m in KUL_MAP for x in ("--map", m)], "--gear-ratio", "1",
                               "--out", out, "--quiet"])
    assert "theta_l runs against theta_m / R" in err and "--map theta_l=-theta_load_rad" in err
    assert code == 1 and not out.exists()


def test_cli_fit_kul_flipped_in_amps_says_per_n_m_per_a(tmp_path, cli_run):
    out = tmp_path / "p.toml"
    maps = _kul_map(theta_l="theta_l=-theta_load_rad")
    code, stdout, err = cli_run(["fit", KUL, *[x for m in maps for x in ("--map", m)], "--gear-ratio", "1",
                                 "--out", out, "--json"])
    assert code == 0, err
    doc = json.loads(stdout)
    assert doc["units"]["J_M"] == "kg m^2 per N m/A" and doc["units"]["K"] == "N m/rad per N m/A"
    assert "per N m/A" in err and "sign:" not in err
    assert "friction not estimated: no tau_s" in err
    written = tomllib.loads(out.read_text())
    assert written["units"]["D_L"] == "N m s/rad per N m/A"
    # the stiffness and the resonance near 76 Hz, anti-resonance near 54 Hz of the bench (its README)
    p = doc["parameters"]
    f_a = math.sqrt(p["K"] / p["J_L"]) / (2 * math.pi)
    f_r = math.sqrt(p["K"] / p["J_L"] + p["K"] / p["J_M"]) / (2 * math.pi)
    assert f_a == pytest.approx(54, rel=0.05) and f_r == pytest.approx(76, rel=0.05)
    # the report's summary from that parameter file prints the same units
    from sysid.params import read_params
    from sysid.report import report_pages

    fig = report_pages(params=read_params(out))[0].build()
    text = " ".join(t.get_text() for t in fig.findobj(lambda a: hasattr(a, "get_text")))
    assert "kg m^2 per N m/A" in text and "N m/rad per N m/A" in text and "K_t = 1" in text


def test_cli_frf_kul_without_r_suggests_it(tmp_path, cli_run):
    maps = [m for m in _kul_map(theta_l="theta_l=-theta_load_rad") if not m.startswith("r=")]
    code, _out, err = cli_run(["frf", KUL, *[x for m in maps for x in ("--map", m)], "--out", tmp_path / "f.csv"])
    assert code == 0, err
    assert "--map r=iq_ref_A" in err and "60 lines 13-249 Hz" in err
    # the FRF file keeps the torque's unit: a fit of it is per N m/A too
    code, out, err = cli_run(["fit", tmp_path / "f.csv", "--gear-ratio", "1", "--out", tmp_path / "p.toml", "--json"])
    assert code == 0, err
    assert json.loads(out)["units"]["J_L"] == "kg m^2 per N m/A"


BAD_FLAGS = [
    (["--map", "tau_s=iq_A:A"], "unit 'A' .*applies to tau_m, r, tau_ref, not to tau_s"),
    (["--map", "theta_m=theta_motor_{joint}"], r"\{joint\}; give the joint with --joint N"),
    (["--joint", "one"], "--joint 'one': expected an integer"),
    (["--torque-constant", "0"], r"--torque-constant 0.0: expected the torque constant, a positive number \[N m/A\]"),
    (["--torque-constant", "0.1Nm"], r"--torque-constant '0.1Nm': expected a number \[N m/A\]"),
    (["--map", "theta_l=-theta_load"], "nearest: 'theta_load_rad'"),
    (["--map", "theta_l=-"], "the column name is empty"),
    (["--map", "theta_m=theta_{motor}_rad"], r"braces in the column name; the only placeholder is \{joint\}"),
]


@pytest.mark.parametrize("flags, pattern", BAD_FLAGS, ids=[f[0][1] for f in BAD_FLAGS])
def test_cli_bad_convention_flags_one_line_exit_2_nothing_written(tmp_path, cli_run, flags, pattern):
    import re

    before = sorted(p.name for p in tmp_path.iterdir())
    code, out, err = cli_run(["fit", KUL, "--map", "t=time_us:us", "--map", "tau_m=iq_A:A", *flags,
                              "--gear-ratio", "1", "--out", tmp_path / "p.toml"])
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sysid: error:") and re.search(pattern, lines[0]), err
    assert sorted(p.name for p in tmp_path.iterdir()) == before


@pytest.mark.parametrize("experiment, maps, pattern", [
    ({"torque_constant": "big"}, ["tau_m=iq:A"], "small.toml [experiment] torque_constant 'big': expected the torque constant"),
    ({"joint": "A1"}, ["theta_m=enc_{joint}"], "joint 'A1': expected a joint number"),
])
def test_cli_bad_sidecar_conventions(tmp_path, cli_run, experiment, maps, pattern):
    p, _ = _small_log(tmp_path, {"experiment": experiment})
    before = sorted(q.name for q in tmp_path.iterdir())
    code, _out, err = cli_run(["fit", p, "--map", "t=time", *[x for m in maps for x in ("--map", m)],
                               "--gear-ratio", "1", "--out", tmp_path / "p.toml"])
    assert code == 2 and err.count("\n") == 1 and pattern in err, err
    assert sorted(q.name for q in tmp_path.iterdir()) == before


def test_cli_logs_with_and_without_torque_constant_do_not_mix(tmp_path, cli_run):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a, _ = _small_log(tmp_path / "a", {"experiment": {"torque_constant": 0.1}})
    b, _ = _small_log(tmp_path / "b")
    out = tmp_path / "f.csv"
    code, _o, err = cli_run(["frf", a, b, "--map", "t=time", "--map", "tau_m=iq:A", "--map", "theta_m=enc_1",
                             "--out", out])
    assert code == 2 and err.count("\n") == 1 and "give --torque-constant for all of them" in err, err
    assert not out.exists()


def test_cli_fit_of_an_frf_csv_refuses_log_flags(tmp_path, cli_run, bench_log):
    frf_csv = tmp_path / "f.csv"
    code, _o, err = cli_run(["frf", bench_log, "--out", frf_csv, "--quiet"])
    assert code == 0, err
    before = sorted(q.name for q in tmp_path.iterdir())
    for flag in (["--joint", "1"], ["--torque-constant", "0.1"]):
        code, _o, err = cli_run(["fit", frf_csv, *flag, "--gear-ratio", "1", "--out", tmp_path / "p.toml"])
        assert code == 2 and err.count("\n") == 1 and "apply to logs, not to an FRF CSV" in err, err
    assert sorted(q.name for q in tmp_path.iterdir()) == before


def test_cli_frf_warns_when_the_data_contradict_the_gear_ratio(tmp_path, cli_run, cobot_hold_log):
    """The cobot joint has R = 101; told 121, the FRF summary says what the encoders show."""
    import re

    code, _o, err = cli_run(["frf", cobot_hold_log, "--gear-ratio", "121", "--out", tmp_path / "f.csv"])
    assert code == 0, err
    (line,) = [w for w in err.splitlines() if w.startswith("warning: gear ratio")]
    seen = float(re.search(r"travels ([0-9.]+) times the load angle", line).group(1))
    assert seen == pytest.approx(101, rel=RATIO_TOLERANCE) and "R = 121" in line  # no alarm at the true R
    code, _o, err = cli_run(["frf", cobot_hold_log, "--gear-ratio", "101", "--out", tmp_path / "f.csv"])
    assert code == 0 and "gear ratio" not in err, err


def test_low_pass_in_place_equals_the_plain_formula():
    """The travel ratio's low-pass, computed in place, is the plain formula bit for bit."""
    from sysid.conventions import _low_passed
    from sysid.longfft import irfft, rfft

    rng = np.random.default_rng(1)
    for n in (16, 1001, 300_001):  # the last one through scipy's FFT (sysid.longfft)
        x = np.cumsum(rng.normal(size=n))
        line = x[0] + (x[-1] - x[0]) * np.arange(n) / (n - 1)
        f = np.fft.rfftfreq(n, 1e-4)
        y = irfft(rfft(x - line) / (1.0 + (f / 2.0) ** 4), n) + line
        assert np.array_equal(_low_passed(x, 1e-4, 2.0), y - float(np.mean(y)))


def test_low_pass_of_stacked_signals_is_each_signal_on_its_own():
    """Signals low-passed together in rows (on the FFT's threads) are those low-passed one by one, bit for bit."""
    from sysid.conventions import _low_passed

    rng = np.random.default_rng(2)
    for n in (1001, 300_001):
        x = np.cumsum(rng.normal(size=(2, n)), axis=1)
        both = _low_passed(x, 1e-4, 2.0)
        for row, one in zip(x, both):
            assert np.array_equal(_low_passed(row, 1e-4, 2.0), one)


def test_low_band_of_a_long_record_gives_the_checks_figures_of_the_full_rate():
    """The checks' low-pass of a long record from block means (a lower rate) against the full-rate
    low-pass: two correlated random walks with their own fast content, 10 minutes at 10 kHz (the
    block means are then at 1 kHz): ratio and correlation within 1e-6, the ranges within 1e-4."""
    from sysid.conventions import _low_band, _low_passed

    rng = np.random.default_rng(4)
    n, dt = 6_000_000, 1e-4
    walk = np.cumsum(rng.normal(size=n)) * 1e-3
    t = np.arange(n) * dt
    x = np.stack([100.0 * walk + 0.01 * np.sin(2 * np.pi * 97.0 * t), walk + 1e-4 * rng.normal(size=n)])
    full, low = _low_passed(x, dt, 2.0), _low_band(x, dt, 2.0)
    assert low.shape[1] < full.shape[1] // 5

    def figures(m, lo):
        return (np.dot(m, lo) / np.dot(lo, lo), np.dot(m, lo) / np.sqrt(np.dot(m, m) * np.dot(lo, lo)),
                np.ptp(m), np.ptp(lo))

    for a, b, tol in zip(figures(*full), figures(*low), (1e-6, 1e-6, 1e-4, 1e-4)):
        assert b == pytest.approx(a, rel=tol)


def test_a_torque_constant_for_a_log_without_a_current_is_named_unused(cli_run):
    """--torque-constant on a log whose torques are in N m scales nothing: info says so; without
    the flag no such note."""
    log = Path(__file__).parent.parent / "sample_logs" / "paper_multisine.csv.gz"
    code, out, err = cli_run(["info", log, "--torque-constant", "0.1"])
    assert code == 0 and "K_t = 0.1 N m/A is given" in out + err and "scales nothing" in out + err
    code, out, err = cli_run(["info", log])
    assert code == 0 and "scales nothing" not in out + err


def test_the_low_band_of_listed_signals_is_that_of_their_stacked_rows():
    """The checks' low band of signals given as a list (only their block means stacked) against the
    same signals stacked into rows, bit for bit: long records (block means) and short ones."""
    from sysid.conventions import _low_band

    rng = np.random.default_rng(21)
    for n, dt in ((40_003, 1e-4), (5000, 1e-3), (100, 1e-2), (10, 1e-3)):
        a, b = np.cumsum(rng.normal(size=n)), rng.normal(size=n) + 3.0
        assert np.array_equal(_low_band([a, b], dt, 2.0), _low_band(np.stack([a, b]), dt, 2.0))


def test_a_closed_loop_log_without_excitation_is_named_for_evaluate(cli_run, tmp_path):
    """The disturbance sample log (a [controller] table, no excitation): frf warns that its FRF is
    the loop's, and a failed fit says so; the multisine log gets no such remark."""
    from sysid.conventions import closed_loop_note

    samples = Path(__file__).resolve().parents[1] / "sample_logs"
    assert "sysid evaluate" in closed_loop_note(read_log(samples / "disturbance_prop.csv.gz"))
    assert closed_loop_note(read_log(samples / "paper_multisine.csv.gz")) is None
    code, _out, err = cli_run(["frf", samples / "disturbance_prop.csv.gz", "--out", tmp_path / "f.csv"])
    assert code == 0 and "closed-loop log ([controller] table) with no excitation" in err, err
    code, _out, err = cli_run(["fit", samples / "disturbance_prop.csv.gz", "--out", tmp_path / "p.toml"])
    assert code == 1 and "closed-loop log" in err and len(err.strip().splitlines()) == 1, err
    # a closed-loop log is what evaluate and a moving joint's stiffness read: no remark outside an FRF
    assert not any("closed-loop log" in n for n in log_notes(read_log(samples / "disturbance_prop.csv.gz")))
    code, out, err = cli_run(["info", samples / "disturbance_prop.csv.gz"])
    assert code == 0 and "closed-loop log" not in out + err
