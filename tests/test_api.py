"""The Python API (``sysid.*``, ``experiments.evaluate``/``simulate``) against the command line.

Each result's ``.to_dict()`` must be the object the command's ``--json`` prints (run as a separate
process, the console script), compared number by number to 1e-9; the figure functions return
``(fig, axes)`` without pyplot state; bad input raises InputError with the command's message.
"""

import json
import math
import subprocess
import sys
from pathlib import Path

import matplotlib.pyplot as plt
import pytest
from matplotlib.figure import Figure

import experiments
import sysid
from sysid.errors import InputError
from sysid.resources import sample_logs_dir

SYSID = Path(sys.executable).with_name("sysid")
SAMPLES = sample_logs_dir()
MULTISINE = SAMPLES / "paper_multisine.csv.gz"
SWEEP = SAMPLES / "stiffness_sweep.csv.gz"
CLOSED = sorted(SAMPLES.glob("disturbance_*.csv.gz"))[:2]


def _cli(args, cwd):
    return subprocess.run([str(SYSID), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=600)


def _cli_json(args, cwd, quiet=True) -> dict:
    r = _cli([*args, "--json", *(["--quiet"] if quiet else [])], cwd)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def _as_printed(obj):
    """``obj`` as ``--json`` prints it (non-finite floats null, tuples lists)."""
    from sysid_cli import _json_safe

    return json.loads(json.dumps(_json_safe(obj)))


def _compare(api, printed, path="", rtol=1e-9) -> int:
    """Assert ``api`` (a to_dict() after _as_printed) equals ``printed``; numbers to ``rtol`` relative.
    Returns how many numbers were compared."""
    if isinstance(printed, dict):
        assert isinstance(api, dict) and set(api) == set(printed), (path, set(api) ^ set(printed))
        return sum(_compare(api[k], printed[k], f"{path}.{k}", rtol) for k in printed)
    if isinstance(printed, list):
        assert isinstance(api, list) and len(api) == len(printed), path
        return sum(_compare(a, b, f"{path}[{i}]", rtol) for i, (a, b) in enumerate(zip(api, printed)))
    if isinstance(printed, bool) or printed is None or isinstance(printed, str):
        assert api == printed, (path, api, printed)
        return 0
    assert isinstance(api, (int, float)) and not isinstance(api, bool), (path, api)
    assert math.isclose(api, printed, rel_tol=rtol, abs_tol=1e-300), (path, api, printed)
    return 1


def _without_out(printed: dict, *keys) -> dict:
    keys = keys or ("out",)
    assert all(k in printed for k in keys)
    return {k: v for k, v in printed.items() if k not in keys}


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    return tmp_path_factory.mktemp("api")


@pytest.fixture(scope="module")
def log_fit():
    return sysid.fit([sysid.read_log(MULTISINE)])


@pytest.fixture(scope="module")
def params_file(folder, log_fit):
    from sysid.params import write_params

    path = folder / "sample.params.toml"
    write_params(path, log_fit.paramfile)
    return path


def test_a_fit_through_the_api_equals_sysid_fit_json(folder, log_fit):
    printed = _cli_json(["fit", MULTISINE, "--out", folder / "cli.params.toml"], folder)
    n = _compare(_as_printed(log_fit.to_dict()), _without_out(printed))
    assert n > 50  # every parameter, stddev, interval, correlation and the [fit] table's numbers
    assert log_fit.params.K == printed["parameters"]["K"] and log_fit.stddev["K"] == printed["stddev"]["K"]


def test_a_fit_of_a_path_is_the_fit_of_the_log_read(log_fit):
    by_path = sysid.fit(MULTISINE)
    _compare(_as_printed(by_path.to_dict()), _as_printed(log_fit.to_dict()))
    assert [p.name for p in by_path.used] == [p.name for p in log_fit.used] == [MULTISINE.name, "paper_multisine.toml"]


def test_a_fit_from_an_frfdata_object(folder):
    from sysid.frfio import write_frf_csv

    from sysid.frfio import read_frf_csv

    frf = sysid.frf(MULTISINE)
    fit = sysid.fit(frf)
    assert fit.frf.f.size == frf.f.size and fit.result.converged and not fit.logs
    # the same fit as `sysid fit FRF.csv` of that FRF written out and read back
    csv = write_frf_csv(folder / "sample.frf.csv", frf)
    printed = _without_out(_cli_json(["fit", csv, "--out", folder / "f.toml"], folder))
    assert _compare(_as_printed(sysid.fit(read_frf_csv(csv)).to_dict()), printed) > 50
    _compare(_as_printed(sysid.fit(csv).to_dict()), printed)
    # in memory the covariance is Hermitian to rounding (1e-22 of 0.1), the file keeps one triangle:
    # the estimates agree to 1e-9, the band refits of a barely identified k_ground to about 1e-9
    _compare(_as_printed(fit.to_dict())["parameters"], printed["parameters"])
    _compare(_as_printed(fit.to_dict()), printed, rtol=1e-7)
    band = sysid.fit(frf, band=(2, 200), exclude=["40:60"])
    kept = ((frf.f >= 2) & (frf.f <= 200) & ~((frf.f >= 40) & (frf.f <= 60))).sum()
    assert band.to_dict()["fit"]["lines"] == kept < frf.f.size
    with pytest.raises(InputError, match="apply to logs, not to an FRF"):
        sysid.fit(frf, joint=2)


def test_frf_to_dict_is_sysid_frf_json(folder):
    frf = sysid.frf([MULTISINE], band="1:300")
    printed = _cli_json(["frf", MULTISINE, "--band", "1:300", "--out", folder / "x.frf.csv"], folder)
    assert _compare(_as_printed(frf.to_dict()), _without_out(printed)) > 10
    assert frf.f.max() <= 300


def test_info_to_dict_is_sysid_info_json(folder):
    summary = sysid.info(MULTISINE)
    _compare(_as_printed(summary.to_dict()), _cli_json(["info", MULTISINE], folder, quiet=False))


def test_stiffness_to_dict_is_sysid_stiffness_json(folder, params_file):
    st = sysid.stiffness(SWEEP, points=21)
    printed = _cli_json(["stiffness", SWEEP, "--points", "21"], folder)
    assert _compare(_as_printed(st.to_dict()), printed) > 50
    assert len(st.to_dict()["table"]["dtheta"]) == 21
    # with a fit to cross-check against (its K is the paper bench's, not this cobot's: the check disagrees)
    checked = sysid.stiffness(SWEEP, params=params_file, dtheta_range="-5e-4:5e-4")
    printed = _cli_json(["stiffness", SWEEP, "--params", params_file, "--range", "-5e-4:5e-4"], folder)
    _compare(_as_printed(checked.to_dict()), printed)
    assert checked.cross_check is not None and checked.cross_check.range_source == "--range"


def test_evaluate_to_dict_is_sysid_evaluate_json(folder, params_file, log_fit):
    ev = experiments.evaluate(CLOSED, params_file, kn_ratios=(1, 5))
    printed = _cli_json(["evaluate", *CLOSED, "--params", params_file, "--kn-ratios", "1,5"], folder)
    assert _compare(_as_printed(ev.to_dict()), printed) > 50
    # the plant may be given as the fit itself
    again = experiments.evaluate(CLOSED, log_fit, kn_ratios="1,5")
    _compare(_as_printed(again.to_dict()), printed)


def test_simulate_to_dict_and_log_are_sysid_simulates(folder):
    sim = sysid.simulate("stiffness", cycles=1, period=2, seed=4, set=["tau_s_noise=0.01"])
    printed = _cli_json(["simulate", "stiffness", "--out", "cli.csv", "--cycles", "1", "--period", "2", "--seed", "4",
                         "--set", "tau_s_noise=0.01"], folder)
    _compare(_as_printed(sim.to_dict()), _without_out(printed, "log", "sidecar"))
    path, side = sim.write(folder / "api.csv")
    assert path.read_bytes() == (folder / "cli.csv").read_bytes()
    assert side.read_text().split("[provenance]")[0] == (folder / "cli.toml").read_text().split("[provenance]")[0]
    assert sim.meta["experiment"]["scenario"] == "stiffness" and sim.meta["truth"]["R"] == 101


def test_closed_loop_simulation_is_sysid_simulate_disturbance(folder):
    sim = experiments.simulate("disturbance", controller="conv2", kn_ratio=5, duration=0.3, columns="vendor")
    printed = _cli_json(["simulate", "disturbance", "--out", "d.csv.gz", "--controller", "conv2", "--kn-ratio", "5",
                         "--duration", "0.3", "--columns", "vendor"], folder)
    _compare(_as_printed(sim.to_dict()), _without_out(printed, "log", "sidecar"))
    path, _side = sim.write(folder / "api_d.csv.gz")
    assert path.read_bytes() == (folder / "d.csv.gz").read_bytes()
    with pytest.raises(InputError, match=r"experiments\.simulate\('disturbance'"):
        sysid.simulate("disturbance")


def test_a_fleet_is_simulated_log_by_log():
    fleet = sysid.simulate("fleet", robots=1, joints=1, dates=2, periods=2)
    logs = list(fleet.logs())
    assert [name for name, _ in logs] == ["R01/j1_2024-01-15", "R01/j1_2024-07-15"]
    assert fleet.spec.outliers == ()  # fewer than 3 robots: no default outliers


def test_figure_functions_return_fig_and_axes(log_fit):
    before = plt.get_fignums()
    st = sysid.stiffness(SWEEP)
    ev = experiments.evaluate(scenario=None, logs=CLOSED[:1], params=log_fit, kn_ratios=(5,))
    figures = (log_fit.plot(), log_fit.plot("residuals"), log_fit.frf.plot(), log_fit.logs[0].plot(), st.plot(),
               ev.plot(5.0))
    for fig, axes in figures:
        assert isinstance(fig, Figure)
        flat = list(axes.values()) if isinstance(axes, dict) else list(getattr(axes, "flat", axes))
        assert flat and all(ax.figure is fig for ax in flat)
        assert any(ax.lines or ax.collections for ax in flat)
    assert plt.get_fignums() == before  # no pyplot state


@pytest.mark.parametrize("call, args", [
    (lambda: sysid.read_log(SAMPLES / "missing.csv"), ["info", SAMPLES / "missing.csv"]),
    (lambda: sysid.fit(MULTISINE, band="300:20"), ["fit", MULTISINE, "--band", "300:20", "--out", "x.toml"]),
    (lambda: sysid.fit(MULTISINE, fix=["K"]), ["fit", MULTISINE, "--fix", "K", "--out", "x.toml"]),
    (lambda: sysid.fit(MULTISINE, joint="two"), ["fit", MULTISINE, "--joint", "two", "--out", "x.toml"]),
    (lambda: sysid.stiffness(SWEEP, model="quartic"), ["stiffness", SWEEP, "--model", "quartic"]),
    (lambda: sysid.simulate("multisine", plant="robot"), ["simulate", "multisine", "--out", "x.csv", "--plant", "robot"]),
    (lambda: experiments.evaluate(CLOSED), ["evaluate", *CLOSED]),
])
def test_bad_input_raises_input_error_with_the_commands_line(folder, call, args):
    with pytest.raises(InputError) as exc:
        call()
    message = str(exc.value)
    assert "\n" not in message
    r = _cli(args, folder)
    assert r.returncode == 2 and r.stderr.strip() == f"sysid: error: {message}", r.stderr


def test_options_are_given_one_way():
    from sysid.fitjob import FitOptions

    with pytest.raises(InputError, match="give the options one way"):
        sysid.fit(MULTISINE, R=2.0, options=FitOptions())
    with pytest.raises(InputError, match="already read; map apply"):
        sysid.frf(sysid.read_log(MULTISINE), map=["tau_m=tau_m"])
    with pytest.raises(InputError, match="unknown option 'fmin'"):
        sysid.simulate("stiffness", fmin=3)


def test_import_sysid_is_light_and_all_names_resolve():
    code = ("import sys, sysid, experiments; "
            "print(sorted(m for m in sys.modules if m.split('.')[0] in ('numpy', 'pandas', 'scipy', 'matplotlib')))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0 and r.stdout.strip() == "[]", r.stdout + r.stderr
    for name in sysid.__all__:
        assert getattr(sysid, name) is not None, name
    for name in experiments.__all__:
        assert getattr(experiments, name) is not None, name
    assert callable(sysid.fit) and callable(sysid.frf) and callable(sysid.stiffness) and callable(sysid.info)
