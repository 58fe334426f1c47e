"""Compiled kernels of the refractive-index grid (SPEC §6), per curve: the
closed-form SSD of every grid point, and the two intervals of n.

:func:`dichroma.li2007.refraction.profile_ssd` is the NumPy reference: four matrix
products over all curves. Here each curve visits only the samples it fits
(about a hundred of 241) and accumulates the four sums for all grid points in
one sweep of the table's rows, which the compiler vectorises along the grid;
no (curves × grid) temporaries are made besides the two results. The
intervals walk out from the minimum instead of masking the whole grid, and the
sandwich SD needs one pass over the fitted samples. The direct refits of the
grid points near the minimum repeat the NumPy line fit's arithmetic to the
last bit (its sums in NumPy's pairwise order), so that the search keeps the
exhaustive grid's answer even where the profile is flat to rounding. The NumPy functions of
:mod:`dichroma.li2007.refraction` stay the reference (:mod:`dichroma.config`);
tests hold the two to the same answers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .vecmath import pairwise_sum

#: (curve, grid point) pairs per task of the direct refits.
PAIRS = 64


@njit(parallel=True, cache=True, error_model="numpy")
def profile_ssd_curves(log_value, x, weight, table):
    """SSD and slope of the line fit of ``log_value − table[:, g]`` on ``(1, x)``
    over the weighted samples, for every curve (N, J) and grid point g: (N, G) each."""
    n, n_samples = log_value.shape
    n_grid = table.shape[1]
    ssd = np.empty((n, n_grid))
    slope = np.empty((n, n_grid))
    for i in prange(n):
        count = 0
        sx = 0.0
        sy = 0.0
        for j in range(n_samples):
            if weight[i, j]:
                count += 1
                sx += x[i, j]
                sy += log_value[i, j]
        c = max(count, 1)
        x_mean, y_mean = sx / c, sy / c
        sxx = 0.0
        syy = 0.0
        sxy = 0.0
        s_yf = np.zeros(n_grid)
        s_f = np.zeros(n_grid)
        s_ff = np.zeros(n_grid)
        s_xf = np.zeros(n_grid)
        fitted = np.empty(count, np.int64)
        k = 0
        for j in range(n_samples):
            if weight[i, j]:
                dx = x[i, j] - x_mean
                dy = log_value[i, j] - y_mean  # centred: smaller terms, less cancellation
                sxx += dx * dx
                syy += dy * dy
                sxy += dx * dy
                fitted[k] = j
                k += 1
        # four samples per sweep of the accumulators: a quarter of their loads and stores
        k = 0
        while k + 4 <= count:
            j1, j2, j3, j4 = fitted[k], fitted[k + 1], fitted[k + 2], fitted[k + 3]
            dx1, dx2, dx3, dx4 = x[i, j1] - x_mean, x[i, j2] - x_mean, x[i, j3] - x_mean, x[i, j4] - x_mean
            dy1, dy2 = log_value[i, j1] - y_mean, log_value[i, j2] - y_mean
            dy3, dy4 = log_value[i, j3] - y_mean, log_value[i, j4] - y_mean
            row1, row2, row3, row4 = table[j1], table[j2], table[j3], table[j4]
            for g in range(n_grid):
                f1, f2, f3, f4 = row1[g], row2[g], row3[g], row4[g]
                s_yf[g] += (dy1 * f1 + dy2 * f2) + (dy3 * f3 + dy4 * f4)
                s_f[g] += (f1 + f2) + (f3 + f4)
                s_ff[g] += (f1 * f1 + f2 * f2) + (f3 * f3 + f4 * f4)
                s_xf[g] += (dx1 * f1 + dx2 * f2) + (dx3 * f3 + dx4 * f4)
            k += 4
        for rest in range(k, count):
            j = fitted[rest]
            dx, dy = x[i, j] - x_mean, log_value[i, j] - y_mean
            row = table[j]
            for g in range(n_grid):
                f = row[g]
                s_yf[g] += dy * f
                s_f[g] += f
                s_ff[g] += f * f
                s_xf[g] += dx * f
        sxx = max(sxx, 2.2250738585072014e-308)
        for g in range(n_grid):
            sum_v2 = syy - 2.0 * s_yf[g] + s_ff[g]
            sum_xv = sxy - s_xf[g]
            ssd[i, g] = sum_v2 - s_f[g] * s_f[g] / c - sum_xv * sum_xv / sxx
            slope[i, g] = sum_xv / sxx
    return ssd, slope


@njit(parallel=True, cache=True, error_model="numpy")
def profile_bounds_curves(ssd, best, count, chi2, floor):
    """Grid positions (low, high) of the profile interval around ``best`` per curve,
    as :func:`dichroma.li2007.refraction._profile_interval`: the run of grid points whose SSD stays
    within ``lowest + chi2·max(lowest/(count − 3), floor²)`` (or 1e-12 of the largest finite SSD)."""
    n, n_grid = ssd.shape
    low = np.empty(n, np.int64)
    high = np.empty(n, np.int64)
    for i in prange(n):
        b = best[i]
        lowest = max(ssd[i, b], 0.0)
        variance = max(lowest / max(count[i] - 3, 1), floor * floor)
        finite_max = 0.0
        for g in range(n_grid):
            v = ssd[i, g]
            if abs(v) < np.inf:
                finite_max = max(finite_max, abs(v))
        limit = max(lowest + chi2 * variance, lowest + 1e-12 * finite_max)
        a = b
        while a > 0 and ssd[i, a - 1] <= limit:
            a -= 1
        c = b
        while c < n_grid - 1 and ssd[i, c + 1] <= limit:
            c += 1
        low[i], high[i] = a, c
    return low, high


@njit(parallel=True, cache=True, error_model="numpy")
def robust_sd_curves(log_value, x, weight, by_index, best, step, floor, singular):
    """The sandwich SD of n̂ per curve, as :func:`dichroma.li2007.refraction._robust_interval`
    computes it (NaN where the information matrix is singular: the determinant of
    its correlation matrix at most ``singular``); ``by_index`` is log F (G, J)."""
    n, n_samples = log_value.shape
    n_grid = by_index.shape[0]
    sd = np.full(n, np.nan)
    for i in prange(n):
        b = best[i]
        up, down = min(b + 1, n_grid - 1), max(b - 1, 0)
        scale = 1.0 / ((up - down) * step)
        # the line fit of log Es − log F(n̂) on α² (curves.line_fit)
        count = 0
        sx = 0.0
        sv = 0.0
        for j in range(n_samples):
            if weight[i, j]:
                count += 1
                sx += x[i, j]
                sv += log_value[i, j] - by_index[b, j]
        c = max(count, 1)
        x_mean, v_mean = sx / c, sv / c
        sxx = 0.0
        sxy = 0.0
        for j in range(n_samples):
            if weight[i, j]:
                dx = x[i, j] - x_mean
                sxx += dx * dx
                sxy += dx * (log_value[i, j] - by_index[b, j] - v_mean)
        b1 = sxy / sxx if sxx > 0 else np.nan
        b0 = v_mean - b1 * x_mean
        # A = Σ JJᵀ and B = Σ (r² + floor²) JJᵀ with J = (1, α², ∂ log F/∂n)
        a00 = a01 = a02 = a11 = a12 = a22 = 0.0
        q00 = q01 = q02 = q11 = q12 = q22 = 0.0
        for j in range(n_samples):
            if weight[i, j]:
                xj = x[i, j]
                s = (by_index[up, j] - by_index[down, j]) * scale
                r = log_value[i, j] - by_index[b, j] - b0 - b1 * xj
                q = r * r + floor * floor
                a00 += 1.0
                a01 += xj
                a02 += s
                a11 += xj * xj
                a12 += xj * s
                a22 += s * s
                q00 += q
                q01 += q * xj
                q02 += q * s
                q11 += q * xj * xj
                q12 += q * xj * s
                q22 += q * s * s
        # the row of A⁻¹ for ∂ log F/∂n, by cofactors (A is symmetric)
        c0 = a01 * a12 - a11 * a02
        c1 = -(a00 * a12 - a01 * a02)
        c2 = a00 * a11 - a01 * a01
        det = a02 * c0 + a12 * c1 + a22 * c2
        if det > singular * a00 * a11 * a22:
            u0, u1, u2 = c0 / det, c1 / det, c2 / det
            var = (
                u0 * (q00 * u0 + q01 * u1 + q02 * u2)
                + u1 * (q01 * u0 + q11 * u1 + q12 * u2)
                + u2 * (q02 * u0 + q12 * u1 + q22 * u2)
            )
            sd[i] = math.sqrt(max(var, 0.0))
    return sd


@njit(parallel=True, cache=True, error_model="numpy")
def direct_ssd_pairs(log_value, x, weight, log_f, rows, cols):
    """:func:`dichroma.li2007.refraction.direct_ssd` of the pairs (curve ``rows[k]``,
    grid point ``cols[k]``), bit for bit: the line fit of
    ``log_value − log_f[col]`` on ``(1, x)`` over the weighted samples, computed
    in the order of :func:`dichroma.models.curves.line_fit`; +inf where the slope is
    not negative."""
    n_pairs = rows.size
    J = log_value.shape[1]
    out = np.empty(n_pairs)
    for task in prange((n_pairs + PAIRS - 1) // PAIRS):
        w = np.empty(J)
        y = np.empty(J)
        term = np.empty(J)
        dx = np.empty(J)
        dy = np.empty(J)
        for k in range(task * PAIRS, min(n_pairs, (task + 1) * PAIRS)):
            r, c = rows[k], cols[k]
            for j in range(J):
                w[j] = 1.0 if weight[r, j] else 0.0
                y[j] = log_value[r, j] - log_f[c, j] if weight[r, j] else 0.0
            count = pairwise_sum(w)
            safe = max(count, 1.0)
            for j in range(J):
                term[j] = w[j] * x[r, j]
            x_mean = pairwise_sum(term) / safe
            for j in range(J):
                term[j] = w[j] * y[j]
            y_mean = pairwise_sum(term) / safe
            for j in range(J):
                dx[j] = x[r, j] - x_mean if weight[r, j] else 0.0
                dy[j] = y[j] - y_mean if weight[r, j] else 0.0
            for j in range(J):
                term[j] = dx[j] * dx[j]
            sxx = pairwise_sum(term)
            for j in range(J):
                term[j] = dx[j] * dy[j]
            sxy = pairwise_sum(term)
            slope = sxy / sxx if sxx > 0 else np.nan
            for j in range(J):
                resid = dy[j] - slope * dx[j] if weight[r, j] else 0.0
                term[j] = resid * resid
            ssd = pairwise_sum(term)
            out[k] = ssd if slope < 0 else np.inf
    return out
