"""Ingest: labels, units, up axes, repair, and the real files in ../shared/realdata."""

from __future__ import annotations

import struct
import sys
from collections import Counter

import numpy as np
import pytest
import trimesh
from conftest import box

from archcomplete.errors import InputError, OptionError
from archcomplete.geometry.ingest import IngestConfig, load_house, load_parts
from archcomplete.geometry.labels import Labeller, LabelRule
from archcomplete.geometry.part import edges_balanced


def _extent(parts, labels=None):
    ps = [p for p in parts if labels is None or p.label in labels]
    lo = np.min([p.mesh.bounds[0] for p in ps], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in ps], axis=0)
    return hi - lo


@pytest.mark.parametrize("name,label", [
    ("House02Door", "door"), ("Door_NONE", "door"), ("Haustür", "door"), ("porte_entree", "door"),
    ("Window", "window"), ("Fenster-3", "window"), ("Grass", "ground"), ("Terrain", "ground"),
    ("Site", "ground"), ("GroundFloor_Wall", "wall"), ("Außenwand", "wall"), ("House02Slabs", "slab"),
    ("Roof", "roof"), ("Dach-1", "roof"), ("Treppe", "stair"), ("Sparren-12", "beam"),
    ("Geländer", "railing"), ("Sofa", "furniture"), ("Outdoor lamp", "other"), ("Bark", "other"),
])
def test_default_name_rules(name, label):
    assert Labeller().from_names([name]) == label


@pytest.mark.parametrize("name,label", [
    # an element word beats a room word, whichever comes first
    ("Living_Room_Floor", "slab"), ("Bedroom Wall", "wall"), ("Storage Room Slab", "slab"), ("Room_Door", "door"),
    ("Wohnzimmer_Boden", "slab"), ("Schlafzimmer-Wand", "wall"), ("Raum_Decke", "slab"),
    ("Kinderzimmer_Fenster", "window"), ("Salon_Sol", "slab"), ("Chambre_Mur", "wall"),
    ("Salle de bain plancher", "slab"), ("Séjour porte", "door"), ("Habitación_Suelo", "slab"),
    ("Dormitorio_Pared", "wall"), ("Sala_Losa", "slab"), ("Salón ventana", "window"),
    # a room word alone is a space
    ("Living Room", "space"), ("Bedroom", "space"), ("Wohnzimmer", "space"), ("Pièce", "space"),
    ("Chambre", "space"), ("Dormitorio", "space"), ("Cuarto", "space"), ("Zone 3", "space"),
    # and not a word that merely contains one
    ("Solar_Panel", "other"), ("Mushroom", "other"),
])
def test_an_element_word_beats_a_room_word(name, label):
    assert Labeller().from_names([name]) == label


def test_a_room_named_floor_of_a_gltf_is_kept(tmp_path):
    """A glTF apartment whose floor slab is named for its room keeps the slab."""
    from archcomplete.geometry.voxelize import select_parts

    scene = trimesh.Scene()
    scene.add_geometry(box(0, 0, 0, 8, 0.3, 6), node_name="Living_Room_Floor")
    scene.add_geometry(box(0, 0.3, 0, 0.3, 3, 6), node_name="Living_Room_Wall")
    scene.add_geometry(box(0.3, 0.3, 0.3, 7.7, 3, 5.7), node_name="Living Room")     # the room's volume
    path = tmp_path / "flat.glb"
    path.write_bytes(scene.export(file_type="glb"))
    parts = load_parts(path)
    kept, dropped = select_parts(parts)
    assert sorted(p.name for p in kept) == ["Living_Room_Floor", "Living_Room_Wall"]
    assert [p.label for p in dropped] == ["space"]


def test_a_files_own_name_labels_none_of_its_parts(tmp_path):
    """The file's name describes the house, not a part. It was a candidate name for every
    part, so every unnamed or generically named part of site_model.obj was ground, and of
    front_door_house.stl a door: all dropped, "every part was dropped". A part's own name
    still labels it."""
    from archcomplete.geometry.voxelize import select_parts, voxelize_house

    house, door = box(0, 0, 0, 10, 8, 3), box(4, -0.2, 0, 5, 0, 2.1)
    scene = trimesh.Scene()
    scene.add_geometry(house, node_name="Object_1")
    scene.add_geometry(door, node_name="Object_2_Door")
    (tmp_path / "site_model.glb").write_bytes(scene.export(file_type="glb"))
    _write_obj(tmp_path / "living_room_design.obj", house)                 # no o line: trimesh names it by the file
    (tmp_path / "front_door_house.stl").write_bytes(trimesh.exchange.stl.export_stl(house))
    kept, dropped = select_parts(load_parts(tmp_path / "site_model.glb"))
    assert [(p.name, p.label) for p in kept] == [("Object_1", "other")] and [p.label for p in dropped] == ["door"]
    _write_obj(tmp_path / "h.obj", house)
    expected = voxelize_house(load_house(tmp_path / "h.obj", IngestConfig(up="z")), 64).occ
    assert int(expected.sum()) == 14 * 12 * 4                                # 10 x 8 x 3 m, centred off the grid
    for name in ("living_room_design.obj", "front_door_house.stl"):
        (part,) = load_parts(tmp_path / name, IngestConfig(up="z"))
        assert part.label == "other", name
        assert np.array_equal(voxelize_house(load_house(tmp_path / name, IngestConfig(up="z")), 64).occ, expected)


def test_user_rules_extend_and_override():
    lab = Labeller([LabelRule("mauer", "wall"), LabelRule("grass", "furniture")])
    assert lab.from_names(["Mauer_01"]) == "wall"
    assert lab.from_names(["Grass"]) == "furniture"
    with pytest.raises(ValueError, match="unknown label"):
        LabelRule("x", "tree")


def test_labels_of_the_real_obj_come_from_its_materials(realdata):
    house = load_house(realdata / "mesh" / "kvkh_house.obj")
    # one object of nine materials: each part is named object_material
    by_material = {p.name.removeprefix("House_Untitled.008_"): p.label for p in house.parts}
    assert by_material == {"Triangle": "other", "Door_NONE": "door", "Door": "door", "Window": "window",
                           "Wall": "wall", "Grass": "ground", "Chimney": "roof", "Bark": "other",
                           "Roof": "roof"}
    assert house.up == "y"  # Blender's OBJ header


def _obj_of_boxes(header: str, boxes: dict[str, tuple], keyword: str = "o", usemtl: str = "") -> str:
    """An OBJ of named axis-aligned boxes ((x0, y0, z0), (x1, y1, z1) in Y-up metres), one
    ``keyword`` line (o or g) per box, as Blender and SketchUp write them."""
    lines, base = [header], 0
    for name, (lo, hi) in boxes.items():
        corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
        lines.append(f"{keyword} {name}")
        lines += [f"v {x} {y} {z}" for x, y, z in corners]
        if usemtl:
            lines.append(f"usemtl {usemtl}")
        for a, b, c, d in ((0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)):
            lines.append(f"f {base + a + 1} {base + b + 1} {base + c + 1} {base + d + 1}")
        base += 8
    return "\n".join(lines) + "\n"


def test_an_objs_objects_and_groups_are_parts_of_their_own_names(tmp_path):
    """trimesh was asked for split_object, a keyword it does not have (split_objects), so an
    OBJ split only by material: Blender 3.4's exporter, which writes an o line per object and
    no usemtl, gave one part named after the first object (its Door voxelised with the
    walls), and its legacy exporter (usemtl None after each o) gave parts all named after the
    first object. SketchUp's g groups were not split at all."""
    house = {"Floor_Slab": ((0, 0, 0), (10, 0.2, 6)), "Wall_South": ((0, 0, 0), (10, 3, 0.2)),
             "Wall_North": ((0, 0, 5.8), (10, 3, 6)), "Door": ((2.5, 0, -0.1), (3.5, 2, 0.3))}
    (tmp_path / "blender.obj").write_text(_obj_of_boxes("# Blender 3.4.1\n# www.blender.org", house))
    (tmp_path / "legacy.obj").write_text(_obj_of_boxes("# Blender v3.4.1 OBJ File: ''", house, usemtl="None"))
    (tmp_path / "sketchup.obj").write_text(_obj_of_boxes("# Alias OBJ Model File\n# Exported from SketchUp", house,
                                                         keyword="g"))
    expected = {"Floor_Slab": "slab", "Wall_South": "wall", "Wall_North": "wall", "Door": "door"}
    for name, suffix in (("blender", ""), ("legacy", " [None]"), ("sketchup", "")):
        parts = load_parts(tmp_path / f"{name}.obj")
        assert {p.name: p.label for p in parts} == {f"{k}{suffix}": v for k, v in expected.items()}, name
        assert all(len(p.mesh.faces) == 12 and p.closed for p in parts), name


