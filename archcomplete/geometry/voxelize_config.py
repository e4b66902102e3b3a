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

    resolution: int = 64             # voxelize's grid when --resolution is not given
    drop: frozenset[str] = DEFAULT_DROP
    design_space_m: float = DESIGN_SPACE_M   # fixed: the cube every grid, store and model is made for
    touch: bool = True               # fixed: mass where a part's surface touches a voxel

    def __post_init__(self) -> None:
        if self.resolution not in RESOLUTIONS:
            raise OptionError(f"resolution must be one of {RESOLUTIONS}, not {self.resolution}")
        # accepted only at their values: a config that set them was read, and the grids made
        # as if it had not
        if self.design_space_m != DESIGN_SPACE_M:
            raise OptionError(f"design_space_m is the {DESIGN_SPACE_M:g} m design space that every grid, store and "
                              f"model here is made for, not a setting (got {self.design_space_m!r})")
        if self.touch is not True:
            raise OptionError("touch (mass where a part's surface touches a voxel) is how every grid here is made, "
                              f"and the models learn from, not a setting (got {self.touch!r})")
        bad = set(self.drop) - set(LABELS)
        if bad:
            raise OptionError(f"unknown labels to drop: {', '.join(sorted(bad))}")
