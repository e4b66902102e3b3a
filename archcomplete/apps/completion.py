"""Shape completion (paper §5.1): the tokens of the observed part of a design are kept and
the transformer samples the rest, each sampled token conditioned on everything before it
in (z, y, x) raster order — observed or not (the paper's "prefix and restrict the NLL to
the missing entries").

A token covers an 8^3 block (6 m) of the 64^3 grid, so what is observed is given in token
cells: ``half-z`` (the default) keeps the lower half of the design, ``half-x`` its low-x half,
``half-y`` its low-y half, ``input`` every cell that holds the design's voxels (a partially
modelled house kept whole, as a plan's cells are), and ``Z0:Z1,Y0:Y1,X0:X1`` any box of cells
of the grid. Only an observed part that is a prefix in raster order (``half-z``, or a box of
whole lower layers) is the paper's "prepend the partial input's tokens": then every sampled
token follows all observed ones. With any other mask some sampled tokens precede observed
ones and cannot see them; ``is_prefix`` says which, and the report says so.

A half is half of the design's own token cells along its axis (the paper's "block mask on
half of" a house), not half of the 48 m design space: a house stands on the floor of the
cube, so the cube's lower 24 m held every storey of every house here, and every
"completion" was the house's reconstruction (the 2 completions of FZK-Haus differed in 2 of
1327 voxels). A design one token cell (6 m) deep along the axis has no half to keep.
"""

from __future__ import annotations

import numpy as np
import torch

from archcomplete.apps.defaults import keep_value
from archcomplete.errors import OptionError
from archcomplete.voxels.regularise import CLEANUP_PASSES
from archcomplete.voxels.subdivision import subdivided

LATENT = 8          # tokens per axis
BLOCK = 8           # voxels per token per axis at 64^3


HALVES = {"half-z": 0, "half-y": 1, "half-x": 2}      # the axis of [z, y, x] each halves
_AXIS_NAMES = "zyx"


def keep_cells(keep: str, occ: np.ndarray | None = None) -> np.ndarray:
    """The observed token cells (8, 8, 8) bool [z, y, x] of a ``--keep`` value: a half of the
    design ``occ`` (64^3) along its axis, the cells holding its voxels, or a box of the grid's
    cells. Without ``occ`` a value is only checked (a half returns the grid's half, ``input``
    no cell), to refuse a bad value early."""
    keep = keep_value(keep)
    cells = np.zeros((LATENT,) * 3, bool)
    if keep == "input":
        if occ is None:
            return cells
        cells = occupied_cells(occ)
        if not cells.any():
            raise OptionError("the design has no mass voxels: there is nothing to keep")
        return cells
    if keep in HALVES:
        axis = HALVES[keep]
        end = LATENT // 2
        if occ is not None:
            spanned = np.nonzero(occupied_cells(occ).any(axis=tuple(a for a in range(3) if a != axis)))[0]
            if spanned.size == 0:
                raise OptionError("the design has no mass voxels: there is nothing to keep half of")
            if spanned.size == 1:
                raise OptionError(f"--keep {keep}: the design is one token cell (6 m) deep in {_AXIS_NAMES[axis]}, so "
                                  "it has no half to keep; keep another half, its cells (input) or a token box "
                                  "Z0:Z1,Y0:Y1,X0:X1")
            end = int(spanned[0]) + (int(spanned[-1]) - int(spanned[0]) + 1) // 2
        index = [slice(None)] * 3
        index[axis] = slice(0, end)
        cells[tuple(index)] = True
        return cells
    try:
        (z0, z1), (y0, y1), (x0, x1) = [tuple(int(v) for v in part.split(":")) for part in keep.split(",")]
    except ValueError:
        raise OptionError(f"--keep must be half-x, half-y, half-z, input or a token box Z0:Z1,Y0:Y1,X0:X1 "
                          f"(cells 0-8), got {keep!r}") from None
    if not (0 <= z0 < z1 <= LATENT and 0 <= y0 < y1 <= LATENT and 0 <= x0 < x1 <= LATENT):
        raise OptionError(f"the box {keep!r} must lie within 0:{LATENT} on every axis and not be empty")
    cells[z0:z1, y0:y1, x0:x1] = True
    if cells.all():   # every token kept: the "completion" would be the input's reconstruction
        raise OptionError(f"the box {keep!r} keeps every cell, leaving nothing to complete: keep a part")
    return cells


def occupied_cells(occ: np.ndarray) -> np.ndarray:
    """The token cells (8, 8, 8) bool [z, y, x] that hold any of a 64^3 design's voxels."""
    occ = np.asarray(occ, bool)
    if occ.shape != (LATENT * BLOCK,) * 3:
        raise OptionError(f"completion takes a 64^3 grid, got {occ.shape}")
    return np.asarray(occ.reshape(LATENT, BLOCK, LATENT, BLOCK, LATENT, BLOCK).any(axis=(1, 3, 5)))


def is_prefix(cells: np.ndarray) -> bool:
    """Whether the observed cells are the first tokens of the (z, y, x) raster order."""
    flat = np.asarray(cells, bool).reshape(-1)
    n = int(flat.sum())
    return bool(flat[:n].all())


def observed_voxels(occ: np.ndarray, cells: np.ndarray) -> np.ndarray:
    """The partial input: the grid's voxels inside the observed cells."""
    return np.asarray(occ, bool) & subdivided(np.asarray(cells, bool), BLOCK)


@torch.no_grad()
def complete_tokens(gpt, tokens: torch.Tensor, cells: np.ndarray, n: int, top_k: int | None = None,
                    seed: int = 0, progress=None) -> torch.Tensor:
    """``n`` completions (n, 512) of one token sequence (512,), observed cells kept."""
    from archcomplete.apps.decoding import generate_batched

    known = torch.where(torch.from_numpy(cells.reshape(-1)), tokens.long(), torch.tensor(-1))
    return generate_batched(gpt, n, seed, progress, top_k=top_k, known=known[None])


@torch.no_grad()
def complete_grid(gpt, vqgan, occ: np.ndarray, cells: np.ndarray, n: int, top_k: int | None = None, seed: int = 0,
                  cleanup_iterations: int = CLEANUP_PASSES) -> tuple[list[np.ndarray], torch.Tensor]:
    """(completed 64^3 grids, their tokens) of a 64^3 design, its ``cells`` (``keep_cells``,
    which the caller has already checked against the design) kept."""
    from archcomplete.apps.decoding import decode_designs

    occ = np.asarray(occ, bool)
    if occ.shape != (64, 64, 64):
        raise OptionError(f"completion takes a 64^3 grid, got {occ.shape}")
    tokens = vqgan.encode(torch.from_numpy(observed_voxels(occ, cells).astype(np.float32))[None, None])[0]
    ids = complete_tokens(gpt, tokens, cells, n, top_k, seed)
    return decode_designs(vqgan, ids, cleanup_iterations), ids
