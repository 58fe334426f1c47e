"""``dichroma export`` (issue 19): EXR maps read back as the parameters, the .glb passes the
Khronos glTF validator, Mitsuba 3 renders the exported scene as ``dichroma render`` pictures it."""

import json
import os
import shutil
import struct
import subprocess
from pathlib import Path

import numpy as np
import pytest
import xarray as xr
from tests.test_viewer import parameters

from dichroma.appearance import render
from dichroma.appearance.colorimetry import delta_e2000, tone_map, xyz_to_srgb
from dichroma.appearance.export import export_file
from dichroma.errors import InputError

pytest.importorskip("OpenEXR", reason="pip install 'dichroma[export]' brings the OpenEXR binding")
from dichroma.appearance.exr import read_map  # noqa: E402


@pytest.fixture(scope="module")
def fitted(tmp_path_factory):
    """A parameters file as estimate writes one, with a microfacet index and a standard error per band."""
    params = parameters(model="microfacet", n=1.5, sigma=6.0)
    params["diffuse_reflectance_sd"] = 0.01 * params["diffuse_reflectance"]
    params["diffuse_reflectance"].attrs.update(long_name="diffuse reflectance Rd", units="1")
    path = tmp_path_factory.mktemp("export") / "parameters.nc"
    params.to_netcdf(path)
    return params, path


def test_exr_maps_read_back_as_the_parameters(fitted, tmp_path):
    params, path = fitted
    written = export_file(path, tmp_path / "maps", format="exr")
    names = {p.stem for p in written}
    assert names == {n for n, v in params.data_vars.items() if {"line", "pixel"} <= set(v.dims)}
    for file in written:
        head, channels = read_map(file)
        var = params[file.stem].transpose("line", "pixel", ...)
        assert head["dichroma_variable"] == file.stem
        if "wavelength" in var.dims:
            assert head["wavelengths_nm"] == pytest.approx(params["wavelength"].values.tolist())
            assert head["spectralLayoutVersion"] == "1.0"
            for i, wl in enumerate(params["wavelength"].values):
                name = "T." + str(float(wl)).replace(".", ",") + "nm"  # Fichet et al. (2021): T.550,0nm
                expected = var.isel(wavelength=i).values
                np.testing.assert_array_equal(channels[name], expected.astype(channels[name].dtype))
        else:
            np.testing.assert_array_equal(channels["Y"], var.values.astype(channels["Y"].dtype))
    head, _ = read_map(tmp_path / "maps" / "diffuse_reflectance.exr")
    assert head["units"] == "1" and head["long_name"] == "diffuse reflectance Rd"
    _, status = read_map(tmp_path / "maps" / "status.exr")
    assert next(iter(status.values())).dtype == np.uint32


def _glb(path):
    data = path.read_bytes()
    magic, version, length = struct.unpack_from("<4sII", data)
    assert (magic, version, length) == (b"glTF", 2, len(data))
    size, kind = struct.unpack_from("<I4s", data, 12)
    assert kind == b"JSON"
    doc = json.loads(data[20 : 20 + size])
    bin_size, bin_kind = struct.unpack_from("<I4s", data, 20 + size)
    assert bin_kind == b"BIN\x00"
    return doc, data[28 + size : 28 + size + bin_size]


def _validator():
    """The Khronos glTF validator (npm ``gltf-validator``), installed by .ci/run into .node/."""
    root = Path(os.environ.get("DICHROMA_NODE_MODULES", Path(__file__).resolve().parents[1] / ".node/node_modules"))
    if shutil.which("node") is None or not (root / "gltf-validator").is_dir():
        pytest.skip(f"no gltf-validator in {root} (.ci/run installs it with npm)")
    return root


def test_the_glb_passes_the_khronos_validator(fitted, tmp_path):
    params, path = fitted
    glb = tmp_path / "object.glb"
    export_file(path, glb, format="gltf", illuminant="A")
    script = (
        "const v = require('gltf-validator'); const fs = require('fs');"
        "v.validateBytes(new Uint8Array(fs.readFileSync(process.argv[1])))"
        ".then(r => console.log(JSON.stringify(r.issues)), e => { console.error(String(e)); process.exit(2); });"
    )
    run = subprocess.run(
        ["node", "-e", script, str(glb)],
        capture_output=True,
        text=True,
        env={**os.environ, "NODE_PATH": str(_validator())},
        timeout=120,
    )
    assert run.returncode == 0, run.stderr
    issues = json.loads(run.stdout)
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, issues["messages"]


