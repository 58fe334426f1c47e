"""The li2007 estimate of every curve in one compiled pass: the separation
(SPEC §4), the specular fit with F = 1 (SPEC §5) and the model's RMSE.

:func:`dichroma.separation.separate_curves` followed by
:func:`dichroma.specular.fit_specular_curves` is the readable NumPy reference;
this kernel computes the same numbers (to 1e-12 relative, tested) at a small
fraction of the cost. What makes it fast, measured with a profile on 241-sample
curves:

- curves go to the threads in chunks, each with its own working arrays, so no
  curve allocates;
- ``cos θi`` and the lit samples depend on the curve only through its tilt τ;
  each chunk of curves keeps them for the last few τ it has met (neighbouring
  pixels share their peak, hence their τ), instead of one ``cos`` per sample
  per curve;
- ``log(E'/cos θi)`` is taken once per sample that can be a candidate (lit,
  unsaturated, positive). Samples a run replaces by ``Rd·cos θi`` get ``log Rd``
  itself, the value that log would return;
- each iteration of the separation is a few passes that vectorise: the
  threshold (summed in NumPy's pairwise order, which decides curves sitting on
  it) and the maximum, then the candidates' sums with the first peak sample.
  The specular run is found by walking out from the peak.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import vecmath

_OK, _NOT_CONVERGED, _ALL_SATURATED, _NO_DIFFUSE, _NO_SPECULAR, _TOO_FEW, _NONNEGATIVE, _INVALID, _NO_LIT = range(9)

_JIT = dict(cache=True, error_model="numpy")
# loops that sum: reassociating lets them vectorise (the order of a sum changes it by rounding only)
_SUMS = dict(_JIT, fastmath={"reassoc"})
_LOWEST = np.iinfo(np.int64).min

#: Curves per task of the parallel loop.
CHUNK = 256
#: Tilts whose geometry a thread keeps.
GEOMETRIES = 8


@njit(**_JIT)
def _all_finite(y):
    bad = 0
    for j in range(y.size):
        bad += 0 if math.isfinite(y[j]) else 1
    return bad == 0


@njit(**_JIT)
def _count_free(lit, sat):
    """Lit, unsaturated samples."""
    count = 0
    for j in range(lit.size):
        count += 1 if lit[j] & ~sat[j] else 0
    return count


@njit(**_JIT)
def _geometry(tau, incidence, lit, cos_i):
    """Lit samples and ``cos θi`` (0 where unlit) for tilt ``tau``; returns how many are lit."""
    n_lit = 0
    for j in range(incidence.size):
        theta = incidence[j] - tau
        lit[j] = abs(theta) < 90.0
        cos_i[j] = math.cos(math.radians(theta)) if lit[j] else 0.0
        n_lit += lit[j]
    return n_lit


@njit(**_JIT)
def _lookup(tau, incidence, taus, lits, coss, n_lits, state):
    """Slot of the kept geometry for ``tau``, computing it into the next slot on a miss."""
    for s in range(taus.size):
        if taus[s] == tau:
            return s
    s = state[0]
    state[0] = (s + 1) % taus.size
    taus[s] = tau
    n_lits[s] = _geometry(tau, incidence, lits[s], coss[s])
    return s


@njit(**_JIT)
def _peak_tilt(y, sat, incidence):
    """τ from the peak of E (SPEC §1): half the centre of the run of the first maximum
    (the saturated run if that sample is flagged, else the run of equal maxima)."""
    J = y.size
    first = 0
    for j in range(J):
        vj = y[j] if math.isfinite(y[j]) else -np.inf
        vf = y[first] if math.isfinite(y[first]) else -np.inf
        if vj > vf:
            first = j
    top = y[first] if math.isfinite(y[first]) else -np.inf
    a = first
    b = first + 1
    if sat[first]:
        while a > 0 and sat[a - 1]:
            a -= 1
        while b < J and sat[b]:
            b += 1
    else:
        while a > 0 and _at(y[a - 1], top):
            a -= 1
        while b < J and _at(y[b], top):
            b += 1
    return (incidence[a] + incidence[b - 1]) / 2.0 / 2.0


@njit(cache=True, inline="always")
def _at(v, top):
    return (math.isfinite(v) and v == top) or (not math.isfinite(v) and top == -np.inf)


@njit(**_SUMS)
def _log_ratios(y, sat, lit, cos_i, ratio):
    """``log(E/cos θi)`` on the lit, unsaturated, positive samples (0 elsewhere);
    returns the first and last saturated index (J and −1 if none)."""
    J = y.size
    odd = 0
    first_sat, last_sat = J, -1
    for j in range(J):
        use = lit[j] & (y[j] > 0) & ~sat[j]
        x = y[j] / cos_i[j] if use else 1.0
        ratio[j] = vecmath.log(x) if use else 0.0
        odd += 1 if use & ~vecmath.is_normal(x) else 0
        first_sat = min(first_sat, j if sat[j] else J)
        last_sat = max(last_sat, j if sat[j] else -1)
    if odd:  # subnormal or overflowing ratios, outside the fast log's domain
        for j in range(J):
            if lit[j] and y[j] > 0 and not sat[j] and not vecmath.is_normal(y[j] / cos_i[j]):
                ratio[j] = math.log(y[j] / cos_i[j])
    return first_sat, last_sat


@njit(**_JIT)
def _lit_top_key(current, lit):
    """The :func:`~dichroma.vecmath.order_key` of the maximum of ``current`` over the lit samples."""
    top = _LOWEST
    for j in range(current.size):
        top = max(top, vecmath.order_key(current[j]) if lit[j] else _LOWEST)
    return top


@njit(**_JIT)
def _block_sum(a, start, n):
    """NumPy's pairwise sum of ``n ≤ 128`` terms: 8 partial sums, then the rest in order."""
    if n < 8:
        total = 0.0
        for i in range(start, start + n):
            total += a[i]
        return total
    r0, r1, r2, r3 = a[start], a[start + 1], a[start + 2], a[start + 3]
    r4, r5, r6, r7 = a[start + 4], a[start + 5], a[start + 6], a[start + 7]
    i = 8
    while i < n - n % 8:
        k = start + i
        r0, r1, r2, r3 = r0 + a[k], r1 + a[k + 1], r2 + a[k + 2], r3 + a[k + 3]
        r4, r5, r6, r7 = r4 + a[k + 4], r5 + a[k + 5], r6 + a[k + 6], r7 + a[k + 7]
        i += 8
    total = ((r0 + r1) + (r2 + r3)) + ((r4 + r5) + (r6 + r7))
    for k in range(start + i, start + n):
        total += a[k]
    return total


