"""The nonlinear and censored fits of whole curves (SPEC §10): the problem each point
poses, its solution by the batched solver of :mod:`dichroma.fitting.optimize` (or its
compiled twin, :mod:`dichroma.fitting.compiled`), and
the estimates, standard errors and statuses that follow.

The fits start from the li2007 estimate (a short separation), or, where a
closed-form grid over σ fits the data better, from the grid's best
(:func:`dichroma.fitting.starts.better_start`); points that end on a bound of the
parameter box or unconverged are solved again from other widths.
"""

from __future__ import annotations

import numpy as np

from .. import config
from ..models.chisquare import chi2_quantile
from ..models.geometry import lit_cosines, lit_samples
from ..models.lobes import TILT_UNIT, FreeTiltLobe, TiltedCosine
from ..models.reflection import MODEL_CODES
from ..status import FitStatus
from . import compiled as engine
from .families import (
    AUTO_MODELS,
    ENGINE_KIND,
    KNOWN_N_MODELS,
    PROFILED,
    SIGMA_START,
    cosine_tilt,
    lobe_at,
    lobe_outputs,
    narrow_first,
    restarts_of,
    start_and_box,
)
from .optimize import Problem, _model, solve
from .profile import profile_interval
from .samples import fit_samples

#: Level of the reported intervals of n and Rs.
INTERVAL_LEVEL = 0.95
#: Stopping rules of the solver: a step that would change no parameter by more than XTOL
#: relative (left unevaluated, to the polish), or an accepted one that lowers the cost by at
#: most FTOL of it (:func:`dichroma.fitting.optimize.solve`).
XTOL, FTOL = 1e-10, 1e-15
#: The same for the held-parameter fits of the profile intervals: they need the minimum's
#: cost, which a parameter off by ε misses by O(ε²) (1e-12 of Δχ² at 1e-6), and only as well
#: as the root of the interval's end needs it (:data:`~dichroma.kernels.profile.ROOT_TOL`, 0.01 on the
#: signed root): an ftol of 1e-8 moved no end of 7,890 by more than 4e-4 standard errors from
#: its place at 1e-12, with 30 % fewer iterations (``docs/scaling.md``).
PROFILE_XTOL, PROFILE_FTOL = 1e-6, 1e-8


#: Wald half-widths between an estimate and a limit of its box below which its interval
#: is profiled even without clipped samples.
PROFILE_MARGIN = 2.0
#: Wald SE of a profiled (log) parameter above which a clipped fit's interval is profiled.
PROFILE_SPREAD = 0.05
#: Level of the χ² test behind ``POOR_FIT`` (SPEC §11).
POOR_FIT_LEVEL = 0.999
#: Farthest a fitted tilt may move from its start (degrees), and from the normal.
TILT_REACH, TILT_LIMIT = 30.0, 80.0
#: Statuses of a fit the later checks (profile, χ² test) still judge.
_KEPT = (FitStatus.OK, FitStatus.NOT_CONVERGED, FitStatus.AT_BOUND, FitStatus.POOR_FIT)
#: … and the statuses whose estimates are written: with them a fit whose profile interval
#: reaches its limit (SPEC §11: its value kept; its lobe's standard errors are not written, as
#: the likelihood's curvature at the estimate does not describe a profile open to the limit).
_WRITTEN = (*_KEPT, FitStatus.NOT_IDENTIFIABLE)


