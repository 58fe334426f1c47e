"""Slow, curve-by-curve reference for the batched full-curve fits of
``dichroma.fitting.api.fit`` (methods ``"nonlinear"`` and ``"censored"``).

One ``scipy.optimize.least_squares`` per point, in a plain Python loop, with
tight tolerances.  It is written from the statement of the objective only, not
from ``dichroma.fitting.api``, ``dichroma.fitting.optimize`` or ``dichroma.models.lobes``; from
``dichroma`` it borrows just the reflection models of ``dichroma.models.reflection``
(``fresnel`` and the calibrated ``microfacet`` lobe), so the shape of the model
is shared but the objective, its Jacobian and the optimiser are not.

Geometry (degrees), for light positions θL and tilt τ:
θi = θL − τ, θr = −τ, α = θL/2 − τ.  A sample is lit iff |θi| < 90; only lit
samples enter the objective.

Mean of band b at sample j:

- Torrance–Sparrow: ``Rd_b cos θi + Rs F exp(−(α/σ)²) / cos θr``, F = 1 or, with
  a known index ``fresnel=n``, ``F(n, θi)``;
- microfacet: ``Rd_b cos θi + microfacet(θL, m, n, τ)`` (no free Rs);
- ``diffuse=False`` drops the ``Rd`` term.

Residuals, with noise SD ``s_b`` and ceiling ``c`` (the observed value of a
saturated sample):

- ``"nonlinear"``: ``(y − μ)/s`` over the lit, unsaturated samples;
- ``"censored"`` (Tobit): the same, plus ``sqrt(−2 log Φ((μ − c)/s))`` at the
  lit saturated samples, so that ½Σr² is the negative log-likelihood (up to a
  constant).

The parameter vector of a point is ``[Rd_1 … Rd_B] + [Rs, σ]`` (Torrance–Sparrow)
or ``[Rd_1 … Rd_B] + [m, n]`` (microfacet); the ``Rd`` block is absent with
``diffuse=False``.  ``B = 1`` is a per-wavelength fit.
"""

import numpy as np
from scipy.optimize import least_squares
from scipy.special import log_ndtr

from dichroma.models.reflection import fresnel as _fresnel
from dichroma.models.reflection import microfacet as _microfacet

__all__ = [
    "pack",
    "unpack",
    "residuals",
    "objective",
    "fit_point",
    "fit_curve",
    "fit_curves",
    "fit_joint",
]

METHODS = ("nonlinear", "censored")
MODELS = ("torrance-sparrow", "microfacet")
#: Relative step of the central differences of the microfacet lobe in m and n.
_FD_STEP = 1e-6
_LOG_SQRT_2PI = 0.5 * np.log(2.0 * np.pi)


# ----------------------------------------------------------------------------
# parameter vector
# ----------------------------------------------------------------------------


def pack(*, rd=None, rs=None, sigma=None, m=None, n=None, model="torrance-sparrow", diffuse=True):
    """Parameter vector of one point from named parameters (``rd`` per band)."""
    head = list(np.atleast_1d(np.asarray(rd, dtype=float))) if diffuse else []
    tail = [rs, sigma] if model == "torrance-sparrow" else [m, n]
    return np.array(head + [float(v) for v in tail], dtype=float)


def unpack(params, bands, *, model="torrance-sparrow", diffuse=True):
    """Named parameters of one point from its vector; ``rd`` is an array (B,)."""
    params = np.asarray(params, dtype=float)
    rd = params[:bands].copy() if diffuse else np.zeros(bands)
    a, b = params[-2], params[-1]
    if model == "torrance-sparrow":
        return {"rd": rd, "rs": a, "sigma": b}
    return {"rd": rd, "m": a, "n": b}


# ----------------------------------------------------------------------------
# model and residuals
# ----------------------------------------------------------------------------


def _geometry(incidence, normal_tilt):
    light = np.asarray(incidence, dtype=float)
    tau = float(normal_tilt)
    theta_i = light - tau
    theta_r = np.full(light.shape, -tau)
    alpha = light / 2.0 - tau
    lit = np.abs(theta_i) < 90.0
    return light, theta_i, theta_r, alpha, lit


