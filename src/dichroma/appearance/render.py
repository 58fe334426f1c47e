"""Pictures of estimated objects under any light (SPEC §8; dissertation Fig. 6.4,
6.5, 6.10–6.12).

Everything is computed as spectra and only then turned into colour: a point
reflects ``E(λ) = Rd(λ)·cos θi + Rs·exp(−(α/σ)²)/cos θr`` (SPEC §2, F = G = 1,
the specular part flat in λ for a dielectric) times the illuminant. XYZ is
linear in the spectrum, so a picture is assembled from the XYZ of each point's
``Rd`` and of the perfect white: ``XYZ = cos θi·XYZ(Rd) + specular·XYZ(white)``,
which is why a highlight takes the illuminant's colour.
"""

from __future__ import annotations

import io
import struct
import zlib
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io.store import atomic_write
from ..models.geometry import cos_deg, is_lit
from ..models.reflection import MODEL_CODES, MODEL_DISTRIBUTION, reproduce
from ..status import FitStatus
from ..validation import check_choice, check_map_dims
from .colorimetry import spectra_to_xyz, xyz_to_srgb
from .plots import point_models


def _order(params):
    """The spatial dims in picture order: ``("pixel", "line")`` (rows along the slit, columns turntable lines)."""
    dims = params["specular_reflectance_point"].dims
    if len(dims) != 2:
        raise InputError(f"pictures need two spatial dims (line, pixel); the parameters have {dims}")
    return ("pixel", "line") if set(dims) == {"line", "pixel"} else dims[::-1]


def filled_bands(params, order, rd):
    """Which bands of ``rd``, the parameters' ``Rd`` as ``(…order, wavelength)``, pictures draw from
    their neighbours (:func:`_filled`): those without ``Rd``, and in a li2007 file those whose
    separation did not converge (``NOT_CONVERGED``: on a matte curve li2007's ``Rd`` drifts far
    below the truth; a full-curve fit that stopped at its iteration cap keeps a usable estimate)."""
    bad = ~np.isfinite(rd)
    status = params.get("status")
    if params.attrs.get("method") == "li2007" and status is not None and "wavelength" in status.dims:
        bad |= status.transpose(*order, "wavelength").values == FitStatus.NOT_CONVERGED
    return bad


def _filled(rd, wavelengths, bad):
    """``Rd`` (…, W) for pictures: a band marked ``bad`` (:func:`filled_bands`) takes the value
    interpolated along the wavelength from the point's other bands; a point with no other band
    keeps what it has (0 for NaN)."""
    mixed = bad.any(axis=-1) & ~bad.all(axis=-1)
    out = np.nan_to_num(rd)
    for index in zip(*np.nonzero(mixed), strict=True):
        good = ~bad[index]
        out[index] = np.where(good, out[index], np.interp(wavelengths, wavelengths[good], out[index][good]))
    return out


def require_maps(params) -> None:
    """Refuse parameters without the per-point maps pictures and materials read, naming the
    file they came from where it is known."""
    for name in ("diffuse_reflectance", "specular_reflectance_point", "roughness_point"):
        if name not in params:
            source = params.encoding.get("source")
            where = f"{source}: " if source else ""
            raise InputError(f"{where}the parameters lack {name!r}; give a file written by dichroma estimate")


