"""Deprecated alias of :mod:`dichroma.synthetic.measurements` (the 0.2 path); import from there."""

import warnings

from .synthetic.measurements import *  # noqa: F403

warnings.warn(
    "dichroma.synth moved to dichroma.synthetic.measurements; the old path will be removed",
    DeprecationWarning,
    stacklevel=2,
)
