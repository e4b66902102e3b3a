"""Token sequences to designs, the one way every application, the evaluation and the
pipeline do it: decoded by the VQGAN, thresholded (``VQGAN.decode_grids``), cleaned up
(paper §4.2, Algorithm 1)."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from archcomplete.formats.tokens import read_tokens
from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.voxels import regularise
from archcomplete.voxels.iou import voxel_iou
from archcomplete.voxels.regularise import CLEANUP_PASSES

DESIGN_BATCH = 16   # designs generated or decoded at once: about 9 MB each of memory in flight
Progress = Callable[[str, int, int], None]   # (what is being done, done, total): long runs report through it


@torch.no_grad()
def decode_designs(vqgan, ids: torch.Tensor, cleanup_iterations: int = CLEANUP_PASSES,
                   progress: Progress | None = None) -> list[np.ndarray]:
    """64^3 bool designs of token sequences (B, 512), each cleaned up; decoded ``DESIGN_BATCH``
    at a time, so memory stays bounded for any B."""
    flat = ids.reshape(-1, ids.shape[-1]).long()
    designs: list[np.ndarray] = []
    for s in range(0, len(flat), DESIGN_BATCH):
        grids = vqgan.decode_grids(flat[s:s + DESIGN_BATCH])
        designs += [regularise.cleanup(g, iterations=cleanup_iterations) for g in grids]   # by module: tests patch it
        if progress is not None:
            progress("decoding and cleaning up", len(designs), len(flat))
    return designs


def generate_batched(gpt, n: int, seed: int, progress: Progress | None = None, **kwargs) -> torch.Tensor:
    """``gpt.generate`` of ``n`` sequences ``DESIGN_BATCH`` at a time from one seeded generator
    (the evaluation's way): its caches grow with the batch, so --n 10000 at once needed ~80 GB.
    Up to ``DESIGN_BATCH`` the sequences are those of one call."""
    gen = torch.Generator().manual_seed(seed)
    batches: list[torch.Tensor] = []
    for s in range(0, n, DESIGN_BATCH):
        batches.append(gpt.generate(min(DESIGN_BATCH, n - s), generator=gen, **kwargs))
        if progress is not None:
            progress("sampling tokens", s + len(batches[-1]), n)
    return torch.cat(batches)


def decode_token_file(vqgan, path: str | Path) -> VoxelGrid:
    """The design a token file (``encode``'s .npy of 512 ids) decodes to, thresholded (no
    clean-up: what the VQGAN alone makes of them), at the design cube's frame."""
    ids = read_tokens(path, vqgan.shape.codebook_size)
    return VoxelGrid.design(vqgan.decode_grids(torch.from_numpy(ids.astype(np.int64))[None])[0])


def reconstruct(vqgan, grid: VoxelGrid) -> tuple[VoxelGrid, float]:
    """``grid`` (64^3) encoded and decoded again, in its own frame, and its IoU with ``grid``."""
    occ = vqgan.reconstruct_grids(grid.occ[None])[0]
    return VoxelGrid(occ, grid.origin_m, grid.pitch_m), voxel_iou(occ, grid.occ)


def encode_design(vqgan, grid: VoxelGrid) -> np.ndarray:
    """The 512 token ids of a 64^3 grid."""
    device = next(vqgan.parameters()).device
    return vqgan.encode(torch.from_numpy(grid.occ.astype(np.float32))[None, None].to(device))[0].cpu().numpy()