@njit(**_JIT)
def _pairwise_sum(a):
    """``a.sum()`` in NumPy's pairwise order, to the last bit.

    The mean threshold compares samples with the mean of the lit ones; a curve
    whose lit samples are all equal sits exactly on it, so its fate depends on
    how the sum was rounded. Summing as NumPy does keeps such curves with the
    reference. Above 128 terms NumPy sums the two halves (the first a multiple
    of 8) and adds them."""
    n = a.size
    if n <= 128:
        return _block_sum(a, 0, n)
    half = n // 2
    half -= half % 8
    if n - half <= 128:  # up to about 256 samples: one halving
        return _block_sum(a, 0, half) + _block_sum(a, half, n - half)
    return _pairwise_sum_deep(a)


@njit(**_JIT)
def _pairwise_sum_deep(a):
    """:func:`_pairwise_sum` of any length, the halving on an explicit stack."""
    starts = np.empty(64, np.int64)
    sizes = np.empty(64, np.int64)
    stages = np.empty(64, np.int64)
    partial = np.empty(64)
    starts[0], sizes[0], stages[0] = 0, a.size, 0
    depth, done = 1, 0
    while depth:
        t = depth - 1
        n = sizes[t]
        if n <= 128:
            partial[done] = _block_sum(a, starts[t], n)
            done += 1
            depth -= 1
            continue
        half = n // 2
        half -= half % 8
        if stages[t] < 2:  # push the left, then the right half
            child = starts[t] + (0 if stages[t] == 0 else half)
            size = half if stages[t] == 0 else n - half
            stages[t] += 1
            starts[depth], sizes[depth], stages[depth] = child, size, 0
            depth += 1
        else:
            partial[done - 2] = partial[done - 2] + partial[done - 1]
            done -= 1
            depth -= 1
    return partial[0]


@njit(**_SUMS)
def _candidates(current, lit, sat, ratio, level, top):
    """Sum of the log ratios over the candidates (lit, below ``level``, positive,
    unsaturated) and their count; the first lit sample at ``top`` and how many are."""
    J = current.size
    total = 0.0
    count = 0
    first = J
    ties = 0
    for j in range(J):
        c = current[j]
        candidate = lit[j] & (c < level) & (c > 0) & ~sat[j]
        total += ratio[j] if candidate else 0.0
        count += 1 if candidate else 0
        at_top = lit[j] & (c == top)
        first = min(first, j if at_top else J)
        ties += 1 if at_top else 0
    return total, count, first, ties


