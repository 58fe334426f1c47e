"""Calibration kernels (SPEC §3) on hand-computable frames."""

from types import SimpleNamespace

import numpy as np
import pytest
import xarray as xr

from dichroma import config, estimate
from dichroma.acquisition.calibration import (
    Bands,
    band_rows,
    calibrate,
    saturated_bands,
    smooth_rows,
    to_bands,
)
from dichroma.acquisition.captures import Captures, _auto_ceiling, photosite_tops
from dichroma.acquisition.envi import read_cube
from dichroma.acquisition.findings import calibration_lines, calibration_notes
from dichroma.acquisition.manifest import read_manifest
from dichroma.acquisition.references import dark_statistics, reflection_scale
from dichroma.acquisition.wavelengths import (
    filter_peak,
    filter_peaks,
    fit_row_wavelengths,
    odd_filter,
    subpixel_peak,
)
from dichroma.synthetic.captures import Sensor, simulate


def test_dark_statistics_mean_and_sd_over_lines_and_files():
    a = np.array([[[10.0, 20.0]], [[12.0, 22.0]]])  # 2 lines, 1 sample, 2 rows
    b = np.array([[[14.0, 24.0]]])
    mean, sd = dark_statistics([a, b])
    np.testing.assert_allclose(mean, [[12.0, 22.0]])
    np.testing.assert_allclose(sd, [[2.0, 2.0]])  # sample SD of 10, 12, 14


def test_white_division_gives_reflection_units():
    dark = np.full((1, 3), 100.0)
    white = np.array([[[1100.0, 600.0, 90.0]], [[1100.0, 600.0, 90.0]]])  # last row darker than dark
    scale, valid = reflection_scale(white, dark, np.array([0.9, 0.9, 0.9]), 60.0)
    np.testing.assert_array_equal(valid, [[True, True, False]])
    raw = np.array([[[600.0, 350.0, 500.0]]])
    # (600 − 100)/(1100 − 100)·0.9·cos 60° = 0.225; (350 − 100)/500·0.45 = 0.225
    np.testing.assert_allclose(((raw - dark) * scale)[0, 0, :2], [0.225, 0.225])
    assert scale[0, 2] == 0.0


def test_values_above_the_white_are_kept():
    dark = np.zeros((1, 1))
    scale, _ = reflection_scale(np.full((1, 1, 1), 1000.0), dark, 1.0, 0.0)
    assert (np.full((1, 1, 1), 3500.0) * scale).item() == pytest.approx(3.5)  # a highlight, not clipped


@pytest.mark.parametrize("centre", [20.0, 20.3, 19.75, 41.1])
def test_subpixel_peak_of_a_gaussian_is_exact(centre):
    rows = np.arange(60.0)
    assert subpixel_peak(1000 * np.exp(-0.5 * ((rows - centre) / 2.2) ** 2)) == pytest.approx(centre, abs=1e-9)


def test_wavelength_fit_recovers_a_line_and_reports_correlation():
    rows = np.array([29.6, 46.2, 80.0, 113.5])
    fit = fit_row_wavelengths(rows, 360.7 + 1.5 * rows, np.full(4, 0.05))
    assert fit.degree == 1 and fit.coefficients.tolist() == [pytest.approx(360.7), pytest.approx(1.5)]
    assert fit.correlation == pytest.approx(1.0) and np.abs(fit.residuals).max() < 1e-9
    assert fit_row_wavelengths(rows, [449.1, 700.0, 500.0, 601.2]).correlation < 0.999


def test_wavelength_fit_rises_to_a_quadratic_only_where_the_residuals_ask():
    """Four filters, peak rows known to 0.05 rows: a bow of 1.4 nm is a quadratic, a line with
    residuals of the peaks' own size stays a line, and three filters cannot show a quadratic."""
    rows = np.array([58.9, 92.8, 160.3, 227.5])
    noise = np.array([0.02, -0.03, 0.01, 0.02])
    bowed = 360.7 + 1.5 * rows + 4.5e-5 * rows**2
    fit = fit_row_wavelengths(rows + noise, bowed, np.full(4, 0.05))
    assert fit.degree == 2 and fit.coefficients[2] == pytest.approx(4.5e-5, rel=0.2)
    assert fit_row_wavelengths(rows + noise, 360.7 + 1.5 * rows, np.full(4, 0.05)).degree == 1
    assert fit_row_wavelengths(rows[:3] + noise[:3], bowed[:3], np.full(3, 0.05)).degree == 1
    assert fit_row_wavelengths(rows, bowed).degree == 1  # uncertainties unknown: the line


