"""Pieces of the compiled li2007 kernel against plain NumPy answers.

The kernel as a whole is compared with the NumPy reference in
``test_fitting.py``; these tests pin the shortcuts it takes on the way.
"""

import numpy as np
import pytest

import dichroma
from dichroma import FitStatus, config
from dichroma.fitting import api as fitting
from dichroma.kernels import li2007 as li2007_kernel
from dichroma.kernels import separation as separation_kernel
from dichroma.li2007 import pipeline
from dichroma.synthetic import measurements as synth

INC = synth.DISSERTATION_INCIDENCE


def _run_by_walking(above, p, l0, l1):
    """The maximal run of ``above`` holding ``p`` inside ``[l0, l1)``, one sample at a time."""
    if not above[p]:
        return p, p
    a, b = p, p + 1
    while a > l0 and above[a - 1]:
        a -= 1
    while b < l1 and above[b]:
        b += 1
    return a, b


def test_specular_run_from_a_guess_equals_the_walk():
    # the guess is the run of the iteration before; it may miss p, hold a sample below the
    # threshold, or lie at the ends of the lit range
    rng = np.random.default_rng(5)
    n = 61
    cos_i = rng.uniform(0.1, 1.0, n)
    for trial in range(3000):
        current = cos_i * np.where(rng.uniform(size=n) < rng.uniform(0.02, 0.6), 0.5, 2.0)
        above = current - 1.0 * cos_i > 0.0
        l0, l1 = sorted(rng.integers(0, n + 1, 2))
        if l1 - l0 < 1:
            continue
        p = int(rng.integers(l0, l1))
        guess_a, guess_b = sorted(rng.integers(l0, l1 + 1, 2))
        if trial % 3 == 0:  # a guess made of the run itself, grown or shrunk
            guess_a, guess_b = _run_by_walking(above, p, l0, l1)
            guess_a = int(np.clip(guess_a + rng.integers(-2, 3), l0, l1))
            guess_b = int(np.clip(guess_b + rng.integers(-2, 3), guess_a, l1))
        got = separation_kernel._specular_run(current, cos_i, 1.0, 0.0, p, l0, l1, guess_a, guess_b)
        assert got == _run_by_walking(above, p, l0, l1), (trial, p, l0, l1, guess_a, guess_b)


def test_lit_range_and_geometry():
    cos_i, log_cos, alpha = np.empty(INC.size), np.empty(INC.size), np.empty(INC.size)
    for tau in (0.0, 7.3, -40.0):
        l0, l1 = separation_kernel._geometry(tau, INC, cos_i, log_cos, alpha)
        lit = np.abs(INC - tau) < 90.0
        assert (l0, l1) == (np.flatnonzero(lit)[0], np.flatnonzero(lit)[-1] + 1)
        np.testing.assert_array_equal(cos_i, np.where(lit, np.cos(np.radians(INC - tau)), 0.0))
        np.testing.assert_allclose(log_cos[lit], np.log(cos_i[lit]), rtol=0, atol=1e-15)
        np.testing.assert_array_equal(alpha, INC / 2.0 - tau)
    assert separation_kernel._geometry(0.0, np.array([95.0, 100.0]), *(np.empty(2) for _ in range(3))) == (0, 0)


@pytest.mark.parametrize("threshold", ["mean", "half", "max"])
def test_quantised_and_tied_curves_match_the_reference(threshold, monkeypatch):
    """Values on a coarse grid (as raw counts are) tie often, also with the running
    threshold; statuses and iterations must still be the reference's."""
    rng = np.random.default_rng(21)
    n = 1500
    c = synth.curves(
        INC,
        rd=rng.uniform(5, 120, n),
        rs=rng.uniform(0, 200, n),
        sigma=rng.uniform(3, 20, n),
        noise=0.05,
        saturation=0.3,
        seed=22,
    )
    step = rng.choice([0.25, 1.0, 4.0], n)[:, None]
    values = np.round(c.reflection / step) * step
    results = {}
    for kernels in ("numpy", "compiled"):
        with config.kernels(kernels):
            results[kernels] = dichroma.fit(
                values,
                INC,
                saturated=c.saturated,
                noise_sd=c.noise_sd,
                normal_tilt=0.0,
                method="li2007",
                threshold=threshold,
            )
    ref, got = results["numpy"], results["compiled"]
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.iterations, ref.iterations)
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "rmse"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-12, atol=0, err_msg=name)


