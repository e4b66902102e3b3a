"""One upsampling level applied to a whole grid (paper §4.3, inference): a coarse R^3
occupancy grid -> a fine (2R)^3 one, by unfolding into overlapping patches of the level's
input size, denoising every patch whose coarse input has mass, and folding back.

Two fusions:

* ``average`` (the paper): every patch is denoised on its own; the final patch predictions
  are averaged where they overlap.
* ``gaussian`` (the journal version's guided denoising): the patches share one state; at
  every step their noise estimates are fused with Gaussian windows and the state is
  updated once, so overlapping patches agree throughout instead of only at the end.

Both keep the state in a sparse :class:`TileGrid` (only tiles the subdivided input touches)
and both keep every voxel outside the subdivided input at -1 (fine ⊆ coarse, as in
training). Skipping the patches whose input is empty is therefore exact: those patches
cover only known-empty tiles. Batches have a fixed size (the last one padded) so that a
patch's prediction never depends on which other patches share its batch; with skipping
on or off the output is bit-identical.

Noise comes from one generator per level drawn over the stored tiles, so a patch's
starting noise is a crop of one field (overlaps start equal) and does not depend on the
skipping.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from archcomplete.errors import OptionError
from archcomplete.models.diffusion import EMPTY, Sampler, Schedule, keep_one_child, subdivide
from archcomplete.models.precision import autocast
from archcomplete.upsample.patches import gaussian_window, patch_corners, tile_size
from archcomplete.upsample.tiles import TileGrid
from archcomplete.voxels.decision import decided_state

# (x_t, cond, t) -> predicted epsilon, all (B, 1, P, P, P) but t (B,)
Denoiser = Callable[[torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]
FUSIONS = ("average", "gaussian")


@dataclass
class LevelStats:
    coarse_size: int
    patch: int                 # the level's input patch edge (coarse voxels)
    patches: int               # all patches of the grid
    denoised: int              # patches run through the network
    skipped: int               # patches whose input is empty
    tiles_stored: int
    tiles_total: int
    seconds: float = 0.0


def _mask_tiles(coarse: np.ndarray, tiles: TileGrid) -> torch.Tensor:
    """The subdivided coarse grid on the stored tiles, built tile by tile (never the dense
    fine grid); the sentinel tile is all False."""
    h, n = tiles.g // 2, tiles.n
    blocks = coarse.reshape(n, h, n, h, n, h).transpose(0, 2, 4, 1, 3, 5)[tuple(tiles.coords.T)]
    fine = torch.from_numpy(np.ascontiguousarray(blocks))
    fine = subdivide(fine)
    return torch.cat([fine, torch.zeros((1, tiles.g, tiles.g, tiles.g), dtype=torch.bool)])


def upsample_level(coarse: np.ndarray, denoiser: Denoiser, patch: int, schedule: Schedule,
                   sampler: Sampler = Sampler(), fusion: str = "average", batch: int = 8, seed: int = 0,
                   skip_empty: bool = True, progress: Callable[[int, int], None] | None = None,
                   device: str | torch.device = "cpu", keep_child: bool = True,
                   overlap: int | None = None) -> tuple[np.ndarray, LevelStats]:
    """The fine (2R)^3 bool grid of a coarse R^3 bool grid, and what it took. ``keep_child``:
    every coarse mass voxel keeps at least one fine child (``diffusion.keep_one_child``).
    ``overlap``: coarse voxels neighbouring patches share (None: a quarter patch, the paper's)."""
    import time

    if fusion not in FUSIONS:
        raise OptionError(f"unknown fusion {fusion!r} ({' or '.join(FUSIONS)})")
    coarse = np.asarray(coarse, dtype=bool)
    R = coarse.shape[0]
    if coarse.shape != (R, R, R):
        raise ValueError(f"expected a cubic grid, got {coarse.shape}")
    t0 = time.perf_counter()
    P = 2 * patch
    corners_c = patch_corners(R, patch, overlap)
    corners = corners_c * 2                                         # fine corners
    g = tile_size(2 * R, P, None if overlap is None else 2 * overlap)
    n = 2 * R // g
    active = coarse.reshape(n, g // 2, n, g // 2, n, g // 2).any(axis=(1, 3, 5))
    tiles = TileGrid(active, g)
    mask = _mask_tiles(coarse, tiles)
    # a patch is a union of whole tiles, and a tile is stored iff its input has mass: so a
    # patch's input is empty exactly when all its tiles are the sentinel
    ids_every = tiles.ids(corners, P)
    has_mass = (ids_every < tiles.count).flatten(1).any(dim=1).numpy()
    run = np.arange(len(corners_c)) if not skip_empty else np.nonzero(has_mass)[0]
    stats = LevelStats(R, patch, len(corners_c), len(run), len(corners_c) - len(run), tiles.count, n ** 3)

    gen = torch.Generator().manual_seed(seed)
    ts = sampler.timesteps(schedule)

    def noise_field() -> torch.Tensor:
        z = torch.randn((tiles.count, g, g, g), generator=gen)
        return torch.cat([z, torch.zeros((1, g, g, g))])

    state = torch.where(mask, noise_field(), torch.full_like(mask, EMPTY, dtype=torch.float32))
    ids_all = ids_every[torch.from_numpy(run)]
    window = torch.from_numpy(gaussian_window(P)) if fusion == "gaussian" else torch.ones((P, P, P))
    per_patch = None
    if fusion == "average":   # each patch's own trajectory, starting from its crop of the field
        per_patch = tiles.gather(state, ids_all)
    batches = [list(range(s, min(len(run), s + batch))) for s in range(0, len(run), batch)]
    total, done = len(ts) * len(batches), 0

    if fusion == "gaussian":   # the windows' total per voxel: the same patches run at every step
        w_sum = tiles.new(0.0)
        for b in batches:
            tiles.scatter_add(w_sum, ids_all[b], window.expand(len(b), P, P, P))
    for i, t in enumerate(ts):
        z = noise_field() if sampler.stochastic() and (i + 1 < len(ts) or sampler.kind == "ddpm") else None
        if fusion == "gaussian":
            eps_sum = tiles.new(0.0)
        for b in batches:
            ids = ids_all[b]
            x = tiles.gather(state, ids) if fusion == "gaussian" else per_patch[b]
            cond = tiles.gather(mask, ids)
            eps = denoise_batch(denoiser, x, cond, t, batch, device)
            if fusion == "gaussian":
                tiles.scatter_add(eps_sum, ids, eps * window)
            else:
                noise = tiles.gather(z, ids) if z is not None else None
                x_new = sampler.step(x, eps, i, ts, schedule, noise)
                per_patch[b] = torch.where(cond, x_new, torch.full_like(x_new, EMPTY))
            done += 1
            if progress:
                progress(done, total)
        if fusion == "gaussian":
            eps = torch.where(w_sum > 0, eps_sum / w_sum.clamp(min=1e-12), torch.zeros_like(eps_sum))
            state = sampler.step(state, eps, i, ts, schedule, z)
            state = torch.where(mask, state, torch.full_like(state, EMPTY))

    if fusion == "average":   # the paper's aggregation: the mean of the final patch predictions
        state = _mean_of_patches(tiles, per_patch, ids_all, batches)
    # one cut for the whole grid (the sentinel tile is all outside the input)
    state = decided_state(state, mask, sampler.decision, per_unit=False)
    out = tiles.to_dense(_fine_tiles(tiles, state, mask, keep_child), empty=False)
    stats.seconds = time.perf_counter() - t0
    return out, stats


def _mean_of_patches(tiles: TileGrid, per_patch: torch.Tensor, ids_all: torch.Tensor,
                     batches: list[list[int]]) -> torch.Tensor:
    """The tiles' state as the mean of the final patch predictions over each voxel (-1 where none)."""
    acc, cnt = tiles.new(0.0), tiles.new(0.0)
    for b in batches:
        ids = ids_all[b]
        tiles.scatter_add(acc, ids, per_patch[b])
        tiles.scatter_add(cnt, ids, torch.ones_like(per_patch[b]))
    return torch.where(cnt > 0, acc / cnt.clamp(min=1), torch.full_like(acc, EMPTY))


def _fine_tiles(tiles: TileGrid, state: torch.Tensor, mask: torch.Tensor, keep_child: bool) -> torch.Tensor:
    """The final state as bool tiles: mass where > 0 inside the input, or ``keep_one_child``."""
    if not keep_child:
        return (state > 0) & mask
    # tiles start at even fine coordinates: a tile's coarse voxels are its own
    fine = keep_one_child(state[:tiles.count], mask[:tiles.count, ::2, ::2, ::2])
    return torch.cat([fine, torch.zeros_like(mask[-1:])])


@torch.no_grad()
def denoise_batch(denoiser: Denoiser, x: torch.Tensor, cond: torch.Tensor, t: int, batch: int,
                  device, precision: str = "auto") -> torch.Tensor:
    """Epsilon for a batch, padded to the fixed ``batch`` size (so results never depend on
    the batch's other members), on ``device`` in ``precision`` (models/precision.py), back on
    the CPU as float32."""
    B = x.shape[0]
    if B < batch:
        pad = batch - B
        x = torch.cat([x, x[-1:].expand(pad, *x.shape[1:])])
        cond = torch.cat([cond, cond[-1:].expand(pad, *cond.shape[1:])])
    xt = x[:, None].to(device)
    c = (cond[:, None].to(device).float() * 2 - 1)
    steps = torch.full((x.shape[0],), t, dtype=torch.long, device=device)
    with autocast(precision, device):
        eps = denoiser(xt, c, steps)
    return eps[:B, 0].float().cpu()
