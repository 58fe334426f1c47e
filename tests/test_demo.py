"""Simulate → calibrate → estimate on the built-in cylinder, scored against the truth (issue 3's bars)."""

import numpy as np
import pytest
import xarray as xr

from dichroma import open_measurement, open_parameters

pytestmark = pytest.mark.slow  # the demo: simulate, calibrate, estimate, pictures, report


def test_default_cylinder_meets_the_accuracy_bars(default_demo):
    score, _ = default_demo
    assert score.wavelength_fit_correlation >= 0.999
    assert score.matte_rd_error < 0.02
    assert score.mean_delta_e < 1.0
    assert score.glossy_sigma_error < 0.05
    assert 0 < score.saturated_fraction < 0.2


def test_wavelength_map_recovered_to_half_a_nanometre(default_demo):
    _, paths = default_demo
    m = open_measurement(paths["measurement"])
    from dichroma.synthetic.captures import Sensor

    rows = np.arange(Sensor().rows)
    fitted = m.attrs["wavelength_fit_intercept"] + m.attrs["wavelength_fit_slope"] * rows
    assert np.abs(fitted - Sensor().wavelengths()).max() < 0.5


def test_every_file_is_left_behind(default_demo):
    _, paths = default_demo
    assert (paths["acquisition"] / "acquisition.toml").is_file()
    m = open_measurement(paths["measurement"])
    p = open_parameters(paths["parameters"])
    truth = xr.open_dataset(paths["truth"])
    assert m["reflection"].dims == ("line", "pixel", "wavelength", "incidence")
    assert float(m["reflection"].max()) > 1.0  # highlights brighter than the white are kept
    assert p["diffuse_reflectance"].shape == truth["diffuse_reflectance"].shape
    assert m["saturated"].any()


def test_tiny_scan_end_to_end_through_the_cli(tmp_path):
    from typer.testing import CliRunner

    from dichroma.cli import app

    result = CliRunner().invoke(app, ["demo", str(tmp_path / "d"), "--lines", "3", "--pixels", "4"])
    assert result.exit_code == 0, result.output
    assert "ΔE2000" in result.output and "wavelength fit C" in result.output
