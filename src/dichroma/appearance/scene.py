"""What the exports share: the object as a mesh with texture coordinates, the parameters as
texel maps, and the one mapping of dichroma's lobes onto a renderer's microfacet BSDF.

Texel maps are ``(pixels, lines)`` images, one texel per point: row 0 is the last pixel
along the slit (the top of the object), column ``k`` the line nearest to the turntable angle
``k·360/lines`` (the line :func:`dichroma.appearance.render.cylinder` would show there). The
mesh is the unit cylinder about ``+y``, its turntable angle ``a`` at object angle ``a`` from
``+z`` towards ``+x``; ``u = (a + step/2)/360`` puts texel ``k`` over the angles nearest to
line ``k``, ``v = 0`` at the top, as glTF has it.

**Gloss.** A renderer's microfacet lobe is ``π·F·D·G/(4 cos θr)`` in dichroma's calibrated
units (the Cook–Torrance BRDF times ``π cos θi``; :func:`dichroma.models.reflection.microfacet`).
The microfacet fits (``microfacet``: Beckmann, ``ggx``) map onto it exactly: width
``m = radians(σ)``, index ``n``. The Gaussian lobe ``Rs·exp(−(α/σ)²)/cos θr`` (Torrance–Sparrow,
coloured, two-lobe) is matched at its peak: Beckmann's ``D(α) ≈ exp(−α²/m²)/(π m²)`` near
``α = 0`` gives the same peak and width with ``m = radians(σ)`` and ``F₀ = 4 m² Rs``, the
index whose normal-incidence Fresnel reflectance is that ``F₀``; away from the peak the two
differ by Beckmann's ``tan α`` for ``α``, the masking ``G`` and the Fresnel's rise towards
grazing incidence, and a two-lobe fit keeps its narrow lobe only.
"""

from __future__ import annotations

import numpy as np

from ..models.reflection import MODEL_CODES, fresnel_cos
from .colorimetry import spectra_to_xyz, xyz_to_srgb
from .render import _maps, cylinder_height, turntable_angles

#: The largest normal-incidence reflectance a matched Gaussian lobe is given (an index of about 39).
F0_LIMIT = 0.9


def texel_lines(params):
    """Per texel column, the line shown there; and the step between turntable angles (degrees)."""
    n_lines = params.sizes["line"]
    angles = turntable_angles(params, n_lines)
    centres = np.arange(n_lines) * 360.0 / n_lines
    distance = np.abs((centres[:, None] - angles[None, :] + 180.0) % 360.0 - 180.0)
    step = float(np.median(np.diff(np.sort(angles)))) if n_lines > 1 else 360.0
    return np.argmin(distance, axis=1), step


def texels(values, lines):
    """``(pixel, line, …)`` per point → the texel map: the last pixel on top, columns through ``lines``."""
    return np.asarray(values)[::-1][:, lines]


def index_from_f0(f0):
    """The dielectric index whose normal-incidence Fresnel reflectance is ``f0``: ``(1 + √F₀)/(1 − √F₀)``."""
    root = np.sqrt(np.clip(f0, 0.0, F0_LIMIT))
    return (1.0 + root) / (1.0 - root)


def gloss(params):
    """Per point ``(pixel, line)``: the microfacet ``width`` m (radians), index ``eta`` and
    ``f0`` of the lobe (0 where none), the distribution (``beckmann`` or ``ggx``, the commoner
    among the glossy points) and whether each point's mapping is exact (a microfacet fit)."""
    _, _, rs, sigma, _, n, model, _ = _maps(params)
    width = np.radians(np.where(rs > 0, sigma, 1.0))
    microfacet = np.isin(model, [MODEL_CODES["microfacet"], MODEL_CODES["ggx"]])
    glossy = (rs > 0) & (model > 0)
    n = np.full(rs.shape, np.nan) if n is None else n
    f0 = np.where(microfacet, fresnel_cos(np.where(microfacet & np.isfinite(n), n, 1.0), 1.0), 4 * width**2 * rs)
    f0 = np.where(glossy, np.clip(f0, 0.0, F0_LIMIT), 0.0)
    eta = np.where(microfacet & np.isfinite(n), n, index_from_f0(f0))
    ggx = (model == MODEL_CODES["ggx"]) & glossy
    distribution = "ggx" if ggx.sum() > (glossy & ~ggx).sum() else "beckmann"
    return {"width": width, "eta": eta, "f0": f0, "distribution": distribution, "exact": microfacet & glossy}


def diffuse_rgb(params, illuminant="D65", relative=False):
    """Per point ``(pixel, line, 3)``: the linear sRGB of ``Rd`` under the illuminant (white: Y = 1,
    no adaptation, as the pictures show it); ``relative``: over the white's own, channel by channel."""
    rd, wl, *_ = _maps(params)
    rgb = lambda spectra: xyz_to_srgb(spectra_to_xyz(spectra, wl, illuminant), illuminant, tone="none", encode=False)  # noqa: E731
    return rgb(rd) / rgb(np.ones(wl.size)) if relative else rgb(rd)


def cylinder_mesh(params, width=360, segments=None):
    """The unit cylinder about ``+y``, as high as :func:`dichroma.appearance.render.cylinder`
    frames it at ``width``: positions, normals, UVs ``(V, 3|2)`` and triangles ``(T, 3)``."""
    n_pixels, n_lines = params.sizes["pixel"], params.sizes["line"]
    half = cylinder_height(width, n_pixels, n_lines) / width
    _, step = texel_lines(params)
    segments = segments or max(360, 4 * n_lines)
    a = np.radians(-step / 2.0 + np.arange(segments + 1) * 360.0 / segments)  # a seam: u = 0 and 1 apart
    u = np.arange(segments + 1) / segments
    ring = np.stack([np.sin(a), np.zeros_like(a), np.cos(a)], axis=-1)
    positions = np.concatenate([ring + [0.0, -half, 0.0], ring + [0.0, half, 0.0]])
    normals = np.concatenate([ring, ring])
    uvs = np.concatenate([np.stack([u, np.ones_like(u)], -1), np.stack([u, np.zeros_like(u)], -1)])
    j = np.arange(segments)
    bottom, top = j, j + segments + 1
    faces = np.concatenate([np.stack([bottom, bottom + 1, top + 1], -1), np.stack([bottom, top + 1, top], -1)])
    return positions, normals, uvs, faces, half
