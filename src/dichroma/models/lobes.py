"""Specular lobes as functions of internal parameters, with derivatives, for
the batched solver of :mod:`dichroma.fitting.optimize`.

Parameters are fitted in logs so they stay positive and the problem stays well
scaled: ``(log Rs, log σ)`` for the Torrance–Sparrow lobe of SPEC §2 and
``(log m, log(n − 1))`` for the microfacet lobes (Beckmann or GGX). Each lobe holds
the geometry of its points, ``(N, 1, J)`` arrays, and is called for a subset ``rows``.
Where the tilt τ is not known it is one more parameter, the last
(:class:`FreeTiltLobe`, :class:`TiltedCosine`; SPEC §11).
"""

from __future__ import annotations

import numpy as np

from .geometry import half_angle, incidence_angle, is_lit, microfacet_incidence
from .reflection import beckmann_tan, fresnel_cos, ggx_g1_tan, ggx_tan, smith_g1_tan

#: The microfacet distributions of :data:`dichroma.models.reflection.DISTRIBUTIONS` as the
#: fits evaluate them: ``D`` from ``(tan²α, cos⁴α, width)`` and its Smith ``G1`` from ``|tan θ|``.
TAN_DISTRIBUTIONS = {"beckmann": (beckmann_tan, smith_g1_tan), "ggx": (ggx_tan, ggx_g1_tan)}
#: Degrees per unit of the fitted tilt parameter: steps of the solver stay within a few degrees.
TILT_UNIT = 5.0

#: Step of the central differences of the microfacet lobe, in log parameters.
_STEP = 1e-5


class _ScanAngles:
    """The angles of a lobe's points, ``alpha²`` (T, 1, J) and ``factor`` (F, 1 or B, J), held
    once per distinct geometry: ``which`` (N,) is each point's row of ``alpha²`` and
    ``factor_which`` (N,) its row of ``factor``, or ``None`` for a row per point. Points share a
    few tilts, and a per-point copy of the scan's angles cost passes over memory (a sixth of a
    fit of one teacup line's 38,880 curves, on two cores)."""

    def _set_angles(self, alpha, factor, which, factor_which):
        self.alpha2 = np.asarray(alpha, dtype=float) ** 2
        self.factor = np.asarray(factor, dtype=float)
        self.which, self.factor_which = which, factor_which

    def angles(self, rows):
        """``alpha²`` and ``factor`` of the points ``rows``."""
        alpha_rows = rows if self.which is None else self.which[rows]
        factor_rows = rows if self.factor_which is None else self.factor_which[rows]
        return self.alpha2[alpha_rows], self.factor[factor_rows]


class TorranceSparrowLobe(_ScanAngles):
    """``S = Rs · factor · exp(−α²/σ²)`` with ``θ = (log Rs, log σ)``.

    ``factor`` (1 or B bands, J) holds ``F(n, θi)/cos θr`` for a known ``n`` (or
    ``1/cos θr``) and 0 on unlit samples; ``alpha`` (1, J) is in degrees; each for every
    point (N, …), or for the rows ``which``/``factor_which`` name (:class:`_ScanAngles`).
    """

    names = ("log_rs", "log_sigma")

    def __init__(self, alpha, factor, which=None, factor_which=None):
        self._set_angles(alpha, factor, which, factor_which)

    def _shape(self, theta, rows):
        """``q = α²/σ²`` and ``S`` of the points ``rows``."""
        log_rs, log_sigma = theta[:, 0, None, None], theta[:, 1, None, None]
        alpha2, factor = self.angles(rows)
        q = alpha2 * np.exp(-2.0 * log_sigma)
        return q, np.exp(log_rs - q) * factor

    def __call__(self, theta, rows, derivatives=True):
        q, value = self._shape(theta, rows)
        if not derivatives:
            return value, None
        return value, np.stack([value, 2.0 * q * value], axis=-1)

    def curvature(self, theta, rows):
        """``∂²S/∂θ∂θ`` (n, 1, J, 2, 2): with ``q = α²/σ²``, ``v``, ``2qv`` and ``(4q² − 4q)v``
        (the solver's Newton steps: :func:`dichroma.fitting.optimize.newton_term`)."""
        q, value = self._shape(theta, rows)
        cross = 2.0 * q * value
        return np.stack([np.stack([value, cross], -1), np.stack([cross, (4.0 * q * q - 4.0 * q) * value], -1)], -1)


