"""dichroma.estimate on synthetic measurements (SPEC §4–§6 over a Dataset, §9 files).

Every number is checked against the synthetic truth of ``dichroma.synthetic.measurements.measurement``
or against an independent computation through the public kernel API
(``dichroma.separate`` + ``dichroma.fit_specular``).
"""

import sys

import numpy as np
import pytest
import xarray as xr
from tests.estimate_data import (
    PER_WAVELENGTH,
    PER_WAVELENGTH_SD,
    POINT,
    POINT_SD,
    RS_FRESNEL,
    SHAPE,
    TILTS,
    WAVELENGTHS,
    rel,
    synth,
)

import dichroma
from dichroma import FitStatus
from dichroma.models.reflection import dichromatic
from dichroma.synthetic.measurements import measurement


@pytest.fixture(scope="module")
def clean():
    return synth(normal_tilt=TILTS)


@pytest.fixture(scope="module")
def clean_params(clean):
    return dichroma.estimate(clean[0])


# --------------------------------------------------------------------------- recovery of the truth


@pytest.mark.parametrize("threshold", ["mean", "half", "max"])
@pytest.mark.parametrize("tilt", ["given", "absent"])
@pytest.mark.parametrize(
    "saturation, options, rtol_specular",
    [
        (None, {}, 1e-4),
        (0.3, {}, 1e-4),
        # At level 0.6 the clipped specular component peaks only ~2 above Ed, so the
        # floor 0.01·max(Es) of SPEC §5.2 lets in tail samples where the separation's
        # leftover (Rd to tol = 1e-6) is ~1 % of Es: Rs comes out ~5e-4 off at the
        # default tol. A tighter tol removes that leftover.
        (0.6, {"tol": 1e-10, "max_iter": 1000}, 1e-4),
        (0.6, {}, 1e-3),
    ],
)
def test_noiseless_recovers_truth(threshold, tilt, saturation, options, rtol_specular):
    meas, truth = synth(normal_tilt=TILTS if tilt == "given" else 0.0, saturation=saturation)
    if tilt == "absent":
        meas = meas.drop_vars("normal_tilt")
    if saturation is not None:
        assert meas["saturated"].any()
    params = dichroma.estimate(meas, threshold=threshold, **options)
    assert (params["status"] == FitStatus.OK).all()
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 1e-5
    for name in POINT:
        assert rel(params[name], truth[name]).max() < rtol_specular, name
    # the per-wavelength Rs and σ too: a dielectric's are the same at every λ
    spec = params["specular_reflectance"] / truth["specular_reflectance_point"]
    assert np.abs(spec - 1).max() < rtol_specular


@pytest.mark.parametrize("saturation", [None, 0.3])
def test_noiseless_fresnel_estimate_recovers_index(saturation):
    # Specular-only curves as in the dissertation's Table 6.3. floor=0.1: at the
    # default floor 0.01 the separation fits an Rd of ~6e-4 to the far tails of
    # the lobe, whose removal moves the grid minimum one step (n = 1.501).
    meas, truth = synth(rd=0.0, rs=RS_FRESNEL, n=1.5, saturation=saturation)
    params = dichroma.estimate(meas, fresnel="estimate", floor=0.1)
    assert (params["status"] == FitStatus.OK).all()
    np.testing.assert_array_equal(params["refractive_index"], 1.5)
    interval = params["refractive_index_interval"]
    assert interval.dims == ("line", "pixel", "wavelength", "bound")
    assert list(interval["bound"].values) == ["low", "high"]
    assert (interval.sel(bound="low") <= 1.5).all() and (interval.sel(bound="high") >= 1.5).all()
    assert rel(params["specular_reflectance_point"], RS_FRESNEL).max() < 1e-4
    assert rel(params["roughness_point"], truth["roughness_point"]).max() < 1e-4


def test_noiseless_fresnel_interval_covers_truth_at_defaults():
    # Noiseless Rd=100, Rs=155, n=1.5 at default options gives n = 1.505: the separation
    # leaves Rd exact only to its tolerance. The interval used to collapse to that one
    # point (its width scaled with SSD_min ≈ 0); the log-noise floor keeps it honest.
    meas, _ = synth(rd=100.0, rs=155.0, n=1.5)
    params = dichroma.estimate(meas, fresnel="estimate")
    assert (np.abs(params["refractive_index"] - 1.5) > 1e-3).any()  # still biased...
    interval = params["refractive_index_interval"]
    assert (interval.sel(bound="low") <= 1.5).all() and (interval.sel(bound="high") >= 1.5).all()  # ...but says so
    assert (interval.sel(bound="high") - interval.sel(bound="low")).max() < 0.05  # and is not vacuous


