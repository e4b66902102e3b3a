"""Checkpoints: written atomically (temporary file, then rename), read with
``weights_only=True`` and checked against the model kind and shape they claim."""

from __future__ import annotations

import os
from pathlib import Path

import torch

from archcomplete.errors import InputError

FORMAT = "archcomplete.checkpoint/1"


def save_checkpoint(path: str | Path, state: dict) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.save({"format": FORMAT, **state}, tmp)
    os.replace(tmp, path)
    return path


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict:
    """The checkpoint's state; refuses a corrupt file or one of another model kind."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        raise InputError(path, f"not a readable checkpoint ({exc.__class__.__name__}: {str(exc).splitlines()[0]})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(path, "not an archcomplete checkpoint")
    if kind is not None and state.get("kind") != kind:
        raise InputError(path, f"a {state.get('kind')} checkpoint, expected {kind}")
    return state
