"""``dichroma export``: the parameters handed to the renderers people use (issue 19).

- ``exr``: every parameter map as linear OpenEXR (:mod:`dichroma.appearance.exr`);
- ``gltf``: a binary glTF 2.0 ``.glb`` (:mod:`dichroma.appearance.gltf`);
- ``mitsuba``: a Mitsuba 3 scene folder (:mod:`dichroma.appearance.mitsuba_scene`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validation import check_choice, check_map_dims

FORMATS = ("exr", "gltf", "mitsuba")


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
    if format == "exr":
        from .exr import write_maps

        return write_maps(params, output, source=parameters)
    if format == "gltf":
        from .gltf import write_glb

        return [write_glb(params, output, **options)]
    from .mitsuba_scene import write_scene

    return write_scene(params, output, **options)
