"""Property-based fuzzing of the text readers (issue 18, item 8), beside the seeded mutation
corpora of test_fuzz_files and test_fuzz_manifest: whatever text a spectrum CSV or an ENVI
header holds, reading it either gives what the format promises or one InputError that names
the file and quotes nothing of it."""

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dichroma import InputError
from dichroma.acquisition.envi import read_cube, write_cube
from dichroma.io.tables import read_spectrum

#: A secret planted in every generated file: no message may print it.
SECRET = "s3cr3t-9f2a"

CSV_LINE = st.one_of(
    st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.floats(allow_nan=True, allow_infinity=True)).map(
        lambda p: f"{p[0]!r},{p[1]!r}"
    ),
    st.just("wavelength,reflectance"),
    st.just(f"# {SECRET}"),
    st.just(""),
    st.text(max_size=30).map(lambda t: t.replace("\r", "")),
    st.integers(300, 900).map(lambda w: f"{w};0.5"),
)
SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


@SETTINGS
@given(lines=st.lists(CSV_LINE, max_size=12))
def test_any_csv_reads_as_a_spectrum_or_is_refused_by_name(tmp_path, lines):
    path = tmp_path / "s.csv"
    path.write_text("\n".join(lines + [SECRET]) if len(lines) % 3 == 0 else "\n".join(lines), encoding="utf-8")
    try:
        wl, values = read_spectrum(path, "reflectance")
    except InputError as err:
        message = str(err)
        assert message.startswith(f"{path}: ") and SECRET not in message, message
        return
    assert wl.ndim == values.ndim == 1 and wl.size == values.size >= 2
    assert np.isfinite(wl).all() and np.isfinite(values).all() and (np.diff(wl) > 0).all() and (values >= 0).all()


HEADER_VALUES = st.one_of(
    st.integers(-3, 10**12).map(str),
    st.sampled_from(["bil", "Bip", "BSQ", "bsq ", "{1, 0, 1}", "Micrometers", "ENVI Spectral Library", "1", "12", "4"]),
    st.text(max_size=12).map(lambda t: t.replace("\n", " ")),
    st.just(SECRET),
)
#: ENVI's ``data type`` codes and the numpy types they stand for (the ENVI header documentation).
ENVI_TYPES = {1: "u1", 2: "i2", 3: "i4", 4: "f4", 5: "f8", 12: "u2", 13: "u4", 14: "i8", 15: "u8"}


def header_fields(text):
    """The ``key = value`` lines of a header, keys lower-cased."""
    pairs = (line.split("=", 1) for line in text.splitlines() if "=" in line)
    return {key.strip().lower(): value.strip() for key, value in pairs}


def independent_read(raw, fields):
    """The cube (lines, samples, bands) the header's fields describe, read with numpy alone."""
    lines, samples, bands = (int(fields[k]) for k in ("lines", "samples", "bands"))
    order = ">" if int(fields["byte order"]) == 1 else "<"
    dtype = np.dtype(order + ENVI_TYPES[int(fields["data type"])])
    flat = np.fromfile(raw, dtype=dtype, count=lines * samples * bands, offset=int(fields["header offset"]))
    layout = fields["interleave"].lower()
    shape = {"bil": (lines, bands, samples), "bip": (lines, samples, bands), "bsq": (bands, lines, samples)}[layout]
    return flat.reshape(shape).transpose({"bil": (0, 2, 1), "bip": (0, 1, 2), "bsq": (1, 2, 0)}[layout])


FIELDS = ["samples", "lines", "bands", "data type", "interleave", "byte order", "header offset", "wavelength units"]


@SETTINGS
@given(changes=st.dictionaries(st.sampled_from(FIELDS), HEADER_VALUES, max_size=4))
def test_any_header_reads_its_cube_or_is_refused_by_name(tmp_path, changes):
    """A valid header with up to four fields given any value: the cube reads with the shape
    and values its (changed) header describes (an independent numpy read of its fields), or
    one InputError naming the header or its data file."""
    data = np.arange(2 * 3 * 4, dtype=np.uint16).reshape(2, 3, 4)
    header = write_cube(tmp_path / "c.hdr", data, wavelengths=[400, 500, 600, 700])
    text = header.read_text()
    for field, value in changes.items():
        lines = [line for line in text.splitlines() if not line.lower().startswith(f"{field} =")]
        text = "\n".join(lines + [f"{field} = {value}"]) + "\n"
    header.write_text(text)
    try:
        cube = read_cube(header)
    except InputError as err:
        message = str(err)
        assert message.startswith((f"{header}: ", f"{header.with_suffix('.raw')}: ")), message
        assert SECRET not in message, message
        return
    got = np.asarray(cube.data)
    assert got.ndim == 3 and got.dtype.kind in "uif"
    np.testing.assert_array_equal(got, independent_read(header.with_suffix(".raw"), header_fields(text)))
