"""Spectra as two-column CSV files, ``wavelength,value`` (nm), as users and
instrument makers write them: ``#`` comments and one header line allowed; and the
ranges, lists and values the command line gives as text."""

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


def parse_range(text, name):
    """Values from ``START:STOP:STEP`` (the stop included when the steps reach it) or a
    comma-separated list, as the command line gives wavelengths and light positions.

    ``name`` is the option's name in the error message (``--name``)."""
    try:
        if ":" in text:
            start, stop, step = (float(v) for v in text.split(":"))
        else:
            return np.array([float(v) for v in text.split(",")])
    except ValueError:
        raise InputError(f"--{name} must be START:STOP:STEP or a comma-separated list, got {text!r}") from None
    if not np.isfinite((start, stop, step)).all():
        raise InputError(f"--{name} {text!r}: START, STOP and STEP must be finite numbers")
    if not (step > 0 and stop >= start):
        raise InputError(f"--{name} {text!r}: the range must increase, START ≤ STOP with STEP > 0")
    return start + step * np.arange(int(np.floor((stop - start) / step + 1e-9)) + 1)


def parse_tilts(text, pixels):
    """Normal tilts in degrees from ``--tilt``: one angle, or ``LOW:HIGH`` spread linearly over ``pixels``."""
    try:
        if ":" in text:
            low, high = (float(v) for v in text.split(":"))
            return np.linspace(low, high, pixels)
        return np.asarray(float(text))
    except ValueError:
        raise InputError(f"--tilt must be an angle in degrees or LOW:HIGH, got {text!r}") from None


def value_or_spectrum(text, wavelengths, name):
    """A number from ``text``, or the CSV ``wavelength,value`` it names interpolated onto
    ``wavelengths`` (nm), which the CSV must cover. ``name`` is the option's name (``--name``)."""
    try:
        return np.asarray(float(text))
    except ValueError:
        pass
    path = Path(text)
    if not path.is_file():
        raise InputError(f"--{name}: {text!r} is neither a number nor a CSV file")
    wl, values = read_spectrum(path)
    wavelengths = np.asarray(wavelengths, dtype=float)
    if wavelengths.min() < wl[0] or wavelengths.max() > wl[-1]:
        raise InputError(f"{path}: covers {wl[0]:g}–{wl[-1]:g} nm, not the requested wavelengths")
    return np.interp(wavelengths, wl, values)
