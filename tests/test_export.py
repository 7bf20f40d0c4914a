"""Export: the exported coefficients, run as plain difference equations, reproduce the controller."""

from __future__ import annotations

import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from sysid_cli import app
from experiments.controllers import ControllerSpec, PIDGains, build_controller
from experiments.export import export_document, export_spec, parse_pid, to_c_header, to_json
from sysid.errors import InputError
from sysid.fileio import write_csv
from sysid.logs import read_log
from sysid.model import PAPER_TABLE1, TwoMassParams
from sysid.params import ParamFile, write_params

PID = PIDGains(3.0, 300.0, 0.01, 3e-4)
CASES = [
    ("conv1", False, "tustin"),
    ("conv2", False, "tustin"),
    ("prop", False, "tustin"),
    ("motor-dob", False, "tustin"),
    ("prop", True, "tustin"),
    ("prop", True, "backward-euler"),
    ("conv2", False, "backward-euler"),
]


def interpret(doc: dict, rows) -> np.ndarray:
    """A firmware-style interpreter of the exported document, written from its documentation."""
    blocks = doc["blocks"]
    state = {b["name"]: [[0.0, 0.0] for _ in b["sections"]] for b in blocks}

    def cascade(b, w, update):
        for sec, st in zip(b["sections"], state[b["name"]]):
            b0, b1, b2 = sec["b"]
            _, a1, a2 = sec["a"]
            y = b0 * w + st[0]
            if update:
                st[0], st[1] = b1 * w - a1 * y + st[1], b2 * w - a2 * y
            w = y
        return w

    out = []
    for tau_ref, tau_s, theta_m, theta_l in rows:
        v = {"tau_ref": tau_ref, "tau_s": tau_s, "theta_m": theta_m, "theta_l": theta_l}
        acc = 0.0
        for b in blocks:
            if b["name"] == doc["loop"]:
                continue
            v[b["name"]] = cascade(b, sum(c * v[k] for k, c in b["input"].items()), True)
            acc += doc["command"].get(b["name"], 0.0) * v[b["name"]]
        if doc["loop"] is None:
            out.append(acc)
            continue
        lb = next(b for b in blocks if b["name"] == doc["loop"])
        rest = sum(c * v[k] for k, c in lb["input"].items() if k != "T_M")
        y0 = cascade(lb, 0.0, False)
        d = 1.0
        for sec in lb["sections"]:
            d *= sec["b"][0]
        g, c = doc["command"][doc["loop"]], lb["input"]["T_M"]
        tm = (acc + g * (y0 + d * rest)) / (1.0 - g * d * c)
        cascade(lb, c * tm + rest, True)
        out.append(tm)
    return np.array(out)


@pytest.fixture(scope="module")
def log(tmp_path_factory):
    """A synthetic torque-control log written and read back through the log reader."""
    rng = np.random.default_rng(11)
    n, T = 3000, 1e-4
    t = np.arange(n) * T
    theta_l = 0.05 * np.sin(2 * np.pi * 0.7 * t) + 2e-6 * rng.standard_normal(n)
    tau_s = 0.3 * np.sin(2 * np.pi * 1.0 * t) + 0.005 * rng.standard_normal(n)
    frame = pd.DataFrame(
        {
            "t": t,
            "tau_m": np.zeros(n),
            "tau_s": tau_s,
            "theta_m": theta_l + tau_s / PAPER_TABLE1.K,
            "theta_l": theta_l,
            "tau_ref": np.where(t > 0.05, 0.5, 0.0),
        }
    )
    path = write_csv(tmp_path_factory.mktemp("log") / "run.csv", frame, float_format="%.17g")
    data = read_log(path).data
    return [data[k].to_numpy() for k in ("tau_ref", "tau_s", "theta_m", "theta_l")]


def _doc(controller, dob, disc):
    spec = export_spec(PAPER_TABLE1, 1e-4, controller, PID, None, dob, discretization=disc)
    return spec, export_document(spec, PAPER_TABLE1.as_dict())


