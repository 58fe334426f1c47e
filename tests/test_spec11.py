"""SPEC §11 (bounds, goodness of fit, standard errors, the tilt as a parameter, GGX and
``model="auto"``) of :func:`dichroma.fit` against independent computations.

Every expected value here is computed in this file from the SPEC's formulas (§1 geometry,
§2 Lambert and Torrance–Sparrow, §10 Beckmann microfacet, §11 GGX) with SciPy:
``scipy.optimize.least_squares`` / ``curve_fit`` for the fits, ``scipy.stats.chi2`` for the
χ² test. dichroma's internals are not used; :func:`dichroma.fit` is only called and its
public outputs read.

The objective of the full-curve fits (SPEC §11, "Goodness of fit") in units of the noise ``s``:
``χ² = Σ_unsaturated ((y − μ)/s)² + Σ_censored −2 ln Φ((μ − c)/s)``. The second term is the
square of the pseudo-residual ``sqrt(−2 ln Φ(z))``, so ``least_squares`` states it directly.
A censored sample reads its ceiling ``c`` (the sensor clipped it there).

Curves: light positions −90° … 90° every 0.75° (241 samples), camera at 0°, calibrated
units; Gaussian noise of known SD added to every sample, lit or not (a sensor sees noise
everywhere).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import optimize, stats
from scipy.special import erfc, log_ndtr

import dichroma
from dichroma import FitStatus
from dichroma.models.reflection import MODEL_CODES

LIGHT = np.arange(-90, 90.01, 0.75)
J = LIGHT.size
RAD = np.pi / 180.0
#: free parameters per model with the tilt given (SPEC §11: Rd; Rd, Rs, σ; Rd, width, n)
K = {"lambert": 1, "torrance-sparrow": 3, "microfacet": 3, "ggx": 3}
POOR_LEVEL = 0.999


# ------------------------------------------------------------------ the SPEC's formulas


def geometry(tau):
    """SPEC §1: θi = θL − τ, α = θL/2 − τ, θr = −τ, θd = θL/2 (degrees), and lit = |θi| < 90°."""
    theta_i = LIGHT - tau
    return theta_i, LIGHT / 2.0 - tau, np.full(J, -float(tau)), LIGHT / 2.0, np.abs(theta_i) < 90.0


def fresnel(n, theta):
    """SPEC §2, Eq. 2.8, dielectric."""
    c = np.abs(np.cos(theta * RAD))
    g = np.sqrt(n**2 + c**2 - 1.0)
    return 0.5 * (g - c) ** 2 / (g + c) ** 2 * (1.0 + (c * (g + c) - 1.0) ** 2 / (c * (g - c) + 1.0) ** 2)


def ggx_d_g1(width, alpha, theta):
    """SPEC §11: D = a² / (π cos⁴α (a² + tan²α)²), G1 = 2 / (1 + √(1 + a² tan²θ))."""
    a2 = width**2
    d = a2 / (np.pi * np.cos(alpha * RAD) ** 4 * (a2 + np.tan(alpha * RAD) ** 2) ** 2)
    return d, lambda t: 2.0 / (1.0 + np.sqrt(1.0 + a2 * np.tan(t * RAD) ** 2))


def beckmann_d_g1(width, alpha, theta):
    """SPEC §10: Beckmann D = exp(−tan²α/m²)/(π m² cos⁴α) and its exact Smith G1 = 1/(1 + Λ),
    Λ(b) = (erf(b) − 1)/2 + exp(−b²)/(2b√π), b = 1/(m |tan θ|) (Walter et al. 2007, Eq. 25–27)."""
    m2 = width**2
    d = np.exp(-(np.tan(alpha * RAD) ** 2) / m2) / (np.pi * m2 * np.cos(alpha * RAD) ** 4)

    def g1(t):
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
            b = 1.0 / (width * np.abs(np.tan(t * RAD)))
            lam = -0.5 * erfc(b) + np.exp(-(b**2)) / (2.0 * b * np.sqrt(np.pi))
            return np.where(np.isinf(b), 1.0, 1.0 / (1.0 + lam))

    return d, g1


def curve(model, p, tau=0.0):
    """The clean reflection of ``model`` at parameters ``p`` over LIGHT, 0 where unlit (SPEC §1).

    lambert ``(Rd,)``; torrance-sparrow ``(Rd, Rs, σ°)`` with F = 1 (SPEC §2);
    microfacet / ggx ``(Rd, width, n)``: ``Rd cos θi + π F(n, θd) D(α) G1(θi) G1(θr) / (4 cos θr)``,
    the Cook–Torrance BRDF times π cos θi in calibrated units (SPEC §0, §10, §11).
    """
    theta_i, alpha, theta_r, theta_d, lit = geometry(tau)
    diffuse = p[0] * np.cos(theta_i * RAD)
    if model == "lambert":
        lobe = 0.0
    elif model == "torrance-sparrow":
        lobe = p[1] * np.exp(-((alpha / p[2]) ** 2)) / np.cos(theta_r * RAD)
    else:
        d, g1 = (ggx_d_g1 if model == "ggx" else beckmann_d_g1)(p[1], alpha, theta_i)
        with np.errstate(invalid="ignore", over="ignore"):
            lobe = np.pi * fresnel(p[2], theta_d) * d * g1(theta_i) * g1(theta_r) / (4.0 * np.cos(theta_r * RAD))
    return np.where(lit, diffuse + lobe, 0.0)


def estimate(res, model, i):
    """The parameters of curve ``i`` of a FitResult in :func:`curve`'s layout (the GGX and
    Beckmann width is the roughness in radians: dichroma reports σ = degrees(width))."""
    rd = res.diffuse_reflectance[i]
    if model == "lambert":
        return np.array([rd])
    if model == "torrance-sparrow":
        return np.array([rd, res.specular_reflectance[i], res.roughness[i]])
    return np.array([rd, np.radians(res.roughness[i]), res.refractive_index[i]])


# ------------------------------------------------------------------ the independent objective


def pseudo_residuals(mu, y, s, use, censored):
    """``(y − μ)/s`` on used unsaturated samples, ``sqrt(−2 ln Φ((μ − y)/s))`` on censored ones."""
    r = np.where(use & ~censored, (y - mu) / s, 0.0)
    z = (mu - y) / s
    return np.where(censored, np.sqrt(np.maximum(-2.0 * log_ndtr(z), 0.0)), r)


def chi2_of(mu, y, s, use, censored):
    return float((pseudo_residuals(mu, y, s, use, censored) ** 2).sum())


def lsq(model, y, s, use, censored, p0, lower, upper, tau=0.0, free_tilt=False):
    """``least_squares`` (trf, 3-point Jacobian, tolerances near rounding) of the SPEC objective.

    With ``free_tilt`` the last parameter is τ and ``use`` covers every sample: the model
    is 0 where the sample is unlit at the current τ, so those samples are fitted too
    (that is the only way a tilt that would light a dark sample is penalised).
    """

    def mu_of(p):
        return curve(model, p[:-1], p[-1]) if free_tilt else curve(model, p, tau)

    def fun(p):
        return pseudo_residuals(mu_of(p), y, s, use, censored)[use]

    out = optimize.least_squares(
        fun,
        p0,
        bounds=(lower, upper),
        method="trf",
        jac="3-point",
        x_scale=np.maximum(np.abs(np.asarray(p0, float)), 1e-2),
        ftol=1e-15,
        xtol=1e-15,
        gtol=1e-15,
        max_nfev=5000,
    )
    return out.x, mu_of


def information(mu_of, p, y, s, use, censored, fixed=()):
    """The Gauss–Newton information ``Σ w ∇μ ∇μᵀ`` of the Gaussian (Tobit) likelihood:
    ``w = 1/s²`` on unsaturated samples, the curvature ``λ(z + λ)/s²`` of ``−ln Φ(z)`` on censored
    ones (``λ = φ(z)/Φ(z)``). ``∇μ`` by central differences (relative step 1e-6: truncation
    and rounding both below 1e-9 of the derivative); parameters ``fixed`` are left out."""
    p = np.asarray(p, float)
    free = [k for k in range(p.size) if k not in fixed]
    grads = []
    for k in free:
        h = 1e-6 * max(abs(p[k]), 1e-2)
        up, dn = p.copy(), p.copy()
        up[k] += h
        dn[k] -= h
        grads.append((mu_of(up) - mu_of(dn)) / (2 * h))
    grads = np.array(grads)
    z = (mu_of(p) - y) / s
    lam = np.exp(stats.norm.logpdf(z) - log_ndtr(z))
    w = np.where(censored, lam * (z + lam), 1.0) / s**2 * use
    return np.einsum("j,aj,bj->ab", w, grads, grads)


def ts_grid_start(y, s, use, tau=0.0):
    """Global start of a Torrance–Sparrow fit: for σ on a grid, non-negative least squares in
    (Rd, Rs) (the model is linear in them for a fixed σ); the σ of least SSR."""
    theta_i, alpha, theta_r, _, lit = geometry(tau)
    best = (np.inf, None)
    for sigma in np.geomspace(0.3, 80.0, 60):
        basis = np.stack([np.cos(theta_i * RAD), np.exp(-((alpha / sigma) ** 2)) / np.cos(theta_r * RAD)], axis=1)
        coef, rnorm = optimize.nnls(basis[use] / s, y[use] / s)
        if rnorm < best[0]:
            best = (rnorm, np.array([coef[0], max(coef[1], 1e-6), sigma]))
    return best[1]


def ts_fit(y, s, use, censored, tau=0.0):
    """Independent Torrance–Sparrow fit with the SPEC's bounds (Rd ≥ 0, Rs ≥ 0, σ > 0)."""
    p0 = ts_grid_start(y, s, use & ~censored, tau)
    p0[0] = max(p0[0], 1e-3)  # least_squares needs a strictly feasible start
    return lsq("torrance-sparrow", y, s, use, censored, p0, [0.0, 0.0, 0.05], [np.inf, np.inf, 90.0], tau=tau)


