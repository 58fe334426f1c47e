"""Estimation of measurements larger than memory: block by block from a store
into a Zarr store, resumable, on local processes or a dask cluster.

A *block* is a run of whole indices of the first spatial dim (e.g. turntable
lines) with all their wavelengths and light positions, so curves are never
split along ``incidence``. Its size follows from a memory budget. The output
store is laid out first (metadata, coordinates, a chunk per block), then every
block is estimated with :func:`dichroma.estimate` and written into its own
chunks, and its entry in ``blocks_done`` is set. An interrupted run leaves a
valid store marked incomplete; the same call again finishes only the missing
blocks. Every curve's estimate depends on that curve alone, so the result is
bit-identical to an uninterrupted in-memory :func:`dichroma.estimate`, whatever
the blocks, processes or machines.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import time
import warnings
from dataclasses import dataclass

import numpy as np
import xarray as xr

from ._version import __version__
from .errors import InputError
from .io.memory import check_memory
from .io.store import (
    as_location,
    atomic_write,
    check_writable_format,
    exists,
    is_url,
    load,
    open_measurement,
    remove,
    same_location,
    suffix_of,
    zarr_store,
)

#: Attribute of an output store: 0 while blocks are missing, 1 when complete.
COMPLETE = "complete"
#: Variable recording which blocks are written (removed when the store is complete).
DONE = "blocks_done"
#: Bytes a curve costs while its block is estimated: the float32 input, the
#: mask, the next block's input and mask (read meanwhile), float64 working
#: copies, per light position; plus its outputs. The outputs of the block
#: before (written meanwhile) add 5 % at most, within the half of the budget
#: that the plan leaves free (and a different plan would not resume earlier runs).
_BYTES_PER_SAMPLE = 4 + 1 + 4 + 1 + 8 + 8
#: Bytes a sample costs as read (its float32 value and its flag): a stored chunk held for its blocks.
_BYTES_PER_INPUT = 4 + 1
_BYTES_PER_CURVE_OUT = 40 * 8
#: Memory an estimate held in memory (a .nc output) needs, in multiples of the measurement's bytes:
#: measured at 1.1 (245 MB above the interpreter's own for a 224 MB measurement), with room to spare.
IN_MEMORY_FACTOR = 2
#: Fixed working set of the kernels: a call of the NumPy kernels handles 2048 curves at most
#: (the fused li2007 kernel's calls of 32768 curves need a small part of this).
_FIXED_BYTES = 2048 * 241 * 8 * 40


@dataclass(frozen=True)
class StreamSummary:
    """What :func:`estimate_store` did."""

    blocks: int
    written: int
    skipped: int
    curves: int
    seconds: float
    lines_per_block: int
    #: the output held an unfinished run of another job (other options, or another measurement),
    #: which this one replaced from the start
    restarted: bool = False


@dataclass(frozen=True)
class FileEstimate:
    """What :func:`estimate_file` did."""

    params: xr.Dataset  # the parameters as written (a .zarr output opened lazily)
    measurement: xr.Dataset  # the measurement, opened lazily
    source: object  # where the measurement is, and the output: a Path, or a URL as given
    output: object
    curves: int
    seconds: float  # from the first curve to the file written
    stream: StreamSummary | None  # the blocks of a streamed estimate (skipped: done by an earlier run); None in memory


def streams(output) -> bool:
    """Whether :func:`estimate_file` streams into ``output`` block by block (a ``.zarr`` store,
    resumable) rather than estimating in memory and writing at the end."""
    return suffix_of(as_location(output)) == ".zarr"


def check_estimate_file(measurement, output, *, memory="2GB", workers=1, scheduler=None, **options) -> None:
    """The checks of :func:`estimate_file`, before any work: raise :class:`InputError` if
    ``output`` would overwrite ``measurement``, is not a writable parameters file, if an
    option of :func:`dichroma.estimate` is wrong, ``memory`` is no size, or ``workers`` or
    ``scheduler`` are given for an in-memory (``.nc``) output."""
    from .estimate import check_options

    measurement, output = as_location(measurement), as_location(output)
    if same_location(output, measurement):
        raise InputError(f"{output}: the output would overwrite the measurement it is estimated from")
    check_writable_format(output, kind="parameters")
    check_options(**options)
    parse_memory(memory)
    if streams(output):
        return
    if workers > 1:
        raise InputError(f"--workers {workers} needs a .zarr output; {output} is estimated in memory, in this process")
    # a scheduler from the environment serves .zarr outputs and is no error for a .nc one
    if scheduler and scheduler != os.environ.get("DASK_SCHEDULER_ADDRESS"):
        raise InputError(f"--scheduler needs a .zarr output; {output} is estimated in memory, in this process")


def estimate_file(
    measurement, output, *, memory="2GB", workers=1, scheduler=None, progress=None, **options
) -> FileEstimate:
    """Estimate the measurement file ``measurement`` into the parameters file ``output``.

    A ``.zarr`` output is streamed block by block with :func:`estimate_store` (within
    ``memory``, on ``workers`` local processes or the workers of ``scheduler``; an
    interrupted run resumes); a ``.nc`` output is estimated in memory with
    :func:`dichroma.estimate` and written atomically, its ``source`` attribute set to
    ``measurement``. Everything is checked first (:func:`check_estimate_file`).

    Parameters
    ----------
    measurement, output : str or Path
        Locations: paths, or for Zarr stores URLs that fsspec understands.
    memory, workers, scheduler
        As :func:`estimate_store`; ``workers`` and ``scheduler`` need a ``.zarr`` output.
    progress : callable, optional
        ``progress(done, total)``: called with 0 and the number of curves once the
        measurement is open, then with the number of curves finished as they finish.
    **options
        Options of :func:`dichroma.estimate`.

    Returns
    -------
    FileEstimate
    """
    from .estimate import estimate
    from .io.store import open_parameters, save_dataset

    check_estimate_file(measurement, output, memory=memory, workers=workers, scheduler=scheduler, **options)
    source, output = as_location(measurement), as_location(output)
    ds = open_measurement(source)
    curves = int(np.prod([n for d, n in ds["reflection"].sizes.items() if d != "incidence"]))
    tick = None
    if progress is not None:
        progress(0, curves)
        tick = lambda n: progress(n, curves)
    start = time.perf_counter()
    if streams(output):
        run = estimate_store(
            source, output, memory=memory, workers=workers, scheduler=scheduler, progress=tick, **options
        )
        params = open_parameters(output)
    else:
        run = None
        check_memory(
            IN_MEMORY_FACTOR * ds.nbytes,
            source,
            "estimated in memory (a .nc output),",
            "write the parameters to a .zarr store (-o NAME.zarr), estimated block by block within --memory",
        )
        params = estimate(load(ds, source), progress=tick, **options).compute()
        params.attrs["source"] = str(source)
        save_dataset(params, output)
    return FileEstimate(params, ds, source, output, curves, time.perf_counter() - start, run)


def parse_memory(text) -> int:
    """Bytes from ``2GB``, ``512 MB``, ``1.5GiB`` or a plain number of bytes."""
    if isinstance(text, (int, float)) and not isinstance(text, bool):
        value = float(text)
    else:
        match = re.fullmatch(r"\s*([0-9]*\.?[0-9]+)\s*([kKmMgGtT]?)(i?)[bB]?\s*", str(text))
        if not match:
            raise InputError(f"memory must be a size such as 2GB, 512MB or 1.5GiB; got {text!r}")
        number, prefix, binary = match.groups()
        base = 1024 if binary else 1000
        value = float(number) * base ** " KMGT".index(prefix.upper() or " ")
    if value < 50e6:
        raise InputError(f"memory must be at least 50MB to hold one block of curves; got {text!r}")
    return int(value)


def stored_lines(measurement: xr.Dataset, lead):
    """Indices of ``lead`` per stored chunk of the measurement's ``reflection`` (None if it is not chunked)."""
    reflection = measurement["reflection"]
    if lead is None:
        return None
    chunks = (
        reflection.encoding.get("preferred_chunks", {}).get(lead) or (reflection.encoding.get("chunks") or [None])[0]
    )
    return int(chunks) if chunks else None


