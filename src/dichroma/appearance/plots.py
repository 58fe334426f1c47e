"""Figures (matplotlib, Agg): the dissertation's Fig. 5.4, 5.9–5.13, 6.6 and
Table 6.1 as a plot. Each function returns a figure and saves it when given a path."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from ..errors import InputError
from ..io.store import atomic_write
from ..models.reflection import MODEL_CODES, MODEL_DISTRIBUTION, reproduce
from ..status import FitStatus

#: The first bytes of every PNG file: an existing .png that does not begin so is not replaced.
PNG_SIGNATURE = b"\x89PNG\r"
#: The colour of each model in the model maps (matplotlib's tab10, Lambert in grey).
MODEL_COLOURS = {
    "lambert": "#bdbdbd",
    "torrance-sparrow": "#1f77b4",
    "microfacet": "#ff7f0e",
    "ggx": "#2ca02c",
    "coloured": "#9467bd",
    "two-lobe": "#d62728",
}


def _figure(**kwargs):
    """A matplotlib Figure drawn with the Agg canvas, without pyplot (no global backend, no state)."""
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _finish(fig, path):
    fig.tight_layout()
    if path is not None:
        # the temporary keeps the name, so savefig picks the format from its suffix
        signature = PNG_SIGNATURE if Path(path).suffix.lower() == ".png" else None
        atomic_write(path, fig.savefig, signature=signature)
    return fig


def _text(label):
    """A label from a file, shown literally (matplotlib would read ``$…$`` as mathtext)."""
    return str(label).replace("$", r"\$")


def _point(ds, line, pixel):
    try:
        return ds.isel(line=line, pixel=pixel)
    except (IndexError, ValueError, KeyError):
        raise InputError(f"no point line={line}, pixel={pixel} in the data") from None


def curves_figure(measurement, params, points, wavelengths=(580.0, 670.0), path=None):
    """Measured vs reproduced reflection curves at points and wavelengths (Fig. 6.6).

    The reproduction is the full model of the estimated ``Rd``, ``Rs``, ``σ``;
    saturated samples are marked, and the model continues through them.
    """
    fig = _figure(figsize=(5.2 * len(wavelengths), 3.8), dpi=100)
    axes = fig.subplots(1, len(wavelengths), squeeze=False)
    theta = measurement["incidence"].values
    fine = np.linspace(theta[0], theta[-1], 721)
    for ax, wl in zip(axes[0], wavelengths):
        for k, (line, pixel) in enumerate(points):
            m = _point(measurement, line, pixel).sel(wavelength=wl, method="nearest")
            p = _point(params, line, pixel).sel(wavelength=wl, method="nearest")
            # the τ the fit used (written by estimate), else the parameters' (the measurement's, or the one the
            # fits estimated), else the measurement's, else 0 (a measurement without one before any fit)
            sources = ((p, "fitted_normal_tilt"), (p, "normal_tilt"), (m, "normal_tilt"))
            known = [float(d[v]) for d, v in sources if v in d]
            tilt = next((t for t in known if np.isfinite(t)), 0.0)
            rd, rs, sigma = (float(p[v]) for v in ("diffuse_reflectance", "specular_reflectance", "roughness"))
            n = float(p["refractive_index"]) if "refractive_index" in p else np.nan
            name = params.attrs.get("model", "torrance-sparrow")
            if "model" in p:  # the model this band of this point was fitted with
                name = {code: key for key, code in MODEL_CODES.items()}.get(int(p["model"]), "lambert")
            microfacet = name in MODEL_DISTRIBUTION
            second = {v: float(p[v]) if v in p else np.nan for v in ("specular_reflectance_2", "roughness_2")}
            model = reproduce(
                fine,
                np.nan_to_num(rd),
                rs,
                sigma,
                n=n,
                model=name,
                normal_tilt=tilt,
                rs2=second["specular_reflectance_2"],
                sigma2=second["roughness_2"],
            )
            fitted = f"Rd {rd:.3g}, {'n' if microfacet else 'Rs'} {n if microfacet else rs:.3g}, σ {sigma:.3g}°"
            values, sat = (
                m["reflection"].values,
                m["saturated"].values if "saturated" in m else np.zeros(theta.shape, bool),
            )
            colour = f"C{k}"
            ax.plot(theta, values, ".", ms=3, color=colour, label=f"measured (line {line}, pixel {pixel})")
            ax.plot(theta[sat], values[sat], "x", ms=4, color="k", label="saturated" if k == 0 else None)
            ax.plot(fine, model, "-", lw=1.2, color=colour, alpha=0.8, label=f"reproduced: {fitted}")
        ax.set_title(f"{float(m['wavelength']):g} nm")
        ax.set_xlabel("light position θL (degrees)")
        ax.set_ylabel("reflection value")
        ax.legend(fontsize=7)
    return _finish(fig, path)


def separation_figure(reflection, incidence, result, path=None, title="separation of one curve", saturated=None):
    """One curve split into diffuse and specular components (Fig. 5.4):
    ``result`` is the :class:`~dichroma.SeparationResult` of that curve; samples
    flagged in ``saturated`` are drawn apart."""
    fig = _figure(figsize=(6.0, 3.8), dpi=100)
    ax = fig.subplots()
    flagged = np.zeros(np.shape(reflection), bool) if saturated is None else np.asarray(saturated, bool)
    reflection, incidence = np.asarray(reflection), np.asarray(incidence)
    ax.plot(incidence[~flagged], reflection[~flagged], ".", ms=3, color="0.3", label="reflection values")
    if flagged.any():
        ax.plot(
            incidence[flagged], reflection[flagged], "x", ms=3, color="C1", label="saturated (the sensor's ceiling)"
        )
    ax.plot(incidence, result.specular, "-", color="k", label="specular component")
    ax.plot(
        incidence,
        result.diffuse,
        "-",
        color="m",
        label=f"diffuse component, Rd = {float(result.diffuse_reflectance):.4g}",
    )
    ax.set_xlabel("light position θL (degrees)")
    ax.set_ylabel("reflection value")
    ax.set_title(title)
    ax.legend(fontsize=8, loc="upper left")
    return _finish(fig, path)


def spectra_figure(params, reference, groups, path=None):
    """Estimated ``Rd(λ)`` against reference spectra (Fig. 5.9–5.13).

    ``groups`` maps a label to a boolean mask over (line, pixel); each panel
    shows the mean estimate with a band of ±1 SD over the group's points and
    the reference (e.g. ``truth.nc``'s, or a spectroradiometer's) mean.
    """
    n = len(groups)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig = _figure(figsize=(2.7 * cols, 2.3 * rows), dpi=100)
    axes = fig.subplots(rows, cols, squeeze=False, sharex=True)
    wl = params["wavelength"].values
    est = params["diffuse_reflectance"].transpose("line", "pixel", "wavelength").values
    ref = (
        reference["diffuse_reflectance"]
        .sel(wavelength=params["wavelength"])
        .transpose("line", "pixel", "wavelength")
        .values
    )
    for ax, (label, mask) in zip(axes.ravel(), groups.items()):
        e = est[mask]
        finite = np.isfinite(e)
        count = finite.sum(axis=0)
        mean = np.where(count > 0, np.where(finite, e, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)
        sd = np.sqrt(
            np.where(count > 0, np.where(finite, (e - mean) ** 2, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)
        )
        ax.fill_between(wl, mean - sd, mean + sd, color="C0", alpha=0.25, lw=0)
        ax.plot(wl, mean, color="C0", lw=1.2, label="estimated (±1 SD)")
        ax.plot(wl, ref[mask].mean(axis=0), "--", color="k", lw=1.0, label="reference")
        ax.set_title(_text(label), fontsize=9)
        top = mean + sd
        ax.set_ylim(0, max(0.05, float(top[np.isfinite(top)].max()) * 1.1 if np.isfinite(top).any() else 1.0))
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    for c in range(cols):  # the lowest filled panel of each column carries the wavelengths
        lowest = axes[(n - 1 - c) // cols, c]  # panels fill the rows in turn: the last of column c
        lowest.xaxis.set_tick_params(labelbottom=True)
        lowest.set_xlabel("wavelength (nm)")
    for ax in axes[:, 0]:
        ax.set_ylabel("Rd")
    return _finish(fig, path)


def saturation_figure(table, path=None):
    """Errors of ``Rs`` and ``σ`` against the saturation level (Table 6.1 as a plot):
    median and mean ± SD of the signed errors over the draws, and the published single draw."""
    cols = table.columns
    for need in ("Rs err % median", "σ err % median", "Li 2007 Rs", "Li 2007 σ"):
        if need not in cols:
            raise InputError(f"table {table.key} has no column {need!r}; give Table 6.1, 6.2 or 6.3")
    level = np.array([float(r[0].rstrip("%")) for r in table.rows])
    column = lambda name: np.array([r[cols.index(name)] for r in table.rows], dtype=float)  # noqa: E731
    fig = _figure(figsize=(9.0, 3.6), dpi=100)
    axes = fig.subplots(1, 2)
    for ax, (symbol, truth) in zip(axes, (("Rs", 255.0), ("σ", 10.0))):
        mean, sd, median = (
            column(f"{symbol} err % mean"),
            column(f"{symbol} err % SD"),
            column(f"{symbol} err % median"),
        )
        ax.fill_between(level, mean - sd, mean + sd, color="C0", alpha=0.2, lw=0, label="mean ± SD over draws")
        ax.plot(level, median, "o-", color="C0", label="median over draws")
        li = 100 * (column(f"Li 2007 {symbol}") - truth) / truth
        ax.plot(level, li, "s--", color="C3", ms=4, label="Li 2007, one draw")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel("saturation level (%)")
        ax.set_ylabel(f"{symbol} error (%)")
        shown = np.concatenate([median, li])
        shown = shown[np.isfinite(shown)]
        # at least −60 … 40 %, the dissertation's range, and every point drawn (the band may leave it)
        ax.set_ylim(
            min(-60.0, float(shown.min()) - 5) if shown.size else -60.0,
            max(40.0, float(shown.max()) + 5) if shown.size else 40.0,
        )
        ax.set_title(f"Table {table.key}: {symbol}")
    axes[0].legend(fontsize=7)
    return _finish(fig, path)


def point_models(params, order):
    """Per point (dims ``order``), the code of the model fitted (:data:`MODEL_CODES`): the
    commonest over the bands of the ``model`` variable, else the file's ``model`` attribute."""
    shape = params["specular_reflectance_point"].transpose(*order).shape
    if "model" not in params:
        return np.full(shape, MODEL_CODES.get(params.attrs.get("model", "torrance-sparrow"), 1), np.int8)
    codes = params["model"].transpose(*order, ...).values.reshape(shape + (-1,))
    counts = np.stack([(codes == c).sum(axis=-1) for c in MODEL_CODES.values()], axis=-1)
    return np.array(list(MODEL_CODES.values()), np.int8)[np.argmax(counts, axis=-1)]


