"""IFC export benchmark: 512^3 detailed houses to IFC4, measured side by side in one run.

Per house: seconds to split and write, the element counts (IfcSlab / IfcWall / proxies), the
storeys, the triangles of the face sets against one quad per exposed voxel face (the ratio
the merged surface saves), the file's size; then the file re-opened with ifcopenshell's
geometry iterator and voxelised at 512^3: seconds and IoU with the design (1.0 = exact).

Houses: a detail result given with ``--detail OUT.zarr`` (e.g. ``archcomplete detail ...
--to 512``), else a procedural house and the real AC20-FZK-Haus voxelised at 512^3 (what a
perfect detail would be), and the procedural house with detail-like surface noise (5 % of
the voxels on either side of its surface flipped, seeded), the hard case.

    python benchmarks/bench_ifc_export.py [--detail OUT.zarr ...] [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"
FZK = REALDATA / "ifc" / "AC20-FZK-Haus.ifc"


def houses(details: list[str]):
    from scipy import ndimage

    from archcomplete.geometry.ingest import load_parts
    from archcomplete.geometry.procedural import generate_house
    from archcomplete.geometry.voxelize import VoxelGrid, voxelize_parts
    from archcomplete.store.detail import read_detail

    if details:
        for d in details:
            yield Path(d).name, read_detail(d)
        return
    proc = voxelize_parts(generate_house(0, 1)[0], 512)
    yield "procedural house 1", proc
    if FZK.exists():
        yield "AC20-FZK-Haus", voxelize_parts(load_parts(FZK), 512)
    rng = np.random.default_rng(0)
    occ = proc.occ.copy()
    outside = ndimage.binary_dilation(occ) & ~occ
    inside = occ & ~ndimage.binary_erosion(occ)
    occ[outside & (rng.random(occ.shape) < 0.05)] = True
    occ[inside & (rng.random(occ.shape) < 0.05)] = False
    yield "procedural house 1, 5 % surface noise", VoxelGrid(occ, proc.origin_m, proc.pitch_m)


def main() -> None:
    from archcomplete.formats.ifc_export import write_ifc
    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_house
    from archcomplete.voxels.surface import exposed_faces

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--detail", action="append", default=[], help="a 512^3 detail result (OUT.zarr); repeatable")
    ap.add_argument("--keep", type=Path, help="write the IFC files here instead of a temporary folder")
    a = ap.parse_args()
    write_ifc.__globals__["split_elements"](np.ones((2, 2, 2), bool), 0.75)   # compile the kernels first
    with tempfile.TemporaryDirectory() as tmp:
        folder = a.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        for i, (name, grid) in enumerate(houses(a.detail)):
            out = folder / f"house_{i}.ifc"
            summary = write_ifc(grid, out, {"Application": "bench_ifc_export", "Source": name})
            quads = len(exposed_faces(grid.occ)[0])
            t0 = time.perf_counter()
            house = load_house(out)
            back = voxelize_house(house, grid.resolution)
            read_s = time.perf_counter() - t0
            iou = (back.occ & grid.occ).sum() / max(1, (back.occ | grid.occ).sum())
            print(f"{name}: {grid.resolution}^3, {int(grid.occ.sum())} mass voxels")
            print(f"  write: {summary.line()}")
            print(f"  storeys at {', '.join(f'{z:.2f}' for z in summary.storeys)} m; file {out.stat().st_size / 2**20:.1f} MiB")
            print(f"  triangles: {summary.triangles} in face sets vs {2 * quads} for one quad per voxel face "
                  f"({2 * quads / max(1, summary.triangles):.0f}x fewer)")
            print(f"  read back + voxelise at {grid.resolution}^3: {read_s:.1f} s, IoU {iou:.4f}, "
                  f"{len(house.parts)} parts, all closed: {all(p.closed for p in house.parts)}", flush=True)


if __name__ == "__main__":
    main()