def test_the_filter_without_which_the_others_fit_is_named():
    rows = np.array([58.9, 92.8, 160.3, 227.5])
    centres = 360.7 + 1.5 * rows
    centres[2] += 5.0  # 601.2 written 606.2
    assert odd_filter(rows, centres, 2, 0.5) == (2, pytest.approx(0.0, abs=1e-9))
    assert odd_filter(rows[:3], centres[:3], 1, 0.5) == (None, None)  # two left fit any line


def test_binning_averages_the_rows_of_each_band():
    rows_nm = np.array([378.0, 379.5, 381.0, 382.5, 384.0, 385.5])
    inside = band_rows(rows_nm, np.array([380.0, 385.0]), 5.0)
    np.testing.assert_array_equal(inside, [[1, 1, 1, 0, 0, 0], [0, 0, 0, 1, 1, 1]])  # [377.5, 382.5), [382.5, 387.5)
    bands = Bands.of(inside)
    values = np.array([[[1.0, 2.0, 3.0, 10.0, 20.0, 30.0]]])
    valid = np.ones((1, 6), bool)
    np.testing.assert_allclose(to_bands(values, bands.sum(valid.astype(float)), bands), [[[2.0, 20.0]]])
    valid[0, 5] = False  # an invalid white row (its value 0, as the white's scale makes it) leaves the others'
    np.testing.assert_allclose(to_bands(values * valid, bands.sum(valid.astype(float)), bands), [[[2.0, 15.0]]])


def test_bands_with_rows_between_them_and_a_decreasing_map():
    inside = np.zeros((3, 12), bool)
    inside[0, 1:4], inside[1, 4:6], inside[2, 8:12] = True, True, True  # rows 0, 6, 7 in no band
    bands = Bands.of(inside)
    values = np.arange(24.0).reshape(2, 12) ** 2
    np.testing.assert_array_equal(bands.sum(values), np.stack([values[:, 1:4].sum(-1), values[:, 4:6].sum(-1),
                                                               values[:, 8:12].sum(-1)], -1))  # fmt: skip
    np.testing.assert_array_equal(Bands.of(inside[::-1, ::-1]).sum(values[:, ::-1]), bands.sum(values)[:, ::-1])
    inside[1, 7] = True  # a band whose rows are not consecutive
    assert Bands.of(inside) is None


def spec_band_average(values, valid, rows_nm, grid, step):
    """SPEC §3.4 as a loop: the mean of the valid rows whose wavelength lies in each band."""
    out = np.full(values.shape[:-1] + (grid.size,), np.nan)
    for index in np.ndindex(values.shape[:-1]):
        sample = index[-1]
        for w, centre in enumerate(grid):
            rows = [r for r in range(rows_nm.size) if centre - step / 2 <= rows_nm[r] < centre + step / 2]
            rows = [r for r in rows if valid[sample, r]]
            if rows:
                out[index + (w,)] = sum(values[index + (r,)] for r in rows) / len(rows)
    return out


@pytest.mark.parametrize("slope", [1.37, -1.37])
def test_band_averaging_agrees_with_the_spec_loop(slope):
    rng = np.random.default_rng(4)
    rows_nm = 400.0 + slope * np.arange(90) if slope > 0 else 522.0 + slope * np.arange(90)
    grid = np.arange(405.0, 516.0, 5.0)
    valid = rng.random((7, 90)) > 0.1
    valid[3, :] = False  # a pixel without white signal: NaN in every band
    values = np.where(valid, rng.lognormal(0.0, 2.0, (3, 7, 90)), 0.0)  # spans orders of magnitude
    bands = Bands.of(band_rows(rows_nm, grid, 5.0))
    got = to_bands(values, bands.sum(valid.astype(float)), bands)
    np.testing.assert_allclose(got, spec_band_average(values, valid, rows_nm, grid, 5.0), rtol=1e-13)
    assert np.isnan(got[:, 3]).all()


def test_smoothing_is_a_moving_average_over_valid_rows():
    values = np.array([[0.0, 3.0, 6.0, 9.0]])
    valid = np.ones((1, 4), bool)
    np.testing.assert_allclose(smooth_rows(values, valid, 3)[0, 1:3], [3.0, 6.0])
    np.testing.assert_array_equal(smooth_rows(values, valid, 1), values)


