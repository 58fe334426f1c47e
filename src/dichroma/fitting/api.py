"""The public fronts of the estimators: :func:`separate`, :func:`fit_specular` and
:func:`fit` (SPEC §4, §5, §10), each reaching the compiled kernels through
:mod:`dichroma.li2007.pipeline` and :mod:`dichroma.fitting.nonlinear`.

``method`` (:data:`METHODS`):

- ``"li2007"``: the dissertation's separation (SPEC §4) and log-linear
  specular fit (SPEC §5), the reference;
- ``"nonlinear"``: least squares in the linear domain on the unsaturated
  samples, started from the li2007 estimate;
- ``"censored"``: maximum likelihood under Gaussian noise of ``noise_sd`` in
  which each saturated sample counts as what it is, a true value at or above
  its ceiling (:mod:`dichroma.fitting.likelihood`).

``model`` (:data:`MODELS`):

- ``"torrance-sparrow"``: ``E = Rd cos θi + Rs·F·exp(−(α/σ)²)/cos θr`` (SPEC §2);
- ``"microfacet"``: ``E = Rd cos θi + π F(n, θd) D(α; m) G / (4 cos θr)``
  (:func:`dichroma.models.microfacet`). In calibrated units (SPEC §0) the
  magnitude of the lobe is fixed by ``F``, so ``n`` is estimated and no free
  ``Rs`` is fitted; ``specular_reflectance`` reports ``F(n, 0°)``.

``joint=True`` fits all bands of a point in one problem: ``Rd(λ)`` per band,
the specular parameters shared, as they are for a dielectric (SPEC §2).
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..li2007 import pipeline
from ..li2007.separation import SeparationResult
from ..li2007.specular import SpecularResult
from ..status import FitStatus
from ..validation import (
    MAX_MAGNITUDE,
    as_curves,
    beyond_magnitude,
    check_choice,
    check_floor,
    check_noise_sd,
    has_not_finite,
    parse_fresnel,
    separation_options,
)
from .nonlinear import nonlinear_fit
from .result import _PER_BAND, FitResult, _li2007_outputs

#: The estimators, each with what it does (the CLI's choices and help come from here).
METHODS = {
    "li2007": "the dissertation's separation and log-linear specular fit (SPEC §4–6)",
    "nonlinear": "least squares on the unsaturated samples, started from li2007",
    "censored": "maximum likelihood that uses saturated samples as lower bounds",
}
#: The method of :func:`fit`, :func:`fit_specular` and :func:`dichroma.estimate` when none
#: is given: the dissertation's reference, until the full-curve fits meet issue 16's bars on
#: measured materials (README, "Choosing a method").
DEFAULT_METHOD = "li2007"
#: The reflection models of the nonlinear fits (codes in the parameters file:
#: :data:`dichroma.models.reflection.MODEL_CODES`).
MODELS = {
    "torrance-sparrow": "Rd cos θi + Rs·F·exp(−(α/σ)²)/cos θr (SPEC §2)",
    "microfacet": "Beckmann, Smith and Fresnel at θd in calibrated units; estimates n",
    "ggx": "GGX (Trowbridge–Reitz) and its Smith masking, otherwise as microfacet (SPEC §11)",
    "lambert": "Rd cos θi alone: no lobe",
    "two-lobe": "two Torrance–Sparrow lobes, the narrow one as Rs, σ and the other as Rs_2, σ_2 (SPEC §11)",
    "coloured": "joint fits: the Torrance–Sparrow lobe with its shape shared and Rs per band (SPEC §11)",
    "auto": "per point, the model of least BIC among lambert, torrance-sparrow, two-lobe, microfacet, ggx and, "
    "joint, coloured (SPEC §11)",
}
#: Models that estimate n themselves (their magnitude is F(n)).
INDEX_MODELS = ("microfacet", "ggx")
#: Tolerance and iteration cap of the li2007 separation when it only starts a nonlinear fit.
START_TOL = 1e-2
START_ITERATIONS = 2


def check_fit_options(method, model, joint, fresnel):
    """The estimator's options, checked together (see :func:`dichroma.fit`)."""
    check_choice("method", method, METHODS)
    check_choice("model", model, MODELS)
    if model != "torrance-sparrow" and method == "li2007":
        raise InputError(
            f"model {model!r} needs method 'nonlinear' or 'censored'; li2007 fits the Torrance–Sparrow form"
        )
    if model == "coloured" and not joint:
        raise InputError("model 'coloured' shares a lobe's shape across bands: it needs --joint (joint=True)")
    if model in INDEX_MODELS and fresnel is not None:
        raise InputError(f"model {model!r} estimates n itself; leave fresnel unset")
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


