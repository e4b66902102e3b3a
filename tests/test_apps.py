"""The design applications end to end on tiny runs: every command writes npz grids, .vox,
.glb and PNG exports and a JSON sidecar, reproducibly; and their token-level contracts."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from archcomplete.apps.designs import plan_cells, plan_from_png, swap_mutation
from archcomplete.cli import app
from archcomplete.formats.vox import vox_occupancy, write_vox
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import VoxelGrid, voxelize_parts
from archcomplete.voxels.npz import load_grid, save_grid

runner = CliRunner()
REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"


@pytest.fixture(scope="module")
def setup(tmp_path_factory, tiny_stage1, tiny_upsamplers):
    """The session's tiny transformer and level-1 runs on the 2-house store (tests/conftest.py)."""
    root = tmp_path_factory.mktemp("apps")
    _, gpt = tiny_stage1
    up1 = tiny_upsamplers[0]
    for i in range(2):
        save_grid(voxelize_parts(generate_house(0, i)[0], 64), root / f"h{i}.npz")
    return root, gpt, up1


def _tokens(folder: Path, app_name: str) -> np.ndarray:
    return np.stack([np.load(p) for p in sorted(folder.glob(f"{app_name}_*.tokens.npy"))])


def _check_outputs(folder: Path, app_name: str, n: int) -> dict:
    side = json.loads((folder / f"{app_name}.json").read_text())
    assert len(side["results"]) == n
    for i in range(n):
        stem = folder / f"{app_name}_{i:03d}"
        assert load_grid(stem.with_suffix(".npz")).occ.shape == (64, 64, 64)
        assert stem.with_suffix(".png").exists()
        if i not in side["empty_results"]:
            import trimesh

            assert len(trimesh.load(stem.with_suffix(".glb"), force="mesh").faces) > 0
            assert vox_occupancy(stem.with_suffix(".vox"))[0].sum() == load_grid(stem.with_suffix(".npz")).occ.sum()
    return side