def test_an_obj_without_its_mtl_keeps_its_material_names(realdata, tmp_path):
    """Sent without its .mtl (or with no mtllib line at all), an OBJ's every material read as
    material_0: its doors, windows and ground went unrecognised and were voxelised with the
    house. The names are the OBJ's own usemtl lines."""
    import shutil

    with_mtl = {p.name: p.label for p in load_house(realdata / "mesh" / "kvkh_house.obj").parts}
    alone = tmp_path / "kvkh_house.obj"
    shutil.copy(realdata / "mesh" / "kvkh_house.obj", alone)          # house.mtl not beside it
    assert {p.name: p.label for p in load_house(alone).parts} == with_mtl
    no_lib = tmp_path / "nolib.obj"
    no_lib.write_text("\n".join(line for line in alone.read_text().splitlines() if not line.startswith("mtllib")))
    assert {p.name: p.label for p in load_house(no_lib).parts} == with_mtl
    assert Counter(with_mtl.values())["door"] == 2


def test_what_trimesh_recovers_from_prints_no_traceback(tmp_path):
    """An ASCII STL with an unreadable normal read well, under a screen of trimesh traceback
    (Python's last-resort log handler: a process of its own, as pytest installs handlers)."""
    import subprocess
    import sys

    text = trimesh.exchange.stl.export_stl_ascii(box(0, 0, 0, 8, 6, 3))
    bad = tmp_path / "bad.stl"
    bad.write_text(text.replace("facet normal", "facet normal x!z", 1))
    code = ("import sys; from archcomplete.geometry.ingest import load_parts; "
            "print(sum(len(p.mesh.faces) for p in load_parts(sys.argv[1])))")
    res = subprocess.run([sys.executable, "-c", code, str(bad)], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == "12" and res.stderr == "", res.stderr


def test_real_obj_turns_y_up_to_z_up(realdata):
    parts = load_parts(realdata / "mesh" / "kvkh_house.obj")
    ext = _extent(parts)
    # SOURCES.tsv: bbox 8.2 x 4.7 x 10.3 in the file's (x, y-up, z) frame
    assert ext[2] == pytest.approx(4.7, abs=0.1)
    assert sorted(ext[:2].round(1).tolist()) == pytest.approx([8.2, 10.3], abs=0.1)
    grass = next(p for p in parts if p.label == "ground")
    assert grass.mesh.bounds[0][2] < 0.1  # the ground lies at the bottom


def test_gltf_labels_and_y_up(realdata):
    parts = load_parts(realdata / "mesh" / "sketchfab_low_poly_simple_house" / "scene.gltf")
    labels = {p.name.split("_")[1]: p.label for p in parts}
    assert labels == {"House02Window": "window", "House02Door": "door", "House02Frame": "other",
                      "House02Walls": "wall", "House02Roof": "roof", "House02Slabs": "slab"}
    ext = _extent(parts)
    assert ext.round(2).tolist() == pytest.approx([5.13, 6.25, 4.05], abs=0.06)
    slab = next(p for p in parts if p.label == "slab")
    roof = next(p for p in parts if p.label == "roof")
    assert slab.mesh.bounds[1][2] < roof.mesh.bounds[0][2]  # slab below roof: Z is up


def test_glb_written_y_up_reads_z_up(tmp_path):
    tall = box(0, 0, 0, 4, 3, 10)  # 10 m along glTF's Y (up) after the swap below
    tall.apply_transform([[1, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 1]])  # z-up -> y-up
    scene = trimesh.Scene()
    scene.add_geometry(tall, node_name="tower_wall")
    path = tmp_path / "tower.glb"
    path.write_bytes(scene.export(file_type="glb"))
    (part,) = load_parts(path)
    assert part.label == "wall"
    assert np.allclose(part.mesh.extents, [4, 3, 10])
    assert np.allclose(part.mesh.bounds, [[0, 0, 0], [4, 3, 10]])


def _glb_with(scene_glb: bytes, **tree_keys) -> bytes:
    """A GLB with keys set in its JSON chunk (the binary chunk kept)."""
    import json
    import struct

    length = struct.unpack("<I", scene_glb[12:16])[0]
    tree = json.loads(scene_glb[20:20 + length])
    tree.update(tree_keys)
    text = json.dumps(tree).encode()
    text += b" " * (-len(text) % 4)
    rest = scene_glb[20 + length:]
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def test_a_draco_compressed_glb_reads_as_its_plain_twin_and_an_unknown_extension_is_named(realdata, tmp_path):
    """Sketchfab and Blender compress glTF with Draco: trimesh read its geometry as zeros
    without DracoPy ("house spans 0 m ... or --force"). A required extension this reader
    cannot decode (meshopt, gltfpack -c) is refused by name, as the glTF specification asks."""
    from trimesh.exchange.gltf import export_glb

    from archcomplete.geometry.voxelize import voxelize_house

    scene = trimesh.load_scene(realdata / "mesh" / "sketchfab_low_poly_simple_house" / "scene.gltf")
    (tmp_path / "plain.glb").write_bytes(export_glb(scene))
    (tmp_path / "draco.glb").write_bytes(export_glb(scene, extension_draco=True))
    assert b"KHR_draco_mesh_compression" in (tmp_path / "draco.glb").read_bytes()
    assert (tmp_path / "draco.glb").stat().st_size < (tmp_path / "plain.glb").stat().st_size
    plain, draco = (voxelize_house(load_house(tmp_path / f"{n}.glb"), 64).occ for n in ("plain", "draco"))
    assert plain.sum() == 187 and np.array_equal(plain, draco)
    glb = (tmp_path / "plain.glb").read_bytes()
    (tmp_path / "meshopt.glb").write_bytes(_glb_with(glb, extensionsUsed=["EXT_meshopt_compression"],
                                                     extensionsRequired=["EXT_meshopt_compression"]))
    with pytest.raises(InputError, match=r"meshopt.glb: requires the glTF extension EXT_meshopt_compression, which "
                                         r"this reader cannot decode; export the file without it"):
        load_house(tmp_path / "meshopt.glb")
    (tmp_path / "unlit.glb").write_bytes(_glb_with(glb, extensionsUsed=["KHR_materials_unlit"],
                                                   extensionsRequired=["KHR_materials_unlit"]))
    assert np.array_equal(voxelize_house(load_house(tmp_path / "unlit.glb"), 64).occ, plain)   # materials only


def test_a_gltf_mesh_drawn_as_a_triangle_fan_is_refused_not_left_out(tmp_path):
    """trimesh reads triangle lists and strips and skips a TRIANGLE_FAN primitive without a
    word: a house whose wall is so drawn read as the house without it."""
    import json
    import struct

    scene = trimesh.Scene()
    scene.add_geometry(box(0, 0, 0, 10, 8, 3), node_name="Slab", geom_name="Slab")
    scene.add_geometry(box(0, 0, 3, 10, 0.3, 6), node_name="Wall_South", geom_name="Wall_South")
    glb = scene.export(file_type="glb")
    tree = json.loads(glb[20:20 + struct.unpack("<I", glb[12:16])[0]])
    for mesh in tree["meshes"]:
        if mesh["name"] == "Wall_South":
            mesh["primitives"][0]["mode"] = 6
    (tmp_path / "fan.glb").write_bytes(_glb_with(glb, meshes=tree["meshes"]))
    assert len(trimesh.load_scene(tmp_path / "fan.glb").geometry) == 1                  # what trimesh makes of it
    with pytest.raises(InputError, match=r"fan.glb: draws 1 mesh \(Wall_South\) as TRIANGLE_FAN, which this reader "
                                         r"does not read; export it as triangles"):
        load_house(tmp_path / "fan.glb")
    (tmp_path / "plain.glb").write_bytes(glb)
    assert sorted(p.name for p in load_parts(tmp_path / "plain.glb")) == ["Slab", "Wall_South"]


def test_a_gltf_node_the_editor_hides_is_left_out_with_all_below_it(tmp_path):
    """Godot marks hidden nodes with KHR_node_visibility and requires the extension, so its
    file was refused ("requires the glTF extension KHR_node_visibility"); a file that only used
    it had its hidden reference boxes voxelised with the house. Hidden nodes, and everything
    below them, are now left out, as the editors' hidden layers are."""
    import json
    import struct

    scene = trimesh.Scene()
    scene.add_geometry(box(0, 0, 0, 10, 3, 8), node_name="House", geom_name="House")
    scene.graph.update(frame_to="Reference", frame_from=scene.graph.base_frame)
    scene.add_geometry(box(20, 0, 0, 24, 3, 4), node_name="Massing", geom_name="Massing", parent_node_name="Reference")
    scene.add_geometry(box(0, 0, 10, 2, 1, 12), node_name="Sketch", geom_name="Sketch")
    glb = scene.export(file_type="glb")
    tree = json.loads(glb[20:20 + struct.unpack("<I", glb[12:16])[0]])
    for node in tree["nodes"]:
        if node.get("name") in ("Reference", "Sketch"):
            node["extensions"] = {"KHR_node_visibility": {"visible": False}}
        if node.get("name") == "House":
            node["extensions"] = {"KHR_node_visibility": {"visible": True}}
    required = ["KHR_node_visibility"]
    (tmp_path / "godot.glb").write_bytes(_glb_with(glb, nodes=tree["nodes"], extensionsUsed=required,
                                                   extensionsRequired=required))
    (tmp_path / "house.glb").write_bytes(glb)                                     # the same, nothing hidden
    assert [p.name for p in load_parts(tmp_path / "godot.glb")] == ["House"]
    assert sorted(p.name for p in load_parts(tmp_path / "house.glb")) == ["House", "Massing", "Sketch"]
    for node in tree["nodes"]:
        if node.get("name") == "House":
            node["extensions"] = {"KHR_node_visibility": {"visible": False}}
    (tmp_path / "hidden.glb").write_bytes(_glb_with(glb, nodes=tree["nodes"], extensionsUsed=required))
    with pytest.raises(InputError, match=r"hidden.glb: every mesh is hidden \(KHR_node_visibility\)"):
        load_house(tmp_path / "hidden.glb")


def _quantised_box(dtype: str, normalized: bool, scale: list[float]) -> tuple[dict, bytes]:
    """(JSON, binary) of a unit cube whose POSITIONs are integers of ``dtype``, normalised or
    not, scaled by its node, as KHR_mesh_quantization allows."""
    cube = trimesh.creation.box(bounds=[[0, 0, 0], [1, 1, 1]])
    top = np.iinfo(dtype).max if normalized else 1
    padded = np.zeros((8, 4), dtype)                                  # a vertex's stride is a multiple of 4 bytes
    padded[:, :3] = np.round(cube.vertices * top)
    positions, stride = padded.tobytes(), padded.strides[0]
    indices = cube.faces.astype(np.uint16).tobytes()
    component = {"int8": 5120, "int16": 5122, "uint16": 5123}[dtype]
    tree = {"asset": {"version": "2.0"}, "extensionsUsed": ["KHR_mesh_quantization"],
            "extensionsRequired": ["KHR_mesh_quantization"], "scene": 0, "scenes": [{"nodes": [0]}],
            "nodes": [{"name": "Wall", "mesh": 0, "scale": scale}],
            "meshes": [{"name": "Wall", "primitives": [{"attributes": {"POSITION": 0}, "indices": 1}]}],
            "buffers": [{"byteLength": len(positions) + len(indices)}],
            "bufferViews": [{"buffer": 0, "byteOffset": 0, "byteLength": len(positions), "byteStride": stride},
                            {"buffer": 0, "byteOffset": len(positions), "byteLength": len(indices)}],
            "accessors": [{"bufferView": 0, "componentType": component, "normalized": normalized, "count": 8,
                           "type": "VEC3", "min": [0, 0, 0], "max": [top] * 3},
                          {"bufferView": 1, "componentType": 5123, "count": cube.faces.size, "type": "SCALAR"}]}
    return tree, positions + indices


def test_normalised_integer_positions_are_scaled_as_khr_mesh_quantization_says(tmp_path):
    """trimesh ignores ``normalized`` on a POSITION accessor, so a quantised glTF (gltfpack -vpn)
    came in 32767 times too large: "house spans 3.277e+05 m". Such positions are decoded first;
    integers that are not normalised read as before."""
    import json
    import struct

    from archcomplete.geometry.voxelize import voxelize_house

    twin = trimesh.Scene()
    twin.add_geometry(box(0, 0, 0, 10, 3, 8), node_name="Wall", geom_name="Wall")    # Y up, as glTF is
    (tmp_path / "twin.glb").write_bytes(twin.export(file_type="glb"))
    expected = voxelize_house(load_house(tmp_path / "twin.glb"), 64).occ
    for name, dtype, normalized in (("short.glb", "int16", True), ("byte.glb", "int8", True), ("ushort.gltf", "uint16", True),
                                    ("plain.glb", "uint16", False)):
        tree, binary = _quantised_box(dtype, normalized, [10.0, 3.0, 8.0])
        path = tmp_path / name
        if path.suffix == ".gltf":
            tree["buffers"][0]["uri"] = "box.bin"
            (tmp_path / "box.bin").write_bytes(binary)
            path.write_text(json.dumps(tree))
        else:
            text = json.dumps(tree).encode()
            text += b" " * (-len(text) % 4)
            body = (struct.pack("<II", len(text), 0x4E4F534A) + text
                    + struct.pack("<II", len(binary), 0x004E4942) + binary)
            path.write_bytes(b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body)
        (part,) = load_parts(path)
        assert np.allclose(part.mesh.extents, [10, 8, 3]), name
        assert np.array_equal(voxelize_house(load_house(path), 64).occ, expected), name


def _instanced(scene_glb: bytes, attributes: dict[str, np.ndarray], view_cut: int = 0,
               required: bool = False) -> tuple[dict, bytes]:
    """The JSON and binary chunk of a GLB whose mesh node draws its mesh once per row of
    ``attributes`` (EXT_mesh_gpu_instancing), each an accessor appended to the binary chunk
    (int16 arrays as normalised shorts), the node moved by (1, 0, 2)."""
    import json
    import struct

    length = struct.unpack("<I", scene_glb[12:16])[0]
    tree = json.loads(scene_glb[20:20 + length])
    (bin_length,) = struct.unpack("<I", scene_glb[20 + length:24 + length])
    data = bytearray(scene_glb[28 + length:28 + length + bin_length])
    names = {}
    for name, values in attributes.items():
        raw = np.ascontiguousarray(values).tobytes()
        data += b"\0" * (-len(data) % 4)
        tree["bufferViews"].append({"buffer": 0, "byteOffset": len(data), "byteLength": len(raw) - view_cut})
        data += raw
        tree["accessors"].append({"bufferView": len(tree["bufferViews"]) - 1, "count": len(values),
                                  "componentType": 5122 if values.dtype == np.int16 else 5126,
                                  "normalized": values.dtype == np.int16,
                                  "type": "VEC4" if values.shape[1] == 4 else "VEC3"})
        names[name] = len(tree["accessors"]) - 1
    data += b"\0" * (-len(data) % 4)
    tree["buffers"][0]["byteLength"] = len(data)
    (node,) = [n for n in tree["nodes"] if "mesh" in n]
    node["translation"] = [1.0, 0.0, 2.0]
    node["extensions"] = {"EXT_mesh_gpu_instancing": {"attributes": names}}
    tree["extensionsUsed"] = ["EXT_mesh_gpu_instancing", "KHR_mesh_quantization"]
    if required:
        tree["extensionsRequired"] = tree["extensionsUsed"]
    return tree, bytes(data)


def _glb(tree: dict, data: bytes) -> bytes:
    import json
    import struct

    text = json.dumps(tree).encode()
    text += b" " * (-len(text) % 4)
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + struct.pack("<II", len(data), 0x004E4942) + data
    return b"glTF" + struct.pack("<II", 2, 12 + len(body)) + body


def test_a_gltf_with_gpu_instances_reads_every_instance(tmp_path):
    """Blender's "GPU Instances" export and gltfpack -mi place a mesh's copies by
    EXT_mesh_gpu_instancing, which trimesh does not read: five columns read as one, with no word.
    Each instance is now placed (T * R * S in the node's frame, rotations as normalised
    shorts as KHR_mesh_quantization allows) and the file voxelises as its twin of plain nodes."""
    import json

    from trimesh.exchange.gltf import export_glb
    from trimesh.transformations import quaternion_matrix

    from archcomplete.geometry.voxelize import voxelize_house

    column = trimesh.creation.box((1.0, 3.0, 1.0))   # 3 m tall: glTF is Y up
    glb = export_glb(trimesh.Scene(column))
    translation = np.array([[0, 0, 0], [3, 0, 0], [6, 0, 0], [0, 0, 4], [3, 0, 6]], np.float32)
    half = np.sqrt(0.5)   # a quarter turn about y, quantised exactly up to the norm
    turns = np.array([[0, 0, 0, 1], [0, half, 0, half], [0, 0, 0, 1], [0, half, 0, half], [0, 0, 0, 1]])
    rotation = np.round(turns * 32767).astype(np.int16)
    scale = np.array([[1, 1, 1], [3, 1, 1], [1, 2, 1], [1, 1, 1], [2, 0.5, 2]], np.float32)
    attributes = {"TRANSLATION": translation, "ROTATION": rotation, "SCALE": scale}
    (tmp_path / "columns.glb").write_bytes(_glb(*_instanced(glb, attributes, required=True)))
    twin = trimesh.Scene()
    node = trimesh.transformations.translation_matrix([1.0, 0.0, 2.0])
    for t, q, s in zip(translation, turns, scale):
        placed = trimesh.transformations.translation_matrix(t) @ quaternion_matrix(q[[3, 0, 1, 2]]) @ np.diag([*s, 1])
        twin.add_geometry(column, transform=node @ placed)
    (tmp_path / "twin.glb").write_bytes(export_glb(twin))
    instanced, plain = (voxelize_house(load_house(tmp_path / f"{n}.glb", IngestConfig(force=True)), 64).occ
                        for n in ("columns", "twin"))
    (tmp_path / "one.glb").write_bytes(glb)
    one = voxelize_house(load_house(tmp_path / "one.glb", IngestConfig(force=True)), 64).occ
    assert plain.sum() > 4 * one.sum()
    assert np.array_equal(instanced, plain)
    # a .gltf reads its instances from the buffer file beside it
    tree, data = _instanced(glb, attributes)
    tree["buffers"][0]["uri"] = "columns.bin"
    (tmp_path / "columns.gltf").write_text(json.dumps(tree))
    (tmp_path / "columns.bin").write_bytes(data)
    assert np.array_equal(voxelize_house(load_house(tmp_path / "columns.gltf", IngestConfig(force=True)), 64).occ,
                          plain)
    # refused, each in one line naming the file: counts that differ, an accessor past its
    # view, and more copies than the triangle limit (checked before they are made)
    (tmp_path / "counts.glb").write_bytes(_glb(*_instanced(glb, {"TRANSLATION": translation, "SCALE": scale[:4]})))
    with pytest.raises(InputError, match=r"counts.glb: .*EXT_mesh_gpu_instancing's accessors differ in count \(4, 5\)"):
        load_house(tmp_path / "counts.glb")
    (tmp_path / "cut.glb").write_bytes(_glb(*_instanced(glb, {"TRANSLATION": translation}, view_cut=4)))
    with pytest.raises(InputError, match=r"cut.glb: not a readable GLB file \(ValueError: "):
        load_house(tmp_path / "cut.glb")
    with pytest.raises(InputError, match=r"columns.glb: its EXT_mesh_gpu_instancing instances hold more than 50 "):
        load_house(tmp_path / "columns.glb", IngestConfig(max_faces=50))
    # an accessor without data is zeros of the count it claims: 5 million instances claimed in
    # a few bytes had their 640 MB of placements made before the limit was checked
    import tracemalloc

    tree, data = _instanced(glb, {"TRANSLATION": translation})
    tree["accessors"][-1] = {"count": 5 * 10 ** 6, "componentType": 5126, "type": "VEC3"}
    (tmp_path / "claimed.glb").write_bytes(_glb(tree, data))
    tracemalloc.start()
    try:
        with pytest.raises(InputError, match=r"claimed.glb: its EXT_mesh_gpu_instancing instances hold more than "):
            load_house(tmp_path / "claimed.glb", IngestConfig(force=True))
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 300e6, peak      # trimesh's own zeros (60 MB), not the placements


def test_mm_ifc_gives_metres(realdata):
    house = load_house(realdata / "ifc" / "IfcOpenHouse.ifc")  # IFC2X3 in millimetres
    ext = _extent(house.parts, {"wall"})
    assert 5.0 < ext.max() < 20.0 and 2.0 < ext[2] < 8.0
    walls = [p for p in house.parts if p.label == "wall"]
    assert len(walls) == 4 and all(p.closed for p in walls)


def test_an_ifczip_reads_as_the_ifc_it_holds_and_a_bad_one_is_named(realdata, tmp_path):
    """Revit and Archicad export IFC zipped (.ifczip), which was "unsupported format". It now
    reads as the one .ifc in it; a zip that holds none or several, one that is encrypted,
    and one whose .ifc unzips beyond the size limit are refused with the reason."""
    import zipfile

    from archcomplete.apps.inputs import HOUSE_SUFFIXES
    from archcomplete.geometry.ingest import SUPPORTED_SUFFIXES, house_sources
    from archcomplete.geometry.voxelize import voxelize_house

    ifc = realdata / "ifc" / "BasicHouse.ifc"
    with zipfile.ZipFile(tmp_path / "BasicHouse.ifczip", "w", zipfile.ZIP_DEFLATED) as archive:
        archive.write(ifc, "exports/BasicHouse.ifc")
    plain, zipped = load_house(ifc), load_house(tmp_path / "BasicHouse.ifczip")
    assert sorted((p.name, p.label) for p in zipped.parts) == sorted((p.name, p.label) for p in plain.parts)
    assert np.array_equal(voxelize_house(zipped, 64).occ, voxelize_house(plain, 64).occ)
    assert house_sources([tmp_path]) == [tmp_path / "BasicHouse.ifczip"]       # data build finds it in a folder
    assert set(SUPPORTED_SUFFIXES) == HOUSE_SUFFIXES
    with zipfile.ZipFile(tmp_path / "none.ifczip", "w") as archive:
        archive.writestr("readme.txt", "no model here")
    with zipfile.ZipFile(tmp_path / "two.ifczip", "w") as archive:
        archive.write(ifc, "a.ifc")
        archive.write(ifc, "b.ifc")
    data = bytearray((tmp_path / "BasicHouse.ifczip").read_bytes())
    for header, flags_at in ((b"PK\x03\x04", 6), (b"PK\x01\x02", 8)):          # mark the member encrypted
        data[data.index(header) + flags_at] |= 1
    (tmp_path / "locked.ifczip").write_bytes(bytes(data))
    (tmp_path / "fake.ifczip").write_text("ISO-10303-21;")
    for name, reason, config in (
            ("none.ifczip", r"the zip holds no \.ifc file \(it holds readme\.txt\)", None),
            ("two.ifczip", r"the zip holds 2 IFC files \(a\.ifc, b\.ifc\): unzip it and give one", None),
            ("locked.ifczip", r"its exports/BasicHouse\.ifc cannot be unzipped: encrypted", None),
            ("fake.ifczip", r"not a readable IFCZIP file \(not a zip archive", None),
            ("BasicHouse.ifczip", r"its exports/BasicHouse\.ifc exceeds the limit of 0.02 MiB unzipped",
             IngestConfig(max_file_mb=0.02))):
        with pytest.raises(InputError, match=rf"^{tmp_path / name}: {reason}"):
            load_house(tmp_path / name, config)
    assert not list(tmp_path.glob("*.ifc"))                                     # nothing unzipped beside them


def _dae(geometries: dict[str, tuple[np.ndarray, list[list[int]]]], scene: str, library: str = "",
         unit: float = 1.0, up: str | None = None) -> str:
    """A COLLADA document: each geometry a <polylist> of its polygons, as SketchUp writes them."""
    parts = []
    for gid, (vertices, polygons) in geometries.items():
        flat = " ".join(str(i) for p in polygons for i in p)
        parts.append(
            f'<geometry id="{gid}" name="{gid}"><mesh><source id="{gid}-p"><float_array id="{gid}-a" '
            f'count="{vertices.size}">{" ".join(map(str, vertices.ravel()))}</float_array><technique_common>'
            f'<accessor source="#{gid}-a" count="{len(vertices)}" stride="3"><param name="X" type="float"/>'
            '<param name="Y" type="float"/><param name="Z" type="float"/></accessor></technique_common></source>'
            f'<vertices id="{gid}-v"><input semantic="POSITION" source="#{gid}-p"/></vertices>'
            f'<polylist count="{len(polygons)}"><input semantic="VERTEX" source="#{gid}-v" offset="0"/>'
            f'<vcount>{" ".join(str(len(p)) for p in polygons)}</vcount><p>{flat}</p></polylist></mesh></geometry>')
    axis = f"<up_axis>{up}</up_axis>" if up else ""
    return ('<?xml version="1.0"?><COLLADA xmlns="http://www.collada.org/2005/11/COLLADASchema" version="1.4.1">'
            f'<asset><unit meter="{unit}" name="u"/>{axis}</asset>'
            f'<library_geometries>{"".join(parts)}</library_geometries>'
            f'<library_nodes>{library}</library_nodes>'
            f'<library_visual_scenes><visual_scene id="S">{scene}</visual_scene></library_visual_scenes>'
            '<scene><instance_visual_scene url="#S"/></scene></COLLADA>')


def _box_polygons(x0, y0, z0, x1, y1, z1) -> tuple[np.ndarray, list[list[int]]]:
    """A box as 8 corners and 6 outward quads."""
    v = np.array([(x, y, z) for z in (z0, z1) for y in (y0, y1) for x in (x0, x1)], float)
    return v, [[0, 2, 3, 1], [4, 5, 7, 6], [0, 1, 5, 4], [2, 6, 7, 3], [0, 4, 6, 2], [1, 3, 7, 5]]


def test_a_collada_house_reads_in_metres_z_up_labelled_by_its_nodes(tmp_path):
    """SketchUp and 3D Warehouse give house models as COLLADA (.dae), which was "unsupported
    format". It reads in the unit and up axis its <asset> states, its meshes named by their
    nodes (a component's instance_node included), so a door component is dropped."""
    from archcomplete.geometry.voxelize import select_parts, voxelize_house

    inch = 0.0254
    house = _box_polygons(0, 0, 0, 10.2 / inch, 8.1 / inch, 3.3 / inch)             # SketchUp: inches, Z up
    door = _box_polygons(0, 0, 0, 1 / inch, 0.2 / inch, 2.1 / inch)
    scene = ('<node id="N1" name="SketchUp"><node id="N2" name="ID7"><instance_geometry url="#ID2"/></node>'
             f'<node id="N3" name="instance_0"><matrix>1 0 0 {4 / inch} 0 1 0 {-0.2 / inch} 0 0 1 0 0 0 0 1</matrix>'
             '<instance_node url="#ID8"/></node></node>')
    library = '<node id="ID8" name="Door"><instance_geometry url="#ID9"/></node>'
    (tmp_path / "sketchup.dae").write_text(_dae({"ID2": house, "ID9": door}, scene, library, inch, "Z_UP"))
    parts = load_parts(tmp_path / "sketchup.dae")
    kept, dropped = select_parts(parts)
    assert [(p.name, p.label) for p in dropped] == [("Door", "door")] and len(kept) == 1
    assert np.allclose(kept[0].mesh.extents, [10.2, 8.1, 3.3]) and kept[0].closed
    assert np.allclose(dropped[0].mesh.bounds, [[4, -0.2, 0], [5, 0, 2.1]])
    _write_obj(tmp_path / "twin.obj", box(0, 0, 0, 10.2, 8.1, 3.3))             # faces off the grid's planes
    expected = voxelize_house(load_house(tmp_path / "twin.obj", IngestConfig(up="z")), 64).occ
    assert np.array_equal(voxelize_house(load_house(tmp_path / "sketchup.dae"), 64).occ, expected)
    # Y up (COLLADA's default) in metres, an L-shaped cap as one concave polygon
    outline = [(10, 0), (10, 5), (5, 5), (5, 10), (0, 10), (0, 0)]
    n = len(outline)
    v = np.array([(x, z, -y) for z in (0.0, 3.3) for x, y in outline])                 # (x, y, z) Z up -> Y up
    polygons = [list(range(n))[::-1], list(range(n, 2 * n))] + [[i, (i + 1) % n, n + (i + 1) % n, n + i]
                                                                  for i in range(n)]
    (tmp_path / "slab.dae").write_text(_dae({"G": (v, polygons)}, '<node id="A" name="Slab"><instance_geometry '
                                                                  'url="#G"/></node>'))
    (part,) = load_parts(tmp_path / "slab.dae")
    assert part.label == "slab" and np.isclose(part.mesh.area, 282.0) and np.allclose(part.mesh.extents, [10, 10, 3.3])
    for name, text, reason in (("noscene.dae", _dae({"G": (v, polygons)}, "").replace(
                                   '<scene><instance_visual_scene url="#S"/></scene>', ""), "no <scene>"),
                               ("x.dae", _dae({"G": (v, polygons)}, "", up="X_UP"), "up axis X_UP"),
                               ("cut.dae", _dae({"G": (v, polygons)}, "")[:-40], r"XML Parsing Error")):
        (tmp_path / name).write_text(text)
        with pytest.raises(InputError, match=rf"{name}: not a readable DAE file \(.*{reason}"):
            load_house(tmp_path / name)


def test_an_ifc_element_whose_geometry_cannot_be_made_is_named_not_lost_unseen(tmp_path):
    """ifcopenshell's iterator leaves out an element whose geometry it cannot make (here a
    wall extruded by 0 m), with only a line in its own log: the house voxelised without the
    wall and no one was told. The house still reads; its notes and voxelize name the wall."""
    from conftest import ifc_with_a_broken_wall

    ifc_with_a_broken_wall(tmp_path / "walls.ifc")
    house = load_house(tmp_path / "walls.ifc")
    assert [p.name for p in house.parts] == ["IfcWall:South"]
    assert house.warnings == ["left out 1 element whose geometry could not be made: IfcWall North"]
    assert house.warnings[0] in house.notes
    from typer.testing import CliRunner

    from archcomplete.cli import app

    res = CliRunner().invoke(app, ["voxelize", str(tmp_path / "walls.ifc"), "--out", str(tmp_path / "w.npz")])
    assert res.exit_code == 0 and "walls.ifc: left out 1 element whose geometry could not be made: IfcWall North" \
        in res.stderr and (tmp_path / "w.npz").exists()


def test_an_ifc_house_reads_in_the_files_order_so_its_store_chunks_repeat(realdata):
    """The geometry iterator's threads hand shapes over as each is done, so an IFC house came in
    another order at almost every read, and with its faces its surface samples: the 100 chunks
    of a store built twice from the same IFC houses differed (3 builds, 3 stores)."""
    import ifcopenshell

    from archcomplete.dataset.pyramid import sample_surface_points
    from archcomplete.geometry.ifc import read_ifc_file

    path = realdata / "ifc" / "BasicHouse.ifc"     # 10 shapes: none of 6 reads was in order before
    model = ifcopenshell.open(str(path))
    ids = [model.by_guid(s.global_id).id() for s in read_ifc_file(path, Labeller())[0]]
    assert ids == sorted(ids) and len(ids) == 10
    houses = [load_house(path) for _ in range(2)]
    a, b = (sample_surface_points(trimesh.util.concatenate([p.mesh for p in h.parts]), 100, seed=3) for h in houses)
    assert [p.name for p in houses[0].parts] == [p.name for p in houses[1].parts] and np.array_equal(a, b)


def test_an_ifc_the_geometry_kernel_hangs_or_crashes_on_is_one_refusal(realdata, monkeypatch):
    """ifcopenshell's geometry kernel can loop for hours on one boolean or swept solid (its
    issues 455, 695, 995), in C++ where no Python timeout reaches, and crash on others: a data
    build stalled for good on such a house, or lost its worker. The kernel now runs in a forked
    child given ``max_geometry_s`` of wall time; past it the child is killed, and a hang, a
    crash or a failure there is one line naming the file."""
    import faulthandler
    import os
    import signal
    import time

    import psutil

    from archcomplete.geometry import ifc

    def children() -> set[int]:       # other tests in this worker may have left processes of their own
        return {p.pid for p in psutil.Process().children()}

    path = realdata / "ifc" / "BasicHouse.ifc"
    before = children()
    loops = lambda *a: time.sleep(300)                                   # noqa: E731 - a kernel that never returns
    monkeypatch.setattr(ifc, "_tessellated", loops)
    start = time.monotonic()
    with pytest.raises(InputError) as err:
        load_house(path, IngestConfig(max_geometry_s=0.5))
    assert time.monotonic() - start < 10
    assert str(err.value) == (f"{path}: ifcopenshell's geometry kernel had not made its geometry after 0.5 s and was "
                              "stopped (it can loop on one boolean or swept solid); give it longer with "
                              "max_geometry_s in a config file's [ingest] section")
    assert children() <= before                                          # killed and reaped

    def crashes(*a):
        faulthandler.disable()                                           # pytest's would print the child's stack
        os.kill(os.getpid(), signal.SIGSEGV)

    monkeypatch.setattr(ifc, "_tessellated", crashes)
    with pytest.raises(InputError, match=r"BasicHouse.ifc: ifcopenshell's geometry kernel died \(SIGSEGV\)$"):
        load_house(path)

    def raises(*a):
        raise RuntimeError("Failed to process shape\nsecond line")

    monkeypatch.setattr(ifc, "_tessellated", lambda *a: os.kill(os.getpid(), signal.SIGKILL))
    with pytest.raises(InputError, match=r"geometry kernel died \(SIGKILL, as the system's out-of-memory killer or "
                                         r"a kill -9 ends a process\)$"):
        load_house(path)                                                  # a kernel that ate the memory
    monkeypatch.setattr(ifc, "_tessellated", raises)                     # as a failure in this process read
    with pytest.raises(InputError, match=r"BasicHouse.ifc: not a readable IFC file \(RuntimeError: Failed to "
                                         r"process shape\)$"):
        load_house(path)
    monkeypatch.undo()
    house = load_house(path)                                              # the kernel's child, as before
    assert len(house.parts) == 10 and children() <= before
    with pytest.raises(OptionError, match="max_geometry_s must be a positive number of seconds, not 0"):
        IngestConfig(max_geometry_s=0)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="prctl(PR_SET_PDEATHSIG) is Linux's")
