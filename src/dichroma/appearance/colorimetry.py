"""Colour of spectra (SPEC §8), through colour-science.

XYZ comes from colour-science's own ``msds_to_XYZ`` (ASTM E308 on regular
grids, the method ``sd_to_XYZ`` uses by default), with the CIE 1931 2°
observer, scaled so a perfect white has ``Y = 1`` under the illuminant. That
computation is linear in the spectrum, so it is run once per wavelength grid
and illuminant on the unit spectra, and images are then a matrix product.

sRGB is colour-science's ``XYZ_to_sRGB``. By default the XYZ are displayed
as they are (no chromatic adaptation): an object lit by illuminant A looks
warm, as in the dissertation's Fig. 6.12. ``adapt=True`` white-balances to
the illuminant instead (CAT02).
"""

from __future__ import annotations

import warnings
from functools import lru_cache
from pathlib import Path

import numpy as np

from ..errors import InputError

OBSERVER = "CIE 1931 2 Degree Standard Observer"
#: Names accepted besides colour-science's own (``FL2`` is CIE F2, and so on).
ALIASES = {"F2": "FL2", "F7": "FL7", "F11": "FL11"}
#: The illuminants named in messages and help, and listed first by the viewer.
NAMED = ("D65", "A", "F11", "F2", "E", "LED-B3")
#: Rows a CSV illuminant needs at least.
CSV_ROWS = 6
TONES = ("clip", "reinhard", "none")


def illuminant_spd(illuminant):
    """An illuminant's spectral power distribution: a name (``E``, ``D65``, ``A``,
    ``F2``, ``F11``, ``LED-B3``, any of colour-science's), a CSV file
    ``wavelength,power``, or a ``colour.SpectralDistribution``."""
    import colour

    if isinstance(illuminant, colour.SpectralDistribution):
        return illuminant
    name = str(illuminant)
    key = ALIASES.get(name, name)
    if key in colour.SDS_ILLUMINANTS:
        return colour.SDS_ILLUMINANTS[key]
    path = Path(name)
    if path.suffix.lower() == ".csv":
        from ..io.tables import read_spectrum

        wavelengths, power = read_spectrum(path, "power", min_rows=CSV_ROWS)
        if not (power > 0).any():
            raise InputError(f"{path}: the illuminant has no power at any wavelength")
        return colour.SpectralDistribution(dict(zip(wavelengths, power)), name=path.stem)
    raise InputError(
        f"unknown illuminant {name!r}: use {', '.join(NAMED)} (or another colour-science name), or a CSV file"
    )


#: Wavelength steps (nm) of the ASTM E308 weighting tables.
ASTM_STEPS = (1.0, 5.0, 10.0, 20.0)
_VISIBLE_5NM = np.arange(380.0, 781.0, 5.0)  # illuminant_xy's default wavelengths


@lru_cache(maxsize=32)
def _weights(wavelengths: tuple, illuminant_key):
    """``(W, 3)`` matrix taking spectra on ``wavelengths`` to XYZ (white: Y = 1).

    A grid that is irregular, or regular with a step other than 1, 5, 10 or 20 nm
    (the steps ASTM E308 tabulates), is first interpolated linearly onto a 1 nm
    grid; interpolation is linear too, so it folds into the matrix.
    """
    wl = np.asarray(wavelengths)
    if not _astm_grid(wl):
        regular = np.arange(np.ceil(wl[0]), np.floor(wl[-1]) + 0.5, 1.0)
        to_regular = np.stack([np.interp(regular, wl, column) for column in np.eye(wl.size)], axis=1)  # (R, W)
        return to_regular.T @ _weights(tuple(regular.tolist()), illuminant_key)
    return _regular_weights(wl, illuminant_key)


#: Largest exposure (stops) a picture takes: 2¹⁰⁰ already turns every lit pixel white, and
#: 2 to far larger powers overflows.
MAX_EXPOSURE = 100.0
#: Fewest wavelengths colour-science's tristimulus weighting takes (its Sprague interpolation).
MIN_WAVELENGTHS = 6


