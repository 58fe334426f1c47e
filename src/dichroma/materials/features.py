"""What a point's material is judged by (issue 20): the shape of its diffuse spectrum, its
level and its gloss, each with a standard error.

- **Shape**: ``Rd(λ)`` over its mean over the bands, so that shading and a tilt (which scale the
  whole spectrum) do not split a material; projected onto the leading principal components of
  all points' shapes (at most :data:`SHAPE_COMPONENTS`), which hold the spectral differences
  between materials while averaging each band's noise away. Metamers differ here even where
  their colours under one light agree.
- **Level**: ``log`` of the mean ``Rd`` (a grey card and a white one share a shape).
- **Gloss**: ``log Rs`` and ``log σ`` of the point's lobe, and ``n`` where the model has one.
  A point without a lobe (model ``lambert``, or no finite ``Rs``) is given the floor
  :data:`MATTE_RS` and a large error, so it sits with the matte points without pulling them.

The standard errors come from the parameters file (``*_sd``); a missing one is taken as 5 %.
"""

from __future__ import annotations

import numpy as np

SHAPE_COMPONENTS = 8
MATTE_RS = 1e-3
#: The finest difference that makes two materials, per feature (the spread a material is allowed
#: from point to point, at least): 8 % in the shape of the spectrum (per principal component,
#: in units of the mean reflectance), 10 % in its level, 35 % in Rs (0.3 in log), 10 % in σ, 0.02 in n.
RESOLUTION = {"shape": 0.08, "log_level": 0.1, "log_rs": 0.3, "log_sigma": 0.1, "n": 0.02}
GLOSS_FEATURES = ("log_rs", "log_sigma", "n")


def resolution(names):
    """:data:`RESOLUTION` for each feature column named in ``names``."""
    return np.array([RESOLUTION["shape" if name.startswith("shape") else name] for name in names])


DEFAULT_RELATIVE_SE = 0.05


def _point_values(params, name):
    """A per-point variable ``(line, pixel)`` flattened, or None."""
    if name not in params:
        return None
    return np.asarray(params[name].transpose("line", "pixel").values, float).ravel()


def spectra(params):
    """``(points, bands)`` diffuse reflectance and its standard error (NaN where unknown)."""
    rd = np.asarray(params["diffuse_reflectance"].transpose("line", "pixel", "wavelength").values, float)
    rd = rd.reshape(-1, rd.shape[-1])
    if "diffuse_reflectance_sd" in params:
        sd = np.asarray(params["diffuse_reflectance_sd"].transpose("line", "pixel", "wavelength").values, float)
        sd = sd.reshape(rd.shape)
    else:
        sd = DEFAULT_RELATIVE_SE * np.abs(rd)
    sd = np.where(np.isfinite(sd), sd, DEFAULT_RELATIVE_SE * np.abs(rd))
    if "status" in params:  # a band whose fit failed is filled from the point's good bands
        status = np.asarray(params["status"].transpose("line", "pixel", "wavelength").values).reshape(rd.shape)
        rd, sd = _fill_failed(rd, sd, (status == 0) & np.isfinite(rd), np.asarray(params["wavelength"].values, float))
    return rd, sd


def _fill_failed(rd, sd, good, wavelength):
    """Bands not ``good`` interpolated over wavelength from the point's good bands, their error
    made the point's largest good error (the shape is smooth; one failed band must not bend it)."""
    rd, sd = rd.copy(), sd.copy()
    for p in np.flatnonzero(~good.all(axis=1) & (good.sum(axis=1) >= 2)):
        ok = good[p]
        rd[p, ~ok] = np.interp(wavelength[~ok], wavelength[ok], rd[p, ok])
        sd[p, ~ok] = sd[p, ok].max()
    return rd, sd


