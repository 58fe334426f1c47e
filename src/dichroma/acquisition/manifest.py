"""The acquisition manifest, ``acquisition.toml`` (docs/acquisition.md).

Parsing only: every field is checked here, and each error names the manifest,
the field and what was expected. Paths are resolved against the manifest's folder.
"""

from __future__ import annotations

import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..validation import warn_if_radians

SHAPES = ("cylinder", "plane")
#: The fields of each table (docs/acquisition.md); anything else is refused, so that a
#: misspelled field is not silently replaced by its default.
FIELDS = {
    "": ("instrument", "geometry", "dark", "white", "wavelength", "output", "capture"),
    "instrument": ("bit_depth", "saturation_count", "sensor"),
    "geometry": ("light_positions", "view_angle", "turntable_step", "shape", "radius", "normal_tilt"),
    "geometry.light_positions": ("start", "stop", "step"),
    "dark": ("files", "file"),
    "white": ("file", "light", "reflectance"),
    "wavelength": ("from_header", "filters", "min_correlation", "max_residual"),
    "wavelength.filters": ("file", "centre"),
    "output": ("start", "stop", "step", "smoothing"),
    "capture": ("light", "file"),
}


@dataclass(frozen=True)
class Filter:
    path: Path
    centre: float


@dataclass(frozen=True)
class Manifest:
    """What an acquisition folder holds, checked and with absolute paths."""

    path: Path
    bit_depth: int | None
    saturation_count: float | str | None  # a count, "auto", or None for 2^bit_depth − 1
    sensor: str
    light_positions: np.ndarray  # increasing
    captures: list  # Paths, in the order of light_positions
    view_angle: float
    turntable_step: float | None
    shape: str
    radius: float | None
    normal_tilt: np.ndarray | float | None  # None: not stated, unknown (not 0)
    dark: list
    white: Path
    white_light: float
    white_reflectance: float | Path
    wavelength_from_header: bool
    filters: list = field(default_factory=list)
    min_correlation: float = 0.999
    max_residual: float = 0.5  # nm: a filter further than this from the wavelength fit is refused
    output_start: float = 380.0
    output_stop: float = 780.0
    output_step: float = 5.0
    smoothing: int = 1

    def output_grid(self) -> np.ndarray:
        """The output bands' centres in nm: ``[output] start`` to ``stop`` every ``step``."""
        count = int(np.floor((self.output_stop - self.output_start) / self.output_step + 1e-9)) + 1
        return self.output_start + self.output_step * np.arange(count)

    def ceiling(self) -> float | None:
        """The saturation ceiling in counts when fixed by the manifest (None for ``"auto"``)."""
        if self.saturation_count == "auto":
            return None
        if self.saturation_count is not None:
            return float(self.saturation_count)
        assert self.bit_depth is not None  # read_manifest requires bit_depth or saturation_count
        return float(2**self.bit_depth - 1)


class _Fields:
    """Typed access to one table of the manifest with errors that name the field."""

    def __init__(self, source: Path, table: dict, prefix: str):
        self.source, self.table, self.prefix = source, table, prefix

    def fail(self, key, expected):
        got = self.table.get(key, "nothing")
        raise InputError(f"{self.source}: [{self.prefix}] {key} must be {expected}; got {got!r}")

    def number(self, key, default=None, *, positive=False, required=False, within=None, meaning=None):
        """The field ``key`` as a finite float; ``positive``: above 0; ``within``: strictly
        between the two ends (``None`` for an open end); ``meaning`` names what it is in the
        error message (``"an angle in degrees"``)."""
        if key not in self.table:
            if required:
                raise InputError(f"{self.source}: [{self.prefix}] needs {key!r}")
            return default
        value = self.table[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            self.fail(key, "a number")
        try:
            value = float(value)  # a TOML integer may be too large for a float
        except OverflowError:
            value = float("inf")
        if not np.isfinite(value):
            self.fail(key, "a finite number")
        if positive and value <= 0:
            self.fail(key, "a positive number")
        if within is not None:
            low, high = within
            if (low is not None and value <= low) or (high is not None and value >= high):
                ends = f"between {low:g} and {high:g}" if low is not None and high is not None else ""
                ends = ends or (f"above {low:g}" if low is not None else f"below {high:g}")
                self.fail(key, f"{meaning or 'a number'} strictly {ends}")
        return value

    def path(self, key, value=None):
        value = self.table.get(key) if value is None else value
        if not isinstance(value, str) or not value:
            self.fail(key, "a file path (a string)")
        path = (self.source.parent / value).resolve()
        if not path.exists():
            raise InputError(f"{self.source}: [{self.prefix}] {key} = {value!r} points nowhere ({path} does not exist)")
        return path


def _check_fields(source, table, name, label=None):
    """Refuse a field that table ``name`` of :data:`FIELDS` does not have."""
    allowed = FIELDS[name]
    for key in table:
        if key not in allowed:
            where = "the manifest has no table" if name == "" else f"[{label or name}] has no field"
            raise InputError(f"{source}: {where} {key!r} (misspelled?); expected one of {', '.join(allowed)}")


def _angles(source, geometry):
    spec = geometry.get("light_positions")
    if spec is None:
        return None
    if isinstance(spec, dict):
        _check_fields(source, spec, "geometry.light_positions")
        f = _Fields(source, spec, "geometry.light_positions")
        start, stop = f.number("start", required=True), f.number("stop", required=True)
        step = f.number("step", required=True, positive=True)
        return start + step * np.arange(int(np.floor((stop - start) / step + 1e-9)) + 1)
    if isinstance(spec, list) and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in spec):
        return np.asarray(spec, dtype=float)
    raise InputError(f"{source}: [geometry] light_positions must be a list of angles or {{start, stop, step}}")


