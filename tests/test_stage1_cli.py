"""The stage-1 commands end to end on a small store: train vqgan, reconstruct, encode and
decode, train transformer (which knows its VQGAN), sample; and their refusals."""

from __future__ import annotations

import numpy as np
import pytest
from conftest import build_store
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.dataset.build import BuildConfig
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import voxelize_parts
from archcomplete.voxels.npz import load_grid, save_grid

runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, store2, tiny_stage1):
    """The session's 2-house store and its tiny VQGAN and transformer runs (tests/conftest.py)."""
    root = tmp_path_factory.mktemp("stage1")
    store = store2
    vq, gpt = tiny_stage1
    grid = voxelize_parts(generate_house(0, 0)[0], 64)
    save_grid(grid, root / "house.npz")
    return root, store, vq, gpt


def test_reconstruct_equals_decode_of_encode(runs, tmp_path):
    root, _, vq, _ = runs
    assert runner.invoke(app, ["reconstruct", str(root / "house.npz"), "--run", str(vq),
                               "--out", str(tmp_path / "rec.npz")]).exit_code == 0
    assert runner.invoke(app, ["encode", str(root / "house.npz"), "--run", str(vq),
                               "--out", str(tmp_path / "t.npy")]).exit_code == 0
    tokens = np.load(tmp_path / "t.npy")
    assert tokens.shape == (512,) and tokens.max() < 512
    assert runner.invoke(app, ["decode", str(tmp_path / "t.npy"), "--run", str(vq),
                               "--out", str(tmp_path / "dec.npz")]).exit_code == 0
    assert np.array_equal(load_grid(tmp_path / "rec.npz").occ, load_grid(tmp_path / "dec.npz").occ)