def test_the_kernels_child_dies_with_the_process_that_forked_it():
    """A Dask worker killed, or a flow run cancelled, while the kernel looped left its child
    spinning on as an orphan, for hours. The child now asks to be killed with its parent."""
    import subprocess
    import time

    import psutil

    parent = subprocess.Popen([sys.executable, "-c", "import time\n"
                               "from archcomplete.geometry.time_limited import run_time_limited\n"
                               "run_time_limited(lambda: time.sleep(300), 600)"])
    try:
        deadline = time.monotonic() + 30
        while not (children := psutil.Process(parent.pid).children()) and time.monotonic() < deadline:
            time.sleep(0.05)
        (child,) = children
        parent.kill()
        parent.wait()
        gone, _ = psutil.wait_procs([child], timeout=10)
        # reaped by whoever adopted it, or a zombie where that process reaps nothing (a container's PID 1)
        assert gone or child.status() == psutil.STATUS_ZOMBIE
    finally:
        parent.kill()


def test_ifc_labels_from_classes_and_aggregates(realdata):
    house = load_house(realdata / "ifc" / "AC20-FZK-Haus.ifc")
    fzk = Counter(p.label for p in house.parts)
    assert fzk["door"] == 5 and fzk["window"] == 11
    # its 7 spaces, 17 opening solids and 14 annotations are not building mass: never tessellated, counted
    assert fzk["space"] == 0 and fzk["opening"] == 0
    assert "skipped 38 elements that are not building mass: IfcAnnotation 14, IfcOpeningElement 17, IfcSpace 7" in house.notes
    assert fzk["ground"] == 1 and fzk["wall"] == 13 and fzk["stair"] == 1 and fzk["railing"] == 2
    assert fzk["roof"] == 2 and fzk["slab"] == 2  # Dach-1/Dach-2 are IfcSlab ROOF
    assert fzk["beam"] == 4 + 42  # 4 IfcBeam and 42 IfcMember rafters named Sparren
    openhouse = Counter(p.label for p in load_parts(realdata / "ifc" / "IfcOpenHouse.ifc"))
    # IfcOpenHouse's windows are members and plates aggregated by IfcWindow
    assert openhouse["window"] == 25 and openhouse["door"] == 1 and openhouse["ground"] == 1
    assert openhouse["roof"] >= 1


