"""Full-curve fits of the dichromatic model, beyond the dissertation.

``method``:

- ``"li2007"``: the dissertation's separation (SPEC §4) and log-linear
  specular fit (SPEC §5), the reference;
- ``"nonlinear"``: least squares in the linear domain on the unsaturated
  samples, started from the li2007 estimate;
- ``"censored"``: maximum likelihood under Gaussian noise of ``noise_sd`` in
  which each saturated sample counts as what it is, a true value at or above
  its ceiling (:mod:`dichroma.likelihood`).

``model``:

- ``"torrance-sparrow"``: ``E = Rd cos θi + Rs·F·exp(−(α/σ)²)/cos θr`` (SPEC §2);
- ``"microfacet"``: ``E = Rd cos θi + π F(n, θd) D(α; m) G / (4 cos θr)``
  (:func:`dichroma.models.microfacet`). In calibrated units (SPEC §0) the
  magnitude of the lobe is fixed by ``F``, so ``n`` is estimated and no free
  ``Rs`` is fitted; ``specular_reflectance`` reports ``F(n, 0°)``.

``joint=True`` fits all bands of a point in one problem: ``Rd(λ)`` per band,
the specular parameters shared, as they are for a dielectric (SPEC §2).

The nonlinear fits start from the li2007 estimate (a short separation), or,
where a closed-form grid over σ fits the data better, from the grid's best
(:func:`_better_start`); points that end on a bound of the parameter box or
unconverged are solved again from other widths. The batched solver is
:mod:`dichroma.optimize`; one-band Torrance–Sparrow problems and the li2007
estimate itself run in the compiled kernels of :mod:`dichroma.compiled` and
:mod:`dichroma.li2007_kernel` unless ``KERNELS`` (``DICHROMA_KERNELS``) is ``"numpy"``.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, fields

import numpy as np
from scipy.special import ndtri

from ..errors import InputError
from ..li2007.separation import separate_curves
from ..li2007.specular import SpecularResult, fit_specular_curves
from ..models.geometry import (
    cos_deg,
    half_angle,
    incidence_angle,
    is_lit,
    lit_cosines,
    microfacet_incidence,
    tilt_column,
)
from ..models.lobes import MicrofacetLobe, TorranceSparrowLobe
from ..models.reflection import fresnel as fresnel_reflectance
from ..models.reflection import lambert, torrance_sparrow
from ..status import FitStatus
from ..validation import (
    as_curves,
    check_choice,
    check_finite,
    check_floor,
    has_not_finite,
    parse_fresnel,
    separation_options,
)
from .optimize import Problem, Solution, solve

METHODS = ("li2007", "nonlinear", "censored")
#: The method of :func:`fit`, :func:`dichroma.fit_specular` and :func:`dichroma.estimate` when none is given.
DEFAULT_METHOD = "li2007"
#: ``"compiled"``: per-wavelength Torrance–Sparrow fits run in :mod:`dichroma.compiled`;
#: ``"numpy"``: everything in :mod:`dichroma.optimize`, the reference (environment
#: variable ``DICHROMA_KERNELS``).
KERNELS = os.environ.get("DICHROMA_KERNELS", "compiled")
MODELS = ("torrance-sparrow", "microfacet")
#: Level of the reported interval of n.
INTERVAL_LEVEL = 0.95
#: Box of the nonlinear parameters: σ in degrees, m (RMS slope), n.
SIGMA_RANGE = (0.05, 90.0)
M_RANGE = (1e-3, 1.5)
INDEX_RANGE = (1.001, 5.0)
#: Rs below this fraction of the curve's scale counts as no specular lobe.
RS_FLOOR = 1e-9
#: Starting σ where the li2007 fit gives none, and the σ of the restarts (degrees).
SIGMA_START = 10.0
RESTART_SIGMAS = (3.0, 8.0, 20.0, 40.0)
#: σ (degrees) of the closed-form grid that checks the li2007 start.
SIGMA_GRID = np.geomspace(1.0, 60.0, 16)
#: Curves per thread below which the li2007 start runs in one thread.
THREAD_CURVES = 2048
#: Stopping rules of the solver: an accepted step that changes no parameter by more than
#: XTOL relative, or lowers the cost by at most FTOL of it (:func:`dichroma.optimize.solve`).
XTOL, FTOL = 1e-10, 1e-15
#: Tolerance and iteration cap of the li2007 separation when it only starts a nonlinear fit.
START_TOL = 1e-2
START_ITERATIONS = 2


@dataclass(frozen=True)
class FitResult:
    """Outcome of :func:`fit`. Per-curve arrays have the curves' leading shape;
    with ``joint=True`` the diffuse ones have a last axis of bands and the
    specular ones the shape of the points.

    ``*_sd`` are standard errors from the information matrix of the fit;
    ``refractive_index_interval`` (..., 2) is the 95 % interval of ``n``, low and
    high. ``beckmann_m`` is NaN under the Torrance–Sparrow model, ``refractive_index``
    NaN where it is not estimated. ``rmse`` is the residual over the lit,
    unsaturated samples, per curve.
    """

    diffuse_reflectance: np.ndarray
    diffuse_reflectance_sd: np.ndarray
    specular_reflectance: np.ndarray
    specular_reflectance_sd: np.ndarray
    roughness: np.ndarray
    roughness_sd: np.ndarray
    beckmann_m: np.ndarray
    beckmann_m_sd: np.ndarray
    refractive_index: np.ndarray
    refractive_index_sd: np.ndarray
    refractive_index_interval: np.ndarray
    normal_tilt: np.ndarray
    status: np.ndarray
    iterations: np.ndarray
    rmse: np.ndarray


def check_fit_options(method, model, joint, fresnel):
    """The estimator's options, checked together (see :func:`dichroma.fit`)."""
    check_choice("method", method, METHODS)
    check_choice("model", model, MODELS)
    if model == "microfacet" and method == "li2007":
        raise InputError(
            "model 'microfacet' needs method 'nonlinear' or 'censored'; li2007 fits the Torrance–Sparrow form"
        )
    if model == "microfacet" and fresnel is not None:
        raise InputError("model 'microfacet' estimates n itself; leave fresnel unset")
    if isinstance(fresnel, str) and method != "li2007":
        raise InputError(
            "fresnel 'estimate' is the li2007 grid (SPEC §6); with method nonlinear or censored use model 'microfacet'"
        )
    if joint and method == "li2007":
        raise InputError("joint fits need method 'nonlinear' or 'censored'; li2007 fits each wavelength alone")