#: Largest white reference reflectance factor: above it, the value is likely in percent.
MAX_WHITE = 1.5
#: Most output bands a manifest may ask for (81 is the dissertation's 380–780 nm every 5 nm).
MAX_BANDS = 10_000
#: Degrees within which a capture's ``light`` is the angle [geometry] light_positions lists.
ANGLE_MATCH = 1e-6


def _check_light_positions(source, angles, listed):
    """Refuse duplicate lights, lights beyond ±180°, and captures that do not take the
    listed angles one each (in any order), naming the captures and angles at fault."""
    unique, counts = np.unique(angles, return_counts=True)
    if (counts > 1).any():
        twice = unique[counts > 1]
        which = ", #".join(str(i + 1) for i, a in enumerate(angles) if a in twice)
        raise InputError(
            f"{source}: duplicate light positions in [[capture]]: {twice.tolist()} (entries #{which}); "
            "each light position takes one capture"
        )
    if np.abs(angles).max() > 180:
        raise InputError(f"{source}: light positions must be degrees within [-180, 180]")
    warn_if_radians(angles)
    if listed is None:
        return
    off = np.abs(angles[:, None] - listed[None, :]) > ANGLE_MATCH
    stray = np.flatnonzero(off.all(axis=1))
    if stray.size:
        raise InputError(
            f"{source}: [capture #{stray[0] + 1}] light = {angles[stray[0]]:g} is not among [geometry] "
            f"light_positions ({listed.min():g} … {listed.max():g}, {listed.size} angles)"
        )
    missing = np.flatnonzero(off.all(axis=0))
    if missing.size:
        raise InputError(
            f"{source}: [geometry] light_positions {listed[missing].tolist()[:5]} have no [[capture]] "
            f"({missing.size} of {listed.size})"
        )


