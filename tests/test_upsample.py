"""Stage-2 machinery: patch positions, unfold/fold, Gaussian windows, the sparse tiles, the
diffusion schedules and samplers, and whole-grid upsampling with exact empty-patch skipping."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from archcomplete.models.diffusion import (
    Sampler,
    cosine_schedule,
    ddim_step,
    ddim_timesteps,
    linear_schedule,
    masked_eps_loss,
    q_sample,
    subdivide,
)
from archcomplete.models.unet3d import UNet3D, UNetShape
from archcomplete.upsample.level import upsample_level
from archcomplete.upsample.patches import fold, gaussian_window, patch_corners, patch_positions, tile_size, unfold
from archcomplete.upsample.tiles import TileGrid
from archcomplete.voxels.subdivision import subdivided

LEVELS = [(64, 8), (128, 16), (256, 32)]          # (grid, input patch) of levels 1-3
SIZES = LEVELS + [(40, 8), (20, 8), (96, 16), (16, 16), (50, 12)]


@pytest.mark.parametrize("R,p", SIZES)
def test_positions_cover_the_grid_with_quarter_overlap(R, p):
    pos = patch_positions(R, p)
    assert pos[0] == 0 and pos[-1] == R - p
    assert pos == sorted(set(pos))
    s = p - p // 4
    assert all(b - a == s for a, b in zip(pos[:-2], pos[1:-1]))        # regular stride but the snapped last
    assert 0 < pos[-1] - pos[-2] <= s if len(pos) > 1 else True
    covered = np.zeros(R, bool)
    for q in pos:
        covered[q:q + p] = True
    assert covered.all()


def test_level_positions_are_the_documented_ones():
    assert patch_positions(64, 8) == [0, 6, 12, 18, 24, 30, 36, 42, 48, 54, 56]
    assert len(patch_corners(64, 8)) == 11 ** 3
    assert patch_positions(256, 32)[-3:] == [192, 216, 224]


@pytest.mark.parametrize("R,p", SIZES)
def test_unfold_fold_reproduces_the_grid_exactly(R, p):
    rng = np.random.default_rng(R * 31 + p)
    grid = np.where(rng.random((R, R, R)) < 0.3, 1.0, -1.0).astype(np.float32)
    corners = patch_corners(R, p)
    patches = unfold(grid, p, corners)
    assert patches.shape == (len(corners), p, p, p)
    for window in (None, gaussian_window(p)):
        back, weight = fold(patches, R, corners, window)
        assert np.array_equal(back, grid)
        assert (weight > 0).all()


def test_gaussian_weights_sum_as_they_should():
    R, p = 40, 8
    corners = patch_corners(R, p)
    w = gaussian_window(p)
    assert w.max() == 1.0 and np.isclose(w[3:5, 3:5, 3:5], w.max(), atol=0.2).all()
    assert np.allclose(w, w[::-1]) and np.allclose(w, w.transpose(2, 1, 0))   # symmetric
    assert w.min() >= 1e-3
    _, total = fold(np.zeros((len(corners), p, p, p), np.float32), R, corners, w)
    # the fold's total weight equals the sum of the windows over the patches covering each voxel
    explicit = np.zeros((R, R, R))
    for z, y, x in corners:
        explicit[z:z + p, y:y + p, x:x + p] += w
    assert np.allclose(total, explicit, rtol=1e-6)
    # so the normalised weights of the patches covering a voxel sum to one
    norm = np.zeros((R, R, R))
    for z, y, x in corners:
        norm[z:z + p, y:y + p, x:x + p] += w / total[z:z + p, y:y + p, x:x + p]
    assert np.allclose(norm, 1.0, atol=1e-5)
    # interior voxels of a patch outweigh its border where two patches overlap
    assert w[p // 2, p // 2, p // 2] > 10 * w[0, p // 2, p // 2]


def test_tiles_gather_and_scatter_match_dense_indexing():
    R, P = 64, 16
    g = tile_size(R, P)
    assert g == 4 and all(q % g == 0 for q in patch_positions(R, P)) and P % g == 0
    rng = np.random.default_rng(0)
    active = rng.random((R // g,) * 3) < 0.4
    tiles = TileGrid(active, g)
    dense = rng.standard_normal((R, R, R)).astype(np.float32)
    state = tiles.from_dense(dense, -1.0)
    expect = np.where(np.repeat(np.repeat(np.repeat(active, g, 0), g, 1), g, 2), dense, -1.0)
    assert np.array_equal(tiles.to_dense(state, empty=-1.0), expect)
    corners = patch_corners(R, P)[::37]
    ids = tiles.ids(corners, P)
    got = tiles.gather(state, ids).numpy()
    assert np.array_equal(got, unfold(expect, P, corners))
    acc = tiles.new(0.0)
    tiles.scatter_add(acc, ids, torch.ones((len(corners), P, P, P)))
    count = np.zeros((R, R, R), np.float32)
    for z, y, x in corners:
        count[z:z + P, y:y + P, x:x + P] += 1
    stored = np.repeat(np.repeat(np.repeat(active, g, 0), g, 1), g, 2)
    assert np.array_equal(tiles.to_dense(acc, empty=0.0), np.where(stored, count, 0))


# -- diffusion -----------------------------------------------------------------------------

def test_schedules_match_their_closed_forms():
    lin = linear_schedule(1000)
    betas = np.linspace(1e-4, 0.02, 1000)
    assert np.allclose(lin.alpha_bar.numpy(), np.cumprod(1 - betas))
    cos = cosine_schedule(1000)
    f = lambda t: math.cos((t / 1000 + 0.008) / 1.008 * math.pi / 2) ** 2  # noqa: E731
    for t in (0, 10, 500, 900):
        assert math.isclose(float(cos.alpha_bar[t]), f(t + 1) / f(0), rel_tol=1e-9)


def test_ddim_timesteps_and_step_match_the_closed_form():
    ts = ddim_timesteps(1000, 100)
    assert len(ts) == 100 and ts[0] == 999 and ts[-1] == 0 and ts == sorted(ts, reverse=True)
    assert ddim_timesteps(1000, 1) == [999]
    with pytest.raises(ValueError):
        ddim_timesteps(1000, 0)
    sched = linear_schedule()
    ab = sched.alpha_bar
    g = torch.Generator().manual_seed(0)
    x0 = torch.where(torch.rand((2, 8, 8, 8), generator=g) < 0.5, 1.0, -1.0)
    eps = torch.randn(x0.shape, generator=g)
    for t, prev in ((999, 989), (500, 490), (10, 0)):
        x_t = ab[t].sqrt().float() * x0 + (1 - ab[t]).sqrt().float() * eps
        # with the true noise, eta = 0 lands exactly on the forward process at the earlier step
        out = ddim_step(x_t, eps, float(ab[t]), float(ab[prev]), 0.0, None)
        expect = ab[prev].sqrt().float() * x0 + (1 - ab[prev]).sqrt().float() * eps
        assert torch.allclose(out, expect, atol=1e-4)
    # eta = 1 between consecutive steps is DDPM: sigma^2 = the posterior variance
    t = 400
    z = torch.randn(x0.shape, generator=g)
    x_t = ab[t].sqrt().float() * x0 + (1 - ab[t]).sqrt().float() * eps
    a, b = float(ab[t]), float(ab[t - 1])
    sigma = math.sqrt((1 - b) / (1 - a) * (1 - a / b))
    got = ddim_step(x_t, eps, a, b, 1.0, z) - ddim_step(x_t, eps, a, b, 1.0, torch.zeros_like(z))
    assert torch.allclose(got, sigma * z, atol=1e-5)
    assert math.isclose(sigma ** 2, float(sched.betas[t]) * (1 - b) / (1 - a), rel_tol=1e-6)


def test_forward_process_and_loss_live_inside_the_mask():
    sched = linear_schedule()
    x0 = torch.ones((1, 1, 4, 4, 4))
    mask = torch.zeros_like(x0, dtype=torch.bool)
    mask[..., :2] = True
    x_t = q_sample(x0, torch.tensor([999]), torch.randn(x0.shape), sched, mask)
    assert (x_t[~mask] == -1).all() and (x_t[mask] != -1).all()
    eps = torch.randn(x0.shape)
    off = eps.clone()
    off[~mask] += 100.0
    assert masked_eps_loss(off, eps, mask) == 0.0                    # errors outside the mask do not count
    assert masked_eps_loss(eps + 1, eps, mask) == pytest.approx(1.0)


# -- whole grids ---------------------------------------------------------------------------

def _oracle(sched):
    """A denoiser that knows the answer is the subdivided input: x0 = cond."""
    ab = sched.alpha_bar

    def eps(x_t, cond, t):
        a = ab[t].float().reshape(-1, 1, 1, 1, 1)
        return (x_t - a.sqrt() * cond) / (1 - a).sqrt()
    return eps


def _sparse_grid(R, p=8, seed=0):
    """Random mass in a box about two patches wide, off the grid's corner: most patches empty."""
    rng = np.random.default_rng(seed)
    g = np.zeros((R, R, R), bool)
    a, n = p // 2 + 1, 2 * p + 3
    g[a:a + n, a + 1:a + 1 + n, a:a + n - 2] = rng.random((n, n, n - 2)) < 0.4
    return g