def test_a_band_is_saturated_when_any_contributing_count_hit_the_ceiling():
    raw = np.array([[[100, 4095, 100, 100, 100, 100]]])
    bands = Bands.of(np.array([[1, 1, 0, 0, 0, 0], [0, 0, 1, 1, 0, 0], [0, 0, 0, 0, 1, 1]], bool))
    np.testing.assert_array_equal(saturated_bands(raw, 4095, 1, bands), [[[True, False, False]]])
    # a 3-row smoothing window carries row 1's count into row 2, hence into band 1
    np.testing.assert_array_equal(saturated_bands(raw, 4095, 3, bands), [[[True, True, False]]])
    white = np.array([[False, False, True]])  # (samples, W): the bands the white saturates
    np.testing.assert_array_equal(saturated_bands(raw, 4095, 1, bands, white), [[[True, False, True]]])


@pytest.mark.parametrize("spread", [0.0, 0.015])  # one ceiling, or one per photosite
def test_compiled_calibration_equals_the_numpy_reference(tmp_path, spread):
    manifest = simulate(tmp_path / "acq", lines=3, pixels=5, light_step=15.0, sensor=Sensor(full_well_spread=spread))
    with config.kernels("numpy"):
        reference = calibrate(manifest)
    with config.kernels("compiled"):
        compiled = calibrate(manifest, output=tmp_path / "m.zarr", batch=2).load()
    np.testing.assert_array_equal(compiled["reflection"].values, reference["reflection"].values)
    np.testing.assert_array_equal(compiled["saturated"].values, reference["saturated"].values)
    assert compiled["saturated"].values.any()
    assert compiled["reflection"].encoding["chunks"] == (1, 5, compiled.sizes["wavelength"], 13)


def test_a_filter_is_usable_only_with_its_whole_passband_on_the_sensor():
    rows = np.arange(100.0)
    rng = np.random.default_rng(1)
    noise = 1e-3 * rng.standard_normal(rows.size)
    inside = np.exp(-0.5 * ((rows - 40.3) / 3.0) ** 2) + noise
    row, why = filter_peak(inside, 1e-3)
    assert why is None and row == subpixel_peak(inside) and abs(row - 40.3) < 0.05
    row, why = filter_peak(np.exp(-0.5 * ((rows - 104.0) / 3.0) ** 2) + noise, 1e-3)  # centre beyond the last row
    assert row is None and why == "its passband runs off the sensor (peak at row 99 of 0–99)"
    row, why = filter_peak(np.exp(-0.5 * ((rows + 2.0) / 3.0) ** 2) + noise, 1e-3)  # before the first row
    assert row is None and why.startswith("its passband runs off the sensor (peak at row 0 ")
    row, why = filter_peak(noise, 1e-3)  # a blank frame: the largest of 100 noise values is about 2.5 SD
    assert row is None and why.startswith("no passband above the noise")
    # noise that grows along the rows (a weak white in the blue): judged by each row's own
    ramp = np.linspace(1e-3, 1e-1, rows.size)
    row, why = filter_peak(ramp * rng.standard_normal(rows.size), ramp)
    assert row is None and why.startswith("no passband above the noise")
    assert filter_peak(np.full(100, np.nan), 1e-3) == (None, "no row of usable white signal")


def test_filter_peaks_of_many_pixels_are_each_pixels_own():
    """The pixels' peaks of a filter frame in one call: each as it would be alone, its NaN rows,
    a blank pixel or a passband off the sensor beside it changing nothing; the vertex of the
    log-parabola through the three top rows, computed here."""
    rows = np.arange(60.0)
    rng = np.random.default_rng(2)
    good = np.exp(-0.5 * ((rows - 21.37) / 2.5) ** 2) + 1e-4 * rng.standard_normal(rows.size)
    holed = good.copy()
    holed[50:] = np.nan
    stack = np.stack([good, 1e-4 * rng.standard_normal(rows.size), holed, np.exp(-0.5 * ((rows - 70) / 3) ** 2)])
    peaks, why = filter_peaks(stack, np.full(stack.shape, 1e-4))
    p = int(np.argmax(good))
    a, b, c = np.log(good[p - 1 : p + 2])
    expected = p + 0.5 * (a - c) / (a - 2 * b + c)
    np.testing.assert_allclose(peaks[[0, 2]], expected, rtol=0, atol=1e-12)
    assert np.isnan(peaks[[1, 3]]).all() and why[0] is None and why[2] is None
    assert why[1].startswith("no passband above the noise") and why[3].startswith("its passband runs off")


