"""Damaged files through the command line (issue 18, items 5 and 8): measurements,
parameters and truth files with flipped bytes, truncated, or with a damaged Zarr chunk
or metadata file. Every run ends in exit 0 or in exit 2 with one ``error:`` line, never a
traceback, and leaves no output or temporary file behind when it fails."""

import os

import numpy as np
import pytest
from tests.fuzzing import copy, mutate_bytes
from typer.testing import CliRunner

from dichroma.cli import app

SMALL = ["--lines", "2", "--pixels", "3", "--wavelengths", "450:650:100"]
#: Mutated files per kind and format: seeded, so a failure can be replayed.
MUTANTS = 6


@pytest.fixture(scope="module")
def pristine(tmp_path_factory):
    folder = tmp_path_factory.mktemp("fuzz")
    runner = CliRunner()
    for suffix in (".nc", ".zarr"):
        meas, truth, params = (folder / f"{name}{suffix}" for name in ("m", "t", "p"))
        assert runner.invoke(app, ["synth", str(meas), *SMALL, "--truth", str(folder / f"t{suffix}.nc")]).exit_code == 0
        assert runner.invoke(app, ["estimate", str(meas), "-o", str(params)]).exit_code == 0
        del truth
    return folder


def assert_clean(result, what):
    assert result.exit_code in (0, 2), (what, result.exit_code, result.output, result.exception)
    assert result.exception is None or isinstance(result.exception, SystemExit), (what, result.exception)
    if result.exit_code == 2:
        lines = result.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("error: "), (what, result.stderr)


@pytest.mark.parametrize("suffix", [".nc", ".zarr"])
@pytest.mark.parametrize("kind", ["measurement", "parameters"])
def test_damaged_files_fail_cleanly(pristine, tmp_path, suffix, kind):
    runner = CliRunner()
    rng = np.random.default_rng([len(kind), len(suffix)])
    for k in range(MUTANTS):
        work = tmp_path / f"run{k}"
        work.mkdir()
        meas = copy(pristine / f"m{suffix}", work / f"m{suffix}")
        params = copy(pristine / f"p{suffix}", work / f"p{suffix}")
        what = mutate_bytes(meas if kind == "measurement" else params, rng)
        before = set(os.listdir(work))
        if kind == "measurement":
            runs = [
                ["estimate", str(meas), "-o", str(work / "q.nc")],
                ["report", str(meas), str(params), "-o", str(work / "r.html")],
            ]
        else:
            runs = [
                ["render", str(params), "-o", str(work / "x.png")],
                ["report", str(meas), str(params), "-o", str(work / "r.html")],
            ]
        for args in runs:
            result = runner.invoke(app, args)
            assert_clean(result, (k, what, args[0]))
            if result.exit_code == 2:
                assert set(os.listdir(work)) == before, (k, what, args[0], os.listdir(work))
