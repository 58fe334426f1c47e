"""Parameter maps as linear OpenEXR images (``dichroma export --format exr``), through the
OpenEXR project's own Python binding (``pip install 'dichroma[export]'``).

One file per variable of the parameters that has the two spatial dims, standard errors
(``*_sd``) included: rows are the pixels along the slit (the last at the top, as in the
opened-up pictures), columns the turntable lines. A variable over wavelength has one channel
per band, named as the spectral layout of Fichet, Pacanowski and Wilkie (2021, JCGT 10(3))
names reflective channels (``T.550,0nm``), and a header attribute ``spectralLayoutVersion``;
any other extra dim gives channels ``<dim>=<value>``; a map without one is the channel ``Y``.
Numbers are stored as 32-bit floats (EXR has no doubles); codes (``status``, ``model``) as
32-bit unsigned integers. Each header names the variable, its ``long_name`` and ``units``,
the wavelengths in nm, the orientation, the source and the software.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np

from .._version import __version__
from ..errors import InputError
from ..io.store import atomic_write

SPATIAL = ("pixel", "line")
EXR_MAGIC = b"\x76\x2f\x31\x01"
ORIENTATION = "rows: pixel along the slit, the last at the top; columns: turntable line, the first at the left"


def _openexr():
    try:
        import OpenEXR
    except ImportError:
        raise InputError("EXR export needs the OpenEXR binding: pip install 'dichroma[export]'") from None
    return OpenEXR


def _nm(value):
    return str(float(value)).replace(".", ",") + "nm"


def channels(var) -> dict[str, np.ndarray]:
    """The channels of one variable ``(…, line, pixel)``: name → ``(pixel, line)`` image, the last pixel on top."""
    extra = [d for d in var.dims if d not in SPATIAL]
    var = var.transpose(*SPATIAL, *extra)
    values = np.asarray(var.values)
    if values.dtype.kind in "iub" and (values.dtype.kind != "i" or values.min(initial=0) >= 0):
        values = values.astype(np.uint32)
    else:
        values = values.astype(np.float32)
    out = {}
    flat = values.reshape(values.shape[0], values.shape[1], -1)  # the extra dims in C order, as product runs
    for k, index in enumerate(itertools.product(*(range(var.sizes[d]) for d in extra))):
        parts = []
        for dim, i in zip(extra, index):
            value = var[dim].values[i]
            parts.append(_nm(value) if dim == "wavelength" else f"{dim}={value}")
        name = ("T." + ".".join(parts) if extra and extra[0] == "wavelength" else ".".join(parts)) if parts else "Y"
        out[name] = np.ascontiguousarray(flat[::-1, :, k])
    return out


def header(var, name, source=None) -> dict:
    """The attributes of a map's file: the variable, its long name and units, wavelengths, orientation, origin."""
    head = {
        "dichroma_variable": name,
        "long_name": str(var.attrs.get("long_name", name)),
        "units": str(var.attrs.get("units", "")),
        "orientation": ORIENTATION,
        "software": f"dichroma {__version__}",
    }
    if "wavelength" in var.dims:
        head["wavelengths_nm"] = [float(w) for w in var["wavelength"].values]
        head["spectralLayoutVersion"] = "1.0"
    if "flag_meanings" in var.attrs:
        head["flag_meanings"] = str(var.attrs["flag_meanings"])
    if source is not None:
        head["source"] = str(source)
    return head


def maps(params):
    """The names of the variables written: those over both spatial dims."""
    return [name for name, var in params.data_vars.items() if set(SPATIAL) <= set(var.dims)]


def write_exr(path, images, attributes=None) -> Path:
    """Write the channels ``images`` (name → 2-D array) as one scanline EXR, ZIP-compressed, atomically."""
    OpenEXR = _openexr()
    head = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage, **(attributes or {})}
    images = {name: np.ascontiguousarray(image) for name, image in images.items()}

    def write(tmp):
        with OpenEXR.File(head, images) as image:
            image.write(str(tmp))

    return atomic_write(path, write, signature=EXR_MAGIC)


def write_maps(params, folder, *, source=None) -> list[Path]:
    """Write every map of ``params`` as ``folder/<variable>.exr``; return the paths."""
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise InputError(f"{folder}: is a file; EXR export writes a folder of maps there")
    folder.mkdir(parents=True, exist_ok=True)
    return [
        write_exr(folder / f"{name}.exr", channels(params[name]), header(params[name], name, source))
        for name in maps(params)
    ]


def remove_stale_maps(folder, written) -> None:
    """Remove the maps an earlier export left in ``folder`` that this one did not write (of
    variables these parameters lack), so that the folder holds one export: a file goes only if
    it is an EXR whose header says dichroma wrote it as the map of its name's variable."""
    OpenEXR = _openexr()
    kept = {Path(p).name for p in written}
    for path in Path(folder).glob("*.exr"):
        if path.name in kept or not path.is_file():
            continue
        try:
            with OpenEXR.File(str(path), header_only=True) as image:
                ours = image.header().get("dichroma_variable") == path.stem
        except Exception:  # not an EXR that can be read: not ours to remove
            ours = False
        if ours:
            path.unlink()


def read_map(path) -> tuple[dict, dict[str, np.ndarray]]:
    """An exported map read back: its header and its channels as ``(line, pixel)`` arrays
    (the file's rows flipped back)."""
    OpenEXR = _openexr()
    with OpenEXR.File(str(path)) as image:
        head = dict(image.header())
        data = {name: np.asarray(c.pixels)[::-1].T for name, c in image.channels().items()}
    return head, data
