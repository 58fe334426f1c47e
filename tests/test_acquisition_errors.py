"""A tiny simulated acquisition calibrates into a measurement with known
answers; broken one way at a time, it fails with an InputError naming the
offending file or manifest field, and the CLI exits 2 with one ``error:``
line, no traceback and no output left behind."""

import os
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from typer.testing import CliRunner

import dichroma
from dichroma import InputError
from dichroma.acquisition.calibration import calibrate
from dichroma.acquisition.findings import calibration_lines
from dichroma.acquisition.manifest import read_manifest
from dichroma.cli import app
from dichroma.models.reflection import dichromatic
from dichroma.synthetic.captures import FILTERS, Sensor, simulate

LINES, PIXELS = 3, 4
#: simulate() refuses steps above 10° (the brief asked for 15°); 10° gives 19 captures.
LIGHT_STEP = 10.0
INCIDENCE = np.arange(-90.0, 90.1, LIGHT_STEP)
ROWS = Sensor().rows
LATE = "captures/light_012"  # 30°: in the second batch of 8, after the first batch is written


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    """Simulated once per module; every test works on its own copy."""
    manifest = simulate(tmp_path_factory.mktemp("sim") / "acq", lines=LINES, pixels=PIXELS, light_step=LIGHT_STEP)
    return manifest.parent


@pytest.fixture
def acq(pristine, tmp_path):
    shutil.copytree(pristine, tmp_path / "acq")
    return tmp_path / "acq"


# ---------------------------------------------------------------- helpers that break one thing


def edit(path: Path, old: str, new: str, count=1):
    text = path.read_text()
    assert old in text, (old, path)
    path.write_text(text.replace(old, new, count))


def bil_counts(acq, stem, lines):
    """The raw counts of a simulated capture, straight from its bil file: (lines, bands, samples)."""
    return np.fromfile(acq / f"{stem}.raw", dtype="<u2").reshape(lines, ROWS, PIXELS)


def drop_a_pixel(acq, stem, lines=LINES):
    """Rewrite a capture with one pixel fewer along the slit (header and binary consistent)."""
    counts = bil_counts(acq, stem, lines)[:, :, : PIXELS - 1]
    (acq / f"{stem}.raw").write_bytes(np.ascontiguousarray(counts).tobytes())
    edit(acq / f"{stem}.hdr", f"samples = {PIXELS}\n", f"samples = {PIXELS - 1}\n")


def missing_binary(acq):
    (acq / f"{LATE}.raw").unlink()
    return [acq / f"{LATE}.hdr", "no data file"], [acq / f"{LATE}.hdr"]


def missing_binary_fixed_ceiling(acq):
    """With a fixed ceiling nothing reads the capture before the Zarr is being streamed."""
    edit(acq / "acquisition.toml", 'saturation_count = "auto"', "saturation_count = 3950")
    return missing_binary(acq)


def truncated_binary(acq):
    binary = acq / f"{LATE}.raw"
    binary.write_bytes(binary.read_bytes()[:-7])
    size = LINES * PIXELS * ROWS * 2
    return [binary, "light_012.hdr", f"holds {size - 7} bytes", f"({size} bytes)", "truncated"], [binary]


def header_dims_disagree(acq):
    edit(acq / f"{LATE}.hdr", f"samples = {PIXELS}\n", f"samples = {PIXELS + 1}\n")
    return [acq / f"{LATE}.raw", "light_012.hdr", f"{PIXELS + 1} samples"], [acq / f"{LATE}.raw"]


def capture_pointing_nowhere(acq):
    edit(acq / "acquisition.toml", f'file = "{LATE}.hdr"', 'file = "captures/light_12.hdr"')
    manifest = acq / "acquisition.toml"
    return [manifest, "[capture #13] file", "'captures/light_12.hdr'", "points nowhere"], [manifest]


def duplicate_light_positions(acq):
    """Each [[capture]] gives its light; two say −90°."""
    manifest = acq / "acquisition.toml"
    text = re.sub(r"light_positions = .*\n", "", manifest.read_text())
    manifest.write_text(text.replace("light = -80\n", "light = -90\n"))
    return [manifest, "duplicate light positions", "[[capture]]", "-90"], [manifest]


def duplicate_light_positions_listed(acq):
    """The [geometry] list itself repeats −90°, and the captures agree with it."""
    manifest = acq / "acquisition.toml"
    listed = [-90.0, -90.0, *map(float, INCIDENCE[2:])]
    text = re.sub(r"light_positions = .*\n", f"light_positions = {listed}\n", manifest.read_text())
    manifest.write_text(text.replace("light = -80\n", "light = -90\n"))
    return [manifest, "duplicate light positions", "-90"], [manifest]


def duplicate_light_with_light_positions(acq):
    """Two captures at −90° while [geometry] lists the angles: named a duplicate (issue 18)."""
    manifest = acq / "acquisition.toml"
    edit(manifest, "light = -80\n", "light = -90\n")
    return [manifest, "duplicate light positions", "[[capture]]", "-90", "#1, #2"], [manifest]


