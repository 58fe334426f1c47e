"""The compiled fitting engine (dichroma.kernels.lm, .profile) against the NumPy reference
(dichroma.fitting.optimize, .profile): the same estimates, standard errors, intervals and
statuses for every model, band count and tilt, with censored samples, Rd held at 0 and
parameters on their box."""

from __future__ import annotations

import numpy as np
import pytest

import dichroma
from dichroma import config
from dichroma.kernels.lm import POLISH_DONE
from dichroma.models.reflection import MODEL_CODES
from dichroma.status import FitStatus
from dichroma.synthetic import measurements as synth

INC = synth.DISSERTATION_INCIDENCE
#: The standard errors of the two engines: the polish's last step (below ``POLISH_DONE``
#: relative) is taken unevaluated, so the engine's come from the blocks of the point before it
#: and the reference's from the point after it (6e-11 apart, measured).
SE_RTOL = 20 * POLISH_DONE
FIELDS = (
    "diffuse_reflectance",
    "specular_reflectance",
    "specular_reflectance_band",
    "roughness",
    "refractive_index",
    "normal_tilt",
    "diffuse_reflectance_sd",
    "specular_reflectance_sd",
    "roughness_sd",
    "normal_tilt_sd",
    "specular_reflectance_interval",
    "refractive_index_interval",
    "rmse",
    "chi2",
)


def _both(values, saturated, **kwargs):
    results = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            results[kernels] = dichroma.fit(values, INC, saturated=saturated, **kwargs)
    return results["numpy"], results["compiled"]


def _agree(ref, got, rtol, rtol_on_bound=None):
    """The same statuses and models, and every field within ``rtol``; at the points that ended
    on a bound within ``rtol_on_bound`` where given: there the box cuts every step, the gain
    ratio raises λ until the steps are below the stopping rule's size, and where that
    happens, short of the minimum in the other parameters (by a few 1e-4 standard errors),
    moves with a numerical derivative in the reference. Standard errors within :data:`SE_RTOL`
    at least."""
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.model, ref.model)
    loose = ref.status == FitStatus.AT_BOUND if rtol_on_bound else np.zeros(ref.status.shape, bool)
    for name in FIELDS:
        a, b = getattr(got, name), getattr(ref, name)
        tight = max(rtol, SE_RTOL) if name.endswith("_sd") else rtol
        np.testing.assert_allclose(a[~loose], b[~loose], rtol=tight, atol=1e-12, err_msg=name)
        np.testing.assert_allclose(a[loose], b[loose], rtol=rtol_on_bound or rtol, atol=1e-12, err_msg=name)


def _lobe_curves(n, bands=None, tilt=0.0, saturation=0.3, diffuse=True, seed=8, noise=7.36):
    rd = 100.0 if diffuse else 0.0
    if bands:
        rd = np.linspace(50.0, 150.0, bands) if diffuse else np.zeros(bands)
    size = (n, bands) if bands else (n,)
    return synth.curves(
        INC,
        rd=rd,
        rs=155.0,
        sigma=10.0,
        normal_tilt=tilt,
        size=size,
        noise=noise,
        noise_model="gaussian",
        saturation=saturation,
        seed=seed,
    )


def _microfacet_curves(n, bands=None, tilt=0.0, seed=1):
    """Curves of the Beckmann model, 2 % noise of the peak, clipped at half of it."""
    rd = 0.5 + 0.2 * np.linspace(0.0, 1.0, bands) if bands else 0.6
    clean = synth.curves(INC, rd=rd, rs=1.0, sigma=7.0, n=1.6, normal_tilt=tilt, model="microfacet").clean
    sd = 0.02 * clean.max(axis=-1)
    noisy = clean + np.random.default_rng(seed).normal(size=(n,) + clean.shape) * np.asarray(sd)[..., None]
    ceiling = 0.5 * clean.max(axis=-1, keepdims=True)
    return np.minimum(noisy, ceiling), noisy >= ceiling, np.broadcast_to(sd, noisy.shape[:-1])


