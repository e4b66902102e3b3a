"""binvox files (Patrick Min's voxeliser; read only): an ASCII header (``#binvox 1``, ``dim``,
``translate``, ``scale``, ``data``) then run-length pairs (value, count) over the voxels with y
running fastest, then z, then x. As binvox-rw does, the result is indexed by binvox's
(x, y, z); we take its z as up and return [z, y, x] like every grid here.

Refused with one line: a wrong header, absurd dimensions, runs that do not add up to the
grid (too few or too many), and files over the size limit.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.files import read_bytes_bounded

MAX_DIM = 1024
MAX_FILE_BYTES = 256 << 20


def read_binvox(path: str | Path) -> np.ndarray:
    path = Path(path)
    data = read_bytes_bounded(path, MAX_FILE_BYTES, "binvox")   # the size is checked before reading
    if not data.startswith(b"#binvox"):
        raise InputError(path, "not a binvox file (no '#binvox' header)")
    dims, pos = None, 0
    for _ in range(16):                              # header lines, up to 'data'
        end = data.find(b"\n", pos)
        if end < 0:
            raise InputError(path, "the header has no 'data' line")
        line = data[pos:end].strip().decode("latin-1")
        pos = end + 1
        if line.startswith("dim"):
            try:
                dims = tuple(int(v) for v in line.split()[1:4])
            except ValueError:
                raise InputError(path, f"bad dimensions {line!r}") from None
        elif line == "data":
            break
    else:
        raise InputError(path, "the header has no 'data' line")
    if dims is None or len(dims) != 3 or not all(1 <= d <= MAX_DIM for d in dims):
        raise InputError(path, f"dimensions {dims} (each must be 1-{MAX_DIM})")
    pairs = np.frombuffer(data[pos:pos + (len(data) - pos) // 2 * 2], np.uint8).reshape(-1, 2)
    total = int(pairs[:, 1].astype(np.int64).sum())
    n = dims[0] * dims[1] * dims[2]
    if total != n:
        raise InputError(path, f"the runs cover {total} voxels, the {dims} grid has {n}")
    flat = np.repeat(pairs[:, 0] > 0, pairs[:, 1])
    xzy = flat.reshape(dims[0], dims[2], dims[1])    # x slowest, then z, then y
    return np.ascontiguousarray(xzy.transpose(1, 2, 0))   # [z, y, x]