def nonlinear_fit(
    values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, max_iter, groups=None
):
    """The nonlinear or censored fit of points ``(N, B, J)`` from the li2007 estimate
    ``start`` (:func:`dichroma.li2007.pipeline.estimate_curves`); returns the fields of
    :class:`dichroma.FitResult`, diffuse ones (N, B), specular ones (N,).

    ``tilt`` (N,) is the points' known τ, or ``None``: then τ is a free parameter,
    started from the li2007 estimate (a lobe) or from the cosine's shape (Lambert).
    ``model="auto"`` fits every model of :data:`AUTO_MODELS` and keeps, per point, the
    one of least ``BIC = χ² + k ln N_used`` (SPEC §11); ``groups`` (N,) labels the curves
    that are the bands of one point in a per-wavelength fit, which then share the model
    of least summed BIC.
    """
    if model != "auto":
        out = _fit_model(values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, max_iter)
        out.pop("bic")
        return out
    bands = values.shape[1]
    models = [
        m
        for m in AUTO_MODELS
        if (diffuse or m != "lambert") and (known_n is None or m in KNOWN_N_MODELS) and (bands > 1 or m != "coloured")
    ]
    fits = [
        _fit_model(values, incidence, saturated, noise_sd, tilt, start, method, m, known_n, diffuse, max_iter)
        for m in models
    ]
    bic = np.stack([f.pop("bic") for f in fits])
    bic = np.where(np.isfinite(bic), bic, np.inf)
    if groups is not None:  # the bands of a point share their model: the least summed BIC
        _, which = np.unique(groups, return_inverse=True)
        totals = np.stack([np.bincount(which, weights=np.nan_to_num(b, posinf=1e300)) for b in bic])
        bic = totals[:, which]
    best = np.argmin(bic, axis=0)
    out = {}
    for name in fits[0]:
        stack = np.stack([f[name] for f in fits])
        out[name] = np.take_along_axis(stack, best.reshape((1, -1) + (1,) * (stack.ndim - 2)), axis=0)[0]
    out["iterations"] = np.sum([f["iterations"] for f in fits], axis=0)
    return out