class TwoLobes:
    """A sum of two Torrance–Sparrow lobes (SPEC §11), ``Σ Rs_k · factor · exp(−α²/σ_k²)``
    with ``θ = (log Rs_1, log σ_1, log Rs_2, log σ_2)``; the angles as for
    :class:`TorranceSparrowLobe`."""

    names = ("log_rs", "log_sigma", "log_rs_2", "log_sigma_2")

    def __init__(self, alpha, factor, which=None, factor_which=None):
        self.lobes = TorranceSparrowLobe(alpha, factor, which, factor_which)
        self.alpha2, self.factor, self.angles = self.lobes.alpha2, self.lobes.factor, self.lobes.angles
        self.which, self.factor_which = which, factor_which

    def __call__(self, theta, rows, derivatives=True):
        first, d_first = self.lobes(theta[:, :2], rows, derivatives)
        second, d_second = self.lobes(theta[:, 2:], rows, derivatives)
        if not derivatives:
            return first + second, None
        return first + second, np.concatenate([d_first, d_second], axis=-1)


class ColouredLobe(_ScanAngles):
    """The Torrance–Sparrow lobe with its magnitude per band, a coloured highlight:
    ``S[b] = Rs_b · factor · exp(−α²/σ²)`` with ``θ = (log Rs_1 … log Rs_B, log σ)``
    (SPEC §11); the angles as for :class:`TorranceSparrowLobe`."""

    def __init__(self, alpha, factor, bands, which=None, factor_which=None):
        self._set_angles(alpha, factor, which, factor_which)
        self.bands = bands
        self.names = tuple(f"log_rs_{b}" for b in range(bands)) + ("log_sigma",)

    def __call__(self, theta, rows, derivatives=True):
        bands = self.bands
        alpha2, factor = self.angles(rows)
        q = alpha2 * np.exp(-2.0 * theta[:, bands, None, None])
        value = np.exp(theta[:, :bands, None] - q) * factor  # (n, B, J)
        if not derivatives:
            return value, None
        jac = np.zeros(value.shape + (bands + 1,))
        band = np.arange(bands)
        jac[:, band, :, band] = np.moveaxis(value, 1, 0)  # advanced indices lead the result
        jac[..., bands] = 2.0 * q * value
        return value, jac


class MicrofacetLobe:
    """:func:`dichroma.models.microfacet` with ``θ = (log m, log(n − 1))``.

    Geometry arrays (N, 1, J) in degrees: ``alpha`` (normal to H), ``theta_d``
    (light to H), ``theta_i``, ``theta_r``; ``lit`` marks the samples with light.
    ``distribution`` is a key of :data:`TAN_DISTRIBUTIONS`; ``m`` is its width.
    Derivatives are central differences in the log parameters.
    """

    names = ("log_m", "log_n_minus_1")

    def __init__(self, alpha, theta_d, theta_i, theta_r, lit, distribution="beckmann"):
        self.distribution, self.masking = TAN_DISTRIBUTIONS[distribution]
        rad = lambda a: np.radians(np.asarray(a, dtype=float))  # noqa: E731
        alpha, theta_r = rad(alpha), rad(theta_r)
        # the angles are fixed: their trigonometry once, the parameters at every call
        self.cos_d = np.abs(np.cos(rad(theta_d)))
        self.tan2_alpha, self.cos4_alpha = np.tan(alpha) ** 2, np.cos(alpha) ** 4
        self.tan_i = np.where(lit, np.abs(np.tan(rad(theta_i))), 0.0)
        self.tan_r = np.abs(np.tan(theta_r))
        self.weight = np.where(lit, np.pi / (4.0 * np.cos(theta_r)), 0.0)
        self.viewed_along_normal = not self.tan_r.any()

    def value(self, theta, rows):
        m = np.exp(theta[:, 0, None, None])
        n = 1.0 + np.exp(theta[:, 1, None, None])
        value = (
            self.weight[rows]
            * fresnel_cos(n, self.cos_d[rows])
            * self.distribution(self.tan2_alpha[rows], self.cos4_alpha[rows], m)
            * self.masking(self.tan_i[rows], m)
        )
        return value if self.viewed_along_normal else value * self.masking(self.tan_r[rows], m)

    def __call__(self, theta, rows, derivatives=True):
        value = self.value(theta, rows)
        if not derivatives:
            return value, None
        return value, _central_differences(lambda th: self.value(th, rows), theta)


