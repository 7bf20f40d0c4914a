"""Two-mass model: closed-form transfer functions against an independent state-space evaluation."""

import math

import numpy as np
import pytest

from sysid.errors import InputError
from sysid.model import (
    PAPER_TABLE1,
    STATE_RATES,
    TwoMassParams,
    antiresonance_hz,
    frf,
    g_thl_dl,
    g_thl_tm,
    g_thm_dl,
    g_thm_tm,
    g_ts_dl,
    g_ts_tm,
    resonance_hz,
    ss_frf,
    state_space,
)

COBOT = TwoMassParams(J_M=1.2e-4, J_L=2.1, D_M=5.0e-4, D_L=3.0, K=2.4e4, R=101.0)


def _ss_reference(p, s):
    """State space written out independently of sysid.model.state_space (from eqs. 1-3)."""
    JM, JL, DM, DL, K, R = p.J_M, p.J_L, p.D_M, p.D_L, p.K, p.R
    out = np.empty((len(s), 3, 2), dtype=complex)
    for i, si in enumerate(s):
        # unknowns thM, thL; rows: motor eq, load eq
        M = np.array([[JM * si**2 + DM * si + K / R**2, -K / R], [-K / R, JL * si**2 + DL * si + K]])
        for j, rhs in enumerate((np.array([1.0, 0.0]), np.array([0.0, -1.0]))):
            thM, thL = np.linalg.solve(M, rhs)
            out[i, :, j] = (thM, thL, K * (thM / R - thL))
    return out


@pytest.mark.parametrize("p", [PAPER_TABLE1, COBOT], ids=["R=1", "R=101"])
def test_closed_form_matches_state_space(p):
    f = np.logspace(-1, 3.5, 200)
    s = 2j * np.pi * f
    A, B, C, D = state_space(p)
    H = ss_frf(A, B, C, D, s, rates=STATE_RATES)
    H2 = _ss_reference(p, s)
    closed = {
        (0, 0): g_thm_tm, (1, 0): g_thl_tm, (2, 0): g_ts_tm,
        (0, 1): g_thm_dl, (1, 1): g_thl_dl, (2, 1): g_ts_dl,
    }
    for (i, j), g in closed.items():
        ref = H[:, i, j]
        assert np.max(np.abs(g(p, s) / ref - 1)) < 1e-10, (i, j)
        assert np.max(np.abs(H2[:, i, j] / ref - 1)) < 1e-10, (i, j)


def test_r100_cobot():
    p = TwoMassParams(J_M=1e-4, J_L=1.0, D_M=1e-3, D_L=0.5, K=1e4, R=100.0)
    s = 2j * np.pi * np.logspace(-1, 3, 100)
    A, B, C, D = state_space(p)
    H = ss_frf(A, B, C, D, s, rates=STATE_RATES)
    assert np.max(np.abs(g_thm_tm(p, s) / H[:, 0, 0] - 1)) < 1e-10
    assert np.max(np.abs(g_ts_dl(p, s) / H[:, 2, 1] - 1)) < 1e-10


def test_paper_resonances():
    assert resonance_hz(PAPER_TABLE1) == pytest.approx(40.0, abs=0.05)
    assert antiresonance_hz(PAPER_TABLE1) == pytest.approx(20.4, abs=0.05)


def test_antiresonance_is_zero_of_motor_frf_and_resonance_peak():
    p = PAPER_TABLE1.replace(D_M=0.0, D_L=0.0)
    fa = antiresonance_hz(p)
    assert abs(g_thm_tm(p, np.array([2j * np.pi * fa]))[0]) < 1e-9
    fr = resonance_hz(p)
    # D(s)/s vanishes at the undamped resonance
    s = 2j * np.pi * fr
    assert abs(p.J_M * p.J_L * s**4 + (p.K * p.J_M + p.K * p.J_L) * s**2) < 1e-6 * abs(p.K * p.J_M * s**2)


def test_static_gains():
    # eq. (12) at DC: T_S/T_M -> R (load side, D_M = 0 gives all torque through the gear)
    p = PAPER_TABLE1.replace(D_M=0.0, R=50.0)
    s = np.array([2j * np.pi * 1e-13])  # far below the mechanical time constant (J_M R^2 + J_L) / D_L
    assert abs(g_ts_tm(p, s)[0] - 50.0) < 1e-6


def test_delay_multiplies_all_columns():
    p = PAPER_TABLE1.replace(delay=1.5e-4)
    f = np.array([10.0, 100.0])
    G0 = frf(p, f, delay=False)
    G1 = frf(p, f)
    np.testing.assert_allclose(G1 / G0, np.exp(-2j * np.pi * f * 1.5e-4)[:, None] * np.ones((1, 3)))


@pytest.mark.parametrize(
    "change",
    [{"J_M": 0.0}, {"K": -1.0}, {"D_L": -0.1}, {"J_L": float("nan")}, {"R": 0.0}, {"delay": float("inf")}, {"D_M": "x"}],
)
def test_invalid_parameters_are_input_errors(change):
    with pytest.raises(InputError, match=list(change)[0]):
        PAPER_TABLE1.replace(**change)


def test_from_mapping_missing():
    with pytest.raises(InputError, match="K"):
        TwoMassParams.from_mapping({"J_M": 1, "J_L": 1, "D_M": 0, "D_L": 0})
    p = TwoMassParams.from_mapping(PAPER_TABLE1.as_dict())
    assert p == PAPER_TABLE1
    assert math.isclose(p.K, 93.6137)