def test_known_fresnel_index_recovers_rs():
    meas, truth = synth(rs=1000.0, n=1.5)
    params = dichroma.estimate(meas, fresnel=1.5)
    assert (params["status"] == FitStatus.OK).all()
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 1e-5
    assert rel(params["specular_reflectance_point"], 1000.0).max() < 1e-4
    assert rel(params["roughness_point"], 10.0).max() < 1e-4
    assert params["refractive_index"].isnull().all()  # a given n is not an estimate
    assert "refractive_index_interval" not in params
    assert params.attrs["fresnel"] == "1.5"


@pytest.mark.xfail(
    reason="SPEC §1 remedy without a normal_tilt: separation.py now estimates tau = theta_peak/2 from the peak "
    "of E, but the peak of Ed + Es lies at 19.5 deg, not 2*tau = 20 deg (the diffuse slope pulls it), so "
    "tau_hat = 9.75; the 0.25 deg error at the grazing samples starts the downward slide of the SPEC §4 "
    "iteration (see test_mild_noise_does_not_collapse_rd): Rd = 75.5 instead of 100, NOT_CONVERGED",
    strict=True,
)
def test_tilted_without_coordinate_uses_estimated_tilt():
    meas, truth = synth(normal_tilt=TILTS)
    params = dichroma.estimate(meas.drop_vars("normal_tilt"))
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 1e-3


def test_the_parameters_record_the_tilt_each_fit_used():
    """Given tilts come back as given; estimated ones are those of dichroma.fit on the same curves."""
    meas, _ = synth(normal_tilt=TILTS, rs=40.0, sigma=12.0)
    given = dichroma.estimate(meas)
    expected = np.broadcast_to(TILTS[None, :, None], given["fitted_normal_tilt"].shape)
    np.testing.assert_array_equal(given["fitted_normal_tilt"].values, expected)
    assert given["fitted_normal_tilt"].attrs["units"] == "degree"
    untilted = meas.drop_vars("normal_tilt")
    estimated = dichroma.estimate(untilted, method="censored")
    refl = untilted["reflection"].transpose("line", "pixel", "wavelength", "incidence").values
    direct = dichroma.fit(
        refl,
        untilted["incidence"].values,
        saturated=untilted["saturated"].transpose("line", "pixel", "wavelength", "incidence").values,
        noise_sd=float(untilted.attrs.get("noise_sd", 0.0)) or None,
        method="censored",
    )
    np.testing.assert_allclose(estimated["fitted_normal_tilt"].values, direct.normal_tilt, rtol=0, atol=1e-12)
    assert np.abs(estimated["fitted_normal_tilt"].values).max() > 1.0  # the tilts were estimated, not 0


# --------------------------------------------------------------------------- output structure (SPEC §9)


def test_output_structure(clean, clean_params):
    meas, _ = clean
    params = clean_params
    assert set(params.data_vars) == set(PER_WAVELENGTH + PER_WAVELENGTH_SD + POINT + POINT_SD)
    for name in PER_WAVELENGTH + PER_WAVELENGTH_SD:
        assert params[name].dims == ("line", "pixel", "wavelength"), name
    for name in POINT + POINT_SD:
        assert params[name].dims == ("line", "pixel"), name
    for name in ("line", "pixel", "wavelength", "normal_tilt"):
        xr.testing.assert_identical(params[name].reset_coords(drop=True), meas[name].reset_coords(drop=True))
    assert "incidence" not in params.dims and "incidence" not in params.coords
    assert np.issubdtype(params["status"].dtype, np.integer)
    assert params["status"].attrs["flag_meanings"] == FitStatus.describe()
    for code in FitStatus:
        assert f"{code.value}: {code.name}" in params["status"].attrs["flag_meanings"]
    assert params["refractive_index"].isnull().all()
    assert params.attrs["method"] == "li2007"
    assert params.attrs["threshold"] == "mean"
    assert params.attrs["fresnel"] == "none"
    assert params.attrs["aggregate"] == "mean"
    assert params.attrs["normal_tilt"] == "given"
    assert params["roughness"].attrs["units"] == "degree"


