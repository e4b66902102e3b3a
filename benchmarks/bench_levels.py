"""Each stage-2 level against subdivision on held-out patches, at several sample sizes, with a
95 % bootstrap interval of the margin over whole houses: how far a level's figure (the model
cards' are on 256 patches) can be trusted.

    python benchmarks/bench_levels.py [--data out/pretrained/dataset.zarr] [--upsamplers pretrained]
                                      [--patches 256,4096] [--reps 1000] [--decision half,iou] [--turns]
                                      [--chunks 80]

The held-out houses are those whose sources the run never trained on (its recorded split:
for the shipped levels the store's last 100 houses); each level samples as it ships (its
card's DDIM steps and eta) on patches spread evenly over them, as ``flows/pretrained.py``
chooses them. ``--decision`` measures the same samples read by other decisions
(voxels/decision.py) on the same patches, side by side. ``--turns`` also measures each level
averaged over the eight quarter turns and mirrors about the vertical axis (a test-time
ensemble at 8x the cost): how far the network is from equivariant already. ``--chunks N``
also details N whole held-out 6 m chunks per level as a grid is detailed (unfolded into
overlapping patches and folded back), for each overlap and fusion, in pooled IoU with the true
fine chunk: what the fold adds (level 1's patch is its whole chunk, so it has none).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np
import torch

from archcomplete.models.diffusion import subdivide
from archcomplete.pretrained import upsampler_folders
from archcomplete.train.augment import turn
from archcomplete.train.data import StorePatchPairs
from archcomplete.train.inference import load_upsampler
from archcomplete.train.split import positions_of, run_split, unseen_rows
from archcomplete.upsample.evaluate import heldout_margin
from archcomplete.upsample.hierarchy import OVERLAPS
from archcomplete.upsample.level import FUSIONS, upsample_level
from archcomplete.voxels.iou import voxel_iou


def turned_back(grid: torch.Tensor, quarter_turns: int, mirror: bool) -> torch.Tensor:
    """The inverse of ``train.augment.turn``."""
    grid = torch.rot90(grid, -quarter_turns, dims=(-2, -1)) if quarter_turns % 4 else grid
    return grid.flip(-1) if mirror else grid


class OverTurns:
    """A level run whose denoiser is averaged over the eight turns and mirrors of its inputs,
    each output turned back; everything else is the run's."""

    VIEWS = [(q, m) for m in (False, True) for q in range(4)]

    def __init__(self, run):
        self.run = run

    def __getattr__(self, name: str):
        return getattr(self.run, name)

    def denoiser(self):
        plain = self.run.denoiser()

        def averaged(x_t, cond, t):
            return sum(turned_back(plain(turn(x_t, q, m), turn(cond, q, m), t).float(), q, m)
                       for q, m in self.VIEWS) / len(self.VIEWS)
        return averaged


def fold_rows(run, store: str, houses: list[int], chunks: int) -> list[dict]:
    """Pooled IoU of ``chunks`` whole held-out chunks (evenly over the houses) detailed by the
    level with each overlap and fusion, beside subdivision's."""
    pairs = StorePatchPairs(store, run.level, houses, validate=False)
    items = np.linspace(0, len(pairs) - 1, min(chunks, len(pairs))).round().astype(int).tolist()
    coarse, fine = (t.bool().reshape(len(items), *t.shape[-3:]) for t in pairs.many(items))
    rows = [{"fold": "subdivision", "iou": voxel_iou(subdivide(coarse).numpy(), fine.numpy()), "s": 0.0}]
    for overlap, share in OVERLAPS.items():
        for fusion in FUSIONS:
            t0 = time.perf_counter()
            out = np.stack([upsample_level(c, run.denoiser(), run.patch, run.schedule, run.default_sampler(), fusion,
                                           seed=i, overlap=run.patch // share)[0] for i, c in enumerate(coarse.numpy())])
            rows.append({"fold": f"{overlap} {fusion}", "iou": voxel_iou(out, fine.numpy()),
                         "s": time.perf_counter() - t0})
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/pretrained/dataset.zarr")
    ap.add_argument("--upsamplers", default="pretrained", help="level runs (comma-separated), or pretrained")
    ap.add_argument("--patches", default="256,4096", help="sample sizes (comma-separated)")
    ap.add_argument("--reps", type=int, default=1000, help="bootstrap resamples of the houses")
    ap.add_argument("--decision", default="", help="decisions to measure, half and/or iou (comma-separated; default: "
                                                   "as each level ships)")
    ap.add_argument("--turns", action="store_true", help="also each level averaged over the 8 turns and mirrors")
    ap.add_argument("--chunks", type=int, default=0, help="also this many whole held-out chunks per level, folded "
                                                          "with each overlap and fusion")
    a = ap.parse_args()
    sizes = [int(n) for n in a.patches.split(",")]
    print(f"held-out patches of {a.data}; margin = model IoU - subdivision IoU, 95 % interval over houses")
    print(f"{'level':<7}{'sampler':<16}{'patches':>8}{'houses':>8}{'model':>9}{'subdiv':>9}{'margin':>9}"
          f"{'interval':>20}")
    for folder in upsampler_folders(a.upsamplers):
        run = load_upsampler(folder)
        split = run_split(folder, f"upsampler{run.level}")
        if split is None:
            raise SystemExit(f"{folder}: its checkpoint records no split, so its held-out houses are unknown")
        held = positions_of(a.data, unseen_rows(a.data, [split]))
        shipped = run.default_sampler()
        decisions = a.decision.split(",") if a.decision else [shipped.decision]
        for turned in (False, True) if a.turns else (False,):
            for sampler in (dataclasses.replace(shipped, decision=d) for d in decisions):
                for n in sizes:
                    r = heldout_margin(OverTurns(run) if turned else run, a.data, held, sampler, limit=n, reps=a.reps)
                    lo, hi = r["margin_interval"]
                    name = r["sampler"] + ("-turns8" if turned else "")
                    print(f"{run.level:<7}{name:<16}{r['patches']:>8}{r['houses']:>8}{r['model_iou']:>9.4f}"
                          f"{r['subdivision_iou']:>9.4f}{r['margin']:>+9.4f}{f'[{lo:+.4f}, {hi:+.4f}]':>20}",
                          flush=True)
        if a.chunks and run.patch < run.train.chunk_size:
            for row in fold_rows(run, a.data, held, a.chunks):
                print(f"{run.level:<7}{row['fold']:<24}{a.chunks:>8} chunks  IoU {row['iou']:.4f}  ({row['s']:.0f} s)",
                      flush=True)


if __name__ == "__main__":
    main()
