"""Refractive index by the exhaustive grid of SPEC §6 (dissertation Sec. 6.2,
Eq. 6.3–6.4), with a profile interval that shows when n is undetermined.

For each ``n`` on the grid, ``log F(n, θi)`` is subtracted from ``log Es`` and
``(log Rs, 1/σ²)`` are fitted as in SPEC §5; the ``n`` with the smallest sum of
squared log residuals (SSD) wins. Evaluating that fit 701 times per curve is
the slow part, so the SSD of every grid point is first obtained in closed form
from a few matrix products over the samples some curve fits, and the handful
of grid points that could be the minimum are then refitted directly, exactly as
the exhaustive grid fits them. The answer is the direct grid's argmin.
"""

from __future__ import annotations

import numpy as np
from scipy.special import chdtri, ndtri

from .. import config
from ..models.curves import line_fit, run_containing
from ..models.reflection import fresnel
from ..status import FitStatus

#: The dissertation's grid: 1.3 … 2.0 in steps of 0.001 (701 values).
INDEX_GRID = np.round(1.3 + 0.001 * np.arange(701), 3)
#: Confidence of the profile interval of n.
INTERVAL_LEVEL = 0.95
#: Smallest SD of a log residual the interval assumes (0.1 %): calibrated values are
#: not more exact than that, and below it an almost perfect fit (noiseless data
#: that went through the separation, whose Rd is exact only to its tolerance) would
#: report a biased n with an interval of zero width.
LOG_NOISE_FLOOR = 1e-3
#: Below this determinant of the correlation matrix of ``A = Σ JJᵀ`` (``det A``
#: over the product of its diagonal, between 0 and 1) the columns 1, α² and
#: ∂ log F/∂n are collinear — e.g. samples in symmetric pairs about the normal —
#: and n̂ has no sandwich SD. Rounding leaves a singular A at most about
#: 9·J·ε ≈ 2e-13 (J = 241), not 0; lobes of real scans measure 1e-11 to 1e-3.
SINGULAR = 1e-12
#: (curve, grid point) pairs refitted directly at a time.
_BATCH_PAIRS = 20_000


def log_fresnel_table(theta_i, grid=INDEX_GRID):
    """``log(F(n, θ)/F(n, 0))`` for every angle (J,) and grid index (G,): (J, G).

    Dividing by ``F(n, 0)`` changes only the intercept of the fit, never its
    residuals, and keeps the numbers small, which keeps the closed form exact.
    """
    return _log_ratio(_fresnel_grid(theta_i, grid), grid)


def _fresnel_grid(theta_i, grid):
    """``F(n, θ)`` for every angle (J,) and grid index (G,): (J, G)."""
    return fresnel(grid[None, :], np.asarray(theta_i, dtype=float)[:, None])


def _log_ratio(f, grid):
    """``log F/F(n, 0)`` of the table ``f`` (J, G) of :func:`_fresnel_grid`."""
    return np.log(f / fresnel(grid, 0.0)[None, :])


def grid_tables(theta_i, grid=INDEX_GRID):
    """The tables of the grid for the angles θi (J,) of one tilt: ``log F/F(0)`` as (J, G)
    for the closed form and as (G, J) (its rows gather without strides), and ``log F``
    (G, J) as the exhaustive grid computes it, for the direct refits."""
    _, table, log_f = angle_tables(theta_i, grid)
    return table, np.ascontiguousarray(table.T), np.ascontiguousarray(log_f.T)


def angle_tables(theta_i, grid=INDEX_GRID):
    """``F``, ``log F/F(0)`` and ``log F`` for the angles θi (U,) and the grid (G,): (U, G)
    each, ``F`` evaluated once for the three. A row depends on its angle alone, to the
    bit, so the tables of many tilts can be gathered from those of their distinct angles."""
    f = _fresnel_grid(theta_i, grid)
    return f, _log_ratio(f, grid), np.log(f)


