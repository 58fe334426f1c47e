"""Command-line interface: one command per stage (DESIGN.md).

Errors a person can act on print one line on stderr and exit with code 2.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from enum import Enum
from pathlib import Path

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table as RichTable

from ._version import __version__
from .errors import DichromaWarning, InputError

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Diffuse and specular reflectance parameters from multi-angle spectral images (Li 2007, and beyond).",
)
out = Console()
err = Console(stderr=True)
_PYTHON_SHOWWARNING = warnings.showwarning


class Threshold(str, Enum):
    mean = "mean"
    half = "half"
    max = "max"


class Aggregate(str, Enum):
    mean = "mean"
    median = "median"


class Method(str, Enum):
    li2007 = "li2007"
    nonlinear = "nonlinear"
    censored = "censored"


class Model(str, Enum):
    torrance_sparrow = "torrance-sparrow"
    microfacet = "microfacet"


class NoiseModel(str, Enum):
    uniform = "uniform"
    multiplicative = "multiplicative"
    gaussian = "gaussian"


class Experiment(str, Enum):
    separation = "separation"
    asymmetric = "asymmetric"
    specular = "specular"
    fresnel = "fresnel"
    all = "all"


def _fail(message: str, code: int = 2) -> None:
    err.print(f"[bold red]error:[/] {escape(message)}", highlight=False, soft_wrap=True)
    raise typer.Exit(code=code)


def _progress() -> Progress:
    return Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=err,
        transient=True,
        disable=not err.is_terminal,  # piped, a bar would leave only blank lines
    )


def _version(value: bool):
    if value:
        out.print(f"dichroma {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version, is_eager=True, help="Print the version and exit."
    ),
):
    """dichroma: reflectance parameters from multi-angle spectral measurements."""


_SHOWN = set()


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """dichroma's warnings as one ``warning:`` line, each text once; others as Python shows them."""
    if issubclass(category, DichromaWarning):
        if str(message) not in _SHOWN:
            _SHOWN.add(str(message))
            err.print(f"[bold yellow]warning:[/] {escape(str(message))}", highlight=False, soft_wrap=True)
    else:
        _PYTHON_SHOWWARNING(message, category, filename, lineno, file, line)


