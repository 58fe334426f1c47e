"""Measurement and parameters files: NetCDF-4 (``.nc``) or Zarr (``.zarr``).

Writes are atomic (:func:`atomic_write`): the data go to a temporary path beside the target,
which is renamed into place only once complete, so a failed or interrupted
write leaves nothing half-written.

A location is a local path or, for Zarr stores, a URL that fsspec understands
(``s3://bucket/scan.zarr``, ``gs://…``, ``file:///shared/scan.zarr``); the
filesystem's package (s3fs, gcsfs, …) must be installed for its scheme.
"""

from __future__ import annotations

import glob
import os
import shutil
import socket
import tempfile
import warnings
from contextlib import contextmanager
from pathlib import Path, PurePosixPath
from urllib.parse import unquote, urlsplit

import numpy as np
import xarray as xr

from ..errors import InputError
from ..validation import check_measurement, check_parameters, parameter_dims
from .memory import check_memory

FORMATS = {".nc": "h5netcdf", ".zarr": "zarr"}


def is_url(location) -> bool:
    """Whether ``location`` is a URL (``scheme://…``) rather than a local path."""
    return isinstance(location, str) and "://" in location


def as_location(location):
    """A URL stays a string; anything else becomes a :class:`~pathlib.Path`."""
    if is_url(location):
        local_path(location)  # a file URL must name an absolute path
        return location
    return Path(location)


def local_path(location):
    """The local path a location names (a path, or a ``file://`` URL), else ``None``."""
    if not is_url(location):
        return Path(location)
    parts = urlsplit(location)
    if parts.scheme not in ("file", "local"):
        return None
    if parts.netloc not in ("", "localhost"):
        raise InputError(f"{location}: a file URL names an absolute path, file:///like/this (three slashes)")
    return Path(unquote(parts.path))


def same_location(a, b) -> bool:
    """Whether two locations name the same file or store (a path and its ``file://`` URL do)."""
    path_a, path_b = local_path(a), local_path(b)
    if path_a is not None and path_b is not None:
        return path_a.resolve() == path_b.resolve()
    return str(a).rstrip("/") == str(b).rstrip("/")


def suffix_of(location) -> str:
    """The lower-case suffix of a path or of a URL's path."""
    path = PurePosixPath(urlsplit(location).path) if is_url(location) else Path(location)
    return path.suffix.lower()


def exists(location) -> bool:
    if not is_url(location):
        return Path(location).exists()
    import fsspec

    try:
        fs, path = fsspec.core.url_to_fs(location)
        return fs.exists(path)
    except ImportError as err:
        raise InputError(f"{location}: no filesystem for this URL ({err})") from None
    except Exception as err:  # whatever the filesystem raises: a bad URL, no access, …
        raise InputError(f"{location}: cannot be reached ({type(err).__name__}: {err})") from None


def remove(location) -> None:
    """Delete a file, directory or store at ``location`` if it exists."""
    if not is_url(location):
        path = Path(location)
        shutil.rmtree(path, ignore_errors=True) if path.is_dir() else path.unlink(missing_ok=True)
        return
    import fsspec

    fs, path = fsspec.core.url_to_fs(location)
    if fs.exists(path):
        fs.rm(path, recursive=True)


def zarr_store(location, *, read_only=False):
    """What zarr and xarray open for ``location``: the path itself, or for a URL an
    fsspec-backed store (a local ``file://`` one makes its directories as it writes)."""
    if not is_url(location):
        return str(location)
    options = {"auto_mkdir": True} if urlsplit(location).scheme in ("file", "local") else {}
    try:
        from zarr.storage import FsspecStore
    except ImportError:  # zarr 2
        from zarr.storage import FSStore

        return FSStore(location, mode="r" if read_only else "a", **options)
    return FsspecStore.from_url(location, storage_options=options, read_only=read_only)


#: Files at the top of a Zarr store (format 3, format 2).
_ZARR_MARKERS = ("zarr.json", ".zgroup", ".zarray", ".zattrs")


def dataset_kind(ds) -> str:
    """What a dichroma dataset is: ``"measurement"``, ``"parameters"``, ``"truth"``, ``"materials"``
    or ``"dataset"``."""
    if ds.attrs.get("title") == "dichroma materials":
        return "materials"
    if "reflection" in ds.data_vars:
        return "measurement"
    if "truth" in str(ds.attrs.get("title", "")):  # it has the parameters' names
        return "truth"
    if "status" in ds.data_vars and "diffuse_reflectance" in ds.data_vars:
        return "parameters"
    return "dataset"