@pytest.mark.parametrize(
    "kwargs, curves, rtol",
    [
        (dict(method="censored"), dict(n=300), 5e-11),
        (dict(method="nonlinear"), dict(n=300), 5e-11),
        # the tilt a free parameter: the reference differentiates the lobe in τ numerically
        (dict(method="censored", normal_tilt=None), dict(n=200, tilt=3.0), 1e-8),
        (dict(method="censored", fresnel=1.5), dict(n=100), 5e-11),
        # a long ridge of the likelihood at 90 % saturation, no diffuse term
        (dict(method="censored", diffuse=False), dict(n=200, saturation=0.9, diffuse=False), 1e-7),
        (dict(method="censored", joint=True), dict(n=80, bands=6), 5e-11),
        (dict(method="censored", joint=True, normal_tilt=None, fresnel=1.5), dict(n=40, bands=4, tilt=2.0), 1e-8),
        (dict(method="censored", joint=True, model="coloured"), dict(n=80, bands=6), 5e-11),
        (dict(method="censored", model="lambert"), dict(n=100), 5e-11),
    ],
)
def test_lobe_fits_match_reference(kwargs, curves, rtol):
    kwargs = dict(kwargs)
    tilt = curves.get("tilt", 0.0)
    kwargs["normal_tilt"] = kwargs.get("normal_tilt", tilt)
    c = _lobe_curves(**curves)
    ref, got = _both(c.reflection, c.saturated, noise_sd=7.36, **kwargs)
    _agree(ref, got, rtol)


def test_clipped_samples_far_above_their_ceiling_change_nothing():
    """The compiled fits leave out clipped samples whose model lies ``NEGLIGIBLE_Z`` noise SDs
    or more above the ceiling (their terms are below the sums' rounding); the reference sums
    every one. On highlights clipped tens of SDs above the ceiling (noise 0.5, as in real
    scans) the two agree as closely as on any other curves."""
    from dichroma.kernels.nll import NEGLIGIBLE_Z

    c = _lobe_curves(200, noise=0.5)
    ceiling = np.nanmin(np.where(c.saturated, c.reflection, np.nan))
    far = c.saturated & (c.clean >= ceiling + NEGLIGIBLE_Z * 0.5)
    assert far.sum() > 0.5 * c.saturated.sum()  # most clipped samples are far above the ceiling
    # τ given: with a free one the reference differentiates the lobe in τ numerically, and the
    # two differ by up to 3e-8 (Rs) and 1e-8° (τ) whether or not the far samples are summed
    ref, got = _both(c.reflection, c.saturated, noise_sd=0.5, method="censored", normal_tilt=0.0)
    _agree(ref, got, 5e-11)


@pytest.mark.parametrize(
    "model, bands, free_tilt",
    [("microfacet", None, False), ("ggx", None, False), ("microfacet", None, True), ("microfacet", 6, False)],
)
def test_microfacet_fits_match_reference(model, bands, free_tilt):
    """The reference differentiates the microfacet lobes numerically; the engine analytically."""
    values, saturated, sd = _microfacet_curves(40 if free_tilt else 100, bands, tilt=2.0 if free_tilt else 0.0)
    ref, got = _both(
        values,
        saturated,
        noise_sd=sd,
        normal_tilt=None if free_tilt else 0.0,
        method="censored",
        model=model,
        joint=bool(bands),
    )
    # GGX on these Beckmann curves puts most fits' n on its ceiling (AT_BOUND). Elsewhere the two
    # stop where the fall a step promises is below the cost's rounding, which the reference's
    # numerical gradient puts off by its error: up to 7e-8 in Rs
    _agree(ref, got, 1e-7, rtol_on_bound=1e-6 if model == "ggx" else None)
    assert (ref.status != FitStatus.AT_BOUND).sum() >= 10  # the tight comparison is not empty
    assert (ref.model == MODEL_CODES[model]).all()


