"""IFC through ifcopenshell.geom: one part per product, tessellated in world coordinates.

ifcopenshell converts lengths to metres itself (the file's IfcUnitAssignment is honoured),
and subtracts openings from walls, so a dropped door leaves a real hole.

A file that archcomplete wrote (``formats/ifc_export.py``) records the grid of the design it
came from in the ``ArchComplete_Design`` property set of its building: ``design_frame``
reads it, so the voxeliser can place the file on that grid instead of re-centring it.

Elements that are not building mass are never tessellated: the classes that only mark or
measure space (annotations such as a modeller's 30 m section box, grids, virtual elements,
spaces and zones, openings and voids) and any product drawn only as a non-body representation
(a bounding ``Box``, an ``Axis``, a ``FootPrint``, an ``Annotation``, ...). They are told by
class and by representation identifier, never by name, and counted in the house's notes.

The geometry kernel runs in a forked child process with a wall-clock limit
(``geometry/time_limited.py``): it can loop for hours on one boolean, or crash, and no
Python timeout reaches into its C++.
"""

from __future__ import annotations

import os
from collections import Counter
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numpy as np

from archcomplete.geometry.design_frame import DesignFrame
from archcomplete.geometry.labels import Labeller, ifc_class_label

DESIGN_PSET = "ArchComplete_Design"


@dataclass
class IfcShape:
    vertices: np.ndarray  # (n, 3) metres, world coordinates, Z up
    faces: np.ndarray
    ifc_class: str
    name: str
    global_id: str
    label: str


# classes (with their subtypes) whose instances are not building mass
NON_PHYSICAL_CLASSES = ("IfcAnnotation", "IfcGrid", "IfcVirtualElement", "IfcSpatialZone", "IfcSpace",
                        "IfcExternalSpatialElement", "IfcOpeningElement", "IfcVoidingFeature")
# representation identifiers (IFC4 §8.x "shape representation identifiers") that draw no mass
NON_MASS_REPRESENTATIONS = frozenset({"Box", "Axis", "FootPrint", "Annotation", "Plan", "Profile", "Reference",
                                      "Clearance", "CoG", "Lighting", "Survey"})


# a representation's geometric items once its mapped items are expanded: maps of maps each
# placed twice double with every level, and the geometry kernel makes every copy
MAX_PLACED_ITEMS = 1_000_000
MAX_MAP_DEPTH = 32


def check_mapped_items(model) -> None:
    """Refuse (``ValueError``) a file whose mapped representations expand past
    ``MAX_PLACED_ITEMS`` items or nest past ``MAX_MAP_DEPTH``: a 7 kB file of 30 maps, each
    placing the one below twice, is 2^30 solids, and the geometry iterator hung making them.
    Counted once per representation, so the check is as quick as reading the file."""
    counts: dict[int, int] = {}

    def items_of(rep, depth: int) -> int:
        if rep.id() in counts:
            return counts[rep.id()]
        if depth > MAX_MAP_DEPTH:
            raise ValueError(f"mapped representations nested more than {MAX_MAP_DEPTH} deep (a map of itself?)")
        total = 0
        for item in rep.Items or ():
            source = getattr(item, "MappingSource", None) if item.is_a("IfcMappedItem") else None
            total += items_of(source.MappedRepresentation, depth + 1) if source is not None else 1
            total = min(total, MAX_PLACED_ITEMS + 1)
        counts[rep.id()] = total
        return total

    for rep in model.by_type("IfcShapeRepresentation"):
        if items_of(rep, 0) > MAX_PLACED_ITEMS:
            raise ValueError(f"representation #{rep.id()} places more than {MAX_PLACED_ITEMS} geometric items "
                             "through its mapped items (maps of maps, each placed more than once)")


def non_physical_elements(model) -> dict:
    """{element: why} for every product with a representation that is not building mass: by
    class, or because all its representations are of non-mass kinds (identifier, else its
    context's identifier)."""
    out = {}
    for cls in NON_PHYSICAL_CLASSES:
        try:
            found = model.by_type(cls)
        except RuntimeError:   # a class the file's schema does not have (IfcSpatialZone in IFC2X3)
            continue
        for element in found:
            if getattr(element, "Representation", None) is not None:
                out[element] = element.is_a()
    for element in model.by_type("IfcProduct"):
        if element in out:
            continue
        shape = getattr(element, "Representation", None)
        reps = list(getattr(shape, "Representations", None) or ())
        kinds = {_representation_kind(r) for r in reps}
        if reps and kinds <= NON_MASS_REPRESENTATIONS:
            out[element] = f"{element.is_a()} drawn as {'/'.join(sorted(kinds))}"
    return out


def _representation_kind(rep) -> str | None:
    if getattr(rep, "RepresentationType", None) == "BoundingBox":
        return "Box"
    ident = getattr(rep, "RepresentationIdentifier", None)
    if not ident:
        ctx = getattr(rep, "ContextOfItems", None)
        ident = getattr(ctx, "ContextIdentifier", None)
    return ident


