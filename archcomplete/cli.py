"""The ``archcomplete`` command line. Thin: each command parses options, calls the library
and reports. Bad input is one line on stderr naming the file and the reason (exit code 1);
in a batch the bad file is reported and the rest go on."""

from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from archcomplete.apps.defaults import DEFAULT_KEEP, DEFAULT_TOP_K
from archcomplete.config import load_config, parse_labels
from archcomplete.errors import InputError, OptionError
from archcomplete.geometry.ingest import IngestConfig

app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                  help="ArchComplete: house files to solid voxel designs, and back.")
houses_app = typer.Typer(no_args_is_help=True, help="Procedural houses (the embedded default data).")
app.add_typer(houses_app, name="houses")
data_app = typer.Typer(no_args_is_help=True, help="The training dataset: a schema'd, sharded Zarr store.")
app.add_typer(data_app, name="data")
train_app = typer.Typer(no_args_is_help=True, help="Train the models (one process, or torchrun -m archcomplete.train).")
app.add_typer(train_app, name="train")

PresetOpt = Annotated[str, typer.Option("--preset", help="paper (the paper's numbers) or tiny (2 CPU cores).")]
MaxStepsOpt = Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop after this many steps.")]
ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint.")]
CkptEveryOpt = Annotated[Optional[int], typer.Option("--ckpt-every", min=1, help="Checkpoint every this many steps (default: the preset's).")]
LogEveryOpt = Annotated[Optional[int], typer.Option("--log-every", min=1, help="Write metrics every this many steps (default: the preset's).")]
InitFromOpt = Annotated[Optional[str], typer.Option(
    "--init-from", help="Fine-tune: start from this run's weights (a run folder, or pretrained: the shipped model), "
                        "in its architecture.")]
PrecisionOpt = Annotated[Optional[str], typer.Option(
    "--precision", help="auto (bf16 where the CPU or GPU runs it natively, else fp32), fp32 or bf16 (default: the preset's).")]

out_console = Console()
err_console = Console(stderr=True, highlight=False, soft_wrap=True)

UnitOpt = Annotated[Optional[str], typer.Option("--unit", help="Unit of unit-less mesh files (m, mm, cm, in, ft).")]
UpOpt = Annotated[str, typer.Option("--up", help="Up axis of OBJ/PLY/STL/OFF files: auto, y or z.")]
ForceOpt = Annotated[bool, typer.Option("--force", help="Accept a house outside the plausible 2-200 m.")]
DropOpt = Annotated[Optional[str], typer.Option("--drop", help="Also drop these labels (comma-separated).")]
KeepOpt = Annotated[Optional[str], typer.Option("--keep", help="Keep these labels, dropped by default (comma-separated).")]
ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML or YAML config file.")]
# a dataset store is a local path or an fsspec URL (s3://bucket/ds.zarr): taken as text, since
# a Path would turn s3://x into s3:/x; the store layer makes local text a Path itself
StoreHelp = "A dataset store: a path, or a URL (file://, s3://, gs://; see storage_schemas/README.md)."
DataOpt = Annotated[str, typer.Option("--data", help=StoreHelp)]


def _fail(message: str) -> None:
    err_console.print(f"error: {message}", markup=False)


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err_console, transient=False,
                    disable=not err_console.is_terminal)


def _ingest_config(config: Path | None, unit, up, force) -> tuple[IngestConfig, object]:
    cfg = load_config(config)
    ing = cfg.ingest
    overrides = {}
    if unit is not None:
        overrides["unit"] = unit
    if up != "auto":
        overrides["up"] = up
    if force:
        overrides["force"] = True
    if overrides:
        ing = dataclasses.replace(ing, **overrides)
    return ing, cfg


def _drop_set(cfg, drop: str | None, keep: str | None) -> frozenset[str]:
    return (frozenset(cfg.voxelize.drop) | parse_labels(drop)) - parse_labels(keep)


