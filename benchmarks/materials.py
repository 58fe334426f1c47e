"""Each reflection model on each measured material (issue 16, item 8; ``docs/materials.md``):
every RGL ``*_rgb.bsdf`` of a folder, sampled along the scan geometry, fitted per band by
li2007 and by the censored fit with each model (``torrance-sparrow``, ``microfacet``
(Beckmann), ``ggx``, ``lambert`` and ``auto``, the BIC's choice per curve).

Sampling: ``dichroma.synthetic.materials.material_curves`` (``E = π f(ωi, ωr) cos θi``, light
−90…90° every 0.75°, camera at 0°, θi = θL − τ, θr = −τ, the three RGB channels at 464, 549
and 611 nm) at the tilts ``--tilts`` (0, +10, −10°), each with ``--seeds`` independent noise
draws. ``--protocol peak`` (default): Gaussian noise of SD 1 % of each curve's (band × tilt)
clean peak, no ceiling. ``--protocol P1`` or ``P2``: the two exposure protocols of
``benchmarks/real_materials.py`` (exposed on the white; 1 % of the peak with the top 30 % of
glossy highlights clipped), through its own ``observe``. Every fit is given ``noise_sd`` (the
SD drawn) and ``normal_tilt`` (τ).

Per material × fit, over its band curves (tilt × draw × band): the median ``chi2/dof`` (1 where
the model fits as well as the noise allows; li2007 reports none, so its ``N·RMSE²/σ²`` over
``N − 3``, N the lit unsaturated samples, is shown instead), the share of fits whose χ² the
0.999 quantile rejects, the shares of status OK, ``POOR_FIT`` and any other status, and against
the material's off-specular albedo A: the median of ``|Rd/A − 1|``, the median of ``Rd/A − 1``
(signed) and the median share of A that the fitted lobe itself contributes in the albedo window
(the fitted curve's own off-specular albedo minus its ``Rd``, over A). For ``auto``, the share
of each model the BIC chose. Then one row per material (each model's median ``chi2/dof`` and
the BIC's choice) and a summary over materials.

Off-specular albedo A (defined here, used by ``real_materials.py`` too): per band and tilt, the
median of ``E / cos θi`` of the clean curve over the light positions at least 40° from the
mirror direction (``|θL − 2τ| ≥ 40°``) with ``|θi| ≤ 60°``: a material's diffuse level where
its highlight is faint. Where the lobe has not died out 40° from the mirror A holds part of
the lobe; ``real_materials.albedo_exclusion`` names those materials (marked ``*``), and the
summary's Rd columns cover the others only.

``--plot docs/materials.png`` draws, per material, the green channel at τ = 0 (first noise
draw): the measured clean curve (dots), the auto fit (solid, labelled with the chosen model)
and the Torrance–Sparrow and GGX fits (dashed), on a log axis.

Run: ``python benchmarks/materials.py [--folder ../shared/measured] [--seeds 6] [--protocol
peak|P1|P2] [--plot docs/materials.png]``. Needs Mitsuba 3 (``pip install 'dichroma[measured]'``);
without the folder or Mitsuba it prints why and exits. It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import dichroma  # noqa: E402
from dichroma.models.reflection import MODEL_CODES, reproduce  # noqa: E402
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC  # noqa: E402
from issue16_common import (  # noqa: E402
    OK,
    fit_combos,
    header,
    label,
    parse_floats,
    parse_list,
    pct,
    print_table,
    status_code,
    status_shares,
)

MODELS = ("torrance-sparrow", "microfacet", "ggx", "lambert", "auto")
SHORT = {
    "torrance-sparrow": "TS",
    "microfacet": "Beckmann",
    "ggx": "GGX",
    "lambert": "Lambert",
    "coloured": "coloured",
    "two-lobe": "two lobes",
}
CODE_NAMES = {code: name for name, code in MODEL_CODES.items()}
POOR_FIT = status_code("POOR_FIT")
PROTOCOLS = {
    "peak": "Gaussian noise SD 1 % of each curve's clean peak, no ceiling",
    "P1": "exposed on the white: ceiling E = 1, noise SD 0.01 (real_materials.py)",
    "P2": "noise SD 1 % of each curve's peak, glossy curves clipped at 0.7 × peak (real_materials.py)",
}


def off_specular_albedo(curves, tau):
    """Median ``E / cos θi`` per channel away from the mirror direction (module docstring)."""
    theta_i = INC - tau
    away = (np.abs(INC - 2 * tau) >= 40.0) & (np.abs(theta_i) <= 60.0)
    return np.median(curves[..., away] / np.cos(np.radians(theta_i[away])), axis=-1)


def observe(clean, albedo, protocol, rng):
    """Noisy curves of ``clean`` (N, 3, J): values, saturated, noise SD (N, 3)."""
    if protocol != "peak":
        import real_materials  # imported here: it imports this module for off_specular_albedo

        return real_materials.observe(clean, albedo, protocol, 2.0, rng)
    sd = 0.01 * clean.max(axis=-1)
    noisy = clean + rng.normal(size=clean.shape) * sd[..., None]
    return noisy, np.zeros(clean.shape, bool), sd


def chi2_per_dof(r, saturated, sd, tau, method):
    """χ² and dof per curve; li2007's from its RMSE over the lit unsaturated samples, 3 parameters."""
    if method != "li2007":
        return np.asarray(r.chi2, float), np.asarray(r.dof, float)
    lit = np.abs(INC[None, None, :] - tau[:, None, None]) < 90.0
    used = (lit & ~saturated).sum(axis=-1).astype(float)
    return used * (np.asarray(r.rmse) / sd) ** 2, used - 3.0


