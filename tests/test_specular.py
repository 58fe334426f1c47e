"""Specular parameters from (saturated) specular components (SPEC §5)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dichroma import FitStatus, InputError, fit_specular, separate
from dichroma.models.reflection import dichromatic, torrance_sparrow
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE, curves

# every test runs on the compiled kernels and on the NumPy references (conftest.backend)
pytestmark = pytest.mark.usefixtures("backend")

LEVELS = np.round(np.arange(0, 0.91, 0.1), 1)


@pytest.mark.parametrize("level", LEVELS)
def test_table_6_1_noiseless_every_saturation_level(incidence, level):
    es = torrance_sparrow(incidence / 2, 255.0, 10.0)
    ceiling = (1 - level) * 255.0
    clipped = np.minimum(es, ceiling)
    for sat in (None, es >= ceiling):  # with or without the saturation flags
        res = fit_specular(clipped, incidence, saturated=sat)
        assert res.status == FitStatus.OK
        assert res.specular_reflectance == pytest.approx(255.0, rel=1e-4)
        assert res.roughness == pytest.approx(10.0, rel=1e-4)
        assert res.normal_tilt == 0.0
        assert np.isnan(res.refractive_index)


@pytest.mark.parametrize("rs, sigma", [(155.0, 10.0), (255.0, 10.0), (400.0, 4.0), (60.0, 10.0), (155.0, 7.0)])
def test_full_curve_after_separation(incidence, rs, sigma):
    """SPEC §5.2: the floor is what makes this hold to 1e-4.

    (For σ ≳ 15° the lobe has not decayed by θL = ±90°, where cos θi → 0 makes
    the log-domain Lambertian fit sensitive to it: Rd, and then Rs and σ, are off
    by about 1 % — a limit of the li2007 separation, not of this fit.)
    """
    sep = separate(dichromatic(incidence, 100.0, rs, sigma), incidence)
    res = fit_specular(sep.specular, incidence)
    assert res.specular_reflectance == pytest.approx(rs, rel=1e-4)
    assert res.roughness == pytest.approx(sigma, rel=1e-4)


def test_without_floor_separated_curves_are_biased(incidence):
    sep = separate(dichromatic(incidence, 100.0, 155.0, 10.0), incidence)
    res = fit_specular(sep.specular, incidence, floor=None)
    assert abs(res.specular_reflectance / 155.0 - 1) > 1e-3


@pytest.mark.parametrize("tilt", [-12.0, 7.5, 15.0])
@pytest.mark.parametrize("level", [0.0, 0.5, 0.8])
def test_tilt_given_or_found_from_the_plateau(incidence, tilt, level):
    es = dichromatic(incidence, 0.0, 255.0, 10.0, normal_tilt=tilt)
    ceiling = (1 - level) * es.max()
    clipped = np.minimum(es, ceiling)
    given_tilt = fit_specular(clipped, incidence, normal_tilt=tilt)
    found = fit_specular(clipped, incidence, saturated=es >= ceiling)
    assert given_tilt.specular_reflectance == pytest.approx(255.0, rel=1e-4)
    assert given_tilt.roughness == pytest.approx(10.0, rel=1e-4)
    if level > 0:  # the centre of a symmetric plateau is exactly 2τ
        assert found.normal_tilt == pytest.approx(tilt, abs=1e-9)
        assert found.roughness == pytest.approx(10.0, rel=1e-4)


def test_known_refractive_index(incidence):
    es = dichromatic(incidence, 0.0, 6000.0, 10.0, n=1.6)
    with_n = fit_specular(np.minimum(es, 0.5 * es.max()), incidence, fresnel=1.6)
    assert with_n.specular_reflectance == pytest.approx(6000.0, rel=1e-6)
    assert with_n.roughness == pytest.approx(10.0, rel=1e-6)
    assert np.isnan(with_n.refractive_index)  # a given n is not an estimate
    constant_f = fit_specular(es, incidence)
    assert constant_f.roughness > 10.0  # F rising with θ widens the lobe


def test_noise_sd_excludes_near_maximum(incidence):
    es = torrance_sparrow(incidence / 2, 255.0, 10.0)
    res = fit_specular(np.minimum(es, 200.0), incidence, noise_sd=1.0)
    assert res.specular_reflectance == pytest.approx(255.0, rel=1e-9)


def test_statuses(incidence):
    good = torrance_sparrow(incidence / 2, 255.0, 10.0)
    rising = np.where(np.abs(incidence) < 90, 1.0 + np.abs(incidence), 0.0)
    narrow = np.zeros(241)
    narrow[119:122] = [1.0, 2.0, 1.0]
    batch = np.stack([good, np.zeros(241), narrow, rising, good])
    sat = np.zeros(batch.shape, bool)
    sat[4] = True
    res = fit_specular(batch, incidence, saturated=sat)
    assert res.status.tolist() == [
        FitStatus.OK,
        FitStatus.NO_SPECULAR,
        FitStatus.TOO_FEW_SAMPLES,
        FitStatus.NONNEGATIVE_SLOPE,
        FitStatus.TOO_FEW_SAMPLES,
    ]
    assert np.isfinite(res.specular_reflectance[0]) and np.isnan(res.specular_reflectance[1:]).all()
    assert np.isnan(res.roughness[1:]).all()


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(method="lm"), "method"),
        (dict(fresnel="guess"), "fresnel"),
        (dict(fresnel=-1.0), "above 1"),
        (dict(fresnel=True), "fresnel"),
        (dict(fresnel=1.0), "above 1"),
        (dict(specular=np.zeros((0, 241))), "no curves"),
        (dict(noise_sd=-1.0), "non-negative"),
        (dict(noise_sd=np.ones(3)), "noise_sd"),
        (dict(floor=2.0), "floor"),
        (dict(specular=np.full(241, np.inf)), "finite"),
    ],
)
def test_bad_input(incidence, kwargs, message):
    args = dict(specular=np.ones(241))
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        fit_specular(args.pop("specular"), incidence, **args)


def test_per_curve_noise_sd_broadcasts(incidence, rng):
    batch = curves(rd=0.0, rs=255.0, size=(2, 3), noise=0.05, seed=rng)
    res = fit_specular(batch.reflection, incidence, noise_sd=batch.noise_sd)
    one = fit_specular(batch.reflection[1, 1], incidence, noise_sd=batch.noise_sd[1, 1])
    assert res.specular_reflectance[1, 1] == one.specular_reflectance


@settings(max_examples=40, deadline=None)
@given(rs=st.floats(1.0, 1e4), sigma=st.floats(2.0, 25.0), tilt=st.floats(-20, 20), level=st.floats(0, 0.9))
def test_property_noiseless_recovery(rs, sigma, tilt, level):
    inc = DISSERTATION_INCIDENCE
    es = dichromatic(inc, 0.0, rs, sigma, normal_tilt=tilt)
    ceiling = (1 - level) * es.max()
    res = fit_specular(np.minimum(es, ceiling), inc, saturated=es >= ceiling, normal_tilt=tilt)
    if res.status == FitStatus.OK:
        assert res.specular_reflectance == pytest.approx(rs, rel=1e-6)
        assert res.roughness == pytest.approx(sigma, rel=1e-6)
    else:  # only a lobe too narrow for three samples above the floor may fail
        assert res.status == FitStatus.TOO_FEW_SAMPLES


def test_failed_separations_flow_through_the_specular_fit(incidence):
    """A curve the separation could not handle (NaN throughout) gets a status, not an error."""
    good = dichromatic(incidence, 100.0, 155.0, 10.0)
    batch = np.stack([good, good, good])
    sat = np.zeros(batch.shape, bool)
    sat[1] = True
    sep = separate(batch, incidence, saturated=sat, normal_tilt=0.0)
    res = fit_specular(sep.specular, incidence, saturated=sat)
    assert res.status.tolist() == [FitStatus.OK, FitStatus.INVALID_INPUT, FitStatus.OK]
    assert res.specular_reflectance[0] == res.specular_reflectance[2] == pytest.approx(155.0, rel=1e-4)
    partly = sep.specular.copy()
    partly[0, 5] = np.nan
    with pytest.raises(InputError, match="finite"):
        fit_specular(partly, incidence)
