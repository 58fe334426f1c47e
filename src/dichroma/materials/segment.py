"""Points into materials (issue 20): first by gloss, then, within each gloss, by spectrum.

A material is one gloss (``Rs``, ``σ``, ``n``) and one diffuse spectrum (shape and level).
The gloss features are few and far apart between materials (matte paper, glossy paper and glue
differ by factors in ``Rs``), the spectral ones many and close; one mixture over all of them
lets the many outvote the few, so the points are split by a mixture over the gloss first and
each gloss group by a mixture over the spectrum (:mod:`dichroma.materials.mixture`, each count
chosen by ICL). With ``use_gloss=False`` the spectrum alone decides.
"""

from __future__ import annotations

import numpy as np

from .features import GLOSS_FEATURES, features, resolution
from .mixture import MIN_POINTS, choose, labels


def segment(params, *, count=None, use_gloss=True, seed=0):
    """Per point ``(line, pixel)``: its material (0, 1, …, largest first; −1 an outlier) and,
    per point, the χ² to its material. ``count`` fixes the number of materials: the gloss groups
    are still found by ICL, and the count is shared out over them in proportion to their points
    (at least one each); materials left with fewer than 3 points become outliers, so the count is
    the most there will be."""
    x, se, usable, names = features(params, use_gloss=use_gloss)
    res = resolution(names)
    gloss = [i for i, name in enumerate(names) if name in GLOSS_FEATURES]
    spectral = [i for i, name in enumerate(names) if name not in GLOSS_FEATURES]
    xu, seu = x[usable], se[usable]
    if gloss:
        mixture, _ = choose(xu[:, gloss], seu[:, gloss], resolution=res[gloss], seed=seed)
        group, _, _ = labels(xu[:, gloss], seu[:, gloss], mixture)
    else:
        group = np.zeros(len(xu), int)
    groups = [g for g in np.unique(group) if g >= 0]
    shares = None if count is None else _shares([int((group == g).sum()) for g in groups], count)
    final = np.full(len(xu), -1)
    chi = np.full(len(xu), np.nan)
    following = 0
    for i, g in enumerate(groups):
        members = np.flatnonzero(group == g)
        share = None if shares is None else shares[i]
        mixture, _ = choose(xu[members][:, spectral], seu[members][:, spectral], count=share, resolution=res[spectral])
        inner, inner_chi, _ = labels(xu[members][:, spectral], seu[members][:, spectral], mixture)
        final[members] = np.where(inner >= 0, inner + following, -1)
        chi[members] = inner_chi
        following += int(inner.max(initial=-1)) + 1
    label = np.full(usable.shape, -1)
    label[usable] = _by_size(final)
    out_chi = np.full(usable.shape, np.nan)
    out_chi[usable] = chi
    shape = (params.sizes["line"], params.sizes["pixel"])
    return label.reshape(shape), out_chi.reshape(shape)


def _shares(sizes, count):
    """``count`` materials shared out over gloss groups of ``sizes`` points in proportion (largest
    remainders), at least one each and never more than a group's points allow."""
    sizes = np.asarray(sizes, float)
    exact = count * sizes / sizes.sum()
    shares = np.maximum(np.floor(exact).astype(int), 1)
    for i in np.argsort(-(exact - np.floor(exact))):
        if shares.sum() >= count:
            break
        shares[i] += 1
    return np.minimum(shares, np.maximum(sizes.astype(int) // MIN_POINTS, 1)).tolist()


def _by_size(label):
    """Materials renumbered 0, 1, … from the largest; −1 stays."""
    sizes = np.bincount(label[label >= 0]) if (label >= 0).any() else np.zeros(0, int)
    order = np.argsort(-sizes, kind="stable")
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    return np.where(label >= 0, rank[np.maximum(label, 0)] if len(rank) else -1, -1)
