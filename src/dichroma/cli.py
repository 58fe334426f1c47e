"""Command-line interface: one command per stage, each parsing, one library call and printing
(DESIGN.md). Errors a person can act on print one line on stderr and exit with code 2."""

import sys
import warnings
from contextlib import contextmanager
from enum import Enum
from pathlib import Path

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn
from rich.table import Table as RichTable
from rich.text import Text

from ._version import __version__
from .acquisition.calibration import BATCH_BYTES as CALIBRATION_BATCH_BYTES
from .appearance.colorimetry import CSV_ROWS, NAMED, TONES
from .appearance.export import FORMATS
from .appearance.render import KINDS
from .errors import DichromaWarning, InputError
from .estimate import AGGREGATES
from .fitting import DEFAULT_METHOD, METHODS, MODELS
from .li2007.separation import THRESHOLDS
from .materials.pooled import POOLED_MODELS
from .stream import streams
from .synthetic.captures import OBJECTS
from .synthetic.experiments import EXPERIMENTS, format_cell
from .synthetic.measurements import GLOSS_MODELS, NOISE_MODELS

app = typer.Typer(
    add_completion=False,
    no_args_is_help=True,
    help="Diffuse and specular reflectance parameters from multi-angle spectral images (Li 2007, and beyond).",
)
# Markup, emoji codes and highlighting off: file names, fields and messages are the user's
# text, printed as they are (an output named '[/]r.html' or ':x:' stays literal); lines are not
# wrapped, so a printed path can be copied whole.
out = Console(markup=False, emoji=False, highlight=False, soft_wrap=True)
err = Console(stderr=True, markup=False, emoji=False, highlight=False, soft_wrap=True)
_PYTHON_SHOWWARNING = warnings.showwarning


def _choices(name, values):
    """A choice type for typer from one of the library's collections (its keys, for a mapping)."""
    return Enum(name, {v: v for v in tuple(values)}, type=str)


def _described(mapping):
    """The help of a choice: each name with what the library says it does."""
    return "; ".join(f"{name}: {what}" for name, what in mapping.items()) + "."


Threshold = _choices("Threshold", THRESHOLDS)
Aggregate = _choices("Aggregate", AGGREGATES)
Method = _choices("Method", METHODS)
Model = _choices("Model", MODELS)
NoiseModel = _choices("NoiseModel", NOISE_MODELS)
Experiment = _choices("Experiment", (*EXPERIMENTS, "all"))
SimObject = _choices("SimObject", OBJECTS)
GlossModel = _choices("GlossModel", GLOSS_MODELS)
PoolModel = _choices("PoolModel", ("points", *POOLED_MODELS))
Kind = _choices("Kind", KINDS)
Tone = _choices("Tone", TONES)
Format = _choices("Format", FORMATS)


def _fail(message: str, code: int = 2) -> None:
    err.print(Text.assemble(("error:", "bold red"), " ", message))
    raise typer.Exit(code=code)


@contextmanager
def _reported(output=None):
    """An :class:`InputError` inside as one ``error:`` line on stderr and exit code 2, and Ctrl-C as
    one line and exit code 130: with ``output`` (being estimated) saying what was kept. Inside a
    compiled kernel Ctrl-C can come back as a chain of SystemErrors caused by the KeyboardInterrupt
    (other SystemErrors are raised). Every writer renames its output into place once complete
    (:func:`dichroma.io.store.atomic_write`), except a streamed ``.zarr`` estimate, which is
    marked incomplete until done and resumes."""
    try:
        yield
    except InputError as exc:
        _fail(str(exc))
    except (KeyboardInterrupt, SystemError) as exc:
        if isinstance(exc, SystemError) and not _interrupted(exc):
            raise
        if output is None:
            _fail("interrupted", code=130)
        kept = f"interrupted: {output} holds the blocks finished so far; run the same command again to finish"
        _fail(kept if streams(output) else "interrupted; nothing was written", code=130)


def _interrupted(exc: BaseException) -> bool:
    """Whether a KeyboardInterrupt lies anywhere in the causes of ``exc``: Numba wraps one raised
    in a compiled kernel in a SystemError for each frame it crosses."""
    seen: set[int] = set()
    link: BaseException | None = exc
    while link is not None and id(link) not in seen:
        if isinstance(link, KeyboardInterrupt):
            return True
        seen.add(id(link))
        link = link.__cause__ or link.__context__
    return False