def separate(
    reflection,
    incidence,
    *,
    threshold="mean",
    saturated=None,
    normal_tilt=None,
    specular_threshold=0.0,
    tol=1e-6,
    max_iter=100,
) -> SeparationResult:
    """Separate reflection curves and estimate the diffuse reflectance (SPEC §4).

    Parameters
    ----------
    reflection : array_like, shape (..., J)
        Calibrated reflection values E over the light positions; finite.
    incidence : array_like, shape (J,)
        Light positions θL in degrees, strictly increasing.
    threshold : {"mean", "half", "max"}
        Statistic of the current curve below which samples are diffuse
        candidates; ``"mean"`` is the dissertation's recommendation.
    saturated : array_like of bool, shape (..., J), optional
        Samples whose raw count reached the ceiling; never diffuse candidates.
    normal_tilt : array_like, shape (...), optional
        Tilt τ of the normal in degrees; 0 is the symmetric geometry of the
        dissertation's Sec. 5.1. ``None``: estimated per curve by the
        dissertation's remedy (SPEC §1), ``τ = θpeak/2`` with ``θpeak`` the centre
        of the peak of ``E`` (of its saturated run when the peak is flagged).
    specular_threshold : float
        ``t`` of SPEC §4.3: residuals above it form the specular run.
    tol : float
        Relative change of Rd between iterations that stops the iteration.
    max_iter : int
        Iteration cap; a curve reaching it gets ``FitStatus.NOT_CONVERGED``.

    Returns
    -------
    SeparationResult

    Notes
    -----
    Each iteration: (1) ``Rd = exp(mean(log E' − log cos θi))`` over the lit,
    unsaturated samples with ``0 < E' < T``; (2) ``Ed = Rd cos θi``,
    ``r = E' − Ed``; (3) the specular run is the maximal contiguous run of lit
    samples around the peak of ``E'`` with ``r > t``; (4) ``E' ← Ed`` there.
    It stops after iteration ``k ≥ 2`` when ``|Rd_k − Rd_{k−1}| ≤ tol·Rd_k``.
    The curves run through the compiled separation kernel that ``fit(method="li2007")``
    also uses with a Fresnel term (:mod:`dichroma.config` selects the NumPy reference instead).
    """
    options = separation_options(threshold, specular_threshold, tol, max_iter)
    # float32 curves go to the compiled kernel as they are (it reads each value as a float64)
    curves = as_curves(reflection, incidence, saturated=saturated, normal_tilt=normal_tilt, keep_float32=True)
    out = pipeline.separate_flat(
        curves.values, curves.incidence, saturated=curves.saturated, normal_tilt=curves.normal_tilt, options=options
    )
    shape = curves.leading_shape
    return SeparationResult(
        diffuse_reflectance=out.diffuse_reflectance.reshape(shape),
        diffuse=out.diffuse.reshape(shape + (-1,)),
        specular=out.specular.reshape(shape + (-1,)),
        iterations=out.iterations.reshape(shape),
        converged=out.converged.reshape(shape),
        status=out.status.reshape(shape),
        normal_tilt=out.normal_tilt.reshape(shape),
        diffuse_reflectance_sd=out.diffuse_reflectance_sd.reshape(shape),
    )