def noisy(clean, s, rng, clip=None):
    """Gaussian noise of SD ``s`` on every sample; with ``clip`` the sensor clips after the noise
    (SPEC §7, the physical order) and flags what it clipped."""
    y = clean + rng.normal(0.0, s, clean.shape)
    if clip is None:
        return y, np.zeros(y.shape, bool)
    clip = np.asarray(clip, float)[..., None]
    return np.minimum(y, clip), y >= clip


LIT0 = geometry(0.0)[4]  # lit samples at τ = 0: the 239 with |θL| < 90°
NO_CENSORED = np.zeros(J, bool)


# ------------------------------------------------------------------ 1. bounds: Rd ≥ 0


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
def test_rd_never_negative_and_at_bound_matches_bounded_least_squares(method):
    """True Rd = 0 (a pure Torrance–Sparrow lobe plus noise, its top 20 % clipped and flagged):
    the unconstrained optimum of Rd is about symmetric around 0, so about half the curves end on
    the bound. dichroma must give no Rd < 0, AT_BOUND where Rd = 0, and the optimum in the box
    Rd ≥ 0 of the SPEC objective: least squares on the lit unsaturated samples (nonlinear), the
    censored likelihood on every lit sample (censored).

    Tolerance 1e-5 relative on Rs and σ: both solvers stop within ~1e-8 relative of the minimum
    of a smooth, well-conditioned problem (σ 5–12°, 15–30 samples across the lobe)."""
    rng = np.random.default_rng(11)
    n, s = 40, 0.01
    rs = rng.uniform(0.5, 1.5, n)
    sigma = rng.uniform(5.0, 12.0, n)
    clean = np.array([curve("torrance-sparrow", (0.0, rs[i], sigma[i])) for i in range(n)])
    y, sat = noisy(clean, s, rng, clip=0.8 * clean.max(axis=1))  # the top 20 % clipped
    res = dichroma.fit(y, LIGHT, saturated=sat, noise_sd=s, normal_tilt=0.0, method=method)

    assert np.all(res.diffuse_reflectance >= 0.0)
    at_zero = res.diffuse_reflectance == 0.0
    assert 8 <= at_zero.sum() <= 32, at_zero.sum()  # ~half of 40 (binomial, ±3.8 SD)

    ppf = stats.chi2.ppf(POOR_LEVEL, LIT0.sum() - 3)
    use = np.broadcast_to(LIT0, y.shape) & (True if method == "censored" else ~sat)
    censored = sat & use if method == "censored" else np.zeros_like(sat)
    for i in range(n):
        p, mu_of = ts_fit(y[i], s, use[i], censored[i])
        got = estimate(res, "torrance-sparrow", i)
        np.testing.assert_allclose(got[1:], p[1:], rtol=1e-5, err_msg=f"curve {i}")
        # Rd: the bounded optimum's, to 1e-6 of the lobe's magnitude
        np.testing.assert_allclose(got[0], p[0], atol=1e-6 * rs[i], err_msg=f"curve {i}")
        if at_zero[i]:
            # KKT at Rd = 0: raising Rd from 0 raises χ² (the gradient points into the box)
            chi2_rd = [chi2_of(mu_of([rd, got[1], got[2]]), y[i], s, use[i], censored[i]) for rd in (0.0, 1e-5)]
            assert chi2_rd[1] > chi2_rd[0]
            if chi2_of(mu_of(got), y[i], s, use[i], censored[i]) <= ppf:
                assert res.status[i] == FitStatus.AT_BOUND, (i, res.status[i])
        else:
            assert res.status[i] != FitStatus.AT_BOUND, (i, res.status[i])


