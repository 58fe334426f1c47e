"""Issue 16's tilt bars: fits that are not told the normal's tilt τ.

(a) **Table 6.1 curves without normal_tilt.** Specular-only curves of SPEC §7 (``Rs = 255``,
``σ = 10°``, F = G = 1, 241 light positions, no saturation) at the tilts ``--table-tilts``
(0°, the table's own, and 10°), with Gaussian noise of SD 7.36 (the SD of ±5 % uniform noise
on the peak of 255; the Cramér–Rao bound needs Gaussian noise), ``--draws`` curves each,
fitted ``censored`` with ``diffuse=False`` and ``noise_sd`` the SD: with ``normal_tilt=None``
(the bar) and, as the control, with the true τ given. Printed: the RMSE of ``Rs`` and σ in %
beside two Cramér–Rao bounds: *τ known* (``dichroma.fitting.cramer_rao.cramer_rao``, the
bound of a fit given τ) and *τ free* (the Fisher information of (Rs, σ, τ) from the same model,
computed here with central differences; the bound of any unbiased fit that estimates τ). The
bar: RMSE within 1.1 × the τ-free bound (the fair one for a fit not told τ). For curves whose
lobe lies inside the scan the two bounds coincide, since ∂μ/∂τ is odd about the mirror
direction and ∂μ/∂Rs, ∂μ/∂σ even, so τ costs nothing: the bar is within 1.1 × either.

(b) **Raw acquisitions with tilts the manifest does not state.** Captures made by
``dichroma.synthetic.captures.simulate`` (the generator of ``dichroma simulate``: ColorChecker
spectra, a halogen lamp, a CCD weak in the blue, shot and read noise, full-well clipping, 12-bit
counts) of a scene of ``--lines`` × ``--pixels`` points: the tilt alternates +15°/−15° along
the slit (pixel), and each line is one kind of point, in turn purely Lambertian (Rs = 0), matte
paper (Rs = 0.06, σ = 11°) and glossy paper (Rs = 10, σ = 4°), the colours cycling through the
24 ColorChecker patches. ``simulate`` has no tilt (its points face the camera) and its own
scene, so both are patched in for the call (``captures.scene``, and ``captures.dichromatic``
given ``normal_tilt``; the lamp's gate on |θL| < 90° is left to the model, which unlights each
point by its own θi); its manifest states no tilt. Conditions: ``baseline`` (illuminant A,
the white board filling 70 % of the range), ``low-light`` (the white board filling
``--low-light-fill`` = 7 %, ten times less light) and ``triphosphor`` (CIE FL11 instead of A).
Each is calibrated (``dichroma.acquisition.calibration.calibrate``), cut to ``--wavelengths``
(450–700 nm every 25 nm: the sensor is too weak below; the fits are per band, so fewer bands
only mean fewer curves, and the microfacet fits of badly tilted curves take ~10 ms each), and
estimated (``dichroma.estimate``) with ``normal_tilt`` dropped from the measurement (what a
manifest without tilts will give), and, as the control, with the true tilts. Printed per kind
of point: the ``Rd`` error (``mean |est − true| / mean true``, as the demo's score), its signed
bias (``mean(est − true) / mean true``), the share OK and the median |τ error| of the fit's
``fitted_normal_tilt``. A second control, a plain Lambertian least-squares fit of the same
data, ``E = a cos θL + b sin θL`` (``Rd = √(a² + b²)``, ``τ = atan2(b, a)``) over the
unsaturated samples lit at least 5° short of grazing, iterated on τ; and the same with the
true τ. Bars (for censored with ``normal_tilt`` dropped): ``Rd`` error ≤ 2 % on matte and on
glossy points (every condition); on Lambertian points |bias| ≤ 0.2 % at baseline, ≤ 1 % in
low light.

Run: ``PYTHONPATH=src python benchmarks/tilt.py [--models torrance-sparrow,microfacet]
[--draws 4000] [--lines 12 --pixels 8] [--conditions baseline,low-light,triphosphor]
[--quick]``. It prints; it asserts nothing.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import tempfile
import time
from pathlib import Path
from unittest import mock

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

import dichroma  # noqa: E402
from dichroma.acquisition.calibration import calibrate  # noqa: E402
from dichroma.appearance.scoring import rd_error  # noqa: E402
from dichroma.fitting.cramer_rao import cramer_rao  # noqa: E402
from dichroma.models.reflection import dichromatic  # noqa: E402
from dichroma.synthetic import captures  # noqa: E402
from dichroma.synthetic import measurements as synth  # noqa: E402
from issue16_common import (  # noqa: E402
    OK,
    bar,
    fit_combos,
    header,
    label,
    parse_floats,
    parse_list,
    pct,
    print_table,
    status_shares,
)

INC = synth.DISSERTATION_INCIDENCE
RS, SIGMA = 255.0, 10.0
SD = 0.05 * 255.0 / np.sqrt(3.0)  # 7.36
#: Kinds of point of the raw scene: (name, Rs, σ).
KINDS = (("Lambertian", 0.0, 10.0), ("matte", 0.06, 11.0), ("glossy", 10.0, 4.0))
LAMBERT_CODE = 4  # a material code of its own in the truth file of the patched scene
CONDITIONS = ("baseline", "low-light", "triphosphor")


# --------------------------------------------------------------------------- (a) Table 6.1


def fisher_bound(rs, sigma, tau, sd, free_tilt):
    """Cramér–Rao SDs of (Rs, σ) of a specular-only curve under Gaussian noise, τ known or free."""
    theta = np.array([rs, sigma, tau])
    steps = np.array([1e-6 * rs, 1e-6 * sigma, 1e-5])
    mean = lambda t: dichromatic(INC, 0.0, t[0], t[1], normal_tilt=t[2])  # noqa: E731
    jac = np.stack([(mean(theta + e) - mean(theta - e)) / (2 * e.sum()) for e in np.diag(steps)], axis=1)
    if not free_tilt:
        jac = jac[:, :2]
    cov = np.linalg.inv(jac.T @ jac / sd**2)
    return np.sqrt(np.diag(cov))[:2]


def rmse_pct(estimate, truth):
    est = np.asarray(estimate, dtype=float).ravel()
    ok = np.isfinite(est)
    return float(100 * np.sqrt(np.mean(((est[ok] - truth) / truth) ** 2))) if ok.any() else np.nan, int((~ok).sum())


def section_table61(tilts, draws, methods, seed):
    rows, bars = [], []
    for k, tau in enumerate(tilts):
        c = synth.curves(
            INC, rd=0.0, rs=RS, sigma=SIGMA, normal_tilt=tau, size=(draws,), noise=SD, noise_model="gaussian",
            seed=[seed, k],
        )  # fmt: skip
        known = cramer_rao(INC, rd=[0.0], rs=RS, sigma=SIGMA, noise_sd=SD, normal_tilt=tau, diffuse=False)
        known = np.array([known["specular_reflectance"][()] / RS, known["roughness"][()] / SIGMA]) * 100
        mine_known = fisher_bound(RS, SIGMA, tau, SD, free_tilt=False) / np.array([RS, SIGMA]) * 100
        free = fisher_bound(RS, SIGMA, tau, SD, free_tilt=True) / np.array([RS, SIGMA]) * 100
        for method in methods:
            for given in (False, True):
                r = dichroma.fit(
                    c.reflection, INC, noise_sd=SD, normal_tilt=tau if given else None, method=method, diffuse=False
                )
                rs_rmse, rs_failed = rmse_pct(r.specular_reflectance, RS)
                sg_rmse, _ = rmse_pct(r.roughness, SIGMA)
                tau_err = np.nanmedian(np.abs(np.asarray(r.normal_tilt) - tau))
                rows.append(
                    [f"{tau:g}", method, "given" if given else "None", f"{np.mean(r.status == OK):.1%}"]
                    + [rs_rmse, known[0], free[0], rs_rmse / free[0], sg_rmse, known[1], free[1], sg_rmse / free[1]]
                    + [tau_err, rs_failed]
                )
                if not given:
                    bars.append((tau, method, rs_rmse / free[0], sg_rmse / free[1]))
        if not np.allclose(mine_known, known, rtol=1e-3):
            print(f"note: τ = {tau:g}: the τ-known bound here {mine_known} differs from cramer_rao's {known}")
    print_table(
        f"(a) Table 6.1 curves (Rs = {RS:g}, σ = {SIGMA:g}°, no saturation), Gaussian SD {SD:.2f}, {draws} curves "
        "per row, specular-only fits",
        ["τ °", "method", "normal_tilt", "OK", "Rs RMSE %", "CRB τ known", "CRB τ free", "Rs / CRB free"]
        + ["σ RMSE %", "CRB τ known", "CRB τ free", "σ / CRB free", "med |τ err| °", "failed"],
        rows,
        notes=[
            "RMSE of the relative error in %, over the fits with a finite estimate; CRB: Cramér–Rao SD in % "
            "(τ known: dichroma's cramer_rao; τ free: (Rs, σ, τ) all estimated). |τ err|: the τ the fit used "
            "(given, or estimated from the peak today; fitted once SPEC §11's tilt lands) against the truth."
        ],
    )
    return bars


# --------------------------------------------------------------------------- (b) raw acquisitions


def raw_scene(lines, pixels):
    """Kind (index into KINDS), colour name and tilt of every point (lines × pixels)."""
    names = list(captures._spectra(np.array([550.0]))[0])
    line, pixel = np.meshgrid(np.arange(lines), np.arange(pixels), indexing="ij")
    kind = line % len(KINDS)
    colour = np.array(names)[(line // len(KINDS) * pixels + pixel * 5 + line) % len(names)]
    tilt = np.where(pixel % 2 == 0, 15.0, -15.0)
    return kind, colour, tilt


@contextlib.contextmanager
def patched_simulate(kind, colour, tilt, illuminant):
    """``captures.simulate`` drawing this scene, tilted, under ``illuminant`` (None: A)."""
    rs = np.array([KINDS[k][1] for k in kind.ravel()]).reshape(kind.shape)
    sigma = np.array([KINDS[k][2] for k in kind.ravel()]).reshape(kind.shape)
    material = np.choose(kind, [LAMBERT_CODE, 0, 1])

    def scene(obj, lines, pixels):
        return colour, material, rs, sigma

    def tilted(light, rd, rs_, sigma_, **kw):
        return dichromatic(light, rd, rs_, sigma_, normal_tilt=tilt[..., None], **kw)

    spectra = captures._spectra

    def lamp(wavelengths):
        chart, light = spectra(wavelengths)
        if illuminant is not None:
            import colour as colour_science

            sd = colour_science.SDS_ILLUMINANTS[illuminant]
            light = np.interp(wavelengths, sd.wavelengths, sd.values)
        return chart, light

    with contextlib.ExitStack() as stack:
        stack.enter_context(mock.patch.object(captures, "scene", scene))
        stack.enter_context(mock.patch.object(captures, "dichromatic", tilted))
        stack.enter_context(mock.patch.object(captures, "is_lit", lambda theta: True))
        stack.enter_context(mock.patch.object(captures, "_spectra", lamp))
        stack.enter_context(mock.patch.dict(captures.MATERIALS, {LAMBERT_CODE: "Lambertian"}))
        yield


def acquire(condition, kind, colour, tilt, args, workdir):
    """Simulate and calibrate one condition; the measurement (cut to the wavelengths) and true Rd."""
    import xarray as xr

    fill = args.low_light_fill if condition == "low-light" else captures.Sensor().white_fill
    illuminant = "FL11" if condition == "triphosphor" else None
    out = Path(workdir) / condition
    with patched_simulate(kind, colour, tilt, illuminant):
        manifest = captures.simulate(
            out, lines=kind.shape[0], pixels=kind.shape[1], seed=args.seed, sensor=captures.Sensor(white_fill=fill)
        )
    ds = calibrate(manifest)
    truth = xr.open_dataset(out / "truth.nc", engine="h5netcdf").load()
    lo, hi, step = parse_floats(args.wavelengths.replace(":", ","))
    wl = np.arange(lo, hi + 1e-9, step)
    ds = ds.sel(wavelength=wl)
    rd = truth["diffuse_reflectance"].sel(wavelength=wl).values
    return ds, rd, wl


def lambert_ls(ds, tilt=None, margin=5.0, rounds=4):
    """Plain Lambertian least squares per curve; with ``tilt`` None, τ is fitted too (module docstring)."""
    values = ds["reflection"].values.astype(float)  # (L, P, W, J)
    usable = ~ds["saturated"].values & np.isfinite(values)
    theta = np.radians(ds["incidence"].values)
    if tilt is not None:
        t = np.broadcast_to(np.radians(tilt)[..., None, None], values.shape[:-1] + (1,))
        c = np.cos(theta - t)
        use = usable & (np.abs(theta - t) < np.radians(90.0 - margin))
        return np.sum(np.where(use, values * c, 0), -1) / np.sum(np.where(use, c * c, 0), -1)
    t = np.zeros(values.shape[:-1] + (1,))
    for _ in range(rounds):
        use = usable & (np.abs(theta - t) < np.radians(90.0 - margin))
        basis = np.stack([np.cos(theta), np.sin(theta)], -1) * use[..., None]  # (..., J, 2)
        gram = np.einsum("...ja,...jb->...ab", basis, basis)
        rhs = np.einsum("...ja,...j->...a", basis, np.where(use, values, 0.0))
        a, b = np.moveaxis(np.linalg.solve(gram, rhs[..., None])[..., 0], -1, 0)
        t = np.arctan2(b, a)[..., None]
    return np.hypot(a, b)


def scores(rd, truth, wl, kind, status=None, fitted_tilt=None, tilt=None):
    """Per kind of point: Rd error, Rd bias, share OK and median |τ error|."""
    out = {}
    for k, (name, _, _) in enumerate(KINDS):
        mask = kind == k
        est, true = rd[mask], truth[mask]
        bias = float(np.nanmean(est - true) / np.mean(true))
        ok = float(np.mean(status[mask] == OK)) if status is not None else np.nan
        tau = np.nan
        if fitted_tilt is not None:
            tau = float(np.nanmedian(np.abs(fitted_tilt[mask] - tilt[mask][:, None])))
        others = status_shares(status[mask]) if status is not None else ""
        out[name] = (rd_error(rd, truth, wl, mask), bias, ok, others, tau)
    return out


def section_raw(args, combos):
    kind, colour, tilt = raw_scene(args.lines, args.pixels)
    conditions = []
    for condition in parse_list(args.conditions):
        if condition in CONDITIONS:
            conditions.append(condition)
        else:
            print(f"skipped condition {condition!r}: not one of {', '.join(CONDITIONS)}")
    rows, bars = [], []
    with tempfile.TemporaryDirectory(prefix="dichroma-tilt-") as workdir:
        for condition in conditions:
            ds, truth, wl = acquire(condition, kind, colour, tilt, args, workdir)
            dropped = ds.drop_vars("normal_tilt", errors="ignore")
            given = ds.assign_coords(normal_tilt=("pixel", tilt[0], {"units": "degree"}))
            fits = []
            for method, model, joint in combos:
                for variant, data in (("dropped", dropped), ("true", given)):
                    p = dichroma.estimate(data, method=method, model=model, joint=joint).compute()
                    rd, status = p["diffuse_reflectance"].values, p["status"].values
                    s = scores(rd, truth, wl, kind, status, p["fitted_normal_tilt"].values, tilt)
                    fits.append((label(method, model, joint), variant, s))
                    if method == "censored" and variant == "dropped":
                        bars.append((condition, label(method, model, joint), s))
            fits.append(("Lambertian LS (control)", "fitted", scores(lambert_ls(ds), truth, wl, kind)))
            fits.append(("Lambertian LS (control)", "true", scores(lambert_ls(ds, tilt), truth, wl, kind)))
            sat = float(ds["saturated"].mean())
            for name, variant, s in fits:
                for kind_name, (err, bias, ok, others, tau) in s.items():
                    if name.startswith("Lambertian") and kind_name != "Lambertian":
                        continue
                    rows.append(
                        [condition, f"{sat:.1%}", name, variant, kind_name, pct(err, 2), pct(bias, 2)]
                        + [pct(ok, 0), others, tau]
                    )
    print_table(
        f"(b) Raw acquisitions ({args.lines} lines × {args.pixels} pixels, tilts ±15° the manifest does not state), "
        f"{len(wl)} bands {wl[0]:g}–{wl[-1]:g} nm",
        ["condition", "saturated", "fit", "normal_tilt", "points", "Rd error", "Rd bias", "OK", "other statuses"]
        + ["med |τ err| °"],
        rows,
        notes=[
            "normal_tilt: dropped from the measurement (the fit is not told τ), or the true ±15° given. Rd error: "
            "mean |est − true| / mean true over the points of a kind and the bands; Rd bias: mean(est − true) / mean "
            "true. Lambertian LS: the control fit of the module docstring, on Lambertian points only (τ fitted, or "
            "the true τ)."
        ],
    )
    return bars


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", default="torrance-sparrow,microfacet", help="Models for (b) (default %(default)s).")
    parser.add_argument("--methods", default="li2007,censored", help="Methods for (b) (default %(default)s).")
    parser.add_argument("--joint", action="store_true", help="(b): also the joint fits.")
    parser.add_argument("--table-tilts", default="0,10", help="(a): tilts of the Table 6.1 curves, degrees.")
    parser.add_argument("--draws", type=int, default=4000, help="(a): curves per tilt (default %(default)s).")
    parser.add_argument("--lines", type=int, default=12, help="(b): turntable lines; each a kind of point in turn.")
    parser.add_argument("--pixels", type=int, default=8, help="(b): points along the slit, tilts +15/−15 in turn.")
    parser.add_argument("--conditions", default="baseline,low-light,triphosphor", help="(b): acquisitions.")
    parser.add_argument("--low-light-fill", type=float, default=0.07, help="(b): white-board fill in low light.")
    parser.add_argument("--wavelengths", default="450:700:25", help="(b): bands fitted, START:STOP:STEP nm.")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--skip-table", action="store_true", help="Run (b) only.")
    parser.add_argument("--skip-raw", action="store_true", help="Run (a) only.")
    parser.add_argument("--quick", action="store_true", help="Small sizes: checks the script in about 30 s.")
    args = parser.parse_args()
    if args.quick:
        args.draws, args.lines, args.pixels, args.wavelengths = 300, 3, 4, "450:700:50"
    header("dichroma without the normal's tilt (issue 16)", args)
    start_time = time.perf_counter()
    table_bars = (
        [] if args.skip_table else section_table61(parse_floats(args.table_tilts), args.draws, ["censored"], args.seed)
    )
    combos = fit_combos(parse_list(args.methods), parse_list(args.models), (False, True) if args.joint else (False,))
    raw_bars = [] if args.skip_raw else section_raw(args, combos)

    print("## Bars (issue 16)")
    for tau, method, rs_ratio, sg_ratio in table_bars:
        for name, ratio in (("Rs", rs_ratio), ("σ", sg_ratio)):
            bar(
                f"(a) τ = {tau:g}, {method} without normal_tilt: {name} RMSE over the τ-free CRB",
                f"{ratio:.3f}",
                ratio <= 1.1,
                "≤ 1.1",
            )
    for condition, name, s in raw_bars:
        for kind_name in ("matte", "glossy"):
            err = s[kind_name][0]
            bar(
                f"(b) {condition}, {name}, normal_tilt dropped: {kind_name} Rd error", pct(err, 2), err <= 0.02, "≤ 2 %"
            )
        limit = {"baseline": 0.002, "low-light": 0.01}.get(condition)
        if limit is not None:
            bias = s["Lambertian"][1]
            bar(
                f"(b) {condition}, {name}, normal_tilt dropped: Lambertian Rd bias",
                pct(bias, 2),
                abs(bias) <= limit,
                f"|bias| ≤ {pct(limit)}",
            )
    print(f"\ntotal {time.perf_counter() - start_time:.0f} s")


if __name__ == "__main__":
    main()
