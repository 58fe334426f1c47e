"""Shot noise (dichroma.models.noise): the photon-transfer slope calibration measures from the
white frames, the per-band gain it writes, the per-curve noise SD the full-curve fits take, and
what it is for: correct fits of bright curves are not POOR_FIT."""

import numpy as np
import pytest

import dichroma
from dichroma import InputError
from dichroma.acquisition.calibration import calibrate
from dichroma.acquisition.findings import calibration_lines
from dichroma.acquisition.references import reference_level_variances, shot_noise_slope
from dichroma.models.noise import curve_noise_sd
from dichroma.status import FitStatus
from dichroma.synthetic.captures import Sensor, simulate
from dichroma.validation import check_measurement


def test_curve_noise_sd_is_the_root_mean_variance_of_the_unsaturated_samples():
    values = np.array([[[0.0, 0.5, 1.0, 2.0, np.nan, -0.1], [0.2, 0.2, 0.2, 0.2, 0.2, 0.2]]])
    saturated = np.zeros(values.shape, bool)
    saturated[0, 0, 3] = True
    sd, gain = np.array([0.01, 0.02]), np.array([[0.004, 0.001]])
    got = curve_noise_sd(values, sd, gain, saturated)
    # by hand: curve 0 keeps 0, 0.5, 1.0 and -0.1 (read as 0): mean 1.5 / 4
    expected = [np.sqrt(0.01**2 + 0.004 * 1.5 / 4), np.sqrt(0.02**2 + 0.001 * 0.2)]
    np.testing.assert_allclose(got, [expected], rtol=1e-12)
    none_seen = curve_noise_sd(np.full((1, 3), np.nan), 0.01, 0.5)
    np.testing.assert_array_equal(none_seen, [0.01])


def test_curve_noise_sd_of_a_fit_given_the_tilt_averages_its_lit_samples():
    """A fit given τ sums the lit samples alone: their mean level, not one lowered by the unlit
    samples' zeros (which made χ² about 5 % too large on joint fits of bright curves)."""
    values = np.array([[0.0, 0.0, 0.4, 0.8, 0.4]])
    lit = np.array([False, False, True, True, True])
    got = curve_noise_sd(values, 0.01, 0.004, lit=lit)
    np.testing.assert_allclose(got, [np.sqrt(0.01**2 + 0.004 * 1.6 / 3)], rtol=1e-12)


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_curve_noise_sd_compiled_agrees_with_the_numpy_reference(dtype):
    """The compiled means (kernels/noise.py) against the NumPy reference: every combination of
    saturated and lit samples given or not, lit broadcast over the bands, NaN samples, float32."""
    rng = np.random.default_rng(5)
    values = rng.normal(0.3, 0.5, (40, 6, 31)).astype(dtype)
    values[0, 0, 3] = values[1, 2, :] = np.nan
    saturated = rng.random(values.shape) < 0.2
    lit = rng.random((40, 1, 31)) < 0.8
    sd, gain = rng.uniform(0.01, 0.1, (40, 6)), rng.uniform(0.0, 0.01, (40, 6))
    for flags in [(saturated, lit), (None, lit), (saturated, None), (None, None)]:
        got = curve_noise_sd(values, sd, gain, *flags)
        with dichroma.config.kernels("numpy"):
            expected = curve_noise_sd(values, sd, gain, *flags)
        np.testing.assert_allclose(got, expected, rtol=1e-6 if dtype == np.float32 else 1e-13)
    np.testing.assert_array_equal(curve_noise_sd(values, sd, gain)[1, 2], sd[1, 2])  # no sample: the read noise


def test_the_photon_transfer_slope_of_poisson_frames():
    """Frames of Poisson electrons read in counts of 4 electrons plus read noise: the slope is
    1/4 count² per count (within 3 % over 2,000 photosites of 16 lines)."""
    rng = np.random.default_rng(0)
    signal = rng.uniform(200.0, 3000.0, (40, 50))  # counts
    read, dark_level = 4.0, 100.0
    frames = rng.poisson(signal * 4.0, (16, 40, 50)) / 4.0 + dark_level + rng.normal(0, read, (16, 40, 50))
    darks = dark_level + rng.normal(0, read, (32, 40, 50))
    k = shot_noise_slope(frames, darks.mean(axis=0), darks.std(axis=0, ddof=1), np.ones((40, 50), bool))
    assert k == pytest.approx(0.25, rel=0.03)
    assert shot_noise_slope(frames[:1], darks.mean(axis=0), darks.std(axis=0, ddof=1), np.ones((40, 50), bool)) is None


@pytest.fixture(scope="module")
def calibrated(tmp_path_factory):
    manifest = simulate(tmp_path_factory.mktemp("noise") / "acq", lines=6, pixels=8, light_step=1.5)
    return manifest, calibrate(manifest)


