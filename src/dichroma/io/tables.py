"""Spectra as two-column CSV files, ``wavelength,value`` (nm), as users and
instrument makers write them: ``#`` comments and one header line allowed; and the
ranges, lists and values the command line gives as text."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from ..errors import InputError

#: Largest spectrum file read (bytes): a spectrum has hundreds of rows, not millions.
MAX_SPECTRUM_BYTES = 16 * 2**20
#: What separates the two columns: a comma (CSV), a semicolon, tabs or spaces.
SEPARATORS = re.compile(r"\s*[,;]\s*|\s+")


def read_spectrum(path, quantity="value", *, positive=False, min_rows=2):
    """``(wavelengths, values)`` of a CSV ``wavelength,<quantity>``: increasing
    wavelengths, finite values (``positive``: above 0, else not negative), at least
    ``min_rows`` rows. ``#`` comments and blank lines may stand anywhere, and the first
    other line may be a header (``wavelength,reflectance``); columns may also be separated
    by ``;``, tabs or spaces. Raises :class:`InputError` naming the file and what was
    expected, and the line number of a bad line, never what the file holds."""
    path = Path(path)
    expected = f"two numeric columns 'wavelength,{quantity}'"
    if not path.is_file():
        raise InputError(f"{path}: no such file (expected a CSV of {expected})")
    size = path.stat().st_size
    if size > MAX_SPECTRUM_BYTES:
        raise InputError(f"{path}: {size} bytes, too large for a spectrum (expected a CSV of {expected})")
    try:
        text = path.read_text(encoding="utf-8-sig")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file (expected a CSV of {expected})") from None
    rows, header_seen = [], False
    for number, line in enumerate(text.splitlines(), start=1):
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        fields = [f for f in SEPARATORS.split(line) if f]
        try:
            row = [float(f) for f in fields]
        except ValueError:
            row = None
        if row is None or len(row) != 2:
            if row is None and not rows and not header_seen:  # the header line
                header_seen = True
                continue
            raise InputError(f"{path}: line {number} is not two numbers (expected {expected})")
        rows.append(row)
    table = np.asarray(rows, dtype=float).reshape(-1, 2)
    if table.shape[0] < min_rows:
        raise InputError(f"{path}: expected {expected} in at least {min_rows} rows; got {table.shape[0]}")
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
        what = "no such file" if not path.exists() else "not a file"
        raise InputError(f"--{name}: {text!r} is not a number, and as a CSV file: {what}")
    wl, values = read_spectrum(path)
    wavelengths = np.asarray(wavelengths, dtype=float)
    if wavelengths.min() < wl[0] or wavelengths.max() > wl[-1]:
        raise InputError(f"{path}: covers {wl[0]:g}–{wl[-1]:g} nm, not the requested wavelengths")
    return np.interp(wavelengths, wl, values)
