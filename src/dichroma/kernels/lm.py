"""Compiled (Numba) Levenberg–Marquardt for the full-curve fits: every model, band count,
likelihood and tilt of :mod:`dichroma.fitting.nonlinear`.

It runs the algorithm of :mod:`dichroma.fitting.optimize` step for step (the same
damping schedule, Schur-complement step, bounds held or clipped, stopping rules, restarts, active
set ``Rd ≥ 0``, polish and information) in one fused loop per point, parallel over
points, instead of NumPy passes over all points with their temporaries; a parameter may
be held (the profile intervals of :mod:`dichroma.kernels.profile`).
:mod:`dichroma.fitting.optimize` stays the readable reference; tests hold the two to the
same answers. The model of a point is that of :mod:`dichroma.kernels.normal`.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import lobes, normal
from .normal import MAX_STEP, blocks, copy_blocks, evaluate, finite, predicted_decrease, step, workspace

__all__ = ["MAX_STEP", "solve_points"]

#: The solver's constants, shared with the reference :mod:`dichroma.fitting.optimize`.
#: Damping at the start, the smallest factor a successful step multiplies it by, and the one
#: a first failed step does (it doubles with each further failure in a row): Nielsen's update,
#: :func:`dichroma.fitting.optimize.damping_after`.
_LAMBDA0, _SHRINK, _GROW = 1e-3, 1.0 / 3.0, 2.0
#: Damping beyond which a point counts as stationary: failed steps in a row, or accepted ones
#: whose fall the model overestimated (a step the box cuts), raised λ this far.
_LAMBDA_MAX = 1e12
#: Undamped steps that finish each solution, the largest relative size they may have, and the
#: size below which a step changes only the last bits (the next is about 30 times smaller,
#: measured): such a step is the last, taken without evaluating the model there.
POLISH_STEPS = 4
POLISH_SIZE = 1e-6
POLISH_DONE = 1e-11
#: Rounds of the active set ``Rd ≥ 0`` (:data:`dichroma.fitting.optimize.HOLD_ROUNDS`).
HOLD_ROUNDS = 3
_TINY = 2.2250738585072014e-308


@njit(cache=True)
def data_scale(pt):
    """The largest used value of a point, the scale of its stopping rule for ``Rd``."""
    values, use = pt[0], pt[1]
    scale = 0.0
    for b in range(values.shape[0]):
        for j in range(values.shape[1]):
            if use[b, j]:
                scale = max(scale, abs(values[b, j]))
    return scale + _TINY


@njit(cache=True, error_model="numpy")
def minimise(
    model, pt, fixed, held, linear, theta, lower, upper, max_iter, xtol, ftol, ws, eq, trial, polished, newton
):
    """LM iterations for one point from ``(linear, theta)`` (updated in place), ``θ[held]``
    (unless −1) held; returns (cost, iterations, converged). A candidate is evaluated with
    its derivatives in one pass, which become the current ones when it is accepted. Where
    the :func:`polish` follows (``polished``), a step within ``xtol`` of the point ends the
    iteration unevaluated, and with ``newton`` a step within :data:`POLISH_SIZE` where the
    blocks hold Newton's matrix (:func:`dichroma.fitting.optimize._minimise`)."""
    kind, free_tilt, incidence, tau = model
    d_lin, d_theta, new_lin, new_theta = ws[8], ws[9], ws[10], ws[11]
    scale = data_scale(pt)
    lam, grow = _LAMBDA0, _GROW
    cost = evaluate(kind, free_tilt, incidence, tau, pt, fixed, linear, theta, ws, True, eq)
    iterations = 0
    converged = False
    for _ in range(max_iter):
        step(eq, lam, held, theta, lower, upper, ws, False)
        tiny = True
        near = newton and math.isfinite(eq[5][0])
        for p in range(theta.size):
            value = theta[p] + d_theta[p]
            if p != held:
                value = min(max(value, lower[p]), upper[p])
            new_theta[p] = value
            tiny = tiny and abs(value - theta[p]) <= xtol * (abs(theta[p]) + xtol)
            near = near and abs(value - theta[p]) <= POLISH_SIZE * (abs(theta[p]) + POLISH_SIZE)
        for b in range(linear.size):
            new_lin[b] = linear[b] + d_lin[b]
            tiny = tiny and abs(d_lin[b]) <= xtol * (abs(linear[b]) + 1e-6 * scale)
            near = near and abs(d_lin[b]) <= POLISH_SIZE * (abs(linear[b]) + scale)
        if polished and (tiny or near):  # the point is the solution to xtol, or Newton's polish takes it on
            converged = True
            break
        new_cost = evaluate(kind, free_tilt, incidence, tau, pt, fixed, new_lin, new_theta, ws, True, trial)
        better = finite(new_cost) and new_cost <= cost
        flat = cost - new_cost <= ftol * cost
        iterations += 1
        # the fall predicted for the step as solved: where the box cut it short, ρ is small
        predicted = predicted_decrease(eq, d_lin, d_theta, held)
        # a step refused though the fall it promises is below ftol of the cost: the point is
        # stationary as far as the cost's rounding can tell (:func:`dichroma.fitting.optimize._minimise`)
        stalled = not better and predicted <= ftol * cost
        if better:  # Nielsen's update (:func:`dichroma.fitting.optimize.damping_after`)
            rho = (cost - new_cost) / predicted if predicted > 0 else math.nan
            if math.isfinite(rho):
                t = 2.0 * min(rho, 1.0) - 1.0  # ρ ≥ 0 here; beyond 1 the factor is _SHRINK
                factor = max(_SHRINK, 1.0 - t * t * t)
            else:
                factor = _SHRINK
            lam = max(lam * factor, 1e-12)
            grow = _GROW
            linear[:] = new_lin
            theta[:] = new_theta
            cost = new_cost
            copy_blocks(trial, eq)
        else:
            lam *= grow
            grow *= 2.0
        if (better and (tiny or flat)) or stalled or lam > _LAMBDA_MAX:
            converged = True
            break
    return cost, iterations, converged


