"""Separation of reflection curves into diffuse and specular components and
the diffuse reflectance Rd (SPEC §4; dissertation Sec. 5.1, Eq. 5.2–5.3)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..models.curves import peak_index, run_containing
from ..models.geometry import cos_deg, incidence_angle, is_lit, peak_centre, tilt_column, tilt_from_centre
from ..status import FitStatus
from ..validation import THRESHOLDS

__all__ = ["THRESHOLDS", "SeparationResult", "lambertian_fit", "separate_curves", "threshold_value"]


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


def separate_curves(values, incidence, *, saturated, normal_tilt, threshold, specular_threshold, tol, max_iter):
    """The NumPy reference of :func:`dichroma.separate` on flat curves ``(N, J)``; no validation.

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
