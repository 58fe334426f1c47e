"""The interactive viewer: one self-contained HTML page that relights the scanned
object with WebGL2 (issue 19; the dissertation's future work, Sec. 8.2).

The page holds the parameters themselves, not colours: each point's ``Rd(λ)``
(half floats, four bands per texel), its gloss (``Rs``, ``σ``, ``n``, model, the
two-lobe model's second lobe) and, per illuminant, the ``(W, 3)`` matrix taking a
spectrum on the bands to XYZ that :func:`dichroma.appearance.colorimetry.spectra_to_xyz`
uses. The fragment shader forms ``XYZ = cos θi·XYZ(Rd) + specular·XYZ(white)`` per
pixel exactly as :func:`dichroma.appearance.render.cylinder` does, in vector form
(which is the in-plane geometry when light and camera lie in the horizontal
plane), then the same sRGB matrix, exposure, tone curve and encoding. A CSV
spectrum dropped onto the page is turned into such a matrix by the page (linear
interpolation onto 1 nm and the CIE 1931 2° functions, which colour-science's ASTM
E308 tables approximate closely).

The page's script and style are package data (``web/viewer.js``, ``web/viewer.css``);
this module only packs the data and fills the template.
"""

from __future__ import annotations

import base64
import html
import json
import re
from importlib import resources
from pathlib import Path

import numpy as np

from .._version import __version__
from ..errors import InputError
from ..models.reflection import MODEL_CODES
from ..status import FitStatus
from ..validation import check_map_dims, check_same_points
from .colorimetry import (
    ALIASES,
    NAMED,
    OBSERVER,
    TONES,
    band_weights,
    colour_wavelengths,
    illuminant_spd,
    illuminant_xy,
)
from .render import _maps, _order, filled_bands, turntable_angles, write_bytes

#: The illuminants a page lists first; it offers every colour-science illuminant that covers the
#: bands after them (more with ``illuminants=``; a CSV can be chosen or dropped on the page).
ILLUMINANTS = NAMED


def all_illuminants(extra=()):
    """:data:`ILLUMINANTS`, then colour-science's other illuminants, then ``extra``, each once."""
    import colour

    named = [k for k in colour.SDS_ILLUMINANTS if k not in {ALIASES.get(n, n) for n in ILLUMINANTS}]
    return tuple(dict.fromkeys((*ILLUMINANTS, *named, *map(str, extra))))


#: The state a page starts in, and the names of its URL fragment (``#light=30&tone=clip``).
DEFAULTS = {
    "light": 30.0,  # light azimuth from the camera's home direction, degrees (render's --light-deg)
    "elevation": 0.0,  # light elevation above the horizontal plane, degrees
    "view": 0.0,  # turntable angle facing the camera (render's --view-deg): the object's rotation
    "orbit": 0.0,  # the camera's azimuth about the object's axis, degrees
    "pitch": 0.0,  # the camera's elevation, degrees
    "zoom": 1.0,
    "illuminant": "D65",
    "exposure": 0.0,
    "tone": "reinhard",
    "terms": "both",  # diffuse, specular or both
    "adapt": 0,  # 1: white-balance to the illuminant (CAT02), as render --adapt
}
TERMS = ("both", "diffuse", "specular")


def _b64(array, dtype):
    return base64.b64encode(np.ascontiguousarray(array, dtype=dtype).tobytes()).decode("ascii")


