"""Starting points of the nonlinear fits: the li2007 estimate, or where it fits worse,
the best of a closed-form grid over σ (Torrance–Sparrow)."""

from __future__ import annotations

import numpy as np

from .. import config

#: Rs below this fraction of the curve's scale counts as no specular lobe.
RS_FLOOR = 1e-9
#: σ (degrees) of the closed-form grid that checks the li2007 start.
SIGMA_GRID = np.geomspace(1.0, 60.0, 16)


def better_start(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale):
    """The li2007 start, or where it fits worse, the best of a σ grid (Torrance–Sparrow).

    For a fixed σ the model is linear in ``Rd`` (per band) and ``Rs`` (shared), so
    every grid σ gets its best ``Rd``, ``Rs`` and SSR over the unsaturated samples
    (``free``, weights ``inv_var`` (N, B)) in closed form, with a few matrix products
    over points that share their geometry. The two starts are then compared by that
    SSR plus, at the saturated samples (``reached``), the squared shortfall of the
    model below the ceiling. The li2007 start can be far off (broad lobes bias its
    Rd, SPEC §4) and lead the solver to a worse local minimum; the grid covers
    the whole range of σ.
    """
    n_points, bands, _ = values.shape
    if lobe.factor.shape[1] != 1:  # a Fresnel factor per band: keep the li2007 start
        return rd0, theta0
    diffuse = basis is not None
    if config.compiled():
        return _better_start_compiled(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale)
    weight, clipped = free * inv_var[:, :, None], reached * inv_var[:, :, None]
    y2 = (weight * values**2).sum(axis=2)
    best = np.full(n_points, np.inf)
    rd_best, rs_best, sigma_best = rd0.copy(), np.exp(theta0[:, 0]), np.exp(theta0[:, 1])
    _, groups = np.unique(tilt, return_inverse=True)
    flat = lambda a: a.reshape(-1, a.shape[-1])  # one 2-D product, not many small ones
    product = lambda a, b: (flat(a) @ b.T).reshape(a.shape[:-1] + (b.shape[0],))
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g) if groups.max() > 0 else slice(None)  # one geometry: no copies
        first = np.arange(n_points)[rows][0]
        alpha2, factor = lobe.angles(first)
        shapes = np.exp(-alpha2[0][None, :] / SIGMA_GRID[:, None] ** 2) * factor[0]  # (G, J)
        w, y = weight[rows], values[rows]
        s_ff = product(w, shapes**2)  # (n, B, G)
        wy = w * y
        s_fy = product(wy, shapes)
        if diffuse:
            c = basis[rows][:, None, :]
            wc = w * c
            s_cc = (wc * c).sum(axis=2)[:, :, None]
            s_cy = (wy * c).sum(axis=2)[:, :, None]
            s_cf = product(wc, shapes)
            inv = np.divide(1.0, s_cc, out=np.zeros_like(s_cc), where=s_cc > 0)
            num = (s_fy - s_cf * s_cy * inv).sum(axis=1)  # (n, G)
            den = (s_ff - s_cf**2 * inv).sum(axis=1)
            base = (y2[rows] - (s_cy**2 * inv)[:, :, 0]).sum(axis=1)[:, None]
        else:
            num, den, base = s_fy.sum(axis=1), s_ff.sum(axis=1), y2[rows].sum(axis=1)[:, None]
        rs = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
        ssr = np.where(rs > 0, base - rs * num, np.inf)
        pick = np.argmin(ssr, axis=1)
        k = np.arange(pick.size)
        best[rows] = ssr[k, pick]
        rs_best[rows], sigma_best[rows] = rs[k, pick], SIGMA_GRID[pick]
        if diffuse:
            rd_best[rows] = (s_cy[:, :, 0] - s_cf[k, :, pick] * rs_best[rows, None]) * inv[:, :, 0]
    grid = np.stack([np.log(np.maximum(rs_best, RS_FLOOR * scale)), np.log(sigma_best)], axis=1)

    def misfit(rows, rd, theta):
        """SSR over the unsaturated samples plus the squared shortfall below reached ceilings."""
        mu = _grid_model(lobe, rows, rd, theta, basis)
        short = np.minimum(mu - values[rows], 0.0)
        return (weight[rows] * (values[rows] - mu) ** 2 + clipped[rows] * short**2).sum(axis=(1, 2))

    everything = np.arange(n_points)
    current = misfit(everything, rd0, theta0)
    maybe = np.flatnonzero(np.isfinite(best) & (best < current))  # the grid's SSR alone already loses elsewhere
    switch = np.zeros(n_points, bool)
    if maybe.size:
        switch[maybe] = misfit(maybe, rd_best[maybe], grid[maybe]) < current[maybe]
    return np.where(switch[:, None], rd_best, rd0), np.where(switch[:, None], grid, theta0)


def _better_start_compiled(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale):
    """The same choice as :func:`better_start`, in :func:`dichroma.kernels.starts.better_starts`
    (the lobe's geometry is the bands' own: ``lobe.factor`` has one band, checked above)."""
    from ..kernels.starts import better_starts

    n_points, _, n_samples = values.shape
    _, firsts, group = np.unique(tilt, return_index=True, return_inverse=True)
    alpha2, factor = lobe.angles(firsts)
    shapes = np.exp(-alpha2[:, 0][:, None, :] / SIGMA_GRID[None, :, None] ** 2) * factor[:, 0][:, None, :]
    every = np.arange(n_points)
    rows_of = lambda which: every if which is None else which.astype(np.int64)  # noqa: E731
    # the curves' arrays over (points, bands, samples); the lobe's geometries, shared by the bands
    full = lambda a: np.ascontiguousarray(np.broadcast_to(a, values.shape))  # noqa: E731
    rd, theta = better_starts(
        full(values),
        full(free),
        full(reached),
        np.ascontiguousarray(np.broadcast_to(inv_var, values.shape[:2])),
        np.ascontiguousarray(basis) if basis is not None else np.zeros((n_points, n_samples)),
        np.ascontiguousarray(lobe.alpha2[:, 0]),
        rows_of(lobe.which),
        np.ascontiguousarray(lobe.factor[:, 0]),
        rows_of(lobe.factor_which),
        shapes,
        group.astype(np.int64),
        SIGMA_GRID,
        basis is not None,
        np.ascontiguousarray(np.broadcast_to(rd0, values.shape[:2]), dtype=float)
        if basis is not None
        else np.zeros(values.shape[:2]),
        np.ascontiguousarray(theta0),
        RS_FLOOR * scale,
    )
    return (rd if basis is not None else rd0), theta


def _grid_model(lobe, rows, rd, theta, basis):
    """The model of the points ``rows`` at a start."""
    shared, _ = lobe(theta, rows, False)
    return shared if basis is None else shared + rd[:, :, None] * basis[rows][:, None, :]