def test_output_structure_with_fresnel_estimate():
    meas, _ = synth(shape=(1, 2), rd=0.0, rs=RS_FRESNEL, n=1.5)
    params = dichroma.estimate(meas, fresnel="estimate", threshold="half", aggregate="median")
    assert set(params.data_vars) == set(PER_WAVELENGTH + PER_WAVELENGTH_SD + POINT + POINT_SD) | {
        "refractive_index_interval"
    }
    assert params["refractive_index_interval"].dims == ("line", "pixel", "wavelength", "bound")
    assert params.attrs["fresnel"] == "estimate"
    assert params.attrs["threshold"] == "half"
    assert params.attrs["aggregate"] == "median"
    assert np.isfinite(params["refractive_index"]).all()


def test_aggregate_median_is_median_over_wavelengths():
    meas, _ = synth(noise=0.02, seed=11)
    params = dichroma.estimate(meas, aggregate="median")
    for name in ("specular_reflectance", "roughness"):
        np.testing.assert_array_equal(params[f"{name}_point"], np.nanmedian(params[name].values, axis=-1))
    params = dichroma.estimate(meas, aggregate="mean")
    np.testing.assert_allclose(params["roughness_point"], np.nanmean(params["roughness"].values, axis=-1), rtol=1e-14)


# --------------------------------------------------------------------------- dims and shapes


def test_dim_order_does_not_matter(clean, clean_params):
    meas, _ = clean
    shuffled = meas.transpose("incidence", "wavelength", "pixel", "line")
    params = dichroma.estimate(shuffled)
    assert params["diffuse_reflectance"].dims == ("pixel", "line", "wavelength")
    assert params["specular_reflectance_point"].dims == ("pixel", "line")
    xr.testing.assert_identical(params.transpose("line", "pixel", "wavelength", ...), clean_params)


def test_saturated_in_a_different_order_than_reflection():
    meas, _ = synth(normal_tilt=TILTS, saturation=0.3)
    want = dichroma.estimate(meas)
    meas["saturated"] = meas["saturated"].transpose("incidence", "line", "wavelength", "pixel")
    xr.testing.assert_identical(dichroma.estimate(meas), want)


def test_single_point_without_spatial_dims(clean, clean_params):
    meas, truth = clean
    point = meas.isel(line=1, pixel=2)
    assert set(point["reflection"].dims) == {"wavelength", "incidence"}
    params = dichroma.estimate(point)
    assert params["diffuse_reflectance"].dims == ("wavelength",)
    assert params["specular_reflectance_point"].dims == ()
    assert float(params["normal_tilt"]) == TILTS[2]
    xr.testing.assert_identical(params, clean_params.isel(line=1, pixel=2))
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"].isel(line=1, pixel=2)).max() < 1e-5
    assert rel(params["specular_reflectance_point"], 155.0) < 1e-4


@pytest.mark.parametrize("shape", [(1, 3), (2, 1), (1, 1)])
def test_spatial_dim_of_length_one(shape):
    meas, truth = synth(shape=shape, normal_tilt=np.linspace(-10, 10, shape[1]))
    params = dichroma.estimate(meas)
    assert params["diffuse_reflectance"].shape == shape + (WAVELENGTHS.size,)
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 1e-5
    assert rel(params["roughness_point"], truth["roughness_point"]).max() < 1e-4


def test_one_spatial_dim(clean, clean_params):
    meas, _ = clean
    params = dichroma.estimate(meas.isel(line=0))
    assert params["diffuse_reflectance"].dims == ("pixel", "wavelength")
    xr.testing.assert_identical(params, clean_params.isel(line=0))


# --------------------------------------------------------------------------- batch independence


