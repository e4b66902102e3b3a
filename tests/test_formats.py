"""Voxel file formats: MagicaVoxel .vox (read with the scene graph, write, round trip) and
Goxel .gox (blocks and procedural layers), on the real files in ../shared/realdata, and
hostile files refused with one line."""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np
import pytest

from archcomplete.errors import InputError
from archcomplete.formats.gox import gox_occupancy, read_gox
from archcomplete.formats.vox import DEFAULT_PALETTE, placed_voxels, read_vox, vox_occupancy, write_vox

REAL = Path(__file__).resolve().parents[2] / "shared" / "realdata"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason="../shared/realdata not present")

# voxel counts as SOURCES.tsv states them, each checked by hand against the file's XYZI/BL16 data
VOX_COUNTS = {"chr_knight.vox": ((20, 21, 20), 398), "maze2D.vox": ((125, 125, 1), 7938),
              "vengi_gox-shape-3-layers.vox": ((19, 19, 8), 1208), "warrenlei_house.vox": ((40, 40, 40), 6289)}


@needs_real
def test_default_palette_is_the_specs_table():
    spec = (REAL / "spec" / "MagicaVoxel-file-format-vox.txt").read_text()
    words = [int(w, 16) for w in re.findall(r"0x[0-9a-f]{8}", spec)]
    assert len(words) == 256
    assert np.array_equal(np.array(words, dtype="<u4").view(np.uint8).reshape(256, 4), DEFAULT_PALETTE)


@needs_real
@pytest.mark.parametrize("name", sorted(VOX_COUNTS))
def test_every_real_vox_file_reads_with_its_voxel_count(name):
    vf = read_vox(REAL / "vox" / name)
    size, count = VOX_COUNTS[name]
    assert vf.version == 150 and len(vf.models) == 1 and vf.models[0].size == size
    occ, _ = vox_occupancy(REAL / "vox" / name)
    assert occ.sum() == count
    nz = np.asarray(occ.nonzero())
    assert occ.shape == tuple(nz.max(axis=1) - nz.min(axis=1) + 1)          # the tight box


@needs_real
def test_scene_graph_file_places_its_model():
    vf = read_vox(REAL / "vox" / "warrenlei_house.vox")      # nTRN/nGRP/nSHP present
    assert len(vf.placements) == 1
    occ, lo = vox_occupancy(REAL / "vox" / "warrenlei_house.vox")
    assert occ.shape[0] == 18 and lo[2] == 0                 # occupied z 0-17, as the source says
    assert (vf.palette[1:] != DEFAULT_PALETTE[1:]).any()     # its own RGBA palette


@needs_real
def test_gox_files():
    blocks, layers = read_gox(REAL / "gox" / "vengi_test.gox")
    assert len(blocks) == 8 and [ly.name for ly in layers] == ["Layer.1"]
    occ, _ = gox_occupancy(REAL / "gox" / "vengi_test.gox")
    assert occ.sum() == 98
    blocks, layers = read_gox(REAL / "gox" / "vengi_chr_knight.gox")
    assert len(layers) == 19 and "K_Leg_Right_u" in [ly.name for ly in layers]     # trailing NULs stripped
    assert sum(int(blocks[b].sum()) for ly in layers for b, *_ in ly.blocks) == 2721


@needs_real
def test_vox_and_gox_twins_read_to_the_same_voxels():
    g, _ = gox_occupancy(REAL / "gox" / "vengi_gox-shape-3-layers.gox")    # three procedural layers
    v, _ = vox_occupancy(REAL / "vox" / "vengi_gox-shape-3-layers.vox")    # Goxel's export of them
    assert g.sum() == 1208 and np.array_equal(g, v)


def test_vox_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    occ = rng.random((7, 20, 33)) < 0.2
    occ[0, 0, 0] = occ[-1, -1, -1] = True                     # keep the tight box
    write_vox(occ, tmp_path / "a.vox")
    back, lo = vox_occupancy(tmp_path / "a.vox")
    assert np.array_equal(back, occ)
    vf = read_vox(tmp_path / "a.vox")
    assert vf.models[0].size == (33, 20, 7) and np.array_equal(vf.palette, DEFAULT_PALETTE)
    with pytest.raises(ValueError, match="spans 1 to 2048 voxels per axis"):
        write_vox(np.ones((2100, 2, 2), bool), tmp_path / "big.vox")


