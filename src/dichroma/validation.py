"""Checks at the public boundary: shapes, ordering, finiteness, choices.

Each failed check raises :class:`~dichroma.InputError` saying what was received
and what was expected. Kernels behind the boundary assume these hold.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np

from .errors import DichromaWarning, InputError


def check_choice(name, value, choices):
    """Raise unless ``value`` is one of ``choices``, listing them."""
    if value not in choices:
        raise InputError(f"{name} must be one of {', '.join(map(repr, choices))}; got {value!r}")


def check_positive(name, value):
    """Raise unless ``value`` is a finite positive number."""
    if isinstance(value, bool) or not (np.isfinite(value) and value > 0):
        raise InputError(f"{name} must be a positive finite number, got {value!r}")


#: Thresholds of the separation (SPEC §4.1), in the order the compiled kernel numbers them.
THRESHOLDS = ("mean", "half", "max")


def separation_options(threshold, specular_threshold, tol, max_iter):
    """The separation's options (SPEC §4), checked, as keyword arguments of the kernel."""
    check_choice("threshold", threshold, THRESHOLDS)
    if not np.isfinite(specular_threshold) or specular_threshold < 0:
        raise InputError(
            "specular_threshold (--specular-threshold) must be a finite number of at least 0 "
            f"(reflection units), got {specular_threshold!r}"
        )
    check_positive("tol", tol)
    if isinstance(max_iter, bool) or int(max_iter) != max_iter or max_iter < 2:
        raise InputError(
            "max_iter (--max-iter) must be an integer of at least 2 (the stopping rule compares two "
            f"iterations), got {max_iter!r}"
        )
    return dict(
        threshold=threshold, specular_threshold=float(specular_threshold), tol=float(tol), max_iter=int(max_iter)
    )


def parse_fresnel(fresnel):
    """``fresnel=`` of the specular fit: ``None`` (also ``"none"``) for F = 1,
    ``"estimate"`` for the n grid, or a known refractive index (number or text) > 1."""
    if isinstance(fresnel, bool):
        raise InputError(f"fresnel must be None, 'estimate' or a refractive index, got {fresnel!r}")
    if fresnel is None or (isinstance(fresnel, str) and fresnel.strip().lower() == "none"):
        return None
    if isinstance(fresnel, str):
        if fresnel.strip().lower() == "estimate":
            return "estimate"
        try:
            fresnel = float(fresnel)
        except ValueError:
            raise InputError(f"fresnel must be 'none', 'estimate' or a refractive index, got {fresnel!r}") from None
    index = np.asarray(fresnel, dtype=float)
    if not (np.isfinite(index).all() and (index > 1).all()):
        raise InputError(
            f"a refractive index given as fresnel must be finite and above 1 (F(1, 0°) = 0), got {fresnel!r}"
        )
    return float(index) if index.ndim == 0 else index


def check_floor(floor):
    """The relative floor of SPEC §5.2: ``None`` or a fraction in [0, 1)."""
    if floor is not None and (isinstance(floor, bool) or not 0 <= floor < 1):
        raise InputError(f"--floor must be at least 0 and below 1 (or not given), got {floor!r}")
    return None if floor is None else float(floor)


#: Light positions all within ± this many degrees (and spanning more than one) look like radians:
#: π/2 as written by hand (1.5708, 1.571, 1.6) is a little above π/2.
RADIANS_LIKE = 1.6


def check_incidence(incidence, name="incidence"):
    """Light positions: 1-D, finite, strictly increasing, within [−180°, 180°]."""
    incidence = np.asarray(incidence, dtype=float)
    if incidence.ndim != 1 or incidence.size < 3:
        raise InputError(
            f"{name} must be a 1-D array of at least 3 light positions (degrees), got shape {incidence.shape}"
        )
    if not np.isfinite(incidence).all():
        raise InputError(f"{name} holds NaN or infinite values")
    if not (np.diff(incidence) > 0).all():
        bad = int(np.flatnonzero(np.diff(incidence) <= 0)[0])
        raise InputError(
            f"{name} must be strictly increasing; position {bad + 1} ({incidence[bad + 1]}°) "
            f"does not exceed position {bad} ({incidence[bad]}°)"
        )
    if np.abs(incidence).max() > 180:
        raise InputError(f"{name} must be in degrees within [-180, 180]; got values up to {np.abs(incidence).max()}")
    warn_if_radians(incidence)
    return incidence


