"""The microfacet reflection model (dichroma.models.reflection: beckmann, smith_g1,
microfacet) against independently computed answers: quadrature of the
normalisation and of the Smith projected-area identity, the exact Beckmann
Smith G1 written out independently, and the Cook–Torrance expression rebuilt
from textbook Fresnel (s/p amplitudes with Snell's law) and Beckmann formulas.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from dichroma.models.reflection import beckmann, microfacet, smith_g1

# ---------------------------------------------------------------- independent formulas


def my_fresnel(n, theta_deg):
    """Unpolarised dielectric Fresnel reflectance from the s/p amplitude
    coefficients (air → medium of index n ≥ 1) with Snell's law."""
    ti = math.radians(abs(theta_deg))
    ci = math.cos(ti)
    st = math.sin(ti) / n
    ct = math.sqrt(1.0 - st * st)
    r_s = (ci - n * ct) / (ci + n * ct)
    r_p = (n * ci - ct) / (n * ci + ct)
    return 0.5 * (r_s * r_s + r_p * r_p)


def my_beckmann(alpha_deg, m):
    """Beckmann D(α) = exp(−tan²α/m²) / (π m² cos⁴α)."""
    a = math.radians(alpha_deg)
    return math.exp(-((math.tan(a) / m) ** 2)) / (math.pi * m * m * math.cos(a) ** 4)


def my_g1(theta_deg, m):
    """Exact Smith G1 for Beckmann: 2 / (1 + erf(a) + exp(−a²)/(a√π)), a = 1/(m tan θ)."""
    if abs(theta_deg) >= 90.0:
        return 0.0
    if theta_deg == 0.0:
        return 1.0
    a = 1.0 / (m * abs(math.tan(math.radians(theta_deg))))
    return 2.0 / (1.0 + math.erf(a) + math.exp(-a * a) / (a * math.sqrt(math.pi)))


def my_es(theta_l, m, n, tau=0.0):
    """Es = π F(n, θd) D(α) G1(θi) G1(θr) / (4 cos θr), 0 when unlit."""
    theta_i, theta_r = theta_l - tau, -tau
    alpha, theta_d = theta_l / 2.0 - tau, theta_l / 2.0
    if abs(theta_i) >= 90.0:
        return 0.0
    return (
        math.pi
        * my_fresnel(n, theta_d)
        * my_beckmann(alpha, m)
        * my_g1(theta_i, m)
        * my_g1(theta_r, m)
        / (4.0 * math.cos(math.radians(theta_r)))
    )


# ---------------------------------------------------------------- sanity of the helpers


def test_own_fresnel_textbook_limits():
    # normal incidence ((n−1)/(n+1))², Brewster angle r_p = 0, grazing → 1
    assert my_fresnel(1.5, 0.0) == pytest.approx(0.04, rel=1e-14)
    brewster = math.degrees(math.atan(1.5))
    ti = math.radians(brewster)
    ct = math.sqrt(1 - (math.sin(ti) / 1.5) ** 2)
    r_s = (math.cos(ti) - 1.5 * ct) / (math.cos(ti) + 1.5 * ct)
    assert my_fresnel(1.5, brewster) == pytest.approx(0.5 * r_s**2, rel=1e-12)
    assert my_fresnel(1.5, 89.9999) == pytest.approx(1.0, abs=1e-4)


# ---------------------------------------------------------------- Beckmann D


@pytest.mark.parametrize("m", [0.05, 0.2, 0.5])
def test_beckmann_normalisation(m):
    """∫ D(α) cos α dω over the hemisphere of facet normals = 1."""

    def integrand(a):
        return 2.0 * np.pi * float(beckmann(np.degrees(a), m)) * np.cos(a) * np.sin(a)

    # the lobe has width ~ m rad: put break points there so quad resolves it
    points = [p for p in (m, 3 * m, 6 * m) if p < np.pi / 2]
    value, err = integrate.quad(integrand, 0.0, np.pi / 2, points=points, epsabs=0, epsrel=1e-12, limit=500)
    assert value == pytest.approx(1.0, rel=1e-8)


@pytest.mark.parametrize("m", [0.05, 0.2, 0.5])
def test_beckmann_matches_textbook_formula(m):
    alphas = np.array([0.0, 1.0, 5.0, 15.0, 30.0, 45.0, 60.0, -20.0])
    expected = np.array([my_beckmann(a, m) for a in alphas])
    got = beckmann(alphas, m)
    np.testing.assert_allclose(got, expected, rtol=1e-12, atol=0)


# ---------------------------------------------------------------- Smith G1