def profile_ssd(log_value, x, weight, table):
    """SSD and slope of the fit for every grid index, in closed form: (N, G) each.

    With centred abscissae ``dx`` and the fit of ``v = y − f`` on ``(1, x)``,
    ``SSD = Σw v² − (Σw v)²/c − (Σw dx v)²/Σw dx²`` and the slope is
    ``Σw dx v / Σw dx²``; each sum is linear in ``f``, so all grid points come
    from four matrix products.
    """
    w = weight.astype(float)
    count = np.maximum(w.sum(axis=1), 1.0)
    x = np.broadcast_to(x, w.shape)
    x_mean = (w * x).sum(axis=1) / count
    dx = np.where(weight, x - x_mean[:, None], 0.0)
    y_mean = (w * log_value).sum(axis=1) / count
    y = np.where(weight, log_value - y_mean[:, None], 0.0)  # centred: smaller terms, less cancellation
    sxx = np.maximum((dx * dx).sum(axis=1), np.finfo(float).tiny)
    sum_v2 = (y * y).sum(axis=1)[:, None] - 2.0 * (y @ table) + w @ table**2
    sum_v = -(w @ table)
    sum_xv = (dx * y).sum(axis=1)[:, None] - dx @ table
    return sum_v2 - sum_v**2 / count[:, None] - sum_xv**2 / sxx[:, None], sum_xv / sxx[:, None]


def _contiguous(*arrays):
    """float and bool arrays as the compiled kernels take them, copied only where needed."""
    return tuple(np.ascontiguousarray(a, dtype=bool if a.dtype == bool else float) for a in arrays)


def _profile(log_value, x, weight, table):
    """:func:`profile_ssd` (over the samples some curve fits), or its compiled twin; the
    curves share one tilt, hence ``x``."""
    if not config.compiled():
        cols = np.flatnonzero(weight.any(axis=0))
        return profile_ssd(log_value[:, cols], x[:, cols], weight[:, cols], table[cols])
    from ..kernels.refraction import prefix_sums, profile_ssd_curves

    log_value, x, weight, table = _contiguous(log_value, x, weight, table)
    return profile_ssd_curves(log_value, x, weight, table, prefix_sums(table, x[0]))


def direct_ssd(log_value, x, weight, log_f):
    """SSD of the fit of ``log_value − log_f`` on ``(1, x)`` per curve: (N,); +inf
    where the fit fails (a non-negative slope, SPEC §5.4), as the grid skips those."""
    _, b1, ssd, _ = line_fit(x, log_value - log_f, weight)
    return np.where(b1 < 0, ssd, np.inf)


def estimate_refractive_index(samples, grid=INDEX_GRID):
    """n per curve from :class:`~dichroma.li2007.specular.LobeSamples` (SPEC §6).

    Returns
    -------
    index : ndarray (N,)
        The grid value with the smallest SSD among those whose fit succeeds
        (negative slope); the first one on exact ties; NaN where none succeeds.
    interval : ndarray (N, 2)
        Hull of the connected grid values around ``index`` whose SSD stays within
        ``SSD_min + χ²₁(0.95)·s²``, ``s² = max(SSD_min/(m − 3), LOG_NOISE_FLOOR²)``:
        the profile-likelihood interval when the log residuals are Gaussian
        (``m`` fitted samples), widened where needed to ``n̂ ± 1.96·sd`` with the
        heteroscedasticity-robust SD of :func:`_robust_interval`. An interval
        that reaches 1.3 or 2.0 means the data do not determine n.
    """
    n_curves = samples.weight.shape[0]
    index = np.full(n_curves, np.nan)
    interval = np.full((n_curves, 2), np.nan)
    x = np.broadcast_to(samples.alpha**2, samples.weight.shape)
    theta_i = np.broadcast_to(samples.theta_i, samples.weight.shape)
    ok = samples.status == FitStatus.OK
    # Curves sharing a tilt share their angles, hence one table of log F.
    tilts, group = np.unique(np.where(ok, samples.normal_tilt, np.nan), return_inverse=True)
    for g, tilt in enumerate(tilts):
        if np.isnan(tilt):
            continue
        rows = np.flatnonzero((group == g) & ok)
        table, by_index, log_f = grid_tables(theta_i[rows[0]], grid)
        weight, y, xg = samples.weight[rows], samples.log_value[rows], x[rows]
        ssd, slope = _profile(y, xg, weight, table)
        ssd[~(slope < 0)] = np.inf  # a fit with a non-negative slope fails: skip that n
        best = _direct_argmin(y, xg, weight, log_f, by_index, ssd)
        found = best >= 0
        index[rows[found]] = grid[best[found]]
        profile = _profile_interval(ssd[found], best[found], weight[found].sum(axis=1), grid)
        robust = _robust_interval(y[found], xg[found], weight[found], by_index, best[found], grid)
        interval[rows[found]] = interval_hull(profile, robust)
    return index, interval


