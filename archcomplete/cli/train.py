"""The training commands, the one command group ``torchrun -m archcomplete.train`` imports on
every process (archcomplete/train/__main__.py)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated, Optional

import typer

from archcomplete.cli.common import DataOpt, guard, note, out_console
from archcomplete.errors import InputError, OptionError
from archcomplete.seeds import SEED_MAX
from archcomplete.store.hold import StoreHold

# as the archcomplete command's own settings: this app is also the whole of `python -m archcomplete.train`,
# where Typer's defaults offered shell completion and drew a bug's traceback in boxes in the flows' logs
train_app = typer.Typer(no_args_is_help=True, add_completion=False, pretty_exceptions_enable=False,
                        help="Train the models (one process, or torchrun -m archcomplete.train).")


PresetOpt = Annotated[str, typer.Option("--preset", help="paper (the paper's numbers), cpu (the shipped weights' "
                                                           "recipe), finetune (from a trained run) or tiny (2 CPU "
                                                           "cores, minutes).")]


MaxStepsOpt = Annotated[Optional[int], typer.Option("--max-steps", min=1, help="Stop after this many steps.")]


ResumeOpt = Annotated[bool, typer.Option("--resume", help="Continue the run in --out from its checkpoint.")]


CkptEveryOpt = Annotated[Optional[int], typer.Option("--ckpt-every", min=1, help="Checkpoint every this many steps (default: the preset's).")]


LogEveryOpt = Annotated[Optional[int], typer.Option("--log-every", min=1, help="Write metrics every this many steps (default: the preset's).")]


SeedOverrideOpt = Annotated[Optional[int], typer.Option("--seed", min=0, max=SEED_MAX,
                                                         help="Random seed (default: the preset's).")]


InitFromOpt = Annotated[Optional[str], typer.Option(
    "--init-from", help="Fine-tune: start from this run's weights (a run folder, or pretrained: the shipped model), "
                        "in its architecture.")]


PrecisionOpt = Annotated[Optional[str], typer.Option(
    "--precision", help="auto (bf16 where the CPU or GPU runs it natively, else fp32), fp32 or bf16 (default: the preset's).")]


def _with_options(cfg, max_steps: int | None, seed: int | None, ckpt_every: int | None = None,
               log_every: int | None = None, precision: str | None = None):
    """A preset with the command line's --max-steps, --seed, --ckpt-every, --log-every and
    --precision applied."""
    given = {"max_steps": max_steps, "seed": seed, "ckpt_every": ckpt_every, "log_every": log_every,
             "precision": precision}
    return cfg.replace(**{k: v for k, v in given.items() if v is not None})


def run_config(model: str, preset_name: str, config_file: Path | None, level: int | None = None,
                  overrides: Path | None = None):
    """The run's config: the resolved config file when given (what the pipeline launches
    with: the config its cache key was made of), else the named preset; then the settings
    of ``overrides`` (a partial YAML/TOML/JSON config) changed on top."""
    from archcomplete.train.config_file import apply_overrides, read_overrides, read_train_config

    if config_file is not None:
        cfg = read_train_config(config_file, model)
    else:
        from archcomplete.train.config import preset, upsampler_preset

        if model == "upsampler":
            assert level is not None, "an upsampler config needs its level"
            cfg = upsampler_preset(preset_name, level)
        else:
            cfg = preset(model, preset_name)
    if overrides is not None:
        cfg = apply_overrides(cfg, read_overrides(overrides), overrides)
    if level is not None and cfg.ddpm.level != level:
        raise InputError(overrides or config_file or "", f"a level-{cfg.ddpm.level} config, but --level {level}")
    return cfg


def _split(data: str, holdout: int):
    """The run's split of the store (train/split.py); an unreachable store is one line."""
    from archcomplete.faults import fault_context
    from archcomplete.train.split import make_split

    with fault_context(f"store {data}", "reading", "fix that (the connection, permissions) and run the same "
                                                   "command again"):
        return make_split(data, holdout)


TrainConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="A resolved training config (JSON, as "
                                                        "RUN/train-config.json holds it) instead of --preset.")]


OverridesOpt = Annotated[Optional[Path], typer.Option(
    "--overrides", help="Settings to change on top of --preset (or --config): a YAML, TOML or JSON file nested "
                        "as RUN/config.json is, e.g. 'vqgan: {lr: 2.0e-4}'; the run's config.json records the result.")]


HoldoutOpt = Annotated[int, typer.Option("--holdout", min=0, help="Keep the store's last K valid houses (and the other "
                                         "variants of their sources) out of training; the split is recorded in the "
                                         "checkpoint and evaluation measures held-out figures on them.")]


