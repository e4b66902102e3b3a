"""Light mesh repair with pymeshlab: duplicate and near-duplicate vertices, null and
duplicate faces. Applied only to parts that are not closed, and kept only if it helps."""

from __future__ import annotations

import numpy as np
import pymeshlab
import trimesh

from archcomplete.geometry.part import edges_balanced

# Vertices closer than this (metres) are one vertex: exporters leave such cracks.
WELD_TOLERANCE_M = 1e-5


def repair_mesh(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Weld near-duplicate vertices and drop null and duplicate faces."""
    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(vertex_matrix=np.asarray(mesh.vertices, dtype=np.float64),
                               face_matrix=np.asarray(mesh.faces, dtype=np.int32)))
    ms.meshing_remove_duplicate_vertices()
    ms.meshing_merge_close_vertices(threshold=pymeshlab.PureValue(WELD_TOLERANCE_M))
    ms.meshing_remove_null_faces()
    ms.meshing_remove_duplicate_faces()
    m = ms.current_mesh()
    return trimesh.Trimesh(m.vertex_matrix(), m.face_matrix(), process=False)


def repaired_if_closes(mesh: trimesh.Trimesh) -> trimesh.Trimesh | None:
    """The repaired mesh if the repair makes it closed, else None (keep the original)."""
    if len(mesh.faces) == 0:
        return None
    fixed = repair_mesh(mesh)
    if len(fixed.faces) and edges_balanced(np.asarray(fixed.faces)):
        return fixed
    return None
