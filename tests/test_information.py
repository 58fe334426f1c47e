"""Standard errors of the full-curve fits at the Cramér–Rao bound however many parameters the
lobe has: a coloured joint fit shares σ across the bands and has an Rs per band, so its lobe has
B + 1 parameters (B + 2 with a free tilt). The bound is built here from the model's formula
(SPEC §11: ``E = Rd cos θi + Rs_b exp(−α²/σ²)`` facing the camera, α = θL / 2 in degrees),
differentiated by central differences, and inverted with numpy; the fit runs on noise-free
curves, so its χ² is 0 and its standard errors are not inflated."""

from __future__ import annotations

import numpy as np
import pytest

import dichroma
from dichroma import config
from dichroma.fitting.optimize import _solve_step, inverse_information
from dichroma.kernels import normal
from dichroma.status import FitStatus

INC = np.arange(-90.0, 90.0 + 1e-9, 0.75)
SIGMA = 8.0  # degrees
SD = 0.003


def coloured_curves(rd, rs, sigma=SIGMA):
    """(B, J) curves of the coloured model facing the camera (τ = 0)."""
    theta = np.radians(INC)
    alpha = INC / 2.0
    lobe = np.exp(-(alpha**2) / sigma**2)
    return rd[:, None] * np.clip(np.cos(theta), 0.0, None) + rs[:, None] * lobe


def bound(rd, rs, sd):
    """Cramér–Rao SDs of (Rd_1…Rd_B, Rs_1…Rs_B, σ) for Gaussian noise of SD ``sd`` per band."""
    params = np.concatenate([rd, rs, [SIGMA]])
    bands = rd.size

    def model(p):
        return coloured_curves(p[:bands], p[bands : 2 * bands], p[-1]).ravel()

    jac = np.empty((bands * INC.size, params.size))
    for k in range(params.size):
        h = 1e-6 * max(abs(params[k]), 1.0)
        up, down = params.copy(), params.copy()
        up[k] += h
        down[k] -= h
        jac[:, k] = (model(up) - model(down)) / (2 * h)
    weight = np.repeat(1.0 / sd**2, INC.size)
    information = jac.T @ (jac * weight[:, None])
    return np.sqrt(np.diag(np.linalg.inv(information)))


@pytest.mark.parametrize("kernels", ["numpy", "compiled"])
@pytest.mark.parametrize("bands", [4, 11, 16, 30])
def test_coloured_joint_standard_errors_are_the_bound(kernels, bands):
    """Before the information's singularity test read the correlation matrix, every coloured
    fit of 11 bands or more had NaN standard errors (and so, rightly, NOT_IDENTIFIABLE)."""
    rd = np.linspace(0.1, 0.4, bands)
    rs = np.linspace(0.5, 1.2, bands)
    sd = np.linspace(0.002, 0.004, bands)
    values = coloured_curves(rd, rs)[None]
    with config.kernels(kernels):
        got = dichroma.fit(
            values, INC, noise_sd=sd[None], method="censored", model="coloured", joint=True, normal_tilt=np.zeros(1)
        )
    assert got.status[0] == FitStatus.OK
    np.testing.assert_allclose(got.diffuse_reflectance[0], rd, rtol=1e-6)
    np.testing.assert_allclose(got.specular_reflectance_band[0], rs, rtol=1e-6)
    expected = bound(rd, rs, sd)
    np.testing.assert_allclose(got.diffuse_reflectance_sd[0], expected[:bands], rtol=1e-4)
    np.testing.assert_allclose(got.specular_reflectance_band_sd[0], expected[bands : 2 * bands], rtol=1e-4)
    np.testing.assert_allclose(np.ravel(got.roughness_sd)[0], expected[-1], rtol=1e-4)


