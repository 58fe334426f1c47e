"""The report's section on materials (issue 20), from a file ``dichroma materials`` wrote: the
label map, one row per material, and each material's mean spectrum against its nearest reference."""

from __future__ import annotations

import html

import numpy as np

from ..status import FitStatus
from .page import figure_html, png_base64, table_html


def pooled_how(row) -> str:
    """How a material's gloss was found, in words: pooled, pooled but POOR_FIT (its points do
    not share one gloss), or the median of its points' estimates (a file without
    ``pooled_status``, from before it, reads as a fit that passed)."""
    if not bool(row["pooled"]):
        return "median of the points"
    if "pooled_status" in row and int(row["pooled_status"]) == FitStatus.POOR_FIT:
        return f"pooled, POOR_FIT: χ²/dof {float(row['chi2_per_dof']):.3g}, its points do not share one gloss"
    return "pooled"


def label_map(materials):
    """The opened-up scan coloured by material (a colour each, outliers black), each material's
    number written on one of its own points."""
    import matplotlib.pyplot as plt
    from matplotlib import colormaps
    from matplotlib.colors import ListedColormap

    label = materials["label"].transpose("pixel", "line").values
    count = materials.sizes["material"]
    palette = colormaps["tab20"](np.arange(max(count, 1)) % 20)[:, :3]
    figure, ax = plt.subplots(figsize=(6.0, 3.6), constrained_layout=True)
    cmap = ListedColormap(np.vstack([[0.0, 0.0, 0.0], palette]))
    ax.imshow(label + 1, cmap=cmap, vmin=0, vmax=max(count, 1), origin="lower", interpolation="nearest")
    for k in range(count):
        rows, cols = np.nonzero(label == k)
        if rows.size:  # the member nearest the members' centre: on the material, not beside it
            i = np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2)
            ax.text(
                cols[i],
                rows[i],
                str(k),
                ha="center",
                va="center",
                fontsize=7,
                color="white",
                bbox={"facecolor": "black", "alpha": 0.5, "pad": 1, "linewidth": 0},
            )
    ax.set_xlabel("line (turntable)")
    ax.set_ylabel("pixel (slit)")
    ax.set_title("materials (black: outliers)")
    plt.close(figure)
    return figure


def spectra_figure(materials):
    """Each material's mean Rd (±2 SE) against its nearest reference (dashed)."""
    import matplotlib.pyplot as plt

    count = materials.sizes["material"]
    columns = min(4, max(count, 1))
    rows = -(-max(count, 1) // columns)
    figure, axes = plt.subplots(
        rows, columns, figsize=(3.0 * columns, 2.3 * rows), squeeze=False, constrained_layout=True
    )
    wl = materials["wavelength"].values
    for k, ax in enumerate(axes.ravel()):
        if k >= count:
            ax.axis("off")
            continue
        row = materials.isel(material=k)
        mean, se = row["diffuse_reflectance"].values, row["diffuse_reflectance_sd"].values
        ax.fill_between(wl, mean - 2 * se, mean + 2 * se, color="tab:blue", alpha=0.3, linewidth=0)
        ax.plot(wl, mean, color="tab:blue", label="material")
        ax.plot(wl, row["reference_reflectance"].values, "--", color="k", label=str(row["nearest"].values))
        name = str(row["name"].values)
        ax.set_title(f"{k}: {name}, {row['gloss_class'].values} (ΔE {float(row['match_delta_e']):.1f})", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.legend(fontsize=6, loc="best")
        ax.set_xlabel("wavelength (nm)", fontsize=7)
        ax.set_ylabel("Rd", fontsize=7)
    plt.close(figure)
    return figure


def section(materials) -> str:
    """The HTML of the section."""
    head = [
        "material",
        "name",
        "nearest",
        "ΔE2000 (max of D65, A, F11)",
        "angle (°)",
        "points",
        "gloss",
        "model",
        "Rs",
        "σ (°)",
        "n",
        "how",
    ]
    body = []
    for k in range(materials.sizes["material"]):
        row = materials.isel(material=k)
        fmt = lambda v, sd: "—" if not np.isfinite(v) else (f"{v:.4g}" + (f" ± {sd:.2g}" if np.isfinite(sd) else ""))  # noqa: E731
        cells = [
            str(k),
            str(row["name"].values),
            str(row["nearest"].values),
            f"{float(row['match_delta_e']):.2f}",
            f"{float(row['match_angle']):.2f}",
            str(int(row["points"])),
            str(row["gloss_class"].values),
            str(row["model"].values),
            fmt(float(row["specular_reflectance"]), float(row["specular_reflectance_sd"])),
            fmt(float(row["roughness"]), float(row["roughness_sd"])),
            fmt(float(row["refractive_index"]), float(row["refractive_index_sd"])),
            pooled_how(row),
        ]
        body.append(cells)
    outliers = int((materials["label"].values < 0).sum())
    return (
        "<h2>Materials</h2>"
        f"<p>{materials.sizes['material']} materials, {outliers} outlier points; names from the "
        f"{html.escape(str(materials.attrs.get('library', '')))} library, unmatched beyond ΔE2000 "
        f"{materials.attrs.get('match_delta_e_limit', '')} or {materials.attrs.get('match_angle_limit', '')}°.</p>"
        + table_html(head, body)
        + figure_html(png_base64(figure=label_map(materials)), "The materials over the opened-up scan.", "figure")
        + figure_html(
            png_base64(figure=spectra_figure(materials)),
            "Each material's mean diffuse reflectance (±2 standard errors) and its nearest reference.",
            "figure",
        )
    )
