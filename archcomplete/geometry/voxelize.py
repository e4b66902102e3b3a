"""Solid voxelisation of a house over the 48 m design space.

Placement (DESIGN.md §3): the kept parts are centred in x and y and rest on the cube's
floor (lowest kept geometry at z = 0). A voxel is mass if its centre lies inside a closed
part (winding number > 0) or a part's surface passes through it; rooms stay void. A closed
part's surface must pass through the voxel's interior (so a 6 x 3 x 1.5 m box on grid
planes is exactly 8 x 4 x 2 voxels at 0.75 m); an open part's surface need only touch the
closed cube. Parts that are not closed contribute their surface only and are reported.

All resolutions share one fine frame: vertices go to 512-grid units once and are scaled by
the power of two 512 / R, which is exact in floating point, so the grids of one house are
consistent across resolutions and R = 64 is the OR-pool of R = 512 by 8.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field

import numpy as np

from archcomplete.design_space import DESIGN_SPACE_M, FINEST, RESOLUTIONS, pitch_m
from archcomplete.errors import OptionError
from archcomplete.geometry import raster
from archcomplete.geometry.part import DEFAULT_DROP, Part
from archcomplete.geometry.voxelize_config import VoxelizeConfig as VoxelizeConfig  # its home before


@dataclass
class VoxelizeReport:
    kept: list[str] = field(default_factory=list)
    dropped: list[str] = field(default_factory=list)
    surface_only: list[str] = field(default_factory=list)   # kept parts that are not closed
    cropped: bool = False                                     # geometry outside the cube
    span_m: tuple[float, float, float] = (0.0, 0.0, 0.0)      # x, y, z extent of the kept geometry
    cube_m: float = DESIGN_SPACE_M                            # the edge of the cube it was voxelised in

    def cropped_reason(self) -> str:
        """Why a cropped house is not a design: a line for a refusal."""
        x, y, z = self.span_m
        return (f"spans {x:.1f} x {y:.1f} x {z:.1f} m, beyond the {self.cube_m:g} m design space: what lies "
                "outside it would be cut off")


@dataclass
class VoxelGrid:
    """``occ`` bool [z, y, x]; ``origin_m`` the (x, y, z) of the grid's min corner in the
    parts' coordinates; ``pitch_m`` the voxel edge in metres."""

    occ: np.ndarray
    origin_m: np.ndarray
    pitch_m: float
    report: VoxelizeReport = field(default_factory=VoxelizeReport)

    @classmethod
    def design(cls, occ: np.ndarray, origin_m: Sequence[float] | None = None) -> VoxelGrid:
        """A cubic grid spanning the whole design cube (its pitch follows from its size), at
        ``origin_m`` (default: the cube's own frame, as the models' designs are)."""
        occ = np.asarray(occ, bool)
        origin = np.zeros(3) if origin_m is None else np.asarray(origin_m, dtype=np.float64)
        return cls(occ, origin, pitch_m(occ.shape[0]))

    @property
    def resolution(self) -> int:
        return int(self.occ.shape[0])

    def pooled(self, factor: int) -> "VoxelGrid":
        """The OR-pool by ``factor``: a coarse voxel is mass if any of its fine voxels is."""
        if factor < 1 or self.resolution % factor:
            raise ValueError(f"cannot pool a {self.resolution}^3 grid by {factor}")
        occ = self.occ if factor == 1 else raster.or_pool(np.ascontiguousarray(self.occ), factor)
        return VoxelGrid(occ, self.origin_m.copy(), self.pitch_m * factor, self.report)

    def centres_m(self, index_zyx: np.ndarray) -> np.ndarray:
        """World (x, y, z) of voxel centres given [z, y, x] indices."""
        return self.origin_m + (np.asarray(index_zyx)[:, ::-1] + 0.5) * self.pitch_m


def select_parts(parts: Sequence[Part], drop: Iterable[str] = DEFAULT_DROP) -> tuple[list[Part], list[Part]]:
    """(kept, dropped) by label."""
    drop = frozenset(drop)
    kept = [p for p in parts if p.label not in drop]
    return kept, [p for p in parts if p.label in drop]


def design_space_origin(parts: Sequence[Part], size_m: float = DESIGN_SPACE_M) -> np.ndarray:
    """Min corner (x, y, z) of the design cube that centres the parts in x, y and sets
    their lowest point on the cube's floor."""
    if not parts:
        raise ValueError("no parts to place in the design space")
    tris = np.concatenate([p.triangles for p in parts])
    return _origin_for(raster.bounds(tris, np.ones(len(tris), np.int64))[0], size_m)