def test_a_grid_wider_than_a_vox_model_is_written_as_tiles_of_one_scene(tmp_path):
    """A .vox model holds at most 256 voxels per axis, so a 512^3 design wider than 24 m was
    refused as .vox. It is now written as tiles of at most 256 a side, each a model the scene
    graph puts in place (as MagicaVoxel shows several models), and reads back voxel for voxel."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.geometry.voxelize import VoxelGrid

    rng = np.random.default_rng(1)
    occ = np.zeros((512, 512, 512), bool)
    occ[0:60, 50:350, 40:460] = rng.random((60, 300, 420)) < 0.3    # 420 x 300 x 60 voxels (39 x 28 m)
    occ[0, 50, 40] = occ[59, 349, 459] = True                        # the tight box
    export_grid(VoxelGrid.design(occ), tmp_path / "wide.vox")
    vf = read_vox(tmp_path / "wide.vox")
    assert sorted(m.size for m in vf.models) == [(210, 150, 60)] * 4    # 2 x 2 tiles, as even as they go
    assert vf.pitch_m == 48 / 512 and len(vf.placements) == 4
    back, _ = vox_occupancy(tmp_path / "wide.vox")
    assert np.array_equal(back, occ[0:60, 50:350, 40:460])
    design = load_voxel_input(tmp_path / "wide.vox", None)
    assert design.resolution == 512 and np.array_equal(design.occ, occ)      # where it stood, too
    tiles = write_vox(np.ones((3, 3, 600), bool), tmp_path / "row.vox")       # 3 tiles of 200, no pitch
    assert [m.size for m in read_vox(tiles).models] == [(200, 3, 3)] * 3
    assert np.array_equal(vox_occupancy(tiles)[0], np.ones((3, 3, 600), bool))


def test_a_design_comes_back_from_its_vox_where_it_stood(tmp_path):
    """Read back, a .vox written here was centred again like any model: a design off the
    cube's centre moved by a few voxels (at 64^3 onto other tokens), and it stood half under
    MagicaVoxel's ground. The models are now placed from the cube's floor centre, and put back
    where they stood; a file from elsewhere is centred as before."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.geometry.voxelize import VoxelGrid

    occ = np.zeros((64, 64, 64), bool)
    occ[0:9, 40:57, 3:20] = True                     # far from the centre, odd extents
    occ[9:12, 40:45, 3:6] = True
    export_grid(VoxelGrid.design(occ), tmp_path / "d.vox")
    assert np.array_equal(load_voxel_input(tmp_path / "d.vox").occ, occ)
    vf = read_vox(tmp_path / "d.vox")
    pts, _ = placed_voxels(vf)
    assert pts[:, 2].min() == 0 and pts[:, 0].min() == 3 - 32 and pts[:, 1].min() == 40 - 32   # on the ground
    write_vox(occ[0:12, 40:57, 3:20], tmp_path / "plain.vox", pitch_m=0.75)        # no placement recorded
    centred = load_voxel_input(tmp_path / "plain.vox").occ
    assert centred.sum() == occ.sum() and np.argwhere(centred)[:, 2].min() == (64 - 17) // 2


def _vox_bytes(chunks: bytes, version=150, main_children=None) -> bytes:
    n = len(chunks) if main_children is None else main_children
    return b"VOX " + struct.pack("<i", version) + b"MAIN" + struct.pack("<ii", 0, n) + chunks


def _chunk(cid: bytes, content: bytes) -> bytes:
    return cid + struct.pack("<ii", len(content), 0) + content


@pytest.mark.parametrize("data,reason", [
    (b"RIFF0000", "no 'VOX ' magic"),
    (_vox_bytes(b"", version=7), "version 7"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2)), main_children=400), "longer than the file"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 100000, 2, 2))), "each axis must be 1-256"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2)) + _chunk(b"XYZI", struct.pack("<i", 9) + bytes(36))),
     "do not fit"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2)) + _chunk(b"XYZI", struct.pack("<i", 1) + bytes([5, 0, 0, 1]))),
     "outside their"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2)) + _chunk(b"XYZI", struct.pack("<i", 1) + bytes(4))
                + _chunk(b"nGRP", struct.pack("<ii", 0, 0) + struct.pack("<ii", 1, 0))), "cycle"),
    (_vox_bytes(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2))[:-4]), "truncated"),
    (_vox_bytes(b""), "no models"),
])
def test_hostile_vox_files_are_refused_with_one_line(tmp_path, data, reason):
    path = tmp_path / "bad.vox"
    path.write_bytes(data)
    with pytest.raises(InputError, match=re.escape(reason)) as exc:
        vox_occupancy(path)
    assert str(exc.value).startswith(str(path)) and "\n" not in str(exc.value)


