"""Issue 16's bars on measured materials: every RGL ``*_rgb.bsdf`` of a folder, sampled along
the scan geometry, under two exposure protocols, fitted per band (and jointly, ``--joint``) by
each method × model asked for.

Sampling: ``dichroma.synthetic.materials.material_curves`` (``E = π f(ωi, ωr) cos θi``, light
−90…90° every 0.75°, camera at 0°, θi = θL − τ, θr = −τ) at the tilts ``--tilts`` (0, +10,
−10°), each with ``--seeds`` independent noise draws. The three channels stand at 464, 549 and
611 nm (blue, green, red, the dominant wavelengths of the sRGB primaries). Gaussian noise is
added, then the ceiling clips (the physical order), and clipped samples are flagged saturated:

- **P1, exposed on the white**: full scale is where a white Lambertian facing the light reads,
  ``E = 1``. The noise SD is 1 % of full scale (0.01 in E) in every band; samples at or above 1
  are clipped to 1 and flagged.
- **P2, 1 % of the peak, glossy tops clipped**: the noise SD of each curve (band × tilt) is 1 %
  of its clean peak. A curve is *glossy* when its clean peak exceeds ``--gloss-ratio`` (2) times
  its off-specular level, the peak its Lambertian part would have (the off-specular albedo
  below: ``A·cos θi`` peaks at A, θi = 0 lying within the scan); a glossy curve is clipped at
  0.7 × its peak (its top 30 %), a matte one not at all (an albedo ≤ 0 counts as 0).

Fits: ``dichroma.fit(values, incidence, saturated=..., noise_sd=<the SD drawn>, method=...,
model=..., joint=..., normal_tilt=τ)`` with ``--tilt given`` (default), ``normal_tilt=None``
with ``--tilt free``. Every combination of ``--methods`` and ``--models`` that the installed
dichroma accepts is run (others are skipped, saying why), so new models (``ggx``, ``auto``) run
by name without edits; statuses are read by name from ``dichroma.FitStatus``.

Measures, per material × protocol × fit and over all materials per protocol: the share of fits
(band curves; for a joint fit, each band of a point with the point's status) with status OK;
the shares of the other statuses; among OK fits, the share with ``Rd < 0``; among fits whose
residual RMSE exceeds 3 × noise_sd, the share not OK; the median residual RMSE / noise_sd of OK
fits; the median ΔE2000 of the ``Rd`` colour against the off-specular albedo.

Off-specular albedo (as ``benchmarks/materials.py``): per band and tilt, the median of
``E / cos θi`` of the clean curve over the light positions at least 40° from the mirror
direction (``|θL − 2τ| ≥ 40°``) with ``|θi| ≤ 60°``. It is a ground truth only where the lobe
has died out by then. ``--albedo-materials auto`` (default) keeps a material unless (a) its
albedo is ≤ 0 in some band (the RGB fit of the database goes negative: cg_sunflower's blue),
(b) some band's clean peak exceeds ``--albedo-peak-ratio`` (100) × its albedo at some tilt (a
lobe that strong still holds several % of the albedo 40° from the mirror: the glossy vinyl
films cc_ibiza_sunset, chm_light_blue, vch_golden_yellow), or (c) at τ = 0, ``E / cos θi``
falls by more than 20 % between the near (40–50° from the mirror) and far (≥ 50°) parts of
the window in some band (a level still falling: leaf_maple's blue). On the thirteen materials
of ``../shared/measured`` the thresholds have wide margins: peak ratios ≤ 24 are kept, ≥ 388
dropped; near/far ratios ≥ 0.93 kept, ≤ 0.75 dropped (vch_golden_yellow, 0.91, goes by (b)).
``--albedo-materials all`` or a list of names overrides the rule.

ΔE2000: the ``Rd`` of the three bands, and the albedo, read as **linear sRGB** channels (R =
611 nm, G = 549 nm, B = 464 nm; the RGB files are sRGB-primaried tristimulus data, so a band's
reflectance is the channel value), → XYZ (sRGB matrix, D65, no transfer function) → CIELAB
(D65 white) → ``colour.delta_E(..., method="CIE 2000")``, per point (material × tilt × seed),
over every fit whose three ``Rd`` are finite, whatever their status.

Bars (issue 16, for ``method="censored", model="auto"``; printed for every fit run): no OK fit
with ``Rd < 0``; ≥ 95 % of fits with RMSE > 3σ not OK; median RMSE/σ of OK fits ≤ 1.5;
median ΔE2000 ≤ 1.0 on the albedo materials, in both protocols.

Run: ``PYTHONPATH=src python benchmarks/real_materials.py [--folder DIR] [--methods
li2007,censored] [--models torrance-sparrow,microfacet] [--joint] [--tilt given|free]
[--seeds 16] [--quick]``. Needs Mitsuba 3 (``pip install 'dichroma[measured]'``); without the
folder or Mitsuba it prints why and exits. It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import dichroma  # noqa: E402
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC  # noqa: E402
from issue16_common import (  # noqa: E402
    OK,
    bar,
    fit_combos,
    header,
    label,
    measured_files,
    parse_floats,
    parse_list,
    pct,
    print_table,
    status_shares,
)
from materials import off_specular_albedo  # noqa: E402  (the definition benchmarks/materials.py uses)

PROTOCOLS = {
    "P1": "exposed on the white: ceiling E = 1, noise SD 0.01",
    "P2": "noise SD 1 % of each band's peak, glossy curves clipped at 0.7 × peak",
}
FALL_LIMIT = 0.8  # rule (c) of the albedo materials: far/near level of E / cos θi at τ = 0


def albedo_exclusion(clean, albedo, tilts, peak_ratio):
    """Why a material's off-specular albedo is no ground truth (module docstring), or ``""``.

    ``clean`` (T, 3, J) and ``albedo`` (T, 3) at the tilts ``tilts``."""
    reasons = []
    if (albedo <= 0).any():
        reasons.append(f"albedo ≤ 0 in a band ({albedo.min():.3g})")
    ratio = clean.max(axis=-1) / np.where(albedo > 0, albedo, np.nan)
    if np.nanmax(ratio, initial=0.0) > peak_ratio:
        reasons.append(f"peak {np.nanmax(ratio):.0f} × albedo")
    if 0.0 in tilts:
        k = list(tilts).index(0.0)
        level = clean[k] / np.cos(np.radians(INC))
        window = (np.abs(INC) >= 40.0) & (np.abs(INC) <= 60.0)
        near, far = window & (np.abs(INC) < 50.0), window & (np.abs(INC) >= 50.0)
        fall = np.median(level[:, far], axis=-1) / np.median(level[:, near], axis=-1)
        if fall.min() < FALL_LIMIT:
            reasons.append(f"E/cos θi falls to {fall.min():.2f} across the window")
    return "; ".join(reasons)


def observe(clean, albedo, protocol, gloss_ratio, rng):
    """Noisy, clipped curves of ``clean`` (N, 3, J) under a protocol: values, saturated, noise SD (N, 3)."""
    peak = clean.max(axis=-1)
    if protocol == "P1":
        sd = np.full(peak.shape, 0.01)
        ceiling = np.ones(peak.shape)
    else:
        sd = 0.01 * peak
        glossy = peak > gloss_ratio * np.maximum(albedo, 0.0)
        ceiling = np.where(glossy, 0.7 * peak, np.inf)
    noisy = clean + rng.normal(size=clean.shape) * sd[..., None]
    saturated = noisy >= ceiling[..., None]
    return np.minimum(noisy, ceiling[..., None]), saturated, sd


def srgb_lab(bgr):
    """CIELAB (D65) of reflectances of the (blue, green, red) bands read as linear sRGB."""
    import colour

    space = colour.RGB_COLOURSPACES["sRGB"]
    xyz = colour.RGB_to_XYZ(np.asarray(bgr, dtype=float)[..., ::-1], space, apply_cctf_decoding=False)
    return colour.XYZ_to_Lab(xyz, space.whitepoint)


def delta_e(rd, albedo):
    """ΔE2000 per point between the colours of ``rd`` and ``albedo`` (..., 3); NaN where ``rd`` is not finite."""
    import colour

    out = np.full(rd.shape[:-1], np.nan)
    ok = np.isfinite(rd).all(axis=-1)
    if ok.any():
        out[ok] = colour.delta_E(srgb_lab(rd[ok]), srgb_lab(albedo[ok]), method="CIE 2000")
    return out


def run_fit(values, saturated, sd, tau, method, model, joint, tilt_given):
    """Rd (N, 3), status (N, 3) and RMSE / noise_sd (N, 3) of one fit of every point."""
    if tilt_given:
        tilt = tau if joint else np.broadcast_to(tau[:, None], sd.shape)
    else:
        tilt = None
    r = dichroma.fit(
        values, INC, saturated=saturated, noise_sd=sd, normal_tilt=tilt, method=method, model=model, joint=joint
    )
    status = np.broadcast_to(r.status[:, None] if joint else r.status, sd.shape)
    return np.asarray(r.diffuse_reflectance), np.asarray(status), np.asarray(r.rmse) / sd


def summarise(parts, with_albedo):
    """Aggregate of the per-point arrays of one or several materials (dict of lists)."""
    rd = np.concatenate([p["rd"] for p in parts]).ravel()
    status = np.concatenate([p["status"] for p in parts]).ravel()
    ratio = np.concatenate([p["ratio"] for p in parts]).ravel()
    de = [p["de"] for p in parts if p["albedo_ok"] or not with_albedo]
    de = np.concatenate(de) if de else np.array([])
    ok = status == OK
    bad = ratio > 3.0
    de = de[np.isfinite(de)]
    return dict(
        fits=rd.size,
        ok=float(ok.mean()),
        others=status_shares(status),
        ok_negative=int((ok & (rd < 0)).sum()),
        ok_negative_share=float((ok & (rd < 0)).sum() / max(ok.sum(), 1)),
        bad=int(bad.sum()),
        bad_not_ok=float((~ok[bad]).mean()) if bad.any() else np.nan,
        ratio_all=float(np.nanmedian(ratio)) if ratio.size else np.nan,
        ratio_ok=float(np.nanmedian(ratio[ok])) if ok.any() else np.nan,
        de=float(np.median(de)) if de.size else np.nan,
        de_p90=float(np.percentile(de, 90)) if de.size else np.nan,
        de_points=int(de.size),
    )


def row_cells(s):
    return [
        s["fits"],
        pct(s["ok"], 0),
        s["others"],
        s["ratio_all"],
        s["ratio_ok"],
        f"{s['ok_negative']} ({pct(s['ok_negative_share'])})",
        f"{pct(s['bad_not_ok'], 0)} of {s['bad']}" if s["bad"] else "none",
        s["de"],
    ]


COLUMNS = [
    "fits",
    "OK",
    "other statuses",
    "RMSE/σ med",
    "RMSE/σ med OK",
    "OK with Rd<0",
    "not OK among RMSE>3σ",
    "ΔE2000 med",
]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "measured"
    parser.add_argument("--folder", type=Path, default=default, help="Folder of RGL *_rgb.bsdf files.")
    parser.add_argument("--methods", default="li2007,censored", help="Comma-separated methods (default %(default)s).")
    parser.add_argument(
        "--models", default="torrance-sparrow,microfacet", help="Comma-separated models (default %(default)s)."
    )
    parser.add_argument("--joint", action="store_true", help="Also fit the three bands of a point jointly.")
    parser.add_argument("--tilt", choices=("given", "free"), default="given", help="normal_tilt=τ, or None.")
    parser.add_argument("--tilts", default="0,10,-10", help="Tilts τ of the sampled points, degrees.")
    parser.add_argument("--seeds", type=int, default=16, help="Noise draws per material and tilt.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--protocols", default="P1,P2", help="P1 (exposed on the white), P2 (1 %% of the peak).")
    parser.add_argument(
        "--gloss-ratio", type=float, default=2.0, help="P2: peak over off-specular level of a glossy curve."
    )
    parser.add_argument(
        "--albedo-materials",
        default="auto",
        help="Materials whose albedo is a ground truth for ΔE: auto (the rule), all, or names (default %(default)s).",
    )
    parser.add_argument("--albedo-peak-ratio", type=float, default=100.0, help="Rule (b) of --albedo-materials auto.")
    parser.add_argument("--quick", action="store_true", help="Two noise draws: checks the script in about 30 s.")
    args = parser.parse_args()
    if args.quick:
        args.seeds = 2
    header(
        "dichroma on measured materials: issue 16's bars",
        args,
        packages=("numpy", "scipy", "colour-science", "mitsuba"),
    )
    files = measured_files(args.folder)
    if files is None:
        return
    from dichroma.synthetic.materials import material_curves

    start_time = time.perf_counter()
    tilts = parse_floats(args.tilts)
    protocols = [p for p in parse_list(args.protocols) if p in PROTOCOLS]
    combos = fit_combos(parse_list(args.methods), parse_list(args.models), (False, True) if args.joint else (False,))
    names = [f.name.removesuffix("_rgb.bsdf") for f in files]
    chosen = parse_list(args.albedo_materials)

    materials = {}
    for name, path in zip(names, files):
        clean = material_curves(path, INC, np.array(tilts))  # (T, 3, J)
        albedo = np.stack([off_specular_albedo(clean[k], tau) for k, tau in enumerate(tilts)])  # (T, 3)
        reason = albedo_exclusion(clean, albedo, tilts, args.albedo_peak_ratio)
        if chosen == ["auto"]:
            albedo_ok = not reason
        else:
            albedo_ok = chosen == ["all"] or name in chosen
            reason = "" if albedo_ok else "not in --albedo-materials"
        materials[name] = dict(clean=clean, albedo=albedo, albedo_ok=albedo_ok, reason=reason)
    print(f"{len(files)} materials in {args.folder}; tilts {tilts}; {args.seeds} noise draws each; fits per band")
    print("albedo materials (ΔE2000 bar): " + ", ".join(n for n in names if materials[n]["albedo_ok"]))
    for n in names:
        if not materials[n]["albedo_ok"]:
            print(f"  excluded {n}: {materials[n]['reason']}")
    print()

    results = {}  # (protocol, combo) -> list of per-material parts
    for p_index, protocol in enumerate(protocols):
        rows = []
        for m_index, name in enumerate(names):
            m = materials[name]
            rng = np.random.default_rng([args.seed, p_index, m_index])
            clean = np.tile(m["clean"], (args.seeds, 1, 1))  # (S·T, 3, J), seed-major
            albedo = np.tile(m["albedo"], (args.seeds, 1))
            tau = np.tile(np.array(tilts), args.seeds)
            values, saturated, sd = observe(clean, albedo, protocol, args.gloss_ratio, rng)
            for combo in combos:
                rd, status, ratio = run_fit(values, saturated, sd, tau, *combo, tilt_given=args.tilt == "given")
                part = dict(rd=rd, status=status, ratio=ratio, de=delta_e(rd, albedo), albedo_ok=m["albedo_ok"])
                results.setdefault((protocol, combo), []).append(part)
                s = summarise([part], with_albedo=False)
                if not m["albedo_ok"]:
                    s["de"] = np.nan
                rows.append([name, label(*combo), f"{saturated.mean():.1%}"] + row_cells(s))
        print_table(
            f"{protocol}: {PROTOCOLS[protocol]}; per material",
            ["material", "fit", "saturated"] + COLUMNS,
            rows,
            notes=[
                "fits: band curves (material × tilt × draw × band). RMSE/σ: residual RMSE over noise_sd. "
                "ΔE2000: median over points of the Rd colour against the off-specular albedo, albedo materials only."
            ],
        )

    rows = []
    for protocol in protocols:
        for combo in combos:
            s = summarise(results[(protocol, combo)], with_albedo=True)
            results[(protocol, combo)] = s
            rows.append([protocol, label(*combo)] + row_cells(s) + [s["de_p90"], s["de_points"]])
    print_table(
        "Summary per protocol: every material (ΔE2000 on the albedo materials only)",
        ["protocol", "fit"] + COLUMNS + ["ΔE2000 p90", "ΔE points"],
        rows,
        notes=["ΔE2000 p90: the 90th percentile over the points; ΔE points: points with three finite Rd."],
    )

    print("## Bars (issue 16; the target is censored with model='auto')")
    for protocol in protocols:
        for combo in combos:
            s = results[(protocol, combo)]
            print(f"{protocol}, {label(*combo)}:")
            bar("no OK fit with Rd < 0", f"{s['ok_negative']} of {s['fits']} fits", s["ok_negative"] == 0, "0")
            if s["bad"]:
                bar(
                    "fits with RMSE > 3σ that are not OK",
                    f"{pct(s['bad_not_ok'])} of {s['bad']}",
                    s["bad_not_ok"] >= 0.95,
                    "≥ 95 %",
                )
            else:
                bar("fits with RMSE > 3σ that are not OK", "no fit has RMSE > 3σ", True, "≥ 95 %")
            ratio = s["ratio_ok"]
            bar("median RMSE/σ of OK fits", f"{ratio:.2f}", None if np.isnan(ratio) else ratio <= 1.5, "≤ 1.5")
            de = s["de"]
            bar(
                "median ΔE2000 of the Rd colour, albedo materials",
                f"{de:.2f} over {s['de_points']} points",
                None if np.isnan(de) else de <= 1.0,
                "≤ 1.0",
            )
    print(f"\ntotal {time.perf_counter() - start_time:.0f} s")


if __name__ == "__main__":
    main()
