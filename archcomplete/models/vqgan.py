"""3D Voxel VQGAN (paper §4.2.1): a residual 3D encoder from 64^3 occupancy to an 8^3 grid
of D-dimensional latents, a K-entry codebook, and a mirrored decoder back to 64^3 logits.

The quantiser's loss puts the commitment weight where VQ-VAE does (DESIGN.md §5; taming's
``legacy=True`` has it on the wrong term):
``L_C = ||sg[E(v)] - z_q||^2 + beta ||E(v) - sg[z_q]||^2``. Codes unused since the last
check are restarted from random encoder outputs of the current batch (as TATS does): on
sparse houses a plain quantiser collapses to a handful of codes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from archcomplete.design_space import OCCUPANCY_THRESHOLD
from archcomplete.models.precision import autocast, full_precision


@dataclass(frozen=True)
class VQGANShape:
    """Network sizes. ``channels`` per resolution level, 64 -> 32 -> 16 -> 8."""

    channels: tuple[int, ...] = (64, 128, 256, 256)
    res_blocks: int = 2
    light_top: bool = False   # CPU presets: a strided conv in and a transposed conv out at 64^3,
                              # no 64^3 feature maps (channels[0] is then unused)
    codebook_size: int = 512      # K
    code_dim: int = 128           # D
    beta: float = 0.25            # commitment weight
    restart_every: int = 10       # steps between dead-code checks (0: never)


def _norm(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(num_groups=min(8, c), num_channels=c, eps=1e-6)


class ResBlock3D(nn.Module):
    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.body = nn.Sequential(_norm(c_in), nn.SiLU(), nn.Conv3d(c_in, c_out, 3, padding=1),
                                  _norm(c_out), nn.SiLU(), nn.Conv3d(c_out, c_out, 3, padding=1))
        self.skip = nn.Identity() if c_in == c_out else nn.Conv3d(c_in, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.skip(x) + self.body(x)


class Encoder3D(nn.Module):
    def __init__(self, shape: VQGANShape):
        super().__init__()
        ch = shape.channels
        if shape.light_top:  # 64^3 -> 32^3 at once
            layers: list[nn.Module] = [nn.Conv3d(1, ch[1], 4, stride=2, padding=1)]
        else:
            layers = [nn.Conv3d(1, ch[0], 3, padding=1)]
            layers += [ResBlock3D(ch[0], ch[0]) for _ in range(shape.res_blocks)]
            layers.append(nn.Conv3d(ch[0], ch[1], 4, stride=2, padding=1))
        for i in range(1, len(ch) - 1):
            layers += [ResBlock3D(ch[i], ch[i]) for _ in range(shape.res_blocks)]
            layers.append(nn.Conv3d(ch[i], ch[i + 1], 4, stride=2, padding=1))  # halve
        layers += [ResBlock3D(ch[-1], ch[-1]) for _ in range(shape.res_blocks)]
        layers += [_norm(ch[-1]), nn.SiLU(), nn.Conv3d(ch[-1], shape.code_dim, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Decoder3D(nn.Module):
    def __init__(self, shape: VQGANShape):
        super().__init__()
        ch = shape.channels[::-1]
        layers: list[nn.Module] = [nn.Conv3d(shape.code_dim, ch[0], 3, padding=1)]
        layers += [ResBlock3D(ch[0], ch[0]) for _ in range(shape.res_blocks)]
        for i in range(len(ch) - 2):
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv3d(ch[i], ch[i + 1], 3, padding=1)]
            layers += [ResBlock3D(ch[i + 1], ch[i + 1]) for _ in range(shape.res_blocks)]
        if shape.light_top:  # 32^3 -> 64^3 logits at once
            layers += [_norm(ch[-2]), nn.SiLU(), nn.ConvTranspose3d(ch[-2], 1, 4, stride=2, padding=1)]
        else:
            layers += [nn.Upsample(scale_factor=2, mode="nearest"), nn.Conv3d(ch[-2], ch[-1], 3, padding=1)]
            layers += [ResBlock3D(ch[-1], ch[-1]) for _ in range(shape.res_blocks)]
            layers += [_norm(ch[-1]), nn.SiLU(), nn.Conv3d(ch[-1], 1, 3, padding=1)]
        self.net = nn.Sequential(*layers)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class VectorQuantizer(nn.Module):
    """Nearest-code quantisation with straight-through gradients and dead-code restarts."""

    def __init__(self, k: int, d: int, beta: float = 0.25, restart_every: int = 10):
        super().__init__()
        self.k, self.d, self.beta, self.restart_every = k, d, beta, restart_every
        self.codebook = nn.Embedding(k, d)
        nn.init.uniform_(self.codebook.weight, -1.0 / k, 1.0 / k)
        self.register_buffer("usage", torch.zeros(k), persistent=True)   # hits since last check
        self.register_buffer("steps", torch.zeros((), dtype=torch.long), persistent=True)

    def codes(self, z: torch.Tensor) -> torch.Tensor:
        """Token ids (B, 8, 8, 8) of encoder outputs z (B, D, 8, 8, 8), from fp32 distances
        whatever the autocast around (bf16 distances pick other codes)."""
        with full_precision(z.device):
            flat = z.float().permute(0, 2, 3, 4, 1).reshape(-1, self.d)
            w = self.codebook.weight.float()
            dist = flat.pow(2).sum(1, keepdim=True) - 2 * flat @ w.t() + w.pow(2).sum(1)[None]
            return dist.argmin(1).view(z.shape[0], *z.shape[2:])

    def embed(self, ids: torch.Tensor) -> torch.Tensor:
        """Latents (B, D, 8, 8, 8) of token ids (B, 8, 8, 8)."""
        return self.codebook(ids).permute(0, 4, 1, 2, 3).contiguous()

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        """In fp32 under any autocast: the codebook's distances, loss and restarts need it."""
        with full_precision(z.device):
            return self._quantise(z.float())

    def _quantise(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, dict]:
        ids = self.codes(z)
        zq = self.embed(ids)
        codebook_term = F.mse_loss(zq, z.detach())
        commitment_term = F.mse_loss(z, zq.detach())
        loss = codebook_term + self.beta * commitment_term
        zq_st = z + (zq - z).detach()  # straight-through: the decoder's gradient reaches E
        counts = torch.bincount(ids.flatten(), minlength=self.k).float()
        probs = counts / counts.sum()
        perplexity = torch.exp(-(probs * torch.log(probs + 1e-10)).sum())
        if self.training:
            if torch.distributed.is_available() and torch.distributed.is_initialized():
                torch.distributed.all_reduce(counts)  # every rank sees the same usage
            self.usage += counts
            self.steps += 1
            if self.restart_every and int(self.steps) % self.restart_every == 0:
                self._restart_dead(z)
        stats = {"codebook_term": codebook_term.detach(), "commitment_term": commitment_term.detach(),
                 "perplexity": perplexity.detach(), "codes_used": (counts > 0).sum().detach()}
        return zq_st, loss, stats | {"ids": ids}

    @torch.no_grad()
    def _restart_dead(self, z: torch.Tensor) -> None:
        dead = torch.nonzero(self.usage == 0).flatten()
        if len(dead):
            flat = z.detach().to(self.codebook.weight.dtype).permute(0, 2, 3, 4, 1).reshape(-1, self.d)
            if torch.distributed.is_available() and torch.distributed.is_initialized():
                torch.distributed.broadcast(flat, src=0)  # every rank restarts to the same codes
            pick = torch.randint(0, flat.shape[0], (len(dead),), device=flat.device)
            self.codebook.weight[dead] = flat[pick] + 1e-3 * torch.randn_like(flat[pick])
        self.usage.zero_()


