"""One material's gloss refitted over all its points and bands (issue 20).

The points of a material share their lobe (``Rs``, ``σ``; for the microfacet models ``σ`` and
``n``); each keeps its own ``Rd`` per band. Given the shared parameters ``θ``, every curve's
``Rd`` is the weighted least-squares solution of its own linear problem (``Rd ≥ 0``), so the fit
runs over ``θ`` alone with each ``Rd`` projected out (variable projection, Golub and Pereyra
1973): the residuals of all curves, each sample weighted by its own noise SD
(:func:`dichroma.models.noise.sample_noise_sd`: the highlight's samples are the noisiest), are
minimised by ``scipy.optimize.least_squares``. The SDs are taken at the fitted curves, not at
the data: weights from the data favour the samples that noise drew low, which biases the
lobe by several times its bound once millions of samples are pooled; so the fit is run once
with the data's SDs and again with the model's (iteratively reweighted least squares).

Pooled over many points, the sensor noise is no longer the largest error: every value of one
pixel and band is offset and divided by the same means of the dark and white frames, whose
errors all the pixel's points share and which do not shrink with their number
(``dark_level_sd``, ``white_level_sd`` of the measurement, docs/acquisition.md). So the second
fit also solves, per pixel and band, those two errors (``u``, ``v``: linear, projected out like
each ``Rd``), each held to its SD by a prior term, which is the reference frames' own evidence
about it. The Jacobian of the residuals with all of those projected out gives the information
about ``θ`` with every ``Rd``, ``u`` and ``v`` free: the Cramér–Rao bound of the pooled data,
object and reference frames together (``*_crb``); ``n`` also gets a 95 % profile-likelihood
interval.

Saturated samples are left out (not used as the bounds they are), with their neighbours along
the light positions (which a soft full well may have clipped below the flagged level); unlit
samples too. Each point
is fitted at the measurement's ``normal_tilt`` (0 where it has none).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import brentq, least_squares
from scipy.sparse import csr_array

from ..errors import InputError
from ..models.chisquare import chi2_quantile
from ..models.geometry import cos_deg, incidence_angle, is_lit
from ..models.noise import sample_noise_sd
from ..models.reflection import reproduce
from ..status import FitStatus

#: The lobes a material can be pooled under, and the shared parameters of each.
POOLED_MODELS = {"torrance-sparrow": ("Rs", "sigma"), "microfacet": ("sigma", "n"), "ggx": ("sigma", "n")}
CHI2_95 = 3.841458820694124
#: A pooled fit whose χ² exceeds this quantile of its degrees of freedom (SPEC §11's rule for a
#: point's fit) and :data:`POOR_FIT_EXCESS` per degree of freedom is POOR_FIT: its points do not
#: share one gloss as the model has it. Over millions of samples the quantile alone is within 0.2 %
#: of the mean, finer than the noise SDs are known (estimated from the dark and white frames, they
#: are uncertain by a few % in variance: χ²/dof 0.996–1.018 on correct fits of simulated scans).
POOR_FIT_LEVEL = 0.999
POOR_FIT_EXCESS = 1.05
#: The fewest pixels a material must cover for the spread between them to enter its standard errors.
MIN_PIXELS = 4
#: The most samples (points × bands × light positions) pooled at once: about 250 bytes each are
#: held while they are fitted, so 6·10⁶ (the demo's glossy paper, 288 points) take 1.5 GB. A
#: material with more points is pooled over a subset of them spread over its pixels
#: (:func:`spread_points`).
MAX_SAMPLES = 6_000_000
#: The box of the shared parameters, per model: (lower, upper).
BOUNDS = {
    "torrance-sparrow": ((1e-6, 0.05), (1e6, 45.0)),
    "microfacet": ((0.05, 1.01), (45.0, 4.0)),
    "ggx": ((0.05, 1.01), (45.0, 4.0)),
}


@dataclass(frozen=True)
class Levels:
    """The errors of the dark and white means, as :func:`_residuals` solves them: which points
    are of each of the ``Q`` pixels (a sparse ``(Q, P)`` of ones), the priors ``(2, Q, B)`` (one over each level's SD
    squared; 1 where it has none, whose column is then 0) and the whitened columns of the offset
    ``u`` and the scale ``v`` ``(P, B, J)`` each, at the first fit's curves."""

    which: csr_array
    prior: np.ndarray
    columns: tuple


