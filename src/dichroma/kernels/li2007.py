"""The li2007 estimate of every curve in one compiled pass: the separation
(SPEC §4), the specular fit with F = 1 (SPEC §5) and the model's RMSE.

:func:`dichroma.separation.separate_curves` followed by
:func:`dichroma.specular.fit_specular_curves` is the readable NumPy reference;
this kernel computes the same numbers (to 1e-12 relative, tested) at a small
fraction of the cost. What makes it fast, measured with a profile on 241-sample
curves:

- curves go to the threads in chunks, each with its own working arrays, so no
  curve allocates; the chunks borrow those arrays and the input
  (:func:`dichroma.vecmath.borrowed`), so that no call counts references to
  them (an atomic operation, on memory the threads share for the input);
- light positions increase, so the lit samples of a tilt τ are one range
  ``l0 ≤ j < l1`` and no loop tests a mask for them. That range, ``cos θi``,
  ``log cos θi`` and the half angles depend on the curve only through τ; each
  chunk keeps them for the last few τ it has met (neighbouring pixels share
  their peak, hence their τ);
- ``log E' − log cos θi`` is taken once per sample that can be a candidate
  (unsaturated, positive); samples a run replaces by ``Rd·cos θi`` get
  ``log Rd`` itself, what that log would return to rounding;
- each iteration of the separation is a few passes that vectorise: the
  maximum (as integer order keys) and the first sample at it, the
  candidates' sums, and the run. The mean threshold is not summed again: an
  iteration changes the curve only on the run it replaces, so the sum is
  updated by that change. The running sum differs from NumPy's pairwise sum
  by rounding only; where a candidate lies within a bound of that rounding
  of the threshold, the threshold is summed again exactly as NumPy does,
  which decides curves sitting on it (flat ones) as the reference does;
- the estimate falls from one iteration to the next, so each run mostly
  re-replaces the one before: that interval is checked in one pass and only
  the samples beyond it are walked;
- the specular fit visits only the span of the removed samples, where that
  decides the same (checked per curve; else it runs on the whole curve);
- loops over part of a curve index it with an unsigned copy ``u`` of ``j``:
  Numba tests a signed index for being negative (Python's wraparound) and that
  test keeps the loop from vectorising — it made such loops five times slower.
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
_TINY = 2.2250738585072014e-308
_EPS = 2.220446049250313e-16

#: Curves per task of the parallel loop.
CHUNK = 256
#: Tilts whose geometry a chunk keeps.
GEOMETRIES = 8
#: Runs of a separation kept before they are marked as removed (any ``max_iter`` works).
RUNS = 32


# --------------------------------------------------------------------------- geometry of a tilt


@njit(**_JIT)
def _geometry(tau, incidence, cos_i, log_cos, alpha):
    """``cos θi`` (0 where unlit), ``log cos θi`` and the half angle ``α`` for tilt
    ``tau``; returns the lit range ``(l0, l1)`` (light positions increase, so it is one range)."""
    J = incidence.size
    l0, l1 = J, 0
    for j in range(J):
        theta = incidence[j] - tau
        lit = abs(theta) < 90.0
        cos_i[j] = math.cos(math.radians(theta)) if lit else 0.0
        alpha[j] = incidence[j] / 2.0 - tau
        l0 = min(l0, j if lit else J)
        l1 = max(l1, j + 1 if lit else 0)
    for j in range(J):
        log_cos[j] = vecmath.log(cos_i[j]) if cos_i[j] >= _TINY else 0.0
    if l0 >= l1:
        return 0, 0
    return l0, l1


@njit(**_JIT)
def _lookup(tau, incidence, taus, ranges, coss, log_coss, alphas, state):
    """Slot of the kept geometry for ``tau``, computing it into the next slot on a miss."""
    for s in range(taus.size):
        if taus[s] == tau:
            return s
    s = state[0]
    state[0] = (s + 1) % taus.size
    taus[s] = tau
    ranges[s, 0], ranges[s, 1] = _geometry(tau, incidence, coss[s], log_coss[s], alphas[s])
    return s


@njit(**_JIT)
def _lit_range(incidence, tau):
    """``(m0, m1)``: the samples with ``|θL − τ| < 90°``."""
    J = incidence.size
    m0, m1 = J, 0
    for j in range(J):
        lit = abs(incidence[j] - tau) < 90.0
        m0 = min(m0, j if lit else J)
        m1 = max(m1, j + 1 if lit else 0)
    return (0, 0) if m0 >= m1 else (m0, m1)


@njit(**_JIT)
def _finite_top_key(y):
    """The order key of the largest finite value of ``y`` (``_LOWEST`` if none)."""
    top = _LOWEST
    for j in range(y.size):
        v = y[j]
        top = max(top, vecmath.order_key(v) if abs(v) < np.inf else _LOWEST)
    return top


@njit(**_JIT)
def _peak_tilt(y, sat, incidence):
    """τ from the peak of E (SPEC §1): half the centre of the run of the first maximum
    (the saturated run if that sample is flagged, else the run of equal maxima).
    Non-finite values count as −inf; with no finite value the peak is sample 0."""
    J = y.size
    key = _finite_top_key(y)
    first, top = 0, -np.inf
    if key != _LOWEST:
        top = vecmath.from_order_key(key)
        first = _first_at(y, top, 0, J)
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


# --------------------------------------------------------------------------- separation (SPEC §4)


# Each of the loops below writes one array: with more, LLVM's checks that the arrays do not
# overlap exceed its limit and the loop is left scalar.


@njit(**_JIT)
def _lit_copy(y, sat, l0, l1, current):
    """``current`` = E on the lit samples, 0 elsewhere; returns whether all of E is
    finite, and the first and last flagged index (J and −1 if none)."""
    J = y.size
    bad = 0
    first_sat, last_sat = J, -1
    for j in range(J):
        v = y[j]
        current[j] = v if (j >= l0) & (j < l1) else 0.0
        bad += 0 if math.isfinite(v) else 1
        first_sat = min(first_sat, j if sat[j] else J)
        last_sat = max(last_sat, j if sat[j] else -1)
    return bad == 0, first_sat, last_sat


@njit(**_JIT)
def _candidate_values(y, sat, l0, l1, cand):
    """``cand`` on the lit samples: E where it can be a candidate (unsaturated,
    positive), +inf where not. Nothing reads it outside the lit range."""
    for j in range(l0, l1):
        u = np.uint64(j)
        cand[u] = y[u] if (y[u] > 0) & ~sat[u] else np.inf


@njit(**_SUMS)
def _log_ratios(y, sat, l0, l1, cos_i, log_cos, ratio):
    """``ratio`` on the lit samples: ``log E − log cos θi`` where E can be a
    candidate, 0 where not (nothing reads it outside the lit range); returns the
    lit unsaturated samples and Σ|E| over the lit ones."""
    n_free = 0
    odd = 0
    magnitude = 0.0
    for j in range(l0, l1):
        u = np.uint64(j)
        v = y[u]
        use = (v > 0) & ~sat[u]
        x = v if use else 1.0
        ratio[u] = vecmath.log(x) - log_cos[u] if use else 0.0
        n_free += 0 if sat[u] else 1
        # outside about [1e-290, 1e290] the ratio E/cos θi may leave the normal range
        odd += 1 if use & ((v < 1e-290) | (v > 1e290)) else 0
        magnitude += abs(v)
    if odd:  # there the reference's log(E / cos θi) is taken literally
        for j in range(l0, l1):
            u = np.uint64(j)
            v = y[u]
            if v > 0 and not sat[u] and (v < 1e-290 or v > 1e290):
                ratio[u] = math.log(v / cos_i[u])
    return n_free, magnitude


@njit(**_JIT)
def _top_key(current, l0, l1):
    """The order key of the maximum of ``current`` over ``l0 ≤ j < l1``."""
    top = _LOWEST
    for j in range(l0, l1):
        u = np.uint64(j)
        top = max(top, vecmath.order_key(current[u]))
    return top


@njit(**_JIT)
def _first_at(values, top, a, b):
    """The first sample of ``a ≤ j < b`` at ``top`` (``b`` if none)."""
    first = b
    for j in range(a, b):
        u = np.uint64(j)
        first = min(first, j if values[u] == top else b)
    return first


@njit(**_JIT)
def _peak(current, l0, l1):
    """The lit maximum and the index of the peak: the first lit sample at the
    maximum, or the middle of the plateau of equal maxima it starts."""
    top = vecmath.from_order_key(_top_key(current, l0, l1))
    first = _first_at(current, top, l0, l1)
    b = first + 1
    while b < l1 and current[b] == top:
        b += 1
    return top, (first + b - 1) // 2


@njit(cache=True, inline="always")
def _above(current, cos_i, estimate, specular_threshold, j):
    """Whether ``E' − Rd·cos θi`` exceeds the specular threshold at sample ``j``."""
    return current[j] - estimate * cos_i[j] > specular_threshold


