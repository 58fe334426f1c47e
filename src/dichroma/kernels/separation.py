"""The separation of SPEC §4 in compiled code, one curve at a time: the twin of
:func:`dichroma.li2007.separation.separate_curves` (to 1e-12 relative, tested). The
geometry of a tilt is kept per chunk of curves; why each pass is written as it is,
and what it costs, is in ``docs/scaling.md`` ("The li2007 kernels").
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from numba import njit

from ..status import FitStatus
from . import vecmath

_OK = int(FitStatus.OK)
_ALL_SATURATED = int(FitStatus.ALL_SATURATED)
_NO_DIFFUSE = int(FitStatus.NO_DIFFUSE)
_NOT_CONVERGED = int(FitStatus.NOT_CONVERGED)
_NO_SPECULAR = int(FitStatus.NO_SPECULAR)
_TOO_FEW = int(FitStatus.TOO_FEW_SAMPLES)
_NONNEGATIVE = int(FitStatus.NONNEGATIVE_SLOPE)
_INVALID = int(FitStatus.INVALID_INPUT)
_NO_LIT = int(FitStatus.NO_LIT_SAMPLES)

_JIT: dict[str, Any] = dict(cache=True, error_model="numpy")
# loops that sum: reassociating lets them vectorise (the order of a sum changes it by rounding only)
_SUMS: dict[str, Any] = dict(_JIT, fastmath={"reassoc"})
_LOWEST = np.iinfo(np.int64).min
_TINY = 2.2250738585072014e-308
_EPS = 2.220446049250313e-16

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