def test_kernel_refuses_unordered_light_positions():
    c = synth.curves(INC, size=(3,), seed=1)
    with pytest.raises(ValueError, match="increasing"):
        pipeline._fused_curves(
            c.reflection,
            INC[::-1],
            c.saturated,
            np.ones(3),
            None,
            dict(threshold="mean", specular_threshold=0.0, tol=1e-6, max_iter=100),
            None,
        )


@pytest.mark.parametrize("tilt", [0.0, None])
def test_separation_alone_matches_the_reference(tilt):
    """:func:`separate_all` (the separation of ``dichroma.separate`` and of li2007 with a known or
    estimated n) against ``separate_curves``."""
    from dichroma.li2007.pipeline import separate_flat
    from dichroma.li2007.separation import separate_curves

    rng = np.random.default_rng(31)
    n = 600
    c = synth.curves(
        INC,
        rd=rng.uniform(0, 150, n),
        rs=rng.uniform(0, 300, n),
        sigma=rng.uniform(3, 25, n),
        noise=0.03,
        saturation=0.4,
        seed=32,
    )
    values = c.reflection.copy()
    values[0], values[1] = 50.0, np.nan
    curve_tilt = None if tilt is None else np.full(n, tilt)
    options = dict(threshold="mean", specular_threshold=0.0, tol=1e-6, max_iter=100)
    ref = separate_curves(values, INC, saturated=c.saturated, normal_tilt=curve_tilt, **options)
    got = separate_flat(values, INC, saturated=c.saturated, normal_tilt=curve_tilt, options=options)
    specular, rd, rd_sd, iterations, status, used_tilt = (
        got.specular,
        got.diffuse_reflectance,
        got.diffuse_reflectance_sd,
        got.iterations,
        got.status,
        got.normal_tilt,
    )
    np.testing.assert_array_equal(got.converged, ref.converged)
    np.testing.assert_allclose(got.diffuse, ref.diffuse, rtol=1e-12, atol=1e-12 * np.nanmax(np.abs(values)))
    np.testing.assert_array_equal(status, ref.status)
    np.testing.assert_array_equal(iterations, ref.iterations)
    np.testing.assert_array_equal(used_tilt, ref.normal_tilt)
    np.testing.assert_allclose(rd, ref.diffuse_reflectance, rtol=1e-12, atol=0)
    np.testing.assert_allclose(rd_sd, ref.diffuse_reflectance_sd, rtol=1e-12, atol=0)
    np.testing.assert_array_equal(specular != 0, ref.specular != 0)
    np.testing.assert_allclose(specular, ref.specular, rtol=1e-11, atol=1e-12 * np.nanmax(np.abs(values)))


def test_long_iterations_and_any_cap(monkeypatch):
    """Curves whose Rd slides for up to 100 iterations (more runs than the kernel keeps
    before marking them), and a cap far beyond any iteration count."""
    c = synth.curves(INC, size=(200,), noise=0.005, seed=3)
    results = {}
    for kernels, max_iter in (("numpy", 100), ("compiled", 100), ("compiled", 10**12)):
        with config.kernels(kernels):
            results[kernels, max_iter] = dichroma.fit(
                c.reflection,
                INC,
                saturated=c.saturated,
                noise_sd=c.noise_sd,
                normal_tilt=0.0,
                method="li2007",
                max_iter=max_iter,
            )
    ref = results["numpy", 100]
    assert (ref.iterations > 2 * separation_kernel.RUNS).sum() > 10
    got = results["compiled", 100]
    np.testing.assert_array_equal(got.status, ref.status)
    np.testing.assert_array_equal(got.iterations, ref.iterations)
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-12, atol=0, err_msg=name)
    uncapped = results["compiled", 10**12]
    converged = ref.status == 0
    assert converged.any()
    np.testing.assert_array_equal(uncapped.iterations[converged], ref.iterations[converged])
    np.testing.assert_array_equal(uncapped.diffuse_reflectance[converged], got.diffuse_reflectance[converged])


