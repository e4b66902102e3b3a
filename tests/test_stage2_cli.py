"""The stage-2 commands end to end on a small store: train upsampler per level, detail a
house 64^3 -> 512^3 into npz and Zarr, a store sample as input; exact resume; refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import zarr
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.raster import or_pool
from archcomplete.geometry.voxelize import VoxelGrid, voxelize_parts
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.voxels.npz import load_grid, save_grid

runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, store2, tiny_upsamplers):
    """The session's 2-house store and its tiny level 1-3 runs (tests/conftest.py)."""
    root = tmp_path_factory.mktemp("stage2")
    store = store2
    out = tiny_upsamplers
    grid = voxelize_parts(generate_house(0, 3)[0], 64)
    save_grid(grid, root / "house.npz")
    return root, store, out


def test_runs_know_their_level_and_data(runs):
    _, _, ups = runs
    for level, run in enumerate(ups, start=1):
        state = load_checkpoint(run / "checkpoint.pt", "upsampler")
        assert state["config"]["ddpm"]["level"] == level
        assert (state["metadata"]["coarse"], state["metadata"]["fine"]) == (f"l{4 << level}", f"l{8 << level}")
        assert set(state["modules"]) == {"unet", "ema"}


def test_pretrained_beside_runs_of_ones_own_gives_the_levels_they_do_not(runs, tmp_path):
    """--upsamplers runs/up1,pretrained gave all three shipped levels beside one's own level 1,
    and the command refused the two level-1 runs."""
    from archcomplete.pretrained import shipped_run
    from archcomplete.train.inference import load_upsamplers

    root, _, ups = runs
    for spec in (f"{ups[0]},pretrained", f"pretrained,{ups[0]}"):
        chain = load_upsamplers(spec)
        assert [(r.level, r.path) for r in chain] == [(1, ups[0]), (2, shipped_run("upsampler2")),
                                                      (3, shipped_run("upsampler3"))], spec
    assert [r.path for r in load_upsamplers(f"{ups[2]},{ups[0]},pretrained")] == \
        [ups[2], ups[0], shipped_run("upsampler2")]
    assert [r.path for r in load_upsamplers("pretrained")] == [shipped_run(f"upsampler{k}") for k in (1, 2, 3)]
    res = runner.invoke(app, ["detail", str(root / "house.npz"), "--upsamplers", f"{ups[0]},pretrained", "--to", "256",
                              "--out", str(tmp_path / "d.zarr")])
    assert res.exit_code == 0, res.output
    import zarr

    assert zarr.open_group(str(tmp_path / "d.zarr"), mode="r").attrs["upsamplers"] == [str(ups[0]),
                                                                                         str(shipped_run("upsampler2"))]
    res = runner.invoke(app, ["detail", str(root / "house.npz"), "--upsamplers", f"{ups[0]},{ups[0]},pretrained",
                              "--out", str(tmp_path / "e.zarr")])
    assert res.exit_code == 2 and "two runs for level 1" in res.output       # two of one's own still are


