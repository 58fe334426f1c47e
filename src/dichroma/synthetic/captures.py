"""Raw acquisitions of realistic objects from known parameters (issue 3).

Writes an acquisition folder in the format of docs/acquisition.md: ENVI
captures of a cylinder on a turntable under a light swinging from −90° to 90°,
seen by a line-scan spectrograph with a monochrome CCD, with dark frames, a
white reference, interference-filter frames and the true parameters.

The physics, in order: measured surface reflectances (ColorChecker spectra
shipped with colour-science) → the dichromatic model (SPEC §2) in calibrated
units → times a halogen light (CIE illuminant A), the sensor's sensitivity
(weak in the blue) and an exposure that fills 70 % of the range with the white
board → photon shot noise, dark offset with fixed pattern, read noise → the
full-well plateau, below the 12-bit ADC maximum → integer counts.

Or, in place of the model, a measured material (an RGL ``*_rgb.bsdf`` file through
Mitsuba 3, :mod:`dichroma.synthetic.materials`) covering the whole cylinder: its three
channels seen as a spectrum that is constant between the steps of :func:`rgb_channels`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import xarray as xr

from .._version import __version__
from ..acquisition.envi import write_cube
from ..errors import InputError
from ..models.geometry import is_lit
from ..models.reflection import dichromatic, fresnel, lambert, microfacet
from .materials import material_curves, rgb_channels
from .measurements import GLOSS_MODELS
from .metamers import metamer_spectra
from .metamers import names as metamer_names

OBJECTS = ("cylinder", "teacup", "metamers")
#: Output grid of the manifest and of truth.nc (SPEC §3.4 default).
OUTPUT_GRID = np.arange(380.0, 781.0, 5.0)
#: Interference filters of the dissertation's wavelength fit (Sec. 4.2), nm.
FILTERS = (449.1, 500.0, 601.2, 702.0)


@dataclass(frozen=True)
class Sensor:
    """A monochrome CCD behind an imaging spectrograph (counts, electrons, nm)."""

    rows: int = 320
    first_row_nm: float = 360.7  # λ = a + b·p: the map the wavelength fit must recover
    row_step_nm: float = 1.5
    row_curvature_nm: float = 0.0  # λ = a + b·p + c·p²: a sensor whose map is not a line
    bit_depth: int = 12
    full_well: float = 3950.0  # the plateau where highlights clip, below 2^12 − 1 = 4095
    full_well_spread: float = 0.0  # each photosite's full well within ± this fraction of full_well (uniform)
    dark_offset: float = 64.0
    fixed_pattern_sd: float = 2.0
    read_noise: float = 4.0  # counts SD
    electrons_per_count: float = 4.0
    white_fill: float = 0.7  # white board at the brightest wavelength, fraction of the range

    def wavelengths(self):
        p = np.arange(self.rows)
        return self.first_row_nm + self.row_step_nm * p + self.row_curvature_nm * p**2

    def full_wells(self, pixels, seed=0):
        """The full well of each photosite ``(pixels, rows)``, in counts: ``full_well`` everywhere, or
        spread by ``full_well_spread`` (a soft plateau, as on real CCDs), drawn from ``seed``."""
        if self.full_well_spread == 0:
            return np.full((pixels, self.rows), self.full_well)
        spread = np.random.default_rng([seed, 1]).uniform(-1.0, 1.0, (pixels, self.rows))
        return self.full_well * (1.0 + self.full_well_spread * spread)

    def sensitivity(self, wavelengths):
        """Relative spectral sensitivity of a silicon CCD: peaks near 620 nm, weak in the
        blue; under illuminant A the signal at 400 nm is about 3.5 % of its peak."""
        return np.exp(-(((np.asarray(wavelengths) - 620.0) / 220.0) ** 2))


def _spectra(wavelengths):
    """Reflectance spectra by name (ColorChecker, N. Ohta) and illuminant A, at ``wavelengths``."""
    import colour

    chart = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
    sample = lambda sd: np.interp(wavelengths, sd.wavelengths, sd.values)  # noqa: E731  (constant beyond the data)
    spectra = {name: sample(sd) for name, sd in chart.items()} | metamer_spectra(wavelengths)
    return spectra, sample(colour.SDS_ILLUMINANTS["A"])


def ptfe_reflectance(wavelengths):
    """A PTFE-like white: about 0.99, dropping slightly towards the violet."""
    return 0.99 - 0.04 * np.exp(-(np.asarray(wavelengths) - 360.0) / 40.0)


CYLINDER_COLOURS = ("red", "green", "blue", "yellow", "magenta", "cyan")
TEACUP_COLOURS = ("white 9.5 (.05 D)", "purplish blue", "moderate red", "orange yellow", "foliage")
MATERIALS = {0: "matte paper", 1: "glossy paper", 2: "glue", 3: "glaze"}
# Specular reflectance (calibrated units) and roughness (degrees) of each material.
GLOSS = {0: (0.06, 11.0), 1: (10.0, 4.0), 2: (0.9, 6.0)}
#: The index of the microfacet lobe ``simulate --gloss-model microfacet`` gives the surfaces.
MICROFACET_INDEX = 1.5


def scene(obj, lines, pixels):
    """Per-point colour names, material codes, Rs and σ of an object (lines × pixels)."""
    line, pixel = np.meshgrid(np.arange(lines), np.arange(pixels), indexing="ij")
    if obj == "cylinder":
        # Check patterns of six colours around the cylinder; matte and glossy paper in bands up its height.
        patch_l, patch_p = max(1, lines // 6), max(1, pixels // 4)
        colour = (line // patch_l + pixel // patch_p) % 6
        names = np.array(CYLINDER_COLOURS)[colour]
        material = (pixel // patch_p) % 2
        glued = np.isin(line, [patch_l - 1, 3 * patch_l + 1]) & (material == 0)  # a few strips of glue
        material = np.where(glued, 2, material)
        rs = np.vectorize(lambda m: GLOSS[m][0])(material).astype(float)
        sigma = np.vectorize(lambda m: GLOSS[m][1])(material).astype(float)
    elif obj == "teacup":
        # A glazed cup: a painted pattern on a white body, the glaze thinning towards the foot.
        band = (pixel * 5 // max(pixels, 1)).clip(0, 4)
        wave = (np.sin(2 * np.pi * line / max(lines, 1) * 2) > 0).astype(int)
        colour = np.where(band % 2 == 1, 1 + (band // 2 + wave) % 4, 0)
        names = np.array(TEACUP_COLOURS)[colour]
        material = np.full(line.shape, 3)
        height = pixel / max(pixels - 1, 1)
        rs = 0.6 + 2.4 * (1 - height)
        sigma = 3.0 + 4.0 * height
    elif obj == "metamers":
        # Eight patches around the cylinder, four metameric pairs (metamers.py): the first of
        # each pair on matte paper, its partner, the same colour under D65, on glossy paper.
        patch = (line * len(metamer_names()) // max(lines, 1)).clip(0, len(metamer_names()) - 1)
        names = np.array(metamer_names())[patch]
        material = patch % 2
        rs = np.vectorize(lambda m: GLOSS[m][0])(material).astype(float)
        sigma = np.vectorize(lambda m: GLOSS[m][1])(material).astype(float)
    else:
        raise InputError(f"object must be one of {', '.join(OBJECTS)}, got {obj!r}")
    return names, material, rs, sigma


def light_positions(light_step) -> np.ndarray:
    """The simulator's light positions θL in degrees: from −90° to 90° every ``light_step``."""
    return np.round(np.arange(-90.0, 90.0 + 1e-9, light_step), 6)