# ------------------------------------------------------------------ 2. POOR_FIT, chi2 and dof


@pytest.fixture(scope="module")
def ggx_curves_ts_fit():
    """GGX curves (heavy tails) with small known noise, fitted with the Torrance–Sparrow model."""
    rng = np.random.default_rng(21)
    n, s = 60, 0.003
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.08, 0.3, n), rng.uniform(1.4, 1.8, n)])
    y, sat = noisy(np.array([curve("ggx", t) for t in truth]), s, rng)
    res = dichroma.fit(y, LIGHT, noise_sd=s, normal_tilt=0.0, method="nonlinear", model="torrance-sparrow")
    return y, s, res


@pytest.fixture(scope="module")
def ts_curves_ts_fit():
    """500 Torrance–Sparrow curves with known noise, fitted with the model that drew them."""
    rng = np.random.default_rng(22)
    n, s = 500, 0.01
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.3, 1.5, n), rng.uniform(4.0, 15.0, n)])
    y, _ = noisy(np.array([curve("torrance-sparrow", t) for t in truth]), s, rng)
    res = dichroma.fit(y, LIGHT, noise_sd=s, normal_tilt=0.0, method="nonlinear", model="torrance-sparrow")
    return y, s, truth, res


def _my_chi2(y, s, res, model="torrance-sparrow"):
    return np.array([chi2_of(curve(model, estimate(res, model, i)), y[i], s, LIT0, NO_CENSORED) for i in range(len(y))])