def poor_fit_tested(params):
    """Where the χ² test of POOR_FIT ran (SPEC §11), per band: a finite ``chi2`` (li2007 computes
    none), and the noise given (``poor_fit_tested``; a noise the fit measured gives a χ² but no
    test). NaN-free, False throughout without a ``chi2``."""
    if "chi2" not in params:
        return xr.zeros_like(params["status"], dtype=bool)
    return np.isfinite(params["chi2"]) & bool(int(params.attrs.get("poor_fit_tested", 1)))


def parameter_map(params, name, path=None):
    """A map of ``Rs`` (``specular_reflectance_point``), ``σ`` (``roughness_point``),
    the fit ``status``, the share of ``poor_fit`` or the ``model`` fitted over the
    opened-up cylinder, with a colour bar and units (Fig. 6.4, 6.5). Returns the
    matplotlib figure, saved as PNG when ``path`` is given."""
    from matplotlib import colormaps

    labels = {
        "specular_reflectance_point": ("specular reflectance Rs", ""),
        "roughness_point": ("roughness σ", "degrees"),
        "status": ("fit status", ""),
        "specular_reflectance_point_sd": ("relative standard error of Rs", "%"),
        "refractive_index_point": ("refractive index n", ""),
        "model": ("reflection model fitted", ""),
        "poor_fit": ("share of wavelengths with status POOR_FIT", ""),
    }
    if name not in labels:
        raise InputError(f"maps exist for {', '.join(labels)}; got {name!r}")
    source = "status" if name == "poor_fit" else name
    if source not in params:
        where = f"{params.encoding['source']}: " if params.encoding.get("source") else ""
        raise InputError(f"{where}the parameters lack {source!r}")
    field = params[source]
    if name == "status":  # per point, the share of its wavelengths fitted without a problem
        field = (field == FitStatus.OK).mean("wavelength")
    elif name == "poor_fit":  # per point, the share of its tested wavelengths the model does not fit
        tested = poor_fit_tested(params)
        poor = (field == FitStatus.POOR_FIT) & tested
        field = poor.sum("wavelength") / tested.sum("wavelength").where(lambda n: n > 0)
    elif name == "model":  # per point (point_models): laid out as the point values are
        field = params["specular_reflectance_point"]
    elif name == "specular_reflectance_point_sd":
        field = 100 * field / params["specular_reflectance_point"]
    order = ("pixel", "line") if set(field.dims) == {"line", "pixel"} else field.dims[::-1]
    values = field.transpose(*order).values
    fig = _figure(figsize=(6.4, 4.2), dpi=110)
    ax = fig.subplots()
    title, unit = labels[name]
    if name in ("status", "poor_fit"):
        cmap = colormaps["RdYlGn" if name == "status" else "RdYlGn_r"].with_extremes(bad="#7f7f7f")
        image = ax.imshow(values, cmap=cmap, vmin=0, vmax=1, aspect="auto", origin="lower", interpolation="nearest")
        bar = fig.colorbar(image, ax=ax)
        bar.set_label(title if name == "poor_fit" else "share of wavelengths with status OK")
    elif name == "model":
        from matplotlib.colors import BoundaryNorm, ListedColormap

        codes = point_models(params, order)
        names = sorted(MODEL_CODES, key=MODEL_CODES.get)
        cmap = ListedColormap([MODEL_COLOURS[name] for name in names])
        norm = BoundaryNorm(np.arange(len(names) + 1) - 0.5, len(names))
        image = ax.imshow(codes, cmap=cmap, norm=norm, aspect="auto", origin="lower", interpolation="nearest")
        bar = fig.colorbar(image, ax=ax, ticks=np.arange(len(names)))
        bar.ax.set_yticklabels(names)
        bar.set_label("model of most of the point's wavelengths")
    else:
        from matplotlib.colors import LogNorm, Normalize

        finite = values[np.isfinite(values) & (values > 0)]
        low, high = (float(np.percentile(finite, 1)), float(np.percentile(finite, 99))) if finite.size else (0.1, 1.0)
        # Rs spans decades (matte paper 0.06, gloss 10): a log scale shows both
        logarithmic = name.startswith("specular")
        if logarithmic:
            low = max(low, 1e-6)
            norm = LogNorm(low, max(high, low * 1.01))  # the values' own range, however narrow
        else:
            norm = Normalize(low if name == "refractive_index_point" else 0, max(high, 1e-6))
        cmap = colormaps["magma" if logarithmic else "viridis"].with_extremes(bad="#7f7f7f")
        image = ax.imshow(values, cmap=cmap, norm=norm, aspect="auto", origin="lower", interpolation="nearest")
        bar = fig.colorbar(image, ax=ax, extend="both")  # the 1st to 99th percentile
        if logarithmic and norm.vmax >= 3 * norm.vmin:  # labels at 1, 2 and 5 of each decade, in plain numbers
            from matplotlib.ticker import LogLocator, NullFormatter, ScalarFormatter

            bar.ax.yaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
            bar.ax.yaxis.set_major_formatter(ScalarFormatter())
            bar.ax.yaxis.set_minor_formatter(NullFormatter())
        bar.set_label(f"{title}{f' ({unit})' if unit else ''}")
    suffix = {"status": " per point", "model": " per point", "poor_fit": "\nper point (grey: no χ² test)"}
    ax.set_title(title + suffix.get(name, " (grey: not estimated)"))
    ax.set_xlabel(f"turntable step ({order[1]})")
    ax.set_ylabel(f"position along the slit ({order[0]})")
    return _finish(fig, path)
