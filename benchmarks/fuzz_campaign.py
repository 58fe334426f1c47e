"""The fuzzing campaign of issue 18 (item 8): many seeded mutants of every input kind
through dichroma's readers and command line, and hostile curves through ``dichroma.fit``.

Kinds: ENVI headers (``read_cube``), manifests (``calibrate``, then ``estimate`` of what it
wrote), spectrum CSVs (``read_spectrum``), measurements (``estimate``, ``report``),
parameters (``render``, ``report``) and truth files (``report --truth``), each as NetCDF and
Zarr where it exists. Every run is bounded in time (``--seconds``, by an alarm) and the whole
process in memory (``--memory-gb``, an address-space limit). A run counts as

- ``refused``: an :class:`InputError` / exit 2 with one ``error:`` line, nothing left behind;
- ``read``: it succeeded (for a manifest: and ``estimate`` accepted what ``calibrate`` wrote);
- a **problem**: a traceback, a hang, running out of memory, a second line or leftovers on
  refusal, or an accepted input that a later stage refused.

Hostile curves (``tests.fuzzing.hostile_curves``) are fitted in batches beside good curves,
per method, after a first batch that compiles the kernels; a problem is an exception, a batch
over the time bound, an OK status with a non-finite value or standard error, or a good curve
whose result differs from its fit alone. Every tenth batch is also given with one noise SD NaN
or negative, which must be refused (an accepted one is a problem); "batches refused" counts
the hostile batches refused as a whole (there should be none: their values are all valid inputs).

Run: ``python benchmarks/fuzz_campaign.py [--mutants 200] [--curves 100000] [--seed 0]``;
it prints a table per kind and the totals, and asserts nothing.
"""

from __future__ import annotations

import argparse
import os
import resource
import signal
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # tests.fuzzing

from tests.fuzzing import (  # noqa: E402
    HOSTILE,
    batch_problem,
    copy,
    field_cases,
    good_curves,
    hostile_curves,
    mutate_bytes,
    mutate_header,
    refused_noise_problem,
    with_value,
)

from issue16_common import header  # noqa: E402


class Hang(Exception):
    pass


def _alarm(signum, frame):
    raise Hang


def bounded(seconds, function):
    """``function()``'s outcome: ``("ok", None)``, ``("refused", message)`` or ``(problem, detail)``."""
    from typer.testing import CliRunner  # noqa: F401  (imported once, before the alarm)

    from dichroma import InputError

    signal.signal(signal.SIGALRM, _alarm)
    signal.alarm(seconds)
    try:
        result = function()  # None, or a problem (what, detail)
        return result if isinstance(result, tuple) else ("ok", None)
    except InputError as err:
        return "refused", str(err)
    except Hang:
        return "hang", f"over {seconds} s"
    except MemoryError:
        return "out of memory", ""
    except Exception as err:  # noqa: BLE001 - what the campaign counts
        return "traceback", f"{type(err).__name__}: {err}"[:200]
    finally:
        signal.alarm(0)


def cli(*args):
    """A CLI run: ``("ok", None)``, ``("refused", line)``, or a problem."""
    from typer.testing import CliRunner

    from dichroma.cli import app

    result = CliRunner().invoke(app, [str(a) for a in args])
    if result.exit_code == 0:
        return "ok", None
    if result.exit_code == 2 and (result.exception is None or isinstance(result.exception, SystemExit)):
        lines = result.stderr.strip().splitlines()
        if len(lines) == 1 and lines[0].startswith("error: "):
            return "refused", lines[0]
        return "messy refusal", result.stderr[:200]
    if isinstance(result.exception, MemoryError):
        return "out of memory", ""
    return "traceback", repr(result.exception)[:200]


def fixtures(folder):
    """The pristine inputs every mutant starts from."""
    from dichroma.acquisition.envi import write_cube
    from dichroma.synthetic.captures import simulate

    acq = simulate(folder / "acq", lines=2, pixels=3, light_step=15.0).parent
    write_cube(folder / "c.hdr", np.arange(30, dtype=np.uint16).reshape(2, 3, 5), wavelengths=[400, 450, 500, 550, 600])
    small = ["--lines", "2", "--pixels", "3", "--wavelengths", "450:650:100"]
    for suffix in (".nc", ".zarr"):
        assert cli("synth", folder / f"m{suffix}", *small, "--truth", folder / f"t{suffix}.nc")[0] == "ok"
        assert cli("estimate", folder / f"m{suffix}", "-o", folder / f"p{suffix}")[0] == "ok"
    return acq


