"""A labelled part of a house: one mesh in metres, Z up, with a canonical label."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:   # only a type here: importing trimesh costs every command ~2 s at startup
    import trimesh

LABELS: tuple[str, ...] = (
    "wall", "slab", "roof", "stair", "column", "beam", "railing", "furniture",
    "door", "window", "ground", "space", "opening", "other",
)

# The paper drops openings (doors, windows) and the ground; IFC adds spaces and opening solids.
DEFAULT_DROP: frozenset[str] = frozenset({"door", "window", "ground", "space", "opening"})


@dataclass(eq=False)
class Part:
    """One part of a house.

    ``mesh`` is in metres with Z up. ``name`` is the source's own name (node, group,
    material or IFC Name), ``label`` one of :data:`LABELS`. ``repaired`` says whether a
    light pymeshlab repair made the part closed.
    """

    mesh: trimesh.Trimesh
    label: str
    name: str
    source_class: str = ""
    repaired: bool = False
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.label not in LABELS:
            raise ValueError(f"unknown label {self.label!r}; expected one of {', '.join(LABELS)}")

    @property
    def faces(self) -> int:
        return int(len(self.mesh.faces))

    @cached_property
    def triangles(self) -> np.ndarray:
        """(n, 3, 3) float64 vertex coordinates per face. Parts are not mutated after
        construction, so this (like ``closed``) is computed once."""
        return np.ascontiguousarray(self.mesh.vertices.view(np.ndarray)[self.mesh.faces.view(np.ndarray)],
                                    dtype=np.float64)

    @cached_property
    def closed(self) -> bool:
        """True when every directed edge is matched by its reverse (an oriented 2-cycle).

        This, not trimesh's stricter ``is_watertight``, is what a winding-number fill needs:
        a union of closed boxes that share edges is still closed here.
        """
        return edges_balanced(np.asarray(self.mesh.faces))

    @cached_property
    def orientation(self) -> int:
        """+1 if the closed surface's normals point outwards (positive volume), else -1."""
        return 1 if signed_volume(self.mesh) >= 0 else -1


def edges_balanced(faces: np.ndarray) -> bool:
    """Whether the multiset of directed edges equals the multiset of reversed edges."""
    if len(faces) == 0:
        return False
    f = faces.astype(np.int64)
    a = f[:, [0, 1, 2]].ravel()
    b = f[:, [1, 2, 0]].ravel()
    n = int(f.max()) + 1
    return bool(np.array_equal(np.sort(a * n + b), np.sort(b * n + a)))


def signed_volume(mesh: trimesh.Trimesh) -> float:
    """Signed volume by the divergence theorem (negative for inward normals)."""
    tri = np.asarray(mesh.vertices, dtype=np.float64)[np.asarray(mesh.faces)]
    if len(tri) == 0:
        return 0.0
    tri = tri - tri.reshape(-1, 3).mean(axis=0)
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)
