"""Typed training configs with presets per model: ``paper`` (the paper's numbers, §4.4),
``cpu`` (sized for a 2-core machine in bf16, the shipped weights: about 3 hours for all five
models, the VQGAN then the GPT in one lane, the levels in the other; the 2.5 hours it was
sized for are exceeded by the cooldowns added after), ``finetune`` (from a trained run, for a
few houses) and ``tiny`` (2 CPU cores, minutes: tests and ``make demo --from-scratch``). The
paper and cpu presets state their length in epochs over the training set, as the paper does;
``max_steps`` caps it."""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

from archcomplete.errors import OptionError
from archcomplete.models.precision import PRECISIONS
from archcomplete.models.transformer import GPTShape
from archcomplete.models.unet3d import UNetShape
from archcomplete.models.vqgan import VQGANShape
from archcomplete.seeds import check_seed
from archcomplete.voxels.decision import DECISIONS

VQGAN_TRAINS = ("all", "decoder")


def _at_least(settings, least: float, *names: str) -> None:
    """Refuse a setting below ``least`` (a negative learning rate trains uphill, silently; 0
    holds weights still, which tests use)."""
    for name in names:
        value = getattr(settings, name)
        if not value >= least:
            raise OptionError(f"{name} must be >= {least:g}, got {value}")


@dataclass(frozen=True)
class VQGANTrain:
    shape: VQGANShape = VQGANShape()
    disc_channels: int = 64
    disc_start: int = 10_000          # steps before the discriminator joins
    alpha: float = 100.0              # reconstruction
    beta: float = 10.0                # 2.5D perceptual
    gamma: float = 1.0                # the quantiser's loss (its commitment weight is shape.beta = 0.25)
    delta: float = 0.1                # adversarial
    lr: float = 1e-4
    disc_lr: float = 1e-6
    pos_weight: float = 1.0           # BCE weight of mass voxels (houses are mostly void)
    lr_floor: float | None = None     # cosine decay of the autoencoder's lr to lr * floor (None: constant, as the paper)
    cooldown_lr: float | None = None  # with lr_floor: the run's cooldown_steps are a second cosine from this lr down
                                      # to the floor (a warm restart); None: they stay at the floor
    cooldown_augment: bool = False    # in the cooldown, each house quarter-turned and mirrored about the vertical
                                      # axis at random (train/augment.py): the first cycle overfits its houses
    perceptual_weights: str | None = None   # a state-dict path, None: torch hub cache, "random"
    perceptual_size: int | None = None      # projections resampled to this size for VGG (None: 64)
    box_margin: int | None = None     # train on the training houses' occupied box grown by this many
                                      # voxels (train/box.py); None: on whole 64^3 grids
    box_per_batch: bool = False       # with box_margin: each step on its batch's box (train/box.py)
    trains: str = "all"               # all: encoder, codebook and decoder; decoder: the encoder and codebook
                                      # stay as they start (--init-from), so every house keeps its tokens
                                      # and a transformer trained on them still reads them (the finetune
                                      # preset's choice, measured there)

    def __post_init__(self) -> None:
        _at_least(self, 0, "lr", "disc_lr", "alpha", "beta", "gamma", "delta", "pos_weight")
        if self.trains not in VQGAN_TRAINS:
            raise OptionError(f"trains must be {' or '.join(VQGAN_TRAINS)}, got {self.trains!r}")
        if self.trains == "decoder" and self.shape.restart_every:
            raise OptionError("trains=decoder keeps the codebook as it is: it needs restart_every=0")


@dataclass(frozen=True)
class GPTTrain:
    shape: GPTShape = GPTShape()
    pkeep: float = 0.9
    lr: float = 2.5e-4
    min_lr: float = 1e-5
    weight_decay: float = 0.01

    def __post_init__(self) -> None:
        _at_least(self, 0, "lr", "min_lr", "weight_decay")
        if not 0.0 < self.pkeep <= 1.0:
            raise OptionError(f"pkeep must lie in (0, 1], got {self.pkeep}")


