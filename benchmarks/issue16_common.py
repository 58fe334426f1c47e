"""Helpers shared by the benchmarks of issue 16 (``real_materials.py``, ``coverage.py``,
``tilt.py``): the header (machine, versions, commit, options), lists given as options, the
method × model × joint combinations the installed dichroma accepts, status names looked up
in ``dichroma.FitStatus`` (so that statuses added later, ``POOR_FIT``, ``AT_BOUND``,
``NOT_IDENTIFIABLE``, are counted without edits and absent ones are skipped), tables and bars.

Not a benchmark itself; the scripts import it from their own folder.
"""

from __future__ import annotations

import importlib.metadata
import os
import platform
import subprocess
from pathlib import Path

import numpy as np

import dichroma
from dichroma.errors import InputError
from dichroma.fitting import api

#: Statuses issue 16 adds; each is looked up by name and reported where the enum has it.
NEW_STATUSES = ("POOR_FIT", "AT_BOUND", "NOT_IDENTIFIABLE")


def _version(name):
    try:
        return importlib.metadata.version(name)
    except importlib.metadata.PackageNotFoundError:
        return None


def _commit():
    """``abc1234`` of the checkout the benchmark runs from, ``+`` if it has uncommitted changes."""
    root = Path(__file__).resolve().parents[1]
    try:
        head = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+" if dirty else "")


def header(title, args=None, packages=("numpy", "scipy", "xarray", "numba")):
    """Print the benchmark's title, the machine, the versions, the commit and the options."""
    print(f"# {title}")
    print(f"machine: {platform.machine()}, {os.cpu_count()} cores, {platform.platform()}")
    versions = [f"python {platform.python_version()}"]
    versions += [f"{p} {v}" for p in packages if (v := _version(p)) is not None]
    versions.append(f"dichroma {dichroma.__version__} ({dichroma.__file__}, commit {_commit()})")
    print(", ".join(versions))
    print(f"models the fit knows: {', '.join(api.MODELS)}; statuses: {', '.join(dichroma.FitStatus.__members__)}")
    if args is not None:
        print("options: " + " ".join(f"--{k.replace('_', '-')}={v}" for k, v in sorted(vars(args).items())))
    print()


def measured_files(folder):
    """The RGL ``*_rgb.bsdf`` files of ``folder``, or None (saying why) where there are none or
    Mitsuba 3, which samples them, is not installed."""
    files = sorted(Path(folder).glob("*_rgb.bsdf"))
    if not files:
        print(f"skipped: no *_rgb.bsdf files in {folder} (point --folder at a folder of RGL materials)")
        return None
    try:
        import mitsuba  # noqa: F401
    except ImportError:
        print("skipped: sampling measured materials needs Mitsuba 3: pip install 'dichroma[measured]'")
        return None
    return files


def parse_list(text):
    """``"a,b, c"`` → ``["a", "b", "c"]`` (empty items dropped)."""
    return [item.strip() for item in str(text).split(",") if item.strip()]


def parse_floats(text):
    return [float(item) for item in parse_list(text)]


def fit_combos(methods, models, joints=(False,)):
    """The ``(method, model, joint)`` the installed dichroma accepts, in the order given; a
    combination it refuses (li2007 with a nonlinear model, an unknown model name) is skipped
    with one line saying why."""
    combos = []
    for method in methods:
        for model in models:
            for joint in joints:
                try:
                    api.check_fit_options(method, model, joint, None)
                except InputError as exc:
                    print(f"skipped {label(method, model, joint)}: {exc}")
                    continue
                combos.append((method, model, joint))
    return combos


def label(method, model, joint=False):
    """``censored/microfacet joint``; li2007 has one model and no joint fit."""
    text = method if method == "li2007" else f"{method}/{model}"
    return text + (" joint" if joint else "")


def status_code(name):
    """The code of status ``name``, or None where this dichroma has no such status."""
    member = dichroma.FitStatus.__members__.get(name)
    return None if member is None else int(member)


OK = int(dichroma.FitStatus.OK)


def status_shares(status, names=None):
    """``"POOR_FIT 12%, NO_SPECULAR 3%"``: share of each non-OK status that occurs (or of
    ``names`` only, those that exist), most frequent first."""
    status = np.asarray(status).ravel()
    if status.size == 0:
        return ""
    members = dichroma.FitStatus.__members__
    wanted = [n for n in (names or members) if n in members and n != "OK"]
    parts = []
    for name in wanted:
        share = float(np.mean(status == int(members[name])))
        if share > 0:
            parts.append((share, name))
    return ", ".join(f"{name} {share:.0%}" for share, name in sorted(parts, reverse=True)) or "-"


def fmt(value, digits=3):
    """A table cell: floats to ``digits`` significant figures, NaN as ``-``."""
    if isinstance(value, (float, np.floating)):
        if not np.isfinite(value):
            return "-"
        return f"{value:.{digits}g}" if abs(value) < 10**digits else f"{value:.0f}"
    return str(value)


def pct(value, digits=1):
    return "-" if value is None or not np.isfinite(value) else f"{100 * value:.{digits}f}%"


def print_table(title, columns, rows, notes=()):
    """A Markdown table, columns padded to their widest cell."""
    print(f"## {title}")
    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max([len(str(c))] + [len(r[i]) for r in cells]) for i, c in enumerate(columns)]
    print("| " + " | ".join(str(c).ljust(w) for c, w in zip(columns, widths)) + " |")
    print("|" + "|".join("-" * (w + 2) for w in widths) + "|")
    for r in cells:
        print("| " + " | ".join(v.ljust(w) for v, w in zip(r, widths)) + " |")
    for note in notes:
        print(f"\n{note}")
    print()


def bar(name, measured, passed, target):
    """One line per bar: what, the measured value, the target and PASS/FAIL (``n/a`` where
    nothing could be measured)."""
    verdict = "n/a" if passed is None else ("PASS" if passed else "FAIL")
    print(f"- {verdict:4}  {name}: {measured} (bar: {target})")
