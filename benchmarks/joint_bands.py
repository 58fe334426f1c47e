"""Issue 18, item 7's bar: ``--joint`` on a measurement whose edge pixels lack one band.

A simulated measurement (:func:`dichroma.synthetic.measurements.measurement`: ``--lines`` ×
``--pixels`` points, 8 bands 380–700 nm, ±``--noise`` noise, ``--saturation`` clipped) has its
first band (380 nm) set to NaN in the ``--edge`` pixels at each end of the slit (a vignetted
edge: 8 of 21 pixels, 38 % of the points). It is estimated ``censored`` and ``joint``, and:

- a point counts as *kept* where its other bands have a finite ``diffuse_reflectance`` and it
  has a finite ``specular_reflectance_point``, with no status INVALID_INPUT in those bands;
  the bar is ≥ 99 % of the points kept;
- the kept edge points are compared with the same points fitted without the 380 nm band
  (the measurement cut to 426–700 nm): the RMS and largest difference of ``Rd``, ``Rs`` and
  ``σ`` in units of their standard errors (the fit on the usable bands is that fit: 0);
- and with the clean measurement fitted on all 8 bands (RMS and largest difference in SEs
  over the bands fitted in both: within noise, an RMS below 1 SE);
- the points without a NaN band must be bit-identical to the clean fit.

Run: ``python benchmarks/joint_bands.py`` (a few seconds).
"""

from __future__ import annotations

import argparse

import numpy as np

import dichroma
from dichroma.status import FitStatus
from dichroma.synthetic.measurements import measurement


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--lines", type=int, default=10)
    parser.add_argument("--pixels", type=int, default=21)
    parser.add_argument("--edge", type=int, default=4, help="pixels at each end lacking the first band")
    parser.add_argument("--noise", type=float, default=0.02)
    parser.add_argument("--saturation", type=float, default=0.2)
    parser.add_argument("--seed", type=int, default=18)
    args = parser.parse_args()
    wavelengths = np.linspace(380.0, 700.0, 8)
    ds, _ = measurement(
        shape=(args.lines, args.pixels),
        wavelengths=wavelengths,
        noise=args.noise,
        saturation=args.saturation,
        seed=args.seed,
        rd=np.linspace(60.0, 120.0, 8),
    )
    clean = dichroma.estimate(ds, method="censored", joint=True)
    edge = np.zeros(args.pixels, bool)
    edge[: args.edge] = edge[-args.edge :] = True
    damaged = ds.copy(deep=True)
    damaged["reflection"].values[:, edge, 0, :] = np.nan
    params = dichroma.estimate(damaged, method="censored", joint=True)
    without = dichroma.estimate(ds.isel(wavelength=slice(1, None)), method="censored", joint=True)

    others = params.isel(wavelength=slice(1, None))
    kept = (
        np.isfinite(others["diffuse_reflectance"]).all("wavelength")
        & (others["status"] != FitStatus.INVALID_INPUT).all("wavelength")
        & np.isfinite(params["specular_reflectance_point"])
    ).values
    n_points, n_edge = kept.size, int(edge.sum()) * args.lines
    print(f"points {n_points}, of which {n_edge} ({100 * n_edge / n_points:.1f} %) lack the 380 nm band")
    print(f"kept: {int(kept.sum())} of {n_points} ({100 * kept.mean():.2f} %); bar ≥ 99 %")
    left_out = int((params["status"].isel(wavelength=0) == FitStatus.INVALID_INPUT).sum())
    print(f"380 nm bands with status INVALID_INPUT: {left_out}")

    def worst(reference, points):
        gaps = {}
        for name, sd in (
            ("diffuse_reflectance", "diffuse_reflectance_sd"),
            ("specular_reflectance_point", "specular_reflectance_point_sd"),
            ("roughness_point", "roughness_point_sd"),
        ):
            a, b, s = params[name], reference[name], reference[sd]
            if "wavelength" in a.dims:  # the bands fitted in both
                a, b, s = (x.isel(wavelength=slice(-7, None)).values for x in (a, b, s))
            else:
                a, b, s = (x.values[..., None] for x in (a, b, s))
            gap = (np.abs(a - b) / s)[points]
            gaps[name] = (float(np.sqrt(np.mean(gap**2))), float(gap.max()))
        return gaps

    points = kept & edge[None, :]
    print("edge points vs fitted without 380 nm, |Δ|/SE (rms, max):", fmt(worst(without, points)))
    print("edge points vs the clean 8-band fit,  |Δ|/SE (rms, max):", fmt(worst(clean, points)))
    inner = ~edge[None, :] & np.ones_like(kept)
    same = all(
        np.array_equal(params[n].values[inner], clean[n].values[inner], equal_nan=True)
        for n in ("diffuse_reflectance", "specular_reflectance_point", "roughness_point", "status")
    )
    print(f"inner points bit-identical to the clean fit: {same}")


def fmt(gaps):
    return "; ".join(f"{k} {rms:.3g}, {top:.3g}" for k, (rms, top) in gaps.items())


if __name__ == "__main__":
    main()
