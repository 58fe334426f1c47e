"""The lobes of the full-curve fits for compiled loops, with analytic derivatives: the
twins of :mod:`dichroma.models.lobes` (``θ`` in the same internal parameters, a free tilt
last, in units of :data:`TILT_UNIT` degrees).

A lobe at sample ``j`` of band ``b`` is ``S = f[b, j] · r[b] · v[j](θ)``: ``f`` the
geometry's factor (``F(n, θi)/cos θr`` on lit samples for the Torrance–Sparrow family,
``π/(4 cos θr)`` for the microfacet ones; 0 unlit), ``r`` a band's own magnitude (1, or
``Rs_b`` of the coloured lobe) and ``v`` the shape. :func:`set_geometry` fills the
sample-wise angles of one point at one tilt, :func:`prepare` the constants of one
parameter vector, and :func:`shapes` the values ``v`` and their derivatives.
"""

from __future__ import annotations

import math

from numba import njit

from . import vecmath
from .nll import erfcx

#: Lobe codes of the compiled fits (:data:`dichroma.fitting.families.ENGINE_KIND`).
NONE, TORRANCE_SPARROW, TWO_LOBES, COLOURED, BECKMANN, GGX = 0, 1, 2, 3, 4, 5
#: Degrees per unit of a free tilt parameter (:data:`dichroma.models.lobes.TILT_UNIT`).
TILT_UNIT = 5.0
#: Rows of :func:`set_geometry`'s array: the diffuse basis ``cos θi`` (lit) and its
#: derivative in τ; ``α²`` (degrees²); ``tan²α``, ``cos⁴α``, ``d ln cos⁴α``; ``|tan θi|``
#: (lit); ``|cos θd|``; ``|tan θr|`` (the same at every sample); each ``D…`` its τ-derivative.
#: Then the light's own angles, the same at every tilt (:func:`light_angles`): ``sin θL``,
#: ``cos θL``, ``sin θL/2`` and ``cos θL/2``, from which :func:`set_geometry` forms the angles of
#: any tilt by the angle-difference identities, without a library call per sample.
C, DC, A2, DA2, T2, DT2, C4, DLC4, TI, DTI, COSD, TR, DTR, SL, CL, SH, CH = range(17)
GEOMETRY_ROWS = 17

_RAD = math.pi / 180.0
_UNIT = _RAD * TILT_UNIT  # radians per tilt unit
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)


@njit(cache=True, inline="always")
def fresnel(n, c):
    """``F(n, θ)`` of a dielectric from ``c = |cos θ|`` (:func:`dichroma.models.reflection.fresnel_cos`),
    with ``∂F/∂n`` and ``∂F/∂c``; 1 (and no derivative) beyond the critical angle. Both are
    computed and one is selected, so that a loop over samples vectorises."""
    g2 = n * n + c * c - 1.0
    g = math.sqrt(max(g2, 0.0))
    a = (g - c) / (g + c)
    p = c * (g + c) - 1.0
    q = c * (g - c) + 1.0
    b = p / q
    value = 0.5 * a * a * (1.0 + b * b)
    da_dg = 2.0 * c / ((g + c) * (g + c))
    da_dc = -2.0 * g / ((g + c) * (g + c))
    db_dg = (c * q - p * c) / (q * q)
    db_dc = ((g + 2.0 * c) * q - p * (g - 2.0 * c)) / (q * q)
    dg_dn, dg_dc = n / g, c / g
    d_n = a * (da_dg * dg_dn) * (1.0 + b * b) + a * a * b * (db_dg * dg_dn)
    d_c = a * (da_dg * dg_dc + da_dc) * (1.0 + b * b) + a * a * b * (db_dg * dg_dc + db_dc)
    total = g2 <= 0.0
    return (1.0 if total else value), (0.0 if total else d_n), (0.0 if total else d_c)


@njit(cache=True)
def light_angles(incidence, geo):
    """The rows of ``geo`` that hold the light's own angles (:data:`SL`, :data:`CL`,
    :data:`SH`, :data:`CH`) over the light positions ``incidence`` (J,), degrees."""
    for j in range(incidence.size):
        light = incidence[j] * _RAD
        geo[SL, j], geo[CL, j] = math.sin(light), math.cos(light)
        geo[SH, j], geo[CH, j] = math.sin(0.5 * light), math.cos(0.5 * light)


