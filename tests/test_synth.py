"""Synthetic curves and measurements (SPEC §7)."""

import numpy as np
import pytest

from dichroma import InputError
from dichroma.models.reflection import dichromatic
from dichroma.synthetic.measurements import curves, degrade, measurement


def test_uniform_noise_within_five_percent_of_peak(incidence):
    c = curves(size=500, noise=0.05, seed=0)
    peak = dichromatic(incidence, 100.0, 155.0, 10.0).max()
    assert np.abs(c.noise).max() <= 0.05 * peak
    assert np.abs(c.noise).max() > 0.049 * peak
    assert c.noise_sd.mean() == pytest.approx(0.05 * peak / np.sqrt(3), rel=0.01)
    np.testing.assert_allclose(c.reflection, c.clean + c.noise)


def test_gaussian_and_multiplicative_noise():
    g = curves(size=400, noise=7.36, noise_model="gaussian", seed=1)
    assert g.noise.std() == pytest.approx(7.36, rel=0.01)
    m = curves(size=50, noise=0.05, noise_model="multiplicative", seed=1)
    ratio = m.noise[m.clean > 1] / m.clean[m.clean > 1]
    assert np.abs(ratio).max() <= 0.05 and np.abs(ratio).max() > 0.049


def test_seeded_draws_repeat():
    a, b = curves(size=3, noise=0.05, seed=42), curves(size=3, noise=0.05, seed=42)
    np.testing.assert_array_equal(a.reflection, b.reflection)
    assert not np.array_equal(a.reflection, curves(size=3, noise=0.05, seed=43).reflection)


def test_clipping_orders_and_flags():
    clean = np.array([[0.0, 50.0, 100.0, 50.0, 0.0]])
    phys = degrade(clean, ceiling=60.0)
    np.testing.assert_array_equal(phys.reflection, [[0, 50, 60, 50, 0]])
    np.testing.assert_array_equal(phys.saturated, [[False, False, True, False, False]])
    level = degrade(clean, saturation=0.5, noise=0.1, order="dissertation", seed=0)
    np.testing.assert_array_equal(level.saturated, [[False, True, True, True, False]])
    np.testing.assert_allclose(level.reflection, np.minimum(clean, 50.0) + level.noise)
    physical = degrade(clean, saturation=0.5, noise=0.1, seed=0)
    assert physical.reflection.max() <= 50.0  # a real sensor clips after the noise
    assert not degrade(clean, saturation=0.0).saturated.any()  # level 0: unsaturated


def test_measurement_dataset_layout():
    rd = np.linspace(0.2, 0.8, 7)
    ds, truth = measurement(
        rd=rd,
        rs=2.0,
        sigma=8.0,
        wavelengths=np.linspace(400, 700, 7),
        shape=(2, 3),
        normal_tilt=np.array([-5.0, 0.0, 5.0]),
        noise=0.02,
        saturation=0.3,
        seed=1,
    )
    assert ds["reflection"].dims == ("line", "pixel", "wavelength", "incidence")
    assert ds["reflection"].dtype == np.float32 and ds["saturated"].dtype == bool
    assert ds["saturated"].any()
    np.testing.assert_array_equal(ds["normal_tilt"].values, [[-5, 0, 5]] * 2)
    np.testing.assert_allclose(truth["diffuse_reflectance"].values[1, 2], rd)
    assert float(truth["roughness_point"][0, 0]) == 8.0
    assert ds["noise_sd"].dims == ("wavelength",) and (ds["noise_sd"] > 0).all()
    clean = dichromatic(ds.incidence.values, rd[3], 2.0, 8.0, normal_tilt=5.0)
    noisy = ds["reflection"].values[0, 2, 3]
    ceiling = ds["reflection"].values.max()
    unclipped = ~ds["saturated"].values[0, 2, 3]
    assert np.abs(noisy[unclipped] - clean[unclipped]).max() <= 0.02 * clean.max() + 1e-6
    assert noisy.max() <= ceiling


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(noise_model="pink"),
        dict(order="later"),
        dict(saturation=1.0),
        dict(noise=-1.0),
        dict(saturation=0.5, ceiling=1.0),
    ],
)
def test_bad_arguments(kwargs):
    with pytest.raises(InputError):
        degrade(np.ones((1, 5)), **kwargs)


def test_bad_measurement_arguments():
    with pytest.raises(InputError, match="rd"):
        measurement(rd=np.ones(4), wavelengths=np.arange(5.0) + 400)
    with pytest.raises(InputError, match="wavelengths"):
        measurement(wavelengths=np.array([500.0, 400.0]))
