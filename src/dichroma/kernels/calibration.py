"""Compiled kernel of calibration (SPEC §3.1–3.5) without smoothing: dark subtraction,
white division, band averaging and the saturation mask of a block of turntable lines of
every capture, in one pass over the raw counts.

The NumPy reference is :meth:`dichroma.acquisition.calibration.Setup.calibrate` (one
capture at a time, the bands summed by ``np.add.reduceat``). Here each task takes one
(line, sample) through every capture, its sensor rows side by side, and writes its bands
of all captures in the measurement's order (captures last), so no temporaries are made and
no copy moves the captures into place. It releases the GIL, so that the batch before is
compressed and written meanwhile. Each band's rows are added one after the other, as
the reference adds them; tests hold the two to the same answers.
"""

from __future__ import annotations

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
    n_captures, n_lines, n_samples, _ = raw.shape
    for task in prange(n_lines * n_samples):
        line, sample = task // n_samples, task % n_samples
        for j in range(n_captures):
            for w in range(starts.size):
                total = 0.0
                hit = white_bands[sample, w]
                for r in range(starts[w], stops[w]):
                    count = raw[j, line, sample, r]
                    total += (count - dark_mean[sample, r]) * scale[sample, r]
                    hit = hit or count >= ceiling[sample, r]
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
        top = block_max[a]
        for line in range(n_lines):
            for b in range(n_b):
                value = block[line, a, b]
                if value != value or (has_ignore and value == ignore):  # NaN, or no data
                    continue
                top = max(top, value)
                if value > largest[a, b]:
                    largest[a, b] = value
                    hits[a, b] = 1
                elif value == largest[a, b]:
                    hits[a, b] += 1
        block_max[a] = top
