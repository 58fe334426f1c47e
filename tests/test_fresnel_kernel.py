"""li2007 with a Fresnel term on the compiled kernels (:mod:`dichroma.kernels.fresnel`)
against the NumPy reference, and the pieces the n grid's kernel relies on."""

from fractions import Fraction

import numpy as np
import pytest

import dichroma
from dichroma import FitStatus, config
from dichroma.kernels.refraction import prefix_sums
from dichroma.kernels.vecmath import pairwise_sum, pairwise_sum_span, span8
from dichroma.li2007 import pipeline
from dichroma.li2007.refraction import log_fresnel_table
from dichroma.synthetic import measurements as synth

INC = synth.DISSERTATION_INCIDENCE


def _curves(seed, n):
    """Lobes of every width (down to a few samples), faint ones whose fit fails at every n,
    matte ones, and a known index per curve."""
    rng = np.random.default_rng(seed)
    c = synth.curves(
        INC,
        rd=rng.uniform(0, 120, n),
        rs=np.where(rng.uniform(size=n) < 0.1, rng.uniform(0, 2, n), rng.uniform(50, 3000, n)),
        sigma=rng.uniform(0.8, 25, n),
        n=rng.uniform(1.3, 2.0, n),
        noise=0.03,
        saturation=0.4,
        seed=seed + 1,
    )
    return c, rng.uniform(1.2, 2.2, n)


def _fit(c, normal_tilt, fresnel):
    return dichroma.fit(
        c.reflection,
        INC,
        saturated=c.saturated,
        noise_sd=c.noise_sd,
        normal_tilt=normal_tilt,
        method="li2007",
        fresnel=fresnel,
    )


def _tilts(tilt, n):
    return np.where(np.arange(n) % 3 == 0, 4.0, 0.0) if tilt == "given" else None


@pytest.mark.parametrize("tilt", ["given", None])
@pytest.mark.parametrize("fresnel", ["estimate", "known"])
def test_fresnel_fits_are_the_separate_kernels_results(tilt, fresnel, monkeypatch):
    """The fused path against the one it replaced on the same (compiled) separation: the
    NumPy lobe selection and fit around the compiled grid kernels, and the NumPy RMSE. The
    grid's n and interval are the same to the bit."""
    c, index = _curves(31, 1200)
    fresnel = "estimate" if fresnel == "estimate" else index
    got = _fit(c, _tilts(tilt, 1200), fresnel)
    monkeypatch.setattr(pipeline, "_compiled_throughout", lambda diffuse, fresnel: False)
    ref = _fit(c, _tilts(tilt, 1200), fresnel)
    np.testing.assert_array_equal(got.status, ref.status)
    assert (got.status == FitStatus.OK).sum() > 500
    for name in ("refractive_index", "refractive_index_interval", "normal_tilt", "diffuse_reflectance"):
        np.testing.assert_array_equal(getattr(got, name), getattr(ref, name), err_msg=name)
    for name in ("specular_reflectance", "roughness", "rmse"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-12, atol=0, err_msg=name)
    for name in ("specular_reflectance_sd", "roughness_sd"):
        np.testing.assert_allclose(getattr(got, name), getattr(ref, name), rtol=1e-10, atol=0, err_msg=name)


@pytest.mark.parametrize("tilt", ["given", None])
def test_fresnel_fits_match_the_numpy_reference(tilt):
    """The compiled kernels throughout against the NumPy references throughout. Their
    separations agree to rounding only, which decides n where the profile is flat to
    rounding (an interval over the whole grid); everywhere else n is the same."""
    c, _ = _curves(31, 1200)
    with config.kernels("numpy"):
        ref = _fit(c, _tilts(tilt, 1200), "estimate")
    got = _fit(c, _tilts(tilt, 1200), "estimate")
    np.testing.assert_array_equal(got.status, ref.status)
    same = (got.refractive_index == ref.refractive_index) | np.isnan(ref.refractive_index)
    flat = (ref.refractive_index_interval[:, 0] == 1.3) & (ref.refractive_index_interval[:, 1] == 2.0)
    assert (flat | same).all() and same.mean() > 0.99
    for name in ("specular_reflectance", "roughness", "rmse"):  # σ of a slope near 0 amplifies rounding
        np.testing.assert_allclose(getattr(got, name)[same], getattr(ref, name)[same], rtol=1e-10, err_msg=name)
    # the ends of an interval are grid values; one decided by rounding may move by a step (as in
    # test_refraction's comparison of the grid kernels)
    np.testing.assert_allclose(got.refractive_index_interval, ref.refractive_index_interval, rtol=0, atol=0.0015)


def test_fresnel_fits_do_not_depend_on_the_other_curves():
    """Every curve is fitted on its own: a block of curves gives what each gives alone."""
    c, _ = _curves(41, 300)
    kwargs = dict(noise_sd=c.noise_sd, normal_tilt=0.0, method="li2007", fresnel="estimate")
    whole = dichroma.fit(c.reflection, INC, saturated=c.saturated, **kwargs)
    kwargs["noise_sd"] = c.noise_sd[100:140]
    part = dichroma.fit(c.reflection[100:140], INC, saturated=c.saturated[100:140], **kwargs)
    for name in ("refractive_index", "refractive_index_interval", "specular_reflectance", "roughness", "rmse"):
        np.testing.assert_array_equal(getattr(part, name), getattr(whole, name)[100:140], err_msg=name)


