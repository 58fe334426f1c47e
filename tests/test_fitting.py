"""The fits beyond the dissertation (dichroma.fitting.api): exact recovery, the
accuracy bars of issue 5 at CI size, interval coverage by simulation, and errors.

Agreement with a curve-by-curve scipy reference is in test_fitting_reference.py;
the full-size tables are benchmarks/accuracy.py.
"""

import numpy as np
import pytest

import dichroma
from dichroma import FitStatus, config
from dichroma.errors import InputError
from dichroma.fitting.cramer_rao import cramer_rao
from dichroma.kernels.lm import POLISH_DONE
from dichroma.li2007 import pipeline
from dichroma.synthetic import measurements as synth
from dichroma.synthetic.captures import _spectra

INC = synth.DISSERTATION_INCIDENCE
SD_UNIFORM = 0.05 * 255 / np.sqrt(3)  # 7.36: the SD of the ±5 % uniform noise on a peak of 255


def rmse(estimate, truth):
    return float(np.sqrt(np.nanmean((np.asarray(estimate) / truth - 1.0) ** 2)))


def red_spectrum(bands):
    return _spectra(np.linspace(400.0, 700.0, bands))[0]["moderate red"]


# --------------------------------------------------------------------------- exact recovery


@pytest.mark.parametrize("method", ["nonlinear", "censored"])
@pytest.mark.parametrize("saturation", [None, 0.5])
@pytest.mark.parametrize("tilt", [0.0, 8.0])
def test_noiseless_full_curves_recovered_exactly(method, saturation, tilt):
    c = synth.curves(INC, rd=100.0, rs=155.0, sigma=10.0, normal_tilt=tilt, saturation=saturation)
    # noise_sd must describe the data: with SD 1 assumed, a clipped sample whose true
    # value is just above the ceiling would rightly pull the lobe up (P(above) ≈ ½ only)
    r = dichroma.fit(c.reflection, INC, saturated=c.saturated, noise_sd=1e-6, normal_tilt=tilt, method=method)
    assert r.status == FitStatus.OK
    assert r.diffuse_reflectance == pytest.approx(100.0, rel=1e-8)
    assert r.specular_reflectance == pytest.approx(155.0, rel=1e-8)
    assert r.roughness == pytest.approx(10.0, rel=1e-8)


@pytest.mark.slow
def test_noiseless_microfacet_joint_recovers_n():
    rd = 0.8 * red_spectrum(6)
    c = synth.curves(INC, rd=rd, rs=1.0, sigma=7.0, n=1.62, model="microfacet", saturation=0.4)
    r = dichroma.fit(
        c.reflection,
        INC,
        saturated=c.saturated,
        noise_sd=1e-3,
        normal_tilt=0.0,
        method="censored",
        model="microfacet",
        joint=True,
    )
    assert r.status == FitStatus.OK
    assert r.refractive_index == pytest.approx(1.62, rel=1e-8)
    assert r.beckmann_m == pytest.approx(np.radians(7.0), rel=1e-8)
    assert r.roughness == pytest.approx(7.0, rel=1e-8)
    assert r.specular_reflectance == pytest.approx(((1.62 - 1) / (1.62 + 1)) ** 2, rel=1e-7)
    np.testing.assert_allclose(r.diffuse_reflectance, rd, rtol=1e-8)
    low, high = r.refractive_index_interval
    assert low < 1.62 < high


def test_unknown_noise_is_measured_from_the_residuals():
    c = synth.curves(
        INC, rd=0.0, rs=255.0, sigma=10.0, size=(300,), noise=5.0, noise_model="gaussian", saturation=0.3, seed=5
    )
    known = dichroma.fit_specular(
        c.reflection, INC, saturated=c.saturated, noise_sd=5.0, normal_tilt=0.0, method="censored"
    )
    unknown = dichroma.fit_specular(
        c.reflection, INC, saturated=c.saturated, noise_sd=0.0, normal_tilt=0.0, method="censored"
    )
    # estimated noise within a few % of 5: estimates and their SDs nearly the same
    np.testing.assert_allclose(unknown.specular_reflectance, known.specular_reflectance, rtol=0.01)
    assert np.median(unknown.specular_reflectance_sd / known.specular_reflectance_sd) == pytest.approx(1.0, abs=0.05)


