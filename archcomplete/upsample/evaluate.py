"""Held-out quality of a stage-2 level: the trained model against nearest-neighbour
subdivision (the level's input, subdivided: what the model starts from and must prune),
in IoU with the true fine patch, on chunk pairs of houses the run never saw."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from archcomplete.models.diffusion import EMPTY, Sampler, keep_one_child, subdivide
from archcomplete.upsample.level import denoise_batch
from archcomplete.voxels.decision import decided_state


def sample_states(run, coarse: torch.Tensor, sampler: Sampler, seed: int = 0, batch: int = 8,
                  device: str | torch.device = "cpu") -> torch.Tensor:
    """The final sampling states (B, 2s, 2s, 2s), -1 outside the subdivided input, of
    independent coarse bool patches (B, s, s, s): mass where > 0."""
    mask = subdivide(coarse.bool())
    gen = torch.Generator().manual_seed(seed)
    x = torch.where(mask, torch.randn(mask.shape, generator=gen), torch.full(mask.shape, EMPTY))
    ts = sampler.timesteps(run.schedule)
    denoiser = run.denoiser()
    for i, t in enumerate(ts):
        noise = torch.randn(mask.shape, generator=gen) if sampler.stochastic() else None
        for s in range(0, len(x), batch):
            sl = slice(s, s + batch)
            eps = denoise_batch(denoiser, x[sl], mask[sl], t, batch, device)
            step = sampler.step(x[sl], eps, i, ts, run.schedule, None if noise is None else noise[sl])
            x[sl] = torch.where(mask[sl], step, torch.full_like(step, EMPTY))
    return x


def sample_patches(run, coarse: torch.Tensor, sampler: Sampler, seed: int = 0, batch: int = 8,
                   device: str | torch.device = "cpu", keep_child: bool = True) -> torch.Tensor:
    """Fine bool patches (B, 2s, 2s, 2s) for independent coarse bool patches (B, s, s, s), as
    ``upsample_level`` makes them (``keep_child``: see ``diffusion.keep_one_child``)."""
    mask = subdivide(coarse.bool())
    state = decided_state(sample_states(run, coarse, sampler, seed, batch, device), mask, sampler.decision)
    return keep_one_child(state, coarse) if keep_child else (state > 0) & mask


def heldout_counts(run, store: str | Path, houses: list[int], sampler: Sampler, limit: int = 256, seed: int = 0,
                   batch: int = 8, states: dict | None = None) -> dict:
    """Per held-out patch (up to ``limit`` chunk pairs of the given valid-house positions, chosen
    evenly over them): its house position and the voxel counts of intersection and union with
    the true fine patch, of the model's samples (``model``: keep-one-child, as ``upsample_level``
    makes them; ``plain``: the bare threshold) and of plain subdivision. ``states`` keeps the
    final states between calls on the same run and patches (a sweep): samplers that differ only
    in their decision sample once."""
    from archcomplete.store.layout import CHUNKS_PER_HOUSE
    from archcomplete.train.data import StorePatchPairs, crop_pairs

    data = StorePatchPairs(store, run.level, houses, validate=False)
    items = np.linspace(0, len(data) - 1, min(limit, len(data))).round().astype(int).tolist()
    coarse, fine = data.many(items)
    # a run on patches smaller than the chunk is measured on such patches (fixed crops with mass)
    coarse, fine = crop_pairs(coarse, fine, run.patch, [torch.Generator().manual_seed(seed * 1_000_033 + i)
                                                         for i in items])
    key = dataclasses.replace(sampler, decision="half")
    state = states.get(key) if states is not None else None
    if state is None:
        state = sample_states(run, coarse, sampler, seed=seed, batch=batch)
        if states is not None:
            states[key] = state
    base = subdivide(coarse)
    state = decided_state(state, base.bool(), sampler.decision)
    truth = fine.bool()
    out = {"house": np.asarray([houses[i // CHUNKS_PER_HOUSE] for i in items])}
    for name, grid in (("model", keep_one_child(state, coarse)), ("plain", (state > 0) & base), ("subdivision", base)):
        dims = tuple(range(1, grid.dim()))
        out[f"{name}_inter"] = (grid & truth).sum(dim=dims).numpy()
        out[f"{name}_union"] = (grid | truth).sum(dim=dims).numpy()
    return out


def pooled_iou(counts: dict, name: str, rows: np.ndarray | None = None) -> float:
    """IoU pooled over patches (every voxel of every patch counts once) from ``heldout_counts``;
    ``rows`` picks patches (repeats count again); 1 when the union is empty."""
    inter, union = counts[f"{name}_inter"], counts[f"{name}_union"]
    if rows is not None:
        inter, union = inter[rows], union[rows]
    total = int(union.sum())
    return float(int(inter.sum()) / total) if total else 1.0


def margin_interval(counts: dict, reps: int = 1000, level: float = 0.95, seed: int = 0) -> tuple[float, float]:
    """A bootstrap interval of the model's pooled IoU minus subdivision's, resampling whole
    houses (patches of one house are not independent): how far a figure on these patches can
    be trusted."""
    rng = np.random.default_rng(seed)
    houses = np.unique(counts["house"])
    by_house = [np.flatnonzero(counts["house"] == h) for h in houses]
    margins = []
    for _ in range(reps):
        rows = np.concatenate([by_house[i] for i in rng.integers(0, len(houses), len(houses))])
        margins.append(pooled_iou(counts, "model", rows) - pooled_iou(counts, "subdivision", rows))
    lo, hi = np.quantile(margins, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def heldout_margin(run, store: str | Path, houses: list[int], sampler: Sampler, limit: int = 4096, reps: int = 1000,
                   seed: int = 0) -> dict:
    """The model's pooled IoU, subdivision's and the 95 % interval over houses of the margin
    between them, on up to ``limit`` held-out patches: a level's figure with its uncertainty."""
    counts = heldout_counts(run, store, houses, sampler, limit, seed)
    model, sub = pooled_iou(counts, "model"), pooled_iou(counts, "subdivision")
    lo, hi = margin_interval(counts, reps=reps, seed=seed)
    return {"sampler": sampler_label(sampler), "patches": len(counts["house"]),
            "houses": len(set(counts["house"].tolist())), "model_iou": model, "subdivision_iou": sub,
            "margin": model - sub, "margin_interval": [lo, hi]}


