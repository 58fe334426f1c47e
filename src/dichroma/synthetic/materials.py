"""Measured materials as a source: what a rig would record of a real surface.

A measured isotropic BRDF ``f`` (the RGL material database's ``*_rgb.bsdf`` files,
read by Mitsuba 3's ``measured`` plugin) is sampled along the scan geometry of
SPEC §1: in the plane of light and camera, the light at θL, the camera at 0°, the
normal tilted by τ, so that ``θi = θL − τ`` and ``θr = −τ``. In calibrated units
(SPEC §0) the surface reads ``E = π · f(ωi, ωr) · cos θi`` (a white Lambertian
reflector lit along its normal reads 1). The instrument's noise and ceiling are
added as for the model's curves (:func:`dichroma.synthetic.measurements.degrade`).

Mitsuba is an optional dependency: ``pip install 'dichroma[measured]'``.
"""

from __future__ import annotations

from functools import cache
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validation import check_incidence, check_tilt_range
from .measurements import DISSERTATION_INCIDENCE, measurement_dataset

#: The Mitsuba variant that evaluates RGB measured materials, one direction at a time.
VARIANT = "scalar_rgb"


@cache
def rgb_wavelengths() -> np.ndarray:
    """Where the channels of an RGB material stand on the wavelength axis (nm, increasing:
    blue, green, red): the dominant wavelengths of the sRGB primaries under D65, from
    colour-science (464, 549 and 611 nm)."""
    import colour

    space = colour.RGB_COLOURSPACES["sRGB"]
    wavelengths = [float(colour.dominant_wavelength(xy, space.whitepoint)[0]) for xy in space.primaries]
    return np.array(wavelengths[::-1])


def rgb_channels(wavelengths) -> np.ndarray:
    """The channel (0, 1, 2: blue, green, red) that stands for each wavelength when an RGB
    material is seen as a spectrum: the one whose :func:`rgb_wavelengths` is nearest, so the
    spectrum is piecewise constant with steps halfway between them (506.5 and 580 nm)."""
    centres = rgb_wavelengths()
    return np.searchsorted((centres[1:] + centres[:-1]) / 2, np.asarray(wavelengths, dtype=float))


def _bsdf(path):
    """The measured BSDF of ``path``, through Mitsuba 3; errors name the file and the fix."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such measured material file")
    if not path.name.endswith("_rgb.bsdf"):
        raise InputError(f"{path}: a measured material must be an RGL RGB file (*_rgb.bsdf)")
    try:
        import mitsuba as mi
    except ImportError:
        raise InputError(
            f"{path}: reading measured materials needs Mitsuba 3: pip install 'dichroma[measured]'"
        ) from None
    mi.set_variant(VARIANT)
    try:
        return mi, mi.load_dict({"type": "measured", "filename": str(path)})
    except Exception as exc:  # Mitsuba raises its own RuntimeErrors on a bad file
        raise InputError(f"{path}: Mitsuba cannot read it as a measured material ({exc})") from None


def _in_plane(angle):
    """The unit vector at ``angle`` degrees from the normal in the plane of light and camera, as
    ``(x, y, z)`` with y = −0.0 and, at 0°, x = −0.0.

    Mitsuba's ``measured`` plugin leaves its symmetry reduction unset for isotropic materials
    (mitsuba3 pull request 1850): as the uninitialised integer happens to be, it mirrors both
    directions' x where the sign bit of the first direction's y (or, for the value 4, of its x)
    is clear. With y = +0.0 the curves depended on what the process had done before, by up to
    20 % (the data are not mirror-symmetric); y = −0.0 rules that out for every value but 4,
    and 4 too where the camera's x ≤ −0.0 (τ ≥ 0)."""
    x = np.sin(np.radians(angle)) if angle != 0 else -0.0
    return float(x), -0.0, float(np.cos(np.radians(angle)))


def material_curves(path, incidence=DISSERTATION_INCIDENCE, normal_tilt=0.0) -> np.ndarray:
    """Clean reflection curves of a measured material along the scan geometry.

    Parameters
    ----------
    path : str or Path
        An RGL ``*_rgb.bsdf`` file.
    incidence : array_like, shape (J,)
        Light positions θL in degrees, increasing.
    normal_tilt : array_like, shape (...)
        τ of each point in degrees, within (−90°, 90°).

    Returns
    -------
    ndarray, shape (..., 3, J)
        ``E = π f(ωi, ωr) cos θi`` per channel, in the order of :func:`rgb_wavelengths`
        (blue, green, red); 0 where the light is behind the surface (``|θi| ≥ 90°``).
    """
    mi, bsdf = _bsdf(path)
    incidence = check_incidence(incidence)
    tilt = np.asarray(normal_tilt, dtype=float)
    check_tilt_range("normal_tilt", tilt)
    taus, where = np.unique(tilt.ravel(), return_inverse=True)
    context = mi.BSDFContext()
    curves = np.zeros((taus.size, 3, incidence.size))
    for k, tau in enumerate(taus):
        # f is reciprocal: the camera's direction goes in, the light's out, and eval
        # returns f · cos θi, the cosine of the second direction
        si = mi.SurfaceInteraction3f()
        si.wi = mi.Vector3f(*_in_plane(-tau))
        for j, theta_i in enumerate(incidence - tau):
            if abs(theta_i) >= 90:
                continue
            value = bsdf.eval(context, si, mi.Vector3f(*_in_plane(theta_i)))
            curves[k, :, j] = np.pi * np.array([value[2], value[1], value[0]])  # blue, green, red
    return curves[where].reshape(tilt.shape + (3, incidence.size))


def material_measurement(
    path,
    *,
    incidence=DISSERTATION_INCIDENCE,
    shape=(1, 3),
    normal_tilt=0.0,
    noise=0.01,
    noise_model="uniform",
    saturation=None,
    seed=None,
):
    """A measurement (SPEC §9) of a measured material: every point of ``shape`` the same
    surface, at its own tilt, with the noise and ceiling of :func:`measurement`.

    Parameters
    ----------
    path : str or Path
        An RGL ``*_rgb.bsdf`` file; its name goes to the ``material`` attribute.
    incidence, shape, normal_tilt, noise, noise_model, saturation, seed
        As :func:`dichroma.synthetic.measurements.measurement`: the default is 1 % noise
        of each curve's peak, no ceiling.

    Returns
    -------
    xarray.Dataset
        ``reflection``, ``saturated`` and ``noise_sd`` over ``line``, ``pixel``, the three
        channels' ``wavelength`` (:func:`rgb_wavelengths`) and ``incidence``.
    """
    shape = tuple(int(s) for s in shape)
    if len(shape) != 2 or min(shape) < 1:
        raise InputError(f"shape must be (lines, pixels) with both at least 1, got {shape}")
    tilt = np.broadcast_to(np.asarray(normal_tilt, dtype=float), shape)
    incidence = check_incidence(incidence)
    clean = material_curves(path, incidence, tilt)
    return measurement_dataset(
        clean, rgb_wavelengths(), incidence, tilt, noise=noise, noise_model=noise_model, saturation=saturation,
        seed=seed, title="dichroma measurement of a measured material", attrs={"material": Path(path).name},
    )  # fmt: skip