def light_not_listed(acq):
    """A capture's light that [geometry] light_positions does not hold."""
    manifest = acq / "acquisition.toml"
    edit(manifest, "light = -80\n", "light = -85\n")
    return [manifest, "[capture #2] light = -85", "not among [geometry] light_positions"], [manifest]


def white_darker_than_dark(acq):
    white = acq / "references/white.raw"
    white.write_bytes(bytes(white.stat().st_size))  # all zeros, far below the dark offset of ~64 counts
    return [acq / "references/white.hdr", "dark"], [acq / "references/white.hdr"]


def mismatched_cube_shapes(acq):
    drop_a_pixel(acq, LATE)
    return [acq / f"{LATE}.hdr", f"({LINES}, {PIXELS - 1}, {ROWS})", f"({LINES}, {PIXELS}, {ROWS})"], [
        acq / f"{LATE}.hdr"
    ]


def one_filter(acq):
    manifest = acq / "acquisition.toml"
    text = manifest.read_text()
    for centre in FILTERS[1:]:
        text = re.sub(rf"  \{{ file = \"references/filter_{centre:g}\.hdr\".*\n", "", text)
    manifest.write_text(text)
    return [manifest, "[wavelength]", "at least 2 interference filters", "got 1"], [manifest]


def no_filters(acq):
    manifest = acq / "acquisition.toml"
    manifest.write_text(re.sub(r"filters = \[\n(  \{.*\n)+\]\n", "filters = []\n", manifest.read_text()))
    return [manifest, "[wavelength]", "at least 2 interference filters", "got 0"], [manifest]


def wrong_filter_centre(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, "centre = 702 }", "centre = 450 }")  # the 702 nm filter labelled as a 450 nm one
    return [manifest, "wavelength fit", "correlation", "below 0.999"], [manifest]


def mistyped_filter_centre(acq):
    """601.2 written 606.2: the correlation stays above 0.999, the residuals do not (issue 18)."""
    manifest = acq / "acquisition.toml"
    edit(manifest, "centre = 601.2 }", "centre = 606.2 }")
    return [
        manifest,
        "[wavelength] filter filter_601.2.hdr (centre = 606.2 nm) does not fit",
        "without it the other filters fit within",
        "max_residual = 0.5 nm",
    ], [manifest]


def blank_frame(acq, stem):
    """A filter frame at the dark level: the dark capture's first lines in its place."""
    frame = acq / f"{stem}.raw"
    frame.write_bytes((acq / "references/dark_0.raw").read_bytes()[: frame.stat().st_size])


def blank_filters(acq):
    """Three of the four filter frames hold only the dark level (the filter was not in the
    beam): one usable filter is left, and the error names the three and why."""
    for centre in FILTERS[1:]:
        blank_frame(acq, f"references/filter_{centre:g}")
    manifest = acq / "acquisition.toml"
    blanks = [f"filter_{c:g}.hdr ({c:g} nm): no passband above the noise" for c in FILTERS[1:]]
    return [manifest, "at least 2 usable interference filters", "got 1 of 4", *blanks], [manifest]


def smoothing_wider_than_the_step(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, "smoothing = 1", "smoothing = 4")  # 4 rows of 1.5 nm: 6 nm against a 5 nm step
    return [manifest, "[output] smoothing = 4 rows spans 6 nm", "output step of 5 nm", "at most 3 rows"], [manifest]


def misspelled_field(acq):
    """A field the table does not have is refused, not replaced by its default."""
    manifest = acq / "acquisition.toml"
    edit(manifest, 'saturation_count = "auto"', "saturation_cont = 3000")
    return [manifest, "[instrument] has no field 'saturation_cont' (misspelled?)", "saturation_count"], [manifest]


def misspelled_capture_field(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, f'file = "{LATE}.hdr"', f'flie = "{LATE}.hdr"')
    return [manifest, "[capture #13] has no field 'flie'", "light, file"], [manifest]


def unknown_table(acq):
    manifest = acq / "acquisition.toml"
    manifest.write_text(manifest.read_text() + "\n[outptu]\nstep = 10.0\n")
    return [manifest, "the manifest has no table 'outptu'"], [manifest]


def ceiling_above_the_adc(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, 'saturation_count = "auto"', "saturation_count = 5000")
    return [manifest, "[instrument] saturation_count must be at most 2^bit_depth − 1 = 4095", "5000"], [manifest]


def counts_above_the_adc(acq):
    """A capture read with the wrong byte order holds counts a 12-bit ADC cannot give."""
    edit(acq / f"{LATE}.hdr", "byte order = 0", "byte order = 1")
    return [acq / f"{LATE}.hdr", "holds counts up to", "above 2^12 − 1 = 4095", "'byte order'"], [acq / f"{LATE}.hdr"]


def not_toml(acq):
    manifest = acq / "acquisition.toml"
    manifest.write_text(manifest.read_text() + "\n[[capture]\nlight = 95\n")
    return [manifest, "not valid TOML"], [manifest]


