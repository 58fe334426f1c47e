"""Profile-likelihood intervals of one nonlinear parameter of the full-curve fits (SPEC §11).

The interval of a parameter ``ψ`` (``log(n − 1)`` of the microfacet models, ``log Rs``
of the Torrance–Sparrow lobe) is the set of values where the fit's ``χ²``, minimised
over every other parameter with ``ψ`` held, rises by at most ``threshold`` over its
minimum (3.84 for 95 %, times the misfit factor the standard errors carry). Each end is
found on the signed root ``r(ψ) = √Δχ²(ψ)``, which is close to linear in ``ψ`` (it is
exactly so for a Gaussian likelihood): from the Wald guess, Newton steps on ``r``, whose
slope each held fit gives at no cost (the envelope theorem: ``dΔχ²/dψ`` is twice the cost's
gradient in ``ψ`` at the held minimum), kept inside the bracket of the last values below and
above the target (its secant where a step would leave it), until the root is within
:data:`~dichroma.kernels.profile.ROOT_TOL` of its target
(:func:`dichroma.kernels.profile.next_psi`); a profile that does not rise towards the
allowed end tries the end itself (an interval that reaches it is reported as reaching it:
the data do not bound ``ψ`` there). Each held fit starts from the end's last one (the fit's
solution before the first), moved along the curvature at the solution.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

# the root's constants and its step rule are declared once, with the compiled twin (a lower
# layer): the steps per end after the Wald guess, and the iteration cap of each held-parameter
# fit (they start next to a solution: the fit's, or the end's last held one)
from ..kernels.profile import PROFILE_ITERATIONS, ROOT_STEPS, ROOT_TOL, next_psi
from .optimize import _minimise, _model, _normal_equations


def profile_interval(problem, sol, column, lower, upper, threshold, rows, *, xtol, ftol):
    """Ends ``(N, 2)`` of the profile interval of ``θ[:, column]`` for the points ``rows``
    (NaN elsewhere), and ``(N, 2)`` flags of the ends that reached ``lower``/``upper``.

    ``sol`` is the fit's solution (:class:`dichroma.fitting.optimize.Solution`);
    ``threshold`` (N,) the rise of ``χ² = 2·cost`` that bounds the interval.
    """
    n_points = sol.theta.shape[0]
    ends = np.full((n_points, 2), np.nan)
    reached = np.zeros((n_points, 2), bool)
    rows = np.asarray(rows)
    if rows.size == 0:
        return ends, reached
    held = replace(problem, fixed_linear=sol.held)
    psi_hat = sol.theta[rows, column]
    sd = np.sqrt(np.abs(sol.cov_theta[rows, column, column]) * threshold[rows] / 3.84)
    target = np.sqrt(threshold[rows])

    others = np.delete(np.arange(sol.theta.shape[1]), column)
    box_low, box_high = lower[:, others], upper[:, others]
    # the other parameters start where the curvature at the solution says they go with ψ
    with np.errstate(divide="ignore", invalid="ignore"):
        follow = sol.cov_theta[rows][:, others, column] / sol.cov_theta[rows, column, column][:, None]
    follow = np.where(np.isfinite(follow), follow, 0.0)

    def rise(psi, active, start):
        """``Δχ²`` of the points ``rows`` with ``θ[column]`` held at ``psi`` (fitted where
        ``active``; 0 at the others) and its slope in ``ψ``. Each fit starts from ``start`` =
        (ψ, Rd, the other θ) of the end's last fit (the solution before the first), moved as
        ``follow`` says, and leaves its own there (or the solution, where it failed)."""
        value = sol.theta[:, column].copy()
        value[rows] = psi
        fixed = replace(held, lobe=_Held(held.lobe, column, value), basis=_Held.of(held.basis, column, value))
        start_psi, start_linear, start_theta = start
        linear, theta, cost = start_linear.copy(), start_theta.copy(), sol.cost.copy()
        theta[rows] = np.clip(theta[rows] + follow * (psi - start_psi)[:, None], box_low[rows], box_high[rows])
        iterations, converged = np.zeros(n_points, np.int32), np.zeros(n_points, bool)
        with np.errstate(over="ignore", invalid="ignore"):  # a lobe held at an end of its box may overflow
            _minimise(
                fixed,
                rows[active],
                linear,
                theta,
                cost,
                iterations,
                converged,
                box_low,
                box_high,
                PROFILE_ITERATIONS,
                xtol,
                ftol,
                polished=False,
            )
            # the envelope theorem: the slope of the profile is the cost's gradient in ψ (of the fitted rows)
            fitted = rows[active]
            full = np.insert(theta[fitted], column, psi[active], axis=1)
            mu, jac = _model(held, fitted, linear[fitted], full, True)
            slope = np.full(rows.size, np.nan)
            slope[active] = 2.0 * _normal_equations(held, fitted, full, mu, jac)[1][:, column]
        # the next fit of an end starts from this one, or from the solution where it failed
        failed = ~np.isfinite(cost[rows])
        psi_kept = np.where(failed, psi_hat, psi)
        linear[rows[failed]], theta[rows[failed]] = sol.linear[rows[failed]], sol.theta[rows[failed]][:, others]
        start_psi[active], start_linear[fitted], start_theta[fitted] = psi_kept[active], linear[fitted], theta[fitted]
        return np.maximum(2.0 * (cost[rows] - sol.cost[rows]), 0.0), slope

    for k, (side, limit) in enumerate(((-1.0, lower[rows, column]), (1.0, upper[rows, column]))):
        guess = psi_hat + side * np.where(np.isfinite(sd) & (sd > 0), 1.96 * sd, 0.5 * np.abs(limit - psi_hat))
        psi = np.clip(guess, np.minimum(psi_hat, limit), np.maximum(psi_hat, limit))
        # inner ψ and r (the last below the target), outer ψ and r (the last above it)
        bracket = np.column_stack([psi_hat, np.zeros(rows.size), limit, np.full(rows.size, np.nan)])
        start = (psi_hat.copy(), sol.linear.copy(), sol.theta[:, others].copy())
        rise_b, slope = rise(psi, np.ones(rows.size, bool), start)
        r = np.sqrt(rise_b)
        for _ in range(ROOT_STEPS):
            # an end at its root, or at its limit below it, stays (a failed fit's NaN root is not at it)
            moving = ~((np.abs(r - target) <= ROOT_TOL) | ((psi == limit) & (r <= target)))
            if not moving.any():
                break
            for i in np.flatnonzero(moving):
                psi[i] = next_psi(psi[i], r[i], slope[i], target[i], side, limit[i], bracket[i])
            rise_b, slope_b = rise(psi, moving, start)
            r, slope = np.where(moving, np.sqrt(rise_b), r), np.where(moving, slope_b, slope)
        ends[rows, k] = psi
        reached[rows, k] = (psi == limit) & (r <= target)
    return ends, reached


class _Held:
    """A lobe (or a θ-dependent basis) with parameter ``column`` held at ``value`` (N,):
    called with the other parameters, it answers as the full one with that column removed."""

    def __init__(self, function, column, value):
        self.function, self.column, self.value = function, column, value

    @classmethod
    def of(cls, basis, column, value):
        """The basis held likewise where it depends on θ; a fixed basis as it is."""
        return cls(basis, column, value) if callable(basis) else basis

    def __call__(self, theta, rows, derivatives=True):
        full = np.insert(theta, self.column, self.value[rows], axis=1)
        value, jac = self.function(full, rows, derivatives)
        if jac is None:
            return value, None
        if jac.ndim == value.ndim:  # a basis: its derivative in the last parameter (the tilt)
            return value, (None if self.column == full.shape[1] - 1 else jac)
        return value, np.delete(jac, self.column, axis=-1)
