"""The main job: `sysid demo` on the shipped sample logs, end to end."""

import json

import pypdf

from sysid.params import read_params


def test_demo_runs_the_pipeline_and_prints_the_report(tmp_path, cli_run):
    out = tmp_path / "demo"
    code, stdout, stderr = cli_run(["demo", "--out", out, "--quiet"])
    assert code == 0, stderr
    assert stdout.strip() == f"report: {out / 'report.pdf'}"
    for name in ("frf.csv", "params.toml", "stiffness.toml", "evaluation.json", "report.pdf"):
        assert (out / name).is_file(), name
    pf = read_params(out / "params.toml")
    # the shipped paper-bench log identifies Table 1 (the acceptance bounds of the identifier)
    for name, truth, tol in (("J_M", 0.002, 0.01), ("J_L", 0.0057, 0.01), ("K", 93.6137, 0.01),
                             ("D_M", 0.006, 0.10), ("D_L", 0.0859, 0.10)):
        assert abs(pf.parameters[name] / truth - 1) < tol, (name, pf.parameters[name])
    ev = json.loads((out / "evaluation.json").read_text())
    assert all(r["match"] for r in ev["replay"]) and len(ev["replay"]) == 6
    unstable = [v for v in ev["variants"] if not v["stable"]]
    assert [(v["method"], v["kn_ratio"]) for v in unstable] == [("conv2", 5.0)]
    reader = pypdf.PdfReader(str(out / "report.pdf"))
    assert len(reader.pages) >= 15
    text = reader.pages[0].extract_text()
    assert "paper_multisine.csv.gz" in text and "J_M" in text and "95 % interval" in text
    stiff = read_params(out / "stiffness.toml", require_model=False).tables["stiffness"]
    assert stiff["model"] == "three-segment"


def test_sample_logs_are_package_data():
    """The sample logs are found through importlib.resources as the package sysid.sample_logs (the
    top-level sample_logs/ folder mapped by pyproject.toml), not next to sysid_cli.py; CI checks the same
    from a wheel installed outside the checkout."""
    from importlib import resources

    from sysid.resources import sample_logs_dir

    folder = sample_logs_dir()
    assert str(folder) == str(resources.files("sysid.sample_logs"))
    names = {p.name for p in folder.iterdir()}
    for stem in ("paper_multisine", "stiffness_sweep", "disturbance_conv1", "disturbance_prop_mdob"):
        assert {f"{stem}.csv.gz", f"{stem}.toml"} <= names, stem
