"""A Levenberg–Marquardt solver for many small curve fits at once.

Every problem (a *point*) has ``B`` bands of ``J`` samples. Its model is

    μ[b, j] = Rd[b] · basis[j] + S[b, j](θ)

with one linear parameter per band (the diffuse reflectance, ``basis`` being
``cos θi`` on lit samples) and ``P`` nonlinear parameters ``θ`` shared by the
bands (the specular lobe). A per-wavelength fit is the case ``B = 1``; a fit
without a diffuse term has no ``basis``. The objective is the negative
log-likelihood of :mod:`dichroma.fitting.likelihood`.

The Gauss–Newton matrix of a point has the arrowhead form
``[[D, C], [Cᵀ, A]]`` with ``D`` diagonal (bands) and ``A`` of size ``P × P``, so
each damped step is solved through the ``P × P`` Schur complement, for all
points at once; no Python loop runs over points or bands.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

# the solver's constants are declared once, with the compiled twin (a lower layer)
from ..kernels.lm import (
    _GROW,
    _LAMBDA0,
    _LAMBDA_MAX,
    _SHRINK,
    HOLD_ROUNDS,
    MAX_STEP,
    POLISH_DONE,
    POLISH_SIZE,
    POLISH_STEPS,
)
from ..kernels.normal import SINGULAR
from .likelihood import nll_derivatives, sample_nll


@dataclass(frozen=True)
class Problem:
    """Data of ``N`` points, each ``B`` bands × ``J`` samples.

    ``lobe(theta, rows, derivatives)`` evaluates the shared part for the points
    ``rows`` at parameters ``theta`` (len(rows), P), returning ``S`` of shape
    (len(rows), 1 or B, J) and, when ``derivatives``, ``dS/dθ`` with a last axis ``P``.
    """

    values: np.ndarray  # (N, B, J); at censored samples, the ceiling
    use: np.ndarray  # (N, B, J) bool: samples in the objective
    censored: np.ndarray  # (N, B, J) bool, a subset of ``use``
    noise_sd: np.ndarray  # (N, B), > 0
    basis: np.ndarray | Callable | None  # (N, J), a function of θ (a free tilt), or None: no linear term
    lobe: Callable
    fixed_linear: np.ndarray | None = None  # (N, B) bool: linear parameters held where they are (at 0)


@dataclass(frozen=True)
class Solution:
    """Estimates at the minimum, the curvature there and the iteration record.

    ``cov_theta`` (N, P, P) and ``var_linear`` (N, B) invert the Gauss–Newton
    matrix at the solution, i.e. the information matrix when the noise SD is right.
    """

    linear: np.ndarray
    theta: np.ndarray
    cost: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    var_linear: np.ndarray
    cov_theta: np.ndarray
    held: np.ndarray | None = None  # (N, B) bool: linear parameters held at their bound 0


def _basis(problem, rows, theta, derivatives):
    """The linear term's basis ``(n, J)`` of the points ``rows`` and, where it depends on
    ``θ`` (the cosine of a free tilt, the last parameter), its derivative ``(n, J)``."""
    if problem.basis is None or not callable(problem.basis):
        return (None if problem.basis is None else problem.basis[rows]), None
    return problem.basis(theta, rows, derivatives)


def _model(problem, rows, linear, theta, derivatives):
    shared, jac = problem.lobe(theta, rows, derivatives)
    basis, d_basis = _basis(problem, rows, theta, derivatives)
    mu = shared if basis is None else linear[:, :, None] * basis[:, None, :] + shared
    shape = problem.values[rows].shape
    if derivatives and d_basis is not None:  # the diffuse term moves with the tilt: a Jacobian per band
        jac = np.array(np.broadcast_to(jac, shape + jac.shape[-1:]))
        jac[..., -1] += linear[:, :, None] * d_basis[:, None, :]
    return np.broadcast_to(mu, shape), jac


def _cost(problem, rows, mu):
    nll = sample_nll(mu, problem.values[rows], problem.censored[rows], problem.noise_sd[rows][:, :, None])
    return np.where(problem.use[rows], nll, 0.0).sum(axis=(1, 2))


def _normal_equations(problem, rows, theta, mu, jac):
    """Gradient and Gauss–Newton matrix blocks of the points ``rows``."""
    use = problem.use[rows]
    d1, d2 = nll_derivatives(mu, problem.values[rows], problem.censored[rows], problem.noise_sd[rows][:, :, None])
    basis, _ = _basis(problem, rows, theta, False)
    blocks = normal_blocks(np.where(use, d1, 0.0), np.where(use, d2, 0.0), jac, basis)
    if problem.fixed_linear is None:
        return blocks
    # a held linear parameter takes no step: no gradient, curvature or coupling of its own
    held = problem.fixed_linear[rows]
    g_lin, g_theta, d, c, a = blocks
    return np.where(held, 0.0, g_lin), g_theta, np.where(held, 0.0, d), np.where(held[:, :, None], 0.0, c), a


def normal_blocks(d1, d2, jac, basis):
    """Blocks of ``g = Σ ℓ' ∇μ`` and ``H = Σ ℓ'' ∇μ ∇μᵀ`` from per-sample derivatives
    ``d1``, ``d2`` (n, B, J): ``g_lin`` (n, B), ``g_theta`` (n, P), ``D`` (n, B),
    ``C`` (n, B, P) and ``A`` (n, P, P); the linear blocks are empty without ``basis``.
    Sums over samples are batched matrix products."""
    n = d1.shape[0]
    if jac.shape[1] == 1:  # the lobe is the same in every band
        lobe = jac[:, 0]  # (n, J, P)
        g_theta = (d1.sum(axis=1)[:, None, :] @ lobe)[:, 0]
        a = np.swapaxes(lobe, 1, 2) @ (d2.sum(axis=1)[:, :, None] * lobe)
    else:
        g_theta = np.einsum("nbj,nbjp->np", d1, jac)
        a = np.einsum("nbj,nbjp,nbjq->npq", d2, jac, jac, optimize=True)
    if basis is None:
        empty = np.zeros((n, 0))
        return empty, g_theta, empty, np.zeros((n, 0, a.shape[-1])), a
    g_lin = d1 @ basis[:, :, None]
    d = d2 @ (basis**2)[:, :, None]
    weighted = d2 * basis[:, None, :]
    c = weighted @ jac[:, 0] if jac.shape[1] == 1 else np.einsum("nbj,nbjp->nbp", weighted, jac)
    return g_lin[:, :, 0], g_theta, d[:, :, 0], c, a


def predicted_decrease(g_lin, g_theta, d, c, a, h_lin, h_theta):
    """``−gᵀh − ½ hᵀHh``: the fall of the cost the quadratic model of the normal equations'
    blocks predicts for the step ``h`` (N,)."""
    quadratic = (d * h_lin**2).sum(axis=1) + 2.0 * np.einsum("nb,nbp,np->n", h_lin, c, h_theta)
    quadratic += np.einsum("np,npq,nq->n", h_theta, a, h_theta)
    return -(g_lin * h_lin).sum(axis=1) - (g_theta * h_theta).sum(axis=1) - 0.5 * quadratic


def damping_after(lam, grow, better, actual, predicted):
    """The damping λ, and the factor by which it grows at the next failure, after a step
    (Nielsen's update; Madsen, Nielsen & Tingleff 2004, §3.2). A step that lowered the cost
    multiplies λ by ``max(_SHRINK, 1 − (2ρ − 1)³)``, ``ρ`` the gain ratio (actual over
    predicted fall): by ``_SHRINK`` for ``ρ ≥ 0.94``, by 1 at ``ρ = ½``, by up to 2 as ``ρ``
    falls to 0 (the model overestimated the fall: an overshoot, or a step the box cut
    short); it resets the factor to ``_GROW``. A failed step multiplies λ by the factor,
    which doubles."""
    # the prediction is positive for any step of nonzero length (H is positive semi-definite);
    # a zero step or blocks that are not finite give none
    with np.errstate(divide="ignore", invalid="ignore"):
        rho = np.where(predicted > 0, actual / predicted, np.nan)
    t = 2.0 * np.minimum(rho, 1.0) - 1.0  # ρ ≥ 0 where the step was taken; beyond 1 the factor is _SHRINK
    factor = np.where(np.isfinite(rho), np.maximum(_SHRINK, 1.0 - t * t * t), _SHRINK)
    lam = np.where(better, np.maximum(lam * factor, 1e-12), lam * grow)
    return lam, np.where(better, _GROW, 2.0 * grow)


def _solve_step(g_lin, g_theta, d, c, a, lam, theta, lower, upper):
    """Damped step ``(H + λ diag H) δ = −g`` through the Schur complement of ``D``, in
    which every parameter on a bound of its box that the quadratic model pulls out of it
    takes none (its row and column leave the system: :func:`_pinned`)."""
    d_damped = d * (1.0 + lam[:, None])
    inv_d = np.divide(1.0, d_damped, out=np.zeros_like(d_damped), where=d_damped > 0)
    diag = np.einsum("npp->np", a)
    a_damped = a + (lam[:, None] * diag + 1e-15 * diag.sum(axis=1, keepdims=True) + 1e-300)[:, :, None] * np.eye(
        a.shape[-1]
    )
    schur = a_damped - np.einsum("nbp,nb,nbq->npq", c, inv_d, c)
    rhs = -g_theta + np.einsum("nbp,nb->np", c, inv_d * g_lin)
    pinned = _pinned(rhs, theta, lower, upper)
    keep = ~pinned
    schur = np.where(keep[:, :, None] & keep[:, None, :], schur, 0.0) + pinned[:, :, None] * np.eye(a.shape[-1])
    d_theta = np.linalg.solve(schur, np.where(keep, rhs, 0.0)[..., None])[..., 0]
    d_lin = -(g_lin + np.einsum("nbp,np->nb", c, d_theta)) * inv_d
    # At most MAX_STEP in any log parameter per step: a Gauss–Newton step far from
    # the minimum would otherwise jump to a corner of the box and stay there.
    shrink = np.minimum(1.0, MAX_STEP / np.maximum(np.abs(d_theta).max(axis=1, initial=0.0), np.finfo(float).tiny))
    return d_lin * shrink[:, None], d_theta * shrink[:, None]


def _pinned(descent, theta, lower, upper):
    """The parameters a step leaves where they are: those on a bound of the box whose
    descent direction (``descent``, the right-hand side of the step's reduced system: minus
    the gradient of the quadratic model in ``θ`` once the linear parameters follow) points
    out of it. The binding set of a projected Newton method (Bertsekas 1982): clipping the
    step of such a parameter instead would leave the others a step computed for a move that
    is not made, the cost would fall far less than predicted, the damping grow, and a fit
    whose minimum lies on the box crawl there for its whole iteration budget. A parameter
    the model pulls inward stays free even where its Newton step points out (it is clipped)."""
    return ((theta <= lower) & (descent < 0)) | ((theta >= upper) & (descent > 0))


def inverse_information(d, c, a):
    """Variances of the linear parameters and covariance of ``θ`` (NaN where singular,
    :data:`~dichroma.kernels.normal.SINGULAR`; there the linear parameters get the variance
    they would have with ``θ`` known)."""
    p = a.shape[-1]
    inv_d = np.divide(1.0, d, out=np.full_like(d, np.nan), where=d > 0)
    schur = a - np.einsum("nbp,nb,nbq->npq", c, np.nan_to_num(inv_d), c)
    diag = np.einsum("npp->np", schur)
    root = np.sqrt(np.where(diag > 0, diag, 1.0))
    correlation = schur / (root[:, :, None] * root[:, None, :])
    cond_ok = ((diag > SINGULAR * np.einsum("npp->np", a)) & (diag > 0)).all(axis=1)
    cond_ok &= np.abs(np.linalg.det(correlation)) > SINGULAR
    safe = np.where(cond_ok[:, None, None], schur, np.eye(p))
    cov = np.linalg.inv(safe)
    cov[~cond_ok] = np.nan
    var_lin = inv_d + np.einsum("nbp,npq,nbq->nb", c, np.nan_to_num(cov), c) * inv_d**2
    return var_lin, cov


def solve(
    problem, linear0, theta0, lower, upper, *, restarts=(), max_iter=100, xtol=1e-10, ftol=1e-15, nonnegative=False
) -> Solution:
    """Minimise the objective of every point from ``(linear0, theta0)``.

    ``lower``/``upper`` (N, P) bound ``θ``: a parameter on a bound that the model pulls
    out of the box takes no part in a step (:func:`_pinned`), and steps are clipped to
    them. A point stops when its next step would change no parameter by more than ``xtol``
    (relative to the parameter, or to the data's scale for ``Rd``; that step is not
    evaluated, and the polish goes on from the point), when an accepted step lowers the
    cost by at most ``ftol`` of it, or when no step lowers it any more.

    ``restarts`` are further starting ``θ`` (N, P): points that end on a bound or
    without converging are solved again from each, and the lowest cost is kept.
    """
    n_points = problem.values.shape[0]
    linear, theta = np.array(linear0, dtype=float), np.clip(np.array(theta0, dtype=float), lower, upper)
    cost = np.empty(n_points)
    iterations = np.zeros(n_points, dtype=np.int32)
    converged = np.zeros(n_points, dtype=bool)
    everything = np.arange(n_points)
    _minimise(problem, everything, linear, theta, cost, iterations, converged, lower, upper, max_iter, xtol, ftol)
    for start in restarts:
        on_bound = (np.isclose(theta, lower, rtol=0, atol=1e-6) | np.isclose(theta, upper, rtol=0, atol=1e-6)).any(
            axis=1
        )
        rows = np.flatnonzero(on_bound | ~converged)
        if rows.size == 0:
            break
        lin_b, th_b = linear.copy(), np.clip(np.array(start, dtype=float), lower, upper)
        lin_b[rows] = linear0[rows]
        cost_b, it_b, conv_b = cost.copy(), np.zeros(n_points, np.int32), np.zeros(n_points, bool)
        _minimise(problem, rows, lin_b, th_b, cost_b, it_b, conv_b, lower, upper, max_iter, xtol, ftol)
        better = rows[
            (cost_b[rows] < cost[rows]) | (conv_b[rows] & ~converged[rows] & (cost_b[rows] <= cost[rows] * (1 + 1e-12)))
        ]
        linear[better], theta[better], cost[better], converged[better] = (
            lin_b[better],
            th_b[better],
            cost_b[better],
            conv_b[better],
        )
        iterations[rows] += it_b[rows]

    if nonnegative:
        problem = hold_nonnegative(
            problem, linear, theta, cost, iterations, converged, lower, upper, max_iter, xtol, ftol
        )
    unfinished = _polish(problem, everything, linear, theta, cost, lower, upper, newton=True)
    if unfinished.size:  # Newton's steps stopped short: the damped iteration to xtol, and its polish
        converged[unfinished] = False
        args = (linear, theta, cost, iterations, converged, lower, upper, max_iter, xtol, ftol)
        _minimise(problem, unfinished, *args, newton=False)
        _polish(problem, unfinished, linear, theta, cost, lower, upper)
    var_lin, cov = information(problem, everything, linear, theta)
    return Solution(linear, theta, cost, iterations, converged, var_lin, cov, held=problem.fixed_linear)


def information(problem, rows, linear, theta):
    """:func:`inverse_information` of the points ``rows`` at their solution, every linear
    parameter free: a parameter held at its bound keeps the standard error of its curvature."""
    free = replace(problem, fixed_linear=None)
    mu, jac = _model(free, rows, linear[rows], theta[rows], True)
    _, _, d, c, a = _normal_equations(free, rows, theta[rows], mu, jac)
    return inverse_information(d, c, a)


def hold_nonnegative(problem, linear, theta, cost, iterations, converged, lower, upper, max_iter, xtol, ftol):
    """Hold the linear parameters (the diffuse reflectance) at ``≥ 0`` by an active set
    (SPEC §11, bounds): a negative one is set to 0 and held there, its point solved again
    from where it stands; a held one whose gradient asks to rise again is released.
    Updates the arrays in place; returns the problem with the final ``fixed_linear``."""
    if problem.basis is None:
        return problem
    held = np.zeros(linear.shape, bool)
    for _ in range(HOLD_ROUNDS):
        rows = np.flatnonzero((linear < 0).any(axis=1))
        release = np.zeros_like(held)
        if held.any():  # the gradient of the cost in a held parameter, with it free
            free = replace(problem, fixed_linear=None)
            some = np.flatnonzero(held.any(axis=1))
            mu, jac = _model(free, some, linear[some], theta[some], True)
            g_lin = _normal_equations(free, some, theta[some], mu, jac)[0]
            release[some] = held[some] & (g_lin < 0)
        rows = np.union1d(rows, np.flatnonzero(release.any(axis=1)))
        if rows.size == 0:
            break
        held = (held & ~release) | (linear < 0)
        linear[held] = 0.0
        problem = replace(problem, fixed_linear=held)
        converged[rows] = False
        _minimise(problem, rows, linear, theta, cost, iterations, converged, lower, upper, max_iter, xtol, ftol)
    return replace(problem, fixed_linear=held) if held.any() else problem


def _polish(problem, rows, linear, theta, cost, lower, upper, newton=False):
    """Up to ``POLISH_STEPS`` undamped Gauss–Newton steps from the solutions, Newton's with
    ``newton`` where the model has them (:func:`newton_term`); returns the points whose Newton
    steps stopped before their last.

    The damped iteration stops where the cost no longer falls measurably, which
    is anywhere within about √ε (relative) of the minimum. From there, steps
    with λ = 0 go on to the minimum itself, to rounding, so the answer no longer
    depends on the path that led there (the NumPy and compiled solvers agree to
    1e-12). A step is taken only while it is small (below ``POLISH_SIZE``
    relative), stays in the box (a parameter on a bound that the model pulls out of it
    is held there: :func:`_pinned`) and raises the cost by no more than 1e-12 of it; a
    point whose step is below ``POLISH_DONE`` relative takes it as its last (the next would
    be some 30 times smaller), keeping the cost of the point before: the step changes the
    last bits of the parameters and less of the cost, and the compiled solver saves its
    evaluation. Only the points ``rows`` are polished.

    Gauss–Newton converges linearly where the residuals are not small: on a teacup curve each
    step is 0.01–0.03 of the one before. Newton's steps converge quadratically, so the damped
    iteration hands a point whose model has them to this polish once its step is below
    ``POLISH_SIZE`` (:func:`_minimise`), and one evaluated step then takes it to the minimum.
    Where one of them is refused (too large, out of the box, the cost rising) the caller goes
    on with the damped iteration.
    """
    scale = np.abs(np.where(problem.use, problem.values, 0.0)).max(axis=(1, 2)) + np.finfo(float).tiny
    newton = newton and newton_applies(problem)
    unfinished = []
    for _ in range(POLISH_STEPS):
        if rows.size == 0:
            break
        mu, jac = _model(problem, rows, linear[rows], theta[rows], True)
        eqs = _normal_equations(problem, rows, theta[rows], mu, jac)
        if newton:
            eqs = eqs[:4] + (eqs[4] + newton_term(problem, rows, theta[rows], mu),)
        d_lin, d_theta = _solve_step(*eqs, np.zeros(rows.size), theta[rows], lower[rows], upper[rows])
        new_theta, new_linear = theta[rows] + d_theta, linear[rows] + d_lin
        new_cost = _cost(problem, rows, _model(problem, rows, new_linear, new_theta, False)[0])
        # a step this small changes only the last bits: the last of its point, its cost unchecked and kept
        done = _within(POLISH_DONE, d_theta, theta[rows], d_lin, linear[rows], scale[rows, None])
        take = (
            _within(POLISH_SIZE, d_theta, theta[rows], d_lin, linear[rows], scale[rows, None])
            & ((new_theta >= lower[rows]) & (new_theta <= upper[rows])).all(axis=1)
            & (done | (new_cost <= cost[rows] * (1 + 1e-12)))
        )
        taken = rows[take]
        linear[taken], theta[taken] = new_linear[take], new_theta[take]
        cost[taken] = np.where(done[take], cost[taken], new_cost[take])
        unfinished.append(rows[~take])
        rows = rows[take & ~done]
    unfinished.append(rows)
    return np.sort(np.concatenate(unfinished)) if newton else np.zeros(0, int)


def _within(size, d_theta, theta, d_lin, linear, linear_scale):
    """Points whose step changes no ``θ`` by more than ``size`` relative (``size`` itself near 0)
    and no linear parameter by more than ``size`` of its value plus ``linear_scale``."""
    return (np.abs(d_theta) <= size * (np.abs(theta) + size)).all(axis=1) & (
        np.abs(d_lin) <= size * (np.abs(linear) + linear_scale)
    ).all(axis=1)


def newton_applies(problem):
    """Whether the points' model has Newton's matrix in the solver: a lobe with its
    ``curvature`` (Torrance–Sparrow), one band, the tilt given (the compiled engine's
    :func:`dichroma.kernels.normal.newton_entry`)."""
    basis = problem.basis
    return hasattr(problem.lobe, "curvature") and problem.values.shape[1] == 1 and not callable(basis)


def newton_term(problem, rows, theta, mu):
    """``Σ ℓ' ∂²μ/∂θ∂θ`` (n, P, P) of the points ``rows``: what Newton's matrix adds to the
    Gauss–Newton matrix ``A`` (the linear parameters enter ``μ`` linearly)."""
    d1, _ = nll_derivatives(mu, problem.values[rows], problem.censored[rows], problem.noise_sd[rows][:, :, None])
    d1 = np.where(problem.use[rows], d1, 0.0)
    return np.einsum("nbj,nbjpq->npq", d1, problem.lobe.curvature(theta, rows))


def _minimise(
    problem,
    rows,
    linear,
    theta,
    cost,
    iterations,
    converged,
    lower,
    upper,
    max_iter,
    xtol,
    ftol,
    polished=True,
    newton=True,
):
    """The damped Gauss–Newton iteration for the points ``rows``, updating the arrays in place;
    the damping follows :func:`damping_after`. Where :func:`_polish` follows (``polished``), a
    step that changes no parameter by more than ``xtol`` ends its point's iteration unevaluated:
    the point is the solution to ``xtol``, and the polish goes on from it with λ = 0 (evaluated,
    such a step was the point's last anyway, accepted or refused until the point stalled). A
    profile's held fit, which no polish follows, evaluates it: its cost and gradient are read
    at its end. With ``newton``, where the model has Newton's matrix (:func:`newton_applies`), a
    step within ``POLISH_SIZE`` hands the point to Newton's polish the same way."""
    newton = newton and polished and newton_applies(problem)
    lam = np.full(problem.values.shape[0], _LAMBDA0)
    grow = np.full(problem.values.shape[0], _GROW)
    scale = np.abs(np.where(problem.use[rows], problem.values[rows], 0.0)).max(axis=(1, 2)) + np.finfo(float).tiny
    scale_of = np.zeros(problem.values.shape[0])
    scale_of[rows] = scale
    mu, jac = _model(problem, rows, linear[rows], theta[rows], True)
    cost[rows] = _cost(problem, rows, mu)
    eqs = _normal_equations(problem, rows, theta[rows], mu, jac)
    for _ in range(max_iter):
        if rows.size == 0:
            break
        d_lin, d_theta = _solve_step(*eqs, lam[rows], theta[rows], lower[rows], upper[rows])
        new_theta = np.clip(theta[rows] + d_theta, lower[rows], upper[rows])
        new_linear = linear[rows] + d_lin
        moved = new_theta - theta[rows]
        tiny_step = _within(xtol, moved, theta[rows], d_lin, linear[rows], 1e-6 * scale_of[rows, None])
        if newton:
            tiny_step |= _within(POLISH_SIZE, moved, theta[rows], d_lin, linear[rows], scale_of[rows, None])
        if polished:
            converged[rows[tiny_step]] = True
            go = ~tiny_step
            rows, eqs, tiny_step = rows[go], tuple(e[go] for e in eqs), tiny_step[go]
            d_lin, d_theta, new_theta, new_linear = d_lin[go], d_theta[go], new_theta[go], new_linear[go]
            if rows.size == 0:
                break
        new_mu, _ = _model(problem, rows, new_linear, new_theta, False)
        new_cost = _cost(problem, rows, new_mu)
        better = np.isfinite(new_cost) & (new_cost <= cost[rows])
        flat = cost[rows] - new_cost <= ftol * cost[rows]
        iterations[rows] += 1
        # the fall predicted for the step as solved: where the box cut it short, ρ is small
        predicted = predicted_decrease(*eqs, d_lin, d_theta)
        lam[rows], grow[rows] = damping_after(lam[rows], grow[rows], better, cost[rows] - new_cost, predicted)

        accepted = rows[better]
        linear[accepted], theta[accepted], cost[accepted] = new_linear[better], new_theta[better], new_cost[better]
        # A step refused though the fall it promises is below ftol of the cost: near the minimum
        # the comparison of the costs is then rounding, which refused such steps until the
        # doubling damping made one tiny (3.5 refused steps on two thirds of a teacup line's
        # curves): the point is stationary as far as the cost can tell.
        stalled = ~better & (predicted <= ftol * cost[rows])
        done = (better & (tiny_step | flat)) | stalled | (lam[rows] > _LAMBDA_MAX)
        converged[rows[done]] = True

        rows = rows[~done]
        if rows.size:
            mu, jac = _model(problem, rows, linear[rows], theta[rows], True)
            eqs = _normal_equations(problem, rows, theta[rows], mu, jac)