def fitted_curves(r, tau, model):
    """The curves a fit reproduces, (N, 3, J)."""
    codes = model if model != "auto" else np.asarray(r.model)
    n = None if model in ("torrance-sparrow", "lambert") else np.asarray(r.refractive_index)
    tilt = np.broadcast_to(tau[:, None], np.shape(r.diffuse_reflectance))
    second = {}  # a second lobe, where this dichroma fits one
    if getattr(r, "roughness_2", None) is not None:
        second = dict(rs2=r.specular_reflectance_2, sigma2=r.roughness_2)
    return reproduce(
        INC, r.diffuse_reflectance, r.specular_reflectance, r.roughness, n=n, model=codes, normal_tilt=tilt, **second
    )


def run_material(path, tilts, seeds, protocol, combos, rng):
    """Per fit the per-curve arrays of one material, and the clean curves and albedo."""
    from dichroma.synthetic.materials import material_curves

    clean = material_curves(path, INC, np.array(tilts))  # (T, 3, J)
    albedo = np.stack([off_specular_albedo(clean[k], tau) for k, tau in enumerate(tilts)])  # (T, 3)
    tiled = np.tile(clean, (seeds, 1, 1))  # (S·T, 3, J), seed-major
    tiled_albedo = np.tile(albedo, (seeds, 1))
    tau = np.tile(np.array(tilts), seeds)
    values, saturated, sd = observe(tiled, tiled_albedo, protocol, rng)
    tilt = np.broadcast_to(tau[:, None], sd.shape)
    fits = {}
    for method, model, _ in combos:
        r = dichroma.fit(values, INC, saturated=saturated, noise_sd=sd, normal_tilt=tilt, method=method, model=model)
        chi2, dof = chi2_per_dof(r, saturated, sd, tau, method)
        rd = np.asarray(r.diffuse_reflectance)
        curve = fitted_curves(r, tau, "torrance-sparrow" if method == "li2007" else model)
        model_albedo = np.stack([off_specular_albedo(curve[i], tau[i]) for i in range(tau.size)])
        with np.errstate(divide="ignore", invalid="ignore"):
            fits[(method, model)] = dict(
                result=r,
                chi2=chi2,
                dof=dof,
                status=np.asarray(r.status),
                model=np.asarray(r.model),
                rel=rd / tiled_albedo - 1.0,
                tail=(model_albedo - rd) / tiled_albedo,
            )
    return dict(clean=clean, albedo=albedo, fits=fits)


