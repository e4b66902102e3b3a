"""Trained models loaded back from their run folders for inference: a VQGAN, a transformer
(with the VQGAN it names), stage-2 levels ready to sample; ``pretrained`` names the shipped
ones (``archcomplete.pretrained``)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch

from archcomplete.errors import InputError
from archcomplete.models.diffusion import Sampler, Schedule, eps_from_x0, make_schedule
from archcomplete.models.transformer import GPTShape, MiniGPT
from archcomplete.models.unet3d import UNet3D, UNetShape
from archcomplete.models.vqgan import VQGAN, VQGANShape
from archcomplete.pretrained import PRETRAINED, UPSAMPLERS, run_folder, shipped_run, upsampler_folders
from archcomplete.train.checkpoint import load_checkpoint, why_it_does_not_fit
from archcomplete.train.config import UpsamplerTrain
from archcomplete.train.engine import CHECKPOINT

# what building a model from a checkpoint's settings and loading its weights raise when they do not fit
UNFIT = (KeyError, TypeError, ValueError, RuntimeError)


def _unfit(path: Path, exc: BaseException) -> InputError:
    """The one line for a checkpoint whose settings or weights do not make its model (``UNFIT``)."""
    return InputError(path, f"weights or settings do not fit the model ({why_it_does_not_fit(exc)})")


def _shape(cls, d: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def load_vqgan(run: str | Path, device: str | torch.device = "cpu") -> VQGAN:
    """A VQGAN run's model; ``pretrained`` names the shipped one (archcomplete.pretrained)."""
    run = run_folder(run, "vqgan")
    state = load_checkpoint(Path(run) / CHECKPOINT, kind="vqgan")
    try:
        model = VQGAN(_shape(VQGANShape, state["config"]["vqgan"]["shape"]))
        model.load_state_dict(state["modules"]["vqgan"])
    except UNFIT as exc:
        raise _unfit(Path(run) / CHECKPOINT, exc) from None
    return model.to(device).eval()


def load_gpt(run: str | Path, device: str | torch.device = "cpu") -> tuple[MiniGPT, dict]:
    """The transformer and its checkpoint metadata, whose ``vqgan_run`` and ``vqgan_sha256``
    are the VQGAN run to sample with and its checkpoint's sha256 (``transformers_vqgan``: found
    and checked); ``pretrained`` names the shipped one."""
    folder = run_folder(run, "transformer")
    state = load_checkpoint(folder / CHECKPOINT, kind="transformer")
    try:
        model = MiniGPT(_shape(GPTShape, state["config"]["gpt"]["shape"]))
        model.load_state_dict(state["modules"]["gpt"])
    except UNFIT as exc:    # it was torch's traceback
        raise _unfit(folder / CHECKPOINT, exc) from None
    meta = dict(state["metadata"])
    meta["vqgan_run"], meta["vqgan_sha256"] = transformers_vqgan(folder, meta)
    return model.to(device).eval(), meta


def transformers_vqgan(folder: Path, meta: dict) -> tuple[str, str]:
    """The VQGAN run whose tokens the transformer in ``folder`` learnt, and the sha256 of its
    checkpoint, as the transformer's checkpoint records them (``meta``). It is looked for where
    it was, then beside the transformer under the same name (a runs folder copied to another
    machine), then as the shipped VQGAN (a run trained on it in another install), and taken
    only with the sha256 the transformer recorded: a VQGAN trained on since decodes the same
    tokens to other shapes, with no sign in the samples. The shipped transformer names the
    shipped VQGAN, which ships with it, and a run from before the sha256 was recorded names its
    VQGAN: both are taken unchecked, with the sha256 of the checkpoint there."""
    from archcomplete.pretrained import run_name
    from archcomplete.train.runs import checkpoint_digest

    recorded, digest = str(meta["vqgan_run"]), meta.get("vqgan_sha256")
    where = run_folder(recorded, "vqgan")
    if not digest or run_name(folder).startswith(PRETRAINED):   # unchecked: the sha256 of what is there
        return recorded, checkpoint_digest(where)
    places = [where, folder.parent / where.name, shipped_run("vqgan")]
    present = [p for p in dict.fromkeys(places) if (p / CHECKPOINT).is_file()]
    for place in present:
        if checkpoint_digest(place) == digest:
            return (recorded if place == where else str(place)), digest
    said = f"its tokens are codes of the VQGAN run {recorded} (sha256 {digest[:12]}) as it was when it trained"
    changed = [p for p in present if p == where or p != places[2]]   # the run by its name, with another checkpoint
    if changed:
        raise InputError(folder / CHECKPOINT, f"{said}, and {changed[0]} has changed since (trained on or again): "
                                              "its samples would decode to other shapes; train the transformer again "
                                              f"on it (train transformer --vqgan {changed[0]}) or put back the VQGAN "
                                              "it trained on")
    raise InputError(folder / CHECKPOINT, f"{said}, and it is not there, nor beside the transformer as {places[1]}: "
                                          "copy the VQGAN run with the transformer (a runs folder moves whole)")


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
        return self.sampler_with()

    def sampler_with(self, kind: str = "ddim", steps: int | None = None, eta: float | None = None,
                     decision: str | None = None) -> Sampler:
        """The run's own sampler with the settings given (not None) in place of its own: what
        ``--steps``/``--eta``/``--decision`` make of it."""
        t = self.train
        return Sampler(kind, t.sample_steps if steps is None else steps, t.sample_eta if eta is None else eta,
                       t.sample_decision if decision is None else decision)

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
    except UNFIT as exc:
        raise _unfit(path, exc) from None
    return UpsamplerRun(Path(run), model.to(device).eval(), train, make_schedule(train.schedule, train.timesteps))


def load_upsamplers(spec: str, device: str | torch.device = "cpu") -> list[UpsamplerRun]:
    """The runs of an ``--upsamplers`` list (folders, ``pretrained`` for the three shipped
    levels). Beside runs of one's own, ``pretrained`` gives the shipped levels they do not
    (``runs/up1,pretrained``: that level 1, the shipped 2 and 3): it gave all three, and the
    two level-1 runs were refused."""
    items = [item.strip() for item in str(spec).split(",") if item.strip()]
    if PRETRAINED not in items or set(items) == {PRETRAINED}:
        return [load_upsampler(folder, device) for folder in upsampler_folders(spec)]
    own = [load_upsampler(folder, device) for folder in upsampler_folders(",".join(i for i in items if i != PRETRAINED))]
    levels = {run.level for run in own}
    return own + [load_upsampler(shipped_run(name), device) for name in UPSAMPLERS
                  if int(name.removeprefix("upsampler")) not in levels]
