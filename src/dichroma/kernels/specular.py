"""The log-linear specular fit of SPEC §5 with F = 1 and the model's RMSE in compiled
code, one curve at a time: the twins of :func:`dichroma.li2007.specular.fit_specular_curves`
and of the reproduction of :func:`dichroma.models.reflection.reproduce`. Rs and σ agree with
the references to 1e-12 (tested); their standard errors, whose sum of squared deviations is
taken in another order, to a few 1e-12.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from . import vecmath
from .separation import _INVALID, _JIT, _LOWEST, _NO_SPECULAR, _NONNEGATIVE, _OK, _SUMS, _TOO_FEW, _first_at, _lit_range

# --------------------------------------------------------------------------- specular fit (SPEC §5)


@njit(**_JIT)
def _specular_values(y, cos_i, rd, removed, es, lo, hi):
    """``Es = E − Rd·cos θi`` on the removed samples (all where Rd is NaN), 0 elsewhere;
    returns how many are not finite and the order key of their maximum."""
    bad = 0
    top = _LOWEST
    all_removed = math.isnan(rd)
    for j in range(lo, hi):
        u = np.uint64(j)
        e = y[u] - rd * cos_i[u] if removed[u] | all_removed else 0.0
        es[u] = e
        bad += 0 if math.isfinite(e) else 1
        top = max(top, vecmath.order_key(e))
    return bad, top


@njit(**_JIT)
def _maybe_span(es, sat, incidence, near_top, lo, hi):
    """Order keys of the smallest and largest incidence of the possibly saturated samples."""
    low, high = -_LOWEST - 1, _LOWEST
    for j in range(lo, hi):
        u = np.uint64(j)
        maybe = (es[u] >= near_top) | sat[u]
        key = vecmath.order_key(incidence[u])
        low = min(low, key if maybe else -_LOWEST - 1)
        high = max(high, key if maybe else _LOWEST)
    return low, high


@njit(**_JIT)
def _select(es, sat, near_top, level, usable, keep, m0, m1, lo, hi):
    """Usable and kept samples (SPEC §5 steps 2–3) of ``lo ≤ j < hi``, lit where
    ``m0 ≤ j < m1``; returns the order key of the lit maximum."""
    top = _LOWEST
    for j in range(lo, hi):
        u = np.uint64(j)
        lit_s = (j >= m0) & (j < m1)
        maybe = (es[u] >= near_top) | sat[u]
        use = lit_s & ~maybe & (es[u] >= level) & (es[u] > 0)
        usable[u] = use
        keep[u] = lit_s & (use | maybe)
        top = max(top, vecmath.order_key(es[u]) if lit_s else _LOWEST)
    return top


@njit(**_SUMS)
def _line_sums(es, usable, alpha, log_cos_r, logs, a, b):
    """``logs = log Es + log cos θr`` on the usable samples; their number, Σα² and Σlogs,
    and how many lie outside the fast log's domain."""
    count = 0
    sx = 0.0
    sy = 0.0
    odd = 0
    for j in range(a, b):
        u = np.uint64(j)
        use = usable[u]
        x = es[u] if use else 1.0
        value = vecmath.log(x) + log_cos_r
        logs[u] = value
        odd += 0 if vecmath.is_normal(x) else 1
        count += 1 if use else 0
        sx += alpha[u] * alpha[u] if use else 0.0
        sy += value if use else 0.0
    return count, sx, sy, odd


@njit(**_SUMS)
def _line_moments(logs, usable, alpha, x_mean, y_mean, a, b):
    """Σdx² and Σdx·dy about the means over the usable samples."""
    sxx = 0.0
    sxy = 0.0
    for j in range(a, b):
        u = np.uint64(j)
        dx = alpha[u] * alpha[u] - x_mean
        dy = logs[u] - y_mean
        sxx += dx * dx if usable[u] else 0.0
        sxy += dx * dy if usable[u] else 0.0
    return sxx, sxy