def _write_obj(path, mesh, header=""):
    lines = [header] if header else []
    lines += [f"v {x} {y} {z}" for x, y, z in mesh.vertices]
    lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in mesh.faces]
    path.write_text("\n".join(lines) + "\n")


def test_up_axis_heuristic_and_override(tmp_path):
    flat_y = box(0, 0, 0, 10, 3, 8)   # smaller y extent: y is up
    flat_z = box(0, 0, 0, 10, 8, 3)
    _write_obj(tmp_path / "a.obj", flat_y)
    _write_obj(tmp_path / "b.obj", flat_z)
    _write_obj(tmp_path / "c.obj", flat_y, header="# Rhino")
    ha, hb, hc = (load_house(tmp_path / n) for n in ("a.obj", "b.obj", "c.obj"))
    assert (ha.up, hb.up, hc.up) == ("y", "z", "z")
    assert np.allclose(ha.parts[0].mesh.extents, [10, 8, 3])
    forced = load_house(tmp_path / "b.obj", IngestConfig(up="y"))
    assert forced.up == "y" and np.allclose(forced.parts[0].mesh.extents, [10, 3, 8])


def test_blenders_ply_and_stl_are_z_up_and_its_obj_y_up(tmp_path):
    """Blender turns the scene Y up only in its OBJ exporter; its PLY and STL exporters keep its
    Z up. The header rule read every Blender file as Y up, so a house Blender 3.4 exported as
    PLY or STL came in on its side (3 m wide, 6 m tall). Written here as Blender writes them:
    the PLY's comment line, the binary STL's 80-byte header."""
    house = box(0, 0, 0, 10, 6, 3)                        # Z up, as in Blender's scene
    (tmp_path / "h.ply").write_bytes(trimesh.exchange.ply.export_ply(house, encoding="binary").replace(
        b"comment", b"comment Created by Blender 3.4.1 - www.blender.org\ncomment", 1))
    stl = bytearray(trimesh.exchange.stl.export_stl(house))
    stl[:80] = b"Exported from Blender-3.4.1".ljust(80, b" ")
    (tmp_path / "h.stl").write_bytes(bytes(stl))
    y_up = box(0, 0, 0, 10, 3, 6)                          # Blender's OBJ: turned Y up
    _write_obj(tmp_path / "h.obj", y_up, header="# Blender 3.4.1\n# www.blender.org")
    for name in ("h.ply", "h.stl", "h.obj"):
        h = load_house(tmp_path / name)
        assert h.up == ("y" if name == "h.obj" else "z"), name
        assert np.allclose(h.parts[0].mesh.extents, [10, 6, 3]), name
    assert "up axis z: written by Blender, whose STL exporter is Z-up" in load_house(tmp_path / "h.stl").notes


