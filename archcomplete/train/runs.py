"""Loading trained models back from their run folders, and encoding a store to tokens."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from archcomplete.errors import InputError
from archcomplete.models.diffusion import Sampler, Schedule, eps_from_x0, make_schedule
from archcomplete.models.transformer import GPTShape, MiniGPT
from archcomplete.models.unet3d import UNet3D, UNetShape
from archcomplete.models.vqgan import VQGAN, VQGANShape
from archcomplete.pretrained import PRETRAINED, run_folder, upsampler_folders
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.config import UpsamplerTrain
from archcomplete.train.engine import CHECKPOINT


def _shape(cls, d: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_vqgan(run: str | Path, device: str | torch.device = "cpu") -> VQGAN:
    """A VQGAN run's model; ``pretrained`` names the shipped one (archcomplete.pretrained)."""
    run = run_folder(run, "vqgan")
    state = load_checkpoint(Path(run) / CHECKPOINT, kind="vqgan")
    model = VQGAN(_shape(VQGANShape, state["config"]["vqgan"]["shape"]))
    try:
        model.load_state_dict(state["modules"]["vqgan"])
    except RuntimeError as exc:
        raise InputError(Path(run) / CHECKPOINT, f"weights do not fit the model ({str(exc).splitlines()[0]})") from None
    return model.to(device).eval()


def load_gpt(run: str | Path, device: str | torch.device = "cpu") -> tuple[MiniGPT, dict]:
    """The transformer and its checkpoint metadata (which names its VQGAN run); ``pretrained``
    names the shipped one."""
    state = load_checkpoint(run_folder(run, "transformer") / CHECKPOINT, kind="transformer")
    model = MiniGPT(_shape(GPTShape, state["config"]["gpt"]["shape"]))
    model.load_state_dict(state["modules"]["gpt"])
    return model.to(device).eval(), state["metadata"]


@dataclass
class UpsamplerRun:
    """A trained stage-2 level, ready to sample: its EMA network and diffusion settings."""

    path: Path
    model: UNet3D
    train: UpsamplerTrain
    schedule: Schedule

    @property
    def level(self) -> int:
        return self.train.level

    @property
    def patch(self) -> int:
        """The level's input patch edge (8, 16 or 32 coarse voxels)."""
        return self.train.coarse_size

    def default_sampler(self) -> Sampler:
        return Sampler("ddim", self.train.sample_steps, self.train.sample_eta)

    def denoiser(self):
        """(x_t, cond, t) -> epsilon, whatever the network predicts (the samplers take eps)."""
        if self.train.prediction == "eps":
            return lambda x_t, cond, t: self.model(x_t, cond, t)
        alpha_bar = self.schedule.alpha_bar

        def from_x0(x_t, cond, t):
            x0 = torch.tanh(self.model(x_t, cond, t).float() / 2)     # 2 sigmoid(logit) - 1
            return eps_from_x0(x_t.float(), x0, alpha_bar[t.cpu()].float())
        return from_x0


def load_upsampler(run: str | Path, device: str | torch.device = "cpu") -> UpsamplerRun:
    """A stage-2 run; ``pretrained:upsamplerN`` names a shipped level (``pretrained`` alone
    names all three: see ``load_upsamplers``)."""
    if str(run) == PRETRAINED:
        raise InputError(run, "names the three shipped levels: give pretrained:upsampler1 (2, 3) for one")
    run = run_folder(run, "upsampler1")
    path = Path(run) / CHECKPOINT
    state = load_checkpoint(path, kind="upsampler")
    d = dict(state["config"]["ddpm"])
    d["shape"] = _shape(UNetShape, d["shape"])
    try:
        train = UpsamplerTrain(**d)
        model = UNet3D(train.shape)
        model.load_state_dict(state["modules"]["ema"])
    except (TypeError, ValueError, RuntimeError, KeyError) as exc:
        raise InputError(path, f"weights or settings do not fit the model ({str(exc).splitlines()[0]})") from None
    return UpsamplerRun(Path(run), model.to(device).eval(), train, make_schedule(train.schedule, train.timesteps))


def load_upsamplers(spec: str, device: str | torch.device = "cpu") -> list[UpsamplerRun]:
    """The runs of an ``--upsamplers`` list (folders, ``pretrained`` for the three shipped levels)."""
    return [load_upsampler(folder, device) for folder in upsampler_folders(spec)]


def checkpoint_digest(run: str | Path) -> str:
    """The sha256 of the run's checkpoint: what downstream stamps and cache keys name it by."""
    from archcomplete.formats.common import sha256_of

    return sha256_of(Path(run) / CHECKPOINT)


def tokens_source(store: str | Path, vqgan_run: str | Path) -> str:
    """What a token file was made from (the store and the VQGAN checkpoint's sha256): the
    stamp the transformer recipe compares before reusing cached tokens."""
    from archcomplete.store.location import is_url, store_text

    where = store_text(store) if is_url(store) else Path(store).resolve()   # a URL has no resolve()
    return f"{where} {checkpoint_digest(vqgan_run)}"


@torch.no_grad()
def encode_store(vqgan_run: str | Path, store: str | Path, out: str | Path, batch: int = 8) -> Path:
    """Tokens (N, 512) int16 of the store's valid houses, written atomically to ``out``."""
    from archcomplete.train.data import StoreHouses

    model = load_vqgan(vqgan_run)
    data = StoreHouses(store)
    tokens = np.empty((len(data), 512), np.int16)
    for s in range(0, len(data), batch):
        items = list(range(s, min(len(data), s + batch)))
        tokens[s:s + len(items)] = model.encode(data.many(items)).numpy()
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(out.name + ".tmp.npy")
    np.save(tmp, tokens)
    tmp.replace(out)
    return out