def test_hostile_gox_files_are_refused(tmp_path):
    bad = tmp_path / "bad.gox"
    bad.write_bytes(b"GOX " + struct.pack("<i", 2) + b"BL16" + struct.pack("<i", 1000) + b"\x89PNG")
    with pytest.raises(InputError, match="runs past the end"):
        gox_occupancy(bad)
    bad.write_bytes(b"GOX " + struct.pack("<i", 2) + b"BL16" + struct.pack("<i", 4) + b"abcd" + bytes(4))
    with pytest.raises(InputError, match="not a 64 x 64 PNG"):
        gox_occupancy(bad)
    layer = struct.pack("<i", 1) + struct.pack("<iiiii", 3, 0, 0, 0, 0) + struct.pack("<i", 0)
    bad.write_bytes(b"GOX " + struct.pack("<i", 2) + b"LAYR" + struct.pack("<i", len(layer)) + layer + bytes(4))
    with pytest.raises(InputError, match="refers to block 3"):
        gox_occupancy(bad)
    bad.write_bytes(b"GOX " + struct.pack("<i", 3))
    with pytest.raises(InputError, match="version 2"):
        gox_occupancy(bad)


def gox_bytes(blocks: list[np.ndarray], placements: list[tuple[int, int, int, int]], name: bytes = b"Layer") -> bytes:
    """A .gox v2 file: ``blocks`` (16, 16, 16) bool [z, y, x] as BL16 PNGs, one layer placing
    them at ``placements`` (block index, x, y, z)."""
    import io

    from PIL import Image

    def chunk(cid: bytes, body: bytes) -> bytes:
        return cid + struct.pack("<i", len(body)) + body + bytes(4)

    out = b"GOX " + struct.pack("<i", 2)
    for b in blocks:
        rgba = np.zeros((4096, 4), np.uint8)
        rgba[b.reshape(-1)] = (200, 100, 50, 255)                 # pixel z*256 + y*16 + x
        png = io.BytesIO()
        Image.fromarray(rgba.reshape(64, 64, 4), "RGBA").save(png, format="PNG")
        out += chunk(b"BL16", png.getvalue())
    layer = struct.pack("<i", len(placements)) + b"".join(struct.pack("<iiiii", *p, 0) for p in placements)
    layer += struct.pack("<i", 4) + b"name" + struct.pack("<i", len(name)) + name + struct.pack("<i", 0)
    return out + chunk(b"LAYR", layer)


def test_gox_blocks_at_negative_unaligned_positions(tmp_path):
    """Goxel saves BL16 blocks at any integer position, e.g. (0, -15, 0): each covers the 16^3
    voxels from its corner, wherever that is."""
    a = np.zeros((16, 16, 16), bool)
    a[0, 0, 0] = a[15, 15, 15] = True
    b = np.zeros((16, 16, 16), bool)
    b[2, 3, 4] = True
    path = tmp_path / "unaligned.gox"
    path.write_bytes(gox_bytes([a, b], [(0, 0, -15, 0), (1, -7, 5, -3)]))
    occ, lo = gox_occupancy(path)
    # voxels (x, y, z): a at (0,-15,0) and (15,0,15); b at (-7+4, 5+3, -3+2) = (-3, 8, -1)
    want = {(0, -15, 0), (15, 0, 15), (-3, 8, -1)}
    got = {tuple(int(v) for v in p[::-1] + lo) for p in np.argwhere(occ)}
    assert got == want and tuple(lo) == (-3, -15, -1)
    path.write_bytes(gox_bytes([a], [(0, 1 << 21, 0, 0)]))
    with pytest.raises(InputError, match="beyond"):
        gox_occupancy(path)


@needs_real
def test_a_vox_model_becomes_a_design_on_the_floor():
    from archcomplete.apps.inputs import load_voxel_input

    said: list[str] = []
    grid = load_voxel_input(REAL / "vox" / "warrenlei_house.vox", say=said.append)
    assert grid.occ.shape == (64, 64, 64) and grid.occ.sum() == 6289 and grid.pitch_m == 0.75
    # MagicaVoxel records no unit: the size the model is read at is said, not assumed in silence
    assert said == ["warrenlei_house.vox: its 29 x 33 x 18 voxels are read as 0.75 m each, 21.75 x 24.75 x 13.5 m "
                    "(the file records no voxel size; archcomplete convert warrenlei_house.vox --resolution N "
                    "--out MODEL.npz reads it at the finer voxels of an N^3 grid)"]
    nz = np.argwhere(grid.occ)
    assert nz[:, 0].min() == 0                                   # resting on the floor
    assert abs((nz[:, 2].min() + nz[:, 2].max()) / 2 - 31.5) <= 1  # centred in x
    with pytest.raises(InputError, match=r"maze2D.vox: a 125 x 125 x 1 model does not fit the 64\^3 design space "
                                         r"\(64 voxels of 0.75 m a side\); drawn at finer voxels, it reads with "
                                         r"archcomplete convert maze2D.vox --resolution N"):
        load_voxel_input(REAL / "vox" / "maze2D.vox")            # 125 x 125 voxels
    assert load_voxel_input(REAL / "vox" / "maze2D.vox", resolution=128).occ.sum() == 7938