def test_detail_to_512_stays_inside_the_input_and_zarr_equals_npz(runs, tmp_path):
    root, _, ups = runs
    chain = ",".join(map(str, ups))
    res = runner.invoke(app, ["detail", str(root / "house.npz"), "--upsamplers", chain, "--to", "512",
                              "--steps", "1", "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0, res.output
    assert "skipped (empty input)" in res.output
    coarse = load_grid(root / "house.npz")
    fine = load_grid(tmp_path / "d.npz")
    assert fine.occ.shape == (512,) * 3 and fine.pitch_m == pytest.approx(48 / 512)
    assert np.array_equal(fine.origin_m, coarse.origin_m)
    assert not (or_pool(fine.occ, 8) & ~coarse.occ).any()          # never leaves the input
    res = runner.invoke(app, ["detail", str(root / "house.npz"), "--upsamplers", chain, "--to", "512",
                              "--steps", "1", "--fusion", "average", "--overlap", "quarter",
                              "--out", str(tmp_path / "d.zarr")])
    assert res.exit_code == 0, res.output
    group = zarr.open_group(str(tmp_path / "d.zarr"), mode="r")
    assert group.attrs["overlap"] == "quarter"
    assert group.attrs["schema_name"] == "archcomplete.detail" and group.attrs["pitch_m"] == pytest.approx(48 / 512)
    assert group["occupancy"].chunks == (64, 64, 64)
    assert np.array_equal(group["occupancy"][:], fine.occ)          # same seed, same result
    assert [lv["coarse_size"] for lv in group.attrs["levels"]] == [64, 128, 256]
    assert not list(tmp_path.glob("*.tmp*"))
    import json
    from pathlib import Path

    import jsonschema

    schema = json.loads((Path(__file__).parents[1] / "storage_schemas" / "detail.v1.json").read_text())
    jsonschema.validate(dict(group.attrs), schema)
    # the result reads back as an input (for exports and further commands)
    from archcomplete.apps.inputs import load_voxel_input

    back = load_voxel_input(tmp_path / "d.zarr")
    assert np.array_equal(back.occ, fine.occ) and back.pitch_m == pytest.approx(48 / 512)
    group_w = zarr.open_group(str(tmp_path / "d.zarr"), mode="r+")
    group_w.attrs["schema_name"] = "something.else"
    from archcomplete.errors import InputError

    with pytest.raises(InputError, match="a dataset store"):
        load_voxel_input(tmp_path / "d.zarr")


def test_detail_to_128_with_one_level_from_a_store_sample(runs, tmp_path):
    _, store, ups = runs
    res = runner.invoke(app, ["detail", f"{store}#1", "--upsamplers", str(ups[0]), "--to", "128", "--steps", "2",
                              "--fusion", "gaussian", "--eta", "1", "--decision", "iou", "--overlap", "half",
                              "--out", str(tmp_path / "s.npz")])
    assert res.exit_code == 0, res.output
    assert "of 3375 patches" in res.output       # 15^3 at a half overlap of 8, against the quarter's 11^3
    house = zarr.open_group(str(store), mode="r")["houses"][1]
    out = load_grid(tmp_path / "s.npz").occ
    assert out.shape == (128,) * 3 and not (or_pool(out, 2) & ~house).any()


def test_detail_writes_the_format_its_out_names(runs, tmp_path):
    """detail --out took only .npz and .zarr: a designer's `detail x.npz --out house.glb` was
    refused, and the way round it (convert) was not named. It now writes every format convert
    does, each holding the grid the .npz holds; an IFC keeps how it was made."""
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.formats.vox import read_vox

    root, _, ups = runs
    args = ["detail", str(root / "house.npz"), "--upsamplers", str(ups[0]), "--to", "128", "--steps", "1"]
    outs = {}
    for name in ("d.npz", "d.glb", "d.vox", "d.obj", "d.png", "d.ifc"):
        res = runner.invoke(app, [*args, "--out", str(tmp_path / name), *(["--ifc"] if name == "d.ifc" else [])])
        assert res.exit_code == 0, res.output
        outs[name] = tmp_path / name
    fine = load_grid(outs["d.npz"])
    for name in ("d.glb", "d.vox", "d.obj"):      # each reads back as the same 128^3 grid (a mesh on its own)
        back = load_voxel_input(outs[name], None if name == "d.vox" else 128)
        assert back.resolution == 128 and np.array_equal(back.occ, fine.occ), name
    assert read_vox(outs["d.vox"]).pitch_m == pytest.approx(48 / 128)
    assert outs["d.png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = outs["d.ifc"].read_text(errors="replace")
    assert text.startswith("ISO-10303-21;") and str(ups[0].name) in text      # its property set names the run
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(outs)         # --ifc with OUT.ifc: that file
    res = runner.invoke(app, [*args, "--out", str(tmp_path / "x.vtk")])
    assert res.exit_code == 2 and "--out x.vtk: the output must end in .npz, .zarr, .vox, .glb" in res.output
    empty = tmp_path / "empty"
    empty.mkdir()
    save_grid(VoxelGrid.design(np.zeros((64, 64, 64), bool)), empty / "none.npz")
    res = runner.invoke(app, ["detail", str(empty / "none.npz"), "--upsamplers", str(ups[0]), "--to", "128",
                              "--out", str(empty / "none.glb")])
    assert res.exit_code != 0 and "none.npz: has no mass voxels: there is nothing to write as .glb" in res.output
    assert sorted(p.name for p in empty.iterdir()) == ["none.npz"]


def test_detail_options_change_each_levels_own_sampler(runs, tmp_path):
    """--eta (or --steps, --decision) gave every level level 1's step count and decision, and
    on a level that samples in one DDIM step --eta changed nothing, silently."""
    import shutil

    root, _, ups = runs
    level2 = shutil.copytree(ups[1], tmp_path / "up2")
    state = torch.load(level2 / "checkpoint.pt", weights_only=True)
    state["config"]["ddpm"]["sample_steps"] = 3            # a level validated at 3 steps
    torch.save(state, level2 / "checkpoint.pt")
    out = tmp_path / "d.zarr"
    res = runner.invoke(app, ["detail", str(root / "house.npz"), "--upsamplers", f"{ups[0]},{level2}", "--to", "256",
                              "--eta", "0.5", "--out", str(out)])
    assert res.exit_code == 0, res.output
    samplers = zarr.open_group(out, mode="r").attrs["samplers"]
    assert samplers == {"1": {"kind": "ddim", "steps": 1, "eta": 0.5, "decision": "half"},
                        "2": {"kind": "ddim", "steps": 3, "eta": 0.5, "decision": "half"}}
    assert res.stderr.count("note: --eta has no effect") == 1 and "on level 1: it samples in one DDIM step" in res.stderr


def test_refusals_name_the_problem(runs, tmp_path):
    root, store, ups = runs
    house = str(root / "house.npz")
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "512", "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "needs upsampler level(s) 2, 3" in res.output
    res = runner.invoke(app, ["detail", house, "--upsamplers", f"{ups[0]},{ups[1]},{ups[0]}", "--to", "256",
                              "--out", str(tmp_path / "x.npz")])
    assert res.exit_code == 2 and not (tmp_path / "x.npz").exists()
    assert f"two runs for level 1 ({ups[0]} and {ups[0]}): give one per level" in res.stderr, res.output
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--out", str(tmp_path / "x.vtk")])
    assert res.exit_code != 0 and "the output must end in .npz, .zarr" in res.output
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "128", "--decision", "mode",
                              "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "decision must be half or iou, got 'mode'" in res.output
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "128", "--overlap", "third",
                              "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "unknown overlap 'third' (quarter or half)" in res.output
    # a device this machine has not: one line before the models load (was torch's AssertionError)
    absent = [("tpu", "--device must be cpu, cuda or cuda:N, got 'tpu'")]
    if not torch.cuda.is_available():
        absent += [(name, f"--device {name}: this machine has no CUDA device (or torch was built without CUDA); "
                          "use --device cpu") for name in ("cuda", "cuda:1")]   # cuda:1 was named "cuda"
    for device, said in absent:
        res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "128", "--device", device,
                                  "--out", str(tmp_path / "x.npz")])
        assert res.exit_code == 2 and res.stderr.strip() == f"error: {said}", res.output
    assert not (tmp_path / "x.npz").exists()
    # an output place that cannot be written is refused before any detailing, and kept as it was
    (tmp_path / "taken.zarr").write_text("a file")
    (tmp_path / "taken.npz").mkdir()
    for out, extra, said in [("taken.zarr", [], "taken.zarr: is a file, not a folder"),
                             ("taken.npz", [], "taken.npz: is a folder; name a file to write"),
                             ("taken.zarr/d.npz", [], "taken.zarr: cannot be made a folder: it is a file"),
                             ("x.npz", ["--preview", str(tmp_path / "taken.npz")], "taken.npz: is a folder")]:
        res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "128",
                                  "--out", str(tmp_path / out), *extra])
        assert res.exit_code == 1 and said in res.stderr and len(res.stderr.strip().splitlines()) == 1, res.output
    # refused before the work: the result is not written before its preview fails
    assert not (tmp_path / "x.npz").exists()
    # a slip of --out onto the training store (or any folder that is not a result) deletes nothing
    stamp = sorted(p.relative_to(store) for p in store.rglob("*"))
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(ups[0]), "--to", "128", "--out", str(store)])
    assert res.exit_code == 1 and "holds a Zarr store of another kind (archcomplete.dataset); detail replaces only" \
        in res.stderr, res.output
    assert sorted(p.relative_to(store) for p in store.rglob("*")) == stamp
    assert (tmp_path / "taken.zarr").read_text() == "a file" and not any((tmp_path / "taken.npz").iterdir())
    vq = tmp_path / "vq"
    runner.invoke(app, ["train", "vqgan", "--data", str(store), "--out", str(vq), "--max-steps", "1"])
    res = runner.invoke(app, ["detail", house, "--upsamplers", str(vq), "--to", "128", "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "a vqgan checkpoint, expected upsampler" in res.output
    res = runner.invoke(app, ["detail", f"{store}#99", "--upsamplers", str(ups[0]), "--to", "128",
                              "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "no house 99" in res.output
    small = tmp_path / "small.npz"
    save_grid(voxelize_parts(generate_house(0, 3)[0], 64).pooled(2), small)
    res = runner.invoke(app, ["detail", str(small), "--upsamplers", str(ups[0]), "--to", "128",
                              "--out", str(tmp_path / "x.npz")])
    assert res.exit_code != 0 and "32^3 input cannot be detailed" in res.output
    res = runner.invoke(app, ["train", "upsampler", "--level", "4", "--data", str(store), "--out", str(tmp_path / "u")])
    assert res.exit_code != 0 and "--level must be 1, 2 or 3" in res.output
    assert not (tmp_path / "x.npz").exists() and not (tmp_path / "u").exists()


def test_upsampler_resume_equals_an_uninterrupted_run(runs, tmp_path):
    _, store, _ = runs
    whole, parts = tmp_path / "whole", tmp_path / "parts"
    assert runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(whole),
                               "--max-steps", "4"]).exit_code == 0
    assert runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(parts),
                               "--max-steps", "2"]).exit_code == 0
    assert runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(parts),
                               "--max-steps", "4", "--resume"]).exit_code == 0
    a = load_checkpoint(whole / "checkpoint.pt", "upsampler")["modules"]
    b = load_checkpoint(parts / "checkpoint.pt", "upsampler")["modules"]
    for name in ("unet", "ema"):
        for k in a[name]:
            assert torch.equal(a[name][k], b[name][k]), (name, k)
    import json

    last = lambda run: json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])  # noqa: E731
    assert last(whole)["step"] == last(parts)["step"] == 4 and last(whole)["loss"] == last(parts)["loss"]

    # a resume with another network (a wrong --preset or --level) or another --patch is one line,
    # and the run is kept
    before = (parts / "checkpoint.pt").read_bytes()
    for wrong, said in ((["--level", "1", "--preset", "cpu"], "another network (ddpm.shape.base 16 in the run, 32 in"),
                        (["--level", "2"], "another network (ddpm.level 1 in the run, 2 in this config"),
                        (["--level", "1", "--patch", "4"], "other diffusion settings (ddpm.patch 8 in the run, 4 in")):
        res = runner.invoke(app, ["train", "upsampler", *wrong, "--data", str(store), "--out", str(parts),
                                  "--max-steps", "5", "--resume"])
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1 and "Traceback" not in res.output, res.output
        assert lines[0].startswith(f"error: {parts / 'checkpoint.pt'}: holds a run of {said}") and \
            f"--config {parts / 'config.json'}" in lines[0], lines
    assert (parts / "checkpoint.pt").read_bytes() == before
    res = runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(parts),
                              "--max-steps", "5", "--resume", "--config", str(parts / "config.json")])
    assert res.exit_code == 0 and load_checkpoint(parts / "checkpoint.pt", "upsampler")["step"] == 5, res.output


