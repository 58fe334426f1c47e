"""Speed of the batched fits of issue 5 against the loop a user would otherwise
write: one ``scipy.optimize.least_squares`` per curve (or per point) on the same
objective (the residuals of tests/reference/scipy_fits.py).

Two loops, both started from the converged li2007 estimate of each curve
(computed beforehand and not timed; the batched fits compute their own start, a
3-iteration li2007 separation, inside the timed call) and with scipy's default
tolerances (1e-8, looser than the batched solver's 1e-10):

- *plain*: ``least_squares(residuals, x0)`` with its defaults (trust-region
  reflective, a 2-point finite-difference Jacobian), what a user writes first;
- *tuned*: MINPACK's Levenberg–Marquardt with the analytic Jacobian.

The loops run on a sample of the curves and are scaled to the full count.

Run: ``python benchmarks/fit_speed.py [--repeats 3] [--loop 60]``. It prints
a table of median times and ratios; it asserts nothing.

``--bars`` prints instead the fits of issue 17 against li2007 in one run, on the curves
of ``benchmarks/throughput.py`` (241 light positions, ±5 % noise, 30 % saturated; the
microfacet fit on curves of its own model, drawn alike): each fit's curves per second
(the median of ``--repeats`` calls, after a call that compiles), its ratio to li2007's
and the cores it used (process CPU time over wall time):
``python benchmarks/fit_speed.py --bars [--curves 20000] [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import functools
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import numba
import numpy as np
import scipy
from scipy.optimize import least_squares
from scipy.special import log_ndtr

import dichroma
from dichroma.models.reflection import microfacet
from dichroma.synthetic import measurements as synth
from dichroma.synthetic.captures import _spectra

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.reference import scipy_fits  # noqa: E402

INC = synth.DISSERTATION_INCIDENCE


def timed(fn, repeats):
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times)


def user_residuals(params, y, saturated, sd, method, model, diffuse):
    """The residuals a user would write for one point (B, J), τ = 0, parameters as
    in :func:`tests.reference.scipy_fits.pack`: Rd per band, then (Rs, σ) or (m, n)."""
    bands = y.shape[0]
    lit = np.abs(INC) < 90.0
    rd, a, b = (params[:bands], params[bands], params[bands + 1]) if diffuse else (0.0, params[0], params[1])
    if model == "torrance-sparrow":
        lobe = a * np.exp(-((INC / 2.0 / b) ** 2))
    else:
        lobe = microfacet(INC, a, b)
    mu = np.atleast_1d(rd)[:, None] * np.cos(np.radians(INC)) + lobe
    s = np.asarray(sd, float)[:, None] * np.ones_like(y)
    z = (y - mu) / s
    if method == "nonlinear":
        return z[lit & ~saturated]
    free = lit & ~saturated
    return np.concatenate([z[free], np.sqrt(-2.0 * log_ndtr(-z[lit & saturated]))])


def cases(n_curves, n_points):
    """(name, batched call, loop over k items, items in the batch, curves per item)."""
    table_5_1 = synth.curves(INC, size=(n_curves,), noise=7.36, noise_model="gaussian", saturation=0.3, seed=1)
    table_6_1 = synth.curves(
        INC, rd=0.0, rs=255.0, sigma=10.0, size=(n_curves,), noise=7.36, noise_model="gaussian", saturation=0.5, seed=2
    )
    rd81 = 100.0 * _spectra(np.linspace(400.0, 700.0, 81))[0]["moderate red"]
    joint = synth.curves(INC, rd=rd81, size=(n_points,), noise=7.36, noise_model="gaussian", saturation=0.5, seed=3)
    rd31 = 0.7 * _spectra(np.linspace(400.0, 700.0, 31))[0]["moderate red"]
    clean = synth.curves(INC, rd=rd31, rs=1.0, sigma=10.0, n=1.5, model="microfacet").clean
    sd31 = 0.02 * clean.max(axis=-1)
    rng = np.random.default_rng(4)
    noisy = clean + rng.normal(size=(n_points,) + clean.shape) * sd31[:, None]
    ceiling = 0.5 * clean.max(axis=-1, keepdims=True)
    micro = (np.minimum(noisy, ceiling), noisy >= ceiling)

    def loop(values, saturated, sd, method, model, starts, diffuse=True):
        def tuned(k):
            for i in range(k):
                scipy_fits.fit_point(values[i], INC, saturated[i], sd, 0.0, method, model, diffuse, starts[i], tol=1e-8)

        def plain(k):
            for i in range(k):
                least_squares(user_residuals, starts[i], args=(values[i], saturated[i], sd, method, model, diffuse))

        return plain, tuned

    def per_curve(data, method, diffuse):
        li = dichroma.fit(
            data.reflection,
            INC,
            saturated=data.saturated,
            noise_sd=7.36,
            normal_tilt=0.0,
            method="li2007",
            diffuse=diffuse,
        )
        starts = np.column_stack(
            ([li.diffuse_reflectance] if diffuse else []) + [li.specular_reflectance, li.roughness]
        )
        return loop(
            data.reflection[:, None, :],
            data.saturated[:, None, :],
            np.array([7.36]),
            method,
            "torrance-sparrow",
            starts,
            diffuse,
        )

    def per_point(values, saturated, sd, model):
        li = dichroma.fit(values, INC, saturated=saturated, noise_sd=sd, normal_tilt=0.0, method="li2007")
        rs, sigma = np.nanmedian(li.specular_reflectance, axis=1), np.nanmedian(li.roughness, axis=1)
        if model == "microfacet":
            m = np.radians(sigma)
            f0 = np.sqrt(np.clip(4 * m**2 * rs, 1e-4, 0.5))
            rs, sigma = m, (1 + f0) / (1 - f0)
        return loop(values, saturated, sd, "censored", model, np.column_stack([li.diffuse_reflectance, rs, sigma]))

    yield (
        "full curve, censored",
        lambda: dichroma.fit(
            table_5_1.reflection, INC, saturated=table_5_1.saturated, noise_sd=7.36, normal_tilt=0.0, method="censored"
        ),
        per_curve(table_5_1, "censored", True),
        n_curves,
        1,
    )
    yield (
        "full curve, nonlinear",
        lambda: dichroma.fit(
            table_5_1.reflection, INC, saturated=table_5_1.saturated, noise_sd=7.36, normal_tilt=0.0, method="nonlinear"
        ),
        per_curve(table_5_1, "nonlinear", True),
        n_curves,
        1,
    )
    yield (
        "specular only, censored",
        lambda: dichroma.fit_specular(
            table_6_1.reflection, INC, saturated=table_6_1.saturated, noise_sd=7.36, normal_tilt=0.0, method="censored"
        ),
        per_curve(table_6_1, "censored", False),
        n_curves,
        1,
    )
    yield (
        "joint, 81 bands, censored",
        lambda: dichroma.fit(
            joint.reflection,
            INC,
            saturated=joint.saturated,
            noise_sd=7.36,
            normal_tilt=0.0,
            joint=True,
            method="censored",
        ),
        per_point(joint.reflection, joint.saturated, np.full(81, 7.36), "torrance-sparrow"),
        n_points,
        81,
    )
    yield (
        "microfacet joint, 31 bands",
        lambda: dichroma.fit(
            micro[0],
            INC,
            saturated=micro[1],
            noise_sd=sd31,
            normal_tilt=0.0,
            model="microfacet",
            joint=True,
            method="censored",
        ),
        per_point(micro[0], micro[1], sd31, "microfacet"),
        n_points,
        31,
    )


def bar_cases(n_curves):
    """(name, fit, curves) of the ``--bars`` table: the throughput curves of
    ``benchmarks/throughput.py``, per band and as joint points of 16 bands (the same
    distributions); ``fit(k)`` fits the first ``k`` curves."""
    rng = np.random.default_rng(3)
    inc = np.linspace(-90.0, 90.0, 241)
    c = synth.curves(
        inc,
        rd=rng.uniform(20, 150, n_curves),
        rs=rng.uniform(20, 300, n_curves),
        sigma=rng.uniform(4, 20, n_curves),
        noise=0.05,
        saturation=0.3,
        seed=3,
    )
    values, sat, noise = c.reflection, c.saturated, c.noise_sd
    bands = 16
    points = n_curves // bands
    joint = synth.curves(
        inc,
        rd=rng.uniform(20, 150, (points, bands)),
        rs=np.repeat(rng.uniform(20, 300, (points, 1)), bands, axis=1),
        sigma=np.repeat(rng.uniform(4, 20, (points, 1)), bands, axis=1),
        noise=0.05,
        saturation=0.3,
        seed=4,
    )
    # the microfacet models have no free magnitude: their own curves (Rs = 1 the scale of the lobe)
    micro = synth.curves(
        inc,
        rd=rng.uniform(0.2, 0.8, n_curves),
        rs=1.0,
        sigma=rng.uniform(4, 20, n_curves),
        n=rng.uniform(1.3, 2.0, n_curves),
        model="microfacet",
        noise=0.05,
        saturation=0.3,
        seed=5,
    )
    fit = functools.partial(dichroma.fit, incidence=inc)
    yield (
        "li2007",
        lambda k: fit(values[:k], saturated=sat[:k], noise_sd=noise[:k], normal_tilt=0.0, method="li2007"),
        n_curves,
    )
    yield (
        "censored, normal_tilt=0",
        lambda k: fit(values[:k], saturated=sat[:k], noise_sd=noise[:k], normal_tilt=0.0, method="censored"),
        n_curves,
    )
    yield (
        "censored, free tilt",
        lambda k: fit(values[:k], saturated=sat[:k], noise_sd=noise[:k], method="censored"),
        n_curves // 4,  # the slower fits on the first curves: the rates are per curve
    )
    yield (
        "censored microfacet, normal_tilt=0",
        lambda k: fit(
            micro.reflection[:k],
            saturated=micro.saturated[:k],
            noise_sd=micro.noise_sd[:k],
            normal_tilt=0.0,
            method="censored",
            model="microfacet",
        ),
        n_curves // 10,
    )
    yield (
        f"censored joint ({bands} bands), normal_tilt=0",
        lambda k: fit(
            joint.reflection[: k // bands],
            saturated=joint.saturated[: k // bands],
            noise_sd=joint.noise_sd[: k // bands],
            normal_tilt=0.0,
            method="censored",
            joint=True,
        ),
        points * bands,
    )


def bars(n_curves, repeats):
    """The ``--bars`` table (module docstring)."""
    print("| fit | curves | curves/s (median) | vs li2007 | cores |")
    print("|---|---|---|---|---|")
    reference = None
    for name, fit, curves in bar_cases(n_curves):
        fit(64)  # compiles, or loads numba's cache
        walls, cpus = [], []
        for _ in range(repeats):
            wall, cpu = time.perf_counter(), time.process_time()
            fit(curves)
            walls.append(time.perf_counter() - wall)
            cpus.append(time.process_time() - cpu)
        rate = curves / statistics.median(walls)
        reference = reference or rate
        cores = statistics.median(c / w for c, w in zip(cpus, walls, strict=True))
        print(f"| {name} | {curves} | {rate:,.0f} | {rate / reference:.2f} | {cores:.2f} |", flush=True)


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--curves", type=int, default=8100, help="Curves per per-wavelength batch.")
    parser.add_argument("--points", type=int, default=100, help="Points per joint batch.")
    parser.add_argument("--loop", type=int, default=60, help="Curves (or points, / 10) the scipy loop runs.")
    parser.add_argument("--bars", action="store_true", help="The fits of issue 17 against li2007 (module docstring).")
    args = parser.parse_args()
    print("# dichroma fit speed: batched solver vs a scipy.optimize.least_squares loop")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"numba {numba.__version__}, dichroma {dichroma.__version__}, kernels {dichroma.config.backend()}\n"
    )
    if args.bars:
        bars(args.curves if args.curves != 8100 else 20000, args.repeats)
        return
    print(
        "| fit | items × bands | batched s (median) | µs per curve | plain loop ms per item | speed-up | "
        "tuned loop ms per item | speed-up |"
    )
    print("|---|---|---|---|---|---|---|---|")
    for name, batched, (plain, tuned), items, per_item in cases(args.curves, args.points):
        t_batch = timed(batched, args.repeats) / items
        k = args.loop if per_item == 1 else max(args.loop // 10, 2)
        t_plain = timed(functools.partial(plain, k), 1) / k
        t_tuned = timed(functools.partial(tuned, k), 1) / k
        print(
            f"| {name} | {items} × {per_item} | {t_batch * items:.3f} | {1e6 * t_batch / per_item:.1f} | "
            f"{1e3 * t_plain:.2f} | {t_plain / t_batch:.0f}× | {1e3 * t_tuned:.2f} | {t_tuned / t_batch:.0f}× |"
        )


if __name__ == "__main__":
    main()
