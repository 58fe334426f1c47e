"""The sensor-row → wavelength map from interference-filter frames (SPEC §3.3; dissertation
Sec. 4.2.2): each filter's sub-pixel peak row, the polynomial through the peaks of the degree the
filters support, and the check that every filter lies on it."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..models.chisquare import chi2_upper_quantile
from .captures import _counts
from .manifest import Manifest


def subpixel_peaks(spectra, peak):
    """Sub-pixel positions of the maxima ``peak`` (N,) of spectra (N, R).

    The vertex of the parabola through each maximum and its two neighbours, in the log domain
    when all three are positive (exact for a Gaussian passband); a maximum at an end, or
    whose parabola does not open downwards, stays where it is."""
    spectra = np.asarray(spectra, dtype=float)
    peak = np.asarray(peak, dtype=int)
    if spectra.shape[1] < 3:  # no neighbours on both sides
        return peak.astype(float)
    inner = (peak > 0) & (peak < spectra.shape[1] - 1)
    at = np.clip(peak, 1, spectra.shape[1] - 2)[:, None] + np.arange(-1, 2)
    three = np.take_along_axis(spectra, at, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        three = np.where((three > 0).all(axis=1, keepdims=True), np.log(np.where(three > 0, three, 1.0)), three)
        left, centre, right = three.T
        curvature = left - 2 * centre + right
        vertex = peak + 0.5 * (left - right) / curvature
    return np.where(inner & (curvature < 0), vertex, peak.astype(float))


def subpixel_peak(spectrum):
    """:func:`subpixel_peaks` of one 1-D spectrum at its (finite) maximum."""
    spectrum = np.asarray(spectrum, dtype=float)
    return float(subpixel_peaks(spectrum[None], [np.nanargmax(spectrum)])[0])


def filter_peaks(transmission, sd):
    """Sub-pixel peak rows (N,) of filters' transmissions (N, R) over the sensor rows, NaN where
    a frame cannot place its filter (SPEC §3.3's usable filters), and why, per transmission
    (``None`` where it can).

    Usable means a passband that stands out of the frame's noise (``sd``, per row: its height
    above the median row at least ten times the noise at the peak) and lies inside the sensor:
    the transmission falls below half its height on both sides of the peak. A blank frame fails
    the first, a filter whose centre is beyond the sensor's range the second.
    """
    t = np.asarray(transmission, dtype=float)
    sd = np.broadcast_to(np.asarray(sd, dtype=float), t.shape)
    if t.shape[1] == 0:
        return np.full(t.shape[0], np.nan), ["no row of usable white signal"] * t.shape[0]
    known = np.isfinite(t) & np.isfinite(sd)
    seen = known.any(axis=1)
    t = np.where(known, t, np.where(known, t, np.inf).min(axis=1, keepdims=True))
    t = np.where(seen[:, None], t, 0.0)
    base = np.median(t, axis=1)
    p = np.argmax(t, axis=1)
    height = np.take_along_axis(t, p[:, None], axis=1)[:, 0] - base
    noise = np.take_along_axis(sd, p[:, None], axis=1)[:, 0]
    with np.errstate(invalid="ignore"):
        stands_out = (height > 10.0 * noise) & (height > 0)
    below = t < (base + height / 2)[:, None]
    rows = np.arange(t.shape[1])
    inside = (below & (rows < p[:, None])).any(axis=1) & (below & (rows > p[:, None])).any(axis=1)
    usable = seen & stands_out & inside
    peaks = np.where(usable, subpixel_peaks(t, p), np.nan)
    why = []
    for k in range(t.shape[0]):
        if not seen[k]:
            why.append("no row of usable white signal")
        elif not stands_out[k]:
            why.append(
                f"no passband above the noise (peak {height[k]:.3g} over the median, "
                f"{height[k] / noise[k]:.2g} times its noise)"
            )
        elif not inside[k]:
            why.append(f"its passband runs off the sensor (peak at row {p[k]} of 0–{t.shape[1] - 1})")
        else:
            why.append(None)
    return peaks, why


def filter_peak(transmission, sd):
    """:func:`filter_peaks` of one transmission (R,): its peak row, or ``(None, why)``."""
    t = np.asarray(transmission, dtype=float)
    peaks, why = filter_peaks(t[None], np.broadcast_to(np.asarray(sd, dtype=float), t.shape)[None])
    return (None, why[0]) if why[0] is not None else (float(peaks[0]), None)


#: The row → wavelength model rises from a line to a quadratic (and on to this degree) only where
#: the next term lowers the residuals' χ² (each filter's residual over its peak's uncertainty) by
#: more than chance would at :data:`MODEL_SIGNIFICANCE`, with one filter left over at least: four
#: filters for a quadratic.
MAX_DEGREE = 3
MODEL_SIGNIFICANCE = 0.01
#: A filter's peak row is known to no better than this many rows (sub-pixel interpolation).
PEAK_FLOOR_ROWS = 0.01


@dataclass(frozen=True)
class WavelengthFit:
    """The row → wavelength polynomial through the filters' peak rows, and how well each fits."""

    coefficients: np.ndarray  # ascending: λ = c0 + c1·p + c2·p² …
    residuals: np.ndarray  # nm, per filter: its centre less the fit at its peak row
    correlation: float  # of rows and centres

    @property
    def degree(self):
        return self.coefficients.size - 1

    def __call__(self, rows):
        return np.polynomial.polynomial.polyval(np.asarray(rows, dtype=float), self.coefficients)