@pytest.mark.parametrize(
    "spoil, code",
    [
        ("zero", FitStatus.NO_DIFFUSE),
        ("saturate", FitStatus.ALL_SATURATED),
    ],
)
@pytest.mark.parametrize("fresnel_option", [None, "estimate"])
def test_bad_curve_does_not_affect_others(spoil, code, fresnel_option):
    meas, _ = synth(normal_tilt=TILTS, noise=0.01, seed=2, rs=1000.0, n=1.5)
    want = dichroma.estimate(meas, fresnel=fresnel_option)
    bad = meas.copy(deep=True)
    where = dict(line=0, pixel=1, wavelength=4)
    if spoil == "zero":
        bad["reflection"][where] = 0.0
    else:
        bad["saturated"][where] = True
    got = dichroma.estimate(bad, fresnel=fresnel_option)

    assert int(got["status"][where]) == code
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "refractive_index", "rmse"):
        assert np.isnan(float(got[name][where])), name
    others = np.ones(got["status"].shape, bool)
    others[0, 1, 4] = False
    assert np.isin(want["status"].values, (FitStatus.OK, FitStatus.NOT_CONVERGED)).all()
    for name in PER_WAVELENGTH:
        np.testing.assert_array_equal(got[name].values[others], want[name].values[others], err_msg=name)
    if fresnel_option == "estimate":
        np.testing.assert_array_equal(
            got["refractive_index_interval"].values[others], want["refractive_index_interval"].values[others]
        )
    # Point aggregates: unchanged elsewhere; at the spoiled point, the mean over the other wavelengths.
    for name in POINT:
        mask = np.ones(SHAPE, bool)
        mask[0, 1] = False
        np.testing.assert_array_equal(got[name].values[mask], want[name].values[mask])
        per_wl = want[name.removesuffix("_point")].values[0, 1]
        np.testing.assert_allclose(float(got[name][0, 1]), np.delete(per_wl, 4).mean(), rtol=1e-13)


def test_bad_curve_matches_estimate_without_it():
    """Dropping the spoiled wavelength altogether gives the same numbers for the rest."""
    meas, _ = synth(normal_tilt=TILTS, noise=0.01, seed=4)
    bad = meas.copy(deep=True)
    bad["reflection"][dict(wavelength=2)] = 0.0
    got = dichroma.estimate(bad)
    want = dichroma.estimate(meas.drop_isel(wavelength=2))
    assert (got["status"].isel(wavelength=2) == FitStatus.NO_DIFFUSE).all()
    for name in PER_WAVELENGTH:
        np.testing.assert_array_equal(got[name].drop_isel(wavelength=2).values, want[name].values, err_msg=name)
    for name in POINT:
        np.testing.assert_allclose(got[name].values, want[name].values, rtol=1e-13)


# --------------------------------------------------------------------------- rmse


def test_rmse_is_zero_for_noiseless_data(clean_params):
    peak = 100.0 + 155.0
    # Limited by the separation's stopping rule (Rd to tol = 1e-6): ~2e-6 of the peak.
    assert (clean_params["rmse"] / peak).max() < 1e-5


def test_rmse_is_zero_for_noiseless_data_at_tight_tol(clean):
    params = dichroma.estimate(clean[0], tol=1e-10, max_iter=1000)
    assert (params["rmse"] / (100.0 + 155.0)).max() < 1e-6


def _model_rmse(meas, params):
    """Independent RMS of reflection minus the full model, over lit unsaturated samples (τ given)."""
    inc = meas["incidence"].values
    tilt = meas["normal_tilt"].values[..., None]
    model = dichromatic(
        inc,
        params["diffuse_reflectance"].values,
        params["specular_reflectance"].values,
        params["roughness"].values,
        normal_tilt=tilt,
    )
    lit = np.abs(inc - tilt[..., None]) < 90
    mask = lit & ~meas["saturated"].values
    sq = np.where(mask, (meas["reflection"].values.astype(float) - model) ** 2, 0.0)
    return np.sqrt(sq.sum(-1) / mask.sum(-1))


@pytest.mark.parametrize("saturation", [None, 0.3])
def test_rmse_grows_with_noise(saturation):
    medians = []
    for noise in (0.0, 0.005, 0.01, 0.02, 0.04):
        meas, _ = synth(normal_tilt=TILTS, noise=noise, seed=7, saturation=saturation)
        params = dichroma.estimate(meas)
        np.testing.assert_allclose(params["rmse"], _model_rmse(meas, params), rtol=1e-9, atol=1e-9)
        # the median: a few curves collapse under noise (see test_mild_noise_does_not_collapse_rd)
        medians.append(float(params["rmse"].median()))
        if noise:  # a model fitted in the log domain cannot beat the noise it is scored against
            assert medians[-1] > 0.8 * float(meas["noise_sd"].mean())
    assert medians == sorted(medians) and medians[0] < 1e-3 * medians[1]