def shape_and_level(rd, sd):
    """Per point: the normalised spectrum, its SE, the log level and its SE; and the points usable."""
    mean = np.nanmean(np.where(np.isfinite(rd), rd, np.nan), axis=1)
    usable = np.isfinite(rd).all(axis=1) & (mean > 0)
    scale = np.where(usable, mean, 1.0)[:, None]
    shape = np.where(usable[:, None], rd / scale, 0.0)
    shape_se = np.where(usable[:, None], sd / scale, 1.0)
    level = np.log(np.where(usable, mean, 1.0))
    level_se = np.sqrt(np.nanmean(shape_se**2, axis=1) / rd.shape[1])
    return shape, shape_se, level, level_se, usable


def principal_axes(shape, usable, components=SHAPE_COMPONENTS):
    """The mean shape and the leading principal axes ``(K, bands)`` of the usable shapes."""
    data = shape[usable]
    centre = data.mean(axis=0)
    _, _, axes = np.linalg.svd(data - centre, full_matrices=False)
    return centre, axes[: max(1, min(components, axes.shape[0]))]


def gloss(params):
    """Per point ``(points, 2 or 3)`` gloss features (log Rs, log σ[, n]) and their SEs."""
    rs = _point_values(params, "specular_reflectance_point")
    sigma = _point_values(params, "roughness_point")
    rs_sd = _point_values(params, "specular_reflectance_point_sd")
    sigma_sd = _point_values(params, "roughness_point_sd")
    glossy = np.isfinite(rs) & (rs > 0) & np.isfinite(sigma) & (sigma > 0)
    if "model" in params:
        codes = np.asarray(params["model"].transpose("line", "pixel", ...).values).reshape(glossy.size, -1)
        glossy &= (codes > 0).any(axis=1)
    rel = lambda sd, v: np.where(np.isfinite(sd) & (v > 0), sd / np.where(v > 0, v, 1.0), DEFAULT_RELATIVE_SE)  # noqa: E731
    log_rs = np.where(glossy, np.log(np.where(glossy, rs, 1.0)), np.log(MATTE_RS))
    log_sigma = np.where(glossy, np.log(np.where(glossy, sigma, 1.0)), np.log(30.0))
    rs_se = np.where(glossy, rel(rs_sd if rs_sd is not None else np.full(rs.shape, np.nan), rs), 1.0)
    sigma_se = np.where(glossy, rel(sigma_sd if sigma_sd is not None else np.full(rs.shape, np.nan), sigma), 1.0)
    columns, errors = [log_rs, log_sigma], [rs_se, sigma_se]
    if "refractive_index" in params:
        n = np.asarray(params["refractive_index"].transpose("line", "pixel", ...).values, float).reshape(rs.size, -1)
        known = np.isfinite(n).any(axis=1)
        if known.mean() > 0.5:  # a model that estimated n at most points: a feature
            n_mean = np.where(known, np.nanmean(np.where(np.isfinite(n), n, np.nan), axis=1), 1.5)
            columns.append(n_mean)
            errors.append(np.where(known, 0.05, 1.0))
    return np.stack(columns, axis=1), np.stack(errors, axis=1)


def features(params, *, use_gloss=True, components=SHAPE_COMPONENTS):
    """The feature matrix ``(points, D)``, its SEs, the points usable and the names of the columns."""
    rd, sd = spectra(params)
    shape, shape_se, level, level_se, usable = shape_and_level(rd, sd)
    centre, axes = principal_axes(shape, usable, components)
    projected = (shape - centre) @ axes.T
    projected_se = np.sqrt(shape_se**2 @ (axes.T**2))  # each band's error through the projection
    columns = [projected, level[:, None]]
    errors = [projected_se, level_se[:, None]]
    names = [f"shape_{k}" for k in range(axes.shape[0])] + ["log_level"]
    if use_gloss:
        g, g_se = gloss(params)
        columns.append(g)
        errors.append(g_se)
        names += ["log_rs", "log_sigma", "n"][: g.shape[1]]
    return np.concatenate(columns, axis=1), np.concatenate(errors, axis=1), usable, names
