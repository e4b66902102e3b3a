"""The evaluation of trained models (paper §5.2), end to end: unconditional samples against
the store's houses (COV, MMD, 1-NNA on Chamfer distance, empty samples counted), shape
completion of unseen houses (UHD, TMD), novelty (top-5 neighbours in the whole training set),
VQGAN reconstruction IoU, and, given upsampler runs, their held-out IoU against subdivision.
Returns the tables; ``report.write_report`` turns them into Markdown and HTML with figures."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, OptionError
from archcomplete.evaluate.config import EvalConfig
from archcomplete.files import check_output_place
from archcomplete.models.transformer import MiniGPT
from archcomplete.models.vqgan import VQGAN
from archcomplete.train.split import Split

__all__ = ["EvalConfig", "evaluate_models"]   # EvalConfig: where the flows have always taken it



def _grids(store: str | Path, rows: list[int]) -> list[np.ndarray]:
    from archcomplete.store.zarr_store import decoding, open_root

    houses = open_root(store)["houses"]
    with decoding(store, f"the reference houses' rows {list(rows)[:8]}"):
        return [np.asarray(houses[int(r)], bool) for r in rows]


def reference_seed(cfg: EvalConfig, row: int) -> int:
    """The points of a store house are seeded by its row: a house that is both a reference
    and a training house gets the same cloud in both roles."""
    return cfg.seed + 100_000 + int(row)


def _training_clouds(store: str | Path, rows: list[int], cfg: EvalConfig, slab: int = 64):
    """(rows, clouds) of the given store houses, ``slab`` houses at a time (bounded memory)."""
    from archcomplete.evaluate.points import sample_points
    from archcomplete.store.zarr_store import decoding, open_root

    houses = open_root(store)["houses"]
    for s in range(0, len(rows), slab):
        block = [int(r) for r in rows[s:s + slab]]
        with decoding(store, f"house rows {block[0]}..{block[-1]}"):
            grids = np.asarray(houses.get_orthogonal_selection((block,)), bool)
        kept = [(r, g) for r, g in zip(block, grids) if g.any()]
        yield [r for r, _ in kept], [sample_points(g, cfg.points, seed=reference_seed(cfg, r)) for r, g in kept]


@dataclass
class _Evaluation:
    """What the sections of one evaluation share: the models, the runs' splits, the store's
    houses no run saw, and the tables so far."""

    cfg: EvalConfig
    store: str | Path
    out: Path
    say: Callable[[str], None]
    gpt: MiniGPT
    vq: VQGAN
    gpt_split: Split | None
    vq_split: Split | None
    fingerprint: str
    valid: list[int]
    unseen: list[int]
    count: Callable[[str, int, int], None] = lambda what, done, total: None   # the long steps' progress
    tables: dict = field(default_factory=dict)


def evaluate_models(transformer_run: str | Path, store: str | Path, out: str | Path, cfg: EvalConfig = EvalConfig(),
                    upsamplers: Sequence[str | Path] | None = None,
                    progress: Callable[[str], None] | None = None,
                    count: Callable[[str, int, int], None] | None = None,
                    more: Callable[[], dict] | None = None) -> dict:
    """Every table of the report, which is written into ``out`` with its figures once all are
    measured (``more`` adds tables of the caller's, as ``evaluate --memory`` does). Held-out figures are computed only on houses the runs in
    question never saw, by the splits their checkpoints record (``train/split.py``); a run
    without held-out houses gets a note instead of a held-out row. ``progress`` hears each
    section as it starts, ``count`` (what, done, total) the minutes of sampling and distances."""
    from archcomplete.store.zarr_store import store_fingerprint
    from archcomplete.train.data import valid_houses
    from archcomplete.train.inference import load_gpt, load_vqgan
    from archcomplete.train.split import describe, run_split, unseen_rows

    out = check_output_place(out, folder=True)      # refused before the work; made once the inputs are read
    gpt, meta = load_gpt(transformer_run)
    vq = load_vqgan(meta["vqgan_run"])
    gpt_split, vq_split = run_split(transformer_run, "transformer"), run_split(meta["vqgan_run"], "vqgan")
    _, valid = valid_houses(store, validate=False)
    unseen = unseen_rows(store, [s for s in (gpt_split, vq_split) if s is not None]) \
        if gpt_split is not None and vq_split is not None else []
    ev = _Evaluation(cfg, store, out, progress or (lambda msg: None), gpt, vq, gpt_split, vq_split,
                     store_fingerprint(store), [int(r) for r in valid], unseen)
    if count is not None:
        ev.count = count
    ref_rows, ref_kind = _reference_rows(ev)
    refs = _grids(store, ref_rows)
    if len(refs) < 2:
        raise OptionError(f"{store}: needs at least 2 valid houses as references, has {len(refs)}")
    from archcomplete.evaluate.report import staged_evaluation, write_report

    # this run's report shows this run's designs only, and the earlier ones stay until it is done
    with staged_evaluation(out) as stage:
        ev.out = stage
        ev.tables = {"config": asdict(cfg), "transformer_run": str(transformer_run), "vqgan_run": meta["vqgan_run"],
                     "store": str(store), "splits": {"transformer": describe(gpt_split, ev.fingerprint),
                                                     "vqgan": describe(vq_split, ev.fingerprint)},
                     "references": {"kind": ref_kind, "rows": ref_rows}}
        _unconditional(ev, refs, ref_rows)
        _completion(ev)
        _reconstruction(ev, refs, ref_rows)
        if upsamplers:
            _upsamplers(ev, upsamplers)
        if more is not None:
            ev.tables.update(more())
        write_report(ev.tables, stage)
    return ev.tables


def _reference_rows(ev: _Evaluation) -> tuple[list[int], str]:
    """The reference houses' rows and what they are: unseen houses (as the paper's test set)
    when at least 2 exist and the config asks for them, else the store's first valid houses."""
    cfg = ev.cfg
    if cfg.references == "unseen" and len(ev.unseen) >= 2:
        return ev.unseen[:cfg.refs], "unseen houses (neither the transformer nor its VQGAN trained on them)"
    kind = "the store's first valid houses"
    if cfg.references == "unseen":
        kind += f" (only {len(ev.unseen)} unseen houses: too few to compare sets with)"
    return ev.valid[:cfg.refs], kind


