"""What :func:`dichroma.fit` returns: :class:`FitResult`, which of its fields are per band, and
the li2007 estimate laid out as one."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..li2007 import pipeline
from ..models.reflection import MODEL_CODES
from ..status import FitStatus

#: The fields of :class:`FitResult` per band (with ``joint=True``, a last axis of bands).
_PER_BAND = (
    "diffuse_reflectance",
    "diffuse_reflectance_sd",
    "rmse",
    "specular_reflectance_band",
    "specular_reflectance_band_sd",
    "band_status",
)


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`. Per-curve arrays have the curves' leading shape;
    with ``joint=True`` the diffuse ones have a last axis of bands and the
    specular ones the shape of the points.

    ``*_sd`` are standard errors from the information matrix of the fit, times
    ``max(1, √(chi2/dof))`` where the noise is given (SPEC §11);
    ``refractive_index_interval`` and ``specular_reflectance_interval`` (..., 2) are the
    95 % intervals of ``n`` and ``Rs``, low and high: profile-likelihood intervals for the
    nonlinear and censored fits (SPEC §11), li2007's grid profile for ``n`` (SPEC §6).
    ``beckmann_m`` is NaN under the Torrance–Sparrow model, ``refractive_index`` NaN where
    it is not estimated. ``rmse`` is the residual over the lit,
    unsaturated samples, per curve. ``chi2`` and ``dof`` (SPEC §11) are the nonlinear
    and censored fits' χ² against the noise (given, or measured by a censored fit;
    NaN where unknown), each censored sample contributing ``−2 ln P(value ≥ ceiling)``,
    and the samples used minus the free parameters; NaN for li2007.

    ``status`` is per curve, or per point with ``joint=True``; ``band_status`` is per
    band (the diffuse fields' shape): the curve's status, or with ``joint=True`` the
    point's status in the bands it was fitted on and ``INVALID_INPUT`` in a band left
    out of its fit (a sample NaN, ±inf or beyond ±1e30), whose per-band fields are NaN.
    """

    diffuse_reflectance: np.ndarray
    diffuse_reflectance_sd: np.ndarray
    specular_reflectance: np.ndarray
    specular_reflectance_sd: np.ndarray
    roughness: np.ndarray
    roughness_sd: np.ndarray
    beckmann_m: np.ndarray
    beckmann_m_sd: np.ndarray
    refractive_index: np.ndarray
    refractive_index_sd: np.ndarray
    refractive_index_interval: np.ndarray
    specular_reflectance_interval: np.ndarray
    specular_reflectance_band: np.ndarray
    specular_reflectance_band_sd: np.ndarray
    specular_reflectance_2: np.ndarray
    specular_reflectance_2_sd: np.ndarray
    roughness_2: np.ndarray
    roughness_2_sd: np.ndarray
    normal_tilt: np.ndarray
    normal_tilt_sd: np.ndarray
    model: np.ndarray
    status: np.ndarray
    band_status: np.ndarray
    iterations: np.ndarray
    rmse: np.ndarray
    chi2: np.ndarray
    dof: np.ndarray


def _li2007_outputs(start, values, incidence, saturated, known_n):
    spec = start["specular"]
    n_curves = values.shape[0] * values.shape[1]
    index = spec.refractive_index if known_n is None else known_n.reshape(-1)
    if "rmse" in start:  # the compiled kernel computed it
        rmse = start["rmse"]
    else:
        rmse = pipeline.li2007_rmse(
            values.reshape(n_curves, -1), incidence, saturated.reshape(n_curves, -1), start, index
        )
    nan = np.full(n_curves, np.nan)
    # an Rd of one sample (all others saturated or removed) has no standard error: not OK
    rd, rd_sd = start["diffuse_reflectance"], start["diffuse_reflectance_sd"]
    lone = (start["status"] == FitStatus.OK) & np.isfinite(rd) & ~np.isfinite(rd_sd)
    status = np.where(lone, FitStatus.TOO_FEW_SAMPLES, start["status"]).astype(start["status"].dtype)
    return dict(
        diffuse_reflectance=start["diffuse_reflectance"][:, None],
        diffuse_reflectance_sd=start["diffuse_reflectance_sd"][:, None],
        specular_reflectance=spec.specular_reflectance,
        specular_reflectance_sd=spec.specular_reflectance_sd,
        roughness=spec.roughness,
        roughness_sd=spec.roughness_sd,
        beckmann_m=nan,
        beckmann_m_sd=nan,
        refractive_index=spec.refractive_index,
        refractive_index_sd=nan,
        refractive_index_interval=spec.refractive_index_interval,
        specular_reflectance_interval=np.full((n_curves, 2), np.nan),
        specular_reflectance_band=spec.specular_reflectance[:, None],
        specular_reflectance_band_sd=spec.specular_reflectance_sd[:, None],
        specular_reflectance_2=nan,
        specular_reflectance_2_sd=nan,
        roughness_2=nan,
        roughness_2_sd=nan,
        normal_tilt=spec.normal_tilt,
        normal_tilt_sd=nan,
        model=np.full(n_curves, MODEL_CODES["torrance-sparrow"], np.int8),
        status=status,
        iterations=start["iterations"],
        rmse=rmse[:, None],
        chi2=nan,
        dof=nan,
    )