@pytest.mark.parametrize("m", [0.05, 0.2, 0.3, 0.5, 1.0])
def test_smith_g1_exact_beckmann_formula(m):
    thetas = np.array([1.0, 10.0, 30.0, 45.0, 60.0, 75.0, 85.0, 89.0, -40.0])
    expected = np.array([my_g1(t, m) for t in thetas])
    np.testing.assert_allclose(smith_g1(thetas, m), expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("m", [0.05, 0.3, 1.0])
def test_smith_g1_limits_and_bounds(m):
    assert smith_g1(0.0, m) == 1.0
    # → 0 at grazing: for small a, G1 ≈ 2a√π with a = 1/(m tan θ)
    t = 89.9999
    a = 1.0 / (m * math.tan(math.radians(t)))
    assert float(smith_g1(t, m)) == pytest.approx(2 * a * math.sqrt(math.pi), rel=1e-3)
    assert float(smith_g1(t, m)) < 1e-3
    np.testing.assert_array_equal(smith_g1(np.array([90.0, -90.0, 95.0]), m), 0.0)
    thetas = np.linspace(-89.9, 89.9, 1799)
    g = smith_g1(thetas, m)
    assert np.all(g <= 1.0) and np.all(g >= 0.0)
    right = g[thetas >= 0]
    assert np.all(np.diff(right) <= 0)  # monotone decreasing away from the normal


@pytest.mark.parametrize("theta_o_deg", [20.0, 50.0, 70.0])
def test_smith_projected_area_identity(theta_o_deg):
    """Heitz 2014, Eq. 2: ∫ χ⁺(ωo·ωm) G1(ωo) (ωo·ωm) D(ωm) dωm = cos θo,
    by 2-D quadrature over facet normals (θm, φm); the φm limits are where
    ωo·ωm = 0, so the integrand has no kink inside the domain."""
    m = 0.3
    to = math.radians(theta_o_deg)
    so, co = math.sin(to), math.cos(to)
    g1o = float(smith_g1(theta_o_deg, m))

    def phi_limit(tm):
        # ωo·ωm = so·sin tm·cos φ + co·cos tm > 0  ⇔  cos φ > −cot θo cot θm
        c = -co * math.cos(tm) / (so * math.sin(tm)) if tm > 0 else -math.inf
        return math.acos(min(1.0, max(-1.0, c)))

    def inner(tm):
        st, ct = math.sin(tm), math.cos(tm)
        val, _ = integrate.quad(lambda p: so * st * math.cos(p) + co * ct, 0.0, phi_limit(tm), epsabs=0, epsrel=1e-12)
        return 2.0 * val  # φ ∈ (−φ0, φ0)

    def outer(tm):
        return float(beckmann(math.degrees(tm), m)) * math.sin(tm) * inner(tm)

    kink = math.pi / 2 - to  # beyond this θm some facets face away from ωo
    value, _ = integrate.quad(outer, 0.0, math.pi / 2, points=[kink, m, 3 * m], epsabs=0, epsrel=1e-10, limit=200)
    assert g1o * value == pytest.approx(co, rel=1e-6)  # brief: ~1e-3; holds to ~1e-15


# ---------------------------------------------------------------- microfacet()


@pytest.mark.parametrize("m", [0.1, 0.3])
@pytest.mark.parametrize("n", [1.33, 1.5, 2.4])
def test_microfacet_camera_along_normal(m, n):
    """τ = 0: Es(θL) = π F(n, θL/2) D(θL/2) G1(θL) G1(0) / 4."""
    light = np.array([-60.0, -12.5, 0.0, 7.0, 25.0, 44.0, 80.0])
    expected = np.array([my_es(t, m, n) for t in light])
    # G1(0) = 1 written out
    alt = np.array([math.pi * my_fresnel(n, t / 2) * my_beckmann(t / 2, m) * my_g1(t, m) / 4 for t in light])
    np.testing.assert_allclose(expected, alt, rtol=1e-15)
    np.testing.assert_allclose(microfacet(light, m, n), expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("tau", [-15.0, 10.0, 30.0])
@pytest.mark.parametrize("m,n", [(0.15, 1.5), (0.4, 1.8)])
def test_microfacet_with_tilt(tau, m, n):
    """θi = θL − τ, θr = −τ, α = θL/2 − τ, θd = θL/2."""
    light = np.array([-70.0, -30.0, 0.0, 2 * tau, 20.0, 55.0, 85.0])
    light = light[np.abs(light - tau) < 90]
    expected = np.array([my_es(t, m, n, tau) for t in light])
    assert np.all(expected > 0)
    np.testing.assert_allclose(microfacet(light, m, n, normal_tilt=tau), expected, rtol=1e-12, atol=0)


def test_microfacet_unlit_is_zero():
    # τ = 20: θL = −70 gives θi = −90 (unlit), −75 → −95; θL = 110 → θi = 90
    light = np.array([-75.0, -70.0, 110.0])
    np.testing.assert_array_equal(microfacet(light, 0.3, 1.5, normal_tilt=20.0), 0.0)
    # τ = 0: θL = ±90 is unlit
    np.testing.assert_array_equal(microfacet(np.array([-90.0, 90.0]), 0.3, 1.5), 0.0)


def test_microfacet_scale_and_broadcasting():
    light = np.array([-20.0, 5.0, 40.0])
    m = np.array([0.1, 0.3])
    tau = np.array([0.0, 12.0])
    scale = np.array([1.0, 2.5])
    got = microfacet(light, m, 1.6, normal_tilt=tau, scale=scale)
    assert got.shape == (2, 3)
    for k in range(2):
        expected = np.array([scale[k] * my_es(t, m[k], 1.6, tau[k]) for t in light])
        np.testing.assert_allclose(got[k], expected, rtol=1e-12, atol=0)


@pytest.mark.parametrize("n", [1.5, 2.0])
def test_microfacet_energy_smooth_limit(n):
    """For m = 0.05 and light along the normal, ∫ f cos θo dωo over outgoing
    directions ≈ F(n, 0), the reflectance of a smooth surface (2 %). The BRDF f
    is read from microfacet() with the light along the normal (τ = θL, so
    θi = 0 and θr = −θo): Es = π f cos θi = π f."""
    m = 0.05

    def integrand(to):
        deg = math.degrees(to)
        es = float(microfacet(np.array([deg]), m, n, normal_tilt=deg)[0])
        return 2.0 * math.pi * (es / math.pi) * math.cos(to) * math.sin(to)

    value, _ = integrate.quad(
        integrand, 0.0, math.pi / 2 - 1e-9, points=[2 * m, 6 * m, 12 * m], epsabs=0, epsrel=1e-9, limit=300
    )
    assert value == pytest.approx(my_fresnel(n, 0.0), rel=0.02)
