"""Peak memory of a streamed ``dichroma estimate`` against its ``--memory`` budget (issue 17).

Generates a scan of ``--lines`` × 480 pixels × 81 bands × 241 light positions stored one line
per chunk, as ``dichroma calibrate`` writes it (53 lines is 2.0 GB of float32 reflection), and a
scan of one line of 8 pixels. Each ``dichroma estimate SCAN -o PARAMS.zarr --memory M`` (li2007)
runs in a fresh process, which reports its own peak resident memory (``ru_maxrss``). The fixed
overhead is the peak of the one-line scan: the interpreter, the libraries, the compiled kernels
and their threads, with next to no data. The README states that the peak stays below the budget
plus this overhead; the table shows by how much.

Run: ``python benchmarks/stream_memory.py [--lines 53] [--memory 200MB 500MB 1GB 2GB]``.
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
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from throughput import INCIDENCE, SCAN  # noqa: E402  (the generated teacup-like scan)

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


def estimate(scan, output, memory):
    shutil.rmtree(output, ignore_errors=True)
    run = subprocess.run(
        [sys.executable, "-c", ESTIMATE, "estimate", str(scan), "-o", str(output), "--memory", memory],
        capture_output=True,
        text=True,
        check=True,
    )
    return json.loads(run.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=53)
    parser.add_argument("--memory", nargs="+", default=["200MB", "500MB", "1GB", "2GB"])
    parser.add_argument("--scan", type=Path, help="a scan to use instead of a generated one")
    args = parser.parse_args()
    import dichroma
    from dichroma.stream import parse_memory, plan

    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(f"python {platform.python_version()}, dichroma {dichroma.__version__}; load {os.getloadavg()[0]:.2f}")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        scan = args.scan or tmp / "scan.zarr"
        if args.scan is None:
            code = "import numpy as np\n" + SCAN.format(lines=args.lines, incidence=INCIDENCE, path=scan)
            subprocess.run([sys.executable, "-c", code], check=True)
        small = tmp / "one-line.zarr"
        code = "import numpy as np\n" + SCAN.format(lines=1, incidence=INCIDENCE, path=small)
        subprocess.run([sys.executable, "-c", code.replace("480", "8")], check=True)
        estimate(small, tmp / "warm.zarr", "2GB")  # fills numba's cache
        overhead = estimate(small, tmp / "p.zarr", "2GB")["peak_mb"]
        ds = dichroma.open_measurement(scan)
        print(f"scan: {dict(ds['reflection'].sizes)}, {ds['reflection'].nbytes / 1e9:.2f} GB float32")
        print(f"fixed overhead (peak of a 1-line × 8-pixel estimate): {overhead:.0f} MB\n")
        print(f"{'--memory':>9} {'lines/block':>12} {'seconds':>8} {'peak MB':>8} {'budget + overhead MB':>21}")
        for memory in args.memory:
            _, lines = plan(ds, memory)
            run = estimate(scan, tmp / "p.zarr", memory)
            bound = parse_memory(memory) / 2**20 + overhead
            print(f"{memory:>9} {lines:>12} {run['seconds']:8.1f} {run['peak_mb']:8.0f} {bound:21.0f}")


if __name__ == "__main__":
    main()
