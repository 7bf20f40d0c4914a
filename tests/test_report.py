"""PDF reports checked by structure: page count, extracted text, metadata, reproducible bytes.

Inputs are real results (FRFs of the model with known noise fitted by sysid.frf_fit, a torsion
sweep analysed by sysid.stiffness_analysis, a log read by sysid.logs) and the files the commands write.
"""

import hashlib
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pypdf
import pytest

from sysid.fileio import tool_version
from sysid.frf_fit import fit_two_mass
from sysid.logs import read_log
from sysid.params import ParamFile, read_params, write_params
from sysid.plots import new_figure
from sysid.report import Page, parameter_rows, report_pages, write_report

sys.path.insert(0, str(Path(__file__).parent))
from test_plots import noisy_frf, paper_eval, sweep_result  # noqa: E402,F401 (paper_eval is a fixture)

SMALL = (8.27, 5.8)  # A5 landscape keeps rendering fast; fonts stay >= 8 pt
EPOCH = "1700000000"


@pytest.fixture(scope="module")
def fitted():
    frf = noisy_frf(seed=1, nf=40, periods=8)
    return fit_two_mass(frf, 1.0)


@pytest.fixture(scope="module")
def swept():
    return sweep_result(seed=1)


@pytest.fixture
def small_log(tmp_path):
    t = np.arange(200) * 1e-3
    frame = pd.DataFrame({"t": t, "tau_m": np.sin(t), "tau_s": np.cos(t), "theta_m": t, "theta_l": 0.9 * t})
    path = tmp_path / "run1.csv"
    frame.to_csv(path, index=False)
    return read_log(path)


def pdf_text(path):
    reader = pypdf.PdfReader(str(path))
    return reader, [p.extract_text() for p in reader.pages]


def test_full_report_pages_text_and_metadata(tmp_path, monkeypatch, fitted, swept, small_log):
    monkeypatch.setenv("SOURCE_DATE_EPOCH", EPOCH)
    out = tmp_path / "full.pdf"
    kw = dict(logs=[small_log], fit=fitted, stiffness=swept, command=["sysid", "test"], figsize=SMALL)
    pages = report_pages(**kw)
    titles = [p.title for p in pages]
    assert titles[0] == "Summary"
    body = [t for t in titles if not t.startswith(("Summary", "Provenance"))]
    assert body == ["Logs analysed", "Measured FRFs and model", "Fit residuals", "Stiffness curve"]
    assert titles[-1].startswith("Provenance")
    write_report(out, **kw)
    reader, text = pdf_text(out)
    assert len(reader.pages) == len(pages)
    summary = "\n".join(t for t, title in zip(text, titles) if title.startswith("Summary"))
    # the parameter table, as printed, with value, stddev and 95 % interval of each parameter
    for row in parameter_rows({**fitted.params.as_dict()}, fitted.stddev)[2:]:
        name = row.split()[0]
        if name == "R":
            continue
        v, sd = getattr(fitted.params, name), fitted.stddev[name]
        assert f"{v:.6g}" in summary and f"{sd:.3g}" in summary
        z = 1.959963984540054  # 97.5 % normal quantile
        assert f"[{v - z * sd:.5g}, {v + z * sd:.5g}]" in summary
    assert "normalized cost" in summary and f"{fitted.normalized_cost:.4g}" in summary
    assert small_log.sha256 in summary
    assert "three-segment" in summary and "hysteresis" in summary
    assert "Warnings" in summary
    # the fit (paper bench, K = 94) and the sweep (a cobot gear, K > 1e4) are different joints: said, not drawn
    assert "lies far outside the K(dtheta) curve" in summary.replace("\n", " ")
    assert f"page {len(pages)} of {len(pages)}" in text[-1]
    prov = text[-1]
    assert "sysid test" in prov and tool_version() in prov and "2023-11-14T22:13:20Z" in prov
    meta = reader.metadata
    assert meta.title == "Elastic joint identification report"
    assert meta.author == f"twomass-sysid {tool_version()}" and meta.creator == meta.author
    assert meta.subject and "two-mass model" in meta["/Keywords"]
    assert meta["/CreationDate"].startswith("D:20231114221320")


