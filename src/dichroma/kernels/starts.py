"""The closed-form grid start of the Torrance–Sparrow fits, compiled:
:func:`dichroma.fitting.starts.better_start` for one-band curves, fused per curve."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange


@njit(parallel=True, cache=True)
def better_starts(
    values, free, clipped, inv_var, basis, alpha2, factor, shapes, group, grid, diffuse, rd0, theta0, floor
):
    """:func:`dichroma.fitting.starts.better_start` for one-band curves, fused per curve.

    ``free``/``clipped`` (N, J) mark unsaturated and saturated lit samples;
    ``shapes`` (T, J, G) hold ``exp(−α²/σ²)·factor`` for each geometry ``group``
    of the curves, sample and ``grid`` σ. Returns the chosen ``rd`` (N,) and ``θ`` (N, 2).

    The sums of every grid σ are taken in one pass over the samples, each σ's in the order of
    the samples (so that they are those of one pass per σ, to the bit); the passes over the σ
    at one sample vectorise.
    """
    n, n_samples = values.shape
    n_grid = grid.size
    rd_out = rd0.copy()
    theta_out = theta0.copy()
    n_chunks = min(n, 64)
    for chunk in prange(n_chunks):
        s_ff, s_fy, s_cf = np.empty(n_grid), np.empty(n_grid), np.empty(n_grid)
        for row in range(chunk * n // n_chunks, (chunk + 1) * n // n_chunks):
            w = inv_var[row]
            s_cc = 0.0
            s_cy = 0.0
            s_yy = 0.0
            s_ff[:] = 0.0
            s_fy[:] = 0.0
            s_cf[:] = 0.0
            table = shapes[group[row]]
            for j in range(n_samples):
                if free[row, j]:
                    y = values[row, j]
                    c = basis[row, j]
                    s_cc += w * c * c
                    s_cy += w * c * y
                    s_yy += w * y * y
                    for g in range(n_grid):
                        wf = w * table[j, g]
                        s_ff[g] += wf * table[j, g]
                        s_fy[g] += wf * y
                        s_cf[g] += wf * c
            inv = 1.0 / s_cc if (diffuse and s_cc > 0) else 0.0
            best, best_rd, best_rs, best_sigma = np.inf, rd0[row], 0.0, 0.0
            for g in range(n_grid):
                if diffuse:
                    num = s_fy[g] - s_cf[g] * s_cy * inv
                    den = s_ff[g] - s_cf[g] * s_cf[g] * inv
                    base = s_yy - s_cy * s_cy * inv
                else:
                    num, den, base = s_fy[g], s_ff[g], s_yy
                rs = num / den if den > 0 else 0.0
                ssr = base - rs * num if rs > 0 else np.inf
                if ssr < best:  # the first of equal values, as argmin
                    best, best_rs, best_sigma = ssr, rs, grid[g]
                    best_rd = (s_cy - s_cf[g] * rs) * inv if diffuse else rd0[row]
            if not math.isfinite(best):
                continue
            # compare the two starts by SSR plus the shortfall below reached ceilings
            current = _start_misfit(
                row, rd0[row], theta0[row, 0], theta0[row, 1], values, free, clipped, w, basis, alpha2, factor, diffuse
            )
            if best < current:
                log_rs = math.log(max(best_rs, floor[row]))
                candidate = _start_misfit(
                    row, best_rd, log_rs, math.log(best_sigma), values, free, clipped, w, basis, alpha2, factor, diffuse
                )
                if candidate < current:
                    rd_out[row] = best_rd
                    theta_out[row, 0] = log_rs
                    theta_out[row, 1] = math.log(best_sigma)
    return rd_out, theta_out


@njit(cache=True, inline="always")
def _start_misfit(row, rd, log_rs, log_sigma, values, free, clipped, w, basis, alpha2, factor, diffuse):
    rs = math.exp(log_rs)
    e2b = math.exp(-2.0 * log_sigma)
    total = 0.0
    for j in range(values.shape[1]):
        if free[row, j] or clipped[row, j]:
            mu = rs * math.exp(-alpha2[row, j] * e2b) * factor[row, j]
            if diffuse:
                mu += rd * basis[row, j]
            r = values[row, j] - mu
            if free[row, j]:
                total += w * r * r
            elif r > 0:
                total += w * r * r
    return total
