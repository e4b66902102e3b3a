"""Augmentation and chunk pyramids."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from archcomplete.dataset.augment import Augmentation, apply_to_grid, draw_augmentations
from archcomplete.dataset.pyramid import (
    CHUNKS_PER_HOUSE,
    chunk_origins,
    crop_pyramid,
    eliminate_samples,
    sample_surface_points,
)
from archcomplete.geometry.part import Part
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import select_parts, voxelize_parts


@pytest.fixture(scope="module")
def house():
    parts, _ = generate_house(2, 4)
    kept, _ = select_parts(parts)
    return parts, kept, voxelize_parts(parts, 512)


@pytest.mark.parametrize("aug", [Augmentation(1, quarter_turns=1), Augmentation(2, quarter_turns=2),
                                 Augmentation(3, quarter_turns=3), Augmentation(4, mirror=True),
                                 Augmentation(5, quarter_turns=1, mirror=True)])
def test_quarter_turns_and_mirrors_keep_voxel_counts_and_match_the_turned_geometry(house, aug):
    parts, kept, grid = house
    turned = apply_to_grid(grid.occ, aug)
    assert turned.sum() == grid.occ.sum()
    assert not np.array_equal(turned, grid.occ)
    # the same as voxelising the transformed geometry in the same cube, at 128^3
    m = aug.matrix(48 / 512)
    moved = []
    for p in kept:
        mesh = p.mesh.copy()
        mesh.apply_translation(-grid.origin_m)
        mesh.apply_transform(m)
        if aug.mirror:
            mesh.invert()
        moved.append(Part(mesh, p.label, p.name))
    direct = voxelize_parts(moved, 128, origin_m=(0, 0, 0)).occ
    assert np.array_equal(apply_to_grid(voxelize_parts(parts, 128).occ, aug), direct)


def test_jitter_shifts_and_refuses_to_leave_the_cube(house):
    _, _, grid = house
    shifted = apply_to_grid(grid.occ, Augmentation(1, shift_fine=(5, -3)))
    assert shifted.sum() == grid.occ.sum()
    assert np.array_equal(shifted[:, :-3 - 10, 5 + 10:], grid.occ[:, 3:-10, 10:-5])
    edge = np.zeros((16, 16, 16), bool)
    edge[0, 0, 15] = True
    with pytest.raises(ValueError, match="out of the cube"):
        apply_to_grid(edge, Augmentation(1, shift_fine=(1, 0)))


def test_augmentations_are_deterministic_and_start_with_identity():
    a = draw_augmentations(4, seed=9, house_index=3)
    assert a == draw_augmentations(4, seed=9, house_index=3)
    assert a[0] == Augmentation(0) and [x.aug_id for x in a] == [0, 1, 2, 3]
    assert a != draw_augmentations(4, seed=9, house_index=4)
    m = a[2].matrix(48 / 512)
    assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3)) and abs(abs(np.linalg.det(m[:3, :3])) - 1) < 1e-12


def test_exactly_100_well_spread_points(house):
    _, kept, _ = house
    surface = trimesh.util.concatenate([p.mesh for p in kept])
    pts = sample_surface_points(surface, 100, seed=5)
    assert pts.shape == (100, 3)
    assert np.array_equal(pts, sample_surface_points(surface, 100, seed=5))
    assert not np.array_equal(pts, sample_surface_points(surface, 100, seed=6))
    # Poisson-disk spread: nearest neighbours far apart compared with plain random points
    r_max = np.sqrt(surface.area / (2 * np.sqrt(3) * 100))
    nn = cKDTree(pts).query(pts, k=2)[0][:, 1]
    rand, _ = trimesh.sample.sample_surface(surface, 100, seed=5)
    nn_rand = cKDTree(rand).query(rand, k=2)[0][:, 1]
    assert nn.min() > 0.5 * r_max and nn.min() > 3 * nn_rand.min()


def test_elimination_keeps_the_requested_count():
    pts = np.random.default_rng(0).uniform(0, 10, (500, 3))
    pts[:, 2] = 0
    assert len(eliminate_samples(pts, 100, 100.0)) == 100
    assert len(eliminate_samples(pts[:80], 100, 100.0)) == 80


def test_pyramid_chunks_are_inside_aligned_and_nested(house):
    _, kept, grid = house
    surface = trimesh.util.concatenate([p.mesh for p in kept])
    pts = (sample_surface_points(surface, CHUNKS_PER_HOUSE, seed=1) - grid.origin_m) / grid.pitch_m
    origins = chunk_origins(pts)
    assert origins.shape == (100, 3) and not (origins % 8).any()
    assert (origins >= 0).all() and (origins <= 512 - 64).all()
    # centred on the points up to the lattice snap, except where the cube's faces clip them
    off = np.abs(origins + 32 - pts[:, ::-1])
    clipped = (origins == 0) | (origins == 512 - 64)
    assert off[~clipped].max() <= 4 + 1e-9
    assert clipped[:, 0].any()  # the ground floor's chunks rest on the cube's floor
    pyr = crop_pyramid(grid.occ, origins)
    assert {s: v.shape for s, v in pyr.levels.items()} == {s: (100, s, s, s) for s in (8, 16, 32, 64)}
    h64 = grid.pooled(8).occ
    for c, (z, y, x) in enumerate(origins):
        assert np.array_equal(pyr.levels[64][c], grid.occ[z:z + 64, y:y + 64, x:x + 64])
        assert np.array_equal(pyr.levels[8][c], h64[z // 8:z // 8 + 8, y // 8:y // 8 + 8, x // 8:x // 8 + 8])
    for fine, coarse in ((64, 32), (32, 16), (16, 8)):
        up = pyr.levels[coarse].repeat(2, 1).repeat(2, 2).repeat(2, 3)
        assert not (pyr.levels[fine] & ~up).any()
        assert np.array_equal(up, pyr.levels[fine].reshape(100, coarse, 2, coarse, 2, coarse, 2)
                              .any(axis=(2, 4, 6)).repeat(2, 1).repeat(2, 2).repeat(2, 3))
    assert all(pyr.levels[64][c].any() for c in range(100))  # every chunk sits on the surface


def test_a_source_named_twice_is_planned_once(tmp_path):
    """A folder and a file in it (or one path twice, or through ../) once made the store hold
    that house twice, every augmented variant included."""
    from archcomplete.dataset.build import BuildConfig, plan_build

    (tmp_path / "houses").mkdir()
    for name in ("a.glb", "b.obj"):
        (tmp_path / "houses" / name).write_bytes(name.encode())
    a = tmp_path / "houses" / "a.glb"
    cfg = BuildConfig(augment=3)
    jobs = plan_build([tmp_path / "houses", a, a, tmp_path / "houses" / ".." / "houses" / "a.glb"], 1, cfg)
    assert [j.source for j in jobs[::3]] == [str(a), str(tmp_path / "houses" / "b.obj"), "procedural:0:0"]
    assert len(jobs) == 3 * 3 and [j.index for j in jobs] == list(range(9))