def no_white_table(acq):
    manifest = acq / "acquisition.toml"
    text = manifest.read_text()
    text, n = re.subn(r"\[white\]\n(?:.+\n)+", "", text)
    assert n == 1
    manifest.write_text(text)
    return [manifest, "[white]"], [manifest]


def bit_depth_a_string(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, "bit_depth = 12", 'bit_depth = "12"')
    return [manifest, "[instrument] bit_depth", "a number", "'12'"], [manifest]


def tilts_for_the_wrong_number_of_pixels(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, "normal_tilt = 0.0", "normal_tilt = [0.0, 5.0]")
    return [manifest, "[geometry] normal_tilt lists 2 angles", f"{PIXELS} pixels along the slit"], [manifest]


def reflectance_cube_as_capture(acq):
    """A processed reflectance product (its header has a scale factor) given as a capture."""
    header = acq / f"{LATE}.hdr"
    header.write_text(header.read_text() + "reflectance scale factor = 10000\n")
    return [header, "reflectance scale factor", "raw counts"], [header]


def reflectance_cube_as_white(acq):
    header = acq / "references" / "white.hdr"
    header.write_text(header.read_text() + "reflectance scale factor = 10000\n")
    return [header, "reflectance scale factor", "raw counts"], [header]


def tilt_a_string(acq):
    manifest = acq / "acquisition.toml"
    edit(manifest, "normal_tilt = 0.0", 'normal_tilt = ["level"]')
    return [manifest, "[geometry] normal_tilt must be an angle", "['level']"], [manifest]


BREAKERS = [
    missing_binary,
    missing_binary_fixed_ceiling,
    truncated_binary,
    header_dims_disagree,
    capture_pointing_nowhere,
    duplicate_light_positions,
    duplicate_light_positions_listed,
    duplicate_light_with_light_positions,
    light_not_listed,
    white_darker_than_dark,
    mismatched_cube_shapes,
    one_filter,
    no_filters,
    wrong_filter_centre,
    mistyped_filter_centre,
    blank_filters,
    smoothing_wider_than_the_step,
    misspelled_field,
    misspelled_capture_field,
    unknown_table,
    ceiling_above_the_adc,
    counts_above_the_adc,
    not_toml,
    no_white_table,
    bit_depth_a_string,
    tilts_for_the_wrong_number_of_pixels,
    tilt_a_string,
    reflectance_cube_as_capture,
    reflectance_cube_as_white,
]

#: Breakers whose library message holds a [table] name.


def leftovers(folder: Path):
    """Everything calibrate may have left beside the acquisition."""
    return sorted(p for p in os.listdir(folder) if p != "acq")


def assert_names(message, words):
    for word in words:
        assert str(word) in message, (str(word), message)


def cli(manifest, output):
    return CliRunner().invoke(app, ["calibrate", str(manifest), "-o", str(output)])


def assert_clean_cli_failure(result):
    """Exit 2, a single ``error:`` line on stderr, no traceback, nothing on stdout; returns the line."""
    assert result.exit_code == 2, (result.exit_code, result.output, result.exception)
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exception
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    assert lines[0].startswith("error: "), lines[0]
    assert "Traceback" not in result.output
    assert result.stdout == ""
    return lines[0]


# ---------------------------------------------------------------- each failure, library and CLI


@pytest.mark.parametrize("breaker", BREAKERS, ids=lambda f: f.__name__)
@pytest.mark.parametrize("suffix", [".zarr", ".nc"])
def test_broken_acquisition_library(acq, tmp_path, breaker, suffix):
    words, _ = breaker(acq)
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=tmp_path / f"m{suffix}")
    assert_names(str(info.value), words)
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("breaker", BREAKERS, ids=lambda f: f.__name__)
def test_broken_acquisition_cli(acq, tmp_path, breaker):
    _, files = breaker(acq)
    line = assert_clean_cli_failure(cli(acq / "acquisition.toml", tmp_path / "m.zarr"))
    assert_names(line, files)
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("breaker", BREAKERS, ids=lambda f: f.__name__)
def test_cli_error_line_is_the_library_message(acq, tmp_path, breaker):
    """What the user reads is what calibrate() raised, manifest table names included."""
    breaker(acq)
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=tmp_path / "m.zarr")
    line = assert_clean_cli_failure(cli(acq / "acquisition.toml", tmp_path / "m.zarr"))
    assert line == f"error: {info.value}"


@pytest.mark.parametrize("suffix", [".h5", ".csv", ""])
def test_output_with_bad_suffix(acq, tmp_path, suffix):
    output = tmp_path / f"m{suffix}"
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=output)
    assert_names(str(info.value), [output, ".nc", ".zarr"])
    line = assert_clean_cli_failure(cli(acq / "acquisition.toml", output))
    assert_names(line, [output])
    assert leftovers(tmp_path) == []


