"""Materials as a Gaussian mixture whose points carry their own errors (issue 20).

Point ``p`` of material ``k`` has features ``x_p ~ N(μ_k, diag(v_k + s_p²))``: the material's
mean, its spread ``v_k`` from point to point (real surfaces vary more than their noise), never
below the ``resolution`` asked for (differences finer than that are not materials), and the
point's standard errors ``s_p``, so a noisy point weighs less. Fitted by EM from
k-means starts (the best of several), the number of materials by
``ICL = −2 log L + q log N + 2 E`` with ``q = K(2D + 1) − 1`` parameters and ``E`` the entropy
of the points' assignments (the integrated completed likelihood of Biernacki, Celeux and
Govaert 2000: BIC that also pays for materials that overlap, so a wider and a narrower scatter
of one mean stay one material). A point whose χ² to its
material exceeds the :data:`OUTLIER_P` quantile, or whose material has fewer than
:data:`MIN_POINTS` points, is an outlier (label −1): a defect, a stain, a point fitting none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.special import logsumexp

from ..models.chisquare import chi2_quantile

OUTLIER_P = 1 - 1e-6
MIN_POINTS = 3
RESTARTS = 4
MAX_ITER = 200
#: Without a ``resolution``, the smallest spread of a material as a fraction of each feature's
#: spread over all points.
SPREAD_FLOOR = 1e-3


@dataclass
class Mixture:
    means: np.ndarray  # (K, D)
    spreads: np.ndarray  # (K, D) intrinsic variances
    weights: np.ndarray  # (K,)
    log_likelihood: float
    icl: float

    @property
    def count(self):
        return len(self.weights)


def _log_densities(x, se2, mixture_means, spreads):
    """``(N, K)`` log N(x_p; μ_k, v_k + s_p²)."""
    var = spreads[None, :, :] + se2[:, None, :]
    return -0.5 * (np.log(2 * np.pi * var) + (x[:, None, :] - mixture_means[None]) ** 2 / var).sum(axis=2)


def _kmeans_pp(x, k, rng):
    centres = [x[rng.integers(len(x))]]
    for _ in range(1, k):
        d2 = np.min(((x[:, None, :] - np.array(centres)[None]) ** 2).sum(axis=2), axis=1)
        total = d2.sum()
        centres.append(x[rng.choice(len(x), p=d2 / total)] if total > 0 else x[rng.integers(len(x))])
    return np.array(centres)


def _kmeans(x, k, rng, iterations=50):
    """Lloyd's k-means from k-means++ centres: the hard assignment EM starts from."""
    centres = _kmeans_pp(x, k, rng)
    for _ in range(iterations):
        assign = np.argmin(((x[:, None, :] - centres[None]) ** 2).sum(axis=2), axis=1)
        moved = np.array([x[assign == j].mean(axis=0) if (assign == j).any() else centres[j] for j in range(k)])
        if np.allclose(moved, centres):
            break
        centres = moved
    return centres, assign


def _em(x, se2, means, spreads, weights, floor):
    """EM from a start; returns (log L, means, spreads, weights, entropy of the assignments)."""
    n = len(x)
    previous = -np.inf
    for _ in range(MAX_ITER):
        log_p = _log_densities(x, se2, means, spreads) + np.log(np.maximum(weights, 1e-300))
        total = logsumexp(log_p, axis=1)
        r = np.exp(log_p - total[:, None])
        likelihood = float(total.sum())
        nk = r.sum(axis=0) + 1e-12
        weights = nk / n
        w = r[:, :, None] / (spreads[None] + se2[:, None, :])  # precision-weighted responsibilities
        means = (w * x[:, None, :]).sum(axis=0) / np.maximum(w.sum(axis=0), 1e-300)
        excess = (x[:, None, :] - means[None]) ** 2 - se2[:, None, :]
        spreads = np.maximum((r[:, :, None] * excess).sum(axis=0) / nk[:, None], floor)
        if likelihood - previous < 1e-7 * abs(likelihood):
            break
        previous = likelihood
    entropy = float(-(r * np.log(np.maximum(r, 1e-300))).sum())
    return likelihood, means, spreads, weights, entropy


def _start_from(x, se2, assign, k, floor):
    n = len(x)
    means = np.array([x[assign == j].mean(axis=0) if (assign == j).any() else x[j % n] for j in range(k)])
    residual = x - means[assign]
    spreads = np.tile(np.maximum((residual**2 - se2).mean(axis=0), floor), (k, 1))
    return means, spreads, np.maximum(np.bincount(assign, minlength=k) / n, 1.0 / n)


