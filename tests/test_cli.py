"""The command line: --help everywhere, parts --json, voxelize, preview, houses, config."""

from __future__ import annotations

import json

import numpy as np
import pytest
from PIL import Image
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.voxels.npz import load_grid

runner = CliRunner()


@pytest.mark.parametrize("cmd", [[], ["houses"], ["houses", "generate"], ["parts"], ["voxelize"],
                                 ["preview"], ["tour"]])
def test_help_on_every_command(cmd):
    res = runner.invoke(app, [*cmd, "--help"])
    assert res.exit_code == 0, res.output
    assert "Usage" in res.output


@pytest.fixture(scope="module")
def house_dir(tmp_path_factory):
    out = tmp_path_factory.mktemp("houses")
    res = runner.invoke(app, ["houses", "generate", "--n", "2", "--seed", "3", "--out", str(out)])
    assert res.exit_code == 0, res.output
    return out


def test_the_training_module_is_the_train_commands_as_archcomplete_has_them():
    """`python -m archcomplete.train` (each flow's training, each torchrun process) offered
    shell completion for `python`, and drew a bug's traceback in Rich boxes, unlike `archcomplete`."""
    import subprocess
    import sys

    res = subprocess.run([sys.executable, "-m", "archcomplete.train", "--help"], capture_output=True, text=True)
    assert res.returncode == 0 and "vqgan" in res.stdout and "--install-completion" not in res.stdout, res.stdout
    bug = ("from archcomplete.cli.train import train_app\n"
           "@train_app.command('bug')\ndef bug(): raise RuntimeError('a bug')\n"
           "train_app(['bug'], prog_name='python -m archcomplete.train')\n")
    res = subprocess.run([sys.executable, "-c", bug], capture_output=True, text=True)
    assert res.returncode == 1 and res.stderr.startswith("Traceback (most recent call last):"), res.stderr
    assert res.stderr.rstrip().endswith("RuntimeError: a bug") and "\u256d" not in res.stderr, res.stderr


def _commands(group=None, path=()):
    """Every command of ``archcomplete``, by its words (``("train", "vqgan")``)."""
    import typer.main

    for name, cmd in getattr(group or typer.main.get_command(app), "commands", {}).items():
        yield path + (name,), cmd
        yield from _commands(cmd, path + (name,))


def test_every_count_of_results_or_houses_is_n_or_its_short_n():
    """`archcomplete sample -n 4` was 'No such option: -n'; each --n takes -n, as cleanup's passes do."""
    counted = {path: p.opts for path, cmd in _commands() for p in cmd.params if "--n" in p.opts}
    assert {"sample", "complete", "plan", "interpolate", "vary", "tour"} <= {path[-1] for path in counted}
    assert ("houses", "generate") in counted
    assert all(sorted(opts) == ["--n", "-n"] for opts in counted.values()), counted


def test_every_command_option_and_argument_says_what_it_is_in_help():
    """`vary --swaps`, `evaluate --points` and every --seed showed in --help as a bare type."""
    bare = [f"{' '.join(path)} {p.opts[0]}" for path, cmd in _commands() for p in cmd.params
            if not getattr(p, "help", None)]
    assert [" ".join(path) for path, cmd in _commands() if not cmd.help] == []
    assert bare == []


def test_houses_generate_writes_n_glbs_and_a_manifest(house_dir):
    glbs = sorted(house_dir.glob("*.glb"))
    assert [p.name for p in glbs] == ["house_0003_0000.glb", "house_0003_0001.glb"]
    manifest = json.loads((house_dir / "houses.json").read_text())
    assert [m["file"] for m in manifest] == [p.name for p in glbs]


def test_parts_json(house_dir):
    res = runner.invoke(app, ["parts", str(house_dir / "house_0003_0000.glb"), "--json", "--keep", "window"])
    assert res.exit_code == 0, res.output
    rows = json.loads(res.stdout)
    assert rows and all(set(r) == {"name", "label", "faces", "closed", "action"} for r in rows)
    action = {r["label"]: r["action"] for r in rows}
    assert action["door"] == "dropped" and action["window"] == "kept" and action["wall"] == "kept"
    assert action["ground"] == "dropped"
    assert all(r["closed"] for r in rows)