def test_plateau_counts_as_saturated_without_a_mask():
    c = synth.curves(INC, rd=0.0, rs=255.0, sigma=10.0, saturation=0.6)
    with_mask = dichroma.fit_specular(c.reflection, INC, saturated=c.saturated, noise_sd=1e-6, method="censored")
    without = dichroma.fit_specular(c.reflection, INC, noise_sd=1e-6, method="censored")
    assert without.specular_reflectance == pytest.approx(with_mask.specular_reflectance, rel=1e-10)
    assert without.specular_reflectance == pytest.approx(255.0, rel=1e-8)


# --------------------------------------------------------------------------- bars of issue 5, CI size


def test_censored_reaches_the_cramer_rao_bound_and_beats_li2007():
    """Table 6.1 curves, Gaussian SD 7.36, noise then clipping with the mask."""
    for level in (0.0, 0.3, 0.5, 0.7):
        c = synth.curves(
            INC,
            rd=0.0,
            rs=255.0,
            sigma=10.0,
            size=(400,),
            noise=SD_UNIFORM,
            noise_model="gaussian",
            saturation=level or None,
            seed=int(level * 100),
        )
        bound = cramer_rao(
            INC,
            rd=[0.0],
            rs=255.0,
            sigma=10.0,
            noise_sd=SD_UNIFORM,
            ceiling=(1 - level) * 255.0 if level else None,
            diffuse=False,
        )
        fits = {
            m: dichroma.fit_specular(
                c.reflection, INC, saturated=c.saturated, noise_sd=SD_UNIFORM, normal_tilt=0.0, method=m
            )
            for m in ("li2007", "censored")
        }
        censored, li = fits["censored"], fits["li2007"]
        assert (censored.status == FitStatus.OK).all()
        rs_err, sigma_err = rmse(censored.specular_reflectance, 255.0), rmse(censored.roughness, 10.0)
        assert rs_err < 1.25 * bound["specular_reflectance"] / 255.0, level
        assert sigma_err < 1.25 * bound["roughness"] / 10.0, level
        assert rs_err < rmse(li.specular_reflectance, 255.0), level
        assert sigma_err < rmse(li.roughness, 10.0), level


@pytest.mark.slow
def test_full_curve_fit_on_table_5_1_curves():
    c = synth.curves(INC, size=(300,), noise=0.05, seed=11)  # Rd, Rs, σ = 100, 155, 10, ±5 % uniform
    fits = {
        m: dichroma.fit(c.reflection, INC, noise_sd=c.noise_sd, normal_tilt=0.0, method=m)
        for m in ("li2007", "censored")
    }
    err = {
        m: {
            name: np.nanmean(np.abs(getattr(r, name) / true - 1))
            for name, true in (("diffuse_reflectance", 100.0), ("specular_reflectance", 155.0), ("roughness", 10.0))
        }
        for m, r in fits.items()
    }
    assert err["censored"]["diffuse_reflectance"] <= 0.012
    assert err["li2007"]["diffuse_reflectance"] > 0.03  # the dissertation's log-domain bias, for contrast
    for name in ("specular_reflectance", "roughness"):
        assert err["censored"][name] < err["li2007"][name]


@pytest.mark.slow
def test_joint_fit_across_81_bands():
    bands = 81
    rd = 100.0 * red_spectrum(bands)
    c = synth.curves(INC, rd=rd, rs=155.0, sigma=10.0, size=(100,), noise=0.05, saturation=0.5, seed=3)
    peak = c.clean[0].max(axis=-1)
    sd = 0.05 * peak / np.sqrt(3)
    bound = cramer_rao(INC, rd=rd, rs=155.0, sigma=10.0, noise_sd=sd, ceiling=0.5 * peak)
    joint = dichroma.fit(
        c.reflection, INC, saturated=c.saturated, noise_sd=sd, normal_tilt=0.0, joint=True, method="censored"
    )
    li = dichroma.fit(c.reflection, INC, saturated=c.saturated, noise_sd=sd, normal_tilt=0.0, method="li2007")
    assert joint.diffuse_reflectance.shape == (100, bands) and joint.specular_reflectance.shape == (100,)
    assert (joint.status == FitStatus.OK).all()
    for name, true in (("specular_reflectance", 155.0), ("roughness", 10.0)):
        err = rmse(getattr(joint, name), true)
        assert err < 1.25 * bound[name] / true, name
        per_band = rmse(getattr(li, name), true)  # RMSE over all bands of all points
        averaged = rmse(np.nanmean(getattr(li, name), axis=-1), true)  # of the SPEC §5.5 mean
        assert 5 * err < min(per_band, averaged), name


