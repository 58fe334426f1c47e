"""Naming a material by the nearest reference spectrum (issue 20).

A library is a set of named reflectance spectra: one of colour-science's (:data:`LIBRARIES`:
the ColorChecker measurements, the CIE test colour samples, NIST CQS) or a CSV whose first
column is the wavelength in nm and each further column, headed by its name, a spectrum.

The distance is metamerism-aware: the **spectral angle** between the two spectra (degrees,
over the bands both cover), and the largest **ΔE2000** of the two under D65, A and F11 (two
spectra that match under one light and not another are not one material). A material is
named by the reference of least ΔE; it is **unmatched** (and the nearest name is still
reported) where that ΔE exceeds :data:`MATCH_DELTA_E` or the angle :data:`MATCH_ANGLE`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..appearance.colorimetry import delta_e2000, spectra_to_lab
from ..errors import InputError

#: The libraries by name: colour-science's datasets.
LIBRARIES = {
    "ColorChecker N Ohta": ("SDS_COLOURCHECKERS", "ColorChecker N Ohta"),
    "BabelColor Average": ("SDS_COLOURCHECKERS", "BabelColor Average"),
    "ISO 17321-1": ("SDS_COLOURCHECKERS", "ISO 17321-1"),
    "PMC": ("SDS_COLOURCHECKERS", "PMC"),
    "CIE TCS": ("SDS_TCS", "CIE 1995"),
    "NIST CQS 9.0": ("SDS_VS", "NIST CQS 9.0"),
}
DEFAULT_LIBRARY = "ColorChecker N Ohta"
#: Lights the colour difference is taken under (the largest counts).
LIGHTS = ("D65", "A", "F11")
MATCH_DELTA_E = 3.0
MATCH_ANGLE = 4.0


def library_spectra(library, wavelength):
    """``(names, spectra (R, bands))`` of a library on the bands ``wavelength`` (nm)."""
    wavelength = np.asarray(wavelength, float)
    if str(library) in LIBRARIES:
        import colour
        from colour import quality

        table, key = LIBRARIES[str(library)]
        source = getattr(colour, table, None) or getattr(quality.datasets, table)
        sds = source[key] if key in source else next(iter(source.values()))
        names = list(sds)
        spectra = [np.interp(wavelength, sds[n].wavelengths, sds[n].values) for n in names]
        return names, np.array(spectra)
    path = Path(str(library))
    if path.suffix.lower() != ".csv":
        raise InputError(f"library {library!r}: use one of {', '.join(LIBRARIES)} or a CSV file")
    return _csv_library(path, wavelength)


def _csv_library(path, wavelength):
    if not path.is_file():
        raise InputError(f"{path}: no such file")
    try:
        lines = [line for line in path.read_text(encoding="utf-8").splitlines() if line.strip()]
    except (OSError, UnicodeDecodeError):
        raise InputError(f"{path}: cannot be read as text") from None
    lines = [line for line in lines if not line.lstrip().startswith("#")]
    if len(lines) < 3:
        raise InputError(f"{path}: a library needs a header line and at least two rows")
    header = [cell.strip() for cell in lines[0].split(",")]
    if all(_is_number(cell) for cell in header):
        raise InputError(
            f"{path}: line 1 must name the columns (wavelength, then one name per spectrum), not hold numbers"
        )
    if len(header) < 2:
        raise InputError(f"{path}: line 1 must name the wavelength column and at least one spectrum")
    rows = []
    for number, line in enumerate(lines[1:], start=2):
        cells = line.split(",")
        try:
            values = [float(c) for c in cells]
        except ValueError:
            raise InputError(f"{path}, line {number}: expected {len(header)} numbers") from None
        if len(values) != len(header) or not np.isfinite(values).all():
            raise InputError(f"{path}, line {number}: expected {len(header)} finite numbers")
        rows.append(values)
    table = np.array(rows)
    order = np.argsort(table[:, 0])
    table = table[order]
    if np.any(np.diff(table[:, 0]) <= 0):
        raise InputError(f"{path}: the wavelengths must differ from row to row")
    if table[0, 0] > wavelength[0] + 1e-6 or table[-1, 0] < wavelength[-1] - 1e-6:
        raise InputError(
            f"{path}: the spectra cover {table[0, 0]:g}–{table[-1, 0]:g} nm, the bands {wavelength[0]:g}–"
            f"{wavelength[-1]:g} nm"
        )
    spectra = np.array([np.interp(wavelength, table[:, 0], table[:, j]) for j in range(1, table.shape[1])])
    return header[1:], spectra


def _is_number(text):
    try:
        float(text)
    except ValueError:
        return False
    return True


def spectral_angle(a, b):
    """Angle (degrees) between spectra ``a (..., B)`` and ``b (..., B)``."""
    dot = (a * b).sum(axis=-1)
    norm = np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1)
    return np.degrees(np.arccos(np.clip(dot / np.where(norm > 0, norm, 1.0), -1.0, 1.0)))


def colour_differences(a, b, wavelength):
    """``(…, R)`` the largest ΔE2000 under :data:`LIGHTS` between each of ``a (M, B)`` and each of ``b (R, B)``."""
    worst = np.zeros((len(a), len(b)))
    for light in LIGHTS:
        lab_a = spectra_to_lab(a, wavelength, light)[:, None, :]
        lab_b = spectra_to_lab(b, wavelength, light)[None, :, :]
        worst = np.maximum(worst, delta_e2000(lab_a, lab_b))
    return worst


def match(spectra, wavelength, library=DEFAULT_LIBRARY):
    """For each spectrum ``(M, B)``: the nearest reference's name, its ΔE (the largest under
    :data:`LIGHTS`), its spectral angle, whether it is a match, and its spectrum ``(M, B)``."""
    names, references = library_spectra(library, wavelength)
    spectra = np.clip(np.nan_to_num(np.asarray(spectra, float)), 0.0, None)
    de = colour_differences(spectra, references, wavelength)
    nearest = np.argmin(de, axis=1)
    angle = spectral_angle(spectra, references[nearest])
    distance = de[np.arange(len(spectra)), nearest]
    matched = (distance <= MATCH_DELTA_E) & (angle <= MATCH_ANGLE)
    return [names[i] for i in nearest], distance, angle, matched, references[nearest]
