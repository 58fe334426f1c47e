"""The object as binary glTF 2.0 (``dichroma export --format gltf``): the mesh of
:mod:`dichroma.appearance.scene`, its diffuse colour and gloss as textures of a PBR material,
an orthographic camera and a directional light as in the scan; for three.js, Blender, the web.

glTF's material is a GGX lobe (roughness ``r`` with ``α = r²``), a dielectric of one index
(``KHR_materials_ior``) and a per-texel scale of its normal-incidence reflectance
(``KHR_materials_specular``). dichroma's lobe of width ``m`` and reflectance ``F₀``
(:func:`dichroma.appearance.scene.gloss`) becomes ``r = √m``, ``ior`` the median index of the
points fitted with one (else 1.5), and ``specular·specularColor·F₀(ior) = F₀`` per texel. The
base colour is ``Rd`` under the chosen illuminant, sRGB-encoded as glTF wants it; one texel per
point, sampled nearest.
"""

from __future__ import annotations

import json
import struct

import numpy as np

from .._version import __version__
from ..models.reflection import fresnel_cos
from .render import png_bytes, write_bytes
from .scene import cylinder_mesh, diffuse_rgb, gloss, texel_lines, texels

NEAREST, REPEAT, CLAMP = 9728, 10497, 33071
FLOAT, UINT32 = 5126, 5125
ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER = 34962, 34963


class _Buffer:
    """The binary chunk, built view by view (each 4-byte aligned)."""

    def __init__(self):
        self.data = bytearray()
        self.views, self.accessors = [], []

    def view(self, payload, target=None):
        while len(self.data) % 4:
            self.data.append(0)
        entry = {"buffer": 0, "byteOffset": len(self.data), "byteLength": len(payload)}
        if target is not None:
            entry["target"] = target
        self.data += payload
        self.views.append(entry)
        return len(self.views) - 1

    def accessor(self, array, kind, component, target, bounds=False):
        array = np.ascontiguousarray(array)
        entry = {"bufferView": self.view(array.tobytes(), target), "componentType": component}
        entry.update(count=int(array.shape[0]), type=kind)
        if bounds:
            entry.update(min=array.min(axis=0).tolist(), max=array.max(axis=0).tolist())
        self.accessors.append(entry)
        return len(self.accessors) - 1