def test_the_glb_holds_the_gloss_mapping(fitted, tmp_path):
    from io import BytesIO

    from PIL import Image

    params, path = fitted
    export_file(path, tmp_path / "object.glb", format="gltf")
    doc, binary = _glb(tmp_path / "object.glb")
    material = doc["materials"][0]
    assert material["extensions"]["KHR_materials_ior"]["ior"] == pytest.approx(1.5)
    view = doc["bufferViews"][doc["images"][1]["bufferView"]]
    rough = np.asarray(Image.open(BytesIO(binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]])))
    sigma = params["roughness_point"].transpose("pixel", "line").values[::-1]  # the last pixel on top
    np.testing.assert_allclose(rough[..., 1] / 255.0, np.sqrt(np.radians(sigma)), atol=0.5 / 255 + 1e-9)
    positions = doc["accessors"][doc["meshes"][0]["primitives"][0]["attributes"]["POSITION"]]
    half = render.cylinder_height(360, params.sizes["pixel"], params.sizes["line"]) / 360
    assert positions["max"][1] == pytest.approx(half) and positions["min"][0] == pytest.approx(-1.0, abs=1e-4)


def test_export_options_are_checked_first(tmp_path):
    with pytest.raises(InputError, match=r"\.glb"):
        export_file(tmp_path / "missing.nc", tmp_path / "x.gltf", format="gltf")
    with pytest.raises(InputError, match="folder"):
        export_file(tmp_path / "missing.nc", tmp_path / "x.xml", format="mitsuba")
    with pytest.raises(InputError, match="format"):
        export_file(tmp_path / "missing.nc", tmp_path / "x", format="usd")
    with pytest.raises(InputError, match="light-deg"):
        export_file(tmp_path / "missing.nc", tmp_path / "x.glb", format="gltf", light_deg=95.0)


# ---- Mitsuba 3 -----------------------------------------------------------------------------


def _mitsuba_picture(folder, variant, spp=32):
    mi = pytest.importorskip("mitsuba", reason="pip install 'dichroma[measured]' brings Mitsuba 3")
    mi.set_variant(variant)
    mi.set_log_level(mi.LogLevel.Error)
    return np.array(mi.render(mi.load_file(str(folder / "scene.xml"), spp=spp)))[..., :3]


def _lab(linear):
    import colour

    encoded = colour.cctf_encoding(tone_map(linear, "reinhard"), function="sRGB")
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(encoded, 0.0, 1.0)))


def _materials_on_screen(truth, params, width=360):
    """The truth's material code of the point each pixel of render.cylinder shows."""
    _, line, _, row = render.cylinder_lookup(params, 0.0, width)
    material = truth["material"].transpose("pixel", "line").values
    return material[row][:, line][::-1]


@pytest.mark.slow
@pytest.mark.parametrize("illuminant", ["D65", "A"])
def test_mitsuba_renders_the_demo_cylinder_as_render_does(default_demo, tmp_path, illuminant):
    _, paths = default_demo
    params = xr.load_dataset(paths["parameters"])
    truth = xr.load_dataset(paths["truth"])
    export_file(paths["parameters"], tmp_path / "scene", format="mitsuba", illuminant=illuminant, light_deg=30.0)
    picture = _mitsuba_picture(tmp_path / "scene", "scalar_rgb")
    _, xyz = render.cylinder(params, light_deg=30.0, illuminant=illuminant, linear=True)
    expected = xyz_to_srgb(xyz, illuminant, tone="none", encode=False)
    assert picture.shape == expected.shape
    de = delta_e2000(_lab(picture), _lab(expected))
    material = _materials_on_screen(truth, params)
    matte, glossy = de[material == 0].mean(), de[material == 1].mean()
    assert matte <= 3.0 and glossy <= 5.0, (matte, glossy)


@pytest.mark.slow
def test_the_scene_renders_in_a_spectral_variant(fitted, tmp_path):
    params, path = fitted
    export_file(path, tmp_path / "scene", format="mitsuba", illuminant="F11")
    picture = _mitsuba_picture(tmp_path / "scene", "scalar_spectral", spp=8)
    assert np.isfinite(picture).all() and picture.mean() > 0.05
    _, xyz = render.cylinder(params, light_deg=30.0, illuminant="F11", linear=True)
    expected = xyz_to_srgb(xyz, "F11", tone="none", encode=False)
    assert np.median(delta_e2000(_lab(picture), _lab(expected))) < 10.0  # Mitsuba upsamples the RGB texture


def test_an_exr_export_replaces_the_maps_of_an_earlier_one(fitted, tmp_path):
    """Exporting into a folder of an earlier export leaves only this export's maps: the
    map of a variable these parameters lack goes."""
    from dichroma.appearance.exr import write_exr

    params, path = fitted
    first = export_file(path, tmp_path / "maps", format="exr")
    # an EXR of the user's own in the folder (no dichroma_variable in its header) is not touched
    write_exr(tmp_path / "maps" / "mine.exr", {"Y": np.ones((2, 3), np.float32)}, {"owner": "me"})
    lean = params.drop_vars("diffuse_reflectance_sd")
    lean.to_netcdf(tmp_path / "lean.nc")
    second = export_file(tmp_path / "lean.nc", tmp_path / "maps", format="exr")
    assert len(second) == len(first) - 1
    left = sorted(p.name for p in (tmp_path / "maps").iterdir())
    assert left == sorted([p.name for p in second] + ["mine.exr"])
    assert not (tmp_path / "maps" / "diffuse_reflectance_sd.exr").exists()
