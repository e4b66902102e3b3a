"""Turning trained runs into the package's shipped weights: a weights-only checkpoint per model
and its model card.

A shipped checkpoint keeps what inference and fine-tuning need (kind, config, metadata, the
networks' weights, step, precision) and drops the optimiser state, schedulers and RNG. A
stage-2 level ships its EMA network only (what sampling uses; fine-tuning starts its network
from it). Weights of convolutions and linear layers are stored in bf16: inference and training
under bf16 autocast round exactly those weights to bf16 at every use, so for them nothing is
lost, and the package stays within its 40 MB; norms, biases and the codebook stay fp32 (the
codebook's distances are computed in fp32).
"""

from __future__ import annotations

import json
import platform
from pathlib import Path

import torch

from archcomplete.files import sha256_of, write_text_atomic
from archcomplete.train.checkpoint import load_checkpoint, save_checkpoint

SHIPPED_MODULES = {"vqgan": ("vqgan",), "transformer": ("gpt",), "upsampler": ("ema",)}
CHECKPOINT = "checkpoint.pt"


def _bf16_keys(module_state: dict) -> set[str]:
    """The weights autocast lowers: 2D+ ``weight`` tensors of convolutions and linear layers
    (norm weights are 1D; embeddings and the codebook are named ``...embedding``/``codebook``/
    ``tok``/``pos`` and stay fp32)."""
    keep_fp32 = ("codebook", "tok.", "pos.")
    return {k for k, v in module_state.items()
            if k.endswith("weight") and v.dim() >= 2 and v.is_floating_point() and not any(s in k for s in keep_fp32)}


def shipped_state(state: dict, vqgan_ref: str | None = None, sampler: tuple | None = None) -> dict:
    """The weights-only state of a full run checkpoint; a level's default ``sampler`` (DDIM
    steps, eta and, if given, decision) set to the one its held-out sweep chose."""
    kind = state["kind"]
    modules = {}
    for name in SHIPPED_MODULES[kind]:
        weights = state["modules"][name]
        low = _bf16_keys(weights)
        modules[name] = {k: (v.to(torch.bfloat16) if k in low else v) for k, v in weights.items()}
    metadata = dict(state.get("metadata") or {})
    if vqgan_ref is not None:
        metadata["vqgan_run"] = vqgan_ref   # a shipped transformer names the shipped VQGAN
    config = state["config"]
    if sampler is not None:
        chosen: dict[str, object] = {"sample_steps": int(sampler[0]), "sample_eta": float(sampler[1])}
        if len(sampler) > 2:
            chosen["sample_decision"] = str(sampler[2])
        config = {**config, "ddpm": {**config["ddpm"], **chosen}}
    return {"kind": kind, "step": state["step"], "config": config, "metadata": metadata,
            "precision": state.get("precision"), "init_from": state.get("init_from"), "modules": modules,
            "weights_only": True}


def export_run(run: str | Path, folder: str | Path, card: dict, vqgan_ref: str | None = None,
               sampler: tuple | None = None) -> Path:
    """Write ``folder/checkpoint.pt`` (weights only) and ``card.json`` / ``card.md`` from a run."""
    folder = Path(folder)
    state = load_checkpoint(Path(run) / CHECKPOINT)
    path = save_checkpoint(folder / CHECKPOINT, {k: v for k, v in shipped_state(state, vqgan_ref, sampler).items()
                                                 if k != "format"})
    full = {"model": card.get("model"), "kind": state["kind"], "steps": state["step"],
            "precision": state.get("precision"), "parameters": parameter_count(state),
            **({"precisions": state["precisions"]} if len(state.get("precisions") or []) > 1 else {}),
            "sha256": sha256_of(path), "bytes": path.stat().st_size,
            "source_run": str(Path(run).resolve()), "source_sha256": sha256_of(Path(run) / CHECKPOINT),
            "machine": machine(), **card}
    # each whole or as it was: a card cut short by an interrupt failed every reader of the shipped runs
    write_text_atomic(folder / "card.json", json.dumps(full, indent=1, default=str) + "\n")
    write_text_atomic(folder / "card.md", card_markdown(full))
    return path


def parameter_count(state: dict) -> int:
    name = SHIPPED_MODULES[state["kind"]][0]
    return int(sum(v.numel() for k, v in state["modules"][name].items() if v.is_floating_point()
                   and not k.endswith(("usage", "steps"))))


def machine() -> dict:
    import os

    caps = [c for c, ok in (("amx", getattr(torch.cpu, "_is_amx_tile_supported", lambda: False)()),
                            ("avx512_bf16", getattr(torch.cpu, "_is_avx512_bf16_supported", lambda: False)())) if ok]
    return {"cpu": platform.processor() or platform.machine(), "cores": os.cpu_count(), "bf16": caps,
            "torch": torch.__version__, "python": platform.python_version()}


def card_markdown(card: dict) -> str:
    """The card as a page a person reads: what it is, how it was made, how well it does."""
    lines = [f"# {card.get('model')}: shipped {card.get('kind')} weights", ""]
    for key in ("description", "reproduce"):
        if card.get(key):
            lines += [str(card[key]), ""]
    lines += ["| | |", "|---|---|"]
    for key in ("preset", "steps", "parameters", "precision", "precisions", "seed", "wall_s", "data", "training_houses",
                "heldout", "machine", "sha256", "bytes"):
        if key in card:
            value = card[key]
            lines.append(f"| {key} | {json.dumps(value, default=str) if isinstance(value, (dict, list)) else value} |")
    figures = card.get("figures") or {}
    if figures:
        lines += ["", "## Held-out figures", "", "| measure | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in figures.items()]
    if card.get("notes"):
        lines += ["", "## Notes", "", *[f"- {n}" for n in card["notes"]]]
    return "\n".join(lines) + "\n"
