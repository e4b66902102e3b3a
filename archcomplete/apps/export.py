"""Writing a voxel grid in the formats designers and analysts open: npz (the project's grid
file), Zarr (large results), MagicaVoxel .vox, meshes (GLB, OBJ, PLY: cubic voxel faces, or
smooth marching cubes), IFC4 for BIM tools (``ifc_export``), and PNG previews. Every writer
leaves either the whole file or nothing."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from archcomplete.errors import InputError, OptionError
from archcomplete.files import write_bytes_atomic
from archcomplete.geometry.design_frame import GLTF_EXTRAS_KEY, DesignFrame
from archcomplete.geometry.voxelize import VoxelGrid

SUFFIXES = (".npz", ".zarr", ".vox", ".glb", ".obj", ".ply", ".ifc", ".png")


NEEDS_MASS = (".vox", ".glb", ".obj", ".ply", ".ifc")   # a model or a surface: nothing to write for an empty grid


def check_grid_output(out: Path, *inputs: str | Path) -> None:
    """Refuse, before any work, an output that names no format written here, a place that
    cannot be written, or one of the ``inputs``. cleanup, decode and reconstruct wrote npz
    bytes under any name they were given: a MagicaVoxel user's ``clean.vox`` was a zip archive."""
    from archcomplete.files import check_output_place, refuse_overwriting_input

    if out.suffix.lower() not in SUFFIXES:
        raise OptionError(f"--out {out.name}: the output must end in {', '.join(SUFFIXES)}")
    check_output_place(out, folder=out.suffix.lower() == ".zarr", store=True)   # never into a store
    refuse_overwriting_input(out, *inputs)


def write_grid_output(grid: VoxelGrid, out: Path, source: str | Path, title: str = "") -> Path:
    """``grid`` written as ``out``'s suffix says (``check_grid_output`` has passed it)."""
    require_mass(grid, source, out.suffix)
    return export_grid(grid, out, source=str(source), title=title or str(source))


def require_mass(grid: VoxelGrid, source: str | Path, suffix: str) -> None:
    """Refuse, naming the input, an empty grid for a format that cannot hold one, before any
    other output is written (a command writing several files must not stop halfway)."""
    if suffix.lower() in NEEDS_MASS and not np.asarray(grid.occ).any():
        raise InputError(source, f"has no mass voxels: there is nothing to write as {suffix.lower()} (a grid file, "
                                 ".npz or .zarr, or a .png preview can hold an empty grid)")


# what an exported OBJ or PLY says of itself: neither format records an up axis, so the header
# says which it is, and ingest reads it (geometry/units.own_up_axis)
MESH_HEADERS = {"obj": "written by archcomplete: metres, Y up", "ply": "written by archcomplete: metres, Z up"}


def mesh_bytes(mesh, kind: str, frame: DesignFrame | None = None) -> bytes:
    """A mesh in metres, Z up, as a file of ``kind``, turned as the tools that open it expect:
    glb Y up, as the glTF specification has it (every glTF viewer stands a Z-up file on its
    side); obj Y up, as Blender, Maya and three.js take OBJ (Blender 3.4 stood a Z-up one
    on its side); ply as it is, Z up (Blender and MeshLab keep a PLY's axes).
    obj and ply say which in their ``MESH_HEADERS`` line. ``frame``: the design grid the mesh
    was drawn from, in the design's Z-up metres, recorded for ingest to voxelise it on
    (``geometry.design_frame``: a glb's asset extras, an obj's or ply's header)."""
    from archcomplete.geometry.units import Z_UP_TO_Y_UP

    if kind == "glb":
        def record(tree: dict) -> None:
            if frame is not None:
                tree.setdefault("asset", {}).setdefault("extras", {})[GLTF_EXTRAS_KEY] = frame.extras()
        return mesh.copy().apply_transform(Z_UP_TO_Y_UP).export(file_type="glb", tree_postprocessor=record)
    header = MESH_HEADERS[kind] if frame is None else f"{MESH_HEADERS[kind]}; {frame.text()}"
    if kind == "obj":
        from trimesh.exchange.obj import export_obj

        return export_obj(mesh.copy().apply_transform(Z_UP_TO_Y_UP), header=header).encode()
    data = mesh.export(file_type="ply")
    end = data.index(b"\n", data.index(b"\nformat ") + 1) + 1      # after the format line, as PLY wants
    return data[:end] + f"comment {header}\n".encode() + data[end:]


def export_grid(grid: VoxelGrid, out: str | Path, source: str = "", smooth: bool = False, title: str = "",
                provenance: dict | None = None) -> Path:
    """Write ``grid`` in the format ``out``'s suffix names; ``provenance`` (IFC only) are
    the properties that say where the design came from (``apps.provenance``)."""
    out = Path(out)
    suffix = out.suffix.lower()
    if suffix == ".npz":
        from archcomplete.voxels.npz import save_grid

        return save_grid(grid, out, source=source)
    if suffix == ".zarr":
        from archcomplete.store.detail import write_detail

        return write_detail(grid, out, source, {"upsamplers": [], "fusion": "none", "seed": 0, "levels": []})
    if suffix == ".vox":
        from archcomplete.formats.vox import write_vox

        occ = np.asarray(grid.occ, bool)
        if not occ.any():
            raise OptionError("an empty grid cannot be written as .vox (MagicaVoxel needs a model)")
        nz = np.argwhere(occ)
        lo, hi = nz.min(axis=0), nz.max(axis=0) + 1
        box = occ[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]   # wider than 256: tiles of one scene
        half = grid.resolution // 2   # placed from the cube's floor centre, for voxel_file to put back
        return write_vox(box, out, pitch_m=grid.pitch_m,    # the scale, which .vox has no field for
                         corner_xyz=(int(lo[2]) - half, int(lo[1]) - half, int(lo[0])))
    if suffix in (".glb", ".obj", ".ply"):
        from archcomplete.voxels.surface import smooth_mesh, voxel_mesh

        if not grid.occ.any():
            raise OptionError("an empty grid has no surface to export")
        mesh = (smooth_mesh if smooth else voxel_mesh)(grid.occ, grid.pitch_m, grid.origin_m)
        return write_bytes_atomic(out, mesh_bytes(mesh, suffix[1:], DesignFrame.of(grid)))
    if suffix == ".ifc":
        from archcomplete.formats.ifc_export import write_ifc

        return write_ifc(grid, out, provenance if provenance is not None else {"Source": source}).path
    if suffix == ".png":
        from archcomplete.voxels.preview import write_preview

        return write_preview(grid, out, title=title)
    raise OptionError(f"cannot write {out.name}: the output must end in {', '.join(SUFFIXES)}")
