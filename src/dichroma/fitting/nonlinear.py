"""The nonlinear and censored fits of whole curves (SPEC §10): the problem each point
poses, its solution by the batched solver of :mod:`dichroma.fitting.optimize` (or its
compiled twin :mod:`dichroma.kernels.lm` for one-band Torrance–Sparrow problems), and
the estimates, standard errors and statuses that follow.

The fits start from the li2007 estimate (a short separation), or, where a
closed-form grid over σ fits the data better, from the grid's best
(:func:`dichroma.fitting.starts.better_start`); points that end on a bound of the
parameter box or unconverged are solved again from other widths.
"""

from __future__ import annotations

import numpy as np
from scipy.special import ndtri

from .. import config
from ..models.geometry import cos_deg, half_angle, incidence_angle, is_lit, lit_cosines, microfacet_incidence
from ..models.lobes import MicrofacetLobe, TorranceSparrowLobe
from ..models.reflection import fresnel as fresnel_reflectance
from ..status import FitStatus
from .optimize import Problem, Solution, solve
from .starts import RS_FLOOR, better_start

#: Level of the reported interval of n.
INTERVAL_LEVEL = 0.95
#: Box of the nonlinear parameters: σ in degrees, m (RMS slope), n.
SIGMA_RANGE = (0.05, 90.0)
M_RANGE = (1e-3, 1.5)
INDEX_RANGE = (1.001, 5.0)
#: Starting σ where the li2007 fit gives none, and the σ of the restarts (degrees).
SIGMA_START = 10.0
RESTART_SIGMAS = (3.0, 8.0, 20.0, 40.0)
#: Stopping rules of the solver: an accepted step that changes no parameter by more than
#: XTOL relative, or lowers the cost by at most FTOL of it (:func:`dichroma.fitting.optimize.solve`).
XTOL, FTOL = 1e-10, 1e-15


