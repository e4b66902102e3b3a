"""The stage-1 networks: shapes, the quantiser's gradients, PatchGAN's receptive field, the
2.5D perceptual loss, VGG-16 loading, and the mini-GPT (KV cache, overfitting)."""

from __future__ import annotations

import pytest
import torch

from archcomplete.errors import InputError
from archcomplete.models.discriminator import PatchGAN3D, receptive_field
from archcomplete.models.perceptual import Perceptual25D, VGG16Features, load_vgg16
from archcomplete.models.transformer import GPTShape, MiniGPT
from archcomplete.models.vqgan import VQGAN, VectorQuantizer, VQGANShape

TINY = VQGANShape(channels=(8, 16, 16, 32), res_blocks=1, codebook_size=64, code_dim=16, restart_every=2)


def test_vqgan_shapes_and_token_counts():
    torch.manual_seed(0)
    m = VQGAN(TINY)
    x = (torch.rand(2, 1, 64, 64, 64) > 0.9).float()
    logits, vq_loss, stats = m(x)
    assert logits.shape == x.shape and vq_loss.ndim == 0
    ids = m.encode(x, precision="fp32")    # as the forward above ran: no autocast
    assert ids.shape == (2, 512) and ids.dtype == torch.long and 0 <= int(ids.min()) and int(ids.max()) < 64
    assert torch.equal(stats["ids"].flatten(1), ids)
    probs = m.decode(ids)
    assert probs.shape == (2, 1, 64, 64, 64) and 0 <= float(probs.min()) and float(probs.max()) <= 1


def test_quantiser_gradients_reach_the_encoder():
    torch.manual_seed(0)
    m = VQGAN(TINY)
    x = (torch.rand(1, 1, 64, 64, 64) > 0.9).float()
    logits, _, _ = m(x)
    torch.nn.functional.binary_cross_entropy_with_logits(logits, x).backward()  # reconstruction only
    first = m.encoder.net[0].weight.grad
    assert first is not None and float(first.abs().sum()) > 0
    assert m.quantizer.codebook.weight.grad is None or float(m.quantizer.codebook.weight.grad.abs().sum()) == 0


def test_commitment_on_the_encoder_and_codebook_term_on_the_codes():
    torch.manual_seed(0)
    q = VectorQuantizer(k=16, d=4, beta=0.25, restart_every=0)
    z = torch.randn(2, 4, 2, 2, 2, requires_grad=True)
    zq_st, loss, stats = q(z)
    zq = q.embed(stats["ids"]).detach()
    loss.backward()
    n = z.numel()
    # d/dz of beta * mean((z - sg zq)^2); the codebook term does not reach z
    assert torch.allclose(z.grad, 0.25 * 2 * (z.detach() - zq) / n, atol=1e-7)
    # d/de of mean((e - sg z)^2) summed over the positions that picked e; no beta there
    expected = torch.zeros_like(q.codebook.weight)
    flat_z = z.detach().permute(0, 2, 3, 4, 1).reshape(-1, 4)
    for pos, code in enumerate(stats["ids"].flatten().tolist()):
        expected[code] += 2 * (q.codebook.weight[code].detach() - flat_z[pos]) / n
    assert torch.allclose(q.codebook.weight.grad, expected, atol=1e-7)
    assert torch.allclose(zq_st, zq + (z - z.detach()))  # straight-through value


def test_dead_codes_restart_from_encoder_outputs():
    torch.manual_seed(0)
    q = VectorQuantizer(k=32, d=4, beta=0.25, restart_every=2)
    q.train()
    z = 5.0 + 0.1 * torch.randn(4, 4, 4, 4, 4)  # far from the tiny initial codebook: one code wins
    used_before = int(q(z)[2]["codes_used"])
    q(z)                                    # step 2: dead codes restart from these outputs
    used_after = int(q(z)[2]["codes_used"])
    assert used_before <= 3 and used_after > 3 * used_before


def test_patchgan_receptive_field_is_8():
    d = PatchGAN3D(channels=4)
    assert receptive_field(d) == 8  # 1 + (4-1)*1 + (3-1)*2 + (1-1)*2
    # empirically, with the normalisation (which pools statistics over the volume) removed
    d.net[3] = torch.nn.Identity()
    x = torch.zeros(1, 1, 32, 32, 32, requires_grad=True)
    out = d(x)
    assert out.shape[-3:] == (16, 16, 16)
    out[0, 0, 8, 8, 8].backward()
    support = torch.nonzero(x.grad[0, 0].abs() > 0)
    assert (support.max(0).values - support.min(0).values + 1).tolist() == [8, 8, 8]


@pytest.fixture(scope="module")
def perceptual():
    vgg, provenance = load_vgg16("random")
    assert provenance.startswith("random (seed")
    return Perceptual25D(vgg)