def warn_if_radians(incidence) -> None:
    """A :class:`DichromaWarning` where the light positions look like radians (all within
    ±:data:`RADIANS_LIKE`, spanning more than one); the same text wherever they are read (a
    manifest, the measurement calibrate writes from it), so the command line says it once."""
    incidence = np.asarray(incidence, dtype=float)
    if incidence.size and np.abs(incidence).max() <= RADIANS_LIKE and np.ptp(incidence) > 1.0:
        warnings.warn(
            f"the light positions span only {incidence.min():.4g} to "
            f"{incidence.max():.4g}; they are in degrees (SPEC §0): were radians given?",
            DichromaWarning,
            stacklevel=1,
        )


#: Elements from which :func:`check_finite` counts in compiled code first (no temporary mask).
COMPILED_CHECK = 1 << 20


def _large_floats(values):
    """Whether ``values`` is a plain float array large enough to be checked in compiled code."""
    return type(values) is np.ndarray and values.size >= COMPILED_CHECK and values.dtype in (np.float32, np.float64)


#: Largest magnitude of a sample taken as a measurement: reflection values are of order 1
#: (calibrated) or hundreds (the dissertation's counts); beyond it a curve is not fitted
#: (INVALID_INPUT), as one with NaN, rather than overflowing the fits' squares.
MAX_MAGNITUDE = 1e30


def beyond_magnitude(values) -> bool:
    """Whether ``values`` holds a finite sample beyond ±:data:`MAX_MAGNITUDE` (two passes, no temporary)."""
    values = np.asarray(values)
    return bool(values.size) and bool(np.nanmax(values) > MAX_MAGNITUDE or np.nanmin(values) < -MAX_MAGNITUDE)


def has_not_finite(values):
    """Whether ``values`` holds NaN or ±inf; large float arrays are counted in compiled
    code, without a temporary mask."""
    if _large_floats(values) and values.flags.c_contiguous:
        from .kernels.vecmath import count_not_finite

        return count_not_finite(values.reshape(-1)) > 0
    return not np.isfinite(values).all()


def _partly_not_finite(flat):
    """Whether a row of ``flat`` (N, J) holds NaN or ±inf without being NaN throughout;
    large float arrays are counted in compiled code, without temporaries."""
    if _large_floats(flat):
        from .kernels.vecmath import count_partly_not_finite

        return count_partly_not_finite(flat) > 0
    return bool((~np.isfinite(flat) & ~np.isnan(flat).all(axis=1, keepdims=True)).any())


def check_finite(name, values):
    """Raise naming the first non-finite element of ``values``."""
    if has_not_finite(values):
        bad = ~np.isfinite(values)
        where = tuple(int(i) for i in np.argwhere(bad)[0])
        raise InputError(
            f"{name} must be finite; found {values[where]} at index {where} ({int(bad.sum())} such values)"
        )


#: A noise SD, where it is given (not 0: unknown), lies within this range, as values lie within
#: ±MAX_MAGNITUDE: beyond, the fits' sums of (value / SD)² and their inverses leave float64.
NOISE_RANGE = (1e-30, 1e30)


