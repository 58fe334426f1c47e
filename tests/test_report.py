"""The HTML report: self-contained, escaped, and clean in a real browser."""

import base64
import io
import re
import shutil
import subprocess

import numpy as np
import pytest
import xarray as xr

from dichroma.acquisition.calibration import calibrate
from dichroma.appearance.report import write
from dichroma.estimate import estimate
from dichroma.synthetic.captures import simulate

pytestmark = pytest.mark.filterwarnings("ignore::UserWarning")
HOSTILE = "<script>window.pwned = 1; console.error('injected')</script>"


def images_of(text):
    from matplotlib.image import imread

    return [
        imread(io.BytesIO(base64.b64decode(b64)), format="png")
        for b64 in re.findall(r'src="data:image/png;base64,([A-Za-z0-9+/=]+)"', text)
    ]


@pytest.mark.slow
def test_the_demo_report_is_self_contained_with_pictures(default_demo):
    _, paths = default_demo
    text = paths["report"].read_text()
    for heading in ("The object under four lights", "Opened-up cylinder", "Parameter maps", "Curves", "Regions"):
        assert heading in text
    assert "ΔE2000" in text and "http://" not in text and "https://" not in text  # nothing fetched
    images = images_of(text)
    assert len(images) >= 10
    assert all(img[..., :3].std() > 0.02 for img in images)  # none blank


@pytest.fixture(scope="module")
def hostile_scan(tmp_path_factory):
    """A tiny scan whose manifest and ENVI header carry markup."""
    root = tmp_path_factory.mktemp("hostile")
    manifest = simulate(root / "acq", lines=4, pixels=4, light_step=5.0)
    text = manifest.read_text().replace('sensor = "simulated', f'sensor = "{HOSTILE.replace(chr(39), "")} simulated')
    manifest.write_text(text)
    header = root / "acq" / "captures" / "light_000.hdr"
    header.write_text(header.read_text() + f"description = {{{HOSTILE}}}\n")
    measurement = calibrate(manifest, output=root / "m.zarr").load()
    params = estimate(measurement).compute()
    truth = xr.open_dataset(root / "acq" / "truth.nc").load()
    truth["colour"].attrs["flag_meanings"] = truth["colour"].attrs["flag_meanings"].replace("red", HOSTILE)
    out = write(root / "report.html", measurement, params, truth, sources={"measurement": f"/data/{HOSTILE}.zarr"})
    return out, measurement


@pytest.mark.slow
def test_strings_from_files_are_escaped(hostile_scan):
    path, measurement = hostile_scan
    assert "<script>" in measurement.attrs["sensor"] and "<script>" in measurement.attrs["capture_description"]
    text = path.read_text()
    assert "<script" not in text.lower()
    assert "&lt;script&gt;" in text  # shown as text


def _chromium():
    for name in ("chromium", "chromium-browser", "google-chrome"):
        if shutil.which(name):
            return shutil.which(name)
    return None