def nonlinear_fit(values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, max_iter):
    """The nonlinear or censored fit of points ``(N, B, J)`` from the li2007 estimate
    ``start`` (:func:`dichroma.li2007.pipeline.estimate_curves`); returns the fields of
    :class:`dichroma.FitResult`, diffuse ones (N, B), specular ones (N,)."""
    n_points, bands, _ = values.shape
    t = np.asarray(tilt, dtype=float)[:, None, None]
    theta_i = incidence_angle(incidence, t)
    lit = is_lit(theta_i)
    finite = np.isfinite(values)
    use = lit & finite & ~(saturated if method == "nonlinear" else np.zeros_like(saturated))
    censored = use & saturated if method == "censored" else np.zeros_like(use)
    clean_values = np.where(finite, values, 0.0)
    basis = lit_cosines(incidence, t[:, 0, 0]) if diffuse else None
    alpha = half_angle(incidence, t)
    theta_r = -t  # the same for every sample of a point: (N, 1, 1)
    scale = np.abs(np.where(use, clean_values, 0.0)).max(axis=(1, 2))
    scale = np.where(scale > 0, scale, 1.0)

    spec = start["specular"]
    rs0 = _point_value(spec.specular_reflectance, n_points, bands)
    sigma0 = _point_value(spec.roughness, n_points, bands)
    rd0 = np.nan_to_num(start["diffuse_reflectance"].reshape(n_points, bands)) if diffuse else np.zeros((n_points, 0))
    residual_peak = np.where(
        use & ~censored, clean_values - (rd0[:, :, None] * basis[:, None, :] if diffuse else 0.0), -np.inf
    ).max(axis=(1, 2))
    rs0 = np.where(np.isfinite(rs0) & (rs0 > 0), rs0, np.maximum(residual_peak, 1e-3 * scale))
    sigma0 = np.where(np.isfinite(sigma0) & (sigma0 > 0), sigma0, SIGMA_START)

    if model == "torrance-sparrow":
        factor = np.where(lit, 1.0 / cos_deg(theta_r), 0.0)
        if known_n is not None:
            factor = factor * fresnel_reflectance(known_n[:, :, None], theta_i)
        lobe = TorranceSparrowLobe(alpha, factor)
        theta0 = np.stack([np.log(rs0), np.log(sigma0)], axis=1)
        rd0, theta0 = better_start(
            clean_values,
            use & ~saturated,
            use & saturated,
            1.0 / np.where(noise_sd > 0, noise_sd, 1.0) ** 2,
            basis,
            lobe,
            t[:, 0, 0],
            rd0,
            theta0,
            scale,
        )
        lower = np.stack([np.log(RS_FLOOR * scale), np.full(n_points, np.log(SIGMA_RANGE[0]))], axis=1)
        upper = np.stack([np.log(1e6 * scale), np.full(n_points, np.log(SIGMA_RANGE[1]))], axis=1)
    else:
        lobe = MicrofacetLobe(alpha, microfacet_incidence(incidence) + 0 * t, theta_i, theta_r, lit)
        m0 = np.clip(np.radians(sigma0), *M_RANGE)
        f0 = np.clip(4.0 * m0**2 * rs0, 1e-4, 0.5)
        n0 = (1.0 + np.sqrt(f0)) / (1.0 - np.sqrt(f0))
        theta0 = np.stack([np.log(m0), np.log(np.clip(n0, *INDEX_RANGE) - 1.0)], axis=1)
        lower = np.tile(np.log([M_RANGE[0], INDEX_RANGE[0] - 1.0]), (n_points, 1))
        upper = np.tile(np.log([M_RANGE[1], INDEX_RANGE[1] - 1.0]), (n_points, 1))

    values_in = np.where(use, clean_values, 0.0)
    known_noise = (noise_sd > 0).all(axis=1)
    noise = np.where(noise_sd > 0, noise_sd, 1.0)
    linear0 = rd0
    if method == "censored" and not known_noise.all():
        # Noise unknown: a fit of the unsaturated samples measures it first, band by band.
        free = use & ~censored
        # several bands: a second round weights each band by its first estimate, so a
        # noisy band no longer sets the shared lobe the quiet ones are measured against
        for _ in range(1 if bands == 1 else 2):
            plain = Problem(values_in, free, np.zeros_like(censored), noise, basis, lobe)
            first = _solve(plain, linear0, theta0, lower, upper, _restarts(model, theta0), max_iter)
            shared, _ = lobe(first.theta, np.arange(n_points), False)
            fitted = shared + (first.linear[:, :, None] * basis[:, None, :] if diffuse else 0.0)
            dof = np.maximum(free.sum(axis=2) - diffuse - theta0.shape[1] / bands, 1.0)
            rms = np.sqrt(np.where(free, (values_in - fitted) ** 2, 0.0).sum(axis=2) / dof)
            noise = np.where(noise_sd > 0, noise_sd, np.maximum(rms, 1e-12 * scale[:, None]))
        linear0, theta0 = first.linear, first.theta
        known_noise = np.ones(n_points, bool)
    problem = Problem(values_in, use, censored, noise, basis, lobe)
    sol = _solve(problem, linear0, theta0, lower, upper, _restarts(model, theta0), max_iter)

    n_params = bands * diffuse + theta0.shape[1]
    count = use.sum(axis=(1, 2))
    inflate = np.where(known_noise, 1.0, _residual_sd(sol.cost, count, n_params) ** 2)
    var_lin = sol.var_linear * inflate[:, None]
    cov = sol.cov_theta * inflate[:, None, None]
    sd_theta = _sqrt(np.einsum("npp->np", cov))

    status = np.full(n_points, FitStatus.OK, dtype=np.int8)
    status[~sol.converged] = FitStatus.NOT_CONVERGED
    status[count - censored.sum(axis=(1, 2)) <= n_params] = FitStatus.TOO_FEW_SAMPLES
    status[~(use & ~censored).any(axis=(1, 2))] = FitStatus.ALL_SATURATED
    status[~lit.any(axis=(1, 2))] = FitStatus.NO_LIT_SAMPLES
    status[~finite.all(axis=(1, 2))] = FitStatus.INVALID_INPUT

    nan = np.full(n_points, np.nan)
    p0, p1 = np.exp(sol.theta[:, 0]), np.exp(sol.theta[:, 1])
    # A lobe that vanished into its floor, or whose width ended on a bound (a spike
    # or a flat offset), is not determined by the data: no specular estimate.
    at_lower = sol.theta <= lower + 1e-6
    at_bound = at_lower | (sol.theta >= upper - 1e-6)
    undetermined = at_lower[:, 1] | at_bound[:, 0] if model == "microfacet" else at_lower[:, 0] | at_bound[:, 1]
    status[np.isin(status, (FitStatus.OK, FitStatus.NOT_CONVERGED)) & undetermined] = FitStatus.NO_SPECULAR
    if model == "torrance-sparrow":
        rs, sigma = p0, p1
        out = dict(
            specular_reflectance=rs,
            specular_reflectance_sd=rs * sd_theta[:, 0],
            roughness=sigma,
            roughness_sd=sigma * sd_theta[:, 1],
            beckmann_m=nan,
            beckmann_m_sd=nan,
            refractive_index=nan,
            refractive_index_sd=nan,
            refractive_index_interval=np.full((n_points, 2), np.nan),
        )
    else:
        m, index = p0, 1.0 + p1
        half = ndtri(0.5 + INTERVAL_LEVEL / 2) * sd_theta[:, 1]
        with np.errstate(over="ignore"):  # an undetermined n: the interval reaches infinity
            interval = 1.0 + np.exp(sol.theta[:, 1, None] + np.stack([-half, half], axis=1))
        f0 = fresnel_reflectance(index, 0.0)
        df0 = 4.0 * (index - 1.0) / (index + 1.0) ** 3  # d/dn ((n − 1)/(n + 1))²
        out = dict(
            specular_reflectance=f0,
            specular_reflectance_sd=np.abs(df0) * p1 * sd_theta[:, 1],
            roughness=np.degrees(m),
            roughness_sd=np.degrees(m * sd_theta[:, 0]),
            beckmann_m=m,
            beckmann_m_sd=m * sd_theta[:, 0],
            refractive_index=index,
            refractive_index_sd=p1 * sd_theta[:, 1],
            refractive_index_interval=interval,
        )

    rmse = sol.rmse
    if rmse is None:
        mu, _ = lobe(sol.theta, np.arange(n_points), False)
        if diffuse:
            mu = sol.linear[:, :, None] * basis[:, None, :] + mu
        unsat = lit & finite & ~saturated
        with np.errstate(invalid="ignore"):
            rmse = np.sqrt(np.where(unsat, (clean_values - mu) ** 2, 0.0).sum(axis=2) / unsat.sum(axis=2))

    fitted = np.isin(status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    for name, array in out.items():
        out[name] = np.where(fitted.reshape((-1,) + (1,) * (array.ndim - 1)), array, np.nan)
    rd = sol.linear if diffuse else np.zeros((n_points, bands))
    rd_sd = _sqrt(var_lin) if diffuse else np.zeros((n_points, bands))
    # Rd of a band needs unsaturated samples of that band (in a joint fit a band can lack them)
    keep_rd = (fitted | (status == FitStatus.NO_SPECULAR))[:, None] & (use & ~censored).any(axis=2)
    out.update(
        diffuse_reflectance=np.where(keep_rd, rd, np.nan),
        diffuse_reflectance_sd=np.where(keep_rd, rd_sd, np.nan),
        normal_tilt=np.asarray(tilt, dtype=float),
        status=status,
        iterations=sol.iterations,
        rmse=rmse,
        # SPEC §11: 2 × the negative log-likelihood in units of the noise (given, or measured
        # by a censored fit), censored samples −2 ln P(value ≥ ceiling); NaN where unknown
        chi2=np.where(known_noise, 2.0 * sol.cost, np.nan),
        dof=(count - n_params).astype(float),
    )
    return out


def _solve(problem, linear0, theta0, lower, upper, restarts, max_iter):
    """:func:`dichroma.fitting.optimize.solve`, or its compiled twin for one-band
    Torrance–Sparrow problems (the per-wavelength fits) unless :mod:`dichroma.config` selects the NumPy kernels."""
    lobe = problem.lobe
    n_points, bands, _ = problem.values.shape
    if not config.compiled() or bands != 1 or not isinstance(lobe, TorranceSparrowLobe) or lobe.factor.shape[1] != 1:
        return solve(problem, linear0, theta0, lower, upper, restarts=restarts, max_iter=max_iter, xtol=XTOL, ftol=FTOL)
    from ..kernels.lm import solve_curves

    squeeze = lambda a: np.ascontiguousarray(np.broadcast_to(a, problem.values.shape)[:, 0])  # noqa: E731
    diffuse = problem.basis is not None
    basis = np.ascontiguousarray(problem.basis) if diffuse else np.zeros((n_points, problem.values.shape[2]))
    x0 = np.column_stack([linear0[:, 0] if diffuse else np.zeros(n_points), theta0])
    starts = np.stack(restarts) if len(restarts) else np.zeros((0, n_points, 2))
    x, cost, iterations, converged, var_lin, cov, rmse = solve_curves(
        squeeze(problem.values),
        squeeze(problem.use),
        squeeze(problem.censored),
        np.ascontiguousarray(problem.noise_sd[:, 0], dtype=float),
        basis,
        squeeze(lobe.alpha2),
        squeeze(lobe.factor),
        x0,
        np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float),
        starts,
        diffuse,
        max_iter,
        XTOL,
        FTOL,
    )
    linear = x[:, :1] if diffuse else np.zeros((n_points, 0))
    return Solution(
        linear,
        x[:, 1:],
        cost,
        iterations,
        converged,
        var_lin[:, None] if diffuse else np.zeros((n_points, 0)),
        cov,
        rmse[:, None],
    )


