"""Loading trained models back from their run folders, and encoding a store to tokens."""

from __future__ import annotations

import hashlib
from pathlib import Path

import numpy as np
import torch

from archcomplete.errors import InputError
from archcomplete.models.transformer import GPTShape, MiniGPT
from archcomplete.models.vqgan import VQGAN, VQGANShape
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.engine import CHECKPOINT


def _shape(cls, d: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_vqgan(run: str | Path, device: str | torch.device = "cpu") -> VQGAN:
    state = load_checkpoint(Path(run) / CHECKPOINT, kind="vqgan")
    model = VQGAN(_shape(VQGANShape, state["config"]["vqgan"]["shape"]))
    try:
        model.load_state_dict(state["modules"]["vqgan"])
    except RuntimeError as exc:
        raise InputError(Path(run) / CHECKPOINT, f"weights do not fit the model ({str(exc).splitlines()[0]})") from None
    return model.to(device).eval()


def load_gpt(run: str | Path, device: str | torch.device = "cpu") -> tuple[MiniGPT, dict]:
    """The transformer and its checkpoint metadata (which names its VQGAN run)."""
    state = load_checkpoint(Path(run) / CHECKPOINT, kind="transformer")
    model = MiniGPT(_shape(GPTShape, state["config"]["gpt"]["shape"]))
    model.load_state_dict(state["modules"]["gpt"])
    return model.to(device).eval(), state["metadata"]


def checkpoint_digest(run: str | Path) -> str:
    h = hashlib.sha256()
    with open(Path(run) / CHECKPOINT, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npy")
    np.save(tmp, tokens)
    tmp.replace(out)
    return out
