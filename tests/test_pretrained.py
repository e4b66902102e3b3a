"""The shipped weights (archcomplete/pretrained/) are product: they load with
``weights_only=True``, carry their model cards, and do what the cards say, here checked on
inputs no model trained on: the real houses in ../shared/realdata and procedural houses of
another seed than the training store's. Inference only, seconds per model.

The floors below are the measured figures (model cards, ``make pretrained``) less a margin for
what a test can sample in seconds; see the cards for the full measurements.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.formats.common import sha256_of
from archcomplete.pretrained import MODELS, UPSAMPLERS, card, shipped_run

# the real houses at 64^3 (OR-pool of 512^3): the shipped VQGAN's measured IoU is in its card
REAL_RECONSTRUCTION_FLOOR = 0.55   # every house; measured: 0.63 (kvkh_house.obj) to 0.81, mean 0.73
CARD_KEYS = ("model", "preset", "steps", "wall_s", "machine", "seed", "data", "heldout", "figures", "sha256", "reproduce")


def test_every_model_ships_weights_only_with_its_card():
    total = 0
    for name in MODELS:
        path = shipped_run(name) / "checkpoint.pt"
        state = torch.load(path, map_location="cpu", weights_only=True)
        assert state["weights_only"] and not {"optimizers", "schedulers", "rng"} & set(state), name
        c = card(name)
        assert all(k in c for k in CARD_KEYS), (name, sorted(set(CARD_KEYS) - set(c)))
        assert c["sha256"] == sha256_of(path) and c["preset"] == "cpu" and c["figures"], name
        assert (shipped_run(name) / "card.md").read_text().startswith(f"# {name}")
        total += path.stat().st_size
    assert total <= 40 * 2 ** 20, f"{total / 2 ** 20:.1f} MB of shipped weights"


@pytest.fixture(scope="module")
def real512(realdata):
    from archcomplete.evaluate.realdata import real_house_grids

    return real_house_grids(realdata)


@pytest.fixture(scope="module")
def real64(real512):
    return [(name, g.pooled(8).occ) for name, g in real512]


def test_the_shipped_vqgan_reconstructs_the_real_houses(real64):
    from archcomplete.evaluate.realdata import reconstruction_iou
    from archcomplete.train.runs import load_vqgan

    vq = load_vqgan("pretrained")
    ious = {name: reconstruction_iou(vq, occ) for name, occ in real64}
    assert len(ious) >= 4 and min(ious.values()) > REAL_RECONSTRUCTION_FLOOR, ious
    measured = card("vqgan")["figures"]["real_houses_iou_mean"]
    assert np.mean(list(ious.values())) == pytest.approx(measured, abs=0.02)   # what the card says


# each shipped level alone on the real houses, fed their true coarser grid, beats subdivision
# by this much in mean IoU at every level. On the two smallest houses (the two meshes: the
# IFC houses cost 20 s more) measured +0.08 / +0.07 / +0.08; on all five +0.127 / +0.112 /
# +0.039 (benchmarks/bench_realdata.py --per-level)
REAL_LEVEL_MARGIN_FLOOR = 0.03


def test_each_shipped_level_beats_subdivision_on_the_real_houses(real512):
    from archcomplete.evaluate.realdata import level_rows
    from archcomplete.train.inference import load_upsamplers

    smallest = sorted(real512, key=lambda house: int(house[1].occ.sum()))[:2]
    rows = level_rows(smallest, load_upsamplers("pretrained"))
    assert len(rows) == 6
    for r in rows:
        # the truth lies inside its subdivided OR-pool, so subdivision's IoU is the truth's share
        # of the children; a level keeps some of them and never more than all
        assert r["subdivision_iou"] == pytest.approx(r["fill_truth"], abs=1e-9), r
        assert 0 < r["fill_model"] <= 1, r
    for level in (1, 2, 3):
        mine = [r for r in rows if r["level"] == level]
        margin = np.mean([r["model_iou"] - r["subdivision_iou"] for r in mine])
        assert margin > REAL_LEVEL_MARGIN_FLOOR, (level, margin, mine)


@pytest.fixture(scope="module")
def unseen_store(tmp_path_factory):
    """Procedural houses of seed 7: the shipped models trained on seed 0's."""
    from conftest import build_store

    from archcomplete.dataset.build import BuildConfig

    out = tmp_path_factory.mktemp("unseen") / "ds.zarr"
    build_store(out, 3, BuildConfig(houses_per_shard=3, seed=7))
    return out


@pytest.mark.parametrize("name", UPSAMPLERS)
def test_each_shipped_level_beats_subdivision_on_unseen_patches(unseen_store, name):
    from archcomplete.train.runs import load_upsampler
    from archcomplete.upsample.evaluate import heldout_iou

    run = load_upsampler(f"pretrained:{name}")
    r = heldout_iou(run, unseen_store, [0, 1, 2], run.default_sampler(), limit=48)
    assert r["patches"] == 48 and r["model_iou"] > r["subdivision_iou"] + 0.02, r


def test_a_fresh_install_samples_houses_with_no_run_given(tmp_path):
    res = CliRunner().invoke(app, ["sample", "--n", "4", "--seed", "1", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    grids = [np.load(tmp_path / f"sample_{i:03d}.npz")["occ"] for i in range(4)]
    assert all(g.shape == (64, 64, 64) and g.sum() > 50 for g in grids), [int(g.sum()) for g in grids]


def test_a_fresh_install_encodes_and_reconstructs_a_house_file_with_no_run_given(tmp_path):
    """encode, decode and reconstruct required --run and an npz: a fresh install could not
    reconstruct the house file it had. They now default to the shipped VQGAN and take any
    voxel input, as the applications do; preview and cleanup take any voxel input too."""
    from archcomplete.voxels.npz import load_grid

    runner = CliRunner()
    assert runner.invoke(app, ["houses", "generate", "--n", "1", "--seed", "7", "--out", str(tmp_path)]).exit_code == 0
    house = str(tmp_path / "house_0007_0000.glb")
    res = runner.invoke(app, ["reconstruct", house, "--out", str(tmp_path / "rec.npz")])
    assert res.exit_code == 0, res.output
    iou = float(res.stdout.split("IoU ")[1])
    assert iou > 0.7, res.stdout                       # the card's held-out mean is 0.857
    assert runner.invoke(app, ["encode", house, "--out", str(tmp_path / "t.npy")]).exit_code == 0
    assert runner.invoke(app, ["decode", str(tmp_path / "t.npy"), "--out", str(tmp_path / "dec.npz")]).exit_code == 0
    assert np.array_equal(load_grid(tmp_path / "rec.npz").occ, load_grid(tmp_path / "dec.npz").occ)
    assert runner.invoke(app, ["convert", str(tmp_path / "rec.npz"), "--out", str(tmp_path / "rec.zarr")]).exit_code == 0
    res = runner.invoke(app, ["preview", str(tmp_path / "rec.zarr"), "--out", str(tmp_path / "rec.png")])
    assert res.exit_code == 0 and (tmp_path / "rec.png").stat().st_size > 1000, res.output
    res = runner.invoke(app, ["cleanup", str(tmp_path / "rec.zarr"), "--out", str(tmp_path / "clean.npz")])
    assert res.exit_code == 0 and load_grid(tmp_path / "clean.npz").occ.sum() <= load_grid(tmp_path / "rec.npz").occ.sum()
