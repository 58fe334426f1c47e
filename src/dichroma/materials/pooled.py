"""One material's gloss refitted over all its points and bands (issue 20).

The points of a material share their lobe (``Rs``, ``σ``; for the microfacet models ``σ`` and
``n``); each keeps its own ``Rd`` per band. Given the shared parameters ``θ``, every curve's
``Rd`` is the weighted least-squares solution of its own linear problem (``Rd ≥ 0``), so the fit
runs over ``θ`` alone with each ``Rd`` projected out (variable projection, Golub and Pereyra
1973): the residuals of all curves, each sample weighted by its own noise SD
(:func:`dichroma.models.noise.sample_noise_sd`: the highlight's samples are the noisiest), are
minimised by ``scipy.optimize.least_squares``.
The Jacobian of those projected residuals gives the information about ``θ`` with every ``Rd``
free: the Cramér–Rao bound of the pooled data, which shrinks as ``1/√(points)``. A real scan's
calibration adds errors the sensor noise does not hold (:func:`pool` measures them between the
pixels); ``n`` also gets a 95 % profile-likelihood interval.

Saturated samples are left out (not used as the bounds they are), with their neighbours along
the light positions (which a soft full well may have clipped below the flagged level); unlit
samples too. Each point
is fitted at the measurement's ``normal_tilt`` (0 where it has none).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import brentq, least_squares

from ..errors import InputError
from ..models.geometry import cos_deg, incidence_angle, is_lit
from ..models.noise import sample_noise_sd
from ..models.reflection import reproduce

#: The lobes a material can be pooled under, and the shared parameters of each.
POOLED_MODELS = {"torrance-sparrow": ("Rs", "sigma"), "microfacet": ("sigma", "n"), "ggx": ("sigma", "n")}
CHI2_95 = 3.841458820694124
#: The fewest pixels a material must cover for the spread between them to enter its standard errors.
MIN_PIXELS = 4
#: The box of the shared parameters, per model: (lower, upper).
BOUNDS = {
    "torrance-sparrow": ((1e-6, 0.05), (1e6, 45.0)),
    "microfacet": ((0.05, 1.01), (45.0, 4.0)),
    "ggx": ((0.05, 1.01), (45.0, 4.0)),
}


def curves(measurement, line, pixel):
    """The curves of the points ``(line, pixel)`` (index arrays): values ``(P, B, J)``, usable
    samples, noise SD per sample, tilt per point, light positions."""
    reflection = measurement["reflection"].transpose("line", "pixel", "wavelength", "incidence")
    values = np.asarray(reflection.values[line, pixel], float)
    light = np.asarray(measurement["incidence"].values, float)
    saturated = np.zeros(values.shape, bool)
    if "saturated" in measurement:
        saturated = np.asarray(measurement["saturated"].transpose(*reflection.dims).values[line, pixel], bool)
    tilt = np.zeros(len(line))
    if "normal_tilt" in measurement.coords:
        t = measurement["normal_tilt"]
        full = t.broadcast_like(reflection.isel(wavelength=0, incidence=0)).transpose("line", "pixel").values
        tilt = np.asarray(full[line, pixel], float)
    lit = is_lit(incidence_angle(light[None, :], tilt[:, None]))[:, None, :]
    near = saturated.copy()  # a sample beside a saturated one may be clipped below the flag's level
    near[..., 1:] |= saturated[..., :-1]
    near[..., :-1] |= saturated[..., 1:]
    usable = np.isfinite(values) & ~near & lit
    sd = measurement["noise_sd"] if "noise_sd" in measurement else float(measurement.attrs.get("noise_sd", 0.0))
    sd = np.broadcast_to(np.asarray(getattr(sd, "values", sd), float), values.shape[1:2])
    gain = np.zeros(values.shape[:2])
    if "noise_gain" in measurement:
        gain = np.asarray(measurement["noise_gain"].transpose("pixel", "wavelength").values[pixel], float)
    noise = sample_noise_sd(values, sd[None, :], gain)
    if not (noise[usable] > 0).all():
        raise InputError("pooling needs the measurement's noise SD (noise_sd), and it is 0 or missing")
    return values, usable, noise, tilt, light


def _lobe(theta, model, light, tilt):
    """The shared lobe ``(P, J)`` at each point's tilt."""
    if model == "torrance-sparrow":
        rs, sigma = theta
        return reproduce(light, 0.0, np.full(tilt.shape, rs), np.full(tilt.shape, sigma), normal_tilt=tilt)
    sigma, n = theta
    ones = np.ones(tilt.shape)
    return reproduce(light, 0.0, ones, sigma * ones, n=n * ones, model=model, normal_tilt=tilt)


