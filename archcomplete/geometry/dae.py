"""COLLADA (.dae) files, as SketchUp and its 3D Warehouse give house models.

pycollada parses the file; the scene is walked here. trimesh has a COLLADA loader, but it names
every mesh after its geometry's id (SketchUp's ``ID123``) and drops the node names that carry
the words (``Door``, ``Window``) the labels are read from, splits polygons into fans, and
leaves the file's unit and up axis unapplied (SketchUp writes inches and Z up). So here each
triangle set and polygon list under each node is a mesh named by its nearest named node, its
geometry and its material; polygons are split inside themselves (``geometry.polygons``); and
the vertices come back in metres, Z up, as the file's <asset> states them."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from archcomplete.geometry.mesh_io import RawMesh
from archcomplete.geometry.polygons import triangles_of
from archcomplete.geometry.units import Y_UP_TO_Z_UP

MAX_DEPTH = 64           # nodes within nodes, instance_node included: deeper is a cycle or hostile
MAX_VISITS = 250_000     # nodes placed, instances counted: 30 nodes each instancing the next twice are 2^30
_TO_Z_UP = {"Z_UP": np.eye(3), "Y_UP": Y_UP_TO_Z_UP[:3, :3]}   # y up turned as for glTF


@dataclass
class ColladaFile:
    meshes: list[RawMesh]  # in metres, Z up (not the file's frame, as mesh_io's are)
    unit_m: float          # metres per file unit (<unit meter=...>, 1 when absent)
    up_axis: str           # Y_UP (the default) or Z_UP


def read_collada(path: Path, max_faces: int) -> ColladaFile:
    """Every triangle mesh of the file's scene, placed, in metres and Z up. Refuses a file
    without a scene, nodes nested beyond MAX_DEPTH, and more than ``max_faces`` triangles."""
    import collada

    # a texture or material the file names but that is not beside it is common (the .dae sent
    # alone) and does not change the geometry; anything else wrong with the file is refused
    document = collada.Collada(str(path), ignore=[collada.common.DaeBrokenRefError])
    if document.scene is None:
        raise ValueError("no <scene> (the file instantiates no visual scene)")
    unit = float(document.assetInfo.unitmeter or 1.0)
    if not (np.isfinite(unit) and unit > 0):
        raise ValueError(f"a unit of {unit} m")
    up = str(document.assetInfo.upaxis or "Y_UP").upper()
    if up not in _TO_Z_UP:
        raise ValueError(f"up axis {up}, which this reader does not turn (Y_UP and Z_UP it does)")
    walker = _Walker(max_faces, unit * _TO_Z_UP[up])
    for node in document.scene.nodes:
        walker.visit(node, np.eye(4), "", 0)
    return ColladaFile(walker.meshes, unit, up)


class _Walker:
    def __init__(self, max_faces: int, to_metres_z_up: np.ndarray):
        self.max_faces, self.frame = max_faces, to_metres_z_up
        self.meshes: list[RawMesh] = []
        self.faces = self.visits = 0

    def visit(self, node, matrix: np.ndarray, name: str, depth: int) -> None:
        import collada

        if depth > MAX_DEPTH:
            raise ValueError(f"nodes nested more than {MAX_DEPTH} deep (an instance_node cycle?)")
        self.visits += 1
        if self.visits > MAX_VISITS:
            raise ValueError(f"the scene places more than {MAX_VISITS} nodes (nodes that instance a node "
                             "more than once, within each other)")
        if isinstance(node, collada.scene.GeometryNode):
            materials = {m.symbol: getattr(m.target, "name", None) or getattr(m.target, "id", "") or ""
                         for m in node.materials}
            for primitive in node.geometry.primitives:
                self._add(primitive, matrix, name, node.geometry, materials)
        elif isinstance(node, collada.scene.Node):                 # NodeNode (instance_node) too
            own = node.node.name if isinstance(node, collada.scene.NodeNode) else node.name
            for child in node.children or []:
                self.visit(child, matrix @ node.matrix, own or name, depth + 1)

    def _add(self, primitive, matrix: np.ndarray, name: str, geometry, materials: dict) -> None:
        import collada

        if not isinstance(primitive, (collada.triangleset.TriangleSet, collada.polylist.Polylist)):
            return                                                     # lines: no surface
        if not len(primitive.index):
            return
        vertices = np.asarray(primitive.vertex, np.float64).reshape(-1, 3)
        if isinstance(primitive, collada.triangleset.TriangleSet):
            faces = np.asarray(primitive.vertex_index, np.int64).reshape(-1, 3)
        else:                                                          # <polylist> and <polygons>
            flat = np.asarray(primitive.vertex_index, np.int64).reshape(-1)
            counts = np.asarray(primitive.vcounts, np.int64)
            if counts.sum() != len(flat) or (counts < 0).any():
                raise ValueError(f"geometry {geometry.id}: its polygon counts do not match its indices")
            faces = triangles_of(vertices, np.split(flat, np.cumsum(counts)[:-1]))
        if not len(faces):
            return
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"geometry {geometry.id}: an index beyond its {len(vertices)} vertices")
        self.faces += len(faces)
        if self.faces > self.max_faces:
            raise ValueError(f"more than {self.max_faces} triangles (instances counted)")
        placed = vertices @ matrix[:3, :3].T + matrix[:3, 3]
        self.meshes.append(RawMesh(placed @ self.frame.T, faces, name, geometry.name or geometry.id or "",
                                       materials.get(primitive.material, primitive.material or "") or ""))
