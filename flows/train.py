"""The training flows. Stage 1: train-vqgan -> encode-dataset (the pipeline's task,
``flows/pipeline.py``) -> train-transformer. Stage 2: the three upsampler levels, independent of each other and of stage 1, as
parallel tasks.

Each training task starts ``python -m archcomplete.train`` in a subprocess (``torchrun
--nproc_per_node GPUS`` when ``gpus > 1``; ``flows/launch.py``), so a retry gets a fresh
process and CUDA context, and any task can run on a GPU worker; its output streams into the
flow's logs and rank 0's metrics become artifacts.

    python -m flows.train --data dataset.zarr --out runs/ --preset tiny [--stage 1|2|all]
        [--init-from pretrained|RUNS] [--overrides FILE]

``--init-from`` fine-tunes every model from ``pretrained`` (its shipped run) or from a folder
of runs as this flow writes them (``RUNS/vqgan``, ``RUNS/transformer``, ``RUNS/upsamplerN``);
``--overrides`` changes settings on top of the preset for every training (``archcomplete
train ... --overrides``). Both are checked before anything trains.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Optional

import typer
from prefect import flow, task

from archcomplete.cli.common import DataOpt
from archcomplete.cli.train import PresetOpt, ResumeOpt
from archcomplete.errors import OptionError
from archcomplete.pretrained import PRETRAINED
from flows.command import run
from flows.launch import launch, publish_metrics


def _launch(args: list[str], gpus: int, devices: str | None = None) -> None:
    """``torchrun --nproc_per_node GPUS`` (one plain process when GPUS is 1), then rank 0's
    metrics as artifacts named after the run folder."""
    launch(args, gpus, devices)
    run = Path(args[args.index("--out") + 1])
    publish_metrics(run, f"{run.name}-metrics")


@dataclass(frozen=True)
class Start:
    """What every training of one flow run starts from, beside its preset: the runs it
    fine-tunes (``pretrained`` or a folder of runs by model name) and an overrides file."""

    init_from: str | None = None
    overrides: str | None = None

    def source(self, name: str) -> str:
        """What the training of model ``name`` starts from: ``pretrained``, or its run in the
        folder of runs (absolute: a task may run in another folder, a worker's)."""
        assert self.init_from
        return self.init_from if self.init_from == PRETRAINED else str(Path(self.init_from).resolve() / name)

    def args(self, name: str) -> tuple[str, ...]:
        """The options of the training of model ``name`` (vqgan, transformer, upsamplerN), with
        absolute paths."""
        args: list[str] = []
        if self.init_from:
            args += ["--init-from", self.source(name)]
        if self.overrides:
            args += ["--overrides", str(Path(self.overrides).resolve())]
        return tuple(args)

    def check(self, preset: str, models: list[str], data: str | None = None) -> None:
        """Refuse, in one line and before anything trains, a store that is not there (each
        training would fail on it, and be retried), a source run that is missing or of
        another kind, and an overrides file that any of the trainings would refuse."""
        from archcomplete.cli.train import run_config
        from archcomplete.store.zarr_store import open_root
        from archcomplete.train.init import check_finetune, load_source

        check_finetune(preset, self.init_from)
        for name in models:
            model, level = ("upsampler", int(name[-1])) if name.startswith("upsampler") else (name, None)
            cfg = run_config(model, preset, None, level, Path(self.overrides) if self.overrides else None)
            if self.init_from:
                load_source(self.source(name), cfg)
        if data is not None:
            open_root(data)


def _common(preset: str, max_steps: int | None, resume: bool) -> list[str]:
    args = ["--preset", preset]
    if max_steps:
        args += ["--max-steps", str(max_steps)]
    if resume:
        args.append("--resume")
    return args


@task(name="train-vqgan", retries=1)
def train_vqgan(data: str, run: str, preset: str, max_steps: int | None, gpus: int, resume: bool,
                start: tuple[str, ...] = ()) -> str:
    _launch(["vqgan", "--data", data, "--out", run, *_common(preset, max_steps, resume), *start], gpus)
    return run


@task(name="train-transformer", retries=1)
def train_transformer(data: str, vqgan_run: str, run: str, preset: str, max_steps: int | None, gpus: int,
                      resume: bool, start: tuple[str, ...] = ()) -> str:
    _launch(["transformer", "--data", data, "--vqgan", vqgan_run, "--out", run,
             *_common(preset, max_steps, resume), *start], gpus)
    return run


@flow(name="train-stage1")
def train_stage1(data: str, out: str, preset: str = "tiny", vqgan_steps: int | None = None,
                 transformer_steps: int | None = None, gpus: int = 1, resume: bool = False,
                 init_from: str | None = None, overrides: str | None = None) -> dict:
    """Train the VQGAN, encode the store with it, train the transformer; returns the runs.
    ``init_from``, ``overrides``: see the module's docstring."""
    from archcomplete.train.runs import checkpoint_digest
    from flows.pipeline import encode_dataset, step_key, store_fingerprint

    start = Start(init_from, overrides)
    start.check(preset, ["vqgan", "transformer"], data)
    vq = train_vqgan(data, str(Path(out) / "vqgan"), preset, vqgan_steps, gpus, resume, start.args("vqgan"))
    gpt_run = str(Path(out) / "transformer")
    # the pipeline's encode step, into the transformer run (where its recipe looks for the tokens)
    encode_dataset(step_key("encode", store=store_fingerprint(data), vqgan=checkpoint_digest(vq)), data, vq, gpt_run)
    gpt = train_transformer(data, vq, gpt_run, preset, transformer_steps, gpus, resume, start.args("transformer"))
    return {"vqgan": vq, "transformer": gpt}


@task(name="train-upsampler", retries=1, task_run_name="train-upsampler-level-{level}")
def train_upsampler(data: str, level: int, run: str, preset: str, max_steps: int | None, gpus: int,
                    resume: bool, devices: str | None = None, start: tuple[str, ...] = ()) -> str:
    _launch(["upsampler", "--level", str(level), "--data", data, "--out", run,
             *_common(preset, max_steps, resume), *start], gpus, devices)
    return run


@flow(name="train-stage2")
def train_stage2(data: str, out: str, preset: str = "tiny", steps: int | None = None, gpus: int = 1,
                 resume: bool = False, devices: dict[int, str] | None = None, levels: tuple[int, ...] = (1, 2, 3),
                 init_from: str | None = None, overrides: str | None = None) -> dict:
    """Train the upsampler levels in parallel; ``devices`` maps a level to its GPUs
    ("0", "1,2") so each level can hold its own. Returns the runs by level. ``init_from``,
    ``overrides``: see the module's docstring."""
    start = Start(init_from, overrides)
    start.check(preset, [f"upsampler{lv}" for lv in levels], data)
    futures = {lv: train_upsampler.submit(data, lv, str(Path(out) / f"upsampler{lv}"), preset, steps, gpus, resume,
                                          (devices or {}).get(lv), start.args(f"upsampler{lv}")) for lv in levels}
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
    init_from: Annotated[Optional[str], typer.Option(
        "--init-from", help="Fine-tune every model: pretrained (each from its shipped run) or a folder of runs as "
                            "this flow writes them (RUNS/vqgan, RUNS/transformer, RUNS/upsamplerN).")] = None,
    overrides: Annotated[Optional[Path], typer.Option(
        "--overrides", help="Settings to change on top of the preset in every training: a YAML, TOML or JSON file "
                            "nested as RUN/config.json is, e.g. 'vqgan: {lr: 2.0e-4}'.")] = None,
) -> None:
    """Train stage 1, stage 2 or both as Prefect flows; prints the runs."""
    if stage not in ("1", "2", "all"):
        raise OptionError(f"--stage must be 1, 2 or all, got {stage!r}")
    given = str(overrides) if overrides else None
    models = (["vqgan", "transformer"] if stage in ("1", "all") else []) + \
        ([f"upsampler{lv}" for lv in (1, 2, 3)] if stage in ("2", "all") else [])
    Start(init_from, given).check(preset, models, data)   # before a server starts; what stage 2 would refuse too
    if stage in ("1", "all"):
        print(train_stage1(data, out, preset, vqgan_steps, transformer_steps, gpus, resume, init_from, given))
    if stage in ("2", "all"):
        print(train_stage2(data, out, preset, upsampler_steps, gpus, resume, init_from=init_from, overrides=given))


if __name__ == "__main__":
    run(main, "train")
