"""House files and grids: procedural houses, parts, voxelise, preview, clean-up, convert."""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.table import Table

from archcomplete.cli.common import (
    ConfigOpt,
    DropOpt,
    ForceOpt,
    GridOutputHelp,
    KeepOpt,
    UnitOpt,
    UpOpt,
    drop_set,
    fail,
    guard,
    house_ingest,
    ingest_config,
    note,
    out_console,
    print_table,
    progress_bar,
)
from archcomplete.errors import InputError, OptionError
from archcomplete.files import check_output_place, refuse_overwriting_input
from archcomplete.seeds import SEED_MAX
from archcomplete.voxels.regularise import CLEANUP_PASSES

commands = typer.Typer()

GRID_INPUT_HELP = "A voxel grid: npz, OUT.zarr, .vox, .gox, STORE.zarr#N or a house file (voxelised at 64^3)."

houses_app = typer.Typer(no_args_is_help=True, help="Procedural houses (the embedded default data).")


@houses_app.command("generate")
@guard
def houses_generate(
    n: Annotated[int, typer.Option("--n", "-n", min=1, max=100_000, help="Number of houses.")] = 8,
    seed: Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX, help="Seed; house i depends on (seed, i) only.")] = 0,
    out: Annotated[Path, typer.Option("--out", help="Output folder for house_SSSS_IIII.glb and houses.json.")] = Path("houses"),
) -> None:
    """Write N varied procedural houses as GLB files with named parts."""
    from archcomplete.geometry.procedural import generate_houses

    check_output_place(out, folder=True)
    with progress_bar() as prog:
        task = prog.add_task("generating houses", total=n)
        paths = generate_houses(n, seed, out, progress=lambda k: prog.update(task, completed=k))
    out_console.print(f"wrote {len(paths)} houses to {out}")


def house_inputs(inputs: list[Path]) -> tuple[list[Path], int]:
    """(the house files ``inputs`` name, folders expanded as data build expands them, each
    once; how many inputs failed): a folder without a house file is one line and fails
    alone, so a batch carries on."""
    from archcomplete.geometry.ingest import house_sources

    found: list[Path] = []
    failures = 0
    for given in inputs:
        try:
            found += house_sources([given])
        except InputError as exc:
            fail(str(exc))
            failures += 1
    return house_sources(found), failures


@commands.command("parts")
@guard
def parts_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="House files (OBJ, glTF/GLB, PLY, STL, OFF, IFC), or folders "
                                                      "of them.")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list of parts.")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
    drop: DropOpt = None, keep: KeepOpt = None, config: ConfigOpt = None,
) -> None:
    """List each file's parts: label, faces, closedness and whether voxelising keeps them."""
    from archcomplete.geometry.ingest import load_house

    ing, cfg = ingest_config(config, unit, up, force)
    dropped = drop_set(cfg, drop, keep)
    several = len(inputs) > 1 or any(p.is_dir() for p in inputs)
    inputs, failures = house_inputs(inputs)
    rows = []
    for path in inputs:
        try:
            house = load_house(path, ing)
        except InputError as exc:
            fail(str(exc))
            failures += 1
            continue
        for line in house.notes:
            note(f"{path}: {line}")
        for p in house.parts:
            row = {"name": p.name, "label": p.label, "faces": p.faces, "closed": p.closed,
                   "action": "dropped" if p.label in dropped else "kept"}
            if several:
                row["file"] = str(path)
            rows.append(row)
        if not as_json:
            table = Table(title=str(path))
            for col in ("name", "label", "faces", "closed", "action"):
                table.add_column(col, justify="right" if col == "faces" else "left")
            for p in house.parts:
                table.add_row(p.name, p.label, str(p.faces), "yes" if p.closed else "no (surface only)",
                              "dropped" if p.label in dropped else "kept")
            print_table(table)
    if as_json:
        sys.stdout.write(json.dumps(rows, indent=1) + "\n")
    if failures:
        raise typer.Exit(1)


@commands.command("voxelize")
@guard
def voxelize_cmd(
    inputs: Annotated[list[Path], typer.Argument(help="House files to voxelise, or folders of them (searched "
                                                      "recursively, as data build does).")],
    resolution: Annotated[Optional[int], typer.Option("--resolution", "-r", help="64, 128, 256 or 512 over the 48 m "
                                                                             "cube (default: the config's, or 64).")] = None,
    out: Annotated[Path, typer.Option("--out", help="OUT.npz for one input, or a folder for several.")] = Path("voxels"),
    preview: Annotated[bool, typer.Option("--preview", help="Also write a PNG preview beside each npz.")] = False,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
    drop: DropOpt = None, keep: KeepOpt = None, config: ConfigOpt = None,
) -> None:
    """Voxelise house files solid (rooms void) and write npz grids with occ, origin_m, pitch_m."""
    from archcomplete.apps.export import SUFFIXES
    from archcomplete.design_space import RESOLUTIONS
    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_house
    from archcomplete.voxels.npz import save_grid
    from archcomplete.voxels.preview import write_preview

    if resolution is not None and resolution not in RESOLUTIONS:
        raise OptionError(f"--resolution must be one of {', '.join(map(str, RESOLUTIONS))}")
    ing, cfg = ingest_config(config, unit, up, force)
    resolution = resolution or cfg.voxelize.resolution   # the config's was read and not used
    dropped = drop_set(cfg, drop, keep)
    given = inputs
    inputs, failures = house_inputs(given)
    folders = any(p.is_dir() for p in given)
    if (len(given) > 1 or folders) and out.suffix.lower() == ".npz" and inputs:
        raise OptionError("--out must be a folder when voxelising several inputs or a folder")
    if out.suffix.lower() in set(SUFFIXES) - {".npz"}:     # a folder named house.vox was made, npz inside
        raise OptionError(f"--out {out.name}: voxelize writes npz grids (--out OUT.npz, or a folder); "
                          f"`archcomplete convert HOUSE --out {out.name}` writes {out.suffix.lower()}")
    single_file = len(inputs) == 1 and not folders and out.suffix.lower() == ".npz"
    check_output_place(out, folder=not single_file)
    targets = {path: out if single_file else out / f"{path.stem}.npz" for path in inputs}
    seen: dict[Path, Path] = {}
    for path, target in targets.items():         # before any work: a batch must not overwrite its own results
        if target in seen:
            raise OptionError(f"{seen[target]} and {path} would both be written to {target}: voxelise them into "
                              "separate --out folders, or rename one")
        seen[target] = path
    with progress_bar() as prog:
        task = prog.add_task(f"voxelising at {resolution}^3", total=len(inputs))
        for path in inputs:
            target = targets[path]
            try:
                house = load_house(path, ing)
                grid = voxelize_house(house, resolution, drop=dropped)
            except InputError as exc:
                fail(str(exc))
                failures += 1
                prog.advance(task)
                continue
            except ValueError as exc:  # e.g. every part dropped
                fail(f"{path}: {exc}")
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
            for warning in house.warnings:
                note(f"{path}: {warning}")
            prog.advance(task)
    if failures:
        raise typer.Exit(1)


