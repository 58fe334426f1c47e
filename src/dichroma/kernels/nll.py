"""The per-sample terms of the fits' likelihood (:mod:`dichroma.fitting.likelihood`) for
compiled loops: the negative log-likelihood of one sample and its first two derivatives
in the model value, Gaussian where the sample was measured, Tobit where it was clipped."""

from __future__ import annotations

import math

from numba import njit

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
_SQRT_HALF = math.sqrt(0.5)
#: z beyond which 0.5·erfc(−z/√2) is 1 in float64 (erfc(6.01) = 2e-17 < half an ulp of 2).
_CERTAIN = 8.5


@njit(cache=True, inline="always")
def log_ndtr(z):
    """log Φ(z): through erfc down to z = −20, then the asymptotic series (error < 1e-16 there)."""
    if z > -20.0:
        return math.log(0.5 * math.erfc(-z * _SQRT_HALF))
    inv = 1.0 / (z * z)
    series = 1.0 - inv * (1.0 - inv * (3.0 - inv * (15.0 - inv * (105.0 - inv * 945.0))))
    return -0.5 * z * z - math.log(-z) - _HALF_LOG_2PI + math.log(series)


@njit(cache=True, inline="always")
def censored_terms(z, inv_s):
    """``ℓ = −log Φ(z)`` of a sample clipped at the ceiling (``z = (μ − c)/s``) and its
    derivatives in ``μ``: ``−λ/s`` and ``λ(z + λ)/s²`` with ``λ = φ(z)/Φ(z)``. Above
    :data:`_CERTAIN` ``Φ(z)`` rounds to 1 (``erfc(−z/√2)`` to 2), so ``log Φ(z)`` is 0
    exactly and needs no logarithm."""
    log_phi = log_ndtr(z) if z < _CERTAIN else 0.0
    lam = math.exp(-0.5 * z * z - _HALF_LOG_2PI - log_phi)
    return -log_phi, -lam * inv_s, lam * (z + lam) * inv_s * inv_s