def _guard(fn):
    """Bad files (``InputError``: exit code 1) and bad options (``OptionError``: exit code 2)
    become one line on stderr; anything else is a bug and keeps its traceback."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from archcomplete.faults import Fault, cause_of, report

        command = fn.__name__.removesuffix("_cmd").replace("_", "-")
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            _fail(str(exc))
            raise typer.Exit(1) from None
        except OptionError as exc:
            _fail(str(exc))
            raise typer.Exit(2) from None
        except Fault as exc:            # an actionable fault: one line, the traceback in a log file
            _fail(report(exc, command))
            raise typer.Exit(1) from None
        except Exception as exc:
            cause = cause_of(exc)
            if cause is None:           # a bug: its traceback is the report
                raise
            fault = Fault(f"archcomplete {command}", "running", cause, "fix that and run the same command again")
            fault.__cause__ = exc
            _fail(report(fault, command))
            raise typer.Exit(1) from None
    return wrapper


@houses_app.command("generate")
@_guard
def houses_generate(
    n: Annotated[int, typer.Option("--n", min=1, max=100_000, help="Number of houses.")] = 8,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed; house i depends on (seed, i) only.")] = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder for house_SSSS_IIII.glb and houses.json.")] = Path("houses"),
) -> None:
    """Write N varied procedural houses as GLB files with named parts."""
    from archcomplete.geometry.procedural import generate_houses

    with _progress() as prog:
        task = prog.add_task("generating houses", total=n)
        paths = generate_houses(n, seed, out, progress=lambda k: prog.update(task, completed=k))
    out_console.print(f"wrote {len(paths)} houses to {out}")


@app.command("parts")
@_guard
def parts_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="House files (OBJ, glTF/GLB, PLY, STL, OFF, IFC).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list of parts.")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
    drop: DropOpt = None, keep: KeepOpt = None, config: ConfigOpt = None,
) -> None:
    """List each file's parts: label, faces, closedness and whether voxelising keeps them."""
    from archcomplete.geometry.ingest import load_house

    ing, cfg = _ingest_config(config, unit, up, force)
    dropped = _drop_set(cfg, drop, keep)
    rows, failures = [], 0
    for path in inputs:
        try:
            house = load_house(path, ing)
        except InputError as exc:
            _fail(str(exc))
            failures += 1
            continue
        for note in house.notes:
            err_console.print(f"{path}: {note}", markup=False)
        for p in house.parts:
            row = {"name": p.name, "label": p.label, "faces": p.faces, "closed": p.closed,
                   "action": "dropped" if p.label in dropped else "kept"}
            if len(inputs) > 1:
                row["file"] = str(path)
            rows.append(row)
        if not as_json:
            table = Table(title=str(path))
            for col in ("name", "label", "faces", "closed", "action"):
                table.add_column(col, justify="right" if col == "faces" else "left")
            for p in house.parts:
                table.add_row(p.name, p.label, str(p.faces), "yes" if p.closed else "no (surface only)",
                              "dropped" if p.label in dropped else "kept")
            out_console.print(table)
    if as_json:
        sys.stdout.write(json.dumps(rows, indent=1) + "\n")
    if failures:
        raise typer.Exit(1)


@app.command("voxelize")
@_guard
def voxelize_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="House files to voxelise.")],
    resolution: Annotated[int, typer.Option("--resolution", "-r", help="64, 128, 256 or 512 over the 48 m cube.")] = 64,
    out: Annotated[Path, typer.Option("--out", help="OUT.npz for one input, or a folder for several.")] = Path("voxels"),
    preview: Annotated[bool, typer.Option("--preview", help="Also write a PNG preview beside each npz.")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
    drop: DropOpt = None, keep: KeepOpt = None, config: ConfigOpt = None,
) -> None:
    """Voxelise house files solid (rooms void) and write npz grids with occ, origin_m, pitch_m."""
    from archcomplete.design_space import RESOLUTIONS
    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_house
    from archcomplete.voxels.npz import save_grid
    from archcomplete.voxels.preview import write_preview

    if resolution not in RESOLUTIONS:
        raise OptionError(f"--resolution must be one of {', '.join(map(str, RESOLUTIONS))}")
    ing, cfg = _ingest_config(config, unit, up, force)
    dropped = _drop_set(cfg, drop, keep)
    single_file = len(inputs) == 1 and out.suffix.lower() == ".npz"
    if len(inputs) > 1 and out.suffix.lower() == ".npz":
        raise OptionError("--out must be a folder when voxelising several inputs")
    failures = 0
    with _progress() as prog:
        task = prog.add_task(f"voxelising at {resolution}^3", total=len(inputs))
        for path in inputs:
            target = out if single_file else out / f"{path.stem}.npz"
            try:
                house = load_house(path, ing)
                grid = voxelize_house(house, resolution, drop=dropped)
            except InputError as exc:
                _fail(str(exc))
                failures += 1
                prog.advance(task)
                continue
            except ValueError as exc:  # e.g. every part dropped
                _fail(f"{path}: {exc}")
                failures += 1
                prog.advance(task)
                continue
            save_grid(grid, target, source=str(path), source_sha256=house.sha256)
            if preview:
                write_preview(grid, target.with_suffix(".png"), title=f"{path.name} at {resolution}^3")
            rep = grid.report
            msg = (f"{path} -> {target}: {int(grid.occ.sum())} mass voxels, {len(rep.kept)} parts kept, "
                   f"{len(rep.dropped)} dropped")
            if rep.surface_only:
                msg += f", {len(rep.surface_only)} not closed (surface only): {', '.join(rep.surface_only[:5])}"
                msg += " ..." if len(rep.surface_only) > 5 else ""
            if rep.cropped:
                msg += "; geometry outside the 48 m cube was cropped"
            if house.design_frame is not None:
                msg += "; on the design grid the file records"
            out_console.print(msg, markup=False, highlight=False)
            prog.advance(task)
    if failures:
        raise typer.Exit(1)


@app.command("preview")
@_guard
def preview_cmd(
    grid_path: Annotated[Path, typer.Argument(help="A voxel-grid .npz.")],
    out: Annotated[Path, typer.Option("--out", help="Output PNG.")] = Path("preview.png"),
) -> None:
    """Draw the three axis projections and two section cuts of a grid as a PNG."""
    from archcomplete.voxels.npz import load_grid
    from archcomplete.voxels.preview import write_preview

    grid = load_grid(grid_path)
    write_preview(grid, out, title=f"{grid_path.name}: {grid.resolution}^3, {grid.pitch_m:.4g} m voxels")
    out_console.print(f"wrote {out}")


