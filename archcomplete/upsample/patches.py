"""Unfolding a grid into overlapping cubic patches and folding patches back (paper §4.3,
inference): per axis, positions ``range(0, R - p, s)`` with stride s = p - p/4 (an overlap
of a quarter patch, as the paper), plus a last patch snapped to ``R - p`` (DESIGN.md §5:
(R - p)/s is rarely an integer). Folding averages overlaps, uniformly (the paper) or with
Gaussian windows (the journal version's per-step fusion)."""

from __future__ import annotations

import itertools
import math

import numpy as np

from archcomplete.errors import OptionError


def patch_positions(R: int, p: int, overlap: int | None = None) -> list[int]:
    """Start indices along one axis of length ``R`` for patches of ``p`` voxels."""
    overlap = p // 4 if overlap is None else overlap
    if not 0 < p <= R:
        raise ValueError(f"a patch of {p} does not fit an axis of {R}")
    if not 0 <= overlap < p:
        raise OptionError(f"overlap must lie in [0, {p}) voxels for patches of {p}, got {overlap}")
    if p == R:
        return [0]
    return list(range(0, R - p, p - overlap)) + [R - p]


def patch_corners(R: int, p: int, overlap: int | None = None) -> np.ndarray:
    """(n, 3) corners [z, y, x] of all patches of an R^3 grid, in raster order (z slowest)."""
    pos = patch_positions(R, p, overlap)
    return np.array(list(itertools.product(pos, pos, pos)), dtype=np.int64).reshape(-1, 3)


def unfold(grid: np.ndarray, p: int, corners: np.ndarray) -> np.ndarray:
    """Patches (n, p, p, p) of ``grid`` at ``corners``."""
    return np.stack([grid[z:z + p, y:y + p, x:x + p] for z, y, x in corners]) if len(corners) else \
        np.zeros((0, p, p, p), grid.dtype)


def gaussian_window(p: int, sigma_scale: float = 1 / 8, floor: float = 1e-3) -> np.ndarray:
    """A separable Gaussian (p, p, p) peaking at the patch centre with sigma = p * sigma_scale
    (nnU-Net's choice), scaled to peak 1 and floored so every voxel keeps some weight."""
    c = (p - 1) / 2
    g = np.exp(-((np.arange(p) - c) ** 2) / (2 * (p * sigma_scale) ** 2))
    w = g[:, None, None] * g[None, :, None] * g[None, None, :]
    return np.maximum(w / w.max(), floor).astype(np.float32)


def fold(patches: np.ndarray, R: int, corners: np.ndarray, window: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(weighted mean of the overlapping patches, total weight) over the R^3 grid; voxels no
    patch covers get weight 0 and value 0."""
    p = patches.shape[-1]
    w = np.ones((p, p, p), np.float32) if window is None else window.astype(np.float32)
    acc = np.zeros((R, R, R), np.float32)
    wsum = np.zeros((R, R, R), np.float32)
    for patch, (z, y, x) in zip(patches, corners):
        acc[z:z + p, y:y + p, x:x + p] += w * patch
        wsum[z:z + p, y:y + p, x:x + p] += w
    out = np.divide(acc, wsum, out=np.zeros_like(acc), where=wsum > 0)
    return out, wsum


def tile_size(R: int, p: int, overlap: int | None = None) -> int:
    """The largest edge g that divides every patch position and the patch size: patches are
    then unions of whole g^3 tiles, so a sparse grid of tiles can hold the state."""
    g = p
    for q in patch_positions(R, p, overlap):
        g = math.gcd(g, q)
    return g
