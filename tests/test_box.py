"""The training box (train/box.py): its arithmetic, the 2.5D loss on a box equal to the whole
grid's, and a VQGAN run that trains on the box and records it."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from archcomplete.models.perceptual import Perceptual25D, load_vgg16
from archcomplete.train.box import Box, occupied_box
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.data import StoreHouses
from archcomplete.train.engine import train
from archcomplete.train.vqgan import vqgan_recipe
from tests.test_engine import MICRO


def _grid(*voxels):
    g = np.zeros((64, 64, 64), dtype=bool)
    for v in voxels:
        g[v] = True
    return g


def test_box_grows_by_the_margin_and_out_to_whole_tokens():
    box = occupied_box(_grid((3, 20, 40)), margin=8)
    assert (box.lo, box.hi) == ((0, 8, 32), (16, 32, 56))
    assert box.fraction == 16 * 24 * 24 / 64 ** 3
    assert occupied_box(_grid((3, 20, 40), (63, 1, 60)), margin=8) == Box((0, 0, 32), (64, 32, 64))  # clipped
    assert occupied_box(_grid((8, 8, 8)), margin=0) == Box((8, 8, 8), (16, 16, 16))   # a token exactly
    assert occupied_box(_grid(), margin=8) == Box((0, 0, 0), (8, 8, 8))
    assert occupied_box(np.ones((64,) * 3, bool), margin=8).full
    with pytest.raises(ValueError, match="64"):
        occupied_box(np.zeros((32, 32, 32), bool), margin=8)


def test_perceptual_loss_on_the_box_is_the_whole_grids():
    vgg, _ = load_vgg16("random")
    loss = Perceptual25D(vgg, size=32)
    g = torch.Generator().manual_seed(0)
    box = Box((0, 8, 16), (24, 48, 56))
    a, b = torch.zeros(2, 1, 64, 64, 64), torch.zeros(2, 1, 64, 64, 64)
    inside = (slice(None), slice(None), slice(0, 20), slice(12, 44), slice(20, 50))
    a[inside] = (torch.rand(a[inside].shape, generator=g) > 0.8).float()
    b[inside] = torch.rand(b[inside].shape, generator=g)
    whole = loss(b, a)
    assert float(whole) > 0
    assert float(loss(box.cut(b), box.cut(a), box)) == pytest.approx(float(whole), rel=1e-5)
    for full, cut in zip(Perceptual25D.projections(b), Perceptual25D.projections(box.cut(b), box)):
        assert torch.allclose(full, cut, atol=1e-6)


def test_a_run_trains_on_the_box_of_its_houses_and_records_it(store2, tmp_path):
    store = store2
    houses = StoreHouses(store)
    union = np.asarray(houses.many([0, 1]))[:, 0].astype(bool).any(0)
    assert np.array_equal(houses.occupied(slab=1), union)
    expected = occupied_box(union, margin=8)
    assert not expected.full and expected.fraction < 0.5

    cfg = MICRO.replace(max_steps=2, vqgan=dataclasses.replace(MICRO.vqgan, box_margin=8))
    recipe = vqgan_recipe(str(store))(cfg, torch.device("cpu"), 1)
    x, box = recipe.batch([0, 1], torch.device("cpu"))
    assert box == expected and x.shape[2:] == tuple(np.subtract(expected.hi, expected.lo))
    train(vqgan_recipe(str(store)), cfg, tmp_path / "run", progress=False)
    recorded = load_checkpoint(tmp_path / "run" / "checkpoint.pt")["metadata"]["training_box"]
    assert (tuple(recorded["lo"]), tuple(recorded["hi"])) == (expected.lo, expected.hi)


def test_a_step_may_take_its_own_batch_box_inside_the_set_box(store3, tmp_path):
    store = store3
    houses = StoreHouses(store)
    grids = np.asarray(houses.many([0, 1, 2]))[:, 0].astype(bool)
    cfg = MICRO.replace(vqgan=dataclasses.replace(MICRO.vqgan, box_margin=8, box_per_batch=True))
    recipe = vqgan_recipe(str(store))(cfg, torch.device("cpu"), 1)
    assert recipe.box == occupied_box(grids.any(0), margin=8)
    for batch in ([0], [1, 2], [2, 0]):
        plan = recipe.plan(batch)
        own = plan.box
        assert own == occupied_box(grids[batch].any(0), margin=8) and plan.turns == {}
        assert all(a >= b for a, b in zip(own.lo, recipe.box.lo)) and all(a <= b for a, b in zip(own.hi, recipe.box.hi))
        x, box = recipe.batch(batch, torch.device("cpu"), plan)
        assert box == own and x.shape[2:] == tuple(np.subtract(own.hi, own.lo))
        assert int(x.sum()) == int(grids[batch].sum())       # the whole of each house is inside


def test_turns_are_the_eight_symmetries_and_the_box_holds_every_turn(store3):
    from archcomplete.train.augment import draw_turn, turn, turned_bounds
    from archcomplete.train.box import occupied_bounds

    grid = np.asarray(StoreHouses(store3).many([0]))[0, 0].astype(bool)
    g = torch.from_numpy(grid)
    images = {(k, m): turn(g, k, m).numpy() for k in range(4) for m in (False, True)}
    assert len({im.tobytes() for im in images.values()}) == 8          # a house with no symmetry of its own
    assert all(int(im.sum()) == int(grid.sum()) for im in images.values())   # exact: no voxel lost or made
    assert np.array_equal(turn(turn(g, 1, False), 3, False).numpy(), grid)
    held = turned_bounds(occupied_bounds(grid)[None])[0]
    for im in images.values():
        b = occupied_bounds(im)
        assert (b[:3] >= held[:3]).all() and (b[3:] <= held[3:]).all()
    assert (held[[0, 3]] == occupied_bounds(grid)[[0, 3]]).all()         # z is never turned
    draws = [draw_turn(0, step, 5) for step in range(64)]
    assert draws == [draw_turn(0, step, 5) for step in range(64)] and len(set(draws)) == 8


def test_the_augmented_cooldown_turns_houses_and_restarts_the_lr(store3, tmp_path):
    cfg = MICRO.replace(max_steps=10, cooldown_steps=4,
                        vqgan=dataclasses.replace(MICRO.vqgan, box_margin=8, box_per_batch=True, lr_floor=0.1,
                                                  cooldown_lr=5e-4, cooldown_augment=True))
    recipe = vqgan_recipe(str(store3))(cfg, torch.device("cpu"), 1)
    assert recipe.cooldown_start == 6
    lr = [recipe.lr_factor(s) for s in range(10)]
    assert lr[0] == 1.0 and lr[5] < lr[6] == pytest.approx(0.5) and lr[9] > 0.1 and lr[6] > lr[7] > lr[8] > lr[9]
    assert recipe.plan([0, 1], 5).turns == {}
    plan = recipe.plan([0, 1, 2], 7)
    assert set(plan.turns) == {0, 1, 2} and plan.turns == recipe.plan([0, 1, 2], 7).turns
    x, box = recipe.batch([1, 2], torch.device("cpu"), plan)
    grids = np.asarray(StoreHouses(store3).many([1, 2]))[:, 0]
    assert [int(v.sum()) for v in x] == [int(g.sum()) for g in grids]   # every turned house inside its box



def test_a_vqgan_resumed_with_an_augmented_cooldown_is_the_run_that_had_it(store3, tmp_path):
    first = MICRO.replace(max_steps=4,
                          vqgan=dataclasses.replace(MICRO.vqgan, box_margin=8, box_per_batch=True, lr_floor=0.1,
                                                    disc_start=100))
    whole = first.replace(max_steps=6, cooldown_steps=2,
                          vqgan=dataclasses.replace(first.vqgan, cooldown_lr=5e-4, cooldown_augment=True))
    train(vqgan_recipe(str(store3)), whole, tmp_path / "whole", progress=False)
    train(vqgan_recipe(str(store3)), first, tmp_path / "parts", progress=False)
    train(vqgan_recipe(str(store3)), whole, tmp_path / "parts", resume=True, progress=False)
    a, b = (load_checkpoint(tmp_path / n / "checkpoint.pt")["modules"]["vqgan"] for n in ("whole", "parts"))
    assert all(torch.equal(a[k], b[k]) for k in a)