def _origin_for(bounds: np.ndarray, size_m: float) -> np.ndarray:
    lo, hi = bounds
    centre = (lo + hi) / 2.0
    return np.array([centre[0] - size_m / 2, centre[1] - size_m / 2, lo[2]], dtype=np.float64)


def voxelize_parts(
    parts: Sequence[Part],
    resolution: int = 64,
    drop: Iterable[str] = DEFAULT_DROP,
    touch: bool = True,
    origin_m: Sequence[float] | None = None,
    design_space_m: float = DESIGN_SPACE_M,
    snap: float = 0.0,
) -> VoxelGrid:
    """Voxelise the kept parts solid at ``resolution`` (64, 128, 256 or 512) over the
    design cube. ``touch=False`` keeps only the centre rule (for comparisons). ``snap`` > 0:
    coordinates within that many voxels of a grid plane are put on it (for geometry written
    on this grid, whose whole-voxel faces float rounding would otherwise push into the
    neighbouring voxel, which the surface rule then marks)."""
    if resolution not in RESOLUTIONS:
        raise OptionError(f"resolution must be one of {RESOLUTIONS}, not {resolution}")
    kept, dropped = select_parts(parts, drop)
    if not kept:
        raise OptionError("every part was dropped: nothing to voxelise")
    report = VoxelizeReport(kept=[p.name for p in kept], dropped=[p.name for p in dropped],
                            surface_only=[p.name for p in kept if not p.closed])
    tris = np.concatenate([p.triangles for p in kept])
    # per triangle: its part's orientation if the part is closed, 0 (surface only) if not
    signs = np.repeat(np.array([p.orientation if p.closed else 0 for p in kept], np.int64),
                      [len(p.triangles) for p in kept])
    world_all, world_closed = raster.bounds(tris, signs)
    origin = (np.asarray(origin_m, dtype=np.float64) if origin_m is not None
              else _origin_for(world_all, design_space_m))
    fine_pitch = design_space_m / FINEST
    scale = float(FINEST // resolution)  # a power of two: the scaling is exact
    tris = raster.to_voxel_units(tris, origin, fine_pitch, scale)
    if snap > 0:
        planes = np.rint(tris)
        tris = np.where(np.abs(tris - planes) <= snap, planes, tris)
    lo, hi = raster.to_voxel_units(world_all, origin, fine_pitch, scale)
    edge = max(snap, 1e-9)   # a face snapped onto the cube's face is inside it
    report.cropped = bool((lo < -edge).any() or (hi > resolution + edge).any())
    span_x, span_y, span_z = (float(v) for v in world_all[1] - world_all[0])
    report.span_m = (span_x, span_y, span_z)
    report.cube_m = float(design_space_m)

    occ = np.zeros((resolution,) * 3, dtype=np.bool_)
    if (signs != 0).any():
        # the winding field only over the closed parts' bounding box
        clo, chi = raster.to_voxel_units(world_closed, origin, fine_pitch, scale)
        i0 = np.clip(np.floor(clo).astype(np.int64), 0, resolution)
        i1 = np.clip(np.ceil(chi).astype(np.int64) + 1, 0, resolution)
        if (i1 > i0).all():
            nx, ny, nz = i1 - i0
            w = np.zeros((nz, ny, nx), dtype=np.int16)
            raster.accumulate_winding(tris, signs, w, int(i0[0]), int(i0[1]), int(i0[2]))
            raster.fill_from_winding(w, occ, int(i0[0]), int(i0[1]), int(i0[2]))
    if touch:
        raster.mark_touched(tris, signs != 0, occ)
    return VoxelGrid(occ, origin, design_space_m / resolution, report)


def voxelize_house(house, resolution: int = 64, drop: Iterable[str] = DEFAULT_DROP) -> VoxelGrid:
    """``voxelize_parts`` of an ingested house (``geometry.ingest.House``), on the grid its
    file records when it records one (an IFC that archcomplete wrote from a design: same
    origin and cube, faces snapped to the grid planes, so the design comes back voxel for
    voxel at its resolution); otherwise placed as every house is."""
    frame = house.design_frame
    if frame is None:
        return voxelize_parts(house.parts, resolution, drop=drop)
    return voxelize_parts(house.parts, resolution, drop=drop, origin_m=frame.origin_m,
                          design_space_m=frame.size_m, snap=FRAME_SNAP_VOXELS)


# how far off its grid plane a face of a file written on the grid may lie: a glb holds
# float32, which puts a coordinate of 20 m up to 1e-6 m off (1.3e-5 of a 512^3 voxel, 6e-5
# at 1024^3); 1e-6 voxel let such faces touch the cells beside them. Every face of such a
# file lies on a plane, so a thousandth of a voxel snaps none that should not be.
FRAME_SNAP_VOXELS = 1e-3
