"""``dichroma export``: the parameters handed to the renderers people use (issue 19).

- ``exr``: every parameter map as linear OpenEXR (:mod:`dichroma.appearance.exr`);
- ``gltf``: a binary glTF 2.0 ``.glb`` (:mod:`dichroma.appearance.gltf`);
- ``mitsuba``: a Mitsuba 3 scene folder (:mod:`dichroma.appearance.mitsuba_scene`).
"""

from __future__ import annotations

import fnmatch
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validation import check_choice, check_map_dims

FORMATS = ("exr", "gltf", "mitsuba")
#: What a folder of each format holds: an existing folder with anything else is not replaced into.
FOLDER_FILES = {"exr": ("*.exr",), "mitsuba": ("scene.xml", "object.ply", "diffuse.exr", "alpha.exr", "eta.exr")}


def check_export_folder(output, format):
    """Refuse to write an ``exr`` or ``mitsuba`` export into a folder that holds other files
    (a scan's folder, another export): its files would be mixed with them."""
    folder = Path(output)
    if not folder.is_dir():
        return
    others = [p.name for p in folder.iterdir() if not any(fnmatch.fnmatch(p.name, pat) for pat in FOLDER_FILES[format])]
    if others:
        raise InputError(
            f"{folder}: holds files that no {format} export writes ({others[0]}"
            f"{f' and {len(others) - 1} more' if len(others) > 1 else ''}); give a new or empty folder"
        )


def check_export_options(output, *, format="gltf", illuminant="D65", light_deg=30.0, view_deg=0.0, width=360):
    """Check the options of :func:`export_file` before any reading; the messages spell them as the command line does."""
    from .colorimetry import illuminant_spd

    check_choice("format", format, FORMATS)
    output = Path(output)
    if format == "gltf" and output.suffix.lower() != ".glb":
        raise InputError(f"{output}: glTF is written as a binary .glb")
    if format != "gltf" and output.suffix:
        raise InputError(f"{output}: {format} export writes a folder; give a name without a suffix")
    for option, value in (("--light-deg", light_deg), ("--view-deg", view_deg)):
        if not np.isfinite(value):
            raise InputError(f"{option} must be a finite number, got {value}")
    if abs(light_deg) >= 90:
        raise InputError(f"--light-deg must be within (-90, 90) degrees, got {light_deg:g}")
    if not 8 <= width <= 4096:
        raise InputError(f"--width must be 8 to 4096 pixels, got {width}")
    illuminant_spd(illuminant)
    if format != "gltf":
        check_export_folder(output, format)
    if format in ("exr", "mitsuba"):
        from .exr import _openexr

        _openexr()  # the binding is there before any reading


def export_file(
    parameters, output, *, format="gltf", illuminant="D65", light_deg=30.0, view_deg=0.0, width=360
) -> list[Path]:
    """Export the parameters file ``parameters`` (a path or ``.zarr`` URL) as ``format`` at ``output``.

    ``illuminant`` colours the diffuse texture (gltf, mitsuba; the Mitsuba light has its
    spectrum), ``light_deg`` and ``view_deg`` place the light and the object as
    ``dichroma render`` does, ``width`` sizes the Mitsuba film and the object's height.
    Returns the files written."""
    from ..io.store import load, open_parameters

    options = dict(illuminant=illuminant, light_deg=light_deg, view_deg=view_deg, width=width)
    check_export_options(output, format=format, **options)
    params = load(open_parameters(parameters), parameters)
    check_map_dims(params, "diffuse_reflectance", parameters)
    if format == "gltf":
        from .gltf import write_glb

        return [write_glb(params, output, **options)]
    if format == "exr":
        from .exr import remove_stale_maps, write_maps

        written = write_maps(params, output, source=parameters)
        remove_stale_maps(output, written)
        return written
    from .mitsuba_scene import write_scene

    return write_scene(params, output, **options)
