"""Voxeliser speed and agreement, measured side by side in one run.

For a real house (FZK-Haus IFC, 24k triangles) and a procedural one, prints seconds at 512^3
and 128^3 (full rule: centre inside or surface touches; and the centre rule alone), the
trimesh baseline at 128^3 (``mesh.contains`` with embreex on the voxel centres inside each
closed part's bounding box), the speed ratios, and IoU against the baseline.

    python benchmarks/bench_voxelize.py [HOUSE_FILE]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from archcomplete.geometry.ingest import load_parts
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import design_space_origin, select_parts, voxelize_parts

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def best_of(fn, repeat: int = 7) -> float:
    fn()  # warm-up (numba compiles on first use; its cache makes later processes fast)
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def trimesh_contains(parts, resolution: int) -> np.ndarray:
    """The baseline: trimesh's ray-based contains on voxel centres, per closed part bbox."""
    kept, _ = select_parts(parts)
    origin = design_space_origin(kept)
    pitch = 48.0 / resolution
    occ = np.zeros((resolution,) * 3, dtype=bool)
    for p in kept:
        if not p.closed:
            continue
        lo = np.clip(np.floor((p.mesh.bounds[0] - origin) / pitch).astype(int), 0, resolution)
        hi = np.clip(np.ceil((p.mesh.bounds[1] - origin) / pitch).astype(int), 0, resolution)
        axes = [np.arange(lo[a], hi[a]) for a in range(3)]
        idx = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
        if len(idx) == 0:
            continue
        inside = p.mesh.contains(origin + (idx + 0.5) * pitch)
        occ[idx[inside, 2], idx[inside, 1], idx[inside, 0]] = True
    return occ


def iou(a: np.ndarray, b: np.ndarray) -> float:
    return float((a & b).sum() / max(1, (a | b).sum()))


def report(name: str, parts) -> None:
    import trimesh

    assert trimesh.ray.has_embree, "install embreex for the baseline"
    faces = sum(p.faces for p in parts)
    t512 = best_of(lambda: voxelize_parts(parts, 512), 5)
    t512c = best_of(lambda: voxelize_parts(parts, 512, touch=False), 5)
    t128 = best_of(lambda: voxelize_parts(parts, 128))
    t128c = best_of(lambda: voxelize_parts(parts, 128, touch=False))
    t_base = best_of(lambda: trimesh_contains(parts, 128), 3)
    base = trimesh_contains(parts, 128)
    full = voxelize_parts(parts, 128).occ
    centre = voxelize_parts(parts, 128, touch=False).occ
    print(f"\n{name}: {len(parts)} parts, {faces} triangles")
    print(f"  512^3 full rule      {t512:8.4f} s   (centre rule alone {t512c:.4f} s)")
    print(f"  128^3 full rule      {t128:8.4f} s   (centre rule alone {t128c:.4f} s)")
    print(f"  128^3 trimesh+embree {t_base:8.4f} s   (contains on centres, per part bbox)")
    print(f"  speed-up at 128^3    {t_base / t128c:8.1f} x centre rule vs baseline (same rule)")
    print(f"                       {t_base / t128:8.1f} x full rule (centre + surface touch) vs baseline")
    print(f"  IoU vs baseline      {iou(centre, base):8.4f} centre rule   {iou(full, base):.4f} full rule")
    print(f"  mass voxels 128^3    {int(centre.sum())} centre, {int(full.sum())} full, {int(base.sum())} baseline")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("house", nargs="?", type=Path, default=REALDATA / "ifc" / "AC20-FZK-Haus.ifc",
                        help="a house file (default: FZK-Haus from ../shared/realdata)")
    real = parser.parse_args().house
    if real.exists():
        report(f"real house {real.name}", load_parts(real))
    else:
        print(f"(no real house at {real}; pass a file)")
    specs = [(generate_house(0, i)) for i in range(8)]
    parts, spec = max(specs, key=lambda ps: ps[1].faces)
    report(f"procedural house (seed 0, index {spec.index}, {spec.footprint}, {spec.storeys} storeys)", parts)


if __name__ == "__main__":
    main()