def _progress() -> Progress:
    columns = (TextColumn("{task.description}", markup=False), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    # piped, a bar would leave only blank lines
    return Progress(*columns, TimeRemainingColumn(), console=err, transient=True, disable=not err.is_terminal)


def _version(value: bool):
    if value:
        out.print(f"dichroma {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(False, "--version", callback=_version, is_eager=True, help="Print the version."),
):
    """dichroma: reflectance parameters from multi-angle spectral measurements."""


_SHOWN: set[str] = set()


def _show_warning(message, category, filename, lineno, file=None, line=None):
    """dichroma's warnings as one ``warning:`` line, each text once; others as Python shows them."""
    if issubclass(category, DichromaWarning):
        if str(message) not in _SHOWN:
            _SHOWN.add(str(message))
            err.print(Text.assemble(("warning:", "bold yellow"), " ", str(message)))
    else:
        _PYTHON_SHOWWARNING(message, category, filename, lineno, file, line)


@app.command(name="estimate")
def estimate_command(
    measurement: str = typer.Argument(..., help="Measurement (.nc or .zarr, SPEC §9); a .zarr may be an fsspec URL."),
    output: str = typer.Option(..., "-o", "--output", help="Parameters to write (.nc, or .zarr: streamed, resumable)."),
    threshold: Threshold = typer.Option(Threshold("mean"), help="Separation threshold (SPEC §4.1)."),
    fresnel: str = typer.Option("none", help="'none' (F = 1), 'estimate' (n grid 1.3–2.0) or a refractive index."),
    method: Method = typer.Option(Method(DEFAULT_METHOD), help=_described(METHODS)),
    model: Model = typer.Option(
        Model("torrance-sparrow"),
        help=_described(MODELS) + " (every model but torrance-sparrow: method nonlinear or censored).",
    ),
    joint: bool = typer.Option(False, "--joint/--per-wavelength", help="Share Rs, σ (and n) over a point's bands."),
    memory: str = typer.Option("2GB", help="Memory budget of a .zarr output, streamed block by block (e.g. 512MB)."),
    workers: int = typer.Option(1, min=1, help="Local worker processes for a .zarr output (dask.distributed)."),
    scheduler: str | None = typer.Option(
        None, envvar="DASK_SCHEDULER_ADDRESS", help="A dask.distributed scheduler whose workers estimate a .zarr."
    ),
    floor: float = typer.Option(0.01, help="Relative floor of the specular fit (SPEC §5.2); 0 keeps only noise_sd."),
    aggregate: Aggregate = typer.Option(Aggregate("mean"), help="Per-point Rs and σ from the bands' values."),
    specular_threshold: float = typer.Option(0.0, help="Residual that joins the specular run (SPEC §4.3)."),
    tol: float = typer.Option(1e-6, help="Relative change of Rd that stops the separation."),
    max_iter: int = typer.Option(100, help="Iteration cap of the separation and of the nonlinear solver."),
):
    """Estimate Rd(λ), Rs, σ (and n) at every point of a measurement, with standard errors."""
    from .stream import estimate_file
    from .summary import summarize, summary_lines

    options = dict(threshold=threshold.value, fresnel=fresnel, method=method.value, model=model.value, joint=joint)
    options.update(floor=floor, aggregate=aggregate.value, specular_threshold=specular_threshold, tol=tol)
    options.update(max_iter=max_iter, memory=memory, workers=workers, scheduler=scheduler)
    with _reported(output), _progress() as bar:
        # until the first curves are done: a first run on a machine also compiles the kernels (cached after)
        task = bar.add_task("estimating (a first run compiles the kernels: up to a minute, cached after)", total=None)

        def advance(n, total):
            bar.update(task, advance=n, total=total, **({"description": "estimating"} if n else {}))

        run = estimate_file(measurement, output, progress=advance, **options)
        summary = summarize(run.params, run.measurement, source=run.source)
    if run.stream is not None and run.stream.skipped:
        out.print(f"resumed: {run.stream.skipped} of {run.stream.blocks} blocks were already written")
    if run.stream is not None and run.stream.restarted:
        out.print(
            f"note: {output} held an unfinished estimate of another job (another measurement, other options or "
            "--memory, another dichroma); it was not resumed but estimated again from the start"
        )
    out.print(f"{run.curves} curves in {run.seconds:.2f} s → {run.output}")
    out.print("\n".join(summary_lines(summary)))


@app.command()
def synth(
    output: Path = typer.Argument(..., help="Measurement file to write (.nc or .zarr)."),
    rd: str = typer.Option("100", help="Diffuse reflectance: a number or a CSV 'wavelength,value'."),
    rs: float = typer.Option(155.0, help="Specular reflectance Rs."),
    sigma: float = typer.Option(10.0, help="Roughness σ in degrees."),
    n: float | None = typer.Option(None, help="Refractive index for F(n, θi); omit for F = 1."),
    noise: float = typer.Option(0.0, help="Noise: fraction of the peak (uniform), of the value, or SD (gaussian)."),
    noise_model: NoiseModel = typer.Option(NoiseModel("uniform"), help="Noise model (SPEC §7)."),
    saturation: float = typer.Option(0.0, help="Saturation level L: clip at (1 − L) × the brightest clean value."),
    tilt: str = typer.Option("0", help="Normal tilt τ in degrees, or LOW:HIGH spread across the pixels."),
    wavelengths: str = typer.Option("400:700:10", help="Wavelengths in nm, START:STOP:STEP or a list."),
    incidence: str = typer.Option("-90:90:0.75", help="Light positions in degrees, START:STOP:STEP or a list."),
    lines: int = typer.Option(4, help="Turntable steps (dim 'line')."),
    pixels: int = typer.Option(5, help="Points along the slit (dim 'pixel')."),
    seed: int = typer.Option(0, help="Seed of the noise."),
    model: GlossModel = typer.Option(GlossModel("torrance-sparrow"), help="microfacet: m = radians(σ), --n needed."),
    truth: Path | None = typer.Option(None, help="Also write the true parameters here (.nc or .zarr)."),
    material: Path | None = typer.Option(None, help="A measured BRDF (*_rgb.bsdf) instead of the model."),
):
    """Write a synthetic measurement of known parameters, or of a measured material."""
    from .io.tables import parse_range, parse_tilts, value_or_spectrum
    from .synthetic.files import write_measurement

    options = dict(rs=rs, sigma=sigma, n=n, shape=(lines, pixels), noise=noise, noise_model=noise_model.value)
    options.update(saturation=saturation, seed=seed, model=model.value)
    with _reported():
        wl = parse_range(wavelengths, "wavelengths")
        options.update(rd=value_or_spectrum(rd, wl, "rd"), wavelengths=wl, normal_tilt=parse_tilts(tilt, pixels))
        options.update(incidence=parse_range(incidence, "incidence"))
        with _progress() as bar:
            bar.add_task("synthesising", total=None)
            ds, _ = write_measurement(output, truth=truth, material=material, **options)
    sizes = " × ".join(f"{d} {s}" for d, s in ds["reflection"].sizes.items())
    also = f" and the truth {truth}" if truth else ""
    out.print(f"wrote {output}: {sizes}; {float(ds['saturated'].mean()):.1%} saturated{also}")


def _print_table(table) -> None:
    out.print(table.title, style="bold")
    for heading, columns, rows in table.parts():
        _print_rows(columns, rows, title=heading, title_style="italic")
    for note in table.notes:
        out.print(note, style="dim")
    out.print()


def _print_rows(columns, rows, *, text_columns=1, **title) -> None:
    """A rich table: the first ``text_columns`` columns left-aligned, numbers right-aligned."""
    view = RichTable(title_justify="left", **title)
    for i, name in enumerate(columns):
        view.add_column(name, justify="left" if i < text_columns else "right")
    for row in rows:
        view.add_row(*(format_cell(v) for v in row))
    out.print(view)


@app.command()
def experiment(
    name: Experiment = typer.Argument(Experiment("all"), help="Which of the dissertation's experiments (SPEC §7)."),
    draws: int = typer.Option(100, min=2, help="Seeded noise draws for the statistics."),
    seed: int = typer.Option(0, help="Seed of the first draw."),
    json_file: Path | None = typer.Option(None, "--json", help="Also write the tables as JSON here."),
    plot: Path | None = typer.Option(None, help="Also plot the errors against saturation (Table 6.x) as PNG here."),
):
    """Reproduce the dissertation's Tables 5.1, 7.1, 6.1, 6.2 and 6.3."""
    from .appearance.plots import PNG_SIGNATURE, saturation_figure
    from .io.store import check_can_write
    from .synthetic import experiments

    with _reported(), _progress() as bar:
        experiments.check_plot(plot, name.value)
        # where the results go is checked before the experiment's minutes, not after
        if json_file is not None:
            check_can_write(json_file)
        if plot is not None:
            check_can_write(plot, PNG_SIGNATURE)
        task = bar.add_task("experiments", total=None)
        progress = lambda n, total: bar.update(task, advance=n, total=total)
        tables = experiments.run(name.value, draws=draws, seed=seed, progress=progress)
    for table in tables:
        _print_table(table)
    with _reported():
        if json_file is not None:
            out.print(f"wrote {experiments.write_json(tables, json_file, draws=draws, seed=seed)}")
        if plot is not None:
            saturation_figure(next(t for t in tables if t.key.startswith("6.")), plot)
            out.print(f"wrote {plot}")


@app.command()
def calibrate(
    manifest: Path = typer.Argument(..., help="acquisition.toml of a raw acquisition, or its folder."),
    output: Path = typer.Option(..., "-o", "--output", help="Measurement to write (.zarr streams, .nc in memory)."),
    batch: int | None = typer.Option(
        None,
        min=1,
        help="Turntable lines calibrated and held in memory at once, of every capture "
        f"(default: as many as hold {CALIBRATION_BATCH_BYTES // 1_000_000} MB of raw counts, one at least).",
    ),
):
    """Calibrate raw ENVI captures into a measurement (SPEC §3)."""
    from .acquisition import calibration, findings

    with _reported(), _progress() as bar:
        task = bar.add_task("calibrating", total=None)
        ds = calibration.calibrate(
            manifest, output=output, batch=batch, progress=lambda n, total: bar.update(task, total=total, advance=n)
        )
    out.print(f"wrote {output}: {' × '.join(f'{d} {n}' for d, n in ds['reflection'].sizes.items())}")
    out.print("\n".join(findings.calibration_lines(ds)))


@app.command()
def simulate(
    output: Path = typer.Argument(..., help="Folder to write the raw acquisition into."),
    object: SimObject = typer.Option(SimObject("cylinder"), "--object", help="The simulated object."),
    lines: int = typer.Option(24, min=1, help="Turntable steps."),
    pixels: int = typer.Option(24, min=1, help="Points along the slit."),
    light_step: float = typer.Option(0.75, help="Step of the light positions from −90° to 90°, degrees."),
    seed: int = typer.Option(0, help="Seed of the sensor noise."),
    material: Path | None = typer.Option(None, help="A cylinder of a measured BRDF (*_rgb.bsdf): no truth.nc."),
    gloss_model: GlossModel = typer.Option(
        GlossModel("torrance-sparrow"), help="The surfaces' lobe: Gaussian, or Beckmann microfacet with n = 1.5."
    ),
):
    """Write raw ENVI captures of a realistic object, and its truth.nc; or of a measured material."""
    from .synthetic import captures

    options = dict(obj=object.value, material=material, lines=lines, pixels=pixels, light_step=light_step, seed=seed)
    options.update(gloss_model=gloss_model.value)
    with _reported(), _progress() as bar:
        task = bar.add_task("simulating", total=captures.light_positions(light_step).size if light_step > 0 else 0)
        manifest = captures.simulate(output, progress=lambda n: bar.advance(task, n), **options)
    out.print(f"wrote {manifest}" + ("" if material else f" and {output / 'truth.nc'}"))


@app.command()
def demo(
    output: Path = typer.Argument(Path("dichroma-demo"), help="Folder for every file the demo makes."),
    object: SimObject = typer.Option(SimObject("cylinder"), "--object", help="The simulated object."),
    lines: int = typer.Option(24, min=1, help="Turntable steps."),
    pixels: int = typer.Option(24, min=1, help="Points along the slit."),
    seed: int = typer.Option(0, help="Seed of the sensor noise."),
):
    """Simulate a raw scan, calibrate it, estimate it and score the result against the truth."""
    from .demo import run, score_columns, score_lines

    tasks = {}
    with _reported(), _progress() as bar:

        def progress(stage, n, total):
            if stage not in tasks:
                tasks[stage] = bar.add_task(stage, total=total)
            bar.advance(tasks[stage], n)

        result, paths = run(output, obj=object.value, lines=lines, pixels=pixels, seed=seed, progress=progress)
    title = f"Recovered vs true parameters per patch ({object.value}, seed {seed})"
    _print_rows(score_columns(), result.patches, text_columns=2, title=title)
    out.print("\n".join(score_lines(result) + [f"{name}: {path}" for name, path in paths.items()]))


@app.command()
def render(
    parameters: str = typer.Argument(..., help="Parameters (.nc or .zarr) from dichroma estimate; or a .zarr URL."),
    output: Path = typer.Option(..., "-o", "--output", help="PNG to write (8-bit sRGB)."),
    kind: Kind = typer.Option(Kind("cylinder"), help="3-D view, opened-up scan, diffuse colour, or a map."),
    illuminant: str = typer.Option(
        "D65", help=f"{', '.join(NAMED)} (colour-science) or a CSV 'wavelength,power' of {CSV_ROWS} rows at least."
    ),
    light_deg: float = typer.Option(30.0, help="Light position from the camera direction, degrees."),
    view_deg: float = typer.Option(0.0, help="Turntable angle facing the camera (cylinder), degrees."),
    tone: Tone = typer.Option(Tone("reinhard"), help="Tone reproduction of highlights beyond the display range."),
    exposure: float = typer.Option(0.0, help="Exposure in stops, before tone mapping."),
    adapt: bool = typer.Option(False, help="White-balance to the illuminant (CAT02) instead of showing its colour."),
    width: int = typer.Option(360, min=8, help="Width in pixels (opened, diffuse: about; each point a square)."),
    linear: Path | None = typer.Option(None, help="Also write linear sRGB as a 16-bit PNG here."),
):
    """Picture an estimated object under any light (SPEC §8)."""
    from .appearance.render import render_file

    options = dict(kind=kind.value, illuminant=illuminant, light_deg=light_deg, view_deg=view_deg)
    options.update(tone=tone.value, exposure=exposure, adapt=adapt, width=width, linear=linear)
    with _reported():
        render_file(parameters, output, **options)
    out.print(f"wrote {output}" + (f" and {linear}" if linear else ""))


@app.command()
def view(
    parameters: str = typer.Argument(..., help="Parameters (.nc or .zarr) from dichroma estimate; or a .zarr URL."),
    output: Path = typer.Option(Path("viewer.html"), "-o", "--output", help="HTML page to write (self-contained)."),
    measurement: str | None = typer.Option(None, help="The measurement estimated: its geometry goes into the page."),
    illuminant: list[str] = typer.Option(
        [], help=f"An illuminant besides {', '.join(NAMED)} (a name or CSV); repeatable."
    ),
):
    """Write the interactive viewer: one HTML page that relights the object with WebGL2."""
    from .appearance.viewer import view_file

    with _reported():
        path = view_file(parameters, output, measurement=measurement, illuminants=illuminant)
    out.print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


@app.command()
def export(
    parameters: str = typer.Argument(..., help="Parameters (.nc or .zarr) from dichroma estimate; or a .zarr URL."),
    format: Format = typer.Option(..., "--format", help="exr: maps; gltf: a .glb; mitsuba: a scene folder."),
    output: Path = typer.Option(..., "-o", "--output", help="The .glb, or the folder (exr, mitsuba) to write."),
    illuminant: str = typer.Option("D65", help="The diffuse texture's colour (gltf, mitsuba) and Mitsuba's light."),
    light_deg: float = typer.Option(30.0, help="Light position from the camera direction, degrees."),
    view_deg: float = typer.Option(0.0, help="Turntable angle facing the camera, degrees."),
    width: int = typer.Option(360, help="Width of the Mitsuba film, pixels (its height as render frames it)."),
):
    """Hand the parameters to other renderers: OpenEXR maps, glTF 2.0, a Mitsuba 3 scene."""
    from .appearance.export import export_file

    options = dict(format=format.value, illuminant=illuminant, light_deg=light_deg, view_deg=view_deg, width=width)
    with _reported():
        written = export_file(parameters, output, **options)
    out.print(f"wrote {len(written)} file{'s' * (len(written) != 1)}: " + ", ".join(str(p) for p in written))


@app.command(name="materials")
def materials_command(
    parameters: str = typer.Argument(..., help="Parameters (.nc or .zarr) from dichroma estimate; or a .zarr URL."),
    output: Path = typer.Option(..., "-o", "--output", help="The materials file to write (.nc)."),
    measurement: str | None = typer.Option(None, help="The measurement estimated: each material's gloss is pooled."),
    count: str = typer.Option("auto", help="The number of materials, or auto (chosen by the data, ICL)."),
    library: str = typer.Option("ColorChecker N Ohta", help="Reference spectra: a colour-science set or a CSV."),
    gloss: bool = typer.Option(True, help="--no-gloss: tell materials by their diffuse spectrum alone."),
    pool_model: PoolModel = typer.Option(
        PoolModel("points"), help="The lobe pooled: the points' own, or another (microfacet estimates n)."
    ),
):
    """Which points are the same material, what it is, and its gloss pooled over its points."""
    from .materials import materials_file
    from .materials.summary import material_lines

    if count != "auto" and not (count.isascii() and count.isdigit() and int(count) >= 1):
        raise typer.BadParameter(
            f"expected a number of materials, 1 or more, or auto; got {count!r}", param_hint="--count"
        )
    number = None if count == "auto" else int(count)
    with _reported(), _progress() as bar:
        task = bar.add_task("pooling each material's gloss", total=None)
        path = materials_file(
            parameters,
            output,
            measurement=measurement,
            count=number,
            library=library,
            use_gloss=gloss,
            pool_model=None if pool_model.value == "points" else pool_model.value,
            progress=lambda n: bar.advance(task, n),
        )
    out.print("\n".join(material_lines(path)))


@app.command()
def report(
    measurement: str = typer.Argument(..., help="Measurement file (.nc or .zarr; a .zarr may be an fsspec URL)."),
    parameters: str = typer.Argument(..., help="Parameters file estimated from it (likewise)."),
    output: Path = typer.Option(..., "-o", "--output", help="HTML file to write (self-contained)."),
    truth: str | None = typer.Option(None, help="truth.nc of a simulated scan: adds errors and ΔE2000."),
    materials: str | None = typer.Option(None, help="The file dichroma materials wrote: adds its section."),
):
    """Write one self-contained HTML report: pictures, figures, per-region parameters."""
    from .appearance.report import report_file

    with _reported(), _progress() as bar:
        bar.add_task("writing the report", total=None)
        report_file(measurement, parameters, output, truth=truth, materials=materials)
    out.print(f"wrote {output}")


def _quiet_unraisable(unraisable) -> None:
    """h5netcdf's ``File`` that failed to open a damaged file raises again when collected
    (its ``close`` reads state the failed open never set); the open's own failure was
    already reported as an ``error:`` line, so that echo is dropped. Anything else is
    reported as Python does."""
    source = unraisable.object  # the File, or its close() method or function
    for module in (getattr(source, "__module__", None), type(source).__module__):
        if isinstance(module, str) and module.startswith("h5netcdf"):
            return
    sys.__unraisablehook__(unraisable)


def main() -> None:
    """Entry point of the ``dichroma`` script: each :class:`DichromaWarning` text once, as a ``warning:`` line."""
    sys.unraisablehook = _quiet_unraisable
    with warnings.catch_warnings():
        warnings.simplefilter("always", DichromaWarning)  # _show_warning keeps each text once
        warnings.showwarning = _show_warning
        app(prog_name="dichroma")


if __name__ == "__main__":  # pragma: no cover
    main()
