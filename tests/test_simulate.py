"""The raw-capture simulator is realistic at the levels issue 3 names."""

import sys

import numpy as np
import pytest
import xarray as xr

from dichroma import InputError
from dichroma.acquisition.envi import read_cube
from dichroma.acquisition.manifest import read_manifest
from dichroma.synthetic.captures import Sensor, _spectra, ptfe_reflectance, simulate


@pytest.fixture(scope="module")
def acquisition(tmp_path_factory):
    return simulate(tmp_path_factory.mktemp("sim") / "acq", lines=6, pixels=8, light_step=3.0, seed=4)


def test_light_times_sensor_is_weak_in_the_blue():
    sensor = Sensor()
    wl = sensor.wavelengths()
    _, light = _spectra(wl)
    response = light * sensor.sensitivity(wl) * ptfe_reflectance(wl)
    at_400 = np.interp(400.0, wl, response)
    assert at_400 / response.max() < 0.05


def test_references_levels(acquisition):
    root = acquisition.parent
    sensor = Sensor()
    darks = [np.asarray(read_cube(root / "references" / f"dark_{k}.hdr").data, float) for k in range(2)]
    dark = np.concatenate(darks)
    assert 3.0 <= (dark - dark.mean(axis=0)).std() <= 5.0  # read noise in counts
    white = np.asarray(read_cube(root / "references" / "white.hdr").data, float).mean(axis=0)
    fill = (white - dark.mean(axis=0)).mean(axis=0).max() / (2**sensor.bit_depth - 1)
    assert 0.6 <= fill <= 0.8


def test_glossy_patches_saturate_below_the_adc_maximum(acquisition):
    manifest = read_manifest(acquisition)
    assert manifest.saturation_count == "auto" and manifest.bit_depth == 12
    centre = manifest.captures[int(np.argmin(np.abs(manifest.light_positions)))]
    raw = np.asarray(read_cube(centre).data)
    assert raw.max() == Sensor().full_well < 4095
    truth = xr.open_dataset(acquisition.parent / "truth.nc")
    glossy = truth["material"].values == 1
    clipped = (raw == raw.max()).any(axis=-1)
    assert clipped[glossy].mean() > 0.5 and not clipped[truth["material"].values == 0].any()


def test_truth_has_the_parameters_names(acquisition):
    truth = xr.open_dataset(acquisition.parent / "truth.nc")
    for name in (
        "diffuse_reflectance",
        "specular_reflectance",
        "roughness",
        "specular_reflectance_point",
        "roughness_point",
        "material",
        "colour",
    ):
        assert name in truth
    assert truth["diffuse_reflectance"].dims == ("line", "pixel", "wavelength")
    assert float(truth["wavelength"][0]) == 380.0 and float(truth["wavelength"][-1]) == 780.0
    assert set(np.unique(truth["material"].values)) <= {0, 1, 2}


def test_seeded_and_teacup(tmp_path):
    a = simulate(tmp_path / "a", lines=2, pixels=3, light_step=30.0, seed=1)
    b = simulate(tmp_path / "b", lines=2, pixels=3, light_step=30.0, seed=1)
    first = lambda m: np.asarray(read_cube(read_manifest(m).captures[3]).data)  # noqa: E731
    np.testing.assert_array_equal(first(a), first(b))
    cup = simulate(tmp_path / "cup", obj="teacup", lines=4, pixels=5, light_step=30.0)
    truth = xr.open_dataset(cup.parent / "truth.nc")
    assert (truth["material"] == 3).all() and truth["roughness_point"].std() > 0


def test_the_simulators_manifest_states_the_tilt_it_used(acquisition):
    """Every point faces the camera, and the manifest says so (an unstated tilt would be unknown)."""
    assert read_manifest(acquisition).normal_tilt == 0.0


def test_a_measured_material_covers_a_cylinder(tmp_path):
    with pytest.raises(InputError, match="the object must be 'cylinder'"):
        simulate(tmp_path / "acq", obj="teacup", material=tmp_path / "any_rgb.bsdf")
    assert not (tmp_path / "acq").exists()


@pytest.mark.parametrize("command", ["simulate", "synth"])
def test_a_measured_material_without_mitsuba_is_one_error_line(tmp_path, monkeypatch, command):
    """Without the optional extra, one error: line that names the fix, exit 2, nothing written."""
    from typer.testing import CliRunner

    from dichroma.cli import app

    monkeypatch.setitem(sys.modules, "mitsuba", None)  # import mitsuba raises ImportError
    bsdf = tmp_path / "some_rgb.bsdf"
    bsdf.write_bytes(b"")
    out = tmp_path / ("acq" if command == "simulate" else "m.nc")
    result = CliRunner().invoke(app, [command, str(out), "--material", str(bsdf)])
    assert result.exit_code == 2, (result.output, result.exception)
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: "), result.stderr
    assert "pip install 'dichroma[measured]'" in lines[0] and "Traceback" not in result.output
    assert not out.exists()
