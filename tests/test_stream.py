"""Streamed, resumable and distributed estimation into Zarr (dichroma.stream)."""

import os
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import xarray as xr
import zarr

import dichroma
from dichroma import stream
from dichroma.errors import InputError
from dichroma.synthetic.measurements import measurement


@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    path = tmp_path_factory.mktemp("scan") / "scan.zarr"
    ds, _ = measurement(
        shape=(9, 4),
        wavelengths=np.arange(400.0, 701.0, 50.0),
        noise=0.02,
        saturation=0.3,
        normal_tilt=np.linspace(-5, 5, 4),
        seed=7,
    )
    dichroma.save_dataset(ds, path)
    return path


def in_memory(path, **options):
    return dichroma.estimate(dichroma.open_measurement(path).load(), **options)


def assert_same(got_path, want):
    got = dichroma.open_parameters(got_path).load()
    assert got.attrs["complete"] == 1 and stream.DONE not in got
    xr.testing.assert_identical(got.drop_attrs(), want.drop_attrs())  # every value bit for bit


def test_memory_sizes():
    assert stream.parse_memory("2GB") == 2_000_000_000
    assert stream.parse_memory("1.5GiB") == int(1.5 * 2**30)
    assert stream.parse_memory("512 MB") == 512_000_000
    assert stream.parse_memory(3e9) == 3_000_000_000
    for bad in ("lots", "2 parsecs", "10MB", "-1GB"):
        with pytest.raises(InputError, match="memory"):
            stream.parse_memory(bad)


def test_blocks_follow_the_budget(scan):
    ds = dichroma.open_measurement(scan)
    lead, small = stream.plan(ds, "60MB")
    _, large = stream.plan(ds, "8GB")
    assert lead == "line" and small == 1 and large == ds.sizes["line"]


def test_blocks_never_straddle_a_stored_chunk():
    assert stream.block_slices(9, 4) == [slice(0, 4), slice(4, 8), slice(8, 9)]
    assert stream.block_slices(10, 2, 4) == [slice(0, 2), slice(2, 4), slice(4, 6), slice(6, 8), slice(8, 10)]
    assert stream.block_slices(9, 3, 4) == [slice(0, 3), slice(3, 4), slice(4, 7), slice(7, 8), slice(8, 9)]


def test_each_stored_chunk_is_read_once_and_each_block_estimated_once(scan, tmp_path, monkeypatch):
    """Blocks smaller than the stored chunks are cut from each chunk read once; the first
    block lays out the output and is written, not estimated again."""
    chunked = tmp_path / "chunked.zarr"
    ds = dichroma.open_measurement(scan).load()
    for name in ds.variables:
        ds[name].encoding.clear()
    ds.chunk({"line": 4}).to_zarr(chunked, consolidated=False)
    real_read, real_estimate = stream.read_block, stream.estimate_block
    reads, estimates = [], []
    monkeypatch.setattr(
        stream, "read_block", lambda source, rows, lead: reads.append(rows) or real_read(source, rows, lead)
    )
    monkeypatch.setattr(stream, "estimate_block", lambda part, *a: estimates.append(1) or real_estimate(part, *a))
    summary = stream.estimate_store(chunked, tmp_path / "p.zarr", memory="60MB")
    assert summary.lines_per_block == 1 and summary.blocks == summary.written == 9
    assert reads == [slice(0, 4), slice(4, 8), slice(8, 9)]
    assert len(estimates) == 9
    assert_same(tmp_path / "p.zarr", in_memory(scan))


@pytest.mark.parametrize("options", [{}, dict(method="censored", joint=True), dict(fresnel="estimate")])
@pytest.mark.slow
def test_streamed_equals_in_memory(scan, tmp_path, options):
    out = tmp_path / "p.zarr"
    summary = stream.estimate_store(scan, out, memory="60MB", **options)
    assert summary.blocks == 9 and summary.written == 9 and summary.skipped == 0
    assert_same(out, in_memory(scan, **options))