@app.command("cleanup")
@_guard
def cleanup_cmd(
    grid_path: Annotated[Path, typer.Argument(help="A voxel-grid .npz.")],
    out: Annotated[Path, typer.Option("--out", help="Output .npz.")] = Path("clean.npz"),
    iterations: Annotated[int, typer.Option("--iterations", "-n", min=0, help="Clean-up passes (paper: 32).")] = 32,
) -> None:
    """Remove floating and sticking voxels, keeping one-voxel columns (paper Algorithm 1)."""
    from archcomplete.voxels import cleanup
    from archcomplete.voxels.npz import load_grid, save_grid

    grid = load_grid(grid_path)
    clean = cleanup(grid.occ, iterations=iterations)
    save_grid(type(grid)(clean, grid.origin_m, grid.pitch_m), out, source=str(grid_path))
    out_console.print(f"{grid_path} -> {out}: removed {int(grid.occ.sum() - clean.sum())} of "
                      f"{int(grid.occ.sum())} mass voxels", markup=False, highlight=False)


@app.command("tour")
@_guard
def tour_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/tour"),
    n: Annotated[int, typer.Option("--n", min=1, help="Procedural houses to generate.")] = 8,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    realdata: Annotated[Optional[Path], typer.Option("--realdata", help="Folder of real house files (default: ../shared/realdata if present).")] = None,
) -> None:
    """A quick tour of the data half (30 s; the main job is `make demo`): procedural houses and
    the real houses at hand, voxelised at 64^3 and 256^3 with previews, and built into a
    validated dataset store."""
    from archcomplete.tour import run_tour

    with _progress() as prog:
        task = prog.add_task("tour", total=None)

        def step(done: int, total: int, what: str) -> None:
            prog.update(task, completed=done, total=total, description=what)

        summary = run_tour(out, n=n, seed=seed, realdata=realdata, progress=step)
    table = Table(title=f"tour output in {out}")
    for col in ("house", "source", "parts kept", "mass 64^3", "mass 256^3", "seconds"):
        table.add_column(col)
    for row in summary["houses"]:
        table.add_row(row["name"], row["source"], str(row["kept"]), str(row["mass_64"]),
                      str(row["mass_256"]), f"{row['seconds']:.2f}")
    out_console.print(table)
    ds = summary["dataset"]
    out_console.print(f"dataset store {ds['store']}: {ds['houses']} house samples, {ds['chunks']} chunk pyramids, "
                      f"{ds['bytes_on_disk']:,} bytes, {'valid' if ds['valid'] else 'INVALID: ' + '; '.join(ds['problems'])}",
                      markup=False, highlight=False)
    for fail in summary["failures"] + [f"{f['source']}: {f['reason']}" for f in ds["failures"]]:
        _fail(fail)


@data_app.command("build")
@_guard
def data_build_cmd(
    sources: Annotated[Optional[list[Path]], typer.Argument(help="House files or folders (none needed with --procedural).")] = None,
    out: Annotated[str, typer.Option("--out", help="The store to write: a .zarr folder, or a URL "
                                                   "(s3://bucket/ds.zarr; see storage_schemas/README.md).")] = "dataset.zarr",
    procedural: Annotated[int, typer.Option("--procedural", min=0, help="Add N procedural houses.")] = 0,
    augment: Annotated[int, typer.Option("--augment", min=1, help="K variants per house (variant 0 is as modelled).")] = 1,
    free_angle: Annotated[bool, typer.Option("--free-angle", help="Variants also turn by a free angle (re-voxelised).")] = False,
    seed: Annotated[int, typer.Option("--seed", min=0)] = 0,
    workers: Annotated[int, typer.Option("--workers", min=1, help="Local Dask workers (processes).")] = 2,
    dask_address: Annotated[Optional[str], typer.Option("--dask-address", help="An existing Dask scheduler, e.g. tcp://HOST:8786.")] = None,
    houses_per_shard: Annotated[int, typer.Option("--houses-per-shard", min=1, help="Houses per shard (one writer each).")] = 16,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace whatever store is at --out.")] = False,
    replace_changed: Annotated[bool, typer.Option("--replace-changed", help="Replace the store only if it was built "
                                                  "from other inputs, settings or code; resume it otherwise.")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
    drop: DropOpt = None, keep: KeepOpt = None, config: ConfigOpt = None,
) -> None:
    """Build (or resume) the dataset store: houses at 64^3 and 100 chunk pyramids per house."""
    from archcomplete.dataset.build import BuildConfig, run_build

    if overwrite and replace_changed:
        raise OptionError("--overwrite (always replace) and --replace-changed (replace only another build) exclude each other")
    ing, cfg = _ingest_config(config, unit, up, force)
    build_cfg = BuildConfig(augment=augment, free_angle=free_angle, houses_per_shard=houses_per_shard, seed=seed,
                            drop=tuple(sorted(_drop_set(cfg, drop, keep))), ingest=ing)
    with _progress() as prog:
        task = prog.add_task("building shards", total=None)
        summary = run_build(sources or [], out, procedural, build_cfg, workers, dask_address,
                            "changed" if replace_changed else overwrite,
                            progress=lambda done, total: prog.update(task, completed=done, total=total))
    table = Table(title=f"dataset {out}")
    table.add_column("what")
    table.add_column("value", justify="right")
    table.add_row("houses in", str(summary["houses_in"]))
    table.add_row("houses written", str(summary["houses_valid"]))
    table.add_row("parts dropped", str(summary["parts_dropped"]))
    table.add_row("chunks written", str(summary["chunks_written"]))
    for reason, count in summary["failures_by_reason"].items():
        table.add_row(f"failed: {reason}", str(count))
    table.add_row("bytes on disk", f"{summary['bytes_on_disk']:,}")
    table.add_row("complete", "yes" if summary["complete"] else "no")
    out_console.print(table)
    for f in summary["failures"]:
        _fail(f"{f['source']}: {f['reason']}")


def _overrides(cfg, max_steps: int | None, seed: int | None, ckpt_every: int | None = None,
               log_every: int | None = None, precision: str | None = None):
    """A preset with the command line's --max-steps, --seed, --ckpt-every, --log-every and
    --precision applied."""
    given = {"max_steps": max_steps, "seed": seed, "ckpt_every": ckpt_every, "log_every": log_every,
             "precision": precision}
    return cfg.replace(**{k: v for k, v in given.items() if v is not None})


def _train_config(model: str, preset_name: str, config_file: Path | None, level: int | None = None):
    """The run's config: the resolved config file when given (what the pipeline launches
    with: the config its cache key was made of), else the named preset."""
    if config_file is not None:
        from archcomplete.train.config_file import read_train_config

        cfg = read_train_config(config_file, model)
        if level is not None and cfg.ddpm.level != level:
            raise InputError(config_file, f"a level-{cfg.ddpm.level} config, but --level {level}")
        return cfg
    from archcomplete.train.config import preset, upsampler_preset

    return upsampler_preset(preset_name, level) if model == "upsampler" else preset(model, preset_name)


def _split(data: str, holdout: int):
    """The run's split of the store (train/split.py); an unreachable store is one line."""
    from archcomplete.faults import fault_context
    from archcomplete.train.split import make_split

    with fault_context(f"store {data}", "reading", "fix that (the connection, permissions) and run the same "
                                                   "command again"):
        return make_split(data, holdout)


TrainConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="A resolved training config (JSON, as "
                                                        "RUN/train-config.json holds it) instead of --preset.")]
