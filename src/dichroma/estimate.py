"""Estimation over whole measurements: the kernels of SPEC §4–§6 applied to
every curve of an ``xarray.Dataset``, giving the parameters file of SPEC §9.

The kernels run through :func:`xarray.apply_ufunc` with
``dask="parallelized"``, so an in-memory measurement is processed in blocks of
curves (with progress reports) and a dask-backed one chunk by chunk.
"""

from __future__ import annotations

import numpy as np
import xarray as xr

from ._version import __version__
from .errors import InputError
from .geometry import half_angle, incidence_angle, is_lit, tilt_column
from .models import fresnel as fresnel_reflectance
from .models import lambert, torrance_sparrow
from .separation import separate_curves
from .specular import SPECULAR_METHODS
from .status import FitStatus
from .validation import check_choice, check_floor, check_measurement, parse_fresnel, separation_options

AGGREGATES = {"mean": np.nanmean, "median": np.nanmedian}
#: Curves per kernel call: bounds the temporaries of the n grid (≈ 4 × 701 floats a curve).
BLOCK = 2048
_OUTPUTS = (
    ("diffuse_reflectance", np.float64),
    ("specular_reflectance", np.float64),
    ("roughness", np.float64),
    ("refractive_index", np.float64),
    ("status", np.int8),
    ("rmse", np.float64),
    ("iterations", np.int32),
    ("refractive_index_interval", np.float64),
)


def estimate(
    measurement: xr.Dataset,
    *,
    threshold="mean",
    fresnel=None,
    method="li2007",
    floor=0.01,
    specular_threshold=0.0,
    tol=1e-6,
    max_iter=100,
    aggregate="mean",
    progress=None,
) -> xr.Dataset:
    """Estimate Rd(λ), Rs, σ (and n) at every point of a measurement.

    Parameters
    ----------
    measurement : xarray.Dataset
        A measurement (SPEC §9): ``reflection`` over (*spatial*, ``wavelength``,
        ``incidence``), optional ``saturated``, ``normal_tilt`` and ``noise_sd``.
    threshold, specular_threshold, tol, max_iter
        Separation options, see :func:`dichroma.separate`.
    fresnel, method, floor
        Specular options, see :func:`dichroma.fit_specular`; ``fresnel`` also
        takes the strings ``"none"`` and ``"estimate"`` or a number as text.
    aggregate : {"mean", "median"}
        Per-point representative of the per-wavelength ``Rs`` and ``σ`` (SPEC §5.5).
    progress : callable, optional
        Called with the number of curves finished after each block.

    Returns
    -------
    xarray.Dataset
        The parameters (SPEC §9) with the measurement's coordinates, the
        separation's ``iterations`` and, with ``fresnel="estimate"``,
        ``refractive_index_interval`` over a last dim ``bound`` (low, high).
    """
    check_measurement(measurement)
    check_choice("method", method, tuple(SPECULAR_METHODS))
    check_choice("aggregate", aggregate, tuple(AGGREGATES))
    options = separation_options(threshold, specular_threshold, tol, max_iter)
    fresnel = parse_fresnel(fresnel)
    if isinstance(fresnel, np.ndarray):
        raise InputError("estimate takes one refractive index for the whole measurement, not an array")
    options.update(fresnel=fresnel, floor=check_floor(floor), method=method)

    reflection = measurement["reflection"]
    spatial = [d for d in reflection.dims if d not in ("wavelength", "incidence")]
    order = (*spatial, "wavelength", "incidence")
    reflection = reflection.transpose(*order)
    if not bool(np.isfinite(reflection).all()):
        bad = np.argwhere(~np.isfinite(np.asarray(reflection.values)))[0]
        where = ", ".join(f"{d}={i}" for d, i in zip(order, bad))
        raise InputError(f"'reflection' must be finite; found NaN or inf at {where}")
    if "saturated" in measurement.variables:
        saturated = measurement["saturated"].transpose(*order)
    else:  # nothing flagged: every sample counts as unsaturated
        saturated = xr.zeros_like(reflection, dtype=bool)
    has_tilt = "normal_tilt" in measurement.variables
    tilt = measurement["normal_tilt"] if has_tilt else xr.DataArray(0.0)
    noise = _noise_sd(measurement)

    results = xr.apply_ufunc(
        _estimate_block,
        reflection,
        saturated,
        tilt,
        noise,
        input_core_dims=[["incidence"], ["incidence"], [], []],
        output_core_dims=[[]] * (len(_OUTPUTS) - 1) + [["bound"]],
        kwargs=dict(
            incidence=np.asarray(measurement["incidence"].values, dtype=float),
            has_tilt=has_tilt,
            options=options,
            progress=progress,
        ),
        dask="parallelized",
        output_dtypes=[dtype for _, dtype in _OUTPUTS],
        dask_gufunc_kwargs={"output_sizes": {"bound": 2}},
    )
    params = xr.Dataset(dict(zip((name for name, _ in _OUTPUTS), results)))
    params = params.transpose(*spatial, "wavelength", ...)
    if fresnel != "estimate":
        params = params.drop_vars("refractive_index_interval")
    else:
        params = params.assign_coords(bound=["low", "high"])

    valid = np.isfinite(params["specular_reflectance"]) & np.isfinite(params["roughness"])
    reduce = AGGREGATES[aggregate]
    for name in ("specular_reflectance", "roughness"):
        params[f"{name}_point"] = params[name].where(valid).reduce(reduce, dim="wavelength")
    _describe(params, measurement, options, aggregate)
    return params


def _noise_sd(measurement):
    if "noise_sd" in measurement.variables:
        return measurement["noise_sd"]
    return xr.DataArray(float(measurement.attrs.get("noise_sd", 0.0)))


