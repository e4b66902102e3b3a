"""The VQGAN recipe (paper §4.2.1 and §4.4): loss alpha L_R + beta L_P^2.5 + gamma L_C +
delta L_D; Adam 1e-4 for the autoencoder and 1e-6 for the discriminator, which joins at
``disc_start`` (hinge losses)."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from archcomplete.design_space import OCCUPANCY_THRESHOLD
from archcomplete.models.discriminator import PatchGAN3D
from archcomplete.models.perceptual import Perceptual25D, load_vgg16
from archcomplete.models.vqgan import VQGAN
from archcomplete.train.augment import draw_turn, turn, turned_bounds
from archcomplete.train.box import Box, bounds_box
from archcomplete.train.config import TrainConfig
from archcomplete.train.data import StoreHouses
from archcomplete.train.data_parallel import data_parallel
from archcomplete.train.split import METADATA_KEY, Split, as_split


@dataclass(frozen=True)
class StepPlan:
    """What every micro-batch of one step shares: the box, and each position's turn (empty: none)."""

    box: Box
    turns: dict[int, tuple[int, bool]]


class VQGANRecipe:
    kind = "vqgan"

    def __init__(self, cfg: TrainConfig, device: torch.device, world: int, data: StoreHouses, split: Split):
        v = cfg.vqgan
        self.cfg, self.v, self.device, self.data, self.split = cfg, v, device, data, split
        self.model = VQGAN(v.shape).to(device)
        self.disc = PatchGAN3D(v.disc_channels).to(device)
        vgg, self.perceptual_provenance = load_vgg16(v.perceptual_weights)
        self.perceptual = Perceptual25D(vgg, size=v.perceptual_size).to(device)
        # one box for the whole training set (train/box.py): a step convolves only where houses are;
        # with box_per_batch a step takes its own batch's box (``plan``), the set's box normalising
        self.bounds = data.bounds() if v.box_margin is not None else None
        self.box = (bounds_box(self.bounds, v.box_margin) if v.box_margin is not None
                    else Box((0, 0, 0), (64, 64, 64)))
        if v.trains == "decoder":   # the tokens stay those of the weights it starts from
            self.model.encoder.requires_grad_(False)
            self.model.quantizer.requires_grad_(False)
        trained = [p for p in self.model.parameters() if p.requires_grad]
        self.modules = {"vqgan": self.model, "disc": self.disc}
        self.optimizers = {"vqgan": torch.optim.Adam(trained, lr=v.lr, betas=(0.5, 0.9)),
                           "disc": torch.optim.Adam(self.disc.parameters(), lr=v.disc_lr, betas=(0.5, 0.9))}
        # the lr is a function of the step alone (``lr_factor``, set in ``step``), so a run resumed
        # with a cooldown added is the run that had it from the start
        self.schedulers: dict[str, object] = {}
        self.total = cfg.steps_for(len(data))
        self.cooldown_start = cfg.cooldown_start(self.total)
        # the set's box grown to hold every turn: the box of an augmented step without box_per_batch
        bounds, margin = self.bounds, v.box_margin
        self.turned_box = (bounds_box(turned_bounds(bounds), margin)
                           if v.cooldown_augment and bounds is not None and margin is not None else self.box)

    def lr_factor(self, step: int) -> float:
        """1 without ``lr_floor``; else a cosine from 1 to the floor over the steps before the
        cooldown and, in it, a second cosine from ``cooldown_lr / lr`` to the floor (or the floor)."""
        floor, start, total = self.v.lr_floor, self.cooldown_start, self.total
        if floor is None:
            return 1.0
        if step < start:
            return floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * step / start))
        if self.v.cooldown_lr is None:
            return floor
        top, span = self.v.cooldown_lr / self.v.lr, max(1, total - start)
        return floor + (top - floor) * 0.5 * (1 + math.cos(math.pi * min(step - start, span) / span))

    def __len__(self) -> int:
        return len(self.data)

    @property
    def _box_voxels(self) -> int:
        """What the reconstruction loss is a mean over: the set's box (the step's box may be smaller)."""
        return int(np.prod(np.subtract(self.box.hi, self.box.lo)))

    def metadata(self) -> dict:
        box = {"lo": list(self.box.lo), "hi": list(self.box.hi), "fraction": round(self.box.fraction, 4)}
        return {"perceptual_weights": self.perceptual_provenance, "store": self.data.path,
                "houses": len(self.data), METADATA_KEY: self.split.to_dict(), "training_box": box}

    def wrap_ddp(self, device: torch.device) -> None:
        self.model = self.modules["vqgan"] = data_parallel(self.model, device, sync_buffers_in_forward=False)
        self.disc = self.modules["disc"] = data_parallel(self.disc, device, sync_buffers_in_forward=False)

    def plan(self, indices: list[int], step: int = 0) -> StepPlan:
        """The box of a step, from its whole (global) batch (the batch's own with box_per_batch),
        and in an augmented cooldown each house's turn, the box grown to hold every turn."""
        turns = ({i: draw_turn(self.cfg.seed, step, i) for i in indices}
                 if self.v.cooldown_augment and step >= self.cooldown_start else {})
        if self.bounds is None or not self.v.box_per_batch:
            return StepPlan(self.turned_box if turns else self.box, turns)
        bounds = self.bounds[np.asarray(indices)]
        return StepPlan(bounds_box(turned_bounds(bounds) if turns else bounds, self.v.box_margin), turns)

    def batch(self, indices: list[int], device: torch.device,
              plan: StepPlan | None = None) -> tuple[torch.Tensor, Box]:
        """A micro-batch, turned as planned and cut to its step's box, and the box."""
        plan = plan or StepPlan(self.box, {})
        grids = self.data.many(indices)
        if plan.turns:
            grids = torch.stack([turn(g, *plan.turns[i]) for g, i in zip(grids, indices)])
        return plan.box.cut(grids).contiguous().to(device), plan.box

    def step(self, micro: list[tuple[torch.Tensor, Box]], step: int, sync) -> dict:
        v = self.v
        gan = step >= v.disc_start
        opt_g, opt_d = self.optimizers["vqgan"], self.optimizers["disc"]
        opt_g.zero_grad(set_to_none=True)
        sums = {"loss": 0.0, "rec": 0.0, "perceptual": 0.0, "vq": 0.0, "gen": 0.0, "disc": 0.0,
                "iou": 0.0, "perplexity": 0.0, "codes_used": 0.0}
        fakes = []
        for k, (x, box) in enumerate(micro):
            with sync(self.model, k == len(micro) - 1):
                logits, vq_loss, stats = self.model(x)
                logits = logits.float()   # the losses in fp32 under any autocast
                p = torch.sigmoid(logits)
                rec = F.binary_cross_entropy_with_logits(logits, x, pos_weight=torch.tensor(v.pos_weight, device=x.device),
                                                         reduction="sum") / (x.shape[0] * self._box_voxels)
                perc = self.perceptual(p, x, box) if v.beta else logits.new_zeros(())
                loss = v.alpha * rec + v.beta * perc + v.gamma * vq_loss
                if gan:
                    gen = -self.disc(p).float().mean()
                    loss = loss + v.delta * gen
                    sums["gen"] += float(gen.detach()) / len(micro)
                (loss / len(micro)).backward()
            fakes.append(p.detach())
            pred = p.detach() > OCCUPANCY_THRESHOLD
            truth = x > OCCUPANCY_THRESHOLD
            sums["iou"] += float((pred & truth).sum() / (pred | truth).sum().clamp(min=1)) / len(micro)
            for name, val in (("loss", loss), ("rec", rec), ("perceptual", perc), ("vq", vq_loss),
                              ("perplexity", stats["perplexity"]), ("codes_used", stats["codes_used"])):
                sums[name] += float(val.detach()) / len(micro)
        for group in opt_g.param_groups:
            group["lr"] = v.lr * self.lr_factor(step)
        opt_g.step()
        if gan:
            opt_d.zero_grad(set_to_none=True)
            for k, ((x, _), fake) in enumerate(zip(micro, fakes)):
                with sync(self.disc, k == len(micro) - 1):
                    d_loss = F.relu(1 - self.disc(x).float()).mean() + F.relu(1 + self.disc(fake).float()).mean()
                    (d_loss / len(micro)).backward()
                sums["disc"] += float(d_loss.detach()) / len(micro)
            opt_d.step()
        return sums | {"disc_weight": v.delta if gan else 0.0}


def vqgan_recipe(store: str, split: Split | list[int] | None = None):
    """A factory the engine calls once the process group exists; ``split`` (a Split, or
    positions among the valid houses, None: all) is what trains and what the checkpoint records."""
    def make(cfg: TrainConfig, device: torch.device, world: int) -> VQGANRecipe:
        chosen = as_split(store, split)
        return VQGANRecipe(cfg, device, world, StoreHouses(store, list(chosen.positions)), chosen)
    return make
