"""Throughput of the estimators (issue 6): curves per second and peak memory of
each kernel on the same curves, beside two baselines measured in the same run:

- one read pass over the same float32 array (``np.add.reduce``): the memory-bandwidth ceiling;
- a floor under li2007: the logarithms and exponentials it cannot skip, alone;
- a loop of ``scipy.optimize.curve_fit`` per curve (the dichromatic model with
  F = 1 on the unsaturated samples): what a user would otherwise write.

Then the refractive-index search of SPEC §6 against the per-n loop over the
exhaustive 0.001 grid, on the same lobes, with the number of curves whose n is
identical.

Last, the end-to-end ``dichroma estimate`` of a generated scan from Zarr (lines ×
480 pixels × 81 bands × 241 light positions, ``--scale`` of the dissertation's
576-line teacup; 1/8 is about 2.8 million curves, 2.7 GB of float32), with its
peak resident memory; a one-line estimate before it fills numba's cache, so that
no compiling is timed. Every measurement runs in a fresh process, so peak memory
is its own.

Run: ``python benchmarks/throughput.py [--curves 81000] [--grid-curves 10000] [--scale 0.125] [--memory 1GB]``;
``--fresnel-only`` measures li2007 beside li2007 with a known and an estimated n, with the cores
each uses (process CPU time over wall time);
``--scale 1`` is the whole teacup (22 million curves, 21.6 GB of float32 written to a temporary store);
``--end-to-end-only`` skips the kernel and grid tables
(``python benchmarks/throughput.py --end-to-end-only --scale 1 --memory 2GB``).
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
INCIDENCE = "np.linspace(-90.0, 90.0, 241)"

# Each snippet builds the same curves (seed 3, ±5 % uniform noise, 30 % saturation) and times its kernel.
SETUP = f"""
import json, resource, time, numpy as np
import dichroma
from dichroma.synthetic import measurements as synth
INC = {INCIDENCE}
N = {{n}}
rng = np.random.default_rng(3)
c = synth.curves(INC, rd=rng.uniform(20, 150, N), rs=rng.uniform(20, 300, N), sigma=rng.uniform(4, 20, N),
                 noise=0.05, saturation=0.3, seed=3)
values, sat, noise = c.reflection, c.saturated, c.noise_sd
def report(seconds, curves, cores=None):
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    print(json.dumps(dict(seconds=seconds, curves=curves, peak_mb=peak, cores=cores)))
def timed(call, repeats):  # the median wall time of the calls and the cores they used (CPU / wall)
    call()
    walls, cpus = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        call()
        walls.append(time.perf_counter() - t); cpus.append(time.process_time() - c)
    return float(np.median(walls)), float(np.median(np.array(cpus) / np.array(walls)))
def li2007(**kwargs):
    return lambda: dichroma.fit(values, INC, saturated=sat, noise_sd=noise, normal_tilt=0.0, method="li2007",
                                **kwargs)
"""

KERNELS = {
    "one read pass (float32)": """
v32 = values.astype(np.float32)
np.add.reduce(v32[:10], axis=-1)
times = []
for _ in range(5):
    t = time.perf_counter(); np.add.reduce(v32, axis=-1); times.append(time.perf_counter() - t)
report(float(np.median(times)), N)
""",
    "li2007, NumPy reference": """
with dichroma.config.kernels("numpy"):
    t = time.perf_counter()
    dichroma.fit(values, INC, saturated=sat, noise_sd=noise, normal_tilt=0.0, method="li2007")
    report(time.perf_counter() - t, N)
""",
    "li2007, compiled": """
seconds, cores = timed(li2007(), 7)  # the median of seven calls: the machine is shared
report(seconds, N, cores)
""",
    "li2007's logarithms and exponentials alone": """