def _estimate_block(reflection, saturated, tilt, noise_sd, *, incidence, has_tilt, options, progress):
    """Kernel over arrays ``(..., J)``: separation, specular fit, rmse."""
    leading = reflection.shape[:-1]
    n_samples = reflection.shape[-1]
    values = np.asarray(reflection, dtype=float).reshape(-1, n_samples)
    saturated = np.broadcast_to(saturated, reflection.shape).reshape(-1, n_samples)
    tilt = np.broadcast_to(tilt, leading).reshape(-1).astype(float) if has_tilt else None
    noise_sd = np.broadcast_to(noise_sd, leading).reshape(-1).astype(float)
    n_curves = values.shape[0]
    out = [np.empty(n_curves, dtype) for _, dtype in _OUTPUTS[:-1]] + [np.full((n_curves, 2), np.nan)]
    for start in range(0, n_curves, BLOCK):
        rows = slice(start, min(start + BLOCK, n_curves))
        for array, value in zip(
            out,
            _estimate_curves(
                values[rows],
                saturated[rows],
                None if tilt is None else tilt[rows],
                noise_sd[rows],
                incidence,
                options,
            ),
        ):
            array[rows] = value
        if progress is not None:
            progress(rows.stop - rows.start)
    return tuple(a.reshape(leading + a.shape[1:]) for a in out)


def _estimate_curves(values, saturated, tilt, noise_sd, incidence, options):
    sep = separate_curves(
        values,
        incidence,
        saturated=saturated,
        normal_tilt=tilt,
        threshold=options["threshold"],
        specular_threshold=options["specular_threshold"],
        tol=options["tol"],
        max_iter=options["max_iter"],
    )
    spec = SPECULAR_METHODS[options["method"]](
        sep.specular,
        incidence,
        saturated=saturated,
        noise_sd=noise_sd,
        normal_tilt=tilt,
        fresnel=options["fresnel"],
        floor=options["floor"],
    )
    separated = np.isin(sep.status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    status = np.where(separated & (spec.status != FitStatus.OK), spec.status, sep.status).astype(np.int8)
    fresnel = options["fresnel"]
    index_used = spec.refractive_index if fresnel == "estimate" else fresnel
    rmse = model_rmse(
        values,
        incidence,
        saturated,
        sep.diffuse_reflectance,
        spec.specular_reflectance,
        spec.roughness,
        index_used,
        diffuse_tilt=sep.normal_tilt,
        specular_tilt=spec.normal_tilt,
    )
    return (
        sep.diffuse_reflectance,
        spec.specular_reflectance,
        spec.roughness,
        spec.refractive_index,
        status,
        rmse,
        sep.iterations,
        spec.refractive_index_interval,
    )


def model_rmse(values, incidence, saturated, rd, rs, sigma, n, *, diffuse_tilt, specular_tilt):
    """RMS residual of the full model against the measured curves ``(N, J)``.

    Over the lit, unsaturated samples. The diffuse term uses the separation's
    geometry, the specular one the tilt the specular fit used; a curve whose
    specular fit failed is scored with its diffuse term alone (a matte point has
    no specular lobe), a curve without Rd gets NaN.
    """
    theta_i = incidence_angle(incidence, tilt_column(diffuse_tilt))
    s_tilt = tilt_column(specular_tilt)
    s_theta_i = incidence_angle(incidence, s_tilt)
    f = 1.0 if n is None else fresnel_reflectance(np.broadcast_to(np.asarray(n, float), rd.shape)[:, None], s_theta_i)
    with np.errstate(invalid="ignore"):
        specular = torrance_sparrow(half_angle(incidence, s_tilt), rs[:, None], sigma[:, None], -s_tilt, f)
    specular = np.where(is_lit(s_theta_i) & np.isfinite(specular), specular, 0.0)
    model = lambert(theta_i, rd[:, None]) + specular
    mask = np.broadcast_to(is_lit(theta_i), values.shape) & ~saturated
    count = mask.sum(axis=1)
    sq = np.where(mask, (values - model) ** 2, 0.0).sum(axis=1)
    return np.where(count > 0, np.sqrt(sq / np.maximum(count, 1)), np.nan)


def _describe(params, measurement, options, aggregate):
    units = {
        "diffuse_reflectance": ("Rd", "1"),
        "specular_reflectance": ("Rs, the factor of F(n, θi)·exp(−(α/σ)²)/cos θr", "1"),
        "roughness": ("sigma", "degree"),
        "refractive_index": ("n", "1"),
        "rmse": ("residual of the full model against reflection", "1"),
        "specular_reflectance_point": ("Rs per point", "1"),
        "roughness_point": ("sigma per point", "degree"),
    }
    for name, (long_name, unit) in units.items():
        params[name].attrs.update(long_name=long_name, units=unit)
    params["status"].attrs.update(long_name="FitStatus code", flag_meanings=FitStatus.describe())
    params["iterations"].attrs.update(long_name="separation iterations")
    if "refractive_index_interval" in params:
        params["refractive_index_interval"].attrs.update(long_name="95% profile interval of n")
    fresnel = options["fresnel"]
    params.attrs.update(
        title="dichroma parameters",
        software=f"dichroma {__version__}",
        method=options["method"],
        threshold=options["threshold"],
        fresnel="none" if fresnel is None else str(fresnel),
        floor="none" if options["floor"] is None else options["floor"],
        specular_threshold=options["specular_threshold"],
        tol=options["tol"],
        max_iter=options["max_iter"],
        aggregate=aggregate,
        normal_tilt="given" if "normal_tilt" in measurement.variables else "estimated from the specular peak",
        source=str(measurement.encoding.get("source", measurement.attrs.get("title", ""))),
    )