@njit(**_JIT)
def _all_above(current, cos_i, estimate, specular_threshold, a, b):
    """Whether every sample ``a ≤ j < b`` is above the specular threshold."""
    below = 0
    for j in range(a, b):
        u = np.uint64(j)
        below += 0 if _above(current, cos_i, estimate, specular_threshold, u) else 1
    return below == 0


@njit(**_JIT)
def _specular_run(current, cos_i, estimate, specular_threshold, p, l0, l1, guess_a, guess_b):
    """``(a, b)``: the run ``a ≤ j < b`` around ``p`` where ``E' − Rd·cos θi`` exceeds the
    threshold (SPEC §4.3), empty if ``p`` does not.

    The estimate falls from one iteration to the next, so a run mostly holds
    the one before it, ``guess_a ≤ j < guess_b``: where that holds ``p`` and is
    above the threshold throughout (one pass that vectorises), only the samples
    beyond it are walked."""
    if not _above(current, cos_i, estimate, specular_threshold, p):
        return p, p
    a, b = p, p + 1
    if guess_a <= p and p < guess_b and _all_above(current, cos_i, estimate, specular_threshold, guess_a, guess_b):
        a, b = guess_a, guess_b
    while a > l0 and _above(current, cos_i, estimate, specular_threshold, a - 1):
        a -= 1
    while b < l1 and _above(current, cos_i, estimate, specular_threshold, b):
        b += 1
    return a, b