def simulate(
    out_dir,
    *,
    obj="cylinder",
    material=None,
    lines=24,
    pixels=24,
    light_step=0.75,
    seed=0,
    sensor: Sensor = Sensor(),
    progress=None,
    gloss_model="torrance-sparrow",
) -> Path:
    """Write a raw acquisition folder and ``truth.nc``; return the manifest's path.

    Parameters
    ----------
    out_dir : str or Path
        Folder to write (created; existing files of the same names are replaced,
        and captures of an earlier simulation there are removed).
    obj : {"cylinder", "teacup", "metamers"}
    material : str or Path, optional
        A measured material (an RGL ``*_rgb.bsdf`` file, read by Mitsuba 3:
        ``pip install 'dichroma[measured]'``) instead of the object's own surfaces:
        a cylinder of it (``obj`` must be ``"cylinder"``), every point facing the
        camera, sampled as :func:`dichroma.synthetic.materials.material_curves`.
        Each sensor row sees the channel of :func:`rgb_channels` (blue below 506.5 nm,
        green to 580 nm, red above): a piecewise-constant spectrum, not a measured
        one. It has no model parameters, so there is no ``truth.nc`` (an earlier
        one there is removed).
    lines, pixels : int
        Turntable steps and points along the slit.
    light_step : float
        Step of the light positions from −90° to 90°, degrees.
    seed : int
    progress : callable, optional
        Called with 1 after each capture written.
    gloss_model : {"torrance-sparrow", "microfacet"}
        The lobe of the object's surfaces: the Gaussian lobe of SPEC §2 (``Rs``, ``σ`` of each
        material), or the calibrated Beckmann microfacet lobe of
        :func:`dichroma.models.reflection.microfacet` with ``m = radians(σ)`` and the index
        :data:`MICROFACET_INDEX` (a dielectric whose gloss gives away its ``n``); the truth then
        holds that index and ``Rs = F(n, 0°)``.
    """
    if lines < 1 or pixels < 1:
        raise InputError(f"lines and pixels must be at least 1, got {lines} and {pixels}")
    if not 0 < light_step <= 45:
        raise InputError(f"light_step must be in (0, 45] degrees, got {light_step}")
    if gloss_model not in GLOSS_MODELS:
        raise InputError(f"gloss_model must be one of {', '.join(GLOSS_MODELS)}, got {gloss_model!r}")
    if material is not None and obj != "cylinder":
        raise InputError(f"a measured material covers a cylinder; the object must be 'cylinder', got {obj!r}")
    incidence = light_positions(light_step)
    # Before any file is written: the material's curves (E = π f cos θi of a point facing the camera)
    measured = None if material is None else material_curves(material, incidence, 0.0)  # (3, J)
    # its name, for the manifest's first line and the captures' ENVI description: printable, no braces
    name = "".join(c if c.isprintable() and c not in "{}" else "_" for c in Path(material or "").name)
    out = Path(out_dir)
    for folder in (out / "captures", out / "references", out, *out.parents):  # the nearest that exists
        if folder.exists():
            if not folder.is_dir():
                raise InputError(f"{folder}: is a file; the simulation writes the folder {out} there")
            if folder in (out, *out.parents):
                break
    for stale in (out / "captures").glob("light_[0-9][0-9][0-9].*"):  # an earlier simulation's
        stale.unlink()
    if measured is not None:
        (out / "truth.nc").unlink(missing_ok=True)  # no model parameters: an earlier truth would mislead
    rng = np.random.default_rng(seed)
    rows_nm = sensor.wavelengths()
    spectra, light = _spectra(rows_nm)
    response = light * sensor.sensitivity(rows_nm)  # L(λ)·S(λ) per row
    white = ptfe_reflectance(rows_nm)
    exposure = sensor.white_fill * (2**sensor.bit_depth - 1) / (response * white).max()
    names, kinds, rs, sigma = scene(obj, lines, pixels)
    rd_rows = np.stack([spectra[n] for n in names.ravel()]).reshape(lines, pixels, -1)
    fixed_pattern = rng.normal(0.0, sensor.fixed_pattern_sd, (pixels, sensor.rows))
    full_wells = sensor.full_wells(pixels, seed)

    def counts(reflection):
        """Raw counts of a scene of calibrated reflection values ``(lines, pixels, rows)``."""
        electrons = np.maximum(reflection, 0.0) * response * exposure * sensor.electrons_per_count
        signal = rng.poisson(electrons) / sensor.electrons_per_count
        raw = sensor.dark_offset + fixed_pattern + signal + rng.normal(0.0, sensor.read_noise, signal.shape)
        raw = np.minimum(raw, full_wells)
        return np.clip(np.rint(raw), 0, 2**sensor.bit_depth - 1).astype(np.uint16)

    entries = []
    channel = None if measured is None else rgb_channels(rows_nm)  # the channel each sensor row sees
    about = {} if measured is None else {"description": f"simulated capture of {name}"}
    for j, theta in enumerate(incidence):
        # Each point of the measured line faces the camera (τ = 0); the model of SPEC §2 per row,
        # or the material's channel of each row.
        if measured is not None:
            e = np.broadcast_to(measured[channel, j], (lines, pixels, sensor.rows))
        elif gloss_model == "microfacet":
            lobe = microfacet(np.array([theta]), np.radians(sigma), MICROFACET_INDEX)  # (lines, pixels, 1)
            e = lambert(np.array(theta), rd_rows) + lobe
        else:
            e = dichromatic(np.array([theta]), rd_rows, rs[..., None], sigma[..., None])[..., 0]
        if not is_lit(theta):
            e = np.zeros_like(e)
        path = write_cube(out / "captures" / f"light_{j:03d}.hdr", counts(e), interleave="bil", extra=about)
        entries.append((float(theta), path.relative_to(out)))
        if progress is not None:
            progress(1)

    board = np.broadcast_to(white, (16, pixels, sensor.rows))
    write_cube(out / "references" / "white.hdr", counts(board), interleave="bil")
    for k in range(2):
        write_cube(out / "references" / f"dark_{k}.hdr", counts(np.zeros((16, pixels, sensor.rows))), interleave="bil")
    fwhm = 10.0
    for centre in FILTERS:
        transmission = np.exp(-0.5 * ((rows_nm - centre) / (fwhm / 2.3548)) ** 2)
        write_cube(
            out / "references" / f"filter_{centre:g}.hdr",
            counts(np.broadcast_to(white * transmission, (8, pixels, sensor.rows))),
            interleave="bil",
        )
    csv = out / "references" / "ptfe.csv"
    grid = np.arange(350.0, 851.0, 5.0)
    csv.write_text(
        "# wavelength_nm,reflectance\n" + "".join(f"{w:g},{r:.5f}\n" for w, r in zip(grid, ptfe_reflectance(grid)))
    )

    manifest = out / "acquisition.toml"
    what = f"a {obj}" if measured is None else f"a cylinder of the measured material {name}"
    manifest.write_text(_manifest_text(what, sensor, incidence, light_step, entries, lines))
    if measured is None:
        truth = _truth(obj, names, kinds, rs, sigma, lines, pixels)
        if gloss_model == "microfacet":
            f0 = float(fresnel(MICROFACET_INDEX, 0.0))
            truth["refractive_index"][:] = MICROFACET_INDEX
            truth["specular_reflectance"][:] = f0
            truth["specular_reflectance_point"][:] = f0
            truth.attrs["gloss_model"] = "microfacet"
        truth.to_netcdf(out / "truth.nc", engine="h5netcdf")
    return manifest


