"""A measured input (``[experiment] tau_m = "measured"``): the continuous model, a delay of either sign."""

import math
from dataclasses import replace

import numpy as np

from sysid.frf_fit import fit_two_mass, synthetic_frf
from sysid.model import PAPER_TABLE1

F = np.geomspace(2.0, 400.0, 120)
OUT2 = ("theta_m", "theta_l")


def test_negative_delay_of_a_measured_input_is_estimated():
    truth = replace(PAPER_TABLE1, delay=-1.2e-4)  # the current sensor lags the torque by 120 us
    data, _ = synthetic_frf(truth, F, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(5))
    measured = replace(data, meta={**data.meta, "tau_m": "measured", "fs": 5000.0})
    r = fit_two_mass(measured, 1.0)
    assert r.fs is None and r.measured_input and r.fit_table()["input"] == "measured"
    assert abs(r.params.delay - truth.delay) < 4 * r.stddev["delay"], (r.params.delay, r.stddev["delay"])
    for n in ("J_M", "J_L", "K"):
        assert abs(getattr(r.params, n) - getattr(truth, n)) < 4 * r.stddev[n], n
    # the same data taken for a held command: the delay is pinned at 0 and the warning says how to declare it
    held = replace(data, meta={**data.meta, "fs": 5000.0})
    h = fit_two_mass(held, 1.0)
    assert h.fs == 5000.0 and "delay" in h.fixed
    assert any('tau_m = "measured"' in w for w in h.warnings)
    assert h.normalized_cost > r.normalized_cost


def test_parameter_file_keeps_a_negative_delay(tmp_path):
    from sysid.params import read_params, write_params

    truth = replace(PAPER_TABLE1, delay=-1.0e-4)
    data, _ = synthetic_frf(truth, F, OUT2, snr_db=40, periods=10, rng=np.random.default_rng(6))
    r = fit_two_mass(replace(data, meta={**data.meta, "tau_m": "measured"}), 1.0)
    write_params(tmp_path / "p.toml", r.to_paramfile())
    back = read_params(tmp_path / "p.toml")
    assert math.isclose(back.parameters["delay"], r.params.delay) and back.parameters["delay"] < 0