@njit(**_SUMS)
def _candidates(cand, ratio, level, margin, l0, l1):
    """Sum of the candidates' log ratios (samples with ``cand < level``), their
    number, and how many samples lie within ``margin`` of ``level``."""
    total = 0.0
    count = 0
    near = 0
    for j in range(l0, l1):
        u = np.uint64(j)
        c = cand[u]
        below = c < level
        total += ratio[u] if below else 0.0
        count += 1 if below else 0
        near += 1 if abs(c - level) <= margin else 0
    return total, count, near


@njit(**_JIT)
def _first_candidate(cand, level, l0, l1):
    """The first sample with ``cand < level`` (``l1`` if none)."""
    for j in range(l0, l1):
        u = np.uint64(j)
        if cand[u] < level:
            return j
    return l1


@njit(**_SUMS)
def _spread(cand, ratio, level, mean, l0, l1):
    """Sum of squared deviations of the candidates' log ratios from ``mean``."""
    total = 0.0
    for j in range(l0, l1):
        u = np.uint64(j)
        d = ratio[u] - mean
        total += d * d if cand[u] < level else 0.0
    return total


@njit(**_SUMS)
def _replace(current, cand, ratio, sat, cos_i, estimate, mean, a, b):
    """Samples ``a ≤ j < b`` become ``Rd·cos θi`` (their log ratio is then log Rd);
    returns the change of their sum and the sum of their new magnitudes."""
    change = 0.0
    magnitude = 0.0
    subnormal = 0
    for j in range(a, b):
        u = np.uint64(j)
        c = estimate * cos_i[u]
        change += c - current[u]
        magnitude += abs(c)
        subnormal += 1 if (c > 0) & (c < _TINY) else 0
        current[u] = c
        cand[u] = c if (c > 0) & ~sat[u] else np.inf
        ratio[u] = mean
    if subnormal:  # log(c / cos θi) is no longer log Rd to rounding
        for j in range(a, b):
            c = current[j]
            if c > 0 and c < _TINY:
                ratio[j] = math.log(c / cos_i[j])
    return change, magnitude


