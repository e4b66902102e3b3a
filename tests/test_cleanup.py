"""Voxel clean-up on the cases of the paper's Figure 5."""

from __future__ import annotations

import numpy as np
import pytest

from archcomplete.voxels import cleanup
from archcomplete.voxels.regularise import variation


def _room() -> np.ndarray:
    """A floor slab and a ceiling slab (2 voxels thick) 6 voxels apart in a 16^3 grid."""
    g = np.zeros((16, 16, 16), bool)
    g[0:2, 2:14, 2:14] = True
    g[8:10, 2:14, 2:14] = True
    return g


def test_a_column_between_floor_and_ceiling_is_kept():
    g = _room()
    g[2:8, 7, 7] = True  # a one-voxel column
    assert np.array_equal(cleanup(g), g)
    vc = variation(g)
    assert sorted(vc[:, 4, 7, 7].tolist()) == [0, 2, 2] and vc[:, 4, 7, 7].sum() == 4


def test_floating_and_sticking_voxels_are_removed():
    g = _room()
    clean = g.copy()
    g[5, 7, 7] = True              # floating in the room: V_c = 6
    g[2, 4, 4] = True              # sticking up from the floor: V_c = 5
    g[2, 10, 10] = g[2, 10, 11] = True  # a two-voxel bump: each V_c = 4 as {1, 1, 2}
    vc = variation(g)
    assert vc[:, 5, 7, 7].sum() == 6 and vc[:, 2, 4, 4].sum() == 5
    assert sorted(vc[:, 2, 10, 10].tolist()) == [1, 1, 2]
    assert np.array_equal(cleanup(g), clean)


def test_solids_and_one_voxel_walls_are_unchanged():
    g = _room()
    g[2:8, 10, 3:12] = True                 # a one-voxel wall from floor to ceiling
    g[2:5, 3:6, 3:6] = True                 # a solid block on the floor
    assert np.array_equal(cleanup(g), g)
    free = np.zeros((8, 8, 8), bool)
    free[2, 2:6, 2:6] = True                # a free one-voxel sheet erodes at its corners
    vc = variation(free)
    assert sorted(vc[:, 2, 2, 2].tolist()) == [1, 1, 2]
    assert cleanup(free, iterations=1).sum() == 16 - 4


def test_iterations_progress_and_stop():
    g = np.zeros((10, 10, 10), bool)
    g[2:8, 5, 5] = True  # a stick on nothing: both end voxels (V_c = 5) go each pass
    assert cleanup(g, iterations=1).sum() == 4
    assert cleanup(g, iterations=2).sum() == 2
    assert cleanup(g, iterations=0).sum() == 6
    assert cleanup(g).sum() == 0  # eventually nothing is left of a free-standing stick
    with pytest.raises(ValueError, match="3D bool grid"):
        cleanup(g.astype(np.uint8))


def test_cleanup_command(tmp_path):
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.npz import load_grid, save_grid

    g = _room()
    g[5, 7, 7] = True
    save_grid(VoxelGrid(g, np.zeros(3), 0.75), tmp_path / "in.npz")
    res = CliRunner().invoke(app, ["cleanup", str(tmp_path / "in.npz"), "--out", str(tmp_path / "out.npz")])
    assert res.exit_code == 0, res.output
    assert "removed 1 of" in " ".join(res.stdout.split())   # rich wraps lines at a long tmp path
    assert np.array_equal(load_grid(tmp_path / "out.npz").occ, _room())
    bad = CliRunner().invoke(app, ["cleanup", str(tmp_path / "missing.npz")])
    assert bad.exit_code == 1 and "missing.npz: no such file" in " ".join(bad.stderr.split())


def test_a_ground_terrace_beside_a_hollow_box_survives_and_a_floating_voxel_goes():
    """A house on the cube's floor: a one-voxel ground slab reaching 4 voxels past a hollow
    box's walls (a terrace). Algorithm 1 sums differences only inside the grid, so the floor
    is not void and the terrace's corners (V_c = 3 there, 5 with a void floor) stay."""
    g = np.zeros((16, 24, 24), bool)
    g[0, 2:22, 2:22] = True                       # the ground slab, terrace all round
    g[0:8, 6:18, 6:18] = True                     # the box ...
    g[1:7, 7:17, 7:17] = False                    # ... hollow: walls, floor and roof one voxel thick
    house = g.copy()
    vc = variation(g)
    assert vc[:, 0, 2, 2].tolist() == [1, 1, 1]   # the terrace's corner: floor below, void above
    assert np.array_equal(cleanup(g, iterations=32), house)
    g[12, 3, 3] = True                            # floating above the terrace: V_c = 6
    g[0, 0, 12] = True                            # alone on the ground at the y = 0 face: {1, 1, 2}
    assert variation(g)[:, 0, 0, 12].tolist() == [1, 1, 2]
    assert np.array_equal(cleanup(g, iterations=32), house)


def test_the_passes_on_the_mass_box_equal_the_passes_on_the_whole_grid():
    """``cleanup`` runs its passes on the mass's bounding box grown by a voxel (58 s and 3.5 GB
    for a detailed 512^3 design on the whole grid, 4.3 s and 0.5 GB on its box): the result
    is the whole grid's, pass for pass, also where mass meets the grid's faces."""
    from conftest import benchmark

    whole_grid = benchmark("bench_cleanup").whole_grid      # the passes on every voxel, as benchmarks/ times them
    rng = np.random.default_rng(7)
    for k in range(12):
        g = np.zeros((24, 20, 28), bool)
        lo = rng.integers(0, 6, 3) if k % 2 else np.zeros(3, int)      # every other grid on the faces
        hi = np.array(g.shape) - (rng.integers(0, 6, 3) if k % 3 else 0)
        g[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] = rng.random(tuple(hi - lo)) < 0.55
        g[0, 0, 0] = g[-1, -1, -1] = k % 4 == 0                          # lone voxels in the grid's corners
        for iterations in (1, 3, 32):
            assert np.array_equal(cleanup(g, iterations), whole_grid(g, iterations)), (k, iterations)
    assert not cleanup(np.zeros((8, 8, 8), bool)).any()