def _residuals(theta, model, values, usable, noise, tilt, light):
    lobe = _lobe(theta, model, light, tilt)[:, None, :]  # (P, 1, J)
    cos_i = np.where(
        is_lit(incidence_angle(light[None, :], tilt[:, None])), cos_deg(light[None, :] - tilt[:, None]), 0.0
    )
    c = np.where(usable, cos_i[:, None, :], 0.0)
    target = np.where(usable, values - lobe, 0.0)
    w = 1.0 / noise**2  # each curve's Rd, projected: its weighted least squares, at least 0
    rd = np.maximum((w * c * target).sum(-1) / np.maximum((w * c * c).sum(-1), 1e-300), 0.0)
    residual = np.where(usable, (target - rd[..., None] * c) / noise, 0.0)
    return residual.ravel(), rd


def _fit(data, model, x0):
    """The least-squares fit of the shared parameters to the projected residuals of ``data``."""
    lower, upper = BOUNDS[model]
    fit = least_squares(
        lambda t: _residuals(t, model, *data)[0], np.clip(x0, lower, upper), bounds=(lower, upper), x_scale="jac"
    )
    try:
        crb = np.sqrt(np.maximum(np.diag(np.linalg.inv(fit.jac.T @ fit.jac)), 0.0))
    except np.linalg.LinAlgError:
        crb = np.full(len(x0), np.nan)
    return fit, crb


def pool(measurement, line, pixel, *, model="torrance-sparrow", start=None):
    """The shared gloss of the points ``(line, pixel)``: estimates; their Cramér–Rao bound from
    the sensor noise (``*_crb``); their standard errors (``*_sd``), the larger of that bound and
    the spread between the material's pixels; χ² per degree of freedom; for the microfacet
    models a 95 % interval of ``n``.

    Each pixel along the slit is calibrated on its own (its dark, white and full well), so its
    calibration errors are common to all its points, which the sensor noise does not hold: where
    the material covers :data:`MIN_PIXELS` pixels or more, each pixel's points are also fitted
    alone, and the standard error of the mean of those fits (their SD over √pixels) stands for the
    pooled estimate's where it is the larger; the interval of ``n`` is widened by the same factor."""
    if model not in POOLED_MODELS:
        raise InputError(f"pooling fits {', '.join(POOLED_MODELS)}; the material's points were fitted with {model}")
    line, pixel = np.asarray(line), np.asarray(pixel)
    data = curves(measurement, line, pixel)
    names = POOLED_MODELS[model]
    x0 = np.asarray(start if start is not None else ((1.0, 5.0) if model == "torrance-sparrow" else (5.0, 1.5)), float)
    fit, crb = _fit(data, model, x0)
    chi2 = float(fit.fun @ fit.fun)
    dof = int(data[1].sum()) - data[1].shape[0] * data[1].shape[1] - len(names)
    se, pixels = crb.copy(), np.unique(pixel)
    if len(pixels) >= MIN_PIXELS:
        per_pixel = np.array(
            [_fit(curves(measurement, line[pixel == p], pixel[pixel == p]), model, fit.x)[0].x for p in pixels]
        )
        se = np.maximum(crb, per_pixel.std(axis=0, ddof=1) / np.sqrt(len(pixels)))
    out = {name: float(v) for name, v in zip(names, fit.x)}
    out.update({f"{name}_sd": float(v) for name, v in zip(names, se)})
    out.update({f"{name}_crb": float(v) for name, v in zip(names, crb)})
    out.update(chi2_per_dof=chi2 / max(dof, 1), points=len(line), pixels=len(pixels), samples=int(data[1].sum()))
    if "n" in names:
        widen = max(1.0, float(se[1] / crb[1])) if np.isfinite(crb[1]) and crb[1] > 0 else 1.0
        out["n_interval"] = _n_interval(fit.x, chi2, model, data, widen)
    return out


def _n_interval(best, chi2, model, data, widen=1.0):
    """Where the χ² profiled over σ rises 3.84·widen² above its least: the 95 % interval of ``n``
    (``widen``: the ratio of the standard error to the noise's bound, a likelihood scaled by it)."""
    lower, upper = BOUNDS[model]

    def profile(n):
        one = least_squares(
            lambda s: _residuals((s[0], n), model, *data)[0], [best[0]], bounds=([lower[0]], [upper[0]]), x_scale="jac"
        )
        return float(one.fun @ one.fun) - chi2 - CHI2_95 * widen**2

    ends = []
    for edge in (lower[1], upper[1]):
        try:
            ends.append(brentq(profile, best[1], edge, xtol=1e-5) if profile(edge) > 0 else np.nan)
        except ValueError:
            ends.append(np.nan)
    return ends[0], ends[1]  # NaN on a side the data do not bound