def test_a_sensor_of_fewer_than_three_rows_places_no_filter_by_a_traceback():
    assert subpixel_peak([5.0]) == 0.0 and subpixel_peak([1.0, 5.0]) == 1.0
    assert filter_peak([5.0], 1e-3)[0] is None
    assert filter_peak(np.zeros(0), 1e-3) == (None, "no row of usable white signal")


# ---------------------------------------------------------------- the automatic ceiling (issue 18, item 2)


def _captures(top, repeats):
    top, repeats = np.asarray(top, dtype=float), np.asarray(repeats)
    return Captures([], (100,) + top.shape, top, repeats, 100 * top.size, [])


def _auto(top, repeats, dark_sd=2.0):
    manifest = SimpleNamespace(bit_depth=12)
    return _auto_ceiling(manifest, _captures(top, repeats), np.full(np.shape(top), dark_sd))


def _cube(data, ignore=None):
    return SimpleNamespace(data=data, ignore_value=ignore)


def test_each_photosite_keeps_its_largest_count_and_how_often_over_the_captures():
    a = np.array([[[5, 7]], [[5, 9]], [[3, 9]]])  # 3 lines, 1 sample, 2 rows
    b = np.array([[[5, 8]], [[6, 8]]])
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            largest, top, count = photosite_tops(_cube(a))
            assert largest == 9 and top.tolist() == [[5, 9]] and count.tolist() == [[2, 2]]
            largest, top, count = photosite_tops(_cube(b), top, count)
            assert largest == 8 and top.tolist() == [[6, 9]] and count.tolist() == [[1, 2]]
            _, top, count = photosite_tops(_cube(b), top, count)  # the same again: ties add up
            assert top.tolist() == [[6, 9]] and count.tolist() == [[2, 2]]


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
@pytest.mark.parametrize("dtype", ["u1", "<u2", ">u2", "<i2", ">i4", "<u4", "<i8", "<f4", ">f8"])
def test_photosite_tops_of_any_byte_order_equal_numpy(kernels, dtype):
    """The compiled pass and the NumPy reference against the largest count and its occurrences
    computed here, for every ENVI type a capture may have, negative counts included, with the
    samples or the rows adjacent in memory (BIL, BIP) or the bands' planes apart (BSQ)."""
    rng = np.random.default_rng(4)
    data = rng.integers(-3 if dtype[-2] != "u" else 0, 6, size=(9, 4, 5)).astype(dtype)
    layouts = {
        "bip": data,
        "bil": np.ascontiguousarray(data.transpose(0, 2, 1)).transpose(0, 2, 1),
        "bsq": np.ascontiguousarray(data.transpose(2, 0, 1)).transpose(1, 2, 0),
    }
    expected = data.max(axis=0)
    for view in layouts.values():
        with config.kernels(kernels):
            largest, top, count = photosite_tops(_cube(view))
        assert largest == expected.max()
        np.testing.assert_array_equal(top, expected)
        np.testing.assert_array_equal(count, (data == expected).sum(axis=0))


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_photosite_tops_leave_out_the_data_ignore_value(kernels):
    data = np.array([[[5, 65535, 65535]], [[5, 3, 65535]], [[2, 3, 65535]]], dtype="<u2")
    with config.kernels(kernels):
        largest, top, count = photosite_tops(_cube(data, 65535))
    assert largest == 5 and top.tolist() == [[5, 3, 0]] and count.tolist() == [[2, 2, 0]]


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_photosite_tops_of_float_counts_skip_nan_and_compare_the_ignore_value_in_their_type(kernels):
    nan = np.nan
    data = np.array([[[nan, 0.1]], [[0.3, 0.1]], [[0.3, 0.05]]], dtype="<f4")
    with config.kernels(kernels):
        largest, top, count = photosite_tops(_cube(data))
        assert largest == np.float32(0.3) and count.tolist() == [[2, 2]]
        np.testing.assert_array_equal(top, np.array([[0.3, 0.1]], "<f4"))
        largest, top, count = photosite_tops(_cube(data, 0.1))  # 0.1 as the file's float32 holds it
    assert largest == np.float32(0.3) and count.tolist() == [[2, 1]]
    np.testing.assert_array_equal(top, np.array([[0.3, 0.05]], "<f4"))


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
def test_a_capture_with_an_ignore_value_floors_what_it_folds_at_0(kernels):
    """Folded after a capture of negative counts without one, a capture of zeros whose ignore
    value is 0 floors the tops at 0 and counts none (each capture's floor, as calibrating it
    alone would give)."""
    first, second = np.full((3, 1, 2), -5, "<i2"), np.zeros((3, 1, 2), "<i2")
    with config.kernels(kernels):
        _, top, count = photosite_tops(_cube(first))
        assert top.tolist() == [[-5, -5]] and count.tolist() == [[3, 3]]
        _, top, count = photosite_tops(_cube(second, 0), top, count)
    assert top.tolist() == [[0, 0]] and count.tolist() == [[0, 0]]


