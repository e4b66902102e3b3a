"""Reading a level's final state as occupancy (voxels/decision.py): the expected-IoU cut is the
brute-force optimum, it takes voxels below p = 1/2 exactly when that pays, ``half`` is the
plain threshold, and every sampling path applies the rule per unit it makes."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
import torch

from archcomplete.errors import OptionError
from archcomplete.models.diffusion import Sampler, keep_one_child, linear_schedule, subdivide
from archcomplete.train.config import UpsamplerTrain
from archcomplete.train.inference import load_upsampler
from archcomplete.upsample.evaluate import sample_patches, sample_states, sampler_label
from archcomplete.upsample.level import upsample_level
from archcomplete.voxels.decision import decided_state, iou_cut


def _expected_iou(p: np.ndarray, chosen: np.ndarray) -> float:
    """The ratio of expected intersection to expected union of a selection."""
    inter = p[chosen].sum()
    return float(inter / (chosen.sum() + p[~chosen].sum())) if chosen.any() else 0.0


@pytest.mark.parametrize("seed", range(6))
def test_the_cut_is_the_best_selection_of_all(seed):
    p = np.random.default_rng(seed).random(9) ** 2
    best = max(_expected_iou(p, np.asarray(c, bool)) for c in itertools.product((0, 1), repeat=len(p)))
    chosen = p > iou_cut(torch.from_numpy(p))
    assert _expected_iou(p, chosen) == pytest.approx(best)


def test_the_cut_takes_a_voxel_below_one_half_exactly_when_it_pays():
    # beside four sure voxels one at 0.48 raises the expected IoU (4/4.48 -> 4.48/5); one at
    # 0.4 lowers it (4/4.4 -> 4.4/5)
    assert 0 < iou_cut(torch.tensor([1.0, 1.0, 1.0, 1.0, 0.48])) < 0.48
    assert iou_cut(torch.tensor([1.0, 1.0, 1.0, 1.0, 0.4])) > 0.4
    # where nothing is sure the likeliest voxel still beats taking none (expected IoU 0)
    assert 0.05 < iou_cut(torch.tensor([0.4, 0.05])) < 0.4
    assert iou_cut(torch.zeros(5)) == 1.0 and iou_cut(torch.zeros(0)) == 1.0


def test_decided_state_cuts_each_patch_alone_or_the_whole_grid_once():
    state = torch.tensor([[1.0, 1.0, 1.0, 1.0, -0.2], [-0.2, -0.9, -1.0, -1.0, -1.0]])   # p = 1 ... 0.4 / 0.4, 0.05
    mask = torch.tensor([[True] * 5, [True, True, True, False, False]])
    assert torch.equal(decided_state(state, mask, "half"), state)
    per = decided_state(state, mask, "iou") > 0
    assert per.tolist() == [[True] * 4 + [False], [True] + [False] * 4]     # patch 1's best voxel is its 0.4
    whole = decided_state(state, mask, "iou", per_unit=False) > 0
    assert whole.tolist() == [[True] * 4 + [False], [False] * 5]            # one cut: beside 4 sure ones, 0.4 is not
    with pytest.raises(ValueError, match="decision"):
        decided_state(state, mask, "mode")


def _net(seed=0):
    torch.manual_seed(seed)
    conv = torch.nn.Conv3d(2, 1, 3, padding=1)
    return lambda x, c, t: conv(torch.cat([x, c], dim=1))


def test_every_sampling_path_applies_the_decision_inside_the_input():
    sched = linear_schedule(T=50)
    den = _net(2)
    coarse = np.random.default_rng(4).random((16, 16, 16)) < 0.3
    mask = subdivide(torch.from_numpy(coarse)).numpy()
    half, _ = upsample_level(coarse, den, 8, sched, Sampler("ddim", 1))
    iou, _ = upsample_level(coarse, den, 8, sched, Sampler("ddim", 1, decision="iou"))
    assert not np.array_equal(half, iou) and not (iou & ~mask).any()

    class Run:
        schedule = sched

        def denoiser(self):
            return den
    patches = torch.from_numpy(coarse[:8, :8, :8])[None].expand(3, 8, 8, 8).clone()
    patches[1] = torch.from_numpy(coarse[8:, 8:, 8:])
    state = sample_states(Run(), patches, Sampler("ddim", 1))
    by_hand = keep_one_child(decided_state(state, subdivide(patches), "iou"), patches)
    assert torch.equal(sample_patches(Run(), patches, Sampler("ddim", 1, decision="iou")), by_hand)
    assert torch.equal(sample_patches(Run(), patches, Sampler("ddim", 1)), keep_one_child(state, patches))


def test_decisions_are_checked_and_named():
    with pytest.raises(OptionError, match="decision"):
        Sampler("ddim", 1, decision="mode")
    with pytest.raises(OptionError, match="sample_decision"):
        UpsamplerTrain(sample_decision="mode")
    with pytest.raises(OptionError, match="steps must be >= 1, got 0"):
        Sampler("ddim", 0)
    run = load_upsampler("pretrained:upsampler1")
    assert run.sampler_with(eta=0.5) == Sampler("ddim", run.train.sample_steps, 0.5, run.train.sample_decision)
    with pytest.raises(OptionError, match="steps must be >= 1, got 0"):   # 0 is not "the run's own"
        run.sampler_with(steps=0)
    assert sampler_label(Sampler("ddim", 1, decision="iou")) == "ddim-1-iou"
    assert sampler_label(Sampler("ddim", 10, 1.0, decision="iou")) == "ddim-10-eta1-iou"
    assert sampler_label(Sampler("ddim", 10, 1.0)) == "ddim-10-eta1"
