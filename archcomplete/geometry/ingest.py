"""``load_parts(path)``: any supported house file to labelled parts in metres, Z up.

Every failure, from a parser's exception to NaN vertices, becomes one ``InputError`` line
naming the file and the reason.
"""

from __future__ import annotations

import re
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import trimesh

from archcomplete.errors import InputError
from archcomplete.files import sha256_of
from archcomplete.geometry.design_frame import DesignFrame
from archcomplete.geometry.ifc import GeometryKernelError, read_ifc_file
from archcomplete.geometry.ifc_zip import IFCZIP_SUFFIX, unzipped_ifc
from archcomplete.geometry.ingest_config import IngestConfig
from archcomplete.geometry.labels import Labeller
from archcomplete.geometry.mesh_io import MESH_SUFFIXES, Y_UP_FORMATS, RawMesh, read_mesh_file
from archcomplete.geometry.part import Part
from archcomplete.geometry.repair import repaired_if_closes
from archcomplete.geometry.units import (
    Y_UP_TO_Z_UP,
    check_plausible_extent,
    guess_up_axis,
    own_up_axis,
    unit_scale,
)

COLLADA_SUFFIX = ".dae"
SUPPORTED_SUFFIXES = MESH_SUFFIXES + (COLLADA_SUFFIX, ".ifc", IFCZIP_SUFFIX)
# beyond this a coordinate is corrupt, whatever the unit. Georeferenced models are not: national
# grids and UTM put houses at up to 1e7 m (a UTM northing south of the equator), Earth-centred
# coordinates (3D Tiles) at 6.4e6 m; at 1e6 every such file was refused as absurd
ABSURD_COORDINATE_M = 1e8
# single precision is accurate to 1 cm only up to about 1.3e5 m: beyond, say what it costs
FLOAT32_NOTE_M = 1.3e5
FLOAT32_FORMATS = (".glb", ".gltf", ".stl", ".ply")   # binary ones store float32 (a PLY may say double)


@dataclass
class House:
    """The parts of one file, with how they were read."""

    path: Path
    parts: list[Part]
    sha256: str
    unit: str
    up: str
    notes: list[str] = field(default_factory=list)
    design_frame: DesignFrame | None = None   # the grid a file archcomplete wrote records (IFC, glTF, OBJ, PLY)
    # the notes that say the grid will lack something the file holds (geometry that could not be
    # made, precision lost): ``voxelize`` prints these, ``parts`` every note
    warnings: list[str] = field(default_factory=list)


def house_files(folder: str | Path) -> list[Path]:
    """Every file under ``folder`` (recursively) in a supported format, sorted."""
    return sorted(p for p in Path(folder).rglob("*") if p.is_file() and p.suffix.lower() in SUPPORTED_SUFFIXES)


def house_sources(sources: Sequence[str | Path]) -> list[Path]:
    """Files as given, folders expanded to their house files (``house_files``); a file named
    twice (a folder and a file in it, or the same path twice) is one source. A folder without
    a house file is refused in one line, naming what it holds: a folder of .vox models or a
    mistyped one would otherwise add nothing, silently. So is a path that does not exist:
    ``data build`` recorded a mistyped one as its source's failure in a store built without it."""
    out: list[Path] = []
    seen: set[Path] = set()
    for s in map(Path, sources):
        if not s.exists():
            raise InputError(s, "no such file or folder")
        found = house_files(s) if s.is_dir() else [s]
        if s.is_dir() and not found:
            others = Counter(p.suffix.lower() or "(no suffix)" for p in s.rglob("*") if p.is_file())
            if not others:
                raise InputError(s, "the folder is empty: give house files or folders of them")
            held = ", ".join(f"{n} {suffix}" for suffix, n in others.most_common(4)) + (" ..." if len(others) > 4
                                                                                       else "")
            raise InputError(s, f"the folder holds no house file ({', '.join(SUPPORTED_SUFFIXES)}), only {held}")
        for path in found:
            key = path.resolve()
            if key not in seen:
                seen.add(key)
                out.append(path)
    return out


def load_parts(path: str | Path, config: IngestConfig | None = None) -> list[Part]:
    """Labelled parts of a house file (OBJ, glTF/GLB, PLY, STL, OFF, IFC)."""
    return load_house(path, config).parts


