"""The design applications (sample, complete, plan, interpolate, vary) and detailing a design
through stage 2."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from archcomplete.apps.defaults import DEFAULT_KEEP, DEFAULT_TOP_K
from archcomplete.cli.common import (
    ForceOpt,
    SeedOpt,
    UnitOpt,
    UpOpt,
    counting,
    err_console,
    guard,
    house_ingest,
    ingest_record,
    note,
    out_console,
    progress_bar,
)
from archcomplete.errors import OptionError
from archcomplete.files import check_output_place, refuse_overwriting_input
from archcomplete.voxels.regularise import CLEANUP_PASSES

commands = typer.Typer()


RunOpt = Annotated[str, typer.Option("--run", help="A transformer run (it knows its VQGAN); pretrained: the shipped one.")]


NOpt = Annotated[int, typer.Option("--n", "-n", min=1, max=10_000, help="Results to generate.")]


OutDirOpt = Annotated[Path, typer.Option("--out", help="Output folder.")]


TopKOpt = Annotated[Optional[int], typer.Option("--top-k", min=1, help="Sample among the k likeliest codes "
                                                                         "(the evaluation's default too).")]


UpsamplersOpt = Annotated[Optional[str], typer.Option("--upsamplers", help="Upsampler runs for --detail, comma-separated "
                                                                             "(default: pretrained, the shipped levels; "
                                                                             "beside runs of your own, the levels they "
                                                                             "do not give).")]


DetailOpt = Annotated[Optional[int], typer.Option("--detail", help="Also detail every result to 128, 256 or 512.")]


IfcOpt = Annotated[bool, typer.Option("--ifc", help="Also write every result (and detailed result) as IFC4: slabs, "
                                                    "walls and proxies on storeys, provenance in a property set.")]


def _detail_runs(upsamplers: str | None, detail: int | None) -> list | None:
    if detail is None:
        return None
    from archcomplete.design_space import DETAIL_RESOLUTIONS

    if detail not in DETAIL_RESOLUTIONS:
        raise OptionError("--detail must be 128, 256 or 512")
    from archcomplete.train.inference import load_upsamplers
    from archcomplete.upsample.hierarchy import level_chain

    # the levels that take 64^3 to --detail, in order (what the results record); a chain that
    # cannot reach it is refused before any work
    return level_chain(load_upsamplers(upsamplers or "pretrained"), 64, detail)


def _design_input(spec: str, ingest=None):
    from archcomplete.apps.inputs import design_grid

    return design_grid(spec, say=note, ingest=ingest).occ


def _parent_input(spec: str, ingest=None):
    """A genetic operation's parent: a token file (``.npy``, checked here, before the models
    load, and against the codebook once they have) or any 64^3 design."""
    if spec.lower().endswith(".npy"):
        from archcomplete.formats.tokens import read_tokens

        read_tokens(spec, 1 << 15)   # int16 ids: the file's own faults, before minutes of loading
        return Path(spec)
    return _design_input(spec, ingest)


def _reporter(app: str):
    """Progress of a run longer than one batch of designs: a line on stderr per batch and stage
    (sampling tokens, decoding and cleaning up, writing results), with the seconds so far."""
    import time

    from archcomplete.apps.decoding import DESIGN_BATCH

    start = time.monotonic()

    def report(what: str, done: int, total: int) -> None:
        if total > DESIGN_BATCH and (done % DESIGN_BATCH == 0 or done == total):
            err_console.print(f"{app}: {what} {done}/{total}, {time.monotonic() - start:.0f} s", markup=False)
    return report


def _finish(app_name: str, grids, ids, out: Path, params: dict, ups, detail, models, sidecar=None,
            ifc: bool = False) -> None:
    """Write the results of ``models``' run; the sidecar names their VQGAN, whose codes the
    results' tokens are (``provenance.refuse_tokens_of_another_vqgan`` reads it)."""
    from archcomplete.apps.designs import write_results

    write_results(grids, ids, out, app_name, {**params, **models.provenance()}, ups, detail,
                  sidecar_name=sidecar, ifc=ifc, progress=models.progress)
    empty = sum(1 for g in grids if not g.any())
    out_console.print(f"wrote {len(grids)} {app_name} result{'' if len(grids) == 1 else 's'} to {out}"
                      + (f" ({empty} empty)" if empty else ""),
                      markup=False, highlight=False)