def test_sample_writes_grids_previews_and_parameters(runs, tmp_path):
    _, _, _, gpt = runs
    res = runner.invoke(app, ["sample", "--run", str(gpt), "--n", "2", "--top-k", "20", "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    names = {p.name for p in tmp_path.iterdir()}
    assert {"sample_000.npz", "sample_000.png", "sample_001.npz", "sample_001.png", "samples.json",
            "sample_000.tokens.npy", "sample_001.tokens.npy"} <= names
    assert names <= {f"sample_00{i}{s}" for i in (0, 1) for s in (".npz", ".png", ".vox", ".glb", ".tokens.npy")} | \
        {"samples.json", "index.html", ".archcomplete.lock"}   # index.html: every design in 3D (the gallery
    # page); the lock: one run writes into the folder at a time (folder_lock)
    assert load_grid(tmp_path / "sample_000.npz").occ.shape == (64, 64, 64)
    again = tmp_path / "again"
    runner.invoke(app, ["sample", "--run", str(gpt), "--n", "2", "--top-k", "20", "--out", str(again)])
    assert np.array_equal(load_grid(again / "sample_001.npz").occ, load_grid(tmp_path / "sample_001.npz").occ)


def test_a_finer_grid_of_the_cube_is_or_pooled_to_the_design(runs, tmp_path):
    """A detailed design or a model converted at its own voxel size (convert --resolution 256)
    was refused by encode, reconstruct and every application ('a 128^3 grid; the VQGAN
    takes 64^3'): it is now OR-pooled, as the dataset's coarse levels are made from its fine
    ones, and the command says so."""
    root, _, vq, gpt = runs
    big = voxelize_parts(generate_house(0, 0)[0], 128)
    save_grid(big, tmp_path / "big.npz")
    save_grid(big.pooled(2), tmp_path / "pooled.npz")
    said = {}
    for name in ("big", "pooled"):
        res = runner.invoke(app, ["encode", str(tmp_path / f"{name}.npz"), "--run", str(vq),
                                  "--out", str(tmp_path / f"{name}.npy")])
        assert res.exit_code == 0, res.output
        said[name] = res.stderr
    assert "big.npz: a 128^3 grid, OR-pooled to the 64^3 design" in said["big"] and "OR-pooled" not in said["pooled"]
    assert np.array_equal(np.load(tmp_path / "big.npy"), np.load(tmp_path / "pooled.npy"))
    res = runner.invoke(app, ["vary", str(tmp_path / "big.npz"), "--run", str(gpt), "--n", "1", "--out", str(tmp_path / "v")])
    assert res.exit_code == 0, res.output
    assert "big.npz: a 128^3 grid, OR-pooled to the 64^3 design (a voxel of 0.75 m is mass where any of its 2^3" \
        in res.stderr


def test_refusals_name_the_file(runs, tmp_path):
    root, store, vq, gpt = runs
    res = runner.invoke(app, ["reconstruct", str(root / "house.npz"), "--run", str(gpt), "--out", str(tmp_path / "x.npz")])
    assert res.exit_code == 1 and "a transformer checkpoint, expected vqgan" in res.stderr
    odd = np.zeros((96, 96, 96), bool)
    odd[:4, 40:50, 40:50] = True
    np.savez(tmp_path / "odd.npz", occ=odd, origin_m=np.zeros(3), pitch_m=np.float64(0.5))
    res = runner.invoke(app, ["encode", str(tmp_path / "odd.npz"), "--run", str(vq)])
    assert res.exit_code == 1 and "odd.npz: a 96^3 grid; designs are 64^3 (or a finer grid of the design cube" in res.stderr
    res = runner.invoke(app, ["train", "vqgan", "--data", str(store), "--out", str(vq), "--max-steps", "3"])
    assert res.exit_code == 2 and "--resume" in res.stderr
    res = runner.invoke(app, ["train", "vqgan", "--data", str(store), "--out", str(tmp_path / "r"), "--preset", "huge"])
    assert res.exit_code == 2 and "no preset 'huge'" in res.stderr
    # the transformer's --vqgan: a folder without a checkpoint, or a run of another kind, is one line
    for vqgan, said in ((tmp_path / "none", f"{tmp_path / 'none' / 'checkpoint.pt'}: no such checkpoint"),
                        (gpt, "a transformer checkpoint, expected vqgan")):
        res = runner.invoke(app, ["train", "transformer", "--data", str(store), "--vqgan", str(vqgan),
                                  "--out", str(tmp_path / "t"), "--max-steps", "1"])
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1 and said in lines[0], res.output
        assert not (tmp_path / "t").exists()


def test_holdout_keeps_the_last_valid_houses_out_of_training(runs, tmp_path):
    from archcomplete.train.data import StoreHouses, training_positions

    root, store, vq, gpt = runs
    assert training_positions(store, 0) is None
    assert training_positions(store, 1) == [0]
    houses = StoreHouses(store, training_positions(store, 1))
    assert len(houses) == 1 and houses.indices == [0]
    res = runner.invoke(app, ["train", "vqgan", "--data", str(store), "--out", str(tmp_path / "h"), "--holdout", "2"])
    assert res.exit_code == 1 and "--holdout 2 leaves no house to train on (2 valid houses)" in res.stderr
    assert not (tmp_path / "h" / "checkpoint.pt").exists()


def test_holdout_also_keeps_out_the_other_variants_of_a_held_out_source(tmp_path):
    from archcomplete.train.data import training_positions

    store = tmp_path / "aug.zarr"
    build_store(store, 2, BuildConfig(houses_per_shard=4, augment=2))   # rows: s0 v0, s0 v1, s1 v0, s1 v1
    assert training_positions(store, 1) == [0, 1]      # row 2 shares its source with the held-out row 3
    assert training_positions(store, 2) == [0, 1]


def test_holdout_also_keeps_out_a_copy_of_a_held_out_file_under_another_name(tmp_path):
    """Sources were told apart by name: a held-out file's copy under another name trained, so
    evaluation (which knows a source by its content) found the held-out house seen."""
    import shutil

    from archcomplete.train.data import training_positions

    houses = tmp_path / "houses"
    assert runner.invoke(app, ["houses", "generate", "--n", "2", "--out", str(houses)]).exit_code == 0
    shutil.copy(houses / "house_0000_0000.glb", houses / "zz_copy.glb")    # planned last: the held-out one
    store = tmp_path / "copies.zarr"
    build_store(store, 0, BuildConfig(houses_per_shard=4), sources=[houses])
    assert training_positions(store, 1) == [1]      # house 0 is the held-out file's content


def test_cached_tokens_of_a_store_rebuilt_in_place_are_encoded_again(runs, store3, tmp_path):
    """A transformer run stopped before its first checkpoint keeps its tokens; were the store
    rebuilt in the same place meanwhile, reusing them would train on the old store's houses."""
    import shutil

    from archcomplete.train.runs import tokens_source

    _, store, vq, _ = runs
    place = tmp_path / "ds.zarr"
    shutil.copytree(store, place)
    before = tokens_source(place, vq)
    shutil.rmtree(place)
    shutil.copytree(store3, place)                     # three houses now, where there were two
    assert tokens_source(place, vq) != before
    run = tmp_path / "gpt"
    run.mkdir()
    np.save(run / "tokens.npy", np.zeros((2, 512), np.int16))   # the old store's tokens, stamped as such
    (run / "tokens.source").write_text(before)
    res = runner.invoke(app, ["train", "transformer", "--data", str(place), "--vqgan", str(vq), "--out", str(run),
                              "--max-steps", "1"])
    assert res.exit_code == 0, res.output
    assert np.load(run / "tokens.npy").shape == (3, 512)      # encoded again: the rebuilt store has 3 houses


def test_a_run_or_designs_given_the_store_as_out_are_refused(runs, tmp_path):
    import shutil

    _, store, _, gpt = runs
    data = shutil.copytree(store, tmp_path / "ds.zarr")
    before = sorted(p.name for p in data.iterdir())
    for args in (["train", "vqgan", "--data", str(data), "--out", str(data), "--max-steps", "1"],
                 ["train", "vqgan", "--data", str(data), "--out", str(data / "runs" / "vq"), "--max-steps", "1"],
                 ["sample", "--run", str(gpt), "--n", "1", "--out", str(data)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 1 and "this output goes outside it: choose another output place" in res.stderr, args
        assert len(res.stderr.strip().splitlines()) == 1
    assert sorted(p.name for p in data.iterdir()) == before


def test_a_transformer_resumed_on_another_vqgan_is_refused_before_it_encodes(runs, tmp_path, monkeypatch):
    """The refusal comes before the store is encoded with the other VQGAN: minutes on a
    large store, and the run's cached tokens would have been replaced by the wrong ones."""
    import shutil

    import torch

    import archcomplete.train.runs as train_runs

    _, store, vq, gpt = runs
    run = shutil.copytree(gpt, tmp_path / "gpt")
    other = shutil.copytree(vq, tmp_path / "other-vq")
    state = torch.load(other / "checkpoint.pt", weights_only=True)
    state["metadata"]["retrained"] = True        # another VQGAN: another checkpoint digest
    torch.save(state, other / "checkpoint.pt")
    cached = {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()}
    monkeypatch.setattr(train_runs, "encode_store", lambda *a, **k: pytest.fail("encoded before the refusal"))
    res = runner.invoke(app, ["train", "transformer", "--data", str(store), "--vqgan", str(other), "--out", str(run),
                              "--resume", "--max-steps", "9"])
    assert res.exit_code == 1, res.output
    assert "trained on the tokens of the VQGAN run" in res.stderr and f"not of {other.resolve()}" in res.stderr
    assert {p.name: p.read_bytes() for p in run.iterdir() if p.is_file()} == cached
