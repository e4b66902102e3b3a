"""The training flows. Stage 1: train-vqgan -> encode-dataset (the pipeline's task,
``flows/pipeline.py``) -> train-transformer. Stage 2: the three upsampler levels, independent of each other and of stage 1, as
parallel tasks.

Each training task starts ``python -m archcomplete.train`` in a subprocess (``torchrun
--nproc_per_node GPUS`` when ``gpus > 1``; ``flows/launch.py``), so a retry gets a fresh
process and CUDA context, and any task can run on a GPU worker; its output streams into the
flow's logs and rank 0's metrics become artifacts.

    python -m flows.train --data dataset.zarr --out runs/ --preset tiny [--stage 1|2|all]
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer
from prefect import flow, task

from archcomplete.cli.common import DataOpt
from archcomplete.cli.train import PresetOpt, ResumeOpt
from archcomplete.errors import OptionError
from flows.command import run
from flows.launch import launch, publish_metrics


def _launch(args: list[str], gpus: int, devices: str | None = None) -> None:
    """``torchrun --nproc_per_node GPUS`` (one plain process when GPUS is 1), then rank 0's
    metrics as artifacts named after the run folder."""
    launch(args, gpus, devices)
    run = Path(args[args.index("--out") + 1])
    publish_metrics(run, f"{run.name}-metrics")


def _common(preset: str, max_steps: int | None, resume: bool) -> list[str]:
    args = ["--preset", preset]
    if max_steps:
        args += ["--max-steps", str(max_steps)]
    if resume:
        args.append("--resume")
    return args


@task(name="train-vqgan", retries=1)
def train_vqgan(data: str, run: str, preset: str, max_steps: int | None, gpus: int, resume: bool) -> str:
    _launch(["vqgan", "--data", data, "--out", run, *_common(preset, max_steps, resume)], gpus)
    return run


@task(name="train-transformer", retries=1)
def train_transformer(data: str, vqgan_run: str, run: str, preset: str, max_steps: int | None, gpus: int,
                      resume: bool) -> str:
    _launch(["transformer", "--data", data, "--vqgan", vqgan_run, "--out", run,
             *_common(preset, max_steps, resume)], gpus)
    return run


@flow(name="train-stage1")
def train_stage1(data: str, out: str, preset: str = "tiny", vqgan_steps: int | None = None,
                 transformer_steps: int | None = None, gpus: int = 1, resume: bool = False) -> dict:
    """Train the VQGAN, encode the store with it, train the transformer; returns the runs."""
    from archcomplete.train.runs import checkpoint_digest
    from flows.pipeline import encode_dataset, step_key, store_fingerprint

    vq = train_vqgan(data, str(Path(out) / "vqgan"), preset, vqgan_steps, gpus, resume)
    gpt_run = str(Path(out) / "transformer")
    # the pipeline's encode step, into the transformer run (where its recipe looks for the tokens)
    encode_dataset(step_key("encode", store=store_fingerprint(data), vqgan=checkpoint_digest(vq)), data, vq, gpt_run)
    gpt = train_transformer(data, vq, gpt_run, preset, transformer_steps, gpus, resume)
    return {"vqgan": vq, "transformer": gpt}


@task(name="train-upsampler", retries=1, task_run_name="train-upsampler-level-{level}")
def train_upsampler(data: str, level: int, run: str, preset: str, max_steps: int | None, gpus: int,
                    resume: bool, devices: str | None = None) -> str:
    _launch(["upsampler", "--level", str(level), "--data", data, "--out", run,
             *_common(preset, max_steps, resume)], gpus, devices)
    return run


@flow(name="train-stage2")
def train_stage2(data: str, out: str, preset: str = "tiny", steps: int | None = None, gpus: int = 1,
                 resume: bool = False, devices: dict[int, str] | None = None, levels: tuple[int, ...] = (1, 2, 3)) -> dict:
    """Train the upsampler levels in parallel; ``devices`` maps a level to its GPUs
    ("0", "1,2") so each level can hold its own. Returns the runs by level."""
    futures = {lv: train_upsampler.submit(data, lv, str(Path(out) / f"upsampler{lv}"), preset, steps, gpus, resume,
                                          (devices or {}).get(lv)) for lv in levels}
    return {lv: f.result() for lv, f in futures.items()}


def main(
    data: DataOpt,
    out: Annotated[str, typer.Option("--out", help="The folder of the runs: vqgan/, transformer/, upsamplerN/.")],
    preset: PresetOpt = "tiny",
    vqgan_steps: Annotated[Optional[int], typer.Option("--vqgan-steps", min=1, help="Stop the VQGAN after this many "
                                                                                   "steps (default: the preset's).")] = None,
    transformer_steps: Annotated[Optional[int], typer.Option("--transformer-steps", min=1,
                                                             help="Stop the transformer after this many steps.")] = None,
    gpus: Annotated[int, typer.Option("--gpus", min=1, help="Processes per run (torchrun; one GPU each on a GPU "
                                                            "machine).")] = 1,
    resume: ResumeOpt = False,
    stage: Annotated[str, typer.Option("--stage", help="1 (VQGAN -> tokens -> transformer), 2 (the three upsampler "
                                                       "levels in parallel) or all.")] = "1",
    upsampler_steps: Annotated[Optional[int], typer.Option("--upsampler-steps", min=1,
                                                           help="Stop each upsampler level after this many "
                                                                "steps.")] = None,
) -> None:
    """Train stage 1, stage 2 or both as Prefect flows; prints the runs."""
    if stage not in ("1", "2", "all"):
        raise OptionError(f"--stage must be 1, 2 or all, got {stage!r}")
    if preset == "finetune":   # it takes no --init-from: nothing to fine-tune
        raise OptionError("the finetune preset continues a trained run, and this flow starts runs from nothing: "
                          "use python -m flows.pipeline --preset finetune --init-from pretrained, or archcomplete "
                          "train ... --init-from")
    if stage in ("1", "all"):
        print(train_stage1(data, out, preset, vqgan_steps, transformer_steps, gpus, resume))
    if stage in ("2", "all"):
        print(train_stage2(data, out, preset, upsampler_steps, gpus, resume))


if __name__ == "__main__":
    run(main, "train")