@njit(cache=True, error_model="numpy")
def polish(model, pt, fixed, linear, theta, cost, lower, upper, ws, eq, trial, current, newton):
    """Up to :data:`POLISH_STEPS` undamped steps (:func:`dichroma.fitting.optimize._polish`),
    Newton's where ``newton`` and the blocks hold its matrix; returns the cost at ``(linear,
    theta)`` (updated in place), whose blocks end in ``eq`` (already there where ``current``),
    and whether Newton's steps ended before their last (a step below :data:`POLISH_DONE`). Each
    candidate is evaluated with its derivatives, which are the next step's."""
    kind, free_tilt, incidence, tau = model
    d_lin, d_theta, new_lin, new_theta = ws[8], ws[9], ws[10], ws[11]
    scale = data_scale(pt)
    if not current:
        evaluate(kind, free_tilt, incidence, tau, pt, fixed, linear, theta, ws, True, eq)
    newton = newton and math.isfinite(eq[5][0])
    for _ in range(POLISH_STEPS):
        step(eq, 0.0, -1, theta, lower, upper, ws, newton)
        take = True
        done = True
        for p in range(theta.size):
            new_theta[p] = theta[p] + d_theta[p]
            take = take and abs(d_theta[p]) <= POLISH_SIZE * (abs(theta[p]) + POLISH_SIZE)
            take = take and lower[p] <= new_theta[p] <= upper[p]
            done = done and abs(d_theta[p]) <= POLISH_DONE * (abs(theta[p]) + POLISH_DONE)
        for b in range(linear.size):
            new_lin[b] = linear[b] + d_lin[b]
            take = take and abs(d_lin[b]) <= POLISH_SIZE * (abs(linear[b]) + scale)
            done = done and abs(d_lin[b]) <= POLISH_DONE * (abs(linear[b]) + scale)
        if not take:
            break
        if done:  # the last bits: taken unevaluated, the cost and blocks those of the point before
            linear[:] = new_lin
            theta[:] = new_theta
            return cost, False
        new_cost = evaluate(kind, free_tilt, incidence, tau, pt, fixed, new_lin, new_theta, ws, True, trial)
        if not new_cost <= cost * (1 + 1e-12):
            break
        linear[:] = new_lin
        theta[:] = new_theta
        cost = new_cost
        copy_blocks(trial, eq)
    return cost, newton


@njit(cache=True)
def _on_bound_or_open(theta, lower, upper, converged):
    if not converged:
        return True
    for p in range(theta.size):
        if abs(theta[p] - lower[p]) <= 1e-6 or abs(theta[p] - upper[p]) <= 1e-6:
            return True
    return False