def test_chi2_and_dof_are_those_of_the_fitted_parameters(ggx_curves_ts_fit, ts_curves_ts_fit):
    """chi2 = Σ ((y − μ)/s)² over the used samples (the 239 lit ones: |θL| = 90° is unlit, SPEC §1)
    at the reported parameters, and dof = 239 − 3. Relative 1e-9: the same sum, in another order."""
    ts_y, ts_s, _, ts_res = ts_curves_ts_fit
    for y, s, res in (ggx_curves_ts_fit, (ts_y, ts_s, ts_res)):
        np.testing.assert_allclose(res.chi2, _my_chi2(y, s, res), rtol=1e-9)
        np.testing.assert_array_equal(res.dof, LIT0.sum() - K["torrance-sparrow"])


def test_poor_fit_flags_a_wrong_lobe(ggx_curves_ts_fit):
    """GGX tails under a Gaussian lobe at noise 0.003: the misfit is many times the noise, so the
    χ² test rejects nearly every curve. POOR_FIT exactly where my χ² exceeds χ²_0.999(dof)."""
    y, s, res = ggx_curves_ts_fit
    dof = LIT0.sum() - 3
    poor = _my_chi2(y, s, res) > stats.chi2.ppf(POOR_LEVEL, dof)
    assert poor.mean() >= 0.9, poor.mean()
    np.testing.assert_array_equal(res.status == FitStatus.POOR_FIT, poor)
    # its estimates are still written (SPEC §11)
    assert np.isfinite(res.specular_reflectance[poor]).all() and np.isfinite(res.roughness[poor]).all()


def test_poor_fit_is_rare_under_the_right_model(ts_curves_ts_fit):
    """The right model: P(χ² > χ²_0.999) = 0.001 per curve; of 500, P(≥ 10 flagged) < 1e-12
    (binomial). The χ² mean is dof within 4 SE (SE = √(2 dof/500))."""
    y, s, truth, res = ts_curves_ts_fit
    dof = LIT0.sum() - 3
    poor = _my_chi2(y, s, res) > stats.chi2.ppf(POOR_LEVEL, dof)
    np.testing.assert_array_equal(res.status == FitStatus.POOR_FIT, poor)
    assert (res.status == FitStatus.POOR_FIT).sum() <= 10
    assert abs(res.chi2.mean() - dof) < 4 * np.sqrt(2 * dof / len(y))


# ------------------------------------------------------------------ 3. standard errors and the misfit


def _curve_fit_se(y, s, p0, absolute_sigma):
    """SEs of ``curve_fit`` on the lit samples at τ = 0 from ``p0`` (my optimum). With
    ``absolute_sigma=False`` SciPy scales the covariance by χ²/dof, the SPEC's max(1, √(χ²/dof))
    on the SEs when χ²/dof > 1."""

    def f(_, rd, rs, sigma):
        return curve("torrance-sparrow", (rd, rs, sigma))[LIT0]

    p, cov = optimize.curve_fit(
        f,
        LIGHT[LIT0],
        y[LIT0],
        p0=p0,
        sigma=np.full(LIT0.sum(), s),
        absolute_sigma=absolute_sigma,
        bounds=([0.0, 0.0, 0.05], [np.inf, np.inf, 90.0]),
        ftol=1e-15,
        xtol=1e-15,
        gtol=1e-15,
    )
    return p, np.sqrt(np.diag(cov))


def _reported_se(res, i):
    return np.array([res.diffuse_reflectance_sd[i], res.specular_reflectance_sd[i], res.roughness_sd[i]])


