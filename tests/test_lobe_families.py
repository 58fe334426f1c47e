"""The two-lobe and coloured-specular models of SPEC §11 against least-squares fits written
here from the formulas (scipy), and model="auto" choosing them where the data ask for them."""

import numpy as np
import pytest
import xarray as xr
from scipy.optimize import least_squares
from scipy.stats import chi2 as chi2_dist

import dichroma
from dichroma.models.reflection import MODEL_CODES

LIGHT = np.arange(-90.0, 90.01, 0.75)
RAD = np.radians


def lobe(rs, sigma, tau=0.0):
    """Rs·exp(−(α/σ)²)/cos θr on lit samples, α = θL/2 − τ, θr = −τ (SPEC §1, §2)."""
    lit = np.abs(LIGHT - tau) < 90.0
    return np.where(lit, rs * np.exp(-(((LIGHT / 2 - tau) / sigma) ** 2)) / np.cos(RAD(tau)), 0.0)


def diffuse(rd, tau=0.0):
    return np.where(np.abs(LIGHT - tau) < 90.0, rd * np.cos(RAD(LIGHT - tau)), 0.0)


def test_two_lobes_equal_a_least_squares_fit_of_their_formula():
    rng = np.random.default_rng(4)
    noise = 0.003
    clean = diffuse(0.3) + lobe(1.0, 4.0) + lobe(0.08, 20.0)
    curves = clean + rng.normal(0.0, noise, (6, LIGHT.size))
    r = dichroma.fit(curves, LIGHT, method="nonlinear", model="two-lobe", noise_sd=noise, normal_tilt=0.0)
    assert (r.model == MODEL_CODES["two-lobe"]).all()
    assert (r.roughness < r.roughness_2).all()  # the narrow lobe is reported first

    def residuals(p, y):
        return (diffuse(p[0]) + lobe(p[1], p[2]) + lobe(p[3], p[4]) - y) / noise

    for k, y in enumerate(curves):
        ref = least_squares(residuals, [0.25, 0.9, 5.0, 0.1, 15.0], args=(y,), xtol=1e-14, ftol=1e-14)
        got = [
            r.diffuse_reflectance[k],
            r.specular_reflectance[k],
            r.roughness[k],
            r.specular_reflectance_2[k],
            r.roughness_2[k],
        ]
        np.testing.assert_allclose(got, ref.x, rtol=1e-5)
        cov = np.linalg.inv(ref.jac.T @ ref.jac)  # chi2/dof near 1: no inflation
        sds = [r.diffuse_reflectance_sd[k], r.specular_reflectance_sd[k], r.roughness_sd[k]]
        np.testing.assert_allclose(sds, np.sqrt(np.diag(cov))[:3] * max(1.0, np.sqrt(r.chi2[k] / r.dof[k])), rtol=1e-3)


def test_auto_takes_a_second_lobe_only_where_the_data_have_one():
    rng = np.random.default_rng(5)
    noise = 0.003
    one = diffuse(0.3) + lobe(1.0, 5.0) + rng.normal(0.0, noise, (20, LIGHT.size))
    two = diffuse(0.3) + lobe(1.0, 4.0) + lobe(0.1, 18.0) + rng.normal(0.0, noise, (20, LIGHT.size))
    r = dichroma.fit(np.concatenate([one, two]), LIGHT, method="censored", model="auto", noise_sd=noise)
    assert (r.model[20:] == MODEL_CODES["two-lobe"]).all()
    assert (r.model[:20] != MODEL_CODES["two-lobe"]).mean() >= 0.9  # the BIC's penalty holds off a spare lobe
    assert (r.status[20:] == dichroma.FitStatus.OK).mean() >= 0.9