class NoLobe:
    """No specular term: the Lambertian model (no parameters)."""

    names = ()

    def __init__(self, n_samples):
        self.n_samples = n_samples

    def __call__(self, theta, rows, derivatives=True):
        value = np.zeros((theta.shape[0], 1, self.n_samples))
        return value, (np.zeros(value.shape + (0,)) if derivatives else None)


def _central_differences(value, theta):
    """``∂value/∂θ`` (…, P) of a function of ``θ`` (n, P) by central differences of :data:`_STEP`."""
    jac = []
    for p in range(theta.shape[1]):
        step = np.zeros(theta.shape[1])
        step[p] = _STEP
        jac.append((value(theta + step) - value(theta - step)) / (2.0 * _STEP))
    return np.stack(jac, axis=-1) if jac else np.zeros(value(theta).shape + (0,))


def scan_geometry(incidence, tilt):
    """Angles (degrees) of the scan for points of tilt ``tilt`` (n, 1, 1) over light
    positions ``incidence`` (J,): ``alpha``, ``theta_d``, ``theta_i``, ``theta_r`` and ``lit``,
    each (n, 1, J) (SPEC §1)."""
    theta_i = incidence_angle(incidence, tilt)
    return dict(
        alpha=half_angle(incidence, tilt),
        theta_d=microfacet_incidence(incidence) + 0.0 * tilt,
        theta_i=theta_i,
        theta_r=-tilt + 0.0 * theta_i,
        lit=is_lit(theta_i),
    )


class FreeTiltLobe:
    """A lobe whose points' tilt τ is its last parameter, in units of :data:`TILT_UNIT`.

    ``make(tilt, rows)`` builds the lobe of the points ``rows`` at tilts (n, 1, 1)
    (degrees); the other parameters keep that lobe's derivatives, τ's are central
    differences.
    """

    def __init__(self, make, names):
        self.make = make
        self.names = tuple(names) + ("tilt",)

    def __call__(self, theta, rows, derivatives=True):
        rows = np.asarray(rows)
        tilt = lambda th: (th[:, -1] * TILT_UNIT)[:, None, None]  # noqa: E731
        every = np.arange(rows.size)
        value, jac = self.make(tilt(theta), rows)(theta[:, :-1], every, derivatives)
        if not derivatives:
            return value, None
        moved = lambda th: self.make(tilt(th), rows)(th[:, :-1], every, False)[0]  # noqa: E731
        step = np.zeros(theta.shape[1])
        step[-1] = _STEP
        d_tilt = (moved(theta + step) - moved(theta - step)) / (2.0 * _STEP)
        return value, np.concatenate([jac, d_tilt[..., None]], axis=-1)


class TiltedCosine:
    """The diffuse basis ``max(cos(θL − τ), 0)`` of points whose tilt τ is the last
    parameter (units of :data:`TILT_UNIT`), with its derivative in that parameter."""

    def __init__(self, incidence):
        self.incidence = np.radians(np.asarray(incidence, dtype=float))

    def __call__(self, theta, rows, derivatives=True):
        theta_i = self.incidence[None, :] - np.radians(theta[:, -1] * TILT_UNIT)[:, None]
        lit = np.abs(theta_i) < np.pi / 2
        basis = np.where(lit, np.cos(theta_i), 0.0)
        if not derivatives:
            return basis, None
        return basis, np.where(lit, np.sin(theta_i), 0.0) * np.radians(TILT_UNIT)