def _fit_model(values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, max_iter):
    """:func:`nonlinear_fit` of one model; its fields plus ``bic`` (N,)."""
    n_points, bands, n_samples = values.shape
    free_tilt = tilt is None
    spec = start["specular"]
    if free_tilt:  # every sample may be lit
        lit = np.ones((n_points, 1, n_samples), bool)
    else:
        tilt0 = np.asarray(tilt, dtype=float)
        lit = lit_samples(incidence, tilt0)
    samples = fit_samples(values, saturated, lit, method == "censored")
    clean_values, values_in, use, censored, scale = samples[:5]
    unsaturated = use & ~censored  # lit (at the start), finite and not saturated, for either method
    if free_tilt:
        if model == "lambert":
            tilt0 = cosine_tilt(clean_values, incidence, unsaturated)
        else:
            tilt0 = start["normal_tilt"].reshape(n_points, bands)
            tilt0 = np.nan_to_num(np.nanmedian(tilt0, axis=1) if bands > 1 else tilt0[:, 0])
        tilt0 = np.clip(tilt0, -TILT_LIMIT + 1.0, TILT_LIMIT - 1.0)
    t = tilt0[:, None, None]
    basis = lit_cosines(incidence, tilt0) if diffuse else None

    rs0 = _point_value(spec.specular_reflectance, n_points, bands)
    sigma0 = _point_value(spec.roughness, n_points, bands)
    rd0 = np.nan_to_num(start["diffuse_reflectance"].reshape(n_points, bands)) if diffuse else np.zeros((n_points, 0))
    # no li2007 lobe: the peak of the residual of its diffuse term
    lobe_found = np.isfinite(rs0) & (rs0 > 0)
    bare = np.flatnonzero(~lobe_found)
    residual = clean_values[bare] - (rd0[bare, :, None] * basis[bare, None, :] if diffuse else 0.0)
    peak = np.full(n_points, -np.inf)
    peak[bare] = np.where(unsaturated[bare], residual, -np.inf).max(axis=(1, 2), initial=-np.inf)
    rs0 = np.where(lobe_found, rs0, np.maximum(peak, 1e-3 * scale))
    sigma0 = np.where(np.isfinite(sigma0) & (sigma0 > 0), sigma0, SIGMA_START)

    lobe = lobe_at(model, incidence, t, slice(None), known_n, bands)
    rd0, theta0, lower, upper = start_and_box(
        model, clean_values, use, saturated, noise_sd, basis, lobe, tilt0, spec, rd0, rs0, sigma0, scale
    )
    restarts = restarts_of(model, theta0)
    n_shape = theta0.shape[1]  # the lobe's own parameters; a free tilt comes after them
    if free_tilt:
        lobe = FreeTiltLobe(lambda tau, rows: lobe_at(model, incidence, tau, rows, known_n, bands), lobe.names)
        basis = TiltedCosine(incidence) if diffuse else None
        column = lambda a: np.column_stack([theta0, a / TILT_UNIT])  # noqa: E731
        low_tilt = np.maximum(tilt0 - TILT_REACH, -TILT_LIMIT)
        high_tilt = np.minimum(tilt0 + TILT_REACH, TILT_LIMIT)
        lower, upper = np.column_stack([lower, low_tilt / TILT_UNIT]), np.column_stack([upper, high_tilt / TILT_UNIT])
        restarts = [np.column_stack([r, tilt0 / TILT_UNIT]) for r in restarts]
        theta0 = column(tilt0)

    geometry = engine.Geometry(ENGINE_KIND[model], np.asarray(incidence, float), tilt0, free_tilt, known_n)
    given_noise = (noise_sd > 0).all(axis=1)
    known_noise = given_noise.copy()
    noise = np.where(noise_sd > 0, noise_sd, 1.0)
    linear0 = rd0
    n_lobe = theta0.shape[1]
    if method == "censored" and not known_noise.all():
        # Noise unknown: a fit of the unsaturated samples measures it first, band by band.
        free = unsaturated
        # several bands: a second round weights each band by its first estimate, so a
        # noisy band no longer sets the shared lobe the quiet ones are measured against
        for _ in range(1 if bands == 1 else 2):
            plain = Problem(values_in, free, np.zeros_like(censored), noise, basis, lobe)
            first = _solve(plain, geometry, linear0, theta0, lower, upper, restarts, max_iter)
            dof = np.maximum(free.sum(axis=2) - diffuse - n_lobe / bands, 1.0)
            rms = np.sqrt(_residual_squares(plain, geometry, first, values_in, free) / dof)
            noise = np.where(noise_sd > 0, noise_sd, np.maximum(rms, 1e-12 * scale[:, None]))
        # only the points whose noise was measured start from that fit: the others are
        # fitted as they would be alone (a point's result never depends on its batch)
        measured = ~known_noise
        linear0 = np.where(measured[:, None], first.linear, linear0)
        theta0 = np.where(measured[:, None], first.theta, theta0)
        known_noise = np.ones(n_points, bool)
    problem = Problem(values_in, use, censored, noise, basis, lobe)
    sol = _solve(problem, geometry, linear0, theta0, lower, upper, restarts, max_iter)
    if model == "two-lobe":
        sol = narrow_first(sol)

    if free_tilt:  # the geometry at the fitted tilt
        tilt_fit = sol.theta[:, -1] * TILT_UNIT
        lit = lit_samples(incidence, tilt_fit)
    else:
        tilt_fit = tilt0
    n_params = bands * diffuse + n_lobe
    band_count = samples.band_use
    count = band_count.sum(axis=1)
    n_censored = samples.band_censored.sum(axis=1)
    chi2 = 2.0 * sol.cost
    dof = (count - n_params).astype(float)
    # SPEC §11: standard errors widened by the misfit where the noise is given; a measured
    # noise already carries it (inflate is then the residual variance of a unit-noise fit)
    with np.errstate(divide="ignore", invalid="ignore"):
        misfit = np.where(given_noise & (dof > 0), np.maximum(1.0, chi2 / dof), 1.0)
    inflate = np.where(known_noise, misfit, _residual_sd(sol.cost, count, n_params) ** 2)
    var_lin = sol.var_linear * inflate[:, None]
    cov = sol.cov_theta * inflate[:, None, None]
    sd_theta = _sqrt(np.einsum("npp->np", cov))

    status = np.full(n_points, FitStatus.OK, dtype=np.int8)
    status[~sol.converged] = FitStatus.NOT_CONVERGED
    at_lower = sol.theta <= lower + 1e-6
    at_upper = sol.theta >= upper - 1e-6
    held = sol.held.any(axis=1) if sol.held is not None else np.zeros(n_points, bool)
    bounded = held | (at_lower | at_upper)[:, n_shape:].any(axis=1)  # Rd = 0, or τ at its reach
    if model == "two-lobe":
        # the fit needs its narrow lobe (no lobe, or a width on a bound: no specular) and
        # reports a second lobe on a bound
        bounded |= at_upper[:, [0, 2]].any(axis=1) | at_lower[:, 2] | (at_lower | at_upper)[:, 3]
        undetermined = at_lower[:, 0] | (at_lower | at_upper)[:, 1]
    elif model in ("torrance-sparrow", "coloured"):  # Rs at its ceiling; no lobe left, or σ at a bound
        width = n_shape - 1
        bounded |= at_upper[:, :width].any(axis=1)
        undetermined = at_lower[:, :width].all(axis=1) | (at_lower | at_upper)[:, width]
    elif model == "lambert":
        undetermined = np.ones(n_points, bool)
    else:  # n at its ceiling; a lobe of n → 1 vanished, and m at either end is not determined
        bounded |= at_upper[:, 1]
        undetermined = at_lower[:, 1] | (at_lower | at_upper)[:, 0]
    status[(status == FitStatus.OK) & bounded] = FitStatus.AT_BOUND
    # A lobe that vanished into its floor, or whose width ended on a bound (a spike
    # or a flat offset), is not determined by the data: no specular estimate.
    status[np.isin(status, _KEPT) & undetermined] = FitStatus.NO_SPECULAR
    # profile intervals of n (microfacet models) or Rs (Torrance–Sparrow), at the χ² rise of
    # 95 % widened as the standard errors are; an end at its limit: not identifiable
    column = PROFILED.get(model)
    interval, reached = np.full((n_points, 2), np.nan), np.zeros((n_points, 2), bool)
    if column is not None:
        fitted_rows = np.isin(status, _KEPT) & ~undetermined
        threshold = chi2_quantile(INTERVAL_LEVEL, 1) * inflate
        # Where no limit is near and ψ is either seen whole (no clipped sample) or pinned to a
        # few % (a Wald SE of log Rs or log(n − 1) below PROFILE_SPREAD), the likelihood in ψ
        # is Gaussian out to the interval's ends and the profile is the Wald interval (their
        # widths agree to 1e-4 on unclipped microfacet fits, coverage 94.1 and 94.3 % on
        # clipped Torrance–Sparrow ones): it is computed only where the two may differ.
        psi, half = sol.theta[:, column], np.sqrt(threshold) * sd_theta[:, column]
        wald = np.stack([psi - half, psi + half], axis=1)
        near = ~np.isfinite(half) | (psi - PROFILE_MARGIN * half <= lower[:, column])
        near |= psi + PROFILE_MARGIN * half >= upper[:, column]
        loose = (n_censored > 0) & (half / 1.96 > PROFILE_SPREAD)
        needed = fitted_rows & (loose | near)
        rows = np.flatnonzero(needed)
        if config.compiled():
            interval, reached = engine.profile_interval(
                problem, geometry, sol, column, lower, upper, threshold, rows, xtol=PROFILE_XTOL, ftol=PROFILE_FTOL
            )
        else:
            interval, reached = profile_interval(
                problem, sol, column, lower, upper, threshold, rows, xtol=PROFILE_XTOL, ftol=PROFILE_FTOL
            )
        interval = np.where((fitted_rows & ~needed)[:, None], wald, interval)
        status[(status == FitStatus.OK) & reached.any(axis=1)] = FitStatus.NOT_IDENTIFIABLE
    dofs, which = np.unique(np.maximum(dof, 1), return_inverse=True)  # a few distinct values
    poor = given_noise & (dof > 0) & (chi2 > chi2_quantile(POOR_FIT_LEVEL, dofs)[which.reshape(dof.shape)])
    status[poor & np.isin(status, _KEPT + (FitStatus.NO_SPECULAR,))] = FitStatus.POOR_FIT
    status[count - n_censored <= n_params] = FitStatus.TOO_FEW_SAMPLES
    status[count == n_censored] = FitStatus.ALL_SATURATED
    status[~lit.any(axis=(1, 2))] = FitStatus.NO_LIT_SAMPLES
    status[~samples.finite] = FitStatus.INVALID_INPUT

    nan = np.full(n_points, np.nan)
    out = lobe_outputs(model, sol.theta[:, :n_shape], sd_theta[:, :n_shape], interval, n_points, bands)
    unsat = unsaturated & lit if free_tilt else unsaturated  # at the fitted tilt
    with np.errstate(invalid="ignore"):
        rmse = np.sqrt(_residual_squares(problem, geometry, sol, clean_values, unsat) / unsat.sum(axis=2))

    fitted = np.isin(status, _WRITTEN) & ~undetermined
    open_ended = status == FitStatus.NOT_IDENTIFIABLE
    for name, array in out.items():
        written = (fitted & ~open_ended) if name.endswith("_sd") else fitted
        out[name] = np.where(written.reshape((-1,) + (1,) * (array.ndim - 1)), array, np.nan)
    rd = sol.linear if diffuse else np.zeros((n_points, bands))
    rd_sd = _sqrt(var_lin) if diffuse else np.zeros((n_points, bands))
    # Rd of a band needs unsaturated samples of that band (in a joint fit a band can lack them)
    keep_rd = (np.isin(status, _WRITTEN) | (status == FitStatus.NO_SPECULAR))[:, None] & (
        samples.band_use > samples.band_censored
    )
    tilt_sd = sd_theta[:, -1] * TILT_UNIT if free_tilt else np.zeros(n_points)
    # An OK fit whose standard errors are not finite has an information matrix singular to float64
    # (noise SDs 1e100 apart across a joint fit's bands): the data, so weighed, do not bound it.
    unbounded = ~np.isfinite(sd_theta).all(axis=1) | ~np.isfinite(np.where(keep_rd, rd_sd, 0.0)).all(axis=1)
    status[(status == FitStatus.OK) & unbounded] = FitStatus.NOT_IDENTIFIABLE
    out.update(
        diffuse_reflectance=np.where(keep_rd, rd, np.nan),
        diffuse_reflectance_sd=np.where(keep_rd, rd_sd, np.nan),
        normal_tilt=tilt_fit,
        normal_tilt_sd=np.where(status == FitStatus.INVALID_INPUT, nan, tilt_sd),
        status=status,
        iterations=sol.iterations,
        rmse=rmse,
        # SPEC §11: 2 × the negative log-likelihood in units of the noise (given, or measured
        # by a censored fit), censored samples −2 ln P(value ≥ ceiling); NaN where unknown
        chi2=np.where(known_noise, chi2, np.nan),
        dof=dof,
        model=np.full(n_points, MODEL_CODES[model], dtype=np.int8),
        bic=_bic(sol.cost, problem.noise_sd, band_count, known_noise, method, n_params),
    )
    return out


