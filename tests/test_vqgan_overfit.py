"""The tiny VQGAN learns 2 procedural houses in a third of its preset's length: after 100
steps both reconstruct at IoU >= 0.45 and over 100 codes are in use (dead-code restarts keep
the codebook from collapsing); encoding is deterministic. The preset's whole claim (IoU >=
0.87 after its 300 steps) is benchmarks/bench_tiny_recipes.py's, run in the same code.

Measured (fp32, an AMD EPYC without AMX, one thread): after 100 steps 0.557 / 0.666 with 159
codes used (0.574 / 0.680 and 170 on two threads; after 60: 0.443 / 0.508; after 150: 0.627 /
0.770; after 300: 0.918 / 0.950). 43-55 s in the suite."""

from __future__ import annotations

import pytest
import torch
from conftest import benchmark

from archcomplete.train.data import StoreHouses
from archcomplete.train.inference import load_vqgan


@pytest.mark.slow
@pytest.mark.timeout(900)   # under a minute in the suite; the safety net allows a busy machine
def test_tiny_vqgan_learns_two_houses_and_keeps_its_codebook_in_use(store2, tmp_path):
    ious, codes_used = benchmark("bench_tiny_recipes").vqgan_overfit(store2, tmp_path / "run", 100)
    assert codes_used > 100
    assert min(ious) >= 0.45, ious
    model = load_vqgan(tmp_path / "run")
    x = StoreHouses(store2).many([0, 1])
    assert torch.equal(model.encode(x), model.encode(x))