def _model(params, bands, incidence, normal_tilt, model, diffuse, fresnel):
    """Mean μ (B, J) and its derivatives dμ/dparams (P, B, J), all samples."""
    light, theta_i, theta_r, alpha, _ = _geometry(incidence, normal_tilt)
    p = unpack(params, bands, model=model, diffuse=diffuse)
    J = light.size
    cos_i = np.cos(np.radians(theta_i))
    n_params = len(params)
    dmu = np.zeros((n_params, bands, J))

    if model == "torrance-sparrow":
        rs, sigma = p["rs"], p["sigma"]
        f = 1.0 if fresnel is None else _fresnel(float(fresnel), theta_i)
        shape = f * np.exp(-((alpha / sigma) ** 2)) / np.cos(np.radians(theta_r))
        spec = rs * shape
        d_a = shape  # d spec / d Rs
        d_b = rs * shape * 2.0 * alpha**2 / sigma**3  # d spec / d σ
    else:
        m, n = p["m"], p["n"]

        def lobe(mm, nn):
            return _microfacet(light, mm, nn, normal_tilt=float(normal_tilt))

        spec = lobe(m, n)
        hm, hn = _FD_STEP * abs(m), _FD_STEP * abs(n)
        d_a = (lobe(m + hm, n) - lobe(m - hm, n)) / (2.0 * hm)
        d_b = (lobe(m, n + hn) - lobe(m, n - hn)) / (2.0 * hn)

    mu = np.broadcast_to(spec, (bands, J)).copy()
    if diffuse:
        mu += p["rd"][:, None] * cos_i
        for b in range(bands):
            dmu[b, b, :] = cos_i
    dmu[-2] = d_a
    dmu[-1] = d_b
    return mu, dmu


def _as_point(y, saturated, noise_sd):
    y = np.atleast_2d(np.asarray(y, dtype=float))
    sat = np.zeros(y.shape, dtype=bool) if saturated is None else np.atleast_2d(np.asarray(saturated, dtype=bool))
    s = np.broadcast_to(np.asarray(noise_sd, dtype=float), (y.shape[0],)).astype(float)
    if sat.shape != y.shape:
        raise ValueError(f"saturated has shape {sat.shape}, reflection {y.shape}")
    if (s <= 0).any():
        raise ValueError("the reference needs a known noise SD > 0 per band")
    return y, sat, s


def _residuals_and_jacobian(params, y, sat, s, incidence, normal_tilt, method, model, diffuse, fresnel):
    bands = y.shape[0]
    mu, dmu = _model(params, bands, incidence, normal_tilt, model, diffuse, fresnel)
    lit = _geometry(incidence, normal_tilt)[-1]
    lit = np.broadcast_to(lit, y.shape)
    sd = s[:, None] * np.ones_like(y)

    exact = lit & ~sat
    r_parts = [((y - mu) / sd)[exact]]
    j_parts = [(-dmu / sd)[:, exact]]
    if method == "censored":
        cens = lit & sat
        z = ((mu - y) / sd)[cens]  # y is the ceiling c there
        log_cdf = log_ndtr(z)
        r = np.sqrt(-2.0 * log_cdf)
        # dr/dz = −(φ/Φ)/r, computed in logs; 0 where −log Φ underflowed to 0.
        with np.errstate(divide="ignore"):
            log_r = np.log(r)
        log_pdf = -0.5 * z**2 - _LOG_SQRT_2PI
        drdz = np.where(r > 0, -np.exp(log_pdf - log_cdf - np.where(r > 0, log_r, 0.0)), 0.0)
        r_parts.append(r)
        j_parts.append(drdz * (dmu / sd)[:, cens])
    elif method != "nonlinear":
        raise ValueError(f"method must be one of {METHODS}")
    return np.concatenate(r_parts), np.concatenate(j_parts, axis=1).T


def residuals(
    params,
    y,
    incidence,
    saturated=None,
    noise_sd=1.0,
    normal_tilt=0.0,
    method="censored",
    model="torrance-sparrow",
    diffuse=True,
    fresnel=None,
):
    """Residual vector r of one point (``y`` of shape (J,) or (B, J))."""
    y, sat, s = _as_point(y, saturated, noise_sd)
    return _residuals_and_jacobian(
        np.asarray(params, float), y, sat, s, incidence, normal_tilt, method, model, diffuse, fresnel
    )[0]


def objective(
    params,
    y,
    incidence,
    saturated=None,
    noise_sd=1.0,
    normal_tilt=0.0,
    method="censored",
    model="torrance-sparrow",
    diffuse=True,
    fresnel=None,
):
    """½Σr² of one point at ``params`` (the negative log-likelihood under "censored")."""
    r = residuals(params, y, incidence, saturated, noise_sd, normal_tilt, method, model, diffuse, fresnel)
    return 0.5 * float(r @ r)


# ----------------------------------------------------------------------------
# fits
# ----------------------------------------------------------------------------


