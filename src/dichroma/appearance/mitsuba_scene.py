"""The object as a Mitsuba 3 scene (``dichroma export --format mitsuba``): ``scene.xml``, the
mesh (``object.ply``) and the parameters as textures (OpenEXR, linear), lit and seen as in
the scan: a directional light at the light position, an orthographic camera framing the
object as ``dichroma render --kind cylinder`` does, direct light only (the pictures have no
interreflection).

The BSDF is Lambert's plus a microfacet lobe (:func:`dichroma.appearance.scene.gloss`): a
``blendbsdf`` of weight ½ between ``diffuse`` and ``roughconductor`` (``k = 0``, so its
Fresnel term is a dielectric's of index ``eta``), each texture holding twice its value so
that the halves add up to ``Rd·cos θi + π F D G/(4 cos θr)``. The irradiance is π so that a
white Lambertian facing the light reads 1, dichroma's calibrated units. ``diffuse.exr`` is
``Rd`` as linear sRGB under the chosen illuminant, ×2; in the spectral variants Mitsuba
upsamples it to a spectrum, and the light then has the illuminant's own spectrum.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from ..errors import InputError
from ..io.store import atomic_write
from .colorimetry import illuminant_spd
from .exr import write_exr
from .render import cylinder_height
from .scene import cylinder_mesh, diffuse_rgb, gloss, texel_lines, texels

SAMPLES = 64


def _ply(positions, normals, uvs, faces) -> bytes:
    head = "\n".join(
        [
            "ply",
            "format binary_little_endian 1.0",
            f"element vertex {len(positions)}",
            *[f"property float {name}" for name in ("x", "y", "z", "nx", "ny", "nz", "u", "v")],
            f"element face {len(faces)}",
            "property list uchar int vertex_indices",
            "end_header",
            "",
        ]
    ).encode("ascii")
    vertices = np.concatenate([positions, normals, uvs], axis=1).astype("<f4").tobytes()
    record = np.dtype([("count", "u1"), ("index", "<i4", (3,))])
    rows = np.zeros(len(faces), record)
    rows["count"], rows["index"] = 3, faces
    return head + vertices + rows.tobytes()


def _exr(path, image):
    """A texture: ``Y`` for a map of numbers, ``R, G, B`` for colours."""
    image = np.asarray(image, dtype=np.float32)
    images = {"Y": image} if image.ndim == 2 else {c: image[..., i] for i, c in enumerate("RGB")}
    return write_exr(path, images)


def _spectrum(illuminant, scale):
    """The illuminant's spectrum as Mitsuba's ``wavelength:value`` list, scaled so its white has Y = ``scale``."""
    import colour

    spd = illuminant_spd(illuminant).copy().align(colour.SpectralShape(360, 830, 5))
    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"].copy().align(colour.SpectralShape(360, 830, 5))
    y = float((spd.values * cmfs.values[:, 1]).sum() / cmfs.values[:, 1].sum())
    values = spd.values / y * scale
    return ", ".join(f"{w:g}:{v:.6g}" for w, v in zip(spd.wavelengths, values))


def _texture(name, filename, raw=False):
    """A bitmap sampled nearest (one texel per point); ``raw``: a number, never upsampled to a spectrum."""
    return (
        f'<texture type="bitmap" name="{name}"><string name="filename" value="{filename}"/>'
        f'<string name="filter_type" value="nearest"/><boolean name="raw" value="{str(raw).lower()}"/>'
        '<string name="wrap_mode" value="repeat"/></texture>'
    )


def scene_xml(params, *, illuminant="D65", light_deg=30.0, view_deg=0.0, width=360, distribution="beckmann") -> str:
    height = cylinder_height(width, params.sizes["pixel"], params.sizes["line"])
    light = np.radians(light_deg)
    direction = f"{-np.sin(light):.9g}, 0, {-np.cos(light):.9g}"
    return f"""<?xml version="1.0" encoding="utf-8"?>
<!-- Written by dichroma from estimated parameters; the mapping of the gloss: README, "export". -->
<scene version="3.0.0">
  <default name="spp" value="{SAMPLES}"/>
  <integrator type="direct"/>
  <sensor type="orthographic">
    <transform name="to_world"><lookat origin="0, 0, 4" target="0, 0, 0" up="0, 1, 0"/></transform>
    <sampler type="independent"><integer name="sample_count" value="$spp"/></sampler>
    <film type="hdrfilm">
      <integer name="width" value="{width}"/><integer name="height" value="{height}"/>
      <rfilter type="box"/><string name="pixel_format" value="rgb"/>
    </film>
  </sensor>
  <emitter type="directional">
    <vector name="direction" value="{direction}"/>
    <spectrum name="irradiance" value={quoteattr(_spectrum(illuminant, np.pi))}/>
  </emitter>
  <shape type="ply">
    <string name="filename" value="object.ply"/>
    <transform name="to_world"><rotate y="1" angle="{-float(view_deg):.9g}"/></transform>
    <bsdf type="twosided">
      <bsdf type="blendbsdf">
        <float name="weight" value="0.5"/>
        <bsdf type="diffuse">{_texture("reflectance", "diffuse.exr")}</bsdf>
        <bsdf type="roughconductor">
          <string name="distribution" value="{distribution}"/>
          {_texture("alpha", "alpha.exr", raw=True)}
          {_texture("eta", "eta.exr")}
          <float name="k" value="0"/>
          <float name="specular_reflectance" value="2"/>
        </bsdf>
      </bsdf>
    </bsdf>
  </shape>
</scene>
"""


def write_scene(params, folder, *, illuminant="D65", light_deg=30.0, view_deg=0.0, width=360) -> list[Path]:
    """Write ``folder/scene.xml`` with its mesh and textures; return the paths written."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file; the Mitsuba export writes a folder there")
    folder.mkdir(parents=True, exist_ok=True)
    lines, _ = texel_lines(params)
    g = gloss(params)
    positions, normals, uvs, faces, _ = cylinder_mesh(params, width)
    # Rd's colour under the illuminant over the white's, channel by channel: lit by the light
    # (whose colour is that white) it gives back the colour the pictures show
    reflectance = diffuse_rgb(params, illuminant, relative=True)
    written = [
        _exr(folder / "diffuse.exr", 2.0 * np.maximum(texels(reflectance, lines), 0.0)),
        _exr(folder / "alpha.exr", texels(g["width"], lines)),
        _exr(folder / "eta.exr", texels(g["eta"], lines)),
        atomic_write(folder / "object.ply", lambda tmp: tmp.write_bytes(_ply(positions, normals, uvs, faces))),
    ]
    xml = scene_xml(
        params,
        illuminant=illuminant,
        light_deg=light_deg,
        view_deg=view_deg,
        width=width,
        distribution=g["distribution"],
    )
    written.append(atomic_write(folder / "scene.xml", lambda tmp: tmp.write_text(xml, encoding="utf-8")))
    return written
