"""Training-time rigid augmentation of 64^3 houses: the eight quarter turns and mirrors about
the vertical axis (the dihedral group of the square). Exact on the voxel lattice, as the
store's own augmentation is (dataset/augment.py: the design cube is centred on the house), and
drawn from (seed, step, position), so a resumed or DDP-split run draws what one run would.

The store holds one variant per house; a VQGAN trained on 1400 of them reconstructs its
training batches about 0.05 IoU better than held-out houses: these turns are free new houses.
"""

from __future__ import annotations

import numpy as np
import torch


def draw_turn(seed: int, step: int, position: int) -> tuple[int, bool]:
    """(quarter turns 0-3, mirror) of one sample of one step."""
    rng = np.random.default_rng([seed, step, position, 0xD4])
    return int(rng.integers(4)), bool(rng.integers(2))


def turn(grid: torch.Tensor, quarter_turns: int, mirror: bool) -> torch.Tensor:
    """A (..., z, y, x) grid mirrored in x (if set), then turned by quarter turns in the (y, x) plane."""
    if mirror:
        grid = grid.flip(-1)
    return torch.rot90(grid, quarter_turns, dims=(-2, -1)) if quarter_turns % 4 else grid


def turned_bounds(bounds: np.ndarray, grid: int = 64) -> np.ndarray:
    """Rows of (z, y, x) lo / hi bounds (``train.box.occupied_bounds``) grown to hold every turn
    and mirror of their house: the same square about the vertical axis in y and x. Empty rows
    (lo > hi) stay empty."""
    b = np.asarray(bounds, np.int64).reshape(-1, 6).copy()
    empty = (b[:, 3:] <= b[:, :3]).any(axis=1)
    edge = np.minimum.reduce([b[:, 1], b[:, 2], grid - b[:, 4], grid - b[:, 5]])
    b[:, 1] = b[:, 2] = np.where(empty, b[:, 1], edge)
    b[:, 4] = b[:, 5] = np.where(empty, b[:, 4], grid - edge)
    return b