def test_a_common_plateau_is_one_ceiling():
    found = _auto([[3950, 3950, 3000], [3950, 3950, 2900]], [[40, 10, 1], [7, 3, 1]])
    assert found.counts == 3950 and found.attrs["saturation_source"] == "the measured plateau, 60 samples at 3950"
    assert list(calibration_notes(found.attrs)) == []


def test_a_soft_plateau_is_a_ceiling_per_photosite_and_says_so():
    top = [[3901, 3980, 3000], [4009, 3950, 2900]]
    found = _auto(top, [[12, 5, 1], [4, 1, 1]])  # 3950 occurs once: that photosite did not show its ceiling
    np.testing.assert_array_equal(found.counts, [[3901, 3980, 3895], [4009, 3895, 3895]])  # 3901 − 3·2
    assert found.attrs["saturation_photosites"] == 3 and found.attrs["saturation_count_range"] == [3901, 4009]
    (note,) = calibration_notes(found.attrs)
    assert note.startswith("3 of 6 photosites (pixel, sensor row) clip at a ceiling of their own, 3901–4009 counts")
    assert "taken to clip at 3895, the lowest less 6 counts (3 dark-noise SDs)" in note


def test_no_plateau_is_said_not_assumed_silently():
    found = _auto([[3901, 3980], [4009, 3950]], [[1, 2], [1, 1]])
    assert found.counts == 4095 and found.attrs["saturation_undecided"] == 4009
    (note,) = calibration_notes(found.attrs)
    assert "no saturation plateau found: the largest count, 4009, recurs too seldom" in note
    assert "set [instrument] saturation_count" in note


def test_a_repeated_top_far_below_the_others_is_no_ceiling():
    found = _auto([[4000, 200]], [[5, 30]])  # a dim row's top of read noise, repeated
    np.testing.assert_array_equal(found.counts, [[4000, 4000 - 6]])


def test_a_soft_plateau_simulated_calibrates_and_fits_within_2_percent(tmp_path):
    """Full wells spread ±1.5 % between photosites (issue 18): the automatic ceiling finds each
    photosite's own, flags what the true full wells flag, and censored Rs of the clipped glossy points
    is within 2 % of the truth (2^bit_depth − 1, the fallback before, gave −58 %)."""
    sensor = Sensor(full_well_spread=0.015)
    wells = np.rint(sensor.full_wells(6))
    assert 3950 * 0.985 <= wells.min() < wells.max() <= 3950 * 1.015
    manifest = simulate(tmp_path / "acq", lines=6, pixels=6, light_step=1.5, sensor=sensor)
    ds = calibrate(manifest)
    assert ds.attrs["saturation_source"] == "each photosite's own plateau"
    low, high = ds.attrs["saturation_count_range"]
    assert wells.min() <= low and high <= wells.max()
    assert any("clip at a ceiling of their own" in line for line in calibration_lines(ds))
    raw = np.stack([np.asarray(read_cube(path).data) for path in read_manifest(manifest).captures], axis=-1)
    clipped = (raw >= wells[None, :, :, None]).any(axis=2)  # (lines, pixels, captures): some row at its full well
    assert clipped.any() and (ds["saturated"].values.any(axis=2) >= clipped).all()
    truth = xr.open_dataset(manifest.parent / "truth.nc", engine="h5netcdf").load()
    glossy = (truth["material"].values == 1) & clipped.any(axis=-1)
    assert glossy.sum() >= 4
    rs = estimate(ds, method="censored")["specular_reflectance_point"].values
    truth_rs = truth["specular_reflectance_point"].values
    assert np.abs(rs[glossy] / truth_rs[glossy] - 1).max() < 0.02