def test_same_bytes_twice_and_across_hash_seeds(tmp_path, fitted):
    """Two renderings in this process and one in a fresh interpreter with another hash seed agree."""
    pf = fitted.to_paramfile({"tool": "twomass-sysid"})
    params = tmp_path / "fit.params.toml"
    write_params(params, pf)
    script = textwrap.dedent(f"""
        import sys
        from sysid.params import read_params
        from sysid.report import write_report
        write_report(sys.argv[1], params=read_params(sys.argv[2]), inputs=[sys.argv[2]],
                     command=["sysid", "report"], figsize={SMALL!r})
    """)
    fresh = tmp_path / "fresh.pdf"
    seed = "1" if os.environ.get("PYTHONHASHSEED") != "1" else "2"
    subprocess.run([sys.executable, "-c", script, str(fresh), str(params)], check=True,
                   env={**os.environ, "SOURCE_DATE_EPOCH": EPOCH, "PYTHONHASHSEED": seed}, cwd=tmp_path)
    os.environ["SOURCE_DATE_EPOCH"] = EPOCH
    try:
        digests = []
        for name in ("a.pdf", "b.pdf"):
            write_report(tmp_path / name, params=read_params(params), inputs=[params], command=["sysid", "report"],
                         figsize=SMALL)
            digests.append(hashlib.sha256((tmp_path / name).read_bytes()).hexdigest())
    finally:
        del os.environ["SOURCE_DATE_EPOCH"]
    assert digests[0] == digests[1] == hashlib.sha256(fresh.read_bytes()).hexdigest()


def test_report_from_parameter_file_says_what_is_missing(tmp_path, fitted, swept):
    pf = fitted.to_paramfile({"tool": "twomass-sysid", "inputs": [{"file": "bench.csv", "sha256": "ab" * 32}]})
    pf = ParamFile(R=pf.R, parameters=pf.parameters, stddev=pf.stddev, provenance=pf.provenance,
                   tables={**pf.tables, "stiffness": swept.to_table()})
    path = tmp_path / "all.params.toml"
    write_params(path, pf)
    out = tmp_path / "file.pdf"
    write_report(out, params=read_params(path), inputs=[path], figsize=SMALL)
    reader, text = pdf_text(out)
    titles = [p.title for p in report_pages(params=read_params(path), inputs=[path], figsize=SMALL)]
    assert "Stiffness curve" in titles and "Measured FRFs and model" not in titles
    assert len(reader.pages) == len(titles)
    joined = "\n".join(text)
    assert "no FRF data in the input" in joined
    assert "not stored there" in joined  # the stiffness page says its bands are not in the file
    assert "bench.csv" in joined and "ab" * 32 in joined  # what the parameter file was computed from
    assert f"{fitted.params.K:.6g}" in joined


def test_extra_pages_and_their_warnings(tmp_path):
    def build():
        fig = new_figure(SMALL, "An extra page")
        ax = fig.subplots()
        ax.plot([0, 1], [0, 1], label="line")
        ax.set_xlabel("x [s]")
        ax.set_ylabel("y [N m]")
        ax.legend()
        return fig

    out = tmp_path / "extra.pdf"
    write_report(out, pages=[Page("Extra", build, warnings=("replay of run7.csv does not match",))], figsize=SMALL)
    reader, text = pdf_text(out)
    assert "An extra page" in "\n".join(text)
    assert "[Extra] replay of run7.csv does not match" in text[0].replace("\n", " ")


def test_failed_page_leaves_nothing(tmp_path):
    def broken():
        raise RuntimeError("page failed")

    out = tmp_path / "broken.pdf"
    with pytest.raises(RuntimeError, match="page failed"):
        write_report(out, pages=[Page("Broken", broken)], figsize=SMALL)
    assert list(tmp_path.iterdir()) == []