def choice_shares(codes):
    """``"GGX 89%, Beckmann 11%"``: the share of each model in ``codes``, most frequent first."""
    codes = np.asarray(codes).ravel()
    if codes.size == 0:
        return "-"
    found = [(float(np.mean(codes == c)), SHORT.get(CODE_NAMES.get(int(c), str(c)), str(c))) for c in np.unique(codes)]
    return ", ".join(f"{name} {share:.0%}" for share, name in sorted(found, reverse=True))


def stats(parts, with_rd=True):
    """Aggregate of the per-curve arrays of one fit over one or several materials."""
    from scipy.stats import chi2 as chi2_dist

    cat = lambda key: np.concatenate([p[key].ravel() for p in parts])  # noqa: E731
    chi2, dof, status, model = cat("chi2"), cat("dof"), cat("status"), cat("model")
    with np.errstate(invalid="ignore"):
        rejected = chi2_dist.sf(chi2, np.maximum(dof, 1)) < 0.001
        ratio = chi2 / dof
    rd_parts = [p for p in parts if p["albedo_ok"]] if with_rd else parts
    rel = np.concatenate([p["rel"].ravel() for p in rd_parts]) if rd_parts else np.array([np.nan])
    tail = np.concatenate([p["tail"].ravel() for p in rd_parts]) if rd_parts else np.array([np.nan])
    finite = lambda a: a[np.isfinite(a)] if np.isfinite(a).any() else np.array([np.nan])  # noqa: E731
    return dict(
        fits=status.size,
        chi2=float(np.nanmedian(ratio)) if np.isfinite(ratio).any() else np.nan,
        rejected=float(rejected.mean()),
        ok=float(np.mean(status == OK)),
        poor=float(np.mean(status == POOR_FIT)) if POOR_FIT is not None else np.nan,
        others=status_shares(status, [n for n in dichroma.FitStatus.__members__ if n != "POOR_FIT"]),
        abs_rel=float(np.median(np.abs(finite(rel)))),
        rel=float(np.median(finite(rel))),
        tail=float(np.median(finite(tail))),
        choice=choice_shares(model),
    )


def cells(s):
    return [
        s["chi2"],
        pct(s["rejected"], 0),
        pct(s["ok"], 0),
        pct(s["poor"], 0),
        s["others"],
        pct(s["abs_rel"]),
        pct(s["rel"]),
        pct(s["tail"]),
    ]


COLUMNS = ["χ²/dof med", "χ² rejects", "OK", "POOR_FIT", "other statuses", "|Rd/A−1| med", "Rd/A−1 med", "lobe in A"]


