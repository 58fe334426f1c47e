"""The censored-Gaussian (Tobit) likelihood of dichroma.fitting.likelihood against
independent answers: scipy.stats.norm, asymptotic tail series, central finite
differences, and the Fisher information of a clipped normal computed by
numerical integration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import norm

from dichroma.fitting.likelihood import expected_information_weight, mills_ratio, nll_derivatives, sample_nll


def _phi(z):
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def _lower_tail_series(z):
    """Φ(z)·(−z)/φ(z) for z → −∞: 1 − 1/z² + 3/z⁴ − 15/z⁶ + 105/z⁸ − 945/z¹⁰."""
    x = 1.0 / (z * z)
    return 1 - x + 3 * x**2 - 15 * x**3 + 105 * x**4 - 945 * x**5


def clipped_normal_information(mu, c, s):
    """s² × Fisher information about μ of y = min(y*, c), y* ~ N(μ, s²),
    by numerical integration: E[(∂ log p / ∂μ)²] with the density
    φ((y−μ)/s)/s below c (score (y−μ)/s²) and the point mass P = P(y* ≥ c)
    at c (score ∂ log P / ∂μ = φ((c−μ)/s) / (s P))."""
    if not math.isfinite(c):
        c = mu + 60.0 * s
    lo = mu - 40.0 * s
    cont = 0.0
    if c > lo:
        density = lambda y: ((y - mu) / s**2) ** 2 * _phi((y - mu) / s) / s  # noqa: E731
        points = [p for p in (mu - 3 * s, mu, mu + 3 * s) if lo < p < c]
        cont, _ = integrate.quad(density, lo, c, points=points or None, epsabs=0, epsrel=1e-12, limit=400)
    zeta = (c - mu) / s
    p_mass = norm.sf(zeta)
    point = 0.0 if p_mass == 0.0 else p_mass * (_phi(zeta) / (s * p_mass)) ** 2
    return (cont + point) * s**2


# ---------------------------------------------------------------- Mills ratio


def test_mills_ratio_moderate():
    z = np.linspace(-8.0, 8.0, 161)
    expected = norm.pdf(z) / norm.cdf(z)
    np.testing.assert_allclose(mills_ratio(z), expected, rtol=1e-10, atol=0)


@pytest.mark.parametrize("z", [-40.0, -100.0, -1e3])
def test_mills_ratio_far_lower_tail(z):
    got = float(mills_ratio(z))
    assert math.isfinite(got)
    # λ(z) = φ/Φ = −z / series(z); ≈ −z. The log-domain evaluation
    # exp(−z²/2 − log√2π − log Φ(z)) cancels two terms of size z²/2, so it
    # can only be good to about (z²/2)·ε relative: allow that (1e-11 at z = −1000).
    rel = max(1e-13, 4 * 0.5 * z * z * np.finfo(float).eps)
    assert got == pytest.approx(-z / _lower_tail_series(z), rel=rel)
    assert got == pytest.approx(-z, rel=1e-3)


def test_mills_ratio_upper_tail_is_pdf():
    z = np.array([10.0, 20.0, 30.0])
    np.testing.assert_allclose(mills_ratio(z), norm.pdf(z), rtol=1e-12)


# ---------------------------------------------------------------- per-sample NLL


def test_sample_nll_uncensored():
    mu = np.array([0.0, 1.0, 10.0, 250.0, -3.0])
    y = np.array([0.5, 1.0, 12.0, 243.0, 4.0])
    s = np.array([1.0, 2.0, 0.7, 7.36, 3.0])
    np.testing.assert_allclose(sample_nll(mu, y, False, s), (y - mu) ** 2 / (2 * s**2), rtol=1e-14, atol=0)


def test_sample_nll_censored_moderate():
    c = 200.0
    s = 7.36
    mu = c + s * np.linspace(-6.0, 6.0, 49)
    z = (mu - c) / s
    # −log Φ(z), with log1p(−Φ(−z)) where Φ(z) is close to 1
    expected = np.where(z < 0, -np.log(norm.cdf(z)), -np.log1p(-norm.sf(z)))
    np.testing.assert_allclose(sample_nll(mu, c, True, s), expected, rtol=1e-10, atol=1e-300)


@pytest.mark.parametrize("z", [-40.0, -300.0])
def test_sample_nll_censored_far_tail(z):
    # −log Φ(z) = z²/2 + log(−z) + log√(2π) − log series(z)
    s, c = 2.0, 100.0
    mu = c + z * s
    expected = 0.5 * z * z + math.log(-z) + 0.5 * math.log(2 * math.pi) - math.log(_lower_tail_series(z))
    assert float(sample_nll(mu, c, True, s)) == pytest.approx(expected, rel=1e-12)


def test_sample_nll_mixed_branches():
    mu = np.array([10.0, 10.0])
    y = np.array([12.0, 12.0])
    cens = np.array([False, True])
    got = sample_nll(mu, y, cens, 2.0)
    assert got[0] == pytest.approx(0.5, rel=1e-14)
    assert got[1] == pytest.approx(-math.log(norm.cdf(-1.0)), rel=1e-12)


# ---------------------------------------------------------------- derivatives


@pytest.mark.parametrize("censored", [False, True])
@pytest.mark.parametrize("s", [0.5, 3.0, 7.36])
def test_nll_derivatives_finite_differences(censored, s):
    c = 100.0
    mu = c + s * np.linspace(-6.0, 3.0, 37)
    y = c if censored else c - 0.8 * s
    d1, d2 = nll_derivatives(mu, y, censored, s)
    f = lambda x: sample_nll(x, y, censored, s)  # noqa: E731
    h1 = 1e-5 * s
    fd1 = (f(mu + h1) - f(mu - h1)) / (2 * h1)
    h2 = 1e-3 * s
    fd2 = (f(mu + h2) - 2 * f(mu) + f(mu - h2)) / h2**2
    np.testing.assert_allclose(d1, fd1, rtol=1e-7, atol=1e-9 / s)
    np.testing.assert_allclose(d2, fd2, rtol=1e-5, atol=1e-8 / s**2)
    if censored:
        assert np.all(d1 < 0)
        assert np.all((d2 > 0) & (d2 < 1 / s**2))


def test_nll_derivatives_uncensored_closed_form():
    mu, y, s = np.array([3.0, -1.0]), np.array([1.0, 2.0]), 2.0
    d1, d2 = nll_derivatives(mu, y, False, s)
    np.testing.assert_allclose(d1, (mu - y) / s**2, rtol=1e-14)
    np.testing.assert_allclose(d2, 1 / s**2, rtol=1e-14)


# ---------------------------------------------------------------- Fisher information of a clipped normal


CASES = [
    # (μ, c, s)
    (0.0, 1.0, 1.0),
    (10.0, 12.0, 2.0),
    (5.0, 5.0, 1.0),  # ζ = 0
    (200.0, 229.5, 7.36),  # ζ ≈ 4
    (0.0, 8.0, 1.0),  # c far above μ → 1
    (0.0, 30.0, 1.0),  # much farther
    (3.0, 0.0, 1.0),  # c below μ
    (255.0, 25.5, 7.36),  # c far below μ (Table 6.1, L = 90 %)
    (0.0, -10.0, 1.0),
    (-4.0, -4.5, 0.25),
]


@pytest.mark.parametrize("mu,c,s", CASES)
def test_expected_information_weight_by_quadrature(mu, c, s):
    expected = clipped_normal_information(mu, c, s)
    got = float(expected_information_weight(mu, c, s))
    assert got == pytest.approx(expected, rel=1e-6, abs=1e-300)


def test_expected_information_weight_limits():
    assert float(expected_information_weight(0.0, np.inf, 1.0)) == 1.0
    assert float(expected_information_weight(0.0, 60.0, 1.0)) == pytest.approx(1.0, rel=1e-15)
    # decreasing as the ceiling comes down through the curve
    c = np.linspace(10.0, -10.0, 81)
    w = expected_information_weight(0.0, c, 1.0)
    assert np.all(np.diff(w) <= 0)
    mid = (c > -6) & (c < 6)
    assert np.all(np.diff(w[mid]) < 0)
    assert np.all((w > 0) & (w <= 1))


def test_expected_information_weight_vectorised():
    mu = np.array([c[0] for c in CASES])
    ceil = np.array([c[1] for c in CASES])
    s = np.array([c[2] for c in CASES])
    expected = np.array([clipped_normal_information(*c) for c in CASES])
    np.testing.assert_allclose(expected_information_weight(mu, ceil, s), expected, rtol=1e-6, atol=1e-300)


@pytest.mark.parametrize("mu,c,s", [(0.0, 1.0, 1.0), (3.0, 0.0, 1.0), (10.0, 12.0, 2.0), (5.0, 5.0, 0.5)])
def test_information_identity_with_nll_second_derivative(mu, c, s):
    """E[ℓ''] = E[ℓ'²]: the mean of nll_derivatives' second derivative over the
    clipped distribution (1/s² below c, the censored branch with mass P at c)
    equals the Fisher information."""
    zeta = (c - mu) / s
    below = norm.cdf(zeta)
    _, d2_cens = nll_derivatives(mu, c, True, s)
    mean_d2 = below / s**2 + norm.sf(zeta) * float(d2_cens)
    assert mean_d2 * s**2 == pytest.approx(clipped_normal_information(mu, c, s), rel=1e-8)


# ---------------------------------------------------------------- the compiled terms


def _compiled_terms(z, inv_s):
    """kernels.nll.censored_terms over an array, in a compiled loop (as the fits call it)."""
    from numba import njit

    from dichroma.kernels.nll import censored_terms

    @njit(error_model="numpy")  # as the kernels call it
    def loop(z, inv_s, out):
        for i in range(z.size):
            out[0, i], out[1, i], out[2, i] = censored_terms(z[i], inv_s)

    out = np.empty((3, z.size))
    loop(z, inv_s, out)
    return out


def test_compiled_erfcx_against_scipy():
    """The table and the series of kernels.nll.erfcx against scipy.special.erfcx, on a fine grid
    over the table (every piece, both ends), across the switch to the series and far out."""
    from numba import njit
    from scipy.special import erfcx

    from dichroma.kernels.nll import ERFCX_SERIES_FROM
    from dichroma.kernels.nll import erfcx as compiled

    @njit
    def loop(u, out):
        for i in range(u.size):
            out[i] = compiled(u[i])

    u = np.concatenate([np.linspace(0.0, 2 * ERFCX_SERIES_FROM, 400_001), np.geomspace(1e-12, 1e12, 2_001)])
    got = np.empty_like(u)
    loop(u, got)
    np.testing.assert_allclose(got, erfcx(u), rtol=5e-15, atol=0)


def test_compiled_censored_terms_against_scipy():
    """−log Φ(z), −λ/s and λ(z + λ)/s² of a clipped sample (kernels.nll) against SciPy: log_ndtr,
    and λ = φ/Φ from ndtr above the ceiling and √(2/π)/erfcx(−z/√2) below it (no cancellation
    in either), over both tails; far above the ceiling ℓ is Φ(−z), not 0."""
    from scipy.special import erfcx, log_ndtr, ndtr

    s = 0.37
    tails = [-np.geomspace(1e-8, 1e6, 401), np.geomspace(1e-8, 30.0, 401)]
    z = np.concatenate([np.linspace(-40.0, 40.0, 160_001), *tails])
    got = _compiled_terms(z, 1.0 / s)
    phi = np.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        lam = np.where(z <= 0, math.sqrt(2.0 / math.pi) / erfcx(-z / math.sqrt(2.0)), phi / ndtr(z))
    # Φ(−z), φ(z) and λ move by z²·ε when z moves by its rounding ε: their condition number
    tol = 32 * np.finfo(float).eps * (1.0 + z * z)
    for value, reference in ((got[0], -log_ndtr(z)), (got[1], -lam / s)):
        normal = np.abs(reference) > 1e-300  # below, the kernels' exp gives 0 (no subnormal numbers)
        assert np.all(np.abs(value - reference)[normal] <= (tol * np.abs(reference))[normal])
        assert np.all(np.abs(value[~normal]) <= 1e-300)
    # λ(z + λ) cancels below the ceiling: compared where that loses under two digits
    moderate = z > -8.0
    np.testing.assert_allclose(got[2][moderate], (lam * (z + lam) / s**2)[moderate], rtol=1e-12, atol=1e-300)
    far_above = (z > 10.0) & (z < 37.0)  # Φ(−z) is a normal float64 to z = 37.5
    assert np.all(got[0][far_above] > 0)
    assert np.all(np.abs(got[0][far_above] / ndtr(-z[far_above]) - 1) <= tol[far_above])
    # far below: λ → −z + 1/(−z), λ(z + λ) → 1 − 2/z² (the tail series; the product cancels
    # to ~1e-8 at z = −1e4)
    deep = z < -1e3
    np.testing.assert_allclose(-got[1][deep] * s, -z[deep] + 1.0 / -z[deep], rtol=1e-11)
    deep &= z > -1e4
    np.testing.assert_allclose(got[2][deep] * s**2, 1.0 - 2.0 / z[deep] ** 2, atol=1e-6)