def _manifest_text(what, sensor, incidence, light_step, entries, lines):
    text = [
        f"# Simulated by dichroma {__version__}: {what} on a turntable (docs/acquisition.md).",
        "",
        "[instrument]",
        'sensor = "simulated monochrome CCD behind an imaging spectrograph"',
        f"bit_depth = {sensor.bit_depth}",
        'saturation_count = "auto"   # the sensor clips at its full well, below 2^bit_depth - 1',
        "",
        "[geometry]",
        f"light_positions = {{ start = {incidence[0]:g}, stop = {incidence[-1]:g}, step = {light_step:g} }}",
        "view_angle = 0.0",
        f"turntable_step = {360.0 / lines:g}   # one revolution",
        'shape = "cylinder"',
        "radius = 40.0",
        "normal_tilt = 0.0   # every point of the measured line faces the camera",
        "",
        "[dark]",
        'files = ["references/dark_0.hdr", "references/dark_1.hdr"]',
        "",
        "[white]",
        'file = "references/white.hdr"',
        "light = 0.0",
        'reflectance = "references/ptfe.csv"',
        "",
        "[wavelength]",
        "filters = [",
        *[f'  {{ file = "references/filter_{c:g}.hdr", centre = {c:g} }},' for c in FILTERS],
        "]",
        "",
        "[output]",
        "start = 380.0",
        "stop = 780.0",
        "step = 5.0",
        "smoothing = 1",
        "",
    ]
    for theta, path in entries:
        text += ["[[capture]]", f"light = {theta:g}", f'file = "{path.as_posix()}"', ""]
    return "\n".join(text)