def test_interrupted_run_resumes_only_missing_blocks(scan, tmp_path, monkeypatch):
    out = tmp_path / "p.zarr"
    real = stream.write_params
    calls = []

    def flaky(output, index, *args, **kwargs):  # the fourth write fails (in the writing thread)
        if len(calls) == 3:
            raise KeyboardInterrupt
        calls.append(index)
        return real(output, index, *args, **kwargs)

    monkeypatch.setattr(stream, "write_params", flaky)
    with pytest.raises(KeyboardInterrupt):
        stream.estimate_store(scan, out, memory="60MB")
    assert list(zarr.open_group(str(out), mode="r")[stream.DONE][:]) == [True] * 3 + [False] * 6
    with pytest.raises(InputError, match="incomplete: .* wrote 3 of 9 blocks"):
        dichroma.open_parameters(out)
    monkeypatch.setattr(stream, "write_params", real)
    summary = stream.estimate_store(scan, out, memory="60MB")
    assert summary.skipped == 3 and summary.written == 6
    assert_same(out, in_memory(scan))


@pytest.mark.slow
def test_a_failed_write_stops_the_run_and_resumes(scan, tmp_path, monkeypatch):
    """A write that fails (a full disk) stops the run with its error; the store holds the
    blocks written before it and resumes. If the estimate of the next block fails
    meanwhile, its error carries a note of the write's."""
    out = tmp_path / "p.zarr"
    real_write, real_estimate = stream.write_params, sys.modules["dichroma.estimate"].estimate
    writes = []

    def failing_write(output, index, *args, **kwargs):
        writes.append(index)
        if len(writes) == 2:
            time.sleep(0.5)  # still writing while the next block is estimated
            raise OSError("No space left on device")
        return real_write(output, index, *args, **kwargs)

    monkeypatch.setattr(stream, "write_params", failing_write)
    with pytest.raises(OSError, match="No space left"):
        stream.estimate_store(scan, out, memory="60MB")
    assert list(zarr.open_group(str(out), mode="r")[stream.DONE][:]) == [True] + [False] * 8

    estimates = []

    def failing_estimate(*args, **kwargs):
        estimates.append(1)
        if len(estimates) == 3:  # two blocks, then this one fails while the second is written
            raise RuntimeError("estimate failed")
        return real_estimate(*args, **kwargs)

    writes.clear()
    monkeypatch.setattr(sys.modules["dichroma.estimate"], "estimate", failing_estimate)
    with pytest.raises(RuntimeError, match="estimate failed") as info:
        stream.estimate_store(scan, out, memory="60MB")
    assert any(
        "writing the block before also failed" in note and "No space left" in note
        for note in getattr(info.value, "__notes__", [])
    )
    monkeypatch.setattr(stream, "write_params", real_write)
    monkeypatch.setattr(sys.modules["dichroma.estimate"], "estimate", real_estimate)
    summary = stream.estimate_store(scan, out, memory="60MB")
    assert summary.skipped == 2 and summary.written == 7
    assert_same(out, in_memory(scan))


@pytest.mark.parametrize("labelled", [True, False])
@pytest.mark.slow
def test_a_sample_not_finite_invalidates_its_curve_where_it_lies(tmp_path, labelled):
    """Each block is estimated on its own; the curve with the NaN (in the last block, and
    then in the first block, which lays out the output) is INVALID_INPUT where it lies,
    and the store equals the in-memory estimate."""
    ds, _ = measurement(shape=(9, 4), wavelengths=np.arange(400.0, 701.0, 50.0), noise=0.02, seed=7)
    if not labelled:
        ds = ds.drop_vars(["line", "pixel"])
    for where in ((7, 2, 3, 11), (0, 1, 0, 5)):
        bad = ds.copy(deep=True)
        bad["reflection"][where] = np.nan
        path = tmp_path / f"scan{where[0]}.zarr"
        dichroma.save_dataset(bad, path)
        stream.estimate_store(path, tmp_path / f"p{where[0]}.zarr", memory="60MB")
        got = dichroma.open_parameters(tmp_path / f"p{where[0]}.zarr")
        status = got["status"].values
        assert status[where[:3]] == 7 and (status == 7).sum() == 1
        assert_same(tmp_path / f"p{where[0]}.zarr", in_memory(path))


