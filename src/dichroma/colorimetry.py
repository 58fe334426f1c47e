"""Colour of reflectance spectra (SPEC §8), through colour-science.

CIE 1931 2° tristimulus values normalised so a perfect white has ``Y = 1``
under the chosen illuminant, CIELAB relative to that white, and CIEDE2000.
"""

from __future__ import annotations

import numpy as np

from .errors import InputError

OBSERVER = "CIE 1931 2 Degree Standard Observer"


def _shape(wavelengths):
    import colour

    wavelengths = np.asarray(wavelengths, dtype=float)
    steps = np.diff(wavelengths)
    if wavelengths.ndim != 1 or wavelengths.size < 2 or not np.allclose(steps, steps[0]):
        raise InputError("colorimetry needs wavelengths on a regular grid (e.g. 380–780 nm every 5 nm)")
    return colour.SpectralShape(float(wavelengths[0]), float(wavelengths[-1]), float(steps[0]))


def _illuminant(name_or_sd, shape):
    import colour

    if isinstance(name_or_sd, str):
        if name_or_sd not in colour.SDS_ILLUMINANTS:
            raise InputError(f"unknown illuminant {name_or_sd!r}; try D65, A, F2, F11 or E")
        sd = colour.SDS_ILLUMINANTS[name_or_sd]
    else:
        sd = name_or_sd
    return sd.copy().align(shape)


def reflectance_to_xyz(reflectance, wavelengths, illuminant="D65"):
    """XYZ of reflectance spectra ``(..., W)`` under ``illuminant``; a perfect white has Y = 1."""
    import colour

    shape = _shape(wavelengths)
    cmfs = colour.MSDS_CMFS[OBSERVER].copy().align(shape)
    light = _illuminant(illuminant, shape)
    values = np.asarray(reflectance, dtype=float)
    flat = values.reshape(-1, values.shape[-1])
    xyz = colour.msds_to_XYZ(flat, cmfs, light, method="Integration", shape=shape) / 100.0
    return np.asarray(xyz).reshape(values.shape[:-1] + (3,))


def reflectance_to_lab(reflectance, wavelengths, illuminant="D65"):
    """CIELAB of reflectance spectra relative to the perfect white under the same illuminant."""
    import colour

    xyz = reflectance_to_xyz(reflectance, wavelengths, illuminant)
    white = reflectance_to_xyz(np.ones(np.shape(wavelengths)), wavelengths, illuminant)
    return colour.XYZ_to_Lab(xyz, colour.XYZ_to_xy(white))


def delta_e2000(lab_a, lab_b):
    """CIEDE2000 colour difference."""
    import colour

    return colour.delta_E(lab_a, lab_b, method="CIE 2000")
