"""Vectorised sample-selection helpers against plain loops."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from dichroma.models.curves import line_fit, peak_index, run_containing


def loop_run(mask, i):
    out = np.zeros_like(mask)
    if not mask[i]:
        return out
    lo, hi = i, i
    while lo > 0 and mask[lo - 1]:
        lo -= 1
    while hi < len(mask) - 1 and mask[hi + 1]:
        hi += 1
    out[lo : hi + 1] = True
    return out


@settings(max_examples=200)
@given(arrays(bool, st.tuples(st.integers(1, 5), st.integers(1, 30))), st.data())
def test_run_containing_matches_loop(mask, data):
    idx = np.array([data.draw(st.integers(0, mask.shape[1] - 1)) for _ in range(mask.shape[0])])
    got = run_containing(mask, idx)
    for r in range(mask.shape[0]):
        np.testing.assert_array_equal(got[r], loop_run(mask[r], idx[r]))


def test_peak_index_plateau_middle():
    values = np.array(
        [
            [0, 1, 5, 5, 5, 5, 2, 5],  # plateau 2..5 holds the first argmax → (2+5)//2 = 3
            [0, 9, 1, 2, 3, 4, 5, 6],
            [1, 1, 1, 1, 1, 1, 1, 1],
        ],
        dtype=float,
    )
    eligible = np.ones_like(values, dtype=bool)
    assert peak_index(values, eligible).tolist() == [3, 1, 3]
    eligible[1, 1] = False  # the peak is not eligible: next best
    assert peak_index(values, eligible)[1] == 7


@settings(max_examples=100)
@given(st.integers(3, 40), st.integers(0, 2**31 - 1))
def test_line_fit_matches_polyfit(n, seed):
    rng = np.random.default_rng(seed)
    x = rng.uniform(0, 100, (2, n))
    y = 3.0 - 0.02 * x + rng.normal(0, 0.1, (2, n))
    w = rng.random((2, n)) < 0.8
    w[:, :3] = True
    b0, b1, ssd, count = line_fit(x, y, w)
    for r in range(2):
        slope, intercept = np.polyfit(x[r, w[r]], y[r, w[r]], 1)
        np.testing.assert_allclose([b0[r], b1[r]], [intercept, slope], rtol=1e-8, atol=1e-10)
        resid = y[r, w[r]] - (intercept + slope * x[r, w[r]])
        np.testing.assert_allclose(ssd[r], (resid**2).sum(), rtol=1e-8, atol=1e-12)
        assert count[r] == w[r].sum()


def test_line_fit_degenerate_is_nan():
    b0, b1, _, _ = line_fit(np.ones((1, 5)), np.arange(5.0)[None], np.ones((1, 5), bool))
    assert np.isnan(b1[0]) and np.isnan(b0[0])
