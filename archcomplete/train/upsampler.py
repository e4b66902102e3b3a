"""The stage-2 recipe (paper §4.3-4.4): one 3D conditional DDPM per level, trained on the
store's (coarse, fine) chunk pairs with the epsilon loss, Adam 1e-4, and an EMA of the
weights that sampling uses.

The diffusion runs only inside the subdivided coarse patch (see models/diffusion.py), so
the loss averages over those voxels. The network predicts epsilon (the paper's loss) or,
with ``prediction = "x0"``, the fine occupancy's logits (BCE). Diffusion steps and noise come from a generator
seeded by (seed, step), so a resumed run draws what the uninterrupted one would have.
"""

from __future__ import annotations

import copy

import torch

from archcomplete.models.diffusion import make_schedule, masked_eps_loss, masked_x0_loss, q_sample, subdivide, to_signed
from archcomplete.models.unet3d import UNet3D
from archcomplete.seeds import torch_seed
from archcomplete.train.config import TrainConfig
from archcomplete.train.data import StorePatchPairs, crop_pairs
from archcomplete.train.data_parallel import data_parallel
from archcomplete.train.split import METADATA_KEY, Split, as_split


class UpsamplerRecipe:
    kind = "upsampler"

    def __init__(self, cfg: TrainConfig, device: torch.device, world: int, data: StorePatchPairs, split: Split):
        d = cfg.ddpm
        self.split = split
        d.shape.check(2 * d.coarse_size)
        self.cfg, self.d, self.device, self.data = cfg, d, device, data
        self.schedule = make_schedule(d.schedule, d.timesteps)
        self.model = UNet3D(d.shape).to(device)
        self.ema = copy.deepcopy(self.model).requires_grad_(False).eval()
        self.modules = {"unet": self.model, "ema": self.ema}
        self.optimizers = {"unet": torch.optim.Adam(self.model.parameters(), lr=d.lr)}
        self.schedulers = {}   # the lr follows cfg.lr_factor of the step (stateless: see step)
        self.total = cfg.steps_for(len(data))
        self.world = world

    def __len__(self) -> int:
        return len(self.data)

    def metadata(self) -> dict:
        return {"level": self.d.level, "coarse": self.data.coarse_name, "fine": self.data.fine_name,
                "store": self.data.path, "patch_pairs": len(self.data), METADATA_KEY: self.split.to_dict()}

    def wrap_ddp(self, device: torch.device) -> None:
        self.model = self.modules["unet"] = data_parallel(self.model, device)

    def batch(self, indices: list[int], device: torch.device):
        coarse, fine = self.data.many(indices)
        return indices, coarse.to(device), fine.to(device)

    def noised(self, indices: list[int], coarse: torch.Tensor, fine: torch.Tensor, step: int):
        """(x_t, cond, t, eps, mask, fine) of a micro-batch, cropped to the level's patch when it
        is smaller than the chunk; crops, t and eps are seeded per sample."""
        T = self.schedule.T
        # per sample, so the draw does not depend on how the batch is split
        gens = [torch.Generator().manual_seed(torch_seed((self.cfg.seed * 1_000_003 + step) * 1_000_033 + i)) for i in indices]
        coarse, fine = crop_pairs(coarse, fine, self.d.coarse_size, gens)
        ts, eps = [], []
        for g in gens:
            ts.append(torch.randint(0, T, (1,), generator=g))
            eps.append(torch.randn(fine.shape[1:], generator=g))
            # drawn after the rest, and only when asked for: runs without it draw what they always did
            if self.d.final_step_fraction and float(torch.rand(1, generator=g)) < self.d.final_step_fraction:
                ts[-1] = torch.full((1,), T - 1, dtype=ts[-1].dtype)
        t = torch.cat(ts).to(fine.device)
        eps = torch.stack(eps)[:, None].to(fine.device)
        mask = subdivide(coarse)[:, None]
        x0 = to_signed(fine)[:, None]
        x_t = q_sample(x0, t, eps, self.schedule, mask)
        return x_t, to_signed(mask), t, eps, mask, fine

    def step(self, micro: list, step: int, sync) -> dict:
        opt = self.optimizers["unet"]
        opt.zero_grad(set_to_none=True)
        total = 0.0
        for k, (indices, coarse, fine) in enumerate(micro):
            with sync(self.model, k == len(micro) - 1):
                x_t, cond, t, eps, mask, fine = self.noised(indices, coarse, fine, step)
                out = self.model(x_t, cond, t)
                loss = (masked_x0_loss(out, fine[:, None], mask) if self.d.prediction == "x0"
                        else masked_eps_loss(out, eps, mask))
                (loss / len(micro)).backward()
            total += float(loss.detach()) / len(micro)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        for group in opt.param_groups:
            group["lr"] = self.d.lr * self.cfg.lr_factor(step, self.total)
        opt.step()
        self._update_ema()
        return {"loss": total}

    @torch.no_grad()
    def _update_ema(self) -> None:
        net = self.model.module if hasattr(self.model, "module") else self.model
        for e, p in zip(self.ema.parameters(), net.parameters()):
            e.lerp_(p.detach(), 1 - self.d.ema_decay)
        for e, b in zip(self.ema.buffers(), net.buffers()):
            e.copy_(b)


def upsampler_recipe(store: str, split: Split | list[int] | None = None):
    """A factory the engine calls once the process group exists; the level is the config's,
    ``split`` (a Split, or positions among the valid houses, None: all) the houses whose chunks train."""
    def make(cfg: TrainConfig, device: torch.device, world: int) -> UpsamplerRecipe:
        chosen = as_split(store, split)
        return UpsamplerRecipe(cfg, device, world, StorePatchPairs(store, cfg.ddpm.level, list(chosen.positions)),
                               chosen)
    return make
