"""One self-contained HTML page about a scan: pictures, figures, per-region
parameters and, given the truth, errors and ΔE2000 (issue 4).

Images are embedded as PNG data URIs; every string taken from a file (sensor
name, paths, patch labels, attributes) is HTML-escaped.
"""

from __future__ import annotations

import html
import warnings
from pathlib import Path

import numpy as np
import xarray as xr

from .._version import __version__
from ..errors import DichromaWarning, InputError
from ..fitting.api import separate
from ..status import FitStatus
from ..summary import status_counts
from ..validation import MAP_ORDER, check_map_dims, check_same_points, fingerprint
from . import plots, render
from .colorimetry import delta_e2000, spectra_to_lab, spectra_to_srgb
from .page import figure_html, png_base64, table_html
from .scoring import SCORE_RANGE, median_relative_error, patch_names, rd_error

ILLUMINANTS = ("D65", "A", "F11", "LED-B3")
CSS = """
body { font: 14px/1.45 system-ui, sans-serif; margin: 2em auto; max-width: 1100px; color: #222; }
h1 { font-size: 1.6em; } h2 { font-size: 1.2em; margin-top: 2em; border-bottom: 1px solid #ccc; }
table { border-collapse: collapse; margin: 0.5em 0; } td, th { padding: 2px 8px; border-bottom: 1px solid #eee; }
th { text-align: left; background: #f4f4f4; } td.num { text-align: right; font-variant-numeric: tabular-nums; }
figure { display: inline-block; margin: 0.5em 1em 0.5em 0; vertical-align: top; }
figcaption { font-size: 0.85em; color: #555; max-width: 36em; }
img { image-rendering: pixelated; border: 1px solid #ddd; max-width: 100%; } img.figure { image-rendering: auto; }
.swatch { display: inline-block; width: 1.4em; height: 1em; border: 1px solid #999; vertical-align: middle; }
"""


def _fmt(value, spec):
    try:
        return format(float(value), spec)
    except (TypeError, ValueError):
        return str(value)


#: The parameter maps, with their captions.
MAP_CAPTIONS = {
    "specular_reflectance_point": "specular reflectance Rs per point (over its wavelengths), log scale",
    "roughness_point": "roughness σ per point (over its wavelengths), degrees",
    "refractive_index_point": "refractive index n per point",
    "status": "share of each point's wavelengths fitted with status OK",
    "poor_fit": "share of each point's tested wavelengths whose fit the data reject (POOR_FIT: chi2 beyond its "
    "0.999 quantile with the noise given); grey where no wavelength was tested",
    "model": "the reflection model fitted (model auto: the BIC's choice), the commonest over each point's wavelengths",
}


def _varies(field):
    """More than one value: a map worth showing."""
    values = np.asarray(field.values)
    return values.size > 0 and bool((values != values.flat[0]).any())