@app.command(name="estimate")
def estimate_command(
    measurement: str = typer.Argument(
        ..., help="Measurement file (.nc or .zarr), SPEC §9; a .zarr may be an fsspec URL (s3://…, file://…)."
    ),
    output: str = typer.Option(
        ..., "-o", "--output", help="Parameters file to write (.nc or .zarr; a .zarr may be an fsspec URL)."
    ),
    threshold: Threshold = typer.Option(Threshold.mean, help="Separation threshold (SPEC §4.1)."),
    fresnel: str = typer.Option("none", help="'none' (F = 1), 'estimate' (n grid 1.3–2.0) or a refractive index."),
    method: Method = typer.Option(
        Method.li2007,
        help="li2007 (the dissertation's separation and log-linear fit), nonlinear (least squares on the "
        "unsaturated samples) or censored (maximum likelihood using saturated samples as lower bounds).",
    ),
    model: Model = typer.Option(
        Model.torrance_sparrow,
        help="torrance-sparrow (SPEC §2) or microfacet (Beckmann, Smith, Fresnel at θd in calibrated units; "
        "estimates n; needs --method nonlinear or censored).",
    ),
    joint: bool = typer.Option(
        False,
        "--joint/--per-wavelength",
        help="Share Rs and σ (and n) across the wavelengths of a point (dielectrics).",
    ),
    memory: str = typer.Option(
        "2GB", help="Memory budget of a .zarr output, streamed block by block (e.g. 2GB, 512MB)."
    ),
    workers: int = typer.Option(1, min=1, help="Local worker processes for a .zarr output (dask.distributed)."),
    scheduler: str | None = typer.Option(
        None,
        envvar="DASK_SCHEDULER_ADDRESS",
        help="Address of a dask.distributed scheduler whose workers estimate the blocks of a .zarr output "
        "(they read MEASUREMENT and write OUTPUT by path or fsspec URL).",
    ),
    floor: float = typer.Option(0.01, help="Relative floor of the specular fit (SPEC §5.2); 0 keeps only noise_sd."),
    aggregate: Aggregate = typer.Option(Aggregate.mean, help="Per-point representative of Rs and σ over wavelengths."),
    specular_threshold: float = typer.Option(
        0.0, help="Residual above which samples join the specular run (SPEC §4.3), reflection units."
    ),
    tol: float = typer.Option(1e-6, help="Relative change of Rd that stops the separation."),
    max_iter: int = typer.Option(100, help="Iteration cap of the separation and of the nonlinear solver."),
):
    """Estimate Rd(λ), Rs, σ (and n) at every point of a measurement, with standard errors."""
    from .estimate import estimate as run_estimate
    from .fitting.api import check_fit_options
    from .io import check_writable_format, open_measurement, open_parameters, save_dataset
    from .io.store import absent_chunks, as_location, load, same_location, suffix_of
    from .status import FitStatus
    from .stream import parse_memory
    from .validation import parse_fresnel, separation_options

    options = dict(
        threshold=threshold.value,
        fresnel=fresnel,
        method=method.value,
        model=model.value,
        joint=joint,
        floor=floor,
        aggregate=aggregate.value,
        specular_threshold=specular_threshold,
        tol=tol,
        max_iter=max_iter,
    )
    measurement, output = as_location(measurement), as_location(output)
    streamed = suffix_of(output) == ".zarr"
    try:
        if same_location(output, measurement):
            raise InputError(f"{output}: the output would overwrite the measurement it is estimated from")
        check_writable_format(output, kind="parameters")
        check_fit_options(method.value, model.value, joint, parse_fresnel(fresnel))  # before any work
        separation_options(threshold.value, specular_threshold, tol, max_iter)
        parse_memory(memory)
        if not streamed and workers > 1:
            raise InputError(
                f"--workers {workers} needs a .zarr output; {output} is estimated in memory, in this process"
            )
        if not streamed and scheduler and scheduler != os.environ.get("DASK_SCHEDULER_ADDRESS"):
            raise InputError(f"--scheduler needs a .zarr output; {output} is estimated in memory, in this process")
        ds = open_measurement(measurement)
        n_curves = int(np.prod([ds["reflection"].sizes[d] for d in ds["reflection"].dims if d != "incidence"]))
        start = time.perf_counter()
        with _progress() as bar:
            # until the first curves are done: a first run on a machine also compiles the kernels (cached after)
            task = bar.add_task("estimating (a first run compiles the kernels, about 20 s)", total=n_curves)

            def advance(n):
                bar.update(task, advance=n, description="estimating")

            if streamed:  # block by block into the store; an interrupted run resumes
                from .stream import estimate_store

                summary = estimate_store(
                    measurement,
                    output,
                    memory=memory,
                    workers=workers,
                    scheduler=scheduler,
                    progress=advance,
                    **options,
                )
            else:
                params = run_estimate(load(ds, measurement), progress=advance, **options).compute()
        if streamed:
            params = open_parameters(output)
            if summary.skipped:
                out.print(f"resumed: {summary.skipped} of {summary.blocks} blocks were already written")
        else:
            params.attrs["source"] = str(measurement)
            save_dataset(params, output)
    except InputError as exc:
        _fail(str(exc))
    except (KeyboardInterrupt, SystemError) as exc:
        # Ctrl-C inside a compiled kernel can come back as a SystemError caused by the KeyboardInterrupt
        if isinstance(exc, SystemError) and not isinstance(exc.__cause__ or exc.__context__, KeyboardInterrupt):
            raise
        if streamed:
            _fail(
                f"interrupted: {output} holds the blocks finished so far; run the same command again to finish",
                code=130,
            )
        _fail("interrupted; nothing was written", code=130)
    elapsed = time.perf_counter() - start
    status = params["status"].values.ravel()
    counts = ", ".join(f"{FitStatus(code).name} {int((status == code).sum())}" for code in np.unique(status))
    out.print(f"{n_curves} curves in {elapsed:.2f} s → {output}")
    out.print(f"status: {counts}")
    if "saturated" not in ds.variables:
        out.print(
            f"note: {measurement} flags no saturated samples ('saturated'); a flat top of two or more equal "
            "maxima of a curve was taken as saturated"
        )
    invalid = params["status"] == FitStatus.INVALID_INPUT
    if joint:  # a point with such a curve is not fitted in any band
        invalid = invalid.any("wavelength")
    if bool(invalid.any()):
        first = dict(zip(invalid.dims, np.argwhere(invalid.values)[0]))
        at = ", ".join(f"{dim}={int(i)}" for dim, i in first.items())
        what = "points hold a curve with" if joint else "curves hold"
        out.print(
            f"note: {int(invalid.sum())} {what} NaN or ±inf samples in {measurement} and were not fitted "
            f"(INVALID_INPUT), the first at {at}"
        )
        if suffix_of(measurement) == ".zarr":
            absent, total = absent_chunks(measurement)
            if absent:
                out.print(
                    f"note: {absent} of the {total} chunks of 'reflection' are absent from {measurement}, and "
                    "Zarr reads them as NaN: is the store complete (a copy that stopped half-way)?"
                )
    for name, unit in (
        ("diffuse_reflectance", ""),
        ("specular_reflectance_point", ""),
        ("roughness_point", "°"),
        ("refractive_index_point", ""),
        ("refractive_index", ""),
    ):
        if name not in params or (name == "refractive_index" and "refractive_index_point" in params):
            continue
        values = params[name].values
        if np.isfinite(values).any():
            sd = params[f"{name}_sd"].values if f"{name}_sd" in params else None
            spread = (
                f" (median standard error {np.nanmedian(sd):.2g}{unit})"
                if sd is not None and np.isfinite(sd).any()
                else ""
            )
            out.print(f"median {name}: {np.nanmedian(values):.4g}{unit}{spread}")
            if name == "refractive_index" and "refractive_index_interval" in params:
                width = params["refractive_index_interval"].diff("bound").values
                out.print(f"median width of the 95 % interval of n: {np.nanmedian(width):.3g}")


