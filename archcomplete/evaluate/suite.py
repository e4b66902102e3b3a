"""The evaluation of trained models (paper §5.2), end to end: unconditional samples against
the store's houses (COV, MMD, 1-NNA on Chamfer distance), shape completion (UHD, TMD),
novelty (top-5 training neighbours), VQGAN reconstruction IoU, and, given upsampler runs,
their held-out IoU against subdivision. Returns the tables; ``report.write_report`` turns
them into Markdown and HTML with figures."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch


@dataclass(frozen=True)
class EvalConfig:
    samples: int = 256            # generated shapes (the paper: 256)
    refs: int = 256               # reference houses from the store (its first valid ones)
    points: int = 2048            # per shape
    top_k: int | None = 100
    completion_inputs: int = 8    # houses to complete
    completions: int = 10         # k per input (the paper: 10)
    keep: str = "half-x"
    upsampler_patches: int = 64   # held-out patches per level
    heldout_houses: int = 4       # the store's last valid houses count as held out for the upsamplers
    seed: int = 0
    cleanup: int = 32


def _valid_grids(store: str | Path, first: int | None = None, last: int | None = None
                 ) -> tuple[list[np.ndarray], list[int]]:
    """(occupancy, row) of the store's first ``first`` or last ``last`` valid houses; the last
    ``n`` are the held-out houses of ``train --holdout n``, none when that would leave none to train on."""
    from archcomplete.store.zarr_store import open_root
    from archcomplete.train.data import valid_houses

    path, rows = valid_houses(store, validate=False)
    if last is not None:
        rows = rows[len(rows) - last:] if 0 < last < len(rows) else rows[:0]
    else:
        rows = rows[:first]
    houses = open_root(path)["houses"]
    return [np.asarray(houses[int(r)], bool) for r in rows], [int(r) for r in rows]


def evaluate_models(transformer_run: str | Path, store: str | Path, out: str | Path, cfg: EvalConfig = EvalConfig(),
                    upsamplers: list[str | Path] | None = None,
                    progress: Callable[[str], None] | None = None) -> dict:
    from archcomplete.apps.completion import complete_grid, keep_cells, observed_voxels
    from archcomplete.evaluate.metrics import mmd_cov_1nna_from, pairwise_chamfer, tmd, uhd, voxel_iou
    from archcomplete.evaluate.novelty import nearest_in
    from archcomplete.evaluate.points import sample_points
    from archcomplete.evaluate.report import save_views
    from archcomplete.train.runs import load_gpt, load_vqgan
    from archcomplete.voxels.regularise import cleanup

    say = progress or (lambda msg: None)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    gpt, meta = load_gpt(transformer_run)
    vq = load_vqgan(meta["vqgan_run"])
    refs, ref_rows = _valid_grids(store, first=cfg.refs)
    if len(refs) < 2:
        raise ValueError(f"{store}: needs at least 2 valid houses as references, has {len(refs)}")
    tables: dict = {"config": asdict(cfg), "transformer_run": str(transformer_run), "vqgan_run": meta["vqgan_run"],
                    "store": str(store)}

    say(f"sampling {cfg.samples} shapes")
    gen = torch.Generator().manual_seed(cfg.seed)
    samples: list[np.ndarray] = []
    for s in range(0, cfg.samples, 16):
        ids = gpt.generate(min(16, cfg.samples - s), top_k=cfg.top_k, generator=gen)
        probs = vq.decode(ids)
        samples += [cleanup(p[0].numpy() > 0.5, iterations=cfg.cleanup) for p in probs]
    kept = [g for g in samples if g.any()]
    tables["samples"] = {"generated": len(samples), "empty": len(samples) - len(kept)}

    say("surface points")
    ref_pts = [sample_points(g, cfg.points, seed=cfg.seed + 100_000 + i) for i, g in enumerate(refs)]
    gen_pts = [sample_points(g, cfg.points, seed=cfg.seed + i) for i, g in enumerate(kept)]

    say("COV, MMD, 1-NNA")
    if gen_pts:
        # the three CD matrices once: the set metrics, novelty and the training scale all read them
        sr, ss, rr = pairwise_chamfer(gen_pts, ref_pts), pairwise_chamfer(gen_pts), pairwise_chamfer(ref_pts)
        tables["unconditional"] = mmd_cov_1nna_from(sr, ss, rr)
        idx, cds = nearest_in(sr, k=5)
        tables["novelty"] = {"nearest_cd": cds[:, 0].tolist(), "top5_cd": cds.tolist(),
                             "nearest_row": [ref_rows[i] for i in idx[:, 0]],
                             "median_nearest_cd": float(np.median(cds[:, 0])),
                             "training_self_cd_median": _median_nn_within(rr)}
        np.save(out / "novelty_top5_cd.npy", cds)
        from archcomplete.evaluate.novelty import plot_distribution, render_pairs

        plot_distribution(cds, out / "novelty.png", title=f"{len(kept)} generated shapes vs {len(refs)} training houses")
        render_pairs(kept, refs, idx, cds, out / "novelty_pairs.png")
        _sample_sheet(kept[:8], out / "samples.png")
        save_views(out, "sample", kept[:8])                # the report shows them in 3D

    say(f"completion ({cfg.keep}, k = {cfg.completions})")
    cells = keep_cells(cfg.keep)
    uhds, tmds = [], []
    for j, house in enumerate(refs[:cfg.completion_inputs]):
        grids, _, _ = complete_grid(gpt, vq, house, cfg.keep, cfg.completions, cfg.top_k, cfg.seed + j, cfg.cleanup)
        partial = observed_voxels(house, cells)
        grids = [g for g in grids if g.any()]
        if j == 0:
            save_views(out, "completion", grids)
        if not partial.any() or len(grids) < 2:
            continue
        pts = [sample_points(g, cfg.points, seed=cfg.seed + 7 * k) for k, g in enumerate(grids)]
        uhds.append(uhd(sample_points(partial, cfg.points, seed=cfg.seed), pts))
        tmds.append(tmd(pts))
    tables["completion"] = {"inputs": len(uhds), "k": cfg.completions, "keep": cfg.keep,
                            "uhd": float(np.mean(uhds)) if uhds else None, "tmd": float(np.mean(tmds)) if tmds else None}

    say("VQGAN reconstruction IoU")

    def reconstruction_ious(grids: list[np.ndarray]) -> list[float]:
        ious = []
        for s in range(0, len(grids), 8):
            x = torch.from_numpy(np.stack(grids[s:s + 8]).astype(np.float32))[:, None]
            rec = vq.decode(vq.encode(x)).numpy()[:, 0] > 0.5
            ious += [voxel_iou(r, g) for r, g in zip(rec, grids[s:s + 8])]
        return ious
    ious = reconstruction_ious(refs)
    tables["reconstruction"] = {"houses": len(ious), "iou_mean": float(np.mean(ious)), "iou_min": float(np.min(ious))}
    held_grids, _ = _valid_grids(store, last=cfg.heldout_houses)
    if held_grids:   # the houses a run trained with --holdout never saw
        held = reconstruction_ious(held_grids)
        tables["reconstruction"] |= {"heldout_houses": len(held), "heldout_iou_mean": float(np.mean(held)),
                                     "heldout_iou_min": float(np.min(held))}

    if upsamplers:
        from archcomplete.train.runs import load_upsampler
        from archcomplete.upsample.evaluate import heldout_iou
        from archcomplete.store.zarr_store import open_root

        n_valid = int(np.sum(open_root(store)["house_valid"][:]))
        held = list(range(max(0, n_valid - cfg.heldout_houses), n_valid))
        rows = []
        for run_path in upsamplers:
            run = load_upsampler(run_path)
            say(f"upsampler level {run.level}")
            rows.append(heldout_iou(run, store, held, run.default_sampler(), limit=cfg.upsampler_patches,
                                    seed=cfg.seed) | {"run": str(run_path)})
        tables["upsamplers"] = rows
    return tables


def _median_nn_within(rr: np.ndarray) -> float | None:
    """Median CD from each training house to its nearest other training house (from their
    CD matrix): the scale against which a generated shape's nearest CD reads as 'copy' or
    'novel'."""
    if len(rr) < 2:
        return None
    cd = rr.copy()
    np.fill_diagonal(cd, np.inf)
    return float(np.median(cd.min(axis=1)))


def _sample_sheet(grids: list[np.ndarray], path: Path) -> None:
    from PIL import Image

    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.preview import PANEL_PX, panel_image, preview_panels

    if not grids:
        return
    img = Image.new("RGB", (len(grids) * (PANEL_PX + 8) + 8, 2 * (PANEL_PX + 8) + 8), (255, 255, 255))
    for i, g in enumerate(grids):
        panels = preview_panels(VoxelGrid(g, np.zeros(3), 0.75))
        img.paste(panel_image(panels[1][1]), (8 + i * (PANEL_PX + 8), 8))
        img.paste(panel_image(panels[3][1]), (8 + i * (PANEL_PX + 8), PANEL_PX + 16))
    img.save(path)
