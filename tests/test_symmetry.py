"""The plan's symmetries (voxels/symmetry.py) and stage 2's estimate averaged over them
(``Sampler.views``): the views are the augmentation's, they form the subgroups they claim,
and the average is exactly as invariant as its subgroup; one view changes nothing."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from archcomplete.dataset.augment import Augmentation, apply_to_grid
from archcomplete.errors import OptionError
from archcomplete.models.diffusion import Sampler, linear_schedule, subdivide
from archcomplete.train.config import UpsamplerTrain
from archcomplete.upsample.evaluate import sample_states, sampler_label
from archcomplete.upsample.level import denoise_batch, upsample_level
from archcomplete.voxels.symmetry import from_view, plan_views, to_view, view_average


def _asymmetric(seed=0, n=6):
    return torch.from_numpy(np.random.default_rng(seed).random((n, n, n)) < 0.4)


@pytest.mark.parametrize("turns,mirror", [(k, m) for m in (False, True) for k in range(4)])
def test_a_view_is_the_augmentations_turn_and_mirror_and_goes_back(turns, mirror):
    g = _asymmetric()
    viewed = to_view(g, turns, mirror)
    aug = apply_to_grid(g.numpy(), Augmentation(0, quarter_turns=turns, mirror=mirror))
    assert np.array_equal(viewed.numpy(), aug)
    assert torch.equal(from_view(viewed, turns, mirror), g)


@pytest.mark.parametrize("views", [1, 2, 4, 8])
def test_each_view_count_is_a_subgroup_of_distinct_maps(views):
    g = _asymmetric(1)
    pairs = plan_views(views)
    images = [to_view(g, k, m) for k, m in pairs]
    assert len(pairs) == views
    assert len({im.numpy().tobytes() for im in images}) == views          # all distinct on an asymmetric grid
    for k1, m1 in pairs:                                                   # closed under composition
        for k2, m2 in pairs:
            twice = to_view(to_view(g, k1, m1), k2, m2)
            assert any(torch.equal(twice, im) for im in images)
    with pytest.raises(ValueError, match="views"):
        plan_views(3)


def _position_dependent(x):
    """A map that knows where x and y are: no symmetry of its own (the last term is chiral:
    unchanged by quarter turns, negated by a mirror)."""
    n = x.shape[-1]
    v, u = torch.meshgrid(torch.arange(n) - (n - 1) / 2, torch.arange(n) - (n - 1) / 2, indexing="ij")
    return x.float() * (1 + 0.1 * v + 0.01 * u ** 2 + 0.01 * u * v * (u ** 2 - v ** 2))


@pytest.mark.parametrize("views", [2, 4, 8])
def test_the_average_is_exactly_as_symmetric_as_its_subgroup(views):
    g = _asymmetric(2)[None].float()
    avg = view_average(_position_dependent, views, g)
    for k, m in plan_views(views):
        assert torch.allclose(view_average(_position_dependent, views, to_view(g, k, m)), to_view(avg, k, m), atol=1e-6)
    # a map outside the subgroup does not commute: the average really depends on which views
    outside = (1, False) if views == 2 else (0, True)
    if views < 8:
        assert not torch.allclose(view_average(_position_dependent, views, to_view(g, *outside)),
                                  to_view(avg, *outside), atol=1e-4)
    assert torch.equal(view_average(_position_dependent, 1, g), _position_dependent(g))


def _net(seed=0):
    torch.manual_seed(seed)
    conv = torch.nn.Conv3d(2, 1, 3, padding=1)

    def denoiser(x, c, t):
        return conv(torch.cat([x, c], dim=1))
    return denoiser


def test_denoise_batch_averages_over_views_and_one_view_is_the_network_itself():
    den = _net()
    x = torch.randn(3, 8, 8, 8)
    cond = torch.rand(3, 8, 8, 8) < 0.5
    with torch.no_grad():
        plain = den(x[:, None], cond[:, None].float() * 2 - 1, None)[:, 0]
        by_hand = sum(from_view(den(to_view(x, k, m)[:, None], to_view(cond, k, m)[:, None].float() * 2 - 1, None)[:, 0],
                                k, m) for k, m in plan_views(8)) / 8
    assert torch.equal(denoise_batch(den, x, cond, 5, 4, "cpu", precision="fp32"), plain)
    assert torch.allclose(denoise_batch(den, x, cond, 5, 4, "cpu", precision="fp32", views=8), by_hand, atol=1e-6)
    assert not torch.allclose(by_hand, plain, atol=1e-3)


def test_views_reach_every_sampling_path_and_keep_it_inside_the_input():
    sched = linear_schedule(T=50)
    den = _net(1)
    coarse = (np.random.default_rng(3).random((16, 16, 16)) < 0.3)
    one, _ = upsample_level(coarse, den, 8, sched, Sampler("ddim", 2), batch=4)
    eight, _ = upsample_level(coarse, den, 8, sched, Sampler("ddim", 2, views=8), batch=4)
    mask = subdivide(torch.from_numpy(coarse)).numpy()
    assert not np.array_equal(one, eight) and not (eight & ~mask).any()

    class Run:
        schedule = sched

        def denoiser(self):
            return den
    patches = torch.from_numpy(coarse[:8, :8, :8])[None].expand(2, 8, 8, 8).clone()
    a = sample_states(Run(), patches, Sampler("ddim", 1))
    b = sample_states(Run(), patches, Sampler("ddim", 1, views=8))
    assert not torch.allclose(a, b) and torch.equal(b[~subdivide(patches)], a[~subdivide(patches)])


def test_view_counts_are_checked_named_and_costed():
    with pytest.raises(OptionError, match="views"):
        Sampler("ddim", 1, views=3)
    with pytest.raises(OptionError, match="sample_views"):
        UpsamplerTrain(sample_views=6)
    sched = linear_schedule(T=100)
    assert sampler_label(Sampler("ddim", 1, views=8)) == "ddim-1-views8"
    assert sampler_label(Sampler("ddim", 10, 1.0)) == "ddim-10-eta1"
    assert Sampler("ddim", 1, views=8).evaluations(sched) == 8
    assert Sampler("ddim", 5).evaluations(sched) == 5
