"""dichroma.estimate on bad input (one InputError naming what is wrong) and with the
measurement's noise_sd given in its several forms (SPEC §3.1, §9)."""

import numpy as np
import pytest
import xarray as xr
from tests.estimate_data import (
    SHAPE,
    TILTS,
    WAVELENGTHS,
    rel,
    synth,
)

import dichroma
from dichroma import FitStatus, InputError

# --------------------------------------------------------------------------- bad input


def _meas():
    return synth(shape=(2, 2), normal_tilt=0.0)[0]


@pytest.mark.parametrize(
    "spoil, match",
    [
        (lambda m: m.drop_vars("reflection"), "reflection"),
        (lambda m: m.rename({"reflection": "signal"}), "no variable 'reflection'"),
        (lambda m: m.drop_vars("incidence"), "missing coordinate 'incidence'"),
        (lambda m: m.drop_vars("wavelength"), "missing coordinate 'wavelength'"),
        (lambda m: m.rename({"incidence": "angle"}), "must have the dim 'incidence'"),
        (lambda m: m.assign_coords(incidence=m["incidence"].values[::-1]), "incidence.*strictly increasing"),
        (
            lambda m: m.assign_coords(incidence=np.r_[m["incidence"].values[:5], m["incidence"].values[4:-1]]),
            r"incidence.*strictly increasing.*position 5",
        ),  # a repeated light position
        (lambda m: m.assign_coords(incidence=m["incidence"].values * 10), "degrees"),
        (lambda m: m.assign_coords(wavelength=m["wavelength"].values[::-1]), "wavelength.*strictly increasing"),
        (lambda m: m.assign(saturated=m["saturated"].astype(int)), "'saturated' must be boolean"),
        (lambda m: m.assign(saturated=m["saturated"].isel(incidence=0)), "'saturated' must have the dims"),
        (lambda m: m.assign(reflection=m["reflection"].astype(int)), "floating point"),
        (lambda m: m.assign(normal_tilt=m["reflection"].isel(incidence=0, drop=True) * 0), "normal_tilt"),
        (lambda m: m.drop_vars("noise_sd").assign_attrs(noise_sd=-1.0), "noise_sd"),
    ],
)
def test_bad_measurement_raises_input_error(spoil, match):
    with pytest.raises(InputError, match=match):
        dichroma.estimate(spoil(_meas()))


def test_not_a_dataset():
    with pytest.raises(InputError, match="xarray.Dataset"):
        dichroma.estimate(_meas()["reflection"])


@pytest.mark.parametrize("method", ["li2007", "censored"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_a_curve_not_finite_is_invalid_and_the_others_as_without_it(method, bad):
    """A NaN or ±inf sample makes its curve INVALID_INPUT with NaN parameters; every
    other curve is estimated as it is when that curve is fine, in whatever dim order."""
    meas = _meas()
    where = dict(line=1, pixel=0, wavelength=3, incidence=17)
    clean = dichroma.estimate(meas, method=method)
    meas["reflection"][where] = bad
    for ds in (meas, meas.transpose("incidence", "pixel", "wavelength", "line")):
        params = dichroma.estimate(ds, method=method).transpose(*clean["diffuse_reflectance"].dims, ...)
        curve = dict(line=1, pixel=0, wavelength=3)
        assert int(params["status"][curve]) == FitStatus.INVALID_INPUT
        assert int(params["iterations"][curve]) == 0
        for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "rmse", "diffuse_reflectance_sd"):
            assert np.isnan(float(params[name][curve])), name
        others = params["status"] != FitStatus.INVALID_INPUT
        assert int(others.sum()) == others.size - 1
        for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "rmse", "status"):
            np.testing.assert_array_equal(params[name].where(others), clean[name].where(others), err_msg=name)
        # the point values of that pixel are taken over its other wavelengths
        valid = np.isfinite(clean["specular_reflectance"][dict(line=1, pixel=0)]).values
        valid[3] = False
        np.testing.assert_allclose(
            float(params["roughness_point"][dict(line=1, pixel=0)]),
            clean["roughness"][dict(line=1, pixel=0)].values[valid].mean(),
            rtol=1e-12,
        )