@commands.command("preview")
@guard
def preview_cmd(
    grid_path: Annotated[str, typer.Argument(metavar="INPUT", help=GRID_INPUT_HELP)],
    out: Annotated[Path, typer.Option("--out", help="Output PNG.")] = Path("preview.png"),
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Draw the three axis projections and two section cuts of a grid as a PNG."""
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.voxels.preview import write_preview

    if out.suffix.lower() != ".png":       # PNG bytes were written under any name (a pv.jpg was a PNG)
        raise OptionError(f"--out {out.name}: a preview is a PNG; give a name ending in .png")
    check_output_place(out, folder=False)   # never into a store; refused before the input is read
    refuse_overwriting_input(out, grid_path)
    grid = load_voxel_input(grid_path, None, house_ingest(unit, up, force), say=note)
    write_preview(grid, out, title=f"{Path(grid_path).name}: {grid.resolution}^3, {grid.pitch_m:.4g} m voxels")
    out_console.print(f"wrote {out}")


@commands.command("cleanup")
@guard
def cleanup_cmd(
    grid_path: Annotated[str, typer.Argument(metavar="INPUT", help=GRID_INPUT_HELP)],
    out: Annotated[Path, typer.Option("--out", help=GridOutputHelp)] = Path("clean.npz"),
    iterations: Annotated[int, typer.Option("--iterations", "-n", min=0, help="Clean-up passes (paper: 32).")] = CLEANUP_PASSES,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Remove floating and sticking voxels, keeping one-voxel columns (paper Algorithm 1)."""
    from archcomplete.apps.export import check_grid_output, write_grid_output
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.voxels import cleanup

    check_grid_output(out, grid_path)
    grid = load_voxel_input(grid_path, None, house_ingest(unit, up, force), say=note)
    clean = cleanup(grid.occ, iterations=iterations)
    write_grid_output(type(grid)(clean, grid.origin_m, grid.pitch_m), out, grid_path)
    out_console.print(f"{grid_path} -> {out}: removed {int(grid.occ.sum() - clean.sum())} of "
                      f"{int(grid.occ.sum())} mass voxels", markup=False, highlight=False)


@commands.command("convert")
@guard
def convert_cmd(
    input_spec: Annotated[str, typer.Argument(metavar="INPUT", help="npz, .vox, .gox, OUT.zarr, STORE.zarr#N or a house file.")],
    out: Annotated[Path, typer.Option("--out", help="OUT.npz, .zarr, .vox, .glb, .obj, .ply, .ifc or .png.")],
    smooth: Annotated[bool, typer.Option("--smooth", help="Meshes: marching cubes instead of voxel faces.")] = False,
    resolution: Annotated[Optional[int], typer.Option("--resolution", help="Grid for house files (default: 64, or the "
                                                                           "grid a file archcomplete wrote records) and "
                                                                           ".vox/.gox models (the smallest that fits).")] = None,
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Convert between voxel grids, voxel-editor files, meshes and previews."""
    from archcomplete.apps.export import check_grid_output, export_grid, require_mass
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.design_space import RESOLUTIONS

    if resolution is not None and resolution not in RESOLUTIONS:
        raise OptionError("--resolution must be 64, 128, 256 or 512")
    check_grid_output(out, input_spec)   # an unknown format was refused only after the input was read (an IFC: minutes)
    grid = load_voxel_input(input_spec, resolution, house_ingest(unit, up, force), say=note)
    suffix = out.suffix.lower()
    require_mass(grid, input_spec, suffix)
    written = None
    if suffix == ".ifc":
        from archcomplete.apps.provenance import provenance_of
        from archcomplete.formats.ifc_export import write_ifc

        written = write_ifc(grid, out, provenance_of(input_spec))
    else:
        export_grid(grid, out, source=str(input_spec), smooth=smooth, title=f"{input_spec}")
    # said once the file is there: a refused output place or format prints only its error
    out_console.print(f"{input_spec} -> {out}: {grid.resolution}^3 at {grid.pitch_m:g} m, "
                      f"{int(grid.occ.sum())} mass voxels", markup=False, highlight=False)
    if written is not None:
        out_console.print(written.line(), markup=False, highlight=False, soft_wrap=True)