@njit(**_SUMS)
def _spread(current, lit, sat, ratio, level, mean):
    """Sum of squared deviations of the candidates' log ratios from ``mean``."""
    total = 0.0
    for j in range(current.size):
        c = current[j]
        d = ratio[j] - mean
        total += d * d if lit[j] & (c < level) & (c > 0) & ~sat[j] else 0.0
    return total


@njit(**_JIT)
def _above(current, lit, cos_i, estimate, specular_threshold, mask):
    """Where ``E' − Rd·cos θi`` exceeds the specular threshold on lit samples."""
    for j in range(current.size):
        mask[j] = lit[j] & (current[j] - estimate * cos_i[j] > specular_threshold)


@njit(**_JIT)
def _replace(current, cos_i, ratio, removed, estimate, mean, a, b):
    """Samples ``a ≤ j < b`` become ``Rd·cos θi``; their log ratio is then log Rd."""
    for j in range(a, b):
        c = estimate * cos_i[j]
        current[j] = c
        removed[j] = True
        if c >= 2.2250738585072014e-308:
            ratio[j] = mean
        elif c > 0:  # subnormal: log(c / cos θi) is no longer log Rd to rounding
            ratio[j] = math.log(c / cos_i[j])


@njit(**_JIT)
def _separate(y, sat, lit, cos_i, n_lit, current, ratio, removed, mask, threshold, specular_threshold, tol,
              max_iter):
    """Iterations of SPEC §4 on one curve with at least one lit, unsaturated sample.

    Returns (status, Rd, SE of log Rd, iterations, first and last removed index + 1);
    ``removed`` marks the samples any run replaced."""
    J = y.size
    for j in range(J):
        current[j] = y[j] if lit[j] else 0.0  # unlit samples take no part; 0 there lets the sum run over all
        removed[j] = False
    previous = np.nan
    lo, hi = J, 0
    done, estimate, log_se, k = False, np.nan, np.nan, 0
    for k in range(1, max_iter + 1):
        # 1. threshold and the Lambertian fit in the log domain
        top = vecmath.from_order_key(_lit_top_key(current, lit))
        if threshold == 0:
            level = _pairwise_sum(current) / max(n_lit, 1)
        else:
            level = 0.5 * top if threshold == 1 else top
        total, count, first, ties = _candidates(current, lit, sat, ratio, level, top)
        if count == 0:
            return _NO_DIFFUSE, np.nan, np.nan, k, lo, hi
        mean = total / count
        estimate = math.exp(mean)
        done = k >= 2 and abs(estimate - previous) <= tol * estimate
        last = done or k == max_iter
        log_se = np.nan
        if last and count > 1:  # the spread of this iteration's candidates, before the run changes them
            spread = _spread(current, lit, sat, ratio, level, mean)
            log_se = math.sqrt(spread / max(count - 1, 1) / max(count, 1))
        # 2.–4. the peak (the middle of a plateau of equal maxima), and the run around it where
        # E' − Rd·cos θi exceeds the threshold, replaced by Rd·cos θi
        p = first
        if ties > 1:
            b = first + 1
            while b < J and lit[b] and current[b] == top:
                b += 1
            p = (first + b - 1) // 2
        if p < J and lit[p] and current[p] - estimate * cos_i[p] > specular_threshold:
            _above(current, lit, cos_i, estimate, specular_threshold, mask)
            a = p
            while a > 0 and mask[a - 1]:
                a -= 1
            b = p + 1
            while b < J and mask[b]:
                b += 1
            _replace(current, cos_i, ratio, removed, estimate, mean, a, b)
            lo, hi = min(lo, a), max(hi, b)
        if last:
            break
        previous = estimate
    return (_OK if done else _NOT_CONVERGED), estimate, log_se, k, lo, hi


@njit(**_JIT)
def _specular_values(y, cos_i, rd, removed, es, lo, hi):
    """``Es = E − Rd·cos θi`` on the removed samples (all where Rd is NaN), 0 elsewhere;
    returns how many are not finite."""
    bad = 0
    all_removed = math.isnan(rd)
    for j in range(lo, hi):
        e = y[j] - rd * cos_i[j] if removed[j] | all_removed else 0.0
        es[j] = e
        bad += 0 if math.isfinite(e) else 1
    return bad