def _float_or_file(text: str, wavelengths: np.ndarray, name: str) -> np.ndarray:
    """A number, or a CSV of (wavelength, value) interpolated onto ``wavelengths``."""
    try:
        return np.asarray(float(text))
    except ValueError:
        pass
    from .io.tables import read_spectrum

    path = Path(text)
    if not path.is_file():
        raise InputError(f"--{name}: {text!r} is neither a number nor a CSV file")
    wl, values = read_spectrum(path)
    if wavelengths.min() < wl[0] or wavelengths.max() > wl[-1]:
        raise InputError(f"{path}: covers {wl[0]:g}–{wl[-1]:g} nm, not the requested wavelengths")
    return np.interp(wavelengths, wl, values)


def _range(text: str, name: str) -> np.ndarray:
    """``start:stop:step`` (inclusive stop) or a comma-separated list."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
            if step <= 0 or stop < start:
                raise ValueError
            return start + step * np.arange(int(np.floor((stop - start) / step + 1e-9)) + 1)
        return np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise InputError(f"--{name} must be START:STOP:STEP or a comma-separated list, got {text!r}") from None


def _tilts(text: str, pixels: int) -> np.ndarray:
    """``--tilt``: one angle, or ``LOW:HIGH`` spread linearly across the pixels."""
    try:
        if ":" in text:
            low, high = (float(v) for v in text.split(":"))
            return np.linspace(low, high, pixels)
        return np.asarray(float(text))
    except ValueError:
        raise InputError(f"--tilt must be an angle in degrees or LOW:HIGH, got {text!r}") from None


@app.command()
def synth(
    output: Path = typer.Argument(..., help="Measurement file to write (.nc or .zarr)."),
    rd: str = typer.Option("100", help="Diffuse reflectance: a number or a CSV 'wavelength,value'."),
    rs: float = typer.Option(155.0, help="Specular reflectance Rs."),
    sigma: float = typer.Option(10.0, help="Roughness σ in degrees."),
    n: float | None = typer.Option(None, help="Refractive index for F(n, θi); omit for F = 1."),
    noise: float = typer.Option(
        0.0, help="Noise level: fraction of the peak (uniform), of the value (multiplicative) or SD (gaussian)."
    ),
    noise_model: NoiseModel = typer.Option(NoiseModel.uniform, help="Noise model (SPEC §7)."),
    saturation: float = typer.Option(0.0, help="Saturation level L: clip at (1 − L) × the brightest clean value."),
    tilt: str = typer.Option("0", help="Normal tilt τ in degrees, or LOW:HIGH spread across the pixels."),
    wavelengths: str = typer.Option("400:700:10", help="Wavelengths in nm, START:STOP:STEP or a list."),
    incidence: str = typer.Option("-90:90:0.75", help="Light positions in degrees, START:STOP:STEP or a list."),
    lines: int = typer.Option(4, help="Turntable steps (dim 'line')."),
    pixels: int = typer.Option(5, help="Points along the slit (dim 'pixel')."),
    seed: int = typer.Option(0, help="Seed of the noise."),
    model: Model = typer.Option(
        Model.torrance_sparrow,
        help="torrance-sparrow, or microfacet: the calibrated Beckmann lobe with m = radians(σ), --rs a factor on "
        "it (1: physical) and --n required.",
    ),
    truth: Path | None = typer.Option(None, help="Also write the true parameters here (.nc or .zarr)."),
):
    """Write a synthetic measurement of known parameters."""
    from .io import check_writable_format, save_dataset
    from .synthetic.measurements import measurement

    try:
        check_writable_format(output, kind="measurement")
        if truth is not None:
            check_writable_format(truth, kind="truth")
        wl = _range(wavelengths, "wavelengths")
        tilts = _tilts(tilt, pixels)
        with _progress() as bar:
            bar.add_task("synthesising", total=None)
            ds, true = measurement(
                rd=_float_or_file(rd, wl, "rd"),
                rs=rs,
                sigma=sigma,
                n=n,
                wavelengths=wl,
                incidence=_range(incidence, "incidence"),
                shape=(lines, pixels),
                normal_tilt=tilts,
                noise=noise,
                noise_model=noise_model.value,
                saturation=saturation,
                seed=seed,
                model=model.value,
            )
            save_dataset(ds, output)
            if truth is not None:
                save_dataset(true, truth)
    except InputError as exc:
        _fail(str(exc))
    sizes = " × ".join(f"{d} {s}" for d, s in ds["reflection"].sizes.items())
    out.print(f"wrote {output}: {sizes}; {float(ds['saturated'].mean()):.1%} saturated")


def _print_table(table) -> None:
    out.print(f"[bold]{table.title}[/]", highlight=False)
    for heading, columns, rows in table.parts():
        view = RichTable(title=heading, title_justify="left", title_style="italic")
        for i, name in enumerate(columns):
            view.add_column(name, justify="left" if i == 0 else "right")
        for row in rows:
            view.add_row(*(_cell(v) for v in row))
        out.print(view)
    for note in table.notes:
        out.print(note, style="dim", highlight=False)
    out.print()


def _cell(value) -> str:
    if isinstance(value, str):
        return value
    if isinstance(value, (int, np.integer)):
        return str(value)
    if not np.isfinite(value):
        return "—"
    return f"{value:.3g}" if abs(value) >= 1e4 else f"{value:.2f}" if abs(value) >= 10 else f"{value:.3f}"


@app.command()
def experiment(
    name: Experiment = typer.Argument(Experiment.all, help="Which of the dissertation's experiments (SPEC §7)."),
    draws: int = typer.Option(100, min=2, help="Seeded noise draws for the statistics."),
    seed: int = typer.Option(0, help="Seed of the first draw."),
    json_file: Path | None = typer.Option(None, "--json", help="Also write the tables as JSON here."),
    plot: Path | None = typer.Option(
        None, help="Also plot the errors against saturation (Table 6.1, or the first of 6.2/6.3 run) as a PNG here."
    ),
):
    """Reproduce the dissertation's Tables 5.1, 7.1, 6.1, 6.2 and 6.3."""
    from .synthetic import experiments

    if plot is not None and (plot.suffix.lower() != ".png" or name in (Experiment.separation, Experiment.asymmetric)):
        _fail(f"--plot writes a .png of the saturation tables (experiment specular, fresnel or all); got {plot}")

    names = experiments.EXPERIMENTS if name is Experiment.all else (name.value,)
    tables = []
    with _progress() as bar:
        task = bar.add_task("experiments", total=len(names))
        for each in names:
            tables += experiments.run(each, draws=draws, seed=seed)
            bar.advance(task)
    for table in tables:
        _print_table(table)
    if json_file is not None:
        payload = {
            "draws": draws,
            "seed": seed,
            "software": f"dichroma {__version__}",
            "tables": {t.key: t.as_dict() for t in tables},
        }
        try:
            json_file.parent.mkdir(parents=True, exist_ok=True)
            tmp = json_file.with_name(f".{json_file.name}.tmp")
            tmp.write_text(json.dumps(payload, indent=1, allow_nan=True))
            tmp.replace(json_file)
        except OSError as exc:
            _fail(f"{json_file}: cannot write ({exc.strerror})")
        out.print(f"wrote {json_file}")
    if plot is not None:
        from .appearance.plots import saturation_figure

        saturation_figure(next(t for t in tables if t.key.startswith("6.")), plot)
        out.print(f"wrote {plot}")


