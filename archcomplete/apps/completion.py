"""Shape completion (paper §5.1): the tokens of the observed part of a design are kept and
the transformer samples the rest, each sampled token conditioned on everything before it
in (z, y, x) raster order — observed or not (the paper's "prefix and restrict the NLL to
the missing entries").

A token covers an 8^3 block (6 m) of the 64^3 grid, so what is observed is given in token
cells: ``half-z`` (the default) keeps the lower half, ``half-x`` the low-x half, ``half-y`` the
low-y half, and ``Z0:Z1,Y0:Y1,X0:X1`` any box of cells. Only an observed part that is a prefix
in raster order (``half-z``, or a box of whole lower layers) is the paper's "prepend the
partial input's tokens": then every sampled token follows all observed ones. With any other
mask some sampled tokens precede observed ones and cannot see them; ``is_prefix`` says which,
and the report says so.
"""

from __future__ import annotations

import numpy as np
import torch

from archcomplete.errors import OptionError
from archcomplete.voxels.regularise import CLEANUP_PASSES
from archcomplete.voxels.subdivision import subdivided

LATENT = 8          # tokens per axis
BLOCK = 8           # voxels per token per axis at 64^3


def keep_cells(keep: str) -> np.ndarray:
    """The observed token cells (8, 8, 8) bool [z, y, x] of a ``--keep`` value."""
    cells = np.zeros((LATENT,) * 3, bool)
    half = LATENT // 2
    if keep == "half-x":
        cells[:, :, :half] = True
    elif keep == "half-y":
        cells[:, :half, :] = True
    elif keep == "half-z":
        cells[:half] = True
    else:
        try:
            (z0, z1), (y0, y1), (x0, x1) = [tuple(int(v) for v in part.split(":")) for part in keep.split(",")]
        except ValueError:
            raise OptionError(f"--keep must be half-x, half-y, half-z or a token box Z0:Z1,Y0:Y1,X0:X1 "
                             f"(cells 0-8), got {keep!r}") from None
        if not (0 <= z0 < z1 <= LATENT and 0 <= y0 < y1 <= LATENT and 0 <= x0 < x1 <= LATENT):
            raise OptionError(f"the box {keep!r} must lie within 0:{LATENT} on every axis and not be empty")
        cells[z0:z1, y0:y1, x0:x1] = True
        if cells.all():   # every token kept: the "completion" would be the input's reconstruction
            raise OptionError(f"the box {keep!r} keeps every cell, leaving nothing to complete: keep a part")
    return cells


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
def complete_grid(gpt, vqgan, occ: np.ndarray, keep: str, n: int, top_k: int | None = None, seed: int = 0,
                  cleanup_iterations: int = CLEANUP_PASSES) -> tuple[list[np.ndarray], torch.Tensor, np.ndarray]:
    """(completed 64^3 grids, their tokens, the observed cells) of a 64^3 design."""
    from archcomplete.apps.decoding import decode_designs

    occ = np.asarray(occ, bool)
    if occ.shape != (64, 64, 64):
        raise OptionError(f"completion takes a 64^3 grid, got {occ.shape}")
    cells = keep_cells(keep)
    tokens = vqgan.encode(torch.from_numpy(observed_voxels(occ, cells).astype(np.float32))[None, None])[0]
    ids = complete_tokens(gpt, tokens, cells, n, top_k, seed)
    grids = decode_designs(vqgan, ids, cleanup_iterations)
    return grids, ids, cells
