"""Scores of estimated parameters against a truth (simulated scans): one definition
shared by the demo's summary and the report's region table."""

from __future__ import annotations

import numpy as np

#: Wavelength range of the Rd score: the simulated sensor is too weak in the violet to do better.
SCORE_RANGE = (450.0, 700.0)


def rd_error(estimate, truth, wavelength, mask):
    """Relative mean absolute error of Rd, ``mean |est − true| / mean true``, over the
    points ``mask`` (line, pixel) and the wavelengths of :data:`SCORE_RANGE`."""
    band = (wavelength >= SCORE_RANGE[0]) & (wavelength <= SCORE_RANGE[1])
    est, true = estimate[mask][:, band], truth[mask][:, band]
    return float(np.nanmean(np.abs(est - true)) / np.mean(true))


def median_relative_error(estimate, truth, mask):
    """``median |est − true| / true`` over the points ``mask`` whose truth is not 0 (NaN if none)."""
    est, true = estimate[mask], truth[mask]
    keep = (true != 0) & np.isfinite(est) & np.isfinite(true)
    return float(np.median(np.abs(est[keep] - true[keep]) / np.abs(true[keep]))) if keep.any() else float("nan")


def patch_names(truth):
    """``{code: name}`` of the truth's ``colour`` and ``material`` flag meanings."""

    def meanings(name):
        text = truth[name].attrs.get("flag_meanings", "")
        return {int(k): v for k, v in (item.split(": ", 1) for item in text.split("; ") if ": " in item)}

    return meanings("colour"), meanings("material")
