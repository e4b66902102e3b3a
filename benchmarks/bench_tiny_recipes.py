"""The tiny presets' long proofs of quality, which the suite checks only in short (their tests
train a third and a half as long): the tiny VQGAN overfits 2 procedural houses within its
300 steps, and a tiny level 1 trained 150 steps on 10 houses beats nearest-neighbour
subdivision on the patches of 2 houses it never saw. Prints each figure beside its floor
and exits 1 when one is below it.

    python benchmarks/bench_tiny_recipes.py [--vqgan-steps 300] [--level1-steps 150]

Measured in fp32 on CPUs without AMX (``--precision auto`` picks fp32 there), ~5 min on 2
cores: VQGAN IoU 0.918 / 0.950 with 173 codes used after 300 steps on an AMD EPYC (0.895 /
0.985 on a Xeon); level 1 0.770 against subdivision's 0.575 after 150 steps on both. In the
tests' lengths (tests/test_vqgan_overfit.py, tests/test_upsampler_quality.py), on the EPYC:
VQGAN 0.557 / 0.666 after 100 steps, level 1 0.726 after 75.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.train.config import preset, upsampler_preset
from archcomplete.train.data import StoreHouses
from archcomplete.train.engine import train
from archcomplete.train.inference import load_upsampler, load_vqgan
from archcomplete.train.upsampler import upsampler_recipe
from archcomplete.train.vqgan import vqgan_recipe
from archcomplete.upsample.evaluate import heldout_iou
from archcomplete.voxels.iou import voxel_iou

VQGAN_FLOOR = 0.87          # every house's reconstruction IoU after the preset's 300 steps
LEVEL1_MARGIN = 0.1         # the model's held-out patch IoU above subdivision's, after 150 steps


def vqgan_overfit(store: Path, run: Path, steps: int) -> tuple[list[float], float]:
    """(reconstruction IoU of houses 0 and 1, codes used) after ``steps`` of the tiny preset."""
    metrics = train(vqgan_recipe(str(store)), preset("vqgan", "tiny").replace(max_steps=steps), run, progress=False)
    grids = StoreHouses(store).many([0, 1])[:, 0].numpy() > 0.5
    rec = load_vqgan(run).reconstruct_grids(grids)
    return [voxel_iou(r, g) for r, g in zip(rec, grids)], metrics["codes_used"]


def level1_heldout(store: Path, run: Path, steps: int) -> dict:
    """``heldout_iou`` on 64 patches of houses 10 and 11 of a level 1 trained on houses 0-9."""
    cfg = upsampler_preset("tiny", 1).replace(max_steps=steps)
    train(upsampler_recipe(str(store), list(range(10))), cfg, run, progress=False)
    model = load_upsampler(run)
    return heldout_iou(model, store, [10, 11], model.default_sampler(), limit=64)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--vqgan-steps", type=int, default=300)
    ap.add_argument("--level1-steps", type=int, default=150)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_tiny_"))
    failed = False
    try:
        t0 = time.perf_counter()
        run_build([], tmp / "ds2.zarr", 2, BuildConfig(houses_per_shard=2), workers=1)
        ious, codes = vqgan_overfit(tmp / "ds2.zarr", tmp / "vq", args.vqgan_steps)
        ok = min(ious) >= VQGAN_FLOOR
        failed |= not ok
        print(f"VQGAN tiny, {args.vqgan_steps} steps on 2 houses: IoU {ious[0]:.3f} / {ious[1]:.3f}, "
              f"{codes:.0f} codes used (floor {VQGAN_FLOOR}: {'ok' if ok else 'BELOW'}), "
              f"{time.perf_counter() - t0:.0f} s", flush=True)
        t0 = time.perf_counter()
        run_build([], tmp / "ds12.zarr", 12, BuildConfig(houses_per_shard=4), workers=1)
        res = level1_heldout(tmp / "ds12.zarr", tmp / "up1", args.level1_steps)
        margin = res["model_iou"] - res["subdivision_iou"]
        ok = margin >= LEVEL1_MARGIN
        failed |= not ok
        print(f"level 1 tiny, {args.level1_steps} steps on 10 houses: held-out IoU {res['model_iou']:.3f} against "
              f"subdivision's {res['subdivision_iou']:.3f} on {res['patches']} patches, {margin:+.3f} "
              f"(floor +{LEVEL1_MARGIN}: {'ok' if ok else 'BELOW'}), {time.perf_counter() - t0:.0f} s", flush=True)
        print(f"({torch.get_num_threads()} torch threads)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
