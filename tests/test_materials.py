"""Measured materials as a source (dichroma.synthetic.materials): measured BRDFs of the RGL
database, read by Mitsuba 3, sampled along the scan geometry of SPEC §1."""

from pathlib import Path

import numpy as np
import pytest

import dichroma
from dichroma import InputError
from dichroma.synthetic.files import write_measurement
from dichroma.synthetic.materials import material_curves, material_measurement, rgb_wavelengths
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC

MEASURED = Path(__file__).resolve().parents[2] / "shared" / "measured"
mi = pytest.importorskip("mitsuba", reason="Mitsuba 3 is not installed (pip install -e '.[measured]')")
needs_files = pytest.mark.skipif(
    not MEASURED.is_dir(), reason=f"the measured materials are not at {MEASURED} (shared/measured beside the clone)"
)
FELT = MEASURED / "acrylic_felt_white_rgb.bsdf"
SATIN = MEASURED / "satin_purple_rgb.bsdf"


def _by_hand(path, theta_l, tau):
    """E = π f cos θi by one call of Mitsuba per sample, in the frame of the normal: the camera
    at θr = −τ, the light at θi = θL − τ, blue first. y is −0.0 (and so is x at τ = 0): with +0.0
    the plugin's unset symmetry reduction may mirror the directions (see materials._in_plane)."""
    mi.set_variant("scalar_rgb")
    bsdf = mi.load_dict({"type": "measured", "filename": str(path)})
    si = mi.SurfaceInteraction3f()
    si.wi = mi.Vector3f(-np.sin(np.radians(tau)) if tau else -0.0, -0.0, np.cos(np.radians(tau)))
    theta_i = np.radians(theta_l - tau)
    value = bsdf.eval(mi.BSDFContext(), si, mi.Vector3f(np.sin(theta_i), -0.0, np.cos(theta_i)))
    return np.pi * np.array([value[2], value[1], value[0]])


def test_the_channels_stand_at_the_dominant_wavelengths_of_the_srgb_primaries():
    np.testing.assert_array_equal(rgb_wavelengths(), [464.0, 549.0, 611.0])


@needs_files
@pytest.mark.parametrize("tau", [0.0, 10.0, -7.5])
def test_curves_are_pi_f_cos_theta_i_along_the_scan(tau):
    curves = material_curves(SATIN, INC, tau)
    assert curves.shape == (3, INC.size)
    for j in (20, 100, 121, 140, 200):
        if abs(INC[j] - tau) < 90:
            np.testing.assert_allclose(curves[:, j], _by_hand(SATIN, INC[j], tau), rtol=1e-6)
    assert (curves[:, np.abs(INC - tau) >= 90] == 0).all()  # the light behind the surface
    # a glossy surface peaks at the mirror direction, θL = 2τ
    assert abs(INC[np.argmax(curves[1])] - 2 * tau) <= 1.5


@needs_files
def test_curves_do_not_depend_on_what_was_read_before():
    """Mitsuba's measured plugin leaves a member unset for isotropic materials that, as the
    memory happened to be, mirrored the directions: each load could give other curves (with
    the directions of before, about a third of these reads did)."""
    first = material_curves(SATIN, INC[::4], [0.0, 10.0])
    kept = []  # loads kept alive, so that each next one lands in other memory
    for other in sorted(MEASURED.glob("*_rgb.bsdf")) * 2:
        kept.append(mi.load_dict({"type": "measured", "filename": str(other)}))
        np.testing.assert_array_equal(material_curves(SATIN, INC[::4], [0.0, 10.0]), first)


@needs_files
def test_a_matte_felt_is_nearly_lambertian_and_white():
    curves = material_curves(FELT, INC, 0.0)
    lit = np.abs(INC) <= 45
    albedo = curves[:, lit] / np.cos(np.radians(INC[lit]))
    assert 0.5 < albedo.min() and albedo.max() < 1.0  # a white felt reads below a perfect white
    assert (albedo.std(axis=1) / albedo.mean(axis=1)).max() < 0.15  # E/cos θi nearly flat: Lambertian