@pytest.mark.parametrize("controller,dob,disc", CASES)
def test_exported_json_reproduces_controller(log, controller, dob, disc):
    spec, doc = _doc(controller, dob, disc)
    doc = json.loads(to_json(doc))  # what a firmware tool would read
    y_lib = build_controller(spec).run(*log)
    y_exp = interpret(doc, zip(*log))
    scale = np.max(np.abs(y_lib))
    np.testing.assert_allclose(y_exp, y_lib, rtol=0, atol=1e-12 * scale)
    assert ControllerSpec.from_table(doc["controller"], "export") == spec


def _parse_header(text: str, doc: dict) -> dict:
    """Rebuild the block coefficients from the C header's arrays (17 significant digits)."""
    parsed = json.loads(json.dumps(doc))
    for b in parsed["blocks"]:
        m = re.search(r"sysid_%s_sos\[\d+\]\[6\] = \{(.*?)\n\};" % re.escape(b["name"]), text, re.S)
        rows = re.findall(r"\{([^{}]*)\}", m.group(1))
        nums = [[float(x) for x in r.split(",")] for r in rows]
        b["sections"] = [{"b": r[:3], "a": r[3:]} for r in nums]
    return parsed


@pytest.mark.parametrize("controller,dob,disc", CASES[:5])
def test_c_header_numbers_are_exact(log, controller, dob, disc):
    spec, doc = _doc(controller, dob, disc)
    text = to_c_header(doc)
    assert _parse_header(text, doc)["blocks"] == doc["blocks"]
    for word in ("kg m^2", "N m/rad", "sample", "tau_q"):
        assert word in text


@pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler")
@pytest.mark.parametrize("controller,dob", [("conv2", False), ("prop", True)])
def test_c_header_reference_step_compiles_and_matches(tmp_path, log, controller, dob):
    spec, doc = _doc(controller, dob, "tustin")
    (tmp_path / "ctl.h").write_text(to_c_header(doc))
    (tmp_path / "main.c").write_text(
        '#include <stdio.h>\n#include "ctl.h"\n'
        "int main(void) {\n    sysid_ctl_state s = {0};\n    double a, b, c, d;\n"
        '    while (scanf("%lf %lf %lf %lf", &a, &b, &c, &d) == 4) {\n'
        '        printf("%.17g\\n", sysid_ctl_step(&s, a, b, c, d));\n    }\n    return 0;\n}\n'
    )
    exe = tmp_path / "ctl"
    subprocess.run(
        ["gcc", "-std=c99", "-O0", "-ffp-contract=off", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(tmp_path / "main.c")],
        check=True,
        capture_output=True,
    )
    rows = "\n".join(" ".join(repr(float(x)) for x in r) for r in zip(*log))
    res = subprocess.run([str(exe)], input=rows, capture_output=True, text=True, check=True)
    y_c = np.array([float(x) for x in res.stdout.split()])
    y_lib = build_controller(spec).run(*log)
    np.testing.assert_allclose(y_c, y_lib, rtol=0, atol=1e-12 * np.max(np.abs(y_lib)))


def test_cobot_gear_ratio_export():
    plant = TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5e-4, D_L=3.0, K=2.4e4, R=101.0)
    spec = export_spec(plant, 2e-4, "prop", PIDGains(0.05, 5.0, 0.0, 0.0), motor_dob=True)
    doc = json.loads(to_json(export_document(spec)))
    mdob = next(b for b in doc["blocks"] if b["name"] == "mdob_q")
    assert mdob["input"]["tau_s"] == pytest.approx(-1 / 101.0)
    rng = np.random.default_rng(2)
    u = [rng.standard_normal(800) * s for s in (1.0, 10.0, 1e-2, 1e-4)]
    y = build_controller(spec).run(*u)
    np.testing.assert_allclose(interpret(doc, zip(*u)), y, rtol=0, atol=1e-12 * np.max(np.abs(y)))


