"""Rigid augmentation of a voxelised house: turns about the vertical axis, mirroring and a
small jitter inside the design space. Never scaling: 1:1 scale is the point.

Quarter turns, mirrors and whole-voxel jitter are applied to the 512^3 grid itself, which
is exact (the design cube is centred on the house, so a quarter turn about the cube's
vertical axis maps the voxel lattice onto itself) and needs one voxelisation per house.
Free angles (``free_angle=True``) rotate the geometry and voxelise again.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from archcomplete.design_space import DESIGN_SPACE_M

JITTER_MAX_FINE = 8  # at most 8 fine voxels (0.75 m, one stage-1 voxel) each way in x, y


@dataclass(frozen=True)
class Augmentation:
    """One rigid transform. Applied as: mirror x (if set), rotate by ``quarter_turns`` x 90°
    (plus ``angle_deg`` for a free angle) about the cube's vertical axis, then shift by
    ``shift_fine`` (x, y) fine voxels."""

    aug_id: int
    quarter_turns: int = 0
    mirror: bool = False
    shift_fine: tuple[int, int] = (0, 0)
    angle_deg: float = 0.0

    def matrix(self, pitch_fine_m: float, size_m: float = DESIGN_SPACE_M) -> np.ndarray:
        """4x4 homogeneous transform in design-space metres (origin at the cube's corner)."""
        c = size_m / 2.0
        to_c = np.eye(4); to_c[:2, 3] = -c
        back = np.eye(4); back[:2, 3] = c
        mir = np.diag([-1.0 if self.mirror else 1.0, 1.0, 1.0, 1.0])
        theta = np.radians(90.0 * self.quarter_turns + self.angle_deg)
        rot = np.eye(4)
        cs, sn = np.round(np.cos(theta), 15), np.round(np.sin(theta), 15)
        rot[:2, :2] = [[cs, -sn], [sn, cs]]
        shift = np.eye(4); shift[:2, 3] = np.asarray(self.shift_fine, float) * pitch_fine_m
        return shift @ back @ rot @ mir @ to_c


def draw_augmentations(k: int, seed: int, house_index: int, free_angle: bool = False) -> list[Augmentation]:
    """K augmentations of one house; id 0 is always the identity."""
    out = [Augmentation(0)]
    rng = np.random.default_rng([int(seed), int(house_index), 0xA116])
    for a in range(1, k):
        out.append(Augmentation(
            aug_id=a,
            quarter_turns=int(rng.integers(0, 4)),
            mirror=bool(rng.integers(0, 2)),
            shift_fine=(int(rng.integers(-JITTER_MAX_FINE, JITTER_MAX_FINE + 1)),
                        int(rng.integers(-JITTER_MAX_FINE, JITTER_MAX_FINE + 1))),
            angle_deg=float(rng.uniform(-45, 45)) if free_angle else 0.0,
        ))
    return out


def apply_to_grid(occ: np.ndarray, aug: Augmentation) -> np.ndarray:
    """The augmented [z, y, x] grid (quarter turns, mirror and shift only; exact)."""
    if aug.angle_deg:
        raise ValueError("free angles rotate the geometry: use apply_to_points and voxelise again")
    out = occ
    if aug.mirror:
        out = out[:, :, ::-1]                      # x -> -x
    if aug.quarter_turns % 4:
        # +90° about z: (x, y) -> (-y, x). In [z, y, x] index space rot90 over (y, x) axes
        # with k turns from x towards y.
        out = np.rot90(out, k=aug.quarter_turns % 4, axes=(2, 1))
    sx, sy = aug.shift_fine
    if sx or sy:
        out = _shift(out, sy, sx)
    return np.ascontiguousarray(out)


def apply_to_points(points_m: np.ndarray, aug: Augmentation, pitch_fine_m: float) -> np.ndarray:
    """Map (n, 3) design-space points (metres from the cube's corner) through the transform."""
    m = aug.matrix(pitch_fine_m)
    return points_m @ m[:3, :3].T + m[:3, 3]


def _shift(occ: np.ndarray, dy: int, dx: int) -> np.ndarray:
    """Shift along y and x with zero fill; refuses to push mass out of the cube."""
    out = np.zeros_like(occ)
    R = occ.shape[1]
    ys = slice(max(0, -dy), R - max(0, dy)); yd = slice(max(0, dy), R - max(0, -dy))
    xs = slice(max(0, -dx), R - max(0, dx)); xd = slice(max(0, dx), R - max(0, -dx))
    lost = occ.sum() - occ[:, ys, xs].sum()
    if lost:
        raise ValueError(f"a jitter of ({dx}, {dy}) fine voxels would push {lost} voxels out of the cube")
    out[:, yd, xd] = occ[:, ys, xs]
    return out
