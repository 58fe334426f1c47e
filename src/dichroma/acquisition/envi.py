"""ENVI cubes as line-scan spectrographs write them, read with ``spectral`` (SPy).

A cube is ``lines × samples × bands`` (turntable steps × pixels along the slit
× sensor spectral rows) of integer counts, in whatever interleave the header
says. Headers are read as real cameras write them: keys in any case (SPy
lower-cases them), values in any case (``interleave = BIL`` or ``Bil``), ``;`` comment
lines, data files ending ``.raw``, ``.dat``, ``.bin``, ``.img``, ``.hyspex``, ``.bil``,
``.bip``, ``.bsq`` or nothing, and SPECIM
Lumo folders (``<id>/capture/<id>.hdr``). Wavelengths are converted to nanometres from
the ``wavelength units`` the header states. The bad-band list (``bbl``) and the
``data ignore value`` are kept with the cube (:meth:`Cube.excluded`), for calibration to
leave those samples out. Spectral libraries, compressed files and frame offsets are
refused by name.
"""

from __future__ import annotations

import logging
import os
import re
import warnings
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

#: Data-file suffixes beside a header, in the order they are preferred: those SPy looks for
#: (but ``.sli``, a spectral library's) and the interleave's own (``X.bil`` beside ``X.hdr``).
DATA_SUFFIXES = ("", ".raw", ".dat", ".bin", ".img", ".hyspex", ".bil", ".bip", ".bsq")
_SUFFIX_PLACE = {suffix: k for k, suffix in enumerate(DATA_SUFFIXES) if suffix}
#: ENVI data type codes of real numbers (the complex ones, 6 and 9, cannot hold counts).
DATA_TYPES = {
    "1": "uint8",
    "2": "int16",
    "3": "int32",
    "4": "float32",
    "5": "float64",
    "12": "uint16",
    "13": "uint32",
    "14": "int64",
    "15": "uint64",
}
INTERLEAVES = ("bil", "bip", "bsq")
#: ``wavelength units`` ENVI defines (lower-cased, with the spellings cameras use) and the
#: factor that turns them into nanometres.
WAVELENGTH_UNITS = {
    "nanometers": 1.0,
    "nanometres": 1.0,
    "nanometer": 1.0,
    "nm": 1.0,
    "micrometers": 1e3,
    "micrometres": 1e3,
    "micrometer": 1e3,
    "microns": 1e3,
    "micron": 1e3,
    "um": 1e3,
    "µm": 1e3,  # micro sign
    "μm": 1e3,  # Greek mu
    "millimeters": 1e6,
    "millimetres": 1e6,
    "mm": 1e6,
    "angstroms": 0.1,
    "angstrom": 0.1,
}
#: ``wavelength units`` that say the values are no wavelengths in nm (or are unstated):
#: taken as nanometres if they look like them (:data:`NM_RANGE`), refused otherwise.
UNSTATED_UNITS = ("unknown", "")
#: Wavelengths in nm a spectrograph can have: values below look like another unit.
NM_RANGE = (100.0, 30000.0)


@dataclass(frozen=True)
class Layout:
    """Where a cube's counts lie in its data file: enough to read lines of it again
    (:func:`read_lines`) without its header, nor a map of the whole file kept open."""

    binary: Path
    offset: int  # bytes before the first count
    dtype: np.dtype  # with the file's byte order
    interleave: str  # bil, bip or bsq
    shape: tuple  # (lines, samples, bands)