class VQGAN(nn.Module):
    """Encoder, quantiser and decoder: 64^3 occupancy (B, 1, 64, 64, 64) -> 512 tokens -> logits."""

    def __init__(self, shape: VQGANShape = VQGANShape()):
        super().__init__()
        self.shape = shape
        self.encoder = Encoder3D(shape)
        self.quantizer = VectorQuantizer(shape.codebook_size, shape.code_dim, shape.beta, shape.restart_every)
        self.decoder = Decoder3D(shape)

    def forward(self, x: torch.Tensor):
        z = self.encoder(x)
        zq, vq_loss, stats = self.quantizer(z)
        return self.decoder(zq), vq_loss, stats

    # inference computes as training does where the device runs bf16 (models/precision.py)
    @torch.no_grad()
    def encode(self, x: torch.Tensor, precision: str = "auto") -> torch.Tensor:
        """Token ids in (z, y, x) raster order, (B, 512) for 64^3 input."""
        with autocast(precision, x.device):
            return self.quantizer.codes(self.encoder(x)).flatten(1)

    @torch.no_grad()
    def decode(self, ids: torch.Tensor, precision: str = "auto") -> torch.Tensor:
        """Occupancy probabilities (B, 1, 64, 64, 64), fp32, from (B, 512) token ids."""
        side = round(ids.shape[1] ** (1 / 3))
        with autocast(precision, ids.device):
            logits = self.decoder(self.quantizer.embed(ids.view(-1, side, side, side)))
        return torch.sigmoid(logits.float())

    def decode_grids(self, ids: torch.Tensor) -> np.ndarray:
        """Decoded designs (B, 64, 64, 64) bool: mass where the probability is above the
        occupancy threshold."""
        return self.decode(ids).cpu().numpy()[:, 0] > OCCUPANCY_THRESHOLD

    def encode_grids(self, occ: np.ndarray) -> torch.Tensor:
        """Token ids (B, 512) of bool grids (B, 64, 64, 64), on the model's device."""
        device = next(self.parameters()).device
        return self.encode(torch.from_numpy(np.asarray(occ, np.float32))[:, None].to(device))

    def reconstruct_grids(self, occ: np.ndarray) -> np.ndarray:
        """Bool grids (B, 64, 64, 64) encoded and decoded again (what the VQGAN keeps of them)."""
        return self.decode_grids(self.encode_grids(occ))