def test_cli_report(tmp_path, cli_run, fitted):
    params = tmp_path / "fit.params.toml"
    write_params(params, fitted.to_paramfile({"tool": "twomass-sysid"}))
    before = params.read_bytes()
    out = tmp_path / "rep.pdf"
    code, _, err = cli_run(["report", "--params", params, "--out", out, "--quiet"])
    assert code == 0, err
    assert params.read_bytes() == before
    reader, text = pdf_text(out)
    assert f"{fitted.params.J_M:.6g}" in text[0]
    # bad input: one line, exit 2, nothing written
    missing = tmp_path / "nope.toml"
    out2 = tmp_path / "rep2.pdf"
    code, _, err = cli_run(["report", "--params", missing, "--out", out2])
    assert code == 2 and err.count("\n") == 1 and "nope.toml" in err and not out2.exists()
    code, _, err = cli_run(["report", "--stiffness", params, "--out", out2])
    assert code == 2 and "[stiffness]" in err and not out2.exists()
    code, _, err = cli_run(["report", "--params", params, "--out", params])
    assert code == 2 and "overwrite" in err and params.read_bytes() == before
    code, _, err = cli_run(["report", "--out", out2])
    assert code == 2 and "nothing to report" in err


def test_evaluation_report(tmp_path, paper_eval):
    from experiments.paper import qualitative_checks
    from experiments.plots import evaluation_pages

    variants, responses = paper_eval
    replay = [{"log": "prop_K.csv", "method": "prop", "rms_residual": 1e-15, "max_residual": 4e-15, "match": True},
              {"log": "conv2_5K.csv", "method": "conv2", "rms_residual": 0.02, "max_residual": 0.1, "match": False,
               "diagnosis": "kp differs by a factor 1.5"}]
    titles = [p.title for p in evaluation_pages(variants, responses, figsize=SMALL)]
    assert [t for t in titles if "Fig" in t] == [
        "Evaluation, K_n = 0.2 K (Figs. 10-12)", "Evaluation, K_n = 1 K (Figs. 10-12)",
        "Evaluation, K_n = 5 K (Figs. 10-12)", "Time response with K_n = 5 K (Fig. 14)"]
    # rendered here: the tables and one Figs. 10-12 page (the CLI test below renders them all)
    pages = evaluation_pages(variants, responses, kn_ratios=(5.0,), experiment=(), replay=replay,
                             checks=qualitative_checks(variants), figsize=SMALL)
    out = tmp_path / "eval.pdf"
    write_report(out, pages=pages, title="Evaluation report", figsize=SMALL)
    reader, text = pdf_text(out)
    assert len(reader.pages) == len(report_pages(pages=pages, figsize=SMALL))
    joined = "\n".join(text)
    for v in variants:
        assert f"{v.dl_to_ts_gain:.3e}" in joined and f"{v.bandwidth_hz:.1f}" in joined
    assert "kp differs by a factor 1.5" in joined
    assert "conv2_5K.csv: the logged motor torque does not match" in text[0].replace("\n", " ")
    assert "K_n = 5 K (paper Figs. 10-12)" in joined


def test_parameter_file_with_fit_and_stiffness_tables_round_trips(tmp_path, fitted, swept):
    """Parameter-file round trip with the real [fit], [correlation] and [stiffness] tables: same bytes."""
    pf = fitted.to_paramfile({"tool": "twomass-sysid", "inputs": [{"file": "a.csv", "sha256": "00" * 32}]})
    pf = ParamFile(R=pf.R, parameters=pf.parameters, stddev=pf.stddev, provenance=pf.provenance,
                   tables={**pf.tables, "stiffness": swept.to_table()})
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    write_params(a, pf)
    back = read_params(a)
    write_params(b, back)
    assert a.read_bytes() == b.read_bytes()
    assert back.tables["stiffness"]["table"]["k"] == swept.to_table()["table"]["k"]
    assert back.parameters["K"] == fitted.params.K and back.stddev["K"] == fitted.stddev["K"]