def test_exported_meshes_reload_with_the_expected_faces(tmp_path):
    import trimesh

    from archcomplete.apps.export import export_grid
    from archcomplete.geometry.voxelize import VoxelGrid

    occ = np.zeros((64, 64, 64), bool)
    occ[0, 10, 10:12] = True                       # two voxels side by side: 10 squares = 20 triangles
    occ[5, 40, 40] = True                          # one more voxel: 12 triangles
    grid = VoxelGrid(occ, np.array([1.0, 2.0, 3.0]), 0.75)
    for suffix in (".glb", ".obj", ".ply"):
        export_grid(grid, tmp_path / f"m{suffix}")
        mesh = trimesh.load(tmp_path / f"m{suffix}", force="mesh")
        assert len(mesh.faces) == 32, suffix
        assert mesh.volume == pytest.approx(3 * 0.75 ** 3)   # outward normals, closed
        if suffix in (".glb", ".obj"):   # Y up, as glTF is and OBJ is taken: x, z, -y
            assert np.allclose(mesh.bounds[0], [1 + 10 * 0.75, 3.0, -(2 + 41 * 0.75)])
        else:
            assert np.allclose(mesh.bounds[0], [1 + 10 * 0.75, 2 + 10 * 0.75, 3.0])
    export_grid(grid, tmp_path / "s.glb", smooth=True)
    smooth = trimesh.load(tmp_path / "s.glb", force="mesh")
    assert smooth.is_watertight and 0 < smooth.volume < 3 * 0.75 ** 3   # marching cubes cuts the corners
    export_grid(grid, tmp_path / "g.vox")
    back, _ = vox_occupancy(tmp_path / "g.vox")
    assert back.sum() == 3 and back.shape == (6, 31, 31)
    with pytest.raises(ValueError, match="must end in"):
        export_grid(grid, tmp_path / "g.stl")
    assert not list(tmp_path.glob("*.tmp"))


def test_an_exported_mesh_reads_back_upright_and_in_place(tmp_path):
    """A design written as .glb or .obj (Y up, as glTF viewers, Blender and three.js read
    them) or .ply (Z up, as Blender and MeshLab keep it), the last two saying which in a
    header comment, and read back as a house file is the same design: the glb, and later the
    obj, were written Z up, so Blender showed them on their side."""
    from archcomplete.apps.export import MESH_HEADERS, export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.geometry.voxelize import VoxelGrid

    occ = np.zeros((64, 64, 64), bool)
    occ[0:4, 29:35, 27:37] = True          # a 10 x 6 x 4 block, centred as a design is
    occ[4:10, 29:31, 27:29] = True         # and a tower at one corner: no turn or mirror maps it to itself
    grid = VoxelGrid.design(occ)
    for suffix in (".glb", ".obj", ".ply"):
        export_grid(grid, tmp_path / f"d{suffix}")
        back = load_voxel_input(tmp_path / f"d{suffix}", 64).occ
        assert np.array_equal(back, occ), suffix
    assert "written by archcomplete: metres, Y up" in (tmp_path / "d.obj").read_text().splitlines()[0]
    assert f"comment {MESH_HEADERS['ply']}".encode() in (tmp_path / "d.ply").read_bytes()[:200]
    import trimesh
    from trimesh.exchange.obj import export_obj

    from archcomplete.voxels.surface import voxel_mesh

    obj = trimesh.load(tmp_path / "d.obj", force="mesh", process=False)
    assert np.allclose(obj.extents, [10 * 0.75, 10 * 0.75, 6 * 0.75])     # x, height on y, depth on -z: Y up
    # an OBJ written before this (Z up, its header saying so) still reads upright
    (tmp_path / "old.obj").write_text(export_obj(voxel_mesh(occ, grid.pitch_m, grid.origin_m),
                                                 header="written by archcomplete: metres, Z up"))
    assert np.array_equal(load_voxel_input(tmp_path / "old.obj", 64).occ, occ)