@train_app.command("vqgan")
@guard
def train_vqgan_cmd(
    data: DataOpt,
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    perceptual_weights: Annotated[Optional[str], typer.Option("--perceptual-weights", help="VGG-16 state dict, or 'random'.")] = None,
    trains: Annotated[Optional[str], typer.Option(
        "--trains", help="all (encoder, codebook, decoder) or decoder: with --init-from, the encoder and codebook "
                         "stay as they start, so every house keeps its tokens (default: the preset's; finetune's "
                         "is decoder).")] = None,
    seed: SeedOverrideOpt = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None, overrides: OverridesOpt = None,
) -> None:
    """Train the 3D Voxel VQGAN on the store's houses."""
    from archcomplete.train.engine import train
    from archcomplete.train.vqgan import vqgan_recipe

    cfg = _with_options(run_config("vqgan", preset_name, config_file, overrides=overrides), max_steps, seed,
                        ckpt_every, log_every, precision)
    if perceptual_weights is not None:
        cfg = cfg.replace(vqgan=dataclasses.replace(cfg.vqgan, perceptual_weights=perceptual_weights))
    if trains is not None:   # a codebook that is kept cannot restart its dead codes
        shape = cfg.vqgan.shape if trains != "decoder" else dataclasses.replace(cfg.vqgan.shape, restart_every=0)
        cfg = cfg.replace(vqgan=dataclasses.replace(cfg.vqgan, shape=shape, trains=trains))
    with StoreHold(data, exclusive=False):   # no data build replaces the store under the run
        metrics = train(vqgan_recipe(str(data), _split(data, holdout)), cfg, out, resume=resume, init_from=init_from)
    _report_run(out, metrics)


@train_app.command("transformer")
@guard
def train_transformer_cmd(
    data: DataOpt,
    vqgan: Annotated[Path, typer.Option("--vqgan", help="The VQGAN run whose tokens to model.")],
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    seed: SeedOverrideOpt = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None, overrides: OverridesOpt = None,
) -> None:
    """Train the mini-GPT on the store's houses as tokens of a VQGAN run."""
    from archcomplete.train.engine import train
    from archcomplete.train.transformer import transformer_recipe

    cfg = _with_options(run_config("transformer", preset_name, config_file, overrides=overrides), max_steps, seed,
                        ckpt_every, log_every, precision)
    if init_from is not None and not (resume and (out / "checkpoint.pt").exists()):   # said once, as the run starts
        from archcomplete.train.init import other_codes

        said = other_codes(init_from, vqgan)
        if said:
            note(f"warning: {said}")
    with StoreHold(data, exclusive=False):   # no data build replaces the store under the run
        metrics = train(transformer_recipe(str(data), str(vqgan), str(out), _split(data, holdout)), cfg, out,
                        resume=resume, init_from=init_from)
    _report_run(out, metrics)


@train_app.command("upsampler")
@guard
def train_upsampler_cmd(
    level: Annotated[int, typer.Option("--level", help="1 (8->16), 2 (16->32) or 3 (32->64).")],
    data: DataOpt,
    out: Annotated[Path, typer.Option("--out", help="The run folder.")],
    preset_name: PresetOpt = "tiny", max_steps: MaxStepsOpt = None, resume: ResumeOpt = False,
    ckpt_every: CkptEveryOpt = None, log_every: LogEveryOpt = None, precision: PrecisionOpt = None,
    init_from: InitFromOpt = None,
    patch: Annotated[Optional[int], typer.Option(
        "--patch", help="Coarse patch edge it trains and samples on (4 up to the level's chunk: 8, 16, 32; default: "
                        "the preset's, or with --init-from the source's, which this wins over).")] = None,
    seed: SeedOverrideOpt = None,
    holdout: HoldoutOpt = 0, config_file: TrainConfigOpt = None, overrides: OverridesOpt = None,
) -> None:
    """Train one stage-2 level (a 3D conditional DDPM) on the store's chunk pyramids."""
    from archcomplete.train.engine import train
    from archcomplete.train.upsampler import upsampler_recipe

    if level not in (1, 2, 3):
        raise OptionError(f"--level must be 1, 2 or 3, got {level}")
    cfg = _with_options(run_config("upsampler", preset_name, config_file, level, overrides), max_steps, seed,
                        ckpt_every, log_every, precision)
    if patch is not None:
        cfg = cfg.replace(ddpm=dataclasses.replace(cfg.ddpm, patch=patch))
    with StoreHold(data, exclusive=False):   # no data build replaces the store under the run
        metrics = train(upsampler_recipe(str(data), _split(data, holdout)), cfg, out, resume=resume,
                        init_from=init_from, keep=("patch",) if patch is not None else ())
    _report_run(out, metrics)


def _report_run(run: Path, metrics: dict) -> None:
    """One line with the last step's metrics, from rank 0 only under torchrun."""
    import os

    if os.environ.get("RANK", "0") != "0":
        return
    shown = ", ".join(f"{k} {v:.4g}" for k, v in metrics.items() if k in ("loss", "rec", "iou", "codes_used", "lr"))
    if "loss" not in metrics:   # resumed at or past its end: no step ran
        shown = "nothing left to train (the run is at its --max-steps or the preset's length)"
    out_console.print(f"{run}: step {int(metrics.get('step', 0))}, {shown}", markup=False, highlight=False)