@dataclass(frozen=True)
class Curves:
    """The curves of a material's points: values ``(P, B, J)``, the usable samples, the noise SD
    of each sample, each point's tilt and pixel, the light positions; the noise model's read SD
    ``(B,)`` and shot-noise gain ``(P, B)``; each point's reference levels' relative SDs ``(P, B)``
    and the white's reflection value ``(B,)`` (zeros where the measurement has none)."""

    values: np.ndarray
    usable: np.ndarray
    noise: np.ndarray
    tilt: np.ndarray
    light: np.ndarray
    pixel: np.ndarray
    read_sd: np.ndarray
    gain: np.ndarray
    dark_level_sd: np.ndarray
    white_level_sd: np.ndarray
    white_reflection: np.ndarray
    levels: Levels | None = None

    def at(self, expected):
        """These curves with each sample's noise SD taken at ``expected`` (the fitted curves), and
        the reference levels' columns there (:class:`Levels`; none where the measurement has no
        level SDs)."""
        noise = sample_noise_sd(expected, self.read_sd[None, :], self.gain)
        sds = (self.dark_level_sd, self.white_level_sd)
        if not any(sd.any() for sd in sds):
            return replace(self, noise=noise, levels=None)
        pixels, index = np.unique(self.pixel, return_inverse=True)
        points = np.arange(self.pixel.size)
        which = csr_array((np.ones(points.size), (index, points)), shape=(pixels.size, points.size))
        group = [(which @ sd) / np.bincount(index)[:, None] for sd in sds]  # (Q, B): the pixel's SDs
        prior = np.stack([np.where(g > 0, 1.0 / np.where(g > 0, g, 1.0) ** 2, 1.0) for g in group])
        shapes = (expected - self.white_reflection[:, None], -expected)  # δE = u·(E − w) − v·E
        columns = tuple(
            np.where(self.usable & (sd > 0)[..., None], shape / noise, 0.0) for sd, shape in zip(sds, shapes)
        )
        return replace(self, noise=noise, levels=Levels(which, prior, columns))

    def points(self, keep):
        """The curves of the points ``keep`` (a mask or index over the points)."""
        each = ("values", "usable", "noise", "tilt", "pixel", "gain", "dark_level_sd", "white_level_sd")
        part = replace(self, **{name: getattr(self, name)[keep] for name in each})
        if self.levels is None:
            return part
        which = self.levels.which[:, np.arange(self.pixel.size)[keep]]
        held = which.sum(axis=1) > 0
        columns = tuple(col[keep] for col in self.levels.columns)
        return replace(part, levels=Levels(which[np.flatnonzero(held)], self.levels.prior[:, held], columns))


def _per_point(measurement, name, line, pixel, bands):
    """The measurement's variable ``name`` at each point ``(P, B)`` (over any of ``line``,
    ``pixel`` and ``wavelength``), zeros where it has none."""
    if name not in measurement:
        return np.zeros((len(pixel), bands))
    da = measurement[name]
    order = [d for d in ("line", "pixel") if d in da.dims]
    values = np.asarray(da.transpose(*order, ...).values, float)
    if "wavelength" not in da.dims:
        values = values[..., None]
    at = values[tuple(line if d == "line" else pixel for d in order)] if order else values[None]
    return np.broadcast_to(at, (len(pixel), bands)).copy()


def curves(measurement, line, pixel) -> Curves:
    """The :class:`Curves` of the points ``(line, pixel)`` (index arrays)."""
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
    bands = values.shape[1]
    gain = _per_point(measurement, "noise_gain", line, pixel, bands)
    noise = sample_noise_sd(values, sd[None, :], gain)
    if not (noise[usable] > 0).all():
        raise InputError("pooling needs the measurement's noise SD (noise_sd), and it is 0 or missing")
    white = np.zeros(bands)
    if "white_reflection" in measurement:
        white = np.asarray(measurement["white_reflection"].values, float)
    return Curves(
        values,
        usable,
        noise,
        tilt,
        light,
        np.asarray(pixel),
        np.array(sd),
        gain,
        _per_point(measurement, "dark_level_sd", line, pixel, bands),
        _per_point(measurement, "white_level_sd", line, pixel, bands),
        white,
    )


def _lobe(theta, model, light, tilt):
    """The shared lobe ``(P, J)`` at each point's tilt."""
    if model == "torrance-sparrow":
        rs, sigma = theta
        return reproduce(light, 0.0, np.full(tilt.shape, rs), np.full(tilt.shape, sigma), normal_tilt=tilt)
    sigma, n = theta
    ones = np.ones(tilt.shape)
    return reproduce(light, 0.0, ones, sigma * ones, n=n * ones, model=model, normal_tilt=tilt)


def _project(x, c, cc):
    """``x`` with each curve's (whitened) diffuse column ``c`` projected out: ``x − c·(c·x)/(c·c)``."""
    return x - c * ((c * x).sum(-1) / cc)[..., None]