def check_noise_sd(name, noise):
    """Noise SDs: finite, 0 (unknown) or within :data:`NOISE_RANGE`."""
    check_finite(name, noise)
    noise = np.asarray(noise, dtype=float)
    if (noise < 0).any():
        raise InputError(f"{name} must be non-negative (0, or None, where it is unknown)")
    low, high = NOISE_RANGE
    given = noise[noise > 0]
    if given.size and (given.min() < low or given.max() > high):
        raise InputError(
            f"{name} must be 0 (unknown) or between {low:g} and {high:g}; got values from {given.min():g} to "
            f"{given.max():g}"
        )


def check_tilt_range(name, tilt):
    """Tilts must be finite and within (−90°, 90°): beyond, the camera sees the back of the surface."""
    check_finite(name, tilt)
    if (np.abs(tilt) >= 90).any():
        raise InputError(
            f"{name} must lie strictly between -90 and 90 degrees; got values up to {np.abs(tilt).max():g}"
        )


@dataclass(frozen=True)
class Curves:
    """Validated curves flattened to ``(N, J)`` with their leading shape."""

    values: np.ndarray
    incidence: np.ndarray
    saturated: np.ndarray | None
    normal_tilt: np.ndarray | None
    leading_shape: tuple


def as_curves(
    values,
    incidence,
    *,
    saturated=None,
    normal_tilt=None,
    name="reflection",
    allow_failed=False,
    allow_invalid=False,
    keep_float32=False,
) -> Curves:
    """Validate an array of curves ``(..., J)`` and flatten it to ``(N, J)``, as float64.

    With ``allow_failed``, curves that are NaN at every sample pass (they get
    ``FitStatus.INVALID_INPUT``); any other non-finite value is an error. With
    ``allow_invalid``, any value passes: the caller gives curves that are not
    finite that status. With ``keep_float32``, float32 curves stay float32 (for a
    compiled kernel that reads each value as a float64, exactly, without a copy).
    """
    incidence = check_incidence(incidence)
    keep = keep_float32 and type(values) is np.ndarray and values.dtype == np.float32  # not a masked array
    values = values if keep else np.asarray(values, dtype=float)
    if values.ndim == 0 or values.shape[-1] != incidence.size:
        raise InputError(
            f"{name} must have shape (..., J) with J = len(incidence) = {incidence.size} on its last axis; "
            f"got shape {values.shape}"
        )
    if values.size == 0:
        raise InputError(f"{name} holds no curves (shape {values.shape})")
    leading = values.shape[:-1]
    flat = values.reshape(-1, incidence.size)
    if allow_invalid:
        pass
    elif allow_failed:  # rows that are NaN throughout are curves an earlier stage could not fit
        if _partly_not_finite(flat):
            check_finite(name, flat[~np.isnan(flat).all(axis=1)])
    else:
        check_finite(name, values)
    if saturated is not None:
        saturated = np.asarray(saturated)
        if saturated.dtype != bool:
            raise InputError(f"saturated must be a boolean array, got dtype {saturated.dtype}")
        try:
            saturated = np.broadcast_to(saturated, values.shape).reshape(flat.shape)
        except ValueError:
            raise InputError(
                f"saturated has shape {saturated.shape}; expected {values.shape}, the shape of {name}"
            ) from None
    if normal_tilt is not None:
        normal_tilt = np.asarray(normal_tilt, dtype=float)
        try:
            normal_tilt = np.broadcast_to(normal_tilt, leading).reshape(-1)
        except ValueError:
            raise InputError(
                f"normal_tilt has shape {normal_tilt.shape}; expected {leading}, the leading shape of {name}"
            ) from None
        check_tilt_range("normal_tilt", normal_tilt)
    return Curves(flat, incidence, saturated, normal_tilt, leading)


def _where(source):
    return f"{source}: " if source else ""


