"""The grid a design was written from, as the files archcomplete writes record it, so that a
design read back is voxelised on that grid instead of being re-centred.

Re-centring moves a design by half a voxel whenever an extent's parity differs from the
grid's: its faces then lie mid-voxel and touch the cells on both sides (a 256^3 design came
back from .glb, .obj and .ply at IoU 0.88 with itself). An IFC records the grid in its
``ArchComplete_Design`` property set (``geometry/ifc.py``); a glTF in its asset's ``extras``
(``archcomplete_design_grid``); an OBJ or PLY in its header comment, after the writer's name
(``FRAME_PATTERN``). An editor that re-exports the file drops them, and the file then reads
as any house does.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

GLTF_EXTRAS_KEY = "archcomplete_design_grid"
_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
FRAME_PATTERN = re.compile(rf"design grid (\d+)\^3 at ({_NUMBER}) m, origin ({_NUMBER}) ({_NUMBER}) ({_NUMBER}) m")


@dataclass(frozen=True)
class DesignFrame:
    """The grid a design was written from: its min corner (x, y, z metres, Z up), voxel size
    and resolution (the cube's edge is their product)."""

    origin_m: tuple[float, float, float]
    pitch_m: float
    resolution: int

    @property
    def size_m(self) -> float:
        return self.pitch_m * self.resolution

    @classmethod
    def checked(cls, origin_m, pitch_m, resolution) -> DesignFrame | None:
        """The frame when its values are sane (a finite origin, a positive voxel size, a
        resolution of 1 to 4096); None otherwise: a damaged record reads as no record."""
        try:
            origin = tuple(float(v) for v in origin_m)
            pitch, res = float(pitch_m), int(resolution)
        except (TypeError, ValueError):
            return None
        if len(origin) != 3 or not all(math.isfinite(v) for v in origin):
            return None
        if not (math.isfinite(pitch) and pitch > 0 and 0 < res <= 4096):
            return None
        return cls((origin[0], origin[1], origin[2]), pitch, res)

    @classmethod
    def of(cls, grid) -> DesignFrame:
        """The frame of a voxel grid (``geometry.voxelize.VoxelGrid``)."""
        x, y, z = (float(v) for v in grid.origin_m)
        return cls((x, y, z), float(grid.pitch_m), int(grid.resolution))

    def text(self) -> str:
        """The frame as a header comment says it (``FRAME_PATTERN`` reads it back exactly)."""
        x, y, z = self.origin_m
        return f"design grid {self.resolution}^3 at {self.pitch_m!r} m, origin {x!r} {y!r} {z!r} m"

    @classmethod
    def from_text(cls, text: str) -> DesignFrame | None:
        match = FRAME_PATTERN.search(text)
        if match is None:
            return None
        res, pitch, x, y, z = match.groups()
        return cls.checked((x, y, z), pitch, res)

    def extras(self) -> dict:
        """The frame as a glTF asset's ``extras`` entry holds it (Z-up metres, as the design)."""
        return {"resolution": self.resolution, "pitch_m": self.pitch_m, "origin_m": list(self.origin_m),
                "axes": "x, y, z metres, Z up (the design's frame; the glTF itself is Y up)"}

    @classmethod
    def from_extras(cls, entry) -> DesignFrame | None:
        if not isinstance(entry, dict):
            return None
        return cls.checked(entry.get("origin_m", ()), entry.get("pitch_m"), entry.get("resolution"))
