"""Separation of reflection curves into diffuse and specular components and
the diffuse reflectance Rd (SPEC §4; dissertation Sec. 5.1, Eq. 5.2–5.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.curves import peak_index, run_containing
from ..models.geometry import cos_deg, incidence_angle, is_lit, peak_centre, tilt_column, tilt_from_centre
from ..status import FitStatus
from ..validation import as_curves, separation_options

THRESHOLDS = ("mean", "half", "max")


@dataclass(frozen=True)
class SeparationResult:
    """Outcome of :func:`separate`; shapes follow the input ``(..., J)``.

    Attributes
    ----------
    diffuse_reflectance : ndarray (...)
        Rd; NaN where the curve could not be separated.
    diffuse : ndarray (..., J)
        ``Ed = Rd·cos θi`` on lit samples, 0 on unlit ones.
    specular : ndarray (..., J)
        ``Es = E − Ed`` on the samples removed as specular in any iteration, 0 elsewhere.
    iterations : ndarray of int (...)
    converged : ndarray of bool (...)
    status : ndarray of int (...)
        :class:`~dichroma.FitStatus` codes.
    normal_tilt : ndarray (...)
        τ used: the given tilt, or the one estimated from the peak (SPEC §1).
    diffuse_reflectance_sd : ndarray (...)
        Standard error of Rd from the last log-linear fit: ``Rd · s/√k`` with ``s``
        the SD of ``log E' − log cos θi`` over its ``k`` candidates (NaN for ``k < 2``).
    """

    diffuse_reflectance: np.ndarray
    diffuse: np.ndarray
    specular: np.ndarray
    iterations: np.ndarray
    converged: np.ndarray
    status: np.ndarray
    normal_tilt: np.ndarray
    diffuse_reflectance_sd: np.ndarray


def threshold_value(values, lit, threshold):
    """Threshold T over the lit samples of each curve (SPEC §4.1).

    ``"mean"``: their average; ``"half"``: half their maximum; ``"max"``: their maximum.
    """
    if threshold == "mean":
        count = np.maximum(lit.sum(axis=1), 1)
        return np.where(lit, values, 0.0).sum(axis=1) / count
    top = np.where(lit, values, -np.inf).max(axis=1)
    return 0.5 * top if threshold == "half" else top


def lambertian_fit(values, cos_i, candidates):
    """Log-linear least squares of Eq. 5.2–5.3 over the candidate samples.

    ``log Rd = mean(log E'ⱼ − log cos θiⱼ)``; NaN where there is no candidate.
    Returns Rd and the standard error of ``log Rd`` (NaN with fewer than two candidates).
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        log_ratio = np.where(candidates, np.log(np.where(candidates, values / cos_i, 1.0)), 0.0)
        count = candidates.sum(axis=1)
        mean = log_ratio.sum(axis=1) / np.maximum(count, 1)
        spread = np.where(candidates, log_ratio - mean[:, None], 0.0)
        log_se = np.sqrt((spread**2).sum(axis=1) / np.maximum(count - 1, 1) / np.maximum(count, 1))
        return np.where(count > 0, np.exp(mean), np.nan), np.where(count > 1, log_se, np.nan)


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
    """
    options = separation_options(threshold, specular_threshold, tol, max_iter)
    curves = as_curves(reflection, incidence, saturated=saturated, normal_tilt=normal_tilt)
    out = separate_curves(
        curves.values, curves.incidence, saturated=curves.saturated, normal_tilt=curves.normal_tilt, **options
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


def separate_curves(values, incidence, *, saturated, normal_tilt, threshold, specular_threshold, tol, max_iter):
    """Kernel of :func:`separate` on flat curves ``(N, J)``; no validation.

    ``normal_tilt`` is ``None`` (estimate it) or shape ``(N,)``; ``saturated`` is
    ``None`` or ``(N, J)``. Curves holding NaN get ``FitStatus.INVALID_INPUT``.
    """
    n_curves, n_samples = values.shape
    if normal_tilt is None:
        finite = np.where(np.isfinite(values), values, -np.inf)
        normal_tilt = tilt_from_centre(peak_centre(finite, incidence, saturated))
    normal_tilt = np.broadcast_to(np.asarray(normal_tilt, dtype=float), (n_curves,))
    theta_i = incidence_angle(incidence, tilt_column(normal_tilt))
    lit = np.broadcast_to(is_lit(theta_i), values.shape)
    cos_i = np.broadcast_to(np.where(lit, cos_deg(theta_i), 0.0), values.shape)
    saturated = np.zeros(values.shape, bool) if saturated is None else saturated

    status = np.full(n_curves, FitStatus.OK, dtype=np.int8)
    finite = np.isfinite(values).all(axis=1)
    status[~finite] = FitStatus.INVALID_INPUT
    status[finite & ~lit.any(axis=1)] = FitStatus.NO_LIT_SAMPLES
    status[(status == FitStatus.OK) & ~(lit & ~saturated).any(axis=1)] = FitStatus.ALL_SATURATED

    rd = np.full(n_curves, np.nan)
    log_se = np.full(n_curves, np.nan)
    iterations = np.zeros(n_curves, dtype=np.int32)
    converged = np.zeros(n_curves, dtype=bool)
    removed = np.zeros(values.shape, dtype=bool)

    active = np.flatnonzero(status == FitStatus.OK)
    current = values[active].copy()
    removed_active = np.zeros(current.shape, dtype=bool)
    previous = np.full(active.size, np.nan)
    for k in range(1, max_iter + 1):
        if active.size == 0:
            break
        lit_a, cos_a, sat_a = lit[active], cos_i[active], saturated[active]
        level = threshold_value(current, lit_a, threshold)
        candidates = lit_a & (current < level[:, None]) & (current > 0) & ~sat_a
        estimate, estimate_se = lambertian_fit(current, cos_a, candidates)
        diffuse = estimate[:, None] * cos_a
        run = run_containing(lit_a & (current - diffuse > specular_threshold), peak_index(current, lit_a))
        current = np.where(run, diffuse, current)
        removed_active |= run

        failed = np.isnan(estimate)
        done = failed | ((k >= 2) & (np.abs(estimate - previous) <= tol * estimate))
        finished = done | (k == max_iter)
        if finished.any():
            idx = active[finished]
            rd[idx] = estimate[finished]
            log_se[idx] = estimate_se[finished]
            iterations[idx] = k
            converged[idx] = done[finished] & ~failed[finished]
            removed[idx] = removed_active[finished]
            status[active[failed]] = FitStatus.NO_DIFFUSE
            status[active[finished & ~done]] = FitStatus.NOT_CONVERGED
            keep = ~finished
            active, current, removed_active = active[keep], current[keep], removed_active[keep]
            previous = estimate[keep]
        else:
            previous = estimate

    diffuse = rd[:, None] * cos_i  # NaN rows where the curve failed
    specular = np.where(removed | np.isnan(rd)[:, None], values - diffuse, 0.0)
    return SeparationResult(rd, diffuse, specular, iterations, converged, status, normal_tilt, rd * log_se)
