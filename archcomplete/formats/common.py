"""What the voxel-file readers and writers share: the tight occupancy box of a set of
placed voxels, and writing a file whole or not at all."""

from __future__ import annotations

import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError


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


def read_bytes_bounded(path: str | Path, limit: int, kind: str) -> bytes:
    """The file's bytes, refusing a missing file or one over ``limit`` before reading it."""
    path = Path(path)
    try:
        size = path.stat().st_size
    except OSError as exc:
        raise InputError(path, f"cannot read ({exc.strerror})") from None
    if size > limit:
        raise InputError(path, f"{size} bytes is over the {limit >> 20} MB limit for {kind} files")
    return path.read_bytes()


def write_bytes_atomic(path: str | Path, data: bytes) -> Path:
    """Write via a temporary file renamed into place: the whole file or nothing."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def sha256_of(path: str | Path) -> str:
    """The file's sha256, read in 1 MB blocks (house sources, checkpoints, token files)."""
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()
