"""Per-sample negative log-likelihood of reflection values under Gaussian
sensor noise, with saturated samples as censored observations (a Tobit model).

A sample ``y`` of a curve whose model value is ``μ`` and whose noise has SD ``s``:

- unsaturated: ``ℓ = (y − μ)² / (2 s²)`` (up to a constant);
- saturated (the true value was at or above the ceiling ``c``, and ``y`` reads
  ``c``): ``ℓ = −log Φ((μ − c) / s)``, the probability that noise left a sample
  of mean ``μ`` above ``c``.

The sum of ``ℓ`` over samples is half the sum of squares of the pseudo-residuals
``(y − μ)/s`` and ``sqrt(−2 log Φ(z))``, which is how a curve-by-curve
``scipy.optimize.least_squares`` states the same objective.
"""

from __future__ import annotations

import numpy as np
from scipy.special import log_ndtr, ndtr

_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


def mills_ratio(z):
    """``φ(z)/Φ(z)``, evaluated in logs so it stays finite far in the tails."""
    return np.exp(-0.5 * z * z - _LOG_SQRT_2PI - log_ndtr(z))


def sample_nll(mu, y, censored, s):
    """``ℓ`` of every sample (module docstring); ``y`` is the ceiling where censored."""
    shape = np.broadcast_shapes(np.shape(mu), np.shape(y), np.shape(censored), np.shape(s))
    z = np.broadcast_to((mu - y) / s, shape)
    nll = np.array(0.5 * z * z)
    where = np.broadcast_to(censored, shape)  # usually few: the costly normal CDF only there
    nll[where] = -log_ndtr(z[where])
    return nll


def nll_derivatives(mu, y, censored, s):
    """First and second derivative of ``ℓ`` with respect to ``μ``.

    Unsaturated: ``(μ − y)/s²`` and ``1/s²``. Censored, with ``z = (μ − c)/s``
    and ``λ = φ(z)/Φ(z)``: ``−λ/s`` and ``λ(z + λ)/s²``, which lies in
    ``(0, 1/s²)``, so the Gauss–Newton matrix built from it is positive.
    """
    shape = np.broadcast_shapes(np.shape(mu), np.shape(y), np.shape(censored), np.shape(s))
    s = np.broadcast_to(s, shape)
    z = np.broadcast_to((mu - y) / s, shape)
    d1 = np.array(z / s)
    d2 = np.array(1.0 / s**2)
    where = np.broadcast_to(censored, shape)
    zc, sc = z[where], s[where]
    lam = mills_ratio(zc)
    d1[where] = -lam / sc
    d2[where] = lam * (zc + lam) / sc**2
    return d1, d2


def expected_information_weight(mu, ceiling, s):
    """Fisher information about ``μ`` of one sample clipped at ``ceiling``, times ``s²``.

    ``Φ(ζ) − ζ φ(ζ) + φ(ζ)² / (1 − Φ(ζ))`` with ``ζ = (c − μ)/s``: the
    information of a value observed exactly below the ceiling plus that of the
    bare fact that it reached the ceiling. 1 without a ceiling (``c = ∞``).
    """
    zeta = (np.asarray(ceiling, dtype=float) - mu) / s
    finite = np.isfinite(zeta)
    z = np.where(finite, zeta, 0.0)
    phi = np.exp(-0.5 * z * z - _LOG_SQRT_2PI)
    # φ²/(1 − Φ(ζ)) = φ · λ(−ζ), stable for large ζ
    weight = ndtr(z) - z * phi + phi * mills_ratio(-z)
    return np.where(finite, weight, 1.0)