def test_poor_fit_standard_errors_are_scaled_by_the_misfit(ggx_curves_ts_fit):
    """SPEC §11: SEs × max(1, √(χ²/dof)). For POOR_FIT curves χ²/dof ≫ 1 and the SEs are those of
    ``curve_fit(absolute_sigma=False)``. Tolerance 1e-3 relative: the two optima agree to ~1e-8 and
    curve_fit's 2-point Jacobian is good to ~1e-7; POOR_FIT means χ²/dof > 1.32 at dof 236, and
    here χ²/dof is 1.3–180, so the factor √(χ²/dof) is 1.15–13."""
    y, s, res = ggx_curves_ts_fit
    poor = np.flatnonzero(res.status == FitStatus.POOR_FIT)
    assert poor.size >= 20
    for i in poor[:20]:
        p0, _ = ts_fit(y[i], s, LIT0, NO_CENSORED)
        p, se = _curve_fit_se(y[i], s, p0, absolute_sigma=False)
        np.testing.assert_allclose(estimate(res, "torrance-sparrow", i), p, rtol=1e-5, err_msg=f"curve {i}")
        np.testing.assert_allclose(_reported_se(res, i), se, rtol=1e-3, err_msg=f"curve {i}")


def test_good_fit_standard_errors_are_not_shrunk(ts_curves_ts_fit):
    """χ²/dof < 1: the factor is max(1, ·) = 1, the SEs those of ``absolute_sigma=True`` (not
    shrunk by √(χ²/dof)); above 1 (but not POOR_FIT) those of ``absolute_sigma=False``."""
    y, s, _, res = ts_curves_ts_fit
    ratio = res.chi2 / res.dof
    good = np.flatnonzero((ratio < 1.0) & (res.status == FitStatus.OK))[:15]
    above = np.flatnonzero((ratio > 1.05) & (res.status == FitStatus.OK))[:10]
    assert good.size == 15 and above.size == 10
    for idx, absolute in ((good, True), (above, False)):
        for i in idx:
            p0, _ = ts_fit(y[i], s, LIT0, NO_CENSORED)
            p, se = _curve_fit_se(y[i], s, p0, absolute_sigma=absolute)
            np.testing.assert_allclose(_reported_se(res, i), se, rtol=1e-3, err_msg=f"curve {i}")


def test_censored_standard_errors_are_scaled_by_the_misfit():
    """The same rule for the censored fit: GGX curves clipped at 80 % of their peak, fitted with
    the Torrance–Sparrow model. Estimates equal my censored-likelihood optimum (1e-5 relative), SEs
    my Gauss–Newton (Tobit) SEs × max(1, √(χ²/dof)) to 1e-3, POOR_FIT exactly where my χ² of the
    estimate exceeds χ²_0.999(236), and both kinds occur (the clipped top hides part of the misfit)."""
    rng = np.random.default_rng(33)
    n, s = 20, 0.003
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.08, 0.3, n), rng.uniform(1.4, 1.8, n)])
    clean = np.array([curve("ggx", t) for t in truth])
    y, sat = noisy(clean, s, rng, clip=0.8 * clean.max(axis=1))
    res = dichroma.fit(y, LIGHT, saturated=sat, noise_sd=s, normal_tilt=0.0, method="censored")
    dof = LIT0.sum() - 3
    poor = np.zeros(n, bool)
    for i in range(n):
        censored = sat[i] & LIT0
        p, mu_of = ts_fit(y[i], s, LIT0, censored)
        chi2 = chi2_of(mu_of(p), y[i], s, LIT0, censored)
        se = np.sqrt(np.diag(np.linalg.inv(information(mu_of, p, y[i], s, LIT0, censored))))
        se = se * max(1.0, np.sqrt(chi2 / dof))
        np.testing.assert_allclose(estimate(res, "torrance-sparrow", i), p, rtol=1e-5, err_msg=f"curve {i}")
        np.testing.assert_allclose(_reported_se(res, i), se, rtol=1e-3, err_msg=f"curve {i}")
        poor[i] = chi2_of(curve("torrance-sparrow", estimate(res, "torrance-sparrow", i)), y[i], s, LIT0, censored) > (
            stats.chi2.ppf(POOR_LEVEL, dof)
        )
    np.testing.assert_array_equal(res.status == FitStatus.POOR_FIT, poor)
    assert 3 <= poor.sum() <= n - 3, poor.sum()


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
def test_no_poor_fit_without_a_given_noise(ggx_curves_ts_fit, method):
    """SPEC §11: POOR_FIT needs ``noise_sd`` known. The same misfitting curves with the noise unknown
    (a censored fit measures it from the residuals, so its χ² is its dof by construction) get none."""
    y, _, _ = ggx_curves_ts_fit
    res = dichroma.fit(y, LIGHT, normal_tilt=0.0, method=method)
    assert not np.any(res.status == FitStatus.POOR_FIT)


