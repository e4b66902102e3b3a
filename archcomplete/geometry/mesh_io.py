"""Mesh formats through trimesh: OBJ (objects, groups, materials), glTF/GLB (nodes), PLY,
STL and OFF. Returns raw named meshes in the file's own frame; ingest does units and axes."""

from __future__ import annotations

import io
import logging
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import trimesh
import trimesh.resolvers

from archcomplete.errors import InputError
from archcomplete.geometry.design_frame import GLTF_EXTRAS_KEY, DesignFrame
from archcomplete.geometry.gltf_instances import (
    EXTENSION,
    GLB_JSON_CHUNK,
    GltfBuffers,
    TooManyInstances,
    instance_matrices,
    instancing_by_node,
)
from archcomplete.geometry.gltf_positions import normalised_positions, with_float_positions
from archcomplete.geometry.polygons import fan, triangulate

# trimesh logs what it recovers from (a face normal it could not read, a texture not found) as
# warnings with tracebacks; with no handler configured Python printed them on the console, a
# screen of traceback above a house that read well. A handler the user sets up still gets them.
logging.getLogger("trimesh").addHandler(logging.NullHandler())

MESH_SUFFIXES = (".obj", ".gltf", ".glb", ".ply", ".stl", ".off")
Y_UP_FORMATS = (".gltf", ".glb")  # Y-up by the glTF specification


@dataclass
class RawMesh:
    """A mesh as the file has it, with every name the file gives it."""

    vertices: np.ndarray  # (n, 3) float64, file frame and unit
    faces: np.ndarray     # (m, 3) int64
    node: str
    geometry: str
    material: str


def check_stl_size(path: Path) -> None:
    """A binary STL's header counts its triangles (50 bytes each after an 84-byte header);
    one whose count does not match its size, and that is not ASCII, is cut short or hostile."""
    size = path.stat().st_size
    with open(path, "rb") as fh:
        head = fh.read(84)
    if len(head) < 84:
        if not head.lstrip().lower().startswith(b"solid"):
            raise ValueError(f"{size} bytes is shorter than a binary STL header")
        return
    (count,) = np.frombuffer(head[80:84], "<u4")
    if 84 + 50 * int(count) == size or head.lstrip().lower().startswith(b"solid"):
        return
    raise ValueError(f"the binary header claims {int(count)} triangles ({84 + 50 * int(count)} bytes), "
                     f"the file has {size} bytes (truncated?)")


# what a glTF may require that this reader reads: Draco-compressed and quantised geometry
# (trimesh decodes Draco with DracoPy; geometry.gltf_positions), GPU instances
# (geometry.gltf_instances), hidden nodes (hidden_nodes), and what changes only materials,
# textures and lights
READ_GLTF_EXTENSIONS = ("KHR_draco_mesh_compression", "KHR_mesh_quantization", "EXT_mesh_gpu_instancing",
                        "KHR_node_visibility")
VISIBILITY = "KHR_node_visibility"
INERT_GLTF_PREFIXES = ("KHR_materials_", "KHR_texture_", "EXT_texture_", "MSFT_texture_", "KHR_lights_")


def gltf_tree(path: Path) -> dict | None:
    """The JSON of a .gltf or .glb; None when it cannot be read here (trimesh then says what
    is wrong with the file)."""
    import json
    import struct

    try:
        with open(path, "rb") as fh:
            if path.suffix.lower() == ".glb":
                magic, _, _, length, kind = struct.unpack("<4sIIII", fh.read(20))
                if magic != b"glTF" or kind != GLB_JSON_CHUNK or length > path.stat().st_size:
                    return None
                text = fh.read(length)
            else:
                text = fh.read()
        tree = json.loads(text)
    except (OSError, ValueError, RecursionError, struct.error):
        return None
    return tree if isinstance(tree, dict) else None


def _extensions(tree: dict) -> tuple[list[str], list[str]]:
    """(extensionsUsed, extensionsRequired) of a glTF's JSON."""
    used, required = tree.get("extensionsUsed", []), tree.get("extensionsRequired", [])
    return ([str(e) for e in used] if isinstance(used, list) else [],
            [str(e) for e in required] if isinstance(required, list) else [])


