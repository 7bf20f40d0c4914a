"""The even-dof chi-square and F tails against scipy.special (an independent implementation)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import special

from sysid.stats import NORMAL_975, chi2_sf_even, f_median_even, f_sf_even


@pytest.mark.parametrize("dof", [2, 4, 6, 10, 40])
def test_chi2_sf_matches_scipy(dof):
    x = np.array([0.0, 1e-3, 0.5, 2.0, dof, 3.0 * dof, 200.0, 2000.0])
    np.testing.assert_allclose(chi2_sf_even(x, dof), special.chdtrc(dof, x), rtol=1e-10, atol=1e-300)


@pytest.mark.parametrize("dfn, dfd", [(2, 2), (4, 10), (6, 56), (2, 200), (6, 8), (20, 60)])
def test_f_sf_and_median_match_scipy(dfn, dfd):
    f = np.array([0.0, 1e-4, 0.3, 1.0, 2.5, 10.0, 1e3])
    np.testing.assert_allclose(f_sf_even(f, dfn, dfd), special.fdtrc(dfn, dfd, f), rtol=1e-9, atol=1e-300)
    assert f_median_even(dfn, dfd) == pytest.approx(special.fdtri(dfn, dfd, 0.5), rel=1e-12)


def test_normal_quantile_and_bad_dof():
    assert NORMAL_975 == pytest.approx(special.ndtri(0.975), rel=1e-15)
    for bad in (3, 0, -2, 2.5):
        with pytest.raises(ValueError, match="even"):
            chi2_sf_even(1.0, bad)
