"""The batched full-curve fits of ``dichroma.fitting.api.fit`` (methods nonlinear and
censored; Torrance–Sparrow, known-n Torrance–Sparrow and microfacet; per
wavelength and joint) against an independent, curve-by-curve
``scipy.optimize.least_squares`` of the same objective
(tests/reference/scipy_fits.py), on well-posed, seeded curves.

Both must land on the same optimum: every parameter agrees to ``RTOL``, and the
reference's objective at the library's estimate is no larger than at its own
optimum beyond ``OBJ_RTOL`` (the library found the minimum, not a nearby point).
The reference starts from the truth perturbed by a few percent; only the
optimum is compared, not the path.
"""

import numpy as np
import pytest
from numpy.testing import assert_allclose
from tests.reference import scipy_fits as ref

from dichroma.fitting.api import fit
from dichroma.models.reflection import fresnel
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE, curves

INC = DISSERTATION_INCIDENCE
#: Curves (or points) per case.
N = 12
RTOL = 1e-6
OBJ_RTOL = 1e-9
#: Relative perturbation of the truth that starts the reference.
START_JITTER = 0.04
RD_BANDS = 100.0 * np.array([0.2, 0.5, 0.8, 0.3])
RD_BANDS_8 = 100.0 * np.array([0.2, 0.5, 0.8, 0.3, 0.65, 0.4, 0.15, 0.9])


def _starts(truth, rng, n=N):
    truth = np.asarray(truth, dtype=float)
    return truth * (1.0 + START_JITTER * rng.uniform(-1.0, 1.0, (n, truth.size)))


def _degrade(clean, sd, saturation, rng):
    """Gaussian noise of SD ``sd`` (per band, broadcast over the curves' second-to-last
    axis) added to the clean curves, then clipped at ``(1 − L)`` times each curve's
    clean peak and flagged ``y >= ceiling`` (the physical order)."""
    sd = np.asarray(sd, dtype=float)
    noisy = clean + rng.normal(size=clean.shape) * sd[..., None]
    if saturation == 0:
        return noisy, np.zeros(clean.shape, dtype=bool)
    ceiling = (1.0 - saturation) * clean.max(axis=-1, keepdims=True)
    return np.minimum(noisy, ceiling), noisy >= ceiling


def _ts_params(res, i, *, diffuse=True):
    return ref.pack(
        rd=res.diffuse_reflectance[i], rs=res.specular_reflectance[i], sigma=res.roughness[i], diffuse=diffuse
    )


def _mf_params(res, i):
    return ref.pack(rd=res.diffuse_reflectance[i], m=res.beckmann_m[i], n=res.refractive_index[i], model="microfacet")


def _assert_same_minimum(values, sat, sd, tilt, method, model, diffuse, fresnel_n, res, want, lib_params):
    """The reference's objective at the library's estimate is not above its own minimum."""
    sd = np.broadcast_to(np.asarray(sd, float), values.shape[:-1])
    for i in range(values.shape[0]):
        args = (values[i], INC, sat[i], sd[i], tilt, method, model, diffuse, fresnel_n)
        at_ref = ref.objective(want["params"][i], *args)
        at_lib = ref.objective(lib_params(res, i), *args)
        assert at_lib <= at_ref * (1.0 + OBJ_RTOL), (
            f"point {i}: objective {at_lib!r} at the library's estimate, {at_ref!r} at scipy's optimum"
        )
        # The reference itself is at the minimum too (a self-check of the reference).
        assert at_ref <= at_lib * (1.0 + OBJ_RTOL)