@pytest.mark.parametrize("R,p", LEVELS + [(40, 8)])
@pytest.mark.parametrize("fusion", ["average", "gaussian"])
def test_identity_model_reproduces_the_subdivided_input(R, p, fusion):
    sched = linear_schedule()
    coarse = _sparse_grid(R, p)
    out, stats = upsample_level(coarse, _oracle(sched), p, sched, Sampler("ddim", 3, eta=0.5), fusion, batch=4)
    assert out.shape == (2 * R,) * 3
    assert np.array_equal(out, subdivide(torch.from_numpy(coarse)).numpy())
    assert stats.skipped > 0 and stats.denoised + stats.skipped == stats.patches == len(patch_corners(R, p))


def _random_unet(seed=0):
    torch.manual_seed(seed)
    net = UNet3D(UNetShape(base=8, mults=(1, 2), res_blocks=1)).eval()
    torch.nn.init.normal_(net.out[-1].weight, std=0.3)   # the zero-initialised head would predict no noise
    return lambda x, c, t: net(x, c, t)


@pytest.mark.parametrize("fusion,sampler", [("average", Sampler("ddim", 3)), ("gaussian", Sampler("ddim", 3, eta=1.0)),
                                            ("average", Sampler("ddim", 2, eta=1.0)), ("gaussian", Sampler("ddim", 3))])
