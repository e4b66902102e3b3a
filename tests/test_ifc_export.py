"""IFC export of designs: the mass split into slabs, walls and proxies on storeys, written as
IFC4 that re-opens cleanly, labels back as slabs and walls, and voxelises back to the design;
and the merged-face surface it uses, watertight and exact."""

from __future__ import annotations

import json
from collections import Counter

import ifcopenshell
import ifcopenshell.util.element
import ifcopenshell.validate
import numpy as np
import pytest
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.formats.ifc_elements import split_elements, storeys
from archcomplete.formats.ifc_export import write_ifc
from archcomplete.geometry.ingest import load_house
from archcomplete.geometry.part import Part, edges_balanced
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import VoxelGrid, voxelize_parts
from archcomplete.voxels.merged_mesh import merged_voxel_mesh
from archcomplete.voxels.npz import load_grid, save_grid

runner = CliRunner()
ORIGIN = np.array([-23.7, 101.3, -1.05])     # as a store row modelled in its source's frame


def two_storey_house() -> np.ndarray:
    """At 128^3 (0.375 m): three slabs (z 0, 8, 16), one-voxel walls round a 20 x 16 footprint
    on both storeys, a window in the south wall, and a 4^3 block (a chimney) on the roof."""
    occ = np.zeros((128,) * 3, bool)
    x0, x1, y0, y1 = 40, 60, 40, 56
    for z in (0, 8, 16):
        occ[z, y0:y1, x0:x1] = True
    for z0, z1 in ((1, 8), (9, 16)):
        occ[z0:z1, y0, x0:x1] = occ[z0:z1, y1 - 1, x0:x1] = True
        occ[z0:z1, y0:y1, x0] = occ[z0:z1, y0:y1, x1 - 1] = True
    occ[3:6, y0, 45:48] = False                               # the window
    occ[17:21, 44:48, 50:54] = True                           # the chimney
    return occ


def test_the_split_finds_the_slabs_walls_proxy_and_storeys():
    occ = two_storey_house()
    elements = split_elements(occ, 0.375)
    kinds = Counter(e.kind for e in elements)
    assert kinds == {"slab": 3, "wall": 8, "proxy": 1}
    assert sum(e.voxels for e in elements) == occ.sum()
    tiled = np.zeros_like(occ)
    for e in elements:                                         # the boxes tile the mass exactly once
        for z0, y0, x0, z1, y1, x1 in e.boxes:
            assert not tiled[z0:z1, y0:y1, x0:x1].any()
            tiled[z0:z1, y0:y1, x0:x1] = True
    assert np.array_equal(tiled, occ)
    slabs = [e for e in elements if e.kind == "slab"]
    assert [int(e.lo[0]) for e in slabs] == [0, 8, 16] and all(e.is_box and e.voxels == 320 for e in slabs)
    walls = [e for e in elements if e.kind == "wall"]
    assert Counter(e.axis for e in walls) == {"x": 4, "y": 4}
    assert sum(not e.is_box for e in walls) == 1               # only the wall with the window is not one box
    assert [s.elevation_m for s in storeys(elements, 0.375)] == [0.0, 3.0, 6.0]


def test_noise_joins_its_neighbours_instead_of_becoming_elements():
    occ = two_storey_house()
    rng = np.random.default_rng(0)
    specks = np.argwhere(occ[8:9])                             # bumps on the first floor's slab
    bumps = specks[rng.choice(len(specks), 40, replace=False)]
    occ[9, bumps[:, 1], bumps[:, 2]] = True
    kinds = Counter(e.kind for e in split_elements(occ, 0.375))
    assert kinds == {"slab": 3, "wall": 8, "proxy": 1}