HoldoutOpt = Annotated[int, typer.Option("--holdout", min=0, help="Keep the store's last K valid houses (and the other "
                                         "variants of their sources) out of training; the split is recorded in the "
                                         "checkpoint and evaluation measures held-out figures on them.")]


@train_app.command("vqgan")
@_guard
def train_vqgan_cmd(
    data: DataOpt,
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    perceptual_weights: Annotated[Optional[str], typer.Option("--perceptual-weights", help="VGG-16 state dict, or 'random'.")] = None,
    seed: Annotated[Optional[int], typer.Option("--seed")] = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None,
) -> None:
    """Train the 3D Voxel VQGAN on the store's houses."""
    from archcomplete.train.engine import train
    from archcomplete.train.vqgan import vqgan_recipe

    cfg = _overrides(_train_config("vqgan", preset_name, config_file), max_steps, seed, ckpt_every, log_every,
                     precision)
    if perceptual_weights is not None:
        cfg = cfg.replace(vqgan=dataclasses.replace(cfg.vqgan, perceptual_weights=perceptual_weights))
    metrics = train(vqgan_recipe(str(data), _split(data, holdout)), cfg, out, resume=resume, init_from=init_from)
    _report_run(out, metrics)


@train_app.command("transformer")
@_guard
def train_transformer_cmd(
    data: DataOpt,
    vqgan: Annotated[Path, typer.Option("--vqgan", help="The VQGAN run whose tokens to model.")],
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    seed: Annotated[Optional[int], typer.Option("--seed")] = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None,
) -> None:
    """Train the mini-GPT on the store's houses as tokens of a VQGAN run."""
    from archcomplete.train.engine import train
    from archcomplete.train.transformer import transformer_recipe

    cfg = _overrides(_train_config("transformer", preset_name, config_file), max_steps, seed, ckpt_every, log_every,
                     precision)
    metrics = train(transformer_recipe(str(data), str(vqgan), str(out), _split(data, holdout)), cfg, out,
                    resume=resume, init_from=init_from)
    _report_run(out, metrics)


@train_app.command("upsampler")
@_guard
def train_upsampler_cmd(
    level: Annotated[int, typer.Option("--level", help="1 (8->16), 2 (16->32) or 3 (32->64).")],
    data: DataOpt,
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    seed: Annotated[Optional[int], typer.Option("--seed")] = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None,
) -> None:
    """Train one stage-2 level (a 3D conditional DDPM) on the store's chunk pyramids."""
    from archcomplete.train.engine import train
    from archcomplete.train.upsampler import upsampler_recipe

    if level not in (1, 2, 3):
        raise OptionError(f"--level must be 1, 2 or 3, got {level}")
    cfg = _overrides(_train_config("upsampler", preset_name, config_file, level), max_steps, seed, ckpt_every,
                     log_every, precision)
    metrics = train(upsampler_recipe(str(data), _split(data, holdout)), cfg, out, resume=resume,
                    init_from=init_from)
    _report_run(out, metrics)