def document(params, *, illuminant="D65", light_deg=30.0, view_deg=0.0, width=360):
    """The glTF JSON and its binary chunk."""
    lines, _ = texel_lines(params)
    positions, normals, uvs, faces, half = cylinder_mesh(params, width)
    g = gloss(params)
    known = g["exact"] & np.isfinite(g["eta"])
    ior = float(np.median(g["eta"][known])) if known.any() else 1.5
    base_f0 = float(fresnel_cos(ior, 1.0))
    colour_factor = max(1.0, float(g["f0"].max(initial=0.0)) / base_f0)
    specular = np.clip(g["f0"] / (base_f0 * colour_factor), 0.0, 1.0)
    rgb = encoded(diffuse_rgb(params, illuminant))
    ones = np.ones(specular.shape)
    base = np.concatenate([texels(rgb, lines), texels(ones, lines)[..., None]], axis=-1)
    rough = np.stack([ones, np.sqrt(g["width"]), 0 * ones, ones], axis=-1)  # G: roughness (B, metallic: 0)
    spec = np.stack([ones, ones, ones, specular], axis=-1)  # A: the specular factor

    buffer = _Buffer()
    attributes = {
        "POSITION": buffer.accessor(positions.astype("<f4"), "VEC3", FLOAT, ARRAY_BUFFER, bounds=True),
        "NORMAL": buffer.accessor(normals.astype("<f4"), "VEC3", FLOAT, ARRAY_BUFFER),
        "TEXCOORD_0": buffer.accessor(uvs.astype("<f4"), "VEC2", FLOAT, ARRAY_BUFFER),
    }
    indices = buffer.accessor(faces.astype("<u4").ravel(), "SCALAR", UINT32, ELEMENT_ARRAY_BUFFER)
    images = [png_bytes(base[..., :3]), png_bytes(texels(rough, lines)), png_bytes(texels(spec, lines))]
    image_entries = [{"bufferView": buffer.view(png), "mimeType": "image/png"} for png in images]
    texture = lambda i: {"index": i}  # noqa: E731
    angle = np.radians(light_deg)
    doc = {
        "asset": {"version": "2.0", "generator": f"dichroma {__version__}"},
        "extensionsUsed": ["KHR_materials_specular", "KHR_materials_ior", "KHR_lights_punctual"],
        "scene": 0,
        "scenes": [{"nodes": [0, 1, 2]}],
        "nodes": [
            {
                "mesh": 0,
                "name": "object",
                "rotation": [
                    0.0,
                    float(np.sin(np.radians(-view_deg) / 2)),
                    0.0,
                    float(np.cos(np.radians(-view_deg) / 2)),
                ],
            },
            {"camera": 0, "name": "camera", "translation": [0.0, 0.0, 4.0]},
            {
                "name": "light",
                "extensions": {"KHR_lights_punctual": {"light": 0}},
                "rotation": [0.0, float(np.sin(angle / 2)), 0.0, float(np.cos(angle / 2))],
            },
        ],
        "cameras": [{"type": "orthographic", "orthographic": {"xmag": 1.0, "ymag": half, "znear": 0.01, "zfar": 10.0}}],
        "extensions": {"KHR_lights_punctual": {"lights": [{"type": "directional", "intensity": float(np.pi)}]}},
        "meshes": [{"primitives": [{"attributes": attributes, "indices": indices, "material": 0}], "name": "scan"}],
        "materials": [
            {
                "name": "estimated parameters",
                "doubleSided": True,
                "pbrMetallicRoughness": {
                    "baseColorTexture": texture(0),
                    "metallicFactor": 0.0,
                    "roughnessFactor": 1.0,
                    "metallicRoughnessTexture": texture(1),
                },
                "extensions": {
                    "KHR_materials_specular": {
                        "specularFactor": 1.0,
                        "specularTexture": texture(2),
                        "specularColorFactor": [colour_factor] * 3,
                    },
                    "KHR_materials_ior": {"ior": ior},
                },
                "extras": {"illuminant": str(illuminant), "distribution_fitted": g["distribution"]},
            }
        ],
        "samplers": [{"magFilter": NEAREST, "minFilter": NEAREST, "wrapS": REPEAT, "wrapT": CLAMP}],
        "images": image_entries,
        "textures": [{"sampler": 0, "source": i} for i in range(len(images))],
        "accessors": buffer.accessors,
        "bufferViews": buffer.views,
        "buffers": [{"byteLength": len(buffer.data)}],
    }
    return doc, bytes(buffer.data)


def encoded(linear):
    """Linear sRGB reflectance → sRGB-encoded values in [0, 1] (glTF's base colour)."""
    import colour

    return colour.cctf_encoding(np.clip(linear, 0.0, 1.0), function="sRGB")


def glb_bytes(doc, binary) -> bytes:
    """The GLB container: a 12-byte header, the JSON chunk (space-padded), the BIN chunk (zero-padded)."""
    text = json.dumps(doc, separators=(",", ":")).encode("utf-8")
    text += b" " * (-len(text) % 4)
    binary += b"\x00" * (-len(binary) % 4)
    chunks = struct.pack("<I4s", len(text), b"JSON") + text + struct.pack("<I4s", len(binary), b"BIN\x00") + binary
    return struct.pack("<4sII", b"glTF", 2, 12 + len(chunks)) + chunks


def write_glb(params, path, **options):
    doc, binary = document(params, **options)
    return write_bytes(path, glb_bytes(doc, binary))
