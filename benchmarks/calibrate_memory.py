"""Memory and time of calibration: streamed Zarr output against in-memory NetCDF.

Simulates a raw acquisition, then calibrates it in fresh processes and prints
their peak resident memory (ru_maxrss) beside the size of the measurement, so
that the bound of issue 3 ("never holds more than a bounded number of captures
in memory") can be seen: the Zarr row should follow the batch (turntable lines of
every capture calibrated at once), the NetCDF row grow with the whole scan.

Run: ``python benchmarks/calibrate_memory.py [--lines 48] [--pixels 48] [--batch 1]``: the default
batch (about 64 MB of raw counts), then ``--batch`` lines.
"""

from __future__ import annotations

import argparse
import json
import platform
import subprocess
import sys
import tempfile
from pathlib import Path

CHILD = """
import json, resource, sys, time
from dichroma.acquisition.calibration import calibrate
start = time.perf_counter()
ds = calibrate(sys.argv[1], output=sys.argv[2], batch=None if sys.argv[3] == "auto" else int(sys.argv[3]))
print(json.dumps({"seconds": time.perf_counter() - start,
                  "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "measurement_mb": (ds["reflection"].nbytes + ds["saturated"].nbytes) / 2**20}))
"""


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=48)
    parser.add_argument("--pixels", type=int, default=48)
    parser.add_argument("--batch", type=int, default=1, help="turntable lines calibrated at once")
    args = parser.parse_args()
    from dichroma import __version__
    from dichroma.synthetic.captures import simulate

    print(f"machine: {platform.machine()}, python {platform.python_version()}, dichroma {__version__}")
    with tempfile.TemporaryDirectory() as tmp:
        manifest = simulate(Path(tmp) / "acq", lines=args.lines, pixels=args.pixels)
        raw_mb = sum(p.stat().st_size for p in (Path(tmp) / "acq" / "captures").glob("*.raw")) / 2**20
        print(f"scan: {args.lines} lines × {args.pixels} pixels × 241 captures, {raw_mb:.0f} MB of raw captures\n")
        print(f"{'output':<8} {'lines':>5} {'seconds':>8} {'peak MB':>8} {'measurement MB':>15}")
        for suffix, batch in ((".zarr", "auto"), (".zarr", args.batch), (".nc", "auto")):
            out = Path(tmp) / f"m{batch}{suffix}"
            run = subprocess.run(
                [sys.executable, "-c", CHILD, str(manifest), str(out), str(batch)],
                capture_output=True,
                text=True,
                check=True,
            )
            r = json.loads(run.stdout.strip().splitlines()[-1])
            print(f"{suffix:<8} {batch:>5} {r['seconds']:8.1f} {r['peak_mb']:8.0f} {r['measurement_mb']:15.0f}")


if __name__ == "__main__":
    main()