def file_runs(folder, acq, rng, mutants):
    """(kind, thunk) pairs: each thunk makes its mutant in a fresh folder and runs it."""
    from dichroma import estimate, open_measurement
    from dichroma.acquisition.calibration import calibrate
    from dichroma.acquisition.envi import read_cube
    from dichroma.io.tables import read_spectrum

    work = Path(tempfile.mkdtemp(dir=folder))

    def fresh():
        place = Path(tempfile.mkdtemp(dir=work))
        return place, set()

    header_text = (folder / "c.hdr").read_text()
    manifest_text = (acq / "acquisition.toml").read_text()
    csv_text = (acq / "references" / "ptfe.csv").read_text()

    def envi_run():
        place, _ = fresh()
        copy(folder / "c.hdr", place / "c.hdr"), copy(folder / "c.raw", place / "c.raw")
        text, _what = mutate_header(header_text, rng)
        (place / "c.hdr").write_text(text)
        if rng.random() < 0.3:
            mutate_bytes(place / "c.raw", rng)
        read_cube(place / "c.hdr")

    cases = field_cases(manifest_text, HOSTILE, rng)

    def manifest_run():
        place, _ = fresh()
        copy(acq, place / "acq")
        i, value = cases[rng.integers(len(cases))]
        (place / "acq" / "acquisition.toml").write_text(with_value(manifest_text, i, value))
        calibrate(place / "acq" / "acquisition.toml", output=place / "m.nc")
        try:
            estimate(open_measurement(place / "m.nc").load())
        except Exception as err:  # noqa: BLE001
            return "accepted, then refused", f"{type(err).__name__}: {err}"[:200]

    def csv_run():
        place, _ = fresh()
        path = place / "s.csv"
        path.write_text(csv_text)
        mutate_bytes(path, rng)
        read_spectrum(path, "reflectance", positive=True)

    def dataset_run(kind, suffix):
        def run():
            place, _ = fresh()
            names = {"measurement": f"m{suffix}", "parameters": f"p{suffix}", "truth": f"t{suffix}.nc"}
            for name in names.values():
                copy(folder / name, place / name)
            mutate_bytes(place / names[kind], rng)
            before = set(os.listdir(place))
            m, p, t = (place / names[k] for k in ("measurement", "parameters", "truth"))
            runs = {
                "measurement": [("estimate", m, "-o", place / "q.nc")],
                "parameters": [("render", p, "-o", place / "x.png")],
                "truth": [],
            }[kind] + [("report", m, p, "-o", place / "r.html", "--truth", t)]
            worst = ("ok", None)
            for args in runs:
                outcome = cli(*args)
                if outcome[0] == "refused" and set(os.listdir(place)) != before:
                    outcome = ("left output behind", str(sorted(set(os.listdir(place)) - before)))
                if outcome[0] not in ("ok", "refused"):
                    return outcome
                worst = outcome if outcome[0] == "refused" else worst
            return worst

        return run

    kinds = {"ENVI header": envi_run, "manifest": manifest_run, "CSV": csv_run}
    for kind in ("measurement", "parameters"):
        for suffix in (".nc", ".zarr"):
            kinds[f"{kind} {suffix}"] = dataset_run(kind, suffix)
    kinds["truth .nc"] = dataset_run("truth", ".nc")
    return kinds


def curve_campaign(total, rng, seconds):
    """Hostile curves in batches beside good ones, per method: rows of the curve table."""
    incidence = np.linspace(-90.0, 90.0, 61)
    rows = []
    for method, joint in (("li2007", False), ("censored", False), ("censored", True)):
        done, refused, problems, examples = 0, 0, {}, []
        batch_problem(method, joint, incidence, good_curves(rng, 24, incidence), good_curves(rng, 24, incidence))
        start = time.perf_counter()  # after a first batch: the kernels' compilation is not timed
        while done < total // 3:
            good, bad = good_curves(rng, 24, incidence), hostile_curves(rng, 216, incidence.size)
            outcome = bounded(seconds, lambda: batch_problem(method, joint, incidence, good, bad))  # noqa: B023
            if done % 2400 == 0:  # every tenth batch: the same curves with an invalid noise SD
                check = bounded(seconds, lambda: refused_noise_problem(method, joint, incidence, bad, rng))  # noqa: B023
                outcome = outcome if check[0] == "ok" else check
            refused += outcome[0] == "refused"
            if outcome[0] not in ("ok", "refused"):
                problems[outcome[0]] = problems.get(outcome[0], 0) + 1
                examples.append(outcome)
            done += 240
        name = f"{method}{' joint' if joint else ''}"
        rows.append((name, done, refused, problems, examples[:2], time.perf_counter() - start))
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mutants", type=int, default=200, help="Mutants per input kind (default %(default)s).")
    parser.add_argument("--curves", type=int, default=100_000, help="Hostile curves in all (default %(default)s).")
    parser.add_argument("--seconds", type=int, default=60, help="Time bound of each run (default %(default)s).")
    parser.add_argument("--memory-gb", type=float, default=4.0, help="Address-space bound of the process.")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    header("dichroma's fuzzing campaign (issue 18)", args, packages=("numpy", "xarray", "h5py", "zarr", "spectral"))
    from dichroma.cli import _quiet_unraisable

    sys.unraisablehook = _quiet_unraisable  # as the dichroma entry point does
    limit = int(args.memory_gb * 2**30)
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
    rng = np.random.default_rng(args.seed)
    import warnings

    warnings.simplefilter("ignore")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        acq = fixtures(folder)
        total_problems = 0
        print("| kind | mutants | read | refused | problems | seconds | first problems |")
        print("|---|---|---|---|---|---|---|")
        for kind, run in file_runs(folder, acq, rng, args.mutants).items():
            counts, examples = {}, []
            start = time.perf_counter()
            for _ in range(args.mutants):
                outcome = bounded(args.seconds, run)
                counts[outcome[0]] = counts.get(outcome[0], 0) + 1
                if outcome[0] not in ("ok", "refused"):
                    examples.append(outcome)
            problems = sum(n for k, n in counts.items() if k not in ("ok", "refused"))
            total_problems += problems
            shown = "; ".join(f"{k}: {d}" for k, d in examples[:2]) or "-"
            print(
                f"| {kind} | {args.mutants} | {counts.get('ok', 0)} | {counts.get('refused', 0)} | {problems} | "
                f"{time.perf_counter() - start:.0f} | {shown} |"
            )
        print()
        print("| curves | fitted | batches refused | problems | seconds | first problems |")
        print("|---|---|---|---|---|---|")
        for name, done, refused, problems, examples, seconds in curve_campaign(args.curves, rng, args.seconds):
            total_problems += sum(problems.values())
            shown = "; ".join(f"{k}: {d}" for k, d in examples) or "-"
            print(f"| {name} | {done} | {refused} | {sum(problems.values())} | {seconds:.0f} | {shown} |")
        print(f"\ntotal problems: {total_problems}")


if __name__ == "__main__":
    main()
