"""IFC through ifcopenshell.geom: one part per product, tessellated in world coordinates.

ifcopenshell converts lengths to metres itself (the file's IfcUnitAssignment is honoured),
and subtracts openings from walls, so a dropped door leaves a real hole.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from archcomplete.geometry.labels import Labeller, ifc_class_label


@dataclass
class IfcShape:
    vertices: np.ndarray  # (n, 3) metres, world coordinates, Z up
    faces: np.ndarray
    ifc_class: str
    name: str
    global_id: str
    label: str


def read_ifc_file(path: Path, labeller: Labeller) -> tuple[list[IfcShape], str]:
    """All products with geometry, labelled; returns (shapes, schema). Raises on bad files."""
    import ifcopenshell
    import ifcopenshell.geom

    model = ifcopenshell.open(str(path))
    settings = ifcopenshell.geom.settings()
    settings.set(settings.USE_WORLD_COORDS, True)
    iterator = ifcopenshell.geom.iterator(settings, model, _threads())
    shapes: list[IfcShape] = []
    if iterator.initialize():
        while True:
            shape = iterator.get()
            verts = np.asarray(shape.geometry.verts, dtype=np.float64).reshape(-1, 3)
            faces = np.asarray(shape.geometry.faces, dtype=np.int64).reshape(-1, 3)
            element = model.by_id(shape.id)
            if len(faces):
                shapes.append(IfcShape(verts, faces, element.is_a(), element.Name or "",
                                       element.GlobalId, ifc_label(element, labeller)))
            if not iterator.next():
                break
    return shapes, model.schema


def ifc_label(element, labeller: Labeller) -> str:
    """Label from the class; generic classes (members, plates, proxies) ask their aggregate
    parents (an IfcMember inside an IfcWindow is window), then their names."""
    cls = element.is_a()
    if cls == "IfcSlab" and getattr(element, "PredefinedType", None) == "ROOF":
        return "roof"
    label = ifc_class_label(cls)
    if label is not None:
        return label
    parent = _aggregate_parent(element)
    while parent is not None:
        plabel = ifc_class_label(parent.is_a())
        if plabel is not None and parent.is_a() not in ("IfcSite",):
            return plabel
        parent = _aggregate_parent(parent)
    return labeller.from_names([getattr(element, "Name", None), getattr(element, "ObjectType", None)])


def _aggregate_parent(element):
    for rel in getattr(element, "Decomposes", None) or ():
        if rel.is_a("IfcRelAggregates"):
            return rel.RelatingObject
    return None


def _threads() -> int:
    """Tessellation threads: ``$ARCHCOMPLETE_IFC_THREADS``, else up to 4 of the cores."""
    env = os.environ.get("ARCHCOMPLETE_IFC_THREADS")
    return max(1, int(env)) if env else max(1, min(4, os.cpu_count() or 1))