def test_an_exported_mesh_records_its_grid_and_reads_back_on_it(tmp_path):
    """Read back, an exported mesh was centred again like any house: a design off its grid's
    centre, or of another parity, moved, and half a voxel made its faces touch the cells on
    both sides (a 256^3 design came back at IoU 0.88). The mesh now records its grid."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.geometry.ingest import IngestConfig, load_house
    from archcomplete.geometry.voxelize import VoxelGrid

    occ = np.zeros((128, 128, 128), bool)
    occ[0:7, 10:23, 81:100] = True                     # odd extents, far from the centre
    occ[7:20, 10:13, 81:84] = True
    grid = VoxelGrid(occ, np.array([3.0, -1.5, 0.0]), 0.375)
    # a glb holds float32: at an origin float32 cannot hold (a detail of a centred design) the
    # faces moved off their grid planes by more than the snap, and touched the cells beside them
    fine = np.zeros((512, 512, 512), bool)
    fine[0:9, 400:437, 13:50] = True
    fine[9:30, 400:410, 13:20] = True
    detailed = VoxelGrid(fine, np.array([-19.875, -16.8499999, -0.05]), 48 / 512)
    for suffix in (".glb", ".obj", ".ply"):
        export_grid(detailed, tmp_path / f"f{suffix}")
        back = load_voxel_input(tmp_path / f"f{suffix}", 512)
        assert np.array_equal(back.occ, fine) and np.allclose(back.origin_m, detailed.origin_m), suffix
        export_grid(grid, tmp_path / f"d{suffix}")
        back = load_voxel_input(tmp_path / f"d{suffix}", 128)
        assert np.array_equal(back.occ, occ) and np.allclose(back.origin_m, grid.origin_m), suffix
        coarse = load_voxel_input(tmp_path / f"d{suffix}", 64)          # another resolution: the same cube
        assert np.allclose(coarse.origin_m, grid.origin_m) and coarse.pitch_m == 0.75, suffix
        recorded = load_voxel_input(tmp_path / f"d{suffix}", None)     # none asked (convert, preview, cleanup)
        assert np.array_equal(recorded.occ, occ) and recorded.pitch_m == 0.375, suffix   # its own grid, as a .vox
    assert "design grid 128^3 at 0.375 m, origin 3.0 -1.5 0.0 m" in (tmp_path / "d.obj").read_text().splitlines()[0]
    house = load_house(tmp_path / "d.obj", IngestConfig(up="z"))           # read otherwise than written (Y up)
    assert house.design_frame is None and any("ignored the design grid" in n for n in house.notes)
    text = (tmp_path / "d.obj").read_text().replace("written by archcomplete", "written by a user", 1)
    (tmp_path / "edited.obj").write_text(text)                                 # not our header: no frame
    assert load_house(tmp_path / "edited.obj").design_frame is None
    assert load_voxel_input(tmp_path / "edited.obj", None).resolution == 64      # no record: the default grid
    from typer.testing import CliRunner

    from archcomplete.cli import app

    res = CliRunner().invoke(app, ["convert", str(tmp_path / "d.ply"), "--out", str(tmp_path / "d.npz")])
    assert res.exit_code == 0 and "d.ply -> " in res.output and ": 128^3 at 0.375 m, 1846 mass voxels" in res.output


@needs_real
def test_voxel_mesh_shares_vertices_as_a_row_unique_would_and_is_watertight():
    """The integer-key vertex sharing of ``voxel_mesh`` gives exactly the vertices (same order)
    and faces of ``np.unique(rows, axis=0)``, for mass touching every face of the grid; a
    solid's mesh is watertight."""
    from archcomplete.voxels.surface import _PLANE, exposed_faces, voxel_mesh

    occ = np.random.default_rng(3).random((7, 5, 9)) < 0.5
    occ[0], occ[-1], occ[:, :, 0] = True, True, True          # corners on all sides of the cube
    corners, axes, signs = exposed_faces(occ)
    quads = np.empty((len(corners), 4, 3))
    for axis in range(3):
        du, dv = np.eye(3)[_PLANE[axis][0]], np.eye(3)[_PLANE[axis][1]]
        c = corners[axes == axis]
        quads[axes == axis] = np.stack([c, c + du, c + du + dv, c + dv], axis=1)
    quads[signs > 0] = quads[signs > 0][:, ::-1]
    tris = np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]])
    verts, inverse = np.unique(tris.reshape(-1, 3), axis=0, return_inverse=True)
    mesh = voxel_mesh(occ, pitch_m=0.5, origin_m=(1.0, 2.0, 3.0))
    assert np.array_equal(mesh.vertices, verts[:, ::-1] * 0.5 + [1.0, 2.0, 3.0])
    assert np.array_equal(mesh.faces, inverse.reshape(-1, 3))
    assert mesh.volume == pytest.approx(occ.sum() * 0.5 ** 3)      # outward: the signed volume is the mass
    solid = np.zeros((5, 6, 7), bool)
    solid[:, 1:4, 2:] = True
    assert voxel_mesh(solid).is_watertight                        # (random voxels meet along bare edges)
    assert len(voxel_mesh(np.zeros((3, 3, 3), bool)).faces) == 0


