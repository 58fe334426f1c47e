"""One evaluation of each compiled lobe on one curve: its values and derivatives
(``dichroma.kernels.lobes.shapes``), the innermost loop of every full-curve fit.

The curve has 241 samples whose geometry rows are drawn at random in the ranges a scan
gives (so the timing does not depend on a particular object); each lobe is evaluated
``--calls`` times in a compiled loop, and the table gives the median over ``--repeats``
loops of the time per call and per sample. It asserts nothing. Run:
``python benchmarks/lobe_speed.py [--calls 10000] [--repeats 5]``.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np
from numba import njit

import dichroma
from dichroma.kernels import lobes

SAMPLES = 241
#: Each lobe's code and the θ it is evaluated at (``log Rs, log σ``; ``log m, log(n − 1)``).
LOBES = {
    "torrance-sparrow": (lobes.TORRANCE_SPARROW, [0.0, np.log(0.3)]),
    "beckmann": (lobes.BECKMANN, [np.log(0.3), np.log(0.5)]),
    "ggx": (lobes.GGX, [np.log(0.3), np.log(0.5)]),
}


def geometry(rng):
    """Geometry rows of one curve: tangents, cosines and their derivatives in ranges a scan gives."""
    geo = np.zeros((lobes.GEOMETRY_ROWS, SAMPLES))
    geo[lobes.A2] = rng.uniform(0.0, 0.5, SAMPLES)
    geo[lobes.T2] = rng.uniform(0.0, 1.0, SAMPLES)
    geo[lobes.C4] = rng.uniform(0.2, 1.0, SAMPLES)
    geo[lobes.TI] = rng.uniform(0.0, 3.0, SAMPLES)
    geo[lobes.COSD] = rng.uniform(0.5, 1.0, SAMPLES)
    geo[lobes.TR] = 0.1
    for row in (lobes.DA2, lobes.DT2, lobes.DLC4, lobes.DTI, lobes.DTR):
        geo[row] = rng.normal(size=SAMPLES)
    return geo


@njit(cache=False)
def _loop(kind, geo, consts, v, jv, v_tilt, calls):
    total = 0.0
    for _ in range(calls):
        lobes.shapes(kind, geo, consts, v, jv, v_tilt)
        total += v[0]
    return total


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--calls", type=int, default=10000, help="Calls per timed loop.")
    parser.add_argument("--repeats", type=int, default=5, help="Timed loops per lobe (the median is printed).")
    args = parser.parse_args()
    print("# dichroma lobe evaluation: values and derivatives of one curve")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"dichroma {dichroma.__version__} ({os.path.dirname(dichroma.__file__)})\n"
    )
    geo = geometry(np.random.default_rng(0))
    v, jv, v_tilt = np.zeros(SAMPLES), np.zeros((2, SAMPLES)), np.zeros(SAMPLES)
    consts, band_scale = np.zeros(8), np.zeros(1)
    print(f"| lobe | µs per call ({SAMPLES} samples) | ns per sample |")
    print("|---|---|---|")
    for name, (kind, theta) in LOBES.items():
        lobes.prepare(kind, np.array(theta), 1, consts, band_scale)
        _loop(kind, geo, consts, v, jv, v_tilt, 10)  # compiles
        times = []
        for _ in range(args.repeats):
            start = time.perf_counter()
            _loop(kind, geo, consts, v, jv, v_tilt, args.calls)
            times.append((time.perf_counter() - start) / args.calls)
        seconds = float(np.median(times))
        print(f"| {name} | {seconds * 1e6:.2f} | {seconds * 1e9 / SAMPLES:.1f} |")


if __name__ == "__main__":
    main()