def test_other_options_start_afresh(scan, tmp_path):
    out = tmp_path / "p.zarr"
    stream.estimate_store(scan, out, memory="60MB")
    summary = stream.estimate_store(scan, out, memory="60MB", threshold="half")
    assert summary.skipped == 0
    assert_same(out, in_memory(scan, threshold="half"))


def test_another_build_starts_afresh(scan, tmp_path, monkeypatch):
    """Numba's CPU features set the vector width, hence the order of the kernels' sums and
    their last bits: a store begun by another build is not resumed."""
    out = tmp_path / "p.zarr"
    real = stream.write_params

    def interrupted(output, index, *args, **kwargs):
        if index == 2:
            raise KeyboardInterrupt
        return real(output, index, *args, **kwargs)

    monkeypatch.setattr(stream, "write_params", interrupted)
    with pytest.raises(KeyboardInterrupt):
        stream.estimate_store(scan, out, memory="60MB")
    monkeypatch.setattr(stream, "write_params", real)
    build = stream._build()
    assert build["features"] and build["cpu"] and build["numba"]
    monkeypatch.setattr(stream, "_build", lambda: dict(build, features=build["features"] + ",-prefer-256-bit"))
    summary = stream.estimate_store(scan, out, memory="60MB")
    assert summary.skipped == 0 and summary.written == 9


@pytest.mark.slow
def test_killed_process_resumes_bit_identical(tmp_path):
    """A run killed with SIGKILL mid-way, then the same command again."""
    scan = tmp_path / "scan.zarr"
    ds, _ = measurement(shape=(40, 6), wavelengths=np.arange(400.0, 701.0, 10.0), noise=0.02, seed=3)
    dichroma.save_dataset(ds, scan)
    out = tmp_path / "p.zarr"
    command = [
        sys.executable,
        "-m",
        "dichroma.cli",
        "estimate",
        str(scan),
        "-o",
        str(out),
        "--memory",
        "60MB",
        "--method",
        "censored",
    ]
    child = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.time() + 120
    while time.time() < deadline and child.poll() is None:
        try:
            done = zarr.open_group(str(out), mode="r")[stream.DONE][:]
            if done.any() and not done.all():
                break
        except Exception:  # the layout is not there yet
            pass
        time.sleep(0.05)
    if child.poll() is None:
        os.kill(child.pid, signal.SIGKILL)
    child.wait()
    done = zarr.open_group(str(out), mode="r")[stream.DONE][:]
    assert 0 < done.sum() < done.size, "the run must be killed part-way"
    finished = subprocess.run(command, capture_output=True, text=True)
    assert finished.returncode == 0, finished.stderr
    assert "resumed:" in finished.stdout
    assert_same(out, in_memory(scan, method="censored"))


@pytest.mark.slow
def test_two_worker_processes_bit_identical(scan, tmp_path):
    out = tmp_path / "p.zarr"
    summary = stream.estimate_store(scan, out, memory="120MB", workers=2, method="censored")
    assert summary.written == summary.blocks > 1
    assert_same(out, in_memory(scan, method="censored"))


def test_output_must_be_zarr(scan, tmp_path):
    with pytest.raises(InputError, match=".zarr"):
        stream.estimate_store(scan, tmp_path / "p.nc")


@pytest.mark.slow
def test_fsspec_urls_for_the_workers(scan, tmp_path):
    """Workers read the measurement and write the parameters through fsspec URLs."""
    source, out = f"file://{scan}", f"file://{tmp_path}/p.zarr"
    summary = stream.estimate_store(source, out, memory="120MB", workers=2)
    assert summary.written == summary.blocks > 1
    assert_same(out, in_memory(scan))
    again = stream.estimate_store(source, out, memory="120MB")  # over a finished store: estimated afresh, in place
    assert again.written == again.blocks
    assert_same(out, in_memory(scan))