def _maps(params):
    """Per-point arrays ``(pixel, line, …)``: XYZ-ready Rd, Rs, σ, and the tilt."""
    require_maps(params)
    order = _order(params)
    rd = params["diffuse_reflectance"].transpose(*order, "wavelength")
    rs = params["specular_reflectance_point"].transpose(*order).values
    sigma = params["roughness_point"].transpose(*order).values
    gloss = np.isfinite(rs) & np.isfinite(sigma) & (sigma > 0)
    # the measurement's tilt (a coordinate) or the one the fits estimated (a variable, perhaps per band),
    # else the tilt each fit used; per point, the median over the bands
    name = next((v for v in ("normal_tilt", "fitted_normal_tilt") if v in params.variables), None)
    if name is None:
        tilt = np.zeros(rs.shape)
    else:
        per_point = params[name].median("wavelength") if "wavelength" in params[name].dims else params[name]
        tilt = np.nan_to_num(per_point.broadcast_like(params["specular_reflectance_point"]).transpose(*order).values)
    n = None
    if "refractive_index" in params and np.isfinite(params["refractive_index"].values).any():
        index = params["refractive_index"].transpose(*order, "wavelength").values
        counts = np.isfinite(index).sum(axis=-1)
        n = np.where(counts > 0, np.nansum(index, axis=-1) / np.maximum(counts, 1), np.nan)  # mean over bands
    model = point_models(params, order)
    index_model = np.isin(model, [MODEL_CODES[m] for m in MODEL_DISTRIBUTION])
    if index_model.any():
        if n is None:  # no point got a lobe
            n = np.full(rs.shape, np.nan)
        # the lobe's magnitude is F(n, θd) itself; rs marks where it exists
        rs = np.where(index_model, np.where(np.isfinite(n), 1.0, 0.0), rs)
        n = np.where(index_model & ~np.isfinite(n), 1.5, n)
        gloss = gloss & (rs > 0)
    return (
        _filled(rd.values, rd["wavelength"].values, filled_bands(params, order, rd.values)),
        rd["wavelength"].values,
        np.where(gloss, rs, 0.0),
        np.where(gloss, sigma, 1.0),
        tilt,
        n,
        model,
        _second_lobe(params, order),
    )


def _second_lobe(params, order):
    """Per point, ``(Rs_2, σ_2)`` of the two-lobe model's broader lobe (NaN where none), or None."""
    if "roughness_2_point" not in params:
        return None
    return tuple(params[f"{name}_point"].transpose(*order).values for name in ("specular_reflectance_2", "roughness_2"))


def specular_term(light_deg, normal_tilt, rs, sigma, n=None, model="torrance-sparrow", second=None):
    """The specular term at a light position, on lit points, with θi = θL − τ,
    α = θL/2 − τ, θr = −τ: the lobe of :func:`dichroma.models.reflection.reproduce`.

    Torrance–Sparrow (SPEC §2): ``Rs·F(n, θi)·exp(−(α/σ)²)/cos θr``, ``F = 1``
    where ``n`` is None or NaN (the constant-Fresnel fits). ``model="microfacet"``:
    the calibrated lobe of :func:`dichroma.models.microfacet` with ``m = radians(σ)``
    and ``n`` where ``rs > 0`` (``rs`` marks the points with a lobe; its magnitude is
    ``F(n, θd)`` itself); ``"ggx"`` alike. ``model`` is a name or, per point, codes of
    :data:`dichroma.models.reflection.MODEL_CODES`; ``second`` the two-lobe model's
    ``(Rs_2, σ_2)``. Views at 85° or more from the normal get none."""
    grazing = np.abs(normal_tilt) >= 85.0  # grazing views: 1/cos θr blows up
    if isinstance(model, str):
        model = np.full(np.shape(rs), MODEL_CODES[model], np.int8)
    index_model = np.isin(model, [MODEL_CODES[m] for m in MODEL_DISTRIBUTION])
    rs = np.where(index_model & ~(np.asarray(rs) > 0), np.nan, rs)  # rs marks the points with a lobe
    rs2, sigma2 = (None, None) if second is None else second
    value = reproduce(
        np.array([float(light_deg)]), 0.0, rs, sigma, n=n, model=model, normal_tilt=normal_tilt, rs2=rs2, sigma2=sigma2
    )
    return np.where(grazing, 0.0, value[..., 0])


def _compose(xyz_diffuse, xyz_white, cos_i, specular, illuminant, tone, exposure, adapt):
    xyz = cos_i[..., None] * xyz_diffuse + specular[..., None] * xyz_white
    return xyz_to_srgb(xyz, illuminant, tone=tone, exposure=exposure, adapt=adapt), xyz


