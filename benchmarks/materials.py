"""How the estimators fare on measured materials (issue 16's starting point): each RGL BRDF
of ``../shared/measured/`` sampled along the scan geometry (``dichroma.synthetic.materials``),
at tilts 0°, +10° and −10°, with 1 % uniform noise of each curve's peak and no ceiling, then
estimated per band by li2007 and by the censored fit.

Per material and method it prints the median over points and bands of the residual RMSE over
``noise_sd`` (1 where the model fits as well as the noise allows), the share of fits with
status OK, and the median relative error of ``Rd`` against the material's off-specular albedo:
the median of ``E / cos θi`` over the light positions at least 40° from the mirror direction
(``|θL − 2τ| ≥ 40°``) with ``|θi| ≤ 60°`` (a material's diffuse level where its highlight is
faint; not a ground truth for glossy films whose lobe never dies out). It also draws measured
and reproduced curves of the green channel at τ = 0 for every material into one figure.

Run: ``python benchmarks/materials.py [--folder ../shared/measured] [--plot docs/materials.png]``.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import platform
from pathlib import Path

import numpy as np

import dichroma
from dichroma.models.reflection import reproduce
from dichroma.synthetic.materials import material_curves, material_measurement
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE as INC

TILTS = (0.0, 10.0, -10.0)
METHODS = ("li2007", "censored")


def off_specular_albedo(curves, tau):
    """Median ``E / cos θi`` per channel away from the mirror direction (module docstring)."""
    theta_i = INC - tau
    away = (np.abs(INC - 2 * tau) >= 40.0) & (np.abs(theta_i) <= 60.0)
    return np.median(curves[..., away] / np.cos(np.radians(theta_i[away])), axis=-1)


def scores(path):
    """Per method: median RMSE/noise_sd, share OK, median |Rd/albedo − 1|, and the parameters."""
    ds = material_measurement(path, shape=(1, len(TILTS)), normal_tilt=np.array([TILTS]), noise=0.01, seed=0)
    albedo = np.stack([off_specular_albedo(material_curves(path, INC, tau), tau) for tau in TILTS])  # (T, 3)
    out = {}
    for method in METHODS:
        params = dichroma.estimate(ds, method=method)
        rmse = params["rmse"].values[0] / ds["noise_sd"].values
        rd = params["diffuse_reflectance"].values[0]
        ok = params["status"].values[0] == dichroma.FitStatus.OK
        out[method] = (np.nanmedian(rmse), ok.mean(), np.nanmedian(np.abs(rd / albedo - 1.0)), params)
    return out


def figure(results, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted(results)
    cols = 4
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.0 * rows), squeeze=False)
    for ax, name in zip(axes.ravel(), names):
        measured = material_curves(results[name]["path"], INC, 0.0)[1]
        ax.plot(INC, measured, "k.", ms=2, label="measured (green)")
        for method, style in zip(METHODS, ("-", "--")):
            p = results[name][method][3].isel(line=0, pixel=0, wavelength=1)
            model = reproduce(
                INC, float(p["diffuse_reflectance"]), float(p["specular_reflectance"]), float(p["roughness"]),
                normal_tilt=float(p["fitted_normal_tilt"]),
            )  # fmt: skip
            ax.plot(INC, model, style, lw=1, label=method)
        ax.set_title(name.removesuffix("_rgb.bsdf"), fontsize=9)
        ax.set_yscale("symlog", linthresh=0.05)
    for ax in axes.ravel()[len(names) :]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    fig.supxlabel("light position θL (degrees), τ = 0")
    fig.tight_layout()
    fig.savefig(path, dpi=80)


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    default = Path(__file__).resolve().parents[2] / "shared" / "measured"
    parser.add_argument("--folder", type=Path, default=default)
    parser.add_argument("--plot", type=Path, default=None)
    args = parser.parse_args()
    files = sorted(args.folder.glob("*_rgb.bsdf"))
    if not files:
        raise SystemExit(f"no *_rgb.bsdf files in {args.folder}")
    machine = f"machine: {platform.machine()}, {os.cpu_count()} cores"
    print(f"{machine}; dichroma {dichroma.__version__}; {len(files)} materials")
    print("tilts 0, +10, -10 degrees; 1 % uniform noise of each curve's peak; no ceiling; per band\n")
    columns = [f"{method} {what}" for method in METHODS for what in ("RMSE/noise", "OK", "Rd err")]
    print("| material | " + " | ".join(columns) + " |")
    print("|---" * (len(columns) + 1) + "|")
    results = {}
    for path in files:
        results[path.name] = dict(scores(path), path=path)
        cells = []
        for method in METHODS:
            rmse, ok, err, _ = results[path.name][method]
            cells += [f"{rmse:.2f}", f"{ok:.0%}", f"{err:.1%}"]
        print(f"| {path.name.removesuffix('_rgb.bsdf')} | " + " | ".join(cells) + " |")
    if args.plot is not None:
        figure(results, args.plot)
        print(f"\nwrote {args.plot}")


if __name__ == "__main__":
    main()