# a floor under li2007, not an estimator: the transcendental work it cannot skip (a log of every
# lit unsaturated sample for the log ratios, an exp of every lit one for the RMSE), in the same
# vectorised log and exp as the kernel, over 2 cores
from numba import njit, prange
from dichroma.kernels import vecmath
@njit(parallel=True, fastmath={"reassoc"}, error_model="numpy")
def logs_and_exps(values, saturated, incidence):
    n, J = values.shape
    out = np.zeros(n)
    for i in prange(n):
        total = 0.0
        for j in range(J):
            v = values[i, j]
            use = (v > 0) & ~saturated[i, j] & (abs(incidence[j]) < 90.0)
            total += vecmath.log(v if use else 1.0) + vecmath.exp(-abs(v) * 1e-3)
        out[i] = total
    return out
logs_and_exps(values[:10], sat[:10], INC)
times = []
for _ in range(7):
    t = time.perf_counter(); logs_and_exps(values, sat, INC); times.append(time.perf_counter() - t)
report(float(np.median(times)), N)
""",
    "li2007, known n (1.5)": """
seconds, cores = timed(li2007(fresnel=1.5), 5)
report(seconds, N, cores)
""",
    "li2007 + n grid (SPEC §6)": """
seconds, cores = timed(li2007(fresnel="estimate"), 5)
report(seconds, N, cores)
""",
    "nonlinear, per wavelength": """
dichroma.fit(values[:10], INC, saturated=sat[:10], noise_sd=noise[:10], normal_tilt=0.0, method="nonlinear")
t = time.perf_counter(); dichroma.fit(values, INC, saturated=sat, noise_sd=noise, normal_tilt=0.0, method="nonlinear")
report(time.perf_counter() - t, N)
""",
    "censored, per wavelength": """
dichroma.fit(values[:10], INC, saturated=sat[:10], noise_sd=noise[:10], normal_tilt=0.0, method="censored")
t = time.perf_counter(); dichroma.fit(values, INC, saturated=sat, noise_sd=noise, normal_tilt=0.0, method="censored")
report(time.perf_counter() - t, N)
""",
    "curve_fit loop (500 curves, scaled)": """
from scipy.optimize import curve_fit
lit = np.abs(INC) < 90
cos = np.cos(np.radians(INC))
def model(theta, rd, rs, sigma):
    return rd * np.cos(np.radians(theta)) + rs * np.exp(-(theta / 2 / sigma) ** 2)
k = 500
t = time.perf_counter()
for i in range(k):
    keep = lit & ~sat[i]
    try:
        curve_fit(model, INC[keep], values[i, keep], p0=(100.0, 150.0, 10.0))
    except RuntimeError:
        pass
report((time.perf_counter() - t) * N / k, N)
""",
}

# The n grid of SPEC §6 on the lobes of curves with a Fresnel term: the search against the
# per-n loop over the exhaustive grid that it replaces (each n one vectorised fit of all curves).
GRID = """
import json, time, numpy as np
from dichroma.synthetic import measurements as synth
from dichroma.models.reflection import fresnel
from dichroma.li2007.refraction import INDEX_GRID, direct_ssd, estimate_refractive_index
from dichroma.li2007.specular import select_lobe
INC = {incidence}
N = {n}
rng = np.random.default_rng(5)
c = synth.curves(INC, 0.0, rng.uniform(2000, 8000, N), rng.uniform(4, 20, N), n=rng.uniform(1.3, 2.0, N),
                 noise=0.02, saturation=0.3, seed=5)
samples = select_lobe(c.reflection, INC, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=np.zeros(N),
                      floor=0.01)
estimate_refractive_index(samples)  # compile
times = []
for _ in range(3):
    t = time.perf_counter(); index, _ = estimate_refractive_index(samples); times.append(time.perf_counter() - t)
t = time.perf_counter()
best, best_ssd = np.full(N, np.nan), np.full(N, np.inf)
theta = np.broadcast_to(samples.theta_i, samples.weight.shape)
for n in INDEX_GRID:
    ssd = direct_ssd(samples.log_value, samples.alpha**2, samples.weight, np.log(fresnel(n, theta)))
    better = ssd < best_ssd
    best[better], best_ssd[better] = n, ssd[better]
loop = time.perf_counter() - t
fitted = ~np.isnan(best)
print(json.dumps(dict(search=float(np.median(times)), loop=loop, curves=N, fitted=int(fitted.sum()),
                      identical=int((index[fitted] == best[fitted]).sum()))))