def figure(materials, path):
    """One panel per material: green channel at τ = 0, first draw (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(materials)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.0 * cols, 3.0 * rows), squeeze=False)
    band = 1  # green
    shown = np.abs(INC) <= 85.0  # E / cos θi at τ = 0; its cosine vanishes at ±90°
    cosine = np.cos(np.radians(INC[shown]))
    window = (np.abs(INC) >= 40.0) & (np.abs(INC) <= 60.0)
    dashed = {"torrance-sparrow": ("tab:orange", "Torrance–Sparrow"), "ggx": ("tab:green", "GGX")}
    for ax, name in zip(axes.ravel(), names):
        m = materials[name]
        k = m["tilts"].index(0.0)
        tau = np.tile(np.array(m["tilts"]), len(m["fits"][("censored", "auto")]["status"]) // len(m["tilts"]))
        measured = m["clean"][k, band, shown] / cosine
        for lo, hi in ((-60, -40), (40, 60)):
            ax.axvspan(lo, hi, color="0.92", zorder=0, lw=0)
        ax.plot(INC[shown], measured, ".", color="0.1", ms=2.2, zorder=3, label="measured")
        auto = m["fits"][("censored", "auto")]
        r = auto["result"]
        curve = fitted_curves(r, tau, "auto")[k, band, shown] / cosine
        chosen = SHORT.get(CODE_NAMES.get(int(r.model[k, band]), "?"), "?")
        ax.plot(INC[shown], curve, "-", color="tab:blue", lw=2.2, alpha=0.6, zorder=2, label="auto (BIC's choice)")
        for model, (colour, text) in dashed.items():
            r = m["fits"][("censored", model)]["result"]
            curve = fitted_curves(r, tau, model)[k, band, shown] / cosine
            ax.plot(INC[shown], curve, "--", color=colour, lw=1.1, zorder=4, label=text)
        ax.axhline(m["albedo"][k, band], color="0.45", ls=":", lw=1.0, zorder=1, label="off-specular albedo A")
        ratio = auto["chi2"][k, band] / auto["dof"][k, band]
        ax.text(
            0.03, 0.96, f"auto: {chosen}\nχ²/dof {ratio:.3g}", transform=ax.transAxes, va="top", fontsize=9,
            bbox=dict(facecolor="white", edgecolor="none", alpha=0.85, pad=1.5), zorder=5,
        )  # fmt: skip
        level = np.median(measured[window[shown]])
        low = max(min(level, measured.min()) * 0.5, measured.max() * 1e-5)
        ax.set_yscale("log")
        ax.set_ylim(low, measured.max() * 2.5)
        ax.set_xlim(-86, 86)
        ax.set_xticks([-80, -40, 0, 40, 80])
        ax.tick_params(labelsize=8.5)
        ax.set_title(name + ("" if m["albedo_ok"] else " *"), fontsize=10.5)
    for ax in axes.ravel()[len(names) :]:
        ax.axis("off")
    handles, texts = axes[0, 0].get_legend_handles_labels()
    if len(names) < rows * cols:
        spare = axes.ravel()[len(names)]
        spare.legend(handles, texts, loc="upper center", fontsize=10, frameon=False)
        spare.text(
            0.5, 0.02, "green channel (549 nm), τ = 0, first noise draw\ngrey bands: the albedo window\n"
            "* A holds part of the lobe (no ground truth)", ha="center", va="bottom", fontsize=9,
            transform=spare.transAxes,
        )  # fmt: skip
    else:
        axes[0, 0].legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("E / cos θi", fontsize=9.5)
    for ax in axes[-1, :]:
        ax.set_xlabel("light position θL (°)", fontsize=9.5)
    for ax in axes[-2, len(names) - (rows - 1) * cols :]:
        ax.set_xlabel("light position θL (°)", fontsize=9.5)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "measured"
    parser.add_argument("--folder", type=Path, default=default, help="Folder of RGL *_rgb.bsdf files.")
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default="peak", help="Noise and ceiling.")
    parser.add_argument("--models", default=",".join(MODELS), help="Censored models (default %(default)s).")
    parser.add_argument("--tilts", default="0,10,-10", help="Tilts τ of the sampled points, degrees.")
    parser.add_argument("--seeds", type=int, default=6, help="Noise draws per material and tilt.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--albedo-peak-ratio", type=float, default=100.0, help="As real_materials.py's option.")
    parser.add_argument("--plot", type=Path, default=None, help="Write the figure there (PNG).")
    args = parser.parse_args()
    header("Each model on each measured material", args, packages=("numpy", "scipy", "mitsuba", "matplotlib"))
    files = sorted(args.folder.glob("*_rgb.bsdf"))
    if not files:
        print(f"skipped: no *_rgb.bsdf files in {args.folder} (point --folder at a folder of RGL materials)")
        return
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        print("skipped: sampling measured materials needs Mitsuba 3: pip install 'dichroma[measured]'")
        return
    import real_materials  # noqa: E402  (after this module is complete: it imports off_specular_albedo)

    start_time = time.perf_counter()
    tilts = parse_floats(args.tilts)
    combos = fit_combos(["li2007"], ["torrance-sparrow"]) + fit_combos(["censored"], parse_list(args.models))
    print(f"{len(files)} materials in {args.folder}; tilts {tilts}; {args.seeds} noise draws each; fits per band")
    print(f"protocol {args.protocol}: {PROTOCOLS[args.protocol]}; noise_sd and normal_tilt given to every fit\n")

    materials = {}
    for index, path in enumerate(files):
        name = path.name.removesuffix("_rgb.bsdf")
        rng = np.random.default_rng([args.seed, index])
        m = run_material(path, tilts, args.seeds, args.protocol, combos, rng)
        reason = real_materials.albedo_exclusion(m["clean"], m["albedo"], tilts, args.albedo_peak_ratio)
        m.update(tilts=tilts, albedo_ok=not reason, reason=reason)
        for part in m["fits"].values():
            part["albedo_ok"] = m["albedo_ok"]
        materials[name] = m
    elapsed = time.perf_counter() - start_time
    print("materials whose albedo A holds part of the lobe (marked *; left out of the summary's Rd columns):")
    for name, m in materials.items():
        if not m["albedo_ok"]:
            print(f"  {name}: {m['reason']}")
    print()

    rows = []
    for name, m in materials.items():
        for method, model, _ in combos:
            s = stats([m["fits"][(method, model)]], with_rd=False)
            rows.append([name + ("" if m["albedo_ok"] else " *"), label(method, model)] + cells(s) + [s["choice"]])
    print_table(
        "Per material and fit",
        ["material", "fit"] + COLUMNS + ["model fitted"],
        rows,
        notes=[
            "Over the band curves (tilt × draw × band). χ²/dof: li2007's from its RMSE (docstring). χ² rejects: "
            "share with χ² beyond the 0.999 quantile. A: off-specular albedo; lobe in A: the fitted lobe's own "
            "contribution to the albedo window, over A. model fitted: for auto, the BIC's choices."
        ],
    )

    censored = [(me, mo) for me, mo, _ in combos if me == "censored" and mo != "auto"]
    rows = []
    for name, m in materials.items():
        row = [name + ("" if m["albedo_ok"] else " *")]
        row += [stats([m["fits"][key]], with_rd=False)["chi2"] for key in censored]
        if ("censored", "auto") in m["fits"]:
            s = stats([m["fits"][("censored", "auto")]], with_rd=False)
            row += [s["chi2"], s["choice"], pct(s["poor"], 0), pct(s["rel"])]
        rows.append(row)
    auto_columns = ["auto χ²/dof", "BIC choice", "auto POOR_FIT", "auto Rd/A−1"] if ("censored", "auto") in [
        (me, mo) for me, mo, _ in combos
    ] else []  # fmt: skip
    print_table(
        "Per material: median χ²/dof of each censored model, and the BIC's choice",
        ["material"] + [f"{SHORT.get(mo, mo)} χ²/dof" for _, mo in censored] + auto_columns,
        rows,
    )

    rows = []
    for method, model, _ in combos:
        s = stats([materials[n]["fits"][(method, model)] for n in materials], with_rd=True)
        rows.append([label(method, model), s["fits"]] + cells(s) + [s["choice"]])
    print_table(
        "Summary over all materials (Rd columns: materials without *)",
        ["fit", "fits"] + COLUMNS + ["model fitted"],
        rows,
    )
    print(f"fits and sampling: {elapsed:.0f} s")
    if args.plot is not None:
        figure(materials, args.plot)
        print(f"wrote {args.plot}")
    print(f"total {time.perf_counter() - start_time:.0f} s")


if __name__ == "__main__":
    main()