def test_complete_keeps_the_observed_half(setup, tmp_path):
    root, gpt, _ = setup
    res = runner.invoke(app, ["complete", str(root / "h0.npz"), "--run", str(gpt), "--keep", "Half-Z", "--n", "2",
                              "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    side = _check_outputs(tmp_path, "complete", 2)
    assert side["keep"] == "half-z" and side["input_sha256"]           # recorded as the value it names
    tok = _tokens(tmp_path, "complete")
    from archcomplete.apps.completion import keep_cells, observed_voxels
    from archcomplete.apps.designs import Models

    m = Models(gpt)
    house = load_grid(root / "h0.npz").occ
    cells = keep_cells("half-z", house).reshape(-1)
    assert 0 < cells.sum() < 256                                       # the house's lower half, not the cube's
    assert side["kept_cells"] == cells.sum() and side["input_voxels"] == house.sum()
    assert 0 < side["observed_voxels"] < side["input_voxels"]           # what was kept, said beside the results
    assert (f"complete: --keep half-z keeps {cells.sum()} of the 512 token cells, holding {side['observed_voxels']} "
            f"of the input's {house.sum()} voxels; the rest is sampled") in res.stderr       # and said first
    observed = m.encode(observed_voxels(house, cells.reshape(8, 8, 8))).numpy()
    assert (tok[:, cells] == observed[cells]).all()                    # the lower half, token for token


def test_interpolate_takes_every_token_from_a_parent_and_is_reproducible(setup, tmp_path):
    root, gpt, _ = setup
    args = ["interpolate", str(root / "h0.npz"), str(root / "h1.npz"), "--run", str(gpt), "--n", "3", "--seed", "4"]
    assert runner.invoke(app, args + ["--out", str(tmp_path / "a")]).exit_code == 0
    assert runner.invoke(app, args + ["--out", str(tmp_path / "b")]).exit_code == 0
    _check_outputs(tmp_path / "a", "interpolate", 3)
    from archcomplete.apps.designs import Models

    m = Models(gpt)
    ta, tb = (m.encode(load_grid(root / f"h{i}.npz").occ).numpy() for i in (0, 1))
    tok = _tokens(tmp_path / "a", "interpolate")
    assert ((tok == ta) | (tok == tb)).all()
    assert ((tok == ta) & (tok != tb)).any() and ((tok == tb) & (tok != ta)).any()    # both parents contribute
    for i in range(3):
        f = f"interpolate_{i:03d}.npz"
        assert np.array_equal(load_grid(tmp_path / "a" / f).occ, load_grid(tmp_path / "b" / f).occ)


def test_vary_changes_at_most_twice_the_swaps_and_keeps_the_multiset(setup, tmp_path):
    root, gpt, _ = setup
    assert runner.invoke(app, ["vary", str(root / "h1.npz"), "--run", str(gpt), "--swaps", "16", "--n", "2",
                               "--out", str(tmp_path)]).exit_code == 0
    _check_outputs(tmp_path, "vary", 2)
    tokens = torch.randint(0, 512, (512,), generator=torch.Generator().manual_seed(0))
    out = swap_mutation(tokens, swaps=16, n=5, seed=1)
    for row in out:
        assert int((row != tokens).sum()) <= 32
        assert torch.equal(torch.sort(row).values, torch.sort(tokens).values)
    assert (out != tokens).any()


def test_genetic_operations_take_a_results_token_file_as_it_is(setup, tmp_path):
    """A result's .tokens.npy is its genome: vary and interpolate take it unchanged. Re-encoding
    its decoded design gives other tokens, so a lineage bred from the npz drifted."""
    root, gpt, _ = setup
    assert runner.invoke(app, ["vary", str(root / "h1.npz"), "--run", str(gpt), "--swaps", "16", "--n", "1",
                               "--out", str(tmp_path / "gen1")]).exit_code == 0
    parent = tmp_path / "gen1" / "vary_000.tokens.npy"
    res = runner.invoke(app, ["vary", str(parent), "--run", str(gpt), "--swaps", "16", "--n", "2", "--seed", "3",
                              "--out", str(tmp_path / "gen2")])
    assert res.exit_code == 0, res.output
    _check_outputs(tmp_path / "gen2", "vary", 2)
    expected = swap_mutation(torch.from_numpy(np.load(parent).astype(np.int64)), swaps=16, n=2, seed=3).numpy()
    assert np.array_equal(_tokens(tmp_path / "gen2", "vary"), expected)
    other = np.load(root / "h0.npz")   # a parent given as a design beside one given as tokens
    res = runner.invoke(app, ["interpolate", str(parent), str(root / "h0.npz"), "--run", str(gpt), "--n", "2",
                              "--out", str(tmp_path / "cross")])
    assert res.exit_code == 0, res.output
    from archcomplete.apps.designs import Models

    ta, tb = np.load(parent), Models(gpt).encode(other["occ"]).numpy()
    tok = _tokens(tmp_path / "cross", "interpolate")
    assert ((tok == ta) | (tok == tb)).all() and ((tok == ta) & (tok != tb)).any()
    bad = tmp_path / "bad.tokens.npy"
    np.save(bad, np.arange(256, dtype=np.int16))
    res = runner.invoke(app, ["vary", str(bad), "--run", str(gpt), "--out", str(tmp_path / "no")])
    assert res.exit_code == 1 and "bad.tokens.npy: expected 512 ids, got shape (256,)" in res.output
    np.save(bad, np.full(512, 4000, np.int16))                        # ids beyond the tiny codebook
    res = runner.invoke(app, ["interpolate", str(bad), str(parent), "--run", str(gpt), "--out", str(tmp_path / "no")])
    assert res.exit_code == 1 and "bad.tokens.npy: ids range 4000..4000; the codebook holds 0.." in res.output
    assert not (tmp_path / "no").exists()
    # every application's sidecar names the VQGAN its tokens are codes of; tokens of another
    # VQGAN (here the tiny run's, given to the shipped transformer) are refused, not bred to noise
    ours = Models(gpt).vqgan_run
    assert json.loads((tmp_path / "gen1" / "vary.json").read_text())["vqgan_run"] == ours
    assert json.loads((tmp_path / "cross" / "interpolate.json").read_text())["vqgan_run"] == ours
    res = runner.invoke(app, ["vary", str(parent), "--out", str(tmp_path / "no")])
    assert res.exit_code == 1 and f"vary_000.tokens.npy: its tokens are codes of the VQGAN {ours} (vary.json), " \
        "not of pretrained:vqgan" in res.output and "give its design vary_000.npz instead" in res.output, res.output
    assert not (tmp_path / "no").exists()
    res = runner.invoke(app, ["vary", str(tmp_path / "gen1" / "vary_000.npz"), "--n", "1", "--out", str(tmp_path / "ok")])
    assert res.exit_code == 0, res.output                              # its design is encoded by the shipped VQGAN
    res = runner.invoke(app, ["decode", str(tmp_path / "ok" / "vary_000.tokens.npy"), "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0, res.output                              # pretrained names the VQGAN pretrained:vqgan
    res = runner.invoke(app, ["decode", str(parent), "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 1 and "its tokens are codes of the VQGAN" in res.output, res.output
    res = runner.invoke(app, ["decode", str(parent), "--run", ours, "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0, res.output


def test_a_transformer_samples_with_the_vqgan_it_learnt_found_beside_it_once_moved(store2, tmp_path):
    """A transformer run records its VQGAN's path and checkpoint sha256. A runs folder copied to
    another machine keeps its VQGAN beside the transformer, not at the recorded path: it is found
    there by its sha256, and the token files made before the move are still its codes. A VQGAN
    trained on since would decode the same tokens to other shapes, and a missing one was a bare
    "no such checkpoint" of its path: each is one line naming the transformer (or the token
    file), and nothing is written."""
    import shutil

    from conftest import train_cli

    from archcomplete.apps.designs import Models
    from archcomplete.train.checkpoint import load_checkpoint, save_checkpoint

    made = tmp_path / "trained-here" / "runs"
    train_cli("vqgan", "--data", store2, "--out", made / "vqgan", "--max-steps", "1")
    train_cli("transformer", "--data", store2, "--vqgan", made / "vqgan", "--out", made / "transformer",
              "--max-steps", "1")
    assert Models(made / "transformer").vqgan_run == str((made / "vqgan").resolve())
    res = runner.invoke(app, ["sample", "--run", str(made / "transformer"), "--n", "1", "--out", str(tmp_path / "s0")])
    assert res.exit_code == 0, res.output
    there = shutil.move(made, tmp_path / "copied-there")            # the recorded path is gone
    assert Models(there / "transformer").vqgan_run == str(there / "vqgan")
    res = runner.invoke(app, ["sample", "--run", str(there / "transformer"), "--n", "1", "--out", str(tmp_path / "s")])
    side = json.loads((tmp_path / "s" / "samples.json").read_text())
    assert res.exit_code == 0 and side["vqgan_run"] == str(there / "vqgan"), res.output
    assert side["vqgan_sha256"] == json.loads((tmp_path / "s0" / "samples.json").read_text())["vqgan_sha256"]
    res = runner.invoke(app, ["vary", str(tmp_path / "s0" / "sample_000.tokens.npy"), "--run", str(there / "transformer"),
                              "--n", "1", "--out", str(tmp_path / "v")])   # made by the same VQGAN elsewhere
    assert res.exit_code == 0, res.output
    state = load_checkpoint(there / "vqgan" / "checkpoint.pt", "vqgan")   # the VQGAN trained on since
    state["step"] += 1
    state["modules"]["vqgan"]["quantizer.codebook.weight"] += 1.0
    save_checkpoint(there / "vqgan" / "checkpoint.pt", {k: v for k, v in state.items() if k != "format"})
    res = runner.invoke(app, ["decode", str(tmp_path / "s" / "sample_000.tokens.npy"), "--run", str(there / "vqgan"),
                              "--out", str(tmp_path / "d.npz")])   # its tokens are codes of the VQGAN as it was
    assert res.exit_code == 1 and not (tmp_path / "d.npz").exists(), res.output
    assert f"sample_000.tokens.npy: its tokens are codes of the VQGAN {there / 'vqgan'} as it was when they were " \
           f"made (checkpoint sha256 {side['vqgan_sha256'][:12]}, samples.json), and it has changed since (sha256 " \
           in res.stderr, res.output
    said = f"error: {there / 'transformer' / 'checkpoint.pt'}: its tokens are codes of the VQGAN run " \
           f"{(made / 'vqgan').resolve()} (sha256 "
    for gone in (False, True):
        if gone:
            shutil.rmtree(there / "vqgan")
        res = runner.invoke(app, ["sample", "--run", str(there / "transformer"), "--n", "1",
                                  "--out", str(tmp_path / f"no{gone}")])
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1 and lines[0].startswith(said), res.output
        assert (f"and {there / 'vqgan'} has changed since (trained on or again): its samples would decode to other "
                "shapes; train the transformer again on it" in lines[0]) != gone and \
            (f"it is not there, nor beside the transformer as {there / 'vqgan'}: copy" in lines[0]) == gone, lines
        assert not (tmp_path / f"no{gone}").exists()


def test_encodes_tokens_name_their_vqgan_and_another_vqgans_runs_refuse_them(setup, tmp_path):
    """``encode``'s token file recorded nothing of its VQGAN, so ``decode`` or ``vary`` with a
    run of another VQGAN took its ids as their own codes and made noise. Its sidecar
    (``NAME.npy.json``) names the VQGAN, the input and the input's sha256 now: another VQGAN
    refuses the file in one line, its own takes it, and encoding again rewrites the record."""
    from archcomplete.apps.designs import Models
    from archcomplete.files import sha256_of

    root, gpt, _ = setup
    ours = Models(gpt).vqgan_run
    tokens, record = tmp_path / "t.npy", tmp_path / "t.npy.json"
    res = runner.invoke(app, ["encode", str(root / "h0.npz"), "--run", str(ours), "--out", str(tokens)])
    assert res.exit_code == 0 and "its VQGAN recorded in t.npy.json" in res.output, res.output
    side = json.loads(record.read_text())
    assert side["vqgan_run"] == str(Path(ours).resolve()) and side["results"] == ["t.npy"]
    assert side["input"] == str(root / "h0.npz") and side["input_sha256"] == sha256_of(root / "h0.npz")
    res = runner.invoke(app, ["decode", str(tokens), "--out", str(tmp_path / "d.npz")])      # the shipped VQGAN
    assert res.exit_code == 1 and f"t.npy: its tokens are codes of the VQGAN {Path(ours).resolve()} (t.npy.json), " \
        "not of pretrained" in res.output and f"encode {root / 'h0.npz'} again with --run pretrained" in res.output, \
        res.output
    assert not (tmp_path / "d.npz").exists()
    res = runner.invoke(app, ["vary", str(tokens), "--n", "1", "--out", str(tmp_path / "no")])  # the shipped GPT's
    assert res.exit_code == 1 and "its tokens are codes of the VQGAN" in res.output and not (tmp_path / "no").exists()
    res = runner.invoke(app, ["vary", str(tokens), "--run", str(gpt), "--n", "1", "--out", str(tmp_path / "v")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["encode", str(root / "h0.npz"), "--out", str(tokens)])          # now the shipped one
    assert res.exit_code == 0 and json.loads(record.read_text())["vqgan_run"] == "pretrained:vqgan", res.output
    res = runner.invoke(app, ["decode", str(tokens), "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0, res.output


def test_plan_keeps_the_plan_tokens(setup, tmp_path):
    root, gpt, _ = setup
    plan = np.zeros((40, 40), bool)
    plan[0, :] = plan[-1, :] = plan[:, 0] = plan[:, -1] = plan[:, 20] = True
    write_vox(plan[None], tmp_path / "plan.vox")                 # one voxel layer, as Goxel saves a plan
    res = runner.invoke(app, ["plan", str(tmp_path / "plan.vox"), "--run", str(gpt), "--n", "2",
                              "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    side = _check_outputs(tmp_path / "out", "plan", 2)
    from archcomplete.apps.designs import Models
    from archcomplete.apps.inputs import load_voxel_input

    grid = load_voxel_input(tmp_path / "plan.vox").occ
    cells = plan_cells(grid).reshape(-1)
    assert side["kept_cells"] == cells.sum() > 0
    assert (f"plan: 194 wall voxels in 1 layer on the floor, 30 x 30 m (40 x 40 voxels); {cells.sum()} of the 512 "
            "token cells kept, the rest sampled") in res.stderr        # how it was read, said before the sampling
    kept = Models(gpt).encode(grid).numpy()[cells]
    assert (_tokens(tmp_path / "out", "plan")[:, cells] == kept).all()


def _flat_plan(shape=(1, 24, 20)) -> np.ndarray:
    plan = np.zeros(shape, bool)
    plan[:, 0, :] = plan[:, -1, :] = plan[:, :, 0] = plan[:, :, -1] = True     # the outline
    plan[:, :, shape[2] // 2] = True                                            # one partition
    return plan


def _save_plan(path, occ, pitch):
    np.savez(path, occ=occ, origin_m=np.zeros(3), pitch_m=np.float64(pitch))


def test_a_plan_drawn_as_a_flat_npz_is_completed(setup, tmp_path):
    """`plan plan.npz` with occ of shape (1, 24, 20): placed on the floor, centred, as a .vox
    plan is, and its tokens kept."""
    from archcomplete.apps.inputs import load_voxel_input

    _, gpt, _ = setup
    plan = _flat_plan()
    _save_plan(tmp_path / "plan.npz", plan, 0.75)
    res = runner.invoke(app, ["plan", str(tmp_path / "plan.npz"), "--run", str(gpt), "--n", "1",
                              "--out", str(tmp_path / "out")])
    assert res.exit_code == 0, res.output
    side = _check_outputs(tmp_path / "out", "plan", 1)
    write_vox(plan, tmp_path / "plan.vox")
    as_vox = load_voxel_input(tmp_path / "plan.vox").occ
    from archcomplete.apps.designs import plan_from_npz

    assert np.array_equal(plan_from_npz(tmp_path / "plan.npz"), as_vox)
    assert side["kept_cells"] == plan_cells(as_vox).sum()


def test_a_flat_npz_plan_is_resampled_to_the_design_grid_and_bounded(tmp_path):
    from archcomplete.apps.designs import plan_from_npz
    from archcomplete.errors import InputError

    coarse = _flat_plan()
    _save_plan(tmp_path / "a.npz", coarse, 0.75)
    fine = _flat_plan((2, 48, 40))                              # the same plan drawn at 0.375 m
    _save_plan(tmp_path / "b.npz", fine, 0.375)
    a, b = plan_from_npz(tmp_path / "a.npz"), plan_from_npz(tmp_path / "b.npz")
    assert a.shape == b.shape == (64, 64, 64) and a[1:].sum() == 0 and b[1:].sum() == 0
    z, y, x = np.nonzero(a)
    assert (y.min(), y.max(), x.min(), x.max()) == (20, 43, 22, 41)          # centred: (64 - 24) // 2, (64 - 20) // 2
    assert np.array_equal(a, b)                                           # one-voxel lines survive coarsening
    _save_plan(tmp_path / "big.npz", _flat_plan((1, 80, 20)), 0.75)        # 60 m long
    with pytest.raises(InputError, match="design space is 48 m"):
        plan_from_npz(tmp_path / "big.npz")
    np.savez(tmp_path / "bad.npz", occ=np.zeros((2, 3), bool), origin_m=np.zeros(3), pitch_m=np.float64(0.75))
    with pytest.raises(InputError, match=r"a box \[z, y, x\]"):
        plan_from_npz(tmp_path / "bad.npz")


def test_plan_from_a_png_drawing(tmp_path):
    from PIL import Image

    img = np.full((20, 30), 255, np.uint8)
    img[5, 5:25] = 0
    Image.fromarray(img).save(tmp_path / "p.png")
    grid = plan_from_png(tmp_path / "p.png", scale_m=0.75, height=2)
    assert grid.sum() == 2 * 20 and grid[:2].sum() == grid.sum()
    with pytest.raises(Exception, match=r"p.png: the plan is 150.0 x 100.0 m at 5 m per pixel; the design space is "
                                        r"48 m: give the drawing's scale with --scale \(metres per pixel; 1.6 or less "
                                        r"fits its 30 pixels\)$"):
        plan_from_png(tmp_path / "p.png", scale_m=5.0)
    assert plan_from_png(tmp_path / "p.png", scale_m=1.6)[0].any()       # the scale it named fits


def test_a_fine_png_drawing_keeps_its_thin_lines(tmp_path):
    """A 36 x 28 m outline drawn 2 px wide at 4 cm per pixel (19 pixels to a voxel): each
    wall is one whole row or column of cells. Nearest-pixel sampling kept 0 of them."""
    from PIL import Image

    from archcomplete.errors import InputError

    img = np.full((800, 1000), 255, np.uint8)            # 40 x 32 m
    img[50:52, 50:950] = img[748:750, 50:950] = 0          # north and south walls
    img[50:750, 50:52] = img[50:750, 948:950] = 0          # west and east walls
    Image.fromarray(img).save(tmp_path / "fine.png")
    floor = plan_from_png(tmp_path / "fine.png", scale_m=0.04)[0]
    ys, xs = np.nonzero(floor)
    assert floor.any(axis=1).sum() == ys.max() - ys.min() + 1 and floor.any(axis=0).sum() == xs.max() - xs.min() + 1
    rows, cols = ys.max() - ys.min() + 1, xs.max() - xs.min() + 1
    assert (rows, cols) == (39, 49)     # px 50..749 of 800 in 43 rows of cells, px 50..949 of 1000 in 53 columns
    assert floor.sum() == 2 * rows + 2 * cols - 4          # a closed one-cell outline, nothing inside
    assert not floor[ys.min() + 1:ys.max(), xs.min() + 1:xs.max()].any()
    Image.fromarray(np.full((800, 1000), 255, np.uint8)).save(tmp_path / "blank.png")
    with pytest.raises(InputError, match=r"blank.png: the plan is empty: no pixel is darker than 128"):
        plan_from_png(tmp_path / "blank.png", scale_m=0.04)


def test_a_png_drawn_on_a_transparent_sheet_reads_as_on_white_paper(tmp_path):
    """Drawing tools often save the sheet transparent black: read as grey, every cell was wall
    (all 540 cells of this 20 x 15 m sheet instead of its outline's 108)."""
    from PIL import Image

    ink = np.zeros((150, 200), bool)
    ink[20:23, 20:181] = ink[128:131, 20:181] = ink[20:131, 20:23] = ink[20:131, 178:181] = True
    Image.fromarray(np.where(ink, 0, 255).astype(np.uint8)).save(tmp_path / "white.png")
    on_white = plan_from_png(tmp_path / "white.png", scale_m=0.1)
    assert on_white.sum() == 108 and on_white[0].sum() == 108      # 27 x 20 cells, a wall straddling a cell edge takes two
    assert not on_white[0, 26:38, 22:41].any()                     # nothing inside the outline (rows 24-39, columns 20-42)
    rgba = np.zeros((150, 200, 4), np.uint8)           # transparent black, the ink opaque black
    rgba[ink, 3] = 255
    Image.fromarray(rgba, "RGBA").save(tmp_path / "rgba.png")
    la = np.stack([np.zeros_like(ink, np.uint8), np.where(ink, 255, 0).astype(np.uint8)], axis=-1)
    Image.fromarray(la, "LA").save(tmp_path / "la.png")
    Image.fromarray(rgba, "RGBA").convert("P").save(tmp_path / "palette.png", transparency=0)
    for name in ("rgba.png", "la.png", "palette.png"):
        assert np.array_equal(plan_from_png(tmp_path / name, scale_m=0.1), on_white), name
    Image.fromarray(np.zeros((150, 200, 4), np.uint8), "RGBA").save(tmp_path / "clear.png")
    from archcomplete.errors import InputError
    with pytest.raises(InputError, match="clear.png: the plan is empty"):
        plan_from_png(tmp_path / "clear.png", scale_m=0.1)


def test_a_plan_drawing_reads_in_every_raster_format_upright_at_its_own_grey_scale(tmp_path):
    """Scanned plans come as JPEG or TIFF, phone photos carry an EXIF turn, and 16-bit scans
    keep their greys in 0..65535: a .jpg was an unsupported input, and a 16-bit sheet's
    lines at 3000 of 65535 (5 % grey) came out white (Pillow clips them to 255), so the plan
    was empty."""
    from PIL import Image

    from archcomplete.apps.designs import load_plan
    from archcomplete.errors import InputError

    ink = np.zeros((150, 200), bool)
    ink[20:26, 20:181] = ink[125:131, 20:181] = ink[20:131, 20:26] = ink[20:131, 175:181] = True
    ink[20:131, 98:104] = True                                     # a wall across the middle
    ink[60:66, 26:98] = True                                       # and one in the west room only
    sheet = np.where(ink, 0, 255).astype(np.uint8)
    Image.fromarray(sheet).save(tmp_path / "plan.png")
    expected = load_plan(tmp_path / "plan.png", 0.1)
    assert expected[0].sum() == 173 and expected[1:].sum() == 0    # 27 x 20 cells: outline 140, middle wall 24, inner 9
    for name in ("plan.jpg", "plan.jpeg", "plan.tif", "plan.bmp", "plan.gif", "plan.webp"):
        Image.fromarray(sheet).convert("RGB").save(tmp_path / name, quality=85) if name.endswith((".jpg", ".jpeg")) \
            else Image.fromarray(sheet).save(tmp_path / name)
        assert np.array_equal(load_plan(tmp_path / name, 0.1), expected), name
    wide = np.where(ink, 3000, 65535).astype(np.uint16)            # 16-bit grey, dark grey ink
    Image.fromarray(wide).save(tmp_path / "wide.png")
    Image.fromarray(wide).save(tmp_path / "wide.tif")
    for name in ("wide.png", "wide.tif"):
        assert Image.open(tmp_path / name).mode.startswith("I;16"), name
        assert np.array_equal(load_plan(tmp_path / name, 0.1), expected), name
    turned = Image.fromarray(np.rot90(sheet).copy()).convert("RGB")    # stored on its side, seen upright
    exif = Image.Exif()
    exif[0x0112] = 6                                               # orientation: turn 90 degrees clockwise
    turned.save(tmp_path / "photo.jpg", exif=exif, quality=95)
    assert np.array_equal(load_plan(tmp_path / "photo.jpg", 0.1), expected)
    (tmp_path / "notes.jpg").write_text("not an image")
    with pytest.raises(InputError, match=r"notes.jpg: not a readable image"):
        load_plan(tmp_path / "notes.jpg", 0.1)
    (tmp_path / "plan.pdf").write_bytes(b"%PDF-1.4")
    with pytest.raises(InputError, match=r"plan.pdf: unsupported input .pdf: a drawing \(.png, .jpg"):
        load_plan(tmp_path / "plan.pdf", 0.1)


def test_results_chain_into_detail(setup, tmp_path):
    _, gpt, up1 = setup
    from archcomplete.apps.designs import write_results
    from archcomplete.train.inference import load_upsampler

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True                                 # a small wall: few patches to denoise
    write_results([occ], torch.zeros((1, 512), dtype=torch.long), tmp_path, "sample", {"seed": 0},
                  [load_upsampler(up1)], 128, sidecar_name="samples.json")
    side = json.loads((tmp_path / "samples.json").read_text())
    import zarr

    assert side["detailed"] == ["sample_000_128.zarr"]          # names in the folder, as the results are
    fine = zarr.open_group(str(tmp_path / side["detailed"][0]), mode="r")["occupancy"][:]
    assert fine.shape == (128,) * 3 and not (fine & ~occ.repeat(2, 0).repeat(2, 1).repeat(2, 2)).any()
    assert (tmp_path / "sample_000_128.png").exists()
    res = runner.invoke(app, ["sample", "--run", str(gpt), "--out", str(tmp_path), "--upsamplers", str(up1),
                              "--detail", "512"])
    assert res.exit_code != 0 and "needs upsampler level(s) 2, 3" in res.output


def test_a_detailed_design_is_bred_again_pooled_back_to_its_design(setup, tmp_path):
    """A detailed design (.zarr, .npz or a .vox that records its grid) was refused by every
    application ('a 128^3 grid; the applications take 64^3 designs'). OR-pooled, it is the
    design it was detailed from: the levels keep a fine voxel of every coarse one, and none
    outside them."""
    _, gpt, up1 = setup
    from archcomplete.apps.inputs import design_grid

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = occ[0:3, 20:22, 20:30] = True          # two small walls: few patches
    save_grid(VoxelGrid.design(occ), tmp_path / "design.npz")
    for out in ("fine.vox", "fine.npz", "fine.zarr"):
        res = runner.invoke(app, ["detail", str(tmp_path / "design.npz"), "--upsamplers", str(up1), "--to", "128",
                                  "--out", str(tmp_path / out)])
        assert res.exit_code == 0, res.output
        said = []
        assert np.array_equal(design_grid(tmp_path / out, say=said.append).occ, occ), out
        assert said == [f"{tmp_path / out}: a 128^3 grid, OR-pooled to the 64^3 design (a voxel of 0.75 m is mass "
                        "where any of its 2^3 voxels is)"]
    res = runner.invoke(app, ["vary", str(tmp_path / "fine.vox"), "--run", str(gpt), "--n", "1",
                              "--out", str(tmp_path / "bred")])
    assert res.exit_code == 0 and "fine.vox: a 128^3 grid, OR-pooled" in res.stderr, res.output


def test_ifc_results_carry_their_provenance_and_voxelise_back(setup, tmp_path):
    _, gpt, up1 = setup
    import ifcopenshell
    import ifcopenshell.util.element

    from archcomplete.apps.designs import write_results
    from archcomplete.geometry.ingest import load_house
    from archcomplete.geometry.voxelize import voxelize_house
    from archcomplete.train.inference import load_upsampler

    occ = np.zeros((64, 64, 64), bool)
    occ[0, 20:30, 20:30] = occ[1:4, 20:30, 20] = occ[4, 20:30, 20:30] = True      # a floor, a wall, a roof
    params = {"run": str(gpt), "seed": 3, "top_k": 7}
    write_results([occ], torch.zeros((1, 512), dtype=torch.long), tmp_path, "sample", params,
                  [load_upsampler(up1)], 128, sidecar_name="samples.json", ifc=True)

    def design_pset(path):
        model = ifcopenshell.open(str(path))
        return ifcopenshell.util.element.get_psets(model.by_type("IfcBuilding")[0])["ArchComplete_Design"]

    coarse = design_pset(tmp_path / "sample_000.ifc")
    assert (coarse["Application"], coarse["Run"], coarse["Seed"], coarse["TopK"], coarse["Result"]) == \
        ("sample", str(gpt), 3, 7, 0)
    assert coarse["VoxelSize_m"] == 0.75 and coarse["Resolution"] == 64
    assert np.array_equal(voxelize_house(load_house(tmp_path / "sample_000.ifc"), 64).occ, occ)
    fine = design_pset(tmp_path / "sample_000_128.ifc")
    assert (fine["Application"], fine["Seed"], fine["DetailSeed"], fine["Resolution"]) == ("sample + detail", 3, 3, 128)
    assert fine["Upsamplers"] == str(up1)
    import zarr

    detailed = zarr.open_group(str(tmp_path / "sample_000_128.zarr"), mode="r")["occupancy"][:]
    assert detailed.any()
    assert np.array_equal(voxelize_house(load_house(tmp_path / "sample_000_128.ifc"), 128).occ, detailed)
    # convert finds the same provenance from the sidecar beside the npz, and from the detail result
    for src, app_name in (("sample_000.npz", "sample"), ("sample_000_128.zarr", "sample + detail")):
        res = runner.invoke(app, ["convert", str(tmp_path / src), "--out", str(tmp_path / "c.ifc")])
        assert res.exit_code == 0 and "elements (" in res.stdout, res.output
        props = design_pset(tmp_path / "c.ifc")
        assert props["Application"] == app_name and props["Run"] == str(gpt) and props["Seed"] == 3


def test_a_detailed_result_keeps_its_provenance_from_any_folder_and_once_moved(setup, tmp_path, monkeypatch):
    """Results written into a folder named relative to the command's own: the sidecar listed
    the detail result as that relative path (``designs/sample_000_128.zarr``), and the detail
    result recorded its design so, and read from any other folder (or once the folder moved)
    its IFC lost the design's application, run and seed."""
    _, gpt, up1 = setup
    import ifcopenshell
    import ifcopenshell.util.element
    import zarr

    from archcomplete.apps.designs import write_results
    from archcomplete.train.inference import load_upsampler

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    (tmp_path / "work").mkdir()
    monkeypatch.chdir(tmp_path / "work")
    write_results([occ], torch.zeros((1, 512), dtype=torch.long), "designs", "sample", {"run": str(gpt), "seed": 4},
                  [load_upsampler(up1)], 128, sidecar_name="samples.json")
    side = json.loads(Path("designs/samples.json").read_text())
    assert side["results"] == ["sample_000.npz"] and side["detailed"] == ["sample_000_128.zarr"]
    source = zarr.open_group("designs/sample_000_128.zarr", mode="r").attrs["source"]
    assert source == str(tmp_path / "work" / "designs" / "sample_000.npz")

    def converted_pset(spec):
        res = runner.invoke(app, ["convert", spec, "--out", str(tmp_path / "c.ifc")])
        assert res.exit_code == 0, res.output
        model = ifcopenshell.open(str(tmp_path / "c.ifc"))
        return ifcopenshell.util.element.get_psets(model.by_type("IfcBuilding")[0])["ArchComplete_Design"]

    monkeypatch.chdir(tmp_path)                                   # read from another folder
    props = converted_pset("work/designs/sample_000_128.zarr")
    assert (props["Application"], props["Run"], props["Seed"]) == ("sample + detail", str(gpt), 4)
    (tmp_path / "work" / "designs").rename(tmp_path / "moved")    # the folder moved: found beside it
    props = converted_pset("moved/sample_000_128.zarr")
    assert (props["Application"], props["Run"], props["Seed"]) == ("sample + detail", str(gpt), 4)
    (tmp_path / "moved" / "samples.json").unlink()                # no sidecar lists it: nothing is guessed
    props = converted_pset("moved/sample_000_128.zarr")
    assert props["Application"] == "detail" and "Run" not in props
    # a design detailed by the detail command records where its input is, not the path as typed
    res = runner.invoke(app, ["detail", "moved/sample_000.npz", "--upsamplers", str(up1), "--to", "128",
                              "--out", "h.zarr"])
    assert res.exit_code == 0, res.output
    assert zarr.open_group("h.zarr", mode="r").attrs["source"] == str(tmp_path / "moved" / "sample_000.npz")
    # a detail taken on from a detail result carries the design's provenance through both
    (tmp_path / "moved" / "samples.json").write_text(json.dumps(side))
    res = runner.invoke(app, ["detail", "moved/sample_000_128.zarr", "--to", "256", "--out", "h256.zarr"])
    assert res.exit_code == 0, res.output
    props = converted_pset("h256.zarr")
    assert (props["Application"], props["Run"], props["Seed"]) == ("sample + detail + detail", str(gpt), 4)


def test_a_second_run_replaces_the_first_runs_results(tmp_path):
    """sample --n 3 then sample --n 1 into one folder left results 1 and 2 of the first run,
    and result 0's detail, beside the new result 0, all in one gallery as one run's."""
    from archcomplete.apps.designs import write_results

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    tokens = torch.zeros((3, 512), dtype=torch.long)
    write_results([occ] * 3, tokens, tmp_path, "sample", {"seed": 0}, sidecar_name="samples.json")
    (tmp_path / "sample_000_128.zarr").mkdir()          # an earlier detail of result 0
    (tmp_path / "sample_000_128.png").write_bytes(b"")
    write_results([occ], tokens, tmp_path, "complete", {"seed": 0})   # another app's results stay
    (tmp_path / "notes.txt").write_text("mine")
    (tmp_path / "sample_plan.npz").write_bytes(b"")     # not a result name: stays
    write_results([occ], tokens[:1], tmp_path, "sample", {"seed": 5}, sidecar_name="samples.json")
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == [".archcomplete.lock", "complete.json", "complete_000.glb", "complete_000.npz", "complete_000.png",
                     "complete_000.tokens.npy", "complete_000.vox", "index.html", "notes.txt", "sample_000.glb",
                     "sample_000.npz", "sample_000.png", "sample_000.tokens.npy", "sample_000.vox", "sample_plan.npz",
                     "samples.json"]
    gallery = (tmp_path / "index.html").read_text()
    assert "sample_001" not in gallery and "sample_000.npz" in gallery and "complete_000.npz" in gallery


def test_a_run_interrupted_while_it_writes_leaves_the_earlier_results_as_they_were(tmp_path, monkeypatch):
    """An interrupted (or failing) write removed the earlier run's results and left some of
    its own under the earlier run's sidecar. It now writes into a hidden folder and moves the
    files into place when all are written."""
    import hashlib

    from archcomplete.apps import export
    from archcomplete.apps.designs import write_results

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    write_results([occ] * 2, torch.zeros((2, 512), dtype=torch.long), tmp_path, "sample", {"seed": 0},
                  sidecar_name="samples.json")

    def digests():
        return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in tmp_path.iterdir() if p.is_file()}

    before = digests()
    real_export, calls = export.export_grid, []

    def export_then_interrupt(*args, **kwargs):
        calls.append(args[1])
        if len(calls) == 4:                      # result 1's first export
            raise KeyboardInterrupt
        return real_export(*args, **kwargs)

    monkeypatch.setattr(export, "export_grid", export_then_interrupt)
    other = occ.copy()
    other[10:12] = True
    with pytest.raises(KeyboardInterrupt):
        write_results([other] * 3, torch.ones((3, 512), dtype=torch.long), tmp_path, "sample", {"seed": 9},
                      sidecar_name="samples.json")
    assert digests() == before and sorted(p.name for p in tmp_path.iterdir()) == sorted(before)
    (tmp_path / ".sample-writing-killed").mkdir()   # what a killed run leaves: the next run clears it
    monkeypatch.setattr(export, "export_grid", real_export)
    write_results([other], torch.ones((1, 512), dtype=torch.long), tmp_path, "sample", {"seed": 9},
                  sidecar_name="samples.json")
    assert not list(tmp_path.glob(".sample-writing-*"))
    assert json.loads((tmp_path / "samples.json").read_text())["seed"] == 9
    assert np.array_equal(load_grid(tmp_path / "sample_000.npz").occ, other) and not (tmp_path / "sample_001.npz").exists()


def test_an_interrupted_command_says_so(setup, monkeypatch):
    from archcomplete.apps import designs

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(designs, "Models", interrupted)
    res = runner.invoke(app, ["sample", "--n", "1", "--run", str(setup[1])])
    assert res.exit_code == 130 and "error: archcomplete sample: interrupted" in res.output


def test_a_run_that_would_replace_its_own_input_is_refused(tmp_path):
    """`vary variants/vary_003.tokens.npy --out variants` bred a generation and removed its
    parent with the earlier run's results."""
    import hashlib

    from archcomplete.apps.designs import write_results

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    write_results([occ] * 2, torch.zeros((2, 512), dtype=torch.long), tmp_path / "v", "vary", {"seed": 0})
    before = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (tmp_path / "v").iterdir() if p.is_file()}
    no_run = str(tmp_path / "no-run")                  # refused before any model is looked for
    for args in (["vary", str(tmp_path / "v" / "vary_001.tokens.npy")],
                 ["interpolate", str(tmp_path / "v" / "vary_000.npz"), str(tmp_path / "v" / "vary_001.npz")]):
        app_name = args[0]
        if app_name == "interpolate":
            (tmp_path / "v" / "interpolate_000.npz").write_bytes((tmp_path / "v" / "vary_000.npz").read_bytes())
            args[1] = str(tmp_path / "v" / "interpolate_000.npz")
        res = runner.invoke(app, [*args, "--run", no_run, "--out", str(tmp_path / "v")])
        assert res.exit_code == 2 and f"the run would replace its input {args[1]}, one of the earlier {app_name} " \
            "results there" in res.stderr, res.output
    after = {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in (tmp_path / "v").iterdir() if p.is_file()}
    assert {k: v for k, v in after.items() if k != "interpolate_000.npz"} == before
    res = runner.invoke(app, ["vary", str(tmp_path / "v" / "vary_001.npz"), "--run", no_run, "--out",
                              str(tmp_path / "other")])
    assert res.exit_code != 0 and "would replace" not in res.output    # another folder: on to the models


def _hold_for(folder: str, seconds: float, started: str) -> None:
    import time

    from archcomplete.folder_lock import folder_lock

    with folder_lock(folder, "another application run"):
        Path(started).write_text("held")
        time.sleep(seconds)


def test_a_run_writing_into_a_folder_another_run_is_writing_waits_for_it(tmp_path):
    """Two `sample` runs into one folder interleaved: the sidecar said seed 1 and three
    results while results 0 and 1 were the other run's. The later writer now waits for the
    folder, then replaces the earlier one's results whole."""
    import multiprocessing
    import time

    from archcomplete.apps.designs import write_results

    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    tmp_path.mkdir(exist_ok=True)
    started = tmp_path.parent / f"{tmp_path.name}.started"
    holder = multiprocessing.get_context("spawn").Process(target=_hold_for, args=(str(tmp_path), 3.0, str(started)))
    holder.start()
    try:
        while not started.exists():
            time.sleep(0.05)
        t0 = time.monotonic()
        write_results([occ], torch.zeros((1, 512), dtype=torch.long), tmp_path, "sample", {"seed": 2},
                      sidecar_name="samples.json")
        waited = time.monotonic() - t0
    finally:
        holder.join(10)
    assert waited > 1.5, waited                            # it waited for the holder, then wrote
    sidecar = json.loads((tmp_path / "samples.json").read_text())
    assert sidecar["seed"] == 2 and sidecar["results"] == ["sample_000.npz"]


def test_designs_are_generated_and_decoded_in_bounded_batches():
    """sample --n 10000 generated and decoded all designs at once: ~9 MB each in flight (the
    GPT's caches, the decoder's activations), 80 GB for the --n the command allows."""
    from archcomplete.apps.decoding import DESIGN_BATCH, decode_designs, generate_batched

    class Recorder:
        def __init__(self):
            self.batches = []

        def generate(self, n, generator=None, top_k=None):
            self.batches.append(n)
            return torch.randint(0, 512, (n, 512), generator=generator)

        def decode_grids(self, ids):
            self.batches.append(len(ids))
            return np.zeros((len(ids), 64, 64, 64), bool)

    gpt, vq, reported = Recorder(), Recorder(), []
    n = 2 * DESIGN_BATCH + 3

    def progress(what, done, total):   # a long run says how far it is (the CLI prints these lines)
        reported.append((what, done, total))
    ids = generate_batched(gpt, n, seed=4, progress=progress, top_k=5)
    assert ids.shape == (n, 512) and gpt.batches == [DESIGN_BATCH, DESIGN_BATCH, 3]
    assert len(decode_designs(vq, ids, cleanup_iterations=0, progress=progress)) == n
    assert vq.batches == [DESIGN_BATCH, DESIGN_BATCH, 3]
    assert reported == [("sampling tokens", d, n) for d in (16, 32, n)] + \
        [("decoding and cleaning up", d, n) for d in (16, 32, n)]
    one = Recorder().generate(DESIGN_BATCH, generator=torch.Generator().manual_seed(4))
    assert torch.equal(generate_batched(Recorder(), DESIGN_BATCH, seed=4), one)   # up to a batch: one call's


def test_the_gallery_of_a_large_run_shows_a_bounded_page(tmp_path, monkeypatch):
    """index.html embedded every design's GLB: sample --n 10000 made a page of gigabytes."""
    import archcomplete.viewer
    from archcomplete.apps.designs import write_results

    monkeypatch.setattr(archcomplete.viewer, "GALLERY_LIMIT", 2)
    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 20:30, 20:22] = True
    write_results([occ] * 3, torch.zeros((3, 512), dtype=torch.long), tmp_path, "sample", {"seed": 0},
                  exports=(".png",))
    page = (tmp_path / "index.html").read_text()
    assert page.count("<div class=\"card\">") == 2 and "sample_002" not in page
    assert "The first 2 designs in this folder by name (it holds 3 grid files;" in page


def test_an_inputs_sha_is_of_the_file_it_names_a_hash_in_its_name_or_not(tmp_path, store1):
    """The sidecars' input_sha256 split every input at '#', as for STORE.zarr#N: a design file
    named h#2.npz was recorded with no digest. One rule (files.store_row) reads both now. A
    store row records its store's content hash (it recorded "": a store rebuilt with other
    houses under the same name completed the same way on paper), and a detail result the digest
    of its files."""
    import hashlib

    from archcomplete.apps.designs import input_sha256
    from archcomplete.store.zarr_store import store_fingerprint

    (tmp_path / "h#2.npz").write_bytes(b"design")
    assert input_sha256(tmp_path / "h#2.npz") == hashlib.sha256(b"design").hexdigest()
    row = input_sha256(f"{store1}#0")
    assert row == store_fingerprint(store1) and len(row) == 64
    # a detail result (a Zarr folder) records the digest of its files: another grid, another digest
    from archcomplete.store.detail import write_detail

    grid = VoxelGrid.design(np.zeros((128, 128, 128), bool))
    grid.occ[:4, 10:20, 10:20] = True
    write_detail(grid, tmp_path / "a.zarr", "h.npz", {})
    write_detail(grid, tmp_path / "b.zarr", "h.npz", {})
    digest = input_sha256(tmp_path / "a.zarr")
    assert len(digest) == 64 and digest == input_sha256(tmp_path / "b.zarr")
    grid.occ[5, 15, 15] = True
    write_detail(grid, tmp_path / "c.zarr", "h.npz", {})
    assert input_sha256(tmp_path / "c.zarr") != input_sha256(tmp_path / "a.zarr")