def _polygon_ply(vertices: np.ndarray, polygons: list[list[int]]) -> bytes:
    """A binary PLY as Blender 3.4 writes one: x y z nx ny nz s t per vertex, each face a
    uchar-counted uint list, faces of mixed sizes."""
    import struct

    head = ("ply\nformat binary_little_endian 1.0\ncomment Created by Blender 3.4.1 - www.blender.org\n"
            f"element vertex {len(vertices)}\n" + "".join(f"property float {a}\n" for a in "x y z nx ny nz s t".split())
            + f"element face {len(polygons)}\nproperty list uchar uint vertex_indices\nend_header\n").encode()
    rows = np.zeros((len(vertices), 8), "<f4")
    rows[:, :3] = vertices
    body = rows.tobytes() + b"".join(struct.pack(f"<B{len(p)}I", len(p), *p) for p in polygons)
    return head + body


def test_a_binary_ply_of_mixed_polygons_reads_as_blender_writes_it(tmp_path):
    """trimesh reads a binary PLY's face lists as if all had the first one's length, so Blender's
    PLY of any model with an n-gon (a cylinder's caps beside quads) was refused as "PLY is
    unexpected length!". It now reads, its polygons split into triangles: a hexagonal prism of two
    6-gons and six quads voxelises as the same prism in triangles; damage is still refused."""
    angles = np.radians(np.arange(6) * 60.0)
    ring = np.stack([5 + 4 * np.cos(angles), 5 + 4 * np.sin(angles)], axis=1)
    vertices = np.concatenate([np.c_[ring, np.zeros(6)], np.c_[ring, np.full(6, 3.0)]])     # Z up
    polygons = [[5, 4, 3, 2, 1, 0], [6, 7, 8, 9, 10, 11]] + [[i, (i + 1) % 6, 6 + (i + 1) % 6, 6 + i] for i in range(6)]
    (tmp_path / "prism.ply").write_bytes(_polygon_ply(vertices, polygons))
    fans = [[p[0], p[k], p[k + 1]] for p in polygons for k in range(1, len(p) - 1)]
    (tmp_path / "tris.ply").write_bytes(trimesh.exchange.ply.export_ply(
        trimesh.Trimesh(vertices, fans, process=False), encoding="binary").replace(
        b"comment", b"comment Created by Blender 3.4.1 - www.blender.org\ncomment", 1))
    (part,) = load_parts(tmp_path / "prism.ply")
    assert len(part.mesh.faces) == 2 * 4 + 6 * 2 and part.closed
    assert np.isclose(part.mesh.volume, 1.5 * np.sqrt(3) * 16 * 3)           # a regular hexagon of side 4, 3 m tall
    from archcomplete.geometry.voxelize import voxelize_house

    assert np.array_equal(voxelize_house(load_house(tmp_path / "prism.ply"), 128).occ,
                          voxelize_house(load_house(tmp_path / "tris.ply"), 128).occ)
    data = (tmp_path / "prism.ply").read_bytes()
    for name, damaged, reason in (("cut.ply", data[:-5], "runs past the end of the file"),
                                  ("long.ply", data + b"\0\0", "the header describes"),
                                  ("index.ply", data[:-4] + struct.pack("<I", 99), "refers to a vertex")):
        (tmp_path / name).write_bytes(damaged)
        with pytest.raises(InputError, match=rf"{name}: not a readable PLY file \(ValueError: .*{reason}"):
            load_house(tmp_path / name)


