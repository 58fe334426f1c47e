"""Pictures (SPEC §8): relit colours, highlights, maps and image files."""

import struct
import zlib

import colour
import numpy as np
import pytest
import xarray as xr

from dichroma import open_parameters
from dichroma.appearance.colorimetry import illuminant_spd, illuminant_xy
from dichroma.appearance.plots import parameter_map
from dichroma.appearance.render import cylinder, opened_up, save_png, save_png16

pytestmark = pytest.mark.filterwarnings("ignore::colour.utilities.ColourRuntimeWarning")
WL = np.arange(380.0, 781.0, 5.0)


def flat_patch(name, rs=0.0, sigma=5.0, shape=(4, 3)):
    rd = CHART_SPECTRA[name]
    lines, pixels = shape
    return xr.Dataset(
        {
            "diffuse_reflectance": (("line", "pixel", "wavelength"), np.broadcast_to(rd, shape + rd.shape).copy()),
            "specular_reflectance_point": (("line", "pixel"), np.full(shape, rs)),
            "roughness_point": (("line", "pixel"), np.full(shape, sigma)),
            "status": (("line", "pixel", "wavelength"), np.zeros(shape + rd.shape, np.int8)),
        },
        coords={"line": np.arange(lines), "pixel": np.arange(pixels), "wavelength": WL},
    )