def _unconditional(ev: _Evaluation, refs: list[np.ndarray], ref_rows: list[int]) -> None:
    """Samples (empty ones counted), COV / MMD / 1-NNA against the references, and novelty
    against the transformer's training houses, with their figures."""
    from archcomplete.apps.decoding import decode_designs, generate_batched
    from archcomplete.evaluate.metrics import mmd_cov_1nna_from, pairwise_chamfer
    from archcomplete.evaluate.points import sample_points
    from archcomplete.evaluate.report import save_views

    cfg, tables, out = ev.cfg, ev.tables, ev.out
    ev.say(f"sampling {cfg.samples} shapes")
    ids = generate_batched(ev.gpt, cfg.samples, cfg.seed, ev.count, top_k=cfg.top_k)
    samples = decode_designs(ev.vq, ids, cfg.cleanup, ev.count)
    kept = [g for g in samples if g.any()]
    empty = len(samples) - len(kept)
    tables["samples"] = {"generated": len(samples), "empty": empty, "empty_rate": empty / max(1, len(samples))}

    ev.say("surface points")
    ref_pts = [sample_points(g, cfg.points, seed=reference_seed(cfg, r)) for r, g in zip(ref_rows, refs)]
    gen_pts = [sample_points(g, cfg.points, seed=cfg.seed + i) for i, g in enumerate(kept)]

    ev.say("COV, MMD, 1-NNA")
    # the three CD matrices once, over the non-empty samples; the empty ones count as matching nothing
    rr = pairwise_chamfer(ref_pts, progress=partial(ev.count, "distances, references to references"))
    sr = pairwise_chamfer(gen_pts, ref_pts, partial(ev.count, "distances, samples to references")) if gen_pts \
        else np.zeros((0, len(ref_pts)))
    ss = pairwise_chamfer(gen_pts, progress=partial(ev.count, "distances, samples to samples")) if gen_pts \
        else np.zeros((0, 0))
    tables["unconditional"] = mmd_cov_1nna_from(sr, ss, rr, empty_samples=empty)
    if not gen_pts:
        return
    tables["unconditional_nonempty"] = mmd_cov_1nna_from(sr, ss, rr)   # the drop-empties variant
    training = _training_houses(ev)
    if isinstance(training, str):
        tables["novelty"] = {"not_measured": training}
        ev.say(f"novelty: {training}")
    else:
        _novelty(ev, kept, gen_pts, rr, *training)
    _sample_sheet(kept[:8], out / "samples.png")
    save_views(out, "sample", kept[:8])                # the report shows them in 3D


