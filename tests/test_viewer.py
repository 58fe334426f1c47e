"""The viewer page (issue 19): in a real headless Chromium, set through its URL fragment, it
shows what ``dichroma render --kind cylinder`` shows; its data are the parameters'."""

import base64
import json
import re

import numpy as np
import pytest
import xarray as xr
from tests.browser import Page, browser

from dichroma.appearance import render, viewer
from dichroma.appearance.colorimetry import _weights
from dichroma.errors import InputError
from dichroma.models.reflection import MODEL_CODES
from dichroma.status import FitStatus

WL = np.arange(380.0, 781.0, 5.0)


def _patch_spectra(count):
    """Reflectance spectra of the ColorChecker (colour-science), on WL."""
    import colour

    sds = list(colour.SDS_COLOURCHECKERS["BabelColor Average"].values())
    return np.stack([[sd[w] for w in WL] for sd in sds[:count]])


def parameters(model="torrance-sparrow", lines=36, pixels=12, n=None, second=False, rs=None, sigma=5.0):
    """A parameters file as ``estimate`` writes one (the variables the pictures read), each
    line a patch colour, the model ``model`` at every point."""
    spectra = _patch_spectra(6)
    rd = np.stack([spectra[(line // 6) % 6] for line in range(lines)])[:, None, :].repeat(pixels, axis=1)
    if rs is None:
        rs = 0.8 if model in ("torrance-sparrow", "two-lobe") else 0.04
    height = np.linspace(0.0, 1.0, pixels)
    rs_map = np.full((lines, pixels), rs) * (0.5 + height)
    sigma_map = np.full((lines, pixels), sigma) * (0.7 + 0.6 * height)
    dims = ("line", "pixel")
    ds = xr.Dataset(
        {
            "diffuse_reflectance": (dims + ("wavelength",), rd),
            "specular_reflectance_point": (dims, rs_map),
            "specular_reflectance_point_sd": (dims, 0.01 * rs_map),
            "roughness_point": (dims, sigma_map),
            "roughness_point_sd": (dims, 0.02 * sigma_map),
            "specular_reflectance": (dims + ("wavelength",), rs_map[..., None].repeat(WL.size, axis=-1)),
            "roughness": (dims + ("wavelength",), sigma_map[..., None].repeat(WL.size, axis=-1)),
            "model": (dims + ("wavelength",), np.full(rd.shape, MODEL_CODES[model], np.int8)),
            "status": (dims + ("wavelength",), np.zeros(rd.shape, np.int8)),
        },
        coords={
            "line": np.arange(lines),
            "pixel": np.arange(pixels),
            "wavelength": WL,
            "turntable_angle": ("line", np.arange(lines) * 360.0 / lines),
        },
    )
    if n is not None:
        ds["refractive_index"] = (dims + ("wavelength",), np.full(rd.shape, float(n)))
    if second:
        ds["specular_reflectance_2_point"] = (dims, 0.3 * rs_map)
        ds["roughness_2_point"] = (dims, 4.0 * sigma_map)
    return ds


def lab(rgb8):
    import colour

    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.asarray(rgb8, float)[..., :3] / 255.0))


def delta_e(a, b):
    from dichroma.appearance.colorimetry import delta_e2000

    return float(np.mean(delta_e2000(lab(a), lab(b))))


def rendered(params, **options):
    """The 8-bit picture render writes (its PNG clips what tone "none" leaves beyond the display)."""
    return np.round(np.clip(render.cylinder(params, **options), 0.0, 1.0) * 255.0)


def open_page(chromium, path, fragment, width=360, params=None):
    height = render.cylinder_height(width, params.sizes["pixel"], params.sizes["line"])
    return Page(chromium, f"{path.as_uri()}#{fragment}&width={width}", size=(width, height))


@pytest.fixture(scope="module")
def chromium():
    with browser() as launched:
        yield launched


@pytest.fixture(scope="module")
def demo_page(tmp_path_factory):
    params = parameters()
    path = tmp_path_factory.mktemp("viewer") / "viewer.html"
    path.write_text(viewer.page(params))
    return params, path


# ---- the data the page holds -------------------------------------------------------------


def _data(text):
    match = re.search(r'<script id="dichroma-data" type="application/json">(.*?)</script>', text, re.S)
    return json.loads(match.group(1))


def test_the_page_holds_the_parameters_and_renders_weights():
    params = parameters(n=1.5)
    data = _data(viewer.page(params))
    rd = np.frombuffer(base64.b64decode(data["rd"]), "<f2").astype(float)
    layers = rd.reshape(data["layers"], data["pixels"], data["lines"], 4)  # four bands per texel
    bands = layers.transpose(1, 2, 0, 3).reshape(data["pixels"], data["lines"], -1)[..., : data["bands"]]
    truth = params["diffuse_reflectance"].transpose("pixel", "line", "wavelength").values
    np.testing.assert_allclose(bands, truth, rtol=1e-3, atol=1e-4)  # half floats: 11 significant bits
    weights = np.array(data["illuminants"]["F11"]["weights"]).reshape(-1, 3)
    np.testing.assert_allclose(weights, _weights(tuple(WL.tolist()), "F11"), atol=1e-8)
    gloss = np.frombuffer(base64.b64decode(data["gloss"]), "<f4").reshape(data["pixels"], data["lines"], 4)
    np.testing.assert_allclose(gloss[..., 0], params["specular_reflectance_point"].T, rtol=1e-6)
    np.testing.assert_allclose(gloss[..., 2], 1.5)
    assert set(gloss[..., 3].ravel()) == {MODEL_CODES["torrance-sparrow"]}
    import colour

    white = colour.CCS_ILLUMINANTS["CIE 1931 2 Degree Standard Observer"]["D65"]
    xyz = np.array([0.2, 0.3, 0.4])
    np.testing.assert_allclose(
        np.array(data["xyz_to_rgb"]) @ xyz, colour.XYZ_to_sRGB(xyz, white, apply_cctf_encoding=False), rtol=1e-12
    )


def test_strings_from_files_cannot_leave_the_data_element(tmp_path):
    params = parameters(lines=6, pixels=4)
    text = viewer.page(params, title="</script><script>alert(1)</script> @DATA@")
    assert "<script>alert" not in text
    assert _data(text)["title"].startswith("</script>")  # kept as text, escaped in the JSON


def test_options_are_checked_before_reading(tmp_path):
    with pytest.raises(InputError, match=r"\.html"):
        viewer.view_file(tmp_path / "missing.nc", tmp_path / "viewer.png")
    with pytest.raises(InputError, match="unknown illuminant"):
        viewer.view_file(tmp_path / "missing.nc", tmp_path / "v.html", illuminants=["no-such-light"])


# ---- in Chromium -------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("illuminant", "light", "view"), [("D65", 30.0, 0.0), ("A", -40.0, 25.0), ("F11", 60.0, -70.0)]
)
def test_the_page_shows_what_render_shows(chromium, demo_page, illuminant, light, view):
    params, path = demo_page
    page = open_page(chromium, path, f"light={light}&view={view}&illuminant={illuminant}", params=params)
    shot = page.screenshot()
    expected = rendered(params, light_deg=light, view_deg=view, illuminant=illuminant, width=360)
    assert shot.shape == expected.shape
    assert delta_e(shot, expected) <= 1.0
    assert page.log == []
    page.close()


def test_the_check_fails_on_a_deliberate_colour_error(chromium, demo_page, tmp_path):
    """The comparison above can fail: a page whose D65 weights have X and Z swapped is caught."""
    params, path = demo_page
    text = path.read_text()
    data = _data(text)
    weights = np.array(data["illuminants"]["D65"]["weights"]).reshape(-1, 3)[:, ::-1]
    data["illuminants"]["D65"]["weights"] = weights.ravel().tolist()
    start = text.index('type="application/json">') + len('type="application/json">')
    broken = tmp_path / "broken.html"
    broken.write_text(text[:start] + json.dumps(data) + text[text.index("</script>", start) :])
    page = open_page(chromium, broken, "light=30&illuminant=D65", params=params)
    assert delta_e(page.screenshot(), rendered(params, light_deg=30.0, illuminant="D65")) > 3.0
    page.close()


def test_changing_the_illuminant_in_the_page_redraws_without_reloading(chromium, demo_page):
    params, path = demo_page
    page = open_page(chromium, path, "light=20&illuminant=D65", params=params)
    page.page.evaluate("window.kept = 'this page'")
    for illuminant in ("A", "F11"):
        before = page.frames()
        page.page.evaluate(f"location.hash = 'light=20&illuminant={illuminant}&width=360'")
        page.redrawn(before)
        assert delta_e(page.screenshot(), rendered(params, light_deg=20.0, illuminant=illuminant)) <= 1.0
    assert page.page.evaluate("window.kept") == "this page"  # not reloaded
    assert page.log == []
    page.close()


def _highlight_column(rgb, rows):
    """The column of the highlight: the brightest of the mean over ``rows`` (a glossy band)."""
    return int(np.argmax(np.asarray(rgb, float)[rows].sum(axis=-1).mean(axis=0)))


@pytest.mark.parametrize("light", [-50.0, 10.0, 70.0])
def test_the_highlight_moves_with_the_light_as_in_render(chromium, tmp_path, light):
    params = parameters(lines=72, pixels=8, rs=0.8, sigma=3.0)
    path = tmp_path / "v.html"
    path.write_text(viewer.page(params))
    page = open_page(chromium, path, f"light={light}&exposure=-1", params=params)
    shot = page.screenshot()
    page.close()
    expected = rendered(params, light_deg=light, exposure=-1.0)
    rows = slice(shot.shape[0] // 8, shot.shape[0] // 3)  # the glossiest pixels are at the top
    column = _highlight_column(shot, rows)
    assert abs(column - _highlight_column(expected, rows)) <= 2
    mirror = (np.sin(np.radians(light / 2.0)) + 1.0) / 2.0 * 360 - 0.5  # where the normal bisects light and camera
    assert abs(column - mirror) <= 3


@pytest.mark.parametrize(
    "options",
    [
        dict(model="torrance-sparrow", n=1.6),
        dict(model="microfacet", n=1.5, sigma=6.0),
        dict(model="ggx", n=1.45, sigma=8.0),
        dict(model="two-lobe", second=True),
    ],
    ids=["fresnel", "beckmann", "ggx", "two-lobe"],
)
def test_every_model_is_drawn_as_render_draws_it(chromium, tmp_path, options):
    params = parameters(lines=48, pixels=10, **options)
    path = tmp_path / "v.html"
    path.write_text(viewer.page(params))
    for light, tone in ((24.0, "reinhard"), (-60.0, "clip"), (8.0, "none")):
        page = open_page(chromium, path, f"light={light}&tone={tone}&exposure=0.5", params=params)
        expected = rendered(params, light_deg=light, tone=tone, exposure=0.5)
        assert delta_e(page.screenshot(), expected) <= 1.0, (options, light)
        assert page.log == []
        page.close()


def test_a_csv_illuminant_chosen_in_the_page(chromium, demo_page, tmp_path):
    import colour

    params, path = demo_page
    a = colour.SDS_ILLUMINANTS["A"]
    csv = tmp_path / "halogen.csv"
    csv.write_text("wavelength,power\n" + "".join(f"{w:g},{a[w]:.6g}\n" for w in np.arange(360.0, 831.0, 5.0)))
    page = open_page(chromium, path, "light=30", params=params)
    before = page.frames()
    page.page.set_input_files("#spectrum", str(csv))
    page.redrawn(before)
    assert "illuminant=halogen" in page.page.evaluate("location.hash")
    expected = rendered(params, light_deg=30.0, illuminant=str(csv))
    assert delta_e(page.screenshot(), expected) <= 1.0
    page.close()


@pytest.mark.parametrize(("illuminant", "fragment"), [("FL11", "FL11"), ("D50", "D50"), ("A", "A")])
def test_other_illuminants_and_white_balance(chromium, demo_page, illuminant, fragment):
    """Every colour-science illuminant is in the page (aliases too), and adapt=1 is render's --adapt."""
    params, path = demo_page
    page = open_page(chromium, path, f"light=-25&illuminant={fragment}&adapt=1&tone=clip", params=params)
    expected = rendered(params, light_deg=-25.0, illuminant=illuminant, adapt=True, tone="clip")
    assert delta_e(page.screenshot(), expected) <= 1.0
    assert page.log == [] and page.page.inner_text("#message") == ""
    page.close()


def test_a_csv_illuminant_white_balanced(chromium, demo_page, tmp_path):
    import colour

    params, path = demo_page
    f11 = colour.SDS_ILLUMINANTS["FL11"]
    csv = tmp_path / "tubes.csv"
    csv.write_text("".join(f"{w:g},{f11[w]:.6g}\n" for w in np.arange(380.0, 781.0, 5.0)))
    page = open_page(chromium, path, "light=40&adapt=1", params=params)
    before = page.frames()
    page.page.set_input_files("#spectrum", str(csv))
    page.redrawn(before)
    expected = rendered(params, light_deg=40.0, illuminant=str(csv), adapt=True)
    assert delta_e(page.screenshot(), expected) <= 1.0
    page.close()


def test_clicking_a_point_shows_its_parameters(chromium, demo_page):
    params, path = demo_page
    page = Page(chromium, path.as_uri() + "#light=30")
    box = page.page.locator("#view").bounding_box()
    page.page.mouse.click(box["x"] + box["width"] / 2 + 1, box["y"] + box["height"] / 2)
    page.page.wait_for_selector("#point:not([hidden])")
    point = page.page.evaluate("window.dichromaViewer.point")
    assert point["line"] == 0  # the centre of the picture faces the camera: turntable angle 0
    rs = params["specular_reflectance_point"].isel(line=point["line"], pixel=point["pixel"]).item()
    assert dict(point["rows"])["Rs"].startswith(f"{rs:.3g}")
    rd = params["diffuse_reflectance"].isel(line=point["line"], pixel=point["pixel"]).values
    np.testing.assert_allclose(point["rd"], rd, rtol=1e-3, atol=1e-4)
    assert page.log == []
    page.close()


def test_the_point_panel_counts_the_bands_drawn_from_their_neighbours(chromium, tmp_path):
    """A li2007 file whose separation did not converge in two bands of every point: the page
    draws them as render does (from the neighbouring bands), and the point's panel says so."""
    params = parameters().assign_attrs(method="li2007")
    status = params["status"].values.copy()
    status[..., [3, 7]] = FitStatus.NOT_CONVERGED
    params = params.assign(status=(params["status"].dims, status))
    data = _data(viewer.page(params))
    assert "filled" in data["info"]
    path = tmp_path / "viewer.html"
    path.write_text(viewer.page(params))
    page = Page(chromium, path.as_uri() + "#light=30")
    box = page.page.locator("#view").bounding_box()
    page.page.mouse.click(box["x"] + box["width"] / 2 + 1, box["y"] + box["height"] / 2)
    page.page.wait_for_selector("#point:not([hidden])")
    rows = dict(page.page.evaluate("window.dichromaViewer.point")["rows"])
    assert rows["Rd drawn from neighbouring bands"] == "2 (no Rd, or not converged)"
    assert page.log == []
    page.close()
    assert "filled" not in _data(viewer.page(parameters()))["info"]  # none filled: nothing sent


def test_a_wrong_fragment_is_named_on_the_page_not_thrown(chromium, demo_page):
    params, path = demo_page
    page = Page(chromium, path.as_uri() + "#light=abc&illuminant=Mars&colour=red")
    text = page.page.inner_text("#message")
    assert "light=abc" in text and "Mars" in text and "#colour" in text
    assert page.log == []
    page.close()


@pytest.mark.slow
def test_the_report_opens_its_viewer_when_asked(chromium, default_demo):
    """The report embeds the viewer; it starts (WebGL and all) only when its button is pressed."""
    _, paths = default_demo
    page = chromium.new_page(viewport={"width": 1200, "height": 900})
    log = []
    page.on("console", lambda m: log.append(m.text))
    page.goto(paths["report"].as_uri())
    assert len(page.frames) == 2 and page.frames[1].evaluate("document.body.dataset.ready") is None
    page.click("text=Open the interactive viewer")
    page.frames[1].wait_for_selector("body[data-ready='1']", state="attached", timeout=60_000)
    assert page.frames[1].evaluate("window.dichromaViewer.frames") >= 1
    assert log == []
    page.close()