def test_a_table_in_a_log_or_a_pipe_keeps_its_names_whole(tmp_path):
    """Printed where stdout is not a terminal, the tables were 80 columns wide, and the tour's
    house names came out as 'real_ifc_AC20-…'; a part named at length came out cut as well."""
    name = "Wall_" + "Ground_floor_exterior_load_bearing_" * 3 + "north"
    (tmp_path / "w.obj").write_text(f"o {name}\nv 0 0 0\nv 4 0 0\nv 4 3 0\nv 0 3 0\nf 1 2 3\nf 1 3 4\n")
    res = runner.invoke(app, ["parts", str(tmp_path / "w.obj")])
    assert res.exit_code == 0, res.output
    row = next(line for line in res.stdout.splitlines() if "wall" in line)
    assert f"│ {name} │ wall " in row and "…" not in res.stdout


def test_voxelize_preview_and_keep_door(house_dir, tmp_path):
    src = house_dir / "house_0003_0001.glb"
    out = tmp_path / "h.npz"
    res = runner.invoke(app, ["voxelize", str(src), "--resolution", "128", "--out", str(out)])
    assert res.exit_code == 0, res.output
    g = load_grid(out)
    assert g.occ.shape == (128, 128, 128) and g.occ.dtype == np.bool_ and g.pitch_m == 0.375
    with np.load(out) as z:
        assert {"occ", "origin_m", "pitch_m"} <= set(z.files)
    kept = tmp_path / "k.npz"
    assert runner.invoke(app, ["voxelize", str(src), "-r", "128", "--keep", "door", "--out", str(kept)]).exit_code == 0
    gk = load_grid(kept)
    assert (gk.occ & ~g.occ).sum() > 0 and not (g.occ & ~gk.occ).any()
    png = tmp_path / "h.png"
    res = runner.invoke(app, ["preview", str(out), "--out", str(png)])
    assert res.exit_code == 0, res.output
    with Image.open(png) as im:
        assert im.format == "PNG" and im.size[0] > 5 * 256 and im.size[1] > 256


def test_config_file_extends_label_rules(tmp_path):
    import trimesh

    scene = trimesh.Scene()
    scene.add_geometry(trimesh.creation.box(extents=[6, 3, 4]), node_name="Mauer_Nord")
    scene.add_geometry(trimesh.creation.box(extents=[1, 3, 2]), node_name="Kamin")
    glb = tmp_path / "m.glb"
    glb.write_bytes(scene.export(file_type="glb"))
    cfg = tmp_path / "ac.toml"
    cfg.write_text('[ingest]\n[[ingest.label_rules]]\npattern = "mauer"\nlabel = "wall"\n'
                   '[[ingest.label_rules]]\npattern = "kamin"\nlabel = "roof"\n'
                   '[voxelize]\ndrop = ["door", "window", "ground", "space", "opening", "roof"]\n')
    res = runner.invoke(app, ["parts", str(glb), "--json", "--config", str(cfg)])
    rows = {r["name"]: r for r in json.loads(res.stdout)}
    assert rows["Mauer_Nord"]["label"] == "wall" and rows["Mauer_Nord"]["action"] == "kept"
    assert rows["Kamin"]["label"] == "roof" and rows["Kamin"]["action"] == "dropped"
    bad = tmp_path / "bad.toml"
    bad.write_text('[ingest]\nup = "x"\n')
    res = runner.invoke(app, ["parts", str(glb), "--config", str(bad)])
    assert res.exit_code != 0
    assert f"{bad}: bad config: up must be auto, y or z" in res.stderr


