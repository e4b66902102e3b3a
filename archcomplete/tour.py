"""The quick tour of the data half (``archcomplete tour``; the main job is ``make demo``, the
whole pipeline DAG: ``flows/demo.py``).

Generates procedural houses, finds the real houses at hand (``../shared/realdata`` beside
the checkout, or ``$ARCHCOMPLETE_REALDATA``), voxelises every house at 64^3 and 256^3,
builds them into a validated dataset store, and writes grids, previews, ``dataset.zarr``
and ``summary.json`` into the output folder. A bad real file is recorded and skipped.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path

from archcomplete.errors import InputError
from archcomplete.files import check_output_place, listed_names, write_text_atomic
from archcomplete.geometry.ingest import load_house
from archcomplete.geometry.procedural import generate_houses
from archcomplete.geometry.voxelize import voxelize_parts
from archcomplete.realdata import real_house_files, realdata_folder
from archcomplete.voxels.npz import save_grid
from archcomplete.voxels.preview import write_preview


def run_tour(out: Path, n: int = 8, seed: int = 0, realdata: Path | None = None,
             progress: Callable[[int, int, str], None] | None = None) -> dict:
    out = check_output_place(out, folder=True)   # never inside a store; nothing written yet
    root = realdata_folder(realdata)     # a folder given by mistake is refused before anything is written
    real = real_house_files(root)
    earlier = listed_names(out / "summary.json", "name", rows="houses")   # an earlier tour's houses, replaced below
    step = progress or (lambda done, total, what: None)
    step(0, n, "generating procedural houses")
    procedural = generate_houses(n, seed, out / "houses",
                                 progress=lambda k: step(k, n, "generating procedural houses"))
    todo = [(p, "procedural") for p in procedural] + [(p, "real") for p in real]
    rows, failures = [], []
    for k, (path, kind) in enumerate(todo):
        step(k, len(todo), f"voxelising {path.name}")
        t0 = time.perf_counter()
        try:
            house = load_house(path)
        except InputError as exc:
            failures.append(str(exc))
            continue
        name = path.stem if kind == "procedural" else real_name(path, root)
        g256 = voxelize_parts(house.parts, 256)
        g64 = g256.pooled(4)
        files = house_files(out, name)
        save_grid(g64, files["grid_64"], source=str(path), source_sha256=house.sha256)
        save_grid(g256, files["grid_256"], source=str(path), source_sha256=house.sha256)
        write_preview(g256, files["preview_256"], title=f"{path.name} at 256^3 (0.1875 m)")
        write_preview(g64, files["preview_64"], title=f"{path.name} at 64^3 (0.75 m)")
        rows.append({"name": name, "source": kind, "file": str(path), "sha256": house.sha256,
                     "kept": len(g256.report.kept), "dropped": len(g256.report.dropped),
                     "surface_only": len(g256.report.surface_only),
                     "mass_64": int(g64.occ.sum()), "mass_256": int(g256.occ.sum()),
                     "seconds": time.perf_counter() - t0})
    step(len(todo), len(todo), "building the dataset store")
    dataset = build_tour_store(out / "dataset.zarr", n, seed, real)
    step(len(todo), len(todo), "done")
    summary = {"out": str(out), "houses": rows, "failures": failures, "dataset": dataset}
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=1))
    for name in earlier - {row["name"] for row in rows}:   # an earlier tour's houses that this one did not write
        for stale in house_files(out, name).values():
            stale.unlink(missing_ok=True)
    return summary


def house_files(out: Path, name: str) -> dict[str, Path]:
    """The files the tour writes for house ``name`` (and so those it replaces of an earlier tour)."""
    return {"grid_64": out / "voxels" / f"{name}_64.npz", "grid_256": out / "voxels" / f"{name}_256.npz",
            "preview_64": out / "previews" / f"{name}_64.png", "preview_256": out / "previews" / f"{name}_256.png"}


def real_name(path: Path, root: Path | None) -> str:
    """A real house's name in the tour's outputs: ``real_`` and its last folder and stem under
    ``root`` (real files lie under it), so two files of one name in two folders stay apart."""
    rel = path.relative_to(root) if root is not None else path
    return "real_" + "_".join(rel.with_suffix("").parts[-2:])


def build_tour_store(store: Path, n: int, seed: int, real: list[Path], workers: int = 2) -> dict:
    """The training store of the tour's houses (2 variants each), validated."""
    from archcomplete.dataset.build import BuildConfig, run_build
    from archcomplete.store.validate import validate_store

    summary = run_build(real, store, procedural=n, cfg=BuildConfig(augment=2, houses_per_shard=4, seed=seed),
                        workers=workers, overwrite=True)
    problems = validate_store(store)
    return {"store": str(store), "houses": summary["houses_valid"], "chunks": summary["chunks_written"],
            "failures": summary["failures"], "bytes_on_disk": summary["bytes_on_disk"], "valid": not problems,
            "problems": problems}