def _report_run(run: Path, metrics: dict) -> None:
    """One line with the last step's metrics, from rank 0 only under torchrun."""
    import os

    if os.environ.get("RANK", "0") != "0":
        return
    shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if k in ("loss", "rec", "iou", "codes_used", "lr"))
    out_console.print(f"{run}: step {int(metrics.get('step', 0))}, {shown}", markup=False, highlight=False)


@app.command("encode")
@_guard
def encode_cmd(
    grid_path: Annotated[Path, typer.Argument(help="A 64^3 voxel-grid .npz.")],
    run: Annotated[Path, typer.Option("--run", help="A VQGAN run.")],
    out: Annotated[Path, typer.Option("--out", help="Output .npy of 512 token ids.")] = Path("tokens.npy"),
) -> None:
    """Encode a 64^3 grid to its 512 tokens (z, y, x raster order)."""
    import numpy as np

    from archcomplete.apps.decoding import encode_design, vqgan_grid
    from archcomplete.formats.tokens import write_tokens
    from archcomplete.train.inference import load_vqgan

    ids = encode_design(load_vqgan(run), vqgan_grid(grid_path))
    out = write_tokens(out, ids)
    out_console.print(f"{grid_path} -> {out}: {len(np.unique(ids))} distinct codes of 512 tokens")


@app.command("decode")
@_guard
def decode_cmd(
    tokens: Annotated[Path, typer.Argument(help="A .npy of 512 token ids.")],
    run: Annotated[Path, typer.Option("--run", help="A VQGAN run.")],
    out: Annotated[Path, typer.Option("--out", help="Output .npz grid.")] = Path("decoded.npz"),
) -> None:
    """Decode 512 tokens to a 64^3 grid (threshold 0.5)."""
    from archcomplete.apps.decoding import decode_token_file
    from archcomplete.train.inference import load_vqgan
    from archcomplete.voxels.npz import save_grid

    grid = decode_token_file(load_vqgan(run), tokens)
    save_grid(grid, out, source=str(tokens))
    out_console.print(f"{tokens} -> {out}: {int(grid.occ.sum())} mass voxels")


@app.command("reconstruct")
@_guard
def reconstruct_cmd(
    grid_path: Annotated[Path, typer.Argument(help="A 64^3 voxel-grid .npz.")],
    run: Annotated[Path, typer.Option("--run", help="A VQGAN run.")],
    out: Annotated[Path, typer.Option("--out", help="Output .npz grid.")] = Path("reconstruction.npz"),
) -> None:
    """Encode, decode and threshold a grid; print the IoU with the input."""
    from archcomplete.apps.decoding import reconstruct, vqgan_grid
    from archcomplete.train.inference import load_vqgan
    from archcomplete.voxels.npz import save_grid

    rec, iou = reconstruct(load_vqgan(run), vqgan_grid(grid_path))
    save_grid(rec, out, source=str(grid_path))
    out_console.print(f"{grid_path} -> {out}: IoU {iou:.3f}")


RunOpt = Annotated[str, typer.Option("--run", help="A transformer run (it knows its VQGAN); pretrained: the shipped one.")]
NOpt = Annotated[int, typer.Option("--n", min=1, max=10_000, help="Results to generate.")]
OutDirOpt = Annotated[Path, typer.Option("--out", help="Output folder.")]
TopKOpt = Annotated[Optional[int], typer.Option("--top-k", min=1, help="Sample among the k likeliest codes "
                                                                         "(the evaluation's default too).")]
SeedOpt = Annotated[int, typer.Option("--seed")]
UpsamplersOpt = Annotated[Optional[str], typer.Option("--upsamplers", help="Upsampler runs for --detail, comma-separated "
                                                                             "(default: pretrained, the shipped levels).")]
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

    runs = load_upsamplers(upsamplers or "pretrained")
    level_chain(runs, 64, detail)      # refuse a chain that cannot reach --detail before any work
    return runs


def _design_input(spec: str):
    from archcomplete.apps.inputs import load_voxel_input

    grid = load_voxel_input(spec, 64)
    if grid.resolution != 64:
        from archcomplete.errors import InputError

        raise InputError(spec, f"a {grid.resolution}^3 grid; the applications take 64^3 designs")
    return grid.occ


def _finish(app_name: str, grids, ids, out: Path, params: dict, ups, detail, sidecar=None, ifc: bool = False) -> None:
    from archcomplete.apps.designs import write_results

    write_results(grids, ids, out, app_name, params, ups, detail, sidecar_name=sidecar, ifc=ifc)
    empty = sum(1 for g in grids if not g.any())
    out_console.print(f"wrote {len(grids)} {app_name} results to {out}" + (f" ({empty} empty)" if empty else ""),
                      markup=False, highlight=False)