@app.command()
def calibrate(
    manifest: Path = typer.Argument(
        ..., help="acquisition.toml of a raw acquisition folder, or the folder (docs/acquisition.md)."
    ),
    output: Path = typer.Option(
        ..., "-o", "--output", help="Measurement file to write (.zarr streams, .nc in memory)."
    ),
    batch: int = typer.Option(8, min=1, help="Captures calibrated and held in memory at once."),
):
    """Calibrate raw ENVI captures into a measurement (SPEC §3)."""
    from .acquisition.calibration import calibrate as run_calibrate
    from .acquisition.manifest import read_manifest

    try:
        total = len(read_manifest(manifest).captures)
        with _progress() as bar:
            task = bar.add_task("calibrating", total=total)
            ds = run_calibrate(manifest, output=output, batch=batch, progress=lambda n: bar.advance(task, n))
    except InputError as exc:
        _fail(str(exc))
    sizes = " × ".join(f"{d} {n}" for d, n in ds["reflection"].sizes.items())
    fit = ds.attrs.get("wavelength_fit_correlation")
    out.print(f"wrote {output}: {sizes}")
    if fit is not None:
        out.print(
            f"wavelength fit: λ = {ds.attrs['wavelength_fit_intercept']:.3f} + "
            f"{ds.attrs['wavelength_fit_slope']:.5f}·row nm, C = {fit:.6f}"
        )
    out.print(
        f"saturation ceiling {ds.attrs['saturation_count']:g} counts ({ds.attrs['saturation_source']}); "
        f"{float(ds['saturated'].mean()):.2%} of samples saturated"
    )
    for note in _calibration_notes(ds.attrs):
        out.print(f"note: {note}")


