"""Accuracy of every estimator on the same data, beside the dissertation's
figures and the Cramér–Rao bound (issue 5).

Sections, each one table:

1. Table 6.1 curves (specular only, Rs = 255, σ = 10°, 241 positions), saturation
   0–90 %. Every draw is one point of 81 bands: the same curve with independent
   noise in each band. The per-wavelength methods (li2007, nonlinear, censored)
   fit every band alone; ``joint`` fits the 81 bands of a point together.
   Two noise protocols: ±5 % uniform added after clipping (the dissertation's
   order, flags from the generator), and Gaussian of the same SD (7.36) added
   before clipping (a real sensor, flags from the clipping). For the Gaussian
   rows, the Cramér–Rao bound of one band (censored, and dropping saturated
   samples) and of 81 bands, and each method's RMSE as a ratio to its bound.
2. Full curves of Table 5.1 (Rd, Rs, σ = 100, 155, 10, ±5 % uniform): the
   li2007 separation and fit against the full-curve fits.
3. Joint fits over 81 bands with Rd(λ) of a ColorChecker patch, ±5 % noise, 50 %
   saturation per band, against per-wavelength li2007.
4. The microfacet model on calibrated curves of a dielectric: n ∈ {1.3, 1.5, 1.7,
   2.0} × σ ∈ {5, 10, 20}°, Gaussian noise of 2 % of each band's peak,
   saturation 0 and 50 %: median |n − n_true| and coverage of the 95 % interval.
5. The li2007 n grid on the Table 6.3 protocol: how often n is wrong, and how
   often it is wrong with an interval that excludes the truth.

Run: ``python benchmarks/accuracy.py [--draws 200] [--plot docs/accuracy.png]
[--json results.json]``. ``--quick`` runs small sizes to check the script.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

import numpy as np
import scipy
import xarray as xr

import dichroma
from dichroma.fitting.cramer_rao import cramer_rao
from dichroma.models.reflection import fresnel
from dichroma.synthetic import measurements as synth
from dichroma.synthetic.captures import _spectra
from dichroma.synthetic.experiments import PUBLISHED

INC = synth.DISSERTATION_INCIDENCE
LEVELS = np.round(np.arange(0.0, 0.91, 0.1), 1)
SD = 0.05 * 255.0 / np.sqrt(3.0)  # 7.36, the SD of ±5 % uniform noise on a peak of 255
BANDS = 81
PER_WAVELENGTH = ("li2007", "nonlinear", "censored")


def header():
    print("# dichroma accuracy benchmark")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"xarray {xr.__version__}, dichroma {dichroma.__version__}"
    )
    print()


def stats(estimate, truth):
    """Median, mean and SD of the % errors |est − true|/true, RMSE in % and the failure count."""
    est = np.asarray(estimate, dtype=float).ravel()
    ok = np.isfinite(est)
    err = 100.0 * np.abs(est[ok] - truth) / truth
    rel = 100.0 * (est[ok] - truth) / truth
    if not ok.any():
        return dict(median=np.nan, mean=np.nan, sd=np.nan, rmse=np.nan, failed=int((~ok).sum()))
    return dict(
        median=float(np.median(err)),
        mean=float(err.mean()),
        sd=float(rel.std()),
        rmse=float(np.sqrt(np.mean(rel**2))),
        failed=int((~ok).sum()),
    )


def print_table(title, columns, rows, notes=()):
    print(f"## {title}")
    widths = [max(len(str(c)), *(len(_fmt(r[i])) for r in rows)) for i, c in enumerate(columns)]
    print("| " + " | ".join(str(c).rjust(w) for c, w in zip(columns, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in rows:
        print("| " + " | ".join(_fmt(v).rjust(w) for v, w in zip(r, widths)) + " |")
    for note in notes:
        print(f"\n{note}")
    print()


def _fmt(v):
    if isinstance(v, float):
        return "nan" if not np.isfinite(v) else (f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}")
    return str(v)


# --------------------------------------------------------------------------- 1. Table 6.1 curves


def specular_draws(level, noise_model, draws, seed):
    """Points of 81 bands of the Table 6.1 curve; returns (values, saturated, noise_sd)."""
    clean = np.broadcast_to(synth.curves(INC, rd=0.0, rs=255.0, sigma=10.0).clean, (draws, BANDS, INC.size))
    if noise_model == "uniform":
        data = synth.degrade(
            clean, noise=0.05, noise_model="uniform", saturation=level or None, order="dissertation", seed=seed
        )
        return data.reflection, data.saturated, data.noise_sd
    data = synth.degrade(clean, noise=SD, noise_model="gaussian", saturation=level or None, seed=seed)
    return data.reflection, data.saturated, np.full(clean.shape[:-1], SD)


def section_specular(draws, seed):
    results = {}
    for noise_model in ("uniform", "gaussian"):
        for i, level in enumerate(LEVELS):
            values, saturated, noise = specular_draws(level, noise_model, draws, seed + 1000 * i)
            row = {}
            for method in PER_WAVELENGTH:
                r = dichroma.fit_specular(
                    values, INC, saturated=saturated, noise_sd=noise, normal_tilt=0.0, method=method
                )
                row[method] = (stats(r.specular_reflectance, 255.0), stats(r.roughness, 10.0))
            joint = dichroma.fit(
                values,
                INC,
                saturated=saturated,
                noise_sd=noise,
                normal_tilt=0.0,
                method="censored",
                joint=True,
                diffuse=False,
            )
            row["joint"] = (stats(joint.specular_reflectance, 255.0), stats(joint.roughness, 10.0))
            if noise_model == "gaussian":
                ceiling = (1 - level) * 255.0 if level else None
                one = cramer_rao(INC, rd=[0.0], rs=255.0, sigma=10.0, noise_sd=SD, ceiling=ceiling, diffuse=False)
                drop = cramer_rao(
                    INC, rd=[0.0], rs=255.0, sigma=10.0, noise_sd=SD, ceiling=ceiling, diffuse=False, censored=False
                )
                many = cramer_rao(
                    INC, rd=np.zeros(BANDS), rs=255.0, sigma=10.0, noise_sd=SD, ceiling=ceiling, diffuse=False
                )
                row["bound"] = {
                    name: (100 * b["specular_reflectance"] / 255.0, 100 * b["roughness"] / 10.0)
                    for name, b in (("censored", one), ("dropping", drop), ("joint", many))
                }
            results[(noise_model, float(level))] = row

    methods = PER_WAVELENGTH + ("joint",)
    for noise_model, label in (
        ("uniform", "±5 % uniform, dissertation's order (clip, then noise)"),
        ("gaussian", "Gaussian SD 7.36, physical order (noise, then clip)"),
    ):
        for p, (name, truth, published) in enumerate(
            (("Rs", 255.0, PUBLISHED["6.1"][0]), ("σ", 10.0, PUBLISHED["6.1"][1]))
        ):
            columns = ["level %"]
            for m in methods:
                columns += [f"{m} med", f"{m} mean", f"{m} SD"]
            columns += ["Li 2007 (1 draw)"]
            if noise_model == "gaussian":
                columns += ["CRB drop", "CRB cens", "CRB joint"] + [f"{m}/CRB" for m in methods]
            rows = []
            for i, level in enumerate(LEVELS):
                row = results[(noise_model, float(level))]
                line = [int(round(100 * level))]
                for m in methods:
                    s = row[m][p]
                    line += [s["median"], s["mean"], s["sd"]]
                line += [100 * abs(published[i] - truth) / truth]
                if noise_model == "gaussian":
                    b = row["bound"]
                    line += [b["dropping"][p], b["censored"][p], b["joint"][p]]
                    line += [row[m][p]["rmse"] / (b["joint"][p] if m == "joint" else b["censored"][p]) for m in methods]
                rows.append(line)
            print_table(
                f"1{'ab'[p]}. Table 6.1 curves, {label}: % error of {name}, {draws} draws × {BANDS} bands",
                columns,
                rows,
                notes=[
                    "med/mean: median and mean of |error|; SD: of the signed error. Per-wavelength methods: "
                    f"{draws * BANDS} curves; joint: {draws} points of {BANDS} bands. Li 2007: the "
                    "dissertation's single draw (Table 6.1, its noise order). CRB: Cramér–Rao SD in % for one "
                    "band dropping saturated samples, one band censored, and 81 bands censored; method/CRB: "
                    "RMSE over the bound (joint over the 81-band bound, the others over the one-band censored "
                    "bound)."
                ]
                if noise_model == "gaussian"
                else [
                    "med/mean: median and mean of |error|; SD: of the signed error. Li 2007: the dissertation's "
                    "single draw."
                ],
            )
    return results


# --------------------------------------------------------------------------- 2. Table 5.1 full curves


def section_full_curve(draws, seed):
    c = synth.curves(INC, size=(draws * 20,), noise=0.05, seed=seed)
    rows, out = [], {}
    for method in PER_WAVELENGTH:
        start = time.perf_counter()
        r = dichroma.fit(c.reflection, INC, noise_sd=c.noise_sd, normal_tilt=0.0, method=method)
        elapsed = time.perf_counter() - start
        s = [stats(r.diffuse_reflectance, 100.0), stats(r.specular_reflectance, 155.0), stats(r.roughness, 10.0)]
        out[method] = s
        rows.append([method] + [x[k] for x in s for k in ("mean", "median", "sd")] + [elapsed])
    print_table(
        f"2. Full curves of Table 5.1 (Rd, Rs, σ = 100, 155, 10; ±5 % uniform), {draws * 20} curves",
        ["method", "Rd mean", "Rd med", "Rd SD", "Rs mean", "Rs med", "Rs SD", "σ mean", "σ med", "σ SD", "time s"],
        rows,
        notes=[
            "% errors; mean and median of |error|, SD of the signed error. Li 2007 (one draw, threshold "
            f"mean): Rd {PUBLISHED['5.1']['mean']}, i.e. 0.54 %."
        ],
    )
    return out


# --------------------------------------------------------------------------- 3. joint, 81 bands


def section_joint(draws, seed):
    rd = 100.0 * _spectra(np.linspace(400.0, 700.0, BANDS))[0]["moderate red"]
    c = synth.curves(INC, rd=rd, rs=155.0, sigma=10.0, size=(draws,), noise=0.05, saturation=0.5, seed=seed)
    peak = c.clean[0].max(axis=-1)
    sd = 0.05 * peak / np.sqrt(3.0)
    bound = cramer_rao(INC, rd=rd, rs=155.0, sigma=10.0, noise_sd=sd, ceiling=0.5 * peak)
    fits = {
        "li2007 per band": dichroma.fit(
            c.reflection, INC, saturated=c.saturated, noise_sd=sd, normal_tilt=0.0, method="li2007"
        ),
        "censored per band": dichroma.fit(
            c.reflection, INC, saturated=c.saturated, noise_sd=sd, normal_tilt=0.0, method="censored"
        ),
        "censored joint": dichroma.fit(
            c.reflection, INC, saturated=c.saturated, noise_sd=sd, normal_tilt=0.0, method="censored", joint=True
        ),
    }
    rows, out = [], {}
    for name, r in fits.items():
        line = [name]
        for param, truth in (("specular_reflectance", 155.0), ("roughness", 10.0)):
            values = getattr(r, param)
            per_band = stats(values, truth)["rmse"]
            point = stats(np.nanmean(values, axis=-1) if values.ndim == 2 else values, truth)["rmse"]
            line += [per_band, point, point / (100 * bound[param] / truth)]
            out[(name, param)] = (per_band, point)
        rd_err = stats(r.diffuse_reflectance / rd, 1.0)
        line += [rd_err["mean"]]
        rows.append(line)
    print_table(
        f"3. Joint fit, {BANDS} bands, Rd(λ) = 100 × ColorChecker 'moderate red', Rs = 155, σ = 10, ±5 % noise, "
        f"50 % saturation, {draws} points",
        [
            "method",
            "Rs RMSE/band",
            "Rs RMSE/point",
            "point/CRB",
            "σ RMSE/band",
            "σ RMSE/point",
            "point/CRB",
            "Rd mean |err|",
        ],
        rows,
        notes=[
            f"RMSE in %. /band: over every band's own estimate; /point: of the per-point value (the SPEC §5.5 mean "
            f"over bands for per-band methods). Joint CRB (censored, Gaussian of the same SD): Rs "
            f"{100 * bound['specular_reflectance'] / 155:.3g} %, σ {100 * bound['roughness'] / 10:.3g} %."
        ],
    )
    return out


# --------------------------------------------------------------------------- 4. microfacet


def section_microfacet(draws, seed, bands=31):
    rd = 0.7 * _spectra(np.linspace(400.0, 700.0, bands))[0]["moderate red"]
    rows, out = [], {}
    for n_true in (1.3, 1.5, 1.7, 2.0):
        for sigma in (5.0, 10.0, 20.0):
            for level in (0.0, 0.5):
                clean = synth.curves(INC, rd=rd, rs=1.0, sigma=sigma, n=n_true, model="microfacet").clean
                sd = 0.02 * clean.max(axis=-1)
                rng = np.random.default_rng([seed, int(n_true * 1000), int(sigma), int(level * 100)])
                noisy = clean + rng.normal(size=(draws,) + clean.shape) * sd[:, None]
                ceiling = (1 - level) * clean.max(axis=-1, keepdims=True) if level else np.inf
                saturated = noisy >= ceiling
                r = dichroma.fit(
                    np.minimum(noisy, ceiling),
                    INC,
                    saturated=saturated,
                    noise_sd=sd,
                    normal_tilt=0.0,
                    method="censored",
                    model="microfacet",
                    joint=True,
                )
                low, high = r.refractive_index_interval[:, 0], r.refractive_index_interval[:, 1]
                cover = float(np.mean((low <= n_true) & (n_true <= high)))
                err = np.abs(r.refractive_index - n_true)
                out[(n_true, sigma, level)] = (float(np.nanmedian(err)), cover)
                rows.append(
                    [
                        n_true,
                        sigma,
                        int(100 * level),
                        float(np.nanmedian(err)),
                        float(np.nanmean(err)),
                        float(np.nanmedian(high - low)),
                        100 * cover,
                        stats(r.roughness, sigma)["median"],
                        int((r.status != 0).sum()),
                    ]
                )
    print_table(
        f"4. Microfacet model, joint censored fit of {bands} bands, Gaussian noise 2 % of each band's peak, "
        f"{draws} draws",
        ["n", "σ °", "sat %", "med |Δn|", "mean |Δn|", "med width", "coverage %", "σ med err %", "failed"],
        rows,
        notes=["coverage: share of draws whose reported 95 % interval of n holds the truth."],
    )
    return out


# --------------------------------------------------------------------------- 5. li2007 n grid


def section_refraction(draws, seed):
    rs = 255.0 / fresnel(1.5, 0.0)
    rows = []
    for i, level in enumerate(LEVELS):
        c = synth.curves(
            INC,
            rd=0.0,
            rs=rs,
            sigma=10.0,
            n=1.5,
            size=(draws,),
            noise=0.05,
            saturation=level or None,
            order="dissertation",
            seed=seed + i,
        )
        r = dichroma.fit_specular(c.reflection, INC, saturated=c.saturated, noise_sd=c.noise_sd, fresnel="estimate")
        n = r.refractive_index
        low, high = r.refractive_index_interval[:, 0], r.refractive_index_interval[:, 1]
        wrong = np.abs(n - 1.5) > 0.02
        covered = (low <= 1.5) & (1.5 <= high)
        rows.append(
            [
                int(100 * level),
                float(np.nanmedian(n)),
                int(wrong.sum()),
                int((wrong & ~covered).sum()),
                float(np.nanmedian(high - low)),
                PUBLISHED["6.3"][2][i],
            ]
        )
    print_table(
        f"5. li2007 n grid on the Table 6.3 protocol (true n = 1.5, ±5 % uniform), {draws} draws",
        [
            "level %",
            "median n",
            "wrong (|Δn| > 0.02)",
            "wrong and interval excludes 1.5",
            "median width",
            "Li 2007 n (1 draw)",
        ],
        rows,
    )


# --------------------------------------------------------------------------- plot


def plot(results, path):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 4.2), layout="constrained")
    colours = {"li2007": "tab:red", "nonlinear": "tab:orange", "censored": "tab:blue", "joint": "tab:green"}
    for p, (name, ax) in enumerate(zip(("Rs", "σ"), fig.subplots(1, 2))):
        for method, colour in colours.items():
            rmse = [results[("gaussian", float(level))][method][p]["rmse"] for level in LEVELS]
            ax.plot(
                100 * LEVELS, rmse, "o-", color=colour, label=f"{method}{' (81 bands)' if method == 'joint' else ''}"
            )
        for kind, style in (("dropping", ":"), ("censored", "--"), ("joint", "-.")):
            bound = [results[("gaussian", float(level))]["bound"][kind][p] for level in LEVELS]
            ax.plot(100 * LEVELS, bound, style, color="k", lw=1, label=f"Cramér–Rao, {kind}")
        ax.set_yscale("log")
        low, high = ax.get_ylim()
        if high > 300:  # li2007 at 90 %: its rare failures run to thousands of %; keep the rest readable
            ax.set_ylim(low, 300)
            ax.annotate(
                "li2007 beyond the top",
                (90, 300),
                xytext=(52, 150),
                fontsize=7,
                color="tab:red",
                arrowprops=dict(arrowstyle="->", color="tab:red"),
            )
        ax.set_xlabel("saturation level (%)")
        ax.set_ylabel(f"RMSE of {name} (%)")
        ax.set_title(f"RMSE of {name}")
        ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    fig.suptitle("Table 6.1 curves (Rs = 255, σ = 10°), Gaussian noise SD 7.36 added before clipping", fontsize=10)
    fig.savefig(path, dpi=130)
    print(f"plot written to {path}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--draws", type=int, default=200, help="Seeded draws per cell (≥ 200 for the report).")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--plot", help="Write the error-vs-saturation plot here (PNG).")
    parser.add_argument("--json", help="Write the section 1 results here.")
    parser.add_argument("--quick", action="store_true", help="Small sizes, to check the script runs.")
    args = parser.parse_args()
    draws = 10 if args.quick else args.draws
    header()
    start = time.perf_counter()
    results = section_specular(draws, args.seed)
    section_full_curve(draws, args.seed + 1)
    section_joint(draws, args.seed + 2)
    section_microfacet(max(draws // 2, 5) if args.quick else draws, args.seed + 3)
    section_refraction(draws, args.seed + 4)
    if args.plot:
        plot(results, args.plot)
    if args.json:
        with open(args.json, "w") as f:
            json.dump({f"{k[0]} {k[1]}": v for k, v in results.items()}, f, indent=1, default=str)
    print(f"total {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
