"""ENVI cubes (dichroma.acquisition.envi): round trips, headers as real cameras write
them, and every way a file can be broken, each failing with an InputError
that names the file."""

import re
from pathlib import Path

import numpy as np
import pytest

from dichroma import InputError
from dichroma.acquisition.envi import read_cube, write_cube

# SPy warns whenever it lower-cases a key; SPECIM and Headwall headers trigger it on purpose here.
pytestmark = pytest.mark.filterwarnings("ignore:Parameters with non-lowercase names:UserWarning")

LINES, SAMPLES, BANDS = 2, 3, 5  # all different, so a swapped axis cannot pass unnoticed
#: Axis order on disk of a (lines, samples, bands) cube, per interleave.
LAYOUT = {"bil": (0, 2, 1), "bip": (0, 1, 2), "bsq": (2, 0, 1)}
WAVELENGTHS = [400.5, 450.0, 500.25, 550.0, 600.0]


def cube(dtype=np.uint16):
    """Distinct counts: value = 100·line + 10·sample + band."""
    line, sample, band = np.meshgrid(np.arange(LINES), np.arange(SAMPLES), np.arange(BANDS), indexing="ij")
    return (100 * line + 10 * sample + band).astype(dtype)


def on_disk(data, interleave, dtype="<u2"):
    return np.ascontiguousarray(data.transpose(LAYOUT[interleave])).astype(dtype).tobytes()


def lumo_header(
    interleave="bil", *, samples=SAMPLES, lines=LINES, bands=BANDS, wavelengths=WAVELENGTHS, offset=0, byte_order=0
):
    """A header as SPECIM's Lumo writes it: capitalised keys, a multi-line wavelength list."""
    wl = ",\n".join(f" {w}" for w in wavelengths)
    return (
        "ENVI\n"
        "Description = {\n  SPECIM Lumo capture}\n"
        f"Samples = {samples}\n"
        f"Lines = {lines}\n"
        f"Bands = {bands}\n"
        f"Header Offset = {offset}\n"
        "File Type = ENVI Standard\n"
        "Data Type = 12\n"
        f"Interleave = {interleave}\n"
        f"Byte Order = {byte_order}\n"
        f"Wavelength = {{\n{wl}\n}}\n"
        "Wavelength Units = Nanometers\n"
    )


def write_by_hand(folder: Path, stem: str, header: str, payload: bytes, suffix=".raw") -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    hdr = folder / f"{stem}.hdr"
    hdr.write_text(header)
    (folder / f"{stem}{suffix}").write_bytes(payload)
    return hdr


# ---------------------------------------------------------------- round trips


@pytest.mark.parametrize("interleave", ["bil", "bip", "bsq"])
def test_write_read_round_trip(tmp_path, interleave):
    data = cube()
    hdr = write_cube(tmp_path / "c.hdr", data, interleave=interleave, wavelengths=WAVELENGTHS)
    assert hdr == tmp_path / "c.hdr"
    # The file on disk really has that interleave, not just a label in the header.
    assert (tmp_path / "c.raw").read_bytes() == on_disk(data, interleave)
    assert f"interleave = {interleave}" in hdr.read_text()

    got = read_cube(hdr)
    assert got.data.shape == (LINES, SAMPLES, BANDS)
    np.testing.assert_array_equal(got.data, data)
    np.testing.assert_allclose(got.wavelengths, WAVELENGTHS, atol=1e-3)
    assert got.path == hdr


@pytest.mark.parametrize("dtype", [np.uint8, np.int16, np.uint16, np.int32, np.float32, np.float64])
def test_round_trip_keeps_dtype(tmp_path, dtype):
    data = cube(dtype)
    got = read_cube(write_cube(tmp_path / "c.hdr", data, interleave="bip"))
    assert got.data.dtype == np.dtype(dtype)
    np.testing.assert_array_equal(got.data, data)
    assert got.wavelengths is None


@pytest.mark.parametrize("suffix", [".raw", ".dat", ".bin", ".img", ""])
def test_write_cube_suffixes(tmp_path, suffix):
    data = cube()
    hdr = write_cube(tmp_path / "c.hdr", data, suffix=suffix)
    assert (tmp_path / f"c{suffix}").is_file()
    np.testing.assert_array_equal(read_cube(hdr).data, data)


