"""From raw spectrograph captures to a calibrated measurement (SPEC §3;
dissertation Sec. 4.2).

Kernels (pure NumPy on frames ``(lines, samples, rows)``): dark statistics,
white-reference division, the sensor-row → wavelength fit, smoothing and
binning onto the output grid, and the saturation mask. :func:`calibrate` runs
them over an acquisition folder one batch of turntable lines of every capture at
a time (without smoothing, through the compiled twin in
:mod:`dichroma.kernels.calibration`), so memory stays bounded and Zarr output is
written as it goes, one line per chunk.
"""

from __future__ import annotations

import warnings
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr
from scipy.ndimage import maximum_filter1d, uniform_filter1d

from .. import config
from .._version import __version__
from ..errors import InputError
from ..io.tables import read_spectrum
from ..kernels import calibration as calibration_kernels
from ..models.geometry import cos_deg
from .envi import folder_files, read_cube, read_lines, resolve_header
from .manifest import Manifest, read_manifest

#: Raw counts calibrated (and held in memory) at once, in bytes, when the batch is not given:
#: whole turntable lines of every capture, one line at least (a teacup line, 480 pixels × 320 rows
#: × 241 captures of 16 bits, is 74 MB). Fewer lines a batch cost a file read per capture each.
BATCH_BYTES = 64_000_000
#: A white signal within this many dark-noise SDs of the dark level is no signal: a dead pixel
#: or a shadowed region of the board, not a dim row (a real white's dimmest output rows, in the
#: blue under a tungsten light, stand 20 or more SDs above the dark).
WHITE_SNR = 5.0
#: … and so is one below this fraction of the median over the slit's pixels in its row: the
#: board is lit evenly along the slit within a factor of two or so, a dead pixel is not.
WHITE_FRACTION = 0.1


# ---------------------------------------------------------------- kernels


def dark_statistics(frames):
    """Mean and SD per (sample, row) over every line of every dark capture.

    Parameters
    ----------
    frames : list of ndarray (lines, samples, rows)

    Returns
    -------
    mean, sd : ndarray (samples, rows)
    """
    stack = np.concatenate([np.asarray(f, dtype=float) for f in frames], axis=0)
    sd = stack.std(axis=0, ddof=1) if stack.shape[0] > 1 else np.zeros(stack.shape[1:])
    return stack.mean(axis=0), sd


def reflection_scale(white, dark_mean, white_reflectance, white_light, min_signal=0.0):
    """``ρw(λ)·cos θw / (white − dark)`` per (sample, row), and the rows where it is valid.

    Multiplying dark-subtracted counts by it gives reflection values (SPEC §3.2).
    Rows where the white signal is not above ``min_signal`` (per sample and row, or
    one number) are invalid (scale 0).
    """
    signal = np.asarray(white, dtype=float).mean(axis=0) - dark_mean
    valid = signal > min_signal
    scale = np.where(valid, white_reflectance * cos_deg(white_light) / np.where(valid, signal, 1.0), 0.0)
    return scale, valid


def subpixel_peak(spectrum):
    """Sub-pixel position of the maximum of a 1-D spectrum.

    The vertex of the parabola through the maximum and its two neighbours, in
    the log domain when all three are positive (exact for a Gaussian passband).
    """
    spectrum = np.asarray(spectrum, dtype=float)
    p = int(np.nanargmax(spectrum))
    if p == 0 or p == spectrum.size - 1:
        return float(p)
    three = spectrum[p - 1 : p + 2]
    if (three > 0).all():
        three = np.log(three)
    left, centre, right = three
    curvature = left - 2 * centre + right
    return float(p) if curvature >= 0 else p + 0.5 * (left - right) / curvature


