"""Voxel clean-up (paper §4.2, "Regularisation", Algorithm 1).

Each occupied voxel's Variation Contribution V_c is the sum over the three axes of the L1
differences to its face neighbours inside the grid, as Algorithm 1 sums them: a voxel on a
face of the grid has no neighbour beyond it, so the face counts as neither void nor mass.
Houses stand on the cube's floor (z = 0): were the outside void, a one-voxel ground slab
reaching past its walls (a terrace) would erode from its corners over the 32 passes.
V_c,i is in {0, 1, 2}, and V_c in 0..6. Floating voxels have V_c = 6 and sticking voxels 4 or 5. The text is right
where Algorithm 1 disagrees (DESIGN.md §5): occupied voxels with V_c in {5, 6} are removed,
and those with V_c = 4 unless their axis-wise multiset {V_cx, V_cy, V_cz} is {0, 2, 2}, a
voxel of a one-voxel column, which architecture needs. All voxels that meet the condition
are removed together, and the pass repeats ``iterations`` times (or until nothing changes).
"""

from __future__ import annotations

import numpy as np

CLEANUP_PASSES = 32   # the paper's


def variation(occ: np.ndarray) -> np.ndarray:
    """Axis-wise V_c,i of every voxel, shape (3, *occ.shape), uint8 (axes in array order)."""
    v = occ.astype(np.uint8)
    padded = np.pad(v, 1, mode="edge")   # beyond a face: the voxel itself, a difference of 0
    out = np.empty((3, *occ.shape), np.uint8)
    core = (slice(1, -1),) * 3
    for axis in range(3):
        lo = list(core)
        hi = list(core)
        lo[axis] = slice(0, -2)
        hi[axis] = slice(2, None)
        out[axis] = (v ^ padded[tuple(lo)]) + (v ^ padded[tuple(hi)])
    return out


def removable(occ: np.ndarray) -> np.ndarray:
    """Occupied voxels that one clean-up pass removes."""
    vc = variation(occ)
    total = vc.sum(axis=0)
    column = (total == 4) & ((vc == 0).sum(axis=0) == 1) & ((vc == 2).sum(axis=0) == 2)
    return occ & ((total >= 5) | ((total == 4) & ~column))


def cleanup(occ: np.ndarray, iterations: int = CLEANUP_PASSES) -> np.ndarray:
    """The cleaned grid (a new array); ``occ`` is any 3D bool grid."""
    occ = np.asarray(occ)
    if occ.ndim != 3 or occ.dtype != np.bool_:
        raise ValueError(f"clean-up needs a 3D bool grid, not {occ.dtype} of shape {occ.shape}")
    if iterations < 0:
        raise ValueError("iterations must be >= 0")
    out = occ.copy()
    box = _mass_box(out)
    if box is None:
        return out
    view = out[box]       # the passes run on the mass's box (a house fills a tenth of a 512^3 grid): the same result
    for _ in range(iterations):
        drop = removable(view)
        if not drop.any():
            break
        view &= ~drop
    return out


def _mass_box(occ: np.ndarray) -> tuple[slice, ...] | None:
    """The mass's bounding box grown by one voxel, within the grid (None: no mass). A pass
    reads only an occupied voxel's face neighbours, so every one of them is inside it, and
    where the box meets a face of the grid the face rule is the same; only voxels are
    removed, so the box holds the mass at every pass."""
    box = []
    for axis in range(3):
        filled = np.flatnonzero(occ.any(axis=tuple(a for a in range(3) if a != axis)))
        if not filled.size:
            return None
        box.append(slice(max(int(filled[0]) - 1, 0), min(int(filled[-1]) + 2, occ.shape[axis])))
    return tuple(box)