@dataclass(frozen=True)
class UpsamplerTrain:
    """A stage-2 level: level 1 learns l8 -> l16, level 2 l16 -> l32, level 3 l32 -> l64."""

    level: int = 1
    shape: UNetShape = UNetShape()
    schedule: str = "linear"          # linear (the paper's) or cosine
    timesteps: int = 1000             # T
    lr: float = 1e-4
    ema_decay: float = 0.999
    sample_steps: int = 100           # DDIM steps the run's samples default to
    sample_eta: float = 0.0           # and their eta (0: deterministic DDIM)
    sample_decision: str = "half"     # and how their final state reads as occupancy
                                      # (voxels/decision.py: half or iou)
    prediction: str = "eps"           # what the network predicts: eps (the paper's Eq. 4) or x0
                                      # (logits of the fine occupancy, trained with BCE)
    patch: int | None = None          # coarse patch edge it trains and samples on; None: the
                                      # level's whole 6 m chunk (8, 16, 32), as the paper; smaller:
                                      # random crops of the chunks in training, such patches in use
    final_step_fraction: float = 0.0  # training samples drawn at the last diffusion step t = T - 1 (the
                                      # rest uniform over [0, T), as the paper): the one step that
                                      # one-step DDIM, the cpu preset's sampler, evaluates. Measured:
                                      # 400 more steps of the shipped level 3 took its held-out IoU
                                      # (4096 patches) from 0.8401 to 0.8427 at 0, 0.8438 at 1: most
                                      # of the gain is the steps themselves, so the presets keep 0

    def __post_init__(self) -> None:
        _at_least(self, 0, "lr")
        _at_least(self, 1, "timesteps", "sample_steps")
        if not 0.0 <= self.ema_decay < 1.0:
            raise OptionError(f"ema_decay must lie in [0, 1), got {self.ema_decay}")
        if self.level not in (1, 2, 3):
            raise OptionError(f"level must be 1, 2 or 3, got {self.level}")
        if self.prediction not in ("eps", "x0"):
            raise OptionError(f"prediction must be eps or x0, got {self.prediction!r}")
        if self.sample_decision not in DECISIONS:
            raise OptionError(f"sample_decision must be {' or '.join(DECISIONS)}, got {self.sample_decision!r}")
        if not 0.0 <= self.final_step_fraction <= 1.0:
            raise OptionError(f"final_step_fraction must lie in [0, 1], got {self.final_step_fraction}")
        if self.patch is not None and not 4 <= self.patch <= self.chunk_size:
            raise OptionError(f"patch must lie in 4..{self.chunk_size} for level {self.level}, got {self.patch}")

    @property
    def chunk_size(self) -> int:
        """Edge of the level's stored coarse chunk (8, 16, 32: 6 m)."""
        return 4 << self.level

    @property
    def coarse_size(self) -> int:
        """Edge of the level's input patch (the chunk, or ``patch``); its output patch is twice that."""
        return self.patch or self.chunk_size