"""

SCAN = """
import warnings
import numpy as np, dask.array as da, xarray as xr
warnings.simplefilter("ignore")  # Zarr 3 on consolidated metadata
from dichroma.synthetic import measurements as synth
lines, pixels, bands = {lines}, 480, 81
INC = {incidence}
wl = np.linspace(400.0, 700.0, bands)
rd_spectrum = 0.2 + 0.6 * np.exp(-((wl - 600.0) / 80.0) ** 2)
def block(block_info=None):
    (a, b), _, _, _ = block_info[None]["array-location"]
    rng = np.random.default_rng(a)
    rd = rd_spectrum * rng.uniform(0.5, 1.0, (b - a, pixels, 1))
    size = (b - a, pixels, 1)
    c = synth.curves(INC, rd=rd, rs=rng.uniform(0.2, 3.0, size), sigma=rng.uniform(4, 12, size),
                     noise=0.01, noise_model="gaussian", seed=a)
    return c.reflection.astype(np.float32)
shape = (lines, pixels, bands, INC.size)
chunks = ((1,) * lines, (pixels,), (bands,), (INC.size,))
reflection = da.map_blocks(block, dtype=np.float32, chunks=chunks)
ds = xr.Dataset({{"reflection": (("line", "pixel", "wavelength", "incidence"), reflection),
                 "saturated": (("line", "pixel", "wavelength", "incidence"), reflection >= np.float32(2.5))}},
                coords={{"wavelength": wl, "incidence": INC}}, attrs={{"noise_sd": 0.01}})
ds.to_zarr("{path}", mode="w")
"""


def run(code):
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    return json.loads(result.stdout.strip().splitlines()[-1])


def peak_of(command):
    """Run a command, return (seconds, peak RSS in MB of the process tree's largest member)."""
    start = time.perf_counter()
    wrapped = [
        sys.executable,
        "-c",
        (
            "import resource, subprocess, sys;"
            f"r = subprocess.run({command!r});"
            "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024); sys.exit(r.returncode)"
        ),
    ]
    result = subprocess.run(wrapped, capture_output=True, text=True, cwd=ROOT)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    return time.perf_counter() - start, float(result.stdout.strip().splitlines()[-1])


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--curves", type=int, default=81000, help="Curves per kernel measurement.")
    parser.add_argument("--grid-curves", type=int, default=10000, help="Curves of the refractive-index comparison.")
    parser.add_argument("--scale", type=float, default=0.125, help="Scan size as a fraction of 576 teacup lines.")
    parser.add_argument("--memory", default="1GB", help="Memory budget of the end-to-end estimate.")
    parser.add_argument("--workers", type=int, default=1)
    parser.add_argument(
        "--fresnel-only",
        action="store_true",
        help="Only li2007 and li2007 with a known or estimated n, with the cores they use.",
    )
    parser.add_argument(
        "--end-to-end-only",
        action="store_true",
        help="Only the end-to-end estimate (for the whole teacup: --scale 1 --memory 2GB).",
    )
    args = parser.parse_args()
    import dask
    import numba
    import scipy
    import xarray
    import zarr

    import dichroma

    print("# dichroma throughput")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, numba "
        f"{numba.__version__}, xarray {xarray.__version__}, dask {dask.__version__}, zarr {zarr.__version__}, "
        f"dichroma {dichroma.__version__}\n"
    )
    if not args.end_to_end_only:
        kernel_tables(args)
    if not args.fresnel_only:
        end_to_end(args)


def fresnel_table(rows):
    """li2007 with a Fresnel term beside plain li2007, measured in the same run."""
    plain = rows["li2007, compiled"]
    print("\n| li2007 | curves/s | × li2007 | cores used |")
    print("|---|---|---|---|")
    for name in ("li2007, compiled", "li2007, known n (1.5)", "li2007 + n grid (SPEC §6)"):
        r = rows[name]
        rate, ratio = r["curves"] / r["seconds"], plain["seconds"] / r["seconds"]
        print(f"| {name} | {rate:,.0f} | {ratio:.2f} | {r['cores']:.2f} |")