def filter_peak(transmission, sd):
    """Sub-pixel peak row of a filter's transmission over the sensor rows, or
    ``(None, why)`` when the frame cannot place its filter (SPEC §3.3's usable filters).

    Usable means a passband that stands out of the frame's noise (``sd``, per row:
    its height above the median row at least ten times the noise at the peak) and
    lies inside the sensor: the transmission falls below half its height on both
    sides of the peak. A blank frame fails the first, a filter whose centre is
    beyond the sensor's range the second.
    """
    t = np.asarray(transmission, dtype=float)
    sd = np.broadcast_to(np.asarray(sd, dtype=float), t.shape)
    known = np.isfinite(t) & np.isfinite(sd)
    if not known.any():
        return None, "no row of usable white signal"
    t = np.where(known, t, np.min(t[known]))
    base = float(np.median(t))
    p = int(np.argmax(t))
    height = float(t[p]) - base
    if not height > 10.0 * sd[p] or not height > 0:
        return (
            None,
            f"no passband above the noise (peak {height:.3g} over the median, {height / sd[p]:.2g} times its noise)",
        )
    half = base + height / 2
    if not ((t[:p] < half).any() and (t[p + 1 :] < half).any()):
        return None, f"its passband runs off the sensor (peak at row {p} of 0–{t.size - 1})"
    return subpixel_peak(t), None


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
    from scipy.stats import chi2

    rows, centres, row_sd = (np.asarray(x, dtype=float) for x in (rows, centres, row_sd))
    if not np.isfinite(row_sd).all():
        return 1
    slope = abs(np.polyfit(rows, centres, 1)[0])
    weights = 1.0 / (slope * row_sd)
    degree = 1
    while degree < MAX_DEGREE and rows.size >= degree + 3:
        chi = float(np.sum((_polyfit(rows, centres, degree, weights)[1] * weights) ** 2))
        chi_next = float(np.sum((_polyfit(rows, centres, degree + 1, weights)[1] * weights) ** 2))
        if chi - chi_next <= chi2.isf(MODEL_SIGNIFICANCE, 1):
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
    peaks = []
    for values, var in zip(ratio, ratio_var):
        if np.isfinite(values).sum() > 2:
            row, _ = filter_peak(values, np.sqrt(var))
            if row is not None:
                peaks.append(row)
    if len(peaks) < 3:
        return np.nan
    return max(np.sqrt(np.pi / 2) * np.std(peaks, ddof=1) / np.sqrt(len(peaks)), PEAK_FLOOR_ROWS)


def band_rows(row_wavelengths, out_wavelengths, step):
    """Which sensor rows fall in each output band: ``(W, rows)`` bool, the rows whose
    wavelength lies in ``[λ − step/2, λ + step/2)``."""
    lo = out_wavelengths[:, None] - step / 2
    return (row_wavelengths[None, :] >= lo) & (row_wavelengths[None, :] < lo + step)


@dataclass(frozen=True)
class Bands:
    """Output bands as runs of consecutive sensor rows (SPEC §3.4), summed by ``np.add.reduceat``:
    each band's rows are added one after the other, as a loop over them would, with no product
    by the rows outside it."""

    starts: np.ndarray  # (W,) first row of each band
    stops: np.ndarray  # (W,) one past its last row
    edges: np.ndarray  # the starts and stops, increasing, below the number of rows
    firsts: np.ndarray  # (W,) the place of each band's start in ``edges``

    @classmethod
    def of(cls, inside):
        """The bands of :func:`band_rows`' ``inside`` (no band empty), or None where a band's rows
        are not consecutive (a row → wavelength map that neither increases nor decreases)."""
        inside = np.asarray(inside, dtype=bool)
        starts = np.argmax(inside, axis=1)
        stops = inside.shape[1] - np.argmax(inside[:, ::-1], axis=1)
        if not (inside.sum(axis=1) == stops - starts).all():
            return None
        edges = np.unique(np.concatenate([starts, stops]))
        edges = edges[edges < inside.shape[1]]
        return cls(starts, stops, edges, np.searchsorted(edges, starts))

    def sum(self, values):
        """Sum of each band's rows along the last axis: ``(..., rows) → (..., W)``."""
        return np.add.reduceat(values, self.edges, axis=-1)[..., self.firsts]

    def any(self, flags):
        """Whether any of each band's rows is set, along the last axis: ``(..., rows) → (..., W)``."""
        return np.logical_or.reduceat(flags, self.edges, axis=-1)[..., self.firsts]


def smooth_rows(values, valid, window):
    """Moving average of ``window`` rows along the last axis over valid rows only; 0 at the
    rows that are not valid."""
    if window <= 1:
        return values
    num = uniform_filter1d(np.where(valid, values, 0.0), window, axis=-1, mode="nearest")
    den = uniform_filter1d(valid.astype(float), window, axis=-1, mode="nearest")
    return np.where(valid & (den > 0), num / np.where(den > 0, den, 1.0), 0.0)


def to_bands(values, counts, bands):
    """Average rows into output bands: ``(..., rows) → (..., W)``, each band's sum over
    ``counts`` (its valid rows, ``(..., W)``; NaN where it has none). The rows that are not
    valid must hold 0, as products with :func:`reflection_scale`'s scale and the output of
    :func:`smooth_rows` do."""
    with np.errstate(invalid="ignore", divide="ignore"):
        return bands.sum(values) / counts


def saturated_bands(raw, ceiling, window, bands, white_bands=None):
    """A band is saturated when any raw count that contributed to it reached the ceiling
    (SPEC §3.5): the capture's own, or the white reference's (``white_bands``, (samples, W), this
    function's answer for the white frames), through which every capture is divided."""
    hit = np.asarray(raw) >= ceiling
    if window > 1:
        hit = maximum_filter1d(hit.view(np.uint8), window, axis=-1, mode="nearest").view(bool)
    out = np.zeros(hit.shape[:-1] + bands.starts.shape, bool)
    reached = hit.any(axis=-1)  # few spectra reach the ceiling: the bands of those alone
    if reached.any():
        out[reached] = bands.any(hit[reached])
    return out if white_bands is None else out | white_bands