def _check_axis(ds, name, unit, source):
    if name not in ds.coords:
        raise InputError(f"{_where(source)}missing coordinate {name!r} ({unit}, increasing)")
    axis = ds[name]
    if axis.ndim != 1 or axis.dims != (name,):
        raise InputError(f"{_where(source)}coordinate {name!r} must be 1-D along dim {name!r}, got dims {axis.dims}")
    values = np.asarray(axis.values)
    if not np.issubdtype(values.dtype, np.number) or not np.isfinite(values).all():
        raise InputError(f"{_where(source)}coordinate {name!r} must hold finite numbers ({unit})")
    if not (np.diff(values) > 0).all():
        bad = int(np.flatnonzero(np.diff(values) <= 0)[0])
        raise InputError(
            f"{_where(source)}coordinate {name!r} must be strictly increasing; "
            f"value {values[bad + 1]} at position {bad + 1} follows {values[bad]}"
        )


def _check_not_empty(array, name, where):
    """Refuse a variable with a dim of length 0 (a scan of no lines estimates nothing)."""
    empty = [str(d) for d, n in array.sizes.items() if n == 0]
    if empty:
        raise InputError(f"{where}{name!r} is empty along {', '.join(empty)}: nothing to work on")


def check_measurement(ds, source=None):
    """Check that ``ds`` is a measurement (SPEC §9); raise :class:`InputError` if not.

    Curves of ``reflection`` that are not finite are not an error: they get
    ``FitStatus.INVALID_INPUT`` from the estimate.
    """
    import xarray as xr

    where = _where(source)
    if not isinstance(ds, xr.Dataset):
        raise InputError(f"{where}expected an xarray.Dataset, got {type(ds).__name__}")
    if "reflection" not in ds.data_vars:
        names = sorted(map(str, ds.data_vars))
        found = ", ".join(names[:8]) + (f" and {len(names) - 8} more" if len(names) > 8 else "") or "nothing"
        raise InputError(f"{where}not a dichroma measurement: no variable 'reflection' (found {found})")
    dims = ds["reflection"].dims
    _check_not_empty(ds["reflection"], "reflection", where)
    for name, unit in (("wavelength", "nm"), ("incidence", "degrees")):
        if name not in dims:
            raise InputError(f"{where}'reflection' must have the dim {name!r}; its dims are {dims}")
        _check_axis(ds, name, unit, source)
    check_incidence(ds["incidence"].values, name=f"{where}coordinate 'incidence'")
    top = float(np.max(ds["wavelength"].values))
    if top < 100.0:
        warnings.warn(
            f"the wavelengths run up to {top:.4g}; they are in nm (SPEC §9): were µm or m given?",
            DichromaWarning,
            stacklevel=1,
        )
    if not np.issubdtype(ds["reflection"].dtype, np.floating):
        raise InputError(f"{where}'reflection' must be floating point, got {ds['reflection'].dtype}")
    spatial = [d for d in dims if d not in ("wavelength", "incidence")]
    if "saturated" in ds.variables:
        sat = ds["saturated"]
        if set(sat.dims) != set(dims):
            raise InputError(f"{where}'saturated' must have the dims of 'reflection' {dims}, got {sat.dims}")
        if sat.dtype != bool:
            raise InputError(f"{where}'saturated' must be boolean, got {sat.dtype}")
    if "normal_tilt" in ds.variables:
        extra = set(ds["normal_tilt"].dims) - set(spatial)
        if extra:
            raise InputError(
                f"{where}'normal_tilt' may only vary over the spatial dims {spatial}; it has {sorted(extra)}"
            )
        check_tilt_range(f"{where}'normal_tilt'", np.asarray(ds["normal_tilt"].values, dtype=float))
    for name in ("noise_sd", "noise_gain", "dark_level_sd", "white_level_sd", "white_reflection"):
        if name not in ds.variables:
            continue
        extra = set(ds[name].dims) - set(spatial) - {"wavelength"}
        if extra:
            raise InputError(
                f"{where}'{name}' may vary over wavelength (and spatial dims) only; it has {sorted(extra)}"
            )
        noise = np.asarray(ds[name].values, dtype=float)
        if not (np.isfinite(noise).all() and (noise >= 0).all()):
            raise InputError(f"{where}'{name}' must hold finite non-negative values")
        if name == "noise_sd":
            check_noise_sd(f"{where}'noise_sd'", noise)
    levels = [name for name in ("dark_level_sd", "white_level_sd") if name in ds.variables]
    if len(levels) == 1:
        other = ({"dark_level_sd", "white_level_sd"} - set(levels)).pop()
        raise InputError(f"{where}{levels[0]!r} needs {other!r} beside it (calibrate writes both, per pixel and band)")
    if levels and "white_reflection" not in ds.variables:
        raise InputError(
            f"{where}{' and '.join(map(repr, levels))} need 'white_reflection' (over wavelength) beside them"
        )
    if "white_reflection" in ds.variables and set(ds["white_reflection"].dims) - {"wavelength"}:
        raise InputError(
            f"{where}'white_reflection' may vary over wavelength only; it has {ds['white_reflection'].dims}"
        )
    for name in levels:
        if "line" in ds[name].dims:
            raise InputError(
                f"{where}'{name}' is a pixel's (its dark and white references): it may not vary over 'line'"
            )
    if "noise_sd" not in ds.variables and "noise_sd" in ds.attrs:
        value = ds.attrs["noise_sd"]
        try:
            number = float(value)
        except (TypeError, ValueError):
            number = float("nan")
        if not (np.isfinite(number) and number >= 0):
            raise InputError(f"{where}attribute 'noise_sd' must be a non-negative number, got {value}")


