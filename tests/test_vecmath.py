"""The vectorisable exp and log of the compiled kernels against the C library."""

import math

import numpy as np
import pytest
from numba import njit

from dichroma.kernels import vecmath


@njit
def _apply(name, x):
    out = np.empty_like(x)
    for j in range(x.size):
        out[j] = vecmath.exp(x[j]) if name == 0 else vecmath.log(x[j])
    return out


def _ulps(got, want):
    return np.abs(got - want) / np.spacing(np.abs(want))


def test_exp_within_one_ulp_of_the_c_library():
    rng = np.random.default_rng(0)
    x = np.concatenate([rng.uniform(-708, 709, 200_000), rng.uniform(-1, 1, 100_000), [0.0, -708.0, 709.0, 1e-300]])
    want = np.array([math.exp(v) for v in x])
    assert _ulps(_apply(0, x), want).max() <= 1.0
    assert _apply(0, np.array([0.0]))[0] == 1.0


def test_exp_below_the_normal_range_is_zero():
    np.testing.assert_array_equal(_apply(0, np.array([-708.5, -745.0, -1e4, -np.inf])), 0.0)


def test_log_within_one_ulp_of_the_c_library():
    rng = np.random.default_rng(1)
    x = np.concatenate(
        [
            10 ** rng.uniform(-307, 308, 200_000),
            rng.uniform(0.5, 2.0, 100_000),
            1 + rng.uniform(-1e-9, 1e-9, 1000),
            [1.0, 2.0, 0.5, math.sqrt(2.0), 2.2250738585072014e-308],
        ]
    )
    want = np.array([math.log(v) for v in x])
    got = _apply(1, x)
    assert got[x == 1.0].tolist() == [0.0] * int((x == 1.0).sum())
    exact = want == 0
    assert _ulps(got[~exact], want[~exact]).max() <= 1.0


@pytest.mark.parametrize("x", [0.0, 1e-310, np.inf])
def test_is_normal_marks_the_domain_of_log(x):
    assert not vecmath.is_normal(x)
    assert vecmath.is_normal(1e-300) and vecmath.is_normal(1e300)


def test_order_key_orders_like_the_floats():
    x = np.array([-np.inf, -1e300, -2.0, -1e-310, 0.0, 1e-310, 3.0, 1e300, np.inf])
    keys = [vecmath.order_key(v) for v in x]
    assert keys == sorted(keys) and len(set(keys)) == len(keys)
    assert [vecmath.from_order_key(k) for k in keys] == x.tolist()


@pytest.mark.parametrize("n", [1, 7, 8, 9, 127, 128, 129, 241, 256, 257, 1000, 5000])
def test_pairwise_sum_is_numpys_to_the_bit(n):
    rng = np.random.default_rng(n)
    values = rng.standard_normal(n) * 10.0 ** rng.integers(-8, 8, n)
    assert vecmath.pairwise_sum(values) == values.sum()
    rows = np.stack([values, values[::-1]])  # and as NumPy reduces the rows of a 2-D array
    np.testing.assert_array_equal([vecmath.pairwise_sum(r.copy()) for r in rows], rows.sum(axis=1))


@njit
def _through_borrowed(a):
    view = vecmath.borrowed(a)
    rows = view[1:]  # a view of a borrowed array is borrowed too
    rows[0, 2] = -1.0
    return view[0].sum() + rows.sum()


def test_borrowed_views_the_same_memory():
    a = np.arange(12.0).reshape(3, 4)
    total = _through_borrowed(a)
    assert a[1, 2] == -1.0  # the write went to the owner's memory
    assert total == a.sum()


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_count_not_finite_counts_nan_and_infinities(dtype):
    rng = np.random.default_rng(1)
    a = rng.normal(size=300_001).astype(dtype)
    a[[0, 7, 65_536, 300_000]] = [np.nan, np.inf, -np.inf, np.nan]
    a[9] = np.finfo(dtype).max  # large but finite
    assert vecmath.count_not_finite(a) == 4
    assert vecmath.count_not_finite(a[10:300_000]) == 1
