"""Hostile ENVI headers and curves (issue 18, item 8): a damaged header reads or fails
with an InputError naming it; hostile curves through ``dichroma.fit`` never raise, never
say OK with a non-finite value or standard error, and never change another curve's result."""

import numpy as np
import pytest
from tests.fuzzing import hostile_curves, mutate_header

import dichroma
from dichroma import InputError
from dichroma.acquisition.envi import read_cube, write_cube
from dichroma.status import FitStatus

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
    good = dichroma.synthetic.measurements.curves(
        INCIDENCE, rd=rng.uniform(20, 150, 24), rs=rng.uniform(20, 300, 24), sigma=rng.uniform(4, 20, 24), seed=5
    )
    bad_values, bad_sat, bad_noise = hostile_curves(rng, 96, INCIDENCE.size)
    shape = (-1, 3, INCIDENCE.size) if joint else (-1, INCIDENCE.size)
    noise_shape = (-1, 3) if joint else (-1,)

    def fit(values, saturated, noise):
        return dichroma.fit(
            values.reshape(shape),
            INCIDENCE,
            saturated=saturated.reshape(shape),
            noise_sd=noise.reshape(noise_shape),
            normal_tilt=0.0,
            method=method,
            joint=joint,
        )

    alone = fit(good.reflection, good.saturated, np.full(24, 1.0))
    values = np.concatenate([bad_values[:48], good.reflection, bad_values[48:]])
    saturated = np.concatenate([bad_sat[:48], good.saturated, bad_sat[48:]])
    noise = np.concatenate([bad_noise[:48], np.full(24, 1.0), bad_noise[48:]])
    mixed = fit(values, saturated, noise)
    rows = slice(48 // (3 if joint else 1), 72 // (3 if joint else 1))
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "status"):
        a, b = np.asarray(getattr(alone, name)), np.asarray(getattr(mixed, name))[rows]
        np.testing.assert_array_equal(a, b, err_msg=f"{name}: a good curve changed beside bad ones")
    status = np.asarray(mixed.status)
    ok = status == FitStatus.OK
    for name in ("diffuse_reflectance", "diffuse_reflectance_sd", "specular_reflectance", "roughness"):
        value = np.asarray(getattr(mixed, name))
        if value.shape != ok.shape:
            ok_here = ok.reshape(ok.shape + (1,) * (value.ndim - ok.ndim)) & np.ones(value.shape, bool)
        else:
            ok_here = ok
        assert np.isfinite(value[ok_here]).all(), f"{name}: status OK with a non-finite value"