@pytest.mark.parametrize("n_true", [1.3, 1.5, 1.7, 2.0])
@pytest.mark.parametrize("sigma", [5.0, 10.0, 20.0])
@pytest.mark.slow
def test_microfacet_estimates_n_with_honest_intervals(n_true, sigma):
    """Gaussian noise of 2 % of each band's peak, noise then clipping at 50 %; 8 bands, 150 draws."""
    rd = 0.7 * red_spectrum(8)
    clean = synth.curves(INC, rd=rd, rs=1.0, sigma=sigma, n=n_true, model="microfacet").clean
    sd = 0.02 * clean.max(axis=-1)
    rng = np.random.default_rng(int(n_true * 100 + sigma))
    noisy = clean + rng.normal(size=(150,) + clean.shape) * sd[:, None]
    ceiling = 0.5 * clean.max(axis=-1, keepdims=True)
    saturated = noisy >= ceiling
    r = dichroma.fit(
        np.minimum(noisy, ceiling),
        INC,
        saturated=saturated,
        noise_sd=sd,
        normal_tilt=0.0,
        method="censored",
        model="microfacet",
        joint=True,
    )
    assert np.median(np.abs(r.refractive_index - n_true)) <= 0.02
    low, high = r.refractive_index_interval[:, 0], r.refractive_index_interval[:, 1]
    coverage = np.mean((low <= n_true) & (n_true <= high))
    assert 0.88 <= coverage <= 0.99  # 90–98 % at 150 draws: ±2 binomial SD of 95 % is ±3.6 %


# --------------------------------------------------------------------------- standard errors mean what they say


@pytest.mark.parametrize("method, saturation", [("nonlinear", None), ("censored", None), ("censored", 0.3)])
def test_standard_errors_cover_at_the_nominal_rate(method, saturation):
    # Not "nonlinear" with saturation: dropping what a sensor clipped after the noise
    # keeps only the samples near the ceiling whose noise was negative, a selection
    # bias of the estimate (its Rs intervals cover ~89 % at 30 %); censoring has none.
    c = synth.curves(
        INC,
        rd=100.0,
        rs=155.0,
        sigma=10.0,
        size=(600,),
        noise=5.0,
        noise_model="gaussian",
        saturation=saturation,
        seed=21,
    )
    r = dichroma.fit(c.reflection, INC, saturated=c.saturated, noise_sd=5.0, normal_tilt=0.0, method=method)
    for name, true in (("diffuse_reflectance", 100.0), ("specular_reflectance", 155.0), ("roughness", 10.0)):
        z = (getattr(r, name) - true) / getattr(r, f"{name}_sd")
        coverage = np.mean(np.abs(z) <= 1.96)
        assert 0.93 <= coverage <= 0.97, (name, coverage)  # 95 % ± 2 binomial SD at 600 draws


def test_li2007_standard_errors_are_finite_and_scale_with_noise():
    fits = [
        dichroma.fit(
            synth.curves(INC, size=(50,), noise=level, seed=1).reflection, INC, normal_tilt=0.0, method="li2007"
        )
        for level in (0.01, 0.04)
    ]
    for name in ("diffuse_reflectance_sd", "specular_reflectance_sd", "roughness_sd"):
        small, large = (np.nanmedian(getattr(f, name)) for f in fits)
        assert 0 < small < large


# --------------------------------------------------------------------------- errors


@pytest.mark.parametrize(
    "kwargs, message",
    [
        (dict(method="li2007", model="microfacet"), "microfacet"),
        (dict(method="li2007", joint=True), "joint"),
        (dict(method="censored", fresnel="estimate"), "li2007 grid"),
        (dict(method="censored", model="microfacet", fresnel=1.5), "estimates n itself"),
        (dict(method="bayes"), "method"),
        (dict(model="phong"), "model"),
        (dict(noise_sd=-1.0), "noise_sd"),
    ],
)
def test_bad_options_are_clear_errors(kwargs, message):
    c = synth.curves(INC, size=(2, 3))
    with pytest.raises(InputError, match=message):
        dichroma.fit(c.reflection, INC, **kwargs)


def test_joint_needs_a_band_axis():
    with pytest.raises(InputError, match="bands"):
        dichroma.fit(synth.curves(INC).reflection, INC, joint=True, method="censored")


