"""The voxel-grid npz: round trip, atomic write, refusal of files that are not grids."""

from __future__ import annotations

import numpy as np
import pytest

from archcomplete.errors import InputError
from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.voxels.npz import load_grid, save_grid


def _grid():
    occ = np.zeros((64, 64, 64), bool)
    occ[0:3, 10:20, 5:9] = True
    return VoxelGrid(occ, np.array([1.5, -2.0, 0.25]), 0.75)


def test_round_trip(tmp_path):
    g = _grid()
    path = save_grid(g, tmp_path / "sub" / "g.npz", source="x.ifc", source_sha256="ab" * 32)
    h = load_grid(path)
    assert np.array_equal(h.occ, g.occ) and np.array_equal(h.origin_m, g.origin_m) and h.pitch_m == 0.75
    with np.load(path) as z:
        assert str(z["source"]) == "x.ifc" and str(z["source_sha256"]) == "ab" * 32
    assert [p.name for p in path.parent.iterdir()] == ["g.npz"]


@pytest.mark.parametrize("case,reason", [
    ("garbage", "not a readable npz"),
    ("missing", "missing origin_m"),
    ("dtype", "occ must be bool"),
    ("shape", "must be a cube"),
    ("pitch", "pitch_m must be a positive number"),
    ("huge", "larger than 1024"),
])
def test_refuses_what_is_not_a_grid(tmp_path, case, reason):
    path = tmp_path / f"{case}.npz"
    occ = np.zeros((8, 8, 8), bool)
    if case == "garbage":
        path.write_bytes(b"PK\x03\x04 not really a zip")
    elif case == "missing":
        np.savez(path, occ=occ, pitch_m=1.0)
    elif case == "dtype":
        np.savez(path, occ=occ.astype(np.uint8), origin_m=np.zeros(3), pitch_m=1.0)
    elif case == "huge":  # 2048^3 claimed, a few KiB on disk: refused before decompressing
        np.savez_compressed(path, occ=occ, origin_m=np.zeros(3), pitch_m=1.0)
        _patch_shape(path, (2048, 2048, 2048))
    elif case == "shape":
        np.savez(path, occ=np.zeros((8, 8, 4), bool), origin_m=np.zeros(3), pitch_m=1.0)
    else:
        np.savez(path, occ=occ, origin_m=np.zeros(3), pitch_m=-1.0)
    with pytest.raises(InputError, match=reason) as info:
        load_grid(path)
    assert str(info.value).startswith(str(path))


@pytest.mark.parametrize("damage", ["deflate", "header"])
def test_a_damaged_member_is_one_line(tmp_path, damage):
    """A bit flip inside a compressed member failed in zlib (zlib.error) and a damaged .npy
    header in NumPy's parser (SyntaxError, tokenize.TokenError): raw tracebacks, not one line."""
    import io
    import zipfile

    path = tmp_path / f"{damage}.npz"
    occ = np.random.default_rng(0).random((32, 32, 32)) < 0.3
    if damage == "deflate":
        np.savez_compressed(path, occ=occ, origin_m=np.zeros(3), pitch_m=1.0)
        with zipfile.ZipFile(path) as zf:
            info = zf.getinfo("occ.npy")
        raw = bytearray(path.read_bytes())
        start = info.header_offset + 30 + len(info.filename) + len(info.extra)
        raw[start + 40:start + 48] = b"\xff" * 8                        # inside the deflate stream
        path.write_bytes(bytes(raw))
    else:
        buf = io.BytesIO()
        np.save(buf, occ)
        member = buf.getvalue().replace(b"'shape': (32, 32, 32)", b"'shape': ((32, 32, 32", 1)
        with zipfile.ZipFile(path, "w") as zf:
            zf.writestr("occ.npy", member)
            zf.writestr("origin_m.npy", _npy(np.zeros(3)))
            zf.writestr("pitch_m.npy", _npy(np.float64(1.0)))
    with pytest.raises(InputError, match=r"not a readable npz \(") as info:
        load_grid(path)
    assert str(info.value).startswith(str(path)) and "\n" not in str(info.value)


def _npy(a):
    import io

    buf = io.BytesIO()
    np.save(buf, a)
    return buf.getvalue()


def _patch_shape(path, shape):
    """Rewrite occ.npy's header to claim ``shape`` (a hostile file)."""
    import io
    import zipfile

    with zipfile.ZipFile(path) as zf:
        members = {n: zf.read(n) for n in zf.namelist()}
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|b1", "fortran_order": False, "shape": shape})
    members["occ.npy"] = buf.getvalue()
    with zipfile.ZipFile(path, "w") as zf:
        for n, data in members.items():
            zf.writestr(n, data)


def test_written_file_matches_its_json_schema(tmp_path):
    import json

    import jsonschema

    from archcomplete.voxels.npz import SCHEMA_PATH, describe_npz

    path = save_grid(_grid(), tmp_path / "g.npz", source="a.glb", source_sha256="0" * 64)
    schema = json.loads(SCHEMA_PATH.read_text())
    summary = describe_npz(path)
    jsonschema.validate(summary, schema)
    assert summary["occ"] == {"dtype": "bool", "shape": [64, 64, 64]}
    summary["occ"]["dtype"] = "uint8"
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(summary, schema)