@pytest.mark.parametrize("suffix", [".zarr", ".nc"])
def test_failure_does_not_touch_an_existing_output(acq, tmp_path, suffix):
    """A failed run leaves a measurement already at the target as it was."""
    output = tmp_path / f"m{suffix}"
    calibrate(acq / "acquisition.toml", output=output)
    before = xr.open_zarr(output).load() if suffix == ".zarr" else xr.open_dataset(output, engine="h5netcdf").load()
    mismatched_cube_shapes(acq)
    assert_clean_cli_failure(cli(acq / "acquisition.toml", output))
    assert leftovers(tmp_path) == [output.name]
    after = xr.open_zarr(output).load() if suffix == ".zarr" else xr.open_dataset(output, engine="h5netcdf").load()
    xr.testing.assert_identical(before, after)


# ---------------------------------------------------------------- bugs


def test_odd_first_capture_is_the_file_named(acq, tmp_path):
    drop_a_pixel(acq, "captures/light_000")  # −90°, the first after sorting
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=tmp_path / "m.zarr")
    assert leftovers(tmp_path) == []
    assert "light_000.hdr" in str(info.value), str(info.value)


@pytest.mark.filterwarnings("ignore::RuntimeWarning")  # so that what shows is the missing error, not a warning
def test_white_reference_at_dark_level(acq, tmp_path):
    shutil.copy(acq / "references/dark_1.raw", acq / "references/white.raw")  # both 16 lines
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=tmp_path / "m.zarr")
    assert "white.hdr" in str(info.value)
    assert leftovers(tmp_path) == []


def test_a_blank_filter_is_left_out_of_the_wavelength_fit(acq, tmp_path):
    """A filter frame without a passband (the dark level) is named and left out; the
    other three still recover the sensor's map, and the CLI says what was left out."""
    blank_frame(acq, "references/filter_601.2")
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    assert ds.attrs["unused_filters"].startswith("filter_601.2.hdr (601.2 nm): no passband above the noise")
    assert ds.attrs["wavelength_source"] == "3 interference filters"
    sensor = Sensor()
    fitted = ds.attrs["wavelength_fit_intercept"] + ds.attrs["wavelength_fit_slope"] * np.arange(sensor.rows)
    assert np.abs(fitted - sensor.wavelengths()).max() < 0.5
    result = cli(acq / "acquisition.toml", tmp_path / "m2.nc")
    assert result.exit_code == 0, result.output
    assert "note: filters left out of the wavelength fit: filter_601.2.hdr" in " ".join(result.stdout.split())


def test_a_white_count_at_the_ceiling_flags_what_it_calibrates(acq, tmp_path, calibrated):
    """SPEC §3.5: a raw count that contributed to a sample includes the white's. One white
    count at the ADC maximum (pixel 0, the sensor row at 549.7 nm) flags band 550 nm of
    pixel 0 in every capture, and nothing else that was not flagged before."""
    lines = int(re.search(r"lines = (\d+)", (acq / "references/white.hdr").read_text()).group(1))
    white = bil_counts(acq, "references/white", lines).copy()
    row = int(round((549.7 - Sensor().first_row_nm) / Sensor().row_step_nm))
    white[1, row, 0] = 4095
    (acq / "references/white.raw").write_bytes(white.tobytes())
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    before = calibrated[0]["saturated"].values
    band = int(np.flatnonzero(ds["wavelength"].values == 550.0)[0])
    expected = before.copy()
    expected[:, 0, band, :] = True
    np.testing.assert_array_equal(ds["saturated"].values, expected)
    assert ds.attrs["white_saturated_rows"] == 1
    result = cli(acq / "acquisition.toml", tmp_path / "m2.nc")
    assert "note: the white reference reached the ceiling at 1 (pixel, sensor row) pairs" in " ".join(
        result.stdout.split()
    )


@pytest.mark.parametrize("pixels", [[1], list(range(PIXELS))])
def test_a_pixel_without_white_signal_in_a_band_is_nan_there(acq, tmp_path, pixels):
    """SPEC §3.2: dividing by a white that is not above the dark is an error for that
    pixel, not for the band: white counts of 0 at the rows of band 550 nm (rows 125–127,
    547.5–552.5 nm) make that band NaN in those pixels only, and the estimate marks those
    curves INVALID_INPUT. Only when no pixel has white signal there is the band dropped."""
    lines = int(re.search(r"lines = (\d+)", (acq / "references/white.hdr").read_text()).group(1))
    white = bil_counts(acq, "references/white", lines).copy()
    white[:, 125:128, pixels] = 0
    (acq / "references/white.raw").write_bytes(white.tobytes())
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    reflection = ds["reflection"].values
    if len(pixels) == PIXELS:
        assert np.atleast_1d(ds.attrs["dropped_bands_nm"]).tolist() == [550.0]  # NetCDF reads a list of one as a number
        assert 550.0 not in ds["wavelength"].values and ds.sizes["wavelength"] == 80
        assert np.isfinite(reflection).all() and "invalid_white_bands" not in ds.attrs
        return
    band = int(np.flatnonzero(ds["wavelength"].values == 550.0)[0])
    nan = np.zeros(reflection.shape, bool)
    nan[:, 1, band, :] = True
    np.testing.assert_array_equal(np.isnan(reflection), nan)
    assert ds.attrs["invalid_white_bands"] == 1 and "dropped_bands_nm" not in ds.attrs
    params = dichroma.estimate(ds.isel(wavelength=[band - 1, band, band + 1]))
    invalid = params["status"].values == 7
    np.testing.assert_array_equal(invalid, nan[:, :, [band - 1, band, band + 1], 0])
    result = cli(acq / "acquisition.toml", tmp_path / "m2.nc")
    assert "note: 1 (pixel, band) pairs have no sensor row of usable white signal" in " ".join(result.stdout.split())


