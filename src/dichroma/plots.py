"""Figures (matplotlib, Agg): the dissertation's Fig. 5.4, 5.9–5.13, 6.6 and
Table 6.1 as a plot. Each function returns a figure and saves it when given a path."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import InputError
from .geometry import cos_deg, is_lit
from .render import specular_term


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _finish(fig, path):
    fig.tight_layout()
    if path is not None:
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path)
        _pyplot().close(fig)
    return fig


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
    plt = _pyplot()
    fig, axes = plt.subplots(1, len(wavelengths), figsize=(5.2 * len(wavelengths), 3.8), dpi=100, squeeze=False)
    theta = measurement["incidence"].values
    fine = np.linspace(theta[0], theta[-1], 721)
    for ax, wl in zip(axes[0], wavelengths):
        for k, (line, pixel) in enumerate(points):
            m = _point(measurement, line, pixel).sel(wavelength=wl, method="nearest")
            p = _point(params, line, pixel).sel(wavelength=wl, method="nearest")
            tilt = float(m["normal_tilt"]) if "normal_tilt" in m.coords else 0.0
            rd, rs, sigma = (float(p[v]) for v in ("diffuse_reflectance", "specular_reflectance", "roughness"))
            model = np.where(is_lit(fine - tilt), np.nan_to_num(rd) * cos_deg(fine - tilt), 0.0)
            if np.isfinite(rs) and np.isfinite(sigma):
                model = model + specular_term(fine, tilt, rs, sigma)
            values, sat = m["reflection"].values, m["saturated"].values if "saturated" in m else np.zeros(theta.shape, bool)
            colour = f"C{k}"
            ax.plot(theta, values, ".", ms=3, color=colour, label=f"measured (line {line}, pixel {pixel})")
            ax.plot(theta[sat], values[sat], "x", ms=4, color="k", label="saturated" if k == 0 else None)
            ax.plot(fine, model, "-", lw=1.2, color=colour, alpha=0.8,
                    label=f"reproduced: Rd {rd:.3g}, Rs {rs:.3g}, σ {sigma:.3g}°")
        ax.set_title(f"{float(m['wavelength']):g} nm")
        ax.set_xlabel("light position θL (degrees)")
        ax.set_ylabel("reflection value")
        ax.legend(fontsize=7)
    return _finish(fig, path)


def separation_figure(reflection, incidence, result, path=None, title="separation of one curve"):
    """One curve split into diffuse and specular components (Fig. 5.4):
    ``result`` is the :class:`~dichroma.SeparationResult` of that curve."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 3.8), dpi=100)
    ax.plot(incidence, reflection, ".", ms=3, color="0.3", label="reflection values")
    ax.plot(incidence, result.specular, "-", color="k", label="specular component")
    ax.plot(incidence, result.diffuse, "-", color="m", label=f"diffuse component, Rd = {float(result.diffuse_reflectance):.4g}")
    ax.set_xlabel("light position θL (degrees)")
    ax.set_ylabel("reflection value")
    ax.set_title(title)
    ax.legend(fontsize=8)
    return _finish(fig, path)


def spectra_figure(params, reference, groups, path=None):
    """Estimated ``Rd(λ)`` against reference spectra (Fig. 5.9–5.13).

    ``groups`` maps a label to a boolean mask over (line, pixel); each panel
    shows the mean estimate with a band of ±1 SD over the group's points and
    the reference (e.g. ``truth.nc``'s, or a spectroradiometer's) mean.
    """
    plt = _pyplot()
    n = len(groups)
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows), dpi=100, squeeze=False, sharex=True)
    wl = params["wavelength"].values
    est = params["diffuse_reflectance"].transpose("line", "pixel", "wavelength").values
    ref = reference["diffuse_reflectance"].sel(wavelength=params["wavelength"]).transpose("line", "pixel", "wavelength").values
    for ax, (label, mask) in zip(axes.ravel(), groups.items()):
        e = est[mask]
        finite = np.isfinite(e)
        count = finite.sum(axis=0)
        mean = np.where(count > 0, np.where(finite, e, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan)
        sd = np.sqrt(np.where(count > 0, np.where(finite, (e - mean) ** 2, 0.0).sum(axis=0) / np.maximum(count, 1), np.nan))
        ax.fill_between(wl, mean - sd, mean + sd, color="C0", alpha=0.25, lw=0)
        ax.plot(wl, mean, color="C0", lw=1.2, label="estimated (±1 SD)")
        ax.plot(wl, ref[mask].mean(axis=0), "--", color="k", lw=1.0, label="reference")
        ax.set_title(str(label), fontsize=9)
        top = mean + sd
        ax.set_ylim(0, max(0.05, float(top[np.isfinite(top)].max()) * 1.1 if np.isfinite(top).any() else 1.0))
    for ax in axes.ravel()[n:]:
        ax.axis("off")
    axes[0, 0].legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel("wavelength (nm)")
    for ax in axes[:, 0]:
        ax.set_ylabel("Rd")
    return _finish(fig, path)


def saturation_figure(table, path=None):
    """Errors of ``Rs`` and ``σ`` against the saturation level (Table 6.1 as a plot):
    median and mean ± SD of the signed errors over the draws, and the published single draw."""
    plt = _pyplot()
    cols = table.columns
    for need in ("Rs err % median", "σ err % median", "Li 2007 Rs", "Li 2007 σ"):
        if need not in cols:
            raise InputError(f"table {table.key} has no column {need!r}; give Table 6.1, 6.2 or 6.3")
    level = np.array([float(r[0].rstrip("%")) for r in table.rows])
    column = lambda name: np.array([r[cols.index(name)] for r in table.rows], dtype=float)  # noqa: E731
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.6), dpi=100)
    for ax, (symbol, truth) in zip(axes, (("Rs", 255.0), ("σ", 10.0))):
        mean, sd, median = column(f"{symbol} err % mean"), column(f"{symbol} err % SD"), column(f"{symbol} err % median")
        ax.fill_between(level, mean - sd, mean + sd, color="C0", alpha=0.2, lw=0, label="mean ± SD over draws")
        ax.plot(level, median, "o-", color="C0", label="median over draws")
        ax.plot(level, 100 * (column(f"Li 2007 {symbol}") - truth) / truth, "s--", color="C3", ms=4,
                label="Li 2007, one draw")
        ax.axhline(0, color="k", lw=0.6)
        ax.set_xlabel("saturation level (%)")
        ax.set_ylabel(f"{symbol} error (%)")
        ax.set_ylim(-60, 40)
        ax.set_title(f"Table {table.key}: {symbol}")
    axes[0].legend(fontsize=7)
    return _finish(fig, path)