@njit(**_JIT)
def _top_key(es, lo, hi):
    top = _LOWEST
    for j in range(lo, hi):
        top = max(top, vecmath.order_key(es[j]))
    return top


@njit(**_JIT)
def _maybe_span(es, sat, incidence, near_top, lo, hi):
    """Order keys of the smallest and largest incidence of the possibly saturated samples."""
    low, high = -_LOWEST - 1, _LOWEST
    for j in range(lo, hi):
        maybe = (es[j] >= near_top) | sat[j]
        key = vecmath.order_key(incidence[j])
        low = min(low, key if maybe else -_LOWEST - 1)
        high = max(high, key if maybe else _LOWEST)
    return low, high


@njit(**_JIT)
def _select(es, sat, incidence, tau_s, near_top, level, usable, keep, lo, hi):
    """Usable and kept samples (SPEC §5 steps 2–3); returns the order key of the lit maximum."""
    top = _LOWEST
    for j in range(lo, hi):
        lit_s = abs(incidence[j] - tau_s) < 90.0
        maybe = (es[j] >= near_top) | sat[j]
        use = lit_s & ~maybe & (es[j] >= level) & (es[j] > 0)
        usable[j] = use
        keep[j] = lit_s & (use | maybe)
        top = max(top, vecmath.order_key(es[j]) if lit_s else _LOWEST)
    return top


@njit(**_JIT)
def _first_at(es, incidence, tau_s, top, lo, hi):
    """The first lit sample at ``top``, and how many are."""
    first, ties = hi, 0
    for j in range(lo, hi):
        at_top = (abs(incidence[j] - tau_s) < 90.0) & (es[j] == top)
        first = min(first, j if at_top else hi)
        ties += 1 if at_top else 0
    return first, ties


@njit(**_JIT)
def _count(mask, a, b):
    count = 0
    for j in range(a, b):
        count += 1 if mask[j] else 0
    return count


@njit(**_JIT)
def _log_values(es, usable, log_cos_r, out, a, b):
    """``out = log Es + log cos θr`` on the usable samples (``log cos θr`` elsewhere);
    returns how many lie outside the fast log's domain."""
    odd = 0
    for j in range(a, b):
        x = es[j] if usable[j] else 1.0
        out[j] = vecmath.log(x) + log_cos_r
        odd += 0 if vecmath.is_normal(x) else 1
    return odd


@njit(**_SUMS)
def _line_means(values, usable, incidence, tau_s, a, b):
    """Sums of α² and of the values over the usable samples."""
    sx = 0.0
    sy = 0.0
    for j in range(a, b):
        alpha = incidence[j] / 2.0 - tau_s
        sx += alpha * alpha if usable[j] else 0.0
        sy += values[j] if usable[j] else 0.0
    return sx, sy


@njit(**_SUMS)
def _line_moments(values, usable, incidence, tau_s, x_mean, y_mean, slope, a, b):
    """Σdx², Σdx·dy and the SSD about the line of ``slope`` over the usable samples."""
    sxx = 0.0
    sxy = 0.0
    ssd = 0.0
    for j in range(a, b):
        alpha = incidence[j] / 2.0 - tau_s
        dx = alpha * alpha - x_mean
        dy = values[j] - y_mean
        r = dy - slope * dx
        sxx += dx * dx if usable[j] else 0.0
        sxy += dx * dy if usable[j] else 0.0
        ssd += r * r if usable[j] else 0.0
    return sxx, sxy, ssd


