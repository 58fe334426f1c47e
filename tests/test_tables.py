"""Spectra as users and makers write them (dichroma.io.tables.read_spectrum): headers,
comments and separators accepted; a bad file refused naming the file and the line, never
quoting what the file holds (issue 18)."""

import numpy as np
import pytest

from dichroma import InputError
from dichroma.io.tables import read_spectrum

WL = [400.0, 500.0, 600.0]
RHO = [0.95, 0.97, 0.98]


@pytest.mark.parametrize(
    "text",
    [
        "400,0.95\n500,0.97\n600,0.98\n",
        "wavelength,reflectance\n400,0.95\n500,0.97\n600,0.98\n",
        "# PTFE, certified 2024\nwavelength,reflectance\n400,0.95\n500,0.97\n600,0.98\n",
        "\ufeffWavelength (nm),Reflectance\r\n400,0.95\r\n500,0.97\r\n600,0.98\r\n",  # a BOM and CRLF (Excel)
        "wavelength;reflectance\n400;0.95\n\n500;0.97  # mid-file comment\n600;0.98\n",
        "400\t0.95\n500\t0.97\n600 0.98\n",
    ],
)
def test_layouts_people_write_read_the_same(tmp_path, text):
    path = tmp_path / "white.csv"
    path.write_text(text, encoding="utf-8")
    wl, rho = read_spectrum(path, "reflectance", positive=True)
    np.testing.assert_array_equal(wl, WL)
    np.testing.assert_array_equal(rho, RHO)


@pytest.mark.parametrize(
    "text, line",
    [
        ("wavelength,reflectance\nunits,fraction\n400,0.95\n500,0.97\n", 2),  # two header lines
        ("400,0.95\n500,SECRET-TOKEN-123\n600,0.98\n", 2),
        ("400,0.95,1\n500,0.97,1\n", 1),
        ("SECRET-TOKEN-123:x:0:0:root:/root:/bin/bash\nroot:x:0:0\n", 2),
    ],
)
def test_a_bad_line_is_named_by_number_not_quoted(tmp_path, text, line):
    path = tmp_path / "white.csv"
    path.write_text(text)
    with pytest.raises(InputError) as info:
        read_spectrum(path, "reflectance")
    message = str(info.value)
    assert str(path) in message and f"line {line} " in message
    said = message.replace(str(path), "")
    assert "SECRET" not in said and "root" not in said and "fraction" not in said


def test_binary_file_is_not_quoted(tmp_path):
    path = tmp_path / "white.csv"
    path.write_bytes(b"\xff\xfe\x00SECRET\x80\x81")
    with pytest.raises(InputError, match="not a text file") as info:
        read_spectrum(path)
    assert "SECRET" not in str(info.value)


def test_too_few_rows_and_order(tmp_path):
    path = tmp_path / "s.csv"
    path.write_text("wavelength,value\n400,1\n")
    with pytest.raises(InputError, match="at least 2 rows; got 1"):
        read_spectrum(path)
    path.write_text("500,1\n400,1\n")
    with pytest.raises(InputError, match="must increase"):
        read_spectrum(path)
