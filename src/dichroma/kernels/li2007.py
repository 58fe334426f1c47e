"""The li2007 estimate of every curve, in parallel chunks: the separation
(:mod:`dichroma.kernels.separation`), the F = 1 specular fit and the model's RMSE
(:mod:`dichroma.kernels.specular`), fused per curve or each alone. The NumPy
references are :mod:`dichroma.li2007.separation` and :mod:`dichroma.li2007.specular`;
:mod:`dichroma.li2007.pipeline` chooses between them. The profile behind the kernels'
shape is in ``docs/scaling.md`` ("The li2007 kernels").
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from . import vecmath
from .separation import _JIT, GEOMETRIES, RUNS, _lookup, _peak_tilt, _separate_curve
from .specular import _rmse, _specular_fit

#: Curves per task of the parallel loop.
CHUNK = 256


# --------------------------------------------------------------------------- all curves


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
    """The rows of :func:`_scratch`, borrowed (:func:`dichroma.kernels.vecmath.borrowed`): the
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
def separate_all(
    values, saturated, tilt, has_tilt, incidence, threshold, specular_threshold, tol, max_iter, diffuse, specular
):
    """The separation of every curve ``(N, J)``, as
    :func:`dichroma.li2007.separation.separate_curves` returns it: Rd, SE of log Rd,
    iterations, status and tilt, returned, and into ``diffuse`` and ``specular``
    (float64 ``(N, J)``, every element written) the diffuse component ``Rd·cos θi``
    (NaN where Rd is) and the specular component ``E − Rd·cos θi`` on the removed
    samples (0 elsewhere; all of it where Rd is NaN).

    The caller allocates the two outputs: NumPy asks for huge pages for large arrays,
    which makes writing them the first time cheaper (a tenth of the separation's time
    on 40,000 curves)."""
    n, J = values.shape
    rd_out = np.full(n, np.nan)
    log_se_out = np.full(n, np.nan)
    iterations = np.zeros(n, np.int32)
    status_out = np.zeros(n, np.int8)
    tilt_out = np.zeros(n)
    values, saturated, incidence = vecmath.borrowed(values), vecmath.borrowed(saturated), vecmath.borrowed(incidence)
    diffuse_rows, specular_rows = vecmath.borrowed(diffuse), vecmath.borrowed(specular)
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
            _components(y, rd, cache[1][s], removed, diffuse_rows[row], specular_rows[row])
            _clear(removed, lo, hi)
        _hold(floats, bools, ints)
    return rd_out, log_se_out, iterations, status_out, tilt_out


@njit(**_JIT)
def _components(y, rd, cos_i, removed, diffuse, specular):
    """``Ed = Rd·cos θi`` and ``Es = E − Ed`` on the removed samples (0 elsewhere; all of
    it where Rd is NaN) of one curve, into its output rows."""
    every = math.isnan(rd)
    for j in range(y.size):
        u = np.uint64(j)
        ed = rd * cos_i[u]
        diffuse[u] = ed
        specular[u] = y[u] - ed if every | removed[u] else 0.0


@njit(**_JIT)
def _lobe_row(es, usable, a, b, values, weight):
    """One curve's lobe into its rows of ``lobe_values`` and ``lobe_weight``: the usable
    samples of the run ``a ≤ j < b`` (the scratch arrays hold nothing valid elsewhere)."""
    for j in range(values.size):
        use = (j >= a) & (j < b) and usable[j]
        weight[j] = use
        values[j] = es[j] if use else 1.0


@njit(**_JIT)
def _nonzero_span(y, sat):
    """``(lo, hi, first, last)``: the span ``lo ≤ j < hi`` outside of which ``y`` is 0 (NaN
    counts as not 0; the whole curve where all of it is 0), and the first and last
    flagged index (J and −1 if none)."""
    J = y.size
    lo, hi = J, 0
    first_sat, last_sat = J, -1
    for j in range(J):
        nonzero = y[j] != 0.0
        lo = min(lo, j if nonzero else J)
        hi = max(hi, j + 1 if nonzero else 0)
        first_sat = min(first_sat, j if sat[j] else J)
        last_sat = max(last_sat, j if sat[j] else -1)
    if lo >= hi:
        return 0, J, first_sat, last_sat
    return lo, hi, first_sat, last_sat


