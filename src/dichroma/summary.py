"""What an estimate came to, in a few facts: the status counts, what the data lacked
(saturation flags, finite samples, Zarr chunks) and the medians of the parameters.

:func:`summarize` gathers the facts into a :class:`Summary`; :func:`summary_lines`
says them as lines of text (what ``dichroma estimate`` prints). The HTML report
shows the same status counts (:func:`status_counts`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import xarray as xr

from .io.store import absent_chunks, suffix_of
from .models.reflection import MODEL_CODES
from .status import FitStatus

#: Parameters whose medians a summary gives, with their units.
MEDIANS = (
    ("diffuse_reflectance", ""),
    ("specular_reflectance_point", ""),
    ("roughness_point", "°"),
    ("refractive_index_point", ""),
    ("refractive_index", ""),
)


@dataclass(frozen=True)
class Median:
    """The median of a parameter over its finite values, and of its standard error."""

    name: str
    value: float
    sd: float | None  # None where the parameter has no finite standard error
    unit: str = ""


@dataclass(frozen=True)
class Summary:
    """The facts of an estimate that a person reads first.

    ``invalid`` counts curves with status INVALID_INPUT, or with a joint fit the
    points lost, INVALID_INPUT in every band; ``first_invalid`` is where the first of
    them is, by dim. With a joint fit, ``left_out`` counts the bands that were left out
    of the points fitted on their other bands (INVALID_INPUT in those bands alone),
    ``left_out_points`` those points and ``first_left_out`` the first such band.
    ``absent_chunks`` is ``(absent, total)`` chunks of the measurement's ``reflection``,
    looked up only for a Zarr store where curves are invalid (absent chunks read as NaN).
    """

    source: str
    status: dict[FitStatus, int]
    flat_top: bool  # no `saturated` flags: a flat top of a curve was taken as saturated
    joint: bool
    invalid: int
    first_invalid: dict[str, str] | None
    absent_chunks: tuple[int, int] | None
    medians: tuple[Median, ...]
    n_interval_width: float | None  # median width of the 95 % interval of n, where estimated
    models: dict[str, int] | None = None  # curves per model fitted, where more than one was (model auto)
    left_out: int = 0
    left_out_points: int = 0
    first_left_out: dict[str, str] | None = None


def _coordinate(params, dim, index) -> str:
    """Where ``index`` along ``dim`` is, as a user reads it: the coordinate with its unit
    (``400 nm``) where the dim has one, else the index."""
    if dim not in params.coords:
        return str(int(index))
    value = params[dim].values[index]
    unit = params[dim].attrs.get("units", "")
    return f"{value:g}{' ' + unit if unit else ''}" if np.issubdtype(np.asarray(value).dtype, np.number) else str(value)


def status_counts(params: xr.Dataset) -> dict[FitStatus, int]:
    """Curves per fit status, in the order of the status codes; statuses no curve has are left out."""
    codes, counts = np.unique(np.asarray(params["status"].values).ravel(), return_counts=True)
    return {FitStatus(int(code)): int(count) for code, count in zip(codes, counts)}


def summarize(params: xr.Dataset, measurement: xr.Dataset, *, source=None) -> Summary:
    """The :class:`Summary` of parameters estimated from ``measurement``.

    Parameters
    ----------
    params : xarray.Dataset
        Parameters written by :func:`dichroma.estimate` (in memory or lazily opened).
    measurement : xarray.Dataset
        The measurement they were estimated from (lazily opened is enough).
    source : str or Path, optional
        Where the measurement lives, for the notes and the chunk count of a Zarr
        store; by default the parameters' ``source`` attribute.
    """
    source = str(params.attrs.get("source", "") if source is None else source)
    joint = bool(int(params.attrs.get("joint", 0)))
    invalid = params["status"] == FitStatus.INVALID_INPUT
    left_out = xr.zeros_like(invalid)
    if joint:  # a point is lost where every band is invalid; elsewhere its invalid bands were left out
        lost = invalid.all("wavelength")
        left_out, invalid = invalid & ~lost, lost
    count, bands_out = int(invalid.sum()), int(left_out.sum())
    chunks = absent_chunks(source) if (count or bands_out) and suffix_of(source) == ".zarr" else None
    return Summary(
        source=source,
        status=status_counts(params),
        flat_top="saturated" not in measurement.variables,
        joint=joint,
        invalid=count,
        first_invalid=_first(params, invalid),
        absent_chunks=chunks,
        medians=_medians(params),
        n_interval_width=_interval_width(params),
        models=_model_counts(params),
        left_out=bands_out,
        left_out_points=int(left_out.any("wavelength").sum()) if bands_out else 0,
        first_left_out=_first(params, left_out),
    )


def _first(params, where):
    """Where the first true entry of ``where`` is, by dim (:func:`_coordinate`); None if none is."""
    if not bool(where.any()):
        return None
    return {str(dim): _coordinate(params, dim, i) for dim, i in zip(where.dims, np.argwhere(where.values)[0])}


def _model_counts(params):
    """Curves per model fitted (``model``, SPEC §11), where the file holds more than one."""
    if "model" not in params:
        return None
    codes, counts = np.unique(np.asarray(params["model"].values).ravel(), return_counts=True)
    names = {code: name for name, code in MODEL_CODES.items()}
    found = {names[int(c)]: int(n) for c, n in zip(codes, counts) if int(c) in names}
    return found if len(found) > 1 else None


def _medians(params):
    """:class:`Median` of each of :data:`MEDIANS` in ``params`` with a finite value;
    ``refractive_index`` only where there is no per-point n."""
    medians = []
    for name, unit in MEDIANS:
        if name not in params or (name == "refractive_index" and "refractive_index_point" in params):
            continue
        values = params[name].values
        if not np.isfinite(values).any():
            continue
        sd = params[f"{name}_sd"].values if f"{name}_sd" in params else None
        spread = float(np.nanmedian(sd)) if sd is not None and np.isfinite(sd).any() else None
        medians.append(Median(name, float(np.nanmedian(values)), spread, unit))
    return tuple(medians)


def _interval_width(params):
    """Median width of ``refractive_index_interval``, where n is estimated per band."""
    if "refractive_index_interval" not in params or "refractive_index_point" in params:
        return None
    if not np.isfinite(params["refractive_index"].values).any():
        return None
    width = params["refractive_index_interval"].diff("bound").values
    return float(np.nanmedian(width)) if np.isfinite(width).any() else None


def _at(where: dict[str, str]) -> str:
    return ", ".join(f"{dim} {value}" for dim, value in where.items())


def summary_lines(summary: Summary) -> list[str]:
    """The :class:`Summary` as lines of text: the status counts, notes, then the medians."""
    counts = ", ".join(f"{status.name} {n}" for status, n in summary.status.items())
    lines = [f"status: {counts}"]
    if summary.models:
        lines.append("model: " + ", ".join(f"{name} {n}" for name, n in summary.models.items()))
    if summary.flat_top:
        lines.append(
            f"note: {summary.source} flags no saturated samples ('saturated'); a flat top of two or more equal "
            "maxima of a curve was taken as saturated"
        )
    if summary.left_out and summary.first_left_out is not None:
        lines.append(
            f"note: {summary.left_out} bands of {summary.left_out_points} points hold NaN or ±inf samples in "
            f"{summary.source} and were left out of those points' joint fits (INVALID_INPUT in those bands); "
            f"the points were fitted on their other bands, the first at {_at(summary.first_left_out)}"
        )
    if summary.invalid and summary.first_invalid is not None:
        what = "points hold no band without" if summary.joint else "curves hold"
        lines.append(
            f"note: {summary.invalid} {what} NaN or ±inf samples in {summary.source} and were not fitted "
            f"(INVALID_INPUT), the first at {_at(summary.first_invalid)}"
        )
    if summary.absent_chunks and summary.absent_chunks[0]:
        absent, total = summary.absent_chunks
        lines.append(
            f"note: {absent} of the {total} chunks of 'reflection' are absent from {summary.source}, and "
            "Zarr reads them as NaN: is the store complete (a copy that stopped half-way)?"
        )
    for m in summary.medians:
        spread = f" (median standard error {m.sd:.2g}{m.unit})" if m.sd is not None else ""
        lines.append(f"median {m.name}: {m.value:.4g}{m.unit}{spread}")
        if m.name == "refractive_index" and summary.n_interval_width is not None:
            lines.append(f"median width of the 95 % interval of n: {summary.n_interval_width:.3g}")
    return lines
