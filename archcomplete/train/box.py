"""The training box: the part of the 64^3 grid the training houses occupy, grown by a margin
and out to whole tokens, so a fully convolutional VQGAN can train on that box instead of on
the whole grid.

Houses fill a fraction of the 48 m design space (the procedural ones about a twentieth of
it), so most of every 64^3 forward pass convolves empty air. One box for the whole training
set keeps every sample's crop the same and tensor shapes never change. A large store's box is
set by its largest houses, so a step can instead take the box of its own batch (the global
batch, so the same batch still gives the same loss whether it is split over micro-batches or
DDP ranks); its loss is then normalised by the set's box, as if it had run there. Aligned to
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


def occupied_bounds(occupancy: np.ndarray) -> np.ndarray:
    """(6,) int: the tight (z, y, x) bounds ``lo`` (inclusive) and ``hi`` (exclusive) of the
    True voxels of a 3D grid; an empty grid gives lo = the grid's size and hi = 0 (a union
    with it changes nothing)."""
    out = np.concatenate([np.array(occupancy.shape), np.zeros(3, int)]).astype(np.int64)
    for axis in range(3):
        hit = np.nonzero(occupancy.any(axis=tuple(a for a in range(3) if a != axis)))[0]
        if len(hit):
            out[axis], out[3 + axis] = hit[0], hit[-1] + 1
    return out


def bounds_box(bounds: np.ndarray, margin: int, grid: int = 64, align: int = TOKEN) -> Box:
    """The box around the union of ``bounds`` (k, 6) (rows of ``occupied_bounds``), grown by
    ``margin`` voxels each way and out to multiples of ``align``, clipped to the grid; no mass
    at all gives one token's box at the origin."""
    bounds = np.asarray(bounds, np.int64).reshape(-1, 6)
    lo, hi = bounds[:, :3].min(axis=0), bounds[:, 3:].max(axis=0)
    if len(bounds) == 0 or (hi <= lo).any():
        return Box((0, 0, 0), (align,) * 3, grid)
    lo = [max(0, (int(a) - margin) // align * align) for a in lo]
    hi = [min(grid, -(-(int(b) + margin) // align) * align) for b in hi]
    return Box(tuple(lo), tuple(hi), grid)


def occupied_box(occupancy: np.ndarray, margin: int, grid: int = 64, align: int = TOKEN) -> Box:
    """The box around the True voxels of ``occupancy`` (grid, grid, grid), grown by ``margin``
    voxels each way and out to multiples of ``align``, clipped to the grid; an empty grid
    gives one token's box at the origin."""
    if occupancy.shape != (grid,) * 3:
        raise ValueError(f"occupancy must be {grid}^3, got {occupancy.shape}")
    return bounds_box(occupied_bounds(occupancy), margin, grid, align)
