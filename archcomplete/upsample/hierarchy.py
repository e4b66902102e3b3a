"""The hierarchical upsampler (paper §4.3, inference): a 64^3 design through the trained
levels, 64^3 -> 128^3 -> 256^3 -> 512^3, and the result written as npz or Zarr.

Between levels only bool grids are held (512^3 bool is 128 MB; the float state of a level
lives in its sparse tiles), and a Zarr result is written chunk by chunk.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable, Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.models.diffusion import Sampler
from archcomplete.upsample.level import LevelStats, upsample_level

LEVEL_INPUT = {1: 64, 2: 128, 3: 256}   # the grid size each level takes
DETAIL_SCHEMA = "archcomplete.detail"
DETAIL_VERSION = 1
ZARR_CHUNK = 64


def level_chain(runs: Sequence, start: int, to: int) -> list:
    """The runs that take a ``start``^3 grid to ``to``^3, checked: one per level, in order."""
    if to not in (128, 256, 512) or to <= start:
        raise ValueError(f"--to must be 128, 256 or 512 and above the input's {start}")
    first = {v: k for k, v in LEVEL_INPUT.items()}.get(start)
    if first is None:
        raise ValueError(f"a {start}^3 input cannot be detailed: inputs are 64^3, 128^3 or 256^3")
    needed = list(range(first, first + int(np.log2(to // start))))
    by_level = {r.level: r for r in runs}
    missing = [lv for lv in needed if lv not in by_level]
    if missing:
        have = ", ".join(f"level {r.level} ({r.path})" for r in runs) or "none"
        raise ValueError(f"{start}^3 -> {to}^3 needs upsampler level(s) {', '.join(map(str, missing))}; given: {have}")
    return [by_level[lv] for lv in needed]


def detail(grid: VoxelGrid, runs: Sequence, to: int = 512, sampler: Sampler | None = None,
           fusion: str = "average", batch: int = 8, seed: int = 0, skip_empty: bool = True,
           device: str = "cpu", progress: Callable[[int, int, int], None] | None = None) -> tuple[VoxelGrid, list[LevelStats]]:
    """The grid detailed to ``to``^3 and each level's statistics. ``sampler`` defaults to
    each run's own (DDIM with the step count and eta validated for it)."""
    chain = level_chain(runs, grid.resolution, to)
    occ, stats = np.asarray(grid.occ, bool), []
    for run in chain:
        s = sampler or run.default_sampler()
        report = (lambda done, total, lv=run.level: progress(lv, done, total)) if progress else None
        occ, st = upsample_level(occ, run.denoiser(), run.patch, run.schedule, s, fusion, batch,
                                 seed * 1000 + run.level, skip_empty, report, device)
        stats.append(st)
    factor = occ.shape[0] / grid.resolution
    return VoxelGrid(occ, np.asarray(grid.origin_m, float), grid.pitch_m / factor), stats


def write_detail(grid: VoxelGrid, out: str | Path, source: str, meta: dict) -> Path:
    """Write ``grid`` to OUT.npz (the voxel-grid npz) or OUT.zarr (a group with a chunked
    bool array ``occupancy`` [z, y, x]); atomically: nothing is left half-written."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == ".npz":
        from archcomplete.voxels.npz import save_grid

        return save_grid(grid, out, source=source)
    if suffix != ".zarr":
        raise ValueError(f"--out must end in .npz or .zarr, got {out.name}")
    import zarr

    tmp = out.with_name(out.name + f".tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        root = zarr.open_group(str(tmp), mode="w")
        R = grid.resolution
        from archcomplete.store.zarr_store import COMPRESSOR

        arr = root.create_array("occupancy", shape=(R, R, R), chunks=(min(R, ZARR_CHUNK),) * 3, dtype="bool",
                                dimension_names=("z", "y", "x"), compressors=COMPRESSOR, fill_value=False)
        for z in range(0, R, ZARR_CHUNK):   # slab by slab: the encoder never sees the whole grid at once
            arr[z:z + ZARR_CHUNK] = grid.occ[z:z + ZARR_CHUNK]
        root.attrs.update({"schema_name": DETAIL_SCHEMA, "schema_version": DETAIL_VERSION,
                           "pitch_m": float(grid.pitch_m), "origin_m": [float(v) for v in grid.origin_m],
                           "units": "m", "axes": "z, y, x; z up", "source": source,
                           "mass_voxels": int(grid.occ.sum()), **json.loads(json.dumps(meta, default=str))})
        if out.exists():
            shutil.rmtree(out)
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def read_detail(path: str | Path) -> VoxelGrid:
    """A grid written by :func:`write_detail` as OUT.zarr, refusing anything else."""
    import zarr

    from archcomplete.errors import InputError

    path = Path(path)
    try:
        root = zarr.open_group(str(path), mode="r")
        attrs = dict(root.attrs)
    except Exception as exc:
        raise InputError(path, f"not a Zarr group ({exc.__class__.__name__})") from None
    if attrs.get("schema_name") != DETAIL_SCHEMA:
        raise InputError(path, f"not an {DETAIL_SCHEMA} result (schema_name is {attrs.get('schema_name')!r})")
    if attrs.get("schema_version") != DETAIL_VERSION:
        raise InputError(path, f"schema version {attrs.get('schema_version')!r}, this code reads {DETAIL_VERSION}")
    if "occupancy" not in root:
        raise InputError(path, "no occupancy array")
    arr = root["occupancy"]
    if arr.ndim != 3 or len(set(arr.shape)) != 1 or arr.dtype != bool or arr.shape[0] > 1024:
        raise InputError(path, f"occupancy must be a cubic bool grid of at most 1024, got {arr.shape} {arr.dtype}")
    return VoxelGrid(np.asarray(arr[:], bool), np.asarray(attrs["origin_m"], float), float(attrs["pitch_m"]))


def stats_table(stats: list[LevelStats]) -> list[dict]:
    return [asdict(s) for s in stats]