# ---------------------------------------------------------------- the acquisition


@dataclass(frozen=True)
class Setup:
    """Everything shared by all captures of an acquisition."""

    dark_mean: np.ndarray  # (samples, rows)
    scale: np.ndarray  # (samples, rows), 0 where not valid
    valid: np.ndarray  # (samples, rows)
    bands: Bands
    counts: np.ndarray  # (samples, W): valid rows per band
    wavelengths: np.ndarray
    ceiling: np.ndarray  # (samples, rows): the count at which each photosite clips
    window: int
    noise_sd: np.ndarray
    attrs: dict
    white_bands: np.ndarray | None = None  # (samples, W): bands the white reference saturates
    wavelength_mean: np.ndarray | None = None  # (W,): mean wavelength of the sensor rows of each band

    def calibrate(self, raw):
        """Calibrated reflection ``(lines, samples, W)`` and saturation mask of raw counts
        ``(lines, samples, rows)``."""
        values = np.subtract(raw, self.dark_mean)
        values *= self.scale
        values = smooth_rows(values, self.valid, self.window)
        return to_bands(values, self.counts, self.bands), saturated_bands(
            raw, self.ceiling, self.window, self.bands, self.white_bands
        )


def _white_reflectance(manifest: Manifest, row_wavelengths, needed):
    if not isinstance(manifest.white_reflectance, Path):
        return np.full(row_wavelengths.shape, manifest.white_reflectance)
    path = manifest.white_reflectance
    wl, rho = read_spectrum(path, "reflectance", positive=True)
    if wl[0] > needed[0] or wl[-1] < needed[1]:
        raise InputError(f"{path}: covers {wl[0]:g}–{wl[-1]:g} nm, the output needs {needed[0]:g}–{needed[1]:g} nm")
    return np.interp(row_wavelengths, wl, rho)


def _row_wavelengths(manifest: Manifest, first, dark_mean, dark_sd, white_signal, white_ok, attrs):
    n_rows = first.data.shape[2]
    if manifest.wavelength_from_header:
        if first.wavelengths is None:
            raise InputError(f"{first.path}: [wavelength] from_header = true, but the header has no 'wavelength' field")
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


def _check_counts(manifest: Manifest, path, top):
    """Refuse a cube whose largest count ``top`` the ADC cannot give (above
    ``2^bit_depth − 1``): a data type or byte order that does not match the file."""
    if manifest.bit_depth is not None and top > 2**manifest.bit_depth - 1:
        raise InputError(
            f"{path}: holds counts up to {float(top):g}, above 2^{manifest.bit_depth} − 1 = "
            f"{2**manifest.bit_depth - 1} of [instrument] bit_depth in {manifest.path.name}; do its 'data type' and "
            "'byte order' match the file?"
        )


def _counts(manifest: Manifest, path):
    """The cube at ``path``, checked by :func:`_check_counts`."""
    cube = read_cube(path)
    if manifest.bit_depth is not None:
        _check_counts(manifest, cube.path, np.max(cube.data))
    return cube


@dataclass(frozen=True)
class Captures:
    """The captures of an acquisition, opened and checked once: where each one's counts lie,
    their shape, and (for ``saturation_count = "auto"``) each photosite's largest count with how
    often it occurs over all lines of all captures."""

    layouts: list  # envi.Layout per capture, in the order of the light positions
    shape: tuple  # (lines, samples, rows), the same for all
    top: np.ndarray | None  # (samples, rows): largest count of each photosite, with "auto" only
    top_count: np.ndarray | None  # (samples, rows): how many samples hold it
    size: int  # counts in all


def _photosite_tops(data, m, top, count):
    """Fold one capture's counts ``data`` ``(lines, samples, rows)``, whose largest per photosite
    are ``m``, into each photosite's largest count ``top`` and how often it occurs ``count`` (all
    ``(samples, rows)``; ``top`` and ``count`` None at the first capture)."""
    hits = (np.asarray(data) == m).sum(axis=0)
    if top is None:
        return m, hits
    return np.maximum(top, m), np.where(m > top, hits, count) + np.where(m == top, hits, 0)


