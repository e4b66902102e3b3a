"""Fine-tuning: a run that starts from another run's weights (``--init-from RUN|pretrained``).

The new run takes the source's architecture (a network cannot load weights of another
shape) and, for a stage-2 level, the diffusion settings its weights were trained for
(prediction, patch, schedule, validated sampler); the optimiser, learning rate and length
come from the preset it runs. A fully convolutional level's weights fit any patch, so
``train upsampler --patch`` wins over the source's patch (fine-tuning at more context).
Only weights are taken: the optimisers start fresh, and the run records where it started
(path and sha256). A resumed run, likewise, keeps the network it was started in, a level
its prediction, noise schedule and patch, and a VQGAN the parts it trains (``check_resumable``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from pathlib import Path

from archcomplete.errors import InputError, OptionError
from archcomplete.models.transformer import GPTShape
from archcomplete.models.unet3d import UNetShape
from archcomplete.models.vqgan import VQGANShape
from archcomplete.pretrained import run_folder
from archcomplete.train.checkpoint import load_checkpoint, why_it_does_not_fit
from archcomplete.train.config import TrainConfig, UpsamplerTrain
from archcomplete.train.split import METADATA_KEY

CHECKPOINT = "checkpoint.pt"
# stage-2 settings that belong to the weights, not to the fine-tuning schedule
_DIFFUSION_KEYS = ("prediction", "patch", "schedule", "timesteps", "sample_steps", "sample_eta",
                  "sample_decision")


def _shape(cls, d: dict):
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in d.items()})


def source_name(cfg: TrainConfig) -> str:
    """The shipped model a config's run would start from under ``pretrained``."""
    return f"upsampler{cfg.ddpm.level}" if cfg.model == "upsampler" else cfg.model


def check_finetune(preset: str, init_from: str | Path | None) -> None:
    """Refuse the ``finetune`` preset with nothing to fine-tune: its low rates and short length
    would quietly train a network from random weights into a useless model."""
    if preset == "finetune" and init_from is None:
        raise OptionError("the finetune preset continues a trained run: give --init-from RUN|pretrained, or "
                          "another --preset to train from nothing")


def check_start(cfg: TrainConfig, init_from: str | Path | None) -> None:
    """Refuse a new run whose config keeps weights it would not be given: a VQGAN that trains
    its decoder only keeps the encoder and codebook it starts from; the finetune preset."""
    check_finetune(cfg.preset, init_from)
    if init_from is None and cfg.model == "vqgan" and cfg.vqgan.trains == "decoder":
        raise OptionError("a VQGAN that trains its decoder only keeps the encoder and codebook it starts from: "
                          "give --init-from RUN|pretrained")


def load_source(init_from: str | Path, cfg: TrainConfig) -> tuple[Path, dict]:
    """(checkpoint path, state) of the run to start from, checked to be of the same kind and level."""
    path = run_folder(init_from, source_name(cfg)) / CHECKPOINT
    state = load_checkpoint(path, kind=cfg.model)
    if cfg.model == "upsampler" and state["config"]["ddpm"]["level"] != cfg.ddpm.level:
        raise InputError(path, f"a level-{state['config']['ddpm']['level']} upsampler, not level {cfg.ddpm.level}")
    return path, state


