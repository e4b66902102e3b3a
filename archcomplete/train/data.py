"""Training data from the dataset store, as torch Datasets.

Arrays are opened lazily in the process that reads them and dropped when pickled, so the
datasets work in ``spawn`` DataLoader workers (Zarr's async loop and ``fork`` deadlock:
DESIGN.md §4). Only valid house samples are served; a store that fails validation is
refused before any training starts. A store is a local path or an fsspec URL; a dataset
keeps it as text (what pickles to a worker) and opens it there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from archcomplete.errors import InputError, OptionError
from archcomplete.store.zarr_store import decoding


def checked_store(path: str | Path, sample: int = 64) -> Path | str:
    """The store's path (a URL stays a URL), or a one-line error naming what is wrong with it."""
    from archcomplete.store.location import is_url, store_text
    from archcomplete.store.validate import validate_store

    problems = validate_store(path, sample=sample)
    if problems:
        raise InputError(path, f"fails validation: {problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
    return store_text(path) if is_url(path) else Path(path)


def _open_group(path: str):
    from archcomplete.store.location import Location

    return Location(path).open_group(mode="r")


def valid_houses(store: str | Path, positions: list[int] | None = None, validate: bool = True) -> tuple[str, np.ndarray]:
    """(the store's path, checked unless ``validate`` is off; the house rows of its valid
    houses, or of the given positions among them: a split)."""
    from archcomplete.store.location import store_text
    from archcomplete.store.zarr_store import open_root

    path = store_text(checked_store(store) if validate else store)
    valid = np.nonzero(open_root(path)["house_valid"][:])[0]     # what is not a dataset store is one line
    return path, (valid if positions is None else valid[np.asarray(positions, dtype=np.int64)])


def training_positions(store: str | Path, holdout: int) -> list[int] | None:
    """Positions among the store's valid houses that train when the last ``holdout`` valid
    houses (the evaluation's held-out houses) are kept out, and with them every other
    augmented variant of their sources, so nothing of a held-out house is seen; None for all.
    A source is its content (``split.source_ids``: the file's sha256), so a copy of a held-out
    file under another name is kept out too: evaluation counts it as the same house."""
    from archcomplete.train.split import source_ids

    if not holdout:
        return None
    path, rows = valid_houses(store, validate=False)
    if holdout >= len(rows):
        valid = f"{len(rows)} valid house{'' if len(rows) == 1 else 's'}"
        raise InputError(store, f"--holdout {holdout} leaves no house to train on ({valid})")
    sources = source_ids(path, rows.tolist())
    held = set(sources[len(rows) - holdout:])
    keep = [i for i in range(len(rows) - holdout) if sources[i] not in held]
    if not keep:
        raise InputError(store, f"--holdout {holdout} leaves no house to train on (every source has a held-out variant)")
    return keep


class StoreHouses(Dataset):
    """The valid houses of a store as float tensors (1, 64, 64, 64) in {0, 1}."""

    def __init__(self, store: str | Path, indices: list[int] | None = None, validate: bool = True):
        self.path, rows = valid_houses(store, indices, validate)
        self.indices = [int(i) for i in rows]
        self._houses = None

    def __len__(self) -> int:
        return len(self.indices)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_houses": None}

    def _array(self):
        if self._houses is None:
            self._houses = _open_group(self.path)["houses"]
        return self._houses

    def __getitem__(self, i: int) -> torch.Tensor:
        with decoding(self.path, f"house row {self.indices[i]}"):
            return torch.from_numpy(self._array()[self.indices[i]].astype(np.float32))[None]

    def many(self, items: list[int]) -> torch.Tensor:
        """A batch (B, 1, 64, 64, 64), read in index order."""
        return torch.stack([self[i] for i in items])

    def bounds(self, slab: int = 64) -> np.ndarray:
        """(N, 6) int: each house's tight occupied bounds (``train.box.occupied_bounds``),
        read ``slab`` houses at a time."""
        from archcomplete.train.box import occupied_bounds

        array = self._array()
        out = np.empty((len(self.indices), 6), np.int64)
        for s in range(0, len(self.indices), slab):
            block = self._block(array, s, slab)
            out[s:s + len(block)] = [occupied_bounds(h) for h in block]
        return out

    def occupied(self, slab: int = 64) -> np.ndarray:
        """(64, 64, 64) bool: the voxels any of these houses occupies (read ``slab`` houses at a time)."""
        array = self._array()
        union = np.zeros(array.shape[1:], dtype=bool)
        for s in range(0, len(self.indices), slab):
            union |= self._block(array, s, slab).any(axis=0)
        return union

    def _block(self, array, start: int, slab: int) -> np.ndarray:
        rows = self.indices[start:start + slab]
        with decoding(self.path, f"house rows {rows[0]}..{rows[-1]}"):
            return np.asarray(array.get_orthogonal_selection((rows,)))


class StorePatchPairs(Dataset):
    """(coarse, fine) chunk pairs of one stage-2 level as bool tensors: level 1 serves
    (l8, l16), level 2 (l16, l32), level 3 (l32, l64); only chunks of valid houses, and
    with ``houses`` only the chunks of those valid-house positions (a held-out split)."""

    def __init__(self, store: str | Path, level: int, houses: list[int] | None = None, validate: bool = True):
        from archcomplete.store.layout import CHUNKS_PER_HOUSE

        if level not in (1, 2, 3):
            raise OptionError(f"level must be 1, 2 or 3, got {level}")
        self.path, chosen = valid_houses(store, houses, validate)
        self.coarse_name, self.fine_name = f"l{4 << level}", f"l{8 << level}"
        self.rows = (np.asarray(chosen, np.int64)[:, None] * CHUNKS_PER_HOUSE
                     + np.arange(CHUNKS_PER_HOUSE)).reshape(-1)
        self._arrays = None

    def __len__(self) -> int:
        return len(self.rows)

    def __getstate__(self) -> dict:
        return {**self.__dict__, "_arrays": None}

    def _open(self):
        if self._arrays is None:
            root = _open_group(self.path)
            self._arrays = (root[self.coarse_name], root[self.fine_name])
        return self._arrays

    def __getitem__(self, i: int) -> tuple[torch.Tensor, torch.Tensor]:
        coarse, fine = self._open()
        r = int(self.rows[i])
        with decoding(self.path, f"chunk row {r} of {self.coarse_name}/{self.fine_name}"):
            return torch.from_numpy(coarse[r]), torch.from_numpy(fine[r])

    def many(self, items: list[int]) -> tuple[torch.Tensor, torch.Tensor]:
        """A batch ((B, s, s, s), (B, 2s, 2s, 2s)) of bools."""
        pairs = [self[i] for i in items]
        return torch.stack([c for c, _ in pairs]), torch.stack([f for _, f in pairs])


def crop_pairs(coarse: torch.Tensor, fine: torch.Tensor, patch: int, generators: list[torch.Generator],
               tries: int = 8) -> tuple[torch.Tensor, torch.Tensor]:
    """Crops (B, p, p, p) / (B, 2p, 2p, 2p) of chunk pairs at the same place, one generator per
    sample: the first of ``tries`` uniform positions whose coarse crop holds mass (a crop of
    air teaches nothing: its loss mask is empty), else the last tried."""
    size = coarse.shape[-1]
    if patch >= size:
        return coarse, fine
    cs, fs = [], []
    for c, f, g in zip(coarse, fine, generators):
        for _ in range(tries):
            z, y, x = torch.randint(0, size - patch + 1, (3,), generator=g).tolist()
            crop = c[z:z + patch, y:y + patch, x:x + patch]
            if crop.any():
                break
        cs.append(crop)
        fs.append(f[2 * z:2 * (z + patch), 2 * y:2 * (y + patch), 2 * x:2 * (x + patch)])
    return torch.stack(cs), torch.stack(fs)