@needs_files
def test_the_channels_are_blue_green_red():
    """A blue paper reflects most in the first channel (464 nm) and least in the last (611 nm)."""
    curves = material_curves(MEASURED / "paper_blue_rgb.bsdf", INC, 0.0)
    blue, green, red = curves[:, np.abs(INC) <= 45].mean(axis=1)
    assert blue > green > red


@needs_files
def test_points_at_their_own_tilts():
    tilts = np.array([[0.0, 10.0], [-5.0, 0.0]])
    curves = material_curves(SATIN, INC, tilts)
    assert curves.shape == (2, 2, 3, INC.size)
    np.testing.assert_array_equal(curves[0, 0], curves[1, 1])
    np.testing.assert_array_equal(curves[0, 1], material_curves(SATIN, INC, 10.0))


@needs_files
def test_a_measurement_of_a_measured_material(tmp_path):
    ds = material_measurement(SATIN, shape=(2, 3), normal_tilt=5.0, noise=0.01, saturation=0.3, seed=4)
    assert ds["reflection"].dims == ("line", "pixel", "wavelength", "incidence")
    np.testing.assert_array_equal(ds["wavelength"], rgb_wavelengths())
    clean = material_curves(SATIN, INC, 5.0)
    ceiling = 0.7 * clean.max()
    values = ds["reflection"].values
    assert (values <= ceiling + 1e-6).all() and ds["saturated"].values.any()
    unclipped = ~ds["saturated"].values
    # 1 % of each curve's peak, uniform: every sample within it of the clean curve
    peak = clean.max(axis=-1, keepdims=True)
    assert (np.abs(values - clean)[unclipped] <= (0.01 * np.broadcast_to(peak, values.shape))[unclipped] + 1e-5).all()
    assert ds.attrs["material"] == SATIN.name
    params = dichroma.estimate(ds)  # the estimators take it as any measurement
    assert set(np.unique(params["status"])) <= {int(s) for s in dichroma.FitStatus}
    written, truth = write_measurement(tmp_path / "m.nc", material=SATIN, rd=5.0, shape=(1, 2), seed=0)
    assert truth is None and (tmp_path / "m.nc").is_file() and written.attrs["material"] == SATIN.name
    with pytest.raises(InputError, match="no model parameters"):
        write_measurement(tmp_path / "n.nc", material=SATIN, truth=tmp_path / "t.nc")
    assert not (tmp_path / "n.nc").exists()


def test_files_that_are_not_measured_materials(tmp_path):
    with pytest.raises(InputError, match="no such measured material file"):
        material_curves(tmp_path / "missing_rgb.bsdf")
    (tmp_path / "notes.txt").write_text("hello")
    with pytest.raises(InputError, match=r"\*_rgb\.bsdf"):
        material_curves(tmp_path / "notes.txt")
    (tmp_path / "broken_rgb.bsdf").write_bytes(b"not a tensor file")
    with pytest.raises(InputError, match="Mitsuba cannot read it"):
        material_curves(tmp_path / "broken_rgb.bsdf")


@needs_files
def test_synth_writes_a_measured_material_from_the_command_line(tmp_path):
    from typer.testing import CliRunner

    from dichroma.cli import app

    out = tmp_path / "satin.nc"
    result = CliRunner().invoke(app, ["synth", str(out), "--material", str(SATIN), "--noise", "0.01", "--tilt", "5"])
    assert result.exit_code == 0, result.output
    ds = dichroma.open_measurement(out)
    assert ds.attrs["material"] == SATIN.name and ds.sizes["wavelength"] == 3
    np.testing.assert_allclose(ds["normal_tilt"], 5.0)
    refused = CliRunner().invoke(app, ["synth", str(tmp_path / "b.nc"), "--material", str(SATIN), "--truth", "t.nc"])
    assert refused.exit_code == 2 and "no model parameters" in refused.output


