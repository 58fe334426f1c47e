"""Seeded mutations of dichroma's inputs (issue 18, item 8), shared by the fuzz tests and
the longer campaign ``benchmarks/fuzz_campaign.py``: each function damages one input one
way, chosen by a :class:`numpy.random.Generator`, so any failure can be replayed."""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np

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
#: ENVI header values put in place of a field's (ENVI values are bare, not TOML).
HOSTILE_ENVI = ["0", "-1", "99999999", "1e308", "nan", "x", "", "{", "{1, 2", "Bip", "12.5", "10000000000"]
#: A field line of a TOML manifest or an ENVI header: ``key = value``.
FIELD = re.compile(r"^\s*[A-Za-z_][A-Za-z_ ]*\s*=")


def copy(src: Path, dst: Path) -> Path:
    """A copy of a file or a directory store."""
    shutil.copytree(src, dst) if src.is_dir() else shutil.copy(src, dst)
    return dst


def files_of(path: Path) -> list[Path]:
    """The files a dataset consists of: itself, or a Zarr store's files."""
    return sorted(p for p in path.rglob("*") if p.is_file()) if path.is_dir() else [path]


def mutate_bytes(path: Path, rng) -> str:
    """Damage ``path`` (a file, or one file of a store) one way: flip a few bytes, truncate,
    or garble a run; returns what was done."""
    files = files_of(path)
    target = files[rng.integers(len(files))]
    data = bytearray(target.read_bytes())
    how = int(rng.integers(3))
    if how == 0 and data:
        for at in rng.integers(0, len(data), size=rng.integers(1, 9)):
            data[at] ^= int(rng.integers(1, 256))
    elif how == 1:
        data = data[: int(rng.integers(0, max(len(data), 1)))]
    else:
        start = int(rng.integers(0, max(len(data), 1)))
        run = len(data[start : start + 64])
        data[start : start + 64] = rng.integers(0, 256, size=run).astype(np.uint8).tobytes()
    target.write_bytes(bytes(data))
    return f"{target.name}: {('flipped', 'truncated', 'garbled')[how]}"


def field_lines(text: str) -> list[int]:
    """Indices of the ``key = value`` lines of a manifest or header."""
    return [i for i, line in enumerate(text.splitlines()) if FIELD.match(line)]


def with_value(text: str, line: int, value: str) -> str:
    """``text`` with the value of field line ``line`` replaced by ``value``."""
    lines = text.splitlines()
    lines[line] = f"{lines[line].split('=')[0]}= {value}"
    return "\n".join(lines) + "\n"


def field_cases(text: str, values, rng, sample=None) -> list[tuple[int, str]]:
    """(field line, value) pairs over every field and value; ``sample`` of them drawn by ``rng``."""
    pairs = [(i, v) for i in field_lines(text) for v in values]
    if sample is None or sample >= len(pairs):
        return pairs
    return [pairs[k] for k in rng.choice(len(pairs), size=sample, replace=False)]


def mutate_header(text: str, rng) -> tuple[str, str]:
    """An ENVI header damaged one way: a hostile value, a dropped or repeated line, or a
    cut; returns the text and what was done."""
    lines = text.splitlines()
    fields = field_lines(text)
    how = int(rng.integers(4))
    i = int(fields[rng.integers(len(fields))])
    if how == 0:
        value = HOSTILE_ENVI[rng.integers(len(HOSTILE_ENVI))]
        return with_value(text, i, value), f"{lines[i].split('=')[0].strip()} = {value!r}"
    if how == 1:
        return "\n".join(lines[:i] + lines[i + 1 :]) + "\n", f"dropped {lines[i].split('=')[0].strip()}"
    if how == 2:
        return "\n".join(lines[: i + 1] + lines[i:]) + "\n", f"repeated {lines[i].split('=')[0].strip()}"
    cut = int(rng.integers(0, len(text)))
    return text[:cut], f"cut at {cut}"


