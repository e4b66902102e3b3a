"""The dataset store: build, validate, and the quick tour of the data half."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from archcomplete.cli.common import (
    ConfigOpt,
    DropOpt,
    ForceOpt,
    KeepOpt,
    SeedOpt,
    StoreHelp,
    UnitOpt,
    UpOpt,
    counting,
    drop_set,
    err_console,
    fail,
    guard,
    ingest_config,
    note,
    out_console,
    print_table,
    progress_bar,
)
from archcomplete.errors import InputError, OptionError

commands = typer.Typer()
data_app = typer.Typer(no_args_is_help=True, help="The training dataset: a schema'd, sharded Zarr store.")


@commands.command("tour")
@guard
def tour_cmd(
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out/tour"),
    n: Annotated[int, typer.Option("--n", "-n", min=1, help="Procedural houses to generate.")] = 8,
    seed: SeedOpt = 0,
    realdata: Annotated[Optional[Path], typer.Option("--realdata", help="Folder of real house files (default: ../shared/realdata if present).")] = None,
) -> None:
    """A quick tour of the data half in 30 s (the main job is make demo).

    Procedural houses and the real houses at hand, voxelised at 64^3 and 256^3 with previews,
    and built into a validated dataset store."""
    from archcomplete.tour import run_tour

    with progress_bar() as prog:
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
    print_table(table)
    ds = summary["dataset"]
    out_console.print(f"dataset store {ds['store']}: {ds['houses']} house samples, {ds['chunks']} chunk pyramids, "
                      f"{ds['bytes_on_disk']:,} bytes, {'valid' if ds['valid'] else 'INVALID: ' + '; '.join(ds['problems'])}",
                      markup=False, highlight=False)
    for failure in summary["failures"] + [f"{f['source']}: {f['reason']}" for f in ds["failures"]]:
        fail(failure)


@data_app.command("build")
@guard
def data_build_cmd(
    sources: Annotated[Optional[list[Path]], typer.Argument(help="House files or folders (none needed with --procedural).")] = None,
    out: Annotated[str, typer.Option("--out", help="The store to write: a .zarr folder, or a URL "
                                                   "(s3://bucket/ds.zarr; see storage_schemas/README.md).")] = "dataset.zarr",
    procedural: Annotated[int, typer.Option("--procedural", min=0, help="Add N procedural houses.")] = 0,
    augment: Annotated[int, typer.Option("--augment", min=1, help="K variants per house (variant 0 is as modelled).")] = 1,
    free_angle: Annotated[bool, typer.Option("--free-angle", help="Variants also turn by a free angle (re-voxelised).")] = False,
    seed: SeedOpt = 0,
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
    ing, cfg = ingest_config(config, unit, up, force)
    if config is not None and cfg.voxelize.resolution != 64:
        raise InputError(config, f"[voxelize] resolution = {cfg.voxelize.resolution} is voxelize's grid; a store's "
                                 "houses are 64^3 and its chunks 8^3 to 64^3 (the paper's), so data build takes none")
    build_cfg = BuildConfig(augment=augment, free_angle=free_angle, houses_per_shard=houses_per_shard, seed=seed,
                            drop=tuple(sorted(drop_set(cfg, drop, keep))), ingest=ing)
    with progress_bar() as prog:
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
    print_table(table)
    for f in summary["failures"]:
        fail(f"{f['source']}: {f['reason']}")
    for w in summary["warnings"]:
        note(f"{w['source']}: {w['warning']}")
    if summary["houses_valid"] == 0:   # a store of no house trains nothing: not a success
        fail(f"{out}: no house was written: every source failed (above); fix them and build again with "
             "--replace-changed (the store records each failure)")
        raise typer.Exit(1)


@commands.command("validate")
@guard
def validate_cmd(
    store: Annotated[str, typer.Argument(help=StoreHelp)],
    sample: Annotated[Optional[int], typer.Option("--sample", min=1, show_default=False,
                                               help="Chunks read for the data checks (containment, windows), "
                                                    "in blocks of rows spread over the store [default: 256].")] = None,
    every: Annotated[bool, typer.Option("--all", help="Read every chunk, not a sample: after a copy, or to find the "
                                                      "one chunk that is wrong (a paper-scale store is 45 GB of "
                                                      "voxels, read a house at a time).")] = False,
) -> None:
    """Check a store's metadata, shapes, dtypes, chunking and containment; name what is wrong."""
    from archcomplete.faults import fault_context
    from archcomplete.files import store_row
    from archcomplete.store.validate import validate_store

    if every and sample is not None:
        raise OptionError("--all reads every chunk and --sample some of them: give one")
    row = store_row(store)
    if row is not None and not Path(store).exists():    # it said "no such store"
        raise OptionError(f"{store} names house {row[1]} of {row[0]}; validate checks a whole store: "
                          f"archcomplete validate {row[0]}")
    with (fault_context(f"store {store}", "reading", "fix that (the connection, permissions) and run it again"),
          progress_bar() as prog):
        problems = validate_store(store, sample=None if every else (sample or 256), count=counting(prog))
    for p in problems:
        err_console.print(f"invalid: {p}", markup=False)
    if problems:
        raise typer.Exit(1)
    out_console.print(f"{store}: valid")