def test_coloured_highlights_equal_a_joint_least_squares_fit():
    rng = np.random.default_rng(6)
    noise, bands = 0.004, 4
    rd, rs, sigma, tau = np.array([0.2, 0.3, 0.45, 0.6]), np.array([0.3, 0.6, 0.9, 1.2]), 6.0, 7.0
    clean = np.stack([diffuse(rd[b], tau) + lobe(rs[b], sigma, tau) for b in range(bands)])
    points = clean + rng.normal(0.0, noise, (5, bands, LIGHT.size))
    r = dichroma.fit(points, LIGHT, method="nonlinear", model="coloured", joint=True, noise_sd=noise)
    assert (r.status == dichroma.FitStatus.OK).all()

    def residuals(p, y):
        mu = np.stack([diffuse(p[b], p[-1]) + lobe(p[bands + b], p[-2], p[-1]) for b in range(bands)])
        return ((mu - y) / noise).ravel()

    for k, y in enumerate(points):
        ref = least_squares(residuals, np.r_[rd * 0.9, rs * 1.1, 5.0, 5.0], args=(y,), xtol=1e-14, ftol=1e-14)
        np.testing.assert_allclose(r.diffuse_reflectance[k], ref.x[:bands], rtol=1e-5)
        np.testing.assert_allclose(r.specular_reflectance_band[k], ref.x[bands : 2 * bands], rtol=1e-5)
        np.testing.assert_allclose([r.roughness[k], r.normal_tilt[k]], ref.x[-2:], rtol=1e-5)
        np.testing.assert_allclose(r.specular_reflectance[k], ref.x[bands : 2 * bands].mean(), rtol=1e-5)


@pytest.mark.parametrize("coloured", [True, False])
def test_auto_in_a_joint_fit_colours_the_highlight_only_where_the_data_do(coloured):
    rng = np.random.default_rng(7)
    noise, rd = 0.004, np.array([0.2, 0.35, 0.5])
    rs = np.array([0.3, 0.7, 1.2]) if coloured else np.full(3, 0.7)
    clean = np.stack([diffuse(rd[b]) + lobe(rs[b], 6.0) for b in range(3)])
    points = clean + rng.normal(0.0, noise, (12, 3, LIGHT.size))
    r = dichroma.fit(points, LIGHT, method="censored", model="auto", joint=True, noise_sd=noise, normal_tilt=0.0)
    chose_coloured = r.model == MODEL_CODES["coloured"]
    assert chose_coloured.mean() >= 0.9 if coloured else chose_coloured.mean() <= 0.1
    np.testing.assert_allclose(np.median(r.specular_reflectance_band, axis=0), rs, rtol=0.03)


def test_coloured_needs_a_joint_fit():
    with pytest.raises(dichroma.InputError, match="joint=True"):
        dichroma.fit(np.ones((2, LIGHT.size)), LIGHT, method="censored", model="coloured")


def test_estimate_chooses_one_model_per_point_by_the_bic_summed_over_its_bands():
    """SPEC §11: model auto chooses per point; per wavelength, a point's bands share the model of
    least BIC summed over them, computed here from each model's own estimate."""
    from dichroma.fitting.families import AUTO_MODELS

    rng = np.random.default_rng(8)
    noise, bands = 0.004, 3
    curves = np.stack(
        [
            [diffuse(0.3 + 0.1 * b) + lobe(0.8, 5.0 + 2 * p) + (lobe(0.1, 20.0) if p % 2 else 0) for b in range(bands)]
            for p in range(4)
        ]
    ).reshape(2, 2, bands, LIGHT.size)
    curves = curves + rng.normal(0.0, noise, curves.shape)
    measurement = xr.Dataset(
        {"reflection": (("line", "pixel", "wavelength", "incidence"), curves)},
        coords={
            "wavelength": [450.0, 550.0, 650.0],
            "incidence": LIGHT,
            "normal_tilt": (("line", "pixel"), np.zeros((2, 2))),
        },
        attrs={"noise_sd": noise},
    )
    auto = dichroma.estimate(measurement, method="censored", model="auto")
    chosen = auto["model"].values
    assert (chosen == chosen[..., :1]).all()
    summed = []
    for name in (m for m in AUTO_MODELS if m != "coloured"):
        one = dichroma.estimate(measurement, method="censored", model=name)
        k = 1 + {"lambert": 0, "two-lobe": 4}.get(name, 2)
        summed.append((one["chi2"] + k * np.log(one["dof"] + k)).sum("wavelength").values)
    best = np.array([MODEL_CODES[m] for m in AUTO_MODELS if m != "coloured"])[np.argmin(np.stack(summed), axis=0)]
    np.testing.assert_array_equal(chosen[..., 0], best)