@app.command("sample")
@_guard
def sample_cmd(
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("samples"), top_k: TopKOpt = DEFAULT_TOP_K,
    seed: SeedOpt = 0,
    cleanup_iterations: Annotated[int, typer.Option("--cleanup", min=0, help="Clean-up passes.")] = 32,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Unconditional synthesis: sample tokens, decode, clean up; npz grids, .vox, .glb and previews."""
    from archcomplete.apps import designs

    ups = _detail_runs(upsamplers, detail)
    models = designs.Models(run)
    grids, ids = designs.sample(models, n, top_k, seed, cleanup_iterations)
    _finish("sample", grids, ids, out, {"run": str(run), "n": n, "top_k": top_k, "seed": seed,
                                        "cleanup": cleanup_iterations, "vqgan_run": models.vqgan_run}, ups, detail,
            sidecar="samples.json", ifc=ifc)


@app.command("complete")
@_guard
def complete_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A partial design: mesh, IFC, .vox, .gox or npz.")],
    run: RunOpt = "pretrained",
    keep: Annotated[str, typer.Option("--keep", help="half-z (the lower half: a prefix of the token order, as the "
                                                     "paper), half-x, half-y or a token box Z0:Z1,Y0:Y1,X0:X1 "
                                                     "(cells 0-8).")] = DEFAULT_KEEP,
    n: NOpt = 4, out: OutDirOpt = Path("completions"), top_k: TopKOpt = DEFAULT_TOP_K, seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Shape completion: the observed part's tokens kept, the rest sampled."""
    from archcomplete.apps import designs

    designs.keep_cells(keep)
    ups = _detail_runs(upsamplers, detail)
    occ = _design_input(input_spec)
    models = designs.Models(run)
    grids, ids = designs.complete(models, occ, keep, n, top_k, seed)
    _finish("complete", grids, ids, out, {"run": str(run), "input": input_spec, "input_sha256": designs._sha(input_spec),
                                          "keep": keep, "n": n, "top_k": top_k, "seed": seed}, ups, detail, ifc=ifc)


@app.command("plan")
@_guard
def plan_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A plan: .vox/.gox (as Goxel saves it), an npz "
                                                                    "of any flat [z, y, x] box with its pitch_m, or a "
                                                                    "black-and-white PNG.")],
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("plans"), top_k: TopKOpt = DEFAULT_TOP_K,
    seed: SeedOpt = 0,
    scale: Annotated[float, typer.Option("--scale", min=0.01, max=10.0, help="PNG: metres per pixel.")] = 0.75,
    height: Annotated[int, typer.Option("--height", min=1, max=8, help="PNG: voxel layers of the plan.")] = 1,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Plan-drawing completion: a plan on the floor of the design space, completed to houses."""
    from archcomplete.apps import designs

    ups = _detail_runs(upsamplers, detail)
    plan_grid = designs.load_plan(input_spec, scale, height)
    models = designs.Models(run)
    grids, ids, cells = designs.plan(models, plan_grid, n, top_k, seed)
    _finish("plan", grids, ids, out, {"run": str(run), "input": input_spec, "input_sha256": designs._sha(input_spec),
                                      "kept_cells": int(cells.sum()), "n": n, "top_k": top_k, "seed": seed,
                                      "scale_m": scale, "height": height}, ups, detail, ifc=ifc)


@app.command("interpolate")
@_guard
def interpolate_cmd(
    a: Annotated[str, typer.Argument(metavar="A", help="First parent design.")],
    b: Annotated[str, typer.Argument(metavar="B", help="Second parent design.")],
    run: RunOpt = "pretrained", n: NOpt = 4, out: OutDirOpt = Path("interpolations"), seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Genetic interpolation: uniform crossover (p = 0.5) of two designs' tokens."""
    from archcomplete.apps import designs

    ups = _detail_runs(upsamplers, detail)
    occ_a, occ_b = _design_input(a), _design_input(b)
    models = designs.Models(run)
    grids, ids = designs.interpolate(models, occ_a, occ_b, n, seed)
    _finish("interpolate", grids, ids, out, {"run": str(run), "a": a, "b": b, "a_sha256": designs._sha(a),
                                             "b_sha256": designs._sha(b), "n": n, "seed": seed, "p": 0.5}, ups, detail, ifc=ifc)


@app.command("vary")
@_guard
def vary_cmd(
    a: Annotated[str, typer.Argument(metavar="A", help="The design to vary.")],
    run: RunOpt = "pretrained", swaps: Annotated[int, typer.Option("--swaps", min=1, max=100_000)] = 128,
    n: NOpt = 4, out: OutDirOpt = Path("variations"), seed: SeedOpt = 0,
    upsamplers: UpsamplersOpt = None, detail: DetailOpt = None, ifc: IfcOpt = False,
) -> None:
    """Genetic variation: swap mutation of token pairs."""
    from archcomplete.apps import designs

    ups = _detail_runs(upsamplers, detail)
    occ = _design_input(a)
    models = designs.Models(run)
    grids, ids = designs.vary(models, occ, swaps, n, seed)
    _finish("vary", grids, ids, out, {"run": str(run), "a": a, "a_sha256": designs._sha(a), "swaps": swaps, "n": n,
                                      "seed": seed}, ups, detail, ifc=ifc)


