"""Voxel clean-up (paper Algorithm 1, 32 passes) on a whole grid against its mass's box,
measured side by side in one run, with the two results compared voxel for voxel.

``cleanup`` runs its passes on the mass's bounding box grown by one voxel; a house fills a
small part of the 48 m cube, so at 512^3 most of the grid is void that a pass would read.

    python benchmarks/bench_cleanup.py [--resolution 512] [--index 7]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import voxelize_parts
from archcomplete.voxels.regularise import CLEANUP_PASSES, cleanup, removable


def whole_grid(occ: np.ndarray, iterations: int) -> np.ndarray:
    """The passes on every voxel of the grid, as ``cleanup`` ran them before it used the box."""
    out = occ.copy()
    for _ in range(iterations):
        drop = removable(out)
        if not drop.any():
            break
        out &= ~drop
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--resolution", type=int, default=512, choices=(64, 128, 256, 512))
    parser.add_argument("--index", type=int, default=7, help="procedural house (seed 0) to clean")
    args = parser.parse_args()
    parts, spec = generate_house(0, args.index)
    occ = voxelize_parts(parts, args.resolution).occ
    print(f"procedural house (seed 0, index {args.index}, {spec.footprint}, {spec.storeys} storeys) at "
          f"{args.resolution}^3: {int(occ.sum())} mass voxels, {CLEANUP_PASSES} passes")
    t0 = time.perf_counter()
    boxed = cleanup(occ)
    t_box = time.perf_counter() - t0
    t0 = time.perf_counter()
    whole = whole_grid(occ, CLEANUP_PASSES)
    t_whole = time.perf_counter() - t0
    print(f"  whole grid   {t_whole:7.2f} s")
    print(f"  mass's box   {t_box:7.2f} s   ({t_whole / t_box:.1f}x faster)")
    print(f"  same result  {bool(np.array_equal(boxed, whole))} ({int(occ.sum() - boxed.sum())} voxels removed)")


if __name__ == "__main__":
    main()
