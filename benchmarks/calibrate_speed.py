"""Speed of ``calibrate`` against a plain read of its raw files, and of a streamed li2007
estimate from the store ``calibrate`` writes against the same estimate from a copy stored one
line per chunk (issue 17).

Simulates a slice of the built-in teacup (``--lines`` turntable steps × ``--pixels`` points ×
241 light positions; 4 × 480 is about 300 MB of raw captures), then, in one run:

- the plain read: every raw file of the acquisition read whole into memory, after one read that
  brings them into the page cache;
- ``calibrate`` of the acquisition into a ``.zarr`` store, in this process (numba compiles
  nothing here); its ratio to the plain read;
- ``dichroma estimate MEASUREMENT -o PARAMS.zarr`` (li2007, streamed) from calibrate's store and
  from a copy of it rechunked to one line per chunk, alternately, each in a fresh process, after
  one estimate that fills numba's cache; the ratio and each run's peak resident memory.

Each figure is the median of ``--repeats`` runs. The machine is shared: read the ratios.

Run: ``python benchmarks/calibrate_speed.py [--lines 4] [--pixels 480] [--repeats 3] [--memory 2GB]``.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ESTIMATE = """
import json, resource, sys, time
from dichroma.cli import app
start = time.perf_counter()
try:
    app(sys.argv[1:], standalone_mode=False)
finally:
    print(json.dumps({"seconds": time.perf_counter() - start,
                      "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}))
"""


def plain_read(files):
    """Seconds to read every file whole into memory."""
    start = time.perf_counter()
    for path in files:
        np.fromfile(path, np.uint8)
    return time.perf_counter() - start


def estimate(measurement, output, memory):
    shutil.rmtree(output, ignore_errors=True)
    run = subprocess.run(
        [sys.executable, "-c", ESTIMATE, "estimate", str(measurement), "-o", str(output), "--memory", memory],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=4)
    parser.add_argument("--pixels", type=int, default=480)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--memory", default="2GB", help="--memory of the estimates")
    parser.add_argument("--raw", type=Path, help="an acquisition folder to use instead of a simulated one")
    args = parser.parse_args()
    import xarray as xr
    import zarr

    import dichroma
    from dichroma.acquisition.calibration import calibrate
    from dichroma.synthetic.captures import simulate

    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, xarray {xr.__version__}, "
        f"zarr {zarr.__version__}, dichroma {dichroma.__version__}; load average {os.getloadavg()[0]:.2f}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        raw = args.raw or tmp / "raw"
        if args.raw is None:
            simulate(raw, obj="teacup", lines=args.lines, pixels=args.pixels)
        files = [p for p in raw.rglob("*") if p.is_file() and p.suffix.lower() != ".hdr" and p.suffix != ".nc"]
        files = [p for p in files if p.name != "acquisition.toml"]
        megabytes = sum(p.stat().st_size for p in files) / 1e6
        print(f"acquisition: {raw}, {len(files)} raw files, {megabytes:.0f} MB\n")

        plain_read(files)  # into the page cache
        reads, calibrations = [], []
        store = tmp / "measurement.zarr"
        for _ in range(args.repeats):
            reads.append(plain_read(files))
            shutil.rmtree(store, ignore_errors=True)
            start = time.perf_counter()
            calibrate(raw, output=store)
            calibrations.append(time.perf_counter() - start)
        read_s, calibrate_s = float(np.median(reads)), float(np.median(calibrations))
        print(f"{'step':<44} {'median s':>9} {'runs':>24} {'MB/s':>7}")
        for name, runs in (("plain read of the raw files (cached)", reads), ("calibrate → .zarr", calibrations)):
            med = float(np.median(runs))
            print(f"{name:<44} {med:9.3f} {' '.join(f'{r:.3f}' for r in runs):>24} {megabytes / med:7.0f}")
        print(f"calibrate / plain read: {calibrate_s / read_s:.1f}×\n")

        ds = xr.open_zarr(store)
        print(f"measurement: {dict(ds['reflection'].sizes)}, stored chunks {ds['reflection'].encoding['chunks']}")
        copy = tmp / "line-chunked.zarr"
        one_line = {d: (1 if d == "line" else -1) for d in ds["reflection"].dims}
        lined = ds.chunk(one_line)
        for name in lined.variables:
            lined[name].encoding.pop("chunks", None)
            lined[name].encoding.pop("preferred_chunks", None)
        lined.to_zarr(copy, mode="w")
        estimate(store, tmp / "warm.zarr", args.memory)  # fills numba's cache
        runs: dict[str, list] = {"calibrate's store": [], "line-chunked copy": []}
        for _ in range(args.repeats):
            for name, source in (("calibrate's store", store), ("line-chunked copy", copy)):
                runs[name].append(estimate(source, tmp / "params.zarr", args.memory))
        print(f"li2007 estimate → .zarr, --memory {args.memory}")
        print(f"{'from':<24} {'median s':>9} {'runs':>24} {'peak MB':>8}")
        medians = {}
        for name, results in runs.items():
            seconds = [r["seconds"] for r in results]
            medians[name] = float(np.median(seconds))
            peak = max(r["peak_mb"] for r in results)
            print(f"{name:<24} {medians[name]:9.2f} {' '.join(f'{s:.2f}' for s in seconds):>24} {peak:8.0f}")
        ratio = medians["calibrate's store"] / medians["line-chunked copy"]
        print(f"calibrate's store / line-chunked copy: {ratio:.2f}×")


if __name__ == "__main__":
    main()
