"""Each reflection model on each measured material (issue 16, item 8; ``docs/materials.md``):
every RGL ``*_rgb.bsdf`` of a folder, sampled along the scan geometry, fitted per band by
li2007 and by the censored fit with each model (``torrance-sparrow``, ``two-lobe``,
``microfacet`` (Beckmann), ``ggx``, ``lambert`` and ``auto``, the BIC's choice per curve; a model
the installed dichroma does not know is skipped, saying so), and jointly over
the three bands by the censored fit with ``auto`` (which may also choose ``coloured``).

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
of each model the BIC chose. Then per material: each model's median ``chi2/dof`` beside the
BIC's choice; where the auto fit's χ² comes from (near the mirror, at grazing incidence, the
rest); the highlight's colour (the clean peak above the diffuse level per band); the joint
fit's ``chi2/dof`` and choice. Last, a summary over materials.

Off-specular albedo A (defined here, used by ``real_materials.py`` too): per band and tilt, the
median of ``E / cos θi`` of the clean curve over the light positions at least 40° from the
mirror direction (``|θL − 2τ| ≥ 40°``) with ``|θi| ≤ 60°``: a material's diffuse level where
its highlight is faint. Where the lobe has not died out 40° from the mirror A holds part of
the lobe; ``real_materials.albedo_exclusion`` names those materials (marked ``*``), and the
summary's Rd columns cover the others only.

``--plot docs/materials.png`` draws, per material, the green channel at τ = 0 (first noise
draw) as ``E / cos θi`` on a log axis (a Lambertian term is a flat line there, and the tails
show): the measured clean curve (dots), the auto fit (solid; its choice in the panel's box)
and the Torrance–Sparrow and GGX fits (dashed), with A dotted.

Run: ``python benchmarks/materials.py [--folder ../shared/measured] [--seeds 10] [--protocol
peak|P1|P2] [--no-joint] [--plot docs/materials.png]`` (about 3 minutes on 2 cores). Needs
Mitsuba 3 (``pip install 'dichroma[measured]'``); without the folder or Mitsuba it prints why and
exits. It prints; it asserts nothing.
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
    measured_files,
    parse_floats,
    parse_list,
    pct,
    print_table,
    status_code,
    status_shares,
)

MODELS = ("torrance-sparrow", "two-lobe", "microfacet", "ggx", "lambert", "auto")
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


def per_band(a, shape):
    """``a`` per point (N,) broadcast to the bands (N, B); per band already, as it is."""
    a = np.asarray(a)
    return np.broadcast_to(a[:, None], shape) if a.ndim == 1 else a


def chi2_per_dof(r, saturated, sd, tau, method):
    """χ² and dof per curve; li2007's from its RMSE over the lit unsaturated samples, 3 parameters."""
    if method != "li2007":
        return per_band(r.chi2, sd.shape).astype(float), per_band(r.dof, sd.shape).astype(float)
    lit = np.abs(INC[None, None, :] - tau[:, None, None]) < 90.0
    used = (lit & ~saturated).sum(axis=-1).astype(float)
    return used * (np.asarray(r.rmse) / sd) ** 2, used - 3.0


def fitted_curves(r, tau, model, joint=False):
    """The curves a fit reproduces, (N, B, J); a joint fit's shared parameters go to every band."""
    shape = np.shape(r.diffuse_reflectance)
    codes = model if model != "auto" else per_band(r.model, shape)
    n = None if model in ("torrance-sparrow", "two-lobe", "lambert") else per_band(r.refractive_index, shape)
    rs = per_band(r.specular_reflectance, shape)
    if joint:  # Rs per band where the model has one (coloured), the shared value elsewhere
        rs = np.where(np.isfinite(r.specular_reflectance_band), r.specular_reflectance_band, rs)
    second = {}  # a second lobe, where this dichroma fits one
    if getattr(r, "roughness_2", None) is not None:
        second = dict(rs2=per_band(r.specular_reflectance_2, shape), sigma2=per_band(r.roughness_2, shape))
    tilt = np.broadcast_to(tau[:, None], shape)
    sigma = per_band(r.roughness, shape)
    return reproduce(INC, r.diffuse_reflectance, rs, sigma, n=n, model=codes, normal_tilt=tilt, **second)


def regions(tau):
    """Masks (N, 1, J) of the samples near the mirror (``|θL − 2τ| < 20°``), at grazing
    incidence (``|θi| > 60°``, lit, not near the mirror) and the other lit ones."""
    theta_i = INC[None, None, :] - tau[:, None, None]
    lit = np.abs(theta_i) < 90.0
    mirror = lit & (np.abs(INC[None, None, :] - 2 * tau[:, None, None]) < 20.0)
    grazing = lit & ~mirror & (np.abs(theta_i) > 60.0)
    return dict(mirror=mirror, grazing=grazing, rest=lit & ~mirror & ~grazing)