def open_captures(manifest: Manifest) -> Captures:
    """Open every capture once (one scan per folder for the data files), check its shape against
    the first and its counts against the bit depth (:func:`_check_counts`)."""
    names: dict[Path, list[str]] = {}
    layouts, shape, first, top, count, size = [], None, "", None, None, 0
    for path in manifest.captures:
        folder = resolve_header(path).parent
        if folder not in names:
            names[folder] = folder_files(folder)
        cube = read_cube(path, names[folder])
        if shape is None:
            shape, first = cube.data.shape, cube.path.name
        elif cube.data.shape != shape:
            raise InputError(
                f"{cube.path}: capture is {cube.data.shape} (lines, samples, bands); "
                f"the first capture {first} is {shape}"
            )
        if manifest.saturation_count == "auto":
            m = np.asarray(cube.data.max(axis=0))
            _check_counts(manifest, cube.path, m.max())
            top, count = _photosite_tops(cube.data, m, top, count)
        else:
            _check_counts(manifest, cube.path, cube.data.max())
        size += cube.data.size
        layouts.append(cube.layout)
    assert shape is not None  # read_manifest requires a [[capture]]
    return Captures(layouts, shape, top, count, size)


#: A photosite clips at its own full well when its largest count recurs at least this often over
#: all lines of all captures: charge clipped at the full well reads as the same count each time,
#: where the largest of unclipped samples, spread by photon noise, seldom repeats even once.
PLATEAU_REPEATS = 3
#: … and lies within this fraction below the largest count of the acquisition: full wells vary
#: between photosites by a few per cent, not by more (a dim row's repeated top of read noise is no
#: ceiling).
PLATEAU_SPREAD = 0.1
#: Photosites without a ceiling of their own are taken to clip this many dark-noise SDs below the
#: lowest ceiling found (a photosite whose full well is the lowest may have clipped too seldom to
#: show it): flagging a sample that did not clip costs a little information, missing one biases.
PLATEAU_MARGIN_SD = 3.0


@dataclass(frozen=True)
class Ceiling:
    """Where the sensor clips: one count for all photosites, or one per (sample, sensor row)."""

    counts: float | np.ndarray  # a number, or (samples, rows)
    attrs: dict

    def per_photosite(self, shape):
        """The ceiling of every photosite, ``shape`` (samples, rows), contiguous."""
        return np.ascontiguousarray(np.broadcast_to(np.asarray(self.counts, dtype=float), shape))


def _fixed_ceiling(manifest: Manifest):
    fixed = manifest.ceiling()
    if fixed is None:
        return None
    source = (
        "manifest's saturation_count"
        if manifest.saturation_count is not None
        else f"2^bit_depth − 1, bit_depth = {manifest.bit_depth}"
    )
    return Ceiling(fixed, {"saturation_count": fixed, "saturation_source": source})


def _auto_ceiling(manifest: Manifest, captures: Captures, dark_sd):
    """``saturation_count = "auto"``: a common plateau (the largest count recurring often enough,
    at one value), else each photosite's own (its largest count recurring, :data:`PLATEAU_REPEATS`),
    the others at the lowest less a margin; where neither shows, say so."""
    assert captures.top is not None and captures.top_count is not None
    top, repeats = captures.top, captures.top_count
    highest = float(top.max())
    at_highest = int(repeats[top == highest].sum())
    own = (repeats >= PLATEAU_REPEATS) & (top >= (1 - PLATEAU_SPREAD) * highest)
    common = at_highest >= max(10, 1e-5 * captures.size)
    if common and (not own.any() or (top[own] == highest).mean() >= 0.99):
        return Ceiling(
            highest,
            {
                "saturation_count": highest,
                "saturation_source": f"the measured plateau, {at_highest} samples at {highest:g}",
            },
        )
    if own.any():
        lowest = float(top[own].min())
        margin = PLATEAU_MARGIN_SD * float(np.median(dark_sd))
        counts = np.where(own, top, lowest - margin)
        return Ceiling(
            counts,
            {
                "saturation_count": lowest - margin,
                "saturation_source": "each photosite's own plateau",
                "saturation_photosites": int(own.sum()),
                "saturation_photosites_of": int(own.size),
                "saturation_count_range": [lowest, float(top[own].max())],
                "saturation_margin": margin,
            },
        )
    nominal = None if manifest.bit_depth is None else float(2**manifest.bit_depth - 1)
    assumed = nominal if nominal is not None else highest + 1
    return Ceiling(
        assumed,
        {
            "saturation_count": assumed,
            "saturation_source": (
                "no plateau in the data; 2^bit_depth − 1" if nominal is not None else "no plateau in the data"
            ),
            "saturation_undecided": highest,
        },
    )