def _residuals(theta, model, curves):
    """The whitened residuals of every usable sample at ``θ``, each curve's ``Rd`` projected out
    (held at 0 where it would be negative); where the curves carry the reference levels'
    columns, each pixel and band's two level errors ``u``, ``v`` solved too (a 2 × 2 system each,
    with the priors) and projected out, and ``u/SD``, ``v/SD`` appended."""
    use, noise = curves.usable, curves.noise
    lobe = _lobe(theta, model, curves.light, curves.tilt)[:, None, :]  # (P, 1, J)
    c = np.where(use, cos_deg(curves.light[None, :] - curves.tilt[:, None])[:, None, :] / noise, 0.0)
    t = np.where(use, (curves.values - lobe) / noise, 0.0)
    cc = np.maximum((c * c).sum(-1), 1e-300)
    c = np.where(((c * t).sum(-1) > 0)[..., None], c, 0.0)
    residual = _project(t, c, cc)
    if curves.levels is None:
        return residual.ravel()
    which, prior = curves.levels.which, curves.levels.prior
    x, y = (_project(col, c, cc) for col in curves.levels.columns)  # the offset's and the scale's
    a = which @ (x * x).sum(-1) + prior[0]  # (Q, B): each pixel's normal equations, its points summed
    b = which @ (x * y).sum(-1)
    d = which @ (y * y).sum(-1) + prior[1]
    rx, ry = which @ (x * residual).sum(-1), which @ (y * residual).sum(-1)
    det = a * d - b * b
    u, v = (d * rx - b * ry) / det, (a * ry - b * rx) / det
    residual = residual - (which.T @ u)[..., None] * x - (which.T @ v)[..., None] * y
    return np.concatenate([residual.ravel(), (u * np.sqrt(prior[0])).ravel(), (v * np.sqrt(prior[1])).ravel()])


def _fit_once(curves, model, x0):
    """The least-squares fit of the shared parameters to the projected residuals of ``curves``."""
    lower, upper = BOUNDS[model]
    return least_squares(
        lambda t: _residuals(t, model, curves), np.clip(x0, lower, upper), bounds=(lower, upper), x_scale="jac"
    )


def _expected(theta, model, curves):
    """The fitted curves ``(P, B, J)`` at ``θ`` (each ``Rd`` projected), the data where unusable."""
    residual = _residuals(theta, model, curves)[: curves.values.size].reshape(curves.values.shape)
    return np.where(curves.usable, curves.values - residual * curves.noise, curves.values)


def _inverse(jac):
    try:
        return np.linalg.inv(jac.T @ jac)
    except np.linalg.LinAlgError:
        return np.full((jac.shape[1],) * 2, np.nan)


def _fit(curves, model, x0):
    """The fit of the module's note: first with the data's noise SDs and no level errors, then
    with the SDs and the level columns of that fit's curves. Returns the fit, its curves, and
    the inverse information ``(k, k)`` of each (the second is the bound of all the data, the
    first the sensor noise's alone; NaN where singular)."""
    first = _fit_once(curves, model, x0)
    curves = curves.at(_expected(first.x, model, curves))
    fit = _fit_once(curves, model, first.x)
    return fit, curves, _inverse(fit.jac), _inverse(first.jac)


def spread_points(pixel, count):
    """Indices of ``count`` of the points (their pixels ``pixel``), taken in turn from each pixel
    (a pixel's calibration errors are its own, so the more pixels the smaller the bound), each
    pixel's in an order drawn once (seeded: the same points every run)."""
    pixel = np.asarray(pixel)
    order = np.random.default_rng(0).permutation(pixel.size)
    turn = np.empty(pixel.size)
    for p in np.unique(pixel):  # the k-th point of each pixel comes in the k-th round
        mine = order[pixel[order] == p]
        turn[mine] = np.arange(mine.size)
    return np.sort(np.lexsort((pixel, turn))[:count])


