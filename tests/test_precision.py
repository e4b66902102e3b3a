"""Precision: what auto/fp32/bf16 resolve to, and what stays fp32 under bf16 autocast."""

from __future__ import annotations

import pytest
import torch

from archcomplete.models.precision import autocast, bf16_native, resolve
from archcomplete.models.vqgan import VQGAN, VQGANShape
from archcomplete.train.config import TrainConfig

SMALL = VQGANShape(channels=(4, 8, 8, 16), res_blocks=1, light_top=True, codebook_size=16, code_dim=8)


def test_precision_names_resolve():
    assert resolve("fp32", "cpu") == "fp32" and resolve("bf16", "cpu") == "bf16"
    assert resolve("auto", "cpu") == ("bf16" if bf16_native("cpu") else "fp32")
    assert resolve("auto", "meta") == "fp32"          # no native bf16 known there
    with pytest.raises(ValueError, match="unknown precision 'half'"):
        resolve("half", "cpu")
    with pytest.raises(ValueError, match="unknown precision 'fp16'"):
        TrainConfig("vqgan", "x", batch_size=2, precision="fp16")


def test_bf16_autocast_lowers_convolutions_only_when_asked():
    conv = torch.nn.Conv3d(1, 4, 3)
    x = torch.rand(1, 1, 6, 6, 6)
    with autocast("bf16", "cpu"):
        assert conv(x).dtype == torch.bfloat16
    with autocast("fp32", "cpu"):
        assert conv(x).dtype == torch.float32


def test_the_quantiser_computes_in_fp32_under_bf16_autocast():
    torch.manual_seed(0)
    model = VQGAN(SMALL).train()
    x = (torch.rand(2, 1, 64, 64, 64) > 0.97).float()
    z = model.encoder(x)
    with autocast("bf16", "cpu"):
        zq, loss, stats = model.quantizer(z)
        ids_bf16 = model.quantizer.codes(z)
    assert zq.dtype == loss.dtype == torch.float32
    assert torch.equal(ids_bf16, model.quantizer.codes(z))       # the same codes as in fp32
    model.quantizer.usage.zero_()
    with autocast("bf16", "cpu"):
        model.quantizer._restart_dead(model.encoder(x).bfloat16())   # the restart writes fp32 rows
    assert model.quantizer.codebook.weight.dtype == torch.float32
    probs = model.eval().decode(model.encode(x, precision="bf16"), precision="bf16")
    assert probs.dtype == torch.float32 and probs.shape == (2, 1, 64, 64, 64)
