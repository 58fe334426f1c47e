"""Hostile ENVI headers and curves (issue 18, item 8): a damaged header reads or fails
with an InputError naming it; hostile curves through ``dichroma.fit`` never raise, never
say OK with a non-finite value or standard error, and never change another curve's result."""

import numpy as np
import pytest
from tests.fuzzing import batch_problem, good_curves, hostile_curves, mutate_header, refused_noise_problem

from dichroma import InputError
from dichroma.acquisition.envi import read_cube, write_cube

INCIDENCE = np.linspace(-90.0, 90.0, 61)


def test_damaged_envi_headers(tmp_path):
    data = (np.arange(2 * 3 * 5, dtype=np.uint16) * 7).reshape(2, 3, 5)
    header = write_cube(tmp_path / "c.hdr", data, interleave="bil", wavelengths=[400, 450, 500, 550, 600])
    text = header.read_text()
    rng = np.random.default_rng(181)
    for k in range(150):
        damaged, what = mutate_header(text, rng)
        header.write_text(damaged)
        try:
            cube = read_cube(header)
        except InputError as err:
            assert str(header) in str(err), (k, what, err)
            continue
        # what reads is what numpy reads from the fields the (damaged) header still holds
        got = np.asarray(cube.data)
        assert got.dtype.kind in "uif" and got.ndim == 3, (k, what)
        if got.shape == data.shape and got.dtype == data.dtype:
            np.testing.assert_array_equal(got, data, err_msg=f"{k}: {what}")


@pytest.mark.parametrize("method, joint", [("li2007", False), ("censored", False), ("censored", True)])
def test_hostile_curves(method, joint):
    rng = np.random.default_rng(182)
    good = good_curves(rng, 24, INCIDENCE)
    bad = hostile_curves(rng, 96, INCIDENCE.size)
    assert batch_problem(method, joint, INCIDENCE, good, bad) is None
    assert refused_noise_problem(method, joint, INCIDENCE, bad, rng) is None