@dataclass(frozen=True)
class TrainConfig:
    model: str                        # "vqgan" or "transformer"
    preset: str
    batch_size: int                   # per optimiser step, over all processes
    grad_accum: int = 1               # micro-batches per step
    max_steps: int = 1000             # the run's length, or with ``epochs`` its cap
    epochs: float | None = None       # the length as the paper gives it: passes over the training set
    cooldown_steps: int = 0           # steps after the epochs, in which the lr decays (warmup-stable-decay):
                                      # stage 2 linearly to 0 (``lr_factor``; constant before), the VQGAN
                                      # a second cosine (VQGANTrain.cooldown_lr)
    seed: int = 0
    log_every: int = 10
    ckpt_every: int = 100
    precision: str = "auto"           # auto | fp32 | bf16 (models/precision.py); the run records what it used
    vqgan: VQGANTrain = field(default_factory=VQGANTrain)
    gpt: GPTTrain = field(default_factory=GPTTrain)
    ddpm: UpsamplerTrain = field(default_factory=UpsamplerTrain)

    def __post_init__(self) -> None:
        if self.model not in ("vqgan", "transformer", "upsampler"):
            raise OptionError(f"unknown model {self.model!r}")
        if self.batch_size < 1 or self.grad_accum < 1 or self.batch_size % self.grad_accum:
            raise OptionError("batch_size must be a positive multiple of grad_accum")
        if self.epochs is not None and not self.epochs > 0:
            raise OptionError(f"epochs must be > 0, got {self.epochs}")
        if self.cooldown_steps < 0:
            raise OptionError(f"cooldown_steps must be >= 0, got {self.cooldown_steps}")
        if self.precision not in PRECISIONS:
            raise OptionError(f"unknown precision {self.precision!r} ({', '.join(PRECISIONS)})")
        check_seed(self.seed)

    def replace(self, **changes) -> "TrainConfig":
        return dataclasses.replace(self, **changes)

    def steps_for(self, samples: int) -> int:
        """Optimiser steps of a run over ``samples`` training samples: ``epochs`` passes at
        ``batch_size`` (rounded up) and then ``cooldown_steps``, capped by ``max_steps``;
        ``max_steps`` without epochs."""
        if self.epochs is None:
            return self.max_steps
        return max(1, min(self.max_steps, math.ceil(self.epochs * samples / self.batch_size) + self.cooldown_steps))

    def cooldown_start(self, total: int) -> int:
        """The first step of a ``total``-step run's cooldown: its last ``cooldown_steps`` (all of a
        shorter run); ``total`` without one."""
        return total - min(self.cooldown_steps, total)

    def lr_factor(self, step: int, total: int) -> float:
        """The lr multiplier of optimiser step ``step`` (0-based) of a ``total``-step run: 1, then
        falling linearly towards 0 over the cooldown. A function of the step alone, so a
        constant-lr run resumed with a cooldown is the run that had it from the start."""
        start = self.cooldown_start(total)
        if step < start:
            return 1.0
        return max(0.0, (total - step) / (total - start + 1))


TINY_VQGAN = VQGANShape(channels=(16, 16, 32, 64), res_blocks=1, light_top=True, codebook_size=512, code_dim=32,
                        restart_every=10)
# cpu: twice the tiny network's width (3.5 M parameters); the light top (64^3 <-> 32^3 in one
# strided layer) because a 16-channel full-resolution top costs 5x the step time on 2 cores
CPU_VQGAN = VQGANShape(channels=(32, 32, 64, 128), res_blocks=1, light_top=True, codebook_size=512, code_dim=64,
                       restart_every=10)

