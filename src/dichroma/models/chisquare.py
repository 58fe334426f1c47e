"""Quantiles of the χ² distribution, the tests of fit and the intervals use.

They are the formulas of ``scipy.stats.chi2`` (``ppf`` is ``2·gammaincinv(k/2, q)``, ``isf`` is
``chdtri``) called in :mod:`scipy.special` directly, so the values are scipy.stats' to the bit,
and a command that needs them does not import :mod:`scipy.stats` (0.8 s of start-up)."""

from __future__ import annotations

from scipy.special import chdtri, gammaincinv


def chi2_quantile(q, dof):
    """The value below which χ² with ``dof`` degrees of freedom falls with probability ``q``."""
    return 2.0 * gammaincinv(dof / 2.0, q)


def chi2_upper_quantile(p, dof):
    """The value χ² with ``dof`` degrees of freedom exceeds with probability ``p``."""
    return chdtri(dof, p)
