"""Specular reflectance Rs and roughness σ from specular components, also
saturated ones (SPEC §5; dissertation Sec. 6.1, Eq. 6.1–6.2)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.curves import line_fit, peak_index, run_containing
from ..models.geometry import (
    cos_deg,
    half_angle,
    incidence_angle,
    is_lit,
    mask_centre,
    tilt_column,
    tilt_from_centre,
)
from ..models.reflection import fresnel as fresnel_reflectance
from ..status import FitStatus
from .refraction import estimate_refractive_index


@dataclass(frozen=True)
class SpecularResult:
    """Outcome of :func:`fit_specular`; shapes follow the input's leading shape.

    Attributes
    ----------
    specular_reflectance : ndarray (...)
        Rs of ``Es = Rs·F·exp(−(α/σ)²)/cos θr``; NaN where the fit failed.
    roughness : ndarray (...)
        σ in degrees.
    refractive_index : ndarray (...)
        n; NaN unless ``fresnel="estimate"``.
    refractive_index_interval : ndarray (..., 2)
        Low and high end of the profile interval of n (SPEC §6); NaN unless estimated.
    normal_tilt : ndarray (...)
        τ used: the given tilt, or the one estimated from the peak centre (SPEC §5.1).
    status : ndarray of int (...)
        :class:`~dichroma.FitStatus` codes.
    specular_reflectance_sd, roughness_sd : ndarray (...)
        Standard errors of Rs and σ from the fit's information matrix (for
        ``"li2007"``, the covariance of the log-linear regression).
    """

    specular_reflectance: np.ndarray
    roughness: np.ndarray
    refractive_index: np.ndarray
    refractive_index_interval: np.ndarray
    normal_tilt: np.ndarray
    status: np.ndarray
    specular_reflectance_sd: np.ndarray
    roughness_sd: np.ndarray


@dataclass(frozen=True)
class LobeSamples:
    """The samples of each curve that enter the log-linear fit (SPEC §5.1–5.3).

    ``weight`` (N, J) marks them; ``alpha`` and ``theta_i`` (N or 1, J) are in
    degrees; ``log_value`` (N, J) is ``log Es + log cos θr`` on them (0 elsewhere).
    """

    weight: np.ndarray
    alpha: np.ndarray
    theta_i: np.ndarray
    log_value: np.ndarray
    normal_tilt: np.ndarray
    status: np.ndarray


def select_lobe(specular, incidence, *, saturated, noise_sd, normal_tilt, floor) -> LobeSamples:
    """Choose the samples to fit (SPEC §5 steps 1–3) for flat curves ``(N, J)``.

    1. Possibly saturated: ``Es ≥ max(Es) − noise_sd`` or flagged. Without a
       given tilt, the centre of their light positions fixes ``τ = centre/2``.
    2. Usable: lit, not possibly saturated, ``Es ≥ max(noise_sd, floor·max Es)``
       (``floor=None`` drops that floor) and ``Es > 0``.
    3. Only usable samples inside the maximal contiguous run, around the peak
       of ``Es``, of lit samples that are usable or possibly saturated.
    """
    n_curves, _ = specular.shape
    finite = np.isfinite(specular).all(axis=1)
    values = np.where(finite[:, None], specular, 0.0)
    noise_sd = np.broadcast_to(np.asarray(noise_sd, dtype=float), (n_curves,))
    top = values.max(axis=1)
    maybe_saturated = values >= (top - noise_sd)[:, None]
    if saturated is not None:
        maybe_saturated |= saturated

    if normal_tilt is None:
        normal_tilt = tilt_from_centre(mask_centre(maybe_saturated, incidence))
    else:
        normal_tilt = np.broadcast_to(np.asarray(normal_tilt, dtype=float), (n_curves,))
    tilt = tilt_column(normal_tilt)
    theta_i = incidence_angle(incidence, tilt)
    lit = is_lit(theta_i)

    level = np.zeros(n_curves) if floor is None else np.maximum(noise_sd, floor * top)
    usable = lit & ~maybe_saturated & (values >= level[:, None]) & (values > 0)
    lobe = run_containing(lit & (usable | maybe_saturated), peak_index(values, lit))
    weight = usable & lobe

    with np.errstate(divide="ignore"):
        log_value = np.where(weight, np.log(np.where(weight, values, 1.0)), 0.0) + np.log(cos_deg(normal_tilt))[:, None]
    status = np.full(n_curves, FitStatus.OK, dtype=np.int8)
    status[weight.sum(axis=1) < 3] = FitStatus.TOO_FEW_SAMPLES
    status[top <= 0] = FitStatus.NO_SPECULAR
    status[~finite] = FitStatus.INVALID_INPUT
    return LobeSamples(weight, half_angle(incidence, tilt), theta_i, log_value, np.asarray(normal_tilt, float), status)


def fit_lobe(log_value, alpha, weight, status):
    """Step 4 of SPEC §5: ``log Es + log cos θr = log Rs − α²/σ²`` by linear
    least squares in ``(log Rs, 1/σ²)``.

    Returns ``Rs``, ``σ`` (degrees), the SSD of the fit, the updated status and
    the standard errors of Rs and σ from the regression's covariance
    (``s² = SSD/(k − 2)``; ``sd(Rs) = Rs·sd(b0)``, ``sd(σ) = σ³/2·sd(b1)``);
    fewer than three samples or a non-negative slope fail with NaN parameters.
    """
    b0, b1, ssd, count = line_fit(alpha**2, log_value, weight)
    status = status.copy()
    ok = status == FitStatus.OK
    status[ok & ((count < 3) | np.isnan(b1))] = FitStatus.TOO_FEW_SAMPLES
    status[(status == FitStatus.OK) & ~(b1 < 0)] = FitStatus.NONNEGATIVE_SLOPE
    good = status == FitStatus.OK
    with np.errstate(invalid="ignore", over="ignore"):
        rs = np.where(good, np.exp(b0), np.nan)
        sigma = np.where(good, np.sqrt(-1.0 / np.where(good, b1, -1.0)), np.nan)
    rs_sd, sigma_sd = _lobe_errors(alpha**2, weight, ssd, count, rs, sigma)
    return rs, sigma, np.where(good, ssd, np.nan), status, rs_sd, sigma_sd


def _lobe_errors(x, weight, ssd, count, rs, sigma):
    """Standard errors of Rs and σ from the covariance of the line fit in ``x = α²``."""
    w = weight.astype(float)
    x = np.broadcast_to(x, w.shape)
    safe = np.maximum(count, 1.0)
    x_mean = (w * x).sum(axis=1) / safe
    sxx = (w * (x - x_mean[:, None]) ** 2).sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        s2 = np.where(count > 2, ssd / np.maximum(count - 2, 1), np.nan)
        var_b1 = s2 / sxx
        var_b0 = s2 * (1.0 / safe + x_mean**2 / sxx)
    return rs * np.sqrt(var_b0), 0.5 * sigma**3 * np.sqrt(var_b1)


def fit_specular_curves(
    specular, incidence, *, saturated=None, noise_sd=0.0, normal_tilt=None, fresnel=None, floor=0.01
):
    """The NumPy reference of :func:`dichroma.fit_specular` for ``method="li2007"`` on flat curves ``(N, J)``.

    ``fresnel`` is ``None`` (F = 1), a known ``n`` broadcastable to ``(N,)``, or
    ``"estimate"`` for the grid of SPEC §6.
    """
    samples = select_lobe(
        specular, incidence, saturated=saturated, noise_sd=noise_sd, normal_tilt=normal_tilt, floor=floor
    )
    n_curves = specular.shape[0]
    estimated = np.full(n_curves, np.nan)
    interval = np.full((n_curves, 2), np.nan)
    log_value = samples.log_value
    if fresnel is not None:
        if isinstance(fresnel, str):
            estimated, interval = estimate_refractive_index(samples)
            index = estimated
        else:
            index = np.broadcast_to(np.asarray(fresnel, dtype=float), (n_curves,))
        with np.errstate(invalid="ignore", divide="ignore"):
            log_f = np.log(fresnel_reflectance(index[:, None], samples.theta_i))
        log_value = np.where(samples.weight, log_value - np.nan_to_num(log_f), 0.0)
    rs, sigma, _, status, rs_sd, sigma_sd = fit_lobe(log_value, samples.alpha, samples.weight, samples.status)
    failed = status != FitStatus.OK
    estimated[failed] = np.nan
    interval[failed] = np.nan
    return SpecularResult(rs, sigma, estimated, interval, samples.normal_tilt, status, rs_sd, sigma_sd)
