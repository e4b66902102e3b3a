"""The tiny VQGAN overfits 2 procedural houses to reconstruction IoU >= 0.87 within 300
steps (about 5 CPU minutes on 2 cores): the codebook does not collapse.

Measured: >= 0.9 in bf16 on a CPU with AMX; 0.895 and 0.985 in fp32 on a Xeon without it
(``--precision auto`` picks fp32 there), so the floor sits below both."""

from __future__ import annotations

import pytest
import torch

from archcomplete.train.config import preset
from archcomplete.train.data import StoreHouses
from archcomplete.train.engine import train
from archcomplete.train.inference import load_vqgan
from archcomplete.train.vqgan import vqgan_recipe


@pytest.mark.slow
@pytest.mark.timeout(1200)   # ~5 min alone on 2 cores; the safety net allows a busy machine
def test_tiny_vqgan_overfits_two_houses(store2, tmp_path):
    store = store2
    cfg = preset("vqgan", "tiny")
    assert cfg.max_steps == 300
    metrics = train(vqgan_recipe(str(store)), cfg, tmp_path / "run", progress=False)
    assert metrics["codes_used"] > 100  # dead-code restarts keep the codebook in use
    model = load_vqgan(tmp_path / "run")
    x = StoreHouses(store).many([0, 1])
    pred = model.decode(model.encode(x)) > 0.5
    truth = x > 0.5
    iou = [float((pred[i] & truth[i]).sum() / (pred[i] | truth[i]).sum()) for i in range(2)]
    assert min(iou) >= 0.87, iou
    assert torch.equal(model.encode(x), model.encode(x))
