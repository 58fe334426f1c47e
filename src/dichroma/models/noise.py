"""The sensor's noise in reflection units: read noise plus shot noise.

A CCD's count is photo-electrons (Poisson: variance equal to their number) plus read noise, so
the variance of a count grows with the signal, ``var(raw) = read² + k·(raw − dark)`` with
``k = 1 / electrons per count`` (the photon-transfer relation; Janesick, *Photon Transfer*,
SPIE 2007). Calibrated (SPEC §3), ``E = (raw − dark)·s`` per sensor row, so

    var(E) = noise_sd² + noise_gain · E,    noise_gain = k · s

and a band, the mean of ``n`` rows, has ``noise_gain = k · Σ s_r / n²``. SPEC §0's ``noise_sd``
(from the dark frames) is the first term alone; where bright samples dominate, a χ² built on it
alone rejects nearly every correct fit (98 % of the simulator's own curves, which are the model
exactly). The fits take one SD per curve: :func:`curve_noise_sd` is the root mean variance of
the curve's unsaturated samples, so that χ² is right on average over the curve.
"""

from __future__ import annotations

import numpy as np

from .. import config
from ..kernels.noise import summed_means


def curve_noise_sd(values, noise_sd, noise_gain, saturated=None, lit=None):
    """One noise SD per curve (...,): ``√(noise_sd² + noise_gain · mean max(E, 0))``, the mean
    over the curve's finite samples that are not ``saturated`` (the samples whose residuals
    the χ² sums; where every sample is summed, an unlit one reads about 0 and adds the read
    noise alone, as it should).

    ``values`` and ``saturated`` (..., J); ``noise_sd``, ``noise_gain`` broadcast against
    ``values[..., 0]``. ``lit`` (broadcast against ``values``): the samples the fit sums,
    where that is known (a fit given τ sums the lit samples alone: the unlit ones, about 0,
    would lower the mean by their share). A curve without such samples gets ``noise_sd``."""
    values = np.asarray(values)
    sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), values.shape[:-1])
    gain = np.broadcast_to(np.asarray(noise_gain, dtype=float), values.shape[:-1])
    if config.compiled() and values.ndim == 3 and values.dtype in (np.float32, np.float64):
        flags = lambda f, absent: np.broadcast_to(np.asarray(absent if f is None else f, dtype=bool), values.shape)  # noqa: E731
        return np.sqrt(sd**2 + gain * summed_means(values, flags(saturated, False), flags(lit, True)))
    values = values.astype(float, copy=False)
    seen = np.isfinite(values)
    if saturated is not None:
        seen &= ~np.asarray(saturated, dtype=bool)
    if lit is not None:
        seen &= np.asarray(lit, dtype=bool)
    count = seen.sum(axis=-1)
    total = np.where(seen, np.maximum(values, 0.0), 0.0).sum(axis=-1)
    mean = np.divide(total, count, out=np.zeros(sd.shape), where=count > 0)
    return np.sqrt(sd**2 + gain * mean)


def sample_noise_sd(values, noise_sd, noise_gain):
    """The noise SD of each sample ``(..., J)``: ``√(noise_sd² + noise_gain · max(E, 0))`` at its own
    value (SPEC §0), ``noise_sd`` and ``noise_gain`` broadcast against ``values[..., 0]``."""
    values = np.asarray(values, dtype=float)
    sd = np.asarray(noise_sd, dtype=float)[..., None]
    gain = np.asarray(noise_gain, dtype=float)[..., None]
    return np.sqrt(sd**2 + gain * np.maximum(np.nan_to_num(values), 0.0))


def diffuse_share_of_a_constant(incidence, tilt):
    """What a least-squares ``Rd`` takes of a constant added to a curve: ``Σ cos θi / Σ cos² θi``
    over the lit light positions ``incidence`` (J,) of points tilted by ``tilt`` (...,), degrees
    (4/π ≈ 1.27 over a full half circle)."""
    c = np.cos(np.radians(np.asarray(incidence, dtype=float) - np.asarray(tilt, dtype=float)[..., None]))
    c = np.where(c > 0, c, 0.0)
    total = (c * c).sum(axis=-1)
    return np.divide(c.sum(axis=-1), total, out=np.zeros(total.shape), where=total > 0)


def level_error_sd(value, offset, dark_level_sd, white_level_sd):
    """The SD a parameter proportional to a curve's level (``Rd``, ``Rs``) takes from the errors of
    the dark and white means it was calibrated with (docs/acquisition.md): a value errs by
    ``δE = u·(E − w) − v·E``, so the parameter by ``u·(value − offset) − v·value``, ``offset`` the
    parameter's share of the constant ``w`` (the white's reflection value)."""
    return np.sqrt((dark_level_sd * (value - offset)) ** 2 + (white_level_sd * value) ** 2)
