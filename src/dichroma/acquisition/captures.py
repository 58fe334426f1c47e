"""An acquisition's captures opened and checked once (shape, counts against the bit depth), and
where the sensor clips: the manifest's ceiling, or the plateau found in the data (SPEC §3.5)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import config
from ..errors import InputError
from ..io.memory import check_memory
from ..kernels import calibration as calibration_kernels
from .envi import folder_files, read_cube, resolve_header
from .manifest import Manifest


def _check_counts(manifest: Manifest, path, top):
    """Refuse a cube whose largest count ``top`` the ADC cannot give (above
    ``2^bit_depth − 1``): a data type or byte order that does not match the file."""
    if manifest.bit_depth is not None and top > 2**manifest.bit_depth - 1:
        raise InputError(
            f"{path}: holds counts up to {float(top):g}, above 2^{manifest.bit_depth} − 1 = "
            f"{2**manifest.bit_depth - 1} of [instrument] bit_depth in {manifest.path.name}; do its 'data type' and "
            "'byte order' match the file?"
        )


#: A reference frame (dark, white, filter) is read whole, as floating point, and a few arrays of
#: its size are made from it: so many bytes per count are checked against the memory there is.
REFERENCE_BYTES_PER_COUNT = 3 * np.dtype(float).itemsize


def _check_raw(cube) -> None:
    """Refuse a cube whose header's ``reflectance scale factor`` marks it as reflectances
    already (a processed product): calibration divides raw counts by the white's."""
    if cube.scale is not None:
        raise InputError(
            f"{cube.path}: has a 'reflectance scale factor' ({cube.scale:g}), so it holds reflectances "
            "(the data divided by it), not the raw counts calibration needs; give the captures, dark and white "
            "frames as the sensor recorded them"
        )


def _counts(manifest: Manifest, path):
    """The reference cube at ``path`` (refused where, read as floating point, it would not fit
    in memory), checked by :func:`_check_counts`."""
    cube = read_cube(path)
    _check_raw(cube)
    check_memory(cube.data.size * REFERENCE_BYTES_PER_COUNT, cube.path, "the reference frame, read as floating point,")
    if manifest.bit_depth is not None:
        _check_counts(manifest, cube.path, photosite_tops(cube)[0])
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
    ignore_values: list  # each capture's header 'data ignore value', or None


#: Lines of a capture compared at once while its photosites' largest counts are counted.
SCAN_LINES = 256


def photosite_tops(cube, top=None, count=None):
    """The largest count of ``cube``, and each photosite's largest count ``top`` with how many
    samples hold it ``count`` (both (samples, rows)) over its lines and those of the cubes folded
    before (``top``, ``count``; None for the first). Only valid samples count: not NaN, and not
    at the header's ``data ignore value`` (a cube that has one floors its largest counts at 0,
    as a capture whose ignored samples read 0). One pass over the counts in blocks of
    :data:`SCAN_LINES` lines (a capture may not fit in memory), compiled unless
    :mod:`dichroma.config` selects the NumPy kernels (:func:`photosite_tops_reference`)."""
    if not config.compiled():
        largest, hits = photosite_tops_reference(cube)
        return largest.max(), *_fold_tops(largest, hits, top, count)
    dtype = cube.data.dtype.newbyteorder("=")
    has_ignore = cube.ignore_value is not None
    floor = _floor(dtype, has_ignore)
    native = dtype == cube.data.dtype
    # the kernel walks the photosites in the file's order (samples innermost in BIL), and keeps
    # top and count in that order too (views (samples, rows) of it): 15 times faster than across it
    across = native and cube.data.strides[1] < cube.data.strides[2]
    if top is None:
        shape = cube.data.shape[1:]
        top, count = np.full(shape[::-1], floor, dtype), np.zeros(shape[::-1], np.int64)
        top, count = (top.T, count.T) if across else (top.reshape(shape), count.reshape(shape))
    else:
        if np.result_type(top, dtype) != top.dtype:
            top = top.astype(np.result_type(top, dtype))
        if has_ignore:  # this cube's floor: where the cubes before stayed below 0, it starts over
            below = top < 0
            top[below], count[below] = 0, 0
    # the ignore value compared in the counts' own type, as NumPy compares them
    ignore = (dtype.type(cube.ignore_value) if dtype.kind == "f" else float(cube.ignore_value)) if has_ignore else 0
    largest = floor
    for start in range(0, cube.data.shape[0], SCAN_LINES):
        block = np.asarray(cube.data[start : start + SCAN_LINES]).astype(dtype, copy=False)
        block, tops, counts = (block.transpose(0, 2, 1), top.T, count.T) if across else (block, top, count)
        block_max = np.full(block.shape[1], floor, dtype)
        calibration_kernels.fold_tops(block, ignore, has_ignore, tops, counts, block_max)
        largest = max(largest, block_max.max())
    return largest, top, count