def _calibration_notes(attrs):
    """What calibration left out or flagged, from the measurement's attributes (docs/acquisition.md)."""
    if "unused_filters" in attrs:
        yield f"filters left out of the wavelength fit: {attrs['unused_filters']}"
    if "white_saturated_rows" in attrs:
        yield (
            f"the white reference reached the ceiling at {attrs['white_saturated_rows']} (pixel, sensor row) pairs; "
            "every sample calibrated with them is flagged saturated"
        )
    if "invalid_white_rows" in attrs:
        yield (
            f"{attrs['invalid_white_rows']} (pixel, sensor row) pairs have no white signal above the dark; "
            "they are left out of their bands' averages"
        )
    if "invalid_white_bands" in attrs:
        yield (
            f"{attrs['invalid_white_bands']} (pixel, band) pairs have no sensor row of usable white signal; "
            "their values are NaN, and the estimate marks those curves INVALID_INPUT"
        )
    if "dropped_bands_nm" in attrs:
        bands = np.atleast_1d(attrs["dropped_bands_nm"])
        yield f"bands without usable white signal in any pixel, dropped: {', '.join(f'{b:g}' for b in bands)} nm"


class SimObject(str, Enum):
    cylinder = "cylinder"
    teacup = "teacup"


@app.command()
def simulate(
    output: Path = typer.Argument(..., help="Folder to write the raw acquisition into."),
    object: SimObject = typer.Option(SimObject.cylinder, "--object", help="The simulated object."),
    lines: int = typer.Option(24, min=1, help="Turntable steps."),
    pixels: int = typer.Option(24, min=1, help="Points along the slit."),
    light_step: float = typer.Option(0.75, help="Step of the light positions from −90° to 90°, degrees."),
    seed: int = typer.Option(0, help="Seed of the sensor noise."),
):
    """Write raw ENVI captures of a realistic object, and its truth.nc."""
    from .synthetic.captures import simulate as run_simulate

    try:
        total = int(round(180 / light_step)) + 1 if light_step > 0 else 0
        with _progress() as bar:
            task = bar.add_task("simulating", total=total)
            manifest = run_simulate(
                output,
                obj=object.value,
                lines=lines,
                pixels=pixels,
                light_step=light_step,
                seed=seed,
                progress=lambda n: bar.advance(task, n),
            )
    except InputError as exc:
        _fail(str(exc))
    out.print(f"wrote {manifest} and {output / 'truth.nc'}")


