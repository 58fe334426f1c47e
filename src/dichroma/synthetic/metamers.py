"""Metameric pairs for the simulator's ``metamers`` scene (issue 20): two reflectance spectra
whose colours agree under D65 and differ under other lights.

Each pair starts from a ColorChecker (N. Ohta) spectrum ``r``; its partner is ``r + b`` with
``b`` a *metameric black* (Wyszecki 1953): a smooth bump with its projection onto the three
D65 colour-matching weights removed, ``b − Wᵀ(WWᵀ)⁻¹W b``, so that ``W(r + b) = W r`` exactly
on the 1 nm grid (where CIE weighting is the plain product of illuminant and observer).
Among a few bump positions the one whose pair differs most under illuminant A is kept, with
the largest amplitude that keeps the partner within [0.02, 0.95].
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

#: The bases of the pairs (ColorChecker N Ohta names).
BASES = ("moderate red", "foliage", "purplish blue", "yellow green")
GRID = np.arange(380.0, 781.0, 1.0)
BUMPS = np.arange(420.0, 701.0, 20.0)  # bump centres tried, nm
WIDTH = 40.0  # bump SD, nm


def names():
    """The patches' names: ``metamer 1a``, ``metamer 1b``, … (the ``a`` of each pair is its base)."""
    return tuple(f"metamer {i + 1}{side}" for i in range(len(BASES)) for side in "ab")


def _weights(illuminant):
    """``(3, W)`` CIE 1931 2° weights of the illuminant on :data:`GRID` (1 nm: the plain products)."""
    import colour

    cmfs = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"]
    spd = colour.SDS_ILLUMINANTS[illuminant]
    power = np.interp(GRID, spd.wavelengths, spd.values)
    bar = np.stack([np.interp(GRID, cmfs.wavelengths, cmfs.values[:, c]) for c in range(3)])
    weights = bar * power
    return weights / weights[1].sum()


def _lab(spectrum, illuminant):
    import colour

    weights = _weights(illuminant)
    white = weights.sum(axis=1)
    return colour.XYZ_to_Lab(weights @ spectrum, colour.XYZ_to_xy(white))


@lru_cache(maxsize=1)
def _pairs():
    import colour

    chart = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    weights = _weights("D65")
    null = np.eye(GRID.size) - weights.T @ np.linalg.solve(weights @ weights.T, weights)
    out = {}
    for i, base_name in enumerate(BASES):
        base = np.interp(GRID, chart[base_name].wavelengths, chart[base_name].values)
        best = None
        for centre in BUMPS:
            black = null @ np.exp(-0.5 * ((GRID - centre) / WIDTH) ** 2)
            for sign in (1.0, -1.0):
                b = sign * black
                # the largest amplitude keeping the partner within [0.02, 0.95]
                room = np.where(b > 0, (0.95 - base) / np.maximum(b, 1e-12), (base - 0.02) / np.maximum(-b, 1e-12))
                partner = base + min(float(room.min()), 2.0) * b
                de = float(colour.delta_E(_lab(base, "A"), _lab(partner, "A"), method="CIE 2000"))
                if best is None or de > best[0]:
                    best = (de, partner)
        out[f"metamer {i + 1}a"] = base
        out[f"metamer {i + 1}b"] = best[1]
    return out


def metamer_spectra(wavelengths):
    """The pairs' spectra at ``wavelengths`` (nm): name → reflectance."""
    return {name: np.interp(wavelengths, GRID, values) for name, values in _pairs().items()}