@dataclass(frozen=True)
class Cube:
    """An opened ENVI cube: ``data`` is a read-only memory map ``(lines, samples, bands)``;
    ``wavelengths`` in nm (converted from the header's units) or ``None``; ``bad_bands``
    (bands,) the bands the header's ``bbl`` marks bad; ``ignore_value`` the header's
    ``data ignore value`` (samples holding it carry no data) or ``None``; ``scale`` the
    ``reflectance scale factor`` (the data divided by it are reflectances) or ``None``;
    ``notes`` what was converted or marked, one sentence each."""

    path: Path
    data: np.ndarray
    wavelengths: np.ndarray | None
    header: dict
    layout: Layout
    bad_bands: np.ndarray | None = None
    ignore_value: float | None = None
    scale: float | None = None
    notes: tuple[str, ...] = ()

    def excluded(self, block) -> np.ndarray | None:
        """Where ``block`` (any leading dims × bands, read from :attr:`data`) holds no data:
        a band the ``bbl`` marks bad or a sample at the ``data ignore value``; ``None`` when
        the header marks nothing."""
        if self.bad_bands is None and self.ignore_value is None:
            return None
        block = np.asarray(block)
        out = np.zeros(block.shape, bool)
        if self.bad_bands is not None:
            out |= self.bad_bands
        if self.ignore_value is not None:
            out |= block == self.ignore_value
        return out


@contextmanager
def _quiet_spectral():
    """SPy warns about every mixed-case header key (all of SPECIM Lumo's) and logs
    parse problems; dichroma reports problems itself, naming the file."""
    logger = logging.getLogger("spectral")
    level = logger.level
    logger.setLevel(logging.ERROR + 10)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            yield
    finally:
        logger.setLevel(level)


def resolve_header(path) -> Path:
    """The ``.hdr`` a manifest entry names: a header, or a SPECIM Lumo capture folder."""
    path = Path(path)
    if path.is_dir():
        lumo = path / "capture" / f"{path.name}.hdr"
        if lumo.is_file():
            return lumo
        raise InputError(f"{path}: a folder, but not a SPECIM Lumo capture (no capture/{path.name}.hdr in it)")
    if not path.is_file():
        raise InputError(f"{path}: no such ENVI header")
    return path


def folder_files(folder) -> dict[str, list[tuple[int, str]]]:
    """The data files of ``folder`` by stem: one scan of it, for every header it holds. Each
    name ending in one of :data:`DATA_SUFFIXES` (in any case) is listed under the stem before
    that suffix, with the suffix's place in :data:`DATA_SUFFIXES`, in the order of the scan."""
    index: dict[str, list[tuple[int, str]]] = {}
    with os.scandir(folder) as entries:
        for entry in entries:
            if not entry.is_file():
                continue
            name = entry.name
            index.setdefault(name, []).append((0, name))  # no suffix
            dot = name.rfind(".")  # each other suffix is a dot and letters
            if dot > 0 and (k := _SUFFIX_PLACE.get(name[dot:].lower())) is not None:
                index.setdefault(name[:dot], []).append((k, name))
    return index


def data_file(header_path: Path, names=None) -> Path:
    """The binary beside a header: same stem, one of :data:`DATA_SUFFIXES` in any case, the
    earliest of them there.

    ``names`` is the header's folder as :func:`folder_files` lists it, to scan a folder of
    many captures once rather than once per header."""
    stem, header_name = header_path.with_suffix("").name, header_path.name
    index = folder_files(header_path.parent) if names is None else names
    found = [(k, name) for k, name in index.get(stem, ()) if name != header_name]
    if not found:
        raise InputError(
            f"{header_path}: no data file beside it (looked for {stem} with "
            f"{', '.join(s or 'no suffix' for s in DATA_SUFFIXES)}, in any case)"
        )
    return header_path.parent / min(found, key=lambda item: item[0])[1]


#: The fields that set a cube's layout: given twice with two values, SPy keeps the last silently.
LAYOUT_FIELDS = ("samples", "lines", "bands", "header offset", "data type", "interleave", "byte order")
_FIELD = re.compile(r"^\s*([A-Za-z][A-Za-z ]*?)\s*=\s*(.*?)\s*$")