PRESETS: dict[tuple[str, str], TrainConfig] = {
    # paper: 128 epochs at effective batch 4, Adam 1e-4 / 1e-6, K = 512, D = 128
    ("vqgan", "paper"): TrainConfig("vqgan", "paper", batch_size=4, epochs=128, max_steps=10 ** 7, ckpt_every=1000),
    # tiny: overfits 2 houses to IoU > 0.95 in 300 steps (~2.5 CPU minutes, on the training box:
    # half the step time of whole grids); the discriminator joins after that (joining at step
    # 200 cost ~0.1 IoU at step 300). It keeps the 2.5D term (beta 10, the random VGG at 32^2),
    # which the cpu preset drops: after 100 steps on the 2 houses 159 codes were in use with it
    # and 79 without (IoU 0.557 / 0.666 against 0.533 / 0.721); the term doubles the step time
    ("vqgan", "tiny"): TrainConfig("vqgan", "tiny", batch_size=2, max_steps=300, ckpt_every=50, log_every=10,
                                   vqgan=VQGANTrain(shape=TINY_VQGAN, disc_channels=8, disc_start=300,
                                                    pos_weight=2.0, lr=1e-3, perceptual_weights="random",
                                                    perceptual_size=32, box_margin=8)),
    # cpu: sized for 2 CPU cores in bf16 (benchmarks/bench_precision.py); see CPU_VQGAN above. 34
    # epochs (23800 steps on 1400 houses) of cosine 1e-3 -> 5e-5 ended with held-out IoU 0.838 and
    # training batches ~0.05 above it; the 8000-step cooldown (a second cosine from 3e-4 on turned
    # and mirrored houses) took it to 0.857, and the real houses from 0.734 to 0.751.
    # Eq. 2's 2.5D and adversarial terms are off: beta 0, and the discriminator would join at step
    # 32000, after the run's 31800. Neither measured better, and each costs time. Measured on a
    # proxy of this preset: its network; 2800 steps of the cosine 1e-3 -> 5e-5, no cooldown; fp32,
    # seed 0; 220 procedural training houses, 20 held out whole (`train vqgan --preset cpu
    # --max-steps 2800 --holdout 20 --overrides`). Held-out IoU was 0.633 with neither term. With the
    # 2.5D term (beta 10) it was 0.638, +0.006 +- 0.016 paired (95 %), at 1.46x the step time. With
    # the discriminator from step 1400 it was 0.643, +0.010 +- 0.011, at 1.14x. The real houses
    # measured 0.597 / 0.579 / 0.602 (benchmarks/bench_realdata.py)
    ("vqgan", "cpu"): TrainConfig("vqgan", "cpu", batch_size=2, epochs=34, max_steps=32_000, ckpt_every=500,
                                  log_every=50, cooldown_steps=8_000,
                                  vqgan=VQGANTrain(shape=CPU_VQGAN, disc_channels=16, disc_start=32_000, beta=0.0,
                                                   pos_weight=2.0, lr=1e-3, lr_floor=0.05, cooldown_lr=3e-4,
                                                   cooldown_augment=True,
                                                   perceptual_weights="random", perceptual_size=32, box_margin=8,
                                                   box_per_batch=True)),
    # finetune: from a trained run (--init-from RUN|pretrained, whose shapes it takes); lower rates,
    # no dead-code restarts (they would re-seed the codes the new houses do not use, which the
    # shipped transformer still samples); lengths for the demo's few houses. The VQGAN's lr: on the
    # demo's 4 held-out houses the shipped VQGAN reconstructs at 0.832; 150 steps at 2e-4 overfit the
    # 22 training houses (train 0.94, held-out 0.792), at 5e-5 held-out stays 0.816. It trains its
    # decoder only (trains="decoder"): training the encoder too re-coded 48-58 % of the demo's
    # tokens, which the shipped transformer's fine-tuning then had to relearn (its loss after 100
    # steps 0.47, against 0.39 with the tokens kept). Measured later on a demo store, 150 steps at
    # 5e-5, IoU of the shipped VQGAN / all trained / decoder only: real training houses 0.760 /
    # 0.761 / 0.777, procedural training houses 0.864 / 0.862 / 0.869, held-out 0.839 / 0.815 /
    # 0.824; a decoder-only step takes a third of the time
    ("vqgan", "finetune"): TrainConfig("vqgan", "finetune", batch_size=2, max_steps=150, ckpt_every=50, log_every=10,
                                       vqgan=VQGANTrain(shape=dataclasses.replace(CPU_VQGAN, restart_every=0),
                                                        disc_channels=16, disc_start=10 ** 9, beta=0.0,
                                                        pos_weight=2.0, lr=5e-5, lr_floor=0.1,
                                                        perceptual_weights="random", perceptual_size=32,
                                                        box_margin=8, box_per_batch=True, trains="decoder")),
    # paper: batch 32, AdamW with cosine annealing 2.5e-4 -> 1e-5, 128 epochs
    ("transformer", "paper"): TrainConfig("transformer", "paper", batch_size=32, epochs=128, max_steps=10 ** 7,
                                          ckpt_every=500),
    ("transformer", "tiny"): TrainConfig("transformer", "tiny", batch_size=8, max_steps=200, ckpt_every=50,
                                         gpt=GPTTrain(shape=GPTShape(n_layer=2, n_head=2, n_embd=64), lr=1e-3)),
    ("transformer", "finetune"): TrainConfig("transformer", "finetune", batch_size=8, max_steps=100, ckpt_every=50,
                                             log_every=10, gpt=GPTTrain(shape=GPTShape(n_layer=4, n_head=4, n_embd=256),
                                                                        lr=1e-4, min_lr=1e-5)),
    # cpu: 4 layers of 256 (3.6 M parameters), batch 8 (~0.6 s a step in bf16 on a shared core), 24
    # epochs: 4200 steps on 1400 houses (at 2000 its loss was still falling and COV was 43 %)
    ("transformer", "cpu"): TrainConfig("transformer", "cpu", batch_size=8, epochs=24, max_steps=4_500,
                                        ckpt_every=500, log_every=50,
                                        gpt=GPTTrain(shape=GPTShape(n_layer=4, n_head=4, n_embd=256), lr=5e-4)),
}


