"""The samples a full-curve fit reads, in one pass over the curves, parallel over points:
:func:`dichroma.fitting.samples.fit_samples` (its NumPy reference) compiled."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def fit_samples(values, saturated, lit, censor, out):
    """``values``, ``saturated`` (N, B, J); ``lit`` (N, 1, J) or (N, B, J); ``censor``: clipped
    samples are used (censored), else left out. Into ``out``: the values with NaN as 0, the
    values the fit reads (0 where unused), the used and the censored samples (N, B, J), each
    point's largest used |value| (N,), each band's used and censored counts (N, B) and whether
    a point's values are all finite (N,). (The caller allocates them: NumPy backs large arrays
    with huge pages, and first touching Numba's own costs several times the pass.)"""
    per_band = lit.shape[1] > 1
    for i in prange(values.shape[0]):
        _point(values[i], saturated[i], lit[i], per_band, censor, out, i)


@njit(cache=True)
def _point(values, saturated, lit, per_band, censor, out, i):
    """:func:`fit_samples` of point ``i`` (its arrays (B, J))."""
    clean, fed, use, censored, scale, band_use, band_censored, all_finite = out
    bands, n_samples = values.shape
    top = 0.0
    missing = 0
    for b in range(bands):
        lit_b = lit[b if per_band else 0]
        used, clipped = 0, 0
        for j in range(n_samples):  # bitwise logic, no branch: the loop vectorises
            y = values[b, j]
            here = math.isfinite(y)
            sat = saturated[b, j]
            u = lit_b[j] & here & (censor | ~sat)
            c = u & sat & censor
            y = y if here else 0.0
            x = y if u else 0.0
            clean[i, b, j] = y
            fed[i, b, j] = x
            use[i, b, j] = u
            censored[i, b, j] = c
            top = max(top, abs(x))
            used += np.int64(u)
            clipped += np.int64(c)
            missing += np.int64(not here)
        band_use[i, b] = used
        band_censored[i, b] = clipped
    scale[i] = top
    all_finite[i] = missing == 0