# --------------------------------------------------------------------------
# per wavelength, Torrance–Sparrow
# --------------------------------------------------------------------------


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
@pytest.mark.parametrize("saturation", [0.0, 0.3, 0.5])
@pytest.mark.parametrize("tilt", [0.0, 5.0])
@pytest.mark.parametrize("sd", [2.0, 7.0])
def test_per_wavelength_torrance_sparrow(method, saturation, tilt, sd):
    seed = 1000 + int(10 * saturation) * 10 + int(tilt) + int(sd) * 100 + (method == "censored")
    data = curves(
        rd=100.0,
        rs=155.0,
        sigma=10.0,
        normal_tilt=tilt,
        size=N,
        noise=sd,
        noise_model="gaussian",
        saturation=saturation,
        seed=seed,
    )
    values, sat = data.reflection, data.saturated
    res = fit(values, INC, saturated=sat, noise_sd=sd, normal_tilt=np.full(N, tilt), method=method)
    want = ref.fit_curves(
        values, INC, sat, sd, tilt, method, starts=_starts([100.0, 155.0, 10.0], np.random.default_rng(seed))
    )

    assert want["success"].all()
    assert (res.status == 0).all()
    assert_allclose(res.diffuse_reflectance, want["rd"], rtol=RTOL)
    assert_allclose(res.specular_reflectance, want["rs"], rtol=RTOL)
    assert_allclose(res.roughness, want["sigma"], rtol=RTOL)
    _assert_same_minimum(values, sat, sd, tilt, method, "torrance-sparrow", True, None, res, want, _ts_params)


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
@pytest.mark.parametrize("saturation", [0.0, 0.3, 0.5])
@pytest.mark.parametrize("tilt", [0.0, 5.0])
def test_specular_only(method, saturation, tilt):
    """``diffuse=False`` on specular components (Rd = 0, Rs = 255, σ = 10, as Table 6.1)."""
    sd = 3.0
    seed = 2000 + int(10 * saturation) * 10 + int(tilt) + (method == "censored")
    data = curves(
        rd=0.0,
        rs=255.0,
        sigma=10.0,
        normal_tilt=tilt,
        size=N,
        noise=sd,
        noise_model="gaussian",
        saturation=saturation,
        seed=seed,
    )
    values, sat = data.reflection, data.saturated
    res = fit(values, INC, saturated=sat, noise_sd=sd, normal_tilt=np.full(N, tilt), method=method, diffuse=False)
    want = ref.fit_curves(
        values, INC, sat, sd, tilt, method, diffuse=False, starts=_starts([255.0, 10.0], np.random.default_rng(seed))
    )

    assert want["success"].all()
    assert (res.status == 0).all()
    assert_allclose(res.specular_reflectance, want["rs"], rtol=RTOL)
    assert_allclose(res.roughness, want["sigma"], rtol=RTOL)
    _assert_same_minimum(
        values,
        sat,
        sd,
        tilt,
        method,
        "torrance-sparrow",
        False,
        None,
        res,
        want,
        lambda r, i: _ts_params(r, i, diffuse=False),
    )


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
@pytest.mark.parametrize("saturation", [0.0, 0.3])
@pytest.mark.parametrize("tilt", [0.0, 5.0])
def test_known_fresnel_torrance_sparrow(method, saturation, tilt):
    """``fresnel=1.5``: the lobe times F(1.5, θi); Rs large enough that Rs·F is ~155."""
    sd, nidx = 3.0, 1.5
    rs = 155.0 / float(fresnel(nidx, 0.0))
    seed = 3000 + int(10 * saturation) * 10 + int(tilt) + (method == "censored")
    data = curves(
        rd=100.0,
        rs=rs,
        sigma=10.0,
        normal_tilt=tilt,
        n=nidx,
        size=N,
        noise=sd,
        noise_model="gaussian",
        saturation=saturation,
        seed=seed,
    )
    values, sat = data.reflection, data.saturated
    res = fit(values, INC, saturated=sat, noise_sd=sd, normal_tilt=np.full(N, tilt), method=method, fresnel=nidx)
    want = ref.fit_curves(
        values, INC, sat, sd, tilt, method, fresnel=nidx, starts=_starts([100.0, rs, 10.0], np.random.default_rng(seed))
    )

    assert want["success"].all()
    assert (res.status == 0).all()
    assert_allclose(res.diffuse_reflectance, want["rd"], rtol=RTOL)
    assert_allclose(res.specular_reflectance, want["rs"], rtol=RTOL)
    assert_allclose(res.roughness, want["sigma"], rtol=RTOL)
    _assert_same_minimum(values, sat, sd, tilt, method, "torrance-sparrow", True, nidx, res, want, _ts_params)


