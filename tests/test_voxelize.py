"""The solid voxeliser: exact counts, rooms void, doors dropped or kept, OR-pool identity."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from conftest import box, box_part, count_covering

from archcomplete.geometry.part import Part
from archcomplete.geometry.voxelize import design_space_origin, voxelize_parts

ORIGIN = (0.0, 0.0, 0.0)


def test_axis_aligned_box_on_grid_planes_is_exactly_its_voxels():
    part = box_part(0.75, 1.5, 0.0, 6.75, 3.75, 1.5)  # 8 x 3 x 2 voxels of 0.75 m
    g = voxelize_parts([part], 64, origin_m=ORIGIN)
    assert g.occ.sum() == 8 * 3 * 2
    idx = np.argwhere(g.occ)
    assert idx.min(axis=0).tolist() == [0, 2, 1] and idx.max(axis=0).tolist() == [1, 4, 8]
    fine = voxelize_parts([part], 512, origin_m=ORIGIN)
    assert fine.occ.sum() == 64 * 24 * 16


@pytest.mark.parametrize("resolution", [64, 128, 256, 512])
def test_off_grid_box_counts_every_voxel_it_passes_through(resolution):
    lo, hi = np.array([3.1, 4.33, 0.2]), np.array([9.05, 6.0, 2.71])
    part = box_part(*lo, *hi)
    g = voxelize_parts([part], resolution, origin_m=ORIGIN)
    pitch = 48.0 / resolution
    expected = np.prod([count_covering(lo[a] / pitch, hi[a] / pitch) for a in range(3)])
    assert g.occ.sum() == expected
    # the centre rule alone counts the centres inside
    centres = np.prod([np.floor(hi[a] / pitch - 0.5) - np.ceil(lo[a] / pitch - 0.5) + 1 for a in range(3)])
    assert voxelize_parts([part], resolution, origin_m=ORIGIN, touch=False).occ.sum() == centres


def test_closed_box_with_closed_inner_room_keeps_the_room_void():
    outer = box(0, 0, 0, 9, 9, 9)
    room = box(1.5, 1.5, 1.5, 7.5, 7.5, 7.5)
    room.invert()  # the room's surface faces inwards: a hollow solid
    shell = Part(trimesh.util.concatenate([outer, room]), "wall", "shell")
    assert shell.closed
    g = voxelize_parts([shell], 64, origin_m=ORIGIN)
    assert g.occ.sum() == 12 ** 3 - 8 ** 3
    assert not g.occ[2:10, 2:10, 2:10].any()


def test_touching_boxes_and_overlapping_solids_union_not_parity():
    a = box(0, 0, 0, 3, 3, 3)
    b = box(1.5, 1.5, 1.5, 4.5, 4.5, 4.5)  # overlaps a: parity would hollow the overlap
    part = Part(trimesh.util.concatenate([a, b]), "wall", "two")
    g = voxelize_parts([part], 64, origin_m=ORIGIN)
    assert g.occ[2:4, 2:4, 2:4].all()
    assert g.occ.sum() == 2 * 64 - 8


def test_inverted_part_is_filled_like_the_original():
    m = box(0.1, 0.2, 0.3, 4.0, 5.0, 2.0)
    inv = m.copy()
    inv.invert()
    a = voxelize_parts([Part(m, "wall", "a")], 128, origin_m=ORIGIN)
    b = voxelize_parts([Part(inv, "wall", "b")], 128, origin_m=ORIGIN)
    assert np.array_equal(a.occ, b.occ)


def test_wall_with_door_solid_drop_and_keep():
    # a 0.3 m wall from x 0..6, with a 1.5 x 2.25 m opening filled by a door solid
    wall_pieces = [box(0, 0, 0, 2.25, 0.3, 3.0), box(3.75, 0, 0, 6, 0.3, 3.0), box(2.25, 0, 2.25, 3.75, 0.3, 3.0)]
    wall = Part(trimesh.util.concatenate(wall_pieces), "wall", "wall")
    door = box_part(2.25, 0.0, 0.0, 3.75, 0.3, 2.25, label="door", name="door")
    origin = (0.0, -0.225, 0.0)  # the wall spans y voxel 0 (0.225..0.525 of the cell)
    dropped = voxelize_parts([wall, door], 64, origin_m=origin)
    kept = voxelize_parts([wall, door], 64, drop={"ground"}, origin_m=origin)
    opening = (slice(0, 3), slice(0, 1), slice(3, 5))  # z 0..2.25, x 2.25..3.75
    assert not dropped.occ[opening].any()
    assert kept.occ[opening].all()
    assert kept.occ.sum() - dropped.occ.sum() == 3 * 2
    assert dropped.report.dropped == ["door"]


def test_thin_partition_is_kept_by_the_surface_rule():
    # a 0.10 m partition between voxel centres: no centre inside, every voxel touched
    part = box_part(1.0, 0.0, 0.0, 1.1, 6.0, 3.0)
    g = voxelize_parts([part], 64, origin_m=ORIGIN)
    assert voxelize_parts([part], 64, origin_m=ORIGIN, touch=False).occ.sum() == 0
    assert g.occ.sum() == 1 * 8 * 4


def test_open_surface_is_voxelised_by_its_surface_and_reported():
    sheet = trimesh.Trimesh([[0.2, 0.2, 1.2], [5.8, 0.2, 1.2], [5.8, 5.8, 1.2], [0.2, 5.8, 1.2]],
                            [[0, 1, 2], [0, 2, 3]])
    part = Part(sheet, "slab", "sheet")
    assert not part.closed
    g = voxelize_parts([part], 64, origin_m=ORIGIN)
    assert g.report.surface_only == ["sheet"]
    assert g.occ.sum() == 8 * 8 and g.occ[1].sum() == 64
    # a sheet lying exactly on a grid plane marks both sides rather than vanishing
    on_plane = Part(trimesh.Trimesh(sheet.vertices * [1, 1, 0] + [0, 0, 1.5], sheet.faces), "slab", "s")
    assert voxelize_parts([on_plane], 64, origin_m=ORIGIN).occ.sum() == 2 * 64


def test_design_space_centres_in_xy_and_rests_on_the_floor():
    part = box_part(100.0, 200.0, 7.0, 110.0, 204.0, 10.0)
    origin = design_space_origin([part])
    assert origin.tolist() == [105.0 - 24.0, 202.0 - 24.0, 7.0]
    g = voxelize_parts([part], 64)
    idx = np.argwhere(g.occ)
    assert idx[:, 0].min() == 0                       # rests on the floor
    assert idx[:, 2].min() + idx[:, 2].max() == 63    # centred in x
    assert not g.report.cropped


def test_geometry_beyond_the_cube_is_cropped_and_reported():
    g = voxelize_parts([box_part(0, 0, 0, 60, 4, 3)], 64)
    assert g.report.cropped
    assert g.occ[:, :, 0].any() and g.occ[:, :, -1].any()


def test_every_part_dropped_is_an_error():
    with pytest.raises(ValueError, match="dropped"):
        voxelize_parts([box_part(0, 0, 0, 1, 1, 1, label="door")], 64)


def _assert_pool_identity(parts):
    fine = voxelize_parts(parts, 512)
    for r in (64, 128, 256):
        coarse = voxelize_parts(parts, r)
        pooled = fine.pooled(512 // r)
        assert np.array_equal(coarse.origin_m, fine.origin_m)
        assert not (pooled.occ & ~coarse.occ).any(), f"fine mass outside coarse at {r}"
        assert np.array_equal(pooled.occ, coarse.occ), f"{r} is not the OR-pool of 512"


def test_or_pool_identity_on_a_procedural_house():
    from archcomplete.geometry.procedural import generate_house

    parts, _ = generate_house(seed=3, index=1)
    _assert_pool_identity(parts)


def test_or_pool_identity_on_a_real_house(realdata):
    from archcomplete.geometry.ingest import load_parts

    _assert_pool_identity(load_parts(realdata / "ifc" / "BasicHouse.ifc"))
    _assert_pool_identity(load_parts(realdata / "mesh" / "kvkh_house.obj"))


def test_centre_rule_agrees_with_trimesh_contains_on_a_rotated_solid():
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=4.0)
    mesh.apply_transform(trimesh.transformations.rotation_matrix(0.4, [1, 2, 3]))
    mesh.apply_translation([24.3, 23.7, 5.1])
    g = voxelize_parts([Part(mesh, "other", "ball")], 128, origin_m=ORIGIN, touch=False)
    idx = np.stack(np.meshgrid(*[np.arange(0, 128)] * 3, indexing="ij"), -1).reshape(-1, 3)
    centres = (idx[:, ::-1] + 0.5) * (48.0 / 128)
    near = np.all(np.abs(centres - [24.3, 23.7, 5.1]) < 4.5, axis=1)
    inside = np.zeros(len(idx), bool)
    inside[near] = mesh.contains(centres[near])
    assert np.array_equal(g.occ.reshape(-1), inside)


def test_the_voxeliser_benchmark_answers_help_instead_of_running(monkeypatch, capsys):
    """``bench_voxelize.py --help`` took '--help' for a house file, said none was there and ran
    the benchmark; it prints its usage now, as every other benchmark does."""
    import sys

    from conftest import benchmark

    monkeypatch.setattr(sys, "argv", ["bench_voxelize.py", "--help"])
    with pytest.raises(SystemExit) as stop:
        benchmark("bench_voxelize").main()
    assert stop.value.code == 0 and "usage: bench_voxelize.py [-h] [house]" in capsys.readouterr().out
