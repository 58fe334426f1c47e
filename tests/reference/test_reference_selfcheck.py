"""Self-checks of the loop reference (li2007_loop) against answers that can be
computed by hand.  These test the reference itself, not dichroma."""

import math

import numpy as np
import pytest

from .li2007_loop import (
    N_GRID,
    _peak_index,
    estimate_n_curve,
    fit_specular_curve,
    fresnel,
    separate_curve,
)

# -90 .. 90 step 0.75 (241 samples); 0.75 is exact in binary, so every angle is.
THETA = -90.0 + 0.75 * np.arange(241)


def gauss_lobe(theta_L, sigma=10.0, tau=0.0):
    """exp(-(alpha/sigma)^2) with alpha = theta_L/2 - tau (degrees)."""
    return np.exp(-(((theta_L / 2.0 - tau) / sigma) ** 2))


# ---------------------------------------------------------------- Fresnel


def test_fresnel_normal_incidence_is_004_for_n_15():
    assert fresnel(1.5, 0) == pytest.approx(0.04, abs=1e-15)


@pytest.mark.parametrize("n", [1.3, 1.5, 1.7, 2.0])
def test_fresnel_normal_incidence_eq_3_1(n):
    assert fresnel(n, 0.0) == pytest.approx(((n - 1) / (n + 1)) ** 2, rel=1e-13)


def test_fresnel_shape_grazing_and_monotone_in_n():
    th = np.array([0.0, 30.0, 60.0, 89.999])
    F = fresnel(1.5, th)
    assert F.shape == th.shape
    assert np.all(np.diff(F) > 0)
    assert F[-1] == pytest.approx(1.0, abs=1e-3)
    assert np.all(fresnel(1.6, th) > fresnel(1.5, th))
    assert isinstance(fresnel(1.5, 10.0), float)


def test_n_grid():
    assert len(N_GRID) == 701
    assert N_GRID[0] == 1.3 and N_GRID[200] == 1.5 and N_GRID[-1] == 2.0


# ---------------------------------------------------------------- peak rule


def test_plateau_peak_is_middle_of_first_maximal_run():
    v = np.array([0.0, 1.0, 3.0, 3.0, 3.0, 3.0, 1.0, 3.0])
    lit = np.ones(len(v), dtype=bool)
    assert _peak_index(v, lit) == (2 + 5) // 2
    # unlit samples are never the peak and break a plateau
    lit2 = lit.copy()
    lit2[4] = False
    assert _peak_index(v, lit2) == (2 + 3) // 2


# ---------------------------------------------------------------- separation


@pytest.mark.parametrize("rule", ["mean", "half", "max"])
def test_separation_noiseless_dissertation_curve(rule):
    E = 100.0 * np.cos(np.radians(THETA)) + 155.0 * gauss_lobe(THETA)
    out = separate_curve(E, THETA, threshold=rule)
    assert out["ok"] and out["converged"]
    assert 2 <= out["iterations"] < 100
    assert out["Rd"] == pytest.approx(100.0, rel=1e-5)
    # the two +-90 samples are unlit: no diffuse, never in a run
    for j in (0, len(THETA) - 1):
        assert out["diffuse"][j] == 0.0 and out["specular"][j] == 0.0
    lit = np.abs(THETA) < 90
    np.testing.assert_allclose(out["diffuse"][lit], out["Rd"] * np.cos(np.radians(THETA[lit])))
    removed = out["specular"] != 0
    assert removed[THETA == 0.0].all()
    np.testing.assert_allclose(out["diffuse"][removed] + out["specular"][removed], E[removed])
    np.testing.assert_allclose(out["specular"][removed], 155.0 * gauss_lobe(THETA[removed]), atol=1e-3)


def test_separation_with_given_tilt():
    tau = 7.5
    E = 100.0 * np.clip(np.cos(np.radians(THETA - tau)), 0.0, None) + 155.0 * gauss_lobe(THETA, tau=tau) / math.cos(
        math.radians(tau)
    )
    out = separate_curve(E, THETA, tilt=tau)
    assert out["ok"] and out["converged"]
    assert out["Rd"] == pytest.approx(100.0, rel=1e-5)
    unlit = np.abs(THETA - tau) >= 90
    assert np.all(out["diffuse"][unlit] == 0) and np.all(out["specular"][unlit] == 0)


def test_separation_pure_lambertian_removes_nothing_and_is_exact():
    E = 42.0 * np.cos(np.radians(THETA))
    out = separate_curve(E, THETA)
    assert out["Rd"] == pytest.approx(42.0, rel=1e-12)
    assert out["iterations"] == 2 and out["converged"]


def test_separation_without_candidates_fails():
    E = np.full(THETA.shape, 5.0)  # constant: nothing below "max"
    out = separate_curve(E, THETA, threshold="max")
    assert not out["ok"] and math.isnan(out["Rd"])


def test_separation_rejects_tilt_none():
    with pytest.raises(ValueError):
        separate_curve(np.ones(3), np.zeros(3), tilt=None)


# ---------------------------------------------------------------- specular fit


@pytest.mark.parametrize("level", [k / 10 for k in range(10)])
def test_specular_fit_clipped_lobe(level):
    Es = np.minimum(255.0 * gauss_lobe(THETA), (1.0 - level) * 255.0)
    out = fit_specular_curve(Es, THETA)
    assert out["ok"]
    assert out["tilt"] == 0.0
    assert out["Rs"] == pytest.approx(255.0, abs=1e-4)
    assert out["sigma"] == pytest.approx(10.0, abs=1e-4)
    assert out["ssd"] < 1e-20


def test_specular_fit_estimates_tilt_from_plateau():
    tau = 7.5  # specular peak at theta_L = 15
    Es = np.minimum(255.0 * gauss_lobe(THETA, tau=tau) / math.cos(math.radians(tau)), 0.5 * 255.0)
    out = fit_specular_curve(Es, THETA)
    assert out["ok"]
    assert out["tilt"] == pytest.approx(7.5, abs=1e-12)
    assert out["Rs"] == pytest.approx(255.0, abs=1e-4)
    assert out["sigma"] == pytest.approx(10.0, abs=1e-4)


def test_specular_fit_too_few_samples_fails():
    Es = np.zeros(THETA.shape)
    Es[120] = 1.0
    Es[119] = Es[121] = 0.5
    out = fit_specular_curve(Es, THETA)
    assert not out["ok"] and out["n_used"] == 2 and math.isnan(out["Rs"])


# ---------------------------------------------------------------- n grid


@pytest.mark.parametrize("level", [0.0, 0.5, 0.9])
def test_n_grid_recovers_15_on_noiseless_fresnel_lobe(level):
    Es = 255.0 * fresnel(1.5, THETA) * gauss_lobe(THETA)
    Es = np.minimum(Es, (1.0 - level) * Es.max())
    out = estimate_n_curve(Es, THETA)
    assert out["n"] == 1.5
    assert out["Rs"] == pytest.approx(255.0, abs=1e-4)
    assert out["sigma"] == pytest.approx(10.0, abs=1e-4)