def load_house(path: str | Path, config: IngestConfig | None = None) -> House:
    cfg = config or IngestConfig()
    path = Path(path)
    _check_file(path, cfg)
    labeller = Labeller(cfg.label_rules)
    suffix = path.suffix.lower()
    notes: list[str] = []
    warnings: list[str] = []      # notes too (added to them at the end)
    frame = None
    try:
        if suffix in (".ifc", IFCZIP_SUFFIX):
            raw, unit, up, frame, skipped, unmade = _read_ifc_or_zip(path, labeller, cfg)
            if skipped:
                notes.append(f"skipped {sum(skipped.values())} elements that are not building mass: "
                             + ", ".join(f"{why} {n}" for why, n in sorted(skipped.items())))
            if unmade:
                warnings.append(unmade)
        elif suffix == COLLADA_SUFFIX:
            raw, unit, up, why = _read_collada(path, labeller, cfg, notes)
            notes.append(f"up axis {up}: {why}")
        else:
            raw, unit, up, why, frame = _read_mesh(path, labeller, cfg, notes)
            notes.append(f"up axis {up}: {why}")
    except InputError:
        raise
    except MemoryError:
        raise InputError(path, "too large to read into memory") from None
    except Exception as exc:  # any parser failure on a hostile or broken file
        raise InputError(path, f"not a readable {suffix.lstrip('.').upper()} file "
                               f"({exc.__class__.__name__}: {exc})") from None
    if not raw:
        raise InputError(path, "no geometry (no triangles in any part)")
    total_faces = sum(len(f) for _, f, *_ in raw)
    if total_faces > cfg.max_faces:
        raise InputError(path, f"{total_faces} triangles exceed the limit of {cfg.max_faces}")
    warnings += _check_coordinates([verts for verts, *_ in raw], path)
    try:
        parts = [_make_part(v, f, label, name, cls, cfg) for v, f, label, name, cls in raw]
    except Exception as exc:
        raise InputError(path, f"broken mesh ({exc.__class__.__name__}: {exc})") from None
    _check_extent(parts, path, cfg.force)
    if frame is not None:
        notes.append(f"records the grid of the design it was written from ({frame.resolution}^3 at "
                     f"{frame.pitch_m:g} m, origin {', '.join(f'{v:g}' for v in frame.origin_m)}): voxelised on it")
    return House(path, parts, sha256_of(path), unit, up, notes + warnings, frame, warnings)


def _check_coordinates(vertices: list[np.ndarray], path: Path) -> list[str]:
    """Refuse coordinates that are not finite or beyond any place on Earth; the warning of
    a file whose single precision far from the origin lost detail."""
    reach = []
    for verts in vertices:
        if not np.isfinite(verts).all():
            raise InputError(path, "NaN or infinite vertex coordinates")
        reach.append(float(np.abs(verts).max()))
        if reach[-1] > ABSURD_COORDINATE_M:
            raise InputError(path, f"absurd coordinates (|x| up to {reach[-1]:.3g} m)")
    far = max(reach)
    if far <= FLOAT32_NOTE_M or path.suffix.lower() not in FLOAT32_FORMATS \
            or not all(_single_precision(verts) for verts in vertices):
        return []
    return [f"coordinates reach {far:.3g} m, stored in single precision, which is accurate there only to "
            f"{float(np.spacing(np.float32(far))):.2g} m: export it nearer the origin for its detail"]


def _single_precision(vertices: np.ndarray) -> bool:
    """Whether every coordinate is a float32, as a glTF's, a binary STL's and most PLY's are."""
    return bool(np.array_equal(vertices.astype(np.float32).astype(np.float64), vertices))


def _check_file(path: Path, cfg: IngestConfig) -> None:
    if not path.exists():
        raise InputError(path, "no such file")
    if path.is_dir():
        raise InputError(path, "is a directory, expected a house file")
    if path.suffix.lower() not in SUPPORTED_SUFFIXES:
        raise InputError(path, f"unsupported format {path.suffix or '(none)'}; "
                               f"expected one of {', '.join(SUPPORTED_SUFFIXES)}")
    size = path.stat().st_size
    if size == 0:
        raise InputError(path, "empty file")
    if size > cfg.max_file_mb * 2**20:
        raise InputError(path, f"file of {size / 2**20:.0f} MiB exceeds the limit of {cfg.max_file_mb:.0f} MiB")


def _read_collada(path: Path, labeller: Labeller, cfg: IngestConfig, notes: list[str]):
    """A COLLADA file states its unit and up axis (``geometry.dae`` applies them), so
    ``--unit`` and ``--up`` are noted as ignored, as for IFC."""
    from archcomplete.geometry.dae import read_collada

    dae = read_collada(path, cfg.max_faces)
    if cfg.unit or cfg.up != "auto":
        notes.append("ignored --unit/--up: a COLLADA file states its unit and up axis")
    raw = [_raw_part(m, m.vertices, path, labeller) for m in dae.meshes]
    return raw, f"m (from the file's unit, {dae.unit_m:g} m)", "z", f"the file says {dae.up_axis} (turned Z up)"


