"""The plan's symmetries: the eight rigid maps of a [z, y, x] grid that keep z up (quarter
turns about the vertical axis, with and without a mirror of x), the same group the data's
augmentation draws from (``dataset/augment.py``). A house seen turned or mirrored is still a
house, so a network's estimate averaged over these views is an ensemble that needs no
training: stage 2 uses it at inference (``Sampler.views``).

``views`` picks a subgroup, so that the average is exactly invariant under it: 1 (the grid
as it is), 2 (and its x mirror), 4 (the four quarter turns), 8 (all of them).
"""

from __future__ import annotations

from collections.abc import Callable

import torch

VIEW_COUNTS = (1, 2, 4, 8)
_VIEWS = {1: [(0, False)], 2: [(0, False), (0, True)], 4: [(k, False) for k in range(4)],
          8: [(k, m) for m in (False, True) for k in range(4)]}


def plan_views(views: int) -> list[tuple[int, bool]]:
    """The (quarter turns, mirror x) pairs of a subgroup of ``views`` elements."""
    if views not in _VIEWS:
        raise ValueError(f"views must be one of {VIEW_COUNTS}, got {views}")
    return _VIEWS[views]


def to_view(x: torch.Tensor, turns: int, mirror: bool) -> torch.Tensor:
    """``x`` (..., Z, Y, X) mirrored in x (if set), then turned ``turns`` x 90° about z, as
    ``augment.apply_to_grid`` turns a grid: (x, y) -> (-y, x)."""
    if mirror:
        x = x.flip(-1)
    return torch.rot90(x, turns, dims=(-1, -2)) if turns % 4 else x


def from_view(x: torch.Tensor, turns: int, mirror: bool) -> torch.Tensor:
    """The inverse of ``to_view``."""
    if turns % 4:
        x = torch.rot90(x, -turns, dims=(-1, -2))
    return x.flip(-1) if mirror else x


def view_average(fn: Callable[..., torch.Tensor], views: int, *grids: torch.Tensor) -> torch.Tensor:
    """The mean over the views of ``fn`` applied to the viewed ``grids`` and mapped back: with
    ``views`` 1, ``fn(*grids)`` itself. ``fn`` maps (..., P, P, P) grids to one such grid."""
    pairs = plan_views(views)
    if len(pairs) == 1:
        return fn(*grids)
    viewed = [from_view(fn(*(to_view(g, turns, mirror) for g in grids)), turns, mirror) for turns, mirror in pairs]
    return torch.stack(viewed).mean(dim=0)