# ---------------------------------------------------------------- the valid acquisition


@pytest.fixture(scope="module")
def calibrated(pristine, tmp_path_factory):
    out = tmp_path_factory.mktemp("cal")
    returned = calibrate(pristine / "acquisition.toml", output=out / "m.zarr")
    zarr = xr.open_zarr(out / "m.zarr").load()
    nc = calibrate(pristine / "acquisition.toml", output=out / "m.nc")
    return returned.load(), zarr, xr.open_dataset(out / "m.nc", engine="h5netcdf").load(), nc, out


def test_valid_acquisition_layout(calibrated):
    returned, zarr, nc_file, nc_returned, out = calibrated
    assert sorted(os.listdir(out)) == ["m.nc", "m.zarr"]  # no temporary folders left
    for ds in (returned, zarr, nc_file, nc_returned):
        assert ds["reflection"].dims == ("line", "pixel", "wavelength", "incidence")
        assert ds["reflection"].shape == (LINES, PIXELS, 81, INCIDENCE.size)
        assert ds["saturated"].dims == ds["reflection"].dims and ds["saturated"].dtype == bool
        assert ds["noise_sd"].dims == ("wavelength",)
        np.testing.assert_allclose(ds["wavelength"], np.arange(380.0, 781.0, 5.0))
        np.testing.assert_allclose(ds["incidence"], INCIDENCE)
        np.testing.assert_allclose(ds["turntable_angle"], 360.0 / LINES * np.arange(LINES))  # one revolution
        np.testing.assert_allclose(ds["normal_tilt"], 0.0)
        assert ds.attrs["wavelength_fit_correlation"] >= 0.999
        assert ds.attrs["saturation_count"] == Sensor().full_well  # the real plateau, not 2^12 − 1
        assert ds.attrs["shape"] == "cylinder" and ds.attrs["radius"] == 40.0
    xr.testing.assert_identical(returned, zarr)
    xr.testing.assert_allclose(zarr.drop_attrs(), nc_file.drop_attrs())
    xr.testing.assert_allclose(nc_returned, nc_file)


def test_wavelength_fit_recovers_the_sensor_map(calibrated):
    ds = calibrated[0]
    sensor = Sensor()
    rows = np.arange(sensor.rows)
    fitted = ds.attrs["wavelength_fit_intercept"] + ds.attrs["wavelength_fit_slope"] * rows
    assert np.abs(fitted - sensor.wavelengths()).max() < 0.5
    assert ds.attrs["wavelength_fit_slope"] == pytest.approx(sensor.row_step_nm, abs=0.005)


def test_each_filter_residual_is_recorded_and_noted(calibrated):
    ds = calibrated[0]
    assert ds.attrs["wavelength_fit_degree"] == 1
    assert ds.attrs["wavelength_fit_filters_nm"] == [449.1, 500.0, 601.2, 702.0]
    residuals = np.asarray(ds.attrs["wavelength_fit_residuals_nm"])
    assert residuals.shape == (4,) and np.abs(residuals).max() < 0.2
    (note,) = [line for line in calibration_lines(ds) if "filter residuals" in line]
    assert note.startswith("note: filter residuals of the wavelength fit (line): 449.1 nm ")


def test_a_bowed_sensor_is_fitted_by_a_quadratic(tmp_path):
    """λ = a + b·p + c·p², 1.37 nm from the line through the filters: four filters choose the quadratic,
    and the map is recovered within 0.3 nm (the line was 1.37 nm off, issue 18)."""
    sensor = Sensor(row_curvature_nm=5.1e-5)
    rows = np.arange(sensor.rows)
    peaks = np.interp(FILTERS, sensor.wavelengths(), rows)  # the filters' exact peak rows
    line = np.polyval(np.polyfit(peaks, FILTERS, 1), rows)  # what the line through them would give
    assert np.abs(line - sensor.wavelengths()).max() > 1.3
    ds = calibrate(simulate(tmp_path / "acq", lines=2, pixels=8, light_step=45.0, sensor=sensor))
    assert ds.attrs["wavelength_fit_degree"] == 2
    fitted = np.polynomial.polynomial.polyval(rows, ds.attrs["wavelength_fit_coefficients"])
    assert np.abs(fitted - sensor.wavelengths()).max() < 0.3
    assert "·row^2" in calibration_lines(ds)[0]


