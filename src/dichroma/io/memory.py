"""How much memory this process may use, and the check made before a large allocation.

A header or a damaged file can declare sizes far beyond what it holds (an ENVI header of
10,000,000 lines over a sparse file, a NetCDF variable whose chunks were never written): the
arrays it asks for are refused before they are allocated, naming the file, instead of ending
in a ``MemoryError`` or the kernel's out-of-memory killer half-way through.
"""

from __future__ import annotations

import os
import resource

from ..errors import InputError


def _free_bytes() -> int:
    """Memory the machine can give now without swapping (``MemAvailable`` of ``/proc/meminfo``),
    or its physical memory where the kernel does not say."""
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")


def available_bytes() -> int:
    """The memory this process may allocate: what the machine has free now, or the
    address-space limit (``ulimit -v``) where that is lower."""
    free = _free_bytes()
    soft, _hard = resource.getrlimit(resource.RLIMIT_AS)
    return free if soft == resource.RLIM_INFINITY else min(free, soft)


def _size(nbytes) -> str:
    """``nbytes`` in the largest decimal unit that leaves at least 1 of it."""
    for unit, factor in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if nbytes >= factor:
            return f"{nbytes / factor:.3g} {unit}"
    return f"{int(nbytes)} bytes"


def check_memory(nbytes, source, what, advice="") -> None:
    """Refuse (:class:`~dichroma.InputError` naming ``source``) to allocate ``nbytes`` for
    ``what`` where they exceed :func:`available_bytes`; ``advice`` says what to do instead."""
    limit = available_bytes()
    if nbytes > limit:
        raise InputError(
            f"{source}: {what} would take {_size(nbytes)} of memory, more than this process may use "
            f"({_size(limit)}){'; ' + advice if advice else ''}"
        )
