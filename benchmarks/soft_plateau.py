"""A soft full-well plateau under ``saturation_count = "auto"`` (issue 18, item 2).

Simulates a cylinder whose photosites clip at full wells spread ±1.5 % (``Sensor.full_well_spread``),
calibrates it three ways and fits ``--method censored``:

- ``auto``: the automatic ceiling (each photosite's own plateau);
- ``true``: the simulator's own per-photosite full wells given as the ceiling;
- ``nominal``: the ceiling at 2^bit_depth − 1, what the automatic ceiling fell back to before.

then the automatic ceiling again on two copies of the acquisition an independent rig might write:

- ``shuffled``: its ``[[capture]]`` entries in random order beside ``light_positions``;
- ``csv header``: the white's reflectance CSV with a ``wavelength,reflectance`` header line;

and prints, for the clipped glossy points (glossy paper with a saturated sample), the median and
95th percentile and the largest of |Rs − Rs_true| / Rs_true and the share of samples flagged saturated.
Last, one filter centre mistyped in the manifest (601.2 nm written 606.2): what calibration says.

Run: ``python benchmarks/soft_plateau.py [--lines 24 --pixels 24 --spread 0.015 --seed 0]``.
It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path
from unittest import mock

import numpy as np
import xarray as xr

import dichroma
from dichroma.acquisition import calibration, findings
from dichroma.acquisition.calibration import calibrate
from dichroma.acquisition.captures import Ceiling
from dichroma.synthetic.captures import Sensor, simulate
from issue16_common import header


def _run(manifest, ceiling=None):
    if ceiling is None:
        return calibrate(manifest)
    found = Ceiling(ceiling, {"saturation_count": float(np.min(ceiling)), "saturation_source": "given"})
    with mock.patch.object(calibration, "_auto_ceiling", lambda *args: found):
        return calibrate(manifest)


def _copy(manifest, name, edit):
    """A copy of the acquisition folder beside it whose manifest is ``edit(folder, text)``."""
    folder = manifest.parent.with_name(name)
    shutil.copytree(manifest.parent, folder)
    path = folder / manifest.name
    path.write_text(edit(folder, path.read_text()))
    return path


def _shuffled(rng):
    def edit(folder, text):
        head, *entries = text.split("[[capture]]")
        order = rng.permutation(len(entries))
        return head + "".join("[[capture]]" + entries[i].rstrip() + "\n\n" for i in order)

    return edit


def _csv_header(folder, text):
    csv = folder / "references" / "ptfe.csv"
    lines = csv.read_text().splitlines()
    csv.write_text("\n".join(["wavelength,reflectance"] + [x for x in lines if not x.startswith("#")]) + "\n")
    return text


def _mistyped(folder, text):
    assert "centre = 601.2" in text
    return text.replace("centre = 601.2", "centre = 606.2")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--lines", type=int, default=24)
    parser.add_argument("--pixels", type=int, default=24)
    parser.add_argument("--spread", type=float, default=0.015)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    header("Independent acquisitions: soft plateau, shuffled captures, CSV header, mistyped filter", args)
    sensor = Sensor(full_well_spread=args.spread)
    with tempfile.TemporaryDirectory() as tmp:
        manifest = simulate(Path(tmp) / "acq", lines=args.lines, pixels=args.pixels, seed=args.seed, sensor=sensor)
        truth = xr.open_dataset(manifest.parent / "truth.nc", engine="h5netcdf").load()
        true_wells = np.rint(sensor.full_wells(args.pixels, args.seed))
        runs = {
            "auto": _run(manifest),
            "true": _run(manifest, true_wells),
            "nominal": _run(manifest, np.full(true_wells.shape, 2.0**sensor.bit_depth - 1)),
            "shuffled": _run(_copy(manifest, "shuffled", _shuffled(np.random.default_rng(args.seed)))),
            "csv header": _run(_copy(manifest, "csv-header", _csv_header)),
        }
        clipped = runs["true"]["saturated"].any(dim=("wavelength", "incidence")).values
        glossy = (truth["material"].values == 1) & clipped
        rs_true = truth["specular_reflectance_point"].values
        print(f"# soft plateau ±{args.spread:.1%}, {args.lines} lines × {args.pixels} pixels, seed {args.seed}")
        print(f"clipped glossy points: {int(glossy.sum())}")
        print(f"auto ceiling: {runs['auto'].attrs['saturation_source']}")
        for note in findings.calibration_notes(runs["auto"].attrs):
            print(f"  note: {note}")
        print(f"{'ceiling':>8} {'saturated':>10} {'median |ΔRs|/Rs':>17} {'p95':>8} {'max':>8} {'median ΔRs/Rs':>14}")
        for name, ds in runs.items():
            params = dichroma.estimate(ds, method="censored")
            rs = params["specular_reflectance_point"].values
            error = (rs - rs_true)[glossy] / rs_true[glossy]
            print(
                f"{name:>8} {float(ds['saturated'].mean()):>10.2%} {np.median(np.abs(error)):>17.2%} "
                f"{np.percentile(np.abs(error), 95):>8.2%} {np.abs(error).max():>8.2%} {np.median(error):>+14.2%}"
            )
        try:
            ds = calibrate(_copy(manifest, "mistyped", _mistyped))
            notes = findings.calibration_notes(ds.attrs)
            print(f"mistyped filter centre: calibrated, {len(notes)} notes: {' | '.join(notes) or 'none'}")
        except dichroma.InputError as err:
            print(f"mistyped filter centre: refused: {err}")


if __name__ == "__main__":
    main()