def kernel_tables(args):
    """The kernels beside the read pass and the curve_fit loop, and the n grid beside the per-n loop."""
    if args.fresnel_only:
        print(f"## li2007 with a Fresnel term on {args.curves} curves of 241 samples (each in a fresh process)")
        names = ("li2007, compiled", "li2007, known n (1.5)", "li2007 + n grid (SPEC §6)")
        fresnel_table({name: run(SETUP.format(n=args.curves) + KERNELS[name]) for name in names})
        return
    print(f"## Kernels on {args.curves} curves of 241 samples (each in a fresh process)\n")
    print("| kernel | curves/s | × curve_fit loop | % of one read pass | peak RSS MB |")
    print("|---|---|---|---|---|")
    rows = {name: run(SETUP.format(n=args.curves) + code) for name, code in KERNELS.items()}
    ceiling = rows["one read pass (float32)"]
    loop = rows["curve_fit loop (500 curves, scaled)"]
    for name, r in rows.items():
        rate = r["curves"] / r["seconds"]
        print(
            f"| {name} | {rate:,.0f} | {rate / (loop['curves'] / loop['seconds']):,.0f} | "
            f"{100 * rate / (ceiling['curves'] / ceiling['seconds']):.2f} | {r['peak_mb']:.0f} |"
        )
    fresnel_table(rows)

    grid = run(GRID.format(incidence=INCIDENCE, n=args.grid_curves))
    print(f"\n## Refractive index (SPEC §6) on {grid['curves']:,} lobes, 701 grid values\n")
    print("| search | seconds | curves/s | × the per-n loop | identical n |")
    print("|---|---|---|---|---|")
    print(
        f"| closed form + direct refits (median of 3) | {grid['search']:.3f} | "
        f"{grid['curves'] / grid['search']:,.0f} | "
        f"{grid['loop'] / grid['search']:,.0f} | {grid['identical']:,} of {grid['fitted']:,} |"
    )
    print(f"| per-n loop over the exhaustive grid | {grid['loop']:.1f} | {grid['curves'] / grid['loop']:,.0f} | 1 | |")


def end_to_end(args):
    """``dichroma estimate`` of a generated scan from Zarr, with its peak resident memory."""
    lines = max(1, round(576 * args.scale))
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        scan, out = Path(tmp) / "scan.zarr", Path(tmp) / "params.zarr"
        start = time.perf_counter()
        run_code = SCAN.format(lines=lines, incidence=INCIDENCE, path=scan)
        subprocess.run([sys.executable, "-c", "import numpy as np\n" + run_code], check=True, cwd=ROOT)
        made = time.perf_counter() - start
        curves = lines * 480 * 81
        size = curves * 241 * 4 / 1e9
        print(
            f"\n## End to end: {lines} lines × 480 pixels × 81 bands × 241 positions = {curves:,} curves, "
            f"{size:.2f} GB float32 (written in {made:.0f} s)\n"
        )
        # a first run compiles the float32 kernels (about 20 s) unless numba's cache has them: warm it
        # on one line, so that the timed run measures the estimate
        warm = Path(tmp) / "warm.zarr"
        subprocess.run(
            [sys.executable, "-c", "import numpy as np\n" + SCAN.format(lines=1, incidence=INCIDENCE, path=warm)],
            check=True,
            cwd=ROOT,
        )
        subprocess.run(
            [sys.executable, "-m", "dichroma.cli", "estimate", str(warm), "-o", str(Path(tmp) / "warm-out.zarr")],
            check=True,
            cwd=ROOT,
            capture_output=True,
        )
        command = [
            sys.executable,
            "-m",
            "dichroma.cli",
            "estimate",
            str(scan),
            "-o",
            str(out),
            "--memory",
            args.memory,
            "--workers",
            str(args.workers),
        ]
        seconds, peak = peak_of(command)
        print("| estimate (li2007, F = 1) | seconds | curves/s | peak RSS MB |")
        print("|---|---|---|---|")
        print(
            f"| --memory {args.memory} --workers {args.workers} | {seconds:.1f} | {curves / seconds:,.0f} | "
            f"{peak:.0f} |"
        )


if __name__ == "__main__":
    main()