def test_convert_command_round_trips_through_vox(tmp_path):
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.voxels.npz import load_grid

    runner = CliRunner()
    src = REAL / "vox" / "maze2D.vox"
    res = runner.invoke(app, ["convert", str(src), "--out", str(tmp_path / "m.npz")])
    assert res.exit_code == 0, res.output
    grid = load_grid(tmp_path / "m.npz")
    assert grid.resolution == 128 and grid.occ.sum() == 7938           # native resolution kept
    assert "maze2D.vox: its 125 x 125 x 1 voxels are read as 0.375 m each, 46.875 x 46.875 x 0.375 m" in res.stderr
    assert runner.invoke(app, ["convert", str(tmp_path / "m.npz"), "--out", str(tmp_path / "m.vox")]).exit_code == 0
    back, _ = vox_occupancy(tmp_path / "m.vox")
    orig, _ = vox_occupancy(src)
    assert np.array_equal(back, orig)
    for name in ("missing.vox", "missing.gox", "missing.binvox", "missing.npz", "missing.obj"):   # one wording
        res = runner.invoke(app, ["convert", str(tmp_path / name), "--out", str(tmp_path / "x.npz")])
        assert res.exit_code == 1 and res.stderr.strip() == f"error: {tmp_path / name}: no such file", res.output
    assert not (tmp_path / "x.npz").exists()


def test_a_vox_keeps_the_scale_of_the_grid_it_was_written_from(tmp_path):
    """MagicaVoxel has no unit: a 512^3 detail of a small house (under 256 voxels a side) came
    back from its .vox as a 256^3 grid, every voxel twice its size. The file now records its
    voxel size; files from elsewhere have none and keep the smallest-grid rule."""
    from archcomplete.apps.export import export_grid
    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.formats.vox import PITCH_KEY
    from archcomplete.geometry.voxelize import VoxelGrid

    occ = np.zeros((512, 512, 512), bool)
    occ[0:40, 100:300, 150:250] = True
    occ[40:60, 100:120, 150:160] = True                  # not symmetric: the orientation is checked too
    export_grid(VoxelGrid.design(occ), tmp_path / "fine.vox")
    vf = read_vox(tmp_path / "fine.vox")
    assert vf.pitch_m == 48 / 512 and len(vf.models) == 1 and vf.models[0].size == (100, 200, 60)
    said: list[str] = []
    back = load_voxel_input(tmp_path / "fine.vox", None, say=said.append)
    assert said == []                                    # its voxel size is recorded: nothing to say
    assert back.resolution == 512 and back.pitch_m == 48 / 512 and back.occ.sum() == occ.sum()
    nz = np.argwhere(back.occ)
    lo = nz.min(axis=0)
    assert np.array_equal(back.occ[lo[0]:lo[0] + 60, lo[1]:lo[1] + 200, lo[2]:lo[2] + 100], occ[:60, 100:300, 150:250])
    with pytest.raises(InputError, match=r"fine.vox: its voxels are 0.09375 m \(written from a 512\^3 grid\); "
                                         r"this takes a 64\^3 grid of 0.75 m voxels"):
        load_voxel_input(tmp_path / "fine.vox", 64)
    assert read_vox(REAL / "vox" / "maze2D.vox").pitch_m is None      # MagicaVoxel's own files record none
    with_nan = (tmp_path / "fine.vox").read_bytes().replace(repr(48 / 512).encode(), b"nan    ")
    (tmp_path / "nan.vox").write_bytes(with_nan)
    assert read_vox(tmp_path / "nan.vox").pitch_m is None and PITCH_KEY.encode() in with_nan   # a bad hint is none
    assert load_voxel_input(tmp_path / "nan.vox", None, say=said.append).resolution == 256   # smallest that holds it
    assert said == ["nan.vox: its 100 x 200 x 60 voxels are read as 0.1875 m each, 18.75 x 37.5 x 11.25 m (the file "
                    "records no voxel size; archcomplete convert nan.vox --resolution N --out MODEL.npz reads it at "
                    "the finer voxels of an N^3 grid)"]


