"""Throughput of the estimators (issues 6 and 17): curves per second, cores used and peak
memory of every fit on the same curves, beside baselines measured in the same run.

One run prints, each part in fresh processes (so that peak memory is a measurement's own),
after a line naming the machine, the versions and the commit:

- *kernels*: one read pass over a float32 array (``np.add.reduce``, the memory-bandwidth
  ceiling), li2007's NumPy reference and compiled kernel, a floor under li2007 (the logarithms
  and exponentials it cannot skip, alone) and a ``scipy.optimize.curve_fit`` loop;
- *fits*: every method × model × joint that ``dichroma.fit`` offers (:func:`fits`), each with
  ``normal_tilt=0.0`` and with the tilt free: curves/s, the ratio to li2007 (on the same curves,
  same tilt, timed in the same process just after), the cores the fit call used (process CPU
  time / wall time) and its peak resident memory. Each row's size is set by a pilot call, so
  that the row's (about three) timed calls take about ``--seconds`` together; its curves are a
  prefix of one fixed stream of points (81 bands each: a joint fit takes the points, a per-band
  fit their curves), so every row fits the same curves;
- *loops*, beside each fit: ``scipy.optimize.least_squares`` per curve (per point, for a joint
  fit) of the same model on the unsaturated samples (for the censored fits too: what a user
  would write), started from li2007's estimate (not timed), for ``--seconds / 2``;
- *grid*: the refractive-index search of SPEC §6 against the per-n loop over the exhaustive
  0.001 grid, on the same lobes, with the number of curves whose n is identical;
- *end-to-end*: ``dichroma estimate`` of a generated scan from Zarr (one line per chunk; lines
  × 480 pixels × 81 bands × 241 positions, ``--scale`` of the 576-line teacup);
- *teacup*: the CLI on ``--teacup-lines`` lines of the built-in teacup (480 pixels, 241 light
  positions): ``dichroma simulate``, a plain read of its raw files, ``dichroma calibrate``, and
  ``dichroma estimate`` streamed into Zarr (``--memory``) with li2007, censored and censored
  ``--joint``, and li2007 again on a line-chunked copy of the measurement. Each stage is
  projected to the whole teacup (576 lines: 22.4 M curves) in proportion to its lines,
  start-up included.

Last, PASS/FAIL lines against issue 17's bars (the ratio and core bars from the fits table;
the teacup bars from the projection). A numba cache is warmed before every timed call (a
one-item call, or the teacup's whole pipeline on a slice of the same size), and a fit call during
which numba compiled all the same is timed again, so no compiling is timed.

Run: ``python benchmarks/throughput.py``, with options (docs/scaling.md states the command of
issue 17's baseline, about 25 minutes on 2 shared cores):

- ``--quick``: a smoke run of a few minutes (1 s per fit row, small grid, scan and teacup);
- ``--rows REGEX``: only the fit rows whose name matches (``--rows 'censored'``,
  ``--rows 'li2007|censored( --joint)?, τ 0'``);
- ``--skip-kernels``, ``--skip-fits``, ``--skip-loops``, ``--skip-grid``, ``--skip-end-to-end``,
  ``--skip-teacup``: leave a part out; ``--end-to-end-only`` keeps the end-to-end part alone
  (``--end-to-end-only --scale 1 --memory 2GB`` is the whole teacup-sized scan);
- ``--seconds 3`` (per fit row), ``--curves 81000`` (the kernels' curves, and the most a fit
  row takes), ``--grid-curves 10000``, ``--scale 0.125``, ``--teacup-lines 8``,
  ``--memory 1GB``, ``--workers 1``.

It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
INCIDENCE = "np.linspace(-90.0, 90.0, 241)"
TEACUP_LINES, PIXELS, BANDS = 576, 480, 81
PARTS = ("kernels", "fits", "loops", "grid", "end-to-end", "teacup")
QUICK = dict(seconds=1.0, curves=20000, grid_curves=1000, scale=2 / 576, teacup_lines=2)

# Every snippet starts with this: the same curves, a peak-memory reset and a report line.
SETUP = f"""
import json, resource, time, numpy as np
import dichroma
from dichroma.synthetic import measurements as synth
INC = {INCIDENCE}
BANDS, SEEDED = {BANDS}, 16
SPECTRUM = 0.25 + 0.75 * np.exp(-((np.linspace(400.0, 700.0, BANDS) - 600.0) / 80.0) ** 2)
def points(p):
    # the first p points of one fixed stream, SEEDED points per seed, so that every measurement
    # fits a prefix of the same curves: Rd 20-150 times SPECTRUM, Rs 20-300, sigma 4-20 deg per
    # point, 5 % uniform noise, 30 % saturation
    parts = []
    for k in range(-(-p // SEEDED)):
        rng = np.random.default_rng(k)
        size = (SEEDED, 1)
        c = synth.curves(INC, rd=rng.uniform(20, 150, size) * SPECTRUM, rs=rng.uniform(20, 300, size),
                         sigma=rng.uniform(4, 20, size), noise=0.05, saturation=0.3, seed=k)
        parts.append((c.reflection, c.saturated, c.noise_sd))
    return [np.concatenate(a)[:p] for a in zip(*parts)]
def curves(n):
    v, s, sd = points(-(-n // BANDS))
    return v.reshape(-1, INC.size)[:n], s.reshape(-1, INC.size)[:n], sd.reshape(-1)[:n]
def reset_peak():
    try:
        with open("/proc/self/clear_refs", "w") as f:
            f.write("5")  # Linux: the peak resident memory restarts from the current one
    except OSError:
        pass  # elsewhere the peak is the process's
def peak_mb():
    try:
        with open("/proc/self/status") as f:
            return int(f.read().split("VmHWM:")[1].split()[0]) / 1024
    except OSError:
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
def report(seconds, curves, cores=float("nan"), **more):
    print(json.dumps(dict(seconds=seconds, curves=curves, peak_mb=peak_mb(), cores=cores, **more)))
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
dichroma.fit(values[:10], INC, saturated=sat[:10], noise_sd=noise[:10], normal_tilt=0.0, method="li2007")
times = []
for _ in range(7):  # the median of seven calls: the machine is shared
    t = time.perf_counter()
    dichroma.fit(values, INC, saturated=sat, noise_sd=noise, normal_tilt=0.0, method="li2007")
    times.append(time.perf_counter() - t)
report(float(np.median(times)), N)
""",
    "li2007's logarithms and exponentials alone": """
# a floor under li2007, not an estimator: the transcendental work it cannot skip (a log of every
# lit unsaturated sample for the log ratios, an exp of every lit one for the RMSE), in the same
# vectorised log and exp as the kernel, over all cores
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
    "curve_fit loop (500 curves, scaled)": """
from scipy.optimize import curve_fit
lit = np.abs(INC) < 90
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

# One fit row: after a one-item call (compiling, or loading numba's cache), a pilot sizes the
# row so that its timed calls take about TARGET seconds; cores are CPU time over wall time.
FIT = """
from numba.core import event
JOINT = KW["joint"]
PER = BANDS if JOINT else 1  # curves per item: a point of a joint fit, else a curve
def data(items):
    return points(items) if JOINT else curves(items)
def call(d):
    # (wall, CPU) seconds of one fit of d. The warm-up below cannot foresee every specialisation a
    # larger call needs (a first clipped profile, say), and a fresh cache compiles it inside a timed
    # call: a call during which numba compiled (its "numba:compile" event) is timed again.
    for _ in range(3):
        with event.install_recorder("numba:compile") as compiled:
            start, cpu = time.perf_counter(), time.process_time()
            dichroma.fit(d[0], INC, saturated=d[1], noise_sd=d[2], **KW)
            wall, cpu = time.perf_counter() - start, time.process_time() - cpu
        if not compiled.buffer:
            break
    return wall, cpu
d = data(1)
call((d[0][:, :4], d[1][:, :4], d[2][:, :4]) if JOINT else d)  # compiles, or loads numba's cache
items = 1 if JOINT else 8
reset_peak()
while (pilot := call(data(items)))[0] < 0.25 and items * PER < CAP:
    items = min(4 * items, CAP // PER)
walls, cpus = [], []
if pilot[0] >= TARGET / 3:  # a slow pilot is the row's first timed call, its size the row's
    walls, cpus = [pilot[0]], [pilot[1]]
else:
    items = int(np.clip(items * TARGET / 3 / pilot[0], items, CAP // PER))
d = data(items)
while not walls or (sum(walls) < TARGET and len(walls) < 9):  # about 3 calls; 1 where one call is slow
    wall, cpu = call(d)
    walls.append(wall)
    cpus.append(cpu)
# li2007 on the same curves, in the same process, at once: the row's ratio, whatever its size and the load
v, s, sd = (a.reshape(items * PER, -1) for a in d)
li = dict(method="li2007", normal_tilt=KW.get("normal_tilt"))
dichroma.fit(v[:1], INC, saturated=s[:1], noise_sd=sd[:1, 0], **li)
li_walls = []
for _ in range(3):
    start = time.perf_counter()
    dichroma.fit(v, INC, saturated=s, noise_sd=sd[:, 0], **li)
    li_walls.append(time.perf_counter() - start)
report(float(np.median(walls)), items * PER, sum(cpus) / sum(walls), li2007=float(np.median(li_walls)))
"""

# The loop a user would write beside each fit: least_squares per curve (per point when joint) on the
# unsaturated lit samples, the model of dichroma.models.reflection.reproduce, started from li2007.
LOOP = """
from scipy.optimize import least_squares
from dichroma.models.reflection import fresnel, reproduce
INF = np.inf
# each model's lobe parameters: a start from li2007's Rs and sigma of the item's bands, the
# bounds, and reproduce's keywords for them
LOBES = {
    "lambert": (lambda rs, s: [], [], [], lambda q: dict(model="lambert", rs=0.0, sigma=1.0)),
    "torrance-sparrow": (lambda rs, s: [rs.mean(), s.mean()], [0, 0.05], [INF, 90],
                         lambda q: dict(rs=q[0], sigma=q[1], n=FRESNEL)),
    "torrance-sparrow, n free": (lambda rs, s: [rs.mean(), s.mean(), 1.5], [0, 0.05, 1.3], [INF, 90, 2.0],
                                 lambda q: dict(rs=q[0], sigma=q[1], n=q[2])),
    "two-lobe": (lambda rs, s: [0.8 * rs.mean(), s.mean(), 0.2 * rs.mean(), 3 * s.mean()], [0, 0.05, 0, 0.05],
                 [INF, 90, INF, 90], lambda q: dict(model="two-lobe", rs=q[0], sigma=q[1], rs2=q[2], sigma2=q[3])),
    "coloured": (lambda rs, s: [*rs, s.mean()], [0] * BANDS + [0.05], [INF] * BANDS + [90],
                 lambda q: dict(rs=q[:-1], sigma=q[-1], n=FRESNEL)),
}
for m in ("microfacet", "ggx"):
    LOBES[m] = (lambda rs, s: [s.mean(), 1.5], [0.05, 1.001], [90, 5],
                lambda q, m=m: dict(model=m, rs=1.0, sigma=q[0], n=q[1]))
PER = BANDS if JOINT else 1
ITEMS = 40 if JOINT else 4000
v, s, sd = points(ITEMS) if JOINT else curves(ITEMS)
v, s, sd = v.reshape(ITEMS, PER, -1), s.reshape(ITEMS, PER, -1), sd.reshape(ITEMS, PER)
li = dichroma.fit(v.reshape(-1, INC.size), INC, saturated=s.reshape(-1, INC.size), noise_sd=sd.reshape(-1),
                  normal_tilt=0.0, method="li2007")
start = lambda x, default: np.where(np.isfinite(x), x, default).reshape(ITEMS, PER)
rd0, rs0, s0 = start(li.diffuse_reflectance, 50.0), start(li.specular_reflectance, 100.0), start(li.roughness, 10.0)
if FRESNEL or "n free" in MODEL:
    rs0 = rs0 / fresnel(FRESNEL or 1.5, 0.0)  # li2007's Rs includes F, the model's does not
keep = (np.abs(INC) < 90) & ~s
def sparsity(i, size):
    # joint: a band's Rd (and the coloured lobe's Rs) moves only that band's residuals, so that the
    # finite-difference Jacobian takes a few evaluations, not one per band
    band = np.nonzero(keep[i])[0]
    jac = np.ones((band.size, size), bool)
    for first in [0] + ([PER] if MODEL == "coloured" else []):
        jac[:, first : first + PER] = band[:, None] == np.arange(PER)
    return jac if JOINT else None
def residuals(p, i, lobe):
    q = p[PER:-1] if FREE else p[PER:]
    mu = reproduce(INC, p[:PER], normal_tilt=p[-1] if FREE else 0.0, **lobe(q))
    return ((v[i] - mu) / sd[i][:, None])[keep[i]]
def fit(i, model):
    begin, lower, upper, lobe = LOBES[model]
    lo = np.array([-INF] * PER + lower + [-20.0] * FREE, float)  # the tilt last, when free
    hi = np.array([INF] * PER + upper + [20.0] * FREE, float)
    x0 = np.array([*rd0[i], *begin(rs0[i], s0[i])] + [0.0] * FREE, float)
    x0 = np.clip(x0, np.nextafter(lo, INF), np.nextafter(hi, -INF))
    try:
        least_squares(residuals, x0, bounds=(lo, hi), args=(i, lobe), jac_sparsity=sparsity(i, x0.size))
    except ValueError:  # residuals not finite at the start
        pass
start_time = time.perf_counter()
done = 0
while done < ITEMS and (done == 0 or time.perf_counter() - start_time < TARGET / 2):
    fit(done, MODEL)
    done += 1
report(time.perf_counter() - start_time, done * PER)
"""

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

# A copy of a measurement store with one line per chunk (the layout the estimate reads best).
LINE_CHUNKED = """
import sys, warnings
import xarray as xr
warnings.simplefilter("ignore")
ds = xr.open_zarr(sys.argv[1])
for var in ds.variables.values():
    var.encoding.clear()
dims = ds["reflection"].dims
ds.chunk({d: 1 if d == dims[0] else -1 for d in dims}).to_zarr(sys.argv[2], mode="w")
"""

# The teacup's streamed estimates: name, options of `dichroma estimate`.
ESTIMATES = {
    "li2007": [],
    "censored": ["--method", "censored"],
    "censored --joint": ["--method", "censored", "--joint"],
}

# Issue 17's bars on the fits table: fit, least share of li2007's curves/s (same tilt).
RATIO_BARS = {
    "censored": 0.30,
    "censored --joint": 0.20,
    "censored --model microfacet": 0.10,
    "li2007 --fresnel estimate": 0.30,
}
CORES_BAR = 0.8  # of the machine's cores: 1.6 of 2
TEACUP_BARS = {"censored, streamed": 600.0, "li2007, raw captures to parameters": 900.0}  # seconds, whole teacup


def fits():
    """Every method × model × joint (× a known n where a model takes one) that ``dichroma.fit`` offers,
    each with τ = 0 and with τ free: {row name: keywords of the fit}."""
    from dichroma.fitting.api import METHODS, MODELS, check_fit_options

    options = [("li2007", "torrance-sparrow", False, f) for f in (None, "estimate", 1.5)]
    for method in [m for m in METHODS if m != "li2007"]:
        for joint in (False, True):
            options += [(method, model, joint, None) for model in MODELS] + [(method, "torrance-sparrow", joint, 1.5)]
    rows = {}
    for method, model, joint, fresnel in options:
        try:
            check_fit_options(method, model, joint, fresnel)
        except ValueError:
            continue
        name = " ".join(
            [method]
            + ([f"--model {model}"] if model != "torrance-sparrow" else [])
            + (["--joint"] if joint else [])
            + ([f"--fresnel {fresnel}"] if fresnel is not None else [])
        )
        kw = dict(method=method, model=model, joint=joint, fresnel=fresnel)
        rows[f"{name}, τ 0"] = dict(kw, normal_tilt=0.0)
        rows[f"{name}, τ free"] = kw
    return rows


def loop_key(kw):
    """The scipy loop that stands beside a fit: (model, known n, joint, free tilt)."""
    if kw["fresnel"] == "estimate":
        return "torrance-sparrow, n free", None, False, "normal_tilt" not in kw
    return kw["model"], kw["fresnel"], kw["joint"], "normal_tilt" not in kw


def run(code):
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    return json.loads(result.stdout.strip().splitlines()[-1])


def peak_of(command):
    """Run a command: (seconds, peak RSS in MB of the process tree's largest member, cores used)."""
    start = time.perf_counter()
    wrapped = [
        sys.executable,
        "-c",
        (
            "import json, resource, subprocess, sys;"
            f"r = subprocess.run({[str(c) for c in command]!r}, stdout=subprocess.DEVNULL);"
            "u = resource.getrusage(resource.RUSAGE_CHILDREN);"
            "print(json.dumps([u.ru_maxrss / 1024, u.ru_utime + u.ru_stime])); sys.exit(r.returncode)"
        ),
    ]
    result = subprocess.run(wrapped, capture_output=True, text=True, cwd=ROOT)
    if result.returncode != 0:
        raise RuntimeError(result.stderr[-2000:])
    seconds = time.perf_counter() - start
    peak, cpu = json.loads(result.stdout.strip().splitlines()[-1])
    return seconds, peak, cpu / seconds


def machine():
    """The machine, the versions and the commit, on three lines."""
    import dask
    import numba
    import scipy
    import xarray
    import zarr

    import dichroma

    cpu = platform.processor() or platform.machine()
    try:
        cpu = next(line.split(":", 1)[1].strip() for line in open("/proc/cpuinfo") if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    git = ["git", "-C", str(ROOT)]
    commit = subprocess.run(git + ["rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    dirty = subprocess.run(git + ["status", "--porcelain", "--untracked-files=no"], capture_output=True, text=True)
    return (
        f"machine: {cpu}, {os.cpu_count()} cores, {platform.platform()}; {load()} at "
        f"{time.strftime('%Y-%m-%d %H:%M UTC', time.gmtime())}\n"
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, numba "
        f"{numba.__version__}, xarray {xarray.__version__}, dask {dask.__version__}, zarr {zarr.__version__}, "
        f"dichroma {dichroma.__version__}\n"
        f"commit {commit}{' (with uncommitted changes)' if dirty.stdout.strip() else ''}"
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="A smoke run of a few minutes.")
    parser.add_argument("--seconds", type=float, default=3.0, help="Timed seconds per fit row (a pilot sizes it).")
    parser.add_argument("--rows", default="", help="Only the fit rows whose name matches this regular expression.")
    parser.add_argument("--curves", type=int, default=81000, help="Curves of the kernels; the most a fit row takes.")
    parser.add_argument("--grid-curves", type=int, default=10000, help="Curves of the refractive-index comparison.")
    parser.add_argument("--scale", type=float, default=0.125, help="Scan size as a fraction of 576 teacup lines.")
    parser.add_argument("--teacup-lines", type=int, default=8, help="Lines of the teacup slice (of 576).")
    parser.add_argument("--memory", default="1GB", help="Memory budget of the streamed estimates.")
    parser.add_argument("--workers", type=int, default=1)
    for part in PARTS:
        parser.add_argument(f"--skip-{part}", action="store_true", help=f"Leave out the {part} part.")
    parser.add_argument("--end-to-end-only", action="store_true", help="Only the end-to-end estimate.")
    args = parser.parse_args()
    if args.quick:  # the quick sizes, where an option was left at its default
        for name, value in QUICK.items():
            if getattr(args, name) == parser.get_default(name):
                setattr(args, name, value)
    skip = {part for part in PARTS if getattr(args, f"skip_{part.replace('-', '_')}")}
    if args.end_to_end_only:
        skip = set(PARTS) - {"end-to-end"}

    print("# dichroma throughput")
    print(machine() + "\n")
    if "kernels" not in skip:
        kernel_table(args)
    if "fits" not in skip:
        fit_table(args, loops="loops" not in skip)
    if "grid" not in skip:
        grid_table(args)
    if "end-to-end" not in skip:
        end_to_end(args)
    if "teacup" not in skip:
        teacup(args)


def kernel_table(args):
    """The kernels beside the read pass and the curve_fit loop."""
    print(f"## Kernels on {args.curves} curves of 241 samples (each in a fresh process); {load()}\n")
    print("| kernel | curves/s | × curve_fit loop | % of one read pass | peak RSS MB |")
    print("|---|---|---|---|---|")
    head = f"N = {args.curves}\n" + SETUP + "values, sat, noise = curves(N)\nreset_peak()\n"
    rows = {name: run(head + code) for name, code in KERNELS.items()}
    ceiling = rows["one read pass (float32)"]
    loop = rows["curve_fit loop (500 curves, scaled)"]
    for name, r in rows.items():
        rate = r["curves"] / r["seconds"]
        print(
            f"| {name} | {rate:,.0f} | {rate / (loop['curves'] / loop['seconds']):,.0f} | "
            f"{100 * rate / (ceiling['curves'] / ceiling['seconds']):.2f} | {r['peak_mb']:.0f} |"
        )
    print()


def fit_table(args, loops):
    """Every fit of :func:`fits` with the scipy loop beside it, then the ratio and core bars."""
    from dichroma.fitting.families import AUTO_MODELS

    rows = {name: kw for name, kw in fits().items() if re.search(args.rows, name)}
    print(
        f"## Every fit of dichroma.fit on the same curves ({BANDS} bands a point, 241 light positions; "
        f"each row sized by a pilot to about {args.seconds:g} s of timed calls, at most {args.curves:,} curves)\n"
    )
    print(
        "vs li2007: li2007's time over the fit's on the same curves with the same τ, in the same process "
        "just after; cores: CPU time / wall time of the fit calls; "
        "peak: resident memory during them, the input included. The scipy loop is `least_squares` per curve "
        "(per point when joint, with its Jacobian's sparsity: a band's Rd moves only its band) on the unsaturated "
        "samples (censored fits too), started from li2007; "
        "model auto's is the sum of its candidates' loops (it fits each and keeps the least BIC). "
        "load: the 1-minute load average after the row (other processes share the cores).\n"
    )
    print(
        "| fit | τ | curves per call | curves/s | vs li2007 | cores | peak MB | scipy loop curves/s | × loop | load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    results, loop_rates = {}, {}

    def loop_rate(key):
        if key not in loop_rates:
            model, known, joint, free = key
            if model == "auto":  # it fits every candidate and keeps the least BIC: their times add
                candidates = [m for m in AUTO_MODELS if joint or m != "coloured"]
                loop_rates[key] = 1 / sum(1 / loop_rate((m, None, joint, free)) for m in candidates)
            else:
                head = (
                    f"MODEL = {model!r}\nFRESNEL = {known!r}\nJOINT = {joint}\nFREE = {free}\nTARGET = {args.seconds}\n"
                )
                loop = run(head + SETUP + LOOP)
                loop_rates[key] = loop["curves"] / loop["seconds"]
        return loop_rates[key]

    for name, kw in rows.items():
        head = f"KW = {kw!r}\nCAP = {args.curves}\nTARGET = {args.seconds}\n"
        r = results[name] = run(head + SETUP + FIT)
        r["rate"] = r["curves"] / r["seconds"]
        lr = loop_rate(loop_key(kw)) if loops else np.nan
        print(
            f"| {name.split(', τ ')[0]} | {name.split(', τ ')[1]} | {r['curves']:,} | {figure(r['rate'])} | "
            f"{r['li2007'] / r['seconds']:.3g} | {r['cores']:.2f} | {r['peak_mb']:.0f} | {figure(lr)} | "
            f"{figure(r['rate'] / lr)} | "
            f"{os.getloadavg()[0]:.1f} |",
            flush=True,
        )
    cores = CORES_BAR * os.cpu_count()
    print(f"\nIssue 17's bars on this table (ratios to li2007 on the same curves; cores ≥ {cores:.1f}):\n")
    for fit, bar in RATIO_BARS.items():
        for tilt in ("0", "free"):
            r = results.get(f"{fit}, τ {tilt}")
            if r:
                ratio = r["li2007"] / r["seconds"]
                print(f"- {fit}, τ {tilt}: {ratio:.3g} of li2007 (bar {bar:.2f}) {verdict(ratio >= bar)}")
                print(f"- {fit}, τ {tilt}: {r['cores']:.2f} cores (bar {cores:.1f}) {verdict(r['cores'] >= cores)}")
    busy = [name for name, r in results.items() if r["cores"] >= cores]
    print(f"- fits that used ≥ {cores:.1f} cores: {len(busy)} of {len(results)}\n")


def figure(x):
    """A rate or ratio: whole numbers from 100, three significant digits below."""
    return "—" if np.isnan(x) else f"{x:,.0f}" if x >= 100 else f"{x:.3g}"


def load():
    return "load average " + ", ".join(f"{x:.2f}" for x in os.getloadavg())


def verdict(ok):
    return "PASS" if ok else "FAIL"


def grid_table(args):
    """The n grid's search beside the per-n loop."""
    grid = run(GRID.format(incidence=INCIDENCE, n=args.grid_curves))
    print(f"## Refractive index (SPEC §6) on {grid['curves']:,} lobes, 701 grid values; {load()}\n")
    print("| search | seconds | curves/s | × the per-n loop | identical n |")
    print("|---|---|---|---|---|")
    print(
        f"| closed form + direct refits (median of 3) | {grid['search']:.3f} | "
        f"{grid['curves'] / grid['search']:,.0f} | "
        f"{grid['loop'] / grid['search']:,.0f} | {grid['identical']:,} of {grid['fitted']:,} |"
    )
    print(
        f"| per-n loop over the exhaustive grid | {grid['loop']:.1f} | {grid['curves'] / grid['loop']:,.0f} | 1 | |\n"
    )


CLI = [sys.executable, "-m", "dichroma.cli"]


def end_to_end(args):
    """``dichroma estimate`` of a generated scan from Zarr, with its peak resident memory."""
    lines = max(1, round(TEACUP_LINES * args.scale))
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        scan, out = Path(tmp) / "scan.zarr", Path(tmp) / "params.zarr"
        start = time.perf_counter()
        run_code = SCAN.format(lines=lines, incidence=INCIDENCE, path=scan)
        subprocess.run([sys.executable, "-c", "import numpy as np\n" + run_code], check=True, cwd=ROOT)
        made = time.perf_counter() - start
        curves = lines * PIXELS * BANDS
        size = curves * 241 * 4 / 1e9
        print(
            f"## End to end: {lines} lines × 480 pixels × 81 bands × 241 positions = {curves:,} curves, "
            f"{size:.2f} GB float32 (written in {made:.0f} s); {load()}\n"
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
            CLI + ["estimate", str(warm), "-o", str(Path(tmp) / "warm-out.zarr")], check=True, capture_output=True
        )
        command = CLI + ["estimate", scan, "-o", out, "--memory", args.memory, "--workers", str(args.workers)]
        seconds, peak, cores = peak_of(command)
        print("| estimate (li2007, F = 1) | seconds | curves/s | cores | peak RSS MB |")
        print("|---|---|---|---|---|")
        print(
            f"| --memory {args.memory} --workers {args.workers} | {seconds:.1f} | {curves / seconds:,.0f} | "
            f"{cores:.2f} | {peak:.0f} |\n"
        )


def read_seconds(folder):
    """Seconds of a plain read of every file under ``folder``, the second of two (the cache warm)."""
    files = [p for p in sorted(Path(folder).rglob("*")) if p.is_file()]
    for _ in range(2):
        start = time.perf_counter()
        for path in files:
            with open(path, "rb") as f:
                while f.read(1 << 24):
                    pass
        seconds = time.perf_counter() - start
    return seconds, sum(p.stat().st_size for p in files) / 1e9


def pipeline(folder, lines, pixels, memory):
    """The teacup's stages through the CLI in ``folder``: {stage: (seconds, peak MB, cores)}, and
    (seconds, GB) of a plain read of the raw files."""
    raw, scan, copy = folder / "raw", folder / "scan.zarr", folder / "lines.zarr"

    def estimate(source, options, out):
        return CLI + ["estimate", source, "-o", folder / out, "--memory", memory, *options]

    simulate = CLI + ["simulate", raw, "--object", "teacup", "--lines", str(lines), "--pixels", str(pixels)]
    stages = {"simulate (not in the bars)": peak_of(simulate)}
    read = read_seconds(raw)
    stages["calibrate"] = peak_of(CLI + ["calibrate", raw, "-o", scan])
    for i, (name, options) in enumerate(ESTIMATES.items()):
        stages[f"estimate {name}"] = peak_of(estimate(scan, options, f"p{i}.zarr"))
    subprocess.run([sys.executable, "-c", LINE_CHUNKED, scan, copy], check=True, cwd=ROOT)
    stages["estimate li2007, line-chunked copy"] = peak_of(estimate(copy, [], "copy-out.zarr"))
    return stages, read


def teacup(args):
    """The CLI on a slice of the built-in teacup, each stage projected to the whole teacup: its
    start-up (the same command on one line of 8 pixels) plus the rest in proportion to the lines."""
    lines, factor = args.teacup_lines, TEACUP_LINES / args.teacup_lines
    curves = lines * PIXELS * BANDS
    with tempfile.TemporaryDirectory(dir=ROOT) as tmp:
        # fills numba's cache with what the slice needs, so no compiling is timed (a teacup of 1 line
        # × 8 pixels left the joint fit one specialisation short: about 50 s of compiling on a new cache)
        pipeline(Path(tmp) / "compile", lines, PIXELS, args.memory)
        fixed, _ = pipeline(Path(tmp) / "start-up", 1, 8, args.memory)
        stages, (read, gigabytes) = pipeline(Path(tmp) / "slice", lines, PIXELS, args.memory)
    # a slice too small for its stage's work to stand out of the start-up's noise projects as the start-up
    projected = {name: fixed[name][0] + max(stages[name][0] - fixed[name][0], 0) * factor for name in stages}

    print(
        f"## The teacup through the CLI: a slice of {lines} lines × {PIXELS} pixels × {BANDS} bands × 241 positions "
        f"({curves:,} curves, {gigabytes:.2f} GB of raw captures), projected to the whole teacup "
        f"({TEACUP_LINES} lines, {TEACUP_LINES * PIXELS * BANDS:,} curves); {load()}\n"
    )
    print(
        f"Estimates streamed into Zarr with --memory {args.memory}. Projected: each stage's start-up (the same "
        f"command on a teacup of 1 line × 8 pixels) plus the rest × {factor:g}. A plain read of the raw files "
        f"(the second of two) took {read:.2f} s ({gigabytes / read:.1f} GB/s).\n"
    )
    print("| stage | slice s | start-up s | curves/s | cores | peak RSS MB | whole teacup (projected) |")
    print("|---|---|---|---|---|---|---|")
    for name, (seconds, peak, cores) in stages.items():
        print(
            f"| {name} | {seconds:.1f} | {fixed[name][0]:.1f} | {curves / seconds:,.0f} | {cores:.2f} | {peak:.0f} | "
            f"{projected[name] / 60:.1f} min |"
        )
    censored = projected["estimate censored"]
    raw_to_parameters = projected["calibrate"] + projected["estimate li2007"]
    calibrate_vs_read = stages["calibrate"][0] / read
    layout = stages["estimate li2007"][0] / stages["estimate li2007, line-chunked copy"][0]
    print("\nIssue 17's bars (the first two projected from this slice; the last two on it):\n")
    for name, seconds in (("censored, streamed", censored), ("li2007, raw captures to parameters", raw_to_parameters)):
        bar = TEACUP_BARS[name]
        print(f"- whole teacup, {name}: {seconds / 60:.1f} min (bar {bar / 60:.0f} min) {verdict(seconds < bar)}")
    ok = verdict(calibrate_vs_read <= 40)
    print(f"- calibrate: {calibrate_vs_read:.0f}× a plain read of its raw files (bar 40×) {ok}")
    # the slice's ratio holds the command's start-up (imports, numba's cache: seconds) against a
    # read of a fraction of a second; the whole teacup's holds it once, its read in proportion to the lines
    whole = projected["calibrate"] / (read * factor)
    print(f"  (the whole teacup, projected, start-up once: {whole:.0f}× its plain read {verdict(whole <= 40)})")
    print(f"- li2007 from calibrate's store: {layout:.2f}× the line-chunked copy (bar 1.3×) {verdict(layout <= 1.3)}\n")


if __name__ == "__main__":
    main()