def read_ifc_file(path: Path, labeller: Labeller, time_limit_s: float | None = None
                  ) -> tuple[list[IfcShape], str, DesignFrame | None, Counter, list]:
    """All products with geometry that are building mass, labelled; returns (shapes, schema,
    the design frame the file records or None, the non-physical elements skipped, counted by
    reason, and the elements of building mass whose geometry could not be made). Raises on
    bad files; ``time_limit_s``: the geometry kernel's wall time, in a child process
    (``time_limited``), past which the file is refused (``GeometryKernelError``)."""
    import ifcopenshell
    import ifcopenshell.geom

    _check_complete(path)
    model = ifcopenshell.open(str(path))
    check_mapped_items(model)
    frame = design_frame(model)
    skip = non_physical_elements(model)
    # a file archcomplete wrote holds only boxes and triangulated face sets, which CGAL's simple
    # kernel tessellates exactly and 10-20x faster than OpenCASCADE (which every other file keeps)
    library = "cgal-simple" if frame is not None and ifcopenshell.geom.has_geometry_library("cgal-simple") \
        else "opencascade"
    tessellate = partial(_tessellated, model, library, list(skip))
    made = _time_limited(tessellate, time_limit_s) if time_limit_s is not None else tessellate()
    # in the file's order: the iterator's threads hand the shapes over as each one is done, so the
    # house's faces came in another order each time, and with them its surface samples and the
    # store's chunks (a store of the same IFC house was another store at every build)
    shapes = []
    for i in sorted(made):
        verts, faces = made[i]
        if len(faces):
            element = model.by_id(i)
            shapes.append(IfcShape(verts, faces, element.is_a(), element.Name or "", element.GlobalId,
                                   ifc_label(element, labeller)))
    # the iterator leaves out, with only a line in its own log, an element whose geometry it
    # cannot make (a zero-depth extrusion, a boolean that fails): a wall gone without a word
    unmade = [e for e in model.by_type("IfcProduct") if getattr(e, "Representation", None) is not None
              and e not in skip and e.id() not in made]
    return shapes, model.schema, frame, Counter(skip.values()), unmade


class GeometryKernelError(ValueError):
    """ifcopenshell's geometry kernel ran past its time limit on a file, or died on it."""


def _time_limited(tessellate, limit_s: float):
    """``tessellate()`` in a child process given ``limit_s`` seconds (in this process where
    there is no fork): a file the kernel loops on, or crashes on, is one refusal, not a build
    that never ends or a Python process gone."""
    from archcomplete.geometry.time_limited import (
        ChildRaised,
        KernelFailure,
        KernelTimeout,
        can_fork,
        run_time_limited,
    )

    if not can_fork():
        return tessellate()
    try:
        return run_time_limited(tessellate, limit_s)
    except KernelTimeout:
        raise GeometryKernelError(
            f"ifcopenshell's geometry kernel had not made its geometry after {limit_s:g} s and was stopped (it can "
            "loop on one boolean or swept solid); give it longer with max_geometry_s in a config file's [ingest] "
            "section") from None
    except ChildRaised as exc:      # as a failure in this process reads (ingest.load_house)
        raise GeometryKernelError(f"not a readable IFC file ({exc})") from None
    except KernelFailure as exc:
        raise GeometryKernelError(f"ifcopenshell's geometry kernel {exc}") from None


def _tessellated(model, library: str, exclude: list) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """{product id: (vertices in metres, world coordinates; triangles)} for every product
    the kernel makes geometry of, ``exclude`` left out."""
    import ifcopenshell.geom

    settings = ifcopenshell.geom.settings()
    settings.set(settings.USE_WORLD_COORDS, True)
    iterator = ifcopenshell.geom.iterator(settings, model, _threads(), geometry_library=library,
                                          exclude=exclude or None)
    made: dict[int, tuple[np.ndarray, np.ndarray]] = {}
    if iterator.initialize():
        while True:
            shape = iterator.get()
            made[shape.id] = (np.asarray(shape.geometry.verts, dtype=np.float64).reshape(-1, 3),
                              np.asarray(shape.geometry.faces, dtype=np.int64).reshape(-1, 3))
            if not iterator.next():
                break
    return made


def design_frame(model) -> DesignFrame | None:
    """The grid recorded in a building's ``ArchComplete_Design`` property set, when it is
    complete and sane (a positive voxel size, a finite origin); else None."""
    import ifcopenshell.util.element

    for building in model.by_type("IfcBuilding"):
        props = ifcopenshell.util.element.get_psets(building).get(DESIGN_PSET) or {}
        frame = DesignFrame.checked([props.get(k) for k in ("OriginX_m", "OriginY_m", "OriginZ_m")],
                                    props.get("VoxelSize_m"), props.get("Resolution"))
        if frame is not None:
            return frame
    return None


def _check_complete(path: Path) -> None:
    """A STEP file ends with END-ISO-10303-21; one cut short parses into a partial model that
    would silently lose elements, so it is refused."""
    from archcomplete.errors import InputError

    with open(path, "rb") as fh:
        head = fh.read(64)
        fh.seek(max(0, path.stat().st_size - 4096))
        tail = fh.read()
    if head.lstrip().upper().startswith(b"ISO-10303-21") and b"END-ISO-10303-21" not in tail.upper():
        raise InputError(path, "truncated: the IFC (STEP) file does not end with END-ISO-10303-21;")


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