def test_each_band_records_the_mean_wavelength_of_its_rows(calibrated, tmp_path):
    ds = calibrated[0]
    sensor = Sensor()
    rows = np.polynomial.polynomial.polyval(np.arange(sensor.rows), ds.attrs["wavelength_fit_coefficients"])
    inside = (rows >= 597.5) & (rows < 602.5)
    assert ds["wavelength_mean"].dims == ("wavelength",) and ds["wavelength_mean"].attrs["units"] == "nm"
    assert float(ds["wavelength_mean"].sel(wavelength=600.0)) == pytest.approx(rows[inside].mean())
    assert np.abs(ds["wavelength_mean"] - ds["wavelength"]).max() < 1.0  # rows 1.5 nm apart
    for stored in calibrated[1:4]:  # Zarr, NetCDF: read back by open_measurement
        np.testing.assert_allclose(stored["wavelength_mean"], ds["wavelength_mean"])
    params = dichroma.estimate(calibrated[2].load())
    assert (params["status"] == dichroma.FitStatus.OK).mean() > 0.5


def test_values_are_not_clipped(calibrated):
    ds = calibrated[0]
    reflection, saturated = ds["reflection"].values, ds["saturated"].values
    assert saturated.any()
    # Saturation only where the highlight is, around the mirror direction θL = 0 of points facing the camera.
    assert np.abs(np.unique(ds["incidence"].values[np.nonzero(saturated)[3]])).max() <= 10.0
    # Highlights brighter than the white board, and not saturated: real data above 1.
    assert (reflection[~saturated] > 1.5).sum() > 50
    assert reflection.max() > 2.5


def test_reflection_is_dark_and_white_corrected_by_hand(calibrated, pristine):
    """One band of one capture recomputed from the raw files: (raw − dark)·ρw·cos θw / (white − dark)."""
    ds = calibrated[0]
    raw = lambda stem, lines: bil_counts(pristine, stem, lines).transpose(0, 2, 1).astype(float)  # noqa: E731
    dark = np.concatenate([raw("references/dark_0", 16), raw("references/dark_1", 16)]).mean(axis=0)
    white = raw("references/white", 16).mean(axis=0)
    rows = ds.attrs["wavelength_fit_intercept"] + ds.attrs["wavelength_fit_slope"] * np.arange(ROWS)
    csv = np.loadtxt(pristine / "references/ptfe.csv", delimiter=",")
    rho = np.interp(rows, csv[:, 0], csv[:, 1])
    in_band = (rows >= 597.5) & (rows < 602.5)
    assert in_band.sum() >= 3
    capture = raw("captures/light_006", LINES)  # −30°
    expected = ((capture - dark) * rho / (white - dark))[..., in_band].mean(axis=-1)
    np.testing.assert_allclose(ds["reflection"].sel(incidence=-30.0, wavelength=600.0).values, expected, rtol=1e-5)


def test_reflection_matches_the_dichromatic_truth(calibrated, pristine):
    """Unsaturated, lit samples at 450–700 nm agree with the noise-free model of truth.nc."""
    ds = calibrated[0]
    truth = xr.open_dataset(pristine / "truth.nc", engine="h5netcdf").load()
    model = dichromatic(
        INCIDENCE,
        truth["diffuse_reflectance"].values,
        truth["specular_reflectance_point"].values[..., None],
        truth["roughness_point"].values[..., None],
    )
    band = ((ds["wavelength"] >= 450) & (ds["wavelength"] <= 700)).values
    lit = np.abs(INCIDENCE) < 90
    use = ~ds["saturated"].values & band[None, None, :, None] & lit[None, None, None, :]
    error = np.abs(ds["reflection"].values - model)[use]
    assert np.median(error) < 0.005
    assert np.percentile(error, 99) < 0.03
    # Unlit (±90°) the object is black.
    assert np.abs(ds["reflection"].values[..., band, :][..., ~lit]).max() < 0.05
    # Dark noise in reflection units is largest in the blue, where light × sensor is weakest.
    noise = ds["noise_sd"].values
    assert noise[ds["wavelength"].values == 400.0][0] > 5 * noise[ds["wavelength"].values == 650.0][0] > 0


def test_valid_acquisition_cli(pristine, tmp_path):
    output = tmp_path / "measurement.zarr"
    result = cli(pristine / "acquisition.toml", output)
    assert result.exit_code == 0, (result.output, result.exception)
    text = " ".join(result.stdout.split())  # Rich wraps stdout at the terminal width
    assert f"wrote {output}: line 3 × pixel 4 × wavelength 81 × incidence {INCIDENCE.size}" in text
    assert float(re.search(r"C = ([0-9.]+)", text).group(1)) >= 0.999
    assert "saturation ceiling 3950 counts" in text
    assert sorted(os.listdir(tmp_path)) == ["measurement.zarr"]
    assert xr.open_zarr(output)["reflection"].shape == (LINES, PIXELS, 81, INCIDENCE.size)