def _check_once(header_path):
    """Refuse a header that gives a layout field (:data:`LAYOUT_FIELDS`) twice with different
    values (lines inside a braced value, such as a description, are not fields)."""
    seen: dict[str, str] = {}
    depth = 0
    for line in Path(header_path).read_text(encoding="utf-8", errors="replace").splitlines():
        match = _FIELD.match(line) if depth == 0 else None
        depth = max(depth + line.count("{") - line.count("}"), 0)
        if match is None:
            continue
        name, value = match.group(1).lower(), match.group(2)
        if name in LAYOUT_FIELDS:
            if name in seen and seen[name].lower() != value.lower():
                raise InputError(
                    f"{header_path}: ENVI field {name!r} is given twice, as {seen[name]!r} and {value!r}; "
                    "keep the one that describes the data"
                )
            seen[name] = value


def read_cube(path, names=None) -> Cube:
    """Open an ENVI cube and check it against its header (``names``: as :func:`data_file`).

    Raises :class:`~dichroma.InputError` naming the file and field when the
    header is unreadable, a required field is missing or holds a value ENVI does not
    define, the file is of a kind dichroma cannot read (a spectral library, compressed
    data, frame offsets), or the data file's size disagrees with
    ``lines × samples × bands × bytes + header offset``.
    """
    header_path = resolve_header(path)
    with _quiet_spectral():
        from spectral.io import bilfile, bipfile, bsqfile, envi

        try:
            header = envi.read_envi_header(str(header_path))
        except Exception as err:  # SPy raises several types for a malformed header
            raise InputError(f"{header_path}: not a readable ENVI header ({' '.join(str(err).split())})") from None
        header = {k.lower(): v for k, v in header.items()}
        _check_once(header_path)
        for field in ("samples", "lines", "bands", "data type", "interleave", "byte order"):
            if field not in header:
                raise InputError(f"{header_path}: ENVI header lacks the required field {field!r}")
        _check_fields(header_path, header)
        _check_kind(header_path, header)
        binary = data_file(header_path, names)
        # SPy picks the layout from the interleave's exact spelling ('bil' or 'BIL', and
        # anything else as BSQ): dichroma chooses it from the normalised value itself
        interleave = str(header["interleave"]).strip().lower()
        reader = {"bil": bilfile.BilFile, "bip": bipfile.BipFile, "bsq": bsqfile.BsqFile}[interleave]
        try:
            params = envi.gen_params(header)
            params.filename = str(binary)
            image = reader(params, header)
        except Exception as err:
            raise InputError(f"{header_path}: cannot be opened as ENVI ({' '.join(str(err).split())})") from None
    expected = (
        int(header.get("header offset", 0)) + image.nrows * image.ncols * image.nbands * np.dtype(image.dtype).itemsize
    )
    actual = binary.stat().st_size
    if actual != expected:
        raise InputError(
            f"{binary}: holds {actual} bytes, but its header {header_path.name} describes "
            f"{image.nrows} lines × {image.ncols} samples × {image.nbands} bands of {np.dtype(image.dtype).name} "
            f"({expected} bytes){' — truncated?' if actual < expected else ''}"
        )
    try:
        data = image.open_memmap(interleave="bip")  # (lines, samples, bands) whatever the file's interleave
    except Exception as err:  # an address space too small for the map, or a file that cannot be mapped
        raise InputError(
            f"{binary}: cannot be memory-mapped ({type(err).__name__}), {expected} bytes as its header "
            f"{header_path.name} describes"
        ) from None
    notes: list[str] = []
    wavelengths = _wavelengths(header_path, header, image.nbands, notes)
    bad_bands = _bad_bands(header_path, header, image.nbands, notes)
    ignore_value = _number(header_path, header, "data ignore value")
    if ignore_value is not None:
        notes.append(f"samples equal to the data ignore value {ignore_value:g} left out")
    scale = _number(header_path, header, "reflectance scale factor")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise InputError(
            f"{header_path}: ENVI field 'reflectance scale factor' must be a positive number; got {scale:g}"
        )
    layout = Layout(binary, int(header.get("header offset", 0)), data.dtype, interleave, data.shape)
    return Cube(header_path, data, wavelengths, header, layout, bad_bands, ignore_value, scale, tuple(notes))