def test_calibration_measures_the_sensor_s_shot_noise(calibrated):
    _, ds = calibrated
    assert ds.attrs["noise_gain_counts"] == pytest.approx(1.0 / Sensor().electrons_per_count, rel=0.05)
    gain = ds["noise_gain"]
    assert gain.dims == ("pixel", "wavelength") and (gain.values >= 0).all() and np.isfinite(gain.values).all()
    said = "noise: the dark frames' read noise, and a shot-noise variance of"
    assert any(line.startswith(said) for line in calibration_lines(ds))
    check_measurement(ds)


def test_correct_fits_of_calibrated_captures_are_not_poor_fit(calibrated):
    """The simulator's captures are the model exactly: with the shot noise 1 % or fewer of the
    censored fits are POOR_FIT; with the dark frames' noise alone most were."""
    _, ds = calibrated
    ds = ds.sel(wavelength=slice(450, 700, 5)).assign_coords(normal_tilt=("pixel", np.zeros(ds.sizes["pixel"])))
    shares = {}
    for name, data in (("shot", ds), ("dark only", ds.drop_vars("noise_gain"))):
        status = dichroma.estimate(data, method="censored")["status"].values
        shares[name] = (status == FitStatus.POOR_FIT).mean()
    assert shares["shot"] <= 0.01
    assert shares["dark only"] >= 0.5


def test_a_single_line_white_leaves_the_noise_to_the_dark_frames_and_says_so(tmp_path):
    manifest = simulate(tmp_path / "acq", lines=2, pixels=3, light_step=15.0)
    header = manifest.parent / "references" / "white.hdr"
    raw = header.with_suffix(".raw")
    rows = Sensor().rows
    lines = raw.stat().st_size // (2 * rows * 3)
    counts = np.fromfile(raw, "<u2").reshape(lines, rows, 3)
    counts[:1].tofile(raw)
    header.write_text(header.read_text().replace(f"lines = {lines}", "lines = 1"))
    ds = calibrate(manifest)
    assert "noise_gain" not in ds and ds.attrs["noise_gain_source"] == "none"
    assert any("too few lines to measure the shot noise" in line for line in calibration_lines(ds))
    # the white mean's error then holds its read noise alone, and the note says it is a lower bound
    assert any("white_level_sd holds its read noise alone" in line for line in calibration_lines(ds))
    assert (ds["white_level_sd"].values > 0).all()


def test_a_negative_noise_gain_is_refused(calibrated):
    _, ds = calibrated
    bad = ds.assign(noise_gain=-ds["noise_gain"] - 1.0)
    with pytest.raises(InputError, match="'noise_gain' must hold finite non-negative values"):
        check_measurement(bad)


def test_each_sample_gets_the_noise_of_its_own_level():
    from dichroma.models.noise import sample_noise_sd

    values = np.array([[0.0, 4.0, -1.0, np.nan]])
    sd = sample_noise_sd(values, np.array([0.3]), np.array([0.25]))
    np.testing.assert_allclose(sd, [[0.3, np.sqrt(0.09 + 1.0), 0.3, 0.3]])  # var = sd² + gain·max(E, 0)


def test_the_reference_levels_errors_of_poisson_frames():
    """4,000 photosites of one white signal, dark level and raw count: the spread of their
    calibrated values ``(raw − D̄)·ρ/(W̄ − D̄)`` over the photosites, which only the means of 16
    white and 32 dark lines make differ, is the one the variances give, ``δE = u·(E − ρ) − v·E``."""
    rng = np.random.default_rng(3)
    shape, signal, dark_level, read, rho = (40, 100), 1500.0, 100.0, 4.0, 0.95
    white = rng.poisson(signal * 4.0, (16, *shape)) / 4.0 + dark_level + rng.normal(0, read, (16, *shape))
    darks = dark_level + rng.normal(0, read, (32, *shape))
    dark_mean, dark_sd = darks.mean(axis=0), darks.std(axis=0, ddof=1)
    var_u, var_v = reference_level_variances(dark_sd, 32, white, white.mean(axis=0) - dark_mean, 0.25)
    np.testing.assert_allclose(np.median(var_v), (read**2 + 0.25 * signal) / 16 / signal**2, rtol=0.03)
    for e in (0.2, 3.0):  # a matte value and a highlight three times the white
        raw = dark_level + e / rho * signal
        calibrated = (raw - dark_mean) * rho / (white.mean(axis=0) - dark_mean)
        predicted = np.sqrt(np.median(var_u) * (e - rho) ** 2 + np.median(var_v) * e**2)
        assert calibrated.std() == pytest.approx(predicted, rel=0.05)