def test_profile_intervals_and_held_rd_match_reference():
    """Intervals profiled for clipped curves, and curves whose Rd ends held at 0."""
    c = _lobe_curves(200, saturation=0.5)
    values = c.reflection.copy()
    values[:50] -= 105.0 * np.cos(np.radians(INC))  # a negative diffuse level: Rd held at 0
    ref, got = _both(values, c.saturated, noise_sd=7.36, normal_tilt=0.0, method="censored")
    _agree(ref, got, 1e-7)  # a misfit held at a bound: a flatter minimum
    assert np.isfinite(ref.specular_reflectance_interval).all(axis=1).sum() > 100
    assert (ref.diffuse_reflectance[:50] == 0).sum() > 10
    assert (ref.status[:50] == FitStatus.AT_BOUND).any()


def test_two_lobe_and_auto_match_reference():
    """Two lobes on curves that have them, and the per-point choice of model="auto"."""
    broad = synth.curves(INC, rd=60.0, rs=40.0, sigma=30.0, size=(60,), noise=2.0, noise_model="gaussian", seed=3)
    narrow = synth.curves(INC, rd=0.0, rs=200.0, sigma=5.0, size=(60,), noise=2.0, noise_model="gaussian", seed=4)
    values = broad.reflection + narrow.reflection
    # the broad lobe trades off against the diffuse term: a flat minimum, agreement to 1e-6
    ref, got = _both(values, None, noise_sd=2.0, normal_tilt=0.0, method="censored", model="two-lobe")
    _agree(ref, got, 1e-6)
    ref, got = _both(values[:30], None, noise_sd=2.0, normal_tilt=0.0, method="censored", model="auto")
    _agree(ref, got, 1e-6)


def test_a_band_without_used_samples_contributes_nothing():
    """A band whose ``use`` is all False (a joint fit's band with no usable sample) adds
    nothing to the normal equations: the Schur step divides by none of it, the other bands
    and the lobe come out as without that band, its Rd stays at its start with no variance."""
    from dichroma.fitting.families import ENGINE_KIND
    from dichroma.kernels import lm

    c = _lobe_curves(3, bands=3)
    values = np.ascontiguousarray(c.reflection.reshape(-1, 3, INC.size), dtype=float)
    use = ~c.saturated.reshape(values.shape)
    use[:, 1] = False

    def solve(keep):
        n = values.shape[0]
        theta0 = np.tile([np.log(120.0), np.log(8.0)], (n, 1))
        lower, upper = np.tile([np.log(1e-3), np.log(0.5)], (n, 1)), np.tile([np.log(1e4), np.log(60.0)], (n, 1))
        return lm.solve_points(
            ENGINE_KIND["torrance-sparrow"], False, INC, np.zeros(n), np.zeros((n, 0)),
            np.ascontiguousarray(values[:, keep]), np.ascontiguousarray(use[:, keep]),
            np.zeros(values[:, keep].shape, bool), np.ones((n, len(keep))), True, np.full((n, len(keep)), 80.0),
            theta0, lower, upper, np.zeros((0, n, 2)), 100, 1e-10, 1e-15,
        )  # fmt: skip

    linear, theta, cost, _, converged, var_lin, cov, _ = solve([0, 1, 2])
    linear2, theta2, cost2, _, _, var_lin2, cov2, _ = solve([0, 2])
    assert converged.all() and np.isfinite(cov).all() and np.isnan(var_lin[:, 1]).all()
    np.testing.assert_array_equal(linear[:, 1], 80.0)
    np.testing.assert_allclose(theta, theta2, rtol=1e-12)
    np.testing.assert_allclose(linear[:, [0, 2]], linear2, rtol=1e-12)
    np.testing.assert_allclose(cost, cost2, rtol=1e-12)
    np.testing.assert_allclose(var_lin[:, [0, 2]], var_lin2, rtol=1e-9)
    np.testing.assert_allclose(cov, cov2, rtol=1e-9)


