"""Checkpoints: written atomically (temporary file, then rename), read with
``weights_only=True`` and checked against the model kind and shape they claim."""

from __future__ import annotations

import pickle
import re
import zipfile
from pathlib import Path

import torch

from archcomplete.errors import InputError, a_or_an
from archcomplete.files import replacing

FORMAT = "archcomplete.checkpoint/1"


def save_checkpoint(path: str | Path, state: dict) -> Path:
    path = Path(path)
    # through a Python file, so a full disk surfaces as OSError(ENOSPC) (torch's own writer
    # reports it as an opaque RuntimeError); only a whole new checkpoint replaces the last good one
    with replacing(path) as tmp, open(tmp, "wb") as fh:
        torch.save({"format": FORMAT, **state}, fh)
    return path


def why_it_does_not_fit(exc: BaseException, limit: int = 160) -> str:
    """A refusal of ``load_state_dict`` (or of a model's settings) in one line. torch's own
    first line only names the model ("Error(s) in loading state_dict for VQGAN:"), so this is
    its first mismatch, and how many more it lists."""
    if isinstance(exc, KeyError) and exc.args:     # a setting or part the checkpoint lacks
        return f"it has no {exc.args[0]!r}"
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    if len(lines) > 1 and lines[0].startswith("Error(s) in loading state_dict"):
        more = f" (and {len(lines) - 2} more)" if len(lines) > 2 else ""
        return _cut(lines[1].rstrip(". "), limit) + more
    return _first_line(exc, limit)


def existing_checkpoint(path: str | Path) -> Path:
    """``path``, refused in one line when no checkpoint file is there."""
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "no such checkpoint")
    return path


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict:
    """The checkpoint's state; refuses a corrupt file or one of another model kind."""
    path = existing_checkpoint(path)
    if not zipfile.is_zipfile(path):      # torch.save writes a zip: one without its directory is cut short
        raise InputError(path, "not a readable checkpoint (not a torch zip archive, or truncated)")
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        raise InputError(path, _unpickling_reason(exc)) from None
    except Exception as exc:
        raise InputError(path, f"not a readable checkpoint ({exc.__class__.__name__}: {_first_line(exc)})") from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(path, "not an archcomplete checkpoint")
    if kind is not None and state.get("kind") != kind:
        found = str(state.get("kind"))
        raise InputError(path, f"{a_or_an(found)} checkpoint, expected {kind}")
    if kind is not None:    # what every reader of a run takes from it: a KeyError's traceback without
        missing = [key for key, type_ in _PARTS.items() if not isinstance(state.get(key), type_)]
        if missing:
            raise InputError(path, f"an incomplete {kind} checkpoint (no {', '.join(missing)}); it was not written "
                                   "whole by archcomplete")
    return state


_PARTS = {"step": int, "config": dict, "modules": dict, "metadata": dict}   # in every run's and shipped checkpoint


def _first_line(exc: BaseException, limit: int = 160) -> str:
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc)).strip()
    return _cut(text.splitlines()[0] if text else exc.__class__.__name__, limit)


def _cut(line: str, limit: int) -> str:
    return line if len(line) <= limit else line[:limit - 3] + "..."


def _unpickling_reason(exc: Exception) -> str:
    """torch's weights-only refusal in one line: a pickled object it would not rebuild, or bytes
    that are not a pickle at all (its own message is a page of advice to load unsafely)."""
    text = re.sub(r"\x1b\[[0-9;]*m", "", str(exc))
    global_ = re.search(r"Unsupported global: GLOBAL ([\w.]+)", text)
    if global_:
        return (f"holds a pickled object ({global_.group(1)}), not only weights; refused: checkpoints are read "
                f"with weights_only=True")
    detail = re.search(r"WeightsUnpickler error:\s*(.+)", text)
    return f"not a readable checkpoint ({detail.group(1).strip()[:120] if detail else 'not a torch checkpoint'})"
