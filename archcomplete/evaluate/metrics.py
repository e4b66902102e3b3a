"""The paper's metrics (§5.2), computed as the literature computes them (PointFlow, MPC;
DESIGN.md §5), on point clouds (n, 3) in design-space units (metres / 48):

* Chamfer distance: the sum over both directions of the mean *squared* nearest distance.
* MMD: the mean over references of the smallest CD to any sample.
* COV: the fraction of references that are some sample's nearest reference.
* 1-NNA: leave-one-out 1-nearest-neighbour accuracy on samples ∪ references (0.5 is ideal).
* UHD: the directed Hausdorff distance partial -> completion (not squared), mean over completions.
* TMD: over the k completions of one input, the sum of each one's mean CD to the other k - 1.
* Empty samples are counted, not dropped: they match nothing (COV, MMD) and 1-NNA tells them
  from every reference.

Pairwise CD matrices are computed once and reused by all three set metrics. Each cloud's
KD-tree (scipy) is built once, and all query clouds go through it in one call, in a
spatially sorted order and on every core: the same exact distances as a per-pair loop,
without its per-pair tree builds and call overhead.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree


def _cloud(points) -> np.ndarray:
    a = np.asarray(points, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 3 or len(a) == 0:
        raise ValueError(f"a point cloud must have shape (n, 3) with n > 0, got {a.shape}")
    if not np.isfinite(a).all():
        raise ValueError("a point cloud has NaN or infinite coordinates")
    return a


def _tree(points: np.ndarray) -> cKDTree:
    return cKDTree(points, leafsize=16, balanced_tree=False, compact_nodes=False)


def _nearest_sq(tree: cKDTree, queries: np.ndarray) -> np.ndarray:
    d, _ = tree.query(queries, k=1, workers=-1)
    return d * d


def chamfer_distance(a, b) -> float:
    """CD(a, b) = mean_a min_b |a - b|^2 + mean_b min_a |a - b|^2."""
    a, b = _cloud(a), _cloud(b)
    return float(_nearest_sq(_tree(b), a).mean() + _nearest_sq(_tree(a), b).mean())


class _Queries:
    """Many clouds concatenated and sorted along a coarse spatial key (queries that are
    near each other run one after another: fewer cache misses in the tree walk)."""

    def __init__(self, clouds: list[np.ndarray]):
        self.sizes = np.array([len(c) for c in clouds])
        self.starts = np.r_[0, np.cumsum(self.sizes)[:-1]]
        pts = np.concatenate(clouds)
        cell = np.clip((pts * 16).astype(np.int64), -1 << 20, 1 << 20)
        self.order = np.lexsort((cell[:, 2], cell[:, 1], cell[:, 0]))
        self.points = np.ascontiguousarray(pts[self.order])

    def mean_per_cloud(self, sorted_values: np.ndarray) -> np.ndarray:
        values = np.empty_like(sorted_values)
        values[self.order] = sorted_values
        return np.add.reduceat(values, self.starts) / self.sizes


def _directed(trees: list[cKDTree], queries: _Queries, progress=None, done: int = 0, total: int = 0) -> np.ndarray:
    """D[i, j] = mean over the points of query cloud j of the squared distance to cloud i."""
    out = np.empty((len(trees), len(queries.sizes)))
    for i, tree in enumerate(trees):
        out[i] = queries.mean_per_cloud(_nearest_sq(tree, queries.points))
        if progress:
            progress(done + i + 1, total)
    return out


def pairwise_chamfer(xs: Sequence, ys: Sequence | None = None, progress=None) -> np.ndarray:
    """The CD matrix (len(xs), len(ys)); with ``ys`` None the symmetric matrix of xs."""
    X = [_cloud(x) for x in xs]
    tx = [_tree(x) for x in X]
    if ys is None:
        d = _directed(tx, _Queries(X), progress, 0, len(X))     # d[i, j]: cloud j -> cloud i
        cd = d + d.T
        np.fill_diagonal(cd, 0.0)
        return cd
    Y = [_cloud(y) for y in ys]
    ty = [_tree(y) for y in Y]
    total = len(X) + len(Y)
    y_to_x = _directed(tx, _Queries(Y), progress, 0, total)       # (len X, len Y)
    x_to_y = _directed(ty, _Queries(X), progress, len(X), total)  # (len Y, len X)
    return y_to_x + x_to_y.T


def mmd_cov_1nna(samples: Sequence, refs: Sequence, progress=None, empty_samples: int = 0) -> dict:
    """MMD, COV and 1-NNA (fractions) of generated ``samples`` against reference clouds,
    from the three CD matrices (samples x refs, samples x samples, refs x refs);
    ``empty_samples`` more samples were empty (see ``mmd_cov_1nna_from``)."""
    if len(refs) < 1 or len(samples) + empty_samples < 1:
        raise ValueError("need at least one sample and one reference")
    if not len(samples):
        rr = pairwise_chamfer(refs)
        return mmd_cov_1nna_from(np.zeros((0, len(refs))), np.zeros((0, 0)), rr, empty_samples)
    sr = pairwise_chamfer(samples, refs, progress)
    ss = pairwise_chamfer(samples)
    rr = pairwise_chamfer(refs)
    return mmd_cov_1nna_from(sr, ss, rr, empty_samples)


def nna_ideal(samples: int, refs: int) -> float:
    """The 1-NNA a perfect generator scores in expectation with these set sizes: its shapes
    drawn from the references' own distribution, every cloud's nearest other cloud is any of
    the rest alike. About 1/2 only for equal sets ((n - 1) / (2n - 1)); with 32 samples against
    4 references it is 79.7 %, so a 1-NNA is read against this, not 50 %."""
    total = samples + refs
    if samples < 1 or refs < 1:
        raise ValueError("need at least one sample and one reference")
    return (samples * (samples - 1) + refs * (refs - 1)) / (total * (total - 1))


def mmd_cov_1nna_from(sr: np.ndarray, ss: np.ndarray, rr: np.ndarray, empty_samples: int = 0) -> dict:
    """The same three metrics from precomputed CD matrices of the non-empty samples, over all
    samples: ``empty_samples`` more were generated empty. An empty shape has no surface, so it
    matches nothing: it is no reference's nearest sample (COV, MMD) and no shape's nearest
    neighbour, and 1-NNA tells it from every reference (it counts as classified "generated",
    against the model: the metric is accuracy, 50 % ideal, and an empty shape is trivially
    told apart from a house)."""
    n_s, n_r = sr.shape
    if n_r < 1 or n_s + empty_samples < 1:
        raise ValueError("need at least one sample and one reference")
    mmd = float(sr.min(axis=0).mean()) if n_s else None
    cov = len(set(sr.argmin(axis=1).tolist())) / n_r if n_s else 0.0
    # 1-NNA: classify every cloud of the union by its nearest other cloud (itself excluded)
    full = np.block([[ss, sr], [sr.T, rr]]).astype(float) if n_s else rr.astype(float)
    np.fill_diagonal(full, np.inf)
    labels = np.r_[np.zeros(n_s, bool), np.ones(n_r, bool)]
    nearest = full.argmin(axis=1)
    right = (labels[nearest] == labels) & np.isfinite(full.min(axis=1))
    nna = float((right.sum() + empty_samples) / (n_s + empty_samples + n_r))
    return {"mmd": mmd, "cov": cov, "nna": nna, "nna_ideal": nna_ideal(n_s + empty_samples, n_r),
            "samples": n_s + empty_samples, "empty": int(empty_samples), "refs": n_r}


def uhd(partial, completions: Sequence) -> float:
    """Mean over completions of the directed Hausdorff distance partial -> completion:
    the largest distance from a point of the partial input to its nearest completion point."""
    p = _cloud(partial)
    return float(np.mean([np.sqrt(_nearest_sq(_tree(_cloud(c)), p).max()) for c in completions]))


def tmd(completions: Sequence) -> float:
    """Total mutual difference of the k completions of one input: the sum over completions
    of their mean CD to the other k - 1."""
    k = len(completions)
    if k < 2:
        raise ValueError("TMD needs at least two completions")
    cd = pairwise_chamfer(completions)
    return float((cd.sum(axis=1) / (k - 1)).sum())