def test_the_summary_counts_the_models_auto_chose():
    from dichroma.summary import summarize, summary_lines

    codes = np.array([[MODEL_CODES["ggx"]] * 3, [MODEL_CODES["lambert"]] * 3])
    params = xr.Dataset(
        {
            "status": (("pixel", "wavelength"), np.zeros((2, 3), np.int8)),
            "model": (("pixel", "wavelength"), codes.astype(np.int8)),
        }
    )
    lines = summary_lines(summarize(params, xr.Dataset({"saturated": ((), False)}), source="m.nc"))
    assert "model: lambert 3, ggx 3" in lines
    one = params.assign(model=params["model"] * 0 + MODEL_CODES["ggx"])
    assert not any(line.startswith("model:") for line in summary_lines(summarize(one, xr.Dataset(), source="m.nc")))


def test_the_profile_interval_of_rs_equals_one_computed_here_on_a_clipped_curve():
    """SPEC §11: the set of Rs where χ² (censored samples −2 ln Φ) minimised over the other
    parameters rises by at most 3.84, found here with scipy on the same curve."""
    from scipy.optimize import brentq, minimize
    from scipy.special import log_ndtr

    rng = np.random.default_rng(9)
    noise = 0.03
    clean = diffuse(0.3) + lobe(1.0, 6.0)
    ceiling = 0.3 + 0.25 * 1.0  # the top three quarters of the lobe clipped
    y = clean + rng.normal(0.0, noise, LIGHT.size)
    sat = y >= ceiling
    y = np.minimum(y, ceiling)
    r = dichroma.fit(y, LIGHT, saturated=sat, method="censored", noise_sd=noise, normal_tilt=0.0)
    assert r.status == dichroma.FitStatus.OK and np.isfinite(r.specular_reflectance_interval).all()
    lit = np.abs(LIGHT) < 90.0

    def chi2(rd, rs, sigma):
        z = (diffuse(rd) + lobe(rs, sigma) - y) / noise
        return float(np.where(sat, -2.0 * log_ndtr(z), z * z)[lit].sum())

    best = float(r.chi2)
    start = [float(r.diffuse_reflectance), float(r.roughness)]

    def rise(log_rs):
        fit = minimize(
            lambda p: chi2(p[0], np.exp(log_rs), p[1]),
            start,
            method="Nelder-Mead",
            options=dict(xatol=1e-10, fatol=1e-10, maxiter=4000),
        )
        return fit.fun - best - 3.84

    log_rs = np.log(float(r.specular_reflectance))
    width = 10 * float(r.specular_reflectance_sd / r.specular_reflectance)
    low = np.exp(brentq(rise, log_rs - width, log_rs, xtol=1e-8))
    high = np.exp(brentq(rise, log_rs, log_rs + width, xtol=1e-8))
    np.testing.assert_allclose(r.specular_reflectance_interval, [low, high], rtol=2e-3)
    # clipped, the likelihood is not Gaussian in log Rs: the interval is not the Wald one
    wald = np.exp(log_rs + np.array([-1.96, 1.96]) * float(r.specular_reflectance_sd / r.specular_reflectance))
    assert np.abs(np.log([low, high]) - np.log(wald)).max() > 1e-2