def check_parameters(ds, source=None):
    """Check that ``ds`` is a parameters file (SPEC §9)."""
    where = _where(source)
    missing = [
        v for v in ("diffuse_reflectance", "specular_reflectance", "roughness", "status") if v not in ds.variables
    ]
    if missing:
        raise InputError(f"{where}not a dichroma parameters file: missing {', '.join(missing)}")
    if int(ds.attrs.get("complete", 1)) == 0:
        done = int(ds["blocks_done"].sum()) if "blocks_done" in ds.variables else "some"
        raise InputError(
            f"{where}incomplete: an interrupted estimate wrote {done} of {ds.attrs.get('stream_blocks', '?')} "
            "blocks; run the same command again to finish"
        )
    _check_not_empty(ds["status"], "status", where)
    _check_axis(ds, "wavelength", "nm", source)
    _check_parameter_layout(ds, where)
    _check_parameter_values(ds, where)


#: The dims a report maps a scan over (a picture takes any two).
MAP_DIMS = ("line", "pixel")


def check_map_dims(ds, name, source=None, dims=MAP_DIMS) -> None:
    """Refuse a dataset whose variable ``name`` is not a scan over ``dims`` (beside
    ``wavelength``, ``incidence`` and ``bound``; ``dims=None``: over any two)."""
    spatial = [d for d in ds[name].dims if d not in ("wavelength", "incidence", "bound")]
    fits = len(spatial) == 2 if dims is None else sorted(spatial) == sorted(dims)
    if not fits:
        over = " and ".join(dims) if dims is not None else "two spatial dims"
        raise InputError(
            f"{_where(source)}{'reports' if dims is not None else 'pictures'} map a scan over {over}; "
            f"its {name!r} is over {', '.join(map(str, spatial)) or 'no spatial dims'}"
        )


def check_same_points(a, b, a_name, b_name, dims=("line", "pixel", "wavelength")) -> None:
    """Refuse two datasets of one scan (parameters and the measurement they came from, a truth, a
    materials file) whose sizes differ along one of ``dims`` both have."""
    for dim in dims:
        if dim in a.dims and dim in b.dims and a.sizes[dim] != b.sizes[dim]:
            raise InputError(
                f"{b_name}: {b.sizes[dim]} values along {dim!r}; {a_name}: {a.sizes[dim]}; "
                "they are not of the same scan"
            )


#: The order of a parameters file's diffuse spectra its :func:`fingerprint` is taken in.
MAP_ORDER = ("line", "pixel", "wavelength")