def test_cooldown_lengthens_the_run_and_decays_its_lr_to_near_zero():
    from archcomplete.errors import OptionError
    from archcomplete.train.config import TrainConfig, upsampler_preset

    cfg = TrainConfig("upsampler", "t", batch_size=16, epochs=0.7, max_steps=9_000, cooldown_steps=2_000)
    total = cfg.steps_for(140_000)
    assert total == 6125 + 2000                                          # the epochs, then the cooldown
    assert cfg.replace(max_steps=100).steps_for(140_000) == 100          # max_steps caps the whole run
    assert [cfg.lr_factor(s, total) for s in (0, 6124)] == [1.0, 1.0]
    assert cfg.lr_factor(6125, total) == pytest.approx(2000 / 2001)
    assert cfg.lr_factor(total - 1, total) == pytest.approx(1 / 2001)
    assert cfg.replace(max_steps=4).lr_factor(0, 4) == pytest.approx(4 / 5)   # a short run decays throughout
    assert cfg.replace(cooldown_steps=0).lr_factor(total - 1, total) == 1.0
    with pytest.raises(OptionError, match="cooldown_steps must be >= 0"):
        cfg.replace(cooldown_steps=-1)
    shipped = upsampler_preset("cpu", 3)
    assert shipped.steps_for(140_000) - shipped.cooldown_steps == 6125   # the shipped constant-lr phase