def plateau_mask(values):
    """Samples equal to their curve's maximum where at least two share it: the
    flat top a clipped sensor leaves, used as the saturation mask when none is given."""
    top = values.max(axis=-1, keepdims=True)
    at_top = (values == top) & (top > 0)  # a curve of zeros is dark, not clipped
    return at_top & (at_top.sum(axis=-1, keepdims=True) >= 2)


def fit(
    reflection,
    incidence,
    *,
    saturated=None,
    noise_sd=0.0,
    normal_tilt=None,
    method="censored",
    model="torrance-sparrow",
    joint=False,
    fresnel=None,
    diffuse=True,
    threshold="mean",
    specular_threshold=0.0,
    tol=1e-6,
    max_iter=100,
    floor=0.01,
) -> FitResult:
    """Fit the dichromatic model to whole curves: Rd, Rs, σ (and n) together.

    Parameters
    ----------
    reflection : array_like, shape (..., J), or (..., B, J) with ``joint=True``
        Calibrated reflection values over the light positions. A curve (with
        ``joint=True``, a point) holding NaN or ±inf gets NaN estimates and
        status ``INVALID_INPUT``; the others are fitted as if it were absent.
    incidence : array_like, shape (J,)
        Light positions θL in degrees, strictly increasing.
    saturated : array_like of bool, same shape as ``reflection``, optional
        Samples whose raw count reached the ceiling. ``None``: a flat top of two
        or more samples equal to the curve's maximum counts as saturated.
    noise_sd : float or array_like, shape (...) (``(..., B)`` when joint)
        Sensor noise SD in reflection units. 0 means unknown: it is then
        estimated from the residuals of the unsaturated samples.
    normal_tilt : array_like, shape (...) (the points' shape when joint), optional
        τ in degrees; ``None``: estimated from the specular peak (SPEC §1).
    method : {"censored", "nonlinear", "li2007"}
        See the module docstring.
    model : {"torrance-sparrow", "microfacet"}
        ``"microfacet"`` needs ``method="nonlinear"`` or ``"censored"`` and estimates n.
    joint : bool
        Share the specular parameters across the bands of a point.
    fresnel : None, float or "estimate"
        Torrance–Sparrow only: ``None`` for F = 1, a known refractive index, or
        (with ``method="li2007"``) ``"estimate"`` for the grid of SPEC §6.
    diffuse : bool
        ``False`` fits the specular lobe alone (specular components such as Table 6.1's).
    threshold, specular_threshold, tol, floor
        Options of the li2007 separation and specular fit that start the fit.
    max_iter : int
        Iteration cap of the separation and of the nonlinear solver.
    """
    options = separation_options(threshold, specular_threshold, tol, max_iter)
    floor = check_floor(floor)
    fresnel = parse_fresnel(fresnel)
    check_fit_options(method, model, joint, fresnel)
    values = np.asarray(reflection, dtype=float)
    if joint and values.ndim < 2:
        raise InputError(f"with joint=True, reflection must have shape (..., bands, J); got shape {values.shape}")
    curves = as_curves(values, incidence, saturated=saturated, name="reflection", allow_invalid=True)
    shape = curves.leading_shape
    points = shape[:-1] if joint else shape
    bands = shape[-1] if joint else 1
    noise = np.asarray(noise_sd, dtype=float)
    check_finite("noise_sd", noise)
    if (noise < 0).any():
        raise InputError("noise_sd must be non-negative")
    try:
        noise = np.broadcast_to(noise, shape).reshape(-1, bands)
        if isinstance(fresnel, np.ndarray):
            fresnel = np.broadcast_to(fresnel, shape).reshape(-1, bands)
    except ValueError:
        raise InputError(f"noise_sd and fresnel must be scalars or of shape {shape}") from None
    tilt = None
    if normal_tilt is not None:
        tilt = as_curves(np.zeros(points + (3,)), [0.0, 1.0, 2.0], normal_tilt=normal_tilt).normal_tilt
    flat = curves.values.reshape(-1, bands, curves.incidence.size)
    sat = None if curves.saturated is None else curves.saturated.reshape(flat.shape)
    out = fit_points(
        flat,
        curves.incidence,
        saturated=sat,
        noise_sd=noise,
        normal_tilt=tilt,
        method=method,
        model=model,
        fresnel=fresnel,
        diffuse=diffuse,
        options=options,
        floor=floor,
    )
    per_band = shape if joint else points
    fields = {}
    for name, array in out.items():
        if name in ("diffuse_reflectance", "diffuse_reflectance_sd", "rmse"):
            fields[name] = array.reshape(per_band)
        elif name == "refractive_index_interval":
            fields[name] = array.reshape(points + (2,))
        else:
            fields[name] = array.reshape(points)
    return FitResult(**fields)