def run_material(path, tilts, seeds, protocol, combos, rng):
    """Per fit the per-curve arrays of one material, and the clean curves and albedo."""
    from dichroma.synthetic.materials import material_curves

    clean = material_curves(path, INC, np.array(tilts))  # (T, 3, J)
    albedo = np.stack([off_specular_albedo(clean[k], tau) for k, tau in enumerate(tilts)])  # (T, 3)
    tiled = np.tile(clean, (seeds, 1, 1))  # (S·T, 3, J), seed-major
    tiled_albedo = np.tile(albedo, (seeds, 1))
    tau = np.tile(np.array(tilts), seeds)
    values, saturated, sd = observe(tiled, tiled_albedo, protocol, rng)
    masks = regions(tau)
    fits = {}
    for method, model, joint in combos:
        tilt = tau if joint else np.broadcast_to(tau[:, None], sd.shape)
        r = dichroma.fit(
            values, INC, saturated=saturated, noise_sd=sd, normal_tilt=tilt, method=method, model=model, joint=joint
        )
        chi2, dof = chi2_per_dof(r, saturated, sd, tau, method)
        rd = np.asarray(r.diffuse_reflectance)
        curve = fitted_curves(r, tau, "torrance-sparrow" if method == "li2007" else model, joint)
        model_albedo = np.stack([off_specular_albedo(curve[i], tau[i]) for i in range(tau.size)])
        z2 = np.where(saturated, 0.0, ((values - curve) / sd[..., None]) ** 2)
        with np.errstate(divide="ignore", invalid="ignore"):
            fits[(method, model, joint)] = dict(
                result=r,
                chi2=chi2,
                dof=dof,
                status=per_band(r.status, sd.shape),
                model=per_band(r.model, sd.shape),
                rel=rd / tiled_albedo - 1.0,
                tail=(model_albedo - rd) / tiled_albedo,
                where={k: float(np.nansum(np.where(m, z2, 0.0))) for k, m in masks.items()},
            )
    # the highlight's colour: per band, the clean peak above the diffuse level at τ = 0 (or the first tilt)
    k = tilts.index(0.0) if 0.0 in tilts else 0
    theta_i = INC[np.argmax(clean[k], axis=-1)] - tilts[k]
    highlight = clean[k].max(axis=-1) - albedo[k] * np.cos(np.radians(theta_i))
    return dict(clean=clean, albedo=albedo, fits=fits, highlight=highlight, saturated=float(saturated.mean()))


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
    with np.errstate(invalid="ignore", divide="ignore"):
        rejected = chi2_dist.sf(chi2, np.maximum(dof, 1)) < 0.001
        ratio = chi2 / dof
    rd_parts = [p for p in parts if p["albedo_ok"]] if with_rd else parts
    rel = np.concatenate([p["rel"].ravel() for p in rd_parts]) if rd_parts else np.array([np.nan])
    tail = np.concatenate([p["tail"].ravel() for p in rd_parts]) if rd_parts else np.array([np.nan])
    finite = lambda a: a[np.isfinite(a)] if np.isfinite(a).any() else np.array([np.nan])  # noqa: E731
    where = {k: sum(p["where"][k] for p in parts) for k in parts[0]["where"]}
    total = sum(where.values())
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
        where={k: v / total if total > 0 else np.nan for k, v in where.items()},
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


COLUMNS = ["χ²/dof med", "χ² rejects", "OK", "POOR_FIT", "other statuses", "abs(Rd/A−1) med", "Rd/A−1 med", "lobe in A"]