@njit(**_JIT)
def _separate(
    l0,
    l1,
    n_lit,
    cos_i,
    sat,
    current,
    cand,
    ratio,
    removed,
    runs,
    magnitude,
    threshold,
    specular_threshold,
    tol,
    max_iter,
):
    """Iterations of SPEC §4 on one curve with at least one lit, unsaturated
    sample, its ``current``, ``cand`` and ``ratio`` set up.

    Returns (status, Rd, SE of log Rd, iterations, first and last removed index + 1);
    ``removed`` then marks the samples any run replaced (``runs``, (RUNS, 2), is scratch)."""
    J = current.size
    n_runs = 0
    total_sum = vecmath.pairwise_sum(current) if threshold == 0 else 0.0  # exact on the measured curve
    running = False  # whether total_sum has been updated since
    previous = np.nan
    lo, hi = J, 0
    done, estimate, log_se, k = False, np.nan, np.nan, 0
    lit_count = max(n_lit, 1)
    for k in range(1, max_iter + 1):
        # 1. threshold and the Lambertian fit in the log domain
        top, p = _peak(current, l0, l1)
        margin = -1.0
        if threshold == 0:
            level = total_sum / lit_count
            if running:  # a bound of the running sum's rounding, as an error of the mean
                margin = 4.0 * (2 * k + 1) * (J + 2) * _EPS * magnitude / lit_count + 4.0 * _EPS * abs(level)
        else:
            level = 0.5 * top if threshold == 1 else top
        total, count, near = _candidates(cand, ratio, level, margin, l0, l1)
        if threshold == 0 and (near or not math.isfinite(margin) or not math.isfinite(level)):
            # a candidate within rounding of the threshold: sum it as NumPy does
            level = vecmath.pairwise_sum(current) / lit_count
            total, count, near = _candidates(cand, ratio, level, -1.0, l0, l1)
        if count == 0:
            _mark(removed, runs, n_runs)
            return _NO_DIFFUSE, np.nan, np.nan, k, lo, hi
        mean = total / count
        if count == 1:  # Rd·cos θi is that sample to rounding: take log(E'/cos θi) as the reference does
            # (the C library's log and exp still differ from NumPy's in the last bit on a few % of values)
            j = _first_candidate(cand, level, l0, l1)
            mean = math.log(current[j] / cos_i[j])
        estimate = math.exp(mean)
        done = k >= 2 and abs(estimate - previous) <= tol * estimate
        last = done or k == max_iter
        log_se = np.nan
        if last and count > 1:  # the spread of this iteration's candidates, before the run changes them
            spread = _spread(cand, ratio, level, mean, l0, l1)
            log_se = math.sqrt(spread / max(count - 1, 1) / max(count, 1))
        # 2.–4. the run around the peak where E' − Rd·cos θi exceeds the threshold, replaced by Rd·cos θi
        guess_a, guess_b = (runs[n_runs - 1, 0], runs[n_runs - 1, 1]) if n_runs else (p, p)
        a, b = _specular_run(current, cos_i, estimate, specular_threshold, p, l0, l1, guess_a, guess_b)
        if b > a:
            change, added = _replace(current, cand, ratio, sat, cos_i, estimate, mean, a, b)
            if n_runs == runs.shape[0]:  # full: mark them, keep the last as the next guess
                _mark(removed, runs, n_runs)
                runs[0, 0], runs[0, 1] = runs[n_runs - 1, 0], runs[n_runs - 1, 1]
                n_runs = 1
            runs[n_runs, 0], runs[n_runs, 1] = a, b
            n_runs += 1
            total_sum += change
            magnitude += added
            running = True
            lo, hi = min(lo, a), max(hi, b)
        if last:
            break
        previous = estimate
    _mark(removed, runs, n_runs)
    return (_OK if done else _NOT_CONVERGED), estimate, log_se, k, lo, hi