# ---------------------------------------------------------------- headers as cameras write them


@pytest.mark.parametrize("interleave", ["bil", "bip", "bsq", "BIL"])
def test_hand_written_lumo_header(tmp_path, interleave):
    """Mixed-case keys (``Samples = 3``, ``Wavelength = {...}``) as SPECIM Lumo writes them."""
    data = cube()
    hdr = write_by_hand(tmp_path, "scan", lumo_header(interleave), on_disk(data, interleave.lower()))
    got = read_cube(hdr)
    np.testing.assert_array_equal(got.data, data)
    np.testing.assert_array_equal(got.wavelengths, WAVELENGTHS)
    assert got.header["samples"] == "3" and "wavelength" in got.header  # keys reachable in lower case


@pytest.mark.parametrize("suffix", [".raw", ".dat", ".bin", ".img", "", ".RAW", ".DAT"])
def test_data_file_suffixes(tmp_path, suffix):
    data = cube()
    hdr = write_by_hand(tmp_path, "scan", lumo_header("bsq"), on_disk(data, "bsq"), suffix=suffix)
    np.testing.assert_array_equal(read_cube(hdr).data, data)


@pytest.mark.parametrize("suffix", [".Raw", ".Img"])
def test_data_file_suffix_in_mixed_case(tmp_path, suffix):
    data = cube()
    hdr = write_by_hand(tmp_path, "scan", lumo_header("bsq"), on_disk(data, "bsq"), suffix=suffix)
    np.testing.assert_array_equal(read_cube(hdr).data, data)


def test_headwall_comment_lines(tmp_path):
    """``;`` comment lines, some holding ``=``, anywhere between the fields (Headwall)."""
    data = cube()
    header = (
        "ENVI\n"
        "; Hyperspec III, written by Hyperspec software\n"
        "samples = 3\n"
        "; exposure = 12.5 ms\n"
        "lines = 2\n"
        "bands = 5\n"
        ";\n"
        "header offset = 0\n"
        "data type = 12\n"
        "interleave = bil\n"
        "; samples = 99  (a comment, not a field)\n"
        "byte order = 0\n"
        "wavelength = {400.5, 450.0, 500.25, 550.0, 600.0}\n"
    )
    hdr = write_by_hand(tmp_path, "headwall", header, on_disk(data, "bil"), suffix=".img")
    got = read_cube(hdr)
    np.testing.assert_array_equal(got.data, data)
    np.testing.assert_array_equal(got.wavelengths, WAVELENGTHS)


def test_header_offset_and_big_endian(tmp_path):
    data = cube()
    payload = b"\x7f" * 32 + on_disk(data, "bip", dtype=">u2")
    hdr = write_by_hand(tmp_path, "be", lumo_header("bip", offset=32, byte_order=1), payload, suffix=".dat")
    got = read_cube(hdr)
    np.testing.assert_array_equal(got.data, data)


def test_lumo_folder(tmp_path):
    """A SPECIM Lumo capture folder ``<id>/capture/<id>.hdr`` may be named instead of its header."""
    ident = "2024-05-17_014"
    folder = tmp_path / ident
    data = cube()
    dark = np.full_like(data, 64)
    white = data + 1000
    write_by_hand(folder / "capture", ident, lumo_header(), on_disk(data, "bil"))
    write_by_hand(folder / "capture", f"DARKREF_{ident}", lumo_header(), on_disk(dark, "bil"))
    write_by_hand(folder / "capture", f"WHITEREF_{ident}", lumo_header(), on_disk(white, "bil"))

    got = read_cube(folder)
    assert got.path == folder / "capture" / f"{ident}.hdr"
    np.testing.assert_array_equal(got.data, data)
    np.testing.assert_array_equal(got.wavelengths, WAVELENGTHS)
    # Its references are ordinary headers.
    np.testing.assert_array_equal(read_cube(folder / "capture" / f"DARKREF_{ident}.hdr").data, dark)
    np.testing.assert_array_equal(read_cube(folder / "capture" / f"WHITEREF_{ident}.hdr").data, white)


# ---------------------------------------------------------------- errors