def prepare(manifest: Manifest, captures: Captures) -> Setup:
    """Dark, white, wavelength map, output grid, ceiling and noise of an acquisition."""
    attrs: dict[str, object] = {
        "manifest": str(manifest.path),
        "sensor": manifest.sensor,
        "software": f"dichroma {__version__}",
    }
    first = read_cube(manifest.captures[0])
    if isinstance(first.header.get("description"), str):
        attrs["capture_description"] = first.header["description"]
    shape = first.data.shape
    tilts = manifest.normal_tilt
    if isinstance(tilts, np.ndarray) and tilts.size != shape[1]:
        raise InputError(
            f"{manifest.path}: [geometry] normal_tilt lists {tilts.size} angles, but the captures "
            f"have {shape[1]} pixels along the slit ({first.path.name})"
        )
    darks = []
    for path in manifest.dark:
        cube = _counts(manifest, path)
        if cube.data.shape[1:] != shape[1:]:
            raise InputError(
                f"{cube.path}: dark frame is {cube.data.shape[1:]} (samples, bands), but the first "
                f"capture {first.path.name} is {shape[1:]}"
            )
        darks.append(cube.data)
    dark_mean, dark_sd = dark_statistics(darks)
    white = _counts(manifest, manifest.white)
    if white.data.shape[1:] != shape[1:]:
        raise InputError(
            f"{white.path}: white reference is {white.data.shape[1:]} (samples, bands), but the first "
            f"capture {first.path.name} is {shape[1:]}"
        )
    white_signal = np.asarray(white.data, dtype=float).mean(axis=0) - dark_mean
    # Signal-to-noise of the white over the dark: a white taken with the light off (or the cap on)
    # sits at the dark level, and dividing by it would turn noise into reflection values.
    snr = white_signal / np.maximum(dark_sd, 1e-12)
    if not np.median(snr) > 10:
        raise InputError(
            f"{white.path}: the white reference is not brighter than the dark frames (median signal "
            f"{np.median(white_signal):.3g} counts, {np.median(snr):.2g} times the dark noise; expected well above 10)"
        )
    floor = np.maximum(WHITE_SNR * dark_sd, WHITE_FRACTION * np.median(white_signal, axis=0))  # (samples, rows)
    # sensor rows a header's bad-band list (bbl) marks bad are left out like rows without white signal
    bad_rows = np.zeros(shape[2], bool)
    for cube in (first, white):
        if cube.bad_bands is not None:
            bad_rows |= cube.bad_bands
    if bad_rows.any():
        attrs["bad_band_rows"] = int(bad_rows.sum())
    white_ok = (white_signal > floor) & ~bad_rows
    rows_nm = _row_wavelengths(manifest, first, dark_mean, dark_sd, white_signal, white_ok, attrs)

    grid = manifest.output_start + manifest.output_step * np.arange(
        int(np.floor((manifest.output_stop - manifest.output_start) / manifest.output_step + 1e-9)) + 1
    )
    spacing = float(np.median(np.abs(np.diff(rows_nm))))
    if spacing > manifest.output_step:
        raise InputError(
            f"{manifest.path}: [output] step = {manifest.output_step:g} nm is finer than the sensor's row spacing "
            f"({spacing:.3g} nm); choose a step of at least {spacing:.3g} nm"
        )
    if manifest.smoothing * spacing > manifest.output_step * (1 + 1e-9):
        widest = max(int(np.floor(manifest.output_step / spacing + 1e-9)), 1)
        raise InputError(
            f"{manifest.path}: [output] smoothing = {manifest.smoothing} rows spans "
            f"{manifest.smoothing * spacing:.3g} nm, "
            f"wider than the output step of {manifest.output_step:g} nm, so it would blur the spectrum below the "
            f"output's resolution (SPEC §3.4); use at most {widest} rows"
        )
    inside = band_rows(rows_nm, grid, manifest.output_step)
    # A band is kept where the sensor covers it and some pixel has a row of usable white signal;
    # a pixel without one there gets NaN in that band (its curves are then INVALID_INPUT).
    usable = (inside[None, :, :] & white_ok[:, None, :]).any(axis=-1)  # (samples, W)
    keep = usable.any(axis=0)
    if not keep.any():
        raise InputError(
            f"{manifest.path}: no output band between {grid[0]:g} and {grid[-1]:g} nm has both sensor rows "
            f"(the sensor spans {rows_nm.min():.1f}–{rows_nm.max():.1f} nm) and white signal above the dark frames"
        )
    covered = inside.any(axis=1)
    if not covered.all():
        attrs["uncovered_bands_nm"] = grid[~covered].tolist()
    if not (keep | ~covered).all():
        attrs["dropped_bands_nm"] = grid[~keep & covered].tolist()
    if not usable[:, keep].all():
        attrs["invalid_white_bands"] = int((~usable[:, keep]).sum())
    grid, inside = grid[keep], inside[keep]
    mean_nm = inside @ rows_nm / inside.sum(axis=1)  # the mean wavelength of the rows binned into each band
    bands = Bands.of(inside)
    if bands is None:
        raise InputError(
            f"{manifest.path}: the sensor rows of an output band are not consecutive: the wavelengths of the rows "
            f"({attrs['wavelength_source']}) must increase or decrease along the sensor"
        )

    rho = _white_reflectance(
        manifest, rows_nm, (grid[0] - manifest.output_step / 2, grid[-1] + manifest.output_step / 2)
    )
    scale, valid = reflection_scale(white.data, dark_mean, rho, manifest.white_light, floor)
    valid &= ~bad_rows
    scale = np.where(valid, scale, 0.0)
    used = inside.any(axis=0)
    if not valid[:, used].all():
        attrs["invalid_white_rows"] = int((~valid[:, used]).sum())
    window = manifest.smoothing

    # Dark-frame deviations through the same pipeline give the noise in reflection units (SPEC §3.1).
    deviations = np.concatenate([np.asarray(d, dtype=float) - dark_mean for d in darks], axis=0) * scale
    counts = bands.sum(valid.astype(float))
    noise = to_bands(smooth_rows(deviations, valid, window), counts, bands)
    noise_sd = np.sqrt(np.nanmean(noise**2, axis=(0, 1)) * noise.shape[0] / max(noise.shape[0] - 1, 1))

    found = _fixed_ceiling(manifest) or _auto_ceiling(manifest, captures, dark_sd)
    attrs.update(found.attrs)
    ceiling = found.per_photosite(shape[1:])
    white_hit = (np.asarray(white.data) >= ceiling).any(axis=0)  # (samples, rows)
    white_bands = saturated_bands(white.data, ceiling, window, bands).any(axis=0)  # (samples, W)
    if white_hit[:, used].any():
        attrs["white_saturated_rows"] = int(white_hit[:, used].sum())
    attrs.update(
        white_light=manifest.white_light,
        smoothing=window,
        output_step=manifest.output_step,
        bit_depth="none" if manifest.bit_depth is None else manifest.bit_depth,
    )
    return Setup(
        dark_mean,
        scale,
        valid,
        bands,
        counts,
        grid,
        ceiling,
        window,
        noise_sd,
        attrs,
        white_bands if white_bands.any() else None,
        mean_nm,
    )