@njit(**_JIT)
def _specular(y, sat, incidence, cos_i, rd, removed, noise, tilt, has_tilt, floor, has_floor, es, keep, usable, logs,
              lo, hi, first_sat, last_sat):
    """SPEC §5 with F = 1 on ``Es = E − Rd·cos θi`` (on the removed samples; 0 elsewhere).

    Only samples ``lo ≤ j < hi`` are visited: outside them ``Es = 0``, which
    decides nothing when the lobe's top stands above the noise, no sample
    outside is flagged and a lit sample inside is positive. Where that fails,
    the function says so (status −1) and is called again on the whole curve.
    Returns (status, Rs, σ, τ of the fit, SD of Rs, SD of σ)."""
    J = y.size
    whole = lo == 0 and hi == J
    bad = _specular_values(y, cos_i, rd, removed, es, lo, hi)
    if bad:
        if not whole:
            return -1, np.nan, np.nan, np.nan, np.nan, np.nan
        for j in range(J):
            es[j] = 0.0
    top = vecmath.from_order_key(_top_key(es, lo, hi))
    if not whole and not (top - noise > 0 and top > 0 and first_sat >= lo and last_sat < hi):
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan
    # possibly saturated: within the noise of the top, or flagged
    low_key, high_key = _maybe_span(es, sat, incidence, top - noise, lo, hi)
    low, high = vecmath.from_order_key(low_key), vecmath.from_order_key(high_key)
    if low_key > high_key:  # none: the centre of an empty set
        low, high = np.inf, -np.inf
    tau_s = tilt if has_tilt else (low + high) / 2.0 / 2.0
    level = 0.0 if not has_floor else max(noise, floor * top)
    top_key = _select(es, sat, incidence, tau_s, top - noise, level, usable, keep, lo, hi)
    top_lit = vecmath.from_order_key(top_key)
    if not whole and not (top_key > _LOWEST and top_lit > 0):
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan
    # the lit peak (ties: the middle of their run), then the run of kept samples holding it
    first, ties = hi, 0
    if top_key > _LOWEST:
        first, ties = _first_at(es, incidence, tau_s, top_lit, lo, hi)
    p = 0
    if first < hi:
        p = first
        if ties > 1:
            b = first + 1
            while b < hi and abs(incidence[b] - tau_s) < 90.0 and es[b] == top_lit:
                b += 1
            p = (first + b - 1) // 2
    a, b = 0, 0
    if keep[p]:
        a, b = p, p + 1
        while a > lo and keep[a - 1]:
            a -= 1
        while b < hi and keep[b]:
            b += 1
    count = _count(usable, a, b)
    status = _OK
    if count < 3:
        status = _TOO_FEW
    if top <= 0:
        status = _NO_SPECULAR
    if bad:
        status = _INVALID
    if status != _OK:
        return status, np.nan, np.nan, tau_s, np.nan, np.nan
    # the line fit of log Es + log cos θr on α² (curves.line_fit)
    log_cos_r = math.log(math.cos(math.radians(tau_s)))
    odd = _log_values(es, usable, log_cos_r, logs, a, b)
    if odd:
        for j in range(a, b):
            if usable[j] and not vecmath.is_normal(es[j]):
                logs[j] = math.log(es[j]) + log_cos_r
    sx, sy = _line_means(logs, usable, incidence, tau_s, a, b)
    x_mean, y_mean = sx / count, sy / count
    sxx, sxy, _ = _line_moments(logs, usable, incidence, tau_s, x_mean, y_mean, 0.0, a, b)
    if not sxx > 0:
        return _TOO_FEW, np.nan, np.nan, tau_s, np.nan, np.nan
    b1 = sxy / sxx
    b0 = y_mean - b1 * x_mean
    if not b1 < 0:
        return _NONNEGATIVE, np.nan, np.nan, tau_s, np.nan, np.nan
    _, _, ssd = _line_moments(logs, usable, incidence, tau_s, x_mean, y_mean, b1, a, b)
    rs = math.exp(b0)
    sigma = math.sqrt(-1.0 / b1)
    rs_sd, sigma_sd = np.nan, np.nan
    if count > 2:
        s2 = ssd / (count - 2)
        rs_sd = rs * math.sqrt(s2 * (1.0 / count + x_mean * x_mean / sxx))
        sigma_sd = 0.5 * sigma**3 * math.sqrt(s2 / sxx)
    return _OK, rs, sigma, tau_s, rs_sd, sigma_sd


@njit(**_SUMS)
def _rmse(y, sat, incidence, lit, cos_i, rd, rs, sigma, tau_s):
    """RMS residual of the li2007 model over the lit, unsaturated samples (:func:`dichroma.fitting.model_rmse`)."""
    lobe = not math.isnan(rs)
    gain = rs / math.cos(math.radians(-tau_s)) if lobe else 0.0
    inv_sigma = 1.0 / sigma if lobe else 0.0
    total = 0.0
    count = 0
    for j in range(y.size):
        ratio = (incidence[j] / 2.0 - tau_s) * inv_sigma
        shine = gain * vecmath.exp(-(ratio * ratio)) if abs(incidence[j] - tau_s) < 90.0 else 0.0
        r = y[j] - (rd * cos_i[j] + shine)
        use = lit[j] & ~sat[j]
        total += r * r if use else 0.0
        count += 1 if use else 0
    return math.sqrt(total / count) if count > 0 else np.nan