def _polyfit(rows, centres, degree, weights):
    """Weighted least-squares polynomial: coefficients (ascending) and residuals."""
    design = np.vander(rows, degree + 1, increasing=True) * weights[:, None]
    coefficients = np.linalg.lstsq(design, centres * weights, rcond=None)[0]
    return coefficients, centres - np.polynomial.polynomial.polyval(rows, coefficients)


def wavelength_degree(rows, centres, row_sd):
    """The degree of the row → wavelength polynomial the filters support: 1, raised while the next
    term lowers χ² (residuals over ``row_sd``, each peak's SD in rows, times the slope) by more
    than the χ²(1) quantile of :data:`MODEL_SIGNIFICANCE`, a filter being left over. Without
    known uncertainties (``row_sd`` not finite) the line."""
    rows, centres, row_sd = (np.asarray(x, dtype=float) for x in (rows, centres, row_sd))
    if not np.isfinite(row_sd).all():
        return 1
    slope = abs(np.polyfit(rows, centres, 1)[0])
    weights = 1.0 / (slope * row_sd)
    degree = 1
    while degree < MAX_DEGREE and rows.size >= degree + 3:
        chi = float(np.sum((_polyfit(rows, centres, degree, weights)[1] * weights) ** 2))
        chi_next = float(np.sum((_polyfit(rows, centres, degree + 1, weights)[1] * weights) ** 2))
        if chi - chi_next <= chi2_upper_quantile(MODEL_SIGNIFICANCE, 1):
            break
        degree += 1
    return degree


def fit_row_wavelengths(rows, centres, row_sd=None):
    """:class:`WavelengthFit` of the degree :func:`wavelength_degree` chooses, with each filter's
    residual in nm; ``row_sd``, each peak row's SD (:func:`peak_row_sd`), weighs the filters."""
    rows, centres = np.asarray(rows, dtype=float), np.asarray(centres, dtype=float)
    row_sd = np.full(rows.shape, np.nan) if row_sd is None else np.asarray(row_sd, dtype=float)
    degree = wavelength_degree(rows, centres, row_sd)
    weights = 1.0 / row_sd if np.isfinite(row_sd).all() else np.ones(rows.size)
    coefficients, residuals = _polyfit(rows, centres, degree, weights)
    correlation = float(abs(np.corrcoef(rows, centres)[0, 1])) if rows.size > 2 else 1.0
    return WavelengthFit(coefficients, residuals, correlation)


def peak_row_sd(ratio, ratio_var):
    """The SD of the median over the pixels of a filter's peak row, from the spread of the pixels'
    own peaks (``ratio`` and its variance, (samples, rows)); NaN with fewer than three."""
    enough = np.isfinite(ratio).sum(axis=1) > 2
    peaks, _ = filter_peaks(ratio[enough], np.sqrt(ratio_var[enough]))
    peaks = peaks[np.isfinite(peaks)]
    if len(peaks) < 3:
        return np.nan
    return max(np.sqrt(np.pi / 2) * np.std(peaks, ddof=1) / np.sqrt(len(peaks)), PEAK_FLOOR_ROWS)


