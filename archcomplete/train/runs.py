"""What a run folder is named and made into downstream: its checkpoint's digest (the name cache
keys and stamps use) and the tokens a VQGAN run encodes a store to (the transformer's data).
The models themselves load through ``train.inference``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from archcomplete.files import replacing, sha256_of
from archcomplete.train.checkpoint import existing_checkpoint
from archcomplete.train.engine import CHECKPOINT
from archcomplete.train.inference import load_upsampler as load_upsampler  # re-exported: tests/test_pretrained.py
from archcomplete.train.inference import load_vqgan


def checkpoint_digest(run: str | Path) -> str:
    """The sha256 of the run's checkpoint: what downstream stamps and cache keys name it by."""
    return sha256_of(existing_checkpoint(Path(run) / CHECKPOINT))


def tokens_source(store: str | Path, vqgan_run: str | Path) -> str:
    """What a token file was made from (the store, its content's fingerprint, and the VQGAN
    checkpoint's sha256): the stamp the transformer recipe compares before reusing cached
    tokens, so a store rebuilt in the same place is encoded again."""
    from archcomplete.store.location import store_place
    from archcomplete.store.zarr_store import store_fingerprint

    return f"{store_place(store)} {store_fingerprint(store)} {checkpoint_digest(vqgan_run)}"


@torch.no_grad()
def encode_store(vqgan_run: str | Path, store: str | Path, out: str | Path, batch: int = 8) -> Path:
    """Tokens (N, 512) int16 of the store's valid houses, written atomically to ``out``."""
    from archcomplete.train.data import StoreHouses

    model = load_vqgan(vqgan_run)
    data = StoreHouses(store)
    tokens = np.empty((len(data), 512), np.int16)
    for s in range(0, len(data), batch):
        items = list(range(s, min(len(data), s + batch)))
        tokens[s:s + len(items)] = model.encode(data.many(items)).numpy()
    out = Path(out)
    with replacing(out, suffix=".tmp.npy") as tmp:   # np.save appends .npy to a name without it
        np.save(tmp, tokens)
    return out
