"""The per-sample terms of the fits' likelihood (:mod:`dichroma.fitting.likelihood`) for
compiled loops: the negative log-likelihood of one sample and its first two derivatives
in the model value, Gaussian where the sample was measured, Tobit where it was clipped.

A clipped sample needs ``log Φ(z)`` and the inverse Mills ratio ``λ = φ(z)/Φ(z)``. Both
come from one value of the scaled complementary error function ``erfcx(u) = e^{u²}
erfc(u)`` at ``u = |z|/√2``, which is smooth and of order 1 over the whole half-line, so
neither tail underflows or cancels: ``Φ(−|z|) = ½ e^{−u²} erfcx(u)``.

:func:`erfcx` is a table of polynomials in ``y = 4/(4 + u)`` (the substitution of
S. G. Johnson's Faddeeva package, which maps ``[0, ∞)`` onto ``(0, 1]``): 200 pieces of
equal width in ``y`` over ``u ≤ 50``, each the degree-5 Chebyshev interpolant of
:func:`scipy.special.erfcx`, built here when the module is imported; beyond ``u = 50`` the
asymptotic series ``(1 − w + 3w² − 15w³ + 105w⁴ − 945w⁵ + 10395w⁶)/(u√π)``, ``w = 1/(2u²)``
(its next term is below 1e-18 there). It agrees with SciPy to 2.4e-15 (tested), has no
branch a compiler cannot turn into a selection, and calls no library function, so a loop
over samples vectorises; with :func:`dichroma.kernels.vecmath.exp` and ``log`` a clipped
sample costs a third of ``math.erfc``, ``math.log`` and ``math.exp``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit
from numpy.polynomial import chebyshev
from scipy.special import erfcx as _scipy_erfcx

from . import vecmath

#: A clipped sample whose model lies this many noise SDs above its ceiling adds less to a
#: fit's sums than their rounding: ``ℓ = −log Φ(z)`` below 1e-17 and ``λ`` (its ``ℓ'`` times
#: ``s``) below 1.1e-16, where a measured sample's terms are of order 1 and a fit's cost of
#: order its sample count. The compiled fits leave such samples out of their censored pass
#: (:func:`dichroma.kernels.normal.evaluate`); the highlights of real scans clip tens of SDs
#: above their ceilings.
NEGLIGIBLE_Z = 8.5

_SQRT_HALF = math.sqrt(0.5)
_SQRT_2_OVER_PI = math.sqrt(2.0 / math.pi)
_INV_SQRT_2PI = 1.0 / math.sqrt(2.0 * math.pi)
_INV_SQRT_PI = 1.0 / math.sqrt(math.pi)

#: The table of :func:`erfcx`: pieces, their degree, and the ``u`` beyond which the series serves.
ERFCX_PIECES, ERFCX_DEGREE, ERFCX_SERIES_FROM = 200, 5, 50.0
_Y_LOW = 4.0 / (4.0 + ERFCX_SERIES_FROM)
_Y_SCALE = ERFCX_PIECES / (1.0 - _Y_LOW)


def _erfcx_table():
    """One row per piece of ``y``: the coefficients of the interpolant in ``t ∈ [−1, 1]``
    over the piece, from the constant up."""
    edges = np.linspace(_Y_LOW, 1.0, ERFCX_PIECES + 1)
    nodes = np.cos(np.pi * (np.arange(ERFCX_DEGREE + 1) + 0.5) / (ERFCX_DEGREE + 1))
    rows = np.zeros((ERFCX_PIECES, ERFCX_DEGREE + 1))
    for k, (low, high) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        y = 0.5 * (low + high) + 0.5 * (high - low) * nodes
        power = chebyshev.cheb2poly(chebyshev.chebfit(nodes, _scipy_erfcx(4.0 / y - 4.0), ERFCX_DEGREE))
        rows[k, : power.size] = power
    return rows


_ERFCX = _erfcx_table()


@njit(cache=True, inline="always", error_model="numpy")
def erfcx(u):
    """``e^{u²} erfc(u)`` for ``u ≥ 0`` (module docstring)."""
    y = 4.0 / (4.0 + u)
    at = min(max((y - _Y_LOW) * _Y_SCALE, 0.0), ERFCX_PIECES - 1.0)
    piece = int(at) if at == at else 0  # NaN reads piece 0 (and gives NaN)
    row = _ERFCX[piece]
    t = 2.0 * ((y - _Y_LOW) * _Y_SCALE - piece) - 1.0  # the pieces are of equal width
    p = row[ERFCX_DEGREE]
    for k in range(ERFCX_DEGREE - 1, -1, -1):
        p = p * t + row[k]
    r = 1.0 / max(u, ERFCX_SERIES_FROM)  # the series where it serves (no division by 0 elsewhere)
    w = 0.5 * r * r
    series = 1.0 - w * (1.0 - w * (3.0 - w * (15.0 - w * (105.0 - w * (945.0 - w * 10395.0)))))
    return series * r * _INV_SQRT_PI if u > ERFCX_SERIES_FROM else p


@njit(cache=True, inline="always", error_model="numpy")
def censored_terms(z, inv_s):
    """``ℓ = −log Φ(z)`` of a sample clipped at the ceiling (``z = (μ − c)/s``) and its
    derivatives in ``μ``: ``−λ/s`` and ``λ(z + λ)/s²`` with ``λ = φ(z)/Φ(z)``.

    With ``u = |z|/√2`` and ``e = erfcx(u)``: below the ceiling (``z ≤ 0``) ``log Φ = log(e/2)
    − u²`` and ``λ = √(2/π)/e``; above it ``q = Φ(−z) = ½ e^{−u²} e``, ``log Φ = log1p(−q)``
    (the logarithm of ``w = 1 − q`` corrected for the rounding of ``w``) and ``λ =
    φ(z)/w``. Both sides are computed and one is selected, so that a loop vectorises."""
    half_z2 = 0.5 * z * z  # u², rounded once (u itself is rounded: its square would carry twice that)
    e = erfcx(abs(z) * _SQRT_HALF)
    g = vecmath.exp(-half_z2)
    q = 0.5 * g * e
    w = 1.0 - q
    below = z <= 0.0
    log_of = vecmath.log(0.5 * e if below else w)
    inv = 1.0 / (e if below else w)
    log_phi = log_of - half_z2 if below else log_of - ((w - 1.0) + q) * inv
    lam = (_SQRT_2_OVER_PI if below else g * _INV_SQRT_2PI) * inv
    return -log_phi, -lam * inv_s, lam * (z + lam) * inv_s * inv_s
