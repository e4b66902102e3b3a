"""A tiny level-1 model, trained for a few CPU minutes, beats nearest-neighbour subdivision
in IoU on held-out patches (houses it never saw), with the sampler the tiny preset ships.

Measured (fp32, a Xeon without AMX): after 150 steps 0.770 against subdivision's 0.575; the
floor asks for half that margin."""

from __future__ import annotations

import pytest
from conftest import build_store

from archcomplete.dataset.build import BuildConfig
from archcomplete.train.config import upsampler_preset
from archcomplete.train.engine import train
from archcomplete.train.inference import load_upsampler
from archcomplete.train.upsampler import upsampler_recipe
from archcomplete.upsample.evaluate import heldout_iou


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_tiny_level1_beats_subdivision_on_heldout_patches(tmp_path):
    store = tmp_path / "ds.zarr"
    build_store(store, 12, BuildConfig(houses_per_shard=4))
    cfg = upsampler_preset("tiny", 1).replace(max_steps=150)
    train(upsampler_recipe(str(store), list(range(10))), cfg, tmp_path / "run", progress=False)
    run = load_upsampler(tmp_path / "run")
    result = heldout_iou(run, store, [10, 11], run.default_sampler(), limit=64)
    assert result["patches"] == 64
    assert 0.3 < result["subdivision_iou"] < 0.8          # the baseline is no straw man, nor perfect
    assert result["model_iou"] > result["subdivision_iou"] + 0.1, result
