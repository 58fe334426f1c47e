"""Reflection models (SPEC §2) against hand-computed and textbook values."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from dichroma.models.reflection import dichromatic, fresnel, lambert, torrance_sparrow


def textbook_fresnel(eta, theta_deg):
    """Unpolarised reflectance from the s- and p-amplitudes via Snell's law."""
    theta = np.radians(theta_deg)
    c, s = np.cos(theta), np.sin(theta)
    cos_t = np.sqrt(1 - (s / eta) ** 2 + 0j)
    r_s = (c - eta * cos_t) / (c + eta * cos_t)
    r_p = (eta * c - cos_t) / (eta * c + cos_t)
    return 0.5 * (abs(r_s) ** 2 + abs(r_p) ** 2)


@pytest.mark.parametrize("n", [1.3, 1.5, 1.7, 2.0])
def test_fresnel_normal_incidence_is_eq_3_1(n):
    assert fresnel(n, 0.0) == pytest.approx(((n - 1) / (n + 1)) ** 2, rel=1e-14)


def test_fresnel_glass_value():
    assert fresnel(1.5, 0.0) == pytest.approx(0.04, rel=1e-14)


@given(st.floats(1.01, 3.0), st.floats(0.0, 89.9))
def test_fresnel_dielectric_matches_snell(n, theta):
    assert fresnel(n, theta) == pytest.approx(textbook_fresnel(n, theta), rel=1e-9, abs=1e-14)


@pytest.mark.parametrize("n, k", [(0.2, 3.0), (1.1, 6.8), (2.9, 3.0)])
@pytest.mark.parametrize("theta", [0.0, 30.0, 60.0, 85.0])
def test_fresnel_absorbing_matches_snell(n, k, theta):
    assert fresnel(n, theta, k=k) == pytest.approx(textbook_fresnel(n - 1j * k, theta), rel=1e-9)


def test_fresnel_properties():
    theta = np.linspace(0, 89.99, 500)
    f = fresnel(1.5, theta)
    assert np.all(np.diff(f) > 0)  # grows towards grazing incidence
    assert fresnel(1.5, 90.0) == pytest.approx(1.0, abs=1e-12)
    assert np.all(np.diff(fresnel(np.linspace(1.3, 2.0, 50), 20.0)) > 0)  # grows with n
    assert np.all((f > 0) & (f <= 1))
    assert fresnel(1.5, -30.0) == fresnel(1.5, 30.0)


def test_fresnel_broadcasts_and_nan():
    out = fresnel(np.array([[1.4], [1.6]]), np.array([0.0, 45.0, 80.0]))
    assert out.shape == (2, 3)
    assert np.isnan(fresnel(np.nan, 10.0))


def test_lambert_cosine_and_unlit():
    theta = np.array([-120.0, -90.0, -60.0, 0.0, 60.0, 90.0])
    np.testing.assert_allclose(lambert(theta, 0.8), [0, 0, 0.4, 0.8, 0.4, 0], atol=1e-15)
    assert lambert(90.0, 1.0) == 0.0  # not 6e-17


def test_torrance_sparrow_values():
    assert torrance_sparrow(0.0, 255.0, 10.0) == 255.0
    assert torrance_sparrow(10.0, 255.0, 10.0) == pytest.approx(255.0 / np.e)
    assert torrance_sparrow(0.0, 1.0, 10.0, theta_r=60.0) == pytest.approx(2.0)
    assert torrance_sparrow(5.0, 2.0, 5.0, fresnel_term=0.5, geometric=0.5) == pytest.approx(0.5 / np.e)


def test_dichromatic_is_sum_and_peaks_move_with_tilt():
    light = np.linspace(-90, 90, 3601)  # 0.05° steps: 10° and 20° are samples
    e = dichromatic(light, 100.0, 155.0, 10.0)
    np.testing.assert_allclose(
        e, lambert(light, 100.0) + np.where(np.abs(light) < 90, torrance_sparrow(light / 2, 155.0, 10.0), 0.0)
    )
    tau = 10.0
    diffuse_only = dichromatic(light, 100.0, 0.0, 10.0, normal_tilt=tau)
    specular_only = dichromatic(light, 0.0, 155.0, 10.0, normal_tilt=tau)
    assert light[np.argmax(diffuse_only)] == pytest.approx(tau)
    assert light[np.argmax(specular_only)] == pytest.approx(2 * tau)
    assert specular_only.max() == pytest.approx(155.0 / np.cos(np.radians(tau)))


def test_dichromatic_with_fresnel_and_shapes():
    light = np.linspace(-90, 90, 241)
    e = dichromatic(light, 0.0, 255.0 / 0.04, 10.0, n=1.5)
    assert e.max() == pytest.approx(255.0)
    out = dichromatic(light, np.array([1.0, 2.0]), 3.0, np.array([[5.0], [6.0], [7.0]]))
    assert out.shape == (3, 2, 241)