def sampler_label(sampler: Sampler) -> str:
    """How the held-out rows name a sampler: ``ddim-10``, ``ddim-10-eta1``, ``ddim-1-iou``."""
    return (f"{sampler.kind}-{sampler.steps}" + (f"-eta{sampler.eta:g}" if sampler.eta else "")
            + ("-iou" if sampler.decision == "iou" else ""))


def heldout_iou(run, store: str | Path, houses: list[int], sampler: Sampler, limit: int = 256, seed: int = 0,
                batch: int = 8, states: dict | None = None) -> dict:
    """IoU of the model's samples and of plain subdivision on up to ``limit`` chunk pairs of
    the given valid-house positions (chosen evenly over them), pooled over the patches."""
    counts = heldout_counts(run, store, houses, sampler, limit, seed, batch, states)
    # the plain threshold of the same samples beside the shipped keep-one-child rule, so the
    # rule's gain is measured
    return {"level": run.level, "patches": len(counts["house"]),
            "model_iou": pooled_iou(counts, "model"), "model_iou_plain": pooled_iou(counts, "plain"),
            "subdivision_iou": pooled_iou(counts, "subdivision"),
            "sampler": sampler_label(sampler)}


def sampler_sweep(run, store: str | Path, houses: list[int], samplers: list[Sampler], limit: int = 256,
                  seed: int = 0) -> tuple[Sampler, list[dict]]:
    """Held-out IoU of each sampler on the same patches; the best (ties: the fewest steps) and
    every row. What a level ships with is measured this way, never assumed (DESIGN.md §5)."""
    states: dict = {}   # one sampling for the decisions of the same walk
    rows = [heldout_iou(run, store, houses, s, limit=limit, seed=seed, states=states) for s in samplers]
    best = max(range(len(samplers)), key=lambda i: (round(rows[i]["model_iou"], 3), -samplers[i].steps))
    return samplers[best], rows