def opened_up(params, *, illuminant="D65", light_deg=None, tone="clip", exposure=0.0, adapt=False, linear=False):
    """The opened-up cylinder: rows are pixels along the slit, columns turntable steps.

    ``light_deg=None`` shows the diffuse colour (each point lit along its
    normal, no gloss); a light position adds the shading and the gloss the
    object shows there. Returns encoded sRGB ``(pixel, line, 3)`` in [0, 1], the
    first pixel in the bottom row (with ``linear=True``, also the XYZ it comes from).
    """
    rd, wl, rs, sigma, tilt, n, model, second = _maps(params)
    xyz_d = spectra_to_xyz(rd, wl, illuminant)
    xyz_w = spectra_to_xyz(np.ones(wl.size), wl, illuminant)
    if light_deg is None:
        cos_i, spec = np.ones(rs.shape), np.zeros(rs.shape)
    else:
        theta_i = light_deg - tilt
        cos_i = np.where(is_lit(theta_i), cos_deg(theta_i), 0.0)
        spec = specular_term(light_deg, tilt, rs, sigma, n, model, second)
    rgb, xyz = _compose(xyz_d, xyz_w, cos_i, spec, illuminant, tone, exposure, adapt)
    rgb, xyz = rgb[::-1], xyz[::-1]  # the first pixel along the slit at the bottom, as in the maps
    return (rgb, xyz) if linear else rgb


def cylinder(
    params,
    *,
    light_deg=30.0,
    view_deg=0.0,
    illuminant="D65",
    tone="reinhard",
    exposure=0.0,
    adapt=False,
    width=360,
    linear=False,
):
    """The scanned cylinder seen from ``view_deg`` (turntable angle facing the
    camera), lit from ``light_deg`` (from the camera direction, as the light
    positions of the measurement), orthographic. Returns sRGB ``(height, width, 3)``.

    Each screen column sees the surface at normal angle ``φ = asin(x)`` from the
    camera axis and the turntable angle ``view_deg + φ``; the scan's lines are
    taken to cover a full revolution (the ``turntable_angle`` coordinate when present).
    """
    rd, wl, rs, sigma, _, n, model, second = _maps(params)
    phi, line, seen, row = cylinder_lookup(params, view_deg, width)
    height = row.size

    xyz_d = spectra_to_xyz(rd, wl, illuminant)[row][:, line]  # (height, width, 3)
    xyz_w = spectra_to_xyz(np.ones(wl.size), wl, illuminant)
    theta_i = light_deg - phi
    cos_i = np.broadcast_to(np.where(is_lit(theta_i) & seen, cos_deg(theta_i), 0.0), (height, width))
    spec = (
        specular_term(
            light_deg,
            phi[None, :],
            rs[row][:, line],
            sigma[row][:, line],
            None if n is None else n[row][:, line],
            model[row][:, line],
            None if second is None else tuple(a[row][:, line] for a in second),
        )
        * seen
    )
    rgb, xyz = _compose(xyz_d, xyz_w, cos_i, spec, illuminant, tone, exposure, adapt)
    rgb, xyz = rgb[::-1], xyz[::-1]  # the first pixel along the slit at the bottom
    return (rgb, xyz) if linear else rgb


def turntable_angles(params, n_lines):
    """The turntable angle of each line (degrees): the ``turntable_angle`` coordinate, else
    ``n_lines`` steps over a full revolution."""
    if "turntable_angle" in params.coords:
        return np.asarray(params["turntable_angle"].values, dtype=float)
    return np.arange(n_lines) * 360.0 / n_lines


def cylinder_height(width, n_pixels, n_lines):
    """Height in pixels of :func:`cylinder`'s picture ``width`` pixels wide: the diameter spans
    ``n_lines/π`` texels and the height keeps that aspect, within 8 pixels and 2 widths (the
    viewer page frames its ``width`` mode with the same rule)."""
    return int(min(2 * width, max(8, round(n_pixels * width / max(n_lines / np.pi, 1e-9)))))


