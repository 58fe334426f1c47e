"""Reflection models (SPEC §2; dissertation Eq. 2.7–2.9 and 5.1).

Pure functions of angles in degrees. They broadcast like NumPy ufuncs.
"""

from __future__ import annotations

import numpy as np

from .. import status
from ..errors import InputError
from .geometry import cos_deg, half_angle, incidence_angle, is_lit, microfacet_incidence, view_angle


def lambert(theta_i, rd):
    """Lambertian reflection ``Ed = Rd · max(cos θi, 0)``.

    Parameters
    ----------
    theta_i : array_like
        Incidence angle θi in degrees; ``|θi| ≥ 90°`` is unlit and gives 0.
    rd : array_like
        Diffuse reflectance Rd.
    """
    theta_i = np.asarray(theta_i, dtype=float)
    return np.where(is_lit(theta_i), np.asarray(rd, dtype=float) * cos_deg(theta_i), 0.0)


def fresnel(n, theta_deg, k=0.0):
    """Unpolarised Fresnel reflectance, Eq. 2.8 (SPEC §2).

    Parameters
    ----------
    n : array_like
        Real part of the refractive index of the medium (relative to air).
    theta_deg : array_like
        Angle of incidence in degrees, ``0 ≤ |θ| ≤ 90``.
    k : array_like, optional
        Absorption (imaginary part); the index is ``n − i·k``. 0 for dielectrics.

    Returns
    -------
    ndarray
        ``F`` in [0, 1]; ``F(n, 0) = ((n − 1)/(n + 1))²`` for dielectrics, ``F → 1``
        at grazing incidence.

    Notes
    -----
    With ``c = cos θ`` and ``g = sqrt(η² + c² − 1)``, ``η = n − i·k``,

    .. math:: F = \\tfrac12 \\left|\\frac{g-c}{g+c}\\right|^2
              \\left[1 + \\left|\\frac{c(g+c)-1}{c(g-c)+1}\\right|^2\\right]

    The two terms are the s- and p-polarised reflectances; for complex ``η`` the
    squares become squared moduli. ``g`` is the principal square root, so
    ``η < 1`` (total internal reflection) gives ``F = 1`` beyond the critical angle.
    """
    return fresnel_cos(n, np.abs(cos_deg(theta_deg)), k)


def fresnel_cos(n, cos_theta, k=0.0):
    """:func:`fresnel` from ``|cos θ|`` instead of the angle (for callers that
    evaluate many indices at fixed angles)."""
    n, k = np.asarray(n, dtype=float), np.asarray(k, dtype=float)
    if not k.any() and ((n >= 1) | np.isnan(n)).all():  # dielectric without total internal reflection: g is real
        eta = n
    else:
        eta, cos_theta = n - 1j * k, np.asarray(cos_theta).astype(complex)
    g = np.sqrt(eta**2 + cos_theta**2 - 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):  # a NaN index gives NaN, quietly
        r_s2 = np.abs((g - cos_theta) / (g + cos_theta)) ** 2
        ratio2 = np.abs((cos_theta * (g + cos_theta) - 1.0) / (cos_theta * (g - cos_theta) + 1.0)) ** 2
    return 0.5 * r_s2 * (1.0 + ratio2)


