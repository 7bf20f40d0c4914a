"""Outputs a command cannot write, and a sidecar gear ratio that is no number: one line, exit 2,
nothing written."""

from pathlib import Path

import pytest

SAMPLES = Path(__file__).resolve().parents[1] / "sample_logs"
LOG = SAMPLES / "paper_multisine.csv.gz"


@pytest.mark.parametrize("where", ["folder", "under_a_file"])
def test_an_output_that_cannot_be_written_is_one_line(tmp_path, cli_run, where):
    if where == "folder":
        out = tmp_path / "out"
        out.mkdir()
        needle = "is a folder"
    else:
        (tmp_path / "file").write_text("x")
        out = tmp_path / "file" / "params.toml"
        needle = "is a file, not a folder"
    before = sorted(p.name for p in tmp_path.rglob("*"))
    code, _out, err = cli_run(["fit", LOG, "--out", out])
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1 and str(out) in err and needle in err, err
    assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.rglob("*")) == before  # no temporary file left


@pytest.mark.parametrize("cmd,name,meta", [("fit", "paper_multisine", False), ("fit", "paper_multisine", True),
                                           ("stiffness", "stiffness_sweep", False)])
def test_an_output_onto_the_sidecar_read_is_refused(tmp_path, cli_run, cmd, name, meta):
    """--out naming the sidecar the command reads (LOG.toml beside the log, or --meta's) would
    overwrite an input: refused before any work, the sidecar untouched."""
    for suffix in (".csv.gz", ".toml"):
        (tmp_path / f"{name}{suffix}").write_bytes((SAMPLES / f"{name}{suffix}").read_bytes())
    sidecar = tmp_path / f"{name}.toml"
    if meta:
        sidecar = sidecar.rename(tmp_path / "side.toml")
    before = sidecar.read_bytes()
    args = [cmd, tmp_path / f"{name}.csv.gz", "--out", sidecar] + (["--meta", sidecar] if meta else [])
    code, _out, err = cli_run(args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "would overwrite an input file" in err, err
    assert sidecar.read_bytes() == before


def test_a_gear_ratio_that_is_no_number_names_the_sidecar(tmp_path, cli_run):
    log = tmp_path / "bench.csv.gz"
    log.write_bytes(LOG.read_bytes())
    sidecar = (SAMPLES / "paper_multisine.toml").read_text()
    assert "\nR = 1.0\n" in sidecar
    (tmp_path / "bench.toml").write_text(sidecar.replace("\nR = 1.0\n", '\nR = "one"\n', 1))
    code, _out, err = cli_run(["info", log])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "bench.toml" in err and "[experiment] R" in err and "expected a number" in err, err


def test_a_curve_of_another_joint_is_not_written_into_a_parameter_file(tmp_path, cli_run):
    """The paper bench's fit (R = 1) and the sample sweep (R = 101): one parameter file holds one
    joint, so ``--params`` with ``--out`` refuses, and writes nothing."""
    params = tmp_path / "params.toml"
    code, _out, err = cli_run(["fit", LOG, "--out", params, "--quiet"])
    assert code == 0, err
    out = tmp_path / "joint.toml"
    code, _out, err = cli_run(["stiffness", SAMPLES / "stiffness_sweep.csv.gz", "--params", params, "--out", out])
    assert code == 2 and not out.exists(), err
    assert "R = 1" in err and "R = 101" in err and "one joint" in err, err


def test_sidecar_typos_of_tables_and_keys_the_tool_reads_are_named(tmp_path, cli_run):
    """``[signal]`` and ``Rr = 1.0``: ignored, so the analysis would run without them; the note
    names both with the table or key meant. The shipped sidecars have none."""
    log = tmp_path / "bench.csv.gz"
    log.write_bytes(LOG.read_bytes())
    sidecar = (SAMPLES / "paper_multisine.toml").read_text()
    (tmp_path / "bench.toml").write_text(sidecar.replace("\nR = 1.0\n", "\nRr = 1.0\n", 1).replace("[signals]", "[signal]"))
    code, out, err = cli_run(["info", log])
    assert code == 0, err
    assert "[signal] (did you mean [signals]?)" in out and "[experiment] Rr (did you mean R?)" in out, out
    code, _out, err = cli_run(["frf", log, "--out", tmp_path / "frf.csv"])
    assert code == 0 and "did you mean R?" in err, err  # the analyses warn too
    for name in ("paper_multisine", "stiffness_sweep", "disturbance_prop"):
        code, out, err = cli_run(["info", SAMPLES / f"{name}.csv.gz"])
        assert code == 0 and "did you mean" not in out + err, out + err


@pytest.mark.parametrize("declared", [19999, 20001, 19990, 25000, 10000])
def test_a_declared_period_off_is_refused(tmp_path, cli_run, declared):
    """The sample log repeats every 20 000 samples; a sidecar saying one sample less or more (or
    any other period the excitation does not repeat at) gave an FRF of leakage without a word."""
    log = tmp_path / "bench.csv.gz"
    log.write_bytes(LOG.read_bytes())
    sidecar = (SAMPLES / "paper_multisine.toml").read_text()
    assert "\nsamples_per_period = 20000\n" in sidecar
    (tmp_path / "bench.toml").write_text(sidecar.replace("\nsamples_per_period = 20000\n",
                                                         f"\nsamples_per_period = {declared}\n"))
    out = tmp_path / "frf.csv"
    code, _out, err = cli_run(["frf", log, "--out", out])
    assert code == 2 and not out.exists() and len(err.strip().splitlines()) == 1, err
    assert f"samples_per_period: {declared}" in err and "repeats every 20000 samples" in err, err


def test_a_log_whose_load_does_not_move_is_named_by_the_fit(tmp_path, cli_run):
    """The stiffness sweep holds the load: its theta_l FRF is zero at every line. The fit names
    the file, the output and the likely cause in one line; frf writes without a warning line."""
    log = SAMPLES / "stiffness_sweep.csv.gz"
    code, _out, err = cli_run(["fit", log, "--out", tmp_path / "p.toml"])
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert "stiffness_sweep.csv.gz: FRF theta_l/tau_m" in err and "does it move" in err, err
    code, _out, err = cli_run(["frf", log, "--out", tmp_path / "frf.csv", "--quiet"])
    assert code == 0 and err == "", err


@pytest.mark.parametrize("args", [["fit", LOG, "--report", "r.png"], ["frf", LOG, "--report", "r.txt"],
                                  ["report", "--params", "p.toml", "--out", "r4.txt"]])
def test_a_report_not_named_pdf_is_refused(tmp_path, cli_run, args):
    """A report is a PDF: a file name with another ending is refused before any work."""
    args = [tmp_path / a if isinstance(a, str) and "." in a and "/" not in a else a for a in args]
    code, _out, err = cli_run(args)
    assert code == 2 and len(err.strip().splitlines()) == 1 and "ending in .pdf" in err, err
    assert not any(tmp_path.iterdir())


def test_an_evaluate_report_onto_its_sidecar_is_refused_before_the_replay(tmp_path, cli_run):
    """evaluate checks its --report against the logs and their sidecars before it replays (its
    report hook ran the check only after the work)."""
    for suffix in (".csv.gz", ".toml"):
        (tmp_path / f"disturbance_prop{suffix}").write_bytes((SAMPLES / f"disturbance_prop{suffix}").read_bytes())
    params = tmp_path / "p.params.toml"
    params.write_text('schema = "sysid.params/1"\n[model]\nR = 1.0\n[parameters]\n'
                      "J_M = 0.002\nJ_L = 0.0057\nD_M = 0.006\nD_L = 0.0859\nK = 93.6\n")
    sidecar = tmp_path / "disturbance_prop.toml"
    before = sidecar.read_bytes()
    code, _out, err = cli_run(["evaluate", tmp_path / "disturbance_prop.csv.gz", "--params", params, "--report", sidecar])
    assert code == 2 and len(err.strip().splitlines()) == 1 and "would overwrite an input file" in err, err
    assert sidecar.read_bytes() == before