def _row_wavelengths(manifest: Manifest, first, dark_mean, dark_sd, white_signal, white_ok, attrs):
    n_rows = first.data.shape[2]
    if manifest.wavelength_from_header:
        if first.wavelengths is None:
            raise InputError(
                f"{first.path}: the header has no 'wavelength' field, and the manifest's [wavelength] takes the "
                "wavelengths from it (from_header = true, or no filters listed): list the filter captures there"
            )
        attrs["wavelength_source"] = f"ENVI header of {first.path.name}"
        return first.wavelengths
    if len(manifest.filters) < 2:
        raise InputError(
            f"{manifest.path}: [wavelength] needs at least 2 interference filters, got {len(manifest.filters)}"
        )
    rows, row_sd, centres, used, unused = [], [], [], [], []
    for item in manifest.filters:
        cube = _counts(manifest, item.path)
        if cube.data.shape[1:] != first.data.shape[1:]:
            raise InputError(
                f"{cube.path}: filter frame is {cube.data.shape[1:]} (samples, bands); "
                f"captures are {first.data.shape[1:]}"
            )
        # The filter's transmission: its frame over the white board's, so that the
        # light's and the sensor's spectral slopes do not shift the peak.
        through = (np.asarray(cube.data, dtype=float) - dark_mean).mean(axis=0)
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = np.where(white_ok, through / white_signal, np.nan)
            # the noise of the median over the pixels, per row, from the dark frames' own
            ratio_var = np.where(white_ok, (dark_sd / white_signal) ** 2 / cube.data.shape[0], np.nan)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # a row without white signal in every pixel
            pixels = np.isfinite(ratio).sum(axis=0)
            # the median over the pixels: a pixel that is wrong (dead, or hot) does not move the peak
            row, why = filter_peak(
                np.nanmedian(ratio, axis=0), np.sqrt(np.pi / 2) * np.sqrt(np.nansum(ratio_var, axis=0)) / pixels
            )
        if row is None:
            unused.append(f"{cube.path.name} ({item.centre:g} nm): {why}")
        else:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                row_sd.append(peak_row_sd(ratio, ratio_var))
            rows.append(row)
            centres.append(item.centre)
            used.append(item)
    if len(rows) < 2:
        raise InputError(
            f"{manifest.path}: [wavelength] needs at least 2 usable interference filters, got {len(rows)} of "
            f"{len(manifest.filters)}; not usable: " + "; ".join(unused)
        )
    if unused:
        attrs["unused_filters"] = "; ".join(unused)
    fit = fit_row_wavelengths(rows, centres, row_sd)
    if fit.correlation < manifest.min_correlation:
        raise InputError(
            f"{manifest.path}: the wavelength fit through {len(rows)} filters has correlation {fit.correlation:.5f}, "
            f"below {manifest.min_correlation} (peak rows {np.round(rows, 2).tolist()})"
        )
    _check_filter_residuals(manifest, fit, rows, used)
    attrs.update(
        wavelength_fit_intercept=float(fit.coefficients[0]),
        wavelength_fit_slope=float(fit.coefficients[1]),
        wavelength_fit_coefficients=fit.coefficients.tolist(),
        wavelength_fit_degree=fit.degree,
        wavelength_fit_correlation=fit.correlation,
        wavelength_fit_filters_nm=[float(c) for c in centres],
        wavelength_fit_residuals_nm=fit.residuals.tolist(),
        wavelength_source=f"{len(rows)} interference filters",
    )
    return fit(np.arange(n_rows))


def odd_filter(rows, centres, degree, tolerance):
    """The filter without which the others fit a polynomial of the lowest degree up to ``degree``
    within ``tolerance`` nm (with a filter left over to show it), and the others' largest residual
    then; ``(None, None)`` where no single filter explains the misfit."""
    rows, centres = np.asarray(rows, dtype=float), np.asarray(centres, dtype=float)
    for d in range(1, degree + 1):
        if rows.size - 1 < d + 2:
            break
        spread = []
        for i in range(rows.size):
            others = np.arange(rows.size) != i
            _, residuals = _polyfit(rows[others], centres[others], d, np.ones(others.sum()))
            spread.append(float(np.abs(residuals).max()))
        best = int(np.argmin(spread))
        if spread[best] <= tolerance:
            return best, spread[best]
    return None, None


def _check_filter_residuals(manifest: Manifest, fit: WavelengthFit, rows, used):
    """Refuse a fit a filter is further from than ``[wavelength] max_residual``, naming the filter
    without which the others fit (:func:`odd_filter`: a mistyped centre), or else the furthest."""
    if not (np.abs(fit.residuals) > manifest.max_residual).any():
        return
    centres = [item.centre for item in used]
    odd, rest = odd_filter(rows, centres, fit.degree, manifest.max_residual)
    worst = int(np.argmax(np.abs(fit.residuals))) if odd is None else odd
    item = used[worst]
    why = (
        f"without it the other filters fit within {rest:.2f} nm"
        if odd is not None
        else "no single filter's removal makes the others fit"
    )
    raise InputError(
        f"{manifest.path}: [wavelength] filter {item.path.name} (centre = {item.centre:g} nm) does not fit the "
        f"row → wavelength map: {why} (residuals "
        + ", ".join(f"{c:g} nm {r:+.2f}" for c, r in zip(centres, fit.residuals))
        + f"; expected at most [wavelength] max_residual = {manifest.max_residual:g} nm). Is its centre right?"
    )