@pytest.mark.parametrize("fresnel", ["1.5", "'estimate'"])
def test_parallel_kernels_are_not_called_from_threads(fresnel, tmp_path):
    """Enough curves for the thread pool, with a known or estimated n: the compiled
    separation and n grid have threads of their own and must not be entered from several
    Python threads at once (Numba's workqueue threading layer aborts the process)."""
    import os
    import subprocess
    import sys

    code = (
        "import numpy as np, dichroma\nfrom dichroma.synthetic import measurements as synth\n"
        "c = synth.curves(size=(5000,), noise=0.05, saturation=0.3, seed=1)\n"
        "r = dichroma.fit(c.reflection, synth.DISSERTATION_INCIDENCE, saturated=c.saturated, "
        f"noise_sd=c.noise_sd, normal_tilt=0.0, method='li2007', fresnel={fresnel})\n"
        "print('ok', int((r.status == 0).sum()))\n"
    )
    env = dict(os.environ, NUMBA_THREADING_LAYER="workqueue")
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.startswith("ok ") and int(done.stdout.split()[1]) > 4000


def test_peak_tilt_matches_the_reference():
    """The kernel's τ from the peak of E (SPEC §1) against the NumPy one, on small
    integer curves (plateaus and ties everywhere) with NaN, ±inf and ±0 among them."""
    from dichroma.models.geometry import peak_centre, tilt_from_centre

    rng = np.random.default_rng(8)
    inc = np.linspace(-90.0, 90.0, 41)
    values = rng.integers(-3, 4, (20000, inc.size)).astype(float)
    odd = rng.random(values.shape) < 0.08
    values[odd] = rng.choice([np.nan, np.inf, -np.inf, -0.0, 0.0], odd.sum())
    values[:500] = np.nan
    values[500:1000] = rng.choice([np.nan, -np.inf], (500, inc.size))
    saturated = rng.random(values.shape) < 0.2
    finite = np.where(np.isfinite(values), values, -np.inf)
    expected = tilt_from_centre(peak_centre(finite, inc, saturated))
    got = np.array([separation_kernel._peak_tilt(v, s, inc) for v, s in zip(values, saturated)])
    np.testing.assert_array_equal(got, expected)


@pytest.mark.parametrize("has_tilt", [True, False])
def test_float32_curves_give_the_float64_results(has_tilt):
    """The kernel reads float32 samples as float64 (exactly), so it returns to the bit
    what it returns for the same curves converted first."""
    rng = np.random.default_rng(41)
    n = 700
    c = synth.curves(
        INC,
        rd=rng.uniform(0, 150, n),
        rs=rng.uniform(0, 300, n),
        sigma=rng.uniform(3, 25, n),
        noise=0.05,
        saturation=0.3,
        seed=42,
    )
    v32 = c.reflection.astype(np.float32)
    no_lobes = (np.empty((0, INC.size)), np.empty((0, INC.size), bool))
    args = (c.saturated, c.noise_sd, np.zeros(n), has_tilt, INC, 0, 0.0, 1e-6, 100, 0.01, True, *no_lobes)
    for got, expected in zip(
        li2007_kernel.li2007_curves(v32, *args), li2007_kernel.li2007_curves(v32.astype(float), *args)
    ):
        np.testing.assert_array_equal(got, expected)
    through_fit = fitting.fit_points(
        v32[:, None, :],
        INC,
        saturated=c.saturated[:, None, :],
        noise_sd=c.noise_sd[:, None],
        normal_tilt=np.zeros(n) if has_tilt else None,
        method="li2007",
        model="torrance-sparrow",
        fresnel=None,
        diffuse=True,
        options=dict(threshold="mean", specular_threshold=0.0, tol=1e-6, max_iter=100),
        floor=0.01,
    )
    in_float64 = dichroma.fit(
        v32.astype(float),
        INC,
        saturated=c.saturated,
        noise_sd=c.noise_sd,
        normal_tilt=0.0 if has_tilt else None,
        method="li2007",
    )
    np.testing.assert_array_equal(through_fit["diffuse_reflectance"][:, 0], in_float64.diffuse_reflectance)
    np.testing.assert_array_equal(through_fit["roughness"], in_float64.roughness)