def test_a_constant_lr_run_resumed_with_a_cooldown_is_the_run_that_had_it(runs, tmp_path):
    from archcomplete.train.config import upsampler_preset
    from archcomplete.train.engine import train
    from archcomplete.train.upsampler import upsampler_recipe

    _, store, _ = runs
    tiny = upsampler_preset("tiny", 1).replace(max_steps=4, log_every=1, ckpt_every=2)
    with_cooldown = tiny.replace(cooldown_steps=2)
    train(upsampler_recipe(str(store)), with_cooldown, tmp_path / "whole", progress=False)
    train(upsampler_recipe(str(store)), tiny.replace(max_steps=2), tmp_path / "parts", progress=False)
    train(upsampler_recipe(str(store)), with_cooldown, tmp_path / "parts", resume=True, progress=False)
    train(upsampler_recipe(str(store)), tiny, tmp_path / "constant", progress=False)
    states = {n: load_checkpoint(tmp_path / n / "checkpoint.pt", "upsampler") for n in ("whole", "parts", "constant")}
    a, b, c = (states[n]["modules"]["unet"] for n in ("whole", "parts", "constant"))
    assert all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], c[k]) for k in a)                   # the cooldown changed the last steps
    lr = states["whole"]["optimizers"]["unet"]["param_groups"][0]["lr"]
    assert lr == pytest.approx(tiny.ddpm.lr / 3)                          # step 3 of 4: factor 1/3