def test_a_concave_polygon_is_split_inside_itself_in_obj_and_ply(tmp_path):
    """trimesh splits an OBJ's polygons into fans from their first vertex. The fan of an
    L-shaped slab, which Blender and SketchUp write as one n-gon, covers its notch, and the
    surface rule marked the voxels there: 751 voxels at 64^3 where the block in proper
    triangles has 735. Concave polygons are now ear-clipped in OBJ, PLY (binary as Blender
    writes it, and ASCII) and OFF."""
    import shapely.geometry

    from archcomplete.geometry.voxelize import voxelize_house

    outline = [(10, 0), (10, 5), (5, 5), (5, 10), (0, 10), (0, 0)]    # from a corner whose fan crosses the notch
    n = len(outline)
    vertices = np.array([(x, y, z) for z in (0.0, 3.3) for x, y in outline])
    polygons = [list(range(n))[::-1], list(range(n, 2 * n))] + [[i, (i + 1) % n, n + (i + 1) % n, n + i]
                                                                  for i in range(n)]
    twin = trimesh.creation.extrude_polygon(shapely.geometry.Polygon(outline), 3.3)
    _write_obj(tmp_path / "twin.obj", twin)
    # OBJ as Blender writes it: texture and normal indices on each corner, the caps relative (negative)
    obj = [f"v {x} {y} {z}" for x, y, z in vertices] + ["vt 0 0", "vn 0 0 1"]
    obj += ["f " + " ".join(f"{i - 2 * n}/1/1" for i in p) if len(p) == n else "f " + " ".join(f"{i + 1}/1/1" for i in p)
            for p in polygons]
    (tmp_path / "slab.obj").write_text("o Slab\n" + "\n".join(obj) + "\n")
    (tmp_path / "slab.ply").write_bytes(_polygon_ply(vertices, polygons))
    table = "".join(f"{x} {y} {z}\n" for x, y, z in vertices) + "".join(f"{len(p)} {' '.join(map(str, p))}\n"
                                                                       for p in polygons)
    (tmp_path / "slab_ascii.ply").write_text(
        f"ply\nformat ascii 1.0\nelement vertex {len(vertices)}\nproperty float x\nproperty float y\n"
        f"property float z\nelement face {len(polygons)}\nproperty list uchar int vertex_indices\nend_header\n{table}")
    # trimesh could not read an OFF mixing a 6-gon with quads at all (a numpy TypeError)
    (tmp_path / "slab.off").write_text(f"OFF\n# an L-shaped block\n{len(vertices)} {len(polygons)} 0\n{table}")
    expected = {r: voxelize_house(load_house(tmp_path / "twin.obj", IngestConfig(up="z")), r).occ for r in (64, 512)}
    assert int(expected[64].sum()) == 735
    (tmp_path / "twin_ascii.ply").write_bytes(trimesh.exchange.ply.export_ply(twin, encoding="ascii"))  # one size
    for name in ("slab.obj", "slab.ply", "slab_ascii.ply", "slab.off", "twin_ascii.ply"):
        (part,) = load_parts(tmp_path / name, IngestConfig(up="z"))
        assert part.closed and np.isclose(part.mesh.area, twin.area) and np.isclose(part.mesh.volume, twin.volume)
        house = load_house(tmp_path / name, IngestConfig(up="z"))
        for resolution, occ in expected.items():
            assert np.array_equal(voxelize_house(house, resolution).occ, occ), (name, resolution)
    text = (tmp_path / "slab.off").read_text()
    for name, damaged, reason in (("cut.off", text[:-12], "fewer than the 8 faces"),
                                  ("index.off", text.replace("4 5 0 6 11", "4 5 0 6 99"), "refers to a vertex"),
                                  ("cut.ply", (tmp_path / "slab_ascii.ply").read_text()[:-12], "runs past the end"),
                                  ("long.ply", (tmp_path / "slab_ascii.ply").read_text() + "7\n", "the header describes")):
        (tmp_path / name).write_text(damaged)
        with pytest.raises(InputError, match=rf"{name}: not a readable (OFF|PLY) file \(ValueError: .*{reason}"):
            load_house(tmp_path / name)


