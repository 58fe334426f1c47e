"""Deprecated alias of :mod:`dichroma.fitting.cramer_rao` (the 0.2 path); import from there."""

import warnings

from .fitting.cramer_rao import cramer_rao  # noqa: F401

warnings.warn(
    "dichroma.bounds moved to dichroma.fitting.cramer_rao; the old path will be removed",
    DeprecationWarning,
    stacklevel=2,
)