def raises_naming(path, *words):
    """Context manager: an InputError whose message names ``path`` and each of ``words``."""

    class Check:
        def __enter__(self):
            self.ctx = pytest.raises(InputError)
            self.info = self.ctx.__enter__()
            return self.info

        def __exit__(self, *exc):
            suppressed = self.ctx.__exit__(*exc)
            message = str(self.info.value)
            assert str(path) in message, message
            for word in words:
                assert word in message, (word, message)
            return suppressed

    return Check()


def test_error_is_a_value_error():
    assert issubclass(InputError, ValueError)


def test_missing_header(tmp_path):
    with raises_naming(tmp_path / "nope.hdr", "no such ENVI header"):
        read_cube(tmp_path / "nope.hdr")


def test_folder_that_is_not_lumo(tmp_path):
    (tmp_path / "scan").mkdir()
    with raises_naming(tmp_path / "scan", "capture/scan.hdr"):
        read_cube(tmp_path / "scan")


def test_missing_data_file(tmp_path):
    hdr = tmp_path / "scan.hdr"
    hdr.write_text(lumo_header())
    (tmp_path / "other.raw").write_bytes(on_disk(cube(), "bil"))  # a binary, but not this header's
    with raises_naming(hdr, "no data file", ".raw"):
        read_cube(hdr)


def test_truncated_data_file(tmp_path):
    payload = on_disk(cube(), "bil")
    hdr = write_by_hand(tmp_path, "scan", lumo_header(), payload[:-4])
    expected = LINES * SAMPLES * BANDS * 2
    with raises_naming(tmp_path / "scan.raw", "scan.hdr", f"{expected - 4} bytes", f"({expected} bytes)", "truncated"):
        read_cube(hdr)


def test_missing_header_offset_bytes(tmp_path):
    """The header promises a 32-byte preamble the file does not have."""
    hdr = write_by_hand(tmp_path, "scan", lumo_header(offset=32), on_disk(cube(), "bil"))
    with raises_naming(tmp_path / "scan.raw", "truncated"):
        read_cube(hdr)


@pytest.mark.parametrize("field, value", [("lines", 3), ("samples", 2), ("bands", 4)])
def test_header_dims_disagree_with_file_size(tmp_path, field, value):
    header = lumo_header(**{field: value}, wavelengths=WAVELENGTHS[:value] if field == "bands" else WAVELENGTHS)
    hdr = write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil"))
    with raises_naming(
        tmp_path / "scan.raw", "scan.hdr", f"holds {LINES * SAMPLES * BANDS * 2} bytes", f"{value} {field}"
    ):
        read_cube(hdr)


def test_header_without_samples(tmp_path):
    header = lumo_header().replace(f"Samples = {SAMPLES}\n", "")
    hdr = write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil"))
    with raises_naming(hdr, "'samples'"):
        read_cube(hdr)


def test_a_layout_field_given_twice_with_two_values_is_refused(tmp_path):
    """SPy keeps the last of two ``samples``: the cube would be read with a layout the header
    also contradicts. The same value twice, and a field name inside a braced description, pass."""
    twice = lumo_header().replace(f"Samples = {SAMPLES}\n", f"Samples = {SAMPLES}\nsamples = {SAMPLES + 1}\n")
    hdr = write_by_hand(tmp_path, "scan", twice, on_disk(cube(), "bil"))
    with raises_naming(hdr, "'samples' is given twice", f"'{SAMPLES}'", f"'{SAMPLES + 1}'"):
        read_cube(hdr)
    same = lumo_header().replace(f"Samples = {SAMPLES}\n", f"Samples = {SAMPLES}\nsamples = {SAMPLES}\n")
    quoted = lumo_header().replace("ENVI\n", "ENVI\ndescription = {a note,\nlines = 999 is not a field}\n", 1)
    for k, text in enumerate((same, quoted)):
        assert read_cube(write_by_hand(tmp_path, f"ok{k}", text, on_disk(cube(), "bil"))).data.shape[1] == SAMPLES


def test_not_an_envi_header(tmp_path):
    hdr = write_by_hand(
        tmp_path, "notes", "samples = 3\nlines = 2\nthis is a lab notebook, not ENVI\n", on_disk(cube(), "bil")
    )
    with raises_naming(hdr, "not a readable ENVI header"):
        read_cube(hdr)


