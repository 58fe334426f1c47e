"""Separation and Rd (SPEC §4)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dichroma import FitStatus, InputError, separate
from dichroma.models.reflection import dichromatic, lambert
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE, curves

# every test runs on the compiled kernels and on the NumPy references (conftest.backend)
pytestmark = pytest.mark.usefixtures("backend")


@pytest.mark.parametrize("threshold, iterations", [("mean", 11), ("half", 7), ("max", 30)])
def test_noiseless_symmetric_recovers_rd(incidence, threshold, iterations):
    e = dichromatic(incidence, 100.0, 155.0, 10.0)
    res = separate(e, incidence, threshold=threshold)
    assert res.diffuse_reflectance == pytest.approx(100.0, rel=1e-5)
    assert res.converged and res.status == FitStatus.OK
    assert abs(int(res.iterations) - iterations) <= 2  # SPEC §4.5: about 11, 7 and 30


@pytest.mark.parametrize("threshold", ["mean", "half", "max"])
@pytest.mark.parametrize("tilt", [-15.0, 10.0, 25.0])
def test_noiseless_tilted_given_tilt_recovers_rd(incidence, threshold, tilt):
    e = dichromatic(incidence, 100.0, 155.0, 10.0, normal_tilt=tilt)
    res = separate(e, incidence, threshold=threshold, normal_tilt=tilt)
    assert res.diffuse_reflectance == pytest.approx(100.0, rel=1e-5)


def test_components_add_up_and_are_zero_outside_the_runs(incidence):
    e = dichromatic(incidence, 80.0, 200.0, 8.0)
    res = separate(e, incidence)
    removed = res.specular != 0
    np.testing.assert_allclose(res.diffuse[removed] + res.specular[removed], e[removed])
    np.testing.assert_allclose(res.diffuse, lambert(incidence, res.diffuse_reflectance))
    assert removed[120] and not removed[0] and not removed[-1]
    # the specular component is the lobe: close to Rs·exp(−(α/σ)²) where it is large
    lobe = 200.0 * np.exp(-((incidence / 2 / 8.0) ** 2))
    np.testing.assert_allclose(res.specular[lobe > 2], lobe[lobe > 2], rtol=1e-3)


def test_pure_lambertian_is_exact_in_two_iterations(incidence):
    res = separate(lambert(incidence, 42.0), incidence, threshold="mean")
    assert res.diffuse_reflectance == pytest.approx(42.0, rel=1e-13)
    assert res.iterations == 2


def test_saturated_samples_are_never_candidates(incidence):
    e = dichromatic(incidence, 100.0, 155.0, 10.0)
    ceiling = 150.0
    sat = e >= ceiling
    res = separate(np.minimum(e, ceiling), incidence, saturated=sat, threshold="max")
    assert res.diffuse_reflectance == pytest.approx(100.0, rel=1e-5)


def test_batch_shapes_and_independence(incidence, rng):
    batch = curves(size=(3, 4), noise=0.05, seed=rng)
    res = separate(batch.reflection, incidence)
    assert res.diffuse_reflectance.shape == (3, 4)
    assert res.specular.shape == (3, 4, 241)
    one = separate(batch.reflection[1, 2], incidence)
    assert one.diffuse_reflectance == res.diffuse_reflectance[1, 2]
    np.testing.assert_array_equal(one.specular, res.specular[1, 2])


def test_noise_biases_rd_low(incidence):
    """SPEC §7: li2007 recovers Rd about 2 % low at ±5 % noise (mean threshold)."""
    batch = curves(size=400, noise=0.05, seed=1)
    rd = separate(batch.reflection, incidence).diffuse_reflectance
    assert -3.5 < 100 * (np.median(rd) / 100 - 1) < -1.0


def test_failures_get_status_and_nan(incidence):
    e = np.stack(
        [
            dichromatic(incidence, 100.0, 155.0, 10.0),
            np.zeros(241),  # no positive sample: no diffuse candidate
            dichromatic(incidence, 100.0, 155.0, 10.0),
        ]
    )
    sat = np.zeros_like(e, dtype=bool)
    sat[2] = True
    res = separate(e, incidence, saturated=sat)
    assert res.status.tolist() == [FitStatus.OK, FitStatus.NO_DIFFUSE, FitStatus.ALL_SATURATED]
    assert np.isfinite(res.diffuse_reflectance[0]) and np.isnan(res.diffuse_reflectance[1:]).all()
    assert np.isnan(res.specular[1:]).all()


def test_not_converged_keeps_last_estimate(incidence):
    res = separate(dichromatic(incidence, 100.0, 155.0, 10.0), incidence, threshold="max", max_iter=5)
    assert res.status == FitStatus.NOT_CONVERGED and not res.converged
    assert res.iterations == 5 and np.isfinite(res.diffuse_reflectance)


def test_no_lit_samples(incidence):
    behind = np.linspace(100.0, 170.0, 241)  # the light never reaches the front
    res = separate(np.ones(241), behind, normal_tilt=0.0)
    assert res.status == FitStatus.NO_LIT_SAMPLES


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(reflection=np.ones(10)), "shape"),
        (dict(incidence=np.linspace(90, -90, 241)), "strictly increasing"),
        (dict(reflection=np.full(241, np.nan)), "finite"),
        (dict(threshold="median"), "threshold"),
        (dict(saturated=np.zeros(5, bool)), "saturated"),
        (dict(saturated=np.zeros(241)), "boolean"),
        (dict(normal_tilt=np.zeros(3)), "normal_tilt"),
        (dict(max_iter=1), "max_iter"),
        (dict(tol=-1.0), "tol"),
    ],
)
def test_bad_input_raises_input_error(incidence, kwargs, message):
    args = dict(reflection=np.ones(241), incidence=incidence)
    args.update(kwargs)
    with pytest.raises(InputError, match=message):
        separate(args.pop("reflection"), args.pop("incidence"), **args)


@settings(max_examples=40, deadline=None)
@given(
    rd=st.floats(0.01, 1000),
    rs=st.floats(0.0, 2000),
    sigma=st.floats(2.0, 30.0),
    tilt=st.floats(-30, 30),
    noise=st.floats(0, 0.1),
    seed=st.integers(0, 2**32 - 1),
)
def test_property_rd_positive_and_finite(rd, rs, sigma, tilt, noise, seed):
    incidence = DISSERTATION_INCIDENCE
    c = curves(incidence, rd, rs, sigma, normal_tilt=tilt, noise=noise, seed=seed)
    res = separate(c.reflection, incidence, normal_tilt=tilt)
    if res.status in (FitStatus.OK, FitStatus.NOT_CONVERGED):
        assert res.diffuse_reflectance > 0
        assert np.isfinite(res.specular).all()
        # Noiseless curves whose lobe has died out before the ends of the lit range
        # are exact; broader lobes bias the log-domain fit at grazing angles.
        if noise == 0 and sigma <= 8 and abs(tilt) <= 10 and rs <= 10 * rd:
            assert res.diffuse_reflectance == pytest.approx(rd, rel=1e-4)


def test_mild_noise_drift_and_the_specular_threshold_remedy(incidence):
    """A weakness of the SPEC §4 iteration with t = 0: under mild noise the removed
    run spreads over the diffuse flanks, replaced samples keep re-entering the fit,
    and Rd slides down. Raising t to about twice the noise SD stops the slide."""
    batch = curves(size=300, noise=0.005, seed=1)
    noise_sd = 0.005 * batch.clean.max() / np.sqrt(3)
    plain = separate(batch.reflection, incidence, normal_tilt=0.0).diffuse_reflectance
    guarded = separate(batch.reflection, incidence, normal_tilt=0.0, specular_threshold=2 * noise_sd)
    assert np.mean(plain < 90.0) > 0.1  # the faithful method collapses on a good share of curves
    error = np.abs(guarded.diffuse_reflectance / 100.0 - 1)
    assert error.max() < 0.1 and np.median(error) < 0.01
    assert (guarded.status == FitStatus.OK).all()


def test_tilt_estimated_from_the_peak_when_not_given(incidence):
    symmetric = separate(dichromatic(incidence, 100.0, 155.0, 10.0), incidence)
    assert symmetric.normal_tilt == 0.0 and symmetric.diffuse_reflectance == pytest.approx(100.0, rel=1e-5)
    given = separate(dichromatic(incidence, 100.0, 155.0, 10.0, normal_tilt=10.0), incidence, normal_tilt=10.0)
    assert given.normal_tilt == 10.0
    tilted = separate(dichromatic(incidence, 100.0, 155.0, 10.0, normal_tilt=10.0), incidence)
    # the diffuse slope pulls the peak of E a little towards τ: θpeak = 19.5°, not 2τ = 20°
    assert tilted.normal_tilt == pytest.approx(9.75)