@needs_files
def test_simulate_writes_raw_captures_of_a_measured_material(tmp_path):
    """A cylinder of the material, every point facing the camera, through the simulated
    spectrograph: each sensor row sees the channel nearest its wavelength, so the calibrated
    bands read the material's curves within the sensor's noise, and the estimate runs on them."""
    from dichroma.acquisition.calibration import calibrate
    from dichroma.synthetic.captures import light_positions, simulate

    (tmp_path / "acq").mkdir()
    (tmp_path / "acq" / "truth.nc").write_text("an earlier simulation's truth")
    manifest = simulate(tmp_path / "acq", material=SATIN, lines=2, pixels=3, light_step=1.5, seed=1)
    assert not (tmp_path / "acq" / "truth.nc").exists()  # no model parameters, no truth
    assert SATIN.name in manifest.read_text().splitlines()[0]
    ds = calibrate(manifest)
    assert ds.attrs["capture_description"] == f"simulated capture of {SATIN.name}"
    np.testing.assert_array_equal(ds["normal_tilt"], 0.0)  # stated by the simulator's manifest
    clean = material_curves(SATIN, light_positions(1.5), 0.0)
    assert ds["saturated"].values.any()  # the highlight reaches the full well
    for band, channel in ((400.0, 0), (465.0, 0), (550.0, 1), (610.0, 2), (700.0, 2)):
        values = ds["reflection"].sel(wavelength=band).values
        unclipped = ~ds["saturated"].sel(wavelength=band).values
        # photon shot noise grows with the signal: a few % of it, plus the read noise
        tolerance = 0.05 * clean[channel] + 5 * float(ds["noise_sd"].sel(wavelength=band))
        assert (np.abs(values - clean[channel]) <= tolerance)[unclipped].all(), band
    # the spectrum is piecewise constant: the bands of one channel read alike, and the band
    # holding the step at 580 nm (its rows on either side) lies between the two channels
    calm = ~ds["saturated"].any(("line", "pixel", "wavelength")).values  # light positions without a clipped sample
    mean = ds["reflection"].isel(incidence=calm).mean(("line", "pixel", "incidence"))
    blue = mean.sel(wavelength=slice(420.0, 500.0)).values
    assert np.ptp(blue) < 0.02 * blue.mean()
    green, red = clean[1, calm].mean(), clean[2, calm].mean()
    assert min(green, red) < float(mean.sel(wavelength=580.0)) < max(green, red)
    params = dichroma.estimate(ds, method="censored")
    # calibration's noise_sd is the dark frames' read noise, without the photon shot noise of the
    # bright samples, and a Gaussian lobe is not the satin's: the χ² test rejects every fit
    # (POOR_FIT, SPEC §11), whose estimates are still written
    assert (params["status"] == dichroma.FitStatus.POOR_FIT).all()
    assert (params["chi2"] / params["dof"]).min() > 2
    assert np.isfinite(params["diffuse_reflectance"]).all()


@needs_files
def test_simulate_a_measured_material_from_the_command_line(tmp_path):
    from typer.testing import CliRunner

    from dichroma.cli import app

    runner = CliRunner()
    acq, meas, params = tmp_path / "acq", tmp_path / "m.zarr", tmp_path / "p.nc"
    result = runner.invoke(app, ["simulate", str(acq), "--material", str(SATIN), "--lines", "2", "--pixels", "2"])
    assert result.exit_code == 0, (result.output, result.exception)
    assert "truth" not in result.stdout and not (acq / "truth.nc").exists()
    for args in (["calibrate", str(acq), "-o", str(meas)], ["estimate", str(meas), "-o", str(params)]):
        result = runner.invoke(app, args)
        assert result.exit_code == 0, (args, result.output, result.exception)
    assert dichroma.open_parameters(params).sizes["wavelength"] == 81