def adopt_architecture(cfg: TrainConfig, state: dict, keep: Collection[str] = ()) -> TrainConfig:
    """``cfg`` with the source's network shape (and a level's diffusion settings, except those
    named in ``keep``: set on the command line, such as ``--patch``, they stay the config's)."""
    src = state["config"]
    if cfg.model == "vqgan":   # how often dead codes restart is the schedule's, not the network's
        shape = dataclasses.replace(_shape(VQGANShape, src["vqgan"]["shape"]), restart_every=cfg.vqgan.shape.restart_every)
        return cfg.replace(vqgan=dataclasses.replace(cfg.vqgan, shape=shape, disc_channels=src["vqgan"]["disc_channels"]))
    if cfg.model == "transformer":
        return cfg.replace(gpt=dataclasses.replace(cfg.gpt, shape=_shape(GPTShape, src["gpt"]["shape"])))
    unknown = set(keep) - set(_DIFFUSION_KEYS)
    if unknown:
        raise ValueError(f"not diffusion settings of a source: {sorted(unknown)}")
    kept = {k: src["ddpm"][k] for k in _DIFFUSION_KEYS if k in src["ddpm"] and k not in keep}
    return cfg.replace(ddpm=dataclasses.replace(cfg.ddpm, shape=_shape(UNetShape, src["ddpm"]["shape"]), **kept))


def _network(model: str, config: dict) -> dict:
    """The settings a run's weights are shaped by, flat (``ddpm.shape.base``): what a resumed run
    cannot change, unlike its schedule (a cooldown added on resume is the run that had it)."""
    part = {"vqgan": "vqgan", "transformer": "gpt"}.get(model, "ddpm")
    flat = {f"{part}.shape.{k}": list(v) if isinstance(v, tuple) else v
            for k, v in config[part]["shape"].items() if k != "restart_every"}   # restarts: the schedule's
    if model == "vqgan":
        flat["vqgan.disc_channels"] = config["vqgan"]["disc_channels"]
    if model == "upsampler":
        flat["ddpm.level"] = config["ddpm"]["level"]
    return flat


def _diffusion(config: dict) -> dict:
    """A level's settings that give its weights' output its meaning (what it predicts, on which
    noise schedule) and the coarse patch edge it trains on, flat; a run from before a setting
    existed has its default."""
    d = config["ddpm"]
    flat = {f"ddpm.{k}": d.get(k, getattr(UpsamplerTrain, k)) for k in ("prediction", "schedule", "timesteps")}
    flat["ddpm.patch"] = UpsamplerTrain(level=d["level"], patch=d.get("patch")).coarse_size
    return flat


def _trained_parts(config: dict) -> dict:
    """The parts of a VQGAN its optimiser trains (``trains``): the optimiser state it saved fits those only."""
    return {"vqgan.trains": config["vqgan"].get("trains", "all")}


# beyond its network, what a resumed run of each model keeps: (what the refusal calls it, the settings)
_KEPT_ON_RESUME = {"upsampler": ("other diffusion settings", _diffusion), "vqgan": ("other trained parts", _trained_parts)}


def check_resumable(cfg: TrainConfig, state: dict, path: Path) -> None:
    """Refuse, in one line, to resume a run with a config of another network (a wrong --preset
    or --level): its weights would not load, or would train on another level's patches. A level
    also keeps its diffusion settings and its patch: a resume that changed what the network
    predicts would train it towards another target from the step it stopped at, and one at
    another patch would leave a run that records one patch and trained on two. A VQGAN keeps
    the parts it trains (``--trains``), which its saved optimiser state is shaped by. A new
    run from the weights (``--init-from``) may change any of these but the network."""
    had, wants = _network(cfg.model, state["config"]), _network(cfg.model, dataclasses.asdict(cfg))
    differ = [k for k in wants if had.get(k) != wants[k]]
    what = "another network"
    if not differ and cfg.model in _KEPT_ON_RESUME:
        what, kept = _KEPT_ON_RESUME[cfg.model]
        had, wants = kept(state["config"]), kept(dataclasses.asdict(cfg))
        differ = [k for k in wants if had[k] != wants[k]]
    if differ:
        said = "; ".join(f"{k} {had.get(k)} in the run, {wants[k]} in this config" for k in differ)
        fresh = ", or start a new run from its weights with --init-from" if what != "another network" else ""
        raise InputError(path, f"holds a run of {what} ({said}); resume it with the settings it was "
                               f"started with (--config {path.parent / 'config.json'}){fresh}")