@pytest.mark.parametrize("bands, diffuse", [(1, True), (5, True), (5, False)])
def test_grid_start_compiled_matches_numpy(bands, diffuse):
    """The closed-form σ-grid start (``fitting.starts.better_start``) picks the same start in its
    compiled kernel as in NumPy, for one band and for joint points of several bands, on points
    of two tilts whose li2007 start is sometimes far off (a broad lobe, half the points)."""
    from dichroma.fitting.families import lobe_at
    from dichroma.fitting.starts import better_start
    from dichroma.models.geometry import incidence_angle, is_lit, lit_cosines

    n = 60
    rng = np.random.default_rng(11)
    tilt = np.where(np.arange(n) % 2 == 0, 0.0, 4.0)
    sigma = np.where(np.arange(n) < n // 2, 6.0, 28.0)
    rd = rng.uniform(50.0, 150.0, (n, bands)) if diffuse else np.zeros((n, bands))
    rs = rng.uniform(40.0, 300.0, n)
    c = synth.curves(
        INC,
        rd=rd,
        rs=np.repeat(rs[:, None], bands, axis=1),
        sigma=np.repeat(sigma[:, None], bands, axis=1),
        normal_tilt=np.repeat(tilt[:, None], bands, axis=1),
        noise=5.0,
        noise_model="gaussian",
        saturation=0.3,
        seed=12,
    )
    t = tilt[:, None, None]
    use = is_lit(incidence_angle(INC, t)) & np.ones(c.reflection.shape, bool)
    values = np.where(use, c.reflection, 0.0)
    basis = lit_cosines(INC, tilt) if diffuse else None
    lobe = lobe_at("torrance-sparrow", INC, t, slice(None), None, bands)
    # the truth as the start of every third point, else a start far off (a weak narrow lobe)
    good = np.arange(n) % 3 == 0
    rd0 = np.where(good[:, None], rd, 0.7 * rd) if diffuse else np.zeros((n, 0))
    theta0 = np.column_stack([np.log(np.where(good, rs, 0.2 * rs)), np.log(np.where(good, sigma, 2.0))])
    scale = np.abs(values).max(axis=(1, 2))
    args = (values, use & ~c.saturated, use & c.saturated, np.full((n, bands), 1 / 25.0), basis, lobe, tilt)
    answers = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            answers[kernels] = better_start(*args, rd0, theta0, scale)
    (rd_ref, theta_ref), (rd_got, theta_got) = answers["numpy"], answers["compiled"]
    switched = ~np.isclose(theta_ref[:, 1], theta0[:, 1])
    assert 0 < switched.sum() < n  # the grid wins on some points, not all: both branches are compared
    # the same choice; the sums in another order (BLAS products against the samples in turn)
    np.testing.assert_allclose(theta_got, theta_ref, rtol=0, atol=1e-10)  # log Rs, log σ
    np.testing.assert_allclose(rd_got, rd_ref, rtol=1e-10, atol=1e-9)


def test_damping_follows_the_gain_ratio():
    """Nielsen's update, by hand: ρ = 1 → λ/3, ρ = ½ → λ, ρ = ¼ → 1.125 λ, ρ = 0 → 2λ, ρ > 1 as
    ρ = 1; a failed step multiplies λ by its factor, which doubles; no predicted fall → λ/3."""
    from dichroma.fitting.optimize import damping_after

    better = np.array([True, True, True, True, True, False, True])
    actual = np.array([1.0, 0.5, 0.25, 0.0, 2.0, -1.0, 1.0])
    predicted = np.array([1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.0])
    lam, grow = damping_after(np.full(7, 1.0), np.array([2.0] * 5 + [8.0, 2.0]), better, actual, predicted)
    np.testing.assert_allclose(lam, [1 / 3, 1.0, 1.125, 2.0, 1 / 3, 8.0, 1 / 3], rtol=1e-15)
    np.testing.assert_array_equal(grow, [2.0] * 5 + [16.0, 2.0])


def test_predicted_decrease_is_the_quadratic_model():
    """−gᵀh − ½hᵀHh of the block matrix, against the dense product, in both engines; the
    compiled one leaves out a held parameter (its blocks may be infinite there)."""
    from dichroma.fitting.optimize import predicted_decrease
    from dichroma.kernels.normal import predicted_decrease as compiled

    rng = np.random.default_rng(4)
    n, bands, p = 5, 4, 3
    jac = rng.normal(size=(n, 40, bands + p))
    hess = np.einsum("nji,njk->nik", jac, jac)
    g = rng.normal(size=(n, bands + p))
    h = rng.normal(size=(n, bands + p))
    d = np.einsum("nbb->nb", hess[:, :bands, :bands])
    hess[:, :bands, :bands] = d[:, :, None] * np.eye(bands)  # D is diagonal in the solver's blocks
    c, a = hess[:, :bands, bands:], hess[:, bands:, bands:]
    dense = -np.einsum("ni,ni->n", g, h) - 0.5 * np.einsum("ni,nij,nj->n", h, hess, h)
    got = predicted_decrease(g[:, :bands], g[:, bands:], d, c, a, h[:, :bands], h[:, bands:])
    np.testing.assert_allclose(got, dense, rtol=1e-12)
    for k in range(n):
        eq = (g[k, :bands], g[k, bands:], d[k], c[k], a[k], np.full(1, np.nan))
        assert compiled(eq, h[k, :bands], h[k, bands:], -1) == pytest.approx(dense[k], rel=1e-12)
        # held parameter 1: no step in it, infinite blocks there, the rest as the reduced model
        keep = [0, 2]
        c_inf, a_inf, g_inf = c[k].copy(), a[k].copy(), g[k, bands:].copy()
        c_inf[:, 1], a_inf[1, :], a_inf[:, 1], g_inf[1] = np.inf, np.inf, np.inf, np.inf
        h_held = h[k, bands:].copy()
        h_held[1] = 0.0
        reduced = predicted_decrease(
            g[k : k + 1, :bands],
            g[k : k + 1, bands:][:, keep],
            d[k : k + 1],
            c[k : k + 1][:, :, keep],
            a[k : k + 1][:, keep][:, :, keep],
            h[k : k + 1, :bands],
            h[k : k + 1, bands:][:, keep],
        )[0]
        held_eq = (g[k, :bands], g_inf, d[k], c_inf, a_inf, np.full(1, np.nan))
        assert compiled(held_eq, h[k, :bands], h_held, 1) == pytest.approx(reduced, rel=1e-12)


@pytest.mark.parametrize("censor", [True, False])
@pytest.mark.parametrize("per_band_lit", [True, False])
def test_fit_samples_compiled_matches_numpy(censor, per_band_lit):
    """The samples a fit reads (``fitting.samples.fit_samples``): the compiled pass gives the
    NumPy masks, values, scales and counts exactly, with NaN values, saturated samples, unlit
    ones and a point with no used sample."""
    from dichroma.fitting.samples import fit_samples

    rng = np.random.default_rng(5)
    values = rng.uniform(-1.0, 200.0, (7, 3, 41))
    values[rng.random(values.shape) < 0.05] = np.nan
    values[2] = np.nan  # nothing finite
    saturated = rng.random(values.shape) < 0.3
    lit = rng.random((7, 3 if per_band_lit else 1, 41)) < 0.8
    answers = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            answers[kernels] = fit_samples(values, saturated, lit, censor)
    ref, got = answers["numpy"], answers["compiled"]
    for name, a, b in zip(ref._fields, ref, got, strict=True):
        np.testing.assert_array_equal(a, b, err_msg=name)
    # by hand, one sample each way
    assert ref.scale[2] == 1.0 and not ref.finite[2] and ref.band_use[2].sum() == 0
    assert np.array_equal(ref.use, lit & np.isfinite(values) & (censor | ~saturated))
    assert np.array_equal(ref.censored, ref.use & saturated & censor)


@pytest.mark.parametrize("kind", ["torrance-sparrow", "ggx"])
@pytest.mark.parametrize("tau", [-63.7, -10.0, 0.0, 0.37, 22.5, 79.0])
def test_geometry_rows_match_direct_trigonometry(kind, tau):
    """``kernels.lobes.set_geometry`` forms the angles at a tilt from the light's own sines and
    cosines (angle-difference identities): every row and factor agrees with NumPy's trigonometry
    of the angles themselves (SPEC §1: θi = θL − τ, α = θL/2 − τ, θr = −τ), lit where |θi| < 90°."""
    from dichroma.fitting.families import ENGINE_KIND
    from dichroma.kernels import lobes
    from dichroma.models.reflection import fresnel_cos

    inc = np.linspace(-90.0, 90.0, 241)
    known_n = np.array([1.33, 1.7]) if kind == "torrance-sparrow" else np.zeros(0)
    geo = np.zeros((lobes.GEOMETRY_ROWS, inc.size))
    lobes.light_angles(inc, geo)
    fac = np.zeros((2, max(known_n.size, 1), inc.size))
    lobes.set_geometry(ENGINE_KIND[kind], inc, tau, known_n, geo, fac)
    rad, unit = np.pi / 180.0, np.pi / 180.0 * lobes.TILT_UNIT
    th_i, alpha, t = np.radians(inc - tau), inc / 2.0 - tau, np.tan(np.radians(tau))
    lit = np.abs(inc - tau) < 90.0
    expected = {
        lobes.C: np.where(lit, np.cos(th_i), 0.0),
        lobes.DC: np.where(lit, np.sin(th_i) * unit, 0.0),
        lobes.A2: alpha**2,
        lobes.DA2: -2.0 * alpha * lobes.TILT_UNIT,
        lobes.TR: np.full(inc.size, abs(t)),
        lobes.DTR: np.full(inc.size, np.sign(t) * (1.0 + t * t) * unit),
    }
    if kind == "ggx":
        ta = np.tan(alpha * rad)
        tan_i = np.where(lit, np.tan(th_i), 0.0)
        expected |= {
            lobes.T2: ta**2,
            lobes.DT2: -2.0 * ta * (1.0 + ta**2) * unit,
            lobes.C4: np.cos(alpha * rad) ** 4,
            lobes.DLC4: 4.0 * ta * unit,
            lobes.TI: np.abs(tan_i),
            lobes.DTI: -np.sign(tan_i) * (1.0 + tan_i**2) * unit,
            lobes.COSD: np.abs(np.cos(inc / 2.0 * rad)),
        }
        factors = [np.where(lit, np.pi / (4.0 * np.cos(tau * rad)), 0.0)]
    else:
        factors = [np.where(lit, fresnel_cos(n, np.abs(np.cos(th_i))) / np.cos(tau * rad), 0.0) for n in known_n]
    for row, value in expected.items():
        np.testing.assert_allclose(geo[row], value, rtol=1e-12, atol=1e-14, err_msg=f"row {row}")
    for k, value in enumerate(factors):
        np.testing.assert_allclose(fac[0, k], value, rtol=1e-12, atol=1e-14, err_msg=f"factor {k}")


@pytest.mark.parametrize("model", ["torrance-sparrow", "microfacet", "ggx"])
@pytest.mark.parametrize("fixed", [False, True])
def test_one_band_blocks_match_the_reference(model, fixed):
    """The cost and normal-equation blocks of a point of one band (``kernels.normal``'s one-pass
    sums, then its censored samples one by one) against the reference's
    (``fitting.optimize``: the model, its Jacobian and ``normal_blocks``), on curves clipped
    at 30 % with some clipped samples near their ceiling, and with Rd held at 0; and the
    curvature Newton's matrix adds (Torrance–Sparrow only: the other lobes leave it NaN)."""
    from numba import njit

    from dichroma.fitting import optimize
    from dichroma.fitting.families import ENGINE_KIND, lobe_at
    from dichroma.kernels import lobes, normal
    from dichroma.models.geometry import lit_cosines

    @njit
    def engine(kind, incidence, tilt, values, use, censored, inv_s, fixed, linear, theta):
        n, p = theta.shape
        cost, out, newton = np.empty(n), np.empty((n, 3 + 2 * p + p * p)), np.empty((n, p, p))
        ws = normal.workspace(1, p, incidence, 0)
        eq = normal.blocks(1, p)
        known = np.zeros((n, 0))
        for i in range(n):
            lobes.set_geometry_of(kind, incidence, tilt, known, i, -1, ws[0], ws[1])
            pt = (values[i], use[i], censored[i], inv_s[i], known[i])
            normal.index_samples(pt, ws)
            cost[i] = normal.evaluate(kind, False, incidence, tilt[i], pt, fixed, linear[i], theta[i], ws, True, eq)
            g_lin, g, d, c, a, _ = eq
            out[i, 0], out[i, 1], out[i, 2] = g_lin[0], d[0], 0.0  # a column of zeros: the layout's
            out[i, 3 : 3 + p], out[i, 3 + p : 3 + 2 * p] = c[0], g
            out[i, 3 + 2 * p :] = a.ravel()
            for u in range(p):
                for v in range(p):
                    newton[i, u, v] = normal.newton_entry(eq, u, v)
        return cost, out, newton

    n = 40
    rng = np.random.default_rng(11)
    wobble = lambda centre: centre + 0.1 * rng.normal(size=n)  # noqa: E731  parameters near the truth
    if model == "torrance-sparrow":
        c = _lobe_curves(n, tilt=0.0, noise=2.0, seed=3)
        values, saturated, sd, rd = c.reflection, c.saturated, np.full(n, 2.0), 100.0
        theta = np.column_stack([wobble(np.log(155.0)), wobble(np.log(10.0))])
    else:
        values, saturated, sd = _microfacet_curves(n)
        rd = 0.6
        theta = np.column_stack([wobble(np.log(np.radians(7.0))), wobble(np.log(0.6))])
    tilt = np.full(n, 0.0)
    use = np.broadcast_to(np.abs(INC) < 90.0, (n, INC.size))[:, None, :].copy()
    values, censored, sd = values[:, None, :], saturated[:, None, :] & use, sd.reshape(n, 1)
    linear = rd * (1.0 + 0.05 * rng.normal(size=(n, 1)))  # held or not, at the same value
    lobe = lobe_at(model, INC, tilt[:, None, None], slice(None), None, 1)
    held = np.full((n, 1), fixed)
    problem = optimize.Problem(values, use, censored, sd, lit_cosines(INC, tilt), lobe, held if fixed else None)
    rows = slice(None)
    mu, jac = optimize._model(problem, rows, linear, theta, True)
    ref_cost = optimize._cost(problem, rows, mu)
    g_lin, g, d, cc, a = optimize._normal_equations(problem, rows, theta, mu, jac)
    z = (mu - values) / sd[:, :, None]
    assert (censored & (z < 3.0)).any() and (censored & (z > 8.5)).any()  # clipped samples of both kinds
    cost, out, newton = engine(
        ENGINE_KIND[model], INC, tilt, values, use, censored, 1.0 / sd, np.array([fixed]), linear, theta
    )
    p = theta.shape[1]
    np.testing.assert_allclose(cost, ref_cost, rtol=1e-12)
    scale = np.abs(out).max(axis=1, keepdims=True)  # the blocks' entries against the largest of each point
    expected = np.column_stack([g_lin[:, 0], d[:, 0], np.zeros(n), cc[:, 0], g, a.reshape(n, p * p)])
    # the reference differentiates the microfacet lobes by central differences (step 1e-5)
    np.testing.assert_allclose(
        out / scale, expected / scale, rtol=0, atol=1e-12 if model == "torrance-sparrow" else 1e-8
    )
    if fixed:
        assert not out[:, [0, 1, 3, 4]].any()  # a held Rd: no gradient, curvature or coupling
    if model == "torrance-sparrow":  # Σ ℓ' ∂²μ/∂θ∂θ of the reference, from the lobe's second derivatives
        want = optimize.newton_term(problem, np.arange(n), theta, mu)
        size = np.abs(want).max(axis=(1, 2))[:, None, None]
        np.testing.assert_allclose(newton / size, want / size, rtol=0, atol=1e-12)
        assert (np.abs(want[:, 1, 1]) > 1e-3 * size[:, 0, 0]).all()  # the entry the gradient does not give
    else:
        assert np.isnan(newton[:, 1, 1]).all()
