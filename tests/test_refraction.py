"""Refractive index by the grid of SPEC §6."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dichroma import FitStatus, config, fit_specular
from dichroma.kernels.refraction import prefix_sums, profile_ssd_curves
from dichroma.li2007 import refraction
from dichroma.li2007.refraction import INDEX_GRID, direct_ssd, estimate_refractive_index, log_fresnel_table, profile_ssd
from dichroma.li2007.specular import select_lobe
from dichroma.models.curves import line_fit
from dichroma.models.reflection import dichromatic, fresnel
from dichroma.synthetic.measurements import DISSERTATION_INCIDENCE, curves


def test_grid_is_the_dissertations():
    assert INDEX_GRID.size == 701 and INDEX_GRID[0] == 1.3 and INDEX_GRID[-1] == 2.0
    assert np.all(np.isclose(np.diff(INDEX_GRID), 0.001))


@pytest.mark.parametrize("level", np.round(np.arange(0, 0.91, 0.1), 1))
@pytest.mark.parametrize("n_true", [1.5, 1.37, 1.84])
def test_noiseless_recovers_n(incidence, level, n_true):
    es = dichromatic(incidence, 0.0, 255.0 / fresnel(n_true, 0.0), 10.0, n=n_true)
    ceiling = (1 - level) * es.max()
    res = fit_specular(np.minimum(es, ceiling), incidence, saturated=es >= ceiling, fresnel="estimate")
    assert res.refractive_index == n_true
    assert res.specular_reflectance * fresnel(n_true, 0.0) == pytest.approx(255.0, rel=1e-6)
    assert res.roughness == pytest.approx(10.0, rel=1e-6)
    low, high = res.refractive_index_interval
    # the interval assumes log residuals of at least LOG_NOISE_FLOOR (0.1 %): ±0.006 at n = 1.5, ±0.014 at 1.84
    assert low <= n_true <= high and high - low <= 0.03


def exhaustive(samples):
    """The plain grid: one fit per n, smallest SSD (first on ties)."""
    best = []
    for r in range(samples.weight.shape[0]):
        ssd = []
        for n in INDEX_GRID:
            log_f = np.log(fresnel(n, samples.theta_i[min(r, samples.theta_i.shape[0] - 1)]))
            _, _, s, _ = line_fit(
                samples.alpha[min(r, samples.alpha.shape[0] - 1)][None] ** 2,
                (samples.log_value[r] - log_f)[None],
                samples.weight[r][None],
            )
            ssd.append(s[0])
        best.append(INDEX_GRID[int(np.argmin(ssd))])
    return np.array(best)


@settings(max_examples=15, deadline=None)
# noise 0 or a real level: an SD below 1e-30 (hypothesis once drew 2e-107) is refused by design
@given(
    level=st.floats(0, 0.85),
    noise=st.one_of(st.just(0.0), st.floats(1e-4, 0.08)),
    tilt=st.floats(-10, 10),
    seed=st.integers(0, 2**32 - 1),
)
@pytest.mark.slow
def test_fast_search_equals_exhaustive_grid(level, noise, tilt, seed):
    inc = DISSERTATION_INCIDENCE
    c = curves(inc, 0.0, 255.0 / 0.04, 10.0, n=1.5, normal_tilt=tilt, size=3, noise=noise, saturation=level, seed=seed)
    res = fit_specular(c.reflection, inc, saturated=c.saturated, noise_sd=c.noise_sd, fresnel="estimate")
    samples = select_lobe(c.reflection, inc, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=None, floor=0.01)
    ok = res.status == FitStatus.OK
    np.testing.assert_array_equal(res.refractive_index[ok], exhaustive(samples)[ok])


def test_closed_form_profile_equals_direct_fits(incidence, rng):
    c = curves(incidence, 0.0, 6000.0, 10.0, n=1.5, size=5, noise=0.05, seed=rng)
    samples = select_lobe(
        c.reflection, incidence, saturated=None, noise_sd=c.noise_sd, normal_tilt=np.zeros(5), floor=0.01
    )
    table = log_fresnel_table(incidence)
    fast, _ = profile_ssd(samples.log_value, samples.alpha**2, samples.weight, table)
    for g in (0, 200, 700):
        _, _, direct, _ = line_fit(samples.alpha**2, samples.log_value - table[:, g], samples.weight)
        np.testing.assert_allclose(fast[:, g], direct, rtol=1e-9, atol=1e-12)


def test_noise_makes_n_undetermined_and_the_interval_says_so(incidence):
    """SPEC §6: under ±5 % noise n is nearly unidentifiable with Rs free."""
    c = curves(incidence, 0.0, 255.0 / 0.04, 10.0, n=1.5, size=100, noise=0.05, seed=3)
    res = fit_specular(c.reflection, incidence, noise_sd=c.noise_sd, fresnel="estimate")
    low, high = res.refractive_index_interval[:, 0], res.refractive_index_interval[:, 1]
    assert np.mean((low <= 1.3) | (high >= 2.0)) > 0.9  # reaches an end of the grid
    assert np.mean((low <= 1.5) & (1.5 <= high)) > 0.9  # yet still holds the truth
    assert np.mean(np.abs(res.refractive_index - 1.5) > 0.1) > 0.5  # the point estimate is off


def _per_n_loop(samples):
    """The exhaustive grid as a user would write it: one vectorised fit per n, over all curves."""
    best = np.full(samples.weight.shape[0], np.nan)
    best_ssd = np.full(samples.weight.shape[0], np.inf)
    theta = np.broadcast_to(samples.theta_i, samples.weight.shape)
    for n in INDEX_GRID:
        ssd = direct_ssd(samples.log_value, samples.alpha**2, samples.weight, np.log(fresnel(n, theta)))
        better = ssd < best_ssd
        best[better], best_ssd[better] = n, ssd[better]
    return best


@pytest.mark.parametrize("sigma, saturation", [((3, 25), 0.3), ((0.8, 1.2), 0.6)])  # the second: lobes of 4 samples
@pytest.mark.slow
def test_search_equals_the_per_n_loop_on_every_curve(backend, sigma, saturation):
    rng = np.random.default_rng(21)
    inc = np.linspace(-90, 90, 241)
    c = curves(
        inc,
        0.0,
        rng.uniform(2000, 8000, 300),
        rng.uniform(*sigma, 300),
        n=rng.uniform(1.3, 2.0, 300),
        noise=0.03,
        saturation=saturation,
        seed=22,
    )
    tilt = np.where(np.arange(300) % 3 == 0, 4.0, 0.0)  # two groups of geometry
    samples = select_lobe(c.reflection, inc, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=tilt, floor=0.01)
    index, _ = estimate_refractive_index(samples)
    ok = samples.status == FitStatus.OK
    assert ok.sum() > 200
    np.testing.assert_array_equal(index[ok], _per_n_loop(samples)[ok])


def test_compiled_grid_kernels_match_the_numpy_reference(monkeypatch):

    rng = np.random.default_rng(23)
    inc = np.linspace(-90, 90, 241)
    c = curves(
        inc,
        0.0,
        rng.uniform(500, 8000, 400),
        rng.uniform(3, 25, 400),
        n=rng.uniform(1.3, 2.0, 400),
        noise=0.01,
        saturation=0.4,
        seed=24,
    )
    samples = select_lobe(
        c.reflection, inc, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=np.zeros(400), floor=0.01
    )
    table = log_fresnel_table(samples.theta_i[0])
    x = np.broadcast_to(samples.alpha**2, samples.weight.shape)
    ref_ssd, ref_slope = profile_ssd(samples.log_value, x, samples.weight, table)
    prefix = prefix_sums(table, np.ascontiguousarray(x[0]))
    got_ssd, got_slope = profile_ssd_curves(samples.log_value, np.ascontiguousarray(x), samples.weight, table, prefix)
    scale = np.abs(ref_ssd).max(axis=1, keepdims=True)
    np.testing.assert_allclose(got_ssd / scale, ref_ssd / scale, rtol=0, atol=1e-9)
    np.testing.assert_allclose(got_slope, ref_slope, rtol=1e-9, atol=1e-12)
    results = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            results[kernels] = estimate_refractive_index(samples)
    np.testing.assert_array_equal(results["compiled"][0], results["numpy"][0])
    # the intervals' ends are grid values; a boundary decided by rounding may move by one step
    np.testing.assert_allclose(results["compiled"][1], results["numpy"][1], rtol=0, atol=0.0015)


def test_sandwich_sd_is_nan_where_n_is_not_identified(backend):
    """Samples in symmetric pairs about the normal give 1, α² and ∂ log F/∂n only two
    distinct rows: A is singular, and rounding must not turn that into a finite SD."""
    from dichroma.li2007.refraction import _robust_sd

    inc = np.linspace(-90, 90, 241)
    x = np.broadcast_to((inc / 2.0) ** 2, (2, 241)).copy()
    weight = np.zeros((2, 241), bool)
    weight[0, [118, 119, 121, 122]] = True  # symmetric pairs about 0°
    weight[1, 112:126] = True  # 14 samples, not symmetric: identified
    noise = np.random.default_rng(3).normal(0, 0.01, (2, 241))
    y = np.where(weight, np.log(1000 * np.exp(-x / 100.0) * fresnel(1.5, inc)) + noise, 0.0)
    by_index = np.log(fresnel(INDEX_GRID[:, None], inc[None, :]))
    best = np.array([500, 500])
    if backend == "compiled":
        from dichroma.kernels.refraction import robust_sd_curves

        sd = robust_sd_curves(y, x, weight, by_index, best, 0.001, refraction.LOG_NOISE_FLOOR, refraction.SINGULAR)
    else:
        sd = _robust_sd(y, x, weight, by_index, best, 0.001)
    assert np.isnan(sd[0])
    assert np.isfinite(sd[1]) and sd[1] > 0


@pytest.mark.parametrize("sigma", [(3, 25), (0.8, 1.2)])  # the second: lobes of 4 samples, profiles flat to rounding
def test_compiled_direct_refits_are_the_numpy_line_fit_to_the_bit(sigma):
    from dichroma.kernels.refraction import direct_ssd_pairs

    rng = np.random.default_rng(41)
    inc = np.linspace(-90, 90, 241)
    c = curves(
        inc,
        0.0,
        rng.uniform(2000, 8000, 200),
        rng.uniform(*sigma, 200),
        n=rng.uniform(1.3, 2.0, 200),
        noise=0.03,
        saturation=0.4,
        seed=42,
    )
    samples = select_lobe(
        c.reflection, inc, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=np.zeros(200), floor=0.01
    )
    x = np.ascontiguousarray(np.broadcast_to(samples.alpha**2, samples.weight.shape))
    log_f = np.log(fresnel(INDEX_GRID[:, None], samples.theta_i[0][None, :]))
    rows, cols = rng.integers(0, 200, 3000), rng.integers(0, INDEX_GRID.size, 3000)
    expected = direct_ssd(samples.log_value[rows], x[rows], samples.weight[rows], log_f[cols])
    got = direct_ssd_pairs(samples.log_value, x, samples.weight, log_f, rows, cols)
    np.testing.assert_array_equal(got, expected)