def _regions(params, truth):
    """Named boolean masks over (line, pixel): the truth's patches, or a grid of blocks."""
    shape = params["specular_reflectance_point"].transpose("line", "pixel").shape
    if truth is not None and "colour" in truth and "material" in truth:
        colour = truth["colour"].transpose("line", "pixel").values
        material = truth["material"].transpose("line", "pixel").values
        names, kinds = patch_names(truth)
        return {
            f"{names.get(int(c), c)} / {kinds.get(int(m), m)}": (colour == c) & (material == m)
            for c in np.unique(colour)
            for m in np.unique(material[colour == c])
        }
    lines, pixels = shape
    regions = {}
    for a in range(4):
        for b in range(4):
            mask = np.zeros(shape, bool)
            mask[a * lines // 4 : (a + 1) * lines // 4, b * pixels // 4 : (b + 1) * pixels // 4] = True
            if mask.any():
                rows = f"lines {a * lines // 4}–{(a + 1) * lines // 4 - 1}"
                regions[f"{rows}, pixels {b * pixels // 4}–{(b + 1) * pixels // 4 - 1}"] = mask
    return regions


def region_rows(params, truth=None):
    """Per-region medians of the parameters (and errors against the truth)."""
    wl = params["wavelength"].values
    rd = params["diffuse_reflectance"].transpose("line", "pixel", "wavelength").values
    rs = params["specular_reflectance_point"].transpose("line", "pixel").values
    sigma = params["roughness_point"].transpose("line", "pixel").values
    colour = spectra_to_srgb(np.nan_to_num(rd), wl)
    rows, de = [], None
    if truth is not None:
        true_rd = (
            truth["diffuse_reflectance"]
            .sel(wavelength=params["wavelength"])
            .transpose("line", "pixel", "wavelength")
            .values
        )
        de = delta_e2000(spectra_to_lab(np.nan_to_num(rd), wl), spectra_to_lab(true_rd, wl))
    # Rs is the factor of F(n, θi) with a Fresnel term, F(n, 0°) with the microfacet model: not the
    # truth's F = 1 Rs unless the truth has the same n
    comparable = params.attrs.get("model", "torrance-sparrow") != "microfacet" and (
        params.attrs.get("fresnel", "none") == "none" or "refractive_index" in (truth if truth is not None else {})
    )
    for name, mask in _regions(params, truth).items():
        row = [
            name,
            int(mask.sum()),
            ("swatch", np.median(colour[mask], axis=0)),
            float(np.nanmedian(rs[mask])),
            float(np.nanmedian(sigma[mask])),
        ]
        if truth is not None:
            t_rs = truth["specular_reflectance_point"].transpose("line", "pixel").values
            t_sigma = truth["roughness_point"].transpose("line", "pixel").values
            row += [
                100 * rd_error(rd, true_rd, wl, mask),
                float(np.mean(de[mask])),
                100 * median_relative_error(rs, t_rs, mask) if comparable else float("nan"),
                100 * median_relative_error(sigma, t_sigma, mask),
            ]
        rows.append(row)
    header = ["region", "points", "colour (D65)", "Rs (median)", "σ ° (median)"]
    if truth is not None:
        header += [
            f"Rd err % ({SCORE_RANGE[0]:g}–{SCORE_RANGE[1]:g} nm)",
            "ΔE2000 (D65)",
            "Rs err % (median)",
            "σ err % (median)",
        ]
    return header, rows, (None if de is None else float(np.mean(de)))


def noise_caveat(measurement, params, limit=1.5):
    """A sentence when the fits' residuals exceed the measurement's ``noise_sd`` by more than
    ``limit`` times (median over the curves fitted): standard errors computed from
    ``noise_sd`` then understate the errors. ``None`` otherwise."""
    if "noise_sd" in measurement.variables:
        noise = float(np.nanmedian(np.asarray(measurement["noise_sd"].values, dtype=float)))
    else:
        noise = float(measurement.attrs.get("noise_sd", 0.0))
    rmse = params["rmse"].where(params["status"] == FitStatus.OK).values
    if not noise > 0 or not np.isfinite(rmse).any():
        return None
    ratio = float(np.nanmedian(rmse)) / noise
    if ratio <= limit:
        return None
    return (
        f"the fits' residuals (median RMSE {np.nanmedian(rmse):.3g}) are {ratio:.2g} times the measurement's "
        f"noise_sd ({noise:.3g}). The data are noisier than noise_sd says (from dichroma calibrate it is the dark "
        "frames' read noise, without the photon shot noise of bright samples), so standard errors that take "
        f"noise_sd as the noise (the censored fit's) understate the errors, by up to about {ratio:.2g} times."
    )


def uncertainty_rows(params):
    """Median estimate, standard error and their ratio per parameter, and the n interval."""
    rows = []
    for name, label in (
        ("diffuse_reflectance", "Rd (all wavelengths)"),
        ("specular_reflectance_point", "Rs"),
        ("roughness_point", "σ (°)"),
        ("beckmann_m_point", "Beckmann m"),
        ("refractive_index_point", "n"),
    ):
        if name in params and f"{name}_sd" in params:
            value, sd = params[name].values, params[f"{name}_sd"].values
            ok = np.isfinite(value) & np.isfinite(sd)
            if ok.any():
                rows.append(
                    [
                        label,
                        float(np.median(value[ok])),
                        float(np.median(sd[ok])),
                        f"{100 * float(np.median(sd[ok] / np.abs(value[ok]))):.2g} %",
                    ]
                )
    if "refractive_index_interval" in params:
        width = (
            params["refractive_index_interval"].sel(bound="high") - params["refractive_index_interval"].sel(bound="low")
        ).values
        if np.isfinite(width).any():
            rows.append(["width of the 95 % interval of n", float(np.nanmedian(width)), float("nan"), ""])
    return rows


#: The largest viewer page (bytes) the report embeds; a larger scan's report says how to write one.
VIEWER_EMBED_LIMIT = 8_000_000


def viewer_section(params) -> str:
    """The interactive viewer (:mod:`dichroma.appearance.viewer`) in an inline frame, where its page is small enough."""
    from .viewer import page

    try:
        text = page(params, title="the estimated parameters")
    except InputError as error:
        return f"<p>No interactive viewer: {html.escape(str(error))}</p>"
    heading = "<h2>Interactive viewer</h2>"
    if len(text) > VIEWER_EMBED_LIMIT:
        return (
            f"{heading}<p>The viewer page of this scan would be {len(text) / 1e6:.0f} MB, more than the report "
            "embeds; write it beside the report with <code>dichroma view PARAMETERS -o viewer.html</code>.</p>"
        )
    # The frame gets its page when asked for: opening the report starts no WebGL (and no browser
    # notice about a software fallback on a machine without a GPU).
    return (
        f"{heading}<p>Drag to turn the object, shift+drag to move the light, alt+drag to orbit; click a point "
        "for its parameters. The same page as <code>dichroma view</code> writes (it needs WebGL2).</p>"
        "<p><button type='button' onclick=\"const f = document.getElementById('viewer-frame'); "
        'f.srcdoc = f.dataset.page; f.hidden = false; this.remove();">Open the interactive viewer</button></p>'
        f'<iframe id="viewer-frame" title="interactive viewer" hidden data-page="{html.escape(text, quote=True)}" '
        'style="width:100%;height:860px;border:1px solid #ccc" sandbox="allow-scripts"></iframe>'
    )


def build(
    measurement: xr.Dataset, params: xr.Dataset, truth: xr.Dataset | None = None, *, sources=None, materials=None
) -> str:
    """The report as an HTML string; ``materials``: a file ``dichroma materials`` wrote, for its section."""
    sources = sources or {}
    check_same_points(measurement, params, "the data they describe", "the parameters")
    if truth is not None:
        check_same_points(params, truth, "the parameters", "the truth")
    parts = [
        f"<!DOCTYPE html><html lang='en'><head><meta charset='utf-8'><title>dichroma report</title>"
        f"<style>{CSS}</style></head><body><h1>dichroma report</h1>"
    ]
    info = [
        ("measurement", sources.get("measurement", measurement.attrs.get("title", ""))),
        ("parameters", sources.get("parameters", params.attrs.get("title", ""))),
        ("sensor", measurement.attrs.get("sensor", "")),
        ("capture description", measurement.attrs.get("capture_description", "")),
        (
            "method",
            f"{params.attrs.get('method', '')}, model {params.attrs.get('model', 'torrance-sparrow')}, "
            f"{'joint over wavelengths' if int(params.attrs.get('joint', 0)) else 'per wavelength'}, "
            f"threshold {params.attrs.get('threshold', '')}, Fresnel "
            + (
                "F(n, θd) with n estimated"
                if params.attrs.get("model") == "microfacet"
                else str(params.attrs.get("fresnel", ""))
            ),
        ),
        ("wavelength fit correlation", _fmt(measurement.attrs.get("wavelength_fit_correlation", ""), ".7f")),
        (
            "saturation ceiling",
            f"{_fmt(measurement.attrs.get('saturation_count', '—'), 'g')} counts, "
            f"{measurement.attrs.get('saturation_source', '')}",
        ),
        ("saturated samples", f"{float(measurement['saturated'].mean()):.2%}" if "saturated" in measurement else "—"),
        ("software", f"dichroma {__version__}"),
    ]
    if truth is not None:
        info.append(("truth", sources.get("truth", truth.attrs.get("title", ""))))
    parts.append(table_html(None, [[k, str(v)] for k, v in info if str(v) != ""]))

    parts.append("<h2>Fit status</h2>")
    parts.append(
        table_html(
            ["status", "curves", "meaning"],
            [[status.name, n, status.meaning] for status, n in status_counts(params).items()],
        )
    )

    parts.append("<h2>The object under four lights</h2>")
    for ill in ILLUMINANTS:
        parts.append(
            figure_html(
                png_base64(render.cylinder(params, light_deg=30.0, illuminant=ill, width=240)),
                f"cylinder under {ill}, light at 30°, seen from 0° (Reinhard tone mapping)",
            )
        )
    parts.append(viewer_section(params))
    if materials is not None:
        from .material_report import section

        check_same_points(params, materials, "the parameters", "the materials")
        parts.append(section(materials))
    parts.append("<h2>Opened-up cylinder</h2>")
    up = max(1, 240 // max(params.sizes.get("line", 1), 1))
    parts.append(
        figure_html(
            png_base64(render.opened_up(params), upscale=up),
            "diffuse colour under D65 (rows: slit, columns: turntable)",
        )
    )
    parts.append(
        figure_html(
            png_base64(render.opened_up(params, light_deg=0.0, tone="reinhard"), upscale=up),
            "diffuse and specular with the light beside the camera (θL = 0°: every point at its mirror "
            "direction), D65, Reinhard tone mapping",
        )
    )
    parts.append("<h2>Parameter maps</h2>")
    for name, caption in MAP_CAPTIONS.items():
        tested = bool(plots.poor_fit_tested(params).any())  # li2007 computes no chi2
        shown = {"poor_fit": tested, "model": "model" in params and _varies(params["model"])}
        if shown.get(name, name in params):
            parts.append(figure_html(png_base64(figure=plots.parameter_map(params, name)), caption, "figure"))
    parts.append("<h2>Uncertainty</h2>")
    parts.append(
        "<p>Standard errors from each fit's information matrix (for li2007, the covariance of its "
        "log-linear regressions); medians over the points where the fit succeeded.</p>"
    )
    parts.append(
        table_html(["parameter", "median estimate", "median standard error", "relative"], uncertainty_rows(params))
    )
    caveat = noise_caveat(measurement, params)
    if caveat:
        parts.append(f"<p><strong>Caveat.</strong> {html.escape(caveat)}</p>")
    if "specular_reflectance_point_sd" in params:
        parts.append(
            figure_html(
                png_base64(figure=plots.parameter_map(params, "specular_reflectance_point_sd")),
                "relative standard error of Rs per point",
                "figure",
            )
        )

    parts.append("<h2>Curves</h2>")
    rs = params["specular_reflectance_point"].transpose("line", "pixel").values
    glossy = np.unravel_index(np.nanargmax(np.where(np.isfinite(rs), rs, -np.inf)), rs.shape)
    matte = np.unravel_index(np.nanargmin(np.where(np.isfinite(rs), rs, np.inf)), rs.shape)
    points = [tuple(int(i) for i in glossy), tuple(int(i) for i in matte)]
    parts.append(
        figure_html(
            png_base64(figure=plots.curves_figure(measurement, params, points)),
            "measured vs reproduced curves at the glossiest and the mattest point",
            "figure",
        )
    )
    curve = measurement.isel(line=points[0][0], pixel=points[0][1]).sel(wavelength=600.0, method="nearest").load()
    sat = curve["saturated"].values if "saturated" in curve else None
    tilt = float(curve["normal_tilt"]) if "normal_tilt" in curve.coords else None  # None: estimated, as estimate did
    attrs = params.attrs
    wavelength = float(curve["wavelength"])
    where = f"the glossiest point (line {points[0][0]}, pixel {points[0][1]}) at {wavelength:g} nm"
    if np.isfinite(curve["reflection"].values).all():
        sep = separate(
            curve["reflection"].values,
            curve["incidence"].values,
            saturated=sat,
            normal_tilt=tilt,
            threshold=attrs.get("threshold", "mean"),
            specular_threshold=float(attrs.get("specular_threshold", 0.0)),
            tol=float(attrs.get("tol", 1e-6)),
            max_iter=int(attrs.get("max_iter", 100)),
        )
        parts.append(
            figure_html(
                png_base64(
                    figure=plots.separation_figure(
                        curve["reflection"].values,
                        curve["incidence"].values,
                        sep,
                        title=f"separation at {wavelength:g} nm",
                        saturated=sat,
                    )
                ),
                f"the curve of {where}, separated into its diffuse and specular components (SPEC §4)",
                "figure",
            )
        )
    else:
        parts.append(f"<p>The curve of {html.escape(where)} holds NaN or infinite values: no separation to show.</p>")

    header, rows, mean_de = region_rows(params, truth)
    parts.append("<h2>Regions</h2>")
    if mean_de is not None:
        parts.append(f"<p>Mean ΔE2000 (D65) of the recovered colours over all points: {mean_de:.3f}.</p>")
    parts.append(table_html(header, rows))
    if truth is not None:
        groups = {name: mask for name, mask in _regions(params, truth).items()}
        parts.append(
            figure_html(
                png_base64(figure=plots.spectra_figure(params, truth, groups)),
                "estimated Rd(λ) (mean ± 1 SD over each region) against the truth",
                "figure",
            )
        )
    parts.append("</body></html>")
    return "\n".join(parts)


def write(path, measurement, params, truth=None, *, sources=None, materials=None) -> Path:
    """Write the report atomically."""
    path = Path(path)
    text = build(measurement, params, truth, sources=sources, materials=materials)
    return render.write_bytes(path, text.encode("utf-8"))


def report_file(measurement, parameters, output, *, truth=None, materials=None) -> Path:
    """Write the report of the files ``measurement`` and ``parameters`` (paths, or ``.zarr``
    URLs) as the HTML page ``output``; ``truth``: the ``truth.nc`` of a simulated scan;
    ``materials``: the file ``dichroma materials`` wrote of them.

    A :class:`~dichroma.errors.DichromaWarning` says so where the parameters were
    estimated from a file of another name than ``measurement``.
    """
    from ..io.store import load, open_measurement, open_parameters, read_errors

    output = Path(output)
    if output.suffix.lower() not in (".html", ".htm"):
        raise InputError(f"{output}: the report is written as .html")
    m = open_measurement(measurement)  # lazy: the report reads a few curves and one mean
    p = load(open_parameters(parameters), parameters)
    t = load(open_parameters(truth), truth) if truth is not None else None
    mats = _open_materials(materials) if materials is not None else None
    check_map_dims(m, "reflection", measurement)
    check_map_dims(p, "diffuse_reflectance", parameters)
    if t is not None:
        check_map_dims(t, "diffuse_reflectance", truth)
    source = str(p.attrs.get("source", ""))
    if source and Path(source.rstrip("/")).name != Path(str(measurement).rstrip("/")).name:
        warnings.warn(
            f"{parameters} was estimated from {source}, not from {measurement}", DichromaWarning, stacklevel=2
        )
    if mats is not None and "parameters_fingerprint" in mats.attrs:
        if mats.attrs["parameters_fingerprint"] != fingerprint(p["diffuse_reflectance"].transpose(*MAP_ORDER).values):
            raise InputError(
                f"{materials} was made from other parameters than {parameters} "
                f"({mats.attrs.get('parameters', '?')}): run dichroma materials on {parameters}"
            )
    described = str(mats.attrs.get("parameters", "")) if mats is not None else ""
    if described and Path(described.rstrip("/")).name != Path(str(parameters).rstrip("/")).name:
        warnings.warn(f"{materials} describes {described}, not {parameters}", DichromaWarning, stacklevel=2)
    sources = {"measurement": str(measurement), "parameters": str(parameters), "truth": str(truth) if truth else ""}
    with read_errors(measurement):  # its curves are read as the report needs them
        return write(output, m, p, t, sources=sources, materials=mats)


def _open_materials(path):
    """A materials file, read whole (it is small), or an InputError naming it."""
    if not Path(path).is_file():
        raise InputError(f"{path}: no such file")
    try:
        with xr.open_dataset(path, engine="h5netcdf") as ds:
            ds = ds.load()
    except (OSError, ValueError):
        raise InputError(f"{path}: cannot be read as a materials file (NetCDF-4)") from None
    missing = [v for v in ("label", "diffuse_reflectance", "reference_reflectance", "name") if v not in ds]
    if missing or ds.attrs.get("title") != "dichroma materials":
        raise InputError(f"{path}: not a file of dichroma materials (missing {', '.join(missing) or 'its title'})")
    return ds