@app.command("detail")
@_guard
def detail_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="A 64^3 npz grid, STORE.zarr#N, or a house file.")],
    upsamplers: Annotated[str, typer.Option("--upsamplers", help="Upsampler runs, comma-separated (levels 1,2,3); "
                                                                 "pretrained: the shipped levels.")] = "pretrained",
    to: Annotated[int, typer.Option("--to", help="128, 256 or 512.")] = 512,
    out: Annotated[Path, typer.Option("--out", help="OUT.npz or OUT.zarr.")] = Path("detailed.zarr"),
    steps: Annotated[Optional[int], typer.Option("--steps", min=1, help="DDIM steps (default: the run's).")] = None,
    fusion: Annotated[str, typer.Option("--fusion", help="average (the paper) or gaussian (per-step).")] = "average",
    sampler_kind: Annotated[str, typer.Option("--sampler", help="ddim or ddpm (all T steps).")] = "ddim",
    eta: Annotated[Optional[float], typer.Option("--eta", min=0.0, help="DDIM eta, 0 deterministic (default: the run's).")] = None,
    batch: Annotated[int, typer.Option("--batch", min=1, max=1024, help="Patches per network call.")] = 8,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    dense: Annotated[bool, typer.Option("--dense", help="Also run patches whose input is empty.")] = False,
    preview: Annotated[Optional[Path], typer.Option("--preview", help="Also write a PNG preview.")] = None,
    device: Annotated[str, typer.Option("--device", help="cpu or cuda.")] = "cpu",
    ifc: Annotated[bool, typer.Option("--ifc", help="Also write the result as IFC4 beside OUT (OUT.ifc).")] = False,
) -> None:
    """Detail a coarse design: 64^3 -> 128^3 -> 256^3 -> 512^3 with the stage-2 levels."""
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.models.diffusion import Sampler
    from archcomplete.store.detail import write_detail
    from archcomplete.train.inference import load_upsamplers
    from archcomplete.upsample.hierarchy import detail, stats_table

    if out.suffix.lower() not in (".npz", ".zarr"):
        raise OptionError(f"--out must end in .npz or .zarr, got {out.name}")
    grid = load_voxel_input(input_spec, 64)
    runs = load_upsamplers(upsamplers, device)
    sampler = None   # each level's own default, unless the options say otherwise
    if steps is not None or eta is not None or sampler_kind != "ddim":
        sampler = Sampler(sampler_kind, steps or runs[0].train.sample_steps,
                          runs[0].train.sample_eta if eta is None else eta)
    with _progress() as prog:
        tasks: dict[int, object] = {}

        def report(level: int, done: int, total: int) -> None:
            if level not in tasks:
                tasks[level] = prog.add_task(f"level {level}", total=total)
            prog.update(tasks[level], completed=done)

        result, stats = detail(grid, runs, to, sampler, fusion, batch, seed, not dense, device, report)
    meta = {"upsamplers": [str(r.path) for r in runs], "fusion": fusion, "seed": seed,
            "sampler": sampler_kind, "steps": steps, "eta": eta, "levels": stats_table(stats)}
    from archcomplete.faults import fault_context

    with fault_context(f"detail {out}", f"writing the {result.resolution}^3 result",
                       "nothing was left half-written; free space or choose another --out and run the same "
                       "command again"):
        write_detail(result, out, str(input_spec), meta)
    if ifc:
        from archcomplete.apps.provenance import detail_properties, provenance_of
        from archcomplete.formats.ifc_export import write_ifc

        summary = write_ifc(result, out.with_suffix(".ifc"), detail_properties(meta, provenance_of(input_spec)))
        out_console.print(f"{out.with_suffix('.ifc')}: {summary.line()}", markup=False, highlight=False, soft_wrap=True)
    if preview is not None:
        from archcomplete.voxels.preview import write_preview

        write_preview(result, preview, title=f"{input_spec} at {result.resolution}^3")
    for st in stats:
        out_console.print(f"level {st.coarse_size}^3 -> {2 * st.coarse_size}^3: {st.denoised} of {st.patches} patches "
                          f"denoised, {st.skipped} skipped (empty input), {st.seconds:.1f} s", markup=False)
    out_console.print(f"{input_spec} -> {out}: {result.resolution}^3, {int(result.occ.sum())} mass voxels",
                      markup=False, highlight=False)


