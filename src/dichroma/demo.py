"""The built-in job: simulate a raw scan of the colour cylinder, calibrate it,
estimate its parameters and score them against the truth (issue 3)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from . import render, report
from .calibration import calibrate
from .colorimetry import delta_e2000, spectra_to_lab
from .estimate import estimate
from .io.store import save_dataset
from .report import ILLUMINANTS
from .simulate import MATERIALS, simulate

#: Wavelength range of the Rd score (the sensor is too weak in the violet to do better there).
SCORE_RANGE = (450.0, 700.0)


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


def score(params: xr.Dataset, truth: xr.Dataset, measurement: xr.Dataset) -> Score:
    """Compare a parameters file with ``truth.nc`` of the simulator."""
    rd = params["diffuse_reflectance"]
    true_rd = truth["diffuse_reflectance"].sel(wavelength=rd["wavelength"])
    band = (rd["wavelength"] >= SCORE_RANGE[0]) & (rd["wavelength"] <= SCORE_RANGE[1])
    wl = rd["wavelength"].values
    de = delta_e2000(spectra_to_lab(np.nan_to_num(rd.values), wl), spectra_to_lab(true_rd.values, wl))
    sigma_err = np.abs(params["roughness_point"] - truth["roughness_point"]) / truth["roughness_point"]
    rs_err = np.abs(params["specular_reflectance_point"] - truth["specular_reflectance_point"]) / truth["specular_reflectance_point"]
    material, colour = truth["material"].values, truth["colour"].values
    names = dict(item.split(": ", 1) for item in truth["colour"].attrs["flag_meanings"].split("; "))

    def rd_error(mask):
        diff = np.abs(rd - true_rd).values[mask][:, band.values]
        return float(np.nanmean(diff) / np.mean(true_rd.values[mask][:, band.values]))

    patches = []
    for c in np.unique(colour):
        for m in np.unique(material[colour == c]):
            mask = (colour == c) & (material == m)
            patches.append([names[str(c)], MATERIALS[int(m)], int(mask.sum()), 100 * rd_error(mask),
                            float(np.mean(de[mask])), 100 * float(np.nanmedian(rs_err.values[mask])),
                            100 * float(np.nanmedian(sigma_err.values[mask]))])
    # The cylinder scores Rd on matte paper and σ on glossy paper; the glazed teacup on all its points.
    matte = material == 0 if (material == 0).any() else np.ones(material.shape, bool)
    glossy = np.isin(material, (1, 3))
    return Score(
        wavelength_fit_correlation=float(measurement.attrs.get("wavelength_fit_correlation", np.nan)),
        saturated_fraction=float(measurement["saturated"].mean()),
        matte_rd_error=rd_error(matte) if matte.any() else float("nan"),
        mean_delta_e=float(np.mean(de)),
        glossy_sigma_error=float(np.nanmedian(sigma_err.values[glossy])) if glossy.any() else float("nan"),
        glossy_rs_error=float(np.nanmedian(rs_err.values[glossy])) if glossy.any() else float("nan"),
        patches=patches,
    )


def run(out_dir, *, obj="cylinder", lines=24, pixels=24, light_step=0.75, seed=0, progress=None):
    """simulate → calibrate → estimate → score; every file is left in ``out_dir``.

    ``progress(stage, done, total)`` is called as the stages advance.
    Returns the :class:`Score` and the paths written.
    """
    out = Path(out_dir)
    acquisition = out / "acquisition"
    n_captures = int(round(180 / light_step)) + 1
    tick = (lambda stage, total: (lambda n: progress(stage, n, total))) if progress else (lambda stage, total: None)
    manifest = simulate(acquisition, obj=obj, lines=lines, pixels=pixels, light_step=light_step, seed=seed,
                        progress=tick("simulate", n_captures))
    measurement = calibrate(manifest, output=out / "measurement.zarr", progress=tick("calibrate", n_captures))
    params = estimate(measurement, progress=tick("estimate", lines * pixels * measurement.sizes["wavelength"])).compute()
    params.attrs["source"] = str(out / "measurement.zarr")
    save_dataset(params, out / "parameters.nc")
    truth = xr.open_dataset(acquisition / "truth.nc", engine="h5netcdf").load()
    save_dataset(truth, out / "truth.nc")
    paths = {"acquisition": acquisition, "measurement": out / "measurement.zarr",
             "parameters": out / "parameters.nc", "truth": out / "truth.nc"}
    for illuminant in ILLUMINANTS:
        paths[f"cylinder under {illuminant}"] = render.save_png(
            render.cylinder(params, light_deg=30.0, illuminant=illuminant), out / f"cylinder_{illuminant}.png")
    paths["opened-up diffuse colour"] = render.save_png(render.opened_up(params), out / "opened_diffuse.png")
    paths["report"] = report.write(out / "report.html", measurement, params, truth,
                                   sources={"measurement": "measurement.zarr", "parameters": "parameters.nc",
                                            "truth": "truth.nc"})
    return score(params, truth, measurement), paths
