"""What calibration found, as text: the lines ``dichroma calibrate`` prints (the wavelength fit,
the saturation ceiling, the noise) and a note for each thing it left out or flagged, read from
the measurement's attributes (docs/acquisition.md)."""

from __future__ import annotations

import numpy as np

from .captures import PLATEAU_MARGIN_SD


def calibration_lines(ds) -> list[str]:
    """What calibration found, as lines of text: the wavelength fit, the saturation ceiling
    and the share of saturated samples, then a ``note:`` for each of :func:`calibration_notes`."""
    attrs = ds.attrs
    lines = []
    if attrs.get("wavelength_fit_correlation") is not None:
        coefficients = np.atleast_1d(attrs.get("wavelength_fit_coefficients", []))
        terms = [f"{attrs['wavelength_fit_intercept']:.3f}", f"{attrs['wavelength_fit_slope']:.5f}·row"]
        terms += [f"{c:.4g}·row^{k}" for k, c in enumerate(coefficients[2:], start=2)]
        lines.append(f"wavelength fit: λ = {' + '.join(terms)} nm, C = {attrs['wavelength_fit_correlation']:.6f}")
    if "saturation_photosites" in attrs:
        low, high = np.atleast_1d(attrs["saturation_count_range"])
        ceiling = f"saturation ceiling per photosite, {low:g}–{high:g} counts"
    else:
        ceiling = f"saturation ceiling {attrs['saturation_count']:g} counts"
    lines.append(f"{ceiling} ({attrs['saturation_source']}); {float(ds['saturated'].mean()):.2%} of samples saturated")
    if "noise_gain_counts" in attrs:
        lines.append(
            f"noise: the dark frames' read noise, and a shot-noise variance of {attrs['noise_gain_counts']:.3g} "
            f"counts² per count of signal (about {1 / attrs['noise_gain_counts']:.3g} electrons per count; photon "
            "transfer of the white frames): var(E) = noise_sd² + noise_gain·E"
        )
    return lines + [f"note: {note}" for note in calibration_notes(attrs)]


def calibration_notes(attrs):
    """What calibration left out or flagged, from the measurement's attributes (docs/acquisition.md)."""
    if "saturation_photosites" in attrs:
        low, high = np.atleast_1d(attrs["saturation_count_range"])
        yield (
            f"{attrs['saturation_photosites']} of {attrs['saturation_photosites_of']} photosites (pixel, sensor row) "
            f"clip at a ceiling of their own, {low:g}–{high:g} counts; the others are taken to clip at "
            f"{attrs['saturation_count']:.6g}, the lowest less {attrs['saturation_margin']:.3g} counts "
            f"({PLATEAU_MARGIN_SD:g} dark-noise SDs)"
        )
    if "saturation_undecided" in attrs:
        yield (
            f"no saturation plateau found: the largest count, {attrs['saturation_undecided']:g}, recurs too seldom "
            f"in every photosite; the ceiling is assumed at {attrs['saturation_count']:g}. If highlights clip, "
            "set [instrument] saturation_count"
        )
    if "wavelength_fit_residuals_nm" in attrs:
        residuals = np.atleast_1d(attrs["wavelength_fit_residuals_nm"])
        centres = np.atleast_1d(attrs["wavelength_fit_filters_nm"])
        degree = {1: "line", 2: "quadratic"}.get(int(attrs["wavelength_fit_degree"]), "cubic")
        yield (
            f"filter residuals of the wavelength fit ({degree}): "
            + ", ".join(f"{c:g} nm {r:+.3f}" for c, r in zip(centres, residuals))
            + f" nm; largest {np.abs(residuals).max():.3f} nm"
        )
    if "unused_filters" in attrs:
        yield f"filters left out of the wavelength fit: {attrs['unused_filters']}"
    if "white_saturated_rows" in attrs:
        yield (
            f"the white reference reached the ceiling at {attrs['white_saturated_rows']} (pixel, sensor row) pairs; "
            "every sample calibrated with them is flagged saturated"
        )
    if "invalid_white_rows" in attrs:
        yield (
            f"{attrs['invalid_white_rows']} (pixel, sensor row) pairs have no white signal above the dark; "
            "they are left out of their bands' averages"
        )
    if "invalid_white_bands" in attrs:
        yield (
            f"{attrs['invalid_white_bands']} (pixel, band) pairs have no sensor row of usable white signal; "
            "their values are NaN, and the estimate marks those curves INVALID_INPUT"
        )
    if attrs.get("noise_gain_source") == "none":
        yield (
            "the white reference has too few lines to measure the shot noise: noise_sd holds the dark frames' noise "
            "alone, and the fits' chi2 (and POOR_FIT) overstate the misfit of bright curves"
        )
    if "white_level_source" in attrs:
        yield (
            "the white reference has a single line: white_level_sd holds its read noise alone, a lower bound, so "
            "materials' pooled bounds are too narrow"
        )
    if "data_ignore_values" in attrs:
        values = ", ".join(f"{v:g}" for v in np.atleast_1d(attrs["data_ignore_values"]))
        yield f"bands holding a capture's data ignore value ({values}) are NaN there"
    if "ignored_reference_photosites" in attrs:
        yield (
            f"{attrs['ignored_reference_photosites']} photosites (pixel, sensor row) at the data ignore value in a "
            "dark or white frame are left out of their bands"
        )
    if "bad_band_rows" in attrs:
        yield f"{attrs['bad_band_rows']} sensor rows marked bad by the headers' bbl are left out of their bands"
    if "uncovered_bands_nm" in attrs:
        bands = np.atleast_1d(attrs["uncovered_bands_nm"])
        yield f"bands no sensor row covers, dropped: {', '.join(f'{b:g}' for b in bands)} nm"
    if "dropped_bands_nm" in attrs:
        bands = np.atleast_1d(attrs["dropped_bands_nm"])
        yield f"bands without usable white signal in any pixel, dropped: {', '.join(f'{b:g}' for b in bands)} nm"
