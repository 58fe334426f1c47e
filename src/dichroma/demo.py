"""The built-in job: simulate a raw scan of the colour cylinder, calibrate it,
estimate its parameters and score them against the truth (issue 3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from .acquisition.calibration import calibrate
from .appearance import render, report
from .appearance.colorimetry import delta_e2000, spectra_to_lab
from .appearance.report import ILLUMINANTS
from .appearance.scoring import SCORE_RANGE, median_relative_error, patch_names, rd_error
from .estimate import estimate
from .io.store import save_dataset
from .synthetic.captures import simulate


@dataclass(frozen=True)
class Score:
    """Recovered parameters against the truth, per patch and overall."""

    wavelength_fit_correlation: float
    saturated_fraction: float
    matte_rd_error: float  # mean |est − true| / mean true over matte points (all, if none), 450–700 nm
    mean_delta_e: float  # CIEDE2000 under D65 over all points
    glossy_sigma_error: float  # median |est − true| / true of σ over glossy (or glazed) points
    glossy_rs_error: float
    patches: list  # rows: colour, material, points, Rd error %, ΔE2000, Rs error %, σ error %
    rd_points: str = "matte points"  # the points the Rd error is over
    gloss_points: str = "glossy points"  # and those of the σ and Rs errors


def score(params: xr.Dataset, truth: xr.Dataset, measurement: xr.Dataset) -> Score:
    """Compare a parameters file with ``truth.nc`` of the simulator."""
    order = ("line", "pixel", "wavelength")
    rd = params["diffuse_reflectance"].transpose(*order)
    wl = rd["wavelength"].values
    est_rd = rd.values
    true_rd = truth["diffuse_reflectance"].sel(wavelength=rd["wavelength"]).transpose(*order).values
    de = delta_e2000(spectra_to_lab(np.nan_to_num(est_rd), wl), spectra_to_lab(true_rd, wl))
    point = lambda ds, name: ds[name].transpose("line", "pixel").values  # noqa: E731
    sigma, true_sigma = point(params, "roughness_point"), point(truth, "roughness_point")
    rs, true_rs = point(params, "specular_reflectance_point"), point(truth, "specular_reflectance_point")
    material, colour = point(truth, "material"), point(truth, "colour")
    colours, materials = patch_names(truth)
    patches = []
    for c in np.unique(colour):
        for m in np.unique(material[colour == c]):
            mask = (colour == c) & (material == m)
            patches.append(
                [
                    colours.get(int(c), str(c)),
                    materials.get(int(m), str(m)),
                    int(mask.sum()),
                    100 * rd_error(est_rd, true_rd, wl, mask),
                    float(np.mean(de[mask])),
                    100 * median_relative_error(rs, true_rs, mask),
                    100 * median_relative_error(sigma, true_sigma, mask),
                ]
            )
    # The cylinder scores Rd on matte paper and σ on glossy paper; the glazed teacup on all its points.
    matte = material == 0 if (material == 0).any() else np.ones(material.shape, bool)
    glossy = np.isin(material, (1, 3))
    return Score(
        wavelength_fit_correlation=float(measurement.attrs.get("wavelength_fit_correlation", np.nan)),
        saturated_fraction=float(measurement["saturated"].mean()),
        matte_rd_error=rd_error(est_rd, true_rd, wl, matte),
        mean_delta_e=float(np.mean(de)),
        glossy_sigma_error=median_relative_error(sigma, true_sigma, glossy) if glossy.any() else float("nan"),
        glossy_rs_error=median_relative_error(rs, true_rs, glossy) if glossy.any() else float("nan"),
        patches=patches,
        rd_points="matte points" if (material == 0).any() else "all points (none matte)",
        gloss_points=" and ".join(f"{materials.get(int(m), str(m))} points" for m in np.unique(material[glossy])),
    )


def score_columns() -> tuple[str, ...]:
    """Headings of :attr:`Score.patches`' columns."""
    low, high = SCORE_RANGE
    return (
        "colour",
        "material",
        "points",
        f"Rd err % ({low:g}–{high:g} nm)",
        "ΔE2000 (D65)",
        "Rs err % (median)",
        "σ err % (median)",
    )


def score_lines(result: Score) -> list[str]:
    """The overall scores of a :class:`Score` as lines of text (what ``dichroma demo`` prints under its table)."""
    low, high = SCORE_RANGE
    return [
        f"wavelength fit C = {result.wavelength_fit_correlation:.6f}; "
        f"{result.saturated_fraction:.2%} of samples saturated",
        f"{result.rd_points}: Rd error {100 * result.matte_rd_error:.2f} % "
        f"(mean |est − true| / mean true, {low:g}–{high:g} nm)",
        f"all points: mean ΔE2000 under D65 {result.mean_delta_e:.2f}",
        f"{result.gloss_points or 'glossy points'}: median σ error {100 * result.glossy_sigma_error:.2f} %, "
        f"median Rs error {100 * result.glossy_rs_error:.2f} %",
    ]


def run(out_dir, *, obj="cylinder", lines=24, pixels=24, light_step=0.75, seed=0, progress=None):
    """simulate → calibrate → estimate → score; every file is left in ``out_dir``.

    ``progress(stage, done, total)`` is called as the stages advance.
    Returns the :class:`Score` and the paths written.
    """
    out = Path(out_dir)
    acquisition = out / "acquisition"
    n_captures = int(round(180 / light_step)) + 1
    tick = (lambda stage, total: lambda n: progress(stage, n, total)) if progress else (lambda stage, total: None)
    manifest = simulate(
        acquisition,
        obj=obj,
        lines=lines,
        pixels=pixels,
        light_step=light_step,
        seed=seed,
        progress=tick("simulate", n_captures),
    )
    measurement = calibrate(
        manifest,
        output=out / "measurement.zarr",
        progress=(lambda n, total: progress("calibrate", n, total)) if progress else None,
    )
    params = estimate(
        measurement, progress=tick("estimate", lines * pixels * measurement.sizes["wavelength"])
    ).compute()
    params.attrs["source"] = str(out / "measurement.zarr")
    save_dataset(params, out / "parameters.nc")
    truth = xr.open_dataset(acquisition / "truth.nc", engine="h5netcdf").load()
    save_dataset(truth, out / "truth.nc")
    paths = {
        "acquisition": acquisition,
        "measurement": out / "measurement.zarr",
        "parameters": out / "parameters.nc",
        "truth": out / "truth.nc",
    }
    for illuminant in ILLUMINANTS:
        paths[f"cylinder under {illuminant}"] = render.save_png(
            render.cylinder(params, light_deg=30.0, illuminant=illuminant), out / f"cylinder_{illuminant}.png"
        )
    opened = render.opened_up(params)
    paths["opened-up diffuse colour"] = render.save_png(
        opened, out / "opened_diffuse.png", upscale=render.point_size(opened)
    )
    paths["report"] = report.write(
        out / "report.html",
        measurement,
        params,
        truth,
        sources={"measurement": "measurement.zarr", "parameters": "parameters.nc", "truth": "truth.nc"},
    )
    return score(params, truth, measurement), paths