def interval_hull(profile, robust):
    """The interval of n reported: the hull of the profile interval and the robust one, (N, 2) each."""
    return np.stack([np.minimum(profile[:, 0], robust[:, 0]), np.maximum(profile[:, 1], robust[:, 1])], axis=1)


def _robust_interval(y, x, weight, by_index, best, grid):
    """``n̂ ± z·sd(n̂)`` on the grid, with the sandwich (heteroscedasticity-robust) SD.

    Additive noise makes the log residuals of the tails far noisier than those of
    the peak, so the unweighted SSD's curvature understates how far n̂ wanders.
    The sandwich ``A⁻¹ B A⁻¹`` with ``A = Σ JJᵀ``, ``B = Σ (r² + floor²) JJᵀ`` over
    the fitted samples (``J = (1, α², ∂ log F/∂n)``) does not rely on equal variances.
    ``by_index`` is ``log F`` as (G, J).
    """
    step = grid[1] - grid[0]
    if config.compiled():
        from ..kernels.refraction import robust_sd_curves

        sd = robust_sd_curves(*_contiguous(y, x, weight, by_index), best, step, LOG_NOISE_FLOOR, SINGULAR)
    else:
        sd = _robust_sd(y, x, weight, by_index, best, step)
    return robust_bounds(sd, best, grid)


def robust_bounds(sd, best, grid):
    """``n̂ ± z·sd`` (grid position ``best``, (N,)) widened to grid values, (N, 2); the
    whole grid where ``sd`` is not finite."""
    n_grid = grid.size
    step = grid[1] - grid[0]
    half = np.where(np.isfinite(sd), ndtri(0.5 + INTERVAL_LEVEL / 2) * sd, np.inf)
    centre = grid[best]
    low = np.clip(np.floor((centre - half - grid[0]) / step + 1e-9), 0, n_grid - 1).astype(int)
    high = np.clip(np.ceil((centre + half - grid[0]) / step - 1e-9), 0, n_grid - 1).astype(int)
    return np.stack([grid[low], grid[high]], axis=1)


def _robust_sd(y, x, weight, by_index, best, step):
    """The sandwich SD of n̂ (NaN where A is singular, see :data:`SINGULAR`); the
    reference of the compiled kernel."""
    n_grid = by_index.shape[0]
    up, down = np.minimum(best + 1, n_grid - 1), np.maximum(best - 1, 0)
    slope_f = (by_index[up] - by_index[down]) / ((up - down) * step)[:, None]  # ∂ log F/∂n at n̂, (N, J)
    fitted_f = by_index[best]
    b0, b1, _, _ = line_fit(x, y - fitted_f, weight)
    w = weight.astype(float)
    residual = np.where(weight, y - fitted_f - b0[:, None] - b1[:, None] * x, 0.0)
    q = w * (residual**2 + LOG_NOISE_FLOOR**2)
    terms = (np.ones_like(x), x, slope_f)
    a = np.empty((x.shape[0], 3, 3))
    b = np.empty((x.shape[0], 3, 3))
    for i in range(3):
        for k in range(i, 3):
            product = terms[i] * terms[k]
            a[:, i, k] = a[:, k, i] = (w * product).sum(axis=1)
            b[:, i, k] = b[:, k, i] = (q * product).sum(axis=1)
    ok = np.linalg.det(a) > SINGULAR * a[:, 0, 0] * a[:, 1, 1] * a[:, 2, 2]
    a_inv = np.linalg.inv(np.where(ok[:, None, None], a, np.eye(3)))
    var = np.einsum("ni,nij,nj->n", a_inv[:, 2], b, a_inv[:, 2])
    return np.where(ok, np.sqrt(np.maximum(var, 0.0)), np.nan)


