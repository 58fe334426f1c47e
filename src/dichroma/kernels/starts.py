"""The closed-form grid start of the Torrance–Sparrow fits, compiled:
:func:`dichroma.fitting.starts.better_start`, fused per point (one band, or the bands of a joint
fit that share the lobe)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import vecmath
from .normal import dot


@njit(parallel=True, cache=True)
def better_starts(
    values, free, clipped, inv_var, basis, alpha2, alpha_row, factor, factor_row, shapes, group, grid, diffuse, rd0,
    theta0, floor,
):  # fmt: skip
    """:func:`dichroma.fitting.starts.better_start`, fused per point.

    ``values``, ``free``/``clipped`` (N, B, J): the curves of each point's B bands and their
    unsaturated and saturated lit samples; ``inv_var`` (N, B); ``basis`` (N, J): the diffuse
    term's cosine; ``alpha2`` and ``factor`` (T', J): the lobe's geometries, shared by the
    bands, and ``alpha_row``, ``factor_row`` (N,) each point's row of them;
    ``shapes`` (T, G, J) hold ``exp(−α²/σ²)·factor`` for each geometry ``group`` of the points,
    ``grid`` σ and sample. Returns the chosen ``rd`` (N, B) and ``θ`` (N, 2) (log Rs, log σ,
    both shared by the bands).

    For a grid σ the model is linear in each band's ``Rd`` and the shared ``Rs``: each band's
    sums give its best ``Rd`` for an ``Rs``, and the bands' sums added give ``Rs`` and the SSR.
    A band's sums of each grid σ are one pass over its samples, which vectorises (the terms in
    any order).
    """
    n, n_bands, n_samples = values.shape
    n_grid = grid.size
    rd_out = rd0.copy()
    theta_out = theta0.copy()
    n_chunks = min(n, 64)
    for chunk in prange(n_chunks):
        s_ff, s_fy, s_cf = np.empty((n_bands, n_grid)), np.empty((n_bands, n_grid)), np.empty((n_bands, n_grid))
        s_cy, inv, best_rd = np.empty(n_bands), np.empty(n_bands), np.empty(n_bands)
        wv, wy, wc = np.empty(n_samples), np.empty(n_samples), np.empty(n_samples)
        for row in range(chunk * n // n_chunks, (chunk + 1) * n // n_chunks):
            table = shapes[group[row]]
            c = basis[row]
            base = 0.0
            for b in range(n_bands):
                w = inv_var[row, b]
                y = values[row, b]
                for j in range(n_samples):
                    wv[j] = w if free[row, b, j] else 0.0
                    wy[j] = wv[j] * y[j]
                    wc[j] = wv[j] * c[j]
                s_cc = dot(wc, c)
                s_cy[b] = dot(wc, y)
                s_yy = dot(wy, y)
                for g in range(n_grid):
                    s_ff[b, g], s_fy[b, g], s_cf[b, g] = _grid_sums(table[g], wv, wy, wc)
                inv[b] = 1.0 / s_cc if (diffuse and s_cc > 0) else 0.0
                base += s_yy - s_cy[b] * s_cy[b] * inv[b] if diffuse else s_yy
            best, best_rs, best_sigma, best_g = np.inf, 0.0, 0.0, -1
            for g in range(n_grid):
                num = 0.0
                den = 0.0
                for b in range(n_bands):
                    if diffuse:
                        num += s_fy[b, g] - s_cf[b, g] * s_cy[b] * inv[b]
                        den += s_ff[b, g] - s_cf[b, g] * s_cf[b, g] * inv[b]
                    else:
                        num += s_fy[b, g]
                        den += s_ff[b, g]
                rs = num / den if den > 0 else 0.0
                ssr = base - rs * num if rs > 0 else np.inf
                if ssr < best:  # the first of equal values, as argmin
                    best, best_rs, best_sigma, best_g = ssr, rs, grid[g], g
            if not math.isfinite(best):
                continue
            for b in range(n_bands):
                best_rd[b] = (s_cy[b] - s_cf[b, best_g] * best_rs) * inv[b] if diffuse else rd0[row, b]
            # compare the two starts by SSR plus the shortfall below reached ceilings
            current = _start_misfit(
                row, rd0[row], theta0[row, 0], theta0[row, 1], values, free, clipped, inv_var, basis,
                alpha2[alpha_row[row]], factor[factor_row[row]], diffuse,
            )  # fmt: skip
            if best < current:
                log_rs = math.log(max(best_rs, floor[row]))
                candidate = _start_misfit(
                    row, best_rd, log_rs, math.log(best_sigma), values, free, clipped, inv_var, basis,
                    alpha2[alpha_row[row]], factor[factor_row[row]], diffuse,
                )  # fmt: skip
                if candidate < current:
                    rd_out[row] = best_rd
                    theta_out[row, 0] = log_rs
                    theta_out[row, 1] = math.log(best_sigma)
    return rd_out, theta_out


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _grid_sums(f, wv, wy, wc):
    """``Σ w f²``, ``Σ w f y`` and ``Σ w f c`` of one band at one grid σ (``wy = w y``, ``wc = w c``)."""
    s_ff, s_fy, s_cf = 0.0, 0.0, 0.0
    for j in range(f.size):
        s_ff += wv[j] * f[j] * f[j]
        s_fy += wy[j] * f[j]
        s_cf += wc[j] * f[j]
    return s_ff, s_fy, s_cf


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _start_misfit(row, rd, log_rs, log_sigma, values, free, clipped, inv_var, basis, alpha2, factor, diffuse):
    """SSR over a point's unsaturated samples plus the squared shortfall below its reached
    ceilings, summed over its bands, at ``rd`` (B,) and the shared log Rs, log σ; ``alpha2``
    and ``factor`` (J,) are the point's lobe geometry."""
    rs = math.exp(log_rs)
    e2b = math.exp(-2.0 * log_sigma)
    total = 0.0
    for b in range(values.shape[1]):
        w = inv_var[row, b]
        lin = rd[b] if diffuse else 0.0
        for j in range(values.shape[2]):
            mu = rs * vecmath.exp(-alpha2[j] * e2b) * factor[j] + lin * basis[row, j]
            r = values[row, b, j] - mu
            counted = free[row, b, j] | (clipped[row, b, j] & (r > 0))  # no branch: the loop vectorises
            total += w * r * r if counted else 0.0
    return total
