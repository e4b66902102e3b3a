"""The training flows. Stage 1: train-vqgan -> encode-dataset -> train-transformer.
Stage 2: the three upsampler levels, independent of each other and of stage 1, as
parallel tasks.

Each training task starts ``python -m archcomplete.train`` in a subprocess (``torchrun
--nproc_per_node GPUS`` when ``gpus > 1``; ``flows/launch.py``), so a retry gets a fresh
process and CUDA context, and any task can run on a GPU worker; its output streams into the
flow's logs and rank 0's metrics become artifacts.

    python -m flows.train --data dataset.zarr --out runs/ --preset tiny [--stage 1|2|all]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from prefect import flow, task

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


@task(name="encode-dataset")
def encode_dataset(data: str, vqgan_run: str, run: str) -> str:
    """The store's houses as tokens, cached where the transformer run looks for them."""
    from archcomplete.train.runs import encode_store, tokens_source

    out = encode_store(vqgan_run, data, Path(run) / "tokens.npy")
    (Path(run) / "tokens.source").write_text(tokens_source(data, vqgan_run))
    return str(out)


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
    vq = train_vqgan(data, str(Path(out) / "vqgan"), preset, vqgan_steps, gpus, resume)
    gpt_run = str(Path(out) / "transformer")
    encode_dataset(data, vq, gpt_run)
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--vqgan-steps", type=int)
    ap.add_argument("--transformer-steps", type=int)
    ap.add_argument("--gpus", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    ap.add_argument("--stage", choices=["1", "2", "all"], default="1")
    ap.add_argument("--upsampler-steps", type=int)
    a = ap.parse_args()
    if a.stage in ("1", "all"):
        print(train_stage1(a.data, a.out, a.preset, a.vqgan_steps, a.transformer_steps, a.gpus, a.resume))
    if a.stage in ("2", "all"):
        print(train_stage2(a.data, a.out, a.preset, a.upsampler_steps, a.gpus, a.resume))


if __name__ == "__main__":
    from archcomplete.faults import exit_on_fault

    exit_on_fault("flows.train", main)