def _check_kind(header_path, header):
    """Refuse, by name, the ENVI files that hold no image dichroma can read."""
    kind = str(header.get("file type", "ENVI Standard")).strip()
    if kind.lower() == "envi spectral library":
        raise InputError(
            f"{header_path}: an ENVI spectral library (file type = {kind}), not an image cube; "
            "a capture must be an ENVI Standard image"
        )
    if str(header.get("file compression", "0")).strip() not in ("0", ""):
        raise InputError(
            f"{header_path}: ENVI field 'file compression' is {_shown(header['file compression'])}: compressed "
            "ENVI data cannot be read; decompress it (file compression = 0)"
        )
    for field in ("major frame offsets", "minor frame offsets"):
        if field in header and any(str(v).strip() not in ("0", "") for v in np.atleast_1d(header[field])):
            raise InputError(f"{header_path}: ENVI field {field!r} is set; frame offsets cannot be read")


def _numbers(header_path, header, field, count=None):
    """The header's list ``field`` as floats, checked for its length (``count``)."""
    try:
        values = np.asarray([float(v) for v in np.atleast_1d(header[field])])
    except (TypeError, ValueError):
        raise InputError(f"{header_path}: field {field!r} does not hold numbers") from None
    if count is not None and values.size != count:
        raise InputError(f"{header_path}: {field!r} lists {values.size} values for {count} bands")
    return values


def _wavelengths(header_path, header, bands, notes):
    """The header's wavelengths in nm, from its ``wavelength units``; ``None`` without any."""
    if "wavelength" not in header:
        return None
    values = _numbers(header_path, header, "wavelength", bands)
    unit = str(header.get("wavelength units", "")).strip()
    key = unit.lower()
    if key == "index":  # band numbers, not wavelengths
        notes.append("'wavelength' holds band indices (wavelength units = Index): not used as wavelengths")
        return None
    if key in WAVELENGTH_UNITS:
        if WAVELENGTH_UNITS[key] != 1.0:
            notes.append(f"wavelengths converted from {unit} to nm")
        return values * WAVELENGTH_UNITS[key]
    if key not in UNSTATED_UNITS:
        raise InputError(
            f"{header_path}: ENVI field 'wavelength units' is {_shown(unit)}; dichroma reads wavelengths in "
            "Nanometers, Micrometers, Millimeters or Angstroms (or Index: no wavelengths)"
        )
    low, high = NM_RANGE
    if values.min() < low or values.max() > high:
        said = f"'wavelength units' is {_shown(unit)}" if unit else "there is no 'wavelength units'"
        raise InputError(
            f"{header_path}: wavelengths run {values.min():g}–{values.max():g} and {said}: they are not "
            "nanometres; state the unit (e.g. wavelength units = Micrometers)"
        )
    return values


def _bad_bands(header_path, header, bands, notes):
    """The bands the ``bbl`` (bad band list: 1 good, 0 bad) marks bad, or ``None``."""
    if "bbl" not in header:
        return None
    flags = _numbers(header_path, header, "bbl", bands)
    if not np.isin(flags, (0.0, 1.0)).all():
        raise InputError(f"{header_path}: ENVI field 'bbl' must hold 1 (good band) or 0 (bad band) per band")
    bad = flags == 0
    if not bad.any():
        return None
    notes.append(f"{int(bad.sum())} of {bands} bands marked bad by 'bbl': left out")
    return bad


def _number(header_path, header, field):
    """The header's number ``field``, or ``None`` where it is absent."""
    if field not in header:
        return None
    try:
        return float(str(header[field]).strip())
    except ValueError:
        raise InputError(f"{header_path}: ENVI field {field!r} must be a number; got {_shown(header[field])}") from None