def _astm_grid(wl) -> bool:
    """Whether colour-science weighs the wavelengths as they are (ASTM E308): a regular grid
    of 1, 5, 10 or 20 nm on whole multiples of its step, of :data:`MIN_WAVELENGTHS` bands or
    more (it fails on others: a 20 nm grid of 3 bands, a 10 nm grid on 505, 515, …)."""
    steps = np.diff(wl)
    if wl.size < MIN_WAVELENGTHS or not np.allclose(steps, steps[0]) or not np.isclose(steps[0], ASTM_STEPS).any():
        return False
    step = ASTM_STEPS[int(np.argmin(np.abs(np.asarray(ASTM_STEPS) - steps[0])))]
    return bool(np.allclose(wl / step, np.round(wl / step), rtol=0, atol=1e-6))


def _regular_weights(wl, illuminant_key):
    import colour

    spd = illuminant_spd(illuminant_key)
    if spd.wavelengths[0] > wl[0] + 1e-9 or spd.wavelengths[-1] < wl[-1] - 1e-9:
        raise InputError(
            f"illuminant {illuminant_key}: its spectrum covers {spd.wavelengths[0]:g}–"
            f"{spd.wavelengths[-1]:g} nm, the spectra {wl[0]:g}–{wl[-1]:g} nm"
        )
    basis = colour.MultiSpectralDistributions(np.eye(wl.size), domain=wl)
    cmfs = colour.MSDS_CMFS[OBSERVER]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # colour-science warns when it interpolates or extrapolates a grid
        xyz = colour.msds_to_XYZ(basis, cmfs, spd)
        white = colour.sd_to_XYZ(colour.SpectralDistribution(np.ones(wl.size), domain=wl), cmfs, spd)
    weights = np.asarray(xyz).reshape(wl.size, 3)
    # Normalise with the same computation's perfect white, so that white is exactly Y = 1.
    return weights / white[1]


def _key(illuminant):
    import colour

    if isinstance(illuminant, colour.SpectralDistribution):
        raise InputError("pass an illuminant by name or CSV path so it can be cached")
    return str(illuminant)


def colour_wavelengths(wavelength):
    """The bands ``wavelength`` (nm) as a float array, if colours can be computed on them."""
    wavelength = np.asarray(wavelength, dtype=float)
    if wavelength.ndim != 1 or wavelength.size < 2 or not (np.diff(wavelength) > 0).all():
        raise InputError(f"colours need at least 2 increasing wavelengths (nm); got {wavelength.size}")
    if wavelength[0] >= 780.0 or wavelength[-1] <= 380.0:
        raise InputError(
            f"the wavelengths run {wavelength[0]:.4g}–{wavelength[-1]:.4g}, not into the visible "
            "380–780 nm: colours cannot be computed (are they in nm?)"
        )
    # the grid the weights are made on (:func:`_weights`): the bands', or whole nanometres
    on_grid = int(np.floor(wavelength[-1]) - np.ceil(wavelength[0])) + 1
    if not _astm_grid(wavelength) and on_grid < MIN_WAVELENGTHS:
        raise InputError(
            f"colours need the bands to span at least {MIN_WAVELENGTHS} whole nanometres (colour-science "
            f"weighs them on that grid); they span {wavelength[0]:g}–{wavelength[-1]:g} nm"
        )
    return wavelength


def band_weights(wavelength, illuminant="D65"):
    """``(W, 3)`` weights taking spectra on the bands ``wavelength`` to XYZ under ``illuminant``
    (a name or a CSV path; white: Y = 1); an :class:`InputError` where they cannot be had."""
    return _weights(tuple(colour_wavelengths(wavelength).tolist()), _key(illuminant))


