"""The vectorised kernels against an independent, loop-based implementation
of SPEC §4–§6 written from the SPEC alone (tests/reference/li2007_loop.py),
fed the same arrays: noisy, saturated, tilted and Fresnel curves."""

import numpy as np
import pytest
from tests.reference import li2007_loop as ref

from dichroma import fit_specular, separate
from dichroma.synthetic.measurements import curves


def _noisy_batch(rng, n, *, tilt=0.0, saturation=None, order="physical", rd=100.0, rs=155.0, nidx=None):
    tilts = np.broadcast_to(tilt, (n,))
    out = [
        curves(
            rd=rd,
            rs=rs,
            sigma=rng.uniform(5, 15),
            normal_tilt=t,
            n=nidx,
            noise=0.05,
            saturation=saturation,
            order=order,
            seed=rng,
        )
        for t in tilts
    ]
    return (
        np.stack([c.reflection for c in out]),
        np.stack([c.saturated for c in out]),
        np.array([c.noise_sd for c in out]),
    )


@pytest.mark.parametrize("threshold", ["mean", "half", "max"])
@pytest.mark.parametrize("tilt", [0.0, 7.5])
@pytest.mark.parametrize("saturation", [None, 0.4])
def test_separation_matches_reference(incidence, rng, threshold, tilt, saturation):
    values, sat, _ = _noisy_batch(rng, 6, tilt=tilt, saturation=saturation)
    res = separate(values, incidence, threshold=threshold, saturated=sat, normal_tilt=np.full(6, tilt))
    for i in range(values.shape[0]):
        want = ref.separate_curve(values[i], incidence, threshold=threshold, saturated=sat[i], tilt=tilt)
        assert res.iterations[i] == want["iterations"]
        assert bool(res.converged[i]) == want["converged"]
        np.testing.assert_allclose(res.diffuse_reflectance[i], want["Rd"], rtol=1e-10)
        np.testing.assert_allclose(res.diffuse[i], want["diffuse"], rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(res.specular[i], want["specular"], rtol=1e-9, atol=1e-9)


@pytest.mark.parametrize("saturation", [0.0, 0.3, 0.6, 0.9])
@pytest.mark.parametrize("given_tilt", [False, True])
@pytest.mark.parametrize("index", [None, 1.5])
def test_specular_fit_matches_reference(incidence, rng, saturation, given_tilt, index):
    tilt = 5.0
    values, sat, sd = _noisy_batch(rng, 8, tilt=tilt, saturation=saturation, order="dissertation", rd=0.0, rs=255.0)
    res = fit_specular(
        values,
        incidence,
        saturated=sat,
        noise_sd=sd,
        normal_tilt=np.full(8, tilt) if given_tilt else None,
        fresnel=index,
    )
    for i in range(values.shape[0]):
        want = ref.fit_specular_curve(
            values[i], incidence, saturated=sat[i], noise_sd=sd[i], tilt=tilt if given_tilt else None, n=index
        )
        np.testing.assert_allclose(res.normal_tilt[i], want["tilt"], rtol=1e-12)
        if want["ok"]:
            np.testing.assert_allclose(res.specular_reflectance[i], want["Rs"], rtol=1e-9)
            np.testing.assert_allclose(res.roughness[i], want["sigma"], rtol=1e-9)
        else:
            assert np.isnan(res.specular_reflectance[i]) and res.status[i] != 0


def test_specular_after_separation_matches_reference(incidence, rng):
    values, sat, sd = _noisy_batch(rng, 6, saturation=0.3)
    sep = separate(values, incidence, saturated=sat, normal_tilt=0.0)
    res = fit_specular(sep.specular, incidence, saturated=sat, noise_sd=sd)
    for i in range(values.shape[0]):
        want = ref.fit_specular_curve(sep.specular[i], incidence, saturated=sat[i], noise_sd=sd[i])
        np.testing.assert_allclose(res.specular_reflectance[i], want["Rs"], rtol=1e-9)
        np.testing.assert_allclose(res.roughness[i], want["sigma"], rtol=1e-9)


@pytest.mark.parametrize("saturation", [0.0, 0.5, 0.8])
@pytest.mark.slow
def test_refractive_index_grid_matches_exhaustive_reference(incidence, rng, saturation):
    values, sat, sd = _noisy_batch(
        rng, 4, saturation=saturation, order="dissertation", rd=0.0, rs=255.0 / 0.04, nidx=1.5
    )
    res = fit_specular(values, incidence, saturated=sat, noise_sd=sd, fresnel="estimate")
    for i in range(values.shape[0]):
        want = ref.estimate_n_curve(values[i], incidence, saturated=sat[i], noise_sd=sd[i])
        assert res.refractive_index[i] == want["n"]
        np.testing.assert_allclose(res.specular_reflectance[i], want["Rs"], rtol=1e-9)
        np.testing.assert_allclose(res.roughness[i], want["sigma"], rtol=1e-9)