def test_a_georeferenced_house_reads_as_its_twin_at_the_origin(tmp_path):
    """Models exported in survey coordinates (UTM, national grids) sit millions of metres from
    the origin, and every one was refused: "absurd coordinates (|x| up to 5.43e+06 m)". They
    read as their twin at the origin; single precision there costs detail, and the notes say
    so for a format that stores it."""
    from archcomplete.geometry.voxelize import voxelize_house

    house = box(0.125, 0.25, 0, 10.125, 8.25, 3)
    far = house.copy().apply_translation([512345.678, 5432101.234, 312.5])
    _write_obj(tmp_path / "local.obj", house)
    _write_obj(tmp_path / "utm.obj", far)
    local, utm = (load_house(tmp_path / n, IngestConfig(up="z")) for n in ("local.obj", "utm.obj"))
    assert np.array_equal(voxelize_house(utm, 64).occ, voxelize_house(local, 64).occ)
    assert np.array_equal(voxelize_house(utm, 512).occ, voxelize_house(local, 512).occ)
    assert not any("single precision" in note for note in utm.notes)             # OBJ is text, as written
    (tmp_path / "utm.stl").write_bytes(trimesh.exchange.stl.export_stl(far))
    (note,) = load_house(tmp_path / "utm.stl", IngestConfig(up="z")).warnings                  # voxelize says it
    assert note.startswith("coordinates reach 5.43e+06 m, stored in single precision, which is accurate there only "
                           "to 0.5 m")
    _write_obj(tmp_path / "corrupt.obj", house.copy().apply_translation([2e8, 0, 0]))
    with pytest.raises(InputError, match=r"corrupt.obj: absurd coordinates \(\|x\| up to 2e\+08 m\)"):
        load_house(tmp_path / "corrupt.obj")