@njit(**_JIT)
def _mark(removed, runs, n_runs):
    """``removed`` over the runs replaced."""
    for r in range(n_runs):
        for j in range(runs[r, 0], runs[r, 1]):
            removed[np.uint64(j)] = True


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
):
    """SPEC §5 with F = 1 on ``Es = E − Rd·cos θi`` (on the removed samples; 0 elsewhere).

    With ``has_tilt``, ``alpha`` and ``(l0, l1)`` are the half angles and the
    lit range of ``tilt`` (else ``alpha`` is scratch). Only samples
    ``lo ≤ j < hi`` are visited: outside them ``Es = 0``, which decides nothing
    when the lobe's top stands above the noise, no sample outside is flagged
    and a lit sample inside is positive. Where that fails,
    the function says so (status −1) and is called again on the whole curve.
    Returns (status, Rs, σ, τ of the fit, SD of Rs, SD of σ)."""
    J = y.size
    whole = lo == 0 and hi == J
    bad, top_key = _specular_values(y, cos_i, rd, removed, es, lo, hi)
    if bad:
        if not whole:
            return -1, np.nan, np.nan, np.nan, np.nan, np.nan
        for j in range(J):
            es[j] = 0.0
        top_key = vecmath.order_key(0.0)
    top = vecmath.from_order_key(top_key)
    if not whole and not (top - noise > 0 and top > 0 and first_sat >= lo and last_sat < hi):
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan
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
        return -1, np.nan, np.nan, np.nan, np.nan, np.nan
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
        return status, np.nan, np.nan, tau_s, np.nan, np.nan
    # the line fit of log Es + log cos θr on α² (curves.line_fit)
    log_cos_r = math.log(math.cos(math.radians(tau_s)))
    count, sx, sy, odd = _line_sums(es, usable, alpha, log_cos_r, logs, a, b)
    if count < 3:
        return _TOO_FEW, np.nan, np.nan, tau_s, np.nan, np.nan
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
        return _TOO_FEW, np.nan, np.nan, tau_s, np.nan, np.nan
    b1 = sxy / sxx
    b0 = y_mean - b1 * x_mean
    if not b1 < 0:
        return _NONNEGATIVE, np.nan, np.nan, tau_s, np.nan, np.nan
    ssd = _line_ssd(logs, usable, alpha, x_mean, y_mean, b1, a, b)
    rs = math.exp(b0)
    sigma = math.sqrt(-1.0 / b1)
    s2 = ssd / (count - 2)
    rs_sd = rs * math.sqrt(s2 * (1.0 / count + x_mean * x_mean / sxx))
    sigma_sd = 0.5 * sigma**3 * math.sqrt(s2 / sxx)
    return _OK, rs, sigma, tau_s, rs_sd, sigma_sd


# --------------------------------------------------------------------------- the model's RMSE


@njit(**_SUMS)
def _rmse(y, sat, incidence, l0, l1, cos_i, rd, rs, sigma, tau_s):
    """RMS residual of the li2007 model over the lit, unsaturated samples (:func:`dichroma.fitting.model_rmse`)."""
    lobe = not math.isnan(rs)
    gain = rs / math.cos(math.radians(-tau_s)) if lobe else 0.0
    inv_sigma = 1.0 / sigma if lobe else 0.0
    total = 0.0
    count = 0
    for j in range(l0, l1):
        u = np.uint64(j)
        ratio = (incidence[u] / 2.0 - tau_s) * inv_sigma
        shine = gain * vecmath.exp(-(ratio * ratio)) if abs(incidence[u] - tau_s) < 90.0 else 0.0
        r = y[u] - (rd * cos_i[u] + shine)
        use = ~sat[u]
        total += r * r if use else 0.0
        count += 1 if use else 0
    return math.sqrt(total / count) if count > 0 else np.nan


# --------------------------------------------------------------------------- all curves


@njit(**_JIT)
def _separate_curve(
    y,
    sat,
    tau,
    incidence,
    current,
    cand,
    ratio,
    removed,
    runs,
    cache,
    ranges,
    state,
    threshold,
    specular_threshold,
    tol,
    max_iter,
):
    """SPEC §4 on one curve: its statuses before the iteration, then the iteration.

    ``current``, ``cand`` and ``ratio`` are scratch rows; ``cache`` the kept
    geometries (tilts; rows cos θi, log cos θi, α per slot). Returns (status,
    Rd, SE of log Rd, iterations, span of the removed samples, geometry slot,
    first and last flagged index)."""
    J = y.size
    s = _lookup(tau, incidence, cache[0], ranges, cache[1], cache[2], cache[3], state)
    l0, l1, cos_i = ranges[s, 0], ranges[s, 1], cache[1][s]
    finite, first_sat, last_sat = _lit_copy(y, sat, l0, l1, current)
    _candidate_values(y, sat, l0, l1, cand)
    n_free, magnitude = _log_ratios(y, sat, l0, l1, cos_i, cache[2][s], ratio)
    status, rd, log_se, k, lo, hi = _OK, np.nan, np.nan, 0, 0, J
    if not finite:
        status = _INVALID
    elif l1 == l0:
        status = _NO_LIT
    elif n_free == 0:
        status = _ALL_SATURATED
    else:
        status, rd, log_se, k, lo, hi = _separate(
            l0,
            l1,
            l1 - l0,
            cos_i,
            sat,
            current,
            cand,
            ratio,
            removed,
            runs,
            magnitude,
            threshold,
            specular_threshold,
            tol,
            max_iter,
        )
    if math.isnan(rd) or lo >= hi:
        lo, hi = 0, J
    return status, rd, log_se, k, lo, hi, s, first_sat, last_sat


