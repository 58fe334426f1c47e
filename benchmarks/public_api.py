"""One fast path per job (issue 15): the public separation and specular fit against the
same stages inside ``dichroma.fit(method="li2007")``, on the same curves, in one run.

- ``fit``: ``dichroma.fit(values, incidence, saturated=..., noise_sd=..., method="li2007")``,
  the fused kernel (separation, F = 1 lobe fit and the model's RMSE per curve);
- ``separate + fit_specular``: ``dichroma.separate`` then ``dichroma.fit_specular`` on its
  specular components, the two public steps of the README's Python section;
- each of the two alone, and both again with the NumPy references
  (``dichroma.config.kernels("numpy")``), once, for scale.

Curves: Table 5.1's (Rd 100, Rs 155, σ 10 over −90…90° every 0.75°) with ±5 % uniform
noise and 30 % saturation, float64 and float32. Each row is the median of eleven calls
after a warm-up call, the four calls taking turns (the machine is shared); the ratio is per-curve throughput of the
public pair over ``fit``'s. Run: ``python benchmarks/public_api.py [--curves 40000]``.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numba
import numpy as np

import dichroma
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC
from dichroma.synthetic.measurements import curves


def median_seconds(calls, repeats=11):
    """Median seconds of each call; the calls alternate within each repeat, so that the load
    of a shared machine falls on all of them alike. A first round compiles and warms."""
    for call in calls.values():
        call()
    times = {name: [] for name in calls}
    for _ in range(repeats):
        for name, call in calls.items():
            start = time.perf_counter()
            call()
            times[name].append(time.perf_counter() - start)
    return {name: float(np.median(t)) for name, t in times.items()}


def row(values, sat, noise):
    """One line of the table: fit against the public pair on the same curves."""
    n = values.shape[0]
    es = dichroma.separate(values, INC, saturated=sat).specular
    timed = {
        "fit": lambda: dichroma.fit(values, INC, saturated=sat, noise_sd=noise, method="li2007"),
        "pair": lambda: dichroma.fit_specular(
            dichroma.separate(values, INC, saturated=sat).specular, INC, saturated=sat, noise_sd=noise
        ),
        "separate": lambda: dichroma.separate(values, INC, saturated=sat),
        "fit_specular": lambda: dichroma.fit_specular(es, INC, saturated=sat, noise_sd=noise, method="li2007"),
    }
    t = median_seconds(timed)
    return (
        f"| {values.dtype.name} | {n / t['fit']:,.0f} | {n / t['pair']:,.0f} | {t['fit'] / t['pair']:.2f} | "
        f"{n / t['separate']:,.0f} | {n / t['fit_specular']:,.0f} |"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--curves", type=int, default=40_000)
    args = parser.parse_args()
    n = args.curves
    c = curves(INC, size=(n,), noise=0.05, saturation=0.3, seed=3)
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}, "
        f"dichroma {dichroma.__version__}; {n} curves of {INC.size} samples, median of 11 calls"
    )
    print()
    print("| dtype | fit(li2007) curves/s | separate + fit_specular curves/s | ratio | separate | fit_specular |")
    print("|---|---|---|---|---|---|")
    for dtype in (np.float64, np.float32):
        print(row(c.reflection.astype(dtype), c.saturated, c.noise_sd))
    with dichroma.config.kernels("numpy"):
        start = time.perf_counter()
        dichroma.fit_specular(
            dichroma.separate(c.reflection, INC, saturated=c.saturated).specular,
            INC,
            saturated=c.saturated,
            noise_sd=c.noise_sd,
        )
        t_ref = time.perf_counter() - start
    print(f"\nthe NumPy references (separate + fit_specular, one call): {n / t_ref:,.0f} curves/s")


if __name__ == "__main__":
    main()