@app.command("evaluate")
@_guard
def evaluate_cmd(
    data: Annotated[str, typer.Option("--data", help="The dataset store (its houses are the references): a path "
                                                     "or a URL (s3://bucket/ds.zarr).")],
    runs: Annotated[str, typer.Option("--runs", help="Run folders, comma-separated: a transformer run (it knows its "
                                                     "VQGAN) and optionally upsampler runs; pretrained: the shipped "
                                                     "transformer and levels.")] = "pretrained",
    out: Annotated[Path, typer.Option("--out", help="Report folder.")] = Path("evaluation"),
    samples: Annotated[int, typer.Option("--samples", min=2, max=10_000, help="Generated shapes.")] = 256,
    refs: Annotated[int, typer.Option("--refs", min=2, max=10_000, help="Reference houses from the store.")] = 256,
    points: Annotated[int, typer.Option("--points", min=16, max=100_000)] = 2048,
    completion_inputs: Annotated[int, typer.Option("--completion-inputs", min=0)] = 8,
    completions: Annotated[int, typer.Option("--completions", min=2, help="k completions per input.")] = 10,
    keep: Annotated[str, typer.Option("--keep", help="Observed part: half-z (a prefix of the token order, as the "
                                                     "paper), half-x, half-y or Z0:Z1,Y0:Y1,X0:X1.")] = DEFAULT_KEEP,
    top_k: TopKOpt = DEFAULT_TOP_K,
    seed: Annotated[int, typer.Option("--seed")] = 0,
    memory: Annotated[bool, typer.Option("--memory", help="Add the training-memory table (paper Table 3).")] = False,
) -> None:
    """The paper's metrics (COV, MMD, 1-NNA; UHD, TMD; novelty; IoU) as a Markdown + HTML report."""
    from archcomplete.apps.completion import keep_cells
    from archcomplete.evaluate.report import write_report
    from archcomplete.evaluate.suite import EvalConfig, evaluate_models
    from archcomplete.pretrained import UPSAMPLERS, run_folder
    from archcomplete.train.checkpoint import load_checkpoint

    keep_cells(keep)   # refuse a bad --keep before any work
    gpt_run, ups = None, []
    named = [x.strip() for x in runs.split(",") if x.strip()]
    named = sum(([f"pretrained:{m}" for m in ("transformer", *UPSAMPLERS)] if x == "pretrained" else [x]
                 for x in named), [])
    for r in named:
        r = str(run_folder(r, "transformer"))
        kind = load_checkpoint(Path(r) / "checkpoint.pt").get("kind")
        if kind == "transformer":
            if gpt_run is not None:
                raise OptionError(f"--runs names two transformer runs: {gpt_run} and {r}")
            gpt_run = r
        elif kind == "upsampler":
            ups.append(r)
        elif kind != "vqgan":   # a VQGAN run is known through its transformer
            raise OptionError(f"{r}: a {kind} run cannot be evaluated")
    if gpt_run is None:
        raise OptionError("--runs must include a transformer run")
    cfg = EvalConfig(samples=samples, refs=refs, points=points, completion_inputs=completion_inputs,
                     completions=completions, keep=keep, top_k=top_k, seed=seed)
    tables = evaluate_models(gpt_run, data, out, cfg, ups,
                             progress=lambda msg: err_console.print(f"evaluate: {msg}", markup=False))
    if memory:
        from archcomplete.evaluate.memory import memory_table
        from archcomplete.train.config import upsampler_preset

        shapes = {lv: upsampler_preset("paper", lv).ddpm.shape for lv in (1, 2, 3)}
        tables["memory"] = memory_table(shapes, progress=lambda msg: err_console.print(f"memory: {msg}", markup=False))
    paths = write_report(tables, out)
    u = tables.get("unconditional") or {}
    c = tables["completion"]
    mmd = u.get("mmd")
    out_console.print(f"COV {100 * u.get('cov', float('nan')):.1f} %, MMD {'–' if mmd is None else f'{mmd:.4g}'}, "
                      f"1-NNA {100 * u.get('nna', float('nan')):.1f} % ({u.get('empty', 0)} of {u.get('samples', 0)} "
                      f"samples empty); UHD {c['uhd']}, TMD {c['tmd']} on {c['inputs']} unseen houses", markup=False)
    out_console.print(f"report: {paths['markdown']} and {paths['html']}", markup=False)


@app.command("convert")
@_guard
def convert_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="npz, .vox, .gox, OUT.zarr, STORE.zarr#N or a house file.")],
    out: Annotated[Path, typer.Option("--out", help="OUT.npz, .zarr, .vox, .glb, .obj, .ply, .ifc or .png.")],
    smooth: Annotated[bool, typer.Option("--smooth", help="Meshes: marching cubes instead of voxel faces.")] = False,
    resolution: Annotated[Optional[int], typer.Option("--resolution", help="Grid for house files (64) and .vox/.gox "
                                                                           "models (default: the smallest that fits).")] = None,
) -> None:
    """Convert between voxel grids, voxel-editor files, meshes and previews."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.design_space import RESOLUTIONS

    if resolution is not None and resolution not in RESOLUTIONS:
        raise OptionError("--resolution must be 64, 128, 256 or 512")
    grid = load_voxel_input(input_spec, resolution)
    out_console.print(f"{input_spec} -> {out}: {grid.resolution}^3 at {grid.pitch_m:g} m, "
                      f"{int(grid.occ.sum())} mass voxels", markup=False, highlight=False)
    if out.suffix.lower() == ".ifc":
        from archcomplete.apps.provenance import provenance_of
        from archcomplete.formats.ifc_export import write_ifc

        out_console.print(write_ifc(grid, out, provenance_of(input_spec)).line(), markup=False, highlight=False,
                          soft_wrap=True)
        return
    export_grid(grid, out, source=str(input_spec), smooth=smooth, title=f"{input_spec}")


@app.command("validate")
@_guard
def validate_cmd(
    store: Annotated[str, typer.Argument(help=StoreHelp)],
    sample: Annotated[int, typer.Option("--sample", min=1, help="Chunks checked for containment.")] = 256,
) -> None:
    """Check a store's metadata, shapes, dtypes, chunking and containment; name what is wrong."""
    from archcomplete.faults import fault_context
    from archcomplete.store.validate import validate_store

    with fault_context(f"store {store}", "reading", "fix that (the connection, permissions) and run it again"):
        problems = validate_store(store, sample=sample)
    for p in problems:
        err_console.print(f"invalid: {p}", markup=False)
    if problems:
        raise typer.Exit(1)
    out_console.print(f"{store}: valid")


def main() -> None:
    app()


if __name__ == "__main__":
    main()