def arrowhead(rng, bands, params, scales):
    """Blocks ``d`` (B,), ``c`` (B, P), ``a`` (P, P) of ``JᵀJ`` for a Jacobian whose band rows
    move only their own linear parameter, and the full matrix; ``scales`` multiply the θ columns."""
    rows = 40
    jac = np.zeros((bands * rows, bands + params))
    for b in range(bands):
        jac[b * rows : (b + 1) * rows, b] = rng.normal(size=rows)
        jac[b * rows : (b + 1) * rows, bands:] = rng.normal(size=(rows, params)) * scales
    full = jac.T @ jac
    return np.diag(full)[:bands], full[:bands, bands:], full[bands:, bands:], full


def both_inverses(d, c, a):
    """``(var_linear, cov)`` of one point by the NumPy solver's and by the compiled one's
    :func:`inverse_information`."""
    numpy_var, numpy_cov = inverse_information(d[None], c[None], a[None])
    bands, params = c.shape
    ws = normal.workspace(bands, params, np.zeros(1), 1)
    var, cov = np.empty(bands), np.empty((params, params))
    normal.inverse_information((np.zeros(bands), np.zeros(params), d, c, a, np.full(1, np.nan)), ws, var, cov)
    return {"numpy": (numpy_var[0], numpy_cov[0]), "compiled": (var, cov)}


@pytest.mark.parametrize("params", [2, 12, 20, 40])
def test_inverse_information_is_the_inverse(params):
    """Any number of parameters, whatever their scales (1e-4 to 1e4), in both solvers: the
    inverse of the full matrix, by numpy."""
    rng = np.random.default_rng(params)
    scales = 10.0 ** rng.uniform(-4, 4, params)
    d, c, a, full = arrowhead(rng, 5, params, scales)
    inverse = np.linalg.inv(full)
    for var_lin, cov in both_inverses(d, c, a).values():
        np.testing.assert_allclose(var_lin, np.diag(inverse)[:5], rtol=1e-8)
        np.testing.assert_allclose(cov, inverse[5:, 5:], rtol=1e-6, atol=1e-12 * np.abs(inverse[5:, 5:]).max())


@pytest.mark.parametrize("scale", [1e-170, 1e160])
def test_inverse_information_of_extreme_scales_is_finite(scale):
    """Informations far beyond float64's square root (1e±154): the correlation is taken
    without forming their products."""
    d, c = np.ones(1), np.zeros((1, 2))
    a = scale * np.array([[1.0, 0.5], [0.5, 1.0]])
    for _, cov in both_inverses(d, c, a).values():
        np.testing.assert_allclose(cov * scale, np.linalg.inv(a / scale), rtol=1e-12)


def test_inverse_information_names_collinear_parameters():
    """Two θ columns equal (no data can tell them apart), or one θ column a band's linear one,
    in both solvers: NaN covariance, and the linear parameters the variance they would have
    with θ known. (The trace rule this replaced said so too: the test guards the other side.)"""
    rng = np.random.default_rng(1)
    d, c, a, _ = arrowhead(rng, 3, 4, np.ones(4))
    twin_a, twin_c = a.copy(), c.copy()
    twin_a[3], twin_a[:, 3], twin_c[:, 3] = a[2], a[:, 2], c[:, 2]
    twin_a[3, 3] = a[2, 2]
    for var_lin, cov in both_inverses(d, twin_c, twin_a).values():
        assert np.isnan(cov).all()
        np.testing.assert_allclose(var_lin, 1.0 / d)
    # a lobe column equal to band 0's linear column: its information is cancelled by Rd's
    lone_c = np.zeros((3, 1))
    lone_c[0, 0] = d[0]
    for _, cov in both_inverses(d, lone_c, np.array([[d[0]]])).values():
        assert np.isnan(cov).all()


# --------------------------------------------------------------------------- the step on the box