@njit(**_SUMS)
def _line_ssd(logs, usable, alpha, x_mean, y_mean, slope, a, b):
    """SSD about the line of ``slope`` through the means, over the usable samples."""
    ssd = 0.0
    for j in range(a, b):
        u = np.uint64(j)
        r = (logs[u] - y_mean) - slope * (alpha[u] * alpha[u] - x_mean)
        ssd += r * r if usable[u] else 0.0
    return ssd


@njit(**_JIT)
def _specular(
    y,
    sat,
    incidence,
    cos_i,
    alpha,
    l0,
    l1,
    rd,
    removed,
    noise,
    tilt,
    has_tilt,
    floor,
    has_floor,
    es,
    keep,
    usable,
    logs,
    lo,
    hi,
    first_sat,
    last_sat,
    fit,
):
    """SPEC §5 with F = 1 on ``Es = E − Rd·cos θi`` (on the removed samples; 0 elsewhere).

    With ``has_tilt``, ``alpha`` and ``(l0, l1)`` are the half angles and the
    lit range of ``tilt`` (else ``alpha`` is scratch). Only samples
    ``lo ≤ j < hi`` are visited: outside them ``Es = 0``, which decides nothing
    when the lobe's top stands above the noise, no sample outside is flagged
    and a lit sample inside is positive. Where that fails,
    the function says so (status −1) and is called again on the whole curve.
    Returns (status, Rs, σ, τ of the fit, SD of Rs, SD of σ, and the run ``a ≤ j < b`` of
    the lobe, whose ``usable`` samples entered the fit; (0, 0) where none was chosen).
    Without ``fit``, it stops once the lobe is chosen (status OK, NaN parameters) and
    leaves ``logs`` as it was: the fits with a Fresnel term take the lobe from here."""
    J = y.size
    whole = lo == 0 and hi == J
    bad, top_key = _specular_values(y, cos_i, rd, removed, es, lo, hi)
    if bad:
        if not whole:
            return -1, np.nan, np.nan, np.nan, np.nan, np.nan, 0, 0
        for j in range(J):
            es[j] = 0.0
        top_key = vecmath.order_key(0.0)
    top = vecmath.from_order_key(top_key)
    if not whole and not (top - noise > 0 and top > 0 and first_sat >= lo and last_sat < hi):
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan, 0, 0
    # possibly saturated: within the noise of the top, or flagged
    if has_tilt:
        tau_s, m0, m1 = tilt, l0, l1
    else:
        low_key, high_key = _maybe_span(es, sat, incidence, top - noise, lo, hi)
        low, high = vecmath.from_order_key(low_key), vecmath.from_order_key(high_key)
        if low_key > high_key:  # none: the centre of an empty set
            low, high = np.inf, -np.inf
        tau_s = (low + high) / 2.0 / 2.0
        for j in range(J):
            alpha[j] = incidence[j] / 2.0 - tau_s
        m0, m1 = _lit_range(incidence, tau_s)
    level = 0.0 if not has_floor else max(noise, floor * top)
    top_key = _select(es, sat, top - noise, level, usable, keep, m0, m1, lo, hi)
    top_lit = vecmath.from_order_key(top_key)
    if not whole and not (top_key > _LOWEST and top_lit > 0):
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan, 0, 0
    # the lit peak (ties: the middle of their run), then the run of kept samples holding it
    p = 0
    if top_key > _LOWEST:
        a, b = max(lo, m0), min(hi, m1)
        first = _first_at(es, top_lit, a, b)
        if first < b:
            end = first + 1
            while end < b and es[end] == top_lit:
                end += 1
            p = (first + end - 1) // 2
    a, b = 0, 0
    if p >= lo and p < hi and keep[p]:
        a, b = p, p + 1
        while a > lo and keep[a - 1]:
            a -= 1
        while b < hi and keep[b]:
            b += 1
    status = _OK
    if bad:
        status = _INVALID
    elif top <= 0:
        status = _NO_SPECULAR
    if status != _OK:
        return status, np.nan, np.nan, tau_s, np.nan, np.nan, 0, 0
    if not fit:
        return _OK, np.nan, np.nan, tau_s, np.nan, np.nan, a, b
    # the line fit of log Es + log cos θr on α² (curves.line_fit)
    log_cos_r = math.log(math.cos(math.radians(tau_s)))
    count, sx, sy, odd = _line_sums(es, usable, alpha, log_cos_r, logs, a, b)
    if count < 3:
        return _TOO_FEW, np.nan, np.nan, tau_s, np.nan, np.nan, a, b
    if odd:
        sy = 0.0
        for j in range(a, b):
            u = np.uint64(j)
            if usable[u] and not vecmath.is_normal(es[u]):
                logs[u] = math.log(es[u]) + log_cos_r
            sy += logs[u] if usable[u] else 0.0
    x_mean, y_mean = sx / count, sy / count
    sxx, sxy = _line_moments(logs, usable, alpha, x_mean, y_mean, a, b)
    if not sxx > 0:
        return _TOO_FEW, np.nan, np.nan, tau_s, np.nan, np.nan, a, b
    b1 = sxy / sxx
    b0 = y_mean - b1 * x_mean
    if not b1 < 0:
        return _NONNEGATIVE, np.nan, np.nan, tau_s, np.nan, np.nan, a, b
    ssd = _line_ssd(logs, usable, alpha, x_mean, y_mean, b1, a, b)
    rs = math.exp(b0)
    sigma = math.sqrt(-1.0 / b1)
    s2 = ssd / (count - 2)
    rs_sd = rs * math.sqrt(s2 * (1.0 / count + x_mean * x_mean / sxx))
    sigma_sd = 0.5 * sigma**3 * math.sqrt(s2 / sxx)
    return _OK, rs, sigma, tau_s, rs_sd, sigma_sd, a, b