@njit(**_JIT)
def _scratch(J):
    """A chunk's working memory, in three arrays: float64 (rows current, cand,
    ratio, es and the fit's α; then the kept geometries' tilts, and their
    cos θi, log cos θi and α), bool (rows removed, keep and usable) and int64
    (the runs, the geometries' lit ranges and the next slot)."""
    floats = np.zeros((5 + 3 * GEOMETRIES) * J + GEOMETRIES)
    floats[5 * J : 5 * J + GEOMETRIES] = np.nan
    return floats, np.zeros(3 * J, np.bool_), np.zeros(2 * RUNS + 2 * GEOMETRIES + 1, np.int64)


@njit(**_JIT)
def _views(floats, bools, ints, J):
    """The rows of :func:`_scratch`, borrowed (:func:`dichroma.vecmath.borrowed`): the
    chunk holds its arrays until its last curve is done."""
    f, b, i = vecmath.borrowed(floats), vecmath.borrowed(bools), vecmath.borrowed(ints)
    g = 5 * J + GEOMETRIES
    size = GEOMETRIES * J
    geometry = (
        f[5 * J : g],
        f[g : g + size].reshape((GEOMETRIES, J)),
        f[g + size : g + 2 * size].reshape((GEOMETRIES, J)),
        f[g + 2 * size : g + 3 * size].reshape((GEOMETRIES, J)),
    )
    runs = i[: 2 * RUNS].reshape((RUNS, 2))
    ranges = i[2 * RUNS : 2 * RUNS + 2 * GEOMETRIES].reshape((GEOMETRIES, 2))
    state = i[2 * RUNS + 2 * GEOMETRIES :]
    return (
        f[:J],
        f[J : 2 * J],
        f[2 * J : 3 * J],
        f[3 * J : 4 * J],
        f[4 * J : 5 * J],
        b[:J],
        b[J : 2 * J],
        b[2 * J :],
        runs,
        geometry,
        ranges,
        state,
    )


@njit(**_JIT)
def _hold(floats, bools, ints):
    """Nothing: called after a chunk's last curve, it keeps the chunk's arrays alive until then."""
    return floats.size + bools.size + ints.size


@njit(**_JIT)
def _clear(removed, lo, hi):
    """The next curve starts with nothing removed."""
    for j in range(lo, hi):
        removed[np.uint64(j)] = False


@njit(parallel=True, **_JIT)
def start_threads():
    """A parallel loop that does nothing, so that Numba chooses its threading layer."""
    total = 0
    for i in prange(2):
        total += i
    return total


