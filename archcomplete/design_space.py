"""The design space every grid of the project shares (DESIGN.md §3): a 48 m cube, the grids
laid over it, and the threshold that turns a predicted occupancy into mass.

A design is a 64^3 grid (0.75 m voxels, the VQGAN's input); stage 2 details it to 128^3,
256^3 and 512^3; the finest grid, 512^3 (9.375 cm), is the frame every voxeliser works in.
"""

from __future__ import annotations

DESIGN_SPACE_M = 48.0                       # the cube's edge, metres
RESOLUTIONS = (64, 128, 256, 512)           # the grids over the cube
DESIGN_RESOLUTION = 64                      # a design (stage 1's grid)
DETAIL_RESOLUTIONS = RESOLUTIONS[1:]        # what stage 2 details a design to
FINEST = RESOLUTIONS[-1]
OCCUPANCY_THRESHOLD = 0.5                   # a decoded probability above this is mass


def pitch_m(resolution: int) -> float:
    """The voxel edge of a grid of ``resolution`` over the cube."""
    return DESIGN_SPACE_M / resolution


DESIGN_PITCH_M = pitch_m(DESIGN_RESOLUTION)   # 0.75 m
FINE_PITCH_M = pitch_m(FINEST)                # 0.09375 m


def smallest_resolution_holding(extent: int) -> int:
    """The smallest grid of :data:`RESOLUTIONS` with at least ``extent`` voxels per axis (the
    finest when none is that large)."""
    return next((r for r in RESOLUTIONS if r >= extent), FINEST)