def test_perceptual_loss_zero_for_equal_grids_and_grows_with_difference(perceptual):
    g = torch.Generator().manual_seed(0)
    a = (torch.rand(1, 1, 64, 64, 64, generator=g) > 0.95).float()
    assert float(perceptual(a, a)) == 0.0
    losses = []
    for k in (10, 1000, 20000):
        b = a.clone().flatten()
        idx = torch.randperm(b.numel(), generator=g)[:k]
        b[idx] = 1 - b[idx]
        losses.append(float(perceptual(b.view_as(a), a)))
    assert 0 < losses[0] < losses[1] < losses[2]
    assert len(Perceptual25D.projections(a)) == 3


@pytest.mark.parametrize("shape,size", [((2, 1, 40, 40, 24), 32), ((1, 1, 32, 48, 40), None)])
def test_perceptual_loss_batches_the_planes_as_eq3_averages_them(perceptual, shape, size):
    """One VGG call for the three planes of each grid gives Eq. 3 plane by plane (the mean of
    the three planes' layer sums), and its gradient; non-cubic planes without a common size
    go one by one. A target that needs a gradient gets one."""
    import torch.nn.functional as F

    loss = Perceptual25D(perceptual.vgg, size=size)
    g = torch.Generator().manual_seed(1)
    a = torch.rand(shape, generator=g, requires_grad=True)
    b = (torch.rand(shape, generator=g) > 0.5).float().requires_grad_()
    by_plane = 0.0
    for p, t in zip(loss.projections(a), loss.projections(b)):
        for w, fp, ft in zip(loss.layer_weights, loss._features(loss._resized(p)), loss._features(loss._resized(t))):
            by_plane = by_plane + w * (F.normalize(fp, dim=1, eps=1e-8) - F.normalize(ft, dim=1, eps=1e-8)
                                       ).pow(2).sum(1).mean()
    by_plane = by_plane / 3
    ref_a, ref_b = torch.autograd.grad(by_plane, (a, b))
    batched = loss(a, b)
    got_a, got_b = torch.autograd.grad(batched, (a, b))
    assert float(batched.detach()) == pytest.approx(float(by_plane.detach()), rel=1e-6)
    assert torch.allclose(got_a, ref_a, rtol=1e-4, atol=1e-9) and torch.allclose(got_b, ref_b, rtol=1e-4, atol=1e-9)


def test_vgg_weights_load_from_a_torchvision_state_dict_or_fail_clearly(tmp_path):
    net = VGG16Features()
    state = {f"features.{k}": v for k, v in net.features.state_dict().items()}
    state["classifier.0.weight"] = torch.zeros(2, 2)  # torchvision files carry the classifier too
    torch.save(state, tmp_path / "vgg16.pth")
    loaded, provenance = load_vgg16(tmp_path / "vgg16.pth")
    assert torch.equal(loaded.features[0].weight, net.features[0].weight) and "state dict" in provenance
    with pytest.raises(InputError, match="no VGG-16 weights"):
        load_vgg16(tmp_path / "absent.pth")
    torch.save({"features.0.weight": torch.zeros(1)}, tmp_path / "wrong.pth")
    with pytest.raises(InputError, match="not a torchvision VGG-16 state dict"):
        load_vgg16(tmp_path / "wrong.pth")
    (tmp_path / "junk.pth").write_bytes(b"not a checkpoint")
    with pytest.raises(InputError, match="not a readable state dict"):
        load_vgg16(tmp_path / "junk.pth")


SMALL_GPT = GPTShape(codebook_size=32, block_size=65, n_layer=2, n_head=2, n_embd=32)


def test_kv_cache_sampling_equals_full_recomputation():
    torch.manual_seed(0)
    gpt = MiniGPT(SMALL_GPT).eval()
    a = gpt.generate(3, length=64, top_k=8, generator=torch.Generator().manual_seed(7), use_cache=True)
    b = gpt.generate(3, length=64, top_k=8, generator=torch.Generator().manual_seed(7), use_cache=False)
    assert a.shape == (3, 64) and torch.equal(a, b)
    assert int(a.max()) < 32  # never the start token


def test_transformer_overfits_a_token_set():
    torch.manual_seed(0)
    gpt = MiniGPT(SMALL_GPT)
    data = torch.randint(0, 32, (4, 64), generator=torch.Generator().manual_seed(1))
    opt = torch.optim.AdamW(gpt.parameters(), lr=3e-3)
    first = gpt.loss(data).item()
    for _ in range(150):
        opt.zero_grad()
        loss = gpt.loss(data)
        loss.backward()
        opt.step()
    assert first > 3.0 and loss.item() < 0.2
    # and with corruption the targets stay the clean tokens
    assert gpt.loss(data, pkeep=0.5, generator=torch.Generator().manual_seed(0)).item() > loss.item()


def test_context_is_513_with_its_own_start_token():
    gpt = MiniGPT(GPTShape(n_layer=1, n_head=2, n_embd=16))
    assert gpt.sos == 512 and gpt.tok.num_embeddings == 513 and gpt.pos.num_embeddings == 513
    assert gpt(torch.zeros(1, 513, dtype=torch.long)).shape == (1, 513, 512)
    with pytest.raises(ValueError, match="exceeds the context"):
        gpt(torch.zeros(1, 514, dtype=torch.long))
