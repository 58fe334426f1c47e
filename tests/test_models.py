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


# --------------------------------------------------------------------------- reproduce


def test_reproduce_is_the_dichromatic_model_with_its_own_tilts(incidence):
    from dichroma.models.reflection import reproduce

    rd, rs, sigma = np.array([80.0, 20.0]), np.array([150.0, 40.0]), np.array([9.0, 25.0])
    tilt = np.array([0.0, 7.5])
    got = reproduce(incidence, rd, rs, sigma, normal_tilt=tilt)
    np.testing.assert_allclose(got, dichromatic(incidence, rd, rs, sigma, normal_tilt=tilt), rtol=1e-14)
    # a lobe centred on another tilt than the diffuse term (li2007's specular fit): E by hand
    got = reproduce(incidence, 80.0, 150.0, 9.0, normal_tilt=0.0, specular_tilt=4.0)
    theta_i, s_theta_i = incidence, incidence - 4.0
    lobe = 150.0 * np.exp(-(((incidence / 2 - 4.0) / 9.0) ** 2)) / np.cos(np.radians(-4.0))
    by_hand = np.where(np.abs(theta_i) < 90, 80.0 * np.cos(np.radians(theta_i)), 0.0)
    by_hand = by_hand + np.where(np.abs(s_theta_i) < 90, lobe, 0.0)
    np.testing.assert_allclose(got, by_hand, rtol=1e-13, atol=1e-12)


def test_reproduce_without_a_lobe_or_without_rd(incidence):
    from dichroma.models.reflection import lambert, reproduce

    matte = reproduce(incidence, 50.0, np.nan, np.nan)
    np.testing.assert_array_equal(matte, lambert(incidence, 50.0))
    no_rd = reproduce(incidence, np.nan, 10.0, 5.0)
    lit = np.abs(incidence) < 90
    assert np.isnan(no_rd[lit]).all() and (no_rd[~lit] == 0).all()  # unlit samples: neither term
    # a NaN refractive index is F = 1, a known one is F(n, θi)
    np.testing.assert_allclose(
        reproduce(incidence, 0.0, 10.0, 5.0, n=np.nan), dichromatic(incidence, 0.0, 10.0, 5.0), rtol=1e-14
    )
    np.testing.assert_allclose(
        reproduce(incidence, 0.0, 10.0, 5.0, n=1.5), dichromatic(incidence, 0.0, 10.0, 5.0, n=1.5), rtol=1e-14
    )


def test_reproduce_microfacet_is_the_calibrated_lobe(incidence):
    from dichroma.models.reflection import lambert, microfacet, reproduce

    got = reproduce(incidence, 0.3, 0.04, 8.0, n=1.5, model="microfacet", normal_tilt=3.0)
    want = lambert(incidence - 3.0, 0.3) + microfacet(incidence, np.radians(8.0), 1.5, normal_tilt=3.0)
    np.testing.assert_allclose(got, want, rtol=1e-13, atol=1e-15)
    # Rs reports F(n, 0°) and does not scale the lobe; NaN n: no lobe
    np.testing.assert_allclose(reproduce(incidence, 0.3, 1.0, 8.0, n=1.5, model="microfacet", normal_tilt=3.0), got)
    np.testing.assert_array_equal(
        reproduce(incidence, 0.3, 0.04, 8.0, n=np.nan, model="microfacet"), lambert(incidence, 0.3)
    )
