"""Estimation over whole measurements: the kernels of SPEC §4–§6 applied to
every curve of an ``xarray.Dataset``, giving the parameters file of SPEC §9.

The kernels run through :func:`xarray.apply_ufunc` with
``dask="parallelized"``, so an in-memory measurement is processed in blocks of
curves (with progress reports) and a dask-backed one chunk by chunk.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import numpy as np
import xarray as xr

from ._version import __version__
from .errors import InputError
from .fitting.api import DEFAULT_METHOD, INDEX_MODELS, check_fit_options, fit_points
from .li2007 import pipeline
from .models.geometry import lit_samples
from .models.noise import curve_noise_sd, diffuse_share_of_a_constant, level_error_sd
from .models.reflection import MODEL_CODES
from .status import FitStatus
from .validation import check_choice, check_floor, check_measurement, parse_fresnel, separation_options

AGGREGATES: dict[str, Callable[..., Any]] = {"mean": np.nanmean, "median": np.nanmedian}
#: Curves per kernel call: bounds the temporaries of the n grid (≈ 4 × 701 floats
#: a curve) and of the nonlinear fits.
BLOCK = 2048
#: Curves per call of the fused li2007 kernel: its temporaries do not grow with the
#: call, so the calls are fewer and longer.
FUSED_BLOCK = 32768
#: Per-band outputs of the kernel (the intervals have a further dim ``bound``).
_OUTPUTS = (
    ("diffuse_reflectance", np.float64),
    ("diffuse_reflectance_sd", np.float64),
    ("specular_reflectance", np.float64),
    ("specular_reflectance_sd", np.float64),
    ("roughness", np.float64),
    ("roughness_sd", np.float64),
    ("beckmann_m", np.float64),
    ("beckmann_m_sd", np.float64),
    ("refractive_index", np.float64),
    ("refractive_index_sd", np.float64),
    ("specular_reflectance_2", np.float64),
    ("specular_reflectance_2_sd", np.float64),
    ("roughness_2", np.float64),
    ("roughness_2_sd", np.float64),
    ("status", np.int8),
    ("rmse", np.float64),
    ("iterations", np.int32),
    ("fitted_normal_tilt", np.float64),
    ("fitted_normal_tilt_sd", np.float64),
    ("model", np.int8),
    ("chi2", np.float64),
    ("dof", np.float64),
    ("specular_reflectance_interval", np.float64),
    ("refractive_index_interval", np.float64),
)
#: The outputs with a further dim ``bound`` (low, high): the profile intervals (SPEC §11).
_INTERVALS = ("specular_reflectance_interval", "refractive_index_interval")
#: Outputs named otherwise in the parameters file than in the fit's result (the
#: measurement's own ``normal_tilt`` may be a coordinate of the parameters).
_RESULT_NAMES = {
    "fitted_normal_tilt": "normal_tilt",
    "fitted_normal_tilt_sd": "normal_tilt_sd",
    "specular_reflectance": "specular_reflectance_band",
    "specular_reflectance_sd": "specular_reflectance_band_sd",
    "status": "band_status",  # with joint=True, INVALID_INPUT in a band left out of its point's fit
}
#: Models whose fits carry n (with ``auto``, some points may).
_INDEX_MODELS = INDEX_MODELS + ("auto",)
_PER_BAND = (
    "diffuse_reflectance",
    "diffuse_reflectance_sd",
    "rmse",
    "specular_reflectance",
    "specular_reflectance_sd",
    "status",
)


def estimate(
    measurement: xr.Dataset,
    *,
    threshold="mean",
    fresnel=None,
    method=DEFAULT_METHOD,
    model="torrance-sparrow",
    joint=False,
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
        Separation options, see :func:`dichroma.separate`; ``max_iter`` also caps
        the nonlinear solver.
    fresnel, floor
        Specular options, see :func:`dichroma.fit_specular`; ``fresnel`` also
        takes the strings ``"none"`` and ``"estimate"`` or a number as text.
    method, model, joint
        Estimator, see :func:`dichroma.fit`: ``"li2007"`` (the dissertation's,
        the default), ``"nonlinear"`` or ``"censored"``; ``model="microfacet"``
        estimates n; ``joint=True`` shares the specular parameters across the
        wavelengths of a point. A joint fit leaves out of a point the bands whose
        curve holds NaN, ±inf or a value beyond ±1e30 and fits the others: such a
        band has NaN ``diffuse_reflectance``, ``specular_reflectance``, their SEs and
        ``rmse``, and ``status`` INVALID_INPUT; the shared values (``roughness``,
        ``normal_tilt``, ``chi2``, …) are the point's, written at every wavelength.
    aggregate : {"mean", "median"}
        Per-point representative of the per-wavelength ``Rs`` and ``σ`` (SPEC §5.5);
        with ``joint=True`` the shared values are the point values.
    progress : callable, optional
        Called with the number of curves finished after each block.

    Returns
    -------
    xarray.Dataset
        The parameters (SPEC §9) with the measurement's coordinates, standard
        errors ``*_sd``, ``iterations``, and over a last dim ``bound`` (low, high)
        ``specular_reflectance_interval`` (nonlinear and censored fits) and, where n
        is estimated, ``refractive_index_interval``.
    """
    check_measurement(measurement)
    options = check_options(
        threshold=threshold,
        fresnel=fresnel,
        method=method,
        model=model,
        joint=joint,
        floor=floor,
        specular_threshold=specular_threshold,
        tol=tol,
        max_iter=max_iter,
        aggregate=aggregate,
    )
    fresnel = options["fresnel"]

    reflection = measurement["reflection"]
    spatial = [d for d in reflection.dims if d not in ("wavelength", "incidence")]
    order = (*spatial, "wavelength", "incidence")
    reflection = reflection.transpose(*order)
    flagged = "saturated" in measurement.variables
    # without flags, a flat top of a curve is taken as saturated, as dichroma.fit does
    saturated = measurement["saturated"].transpose(*order) if flagged else xr.DataArray(False)
    has_tilt = "normal_tilt" in measurement.variables
    tilt = measurement["normal_tilt"] if has_tilt else xr.DataArray(0.0)
    noise = _noise_sd(measurement).broadcast_like(reflection["wavelength"])
    gain = measurement["noise_gain"] if "noise_gain" in measurement.variables else xr.DataArray(0.0)
    gain = gain.broadcast_like(reflection["wavelength"])
    if reflection.chunks is not None:  # whole curves and whole spectra in every chunk
        reflection = reflection.chunk({"wavelength": -1, "incidence": -1})
        if flagged:
            saturated = saturated.chunk({"wavelength": -1, "incidence": -1})
    if noise.chunks is not None:
        noise = noise.chunk({"wavelength": -1})
    if gain.chunks is not None:
        gain = gain.chunk({"wavelength": -1})

    results = xr.apply_ufunc(
        _estimate_block,
        reflection,
        saturated,
        tilt,
        noise,
        gain,
        input_core_dims=[
            ["wavelength", "incidence"],
            ["wavelength", "incidence"] if flagged else [],
            [],
            ["wavelength"],
            ["wavelength"],
        ],
        output_core_dims=[["wavelength", "bound"] if name in _INTERVALS else ["wavelength"] for name, _ in _OUTPUTS],
        kwargs=dict(
            incidence=np.asarray(measurement["incidence"].values, dtype=float),
            has_tilt=has_tilt,
            flagged=flagged,
            options=options,
            progress=progress,
        ),
        dask="parallelized",
        output_dtypes=[dtype for _, dtype in _OUTPUTS],
        dask_gufunc_kwargs={"output_sizes": {"bound": 2}},
    )
    params = xr.Dataset(dict(zip((name for name, _ in _OUTPUTS), results)))
    params = params.transpose(*spatial, "wavelength", ...)
    index_model = model in _INDEX_MODELS
    if fresnel != "estimate" and not index_model:
        params = params.drop_vars("refractive_index_interval")
    if method == "li2007":
        params = params.drop_vars("specular_reflectance_interval")
    if "bound" in params.dims:
        params = params.assign_coords(bound=["low", "high"])
    if not index_model:
        params = params.drop_vars(["beckmann_m", "beckmann_m_sd", "refractive_index_sd"])
    if model not in ("two-lobe", "auto"):
        second = ("specular_reflectance_2", "roughness_2")
        params = params.drop_vars([f"{name}{sd}" for name in second for sd in ("", "_sd")])

    params = _with_reference_levels(params, measurement, model)
    # NumPy ufuncs on DataArrays return DataArrays (typed as ndarrays)
    base = cast(xr.DataArray, np.isfinite(params["specular_reflectance"]) & np.isfinite(params["roughness"]))
    reduce = AGGREGATES[aggregate]
    names = (
        ("specular_reflectance", "roughness")
        + (("beckmann_m", "refractive_index") if index_model else ())
        + (("specular_reflectance_2", "roughness_2") if "roughness_2" in params else ())
    )
    for name in names:
        valid = base & np.isfinite(params[name])  # a second lobe exists in some bands only
        if joint:  # the shared value, the same in every band
            params[f"{name}_point"] = params[name].where(valid).max(dim="wavelength")
        else:
            params[f"{name}_point"] = params[name].where(valid).reduce(reduce, dim="wavelength")
        sd = params[f"{name}_sd"].where(valid) if f"{name}_sd" in params else None
        if sd is not None:
            if joint:
                params[f"{name}_point_sd"] = sd.max(dim="wavelength")
            else:  # SE of the mean of independent per-band estimates
                count = valid.sum(dim="wavelength")
                params[f"{name}_point_sd"] = np.sqrt((sd**2).sum(dim="wavelength")) / count.where(count > 0)
    _describe(params, measurement, options, aggregate)
    return params