@njit(cache=True, error_model="numpy")
def set_geometry(kind, incidence, tau, known_n, geo, fac):
    """The angles of one point at tilt ``tau`` (degrees) over the light positions
    ``incidence`` (J,) into ``geo`` (:data:`GEOMETRY_ROWS`, J), and the factor ``f`` with its
    τ-derivative into ``fac`` (2, F, J): per band of ``known_n`` (F,), or one (F = 1, no
    Fresnel term, where ``known_n`` is empty). ``geo`` holds the light's angles
    (:func:`light_angles`); the sines and cosines at the tilt come from them and those of
    ``tau`` (``cos(θL − τ) = cos θL cos τ + sin θL sin τ``), which agree with a direct
    evaluation to a few units in the last place."""
    cos_t = math.cos(tau * _RAD)
    sin_t = math.sin(tau * _RAD)
    tan_t = math.tan(tau * _RAD)
    sign_t = 1.0 if tan_t > 0 else (-1.0 if tan_t < 0 else 0.0)
    microfacet = kind == BECKMANN or kind == GGX
    for j in range(incidence.size):
        lit = abs(incidence[j] - tau) < 90.0  # θi = θL − τ
        cos_i = geo[CL, j] * cos_t + geo[SL, j] * sin_t
        sin_i = geo[SL, j] * cos_t - geo[CL, j] * sin_t
        geo[C, j] = cos_i if lit else 0.0
        geo[DC, j] = sin_i * _UNIT if lit else 0.0
        alpha = incidence[j] / 2.0 - tau
        geo[A2, j] = alpha * alpha
        geo[DA2, j] = -2.0 * alpha * TILT_UNIT
        geo[TR, j] = abs(tan_t)
        geo[DTR, j] = sign_t * (1.0 + tan_t * tan_t) * _UNIT
        if microfacet:
            ca = geo[CH, j] * cos_t + geo[SH, j] * sin_t  # cos α, α = θL/2 − τ
            ta = (geo[SH, j] * cos_t - geo[CH, j] * sin_t) / ca
            geo[T2, j] = ta * ta
            geo[DT2, j] = -2.0 * ta * (1.0 + ta * ta) * _UNIT
            geo[C4, j] = (ca * ca) * (ca * ca)
            geo[DLC4, j] = 4.0 * ta * _UNIT
            tan_i = sin_i / cos_i if lit else 0.0
            geo[TI, j] = abs(tan_i)
            sign_i = 1.0 if tan_i > 0 else (-1.0 if tan_i < 0 else 0.0)
            geo[DTI, j] = -sign_i * (1.0 + tan_i * tan_i) * _UNIT
            geo[COSD, j] = abs(geo[CH, j])
            weight = math.pi / (4.0 * cos_t) if lit else 0.0
            fac[0, 0, j] = weight
            fac[1, 0, j] = weight * tan_t * _UNIT
        else:
            base = 1.0 / cos_t if lit else 0.0
            d_base = base * tan_t * _UNIT
            if known_n.size == 0:
                fac[0, 0, j] = base
                fac[1, 0, j] = d_base
            for k in range(known_n.size):
                f, _, df_dc = fresnel(known_n[k], abs(cos_i))
                dc = (1.0 if cos_i >= 0 else -1.0) * sin_i * _UNIT  # d|cos θi|/dτ
                fac[0, k, j] = base * f
                fac[1, k, j] = d_base * f + base * df_dc * dc if lit else 0.0


@njit(cache=True)
def set_geometry_of(kind, incidence, tilt, known_n, i, last, geo, fac):
    """:func:`set_geometry` of point ``i`` (``tilt`` (N,), ``known_n`` (N, F)), unless the point
    ``last`` it holds (−1: none) has the same tilt and indices (the bands of a pixel fitted one
    by one); returns the point it now holds."""
    if last >= 0 and tilt[i] == tilt[last]:
        same = True
        for k in range(known_n.shape[1]):
            same = same and known_n[i, k] == known_n[last, k]
        if same:
            return last
    set_geometry(kind, incidence, tilt[i], known_n[i], geo, fac)
    return i


@njit(cache=True)
def prepare(kind, theta, bands, consts, band_scale):
    """The constants of parameters ``theta`` shared by every sample into ``consts``, and
    each band's magnitude ``r`` into ``band_scale`` (B,)."""
    for b in range(bands):
        band_scale[b] = 1.0
    if kind == TORRANCE_SPARROW:
        consts[0], consts[1] = theta[0], math.exp(-2.0 * theta[1])
    elif kind == TWO_LOBES:
        consts[0], consts[1] = theta[0], math.exp(-2.0 * theta[1])
        consts[2], consts[3] = theta[2], math.exp(-2.0 * theta[3])
    elif kind == COLOURED:
        consts[1] = math.exp(-2.0 * theta[bands])
        for b in range(bands):
            band_scale[b] = math.exp(theta[b])
    elif kind == BECKMANN or kind == GGX:
        m = math.exp(theta[0])
        consts[0], consts[1], consts[2] = m, 1.0 / (m * m), 1.0 + math.exp(theta[1])