@app.command()
def demo(
    output: Path = typer.Argument(Path("dichroma-demo"), help="Folder for every file the demo makes."),
    object: SimObject = typer.Option(SimObject.cylinder, "--object", help="The simulated object."),
    lines: int = typer.Option(24, min=1, help="Turntable steps."),
    pixels: int = typer.Option(24, min=1, help="Points along the slit."),
    seed: int = typer.Option(0, help="Seed of the sensor noise."),
):
    """Simulate a raw scan, calibrate it, estimate it and score the result against the truth."""
    from .appearance.scoring import SCORE_RANGE
    from .demo import run

    tasks = {}
    try:
        with _progress() as bar:

            def progress(stage, n, total):
                if stage not in tasks:
                    tasks[stage] = bar.add_task(stage, total=total)
                bar.advance(tasks[stage], n)

            result, paths = run(output, obj=object.value, lines=lines, pixels=pixels, seed=seed, progress=progress)
    except InputError as exc:
        _fail(str(exc))
    view = RichTable(
        title=f"Recovered vs true parameters per patch ({object.value}, seed {seed})", title_justify="left"
    )
    for name in (
        "colour",
        "material",
        "points",
        f"Rd err % ({SCORE_RANGE[0]:g}–{SCORE_RANGE[1]:g} nm)",
        "ΔE2000 (D65)",
        "Rs err % (median)",
        "σ err % (median)",
    ):
        view.add_column(name, justify="left" if name in ("colour", "material") else "right")
    for row in result.patches:
        view.add_row(*(_cell(v) for v in row))
    out.print(view)
    out.print(
        f"wavelength fit C = {result.wavelength_fit_correlation:.6f}; "
        f"{result.saturated_fraction:.2%} of samples saturated"
    )
    out.print(
        f"{result.rd_points}: Rd error {100 * result.matte_rd_error:.2f} % "
        f"(mean |est − true| / mean true, {SCORE_RANGE[0]:g}–{SCORE_RANGE[1]:g} nm)"
    )
    out.print(f"all points: mean ΔE2000 under D65 {result.mean_delta_e:.2f}")
    out.print(
        f"{result.gloss_points or 'glossy points'}: median σ error {100 * result.glossy_sigma_error:.2f} %, "
        f"median Rs error {100 * result.glossy_rs_error:.2f} %"
    )
    for name, path in paths.items():
        out.print(f"{name}: {path}")


class Kind(str, Enum):
    cylinder = "cylinder"
    opened = "opened"
    diffuse = "diffuse"
    rs = "rs"
    sigma = "sigma"
    status = "status"


class Tone(str, Enum):
    clip = "clip"
    reinhard = "reinhard"
    none = "none"