def fingerprint(values) -> str:
    """A short hash of an array's values (NaN as one value): whether a file made from a
    parameters file (a materials file) was made from this one, wherever either now lies."""
    import hashlib

    data = np.nan_to_num(np.ascontiguousarray(np.asarray(values, dtype=np.float64)), nan=-1.0)
    return hashlib.sha256(data.tobytes()).hexdigest()[:16]


def parameter_dims(ds) -> tuple:
    """The dims of a parameters file in their canonical order: the spatial dims as
    ``diffuse_reflectance`` has them, then ``wavelength``, ``bound`` and any others."""
    spatial = [d for d in ds["diffuse_reflectance"].dims if d != "wavelength"]
    head = spatial + ["wavelength", "bound"]
    return tuple(head + [d for d in ds.dims if d not in head])


def _check_parameter_layout(ds, where):
    """Every variable over dims of ``diffuse_reflectance`` (and ``bound``) and numeric; the
    per-band ones over all of them."""
    dims = ds["diffuse_reflectance"].dims
    if "wavelength" not in dims:
        raise InputError(f"{where}'diffuse_reflectance' must vary over 'wavelength'; it has dims {list(dims)}")
    allowed = set(dims) | {"bound"}
    for name, var in ds.data_vars.items():
        extra = set(var.dims) - allowed
        if extra:
            raise InputError(
                f"{where}{name!r} has dims {sorted(map(str, extra))} that 'diffuse_reflectance' {list(dims)} has not"
            )
        if var.dtype.kind not in "biuf":
            raise InputError(f"{where}{name!r} must be numeric, got {var.dtype}")
    for name in ("specular_reflectance", "roughness", "status"):
        if set(ds[name].dims) != set(dims):
            raise InputError(
                f"{where}{name!r} must have the dims of 'diffuse_reflectance' {list(dims)}; "
                f"it has {list(ds[name].dims)}"
            )


def _check_parameter_values(ds, where):
    """Status codes that :class:`FitStatus` defines, as whole numbers; no infinite estimate;
    roughness not negative."""
    from .status import FitStatus

    status = np.asarray(ds["status"].values)
    if status.dtype.kind == "f" and not (np.isfinite(status).all() and (status == np.round(status)).all()):
        raise InputError(f"{where}'status' must hold integer status codes (SPEC §9), got non-integer values")
    unknown = sorted(set(np.unique(status).astype(int).tolist()) - {int(s) for s in FitStatus})
    if unknown:
        raise InputError(
            f"{where}'status' holds codes no status has: {', '.join(map(str, unknown[:5]))} "
            f"(known: {min(map(int, FitStatus))}–{max(map(int, FitStatus))})"
        )
    if "model" in ds:
        from .status import MODEL_CODES

        known = {-1, *MODEL_CODES.values()}  # −1: no fit at the point
        codes = np.asarray(ds["model"].values)
        codes = codes[np.isfinite(codes)] if codes.dtype.kind == "f" else codes  # NaN: a file's fill
        whole = bool((codes == np.round(codes)).all())
        strange = [c for c in np.unique(codes).tolist() if c not in known] if whole else []
        if not whole or strange:
            named = ", ".join(f"{code} {name}" for name, code in MODEL_CODES.items())
            got = ", ".join(f"{c:g}" for c in strange[:5]) if whole else "values that are not whole numbers"
            raise InputError(f"{where}'model' holds codes no model has: {got} (known: {named}; −1 no fit)")
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness"):
        values = np.asarray(ds[name].values, dtype=float)
        if np.isinf(values).any():
            raise InputError(f"{where}{name!r} holds infinite values (NaN marks an estimate not made)")
    roughness = np.asarray(ds["roughness"].values, dtype=float)
    if (roughness[np.isfinite(roughness)] < 0).any():
        raise InputError(f"{where}'roughness' must not be negative (degrees)")
