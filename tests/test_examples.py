"""The scripts of examples/ run from any folder (here a fresh temporary one) on the packaged sample logs."""

import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

#: script -> (files it writes, text its output must hold)
EXPECTED = {
    "fit_sample_log.py": (("fit_bode.png", "sample.params.toml"), "normalized cost"),
    "fit_from_frf.py": (("sample.frf.csv",), "2-200 Hz"),
    "stiffness_curve.py": (("stiffness.png",), "lost motion"),
    "evaluate_controllers.py": (("kn5.png",), "replay matches"),
    "simulate_and_fit.py": (("bench.csv.gz", "bench.toml"), "true 80"),
}


def test_every_example_is_tested():
    assert sorted(p.name for p in EXAMPLES.glob("*.py")) == sorted(EXPECTED)


@pytest.mark.parametrize("script", sorted(EXPECTED))
def test_example_runs_in_an_empty_folder(script, tmp_path):
    env_free = {"MPLBACKEND": "Agg", "PATH": "", "HOME": str(tmp_path)}
    r = subprocess.run([sys.executable, str(EXAMPLES / script)], cwd=tmp_path, capture_output=True, text=True,
                       timeout=600, env=env_free)
    assert r.returncode == 0, r.stderr
    files, text = EXPECTED[script]
    for name in files:
        assert (tmp_path / name).stat().st_size > 0, name
    assert text in r.stdout, r.stdout