def test_an_output_under_a_file_is_one_line_and_writes_nothing(house_dir, tmp_path):
    """Every kind of output place (a folder of files, a store, one file) under a file."""
    grid = tmp_path / "g.npz"
    assert runner.invoke(app, ["voxelize", str(house_dir / "house_0003_0000.glb"), "--out", str(grid)]).exit_code == 0
    blocker = tmp_path / "notes"
    blocker.write_text("keep me")
    commands = {
        "houses": ["houses", "generate", "--n", "1", "--out", str(blocker / "h")],
        "voxelize": ["voxelize", str(house_dir / "house_0003_0000.glb"), "--out", str(blocker / "v")],
        "data build": ["data", "build", "--procedural", "1", "--out", str(blocker / "ds.zarr")],
        "convert": ["convert", str(grid), "--out", str(blocker / "g.vox")],
        "cleanup": ["cleanup", str(grid), "--out", str(blocker / "c.npz")],
    }
    for name, args in commands.items():
        res = runner.invoke(app, args)
        assert res.exit_code == 1, (name, res.output)
        assert res.stdout == "", (name, res.stdout)   # convert said "->" before it failed
        lines = res.stderr.strip().splitlines()
        assert len(lines) == 1 and "cannot be made a folder: it " in lines[0], (name, res.stderr)
        assert str(blocker) in lines[0] and "Traceback" not in res.output, (name, res.output)
    assert blocker.read_text() == "keep me" and sorted(p.name for p in tmp_path.iterdir()) == ["g.npz", "notes"]


def test_voxelize_refuses_two_inputs_that_would_share_an_output(house_dir, tmp_path):
    """a/house.glb and b/house.glb both made OUT/house.npz: the first result was overwritten."""
    import shutil

    for folder, name in (("a", "house_0003_0000.glb"), ("b", "house_0003_0001.glb")):
        (tmp_path / folder).mkdir()
        shutil.copy(house_dir / name, tmp_path / folder / "house.glb")
    a, b, out = tmp_path / "a" / "house.glb", tmp_path / "b" / "house.glb", tmp_path / "v"
    res = runner.invoke(app, ["voxelize", str(a), str(b), "--out", str(out)])
    assert res.exit_code == 2 and not out.exists(), res.output
    assert res.stderr.strip() == (f"error: {a} and {b} would both be written to {out / 'house.npz'}: voxelise them "
                                  "into separate --out folders, or rename one")
    res = runner.invoke(app, ["voxelize", str(a), str(a), "--out", str(out)])     # the same file twice: once
    assert res.exit_code == 0 and res.stdout.count(" -> ") == 1 and sorted(p.name for p in out.iterdir()) == ["house.npz"]


