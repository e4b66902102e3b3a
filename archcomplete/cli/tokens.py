"""A VQGAN run's commands on single designs: encode to tokens, decode, reconstruct."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from archcomplete.cli.common import ForceOpt, GridOutputHelp, UnitOpt, UpOpt, guard, house_ingest, note, out_console
from archcomplete.files import check_output_place

commands = typer.Typer()


RunOpt = Annotated[str, typer.Option("--run", help="A VQGAN run; pretrained: the shipped one.")]


@commands.command("encode")
@guard
def encode_cmd(
    grid_path: Annotated[str, typer.Argument(metavar="INPUT", help="A 64^3 design: npz, .vox, .gox, STORE.zarr#N "
                                                                   "or a house file.")],
    run: RunOpt = "pretrained",
    out: Annotated[Path, typer.Option("--out", help="Output .npy of 512 token ids.")] = Path("tokens.npy"),
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Encode a 64^3 grid to its 512 tokens (z, y, x raster order)."""
    import numpy as np

    from archcomplete.apps.decoding import encode_design
    from archcomplete.apps.designs import input_sha256
    from archcomplete.apps.inputs import design_grid
    from archcomplete.apps.provenance import encode_sidecar_path, write_encode_sidecar
    from archcomplete.formats.tokens import tokens_path, write_tokens
    from archcomplete.pretrained import run_folder, run_name
    from archcomplete.train.inference import load_vqgan
    from archcomplete.train.runs import checkpoint_digest

    check_output_place(out, folder=False)   # never into a store; refused before the work
    ids = encode_design(load_vqgan(run), design_grid(grid_path, say=note, ingest=house_ingest(unit, up, force)))
    encode_sidecar_path(tokens_path(out)).unlink(missing_ok=True)   # no earlier run's record beside new tokens
    out = write_tokens(out, ids)
    folder = run_folder(run, "vqgan")
    vqgan = run_name(folder.resolve())   # pretrained:vqgan, or the run's absolute path
    sidecar = write_encode_sidecar(out, vqgan, grid_path, input_sha256(grid_path), checkpoint_digest(folder))
    out_console.print(f"{grid_path} -> {out}: {len(np.unique(ids))} distinct codes of 512 tokens "
                      f"(its VQGAN recorded in {sidecar.name})")


@commands.command("decode")
@guard
def decode_cmd(
    tokens: Annotated[Path, typer.Argument(help="A .npy of 512 token ids.")],
    run: RunOpt = "pretrained",
    out: Annotated[Path, typer.Option("--out", help=GridOutputHelp)] = Path("decoded.npz"),
) -> None:
    """Decode 512 tokens to a 64^3 grid (threshold 0.5)."""
    from archcomplete.apps.decoding import decode_token_file
    from archcomplete.apps.export import check_grid_output, write_grid_output
    from archcomplete.apps.provenance import refuse_tokens_of_another_vqgan
    from archcomplete.pretrained import run_folder
    from archcomplete.train.inference import load_vqgan
    from archcomplete.train.runs import checkpoint_digest

    check_grid_output(out, tokens)
    refuse_tokens_of_another_vqgan(tokens, run, "the run given", checkpoint_digest(run_folder(run, "vqgan")))
    grid = decode_token_file(load_vqgan(run), tokens)
    write_grid_output(grid, out, tokens)
    out_console.print(f"{tokens} -> {out}: {int(grid.occ.sum())} mass voxels")


@commands.command("reconstruct")
@guard
def reconstruct_cmd(
    grid_path: Annotated[str, typer.Argument(metavar="INPUT", help="A 64^3 design: npz, .vox, .gox, STORE.zarr#N "
                                                                   "or a house file.")],
    run: RunOpt = "pretrained",
    out: Annotated[Path, typer.Option("--out", help=GridOutputHelp)] = Path("reconstruction.npz"),
    unit: UnitOpt = None, up: UpOpt = "auto", force: ForceOpt = False,
) -> None:
    """Encode, decode and threshold a grid; print the IoU with the input."""
    from archcomplete.apps.decoding import reconstruct
    from archcomplete.apps.export import check_grid_output, write_grid_output
    from archcomplete.apps.inputs import design_grid
    from archcomplete.train.inference import load_vqgan

    check_grid_output(out, grid_path)
    rec, iou = reconstruct(load_vqgan(run), design_grid(grid_path, say=note, ingest=house_ingest(unit, up, force)))
    write_grid_output(rec, out, grid_path)
    out_console.print(f"{grid_path} -> {out}: IoU {iou:.3f}")
