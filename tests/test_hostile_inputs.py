"""Hostile and broken inputs, counted: one table of files across every reader (mesh formats,
IFC, .vox, .gox, binvox, npz, PNG plans, stores, checkpoints, configs). Each is refused by the
command that reads it with exactly one line naming the file and the reason, an exit code != 0,
no traceback and nothing written; the readers that have a batch command (house files in
``voxelize`` and ``data build``) report it and carry on with the rest."""

from __future__ import annotations

import io
import json
import struct
import zipfile
from pathlib import Path

import numpy as np
import pytest
import trimesh
from conftest import box
from typer.testing import CliRunner

from archcomplete.cli import app

runner = CliRunner()
RNG = np.random.default_rng(16)


# -- builders: each writes one hostile file into a folder and returns its path -------------
def _glb() -> bytes:
    scene = trimesh.Scene()
    scene.add_geometry(box(0, 0, 0, 6, 3, 5), node_name="wall")
    return scene.export(file_type="glb")


def _write(name: str, data: bytes):
    def build(d: Path) -> Path:
        (d / name).write_bytes(data)
        return d / name
    return build


def _random(name: str, n: int = 4096):
    return _write(name, bytes(RNG.integers(0, 256, n, dtype=np.uint8)))


def _truncated_glb(d):
    g = _glb()
    (d / "cut.glb").write_bytes(g[: len(g) * 2 // 3])
    return d / "cut.glb"


def _glb_wrong_magic(d):
    (d / "magic.glb").write_bytes(b"gLTX" + _glb()[4:])
    return d / "magic.glb"


def _glb_huge_chunk(d):
    """A GLB whose JSON chunk claims 4 GB."""
    g = bytearray(_glb())
    struct.pack_into("<I", g, 8, 0xFFFFFFF0)       # total length
    struct.pack_into("<I", g, 12, 0xFFFFFF00)      # the JSON chunk's length
    (d / "huge.glb").write_bytes(bytes(g))
    return d / "huge.glb"


def _gltf_missing_buffer(d):
    doc = {"asset": {"version": "2.0"}, "buffers": [{"uri": "missing.bin", "byteLength": 1 << 20}],
           "bufferViews": [{"buffer": 0, "byteLength": 36}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}], "nodes": [{"mesh": 0}],
           "scenes": [{"nodes": [0]}]}
    (d / "nobin.gltf").write_text(json.dumps(doc))
    return d / "nobin.gltf"


def _gltf_accessor_overflow(d):
    """An accessor claiming 2^31 vertices in a 36-byte buffer (embedded)."""
    import base64

    data = base64.b64encode(np.zeros(9, np.float32).tobytes()).decode()
    doc = {"asset": {"version": "2.0"},
           "buffers": [{"uri": f"data:application/octet-stream;base64,{data}", "byteLength": 36}],
           "bufferViews": [{"buffer": 0, "byteLength": 36}],
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 2 ** 31, "type": "VEC3"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0}}]}], "nodes": [{"mesh": 0}],
           "scenes": [{"nodes": [0]}]}
    (d / "overflow.gltf").write_text(json.dumps(doc))
    return d / "overflow.gltf"


def _ply_claims_10g(d):
    head = b"ply\nformat binary_little_endian 1.0\nelement vertex 10000000000\nproperty float x\n" \
           b"property float y\nproperty float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n"
    (d / "claims.ply").write_bytes(head + bytes(64))
    return d / "claims.ply"


