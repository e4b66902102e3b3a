"""Training memory of one step at batch 32 (paper Table 3): each stage-2 level network on
its patches against a DECOR-GAN-style generator on whole grids, at 64^3 -> 128^3,
128^3 -> 256^3 and 256^3 -> 512^3.

The baseline follows the DECOR-GAN paper's description of its generator (Chen et al.,
CVPR 2021): a fully convolutional 3D network, five convolutions with 5^3 kernels (two of
them dilated) at the coarse resolution, then transposed convolutions that double the
resolution, a 3^3 convolution and a sigmoid, masked by the upsampled input. As the
ArchComplete paper did, the last upsampling is removed (x2 instead of x4) and the style
code dropped.

On a GPU the step runs for real and ``torch.cuda.max_memory_allocated`` is the figure
(an out-of-memory error is reported as OOM). Without one, the step is traced under
``FakeTensorMode`` with PyTorch's ``MemTracker`` — shapes and lifetimes only, no
arithmetic — and the figure is the peak of live tensor bytes (parameters, gradients,
optimiser state, activations, temporaries); it leaves out allocator rounding, cuDNN
workspaces and the CUDA context, so a GPU shows somewhat more. Above ``capacity_gb``
(an A100's 80 GB) the estimate is reported as OOM.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn as nn
import torch.nn.functional as F

RESOLUTIONS = ((64, 128), (128, 256), (256, 512))


class DecorGenerator2x(nn.Module):
    """The DECOR-GAN-style baseline generator, x2, without style conditioning."""

    def __init__(self, g: int = 32):
        super().__init__()
        self.coarse = nn.ModuleList([
            nn.Conv3d(1, g, 5, padding=2),
            nn.Conv3d(g, 2 * g, 5, padding=4, dilation=2),
            nn.Conv3d(2 * g, 4 * g, 5, padding=4, dilation=2),
            nn.Conv3d(4 * g, 8 * g, 5, padding=2),
            nn.Conv3d(8 * g, 4 * g, 5, padding=2),
        ])
        self.up = nn.ConvTranspose3d(4 * g, 2 * g, 4, stride=2, padding=1)   # the one upsampling kept
        self.fine = nn.Conv3d(2 * g, 2 * g, 3, padding=1)
        self.out = nn.Conv3d(2 * g, 1, 3, padding=1)

    def forward(self, coarse: torch.Tensor) -> torch.Tensor:
        h = coarse
        for conv in self.coarse:
            h = F.leaky_relu(conv(h), 0.02)
        h = F.leaky_relu(self.up(h), 0.02)
        h = F.leaky_relu(self.fine(h), 0.02)
        mask = F.interpolate(coarse, scale_factor=2, mode="nearest")
        return torch.sigmoid(self.out(h)) * mask


def _decor_step(coarse_size: int, batch: int) -> Callable:
    def step(device):
        net = _on(DecorGenerator2x(), device)
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        coarse = torch.rand(batch, 1, coarse_size, coarse_size, coarse_size, device=device).round()
        target = torch.rand(batch, 1, 2 * coarse_size, 2 * coarse_size, 2 * coarse_size, device=device).round()
        return net, opt, lambda: F.mse_loss(net(coarse), target)
    return step


def _level_step(level: int, shape, batch: int) -> Callable:
    from archcomplete.models.unet3d import UNet3D

    P = 8 << level   # fine patch edge: 16, 32, 64

    def step(device):
        net = _on(UNet3D(shape), device)
        opt = torch.optim.Adam(net.parameters(), lr=1e-4)
        x = torch.randn(batch, 1, P, P, P, device=device)
        cond = torch.randn(batch, 1, P, P, P, device=device)
        t = torch.randint(0, 1000, (batch,), device=device)
        eps = torch.randn(batch, 1, P, P, P, device=device)
        return net, opt, lambda: F.mse_loss(net(x, cond, t), eps)
    return step


def _on(net: nn.Module, device: torch.device) -> nn.Module:
    """Move to the GPU; CPU modules stay as built (fake tensors cannot be swapped in place)."""
    return net if device.type == "cpu" else net.to(device)


def _measure_cuda(make: Callable) -> float | None:
    device = torch.device("cuda")
    torch.cuda.empty_cache()
    torch.cuda.reset_peak_memory_stats()
    try:
        net, opt, loss_fn = make(device)
        for _ in range(2):   # the second step holds the optimiser state too
            loss_fn().backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
        torch.cuda.synchronize()
        return torch.cuda.max_memory_allocated() / 2 ** 30
    except torch.cuda.OutOfMemoryError:
        return None
    finally:
        torch.cuda.empty_cache()


def _estimate(make: Callable) -> float:
    from torch._subclasses.fake_tensor import FakeTensorMode
    from torch.distributed._tools.mem_tracker import MemTracker

    with FakeTensorMode():
        net, opt, loss_fn = make(torch.device("cpu"))
        loss_fn().backward()      # a first step, untracked, creates the optimiser state
        opt.step()
        opt.zero_grad(set_to_none=True)
        tracker = MemTracker()
        tracker.track_external(net, opt)
        with tracker:
            loss_fn().backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
        peak = tracker.get_tracker_snapshot("peak")
    return sum(v["Total"] for v in peak.values()) / 2 ** 30


def memory_table(shapes: dict, batch: int = 32, capacity_gb: float = 80.0, use_cuda: bool | None = None,
                 progress: Callable[[str], None] | None = None) -> dict:
    """Rows (model, resolution, parameters, peak GB or 'OOM'); ``shapes``: level -> UNetShape."""
    cuda = torch.cuda.is_available() if use_cuda is None else use_cuda
    measure = ("torch.cuda.max_memory_allocated of a real training step on "
               + torch.cuda.get_device_name()) if cuda else \
        (f"estimated peak of live tensors (FakeTensorMode + MemTracker, no arithmetic); OOM above {capacity_gb:g} GB")
    rows = []
    for level, (lo, hi) in enumerate(RESOLUTIONS, start=1):
        for name, make, params in (
                ("DECOR-GAN (x2, no style)", _decor_step(lo, batch), sum(p.numel() for p in DecorGenerator2x().parameters())),
                ("ArchComplete level " + str(level), _level_step(level, shapes[level], batch), _params(shapes[level]))):
            if progress:
                progress(f"{name} {lo}^3 -> {hi}^3")
            gb = _measure_cuda(make) if cuda else _estimate(make)
            peak = "OOM" if gb is None or gb > capacity_gb else round(gb, 2)
            rows.append({"model": name, "resolution": f"{lo}^3 -> {hi}^3", "parameters": params, "peak": peak,
                         "estimate_gb": None if gb is None else round(gb, 2)})
    return {"measure": measure, "batch": batch, "rows": rows}


def _params(shape) -> int:
    from archcomplete.models.unet3d import UNet3D

    with torch.device("meta"):
        return sum(p.numel() for p in UNet3D(shape).parameters())