# stage 2, per level. paper: Adam 1e-4, batch 32, 256 epochs over 150k patch sets
# paper: a full-resolution U-Net (every level's network sees the fine voxels), four resolutions,
# 12.3 M parameters: larger than the DECOR-GAN-style baseline (10.1 M), as the paper says its is
PAPER_UNET = UNetShape(base=32, mults=(1, 2, 4, 4), res_blocks=2)
# tiny: full resolution too, on 2 CPU cores in minutes; level 2 on 8^3 -> 16^3 crops (as cpu's),
# level 3 on 16^3 -> 32^3 (see cpu). Level 2 on whole 16^3 -> 32^3 chunks cost ~4 s a step: 120
# steps (9.7 min) detailed 24 whole held-out chunks of 2 unseen procedural houses to IoU 0.770
# against subdivision's 0.680; on 8^3 crops a step costs ~0.6 s, and 600 steps (6 min) reached
# 0.777-0.785 with each overlap and fusion (benchmarks/bench_levels.py's fold_rows; 10 houses, seed 0)
TINY_UNETS = {1: UNetShape(base=16, mults=(1, 2), res_blocks=1),
              2: UNetShape(base=16, mults=(1, 2), res_blocks=1),
              3: UNetShape(base=8, mults=(1, 2), res_blocks=1)}
TINY_PATCH = {2: 8, 3: 16}
PRESETS[("upsampler", "paper")] = TrainConfig("upsampler", "paper", batch_size=32, epochs=256, max_steps=10 ** 8,
                                              ckpt_every=5000, log_every=100, ddpm=UpsamplerTrain(shape=PAPER_UNET))
# tiny samples as the cpu preset does (x0 prediction, one DDIM step): on 2 held-out procedural
# houses (tests/test_upsampler_quality.py), level 1 after 60 / 150 / 300 steps reached IoU 0.683 /
# 0.770 / 0.797 against subdivision's 0.575, where eps with DDIM-10 (eta 1) reached 0.638 after
# 300, and sampled in 1 s instead of 15
PRESETS[("upsampler", "tiny")] = TrainConfig("upsampler", "tiny", batch_size=8, max_steps=400, ckpt_every=100,
                                             log_every=10, ddpm=UpsamplerTrain(shape=TINY_UNETS[1], lr=1e-3,
                                                                               ema_decay=0.99, prediction="x0",
                                                                               sample_steps=1, sample_eta=0.0))


# cpu: full-resolution U-Nets; levels 2 and 3 train and sample on 8^3 -> 16^3 patches (random
# crops of the 6 m chunks: 3 m and 1.5 m), as level 1's are: a 32^3 patch cost 3-4.5 s a step
# at batch 8 on a shared core, a 64^3 one 8x that
CPU_UNETS = {1: UNetShape(base=32, mults=(1, 2, 4), res_blocks=1),
             2: UNetShape(base=16, mults=(1, 2, 4), res_blocks=1),
             3: UNetShape(base=16, mults=(1, 2, 4), res_blocks=1)}
CPU_LEVELS = {1: dict(epochs=0.25, max_steps=6_000, cooldown_steps=2_000),
              2: dict(epochs=0.7, max_steps=6_000, cooldown_steps=2_000, batch_size=16, patch=8),
              3: dict(epochs=0.7, max_steps=9_000, cooldown_steps=2_000, batch_size=16, patch=8)}
