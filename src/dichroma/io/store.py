"""Measurement and parameters files: NetCDF-4 (``.nc``) or Zarr (``.zarr``).

Writes are atomic: the dataset goes to a temporary path beside the target,
which is renamed into place only once complete, so a failed or interrupted
write leaves nothing half-written.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import warnings
from pathlib import Path

import xarray as xr

from ..errors import InputError
from ..validation import check_measurement, check_parameters

FORMATS = {".nc": "h5netcdf", ".zarr": "zarr"}


def check_writable_format(path) -> None:
    """Raise early, before any work, if ``path`` is not a ``.nc`` or ``.zarr`` target."""
    _format(Path(path))


def _format(path: Path) -> str:
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise InputError(f"{path}: unknown file type {suffix!r}; use .nc (NetCDF-4) or .zarr (Zarr)")
    return suffix


def _open(path, chunks):
    path = Path(path)
    suffix = _format(path)
    if not path.exists():
        raise InputError(f"{path}: no such file or directory")
    try:
        if suffix == ".zarr":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # unconsolidated metadata
                return xr.open_zarr(path, chunks=chunks)
        return xr.open_dataset(path, engine="h5netcdf", chunks=chunks)
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise InputError(f"{path}: cannot be read as {suffix} ({type(err).__name__}: {err})") from None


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
    check_measurement(ds, source=str(path))
    return ds


def open_parameters(path, *, chunks=None) -> xr.Dataset:
    """Open and check a parameters file written by :func:`dichroma.estimate`."""
    ds = _open(path, chunks)
    check_parameters(ds, source=str(path))
    return ds


def save_dataset(ds: xr.Dataset, path) -> Path:
    """Write ``ds`` to ``path`` (``.nc`` or ``.zarr``) atomically; return the path."""
    path = Path(path)
    suffix = _format(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent)) / path.name
    except OSError as err:
        raise InputError(f"{path}: cannot write here ({err.strerror or err})") from None
    try:
        if suffix == ".zarr":
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # consolidated metadata is a Zarr-2 extension under Zarr 3
                ds.to_zarr(tmp, mode="w", consolidated=True)
        else:
            ds.to_netcdf(tmp, engine="h5netcdf")
        replace_path(tmp, path)
    except OSError as err:
        raise InputError(f"{path}: cannot write ({err.strerror or err})") from None
    finally:
        shutil.rmtree(tmp.parent, ignore_errors=True)
    return path


def replace_path(src: Path, dst: Path) -> None:
    """Move ``src`` onto ``dst``; a directory target is swapped out, then removed."""
    if dst.is_dir():
        old = dst.with_name(f".{dst.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        os.replace(dst, old)
        os.replace(src, dst)
        shutil.rmtree(old, ignore_errors=True)
    else:
        os.replace(src, dst)
