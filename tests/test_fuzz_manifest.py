"""Hostile values in every field of a manifest (issue 18, items 5 and 8): calibration either
refuses with an InputError, or writes a measurement that ``estimate`` accepts — never a
traceback, and never a measurement that a later stage refuses."""

import re
import shutil

import numpy as np
import pytest

import dichroma
from dichroma import InputError
from dichroma.acquisition.calibration import calibrate
from dichroma.synthetic.captures import simulate

#: Values put in place of a field's: limits, non-numbers, paths outside the acquisition.
HOSTILE = [
    "0",
    "-1",
    "1e308",
    "-1e308",
    "1000000000000000000000000000000",
    "nan",
    "inf",
    '""',
    '"x"',
    "[]",
    "true",
    "90",
    "95",
    "-90",
    "1e-300",
    '"/etc/passwd"',
    '"../../../../etc/hostname"',
]
#: (field line, value) pairs tried, drawn with a fixed seed from all of them (the campaign in
#: tools/fuzz.py tries every pair).
SAMPLE = 120


@pytest.fixture(scope="module")
def acquisition(tmp_path_factory):
    manifest = simulate(tmp_path_factory.mktemp("acq") / "acq", lines=2, pixels=3, light_step=15.0)
    return manifest.parent


def cases(text):
    lines = text.splitlines()
    fields = [i for i, line in enumerate(lines) if re.match(r"^\s*[a-z_]+\s*=", line)]
    pairs = [(i, value) for i in fields for value in HOSTILE]
    rng = np.random.default_rng(18)
    return lines, [pairs[k] for k in rng.choice(len(pairs), size=min(SAMPLE, len(pairs)), replace=False)]


def test_hostile_manifest_values(acquisition, tmp_path):
    lines, chosen = cases((acquisition / "acquisition.toml").read_text())
    problems = []
    for k, (i, value) in enumerate(chosen):
        work = tmp_path / str(k)
        shutil.copytree(acquisition, work / "acq")
        mutated = lines.copy()
        mutated[i] = f"{lines[i].split('=')[0]}= {value}"
        (work / "acq" / "acquisition.toml").write_text("\n".join(mutated) + "\n")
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