def _template(manifest: Manifest, setup: Setup, shape, chunks=None):
    lines, samples = shape[0], shape[1]
    dims = ("line", "pixel", "wavelength", "incidence")
    sizes = (lines, samples, setup.wavelengths.size, manifest.light_positions.size)
    if chunks is None:
        reflection, saturated = np.zeros(sizes, np.float32), np.zeros(sizes, bool)
    else:
        import dask.array as da

        reflection = da.zeros(sizes, dtype=np.float32, chunks=chunks)
        saturated = da.zeros(sizes, dtype=bool, chunks=chunks)
    coords = {
        "line": ("line", np.arange(lines), {"long_name": "turntable step"}),
        "pixel": ("pixel", np.arange(samples), {"long_name": "position along the slit"}),
        "wavelength": ("wavelength", setup.wavelengths, {"units": "nm"}),
        "wavelength_mean": (
            "wavelength",
            setup.wavelengths if setup.wavelength_mean is None else setup.wavelength_mean,
            {"units": "nm", "long_name": "mean wavelength of the sensor rows binned into the band"},
        ),
        "incidence": ("incidence", manifest.light_positions, {"units": "degree", "long_name": "light position"}),
    }
    if manifest.normal_tilt is not None:  # unknown is not 0 (SPEC §11): no coordinate, the fits estimate τ
        tilt = np.broadcast_to(np.asarray(manifest.normal_tilt, dtype=float) - manifest.view_angle, (samples,))
        coords["normal_tilt"] = ("pixel", tilt, {"units": "degree"})
    if manifest.turntable_step is not None:
        coords["turntable_angle"] = ("line", np.arange(lines) * manifest.turntable_step, {"units": "degree"})
    attrs = dict(
        setup.attrs,
        title="dichroma calibrated measurement",
        shape=manifest.shape,
        radius="none" if manifest.radius is None else manifest.radius,
        view_angle=manifest.view_angle,
    )
    return xr.Dataset(
        {
            "reflection": (dims, reflection, {"long_name": "calibrated reflection value"}),
            "saturated": (dims, saturated),
            "noise_sd": ("wavelength", setup.noise_sd, {"long_name": "dark-frame noise SD in reflection units"}),
        },
        coords=coords,
        attrs=attrs,
    )