def pool(measurement, line, pixel, *, model="torrance-sparrow", start=None, max_samples=MAX_SAMPLES):
    """The shared gloss of the points ``(line, pixel)`` (at most ``max_samples`` samples of them,
    :data:`MAX_SAMPLES`; ``points`` of ``of_points`` are pooled): estimates; the Cramér–Rao bound of the
    pooled data (``*_crb``: the sensor noise and the reference levels' errors, the module's note;
    ``*_crb_noise`` the noise's part); their standard errors (``*_sd``), the larger of that bound
    (times ``max(1, √(χ²/dof))``, SPEC §11) and the spread between the material's pixels; χ² per
    degree of freedom and a ``status`` (:class:`dichroma.status.FitStatus`: ``POOR_FIT`` where χ²
    exceeds its 0.999 quantile and 1.05 per degree of freedom, the points not sharing one gloss;
    ``NOT_IDENTIFIABLE`` where an end of the interval of ``n`` is open); for the microfacet models
    a 95 % interval of ``n``.

    Where the material covers :data:`MIN_PIXELS` pixels or more (or two or more, where the fit
    is POOR_FIT; a POOR_FIT of one pixel: its lines in :data:`MIN_PIXELS` runs), each pixel's
    points are also fitted alone, and the standard error of the mean of those fits (their SD over
    √pixels) stands for the pooled estimate's where it is the larger: it holds whatever else each
    pixel's calibration shares that the bound leaves out, and a gloss that varies between them.
    The interval of ``n`` (the profile of the same χ², level errors and all) is widened by the
    ratio of the standard error to the bound."""
    if model not in POOLED_MODELS:
        raise InputError(f"pooling fits {', '.join(POOLED_MODELS)}; the material's points were fitted with {model}")
    line, pixel = np.asarray(line), np.asarray(pixel)
    total = len(line)
    per_point = measurement.sizes["wavelength"] * measurement.sizes["incidence"]
    if total * per_point > max_samples:  # more than memory allows: a subset spread over the pixels
        keep = spread_points(pixel, max(max_samples // per_point, 1))
        line, pixel = line[keep], pixel[keep]
    names = POOLED_MODELS[model]
    x0 = np.asarray(start if start is not None else ((1.0, 5.0) if model == "torrance-sparrow" else (5.0, 1.5)), float)
    fit, data, inverse, noise_inverse = _fit(curves(measurement, line, pixel), model, x0)
    crb = np.sqrt(np.maximum(np.diag(inverse), 0.0))
    noise_crb = np.sqrt(np.maximum(np.diag(noise_inverse), 0.0))
    chi2 = float(fit.fun @ fit.fun)
    dof = int(data.usable.sum()) - data.usable.shape[0] * data.usable.shape[1] - len(names)
    poor = dof > 0 and chi2 > max(chi2_quantile(POOR_FIT_LEVEL, dof), POOR_FIT_EXCESS * dof)
    se, pixels = crb * max(1.0, np.sqrt(chi2 / max(dof, 1))), np.unique(pixel)  # inflated as SPEC §11 says
    groups = [pixel == p for p in pixels]  # each pixel's points, or where a poor fit has one pixel, its lines'
    if poor and len(pixels) == 1 and len(line) >= MIN_PIXELS:
        groups = [np.isin(np.arange(len(line)), part) for part in np.array_split(np.argsort(line), MIN_PIXELS)]
    if len(groups) >= MIN_PIXELS or (poor and len(groups) >= 2):
        per_group = np.array([_fit_once(data.points(group), model, fit.x).x for group in groups])
        se = np.maximum(se, per_group.std(axis=0, ddof=1) / np.sqrt(len(groups)))
    out = {name: float(v) for name, v in zip(names, fit.x)}
    out.update({f"{name}_sd": float(v) for name, v in zip(names, se)})
    out.update({f"{name}_crb": float(v) for name, v in zip(names, crb)})
    out.update({f"{name}_crb_noise": float(v) for name, v in zip(names, noise_crb)})
    out.update(chi2_per_dof=chi2 / max(dof, 1), points=len(line), pixels=len(pixels), samples=int(data.usable.sum()))
    out["of_points"] = total
    out["status"] = int(FitStatus.POOR_FIT if poor else FitStatus.OK)
    out["reference_levels"] = bool(data.white_level_sd.any() or data.dark_level_sd.any())
    if "n" in names:
        widen = max(1.0, float(se[1] / crb[1])) if np.isfinite(crb[1]) and crb[1] > 0 else 1.0
        out["n_interval"] = _n_interval(fit.x, chi2, model, data, widen)
        if out["status"] == FitStatus.OK and not np.isfinite(out["n_interval"]).all():
            out["status"] = int(FitStatus.NOT_IDENTIFIABLE)
    return out


def _n_interval(best, chi2, model, curves, widen=1.0):
    """Where the χ² profiled over σ rises 3.84·widen² above its least: the 95 % interval of ``n``
    (``widen``: the ratio of the standard error to the bound, a likelihood scaled by it)."""
    lower, upper = BOUNDS[model]

    def profile(n):
        one = least_squares(
            lambda s: _residuals((s[0], n), model, curves),
            [best[0]],
            bounds=([lower[0]], [upper[0]]),
            x_scale="jac",
        )
        return float(one.fun @ one.fun) - chi2 - CHI2_95 * widen**2

    ends = []
    for edge in (lower[1], upper[1]):
        try:
            ends.append(brentq(profile, best[1], edge, xtol=1e-5) if profile(edge) > 0 else np.nan)
        except ValueError:
            ends.append(np.nan)
    return ends[0], ends[1]  # NaN on a side the data do not bound