def test_binary_named_as_header(tmp_path):
    """Pointing at the binary instead of the header."""
    write_by_hand(tmp_path, "scan", lumo_header(), on_disk(cube(), "bil"))
    with raises_naming(tmp_path / "scan.raw"):
        read_cube(tmp_path / "scan.raw")


@pytest.mark.parametrize("wavelengths", [WAVELENGTHS[:4], WAVELENGTHS + [650.0]])
def test_wavelength_list_of_wrong_length(tmp_path, wavelengths):
    hdr = write_by_hand(tmp_path, "scan", lumo_header(wavelengths=wavelengths), on_disk(cube(), "bil"))
    with raises_naming(hdr, "'wavelength'", f"{len(wavelengths)} values for {BANDS} bands"):
        read_cube(hdr)


def test_wavelength_not_numbers(tmp_path):
    hdr = write_by_hand(
        tmp_path, "scan", lumo_header(wavelengths=["400", "450", "five hundred", "550", "600"]), on_disk(cube(), "bil")
    )
    with raises_naming(hdr, "'wavelength'", "numbers"):
        read_cube(hdr)


@pytest.mark.parametrize(
    "field, old, new, expected",
    [
        ("interleave", "Interleave = bil", "Interleave = xyz", "one of bil, bip, bsq"),
        ("data type", "Data Type = 12", "Data Type = 99", "an ENVI code of real numbers: 1 (uint8)"),
        ("data type", "Data Type = 12", "Data Type = 6", "12 (uint16)"),  # complex64: no counts
        ("samples", f"Samples = {SAMPLES}", "Samples = ten", "a positive integer"),
        ("lines", f"Lines = {LINES}", "Lines = 0", "a positive integer"),
        ("byte order", "Byte Order = 0", "Byte Order = 2", "0 (little-endian) or 1 (big-endian)"),
        ("header offset", "Header Offset = 0", "Header Offset = -4", "a non-negative integer"),
        # digits to str.isdigit, not to int (a traceback once, found by the hypothesis test)
        ("samples", f"Samples = {SAMPLES}", "Samples = ²", "a positive integer"),
        ("header offset", "Header Offset = 0", "Header Offset = ³", "a non-negative integer"),
    ],
)
def test_a_field_outside_what_envi_defines_is_named(tmp_path, field, old, new, expected):
    """Not read as something else (an unknown interleave once read as bsq): refused, naming
    the field and what ENVI allows, and showing what it holds where that is a number (text
    only by its length: a message never repeats a file's text)."""
    header = lumo_header()
    assert old in header
    hdr = write_by_hand(tmp_path, "scan", header.replace(old, new), on_disk(cube(), "bil"))
    value = new.split(" = ")[1]
    shown = f"got {value}" if re.fullmatch("-?[0-9]+", value) else f"got a text of {len(value)} characters"
    with raises_naming(hdr, f"ENVI field {field!r} must be", expected, shown):
        read_cube(hdr)


# ---------------------------------------------------------------- what real files carry (issue 18)


def independent_read(path: Path, interleave, dtype="<u2"):
    """The cube read with numpy alone from the header's fields: (lines, samples, bands);
    ``path`` is the data file, or its header for ``X.raw``."""
    shape = {"bil": (LINES, BANDS, SAMPLES), "bip": (LINES, SAMPLES, BANDS), "bsq": (BANDS, LINES, SAMPLES)}
    binary = path.with_suffix(".raw") if path.suffix == ".hdr" else path
    raw = np.fromfile(binary, dtype=dtype).reshape(shape[interleave])
    return raw.transpose(np.argsort(LAYOUT[interleave]))


@pytest.mark.parametrize("spelling", ["Bil", "Bip", "Bsq", "BIL", "bIp"])
def test_interleave_in_any_case_reads_its_layout(tmp_path, spelling):
    """SPy reads anything but 'bil'/'BIL'/'bip'/'BIP' as BSQ; the reader must not."""
    interleave = spelling.lower()
    hdr = write_by_hand(tmp_path, "scan", lumo_header(spelling), on_disk(cube(), interleave))
    got = read_cube(hdr).data
    np.testing.assert_array_equal(got, independent_read(hdr, interleave))
    np.testing.assert_array_equal(got, cube())