def test_a_joint_fit_leaves_a_band_not_finite_out_and_fits_the_others():
    """Issue 18, item 7: the band is INVALID_INPUT alone, the point is fitted on its other
    bands exactly as without that band, the other points as without the NaN; a point with
    no band left is INVALID_INPUT throughout."""
    meas = _meas()
    clean = dichroma.estimate(meas, method="censored", joint=True)
    meas["reflection"][dict(line=0, pixel=1, wavelength=0, incidence=0)] = np.nan
    meas["reflection"][dict(line=1, pixel=1)] = np.nan
    params = dichroma.estimate(meas, method="censored", joint=True)
    point = dict(line=0, pixel=1)
    status = params["status"][point].values
    assert status[0] == FitStatus.INVALID_INPUT and (status[1:] != FitStatus.INVALID_INPUT).all()
    rd = params["diffuse_reflectance"][point].values
    assert np.isnan(rd[0]) and np.isfinite(rd[1:]).all()
    assert np.isnan(params["diffuse_reflectance_sd"][point][0]) and np.isnan(params["specular_reflectance"][point][0])
    assert np.isfinite(float(params["roughness_point"][point]))
    without = dichroma.estimate(meas.isel(wavelength=slice(1, None)), method="censored", joint=True)
    names = ("diffuse_reflectance", "diffuse_reflectance_sd", "specular_reflectance", "roughness", "rmse", "status")
    for name in names:
        np.testing.assert_array_equal(params[name][point][1:], without[name][point], err_msg=name)
    lost = dict(line=1, pixel=1)
    assert (params["status"][lost] == FitStatus.INVALID_INPUT).all()
    assert np.isnan(float(params["roughness_point"][lost]))
    others = np.ones((2, 2), bool)
    others[0, 1] = others[1, 1] = False
    for name in ("diffuse_reflectance", "roughness", "rmse", "status", "chi2"):
        np.testing.assert_array_equal(params[name].values[others], clean[name].values[others], err_msg=name)


def test_a_measurement_of_nothing_but_nan_is_all_invalid():
    meas = _meas()
    meas["reflection"][:] = np.nan
    params = dichroma.estimate(meas)
    assert (params["status"] == FitStatus.INVALID_INPUT).all()
    assert np.isnan(params["diffuse_reflectance"]).all() and np.isnan(params["roughness_point"]).all()
    np.testing.assert_array_equal(params["normal_tilt"], 0.0)  # the given tilt stays


@pytest.mark.parametrize(
    "options, match",
    [
        (dict(threshold="foo"), r"threshold must be one of 'mean', 'half', 'max'; got 'foo'"),
        (dict(fresnel="foo"), r"fresnel.*'foo'"),
        (dict(fresnel=-1.5), r"fresnel.*above 1"),
        (dict(fresnel=float("nan")), r"fresnel"),
        (dict(aggregate="foo"), r"aggregate must be one of 'mean', 'median'; got 'foo'"),
        (dict(method="foo"), r"method.*'li2007'.*'foo'"),
        (dict(floor=1.5), r"floor"),
        (dict(tol=0.0), r"tol"),
        (dict(max_iter=1), r"max_iter"),
    ],
)
def test_bad_options_raise_input_error(options, match):
    with pytest.raises(InputError, match=match):
        dichroma.estimate(_meas(), **options)


def test_input_error_is_a_value_error():
    with pytest.raises(ValueError):
        dichroma.estimate(_meas(), threshold="foo")


def test_non_numeric_noise_sd_attribute_raises_input_error():
    meas = _meas().drop_vars("noise_sd").assign_attrs(noise_sd="abc")
    with pytest.raises(InputError, match="noise_sd"):
        dichroma.estimate(meas)


@pytest.mark.parametrize("value", [-1.0, np.nan])
def test_bad_noise_sd_variable_raises_input_error(value):
    meas = _meas()
    meas["noise_sd"][dict(wavelength=0)] = value
    with pytest.raises(InputError, match="noise_sd"):
        dichroma.estimate(meas)


@pytest.mark.parametrize("tilt", [95.0, -90.0, np.nan])
def test_normal_tilt_outside_the_hemisphere_raises_input_error(tilt):
    # |τ| ≥ 90°: the camera would see the back of the surface (log cos τ of SPEC §5.4 undefined)
    meas = _meas()
    meas["normal_tilt"][dict(line=0, pixel=1)] = tilt
    with pytest.raises(InputError, match="normal_tilt"):
        dichroma.estimate(meas)