@njit(parallel=True, **_JIT)
def specular_all(values, saturated, noise, tilt, has_tilt, incidence, floor, has_floor):
    """SPEC §5 with F = 1 on given specular components ``(N, J)``, as
    :func:`dichroma.li2007.specular.fit_specular_curves` fits them: per curve the
    status, Rs, σ, the tilt of the fit, and the SDs of Rs and σ.

    The input is the specular component itself: :func:`_specular` sees it as
    ``E − Rd·cos θi`` with ``Rd = 0`` and every sample removed."""
    n, J = values.shape
    status_out = np.zeros(n, np.int8)
    rs_out = np.full(n, np.nan)
    sigma_out = np.full(n, np.nan)
    tilt_out = np.zeros(n)
    rs_sd = np.full(n, np.nan)
    sigma_sd = np.full(n, np.nan)
    values, saturated, incidence = vecmath.borrowed(values), vecmath.borrowed(saturated), vecmath.borrowed(incidence)
    for chunk in prange((n + CHUNK - 1) // CHUNK):
        floats, bools, ints = _scratch(J)
        logs, no_cos, _, es, alpha_s, removed, keep, usable, _, cache, ranges, state = _views(floats, bools, ints, J)
        for j in range(J):
            removed[j] = True
            no_cos[j] = 0.0
        for row in range(chunk * CHUNK, min(n, (chunk + 1) * CHUNK)):
            y, sat = values[row], saturated[row]
            l0, l1, alpha = 0, 0, alpha_s
            if has_tilt:
                s = _lookup(tilt[row], incidence, cache[0], ranges, cache[1], cache[2], cache[3], state)
                l0, l1, alpha = ranges[s, 0], ranges[s, 1], cache[3][s]
            lo, hi, first_sat, last_sat = _nonzero_span(y, sat)
            # the span of the non-zero samples (a separated component is 0 elsewhere), as li2007_curves
            # does with the removed samples
            s_status, rs, sigma, tau_s, sd_rs, sd_sigma, _, _ = _specular_fit(
                y,
                sat,
                incidence,
                no_cos,
                alpha,
                l0,
                l1,
                0.0,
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
                True,
            )
            status_out[row], rs_out[row], sigma_out[row], tilt_out[row] = s_status, rs, sigma, tau_s
            rs_sd[row], sigma_sd[row] = sd_rs, sd_sigma
        _hold(floats, bools, ints)
    return status_out, rs_out, sigma_out, tilt_out, rs_sd, sigma_sd


@njit(parallel=True, **_JIT)
def li2007_curves(
    values,
    saturated,
    noise,
    tilt,
    has_tilt,
    incidence,
    threshold,
    specular_threshold,
    tol,
    max_iter,
    floor,
    has_floor,
    lobe_values,
    lobe_weight,
):
    """li2007 separation + F = 1 lobe fit + RMSE of every curve ``(N, J)``.

    ``incidence`` must increase strictly. ``threshold`` is 0 (mean), 1 (half)
    or 2 (max); ``tilt`` (N,) is used where ``has_tilt``. Returns per curve: Rd,
    SE of log Rd, iterations, separation status, the separation's tilt, Rs, σ,
    the specular status, the specular fit's tilt, SD of Rs, SD of σ, and the
    RMSE of the model.

    ``lobe_values`` (float64) and ``lobe_weight`` (bool) are ``(N, J)`` to receive each
    curve's lobe as :func:`dichroma.li2007.specular.select_lobe` chooses it (its samples
    ``Es`` and the mask; 1 where the mask is False, so that the log of the row is 0
    there), for the fits with a Fresnel term (:mod:`dichroma.kernels.fresnel`), which
    fit the lobes and compute the RMSE themselves: the F = 1 fit and the RMSE are then
    skipped (their outputs NaN, the specular status OK where a lobe was chosen).
    ``(0, J)`` to skip that.
    """
    n, J = values.shape
    lobes = lobe_values.shape[0] == n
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
        no_fresnel = np.ones(J)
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
            s_status, rs, sigma, tau_s, sd_rs, sd_sigma, a, b = _specular_fit(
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
                not lobes,
            )
            spec_status[row], rs_out[row], sigma_out[row], spec_tilt[row] = s_status, rs, sigma, tau_s
            rs_sd[row], sigma_sd[row] = sd_rs, sd_sigma
            if not (lobes or math.isnan(rd)):
                rmse[row] = _rmse(y, sat, incidence, l0, l1, cos_i, rd, rs, sigma, tau_s, no_fresnel)
            if lobes:
                _lobe_row(es, usable, a, b, lobe_values[row], lobe_weight[row])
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
