"""Compiled kernels of the refractive-index grid (SPEC §6), per curve: the
closed-form SSD of every grid point, and the two intervals of n.

:func:`dichroma.li2007.refraction.profile_ssd` is the NumPy reference: four matrix
products over all curves. Here each curve visits only the samples it fits
(about a hundred of 241): the one sum that involves its values sweeps the table's
rows, four curves of a tilt at a time (:func:`value_sums`; the compiler vectorises it
along the grid), and the three that do not come from running sums over the samples
(:func:`prefix_sums`), one difference per run of fitted samples. The intervals walk
out from the minimum instead of masking the whole grid, and the sandwich SD needs one
pass over the fitted samples. The direct refits
of the grid points near the minimum repeat the NumPy line fit's arithmetic to the
last bit (its sums in NumPy's pairwise order, over the lobe's span), so that the
search keeps the exhaustive grid's answer even where the profile is flat to
rounding. The per-curve functions serve the parallel kernels here, which take the
curves of one tilt, and :mod:`dichroma.kernels.fresnel`. The NumPy functions of
:mod:`dichroma.li2007.refraction` stay the reference (:mod:`dichroma.config`);
tests hold the two to the same answers.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from .separation import _JIT
from .vecmath import pairwise_sum_span, span8

#: (curve, grid point) pairs per task of the direct refits.
PAIRS = 64
#: Curves of one tilt whose sums over the table are taken in one sweep (:func:`value_sums`).
BLOCK = 4
#: Unweighted samples between two weighted ones that the closed form subtracts one by one
#: rather than start a new run of prefix sums.
GAP = 2


@njit(**_JIT)
def _mean(values, weight, lo, hi):
    """The count of weighted samples of one curve in ``lo ≤ j < hi`` and the mean of
    ``values`` over them (0 without any)."""
    count = 0
    total = 0.0
    for j in range(lo, hi):
        if weight[j]:
            count += 1
            total += values[j]
    return count, total / max(count, 1)


@njit(**_JIT)
def value_sums(log_value, weight, curves, table, rows_of, out, dy):
    """``Σ dy·f`` over the weighted samples, for every grid point, of up to :data:`BLOCK`
    curves ``curves`` of one tilt (``dy`` a curve's value less its mean, ``f`` at sample j
    the row ``rows_of[j]`` of ``table`` (·, G)), into ``out[k]`` for the k-th (``out`` (BLOCK, G); the rows past the
    curves are scratch): the one sum of the closed form (:func:`profile_curve`) that
    involves the values. The curves sweep the table together, each row read once for all of
    them, so a block costs little more than one curve: the sweep is bound by reading the
    table. The rows are taken four at a time, in the groups of four consecutive samples that
    hold a weighted one of some curve; a curve's ``dy`` is 0 at the others, whose terms are
    exact zeros (every entry of the table is finite), so each curve's sums are the same, to
    the bit, whatever curves share its block. ``dy`` (BLOCK, J + 3) is scratch."""
    n_curves = curves.size
    n_samples, n_grid = rows_of.size, table.shape[1]
    dy[:] = 0.0
    for k in range(n_curves):
        i = curves[k]
        lo, hi = weighted_span(weight[i])
        _, y_mean = _mean(log_value[i], weight[i], lo, hi)
        for j in range(lo, hi):
            if weight[i, j]:
                dy[k, j] = log_value[i, j] - y_mean  # centred: smaller terms, less cancellation
    out[:] = 0.0
    s0, s1, s2, s3 = out[0], out[1], out[2], out[3]
    last = n_samples - 1
    for j in range(0, n_samples, 4):
        used = False
        for k in range(n_curves):
            used = used or dy[k, j] != 0.0 or dy[k, j + 1] != 0.0 or dy[k, j + 2] != 0.0 or dy[k, j + 3] != 0.0
        if not used:
            continue
        row1, row2 = table[rows_of[j]], table[rows_of[min(j + 1, last)]]  # past the last sample dy is 0
        row3, row4 = table[rows_of[min(j + 2, last)]], table[rows_of[min(j + 3, last)]]
        a1, a2, a3, a4 = dy[0, j], dy[0, j + 1], dy[0, j + 2], dy[0, j + 3]
        b1, b2, b3, b4 = dy[1, j], dy[1, j + 1], dy[1, j + 2], dy[1, j + 3]
        c1, c2, c3, c4 = dy[2, j], dy[2, j + 1], dy[2, j + 2], dy[2, j + 3]
        d1, d2, d3, d4 = dy[3, j], dy[3, j + 1], dy[3, j + 2], dy[3, j + 3]
        if n_curves == 1:
            for g in range(n_grid):
                s0[g] += (a1 * row1[g] + a2 * row2[g]) + (a3 * row3[g] + a4 * row4[g])
            continue
        for g in range(n_grid):
            f1, f2, f3, f4 = row1[g], row2[g], row3[g], row4[g]
            s0[g] += (a1 * f1 + a2 * f2) + (a3 * f3 + a4 * f4)
            s1[g] += (b1 * f1 + b2 * f2) + (b3 * f3 + b4 * f4)
            s2[g] += (c1 * f1 + c2 * f2) + (c3 * f3 + c4 * f4)
            s3[g] += (d1 * f1 + d2 * f2) + (d3 * f3 + d4 * f4)


@njit(**_JIT)
def profile_curve(log_value, x, weight, lo, hi, table, rows_of, prefix, fitted, sums, ssd, slope):
    """SSD and slope of the line fit of ``log_value − f`` on ``(1, x)`` over the weighted
    samples of one curve (J,), all in ``lo ≤ j < hi`` (:func:`weighted_span`), for every grid
    point g, into ``ssd`` and ``slope`` (G,); ``f`` at sample j is ``table[rows_of[j], g]``.

    ``sums[0]`` (G,) holds the curve's ``Σ dy·f`` (:func:`value_sums`). ``prefix``
    (J + 1, 3, G) holds the running sums of ``f``, ``f²`` and ``x·f`` over the samples
    (``f`` = ``table``'s row, ``x`` the tilt's α²): the other sums come from them, one
    difference per run of weighted samples. ``fitted`` (J,) and ``sums[1:]`` (3, G) are
    scratch."""
    n_grid = table.shape[1]
    count, x_mean = _mean(x, weight, lo, hi)
    _, y_mean = _mean(log_value, weight, lo, hi)
    c = max(count, 1)
    sxx = 0.0
    syy = 0.0
    sxy = 0.0
    s_yf, s_f, s_ff, s_xf = sums[0], sums[1], sums[2], sums[3]
    for g in range(n_grid):
        s_f[g] = 0.0
        s_ff[g] = 0.0
        s_xf[g] = 0.0
    k = 0
    for j in range(lo, hi):
        if weight[j]:
            dx = x[j] - x_mean
            dy = log_value[j] - y_mean
            sxx += dx * dx
            syy += dy * dy
            sxy += dx * dy
            fitted[k] = j
            k += 1
    # the runs of weighted samples, a gap of up to GAP samples inside a run taken out
    # sample by sample (a table row is a sixth of the two prefix rows of a new run)
    k = 0
    while k < count:
        first = fitted[k]
        while k + 1 < count and fitted[k + 1] - fitted[k] <= GAP + 1:
            for j in range(fitted[k] + 1, fitted[k + 1]):
                row, xj = table[rows_of[j]], x[j]
                for g in range(n_grid):
                    f = row[g]
                    s_f[g] -= f
                    s_ff[g] -= f * f
                    s_xf[g] -= xj * f
            k += 1
        low, high = prefix[first], prefix[fitted[k] + 1]
        for g in range(n_grid):
            s_f[g] += high[0, g] - low[0, g]
            s_ff[g] += high[1, g] - low[1, g]
            s_xf[g] += high[2, g] - low[2, g]
        k += 1
    inv_c = 1.0 / c
    inv_sxx = 1.0 / max(sxx, 2.2250738585072014e-308)
    for g in range(n_grid):
        sum_v2 = syy - 2.0 * s_yf[g] + s_ff[g]
        sum_xv = sxy - (s_xf[g] - x_mean * s_f[g])
        ssd[g] = sum_v2 - s_f[g] * s_f[g] * inv_c - sum_xv * sum_xv * inv_sxx
        slope[g] = sum_xv * inv_sxx


@njit(**_JIT)
def prefix_sums(table, x):
    """Running sums over the samples of ``f``, ``f²`` and ``x·f`` (``f`` the rows of
    ``table`` (J, G), ``x`` (J,)): (J + 1, 3, G), for :func:`profile_curve`, which takes the
    sums over a run of samples ``a ≤ j < b`` as the difference of rows b and a
    (:func:`prefix_sums_into`)."""
    out = np.empty((table.shape[0] + 1, 3, table.shape[1]))
    prefix_sums_into(table, np.arange(table.shape[0]), x, out)
    return out


@njit(nogil=True, **_JIT)  # the tables of a batch of tilts are made in threads
def prefix_sums_into(table, rows_of, x, out):
    """:func:`prefix_sums` of the table whose row j is ``table[rows_of[j]]`` into ``out``
    (J + 1, 3, G).

    Row j is the sum over the samples from the one of smallest ``x`` (the lobe's centre,
    α = 0) up to j (negated below it), compensated (Neumaier): the rows a lobe reads then
    hold sums over the lobe's own neighbourhood, where ``f`` and ``x`` are small, so the
    differences err no more than the direct sums would (sums from sample 0 carry the large
    terms of grazing light, and their rounding moved a flat profile's minimum)."""
    n_samples, n_grid = rows_of.size, table.shape[1]
    pivot = np.argmin(x)
    out[pivot] = 0.0  # the one row the two directions below do not write
    total, carry = np.empty((3, n_grid)), np.empty((3, n_grid))
    # each sum runs over the samples in turn; the grid, innermost, walks the table's rows
    for direction in (1, -1):
        total[:] = 0.0
        carry[:] = 0.0
        j = pivot if direction == 1 else pivot - 1
        while 0 <= j < n_samples:
            row, f_row = j + 1 if direction == 1 else j, table[rows_of[j]]
            for k in range(3):
                for g in range(n_grid):
                    f = f_row[g]
                    term = f if k == 0 else (f * f if k == 1 else x[j] * f)
                    before = total[k, g]
                    t = before + term
                    carry[k, g] += (before - t) + term if abs(before) >= abs(term) else (term - t) + before
                    total[k, g] = t
                    out[row, k, g] = t + carry[k, g] if direction == 1 else -(t + carry[k, g])
            j += direction
    return out


@njit(parallel=True, **_JIT)
def profile_ssd_curves(log_value, x, weight, table, prefix):
    """:func:`profile_curve` of every curve (N, J) of one tilt: SSD and slope, (N, G) each."""
    n, n_samples = log_value.shape
    n_grid = table.shape[1]
    ssd = np.empty((n, n_grid))
    slope = np.empty((n, n_grid))
    rows_of = np.arange(n_samples)
    for block in prange((n + BLOCK - 1) // BLOCK):
        sums = np.empty((BLOCK, 4, n_grid))
        values = np.empty((BLOCK, n_grid))
        dy = np.empty((BLOCK, n_samples + 3))
        fitted = np.empty(n_samples, np.int64)
        curves = np.arange(block * BLOCK, min(n, (block + 1) * BLOCK))
        value_sums(log_value, weight, curves, table, rows_of, values, dy)
        for k in range(curves.size):
            i = curves[k]
            sums[k, 0] = values[k]
            lo, hi = weighted_span(weight[i])
            profile_curve(
                log_value[i], x[i], weight[i], lo, hi, table, rows_of, prefix, fitted, sums[k], ssd[i], slope[i]
            )
    return ssd, slope


@njit(**_JIT)
def finite_max(ssd):
    """The largest finite ``|ssd|`` (0 if none)."""
    top = 0.0
    for g in range(ssd.size):
        v = abs(ssd[g])
        top = max(top, v if v < np.inf else 0.0)
    return top


@njit(**_JIT)
def mask_failed(ssd, slope):
    """``ssd`` set to +inf where ``slope`` is not negative (the fit fails there); returns
    :func:`finite_max` of the result."""
    top = 0.0
    for g in range(ssd.size):
        v = ssd[g] if slope[g] < 0 else np.inf
        ssd[g] = v
        top = max(top, abs(v) if abs(v) < np.inf else 0.0)
    return top


@njit(**_JIT)
def profile_bounds(ssd, b, count, chi2, floor, ssd_max):
    """Grid positions (low, high) of the profile interval around ``b`` of one curve's SSD
    (G,), as :func:`dichroma.li2007.refraction._profile_interval`: the run of grid points
    whose SSD stays within ``lowest + chi2·max(lowest/(count − 3), floor²)`` (or 1e-12 of
    the largest finite SSD, ``ssd_max``)."""
    n_grid = ssd.size
    lowest = max(ssd[b], 0.0)
    variance = max(lowest / max(count - 3, 1), floor * floor)
    finite_max = ssd_max
    limit = max(lowest + chi2 * variance, lowest + 1e-12 * finite_max)
    a = b
    while a > 0 and ssd[a - 1] <= limit:
        a -= 1
    c = b
    while c < n_grid - 1 and ssd[c + 1] <= limit:
        c += 1
    return a, c


@njit(parallel=True, **_JIT)
def profile_bounds_curves(ssd, best, count, chi2, floor):
    """:func:`profile_bounds` of every curve: (low, high), (N,) each."""
    n = ssd.shape[0]
    low = np.empty(n, np.int64)
    high = np.empty(n, np.int64)
    for i in prange(n):
        low[i], high[i] = profile_bounds(ssd[i], best[i], count[i], chi2, floor, finite_max(ssd[i]))
    return low, high


@njit(**_JIT)
def robust_sd(log_value, x, weight, lo, hi, by_index, rows_of, b, step, floor, singular):
    """The sandwich SD of n̂ = grid point ``b`` of one curve (J,), as
    :func:`dichroma.li2007.refraction._robust_interval` computes it (NaN where the
    information matrix is singular: the determinant of its correlation matrix at most
    ``singular``); log F of grid point g at sample j is ``by_index[g, rows_of[j]]`` (or
    log F/F(0): a constant per grid point changes neither), the weighted samples in
    ``lo ≤ j < hi``."""
    n_grid = by_index.shape[0]
    up, down = min(b + 1, n_grid - 1), max(b - 1, 0)
    scale = 1.0 / ((up - down) * step)
    f_b, f_up, f_down = by_index[b], by_index[up], by_index[down]
    # the line fit of log Es − log F(n̂) on α² (curves.line_fit)
    count, x_mean = _mean(x, weight, lo, hi)
    sv = 0.0
    for j in range(lo, hi):
        if weight[j]:
            sv += log_value[j] - f_b[rows_of[j]]
    v_mean = sv / max(count, 1)
    sxx = 0.0
    sxy = 0.0
    for j in range(lo, hi):
        if weight[j]:
            dx = x[j] - x_mean
            sxx += dx * dx
            sxy += dx * (log_value[j] - f_b[rows_of[j]] - v_mean)
    b1 = sxy / sxx if sxx > 0 else np.nan
    b0 = v_mean - b1 * x_mean
    # A = Σ JJᵀ and B = Σ (r² + floor²) JJᵀ with J = (1, α², ∂ log F/∂n)
    a00 = a01 = a02 = a11 = a12 = a22 = 0.0
    q00 = q01 = q02 = q11 = q12 = q22 = 0.0
    for j in range(lo, hi):
        if weight[j]:
            xj = x[j]
            k = rows_of[j]
            s = (f_up[k] - f_down[k]) * scale
            r = log_value[j] - f_b[k] - b0 - b1 * xj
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
    if not det > singular * a00 * a11 * a22:
        return np.nan
    u0, u1, u2 = c0 / det, c1 / det, c2 / det
    var = (
        u0 * (q00 * u0 + q01 * u1 + q02 * u2)
        + u1 * (q01 * u0 + q11 * u1 + q12 * u2)
        + u2 * (q02 * u0 + q12 * u1 + q22 * u2)
    )
    return math.sqrt(max(var, 0.0))


@njit(parallel=True, **_JIT)
def robust_sd_curves(log_value, x, weight, by_index, best, step, floor, singular):
    """:func:`robust_sd` of every curve (N, J): (N,)."""
    n = log_value.shape[0]
    sd = np.empty(n)
    rows_of = np.arange(by_index.shape[1])
    for i in prange(n):
        lo, hi = weighted_span(weight[i])
        sd[i] = robust_sd(log_value[i], x[i], weight[i], lo, hi, by_index, rows_of, best[i], step, floor, singular)
    return sd


@njit(**_JIT)
def line_fit(log_value, x, weight, lo, hi, log_f, w, y, term, dx, dy):
    """:func:`dichroma.models.curves.line_fit` of ``log_value − log_f`` on ``(1, x)`` over
    the weighted samples of one curve (J,), all in ``lo ≤ j < hi``, bit for bit (its sums
    in NumPy's pairwise order, :func:`~dichroma.kernels.vecmath.pairwise_sum_span`):
    (b0, b1, ssd, count, mean of x, Σ(x − mean)²). ``w`` to ``dy`` (J,) are scratch."""
    # one array per loop, indices unsigned: so the loops vectorise (kernels/separation.py)
    lo, hi = span8(lo, hi, log_value.size)
    for j in range(lo, hi):
        u = np.uint64(j)
        w[u] = 1.0 if weight[u] else 0.0
    for j in range(lo, hi):
        u = np.uint64(j)
        y[u] = log_value[u] - log_f[u] if weight[u] else 0.0
    count = pairwise_sum_span(w, lo, hi)
    safe = max(count, 1.0)
    for j in range(lo, hi):
        u = np.uint64(j)
        term[u] = x[u] if weight[u] else 0.0  # w·x, reading no x off the lobe
    x_mean = pairwise_sum_span(term, lo, hi) / safe
    for j in range(lo, hi):
        u = np.uint64(j)
        term[u] = w[u] * y[u]
    y_mean = pairwise_sum_span(term, lo, hi) / safe
    for j in range(lo, hi):
        u = np.uint64(j)
        dx[u] = x[u] - x_mean if weight[u] else 0.0
    for j in range(lo, hi):
        u = np.uint64(j)
        dy[u] = y[u] - y_mean if weight[u] else 0.0
    for j in range(lo, hi):
        u = np.uint64(j)
        term[u] = dx[u] * dx[u]
    sxx = pairwise_sum_span(term, lo, hi)
    for j in range(lo, hi):
        u = np.uint64(j)
        term[u] = dx[u] * dy[u]
    sxy = pairwise_sum_span(term, lo, hi)
    slope = sxy / sxx if sxx > 0 else np.nan
    for j in range(lo, hi):
        u = np.uint64(j)
        resid = dy[u] - slope * dx[u] if weight[u] else 0.0
        term[u] = resid * resid
    return y_mean - slope * x_mean, slope, pairwise_sum_span(term, lo, hi), count, x_mean, sxx


@njit(**_JIT)
def weighted_span(weight):
    """``(lo, hi)``: the span from the first to the last weighted sample ((0, 0) if none)."""
    lo, hi = weight.size, 0
    for j in range(weight.size):
        lo = min(lo, j if weight[j] else weight.size)
        hi = max(hi, j + 1 if weight[j] else 0)
    return (0, 0) if lo >= hi else (lo, hi)


@njit(**_JIT)
def direct_ssd(log_value, x, weight, lo, hi, log_f, w, y, term, dx, dy):
    """:func:`dichroma.li2007.refraction.direct_ssd` of one curve (J,) and one row of
    log F, bit for bit (:func:`line_fit`); +inf where the slope is not negative."""
    _, slope, ssd, _, _, _ = line_fit(log_value, x, weight, lo, hi, log_f, w, y, term, dx, dy)
    return ssd if slope < 0 else np.inf


@njit(parallel=True, **_JIT)
def direct_ssd_pairs(log_value, x, weight, log_f, rows, cols):
    """:func:`direct_ssd` of the pairs (curve ``rows[k]``, grid point ``cols[k]``): (K,)."""
    n_pairs = rows.size
    J = log_value.shape[1]
    out = np.empty(n_pairs)
    for task in prange((n_pairs + PAIRS - 1) // PAIRS):
        scratch = np.empty((5, J))
        for k in range(task * PAIRS, min(n_pairs, (task + 1) * PAIRS)):
            r, c = rows[k], cols[k]
            lo, hi = weighted_span(weight[r])
            out[k] = direct_ssd(
                log_value[r],
                x[r],
                weight[r],
                lo,
                hi,
                log_f[c],
                scratch[0],
                scratch[1],
                scratch[2],
                scratch[3],
                scratch[4],
            )
    return out


@njit(**_JIT)
def grid_argmin(log_value, x, weight, lo, hi, ssd, slope, log_f, rows_of, by_index_max2, scratch):
    """:func:`dichroma.li2007.refraction._direct_argmin` of one curve: the grid position of
    the smallest directly fitted SSD among the grid points whose closed-form ``ssd`` (G,;
    +inf where the closed-form ``slope`` is not negative) lies within the rounding margin
    of its minimum (−1 where none fits); ties go to the smaller position. Returns it and
    its :func:`line_fit` (NaN where none). log F of grid point g at sample j is
    ``log_f[g, rows_of[j]]``,
    ``by_index_max2`` the largest squared log F/F(0) of the tilt, ``scratch`` (6, J).

    Where every closed-form slope is non-negative the reference refits the whole grid, and
    a grid point can win only if its direct slope is negative after all: only those whose
    closed-form slope lies within a bound of both roundings (:func:`_slope_rounding`) of 0
    are refitted; the others fail there too."""
    J = log_value.size
    lowest = np.inf
    for g in range(ssd.size):
        v = ssd[g]
        if v != v:  # NumPy's minimum of a row holding NaN is NaN: nothing is within its margin
            lowest = np.nan
            break
        lowest = min(lowest, v)
    best, fit = -1, (np.nan, np.nan, np.nan, np.nan, np.nan, np.nan)
    if lowest != lowest:
        return best, fit
    term = scratch[2]
    count = 0
    a, b = span8(lo, hi, J)
    for j in range(a, b):
        v = log_value[j] if weight[j] else 0.0
        term[j] = v * v
        count += 1 if weight[j] else 0
    scale = pairwise_sum_span(term, a, b) + count * by_index_max2
    limit = lowest + (36.0 * (J + 6) * 2.220446049250313e-16 * scale + 1e-300)
    near_zero = _slope_rounding(log_value, x, weight, lo, hi, math.sqrt(by_index_max2)) if lowest == np.inf else 0.0
    best_ssd = np.inf
    row = scratch[5]
    for g in range(ssd.size):
        if ssd[g] <= limit and (lowest < np.inf or slope[g] < near_zero):
            for j in range(a, b):  # the span line_fit reads
                row[j] = log_f[g, rows_of[j]]
            w, y, term, dx, dy = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
            line = line_fit(log_value, x, weight, lo, hi, row, w, y, term, dx, dy)
            d = line[2] if line[1] < 0 else np.inf  # direct_ssd
            if d < best_ssd:  # NaN and +inf never win; the first of equal ones stays
                best, best_ssd, fit = g, d, line
    return best, fit


@njit(**_JIT)
def _slope_rounding(log_value, x, weight, lo, hi, f_max):
    """A bound, generous by orders of magnitude, on how far rounding moves the slope of the
    fit of ``log_value − f`` on ``x`` (``|f| ≤ f_max``) from its exact value, in the closed
    form (whose running sums of ``x·f`` reach ``J·x·f_max`` at most) or in the direct fit."""
    _, x_mean = _mean(x, weight, lo, hi)
    _, y_mean = _mean(log_value, weight, lo, hi)
    sxx = 0.0
    terms = 0.0
    for j in range(lo, hi):
        if weight[j]:
            dx = abs(x[j] - x_mean)
            sxx += dx * dx
            terms += dx * (abs(log_value[j] - y_mean) + 2.0 * f_max) + abs(x_mean) * f_max
    x_end = max(x[lo], x[hi - 1]) if hi > lo else 0.0
    terms += 2.0 * log_value.size * x_end * f_max
    return 64.0 * (log_value.size + 6) * 2.220446049250313e-16 * terms / max(sxx, 2.2250738585072014e-308)
