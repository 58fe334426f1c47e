"""Cramér–Rao bounds (dichroma.fitting.cramer_rao.cramer_rao) against the dissertation's
Table 6.1 figures and against a Fisher matrix built here from scratch:
finite-difference derivatives of the Torrance–Sparrow curve model and the
clipped-normal information computed by numerical integration.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate
from scipy.stats import norm

from dichroma.fitting.cramer_rao import cramer_rao

INCIDENCE = np.linspace(-90.0, 90.0, 241)
RS, SIGMA, NOISE = 255.0, 10.0, 7.36


# ---------------------------------------------------------------- independent pieces


def _phi(z):
    return math.exp(-0.5 * z * z) / math.sqrt(2.0 * math.pi)


def clipped_information(mu, c, s):
    """s² × Fisher information about μ of min(y*, c), y* ~ N(μ, s²), by quadrature:
    ∫_{−∞}^{c} ((y−μ)/s²)² φ((y−μ)/s)/s dy + P·(φ(ζ)/(s P))², P = P(y* ≥ c), ζ = (c−μ)/s."""
    zeta = (c - mu) / s
    if zeta > 38.0:  # the point mass and the clipped tail are both below 1e-300
        return 1.0
    lo = -40.0
    cont = 0.0
    if zeta > lo:
        points = [p for p in (-3.0, 0.0, 3.0) if lo < p < zeta]
        cont, _ = integrate.quad(
            lambda z: z * z * _phi(z), lo, zeta, points=points or None, epsabs=0, epsrel=1e-12, limit=400
        )
    p_mass = norm.sf(zeta)
    point = 0.0 if p_mass == 0.0 else _phi(zeta) ** 2 / p_mass
    return cont + point


def my_fresnel(n, theta_deg):
    ti = math.radians(abs(theta_deg))
    ci, st = math.cos(ti), math.sin(ti) / n
    ct = math.sqrt(1.0 - st * st)
    r_s = (ci - n * ct) / (ci + n * ct)
    r_p = (n * ci - ct) / (n * ci + ct)
    return 0.5 * (r_s * r_s + r_p * r_p)


def curve(params, light, bands, diffuse, tilt=0.0, n=None):
    """μ_b(θL) = lit · (Rd_b cos θi + Rs F exp(−(α/σ)²) / cos θr), with
    θi = θL − τ, θr = −τ, α = θL/2 − τ. params = (Rd_1 … Rd_B, Rs, σ) or (Rs, σ)."""
    if diffuse:
        rd, rs, sigma = np.asarray(params[:bands]), params[bands], params[bands + 1]
    else:
        rd, rs, sigma = np.zeros(bands), params[0], params[1]
    theta_i = light - tilt
    alpha = light / 2.0 - tilt
    lit = np.abs(theta_i) < 90.0
    fres = (
        np.ones_like(light) if n is None else np.array([my_fresnel(n, t) if on else 0.0 for t, on in zip(theta_i, lit)])
    )
    spec = rs * fres * np.exp(-((alpha / sigma) ** 2)) / math.cos(math.radians(-tilt))
    diff = rd[:, None] * np.cos(np.radians(theta_i))[None, :] if diffuse else 0.0
    return np.where(lit[None, :], diff + spec[None, :], 0.0)


def my_cramer_rao(light, *, rd, rs, sigma, noise_sd, ceiling, tilt=0.0, n=None, censored=True, diffuse=True):
    """SDs of (Rd_b…, Rs, σ) from the inverse of Σ_bj w_bj ∇μ_bj ∇μ_bjᵀ, the
    gradients by central differences, w = clipped information / s² (or, without
    censoring, 1/s² for the samples whose clean value is below the ceiling)."""
    rd = np.atleast_1d(np.asarray(rd, dtype=float))
    bands = rd.size
    params = np.concatenate([rd, [rs, sigma]]) if diffuse else np.array([rs, sigma])
    s = np.broadcast_to(np.asarray(noise_sd, dtype=float), (bands,))
    c = np.full(bands, np.inf) if ceiling is None else np.broadcast_to(np.asarray(ceiling, dtype=float), (bands,))
    f = lambda p: curve(p, light, bands, diffuse, tilt, n)  # noqa: E731
    mu = f(params)
    grads = []
    for k in range(params.size):
        h = 1e-6 * max(abs(params[k]), 1.0)
        step = np.zeros_like(params)
        step[k] = h
        grads.append((f(params + step) - f(params - step)) / (2 * h))
    grad = np.stack(grads, axis=-1)  # (B, J, P)
    weight = np.empty_like(mu)
    for b in range(bands):
        for j in range(light.size):
            if censored:
                weight[b, j] = clipped_information(mu[b, j], c[b], s[b]) / s[b] ** 2
            else:
                weight[b, j] = float(mu[b, j] < c[b]) / s[b] ** 2
    fisher = np.einsum("bj,bjp,bjq->pq", weight, grad, grad)
    sd = np.sqrt(np.diag(np.linalg.inv(fisher)))
    out = {"specular_reflectance": sd[-2], "roughness": sd[-1]}
    out["diffuse_reflectance"] = sd[:bands] if diffuse else np.zeros(bands)
    return out


def _compare(lib, mine, diffuse):
    assert lib["specular_reflectance"] == pytest.approx(mine["specular_reflectance"], rel=1e-6)
    assert lib["roughness"] == pytest.approx(mine["roughness"], rel=1e-6)
    if diffuse:
        np.testing.assert_allclose(lib["diffuse_reflectance"], mine["diffuse_reflectance"], rtol=1e-6)


# ---------------------------------------------------------------- Table 6.1


def _table(level, censored):
    r = cramer_rao(
        INCIDENCE,
        rd=[0.0],
        rs=RS,
        sigma=SIGMA,
        noise_sd=NOISE,
        ceiling=(1.0 - level) * 255.0,
        censored=censored,
        diffuse=False,
    )
    return 100.0 * r["specular_reflectance"] / RS


@pytest.mark.parametrize(
    "level,censored,percent,tol",
    [
        (0.0, False, 0.6, 0.05),
        (0.5, False, 4.6, 0.05),
        (0.9, False, 62.0, 1.0),
        (0.0, True, 0.6, 0.05),
        (0.5, True, 3.9, 0.05),
        (0.9, True, 38.0, 1.0),
    ],
)
def test_table_6_1_sd_of_rs(level, censored, percent, tol):
    assert abs(_table(level, censored) - percent) <= tol


def test_table_6_1_censoring_helps_under_saturation():
    for level in (0.5, 0.9):
        assert _table(level, True) < _table(level, False)


# ---------------------------------------------------------------- independent Fisher matrix


@pytest.mark.parametrize("level", [0.0, 0.3, 0.5, 0.9])
@pytest.mark.parametrize("censored", [True, False])
def test_specular_only_matches_independent_fisher(level, censored):
    # 254.9 rather than 255: keep the peak sample off the ceiling exactly, where
    # "dropped or kept" would hinge on the last bit of exp(log 255)
    ceiling = (1.0 - level) * 254.9
    kw = dict(rd=[0.0], rs=RS, sigma=SIGMA, noise_sd=NOISE, ceiling=ceiling, censored=censored, diffuse=False)
    lib = cramer_rao(INCIDENCE, **kw)
    mine = my_cramer_rao(INCIDENCE, **kw)
    _compare(lib, mine, diffuse=False)


def test_no_ceiling_matches_independent_fisher():
    kw = dict(rd=[40.0], rs=120.0, sigma=7.0, noise_sd=2.0, ceiling=None, diffuse=True)
    _compare(cramer_rao(INCIDENCE, **kw), my_cramer_rao(INCIDENCE, **kw), diffuse=True)


@pytest.mark.parametrize("censored", [True, False])
def test_joint_three_bands_diffuse(censored):
    """Three bands sharing (Rs, σ), each with its own Rd, noise SD and ceiling."""
    kw = dict(
        rd=[30.0, 80.0, 150.0],
        rs=200.0,
        sigma=12.0,
        noise_sd=[3.0, 5.0, 7.36],
        ceiling=[120.0, 200.0, 250.0],
        censored=censored,
        diffuse=True,
    )
    lib = cramer_rao(INCIDENCE, **kw)
    mine = my_cramer_rao(INCIDENCE, **kw)
    _compare(lib, mine, diffuse=True)
    assert lib["diffuse_reflectance"].shape == (3,)


def test_joint_three_bands_tilt_and_known_fresnel():
    kw = dict(
        rd=[20.0, 60.0, 110.0],
        rs=180.0,
        sigma=8.0,
        noise_sd=4.0,
        ceiling=[150.0, 170.0, 240.0],
        censored=True,
        diffuse=True,
    )
    lib = cramer_rao(INCIDENCE, normal_tilt=12.0, n=1.5, **kw)
    mine = my_cramer_rao(INCIDENCE, tilt=12.0, n=1.5, **kw)
    _compare(lib, mine, diffuse=True)


# ---------------------------------------------------------------- many wavelengths sharing Rs


def test_81_bands_pin_rs_nine_times_better():
    """81 identical specular-only bands sharing (Rs, σ), L = 0.9, censored: the
    Fisher matrix is 81× that of one band, so the SD is exactly √81 = 9× smaller."""
    kw = dict(rs=RS, sigma=SIGMA, noise_sd=NOISE, ceiling=0.1 * 255.0, censored=True, diffuse=False)
    one = cramer_rao(INCIDENCE, rd=[0.0], **kw)
    many = cramer_rao(INCIDENCE, rd=np.zeros(81), **kw)
    assert one["specular_reflectance"] / many["specular_reflectance"] == pytest.approx(9.0, rel=1e-9)
    assert one["roughness"] / many["roughness"] == pytest.approx(9.0, rel=1e-9)