def _binvox(path, occ_xyz: np.ndarray, runs_extra: bytes = b"") -> None:
    dx, dy, dz = occ_xyz.shape
    flat = occ_xyz.transpose(0, 2, 1).reshape(-1)             # x slowest, then z, then y
    out, i = bytearray(), 0
    while i < len(flat):
        j = i
        while j < len(flat) and flat[j] == flat[i] and j - i < 255:
            j += 1
        out += bytes([int(flat[i]), j - i])
        i = j
    path.write_bytes(f"#binvox 1\ndim {dx} {dy} {dz}\ntranslate 0 0 0\nscale 1\ndata\n".encode() + bytes(out) + runs_extra)


def test_binvox_reads_with_its_axis_order(tmp_path):
    from archcomplete.formats.binvox import read_binvox

    xyz = np.zeros((4, 5, 6), bool)
    xyz[1, 2, 3] = xyz[3, 0, 5] = True
    xyz[:, 4, 0] = True
    _binvox(tmp_path / "a.binvox", xyz)
    zyx = read_binvox(tmp_path / "a.binvox")
    assert zyx.shape == (6, 5, 4) and np.array_equal(zyx, xyz.transpose(2, 1, 0))
    _binvox(tmp_path / "b.binvox", xyz, runs_extra=bytes([1, 9]))
    with pytest.raises(InputError, match="the runs cover"):
        read_binvox(tmp_path / "b.binvox")
    (tmp_path / "c.binvox").write_bytes(b"#binvox 1\ndim 0 4 4\ndata\n")
    with pytest.raises(InputError, match="dimensions"):
        read_binvox(tmp_path / "c.binvox")
    from archcomplete.apps.inputs import load_voxel_input

    said: list[str] = []
    assert load_voxel_input(tmp_path / "a.binvox", 512, say=said.append).occ.sum() == 6
    # its scale is no unit (stop 41): the size it is read at is said; no grid is finer than 512^3
    assert said == ["a.binvox: its 4 x 5 x 6 voxels are read as 0.09375 m each, 0.375 x 0.46875 x 0.5625 m "
                    "(the file records no voxel size)"]


# -- token files ------------------------------------------------------------------------
def _npy(path: Path, array) -> Path:
    np.save(path, array)
    return path


def _sparse_10gb_npy(d: Path) -> Path:
    """A sparse 10 GB int16 .npy: read whole, it took 53 s and 10 GB of memory to be refused."""
    from numpy.lib import format as npy

    path = d / "huge.npy"
    with open(path, "wb") as f:
        npy.write_array_header_1_0(f, {"descr": "<i2", "fortran_order": False, "shape": (5_000_000_000,)})
        f.truncate(f.tell() + 10_000_000_000)
    return path


@pytest.mark.parametrize("make, said", [
    (lambda d: d / "missing.npy", "no such file"),
    (lambda d: (d / "text.npy").write_text("hi") and d / "text.npy", r"not a \.npy file \(no NumPy header\)"),
    (lambda d: (np.savez(d / "grid.npz", occ=np.zeros((4, 4, 4), bool)), d / "grid.npz")[1],
     "an npz archive, not a token file"),
    (lambda d: _npy(d / "pickled.npy", np.array([{"a": 1}], dtype=object)), "holds object values; token ids are"),
    (lambda d: (d / "cut.npy").write_bytes(b"\x93NUMPY\x01\x00\x40\x00{'descr'") and d / "cut.npy",
     r"not a readable \.npy header \(ValueError"),
    (_sparse_10gb_npy, r"expected 512 ids, got shape \(5000000000,\)"),      # its header alone is read
    (lambda d: _npy(d / "float.npy", np.zeros(512, np.float32)), "holds float32 values; token ids are integers"),
    (lambda d: _npy(d / "short.npy", np.zeros(511, np.int16)), r"expected 512 ids, got shape \(511,\)"),
    (lambda d: _npy(d / "range.npy", np.full(512, 512, np.int16)), r"ids range 512\.\.512; the codebook holds 0\.\.511"),
])
def test_a_bad_token_file_is_one_line_naming_it(tmp_path, make, said):
    """decode once said "pickled (object) data" of a text file and raised AttributeError on an npz."""
    from archcomplete.formats.tokens import read_tokens, write_tokens

    path = make(tmp_path)
    with pytest.raises(InputError, match=rf"^{re.escape(str(path))}: {said}"):
        read_tokens(path, 512)
    ids = np.arange(512) % 512
    assert np.array_equal(read_tokens(write_tokens(tmp_path / "ok", ids), 512), ids)   # and a good one reads back