@commands.command("sample")
@guard
def sample_cmd(
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("samples"), top_k: TopKOpt = DEFAULT_TOP_K,
    seed: SeedOpt = 0,
    cleanup_iterations: Annotated[int, typer.Option("--cleanup", min=0, help="Clean-up passes.")] = CLEANUP_PASSES,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Unconditional synthesis: sample tokens, decode, clean up; npz grids, .vox, .glb and previews."""
    from archcomplete.apps import designs

    check_output_place(out, folder=True)

    ups = _detail_runs(upsamplers, detail)
    models = designs.Models(run, _reporter("sample"))
    grids, ids = designs.sample(models, n, top_k, seed, cleanup_iterations)
    _finish("sample", grids, ids, out, {"run": str(run), "n": n, "top_k": top_k, "seed": seed,
                                        "cleanup": cleanup_iterations}, ups, detail, models,
            sidecar="samples.json", ifc=ifc)


@commands.command("complete")
@guard
def complete_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A partial design: mesh, IFC, .vox, .gox or npz.")],
    run: RunOpt = "pretrained",
    keep: Annotated[str, typer.Option("--keep", help="half-z (the lower half of the design: a prefix of the token "
                                                     "order, as the paper), half-x, half-y (halves of the design), "
                                                     "input (every cell holding the design's voxels: a partly "
                                                     "modelled house kept whole) or a token box Z0:Z1,Y0:Y1,X0:X1 "
                                                     "of the grid (cells 0-8).")] = DEFAULT_KEEP,
    n: NOpt = 4, out: OutDirOpt = Path("completions"), top_k: TopKOpt = DEFAULT_TOP_K, seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Shape completion: the observed part's tokens kept, the rest sampled."""
    from archcomplete.apps import designs
    from archcomplete.apps.completion import keep_cells, observed_voxels
    from archcomplete.apps.defaults import keep_value

    check_output_place(out, folder=True)
    designs.refuse_replacing_inputs(out, "complete", [input_spec])

    keep = keep_value(keep)
    keep_cells(keep)
    ups = _detail_runs(upsamplers, detail)
    occ = _design_input(input_spec, house_ingest(unit, up, force))
    cells = keep_cells(keep, occ)   # a half of this design, before the models load
    kept = int(observed_voxels(occ, cells).sum())
    note(f"complete: --keep {keep} keeps {int(cells.sum())} of the 512 token cells, holding {kept} of the input's "
         f"{int(occ.sum())} voxels; the rest is sampled")    # what was observed, before the minutes of sampling
    models = designs.Models(run, _reporter("complete"))
    grids, ids = designs.complete(models, occ, cells, n, top_k, seed)
    _finish("complete", grids, ids, out, {"run": str(run), "input": input_spec,
                                          "input_sha256": designs.input_sha256(input_spec), "keep": keep,
                                          "kept_cells": int(cells.sum()), "observed_voxels": kept,
                                          "input_voxels": int(occ.sum()), "n": n, "top_k": top_k, "seed": seed,
                                          **ingest_record(unit, up, force)}, ups, detail, models, ifc=ifc)


@commands.command("plan")
@guard
def plan_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A plan: .vox/.gox (as Goxel saves it), an npz "
                                                                    "of any flat [z, y, x] box with its pitch_m, or a "
                                                                    "drawing: PNG, JPEG, TIFF, BMP, GIF or WebP (dark "
                                                                    "= wall; a transparent sheet reads as white).")],
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("plans"), top_k: TopKOpt = DEFAULT_TOP_K,
    seed: SeedOpt = 0,
    scale: Annotated[float, typer.Option("--scale", min=0.01, max=10.0, help="Drawings: metres per pixel.")] = 0.75,
    height: Annotated[int, typer.Option("--height", min=1, max=8, help="Drawings: voxel layers of the plan.")] = 1,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Plan-drawing completion: a plan on the floor of the design space, completed to houses."""
    from archcomplete.apps import designs

    check_output_place(out, folder=True)
    designs.refuse_replacing_inputs(out, "plan", [input_spec])

    ups = _detail_runs(upsamplers, detail)
    plan_grid = designs.load_plan(input_spec, scale, height, say=note, ingest=house_ingest(unit, up, force))
    note(_plan_read(plan_grid, designs.plan_cells(plan_grid)))    # how it was read, before the minutes of sampling
    models = designs.Models(run, _reporter("plan"))
    grids, ids, cells = designs.plan(models, plan_grid, n, top_k, seed)
    _finish("plan", grids, ids, out, {"run": str(run), "input": input_spec,
                                      "input_sha256": designs.input_sha256(input_spec), "kept_cells": int(cells.sum()),
                                      "n": n, "top_k": top_k, "seed": seed,
                                      "scale_m": scale, "height": height,
                                      **ingest_record(unit, up, force)}, ups, detail, models, ifc=ifc)


def _plan_read(plan_grid, cells) -> str:
    """One line on how a plan was read: its wall voxels, layers and extent on the floor, and
    the token cells kept (a drawing at the wrong --scale shows here as the wrong size)."""
    import numpy as np

    from archcomplete.design_space import DESIGN_PITCH_M

    z, y, x = np.nonzero(plan_grid)
    ny, nx = int(y.max() - y.min() + 1), int(x.max() - x.min() + 1)
    layers = int(z.max()) + 1
    return (f"plan: {len(z)} wall voxels in {layers} layer{'' if layers == 1 else 's'} on the floor, "
            f"{nx * DESIGN_PITCH_M:g} x {ny * DESIGN_PITCH_M:g} m ({nx} x {ny} voxels); "
            f"{int(cells.sum())} of the 512 token cells kept, the rest sampled")


@commands.command("interpolate")
@guard
def interpolate_cmd(
    a: Annotated[str, typer.Argument(metavar="A", help="First parent: a design or its .tokens.npy.")],
    b: Annotated[str, typer.Argument(metavar="B", help="Second parent: a design or its .tokens.npy.")],
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("interpolations"), seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Genetic interpolation: uniform crossover (p = 0.5) of two designs' tokens."""
    from archcomplete.apps import designs

    check_output_place(out, folder=True)
    designs.refuse_replacing_inputs(out, "interpolate", [a, b])

    ups = _detail_runs(upsamplers, detail)
    ingest = house_ingest(unit, up, force)
    occ_a, occ_b = _parent_input(a, ingest), _parent_input(b, ingest)
    models = designs.Models(run, _reporter("interpolate"))
    grids, ids = designs.interpolate(models, occ_a, occ_b, n, seed)
    _finish("interpolate", grids, ids, out, {"run": str(run), "a": a, "b": b, "a_sha256": designs.input_sha256(a),
                                             "b_sha256": designs.input_sha256(b), "n": n, "seed": seed, "p": 0.5,
                                             **ingest_record(unit, up, force)}, ups, detail, models, ifc=ifc)