def check_options(
    *,
    threshold="mean",
    fresnel=None,
    method=DEFAULT_METHOD,
    model="torrance-sparrow",
    joint=False,
    floor=0.01,
    specular_threshold=0.0,
    tol=1e-6,
    max_iter=100,
    aggregate="mean",
) -> dict:
    """Check the options of :func:`estimate` (the same names and defaults) without a measurement.

    Callers check them before any work (opening files, laying out stores); an
    option :func:`estimate` does not take is a ``TypeError``, not ignored.

    Returns
    -------
    dict
        The options as the kernels take them: ``separation`` (a dict), ``fresnel``
        parsed (None, ``"estimate"`` or a number), ``floor``, ``method``, ``model``, ``joint``.

    Raises
    ------
    InputError
        Naming the first option that is wrong or that does not go with the others.
    """
    check_choice("aggregate", aggregate, tuple(AGGREGATES))
    options = dict(separation=separation_options(threshold, specular_threshold, tol, max_iter))
    fresnel = parse_fresnel(fresnel)
    if isinstance(fresnel, np.ndarray):
        raise InputError("estimate takes one refractive index for the whole measurement, not an array")
    check_fit_options(method, model, joint, fresnel)
    options.update(fresnel=fresnel, floor=check_floor(floor), method=method, model=model, joint=bool(joint))
    return options


