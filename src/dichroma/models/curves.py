"""Vectorised building blocks shared by the per-curve estimators.

Every function works on arrays of curves ``(N, J)`` at once (no loop over
curves) and follows the sample-selection rules of SPEC §4.3 and §5.3.
"""

from __future__ import annotations

import numpy as np


def run_containing(mask, index):
    """The maximal contiguous run of True samples that contains ``index``.

    Parameters
    ----------
    mask : ndarray of bool, shape (N, J)
    index : ndarray of int, shape (N,)

    Returns
    -------
    ndarray of bool, shape (N, J)
        True on the run; all False where ``mask`` is False at ``index``.
    """
    n_curves, n_samples = mask.shape
    positions = np.arange(n_samples)
    index = np.asarray(index)[:, None]
    # Nearest False on each side of the index (reductions, cheaper than running accumulations).
    start = np.where(~mask & (positions < index), positions, -1).max(axis=1, keepdims=True) + 1
    stop = np.where(~mask & (positions > index), positions, n_samples).min(axis=1, keepdims=True)
    inside = np.take_along_axis(mask, index, axis=1)
    return (positions >= start) & (positions < stop) & inside


def peak_index(values, eligible):
    """Index of the peak of each curve (SPEC §4.3).

    The argmax over the ``eligible`` samples; when several share the maximum
    (a saturated plateau), the middle ``(a + b) // 2`` of the contiguous run of
    maximal samples ``a..b`` that holds the first argmax.

    Parameters
    ----------
    values : ndarray, shape (N, J)
    eligible : ndarray of bool, shape (N, J)
        Curves with no eligible sample get index 0; callers flag them.
    """
    masked = np.where(eligible, values, -np.inf)
    first = np.argmax(masked, axis=1)
    top = np.take_along_axis(masked, first[:, None], axis=1)
    at_top = eligible & (masked == top)
    index = first.copy()
    tied = np.flatnonzero(at_top.sum(axis=1) > 1)  # only plateaus need the run
    if tied.size:
        plateau = run_containing(at_top[tied], first[tied])
        positions = np.arange(values.shape[1])
        a = np.where(plateau, positions, values.shape[1]).min(axis=1)
        b = np.where(plateau, positions, -1).max(axis=1)
        index[tied] = (a + b) // 2
    return index


def line_fit(x, y, weight):
    """Weighted least-squares line ``y ≈ b0 + b1·x`` per curve, weights 0 or 1.

    Parameters
    ----------
    x, y : ndarray, shape (N, J) or broadcastable
    weight : ndarray of bool, shape (N, J)
        The samples that enter each fit.

    Returns
    -------
    b0, b1, ssd, count : ndarray, shape (N,)
        Intercept, slope, sum of squared residuals over the weighted samples
        and their number. ``b0``/``b1`` are NaN where fewer than two distinct
        ``x`` values are available.
    """
    w = weight.astype(float)
    x = np.broadcast_to(x, w.shape)
    y = np.where(weight, np.broadcast_to(y, w.shape), 0.0)
    count = w.sum(axis=1)
    safe = np.maximum(count, 1.0)
    x_mean = (w * x).sum(axis=1) / safe
    y_mean = (w * y).sum(axis=1) / safe
    dx = np.where(weight, x - x_mean[:, None], 0.0)
    dy = np.where(weight, y - y_mean[:, None], 0.0)
    sxx = (dx * dx).sum(axis=1)
    sxy = (dx * dy).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        b1 = np.where(sxx > 0, sxy / np.where(sxx > 0, sxx, 1.0), np.nan)
    b0 = y_mean - b1 * x_mean
    resid = np.where(weight, dy - b1[:, None] * dx, 0.0)
    ssd = (resid * resid).sum(axis=1)
    return b0, b1, ssd, count
