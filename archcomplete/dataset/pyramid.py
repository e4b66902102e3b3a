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

import heapq
from dataclasses import dataclass

import numpy as np
import trimesh
from scipy.spatial import cKDTree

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
    """Remove the most crowded point until ``n`` remain (Yuksel 2015, 2D surface bound)."""
    m = len(points)
    if m <= n:
        return points
    r_max = np.sqrt(area / (2.0 * np.sqrt(3.0) * n))
    tree = cKDTree(points)
    pairs = tree.query_pairs(2.0 * r_max, output_type="ndarray")
    d = np.linalg.norm(points[pairs[:, 0]] - points[pairs[:, 1]], axis=1)
    w = (1.0 - d / (2.0 * r_max)) ** alpha
    weight = np.zeros(m)
    np.add.at(weight, pairs[:, 0], w)
    np.add.at(weight, pairs[:, 1], w)
    neighbours: list[list[tuple[int, float]]] = [[] for _ in range(m)]
    for (i, j), wij in zip(pairs.tolist(), w.tolist()):
        neighbours[i].append((j, wij))
        neighbours[j].append((i, wij))
    heap = [(-weight[i], i) for i in range(m)]
    heapq.heapify(heap)
    alive = np.ones(m, dtype=bool)
    left = m
    while left > n:
        wneg, i = heapq.heappop(heap)
        if not alive[i] or -wneg != weight[i]:
            continue  # a stale entry
        alive[i] = False
        left -= 1
        for j, wij in neighbours[i]:
            if alive[j]:
                weight[j] -= wij
                heapq.heappush(heap, (-weight[j], j))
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
    flat = l64.reshape(n * CHUNK_FINE, CHUNK_FINE, CHUNK_FINE)
    levels = {64: l64}
    for s in (32, 16, 8):
        f = CHUNK_FINE // s
        levels[s] = or_pool_stack(flat, f).reshape(n, s, s, s)
    return Pyramid(origins_zyx.astype(np.int64), levels)


def or_pool_stack(flat: np.ndarray, f: int) -> np.ndarray:
    """OR-pool a stack of cubes laid end to end along z ((n*s, s, s) -> (n*s/f, s/f, s/f));
    cubes never mix because s is a multiple of f."""
    return or_pool(flat, f)
