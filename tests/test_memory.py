"""Sizes checked before allocation (issue 18, item 5): headers and files that declare far more
data than they hold, or than this process may use, are refused naming the file, with nothing
written; what is computed in blocks gives what it gives in one piece."""

import os
import subprocess
import sys
import textwrap
import types
from pathlib import Path

import h5netcdf
import numpy as np
import pytest
from typer.testing import CliRunner

import dichroma.io.memory
from dichroma import InputError
from dichroma.acquisition import captures
from dichroma.acquisition.calibration import calibrate
from dichroma.acquisition.envi import write_cube
from dichroma.cli import app
from dichroma.io.memory import available_bytes, check_memory
from dichroma.stream import estimate_file
from dichroma.synthetic.captures import simulate

HUGE_LINES = 10_000_000


def declare_lines(header: Path, lines: int) -> None:
    """Rewrite an ENVI header to declare ``lines`` lines and extend its data file, sparsely,
    to the size that header describes (nothing is written to disk)."""
    text = header.read_text()
    fields = dict(line.split(" = ", 1) for line in text.splitlines() if " = " in line)
    header.write_text(text.replace(f"lines = {fields['lines']}", f"lines = {lines}"))
    size = int(fields["samples"]) * int(fields["bands"]) * lines * 2  # uint16 (data type 12)
    os.truncate(header.with_suffix(".raw"), size)


@pytest.fixture
def acq(tmp_path):
    return simulate(tmp_path / "acq", lines=2, pixels=3, light_step=15.0).parent