def _floor(dtype, has_ignore):
    """Where a photosite's largest count starts: 0 with an ignore value, else below any count."""
    if has_ignore:
        return 0
    return np.iinfo(dtype).min if dtype.kind in "iu" else -np.inf


def photosite_tops_reference(cube):
    """Each photosite's largest valid count (samples, rows) in ``cube`` and how many samples hold
    it, in NumPy: the largest per block of lines, then its occurrences (:func:`photosite_tops`)."""
    has_ignore = cube.ignore_value is not None
    floor = _floor(cube.data.dtype, has_ignore)

    def valid(block):
        ok = ~np.isnan(block) if block.dtype.kind == "f" else np.ones(block.shape, bool)
        return ok & (block != cube.ignore_value) if has_ignore else ok

    blocks = [slice(a, a + SCAN_LINES) for a in range(0, cube.data.shape[0], SCAN_LINES)]
    largest = np.full(cube.data.shape[1:], floor, cube.data.dtype)
    for rows in blocks:
        block = np.asarray(cube.data[rows])
        largest = np.maximum(largest, np.where(valid(block), block, floor).max(axis=0))
    hits = np.zeros(largest.shape, np.int64)
    for rows in blocks:
        block = np.asarray(cube.data[rows])
        hits += (valid(block) & (block == largest)).sum(axis=0)
    return largest, hits


def _fold_tops(m, hits, top, count):
    """Fold one cube's largest count per photosite ``m`` and its ``hits`` into those of the
    cubes before (``top``, ``count``; None at the first)."""
    if top is None:
        return m, hits
    return np.maximum(top, m), np.where(m > top, hits, count) + np.where(m == top, hits, 0)


def open_captures(manifest: Manifest) -> Captures:
    """Open every capture once (one scan per folder for the data files), check its shape against
    the first and its counts against the bit depth (:func:`_check_counts`)."""
    names: dict[Path, dict] = {}
    layouts, shape, first, top, count, size = [], None, "", None, None, 0
    ignore_values: list = []
    for path in manifest.captures:
        folder = resolve_header(path).parent
        if folder not in names:
            names[folder] = folder_files(folder)
        cube = read_cube(path, names[folder])
        _check_raw(cube)
        if shape is None:
            shape, first = cube.data.shape, cube.path.name
        elif cube.data.shape != shape:
            raise InputError(
                f"{cube.path}: capture is {cube.data.shape} (lines, samples, bands); "
                f"the first capture {first} is {shape}"
            )
        largest, top, count = photosite_tops(cube, top, count)
        _check_counts(manifest, cube.path, largest)
        size += cube.data.size
        layouts.append(cube.layout)
        ignore_values.append(cube.ignore_value)
    assert shape is not None  # read_manifest requires a [[capture]]
    if manifest.saturation_count != "auto":
        top = count = None
    return Captures(layouts, shape, top, count, size, ignore_values)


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
