"""The evaluation metrics on hand-computed cases, and the surface sampler."""

from __future__ import annotations

import numpy as np
import pytest

from archcomplete.evaluate.metrics import (
    chamfer_distance,
    mmd_cov_1nna,
    mmd_cov_1nna_from,
    pairwise_chamfer,
    tmd,
    uhd,
)
from archcomplete.evaluate.points import sample_points, voxel_faces
from archcomplete.voxels.iou import voxel_iou


def test_chamfer_on_hand_computed_sets():
    a = np.array([[0.0, 0, 0], [1, 0, 0]])
    b = np.array([[0.0, 0, 0], [0, 2, 0]])
    # a -> b: 0 and 1 (squared 0, 1) -> mean 0.5; b -> a: 0 and 4 -> mean 2
    assert chamfer_distance(a, b) == pytest.approx(2.5)
    assert chamfer_distance(b, a) == pytest.approx(2.5)
    assert chamfer_distance(a, a) == 0.0
    shifted = a + [0, 0, 0.1]
    assert chamfer_distance(a, shifted) == pytest.approx(2 * 0.01)     # squared, both directions


def test_pairwise_matrix_equals_single_pairs_and_is_symmetric():
    rng = np.random.default_rng(0)
    clouds = [rng.random((50, 3)) for _ in range(5)]
    m = pairwise_chamfer(clouds)
    assert np.allclose(m, m.T) and np.all(np.diag(m) == 0)
    assert m[1, 3] == pytest.approx(chamfer_distance(clouds[1], clouds[3]))
    other = [rng.random((50, 3)) for _ in range(3)]
    r = pairwise_chamfer(clouds, other)
    assert r.shape == (5, 3) and r[4, 2] == pytest.approx(chamfer_distance(clouds[4], other[2]))


def test_set_metrics_on_known_cases():
    rng = np.random.default_rng(1)
    refs = [rng.normal(0, 1, (64, 3)) for _ in range(6)]
    same = mmd_cov_1nna(refs, refs)
    assert same["mmd"] == 0.0 and same["cov"] == 1.0
    # disjoint clusters: every cloud's nearest other is from its own set
    far = [c + 100 for c in refs]
    dis = mmd_cov_1nna(far, refs)
    assert dis["nna"] == 1.0 and dis["mmd"] > 1e4
    # all samples the same cloud: it covers one reference only
    one = mmd_cov_1nna([refs[2]] * 4, refs)
    assert one["cov"] == pytest.approx(1 / 6)


def test_1nna_tends_to_half_for_one_distribution():
    rng = np.random.default_rng(2)
    clouds = [rng.normal(0, 1, (16, 3)) for _ in range(240)]
    m = pairwise_chamfer(clouds)
    s, r = slice(0, 120), slice(120, 240)
    got = mmd_cov_1nna_from(m[s, r], m[s, s], m[r, r])
    assert 0.4 < got["nna"] < 0.6


def test_1nna_ideal_is_the_expected_score_of_one_distribution_at_any_set_sizes():
    """Exchangeable distances (every cloud's nearest other cloud any of the rest alike): the
    mean 1-NNA over many draws is nna_ideal, 79.7 % for 32 samples against 4 references."""
    from archcomplete.evaluate.metrics import nna_ideal

    assert nna_ideal(32, 4) == pytest.approx(1004 / 1260) and nna_ideal(100, 100) == pytest.approx(99 / 199)
    rng = np.random.default_rng(0)
    for n_s, n_r in ((32, 4), (8, 8), (3, 12)):
        scores = []
        for _ in range(1500):
            m = rng.random((n_s + n_r,) * 2)
            m = m + m.T
            s, r = slice(0, n_s), slice(n_s, None)
            got = mmd_cov_1nna_from(m[s, r], m[s, s], m[r, r])
            scores.append(got["nna"])
        assert got["nna_ideal"] == nna_ideal(n_s, n_r)
        assert np.mean(scores) == pytest.approx(nna_ideal(n_s, n_r), abs=0.01)
    with pytest.raises(ValueError, match="at least one sample"):
        nna_ideal(0, 4)


def test_1nna_by_hand():
    # samples at 0 and 1, references at 10 and 11 (1-D, as CD matrices): all classified right
    pos_s, pos_r = np.array([0.0, 1.0]), np.array([10.0, 11.0])
    d = lambda a, b: (a[:, None] - b[None]) ** 2  # noqa: E731
    got = mmd_cov_1nna_from(d(pos_s, pos_r), d(pos_s, pos_s), d(pos_r, pos_r))
    assert got["nna"] == 1.0 and got["mmd"] == pytest.approx(np.mean([81.0, 100.0]))
    assert got["cov"] == 0.5            # both samples pick reference 10


def test_uhd_and_tmd():
    partial = np.array([[0.0, 0, 0], [3, 0, 0]])
    contains = np.array([[0.0, 0, 0], [3, 0, 0], [5, 5, 5]])
    assert uhd(partial, [contains, contains]) == 0.0
    off = np.array([[0.0, 0, 0], [0, 1, 0]])   # the second partial point is 3 from its nearest
    assert uhd(partial, [contains, off]) == pytest.approx(1.5)    # mean of 0 and 3, not squared
    rng = np.random.default_rng(3)
    c = rng.random((30, 3))
    assert tmd([c, c, c]) == 0.0
    d = c + [0, 0, 0.5]
    # k = 2: each completion's mean CD to the other one, summed: 2 * CD
    assert tmd([c, d]) == pytest.approx(2 * chamfer_distance(c, d))
    with pytest.raises(ValueError):
        tmd([c])


