"""The materials file as lines of text, for the command line."""

from __future__ import annotations

import numpy as np
import xarray as xr

from ..appearance.material_report import pooled_how


def material_lines(path) -> list[str]:
    """One line per material (name or nearest reference, points, gloss, pooled parameters), then the outliers."""
    with xr.open_dataset(path, engine="h5netcdf") as ds:
        ds = ds.load()
    lines = [f"{ds.sizes['material']} materials ({ds.attrs.get('library', '')} library):"]
    for k in range(ds.sizes["material"]):
        row = ds.isel(material=k)
        name = str(row["name"].values)
        shown = name if name != "unmatched" else f"unmatched (nearest {row['nearest'].values})"
        rs, rs_sd = float(row["specular_reflectance"]), float(row["specular_reflectance_sd"])
        gloss = f"Rs {rs:.4g}" + (f" ± {rs_sd:.2g}, " if np.isfinite(rs_sd) else " (F(n, 0°)), ")
        gloss += f"σ {float(row['roughness']):.4g} ± {float(row['roughness_sd']):.2g}°"
        if bool(row["pooled"]) and np.isfinite(float(row["roughness_crb"])):
            rs_crb = float(row["specular_reflectance_crb"])
            bound = f"Rs ± {rs_crb:.2g}, " if np.isfinite(rs_crb) else ""
            gloss += f" (bounds of the pooled data: {bound}σ ± {float(row['roughness_crb']):.2g}°)"
        if np.isfinite(float(row["refractive_index"])):
            low, high = row["refractive_index_interval"].values
            gloss += f", n {float(row['refractive_index']):.4f} (95 %: {low:.4f}–{high:.4f})"
        how = pooled_how(row)
        lines.append(
            f"  {k}: {shown}, ΔE {float(row['match_delta_e']):.2f}, {int(row['points'])} points, "
            f"{row['gloss_class'].values} ({row['model'].values}; {how}: {gloss})"
        )
    outliers = int((ds["label"].values < 0).sum())
    lines.append(f"outliers (label -1): {outliers} of {ds['label'].size} points")
    lines.append(f"wrote {path}")
    return lines