def fit_points(values, incidence, *, saturated, noise_sd, normal_tilt, method, model, fresnel, diffuse, options, floor):
    """Kernel of :func:`fit` on points ``(N, B, J)``; no validation.

    float32 curves go to the compiled li2007 kernel as they are (it reads each
    sample as a float64, exactly), to every other kernel as float64.

    ``B = 1`` is a per-wavelength fit; for ``B > 1`` the specular parameters are
    shared by the bands. ``noise_sd`` and a known ``fresnel`` are (N, B);
    ``normal_tilt`` is (N,) or ``None``. Returns a dict of the
    :class:`FitResult` fields, diffuse ones (N, B), specular ones (N,).
    A point with a sample that is not finite gets NaN and ``INVALID_INPUT``
    (:func:`_valid_points_only`).
    """
    if has_not_finite(values):
        return _valid_points_only(
            values,
            incidence,
            saturated=saturated,
            noise_sd=noise_sd,
            normal_tilt=normal_tilt,
            method=method,
            model=model,
            fresnel=fresnel,
            diffuse=diffuse,
            options=options,
            floor=floor,
        )
    if not (values.dtype == np.float32 and method == "li2007" and _compiled_li2007(diffuse, fresnel)):
        values = np.asarray(values, dtype=float)
    n_points, bands, n_samples = values.shape
    flat = values.reshape(-1, n_samples)
    if saturated is None:
        finite_top = np.where(np.isfinite(flat), flat, -np.inf)
        saturated = plateau_mask(finite_top).reshape(values.shape)
    known_n = (
        None
        if fresnel is None or isinstance(fresnel, str)
        else np.broadcast_to(np.asarray(fresnel, float), (n_points, bands))
    )
    separation = options
    if method != "li2007":  # a start needs no converged separation: its first iterations place Rd within a few %
        separation = dict(
            options, tol=max(options["tol"], START_TOL), max_iter=min(options["max_iter"], START_ITERATIONS)
        )
    start = _li2007_threads(
        flat,
        incidence,
        saturated.reshape(flat.shape),
        noise_sd.reshape(-1),
        normal_tilt,
        bands,
        "estimate" if isinstance(fresnel, str) else (None if known_n is None else known_n.reshape(-1)),
        diffuse,
        separation,
        floor,
    )
    if method == "li2007":
        return _li2007_outputs(start, values, incidence, saturated, known_n)
    tilt = normal_tilt
    if tilt is None:
        tilt = (
            np.nanmedian(start["normal_tilt"].reshape(n_points, bands), axis=1) if bands > 1 else start["normal_tilt"]
        )
        tilt = np.nan_to_num(tilt)
    return _nonlinear(
        values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, options["max_iter"]
    )


def _valid_points_only(values, incidence, *, saturated, noise_sd, normal_tilt, fresnel, **kwargs):
    """:func:`fit_points` of the points whose samples are all finite; the others get NaN
    (their given tilt, where one is given), ``INVALID_INPUT`` and no iterations. Every
    point is fitted on its own, so the valid ones come out as they would alone."""
    bad = ~np.isfinite(values).all(axis=(1, 2))
    rows = np.flatnonzero(~bad)
    if rows.size == 0:  # a stand-in point gives the outputs' layout
        rows, values = np.zeros(1, int), np.zeros((1,) + values.shape[1:], values.dtype)
        saturated = None if saturated is None else np.zeros(values.shape, bool)
    pick = lambda a: a if a is None or isinstance(a, str) or np.ndim(a) == 0 else a[rows]  # noqa: E731
    part = fit_points(
        values[rows],
        incidence,
        saturated=pick(saturated),
        noise_sd=pick(noise_sd),
        normal_tilt=pick(normal_tilt),
        fresnel=pick(fresnel),
        **kwargs,
    )
    if bad.all():
        rows = rows[:0]
    out = {}
    for name, array in part.items():
        fill = {"status": FitStatus.INVALID_INPUT, "iterations": 0}.get(name, np.nan)
        out[name] = np.full((bad.size,) + array.shape[1:], fill, array.dtype)
        out[name][rows] = array[: rows.size]
    if normal_tilt is not None:
        out["normal_tilt"][bad] = normal_tilt[bad]
    return out


