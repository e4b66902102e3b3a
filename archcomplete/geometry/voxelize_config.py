"""How parts become a solid voxel grid (``VoxelizeConfig``): a module of its own, light to
import, so that a command reading its config does not load the rasteriser's compiler (numba)."""

from __future__ import annotations

from dataclasses import dataclass

from archcomplete.design_space import DESIGN_SPACE_M, RESOLUTIONS
from archcomplete.errors import OptionError
from archcomplete.geometry.part import DEFAULT_DROP, LABELS


@dataclass(frozen=True)
class VoxelizeConfig:
    """How parts become a solid voxel grid over the 48 m design space."""

    resolution: int = 64
    drop: frozenset[str] = DEFAULT_DROP
    design_space_m: float = DESIGN_SPACE_M
    touch: bool = True               # mass where a part's surface touches a voxel

    def __post_init__(self) -> None:
        if self.resolution not in RESOLUTIONS:
            raise OptionError(f"resolution must be one of {RESOLUTIONS}, not {self.resolution}")
        bad = set(self.drop) - set(LABELS)
        if bad:
            raise OptionError(f"unknown labels to drop: {', '.join(sorted(bad))}")