def torrance_sparrow(alpha, rs, sigma, theta_r=0.0, fresnel_term=1.0, geometric=1.0):
    """Torrance–Sparrow specular reflection, Eq. 2.7 (SPEC §2).

    ``Es = Rs · F · G · exp(−(α/σ)²) / cos θr``

    Parameters
    ----------
    alpha : array_like
        Angle between the normal and the half-vector, degrees.
    rs : array_like
        Specular reflectance Rs.
    sigma : array_like
        Roughness σ in degrees (the unit of α).
    theta_r : array_like, optional
        View angle θr in degrees.
    fresnel_term, geometric : array_like, optional
        ``F`` and ``G``; 1 in the dissertation's "constant Fresnel" methods.
    """
    alpha = np.asarray(alpha, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    lobe = np.exp(-((alpha / sigma) ** 2))
    return np.asarray(rs, dtype=float) * fresnel_term * geometric * lobe / cos_deg(theta_r)


def dichromatic(light, rd, rs, sigma, normal_tilt=0.0, n=None):
    """Dichromatic reflection ``E = Ed + Es`` over light positions (Eq. 5.1).

    Parameters
    ----------
    light : array_like, shape (J,)
        Light positions θL in degrees.
    rd, rs, sigma : array_like
        Diffuse reflectance, specular reflectance and roughness (degrees),
        broadcastable against each other; a trailing axis is added for ``J``.
    normal_tilt : array_like, optional
        Tilt τ of the normal in degrees, broadcastable like ``rd``.
    n : array_like or None
        Refractive index; ``None`` means ``F = 1`` (the dissertation's
        constant Fresnel), otherwise ``F(n, θi)`` at the macro incidence angle
        (Sec. 6.2). Unlit samples (``|θi| ≥ 90°``) get neither component.

    Returns
    -------
    ndarray, shape (..., J)
    """
    light = np.asarray(light, dtype=float)
    col = lambda a: np.asarray(a, dtype=float)[..., np.newaxis]  # noqa: E731
    tilt = col(normal_tilt)
    theta_i = incidence_angle(light, tilt)
    fresnel_term = 1.0 if n is None else fresnel(col(n), theta_i)
    specular = torrance_sparrow(half_angle(light, tilt), col(rs), col(sigma), view_angle(light, tilt), fresnel_term)
    return lambert(theta_i, col(rd)) + np.where(is_lit(theta_i), specular, 0.0)


def beckmann(alpha, m):
    """Normalised Beckmann distribution of microfacet normals.

    ``D(α) = exp(−tan²α / m²) / (π m² cos⁴α)``, with ``α`` the angle between the
    macro normal and the half-vector (degrees) and ``m`` the RMS slope of the
    facets. ``∫ D cos α dω = 1`` over the hemisphere of facet normals.
    """
    a = np.radians(np.asarray(alpha, dtype=float))
    return beckmann_tan(np.tan(a) ** 2, np.cos(a) ** 4, m)


def beckmann_tan(tan2_alpha, cos4_alpha, m):
    """:func:`beckmann` from ``tan²α`` and ``cos⁴α``."""
    m = np.asarray(m, dtype=float)
    return np.exp(-tan2_alpha / m**2) / (np.pi * m**2 * cos4_alpha)


def smith_g1(theta, m):
    """Smith masking (or shadowing) of one direction for Beckmann facets.

    ``G1 = 1 / (1 + Λ(a))`` with ``a = 1/(m·|tan θ|)`` and
    ``Λ(a) = (erf(a) − 1)/2 + exp(−a²)/(2a√π)`` (Walter et al. 2007, Eq. 27 and
    the exact Beckmann Λ). 1 along the normal, 0 at grazing (|θ| ≥ 90°).
    """
    theta = np.asarray(theta, dtype=float)
    g1 = smith_g1_tan(np.abs(np.tan(np.radians(theta))), m)
    return np.where(np.abs(theta) < 90.0, g1, 0.0)


def smith_g1_tan(tan_theta, m):
    """:func:`smith_g1` from ``|tan θ|`` (for directions with light, ``|θ| < 90°``)."""
    from scipy.special import erfc

    m = np.asarray(m, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = 1.0 / (m * tan_theta)
        lam = -0.5 * erfc(a) + np.exp(-(a**2)) / (2.0 * a * np.sqrt(np.pi))
        g1 = np.where(np.isinf(a), 1.0, 1.0 / (1.0 + lam))
    return np.nan_to_num(g1, nan=0.0)


def ggx(alpha_deg, a):
    """Normalised GGX (Trowbridge–Reitz) distribution of microfacet normals.

    ``D(α) = a² / (π cos⁴α (a² + tan²α)²)`` (Walter, Marschner, Li, Torrance 2007,
    "Microfacet models for refraction through rough surfaces", EGSR, Eq. 33), with
    ``α`` the angle between the macro normal and the half-vector (degrees) and ``a``
    the width of the distribution. ``∫ D cos α dω = 1`` over the hemisphere of facet
    normals. Its tails fall as ``tan⁻⁴α``, far slower than :func:`beckmann`'s.
    """
    r = np.radians(np.asarray(alpha_deg, dtype=float))
    return ggx_tan(np.tan(r) ** 2, np.cos(r) ** 4, a)


def ggx_tan(tan2_alpha, cos4_alpha, a):
    """:func:`ggx` from ``tan²α`` and ``cos⁴α``."""
    a2 = np.asarray(a, dtype=float) ** 2
    return a2 / (np.pi * cos4_alpha * (a2 + tan2_alpha) ** 2)


def ggx_g1(theta_deg, a):
    """Smith masking (or shadowing) of one direction for GGX facets.

    ``G1 = 2 / (1 + √(1 + a² tan²θ))`` (Walter et al. 2007, Eq. 34; the same as
    ``1 / (1 + Λ)`` with ``Λ = (√(1 + a² tan²θ) − 1)/2``). 1 along the normal, 0 at
    grazing (|θ| ≥ 90°).
    """
    theta = np.asarray(theta_deg, dtype=float)
    g1 = ggx_g1_tan(np.abs(np.tan(np.radians(theta))), a)
    return np.where(np.abs(theta) < 90.0, g1, 0.0)


def ggx_g1_tan(tan_theta, a):
    """:func:`ggx_g1` from ``tan θ`` (for directions with light, ``|θ| < 90°``).

    Finite for every ``tan θ``: 1 at 0, 0 at ±inf (``hypot`` does not overflow).
    """
    return 2.0 / (1.0 + np.hypot(1.0, np.asarray(a, dtype=float) * tan_theta))


#: The microfacet distributions by name: ``(D(α, width), G1(θ, width))``, angles in degrees.
DISTRIBUTIONS = {"beckmann": (beckmann, smith_g1), "ggx": (ggx, ggx_g1)}


def microfacet(light, m, n, normal_tilt=0.0, scale=1.0, distribution="beckmann"):
    """Physically normalised microfacet specular reflection in calibrated units.

    ``Es = scale · π · F(n, θd) · D(α) · G1(θi) · G1(θr) / (4 cos θr)``, the
    Cook–Torrance BRDF ``F·D·G / (4 cos θi cos θr)`` times ``π cos θi``, so that a
    perfect white Lambertian lit along its normal reads 1 (SPEC §0). ``D`` and
    ``G1`` are those of ``distribution`` (:data:`DISTRIBUTIONS`): :func:`beckmann`
    with :func:`smith_g1`, or :func:`ggx` with :func:`ggx_g1` (Walter et al. 2007),
    ``G`` their separable Smith product; ``F`` the Fresnel reflectance of SPEC §2 at
    the microfacet incidence θd = θL/2. ``scale`` is 1 for the physical model; unlit
    samples give 0.

    Parameters
    ----------
    light : array_like, shape (J,)
        Light positions θL in degrees.
    m, n, normal_tilt, scale : array_like
        Width of the distribution (Beckmann: the RMS facet slope; GGX: its ``a``),
        refractive index, tilt τ (degrees) and a factor, each broadcastable against
        the others; a trailing axis is added for ``J``.
    distribution : {"beckmann", "ggx"}
        The distribution of facet normals.
    """
    try:
        d, g1 = DISTRIBUTIONS[distribution]
    except (KeyError, TypeError):
        raise InputError(f"distribution={distribution!r}: expected one of {', '.join(DISTRIBUTIONS)}") from None
    light = np.asarray(light, dtype=float)
    col = lambda a: np.asarray(a, dtype=float)[..., np.newaxis]  # noqa: E731
    tilt = col(normal_tilt)
    theta_i = incidence_angle(light, tilt)
    theta_r = view_angle(light, tilt)
    value = (
        np.pi
        * fresnel(col(n), microfacet_incidence(light))
        * d(half_angle(light, tilt), col(m))
        * g1(theta_i, col(m))
        * g1(theta_r, col(m))
        / (4.0 * cos_deg(theta_r))
    )
    return np.where(is_lit(theta_i), col(scale) * value, 0.0)


#: The microfacet models of :func:`reproduce` and the distribution of each.
MODEL_DISTRIBUTION = {"microfacet": "beckmann", "ggx": "ggx"}
#: The reflection models of the fits and their codes in a parameters file: :data:`dichroma.status.MODEL_CODES`.
MODEL_CODES = status.MODEL_CODES


def reproduce(
    light,
    rd,
    rs,
    sigma,
    *,
    n=None,
    model="torrance-sparrow",
    normal_tilt=0.0,
    specular_tilt=None,
    rs2=None,
    sigma2=None,
):
    """The reflection a fitted point reproduces over light positions: ``Rd cos θi`` plus
    the specular lobe of ``model`` (SPEC §2). The one reproduction of a fitted model,
    used by the fits' RMSE, the renderer and the figures.

    Parameters
    ----------
    light : array_like, shape (J,)
        Light positions θL in degrees.
    rd, rs, sigma : array_like
        Diffuse reflectance, specular reflectance and roughness σ (degrees), as a
        parameters file holds them; a trailing axis is added for ``J``.
    n : array_like or None
        Refractive index. Torrance–Sparrow: ``F(n, θi)``, with ``F = 1`` where ``n`` is
        None or NaN (the constant-Fresnel fits). Microfacet and GGX: the index of the lobe.
    model : {"torrance-sparrow", "microfacet", "ggx", "lambert"} or array_like of codes
        A name, or per point the codes of :data:`MODEL_CODES` (shaped as ``rd``'s leading
        axes; a negative code reproduces the diffuse term alone).
        ``"torrance-sparrow"``: ``Rs·F·exp(−(α/σ)²)/cos θr``. ``"microfacet"``:
        :func:`microfacet` with ``m = radians(σ)``; its magnitude is ``F(n, θd)`` itself,
        so ``rs`` (which reports ``F(n, 0°)``) only marks a point as glossy. ``"ggx"``:
        the same with the GGX distribution, ``a = radians(σ)`` (:data:`MODEL_DISTRIBUTION`).
        ``"lambert"``: the diffuse term alone, no lobe. ``"coloured"`` (a joint fit's
        Torrance–Sparrow lobe with ``Rs`` per band) is reproduced as ``"torrance-sparrow"``
        with each band's ``rs``. ``"two-lobe"``: the Torrance–Sparrow lobe of ``rs``, ``sigma``
        plus that of ``rs2``, ``sigma2`` (a second lobe is added only where both are finite).
    normal_tilt : array_like
        τ of the diffuse term (degrees).
    specular_tilt : array_like, optional
        τ of the lobe where the fit used another (li2007 centres its lobe on its own
        peak, SPEC §5.1); default ``normal_tilt``.

    Returns
    -------
    ndarray, shape (..., J)
        NaN where ``rd`` is NaN. A point without a lobe (``rs`` or ``sigma`` not finite,
        or for the microfacet models ``n``) gets its diffuse term alone: a matte point.
        Each term is 0 where the light does not light the point (``|θi| ≥ 90°`` for its tilt).
    """
    if not isinstance(model, str):  # a model per point: each reproduced where it was fitted
        codes = np.asarray(model)[..., np.newaxis]
        out = reproduce(light, rd, rs, sigma, n=n, model="lambert", normal_tilt=normal_tilt)
        for name, code in MODEL_CODES.items():
            if name != "lambert" and (codes == code).any():
                one = reproduce(
                    light,
                    rd,
                    rs,
                    sigma,
                    n=n,
                    model=name,
                    normal_tilt=normal_tilt,
                    specular_tilt=specular_tilt,
                    rs2=rs2,
                    sigma2=sigma2,
                )
                out = np.where(codes == code, one, out)
        return out
    light = np.asarray(light, dtype=float)
    col = lambda a: np.asarray(a, dtype=float)[..., np.newaxis]  # noqa: E731
    tilt = col(normal_tilt)
    s_tilt = tilt if specular_tilt is None else col(specular_tilt)
    s_theta_i = incidence_angle(light, s_tilt)
    with np.errstate(invalid="ignore", over="ignore", divide="ignore"):
        if model == "lambert":
            lobe, glossy = 0.0, False
        elif model in MODEL_DISTRIBUTION:
            lobe = microfacet(
                light,
                np.radians(col(sigma))[..., 0],
                col(n)[..., 0],
                normal_tilt=s_tilt[..., 0],
                distribution=MODEL_DISTRIBUTION[model],
            )
            glossy = np.isfinite(col(rs)) & np.isfinite(col(n))
        else:
            index = None if n is None else col(n)
            f = (
                1.0
                if index is None
                else np.where(np.isnan(index), 1.0, fresnel(np.nan_to_num(index, nan=1.5), s_theta_i))
            )
            lobe = torrance_sparrow(half_angle(light, s_tilt), col(rs), col(sigma), view_angle(light, s_tilt), f)
            glossy = np.isfinite(col(rs)) & np.isfinite(col(sigma))
    lobe = np.where(glossy & is_lit(s_theta_i) & np.isfinite(lobe), lobe, 0.0)
    if model == "two-lobe" and rs2 is not None and sigma2 is not None:
        lobe = lobe + reproduce(light, 0.0, rs2, sigma2, n=n, normal_tilt=s_tilt[..., 0])
    return lambert(incidence_angle(light, tilt), col(rd)) + lobe
