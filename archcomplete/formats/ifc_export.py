"""A voxel design back into BIM: an IFC4 file written with ifcopenshell's authoring API.

Project -> site -> building -> one ``IfcBuildingStorey`` per storey the slabs define
(``ifc_elements.storeys``), elevations in metres above the design cube's floor. The mass
is split into elements (``ifc_elements.split_elements``): horizontal plates as ``IfcSlab``,
vertical plates as ``IfcWall``, the rest as ``IfcBuildingElementProxy``, each contained in
its storey. An element that is one box is an ``IfcExtrudedAreaSolid`` (a rectangle extruded
up); any other is a closed ``IfcTriangulatedFaceSet``: the exact surface of its voxels,
coplanar faces merged, watertight (``voxels/merged_mesh.py``).

Where it sits: lengths are SI metres; the site is placed at the grid's ``origin_m``, so the
file overlays the house it came from; storeys, then elements, are placed relative to it,
every coordinate a whole number of voxels. The ``ArchComplete_Design`` property set (on
the building and shared by every element) records where the design came from (application,
run, seed, source) and its grid (voxel size, resolution, origin), which
``archcomplete voxelize`` honours, so voxelising the file at the design's resolution gives
the design back.
"""

from __future__ import annotations

import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from archcomplete.errors import OptionError
from archcomplete.files import replacing
from archcomplete.formats.ifc_elements import Element, SplitConfig, split_elements, storey_of, storeys
from archcomplete.geometry.ifc import DESIGN_PSET
from archcomplete.geometry.voxelize import VoxelGrid

IFC_CLASS = {"slab": "IfcSlab", "wall": "IfcWall", "proxy": "IfcBuildingElementProxy"}
PREDEFINED = {"slab": "FLOOR", "wall": "SOLIDWALL", "proxy": "ELEMENT"}
COLOURS = {"slab": (0.62, 0.64, 0.68), "wall": (0.92, 0.91, 0.88), "proxy": (0.80, 0.66, 0.50)}   # shading, RGB 0-1


@dataclass
class IfcSummary:
    path: Path
    storeys: list[float]                                   # elevations, metres
    elements: dict[str, int] = field(default_factory=dict)  # IFC class -> count
    extruded: int = 0                                      # boxes written as extruded solids
    triangles: int = 0                                     # in the triangulated face sets
    seconds: float = 0.0

    def line(self) -> str:
        counts = ", ".join(f"{n} {cls}" for cls, n in self.elements.items())
        return (f"{sum(self.elements.values())} elements ({counts}; {self.extruded} extruded boxes, "
                f"{self.triangles} triangles in face sets) on {len(self.storeys)} storeys in {self.seconds:.2f} s")


def write_ifc(grid: VoxelGrid, out: str | Path, provenance: dict | None = None,
              cfg: SplitConfig = SplitConfig()) -> IfcSummary:
    """Write ``grid`` as IFC4 to ``out`` (whole file or nothing); ``provenance`` adds
    properties (Application, Run, Seed, Source, ...) to the design's property set."""
    import ifcopenshell.api.aggregate
    import ifcopenshell.api.context
    import ifcopenshell.api.geometry
    import ifcopenshell.api.project
    import ifcopenshell.api.pset
    import ifcopenshell.api.root
    import ifcopenshell.api.spatial
    import ifcopenshell.api.style
    import ifcopenshell.api.unit

    t0 = time.monotonic()
    out = Path(out)
    occ = np.asarray(grid.occ, bool)
    if not occ.any():
        raise OptionError("an empty grid has no mass to write as IFC")
    pitch = float(grid.pitch_m)
    elements = split_elements(occ, pitch, cfg)
    levels = storeys(elements, pitch, cfg)
    api = ifcopenshell.api

    f = api.project.create_file(version="IFC4")
    project = api.root.create_entity(f, ifc_class="IfcProject", name="ArchComplete design")
    units = [api.unit.add_si_unit(f, unit_type=t) for t in ("LENGTHUNIT", "AREAUNIT", "VOLUMEUNIT", "PLANEANGLEUNIT")]
    api.unit.assign_unit(f, units=units)
    model = api.context.add_context(f, context_type="Model")
    body = api.context.add_context(f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW",
                                   parent=model)
    site = api.root.create_entity(f, ifc_class="IfcSite", name="Design site")
    building = api.root.create_entity(f, ifc_class="IfcBuilding", name="Design")
    api.aggregate.assign_object(f, products=[site], relating_object=project)
    api.aggregate.assign_object(f, products=[building], relating_object=site)
    site.ObjectPlacement = _placement(f, None, np.asarray(grid.origin_m, float))
    building.ObjectPlacement = _placement(f, site.ObjectPlacement, np.zeros(3))
    storey_entities = []
    for s in levels:
        e = api.root.create_entity(f, ifc_class="IfcBuildingStorey", name=f"Level {s.index}")
        e.Elevation = s.elevation_m
        e.ObjectPlacement = _placement(f, building.ObjectPlacement, np.array([0.0, 0.0, s.elevation_m]))
        storey_entities.append(e)
    api.aggregate.assign_object(f, products=storey_entities, relating_object=building)

    styles = {}
    for kind, (r, g, b) in COLOURS.items():
        styles[kind] = api.style.add_style(f, name=kind.capitalize())
        api.style.add_surface_style(f, style=styles[kind], ifc_class="IfcSurfaceStyleShading", attributes={
            "SurfaceColour": {"Name": None, "Red": r, "Green": g, "Blue": b}})

    counts: Counter = Counter()
    contained: dict[int, list] = {s.index: [] for s in levels}
    extruded = triangles = 0
    products = []
    for el in elements:
        cls = IFC_CLASS[el.kind]
        counts[cls] += 1
        name = f"{el.kind.capitalize()} {counts[cls]}" + (f" (along {el.axis})" if el.axis else "")
        product = api.root.create_entity(f, ifc_class=cls, name=name, predefined_type=PREDEFINED[el.kind])
        storey = storey_of(el, levels)
        lo = el.lo                                                   # [z, y, x] voxels
        local = np.array([lo[2], lo[1], lo[0] - storey.level], float) * pitch
        product.ObjectPlacement = _placement(f, storey_entities[storey.index].ObjectPlacement, local)
        items, kind, n = _body_items(f, el, pitch)
        extruded += len(items) if kind == "SweptSolid" else 0
        triangles += n
        rep = f.create_entity("IfcShapeRepresentation", ContextOfItems=body, RepresentationIdentifier="Body",
                              RepresentationType=kind, Items=items)
        api.geometry.assign_representation(f, product=product, representation=rep)
        api.style.assign_representation_styles(f, shape_representation=rep, styles=[styles[el.kind]])
        contained[storey.index].append(product)
        products.append(product)
    for s in levels:
        if contained[s.index]:
            api.spatial.assign_container(f, products=contained[s.index], relating_structure=storey_entities[s.index])

    pset = api.pset.add_pset(f, product=building, name=DESIGN_PSET)
    api.pset.edit_pset(f, pset=pset, properties=design_properties(grid, provenance))
    if products:
        api.pset.assign_pset(f, products=products, pset=pset)
    _write_atomic(f, out)
    return IfcSummary(out, [s.elevation_m for s in levels], dict(sorted(counts.items())), extruded, triangles,
                      time.monotonic() - t0)


