"""Token files: a design's 512 VQGAN codebook ids in (z, y, x) raster order, as ``.npy``
(int16), what ``archcomplete encode`` and the applications write beside each design."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, first_line
from archcomplete.files import replacing

TOKENS = 512   # an 8^3 latent


def tokens_path(path: str | Path) -> Path:
    """The file ``write_tokens(path, ...)`` writes: as ``np.save`` does, ``.npy`` is appended to
    a name without it."""
    path = Path(path)
    return path if path.suffix == ".npy" else path.with_name(path.name + ".npy")


def write_tokens(path: str | Path, ids) -> Path:
    """The ids as int16 ``.npy``, written whole or not at all, at ``tokens_path(path)``.
    Returns the path written."""
    path = tokens_path(path)
    with replacing(path, suffix=".tmp.npy") as tmp:   # np.save appends .npy to a name without it
        np.save(tmp, np.asarray(ids).astype(np.int16))
    return path


def read_tokens(path: str | Path, codebook_size: int) -> np.ndarray:
    """The 512 ids of a token file, refusing anything else (not an .npy, an npz archive, not
    integers, another shape, ids outside the codebook) in one line."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
    except FileNotFoundError:
        raise InputError(path, "no such file") from None
    except OSError as exc:
        raise InputError(path, f"cannot be read ({exc.strerror or exc.__class__.__name__})") from None
    if magic[:2] == b"PK":
        raise InputError(path, "an npz archive, not a token file: decode takes the .npy of 512 ids that encode "
                               "and the applications write")
    if magic != b"\x93NUMPY":
        raise InputError(path, "not a .npy file (no NumPy header)")
    shape, dtype = _header(path)   # before any data is read: a 10 GB .npy was read whole (53 s, 10 GB) to be refused
    if dtype.hasobject or not np.issubdtype(dtype, np.integer):
        raise InputError(path, f"holds {dtype} values; token ids are integers")
    if shape != (TOKENS,):
        raise InputError(path, f"expected {TOKENS} ids, got shape {shape}")
    try:
        ids = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(path, f"not a readable .npy ({exc.__class__.__name__}: {first_line(exc)})") from None
    if ids.min() < 0 or ids.max() >= codebook_size:
        raise InputError(path, f"ids range {int(ids.min())}..{int(ids.max())}; the codebook holds "
                               f"0..{codebook_size - 1}")
    return ids


def _header(path: Path) -> tuple[tuple, np.dtype]:
    """The shape and dtype a .npy's header declares, read without its data."""
    from numpy.lib import format as npy

    try:
        with open(path, "rb") as f:
            version = npy.read_magic(f)
            read = npy.read_array_header_1_0 if version == (1, 0) else npy.read_array_header_2_0
            shape, _, dtype = read(f)
    except Exception as exc:
        raise InputError(path, f"not a readable .npy header ({exc.__class__.__name__}: {first_line(exc)})") from None
    return tuple(shape), dtype