def test_failed_points_do_not_touch_the_others():
    c = synth.curves(INC, size=(4,), noise=0.02, seed=2)
    values = c.reflection.copy()
    values[1] = 0.0  # nothing to fit
    values[2, 100:140] = 1e4  # a saturated wall: all of it flagged
    saturated = np.zeros(values.shape, bool)
    saturated[2] = True
    r = dichroma.fit(values, INC, saturated=saturated, noise_sd=1.0, normal_tilt=0.0, method="censored")
    alone = dichroma.fit(c.reflection[[0, 3]], INC, noise_sd=1.0, normal_tilt=0.0, method="censored")
    assert r.status[2] == FitStatus.ALL_SATURATED
    assert r.status[1] != FitStatus.OK
    np.testing.assert_array_equal(r.specular_reflectance[[0, 3]], alone.specular_reflectance)
    np.testing.assert_array_equal(r.diffuse_reflectance[[0, 3]], alone.diffuse_reflectance)


# --------------------------------------------------------------------------- compiled kernel = NumPy reference


@pytest.mark.parametrize(
    "kwargs, rtol",
    [
        (dict(method="censored", saturation=0.3), 5e-11),
        (dict(method="nonlinear", saturation=0.3), 5e-11),
        (dict(method="censored", saturation=None, tilt=6.0), 5e-11),
        # ill-conditioned: a long ridge of the likelihood at 90 % saturation, and a noise SD
        # measured by a first fit (the two kernels' first fits differ by rounding)
        (dict(method="censored", saturation=0.9, diffuse=False), 1e-7),
        (dict(method="censored", saturation=0.5, noise_sd=0.0), 1e-7),
    ],
)
def test_compiled_kernel_matches_numpy_reference(kwargs, rtol, monkeypatch):

    kwargs = dict(kwargs)
    saturation, tilt = kwargs.pop("saturation"), kwargs.pop("tilt", 0.0)
    diffuse = kwargs.get("diffuse", True)
    c = synth.curves(
        INC,
        rd=100.0 if diffuse else 0.0,
        rs=155.0,
        sigma=10.0,
        normal_tilt=tilt,
        size=(300,),
        noise=7.36,
        noise_model="gaussian",
        saturation=saturation,
        seed=8,
    )
    kwargs.setdefault("noise_sd", 7.36)
    results = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            results[kernels] = dichroma.fit(c.reflection, INC, saturated=c.saturated, normal_tilt=tilt, **kwargs)
    ref, got = results["numpy"], results["compiled"]
    np.testing.assert_array_equal(got.status, ref.status)
    # both finish with undamped steps to the minimum itself, so they agree to rounding times the conditioning
    for name in (
        "diffuse_reflectance",
        "specular_reflectance",
        "roughness",
        "diffuse_reflectance_sd",
        "specular_reflectance_sd",
        "roughness_sd",
        "rmse",
    ):
        # standard errors: the polish's last step is taken unevaluated (test_compiled_fits.SE_RTOL)
        tight = max(rtol, 20 * POLISH_DONE) if name.endswith("_sd") else rtol
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=tight, atol=1e-12, err_msg=name)


def test_threaded_start_does_not_change_results():

    c = synth.curves(INC, size=(2 * pipeline.THREAD_CURVES + 10,), noise=0.03, saturation=0.2, seed=4)
    whole = dichroma.fit(
        c.reflection, INC, saturated=c.saturated, noise_sd=c.noise_sd, normal_tilt=0.0, method="censored"
    )
    part = dichroma.fit(
        c.reflection[:10], INC, saturated=c.saturated[:10], noise_sd=c.noise_sd[:10], normal_tilt=0.0, method="censored"
    )
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "status"):
        np.testing.assert_array_equal(getattr(whole, name)[:10], getattr(part, name))


@pytest.mark.parametrize("threshold", ["mean", "half", "max"])
@pytest.mark.parametrize("tilt", [0.0, 6.0, None])
def test_compiled_li2007_matches_numpy_reference(threshold, tilt, monkeypatch):
    """The fused li2007 kernel (separation + F = 1 lobe fit + RMSE) against the NumPy kernels."""

    rng = np.random.default_rng(12)
    c = synth.curves(
        INC,
        rd=rng.uniform(20, 150, 400),
        rs=rng.uniform(0, 300, 400),
        sigma=rng.uniform(3, 25, 400),
        normal_tilt=0.0 if tilt is None else tilt,
        noise=0.03,
        saturation=0.4,
        seed=13,
    )
    values, saturated = c.reflection.copy(), c.saturated.copy()
    # awkward curves: flat, zero, partly negative, all flagged, every other sample zero,
    # and one at a scale where the kernel's fast log leaves its domain (subnormal ratios)
    values[0], values[1], values[2] = 50.0, 0.0, values[2] - 120.0
    saturated[3] = True
    values[4, ::2] = 0.0
    values[5] *= 1e-311
    results = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            results[kernels] = dichroma.fit(
                values,
                INC,
                saturated=saturated,
                noise_sd=c.noise_sd,
                normal_tilt=tilt,
                method="li2007",
                threshold=threshold,
            )
    ref, got = results["numpy"], results["compiled"]
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.iterations, ref.iterations)
    for name in (
        "diffuse_reflectance",
        "specular_reflectance",
        "roughness",
        "diffuse_reflectance_sd",
        "specular_reflectance_sd",
        "roughness_sd",
        "rmse",
        "normal_tilt",
    ):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-12, atol=0, err_msg=name)