def spectra_to_xyz(values, wavelength, illuminant="D65"):
    """CIE XYZ of spectral reflectance (or radiance factor) values ``(..., W)``.

    A perfect white (1 at every wavelength) gives ``Y = 1``; a highlight brighter
    than the white gives ``Y > 1``.
    """
    wavelength = colour_wavelengths(wavelength)
    values = np.asarray(values, dtype=float)
    if values.shape[-1] != wavelength.size:
        raise InputError(f"spectra have {values.shape[-1]} values on their last axis for {wavelength.size} wavelengths")
    return values @ band_weights(wavelength, illuminant)


def illuminant_xy(illuminant="D65", wavelength=_VISIBLE_5NM):
    """Chromaticity of the illuminant's white (a perfect white lit by it)."""
    xyz = spectra_to_xyz(np.ones(np.shape(wavelength)), wavelength, illuminant)
    return xyz[:2] / xyz.sum()


def tone_map(rgb, tone="clip", exposure=0.0, white=None):
    """Map linear RGB to the display range [0, 1].

    ``clip`` cuts each channel at 1. ``reinhard`` is the extended global curve
    of Reinhard et al. (2002), ``m_d = m·(1 + m/m_w²)/(1 + m)``, applied to the
    largest channel ``m`` of each pixel and scaling all three channels alike, so
    that a highlight keeps its chromaticity instead of clipping towards another
    hue; ``m_w`` (``white``; default the picture's largest) is shown as 1.
    ``none`` returns the values as they are. ``exposure`` is in stops, applied first.
    """
    if tone not in TONES:
        raise InputError(f"tone must be one of {', '.join(TONES)}, got {tone!r}")
    if not abs(exposure) <= MAX_EXPOSURE:
        raise InputError(f"exposure must be a number of stops within ±{MAX_EXPOSURE:g}, got {exposure!r}")
    rgb = np.asarray(rgb, dtype=float) * 2.0**exposure
    if tone == "none":
        return rgb
    if tone == "clip":
        return np.clip(rgb, 0.0, 1.0)
    rgb = np.maximum(rgb, 0.0)
    m = rgb.max(axis=-1)
    top = max(float(np.max(m)) if white is None else float(white), 1.0)
    mapped = np.minimum(m * (1.0 + m / top**2) / (1.0 + m), 1.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(m[..., None] > 0, rgb * (mapped / m)[..., None], 0.0)


def xyz_to_srgb(xyz, illuminant="D65", *, tone="clip", exposure=0.0, adapt=False, encode=True):
    """Encoded (or linear, ``encode=False``) sRGB of XYZ, tone-mapped into [0, 1]."""
    import colour

    white = illuminant_xy(illuminant) if adapt else colour.CCS_ILLUMINANTS[OBSERVER]["D65"]
    linear = colour.XYZ_to_sRGB(np.asarray(xyz, dtype=float), illuminant=white, apply_cctf_encoding=False)
    mapped = tone_map(linear, tone, exposure)
    return colour.cctf_encoding(mapped, function="sRGB") if encode else mapped


def spectra_to_srgb(values, wavelength, illuminant="D65", tone="clip", *, exposure=0.0, adapt=False):
    """Encoded sRGB in [0, 1] of spectra ``(..., W)`` under an illuminant: ``(..., 3)``."""
    return xyz_to_srgb(
        spectra_to_xyz(values, wavelength, illuminant), illuminant, tone=tone, exposure=exposure, adapt=adapt
    )


def spectra_to_lab(values, wavelength, illuminant="D65"):
    """CIELAB relative to the perfect white under the same illuminant."""
    import colour

    xyz = spectra_to_xyz(values, wavelength, illuminant)
    return colour.XYZ_to_Lab(xyz, illuminant_xy(illuminant, wavelength))


def delta_e2000(lab_a, lab_b):
    """CIEDE2000 colour difference."""
    import colour

    return colour.delta_E(lab_a, lab_b, method="CIE 2000")