CHART_SPECTRA = {k: sd.values for k, sd in colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"].items()}


@pytest.mark.parametrize("illuminant", ["D65", "A", "F11"])
@pytest.mark.parametrize("patch", ["neutral 5 (.70 D)", "orange", "bluish green"])
def test_relit_flat_patch_has_colour_sciences_colour(patch, illuminant):
    image = opened_up(flat_patch(patch), illuminant=illuminant, tone="none")
    sd = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"][patch]
    want = colour.XYZ_to_sRGB(colour.sd_to_XYZ(sd, illuminant=illuminant_spd(illuminant)) / 100.0)
    np.testing.assert_allclose(image[0, 0], want, atol=1e-6)
    assert np.ptp(image.reshape(-1, 3), axis=0).max() < 1e-12  # a flat patch is flat


def test_light_position_shades_by_cos_theta_i():
    patch = flat_patch("neutral 8 (.23 D)")
    _, lit = opened_up(patch, light_deg=60.0, tone="none", linear=True)
    _, normal = opened_up(patch, tone="none", linear=True)
    np.testing.assert_allclose(lit, 0.5 * normal, rtol=1e-12)


def _highlight(params, illuminant):
    _, xyz = cylinder(params, light_deg=30.0, illuminant=illuminant, tone="none", linear=True, width=200)
    flat = params.assign(specular_reflectance_point=params["specular_reflectance_point"] * 0)
    _, diffuse = cylinder(flat, light_deg=30.0, illuminant=illuminant, tone="none", linear=True, width=200)
    return xyz, diffuse


@pytest.mark.parametrize("illuminant", ["D65", "A", "F11"])
@pytest.mark.slow
def test_glossy_patches_show_a_highlight_in_the_illuminants_colour(default_demo, illuminant):
    _, paths = default_demo
    params = open_parameters(paths["parameters"]).load()
    truth = xr.open_dataset(paths["truth"])
    xyz, diffuse = _highlight(params, illuminant)
    height = xyz.shape[0]
    material = truth["material"].transpose("pixel", "line").values[::-1]  # picture rows: top = last pixel
    row_pixel = np.minimum((np.arange(height) * material.shape[0]) // height, material.shape[0] - 1)
    # the material of each picture row (the same along a row of a banded object)
    row_material = material[row_pixel, 0]
    glossy, matte = row_material == 1, row_material == 0
    gain = xyz[..., 1].max(axis=1) / diffuse[..., 1].max(axis=1)
    assert np.median(gain[glossy]) > 2.0  # a highlight on glossy paper …
    assert np.median(gain[matte]) < 1.3  # … none on matte paper
    # the highlight's own light (the picture minus its diffuse part) has the illuminant's chromaticity
    rows = np.flatnonzero(glossy)
    col = np.argmax(xyz[rows, :, 1], axis=1)
    extra = xyz[rows, col] - diffuse[rows, col]
    xy = extra[:, :2] / extra.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(xy, np.broadcast_to(illuminant_xy(illuminant), xy.shape), atol=0.01)
    # and the brightest pixel of each glossy row, body colour included, is the illuminant's colour too
    total = xyz[rows, col]
    xy_total = total[:, :2] / total.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(xy_total, np.broadcast_to(illuminant_xy(illuminant), xy_total.shape), atol=0.01)
    base = diffuse[rows, col]
    white = illuminant_xy(illuminant)
    d_total = np.linalg.norm(total[:, :2] / total.sum(1, keepdims=True) - white, axis=1)
    d_base = np.linalg.norm(base[:, :2] / base.sum(1, keepdims=True) - white, axis=1)
    assert (d_total < d_base).all()


def _decode_png16(path):
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    pos, idat, header = 8, b"", None
    while pos < len(data):
        (length,) = struct.unpack(">I", data[pos : pos + 4])
        kind, body = data[pos + 4 : pos + 8], data[pos + 8 : pos + 8 + length]
        (crc,) = struct.unpack(">I", data[pos + 8 + length : pos + 12 + length])
        assert crc == zlib.crc32(kind + body) & 0xFFFFFFFF
        if kind == b"IHDR":
            header = struct.unpack(">IIBBBBB", body)
        elif kind == b"IDAT":
            idat += body
        pos += 12 + length
    width, height, depth, colour_type = header[:4]
    assert (depth, colour_type) == (16, 2)
    rows = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(height, 1 + width * 6)
    assert (rows[:, 0] == 0).all()
    return np.frombuffer(rows[:, 1:].tobytes(), ">u2").reshape(height, width, 3)


def test_png_files(tmp_path):
    linear = np.linspace(0, 3.0, 4 * 5 * 3).reshape(4, 5, 3)
    counts = _decode_png16(save_png16(linear, tmp_path / "linear.png"))
    np.testing.assert_allclose(counts / 65535 * 3.0, linear, atol=3.0 / 65535)
    from PIL import Image

    rgb = np.random.default_rng(0).random((6, 7, 3))
    back = np.asarray(Image.open(save_png(rgb, tmp_path / "rgb.png")))
    assert back.shape == (6, 7, 3) and back.dtype == np.uint8
    np.testing.assert_array_equal(back, np.round(rgb * 255))  # rounded to the nearest code
    assert np.asarray(Image.open(save_png(np.ones((2, 2, 3)), tmp_path / "white.png"))).min() == 255


@pytest.mark.parametrize("name", ["specular_reflectance_point", "roughness_point", "status"])
@pytest.mark.slow
def test_parameter_maps_are_drawn(default_demo, tmp_path, name):
    from matplotlib.image import imread

    _, paths = default_demo
    params = open_parameters(paths["parameters"]).load()
    parameter_map(params, name, tmp_path / f"{name}.png")
    assert imread(tmp_path / f"{name}.png").std() > 0.05  # not blank


@pytest.mark.parametrize("illuminant", ["D65", "A", "F11", "LED-B3"])
@pytest.mark.slow
def test_the_written_pictures_show_the_highlight_in_the_lights_colour(default_demo, illuminant):
    """On the PNGs the demo wrote, decoded as a person's viewer would: the brightest 0.5 % of pixels."""
    from PIL import Image

    _, paths = default_demo
    srgb = np.asarray(Image.open(paths[f"cylinder under {illuminant}"]), dtype=float)[..., :3] / 255.0
    xyz = colour.sRGB_to_XYZ(srgb)
    brightest = xyz.reshape(-1, 3)[np.argsort(xyz[..., 1].ravel())[-max(1, xyz[..., 1].size // 200) :]]
    xy = brightest[:, :2] / brightest.sum(axis=1, keepdims=True)
    np.testing.assert_allclose(xy, np.broadcast_to(illuminant_xy(illuminant), xy.shape), atol=0.01)


def test_an_estimated_refractive_index_shapes_the_rendered_gloss():
    from dichroma import estimate
    from dichroma.synthetic import measurements as synth

    measurement, _ = synth.measurement(rd=0.5, rs=20.0, sigma=8.0, n=1.5, shape=(2, 2))
    params = estimate(measurement, fresnel="estimate")
    _, xyz = opened_up(params, light_deg=0.0, tone="none", linear=True)
    measured = float(measurement["reflection"].sel(incidence=0.0).mean())  # Rd + Rs·F(1.5, 0°) = 0.5 + 0.8
    np.testing.assert_allclose(xyz[..., 1], measured, rtol=1e-4)


def test_colours_outside_the_visible_are_refused_by_name():
    from dichroma import InputError
    from dichroma.appearance.colorimetry import spectra_to_xyz

    with pytest.raises(InputError, match=r"run 3.8e-07–7.8e-07, not into the visible 380–780 nm: .*in nm\?"):
        spectra_to_xyz(np.ones(5), np.linspace(380e-9, 780e-9, 5))
    with pytest.raises(InputError, match="at least 2 increasing wavelengths"):
        spectra_to_xyz(np.ones(1), [550.0])


def test_wavelengths_that_look_like_metres_warn():
    import dichroma
    from dichroma.synthetic.measurements import measurement

    ds, _ = measurement(shape=(1, 2), wavelengths=[500.0, 600.0])
    with pytest.warns(dichroma.DichromaWarning, match="were µm or m given"):
        dichroma.estimate(ds.assign_coords(wavelength=ds["wavelength"].values * 1e-9))


def test_a_picture_never_replaces_another_kind_of_file(tmp_path):
    from dichroma import InputError

    rgb = np.full((2, 2, 3), 0.5)
    other = tmp_path / "scan.png"
    other.write_bytes(b"\x89HDF\r\n\x1a\n measurement")  # a NetCDF file under a .png name
    with pytest.raises(InputError, match="scan.png: was not written by dichroma"):
        save_png(rgb, other)
    (tmp_path / "d.png").mkdir()
    with pytest.raises(InputError, match="d.png: is a directory"):
        save_png(rgb, tmp_path / "d.png")
    save_png(rgb, tmp_path / "ok.png")
    save_png(rgb, tmp_path / "ok.png")  # a picture replaces a picture
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.png", "ok.png", "scan.png"]


def test_the_tilt_of_a_picture_is_the_measurements_or_the_one_the_fits_estimated():
    """A coordinate normal_tilt (given with the measurement), a variable normal_tilt (estimated by
    the fits, per band) and fitted_normal_tilt draw the same picture; without any, τ = 0."""
    patch = flat_patch("neutral 8 (.23 D)", rs=2.0, sigma=6.0)
    tau = np.array([-8.0, 3.0, 10.0])
    given = patch.assign_coords(normal_tilt=("pixel", tau))
    per_band = np.broadcast_to(tau[None, :, None], patch["diffuse_reflectance"].shape)
    estimated = patch.assign(normal_tilt=(("line", "pixel", "wavelength"), per_band))
    used = patch.assign(fitted_normal_tilt=(("line", "pixel", "wavelength"), per_band))
    picture = lambda p: opened_up(p, light_deg=20.0, tone="none", linear=True)[1]  # noqa: E731
    np.testing.assert_array_equal(picture(estimated), picture(given))
    np.testing.assert_array_equal(picture(used), picture(given))
    assert not np.allclose(picture(patch), picture(given))


def test_the_model_map_gives_each_model_its_own_colour(tmp_path):
    """One point fitted with each model: six distinct colours in the map (three shared one before)."""
    from PIL import Image

    from dichroma.appearance.plots import MODEL_COLOURS
    from dichroma.models.reflection import MODEL_CODES

    assert sorted(MODEL_COLOURS) == sorted(MODEL_CODES) and len(set(MODEL_COLOURS.values())) == len(MODEL_CODES)
    codes = np.array(sorted(MODEL_CODES.values()), np.int8).reshape(2, 3, 1)
    params = flat_patch("orange", rs=0.5, shape=(2, 3)).assign(model=(("line", "pixel", "band"), codes))
    parameter_map(params, "model", tmp_path / "model.png")
    rgb = np.asarray(Image.open(tmp_path / "model.png").convert("RGB"))
    found = {tuple(int(c) for c in px) for px in rgb.reshape(-1, 3)}
    for name, colour_hex in MODEL_COLOURS.items():
        want = tuple(int(colour_hex[k : k + 2], 16) for k in (1, 3, 5))
        assert want in found, name


def test_the_poor_fit_map_leaves_untested_points_grey():
    """The share of POOR_FIT among the bands whose chi2 is known; NaN (grey) where none is, as
    with li2007, which computes no chi2: not 0, which would read as "every fit passed"."""
    from dichroma.status import FitStatus

    params = flat_patch("orange", rs=0.5, shape=(2, 3))
    status = params["status"].values.copy()
    status[0, 1, :20] = FitStatus.POOR_FIT
    chi2 = np.ones(status.shape)
    chi2[1, 2] = np.nan  # this point was not tested
    chi2[0, 1, 60:] = np.nan  # nor the last bands of this one
    params = params.assign(status=(params["status"].dims, status), chi2=(params["status"].dims, chi2))
    shown = parameter_map(params, "poor_fit").axes[0].images[0].get_array()  # (pixel, line)
    want = np.zeros((3, 2))
    want[1, 0] = 20 / 60
    want[2, 1] = np.nan
    np.testing.assert_allclose(np.ma.filled(shown.astype(float), np.nan), want)
    untested = params.assign(chi2=params["chi2"] * np.nan)
    assert np.isnan(np.ma.filled(parameter_map(untested, "poor_fit").axes[0].images[0].get_array(), np.nan)).all()
    measured = params.assign_attrs(poor_fit_tested=0)  # the fit measured the noise: a chi2 but no test
    assert np.isnan(np.ma.filled(parameter_map(measured, "poor_fit").axes[0].images[0].get_array(), np.nan)).all()


def test_pictures_fill_a_band_that_did_not_converge_from_its_neighbours():
    """A band whose li2007 separation did not converge (it leaves a matte band's Rd far below
    the truth) or that has no Rd takes the value interpolated along the wavelength from the
    point's other bands; the picture of the patch is then the picture without the failure. A
    full-curve fit stopped at its iteration cap keeps its estimate."""
    from dichroma.status import FitStatus

    patch = flat_patch("bluish green").assign_attrs(method="li2007")
    clean = opened_up(patch, tone="none")
    rd, status = patch["diffuse_reflectance"].values.copy(), patch["status"].values.copy()
    rd[1, 1, 30] *= 0.1  # a failed separation: kept, flagged
    status[1, 1, 30] = FitStatus.NOT_CONVERGED
    rd[0, 2, 40:43] = np.nan  # no Rd at all
    status[0, 2, 40:43] = FitStatus.NO_DIFFUSE
    broken = patch.assign(
        diffuse_reflectance=(patch["diffuse_reflectance"].dims, rd), status=(patch["status"].dims, status)
    )
    spectrum = patch["diffuse_reflectance"].values[1, 1]
    want = spectrum.copy()
    want[30] = 0.5 * (spectrum[29] + spectrum[31])  # the wavelengths are evenly spaced
    want2 = patch["diffuse_reflectance"].values[0, 2].copy()
    want2[40:43] = np.interp(WL[40:43], WL[[39, 43]], want2[[39, 43]])
    from dichroma.appearance.render import _maps

    filled = _maps(broken)[0]  # (pixel, line, wavelength)
    np.testing.assert_allclose(filled[1, 1], want, rtol=1e-15)
    np.testing.assert_allclose(filled[2, 0], want2, rtol=1e-15)
    np.testing.assert_allclose(opened_up(broken, tone="none"), clean, atol=2e-3)  # the interpolation's error
    censored = _maps(broken.assign_attrs(method="censored"))[0]
    assert censored[1, 1, 30] == rd[1, 1, 30] and (censored[2, 0] == want2).all()