@njit(parallel=True, **_JIT)
def li2007_curves(values, saturated, noise, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter,
                  floor, has_floor):
    """li2007 separation + F = 1 lobe fit + RMSE of every curve ``(N, J)``.

    ``threshold`` is 0 (mean), 1 (half) or 2 (max); ``tilt`` (N,) is used where
    ``has_tilt``. Returns per curve: Rd, SE of log Rd, iterations, separation
    status, the separation's tilt, Rs, σ, the specular status, the specular
    fit's tilt, SD of Rs, SD of σ, and the RMSE of the model.
    """
    n, J = values.shape
    rd_out = np.full(n, np.nan)
    log_se_out = np.full(n, np.nan)
    iterations = np.zeros(n, np.int32)
    sep_status = np.zeros(n, np.int8)
    sep_tilt = np.zeros(n)
    rs_out = np.full(n, np.nan)
    sigma_out = np.full(n, np.nan)
    spec_status = np.zeros(n, np.int8)
    spec_tilt = np.zeros(n)
    rs_sd = np.full(n, np.nan)
    sigma_sd = np.full(n, np.nan)
    rmse = np.full(n, np.nan)
    n_chunks = (n + CHUNK - 1) // CHUNK
    for chunk in prange(n_chunks):
        # working arrays of this chunk, and the geometries it has met
        current = np.empty(J)
        ratio = np.zeros(J)
        removed = np.zeros(J, np.bool_)
        es = np.empty(J)
        keep = np.empty(J, np.bool_)
        usable = np.empty(J, np.bool_)
        taus = np.full(GEOMETRIES, np.nan)
        lits = np.zeros((GEOMETRIES, J), np.bool_)
        coss = np.zeros((GEOMETRIES, J))
        n_lits = np.zeros(GEOMETRIES, np.int64)
        state = np.zeros(1, np.int64)
        for row in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            y = values[row]
            sat = saturated[row]
            finite = _all_finite(y)
            tau = tilt[row] if has_tilt else _peak_tilt(y, sat, incidence)
            sep_tilt[row] = tau
            s = _lookup(tau, incidence, taus, lits, coss, n_lits, state)
            lit, cos_i, n_lit = lits[s], coss[s], n_lits[s]
            n_free = _count_free(lit, sat)
            status, rd = _OK, np.nan
            if not finite:
                status = _INVALID
            elif n_lit == 0:
                status = _NO_LIT
            elif n_free == 0:
                status = _ALL_SATURATED
            lo, hi, first_sat, last_sat = 0, J, 0, J
            if status == _OK:
                first_sat, last_sat = _log_ratios(y, sat, lit, cos_i, ratio)
                status, rd, log_se, k, lo, hi = _separate(y, sat, lit, cos_i, n_lit, current, ratio, removed, keep,
                                                          threshold, specular_threshold, tol, max_iter)
                iterations[row] = k
                log_se_out[row] = log_se
            else:
                for j in range(J):
                    removed[j] = False
            sep_status[row] = status
            rd_out[row] = rd
            if math.isnan(rd) or lo >= hi:
                lo, hi = 0, J
            s_status, rs, sigma, tau_s, sd_rs, sd_sigma = _specular(
                y, sat, incidence, cos_i, rd, removed, noise[row], tilt[row], has_tilt, floor, has_floor, es, keep,
                usable, current, lo, hi, first_sat, last_sat)
            if s_status < 0:
                s_status, rs, sigma, tau_s, sd_rs, sd_sigma = _specular(
                    y, sat, incidence, cos_i, rd, removed, noise[row], tilt[row], has_tilt, floor, has_floor, es,
                    keep, usable, current, 0, J, first_sat, last_sat)
            spec_status[row], rs_out[row], sigma_out[row], spec_tilt[row] = s_status, rs, sigma, tau_s
            rs_sd[row], sigma_sd[row] = sd_rs, sd_sigma
            if not math.isnan(rd):
                rmse[row] = _rmse(y, sat, incidence, lit, cos_i, rd, rs, sigma, tau_s)
    return (rd_out, log_se_out, iterations, sep_status, sep_tilt, rs_out, sigma_out, spec_status, spec_tilt, rs_sd,
            sigma_sd, rmse)
