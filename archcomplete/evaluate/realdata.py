"""The models on real house files none of them trained on (``../shared/realdata``): VQGAN
reconstruction IoU at 64^3, and the whole-house detail test of stage 2 (``whole_house``).

Each house is voxelised once at 512^3; its 64^3 grid is the OR-pool by 8, exactly the grid
the models see, so the 512^3 grid is the truth the detailed house is held against.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Collection, Sequence
from pathlib import Path

import numpy as np
import torch

from archcomplete.errors import InputError
from archcomplete.evaluate.whole_house import compare
from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.train.split import Split, seen_by
from archcomplete.upsample.evaluate import sampler_label
from archcomplete.voxels.iou import voxel_iou
from archcomplete.voxels.subdivision import subdivided


def real_house_grids(root: Path, say: Callable[[str], None] = print,
                     skip: Collection[str] = ()) -> list[tuple[str, VoxelGrid]]:
    """(name, 512^3 VoxelGrid) of every readable house file under ``root`` but those named in
    ``skip``; a bad file is said and skipped."""
    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_parts
    from archcomplete.realdata import real_house_files

    out = []
    for path in real_house_files(root):
        name = _name(path, root)
        if name in skip:
            continue
        try:
            out.append((name, voxelize_parts(load_house(path).parts, 512)))
        except (InputError, ValueError) as exc:
            say(f"skipped {path}: {exc}")
    return out


def houses_seen_by(root: Path, splits: Sequence[Split | None]) -> list[str]:
    """The real houses under ``root`` (named as ``real_house_grids`` names them) that the
    weights of a run of ``splits`` have seen: the file's sha256 is among its split's sources,
    its own or inherited. A run with no split recorded, or whose inheritance is unknown, may
    have seen any of them. (The demo's runs, for one, train on the real houses.)"""
    from archcomplete.files import sha256_of
    from archcomplete.realdata import real_house_files

    files = real_house_files(root)
    seen = seen_by(splits)
    return [_name(p, root) for p in files if seen is None or sha256_of(p) in seen]


def _name(path: Path, root: Path) -> str:
    """A real house's name in every table: its path under the real-data folder."""
    return str(path.relative_to(root))


@torch.no_grad()
def reconstruction_iou(vqgan, occ64: np.ndarray) -> float:
    """IoU of a 64^3 grid with its VQGAN reconstruction (encode, decode, threshold 0.5)."""
    return voxel_iou(vqgan.reconstruct_grids(np.asarray(occ64, bool)[None])[0], occ64)


def evaluate_real_houses(houses: list[tuple[str, VoxelGrid]], vqgan=None, upsamplers: list | None = None,
                         sampler=None, seed: int = 0, say: Callable[[str], None] | None = None) -> list[dict]:
    """One row per house: its VQGAN IoU (given a VQGAN) and its 64^3 -> 512^3 detail against the
    512^3 truth beside subdivision (given the three levels)."""
    from archcomplete.upsample.hierarchy import detail, sampler_for

    rows = []
    for name, g512 in houses:
        g64 = g512.pooled(8)
        row = {"house": name, "mass64": int(g64.occ.sum()), "mass512": int(g512.occ.sum())}
        if vqgan is not None:
            row["vqgan_iou"] = reconstruction_iou(vqgan, g64.occ)
        if upsamplers is not None:
            t0 = time.perf_counter()
            fine, stats = detail(g64, upsamplers, 512, sampler, seed=seed)
            row["detail_s"] = round(time.perf_counter() - t0, 1)
            row["levels"] = [{"level": r.level, "denoised": s.denoised, "skipped": s.skipped, "s": round(s.seconds, 1),
                              "sampler": sampler_label(sampler_for(sampler, r))}
                             for s, r in zip(stats, upsamplers)]
            row["model"] = compare(fine.occ, g512.occ)
            row["subdivision"] = compare(subdivided(g64.occ, 8), g512.occ)
        rows.append(row)
        if say:
            say(f"{name}: " + ", ".join(f"{k} {v}" for k, v in row.items() if k != "house"))
    return rows


def level_rows(houses: list[tuple[str, VoxelGrid]], upsamplers: list, sampler=None, seed: int = 0) -> list[dict]:
    """One row per house and level: the level on its own, fed the house's true grid at its input
    size (the 512^3 grid OR-pooled), against the true grid at its output size, beside
    subdivision; with the share of the input's children that are mass in the truth (``fill``)
    and in the level's output. The whole-house test chains the three levels, so each takes the
    one below's output; these rows say which level, and which prior, limits it."""
    from archcomplete.upsample.hierarchy import LEVEL_INPUT, sampler_for
    from archcomplete.upsample.level import upsample_level

    rows = []
    for name, g512 in houses:
        for run in upsamplers:
            size = LEVEL_INPUT[run.level]
            coarse, truth = g512.pooled(512 // size).occ, g512.pooled(256 // size).occ
            s = sampler_for(sampler, run)
            fine, _ = upsample_level(coarse, run.denoiser(), run.patch, run.schedule, s, seed=seed * 1000 + run.level)
            children = 8 * int(coarse.sum())
            rows.append({"house": name, "level": run.level, "sampler": sampler_label(s),
                         "model_iou": voxel_iou(fine, truth),
                         "subdivision_iou": voxel_iou(subdivided(coarse, 2), truth),
                         "fill_truth": int(truth.sum()) / children if children else 0.0,
                         "fill_model": int(fine.sum()) / children if children else 0.0})
    return rows


def summary(rows: list[dict]) -> dict:
    """Means over the houses of every figure the rows hold."""
    out: dict = {"houses": len(rows)}
    if rows and "vqgan_iou" in rows[0]:
        out["vqgan_iou"] = float(np.mean([r["vqgan_iou"] for r in rows]))
    if rows and "model" in rows[0]:
        for who in ("model", "subdivision"):
            for k in ("iou", "fscore", "isolated"):
                out[f"{who}_{k}"] = float(np.mean([r[who][k] for r in rows]))
    return out