def hostile_curves(rng, n, samples):
    """``n`` curves of ``samples`` values that break assumptions: NaN and ±inf samples,
    zeros, negatives, constants, huge and tiny values, single spikes, all saturated; with
    their saturation flags and noise SDs (some zero, tiny or huge)."""
    values = rng.uniform(0.0, 200.0, (n, samples))
    saturated = np.zeros((n, samples), bool)
    noise = np.full(n, 1.0)
    kinds = rng.integers(12, size=n)
    for k in range(n):
        kind = kinds[k]
        if kind == 0:
            values[k, rng.integers(samples)] = np.nan
        elif kind == 1:
            values[k, rng.integers(samples)] = rng.choice([np.inf, -np.inf])
        elif kind == 2:
            values[k] = 0.0
        elif kind == 3:
            values[k] = -values[k]
        elif kind == 4:
            values[k] = rng.uniform(0, 100)
        elif kind == 5:
            values[k] *= 1e300
        elif kind == 6:
            values[k] *= 1e-300
        elif kind == 7:
            values[k] = 0.0
            values[k, rng.integers(samples)] = 1e6
        elif kind == 8:
            saturated[k] = True
        elif kind == 9:  # unknown, or at the ends of the range (beyond it is refused: refused_noise_problem)
            noise[k] = rng.choice([0.0, 1e-30, 1e30])
        elif kind == 10:
            saturated[k] = rng.random(samples) < 0.9
    return values, saturated, noise


def fit_batch(method, joint, incidence, values, saturated, noise):
    """``dichroma.fit`` of curves (values, saturated, noise) facing the camera; with ``joint``,
    three to a point."""
    import dichroma

    shape = (-1, 3, incidence.size) if joint else (-1, incidence.size)
    return dichroma.fit(
        values.reshape(shape),
        incidence,
        saturated=saturated.reshape(shape),
        noise_sd=noise.reshape((-1, 3) if joint else (-1,)),
        normal_tilt=0.0,
        method=method,
        joint=joint,
    )


def batch_problem(method, joint, incidence, good, bad):
    """Fit ``good`` curves (values, saturated, noise) alone and in the middle of ``bad``
    ones through ``dichroma.fit``; the first problem as ``(what, field)``, or ``None``:
    a good curve whose result changed, or an OK status with a non-finite value or SE.
    With ``joint``, curves go three to a point (their counts must divide by 3)."""
    from dichroma.status import FitStatus

    def fit(values, saturated, noise):
        return fit_batch(method, joint, incidence, values, saturated, noise)

    half = (len(bad[0]) // 2) // 3 * 3
    alone = fit(*good)
    mixed = fit(*(np.concatenate([b[:half], g, b[half:]]) for g, b in zip(good, bad)))
    per = 3 if joint else 1
    rows = slice(half // per, (half + len(good[0])) // per)
    for name in ("diffuse_reflectance", "specular_reflectance", "roughness", "status"):
        if not np.array_equal(np.asarray(getattr(alone, name)), np.asarray(getattr(mixed, name))[rows], equal_nan=True):
            return "a good curve changed beside bad ones", name
    ok = np.asarray(mixed.status) == FitStatus.OK
    # a joint fit's per-band values follow their band's status (a band left out is NaN, its point OK)
    band_ok = np.asarray(mixed.band_status) == FitStatus.OK if joint else ok
    names = ("diffuse_reflectance", "specular_reflectance", "roughness")
    for name in names + tuple(f"{n}_sd" for n in names) + ("rmse",):
        value = np.asarray(getattr(mixed, name))
        status = band_ok if value.shape == band_ok.shape else ok
        mask = status.reshape(status.shape + (1,) * (value.ndim - status.ndim)) & np.ones(value.shape, bool)
        if not np.isfinite(value[mask]).all():
            return "status OK with a non-finite value", name
    return None


def refused_noise_problem(method, joint, incidence, curves, rng):
    """``curves`` (values, saturated, noise) with one noise SD made NaN, negative or beyond
    ``dichroma.validation.NOISE_RANGE``: the fit
    must refuse them with an InputError; the problem as ``(what, field)``, or ``None``."""
    import dichroma

    values, saturated, noise = curves
    noise = noise.copy()
    noise[rng.integers(noise.size)] = rng.choice([np.nan, -1.0, -np.inf, 1e-300, 1e300])
    try:
        fit_batch(method, joint, incidence, values, saturated, noise)
    except dichroma.InputError:
        return None
    return "an invalid noise SD accepted", "noise_sd"


def good_curves(rng, n, incidence):
    """``n`` curves drawn from the dichromatic model: (values, saturated, noise SD)."""
    from dichroma.synthetic.measurements import curves

    c = curves(
        incidence,
        rd=rng.uniform(20, 150, n),
        rs=rng.uniform(20, 300, n),
        sigma=rng.uniform(4, 20, n),
        noise=0.02,
        saturation=0.2,
        seed=int(rng.integers(1 << 30)),
    )
    return c.reflection, c.saturated, np.full(n, float(np.max(c.noise_sd)) or 1.0)
