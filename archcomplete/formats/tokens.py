"""Token files: a design's 512 VQGAN codebook ids in (z, y, x) raster order, as ``.npy``
(int16), what ``archcomplete encode`` and the applications write beside each design."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.files import replacing

TOKENS = 512   # an 8^3 latent


def write_tokens(path: str | Path, ids) -> Path:
    """The ids as int16 ``.npy``, written whole or not at all; as ``np.save`` does, ``.npy`` is
    appended to a name without it. Returns the path written."""
    path = Path(path)
    if path.suffix != ".npy":
        path = path.with_name(path.name + ".npy")
    with replacing(path, suffix=".tmp.npy") as tmp:   # np.save appends .npy to a name without it
        np.save(tmp, np.asarray(ids).astype(np.int16))
    return path


def read_tokens(path: str | Path, codebook_size: int) -> np.ndarray:
    """The 512 ids of a token file, refusing anything else (shape, range, not an .npy)."""
    try:
        ids = np.load(path, allow_pickle=False)
    except Exception as exc:
        raise InputError(path, f"not a readable .npy ({exc})") from None
    if ids.shape != (TOKENS,) or ids.min() < 0 or ids.max() >= codebook_size:
        raise InputError(path, f"expected {TOKENS} ids below {codebook_size}, got shape {ids.shape}")
    return ids
