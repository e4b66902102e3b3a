"""Each stage-2 level against subdivision on held-out patches, at several sample sizes, with a
95 % bootstrap interval of the margin over whole houses: how far a level's figure (the model
cards' are on 256 patches) can be trusted.

    python benchmarks/bench_levels.py [--data out/pretrained/dataset.zarr] [--upsamplers pretrained]
                                      [--patches 256,4096] [--reps 1000] [--decision half,iou]

The held-out houses are those whose sources the run never trained on (its recorded split:
for the shipped levels the store's last 100 houses); each level samples as it ships (its
card's DDIM steps and eta) on patches spread evenly over them, as ``flows/pretrained.py``
chooses them. ``--decision`` measures the same samples read by other decisions
(voxels/decision.py) on the same patches, side by side.
"""

from __future__ import annotations

import argparse
import dataclasses

from archcomplete.pretrained import upsampler_folders
from archcomplete.train.inference import load_upsampler
from archcomplete.train.split import positions_of, run_split, unseen_rows
from archcomplete.upsample.evaluate import heldout_margin


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/pretrained/dataset.zarr")
    ap.add_argument("--upsamplers", default="pretrained", help="level runs (comma-separated), or pretrained")
    ap.add_argument("--patches", default="256,4096", help="sample sizes (comma-separated)")
    ap.add_argument("--reps", type=int, default=1000, help="bootstrap resamples of the houses")
    ap.add_argument("--decision", default="", help="decisions to measure, half and/or iou (comma-separated; default: "
                                                   "as each level ships)")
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
        for sampler in (dataclasses.replace(shipped, decision=d) for d in decisions):
            for n in sizes:
                r = heldout_margin(run, a.data, held, sampler, limit=n, reps=a.reps)
                lo, hi = r["margin_interval"]
                print(f"{run.level:<7}{r['sampler']:<16}{r['patches']:>8}{r['houses']:>8}{r['model_iou']:>9.4f}"
                      f"{r['subdivision_iou']:>9.4f}{r['margin']:>+9.4f}{f'[{lo:+.4f}, {hi:+.4f}]':>20}", flush=True)


if __name__ == "__main__":
    main()