def _restarts(model, theta0):
    """Other starts for points whose first fit ends on a bound or unconverged:
    narrow to broad lobes, of the first start's magnitude (or n = 1.5)."""
    starts = []
    for sigma in RESTART_SIGMAS:
        start = theta0.copy()
        if model == "torrance-sparrow":
            start[:, 1] = np.log(sigma)
        else:
            start[:, 0], start[:, 1] = np.log(np.radians(sigma)), np.log(0.5)
        starts.append(start)
    return starts


def _sqrt(variance):
    """Standard errors from variances; NaN where rounding left a variance negative."""
    variance = np.asarray(variance, dtype=float)
    return np.sqrt(np.where(variance >= 0, variance, np.nan))


def _point_value(per_curve, n_points, bands):
    """One starting value per point from the per-band li2007 estimates."""
    values = per_curve.reshape(n_points, bands)
    if bands == 1:
        return values[:, 0]
    finite = np.isfinite(values)
    safe = np.where(finite, values, 0.0)
    count = finite.sum(axis=1)
    ordered = np.sort(np.where(finite, safe, np.inf), axis=1)
    middle = np.take_along_axis(ordered, np.maximum(count - 1, 0)[:, None] // 2, axis=1)[:, 0]
    return np.where(count > 0, middle, np.nan)


def _residual_sd(cost, count, n_params):
    """Noise SD implied by a fit with unit noise: ``sqrt(2·cost/(k − p))``."""
    return np.sqrt(2.0 * cost / np.maximum(count - n_params, 1))