def _with_reference_levels(params, measurement, model):
    """The standard errors of ``Rd`` and ``Rs`` (and ``Rs_2``) with the errors of the dark and white
    means of each pixel and band added (:func:`dichroma.models.noise.level_error_sd`), where the
    measurement has them (calibrate writes ``dark_level_sd``, ``white_level_sd``): common to a
    pixel's points, they are larger than a good fit's noise in the red. A lobe takes no share of
    a constant; ``Rd`` its share over the lit light positions at the point's fitted tilt. Each
    profile interval of ``Rs`` is widened about its estimate by the same ratio; ``n`` (set by a
    lobe's shape, or by a magnitude the microfacet models tie to it) and ``σ`` are left."""
    if "white_level_sd" not in measurement.variables:
        return params
    dark, white = measurement["dark_level_sd"], measurement["white_level_sd"]
    tilt = params["fitted_normal_tilt"].fillna(0.0)
    grid = np.linspace(-90.0, 90.0, 721)  # the share by tilt, looked up
    table = diffuse_share_of_a_constant(np.asarray(measurement["incidence"].values, float), grid)
    share = xr.apply_ufunc(lambda t: np.interp(t, grid, table), tilt, dask="parallelized", output_dtypes=[float])
    offsets = {"diffuse_reflectance": share * measurement["white_reflection"]}
    for name in ("diffuse_reflectance", "specular_reflectance", "specular_reflectance_2"):
        if f"{name}_sd" not in params or (name != "diffuse_reflectance" and model in _INDEX_MODELS):
            continue
        extra = level_error_sd(params[name], offsets.get(name, 0.0), dark, white)
        before = params[f"{name}_sd"]
        params[f"{name}_sd"] = np.sqrt(before**2 + extra**2).transpose(*before.dims)
        interval = f"{name}_interval"
        if interval in params:
            ratio = (params[f"{name}_sd"] / before).where(before > 0, 1.0)
            params[interval] = (params[name] + (params[interval] - params[name]) * ratio).transpose(
                *params[interval].dims
            )
    return params