@njit(cache=True, error_model="numpy")
def hold_nonnegative(model, pt, fixed, linear, theta, lower, upper, max_iter, xtol, ftol, ws, eq, trial, record):
    """The active set ``Rd ≥ 0`` of :func:`dichroma.fitting.optimize.hold_nonnegative` for
    one point: ``fixed`` (B,) becomes the held bands; ``record`` = [cost, iterations,
    converged] is updated. Returns whether it fitted again (``eq`` then holds the blocks
    of the new solution)."""
    kind, free_tilt, incidence, tau = model
    bands = linear.size
    free = np.zeros(bands, np.bool_)
    refitted = False
    for _ in range(HOLD_ROUNDS):
        negative = False
        for b in range(bands):
            negative = negative or linear[b] < 0
        release = False
        held_any = False
        for b in range(bands):
            held_any = held_any or fixed[b]
        if held_any:  # the gradient in a held parameter, with it free
            evaluate(kind, free_tilt, incidence, tau, pt, free, linear, theta, ws, True, trial)
            for b in range(bands):
                if fixed[b] and trial[0][b] < 0:
                    fixed[b] = False
                    release = True
        if not (negative or release):
            break
        for b in range(bands):
            if linear[b] < 0:
                fixed[b] = True
            if fixed[b]:
                linear[b] = 0.0
        cost, iterations, converged = minimise(
            model, pt, fixed, -1, linear, theta, lower, upper, max_iter, xtol, ftol, ws, eq, trial, True, True
        )
        record[0], record[1], record[2] = cost, record[1] + iterations, converged
        refitted = True
    return refitted


