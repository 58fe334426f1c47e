"""Geometry of SPEC §1."""

import numpy as np
import pytest

from dichroma.models import geometry
from dichroma.models.geometry import (
    half_angle,
    incidence_angle,
    is_lit,
    microfacet_incidence,
    tilt_column,
    tilt_from_centre,
    view_angle,
)


def test_symmetric_case():
    light = np.array([-90.0, -30.0, 0.0, 45.0])
    np.testing.assert_array_equal(incidence_angle(light), light)
    np.testing.assert_array_equal(view_angle(light), 0.0)
    np.testing.assert_array_equal(half_angle(light), light / 2)
    np.testing.assert_array_equal(microfacet_incidence(light), light / 2)


def test_tilted_case_and_broadcasting():
    light = np.array([-60.0, 0.0, 20.0])
    tau = tilt_column(np.array([10.0, -5.0]))
    np.testing.assert_array_equal(incidence_angle(light, tau), [[-70, -10, 10], [-55, 5, 25]])
    np.testing.assert_array_equal(view_angle(light, tau), [[-10] * 3, [5] * 3])
    np.testing.assert_array_equal(half_angle(light, tau), [[-40, -10, 0], [-25, 5, 15]])
    # the half-vector bisects light and view: α = (θi + θr)/2
    np.testing.assert_allclose(half_angle(light, tau), (incidence_angle(light, tau) + view_angle(light, tau)) / 2)


def test_lit_excludes_ninety_degrees():
    assert is_lit(np.array([-90.0, -89.999, 0.0, 89.999, 90.0, 120.0])).tolist() == [
        False,
        True,
        True,
        True,
        False,
        False,
    ]


def test_tilt_from_centre_and_none():
    assert tilt_from_centre(20.0) == pytest.approx(10.0)
    assert tilt_column(None).shape == (1,)


def test_peak_centre_plateau_and_saturated_run():
    from dichroma.models.geometry import peak_centre

    light = np.array([-3.0, -2.0, -1.0, 0.0, 1.0, 2.0, 3.0])
    values = np.array(
        [
            [0, 1, 5, 5, 5, 1, 0],  # plateau of the maximum: -1 … 1
            [0, 1, 4, 6, 2, 1, 0],  # unique peak
            [0, 5, 5, 3, 5, 5, 0],  # two plateaus: the first one's centre
        ],
        dtype=float,
    )
    assert peak_centre(values, light).tolist() == [0.0, 0.0, -1.5]
    sat = np.zeros(values.shape, bool)
    sat[1, 2:6] = True  # a flagged run around the peak sets the centre
    assert peak_centre(values, light, sat)[1] == pytest.approx(0.5)


def test_lit_cosines_equal_the_direct_computation():
    incidence = np.linspace(-90.0, 90.0, 241)
    rng = np.random.default_rng(4)
    tilt = np.concatenate([rng.choice([-3.375, 0.0, 12.5], 500), rng.uniform(-89, 89, 500), [np.nan, 90.0, -45.0]])
    theta_i = geometry.incidence_angle(incidence, tilt[:, None])
    direct = np.where(geometry.is_lit(theta_i), geometry.cos_deg(theta_i), 0.0)
    got = geometry.lit_cosines(incidence, tilt)
    assert got.shape == (tilt.size, incidence.size)
    assert np.array_equal(got, direct)  # to the bit, NaN tilt (unlit: 0) included
    assert (got[-3] == 0.0).all() and got[-2, 0] == 0.0 and got[-1, -1] == 0.0 and got[-1, 0] > 0.7