def read_manifest(path) -> Manifest:
    """Parse and check ``acquisition.toml``."""
    path = Path(path).resolve()
    if path.is_dir() and (path / "acquisition.toml").is_file():  # the acquisition folder itself
        path = path / "acquisition.toml"
    if not path.is_file():
        raise InputError(
            f"{path}: no such manifest" + (" (a folder without an acquisition.toml)" if path.is_dir() else "")
        )
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as err:
        raise InputError(f"{path}: not a manifest (acquisition.toml): not valid TOML ({err})") from None

    _check_fields(path, doc, "")
    for table in ("instrument", "geometry", "dark", "white"):
        if not isinstance(doc.get(table), dict):
            raise InputError(f"{path}: missing the [{table}] table")
        _check_fields(path, doc[table], table)
    for table in ("wavelength", "output"):
        if table in doc:
            if not isinstance(doc[table], dict):
                raise InputError(f"{path}: [{table}] must be a table")
            _check_fields(path, doc[table], table)
    inst = _Fields(path, doc["instrument"], "instrument")
    bit_depth = inst.number("bit_depth")
    saturation = doc["instrument"].get("saturation_count")
    if saturation is None and bit_depth is None:
        raise InputError(f"{path}: [instrument] needs bit_depth or saturation_count")
    if bit_depth is not None and (bit_depth != int(bit_depth) or not 1 <= bit_depth <= 32):
        inst.fail("bit_depth", "an integer from 1 to 32")
    if saturation is not None and saturation != "auto":
        saturation = inst.number("saturation_count", positive=True)
        if bit_depth is not None and saturation > 2**bit_depth - 1:
            inst.fail(
                "saturation_count",
                f"at most 2^bit_depth − 1 = {2 ** int(bit_depth) - 1} (bit_depth = {int(bit_depth)})",
            )

    geo = _Fields(path, doc["geometry"], "geometry")
    shape = doc["geometry"].get("shape", "cylinder")
    if shape not in SHAPES:
        geo.fail("shape", f"one of {', '.join(SHAPES)}")
    radius = geo.number("radius", positive=True, required=shape == "cylinder")
    # Unknown is not 0 (SPEC §11): without a normal_tilt the measurement gets none, and the fits estimate τ.
    tilt = doc["geometry"].get("normal_tilt")
    angles_expected = "an angle (or a list of angles per pixel) strictly between -90 and 90 degrees"
    if isinstance(tilt, list):
        if not tilt or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in tilt):
            geo.fail("normal_tilt", angles_expected)
        tilt = np.asarray(tilt, dtype=float)
    elif tilt is not None:
        tilt = geo.number("normal_tilt")
    if tilt is not None and (np.any(~np.isfinite(tilt)) or np.any(np.abs(tilt) >= 90)):
        geo.fail("normal_tilt", angles_expected)
    view_angle = geo.number("view_angle", 0.0, within=(-90.0, 90.0), meaning="an angle in degrees")
    if tilt is not None and np.any(np.abs(tilt - view_angle) >= 90):
        raise InputError(
            f"{path}: [geometry] normal_tilt − view_angle reaches {np.abs(tilt - view_angle).max():g}°: "
            "the camera would see the back of the surface (it must stay strictly between -90 and 90)"
        )

    entries = doc.get("capture")
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path}: no [[capture]] entries (one per light position)")
    listed = _angles(path, doc["geometry"])
    if listed is not None and listed.size != len(entries):
        raise InputError(
            f"{path}: [geometry] light_positions lists {listed.size} angles for {len(entries)} [[capture]] entries"
        )
    given, files = [], []
    for i, entry in enumerate(entries):
        if not isinstance(entry, dict):
            raise InputError(f"{path}: [capture #{i + 1}] must be a table {{light, file}}")
        _check_fields(path, entry, "capture", f"capture #{i + 1}")
        f = _Fields(path, entry, f"capture #{i + 1}")
        # a capture without its own light takes the listed angle of its place
        given.append(f.number("light", None if listed is None else listed[i], required=listed is None))
        files.append(f.path("file"))
    angles = np.asarray(given)
    _check_light_positions(path, angles, listed)
    order = np.argsort(angles)

    dark = _Fields(path, doc["dark"], "dark")
    dark_files = doc["dark"].get("files", doc["dark"].get("file"))
    if isinstance(dark_files, str):
        dark_files = [dark_files]
    if not isinstance(dark_files, list) or not dark_files:
        dark.fail("files", "a list of one or more dark captures")
    darks = [dark.path("files", v) for v in dark_files]

    white = _Fields(path, doc["white"], "white")
    reflectance = doc["white"].get("reflectance", 1.0)
    if isinstance(reflectance, str):
        reflectance = white.path("reflectance")
    else:
        # a reflectance factor, not percent
        reflectance = white.number("reflectance", within=(0.0, MAX_WHITE), meaning="a reflectance factor (not %)")

    wl = doc.get("wavelength", {"from_header": True})
    wave = _Fields(path, wl, "wavelength")
    from_header = bool(wl.get("from_header", "filters" not in wl))
    filters = []
    if not from_header:
        if not isinstance(wl.get("filters"), list):
            wave.fail("filters", "a list of {file, centre} tables (or set from_header = true)")
        for i, item in enumerate(wl["filters"]):
            if not isinstance(item, dict):
                wave.fail("filters", "a list of {file, centre} tables")
            _check_fields(path, item, "wavelength.filters", f"wavelength.filters #{i + 1}")
            f = _Fields(path, item, f"wavelength.filters #{i + 1}")
            filters.append(Filter(f.path("file"), f.number("centre", required=True, positive=True)))

    out = _Fields(path, doc.get("output", {}), "output")
    start = out.number("start", 380.0, within=(0.0, None), meaning="a wavelength in nm")
    stop = out.number("stop", 780.0, within=(0.0, None), meaning="a wavelength in nm")
    step = out.number("step", 5.0, positive=True)
    if stop < start:
        out.fail("stop", f"at least start ({start})")
    if (stop - start) / step + 1 > MAX_BANDS:
        out.fail("step", f"a step that gives at most {MAX_BANDS} bands from {start:g} to {stop:g} nm")
    smoothing = doc.get("output", {}).get("smoothing", 1)
    if isinstance(smoothing, bool) or not isinstance(smoothing, int) or smoothing < 1:
        out.fail("smoothing", "a window of 1 or more sensor rows (an integer)")

    return Manifest(
        path=path,
        bit_depth=None if bit_depth is None else int(bit_depth),
        saturation_count=saturation,
        sensor=str(doc["instrument"].get("sensor", "")),
        light_positions=angles[order],
        captures=[files[i] for i in order],
        view_angle=view_angle,
        turntable_step=geo.number("turntable_step", None, within=(0.0, 360.0 + 1e-9), meaning="degrees per line"),
        shape=shape,
        radius=radius,
        normal_tilt=tilt,
        dark=darks,
        white=white.path("file"),
        white_light=white.number("light", 0.0, within=(-90.0, 90.0), meaning="an angle in degrees"),
        white_reflectance=reflectance,
        wavelength_from_header=from_header,
        filters=filters,
        min_correlation=wave.number("min_correlation", 0.999, within=(0.0, 1.0 + 1e-12), meaning="a correlation"),
        max_residual=wave.number("max_residual", 0.5, positive=True),
        output_start=start,
        output_stop=stop,
        output_step=step,
        smoothing=smoothing,
    )
