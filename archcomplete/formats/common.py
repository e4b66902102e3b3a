"""What the voxel-file readers share: the tight occupancy box of a set of placed voxels.
(Reading a file whose size is bounded first, writing a file whole or not at all, and a
file's digest: ``archcomplete.files``.)"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.files import sha256_of as sha256_of  # re-exported: tests/test_pretrained.py reads it here


def occupancy_box(pts: np.ndarray, path: str | Path, what: str, max_extent: int) -> tuple[np.ndarray, np.ndarray]:
    """(bool [z, y, x] grid of the voxels' bounding box, its min corner x, y, z) of integer
    voxel positions (n, 3) x, y, z; refuses an empty set or one spanning > ``max_extent``."""
    if not len(pts):
        raise InputError(path, "the file holds no voxels")
    lo = pts.min(axis=0)
    ext = pts.max(axis=0) - lo + 1
    if (ext > max_extent).any():
        raise InputError(path, f"the {what} span {tuple(int(e) for e in ext)} voxels (at most {max_extent} per axis)")
    occ = np.zeros(tuple(ext[::-1]), bool)
    q = pts - lo
    occ[q[:, 2], q[:, 1], q[:, 0]] = True
    return occ, lo