def _residual_squares(problem, geometry, sol, values, mask):
    """``Σ (y − μ)²`` (N, B) of ``values`` over the samples ``mask`` at the solution."""
    if config.compiled():
        return engine.residual_squares(problem, geometry, sol, values, mask)
    rows = np.arange(problem.values.shape[0])
    mu, _ = _model(problem, rows, sol.linear, sol.theta, False)
    return np.where(mask, (values - mu) ** 2, 0.0).sum(axis=2)


def _bic(cost, noise_sd, band_count, known_noise, method, n_params):
    """``BIC = −2 ln L + k ln N_used`` of each point (SPEC §11), ``band_count`` (N, B) the
    samples each band uses: with the noise known (given or measured) ``−2 ln L`` is χ² plus
    the noise's ``Σ ln s²``, which the models share; with it unknown (nonlinear), the profile
    ``N ln(SSR/N)``."""
    count = band_count.sum(axis=1)
    log_noise = 2.0 * (band_count * np.log(noise_sd)).sum(axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        unknown = count * np.log(np.maximum(2.0 * cost, 1e-300) / count)
    deviance = np.where(known_noise | (method == "censored"), 2.0 * cost + log_noise, unknown)
    with np.errstate(divide="ignore"):
        return deviance + n_params * np.log(np.maximum(count, 1))


def _solve(problem, geometry, linear0, theta0, lower, upper, restarts, max_iter):
    """:func:`dichroma.fitting.optimize.solve`, or its compiled twin (:mod:`dichroma.kernels.lm`)
    unless :mod:`dichroma.config` selects the NumPy kernels."""
    if config.compiled():
        return engine.solve(problem, geometry, linear0, theta0, lower, upper, restarts, max_iter, XTOL, FTOL)
    options = dict(restarts=restarts, max_iter=max_iter, xtol=XTOL, ftol=FTOL, nonnegative=True)
    return solve(problem, linear0, theta0, lower, upper, **options)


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
