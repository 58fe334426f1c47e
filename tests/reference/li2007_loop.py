"""Deliberately simple, loop-based reference implementation of Li (2007) as
restated in SPEC.md sections 0, 1, 2, 4, 5 and 6.

One curve at a time, plain Python + numpy, explicit loops where that makes a
rule obvious.  Angles are in degrees at the interface and converted to radians
internally.  Nothing here imports ``dichroma``: this file exists to cross-check
the vectorised implementation, so it is written from the specification only.

Reading choices where SPEC is not explicit are marked "READING:" below.
"""

import math

import numpy as np

__all__ = [
    "fresnel",
    "separate_curve",
    "fit_specular_curve",
    "estimate_n_curve",
    "N_GRID",
]

# SPEC section 6: n = 1.3 .. 2.0 in steps of 0.001 (701 values).
N_GRID = np.round(1.3 + 0.001 * np.arange(701), 3)


# ----------------------------------------------------------------------------
# small helpers
# ----------------------------------------------------------------------------


def _as_1d_float(a, name):
    arr = np.asarray(a, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D curve, got shape {arr.shape}")
    return arr


def _as_mask(saturated, J):
    if saturated is None:
        return np.zeros(J, dtype=bool)
    m = np.asarray(saturated, dtype=bool)
    if m.shape != (J,):
        raise ValueError(f"saturated must have shape ({J},), got {m.shape}")
    return m


def _lit_mask(theta_i_deg):
    """SPEC section 1: lit iff cos(theta_i) > 0 and |theta_i| != 90.

    Any |theta_i| >= 90 is treated as unlit (cos(90 deg) is 6e-17 in floating
    point, not 0)."""
    J = len(theta_i_deg)
    lit = np.zeros(J, dtype=bool)
    for j in range(J):
        th = float(theta_i_deg[j])
        lit[j] = (abs(th) < 90.0) and (math.cos(math.radians(th)) > 0.0)
    return lit


def _peak_index(values, lit):
    """Argmax of `values` over lit samples; on an exact-maximum plateau, the
    middle (a + b) // 2 of the contiguous run of lit maximal samples that holds
    the FIRST argmax.  Returns None if there is no lit sample.

    READING: the plateau run, like every run, is contiguous in sample index j
    and made of lit samples only (an unlit sample breaks it)."""
    J = len(values)
    first = None
    for j in range(J):
        if not lit[j]:
            continue
        if first is None or values[j] > values[first]:
            first = j
    if first is None:
        return None
    vmax = values[first]
    a = first
    while a - 1 >= 0 and lit[a - 1] and values[a - 1] == vmax:
        a -= 1  # never happens for the first argmax; kept for clarity
    b = first
    while b + 1 < J and lit[b + 1] and values[b + 1] == vmax:
        b += 1
    return (a + b) // 2


def _run_around(index, mask):
    """Indices of the maximal contiguous run of True samples of `mask` that
    contains `index`; empty list when mask[index] is False."""
    if index is None or not mask[index]:
        return []
    J = len(mask)
    a = index
    while a - 1 >= 0 and mask[a - 1]:
        a -= 1
    b = index
    while b + 1 < J and mask[b + 1]:
        b += 1
    return list(range(a, b + 1))


# ----------------------------------------------------------------------------
# SPEC section 2: Fresnel reflectance, Eq. 2.8 (real dielectric index)
# ----------------------------------------------------------------------------


def fresnel(n, theta_deg):
    """Unpolarised Fresnel reflectance, Eq. 2.8, real index n (a = 0).

        c = cos(theta), g = sqrt(n^2 + c^2 - 1)
        F = 1/2 (g - c)^2/(g + c)^2 [1 + (c(g + c) - 1)^2 / (c(g - c) + 1)^2]

    `n` scalar, `theta_deg` scalar or array (degrees).  Returns a float for a
    scalar angle, else an array of the same shape.
    """
    n = float(n)
    th = np.asarray(theta_deg, dtype=float)
    c = np.cos(np.radians(th))
    g = np.sqrt(n * n + c * c - 1.0)
    first = (g - c) ** 2 / (g + c) ** 2
    second = 1.0 + (c * (g + c) - 1.0) ** 2 / (c * (g - c) + 1.0) ** 2
    F = 0.5 * first * second
    if F.ndim == 0:
        return float(F)
    return F


# ----------------------------------------------------------------------------
# SPEC section 4: separation and diffuse reflectance
# ----------------------------------------------------------------------------


def _threshold(Ep, lit, rule):
    vals = [Ep[j] for j in range(len(Ep)) if lit[j]]
    if rule == "mean":
        return sum(vals) / len(vals)
    if rule == "half":
        return 0.5 * max(vals)
    if rule == "max":
        return max(vals)
    raise ValueError(f"unknown threshold rule {rule!r}")


def separate_curve(E, theta_L, *, threshold="mean", saturated=None, tilt=0.0, t=0.0, tol=1e-6, max_iter=100):
    """Separate one curve into diffuse and specular components (SPEC section 4).

    Returns a dict with keys Rd, diffuse, specular, iterations, converged, ok.
    On failure (no lit sample, or no diffuse candidate in some iteration):
    ok False, Rd nan, converged False, diffuse and specular all-nan arrays
    (READING: SPEC does not say what the components are on failure).
    """
    E = _as_1d_float(E, "E")
    theta_L = _as_1d_float(theta_L, "theta_L")
    J = len(E)
    if len(theta_L) != J:
        raise ValueError("E and theta_L must have the same length")
    if tilt is None:
        raise ValueError("tilt=None is not allowed here; pass 0 for the symmetric case")
    sat = _as_mask(saturated, J)
    if max_iter < 1:
        raise ValueError("max_iter must be >= 1")

    # geometry, SPEC section 1
    theta_i = theta_L - float(tilt)
    lit = _lit_mask(theta_i)
    cos_i = np.zeros(J)
    for j in range(J):
        if lit[j]:
            cos_i[j] = math.cos(math.radians(theta_i[j]))

    def failure(iterations):
        return {
            "Rd": float("nan"),
            "diffuse": np.full(J, np.nan),
            "specular": np.full(J, np.nan),
            "iterations": iterations,
            "converged": False,
            "ok": False,
        }

    if not lit.any():
        return failure(0)

    Ep = E.copy()  # step 0: E' <- E
    removed = np.zeros(J, dtype=bool)  # union of all runs S
    Rd_prev = None
    Rd = None
    converged = False
    k = 0
    while k < max_iter:
        k += 1

        # step 1: threshold and diffuse candidates, log-linear LSQ (Eq. 5.3)
        T = _threshold(Ep, lit, threshold)
        terms = []
        for j in range(J):
            if lit[j] and Ep[j] < T and Ep[j] > 0.0 and not sat[j]:
                terms.append(math.log(Ep[j]) - math.log(cos_i[j]))
        if len(terms) == 0:
            return failure(k)
        Rd = math.exp(sum(terms) / len(terms))

        # step 2: diffuse model and residual (lit samples only)
        Ed = np.zeros(J)
        r = np.zeros(J)
        for j in range(J):
            if lit[j]:
                Ed[j] = Rd * cos_i[j]
                r[j] = Ep[j] - Ed[j]

        # step 3: specular run S around the peak of E'
        peak = _peak_index(Ep, lit)
        in_run = np.zeros(J, dtype=bool)
        for j in range(J):
            in_run[j] = lit[j] and (r[j] > t)
        S = _run_around(peak, in_run)

        # step 4: remove the residual on S
        for j in S:
            Ep[j] = Ed[j]
            removed[j] = True

        # step 5: convergence test after iteration k >= 2
        if k >= 2 and abs(Rd - Rd_prev) <= tol * Rd:
            converged = True
            break
        Rd_prev = Rd

    diffuse = np.zeros(J)
    specular = np.zeros(J)
    for j in range(J):
        if lit[j]:
            diffuse[j] = Rd * cos_i[j]
    for j in range(J):
        if removed[j]:
            specular[j] = E[j] - diffuse[j]

    return {
        "Rd": float(Rd),
        "diffuse": diffuse,
        "specular": specular,
        "iterations": k,
        "converged": converged,
        "ok": True,
    }


# ----------------------------------------------------------------------------
# SPEC section 5: specular parameters from (possibly saturated) data
# ----------------------------------------------------------------------------


def _ols(x, y):
    """Ordinary least squares y = b0 + b1 x; returns (b0, b1, ssd) or None if
    the slope is undetermined (all x equal)."""
    m = len(x)
    xbar = sum(x) / m
    ybar = sum(y) / m
    sxx = 0.0
    sxy = 0.0
    for xi, yi in zip(x, y):
        sxx += (xi - xbar) ** 2
        sxy += (xi - xbar) * (yi - ybar)
    if sxx == 0.0:
        return None
    b1 = sxy / sxx
    b0 = ybar - b1 * xbar
    ssd = 0.0
    for xi, yi in zip(x, y):
        ssd += (yi - (b0 + b1 * xi)) ** 2
    return b0, b1, ssd


def fit_specular_curve(Es, theta_L, *, saturated=None, noise_sd=0.0, tilt=None, n=None, floor=0.01):
    """Fit Rs, sigma (degrees) to one specular curve (SPEC section 5; with a
    given n, SPEC section 6's Fresnel-corrected fit).

    Returns a dict with keys Rs, sigma, tilt, ok, n_used, ssd.  On failure
    Rs, sigma and ssd are nan and ok is False; tilt and n_used are still
    reported.
    """
    Es = _as_1d_float(Es, "Es")
    theta_L = _as_1d_float(theta_L, "theta_L")
    J = len(Es)
    if len(theta_L) != J:
        raise ValueError("Es and theta_L must have the same length")
    sat = _as_mask(saturated, J)
    noise_sd = float(noise_sd)

    # step 2 (needed first for the centre): possibly saturated samples P
    M = max(float(v) for v in Es)  # over ALL samples
    P = np.zeros(J, dtype=bool)
    for j in range(J):
        P[j] = (Es[j] >= M - noise_sd) or bool(sat[j])

    # step 1: centre / tilt
    if tilt is None:
        thetas_P = [float(theta_L[j]) for j in range(J) if P[j]]
        centre = (min(thetas_P) + max(thetas_P)) / 2.0
        tilt = centre / 2.0
    tilt = float(tilt)

    # geometry, SPEC section 1
    theta_i = theta_L - tilt
    theta_r = -tilt
    alpha = theta_L / 2.0 - tilt
    lit = _lit_mask(theta_i)

    def failure(n_used):
        return {
            "Rs": float("nan"),
            "sigma": float("nan"),
            "tilt": tilt,
            "ok": False,
            "n_used": n_used,
            "ssd": float("nan"),
        }

    cos_r = math.cos(math.radians(theta_r))
    if not (abs(theta_r) < 90.0 and cos_r > 0.0):
        return failure(0)  # camera does not see the surface

    # step 2: floor and usable samples U
    if floor is None:
        floor_level = None  # READING: no floor at all
    else:
        floor_level = max(noise_sd, float(floor) * M)
    U = np.zeros(J, dtype=bool)
    for j in range(J):
        ok_floor = True if floor_level is None else (Es[j] >= floor_level)
        U[j] = lit[j] and (not P[j]) and ok_floor and (Es[j] > 0.0)

    # step 3: the lobe around the peak
    peak = _peak_index(Es, lit)
    lobe_mask = np.zeros(J, dtype=bool)
    for j in range(J):
        lobe_mask[j] = lit[j] and (U[j] or P[j])
    lobe = _run_around(peak, lobe_mask)
    fit_idx = [j for j in lobe if U[j]]
    n_used = len(fit_idx)
    if n_used < 3:
        return failure(n_used)

    # step 4: log-linear LSQ  y = log Rs - alpha^2 / sigma^2
    x = []
    y = []
    for j in fit_idx:
        yj = math.log(Es[j]) + math.log(cos_r)
        if n is not None:
            yj -= math.log(fresnel(n, theta_i[j]))
        x.append(float(alpha[j]) ** 2)
        y.append(yj)
    res = _ols(x, y)
    if res is None:
        return failure(n_used)
    b0, b1, ssd = res
    if b1 >= 0.0:
        return failure(n_used)
    return {
        "Rs": math.exp(b0),
        "sigma": math.sqrt(-1.0 / b1),
        "tilt": tilt,
        "ok": True,
        "n_used": n_used,
        "ssd": ssd,
    }


# ----------------------------------------------------------------------------
# SPEC section 6: refractive index by exhaustive grid search
# ----------------------------------------------------------------------------


def estimate_n_curve(Es, theta_L, *, saturated=None, noise_sd=0.0, tilt=None, floor=0.01):
    """Grid search n in 1.3 .. 2.0 (step 0.001): for each n a Fresnel-corrected
    fit_specular_curve; keep the smallest log-domain SSD (first on ties).

    Returns a dict with n, Rs, sigma, ssd, plus ok, tilt and ssd_profile (the
    701 SSD values, nan where the fit failed) for cross-checking.
    """
    best = None
    profile = np.full(len(N_GRID), np.nan)
    for k in range(len(N_GRID)):
        nk = float(N_GRID[k])
        fit = fit_specular_curve(Es, theta_L, saturated=saturated, noise_sd=noise_sd, tilt=tilt, n=nk, floor=floor)
        if not fit["ok"]:
            continue  # READING: failed fits are skipped
        profile[k] = fit["ssd"]
        if best is None or fit["ssd"] < best[1]["ssd"]:  # strict: first wins
            best = (nk, fit)
    if best is None:
        return {
            "n": float("nan"),
            "Rs": float("nan"),
            "sigma": float("nan"),
            "ssd": float("nan"),
            "ok": False,
            "tilt": None,
            "ssd_profile": profile,
        }
    nk, fit = best
    return {
        "n": nk,
        "Rs": fit["Rs"],
        "sigma": fit["sigma"],
        "ssd": fit["ssd"],
        "ok": True,
        "tilt": fit["tilt"],
        "ssd_profile": profile,
    }
