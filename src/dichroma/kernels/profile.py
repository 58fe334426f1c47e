"""Profile-likelihood intervals of one nonlinear parameter, compiled: the safeguarded Newton
steps on the signed root ``√Δχ²`` of :func:`dichroma.fitting.profile.profile_interval`, each
held-parameter fit a run of :func:`dichroma.kernels.lm.minimise`, parallel over points."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import lobes
from .lm import minimise
from .normal import blocks, index_samples, workspace

#: Steps on the signed root per end, after the Wald guess, and the iteration cap of each
#: held-parameter fit (:mod:`dichroma.fitting.profile`). Most ends take one step; the
#: others (a profile far from linear, a bracket to narrow) take up to six.
ROOT_STEPS = 6
PROFILE_ITERATIONS = 30
#: An end whose signed root is this close to its target takes no further step: the
#: end is then within 0.01 standard errors of the root (95.0 ± 0.1 % of the χ² quantile).
ROOT_TOL = 0.01


@njit(cache=True, inline="always")
def _clip(x, low, high):
    """``np.clip`` of a scalar: NaN stays NaN."""
    if x != x:
        return x
    return min(max(x, low), high)


@njit(cache=True, error_model="numpy")
def _rise(model, pt, fixed, column, psi, sol, follow, warm, lower, upper, xtol, ftol, ws, eq, trial, lin, theta):
    """``Δχ²`` of one point with ``θ[column]`` held at ``psi``, and its slope in ``psi``;
    the other parameters start where the curvature says they go with it: from the end's
    last fit in ``lin``, ``theta`` where ``warm`` (each fit leaves its own there), else from
    the solution. The slope is ``2 ∂cost/∂ψ`` at the held fit's minimum (the envelope
    theorem: the other parameters' own gradients vanish there), the gradient the fit's last
    evaluation left in ``eq``."""
    linear0, theta0, cost0 = sol
    if not warm:
        lin[:] = linear0
        theta[:] = theta0
    base = theta[column]
    for p in range(theta.size):
        if p == column:
            theta[p] = psi
        else:
            theta[p] = _clip(theta[p] + follow[p] * (psi - base), lower[p], upper[p])
    cost, _, _ = minimise(
        model, pt, fixed, column, lin, theta, lower, upper, PROFILE_ITERATIONS, xtol, ftol, ws, eq, trial, False, False
    )
    rise = 2.0 * (cost - cost0)
    return (rise if rise != rise else max(rise, 0.0)), 2.0 * eq[1][column]


@njit(parallel=True, cache=True, error_model="numpy")
def profile_points(
    kind,
    free_tilt,
    incidence,
    tilt,
    known_n,
    values,
    use,
    censored,
    noise,
    held,
    linear,
    theta,
    cost,
    cov,
    column,
    lower,
    upper,
    threshold,
    rows,
    xtol,
    ftol,
):
    """Ends (N, 2) of the profile interval of ``θ[:, column]`` for the points ``rows``
    (NaN elsewhere) and flags (N, 2) of the ends that reached ``lower``/``upper``; the
    problem as for :func:`dichroma.kernels.lm.solve_points`, the solution ``linear``,
    ``theta``, ``cost``, ``cov`` and its bands ``held`` at ``Rd = 0``."""
    n_points, bands, n_samples = values.shape
    n_params = theta.shape[1]
    ends = np.full((n_points, 2), np.nan)
    reached = np.zeros((n_points, 2), np.bool_)
    n_chunks = min(rows.size, 64)
    for chunk in prange(n_chunks):
        ws = workspace(bands, n_params, incidence, known_n.shape[1])
        eq, trial = blocks(bands, n_params), blocks(bands, n_params)
        lin, th, follow, bracket = np.empty(bands), np.empty(n_params), np.zeros(n_params), np.empty(4)
        last = -1
        for k in range(chunk * rows.size // n_chunks, (chunk + 1) * rows.size // n_chunks):
            i = rows[k]
            if not free_tilt:
                last = lobes.set_geometry_of(kind, incidence, tilt, known_n, i, last, ws[0], ws[1])
            pt = (values[i], use[i], censored[i], 1.0 / noise[i], known_n[i])
            index_samples(pt, ws)
            point = (lower[i], upper[i], xtol, ftol, ws, eq, trial, lin, th)
            for p in range(n_params):
                ratio = cov[i, p, column] / cov[i, column, column]
                follow[p] = ratio if (p != column and math.isfinite(ratio)) else 0.0
            for side_k in range(2):
                ends[i, side_k], reached[i, side_k] = _end(
                    (kind, free_tilt, incidence, tilt[i]),
                    pt,
                    held[i],
                    column,
                    (linear[i], theta[i], cost[i]),
                    cov[i, column, column],
                    threshold[i],
                    follow,
                    side_k,
                    point,
                    bracket,
                )
    return ends, reached


@njit(cache=True, error_model="numpy")
def _end(model, pt, fixed, column, sol, var, threshold, follow, side_k, point, bracket):
    """One end (the lower for ``side_k`` 0) of a point's interval, and whether it reached its
    limit: safeguarded Newton steps on the signed root from the Wald guess
    (:func:`dichroma.fitting.profile.profile_interval`, :func:`next_psi`)."""
    lower, upper = point[0], point[1]
    psi_hat = sol[1][column]
    sd = math.sqrt(abs(var) * threshold / 3.84)
    target = math.sqrt(threshold)
    side = -1.0 if side_k == 0 else 1.0
    limit = lower[column] if side_k == 0 else upper[column]
    width = 1.96 * sd if (math.isfinite(sd) and sd > 0) else 0.5 * abs(limit - psi_hat)
    near, far = min(psi_hat, limit), max(psi_hat, limit)
    bracket[0], bracket[1], bracket[2], bracket[3] = psi_hat, 0.0, limit, math.nan  # inner ψ, r; outer ψ, r
    psi = _clip(psi_hat + side * width, near, far)
    rise, slope = _rise(model, pt, fixed, column, psi, sol, follow, False, *point)
    r = math.sqrt(rise)
    for _ in range(ROOT_STEPS):
        if abs(r - target) <= ROOT_TOL or (psi == limit and r <= target):
            break
        warm = math.isfinite(r)  # from the last fit, unless it failed
        psi = next_psi(psi, r, slope, target, side, limit, bracket)
        rise, slope = _rise(model, pt, fixed, column, psi, sol, follow, warm, *point)
        r = math.sqrt(rise)
    return psi, psi == limit and r <= target


@njit(cache=True, error_model="numpy")
def next_psi(psi, r, rise_slope, target, side, limit, bracket):
    """The next ``ψ`` of an end after a held fit at ``psi`` of signed root ``r`` and ``Δχ²``
    slope ``rise_slope``; ``bracket`` = [inner ψ, r, outer ψ, r] (updated): the last ``ψ``
    below the target (the estimate at first) and the last above it (the limit, r NaN, until
    one is found). A Newton step on the root (``dr/dψ = (dΔχ²/dψ)/(2r)``) where it rises
    outward and lands inside the bracket; else the secant of the bracket's ends once both
    are measured; else the limit itself (a profile that does not rise outward, or whose
    step overshoots it)."""
    if r < target:
        bracket[0], bracket[1] = psi, r
    elif r > target:
        bracket[2], bracket[3] = psi, r
    psi_in, r_in, psi_out, r_out = bracket[0], bracket[1], bracket[2], bracket[3]
    slope = 0.5 * rise_slope / r
    new = psi + (target - r) / slope if (math.isfinite(slope) and slope * side > 0) else math.nan
    if min(psi_in, psi_out) < new < max(psi_in, psi_out):
        return new
    if r_out == r_out:  # both ends of the bracket measured
        return psi_in + (target - r_in) * (psi_out - psi_in) / (r_out - r_in)
    return limit