def test_cli_report_from_frf_csv_and_stiffness_file(tmp_path, cli_run, fitted, swept):
    from sysid.frfio import write_frf_csv

    frf_csv = tmp_path / "bench.frf.csv"
    write_frf_csv(frf_csv, fitted.frf)
    params = tmp_path / "fit.params.toml"
    write_params(params, fitted.to_paramfile({"tool": "twomass-sysid"}))
    stiff = tmp_path / "sweep.params.toml"
    write_params(stiff, ParamFile(R=100.0, tables={"stiffness": swept.to_table()}))
    out = tmp_path / "rep.pdf"
    code, _, err = cli_run(["report", "--frf", frf_csv, "--params", params, "--stiffness", stiff, "--out", out, "-q"])
    assert code == 0, err
    reader, text = pdf_text(out)
    assert len(text) == 6  # summary (2 pages at A4), Bode, residuals, stiffness, provenance
    assert "Measured frequency responses and fitted two-mass model" in text[2]
    assert "Fit residuals normalized by the measured noise" in text[3]
    assert "Torsion-angle-dependent stiffness" in text[4] and "not stored there" in text[4]
    summary = text[0]
    for p in (frf_csv, params, stiff):
        assert hashlib.sha256(p.read_bytes()).hexdigest() in "\n".join(text)
    assert f"{fitted.params.K:.6g}" in summary


def test_cli_report_with_evaluation_of_a_simulated_log(tmp_path, cli_run):
    """A closed-loop bench log (Conv2 at K_n = 5 K) evaluated with the Table 1 plant."""
    from sysid.model import PAPER_TABLE1

    log = tmp_path / "conv2_5K.csv"
    code, _, err = cli_run(["simulate", "disturbance", "--controller", "conv2", "--kn-ratio", "5",
                            "--duration", "0.5", "--out", log, "-q"])
    assert code == 0, err
    params = tmp_path / "plant.params.toml"
    write_params(params, ParamFile(R=1.0, parameters={k: getattr(PAPER_TABLE1, k) for k in ("J_M", "J_L", "D_M", "D_L", "K")}))
    out = tmp_path / "eval.pdf"
    code, _, err = cli_run(["report", "--params", params, "--evaluation", log, "--out", out, "-q"])
    assert code == 0, err
    reader, text = pdf_text(out)
    joined = "\n".join(text)
    for k in ("0.2", "1", "5"):
        assert f"Joint-torque control with K_n = {k} K (paper Figs. 10-12)" in joined
    assert "paper Fig. 14" in joined
    assert "conv2_5K.csv: joint torque" in joined  # the digital-twin page
    tables = next(t for t in text if t.startswith("Evaluation tables"))
    row = next(line for line in tables.splitlines() if line.startswith("conv2_5K.csv"))
    assert row.split()[-1] == "yes"  # our own simulator's log replays exactly
    assert hashlib.sha256(log.read_bytes()).hexdigest() in joined
    code, _, err = cli_run(["report", "--evaluation", log, "--out", tmp_path / "x.pdf"])
    assert code == 2 and "--params" in err and not (tmp_path / "x.pdf").exists()


def test_every_figure_of_a_full_report_is_labelled(fitted, swept, paper_eval, small_log):
    """All pages with axes: x and y labels with units, a legend, fonts >= 8 pt (Figure objects, no drawing)."""
    from matplotlib.text import Text

    from experiments.plots import evaluation_pages

    variants, responses = paper_eval
    pages = report_pages(logs=[small_log], fit=fitted, stiffness=swept,
                         pages=evaluation_pages(variants, responses, figsize=SMALL), figsize=SMALL)
    n_axes = 0
    for page in pages:
        fig = page.build()
        assert fig.get_suptitle().strip() or page.title.startswith(("Summary", "Provenance", "Evaluation tables"))
        for ax in fig.get_axes():
            n_axes += 1
            for label in (ax.get_xlabel(), ax.get_ylabel()):
                assert "[" in label and "]" in label, f"{page.title}: axis label {label!r} without unit"
            assert ax.get_legend() is not None, f"{page.title}: axes without legend"
        sizes = [t.get_fontsize() for t in fig.findobj(Text) if t.get_text().strip()]
        assert min(sizes) >= 8.0, page.title
    assert n_axes >= 2 + 6 + 4 + 2 + 3 * 5 + 1


