"""Cramér–Rao bounds: the smallest standard errors any unbiased estimator can
reach on curves of known parameters, from the Fisher information.

Under Gaussian noise of SD ``s`` a sample of mean ``μ`` carries the
information ``∇μ ∇μᵀ / s²``. A fit that drops saturated samples keeps that of
the samples whose clean value is below the ceiling; a censored fit keeps, for
every sample, the information of a value clipped at the ceiling
(:func:`dichroma.fitting.likelihood.expected_information_weight`). The bound is the
inverse of the summed information, nuisance parameters (``Rd`` per band)
included.
"""

from __future__ import annotations

import numpy as np

from ..models.geometry import cos_deg, half_angle, incidence_angle, is_lit, microfacet_incidence, view_angle
from ..models.lobes import MicrofacetLobe, TorranceSparrowLobe
from .likelihood import expected_information_weight
from .optimize import inverse_information, normal_blocks


def cramer_rao(
    incidence,
    *,
    rd,
    rs,
    sigma,
    noise_sd,
    ceiling=None,
    n=None,
    normal_tilt=0.0,
    model="torrance-sparrow",
    censored=True,
    diffuse=True,
):
    """Cramér–Rao standard errors for one point of ``B`` bands sharing its lobe.

    Parameters
    ----------
    incidence : array_like (J,)
        Light positions θL, degrees.
    rd : array_like (B,)
        Diffuse reflectance per band (ignored without ``diffuse``).
    rs, sigma : float
        Shared Rs and σ (degrees); under ``"microfacet"`` ``m = radians(σ)``, ``rs`` unused.
    noise_sd : float or array_like (B,)
        Gaussian noise SD per band.
    ceiling : None, float or array_like (B,)
        Saturation ceiling per band; ``None`` for none.
    n : float, optional
        Refractive index: a known F(n, θi) under Torrance–Sparrow, the fitted n
        under ``"microfacet"``.
    censored : bool
        Information of the censored likelihood; ``False``: only the samples whose
        clean value is below the ceiling (a fit that drops saturated samples).

    Returns
    -------
    dict
        ``diffuse_reflectance`` (B,), and ``specular_reflectance`` and ``roughness``
        (Torrance–Sparrow) or ``beckmann_m``, ``roughness`` and ``refractive_index``
        (microfacet): standard errors.
    """
    from ..errors import InputError
    from ..validation import check_choice

    check_choice("model", model, ("torrance-sparrow", "microfacet"))
    if model == "microfacet" and n is None:
        raise InputError("the microfacet bound needs the refractive index n")
    if not sigma > 0 or (model == "torrance-sparrow" and not rs > 0):
        raise InputError(f"the bound needs a lobe: rs and sigma must be positive, got rs={rs}, sigma={sigma}")
    if not (np.asarray(noise_sd, dtype=float) > 0).all():
        raise InputError("the bound needs a positive noise_sd")
    incidence = np.asarray(incidence, dtype=float)
    rd = np.atleast_1d(np.asarray(rd, dtype=float))
    bands = rd.size
    t = np.asarray(normal_tilt, dtype=float).reshape(1, 1, 1)
    theta_i = incidence_angle(incidence, t)
    lit = is_lit(theta_i)
    theta_r = view_angle(incidence, t)
    if model == "torrance-sparrow":
        factor = np.where(lit, 1.0 / cos_deg(theta_r), 0.0)
        if n is not None:
            from ..models.reflection import fresnel

            factor = factor * fresnel(n, theta_i)
        lobe = TorranceSparrowLobe(half_angle(incidence, t), factor)
        theta = np.log([[rs, sigma]])
    else:
        lobe = MicrofacetLobe(half_angle(incidence, t), microfacet_incidence(incidence) + 0 * t, theta_i, theta_r, lit)
        theta = np.log([[np.radians(sigma), n - 1.0]])
    shared, jac = lobe(theta, np.array([0]))
    basis = np.where(lit, cos_deg(theta_i), 0.0)[:, 0, :] if diffuse else None
    mu = shared + (rd[None, :, None] * basis[:, None, :] if diffuse else 0.0)
    mu = np.broadcast_to(mu, (1, bands, incidence.size))
    s = np.broadcast_to(np.asarray(noise_sd, dtype=float), (bands,))[None, :, None]
    limit = (
        np.full((bands,), np.inf) if ceiling is None else np.broadcast_to(np.asarray(ceiling, dtype=float), (bands,))
    )
    limit = limit[None, :, None]
    if censored:
        weight = expected_information_weight(mu, limit, s)
    else:
        weight = (mu < limit).astype(float)
    weight = np.where(lit, weight, 0.0) / s**2
    _, _, d, c, a = normal_blocks(np.zeros_like(weight), weight, jac, basis)
    var_lin, cov = inverse_information(d, c, a)
    sd_log = np.sqrt(np.diag(cov[0]))
    out = {"diffuse_reflectance": np.sqrt(var_lin[0]) if diffuse else np.zeros(bands)}
    p0, p1 = np.exp(theta[0])
    if model == "torrance-sparrow":
        out.update(specular_reflectance=p0 * sd_log[0], roughness=p1 * sd_log[1])
    else:
        out.update(beckmann_m=p0 * sd_log[0], roughness=np.degrees(p0 * sd_log[0]), refractive_index=p1 * sd_log[1])
    return out