def _assert_same(got, ref):
    for name in got.__dataclass_fields__:
        a, b = getattr(got, name), getattr(ref, name)
        if a.dtype.kind == "f":
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12, equal_nan=True, err_msg=name)
        else:
            np.testing.assert_array_equal(a, b, err_msg=name)


@pytest.mark.parametrize("given_tilt", [False, True])
@pytest.mark.parametrize("noise_sd, floor", [(None, 0.01), (0.5, None), (2.0, 0.05)])
def test_public_separate_and_fit_specular_equal_their_numpy_references(given_tilt, noise_sd, floor):
    """dichroma.separate and dichroma.fit_specular run the compiled separate_all and specular_all;
    the NumPy references (config.kernels("numpy")) give the same results on tilted, saturated,
    noisy curves, with some that are NaN throughout (the specular fit's failed separations)."""
    rng = np.random.default_rng(8)
    n = 1500
    tilt = rng.choice([0.0, 5.0, -10.0], n)
    c = synth.curves(
        INC,
        rd=rng.uniform(20, 100, n),
        rs=rng.uniform(0, 200, n),
        sigma=rng.uniform(3, 30, n),
        normal_tilt=tilt,
        noise=0.05,
        saturation=0.3,
        seed=9,
    )
    tilt = tilt if given_tilt else None
    sep = dichroma.separate(c.reflection, INC, saturated=c.saturated, normal_tilt=tilt)
    with config.kernels("numpy"):
        ref = dichroma.separate(c.reflection, INC, saturated=c.saturated, normal_tilt=tilt)
    _assert_same(sep, ref)
    specular = sep.specular.copy()
    specular[:7] = np.nan
    kwargs = dict(saturated=c.saturated, normal_tilt=tilt, noise_sd=noise_sd, floor=floor)
    got = dichroma.fit_specular(specular, INC, **kwargs)
    with config.kernels("numpy"):
        want = dichroma.fit_specular(specular, INC, **kwargs)
    _assert_same(got, want)
    statuses = set(np.unique(got.status))
    assert {FitStatus.OK, FitStatus.INVALID_INPUT} <= statuses and len(statuses) >= 3


def test_public_separate_reads_float32_as_float64(backend):
    """float32 curves go to the compiled separation without a copy; the results are those of
    the same curves as float64, to the bit, on either backend."""
    c = synth.curves(INC, size=(300,), noise=0.05, saturation=0.3, seed=12)
    v32 = c.reflection.astype(np.float32)
    got = dichroma.separate(v32, INC, saturated=c.saturated)
    want = dichroma.separate(v32.astype(float), INC, saturated=c.saturated)
    for name in got.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    assert got.diffuse.dtype == np.float64 and got.specular.dtype == np.float64


def test_a_masked_float32_array_is_checked_as_its_data():
    """A masked array is not a plain float32 array: its data, NaN included, is what the check sees."""
    values = synth.curves(INC, size=(1,), noise=0.0).reflection.astype(np.float32)
    values[0, 3] = np.nan
    with pytest.raises(dichroma.InputError, match="must be finite"):
        dichroma.separate(np.ma.masked_invalid(values), INC)