def cylinder_lookup(params, view_deg=0.0, width=360):
    """Where :func:`cylinder` looks: per screen column the normal angle ``φ`` (degrees), the line
    shown and whether the scan covered it; per picture row counted from the bottom, the pixel."""
    n_pixels, n_lines = params["specular_reflectance_point"].transpose(*_order(params)).shape
    angles = turntable_angles(params, n_lines)
    x = (np.arange(width) + 0.5) / width * 2.0 - 1.0
    phi = np.degrees(np.arcsin(x))
    azimuth = (view_deg + phi) % 360.0
    distance = np.abs((azimuth[:, None] - angles[None, :] + 180.0) % 360.0 - 180.0)
    line = np.argmin(distance, axis=1)
    step = float(np.median(np.diff(np.sort(angles)))) if n_lines > 1 else 360.0
    seen = distance[np.arange(width), line] <= step / 2 + 1e-9  # what the scan did not cover stays dark
    height = cylinder_height(width, n_pixels, n_lines)
    row = np.minimum((np.arange(height) * n_pixels) // height, n_pixels - 1)
    return phi, line, seen, row


def point_size(rgb, width=360):
    """The pixels per point that blow an opened-up picture (a pixel per point) up to about
    ``width`` pixels, each point a square."""
    return max(1, round(width / rgb.shape[1]))


def png_bytes(rgb, upscale=1):
    """8-bit RGB (or, with four channels, RGBA) PNG of an image in [0, 1], values rounded to the nearest code."""
    from PIL import Image

    image = np.repeat(np.repeat(np.clip(np.nan_to_num(np.asarray(rgb, dtype=float)), 0.0, 1.0), upscale, 0), upscale, 1)
    buffer = io.BytesIO()
    mode = "RGBA" if image.shape[-1] == 4 else "RGB"
    Image.fromarray(np.round(image * 255.0).astype(np.uint8), mode).save(buffer, format="png")
    return buffer.getvalue()


def save_png(rgb, path, upscale=1):
    """Write :func:`png_bytes` to ``path`` atomically; a path that cannot be written is an InputError."""
    return write_bytes(path, png_bytes(rgb, upscale))


def write_bytes(path, data):
    """Write ``data`` (a PNG or an HTML page) atomically. A directory in the way, or a file
    that does not begin as ``data`` does (a measurement named ``.png``, say), is refused."""
    return atomic_write(path, lambda tmp: tmp.write_bytes(data), signature=data[:5])


def save_png16(linear_rgb, path, *, scale=None):
    """16-bit linear RGB PNG (no transfer curve) of linear values ``(H, W, 3)``.

    Values are divided by ``scale`` (default: their maximum, written in the
    ``tEXt`` chunk as ``scale``) so the range of highlights is kept. Pillow
    writes 16-bit greyscale only, hence this small writer of the PNG format.
    """
    data = np.clip(np.nan_to_num(np.asarray(linear_rgb, dtype=float)), 0.0, None)
    scale = float(data.max()) or 1.0 if scale is None else float(scale)
    counts = np.round(np.clip(data / scale, 0.0, 1.0) * 65535).astype(">u2")
    height, width, _ = counts.shape
    raw = b"".join(b"\x00" + counts[r].tobytes() for r in range(height))

    def chunk(kind, body):
        return struct.pack(">I", len(body)) + kind + body + struct.pack(">I", zlib.crc32(kind + body) & 0xFFFFFFFF)

    png = (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", struct.pack(">IIBBBBB", width, height, 16, 2, 0, 0, 0))
        + chunk(b"tEXt", b"scale\x00" + f"{scale:.6g}".encode())
        + chunk(b"IDAT", zlib.compress(raw, 6))
        + chunk(b"IEND", b"")
    )
    return write_bytes(path, png)


#: What ``render_file`` pictures: a 3-D view, the opened-up scan (lit, or its diffuse
#: colour), or a map of one parameter.
#: The kinds that are maps, and the variable each shows (:func:`dichroma.appearance.plots.parameter_map`).
MAPS = {
    "rs": "specular_reflectance_point",
    "sigma": "roughness_point",
    "status": "status",
    "model": "model",
    "poor-fit": "poor_fit",
}
KINDS = ("cylinder", "opened", "diffuse", *MAPS)


def check_render_options(
    output,
    *,
    kind="cylinder",
    illuminant="D65",
    light_deg=30.0,
    view_deg=0.0,
    tone="reinhard",
    exposure=0.0,
    width=360,
    linear=None,
):
    """Check the options of :func:`render_file` before any work; raise :class:`InputError` naming the first wrong one.

    The messages name the options as the command line spells them (``--light-deg``)."""
    from .colorimetry import TONES, illuminant_spd

    output, linear = Path(output), None if linear is None else Path(linear)
    check_choice("kind", kind, KINDS)
    check_choice("tone", tone, TONES)
    if output.suffix.lower() != ".png" or (linear is not None and linear.suffix.lower() != ".png"):
        raise InputError(f"{output if output.suffix.lower() != '.png' else linear}: pictures are written as .png")
    for option, value in (("--light-deg", light_deg), ("--view-deg", view_deg), ("--exposure", exposure)):
        if not np.isfinite(value):
            raise InputError(f"{option} must be a finite number, got {value}")
    if abs(light_deg) > 180:
        raise InputError(f"--light-deg must be an angle within [-180, 180] degrees, got {light_deg:g}")
    if linear is not None and linear.resolve() == output.resolve():
        raise InputError(f"{linear}: --linear and -o name the same file; give the linear picture its own name")
    if width > 4096:
        raise InputError(f"--width {width} is more than 4096 pixels")
    if linear is not None and kind in MAPS:
        raise InputError("--linear writes the radiance of a picture; maps (--kind rs, sigma, status) have none")
    illuminant_spd(illuminant)  # a CSV that is missing or wrong fails here, not after the reading


def render_file(
    parameters,
    output,
    *,
    kind="cylinder",
    illuminant="D65",
    light_deg=30.0,
    view_deg=0.0,
    tone="reinhard",
    exposure=0.0,
    adapt=False,
    width=360,
    linear=None,
):
    """Picture the parameters file ``parameters`` (a path or a ``.zarr`` URL) as the PNG ``output`` (SPEC §8).

    Parameters
    ----------
    kind : {"cylinder", "opened", "diffuse", "rs", "sigma", "status", "model", "poor-fit"}
        :func:`cylinder` at ``light_deg`` seen from ``view_deg``; :func:`opened_up` at
        ``light_deg`` (``"opened"``) or its diffuse colour (``"diffuse"``), each point a
        square, the picture about ``width`` pixels wide; or a map of :data:`MAPS`.
    illuminant, tone, exposure, adapt
        As :func:`cylinder` (ignored by the maps).
    linear : path, optional
        Also write the linear sRGB radiance as a 16-bit PNG here (not for maps).

    Returns
    -------
    list of Path
        The files written.
    """
    from ..io.store import load, open_parameters

    check_render_options(
        output,
        kind=kind,
        illuminant=illuminant,
        light_deg=light_deg,
        view_deg=view_deg,
        tone=tone,
        exposure=exposure,
        width=width,
        linear=linear,
    )
    params = load(open_parameters(parameters), parameters)
    check_map_dims(params, "diffuse_reflectance", parameters, dims=None)
    if kind in MAPS:
        from .plots import parameter_map

        parameter_map(params, MAPS[kind], output)
        return [Path(output)]
    options = dict(illuminant=illuminant, tone=tone, exposure=exposure, adapt=adapt, linear=True)
    if kind == "cylinder":
        rgb, xyz = cylinder(params, light_deg=light_deg, view_deg=view_deg, width=width, **options)
    else:
        rgb, xyz = opened_up(params, light_deg=None if kind == "diffuse" else light_deg, **options)
    upscale = 1 if kind == "cylinder" else point_size(rgb, width)
    written = [save_png(rgb, output, upscale=upscale)]
    if linear is not None:
        radiance = xyz_to_srgb(xyz, illuminant, tone="none", encode=False, adapt=adapt)
        written.append(save_png16(np.repeat(np.repeat(radiance, upscale, 0), upscale, 1), linear))
    return written