def _li2007_threads(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor):
    """:func:`_li2007` on blocks of points in threads when it runs in NumPy only
    (NumPy releases the GIL); every curve is independent, so the result does not
    depend on the blocks."""
    n_points = flat.shape[0] // bands
    workers = min(os.cpu_count() or 1, n_points * bands // THREAD_CURVES)
    if (
        workers < 2
        or _compiled_li2007(diffuse, fresnel)
        or (_parallel_kernels(diffuse, fresnel) and not _layer_allows_threads())
    ):
        return _li2007(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor)
    edges = np.linspace(0, n_points, workers + 1).astype(int)
    rows = [slice(a * bands, b * bands) for a, b in zip(edges[:-1], edges[1:])]
    per_curve = lambda a, r: None if a is None or isinstance(a, str) else a[r]  # noqa: E731
    with ThreadPoolExecutor(workers) as pool:
        parts = list(
            pool.map(
                lambda k: _li2007(
                    flat[rows[k]],
                    incidence,
                    saturated[rows[k]],
                    noise[rows[k]],
                    None if tilt is None else tilt[edges[k] : edges[k + 1]],
                    bands,
                    fresnel if isinstance(fresnel, str) else per_curve(fresnel, rows[k]),
                    diffuse,
                    options,
                    floor,
                ),
                range(workers),
            )
        )
    out = {key: np.concatenate([p[key] for p in parts]) for key in parts[0] if key != "specular"}
    out["specular"] = SpecularResult(
        *(np.concatenate([getattr(p["specular"], f.name) for p in parts]) for f in fields(SpecularResult))
    )
    return out


def _li2007(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor):
    """The dissertation's estimates per curve (flat (N·B, J)): the reference and the start."""
    curve_tilt = None if tilt is None else np.repeat(tilt, bands)
    if _compiled_li2007(diffuse, fresnel):
        return _li2007_compiled(flat, incidence, saturated, noise, curve_tilt, options, floor)
    if diffuse and KERNELS != "numpy":  # with n known or estimated: the compiled separation, then the n grid
        specular, rd, rd_sd, iterations, sep_status, used_tilt = _separate_compiled(
            flat, incidence, saturated, curve_tilt, options
        )
    elif diffuse:
        sep = separate_curves(flat, incidence, saturated=saturated, normal_tilt=curve_tilt, **options)
        specular, rd, rd_sd, iterations = (
            sep.specular,
            sep.diffuse_reflectance,
            sep.diffuse_reflectance_sd,
            sep.iterations,
        )
        sep_status, used_tilt = sep.status, sep.normal_tilt
    else:
        specular = flat
        rd = rd_sd = np.zeros(flat.shape[0])
        iterations = np.zeros(flat.shape[0], np.int32)
        sep_status, used_tilt = np.full(flat.shape[0], FitStatus.OK, np.int8), curve_tilt
    spec = fit_specular_curves(
        specular, incidence, saturated=saturated, noise_sd=noise, normal_tilt=curve_tilt, fresnel=fresnel, floor=floor
    )
    separated = np.isin(sep_status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    status = np.where(separated & (spec.status != FitStatus.OK), spec.status, sep_status).astype(np.int8)
    if tilt is not None:
        geometry_tilt = curve_tilt
    else:  # the separation's estimate from the peak of E, or the specular fit's from its lobe
        geometry_tilt = used_tilt if diffuse else spec.normal_tilt
    return dict(
        diffuse_reflectance=rd,
        diffuse_reflectance_sd=rd_sd,
        iterations=iterations,
        status=status,
        specular=spec,
        normal_tilt=geometry_tilt,
        diffuse_tilt=np.zeros(flat.shape[0]) if used_tilt is None else used_tilt,
    )


def _compiled_li2007(diffuse, fresnel):
    """Whether :func:`_li2007` runs through the fused compiled kernel."""
    return KERNELS != "numpy" and diffuse and fresnel is None


def _parallel_kernels(diffuse, fresnel):
    """Whether :func:`_li2007` runs compiled kernels with threads of their own (the
    separation, the n grid) besides NumPy."""
    return KERNELS != "numpy" and (diffuse or isinstance(fresnel, str))


@functools.cache
def _layer_allows_threads():
    """Whether several threads may run Numba's parallel kernels at once: its
    ``workqueue`` threading layer aborts the process then; ``omp`` and ``tbb``
    allow it (the NumPy parts of the fit then run in threads too). The layer is
    chosen once per process."""
    import numba

    from ..kernels.li2007 import start_threads

    start_threads()  # the layer is chosen at the first parallel call
    return numba.threading_layer() != "workqueue"


def _kernel_arguments(flat, incidence, saturated, curve_tilt, options):
    """The arguments the compiled li2007 kernels share, in their order."""
    incidence = np.asarray(incidence, dtype=float)
    if not (np.diff(incidence) > 0).all():  # validated before; the kernel's lit samples are one range
        raise ValueError("the compiled li2007 kernel needs strictly increasing light positions")
    tilt = np.zeros(flat.shape[0]) if curve_tilt is None else np.ascontiguousarray(curve_tilt, dtype=float)
    dtype = np.float32 if flat.dtype == np.float32 else float  # the kernels read float32 as it is
    return (
        np.ascontiguousarray(flat, dtype=dtype),
        np.ascontiguousarray(saturated, dtype=bool),
        tilt,
        curve_tilt is not None,
        incidence,
        ("mean", "half", "max").index(options["threshold"]),
        float(options["specular_threshold"]),
        float(options["tol"]),
        int(options["max_iter"]),
    )


def _separate_compiled(flat, incidence, saturated, curve_tilt, options):
    """:func:`separate_curves` through :func:`dichroma.li2007_kernel.separate_all`."""
    from ..kernels.li2007 import separate_all

    rd, log_se, iterations, status, tilt, specular = separate_all(
        *_kernel_arguments(flat, incidence, saturated, curve_tilt, options)
    )
    return specular, rd, rd * log_se, iterations, status, tilt


def _li2007_compiled(flat, incidence, saturated, noise, curve_tilt, options, floor):
    """:func:`_li2007` with F = 1 through :func:`dichroma.li2007_kernel.li2007_curves`."""
    from ..kernels.li2007 import li2007_curves

    n_curves = flat.shape[0]
    values, saturated, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter = _kernel_arguments(
        flat, incidence, saturated, curve_tilt, options
    )
    (rd, log_se, iterations, sep_status, sep_tilt, rs, sigma, spec_status, spec_tilt, rs_sd, sigma_sd, rmse) = (
        li2007_curves(
            values,
            saturated,
            np.ascontiguousarray(noise, dtype=float),
            tilt,
            has_tilt,
            incidence,
            threshold,
            specular_threshold,
            tol,
            max_iter,
            0.0 if floor is None else float(floor),
            floor is not None,
        )
    )
    nan = np.full(n_curves, np.nan)
    spec = SpecularResult(rs, sigma, nan, np.full((n_curves, 2), np.nan), spec_tilt, spec_status, rs_sd, sigma_sd)
    separated = np.isin(sep_status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    status = np.where(separated & (spec_status != FitStatus.OK), spec_status, sep_status).astype(np.int8)
    return dict(
        diffuse_reflectance=rd,
        diffuse_reflectance_sd=rd * log_se,
        iterations=iterations,
        status=status,
        specular=spec,
        normal_tilt=sep_tilt if curve_tilt is None else curve_tilt,
        diffuse_tilt=sep_tilt,
        rmse=rmse,
    )


def _li2007_outputs(start, values, incidence, saturated, known_n):
    spec = start["specular"]
    n_curves = values.shape[0] * values.shape[1]
    index = spec.refractive_index if known_n is None else known_n.reshape(-1)
    if "rmse" in start:  # the compiled kernel computed it
        rmse = start["rmse"]
    else:
        rmse = _li2007_rmse(values.reshape(n_curves, -1), incidence, saturated.reshape(n_curves, -1), start, index)
    nan = np.full(n_curves, np.nan)
    return dict(
        diffuse_reflectance=start["diffuse_reflectance"][:, None],
        diffuse_reflectance_sd=start["diffuse_reflectance_sd"][:, None],
        specular_reflectance=spec.specular_reflectance,
        specular_reflectance_sd=spec.specular_reflectance_sd,
        roughness=spec.roughness,
        roughness_sd=spec.roughness_sd,
        beckmann_m=nan,
        beckmann_m_sd=nan,
        refractive_index=spec.refractive_index,
        refractive_index_sd=nan,
        refractive_index_interval=spec.refractive_index_interval,
        normal_tilt=spec.normal_tilt,
        status=start["status"],
        iterations=start["iterations"],
        rmse=rmse[:, None],
    )


def _li2007_rmse(values, incidence, saturated, start, index):
    spec = start["specular"]
    with np.errstate(invalid="ignore"):
        return model_rmse(
            values,
            incidence,
            saturated,
            start["diffuse_reflectance"],
            spec.specular_reflectance,
            spec.roughness,
            None if np.isnan(index).all() else index,
            diffuse_tilt=start["diffuse_tilt"],
            specular_tilt=spec.normal_tilt,
        )


def model_rmse(values, incidence, saturated, rd, rs, sigma, n, *, diffuse_tilt, specular_tilt):
    """RMS residual of the li2007 model against the measured curves ``(N, J)``.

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


def _nonlinear(values, incidence, saturated, noise_sd, tilt, start, method, model, known_n, diffuse, max_iter):
    n_points, bands, _ = values.shape
    t = np.asarray(tilt, dtype=float)[:, None, None]
    theta_i = incidence_angle(incidence, t)
    lit = is_lit(theta_i)
    finite = np.isfinite(values)
    use = lit & finite & ~(saturated if method == "nonlinear" else np.zeros_like(saturated))
    censored = use & saturated if method == "censored" else np.zeros_like(use)
    clean_values = np.where(finite, values, 0.0)
    basis = lit_cosines(incidence, t[:, 0, 0]) if diffuse else None
    alpha = half_angle(incidence, t)
    theta_r = -t  # the same for every sample of a point: (N, 1, 1)
    scale = np.abs(np.where(use, clean_values, 0.0)).max(axis=(1, 2))
    scale = np.where(scale > 0, scale, 1.0)

    spec = start["specular"]
    rs0 = _point_value(spec.specular_reflectance, n_points, bands)
    sigma0 = _point_value(spec.roughness, n_points, bands)
    rd0 = np.nan_to_num(start["diffuse_reflectance"].reshape(n_points, bands)) if diffuse else np.zeros((n_points, 0))
    residual_peak = np.where(
        use & ~censored, clean_values - (rd0[:, :, None] * basis[:, None, :] if diffuse else 0.0), -np.inf
    ).max(axis=(1, 2))
    rs0 = np.where(np.isfinite(rs0) & (rs0 > 0), rs0, np.maximum(residual_peak, 1e-3 * scale))
    sigma0 = np.where(np.isfinite(sigma0) & (sigma0 > 0), sigma0, SIGMA_START)

    if model == "torrance-sparrow":
        factor = np.where(lit, 1.0 / cos_deg(theta_r), 0.0)
        if known_n is not None:
            factor = factor * fresnel_reflectance(known_n[:, :, None], theta_i)
        lobe = TorranceSparrowLobe(alpha, factor)
        theta0 = np.stack([np.log(rs0), np.log(sigma0)], axis=1)
        rd0, theta0 = _better_start(
            clean_values,
            use & ~saturated,
            use & saturated,
            1.0 / np.where(noise_sd > 0, noise_sd, 1.0) ** 2,
            basis,
            lobe,
            t[:, 0, 0],
            rd0,
            theta0,
            scale,
        )
        lower = np.stack([np.log(RS_FLOOR * scale), np.full(n_points, np.log(SIGMA_RANGE[0]))], axis=1)
        upper = np.stack([np.log(1e6 * scale), np.full(n_points, np.log(SIGMA_RANGE[1]))], axis=1)
    else:
        lobe = MicrofacetLobe(alpha, microfacet_incidence(incidence) + 0 * t, theta_i, theta_r, lit)
        m0 = np.clip(np.radians(sigma0), *M_RANGE)
        f0 = np.clip(4.0 * m0**2 * rs0, 1e-4, 0.5)
        n0 = (1.0 + np.sqrt(f0)) / (1.0 - np.sqrt(f0))
        theta0 = np.stack([np.log(m0), np.log(np.clip(n0, *INDEX_RANGE) - 1.0)], axis=1)
        lower = np.tile(np.log([M_RANGE[0], INDEX_RANGE[0] - 1.0]), (n_points, 1))
        upper = np.tile(np.log([M_RANGE[1], INDEX_RANGE[1] - 1.0]), (n_points, 1))

    values_in = np.where(use, clean_values, 0.0)
    known_noise = (noise_sd > 0).all(axis=1)
    noise = np.where(noise_sd > 0, noise_sd, 1.0)
    linear0 = rd0
    if method == "censored" and not known_noise.all():
        # Noise unknown: a fit of the unsaturated samples measures it first, band by band.
        free = use & ~censored
        # several bands: a second round weights each band by its first estimate, so a
        # noisy band no longer sets the shared lobe the quiet ones are measured against
        for _ in range(1 if bands == 1 else 2):
            plain = Problem(values_in, free, np.zeros_like(censored), noise, basis, lobe)
            first = _solve(plain, linear0, theta0, lower, upper, _restarts(model, theta0), max_iter)
            shared, _ = lobe(first.theta, np.arange(n_points), False)
            fitted = shared + (first.linear[:, :, None] * basis[:, None, :] if diffuse else 0.0)
            dof = np.maximum(free.sum(axis=2) - diffuse - theta0.shape[1] / bands, 1.0)
            rms = np.sqrt(np.where(free, (values_in - fitted) ** 2, 0.0).sum(axis=2) / dof)
            noise = np.where(noise_sd > 0, noise_sd, np.maximum(rms, 1e-12 * scale[:, None]))
        linear0, theta0 = first.linear, first.theta
        known_noise = np.ones(n_points, bool)
    problem = Problem(values_in, use, censored, noise, basis, lobe)
    sol = _solve(problem, linear0, theta0, lower, upper, _restarts(model, theta0), max_iter)

    n_params = bands * diffuse + theta0.shape[1]
    count = use.sum(axis=(1, 2))
    inflate = np.where(known_noise, 1.0, _residual_sd(sol.cost, count, n_params) ** 2)
    var_lin = sol.var_linear * inflate[:, None]
    cov = sol.cov_theta * inflate[:, None, None]
    sd_theta = _sqrt(np.einsum("npp->np", cov))

    status = np.full(n_points, FitStatus.OK, dtype=np.int8)
    status[~sol.converged] = FitStatus.NOT_CONVERGED
    status[count - censored.sum(axis=(1, 2)) <= n_params] = FitStatus.TOO_FEW_SAMPLES
    status[~(use & ~censored).any(axis=(1, 2))] = FitStatus.ALL_SATURATED
    status[~lit.any(axis=(1, 2))] = FitStatus.NO_LIT_SAMPLES
    status[~finite.all(axis=(1, 2))] = FitStatus.INVALID_INPUT

    nan = np.full(n_points, np.nan)
    p0, p1 = np.exp(sol.theta[:, 0]), np.exp(sol.theta[:, 1])
    # A lobe that vanished into its floor, or whose width ended on a bound (a spike
    # or a flat offset), is not determined by the data: no specular estimate.
    at_lower = sol.theta <= lower + 1e-6
    at_bound = at_lower | (sol.theta >= upper - 1e-6)
    undetermined = at_lower[:, 1] | at_bound[:, 0] if model == "microfacet" else at_lower[:, 0] | at_bound[:, 1]
    status[np.isin(status, (FitStatus.OK, FitStatus.NOT_CONVERGED)) & undetermined] = FitStatus.NO_SPECULAR
    if model == "torrance-sparrow":
        rs, sigma = p0, p1
        out = dict(
            specular_reflectance=rs,
            specular_reflectance_sd=rs * sd_theta[:, 0],
            roughness=sigma,
            roughness_sd=sigma * sd_theta[:, 1],
            beckmann_m=nan,
            beckmann_m_sd=nan,
            refractive_index=nan,
            refractive_index_sd=nan,
            refractive_index_interval=np.full((n_points, 2), np.nan),
        )
    else:
        m, index = p0, 1.0 + p1
        half = ndtri(0.5 + INTERVAL_LEVEL / 2) * sd_theta[:, 1]
        with np.errstate(over="ignore"):  # an undetermined n: the interval reaches infinity
            interval = 1.0 + np.exp(sol.theta[:, 1, None] + np.stack([-half, half], axis=1))
        f0 = fresnel_reflectance(index, 0.0)
        df0 = 4.0 * (index - 1.0) / (index + 1.0) ** 3  # d/dn ((n − 1)/(n + 1))²
        out = dict(
            specular_reflectance=f0,
            specular_reflectance_sd=np.abs(df0) * p1 * sd_theta[:, 1],
            roughness=np.degrees(m),
            roughness_sd=np.degrees(m * sd_theta[:, 0]),
            beckmann_m=m,
            beckmann_m_sd=m * sd_theta[:, 0],
            refractive_index=index,
            refractive_index_sd=p1 * sd_theta[:, 1],
            refractive_index_interval=interval,
        )

    rmse = sol.rmse
    if rmse is None:
        mu, _ = lobe(sol.theta, np.arange(n_points), False)
        if diffuse:
            mu = sol.linear[:, :, None] * basis[:, None, :] + mu
        unsat = lit & finite & ~saturated
        with np.errstate(invalid="ignore"):
            rmse = np.sqrt(np.where(unsat, (clean_values - mu) ** 2, 0.0).sum(axis=2) / unsat.sum(axis=2))

    fitted = np.isin(status, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    for name, array in out.items():
        out[name] = np.where(fitted.reshape((-1,) + (1,) * (array.ndim - 1)), array, np.nan)
    rd = sol.linear if diffuse else np.zeros((n_points, bands))
    rd_sd = _sqrt(var_lin) if diffuse else np.zeros((n_points, bands))
    # Rd of a band needs unsaturated samples of that band (in a joint fit a band can lack them)
    keep_rd = (fitted | (status == FitStatus.NO_SPECULAR))[:, None] & (use & ~censored).any(axis=2)
    out.update(
        diffuse_reflectance=np.where(keep_rd, rd, np.nan),
        diffuse_reflectance_sd=np.where(keep_rd, rd_sd, np.nan),
        normal_tilt=np.asarray(tilt, dtype=float),
        status=status,
        iterations=sol.iterations,
        rmse=rmse,
    )
    return out


def _solve(problem, linear0, theta0, lower, upper, restarts, max_iter):
    """:func:`dichroma.optimize.solve`, or its compiled twin for one-band
    Torrance–Sparrow problems (the per-wavelength fits) unless ``KERNELS`` is ``"numpy"``."""
    lobe = problem.lobe
    n_points, bands, _ = problem.values.shape
    if KERNELS == "numpy" or bands != 1 or not isinstance(lobe, TorranceSparrowLobe) or lobe.factor.shape[1] != 1:
        return solve(problem, linear0, theta0, lower, upper, restarts=restarts, max_iter=max_iter, xtol=XTOL, ftol=FTOL)
    from ..kernels.lm import solve_curves

    squeeze = lambda a: np.ascontiguousarray(np.broadcast_to(a, problem.values.shape)[:, 0])  # noqa: E731
    diffuse = problem.basis is not None
    basis = np.ascontiguousarray(problem.basis) if diffuse else np.zeros((n_points, problem.values.shape[2]))
    x0 = np.column_stack([linear0[:, 0] if diffuse else np.zeros(n_points), theta0])
    starts = np.stack(restarts) if len(restarts) else np.zeros((0, n_points, 2))
    x, cost, iterations, converged, var_lin, cov, rmse = solve_curves(
        squeeze(problem.values),
        squeeze(problem.use),
        squeeze(problem.censored),
        np.ascontiguousarray(problem.noise_sd[:, 0], dtype=float),
        basis,
        squeeze(lobe.alpha2),
        squeeze(lobe.factor),
        x0,
        np.ascontiguousarray(lower, dtype=float),
        np.ascontiguousarray(upper, dtype=float),
        starts,
        diffuse,
        max_iter,
        XTOL,
        FTOL,
    )
    linear = x[:, :1] if diffuse else np.zeros((n_points, 0))
    return Solution(
        linear,
        x[:, 1:],
        cost,
        iterations,
        converged,
        var_lin[:, None] if diffuse else np.zeros((n_points, 0)),
        cov,
        rmse[:, None],
    )


def _better_start(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale):
    """The li2007 start, or where it fits worse, the best of a σ grid (Torrance–Sparrow).

    For a fixed σ the model is linear in ``Rd`` (per band) and ``Rs`` (shared), so
    every grid σ gets its best ``Rd``, ``Rs`` and SSR over the unsaturated samples
    (``free``, weights ``inv_var`` (N, B)) in closed form, with a few matrix products
    over points that share their geometry. The two starts are then compared by that
    SSR plus, at the saturated samples (``reached``), the squared shortfall of the
    model below the ceiling. The li2007 start can be far off (broad lobes bias its
    Rd, SPEC §4) and lead the solver to a worse local minimum; the grid covers
    the whole range of σ.
    """
    n_points, bands, _ = values.shape
    if lobe.factor.shape[1] != 1:  # a Fresnel factor per band: keep the li2007 start
        return rd0, theta0
    diffuse = basis is not None
    if KERNELS != "numpy" and bands == 1:
        return _better_start_compiled(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale)
    weight, clipped = free * inv_var[:, :, None], reached * inv_var[:, :, None]
    y2 = (weight * values**2).sum(axis=2)
    best = np.full(n_points, np.inf)
    rd_best, rs_best, sigma_best = rd0.copy(), np.exp(theta0[:, 0]), np.exp(theta0[:, 1])
    _, groups = np.unique(tilt, return_inverse=True)
    for g in np.unique(groups):
        rows = np.flatnonzero(groups == g) if groups.max() > 0 else slice(None)  # one geometry: no copies
        first = np.arange(n_points)[rows][0]
        shapes = np.exp(-lobe.alpha2[first, 0][None, :] / SIGMA_GRID[:, None] ** 2) * lobe.factor[first, 0]  # (G, J)
        w, y = weight[rows], values[rows]
        flat = lambda a: a.reshape(-1, a.shape[-1])  # noqa: E731  (one 2-D product, not many small ones)
        product = lambda a, b: (flat(a) @ b.T).reshape(a.shape[:-1] + (b.shape[0],))  # noqa: E731
        s_ff = product(w, shapes**2)  # (n, B, G)
        wy = w * y
        s_fy = product(wy, shapes)
        if diffuse:
            c = basis[rows][:, None, :]
            wc = w * c
            s_cc = (wc * c).sum(axis=2)[:, :, None]
            s_cy = (wy * c).sum(axis=2)[:, :, None]
            s_cf = product(wc, shapes)
            inv = np.divide(1.0, s_cc, out=np.zeros_like(s_cc), where=s_cc > 0)
            num = (s_fy - s_cf * s_cy * inv).sum(axis=1)  # (n, G)
            den = (s_ff - s_cf**2 * inv).sum(axis=1)
            base = (y2[rows] - (s_cy**2 * inv)[:, :, 0]).sum(axis=1)[:, None]
        else:
            num, den, base = s_fy.sum(axis=1), s_ff.sum(axis=1), y2[rows].sum(axis=1)[:, None]
        rs = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
        ssr = np.where(rs > 0, base - rs * num, np.inf)
        pick = np.argmin(ssr, axis=1)
        k = np.arange(pick.size)
        best[rows] = ssr[k, pick]
        rs_best[rows], sigma_best[rows] = rs[k, pick], SIGMA_GRID[pick]
        if diffuse:
            rd_best[rows] = (s_cy[:, :, 0] - s_cf[k, :, pick] * rs_best[rows, None]) * inv[:, :, 0]
    grid = np.stack([np.log(np.maximum(rs_best, RS_FLOOR * scale)), np.log(sigma_best)], axis=1)

    def misfit(rows, rd, theta):
        """SSR over the unsaturated samples plus the squared shortfall below reached ceilings."""
        mu = _grid_model(lobe, rows, rd, theta, basis)
        short = np.minimum(mu - values[rows], 0.0)
        return (weight[rows] * (values[rows] - mu) ** 2 + clipped[rows] * short**2).sum(axis=(1, 2))

    everything = np.arange(n_points)
    current = misfit(everything, rd0, theta0)
    maybe = np.flatnonzero(np.isfinite(best) & (best < current))  # the grid's SSR alone already loses elsewhere
    switch = np.zeros(n_points, bool)
    if maybe.size:
        switch[maybe] = misfit(maybe, rd_best[maybe], grid[maybe]) < current[maybe]
    return np.where(switch[:, None], rd_best, rd0), np.where(switch[:, None], grid, theta0)


def _better_start_compiled(values, free, reached, inv_var, basis, lobe, tilt, rd0, theta0, scale):
    """The same choice as :func:`_better_start`, in :func:`dichroma.compiled.better_starts`."""
    from ..kernels.lm import better_starts

    n_points, _, n_samples = values.shape
    tilts, group = np.unique(tilt, return_inverse=True)
    firsts = np.array([np.flatnonzero(group == g)[0] for g in range(tilts.size)])
    shapes = (
        np.exp(-lobe.alpha2[firsts, 0][:, None, :] / SIGMA_GRID[None, :, None] ** 2)
        * lobe.factor[firsts, 0][:, None, :]
    )
    flat = lambda a: np.ascontiguousarray(np.broadcast_to(a, values.shape)[:, 0])  # noqa: E731
    rd, theta = better_starts(
        flat(values),
        flat(free),
        flat(reached),
        np.ascontiguousarray(inv_var[:, 0]),
        np.ascontiguousarray(basis) if basis is not None else np.zeros((n_points, n_samples)),
        flat(lobe.alpha2),
        flat(lobe.factor),
        shapes,
        group.astype(np.int64),
        SIGMA_GRID,
        basis is not None,
        rd0[:, 0].copy() if basis is not None else np.zeros(n_points),
        np.ascontiguousarray(theta0),
        RS_FLOOR * scale,
    )
    return (rd[:, None] if basis is not None else rd0), theta


def _grid_model(lobe, rows, rd, theta, basis):
    """The model of the points ``rows`` at a start."""
    shared, _ = lobe(theta, rows, False)
    return shared if basis is None else shared + rd[:, :, None] * basis[rows][:, None, :]


def _restarts(model, theta0):
    """Other starts for points whose first fit ends on a bound or unconverged:
    narrow to broad lobes, of the first start's magnitude (or n = 1.5)."""
    starts = []
    for sigma in RESTART_SIGMAS:
        start = theta0.copy()
        if model == "torrance-sparrow":
            start[:, 1] = np.log(sigma)
        else:
            start[:, 0], start[:, 1] = np.log(np.radians(sigma)), np.log(0.5)
        starts.append(start)
    return starts


def _sqrt(variance):
    """Standard errors from variances; NaN where rounding left a variance negative."""
    variance = np.asarray(variance, dtype=float)
    return np.sqrt(np.where(variance >= 0, variance, np.nan))


def _point_value(per_curve, n_points, bands):
    """One starting value per point from the per-band li2007 estimates."""
    values = per_curve.reshape(n_points, bands)
    if bands == 1:
        return values[:, 0]
    finite = np.isfinite(values)
    safe = np.where(finite, values, 0.0)
    count = finite.sum(axis=1)
    ordered = np.sort(np.where(finite, safe, np.inf), axis=1)
    middle = np.take_along_axis(ordered, np.maximum(count - 1, 0)[:, None] // 2, axis=1)[:, 0]
    return np.where(count > 0, middle, np.nan)


def _residual_sd(cost, count, n_params):
    """Noise SD implied by a fit with unit noise: ``sqrt(2·cost/(k − p))``."""
    return np.sqrt(2.0 * cost / np.maximum(count - n_params, 1))