@njit(parallel=True, **_JIT)
def separate_all(values, saturated, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter):
    """The separation of every curve ``(N, J)``, as
    :func:`dichroma.separation.separate_curves` returns it: Rd, SE of log Rd,
    iterations, status, tilt, and the specular component ``E − Rd·cos θi`` on
    the removed samples (0 elsewhere; all of it where Rd is NaN)."""
    n, J = values.shape
    rd_out = np.full(n, np.nan)
    log_se_out = np.full(n, np.nan)
    iterations = np.zeros(n, np.int32)
    status_out = np.zeros(n, np.int8)
    tilt_out = np.zeros(n)
    specular = np.zeros((n, J))
    values, saturated, incidence = vecmath.borrowed(values), vecmath.borrowed(saturated), vecmath.borrowed(incidence)
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        floats, bools, ints = _scratch(J)
        current, cand, ratio, _, _, removed, _, _, runs, cache, ranges, state = _views(floats, bools, ints, J)
        for row in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            y, sat = values[row], saturated[row]
            tau = tilt[row] if has_tilt else _peak_tilt(y, sat, incidence)
            status, rd, log_se, k, lo, hi, s, _, _ = _separate_curve(
                y,
                sat,
                tau,
                incidence,
                current,
                cand,
                ratio,
                removed,
                runs,
                cache,
                ranges,
                state,
                threshold,
                specular_threshold,
                tol,
                max_iter,
            )
            rd_out[row], log_se_out[row], iterations[row], status_out[row], tilt_out[row] = rd, log_se, k, status, tau
            cos_i = cache[1][s]
            every = math.isnan(rd)
            for j in range(J):
                specular[row, j] = y[j] - rd * cos_i[j] if every or removed[j] else 0.0
            _clear(removed, lo, hi)
        _hold(floats, bools, ints)
    return rd_out, log_se_out, iterations, status_out, tilt_out, specular


@njit(parallel=True, **_JIT)
def li2007_curves(
    values, saturated, noise, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter, floor, has_floor
):
    """li2007 separation + F = 1 lobe fit + RMSE of every curve ``(N, J)``.

    ``incidence`` must increase strictly. ``threshold`` is 0 (mean), 1 (half)
    or 2 (max); ``tilt`` (N,) is used where ``has_tilt``. Returns per curve: Rd,
    SE of log Rd, iterations, separation status, the separation's tilt, Rs, σ,
    the specular status, the specular fit's tilt, SD of Rs, SD of σ, and the
    RMSE of the model.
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
    values, saturated, incidence = vecmath.borrowed(values), vecmath.borrowed(saturated), vecmath.borrowed(incidence)
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        floats, bools, ints = _scratch(J)
        current, cand, ratio, es, alpha_s, removed, keep, usable, runs, cache, ranges, state = _views(
            floats, bools, ints, J
        )
        for row in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            y, sat = values[row], saturated[row]
            tau = tilt[row] if has_tilt else _peak_tilt(y, sat, incidence)
            status, rd, log_se, k, lo, hi, s, first_sat, last_sat = _separate_curve(
                y,
                sat,
                tau,
                incidence,
                current,
                cand,
                ratio,
                removed,
                runs,
                cache,
                ranges,
                state,
                threshold,
                specular_threshold,
                tol,
                max_iter,
            )
            sep_tilt[row], sep_status[row], rd_out[row], iterations[row], log_se_out[row] = tau, status, rd, k, log_se
            l0, l1, cos_i = ranges[s, 0], ranges[s, 1], cache[1][s]
            alpha = cache[3][s] if has_tilt else alpha_s
            logs = current  # the separation's current curve is no longer needed
            s_status, rs, sigma, tau_s, sd_rs, sd_sigma = _specular(
                y,
                sat,
                incidence,
                cos_i,
                alpha,
                l0,
                l1,
                rd,
                removed,
                noise[row],
                tilt[row],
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
            )
            if s_status < 0:
                s_status, rs, sigma, tau_s, sd_rs, sd_sigma = _specular(
                    y,
                    sat,
                    incidence,
                    cos_i,
                    alpha,
                    l0,
                    l1,
                    rd,
                    removed,
                    noise[row],
                    tilt[row],
                    has_tilt,
                    floor,
                    has_floor,
                    es,
                    keep,
                    usable,
                    logs,
                    0,
                    J,
                    first_sat,
                    last_sat,
                )
            spec_status[row], rs_out[row], sigma_out[row], spec_tilt[row] = s_status, rs, sigma, tau_s
            rs_sd[row], sigma_sd[row] = sd_rs, sd_sigma
            if not math.isnan(rd):
                rmse[row] = _rmse(y, sat, incidence, l0, l1, cos_i, rd, rs, sigma, tau_s)
            _clear(removed, lo, hi)
        _hold(floats, bools, ints)
    return (
        rd_out,
        log_se_out,
        iterations,
        sep_status,
        sep_tilt,
        rs_out,
        sigma_out,
        spec_status,
        spec_tilt,
        rs_sd,
        sigma_sd,
        rmse,
    )
