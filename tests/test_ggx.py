"""The GGX (Trowbridge–Reitz) microfacet distribution of dichroma.models.reflection
(ggx, ggx_tan, ggx_g1, ggx_g1_tan, microfacet(distribution=...), reproduce(model="ggx"
and "lambert")) against independent answers: quadrature of the normalisation, the
Smith Λ of GGX written out, and Mitsuba 3's ``roughconductor`` evaluated along the
scan geometry of SPEC §1.

What Mitsuba 3 computes (its sources: include/mitsuba/render/microfacet.h,
include/mitsuba/render/fresnel.h, src/bsdfs/roughconductor.cpp):

- ``eval(ctx, si, wo) = F(wi·H) · D(H) · G1(wi) G1(wo) / (4 cos θ(wi))``: the BRDF times
  the cosine of ``wo``. With the camera as ``si.wi`` and the light as ``wo`` this is
  ``f cos θi``, and ``π ·`` it is dichroma's calibrated ``Es`` (SPEC §0).
- GGX: ``D = 1 / (π α² cos⁴θh (1 + tan²θh/α²)²)`` and
  ``G1 = 2 / (1 + √(1 + α² tan²θ))``: Walter et al.'s, with Mitsuba's ``alpha`` = our ``a``.
- Beckmann: ``D = exp(−tan²θh/α²) / (π α² cos⁴θh)``, so Mitsuba's ``alpha`` is dichroma's
  ``m``, the RMS slope, one for one (its documentation says so too: "equal to the
  root mean square (RMS) slope of the microfacets"); no factor √2. Its Smith ``G1``
  is not the exact one but a rational approximation in ``c = 1/(α tan θ)``,
  ``(3.535c + 2.181c²)/(1 + 2.276c + 2.577c²)`` (1 for ``c ≥ 1.6``; "< 0.35 % rel.
  error"). The Beckmann comparison therefore swaps that G1 into dichroma's value to
  test D and F to float32 precision, and bounds the difference of the exact model
  separately.
- ``fresnel_conductor`` with ``k = 0`` is the dielectric Fresnel reflectance (checked
  below against :func:`dichroma.models.reflection.fresnel`).
- ``sample_visible`` only changes sampling and its pdf, not ``eval`` (checked below).
- ``D`` is set to 0 where ``D cos θh ≤ 1e-20``: the far Beckmann tails of a narrow lobe,
  where dichroma's value is < 1e-21. Mitsuba works in float32, so the comparison
  is relative (1e-5) down to 1e-12 in reflection units and absolute (1e-17) below.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate

from dichroma.errors import InputError
from dichroma.models.reflection import (
    DISTRIBUTIONS,
    MODEL_DISTRIBUTION,
    beckmann,
    fresnel,
    ggx,
    ggx_g1,
    ggx_g1_tan,
    ggx_tan,
    lambert,
    microfacet,
    reproduce,
    smith_g1,
)

# ---------------------------------------------------------------- the distribution


@pytest.mark.parametrize("name", ["ggx", "beckmann"])
@pytest.mark.parametrize("a", [0.05, 0.2, 0.5, 1.0])
def test_d_is_normalised_over_the_hemisphere(name, a):
    """∫ D(θh) cos θh dω = 1 over the hemisphere of facet normals; Beckmann as the control."""
    d = {"ggx": ggx, "beckmann": beckmann}[name]

    def integrand(theta):
        return float(d(math.degrees(theta), a)) * math.cos(theta) * 2.0 * math.pi * math.sin(theta)

    total, error = integrate.quad(integrand, 0.0, math.pi / 2, limit=200)
    assert error < 1e-7
    assert total == pytest.approx(1.0, abs=1e-10)


def test_d_is_walters_formula_and_its_tan_form_agrees():
    alpha = np.array([0.0, 5.0, 20.0, 45.0, 70.0, -30.0])
    for a in (0.05, 0.3, 1.0):
        t2 = np.tan(np.radians(alpha)) ** 2
        expected = a**2 / (np.pi * np.cos(np.radians(alpha)) ** 4 * (a**2 + t2) ** 2)
        np.testing.assert_allclose(ggx(alpha, a), expected, rtol=1e-14)
        np.testing.assert_allclose(ggx_tan(t2, np.cos(np.radians(alpha)) ** 4, a), expected, rtol=1e-14)
    assert ggx(0.0, 0.2) == pytest.approx(1.0 / (np.pi * 0.2**2))  # D(0) = 1/(π a²)
    # broadcasts like a ufunc
    assert ggx(alpha[:, None], np.array([0.1, 0.3])).shape == (alpha.size, 2)


# ---------------------------------------------------------------- masking


def smith_lambda_ggx(theta_deg, a):
    """Smith Λ of GGX: (−1 + √(1 + a² tan²θ)) / 2."""
    t = math.tan(math.radians(theta_deg))
    return (-1.0 + math.sqrt(1.0 + a * a * t * t)) / 2.0


@pytest.mark.parametrize("a", [0.05, 0.3, 1.0])
@pytest.mark.parametrize("theta", [0.0, 5.0, 30.0, -45.0, 60.0, 80.0, 89.0, -89.9])
def test_g1_is_one_over_one_plus_the_smith_lambda(theta, a):
    expected = 1.0 / (1.0 + smith_lambda_ggx(theta, a))
    assert float(ggx_g1(theta, a)) == pytest.approx(expected, rel=1e-12)
    assert float(ggx_g1_tan(abs(math.tan(math.radians(theta))), a)) == pytest.approx(expected, rel=1e-12)


def test_g1_is_one_along_the_normal_zero_at_grazing_and_never_nan():
    assert ggx_g1(0.0, 0.3) == 1.0
    np.testing.assert_array_equal(ggx_g1(np.array([90.0, -90.0, 95.0, -120.0]), 0.3), 0.0)
    with np.errstate(all="raise"):  # no warning either
        g = ggx_g1_tan(np.array([0.0, 1.0, 1e200, np.inf]), 0.3)
    np.testing.assert_array_equal(g[[0, 3]], [1.0, 0.0])
    assert np.isfinite(g).all() and 0.0 <= g[2] < 1e-199
    assert np.all(np.diff(ggx_g1(np.linspace(0.0, 89.0, 90), 0.3)) < 0)  # falls toward grazing
    assert ggx_g1(np.array([10.0, 60.0]), np.array([[0.1], [1.0]])).shape == (2, 2)


# ---------------------------------------------------------------- the model


def test_microfacet_takes_the_distribution_from_the_table():
    assert DISTRIBUTIONS == {"beckmann": (beckmann, smith_g1), "ggx": (ggx, ggx_g1)}
    light = np.linspace(-80.0, 80.0, 33)
    # the default is unchanged: Beckmann
    np.testing.assert_array_equal(microfacet(light, 0.2, 1.5), microfacet(light, 0.2, 1.5, distribution="beckmann"))
    tau, a, n = 7.0, 0.2, 1.6
    theta_i = light - tau
    expected = (
        np.pi
        * fresnel(n, light / 2)
        * ggx(light / 2 - tau, a)
        * ggx_g1(theta_i, a)
        * ggx_g1(-tau, a)
        / (4 * np.cos(np.radians(tau)))
    )
    expected = np.where(np.abs(theta_i) < 90, expected, 0.0)
    np.testing.assert_allclose(microfacet(light, a, n, normal_tilt=tau, distribution="ggx"), expected, rtol=1e-13)
    with pytest.raises(InputError, match="phong"):
        microfacet(light, a, n, distribution="phong")


def test_reproduce_ggx_is_the_ggx_lobe_plus_lambert():
    assert MODEL_DISTRIBUTION == {"microfacet": "beckmann", "ggx": "ggx"}
    light = np.linspace(-90.0, 90.0, 61)
    rd = np.array([0.3, 0.5, 0.1])
    rs = np.array([0.04, 0.05, np.nan])  # the last is matte
    sigma = np.array([8.0, 15.0, 10.0])
    n = np.array([1.5, 1.7, 1.5])
    tau = np.array([0.0, 10.0, -15.0])
    got = reproduce(light, rd, rs, sigma, n=n, model="ggx", normal_tilt=tau)
    theta_i = light - tau[:, None]
    diffuse = lambert(theta_i, rd[:, None])
    lobe = microfacet(light, np.radians(sigma), n, normal_tilt=tau, distribution="ggx")
    np.testing.assert_allclose(got[:2], (lobe + diffuse)[:2], rtol=1e-14)
    np.testing.assert_array_equal(got[2], diffuse[2])
    # one code path: "microfacet" is the same with Beckmann
    np.testing.assert_allclose(
        reproduce(light, rd, rs, sigma, n=n, model="microfacet", normal_tilt=tau)[:2],
        (microfacet(light, np.radians(sigma), n, normal_tilt=tau) + diffuse)[:2],
        rtol=1e-14,
    )
    # the lobe on its own tilt
    got = reproduce(light, rd[0], rs[0], sigma[0], n=n[0], model="ggx", normal_tilt=2.0, specular_tilt=5.0)
    expected = lambert(light - 2.0, rd[0]) + microfacet(light, np.radians(sigma[0]), n[0], 5.0, distribution="ggx")
    np.testing.assert_allclose(got, expected, rtol=1e-14)


def test_reproduce_lambert_is_the_diffuse_term_alone():
    light = np.linspace(-90.0, 90.0, 61)
    rd = np.array([0.3, np.nan])
    tau = np.array([0.0, 10.0])
    got = reproduce(light, rd, np.array([0.05, 0.05]), np.array([10.0, 10.0]), n=1.5, model="lambert", normal_tilt=tau)
    np.testing.assert_array_equal(got, lambert(light - tau[:, None], rd[:, None]))
    assert np.isnan(got[1][np.abs(light - tau[1]) < 90]).all()  # NaN where rd is NaN and the point is lit
    assert reproduce(light, 0.4, np.nan, np.nan, model="lambert").shape == light.shape


# ---------------------------------------------------------------- against Mitsuba 3


@pytest.fixture(scope="module")
def mi():
    mitsuba = pytest.importorskip("mitsuba", reason="Mitsuba 3 is not installed (pip install -e '.[measured]')")
    mitsuba.set_variant("scalar_rgb")
    return mitsuba


def mitsuba_beckmann_g1(theta_deg, m):
    """Mitsuba 3's rational approximation of the Beckmann Smith G1 (microfacet.h)."""
    with np.errstate(divide="ignore"):
        c = np.minimum(1.0 / (m * np.abs(np.tan(np.radians(theta_deg)))), 1.6)  # θ = 0: c = inf
    return np.where(c >= 1.6, 1.0, (3.535 * c + 2.181 * c**2) / (1.0 + 2.276 * c + 2.577 * c**2))


