"""The χ² quantiles of :mod:`dichroma.models.chisquare` against scipy.stats, which they stand in for."""

import numpy as np
from scipy.stats import chi2

from dichroma.models.chisquare import chi2_quantile, chi2_upper_quantile


def test_chi2_quantiles_are_scipy_stats_to_the_bit():
    dof = np.arange(1, 500)
    for q in (0.5, 0.95, 0.999, 1 - 1e-6):
        np.testing.assert_array_equal(chi2_quantile(q, dof), chi2.ppf(q, dof))
    assert chi2_quantile(0.95, 1) == chi2.ppf(0.95, 1)
    for p in (1e-3, 0.05, 0.5):
        np.testing.assert_array_equal(chi2_upper_quantile(p, dof), chi2.isf(p, dof))


def test_chi2_quantiles_of_known_values():
    assert abs(chi2_quantile(0.95, 1) - 1.959963984540054**2) < 1e-12  # the square of the normal's 97.5 % point
    assert abs(chi2_quantile(0.5, 2) - 2 * np.log(2)) < 1e-12  # χ²(2) is exponential with mean 2
    assert abs(chi2_upper_quantile(0.001, 2) - 2 * np.log(1000)) < 1e-12
