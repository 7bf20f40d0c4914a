"""FRF CSV files: exact round trip, foreign files, bad files."""

from __future__ import annotations

import gzip

import numpy as np
import pandas as pd
import pytest

from sysid.errors import InputError
from sysid.frf_data import FRFData
from sysid.frfio import FRF_SCHEMA, read_frf_csv, write_frf_csv
from sysid.periodic import frf_periodic


def _bla_frf() -> FRFData:
    """A real BLA estimate (3 outputs, 2 realizations) with every optional field filled."""
    rng = np.random.default_rng(0)
    n, P, M = 128, 4, 2
    lines = np.arange(3, 40, 4)
    u, y, starts = [], [], []
    for m in range(M):
        U = np.zeros(n // 2 + 1, complex)
        U[lines] = np.exp(2j * np.pi * rng.random(len(lines))) * n
        u1 = np.fft.irfft(U, n)
        Y = np.stack([U / (1 + 1j * np.arange(n // 2 + 1)), 0.5 * U, -0.1j * U], axis=1)
        y1 = np.fft.irfft(Y, n, axis=0)
        u.append(np.tile(u1, P))
        y.append(np.tile(y1, (P, 1)) + 0.01 * rng.standard_normal((n * P, 3)))
        starts.append(m * n * P)
    fr = frf_periodic(np.concatenate(u), np.concatenate(y), fs=1000.0, samples_per_period=n, lines=lines,
                      start_samples=starts, include_distortion=True, sources=("a.csv", "b.csv"), meta={"R": 1.0})
    assert fr.dist_var is not None and fr.coherence is not None
    return fr


@pytest.mark.parametrize("name", ["frf.csv", "frf.csv.gz"])
def test_round_trip_is_exact(tmp_path, name):
    fr = _bla_frf()
    path = write_frf_csv(tmp_path / name, fr)
    back = read_frf_csv(path)
    for field in ("f", "G", "cov", "cov_noise", "noise_var", "dist_var", "coherence"):
        np.testing.assert_array_equal(getattr(back, field), getattr(fr, field), err_msg=field)
    assert back.outputs == fr.outputs and back.dof == fr.dof and back.method == fr.method
    assert back.sources == fr.sources and back.input == "tau_m"
    assert back.meta["R"] == 1.0
    assert back.meta["periods_used"] == fr.meta["periods_used"]
    assert back.meta["distortion"]["distortion_in_cov"] is True
    if name.endswith(".gz"):
        assert gzip.decompress(path.read_bytes()).startswith(f'# schema = "{FRF_SCHEMA}"'.encode())
    else:
        text = path.read_text()
        assert text.startswith(f'# schema = "{FRF_SCHEMA}"')
        header = [ln for ln in text.splitlines() if not ln.startswith("#")][0].split(",")
        assert header[:8] == ["f_hz", "theta_m_re", "theta_m_im", "theta_m_mag_db", "theta_m_phase_deg",
                              "theta_m_noise_std", "theta_m_dist_std", "theta_m_coherence"]
        assert "cov_theta_m_theta_l_re" in header and "cov_theta_m_theta_l_im" in header


def test_cov_hermitian_only_to_rounding_is_made_exact_and_round_trips(tmp_path):
    """An estimator's J C J^H is Hermitian only to rounding; the FRF keeps the upper triangle, as its
    file does, so a fit in memory and one of the file weight the lines bit for bit alike."""
    fr = _bla_frf()
    C = fr.cov.copy()
    C[:, 1, 0] *= 1 + 1e-15  # the lower triangle off by a rounding error
    off = FRFData(f=fr.f, outputs=fr.outputs, G=fr.G, cov=C)
    np.testing.assert_array_equal(off.cov, np.conj(np.swapaxes(off.cov, 1, 2)))
    np.testing.assert_array_equal(np.triu(off.cov, 1), np.triu(fr.cov, 1))
    back = read_frf_csv(write_frf_csv(tmp_path / "frf.csv", off))
    np.testing.assert_array_equal(back.cov, off.cov)


def test_round_trip_without_optional_fields(tmp_path):
    f = np.array([1.0, 2.0, 4.0])
    G = np.array([[1 + 1j], [0.5 - 2j], [1e-7 + 0j]])
    cov = np.array([[[0.01]], [[0.02]], [[1e-16]]], dtype=complex)
    fr = FRFData(f=f, outputs=("theta_l",), G=G, cov=cov, dof=None, noise_var=np.real(cov[:, :, 0]), method="h1")
    back = read_frf_csv(write_frf_csv(tmp_path / "x.csv", fr))
    np.testing.assert_array_equal(back.G, G)
    np.testing.assert_array_equal(back.cov, cov)
    assert back.dof is None and back.dist_var is None and back.coherence is None


def test_mag_and_phase_columns_are_consistent(tmp_path):
    fr = _bla_frf()
    frame = pd.read_csv(write_frf_csv(tmp_path / "x.csv", fr), comment="#")
    g = 10 ** (frame["theta_l_mag_db"] / 20) * np.exp(1j * np.radians(frame["theta_l_phase_deg"]))
    np.testing.assert_allclose(g, fr.G[:, 1], rtol=1e-12)
    np.testing.assert_allclose(frame["tau_s_noise_std"] ** 2, fr.noise_var[:, 2], rtol=1e-12)


def test_foreign_csv_with_only_f_re_im_std(tmp_path):
    path = tmp_path / "vendor_frf.csv"
    path.write_text(
        "f_hz,theta_m_re,theta_m_im,theta_m_noise_std,theta_l_re,theta_l_im,theta_l_noise_std\n"
        "1.5,0.1,-0.2,0.01,0.05,-0.1,0.02\n"
        "3.0,0.02,-0.05,0.002,0.01,-0.02,0.004\n"
    )
    fr = read_frf_csv(path)
    assert fr.outputs == ("theta_m", "theta_l")
    np.testing.assert_array_equal(fr.f, [1.5, 3.0])
    np.testing.assert_allclose(fr.G[:, 0], [0.1 - 0.2j, 0.02 - 0.05j])
    np.testing.assert_allclose(fr.cov[:, 1, 1].real, [0.02**2, 0.004**2])
    assert np.all(fr.cov[:, 0, 1] == 0)
    assert fr.dof is None and fr.method == "external" and fr.sources == ("vendor_frf.csv",)


def test_foreign_csv_with_magnitude_phase_and_distortion(tmp_path):
    path = tmp_path / "mp.csv"
    path.write_text("f_hz,tau_s_mag_db,tau_s_phase_deg,tau_s_noise_std,tau_s_dist_std\n10,0,90,0.1,0.2\n20,-20,-45,0.1,0\n")
    fr = read_frf_csv(path)
    assert fr.outputs == ("tau_s",)
    np.testing.assert_allclose(fr.G[:, 0], [1j, 0.1 * np.exp(-1j * np.pi / 4)], atol=1e-15)
    np.testing.assert_allclose(fr.cov[:, 0, 0].real, [0.05, 0.01])
    np.testing.assert_allclose(fr.noise_var[:, 0], [0.01, 0.01])


@pytest.mark.parametrize(
    "text, column",
    [
        ("f_hz,theta_m_re,theta_m_im\n1,0.1,0.2\n", "theta_m_noise_std"),
        ("freq,theta_m_re,theta_m_im,theta_m_noise_std\n1,0.1,0.2,0.1\n", "f_hz"),
        ("f_hz,theta_m_re,theta_m_noise_std\n1,0.1,0.1\n", "theta_m_im"),
        ("f_hz,theta_m_re,theta_m_im,theta_m_noise_std\n1,0.1,abc,0.1\n", "theta_m_im"),
        ("f_hz,theta_m_re,theta_m_im,theta_m_noise_std\n1,0.1,0.2,-0.1\n", "theta_m_noise_std"),
        ("f_hz,theta_m_re,theta_m_im,theta_m_noise_std\n2,0.1,0.2,0.1\n1,0.1,0.2,0.1\n", "f_hz"),
        ("f_hz,theta_m_re,theta_m_im,theta_m_noise_std\n0,0.1,0.2,0.1\n", "f_hz"),
        ("f_hz,theta_m_re,theta_m_im,theta_m_noise_std\n1,inf,0.2,0.1\n", "theta_m_re"),
        ("f_hz,x,y\n1,2,3\n", "theta_m_re"),
    ],
)
def test_bad_csv_names_file_and_column(tmp_path, text, column):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    before = path.read_bytes()
    with pytest.raises(InputError) as err:
        read_frf_csv(path)
    msg = str(err.value)
    assert "bad.csv" in msg and column in msg and "\n" not in msg
    assert path.read_bytes() == before


def test_bad_header_and_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_frf_csv(tmp_path / "none.csv")
    path = tmp_path / "h.csv"
    path.write_text('# schema = "other/1"\nf_hz,theta_m_re,theta_m_im,theta_m_noise_std\n1,0.1,0.2,0.1\n')
    with pytest.raises(InputError, match="schema"):
        read_frf_csv(path)
    path.write_text("# dof = = 3\nf_hz,theta_m_re,theta_m_im,theta_m_noise_std\n1,0.1,0.2,0.1\n")
    with pytest.raises(InputError, match="TOML"):
        read_frf_csv(path)


# ---------------------------------------------------------------- sysid frf (command line)

import json  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402


def _sysid(*args, cwd):
    """The installed entry point in a fresh process (exit codes, one-line errors)."""
    return subprocess.run([sys.executable, "-m", "sysid_cli", *map(str, args)], cwd=cwd, capture_output=True, text=True)


def _main(monkeypatch, capsys, *args):
    """``cli.main()`` in this process (faster than a subprocess): (exit code, stdout, stderr)."""
    import sysid_cli as cli

    monkeypatch.setattr(sys, "argv", ["sysid", *map(str, args)])
    with pytest.raises(SystemExit) as exc:
        cli.main()
    out = capsys.readouterr()
    return exc.value.code or 0, out.out, out.err


@pytest.fixture(scope="module")
def sim_log(tmp_path_factory):
    from sysid import simulator as sim
    from sysid.excitation import design_multisine
    from sysid.fileio import write_csv, write_toml

    folder = tmp_path_factory.mktemp("frfcli")
    ms = design_multisine(2000.0, 1000, 2, 200, grid="random-odd", rms=0.1, seed=4)
    run = sim.multisine_run(sim.paper_bench(fs=2000.0, seed=1), ms, periods=4, transient_periods=1, realizations=2)
    write_csv(folder / "run.csv", run.frame)
    write_toml(folder / "run.toml", run.meta)
    return folder / "run.csv"


def test_cli_frf_writes_csv_and_json(sim_log, tmp_path):
    out = tmp_path / "run.frf.csv"
    before = sim_log.read_bytes()
    res = _sysid("frf", sim_log, "--out", out, "--json", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    doc = json.loads(res.stdout)
    assert doc["method"] == "bla" and doc["realizations"] == 2 and doc["periods_dropped"] == [1, 1]
    assert doc["outputs"] == ["theta_m", "theta_l", "tau_s"] and doc["out"] == str(out)
    assert "distortion_levels" in doc and doc["R"] == 1.0
    assert "lines" in res.stderr and "wrote" in res.stderr
    fr = read_frf_csv(out)
    assert len(fr.f) == doc["lines"] and fr.dof == doc["dof"] and fr.meta["R"] == 1.0
    assert sim_log.read_bytes() == before
def test_cli_frf_outputs_and_method(sim_log, tmp_path, monkeypatch, capsys):
    code, out, err = _main(monkeypatch, capsys, "frf", sim_log, "--out", tmp_path / "m.csv", "--outputs", "theta_l,tau_s",
                           "--method", "lpm", "-q")
    assert code == 0 and err == "" and out == ""
    lp = read_frf_csv(tmp_path / "m.csv")
    assert lp.outputs == ("theta_l", "tau_s") and lp.method == "lpm"


@pytest.mark.parametrize(
    "args, words",
    [
        (["--outputs", "theta_x"], ["outputs", "theta_x"]),
        (["--method", "magic"], ["method", "magic"]),
        (["--out", "x.txt"], ["--out", ".csv"]),
        (["--map", "theta_m=nope"], ["nope", "not found"]),
    ],
)
def test_cli_frf_bad_input_one_line_exit_2(sim_log, tmp_path, monkeypatch, capsys, args, words):
    monkeypatch.chdir(tmp_path)
    code, _out, err = _main(monkeypatch, capsys, "frf", sim_log, *args)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("sysid: error: ")
    assert all(w in lines[0] for w in words), lines[0]
    assert not list(tmp_path.glob("*.csv"))


def test_cli_frf_refuses_to_overwrite_the_log(sim_log, tmp_path, monkeypatch, capsys):
    before = sim_log.read_bytes()
    code, _out, err = _main(monkeypatch, capsys, "frf", sim_log, "--out", sim_log)
    assert code == 2 and "overwrite" in err
    assert sim_log.read_bytes() == before
    code, _out, err = _main(monkeypatch, capsys, "frf", tmp_path / "missing.csv")
    assert code == 2 and "missing.csv" in err and "not found" in err


def test_a_fit_of_an_frf_file_says_it_models_no_friction(tmp_path, cli_run):
    """An FRF file carries no time signals: the fit of it models no friction and says so (as the
    fit of logs does when it skips the friction estimate); --no-friction asks for that, silently."""
    from pathlib import Path

    log = Path(__file__).resolve().parents[1] / "sample_logs" / "paper_multisine.csv.gz"
    frf = tmp_path / "pm.frf.csv"
    code, _out, err = cli_run(["frf", log, "--out", frf, "--quiet"])
    assert code == 0, err
    code, _out, err = cli_run(["fit", frf, "--out", tmp_path / "p.toml"])
    assert code == 0 and "friction not estimated: an FRF holds no time signals" in err, err
    code, _out, err = cli_run(["fit", frf, "--out", tmp_path / "q.toml", "--no-friction"])
    assert code == 0 and "friction not estimated" not in err, err
