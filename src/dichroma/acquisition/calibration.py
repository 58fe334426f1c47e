"""From raw spectrograph captures to a calibrated measurement (SPEC §3;
dissertation Sec. 4.2).

Kernels (pure NumPy on frames ``(lines, samples, rows)``): dark statistics,
white-reference division, smoothing and
binning onto the output grid, and the saturation mask (the row → wavelength map is in
:mod:`.wavelengths`, the captures and their ceiling in :mod:`.captures`). :func:`calibrate` runs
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
from ..io.memory import check_memory
from ..io.tables import read_spectrum
from ..kernels import calibration as calibration_kernels
from ..models.geometry import cos_deg
from .captures import Captures, _auto_ceiling, _counts, _fixed_ceiling, open_captures
from .envi import read_cube, read_lines
from .manifest import Manifest, read_manifest
from .references import dark_statistics, reference_level_variances, reflection_scale, shot_noise_slope
from .wavelengths import _row_wavelengths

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
#: What the reference levels' standard errors are (docs/acquisition.md, calibration step 2).
DARK_LEVEL = "relative SD of the dark mean: each value of the pixel and band errs by u·(E − white_reflection)"
WHITE_LEVEL = "relative SD of the white mean: each value of the pixel and band errs by −v·E"


# ---------------------------------------------------------------- kernels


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
    out = band_flags(np.asarray(raw) >= ceiling, window, bands)
    return out if white_bands is None else out | white_bands


def band_flags(hit, window, bands):
    """Which bands ``(..., W)`` hold a flagged raw count ``hit`` ``(..., rows)``, the smoothing
    ``window`` spreading each over the rows it reaches."""
    if window > 1:
        hit = maximum_filter1d(hit.view(np.uint8), window, axis=-1, mode="nearest").view(bool)
    out = np.zeros(hit.shape[:-1] + bands.starts.shape, bool)
    reached = hit.any(axis=-1)  # few spectra hold a flag: the bands of those alone
    if reached.any():
        out[reached] = bands.any(hit[reached])
    return out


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
    noise_gain: np.ndarray | None = None  # (samples, W): shot-noise variance per unit reflection
    dark_level_sd: np.ndarray | None = None  # (samples, W): relative SD of the dark mean's error
    white_level_sd: np.ndarray | None = None  # (samples, W): relative SD of the white mean's error
    white_reflection: np.ndarray | None = None  # (W,): the white's reflection value, ρw·cos θw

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
    darks, references = [], []
    for path in manifest.dark:
        cube = _counts(manifest, path)
        if cube.data.shape[1:] != shape[1:]:
            raise InputError(
                f"{cube.path}: dark frame is {cube.data.shape[1:]} (samples, bands), but the first "
                f"capture {first.path.name} is {shape[1:]}"
            )
        darks.append(cube.data)
        references.append(cube)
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
    # a photosite at a header's data ignore value in a dark or white frame has no reference: left out
    ignored = np.zeros(shape[1:], bool)
    for cube in [*references, white]:
        if cube.ignore_value is not None:
            ignored |= (np.asarray(cube.data) == cube.ignore_value).any(axis=0)
    if ignored.any():
        attrs["ignored_reference_photosites"] = int(ignored.sum())
    if any(value is not None for value in captures.ignore_values):
        attrs["data_ignore_values"] = sorted({float(v) for v in captures.ignore_values if v is not None})
    bad_rows = bad_rows | ignored  # (samples, rows) from here on
    white_ok = (white_signal > floor) & ~bad_rows
    rows_nm = _row_wavelengths(manifest, first, dark_mean, dark_sd, white_signal, white_ok, attrs)

    grid = manifest.output_grid()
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
    k = shot_noise_slope(white.data, dark_mean, dark_sd, valid & ~white_hit)
    noise_gain = None
    if k is None:
        attrs["noise_gain_source"] = "none"
    else:
        attrs.update(noise_gain_counts=k, noise_gain_source="white frames (photon transfer)")
        with np.errstate(invalid="ignore", divide="ignore"):  # a pixel without rows in a band: no data there
            noise_gain = np.where(counts > 0, k * bands.sum(scale) / counts**2, 0.0)  # (samples, W), SPEC §3 units
    # The dark and white means every value of a photosite is offset and divided by: their errors,
    # common to all its lines and light positions, per band (what pooling many points meets)
    if white.data.shape[0] == 1:
        attrs["white_level_source"] = "dark frames alone (a single white line: a lower bound)"
    var_dark, var_white = reference_level_variances(dark_sd, sum(len(d) for d in darks), white.data, white_signal, k)
    with np.errstate(invalid="ignore", divide="ignore"):
        level_sd = [
            np.where(counts > 0, np.sqrt(bands.sum(np.where(valid, v, 0.0))) / counts, 0.0)
            for v in (var_dark, var_white)
        ]
        white_reflection = bands.sum(np.where(valid, rho * cos_deg(manifest.white_light), 0.0)) / counts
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
        noise_gain,
        level_sd[0],
        level_sd[1],
        np.nanmedian(white_reflection, axis=0),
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
    ds = xr.Dataset(
        {
            "reflection": (dims, reflection, {"long_name": "calibrated reflection value"}),
            "saturated": (dims, saturated),
            "noise_sd": ("wavelength", setup.noise_sd, {"long_name": "dark-frame noise SD in reflection units"}),
        },
        coords=coords,
        attrs=attrs,
    )
    if setup.noise_gain is not None:
        ds["noise_gain"] = (
            ("pixel", "wavelength"),
            setup.noise_gain,
            {"long_name": "shot-noise variance per unit reflection: var(E) = noise_sd² + noise_gain·E"},
        )
    if setup.dark_level_sd is not None:
        ds["dark_level_sd"] = (("pixel", "wavelength"), setup.dark_level_sd, {"long_name": DARK_LEVEL})
        ds["white_level_sd"] = (("pixel", "wavelength"), setup.white_level_sd, {"long_name": WHITE_LEVEL})
        ds["white_reflection"] = (
            "wavelength",
            setup.white_reflection,
            {"long_name": "calibrated reflection value of the white reference, ρw·cos θw"},
        )
    return ds


class _Buffers:
    """The memory a calibration reuses from one batch of lines to the next: the raw counts, a
    file read's, and ``pairs`` pairs of outputs (two where a writer holds one pair while the next
    is made). Arrays made afresh for each batch cost the kernel a page fault per page they touch."""

    def __init__(self, pairs=1):
        self._arrays: dict = {}
        self._pairs, self._turn = pairs, 0

    def get(self, key, shape, dtype):
        """The array kept under ``key``, made anew where its shape or type changed."""
        array = self._arrays.get(key)
        if array is None or array.shape != shape or array.dtype != dtype:
            array = self._arrays[key] = np.empty(shape, dtype)
        return array

    def outputs(self, shape):
        """Reflection (float32) and saturation mask (bool) of ``shape``, the next pair in turn."""
        self._turn = (self._turn + 1) % self._pairs
        return self.get(("reflection", self._turn), shape, np.float32), self.get(("saturated", self._turn), shape, bool)


def _calibrated_lines(setup: Setup, captures: Captures, lines, buffers=None):
    """Reflection ``(lines, samples, W, captures)`` float32 and its saturation mask, of the
    turntable lines ``lines`` (a slice) of every capture: by the compiled kernel where it
    applies (no smoothing), else by :meth:`Setup.calibrate` one capture at a time. With
    ``buffers`` (:class:`_Buffers`) the raw counts and the compiled kernel's answers are
    read and written into memory kept from the batch before."""
    buffers = _Buffers() if buffers is None else buffers
    n_captures, n_bands = len(captures.layouts), setup.wavelengths.size
    shape = (n_captures, lines.stop - lines.start) + captures.shape[1:]
    dtype = np.result_type(*{layout.dtype for layout in captures.layouts}).newbyteorder("=")
    raw = buffers.get("raw", shape, dtype)  # (captures, lines, samples, rows): each sample's rows side by side
    for j, layout in enumerate(captures.layouts):
        read = buffers.get(("read", layout.dtype), (int(np.prod(shape[1:])),), layout.dtype)
        raw[j] = read_lines(layout, lines.start, lines.stop, read)
    if config.compiled() and setup.window == 1:
        reflection, saturated = buffers.outputs(raw.shape[1:3] + (n_bands, n_captures))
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
        return _without_ignored(setup, captures, raw, reflection, saturated)
    # Each capture fills a contiguous plane of a buffer (captures, lines, samples, W); the answers
    # are views with the captures last (the copy that moves them there is one pass, where writing
    # each capture with a stride of all of them is seven times slower).
    shape = raw.shape[:3] + (n_bands,)
    reflection, saturated = np.empty(shape, np.float32), np.empty(shape, bool)
    for j, counts in enumerate(raw):
        reflection[j], saturated[j] = setup.calibrate(counts)
    return _without_ignored(setup, captures, raw, np.moveaxis(reflection, 0, -1), np.moveaxis(saturated, 0, -1))


def _without_ignored(setup: Setup, captures: Captures, raw, reflection, saturated):
    """``reflection`` NaN (and not ``saturated``) in each band that a raw count at its
    capture's ``data ignore value`` went into: the header says those samples hold no data."""
    for j, value in enumerate(captures.ignore_values):
        if value is not None:
            held = band_flags(raw[j] == value, setup.window, setup.bands)  # (lines, samples, W)
            reflection[..., j][held], saturated[..., j][held] = np.nan, False
    return reflection, saturated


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
    if output is None or Path(output).suffix.lower() != ".zarr":
        _check_measurement_memory(manifest)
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
        buffers = _Buffers()
        for block in blocks:
            ds["reflection"].values[block], ds["saturated"].values[block] = _calibrated_lines(
                setup, captures, block, buffers
            )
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

        with warnings.catch_warnings():  # in this thread: the filters are the process's
            warnings.simplefilter("ignore")  # consolidated metadata under Zarr 3
            template.to_zarr(tmp, compute=False, mode="w", consolidated=True, encoding=encoding)
        group = zarr.open_group(tmp, mode="r+")

        def put(block, arrays):
            group["reflection"][block], group["saturated"][block] = arrays

        # while a batch is calibrated, the one before is compressed and written
        buffers = _Buffers(pairs=2)
        with ThreadPoolExecutor(1) as writer:
            written = None
            for block in blocks:
                arrays = _calibrated_lines(setup, captures, block, buffers)
                if written is not None:
                    written.result()
                written = writer.submit(put, block, arrays)
                if progress is not None:
                    progress(block.stop - block.start, lines)
            if written is not None:
                written.result()

    atomic_write(output, write)  # checked above as a measurement target
    return open_measurement(output)


def _check_measurement_memory(manifest: Manifest) -> None:
    """Refuse a measurement held in memory that would not fit, from the first capture's header
    (before any capture is read): ``reflection`` (float32) and ``saturated`` (bool) per
    line × pixel × band × light."""
    lines, samples, _rows = read_cube(manifest.captures[0]).data.shape
    values = lines * samples * manifest.output_grid().size * manifest.light_positions.size
    check_memory(
        values * (np.dtype(np.float32).itemsize + 1),
        manifest.captures[0],
        f"the calibrated measurement of {lines} lines × {samples} pixels, held in memory,",
        "write it to a .zarr store (-o NAME.zarr), which is calibrated and written line block by line block",
    )