def test_specks_join_what_they_touch_and_a_speck_cloud_is_one_proxy():
    occ = np.zeros((128,) * 3, bool)
    occ[0, 40:60, 40:60] = True                                # a slab
    occ[1, 41:59:3, 60] = True                                 # specks touching its edge along an edge only
    kinds = {e.kind: e.voxels for e in split_elements(occ, 0.375)}
    assert kinds == {"slab": 400 + 6}
    cloud = np.zeros((128,) * 3, bool)
    cloud[20:60:2, 20:60:2, 20:60:2] = True                    # 8000 specks, none touching another
    elements = split_elements(cloud, 0.375)
    assert [(e.kind, e.voxels) for e in elements] == [("proxy", 8000)]


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    folder = tmp_path_factory.mktemp("ifc")
    grid = VoxelGrid(two_storey_house(), ORIGIN.copy(), 0.375)
    save_grid(grid, folder / "design.npz")
    res = runner.invoke(app, ["convert", str(folder / "design.npz"), "--out", str(folder / "design.ifc")])
    assert res.exit_code == 0, res.output
    return folder, grid, res.stdout


def test_convert_writes_ifc4_that_validates_with_storeys_units_and_provenance(written):
    folder, grid, stdout = written
    assert "12 elements (1 IfcBuildingElementProxy, 3 IfcSlab, 8 IfcWall;" in stdout and "on 3 storeys" in stdout
    model = ifcopenshell.open(str(folder / "design.ifc"))
    assert model.schema == "IFC4"
    log = ifcopenshell.validate.json_logger()
    ifcopenshell.validate.validate(model, log)
    assert log.statements == []
    assert [(s.Name, s.Elevation) for s in model.by_type("IfcBuildingStorey")] == \
        [("Level 0", 0.0), ("Level 1", 3.0), ("Level 2", 6.0)]
    units = {u.UnitType: (u.Prefix, u.Name) for u in model.by_type("IfcSIUnit")}
    assert units["LENGTHUNIT"] == (None, "METRE")
    site = model.by_type("IfcSite")[0]
    assert list(site.ObjectPlacement.RelativePlacement.Location.Coordinates) == list(ORIGIN)
    pset = ifcopenshell.util.element.get_psets(model.by_type("IfcBuilding")[0])["ArchComplete_Design"]
    assert pset["VoxelSize_m"] == 0.375 and pset["Resolution"] == 128 and pset["MassVoxels"] == int(grid.occ.sum())
    assert (pset["OriginX_m"], pset["OriginY_m"], pset["OriginZ_m"]) == tuple(ORIGIN)
    assert pset["Source"].endswith("design.npz")
    by_storey = Counter((ifcopenshell.util.element.get_container(e).Name, e.is_a())
                        for e in model.by_type("IfcBuildingElement"))
    assert by_storey == {("Level 0", "IfcWall"): 4, ("Level 1", "IfcWall"): 4, ("Level 0", "IfcSlab"): 1,
                         ("Level 1", "IfcSlab"): 1, ("Level 2", "IfcSlab"): 1,
                         ("Level 2", "IfcBuildingElementProxy"): 1}
    wall = next(e for e in model.by_type("IfcWall") if ifcopenshell.util.element.get_psets(e))
    assert ifcopenshell.util.element.get_psets(wall)["ArchComplete_Design"]["Resolution"] == 128
    items = Counter(r.Items[0].is_a() for e in model.by_type("IfcBuildingElement")
                    for r in e.Representation.Representations)
    assert items == {"IfcExtrudedAreaSolid": 11, "IfcTriangulatedFaceSet": 1}


def test_the_default_geometry_iterator_reads_every_element_without_a_warning(written):
    import ifcopenshell.geom

    folder, _, _ = written
    model = ifcopenshell.open(str(folder / "design.ifc"))
    settings = ifcopenshell.geom.settings()
    settings.set(settings.USE_WORLD_COORDS, True)
    ifcopenshell.get_log()                                     # drop what earlier calls logged
    iterator = ifcopenshell.geom.iterator(settings, model, 1)  # OpenCASCADE, as BIM tools built on it read it
    names = []
    assert iterator.initialize()
    while True:
        names.append(model.by_id(iterator.get().id).Name)
        if not iterator.next():
            break
    assert len(names) == 12
    log = ifcopenshell.get_log()
    assert "[error]" not in log and "[warning]" not in log, log