def _training_houses(ev: _Evaluation) -> tuple[str | Path, list[int], str] | str:
    """(store, rows, what they are) of the transformer's training houses, for novelty; or why
    they are not at hand. A run trained on another store is searched in that store (its split
    names it) when it is there with the same content: its row numbers mean nothing here."""
    from archcomplete.store.zarr_store import store_fingerprint

    split = ev.gpt_split
    if split is None:
        return ev.store, ev.valid, "every valid house of the store (the run records no split)"
    if split.inherited is None:
        own = "the transformer's own training houses (not those of the weights it was fine-tuned from, unrecorded)"
    elif split.inherited:
        own = (f"the transformer's own training houses (not the {len(split.inherited)} sources the weights it "
               "was fine-tuned from had seen)")
    else:
        own = "the transformer's training houses"
    if split.fingerprint == ev.fingerprint:
        return ev.store, list(split.rows), own
    try:
        here = store_fingerprint(split.store) == split.fingerprint
    except (InputError, OSError):
        here = False
    if here:
        return split.store, list(split.rows), f"{own} (in {split.store})"
    # the same sources in this store: a store rebuilt from them by later code (the fingerprint
    # holds the build code's digest) made novelty of the shipped weights unmeasurable anywhere
    from archcomplete.train.split import source_ids

    trained = set(split.sources)
    ids = source_ids(ev.store, ev.valid)
    rows = [int(r) for r, source in zip(ev.valid, ids) if source in trained]
    if rows:
        return ev.store, rows, (f"{own}, found by their sources in this store: {len(set(ids) & trained)} of the "
                                f"{len(trained)} it trained on (it trained on {split.store}, not at hand with that "
                                "content)")
    return (f"not measured: the transformer trained on another store ({split.store}), which is not at hand "
            "with the content it trained on, and no house of this store is of its training sources; evaluate "
            "beside that store to search its training houses")


def _novelty(ev: _Evaluation, kept: list[np.ndarray], gen_pts: list, rr: np.ndarray, store: str | Path,
             train_rows: list[int], training_set: str) -> None:
    """Each sample's nearest training houses by CD (paper Figure 9), with the figures."""
    from archcomplete.evaluate.novelty import nearest_in_blocks, plot_distribution, render_pairs

    cfg, out = ev.cfg, ev.out
    ev.say(f"novelty against the {len(train_rows)} training houses")
    rows_k, cds = nearest_in_blocks(gen_pts, _training_clouds(store, train_rows, cfg), k=5)
    ev.tables["novelty"] = {"nearest_cd": cds[:, 0].tolist(), "top5_cd": cds.tolist(),
                            "nearest_row": rows_k[:, 0].tolist(), "training_houses": len(train_rows),
                            "training_set": training_set, "median_nearest_cd": float(np.median(cds[:, 0])),
                            "training_self_cd_median": _median_nn_within(rr)}
    np.save(out / "novelty_top5_cd.npy", cds)
    order = np.argsort(cds[:, 0])[:4]
    shown = sorted({int(rows_k[g, 0]) for g in order})
    by_row = dict(zip(shown, _grids(store, shown)))
    plot_distribution(cds, out / "novelty.png",
                      title=f"{len(kept)} generated shapes vs {len(train_rows)} training houses")
    render_pairs(kept, by_row, rows_k, cds, out / "novelty_pairs.png")


def _completion(ev: _Evaluation) -> None:
    """UHD and TMD of completions of the unseen houses (paper Table 2)."""
    from archcomplete.apps.completion import complete_grid, is_prefix, keep_cells, observed_voxels
    from archcomplete.evaluate.metrics import tmd, uhd
    from archcomplete.evaluate.points import sample_points
    from archcomplete.evaluate.report import save_views

    cfg = ev.cfg
    ev.say(f"completion ({cfg.keep}, k = {cfg.completions})")
    inputs: list[int] = []
    no_half: list[int] = []
    uhds, tmds = [], []
    shown = False
    for j, row in enumerate(ev.unseen):
        if len(inputs) == cfg.completion_inputs:
            break
        (house,) = _grids(ev.store, [row])
        try:     # a half is the house's own: one a single token cell deep has none, and the next is taken
            cells = keep_cells(cfg.keep, house)
        except OptionError:
            no_half.append(row)
            continue
        inputs.append(row)
        grids, _ = complete_grid(ev.gpt, ev.vq, house, cells, cfg.completions, cfg.top_k, cfg.seed + j, cfg.cleanup)
        partial = observed_voxels(house, cells)
        grids = [g for g in grids if g.any()]
        if not shown:
            save_views(ev.out, "completion", grids)
            shown = True
        if not partial.any() or len(grids) < 2:
            continue
        pts = [sample_points(g, cfg.points, seed=cfg.seed + 7 * k) for k, g in enumerate(grids)]
        uhds.append(uhd(sample_points(partial, cfg.points, seed=cfg.seed), pts))
        tmds.append(tmd(pts))
    ev.tables["completion"] = {"inputs": len(uhds), "k": cfg.completions, "keep": cfg.keep,
                               "prefix": is_prefix(keep_cells(cfg.keep)),   # as the house's own half is
                               "input_rows": inputs, "no_half_rows": no_half, "unseen_houses": len(ev.unseen),
                               "uhd": float(np.mean(uhds)) if uhds else None,
                               "tmd": float(np.mean(tmds)) if tmds else None}
    note = None
    if not cfg.completion_inputs:
        note = "no input was asked for (--completion-inputs 0): completion is not measured"
    elif not ev.unseen:
        note = ("no house of this store is unseen by both the transformer and its VQGAN (train them with --holdout "
                "K): completion of unseen shapes is not measured")
    elif not uhds:
        note = (f"none of the {len(inputs) + len(no_half)} unseen houses tried gave a half to keep and two non-empty "
                "completions: completion is not measured")
    if note:
        ev.tables["completion"]["note"] = note