def _read_mesh(path: Path, labeller: Labeller, cfg: IngestConfig, notes: list[str]):
    meshes, frame = read_mesh_file(path, cfg.max_faces)
    unit = cfg.unit or "m"
    scale = unit_scale(unit)
    suffix = path.suffix.lower()
    if suffix in Y_UP_FORMATS:
        up, why = "y", "glTF is Y-up"
    elif meshes:
        allv = np.concatenate([m.vertices for m in meshes]) * scale
        finite = allv[np.isfinite(allv).all(axis=1)]
        ext = np.ptp(finite, axis=0) if len(finite) else np.zeros(3)
        if cfg.up != "auto":
            up, why = cfg.up, "given"
        else:
            up, why = guess_up_axis(path, ext)
    else:
        up, why = "z", "no geometry"
    raw = []
    for m in meshes:
        v = m.vertices * scale
        if up == "y":
            v = trimesh.transform_points(v, Y_UP_TO_Z_UP)
        raw.append(_raw_part(m, v, path, labeller))
    if frame is not None and (unit != "m" or up != ("y" if suffix in Y_UP_FORMATS else own_up_axis(path))):
        # the grid is in the Z-up metres of the design archcomplete wrote the file from (the file
        # itself as its header says, or Y up for glTF): read otherwise, it would misplace the file
        notes.append(f"ignored the design grid it records: read with --unit {unit} / up {up}, not as it was written")
        frame = None
    return raw, unit, up, why, frame


def _raw_part(mesh: RawMesh, vertices: np.ndarray, path: Path, labeller: Labeller) -> tuple:
    """A mesh's entry for ``_make_part``: labelled by its own names (not its file's), named by
    its node (or geometry, when the node has none) and a material it does not already say."""
    label = labeller.from_names(n for n in (mesh.node, mesh.geometry, mesh.material) if not _names_the_file(n, path))
    base = mesh.node or mesh.geometry
    name = f"{base} [{mesh.material}]" if mesh.material and mesh.material not in base else base
    return vertices, mesh.faces, label, name, ""


def _names_the_file(name: str, path: Path) -> bool:
    """Whether a mesh's name is its file's: trimesh names a mesh the file has not named after
    the file (``house.obj``, ``house.obj_1``). A file's name describes the house, not a part:
    labelled by it, every unnamed part of ``front_door_house.obj`` was a door, and every part of
    ``site_model.obj`` ground, all dropped ("every part was dropped")."""
    return name in (path.name, path.stem) or re.fullmatch(re.escape(path.name) + r"_\d+", name) is not None


def _read_ifc_or_zip(path: Path, labeller: Labeller, cfg: IngestConfig):
    """An .ifc, or the one .ifc of an .ifczip (``geometry.ifc_zip``), whose refusals then
    name the zip and the file in it."""
    if path.suffix.lower() != IFCZIP_SUFFIX:
        return _read_ifc(path, labeller, cfg)
    with unzipped_ifc(path, int(cfg.max_file_mb * 2**20)) as (ifc, name):
        try:
            return _read_ifc(ifc, labeller, cfg)
        except InputError as exc:
            raise InputError(path, f"{name}: {exc.reason}") from None


def _read_ifc(path: Path, labeller: Labeller, cfg: IngestConfig):
    try:
        shapes, schema, frame, skipped, unmade = read_ifc_file(path, labeller, cfg.max_geometry_s)
    except GeometryKernelError as exc:
        raise InputError(path, str(exc)) from None
    raw = [(s.vertices, s.faces, s.label, f"{s.ifc_class}:{s.name or s.global_id}", s.ifc_class)
           for s in shapes]
    if not raw:
        extra = f" ({sum(skipped.values())} non-physical elements skipped)" if skipped else ""
        extra += f" ({len(unmade)} whose geometry could not be made)" if unmade else ""
        raise InputError(path, f"IFC ({schema}) has no building element with geometry{extra}")
    return raw, "m (from the IFC's units)", "z", frame, skipped, _unmade_note(unmade)


def _unmade_note(unmade: list) -> str | None:
    """The elements of building mass whose geometry ifcopenshell could not make, named: they
    are not in the grid, and a house without a wall should not pass unseen."""
    if not unmade:
        return None
    named = ", ".join(f"{e.is_a()} {e.Name or e.GlobalId}" for e in unmade[:5]) + (" ..." if len(unmade) > 5 else "")
    return f"left out {len(unmade)} element{'s' if len(unmade) > 1 else ''} whose geometry could not be made: {named}"


def _make_part(verts, faces, label, name, cls, cfg: IngestConfig) -> Part:
    if len(faces) and (faces.min() < 0 or faces.max() >= len(verts)):
        raise ValueError(f"part {name!r} has face indices out of range")  # caught by load_house
    mesh = trimesh.Trimesh(verts, faces, process=True, validate=False)
    part = Part(mesh=mesh, label=label, name=name, source_class=cls)
    if cfg.repair and not part.closed:
        fixed = repaired_if_closes(mesh)
        if fixed is not None:
            part = Part(mesh=fixed, label=label, name=name, source_class=cls, repaired=True)
    return part


def _check_extent(parts: list[Part], path: Path, force: bool) -> None:
    """Plausibility of the house's size, judged without ground (terrain can be huge)."""
    body = [p for p in parts if p.label not in ("ground", "space", "opening")] or parts
    lo = np.min([p.mesh.bounds[0] for p in body], axis=0)
    hi = np.max([p.mesh.bounds[1] for p in body], axis=0)
    check_plausible_extent(float(np.max(hi - lo)), path, force)
