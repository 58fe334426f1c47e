"""Compiled (Numba) Levenberg–Marquardt for the most common fit: one curve, the
Torrance–Sparrow lobe with or without a Lambertian term, per wavelength.

It runs the algorithm of :mod:`dichroma.fitting.optimize` step for step (the same
damping schedule, Schur-complement step, box clipping, stopping rules and
restarts) in one fused loop per curve, parallel over curves, instead of NumPy
passes over all curves with their temporaries. :mod:`dichroma.fitting.optimize` stays
the readable reference; tests hold the two to the same answers.

Parameters of a curve: ``x = (Rd, log Rs, log σ)``; without the diffuse term
``Rd`` stays 0.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

#: The solver's constants, shared with the reference :mod:`dichroma.fitting.optimize`.
#: Damping at the start, and the factors that shrink it after a successful step
#: and grow it after a failed one.
_LAMBDA0, _SHRINK, _GROW = 1e-3, 1.0 / 3.0, 4.0
#: Damping beyond which a point counts as stationary (no step lowers the cost).
_LAMBDA_MAX = 1e12
#: Largest change of a (log) nonlinear parameter in one step.
MAX_STEP = 1.0
#: Undamped steps that finish each solution, and the largest relative size they may have.
POLISH_STEPS = 4
POLISH_SIZE = 1e-6

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_SQRT_HALF = math.sqrt(0.5)


@njit(cache=True, inline="always")
def _log_ndtr(z):
    """log Φ(z): through erfc down to z = −20, then the asymptotic series (error < 1e-16 there)."""
    if z > -20.0:
        return math.log(0.5 * math.erfc(-z * _SQRT_HALF))
    inv = 1.0 / (z * z)
    series = 1.0 - inv * (1.0 - inv * (3.0 - inv * (15.0 - inv * (105.0 - inv * 945.0))))
    return -0.5 * z * z - math.log(-z) - _HALF_LOG_2PI + math.log(series)


@njit(cache=True)
def _terms(row, rd, log_rs, log_sigma, values, use, censored, noise, basis, alpha2, factor, derivs, out):
    """Cost of one curve; with ``derivs``, ``out`` = (g_lin, g_a, g_b, D, C_a, C_b, A_aa, A_ab, A_bb)."""
    s = noise[row]
    inv_s = 1.0 / s
    rs = math.exp(log_rs)
    e2b = math.exp(-2.0 * log_sigma)
    cost = 0.0
    if derivs:
        for k in range(9):
            out[k] = 0.0
    for j in range(values.shape[1]):
        if not use[row, j]:
            continue
        q = alpha2[row, j] * e2b
        lobe = rs * math.exp(-q) * factor[row, j]
        b = basis[row, j]
        mu = rd * b + lobe
        z = (mu - values[row, j]) * inv_s
        if censored[row, j]:
            log_phi = _log_ndtr(z)
            cost -= log_phi
            if derivs:
                lam = math.exp(-0.5 * z * z - _HALF_LOG_2PI - log_phi)
                d1 = -lam * inv_s
                d2 = lam * (z + lam) * inv_s * inv_s
        else:
            cost += 0.5 * z * z
            if derivs:
                d1 = z * inv_s
                d2 = inv_s * inv_s
        if derivs:
            ja = lobe
            jb = 2.0 * q * lobe
            out[0] += d1 * b
            out[1] += d1 * ja
            out[2] += d1 * jb
            out[3] += d2 * b * b
            out[4] += d2 * b * ja
            out[5] += d2 * b * jb
            out[6] += d2 * ja * ja
            out[7] += d2 * ja * jb
            out[8] += d2 * jb * jb
    return cost


@njit(cache=True, inline="always")
def _step(eq, lam, diffuse):
    """The damped step (Rd, log Rs, log σ) through the Schur complement of the Rd entry."""
    g_lin, g_a, g_b, d, c_a, c_b, a_aa, a_ab, a_bb = eq[0], eq[1], eq[2], eq[3], eq[4], eq[5], eq[6], eq[7], eq[8]
    if not diffuse:
        g_lin, d, c_a, c_b = 0.0, 0.0, 0.0, 0.0
    d_damped = d * (1.0 + lam)
    inv_d = 1.0 / d_damped if d_damped > 0 else 0.0
    ridge = 1e-15 * (a_aa + a_bb) + 1e-300
    s_aa = a_aa + lam * a_aa + ridge - c_a * inv_d * c_a
    s_ab = a_ab - c_a * inv_d * c_b
    s_bb = a_bb + lam * a_bb + ridge - c_b * inv_d * c_b
    r_a = -g_a + c_a * inv_d * g_lin
    r_b = -g_b + c_b * inv_d * g_lin
    det = s_aa * s_bb - s_ab * s_ab
    step_a = (s_bb * r_a - s_ab * r_b) / det
    step_b = (s_aa * r_b - s_ab * r_a) / det
    step_lin = -(g_lin + c_a * step_a + c_b * step_b) * inv_d
    return step_lin, step_a, step_b


@njit(cache=True)
def _polish(row, x, cost, values, use, censored, noise, basis, alpha2, factor, lower, upper, diffuse, scale, eq, trial):
    """:func:`dichroma.fitting.optimize._polish` for one curve; returns the cost at ``x`` (updated in place)."""
    for _ in range(POLISH_STEPS):
        _terms(row, x[0], x[1], x[2], values, use, censored, noise, basis, alpha2, factor, True, eq)
        step_lin, step_a, step_b = _step(eq, 0.0, diffuse)
        new_rd, new_a, new_b = x[0] + step_lin, x[1] + step_a, x[2] + step_b
        small = (
            abs(step_a) <= POLISH_SIZE * (abs(x[1]) + POLISH_SIZE)
            and abs(step_b) <= POLISH_SIZE * (abs(x[2]) + POLISH_SIZE)
            and abs(step_lin) <= POLISH_SIZE * (abs(x[0]) + scale)
        )
        inside = lower[row, 0] <= new_a <= upper[row, 0] and lower[row, 1] <= new_b <= upper[row, 1]
        if not (small and inside):
            break
        new_cost = _terms(row, new_rd, new_a, new_b, values, use, censored, noise, basis, alpha2, factor, False, trial)
        if not new_cost <= cost * (1 + 1e-12):
            break
        x[0], x[1], x[2] = new_rd, new_a, new_b
        cost = new_cost
    return cost


@njit(cache=True)
def _minimise(
    row, x, values, use, censored, noise, basis, alpha2, factor, lower, upper, diffuse, max_iter, xtol, ftol, scale, eq
):
    """LM iterations for one curve from ``x`` (updated in place); returns (cost, iterations, converged).

    A candidate is evaluated with its derivatives in one pass (into ``trial``),
    which become the current ones when it is accepted."""
    lam = _LAMBDA0
    trial = np.empty(9)
    cost = _terms(row, x[0], x[1], x[2], values, use, censored, noise, basis, alpha2, factor, True, eq)
    iterations = 0
    converged = False
    for _ in range(max_iter):
        step_lin, step_a, step_b = _step(eq, lam, diffuse)
        largest = max(abs(step_a), abs(step_b))
        if largest > MAX_STEP:
            shrink = MAX_STEP / largest
            step_a, step_b, step_lin = step_a * shrink, step_b * shrink, step_lin * shrink
        new_a = min(max(x[1] + step_a, lower[row, 0]), upper[row, 0])
        new_b = min(max(x[2] + step_b, lower[row, 1]), upper[row, 1])
        new_rd = x[0] + step_lin
        new_cost = _terms(row, new_rd, new_a, new_b, values, use, censored, noise, basis, alpha2, factor, True, trial)
        better = math.isfinite(new_cost) and new_cost <= cost
        tiny = (
            abs(new_a - x[1]) <= xtol * (abs(x[1]) + xtol)
            and abs(new_b - x[2]) <= xtol * (abs(x[2]) + xtol)
            and abs(step_lin) <= xtol * (abs(x[0]) + 1e-6 * scale)
        )
        flat = cost - new_cost <= ftol * cost
        iterations += 1
        if better:
            x[0], x[1], x[2] = new_rd, new_a, new_b
            cost = new_cost
            lam = max(lam * _SHRINK, 1e-12)
            eq[:] = trial
        else:
            lam *= _GROW
        if (better and (tiny or flat)) or lam > _LAMBDA_MAX:
            converged = True
            break
    return cost, iterations, converged


@njit(parallel=True, cache=True)
def solve_curves(
    values, use, censored, noise, basis, alpha2, factor, x0, lower, upper, restarts, diffuse, max_iter, xtol, ftol
):
    """Fit every curve ``(N, J)``; ``x0`` (N, 3) = (Rd, log Rs, log σ), ``restarts`` (R, N, 2)
    further starts of (log Rs, log σ) for curves ending on a bound or unconverged.

    Returns ``x`` (N, 3), ``cost``, ``iterations``, ``converged``, the variance of
    ``Rd`` (N,) and the covariance of (log Rs, log σ) (N, 2, 2) from the
    Gauss–Newton matrix at the solution (NaN where singular), and the RMS residual
    over the unsaturated samples (N,).
    """
    n = values.shape[0]
    x = x0.copy()
    cost = np.empty(n)
    iterations = np.zeros(n, np.int32)
    converged = np.zeros(n, np.bool_)
    var_lin = np.full(n, np.nan)
    cov = np.full((n, 2, 2), np.nan)
    rmse = np.full(n, np.nan)
    for row in prange(n):
        eq = np.empty(9)
        trial = np.empty(3)
        polish = np.empty(9)
        scale = 0.0
        for j in range(values.shape[1]):
            if use[row, j]:
                scale = max(scale, abs(values[row, j]))
        scale += 2.2250738585072014e-308
        for p in range(2):
            x[row, p + 1] = min(max(x[row, p + 1], lower[row, p]), upper[row, p])
        c, it, ok = _minimise(
            row,
            x[row],
            values,
            use,
            censored,
            noise,
            basis,
            alpha2,
            factor,
            lower,
            upper,
            diffuse,
            max_iter,
            xtol,
            ftol,
            scale,
            eq,
        )
        for r in range(restarts.shape[0]):
            on_bound = False
            for p in range(2):
                if abs(x[row, p + 1] - lower[row, p]) <= 1e-6 or abs(x[row, p + 1] - upper[row, p]) <= 1e-6:
                    on_bound = True
            if ok and not on_bound:
                break
            trial[0] = x0[row, 0]
            for p in range(2):
                trial[p + 1] = min(max(restarts[r, row, p], lower[row, p]), upper[row, p])
            c2, it2, ok2 = _minimise(
                row,
                trial,
                values,
                use,
                censored,
                noise,
                basis,
                alpha2,
                factor,
                lower,
                upper,
                diffuse,
                max_iter,
                xtol,
                ftol,
                scale,
                eq,
            )
            it += it2
            if c2 < c or (ok2 and not ok and c2 <= c * (1 + 1e-12)):
                x[row, 0], x[row, 1], x[row, 2] = trial[0], trial[1], trial[2]
                c, ok = c2, ok2
        c = _polish(
            row,
            x[row],
            c,
            values,
            use,
            censored,
            noise,
            basis,
            alpha2,
            factor,
            lower,
            upper,
            diffuse,
            scale,
            eq,
            polish,
        )
        cost[row], iterations[row], converged[row] = c, it, ok
        _terms(row, x[row, 0], x[row, 1], x[row, 2], values, use, censored, noise, basis, alpha2, factor, True, eq)
        d, c_a, c_b, a_aa, a_ab, a_bb = eq[3], eq[4], eq[5], eq[6], eq[7], eq[8]
        if not diffuse:
            d, c_a, c_b = 0.0, 0.0, 0.0
        inv_d = 1.0 / d if d > 0 else 0.0
        s_aa = a_aa - c_a * inv_d * c_a
        s_ab = a_ab - c_a * inv_d * c_b
        s_bb = a_bb - c_b * inv_d * c_b
        norm = max(abs(s_aa) + abs(s_bb), 2.2250738585072014e-308)
        det = s_aa * s_bb - s_ab * s_ab
        if d > 0:  # with the lobe's covariance added below when it is determined
            var_lin[row] = inv_d
        if abs(det / (norm * norm)) > 1e-13:
            cov[row, 0, 0] = s_bb / det
            cov[row, 1, 1] = s_aa / det
            cov[row, 0, 1] = -s_ab / det
            cov[row, 1, 0] = -s_ab / det
            if d > 0:
                quad = c_a * (cov[row, 0, 0] * c_a + cov[row, 0, 1] * c_b) + c_b * (
                    cov[row, 1, 0] * c_a + cov[row, 1, 1] * c_b
                )
                var_lin[row] = inv_d + quad * inv_d * inv_d
        rs, e2b = math.exp(x[row, 1]), math.exp(-2.0 * x[row, 2])
        total, count = 0.0, 0
        for j in range(values.shape[1]):
            if use[row, j] and not censored[row, j]:
                r = values[row, j] - x[row, 0] * basis[row, j] - rs * math.exp(-alpha2[row, j] * e2b) * factor[row, j]
                total += r * r
                count += 1
        if count > 0:
            rmse[row] = math.sqrt(total / count)
    return x, cost, iterations, converged, var_lin, cov, rmse


@njit(parallel=True, cache=True)
def better_starts(
    values, free, clipped, inv_var, basis, alpha2, factor, shapes, group, grid, diffuse, rd0, theta0, floor
):
    """:func:`dichroma.fitting.starts.better_start` for one-band curves, fused per curve.

    ``free``/``clipped`` (N, J) mark unsaturated and saturated lit samples;
    ``shapes`` (T, G, J) hold ``exp(−α²/σ²)·factor`` for each geometry ``group``
    of the curves and each ``grid`` σ. Returns the chosen ``rd`` (N,) and ``θ`` (N, 2).
    """
    n, n_samples = values.shape
    n_grid = grid.size
    rd_out = rd0.copy()
    theta_out = theta0.copy()
    for row in prange(n):
        w = inv_var[row]
        s_cc = 0.0
        s_cy = 0.0
        s_yy = 0.0
        for j in range(n_samples):
            if free[row, j]:
                y = values[row, j]
                c = basis[row, j]
                s_cc += w * c * c
                s_cy += w * c * y
                s_yy += w * y * y
        inv = 1.0 / s_cc if (diffuse and s_cc > 0) else 0.0
        best, best_rd, best_rs, best_sigma = np.inf, rd0[row], 0.0, 0.0
        table = shapes[group[row]]
        for g in range(n_grid):
            s_ff = 0.0
            s_fy = 0.0
            s_cf = 0.0
            for j in range(n_samples):
                if free[row, j]:
                    f = table[g, j]
                    s_ff += w * f * f
                    s_fy += w * f * values[row, j]
                    s_cf += w * f * basis[row, j]
            if diffuse:
                num = s_fy - s_cf * s_cy * inv
                den = s_ff - s_cf * s_cf * inv
                base = s_yy - s_cy * s_cy * inv
            else:
                num, den, base = s_fy, s_ff, s_yy
            rs = num / den if den > 0 else 0.0
            ssr = base - rs * num if rs > 0 else np.inf
            if ssr < best:  # the first of equal values, as argmin
                best, best_rs, best_sigma = ssr, rs, grid[g]
                best_rd = (s_cy - s_cf * rs) * inv if diffuse else rd0[row]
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