def test_a_dead_pixel_of_the_white_is_no_signal_and_moves_nothing_else(acq, tmp_path, calibrated):
    """A slit pixel whose white reads the dark level (dead, or in shadow): all
    its bands are NaN (its curves INVALID_INPUT downstream), and the wavelength fit, a
    median over the pixels, and the other pixels are as before."""
    lines = int(re.search(r"lines = (\d+)", (acq / "references/white.hdr").read_text()).group(1))
    white = bil_counts(acq, "references/white", lines).copy()
    white[:, :, 2] = Sensor().dark_offset  # a dead pixel reads the dark level
    (acq / "references/white.raw").write_bytes(white.tobytes())
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    reflection = ds["reflection"].values
    assert np.isnan(reflection[:, 2]).all() and np.isfinite(np.delete(reflection, 2, axis=1)).all()
    assert ds.attrs["invalid_white_bands"] == ds.sizes["wavelength"]
    before, sensor = calibrated[0], Sensor()
    fitted = ds.attrs["wavelength_fit_intercept"] + ds.attrs["wavelength_fit_slope"] * np.arange(sensor.rows)
    assert np.abs(fitted - sensor.wavelengths()).max() < 0.5  # a mean over the pixels was 4.7 nm off
    np.testing.assert_allclose(
        np.delete(reflection, 2, axis=1), np.delete(before["reflection"].values, 2, axis=1), rtol=1e-3, atol=1e-4
    )


# ---------------------------------------------------------------- the tilt: stated, or unknown (not 0)


def test_a_stated_tilt_is_kept(acq, tmp_path):
    """A per-pixel list (less the view angle) becomes the coordinate, in .nc and .zarr alike."""
    edit(acq / "acquisition.toml", "normal_tilt = 0.0", "normal_tilt = [-10.0, 0.0, 5, 12.5]")
    edit(acq / "acquisition.toml", "view_angle = 0.0", "view_angle = 2.0")
    np.testing.assert_array_equal(read_manifest(acq).normal_tilt, [-10.0, 0.0, 5.0, 12.5])
    for suffix in (".nc", ".zarr"):
        calibrate(acq, output=tmp_path / f"m{suffix}")
        ds = dichroma.open_measurement(tmp_path / f"m{suffix}")
        assert ds["normal_tilt"].dims == ("pixel",) and ds.attrs["view_angle"] == 2.0
        np.testing.assert_array_equal(ds["normal_tilt"], [-12.0, -2.0, 3.0, 10.5])


def test_an_unstated_tilt_is_unknown_and_the_estimate_runs(acq, tmp_path):
    """Without normal_tilt in the manifest, the measurement has no coordinate (SPEC §11: unknown is
    not 0), and the estimate runs on it, the fits estimating τ, in Python and from the command line."""
    edit(acq / "acquisition.toml", "normal_tilt = 0.0", "")
    assert read_manifest(acq).normal_tilt is None
    for suffix in (".nc", ".zarr"):
        calibrate(acq, output=tmp_path / f"m{suffix}")
        ds = dichroma.open_measurement(tmp_path / f"m{suffix}")
        assert "normal_tilt" not in ds.variables
    params = dichroma.estimate(ds.load())
    assert params.attrs["normal_tilt"] == "estimated from the specular peak" and "normal_tilt" not in params.coords
    assert (params["status"] == dichroma.FitStatus.OK).mean() > 0.5
    # the points face the camera: the tilts estimated from the peaks of the glossy points are near 0
    glossy = params["specular_reflectance_point"] > 1.0
    assert glossy.any() and abs(float(params["fitted_normal_tilt"].where(glossy).median())) < 1.0

    result = cli(acq, tmp_path / "cli.zarr")
    assert result.exit_code == 0, result.output
    assert "normal_tilt" not in dichroma.open_measurement(tmp_path / "cli.zarr").variables
    runner = CliRunner()
    for method in ("li2007", "censored"):
        out = tmp_path / f"p_{method}.nc"
        result = runner.invoke(app, ["estimate", str(tmp_path / "cli.zarr"), "-o", str(out), "--method", method])
        assert result.exit_code == 0, (result.output, result.exception)
        expected = "estimated from the specular peak" if method == "li2007" else "fitted"
        assert dichroma.open_parameters(out).attrs["normal_tilt"] == expected
    picture = tmp_path / "p.png"
    result = runner.invoke(app, ["render", str(tmp_path / "p_li2007.nc"), "-o", str(picture), "--width", "32"])
    assert result.exit_code == 0, (result.output, result.exception)
    assert picture.is_file()


def test_captures_in_any_order_with_light_positions(acq, pristine):
    """The [[capture]] entries shuffled while [geometry] lists the angles: the same
    measurement as in order (issue 18; the docs say any order)."""
    manifest = acq / "acquisition.toml"
    text = manifest.read_text()
    head, *entries = text.split("[[capture]]")
    rng = np.random.default_rng(4)
    shuffled = [entries[i] for i in rng.permutation(len(entries))]
    shuffled = [e if e.endswith("\n\n") else e.rstrip("\n") + "\n\n" for e in shuffled]
    manifest.write_text(head + "".join("[[capture]]" + e for e in shuffled))
    assert "light_positions = { start = -90" in manifest.read_text()
    got = read_manifest(manifest)
    want = read_manifest(pristine / "acquisition.toml")
    np.testing.assert_array_equal(got.light_positions, want.light_positions)
    assert [p.name for p in got.captures] == [p.name for p in want.captures]