def _direct_argmin(y, x, weight, log_f, by_index, ssd):
    """Grid position of the smallest directly fitted SSD, per curve.

    Only grid points whose closed-form SSD lies within a rounding margin of the
    smallest one can be the direct argmin. All of them are refitted directly,
    in batches of (curve, grid point) pairs, with ``log F(n, θi)`` (``log_f``,
    (G, J)) on the whole curve: the very arithmetic of the exhaustive grid, so
    that even a profile flat to rounding (a lobe of a few samples) gets the
    exhaustive grid's answer; ties go to the smaller index.
    """
    n_curves = ssd.shape[0]
    # Every term of the closed form is bounded by ``scale``; summing J of them in
    # floating point errs by at most about ``(J + 6)·ε·6·scale`` (< 4e-13·scale
    # for J = 241). The margin is 6 times that and stays tiny next to the SSD
    # steps between grid points.
    scale = (np.where(weight, y, 0.0) ** 2).sum(axis=1) + weight.sum(axis=1) * (by_index**2).max()
    margin = 36.0 * (y.shape[1] + 6) * np.finfo(float).eps * scale + 1e-300
    limit = ssd.min(axis=1) + margin
    row, cand = np.nonzero(ssd <= limit[:, None])
    best = np.full(n_curves, -1)
    if row.size == 0:
        return best
    if config.compiled():
        from ..kernels.refraction import direct_ssd_pairs

        direct = direct_ssd_pairs(*_contiguous(y, x, weight, log_f), row, cand)
    else:
        direct = np.empty(row.size)
        for start in range(0, row.size, _BATCH_PAIRS):
            r, c = row[start : start + _BATCH_PAIRS], cand[start : start + _BATCH_PAIRS]
            direct[start : start + r.size] = direct_ssd(y[r], x[r], weight[r], log_f[c])
    # per curve the smallest direct SSD, the smallest index on ties (``cand`` ascends within a row)
    key = np.lexsort((cand, direct, row))
    first = key[np.r_[True, row[key][1:] != row[key][:-1]]]
    finite = np.isfinite(direct[first])
    best[row[first][finite]] = cand[first][finite]
    return best


def _profile_interval(ssd, best, count, grid):
    """Profile interval of n around ``best`` (see :func:`estimate_refractive_index`)."""
    if config.compiled():
        from ..kernels.refraction import profile_bounds_curves

        low, high = profile_bounds_curves(
            np.ascontiguousarray(ssd), best, count.astype(np.int64), chdtri(1, 1.0 - INTERVAL_LEVEL), LOG_NOISE_FLOOR
        )
        return np.stack([grid[low], grid[high]], axis=1)
    n_curves, n_grid = ssd.shape
    dof = np.maximum(count - 3, 1)
    lowest = np.maximum(ssd[np.arange(n_curves), best], 0.0)
    variance = np.maximum(lowest / dof, LOG_NOISE_FLOOR**2)
    limit = lowest + chdtri(1, 1.0 - INTERVAL_LEVEL) * variance
    finite_max = np.where(np.isfinite(ssd), np.abs(ssd), 0.0).max(axis=1)
    inside = ssd <= np.maximum(limit, lowest + 1e-12 * finite_max)[:, None]
    inside[np.arange(n_curves), best] = True

    run = run_containing(inside, best)
    positions = np.arange(n_grid)
    low = np.where(run, positions, n_grid).min(axis=1)
    high = np.where(run, positions, -1).max(axis=1)
    return np.stack([grid[low], grid[high]], axis=1)
