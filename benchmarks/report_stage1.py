"""Stage-1 report from a tiny run on the procedural store: held-out reconstruction IoU of the
VQGAN (houses whose every augmentation was kept out of training), codebook usage, and
unconditional samples of the transformer as previews.

    python benchmarks/report_stage1.py --out out/report_stage1 [--houses 40 --holdout 6 --steps 1500]
        [--lr-floor 0.05] [--channels 32,32,64,128 --code-dim 64] [--box-margin none] [--gpt-steps 0]

The VQGAN trains in segments (resumed from its checkpoint), so the report also shows the
held-out IoU as training goes on. Everything lands in --out: the store, both runs,
``report.json``, ``report.md`` and the sample previews.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time
from pathlib import Path

import numpy as np
import torch
import zarr

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.train.config import preset
from archcomplete.train.engine import train
from archcomplete.train.inference import load_vqgan
from archcomplete.train.transformer import transformer_recipe
from archcomplete.train.vqgan import vqgan_recipe


def split_by_source(store: Path, holdout: int) -> tuple[list[int], list[int]]:
    """(train, held-out) positions among the store's valid houses; the last ``holdout``
    sources are held out with all their augmentations (a source is its content: copies of a
    file are one source, as the evaluation counts them)."""
    from archcomplete.train.split import source_ids

    root = zarr.open_group(str(store), mode="r")
    valid = np.nonzero(root["house_valid"][:])[0]
    sources = source_ids(store, valid.tolist())
    names = list(dict.fromkeys(sources))
    held = set(names[-holdout:]) if holdout else set()
    train_pos = [i for i, s in enumerate(sources) if s not in held]
    held_pos = [i for i, s in enumerate(sources) if s in held]
    return train_pos, held_pos


@torch.no_grad()
def evaluate(vq_run: Path, store: Path, positions: list[int]) -> dict:
    """Mean IoU over ``positions`` and the codes those houses use."""
    from archcomplete.train.data import StoreHouses

    model = load_vqgan(vq_run)
    data = StoreHouses(store, positions, validate=False)
    ious, codes = [], []
    for s in range(0, len(data), 4):
        x = data.many(list(range(s, min(len(data), s + 4))))
        ids = model.encode(x)
        pred = model.decode(ids) > 0.5
        truth = x > 0.5
        inter = (pred & truth).flatten(1).sum(1).float()
        union = (pred | truth).flatten(1).sum(1).clamp(min=1).float()
        ious += (inter / union).tolist()
        codes.append(ids.flatten())
    codes = torch.cat(codes)
    counts = torch.bincount(codes, minlength=model.shape.codebook_size).float()
    p = counts / counts.sum()
    perplexity = float(torch.exp(-(p[p > 0] * p[p > 0].log()).sum()))
    return {"iou_mean": float(np.mean(ious)), "iou_min": float(np.min(ious)), "codes_used": int((counts > 0).sum()),
            "perplexity": perplexity, "houses": len(ious)}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, default=Path("out/report_stage1"))
    ap.add_argument("--houses", type=int, default=40, help="procedural source houses")
    ap.add_argument("--augment", type=int, default=3, help="variants per house")
    ap.add_argument("--holdout", type=int, default=6, help="source houses kept out of training")
    ap.add_argument("--steps", type=int, default=1500, help="VQGAN steps")
    ap.add_argument("--segment", type=int, default=250, help="evaluate every this many steps")
    ap.add_argument("--lr-floor", type=float, default=None,
                    help="cosine decay of the VQGAN's lr over --steps to lr * this (default: the preset's)")
    ap.add_argument("--channels", default=None, help="VQGAN channels per level, e.g. 32,32,64,128 (default: the preset's)")
    ap.add_argument("--code-dim", type=int, default=None, help="VQGAN code dimension D (default: the preset's)")
    ap.add_argument("--box-margin", default=None, help="training box margin, or 'none' for whole grids (default: the preset's)")
    ap.add_argument("--gpt-steps", type=int, default=400, help="transformer steps (0: no transformer or samples)")
    ap.add_argument("--samples", type=int, default=4)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    store = out / "procedural.zarr"
    t0 = time.perf_counter()
    run_build([], store, args.houses, BuildConfig(augment=args.augment, houses_per_shard=8), workers=args.workers)
    build_s = time.perf_counter() - t0
    train_pos, held_pos = split_by_source(store, args.holdout)
    print(f"store: {len(train_pos)} training and {len(held_pos)} held-out samples ({build_s:.0f} s)", flush=True)

    vq_run = out / "vqgan"
    cfg = preset("vqgan", "tiny").replace(max_steps=args.steps)
    v, shape = cfg.vqgan, cfg.vqgan.shape
    if args.channels:
        shape = dataclasses.replace(shape, channels=tuple(int(c) for c in args.channels.split(",")))
    if args.code_dim:
        shape = dataclasses.replace(shape, code_dim=args.code_dim)
    v = dataclasses.replace(v, shape=shape)
    if args.lr_floor is not None:
        v = dataclasses.replace(v, lr_floor=args.lr_floor)
    if args.box_margin is not None:
        v = dataclasses.replace(v, box_margin=None if args.box_margin == "none" else int(args.box_margin))
    cfg = cfg.replace(vqgan=v)
    curve = []
    t0 = time.perf_counter()
    for stop in range(args.segment, args.steps + 1, args.segment):
        train(vqgan_recipe(str(store), train_pos), cfg, vq_run, resume=True, max_steps=stop, progress=False)
        held, seen = evaluate(vq_run, store, held_pos), evaluate(vq_run, store, train_pos[:len(held_pos)])
        curve.append({"step": stop, "held_out": held, "training": seen, "seconds": time.perf_counter() - t0})
        print(f"step {stop}: held-out IoU {held['iou_mean']:.3f} (min {held['iou_min']:.3f}), training IoU "
              f"{seen['iou_mean']:.3f}, held-out codes {held['codes_used']}, perplexity {held['perplexity']:.1f}",
              flush=True)
    vq_seconds = time.perf_counter() - t0
    usage = evaluate(vq_run, store, train_pos)

    from archcomplete.cli.designs import sample_cmd

    gpt_run, last, gpt_seconds = out / "transformer", {}, 0.0
    if args.gpt_steps:
        gcfg = preset("transformer", "tiny").replace(max_steps=args.gpt_steps)
        t0 = time.perf_counter()
        last = train(transformer_recipe(str(store), str(vq_run), str(gpt_run)), gcfg, gpt_run, resume=True,
                     progress=False)
        gpt_seconds = time.perf_counter() - t0
        sample_cmd(run=gpt_run, n=args.samples, out=out / "samples", top_k=None, seed=0, cleanup_iterations=32)
    report = {"houses": args.houses, "lr_floor": v.lr_floor, "box_margin": v.box_margin,
              "channels": list(shape.channels), "code_dim": shape.code_dim, "augment": args.augment,
              "holdout_sources": args.holdout,
              "training_samples": len(train_pos), "held_out_samples": len(held_pos), "build_seconds": build_s,
              "vqgan_steps": args.steps, "vqgan_seconds": vq_seconds, "curve": curve,
              "codebook_training_set": usage, "transformer_steps": args.gpt_steps, "transformer_seconds": gpt_seconds,
              "transformer_last_loss": last.get("loss"), "threads": torch.get_num_threads()}
    (out / "report.json").write_text(json.dumps(report, indent=1))
    lines = [f"# Stage-1 tiny report ({args.houses} procedural houses x {args.augment}, "
             f"{args.holdout} held out)", "",
             f"VQGAN: tiny preset, channels {list(shape.channels)}, D = {shape.code_dim}, {args.steps} steps, "
             f"training box margin {v.box_margin}, lr floor {v.lr_floor}.", "",
             "| step | held-out IoU | min | training IoU | held-out codes | perplexity | s |", "|---|---|---|---|---|---|---|"]
    for c in curve:
        h = c["held_out"]
        lines.append(f"| {c['step']} | {h['iou_mean']:.3f} | {h['iou_min']:.3f} | {c['training']['iou_mean']:.3f} "
                     f"| {h['codes_used']} | {h['perplexity']:.1f} | {c['seconds']:.0f} |")
    lines += ["", f"Codebook over the training set: {usage['codes_used']} of 512 codes used, perplexity "
              f"{usage['perplexity']:.1f}."]
    if args.gpt_steps:
        lines += [f"Transformer: {args.gpt_steps} steps in {gpt_seconds:.0f} s, last loss "
                  f"{report['transformer_last_loss']:.3f}.", "",
                  *[f"![sample {i}](samples/sample_{i:03d}.png)" for i in range(args.samples)]]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
