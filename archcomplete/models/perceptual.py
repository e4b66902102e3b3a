"""The 2.5D perceptual loss (paper Eq. 3): mean projections of the grid on the xy, yz and
xz planes, each compared through VGG-16 feature layers with weights lambda_j, averaged
over the three planes.

VGG-16 is defined here with torchvision's layer layout, so a torchvision-format state dict
(``features.N.weight``) loads into it: from a configured path or the torch hub cache.
ImageNet weights cannot be downloaded at run time; without them this is an error unless
the config asks for ``random`` weights (a fixed-seed network, which the run records).
"""

from __future__ import annotations

import os
from pathlib import Path

import torch
import torch.nn as nn
import torch.nn.functional as F

from archcomplete.models.precision import full_precision

# torchvision's vgg16().features: (out channels or "M" for max-pool)
_VGG16 = [64, 64, "M", 128, 128, "M", 256, 256, 256, "M", 512, 512, 512, "M", 512, 512, 512, "M"]
# relu1_2, relu2_2, relu3_3, relu4_3, relu5_3 in torchvision's indices
FEATURE_LAYERS = (3, 8, 15, 22, 29)
HUB_FILE = "vgg16-397923af.pth"
RANDOM_SEED = 1234
IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class VGG16Features(nn.Module):
    def __init__(self):
        super().__init__()
        layers: list[nn.Module] = []
        c = 3
        for v in _VGG16:
            if v == "M":
                layers.append(nn.MaxPool2d(2, 2))
            else:
                layers += [nn.Conv2d(c, v, 3, padding=1), nn.ReLU(inplace=False)]
                c = v
        self.features = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        out = []
        for i, layer in enumerate(self.features):
            x = layer(x)
            if i in FEATURE_LAYERS:
                out.append(x)
            if i >= FEATURE_LAYERS[-1]:
                break
        return out


def hub_weights_path() -> Path:
    hub = Path(os.environ.get("TORCH_HOME", Path.home() / ".cache" / "torch")) / "hub" / "checkpoints"
    return hub / HUB_FILE


def load_vgg16(weights: str | Path | None) -> tuple[VGG16Features, str]:
    """(network, provenance). ``weights``: a state-dict path, None for the hub cache, or
    "random" for the fixed-seed network. Refuses clearly when no weights are found."""
    from archcomplete.errors import InputError

    net = VGG16Features()
    if weights == "random":
        g = torch.Generator().manual_seed(RANDOM_SEED)
        for m in net.modules():
            if isinstance(m, nn.Conv2d):
                with torch.no_grad():
                    m.weight.copy_(torch.randn(m.weight.shape, generator=g) * (2.0 / m.weight[0].numel()) ** 0.5)
                    m.bias.zero_()
        provenance = f"random (seed {RANDOM_SEED})"
    else:
        path = Path(weights) if weights else hub_weights_path()
        if not path.is_file():
            raise InputError(path, "no VGG-16 weights: put a torchvision vgg16 state dict there, pass its path, "
                                   "or set perceptual_weights: random")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except Exception as exc:
            raise InputError(path, f"not a readable state dict ({exc.__class__.__name__}: {exc})") from None
        feats = {k: v for k, v in state.items() if k.startswith("features.")}
        try:
            net.load_state_dict(feats, strict=True)
        except RuntimeError as exc:
            raise InputError(path, f"not a torchvision VGG-16 state dict ({str(exc).splitlines()[0]})") from None
        provenance = f"torchvision state dict {path}"
    net.eval()
    for p in net.parameters():
        p.requires_grad_(False)
    return net, provenance


class Perceptual25D(nn.Module):
    """L_P^2.5 between two occupancy grids (B, 1, D, H, W) with values in [0, 1]."""

    def __init__(self, vgg: VGG16Features, layer_weights: tuple[float, ...] = (1.0,) * 5, size: int | None = None):
        super().__init__()
        self.vgg = vgg
        self.layer_weights = layer_weights
        self.size = size  # resample the projections to size x size first (None: as they are)
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    @staticmethod
    def projections(v: torch.Tensor, box=None) -> list[torch.Tensor]:
        """Mean projections on the xy (over z), xz (over y) and yz (over x) planes. With a
        ``train.box.Box``, ``v`` is that box of a grid empty outside it, and the projections are
        the whole grid's: sums over the grid's edge, zero-padded out to the grid's planes."""
        if box is None or box.full:
            return [v.mean(dim=2), v.mean(dim=3), v.mean(dim=4)]
        (z0, y0, x0), (z1, y1, x1), n = box.lo, box.hi, box.grid
        pads = [(x0, n - x1, y0, n - y1), (x0, n - x1, z0, n - z1), (y0, n - y1, z0, n - z1)]  # (W, H) of each plane
        return [F.pad(v.sum(dim=d) / n, pad) for d, pad in zip((2, 3, 4), pads)]

    # bf16 autocast pays for VGG-16 from 64^2 projections up (1.5x per step); at 32^2 the casts
    # cost more than they save (0.7x), so smaller projections compute in fp32 (DESIGN.md §4)
    BF16_MIN_SIZE = 64

    def _features(self, img: torch.Tensor) -> list[torch.Tensor]:
        """VGG-16 features of projections already ``_resized``."""
        x = (img.expand(-1, 3, -1, -1) - self.mean) / self.std
        if img.shape[-1] < self.BF16_MIN_SIZE:
            with full_precision(x.device):
                return self.vgg(x.float())
        return self.vgg(x)

    def _resized(self, img: torch.Tensor) -> torch.Tensor:
        if self.size is not None and img.shape[-2:] != (self.size, self.size):
            return F.interpolate(img, size=(self.size, self.size), mode="area")
        return img

    def forward(self, pred: torch.Tensor, target: torch.Tensor, box=None) -> torch.Tensor:
        """``box``: the grids are that ``train.box.Box`` of whole grids (the loss is the whole grids').

        The three planes of each grid go through VGG-16 as one batch, and the target's without
        a graph when it needs none: two calls instead of six, half the step of the tiny VQGAN
        spent here. Every plane has as many feature positions as the others, so the mean over
        the stacked planes is the mean of the three planes' means."""
        planes_p = [self._resized(p) for p in self.projections(pred, box)]
        planes_t = [self._resized(t) for t in self.projections(target, box)]
        if len({p.shape for p in planes_p}) > 1:          # non-cubic grids without a common size
            return sum((self._loss(p, t) for p, t in zip(planes_p, planes_t)),
                       pred.new_zeros((), dtype=torch.float32)) / 3.0
        return self._loss(torch.cat(planes_p), torch.cat(planes_t))

    def _loss(self, p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Sum over the layers of lambda_j times the mean squared distance of unit features."""
        feats_p = self._features(p)
        with torch.set_grad_enabled(t.requires_grad and torch.is_grad_enabled()):
            feats_t = self._features(t)
        total = p.new_zeros((), dtype=torch.float32)
        for w, fp, ft in zip(self.layer_weights, feats_p, feats_t):
            fp = F.normalize(fp.float(), dim=1, eps=1e-8)
            ft = F.normalize(ft.float(), dim=1, eps=1e-8)
            total = total + w * (fp - ft).pow(2).sum(1).mean()
        return total
