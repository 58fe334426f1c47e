"""The bars of issue 20, measured: segmentation of the demo cylinder against its truth (seeds
0–2), the metamer scene with and without gloss, the pooled gloss of the glossy paper against
its Cramér–Rao bound, the pooled index of a microfacet material where single points do not
bound it, and library recognition under the scan's noise.

Each demo is simulated, calibrated and estimated (li2007, as ``dichroma demo``), about 30 s.

Run: ``python benchmarks/material_recognition.py [--seeds 0,1,2]``; with ``--sensors 10,11,…``
instead the pooled gloss of the glossy paper under other sensors than the demo's (a soft full
well; a noisier, dimmer camera), simulated and calibrated for each seed. Prints; asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
import xarray as xr

import dichroma
from dichroma.demo import run
from dichroma.materials import materials
from dichroma.materials.library import library_spectra, match
from dichroma.materials.mixture import adjusted_rand_index
from dichroma.materials.pooled import pool
from dichroma.synthetic.measurements import measurement


def regions(truth):
    return truth["colour"].transpose("line", "pixel").values * 10 + truth["material"].transpose("line", "pixel").values


def segmentation(work, seeds):
    print("\nSegmentation of the demo cylinder (truth regions: colour × material)")
    print(f"{'seed':>4} {'regions':>7} {'materials':>9} {'outliers':>8} {'ARI':>7} {'seconds':>7}")
    demos = {}
    for seed in seeds:
        _, paths = run(work / f"demo{seed}", seed=seed)
        params, truth = xr.load_dataset(paths["parameters"]), xr.load_dataset(paths["truth"])
        meas = xr.open_zarr(paths["measurement"]).load()
        start = time.perf_counter()
        result = materials(params, meas)
        seconds = time.perf_counter() - start
        label = result["label"].values
        ari = adjusted_rand_index(label, regions(truth))
        print(
            f"{seed:>4} {len(np.unique(regions(truth))):>7} {result.sizes['material']:>9} "
            f"{(label < 0).sum():>8} {ari:>7.4f} {seconds:>7.1f}"
        )
        demos[seed] = (params, truth, meas, result)
    return demos


def metamers(work):
    print("\nThe metamer scene (four pairs equal under D65): pairs told apart")
    _, paths = run(work / "metamers", obj="metamers")
    params, truth = xr.load_dataset(paths["parameters"]), xr.load_dataset(paths["truth"])
    colour = truth["colour"].transpose("line", "pixel").values
    for use_gloss in (True, False):
        label = materials(params, use_gloss=use_gloss)["label"].values
        commonest = [np.bincount(label[(colour == c) & (label >= 0)]).argmax() for c in range(8)]
        apart = sum(commonest[2 * i] != commonest[2 * i + 1] for i in range(4))
        print(
            f"  {'with gloss' if use_gloss else 'spectra alone'}: {apart} of 4 pairs are two materials; "
            f"{len(set(label.ravel()) - {-1})} materials, ARI {adjusted_rand_index(label, colour):.4f}"
        )


def pooled(demos):
    print("\nPooled gloss of the glossy paper (truth Rs 10, σ 4°): error against the Cramér–Rao bound of the")
    print("pooled data (sensor noise and the dark and white means' errors, *_crb), its noise part alone, and")
    print("the standard error (the larger of the bound and the spread between pixels)")
    print(
        f"{'seed':>4} {'points':>6} {'Rs':>9} {'CRB':>8} {'noise':>8} {'err/CRB':>8} {'err/SE':>7} "
        f"{'σ':>8} {'CRB':>8} {'noise':>8} {'err/CRB':>8} {'err/SE':>7} {'χ²/dof':>7}"
    )
    ratios = []
    for seed, (_, truth, meas, _) in demos.items():
        line, pixel = np.nonzero(truth["material"].transpose("line", "pixel").values == 1)
        f = pool(meas, line, pixel)
        e_rs, e_s = f["Rs"] - 10.0, f["sigma"] - 4.0
        ratios.append((e_rs / f["Rs_crb"], e_s / f["sigma_crb"]))
        print(
            f"{seed:>4} {len(line):>6} {f['Rs']:>9.5f} {f['Rs_crb']:>8.1e} {f['Rs_crb_noise']:>8.1e} "
            f"{e_rs / f['Rs_crb']:>8.2f} {e_rs / f['Rs_sd']:>7.2f} "
            f"{f['sigma']:>8.5f} {f['sigma_crb']:>8.1e} {f['sigma_crb_noise']:>8.1e} "
            f"{e_s / f['sigma_crb']:>8.2f} {e_s / f['sigma_sd']:>7.2f} {f['chi2_per_dof']:>7.3f}"
        )
    rms = np.sqrt(np.mean(np.square(ratios), axis=0))
    print(f"  root mean square of err/CRB over the seeds: Rs {rms[0]:.2f}, σ {rms[1]:.2f}")
    print("\nThe demo cylinder simulated with microfacet gloss (n = 1.5; simulate --gloss-model microfacet),")
    print("estimated by li2007 (no n per point), the glossy paper's points pooled under the microfacet lobe")
    from dichroma.acquisition.calibration import calibrate
    from dichroma.synthetic.captures import simulate

    work = Path(tempfile.mkdtemp(prefix="microfacet-demo-"))
    for seed in demos:
        manifest = simulate(work / f"acq{seed}", seed=seed, gloss_model="microfacet")
        meas = calibrate(manifest).load()
        truth = xr.load_dataset(work / f"acq{seed}" / "truth.nc")
        line, pixel = np.nonzero(truth["material"].transpose("line", "pixel").values == 1)
        f = pool(meas, line, pixel, model="microfacet")
        low, high = f["n_interval"]
        one = dichroma.estimate(
            meas.isel(line=[int(line[0])], pixel=[int(pixel[0])], wavelength=[40]),
            method="censored",
            model="microfacet",
        )
        single = one["refractive_index_interval"].values.ravel()
        print(
            f"  seed {seed}: n {f['n']:.5f} (error {f['n'] - 1.5:+.5f}, {(f['n'] - 1.5) / f['n_crb']:+.1f} CRB, "
            f"{(f['n'] - 1.5) / f['n_sd']:+.1f} SE), 95 % {low:.5f}–{high:.5f}; σ error "
            f"{(f['sigma'] - 4) / f['sigma_crb']:+.1f} CRB; one point, one band (censored microfacet): "
            f"{single[0]:.3f}–{single[1]:.3f}"
        )
    print("\nPooled n of a microfacet material (synthetic, n = 1.5, σ = 4°, 48 points, 16 bands, noise 0.3)")
    for seed in range(3):
        rd = np.linspace(0.2, 0.6, 16)
        meas, _ = measurement(
            model="microfacet",
            rd=rd,
            rs=1.0,
            sigma=4.0,
            n=1.5,
            wavelengths=np.linspace(420, 680, 16),
            shape=(6, 8),
            noise=0.3,
            seed=seed,
        )
        line, pixel = np.meshgrid(np.arange(6), np.arange(8), indexing="ij")
        f = pool(meas, line.ravel(), pixel.ravel(), model="microfacet")
        single = dichroma.estimate(
            meas.isel(line=[0], pixel=[0], wavelength=[0]), method="censored", model="microfacet"
        )
        one = (
            single["refractive_index_interval"].values.ravel()
            if "refractive_index_interval" in single
            else [np.nan] * 2
        )
        print(
            f"  seed {seed}: pooled n {f['n']:.4f} ± {f['n_sd']:.4f}, 95 % {f['n_interval'][0]:.4f}–"
            f"{f['n_interval'][1]:.4f}; one point, one band: {one[0]:.3f}–{one[1]:.3f}"
        )


def library(demos):
    """Library spectra under the demo's errors: each as a material of 48 points (4 lines × 12
    pixels, as the demo's regions), every point with the noise of a li2007 fit's standard error
    and every pixel and band with one draw of the dark and white means' errors, matched by the
    material's mean spectrum as ``materials`` does; and, harsher, each point alone with both."""
    from dichroma.models.noise import diffuse_share_of_a_constant, level_error_sd

    print("\nLibrary recognition: library spectra under the demo's errors (20 materials of 48 points each")
    print("per spectrum, matched by their mean; and single points)")
    params, _, meas, _ = next(iter(demos.values()))
    wl = params["wavelength"].values
    levels = ["dark_level_sd", "white_level_sd", "white_reflection"]
    noise_only = dichroma.estimate(meas.drop_vars(levels))  # the demo's li2007, its noise alone
    rd = noise_only["diffuse_reflectance"].values.reshape(-1, wl.size)
    relative = np.nanmedian(noise_only["diffuse_reflectance_sd"].values.reshape(-1, wl.size) / np.maximum(rd, 1e-3), 0)
    dark = meas["dark_level_sd"].transpose("pixel", "wavelength").values
    white_sd = meas["white_level_sd"].transpose("pixel", "wavelength").values
    offset = diffuse_share_of_a_constant(meas["incidence"].values, 0.0) * meas["white_reflection"].values
    rng = np.random.default_rng(0)
    for name in ("ColorChecker N Ohta", "BabelColor Average", "CIE TCS", "NIST CQS 9.0", "PMC"):
        names, refs = library_spectra(name, wl)
        means, singles = [], []
        for ref in np.repeat(refs, 20, axis=0):
            pixels = rng.choice(dark.shape[0], 12, replace=False)
            u = rng.normal(0.0, 1.0, (12, wl.size)) * dark[pixels]
            v = rng.normal(0.0, 1.0, (12, wl.size)) * white_sd[pixels]
            shared = u * (ref - offset) - v * ref  # (12, W): each pixel's level errors
            points = ref * (1 + rng.normal(0.0, 1.0, (4, 12, wl.size)) * relative) + shared
            means.append(points.reshape(-1, wl.size).mean(axis=0))
            single_sd = np.hypot(ref * relative, level_error_sd(ref, offset, dark[pixels[0]], white_sd[pixels[0]]))
            singles.append(ref + rng.normal(0.0, 1.0, wl.size) * single_sd)
        truth = np.repeat(names, 20)
        for what, spectra in (("materials", means), ("points", singles)):
            found, distance, _, matched, _ = match(np.array(spectra), wl, name)
            right = np.array([f == t for f, t in zip(found, truth)]) & matched
            print(
                f"  {name:<20} {len(names):>3} spectra, {what:<9}: named right {right.mean():.1%} (nearest right "
                f"{np.mean([f == t for f, t in zip(found, truth)]):.1%}, matched {matched.mean():.1%}), "
                f"median ΔE {np.median(distance):.2f}"
            )