def design_properties(grid: VoxelGrid, provenance: dict | None) -> dict:
    """The design's property set: its grid (what ``voxelize`` honours) and provenance."""
    from archcomplete import __version__

    origin = np.asarray(grid.origin_m, float)
    props = {"VoxelSize_m": float(grid.pitch_m), "Resolution": int(grid.resolution),
             "DesignSpace_m": float(grid.pitch_m * grid.resolution),
             "OriginX_m": float(origin[0]), "OriginY_m": float(origin[1]), "OriginZ_m": float(origin[2]),
             "MassVoxels": int(np.count_nonzero(grid.occ)), "Axes": "x, y, z metres, z up; grid [z, y, x]",
             "Writer": f"archcomplete {__version__}"}
    for key, value in (provenance or {}).items():
        if value is None or value == "":
            continue
        props[key] = value if isinstance(value, (bool, int, float)) else str(value)
    return props


def _placement(f, rel_to, xyz: np.ndarray):
    """An ``IfcLocalPlacement`` at ``xyz`` (metres) relative to ``rel_to`` (None: the world),
    axes unrotated: written as given, so whole voxels stay whole."""
    point = f.create_entity("IfcCartesianPoint", Coordinates=[float(v) for v in xyz])
    return f.create_entity("IfcLocalPlacement", PlacementRelTo=rel_to,
                           RelativePlacement=f.create_entity("IfcAxis2Placement3D", Location=point))


def _box_solid(f, lo: np.ndarray, hi: np.ndarray, pitch: float):
    """The box [lo, hi) ([z, y, x] voxels, relative to the element's placement): its
    footprint rectangle extruded up by its height."""
    z0, y0, x0 = (np.asarray(lo) * pitch).tolist()
    dz, dy, dx = ((np.asarray(hi) - np.asarray(lo)) * pitch).tolist()
    profile = f.create_entity(
        "IfcRectangleProfileDef", ProfileType="AREA", XDim=dx, YDim=dy,
        Position=f.create_entity("IfcAxis2Placement2D",
                                 Location=f.create_entity("IfcCartesianPoint", Coordinates=[dx / 2, dy / 2])))
    return f.create_entity(
        "IfcExtrudedAreaSolid", SweptArea=profile, Depth=dz,
        Position=f.create_entity("IfcAxis2Placement3D",
                                 Location=f.create_entity("IfcCartesianPoint", Coordinates=[x0, y0, z0])),
        ExtrudedDirection=f.create_entity("IfcDirection", DirectionRatios=[0.0, 0.0, 1.0]))


def _body_items(f, el: Element, pitch: float) -> tuple[list, str, int]:
    """(representation items, representation type, triangles) of an element, in its own
    frame (its min corner at 0): one box is an extruded solid; any other shape the closed
    triangulated surface of its voxels, coplanar faces merged (``merged_voxel_mesh``)."""
    from archcomplete.voxels.merged_mesh import merged_voxel_mesh

    local = el.boxes - np.concatenate([el.lo, el.lo])
    if el.is_box:
        return [_box_solid(f, local[0, :3], local[0, 3:], pitch)], "SweptSolid", 0
    occ = np.zeros(tuple(int(v) for v in local[:, 3:].max(axis=0)), bool)
    for z0, y0, x0, z1, y1, x1 in local.tolist():
        occ[z0:z1, y0:y1, x0:x1] = True
    verts, faces = merged_voxel_mesh(occ)
    coords = f.create_entity("IfcCartesianPointList3D", CoordList=(verts * pitch).tolist())
    item = f.create_entity("IfcTriangulatedFaceSet", Coordinates=coords, Closed=True, CoordIndex=(faces + 1).tolist())
    return [item], "Tessellation", len(faces)


def _write_atomic(f, out: Path) -> None:
    with replacing(out, suffix=".tmp.ifc") as tmp:   # ifcopenshell picks the format by the suffix
        f.write(str(tmp))
