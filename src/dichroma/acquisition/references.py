"""The dark and white reference frames of an acquisition: their statistics (SPEC §3.1–3.2).

The mean and SD of the dark frames per photosite, the scale that turns dark-subtracted counts into
reflection values through the white, and the white frames' photon-transfer slope
(:mod:`dichroma.models.noise`)."""

from __future__ import annotations

import numpy as np

from ..models.chisquare import chi2_quantile
from ..models.geometry import cos_deg


def dark_statistics(frames):
    """Mean and SD per (sample, row) over every line of every dark capture.

    Parameters
    ----------
    frames : list of ndarray (lines, samples, rows)

    Returns
    -------
    mean, sd : ndarray (samples, rows)
    """
    stack = np.concatenate([np.asarray(f, dtype=float) for f in frames], axis=0)
    sd = stack.std(axis=0, ddof=1) if stack.shape[0] > 1 else np.zeros(stack.shape[1:])
    return stack.mean(axis=0), sd


def reflection_scale(white, dark_mean, white_reflectance, white_light, min_signal=0.0):
    """``ρw(λ)·cos θw / (white − dark)`` per (sample, row), and the rows where it is valid.

    Multiplying dark-subtracted counts by it gives reflection values (SPEC §3.2).
    Rows where the white signal is not above ``min_signal`` (per sample and row, or
    one number) are invalid (scale 0).
    """
    signal = np.asarray(white, dtype=float).mean(axis=0) - dark_mean
    valid = signal > min_signal
    scale = np.where(valid, white_reflectance * cos_deg(white_light) / np.where(valid, signal, 1.0), 0.0)
    return scale, valid


#: Fewest white photosites, well lit and unsaturated, the photon-transfer slope is taken over.
SHOT_NOISE_PHOTOSITES = 20


def shot_noise_slope(white, dark_mean, dark_sd, usable):
    """The photon-transfer slope ``k`` of the white frames, in counts: each photosite's variance
    over the white's lines beyond the dark frames' (its shot noise), over its signal, the median
    over the ``usable`` photosites (samples, rows) lit at 10 dark SDs or more
    (:mod:`dichroma.models.noise`); ``None`` where the white has one line or too few such
    photosites, or the slope is not positive."""
    frames = np.asarray(white, dtype=float)
    if frames.shape[0] < 2:
        return None
    signal = frames.mean(axis=0) - dark_mean
    excess = frames.var(axis=0, ddof=1) - dark_sd**2
    lit = usable & (signal > 10.0 * np.maximum(dark_sd, 1e-12))
    if lit.sum() < SHOT_NOISE_PHOTOSITES:
        return None
    # a variance over ν = lines − 1 degrees of freedom is σ²·χ²_ν/ν: its median lies below σ²
    dof = frames.shape[0] - 1
    k = float(np.median(excess[lit] / signal[lit])) * dof / chi2_quantile(0.5, dof)
    return k if np.isfinite(k) and k > 0 else None


def reference_level_variances(dark_sd, dark_lines, white, signal, k):
    """The relative variances, per photosite ``(samples, rows)``, of the two means every reflection
    value is divided and offset by: ``var(δD̄) / S²`` and ``var(δW̄) / S²``, ``S`` the white's signal
    over the dark. With them a photosite's value ``E = (raw − D̄)·ρ/S`` errs by
    ``δE = u·(E − ρ) − v·E`` (``u = δD̄/S``, ``v = δW̄/S``), the same ``u`` and ``v`` for every line
    and light position of that photosite.

    ``dark_sd``: the dark frames' SD per photosite over their ``dark_lines`` lines; ``signal``: ``S``;
    ``white``: the white frames ``(lines, samples, rows)``, whose mean's variance is their photon-transfer model
    ``(dark_sd² + k·S) / lines`` where ``k`` is known, their own variance over lines otherwise, and
    with a single line ``dark_sd²`` alone: a lower bound (it leaves out the white's shot noise)."""
    lines = np.shape(white)[0]
    if k is not None:
        white_var = dark_sd**2 + k * np.maximum(signal, 0.0)
    else:
        white_var = np.asarray(white, dtype=float).var(axis=0, ddof=1) if lines > 1 else dark_sd**2
    s2 = np.where(signal > 0, signal, np.inf) ** 2
    return dark_sd**2 / max(dark_lines, 1) / s2, white_var / lines / s2
