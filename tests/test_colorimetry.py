"""Colorimetry (SPEC §8) against colour-science's own functions."""

import colour
import numpy as np
import pytest

from dichroma import InputError
from dichroma.appearance.colorimetry import (
    illuminant_spd,
    illuminant_xy,
    spectra_to_lab,
    spectra_to_srgb,
    spectra_to_xyz,
    tone_map,
)

pytestmark = pytest.mark.filterwarnings("ignore::colour.utilities.ColourRuntimeWarning")  # its own alignments

CHART = colour.SDS_COLOURCHECKERS["ColorChecker N Ohta"]
WL = np.arange(380.0, 781.0, 5.0)
SPECTRA = np.stack([sd.values for sd in CHART.values()])


@pytest.mark.parametrize("name", ["D65", "A", "F2"])
def test_colorchecker_matches_colour_science(name):
    spd = illuminant_spd(name)
    want = np.stack([colour.sd_to_XYZ(sd, illuminant=spd) for sd in CHART.values()]) / 100.0
    got = spectra_to_xyz(SPECTRA, WL, name)
    np.testing.assert_allclose(got, want, atol=1e-6, rtol=0)
    np.testing.assert_allclose(spectra_to_srgb(SPECTRA, WL, name, tone="none"), colour.XYZ_to_sRGB(want), atol=1e-6)


def test_other_grids_match_colour_science():
    wl = np.arange(400.0, 701.0, 10.0)
    sd = CHART["red"].copy().align(colour.SpectralShape(400, 700, 10))
    want = colour.sd_to_XYZ(sd, illuminant=illuminant_spd("D65")) / 100.0
    np.testing.assert_allclose(spectra_to_xyz(sd.values, wl), want, atol=1e-6)


@pytest.mark.parametrize("name", ["E", "D65", "A", "F2", "F11", "LED-B3"])
def test_perfect_white_has_y_one_and_the_illuminants_chromaticity(name):
    xyz = spectra_to_xyz(np.ones(WL.size), WL, name)
    assert xyz[1] == pytest.approx(1.0, abs=1e-12)
    if name == "D65":
        np.testing.assert_allclose(illuminant_xy(name), [0.3127, 0.3290], atol=2e-4)
    if name == "E":
        np.testing.assert_allclose(illuminant_xy(name), [1 / 3, 1 / 3], atol=2e-4)


def test_highlights_exceed_y_one_and_tone_operators():
    assert spectra_to_xyz(np.full(WL.size, 3.0), WL)[1] == pytest.approx(3.0)
    rgb = np.array([[0.2, 0.4, 0.6], [2.0, 3.0, 4.0]])
    np.testing.assert_array_equal(tone_map(rgb, "clip")[1], [1.0, 1.0, 1.0])
    reinhard = tone_map(rgb, "reinhard")
    assert (reinhard <= 1).all() and reinhard[1].max() == pytest.approx(1.0)  # the brightest pixel is white
    np.testing.assert_allclose(reinhard[1] / reinhard[1].max(), rgb[1] / rgb[1].max())  # hue kept
    m, top = 0.6, 4.0
    np.testing.assert_allclose(reinhard[0], rgb[0] * (1 + m / top**2) / (1 + m))
    np.testing.assert_allclose(tone_map(rgb, "none", exposure=1.0), 2 * rgb)


def test_lab_of_white_and_a_csv_illuminant(tmp_path):
    np.testing.assert_allclose(spectra_to_lab(np.ones(WL.size), WL, "A"), [100.0, 0.0, 0.0], atol=1e-9)
    spd = illuminant_spd("A")
    path = tmp_path / "halogen.csv"
    path.write_text("".join(f"{w:g},{v}\n" for w, v in zip(spd.wavelengths, spd.values)))
    np.testing.assert_allclose(spectra_to_xyz(SPECTRA, WL, str(path)), spectra_to_xyz(SPECTRA, WL, "A"), atol=1e-9)


def test_errors():
    with pytest.raises(InputError, match="illuminant"):
        spectra_to_xyz(SPECTRA, WL, "D42")
    with pytest.raises(InputError, match="wavelengths"):
        spectra_to_xyz(SPECTRA[:, :10], WL)
    with pytest.raises(InputError, match="tone"):
        tone_map(np.ones(3), "filmic")


def test_irregular_grids_are_interpolated_onto_one_nanometre():
    wl = np.array([380, 390, 405, 420, 450, 470, 500, 520, 550, 580, 600, 630, 650, 680, 700, 730, 760, 780.0])
    sd = CHART["orange"]
    values = np.interp(wl, sd.wavelengths, sd.values)
    fine = np.arange(380.0, 781.0, 1.0)
    want = spectra_to_xyz(np.interp(fine, wl, values), fine)  # the same spectrum, interpolated by hand
    np.testing.assert_allclose(spectra_to_xyz(values, wl), want, atol=1e-12)
    np.testing.assert_allclose(spectra_to_xyz(values, wl), spectra_to_xyz(sd.values, WL), atol=0.01)


def test_coarse_regular_grid_is_interpolated_like_an_irregular_one():
    """A 100 nm grid is regular but has no ASTM E308 table: 1 nm interpolation, then colour-science."""
    import warnings

    import colour

    from dichroma.appearance.colorimetry import spectra_to_xyz

    wl, r = np.arange(400.0, 701.0, 100.0), np.array([0.2, 0.5, 0.8, 0.3])
    fine = np.arange(400.0, 701.0, 1.0)
    cmfs, d65 = colour.MSDS_CMFS["CIE 1931 2 Degree Standard Observer"], colour.SDS_ILLUMINANTS["D65"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        want = colour.sd_to_XYZ(colour.SpectralDistribution(np.interp(fine, wl, r), domain=fine), cmfs, d65)
        white = colour.sd_to_XYZ(colour.SpectralDistribution(np.ones(fine.size), domain=fine), cmfs, d65)
    np.testing.assert_allclose(spectra_to_xyz(r, wl), want / white[1], rtol=1e-12)