# --------------------------------------------------------------------------- noise_sd


def _kernel_path(meas, noise_sd):
    """The same curves through the public kernels: separate, then fit_specular."""
    inc = meas["incidence"].values
    refl = meas["reflection"].transpose("line", "pixel", "wavelength", "incidence").values
    sat = meas["saturated"].transpose("line", "pixel", "wavelength", "incidence").values
    tilt = np.broadcast_to(meas["normal_tilt"].values[..., None], refl.shape[:-1])
    sep = dichroma.separate(refl, inc, saturated=sat, normal_tilt=tilt)
    spec = dichroma.fit_specular(
        sep.specular, inc, saturated=sat, noise_sd=np.broadcast_to(noise_sd, tilt.shape), normal_tilt=tilt
    )
    return sep, spec


@pytest.fixture(scope="module")
def noisy():
    meas, truth = synth(normal_tilt=TILTS, noise=0.03, seed=5, saturation=0.3)
    assert meas["noise_sd"].dims == ("wavelength",) and (meas["noise_sd"] > 0).all()
    return meas


def _assert_same(params, sep, spec):
    # estimate runs the compiled li2007 kernel; the NumPy kernels are its reference
    np.testing.assert_allclose(params["diffuse_reflectance"].values, sep.diffuse_reflectance, rtol=1e-12)
    np.testing.assert_array_equal(params["iterations"].values, sep.iterations)
    np.testing.assert_allclose(params["specular_reflectance"].values, spec.specular_reflectance, rtol=1e-12)
    np.testing.assert_allclose(params["roughness"].values, spec.roughness, rtol=1e-12)
    separated = np.isin(sep.status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    status = np.where(separated & (spec.status != FitStatus.OK), spec.status, sep.status)
    np.testing.assert_array_equal(params["status"].values, status)


def test_noise_sd_variable_is_used(noisy):
    params = dichroma.estimate(noisy)
    sep, spec = _kernel_path(noisy, noisy["noise_sd"].values)
    _assert_same(params, sep, spec)
    # ... and it matters: without it the exclusion rule picks other samples
    _, spec0 = _kernel_path(noisy, 0.0)
    assert not np.array_equal(spec0.specular_reflectance, spec.specular_reflectance, equal_nan=True)


def test_noise_sd_zero_variable_matches_kernels_with_zero(noisy):
    params = dichroma.estimate(noisy.assign(noise_sd=noisy["noise_sd"] * 0))
    _assert_same(params, *_kernel_path(noisy, 0.0))


def test_noise_sd_attribute_is_used(noisy):
    meas = noisy.drop_vars("noise_sd").assign_attrs(noise_sd=2.5)
    params = dichroma.estimate(meas)
    _assert_same(params, *_kernel_path(noisy, 2.5))


def test_noise_sd_per_point_and_wavelength(noisy):
    sd = xr.DataArray(
        np.random.default_rng(1).uniform(0.5, 4.0, SHAPE + (WAVELENGTHS.size,)), dims=("line", "pixel", "wavelength")
    )
    params = dichroma.estimate(noisy.assign(noise_sd=sd))
    _assert_same(params, *_kernel_path(noisy, sd.values))


def test_measurement_without_saturated_variable():
    meas, truth = synth()
    params = dichroma.estimate(meas.drop_vars("saturated"))
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 1e-5
    assert (params["status"] == FitStatus.OK).all()
    assert params.attrs["saturated"].startswith("none flagged")


@pytest.mark.parametrize("method", ["li2007", "censored"])
def test_without_flags_a_flat_top_is_saturated(method):
    """Without ``saturated``, the estimate takes each curve's flat top (two or more equal
    maxima) as saturated, as dichroma.fit does: the same numbers as with those flags."""
    from dichroma.fitting.api import plateau_mask

    meas, _ = synth(saturation=0.3, normal_tilt=0.0)
    flat = plateau_mask(meas["reflection"].values)
    assert flat.any()
    without = dichroma.estimate(meas.drop_vars("saturated"), method=method)
    given = dichroma.estimate(meas.assign(saturated=(meas["reflection"].dims, flat)), method=method)
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "status", "rmse"):
        np.testing.assert_array_equal(without[name], given[name], err_msg=name)