def test_skipping_empty_patches_is_bit_identical(fusion, sampler):
    sched = linear_schedule()
    coarse = _sparse_grid(32, seed=3)
    model = _random_unet()
    skip, s1 = upsample_level(coarse, model, 8, sched, sampler, fusion, batch=4, seed=7, skip_empty=True)
    dense, s2 = upsample_level(coarse, model, 8, sched, sampler, fusion, batch=4, seed=7, skip_empty=False)
    mask = subdivide(torch.from_numpy(coarse)).numpy()
    assert s1.skipped > 0 and s2.skipped == 0 and s2.denoised == s2.patches
    assert 0 < skip.sum() < mask.sum()                    # a real prediction: some pruned, some kept
    assert np.array_equal(skip, dense)


def test_output_never_leaves_the_subdivided_input():
    sched = linear_schedule()
    coarse = _sparse_grid(32, seed=5)
    mask = subdivide(torch.from_numpy(coarse)).numpy()

    def everything_is_mass(x_t, cond, t):   # eps for x0 = +1 everywhere
        a = sched.alpha_bar[t].float().reshape(-1, 1, 1, 1, 1)
        return (x_t - a.sqrt()) / (1 - a).sqrt()
    for fusion in ("average", "gaussian"):
        out, _ = upsample_level(coarse, everything_is_mass, 8, sched, Sampler("ddim", 2), fusion, batch=4)
        assert np.array_equal(out, mask)
        out, _ = upsample_level(coarse, _random_unet(1), 8, sched, Sampler("ddim", 2), fusion, batch=4)
        assert not (out & ~mask).any()


@pytest.mark.parametrize("fusion", ["average", "gaussian"])
def test_a_half_overlap_unfolds_more_patches_and_folds_back_the_same_way(fusion):
    """Half-patch overlap: its own patch positions, and the identity model still gives the
    subdivided input; with a trained-like model skipping stays bit-identical."""
    sched = linear_schedule()
    coarse = _sparse_grid(32, seed=3)
    out, stats = upsample_level(coarse, _oracle(sched), 8, sched, Sampler("ddim", 3), fusion, batch=4, overlap=4)
    assert np.array_equal(out, subdivide(torch.from_numpy(coarse)).numpy())
    assert stats.patches == len(patch_corners(32, 8, overlap=4)) == 7 ** 3 > len(patch_corners(32, 8)) == 5 ** 3
    model = _random_unet()
    skip, _ = upsample_level(coarse, model, 8, sched, Sampler("ddim", 2), fusion, batch=4, seed=7, overlap=4)
    dense, _ = upsample_level(coarse, model, 8, sched, Sampler("ddim", 2), fusion, batch=4, seed=7, overlap=4,
                              skip_empty=False)
    quarter, _ = upsample_level(coarse, model, 8, sched, Sampler("ddim", 2), fusion, batch=4, seed=7)
    assert np.array_equal(skip, dense) and not np.array_equal(skip, quarter)
    same, _ = upsample_level(coarse, model, 8, sched, Sampler("ddim", 2), fusion, batch=4, seed=7, overlap=2)
    assert np.array_equal(same, quarter)   # the default is the paper's quarter, spelt out