def check_same_data(state: dict, metadata: dict, path: Path) -> None:
    """Refuse, in one line, to resume a run on other houses than it trained on: another store,
    the same store rebuilt or grown, another --holdout, or (a transformer) another VQGAN's
    tokens. The resumed checkpoint would record only the new split, so evaluation would count
    the houses it trained on first as held out. (A run from before splits were recorded is
    not checked.)"""
    had = state.get("metadata") or {}
    old, new = had.get(METADATA_KEY), metadata.get(METADATA_KEY)
    said = []
    if old and new and old["fingerprint"] != new["fingerprint"]:
        said.append(f"the store {new['store']} has changed since it trained on it" if old["store"] == new["store"]
                    else f"it trained on the store {old['store']}, and {new['store']} holds other houses")
    elif old and new and list(old["rows"]) != list(new["rows"]):
        said.append(f"it trained on {len(old['rows'])} of the store's houses (--holdout {old['holdout']}), "
                    f"this split has {len(new['rows'])} (--holdout {new['holdout']})")
    if had.get("vqgan_sha256") and metadata.get("vqgan_sha256") and had["vqgan_sha256"] != metadata["vqgan_sha256"]:
        said.append(f"the VQGAN run {had['vqgan_run']} has changed since it trained on its tokens"
                    if had.get("vqgan_run") == metadata.get("vqgan_run") else
                    f"it trained on the tokens of the VQGAN run {had.get('vqgan_run')}, not of {metadata.get('vqgan_run')}")
    if said:
        raise InputError(path, f"holds a run of other training data ({'; '.join(said)}); resume it on what it "
                               "trained on, or start a new run from its weights with --init-from")


def other_codes(init_from: str | Path, vqgan_run: str | Path) -> str | None:
    """Why a transformer started from ``init_from`` would read ``vqgan_run``'s tokens as other
    shapes, or None. A transformer learns one VQGAN's codes: those its encoder and codebook make
    (a VQGAN that trained its decoder only, the demo's, keeps them). Another VQGAN's tokens are
    other codes, and fine-tuning on them starts from weights that mean nothing for them. None
    as well where the source's VQGAN is not at hand to compare."""
    import torch

    from archcomplete.train.inference import transformers_vqgan

    path = run_folder(init_from, "transformer") / CHECKPOINT
    state = load_checkpoint(path, kind="transformer")
    try:
        theirs, _ = transformers_vqgan(path.parent, state.get("metadata") or {})
    except (InputError, KeyError):
        return None
    a = load_checkpoint(run_folder(theirs, "vqgan") / CHECKPOINT, kind="vqgan")["modules"]["vqgan"]
    b = load_checkpoint(run_folder(vqgan_run, "vqgan") / CHECKPOINT, kind="vqgan")["modules"]["vqgan"]
    coding = [k for k in a if k.startswith("encoder.") or k == "quantizer.codebook.weight"]
    if all(k in b and a[k].shape == b[k].shape and torch.equal(a[k].float(), b[k].float()) for k in coding):
        return None
    return (f"the transformer {init_from} learnt the codes of the VQGAN {theirs}, and {vqgan_run} encodes houses to "
            "other codes (another encoder or codebook): the weights this run starts from read its tokens as other "
            "shapes; start from a transformer of its codes, or from none")


def load_weights(modules: dict, state: dict, path: Path) -> None:
    """The source's weights into the recipe's modules; a module the source lacks starts from
    the one it has instead (a shipped level keeps only its EMA: the network starts from it)."""
    weights = state["modules"]
    for name, module in modules.items():
        net = module.module if hasattr(module, "module") else module
        source = weights.get(name, weights.get("ema") if name == "unet" else None)
        if source is None:
            continue   # e.g. a discriminator the source does not ship: it starts fresh
        try:
            net.load_state_dict(source)
        except RuntimeError as exc:
            raise InputError(path, f"its {name} weights do not fit ({why_it_does_not_fit(exc)})") from None
