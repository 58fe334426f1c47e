"""Which points are the same material, what it is, and its gloss pooled over its points
(issue 20; the dissertation's second goal for its parameters, Sec. 8.2).

:func:`materials` segments the points of a parameters file (:mod:`.segment`), names each
material by its nearest reference spectrum (:mod:`.library`), gives it a gloss class, and,
given the measurement, refits its gloss over all its points and bands (:mod:`.pooled`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import xarray as xr

from .._version import __version__
from ..appearance.render import require_maps
from ..errors import InputError
from ..models.reflection import MODEL_CODES, fresnel_cos
from ..status import FitStatus
from ..validation import MAP_ORDER, check_same_points, fingerprint
from .features import spectra
from .library import DEFAULT_LIBRARY, MATCH_ANGLE, MATCH_DELTA_E, library_spectra, match
from .mixture import MIN_POINTS
from .pooled import POOLED_MODELS, pool
from .segment import segment

#: Gloss classes by the lobe's peak in calibrated units (a white Lambertian lit along its normal reads 1).
GLOSS_CLASSES = (("matte", 0.3), ("satin", 3.0), ("gloss", np.inf))
CODE_MODELS = {code: name for name, code in MODEL_CODES.items()}
#: The most materials ``count`` may ask for.
MAX_COUNT = 100
_CRB = {
    "long_name": "Cramér–Rao bound of the pooled data: the sensor noise, and the errors of the dark and white "
    "means the material's pixels share where the measurement has their SDs (the _sd is the larger of it and the "
    "spread between pixels)"
}


def gloss_class(rs, sigma, model="torrance-sparrow", n=np.nan):
    """``matte``, ``satin`` or ``gloss`` from the lobe's peak: ``Rs`` for the Gaussian lobe,
    ``F(n, 0°)/(4m²)`` (``m = radians(σ)``) for the microfacet ones; below 0.3 matte, from 3 gloss."""
    if model in ("microfacet", "ggx"):
        peak = float(fresnel_cos(n, 1.0)) / (4 * np.radians(sigma) ** 2) if np.isfinite(n) else np.nan
    else:
        peak = rs
    if not np.isfinite(peak):
        return "matte"
    return next(name for name, limit in GLOSS_CLASSES if peak < limit)


def _median_and_se(values):
    values = values[np.isfinite(values)]
    if values.size == 0:
        return np.nan, np.nan
    return float(np.median(values)), float(1.2533 * values.std() / np.sqrt(values.size))


def materials(
    params, measurement=None, *, count=None, library=DEFAULT_LIBRARY, use_gloss=True, pool_model=None, progress=None
):
    """The materials of a parameters file: a dataset with the label map and one row per material.

    Parameters
    ----------
    params : xarray.Dataset
        Parameters written by :func:`dichroma.estimate` (dims ``line``, ``pixel``, ``wavelength``).
    measurement : xarray.Dataset, optional
        The measurement they were estimated from: each material's gloss is then refitted over
        all its points (:func:`dichroma.materials.pooled.pool`).
    count : int, optional
        The number of materials; default: chosen by the data (ICL).
    library : str or path
        A library of :data:`dichroma.materials.library.LIBRARIES` or a CSV (wavelength, then a
        column per named spectrum).
    use_gloss : bool
        ``False``: segment by the diffuse spectrum alone.
    pool_model : {None, "torrance-sparrow", "microfacet", "ggx"}
        The lobe each material's gloss is pooled under; ``None``: the one most of its points were
        fitted with. ``"microfacet"`` estimates ``n`` from the pooled data even where the points
        were fitted without one (li2007's constant Fresnel, say).
    progress : callable, optional
        Called with 1 after each material's pooled fit.
    """
    require_maps(params)
    points = params.sizes["line"] * params.sizes["pixel"]
    if count is not None and not 1 <= count <= max(1, min(MAX_COUNT, points // MIN_POINTS)):
        raise InputError(
            f"--count must be 1 to {max(1, min(MAX_COUNT, points // MIN_POINTS))} (a material has 3 points at least, "
            f"and {points} points are given), got {count}"
        )
    if pool_model is not None and pool_model not in POOLED_MODELS:
        raise InputError(f"--pool-model must be points, {', '.join(POOLED_MODELS)}; got {pool_model!r}")
    if pool_model is not None and measurement is None:
        raise InputError(f"--pool-model {pool_model} refits the measurement: give it with --measurement")
    library_spectra(library, params["wavelength"].values)  # a wrong library fails before any work
    if measurement is not None:
        check_same_scan(params, measurement)
    label, chi = segment(params, count=count, use_gloss=use_gloss)
    flat = label.ravel()
    wl = np.asarray(params["wavelength"].values, float)
    rd, _ = spectra(params)
    k_count = int(flat.max(initial=-1)) + 1
    mean_rd = np.array([rd[flat == k].mean(axis=0) for k in range(k_count)]).reshape(k_count, wl.size)
    sd_rd = np.array([rd[flat == k].std(axis=0) / np.sqrt((flat == k).sum()) for k in range(k_count)])
    if k_count:
        names, distance, angle, matched, reference = match(mean_rd, wl, library)
    else:
        names, distance, angle, matched, reference = [], [], [], [], np.zeros((0, wl.size))
    point_model = _point_models(params)
    rows = []
    line_index, pixel_index = np.divmod(np.arange(flat.size), params.sizes["pixel"])
    for k in range(k_count):
        members = flat == k
        codes, counts = np.unique(point_model[members], return_counts=True)
        model = pool_model or CODE_MODELS.get(int(codes[np.argmax(counts)]), "torrance-sparrow")
        row = {"model": model, "points": int(members.sum())}
        for key, var in (("rs", "specular_reflectance_point"), ("sigma", "roughness_point")):
            row[key], row[f"{key}_sd"] = _median_and_se(params[var].transpose("line", "pixel").values.ravel()[members])
        row["n"], row["n_sd"], row["n_interval"], row["chi2_per_dof"] = np.nan, np.nan, (np.nan, np.nan), np.nan
        row["pooled"], row["rs_crb"], row["sigma_crb"], row["n_crb"] = False, np.nan, np.nan, np.nan
        row["pooled_points"], row["pooled_status"] = 0, -1
        if measurement is not None and model in POOLED_MODELS:
            fitted = pool(measurement, line_index[members], pixel_index[members], model=model)
            row.update(pooled=True, chi2_per_dof=fitted["chi2_per_dof"], sigma=fitted["sigma"])
            row.update(pooled_points=fitted["points"], pooled_status=fitted["status"])
            row.update(sigma_sd=fitted["sigma_sd"], sigma_crb=fitted["sigma_crb"])
            if model == "torrance-sparrow":
                row.update(rs=fitted["Rs"], rs_sd=fitted["Rs_sd"], rs_crb=fitted["Rs_crb"])
            else:
                row.update(n=fitted["n"], n_sd=fitted["n_sd"], n_crb=fitted["n_crb"], n_interval=fitted["n_interval"])
                row.update(rs=float(fresnel_cos(fitted["n"], 1.0)), rs_sd=np.nan)
            if progress is not None:
                progress(1)
        row["gloss_class"] = gloss_class(row["rs"], row["sigma"], model, row["n"])
        rows.append(row)
    ds = _dataset(params, label, chi, mean_rd, sd_rd, rows, names, distance, angle, matched, library)
    ds["reference_reflectance"] = (
        ("material", "wavelength"),
        reference,
        {"long_name": "the nearest reference's spectrum"},
    )
    return ds


def check_same_scan(params, measurement, parameters_name="the parameters", measurement_name=None):
    """Refuse a measurement of other points or bands than the parameters'; given the measurement's
    file name, warn where the parameters say they were estimated from a file of another name."""
    import warnings

    from ..errors import DichromaWarning

    shown = measurement_name or "the measurement"
    check_same_points(params, measurement, parameters_name, shown)
    if not np.allclose(params["wavelength"].values, measurement["wavelength"].values):
        raise InputError(f"{shown} and {parameters_name} have other wavelengths: not the same scan")
    source = str(params.attrs.get("source", ""))
    if measurement_name is not None and source and not _same_file(source, str(measurement_name)):
        warnings.warn(
            f"{parameters_name} was estimated from {source}, not from {measurement_name}", DichromaWarning, stacklevel=3
        )


def _same_file(a, b):
    """Whether two locations name one file: the same resolved path where both are local files,
    else the same file name."""
    pa, pb = Path(a.rstrip("/")), Path(b.rstrip("/"))
    if pa.exists() and pb.exists():
        return pa.resolve() == pb.resolve()
    return pa.name == pb.name


def _point_models(params):
    shape = (params.sizes["line"] * params.sizes["pixel"],)
    if "model" not in params:
        return np.full(shape, MODEL_CODES.get(params.attrs.get("model", "torrance-sparrow"), 1))
    codes = np.asarray(params["model"].transpose("line", "pixel", ...).values).reshape(shape[0], -1)
    counts = np.stack([(codes == c).sum(axis=1) for c in MODEL_CODES.values()], axis=1)
    return np.array(list(MODEL_CODES.values()))[np.argmax(counts, axis=1)]


def _dataset(params, label, chi, mean_rd, sd_rd, rows, names, distance, angle, matched, library):
    k = len(rows)
    column = lambda key: np.array([row[key] for row in rows], float)  # noqa: E731
    ds = xr.Dataset(
        {
            "label": (
                ("line", "pixel"),
                label.astype(np.int16),
                {"long_name": "material", "flag_meanings": "-1: outlier (fits no material); k >= 0: material k"},
            ),
            "chi2": (("line", "pixel"), chi, {"long_name": "chi-square of the point's features to its material"}),
            "points": ("material", np.array([row["points"] for row in rows], np.int64)),
            "name": ("material", np.array([nm if ok else "unmatched" for nm, ok in zip(names, matched)], dtype=object)),
            "nearest": (
                "material",
                np.array(list(names), dtype=object),
                {"long_name": "nearest reference of the library"},
            ),
            "match_delta_e": (
                "material",
                np.asarray(distance, float),
                {"long_name": "largest CIEDE2000 to the nearest reference under D65, A and F11"},
            ),
            "match_angle": (
                "material",
                np.asarray(angle, float),
                {"long_name": "spectral angle to the nearest reference", "units": "degree"},
            ),
            "gloss_class": ("material", np.array([row["gloss_class"] for row in rows], dtype=object)),
            "model": ("material", np.array([row["model"] for row in rows], dtype=object)),
            "pooled": (
                "material",
                np.array([row["pooled"] for row in rows], bool),
                {"long_name": "gloss refitted over the material's points (else the median of the points' estimates)"},
            ),
            "pooled_points": (
                "material",
                np.array([row["pooled_points"] for row in rows], np.int64),
                {"long_name": "points the gloss was pooled over (a subset spread over the pixels where memory asks)"},
            ),
            "pooled_status": (
                "material",
                np.array([row["pooled_status"] for row in rows], np.int16),
                {
                    "long_name": "status of the pooled fit (POOR_FIT: its points do not share one gloss)",
                    "flag_meanings": "-1: not pooled; " + FitStatus.describe(),
                },
            ),
            "specular_reflectance": ("material", column("rs")),
            "specular_reflectance_sd": ("material", column("rs_sd")),
            "roughness": ("material", column("sigma"), {"units": "degree"}),
            "roughness_sd": ("material", column("sigma_sd"), {"units": "degree"}),
            "specular_reflectance_crb": ("material", column("rs_crb"), _CRB),
            "roughness_crb": ("material", column("sigma_crb"), {"units": "degree", **_CRB}),
            "refractive_index": ("material", column("n")),
            "refractive_index_crb": ("material", column("n_crb"), _CRB),
            "refractive_index_sd": ("material", column("n_sd")),
            "refractive_index_interval": (
                ("material", "bound"),
                np.array([row["n_interval"] for row in rows], float).reshape(k, 2),
                {"long_name": "95% profile-likelihood interval of the pooled n"},
            ),
            "chi2_per_dof": (
                "material",
                column("chi2_per_dof"),
                {"long_name": "chi-square per degree of freedom of the pooled fit"},
            ),
            "diffuse_reflectance": (
                ("material", "wavelength"),
                mean_rd,
                {"long_name": "mean diffuse reflectance of the material's points"},
            ),
            "diffuse_reflectance_sd": (("material", "wavelength"), sd_rd, {"long_name": "standard error of that mean"}),
        },
        coords={
            "line": params["line"].values,
            "pixel": params["pixel"].values,
            "material": np.arange(k),
            "wavelength": ("wavelength", params["wavelength"].values, {"units": "nm"}),
            "bound": ["low", "high"],
        },
        attrs={
            "title": "dichroma materials",
            "software": f"dichroma {__version__}",
            "library": str(library),
            "match_delta_e_limit": MATCH_DELTA_E,
            "match_angle_limit": MATCH_ANGLE,
        },
    )
    return ds


def materials_file(
    parameters,
    output,
    *,
    measurement=None,
    count=None,
    library=DEFAULT_LIBRARY,
    use_gloss=True,
    pool_model=None,
    progress=None,
) -> Path:
    """:func:`materials` of the file ``parameters`` (and ``measurement``), written to ``output`` (``.nc``)."""
    from ..io.store import atomic_write, check_writable_format, load, open_measurement, open_parameters

    output = Path(output)
    if output.suffix.lower() != ".nc":
        raise InputError(f"{output}: materials are written as .nc")
    check_writable_format(output, kind="materials")  # never over a measurement, parameters or truth
    if Path(str(library)).suffix.lower() == ".csv" and not Path(str(library)).is_file():
        raise InputError(f"{library}: no such file")
    params = load(open_parameters(parameters), parameters)
    meas = None if measurement is None else load(open_measurement(measurement), measurement)
    if meas is not None:
        check_same_scan(params, meas, parameters, measurement)
    result = materials(
        params, meas, count=count, library=library, use_gloss=use_gloss, pool_model=pool_model, progress=progress
    )
    if meas is not None:
        result.attrs["measurement"] = str(measurement)
    result.attrs["parameters"] = str(parameters)
    result.attrs["parameters_fingerprint"] = fingerprint(params["diffuse_reflectance"].transpose(*MAP_ORDER).values)
    for name in ("name", "nearest", "gloss_class", "model"):
        result[name] = result[name].astype(str)
    return atomic_write(output, lambda tmp: result.to_netcdf(tmp, engine="h5netcdf"), kind="materials")
