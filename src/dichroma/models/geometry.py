"""In-plane measurement geometry (SPEC §1, dissertation Chapter 4).

The camera is fixed, the light moves in the plane holding the camera axis and
the surface normal. ``light`` is the light position θL (degrees from the camera
axis) and ``normal_tilt`` the tilt τ of the normal from the camera axis. Every
function broadcasts: ``light`` of shape ``(J,)`` and ``normal_tilt`` of shape
``(...,)`` or ``(..., 1)`` give angles of shape ``(..., J)`` when the caller
adds the trailing axis (see :func:`tilt_column`).
"""

from __future__ import annotations

import numpy as np

from .curves import run_containing


def tilt_column(normal_tilt) -> np.ndarray:
    """Return ``normal_tilt`` as an array with a trailing length-1 axis, so it
    broadcasts against curves ``(..., J)``. ``None`` means τ = 0."""
    if normal_tilt is None:
        return np.zeros((1,))
    return np.asarray(normal_tilt, dtype=float)[..., np.newaxis]


def incidence_angle(light, normal_tilt=0.0):
    """θi = θL − τ, the angle between the normal and the light (degrees)."""
    return np.asarray(light, dtype=float) - normal_tilt


def view_angle(light, normal_tilt=0.0):
    """θr = −τ, the angle between the normal and the camera (degrees).

    Broadcast to the shape of ``light`` so it can stand beside the other angles.
    """
    _, tilt = np.broadcast_arrays(np.asarray(light, dtype=float), np.asarray(normal_tilt, dtype=float))
    return -tilt


def half_angle(light, normal_tilt=0.0):
    """α = θL/2 − τ, the angle between the normal and the half-vector H (degrees)."""
    return np.asarray(light, dtype=float) / 2.0 - normal_tilt


def microfacet_incidence(light):
    """θd = θL/2, the angle between the light and H, i.e. the incidence on the
    microfacet that mirrors the light into the camera (degrees)."""
    return np.asarray(light, dtype=float) / 2.0


def is_lit(theta_i):
    """True where the sample receives light: ``|θi| < 90°``.

    ``|θi| = 90°`` counts as unlit: ``cos 90°`` is 6e-17 in floating point,
    not 0, and letting those samples into the log-domain fits ruins them.
    """
    return np.abs(np.asarray(theta_i, dtype=float)) < 90.0


def cos_deg(angle_deg):
    """Cosine of an angle given in degrees."""
    return np.cos(np.radians(angle_deg))


def per_tilt(tilt):
    """The distinct tilts of points ``tilt`` (any shape, N values) and each point's index among
    them (N,): angles of the scan computed once per distinct tilt and gathered give the values
    of the direct computation, element by element. Those of a scan come from its geometry or
    the peaks and take a few values each block; a per-point array over the light positions
    costs a pass over memory for every operation that makes it."""
    taus, which = np.unique(np.asarray(tilt, dtype=float).reshape(-1), return_inverse=True)
    return taus, which.reshape(-1)


def lit_cosines(incidence, tilt):
    """``cos θi`` where lit, 0 elsewhere, for curves ``(N, J)`` of tilts ``tilt`` (N,)
    (:func:`per_tilt`: the cosines of every curve made a nonlinear fit 4 % slower)."""
    taus, which = per_tilt(tilt)
    theta_i = incidence_angle(incidence, taus[:, np.newaxis])
    return np.where(is_lit(theta_i), cos_deg(theta_i), 0.0)[which]


def lit_samples(incidence, tilt):
    """:func:`is_lit` of every light position ``(N, 1, J)`` for points of tilts ``tilt`` (N,)
    (:func:`per_tilt`)."""
    taus, which = per_tilt(tilt)
    return is_lit(incidence_angle(incidence, taus[:, np.newaxis]))[which][:, np.newaxis, :]


def tilt_from_centre(centre):
    """τ = centre/2: the tilt that puts the specular peak centre at θL = 2τ
    (the dissertation's remedy for unknown normals, SPEC §1, §5.1)."""
    return np.asarray(centre, dtype=float) / 2.0


def mask_centre(mask, incidence):
    """Midpoint of the smallest and largest light position where ``mask`` (N, J) is True."""
    low = np.where(mask, incidence, np.inf).min(axis=1)
    high = np.where(mask, incidence, -np.inf).max(axis=1)
    return (low + high) / 2.0


def peak_centre(values, incidence, saturated=None):
    """Light position of the centre of each curve's peak (SPEC §1), degrees.

    The peak is the first argmax of the curve ``(N, J)``. When that sample is
    flagged saturated, the centre is the midpoint of the light positions of the
    contiguous flagged run around it; otherwise the midpoint of the contiguous
    run of samples equal to the maximum (a single sample when the maximum is unique).
    """
    first = np.argmax(values, axis=1)
    top = np.take_along_axis(values, first[:, None], axis=1)
    plateau = values == top
    if saturated is not None:
        flagged = np.take_along_axis(saturated, first[:, None], axis=1)
        plateau = np.where(flagged, saturated, plateau)
    return mask_centre(run_containing(plateau, first), incidence)