def fit_point(
    y,
    incidence,
    saturated,
    noise_sd,
    normal_tilt,
    method,
    model,
    diffuse,
    start,
    fresnel=None,
    tol=1e-14,
    max_nfev=2000,
):
    """Minimise ½Σr² for one point, ``y`` (J,) or (B, J), from ``start`` (a vector, see :func:`pack`).

    Returns a dict with ``params`` (the optimum vector), the named parameters
    (``rd`` (B,), ``rs``/``sigma`` or ``m``/``n``), ``cost`` (½Σr²), ``status``
    and ``nfev`` of the solver, and ``success``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    if model not in MODELS:
        raise ValueError(f"model must be one of {MODELS}")
    y, sat, s = _as_point(y, saturated, noise_sd)
    start = np.asarray(start, dtype=float)
    cache = {}

    def evaluate(x):
        key = x.tobytes()
        if key not in cache:
            cache.clear()
            cache[key] = _residuals_and_jacobian(x, y, sat, s, incidence, normal_tilt, method, model, diffuse, fresnel)
        return cache[key]

    scale = np.where(np.abs(start) > 0, np.abs(start), 1.0)
    sol = least_squares(
        lambda x: evaluate(x)[0],
        start,
        jac=lambda x: evaluate(x)[1],
        method="lm",
        ftol=tol,
        xtol=tol,
        gtol=tol,
        x_scale=scale,
        max_nfev=max_nfev,
    )
    out = unpack(sol.x, y.shape[0], model=model, diffuse=diffuse)
    out.update(
        params=sol.x, cost=float(sol.cost), status=int(sol.status), nfev=int(sol.nfev), success=bool(sol.success)
    )
    return out


def fit_curve(y, incidence, saturated, noise_sd, normal_tilt, method, model, diffuse, start, fresnel=None):
    """One curve (J,) as its own problem (B = 1); ``rd`` in the result is a scalar."""
    out = fit_point(
        np.asarray(y, float)[None, :],
        incidence,
        None if saturated is None else np.asarray(saturated, bool)[None, :],
        np.atleast_1d(np.asarray(noise_sd, float)).reshape(1),
        normal_tilt,
        method,
        model,
        diffuse,
        start,
        fresnel,
    )
    out["rd"] = float(out["rd"][0])
    return out


def _stack(results, keys):
    return {k: np.array([r[k] for r in results]) for k in keys}


def fit_curves(
    values,
    incidence,
    saturated,
    noise_sd,
    normal_tilt,
    method,
    model="torrance-sparrow",
    diffuse=True,
    starts=None,
    fresnel=None,
):
    """Loop of :func:`fit_curve` over curves ``(N, J)``; ``starts`` (N, P);
    ``noise_sd`` and ``normal_tilt`` scalars or (N,). Returns arrays (N,) per
    parameter, ``cost``, ``status`` and ``params`` (N, P)."""
    values = np.asarray(values, float)
    N = values.shape[0]
    sat = np.zeros(values.shape, bool) if saturated is None else np.asarray(saturated, bool)
    sd = np.broadcast_to(np.asarray(noise_sd, float), (N,))
    tilt = np.broadcast_to(np.asarray(normal_tilt, float), (N,))
    results = [
        fit_curve(values[i], incidence, sat[i], sd[i], tilt[i], method, model, diffuse, starts[i], fresnel)
        for i in range(N)
    ]
    names = ("rs", "sigma") if model == "torrance-sparrow" else ("m", "n")
    return _stack(results, ("rd",) + names + ("cost", "status", "params", "success"))


def fit_joint(
    values,
    incidence,
    saturated,
    noise_sd,
    normal_tilt,
    method,
    model="torrance-sparrow",
    diffuse=True,
    starts=None,
    fresnel=None,
):
    """Loop of :func:`fit_point` over points ``(N, B, J)``: ``Rd`` per band, the
    specular parameters shared by the bands.  ``noise_sd`` (B,) or (N, B),
    ``normal_tilt`` scalar or (N,), ``starts`` (N, P).  Returns ``rd`` (N, B),
    the specular parameters (N,), ``cost``, ``status`` and ``params``."""
    values = np.asarray(values, float)
    N, B = values.shape[:2]
    sat = np.zeros(values.shape, bool) if saturated is None else np.asarray(saturated, bool)
    sd = np.broadcast_to(np.asarray(noise_sd, float), (N, B))
    tilt = np.broadcast_to(np.asarray(normal_tilt, float), (N,))
    results = [
        fit_point(values[i], incidence, sat[i], sd[i], tilt[i], method, model, diffuse, starts[i], fresnel)
        for i in range(N)
    ]
    names = ("rs", "sigma") if model == "torrance-sparrow" else ("m", "n")
    return _stack(results, ("rd",) + names + ("cost", "status", "params", "success"))