def _calibrated_lines(setup: Setup, captures: Captures, lines):
    """Reflection ``(lines, samples, W, captures)`` float32 and its saturation mask, of the
    turntable lines ``lines`` (a slice) of every capture: by the compiled kernel where it
    applies (no smoothing), else by :meth:`Setup.calibrate` one capture at a time."""
    n_captures, n_bands = len(captures.layouts), setup.wavelengths.size
    shape = (n_captures, lines.stop - lines.start) + captures.shape[1:]
    dtype = np.result_type(*{layout.dtype for layout in captures.layouts}).newbyteorder("=")
    raw = np.empty(shape, dtype)  # (captures, lines, samples, rows): each sample's rows side by side
    for j, layout in enumerate(captures.layouts):
        raw[j] = read_lines(layout, lines.start, lines.stop)
    if config.compiled() and setup.window == 1:
        shape = raw.shape[1:3] + (n_bands, n_captures)
        reflection, saturated = np.empty(shape, np.float32), np.empty(shape, bool)
        white = np.zeros(setup.counts.shape, bool) if setup.white_bands is None else setup.white_bands
        contiguous = np.ascontiguousarray
        calibration_kernels.calibrate_lines(
            raw,
            contiguous(setup.dark_mean),
            contiguous(setup.scale),
            setup.bands.starts,
            setup.bands.stops,
            contiguous(setup.counts),
            setup.ceiling,
            contiguous(white),
            reflection,
            saturated,
        )
        return reflection, saturated
    # Each capture fills a contiguous plane of a buffer (captures, lines, samples, W); the answers
    # are views with the captures last (the copy that moves them there is one pass, where writing
    # each capture with a stride of all of them is seven times slower).
    shape = raw.shape[:3] + (n_bands,)
    reflection, saturated = np.empty(shape, np.float32), np.empty(shape, bool)
    for j, counts in enumerate(raw):
        reflection[j], saturated[j] = setup.calibrate(counts)
    return np.moveaxis(reflection, 0, -1), np.moveaxis(saturated, 0, -1)