# steps on 1400 houses: levels 1 and 2 4000 at a constant lr (the cap), level 3 its whole 0.7 epochs
# (6125: it gains least over subdivision), then each 2000 with the lr falling linearly to 0; that
# cooldown raised level 3's held-out IoU from 0.835 to 0.838. A level-3 network of level 1's width
# (base 32) ran at 0.95 steps/s beside the VQGAN, against ~3 for base 16: 2.4 h, beyond the budget.
# Nor does width learn more per step: 1500 steps each from scratch (the last 500 a cooldown; same
# data, seed, patches) reached held-out margins (4096 patches) of +0.0295 (decision half) /
# +0.0333 (iou) at base 32, against +0.0332 / +0.0335 at base 16 (benchmarks/bench_levels.py)
# Longer is not the lever: 1.0 epochs + the cooldown (10750 steps) reached a held-out margin of
# +0.0448 (decision half) / +0.0510 (iou) on 4096 patches, against the shipped 8125 steps'
# +0.0441 / +0.0498 (95 % intervals +-0.011; benchmarks/bench_levels.py), and a real-house IoU
# of 0.458 against 0.461 (benchmarks/bench_realdata.py): the length stays. Nor is context: the
# shipped level 3 fine-tuned 2400 steps on 16^3 patches (`train upsampler --level 3 --init-from
# pretrained --patch 16`; 3 m, batch 4, lr 2e-4 falling to 0 over the last 1000) detailed 80
# whole held-out chunks to IoU 0.8649 (average) / 0.8672 (gaussian) at patch 16, against the
# shipped 0.8651 at patch 8 (benchmarks/bench_levels.py --chunks 80), and the real houses to
# 0.460 against 0.461: the patch stays 8
# DDIM-1: the held-out sweep of the shipped levels (flows/pretrained.py) found one step from noise
# best at every level with x0 prediction (DDIM-5 / 10 / 25 lose 0.02-0.03 IoU; DESIGN.md §5)
# No test-time ensemble: averaging the network over the eight turns and mirrors about the
# vertical axis moved the held-out IoU by -0.001 / +0.0007 (levels 1, 2; 1024 patches) and
# +0.0004 (level 3, decision iou, 4096) at 8x the cost: the levels are equivariant already
# (benchmarks/bench_levels.py --turns)
PRESETS[("upsampler", "cpu")] = TrainConfig("upsampler", "cpu", batch_size=8, max_steps=7_000, ckpt_every=500,
                                            log_every=50, ddpm=UpsamplerTrain(shape=CPU_UNETS[1], lr=5e-4,
                                                                              prediction="x0", sample_steps=1,
                                                                              sample_eta=0.0))

PRESETS[("upsampler", "finetune")] = TrainConfig("upsampler", "finetune", batch_size=8, max_steps=60, ckpt_every=20,
                                                 log_every=10, ddpm=UpsamplerTrain(shape=CPU_UNETS[1], lr=1e-4,
                                                                                   ema_decay=0.9, prediction="x0",
                                                                                   sample_steps=1))


def upsampler_preset(name: str, level: int) -> TrainConfig:
    """The preset of one stage-2 level (the tiny and cpu networks and lengths differ per level)."""
    cfg = preset("upsampler", name)
    if name == "tiny":
        return cfg.replace(ddpm=dataclasses.replace(cfg.ddpm, level=level, shape=TINY_UNETS[level],
                                                    patch=TINY_PATCH.get(level)))
    if name == "cpu":
        length = {k: v for k, v in CPU_LEVELS[level].items() if k != "patch"}
        return cfg.replace(**length, ddpm=dataclasses.replace(cfg.ddpm, level=level, shape=CPU_UNETS[level],
                                                              patch=CPU_LEVELS[level].get("patch")))
    if name == "finetune":
        return cfg.replace(ddpm=dataclasses.replace(cfg.ddpm, level=level, shape=CPU_UNETS[level],
                                                    patch=CPU_LEVELS[level].get("patch")))
    return cfg.replace(ddpm=dataclasses.replace(cfg.ddpm, level=level))


def preset(model: str, name: str) -> TrainConfig:
    try:
        return PRESETS[(model, name)]
    except KeyError:
        raise OptionError(f"no preset {name!r} for {model}; presets: "
                         f"{', '.join(n for m, n in PRESETS if m == model)}") from None
