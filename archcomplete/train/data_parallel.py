"""DistributedDataParallel for the three recipes, in the form the installed torch asks for.

Each recipe wraps its trained modules once the engine has joined torchrun's process group.
The VQGAN keeps its buffers rank-local in the forward pass: its quantiser's ``usage`` counts
each rank's own hits between checks. torch 2.13 deprecated the ``broadcast_buffers=False``
that said so, with a FutureWarning from every rank for every module, and names
``forward_sync_buffers`` instead. That also syncs the buffers once, from rank 0, when the
module is wrapped; every rank holds the same buffers there (zeros, constants, or the same
checkpoint), so that sync changes nothing. A torch without the new argument gets the old one.
"""

from __future__ import annotations

import inspect
from functools import cache

import torch


@cache
def _takes_forward_sync_buffers() -> bool:
    from torch.nn.parallel import DistributedDataParallel as DDP

    return "forward_sync_buffers" in inspect.signature(DDP.__init__).parameters


def data_parallel(module: torch.nn.Module, device: torch.device, *,
                  sync_buffers_in_forward: bool = True) -> torch.nn.Module:
    """``module`` under DDP on ``device`` (one CUDA device per process, or the CPU under gloo).
    ``sync_buffers_in_forward=False``: each rank's buffers stay its own between forward passes."""
    from torch.nn.parallel import DistributedDataParallel as DDP

    ids = [device.index] if device.type == "cuda" else None
    if sync_buffers_in_forward:
        return DDP(module, device_ids=ids)
    if _takes_forward_sync_buffers():
        return DDP(module, device_ids=ids, forward_sync_buffers=False)
    return DDP(module, device_ids=ids, broadcast_buffers=False)