@njit(parallel=True, cache=True, error_model="numpy")
def solve_points(
    kind,
    free_tilt,
    incidence,
    tilt,
    known_n,
    values,
    use,
    censored,
    noise,
    diffuse,
    linear0,
    theta0,
    lower,
    upper,
    restarts,
    max_iter,
    xtol,
    ftol,
):
    """Fit every point (:func:`dichroma.fitting.optimize.solve` with ``nonnegative``).

    ``values``, ``use``, ``censored`` (N, B, J); ``noise`` (N, B); ``tilt`` (N,) the given
    tilts (degrees; ignored with ``free_tilt``: θ's last column); ``known_n`` (N, F) the
    indices of a Fresnel factor (F = B or 1) or (N, 0); ``linear0`` (N, B), ``theta0``,
    ``lower``, ``upper`` (N, P); ``restarts`` (R, N, P) further starts for points ending on
    a bound or unconverged. Without ``diffuse`` the linear parameters stay 0.

    Returns ``linear`` (N, B), ``theta`` (N, P), ``cost``, ``iterations``, ``converged``,
    the variances of the linear parameters (N, B) and the covariance of θ (N, P, P) at
    the solution (every linear parameter free; NaN where singular), and the bands held at
    ``Rd = 0`` (N, B).
    """
    n_points, bands, n_samples = values.shape
    n_params = theta0.shape[1]
    linear = np.zeros((n_points, bands))
    theta = np.empty((n_points, n_params))
    cost = np.empty(n_points)
    iterations = np.zeros(n_points, np.int32)
    converged = np.zeros(n_points, np.bool_)
    var_linear = np.full((n_points, bands), np.nan)
    cov = np.full((n_points, n_params, n_params), np.nan)
    held = np.zeros((n_points, bands), np.bool_)
    n_chunks = min(n_points, 64)
    for chunk in prange(n_chunks):
        ws = workspace(bands, n_params, incidence, known_n.shape[1])
        eq, trial = blocks(bands, n_params), blocks(bands, n_params)
        lin_b, theta_b = np.empty(bands), np.empty(n_params)
        record = np.zeros(3)
        fixed = np.zeros(bands, np.bool_)
        free = np.zeros(bands, np.bool_)
        last = -1
        for i in range(chunk * n_points // n_chunks, (chunk + 1) * n_points // n_chunks):
            pt = (values[i], use[i], censored[i], 1.0 / noise[i], known_n[i])
            model = (kind, free_tilt, incidence, tilt[i])
            if not free_tilt:
                last = lobes.set_geometry_of(kind, incidence, tilt, known_n, i, last, ws[0], ws[1])
            normal.index_samples(pt, ws)
            fixed[:] = not diffuse
            x_lin, x_theta = linear[i], theta[i]
            if diffuse:
                x_lin[:] = linear0[i]
            for p in range(n_params):
                x_theta[p] = min(max(theta0[i, p], lower[i, p]), upper[i, p])
            c, it, ok = minimise(
                model, pt, fixed, -1, x_lin, x_theta, lower[i], upper[i], max_iter, xtol,
                ftol, ws, eq, trial, True, True,
            )  # fmt: skip
            current = True  # eq holds the blocks at (x_lin, x_theta): minimise leaves them there
            for r in range(restarts.shape[0]):
                if not _on_bound_or_open(x_theta, lower[i], upper[i], ok):
                    break
                if diffuse:
                    lin_b[:] = linear0[i]
                else:
                    lin_b[:] = 0.0
                for p in range(n_params):
                    theta_b[p] = min(max(restarts[r, i, p], lower[i, p]), upper[i, p])
                c2, it2, ok2 = minimise(
                    model, pt, fixed, -1, lin_b, theta_b, lower[i], upper[i], max_iter, xtol,
                    ftol, ws, eq, trial, True, True,
                )  # fmt: skip
                it += it2
                current = c2 < c or (ok2 and not ok and c2 <= c * (1 + 1e-12))
                if current:
                    x_lin[:] = lin_b
                    x_theta[:] = theta_b
                    c, ok = c2, ok2
            if diffuse:
                record[0], record[1], record[2] = c, it, ok
                if hold_nonnegative(
                    model, pt, fixed, x_lin, x_theta, lower[i], upper[i], max_iter, xtol, ftol, ws, eq, trial, record
                ):
                    current = True
                c, it, ok = record[0], int(record[1]), record[2] != 0
                held[i] = fixed
            c, unfinished = polish(
                model, pt, fixed, x_lin, x_theta, c, lower[i], upper[i], ws, eq, trial, current, True
            )
            if unfinished:  # Newton's steps stopped short: the damped iteration to xtol, and its polish
                c, it2, ok = minimise(
                    model, pt, fixed, -1, x_lin, x_theta, lower[i], upper[i], max_iter, xtol,
                    ftol, ws, eq, trial, True, False,
                )  # fmt: skip
                it += it2
                c, _ = polish(model, pt, fixed, x_lin, x_theta, c, lower[i], upper[i], ws, eq, trial, True, False)
            cost[i], iterations[i], converged[i] = c, it, ok
            # the information with every linear parameter free: the polish's blocks where none is held
            free[:] = not diffuse
            if (fixed != free).any():
                evaluate(kind, free_tilt, incidence, tilt[i], pt, free, x_lin, x_theta, ws, True, eq)
            normal.inverse_information(eq, ws, var_linear[i], cov[i])
    return linear, theta, cost, iterations, converged, var_linear, cov, held


@njit(parallel=True, cache=True, error_model="numpy")
def residual_squares(kind, free_tilt, incidence, tilt, known_n, values, mask, linear, theta):
    """``Σ (y − μ)²`` (N, B) over the samples ``mask`` (N, B, J) at the solution."""
    n_points, bands, n_samples = values.shape
    n_params = theta.shape[1]
    out = np.zeros((n_points, bands))
    # the tilts the geometry is set at: the fitted ones with a free tilt
    taus = theta[:, n_params - 1] * lobes.TILT_UNIT if free_tilt else tilt
    n_chunks = min(n_points, 64)
    for chunk in prange(n_chunks):
        ws = workspace(bands, n_params, incidence, known_n.shape[1])
        geo, fac, consts, band_scale, v = ws[0], ws[1], ws[2], ws[3], ws[12]
        last = -1
        for i in range(chunk * n_points // n_chunks, (chunk + 1) * n_points // n_chunks):
            last = lobes.set_geometry_of(kind, incidence, taus, known_n, i, last, geo, fac)
            lobes.prepare(kind, theta[i], bands, consts, band_scale)
            lobes.shapes(kind, geo, consts, v, ws[4], ws[13])
            for b in range(bands):
                factor = fac[0, b if fac.shape[1] > 1 else 0]
                for j in range(n_samples):
                    if mask[i, b, j]:
                        r = values[i, b, j] - linear[i, b] * geo[lobes.C, j] - band_scale[b] * factor[j] * v[j]
                        out[i, b] += r * r
    return out
