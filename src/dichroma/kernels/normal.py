"""The normal equations of one point of the compiled fits, and their solution: the cost
and the Gauss–Newton blocks of :func:`dichroma.fitting.optimize.normal_blocks` in one
pass over the samples, the damped step through the Schur complement of the diagonal
block of the linear parameters (:func:`dichroma.fitting.optimize._solve_step`), and the
inverse information (:func:`dichroma.fitting.optimize.inverse_information`).

A point has ``B`` bands of ``J`` samples, a linear parameter per band (the diffuse
reflectance, on the basis ``cos θi``) and ``P`` nonlinear ones ``θ`` (the lobe's, then a
free tilt). Its arrays travel in tuples:

- the point ``pt = (values, use, censored, inv_s, known_n)``: (B, J) each, ``inv_s``
  (B,) the inverse noise SD, ``known_n`` (F,) the indices of a Fresnel factor or empty;
- the blocks ``eq = (g_lin (B), g (P), D (B), C (B, P), A (P, P))``;
- the workspace ``ws`` (:func:`workspace`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import lobes
from .lobes import TILT_UNIT
from .nll import NEGLIGIBLE_Z, censored_terms

#: Largest change of a (log) nonlinear parameter in one step (shared with
#: :mod:`dichroma.fitting.optimize`).
MAX_STEP = 1.0
_TINY = 2.2250738585072014e-308
#: Where the information of ``θ`` counts as singular to float64: a parameter whose information
#: the linear ones leave less than this share of (their elimination cancels it), or a
#: correlation matrix of determinant below it (the parameters nearly collinear). The
#: correlation matrix, not the matrix over its trace: the determinant of ``P`` uncorrelated
#: parameters of equal information over the trace is ``P**-P``, which is 1e-13 at ``P = 12``.
SINGULAR = 1e-13


@njit(cache=True)
def workspace(bands, n_params, incidence, n_factors):
    """Scratch arrays of one point over the light positions ``incidence`` (J,): 0 geometry
    (the light's own angles set: :func:`dichroma.kernels.lobes.light_angles`), 1 factors,
    2 constants, 3 band magnitudes, 4 the shape's derivatives (4, J), 5–6 the Schur system,
    7 inverse D, 8–9 the step, 10–11 a trial point, 12 the shape (J,), 13 its τ-derivative,
    14 one band's Jacobian columns (6, J) and 15 their columns of θ, 16–17 one band's ``ℓ'``
    and ``ℓ''`` (J,), 18 the weights of the measured samples (B, J), 19 the censored samples
    of each band (B, J) and 20 their counts (B,) (:func:`index_samples`), 21 one band's
    censored samples in a row: their ``z``, ``ℓ``, ``ℓ'`` and ``ℓ''`` (4, J), 22 the bands'
    ``ℓ'`` and ``ℓ''`` added (2, J), 23 the samples of 21 (J,) and 24 the sums of
    :func:`_one_band` (10,)."""
    n_samples = incidence.size
    geo = np.zeros((lobes.GEOMETRY_ROWS, n_samples))
    lobes.light_angles(incidence, geo)
    return (
        geo,
        np.zeros((2, max(n_factors, 1), n_samples)),
        np.zeros(8),
        np.ones(bands),
        np.zeros((4, n_samples)),
        np.zeros((n_params, n_params)),
        np.zeros(n_params),
        np.zeros(bands),
        np.zeros(bands),
        np.zeros(n_params),
        np.zeros(bands),
        np.zeros(n_params),
        np.zeros(n_samples),
        np.zeros(n_samples),
        np.zeros((6, n_samples)),
        np.zeros(6, np.int64),
        np.zeros(n_samples),
        np.zeros(n_samples),
        np.zeros((bands, n_samples)),
        np.zeros((bands, n_samples), np.int64),
        np.zeros(bands, np.int64),
        np.zeros((4, n_samples)),
        np.zeros((2, n_samples)),
        np.zeros(n_samples, np.int64),
        np.zeros(10),
    )


@njit(cache=True)
def index_samples(pt, ws):
    """The weights (1 or 0) of a point's measured samples and the list of its censored ones."""
    use, censored = pt[1], pt[2]
    weight, where, count = ws[18], ws[19], ws[20]
    for b in range(use.shape[0]):
        count[b] = 0
        for j in range(use.shape[1]):
            weight[b, j] = 1.0 if (use[b, j] and not censored[b, j]) else 0.0
            if use[b, j] and censored[b, j]:
                where[b, count[b]] = j
                count[b] += 1


@njit(cache=True)
def blocks(bands, n_params):
    """Empty normal-equation blocks ``eq``: ``g_lin``, ``g``, ``D``, ``C``, ``A`` and, where the
    evaluation formed it (a Torrance–Sparrow curve of one band: :func:`newton_entry`), the last
    entry of the curvature the Gauss–Newton matrix leaves out (NaN elsewhere)."""
    return (
        np.zeros(bands),
        np.zeros(n_params),
        np.zeros(bands),
        np.zeros((bands, n_params)),
        np.zeros((n_params, n_params)),
        np.full(1, np.nan),
    )


@njit(cache=True)
def copy_blocks(source, target):
    for k in range(source[0].size):
        target[0][k] = source[0][k]
        target[2][k] = source[2][k]
        for p in range(source[1].size):
            target[3][k, p] = source[3][k, p]
    for p in range(source[1].size):
        target[1][p] = source[1][p]
        for q in range(source[1].size):
            target[4][p, q] = source[4][p, q]
    target[5][0] = source[5][0]


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def dot(x, y):
    """``Σ x y``, the terms in any order (vectorised)."""
    total = 0.0
    for j in range(x.size):
        total += x[j] * y[j]
    return total


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _dot3(x, y, z):
    total = 0.0
    for j in range(x.size):
        total += x[j] * y[j] * z[j]
    return total


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _measured(values, weight, basis, factor, shape, linear, magnitude, inv_s, d1, d2):
    """``Σ ℓ`` of one band's measured samples (Gaussian), ``ℓ'`` and ``ℓ''`` into ``d1``,
    ``d2`` (0 at the others)."""
    total = 0.0
    s2 = inv_s * inv_s
    for j in range(values.size):
        mu = linear * basis[j] + magnitude * factor[j] * shape[j]
        z = (mu - values[j]) * inv_s
        w = weight[j]
        total += w * 0.5 * z * z
        d1[j] = w * z * inv_s
        d2[j] = w * s2
    return total


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _measured_blocks(values, weight, basis, factor, v, jv, alpha2, linear, inv_s, sums):
    """:func:`_measured` of one band whose shape has two columns of its own (``factor·jv[k]``,
    magnitude 1), with the sums of its normal equations in the same pass, into ``sums``:
    ``Σℓ'c``, ``Σℓ''c²``, ``Σℓ''c u₀``, ``Σℓ''c u₁``, ``Σℓ'u₀``, ``Σℓ'u₁``, ``Σℓ''u₀²``,
    ``Σℓ''u₀u₁``, ``Σℓ''u₁²`` (``c`` the basis, ``u`` the columns), and ``Σℓ'u₁α²`` (``alpha2``
    the geometry's ``α²`` row: :func:`newton_entry`): one pass over the samples instead of one
    for each sum."""
    total = 0.0
    s2 = inv_s * inv_s
    gl, dd, c0, c1, g0, g1, a00, a01, a11, n11 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    for j in range(values.size):
        f, x = factor[j], basis[j]
        z = (linear * x + f * v[j] - values[j]) * inv_s
        w = weight[j]
        total += w * 0.5 * z * z
        e1, e2 = w * z * inv_s, w * s2
        u0, u1 = f * jv[0, j], f * jv[1, j]
        gl += e1 * x
        dd += e2 * x * x
        c0 += e2 * x * u0
        c1 += e2 * x * u1
        g0 += e1 * u0
        g1 += e1 * u1
        a00 += e2 * u0 * u0
        a01 += e2 * u0 * u1
        a11 += e2 * u1 * u1
        n11 += e1 * u1 * alpha2[j]
    sums[0], sums[1], sums[2], sums[3], sums[4] = gl, dd, c0, c1, g0
    sums[5], sums[6], sums[7], sums[8], sums[9] = g1, a00, a01, a11, n11
    return total


@njit(cache=True, error_model="numpy")
def _one_band(pt, fixed, linear, ws, eq):
    """The cost and blocks of a point of one band whose lobe has two parameters of its own and
    one factor, its tilt given (the per-band fits of Torrance–Sparrow, Beckmann and GGX), once
    the shape is in ``ws``: :func:`_measured_blocks`, then the censored samples that count
    (:data:`NEGLIGIBLE_Z`) added to the sums one by one. The same sums as the general path of
    :func:`evaluate`, in another order."""
    values, inv_s = pt[0][0], pt[3][0]
    geo, fac, jv, v = ws[0], ws[1], ws[4], ws[12]
    weight, where, count, terms, active, sums = ws[18][0], ws[19][0], ws[20][0], ws[21], ws[23], ws[24]
    basis, factor = geo[lobes.C], fac[0, 0]
    lin = linear[0]
    cost = _measured_blocks(values, weight, basis, factor, v, jv, geo[lobes.A2], lin, inv_s, sums)
    censored_cost, n_censored = _counted_censored(
        values, where, count, basis, factor, v, lin, 1.0, inv_s, terms, active
    )
    cost += censored_cost
    for k in range(n_censored):
        j = active[k]
        e1, e2 = terms[2, k], terms[3, k]
        x, u0, u1 = basis[j], factor[j] * jv[0, j], factor[j] * jv[1, j]
        sums[0] += e1 * x
        sums[1] += e2 * x * x
        sums[2] += e2 * x * u0
        sums[3] += e2 * x * u1
        sums[4] += e1 * u0
        sums[5] += e1 * u1
        sums[6] += e2 * u0 * u0
        sums[7] += e2 * u0 * u1
        sums[8] += e2 * u1 * u1
        sums[9] += e1 * u1 * geo[lobes.A2, j]
    g_lin, g, d, c, a, _ = eq
    held = fixed[0]
    g_lin[0] = 0.0 if held else sums[0]
    d[0] = 0.0 if held else sums[1]
    c[0, 0] = 0.0 if held else sums[2]
    c[0, 1] = 0.0 if held else sums[3]
    g[0], g[1] = sums[4], sums[5]
    a[0, 0], a[0, 1], a[1, 0], a[1, 1] = sums[6], sums[7], sums[7], sums[8]
    return cost


@njit(cache=True, error_model="numpy")
def _counted_censored(values, where, count, basis, factor, v, linear, magnitude, inv_s, terms, active):
    """``Σ ℓ`` of one band's censored samples (``where[:count]``) whose terms count
    (:data:`NEGLIGIBLE_Z`), and their number: their indices in a row into ``active``, their
    ``z``, ``ℓ``, ``ℓ'`` and ``ℓ''`` into ``terms`` (:func:`_censored`)."""
    n = 0
    for k in range(count):
        j = where[k]
        z = (linear * basis[j] + magnitude * factor[j] * v[j] - values[j]) * inv_s
        active[n] = j
        terms[0, n] = z
        n += np.int64(not z >= NEGLIGIBLE_Z)  # no branch; a NaN z is kept
    return _censored(terms, n, inv_s), n


@njit(cache=True, error_model="numpy")
def _censored(terms, n, inv_s):
    """``Σ ℓ`` of ``n`` censored samples whose ``z`` are ``terms[0, :n]``, each ``ℓ``, ``ℓ'``
    and ``ℓ''`` into ``terms[1:, :n]``: a loop over contiguous samples, which vectorises."""
    for k in range(n):
        terms[1, k], terms[2, k], terms[3, k] = censored_terms(terms[0, k], inv_s)
    return _sum(terms[1], n)


@njit(cache=True, error_model="numpy", fastmath={"reassoc"})
def _sum(x, n):
    total = 0.0
    for k in range(n):
        total += x[k]
    return total


@njit(cache=True, inline="always")
def _shape_column(kind, k, band, bands, r, factor, jv, columns, cols):
    """Column ``k`` of the shape's derivatives of one band (magnitude ``r``, ``factor`` (J,))."""
    cols[k] = lobes.entry(kind, k, band, bands)
    row = columns[k]
    for j in range(row.size):
        row[j] = r * factor[j] * jv[k, j]


@njit(cache=True, error_model="numpy")
def _add_to(total, x):
    for j in range(x.size):
        total[j] += x[j]


@njit(cache=True, error_model="numpy")
def evaluate(kind, free_tilt, incidence, tau, pt, fixed, linear, theta, ws, derivs, eq):
    """The cost of one point at ``(linear, theta)``; with ``derivs`` also its blocks ``eq``
    (a linear parameter ``fixed`` has none). With a free tilt the geometry is set at the
    tilt in ``theta``; otherwise it is the one ``ws`` holds (at ``tau``), with the samples
    of :func:`index_samples`. Sums over samples run in any order."""
    values, use, censored, inv_s, known_n = pt
    geo, fac, consts, band_scale, jv = ws[0], ws[1], ws[2], ws[3], ws[4]
    v, v_tilt, columns, cols, d1, d2 = ws[12], ws[13], ws[14], ws[15], ws[16], ws[17]
    weight, where, count, terms, active = ws[18], ws[19], ws[20], ws[21], ws[23]
    bands, n_samples = values.shape
    n_params = theta.size
    if free_tilt:
        lobes.set_geometry(kind, incidence, theta[n_params - 1] * TILT_UNIT, known_n, geo, fac)
    lobes.prepare(kind, theta, bands, consts, band_scale)
    n_shape = lobes.shapes(kind, geo, consts, v, jv, v_tilt)
    per_band = fac.shape[1] > 1
    if derivs and bands == 1 and n_params == 2 and n_shape == 2 and not per_band and kind != lobes.COLOURED:
        cost = _one_band(pt, fixed, linear, ws, eq)
        # Torrance–Sparrow's ∂²v/∂(log σ)² = (4q² − 4q)v, q = α²/σ²: Σℓ'·that = 2Σℓ'u₁q − 2Σℓ'u₁
        eq[5][0] = 2.0 * consts[1] * ws[24][9] - 2.0 * ws[24][5] if kind == lobes.TORRANCE_SPARROW else math.nan
        return cost
    g_lin, g, d, c, a, newton = eq
    # r = 1 and one factor (all but the coloured lobe and a Fresnel factor per band): the shape's
    # columns are every band's, and their blocks are sums over the bands' ℓ', ℓ'' added first
    shared = not per_band and kind != lobes.COLOURED
    total_d1, total_d2 = (d1, d2) if bands == 1 else (ws[22][0], ws[22][1])
    if derivs:
        newton[0] = math.nan
        g_lin[:] = 0.0
        g[:] = 0.0
        d[:] = 0.0
        c[:] = 0.0
        a[:] = 0.0
        if shared:
            total_d1[:] = 0.0
            total_d2[:] = 0.0
            for k in range(n_shape):
                _shape_column(kind, k, 0, bands, 1.0, fac[0, 0], jv, columns, cols)
    basis = geo[lobes.C]
    cost = 0.0
    for b in range(bands):
        k_f = b if per_band else 0
        factor = fac[0, k_f]
        s, lin, r = inv_s[b], linear[b], band_scale[b]
        cost += _measured(values[b], weight[b], basis, factor, v, lin, r, s, d1, d2)
        # the censored samples whose terms count (NEGLIGIBLE_Z), in a row; the others keep
        # the zeros _measured gave them (their weight is 0)
        censored_cost, n_censored = _counted_censored(
            values[b], where[b], count[b], basis, factor, v, lin, r, s, terms, active
        )
        cost += censored_cost
        for k in range(n_censored):
            j = active[k]
            d1[j], d2[j] = terms[2, k], terms[3, k]
        if not derivs:
            continue
        if not shared:
            for k in range(n_shape):
                _shape_column(kind, k, b, bands, r, factor, jv, columns, cols)
        n_cols = n_shape
        if free_tilt:
            cols[n_cols] = n_params - 1
            d_factor = fac[1, k_f]
            for j in range(n_samples):
                columns[n_cols, j] = r * (factor[j] * v_tilt[j] + d_factor[j] * v[j]) + lin * geo[lobes.DC, j]
            n_cols += 1
        if not fixed[b]:
            g_lin[b] += dot(d1, basis)
            d[b] += _dot3(d2, basis, basis)
            for k in range(n_cols):
                c[b, cols[k]] += _dot3(d2, basis, columns[k])
        if shared and bands > 1:
            _add_to(total_d1, d1)
            _add_to(total_d2, d2)
        # the band's own columns (all, or the tilt's) against every column
        for k in range(0 if not shared else n_shape, n_cols):
            p = cols[k]
            g[p] += dot(d1, columns[k])
            for m in range(0, k + 1):
                a[cols[m], p] += _dot3(d2, columns[m], columns[k])
    if derivs and shared:
        for k in range(n_shape):
            p = cols[k]
            g[p] += dot(total_d1, columns[k])
            for m in range(0, k + 1):
                a[cols[m], p] += _dot3(total_d2, columns[m], columns[k])
    if derivs:
        for p in range(n_params):
            for q in range(p):
                a[p, q] = a[q, p]
    return cost


@njit(cache=True, error_model="numpy")
def _gauss_solve(s, rhs, n):
    """Solve ``s x = rhs`` in place (``rhs`` becomes ``x``) by elimination with partial pivoting."""
    for k in range(n):
        pivot = k
        for i in range(k + 1, n):
            if abs(s[i, k]) > abs(s[pivot, k]):
                pivot = i
        if pivot != k:
            for m in range(n):
                s[k, m], s[pivot, m] = s[pivot, m], s[k, m]
            rhs[k], rhs[pivot] = rhs[pivot], rhs[k]
        for i in range(k + 1, n):
            f = s[i, k] / s[k, k]
            for m in range(k + 1, n):
                s[i, m] -= f * s[k, m]
            rhs[i] -= f * rhs[k]
    for k in range(n - 1, -1, -1):
        total = rhs[k]
        for m in range(k + 1, n):
            total -= s[k, m] * rhs[m]
        rhs[k] = total / s[k, k]


@njit(cache=True, error_model="numpy")
def predicted_decrease(eq, h_lin, h_theta, held):
    """``−gᵀh − ½ hᵀHh`` of the blocks ``eq``: the fall of the cost their quadratic model
    predicts for the step ``h`` (:func:`dichroma.fitting.optimize.predicted_decrease`), without
    the parameter ``held`` (or −1), whose blocks the reference does not have."""
    g_lin, g, d, c, a, _ = eq
    bands, n_params = c.shape
    first, quadratic = 0.0, 0.0
    for b in range(bands):
        cross = 0.0
        for p in range(n_params):
            if p != held:
                cross += c[b, p] * h_theta[p]
        first += g_lin[b] * h_lin[b]
        quadratic += d[b] * h_lin[b] * h_lin[b] + 2.0 * h_lin[b] * cross
    for p in range(n_params):
        if p == held:
            continue
        first += g[p] * h_theta[p]
        for q in range(n_params):
            if q != held:
                quadratic += h_theta[p] * a[p, q] * h_theta[q]
    return -first - 0.5 * quadratic


@njit(cache=True, inline="always")
def newton_entry(eq, p, q):
    """Entry ``(p, q)`` of ``Σ ℓ' ∂²μ/∂θ∂θ``, the curvature the Gauss–Newton matrix ``A`` leaves
    out, of a Torrance–Sparrow curve of one band (:func:`blocks`): with ``v = e^{log Rs − q}``,
    ``q = α²/σ²``, the second derivatives of the shape in ``(log Rs, log σ)`` are ``v``, ``2qv``
    and ``(4q² − 4q)v``, so the first two entries are the gradient's own."""
    return eq[1][p + q] if p + q < 2 else eq[5][0]


@njit(cache=True, error_model="numpy")
def step(eq, lam, held, theta, lower, upper, ws, newton):
    """The damped step ``(H + λ diag H) δ = −g`` into ``ws`` (``d_lin``, ``d_theta``),
    at most :data:`MAX_STEP` in any nonlinear parameter; ``held`` (or −1) takes none, nor
    does a parameter on a bound of the box (``lower``, ``upper``) that the quadratic model
    pulls out of it (:func:`dichroma.fitting.optimize._pinned`). With ``newton``, where the
    blocks hold it, ``H`` is Newton's: ``A`` plus :func:`newton_entry`."""
    g_lin, g, d, c, a, _ = eq
    s, rhs, inv_d, d_lin, d_theta = ws[5], ws[6], ws[7], ws[8], ws[9]
    bands, n_params = c.shape
    newton = newton and math.isfinite(eq[5][0])
    for b in range(bands):
        damped = d[b] * (1.0 + lam)
        inv_d[b] = 1.0 / damped if damped > 0 else 0.0
    trace = 0.0
    for p in range(n_params):
        if p != held:
            trace += a[p, p] + (newton_entry(eq, p, p) if newton else 0.0)
    for p in range(n_params):
        total = -g[p]
        for b in range(bands):
            total += c[b, p] * inv_d[b] * g_lin[b]
        rhs[p] = total
        for q in range(n_params):
            total = a[p, q] + (newton_entry(eq, p, q) if newton else 0.0)
            for b in range(bands):
                total -= c[b, p] * inv_d[b] * c[b, q]
            s[p, q] = total
        s[p, p] += lam * (a[p, p] + (newton_entry(eq, p, p) if newton else 0.0)) + 1e-15 * trace + 1e-300
    for p in range(n_params):  # the Schur complement of the free parameters is its submatrix
        out = (theta[p] <= lower[p] and rhs[p] < 0) or (theta[p] >= upper[p] and rhs[p] > 0)
        if p == held or out:
            for q in range(n_params):
                s[p, q] = 0.0
                s[q, p] = 0.0
            s[p, p] = 1.0
            rhs[p] = 0.0
    _gauss_solve(s, rhs, n_params)
    largest = 0.0
    for p in range(n_params):
        d_theta[p] = rhs[p]
        largest = max(largest, abs(rhs[p]))
    shrink = min(1.0, MAX_STEP / max(largest, _TINY))
    for b in range(bands):
        total = g_lin[b]
        for p in range(n_params):
            total += c[b, p] * d_theta[p]
        d_lin[b] = -total * inv_d[b] * shrink
    for p in range(n_params):
        d_theta[p] *= shrink


@njit(cache=True, error_model="numpy")
def inverse_information(eq, ws, var_linear, cov):
    """Variances of the linear parameters (B,) and covariance of ``θ`` (P, P) into the
    given arrays, NaN where singular (there the linear ones get the variance they would
    have with ``θ`` known)."""
    _, _, d, c, a, _ = eq
    s, inv_d = ws[5], ws[7]
    bands, n_params = c.shape
    for b in range(bands):
        inv_d[b] = 1.0 / d[b] if d[b] > 0 else 0.0
    ok = True
    for p in range(n_params):
        for q in range(n_params):
            total = a[p, q]
            for b in range(bands):
                total -= c[b, p] * inv_d[b] * c[b, q]
            s[p, q] = total
        ok = ok and s[p, p] > SINGULAR * a[p, p] and s[p, p] > 0.0
    # the determinant of the correlation matrix of s by elimination on a copy (SINGULAR),
    # then the inverse column by column
    work = s.copy()
    if ok:
        for p in range(n_params):
            for q in range(n_params):
                work[p, q] = s[p, q] / (math.sqrt(s[p, p]) * math.sqrt(s[q, q]))  # no overflow
    det = 1.0
    for k in range(n_params):
        if not ok:
            break
        pivot = k
        for i in range(k + 1, n_params):
            if abs(work[i, k]) > abs(work[pivot, k]):
                pivot = i
        if pivot != k:
            for m in range(n_params):
                work[k, m], work[pivot, m] = work[pivot, m], work[k, m]
            det = -det
        det *= work[k, k]
        if work[k, k] == 0.0:
            break
        for i in range(k + 1, n_params):
            f = work[i, k] / work[k, k]
            for m in range(k + 1, n_params):
                work[i, m] -= f * work[k, m]
    ok = ok and abs(det) > SINGULAR
    column = np.empty(n_params)
    for q in range(n_params):
        if not ok:
            cov[:, q] = np.nan
            continue
        for p in range(n_params):
            column[p] = 1.0 if p == q else 0.0
        _gauss_solve(s.copy(), column, n_params)
        cov[:, q] = column
    for b in range(bands):
        if not d[b] > 0:
            var_linear[b] = np.nan
            continue
        quad = 0.0
        if ok:
            for p in range(n_params):
                for q in range(n_params):
                    quad += c[b, p] * cov[p, q] * c[b, q]
        var_linear[b] = inv_d[b] + quad * inv_d[b] * inv_d[b]


@njit(cache=True, inline="always")
def finite(x):
    return not (math.isnan(x) or math.isinf(x))