def test_unit_override_and_plausibility(tmp_path):
    mm = box(0, 0, 0, 12000, 9000, 6000)
    _write_obj(tmp_path / "mm.obj", mm, header="# Rhino")
    with pytest.raises(InputError, match=r"mm.obj: house spans 1.2e\+04 m.*--unit mm"):
        load_parts(tmp_path / "mm.obj")
    parts = load_parts(tmp_path / "mm.obj", IngestConfig(unit="mm"))
    assert np.allclose(parts[0].mesh.extents, [12, 9, 6])
    assert len(load_parts(tmp_path / "mm.obj", IngestConfig(force=True))) == 1
    inches = box(0, 0, 0, 394, 315, 118)                  # 10 x 8 x 3 m in inches, SketchUp's unit
    _write_obj(tmp_path / "inches.obj", inches, header="# SketchUp")
    with pytest.raises(InputError, match=r"inches.obj: house spans 394 m, outside the plausible 2-200 m; is it in "
                                         r"inches \(10 m\) or centimetres \(3.94 m\)\? pass --unit in or --unit cm"):
        load_parts(tmp_path / "inches.obj")                # centimetres alone were suggested: a 3.9 m house
    tiny = box(0, 0, 0, 0.5, 0.4, 0.3)
    _write_obj(tmp_path / "tiny.obj", tiny, header="# Rhino")
    with pytest.raises(InputError, match="outside the plausible"):
        load_parts(tmp_path / "tiny.obj")


def test_repair_welds_split_vertices(tmp_path):
    # an STL-like box whose corners are written twice with 1e-7 m jitter: not closed as is
    m = box(0, 0, 0, 4, 3, 2.5)
    tris = m.vertices[m.faces].reshape(-1, 3)
    tris = tris + np.random.default_rng(0).uniform(-1e-7, 1e-7, tris.shape)
    faces = np.arange(len(tris)).reshape(-1, 3)
    assert not edges_balanced(faces)
    path = tmp_path / "jitter_wall.obj"
    lines = [f"v {x:.9f} {y:.9f} {z:.9f}" for x, y, z in tris] + [f"f {a+1} {b+1} {c+1}" for a, b, c in faces]
    path.write_text("# Rhino\n" + "\n".join(lines) + "\n")
    (part,) = load_parts(path)
    assert part.closed and part.repaired and part.faces == 12
    (raw,) = load_parts(path, IngestConfig(repair=False))
    assert not raw.closed and not raw.repaired


def test_each_mesh_format_reads(tmp_path):
    m = box(0, 0, 0, 6, 5, 3)
    for ext in ("ply", "stl", "off", "obj", "glb"):
        path = tmp_path / f"slab.{ext}"
        m.export(path)
        parts = load_parts(path, IngestConfig(up="z") if ext != "glb" else None)
        assert sum(p.faces for p in parts) == 12, ext
        assert all(p.closed for p in parts), ext


def _ifc_house(path, extra: bool) -> None:
    """A 8 x 6 m one-room house (4 walls, a slab) written with ifcopenshell; with ``extra`` also
    what a modeller's file holds that is not mass: a 30 m section box (IfcAnnotation), a proxy
    drawn only as a bounding Box, a virtual element and a space."""
    import ifcopenshell
    import ifcopenshell.api as api

    f = api.run("project.create_file", version="IFC4")
    project = api.run("root.create_entity", f, ifc_class="IfcProject", name="House")
    api.run("unit.assign_unit", f)
    model = api.run("context.add_context", f, context_type="Model")
    body = api.run("context.add_context", f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW",
                                   parent=model)
    bbox = api.run("context.add_context", f, context_type="Model", context_identifier="Box", target_view="MODEL_VIEW",
                                   parent=model)
    site = api.run("root.create_entity", f, ifc_class="IfcSite", name="Site")
    building = api.run("root.create_entity", f, ifc_class="IfcBuilding", name="Building")
    storey = api.run("root.create_entity", f, ifc_class="IfcBuildingStorey", name="Ground floor")
    api.run("aggregate.assign_object", f, relating_object=project, products=[site])
    api.run("aggregate.assign_object", f, relating_object=site, products=[building])
    api.run("aggregate.assign_object", f, relating_object=building, products=[storey])

    def element(cls, name, x, y, z, dx, dy, dz, context=body):
        e = api.run("root.create_entity", f, ifc_class=cls, name=name)
        rep = api.run("geometry.add_wall_representation", f, context=context, length=dx, height=dz, thickness=dy)
        api.run("geometry.assign_representation", f, product=e, representation=rep)
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        api.run("geometry.edit_object_placement", f, product=e, matrix=m)
        if cls == "IfcSpace":   # a spatial element: part of the storey, not contained in it
            api.run("aggregate.assign_object", f, relating_object=storey, products=[e])
        else:
            api.run("spatial.assign_container", f, relating_structure=storey, products=[e])

    element("IfcWall", "South", 0, 0, 0, 8, 0.3, 3)
    element("IfcWall", "North", 0, 5.7, 0, 8, 0.3, 3)
    element("IfcWall", "West", 0, 0.3, 0, 0.3, 5.4, 3)
    element("IfcWall", "East", 7.7, 0.3, 0, 0.3, 5.4, 3)
    element("IfcSlab", "Floor", 0, 0, -0.2, 8, 6, 0.2)
    if extra:
        element("IfcAnnotation", "Floor", -11, -12, -1, 30, 30, 30)     # a section box, named like mass
        element("IfcBuildingElementProxy", "Wall box", 0, 0, 0, 8, 6, 3, context=bbox)
        element("IfcVirtualElement", "Boundary", 0, 0, 0, 8, 6, 3)
        element("IfcSpace", "Living Room Floor", 0.3, 0.3, 0, 7.4, 5.4, 3)
    f.write(str(path))
    assert ifcopenshell.open(str(path)).by_type("IfcWall")


def test_ifc_elements_that_are_not_building_mass_are_dropped(tmp_path):
    """By class (an annotation named 'Floor', a virtual element, a space) and by
    representation (a proxy drawn only as a Box), not by name: the house voxelises exactly as
    the same house without them."""
    from archcomplete.geometry.voxelize import voxelize_parts

    plain, cluttered = tmp_path / "plain.ifc", tmp_path / "cluttered.ifc"
    _ifc_house(plain, extra=False)
    _ifc_house(cluttered, extra=True)
    house = load_house(cluttered)
    assert sorted(p.source_class for p in house.parts) == ["IfcSlab"] + ["IfcWall"] * 4
    assert any("IfcAnnotation 1" in n and "IfcBuildingElementProxy drawn as Box 1" in n and "IfcSpace 1" in n
               and "IfcVirtualElement 1" in n for n in house.notes), house.notes
    a, b = voxelize_parts(load_parts(plain), 128), voxelize_parts(house.parts, 128)
    assert np.array_equal(a.occ, b.occ) and np.allclose(a.origin_m, b.origin_m)
    # rooms stay void: the mass is a small fraction of the house's box (the 30 m box made it all)
    zyx = np.argwhere(b.occ)
    box_cells = np.prod(zyx.max(axis=0) - zyx.min(axis=0) + 1)
    assert b.occ.sum() / box_cells < 0.5