@app.command()
def render(
    parameters: str = typer.Argument(
        ..., help="Parameters file (.nc or .zarr) from dichroma estimate; a .zarr may be an fsspec URL."
    ),
    output: Path = typer.Option(..., "-o", "--output", help="PNG to write (8-bit sRGB)."),
    kind: Kind = typer.Option(
        Kind.cylinder,
        help="cylinder (3-D view), opened (opened-up scan at --light-deg), "
        "diffuse (diffuse colour), or a map: rs, sigma, status.",
    ),
    illuminant: str = typer.Option(
        "D65", help="E, D65, A, F2, F11, LED-B3 (any colour-science name) or a CSV 'wavelength,power'."
    ),
    light_deg: float = typer.Option(30.0, help="Light position from the camera direction, degrees."),
    view_deg: float = typer.Option(0.0, help="Turntable angle facing the camera (cylinder), degrees."),
    tone: Tone = typer.Option(Tone.reinhard, help="Tone reproduction of highlights beyond the display range."),
    exposure: float = typer.Option(0.0, help="Exposure in stops, before tone mapping."),
    adapt: bool = typer.Option(False, help="White-balance to the illuminant (CAT02) instead of showing its colour."),
    width: int = typer.Option(
        360, min=8, help="Width of the picture in pixels (opened and diffuse: about, as each point becomes a square)."
    ),
    linear: Path | None = typer.Option(None, help="Also write linear sRGB as a 16-bit PNG here."),
):
    """Picture an estimated object under any light (SPEC §8)."""
    from .appearance import render as pictures
    from .appearance.colorimetry import illuminant_spd
    from .io import open_parameters
    from .io.store import load

    try:
        if output.suffix.lower() != ".png" or (linear is not None and linear.suffix.lower() != ".png"):
            raise InputError(f"{output if output.suffix.lower() != '.png' else linear}: pictures are written as .png")
        for option, value in (("--light-deg", light_deg), ("--view-deg", view_deg), ("--exposure", exposure)):
            if not np.isfinite(value):
                raise InputError(f"{option} must be a finite number, got {value}")
        if abs(light_deg) > 180:
            raise InputError(f"--light-deg must be an angle within [-180, 180] degrees, got {light_deg:g}")
        if linear is not None and linear.resolve() == output.resolve():
            raise InputError(f"{linear}: --linear and -o name the same file; give the linear picture its own name")
        if width > 4096:
            raise InputError(f"--width {width} is more than 4096 pixels")
        if linear is not None and kind.value in ("rs", "sigma", "status"):
            raise InputError("--linear writes the radiance of a picture; maps (--kind rs, sigma, status) have none")
        illuminant_spd(illuminant)
        params = load(open_parameters(parameters), parameters)
        maps = {"rs": "specular_reflectance_point", "sigma": "roughness_point", "status": "status"}
        if kind.value in maps:
            from .appearance.plots import parameter_map

            parameter_map(params, maps[kind.value], output)
        else:
            options = dict(illuminant=illuminant, tone=tone.value, exposure=exposure, adapt=adapt, linear=True)
            if kind is Kind.cylinder:
                rgb, xyz = pictures.cylinder(params, light_deg=light_deg, view_deg=view_deg, width=width, **options)
            else:
                rgb, xyz = pictures.opened_up(params, light_deg=None if kind is Kind.diffuse else light_deg, **options)
            # an opened-up scan has a pixel per point: blown up to about --width, each point a square
            upscale = 1 if kind is Kind.cylinder else max(1, round(width / rgb.shape[1]))
            pictures.save_png(rgb, output, upscale=upscale)
            if linear is not None:
                from .appearance.colorimetry import xyz_to_srgb

                radiance = xyz_to_srgb(xyz, illuminant, tone="none", encode=False, adapt=adapt)
                pictures.save_png16(np.repeat(np.repeat(radiance, upscale, 0), upscale, 1), linear)
    except InputError as exc:
        _fail(str(exc))
    out.print(f"wrote {output}" + (f" and {linear}" if linear else ""))


@app.command()
def report(
    measurement: str = typer.Argument(..., help="Measurement file (.nc or .zarr; a .zarr may be an fsspec URL)."),
    parameters: str = typer.Argument(..., help="Parameters file estimated from it (likewise)."),
    output: Path = typer.Option(..., "-o", "--output", help="HTML file to write (self-contained)."),
    truth: str | None = typer.Option(None, help="truth.nc of a simulated scan: adds errors and ΔE2000."),
):
    """Write one self-contained HTML report: pictures, figures, per-region parameters."""
    from .appearance import report as reports
    from .io import open_measurement, open_parameters
    from .io.store import load

    try:
        if output.suffix.lower() not in (".html", ".htm"):
            raise InputError(f"{output}: the report is written as .html")
        m = open_measurement(measurement)  # lazy: the report reads a few curves and one mean
        p = load(open_parameters(parameters), parameters)
        t = load(open_parameters(truth), truth) if truth is not None else None
        source = str(p.attrs.get("source", ""))
        if source and Path(source.rstrip("/")).name != Path(str(measurement).rstrip("/")).name:
            warnings.warn(
                f"{parameters} was estimated from {source}, not from {measurement}", DichromaWarning, stacklevel=1
            )
        with _progress() as bar:
            bar.add_task("writing the report", total=None)
            reports.write(
                output,
                m,
                p,
                t,
                sources={
                    "measurement": str(measurement),
                    "parameters": str(parameters),
                    "truth": str(truth) if truth else "",
                },
            )
    except InputError as exc:
        _fail(str(exc))
    out.print(f"wrote {output}")


def main() -> None:
    """Entry point of the ``dichroma`` console script: :class:`~dichroma.errors.DichromaWarning`
    as ``warning:`` lines, each once."""
    with warnings.catch_warnings():
        warnings.simplefilter("always", DichromaWarning)  # _show_warning keeps each text once
        warnings.showwarning = _show_warning
        app(prog_name="dichroma")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
