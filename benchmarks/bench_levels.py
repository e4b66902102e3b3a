"""Each stage-2 level against subdivision on held-out patches, at several sample sizes, with a
95 % bootstrap interval of the margin over whole houses: how far a level's figure (the model
cards' are on 256 patches) can be trusted.

    python benchmarks/bench_levels.py [--data out/pretrained/dataset.zarr] [--upsamplers pretrained]
                                      [--patches 256,4096] [--reps 1000]

The held-out houses are those whose sources the run never trained on (its recorded split:
for the shipped levels the store's last 100 houses); each level samples as it ships (its
card's DDIM steps and eta) on patches spread evenly over them, as ``flows/pretrained.py``
chooses them.
"""

from __future__ import annotations

import argparse

from archcomplete.pretrained import upsampler_folders
from archcomplete.train.inference import load_upsampler
from archcomplete.train.split import positions_of, run_split, unseen_rows
from archcomplete.upsample.evaluate import heldout_counts, margin_interval, pooled_iou, sampler_label


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/pretrained/dataset.zarr")
    ap.add_argument("--upsamplers", default="pretrained", help="level runs (comma-separated), or pretrained")
    ap.add_argument("--patches", default="256,4096", help="sample sizes (comma-separated)")
    ap.add_argument("--reps", type=int, default=1000, help="bootstrap resamples of the houses")
    a = ap.parse_args()
    sizes = [int(n) for n in a.patches.split(",")]
    print(f"held-out patches of {a.data}; margin = model IoU - subdivision IoU, 95 % interval over houses")
    print(f"{'level':<7}{'sampler':<14}{'patches':>8}{'houses':>8}{'model':>9}{'subdiv':>9}{'margin':>9}"
          f"{'interval':>20}")
    for folder in upsampler_folders(a.upsamplers):
        run = load_upsampler(folder)
        split = run_split(folder, f"upsampler{run.level}")
        if split is None:
            raise SystemExit(f"{folder}: its checkpoint records no split, so its held-out houses are unknown")
        held = positions_of(a.data, unseen_rows(a.data, [split]))
        sampler = run.default_sampler()
        name = sampler_label(sampler)
        for n in sizes:
            counts = heldout_counts(run, a.data, held, sampler, limit=n)
            model, sub = pooled_iou(counts, "model"), pooled_iou(counts, "subdivision")
            lo, hi = margin_interval(counts, reps=a.reps)
            print(f"{run.level:<7}{name:<14}{len(counts['house']):>8}{len(set(counts['house'].tolist())):>8}"
                  f"{model:>9.4f}{sub:>9.4f}{model - sub:>+9.4f}{f'[{lo:+.4f}, {hi:+.4f}]':>20}", flush=True)


if __name__ == "__main__":
    main()