def _kind_at(location):
    """:func:`dataset_kind` of what lies at a local ``location``; ``None`` if nothing readable."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            opened = xr.open_zarr(location) if location.is_dir() else xr.open_dataset(location, engine="h5netcdf")
        with opened as ds:
            return dataset_kind(ds)
    except Exception:  # an unreadable file of the right type is replaced, as before
        return None


def check_writable_format(path, kind=None) -> None:
    """Raise early, before any work, if ``path`` is not a ``.nc`` or ``.zarr`` target, if
    something of the other format is in its place (a file where a store would go, a
    directory where a file would), or, with ``kind``, a dataset of another kind (a
    measurement where parameters would go)."""
    location = as_location(path)
    suffix = _format(location)
    if is_url(location):
        return
    if kind is not None and location.exists():
        there = _kind_at(location)
        if there is not None and there != kind:
            named = {
                "measurement": "a measurement",
                "parameters": "parameters",
                "truth": "a truth file",
                "materials": "a materials file",
            }
            raise InputError(
                f"{location}: holds {named.get(there, 'another dataset')}, and writing "
                f"{named.get(kind, 'this dataset')} would replace it; remove it or choose another name"
            )
    if suffix == ".zarr" and location.exists() and not location.is_dir():
        raise InputError(f"{location}: is a file, not a Zarr store (a directory); remove it or choose another name")
    if (
        suffix == ".zarr"
        and location.is_dir()
        and any(location.iterdir())
        and not any((location / name).exists() for name in _ZARR_MARKERS)
    ):
        raise InputError(
            f"{location}: is a directory that is not a Zarr store; it would be replaced, so remove it "
            "or choose another name"
        )
    if suffix == ".nc" and location.is_dir():
        raise InputError(f"{location}: is a directory, not a NetCDF file; remove it or choose another name")


def _format(location) -> str:
    suffix = suffix_of(location)
    if suffix not in FORMATS:
        raise InputError(f"{location}: unknown file type {suffix!r}; use .nc (NetCDF-4) or .zarr (Zarr)")
    if is_url(location) and suffix != ".zarr":
        raise InputError(f"{location}: URLs are read and written as Zarr stores (.zarr); copy a .nc file locally")
    return suffix


def _open(path, chunks):
    path = as_location(path)
    suffix = _format(path)
    if not exists(path):
        raise InputError(f"{path}: no such file or directory")
    local = local_path(path)
    if suffix == ".nc" and local is not None and local.is_dir():
        raise InputError(f"{path}: is a folder, not a NetCDF-4 file")
    try:
        if suffix == ".zarr":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # unconsolidated metadata
                return xr.open_zarr(path, chunks=chunks)
        return xr.open_dataset(path, engine="h5netcdf", chunks=chunks)
    except Exception as err:  # h5py, h5netcdf, zarr and their codecs raise many types on a damaged file
        if suffix == ".zarr" and isinstance(err, KeyError) and "dimension" in str(err):
            # a Zarr group, but not one xarray wrote: its arrays name no dimensions
            raise InputError(f"{path}: a Zarr store whose arrays name no dimensions, not a dichroma file") from None
        what = "a NetCDF-4 (HDF5) file" if suffix == ".nc" else "a Zarr store"
        raise InputError(f"{path}: cannot be read as {what} ({type(err).__name__}); is it damaged?") from None


def open_measurement(path, *, chunks=None) -> xr.Dataset:
    """Open and check a measurement file (SPEC §9).

    Parameters
    ----------
    path : str or Path
        ``.nc`` or ``.zarr``.
    chunks : dict, optional
        Dask chunks; ``None`` loads lazily without dask for ``.nc`` and with
        the stored chunks for ``.zarr``.
    """
    ds = _open(path, chunks)
    if "saturated" in ds.variables:
        flags = ds["saturated"]
        integer = np.issubdtype(flags.dtype, np.integer)  # flags as 0/1: NetCDF has no boolean type
        # integer flags with a fill value decode as float
        filled = np.issubdtype(flags.dtype, np.floating) and np.issubdtype(
            flags.encoding.get("dtype", flags.dtype), np.integer
        )
        if (integer or filled) and flags.chunks is None:
            # read here, where a conversion is needed: it is not lazy without dask (boolean
            # flags stay unread, so a streamed estimate reads only its blocks' flags)
            check_memory(2 * flags.size, path, "its saturated flags, read into memory,")
            flags = load(flags.to_dataset(), path, "'saturated'")["saturated"]
        if integer:
            ds["saturated"] = flags != 0
        elif filled:
            ds["saturated"] = flags.fillna(0) != 0
    _checked(check_measurement, ds, path)
    return ds


def absent_chunks(path, name="reflection"):
    """``(absent, total)`` chunks of variable ``name`` of the Zarr store at ``path``.

    Zarr reads an absent chunk as its fill value (NaN for ``reflection``). It also
    leaves out a chunk that holds nothing but the fill value, so an absent chunk is
    not an error in itself; a count of them tells a copy that stopped half-way from
    NaN in the data.
    """
    import zarr

    array = zarr.open_group(zarr_store(as_location(path), read_only=True), mode="r")[name]
    return array.nchunks - array.nchunks_initialized, array.nchunks


#: Packages whose exceptions, raised while data are read, mean a damaged or unreadable file.
STORAGE_PACKAGES = ("zarr", "numcodecs", "h5py", "h5netcdf", "fsspec")


@contextmanager
def read_errors(source):
    """Turn an exception raised inside a storage package (:data:`STORAGE_PACKAGES`) while
    lazily opened data are read into an :class:`InputError` naming ``source``; anything
    raised elsewhere (a fault of dichroma's own) goes on as it is."""
    try:
        yield
    except InputError:
        raise
    except Exception as err:
        frame = err.__traceback__
        while frame is not None and frame.tb_next is not None:
            frame = frame.tb_next
        module = str(frame.tb_frame.f_globals.get("__name__", "")) if frame is not None else ""
        if module.split(".")[0] not in STORAGE_PACKAGES:
            raise
        raise InputError(f"{source}: cannot be read ({type(err).__name__}); is it complete and undamaged?") from None


def load(ds: xr.Dataset, source, part="") -> xr.Dataset:
    """``ds`` read into memory; a store that cannot deliver its data (a damaged or missing
    chunk) or whose declared sizes exceed the memory there is is an :class:`InputError`
    naming ``source`` (and ``part`` of it)."""
    check_memory(ds.nbytes, source, f"{part + ' ' if part else ''}read into memory")
    try:
        return ds.load()
    except Exception as err:  # the codecs and stores raise many types; the message says which
        raise InputError(
            f"{source}: {part + ' ' if part else ''}cannot be read "
            f"({type(err).__name__}: {err}); is the store complete and undamaged?"
        ) from None


def open_parameters(path, *, chunks=None) -> xr.Dataset:
    """Open and check a parameters file written by :func:`dichroma.estimate`."""
    ds = _open(path, chunks)
    _checked(check_parameters, ds, path)
    return ds.transpose(*parameter_dims(ds), missing_dims="ignore")  # written by others in any order


def _checked(check, ds, path) -> None:
    """``check(ds)``; the checks read small variables (coordinates, tilts, noise), so a
    damaged chunk of one fails here, as an :class:`InputError` naming the file."""
    try:
        check(ds, source=str(path))
    except InputError:
        raise
    except Exception as err:  # the codecs and stores raise many types
        raise InputError(f"{path}: cannot be read ({type(err).__name__}); is it complete and undamaged?") from None


def save_dataset(ds: xr.Dataset, path) -> Path:
    """Write ``ds`` to ``path`` (``.nc`` or ``.zarr``) atomically; return the path.

    A dataset of another kind at ``path`` (a measurement where parameters would go)
    is refused before any work, see :func:`check_writable_format`.
    """
    path = Path(path)
    suffix = _format(path)

    def write(tmp):
        if suffix == ".zarr":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # consolidated metadata is a Zarr-2 extension under Zarr 3
                ds.to_zarr(tmp, mode="w", consolidated=True)
        else:
            ds.to_netcdf(tmp, engine="h5netcdf")

    return atomic_write(path, write, kind=dataset_kind(ds))


def check_can_write(path, signature=None) -> None:
    """Raise :class:`InputError` before any work where :func:`atomic_write` would refuse to
    write a file at ``path`` or fail to: a directory there, a file that does not begin with
    ``signature`` (when given), or a folder it cannot write in (created where missing, as
    :func:`atomic_write` would)."""
    path = Path(path)
    if path.is_dir():
        raise InputError(f"{path}: is a directory; remove it or choose another name")
    if signature is not None:
        _check_signature(path, signature)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        os.close(fd)
        os.unlink(probe)
    except OSError as err:
        raise InputError(f"{path}: cannot write here ({err.strerror or err})") from None


def atomic_write(path, write, *, kind=None, signature=None) -> Path:
    """Write a file or a directory store at ``path`` through ``write(tmp)``, atomically.

    ``write`` is called with a temporary path beside ``path`` (same name, in a hidden
    folder of the same directory, so the rename stays on one filesystem); what it
    leaves there is then renamed onto ``path``. A failure or an interrupt leaves
    ``path`` as it was and no temporary behind. This is the one writer of dichroma's
    files: datasets, pictures, reports and tables.

    Parameters
    ----------
    path : str or Path
        The local target.
    write : callable
        ``write(tmp: Path)`` writes the whole file or store at ``tmp``.
    kind : str, optional
        For a dataset: its :func:`dataset_kind`; a dataset of another kind, or a
        file or directory of the other format, at ``path`` is refused before any work.
    signature : bytes, optional
        For a file of a known format: the bytes it begins with (a PNG's ``b"\\x89PNG"``);
        an existing file at ``path`` that does not begin so is refused before any work.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    InputError
        If something of another kind is in the way, or ``path`` cannot be written.
    """
    path = Path(path)
    if kind is not None:
        check_writable_format(path, kind=kind)
    if signature is not None:
        _check_signature(path, signature)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        _remove_abandoned(path)
        folder = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
        (folder / WRITER).write_text(f"{os.getpid()} {socket.gethostname()}")
    except OSError as err:
        raise InputError(f"{path}: cannot write here ({err.strerror or err})") from None
    tmp = folder / path.name
    try:
        write(tmp)
        _check_same_type(path, tmp)
        replace_path(tmp, path)
    except OSError as err:
        raise InputError(f"{path}: cannot write ({err.strerror or err})") from None
    finally:
        shutil.rmtree(folder, ignore_errors=True)
    return path


#: The file in each temporary folder of :func:`atomic_write` that names the writing process
#: (pid and host), so that a later write can tell an abandoned folder from a running one.
WRITER = ".dichroma-writer"


def _remove_abandoned(path: Path) -> None:
    """Remove the temporary folders of earlier writes of ``path`` whose process is gone
    (a SIGKILL, a power cut): those whose :data:`WRITER` names a process of this host that
    no longer runs. Folders of running writes, of other hosts, or without that file stay."""
    host = socket.gethostname()
    for folder in path.parent.glob(f".{glob.escape(path.name)}.*"):
        owner = folder / WRITER
        if folder.is_symlink() or not folder.is_dir() or not owner.is_file():
            continue
        try:
            text, where = owner.read_text().split()
            pid = int(text)
        except (OSError, ValueError):
            continue
        if where == host and not _running(pid):
            shutil.rmtree(folder, ignore_errors=True)


def _running(pid: int) -> bool:
    """Whether a process ``pid`` runs on this host."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # it runs, as another user
        return True
    return True


def _check_signature(path: Path, signature: bytes) -> None:
    """Refuse a directory, or a file that does not begin with ``signature``, at ``path``."""
    if path.is_dir():
        raise InputError(f"{path}: is a directory; remove it or choose another name")
    if path.is_file():
        with path.open("rb") as existing:
            if existing.read(len(signature)) != signature:
                raise InputError(
                    f"{path}: was not written by dichroma (it does not begin as the file written would), "
                    "so it is not replaced; remove it or choose another name"
                )


def _check_same_type(path: Path, tmp: Path) -> None:
    """Refuse to put a file where a directory is, or a directory where a file is: the
    last guard, for writers without a ``kind`` or ``signature`` (a JSON table, say)."""
    if path.exists() and path.is_dir() != tmp.is_dir():
        what = "a directory" if path.is_dir() else "a file"
        raise InputError(f"{path}: is {what}; remove it or choose another name")


def replace_path(src: Path, dst: Path) -> None:
    """Move ``src`` onto ``dst``; a directory target is swapped out, then removed (and put
    back where the second move fails, so ``dst`` is never left missing)."""
    if dst.is_dir():
        old = dst.with_name(f".{dst.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
        try:
            os.replace(src, dst)
        except OSError:
            os.replace(old, dst)
            raise
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)