def test_report_hook_of_the_analysis_commands(tmp_path, fitted, small_log):
    """cli._report_hook: the --report FILE.pdf path of frf/fit/stiffness/evaluate."""
    import sysid_cli as cli
    from sysid.errors import InputError

    out = tmp_path / "hook.pdf"
    cli._report_hook(None, [small_log.path], fit=fitted)  # no --report: nothing written
    assert not out.exists()
    cli._report_hook(out, [small_log.path], quiet=True, logs=[small_log], fit=fitted)
    reader, text = pdf_text(out)
    summary = "\n".join(text[:2])
    assert summary.count(small_log.sha256) == 1 and f"{fitted.params.K:.6g}" in summary
    with pytest.raises(InputError, match="overwrite"):
        cli._report_hook(small_log.path, [small_log.path], fit=fitted)


def test_log_sidecar_is_listed_with_its_hash(tmp_path):
    frame = pd.DataFrame({"t": np.arange(50) * 1e-3, "tau_m": np.zeros(50)})
    frame.to_csv(tmp_path / "run.csv", index=False)
    (tmp_path / "run.toml").write_text("[experiment]\nR = 2.0\n")
    out = tmp_path / "r.pdf"
    write_report(out, logs=[read_log(tmp_path / "run.csv")], figsize=SMALL)
    _, text = pdf_text(out)
    digest = hashlib.sha256((tmp_path / "run.toml").read_bytes()).hexdigest()
    assert f"sidecar run.toml  sha256 {digest}" in text[0]


def test_fit_model_terms_are_in_the_summary(tmp_path, fitted):
    """Lag, ground stiffness, friction and cogging of a fit's [fit] table are printed with their
    stddevs (a warning about the lag must not point to a lag the report never states)."""
    pf = fitted.to_paramfile({"tool": "twomass-sysid"})
    fit = {**pf.tables["fit"], "actuator_lag": 1.09e-4, "actuator_lag_stddev": 2.9e-6,
           "motor_ground_stiffness": 4.87e-3, "motor_ground_stiffness_stddev": 6.5e-4,
           "friction": {"model": "coulomb-motor", "coulomb_m": 2.096e-3, "coulomb_m_stddev": 3.7e-5, "sigma_omega_m": 0.714,
                        "d_equivalent": 2.34e-3, "d_equivalent_stddev": 4e-5, "compensated": True},
           "torques": {"cogging8_sin": {"value": 2.01e-3, "stddev": 7e-5}},
           "cogging_scan": {"tried": list(range(1, 25)), "found": [8], "motor_range": 12.5}}
    pf = ParamFile(R=pf.R, parameters=pf.parameters, stddev=pf.stddev, provenance=pf.provenance,
                   tables={**pf.tables, "fit": fit})
    out = tmp_path / "terms.pdf"
    write_report(out, params=pf, figsize=SMALL)
    joined = " ".join(pdf_text(out)[1]).replace("\n", " ")
    assert "actuator (current-loop) lag 0.000109 +- 2.9e-06 s" in joined
    assert "motor stiffness to ground 0.00487 +- 0.00065 N m/rad" in joined
    assert "motor Coulomb friction 0.002096 +- 3.7e-05 N m" in joined and "modelled in the fit" in joined
    assert "cogging order 8, sin term 0.00201 +- 7e-05 N m" in joined
    assert "cogging scan: orders 1-24 per motor revolution tried (motor range 12.5 rad), found: 8" in joined