def _texels(values, fill=0.0):
    """``(P, L, B)`` → ``(ceil(B/4), P, L, 4)``: four bands per RGBA texel, layer by layer, padded with ``fill``."""
    p, lines, b = values.shape
    layers = -(-b // 4)
    padded = np.full((p, lines, layers * 4), fill, dtype=float)
    padded[..., :b] = values
    return padded.reshape(p, lines, layers, 4).transpose(2, 0, 1, 3)


def _illuminant_matrices(wavelength, names):
    """Per illuminant that covers the bands: its ``(B, 3)`` XYZ weights (white: Y = 1) and the
    XYZ → linear sRGB matrix of ``adapt=True`` (CAT02 from its white to D65), as flat lists."""
    import colour

    out, skipped = {}, []
    for name in names:
        try:
            illuminant_spd(name)
            weights = band_weights(wavelength, name)
            white = illuminant_xy(name)
        except InputError:
            skipped.append(str(name))
            continue
        label = Path(str(name)).stem if str(name).lower().endswith(".csv") else str(name)
        adapted = colour.XYZ_to_sRGB(np.eye(3), illuminant=white, apply_cctf_encoding=False).T
        out[label] = {"weights": np.round(weights, 9).ravel().tolist(), "adapted": adapted.tolist()}
    return out, skipped


def _srgb_matrix():
    """XYZ → linear sRGB (D65 white, no adaptation) as colour-science's ``XYZ_to_sRGB`` computes it."""
    import colour

    white = colour.CCS_ILLUMINANTS[OBSERVER]["D65"]
    # each row of the identity is one XYZ primary, so the result holds the matrix's columns
    return colour.XYZ_to_sRGB(np.eye(3), illuminant=white, apply_cctf_encoding=False).T.tolist()


def _d65_xy():
    import colour

    return np.asarray(colour.CCS_ILLUMINANTS[OBSERVER]["D65"], float).tolist()


def _cmfs():
    import colour

    cmfs = colour.MSDS_CMFS[OBSERVER]
    return {"start": float(cmfs.wavelengths[0]), "values": np.round(cmfs.values, 7).ravel().tolist()}


def _per_point(params, order, name):
    """A per-point variable, flat in the order of the textures, or None when absent."""
    return params[name].transpose(*order).values.ravel() if name in params else None


def payload(params, *, illuminants=None, required=(), title="dichroma viewer", geometry=None):
    """Everything the page needs, as JSON-ready values (arrays as base64 of little-endian numbers).
    The illuminants ``required`` must cover the bands; the others of ``illuminants`` that do
    not are left out, and listed."""
    check_map_dims(params, "diffuse_reflectance", title, dims=None)
    rd, wl, rs, sigma, _, n, model, second = _maps(params)
    order = _order(params)
    n_pixels, n_lines, n_bands = rd.shape
    if np.abs(rd).max(initial=0.0) > 60000:
        raise InputError(f"{title}: diffuse reflectance beyond 60000 cannot be packed as half floats")
    angles = turntable_angles(params, n_lines)
    if not np.isfinite(angles).all():
        raise InputError(f"{title}: its turntable_angle coordinate holds values that are not numbers")
    sort = np.argsort(angles % 360.0, kind="stable")
    sorted_angles = (angles % 360.0)[sort]
    step = float(np.median(np.diff(np.sort(angles)))) if n_lines > 1 else 360.0
    illuminants = all_illuminants() if illuminants is None else illuminants
    colour_wavelengths(wl)
    for name in required:  # asked for by name: each must cover the bands (the built-in list may skip some)
        band_weights(wl, name)
    matrices, skipped = _illuminant_matrices(wl, illuminants)
    if not matrices:
        raise InputError(f"none of the illuminants {', '.join(map(str, illuminants))} covers {wl[0]:g}–{wl[-1]:g} nm")
    index = np.full(rs.shape, -1.0) if n is None else np.where(np.isfinite(n), n, -1.0)
    gloss = np.stack([rs, sigma, index, model.astype(float)], axis=-1)
    rs2, sigma2 = (np.zeros(rs.shape), np.ones(rs.shape)) if second is None else second
    lobe2 = np.isfinite(rs2) & np.isfinite(sigma2) & (sigma2 > 0)
    gloss2 = np.stack([np.where(lobe2, rs2, 0.0), np.where(lobe2, sigma2, 1.0), *np.zeros((2,) + rs.shape)], axis=-1)
    status = params["status"].transpose(*order, "wavelength").values if "status" in params else None
    info = {
        name: _b64(values, "<f4")
        for name, var in (
            ("rs", "specular_reflectance_point"),
            ("rs_sd", "specular_reflectance_point_sd"),
            ("sigma", "roughness_point"),
            ("sigma_sd", "roughness_point_sd"),
            ("rs2", "specular_reflectance_2_point"),
            ("sigma2", "roughness_2_point"),
        )
        if (values := _per_point(params, order, var)) is not None
    }
    if n is not None:
        info["n"] = _b64(n.ravel(), "<f4")
    if "diffuse_reflectance_sd" in params:
        rd_sd = params["diffuse_reflectance_sd"].transpose(*order, "wavelength").values
        info["rd_sd"] = _b64(rd_sd, "<f2")
    if status is not None:
        info["status"] = _b64(np.nan_to_num(status, nan=int(FitStatus.INVALID_INPUT)).astype(np.uint8), "u1")
    filled = filled_bands(params, order, params["diffuse_reflectance"].transpose(*order, "wavelength").values)
    if filled.any():  # the bands drawn from their neighbours, which the point's panel counts
        info["filled"] = _b64(filled.astype(np.uint8), "u1")
    geometry = {k: v for k, v in (geometry or {}).items() if not (isinstance(v, float) and not np.isfinite(v))}
    return {
        "title": str(title),
        "software": f"dichroma {__version__}",
        "pixels": int(n_pixels),
        "lines": int(n_lines),
        "bands": int(n_bands),
        "layers": int(-(-n_bands // 4)),
        "wavelength": np.asarray(wl, float).tolist(),
        "angles": sorted_angles.tolist(),
        "angle_lines": sort.astype(int).tolist(),
        "line_angles": angles.tolist(),
        "step": step,
        "rd": _b64(_texels(rd), "<f2"),
        "gloss": _b64(gloss, "<f4"),
        "gloss2": _b64(gloss2, "<f4"),
        "info": info,
        "illuminants": matrices,
        "aliases": {**ALIASES, **{v: k for k, v in ALIASES.items()}},
        "skipped_illuminants": skipped,
        "xyz_to_rgb": _srgb_matrix(),
        "d65_xy": _d65_xy(),
        "cmfs": _cmfs(),
        "models": {str(code): name for name, code in MODEL_CODES.items()},
        "statuses": {str(int(s)): s.name for s in FitStatus},
        "tones": list(TONES),
        "terms": list(TERMS),
        "defaults": DEFAULTS,
        "geometry": geometry,
    }


def page(params, **options) -> str:
    """The viewer page (HTML text) of the parameters ``params``."""
    data = payload(params, **options)
    web = resources.files("dichroma.appearance") / "web"
    template = (web / "viewer.html").read_text(encoding="utf-8")
    # JSON inside <script>: "<" escaped, so no string from a file can close the element
    text = json.dumps(data, allow_nan=False, separators=(",", ":")).replace("<", "\\u003c")
    fills = {
        "@TITLE@": html.escape(data["title"]),
        "@CSS@": (web / "viewer.css").read_text(encoding="utf-8"),
        "@SCRIPT@": (web / "viewer.js").read_text(encoding="utf-8"),
        "@DATA@": text,
    }
    # one pass: what is filled in (a title, say) is never searched for the other keys
    return re.sub("|".join(map(re.escape, fills)), lambda match: fills[match.group(0)], template)


def check_view_options(output, illuminants=()):
    """Check the options of :func:`view_file` before any reading."""
    if Path(output).suffix.lower() not in (".html", ".htm"):
        raise InputError(f"{output}: the viewer is written as .html")
    for name in illuminants:
        illuminant_spd(name)  # a CSV that is missing or wrong fails here


def view_file(parameters, output, *, measurement=None, illuminants=()) -> Path:
    """Write the viewer page of the parameters file ``parameters`` (a path or ``.zarr`` URL) to ``output``.

    ``measurement`` (optional) adds the scan's geometry (shape, radius) to the page's
    caption; ``illuminants`` adds names or CSV files to the page's list."""
    from ..io.store import load, open_measurement, open_parameters

    check_view_options(output, illuminants)
    params = load(open_parameters(parameters), parameters)
    geometry = {}
    if measurement is not None:
        scan = open_measurement(measurement)
        check_same_points(params, scan, str(parameters), str(measurement), dims=("line", "pixel"))
        attrs = scan.attrs
        geometry = {key: attrs[key] for key in ("shape", "radius") if key in attrs}
        geometry = {k: (float(v) if isinstance(v, int | float | np.number) else str(v)) for k, v in geometry.items()}
    title = Path(str(parameters)).name
    text = page(params, illuminants=all_illuminants(illuminants), required=illuminants, title=title, geometry=geometry)
    return write_bytes(output, text.encode("utf-8"))