# ------------------------------------------------------------------ 4. the tilt as a parameter


def _free_tilt_fit(model, y, s, use, censored, p0):
    """My fit with τ free (SPEC §1 geometry at the current τ); bounds as SPEC §11 (Rd ≥ 0, Rs ≥ 0,
    σ > 0) and |τ| < 80°. Started from the truth: the test is about the optimum, not the search."""
    lower = {"torrance-sparrow": [0.0, 0.0, 0.05, -80.0], "lambert": [0.0, -80.0]}[model]
    upper = {"torrance-sparrow": [np.inf, np.inf, 90.0, 80.0], "lambert": [np.inf, 80.0]}[model]
    p, mu_of = lsq(model, y, s, use, censored, p0, lower, upper, free_tilt=True)
    return p, mu_of


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
@pytest.mark.parametrize("tau", [-15.0, 0.0, 10.0])
def test_free_tilt_is_the_optimum_with_tau_free(method, tau):
    """``normal_tilt=None``: τ is a free parameter of the full-curve fit (SPEC §11). The whole
    estimate (Rd, Rs, σ, τ) equals my least-squares / censored-likelihood optimum with τ free:
    1e-4 relative on Rd, Rs, σ and 1e-4° on τ (≈ 0.01 SE). Observed agreement ~1e-9, except at
    τ = −15° where the sample at θL = 75° sits on |θi| = 90° at the truth: the objective has a
    kink there and the two solvers stop ~2e-5° apart (dichroma's χ² the lower, by 1e-8 relative).
    ``*_sd`` equal the SEs from my Gauss–Newton information times max(1, √(χ²/dof)) to 2 %
    (observed: 1e-9; the margin covers the reading of dof, below).

    Which samples a free-tilt fit uses: here the model is 0 where a sample is unlit at the current
    τ and every sample is fitted. SPEC §1 excludes unlit samples from every fit, but with τ free
    which ones are unlit depends on τ, and dropping them at the current τ would make χ²(τ) jump by
    y²/s² whenever a sample crosses |θi| = 90°. dichroma reads it the same way; its chi2 and dof
    are checked as the objective at the estimate and 241 − 4 (so a free τ fitted near 0 has one
    dof more than τ = 0 given, 239 − 3: an open point of the SPEC; this assertion follows
    dichroma's reading and changes if the SPEC settles it otherwise).
    """
    rng = np.random.default_rng(int(40 + tau) + (100 if method == "censored" else 0))
    n, s = 6, 0.01
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.5, 1.5, n), rng.uniform(5.0, 12.0, n)])
    clean = np.array([curve("torrance-sparrow", t, tau) for t in truth])
    y, sat = noisy(clean, s, rng, clip=0.8 * clean.max(axis=1) if method == "censored" else None)
    res = dichroma.fit(y, LIGHT, saturated=sat, noise_sd=s, method=method)
    for i in range(n):
        use = np.ones(J, bool)
        censored = sat[i] if method == "censored" else NO_CENSORED
        p, mu_of = _free_tilt_fit("torrance-sparrow", y[i], s, use, censored, np.r_[truth[i], tau])
        cov = np.linalg.inv(information(mu_of, p, y[i], s, use, censored))
        chi2 = chi2_of(mu_of(p), y[i], s, use, censored)
        se = np.sqrt(np.diag(cov)) * max(1.0, np.sqrt(chi2 / (J - 4)))
        got = estimate(res, "torrance-sparrow", i)
        assert res.status[i] == FitStatus.OK
        np.testing.assert_allclose(got, p[:3], rtol=1e-4, err_msg=f"curve {i}")
        assert abs(res.normal_tilt[i] - p[3]) < 1e-4
        got_se = [res.diffuse_reflectance_sd[i], res.specular_reflectance_sd[i], res.roughness_sd[i]]
        np.testing.assert_allclose(np.r_[got_se, res.normal_tilt_sd[i]], se, rtol=0.02, err_msg=f"curve {i}")
        np.testing.assert_allclose(res.chi2[i], chi2, rtol=1e-7)
        assert res.dof[i] == J - 4
        # recovered: within 4 SE of the truth (each of 36 estimates; P(|z| > 4) = 6e-5)
        assert abs(res.normal_tilt[i] - tau) < 4 * se[3]


