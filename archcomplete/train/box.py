"""The training box: the part of the 64^3 grid the training houses occupy, grown by a margin
and out to whole tokens, so a fully convolutional VQGAN can train on that box instead of on
the whole grid.

Houses fill a fraction of the 48 m design space (the procedural ones about a twentieth of
it), so most of every 64^3 forward pass convolves empty air. One box for the whole training
set, not one per batch, keeps every sample's crop the same: the same batch gives the same loss
whether it is split over micro-batches or DDP ranks, and tensor shapes never change. Aligned to
the 8-voxel token footprint, the box's tokens sit on the full grid's token lattice. The margin
keeps the zero padding at the box's faces away from the mass; the faces on the grid's own faces
(the ground at z = 0) are the grid's.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

TOKEN = 8        # voxels of the 64^3 grid per token edge (64 / 8)


@dataclass(frozen=True)
class Box:
    """A (z, y, x) box of the grid: ``lo`` inclusive, ``hi`` exclusive, in voxels."""

    lo: tuple[int, int, int]
    hi: tuple[int, int, int]
    grid: int = 64

    @property
    def full(self) -> bool:
        return self.lo == (0, 0, 0) and self.hi == (self.grid,) * 3

    @property
    def fraction(self) -> float:
        """The box's share of the grid's voxels (what a training step convolves)."""
        return float(np.prod(np.subtract(self.hi, self.lo))) / self.grid ** 3

    def cut(self, x: torch.Tensor) -> torch.Tensor:
        """The box of a batch (B, C, grid, grid, grid)."""
        (z0, y0, x0), (z1, y1, x1) = self.lo, self.hi
        return x[..., z0:z1, y0:y1, x0:x1]


def occupied_box(occupancy: np.ndarray, margin: int, grid: int = 64, align: int = TOKEN) -> Box:
    """The box around the True voxels of ``occupancy`` (grid, grid, grid), grown by ``margin``
    voxels each way and out to multiples of ``align``, clipped to the grid; an empty grid
    gives one token's box at the origin."""
    if occupancy.shape != (grid,) * 3:
        raise ValueError(f"occupancy must be {grid}^3, got {occupancy.shape}")
    lo, hi = [], []
    for axis in range(3):
        hit = np.nonzero(occupancy.any(axis=tuple(a for a in range(3) if a != axis)))[0]
        if not len(hit):
            return Box((0, 0, 0), (align,) * 3, grid)
        lo.append(max(0, (int(hit[0]) - margin) // align * align))
        hi.append(min(grid, -(-(int(hit[-1]) + 1 + margin) // align) * align))
    return Box(tuple(lo), tuple(hi), grid)
