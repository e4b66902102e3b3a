"""3D PatchGAN discriminator with receptive field R_D = 8 (paper §4.4).

R = 1 + sum_i (k_i - 1) * prod_{j < i} s_j: a 4^3 stride-2 conv (R = 4), a 3^3 stride-1
conv (R = 4 + 2 * 2 = 8) and a 1^3 conv to one logit per patch (R stays 8): each output
judges one 8^3 patch of the 64^3 grid, the size of one stage-1 token's footprint.
"""

from __future__ import annotations

import torch
import torch.nn as nn


class PatchGAN3D(nn.Module):
    def __init__(self, channels: int = 64):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv3d(1, channels, 4, stride=2, padding=1), nn.LeakyReLU(0.2),
            nn.Conv3d(channels, 2 * channels, 3, stride=1, padding=1),
            nn.GroupNorm(min(8, 2 * channels), 2 * channels), nn.LeakyReLU(0.2),
            nn.Conv3d(2 * channels, 1, 1),
        )

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


def receptive_field(model: nn.Module) -> int:
    """1 + sum (k - 1) * prod(strides before), over the model's convolutions in order."""
    r, jump = 1, 1
    for m in model.modules():
        if isinstance(m, nn.Conv3d):
            r += (m.kernel_size[0] - 1) * jump
            jump *= m.stride[0]
    return r
