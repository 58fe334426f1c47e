"""The dissertation's synthetic experiments (SPEC §7): Tables 5.1, 7.1, 6.1,
6.2 and 6.3, each for one seeded draw in the dissertation's layout and, beside
it, statistics over many seeded draws.

Errors are relative, in percent. The single-draw columns use the
dissertation's ``|true − est|/true``; the statistics use the signed
``(est − true)/true`` so that a bias shows its direction.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from .._version import __version__
from ..errors import InputError
from ..fitting.api import fit_specular, separate
from ..io.store import atomic_write
from ..models.reflection import fresnel
from .measurements import DISSERTATION_INCIDENCE, curves

EXPERIMENTS = ("separation", "asymmetric", "specular", "fresnel")
#: Additive uniform noise within ±5 % of the peak (Sec. 5.2, 6.1.2).
NOISE = 0.05
LEVELS = np.round(np.arange(0.0, 0.91, 0.1), 1)
#: Tilt of the asymmetric protocol (the dissertation does not state its own).
ASYMMETRIC_TILT = 10.0

# Published single-draw figures "with noise" (Li 2007), for the comparison column.
# Table key -> Rd per threshold (5.1, 7.1) or columns of the published table (6.x).
PUBLISHED: dict[str, Any] = {
    "5.1": {"max": 100.78, "half": 100.86, "mean": 100.54},
    "7.1": {"max": 101.28, "half": 101.11, "mean": 100.54},
    "6.1": (
        [254.05, 254.49, 253.61, 254.58, 254.35, 245.55, 266.29, 268.33, 258.32, 232.95],
        [10.06, 10.06, 10.05, 10.06, 10.06, 10.10, 10.14, 10.15, 10.10, 9.97],
    ),
    "6.2": (
        [239.67, 238.92, 237.04, 234.67, 235.58, 227.19, 245.86, 247.15, 242.20, 144.36],
        [9.95, 9.94, 9.93, 9.91, 9.91, 9.85, 10.00, 10.00, 9.98, 9.22],
    ),
    "6.3": (
        [243.81, 243.05, 264.96, 262.48, 263.41, 254.06, 274.71, 275.89, 270.12, 161.00],
        [9.95, 9.94, 9.92, 9.90, 9.91, 9.85, 9.99, 10.00, 9.98, 9.22],
        [1.30, 1.30, 1.96, 1.97, 1.96, 1.97, 1.96, 1.96, 1.95, 1.95],
    ),
}


@dataclass
class Table:
    """One experiment table: a title, column names and rows of values.

    ``groups`` splits the columns for display into named parts, each shown
    with the first (row-label) column: the dissertation's layout, the
    statistics over draws, the published figures.
    """

    key: str
    title: str
    columns: list
    rows: list
    notes: list = field(default_factory=list)
    groups: list = field(default_factory=list)

    def as_dict(self):
        return {"title": self.title, "columns": self.columns, "rows": self.rows, "notes": self.notes}

    def parts(self):
        """``(heading, columns, rows)`` per display group (one part if no groups)."""
        groups = self.groups or [("", self.columns[1:])]
        for heading, names in groups:
            picks = [0] + [self.columns.index(n) for n in names]
            yield heading, [self.columns[i] for i in picks], [[row[i] for i in picks] for row in self.rows]


def relative_error(estimate, true):
    """Signed relative error in percent, ``100·(est − true)/true``."""
    return 100.0 * (np.asarray(estimate, dtype=float) - true) / true


def spread(errors):
    """Mean, SD (ddof=1) and median of errors over draws, NaN-aware, and the number of failed draws."""
    errors = np.asarray(errors, dtype=float)
    good = errors[np.isfinite(errors)]
    if good.size == 0:
        return [float("nan")] * 3 + [int(errors.size)]
    sd = float(np.std(good, ddof=1)) if good.size > 1 else float("nan")
    return [float(np.mean(good)), sd, float(np.median(good)), int(errors.size - good.size)]


def _single(values):
    return float(np.asarray(values).reshape(-1)[0])


def separation_table(draws=100, seed=0, normal_tilt=0.0) -> Table:
    """Table 5.1 (``normal_tilt=0``) or Table 7.1 (tilted, given the tilt).

    ``Rd, Rs, σ = 100, 155, 10``, ``F = G = 1``; estimated Rd per threshold, for
    the noiseless curve and under ±5 % uniform noise.
    """
    key = "5.1" if normal_tilt == 0 else "7.1"
    rng = np.random.default_rng(seed)
    clean = curves(rd=100.0, rs=155.0, sigma=10.0, normal_tilt=normal_tilt)
    noisy = curves(rd=100.0, rs=155.0, sigma=10.0, normal_tilt=normal_tilt, size=draws, noise=NOISE, seed=rng)
    rows = []
    for threshold in ("max", "half", "mean"):
        exact = separate(clean.reflection, DISSERTATION_INCIDENCE, threshold=threshold, normal_tilt=normal_tilt)
        est = separate(noisy.reflection, DISSERTATION_INCIDENCE, threshold=threshold, normal_tilt=normal_tilt)
        rd = est.diffuse_reflectance
        rows.append(
            [threshold, _single(exact.diffuse_reflectance), _single(rd)]
            + spread(relative_error(rd, 100.0))[:3]
            + [float(np.median(est.iterations)), PUBLISHED[key][threshold]]
        )
    what = "centrosymmetrical" if normal_tilt == 0 else f"asymmetrical (τ = {normal_tilt:g}°, given)"
    return Table(
        key,
        f"Table {key}: estimated Rd from {what} curves (true Rd, Rs, σ = 100, 155, 10)",
        [
            "threshold",
            "Rd without noise",
            "Rd with noise (1 draw)",
            "err % mean",
            "err % SD",
            "err % median",
            "iterations (median)",
            "Li 2007 with noise",
        ],
        rows,
        [f"Noise: uniform within ±5 % of the peak, {draws} seeded draws (seed {seed}); err = (est − true)/true."],
        [
            (
                "the dissertation's layout, one draw",
                ["Rd without noise", "Rd with noise (1 draw)", "Li 2007 with noise"],
            ),
            (f"over {draws} draws", ["err % mean", "err % SD", "err % median", "iterations (median)"]),
        ],
    )


def _specular_rows(clean_kw, draws, seed, truth, *, fresnel_fit=None, peak_scale=None):
    """Rows over the saturation levels for Tables 6.1–6.3."""
    rows = []
    for i, level in enumerate(LEVELS):
        # One stream per level: the first draw of every row is the same whatever ``draws`` is.
        rng = np.random.default_rng([seed, i])
        clean = curves(**clean_kw, saturation=float(level), order="dissertation")
        noisy = curves(**clean_kw, saturation=float(level), order="dissertation", size=draws, noise=NOISE, seed=rng)
        exact = fit_specular(clean.reflection, DISSERTATION_INCIDENCE, saturated=clean.saturated, fresnel=fresnel_fit)
        est = fit_specular(
            noisy.reflection,
            DISSERTATION_INCIDENCE,
            saturated=noisy.saturated,
            noise_sd=noisy.noise_sd,
            fresnel=fresnel_fit,
        )
        rs_exact, rs = exact.specular_reflectance, est.specular_reflectance
        if peak_scale is not None:  # report Rs·F(n̂, 0°), the peak, comparable with 255
            rs_exact, rs = rs_exact * peak_scale(exact), rs * peak_scale(est)
        rs_err, sigma_err = relative_error(rs, truth[0]), relative_error(est.roughness, truth[1])
        row = [f"{level:.0%}", _single(rs_exact), _single(exact.roughness)]
        if fresnel_fit == "estimate":
            row.append(_single(exact.refractive_index))
        row += [_single(rs), abs(_single(rs_err)), _single(est.roughness), abs(_single(sigma_err))]
        if fresnel_fit == "estimate":
            row.append(_single(est.refractive_index))
        row += spread(rs_err)[:3] + spread(sigma_err)
        if fresnel_fit == "estimate":
            n = est.refractive_index
            fitted = np.isfinite(est.refractive_index)
            low, high = est.refractive_index_interval[fitted, 0], est.refractive_index_interval[fitted, 1]
            finite = n[np.isfinite(n)]
            row += [
                float(np.median(finite)) if finite.size else float("nan"),
                float(np.std(finite, ddof=1)) if finite.size > 1 else float("nan"),
                float(np.mean((low <= 1.5) & (1.5 <= high))) if fitted.any() else float("nan"),
                float(np.mean((low <= 1.3) | (high >= 2.0))) if fitted.any() else float("nan"),
            ]
        row += [col[i] for col in PUBLISHED[_specular_key(clean_kw, fresnel_fit)]]
        rows.append(row)
    return rows


def _specular_key(clean_kw, fresnel_fit):
    if fresnel_fit == "estimate":
        return "6.3"
    return "6.2" if clean_kw.get("n") is not None else "6.1"


_STATS = [
    "Rs err % mean",
    "Rs err % SD",
    "Rs err % median",
    "σ err % mean",
    "σ err % SD",
    "σ err % median",
    "failed draws",
]
_LAYOUT = ["Rs no noise", "σ no noise", "Rs", "Rs |err| %", "σ", "σ |err| %"]


def _groups(draws, layout=_LAYOUT, published=("Li 2007 Rs", "Li 2007 σ"), extra=()):
    groups = [
        ("the dissertation's layout: without noise | with noise, one draw", list(layout)),
        (f"over {draws} draws, with noise", list(_STATS)),
    ]
    if extra:
        groups.append((f"n over {draws} draws", list(extra)))
    groups.append(("published by Li (2007), one draw with noise", list(published)))
    return groups


def specular_table(draws=100, seed=0) -> Table:
    """Table 6.1: Rs and σ of specular-only curves at saturation levels 0–90 %."""
    rows = _specular_rows(dict(rd=0.0, rs=255.0, sigma=10.0), draws, seed, (255.0, 10.0))
    return Table(
        "6.1",
        "Table 6.1: Rs and σ from saturated specular curves (true Rs, σ = 255, 10; F = G = 1)",
        ["saturation", "Rs no noise", "σ no noise", "Rs", "Rs |err| %", "σ", "σ |err| %"]
        + _STATS
        + ["Li 2007 Rs", "Li 2007 σ"],
        rows,
        [
            f"Noise: uniform within ±5 % of 255, added after clipping (the dissertation's order); {draws} draws "
            f"(seed {seed}). The 1-draw columns are the first draw; err = (est − true)/true in the statistics."
        ],
        _groups(draws),
    )


def _fresnel_curve():
    # 255·F(1.5, θi)/F(1.5, 0)·exp(−(α/σ)²): the model with Rs = 255/F(1.5, 0).
    return dict(rd=0.0, rs=255.0 / float(fresnel(1.5, 0.0)), sigma=10.0, n=1.5)


def fresnel_tables(draws=100, seed=0) -> list[Table]:
    """Tables 6.2 (fit with F = 1) and 6.3 (n from the grid) on Fresnel curves."""
    kw = _fresnel_curve()
    note = (
        f"Curves 255·F(1.5, θi)/F(1.5, 0°)·exp(−(α/σ)²), clipped at (1 − level)·255, then ±5 % uniform noise; "
        f"{draws} draws (seed {seed})."
    )
    t62 = Table(
        "6.2",
        "Table 6.2: Rs and σ fitted with F = 1 to Fresnel curves (true peak 255, σ = 10, n = 1.5)",
        ["saturation", "Rs no noise", "σ no noise", "Rs", "Rs |err| %", "σ", "σ |err| %"]
        + _STATS
        + ["Li 2007 Rs", "Li 2007 σ"],
        _specular_rows(kw, draws, seed, (255.0, 10.0)),
        [note],
        _groups(draws),
    )
    scale = lambda res: fresnel(res.refractive_index, 0.0)  # noqa: E731
    t63 = Table(
        "6.3",
        "Table 6.3: n, Rs and σ by the n grid 1.3–2.0 (true n = 1.5, σ = 10; "
        "Rs reported as the peak Rs·F(n̂, 0°), true 255)",
        ["saturation", "Rs no noise", "σ no noise", "n no noise", "Rs", "Rs |err| %", "σ", "σ |err| %", "n"]
        + _STATS
        + ["n median", "n SD", "interval covers 1.5", "interval hits grid end", "Li 2007 Rs", "Li 2007 σ", "Li 2007 n"],
        _specular_rows(kw, draws, seed, (255.0, 10.0), fresnel_fit="estimate", peak_scale=scale),
        [
            note,
            "n is nearly unidentifiable under noise with Rs free (SPEC §6): see how often the 95 % profile "
            "interval reaches the ends of the grid.",
        ],
        _groups(
            draws,
            ["Rs no noise", "σ no noise", "n no noise", "Rs", "Rs |err| %", "σ", "σ |err| %", "n"],
            ("Li 2007 Rs", "Li 2007 σ", "Li 2007 n"),
            ("n median", "n SD", "interval covers 1.5", "interval hits grid end"),
        ),
    )
    return [t62, t63]


def run(name="all", draws=100, seed=0, *, progress=None) -> list[Table]:
    """Tables of one experiment (or ``"all"``), in the dissertation's order.

    ``progress(done, total)`` is called with 1 and the number of experiments after each."""
    builders = {
        "separation": lambda: [separation_table(draws, seed)],
        "asymmetric": lambda: [separation_table(draws, seed, ASYMMETRIC_TILT)],
        "specular": lambda: [specular_table(draws, seed)],
        "fresnel": lambda: fresnel_tables(draws, seed),
    }
    names = EXPERIMENTS if name == "all" else (name,)
    tables = []
    for n in names:
        tables += builders[n]()
        if progress is not None:
            progress(1, len(names))
    return tables


def check_plot(path, name) -> None:
    """Raise :class:`InputError` unless ``path`` is a ``.png`` and experiment ``name`` has
    saturation tables to plot (:func:`dichroma.appearance.plots.saturation_figure`); ``None`` passes."""
    if path is not None and (Path(path).suffix.lower() != ".png" or name in ("separation", "asymmetric")):
        raise InputError(
            f"--plot writes a .png of the saturation tables (experiment specular, fresnel or all); got {path}"
        )


def format_cell(value) -> str:
    """A value of a table as text: as it is for text and integers, "—" where not finite,
    else with 3 significant digits at most (2 decimals from 10, 3 below)."""
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)):
        return str(value)
    if not np.isfinite(value):
        return "—"
    return f"{value:.3g}" if abs(value) >= 1e4 else f"{value:.2f}" if abs(value) >= 10 else f"{value:.3f}"


def write_json(tables, path, *, draws, seed):
    """Write ``tables`` (of :func:`run`) as JSON to ``path`` atomically, with the draws,
    the seed and the software that made them; NaN stays ``NaN``."""
    payload = {
        "draws": draws,
        "seed": seed,
        "software": f"dichroma {__version__}",
        "tables": {t.key: t.as_dict() for t in tables},
    }
    text = json.dumps(payload, indent=1, allow_nan=True)
    return atomic_write(path, lambda tmp: tmp.write_text(text))
