"""The models on the real houses in ../shared/realdata that none of the runs given trained on
(a house one saw, as the demo's runs saw them all, is left out and named): VQGAN
reconstruction IoU at 64^3, and the whole-house detail test of stage 2 (64^3 -> 512^3 against
the same house voxelised at 512^3) beside plain subdivision, in voxel IoU, surface F-score at
tau = 2 fine voxels and the share of isolated voxels (archcomplete/evaluate/realdata.py).

    python benchmarks/bench_realdata.py [--vqgan pretrained] [--upsamplers pretrained] [--realdata DIR] [--json OUT]
                                        [--per-level]

``--per-level`` also runs each level on its own, fed the house's true grid at its input size
(``evaluate.realdata.level_rows``): which level, and which prior (the share of children kept),
limits the chained figure.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.evaluate.realdata import evaluate_real_houses, houses_seen_by, level_rows, real_house_grids, summary
from archcomplete.realdata import realdata_folder


def _given_sampler(args):
    """Each level's own sampler, with --steps/--eta/--decision in place of its settings."""
    return lambda run: run.sampler_with(steps=args.steps, eta=args.eta, decision=args.decision)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--vqgan", default="pretrained", help="A VQGAN run, or pretrained ('' to skip).")
    ap.add_argument("--upsamplers", default="pretrained", help="Upsampler runs (levels 1-3), or pretrained ('' to skip).")
    ap.add_argument("--realdata", type=Path, default=None)
    ap.add_argument("--steps", type=int, default=None, help="DDIM steps (default: each run's own).")
    ap.add_argument("--eta", type=float, default=None, help="DDIM eta (default: each run's own).")
    ap.add_argument("--decision", choices=("half", "iou"), default=None,
                    help="How the final state reads as occupancy (default: each run's own).")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path)
    ap.add_argument("--per-level", action="store_true", help="Also each level alone, fed the true coarser grid.")
    args = ap.parse_args()
    try:
        root = realdata_folder(args.realdata)
    except InputError as exc:
        raise SystemExit(f"error: {exc}") from None
    if root is None:
        raise SystemExit("no real data folder: pass --realdata DIR")
    from archcomplete.pretrained import run_folder, upsampler_folders
    from archcomplete.train.split import run_split

    vq = runs = sampler = None
    splits = []
    if args.vqgan:
        from archcomplete.train.inference import load_vqgan

        vq = load_vqgan(args.vqgan)
        splits.append(run_split(run_folder(args.vqgan, "vqgan"), "vqgan"))
    if args.upsamplers:
        from archcomplete.train.inference import load_upsamplers

        runs = load_upsamplers(args.upsamplers)
        splits += [run_split(folder, "upsampler1") for folder in upsampler_folders(args.upsamplers)]
        if args.steps is not None or args.eta is not None or args.decision is not None:
            sampler = _given_sampler(args)
    seen = houses_seen_by(Path(root), splits)   # never-seen houses only: the demo's runs trained on them
    if seen:
        print(f"left out, seen in training by the runs given: {', '.join(seen)}")
    houses = real_house_grids(Path(root), skip=set(seen))
    if not houses:
        raise SystemExit("no real house that the runs never saw is left to measure")
    rows = evaluate_real_houses(houses, vq, runs, sampler, args.seed, say=lambda m: print(m, flush=True))
    print()
    if vq is not None:
        print("VQGAN reconstruction IoU at 64^3: " + ", ".join(f"{r['house']} {r['vqgan_iou']:.3f}" for r in rows))
    if runs is not None:
        print(f"{'house':48s} {'IoU model / subdiv':>19s} {'F@2 model / subdiv':>19s} {'isolated %':>10s}")
        for r in rows:
            m, s = r["model"], r["subdivision"]
            print(f"{r['house']:48s} {m['iou']:8.3f} / {s['iou']:.3f} {m['fscore']:10.3f} / {s['fscore']:.3f}"
                  f" {100 * m['isolated']:9.2f}   levels {r['levels']}")
    print("means:", json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in summary(rows).items()}))
    levels = []
    if args.per_level and runs is not None:
        levels = level_rows(houses, runs, sampler, args.seed)
        print()
        print("each level alone, fed the true coarser grid; fill = share of the input's children that are mass")
        print(f"{'house':48s} {'level':>5s} {'IoU model / subdiv':>19s} {'fill truth / model':>19s}")
        for r in levels:
            print(f"{r['house']:48s} {r['level']:5d} {r['model_iou']:8.3f} / {r['subdivision_iou']:.3f}"
                  f" {r['fill_truth']:10.2f} / {r['fill_model']:.2f}")
        for lv in sorted({r["level"] for r in levels}):
            mine = [r for r in levels if r["level"] == lv]
            print(f"{'mean':48s} {lv:5d} " + " / ".join(f"{np.mean([r[k] for r in mine]):.3f}" for k in
                                                      ("model_iou", "subdivision_iou"))
                  + "   " + " / ".join(f"{np.mean([r[k] for r in mine]):.2f}" for k in ("fill_truth", "fill_model")))
    if args.json:
        args.json.write_text(json.dumps({"rows": rows, "summary": summary(rows), "levels": levels}, indent=1))


if __name__ == "__main__":
    main()