@pytest.mark.parametrize(
    "unit, factor",
    [("Micrometers", 1e3), ("micrometers", 1e3), ("um", 1e3), ("\u00b5m", 1e3), ("Millimeters", 1e6), ("nm", 1.0)],
)
def test_wavelength_units_are_converted_to_nm(tmp_path, unit, factor):
    wavelengths = [w / factor for w in WAVELENGTHS]
    header = lumo_header(wavelengths=wavelengths).replace("Wavelength Units = Nanometers", f"Wavelength Units = {unit}")
    got = read_cube(write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil")))
    np.testing.assert_allclose(got.wavelengths, WAVELENGTHS, rtol=1e-12)
    assert any("converted" in note for note in got.notes) == (factor != 1.0)


@pytest.mark.parametrize("units_line", ["Wavelength Units = Unknown\n", ""])
def test_micrometre_values_without_their_unit_are_refused(tmp_path, units_line):
    """EnMAP-Box-style values of 0.4–0.6 with the unit unknown are not taken as nanometres."""
    header = lumo_header(wavelengths=[w / 1e3 for w in WAVELENGTHS])
    header = header.replace("Wavelength Units = Nanometers\n", units_line)
    hdr = write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil"))
    with raises_naming(hdr, "0.4005–0.6", "not", "nanometres", "wavelength units = Micrometers"):
        read_cube(hdr)


def test_unknown_unit_with_nanometre_values_reads_as_nm(tmp_path):
    header = lumo_header().replace("Wavelength Units = Nanometers", "Wavelength Units = Unknown")
    got = read_cube(write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil")))
    np.testing.assert_array_equal(got.wavelengths, WAVELENGTHS)


def test_wavenumbers_are_refused_by_name(tmp_path):
    header = lumo_header().replace("Wavelength Units = Nanometers", "Wavelength Units = Wavenumber")
    hdr = write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil"))
    with raises_naming(hdr, "'wavelength units' is a text of 10 characters", "Nanometers, Micrometers"):
        read_cube(hdr)


def test_index_units_give_no_wavelengths(tmp_path):
    header = lumo_header(wavelengths=range(BANDS)).replace("Wavelength Units = Nanometers", "Wavelength Units = Index")
    got = read_cube(write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil")))
    assert got.wavelengths is None and any("band indices" in note for note in got.notes)


def test_spectral_library_is_refused_by_name(tmp_path):
    header = lumo_header().replace("File Type = ENVI Standard", "File Type = ENVI Spectral Library")
    hdr = write_by_hand(tmp_path, "lib", header, on_disk(cube(), "bil"), suffix=".sli")
    with raises_naming(hdr, "spectral library", "not an image cube"):
        read_cube(hdr)


def test_compressed_file_is_refused_by_name(tmp_path):
    header = lumo_header() + "file compression = 1\n"
    hdr = write_by_hand(tmp_path, "scan", header, b"\x1f\x8b compressed, shorter than the cube")
    with raises_naming(hdr, "'file compression' is 1", "compressed"):
        read_cube(hdr)


def test_bad_band_list_and_ignore_value_mark_samples(tmp_path):
    header = lumo_header() + "bbl = {1, 0, 1, 1, 0}\ndata ignore value = 111\nreflectance scale factor = 10000\n"
    got = read_cube(write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil")))
    np.testing.assert_array_equal(got.bad_bands, [False, True, False, False, True])
    assert got.ignore_value == 111 and got.scale == 10000
    excluded = got.excluded(got.data)
    data = cube()
    expected = np.zeros(data.shape, bool)
    expected[..., [1, 4]] = True
    expected |= data == 111  # line 1, sample 1, band 1
    np.testing.assert_array_equal(excluded, expected)
    assert excluded.sum() == 2 * 2 * 3 + 0  # 111 lies in a bad band already
    assert len(got.notes) == 2


def test_all_good_bad_band_list_marks_nothing(tmp_path):
    header = lumo_header() + "bbl = {1, 1, 1, 1, 1}\n"
    got = read_cube(write_by_hand(tmp_path, "scan", header, on_disk(cube(), "bil")))
    assert got.bad_bands is None and got.excluded(got.data) is None


@pytest.mark.parametrize(
    "extra, expected",
    [
        ("bbl = {1, 0, 2, 1, 1}\n", "1 (good band) or 0 (bad band)"),
        ("bbl = {1, 0, 1}\n", "3 values for 5 bands"),
        ("data ignore value = none\n", "'data ignore value' must be a number"),
        ("reflectance scale factor = 0\n", "must be a positive number"),
    ],
)
def test_bad_marking_fields_are_named(tmp_path, extra, expected):
    hdr = write_by_hand(tmp_path, "scan", lumo_header() + extra, on_disk(cube(), "bil"))
    with raises_naming(hdr, expected):
        read_cube(hdr)


@pytest.mark.parametrize("suffix", [".bil", ".BIL", ".hyspex", ".bsq", ".bip"])
def test_data_files_named_by_their_interleave_or_maker(tmp_path, suffix):
    """X.bil beside X.hdr (Headwall, ENVI), X.hyspex (HySpex): found as SPy finds them."""
    interleave = {"bsq": "bsq", "bip": "bip"}.get(suffix.lower().lstrip("."), "bil")
    hdr = write_by_hand(tmp_path, "scan", lumo_header(interleave), on_disk(cube(), interleave), suffix=suffix)
    got = read_cube(hdr)
    assert got.layout.binary.name == f"scan{suffix}"
    np.testing.assert_array_equal(got.data, independent_read(hdr.with_suffix(suffix), interleave))


def test_data_file_preference_and_stems_that_are_prefixes(tmp_path):
    """Of several binaries beside a header, the earliest of DATA_SUFFIXES is read (``scan.raw``
    before ``scan.dat``); ``scan_2.raw`` and ``scan.raw.bak`` are not ``scan``'s, whichever header of
    the folder asks, and each header of one folder scan finds its own."""
    from dichroma.acquisition.envi import data_file, folder_files

    data = cube()
    hdr = write_by_hand(tmp_path, "scan", lumo_header("bsq"), on_disk(data, "bsq"), suffix=".dat")
    (tmp_path / "scan.raw").write_bytes(on_disk(data + 1, "bsq"))
    (tmp_path / "scan.raw.bak").write_bytes(b"not data")
    other = write_by_hand(tmp_path, "scan_2", lumo_header("bsq"), on_disk(data + 2, "bsq"), suffix=".img")
    names = folder_files(tmp_path)
    assert data_file(hdr, names) == tmp_path / "scan.raw"
    assert data_file(other, names) == tmp_path / "scan_2.img"
    np.testing.assert_array_equal(read_cube(hdr, names).data, data + 1)
    np.testing.assert_array_equal(read_cube(other, names).data, data + 2)


@pytest.mark.parametrize("interleave", ["bil", "bip", "bsq"])
def test_read_lines_into_a_buffer(tmp_path, interleave):
    """Lines read into a kept buffer equal those read afresh, and the cube's own lines."""
    from dichroma.acquisition.envi import read_lines

    data = cube()
    hdr = write_by_hand(tmp_path, "scan", lumo_header(interleave), on_disk(data, interleave))
    layout = read_cube(hdr).layout
    buffer = np.full(SAMPLES * BANDS * LINES + 7, 9999, layout.dtype)
    np.testing.assert_array_equal(read_lines(layout, 1, 2, buffer), data[1:2])
    np.testing.assert_array_equal(read_lines(layout, 0, 2, buffer), data)
    np.testing.assert_array_equal(read_lines(layout, 0, 1), data[:1])


def test_read_lines_of_a_file_cut_short_after_it_was_opened(tmp_path):
    from dichroma.acquisition.envi import read_lines

    hdr = write_by_hand(tmp_path, "scan", lumo_header("bil"), on_disk(cube(), "bil"))
    layout = read_cube(hdr).layout
    layout.binary.write_bytes(layout.binary.read_bytes()[:-4])
    with raises_naming(layout.binary, "ends before line 2 of 2"):
        read_lines(layout, 0, 2, np.empty(SAMPLES * BANDS * LINES, layout.dtype))
