"""The viewer page (issue 19): its size, the time to its first frame and its frame time in
headless Chromium (WebGL2 on SwiftShader, the CPU), for the default teacup estimate and for
scans tiled from it to 4, 16 and 64 times as many points.

In one run, per scan size: the page written by ``dichroma view`` (bytes); the page opened in a
fresh tab, the time from navigation to its first frame drawn (the GPU's fence signalled); then
the median of ``--frames`` redraws at the page's interactive size and at ``#width=360``; and the
baseline, ``dichroma.appearance.render.cylinder`` (NumPy) drawing the same 360-pixel picture,
median of 5. Medians; the machine is shared, so read the ratios.

Run: ``python benchmarks/viewer_speed.py [--parameters P.nc] [--frames 20] [--tiles 1,2,4,8]``
(without ``--parameters``, the teacup demo is run first, about a minute). Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import shutil
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

from dichroma import __version__
from dichroma.appearance import render, viewer

ARGS = ["--no-sandbox", "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist"]


def tiled(params, k):
    """The scan repeated ``k`` times along both spatial dims (k² as many points)."""
    if k == 1:
        return params
    lines = params.sizes["line"] * k
    out = xr.concat([params] * k, "line").assign_coords(line=np.arange(lines))
    out = out.assign_coords(turntable_angle=("line", np.arange(lines) * 360.0 / lines))
    return xr.concat([out] * k, "pixel").assign_coords(pixel=np.arange(params.sizes["pixel"] * k))


def measure(chromium, path, params, frames):
    page = chromium.new_page(viewport={"width": 1150, "height": 820})
    errors = []
    page.on("console", lambda m: errors.append(m.text) if m.type in ("error", "warning") else None)
    page.goto(path.as_uri())
    page.wait_for_selector("body[data-ready='1']", state="attached", timeout=600_000)
    first = page.evaluate("window.dichromaViewer.firstFrameMs")
    interactive = statistics.median(page.evaluate(f"window.dichromaViewer.benchmark({frames})"))
    page.close()
    height = render.cylinder_height(360, params.sizes["pixel"], params.sizes["line"])
    page = chromium.new_page(viewport={"width": 360, "height": height})
    page.goto(path.as_uri() + "#width=360")
    page.wait_for_selector("body[data-ready='1']", state="attached", timeout=600_000)
    bare = statistics.median(page.evaluate(f"window.dichromaViewer.benchmark({frames})"))
    page.close()
    return first, interactive, bare, errors


def baseline(params):
    times = []
    for _ in range(5):
        start = time.perf_counter()
        render.cylinder(params, light_deg=30.0, width=360)
        times.append(time.perf_counter() - start)
    return statistics.median(times) * 1e3


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--parameters", type=Path, help="A parameters file (default: the teacup demo's).")
    parser.add_argument("--frames", type=int, default=20)
    parser.add_argument("--tiles", default="1,2,4,8", help="Tilings of the scan along each dim.")
    args = parser.parse_args()
    from importlib.metadata import version as installed

    from playwright.sync_api import sync_playwright

    work = Path(tempfile.mkdtemp(prefix="viewer-speed-"))
    try:
        if args.parameters is None:
            from dichroma.demo import run

            print("running the teacup demo for its estimate ...", flush=True)
            run(work / "teacup", obj="teacup")
            print()
            args.parameters = work / "teacup" / "parameters.nc"
        params = xr.load_dataset(args.parameters)
        browser = shutil.which("chromium") or shutil.which("chromium-browser")
        with sync_playwright() as p:
            chromium = p.chromium.launch(executable_path=browser, args=ARGS)
            version = chromium.version
            print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
            print(f"python {platform.python_version()}, dichroma {__version__}, chromium {version}, ", end="")
            print(f"playwright {installed('playwright')}; WebGL2 on SwiftShader; {args.parameters}")
            print(
                f"{'points':>9} {'bands':>5} {'page MB':>8} {'first frame ms':>15} {'frame ms':>9} "
                f"{'frame ms @360':>14} {'render.cylinder ms':>19} {'ratio':>6}  console"
            )
            for k in (int(t) for t in args.tiles.split(",")):
                scan = tiled(params, k)
                path = work / f"viewer-{k}.html"
                path.write_text(viewer.page(scan))
                first, interactive, bare, errors = measure(chromium, path, scan, args.frames)
                base = baseline(scan)
                points = scan.sizes["line"] * scan.sizes["pixel"]
                print(
                    f"{points:>9} {scan.sizes['wavelength']:>5} {path.stat().st_size / 1e6:>8.2f} {first:>15.0f} "
                    f"{interactive:>9.1f} {bare:>14.1f} {base:>19.1f} {base / bare:>6.2f}  {len(errors)} messages",
                    flush=True,
                )
            chromium.close()
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
