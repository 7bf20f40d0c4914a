"""Parameter files: exact round trip and validation on read (docs/file-formats.md)."""

import math

import pytest
from hypothesis import given, settings, strategies as st

from sysid.errors import InputError
from sysid.fileio import write_text
from sysid.model import PAPER_TABLE1
from sysid.params import ParamFile, dumps_params, loads_params, read_params, write_params

_pos = st.floats(min_value=1e-12, max_value=1e12, allow_nan=False, allow_infinity=False)


def _example():
    return ParamFile(
        R=101.0,
        parameters={"J_M": 1.2e-4, "J_L": 2.1, "D_M": 5.0e-4, "D_L": 3.0, "K": 2.4e4, "delay": 5.0e-4},
        stddev={"J_M": 1e-6, "J_L": 0.01, "D_M": 1e-5, "D_L": 0.05, "K": 50.0, "delay": 1e-6},
        provenance={"tool": "twomass-sysid", "inputs": [{"file": "a.csv", "sha256": "00"}]},
        tables={"fit": {"normalized_cost": 1.02}, "correlation": {"names": ["J_M", "K"], "matrix": [[1.0, 0.2], [0.2, 1.0]]}},
    )


def test_write_read_write_same_bytes(tmp_path):
    p1, p2 = tmp_path / "a.toml", tmp_path / "b.toml"
    write_params(p1, _example())
    pf = read_params(p1)
    write_params(p2, pf)
    assert p1.read_bytes() == p2.read_bytes()
    assert pf.two_mass().K == 2.4e4 and pf.two_mass().R == 101.0
    assert pf.tables["correlation"]["matrix"][0][1] == 0.2


@settings(max_examples=50)
@given(J_M=_pos, J_L=_pos, K=_pos, D=st.floats(min_value=0, max_value=1e6), R=_pos)
def test_round_trip_any_values(J_M, J_L, K, D, R):
    pf = ParamFile(R=R, parameters={"J_M": J_M, "J_L": J_L, "D_M": D, "D_L": D, "K": K, "delay": 0.0})
    text = dumps_params(pf)
    back = loads_params(text)
    assert back == pf
    assert dumps_params(back) == text


@pytest.mark.parametrize(
    "edit,msg",
    [
        ("K = 93.6137\n", "K is missing"),
        ("K = -1.0\n", "K = -1.0 must be > 0"),
        ("K = nan\n", "K = nan is not finite"),
        ("K = inf\n", "not finite"),
        ('K = "stiff"\n', "is not a number"),
    ],
)
def test_invalid_files_are_rejected(tmp_path, edit, msg):
    pf = ParamFile(R=1.0, parameters={k: getattr(PAPER_TABLE1, k) for k in ("J_M", "J_L", "D_M", "D_L", "K")})
    text = dumps_params(pf)
    text = text.replace("K = 93.6137\n", "" if msg == "K is missing" else edit)
    p = tmp_path / "p.toml"
    write_text(p, text)
    with pytest.raises(InputError, match=msg):
        read_params(p)


def test_schema_and_missing_file(tmp_path):
    p = tmp_path / "p.toml"
    write_text(p, 'schema = "other/2"\n')
    with pytest.raises(InputError, match="schema"):
        read_params(p)
    with pytest.raises(InputError, match="not found"):
        read_params(tmp_path / "missing.toml")


def test_stiffness_only_file(tmp_path):
    pf = ParamFile(R=1.0, tables={"stiffness": {"model": "linear", "coefficients": {"k": 93.0}}})
    p = tmp_path / "s.toml"
    write_params(p, pf)
    back = read_params(p, require_model=False)
    assert back.tables["stiffness"]["model"] == "linear" and not back.has_model()
    with pytest.raises(InputError, match="J_M is missing"):
        read_params(p)


def test_write_refuses_invalid_and_leaves_nothing(tmp_path):
    bad = ParamFile(R=1.0, parameters={"J_M": 1.0, "J_L": 1.0, "D_M": 0.0, "D_L": 0.0, "K": math.inf})
    p = tmp_path / "x.toml"
    with pytest.raises(InputError):
        write_params(p, bad)
    assert list(tmp_path.iterdir()) == []


def test_parameters_per_amp_are_refused_where_a_controller_needs_si(tmp_path, cli_run):
    """A fit of a current logged without a torque constant has its parameters per N m/A
    ([units] torque in A): export and evaluate, whose controllers act in N m, refuse them in one
    line; the same file marked N m is accepted."""
    from pathlib import Path

    body = ('schema = "sysid.params/1"\n[model]\nstructure = "two-mass"\nR = 1.0\n[parameters]\n'
            "J_M = 0.002\nJ_L = 0.0057\nD_M = 0.006\nD_L = 0.0859\nK = 93.6\n[units]\n")
    amp, si = tmp_path / "amp.params.toml", tmp_path / "si.params.toml"
    amp.write_text(body + 'torque = "A (a current, no torque constant: K_t = 1, the parameters are per N m/A)"\n')
    si.write_text(body + 'torque = "N m"\n')
    assert read_params(amp).per_amp and not read_params(si).per_amp
    export = ["export", None, "--sample-time", "1e-4", "--controller", "prop", "--pid", "2,100,0.002,0.001"]
    code, out, err = cli_run([amp if a is None else a for a in export])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "per N m/A" in err and "--torque-constant" in err, err
    code, out, err = cli_run([si if a is None else a for a in export])
    assert code == 0, err
    log = Path(__file__).resolve().parents[1] / "sample_logs" / "disturbance_prop.csv.gz"
    code, out, err = cli_run(["evaluate", log, "--params", amp])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "per N m/A" in err, err