def test_parse_pid_and_bad_export_arguments():
    assert parse_pid("3, 300, 0.01, 3e-4") == PID
    for bad in ("3,300,0.01", "a,b,c,d", "-1,0,0,0"):
        with pytest.raises(InputError, match="--pid"):
            parse_pid(bad)
    with pytest.raises(InputError, match="--controller 'pid'"):
        export_spec(PAPER_TABLE1, 1e-4, "pid", PID)
    with pytest.raises(InputError, match="--sample-time"):
        export_spec(PAPER_TABLE1, 0.0, "prop", PID)
    with pytest.raises(InputError, match="--order"):
        export_spec(PAPER_TABLE1, 1e-4, "prop", PID, order=1)
    with pytest.raises(InputError, match="--pid: missing"):
        export_spec(PAPER_TABLE1, 1e-4, "prop", None)
    assert export_spec(PAPER_TABLE1, 1e-4, "conv2", PID).K_n == PAPER_TABLE1.K


@pytest.fixture()
def param_file(tmp_path):
    pf = ParamFile(R=1.0, parameters={k: getattr(PAPER_TABLE1, k) for k in ("J_M", "J_L", "D_M", "D_L", "K")})
    return write_params(tmp_path / "joint.toml", pf)


def test_cli_export_json_and_header(tmp_path, param_file, log):
    runner = CliRunner()
    out = tmp_path / "ctl.json"
    before = param_file.read_bytes()
    res = runner.invoke(
        app,
        ["export", str(param_file), "--sample-time", "1e-4", "--controller", "conv2", "--kn", "468.0685",
         "--pid", "3,300,0.01,3e-4", "--out", str(out)],
    )
    assert res.exit_code == 0, res.output
    doc = json.loads(out.read_text())
    assert doc["controller"]["dob"]["K_n"] == 468.0685 and doc["provenance"]["inputs"][0]["file"] == "joint.toml"
    spec = ControllerSpec.from_table(doc["controller"])
    np.testing.assert_allclose(interpret(doc, zip(*log)), build_controller(spec).run(*log), rtol=0,
                               atol=1e-12 * np.max(np.abs(build_controller(spec).run(*log))))
    res = runner.invoke(
        app, ["export", str(param_file), "--sample-time", "1e-4", "--format", "c-header", "--kp", "3", "--motor-dob"]
    )
    assert res.exit_code == 0 and "#define SYSID_MDOB_Q_NSEC 2" in res.stdout
    assert param_file.read_bytes() == before


@pytest.mark.parametrize(
    "args,expect",
    [
        (["--sample-time", "1e-4", "--kp", "1", "--format", "yaml"], "--format 'yaml'"),
        (["--sample-time", "1e-4", "--pid", "1,2"], "--pid '1,2'"),
        (["--sample-time", "1e-4", "--kp", "1", "--controller", "conv2", "--motor-dob"], "--motor-dob"),
        (["--sample-time", "0", "--kp", "1"], "--sample-time = 0.0"),
    ],
)
def test_cli_export_bad_arguments(tmp_path, param_file, args, expect):
    out = tmp_path / "x.json"
    res = CliRunner().invoke(app, ["export", str(param_file), *args, "--out", str(out)])
    assert isinstance(res.exception, InputError) and expect in str(res.exception), res.output
    assert "\n" not in str(res.exception) and not out.exists()


def test_cli_export_error_is_one_line_exit_2(tmp_path):
    """Through the console entry point: one line on stderr, exit code 2, nothing written."""
    out = tmp_path / "x.json"
    res = subprocess.run(
        [sys.executable, "-c", "import sysid_cli; sysid_cli.main()", "export", str(tmp_path / "missing.toml"),
         "--sample-time", "1e-4", "--kp", "1", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=Path(__file__).resolve().parents[1],
    )
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sysid: error: ") and "missing.toml" in lines[0], res.stderr
    assert not out.exists()
