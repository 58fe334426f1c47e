"""Hostile ENVI headers and curves (issue 18, item 8): a damaged header reads or fails
with an InputError naming it; hostile curves through ``dichroma.fit`` never raise, never
say OK with a non-finite value or standard error, and never change another curve's result."""

import numpy as np
import pytest
from tests.fuzzing import batch_problem, good_curves, hostile_curves, mutate_header, refused_noise_problem

import dichroma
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


def test_li2007_rd_of_a_single_sample_is_not_ok():
    """Curves nine tenths saturated at random: where li2007's Rd rests on one sample it has no
    standard error, and the status says too few samples (the value is kept), never OK."""
    from dichroma.status import FitStatus

    rng = np.random.default_rng(5)
    values = rng.uniform(0.0, 200.0, (6000, INCIDENCE.size))  # a few in a thousand rest on one sample
    saturated = rng.random(values.shape) < 0.9
    r = dichroma.fit(values, INCIDENCE, saturated=saturated, noise_sd=1.0, method="li2007")
    status, rd, rd_sd = np.asarray(r.status), np.asarray(r.diffuse_reflectance), np.asarray(r.diffuse_reflectance_sd)
    assert not ((status == FitStatus.OK) & ~np.isfinite(rd_sd)).any()
    lone = np.isfinite(rd) & ~np.isfinite(rd_sd)
    assert (status[lone] == FitStatus.TOO_FEW_SAMPLES).any()  # the others failed another way first


@pytest.mark.parametrize("noise", [1e-31, 1e31, -1.0, np.nan])
def test_a_noise_sd_beyond_float64_s_reach_is_refused(noise):
    values = np.full((2, INCIDENCE.size), 50.0)
    with pytest.raises(InputError, match="noise_sd must be"):
        dichroma.fit(values, INCIDENCE, noise_sd=[1.0, noise], method="censored")


def test_joint_fit_statuses_hold_for_bands_without_data_and_unbounded_errors():
    """A joint point whose third band is all saturated (flags on unclipped values: the point is
    POOR_FIT): that band has no Rd and says so (ALL_SATURATED) while the point is fitted; with
    noise SDs 1e30 apart across its bands the information matrix is singular to float64, and a
    fit that says OK has finite standard errors."""
    from dichroma.status import FitStatus

    rng = np.random.default_rng(45)
    values, _, noise = good_curves(rng, 6, INCIDENCE)
    values = values.reshape(2, 3, -1)
    saturated = np.zeros(values.shape, bool)
    saturated[:, 2] = True
    fit = dict(saturated=saturated, normal_tilt=0.0, method="censored", joint=True)
    r = dichroma.fit(values, INCIDENCE, noise_sd=noise.reshape(2, 3), **fit)
    band = np.asarray(r.band_status)
    assert (band[:, 2] == FitStatus.ALL_SATURATED).all() and np.isnan(np.asarray(r.diffuse_reflectance)[:, 2]).all()
    assert (band[:, :2] == np.asarray(r.status)[:, None]).all()
    apart = dichroma.fit(values, INCIDENCE, noise_sd=[1e-30, 0.0, 1.0], **fit)
    ok = np.asarray(apart.status) == FitStatus.OK
    for name in ("specular_reflectance_sd", "roughness_sd"):
        assert np.isfinite(np.asarray(getattr(apart, name))[ok]).all(), name