@pytest.mark.parametrize("method", ["li2007", "nonlinear", "censored"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
@pytest.mark.parametrize("tilt", [0.0, None])
def test_a_curve_not_finite_gets_invalid_input(method, bad, tilt):
    """Such a curve gets NaN and INVALID_INPUT, no exception; the others are what
    they are fitted alone. Other inputs are still checked (a negative noise SD)."""
    c = synth.curves(INC, size=(3, 4), noise=0.02, saturation=0.2, seed=2)
    values = c.reflection.copy()
    values[2, 1, 17] = bad
    values[0, 3, 5] = np.nan
    got = dichroma.fit(values, INC, saturated=c.saturated, noise_sd=0.02, normal_tilt=tilt, method=method)
    invalid = np.zeros((3, 4), bool)
    invalid[2, 1] = invalid[0, 3] = True
    np.testing.assert_array_equal(got.status == FitStatus.INVALID_INPUT, invalid)
    assert (got.iterations[invalid] == 0).all()
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "rmse", "roughness_sd"):
        assert np.isnan(getattr(got, name)[invalid]).all(), name
    np.testing.assert_array_equal(got.normal_tilt[invalid], np.nan if tilt is None else tilt)
    alone = dichroma.fit(
        c.reflection[~invalid], INC, saturated=c.saturated[~invalid], noise_sd=0.02, normal_tilt=tilt, method=method
    )
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "rmse", "status", "normal_tilt"):
        np.testing.assert_array_equal(getattr(got, name)[~invalid], getattr(alone, name), err_msg=name)
    if method == "li2007":  # a known n, as a number
        known = dichroma.fit(
            values, INC, saturated=c.saturated, noise_sd=0.02, normal_tilt=tilt, method=method, fresnel=1.5
        )
        np.testing.assert_array_equal(known.status == FitStatus.INVALID_INPUT, invalid)
    with pytest.raises(InputError, match="noise_sd must be non-negative"):
        dichroma.fit(values, INC, saturated=c.saturated, noise_sd=-1.0, normal_tilt=tilt, method=method)
    huge = np.full((2, INC.size), 1e300)  # finite, but beyond what the estimate can hold: no error
    dichroma.fit(huge, INC, normal_tilt=0.0, method=method)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_a_value_that_is_not_finite_in_a_large_scan_is_named(dtype):
    """Large arrays are counted in compiled code first; the error is the same."""
    from dichroma import validation
    from dichroma.kernels import vecmath

    counted = []
    count = vecmath.count_not_finite

    def spy(flat):
        counted.append(flat.size)
        return count(flat)

    values = np.ones((validation.COMPILED_CHECK // INC.size + 2, INC.size), dtype)
    values[-2, 3] = np.inf
    assert values.size >= validation.COMPILED_CHECK
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(vecmath, "count_not_finite", spy)
        with pytest.raises(
            InputError, match=rf"reflection must be finite; found inf at index \({values.shape[0] - 2}, 3\) \(1 such"
        ):
            validation.check_finite("reflection", values)
        values[-2, 3] = 1.0
        validation.check_finite("reflection", values)
        validation.check_finite("reflection", values[:10])  # small: NumPy only
    assert counted == [values.size, values.size]


# --------------------------------------------------------------------------- goodness of fit (SPEC §11)


@pytest.mark.parametrize("method", ["censored", "nonlinear"])
def test_chi2_is_the_misfit_of_the_reported_parameters(method):
    """chi2 recomputed from the estimates by hand: ((y − μ)/s)² over the unsaturated lit
    samples, −2 ln Φ((μ − c)/s) over the censored ones (censored fit only); dof is the
    samples used minus the three parameters. With the right noise, chi2/dof ≈ 1 where
    no sample is censored."""
    from scipy.special import log_ndtr

    from dichroma.models.reflection import reproduce

    c = synth.curves(INC, size=(300,), noise=2.0, noise_model="gaussian", saturation=0.3, seed=5)
    r = dichroma.fit(c.reflection, INC, saturated=c.saturated, noise_sd=2.0, normal_tilt=0.0, method=method)
    ok = r.status == FitStatus.OK
    assert ok.mean() > 0.9
    mu = reproduce(INC, r.diffuse_reflectance, r.specular_reflectance, r.roughness)
    lit = np.abs(INC) < 90
    free = lit & ~c.saturated
    chi2 = np.where(free, ((c.reflection - mu) / 2.0) ** 2, 0.0).sum(axis=1)
    used = free.sum(axis=1)
    if method == "censored":
        clipped = lit & c.saturated
        chi2 = chi2 + np.where(clipped, -2.0 * log_ndtr((mu - c.reflection) / 2.0), 0.0).sum(axis=1)
        used = used + clipped.sum(axis=1)
    np.testing.assert_allclose(r.chi2[ok], chi2[ok], rtol=1e-6)
    np.testing.assert_array_equal(r.dof[ok], used[ok] - 3)
    if method == "nonlinear":
        assert abs(np.mean(r.chi2[ok] / r.dof[ok]) - 1.0) < 0.03


def test_chi2_is_nan_where_it_cannot_be_known():
    c = synth.curves(INC, size=(20,), noise=0.02, saturation=0.2, seed=6)
    assert np.isnan(dichroma.fit(c.reflection, INC, saturated=c.saturated, method="li2007").chi2).all()
    unknown = dichroma.fit(c.reflection, INC, saturated=c.saturated, normal_tilt=0.0, method="nonlinear")
    assert np.isnan(unknown.chi2).all() and np.isfinite(unknown.dof).all()


@pytest.mark.parametrize("model", ["torrance-sparrow", "coloured"])
def test_a_joint_fit_leaves_an_unusable_band_out(model):
    """Issue 18, item 7: a band holding NaN, ±inf or a value beyond ±1e30 is left out of its
    point (NaN per-band estimates, ``band_status`` INVALID_INPUT there); the point is fitted
    on its other bands exactly as if that band were absent, alone or in a batch; points
    without such a band are as without the bad ones; a point with no band left is lost."""
    c = synth.curves(INC, size=(5, 3), noise=0.02, saturation=0.2, seed=7)
    values = c.reflection.copy()
    values[1, 0, 4] = np.nan
    values[2, 2, 9] = np.inf
    values[3, 1, 0] = 1e31
    values[4] = np.nan
    options = dict(saturated=c.saturated, noise_sd=0.02, method="censored", model=model, joint=True)
    got = dichroma.fit(values, INC, **options)
    left_out = np.zeros((5, 3), bool)
    left_out[1, 0] = left_out[2, 2] = left_out[3, 1] = left_out[4] = True
    np.testing.assert_array_equal(got.band_status == FitStatus.INVALID_INPUT, left_out)
    np.testing.assert_array_equal(got.status == FitStatus.INVALID_INPUT, [False, False, False, False, True])
    for name in ("diffuse_reflectance", "diffuse_reflectance_sd", "rmse", "specular_reflectance_band"):
        assert np.isnan(getattr(got, name)[left_out]).all(), name
    assert np.isfinite(got.diffuse_reflectance[:4][~left_out[:4]]).all()
    per_point = ("specular_reflectance", "roughness", "roughness_sd", "normal_tilt", "chi2", "dof", "status")
    per_band = ("diffuse_reflectance", "diffuse_reflectance_sd", "rmse", "specular_reflectance_band", "band_status")
    for i in (1, 2, 3):
        keep = ~left_out[i]
        alone = dichroma.fit(
            c.reflection[i : i + 1, keep], INC, **dict(options, saturated=c.saturated[i : i + 1, keep])
        )
        for name in per_point:
            np.testing.assert_array_equal(getattr(got, name)[i], getattr(alone, name)[0], err_msg=f"{i} {name}")
        for name in per_band:
            np.testing.assert_array_equal(getattr(got, name)[i, keep], getattr(alone, name)[0], err_msg=f"{i} {name}")
    clean = dichroma.fit(c.reflection[:1], INC, **dict(options, saturated=c.saturated[:1]))
    for name in per_point + per_band:
        np.testing.assert_array_equal(getattr(got, name)[:1], getattr(clean, name), err_msg=name)
    assert got.iterations[4] == 0 and np.isnan(got.roughness[4])
