"""The pretrained weights that ship with the package: one folder per model (``vqgan``,
``transformer``, ``upsampler1``..``upsampler3``), each a weights-only ``checkpoint.pt`` in the
run format (no optimiser state) and a model card (``card.json``, ``card.md``: data, preset,
steps, wall time, machine, seed, held-out figures). ``make pretrained`` trains and writes them
(``flows/pretrained.py``).

Wherever a run folder is asked for, ``pretrained`` names the shipped model of that kind and
``pretrained:NAME`` one by name (a shipped transformer names its VQGAN ``pretrained:vqgan``).
"""

from __future__ import annotations

import json
from pathlib import Path

from archcomplete.errors import InputError

PRETRAINED = "pretrained"
SHIPPED = Path(__file__).resolve().parent
MODELS = ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")
UPSAMPLERS = ("upsampler1", "upsampler2", "upsampler3")


def is_pretrained(spec) -> bool:
    s = str(spec)
    return s == PRETRAINED or s.startswith(PRETRAINED + ":")


def shipped_run(name: str, root: Path = SHIPPED) -> Path:
    """The folder of the shipped model ``name``; a clear refusal when it is not there."""
    if name not in MODELS:
        raise InputError(f"{PRETRAINED}:{name}", f"no such shipped model; shipped models are {', '.join(MODELS)}")
    folder = root / name
    if not (folder / "checkpoint.pt").is_file():
        raise InputError(folder, "this install ships no pretrained weights for it (make pretrained writes them)")
    return folder


def run_folder(spec: str | Path, model: str) -> Path:
    """The run folder ``spec`` names: ``pretrained`` -> the shipped ``model``,
    ``pretrained:NAME`` -> the shipped NAME, anything else -> that path."""
    s = str(spec)
    if s == PRETRAINED:
        return shipped_run(model)
    if s.startswith(PRETRAINED + ":"):
        return shipped_run(s.split(":", 1)[1])
    return Path(spec)


def run_name(run: str | Path) -> str:
    """How a report names a run: a shipped model's folder as ``pretrained:NAME`` (as a shipped
    transformer names its VQGAN), any other run as given."""
    try:
        folder = Path(run).resolve()
    except (OSError, RuntimeError, ValueError):
        return str(run)
    if folder.parent == SHIPPED and folder.name in MODELS:
        return f"{PRETRAINED}:{folder.name}"
    return str(run)


def upsampler_folders(spec: str) -> list[Path]:
    """The runs of an ``--upsamplers`` list: comma-separated folders, ``pretrained`` (the three
    shipped levels) or ``pretrained:upsamplerN`` entries."""
    out: list[Path] = []
    for item in (x.strip() for x in str(spec).split(",")):
        if item == PRETRAINED:
            out += [shipped_run(name) for name in UPSAMPLERS]
        elif item:
            out.append(run_folder(item, "upsampler1"))
    return out


def card(name: str, root: Path = SHIPPED) -> dict:
    """The model card of a shipped model."""
    return json.loads((shipped_run(name, root) / "card.json").read_text())
