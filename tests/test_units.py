import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from sysid.errors import InputError
from sysid.units import SIGNAL_KIND, UNITS, from_si, to_si, unit_factor

#: Units with a scale (ISO 8601 stamps, ``datetime``, have none: the log reader parses them).
_CASES = [(sig, unit) for sig, kind in SIGNAL_KIND.items() for unit, f in UNITS[kind].items() if f is not None]


@given(
    case=st.sampled_from(_CASES + [("theta_m", "counts:16777216"), ("theta_l", "counts:4096"), ("omega_m", "counts:1000/s")]),
    value=st.floats(min_value=-1e9, max_value=1e9, allow_nan=False),
)
def test_round_trip(case, value):
    signal, unit = case
    back = from_si(signal, unit, to_si(signal, unit, value))
    assert back == pytest.approx(value, rel=1e-12, abs=1e-300)


@given(n=st.integers(min_value=1, max_value=2**30), counts=st.integers(min_value=-(2**40), max_value=2**40))
def test_counts_are_fractions_of_a_revolution(n, counts):
    assert to_si("theta_l", f"counts:{n}", counts) == pytest.approx(2 * math.pi * counts / n, rel=1e-12, abs=1e-300)


def test_datetime_has_no_scale():
    assert unit_factor("t", "datetime") is None
    with pytest.raises(InputError, match="unit 'datetime' has no scale"):
        to_si("t", "datetime", 1.0)


def test_known_factors():
    assert unit_factor("t", "ms") == 1e-3
    assert unit_factor("theta_m", "deg") == pytest.approx(math.pi / 180)
    assert unit_factor("tau_s", "mNm") == 1e-3
    assert unit_factor("omega_l", "rpm") == pytest.approx(2 * math.pi / 60)
    np.testing.assert_allclose(to_si("theta_m", "rev", np.array([0.5, 1.0])), [math.pi, 2 * math.pi])


@pytest.mark.parametrize(
    "signal,unit,msg",
    [("t", "min", "unknown time unit"), ("theta_m", "grad", "unknown angle unit"), ("tau_m", "Nmm", "unknown torque unit"),
     ("theta_l", "counts:0", "positive number"), ("theta_m", "counts", "needs the counts per revolution"), ("theta_l", "counts:abc", "positive number"), ("speed", "s", "unknown signal")],
)
def test_unknown_units(signal, unit, msg):
    with pytest.raises(InputError, match=msg):
        unit_factor(signal, unit)