def test_bad_clouds_are_refused():
    with pytest.raises(ValueError, match=r"shape \(n, 3\)"):
        chamfer_distance(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError):
        chamfer_distance(np.zeros((0, 3)), np.zeros((4, 3)))


def test_voxel_iou():
    a = np.zeros((4, 4, 4), bool)
    b = a.copy()
    a[0, 0, :2] = True
    b[0, 0, 1:3] = True
    assert voxel_iou(a, b) == pytest.approx(1 / 3)
    assert voxel_iou(a, a) == 1.0


def test_surface_points_lie_on_the_voxel_surface_in_design_units():
    occ = np.zeros((64, 64, 64), bool)
    occ[0:4, 10:20, 30:32] = True                        # z 0-4, y 10-20, x 30-32 voxels
    corners, axes = voxel_faces(occ)
    assert len(corners) == 2 * (4 * 10 + 4 * 2 + 10 * 2)
    pts = sample_points(occ, 2048, seed=0)
    assert pts.shape == (2048, 3)
    lo, hi = np.array([30, 10, 0]) / 64, np.array([32, 20, 4]) / 64      # x, y, z
    assert (pts >= lo - 1e-12).all() and (pts <= hi + 1e-12).all()
    on_face = np.isclose(pts, lo) | np.isclose(pts, hi)
    assert on_face.any(axis=1).all()                     # every point on some face of the box
    assert np.array_equal(pts, sample_points(occ, 2048, seed=0))
    assert not np.array_equal(pts, sample_points(occ, 2048, seed=1))
    # a 512^3 grid of the same box gives the same cloud up to sampling: scale is kept
    fine = occ.repeat(8, 0).repeat(8, 1).repeat(8, 2)
    assert chamfer_distance(pts, sample_points(fine, 2048, seed=0)) < 1e-4
    mc = sample_points(occ, 512, seed=0, method="mc")
    assert (mc >= lo - 1 / 64).all() and (mc <= hi + 1 / 64).all()
    with pytest.raises(ValueError, match="empty"):
        sample_points(np.zeros((8, 8, 8), bool))


def test_memory_benchmark_pieces():
    import torch

    from archcomplete.evaluate.memory import DecorGenerator2x, _decor_step, _estimate, _level_step
    from archcomplete.models.unet3d import UNetShape

    net = DecorGenerator2x(g=4)
    coarse = torch.zeros(1, 1, 8, 8, 8)
    coarse[0, 0, 2:4, 2:4, 2:4] = 1
    out = net(coarse)
    assert out.shape == (1, 1, 16, 16, 16)
    assert (out[0, 0][coarse[0, 0].repeat_interleave(2, 0).repeat_interleave(2, 1).repeat_interleave(2, 2) == 0] == 0).all()
    shape = UNetShape(base=8, mults=(1, 2), res_blocks=1)
    small, big = _estimate(_level_step(1, shape, 2)), _estimate(_level_step(1, shape, 8))
    params = sum(p.numel() for p in __import__("archcomplete.models.unet3d", fromlist=["UNet3D"]).UNet3D(shape).parameters())
    assert small > 4 * params * 4 / 2 ** 30            # weights, grads and two Adam moments at least
    assert big > 2.5 * (small - 4 * params * 4 / 2 ** 30)   # activations grow with the batch
    # a whole 16^3 -> 32^3 grid through the baseline needs more than a 32^3 patch batch through a level net
    assert _estimate(_decor_step(16, 8)) > _estimate(_level_step(2, shape, 8))


def test_empty_samples_match_nothing_and_1nna_tells_them_from_every_reference():
    a, b = np.zeros((4, 3)), np.ones((4, 3))
    refs, sample = [a, b], a - 0.01          # the sample is next to a, on the side away from b
    sr = pairwise_chamfer([sample], refs)
    ss, rr = pairwise_chamfer([sample]), pairwise_chamfer(refs)
    got = mmd_cov_1nna_from(sr, ss, rr, empty_samples=1)
    # the one non-empty sample covers a; the empty one covers nothing
    assert got["samples"] == 2 and got["empty"] == 1 and got["cov"] == 0.5
    assert got["mmd"] == pytest.approx((sr[0, 0] + sr[0, 1]) / 2)
    # 1-NNA over 4 clouds: sample a <-> ref a misclassify each other, ref b's nearest is ref a
    # (another reference: right), the empty sample is told apart (right): 2 of 4
    assert got["nna"] == pytest.approx(2 / 4)
    assert mmd_cov_1nna_from(sr, ss, rr)["nna"] == pytest.approx(1 / 3)      # the drop-empties variant
    none = mmd_cov_1nna([], refs, empty_samples=3)
    assert none["mmd"] is None and none["cov"] == 0.0 and none["nna"] == 1.0 and none["samples"] == 3


def test_nearest_in_blocks_searches_every_block():
    from archcomplete.evaluate.novelty import nearest_in, nearest_in_blocks

    rng = np.random.default_rng(5)
    gen = [rng.random((32, 3)) for _ in range(4)]
    train = [rng.random((32, 3)) * (1 + i) for i in range(9)]
    full_idx, full_cd = nearest_in(pairwise_chamfer(gen, train), k=3)
    ids = list(range(100, 109))
    blocks = [(ids[s:s + 2], train[s:s + 2]) for s in range(0, 9, 2)]
    idx, cd = nearest_in_blocks(gen, blocks, k=3)
    assert np.array_equal(idx, np.asarray(ids)[full_idx]) and np.allclose(cd, full_cd)
