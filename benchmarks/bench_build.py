"""Dataset build throughput and store read speed, measured side by side in one run.

Prints houses per minute on 1 and 2 Dask workers (and the speed-up), bytes per house on
disk, and the read throughput of l16 and l64 patches from the store against the same
patches from an uncompressed numpy memmap. Reads are block-shuffled, the way a training
loader reads: random blocks of 100 consecutive patches (one house's chunks), in random order.

    python benchmarks/bench_build.py [--houses 48] [--paper]

``--paper`` also builds the paper-scale store (1500 procedural houses, 150k patch sets) on
2 workers and validates it.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np
import zarr

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.store.validate import validate_store


def timed_build(out: Path, houses: int, workers: int) -> tuple[float, dict]:
    t0 = time.perf_counter()
    summary = run_build([], out, houses, BuildConfig(houses_per_shard=8), workers=workers)
    return time.perf_counter() - t0, summary


def read_throughput(store: Path, level: str, tmp: Path, blocks: int = 60, block: int = 100) -> tuple[float, float]:
    arr = zarr.open_group(str(store), mode="r")[level]
    m = arr.shape[0]
    starts = np.random.default_rng(0).choice(m // block, size=min(blocks, m // block), replace=False) * block
    mm_path = tmp / f"{level}.npy"
    np.save(mm_path, arr[:])
    mm = np.load(mm_path, mmap_mode="r")
    t0 = time.perf_counter()
    n = 0
    for s in starts:
        n += len(arr[s:s + block])
    t_zarr = time.perf_counter() - t0
    t0 = time.perf_counter()
    for s in starts:
        np.array(mm[s:s + block])
    t_mm = time.perf_counter() - t0
    return n / t_zarr, n / t_mm


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--houses", type=int, default=48)
    ap.add_argument("--paper", action="store_true")
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_build_"))
    try:
        t1, _ = timed_build(tmp / "w1.zarr", args.houses, 1)
        t2, summary = timed_build(tmp / "w2.zarr", args.houses, 2)
        store = tmp / "w2.zarr"
        print(f"{args.houses} procedural houses, 100 chunks each (cluster start-up included)")
        print(f"  1 worker : {t1:7.1f} s  {args.houses / t1 * 60:7.1f} houses/min")
        print(f"  2 workers: {t2:7.1f} s  {args.houses / t2 * 60:7.1f} houses/min   speed-up {t1 / t2:.2f}x")
        print(f"  bytes on disk: {summary['bytes_on_disk']:,} ({summary['bytes_on_disk'] / args.houses:,.0f} per house)")
        for level in ("l16", "l64"):
            z, m = read_throughput(store, level, tmp)
            print(f"  {level} block-shuffled reads: zarr {z:9.0f} patches/s   memmap {m:9.0f} patches/s   ratio {z / m:.2f}")
        if args.paper:
            shutil.rmtree(tmp / "w1.zarr")
            t, summary = timed_build(tmp / "paper.zarr", 1500, 2)
            problems = validate_store(tmp / "paper.zarr")
            print(f"paper scale: 1500 houses, {summary['chunks_written']} patch sets in {t / 60:.1f} min on 2 workers "
                  f"({summary['bytes_on_disk'] / 2**20:.0f} MiB); validate: {'ok' if not problems else problems[:3]}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
