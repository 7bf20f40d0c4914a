"""Band selection of FRFs and fits: ``--band FMIN:FMAX`` and ``--exclude FMIN:FMAX``."""

import json

import numpy as np
import pytest

from sysid.errors import InputError
from sysid.frf_data import line_mask, parse_band, select_lines
from sysid.frf_fit import fit_two_mass, synthetic_frf
from sysid.log_fit import fit_logs
from sysid.log_frf import frf_from_logs
from sysid.logs import read_log
from sysid.model import PAPER_TABLE1

F = np.geomspace(2.0, 300.0, 80)
OUT2 = ("theta_m", "theta_l")


def test_parse_band_and_mask():
    assert parse_band("13:150") == (13.0, 150.0)
    assert parse_band(":150") == (0.0, 150.0)
    assert parse_band("20:")[1] == np.inf
    for bad in ("150:13", "13", "a:b", "-1:5", "5:5"):
        with pytest.raises(InputError, match="FMIN:FMAX"):
            parse_band(bad)
    f = np.array([1.0, 10.0, 20.0, 30.0, 40.0])
    assert line_mask(f, (10, 30)).tolist() == [False, True, True, True, False]
    assert line_mask(f, None, [(15, 25), (39, 41)]).tolist() == [True, True, False, True, False]


def test_select_lines_cuts_every_per_line_array():
    data, _ = synthetic_frf(PAPER_TABLE1, F, OUT2, snr_db=40, periods=8, rng=np.random.default_rng(1))
    sel = select_lines(data, (10.0, 200.0), [(50.0, 70.0)])
    keep = (F >= 10) & (F <= 200) & ~((F >= 50) & (F <= 70))
    assert np.array_equal(sel.f, F[keep]) and np.array_equal(sel.G, data.G[keep]) and np.array_equal(sel.cov, data.cov[keep])
    assert sel.meta["selection"]["lines_left_out"] == int((~keep).sum())
    assert select_lines(data) is data
    with pytest.raises(InputError, match="none of the 80 lines"):
        select_lines(data, (400.0, 500.0))
    # a fit of the selection is the fit of those lines
    r = fit_two_mass(sel, 1.0)
    assert len(r.frf.f) == keep.sum() and r.fit_table()["band_hz"] == [float(F[keep][0]), float(F[keep][-1])]


@pytest.fixture(scope="module")
def paper_log(tmp_path_factory):
    from sysid.excitation import design_multisine
    from sysid.fileio import write_csv, write_toml
    from sysid.simulator import multisine_run, paper_bench

    folder = tmp_path_factory.mktemp("band")
    ms = design_multisine(10000.0, 10000, 1.0, 300.0, spacing="log", n_lines=120, rms=0.5, seed=3)
    sl = multisine_run(paper_bench(seed=3), ms, periods=6, transient_periods=1, realizations=1)
    write_csv(folder / "paper.csv", sl.frame)
    write_toml(folder / "paper.toml", sl.meta)
    return folder / "paper.csv"


def test_frf_of_logs_with_a_band_is_the_full_frf_cut(paper_log):
    log = read_log(paper_log)
    full = frf_from_logs([log])
    cut = frf_from_logs([log], band=(5.0, 150.0), exclude=[(40.0, 60.0)])
    keep = line_mask(full.f, (5.0, 150.0), [(40.0, 60.0)])
    assert np.allclose(cut.G, full.G[keep]) and np.allclose(cut.cov, full.cov[keep])
    # the lines the torque terms are taken at follow the selection
    assert cut.meta["lines"] == [k for k, ok in zip(full.meta["lines"], keep) if ok]
    # two logs combined: the same selection
    two = frf_from_logs([log, log], band=(5.0, 150.0))
    assert np.allclose(two.f, full.f[line_mask(full.f, (5.0, 150.0))])
    # the fit of logs on a band (friction modelled on the same lines) fits those lines only
    r = fit_logs([log], 1.0, band=(5.0, 150.0), scan_cogging=False)
    assert np.allclose(r.frf.f, full.f[line_mask(full.f, (5.0, 150.0))])
    assert r.friction is not None


def test_cli_band_and_exclude(paper_log, cli_run, tmp_path):
    frf_out = tmp_path / "a.frf.csv"
    code, out, err = cli_run(["frf", paper_log, "--band", "5:150", "--exclude", "40:60", "--exclude", "90:100",
                              "--out", frf_out, "--json", "--quiet"])
    assert code == 0, err
    doc = json.loads(out)
    assert doc["f_min_hz"] >= 5 and doc["f_max_hz"] <= 150
    assert doc["selection"]["exclude_hz"] == [[40.0, 60.0], [90.0, 100.0]]
    code, out, err = cli_run(["fit", frf_out, "--band", "10:120", "--out", tmp_path / "p.toml", "--json", "--quiet"])
    assert code == 0, err
    fit = json.loads(out)["fit"]
    assert fit["band_hz"][0] >= 10 and fit["band_hz"][1] <= 120
    code, out, err = cli_run(["fit", paper_log, "--band", "150:5", "--out", tmp_path / "q.toml"])
    assert code == 2 and "--band '150:5'" in err and not (tmp_path / "q.toml").exists()
    assert "Traceback" not in err
