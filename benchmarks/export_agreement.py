"""How closely Mitsuba 3 renders an exported scene as ``dichroma render`` pictures it (issue 19).

Runs the default demo (the cylinder: colours on matte paper, glossy paper and glue), exports
its parameters with ``dichroma export --format mitsuba`` under each illuminant, renders the
scene in Mitsuba's RGB and spectral variants, and prints the mean ΔE2000 against
``render.cylinder`` (both Reinhard tone-mapped, as the PNG) over the pixels of each material
the truth names. The gloss models differ (a Gaussian lobe matched by a Beckmann one at its
peak); the diffuse colour is exact in the RGB variants.

Run: ``python benchmarks/export_agreement.py [--spp 64] [--demo DIR]``. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
from pathlib import Path

import numpy as np
import xarray as xr

from dichroma import __version__
from dichroma.appearance import render
from dichroma.appearance.colorimetry import delta_e2000, tone_map, xyz_to_srgb
from dichroma.appearance.export import export_file

MATERIALS = {0: "matte paper", 1: "glossy paper", 2: "glue"}


def lab(linear):
    import colour

    encoded = colour.cctf_encoding(tone_map(linear, "reinhard"), function="sRGB")
    return colour.XYZ_to_Lab(colour.sRGB_to_XYZ(np.clip(encoded, 0.0, 1.0)))


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spp", type=int, default=64)
    parser.add_argument("--demo", type=Path, help="A demo folder already run (default: run it).")
    parser.add_argument("--light-deg", type=float, default=30.0)
    args = parser.parse_args()
    import mitsuba as mi

    work = Path(tempfile.mkdtemp(prefix="export-agreement-"))
    if args.demo is None:
        from dichroma.demo import run

        run(work / "demo")
        args.demo = work / "demo"
    params = xr.load_dataset(args.demo / "parameters.nc")
    truth = xr.load_dataset(args.demo / "truth.nc")
    _, line, _, row = render.cylinder_lookup(params, 0.0, 360)
    material = truth["material"].transpose("pixel", "line").values[row][:, line][::-1]
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(f"dichroma {__version__}, mitsuba {mi.__version__}, {args.spp} samples per pixel, light {args.light_deg:g}°")
    print(f"{'illuminant':<10} {'variant':<16} " + " ".join(f"{m:>13}" for m in MATERIALS.values()) + f" {'all':>6}")
    mi.set_log_level(mi.LogLevel.Error)
    for illuminant in ("D65", "A", "F11"):
        folder = work / f"scene-{illuminant}"
        export_file(args.demo / "parameters.nc", folder, format="mitsuba", illuminant=illuminant)
        _, xyz = render.cylinder(params, light_deg=args.light_deg, illuminant=illuminant, linear=True)
        expected = lab(xyz_to_srgb(xyz, illuminant, tone="none", encode=False))
        for variant in ("scalar_rgb", "scalar_spectral"):
            mi.set_variant(variant)
            picture = np.array(mi.render(mi.load_file(str(folder / "scene.xml"), spp=args.spp)))[..., :3]
            de = delta_e2000(lab(picture), expected)
            cells = " ".join(f"{de[material == code].mean():>13.2f}" for code in MATERIALS)
            print(f"{illuminant:<10} {variant:<16} {cells} {de.mean():>6.2f}", flush=True)


if __name__ == "__main__":
    main()