def _noise_sd(measurement):
    if "noise_sd" in measurement.variables:
        return measurement["noise_sd"]
    return xr.DataArray(float(measurement.attrs.get("noise_sd", 0.0)))


def _estimate_block(
    reflection, saturated, tilt, noise_sd, noise_gain, *, incidence, has_tilt, flagged, options, progress
):
    """Kernel over arrays ``(..., B, J)``: the fit of :func:`dichroma.fitting.api.fit_points`
    (``saturated`` is ignored unless ``flagged``: then each curve's flat top is); the full-curve
    fits take each curve's noise SD at its own level where the measurement has a ``noise_gain``
    (:func:`dichroma.models.noise.curve_noise_sd`)."""
    leading = reflection.shape[:-2]
    bands, n_samples = reflection.shape[-2:]
    values = np.asarray(reflection)  # float32 stays so: the kernels convert what they read
    values = values.astype(float, copy=False) if values.dtype != np.float32 else values
    values = values.reshape(-1, bands, n_samples)
    saturated = np.broadcast_to(saturated, reflection.shape).reshape(values.shape) if flagged else None
    tilt = np.broadcast_to(tilt, leading).reshape(-1).astype(float) if has_tilt else None
    noise_sd = np.broadcast_to(noise_sd, leading + (bands,)).reshape(-1, bands).astype(float)
    noise_gain = np.broadcast_to(noise_gain, leading + (bands,)).reshape(-1, bands)
    if options["method"] != "li2007" and (noise_gain > 0).any():  # li2007's rules take the dark noise (SPEC §4)
        # the samples the fits sum: the lit ones where τ is given, every one where it is fitted
        lit = None if tilt is None else lit_samples(incidence, tilt)
        noise_sd = curve_noise_sd(values, noise_sd, noise_gain, saturated, lit)
    n_points = values.shape[0]
    out = [
        np.full((n_points, bands, 2), np.nan) if name in _INTERVALS else np.empty((n_points, bands), dtype)
        for name, dtype in _OUTPUTS
    ]
    fused = options["method"] == "li2007" and pipeline.fused(True, options["fresnel"])
    step = max(1, (FUSED_BLOCK if fused else BLOCK) // bands)
    for start in range(0, n_points, step):
        rows = slice(start, min(start + step, n_points))
        result = _estimate_points(
            values[rows],
            None if saturated is None else saturated[rows],
            None if tilt is None else tilt[rows],
            noise_sd[rows],
            incidence,
            options,
        )
        for array, (name, _) in zip(out, _OUTPUTS):
            array[rows] = result[name]
        if progress is not None:
            progress((rows.stop - rows.start) * bands)
    return tuple(a.reshape(leading + a.shape[1:]) for a in out)


def _estimate_points(values, saturated, tilt, noise_sd, incidence, options):
    """Per-band outputs ``(n, B)`` for points ``(n, B, J)``."""
    n_points, bands, n_samples = values.shape
    joint = options["joint"]
    shape = (n_points, bands) if joint else (n_points * bands, 1)
    fresnel = options["fresnel"]
    known = None if fresnel is None or isinstance(fresnel, str) else np.full(shape, float(fresnel))
    result = fit_points(
        values.reshape(shape + (n_samples,)),
        incidence,
        saturated=None if saturated is None else saturated.reshape(shape + (n_samples,)),
        noise_sd=noise_sd.reshape(shape),
        normal_tilt=None if tilt is None else (tilt if joint else np.repeat(tilt, bands)),
        method=options["method"],
        model=options["model"],
        fresnel="estimate" if fresnel == "estimate" else known,
        diffuse=True,
        options=options["separation"],
        floor=options["floor"],
        groups=None if joint else np.repeat(np.arange(n_points), bands),  # model auto: one model per point
    )
    out = {}
    for name, _ in _OUTPUTS:
        array = result[_RESULT_NAMES.get(name, name)]
        if name in _PER_BAND:
            out[name] = array.reshape(n_points, bands)
        elif joint:  # shared by the bands of a point
            out[name] = np.broadcast_to(
                array.reshape((n_points, 1) + array.shape[1:]), (n_points, bands) + array.shape[1:]
            )
        else:
            out[name] = array.reshape((n_points, bands) + array.shape[1:])
    return out


def _describe(params, measurement, options, aggregate):
    microfacet = options["model"] in _INDEX_MODELS
    units = {
        "diffuse_reflectance": ("Rd", "1"),
        "specular_reflectance": (
            "F(n, 0°), the normal-incidence Fresnel reflectance of the fitted n"
            if microfacet
            else "Rs, the factor of F(n, θi)·exp(−(α/σ)²)/cos θr",
            "1",
        ),
        "roughness": (
            "degrees(m), the facet distribution's width in degrees (model microfacet, ggx), else sigma"
            if microfacet
            else "sigma",
            "degree",
        ),
        "refractive_index": ("n", "1"),
        "rmse": ("residual of the full model against reflection (lit, unsaturated samples)", "1"),
        "beckmann_m": ("m, RMS slope of the Beckmann facets", "1"),
        "specular_reflectance_2": ("Rs of the broader lobe of the two-lobe model", "1"),
        "roughness_2": ("sigma of the broader lobe of the two-lobe model", "degree"),
        "chi2": (
            "chi-squared of the fit against the noise (given, or measured by a censored fit), censored "
            "samples -2 ln P(value >= ceiling) (SPEC §11); NaN for li2007 and where the noise is unknown",
            "1",
        ),
        "dof": ("degrees of freedom of chi2: samples used minus free parameters", "1"),
        "fitted_normal_tilt": (
            "normal tilt τ the fit used: the given normal_tilt; else li2007's from the specular peak "
            "(SPEC §1, §5.1), the nonlinear and censored fits' fitted with the other parameters (SPEC §11)",
            "degree",
        ),
    }
    for name in list(params.data_vars):
        base = name.removesuffix("_sd").removesuffix("_point")
        if base in units:
            long_name, unit = units[base]
            if name.endswith("_sd"):
                long_name = f"standard error of {name.removesuffix('_sd')}"
            elif name.endswith("_point"):
                long_name = f"{long_name}, per point"
            params[name].attrs.update(long_name=long_name, units=unit)
    params["status"].attrs.update(long_name="FitStatus code", flag_meanings=FitStatus.describe())
    params["model"].attrs.update(
        long_name="reflection model fitted", flag_meanings="; ".join(f"{c}: {m}" for m, c in MODEL_CODES.items())
    )
    params["iterations"].attrs.update(
        long_name="separation iterations" if options["method"] == "li2007" else "solver iterations"
    )
    if "refractive_index_interval" in params:
        kind = (
            "profile interval of the SSD (SPEC §6)"
            if options["fresnel"] == "estimate"
            else "profile-likelihood interval (SPEC §11)"
        )
        params["refractive_index_interval"].attrs.update(long_name=f"95% {kind}")
    if "specular_reflectance_interval" in params:
        params["specular_reflectance_interval"].attrs.update(
            long_name="95% profile-likelihood interval of specular_reflectance (SPEC §11)"
        )
    fresnel = options["fresnel"]
    sep = options["separation"]
    params.attrs.update(
        title="dichroma parameters",
        software=f"dichroma {__version__}",
        method=options["method"],
        model=options["model"],
        joint=int(options["joint"]),
        threshold=sep["threshold"],
        fresnel="none" if fresnel is None else str(fresnel),
        floor="none" if options["floor"] is None else options["floor"],
        specular_threshold=sep["specular_threshold"],
        tol=sep["tol"],
        max_iter=sep["max_iter"],
        aggregate=aggregate,
        # SPEC §11: POOR_FIT needs the noise given; a noise the fit measured gives a chi2 but no test
        poor_fit_tested=int(options["method"] != "li2007" and bool((_noise_sd(measurement).values > 0).all())),
        normal_tilt="given"
        if "normal_tilt" in measurement.variables
        else ("estimated from the specular peak" if options["method"] == "li2007" else "fitted"),
        standard_errors="from the information matrix"
        + ("" if options["method"] == "li2007" else ", times max(1, sqrt(chi2/dof)) where the noise is given")
        + (
            "; Rd and Rs with the dark and white means' errors (dark_level_sd, white_level_sd) added"
            if "white_level_sd" in measurement.variables
            else ""
        ),
        saturated=(
            "flagged in the measurement"
            if "saturated" in measurement.variables
            else "none flagged: a flat top of two or more equal maxima of a curve"
        ),
        source=str(measurement.encoding.get("source", measurement.attrs.get("title", ""))),
    )
