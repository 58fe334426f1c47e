"""The problems of :mod:`dichroma.fitting.optimize` handed to the compiled engine
(:mod:`dichroma.kernels.lm`, :mod:`dichroma.kernels.profile`): the kernels compute the
lobes from the scan's geometry themselves, so a problem travels as its arrays and a
:class:`Geometry`, the lobe's code and the points' tilts.

The kernels cut the points into 64 chunks; the threads take them one at a time as they free up
(:data:`DYNAMIC_CHUNKS`), since fits differ in cost (restarts, clipped profiles), where the
default schedule gave each thread an equal share up front and left one idle at a call's end.
The schedule is set here, around the calls: set inside a kernel, it keeps the kernel out of
Numba's cache."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import parallel_chunksize

from ..kernels import lm
from ..kernels.profile import profile_points
from .optimize import Solution

#: Chunks a thread takes at a time (Numba's parallel chunk size, dynamic scheduling).
DYNAMIC_CHUNKS = 1


@dataclass(frozen=True)
class Geometry:
    """What the compiled lobes need besides θ: the lobe's code
    (:data:`dichroma.fitting.families.ENGINE_KIND`), the light positions (J,) in
    degrees, the points' tilts (N,) (the start of a free one), whether the tilt is
    free (θ's last parameter) and the known indices of a Fresnel factor (N, B) or None."""

    kind: int
    incidence: np.ndarray
    tilt: np.ndarray
    free_tilt: bool
    known_n: np.ndarray | None

    def arguments(self, n_points):
        known = np.zeros((n_points, 0)) if self.known_n is None else self.known_n
        return (
            self.kind,
            self.free_tilt,
            np.ascontiguousarray(self.incidence, dtype=float),
            np.ascontiguousarray(self.tilt, dtype=float),
            np.ascontiguousarray(known, dtype=float),
        )


def _data(problem):
    """The problem's arrays as the kernels take them."""
    shape = problem.values.shape
    full = lambda a, kind: np.ascontiguousarray(np.broadcast_to(a, shape), dtype=kind)  # noqa: E731
    return (
        full(problem.values, float),
        full(problem.use, bool),
        full(problem.censored, bool),
        np.ascontiguousarray(np.broadcast_to(problem.noise_sd, shape[:2]), dtype=float),
    )


def solve(problem, geometry, linear0, theta0, lower, upper, restarts, max_iter, xtol, ftol) -> Solution:
    """:func:`dichroma.fitting.optimize.solve` (with ``nonnegative``) in the compiled engine."""
    n_points, bands, _ = problem.values.shape
    diffuse = problem.basis is not None
    starts = np.stack(restarts) if len(restarts) else np.zeros((0,) + theta0.shape)
    lin0 = np.ascontiguousarray(linear0, dtype=float) if diffuse else np.zeros((n_points, bands))
    arguments = (
        *geometry.arguments(n_points),
        *_data(problem),
        diffuse,
        lin0,
        np.ascontiguousarray(theta0, dtype=float),
        np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float),
        np.ascontiguousarray(starts, dtype=float),
        max_iter,
        xtol,
        ftol,
    )
    with parallel_chunksize(DYNAMIC_CHUNKS):
        linear, theta, cost, iterations, converged, var_lin, cov, held = lm.solve_points(*arguments)
    if not diffuse:
        linear, var_lin, held = np.zeros((n_points, 0)), np.zeros((n_points, 0)), None
    return Solution(linear, theta, cost, iterations, converged, var_lin, cov, held=held)


def profile_interval(problem, geometry, sol, column, lower, upper, threshold, rows, *, xtol, ftol):
    """:func:`dichroma.fitting.profile.profile_interval` in the compiled engine."""
    n_points, bands, _ = problem.values.shape
    diffuse = problem.basis is not None
    held = sol.held if sol.held is not None else np.zeros((n_points, bands), bool)
    with parallel_chunksize(DYNAMIC_CHUNKS):
        return profile_points(
            *geometry.arguments(n_points),
            *_data(problem),
            np.ascontiguousarray(held if diffuse else np.ones((n_points, bands), bool)),
            np.ascontiguousarray(sol.linear if diffuse else np.zeros((n_points, bands)), dtype=float),
            np.ascontiguousarray(sol.theta, dtype=float),
            np.ascontiguousarray(sol.cost, dtype=float),
            np.ascontiguousarray(sol.cov_theta, dtype=float),
            column,
            np.ascontiguousarray(lower, dtype=float),
            np.ascontiguousarray(upper, dtype=float),
            np.ascontiguousarray(threshold, dtype=float),
            np.asarray(rows, dtype=np.int64),
            xtol,
            ftol,
        )


def residual_squares(problem, geometry, sol, values, mask):
    """``Σ (y − μ)²`` (N, B) of ``values`` (N, B, J) over ``mask`` at the solution ``sol``."""
    n_points, bands, _ = values.shape
    linear = sol.linear if problem.basis is not None else np.zeros((n_points, bands))
    return lm.residual_squares(
        *geometry.arguments(n_points),
        np.ascontiguousarray(values, dtype=float),
        np.ascontiguousarray(np.broadcast_to(mask, values.shape)),
        np.ascontiguousarray(linear, dtype=float),
        np.ascontiguousarray(sol.theta, dtype=float),
    )
