"""The samples a full-curve fit reads: which it uses and which are censored, the values it
sees, each point's scale and each band's counts, in one pass (compiled:
:func:`dichroma.kernels.samples.fit_samples`)."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import config


class Samples(NamedTuple):
    clean: np.ndarray  # (N, B, J) the values, NaN as 0
    values: np.ndarray  # (N, B, J) what the fit reads: 0 where unused
    use: np.ndarray  # (N, B, J) lit, finite, and not saturated unless censored
    censored: np.ndarray  # (N, B, J) used and saturated (censored fits)
    scale: np.ndarray  # (N,) the largest used |value|, 1 where there is none
    band_use: np.ndarray  # (N, B) used samples of each band
    band_censored: np.ndarray  # (N, B) censored samples of each band
    finite: np.ndarray  # (N,) every value of the point finite


def fit_samples(values, saturated, lit, censor) -> Samples:
    """The samples of points ``values`` (N, B, J) with ``saturated`` flags, ``lit`` (N, 1, J) or
    (N, B, J) where the light reaches; ``censor``: saturated samples are used as censored (the
    censored fit), else left out (the nonlinear fit)."""
    lit = np.ascontiguousarray(lit, dtype=bool)
    if config.compiled():
        from ..kernels.samples import fit_samples as compiled

        shape = np.shape(values)
        points, bands = shape[0], shape[:2]
        clean, fed, use, censored = np.empty(shape), np.empty(shape), np.empty(shape, bool), np.empty(shape, bool)
        scale, finite = np.empty(points), np.empty(points, bool)
        band_use, band_censored = np.empty(bands, np.int64), np.empty(bands, np.int64)
        values, saturated = np.ascontiguousarray(values, dtype=float), np.ascontiguousarray(saturated, dtype=bool)
        out = (clean, fed, use, censored, scale, band_use, band_censored, finite)
        compiled(values, saturated, lit, bool(censor), out)
    else:
        here = np.isfinite(values)
        clean = np.where(here, values, 0.0)
        use = lit & here & (True if censor else ~saturated)
        censored = use & saturated if censor else np.zeros_like(use)
        fed = np.where(use, clean, 0.0)
        scale = np.abs(fed).max(axis=(1, 2))
        band_use, band_censored = use.sum(axis=2), censored.sum(axis=2)
        finite = here.all(axis=(1, 2))
    scale = np.where(scale > 0, scale, 1.0)
    return Samples(clean, fed, use, censored, scale, band_use, band_censored, finite)