def calibrate(manifest_path, *, output=None, batch=None, progress=None) -> xr.Dataset:
    """Calibrate an acquisition folder into a measurement (SPEC §3, §9).

    Parameters
    ----------
    manifest_path : str or Path
        ``acquisition.toml`` (docs/acquisition.md).
    output : str or Path, optional
        Where to write the measurement. A ``.zarr`` is written ``batch`` turntable lines at a
        time, one line per chunk (the blocks a streamed estimate reads are whole lines, so
        it decompresses each chunk once); a ``.nc`` is assembled in memory and written at
        the end. Writes are atomic.
    batch : int, optional
        Turntable lines calibrated (and held in memory, of every capture) at once; by default
        as many as hold :data:`BATCH_BYTES` of raw counts, one at least.
    progress : callable, optional
        ``progress(done, total)``: called with the number of lines done after each batch
        and the number of lines in all.

    Returns
    -------
    xarray.Dataset
        ``reflection`` (line, pixel, wavelength, incidence), ``saturated``,
        ``noise_sd`` (wavelength), the ``normal_tilt`` coordinate (only where the
        manifest states one: an unknown tilt is not 0) and the calibration
        results (wavelength fit, ceiling) as attributes. Values are never
        clipped: highlights brighter than the white board stay above 1.
    """
    from ..io.store import atomic_write, check_writable_format, open_measurement, save_dataset

    manifest = read_manifest(manifest_path)
    if output is not None:
        check_writable_format(output, kind="measurement")
    captures = open_captures(manifest)
    setup = prepare(manifest, captures)
    lines = captures.shape[0]
    if batch is None:
        line_bytes = len(captures.layouts) * np.prod(captures.shape[1:]) * captures.layouts[0].dtype.itemsize
        batch = max(1, int(BATCH_BYTES // line_bytes))
    blocks = [slice(a, min(a + batch, lines)) for a in range(0, lines, batch)]
    streamed = output is not None and Path(output).suffix.lower() == ".zarr"
    if not streamed:
        ds = _template(manifest, setup, captures.shape)
        for block in blocks:
            ds["reflection"].values[block], ds["saturated"].values[block] = _calibrated_lines(setup, captures, block)
            if progress is not None:
                progress(block.stop - block.start, lines)
        if output is not None:
            save_dataset(ds, output)
        return ds

    template = _template(manifest, setup, captures.shape, (1,) + captures.shape[1:2] + (-1, -1))

    def write(tmp):
        import zarr
        from zarr.codecs import BloscCodec

        # Reflection values are noise in their last bits: Zstandard kept 88 % of a teacup line at
        # 0.62 s a line, LZ4 after a byte shuffle keeps 77 % at 0.11 s (and decodes in half the time)
        encoding = {"reflection": {"compressors": [BloscCodec(cname="lz4", clevel=5, shuffle="shuffle")]}}

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # consolidated metadata under Zarr 3
            template.to_zarr(tmp, compute=False, mode="w", consolidated=True, encoding=encoding)
        group = zarr.open_group(tmp, mode="r+")

        def put(block, arrays):
            group["reflection"][block], group["saturated"][block] = arrays

        # while a batch is calibrated, the one before is compressed and written
        with ThreadPoolExecutor(1) as writer:
            written = None
            for block in blocks:
                arrays = _calibrated_lines(setup, captures, block)
                if written is not None:
                    written.result()
                written = writer.submit(put, block, arrays)
                if progress is not None:
                    progress(block.stop - block.start, lines)
            if written is not None:
                written.result()

    atomic_write(output, write)  # checked above as a measurement target
    return open_measurement(output)


def calibration_lines(ds) -> list[str]:
    """What calibration found, as lines of text: the wavelength fit, the saturation ceiling
    and the share of saturated samples, then a ``note:`` for each of :func:`calibration_notes`."""
    attrs = ds.attrs
    lines = []
    if attrs.get("wavelength_fit_correlation") is not None:
        coefficients = np.atleast_1d(attrs.get("wavelength_fit_coefficients", []))
        terms = [f"{attrs['wavelength_fit_intercept']:.3f}", f"{attrs['wavelength_fit_slope']:.5f}·row"]
        terms += [f"{c:.4g}·row^{k}" for k, c in enumerate(coefficients[2:], start=2)]
        lines.append(f"wavelength fit: λ = {' + '.join(terms)} nm, C = {attrs['wavelength_fit_correlation']:.6f}")
    if "saturation_photosites" in attrs:
        low, high = np.atleast_1d(attrs["saturation_count_range"])
        ceiling = f"saturation ceiling per photosite, {low:g}–{high:g} counts"
    else:
        ceiling = f"saturation ceiling {attrs['saturation_count']:g} counts"
    lines.append(f"{ceiling} ({attrs['saturation_source']}); {float(ds['saturated'].mean()):.2%} of samples saturated")
    return lines + [f"note: {note}" for note in calibration_notes(attrs)]


def calibration_notes(attrs):
    """What calibration left out or flagged, from the measurement's attributes (docs/acquisition.md)."""
    if "saturation_photosites" in attrs:
        low, high = np.atleast_1d(attrs["saturation_count_range"])
        yield (
            f"{attrs['saturation_photosites']} of {attrs['saturation_photosites_of']} photosites (pixel, sensor row) "
            f"clip at a ceiling of their own, {low:g}–{high:g} counts; the others are taken to clip at "
            f"{attrs['saturation_count']:.6g}, the lowest less {attrs['saturation_margin']:.3g} counts "
            f"({PLATEAU_MARGIN_SD:g} dark-noise SDs)"
        )
    if "saturation_undecided" in attrs:
        yield (
            f"no saturation plateau found: the largest count, {attrs['saturation_undecided']:g}, recurs too seldom "
            f"in every photosite; the ceiling is assumed at {attrs['saturation_count']:g}. If highlights clip, "
            "set [instrument] saturation_count"
        )
    if "wavelength_fit_residuals_nm" in attrs:
        residuals = np.atleast_1d(attrs["wavelength_fit_residuals_nm"])
        centres = np.atleast_1d(attrs["wavelength_fit_filters_nm"])
        degree = {1: "line", 2: "quadratic"}.get(int(attrs["wavelength_fit_degree"]), "cubic")
        yield (
            f"filter residuals of the wavelength fit ({degree}): "
            + ", ".join(f"{c:g} nm {r:+.3f}" for c, r in zip(centres, residuals))
            + f" nm; largest {np.abs(residuals).max():.3f} nm"
        )
    if "unused_filters" in attrs:
        yield f"filters left out of the wavelength fit: {attrs['unused_filters']}"
    if "white_saturated_rows" in attrs:
        yield (
            f"the white reference reached the ceiling at {attrs['white_saturated_rows']} (pixel, sensor row) pairs; "
            "every sample calibrated with them is flagged saturated"
        )
    if "invalid_white_rows" in attrs:
        yield (
            f"{attrs['invalid_white_rows']} (pixel, sensor row) pairs have no white signal above the dark; "
            "they are left out of their bands' averages"
        )
    if "invalid_white_bands" in attrs:
        yield (
            f"{attrs['invalid_white_bands']} (pixel, band) pairs have no sensor row of usable white signal; "
            "their values are NaN, and the estimate marks those curves INVALID_INPUT"
        )
    if "bad_band_rows" in attrs:
        yield f"{attrs['bad_band_rows']} sensor rows marked bad by the headers' bbl are left out of their bands"
    if "uncovered_bands_nm" in attrs:
        bands = np.atleast_1d(attrs["uncovered_bands_nm"])
        yield f"bands no sensor row covers, dropped: {', '.join(f'{b:g}' for b in bands)} nm"
    if "dropped_bands_nm" in attrs:
        bands = np.atleast_1d(attrs["dropped_bands_nm"])
        yield f"bands without usable white signal in any pixel, dropped: {', '.join(f'{b:g}' for b in bands)} nm"