def fit_specular(
    specular,
    incidence,
    *,
    saturated=None,
    noise_sd=None,
    normal_tilt=None,
    fresnel=None,
    method=DEFAULT_METHOD,
    floor=0.01,
) -> SpecularResult:
    """Estimate Rs and σ (and optionally n) from specular components (SPEC §5, §6).

    Parameters
    ----------
    specular : array_like, shape (..., J)
        Specular components Es over the light positions (e.g. ``separate(...).specular``);
        finite, except curves that are NaN throughout (curves the separation could
        not separate), which get ``FitStatus.INVALID_INPUT``.
    incidence : array_like, shape (J,)
        Light positions θL in degrees, strictly increasing.
    saturated : array_like of bool, shape (..., J), optional
        Samples whose raw count reached the ceiling: excluded by ``"li2007"`` and
        ``"nonlinear"``, lower bounds (at their own value) for ``"censored"``.
    noise_sd : None, float or array_like, shape (...)
        Sensor noise SD in reflection units: samples within it of the maximum
        may be saturated, and samples below it are under the floor. ``None``:
        unknown (li2007 takes no margin; the other methods estimate it).
    normal_tilt : array_like, shape (...), optional
        τ in degrees. ``None``: estimated as half the centre of the possibly
        saturated samples (the dissertation's centring, SPEC §5.1).
    fresnel : None, float, array_like or "estimate"
        ``None``: F = 1 (Sec. 6.1). A refractive index (> 1): ``F(n, θi)`` with
        that known n. ``"estimate"``: n from the grid 1.3–2.0, step 0.001
        (Sec. 6.2), li2007 only. With a Fresnel term, Rs is the factor in front
        of ``F``: the peak reflectance of the lobe is ``Rs·F(n, 0°)``.
    method : {"li2007", "nonlinear", "censored"}
        See :data:`METHODS`. ``"nonlinear"`` and ``"censored"`` are
        ``fit(..., diffuse=False)``; without ``saturated`` they take a flat top
        of equal maxima as saturated, as :func:`fit` does.
    floor : float or None
        Relative floor of SPEC §5.2: samples below ``max(noise_sd, floor·max Es)``
        are not fitted by ``"li2007"``. ``None`` fits every positive sample. The
        linear-domain fits use every lit sample (the floor shapes only their start).

    Returns
    -------
    SpecularResult
    """
    check_choice("method", method, METHODS)
    fresnel = parse_fresnel(fresnel)
    if isinstance(fresnel, str) and method != "li2007":
        raise InputError(
            "fresnel='estimate' is the li2007 grid (SPEC §6); for n from a nonlinear fit use "
            "dichroma.fit(..., model='microfacet')"
        )
    floor = check_floor(floor)
    curves = as_curves(
        specular, incidence, saturated=saturated, normal_tilt=normal_tilt, name="specular", allow_failed=True
    )
    if method != "li2007":
        whole = fit(
            specular,
            incidence,
            saturated=saturated,
            noise_sd=noise_sd,
            normal_tilt=normal_tilt,
            method=method,
            fresnel=fresnel,
            diffuse=False,
            floor=floor,
        )
        return SpecularResult(
            whole.specular_reflectance,
            whole.roughness,
            whole.refractive_index,
            whole.refractive_index_interval,
            whole.normal_tilt,
            whole.status,
            whole.specular_reflectance_sd,
            whole.roughness_sd,
        )
    shape = curves.leading_shape
    noise, fresnel = _per_curve(noise_sd, fresnel, shape, 1)
    flat = pipeline.fit_specular_flat(
        curves.values,
        curves.incidence,
        saturated=curves.saturated,
        noise_sd=noise[:, 0],
        normal_tilt=curves.normal_tilt,
        fresnel=fresnel if not isinstance(fresnel, np.ndarray) else fresnel[:, 0],
        floor=floor,
    )
    return SpecularResult(
        specular_reflectance=flat.specular_reflectance.reshape(shape),
        roughness=flat.roughness.reshape(shape),
        refractive_index=flat.refractive_index.reshape(shape),
        refractive_index_interval=flat.refractive_index_interval.reshape(shape + (2,)),
        normal_tilt=flat.normal_tilt.reshape(shape),
        status=flat.status.reshape(shape),
        specular_reflectance_sd=flat.specular_reflectance_sd.reshape(shape),
        roughness_sd=flat.roughness_sd.reshape(shape),
    )


def _per_curve(noise_sd, fresnel, shape, bands):
    """``noise_sd`` (``None``, unknown, as 0) and a known ``fresnel`` index, checked and
    broadcast to the curves' leading ``shape``, as ``(N, bands)`` arrays."""
    noise = np.asarray(0.0 if noise_sd is None else noise_sd, dtype=float)
    check_noise_sd("noise_sd", noise)
    try:
        noise = np.broadcast_to(noise, shape).reshape(-1, bands)
        if isinstance(fresnel, np.ndarray):
            fresnel = np.broadcast_to(fresnel, shape).reshape(-1, bands)
    except ValueError:
        raise InputError(f"noise_sd and fresnel must be scalars or of shape {shape}") from None
    return noise, fresnel