#: Other sensors than the demo's for ``--sensors``: a soft full well, and a noisier, dimmer camera.
OTHER_SENSORS = {
    "full wells spread ±3 %": {"full_well_spread": 0.03},
    "read noise 8, 2 e⁻/count, white at 40 %, fixed pattern 6": {
        "read_noise": 8.0,
        "electrons_per_count": 2.0,
        "white_fill": 0.4,
        "fixed_pattern_sd": 6.0,
    },
}


def other_sensors(seeds):
    """The glossy paper pooled from the cylinder simulated with :data:`OTHER_SENSORS` and calibrated."""
    from dichroma.acquisition.calibration import calibrate
    from dichroma.synthetic.captures import Sensor, simulate

    work = Path(tempfile.mkdtemp(prefix="sensors-"))
    for name, options in OTHER_SENSORS.items():
        print(f"\nPooled gloss of the glossy paper, another sensor ({name}): err/CRB per seed")
        ratios = []
        for seed in seeds:
            manifest = simulate(work / f"{name[:4]}-{seed}", seed=seed, sensor=Sensor(**options))
            meas = calibrate(manifest).load()
            truth = xr.load_dataset(manifest.parent / "truth.nc")
            line, pixel = np.nonzero(truth["material"].transpose("line", "pixel").values == 1)
            f = pool(meas, line, pixel)
            ratios.append(((f["Rs"] - 10.0) / f["Rs_crb"], (f["sigma"] - 4.0) / f["sigma_crb"]))
            print(
                f"  seed {seed}: Rs {ratios[-1][0]:+.2f}, σ {ratios[-1][1]:+.2f} "
                f"(bound/noise's {f['Rs_crb'] / f['Rs_crb_noise']:.1f}, {f['sigma_crb'] / f['sigma_crb_noise']:.1f}; "
                f"χ²/dof {f['chi2_per_dof']:.4f})",
                flush=True,
            )
        rms = np.sqrt(np.mean(np.square(ratios), axis=0))
        print(f"  root mean square of err/CRB: Rs {rms[0]:.2f}, σ {rms[1]:.2f}")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument(
        "--sensors", default="", help="seeds (e.g. 10,11,12) of the pooled gloss under other sensors; none by default"
    )
    args = parser.parse_args()
    print(
        f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}; dichroma {dichroma.__version__}"
    )
    if args.sensors:
        other_sensors([int(s) for s in args.sensors.split(",")])
        return
    work = Path(tempfile.mkdtemp(prefix="materials-"))
    demos = segmentation(work, [int(s) for s in args.seeds.split(",")])
    metamers(work)
    pooled(demos)
    library(demos)


if __name__ == "__main__":
    main()
