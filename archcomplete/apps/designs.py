"""The design applications of the paper (§5.1), each a function of a transformer run (it
knows its VQGAN) that writes its results to a folder: npz grids, exports designers open
(.vox, .glb, .png) and a JSON sidecar with every parameter and seed. Same inputs and seed,
same outputs, bit for bit, on CPU.

* ``sample`` — unconditional synthesis.
* ``complete`` — shape completion: the observed part's tokens kept, the rest sampled.
* ``plan`` — plan-drawing completion: a plan drawn as voxel layers (or a black-and-white
  PNG) on the design space's floor, its tokens kept, the house above it sampled.
* ``interpolate`` — uniform crossover (p = 0.5) of two designs' token sequences.
* ``vary`` — swap mutation: ``swaps`` random pairs of token positions exchanged.

Every result can be detailed on (``upsamplers``, ``detail`` = 128, 256 or 512).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import torch

from archcomplete.apps.completion import complete_tokens, observed_voxels, occupied_cells
from archcomplete.apps.decoding import CLEANUP_PASSES, Progress, decode_designs, generate_batched
from archcomplete.apps.defaults import DEFAULT_TOP_K
from archcomplete.design_space import DESIGN_PITCH_M, DESIGN_SPACE_M
from archcomplete.errors import OptionError
from archcomplete.files import folder_sha256, input_path, make_folder, sha256_of, store_row
from archcomplete.formats.tokens import write_tokens
from archcomplete.geometry.voxelize import VoxelGrid

EXPORTS = (".vox", ".glb", ".png")


class Models:
    """A transformer run and its VQGAN, loaded once."""

    def __init__(self, run: str | Path, progress: Progress | None = None):
        from archcomplete.train.inference import load_gpt, load_vqgan

        self.run, self.progress = str(run), progress   # progress: what the applications report on long runs
        self.gpt, meta = load_gpt(run)
        self.vqgan_run, self.vqgan_sha256 = meta["vqgan_run"], meta["vqgan_sha256"]   # results' sidecars record both
        self.vq = load_vqgan(self.vqgan_run)

    def provenance(self) -> dict:
        """What a result's sidecar records of the VQGAN its tokens are codes of: the run and its checkpoint's sha256."""
        return {"vqgan_run": self.vqgan_run, "vqgan_sha256": self.vqgan_sha256}

    @torch.no_grad()
    def encode(self, occ: np.ndarray) -> torch.Tensor:
        occ = np.asarray(occ, bool)
        if occ.shape != (64, 64, 64):
            raise OptionError(f"the applications take 64^3 designs, got {occ.shape}")
        return self.vq.encode(torch.from_numpy(occ.astype(np.float32))[None, None])[0]

    def genome(self, parent: np.ndarray | Path) -> torch.Tensor:
        """A parent's 512 tokens: a 64^3 design is encoded; a token file (an application's
        ``.tokens.npy``, ``encode``'s output) is taken as it is. Encoding a design decoded from
        tokens gives other tokens (46 % and 11 % of a plan's two results' tokens came back),
        so a lineage bred from its token files does not drift through re-encoding."""
        if isinstance(parent, Path):
            from archcomplete.apps.provenance import refuse_tokens_of_another_vqgan
            from archcomplete.formats.tokens import read_tokens

            refuse_tokens_of_another_vqgan(parent, self.vqgan_run, f"which the run {self.run} samples with",
                                           self.vqgan_sha256)
            return torch.from_numpy(read_tokens(parent, self.vq.shape.codebook_size).astype(np.int64))
        return self.encode(parent)

    def decode(self, ids: torch.Tensor, cleanup_iterations: int = CLEANUP_PASSES) -> list[np.ndarray]:
        return decode_designs(self.vq, ids, cleanup_iterations, self.progress)


def input_sha256(path: str | Path) -> str:
    """The sha256 of the file an input names. A store row (``STORE.zarr#N``) records its store's
    content hash instead (``store_fingerprint``: the build's plan and summary), so a store rebuilt
    with other houses under the same name is told apart, and a detail result (a Zarr folder) the
    digest of its files (``folder_sha256``); both recorded "" before."""
    row = store_row(path)
    if row:
        from archcomplete.store.zarr_store import store_fingerprint

        return store_fingerprint(row[0])
    p = input_path(path)
    if p.is_dir():
        return folder_sha256(p)
    return sha256_of(p) if p.is_file() else ""


_RESULT_SUFFIXES = (".npz", ".tokens.npy", ".vox", ".glb", ".obj", ".ply", ".png", ".ifc", ".zarr")


def earlier_results(out: Path, app: str) -> list[Path]:
    """What an earlier run of ``app`` wrote into ``out``: its ``{app}_NNN`` results, their
    exports and detail results (what the next run of ``app`` there replaces)."""
    import re

    if not out.is_dir():
        return []
    pattern = re.compile(re.escape(app) + r"_\d{3,}(_\d+)?(" + "|".join(map(re.escape, _RESULT_SUFFIXES)) + ")")
    return [p for p in out.iterdir() if pattern.fullmatch(p.name)]


def remove_earlier_results(out: Path, app: str) -> list[Path]:
    """Remove ``earlier_results``: a second run of fewer results, or without --detail, left
    the first run's beside its own, shown in one gallery as one run's, and result 0's old
    detail beside a new result 0 it was not made from. Other files stay."""
    import shutil

    earlier = earlier_results(out, app)
    for p in earlier:
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)   # a detail result
        else:
            p.unlink()
    return earlier


def refuse_replacing_inputs(out: Path, app: str, inputs: list[str]) -> None:
    """Refuse, before any work, a results folder where this run would replace one of its own
    inputs: ``vary variants/vary_003.tokens.npy --out variants`` bred a generation and
    removed its parent with the earlier run's results."""
    import os

    earlier = earlier_results(out, app)
    for spec in inputs:
        path = Path(spec)
        if not path.exists():
            continue
        for result in earlier:
            inside = result.is_dir() and path.resolve().is_relative_to(result.resolve())
            if inside or os.path.samefile(path, result):
                raise OptionError(f"--out {out}: the run would replace its input {spec}, one of the earlier {app} "
                                  "results there; choose another --out, or move the input out of it")


def write_results(grids: list[np.ndarray], tokens: torch.Tensor, out: str | Path, app: str, params: dict,
                  upsamplers: list | None = None, detail: int | None = None, exports=EXPORTS,
                  sidecar_name: str | None = None, detail_only: list[int] | None = None, ifc: bool = False,
                  progress: Progress | None = None) -> list[Path]:
    """``{app}_{i:03d}.npz`` (+ exports, + ``_{detail}.zarr`` when detailing) per result and
    ``{app}.json`` (or ``sidecar_name``) with the parameters, in place of an earlier run's of
    the same app; returns the npz paths. With
    ``detail_only`` only the results at those positions are detailed (detailing dominates).
    ``ifc``: each result (and each detailed result) also as IFC4, its provenance (app, run,
    seed, result) in the file's property set."""
    from archcomplete.folder_lock import folder_lock

    out = Path(out)
    make_folder(out)
    # one run's writing at a time: two runs into one folder interleaved their results, sidecar
    # and gallery; the later one now waits, then replaces the earlier's results whole
    with folder_lock(out, "another application run", wait=True):
        return _write_results(grids, tokens, out, app, params, upsamplers, detail, exports, sidecar_name,
                              detail_only, ifc, progress)


def _write_results(grids: list[np.ndarray], tokens: torch.Tensor, out: Path, app: str, params: dict,
                   upsamplers: list | None, detail: int | None, exports, sidecar_name: str | None,
                   detail_only: list[int] | None, ifc: bool, progress: Progress | None) -> list[Path]:
    """The run's files are written into a hidden folder inside ``out`` and moved into place
    once all are written, the sidecar last: a run interrupted or failing while it writes (a
    --detail 512 run writes for minutes) left the earlier run's results half replaced, under
    the earlier run's sidecar. Now it leaves them as they were."""
    import os
    import shutil
    import tempfile

    for stale in out.glob(f".{app}-writing-*"):   # a killed run's; the folder lock says none is writing now
        shutil.rmtree(stale, ignore_errors=True)
    staging = Path(tempfile.mkdtemp(prefix=f".{app}-writing-", dir=out))
    try:
        paths, details = _write_each(grids, tokens, staging, out, app, params, upsamplers, detail, exports,
                                     detail_only, ifc, progress)
        sidecar = {"app": app, **params, "results": [p.name for p in paths], "detailed": details,
                   "empty_results": [i for i, g in enumerate(grids) if not g.any()]}
        sidecar_file = staging / (sidecar_name or f"{app}.json")
        sidecar_file.write_text(json.dumps(sidecar, indent=1, default=str))
        remove_earlier_results(out, app)
        for staged in sorted(staging.iterdir(), key=lambda p: p == sidecar_file):   # the sidecar last
            os.replace(staged, out / staged.name)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    from archcomplete.viewer import GALLERY_LIMIT, design_cards, write_gallery

    cards = design_cards(out, limit=GALLERY_LIMIT)
    files = len(list(out.glob("*.npz"))) + len(list(out.glob("*.zarr")))
    shown = ("Every design in this folder" if len(cards) < GALLERY_LIMIT or files <= GALLERY_LIMIT else
             f"The first {GALLERY_LIMIT} designs in this folder by name (it holds {files} grid files; each has its "
             ".glb and .png beside this page)")
    write_gallery(cards, out / "index.html", f"Designs in {out.name}",
                  f"{shown}, each drawn from its voxels: drag to orbit, scroll to zoom.")
    return paths


def _write_each(grids: list[np.ndarray], tokens: torch.Tensor, staging: Path, out: Path, app: str, params: dict,
                upsamplers: list | None, detail: int | None, exports, detail_only: list[int] | None, ifc: bool,
                progress: Progress | None) -> tuple[list[Path], list[str]]:
    """Each result and its exports written into ``staging``, under the names (and, in what
    they record, the paths) they will have in ``out``."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.provenance import application_properties, detail_properties
    from archcomplete.voxels.npz import save_grid

    paths, details = [], []
    for i, occ in enumerate(grids):
        grid = VoxelGrid.design(occ)
        name = f"{app}_{i:03d}"
        stem = staging / name
        save_grid(grid, stem.with_suffix(".npz"), source=params.get("run", ""))
        paths.append(out / f"{name}.npz")
        write_tokens(stem.with_suffix(".tokens.npy"), tokens[i].numpy())
        for suffix in exports:
            if occ.any() or suffix == ".png":
                export_grid(grid, stem.with_suffix(suffix), title=f"{app} {i}")
        provenance = application_properties(app, params, i)
        if ifc and occ.any():
            export_grid(grid, stem.with_suffix(".ifc"), provenance=provenance)
        if detail and occ.any() and (detail_only is None or i in detail_only):
            from archcomplete.store.detail import write_detail
            from archcomplete.upsample.hierarchy import detail as run_detail
            from archcomplete.upsample.hierarchy import stats_table

            fine, stats = run_detail(grid, upsamplers, detail, seed=params.get("seed", 0) + i)
            meta = {"upsamplers": [str(r.path) for r in upsamplers], "fusion": "average",
                    "seed": params.get("seed", 0) + i, "levels": stats_table(stats)}
            write_detail(fine, Path(f"{stem}_{detail}.zarr"), str((out / f"{name}.npz").resolve()), meta)
            export_grid(fine, Path(f"{stem}_{detail}.png"), title=f"{app} {i} at {detail}^3")
            if ifc and fine.occ.any():
                export_grid(fine, Path(f"{stem}_{detail}.ifc"), provenance=detail_properties(meta, provenance))
            details.append(f"{name}_{detail}.zarr")    # a name in ``out``, as the results are
        if progress is not None:
            progress("writing results", i + 1, len(grids))
    return paths, details


def sample(models: Models, n: int, top_k: int | None = DEFAULT_TOP_K, seed: int = 0,
           cleanup_iterations: int = CLEANUP_PASSES) -> tuple[list[np.ndarray], torch.Tensor]:
    """Unconditional synthesis: ``n`` token sequences sampled (seeded), decoded and cleaned up."""
    ids = generate_batched(models.gpt, n, seed, models.progress, top_k=top_k)
    return models.decode(ids, cleanup_iterations), ids


def complete(models: Models, occ: np.ndarray, cells: np.ndarray, n: int, top_k: int | None = DEFAULT_TOP_K,
             seed: int = 0) -> tuple[list[np.ndarray], torch.Tensor]:
    """Completions of ``occ`` with its ``cells`` (``keep_cells(keep, occ)``) kept."""
    tokens = models.encode(observed_voxels(occ, cells))
    ids = complete_tokens(models.gpt, tokens, cells, n, top_k, seed, models.progress)
    return models.decode(ids), ids


def plan_cells(plan: np.ndarray) -> np.ndarray:
    """The token cells (8, 8, 8) holding the plan's voxels: the ones kept."""
    cells = occupied_cells(plan)
    if not cells.any():
        raise OptionError("the plan is empty")
    return cells


def plan(models: Models, plan_grid: np.ndarray, n: int, top_k: int | None = DEFAULT_TOP_K,
         seed: int = 0) -> tuple[list[np.ndarray], torch.Tensor, np.ndarray]:
    """Completions of a plan lying on the floor of a 64^3 grid; the plan's cells are kept."""
    cells = plan_cells(plan_grid)
    tokens = models.encode(plan_grid)
    ids = complete_tokens(models.gpt, tokens, cells, n, top_k, seed, models.progress)
    return models.decode(ids), ids, cells


def interpolate(models: Models, a: np.ndarray | Path, b: np.ndarray | Path, n: int, seed: int = 0,
                p: float = 0.5) -> tuple[list[np.ndarray], torch.Tensor]:
    """Uniform crossover: each token from parent A with probability p, else from B (parents
    as ``Models.genome`` takes them)."""
    ta, tb = models.genome(a), models.genome(b)
    g = torch.Generator().manual_seed(seed)
    take_a = torch.rand((n, ta.numel()), generator=g) < p
    ids = torch.where(take_a, ta[None], tb[None])
    return models.decode(ids), ids


def swap_mutation(tokens: torch.Tensor, swaps: int, n: int, seed: int = 0) -> torch.Tensor:
    """``n`` variants of a token sequence, each with ``swaps`` random position pairs swapped."""
    g = torch.Generator().manual_seed(seed)
    out = tokens[None].repeat(n, 1).clone()
    L = tokens.numel()
    for k in range(n):
        pairs = torch.randint(0, L, (swaps, 2), generator=g)
        for i, j in pairs.tolist():
            out[k, i], out[k, j] = out[k, j].clone(), out[k, i].clone()
    return out


def vary(models: Models, a: np.ndarray | Path, swaps: int, n: int,
         seed: int = 0) -> tuple[list[np.ndarray], torch.Tensor]:
    ids = swap_mutation(models.genome(a), swaps, n, seed)
    return models.decode(ids), ids


def load_plan(spec: str | Path, scale_m: float = DESIGN_PITCH_M, height: int = 1, say=None,
              ingest=None) -> np.ndarray:
    """A plan as a 64^3 design grid: a drawing (``plan_from_png``: PNG, JPEG, TIFF...), an
    npz of any flat [z, y, x] box (``plan_from_npz``), or anything else a design can be read
    from (``design_grid``: .vox/.gox are placed on the floor, centred; a .vox written here
    where its design stood; a finer grid is pooled and ``say`` told so; a house file read as
    ``ingest`` says)."""
    from archcomplete.apps.drawings import DRAWING_SUFFIXES, is_drawing
    from archcomplete.apps.inputs import design_grid

    suffix = Path(str(spec)).suffix.lower()
    if is_drawing(spec):
        return plan_from_png(spec, scale_m, height)
    if suffix == ".npz" and "#" not in str(spec):
        return plan_from_npz(spec)
    grid = design_grid(spec, say, also=f"a drawing ({', '.join(DRAWING_SUFFIXES)}), ", ingest=ingest)
    from archcomplete.errors import InputError

    if not grid.occ.any():
        raise InputError(spec, "the plan is empty: it has no mass voxels")
    return grid.occ


def plan_from_npz(path: str | Path) -> np.ndarray:
    """A plan drawn as an npz grid (``occ`` [z, y, x] of any box, ``pitch_m``) as a 64^3
    design: resampled to the design grid's 0.75 m voxels (a cell is mass when it overlaps
    drawn mass) and placed as the .vox plans are. A 64^3 grid at 0.75 m is taken as placed."""
    from archcomplete.apps.inputs import place_on_floor, resample_any
    from archcomplete.errors import InputError
    from archcomplete.voxels.npz import load_grid

    grid = load_grid(path, cube=False)
    pitch = DESIGN_PITCH_M
    if grid.occ.shape == (64, 64, 64) and abs(grid.pitch_m - pitch) < 1e-9:
        return grid.occ
    extent = np.asarray(grid.occ.shape) * grid.pitch_m
    if (extent > DESIGN_SPACE_M + 1e-9).any():
        z, y, x = extent
        raise InputError(path, f"the plan spans {x:.1f} x {y:.1f} x {z:.1f} m; the design space is "
                               f"{DESIGN_SPACE_M:g} m")
    shape = tuple(int(v) for v in np.clip(np.round(extent / pitch), 1, 64))
    if not grid.occ.any():
        raise InputError(path, "the plan is empty")
    return place_on_floor(resample_any(grid.occ, shape), 64, path)


def plan_from_png(path: str | Path, scale_m: float = DESIGN_PITCH_M, height: int = 1,
                  threshold: int = 128) -> np.ndarray:
    """A black-and-white plan drawing in any raster format (dark = wall; apps/drawings.py) at
    ``scale_m`` metres per pixel as a 64^3 grid: ``height`` voxel layers on the floor, centred
    in x and y. (Named for the format it first read.)"""
    from archcomplete.apps.drawings import read_drawing
    from archcomplete.apps.inputs import resample_any
    from archcomplete.errors import InputError

    light = read_drawing(path)
    rows, columns = light.shape
    w_m, h_m = columns * scale_m, rows * scale_m
    if max(w_m, h_m) > DESIGN_SPACE_M:
        fits = math.floor(DESIGN_SPACE_M / max(rows, columns) * 1000) / 1000    # rounded down, so that it fits
        raise InputError(path, f"the plan is {w_m:.1f} x {h_m:.1f} m at {scale_m:g} m per pixel; the design space is "
                               f"{DESIGN_SPACE_M:g} m: give the drawing's scale with --scale (metres per pixel; "
                               f"{fits:g} or less fits its {max(rows, columns)} pixels)")
    nx, ny = max(1, round(w_m / DESIGN_PITCH_M)), max(1, round(h_m / DESIGN_PITCH_M))
    # a cell is wall when any pixel it covers is dark, as for the npz plans: nearest-pixel
    # sampling dropped the thin lines of a drawing finer than the grid (most of a 3 px outline
    # at 4 cm per pixel)
    dark = resample_any((light < threshold)[None], (1, ny, nx))[0]
    if not dark.any():
        raise InputError(path, f"the plan is empty: no pixel is darker than {threshold} of 255")
    grid = np.zeros((64, 64, 64), bool)
    y0, x0 = (64 - ny) // 2, (64 - nx) // 2
    grid[:height, y0:y0 + ny, x0:x0 + nx] = dark[::-1]       # image rows run north to south
    return grid
