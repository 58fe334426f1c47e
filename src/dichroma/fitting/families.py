"""The reflection models of the full-curve fits (SPEC §2, §10, §11), each as the fits
see it: its lobe over the scan's geometry, the start and box of its parameters, the
restarts a difficult curve gets, and the estimates its fitted parameters stand for.
:mod:`dichroma.fitting.nonlinear` runs the fit the same way for every one of them.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..kernels import lobes as compiled_lobes
from ..models.geometry import cos_deg, half_angle, incidence_angle, is_lit, per_tilt
from ..models.lobes import ColouredLobe, MicrofacetLobe, NoLobe, TorranceSparrowLobe, TwoLobes, scan_geometry
from ..models.reflection import MODEL_DISTRIBUTION
from ..models.reflection import fresnel as fresnel_reflectance
from .starts import RS_FLOOR, better_start

#: Box of the nonlinear parameters: σ in degrees, m (RMS slope), n.
SIGMA_RANGE = (0.05, 90.0)
M_RANGE = (1e-3, 1.5)
INDEX_RANGE = (1.001, 5.0)
#: Starting σ where the li2007 fit gives none, and the σ of the restarts (degrees).
SIGMA_START = 10.0
RESTART_SIGMAS = (3.0, 8.0, 20.0, 40.0)
#: The models ``model="auto"`` chooses among, by BIC (their codes in a parameters file:
#: :data:`dichroma.models.reflection.MODEL_CODES`); ``coloured`` only in joint fits.
AUTO_MODELS = ("lambert", "torrance-sparrow", "two-lobe", "microfacet", "ggx", "coloured")
#: The parameter (column of θ) whose profile interval each model reports: log Rs, or log(n − 1).
PROFILED = {"torrance-sparrow": 0, "two-lobe": 0, "microfacet": 1, "ggx": 1}
#: Each model's lobe in the compiled engine (:mod:`dichroma.kernels.lobes`).
ENGINE_KIND = {
    "lambert": compiled_lobes.NONE,
    "torrance-sparrow": compiled_lobes.TORRANCE_SPARROW,
    "two-lobe": compiled_lobes.TWO_LOBES,
    "coloured": compiled_lobes.COLOURED,
    "microfacet": compiled_lobes.BECKMANN,
    "ggx": compiled_lobes.GGX,
}
#: Models whose magnitude is free with a known index (the microfacet ones estimate n themselves).
KNOWN_N_MODELS = ("lambert", "torrance-sparrow", "two-lobe", "coloured")


def lobe_at(model, incidence, tilt, rows, known_n, bands):
    """The lobe of ``model`` for the points ``rows`` of ``bands`` bands at tilts ``tilt``
    (n, 1, 1), degrees."""
    if model == "lambert":
        return NoLobe(len(incidence))
    if model in ("torrance-sparrow", "coloured", "two-lobe"):  # the angles of the scan these lobes need
        taus, which = per_tilt(tilt)  # computed once per distinct tilt, not gathered
        t = taus[:, None, None]
        theta_i = incidence_angle(incidence, t)
        alpha = half_angle(incidence, t)
        factor, factor_which = np.where(is_lit(theta_i), 1.0 / cos_deg(-t), 0.0), which  # θr = −τ
        if known_n is not None:  # a factor per point
            factor = factor[which] * fresnel_reflectance(known_n[rows][:, :, None], theta_i[which])
            factor_which = None
        if model == "coloured":
            return ColouredLobe(alpha, factor, bands, which, factor_which)
        kind = TwoLobes if model == "two-lobe" else TorranceSparrowLobe
        return kind(alpha, factor, which, factor_which)
    g = scan_geometry(incidence, tilt)
    return MicrofacetLobe(g["alpha"], g["theta_d"], g["theta_i"], g["theta_r"], g["lit"], MODEL_DISTRIBUTION[model])


def start_and_box(model, values, use, saturated, noise_sd, basis, lobe, tilt, spec, rd0, rs0, sigma0, scale):
    """Start ``(Rd, θ)`` and the box ``lower``, ``upper`` of ``θ`` of ``model``'s lobe for
    points (N, B, J), from the li2007 start ``rd0``, ``rs0``, ``sigma0`` (a point each)."""
    n_points, bands, _ = values.shape
    if model == "lambert":
        theta0, lower, upper = np.zeros((n_points, 0)), np.zeros((n_points, 0)), np.zeros((n_points, 0))
        if basis is not None:  # the cosine's least-squares level over the unsaturated samples
            free = use & ~saturated
            rd0 = (np.where(free, values, 0.0) * basis[:, None, :]).sum(axis=2) / np.maximum(
                (free * basis[:, None, :] ** 2).sum(axis=2), 1e-300
            )
    elif model == "torrance-sparrow":
        theta0 = np.stack([np.log(rs0), np.log(sigma0)], axis=1)
        rd0, theta0 = better_start(
            values,
            use & ~saturated,
            use & saturated,
            1.0 / np.where(noise_sd > 0, noise_sd, 1.0) ** 2,
            basis,
            lobe,
            tilt,
            rd0,
            theta0,
            scale,
        )
        lower = np.stack([np.log(RS_FLOOR * scale), np.full(n_points, np.log(SIGMA_RANGE[0]))], axis=1)
        upper = np.stack([np.log(1e6 * scale), np.full(n_points, np.log(SIGMA_RANGE[1]))], axis=1)
    elif model == "two-lobe":  # the one-lobe start and a broad, weak second lobe
        theta0 = np.stack([np.log(rs0), np.log(sigma0), np.log(0.05 * rs0), np.log(np.minimum(3.0 * sigma0, 60.0))], 1)
        lower = np.tile(np.stack([np.log(RS_FLOOR * scale), np.full(n_points, np.log(SIGMA_RANGE[0]))], axis=1), 2)
        upper = np.tile(np.stack([np.log(1e6 * scale), np.full(n_points, np.log(SIGMA_RANGE[1]))], axis=1), 2)
    elif model == "coloured":  # each band's li2007 Rs, where it has one
        per_band = spec.specular_reflectance.reshape(n_points, bands)
        rs_bands = np.where(np.isfinite(per_band) & (per_band > 0), per_band, rs0[:, None])
        theta0 = np.column_stack([np.log(rs_bands), np.log(sigma0)])
        lower = np.column_stack([np.tile(np.log(RS_FLOOR * scale)[:, None], bands), np.log(SIGMA_RANGE[0]) + 0 * scale])
        upper = np.column_stack([np.tile(np.log(1e6 * scale)[:, None], bands), np.log(SIGMA_RANGE[1]) + 0 * scale])
    else:
        m0 = np.clip(np.radians(sigma0), *M_RANGE)
        f0 = np.clip(4.0 * m0**2 * rs0, 1e-4, 0.5)
        n0 = (1.0 + np.sqrt(f0)) / (1.0 - np.sqrt(f0))
        theta0 = np.stack([np.log(m0), np.log(np.clip(n0, *INDEX_RANGE) - 1.0)], axis=1)
        lower = np.tile(np.log([M_RANGE[0], INDEX_RANGE[0] - 1.0]), (n_points, 1))
        upper = np.tile(np.log([M_RANGE[1], INDEX_RANGE[1] - 1.0]), (n_points, 1))
    return rd0, theta0, lower, upper


def cosine_tilt(values, incidence, use):
    """τ of a Lambertian curve from its shape: ``E = a cos θL + b sin θL`` fitted by least
    squares over the used samples of every band, ``τ = atan2(b, a)`` (degrees)."""
    light = np.radians(incidence)
    design = np.stack([np.cos(light), np.sin(light)])  # (2, J)
    w = use * (np.abs(incidence) < 60.0)  # samples lit for any plausible tilt
    gram = np.einsum("nbj,pj,qj->npq", w, design, design)
    rhs = np.einsum("nbj,nbj,pj->np", w, values, design)
    ok = np.abs(np.linalg.det(gram)) > 1e-12
    coef = np.linalg.solve(np.where(ok[:, None, None], gram, np.eye(2)), rhs[..., None])[..., 0]
    return np.where(ok, np.degrees(np.arctan2(coef[:, 1], coef[:, 0])), 0.0)


def lobe_outputs(model, theta, sd_theta, interval, n_points, bands):
    """The specular fields of ``model`` from its fitted (log) parameters, their SEs and
    the profile interval (N, 2) of the parameter :data:`PROFILED` names; ``Rs`` also per
    band (``specular_reflectance_band``: the shared value in each band, or a coloured lobe's own)."""
    fields = _point_lobe_outputs(model, theta, sd_theta, interval, n_points, bands)
    nan = np.full(n_points, np.nan)
    second = (np.exp(theta[:, 2]), np.exp(theta[:, 3]), sd_theta[:, 2], sd_theta[:, 3]) if model == "two-lobe" else None
    fields.update(
        specular_reflectance_2=nan if second is None else second[0],
        specular_reflectance_2_sd=nan if second is None else second[0] * second[2],
        roughness_2=nan if second is None else second[1],
        roughness_2_sd=nan if second is None else second[1] * second[3],
    )
    if model == "coloured":
        rs = np.exp(theta[:, :bands])
        fields.update(specular_reflectance_band=rs, specular_reflectance_band_sd=rs * sd_theta[:, :bands])
    else:
        repeat = lambda a: np.repeat(a[:, None], bands, axis=1)  # noqa: E731
        fields.update(
            specular_reflectance_band=repeat(fields["specular_reflectance"]),
            specular_reflectance_band_sd=repeat(fields["specular_reflectance_sd"]),
        )
    return fields


def _point_lobe_outputs(model, theta, sd_theta, interval, n_points, bands):
    """:func:`lobe_outputs` per point; a coloured lobe reports its mean ``Rs`` over the bands."""
    nan = np.full(n_points, np.nan)
    fields = dict(
        specular_reflectance=nan,
        specular_reflectance_sd=nan,
        roughness=nan,
        roughness_sd=nan,
        beckmann_m=nan,
        beckmann_m_sd=nan,
        refractive_index=nan,
        refractive_index_sd=nan,
        refractive_index_interval=np.full((n_points, 2), np.nan),
        specular_reflectance_interval=np.full((n_points, 2), np.nan),
    )
    if model == "lambert":
        return fields
    if model == "coloured":
        rs, sigma = np.exp(theta[:, :bands]), np.exp(theta[:, bands])
        return dict(
            fields,
            specular_reflectance=rs.mean(axis=1),
            specular_reflectance_sd=np.sqrt(((rs * sd_theta[:, :bands]) ** 2).sum(axis=1)) / bands,
            roughness=sigma,
            roughness_sd=sigma * sd_theta[:, bands],
        )
    p0, p1 = np.exp(theta[:, 0]), np.exp(theta[:, 1])
    if model in ("torrance-sparrow", "two-lobe"):
        return dict(
            fields,
            specular_reflectance=p0,
            specular_reflectance_sd=p0 * sd_theta[:, 0],
            roughness=p1,
            roughness_sd=p1 * sd_theta[:, 1],
            specular_reflectance_interval=np.exp(interval),
        )
    m, index = p0, 1.0 + p1
    f0 = fresnel_reflectance(index, 0.0)
    df0 = 4.0 * (index - 1.0) / (index + 1.0) ** 3  # d/dn ((n − 1)/(n + 1))²
    return dict(
        fields,
        specular_reflectance=f0,
        specular_reflectance_sd=np.abs(df0) * p1 * sd_theta[:, 1],
        roughness=np.degrees(m),
        roughness_sd=np.degrees(m * sd_theta[:, 0]),
        beckmann_m=m if model == "microfacet" else nan,
        beckmann_m_sd=m * sd_theta[:, 0] if model == "microfacet" else nan,
        refractive_index=index,
        refractive_index_sd=p1 * sd_theta[:, 1],
        refractive_index_interval=1.0 + np.exp(interval),
        specular_reflectance_interval=fresnel_reflectance(1.0 + np.exp(interval), 0.0),
    )


def narrow_first(sol):
    """A two-lobe solution with its lobes ordered by width, narrow first (they are interchangeable)."""
    swap = sol.theta[:, 3] < sol.theta[:, 1]
    if not swap.any():
        return sol
    order = np.arange(sol.theta.shape[1])
    order[:4] = [2, 3, 0, 1]
    theta = np.where(swap[:, None], sol.theta[:, order], sol.theta)
    cov = np.where(swap[:, None, None], sol.cov_theta[:, order][:, :, order], sol.cov_theta)
    return replace(sol, theta=theta, cov_theta=cov)


def restarts_of(model, theta0):
    """Other starts for points whose first fit ends on a bound or unconverged:
    narrow to broad lobes, of the first start's magnitude (or n = 1.5); none without a lobe."""
    if model == "lambert":
        return []
    starts = []
    for sigma in RESTART_SIGMAS:
        start = theta0.copy()
        if model in ("torrance-sparrow", "coloured"):  # σ is the last of their parameters
            start[:, -1] = np.log(sigma)
        elif model == "two-lobe":  # the second lobe's width
            start[:, 3] = np.log(sigma)
        else:
            start[:, 0], start[:, 1] = np.log(np.radians(sigma)), np.log(0.5)
        starts.append(start)
    return starts