def test_every_profile_end_of_rs_is_at_its_root_on_strongly_clipped_curves():
    """SPEC §11: each end of the interval of Rs is where χ² minimised over Rd and σ (scipy,
    here) has risen by the threshold, within the root's tolerance (0.01 on √Δχ²), also
    where clipping makes the profile far from Gaussian (secant steps left one end in ten
    of such curves short of it, some by half a standard error)."""

    y, sat, r, held_chi2 = _clipped_fits(21, 40, clip=(0.05, 0.5))
    checked = 0
    for k in np.flatnonzero(r.status == dichroma.FitStatus.OK):
        assert r.specular_reflectance_sd[k] > 0.05 * r.specular_reflectance[k]
        best = min(held_chi2(k, r.specular_reflectance[k]), float(r.chi2[k]))
        target = np.sqrt(chi2_dist.ppf(0.95, 1) * max(1.0, float(r.chi2[k] / r.dof[k])))
        for end in r.specular_reflectance_interval[k]:
            assert abs(np.sqrt(held_chi2(k, end) - best) - target) <= 0.015, (k, end)
            checked += 1
    assert checked >= 40


def test_a_fit_whose_interval_reaches_its_limit_keeps_its_estimates():
    """SPEC §11: an interval that reaches an end of the allowed range says so
    (``NOT_IDENTIFIABLE``) and the values are kept: a lobe clipped nearly whole may be a
    far higher spike under the ceiling, and χ² (scipy's held fit) at that end of the
    interval has risen by less than the threshold. Rd keeps its standard error; the lobe's,
    from the likelihood's curvature at the estimate, are not written for a profile open to
    its limit."""
    y, sat, r, held_chi2 = _clipped_fits(5, 60, clip=(0.02, 0.3))
    unbounded = np.flatnonzero(r.status == dichroma.FitStatus.NOT_IDENTIFIABLE)
    assert unbounded.size >= 3
    for k in unbounded[:3]:
        for name in ("diffuse_reflectance", "diffuse_reflectance_sd", "specular_reflectance", "roughness"):
            assert np.isfinite(getattr(r, name)[k]), name
        assert np.isnan(r.specular_reflectance_sd[k]) and np.isnan(r.roughness_sd[k])
        low, high = r.specular_reflectance_interval[k]
        assert low < r.specular_reflectance[k] < high
        threshold = chi2_dist.ppf(0.95, 1) * max(1.0, float(r.chi2[k] / r.dof[k]))
        assert held_chi2(k, high) - float(r.chi2[k]) < threshold


def _clipped_fits(seed, n, clip):
    """``n`` curves (noise 0.06, Rs 0.3–1, σ 4–12°) clipped at ``Rd + f·Rs``, ``f`` uniform in
    ``clip``; their censored fits, and ``held_chi2(k, rs)``: the χ² of curve ``k`` minimised
    over Rd and σ with Rs held (scipy's Nelder–Mead from the fit's estimates)."""
    from scipy.optimize import minimize
    from scipy.special import log_ndtr

    rng = np.random.default_rng(seed)
    noise = 0.06  # Rs known to no better than 5 % (where it is, the interval is Wald's)
    rd, rs, sigma = rng.uniform(0.2, 0.5, n), rng.uniform(0.3, 1.0, n), rng.uniform(4.0, 12.0, n)
    clean = np.array([diffuse(a) + lobe(b, c) for a, b, c in zip(rd, rs, sigma, strict=True)])
    ceiling = (rd + rng.uniform(*clip, n) * rs)[:, None]
    y = clean + rng.normal(0.0, noise, clean.shape)
    sat = y >= ceiling
    y = np.minimum(y, ceiling)
    r = dichroma.fit(y, LIGHT, saturated=sat, method="censored", noise_sd=noise, normal_tilt=0.0)
    lit = np.abs(LIGHT) < 90.0

    def held_chi2(k, rs_held):
        def chi2(p):
            z = (diffuse(p[0]) + lobe(rs_held, p[1]) - y[k]) / noise
            return float(np.where(sat[k], -2.0 * log_ndtr(z), z * z)[lit].sum())

        start = [float(r.diffuse_reflectance[k]), float(r.roughness[k])]
        options = dict(xatol=1e-9, fatol=1e-9, maxiter=4000)
        return minimize(chi2, start, method="Nelder-Mead", options=options).fun

    return y, sat, r, held_chi2