def test_final_step_fraction_moves_only_the_diffusion_step_to_the_last(runs):
    """With the fraction 1 every sample trains at t = T - 1 (one-step DDIM's only step) and
    draws the same crops and noise as without it; 0 (the paper's uniform t) is the default."""
    import dataclasses

    from archcomplete.errors import OptionError
    from archcomplete.train.config import upsampler_preset
    from archcomplete.train.upsampler import upsampler_recipe

    _, store, _ = runs
    tiny = upsampler_preset("tiny", 1)
    assert tiny.ddpm.final_step_fraction == 0.0 and upsampler_preset("cpu", 3).ddpm.final_step_fraction == 0.0
    draws = {}
    for fraction in (0.0, 0.5, 1.0):
        cfg = tiny.replace(ddpm=dataclasses.replace(tiny.ddpm, final_step_fraction=fraction))
        recipe = upsampler_recipe(str(store))(cfg, torch.device("cpu"), 1)
        indices, coarse, fine = recipe.batch(list(range(16)), torch.device("cpu"))
        draws[fraction] = recipe.noised(indices, coarse, fine, step=3)
    T = tiny.ddpm.timesteps
    t0, t_half, t1 = (draws[f][2] for f in (0.0, 0.5, 1.0))
    assert (t1 == T - 1).all() and not (t0 == T - 1).any()
    assert 0 < int((t_half == T - 1).sum()) < 16 and bool(((t_half == T - 1) | (t_half == t0)).all())
    for k in (3, 4, 5):            # eps, mask, fine: the same draws whatever the fraction
        assert torch.equal(draws[0.0][k], draws[1.0][k])
    with pytest.raises(OptionError, match="final_step_fraction must lie in"):
        dataclasses.replace(tiny.ddpm, final_step_fraction=1.5)