@pytest.mark.slow
def test_cli_estimates_between_urls(scan, tmp_path):
    out = f"file://{tmp_path}/p.zarr"
    result = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "estimate", f"file://{scan}", "-o", out, "--memory", "60MB"],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0, result.stderr
    assert_same(out, in_memory(scan))


@pytest.mark.parametrize("target", ["file:///nowhere/p.nc", "memory://bucket/p.nc"])
def test_urls_are_zarr_only(scan, target):
    with pytest.raises(InputError, match=r"\.zarr"):
        stream.estimate_store(scan, target)


@pytest.mark.parametrize("spelling", ["{path}", "file://{path}", "file://localhost{path}"])
def test_output_never_overwrites_the_measurement(scan, spelling):
    before = sorted(p.name for p in scan.iterdir())
    with pytest.raises(InputError, match="overwrite the measurement"):
        stream.estimate_store(scan, spelling.format(path=scan))
    result = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "estimate", str(scan), "-o", spelling.format(path=scan)],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "overwrite the measurement" in result.stderr
    assert sorted(p.name for p in scan.iterdir()) == before
    dichroma.open_measurement(scan)  # still whole


def test_file_urls_need_an_absolute_path(scan):
    with pytest.raises(InputError, match="three slashes"):
        stream.estimate_store(scan, "file://tmp/p.zarr")


def test_memory_urls_cannot_reach_workers(scan):
    with pytest.raises(InputError, match="lives in one process"):
        stream.estimate_store(scan, "memory://bucket/p.zarr", workers=2)


def test_a_scheduler_out_of_reach_is_named_and_leaves_no_store(scan, tmp_path):
    out = tmp_path / "p.zarr"
    with pytest.raises(InputError, match="cannot reach the dask scheduler at 'notanaddress' .*port"):
        stream.estimate_store(scan, out, scheduler="notanaddress")
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_a_block_reads_only_its_own_saturated_flags(scan, tmp_path):
    """Opening a measurement leaves boolean flags unread: a block reads its own lines' flags and
    no others (every block read all of them, 0.5 GB a block on a 2 GB scan: its peak and time
    doubled). A damaged flags chunk in the last lines stops only the block that holds it."""
    import warnings

    damaged = tmp_path / "flags.zarr"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # consolidated metadata under Zarr 3
        dichroma.open_measurement(scan).load().drop_encoding().chunk({"line": 1}).to_zarr(damaged)  # a chunk a line
    chunks = sorted((damaged / "saturated").rglob("c/*/*/*/*"))
    assert len(chunks) == dichroma.open_measurement(scan).sizes["line"]
    chunks[-1].write_bytes(chunks[-1].read_bytes()[:10])
    first = stream.read_block(damaged, slice(0, 1), "line")
    want = dichroma.open_measurement(scan).isel(line=slice(0, 1)).load()
    np.testing.assert_array_equal(first["saturated"].values, want["saturated"].values)
    lines = dichroma.open_measurement(damaged).sizes["line"]
    with pytest.raises(InputError, match=r"flags.zarr: line .* cannot be read"):
        stream.read_block(damaged, slice(lines - 1, lines), "line")


def test_a_damaged_chunk_is_named_not_a_traceback(scan, tmp_path):
    """A chunk cut short (a copy that failed half-way): the estimate names the store and
    the lines it could not read, streamed or in memory, and writes nothing."""
    import shutil

    damaged = tmp_path / "damaged.zarr"
    shutil.copytree(scan, damaged)
    chunk = sorted((damaged / "reflection").rglob("c/*/*/*/*"))[-1]  # in the last lines
    chunk.write_bytes(chunk.read_bytes()[:10])
    with pytest.raises(InputError, match=r"damaged.zarr: line [0-9–]+ cannot be read \(.*\); is the store complete"):
        stream.estimate_store(damaged, tmp_path / "p.zarr", memory="60MB")
    result = subprocess.run(
        [sys.executable, "-m", "dichroma.cli", "estimate", str(damaged), "-o", str(tmp_path / "p.nc")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 2 and "damaged.zarr: cannot be read" in result.stderr, result.stderr
    assert "Traceback" not in result.stderr and not (tmp_path / "p.nc").exists()
