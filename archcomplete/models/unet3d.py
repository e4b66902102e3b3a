"""The 3D U-Net of a stage-2 level (paper §4.3): input = concat(coarse patch subdivided to
the fine size, noisy fine patch), a sinusoidal time embedding added in every residual block,
output = the predicted noise epsilon of the fine patch.

Every patch the model ever sees is a 6 m chunk (16^3, 32^3 or 64^3 fine voxels), so one
architecture with ``len(mults) - 1`` halvings serves all three levels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F


@dataclass(frozen=True)
class UNetShape:
    base: int = 64                          # channels at the fine resolution
    mults: tuple[int, ...] = (1, 2, 4)      # channel multiplier per resolution (halving between)
    res_blocks: int = 2                     # residual blocks per resolution, down and up
    time_dim: int | None = None             # embedding width (None: 4 x base)
    light_top: bool = False                 # CPU presets: a strided conv in and a transposed conv out,
                                            # so no feature map at the fine resolution, plus a 1x1x1
                                            # convolution of the input that keeps every voxel's own value

    def check(self, size: int) -> None:
        halvings = len(self.mults) - 1 + int(self.light_top)
        if size % (1 << halvings):
            raise ValueError(f"a {size}^3 patch cannot be halved {halvings} times")


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(num_groups=min(8, c), num_channels=c, eps=1e-6)


def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    """Transformer-style sinusoids of the (integer) diffusion step, (B,) -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(10_000.0) * torch.arange(half, device=t.device, dtype=torch.float32) / half)
    args = t.float()[:, None] * freqs[None]
    emb = torch.cat([torch.cos(args), torch.sin(args)], dim=1)
    return F.pad(emb, (0, dim % 2))


class TimeResBlock(nn.Module):
    def __init__(self, c_in: int, c_out: int, time_dim: int):
        super().__init__()
        self.in_layers = nn.Sequential(_norm(c_in), nn.SiLU(), nn.Conv3d(c_in, c_out, 3, padding=1))
        self.time = nn.Sequential(nn.SiLU(), nn.Linear(time_dim, c_out))
        self.out_layers = nn.Sequential(_norm(c_out), nn.SiLU(), nn.Conv3d(c_out, c_out, 3, padding=1))
        self.skip = nn.Identity() if c_in == c_out else nn.Conv3d(c_in, c_out, 1)

    def forward(self, x: torch.Tensor, emb: torch.Tensor) -> torch.Tensor:
        h = self.in_layers(x) + self.time(emb)[:, :, None, None, None]
        return self.skip(x) + self.out_layers(h)


class UNet3D(nn.Module):
    def __init__(self, shape: UNetShape = UNetShape()):
        super().__init__()
        self.shape = shape
        base, mults = shape.base, shape.mults
        tdim = shape.time_dim or 4 * base
        self.time_mlp = nn.Sequential(nn.Linear(base, tdim), nn.SiLU(), nn.Linear(tdim, tdim))
        self.stem = (nn.Conv3d(2, base, 4, stride=2, padding=1) if shape.light_top
                     else nn.Conv3d(2, base, 3, padding=1))
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        skips, c = [], base
        for i, m in enumerate(mults):
            blocks = nn.ModuleList()
            for _ in range(shape.res_blocks):
                blocks.append(TimeResBlock(c, base * m, tdim))
                c = base * m
            self.down.append(blocks)
            skips.append(c)
            self.downsample.append(nn.Conv3d(c, c, 3, stride=2, padding=1) if i < len(mults) - 1 else nn.Identity())
        self.mid = nn.ModuleList([TimeResBlock(c, c, tdim), TimeResBlock(c, c, tdim)])
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for i, m in reversed(list(enumerate(mults))):
            blocks = nn.ModuleList()
            for k in range(shape.res_blocks):
                blocks.append(TimeResBlock(c + (skips[i] if k == 0 else 0), base * m, tdim))
                c = base * m
            self.up.append(blocks)
            self.upsample.append(nn.Conv3d(c, base * mults[i - 1], 3, padding=1) if i > 0 else nn.Identity())
            if i > 0:
                c = base * mults[i - 1]
        head = nn.ConvTranspose3d(c, 1, 4, stride=2, padding=1) if shape.light_top else nn.Conv3d(c, 1, 3, padding=1)
        self.out = nn.Sequential(_norm(c), nn.SiLU(), head)
        self.direct = nn.Conv3d(2, 1, 1) if shape.light_top else None
        nn.init.zeros_(self.out[-1].weight)   # starts predicting zero noise
        nn.init.zeros_(self.out[-1].bias)

    def forward(self, x_t: torch.Tensor, cond: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """x_t, cond: (B, 1, S, S, S) in [-1, 1]; t: (B,) integer steps -> epsilon (B, 1, S, S, S)."""
        emb = self.time_mlp(timestep_embedding(t, self.shape.base))
        x = torch.cat([cond, x_t], dim=1)
        h = self.stem(x)
        skips = []
        for blocks, down in zip(self.down, self.downsample):
            for b in blocks:
                h = b(h, emb)
            skips.append(h)
            h = down(h)
        for b in self.mid:
            h = b(h, emb)
        for blocks, up, skip in zip(self.up, self.upsample, reversed(skips)):
            h = torch.cat([h, skip], dim=1)
            for b in blocks:
                h = b(h, emb)
            if not isinstance(up, nn.Identity):
                h = up(F.interpolate(h, scale_factor=2, mode="nearest"))
        out = self.out(h)
        return out if self.direct is None else out + self.direct(x)