def fit(
    reflection,
    incidence,
    *,
    saturated=None,
    noise_sd=None,
    normal_tilt=None,
    method=DEFAULT_METHOD,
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
        Calibrated reflection values over the light positions. A curve holding NaN
        or ±inf gets NaN estimates and status ``INVALID_INPUT``; the others are
        fitted as if it were absent. With ``joint=True`` such a curve is a band left
        out of its point: the point is fitted jointly on its other bands, the band
        gets NaN per-band estimates and ``band_status`` ``INVALID_INPUT``; a point
        with no band left is ``INVALID_INPUT``.
    incidence : array_like, shape (J,)
        Light positions θL in degrees, strictly increasing.
    saturated : array_like of bool, same shape as ``reflection``, optional
        Samples whose raw count reached the ceiling. ``None``: a flat top of two
        or more samples equal to the curve's maximum counts as saturated.
    noise_sd : None, float or array_like, shape (...) (``(..., B)`` when joint)
        Sensor noise SD in reflection units. ``None``: unknown. The nonlinear
        and censored fits then estimate it from the residuals of the unsaturated
        samples (as they do for a curve whose ``noise_sd`` is 0: a Gaussian of no
        width has no likelihood); li2007's saturation rule takes no margin.
    normal_tilt : array_like, shape (...) (the points' shape when joint), optional
        τ in degrees. ``None``: unknown; li2007 estimates it from the specular peak
        (SPEC §1), the nonlinear and censored fits fit it with the other parameters
        (shared by the bands of a joint fit; SPEC §11).
    method : {"li2007", "nonlinear", "censored"}
        See :data:`METHODS`; default :data:`DEFAULT_METHOD`.
    model : {"torrance-sparrow", "two-lobe", "microfacet", "ggx", "lambert", "coloured", "auto"}
        See :data:`MODELS`. All but ``"torrance-sparrow"`` need ``method="nonlinear"``
        or ``"censored"``, ``"coloured"`` also ``joint=True``; ``"microfacet"`` and ``"ggx"``
        estimate n; ``"auto"`` chooses per point by BIC and reports the choice in ``model``.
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
    noise, fresnel = _per_curve(noise_sd, fresnel, shape, bands)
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
        if name in _PER_BAND:
            fields[name] = array.reshape(per_band)
        elif name.endswith("_interval"):
            fields[name] = array.reshape(points + (2,))
        else:
            fields[name] = array.reshape(points)
    return FitResult(**fields)


def fit_points(
    values, incidence, *, saturated, noise_sd, normal_tilt, method, model, fresnel, diffuse, options, floor, groups=None
):
    """Kernel of :func:`fit` on points ``(N, B, J)``; no validation.

    float32 curves go to the compiled li2007 kernel as they are (it reads each
    sample as a float64, exactly), to every other kernel as float64.

    ``B = 1`` is a per-wavelength fit; for ``B > 1`` the specular parameters are
    shared by the bands. ``noise_sd`` and a known ``fresnel`` are (N, B);
    ``normal_tilt`` is (N,) or ``None``. Returns a dict of the
    :class:`FitResult` fields, diffuse ones (N, B), specular ones (N,).
    A band with a sample that is not finite, or beyond ±:data:`~dichroma.validation.MAX_MAGNITUDE`,
    is left out of its point's fit; a point with no other band gets NaN and ``INVALID_INPUT``
    (:func:`_usable_bands_only`). ``groups`` (N,) labels curves that share their model
    under ``model="auto"`` (the bands of a point, :func:`dichroma.estimate`).
    """
    if has_not_finite(values) or beyond_magnitude(values):
        return _usable_bands_only(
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
            groups=groups,
        )
    if not (values.dtype == np.float32 and method == "li2007" and pipeline.fused(diffuse, fresnel)):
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
    start = pipeline.estimate_curves(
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
        out = _li2007_outputs(start, values, incidence, saturated, known_n)
    else:
        out = nonlinear_fit(
            values,
            incidence,
            saturated,
            noise_sd,
            normal_tilt,
            start,
            method,
            model,
            known_n,
            diffuse,
            options["max_iter"],
            groups,
        )
    out["band_status"] = np.repeat(out["status"][:, None], bands, axis=1)
    if diffuse:  # a band of a fitted point without an unsaturated sample has no Rd, and says why
        fitted = np.isin(out["band_status"], _FITTED)
        out["band_status"][fitted & ~np.isfinite(out["diffuse_reflectance"])] = FitStatus.ALL_SATURATED
    return out


#: Statuses of a point whose bands all have an Rd, unless a band lacks unsaturated samples.
_FITTED = [
    FitStatus.OK,
    FitStatus.POOR_FIT,
    FitStatus.AT_BOUND,
    FitStatus.NOT_CONVERGED,
    FitStatus.NOT_IDENTIFIABLE,
    FitStatus.NO_SPECULAR,
]


def usable_bands(values):
    """The bands (N, B) of points ``(N, B, J)`` whose samples are all finite and within
    ±:data:`~dichroma.validation.MAX_MAGNITUDE`: the bands a fit may use."""
    with np.errstate(invalid="ignore"):
        return np.isfinite(values).all(axis=2) & ~(np.abs(values) > MAX_MAGNITUDE).any(axis=2)


def _usable_bands_only(values, incidence, *, saturated, noise_sd, normal_tilt, fresnel, groups, **kwargs):
    """:func:`fit_points` of each point on its :func:`usable_bands` alone, as if the others
    were absent: the points that share a set of usable bands are fitted together on those
    bands. A band left out gets NaN per-band estimates and ``band_status`` INVALID_INPUT; a
    point with no usable band gets NaN (its given tilt, where one is given), ``INVALID_INPUT``
    and no iterations. Every point is fitted on its own, so each comes out as it would alone."""
    usable = usable_bands(values)
    patterns, which = np.unique(usable, axis=0, return_inverse=True)
    which = which.reshape(-1)
    parts = []
    for k, pattern in enumerate(patterns):
        if pattern.any():
            rows, bands = np.flatnonzero(which == k), np.flatnonzero(pattern)
            parts.append(
                (
                    rows,
                    bands,
                    _fit_subset(
                        values, rows, bands, saturated, noise_sd, normal_tilt, fresnel, groups, incidence, kwargs
                    ),
                )
            )
    if not parts:  # a stand-in point gives the outputs' layout
        stand_in = np.zeros((1,) + values.shape[1:], values.dtype)
        sat = None if saturated is None else np.zeros(stand_in.shape, bool)
        pick = lambda a: a if a is None or isinstance(a, str) or np.ndim(a) == 0 else a[:1]  # noqa: E731
        layout = fit_points(
            stand_in,
            incidence,
            saturated=sat,
            noise_sd=pick(noise_sd),
            normal_tilt=pick(normal_tilt),
            fresnel=pick(fresnel),
            groups=pick(groups),
            **kwargs,
        )
        parts = [(np.zeros(0, int), np.arange(values.shape[1]), layout)]
    out = {}
    for name, array in parts[0][2].items():
        fill = {"status": FitStatus.INVALID_INPUT, "band_status": FitStatus.INVALID_INPUT, "iterations": 0, "model": -1}
        shape = values.shape[:2] if name in _PER_BAND else (values.shape[0],) + array.shape[1:]
        out[name] = np.full(shape, fill.get(name, np.nan), array.dtype)
    for rows, bands, part in parts:
        for name, array in part.items():
            if name in _PER_BAND:
                out[name][rows[:, None], bands] = array[: rows.size]
            else:
                out[name][rows] = array[: rows.size]
    lost = ~usable.any(axis=1)
    if normal_tilt is not None:
        out["normal_tilt"][lost] = normal_tilt[lost]
    return out


def _fit_subset(values, rows, bands, saturated, noise_sd, normal_tilt, fresnel, groups, incidence, kwargs):
    """:func:`fit_points` of the points ``rows`` on their bands ``bands``."""
    per_band = lambda a: a if a is None or isinstance(a, str) or np.ndim(a) == 0 else a[rows][:, bands]  # noqa: E731
    per_point = lambda a: None if a is None else a[rows]  # noqa: E731
    return fit_points(
        values[rows][:, bands],
        incidence,
        saturated=per_band(saturated),
        noise_sd=per_band(noise_sd),
        normal_tilt=per_point(normal_tilt),
        fresnel=per_band(fresnel),
        groups=per_point(groups),
        **kwargs,
    )