def _vox_dict(d: dict[str, str]) -> bytes:
    items = [struct.pack("<i", len(x)) + x.encode() for kv in d.items() for x in kv]
    return struct.pack("<i", len(d)) + b"".join(items)


def _scene_of_cubes(hidden_nodes: tuple[int, ...], hidden_layer: bool) -> bytes:
    """Three 2^3 cubes at x = 0, 10, 20, a transform each (those of ``hidden_nodes`` hidden),
    the third on layer 1 (hidden with ``hidden_layer``), as MagicaVoxel marks them."""
    cube = np.array([[x, y, z, 1] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.uint8)
    body = b"".join(_chunk(b"SIZE", struct.pack("<iii", 2, 2, 2)) + _chunk(b"XYZI", struct.pack("<i", 8) + cube.tobytes())
                    for _ in range(3))
    body += _chunk(b"nTRN", struct.pack("<i", 0) + _vox_dict({}) + struct.pack("<iiii", 1, -1, -1, 1) + _vox_dict({}))
    body += _chunk(b"nGRP", struct.pack("<i", 1) + _vox_dict({}) + struct.pack("<iiii", 3, 2, 4, 6))
    for k in range(3):
        attrs = {"_hidden": "1"} if k in hidden_nodes else {}
        body += _chunk(b"nTRN", struct.pack("<i", 2 + 2 * k) + _vox_dict(attrs)
                       + struct.pack("<iiii", 3 + 2 * k, -1, 1 if k == 2 else 0, 1) + _vox_dict({"_t": f"{10 * k} 0 0"}))
        body += _chunk(b"nSHP", struct.pack("<i", 3 + 2 * k) + _vox_dict({}) + struct.pack("<ii", 1, k) + _vox_dict({}))
    for lid in (0, 1):
        attrs = {"_hidden": "1"} if (lid == 1 and hidden_layer) else {}
        body += _chunk(b"LAYR", struct.pack("<i", lid) + _vox_dict(attrs) + struct.pack("<i", -1))
    return _vox_bytes(body)


def test_a_hidden_model_or_layer_is_left_out_as_the_editors_leave_it(tmp_path):
    """A designer hides a reference or a sketch in the editor; Goxel's own export leaves a
    hidden layer out (the knight with one layer hidden: 1312 voxels, against 1316 shown
    whole), and MagicaVoxel marks hidden objects and layers with _hidden. The readers
    unioned everything. They now leave out what is hidden, and name a file with nothing shown."""
    (tmp_path / "all.vox").write_bytes(_scene_of_cubes((), False))
    (tmp_path / "some.vox").write_bytes(_scene_of_cubes((1,), True))
    assert vox_occupancy(tmp_path / "all.vox")[0].shape == (2, 2, 22) and vox_occupancy(tmp_path / "all.vox")[0].sum() == 24
    occ, corner = vox_occupancy(tmp_path / "some.vox")
    assert occ.sum() == 8 and tuple(corner) == (-1, -1, -1)          # the first cube alone
    assert read_vox(tmp_path / "some.vox").hidden == 2
    (tmp_path / "none.vox").write_bytes(_scene_of_cubes((0, 1), True))
    with pytest.raises(InputError, match=r"none.vox: every model \(3\) is hidden; show the ones"):
        vox_occupancy(tmp_path / "none.vox")
    if not REAL.is_dir():
        return
    knight = bytearray((REAL / "gox" / "vengi_chr_knight.gox").read_bytes())
    visible = b"\x07\x00\x00\x00visible\x01\x00\x00\x00"
    at = [m.end() for m in re.finditer(re.escape(visible), knight)]
    assert len(at) == 19 and gox_occupancy(REAL / "gox" / "vengi_chr_knight.gox")[0].sum() == 1316
    knight[at[0]] = 0
    (tmp_path / "knight.gox").write_bytes(knight)
    assert gox_occupancy(tmp_path / "knight.gox")[0].sum() == 1312     # as Goxel 0.11 exports it
    for i in at:
        knight[i] = 0
    (tmp_path / "hidden.gox").write_bytes(knight)
    with pytest.raises(InputError, match=r"hidden.gox: every layer \(19\) is hidden"):
        gox_occupancy(tmp_path / "hidden.gox")
