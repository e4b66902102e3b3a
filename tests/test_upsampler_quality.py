"""A tiny level-1 model, trained half its recipe's length (75 steps; 49-61 s in the suite with
its 12-house store), beats nearest-neighbour subdivision in IoU on held-out patches (houses
it never saw), with the sampler the tiny preset ships. The 150-step figure is
benchmarks/bench_tiny_recipes.py's, run in the same code.

Measured (fp32, a CPU without AMX; the same figures on two machines): after 75 steps 0.726
against subdivision's 0.575 (after 40: 0.600; after 150: 0.770); the floor asks for half that
margin."""

from __future__ import annotations

import pytest
from conftest import benchmark, build_store

from archcomplete.dataset.build import BuildConfig


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_tiny_level1_beats_subdivision_on_heldout_patches(tmp_path):
    store = tmp_path / "ds.zarr"
    build_store(store, 12, BuildConfig(houses_per_shard=4))
    result = benchmark("bench_tiny_recipes").level1_heldout(store, tmp_path / "run", 75)
    assert result["patches"] == 64
    assert 0.3 < result["subdivision_iou"] < 0.8          # the baseline is no straw man, nor perfect
    assert result["model_iou"] > result["subdivision_iou"] + 0.075, result