def _open_in_chromium(tmp_path, page):
    browser = _chromium()
    if browser is None:
        pytest.skip("no Chromium on this machine (.ci/run installs Debian's chromium; install it to run this test)")
    shot = tmp_path / "shot.png"
    run = subprocess.run(
        [
            browser,
            "--headless=new",
            "--no-sandbox",
            "--disable-gpu",
            "--disable-dev-shm-usage",
            "--disable-quic",
            "--no-first-run",
            "--disable-background-networking",
            "--disable-component-update",
            "--disable-sync",
            f"--user-data-dir={tmp_path / 'profile'}",
            "--enable-logging=stderr",
            "--v=0",
            "--hide-scrollbars",
            "--window-size=1200,3000",
            "--virtual-time-budget=3000",
            f"--screenshot={shot}",
            page.as_uri(),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    console = [line for line in run.stderr.splitlines() if "CONSOLE" in line or "Uncaught" in line]
    return run, console, shot


def test_chromium_would_see_a_console_error(tmp_path):
    """The check below can fail: a page that logs an error is caught."""
    page = tmp_path / "bad.html"
    page.write_text("<html><body><p>x</p><script>console.error('boom'); undefined_call();</script></body></html>")
    _, console, _ = _open_in_chromium(tmp_path, page)
    assert any("boom" in line or "undefined_call" in line for line in console), console


@pytest.mark.slow
def test_report_opens_in_chromium_without_console_errors(default_demo, tmp_path):
    from matplotlib.image import imread

    _, paths = default_demo
    run, console, shot = _open_in_chromium(tmp_path, paths["report"])
    assert run.returncode == 0, run.stderr[-2000:]
    assert console == []
    picture = imread(shot)[..., :3]
    assert picture.std() > 0.05  # the page shows something besides white
    assert (np.abs(np.diff(picture, axis=0)).sum(axis=-1) > 0.2).mean() > 0.01


@pytest.mark.slow
def test_report_of_a_microfacet_fit_and_its_caveats(tmp_path):
    """A microfacet fit is reproduced with its own lobe, its Rs (F(n, 0°)) is not scored
    against an F = 1 truth, a NaN curve at the glossiest point is said, not raised, and a
    residual far above noise_sd is called out under the standard errors."""
    import dichroma
    from dichroma.appearance.plots import curves_figure
    from dichroma.appearance.report import build, noise_caveat, region_rows
    from dichroma.models.reflection import microfacet
    from dichroma.synthetic.measurements import measurement

    meas, truth = measurement(
        shape=(2, 3),
        wavelengths=np.arange(450.0, 701.0, 50.0),
        rd=0.5,
        rs=1.0,
        sigma=8.0,
        n=1.5,
        model="microfacet",
        noise=0.002,
        noise_model="gaussian",
        normal_tilt=0.0,
    )
    params = estimate(meas, method="censored", model="microfacet", joint=True)
    figure = curves_figure(meas, params, [(0, 0)], wavelengths=(550.0,))
    theta = meas["incidence"].values
    x, y = figure.axes[0].lines[-1].get_data()  # the reproduced curve
    p = params.isel(line=0, pixel=0).sel(wavelength=550.0)
    expected = float(p["diffuse_reflectance"]) * np.cos(np.radians(x)) * (np.abs(x) < 90) + np.nan_to_num(
        microfacet(x, np.radians(float(p["roughness"])), float(p["refractive_index"]))
    )
    np.testing.assert_allclose(y, expected, rtol=1e-9, atol=1e-12)
    assert np.abs(y - np.interp(x, theta, meas["reflection"].isel(line=0, pixel=0).sel(wavelength=550.0))).max() < 0.05
    header, rows, _ = region_rows(params, truth)
    assert all(np.isnan(row[header.index("Rs err % (median)")]) for row in rows)
    assert noise_caveat(meas, params) is None
    noisy = meas.drop_vars("noise_sd", errors="ignore").assign_attrs(noise_sd=1e-5)
    assert "times the measurement's noise_sd" in noise_caveat(noisy, params)
    text = build(noisy, params, truth)
    assert "Caveat." in text and "F(n, θd) with n estimated" in text
    broken = meas.copy(deep=True)
    rs = params["specular_reflectance_point"].transpose("line", "pixel").values
    glossy = np.unravel_index(np.nanargmax(rs), rs.shape)
    broken["reflection"][dict(line=int(glossy[0]), pixel=int(glossy[1]))] = np.nan
    assert "holds NaN or infinite values: no separation to show" in build(broken, params, truth)
    assert dichroma  # the package imports alongside


def test_the_curves_figure_draws_each_fit_with_the_tilt_it_used():
    """Without a normal_tilt in the measurement, the reproduced curve is centred on the fit's own
    τ (fitted_normal_tilt), not on 0."""
    from dichroma.appearance.plots import curves_figure
    from dichroma.models.reflection import reproduce
    from dichroma.synthetic.measurements import measurement

    meas, _ = measurement(shape=(1, 2), wavelengths=np.array([550.0, 600.0]), rs=60.0, sigma=9.0, normal_tilt=8.0)
    meas = meas.drop_vars("normal_tilt")
    params = estimate(meas)
    p = params.isel(line=0, pixel=0).sel(wavelength=550.0)
    tau = float(p["fitted_normal_tilt"])
    assert abs(tau - 8.0) < 0.5
    x, y = curves_figure(meas, params, [(0, 0)], wavelengths=(550.0,)).axes[0].lines[-1].get_data()
    rd, rs, sigma = (float(p[v]) for v in ("diffuse_reflectance", "specular_reflectance", "roughness"))
    np.testing.assert_allclose(y, reproduce(x, rd, rs, sigma, normal_tilt=tau), rtol=1e-12)
    lobe = y - reproduce(x, rd, np.nan, np.nan, normal_tilt=tau)  # the drawn curve less its diffuse term
    assert abs(x[np.argmax(lobe)] / 2 - tau) < 0.5  # the lobe peaks at θL = 2τ, not at 0


def test_the_curves_figure_takes_a_tilt_the_fits_wrote_as_normal_tilt():
    """Parameters with a fitted normal_tilt variable and no fitted_normal_tilt, of a measurement
    without a tilt: the curve is drawn with the parameters' τ (0 only where none is known)."""
    from dichroma.appearance.plots import curves_figure
    from dichroma.models.reflection import reproduce
    from dichroma.synthetic.measurements import measurement

    meas, _ = measurement(shape=(1, 2), wavelengths=np.array([550.0, 600.0]), rs=60.0, sigma=9.0, normal_tilt=8.0)
    meas = meas.drop_vars("normal_tilt")
    params = estimate(meas)
    params = params.rename(fitted_normal_tilt="normal_tilt")
    p = params.isel(line=0, pixel=0).sel(wavelength=550.0)
    tau = float(p["normal_tilt"])
    x, y = curves_figure(meas, params, [(0, 0)], wavelengths=(550.0,)).axes[0].lines[-1].get_data()
    rd, rs, sigma = (float(p[v]) for v in ("diffuse_reflectance", "specular_reflectance", "roughness"))
    np.testing.assert_allclose(y, reproduce(x, rd, rs, sigma, normal_tilt=tau), rtol=1e-12)
    figure = curves_figure(meas, params.drop_vars("normal_tilt"), [(0, 0)], wavelengths=(550.0,))
    x, y = figure.axes[0].lines[-1].get_data()
    np.testing.assert_allclose(y, reproduce(x, rd, rs, sigma, normal_tilt=0.0), rtol=1e-12)