def fit_mixture(x, se, k, *, seed=0, restarts=RESTARTS, grow=None, resolution=None) -> Mixture:
    """The best EM fit of a ``k``-material mixture to features ``x`` with SEs ``se``: from
    ``restarts`` k-means starts and, given the ``k − 1`` mixture ``grow``, from it with a new
    material at the point it explains worst (greedy EM)."""
    n, d = x.shape
    scale = x.std(axis=0) + 1e-12
    floor = (SPREAD_FLOOR * scale) ** 2 if resolution is None else np.maximum(np.asarray(resolution, float) ** 2, 1e-24)
    se2 = se**2
    rng = np.random.default_rng(seed)
    starts = []
    for _ in range(restarts):
        _, assign = _kmeans(x / scale, k, rng)
        starts.append(_start_from(x, se2, assign, k, floor))
    if grow is not None and grow.count == k - 1:
        var = grow.spreads[None] + se2[:, None, :]
        chi = (((x[:, None, :] - grow.means[None]) ** 2) / var).sum(axis=2).min(axis=1)
        worst = int(np.argmax(chi))
        means = np.vstack([grow.means, x[worst]])
        spreads = np.vstack([grow.spreads, np.maximum(se2[worst], floor)])
        weights = np.append(grow.weights * (1 - 1.0 / n), 1.0 / n)
        starts.append((means, spreads, weights))
    best = max((_em(x, se2, means, spreads, weights, floor) for means, spreads, weights in starts), key=lambda f: f[0])
    likelihood, means, spreads, weights, entropy = best
    q = k * (2 * d + 1) - 1
    return Mixture(means, spreads, weights, likelihood, -2 * likelihood + q * np.log(n) + 2 * entropy)


def choose(x, se, *, count=None, max_count=30, seed=0, patience=3, resolution=None):
    """The mixture of ``count`` materials, or (``count=None``) the one of least ICL, trying
    1, 2, … materials until ICL has risen ``patience`` times in a row; and every ICL tried."""
    if count is not None:
        grown = None
        for k in range(1, count + 1):
            grown = fit_mixture(x, se, k, seed=seed, grow=grown, resolution=resolution)
        return grown, {}
    tried, best, rises, grown = {}, None, 0, None
    for k in range(1, min(max_count, max(1, len(x) // MIN_POINTS)) + 1):
        grown = fit_mixture(x, se, k, seed=seed, grow=grown, resolution=resolution)
        tried[k] = grown.icl
        if best is None or grown.icl < best.icl:
            best, rises = grown, 0
        else:
            rises += 1
            if rises >= patience:
                break
    return best, tried


def labels(x, se, mixture):
    """Each point's material (−1: an outlier) and its χ² to that material."""
    log_p = _log_densities(x, se**2, mixture.means, mixture.spreads) + np.log(np.maximum(mixture.weights, 1e-300))
    label = np.argmax(log_p, axis=1)
    var = mixture.spreads[label] + se**2
    chi = ((x - mixture.means[label]) ** 2 / var).sum(axis=1)
    # each material's χ² scaled by how far its points' median exceeds the model's: real scatter
    # has heavier tails than a Gaussian, and only a point beyond them is an outlier
    median = chi2_quantile(0.5, x.shape[1])
    inflation = np.array(
        [max(1.0, np.median(chi[label == j]) / median) if (label == j).any() else 1.0 for j in range(mixture.count)]
    )
    outlier = chi / inflation[label] > chi2_quantile(OUTLIER_P, x.shape[1])
    label = np.where(outlier, -1, label)
    counts = np.bincount(label[label >= 0], minlength=mixture.count)
    label = np.where((label >= 0) & (counts[np.maximum(label, 0)] < MIN_POINTS), -1, label)
    # number the materials left 0, 1, … by size, largest first
    kept = [k for k in np.argsort(-np.bincount(label[label >= 0], minlength=mixture.count)) if (label == k).any()]
    order = {int(k): i for i, k in enumerate(kept)}
    return np.array([order.get(int(v), -1) for v in label]), chi, kept


def adjusted_rand_index(a, b):
    """Hubert and Arabie's (1985) adjusted Rand index of two labellings of the same points."""
    a, b = np.asarray(a).ravel(), np.asarray(b).ravel()
    _, ai = np.unique(a, return_inverse=True)
    _, bi = np.unique(b, return_inverse=True)
    table = np.zeros((ai.max() + 1, bi.max() + 1))
    np.add.at(table, (ai, bi), 1)
    pairs = lambda m: (m * (m - 1) / 2).sum()  # noqa: E731
    index, rows, cols = pairs(table), pairs(table.sum(axis=1)), pairs(table.sum(axis=0))
    expected = rows * cols / pairs(np.array(float(len(a))))
    top = (rows + cols) / 2
    return 1.0 if top == expected else float((index - expected) / (top - expected))
