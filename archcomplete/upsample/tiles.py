"""A sparse grid of g^3 tiles: the memory-bounded state of one upsampling level.

Only tiles where the subdivided coarse input has mass are stored; every other voxel is
known empty (-1) and reads from one shared sentinel tile. Patches are unions of whole
tiles (g divides every patch position and the patch size), so gathering a batch of
patches and scatter-adding into the tiles are single indexing operations. At 512^3 with
g = 16 a house touching 5 % of the tiles holds ~27 MB of float32 state instead of 512 MB.
"""

from __future__ import annotations

import numpy as np
import torch


class TileGrid:
    def __init__(self, active: np.ndarray, g: int):
        """``active``: (n, n, n) bool, the tiles to store; g: the tile edge in voxels."""
        self.g, self.n = g, active.shape[0]
        self.coords = np.argwhere(active)                           # (m, 3) tile coordinates, raster order
        self.count = len(self.coords)
        lookup = np.full(active.shape, self.count, dtype=np.int64)  # absent tiles -> the sentinel
        lookup[tuple(self.coords.T)] = np.arange(self.count)
        self.lookup = torch.from_numpy(lookup)

    @property
    def size(self) -> int:
        return self.n * self.g

    def new(self, fill: float, dtype=torch.float32) -> torch.Tensor:
        """A state (count + 1, g, g, g); the last tile is the sentinel / trash tile."""
        return torch.full((self.count + 1, self.g, self.g, self.g), fill, dtype=dtype)

    def ids(self, corners: np.ndarray, p: int) -> torch.Tensor:
        """(B, k, k, k) tile indices of patches of edge p at fine ``corners`` (multiples of g)."""
        k, g = p // self.g, self.g
        t = torch.from_numpy(np.asarray(corners) // g)
        ar = torch.arange(k)
        z = (t[:, 0, None] + ar)[:, :, None, None]
        y = (t[:, 1, None] + ar)[:, None, :, None]
        x = (t[:, 2, None] + ar)[:, None, None, :]
        return self.lookup[z, y, x]

    def gather(self, state: torch.Tensor, ids: torch.Tensor) -> torch.Tensor:
        """Patches (B, p, p, p) assembled from the tiles ``ids`` (B, k, k, k)."""
        B, k = ids.shape[0], ids.shape[1]
        g = self.g
        tiles = state[ids]                                           # (B, k, k, k, g, g, g)
        return tiles.permute(0, 1, 4, 2, 5, 3, 6).reshape(B, k * g, k * g, k * g)

    def scatter_add(self, state: torch.Tensor, ids: torch.Tensor, patches: torch.Tensor) -> None:
        """Add patches (B, p, p, p) into their tiles; the sentinel tile takes what falls outside."""
        B, k = ids.shape[0], ids.shape[1]
        g = self.g
        tiles = patches.reshape(B, k, g, k, g, k, g).permute(0, 1, 3, 5, 2, 4, 6).reshape(-1, g, g, g)
        state.index_add_(0, ids.reshape(-1), tiles.to(state.dtype))

    def to_dense(self, state: torch.Tensor, empty=False) -> np.ndarray:
        """The stored tiles written into a dense numpy grid (absent tiles = ``empty``)."""
        values = state[:self.count].numpy()
        out = np.full((self.size,) * 3, empty, dtype=values.dtype)
        blocks = out.reshape(self.n, self.g, self.n, self.g, self.n, self.g).transpose(0, 2, 4, 1, 3, 5)
        blocks[tuple(self.coords.T)] = values
        return out

    def from_dense(self, grid: np.ndarray, fill) -> torch.Tensor:
        """The stored tiles of a dense grid, plus a sentinel tile of ``fill``."""
        blocks = grid.reshape(self.n, self.g, self.n, self.g, self.n, self.g).transpose(0, 2, 4, 1, 3, 5)
        tiles = np.concatenate([blocks[tuple(self.coords.T)],
                                np.full((1, self.g, self.g, self.g), fill, grid.dtype)])
        return torch.from_numpy(np.ascontiguousarray(tiles))