def both_steps(g_lin, g_theta, d, c, a, theta, lower, upper):
    """``(d_lin, d_theta)`` of one undamped step by the NumPy solver and by the compiled one."""
    numpy_lin, numpy_theta = _solve_step(
        g_lin[None], g_theta[None], d[None], c[None], a[None], np.zeros(1), theta[None], lower[None], upper[None]
    )
    bands, params = c.shape
    ws = normal.workspace(bands, params, np.zeros(1), 1)
    normal.step((g_lin, g_theta, d, c, a, np.full(1, np.nan)), 0.0, -1, theta, lower, upper, ws, False)
    return {"numpy": (numpy_lin[0], numpy_theta[0]), "compiled": (ws[8].copy(), ws[9].copy())}


@pytest.mark.parametrize("outward", [True, False])
def test_a_parameter_the_model_pulls_out_of_the_box_takes_no_step(outward):
    """Parameter 1 sits on its lower bound and parameter 2 on its upper one. Where the descent
    direction of the reduced quadratic model (``−(g_θ − Cᵀ D⁻¹ g_lin)``, the linear parameters
    eliminated) points out of the box, the step is the Newton step of the full matrix with
    their rows and columns removed, and theirs is zero (a projected Newton method's binding
    set); where it points inward the step is the full matrix's own. The expected steps are
    solved here with numpy on the whole ``JᵀJ``."""
    rng = np.random.default_rng(7)
    bands, params = 3, 4
    d, c, a, full = arrowhead(rng, bands, params, np.ones(params))
    g = 1e-3 * rng.normal(size=bands + params)
    coupled = c.T @ (g[:bands] / d)  # Cᵀ D⁻¹ g_lin
    sign = 1.0 if outward else -1.0
    g[bands + 1] = coupled[1] + sign * 2e-4  # descent −2e-4 (out of the lower bound) or +2e-4
    g[bands + 2] = coupled[2] - sign * 2e-4  # descent +2e-4 (out of the upper bound) or −2e-4
    theta, lower, upper = np.zeros(params), np.full(params, -1.0), np.full(params, 1.0)
    theta[1], theta[2] = lower[1], upper[2]
    free = np.ones(bands + params, bool)
    if outward:
        free[[bands + 1, bands + 2]] = False
    expected = np.zeros(bands + params)
    expected[free] = np.linalg.solve(full[np.ix_(free, free)], -g[free])
    for name, (d_lin, d_theta) in both_steps(g[:bands], g[bands:], d, c, a, theta, lower, upper).items():
        np.testing.assert_allclose(np.concatenate([d_lin, d_theta]), expected, rtol=1e-9, atol=1e-14, err_msg=name)
        if outward:
            assert d_theta[1] == 0.0 and d_theta[2] == 0.0, name


def test_a_parameter_the_model_pulls_inward_stays_free_where_its_step_points_out():
    """Parameter 1 on its lower bound, the model's descent pointing (slightly) into the box, its
    Newton step out of it (through the other parameters): it stays in the system (the step is
    the full matrix's, the caller clips it). Holding it by the sign of its step instead left 16
    of 150 joint microfacet fits of ``test_microfacet_estimates_n_with_honest_intervals`` at a
    wrong minimum."""
    rng = np.random.default_rng(4)
    bands, params = 3, 4
    d, c, a, full = arrowhead(rng, bands, params, np.ones(params))
    g = 1e-3 * rng.normal(size=bands + params)
    g[bands + 1] = c.T[1] @ (g[:bands] / d) - 1e-6  # descent +1e-6: into the box
    expected = np.linalg.solve(full, -g)
    assert expected[bands + 1] < 0  # the Newton step points out of the box
    theta, lower, upper = np.zeros(params), np.full(params, -1.0), np.full(params, 1.0)
    theta[1] = lower[1]
    for name, (d_lin, d_theta) in both_steps(g[:bands], g[bands:], d, c, a, theta, lower, upper).items():
        np.testing.assert_allclose(np.concatenate([d_lin, d_theta]), expected, rtol=1e-9, atol=1e-14, err_msg=name)