def test_calibration_writes_the_reference_levels_errors_the_sensor_gives(calibrated):
    """The simulator's white board, read noise and 4 electrons per count, computed by hand per
    band: ``white_level_sd = √(Σ_r (read² + S_r/4) / (16 S_r²)) / n`` over its n rows."""
    from dichroma.synthetic.captures import _spectra, ptfe_reflectance

    _, ds = calibrated
    sensor = Sensor()
    rows = sensor.wavelengths()
    response = _spectra(rows)[1] * sensor.sensitivity(rows)
    signal = ptfe_reflectance(rows) * response
    signal *= sensor.white_fill * (2**sensor.bit_depth - 1) / signal.max()  # counts above the dark
    var = (sensor.read_noise**2 + 1 / 12 + signal / sensor.electrons_per_count) / 16 / signal**2
    expected = []
    for wl in ds["wavelength"].values:
        inside = (rows >= wl - 2.5) & (rows < wl + 2.5)
        expected.append(np.sqrt(var[inside].sum()) / inside.sum())
    got = ds["white_level_sd"].transpose("pixel", "wavelength").values
    np.testing.assert_allclose(np.median(got, axis=0), expected, rtol=0.1)
    dark = ds["dark_level_sd"].values
    assert (dark > 0).all() and (dark < got).all()  # 32 dark lines of read noise alone
    np.testing.assert_allclose(ds["white_reflection"].values, ptfe_reflectance(ds["wavelength"].values), rtol=0.01)
    check_measurement(ds)


def test_standard_errors_carry_the_reference_levels_errors():
    """Curves whose every pixel and band is offset and scaled by one draw of the dark and white
    means' errors (δE = u·(E − w) − v·E, SDs 0.5 % and 1 %, far above the sensor noise): the
    censored fit's Rd and Rs cover their truth about 95 % of the time with the levels' errors in
    their standard errors, and far less without."""
    from dichroma.models.noise import diffuse_share_of_a_constant
    from dichroma.synthetic.measurements import measurement

    wl = np.linspace(420.0, 680.0, 4)
    shape, dark_sd, white_sd, white = (30, 20), 0.005, 0.01, 0.95
    meas, truth = measurement(rd=0.4, rs=2.0, sigma=6.0, wavelengths=wl, shape=shape, noise=0.002, seed=2)
    rng = np.random.default_rng(5)
    u = rng.normal(0.0, dark_sd, (1, shape[1], wl.size, 1))
    v = rng.normal(0.0, white_sd, (1, shape[1], wl.size, 1))
    e = meas["reflection"].transpose("line", "pixel", "wavelength", "incidence")
    meas["reflection"] = e + u * (e - white) - v * e
    plain = dichroma.estimate(meas, method="censored")
    meas["dark_level_sd"] = (("pixel", "wavelength"), np.full((shape[1], wl.size), dark_sd))
    meas["white_level_sd"] = (("pixel", "wavelength"), np.full((shape[1], wl.size), white_sd))
    meas["white_reflection"] = ("wavelength", np.full(wl.size, white))
    fitted = dichroma.estimate(meas, method="censored")
    assert "dark_level_sd" in fitted.attrs["standard_errors"]

    def coverage(params, name, true):
        return float((np.abs((params[name] - true) / params[f"{name}_sd"]) <= 1.96).mean())

    for name, true in (("diffuse_reflectance", 0.4), ("specular_reflectance", 2.0)):  # 95.1 % and 97.3 %
        assert 0.90 <= coverage(fitted, name, true) <= 0.99, (name, coverage(fitted, name, true))
        assert coverage(plain, name, true) < 0.6, (name, coverage(plain, name, true))  # 14 % and 9 %
    # the hand formula at one point: Rd's share of the constant offset over a half circle is 4/π
    assert diffuse_share_of_a_constant(np.linspace(-90.0, 90.0, 100001), 0.0) == pytest.approx(4 / np.pi, rel=1e-4)
    rd, sd = float(fitted["diffuse_reflectance"][0, 0, 0]), float(fitted["diffuse_reflectance_sd"][0, 0, 0])
    noise_sd = float(plain["diffuse_reflectance_sd"][0, 0, 0])
    share = diffuse_share_of_a_constant(meas["incidence"].values, 0.0)
    expected = np.sqrt(noise_sd**2 + (dark_sd * (rd - share * white)) ** 2 + (white_sd * rd) ** 2)
    assert sd == pytest.approx(expected, rel=1e-9)
    # a measurement read lazily (dask) gives the same standard errors
    lazy = dichroma.estimate(meas.chunk({"line": 10}), method="censored")
    np.testing.assert_allclose(lazy["diffuse_reflectance_sd"].values, fitted["diffuse_reflectance_sd"].values)