def test_available_bytes_respects_the_address_space_limit():
    script = textwrap.dedent(
        """
        import resource
        from dichroma.io.memory import available_bytes
        resource.setrlimit(resource.RLIMIT_AS, (3 * 2**30, resource.RLIM_INFINITY))
        print(available_bytes())
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert int(out) <= 3 * 2**30
    assert 0 < available_bytes()


def test_check_memory_names_the_file_and_the_sizes(monkeypatch):
    monkeypatch.setattr(dichroma.io.memory, "available_bytes", lambda: 2_000_000_000)
    check_memory(1_999_999_999, "x.nc", "it")  # fits: nothing raised
    with pytest.raises(InputError, match=r"^x\.nc: it would take 3 GB of memory, .* \(2 GB\); do less$"):
        check_memory(3_000_000_000, "x.nc", "it", "do less")


def test_calibrate_refuses_captures_declaring_more_lines_than_memory(acq, tmp_path, monkeypatch):
    """An ENVI header of 10,000,000 lines over a sparse file: the measurement it asks for
    (158 GB) is refused from the first header, before any capture is read."""
    # the message states the memory free; held fixed, so that the two runs below say the same
    monkeypatch.setattr(dichroma.io.memory, "available_bytes", lambda: 20_000_000_000)
    for header in sorted((acq / "captures").glob("*.hdr")):
        declare_lines(header, HUGE_LINES)
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(InputError) as info:
        calibrate(acq / "acquisition.toml", output=tmp_path / "m.nc")
    message = str(info.value)
    assert message.startswith(str(acq / "captures" / "light_000.hdr"))
    assert f"{HUGE_LINES} lines" in message and ".zarr" in message
    assert sorted(os.listdir(tmp_path)) == before
    result = CliRunner().invoke(app, ["calibrate", str(acq), "-o", str(tmp_path / "m.nc")])
    assert result.exit_code == 2 and result.stderr.strip().splitlines() == [f"error: {message}"]


def test_calibrate_refuses_a_reference_frame_too_large_to_read(acq, tmp_path):
    declare_lines(acq / "references" / "dark_0.hdr", HUGE_LINES)
    with pytest.raises(InputError, match=r"dark_0\.hdr: the reference frame, read as floating point, would take"):
        calibrate(acq / "acquisition.toml", output=tmp_path / "m.zarr")
    assert sorted(os.listdir(tmp_path)) == ["acq"]


def test_a_map_the_address_space_cannot_hold_is_refused(tmp_path):
    """SPy's memory map fails under ``ulimit -v`` (it returns nothing and numpy raises):
    one InputError naming the data file."""
    write_cube(tmp_path / "c.hdr", np.zeros((2, 3, 4), np.uint16))
    declare_lines(tmp_path / "c.hdr", 2_000_000_000)  # 48 GB, sparse
    script = textwrap.dedent(
        f"""
        import resource
        from dichroma import InputError
        from dichroma.acquisition.envi import read_cube
        resource.setrlimit(resource.RLIMIT_AS, (4 * 2**30, resource.RLIM_INFINITY))
        try:
            read_cube({str(tmp_path / "c.hdr")!r})
        except InputError as err:
            print(err)
        """
    )
    out = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True).stdout
    assert out.startswith(f"{tmp_path / 'c.raw'}: cannot be memory-mapped"), out


def sparse_measurement(path: Path, lines: int) -> Path:
    """A NetCDF measurement whose reflection and flags were never written: a few kB on disk
    for ``lines`` × 3 × 3 × 241 samples declared."""
    with h5netcdf.File(path, "w") as f:
        f.dimensions = {"line": lines, "pixel": 3, "wavelength": 3, "incidence": 241}
        f.create_variable("wavelength", ("wavelength",), "f8")[:] = [450, 550, 650]
        f.create_variable("incidence", ("incidence",), "f8")[:] = np.linspace(-90, 90, 241)
        dims = ("line", "pixel", "wavelength", "incidence")
        f.create_variable("reflection", dims, "f4", chunks=(1, 3, 3, 241))
        f.create_variable("saturated", dims, "i1", chunks=(1, 3, 3, 241))
        f.create_variable("noise_sd", ("wavelength",), "f8")[:] = 0.01
    return path


def test_a_measurement_whose_flags_exceed_memory_is_refused_at_open(tmp_path, monkeypatch):
    path = sparse_measurement(tmp_path / "m.nc", 1000)  # 2.2 M flags, read as int8 and bool: 4.3 MB
    assert path.stat().st_size < 100_000
    monkeypatch.setattr(dichroma.io.memory, "available_bytes", lambda: 4_000_000)
    with pytest.raises(InputError, match=r"m\.nc: its saturated flags, read into memory, would take 4\.34 MB"):
        estimate_file(path, tmp_path / "p.zarr")
    assert sorted(os.listdir(tmp_path)) == ["m.nc"]


def test_an_in_memory_estimate_beyond_memory_is_refused_but_streams(tmp_path, monkeypatch):
    path = sparse_measurement(tmp_path / "m.nc", 4)  # 8,676 samples, 43 kB with their flags
    monkeypatch.setattr(dichroma.io.memory, "available_bytes", lambda: 60_000)
    with pytest.raises(InputError, match=r"m\.nc: estimated in memory \(a \.nc output\), would take .*\.zarr"):
        estimate_file(path, tmp_path / "p.nc")
    assert sorted(os.listdir(tmp_path)) == ["m.nc"]
    run = estimate_file(path, tmp_path / "p.zarr")  # block by block: each block fits
    assert run.curves == 4 * 3 * 3


def test_photosite_tops_in_line_blocks_equal_one_pass(monkeypatch):
    """The largest count per photosite and how often it occurs, folded over captures, the same
    whatever the block of lines compared at once."""
    rng = np.random.default_rng(3)
    stack = rng.integers(0, 6, size=(3, 7, 4, 5))  # captures × lines × samples × rows: many ties

    def folded():
        top = count = None
        for data in stack:
            cube = types.SimpleNamespace(data=data, ignore_value=None)
            _, top, count = captures.photosite_tops(cube, top, count)
        return top, count

    monkeypatch.setattr(captures, "SCAN_LINES", 2)
    top, count = folded()
    expected_top = stack.max(axis=(0, 1))
    np.testing.assert_array_equal(top, expected_top)
    np.testing.assert_array_equal(count, (stack == expected_top).sum(axis=(0, 1)))
    monkeypatch.setattr(captures, "SCAN_LINES", 100)
    np.testing.assert_array_equal(folded()[1], count)
