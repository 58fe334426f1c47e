"""The li2007 lobe fit with a Fresnel term (SPEC §5–§6) in compiled code, parallel over
curves: with a known n, or with n from the grid of SPEC §6, and the model's RMSE.

It takes the lobes that :func:`dichroma.kernels.li2007.li2007_curves` chose, as
``log Es + log cos θr`` (the logarithms taken by NumPy, so that the n grid sees the
values of :func:`dichroma.li2007.specular.select_lobe` to the last bit). Per curve it
runs the closed-form profile, the direct refits near its minimum, the profile and
sandwich intervals (:mod:`dichroma.kernels.refraction`), then the line fit of
``log Es + log cos θr − log F(n, θi)`` and the RMSE. The NumPy references are
:func:`dichroma.li2007.specular.fit_specular_curves` and
:func:`dichroma.li2007.pipeline.model_rmse`; :mod:`dichroma.li2007.pipeline` chooses.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import vecmath
from .refraction import (
    BLOCK,
    grid_argmin,
    line_fit,
    mask_failed,
    profile_bounds,
    profile_curve,
    robust_sd,
    value_sums,
    weighted_span,
)
from .separation import _INVALID, _JIT, _NO_SPECULAR, _NONNEGATIVE, _OK, _TOO_FEW, GEOMETRIES, _lookup
from .specular import _rmse

#: Curves per task of the parallel loop (a curve with the n grid takes some 20 µs).
CHUNK = 32


@njit(**_JIT)
def fresnel(n, cos_theta):
    """Unpolarised Fresnel reflectance of a dielectric of real index ``n ≥ 1`` at
    ``|cos θ|`` ``cos_theta``: the twin of :func:`dichroma.models.reflection.fresnel_cos`."""
    c = cos_theta
    g = math.sqrt(n * n + c * c - 1.0)
    r_s = (g - c) / (g + c)
    ratio = (c * (g + c) - 1.0) / (c * (g - c) + 1.0)
    return 0.5 * (r_s * r_s) * (1.0 + ratio * ratio)


@njit(**_JIT)
def _fresnel_row(n, cos_i, out):
    """``F(n, θi)`` per sample from ``cos θi`` (J,); F = 1 where ``n`` is NaN."""
    for j in range(out.size):
        out[j] = 1.0 if n != n else fresnel(n, cos_i[j])


@njit(**_JIT)
def _lobe_result(status, line):
    """:func:`dichroma.li2007.specular.fit_lobe` from the :func:`line_fit` ``line`` of a lobe
    whose selection gave ``status``: (status, Rs, σ, SD of Rs, SD of σ)."""
    b0, b1, ssd, count, x_mean, sxx = line
    if status == _OK and (count < 3 or b1 != b1):
        status = _TOO_FEW
    if status == _OK and not b1 < 0:
        status = _NONNEGATIVE
    if status != _OK:
        return status, np.nan, np.nan, np.nan, np.nan
    rs = math.exp(b0)
    sigma = math.sqrt(-1.0 / b1)
    s2 = ssd / max(count - 2.0, 1.0)
    rs_sd = rs * math.sqrt(s2 * (1.0 / count + x_mean * x_mean / sxx))
    return _OK, rs, sigma, rs_sd, 0.5 * math.pow(sigma, 3.0) * math.sqrt(s2 / sxx)


@njit(**_JIT)
def _fit_status(lobe_status, count):
    """The status the fit with F starts from: the lobe selection's where it chose no lobe (or
    the input is invalid), else OK for a lobe of 3 samples or more; an OK one searches the grid."""
    if lobe_status == _INVALID or lobe_status == _NO_SPECULAR:
        return lobe_status
    return _TOO_FEW if count < 3 else _OK


@njit(**_JIT)
def _value_sums_of(rows, first, last, log_value, weight, lobe_status, table_of, tables, angle_of, out):
    """:func:`~dichroma.kernels.refraction.value_sums` of the curves ``rows[first:last]``
    that search the grid into ``out[k − first]``, :data:`~dichroma.kernels.refraction.BLOCK`
    consecutive ones of one tilt at a time (the rows come sorted by tilt)."""
    n_samples, n_grid = log_value.shape[1], out.shape[1]
    block = np.empty(BLOCK, np.int64)  # positions in rows
    sums = np.empty((BLOCK, n_grid))
    dy = np.empty((BLOCK, n_samples + 3))
    n_block = 0
    for k in range(first, last + 1):
        take = k < last and _fit_status(lobe_status[rows[k]], weight[rows[k]].sum()) == _OK
        full = n_block == BLOCK or (n_block > 0 and take and table_of[rows[k]] != table_of[rows[block[0]]])
        if n_block > 0 and (full or k == last):
            t = table_of[rows[block[0]]]
            value_sums(log_value, weight, rows[block[:n_block]], tables, angle_of[t], sums, dy)
            for b in range(n_block):
                out[block[b] - first] = sums[b]
            n_block = 0
        if take:
            block[n_block] = k
            n_block += 1


@njit(parallel=True, **_JIT)
def fresnel_fits(
    rows,
    values,
    saturated,
    log_value,
    weight,
    lobe_status,
    rd,
    diffuse_tilt,
    lobe_tilt,
    incidence,
    index,
    grid,
    table_of,
    tables,
    prefix,
    by_index,
    log_f,
    by_index_max2,
    f_of_angle,
    angle_of,
    chi2,
    floor,
    singular,
    out_status,
    out_rs,
    out_sigma,
    out_rs_sd,
    out_sigma_sd,
    out_best,
    out_low,
    out_high,
    out_sd,
    out_rmse,
):
    """The lobe fit with F(n, θi) and the RMSE of the curves ``rows``, into the outputs at
    those rows.

    ``log_value`` and ``weight`` (N, J) are the lobes (``log Es + log cos θr`` on them),
    ``lobe_status`` the status of :func:`dichroma.kernels.li2007.li2007_curves`'s F = 1
    fit of the same lobe, ``lobe_tilt`` its τ and ``diffuse_tilt`` the separation's.
    Without tables (``tables.shape[0] == 0``) n is ``index[i]`` (NaN: F = 1). With them,
    curve i's n comes from the grid ``grid`` (G,) and the tables of the distinct angles θi
    of the tilts: ``tables`` log F/F(0) (U, G), and by grid point (G, U) ``by_index`` the
    same, ``log_f`` log F and ``f_of_angle`` F; at sample j of a curve of tilt
    ``t = table_of[i]`` the angle is ``angle_of[t, j]``, and
    ``prefix[t]`` (J + 1, 3, G) holds the tilt's running sums
    (:func:`dichroma.kernels.refraction.profile_curve`), ``by_index_max2[t]`` its largest
    squared log F/F(0); ``out_best`` gets the grid position (−1: none fits),
    ``out_low``/``out_high`` the profile interval and ``out_sd`` the sandwich SD of n̂
    (:func:`dichroma.li2007.refraction.estimate_refractive_index`).
    """
    n_rows = rows.size
    J = incidence.size
    n_grid = grid.size
    search = tables.shape[0] > 0
    for chunk in prange((n_rows + CHUNK - 1) // CHUNK):
        first, last = chunk * CHUNK, min(n_rows, (chunk + 1) * CHUNK)
        sums_yf = np.empty((CHUNK, max(n_grid, 1)))  # Σ dy·f of each curve that searches the grid
        if search:
            _value_sums_of(rows, first, last, log_value, weight, lobe_status, table_of, tables, angle_of, sums_yf)
        grid_scratch = np.empty((6, max(n_grid, 1)))
        ssd, slope = grid_scratch[0], grid_scratch[1]
        rows_j = np.empty((9, J))
        x, log_fit, fresnel_j = rows_j[0], rows_j[1], rows_j[2]
        direct = rows_j[3:]
        fitted = np.empty(J, np.int64)
        taus = np.full(GEOMETRIES, np.nan)
        ranges = np.zeros((GEOMETRIES, 2), np.int64)
        geometry = np.zeros((3, GEOMETRIES, J))
        state = np.zeros(1, np.int64)
        for k in range(first, last):
            i = rows[k]
            tau_s = lobe_tilt[i]
            y_log, use = log_value[i], weight[i]
            s = _lookup(tau_s, incidence, taus, ranges, geometry[0], geometry[1], geometry[2], state)
            alpha, cos_s = geometry[2][s], geometry[0][s]
            lo, hi = weighted_span(use)
            count = 0
            for j in range(lo, hi):
                x[j] = alpha[j] * alpha[j]
                count += 1 if use[j] else 0
            status = _fit_status(lobe_status[i], count)
            n = index[i]
            best = -1
            if search and status == _OK:
                t = table_of[i]
                grid_scratch[2] = sums_yf[k - first]
                at = angle_of[t]
                profile_curve(y_log, x, use, lo, hi, tables, at, prefix[t], fitted, grid_scratch[2:], ssd, slope)
                ssd_max = mask_failed(ssd, slope)
                best, line = grid_argmin(y_log, x, use, lo, hi, ssd, slope, log_f, at, by_index_max2[t], direct)
                if best >= 0:
                    out_low[i], out_high[i] = profile_bounds(ssd, best, count, chi2, floor, ssd_max)
                    out_sd[i] = robust_sd(y_log, x, use, lo, hi, by_index, at, best, grid[1] - grid[0], floor, singular)
                n = grid[best] if best >= 0 else np.nan
            out_best[i] = best
            if best < 0:  # the fit with F(n, θi) of the given n (F = 1 where none); else the grid's own
                _fresnel_row(n, cos_s, fresnel_j)
                for j in range(lo, hi):
                    log_fit[j] = vecmath.log(fresnel_j[j])
                line = line_fit(y_log, x, use, lo, hi, log_fit, direct[0], direct[1], direct[2], direct[3], direct[4])
            status, rs, sigma, rs_sd, sigma_sd = _lobe_result(status, line)
            out_status[i], out_rs[i], out_sigma[i], out_rs_sd[i], out_sigma_sd[i] = status, rs, sigma, rs_sd, sigma_sd
            if math.isnan(rd[i]):
                continue
            if best >= 0 and status == _OK:  # F for the RMSE, of the lobe's tilt (with no lobe F is not read)
                f_rows, f_best = angle_of[table_of[i]], f_of_angle[best]
                for j in range(J):
                    fresnel_j[j] = f_best[f_rows[j]]
            d = _lookup(diffuse_tilt[i], incidence, taus, ranges, geometry[0], geometry[1], geometry[2], state)
            l0, l1 = ranges[d, 0], ranges[d, 1]
            out_rmse[i] = _rmse(
                values[i], saturated[i], incidence, l0, l1, geometry[0][d], rd[i], rs, sigma, tau_s, fresnel_j
            )
