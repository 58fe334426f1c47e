"""Speed of whole-measurement estimation (issue 2's bar: 100 × 81 × 241).

Prints a table of median wall times over repeats, with the machine and the
versions, and ratios against two baselines measured in the same run:

- ``np.log`` over the whole reflection array (what one pass of memory costs);
- the loop-based reference of SPEC §4–§6 (tests/reference/li2007_loop.py) on a
  sample of curves, scaled to the full count: the cost without vectorisation.

Run: ``python benchmarks/speed.py [--repeats 5] [--reference-curves 40]``.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import scipy
import xarray as xr

import dichroma
from dichroma.synthetic.measurements import measurement

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), min(times)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--reference-curves", type=int, default=40)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    wavelengths = np.linspace(380, 780, 81)
    rd = 0.2 + 0.6 * rng.random((10, 10, 81))
    ds, _ = measurement(
        rd=rd,
        rs=rng.uniform(1, 4, (10, 10)),
        sigma=rng.uniform(4, 12, (10, 10)),
        wavelengths=wavelengths,
        shape=(10, 10),
        normal_tilt=0.0,
        noise=0.02,
        saturation=0.3,
        seed=1,
    )
    ds_free = ds.drop_vars("normal_tilt")  # tilt estimated per curve from its peak
    ds_points = ds.assign_coords(normal_tilt=(("line", "pixel"), rng.uniform(-5, 5, (10, 10))))
    n_curves = 100 * 81

    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"xarray {xr.__version__}, dichroma {dichroma.__version__}"
    )
    print(
        f"measurement: 100 points × 81 wavelengths × 241 light positions = {n_curves} curves; "
        f"median of {args.repeats} repeats\n"
    )

    values = ds["reflection"].values.astype(float)
    base, _ = timed(lambda: np.log(np.abs(values) + 1.0), args.repeats)

    from tests.reference import li2007_loop as ref

    inc = ds["incidence"].values
    flat = values.reshape(-1, inc.size)
    sat = ds["saturated"].values.reshape(-1, inc.size)
    pick = rng.choice(n_curves, args.reference_curves, replace=False)

    def reference():
        for i in pick:
            sep = ref.separate_curve(flat[i], inc, saturated=sat[i], tilt=0.0)
            if sep["ok"]:
                ref.fit_specular_curve(sep["specular"], inc, saturated=sat[i], tilt=0.0)

    ref_time = timed(reference, 1)[0] * n_curves / args.reference_curves

    rows = [("np.log over the array (baseline)", base)]
    for label, data, fresnel in [
        ("estimate, fresnel=None, tilt given", ds, None),
        ("estimate, fresnel=None, tilt estimated", ds_free, None),
        ("estimate, fresnel='estimate', tilt given", ds, "estimate"),
        ("estimate, fresnel='estimate', tilt estimated", ds_free, "estimate"),
        ("estimate, fresnel='estimate', 100 distinct tilts", ds_points, "estimate"),
    ]:
        rows.append(
            (label, timed(lambda data=data, fresnel=fresnel: dichroma.estimate(data, fresnel=fresnel), args.repeats)[0])
        )
    rows.append((f"loop reference, fresnel=None (from {args.reference_curves} curves)", ref_time))

    width = max(len(r[0]) for r in rows)
    print(f"{'what':<{width}}  {'median s':>9}  {'× np.log':>9}  {'curves/s':>10}")
    for label, seconds in rows:
        print(f"{label:<{width}}  {seconds:9.3f}  {seconds / base:9.1f}  {n_curves / seconds:10.0f}")
    print(f"\nvectorised fresnel=None vs the loop reference: {ref_time / rows[1][1]:.0f}× faster")


if __name__ == "__main__":
    main()
