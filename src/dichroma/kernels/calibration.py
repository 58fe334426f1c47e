"""Compiled kernel of calibration (SPEC §3.1–3.5) without smoothing: dark subtraction,
white division, band averaging and the saturation mask of a block of turntable lines of
every capture, in one pass over the raw counts.

The NumPy reference is :meth:`dichroma.acquisition.calibration.Setup.calibrate` (one
capture at a time, the bands summed by ``np.add.reduceat``). Here each task takes one
(line, sample) through every capture: it calibrates all sensor rows of a capture in one
vectorised loop, then sums them into bands, and writes the bands of all captures in the
measurement's order (captures last), so no copy moves the captures into place. It releases
the GIL, so that the batch before is compressed and written meanwhile. Each band's rows are
added one after the other, as the reference adds them; tests hold the two to the same answers.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True, nogil=True, error_model="numpy")  # the batch before is written meanwhile
def calibrate_lines(raw, dark_mean, scale, starts, stops, counts, ceiling, white_bands, reflection, saturated):
    """Calibrate raw counts ``raw`` (captures, lines, samples, rows) into ``reflection`` and
    ``saturated`` (lines, samples, W, captures).

    ``dark_mean`` and ``scale`` (samples, rows): the dark level and the white division's
    factor, 0 at rows without white signal; ``starts``, ``stops`` (W,): each band's rows;
    ``counts`` (samples, W): its rows with white signal (a band without any gets NaN);
    ``white_bands`` (samples, W): bands that the white reference saturates; ``ceiling``
    (samples, rows): the count at which each photosite clips.
    """
    n_captures, n_lines, n_samples, n_rows = raw.shape
    for task in prange(n_lines * n_samples):
        line, sample = task // n_samples, task % n_samples
        values, hits = np.empty(n_rows), np.empty(n_rows, np.bool_)  # one capture's rows
        dark, factor, top = dark_mean[sample], scale[sample], ceiling[sample]
        for j in range(n_captures):
            row_counts = raw[j, line, sample]
            for r in range(n_rows):  # every row at once: a loop the compiler vectorises
                count = row_counts[r]
                values[r] = (count - dark[r]) * factor[r]
                hits[r] = count >= top[r]
            for w in range(starts.size):
                total, hit = 0.0, white_bands[sample, w]
                for r in range(starts[w], stops[w]):
                    total += values[r]
                    hit |= hits[r]
                reflection[line, sample, w, j] = total / counts[sample, w]
                saturated[line, sample, w, j] = hit


@njit(parallel=True, cache=True, nogil=True)
def fold_tops(block, ignore, has_ignore, largest, hits, block_max):
    """Fold the counts ``block`` (lines, A, B) into each photosite's largest count ``largest``
    and how many samples hold it ``hits`` (A, B), and each ``a``'s largest count into
    ``block_max`` (A,), in one pass; NaN, and with ``has_ignore`` a count equal to ``ignore``, are left
    out. (A, B) are (samples, rows) or (rows, samples), whichever has ``B`` contiguous. The
    NumPy reference is :func:`dichroma.acquisition.captures.photosite_tops_reference`."""
    n_lines, n_a, n_b = block.shape
    for a in prange(n_a):
        top, big, many = block_max[a], largest[a], hits[a]
        for line in range(n_lines):
            values = block[line, a]
            if has_ignore or values.dtype.kind == "f":  # samples to leave out: NaN, or no data
                for b in range(n_b):
                    value, old = values[b], big[b]
                    ok = value == value and not (has_ignore and value == ignore)
                    above = ok and value > old
                    top = max(top, value) if ok else top
                    big[b] = value if above else old
                    many[b] = 1 if above else many[b] + (ok and value == old)
            else:  # every sample counts: branch-free loops that vectorise
                for b in range(n_b):
                    value, old = values[b], big[b]
                    big[b] = max(old, value)
                    many[b] = 1 if value > old else many[b] + (value == old)
                for b in range(n_b):
                    top = max(top, values[b])
        block_max[a] = top