def test_bad_band_list_rows_are_left_out(acq, tmp_path, pristine):
    """Rows a capture header's bbl marks bad (issue 18) are left out of their bands: the
    band 550 nm (rows 125–127) is then the mean of nothing and dropped, the rest unchanged."""
    rows = ROWS
    flags = ["0" if 125 <= r <= 127 else "1" for r in range(rows)]
    hdr = acq / f"{LATE}.hdr"
    first = sorted((acq / "captures").glob("*.hdr"))[0]
    for header in {hdr, first}:
        header.write_text(header.read_text() + "bbl = {" + ", ".join(flags) + "}\n")
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    assert ds.attrs["bad_band_rows"] == 3
    assert np.atleast_1d(ds.attrs["dropped_bands_nm"]).tolist() == [550.0]
    clean = calibrate(pristine / "acquisition.toml", output=tmp_path / "c.nc")
    kept = clean["wavelength"].values != 550.0
    np.testing.assert_array_equal(ds["reflection"].values, clean["reflection"].values[:, :, kept])


@pytest.mark.parametrize("kernels", ["compiled", "numpy"])
def test_samples_at_the_data_ignore_value_are_nan_in_their_bands(acq, tmp_path, pristine, kernels):
    """A capture header's data ignore value (issue 18): the bands a sample at it went into are
    NaN (not saturated) there, though the value lies above 2^bit_depth − 1; every other value is
    what the untouched acquisition gives; a note says so."""
    hdr, raw = acq / f"{LATE}.hdr", acq / f"{LATE}.raw"
    hdr.write_text(hdr.read_text() + "data ignore value = 65535\n")
    counts = bil_counts(acq, LATE, LINES).copy()
    counts[1, 125:128, 2] = 65535  # line 1, pixel 2: the rows of the 550 nm band
    counts.tofile(raw)
    with dichroma.config.kernels(kernels):
        ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
        clean = calibrate(pristine / "acquisition.toml", output=tmp_path / "c.nc")
    got, want = ds["reflection"].values, clean["reflection"].values
    light = list(ds["incidence"].values).index(30.0)
    band = list(ds["wavelength"].values).index(550.0)
    held = np.zeros(got.shape, bool)
    held[1, 2, band, light] = True
    assert np.isnan(got[held]).all() and not ds["saturated"].values[held].any()
    np.testing.assert_array_equal(got[~held], want[~held])
    np.testing.assert_array_equal(ds["saturated"].values[~held], clean["saturated"].values[~held])
    assert "note: bands holding a capture's data ignore value (65535) are NaN there" in calibration_lines(ds)


def test_reference_photosites_at_the_data_ignore_value_are_left_out(acq, tmp_path, pristine):
    """A white frame whose header's data ignore value marks one photosite: that (pixel, row) is
    left out of its band, as a row without white signal is, and counted."""
    hdr = acq / "references" / "white.hdr"
    hdr.write_text(hdr.read_text() + "data ignore value = 0\n")
    white = np.fromfile(acq / "references" / "white.raw", dtype="<u2")
    lines = white.size // (ROWS * PIXELS)
    white = white.reshape(lines, ROWS, PIXELS)
    white[0, 126, 1] = 0
    white.tofile(acq / "references" / "white.raw")
    ds = calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    assert ds.attrs["ignored_reference_photosites"] == 1
    clean = calibrate(pristine / "acquisition.toml", output=tmp_path / "c.nc")
    band = list(ds["wavelength"].values).index(550.0)
    other = np.ones(ds["reflection"].shape, bool)
    other[:, 1, band] = False
    np.testing.assert_array_equal(ds["reflection"].values[other], clean["reflection"].values[other])
    # pixel 1's 550 nm band is the mean of rows 125 and 127 alone: close to, not equal to, all three
    changed = ds["reflection"].values[:, 1, band]
    assert not np.array_equal(changed, clean["reflection"].values[:, 1, band])
    np.testing.assert_allclose(changed, clean["reflection"].values[:, 1, band], rtol=0.05, atol=0.01)
    assert any("at the data ignore value in a dark or white frame" in line for line in calibration_lines(ds))


def test_bands_no_row_covers_are_named_as_such(acq, tmp_path):
    manifest = acq / "acquisition.toml"
    edit(manifest, "stop = 780.0", "stop = 900.0")
    ds = calibrate(manifest, output=tmp_path / "m.nc")
    uncovered = np.atleast_1d(ds.attrs["uncovered_bands_nm"])
    assert uncovered.min() > 780 - 1e-9 and "dropped_bands_nm" not in ds.attrs
    from dichroma.acquisition.findings import calibration_notes

    notes = list(calibration_notes(ds.attrs))
    assert any(n.startswith("bands no sensor row covers, dropped:") for n in notes), notes