def read_lines(layout: Layout, start, stop, buffer=None) -> np.ndarray:
    """Lines ``start:stop`` of a cube, read into memory: ``(lines, samples, bands)``; into
    ``buffer`` (a flat array of the layout's type, as long at least) where given, for a
    reader of many blocks that reuses its memory (BIL and BIP).

    Nothing of the file stays mapped, so a scan read line block by line block holds
    only its block (the pages of a kept map of every capture would count as this process's)."""
    lines, samples, bands = layout.shape
    count = stop - start
    if layout.interleave == "bsq":  # a plane per band: the block is a slab of each
        planes = np.memmap(layout.binary, layout.dtype, "r", layout.offset, (bands, lines, samples))
        return np.array(planes[:, start:stop]).transpose(1, 2, 0)
    per_line = samples * bands
    with open(layout.binary, "rb") as f:
        f.seek(layout.offset + start * per_line * layout.dtype.itemsize)
        if buffer is None:
            flat = np.fromfile(f, layout.dtype, count * per_line)
            got = flat.nbytes
        else:
            if buffer.dtype != layout.dtype or buffer.size < count * per_line:
                raise ValueError(f"read_lines needs a buffer of {count * per_line} {layout.dtype} at least")
            flat = buffer[: count * per_line]
            got = f.readinto(flat)
    if got != count * per_line * layout.dtype.itemsize:
        raise InputError(f"{layout.binary}: ends before line {stop} of {lines}")
    if layout.interleave == "bil":  # each line a row of samples per band
        return flat.reshape(count, bands, samples).transpose(0, 2, 1)
    return flat.reshape(count, samples, bands)


#: A header value an error message may quote: a number (ASCII digits: ``str.isdigit`` and a
#: Unicode ``\d`` also take "²", which ``int`` refuses).
_NUMBER = re.compile(r"[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?", re.ASCII)
#: A count of lines, samples, bands or bytes as a header writes it.
_WHOLE = re.compile(r"[0-9]+")


def _shown(value) -> str:
    """``value`` as a message shows it: a number as written (``-3``), anything else by its
    length alone: a message never repeats the text of a file."""
    text = str(value).strip()
    return text if _NUMBER.fullmatch(text) else f"a text of {len(text)} characters"


def _check_fields(header_path, header):
    """The fields that lay out the binary, each a value ENVI defines."""

    def fail(field, expected):
        raise InputError(f"{header_path}: ENVI field {field!r} must be {expected}; got {_shown(header[field])}")

    for field in ("samples", "lines", "bands"):
        if not _WHOLE.fullmatch(str(header[field]).strip()) or int(header[field]) < 1:
            fail(field, "a positive integer")
    if not _WHOLE.fullmatch(str(header.get("header offset", "0")).strip()):
        fail("header offset", "a non-negative integer (bytes)")
    if str(header["data type"]).strip() not in DATA_TYPES:
        fail("data type", "an ENVI code of real numbers: " + ", ".join(f"{k} ({v})" for k, v in DATA_TYPES.items()))
    if str(header["interleave"]).strip().lower() not in INTERLEAVES:
        fail("interleave", "one of " + ", ".join(INTERLEAVES))
    if str(header["byte order"]).strip() not in ("0", "1"):
        fail("byte order", "0 (little-endian) or 1 (big-endian)")


def write_cube(path, data, *, interleave="bil", wavelengths=None, extra=None, suffix=".raw") -> Path:
    """Write ``data`` ``(lines, samples, bands)`` as an ENVI cube; return the header path."""
    from spectral.io import envi

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    metadata = dict(extra or {})
    if wavelengths is not None:
        metadata["wavelength"] = [f"{w:.3f}" for w in wavelengths]
        metadata["wavelength units"] = "Nanometers"
    envi.save_image(
        str(path), np.asarray(data), dtype=data.dtype, interleave=interleave, ext=suffix, force=True, metadata=metadata
    )
    return path