def test_unknown_fusion_and_bad_grids_are_refused():
    sched = linear_schedule()
    with pytest.raises(ValueError, match="fusion"):
        upsample_level(np.zeros((16,) * 3, bool), _oracle(sched), 8, sched, fusion="median")
    with pytest.raises(ValueError, match="cubic"):
        upsample_level(np.zeros((16, 16, 8), bool), _oracle(sched), 8, sched)
    with pytest.raises(ValueError):
        Sampler("euler")
    with pytest.raises(ValueError, match="overlap must lie in"):
        upsample_level(np.zeros((16,) * 3, bool), _oracle(sched), 8, sched, overlap=8)


def _counts(houses, model, subdivision):
    """heldout_counts-shaped data: per patch its house and (intersection, union) pairs."""
    out = {"house": np.asarray(houses)}
    for name, pairs in (("model", model), ("subdivision", subdivision)):
        out[f"{name}_inter"] = np.asarray([i for i, _ in pairs])
        out[f"{name}_union"] = np.asarray([u for _, u in pairs])
    return out


def test_pooled_iou_counts_every_voxel_once_and_resampled_patches_again():
    from archcomplete.upsample.evaluate import pooled_iou

    c = _counts([0, 0, 1], [(3, 4), (1, 4), (0, 0)], [(1, 4), (1, 4), (0, 0)])
    assert pooled_iou(c, "model") == 4 / 8          # not the mean of per-patch IoUs (0.75, 0.25, 1)
    assert pooled_iou(c, "model", np.array([0, 0, 2])) == 6 / 8
    assert pooled_iou(c, "subdivision", np.array([2])) == 1.0   # nothing true, nothing made


def test_the_margins_interval_resamples_houses_and_holds_the_estimate():
    from archcomplete.upsample.evaluate import margin_interval, pooled_iou

    same = _counts([0, 1, 2], [(2, 4), (1, 4), (3, 4)], [(2, 4), (1, 4), (3, 4)])
    assert margin_interval(same, reps=200) == (0.0, 0.0)
    # every house's margin is 0.25: so is every resample's
    even = _counts([0, 0, 1, 2], [(3, 4), (3, 4), (3, 4), (3, 4)], [(2, 4), (2, 4), (2, 4), (2, 4)])
    lo, hi = margin_interval(even, reps=200)
    assert lo == pytest.approx(0.25) and hi == pytest.approx(0.25)
    mixed = _counts(list(range(8)), [(4, 4)] * 4 + [(1, 4)] * 4, [(2, 4)] * 8)
    lo, hi = margin_interval(mixed, reps=500)
    estimate = pooled_iou(mixed, "model") - pooled_iou(mixed, "subdivision")
    assert lo < estimate < hi and lo < 0 < hi
    assert margin_interval(mixed, reps=500) == (lo, hi)   # seeded


def test_numpy_and_torch_subdivision_agree_and_make_blocks():
    """voxels.subdivision (evaluation, validation, the applications) and models.diffusion's
    torch form (training, sampling) are the same map, over the last three axes of a batch."""
    rng = np.random.default_rng(3)
    occ = rng.random((2, 3, 4, 5)) > 0.5
    for factor in (1, 2, 3):
        out = subdivided(occ, factor)
        assert out.shape == (2, 3 * factor, 4 * factor, 5 * factor) and out.dtype == bool
        assert np.array_equal(out, subdivide(torch.from_numpy(occ), factor).numpy())
        assert np.array_equal(out[:, ::factor, ::factor, ::factor], occ)           # each block is its voxel
        assert out.sum() == occ.sum() * factor ** 3
    with pytest.raises(ValueError, match="factor must be >= 1"):
        subdivided(occ, 0)