def test_the_file_reopens_labels_back_and_voxelises_to_the_design(written):
    folder, grid, _ = written
    house = load_house(folder / "design.ifc")                 # ifcopenshell's geometry iterator
    assert Counter(p.label for p in house.parts) == {"wall": 8, "slab": 3, "other": 1}
    assert all(p.closed for p in house.parts)                  # every element watertight
    res = runner.invoke(app, ["parts", str(folder / "design.ifc"), "--json"])
    assert res.exit_code == 0, res.output
    assert Counter(r["label"] for r in json.loads(res.stdout)) == {"wall": 8, "slab": 3, "other": 1}
    res = runner.invoke(app, ["voxelize", str(folder / "design.ifc"), "--resolution", "128",
                              "--out", str(folder / "back.npz")])
    assert res.exit_code == 0 and "on the design grid the file records" in res.stdout, res.output
    back = load_grid(folder / "back.npz")
    iou = (back.occ & grid.occ).sum() / (back.occ | grid.occ).sum()
    assert iou == 1.0 and np.array_equal(back.origin_m, grid.origin_m)


def test_a_procedural_house_at_512_round_trips_exactly(tmp_path):
    parts, _ = generate_house(0, 2)
    grid = voxelize_parts(parts, 512)
    summary = write_ifc(grid, tmp_path / "h.ifc", {"Application": "test"})
    assert summary.elements["IfcSlab"] >= 3 and summary.elements["IfcWall"] >= 10 and len(summary.storeys) >= 3
    house = load_house(tmp_path / "h.ifc")
    assert house.design_frame.resolution == 512 and all(p.closed for p in house.parts)
    from archcomplete.geometry.voxelize import voxelize_house

    back = voxelize_house(house, 512)
    assert np.array_equal(back.occ, grid.occ)


def test_an_ifc_without_the_design_grid_is_recentred_as_before(realdata):
    from archcomplete.geometry.voxelize import voxelize_house

    house = load_house(realdata / "ifc" / "IfcOpenHouse.ifc")
    assert house.design_frame is None
    assert np.array_equal(voxelize_house(house, 64).occ, voxelize_parts(house.parts, 64).occ)


def test_an_empty_design_is_refused_in_one_line(tmp_path):
    save_grid(VoxelGrid(np.zeros((64,) * 3, bool), np.zeros(3), 0.75), tmp_path / "empty.npz")
    res = runner.invoke(app, ["convert", str(tmp_path / "empty.npz"), "--out", str(tmp_path / "e.ifc")])
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(lines) == 1, res.output     # the input's fault: it is named
    assert lines[0].startswith(f"error: {tmp_path / 'empty.npz'}: has no mass voxels: there is nothing to write as .ifc")
    assert not list(tmp_path.glob("e.ifc*"))


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_merged_surface_is_watertight_exact_and_voxelises_back(seed):
    rng = np.random.default_rng(seed)
    occ = rng.random((12, 10, 14)) < 0.45
    occ[2:9, 3:8, 1:12] |= rng.random((7, 5, 11)) < 0.9           # a block with holes: big merged faces
    verts, faces = merged_voxel_mesh(occ)
    assert edges_balanced(faces)
    tri = verts[faces]
    volume = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6
    assert volume == occ.sum()                                     # outward, closed, exact
    assert np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1).min() > 0
    assert np.array_equal(verts * 2, np.rint(verts * 2))           # on the grid (centres at half voxels)
    import trimesh

    part = Part(trimesh.Trimesh(verts, faces, process=False), "wall", "mesh")
    grid = np.zeros((64,) * 3, bool)
    grid[:12, :10, :14] = occ
    back = voxelize_parts([part], 64, origin_m=[0, 0, 0], design_space_m=64.0)
    assert np.array_equal(back.occ, grid)


def test_merging_leaves_a_fraction_of_the_voxel_faces():
    from archcomplete.voxels.surface import voxel_mesh

    occ = two_storey_house()
    faces = merged_voxel_mesh(occ)[1]
    assert edges_balanced(faces) and len(faces) * 10 < len(voxel_mesh(occ).faces)


def test_a_box_is_twelve_triangles():
    occ = np.zeros((5, 6, 7), bool)
    occ[1:4, 2:5, 1:6] = True
    verts, faces = merged_voxel_mesh(occ)
    assert len(faces) == 12 and len(verts) == 8
    assert verts.min(axis=0).tolist() == [1, 2, 1] and verts.max(axis=0).tolist() == [6, 5, 4]   # x, y, z