@njit(cache=True, inline="always", error_model="numpy")
def _smith(kind, t, m):
    """``G1`` of the distribution at ``|tan θ|`` = ``t`` and the derivatives of ``ln G1`` in
    ``ln m`` and ``t``. Beckmann's ``Λ = ½(e^{−a²}/(a√π) − erfc a)``, ``a = 1/(m t)``, is
    written ``e^{−a²}(1/(a√π) − erfcx a)/2`` (``erfc a = e^{−a²} erfcx a``): no library call
    and no branch (``t = 0`` gives ``a = ∞``, ``Λ = 0``), so a loop over samples vectorises."""
    if kind == GGX:
        at = m * t
        h = math.sqrt(1.0 + at * at)
        return 2.0 / (1.0 + h), -(at * at / h) / (1.0 + h), -(m * at / h) / (1.0 + h)
    a = 1.0 / (m * t)
    e = vecmath.exp(-a * a)
    lam = 0.5 * e * (_INV_SQRT_PI / a - erfcx(a))
    g1 = 1.0 / (1.0 + lam)
    d_u = -0.5 * _INV_SQRT_PI * g1 * e / a
    return g1, d_u, -0.5 * _INV_SQRT_PI * g1 * e * m  # d_u / t, with 1/(a t) = m: finite at t = 0


@njit(cache=True, error_model="numpy")
def shapes(kind, geo, consts, v, jv, v_tilt):
    """The shape ``v`` (J,) at every sample and its derivatives: in the lobe's own
    parameters into ``jv`` (their count is returned; for the coloured lobe, ``jv[0]``
    belongs to the band's ``log Rs``) and in τ into ``v_tilt``."""
    n_samples = v.size
    if kind == TORRANCE_SPARROW:
        log_rs, e2b = consts[0], consts[1]
        for j in range(n_samples):
            q = geo[A2, j] * e2b
            value = vecmath.exp(log_rs - q)
            v[j] = value
            jv[0, j] = value
            jv[1, j] = 2.0 * q * value
            v_tilt[j] = -geo[DA2, j] * e2b * value
        return 2
    if kind == TWO_LOBES:
        for j in range(n_samples):
            q1, q2 = geo[A2, j] * consts[1], geo[A2, j] * consts[3]
            v1, v2 = vecmath.exp(consts[0] - q1), vecmath.exp(consts[2] - q2)
            v[j] = v1 + v2
            jv[0, j], jv[1, j], jv[2, j], jv[3, j] = v1, 2.0 * q1 * v1, v2, 2.0 * q2 * v2
            v_tilt[j] = -geo[DA2, j] * (consts[1] * v1 + consts[3] * v2)
        return 4
    if kind == COLOURED:
        e2b = consts[1]
        for j in range(n_samples):
            q = geo[A2, j] * e2b
            value = vecmath.exp(-q)
            v[j] = value
            jv[0, j] = value
            jv[1, j] = 2.0 * q * value
            v_tilt[j] = -geo[DA2, j] * e2b * value
        return 2
    # each distribution's code as a literal: Numba compiles _microfacet once for each, with
    # the other's branch removed (passing ``kind`` itself runs 3–4× slower: lobe_speed.py)
    if kind == BECKMANN:
        _microfacet(BECKMANN, geo, consts, v, jv, v_tilt)
        return 2
    if kind == GGX:
        _microfacet(GGX, geo, consts, v, jv, v_tilt)
        return 2
    v[:] = 0.0
    v_tilt[:] = 0.0
    return 0


@njit(cache=True, error_model="numpy")
def _microfacet(kind, geo, consts, v, jv, v_tilt):
    """:func:`shapes` of a microfacet lobe ``F(n, θd) D(α) G1(θi) G1(θr)`` (``kind`` a
    compile-time constant of each call, so that the loop holds no branch on it)."""
    m, inv_m2, n = consts[0], consts[1], consts[2]
    gr, gr_u, gr_t = _smith(kind, geo[TR, 0], m)
    for j in range(v.size):
        t2, c4 = geo[T2, j], geo[C4, j]
        if kind == GGX:
            s = m * m + t2
            d = m * m / (math.pi * c4 * s * s)
            dd_u, dd_t = 2.0 - 4.0 * m * m / s, -geo[DLC4, j] - 2.0 * geo[DT2, j] / s
        else:
            d = vecmath.exp(-t2 * inv_m2) / (math.pi * m * m * c4)
            dd_u, dd_t = 2.0 * t2 * inv_m2 - 2.0, -geo[DT2, j] * inv_m2 - geo[DLC4, j]
        gi, gi_u, gi_t = _smith(kind, geo[TI, j], m)
        f, df_dn, _ = fresnel(n, geo[COSD, j])
        value = f * d * gi * gr
        v[j] = value
        jv[0, j] = value * (dd_u + gi_u + gr_u)
        jv[1, j] = value * df_dn * (n - 1.0) / f
        v_tilt[j] = value * (dd_t + gi_t * geo[DTI, j] + gr_t * geo[DTR, 0])


@njit(cache=True, inline="always")
def entry(kind, k, band, bands):
    """The column of θ of the shape's derivative ``k`` in band ``band``."""
    if kind == COLOURED:
        return band if k == 0 else bands
    return k