def _reconstruction(ev: _Evaluation, refs: list[np.ndarray], ref_rows: list[int]) -> None:
    """The VQGAN's reconstruction IoU on the references and on the houses it never saw."""
    from archcomplete.train.split import unseen_rows
    from archcomplete.voxels.iou import voxel_iou

    ev.say("VQGAN reconstruction IoU")

    codes: set[int] = set()   # the codebook entries the held-out houses' tokens use

    def reconstruction_ious(grids: list[np.ndarray], count_codes: bool = False) -> list[float]:
        ious = []
        for s in range(0, len(grids), 8):
            ids = ev.vq.encode_grids(np.stack(grids[s:s + 8]))
            if count_codes:
                codes.update(ids.flatten().tolist())
            rec = ev.vq.decode_grids(ids)
            ious += [voxel_iou(r, g) for r, g in zip(rec, grids[s:s + 8])]
        return ious
    ious = reconstruction_ious(refs)
    vq_split = ev.vq_split
    vq_unseen = unseen_rows(ev.store, [vq_split]) if vq_split is not None else []
    unseen = set(vq_unseen)   # by row or by source, own or inherited (train/split.py)
    table: dict = {"houses": len(ious), "iou_mean": float(np.mean(ious)), "iou_min": float(np.min(ious)),
                   "references_seen_in_training": None if vq_split is None else   # unknown without a split
                   sum(r not in unseen for r in ref_rows)}
    if vq_unseen:   # the houses the VQGAN run never saw
        held = reconstruction_ious(_grids(ev.store, vq_unseen), count_codes=True)
        table |= {"heldout_houses": len(held), "heldout_iou_mean": float(np.mean(held)),
                  "heldout_iou_min": float(np.min(held)), "heldout_codes_used": len(codes),
                  "codebook_size": int(ev.vq.quantizer.k)}
    else:
        table["heldout_note"] = _none_unseen("the VQGAN run")
    ev.tables["reconstruction"] = table


def _none_unseen(run: str) -> str:
    """Why a run has no held-out row: the cases ``split.unseen_rows`` finds nothing in."""
    return (f"no house of this store is unseen by {run}: it, or the weights it was fine-tuned from, trained on "
            "every one (train with --holdout K), or it records no split")


def _upsamplers(ev: _Evaluation, upsamplers: Sequence[str | Path]) -> None:
    """Each upsampler level's IoU on patches of the houses it never saw, beside subdivision."""
    from archcomplete.train.inference import load_upsampler
    from archcomplete.train.split import positions_of, run_split, unseen_rows
    from archcomplete.upsample.evaluate import heldout_iou

    rows = []
    for run_path in upsamplers:
        run = load_upsampler(run_path)
        split = run_split(run_path, "upsampler1")
        held = unseen_rows(ev.store, [split]) if split is not None else []
        if not held:
            rows.append({"level": run.level, "run": str(run_path), "patches": 0,
                         "note": _none_unseen("this run")})
            continue
        ev.say(f"upsampler level {run.level}")
        rows.append(heldout_iou(run, ev.store, positions_of(ev.store, held), run.default_sampler(),
                                limit=ev.cfg.upsampler_patches, seed=ev.cfg.seed)
                    | {"run": str(run_path), "heldout_houses": len(held)})
    ev.tables["upsamplers"] = rows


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
        panels = preview_panels(VoxelGrid.design(g))
        img.paste(panel_image(panels[1][1]), (8 + i * (PANEL_PX + 8), 8))
        img.paste(panel_image(panels[3][1]), (8 + i * (PANEL_PX + 8), PANEL_PX + 16))
    img.save(path)
