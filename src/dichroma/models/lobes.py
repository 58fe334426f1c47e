"""Specular lobes as functions of internal parameters, with derivatives, for
the batched solver of :mod:`dichroma.fitting.optimize`.

Parameters are fitted in logs so they stay positive and the problem stays well
scaled: ``(log Rs, log σ)`` for the Torrance–Sparrow lobe of SPEC §2 and
``(log m, log(n − 1))`` for the microfacet lobe. Each lobe holds the geometry
of its points, ``(N, 1, J)`` arrays, and is called for a subset ``rows``.
"""

from __future__ import annotations

import numpy as np

from .reflection import beckmann_tan, fresnel_cos, smith_g1_tan

#: Step of the central differences of the microfacet lobe, in log parameters.
_STEP = 1e-5


class TorranceSparrowLobe:
    """``S = Rs · factor · exp(−α²/σ²)`` with ``θ = (log Rs, log σ)``.

    ``factor`` (N, 1 or B, J) holds ``F(n, θi)/cos θr`` for a known ``n`` (or
    ``1/cos θr``) and 0 on unlit samples; ``alpha`` (N, 1, J) is in degrees.
    """

    names = ("log_rs", "log_sigma")

    def __init__(self, alpha, factor):
        self.alpha2 = np.asarray(alpha, dtype=float) ** 2
        self.factor = np.asarray(factor, dtype=float)

    def __call__(self, theta, rows, derivatives=True):
        log_rs, log_sigma = theta[:, 0, None, None], theta[:, 1, None, None]
        q = self.alpha2[rows] * np.exp(-2.0 * log_sigma)
        value = np.exp(log_rs - q) * self.factor[rows]
        if not derivatives:
            return value, None
        return value, np.stack([value, 2.0 * q * value], axis=-1)


class MicrofacetLobe:
    """:func:`dichroma.models.microfacet` with ``θ = (log m, log(n − 1))``.

    Geometry arrays (N, 1, J) in degrees: ``alpha`` (normal to H), ``theta_d``
    (light to H), ``theta_i``, ``theta_r``; ``lit`` marks the samples with light.
    Derivatives are central differences in the log parameters.
    """

    names = ("log_m", "log_n_minus_1")

    def __init__(self, alpha, theta_d, theta_i, theta_r, lit):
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
            * beckmann_tan(self.tan2_alpha[rows], self.cos4_alpha[rows], m)
            * smith_g1_tan(self.tan_i[rows], m)
        )
        return value if self.viewed_along_normal else value * smith_g1_tan(self.tan_r[rows], m)

    def __call__(self, theta, rows, derivatives=True):
        value = self.value(theta, rows)
        if not derivatives:
            return value, None
        jac = []
        for p in range(theta.shape[1]):
            step = np.zeros(theta.shape[1])
            step[p] = _STEP
            jac.append((self.value(theta + step, rows) - self.value(theta - step, rows)) / (2.0 * _STEP))
        return value, np.stack(jac, axis=-1)
