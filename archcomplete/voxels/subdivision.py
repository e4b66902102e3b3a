"""Nearest-neighbour subdivision: every voxel becomes a factor^3 block of itself.

Stage 2's trivial baseline (the IoU each level must beat), and the envelope a finer grid
lies inside (a fine voxel is mass only where its coarse parent is: DESIGN.md §3). This is
the numpy form over a grid's last three axes, for evaluation, validation and the
applications; ``models.diffusion.subdivide`` is the same on torch tensors, inside training
and sampling.
"""

from __future__ import annotations

import numpy as np


def subdivided(occ: np.ndarray, factor: int = 2) -> np.ndarray:
    """(..., S, S, S) -> (..., fS, fS, fS), each voxel repeated ``factor`` times along the last
    three axes (its dtype kept)."""
    if factor < 1:
        raise ValueError(f"factor must be >= 1, got {factor}")
    out = np.asarray(occ)
    for axis in (-3, -2, -1):
        out = out.repeat(factor, axis=axis)
    return out