def check_gltf_extensions(path: Path, tree: dict) -> None:
    """Refuse a glTF that requires an extension this reader cannot decode, as the glTF
    specification has a loader do. trimesh read the geometry of a Draco-compressed file
    (Sketchfab's, Blender's with compression) as zeros without DracoPy, and that of a
    meshopt-compressed one (gltfpack -c) as garbage: "house spans 0 m" told nobody why."""
    used, required = _extensions(tree)
    unknown = [e for e in required if e not in READ_GLTF_EXTENSIONS and not e.startswith(INERT_GLTF_PREFIXES)]
    if unknown:
        raise InputError(path, f"requires the glTF extension{'s' if len(unknown) > 1 else ''} {', '.join(unknown)}, "
                               "which this reader cannot decode; export the file without it (no mesh compression)")
    if "KHR_draco_mesh_compression" in used + required:
        try:
            import DracoPy  # noqa: F401
        except ImportError:
            raise InputError(path, "its geometry is Draco-compressed and DracoPy, which decodes it, is not installed "
                                   "(pip install DracoPy)") from None


_TRIANGLE_FAN = 6


def check_gltf_primitives(path: Path, tree: dict) -> None:
    """Refuse a glTF drawing a mesh as a TRIANGLE_FAN, which trimesh skips without a word
    (it reads triangles and strips): a wall so drawn was left out of the house unseen."""
    meshes = tree.get("meshes", [])
    fans = [str(mesh.get("name", f"mesh {i}")) for i, mesh in enumerate(meshes if isinstance(meshes, list) else [])
            if isinstance(mesh, dict) and any(isinstance(p, dict) and p.get("mode") == _TRIANGLE_FAN
                                              for p in mesh.get("primitives", []) or [])]
    if fans:
        named = ", ".join(fans[:3]) + (" ..." if len(fans) > 3 else "")
        raise InputError(path, f"draws {len(fans)} mesh{'es' if len(fans) > 1 else ''} ({named}) as TRIANGLE_FAN, "
                               f"which this reader does not read; export {'them' if len(fans) > 1 else 'it'} as triangles")


def hidden_nodes(scene: trimesh.Scene) -> set[str]:
    """The graph nodes a glTF hides (``KHR_node_visibility``, visible false), with every node
    below them. Left out as the editors' hidden layers are (Godot marks hidden nodes so, and
    requires the extension); trimesh keeps a node's extensions on the graph edge into it."""
    hidden = set()
    for (_, child), data in scene.graph.transforms.edge_data.items():
        extensions = (data.get("metadata") or {}).get("gltf_extensions")
        visibility = extensions.get(VISIBILITY) if isinstance(extensions, dict) else None
        if isinstance(visibility, dict) and visibility.get("visible") is False:
            hidden.add(child)
    for node in list(hidden):
        hidden.update(scene.graph.transforms.successors(node))
    return hidden


def recorded_frame(path: Path, gltf: dict | None = None) -> DesignFrame | None:
    """The design grid a mesh file archcomplete wrote records (``geometry.design_frame``):
    a glTF's asset extras (``gltf``: its JSON), an OBJ's or PLY's header comment; None for
    any other file."""
    suffix = path.suffix.lower()
    if suffix in Y_UP_FORMATS:
        asset = (gltf or {}).get("asset")
        extras = asset.get("extras") if isinstance(asset, dict) else None
        return DesignFrame.from_extras(extras.get(GLTF_EXTRAS_KEY)) if isinstance(extras, dict) else None
    if suffix not in (".obj", ".ply"):
        return None
    try:
        with open(path, "rb") as fh:
            head = fh.read(2048).decode("latin-1")
    except OSError:
        return None
    # only in a header that names archcomplete as its writer: a frame is ours or none
    lines = [ln for ln in head.splitlines()[:8] if "written by archcomplete" in ln]
    return DesignFrame.from_text(lines[0]) if lines else None