def _ply_truncated(d):
    mesh = box(0, 0, 0, 6, 5, 3)
    data = mesh.export(file_type="ply")
    (d / "cut.ply").write_bytes(data[: len(data) // 2])
    return d / "cut.ply"


def _stl_claims_1g(d):
    """A binary STL claiming 10^9 triangles, with one."""
    body = bytes(80) + struct.pack("<I", 1_000_000_000) + bytes(50)
    (d / "claims.stl").write_bytes(body)
    return d / "claims.stl"


def _stl_nan(d):
    tri = struct.pack("<12fH", 0, 0, 1, 0, 0, 0, float("nan"), 0, 0, 0, 1, 0, 0)
    (d / "nan.stl").write_bytes(bytes(80) + struct.pack("<I", 1) + tri)
    return d / "nan.stl"


def _sparse_10gb_obj(d):
    """A file 10 GB long on disk (sparse): refused by its size before a byte is read."""
    path = d / "ten_gb.obj"
    with open(path, "wb") as fh:
        fh.write(b"v 0 0 0\n")
        fh.truncate(10 * 2 ** 30)
    return path


def _folder_obj(d):
    (d / "folder.obj").mkdir()
    return d / "folder.obj"


def _ifc_truncated(d):
    import ifcopenshell

    f = ifcopenshell.file(schema="IFC4")
    f.createIfcProject(ifcopenshell.guid.new(), Name="P")
    for i in range(20):
        f.createIfcCartesianPoint((float(i), 0.0, 0.0))
    f.write(str(d / "full.ifc"))
    text = (d / "full.ifc").read_bytes()
    (d / "full.ifc").unlink()
    (d / "cut.ifc").write_bytes(text[: len(text) // 2])
    return d / "cut.ifc"


def _ifc_wrong_magic(d):
    (d / "magic.ifc").write_text("NOT-ISO-10303-21;\nHEADER;\nENDSEC;\nDATA;\nENDSEC;\nEND-ISO-10303-21;\n")
    return d / "magic.ifc"


def _ifc_no_geometry(d):
    import ifcopenshell

    f = ifcopenshell.file(schema="IFC4")
    f.createIfcProject(ifcopenshell.guid.new(), Name="Empty")
    f.createIfcWall(ifcopenshell.guid.new(), Name="wall without representation")
    f.write(str(d / "empty.ifc"))
    return d / "empty.ifc"


def _ifc_maps_of_maps(d):
    """A wall of 30 mapped representations, each placing the one below twice: 2^30 boxes in 7 kB."""
    import ifcopenshell.api as api

    f = api.run("project.create_file", version="IFC4")
    project = api.run("root.create_entity", f, ifc_class="IfcProject", name="P")
    api.run("unit.assign_unit", f)
    ctx = api.run("context.add_context", f, context_type="Model")
    body = api.run("context.add_context", f, context_type="Model", context_identifier="Body",
                   target_view="MODEL_VIEW", parent=ctx)
    site = api.run("root.create_entity", f, ifc_class="IfcSite", name="S")
    api.run("aggregate.assign_object", f, relating_object=project, products=[site])
    wall = api.run("root.create_entity", f, ifc_class="IfcWall", name="W")
    api.run("spatial.assign_container", f, relating_structure=site, products=[wall])
    rep = api.run("geometry.add_wall_representation", f, context=body, length=1, height=1, thickness=0.2)
    origin = f.createIfcAxis2Placement3D(f.createIfcCartesianPoint((0.0, 0.0, 0.0)))
    moves = [f.createIfcCartesianTransformationOperator3D(None, None, f.createIfcCartesianPoint((x, 0.0, 0.0)), 1.0)
             for x in (0.0, 0.5)]
    for _ in range(30):
        source = f.createIfcRepresentationMap(origin, rep)
        rep = f.createIfcShapeRepresentation(body, "Body", "MappedRepresentation",
                                             [f.createIfcMappedItem(source, m) for m in moves])
    wall.Representation = f.createIfcProductDefinitionShape(None, None, [rep])
    api.run("geometry.edit_object_placement", f, product=wall)
    f.write(str(d / "maps.ifc"))
    return d / "maps.ifc"


def _ifc_only_annotation(d):
    """Nothing but a 30 m section box (an IfcAnnotation): no building mass at all."""
    import ifcopenshell.api as api

    f = api.run("project.create_file", version="IFC4")
    api.run("root.create_entity", f, ifc_class="IfcProject", name="P")
    api.run("unit.assign_unit", f)
    ctx = api.run("context.add_context", f, context_type="Model")
    body = api.run("context.add_context", f, context_type="Model", context_identifier="Body",
                   target_view="MODEL_VIEW", parent=ctx)
    e = api.run("root.create_entity", f, ifc_class="IfcAnnotation", name="Section box")
    rep = api.run("geometry.add_wall_representation", f, context=body, length=30, height=30, thickness=30)
    api.run("geometry.assign_representation", f, product=e, representation=rep)
    api.run("geometry.edit_object_placement", f, product=e)
    f.write(str(d / "annotation.ifc"))
    return d / "annotation.ifc"


def _vox(chunks: bytes, version: int = 150) -> bytes:
    return b"VOX " + struct.pack("<i", version) + b"MAIN" + struct.pack("<ii", 0, len(chunks)) + chunks


def _vchunk(cid: bytes, content: bytes, children: int = 0) -> bytes:
    return cid + struct.pack("<ii", len(content), children) + content


def _gox(*chunks: bytes) -> bytes:
    return b"GOX " + struct.pack("<i", 2) + b"".join(chunks)


def _gchunk(cid: bytes, body: bytes) -> bytes:
    return cid + struct.pack("<i", len(body)) + body + bytes(4)


def _png_block() -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(np.full((64, 64, 4), 255, np.uint8), "RGBA").save(buf, format="PNG")
    return buf.getvalue()


def _npz(name: str, **arrays):
    def build(d: Path) -> Path:
        np.savez(d / name, **arrays)
        return d / name
    return build


def _npz_header_claims(name: str, shape):
    """An npz whose occ.npy header claims ``shape`` over a few bytes of data."""
    def build(d: Path) -> Path:
        buf = io.BytesIO()
        np.lib.format.write_array_header_1_0(buf, {"descr": "|b1", "fortran_order": False, "shape": shape})
        with zipfile.ZipFile(d / name, "w", zipfile.ZIP_DEFLATED) as zf:
            zf.writestr("occ.npy", buf.getvalue() + bytes(512))
            for key, value in (("origin_m", np.zeros(3)), ("pitch_m", np.float64(0.75))):
                member = io.BytesIO()
                np.save(member, value)
                zf.writestr(f"{key}.npy", member.getvalue())
        return d / name
    return build


def _npz_bomb(d):
    """A zip bomb: occ.npy claims 2048^3 (8 GiB) and inflates 64 MiB of zeros from ~64 KiB."""
    path = d / "bomb.npz"
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": "|b1", "fortran_order": False, "shape": (2048, 2048, 2048)})
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as zf:
        with zf.open("occ.npy", "w", force_zip64=True) as fh:
            fh.write(buf.getvalue())
            zero = bytes(1 << 20)
            for _ in range(64):
                fh.write(zero)
        for key, value in (("origin_m", np.zeros(3)), ("pitch_m", np.float64(0.75))):
            member = io.BytesIO()
            np.save(member, value)
            zf.writestr(f"{key}.npy", member.getvalue())
    assert path.stat().st_size < 1 << 20
    return path


def _npz_pickled(d):
    np.savez(d / "pickled.npz", occ=np.array([{"evil": 1}], dtype=object), origin_m=np.zeros(3),
             pitch_m=np.float64(0.75))
    return d / "pickled.npz"


def _png_bomb(d):
    """A PNG whose header claims 100000 x 100000 pixels over one tiny IDAT."""
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 0, 0, 0, 0)
    data = b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(bytes(1000))) + chunk(b"IEND", b"")
    (d / "bomb.png").write_bytes(data)
    return d / "bomb.png"


def _drawing_truncated(name: str, fmt: str):
    def build(d: Path) -> Path:
        from PIL import Image

        buf = io.BytesIO()
        Image.fromarray(RNG.integers(0, 256, (40, 40), dtype=np.uint8)).save(buf, format=fmt)
        (d / name).write_bytes(buf.getvalue()[:200])
        return d / name
    return build


def _tiff_bomb(d):
    """A TIFF whose header claims 100000 x 100000 pixels (10 Gpx) over a few bytes."""
    entries = [(256, 4, 1, 100_000), (257, 4, 1, 100_000), (258, 3, 1, 8), (259, 3, 1, 1), (262, 3, 1, 1),
               (273, 4, 1, 8), (277, 3, 1, 1), (278, 4, 1, 100_000), (279, 4, 1, 16)]
    ifd = struct.pack("<H", len(entries)) + b"".join(struct.pack("<HHII", *e) for e in entries) + bytes(4)
    (d / "bomb.tif").write_bytes(b"II*\x00" + struct.pack("<I", 24) + bytes(16) + ifd)
    return d / "bomb.tif"


def _store(d: Path, name: str = "ds.zarr") -> Path:
    from archcomplete.dataset.build import BuildConfig, plan_build, prepare_store

    cfg = BuildConfig(houses_per_shard=1)
    return Path(prepare_store(d / name, plan_build([], 1, cfg), cfg))


def _store_newer_schema(d):
    path = _store(d)
    meta = json.loads((path / "zarr.json").read_text())
    meta["attributes"]["schema_version"] = 2
    (path / "zarr.json").write_text(json.dumps(meta))
    return path


def _store_bad_json(d):
    path = _store(d)
    (path / "zarr.json").write_text("{not json")
    return path


def _store_deep_json(d):
    path = _store(d)                      # JSON's parser raises RecursionError, not ValueError, on this
    (path / "zarr.json").write_text('{"attributes": ' + "[" * 100_000 + "]" * 100_000 + "}")
    return path


def _store_incomplete(d):
    return _store(d)                      # created, no shard built


def _not_a_store(d):
    (d / "plain.zarr").mkdir()
    (d / "plain.zarr" / "notes.txt").write_text("hello")
    return d / "plain.zarr"


def _run(kind_of_file):
    """A run folder whose checkpoint.pt is hostile; the error names the checkpoint."""
    def build(d: Path) -> Path:
        run = d / "run"
        run.mkdir()
        kind_of_file(run / "checkpoint.pt")
        return run / "checkpoint.pt"
    return build


class Payload:
    """An object a pickle would rebuild (and could run code through)."""

    def __reduce__(self):
        return (print, ("this ran while loading",))


def _ckpt_pickled(path):
    import torch

    torch.save({"format": "archcomplete.checkpoint/1", "kind": "transformer", "payload": Payload()}, path)


def _ckpt_truncated(path):
    import torch

    torch.save({"format": "archcomplete.checkpoint/1", "kind": "transformer", "w": torch.zeros(4096)}, path)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def _ckpt_random(path):
    path.write_bytes(bytes(RNG.integers(0, 256, 2048, dtype=np.uint8)))


def _ckpt_other_kind(path):
    import torch

    torch.save({"format": "archcomplete.checkpoint/1", "kind": "vqgan"}, path)


def _ckpt_hollow(path):      # our marks, none of a run's parts: every reader raised a KeyError
    import torch

    torch.save({"format": "archcomplete.checkpoint/1", "kind": "transformer", "step": 3}, path)


def _ckpt_not_ours(path):
    import torch

    torch.save({"weights": torch.zeros(3)}, path)


def _npy(name: str, array: np.ndarray):
    def build(d: Path) -> Path:
        np.save(d / name, array)
        return d / name
    return build


def _sparse_npy(name: str, shape: tuple):
    """A sparse .npy of int16 whose header claims ``shape``: its size on disk is the claim."""
    def build(d: Path) -> Path:
        from numpy.lib import format as npy

        with open(d / name, "wb") as f:
            npy.write_array_header_1_0(f, {"descr": "<i2", "fortran_order": False, "shape": shape})
            f.truncate(f.tell() + 2 * int(np.prod(shape)))
        return d / name
    return build


def _sparse(name: str, size: int):
    def build(d: Path) -> Path:
        with open(d / name, "wb") as f:
            f.truncate(size)
        return d / name
    return build


def _text(name: str, text: str):
    return _write(name, text.encode())


def _binvox(dims: str, runs: bytes) -> bytes:
    return f"#binvox 1\ndim {dims}\ntranslate 0 0 0\nscale 1\ndata\n".encode() + runs


# -- the table ------------------------------------------------------------------------------
HOUSE = "voxelize {f} --out {out}/x.npz"
VOXELS = "convert {f} --out {out}/x.npz"
PLAN = "plan {f} --run {d}/no-run --out {out}/plans"
STORE_TRAIN = "train vqgan --data {f} --out {out}/run"
STORE_HOUSE = "convert {f}#0 --out {out}/x.npz"
STORE_BUILD = "data build --procedural 1 --out {f}"
CKPT = "sample --run {run} --out {out}/samples"
GOOD_GLB = "voxelize {good} --out {out}/x.npz --config {f}"
TRAIN_CONFIG = "train upsampler --level 1 --data {d}/none.zarr --out {out}/run --config {f}"
TOKENS = "decode {f} --out {out}/x.npz"

CASES = [
    # mesh formats
    ("empty.obj", HOUSE, _write("empty.obj", b"")),
    ("random.obj", HOUSE, _random("random.obj")),
    ("random.glb", HOUSE, _random("random.glb")),
    ("truncated.glb", HOUSE, _truncated_glb),
    ("wrong-magic.glb", HOUSE, _glb_wrong_magic),
    ("glb-4GB-chunk", HOUSE, _glb_huge_chunk),
    ("gltf-missing-buffer", HOUSE, _gltf_missing_buffer),
    ("gltf-accessor-overflow", HOUSE, _gltf_accessor_overflow),
    ("nan.obj", HOUSE, _write("nan.obj", b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nv 5 5 5\nf 1 2 3\nf 1 2 4\n")),
    ("inf.obj", HOUSE, _write("inf.obj", b"v 0 0 0\nv 1 0 inf\nv 0 1 0\nf 1 2 3\n")),
    ("absurd-coordinates.obj", HOUSE, _write("absurd.obj", b"v 0 0 0\nv 1e12 0 0\nv 0 1 0\nf 1 2 3\n")),
    ("face-index-overflow.obj", HOUSE, _write("faces.obj", b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999\n")),
    ("ply-claims-10G-vertices", HOUSE, _ply_claims_10g),
    ("truncated.ply", HOUSE, _ply_truncated),
    ("stl-claims-1G-triangles", HOUSE, _stl_claims_1g),
    ("nan.stl", HOUSE, _stl_nan),
    ("off-bad-counts", HOUSE, _write("counts.off", b"OFF\n3 1 0\n0 0 0\n1 zero 0\n")),
    ("off-claims-1G-vertices", HOUSE, _write("claims.off", b"OFF\n1000000000 1 0\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")),
    ("ascii-ply-claims-1G-faces", HOUSE, _write("claims.ply", b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n"
                                                b"property float y\nproperty float z\nelement face 1000000000\n"
                                                b"property list uchar int vertex_indices\nend_header\n"
                                                b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n")),
    ("random.ifczip", HOUSE, _random("random.ifczip")),
    ("random.dae", HOUSE, _random("random.dae")),
    ("dae-not-collada", HOUSE, _write("svg.dae", b'<?xml version="1.0"?><svg xmlns="http://www.w3.org/2000/svg"/>')),
    ("dae-instance-cycle", HOUSE, _write("cycle.dae", (
        b'<?xml version="1.0"?><COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
        b'<library_nodes><node id="L" name="Loop"><instance_node url="#L"/></node></library_nodes>'
        b'<library_visual_scenes><visual_scene id="S"><node id="A"><instance_node url="#L"/></node></visual_scene>'
        b'</library_visual_scenes><scene><instance_visual_scene url="#S"/></scene></COLLADA>'))),
    ("dae-instances-doubling", HOUSE, _write("doubling.dae", (   # 2^30 placements from 3 kB
        b'<?xml version="1.0"?><COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
        b'<library_nodes>' + b"".join(f'<node id="L{i}"><instance_node url="#L{i + 1}"/><instance_node url="#L{i + 1}"/>'
                                      f'</node>'.encode() for i in range(30)) + b'<node id="L30"/></library_nodes>'
        b'<library_visual_scenes><visual_scene id="S"><node id="A"><instance_node url="#L0"/></node></visual_scene>'
        b'</library_visual_scenes><scene><instance_visual_scene url="#S"/></scene></COLLADA>'))),
    ("10GB-file.obj", HOUSE, _sparse_10gb_obj),
    ("folder.obj", HOUSE, _folder_obj),
    ("unsupported.fbx", HOUSE, _write("house.fbx", b"Kaydara FBX Binary  \x00")),
    # IFC
    ("random.ifc", HOUSE, _random("random.ifc")),
    ("truncated.ifc", HOUSE, _ifc_truncated),
    ("wrong-magic.ifc", HOUSE, _ifc_wrong_magic),
    ("ifc-no-geometry", HOUSE, _ifc_no_geometry),
    ("ifc-only-a-section-box", HOUSE, _ifc_only_annotation),
    ("ifc-maps-of-maps", HOUSE, _ifc_maps_of_maps),
    # .vox
    ("vox-wrong-magic", VOXELS, _write("magic.vox", b"RIFF" + bytes(60))),
    ("vox-truncated", VOXELS, _write("cut.vox", _vox(_vchunk(b"SIZE", struct.pack("<iii", 2, 2, 2)))[:-5])),
    ("vox-size-overflow", VOXELS, _write("size.vox", _vox(_vchunk(b"SIZE", struct.pack("<iii", 2 ** 31 - 1, 2, 2))))),
    ("vox-chunk-claims-2GB", VOXELS, _write("chunk.vox", _vox(b"SIZE" + struct.pack("<ii", 2 ** 31 - 1, 0) + bytes(12)))),
    ("vox-voxel-count-overflow", VOXELS, _write("count.vox", _vox(_vchunk(b"SIZE", struct.pack("<iii", 2, 2, 2))
                                                                + _vchunk(b"XYZI", struct.pack("<i", 2 ** 30) + bytes(4))))),
    ("vox-scene-cycle", VOXELS, _write("cycle.vox", _vox(_vchunk(b"SIZE", struct.pack("<iii", 2, 2, 2))
                                                         + _vchunk(b"XYZI", struct.pack("<i", 1) + bytes(4))
                                                         + _vchunk(b"nGRP", struct.pack("<ii", 0, 0) + struct.pack("<ii", 1, 0))))),
    ("vox-groups-sharing-groups", VOXELS, _write("shared.vox", _vox(   # 2^40 paths from 1 kB
        _vchunk(b"SIZE", struct.pack("<iii", 1, 1, 1)) + _vchunk(b"XYZI", struct.pack("<i", 1) + bytes([0, 0, 0, 1]))
        + _vchunk(b"nTRN", struct.pack("<iiiiiii", 0, 0, 1, -1, 0, 1, 0))
        + b"".join(_vchunk(b"nGRP", struct.pack("<iiiii", i, 0, 2, i + 1, i + 1)) for i in range(1, 41))
        + _vchunk(b"nTRN", struct.pack("<ii", 41, 1) + struct.pack("<i", 7) + b"_hidden" + struct.pack("<i", 1) + b"1"
                  + struct.pack("<iiiii", 42, -1, 0, 1, 0))
        + _vchunk(b"nSHP", struct.pack("<iiiii", 42, 0, 1, 0, 0))))),
    # .gox
    ("gox-wrong-magic", VOXELS, _write("magic.gox", b"XOG " + struct.pack("<i", 2))),
    ("gox-truncated-chunk", VOXELS, _write("cut.gox", _gox(b"BL16" + struct.pack("<i", 1000) + b"\x89PNG"))),
    ("gox-block-not-png", VOXELS, _write("block.gox", _gox(_gchunk(b"BL16", b"abcd")))),
    ("gox-missing-block", VOXELS, _write("ref.gox", _gox(_gchunk(b"LAYR", struct.pack("<i", 1)
                                                                 + struct.pack("<iiiii", 3, 0, 0, 0, 0) + bytes(4))))),
    ("gox-layer-claims-2G-blocks", VOXELS, _write("count.gox", _gox(_gchunk(b"LAYR", struct.pack("<i", 2 ** 31 - 1)
                                                                           + bytes(16))))),
    ("gox-absurd-position", VOXELS, _write("far.gox", _gox(_gchunk(b"BL16", _png_block()),
                                                          _gchunk(b"LAYR", struct.pack("<i", 1)
                                                                  + struct.pack("<iiiii", 0, 2 ** 30, 0, 0, 0)
                                                                  + bytes(4))))),
    # binvox
    ("binvox-wrong-header", VOXELS, _write("magic.binvox", b"#voxbin 1\n")),
    ("binvox-dims-overflow", VOXELS, _write("dims.binvox", _binvox("100000 100000 100000", bytes([1, 255])))),
    ("binvox-truncated-runs", VOXELS, _write("runs.binvox", _binvox("4 4 4", bytes([1, 10])))),
    ("binvox-no-data-line", VOXELS, _write("nodata.binvox", b"#binvox 1\ndim 4 4 4\n")),
    # npz
    ("npz-not-a-zip", VOXELS, _random("random.npz")),
    ("npz-missing-occ", VOXELS, _npz("missing.npz", origin_m=np.zeros(3), pitch_m=np.float64(0.75))),
    ("npz-float-occ", VOXELS, _npz("float.npz", occ=np.zeros((4, 4, 4)), origin_m=np.zeros(3), pitch_m=np.float64(1))),
    ("npz-nan-origin", VOXELS, _npz("nan.npz", occ=np.zeros((4, 4, 4), bool), origin_m=np.full(3, np.nan),
                                    pitch_m=np.float64(1))),
    ("npz-shape-overflow", VOXELS, _npz_header_claims("overflow.npz", (2 ** 31, 2 ** 31, 2 ** 31))),
    ("npz-zip-bomb", VOXELS, _npz_bomb),
    ("npz-pickled-object", VOXELS, _npz_pickled),
    # plan drawings
    ("png-random", PLAN, _random("random.png")),
    ("png-decompression-bomb", PLAN, _png_bomb),
    ("png-truncated", PLAN, _drawing_truncated("cut.png", "PNG")),
    ("jpeg-truncated", PLAN, _drawing_truncated("cut.jpg", "JPEG")),
    ("tiff-truncated", PLAN, _drawing_truncated("cut.tif", "TIFF")),
    ("tiff-decompression-bomb", PLAN, _tiff_bomb),
    # stores
    ("store-newer-schema", STORE_TRAIN, _store_newer_schema),
    ("store-corrupt-metadata", STORE_TRAIN, _store_bad_json),
    ("store-incomplete", STORE_TRAIN, _store_incomplete),
    ("store-not-a-store", STORE_TRAIN, _not_a_store),
    ("store-newer-schema-house", STORE_HOUSE, _store_newer_schema),
    ("grid-zarr-corrupt-metadata", VOXELS, _store_bad_json),       # a .zarr given as a grid
    ("grid-zarr-without-metadata", VOXELS, _not_a_store),
    ("store-deep-metadata", STORE_TRAIN, _store_deep_json),
    ("grid-zarr-deep-metadata", VOXELS, _store_deep_json),
    ("store-corrupt-metadata-build", STORE_BUILD, _store_bad_json),   # data build --out a damaged store
    ("store-deep-metadata-build", STORE_BUILD, _store_deep_json),
    # token files
    ("tokens-npz-archive", TOKENS, _npz("tokens.npz", occ=np.zeros((4, 4, 4), bool))),
    ("tokens-float", TOKENS, _npy("float.npy", np.zeros(512, np.float32))),
    ("tokens-sparse-10GB", TOKENS, _sparse_npy("huge.npy", (5_000_000_000,))),
    # checkpoints
    ("checkpoint-pickled-object", CKPT, _run(_ckpt_pickled)),
    ("checkpoint-truncated", CKPT, _run(_ckpt_truncated)),
    ("checkpoint-random-bytes", CKPT, _run(_ckpt_random)),
    ("checkpoint-other-kind", CKPT, _run(_ckpt_other_kind)),
    ("checkpoint-not-ours", CKPT, _run(_ckpt_not_ours)),
    ("checkpoint-hollow", CKPT, _run(_ckpt_hollow)),
    # configs
    ("config-toml-syntax", GOOD_GLB, _text("bad.toml", "[ingest\nunit = 'm'\n")),
    ("config-unknown-section", GOOD_GLB, _text("sections.toml", "[training]\nsteps = 3\n")),
    ("config-bad-regex", GOOD_GLB, _text("regex.toml", "[[ingest.label_rules]]\npattern = '(unclosed'\n"
                                                       "label = 'wall'\n")),
    ("config-yaml-not-a-table", GOOD_GLB, _text("list.yaml", "- a\n- b\n")),
    ("train-config-unknown-setting", TRAIN_CONFIG, _text("train.json", json.dumps({"model": "upsampler", "preset": "x",
                                                                                  "batch_size": 2, "colour": 3}))),
    ("train-config-not-json", TRAIN_CONFIG, _text("train2.json", "{'model': 1")),
    ("train-config-nested-too-deep", TRAIN_CONFIG, _text("deep.json", "[" * 100_000 + "]" * 100_000)),
    ("config-1GB-sparse", GOOD_GLB, _sparse("big.toml", 1 << 30)),     # read whole: 11 s and 2.3 GB to be refused
    ("train-config-1GB-sparse", TRAIN_CONFIG, _sparse("big.json", 1 << 30)),
    ("config-not-text", GOOD_GLB, _write("binary.toml", b"\xff\xfe[ingest]")),
    ("config-no-geometry-time", GOOD_GLB, _text("limit.toml", "[ingest]\nmax_geometry_s = 0\n")),
]


def test_the_table_is_at_least_forty_inputs_across_every_reader():
    readers = {HOUSE, VOXELS, PLAN, STORE_TRAIN, STORE_HOUSE, STORE_BUILD, CKPT, GOOD_GLB, TRAIN_CONFIG, TOKENS}
    assert len(CASES) >= 40 and len({c[0] for c in CASES}) == len(CASES)
    assert {c[1] for c in CASES} == readers
    print(f"{len(CASES)} hostile inputs")


@pytest.mark.parametrize("name, command, build", CASES, ids=[c[0] for c in CASES])
def test_a_hostile_input_is_one_line_exit_nonzero_nothing_written(tmp_path, name, command, build, capfd):
    inp, out = tmp_path / "in", tmp_path / "out"
    inp.mkdir()
    out.mkdir()
    good = inp / "good.glb"
    good.write_bytes(_glb())
    bad = build(inp)
    before = sorted(p.relative_to(inp) for p in inp.rglob("*"))
    args = command.format(f=bad, out=out, d=inp, good=good, run=bad.parent).split()
    res = runner.invoke(app, args)
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code not in (0, None), (name, res.output)
    assert "Traceback" not in res.output and "this ran while loading" not in res.output + capfd.readouterr().out
    assert res.exception is None or isinstance(res.exception, SystemExit), (name, repr(res.exception))
    assert len(lines) == 1, (name, res.stderr)
    assert lines[0].startswith(f"error: {bad}: ") and len(lines[0]) < 400, (name, lines[0])
    if name.startswith("store-newer-schema"):
        assert "newer than this code" in lines[0]
    said = {"grid-zarr-corrupt-metadata": "not a readable Zarr store (its zarr.json: JSONDecodeError: Expecting",
            "grid-zarr-deep-metadata": "not a readable Zarr store (its zarr.json: ValueError: nested too deeply",
            "train-config-nested-too-deep": "not a JSON config (nested too deeply to read)",
            "config-1GB-sparse": "1073741824 bytes is over the 1 MB limit for config files",
            "config-not-text": "not a text file (invalid start byte at byte 0)",
            "grid-zarr-without-metadata": "not a Zarr store (no zarr.json)"}
    assert said.get(name, "") in lines[0], (name, lines[0])
    assert not any(out.iterdir()), (name, list(out.rglob("*")))                       # nothing written
    assert sorted(p.relative_to(inp) for p in inp.rglob("*")) == before, name          # nor beside the input


HOUSE_CASES = [c for c in CASES if c[1] == HOUSE]


@pytest.mark.parametrize("name, command, build", HOUSE_CASES, ids=[c[0] for c in HOUSE_CASES])
def test_a_batch_holding_a_hostile_house_file_carries_on(tmp_path, name, command, build):
    inp, out = tmp_path / "in", tmp_path / "out"
    inp.mkdir()
    good = inp / "good.glb"
    good.write_bytes(_glb())
    bad = build(inp)
    res = runner.invoke(app, ["voxelize", str(bad), str(good), "--out", str(out)])
    errors = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(errors) == 1 and errors[0].startswith(f"error: {bad}: "), (name, res.stderr)
    assert sorted(p.name for p in out.iterdir()) == ["good.npz"]


def test_a_data_build_records_the_hostile_files_and_builds_the_rest(tmp_path):
    """One build over several hostile house files and a good one: each bad file is a recorded
    failure with its reason, the good house and the procedural one are built, the store is valid."""
    from archcomplete.dataset.build import BuildConfig, run_build
    from archcomplete.store.validate import validate_store

    inp = tmp_path / "in"
    inp.mkdir()
    (inp / "good.glb").write_bytes(_glb())
    bad = [b(inp) for b in (_truncated_glb, _write("nan.obj", b"v 0 0 0\nv 1 0 nan\nv 0 1 0\nf 1 2 3\n"),
                            _ifc_only_annotation, _stl_claims_1g)]
    summary = run_build([inp], tmp_path / "ds.zarr", 1, BuildConfig(houses_per_shard=2), workers=1)
    assert summary["houses_valid"] == 2 and summary["complete"]
    assert sorted(f["source"] for f in summary["failures"]) == sorted(str(b) for b in bad)
    assert all(f["reason"] and "\n" not in f["reason"] for f in summary["failures"])
    assert validate_store(tmp_path / "ds.zarr") == []


def test_a_data_build_records_an_ifc_past_its_geometry_time_limit_and_builds_the_rest(tmp_path, realdata):
    """The geometry kernel's child process is forked from a Dask worker's process too: an IFC
    house past ``max_geometry_s`` (here a limit no kernel meets) is a recorded failure with
    its reason, and the procedural house is built."""
    from archcomplete.dataset.build import BuildConfig, run_build
    from archcomplete.geometry.ingest import IngestConfig
    from archcomplete.store.validate import validate_store

    ifc = realdata / "ifc" / "BasicHouse.ifc"
    cfg = BuildConfig(houses_per_shard=2, ingest=IngestConfig(max_geometry_s=1e-9))
    summary = run_build([ifc], tmp_path / "ds.zarr", 1, cfg, workers=1)
    assert summary["houses_valid"] == 1 and summary["complete"]
    assert [(f["source"], f["reason"]) for f in summary["failures"]] == [
        (str(ifc), "ifcopenshell's geometry kernel had not made its geometry after 1e-09 s and was stopped (it can "
                   "loop on one boolean or swept solid); give it longer with max_geometry_s in a config file's "
                   "[ingest] section")]
    assert validate_store(tmp_path / "ds.zarr") == []