def test_lambertian_tilt_from_the_cosine():
    """No lobe, ``model="lambert"``, τ = 12°: τ is fixed by where the cosine peaks and by its
    cut-off at θi = ±90°. dichroma's (Rd, τ) equal my 2-parameter fit (1e-6 relative on Rd,
    1e-4 SE on τ), τ_sd my Jacobian SE to 2 %, and τ lies within 4 SE of 12°."""
    rng = np.random.default_rng(44)
    n, s, tau = 12, 0.01, 12.0
    rd = rng.uniform(0.2, 0.6, n)
    y, _ = noisy(np.array([curve("lambert", [r], tau) for r in rd]), s, rng)
    res = dichroma.fit(y, LIGHT, noise_sd=s, method="nonlinear", model="lambert")
    assert np.all(res.model == MODEL_CODES["lambert"])
    use = np.ones(J, bool)
    for i in range(n):
        p, mu_of = _free_tilt_fit("lambert", y[i], s, use, NO_CENSORED, [rd[i], tau])
        chi2 = chi2_of(mu_of(p), y[i], s, use, NO_CENSORED)
        se = np.sqrt(np.diag(np.linalg.inv(information(mu_of, p, y[i], s, use, NO_CENSORED))))
        se = se * max(1.0, np.sqrt(chi2 / (J - 2)))
        np.testing.assert_allclose(res.diffuse_reflectance[i], p[0], rtol=1e-6)
        assert abs(res.normal_tilt[i] - p[1]) < 1e-4 * se[1]
        np.testing.assert_allclose(res.normal_tilt_sd[i], se[1], rtol=0.02)
        assert abs(res.normal_tilt[i] - tau) < 4 * se[1]


# ------------------------------------------------------------------ 5. the GGX model


def test_ggx_fit_recovers_width_index_and_albedo():
    """GGX curves (a 0.05–0.3, n 1.4–1.8, Rd 0.2–0.6) with noise 0.005, ``model="ggx"``, τ = 0 given.
    (Rd, a, n) equal my least-squares fit of the SPEC §11 formula in calibrated units to 1e-4
    relative (both stop within ~1e-8 of the minimum), the SEs my Gauss–Newton SEs (× max(1,
    √(χ²/dof))) to 2 %, and the truth lies within 4 SE (30 curves × 3 estimates; P(|z| > 4) = 6e-5)."""
    rng = np.random.default_rng(55)
    n, s = 30, 0.005
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.05, 0.3, n), rng.uniform(1.4, 1.8, n)])
    y, _ = noisy(np.array([curve("ggx", t) for t in truth]), s, rng)
    res = dichroma.fit(y, LIGHT, noise_sd=s, normal_tilt=0.0, method="nonlinear", model="ggx")
    assert np.all(res.model == MODEL_CODES["ggx"])
    for i in range(n):
        p, mu_of = lsq("ggx", y[i], s, LIT0, NO_CENSORED, truth[i], [0.0, 1e-3, 1.001], [np.inf, 1.5, 5.0])
        chi2 = chi2_of(mu_of(p), y[i], s, LIT0, NO_CENSORED)
        se = np.sqrt(np.diag(np.linalg.inv(information(mu_of, p, y[i], s, LIT0, NO_CENSORED))))
        se = se * max(1.0, np.sqrt(chi2 / (LIT0.sum() - 3)))
        got = estimate(res, "ggx", i)
        assert res.status[i] == FitStatus.OK, (i, res.status[i])
        np.testing.assert_allclose(got, p, rtol=1e-4, err_msg=f"curve {i}")
        got_se = [res.diffuse_reflectance_sd[i], np.radians(res.roughness_sd[i]), res.refractive_index_sd[i]]
        np.testing.assert_allclose(got_se, se, rtol=0.02, err_msg=f"curve {i}")
        assert np.all(np.abs(got - truth[i]) < 4 * se), (i, got, truth[i], se)
        # specular_reflectance reports F(n, 0°) = ((n − 1)/(n + 1))² (SPEC §2 check)
        np.testing.assert_allclose(res.specular_reflectance[i], ((got[2] - 1) / (got[2] + 1)) ** 2, rtol=1e-12)


# ------------------------------------------------------------------ 6. model="auto" by BIC


@pytest.fixture(scope="module")
def auto_sets():
    """Three sets of 40 curves with known noise: Lambertian, GGX with a strong lobe, Torrance–Sparrow."""
    rng = np.random.default_rng(66)
    n = 40
    rd = rng.uniform(0.2, 0.6, n)
    sets = {
        "lambert": np.array([curve("lambert", [r]) for r in rd]),
        "ggx": np.array(
            [curve("ggx", (r, rng.uniform(0.05, 0.15), rng.uniform(1.4, 1.8))) for r in rd]
        ),  # peaks F0/(4a²) ≈ 0.4–4, 100–1000 × the noise
        "torrance-sparrow": np.array(
            [curve("torrance-sparrow", (r, rng.uniform(0.5, 1.5), rng.uniform(4.0, 12.0))) for r in rd]
        ),
    }
    s = 0.005
    out = {}
    for name, clean in sets.items():
        y, _ = noisy(clean, s, rng)
        fit = lambda model, y=y: dichroma.fit(y, LIGHT, noise_sd=s, normal_tilt=0.0, method="nonlinear", model=model)
        out[name] = (y, s, fit("auto"), {m: fit(m) for m in K})
    return out


