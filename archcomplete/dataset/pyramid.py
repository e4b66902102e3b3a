"""Chunk pyramids (paper §4.1): 100 approximately equidistant surface points per house,
6 m chunks centred on them, cropped from the house's 512^3 grid and OR-pooled to 32^3,
16^3 and 8^3.

The points come from weighted sample elimination (Yuksel 2015, the method the paper
cites): 5 x 100 area-weighted candidates on the kept surface, then the most crowded
candidate is removed until exactly 100 remain. Written here rather than taken from
pymeshlab's ``generate_sampling_poisson_disk`` because that filter keeps a process-wide
random state with no seed (a second call in the same process gives other points, and it
returns 40 for 100 asked), so a build could not be reproduced shard by shard.

Chunk origins snap to the 8-fine-voxel lattice, so a chunk's l8 is exactly an 8^3 window
of the house's 64^3 grid; they are clipped to stay inside the cube.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import trimesh

from archcomplete.geometry.raster import or_pool

CHUNKS_PER_HOUSE = 100
CHUNK_FINE = 64          # 6 m at 9.375 cm
LATTICE = 8              # chunk origins on multiples of 8 fine voxels
LEVELS = (8, 16, 32, 64)


@dataclass
class Pyramid:
    """Chunks of one house sample: origins (n, 3) as fine-voxel [z, y, x] indices, and
    the four levels keyed by size, each (n, s, s, s) bool."""

    origins_zyx: np.ndarray
    levels: dict[int, np.ndarray]


def sample_surface_points(mesh: trimesh.Trimesh, n: int = CHUNKS_PER_HOUSE, seed: int = 0,
                          oversample: int = 5) -> np.ndarray:
    """Exactly ``n`` approximately equidistant points on the surface (Yuksel's weighted
    sample elimination over ``oversample * n`` area-weighted candidates). Deterministic."""
    if len(mesh.faces) == 0 or mesh.area <= 0:
        raise ValueError("no surface to sample")
    candidates, _ = trimesh.sample.sample_surface(mesh, n * oversample, seed=seed)
    return eliminate_samples(np.asarray(candidates, dtype=np.float64), n, mesh.area)


def eliminate_samples(points: np.ndarray, n: int, area: float, alpha: float = 8.0) -> np.ndarray:
    """Remove the most crowded point until ``n`` remain (Yuksel 2015, 2D surface bound).

    Dense pairwise weights: the candidate sets here are a few hundred points, where a
    matrix beats a heap of Python tuples; ties go to the lowest index, so it is
    deterministic."""
    m = len(points)
    if m <= n:
        return points
    if m > 5000:
        raise ValueError(f"{m} candidates are too many for dense sample elimination")
    r2 = 2.0 * np.sqrt(area / (2.0 * np.sqrt(3.0) * n))
    d = np.sqrt(((points[:, None, :] - points[None, :, :]) ** 2).sum(-1))
    w = np.where(d < r2, (1.0 - np.minimum(d, r2) / r2) ** alpha, 0.0)
    np.fill_diagonal(w, 0.0)
    weight = w.sum(axis=1)
    alive = np.ones(m, dtype=bool)
    for _ in range(m - n):
        i = int(np.argmax(np.where(alive, weight, -np.inf)))
        alive[i] = False
        weight -= w[i]
    return points[alive]


def chunk_origins(points_fine_xyz: np.ndarray, resolution: int = 512) -> np.ndarray:
    """[z, y, x] fine-voxel origins of chunks centred on the points (given in fine-voxel
    x, y, z units), snapped to the lattice and kept inside the cube."""
    corner = points_fine_xyz[:, ::-1] - CHUNK_FINE / 2.0
    snapped = np.round(corner / LATTICE).astype(np.int64) * LATTICE
    return np.clip(snapped, 0, resolution - CHUNK_FINE)


def crop_pyramid(occ512: np.ndarray, origins_zyx: np.ndarray) -> Pyramid:
    """l64 crops of the 512^3 grid and their OR-pools l32, l16, l8."""
    n = len(origins_zyx)
    l64 = np.empty((n, CHUNK_FINE, CHUNK_FINE, CHUNK_FINE), dtype=np.bool_)
    for c, (z, y, x) in enumerate(origins_zyx):
        l64[c] = occ512[z:z + CHUNK_FINE, y:y + CHUNK_FINE, x:x + CHUNK_FINE]
    levels = {64: l64}
    for s in (32, 16, 8):  # each level pools the one above by 2 (OR is associative)
        above = levels[2 * s]
        # the cubes laid end to end along z never mix: each cube's size is even
        levels[s] = or_pool(above.reshape(n * 2 * s, 2 * s, 2 * s), 2).reshape(n, s, s, s)
    return Pyramid(origins_zyx.astype(np.int64), levels)