@pytest.mark.xfail(
    reason="SPEC §4 iteration (separation.py separate_curves; the loop reference agrees): at ±0.5 % noise one "
    "low grazing sample makes Rd_1 a little low, Ed < E over the lobe widens the removed run, and the replaced "
    "samples (ratio Rd_(k-1)) plus the outlier drag every next Rd lower; Rd slides geometrically (97, 93, 86, "
    "71, 39, 20 at iterations 2, 5, 10, 20, 50, 100) and is reported at the cap: ~17 % of the dissertation's "
    "own curves end with Rd < 50 (status NOT_CONVERGED; occasionally OK, e.g. Rd = 7.8 at ±2 % noise)",
    strict=True,
)
def test_mild_noise_does_not_collapse_rd():
    meas, truth = measurement(shape=(4, 5), wavelengths=np.arange(400.0, 701.0, 20.0), noise=0.005, seed=1)
    params = dichroma.estimate(meas)
    assert rel(params["diffuse_reflectance"], truth["diffuse_reflectance"]).max() < 0.1


# --------------------------------------------------------------------------- dask and progress


def test_dask_chunks_give_identical_result(clean, clean_params):
    meas, _ = clean
    lazy = dichroma.estimate(meas.chunk({"line": 1}))
    assert lazy["diffuse_reflectance"].chunks is not None
    xr.testing.assert_identical(lazy.compute(), clean_params)


def test_dask_chunks_give_identical_result_with_fresnel_estimate():
    meas, _ = synth(shape=(2, 2), normal_tilt=[-5.0, 5.0], rd=0.0, rs=RS_FRESNEL, n=1.5, noise=0.01, seed=3)
    want = dichroma.estimate(meas, fresnel="estimate")
    got = dichroma.estimate(meas.chunk({"line": 1}), fresnel="estimate").compute()
    xr.testing.assert_identical(got, want)
    # chunks along wavelength: whole spectra are gathered into each chunk, so identical too
    got = dichroma.estimate(meas.chunk({"wavelength": 2}), fresnel="estimate").compute()
    xr.testing.assert_identical(got, want)


def test_float32_scans_reach_the_fused_kernel_as_float32(monkeypatch):
    """No float64 copy of a float32 block on the way to the fused kernel, and the same
    parameters as for the scan in float64."""
    from dichroma.kernels import li2007 as li2007_kernel

    meas, _ = measurement(shape=(3, 4), wavelengths=np.arange(400.0, 701.0, 100.0), noise=0.02, seed=5)
    meas32 = meas.assign(reflection=meas["reflection"].astype(np.float32))
    real, seen = li2007_kernel.li2007_curves, []

    def recording(values, *args):
        seen.append(values.dtype)
        return real(values, *args)

    monkeypatch.setattr(li2007_kernel, "li2007_curves", recording)
    got = dichroma.estimate(meas32)
    assert seen and all(dtype == np.float32 for dtype in seen)
    want = dichroma.estimate(meas32.assign(reflection=meas32["reflection"].astype(float)))
    assert seen[-1] == np.float64
    xr.testing.assert_identical(got, want)


@pytest.mark.parametrize("method", ["li2007", "censored"])
def test_progress_counts_sum_to_curves(method, monkeypatch):
    # dichroma.estimate is also the name of the function; the module is in sys.modules
    monkeypatch.setattr(sys.modules["dichroma.estimate"], "FUSED_BLOCK", 1024)  # smaller calls of the fused kernel
    meas, _ = measurement(shape=(10, 7), wavelengths=np.arange(400.0, 701.0, 10.0))  # 2170 curves > one block
    calls = []
    dichroma.estimate(meas, progress=calls.append, method=method)
    assert sum(calls) == 10 * 7 * 31
    assert len(calls) >= 2


def test_progress_with_dask(clean):
    meas, _ = clean
    calls = []
    dichroma.estimate(meas.chunk({"line": 1}), progress=calls.append).compute()
    assert sum(calls) == SHAPE[0] * SHAPE[1] * WAVELENGTHS.size


def test_the_parameters_say_whether_poor_fit_was_tested():
    """POOR_FIT needs the noise given (SPEC §11): with the measurement's noise_sd the censored fit
    tests each chi2; without one it measures the noise (a chi2, no test); li2007 has no chi2."""
    meas, _ = measurement(
        shape=(1, 2), noise=0.02, noise_model="gaussian", seed=3, wavelengths=np.array([500.0, 600.0])
    )
    assert (meas["noise_sd"] > 0).all()
    given = dichroma.estimate(meas, method="censored")
    measured = dichroma.estimate(meas.drop_vars("noise_sd"), method="censored")
    assert given.attrs["poor_fit_tested"] == 1 and measured.attrs["poor_fit_tested"] == 0
    assert np.isfinite(measured["chi2"]).all()  # the chi2 against the noise the fit measured
    assert dichroma.estimate(meas).attrs["poor_fit_tested"] == 0
