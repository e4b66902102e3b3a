"""The transformer recipe (paper §4.2.2 and §4.4): next-token prediction over a VQGAN's
tokens with Bernoulli input corruption (``pkeep``), AdamW with cosine annealing from
2.5e-4 to 1e-5."""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path

import numpy as np
import torch

from archcomplete.errors import InputError, OptionError
from archcomplete.models.transformer import MiniGPT
from archcomplete.train.config import TrainConfig
from archcomplete.train.data_parallel import data_parallel
from archcomplete.train.split import METADATA_KEY, Split, as_split


class TransformerRecipe:
    kind = "transformer"

    def __init__(self, cfg: TrainConfig, device: torch.device, world: int, tokens: np.ndarray, meta: dict):
        g = cfg.gpt
        if tokens.ndim != 2 or tokens.shape[1] + 1 > g.shape.block_size:
            raise OptionError(f"token sequences of shape {tokens.shape} do not fit a context of {g.shape.block_size}")
        if int(tokens.max()) >= g.shape.codebook_size:
            raise OptionError(f"tokens up to {int(tokens.max())} do not fit a codebook of {g.shape.codebook_size}")
        self.cfg, self.device, self.meta = cfg, device, meta
        self.tokens = torch.from_numpy(tokens.astype(np.int64))
        self.model = MiniGPT(g.shape).to(device)
        self.modules = {"gpt": self.model}
        opt = torch.optim.AdamW(self.model.parameters(), lr=g.lr, weight_decay=g.weight_decay, betas=(0.9, 0.95))
        floor = g.min_lr / g.lr
        total = cfg.steps_for(len(self.tokens))
        cosine = lambda s: floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * min(s, total) / total))  # noqa: E731
        self.optimizers = {"gpt": opt}
        self.schedulers = {"gpt": torch.optim.lr_scheduler.LambdaLR(opt, cosine)}

    def __len__(self) -> int:
        return len(self.tokens)

    def metadata(self) -> dict:
        return self.meta

    def wrap_ddp(self, device: torch.device) -> None:
        self.model = self.modules["gpt"] = data_parallel(self.model, device)

    def batch(self, indices: list[int], device: torch.device) -> torch.Tensor:
        return self.tokens[indices].to(device)

    def step(self, micro: list[torch.Tensor], step: int, sync) -> dict:
        opt = self.optimizers["gpt"]
        opt.zero_grad(set_to_none=True)
        gen = torch.Generator(device=micro[0].device).manual_seed(self.cfg.seed * 7919 + step)
        total = 0.0
        net = self.model.module if hasattr(self.model, "module") else self.model
        for k, tokens in enumerate(micro):
            with sync(self.model, k == len(micro) - 1):
                loss = net.loss(tokens, self.cfg.gpt.pkeep, gen, forward=self.model)
                (loss / len(micro)).backward()
            total += float(loss.detach()) / len(micro)
        torch.nn.utils.clip_grad_norm_(self.model.parameters(), 1.0)
        opt.step()
        self.schedulers["gpt"].step()
        return {"loss": total, "lr": self.schedulers["gpt"].get_last_lr()[0]}


class transformer_recipe:   # noqa: N801 (a recipe factory, called as the other recipes' functions are)
    """Encodes the store with the VQGAN run (once, cached in the run folder: every valid house),
    then trains on the tokens of ``split``'s houses (a Split, or positions among the valid
    houses, None: all); the checkpoint records the split. ``metadata()`` tells what it would
    train on without encoding, so a resume on other data is refused before minutes of it
    (and before the run's cached tokens are replaced)."""

    def __init__(self, store: str, vqgan_run: str, run: str, split: Split | list[int] | None = None):
        self.store, self.vqgan_run, self.run, self.split = store, vqgan_run, run, split

    @cached_property
    def _chosen(self) -> tuple[Path, Split, dict]:   # once: a resume asks for it before the recipe is built
        from archcomplete.pretrained import run_folder, run_name
        from archcomplete.train.runs import checkpoint_digest

        vqgan = run_folder(self.vqgan_run, "vqgan")   # ``pretrained``: the shipped VQGAN
        chosen = as_split(self.store, self.split)
        # the shipped VQGAN by name (``pretrained:vqgan``), not by the place this install keeps it
        meta = {"vqgan_run": run_name(vqgan.resolve()), "vqgan_sha256": checkpoint_digest(vqgan),
                "store": str(self.store),
                "houses": len(chosen.positions), METADATA_KEY: chosen.to_dict()}
        return vqgan, chosen, meta

    def metadata(self) -> dict:
        return self._chosen[2]

    def __call__(self, cfg: TrainConfig, device: torch.device, world: int) -> TransformerRecipe:
        from archcomplete.train.runs import encode_store, tokens_source

        vqgan, chosen, meta = self._chosen
        tokens_path = Path(self.run) / "tokens.npy"
        stamp = Path(self.run) / "tokens.source"
        source = tokens_source(self.store, vqgan)
        if not tokens_path.exists() or not stamp.exists() or stamp.read_text() != source:
            if int(__import__("os").environ.get("RANK", "0")) == 0:
                encode_store(vqgan, self.store, tokens_path)
                stamp.write_text(source)
            if world > 1:
                torch.distributed.barrier()
        try:
            tokens = np.load(tokens_path)
        except Exception as exc:
            raise InputError(tokens_path, f"unreadable tokens ({exc})") from None
        if tokens.ndim != 2 or (chosen.positions and max(chosen.positions) >= len(tokens)):
            raise InputError(tokens_path, f"{len(tokens)} token rows do not cover the store's valid houses")
        return TransformerRecipe(cfg, device, world, tokens[list(chosen.positions)], meta)