def read_mesh_file(path: Path, max_faces: int = 20_000_000) -> tuple[list[RawMesh], DesignFrame | None]:
    """Every triangle mesh in the file, node transforms (and a glTF's GPU instances) applied,
    and the design grid the file records when archcomplete wrote it (``recorded_frame``).
    Raises on bad files, and before copying instances beyond ``max_faces`` triangles."""
    suffix = path.suffix.lower()
    if suffix == ".stl":
        check_stl_size(path)
    gltf = gltf_tree(path) if suffix in Y_UP_FORMATS else None   # read once: a .gltf may embed its buffers
    if gltf is not None:
        check_gltf_extensions(path, gltf)
        check_gltf_primitives(path, gltf)
    kwargs = {"process": False}
    if suffix == ".obj":
        # a part per object (o), group (g) and material (usemtl) run, each named by them. The
        # keyword is split_objects: trimesh took the old split_object without a word and split
        # by material alone, so Blender's objects (Door, Wall_South) all took the first one's
        # name, or, with no usemtl, became one part, and a door was voxelised with the walls
        kwargs.update(split_objects=True, split_groups=True, group_material=True)
    if suffix == ".obj":
        scene = _load_obj_scene(path, kwargs)
    elif gltf is not None and (quantised := normalised_positions(gltf)):
        scene = trimesh.load_scene(io.BytesIO(with_float_positions(path, gltf, quantised)), file_type=suffix[1:],
                                   resolver=trimesh.resolvers.FilePathResolver(str(path)), process=False)
    else:
        scene = _load_scene(path, kwargs)
    instanced = instancing_by_node(scene) if gltf is not None else {}
    hidden = hidden_nodes(scene) if gltf is not None else set()
    buffers = GltfBuffers(path, gltf) if instanced and gltf is not None else None
    out: list[RawMesh] = []
    faces_read = 0
    for node in scene.graph.nodes_geometry:
        if node in hidden:
            continue
        transform, gname = scene.graph[node]
        geom = scene.geometry[gname]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        vertices = np.asarray(geom.vertices, dtype=np.float64)
        faces = np.asarray(geom.faces, dtype=np.int64)
        if buffers is not None and node in instanced:
            too_many = InputError(path, f"its {EXTENSION} instances hold more than {max_faces} triangles")
            try:   # counted from the claim, before the placements are made
                placements = instance_matrices(buffers, instanced[node], (max_faces - faces_read) // len(faces))
            except TooManyInstances:
                raise too_many from None
            faces_read += len(placements) * len(faces)
            if faces_read > max_faces:
                raise too_many
            vertices, faces = _copies(vertices, faces, placements)
        if transform is not None and not np.allclose(transform, np.eye(4)):
            vertices = trimesh.transform_points(vertices, transform)
        material = getattr(getattr(geom.visual, "material", None), "name", None) or ""
        out.append(RawMesh(vertices, faces, str(node), str(gname), str(material)))
    if hidden and not out and scene.graph.nodes_geometry:
        raise InputError(path, f"every mesh is hidden ({VISIBILITY}): nothing is shown to voxelise")
    return out, recorded_frame(path, gltf)


def _load_scene(path: Path, kwargs: dict) -> trimesh.Scene:
    """trimesh's scene of the file, but for polygon files trimesh splits into fans that a
    concave polygon overflows, or cannot read: an OFF (``geometry.off_polygons``), an ASCII
    PLY, and a binary PLY of polygons of mixed sizes, which trimesh refuses ("PLY is
    unexpected length!") (``geometry.ply_polygons``)."""
    from archcomplete.geometry.off_polygons import read_off
    from archcomplete.geometry.ply_polygons import is_ascii_ply, read_polygon_ply

    suffix = path.suffix.lower()
    if suffix == ".off":
        return _one_mesh_scene(path, *read_off(path))
    if suffix == ".ply" and is_ascii_ply(path):
        return _one_mesh_scene(path, *read_polygon_ply(path))
    try:
        return trimesh.load_scene(str(path), **kwargs)
    except ValueError as exc:
        if suffix != ".ply" or "unexpected length" not in str(exc):
            raise
    return _one_mesh_scene(path, *read_polygon_ply(path))


def _one_mesh_scene(path: Path, vertices: np.ndarray, faces: np.ndarray) -> trimesh.Scene:
    """A scene of one mesh named after its file, as trimesh names the mesh of a PLY or OFF."""
    scene = trimesh.Scene()
    scene.add_geometry(trimesh.Trimesh(vertices, faces, process=False), geom_name=path.name, node_name=path.name)
    return scene


def _copies(vertices: np.ndarray, faces: np.ndarray, placements: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """One mesh of the copies of (vertices, faces), one per (4, 4) placement."""
    homogeneous = np.hstack([vertices, np.ones((len(vertices), 1))])
    copies = np.einsum("kij,nj->kni", placements[:, :3, :], homogeneous).reshape(-1, 3)
    offsets = (np.arange(len(placements)) * len(vertices))[:, None, None]
    return copies, (faces[None] + offsets).reshape(-1, 3)


_USEMTL = re.compile(r"^usemtl[ \t]+(\S.*?)[ \t]*\r?$", re.MULTILINE)
_NEWMTL = re.compile(r"^newmtl[ \t]+(\S.*?)[ \t]*\r?$", re.MULTILINE)
_NAMES_MTL = "archcomplete-usemtl-names.mtl"


def _load_obj_scene(path: Path, kwargs: dict) -> trimesh.Scene:
    """An OBJ's concave polygons are split inside themselves (``_concave_polygons_split``), and
    its parts keep the material names its ``usemtl`` lines give them, with or without its
    .mtl file. Without one (a user sends only the .obj, very often) trimesh named every
    material ``material_0``, so doors, windows and the ground went unrecognised and were
    voxelised with the house. The names are in the OBJ itself: a material its .mtl lacks (or
    every one, when there is no .mtl) is given to trimesh as a plain one of that name."""
    text = path.read_bytes().decode("utf-8", errors="replace")
    used = list(dict.fromkeys(_USEMTL.findall(text)))
    split = _concave_polygons_split(text)
    if not used and split is None:
        return trimesh.load_scene(str(path), **kwargs)
    text = text if split is None else split
    if used and not re.search(r"^mtllib[ \t]", text, re.MULTILINE):
        text = f"mtllib {_NAMES_MTL}\n" + text
    return trimesh.load_scene(io.BytesIO(text.encode()), file_type="obj", resolver=_NamedMaterials(path, used),
                              **kwargs)


# polygons of five or more corners: trimesh splits a quad across the diagonal from its first
# corner, which fails only for a dart-shaped quad (rare in buildings), and checking every quad
# of a 500k-quad OBJ cost 9 times its read
# (searched in "\n" + text: a pattern that starts with a literal scans several times faster than ^)
_NGON_LINE = re.compile(r"\nf(?:[ \t]+\S+){4}[ \t]+\S[^\n\r]*")
_VERTEX_LINE = re.compile(r"^v[ \t]+(\S+)[ \t]+(\S+)[ \t]+(\S+)", re.MULTILINE)


def _concave_polygons_split(text: str) -> str | None:
    """The OBJ with each concave polygon's line replaced by lines of its triangles
    (``geometry.polygons``), where trimesh would have made a fan that covers more than the
    polygon; None when it has none, or has a line that trimesh rather than this should judge."""
    ngons = [(match.start(), match.end() - 1, match.group().split()[1:]) for match in _NGON_LINE.finditer("\n" + text)]
    if not ngons:
        return None
    found = list(_VERTEX_LINE.finditer(text))
    try:
        vertices = np.array([match.groups() for match in found], np.float64).reshape(-1, 3)
        starts = np.array([match.start() for match in found], np.int64)
        polygons = []
        for start, _, corners in ngons:
            ids = np.array([int(w.split("/")[0]) for w in corners], np.int64)
            seen = int(np.searchsorted(starts, start)) if (ids < 0).any() else 0
            polygons.append(np.where(ids > 0, ids - 1, seen + ids))   # OBJ counts from 1, or back from -1
            if (ids == 0).any() or polygons[-1].min() < 0 or polygons[-1].max() >= len(vertices):
                return None
    except ValueError:
        return None
    pieces, done = [], 0
    for (start, end, corners), local in zip(ngons, triangulate(vertices, polygons)):
        if not np.array_equal(local, fan(len(corners))):
            pieces += [text[done:start], "\n".join("f " + " ".join(corners[i] for i in tri) for tri in local)]
            done = end
    return "".join(pieces + [text[done:]]) if pieces else None


class _NamedMaterials(trimesh.resolvers.FilePathResolver):
    """The files beside an OBJ, its .mtl completed by a plain material of every name it uses."""

    def __init__(self, path: Path, used: list[str]):
        super().__init__(str(path))
        self.used = used

    def get(self, name: str) -> bytes:
        if not name.lower().endswith(".mtl"):
            return super().get(name)
        try:
            mtl = super().get(name).decode("utf-8", errors="replace")
        except Exception:   # missing or unreadable: the names alone
            mtl = ""
        defined = set(_NEWMTL.findall(mtl))
        plain = "".join(f"\nnewmtl {m}\nKd 0.8 0.8 0.8\n" for m in self.used if m not in defined)
        return (mtl + plain).encode()
