"""Numeric precision of training and inference: ``auto`` | ``fp32`` | ``bf16``.

bf16 autocast is the lever on the development CPUs (AMX / AVX-512 BF16: DESIGN.md §4,
1.5-4x per training step for our Conv3d networks) and on CUDA. ``auto`` picks bf16 where the
device runs it natively (a CUDA device with bf16, a CPU with AMX or AVX-512 BF16) and fp32
elsewhere, where emulated bf16 would only be slower.

Autocast only lowers the matrix products and convolutions; what needs fp32 stays there by
running inside :func:`full_precision`: codebook distances and updates, losses and BCE logits,
diffusion schedule arithmetic (float64 tables, fp32 states), the EMA (fp32 parameters).
"""

from __future__ import annotations

from contextlib import nullcontext

import torch

from archcomplete.errors import OptionError

PRECISIONS = ("auto", "fp32", "bf16")


def bf16_native(device: torch.device | str) -> bool:
    """Whether ``device`` computes bf16 in hardware (emulated bf16 is slower than fp32)."""
    device = torch.device(device)
    if device.type == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    if device.type == "cpu":
        cpu = torch.cpu
        return bool(getattr(cpu, "_is_amx_tile_supported", lambda: False)()
                    or getattr(cpu, "_is_avx512_bf16_supported", lambda: False)())
    return False


def resolve(precision: str, device: torch.device | str) -> str:
    """``fp32`` or ``bf16``: what ``precision`` means on ``device``."""
    if precision not in PRECISIONS:
        raise OptionError(f"unknown precision {precision!r} ({', '.join(PRECISIONS)})")
    if precision == "auto":
        return "bf16" if bf16_native(device) else "fp32"
    return precision


def autocast(precision: str, device: torch.device | str):
    """The context a forward pass runs in: bf16 autocast when ``precision`` resolves to bf16."""
    device = torch.device(device)
    if resolve(precision, device) == "bf16" and device.type in ("cpu", "cuda"):
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return nullcontext()


def full_precision(device: torch.device | str):
    """A region that computes in fp32 even inside :func:`autocast` (its inputs must be cast
    with ``.float()`` by the caller)."""
    device = torch.device(device)
    if device.type in ("cpu", "cuda"):
        return torch.autocast(device.type, enabled=False)
    return nullcontext()