def mitsuba_curve(mi, light, tau, bsdf):
    """``π · eval`` along the scan geometry: camera as ``si.wi``, light as ``wo``, in the
    frame of the tilted normal (θr = −τ, θi = θL − τ); lit samples only."""
    context = mi.BSDFContext()
    si = mi.SurfaceInteraction3f()
    camera = math.radians(-tau)
    si.wi = mi.Vector3f(math.sin(camera), 0.0, math.cos(camera))
    out = []
    for theta_i in np.radians(light - tau):
        value = bsdf.eval(context, si, mi.Vector3f(math.sin(theta_i), 0.0, math.cos(theta_i)))
        out.append(math.pi * value[0])
    return np.array(out)


LIGHT = np.arange(-80.0, 81.0, 1.0)


@pytest.mark.parametrize("n", [1.5, 2.0])
@pytest.mark.parametrize("a", [0.1, 0.3])
@pytest.mark.parametrize("tau", [0.0, 10.0, -15.0])
@pytest.mark.parametrize("distribution", ["ggx", "beckmann"])
def test_microfacet_agrees_with_mitsuba_roughconductor(mi, distribution, tau, a, n):
    bsdf = mi.load_dict({"type": "roughconductor", "distribution": distribution, "alpha": a, "eta": n, "k": 0.0})
    light = LIGHT[np.abs(LIGHT - tau) < 90.0]  # |θi| = 90° is unlit in dichroma (SPEC §1), not in Mitsuba
    theirs = mitsuba_curve(mi, light, tau, bsdf)
    ours = microfacet(light, a, n, normal_tilt=tau, distribution=distribution)
    assert theirs.max() > 0.01  # a real highlight is compared
    if distribution == "beckmann":
        # the exact Smith G1 against Mitsuba's approximation: two factors of < 0.35 %
        np.testing.assert_allclose(theirs, ours, rtol=7e-3, atol=1e-17)
        approx = mitsuba_beckmann_g1(light - tau, a) * mitsuba_beckmann_g1(-tau, a)
        ours = ours * approx / (smith_g1(light - tau, a) * smith_g1(-tau, a))
    np.testing.assert_allclose(theirs, ours, rtol=1e-5, atol=1e-17)


def test_mitsuba_eval_does_not_depend_on_sample_visible(mi):
    curves = [
        mitsuba_curve(
            mi,
            LIGHT,
            5.0,
            mi.load_dict(
                {"type": "roughconductor", "distribution": d, "alpha": 0.2, "eta": 1.5, "k": 0.0, "sample_visible": v}
            ),
        )
        for d in ("ggx", "beckmann")
        for v in (True, False)
    ]
    np.testing.assert_array_equal(curves[0], curves[1])
    np.testing.assert_array_equal(curves[2], curves[3])


@pytest.mark.parametrize("n", [1.2, 1.5, 2.0, 3.0])
def test_mitsuba_conductor_fresnel_with_k_zero_is_the_dielectric_fresnel(mi, n):
    import drjit as dr

    theta = np.linspace(0.0, 89.5, 180)
    theirs = [mi.fresnel_conductor(math.cos(math.radians(t)), dr.scalar.Complex2f(n, 0.0)) for t in theta]
    np.testing.assert_allclose(theirs, fresnel(n, theta), rtol=1e-5)
    dielectric = [mi.fresnel(math.cos(math.radians(t)), n)[0] for t in theta]
    np.testing.assert_allclose(dielectric, fresnel(n, theta), rtol=1e-5)
