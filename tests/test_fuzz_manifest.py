"""Hostile values in every field of a manifest (issue 18, items 5 and 8): calibration either
refuses with an InputError, or writes a measurement that ``estimate`` accepts — never a
traceback, and never a measurement that a later stage refuses."""

import shutil

import numpy as np
import pytest
from tests.fuzzing import HOSTILE, field_cases, with_value

import dichroma
from dichroma import InputError
from dichroma.acquisition.calibration import calibrate
from dichroma.synthetic.captures import simulate

#: Field-value pairs tried, drawn with a fixed seed from all of them (the campaign,
#: benchmarks/fuzz_campaign.py, tries every pair).
SAMPLE = 120


@pytest.fixture(scope="module")
def acquisition(tmp_path_factory):
    manifest = simulate(tmp_path_factory.mktemp("acq") / "acq", lines=2, pixels=3, light_step=15.0)
    return manifest.parent


def test_hostile_manifest_values(acquisition, tmp_path):
    text = (acquisition / "acquisition.toml").read_text()
    lines = text.splitlines()
    problems = []
    for k, (i, value) in enumerate(field_cases(text, HOSTILE, np.random.default_rng(18), SAMPLE)):
        work = tmp_path / str(k)
        shutil.copytree(acquisition, work / "acq")
        (work / "acq" / "acquisition.toml").write_text(with_value(text, i, value))
        case = (lines[i].split("#")[0].strip(), value)
        try:
            calibrate(work / "acq" / "acquisition.toml", output=work / "m.nc")
        except InputError as err:
            assert "root:" not in str(err)  # a named file's contents are never quoted
            assert sorted(p.name for p in work.iterdir()) == ["acq"], case  # nothing left behind
            continue
        except Exception as err:  # noqa: BLE001 - the point of the test
            problems.append((case, f"traceback {type(err).__name__}: {err}"))
            continue
        try:
            dichroma.estimate(dichroma.open_measurement(work / "m.nc").load())
        except Exception as err:  # noqa: BLE001
            problems.append((case, f"calibrated, then refused: {type(err).__name__}: {err}"))
    assert problems == []