def plan(measurement: xr.Dataset, memory, workers=1):
    """The leading dim and the number of its indices per block for a budget of
    ``memory`` bytes shared by ``workers`` processes.

    Blocks are whole stored chunks of the input where the budget holds one, so each chunk is
    read once. Where it does not, a block is a part of a chunk, and the run reads the chunk
    once and cuts its blocks from it (:class:`_ChunkReader`), so the chunk (and the next one,
    read meanwhile) is held besides the block's working set."""
    reflection = measurement["reflection"]
    spatial = [d for d in reflection.dims if d not in ("wavelength", "incidence")]
    if not spatial:
        return None, 1
    lead = spatial[0]
    n_samples = reflection.sizes["incidence"]
    curves_per_index = int(np.prod([reflection.sizes[d] for d in spatial[1:]] + [reflection.sizes["wavelength"]]))
    per_index = curves_per_index * (n_samples * _BYTES_PER_SAMPLE + _BYTES_PER_CURVE_OUT)
    free = parse_memory(memory) / max(int(workers), 1) / 2 - _FIXED_BYTES  # half the budget: allocator slack
    lines = max(1, int(free // per_index))
    stored = stored_lines(measurement, lead)
    if stored and lines >= stored:  # whole stored chunks per block: each is read once
        lines -= lines % stored
    elif stored:  # parts of a chunk: the chunk and the next one are held as read, 5 bytes a sample
        held = 2 * stored * curves_per_index * n_samples * _BYTES_PER_INPUT
        lines = max(1, int((free - held) // per_index))
    return lead, min(lines, reflection.sizes[lead])


def _build():
    """What sets the compiled kernels' last bits besides dichroma's code: Numba's version, and
    the target, CPU and features it compiles for (their vector width orders the reassociated
    sums), as Numba keys its own cache."""
    import numba
    from numba.core.registry import cpu_target

    triple, cpu, features = cpu_target.target_context.codegen().magic_tuple()
    return dict(numba=numba.__version__, target=triple, cpu=cpu, features=features)


def _fingerprint(source, measurement, options, lead, lines):
    record = dict(
        source=str(source),
        shape={k: int(v) for k, v in measurement["reflection"].sizes.items()},
        options={k: str(v) for k, v in sorted(options.items())},
        lead=lead,
        lines=int(lines),
        software=__version__,
        build=_build(),
    )
    return hashlib.sha256(json.dumps(record, sort_keys=True).encode()).hexdigest()[:16]


def estimate_store(source, output, *, memory="2GB", workers=None, scheduler=None, progress=None, **options):
    """Estimate the measurement at ``source`` into the Zarr store ``output``, block by block.

    Parameters
    ----------
    source : str or Path
        A measurement (``.zarr`` or ``.nc``) that every worker can read: a path,
        or a URL that fsspec understands (``s3://…``, ``file:///shared/…``; Zarr only).
    output : str or Path
        The parameters store to write (``.zarr``, a path or such a URL). If it
        holds an unfinished run of the same measurement and options, only its
        missing blocks are estimated.
    memory : str or int
        Memory budget of the whole run (``"2GB"``); sets the block size.
    workers : int, optional
        Local worker processes (a ``dask.distributed.LocalCluster``); ``None`` or 1
        runs in this process.
    scheduler : str, optional
        Address of a running ``dask.distributed`` scheduler (or the environment
        variable ``DASK_SCHEDULER_ADDRESS``): the blocks run on its workers.
    progress : callable, optional
        Called with the number of curves finished, as they finish.
    **options
        Options of :func:`dichroma.estimate`.
    """
    source, output = as_location(source), as_location(output)
    if suffix_of(output) != ".zarr":
        raise InputError(f"{output}: a streamed estimate writes a .zarr store")
    if same_location(source, output):
        raise InputError(f"{output}: the output would overwrite the measurement it is estimated from")
    check_writable_format(output, kind="parameters")
    scheduler = scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS") or None
    if scheduler or (workers or 1) > 1:
        for location in (source, output):
            if is_url(location) and location.split("://", 1)[0] == "memory":
                raise InputError(f"{location}: a memory:// store lives in one process; workers cannot reach it")
    from .estimate import check_options

    check_options(**options)
    measurement = open_measurement(source)
    lead, lines = plan(measurement, memory, 1 if scheduler else (workers or 1))
    fingerprint = _fingerprint(source if is_url(source) else source.resolve(), measurement, options, lead, lines)
    stored = stored_lines(measurement, lead)
    blocks = block_slices(measurement.sizes[lead] if lead else 1, lines, stored)
    read = _ChunkReader(source, lead, stored, blocks[-1].stop)
    # the workers first: a scheduler out of reach leaves no store behind
    connection = _connect(scheduler, workers) if scheduler or (workers or 1) > 1 else None
    try:
        start = time.perf_counter()
        done, restarted = _done(output, fingerprint)
        per_index = int(
            np.prod([s for d, s in measurement["reflection"].sizes.items() if d not in (lead, "incidence")])
        )
        if done is None:
            # the first block lays out the output (its variables, dims, types and attributes), then is written
            first = estimate_block(read(blocks[0]), options, progress)
            _lay_out(output, measurement, first, lead, lines, len(blocks), fingerprint)
            write_params(output, 0, blocks[0], lead, first)
            done = np.zeros(len(blocks), dtype=bool)
            done[0], laid_out = True, True
        else:
            laid_out = False
            if progress is not None and done.any():
                progress(sum(blocks[i].stop - blocks[i].start for i in range(len(blocks)) if done[i]) * per_index)
        todo = [i for i, d in enumerate(done) if not d]
        if connection is not None:
            _run_distributed(source, output, blocks, todo, lead, options, progress, connection[0])
        else:
            _run_here(read, output, blocks, todo, lead, options, progress)
    finally:
        if connection is not None:
            _close(*connection)
    _finish(output)
    written = len(todo) + laid_out
    return StreamSummary(
        len(blocks),
        written,
        len(blocks) - written,
        int(np.prod([s for d, s in measurement["reflection"].sizes.items() if d != "incidence"])),
        time.perf_counter() - start,
        lines,
        restarted,
    )


def _done(output, fingerprint):
    """Which blocks an unfinished run of the same job left done in ``output`` (None if there is
    none), and whether ``output`` holds an unfinished run of another job instead."""
    import zarr

    if exists(output):
        try:
            group = zarr.open_group(zarr_store(output, read_only=True), mode="r")
            attrs = dict(group.attrs)
            if attrs.get("stream_fingerprint") == fingerprint and DONE in group:
                return np.asarray(group[DONE][:], dtype=bool), False
            return None, "stream_fingerprint" in attrs and DONE in group
        except Exception:  # not a store of ours: replaced when laid out
            pass
    return None, False


def _lay_out(output, measurement, first, lead, lines, n_blocks, fingerprint):
    """Lay out ``output`` afresh from the estimates ``first`` of the first block, no block done."""
    import dask.array as da

    # built beside the target and moved into place
    variables = {}
    for name, var in first.data_vars.items():
        shape = tuple(measurement.sizes[d] if d == lead else first.sizes[d] for d in var.dims)
        chunks = tuple(lines if d == lead else first.sizes[d] for d in var.dims)
        fill = np.nan if np.issubdtype(var.dtype, np.floating) else 0
        variables[name] = (var.dims, da.full(shape, fill, dtype=var.dtype, chunks=chunks), var.attrs)
    coords = {}
    for name, coord in first.coords.items():
        coords[name] = measurement[name].load().variable if lead in coord.dims else coord.variable
    template = xr.Dataset(variables, coords=coords, attrs=dict(first.attrs))
    template[DONE] = xr.DataArray(np.zeros(n_blocks, dtype=bool), dims="block")
    template.attrs.update(
        {
            COMPLETE: 0,
            "stream_fingerprint": fingerprint,
            "stream_blocks": n_blocks,
            "stream_lead_dim": lead or "",
            "stream_lines_per_block": int(lines),
        }
    )
    encoding = {name: {"chunks": template[name].data.chunksize} for name in variables}
    encoding[DONE] = {"chunks": (1,)}

    def lay_out(target):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            template.to_zarr(zarr_store(target), mode="w", compute=False, encoding=encoding, consolidated=False)

    # local stores are laid out beside the target and moved into place; an object store has no
    # rename, so a URL is written in place (its `complete = 0` marks it unfinished meanwhile)
    if is_url(output):
        remove(output)
        lay_out(output)
    else:
        atomic_write(output, lay_out)


def read_block(source, rows, lead):
    """The indices ``rows`` of ``lead`` of the measurement at ``source``, in memory."""
    measurement = open_measurement(source)
    if lead:
        span = f"{rows.start}" if rows.stop - rows.start == 1 else f"{rows.start}–{rows.stop - 1}"
        return load(measurement.isel({lead: rows}), source, f"{lead} {span}")
    return load(measurement, source)


def write_block(source, output, index, rows, lead, options, progress=None, part=None):
    """Estimate block ``index`` (the indices ``rows`` of ``lead``; ``part`` if it
    has been read already) and write it into ``output``."""
    if part is None:
        part = read_block(source, rows, lead)
    write_params(output, index, rows, lead, estimate_block(part, options, progress))
    return int(np.prod(part["reflection"].shape[:-1]))


def estimate_block(part, options, progress=None):
    """:func:`dichroma.estimate` of the block ``part``, in memory."""
    from .estimate import estimate

    return estimate(part, progress=progress, **options)


def write_params(output, index, rows, lead, params):
    """Write the estimates ``params`` of block ``index`` into its chunks of
    ``output``, then mark the block done."""
    import zarr

    group = zarr.open_group(zarr_store(output), mode="r+")
    for name, var in params.data_vars.items():
        where = tuple(rows if d == lead else slice(None) for d in var.dims)
        group[name][where] = var.values
    group[DONE][index] = True


class _ChunkReader:
    """Blocks of the measurement at ``source``, each stored chunk read once: a block that is a
    part of a chunk (``stored`` indices of ``lead`` per chunk) is cut from the whole chunk,
    read for the first of its blocks and kept for the next ones. Called from one thread."""

    def __init__(self, source, lead, stored, size):
        self.source, self.lead, self.stored, self.size = source, lead, stored, size
        self.span, self.part = None, None

    def __call__(self, rows):
        if not self.lead or not self.stored or rows.stop - rows.start >= self.stored:
            return read_block(self.source, rows, self.lead)
        start = rows.start - rows.start % self.stored  # the chunk holding the block (blocks never straddle two)
        span = slice(start, min(start + self.stored, self.size))
        if span != self.span:
            self.part = None  # the chunk before is not needed again
            self.span, self.part = span, read_block(self.source, span, self.lead)
        return self.part.isel({self.lead: slice(rows.start - span.start, rows.stop - span.start)})


def block_slices(size, lines, stored=None):
    """The blocks of ``lines`` indices of a leading dim of ``size``; where a block is a part of
    a stored chunk (``stored`` indices), the blocks are cut chunk by chunk, so none straddles two."""
    step = stored if stored and lines < stored else size
    return [
        slice(a, min(a + lines, chunk + step, size))
        for chunk in range(0, size, step)
        for a in range(chunk, min(chunk + step, size), lines)
    ]


def _run_here(read, output, blocks, todo, lead, options, progress):
    """The blocks in this process, in order. While one is estimated, the next is
    read and the one before written, each in a thread of its own; the estimates
    are those of one block at a time. A failed write stops the run at the next
    block; if the estimate fails too, its error carries a note of the write's.
    ``read`` (a :class:`_ChunkReader`) reads the blocks, each stored chunk once."""
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(1) as reader, ThreadPoolExecutor(1) as writer:
        ahead = reader.submit(read, blocks[todo[0]]) if todo else None
        written = None
        try:
            for k, i in enumerate(todo):
                if written is not None and written.done():
                    written.result()  # a failed write stops the run before the next estimate
                part = ahead.result()
                ahead = reader.submit(read, blocks[todo[k + 1]]) if k + 1 < len(todo) else None
                params = estimate_block(part, options, progress)
                if written is not None:
                    written.result()  # one block in writing at a time
                written = writer.submit(write_params, output, i, blocks[i], lead, params)
            if written is not None:
                written.result()
        except BaseException as exc:
            failed = written.exception() if written is not None else None  # waits for the write
            if failed is not None and failed is not exc:
                exc.add_note(f"writing the block before also failed: {failed!r}")
            raise


def _connect(scheduler, workers):
    """``(client, cluster)``: a client of the scheduler at ``scheduler``, or of a new
    ``LocalCluster`` of ``workers`` processes (``cluster`` is then that cluster)."""
    from distributed import Client, LocalCluster

    if scheduler:
        try:
            return Client(scheduler, timeout="20s"), None
        except (OSError, ValueError, TypeError) as err:
            raise InputError(f"cannot reach the dask scheduler at {scheduler!r} ({err})") from None
    cluster = LocalCluster(
        n_workers=workers, threads_per_worker=1, processes=True, memory_limit=0, dashboard_address=None
    )
    return Client(cluster), cluster


def _run_distributed(source, output, blocks, todo, lead, options, progress, client):
    from distributed import as_completed

    futures = [
        client.submit(
            write_block,
            str(source),
            str(output),
            i,
            blocks[i],
            lead,
            options,
            key=f"dichroma-block-{i}-{time.time_ns()}",
            pure=False,
        )
        for i in todo
    ]
    for future in as_completed(futures):
        curves = future.result()
        if progress is not None:
            progress(curves)


def _close(client, cluster):
    client.close()
    if cluster is not None:
        cluster.close()


def _finish(output):
    """Mark the store complete, drop the block record, consolidate the metadata."""
    import zarr

    group = zarr.open_group(zarr_store(output), mode="r+")
    if not np.asarray(group[DONE][:]).all():
        raise InputError(f"{output}: blocks are missing after the run; run the same command again")
    del group[DONE]
    group.attrs[COMPLETE] = 1
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        zarr.consolidate_metadata(zarr_store(output))
