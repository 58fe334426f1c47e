"""Process-wide settings: which kernels run, the compiled ones or the NumPy reference.

Every hot path of dichroma has a readable NumPy reference and a compiled (Numba)
twin tested against it (DESIGN.md). The choice is read once, at import, from the
environment variable ``DICHROMA_KERNELS`` (``compiled``, the default, or ``numpy``),
and can be changed for a block of code::

    with dichroma.config.kernels("numpy"):
        reference = dichroma.fit(values, incidence)

The setting is one value for the whole process, not per thread: the fits run
NumPy work in worker threads, which must make the same choice as the caller.

Numba's OpenMP threads wait passively between parallel kernels (``OMP_WAIT_POLICY=PASSIVE``,
set here at import unless the environment sets it or OpenMP already runs in the process): by
default they spin for a while after each kernel, taking the core from the threads that read,
compress and write meanwhile. The variable is the process's, so subprocesses inherit it; Numba's
TBB layer, where it is installed and chosen, does not read it.
"""

from __future__ import annotations

import os
import sys
import warnings
from contextlib import contextmanager

from .errors import DichromaWarning, InputError

#: The kernels there are: compiled twins, or the NumPy references.
BACKENDS = ("compiled", "numpy")
_ENVIRONMENT = "DICHROMA_KERNELS"


def _checked(name, source):
    if name not in BACKENDS:
        raise InputError(f"{source} must be one of {', '.join(map(repr, BACKENDS))}; got {name!r}")
    return name


def _from_environment():
    """The choice of ``DICHROMA_KERNELS``: an unknown value warns and keeps the compiled
    kernels (an import, or a dask worker that inherits the variable, must not fail on it)."""
    name = os.environ.get(_ENVIRONMENT, "compiled")
    if name in BACKENDS:
        return name
    warnings.warn(
        f"environment variable {_ENVIRONMENT}={name!r} is none of {', '.join(map(repr, BACKENDS))}; "
        "the compiled kernels run",
        DichromaWarning,
        stacklevel=3,  # the import of dichroma
    )
    return "compiled"


_backend = _from_environment()

#: How Numba's OpenMP threads wait between kernels, where the environment does not say: asleep,
#: not spinning. On 2 cores the policy alone cut the CPU time of ``calibrate`` on a teacup slice
#: by 20 % (benchmarks/calibrate_speed.py's slice, stop 29).
WAIT_POLICY = "PASSIVE"


def _openmp_started() -> bool:
    """Whether OpenMP has read its settings in this process already: Numba's threads running, or
    libgomp mapped (Linux; another library may have loaded it). A policy set after that is not read."""
    parallel = sys.modules.get("numba.np.ufunc.parallel")
    if getattr(parallel, "_is_initialized", False):
        return True
    try:
        with open("/proc/self/maps", encoding="utf-8", errors="replace") as maps:
            return "libgomp" in maps.read()
    except OSError:
        return False


if "OMP_WAIT_POLICY" not in os.environ and not _openmp_started():
    os.environ["OMP_WAIT_POLICY"] = WAIT_POLICY  # read when Numba first starts its threads


def backend() -> str:
    """The kernels in use: ``"compiled"`` or ``"numpy"``."""
    return _backend


def compiled() -> bool:
    """Whether the compiled twins run (else the NumPy references)."""
    return _backend == "compiled"


@contextmanager
def kernels(name):
    """Run the enclosed code with the kernels ``name`` (``"compiled"`` or ``"numpy"``),
    then restore the previous choice."""
    global _backend
    previous, _backend = _backend, _checked(name, "kernels")
    try:
        yield name
    finally:
        _backend = previous