def test_prefix_sums_are_the_exact_sums_rounded():
    """The running sums from the lobe's centre are within rounding of the exact sums of the
    rounded terms (those the closed form would add one by one)."""
    x = (INC / 2.0) ** 2
    table = log_fresnel_table(INC)
    prefix = prefix_sums(table, x)
    pivot = int(np.argmin(x))
    for g in (0, 333, 700):
        for k, terms in enumerate((table[:, g], table[:, g] * table[:, g], x * table[:, g])):
            exact = [Fraction(float(v)) for v in terms]
            for row in range(0, INC.size + 1, 7):
                want = sum(exact[pivot:row]) if row >= pivot else -sum(exact[row:pivot])
                assert abs(Fraction(prefix[row, k, g]) - want) <= abs(want) * Fraction(2.0**-52), (g, k, row)


def test_pairwise_sum_of_a_span_is_numpys_sum():
    rng = np.random.default_rng(7)
    for n in (5, 8, 61, 128, 129, 241, 256, 257, 1000):
        for _ in range(200):
            lo, hi = sorted(rng.integers(0, n + 1, 2))
            a = np.zeros(n)
            a[lo:hi] = rng.normal(0, 1, hi - lo) * 10.0 ** rng.integers(-6, 6, hi - lo)
            w0, w1 = span8(lo, hi, n)
            outside = a.copy()
            outside[:w0] = outside[w1:] = np.nan  # only the widened span is read
            assert pairwise_sum_span(outside, w0, w1) == a.sum() == pairwise_sum(a), (n, lo, hi)


def test_value_sums_do_not_depend_on_the_curves_of_their_block():
    """The sums Σ dy·f of a curve, taken four curves at a time over the table, are those the
    curve gives alone, to the bit, and ``(y − ȳ)·f`` over its samples to rounding."""
    from dichroma.kernels.refraction import BLOCK, value_sums

    table = log_fresnel_table(INC - 3.0)
    rng = np.random.default_rng(5)
    n = 4 * BLOCK
    weight = np.zeros((n, INC.size), bool)
    for i in range(n):  # lobes of every width and place, some with a clipped centre
        lo = rng.integers(0, 200)
        weight[i, lo : lo + rng.integers(3, 120)] = True
        if i % 3 == 0:
            weight[i, lo + 5 : lo + 9] = False
    log_value = rng.normal(0.0, 3.0, (n, INC.size))
    log_value[~weight] = np.nan  # never read where not weighted
    out, alone = np.empty((BLOCK, table.shape[1])), np.empty((BLOCK, table.shape[1]))
    dy = np.empty((BLOCK, INC.size + 3))
    rows_of = rng.permutation(INC.size + 10)[: INC.size]  # sample j reads row rows_of[j] of a larger table
    rows = np.zeros((INC.size + 10, table.shape[1]))
    rows[rows_of] = table
    for start in range(0, n, BLOCK):
        curves = rng.permutation(n)[:BLOCK] if start else np.arange(BLOCK)
        value_sums(log_value, weight, curves, rows, rows_of, out, dy)
        for k, i in enumerate(curves):
            value_sums(log_value, weight, np.array([i]), rows, rows_of, alone, dy)
            np.testing.assert_array_equal(out[k], alone[0])
            y = np.where(weight[i], log_value[i] - log_value[i][weight[i]].mean(), 0.0)
            assert (np.abs(out[k] - y @ table) <= 1e-13 * (np.abs(y) @ np.abs(table))).all()


@pytest.mark.parametrize("angles_at_once", [pipeline.TABLE_ANGLES, 300])
def test_tables_of_many_tilts_are_each_tilts_own(angles_at_once, monkeypatch):
    """The rows the batches read from the tables of their tilts' distinct angles (those of all
    the tilts at once, or of each batch where they are too many) are each tilt's own tables,
    to the bit, and so are its running sums."""
    from dichroma.li2007.refraction import INDEX_GRID, angle_tables, grid_tables

    monkeypatch.setattr(pipeline, "TABLE_ANGLES", angles_at_once)

    tilts = np.concatenate([np.arange(-60, 61) * 0.1875, [0.1, -7.3]])  # half-steps, and two off the grid
    curves = np.arange(tilts.size)
    status = np.full(tilts.size, FitStatus.OK)
    seen, every = 0, []
    for rows, table_of, tables in pipeline._table_batches(tilts, status, INC, True):
        ratio, prefix, by_index, log_f, largest, f, angle_of = tables
        for t in np.unique(table_of[rows]):
            tilt = tilts[rows[table_of[rows] == t][0]]
            own, _, own_log_f = grid_tables(INC - tilt)
            at = angle_of[t]
            np.testing.assert_array_equal(ratio[at], own)
            np.testing.assert_array_equal(by_index[:, at], own.T)
            np.testing.assert_array_equal(log_f[:, at], own_log_f)
            np.testing.assert_array_equal(f[:, at], angle_tables(INC - tilt)[0].T)
            np.testing.assert_array_equal(prefix[t], prefix_sums(own, (INC / 2.0 - tilt) ** 2))
            assert largest[t] == (own**2).max()
            seen += 1
        assert (np.diff(table_of[rows]) >= 0).all()  # the curves of a tilt in a row, for the kernel's blocks
        every.append(rows)
    assert seen == tilts.size and INDEX_GRID.size == ratio.shape[1]
    np.testing.assert_array_equal(np.sort(np.concatenate(every)), curves)  # every curve once
