"""Spectra as two-column CSV files, ``wavelength,value`` (nm), as users and
instrument makers write them: ``#`` comments and one header line allowed."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from ..errors import InputError


def read_spectrum(path, quantity="value", *, positive=False, min_rows=2):
    """``(wavelengths, values)`` of a CSV ``wavelength,<quantity>``: increasing
    wavelengths, finite values (``positive``: above 0, else not negative), at least
    ``min_rows`` rows. Raises :class:`InputError` naming the file and what was expected."""
    path = Path(path)
    expected = f"two numeric columns 'wavelength,{quantity}'"
    if not path.is_file():
        raise InputError(f"{path}: no such file (expected a CSV of {expected})")
    table, problem = None, None
    for skip in (0, 1):  # a header line is allowed
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", UserWarning)  # a file of one line has no data after it
                table = np.loadtxt(path, delimiter=",", comments="#", ndmin=2, skiprows=skip)
            break
        except (ValueError, UnicodeDecodeError) as err:
            problem = err
    if table is None or table.size == 0:
        problem = problem if table is None else "no data"
        raise InputError(f"{path}: expected {expected} ({problem})")
    if table.shape[1] != 2 or table.shape[0] < min_rows:
        raise InputError(
            f"{path}: expected {expected} in at least {min_rows} rows; got {table.shape[0]} rows of "
            f"{table.shape[1]} columns"
        )
    wavelengths, values = table[:, 0], table[:, 1]
    if not (np.isfinite(table).all() and (np.diff(wavelengths) > 0).all()):
        raise InputError(f"{path}: wavelengths must increase and every value be finite")
    if (values <= 0).any() if positive else (values < 0).any():
        raise InputError(f"{path}: every {quantity} must be {'positive' if positive else 'at least 0'}")
    return wavelengths, values
