"""The metric suite's speed, measured side by side in one run: COV, MMD and 1-NNA of 256
samples against 256 references at 2048 points each (the three CD matrices), against a
plain per-pair KD-tree loop (two trees built and queried per pair) on the same clouds.

The plain loop runs on ``--plain-pairs`` evenly spread pairs (all 131k would take tens of
minutes) and its per-pair time is scaled to the suite's pair count; both give the same CDs.

    python benchmarks/bench_metrics.py [--n 256 --points 2048 --plain-pairs 3000]
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np
from scipy.spatial import cKDTree

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.evaluate.metrics import mmd_cov_1nna_from, pairwise_chamfer
from archcomplete.evaluate.points import sample_points


def plain_cd(a: np.ndarray, b: np.ndarray) -> float:
    da, _ = cKDTree(b).query(a)
    db, _ = cKDTree(a).query(b)
    return float((da ** 2).mean() + (db ** 2).mean())


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=256)
    ap.add_argument("--points", type=int, default=2048)
    ap.add_argument("--plain-pairs", type=int, default=3000)
    args = ap.parse_args()
    import tempfile

    import zarr

    with tempfile.TemporaryDirectory() as tmp:   # real house shapes: procedural houses at 64^3
        store = f"{tmp}/ds.zarr"
        houses = 2 * args.n
        run_build([], store, houses // 4, BuildConfig(augment=4, houses_per_shard=16), workers=2)
        grids = zarr.open_group(store, mode="r")["houses"][:]
    clouds = [sample_points(g, args.points, seed=i) for i, g in enumerate(grids)]
    samples, refs = clouds[:args.n], clouds[args.n:2 * args.n]
    n_pairs = args.n * args.n + 2 * (args.n * (args.n - 1) // 2)

    t0 = time.perf_counter()
    sr = pairwise_chamfer(samples, refs)
    ss = pairwise_chamfer(samples)
    rr = pairwise_chamfer(refs)
    result = mmd_cov_1nna_from(sr, ss, rr)
    suite = time.perf_counter() - t0

    rng = np.random.default_rng(0)
    picks = [(int(i), int(j)) for i, j in rng.integers(0, args.n, (args.plain_pairs, 2))]
    t0 = time.perf_counter()
    plain = [plain_cd(samples[i], refs[j]) for i, j in picks]
    per_pair = (time.perf_counter() - t0) / len(picks)
    plain_suite = per_pair * n_pairs
    err = max(abs(p - sr[i, j]) / max(p, 1e-12) for p, (i, j) in zip(plain, picks))
    print(f"{args.n} x {args.n} clouds of {args.points} points, {n_pairs:,} CDs, {os.cpu_count()} cores")
    print(f"suite (COV, MMD, 1-NNA): {suite:.1f} s  -> COV {result['cov']:.3f}, MMD {result['mmd']:.5f}, "
          f"1-NNA {result['nna']:.3f}")
    print(f"plain per-pair loop    : {per_pair * 1e3:.2f} ms/pair over {len(picks)} pairs -> {plain_suite:.1f} s "
          f"for the suite")
    print(f"speed-up               : {plain_suite / suite:.1f}x   (largest relative CD difference {err:.1e})")


if __name__ == "__main__":
    main()