# --------------------------------------------------------------------------
# joint over bands
# --------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "saturation", "tilt", "rd"),
    [
        ("censored", 0.0, 0.0, RD_BANDS),
        ("censored", 0.3, 0.0, RD_BANDS),
        ("censored", 0.5, 0.0, RD_BANDS),
        ("censored", 0.3, 5.0, RD_BANDS),
        ("censored", 0.5, 5.0, RD_BANDS),
        ("censored", 0.3, 5.0, RD_BANDS_8),
        ("nonlinear", 0.3, 0.0, RD_BANDS),
        ("nonlinear", 0.5, 5.0, RD_BANDS),
    ],
)
def test_joint_torrance_sparrow(method, saturation, tilt, rd):
    """Rd per band, Rs and σ shared; a different noise SD per band."""
    bands = rd.size
    sd = np.linspace(2.0, 7.0, bands)
    seed = 4000 + int(10 * saturation) * 10 + int(tilt) + bands * 100 + (method == "censored")
    rng = np.random.default_rng(seed)
    clean = curves(rd=rd, rs=155.0, sigma=10.0, normal_tilt=tilt, size=N).clean
    values, sat = _degrade(clean, sd, saturation, rng)
    res = fit(values, INC, saturated=sat, noise_sd=sd, normal_tilt=np.full(N, tilt), method=method, joint=True)
    want = ref.fit_joint(values, INC, sat, sd, tilt, method, starts=_starts(np.r_[rd, 155.0, 10.0], rng))

    assert res.diffuse_reflectance.shape == (N, bands)
    assert want["success"].all()
    assert (res.status == 0).all()
    assert_allclose(res.diffuse_reflectance, want["rd"], rtol=RTOL)
    assert_allclose(res.specular_reflectance, want["rs"], rtol=RTOL)
    assert_allclose(res.roughness, want["sigma"], rtol=RTOL)
    _assert_same_minimum(values, sat, sd, tilt, method, "torrance-sparrow", True, None, res, want, _ts_params)


@pytest.mark.parametrize("saturation", [0.0, 0.3, 0.5])
@pytest.mark.parametrize("tilt", [0.0, 5.0])
def test_joint_microfacet_censored(saturation, tilt):
    """Calibrated units: Rd 0.2–0.8 per band, the physical Beckmann/Smith lobe of
    m = radians(10°) and n = 1.5 shared; noise SD 2 % of each band's clean peak."""
    rd, sigma, nidx = np.array([0.2, 0.5, 0.8, 0.35]), 10.0, 1.5
    seed = 5000 + int(10 * saturation) * 10 + int(tilt)
    rng = np.random.default_rng(seed)
    clean = curves(rd=rd, rs=1.0, sigma=sigma, n=nidx, normal_tilt=tilt, size=N, model="microfacet").clean
    sd = 0.02 * clean.max(axis=-1)[0]  # (B,), the same for every point
    values, sat = _degrade(clean, sd, saturation, rng)
    res = fit(
        values,
        INC,
        saturated=sat,
        noise_sd=sd,
        normal_tilt=np.full(N, tilt),
        method="censored",
        model="microfacet",
        joint=True,
    )
    want = ref.fit_joint(
        values,
        INC,
        sat,
        sd,
        tilt,
        "censored",
        model="microfacet",
        starts=_starts(np.r_[rd, np.radians(sigma), nidx], rng),
    )

    assert want["success"].all()
    assert (res.status == 0).all()
    assert_allclose(res.diffuse_reflectance, want["rd"], rtol=RTOL)
    assert_allclose(res.beckmann_m, want["m"], rtol=RTOL)
    assert_allclose(res.refractive_index, want["n"], rtol=RTOL)
    # The derived reports: roughness = degrees(m), specular_reflectance = F(n, 0°).
    assert_allclose(res.roughness, np.degrees(want["m"]), rtol=RTOL)
    assert_allclose(res.specular_reflectance, fresnel(want["n"], 0.0), rtol=RTOL)
    _assert_same_minimum(values, sat, sd, tilt, "censored", "microfacet", True, None, res, want, _mf_params)