@commands.command("vary")
@guard
def vary_cmd(
    a: Annotated[str, typer.Argument(metavar="A", help="The design to vary, or its .tokens.npy.")],
    run: RunOpt = "pretrained", swaps: Annotated[int, typer.Option("--swaps", min=1, max=100_000,
                                                                 help="Token pairs swapped per variant (paper: 128).")] = 128,
    n: NOpt = 4, out: OutDirOpt = Path("variations"), seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Genetic variation: swap mutation of token pairs."""
    from archcomplete.apps import designs

    check_output_place(out, folder=True)
    designs.refuse_replacing_inputs(out, "vary", [a])

    ups = _detail_runs(upsamplers, detail)
    occ = _parent_input(a, house_ingest(unit, up, force))
    models = designs.Models(run, _reporter("vary"))
    grids, ids = designs.vary(models, occ, swaps, n, seed)
    _finish("vary", grids, ids, out, {"run": str(run), "a": a, "a_sha256": designs.input_sha256(a), "swaps": swaps,
                                      "n": n, "seed": seed, **ingest_record(unit, up, force)}, ups, detail, models,
            ifc=ifc)


def check_device(device: str) -> None:
    """Refuse, before any work, a --device this machine does not have: torch raised it as an
    assertion ("Torch not compiled with CUDA enabled") once the models were loaded."""
    import re

    import torch

    match = re.fullmatch(r"(cpu|cuda)(?::(\d+))?", device)
    if match is None or (match[1] == "cpu" and match[2] is not None):
        raise OptionError(f"--device must be cpu, cuda or cuda:N, got {device!r}")
    if match[1] == "cuda":
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise OptionError(f"--device {device}: this machine has no CUDA device (or torch was built without "
                              "CUDA); use --device cpu")
        if match[2] is not None and int(match[2]) >= count:
            raise OptionError(f"--device {device}: this machine has {count} CUDA device(s), cuda:0 to cuda:{count - 1}")


def _write_detail_result(result, out: Path, source: str, meta: dict) -> None:
    """The detailed grid as ``out``'s suffix says: npz or zarr with how it was made, IFC with
    it in a property set, any other format as ``convert`` writes it."""
    suffix = out.suffix.lower()
    if suffix in (".npz", ".zarr"):
        from archcomplete.apps.provenance import recorded_source
        from archcomplete.store.detail import write_detail

        write_detail(result, out, recorded_source(source), meta)
    elif suffix == ".ifc":
        from archcomplete.apps.provenance import detail_properties, provenance_of
        from archcomplete.formats.ifc_export import write_ifc

        summary = write_ifc(result, out, detail_properties(meta, provenance_of(source)))
        out_console.print(f"{out}: {summary.line()}", markup=False, highlight=False, soft_wrap=True)
    else:
        from archcomplete.apps.export import write_grid_output

        write_grid_output(result, out, source, title=f"{source} at {result.resolution}^3")


@commands.command("detail")
@guard
def detail_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A 64^3 npz grid, STORE.zarr#N, or a house file.")],
    upsamplers: Annotated[str, typer.Option("--upsamplers", help="Upsampler runs, comma-separated (levels 1,2,3); "
                                                                 "pretrained: the shipped levels (beside runs of "
                                                                 "your own: the levels they do not give).")] = "pretrained",
    to: Annotated[int, typer.Option("--to", help="128, 256 or 512.")] = 512,
    out: Annotated[Path, typer.Option("--out", help="OUT.npz or OUT.zarr (the grid and how it was made), or "
                                                    ".vox, .glb, .obj, .ply, .ifc, .png.")] = Path("detailed.zarr"),
    steps: Annotated[Optional[int], typer.Option("--steps", min=1, help="DDIM steps (default: the run's).")] = None,
    fusion: Annotated[str, typer.Option("--fusion", help="average (the paper) or gaussian (per-step).")] = "average",
    overlap: Annotated[str, typer.Option("--overlap", help="How much of a patch its neighbours share: quarter "
                                                           "(the paper) or half (2-3x the patches).")] = "quarter",
    sampler_kind: Annotated[str, typer.Option("--sampler", help="ddim or ddpm (all T steps).")] = "ddim",
    eta: Annotated[Optional[float], typer.Option("--eta", min=0.0, help="DDIM eta, 0 deterministic (default: the run's).")] = None,
    decision: Annotated[Optional[str], typer.Option("--decision", help="half (p > 1/2) or iou (the highest expected "
                                                                       "IoU) (default: the run's).")] = None,
    batch: Annotated[int, typer.Option("--batch", min=1, max=1024, help="Patches per network call.")] = 8,
    seed: SeedOpt = 0,
    dense: Annotated[bool, typer.Option("--dense", help="Also run patches whose input is empty.")] = False,
    preview: Annotated[Optional[Path], typer.Option("--preview", help="Also write a PNG preview.")] = None,
    device: Annotated[str, typer.Option("--device", help="cpu, cuda or cuda:N.")] = "cpu",
    ifc: Annotated[bool, typer.Option("--ifc", help="Also write the result as IFC4 beside OUT (OUT.ifc).")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Detail a coarse design: 64^3 -> 128^3 -> 256^3 -> 512^3 with the stage-2 levels."""
    from archcomplete.apps.export import check_grid_output, require_mass
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.store.detail import check_detail_out
    from archcomplete.train.inference import load_upsamplers
    from archcomplete.upsample.hierarchy import detail, level_chain, stats_table

    check_grid_output(out, input_spec)   # a format written here, a writable place, not the input
    check_device(device)
    suffix = out.suffix.lower()
    if suffix == ".zarr":
        check_detail_out(out)
    ifc = ifc and suffix != ".ifc"       # --out OUT.ifc is that IFC
    extras = ([out.with_suffix(".ifc")] if ifc else []) + ([preview] if preview is not None else [])
    for extra in extras:
        check_output_place(extra, folder=False)
        refuse_overwriting_input(extra, input_spec)
    grid = load_voxel_input(input_spec, 64, house_ingest(unit, up, force), say=note)
    # an empty design details to an empty grid, which a model or surface cannot hold: refused
    # before the work
    for written in [suffix, ".ifc"] if ifc else [suffix]:
        require_mass(grid, input_spec, written)
    # the levels used, in order: what the result records (it named every run given, a level
    # beyond --to among them)
    runs = level_chain(load_upsamplers(upsamplers, device), grid.resolution, to)
    # each level's own sampler, with the options given in place of its own settings
    samplers = {r.level: r.sampler_with(sampler_kind, steps, eta, decision) for r in runs}
    for level, s in samplers.items():
        if s.kind == "ddim" and s.eta > 0 and s.steps == 1:
            err_console.print(f"note: --eta has no effect on level {level}: it samples in one DDIM step, which "
                              "ends at the clean grid; give --steps 2 or more for stochastic detail", markup=False)
    with progress_bar() as prog:
        count = counting(prog)

        def report(level: int, done: int, total: int) -> None:
            count(f"level {level}", done, total)

        result, stats = detail(grid, runs, to, lambda run: samplers[run.level], fusion, batch, seed, not dense, device,
                               report, overlap)
    from dataclasses import asdict

    meta = {"upsamplers": [str(r.path) for r in runs], "fusion": fusion, "overlap": overlap, "seed": seed,
            "sampler": sampler_kind, "steps": steps, "eta": eta, "decision": decision, "levels": stats_table(stats),
            "samplers": {str(level): asdict(s) for level, s in samplers.items()}}
    from archcomplete.faults import fault_context

    with fault_context(f"detail {out}", f"writing the {result.resolution}^3 result",
                       "nothing was left half-written; free space or choose another --out and run the same "
                       "command again"):
        _write_detail_result(result, out, str(input_spec), meta)
    if ifc:
        _write_detail_result(result, out.with_suffix(".ifc"), str(input_spec), meta)
    if preview is not None:
        from archcomplete.voxels.preview import write_preview

        write_preview(result, preview, title=f"{input_spec} at {result.resolution}^3")
    for st in stats:
        out_console.print(f"level {st.coarse_size}^3 -> {2 * st.coarse_size}^3: {st.denoised} of {st.patches} patches "
                          f"denoised, {st.skipped} skipped (empty input), {st.seconds:.1f} s", markup=False)
    out_console.print(f"{input_spec} -> {out}: {result.resolution}^3, {int(result.occ.sum())} mass voxels",
                      markup=False, highlight=False)
