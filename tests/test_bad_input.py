"""Bad input: one line naming the file and the reason, exit code != 0, nothing written;
in a batch the bad file is reported and the rest go on."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import trimesh
from conftest import box

from archcomplete.errors import InputError
from archcomplete.geometry.ingest import load_parts


def _glb_bytes() -> bytes:
    scene = trimesh.Scene()
    scene.add_geometry(box(0, 0, 0, 6, 3, 5), node_name="wall")
    return scene.export(file_type="glb")


def _no_geometry_ifc(path):
    import ifcopenshell

    f = ifcopenshell.file(schema="IFC4")
    f.createIfcProject(ifcopenshell.guid.new(), Name="Empty")
    wall = f.createIfcWall(ifcopenshell.guid.new(), Name="wall without representation")
    assert wall.Representation is None
    f.write(str(path))


BAD = {
    "empty.obj": b"",
    "random.obj": bytes(np.random.default_rng(1).integers(0, 256, 4096, dtype=np.uint8)),
    "random.glb": bytes(np.random.default_rng(2).integers(0, 256, 4096, dtype=np.uint8)),
    "random.ifc": bytes(np.random.default_rng(3).integers(0, 256, 4096, dtype=np.uint8)),
    "random.ply": b"ply\nformat binary_little_endian 1.0\n" + bytes(range(256)) * 8,
    "random.stl": bytes(np.random.default_rng(4).integers(0, 256, 4096, dtype=np.uint8)),
    "random.off": b"OFF\n3 1 0\n0 0 0\n1 zero 0\n",
    "truncated.glb": None,
    "nan.obj": b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 5 5 5\nf 1 2 3\nf 1 2 4\n",
    "inf.obj": b"v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n",
    "absurd.obj": b"v 0 0 0\nv 1e12 0 0\nv 0 1 0\nf 1 2 3\n",
    "nogeometry.ifc": None,
    "folder.obj": None,
}


@pytest.fixture()
def bad_files(tmp_path):
    out = {}
    for name, data in BAD.items():
        path = tmp_path / name
        if name == "truncated.glb":
            glb = _glb_bytes()
            path.write_bytes(glb[: len(glb) // 2])
        elif name == "nogeometry.ifc":
            _no_geometry_ifc(path)
        elif name == "folder.obj":
            path.mkdir()
        else:
            path.write_bytes(data)
        out[name] = path
    return out


def test_every_bad_file_raises_one_line_input_error(bad_files):
    for path in bad_files.values():
        with pytest.raises(InputError) as info:
            load_parts(path)
        msg = str(info.value)
        assert msg.startswith(str(path) + ": "), msg
        assert "\n" not in msg and len(msg) < 400, msg


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "archcomplete.cli", *map(str, args)],
                          capture_output=True, text=True, cwd=cwd, timeout=300)


def test_cli_refuses_each_bad_file_with_one_line_and_writes_nothing(bad_files, tmp_path):
    """Each file through the command in this process (a subprocess per file cost ~3 s of
    imports, 40 s in all); the batch test below runs the real process."""
    from typer.testing import CliRunner

    from archcomplete.cli import app

    for name, path in bad_files.items():
        out = tmp_path / f"out_{name}.npz"
        res = CliRunner().invoke(app, ["voxelize", str(path), "--out", str(out)])
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 1 and isinstance(res.exception, SystemExit), (name, res.exception)   # no bug
        assert "Traceback" not in res.stderr + res.stdout, name
        assert len(lines) == 1 and lines[0].startswith(f"error: {path}: "), (name, res.stderr)
        assert not out.exists(), name
        assert not list(tmp_path.glob(f"out_{name}*")), name  # no temporary left either


def test_cli_batch_reports_the_bad_and_carries_on(bad_files, tmp_path):
    good = tmp_path / "good.glb"
    good.write_bytes(_glb_bytes())
    out = tmp_path / "grids"
    res = _cli("voxelize", bad_files["random.glb"], good, bad_files["nan.obj"], "--out", out)
    assert res.returncode == 1
    assert "Traceback" not in res.stderr + res.stdout
    errors = [ln for ln in res.stderr.splitlines() if ln.startswith("error: ")]
    assert [e.split(": ")[1] for e in errors] == [str(bad_files["random.glb"]), str(bad_files["nan.obj"])]
    assert sorted(p.name for p in out.iterdir()) == ["good.npz"]
    with np.load(out / "good.npz") as z:
        # 6 x 3 x 5 m in glTF (Y up) is 6 x 5 x 3 m Z-up: 8 x 8 x 4 voxels at 0.75 m, centred
        assert z["occ"].sum() == 8 * 8 * 4


def test_unknown_option_values_are_one_line(tmp_path):
    good = tmp_path / "good.glb"
    good.write_bytes(_glb_bytes())
    res = _cli("voxelize", good, "--resolution", "100", "--out", tmp_path / "x.npz")
    assert res.returncode != 0 and "Traceback" not in res.stderr
    res = _cli("voxelize", good, "--keep", "doors", "--out", tmp_path / "x.npz")
    assert res.returncode != 0 and "unknown labels doors" in res.stderr
    assert not (tmp_path / "x.npz").exists()
