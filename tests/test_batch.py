"""`sysid batch`: one row per log equal to a single `sysid fit`, bad logs as error rows, resume,
Dask, and the fleet analysis and report on a simulated fleet with drift and planted outliers."""

from __future__ import annotations

import json
import shutil
import tomllib

import numpy as np
import pandas as pd
import pytest

from sysid.batch import COLUMNS, equal_tables, find_logs, read_results, results_frame, row_from_params
from sysid.errors import InputError
from sysid.fleet import analyse_fleet, esd_outliers


def _truncate(src, dst, keep: float = 0.6) -> None:
    """A log cut off mid-row, as a logger that lost power leaves it; its sidecar copied along."""
    text = src.read_bytes()
    dst.write_bytes(text[: int(keep * len(text)) + 7])
    shutil.copy(src.with_suffix(".toml"), dst.with_suffix(".toml"))


def _same(x, y) -> bool:
    return x == y or (isinstance(x, float) and isinstance(y, float) and np.isnan(x) and np.isnan(y))


@pytest.fixture(scope="module")
def fleet(tmp_path_factory):
    """A simulated fleet (8 robots x 2 joint types x 2 dates a year apart, two planted outliers) and a
    truncated copy of one of its logs, R01/j9_cut.csv (robot R01, joint 1 in its sidecar)."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("fleet") / "fleet"
    code, _out, err = run_cli(["simulate", "fleet", "--out", root, "--robots", "8", "--joints", "2", "--dates", "2",
                               "--every-months", "12", "--periods", "4", "--format", "csv", "--quiet"])
    assert code == 0, err
    _truncate(root / "R01" / "j1_2024-01-15.csv", root / "R01" / "j9_cut.csv")
    return root


@pytest.fixture(scope="module")
def fleet_batch(fleet, tmp_path_factory):
    """``sysid batch`` of the fleet on the process pool with the fleet report: (exit code, stderr, output folder)."""
    from conftest import run_cli

    out = tmp_path_factory.mktemp("batch") / "out"
    code, _stdout, err = run_cli(["batch", fleet, "--out", out, "--jobs", "2", "--report", out / "fleet.pdf"])
    return code, err, out


def test_batch_rows_equal_single_fits_and_a_truncated_log_is_one_error_row(fleet, fleet_batch, tmp_path, cli_run):
    code, err, out = fleet_batch
    assert code == 1, err  # the batch ran to its end; a log failed
    assert list(pd.read_parquet(out / "results.parquet").columns) == list(COLUMNS)
    table = read_results(out)
    assert len(table) == 33
    bad = table[table["status"] == "error"]
    assert list(bad["file"]) == [str(fleet / "R01" / "j9_cut.csv")]
    message = bad["error"].iloc[0]
    assert "j9_cut.csv" in message and "\n" not in message and message in err
    assert bad[["robot", "joint", "date"]].iloc[0].tolist() == ["R01", "1", "2024-01-15"]  # from its sidecar
    assert bad["sha256"].iloc[0] and bad["params"].iloc[0] is None
    ok = table[table["status"] == "ok"]
    assert len(ok) == 32 and not (out / "params" / "R01__j9_cut.params.toml").exists()
    only_csv = tmp_path / "csv"  # the CSV holds the same table, numbers to the last bit
    only_csv.mkdir()
    shutil.copy(out / "results.csv", only_csv)
    assert equal_tables(read_results(only_csv), read_results(out))
    # a joint at the first date, and the planted soft joint at the second, fitted alone by `sysid fit`
    for name in ("R01__j1_2024-01-15", "R02__j1_2025-01-15"):
        r = ok[ok["params"] == f"params/{name}.params.toml"].iloc[0]
        single = tmp_path / f"{name}.params.toml"
        c, _o, e = cli_run(["fit", r["file"], "--out", single, "--quiet"])
        assert c == 0, e
        doc = tomllib.loads(single.read_text())
        keys = list(row_from_params(doc))
        expected = results_frame([row_from_params(doc)]).loc[0, keys].to_dict()
        for k, v in expected.items():  # equal to the last bit (NaN where neither fit has the parameter)
            assert _same(v, r[k]), (name, k, v, r[k])
        # the parameter file is the one `sysid fit --out` writes (the provenance's date and command aside)
        batch_doc = tomllib.loads((out / r["params"]).read_text())
        for key in ("model", "parameters", "stddev", "fit", "correlation"):
            assert batch_doc[key] == doc[key], key
        assert batch_doc["provenance"]["inputs"] == doc["provenance"]["inputs"]
        assert r["sha256"] == doc["provenance"]["inputs"][0]["sha256"]
        assert r["robot"] == name[:3] and r["joint"] == "1" and r["date"] == name[-10:]
        assert r["normalized_cost"] > 0 and r["K"] > 0 and r["coulomb_m"] > 0


def test_resume_skips_logs_with_an_ok_row_and_refits_the_failed_one(fleet, fleet_batch, tmp_path, cli_run):
    _code, _err, first = fleet_batch
    logs = tmp_path / "logs"
    shutil.copytree(fleet, logs)
    out = tmp_path / "out"
    shutil.copytree(first, out)
    before = pd.read_parquet(out / "results.parquet")
    before["file"] = [f.replace(str(fleet), str(logs)) for f in before["file"]]
    before.to_parquet(out / "results.parquet", index=False)
    # the truncated log is replaced by the full one with other line endings (new bytes, the same data)
    text = (logs / "R01" / "j1_2024-01-15.csv").read_bytes()
    (logs / "R01" / "j9_cut.csv").write_bytes(text.replace(b"\n", b"\r\n"))
    code, _o, err = cli_run(["batch", logs, "--out", out, "--jobs", "1", "--resume"])
    assert code == 0, err
    assert "32 of 33 logs already have an ok row, 1 to fit" in err
    after = read_results(out)
    assert len(after) == 33 and (after["status"] == "ok").all()
    ok_before = read_results(first).pipe(lambda f: f[f["status"] == "ok"])
    kept = after.set_index("sha256").loc[ok_before["sha256"]]
    assert np.array_equal(kept["K"].to_numpy(), ok_before["K"].to_numpy())
    fixed = after.set_index("file").loc[str(logs / "R01" / "j9_cut.csv")]
    same = after.set_index("file").loc[str(logs / "R01" / "j1_2024-01-15.csv")]
    assert fixed["K"] == same["K"] and fixed["sha256"] != same["sha256"]  # the same data, the same fit
    # the folder moved: a resume recognises the logs by content and has nothing to fit
    snapshot = read_results(out)
    moved = tmp_path / "moved"
    logs.rename(moved)
    code, stdout, err = cli_run(["batch", moved, "--out", out, "--resume", "--json"])
    assert code == 0, err
    assert "33 of 33 logs already have an ok row, 0 to fit" in err
    doc = json.loads(stdout)
    assert (doc["logs"], doc["fitted"], doc["reused"], doc["failed"], doc["rows"]) == (33, 0, 33, 0, 33)
    now = read_results(out)
    assert list(now["file"]) == [f.replace(str(logs), str(moved)) for f in snapshot["file"]]
    assert equal_tables(now.drop(columns="file"), snapshot.drop(columns="file"))


def test_dask_local_and_a_running_scheduler_give_the_pool_s_rows(fleet, fleet_batch, tmp_path, cli_run):
    distributed = pytest.importorskip("distributed")
    _code, _err, pool_out = fleet_batch
    few = tmp_path / "few"
    few.mkdir()
    for stem in ("j1_2024-01-15", "j2_2025-01-15", "j9_cut"):
        for suffix in (".csv", ".toml"):
            shutil.copy(fleet / "R01" / f"{stem}{suffix}", few)
    pool = read_results(pool_out).set_index("sha256")
    same_rows = [c for c in COLUMNS if c not in ("file", "sha256", "params")]

    def check(folder) -> None:
        table = read_results(folder)
        assert len(table) == 3
        for r in table.to_dict("records"):
            ref = pool.loc[r["sha256"]]
            for c in same_rows:
                assert _same(r[c], ref[c]) or (c == "error" and r[c] == ref[c].replace(str(fleet / "R01"), str(few))), c
            if r["params"]:
                assert (folder / r["params"]).read_text().split("[provenance]")[0] == \
                    (pool_out / ref["params"]).read_text().split("[provenance]")[0]

    code, _o, err = cli_run(["batch", few, "--out", tmp_path / "local", "--jobs", "2", "--dask", "local", "--quiet"])
    assert code == 1, err
    check(tmp_path / "local")
    with distributed.LocalCluster(n_workers=1, threads_per_worker=1, processes=False, protocol="tcp", host="127.0.0.1",
                                  dashboard_address=None) as cluster:
        assert cluster.scheduler_address.startswith("tcp://127.0.0.1:")
        code, _o, err = cli_run(["batch", few, "--out", tmp_path / "remote", "--dask", cluster.scheduler_address,
                                 "--quiet"])
    assert code == 1, err
    check(tmp_path / "remote")


def test_batch_bad_invocations_are_one_line_and_exit_2(fleet, tmp_path, cli_run):
    small_fleet = fleet / "R01"
    for args, needle in (
        (["batch", tmp_path / "nothing", "--out", tmp_path / "o"], "file or folder not found"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--jobs", "0"], "--jobs 0"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--fix", "K"], "K"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--torque-constant", "0.1Nm/A"], "--torque-constant"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--joint", "x"], "--joint"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--fs", "-5"], "--fs"),
        (["batch", small_fleet, "--out", small_fleet / "j1_2024-01-15.csv"], "not a folder"),
        (["batch", small_fleet, "--out", tmp_path / "o", "--report", tmp_path / "r.txt"], ".pdf"),
    ):
        code, out, err = cli_run(args)
        assert code == 2, (args, err)
        assert needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
        assert not (tmp_path / "o").exists()


def test_find_logs_names_sub_folders_and_refuses_clashing_names(tmp_path):
    for rel in ("R01/j1.csv", "R02/j1.csv.gz", "R02/j1.frf.csv", "R02/.hidden.csv", "R02/j1.toml", "out/results.csv"):
        p = tmp_path / "fleet" / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text("t\n")
    tasks = find_logs([tmp_path / "fleet"], exclude=tmp_path / "fleet" / "out")
    assert [(t.path.relative_to(tmp_path / "fleet").as_posix(), t.name) for t in tasks] == [
        ("R01/j1.csv", "R01__j1"), ("R02/j1.csv.gz", "R02__j1")]
    # the same log given twice is fitted once; two logs of one name given as files clash
    assert len(find_logs([tmp_path / "fleet" / "R01", tmp_path / "fleet" / "R01" / "j1.csv"])) == 1
    with pytest.raises(InputError, match="params/j1.params.toml"):
        find_logs([tmp_path / "fleet" / "R01" / "j1.csv", tmp_path / "fleet" / "R02" / "j1.csv.gz"])
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match="no logs"):
        find_logs([tmp_path / "empty"])


def test_generalized_esd_finds_rosner_s_three_outliers():
    # Rosner (1983) / NIST e-Handbook of Statistical Methods, 1.3.5.17.3: 54 values, alpha 0.05,
    # up to 10 outliers: the test finds 3 (6.01, 5.42, 5.34)
    x = np.array([-0.25, 0.68, 0.94, 1.15, 1.20, 1.26, 1.26, 1.34, 1.38, 1.43, 1.49, 1.49, 1.55, 1.56, 1.58, 1.65, 1.69,
                  1.70, 1.76, 1.77, 1.81, 1.91, 1.94, 1.96, 1.99, 2.06, 2.09, 2.10, 2.14, 2.15, 2.23, 2.24, 2.26, 2.35,
                  2.37, 2.40, 2.47, 2.54, 2.62, 2.64, 2.90, 2.92, 2.92, 2.93, 3.21, 3.26, 3.30, 3.59, 3.68, 4.30, 4.64,
                  5.34, 5.42, 6.01])
    found, critical = esd_outliers(x, alpha=0.05, max_outliers=10)
    assert sorted(x[found]) == [5.34, 5.42, 6.01]
    assert critical == pytest.approx(3.136, abs=2e-3)  # lambda_4 of the handbook's table
    # fleets of 8 normal joints: false alarms at the rate asked for (Rosner's approximation: 0.010 measured
    # over 4000 fleets), where a median/MAD rule of 3.5 spreads raises one in 7 fleets
    rng = np.random.default_rng(3)
    alarms = sum(bool(esd_outliers(rng.standard_normal(8), alpha=0.01)[0]) for _ in range(1000))
    assert alarms / 1000 < 0.01 + 3 * np.sqrt(0.01 * 0.99 / 1000)


def test_fleet_report_shows_the_drift_and_flags_the_planted_outliers(fleet, fleet_batch):
    import pypdf

    _code, _err, out = fleet_batch
    table = read_results(out)
    a = analyse_fleet(table)
    assert len(a.rows) == 32 and len(a.errors) == 1
    truth = tomllib.loads((fleet / "R01" / "j1_2024-01-15.toml").read_text())["truth"]["fleet"]
    for joint in ("1", "2"):
        for p, rate in (("K", truth["k_drift_per_year"]), ("coulomb_m", truth["friction_drift_per_year"]),
                        ("D_L", truth["damping_drift_per_year"])):
            d = a.drift(joint, p)
            # the relative drift of the truth is exact per joint: the estimate within 4 of its own sd,
            # and that sd small enough to tell the drift from none
            assert abs(d.relative - rate) < 4 * d.relative_sd, (joint, p, d)
            assert d.relative_sd < abs(rate) / 5, (joint, p, d)
            assert (d.joints, d.logs) == (8, 16)
    planted = set()
    for side in fleet.rglob("j[12]_*.toml"):
        doc = tomllib.loads(side.read_text())
        for item in filter(None, doc["truth"]["fleet"]["outlier"].split(", ")):
            planted.add((doc["experiment"]["robot"], str(doc["experiment"]["joint"]), item.split(" x ")[0]))
    assert planted == {("R02", "1", "K"), ("R08", "2", "coulomb_m")}
    assert {(c.robot, c.joint, c.parameter) for c in a.outliers} == planted
    text = "\n".join(page.extract_text() for page in pypdf.PdfReader(str(out / "fleet.pdf")).pages)
    assert "Outliers (2)" in text and "R02" in text and "R08" in text
    assert "Drift over the dates" in text and "-1.0" in text
    assert "Fleet: joint 1 (8 joints, 16 logs)" in text and "Fleet: joint 2 (8 joints, 16 logs)" in text
    assert "Logs that failed (1)" in text and "j9_cut.csv" in text