def _my_bic(y, s, fits):
    """BIC = χ² + k ln N_used (SPEC §11) of each model's own fit, χ² computed here from its
    parameters over the 239 lit samples; a model whose fit wrote no lobe (NaN) is not a candidate
    (its lobe vanished: its BIC is at least Lambert's plus 2 ln N)."""
    bic = np.full((len(K), len(y)), np.inf)
    for k, model in enumerate(K):
        for i in range(len(y)):
            p = estimate(fits[model], model, i)
            if np.isfinite(p).all():
                bic[k, i] = chi2_of(curve(model, p), y[i], s, LIT0, NO_CENSORED) + K[model] * np.log(LIT0.sum())
    return bic


@pytest.mark.parametrize(
    "drawn, allowed, share",
    [
        ("lambert", ["lambert"], 0.9),
        ("ggx", ["ggx"], 0.8),
        ("torrance-sparrow", ["torrance-sparrow", "microfacet"], 1.0),
    ],
)
def test_auto_chooses_the_model_of_least_bic(auto_sets, drawn, allowed, share):
    """``model="auto"`` keeps, per curve, the model of least BIC. Lambertian curves: a spurious lobe
    must lower χ² by 2 ln 239 ≈ 11 to win, rare (share ≥ 90 %). GGX with a strong lobe: its tails
    are far from a Gaussian's (≥ 80 %). Torrance–Sparrow: the Gaussian lobe, or Beckmann, close to it
    for narrow lobes (all). The choice is my argmin of BIC wherever the two least BICs differ by more
    than 1e-6 relative, and the reported estimates are those of the chosen model's own fit."""
    y, s, auto, fits = auto_sets[drawn]
    names = list(K)
    bic = _my_bic(y, s, fits)
    codes = np.array([MODEL_CODES[m] for m in names])
    mine = codes[np.argmin(bic, axis=0)]
    ordered = np.sort(bic, axis=0)
    clear = (ordered[1] - ordered[0]) > 1e-6 * np.abs(ordered[0])
    assert clear.mean() > 0.9
    np.testing.assert_array_equal(auto.model[clear], mine[clear])
    chosen = np.isin(auto.model, [MODEL_CODES[m] for m in allowed])
    assert chosen.mean() >= share, (chosen.mean(), np.bincount(auto.model, minlength=4))
    for i in range(len(y)):
        model = names[list(codes).index(auto.model[i])]
        np.testing.assert_allclose(estimate(auto, model, i), estimate(fits[model], model, i), rtol=1e-12)
        assert auto.status[i] == fits[model].status[i]


# ------------------------------------------------------------------ 7. coverage of the intervals


def test_censored_intervals_cover_at_their_level():
    """95 % intervals (estimate ± 1.96 SE) of Rd, Rs, σ from the censored fit of 400 Torrance–Sparrow
    curves with known noise 0.01, each clipped (after the noise, flagged) at 80 % of its clean peak.
    Binomial SD of a 95 % coverage over 400 curves: 1.1 %; the band 90–98 % is −4.6 … +2.8 SD."""
    rng = np.random.default_rng(77)
    n, s = 400, 0.01
    truth = np.column_stack([rng.uniform(0.2, 0.6, n), rng.uniform(0.5, 1.5, n), rng.uniform(5.0, 12.0, n)])
    clean = np.array([curve("torrance-sparrow", t) for t in truth])
    y, sat = noisy(clean, s, rng, clip=0.8 * clean.max(axis=1))
    assert sat.sum(axis=1).min() >= 3
    res = dichroma.fit(y, LIGHT, saturated=sat, noise_sd=s, normal_tilt=0.0, method="censored")
    est = np.column_stack([res.diffuse_reflectance, res.specular_reflectance, res.roughness])
    se = np.column_stack([res.diffuse_reflectance_sd, res.specular_reflectance_sd, res.roughness_sd])
    assert np.isfinite(est).all() and np.isfinite(se).all()
    # chi2 is the censored objective at the estimate (SPEC §11), dof = 239 lit samples − 3
    censored = sat & LIT0
    mine = [chi2_of(curve("torrance-sparrow", est[i]), y[i], s, LIT0, censored[i]) for i in range(n)]
    np.testing.assert_allclose(res.chi2, mine, rtol=1e-9)
    np.testing.assert_array_equal(res.dof, LIT0.sum() - 3)
    coverage = (np.abs(est - truth) <= 1.96 * se).mean(axis=0)
    assert np.all((coverage >= 0.90) & (coverage <= 0.98)), coverage