def _truth(obj, names, material, rs, sigma, lines, pixels):
    spectra, _ = _spectra(OUTPUT_GRID)
    rd = np.stack([spectra[n] for n in names.ravel()]).reshape(lines, pixels, -1)
    per_wl = lambda a: np.broadcast_to(a[..., None], rd.shape).copy()  # noqa: E731
    point = ("line", "pixel")
    dims = point + ("wavelength",)
    palette = sorted(set(names.ravel()))
    return xr.Dataset(
        {
            "diffuse_reflectance": (dims, rd),
            "specular_reflectance": (dims, per_wl(rs)),
            "roughness": (dims, per_wl(sigma)),
            "refractive_index": (dims, np.full(rd.shape, np.nan)),
            "status": (dims, np.zeros(rd.shape, np.int8)),
            "specular_reflectance_point": (point, rs),
            "roughness_point": (point, sigma),
            "material": (
                point,
                material.astype(np.int8),
                {"flag_meanings": "; ".join(f"{k}: {v}" for k, v in MATERIALS.items())},
            ),
            "colour": (
                point,
                np.array([palette.index(n) for n in names.ravel()], np.int8).reshape(lines, pixels),
                {"flag_meanings": "; ".join(f"{i}: {n}" for i, n in enumerate(palette))},
            ),
        },
        coords={
            "line": np.arange(lines),
            "pixel": np.arange(pixels),
            "wavelength": ("wavelength", OUTPUT_GRID, {"units": "nm"}),
        },
        attrs={"title": f"dichroma simulated truth: {obj}", "software": f"dichroma {__version__}"},
    )
