"""Compiled twin of the curve means behind :func:`dichroma.models.noise.curve_noise_sd`: the
mean of ``max(E, 0)`` over each curve's finite, unsaturated and lit samples, one pass over the
curves in parallel, without the boolean and float temporaries of the NumPy reference (which
stays the readable one; tests hold the two to the same answers)."""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True, error_model="numpy")
def summed_means(values, saturated, lit):
    """Mean of ``max(E, 0)`` (N, B) over the samples of ``values`` (N, B, J) that are finite,
    not ``saturated`` and ``lit`` (both (N, B, J), broadcast views allowed); 0 where a curve has
    none."""
    n_points, bands, n_samples = values.shape
    out = np.zeros((n_points, bands))
    for i in prange(n_points):
        for b in range(bands):
            total = 0.0
            count = 0
            for j in range(n_samples):
                v = values[i, b, j]
                if np.isfinite(v) and lit[i, b, j] and not saturated[i, b, j]:
                    total += max(v, 0.0)
                    count += 1
            out[i, b] = total / count if count > 0 else 0.0
    return out
