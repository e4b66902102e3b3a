"""Stage-2 benchmark, measured side by side in one run:

* per level, held-out IoU of the trained tiny model against nearest-neighbour subdivision,
  for a few samplers (the step count shipped must be validated: DESIGN.md §5);
* a real house (AC20-FZK-Haus) at 64^3 taken to 512^3 with the tiny preset: patches
  skipped per level, seconds and peak memory (each run in its own process), and the
  speed-up of skipping empty patches over dense processing at the same step count, with a
  check that both give the same voxels;
* a seam check for both fusions: how often the occupancy flips across patch borders
  against across planes inside patches, within the subdivided input (1.0 = no seams).

    python benchmarks/bench_upsample.py [--upsamplers R1,R2,R3 | --train-steps 300] [--steps 10]
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
HOUSE = REALDATA / "ifc" / "AC20-FZK-Haus.ifc"


def train_levels(out: Path, steps: int, houses: int, holdout: int) -> tuple[Path, list[Path]]:
    from archcomplete.dataset.build import BuildConfig, run_build
    from archcomplete.train.config import upsampler_preset
    from archcomplete.train.engine import train
    from archcomplete.train.upsampler import upsampler_recipe

    store = out / "procedural.zarr"
    if not store.exists():
        run_build([], store, houses, BuildConfig(houses_per_shard=8), workers=2)
    runs = []
    for level in (1, 2, 3):
        t0 = time.perf_counter()
        cfg = upsampler_preset("tiny", level).replace(max_steps=steps)
        run = out / f"upsampler{level}"
        train(upsampler_recipe(str(store), list(range(houses - holdout))), cfg, run, resume=True, progress=False)
        print(f"level {level}: trained {steps} steps in {time.perf_counter() - t0:.0f} s", flush=True)
        runs.append(run)
    return store, runs


def seam_ratio(occ: np.ndarray, mask: np.ndarray, patch: int) -> float:
    """Flip rate across planes at fine patch borders / flip rate across the other planes,
    counting voxel pairs inside the subdivided input only."""
    from archcomplete.upsample.patches import patch_positions

    R = occ.shape[0]
    pos = patch_positions(R // 2, patch)
    borders = sorted({2 * q for q in pos[1:]} | {2 * (q + patch) for q in pos[:-1]})  # first voxel after a border
    is_border = np.zeros(R, bool)
    is_border[[b for b in borders if 0 < b < R]] = True
    flips = {True: [0, 0], False: [0, 0]}
    for axis in range(3):
        a = np.moveaxis(occ, axis, 0)
        m = np.moveaxis(mask, axis, 0)
        both = m[1:] & m[:-1]
        flip = (a[1:] != a[:-1]) & both
        per_plane_flip = flip.reshape(R - 1, -1).sum(1)
        per_plane_pairs = both.reshape(R - 1, -1).sum(1)
        for kind in (True, False):
            sel = is_border[1:] == kind
            flips[kind][0] += int(per_plane_flip[sel].sum())
            flips[kind][1] += int(per_plane_pairs[sel].sum())
    rate = {k: v[0] / max(1, v[1]) for k, v in flips.items()}
    return rate[True] / rate[False] if rate[False] else float("nan")


def child(args) -> None:
    """One detail run in this process: print seconds, skips and peak memory as JSON."""
    from archcomplete.models.diffusion import Sampler
    from archcomplete.train.inference import load_upsampler
    from archcomplete.upsample.hierarchy import detail
    from archcomplete.voxels.npz import load_grid, save_grid

    grid = load_grid(args.grid)
    runs = [load_upsampler(r) for r in args.upsamplers.split(",")]
    sampler = Sampler("ddim", args.steps, runs[0].train.sample_eta)
    t0 = time.perf_counter()
    result, stats = detail(grid, runs, 512, sampler, args.fusion, batch=8, seed=0, skip_empty=not args.dense)
    seconds = time.perf_counter() - t0
    save_grid(result, args.result)
    print(json.dumps({"seconds": seconds, "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                      "levels": [{"level": i + 1, "patches": s.patches, "skipped": s.skipped, "seconds": s.seconds,
                                  "tiles": f"{s.tiles_stored}/{s.tiles_total}"} for i, s in enumerate(stats)],
                      "mass": int(result.occ.sum())}))


def run_child(grid: Path, ups: str, steps: int, fusion: str, dense: bool, result: Path) -> dict:
    cmd = [sys.executable, __file__, "--child", "--grid", str(grid), "--upsamplers", ups, "--steps", str(steps),
           "--fusion", fusion, "--result", str(result)] + (["--dense"] if dense else [])
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path)
    ap.add_argument("--upsamplers", help="trained runs R1,R2,R3 (else trained here)")
    ap.add_argument("--store", type=Path, help="the store the given runs trained on (held-out houses at its end)")
    ap.add_argument("--train-steps", type=int, default=300)
    ap.add_argument("--houses", type=int, default=24)
    ap.add_argument("--holdout", type=int, default=4)
    ap.add_argument("--steps", type=int, default=10, help="DDIM steps of the timed detail runs")
    ap.add_argument("--dense-steps", type=int, default=2, help="DDIM steps of the skip-vs-dense comparison")
    ap.add_argument("--eval-patches", type=int, default=64)
    # child mode
    ap.add_argument("--child", action="store_true")
    ap.add_argument("--grid", type=Path)
    ap.add_argument("--fusion", default="average")
    ap.add_argument("--samplers", help="DDIM STEPS:ETA pairs for the held-out sweep, e.g. 1:0,5:0,10:0,10:1 "
                                       "(default: each run's own, 10:0 and 25:1)")
    ap.add_argument("--dense", action="store_true")
    ap.add_argument("--result", type=Path)
    args = ap.parse_args()
    if args.child:
        return child(args)

    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_parts
    from archcomplete.models.diffusion import Sampler
    from archcomplete.train.inference import load_upsampler
    from archcomplete.upsample.evaluate import heldout_iou
    from archcomplete.voxels.npz import load_grid, save_grid
    from archcomplete.voxels.subdivision import subdivided

    out = args.out or Path(tempfile.mkdtemp(prefix="bench_upsample_"))
    out.mkdir(parents=True, exist_ok=True)
    if args.upsamplers:
        runs, store = [Path(r) for r in args.upsamplers.split(",")], args.store
    else:
        store, runs = train_levels(out, args.train_steps, args.houses, args.holdout)
    ups = ",".join(map(str, runs))
    report: dict = {"train_steps": args.train_steps, "levels": []}

    if store is not None:
        import zarr

        n_valid = int(np.sum(zarr.open_group(str(store), mode="r")["house_valid"][:]))
        held = list(range(n_valid - args.holdout, n_valid))
        print("\nheld-out IoU per level (model vs nearest-neighbour subdivision)")
        for run_path in runs:
            run = load_upsampler(run_path)
            samplers = [Sampler("ddim", int(st), float(eta)) for st, eta in
                        (spec.split(":") for spec in args.samplers.split(","))] if args.samplers else \
                [run.default_sampler(), Sampler("ddim", 10, 0.0), Sampler("ddim", 25, 1.0)]
            for sampler in samplers:
                r = heldout_iou(run, store, held, sampler, limit=args.eval_patches)
                report["levels"].append(r)
                print(f"  level {r['level']} {r['sampler']:>13}: model {r['model_iou']:.3f}  subdivision "
                      f"{r['subdivision_iou']:.3f}  ({r['patches']} patches)", flush=True)

    grid = voxelize_parts(load_house(HOUSE).parts, 64)
    house_npz = out / "fzk64.npz"
    save_grid(grid, house_npz, source=str(HOUSE))
    print(f"\n{HOUSE.name} at 64^3: {int(grid.occ.sum())} mass voxels")
    timed = {}
    for fusion in ("average", "gaussian"):
        timed[fusion] = run_child(house_npz, ups, args.steps, fusion, False, out / f"fzk512_{fusion}.npz")
        t = timed[fusion]
        skipped = ", ".join(f"L{lv['level']} {lv['skipped']}/{lv['patches']}" for lv in t["levels"])
        print(f"  {fusion:>8}, {args.steps} DDIM steps: {t['seconds']:.1f} s, peak RSS {t['peak_rss_mb']:.0f} MB, "
              f"skipped {skipped}; per level " + ", ".join(f"{lv['seconds']:.1f} s" for lv in t["levels"]), flush=True)
    skip = run_child(house_npz, ups, args.dense_steps, "average", False, out / "skip.npz")
    dense = run_child(house_npz, ups, args.dense_steps, "average", True, out / "dense.npz")
    same = np.array_equal(load_grid(out / "skip.npz").occ, load_grid(out / "dense.npz").occ)
    print(f"  skipping vs dense at {args.dense_steps} steps: {skip['seconds']:.1f} s vs {dense['seconds']:.1f} s "
          f"-> {dense['seconds'] / skip['seconds']:.1f}x; peak RSS {skip['peak_rss_mb']:.0f} vs "
          f"{dense['peak_rss_mb']:.0f} MB; identical voxels: {same}")
    print("  per level dense/skip: " + ", ".join(
        f"L{a['level']} {b['seconds'] / a['seconds']:.1f}x" for a, b in zip(skip["levels"], dense["levels"])))
    report |= {"house": str(HOUSE), "timed": timed, "skip": skip, "dense": dense, "identical": same}

    print("\nseams: flip rate across patch borders / inside patches, at 512^3 (1.0 = no seams)")
    mask512 = subdivided(grid.occ, 8)
    for fusion in ("average", "gaussian"):
        occ = load_grid(out / f"fzk512_{fusion}.npz").occ
        r = seam_ratio(occ, mask512, 2 * load_upsampler(runs[-1]).patch)   # level 3's fine patch edge
        report[f"seam_{fusion}"] = r
        print(f"  {fusion:>8}: {r:.3f}")
    (out / "bench_upsample.json").write_text(json.dumps(report, indent=1))
    print(f"\nreport: {out / 'bench_upsample.json'}")


if __name__ == "__main__":
    main()