@njit(**_JIT)
def _specular_fit(
    y, sat, incidence, cos_i, alpha, l0, l1, rd, removed, noise, tilt, has_tilt, floor, has_floor, es, keep, usable,
    logs, lo, hi, first_sat, last_sat, fit,
):  # fmt: skip
    """:func:`_specular` on the samples ``lo ≤ j < hi`` where they decide the fit, else
    (status −1 there) on the whole curve; ``fit`` as there."""
    for a, b in ((lo, hi), (0, y.size)):
        out = _specular(
            y, sat, incidence, cos_i, alpha, l0, l1, rd, removed, noise, tilt, has_tilt, floor, has_floor, es, keep,
            usable, logs, a, b, first_sat, last_sat, fit,
        )  # fmt: skip
        if out[0] >= 0:
            break
    return out


# --------------------------------------------------------------------------- the model's RMSE


@njit(**_SUMS)
def _rmse(y, sat, incidence, l0, l1, cos_i, rd, rs, sigma, tau_s, fresnel):
    """RMS residual of the li2007 model over the lit, unsaturated samples: the twin of
    :func:`dichroma.li2007.pipeline.model_rmse` for one curve. ``fresnel`` (J,) is the
    lobe's F per sample (ones for F = 1)."""
    lobe = not math.isnan(rs)
    gain = rs / math.cos(math.radians(-tau_s)) if lobe else 0.0
    inv_sigma = 1.0 / sigma if lobe else 0.0
    total = 0.0
    count = 0
    for j in range(l0, l1):
        u = np.uint64(j)
        ratio = (incidence[u] / 2.0 - tau_s) * inv_sigma
        shine = gain * fresnel[u] * vecmath.exp(-(ratio * ratio)) if abs(incidence[u] - tau_s) < 90.0 else 0.0
        r = y[u] - (rd * cos_i[u] + shine)
        use = ~sat[u]
        total += r * r if use else 0.0
        count += 1 if use else 0
    return math.sqrt(total / count) if count > 0 else np.nan