def log_ticks(ax, low, high):
    """Plain-number ticks at 1, 2, 5 × 10^k (only 1 × 10^k over a wide range)."""
    from matplotlib.ticker import FixedLocator, FuncFormatter, NullLocator

    decades = range(int(np.floor(np.log10(low))), int(np.ceil(np.log10(high))) + 1)
    for steps in ((1, 2, 5), (1, 3), (1,)):
        ticks = [m * 10.0**e for e in decades for m in steps if low <= m * 10.0**e <= high]
        if len(ticks) <= 6:
            break
    ax.yaxis.set_major_locator(FixedLocator(ticks))
    ax.yaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.yaxis.set_minor_locator(NullLocator())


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
    window = (np.abs(INC[shown]) >= 40.0) & (np.abs(INC[shown]) <= 60.0)
    dashed = {"torrance-sparrow": ("tab:orange", "Torrance–Sparrow"), "ggx": ("tab:green", "GGX")}
    for ax, name in zip(axes.ravel(), names):
        m = materials[name]
        k = m["tilts"].index(0.0)
        auto = m["fits"][("censored", "auto", False)]
        tau = np.tile(np.array(m["tilts"]), auto["status"].shape[0] // len(m["tilts"]))
        measured = m["clean"][k, band, shown] / cosine
        for lo, hi in ((-60, -40), (40, 60)):
            ax.axvspan(lo, hi, color="0.92", zorder=0, lw=0)
        ax.plot(INC[shown], measured, ".", color="0.1", ms=2.2, zorder=3, label="measured")
        r = auto["result"]
        curve = fitted_curves(r, tau, "auto")[k, band, shown] / cosine
        chosen = SHORT.get(CODE_NAMES.get(int(r.model[k, band]), "?"), "?")
        rd = {key: m["fits"][("censored", key, False)]["rel"][k, band] + 1.0 for key in ("auto", *dashed)}
        ax.plot(INC[shown], curve, "-", color="tab:blue", lw=2.4, alpha=0.55, zorder=2, label="auto (BIC's choice)")
        for model, (colour, text) in dashed.items():
            r = m["fits"][("censored", model, False)]["result"]
            curve = fitted_curves(r, tau, model)[k, band, shown] / cosine
            ax.plot(INC[shown], curve, "--", color=colour, lw=1.1, zorder=4, label=text)
        ax.axhline(m["albedo"][k, band], color="0.4", ls=":", lw=1.0, zorder=1, label="off-specular albedo A")
        ratio = auto["chi2"][k, band] / auto["dof"][k, band]
        ax.text(
            0.03, 0.96, f"auto: {chosen}, χ²/dof {ratio:.3g}\nRd/A: auto {rd['auto']:.2f}, "
            f"TS {rd['torrance-sparrow']:.2f}, GGX {rd['ggx']:.2f}", transform=ax.transAxes, va="top", fontsize=8.5,
            bbox=dict(facecolor="white", edgecolor="none", alpha=0.85, pad=1.5), zorder=5,
        )  # fmt: skip
        level = np.median(measured[window])
        low = max(min(level, measured.min()) * 0.6, measured.max() * 1e-5)
        high = measured.max() * 8.0  # room for the box above the peak
        ax.set_yscale("log")
        ax.set_ylim(low, high)
        log_ticks(ax, low, high)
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
            0.5, 0.0, "green channel (549 nm), τ = 0, first noise draw;\nbox: auto's choice, χ²/dof and each Rd / A;"
            "\ngrey bands: the albedo window;\n* A holds part of the lobe", ha="center", va="bottom", fontsize=9,
            transform=spare.transAxes,
        )  # fmt: skip
    else:
        axes[0, 0].legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("E / cos θi", fontsize=9.5)
    last = len(names) - (rows - 1) * cols  # panels in the last row
    for ax in axes[-1, :last].tolist() + (axes[-2, last:].tolist() if rows > 1 else []):
        ax.set_xlabel("light position θL (°)", fontsize=9.5)
    fig.tight_layout()
    fig.savefig(path, dpi=90)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "measured"
    parser.add_argument("--folder", type=Path, default=default, help="Folder of RGL *_rgb.bsdf files.")
    parser.add_argument("--protocol", choices=tuple(PROTOCOLS), default="peak", help="Noise and ceiling.")
    parser.add_argument("--models", default=",".join(MODELS), help="Censored models (default %(default)s).")
    parser.add_argument("--no-joint", action="store_true", help="Skip the joint censored/auto fit.")
    parser.add_argument("--tilts", default="0,10,-10", help="Tilts τ of the sampled points, degrees.")
    parser.add_argument("--seeds", type=int, default=10, help="Noise draws per material and tilt.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--albedo-peak-ratio", type=float, default=100.0, help="As real_materials.py's option.")
    parser.add_argument("--plot", type=Path, default=None, help="Write the figure there (PNG).")
    args = parser.parse_args()
    header("Each model on each measured material", args, packages=("numpy", "scipy", "mitsuba", "matplotlib"))
    files = measured_files(args.folder)
    if files is None:
        return
    import real_materials  # after this module is complete: it imports off_specular_albedo from it

    start_time = time.perf_counter()
    tilts = parse_floats(args.tilts)
    models = parse_list(args.models)
    combos = fit_combos(["li2007"], ["torrance-sparrow"]) + fit_combos(["censored"], models)
    if not args.no_joint:
        combos += fit_combos(["censored"], ["auto"], (True,))
    if args.plot is not None and not {"torrance-sparrow", "ggx", "auto"} <= set(models):
        raise SystemExit("--plot needs the models torrance-sparrow, ggx and auto")
    print(f"{len(files)} materials in {args.folder}; tilts {tilts}; {args.seeds} noise draws each")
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
    if args.protocol != "peak":
        print("saturated samples: " + ", ".join(f"{n} {pct(m['saturated'])}" for n, m in materials.items()))
    print()
    star = lambda name: name + ("" if materials[name]["albedo_ok"] else " *")  # noqa: E731

    rows = []
    for name, m in materials.items():
        for combo in combos:
            s = stats([m["fits"][combo]], with_rd=False)
            rows.append([star(name), label(*combo)] + cells(s) + [s["choice"]])
    print_table(
        "Per material and fit",
        ["material", "fit"] + COLUMNS + ["model fitted"],
        rows,
        notes=[
            "Over the band curves (tilt × draw × band; a joint fit's point counts once per band). χ²/dof: li2007's "
            "from its RMSE (docstring); a joint fit's over its three bands. χ² rejects: share with χ² beyond the "
            "0.999 quantile. A: off-specular albedo; lobe in A: the fitted lobe's own contribution to the albedo "
            "window, over A. model fitted: for auto, the BIC's choices."
        ],
    )

    single = [c for c in combos if c[0] == "censored" and c[1] != "auto" and not c[2]]
    auto, joint = ("censored", "auto", False), ("censored", "auto", True)
    rows = []
    for name, m in materials.items():
        row = [star(name)] + [stats([m["fits"][c]], with_rd=False)["chi2"] for c in single]
        if auto in m["fits"]:
            s = stats([m["fits"][auto]], with_rd=False)
            row += [s["chi2"], s["choice"], pct(s["ok"], 0), pct(s["poor"], 0)]
        rows.append(row)
    columns = ["material"] + [f"{SHORT.get(c[1], c[1])} χ²/dof" for c in single]
    columns += ["auto χ²/dof", "BIC choice", "auto OK", "auto POOR_FIT"] if auto in combos else []
    print_table("Per material: median χ²/dof of each censored model (per band), and the BIC's choice", columns, rows)

    if auto in combos:
        rows = []
        for name, m in materials.items():
            s = stats([m["fits"][auto]], with_rd=False)
            colour = m["highlight"] / m["highlight"].max() if m["highlight"].max() > 0 else np.full(3, np.nan)
            row = [star(name)] + [pct(s["where"][k], 0) for k in ("mirror", "grazing", "rest")]
            row += [pct(s["rel"]), pct(s["tail"]), ":".join(f"{c:.2f}" for c in colour)]
            if joint in m["fits"]:
                sj = stats([m["fits"][joint]], with_rd=False)
                row += [sj["chi2"], sj["choice"]]
            rows.append(row)
        columns = ["material", "χ² near mirror", "χ² grazing", "χ² rest", "Rd/A−1 med", "lobe in A", "highlight B:G:R"]
        columns += ["joint auto χ²/dof", "joint BIC choice"] if joint in combos else []
        samples = regions(np.array([0.0]))
        counts = "/".join(str(int(samples[k].sum())) for k in ("mirror", "grazing", "rest"))
        print_table(
            "Per material: where censored/auto misses, its Rd, and the highlight's colour",
            columns,
            rows,
            notes=[
                "χ² near mirror / grazing / rest: share of the per-band auto fits' χ² (unsaturated samples) from "
                "|θL − 2τ| < 20°, |θi| > 60° and the other lit samples (at τ = 0: " + counts + " samples). "
                "highlight B:G:R: the clean peak above A·cos θi per band at τ = 0, over the largest."
            ],
        )

    rows = []
    for combo in combos:
        s = stats([materials[n]["fits"][combo] for n in materials], with_rd=True)
        rows.append([label(*combo), s["fits"]] + cells(s) + [s["choice"]])
    print_table(
        "Summary over all materials (Rd columns: materials without * only)",
        ["fit", "fits"] + COLUMNS + ["model fitted"],
        rows,
    )
    print(f"sampling and fits: {elapsed:.0f} s")
    if args.plot is not None:
        figure(materials, args.plot)
        print(f"wrote {args.plot}")
    print(f"total {time.perf_counter() - start_time:.0f} s")


if __name__ == "__main__":
    main()
