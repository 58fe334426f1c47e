"""The li2007 estimate of flat curves ``(N, J)``: through the compiled kernels
(:mod:`dichroma.kernels.li2007`), or the NumPy references of
:mod:`dichroma.li2007.separation` and :mod:`dichroma.li2007.specular`, as
:mod:`dichroma.config` chooses. Every public front (``separate``,
``fit_specular``, ``fit``, ``estimate``) reaches the kernels through here.
"""

from __future__ import annotations

import functools
import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import fields
from typing import NamedTuple

import numpy as np
from scipy.special import chdtri

from .. import config
from ..models.geometry import cos_deg, incidence_angle, is_lit, tilt_column
from ..models.reflection import reproduce
from ..status import FitStatus
from . import refraction
from .separation import THRESHOLDS, SeparationResult, separate_curves
from .specular import SpecularResult, fit_specular_curves

#: Curves per thread below which the NumPy li2007 estimate runs in one thread.
THREAD_CURVES = 2048


def estimate_curves(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor):
    """:func:`_estimate` on blocks of points in threads when it runs in NumPy only
    (NumPy releases the GIL); every curve is independent, so the result does not
    depend on the blocks."""
    n_points = flat.shape[0] // bands
    workers = min(os.cpu_count() or 1, n_points * bands // THREAD_CURVES)
    if (
        workers < 2
        or _compiled_throughout(diffuse, fresnel)  # the kernels run their own threads
        or (_parallel_kernels(diffuse, fresnel) and not _layer_allows_threads())
    ):
        return _estimate(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor)
    edges = np.linspace(0, n_points, workers + 1).astype(int)
    rows = [slice(a * bands, b * bands) for a, b in zip(edges[:-1], edges[1:])]
    per_curve = lambda a, r: None if a is None or isinstance(a, str) else a[r]  # noqa: E731
    with ThreadPoolExecutor(workers) as pool:
        parts = list(
            pool.map(
                lambda k: _estimate(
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


def _estimate(flat, incidence, saturated, noise, tilt, bands, fresnel, diffuse, options, floor):
    """The dissertation's estimates per curve (flat (N·B, J)): the reference and the start."""
    curve_tilt = None if tilt is None else np.repeat(tilt, bands)
    if fused(diffuse, fresnel):
        return _fused_curves(flat, incidence, saturated, noise, curve_tilt, options, floor)
    if _compiled_throughout(diffuse, fresnel):
        return _fresnel_curves(flat, incidence, saturated, noise, curve_tilt, fresnel, options, floor)
    if diffuse:  # with n known or estimated: the separation, then the specular fit with its Fresnel term
        sep = separate_flat(flat, incidence, saturated=saturated, normal_tilt=curve_tilt, options=options)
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
    spec = fit_specular_flat(
        specular, incidence, saturated=saturated, noise_sd=noise, normal_tilt=curve_tilt, fresnel=fresnel, floor=floor
    )
    status = _merged_status(sep_status, spec.status)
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


def separate_flat(values, incidence, *, saturated, normal_tilt, options) -> SeparationResult:
    """The separation (SPEC §4) of flat finite curves ``(N, J)``: compiled
    (:func:`dichroma.kernels.li2007.separate_all`) or the NumPy reference
    :func:`separate_curves`. ``saturated`` is ``None`` or ``(N, J)``; ``normal_tilt``
    ``None`` (estimated from the peak) or ``(N,)``."""
    if not config.compiled():
        values = np.asarray(values, dtype=float)  # the reference computes in float64
        return separate_curves(values, incidence, saturated=saturated, normal_tilt=normal_tilt, **options)
    from ..kernels.li2007 import separate_all

    if saturated is None:
        saturated = np.zeros(values.shape, bool)
    diffuse, specular = np.empty(values.shape), np.empty(values.shape)
    rd, log_se, iterations, status, tilt = separate_all(
        *_kernel_arguments(values, incidence, saturated, normal_tilt, options), diffuse, specular
    )
    # a curve converged exactly where its status is OK (SPEC §4.5)
    return SeparationResult(rd, diffuse, specular, iterations, status == FitStatus.OK, status, tilt, rd * log_se)


def fit_specular_flat(specular, incidence, *, saturated, noise_sd, normal_tilt, fresnel, floor) -> SpecularResult:
    """The log-linear specular fit (SPEC §5, §6) of flat curves ``(N, J)``: with
    F = 1 compiled (:func:`dichroma.kernels.li2007.specular_all`), otherwise, and
    with the NumPy kernels, :func:`fit_specular_curves`. ``noise_sd`` is ``(N,)``."""
    if fresnel is not None or not config.compiled():
        return fit_specular_curves(
            specular,
            incidence,
            saturated=saturated,
            noise_sd=noise_sd,
            normal_tilt=normal_tilt,
            fresnel=fresnel,
            floor=floor,
        )
    from ..kernels.li2007 import specular_all

    n_curves = specular.shape[0]
    incidence = np.asarray(incidence, dtype=float)
    status, rs, sigma, tilt, rs_sd, sigma_sd = specular_all(
        np.ascontiguousarray(specular, dtype=float),
        np.zeros(specular.shape, bool) if saturated is None else np.ascontiguousarray(saturated, dtype=bool),
        np.ascontiguousarray(np.broadcast_to(np.asarray(noise_sd, dtype=float), (n_curves,))),
        np.zeros(n_curves) if normal_tilt is None else np.ascontiguousarray(normal_tilt, dtype=float),
        normal_tilt is not None,
        incidence,
        0.0 if floor is None else float(floor),
        floor is not None,
    )
    return _constant_fresnel_result(rs, sigma, tilt, status, rs_sd, sigma_sd)


def _constant_fresnel_result(rs, sigma, tilt, status, rs_sd, sigma_sd) -> SpecularResult:
    """A :class:`SpecularResult` of F = 1 fits: no refractive index, no interval."""
    n_curves = rs.shape[0]
    return SpecularResult(
        rs, sigma, np.full(n_curves, np.nan), np.full((n_curves, 2), np.nan), tilt, status, rs_sd, sigma_sd
    )


def _merged_status(separation, specular):
    """A curve's status: the specular fit's failure where the separation succeeded, else the separation's."""
    separated = np.isin(separation, (FitStatus.OK, FitStatus.NOT_CONVERGED))
    return np.where(separated & (specular != FitStatus.OK), specular, separation).astype(np.int8)


def fused(diffuse, fresnel):
    """Whether :func:`estimate_curves` runs the fused compiled kernel (separation,
    F = 1 lobe fit and RMSE in one pass)."""
    return config.compiled() and diffuse and fresnel is None


def _compiled_throughout(diffuse, fresnel):
    """Whether :func:`_estimate` runs on compiled kernels alone (F = 1, a known n or the n
    grid, after the separation), which use every core themselves."""
    return config.compiled() and diffuse


def _parallel_kernels(diffuse, fresnel):
    """Whether :func:`_estimate` runs compiled kernels with threads of their own (the
    separation, the n grid) besides NumPy."""
    return config.compiled() and (diffuse or isinstance(fresnel, str))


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
        THRESHOLDS.index(options["threshold"]),
        float(options["specular_threshold"]),
        float(options["tol"]),
        int(options["max_iter"]),
    )


def _fused_curves(flat, incidence, saturated, noise, curve_tilt, options, floor, lobes=None):
    """:func:`_estimate` with F = 1 through :func:`dichroma.kernels.li2007.li2007_curves`;
    ``lobes`` (``(N, J)`` float64 and bool, or ``None``) receive the lobes it fits."""
    from ..kernels.li2007 import li2007_curves

    values, saturated, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter = _kernel_arguments(
        flat, incidence, saturated, curve_tilt, options
    )
    if lobes is None:
        lobes = np.empty((0, values.shape[1])), np.empty((0, values.shape[1]), bool)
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
            *lobes,
        )
    )
    spec = _constant_fresnel_result(rs, sigma, spec_tilt, spec_status, rs_sd, sigma_sd)
    return dict(
        diffuse_reflectance=rd,
        diffuse_reflectance_sd=rd * log_se,
        iterations=iterations,
        status=_merged_status(sep_status, spec_status),
        specular=spec,
        normal_tilt=sep_tilt if curve_tilt is None else curve_tilt,
        diffuse_tilt=sep_tilt,
        rmse=rmse,
        separation_status=sep_status,
    )


def _fresnel_curves(flat, incidence, saturated, noise, curve_tilt, fresnel, options, floor):
    """:func:`_estimate` with a known n (``fresnel`` (N,)) or the n grid (``"estimate"``) on
    compiled kernels: the F = 1 kernel separates and chooses the lobes, NumPy takes their
    logarithms (as :func:`dichroma.li2007.specular.select_lobe` does, to the bit) and
    :func:`dichroma.kernels.fresnel.fresnel_fits` fits them with F(n, θi)."""
    from ..kernels.fresnel import fresnel_fits

    n_curves, n_samples = flat.shape
    log_value, weight = np.empty((n_curves, n_samples)), np.empty((n_curves, n_samples), bool)
    start = _fused_curves(flat, incidence, saturated, noise, curve_tilt, options, floor, (log_value, weight))
    spec = start["specular"]
    lobe_tilt = spec.normal_tilt
    _log_lobes(log_value, lobe_tilt)
    incidence = np.asarray(incidence, dtype=float)
    search = isinstance(fresnel, str)
    index = np.full(n_curves, np.nan) if search else np.ascontiguousarray(np.broadcast_to(fresnel, (n_curves,)), float)
    out = dict(
        status=np.zeros(n_curves, np.int8),
        rs=np.full(n_curves, np.nan),
        sigma=np.full(n_curves, np.nan),
        rs_sd=np.full(n_curves, np.nan),
        sigma_sd=np.full(n_curves, np.nan),
        best=np.full(n_curves, -1),
        low=np.zeros(n_curves, np.int64),
        high=np.zeros(n_curves, np.int64),
        sd=np.full(n_curves, np.nan),
        rmse=np.full(n_curves, np.nan),
    )
    grid = refraction.INDEX_GRID
    shared = (flat, saturated, log_value, weight, spec.status, start["diffuse_reflectance"], start["diffuse_tilt"])
    shared = tuple(np.ascontiguousarray(a) for a in shared) + (np.ascontiguousarray(lobe_tilt), incidence, index, grid)
    settings = (chdtri(1, 1.0 - refraction.INTERVAL_LEVEL), refraction.LOG_NOISE_FLOOR, refraction.SINGULAR)
    for rows, table_of, tables in _table_batches(lobe_tilt, spec.status, incidence, search):
        fresnel_fits(rows, *shared, table_of, *tables, *settings, *out.values())
    status = out["status"]
    estimated = np.full(n_curves, np.nan)
    interval = np.full((n_curves, 2), np.nan)
    if search:
        found = (status == FitStatus.OK) & (out["best"] >= 0)
        best = out["best"][found]
        estimated[found] = grid[best]
        profile = np.stack([grid[out["low"][found]], grid[out["high"][found]]], axis=1)
        interval[found] = refraction.interval_hull(profile, refraction.robust_bounds(out["sd"][found], best, grid))
    start["specular"] = SpecularResult(
        out["rs"], out["sigma"], estimated, interval, lobe_tilt, status, out["rs_sd"], out["sigma_sd"]
    )
    start["status"] = _merged_status(start.pop("separation_status"), status)
    start["rmse"] = out["rmse"]
    return start


class _AngleTables(NamedTuple):
    """The tables of the n grid at distinct angles θi (U,), sorted: log F/F(0) by angle (U, G),
    and by grid point (G, U; the kernel reads those along one grid point) log F/F(0), log F
    and F, and each angle's largest squared log F/F(0) (U,)."""

    angles: np.ndarray
    ratio: np.ndarray
    ratio_by_index: np.ndarray
    log_f_by_index: np.ndarray
    f_by_index: np.ndarray
    largest: np.ndarray


#: Tilts whose running sums over the n grid (4 MB each) are made at a time.
TABLE_TILTS = 16
#: Distinct angles θi whose tables over the grid are made at once (four of 5.6 kB an angle):
#: the angles of all the tilts of a call where they are no more, else those of each batch.
TABLE_ANGLES = 4096


def _table_batches(lobe_tilt, lobe_status, incidence, search):
    """``(rows, table_of, tables)`` for :func:`dichroma.kernels.fresnel.fresnel_fits`: every
    curve once; with the n grid, the curves of up to :data:`TABLE_TILTS` lobe tilts at a
    time, sorted by tilt, with the tables of the grid.

    A lobe tilt is half a peak centre (SPEC §1), a light position or the midpoint of two, so
    the tilts' angles ``θi = θ − τ`` repeat from one tilt to the next: ``F`` is evaluated once
    per distinct angle (:func:`dichroma.li2007.refraction.angle_tables`), and a tilt reads the
    rows of its angles (``angle_of``): the numbers of its own tables
    (:func:`dichroma.li2007.refraction.grid_tables`) to the bit. Each tilt has its running
    sums (:func:`dichroma.kernels.refraction.prefix_sums`), in arrays the next batch reuses."""
    from ..kernels.refraction import prefix_sums_into

    n_curves = lobe_tilt.size
    table_of = np.zeros(n_curves, np.int64)
    none = (np.empty((0, 1)), np.empty((0, 1, 1, 1)), np.empty((0, 1)), np.empty((0, 1)), np.empty(0))
    none += (np.empty((0, 1)), np.empty((0, 1), np.int64))
    graded = np.isin(lobe_status, (FitStatus.OK, FitStatus.NONNEGATIVE_SLOPE, FitStatus.TOO_FEW_SAMPLES))
    if not search or not graded.any():
        yield np.arange(n_curves), table_of, none
        return
    rest = np.flatnonzero(~graded)
    if rest.size:
        yield rest, table_of, none
    tilts, group = np.unique(lobe_tilt[graded], return_inverse=True)
    graded_rows = np.flatnonzero(graded)
    n_samples, n_grid = incidence.size, refraction.INDEX_GRID.size

    def distinct(batch):
        """The distinct angles of the tilts ``batch``, sorted."""
        return np.unique(incidence[None, :] - batch[:, None])

    def angles_of(angles, pool):
        """:class:`_AngleTables` of the distinct angles ``angles``, shared out among the
        threads (NumPy's loops release the GIL; a row depends on its angle alone)."""
        parts = list(pool.map(refraction.angle_tables, np.array_split(angles, workers)))
        f, ratio, log_f = (np.concatenate([part[k] for part in parts]) for k in range(3))
        by_index = [np.ascontiguousarray(a.T) for a in (ratio, log_f, f)]
        return _AngleTables(angles, ratio, *by_index, (ratio * ratio).max(axis=1))

    workers = min(os.cpu_count() or 1, TABLE_TILTS, tilts.size)
    size = min(TABLE_TILTS, tilts.size)
    prefix = np.empty((size, n_samples + 1, 3, n_grid))
    largest = np.empty(size)
    angle_of = np.empty((size, n_samples), np.int64)

    def tables_of(k, tilt, angles):
        at = angle_of[k] = np.searchsorted(angles.angles, incidence - tilt)  # the same float64 angles: exact
        largest[k] = angles.largest[at].max()
        prefix_sums_into(angles.ratio, at, (incidence / 2.0 - tilt) ** 2, prefix[k])

    # a batch's sums in threads: the compiled sums release the GIL
    with ThreadPoolExecutor(workers) as pool:
        # a tilt adds one distinct angle at least: beyond TABLE_ANGLES tilts no need to count them
        every_angle = distinct(tilts) if tilts.size <= TABLE_ANGLES else None
        few = every_angle is not None and every_angle.size <= TABLE_ANGLES
        everything = angles_of(every_angle, pool) if few else None
        for first in range(0, tilts.size, TABLE_TILTS):
            batch = tilts[first : first + TABLE_TILTS]
            angles = everything if everything is not None else angles_of(distinct(batch), pool)
            list(pool.map(tables_of, range(batch.size), batch, [angles] * batch.size))
            in_batch = np.flatnonzero((group >= first) & (group < first + batch.size))
            # the curves of one tilt in a row: the kernel sweeps a tilt's rows for several at once
            in_batch = in_batch[np.argsort(group[in_batch], kind="stable")]
            rows = graded_rows[in_batch]
            table_of[rows] = group[in_batch] - first
            m = batch.size
            a = angles
            yield (
                rows,
                table_of,
                (a.ratio, prefix[:m], a.ratio_by_index, a.log_f_by_index, largest[:m], a.f_by_index, angle_of[:m]),
            )


def _log_lobes(values, lobe_tilt):
    """``log Es + log cos θr`` in place on the lobes of :func:`_fused_curves` (1 off the lobe,
    so 0 + log cos θr there), as :func:`dichroma.li2007.specular.select_lobe` computes them;
    in threads, NumPy releasing the GIL."""
    with np.errstate(divide="ignore", invalid="ignore"):
        log_cos = np.log(cos_deg(lobe_tilt))

    def part(rows):
        with np.errstate(divide="ignore", invalid="ignore"):
            np.log(values[rows], out=values[rows])
        values[rows] += log_cos[rows, None]

    workers = max(1, min(os.cpu_count() or 1, values.shape[0] // THREAD_CURVES))
    edges = np.linspace(0, values.shape[0], workers + 1).astype(int)
    with ThreadPoolExecutor(workers) as pool:
        list(pool.map(part, [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]))


def li2007_rmse(values, incidence, saturated, start, index):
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
    """RMS residual of the li2007 model (:func:`dichroma.models.reflection.reproduce`)
    against the measured curves ``(N, J)``, over the lit, unsaturated samples.

    The diffuse term uses the separation's geometry, the specular one the tilt the
    specular fit used; a curve whose specular fit failed is scored with its diffuse
    term alone (a matte point has no specular lobe), a curve without Rd gets NaN.
    """
    model = reproduce(incidence, rd, rs, sigma, n=n, normal_tilt=diffuse_tilt, specular_tilt=specular_tilt)
    mask = np.broadcast_to(is_lit(incidence_angle(incidence, tilt_column(diffuse_tilt))), values.shape) & ~saturated
    count = mask.sum(axis=1)
    sq = np.where(mask, (values - model) ** 2, 0.0).sum(axis=1)
    return np.where(count > 0, np.sqrt(sq / np.maximum(count, 1)), np.nan)