def test_voxelize_and_data_build_take_folders_and_refuse_one_without_houses(house_dir, tmp_path, realdata):
    """`houses generate --out houses/` then `voxelize houses/` is what a user types; a folder of
    .vox models (or an empty or mistyped one) added nothing to a data build, silently, and a
    path that does not exist left a store of no house, recording it as a failed source."""
    out = tmp_path / "v"
    res = runner.invoke(app, ["voxelize", str(house_dir), str(house_dir / "house_0003_0001.glb"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    assert sorted(p.name for p in out.iterdir()) == ["house_0003_0000.npz", "house_0003_0001.npz"]
    res = runner.invoke(app, ["parts", str(house_dir), "--json"])
    assert res.exit_code == 0 and {r["file"] for r in json.loads(res.stdout)} == {
        str(house_dir / "house_0003_0000.glb"), str(house_dir / "house_0003_0001.glb")}, res.output
    res = runner.invoke(app, ["voxelize", str(house_dir), "--out", str(tmp_path / "one.npz")])
    assert res.exit_code == 2 and "--out must be a folder" in res.stderr and not (tmp_path / "one.npz").exists()
    (tmp_path / "empty").mkdir()
    for folder, said in ((realdata / "vox", "the folder holds no house file (.obj, .gltf, .glb, .ply, .stl, .off, "
                                            ".dae, .ifc, .ifczip), only 4 .vox"),
                         (tmp_path / "empty", "the folder is empty: give house files or folders of them"),
                         (tmp_path / "hosues", "no such file or folder")):    # a typo: the build recorded it
        for args in (["voxelize", str(folder), "--out", str(tmp_path / "w")],
                     ["data", "build", str(folder), "--procedural", "1", "--out", str(tmp_path / "ds.zarr")]):
            res = runner.invoke(app, args)
            assert res.exit_code == 1 and res.stderr.strip() == f"error: {folder}: {said}", (args, res.output)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty", "v"]
    res = runner.invoke(app, ["voxelize", str(tmp_path / "empty"), str(house_dir / "house_0003_0000.glb"),
                              "--out", str(tmp_path / "w")])      # in a batch, the folder fails alone
    assert res.exit_code == 1 and res.stderr.count("error: ") == 1 and "the folder is empty" in res.stderr
    assert sorted(p.name for p in (tmp_path / "w").iterdir()) == ["house_0003_0000.npz"]


def test_an_empty_grid_is_refused_by_name_where_a_format_needs_mass(tmp_path):
    """convert said "an empty grid has no surface to export" without naming the input, and
    `detail --ifc` of an empty design wrote its npz before the IFC failed."""
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.npz import save_grid

    empty = tmp_path / "empty.npz"
    save_grid(VoxelGrid.design(np.zeros((64, 64, 64), bool)), empty)
    for suffix in (".glb", ".obj", ".ply", ".ifc", ".vox"):
        res = runner.invoke(app, ["convert", str(empty), "--out", str(tmp_path / f"out{suffix}")])
        assert res.exit_code == 1 and res.stderr.strip() == (
            f"error: {empty}: has no mass voxels: there is nothing to write as {suffix} (a grid file, .npz or .zarr, "
            "or a .png preview can hold an empty grid)"), res.output
    assert runner.invoke(app, ["convert", str(empty), "--out", str(tmp_path / "out.png")]).exit_code == 0
    res = runner.invoke(app, ["detail", str(empty), "--to", "128", "--ifc", "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 1 and f"{empty}: has no mass voxels: there is nothing to write as .ifc" in res.stderr
    assert sorted(p.name for p in tmp_path.iterdir()) == ["empty.npz", "out.png"]


def test_a_command_writing_one_grid_writes_the_format_its_out_names(tmp_path, realdata):
    """cleanup, decode and reconstruct wrote npz bytes under any name: a designer's clean.vox
    was a zip archive MagicaVoxel cannot open, and preview wrote PNG bytes into pv.jpg."""
    import trimesh

    from archcomplete.formats.vox import vox_occupancy
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.npz import save_grid

    occ = np.zeros((64, 64, 64), bool)
    occ[0:4, 20:30, 20:26] = True
    occ[40, 5, 5] = True                                   # a floating voxel: clean-up removes it
    save_grid(VoxelGrid.design(occ), tmp_path / "g.npz")
    kept = int(occ.sum()) - 1
    for suffix in (".vox", ".glb", ".png", ".zarr", ".npz"):
        out = tmp_path / f"clean{suffix}"
        res = runner.invoke(app, ["cleanup", str(tmp_path / "g.npz"), "--out", str(out)])
        assert res.exit_code == 0 and "removed 1 of" in res.stdout, (suffix, res.output)
    assert vox_occupancy(tmp_path / "clean.vox")[0].sum() == kept
    assert len(trimesh.load(tmp_path / "clean.glb", force="mesh").faces) > 0
    assert (tmp_path / "clean.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    from archcomplete.apps.inputs import load_voxel_input

    assert load_voxel_input(tmp_path / "clean.zarr", None).occ.sum() == load_grid(tmp_path / "clean.npz").occ.sum() == kept
    res = runner.invoke(app, ["encode", str(tmp_path / "g.npz"), "--out", str(tmp_path / "t.npy")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["decode", str(tmp_path / "t.npy"), "--out", str(tmp_path / "d.vox")])
    assert res.exit_code == 0 and vox_occupancy(tmp_path / "d.vox")[0].sum() > 0, res.output
    res = runner.invoke(app, ["reconstruct", str(tmp_path / "g.npz"), "--out", str(tmp_path / "r.obj")])
    assert res.exit_code == 0 and len(trimesh.load(tmp_path / "r.obj", force="mesh").faces) > 0, res.output
    before = sorted(p.name for p in tmp_path.iterdir())
    missing = str(tmp_path / "missing.npz")                # refused on --out alone: the input is not read
    refusals = {("cleanup", missing, "--out", "c.txt"): "--out c.txt: the output must end in .npz, .zarr, .vox",
                ("decode", missing, "--out", "d.jpg"): "--out d.jpg: the output must end in",
                ("reconstruct", missing, "--out", "r"): "--out r: the output must end in",
                ("convert", missing, "--out", "c.stl"): "--out c.stl: the output must end in",
                ("preview", missing, "--out", "p.jpg"): "--out p.jpg: a preview is a PNG",
                ("voxelize", str(realdata / "mesh" / "kvkh_house.obj"), "--out", "h.vox"):
                    "--out h.vox: voxelize writes npz grids"}
    for (cmd, inp, opt, name), said in refusals.items():
        res = runner.invoke(app, [cmd, inp, opt, str(tmp_path / name)])
        assert res.exit_code == 2 and res.stderr.strip().startswith(f"error: {said}"), (cmd, res.output)
    assert sorted(p.name for p in tmp_path.iterdir()) == before


def test_folder_outputs_inside_a_zarr_store_are_refused_before_any_work(realdata, tmp_path):
    store = tmp_path / "ds.zarr"
    store.mkdir()
    (store / "zarr.json").write_text("{}")
    house = str(realdata / "mesh" / "kvkh_house.obj")
    for args in (["voxelize", house, "--out", str(store / "v")], ["voxelize", house, "--out", str(store / "v.npz")],
                 ["houses", "generate", "--n", "1", "--out", str(store)],
                 ["tour", "--n", "1", "--realdata", str(realdata / "mesh"), "--out", str(store / "tour")]):
        res = runner.invoke(app, args)
        assert res.exit_code == 1 and res.stderr.strip().endswith("this output goes outside it: choose another "
                                                                  "output place"), (args, res.output)
    assert [p.name for p in store.iterdir()] == ["zarr.json"]


def test_progress_in_a_log_is_a_line_every_30_s_once_a_task_runs_that_long():
    """In a log (stderr not a terminal) the progress bar drew nothing: a 6-minute data build
    said nothing until it ended. A short command still writes no progress line."""
    from archcomplete.cli.common import progress_bar
    from archcomplete.cli.log_progress import LineProgress

    assert isinstance(progress_bar(), LineProgress)           # pytest's stderr is not a terminal
    now = [0.0]
    lines: list[str] = []                                     # a console's print, or a flow's logger
    prog = LineProgress(lines.append, every_s=30, clock=lambda: now[0])
    quick, slow = prog.add_task("voxelising", total=3), prog.add_task("building shards", total=None)
    for _ in range(3):
        now[0] += 5
        prog.advance(quick)                                   # done in 15 s: no line
    prog.update(slow, completed=1, total=10)
    now[0] = 31
    prog.update(slow, completed=2)                            # 31 s: the first line
    now[0] = 45
    prog.update(slow, completed=3)                            # within 30 s of it: none
    now[0] = 62
    prog.update(slow, completed=6)
    now[0] = 70
    prog.update(slow, completed=10)                           # done: its last line at once
    now[0] = 200
    prog.update(slow, completed=10)                           # and nothing after it
    late = prog.add_task("distances", total=4)                # a short step of a long command: no line
    for k in range(1, 5):
        now[0] += 1
        prog.update(late, completed=k)
    assert lines == ["building shards: 2/10, 31 s", "building shards: 6/10, 62 s", "building shards: 10/10, 70 s"]


def test_version_says_what_a_bug_report_needs():
    from importlib import metadata

    from archcomplete import __version__

    res = runner.invoke(app, ["--version"])
    assert res.exit_code == 0 and res.stdout.startswith(f"archcomplete {__version__} (python 3.")
    assert f"torch {metadata.version('torch')}" in res.stdout


def test_an_output_that_is_the_input_is_refused_and_the_input_kept(tmp_path, realdata):
    """`convert house.ifc --out house.ifc` replaced the user's model (storeys, walls, doors and
    all) with its voxel export; cleanup and detail likewise wrote over the grid they read."""
    import hashlib
    import shutil

    house = tmp_path / "house.ifc"
    shutil.copy(realdata / "ifc" / "BasicHouse.ifc", house)
    grid = tmp_path / "g.npz"
    assert runner.invoke(app, ["convert", str(house), "--out", str(grid)]).exit_code == 0

    def digest(p):
        return hashlib.sha256(p.read_bytes()).hexdigest()

    before = {p: digest(p) for p in (house, grid)}
    for args in (["convert", str(house), "--out", str(house)],
                 ["convert", str(grid), "--out", str(tmp_path / "." / "g.npz")],     # the same file, spelt otherwise
                 ["cleanup", str(grid), "--out", str(grid)],
                 ["reconstruct", str(grid), "--out", str(grid)],
                 ["detail", str(grid), "--to", "128", "--out", str(grid)],
                 ["detail", str(grid), "--to", "128", "--out", str(tmp_path / "d.npz"), "--preview", str(grid)]):
        res = runner.invoke(app, args)
        assert res.exit_code == 2 and "is the input" in res.stderr and "writing it would replace the file it was " \
            "read from" in res.stderr, (args, res.output)
    assert {p: digest(p) for p in (house, grid)} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["g.npz", "house.ifc"]


def test_every_command_that_takes_a_design_reads_a_house_file_in_its_unit(realdata, tmp_path):
    """A house file in centimetres given to a design command was refused with "pass --unit
    cm", an option that only voxelize, parts and data build had. Every command that takes a
    design now reads a house file as voxelize does: --unit, --up and --force."""
    import trimesh

    house = trimesh.load(realdata / "mesh" / "kvkh_house.obj", force="mesh")
    house.export(tmp_path / "m.obj")                      # the same writer for both: only the unit differs
    house.apply_scale(100.0)
    cm = tmp_path / "cm.obj"
    house.export(cm)
    res = runner.invoke(app, ["voxelize", str(tmp_path / "m.obj"), "--out", str(tmp_path / "m.npz")])
    assert res.exit_code == 0, res.output
    metres = load_grid(tmp_path / "m.npz").occ
    assert metres.sum() == 417

    res = runner.invoke(app, ["convert", str(cm), "--unit", "cm", "--out", str(tmp_path / "c.npz")])
    assert res.exit_code == 0, res.output
    assert np.array_equal(load_grid(tmp_path / "c.npz").occ, metres)
    res = runner.invoke(app, ["convert", str(cm), "--unit", "cm", "--up", "z", "--out", str(tmp_path / "z.npz")])
    assert res.exit_code == 0, res.output
    assert not np.array_equal(load_grid(tmp_path / "z.npz").occ, metres)    # read Z up: on its side

    missing = str(tmp_path / "no-run")     # the command reads its input, then stops at the run
    out = str(tmp_path / "out")
    commands = [["preview", str(cm), "--out", str(tmp_path / "p.png")],
                ["cleanup", str(cm), "--out", str(tmp_path / "clean.npz")],
                ["encode", str(cm), "--out", str(tmp_path / "t.npy")],
                ["reconstruct", str(cm), "--out", str(tmp_path / "r.npz")],
                ["complete", str(cm), "--keep", "half-x", "--run", missing, "--out", out],
                ["plan", str(cm), "--run", missing, "--out", out],
                ["interpolate", str(cm), str(tmp_path / "m.npz"), "--run", missing, "--out", out],
                ["vary", str(cm), "--run", missing, "--out", out],
                ["detail", str(cm), "--upsamplers", missing, "--to", "128", "--out", str(tmp_path / "d.zarr")]]
    for args in commands:
        res = runner.invoke(app, args)
        assert res.exit_code == 1 and "pass --unit cm or --unit in (or --force)" in res.output, (args, res.output)
        res = runner.invoke(app, [*args, "--unit", "cm"])
        if missing in args:
            assert res.exit_code == 1 and "no-run/checkpoint.pt: no such checkpoint" in res.output, (args, res.output)
        else:
            assert res.exit_code == 0, (args, res.output)
    from archcomplete.voxels import cleanup

    assert np.array_equal(load_grid(tmp_path / "clean.npz").occ, cleanup(metres))
    res = runner.invoke(app, ["encode", str(tmp_path / "m.npz"), "--out", str(tmp_path / "tm.npy")])
    assert res.exit_code == 0, res.output
    assert np.array_equal(np.load(tmp_path / "t.npy"), np.load(tmp_path / "tm.npy"))
    res = runner.invoke(app, ["vary", str(cm), "--unit", "cm", "--n", "1", "--out", out])   # the shipped models
    assert res.exit_code == 0, res.output
    sidecar = json.loads((tmp_path / "out" / "vary.json").read_text())
    assert sidecar["unit"] == "cm" and "up" not in sidecar and "force" not in sidecar   # what was given, to read it again


BILLION_LAUGHS = ('[&l0 ["lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol", "lol"], '
                  + ", ".join(f"&l{i} [{', '.join([f'*l{i - 1}'] * 9)}]" for i in range(1, 9)) + "]")


@pytest.mark.parametrize("text, message", [
    ("ingest:\n  unit: 5\n", "bad config: ingest.unit must be text, got 5"),              # was a traceback
    ("ingest:\n  force: 'no'\n", "bad config: ingest.force must be true or false, got 'no'"),   # was true
    ("ingest:\n  label_rules: [5]\n", "bad config: ingest.label_rules must be a table of settings, got 5"),
    ("ingest:\n  max_faces: 1e9\n", "bad config: ingest.max_faces must be an integer, got '1e9'"),
    ("voxelize:\n  drop: door\n", "bad config: voxelize.drop must be a list, got 'door'"),   # was "labels d, o, r"
    ("voxelize:\n  fill: 3\n", "bad config: unknown setting voxelize.fill"),
    ("voxelize:\n  touch: false\n", "bad config: touch (mass where a part's surface touches a voxel) is how"),
    ("voxelize:\n  design_space_m: 40\n", "bad config: design_space_m is the 48 m design space"),
    ("ingest:\n  unit: " + BILLION_LAUGHS + "\n", "it expands to over 100000 values (aliases of aliases)"),
])
def test_a_config_file_is_read_setting_by_setting(tmp_path, text, message):
    """Each setting of the ingest and voxelisation config is checked by its type, in one line
    naming it: a number for the unit was a traceback, ``force: 'no'`` forced, a 400-byte file
    of aliases of aliases expanded to billions of values."""
    import trimesh

    glb = tmp_path / "box.glb"
    glb.write_bytes(trimesh.Scene(trimesh.creation.box(extents=[6, 4, 3])).export(file_type="glb"))
    cfg = tmp_path / "bad.yaml"
    cfg.write_text(text)
    res = runner.invoke(app, ["voxelize", str(glb), "--config", str(cfg), "--out", str(tmp_path / "b.npz")])
    assert res.exit_code == 1 and f"{cfg}: " in res.stderr and message in res.stderr, res.output
    assert len(res.stderr.strip().splitlines()) == 1 and len(res.stderr) < 400
    assert not (tmp_path / "b.npz").exists()


def test_the_configs_resolution_is_voxelizes_and_no_other_commands(tmp_path):
    """[voxelize] resolution was read and not used: voxelize made 64^3 grids whatever it said."""
    import trimesh

    glb = tmp_path / "box.glb"
    glb.write_bytes(trimesh.Scene(trimesh.creation.box(extents=[6, 4, 3])).export(file_type="glb"))
    cfg = tmp_path / "fine.toml"
    cfg.write_text("[voxelize]\nresolution = 128\n")
    for extra, size in (([], 128), (["-r", "64"], 64)):          # the option wins over the config
        res = runner.invoke(app, ["voxelize", str(glb), "--config", str(cfg), *extra, "--out", str(tmp_path / "g.npz")])
        assert res.exit_code == 0, res.output
        assert load_grid(tmp_path / "g.npz").occ.shape == (size,) * 3
    res = runner.invoke(app, ["data", "build", str(glb), "--config", str(cfg), "--out", str(tmp_path / "ds.zarr")])
    assert res.exit_code == 1 and "[voxelize] resolution = 128 is voxelize's grid" in res.stderr, res.output
    assert not (tmp_path / "ds.zarr").exists()


def test_training_overrides_of_aliases_of_aliases_are_refused_at_once(tmp_path):
    """A 400-byte --overrides file hung train: its aliases expand to billions of values."""
    from archcomplete.errors import InputError
    from archcomplete.train.config_file import read_overrides

    bomb = tmp_path / "over.yaml"
    bomb.write_text("vqgan:\n  lr: " + BILLION_LAUGHS + "\n")
    assert bomb.stat().st_size < 500
    with pytest.raises(InputError, match=r"over.yaml: not valid YAML \(it expands to over 100000 values"):
        read_overrides(bomb)
