"""The stage-1 training flow: train-vqgan -> encode-dataset -> train-transformer.

Each training task starts ``python -m archcomplete.train`` in a subprocess (under
``torch.distributed.run`` when ``gpus > 1``), so a retry gets a fresh process and CUDA
context, and any task can run on a GPU worker; its output streams into the flow's logs.

    python -m flows.train --data dataset.zarr --out runs/ --preset tiny
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

from prefect import flow, get_run_logger, task


def _launch(args: list[str], gpus: int) -> None:
    if gpus > 1:
        cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={gpus}",
               "-m", "archcomplete.train", *args]
    else:
        cmd = [sys.executable, "-m", "archcomplete.train", *args]
    log = get_run_logger()
    log.info("launching %s", " ".join(cmd))
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    for line in proc.stdout:
        log.info(line.rstrip())
    if proc.wait():
        raise RuntimeError(f"training exited with {proc.returncode}: {' '.join(cmd)}")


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
    from archcomplete.train.runs import checkpoint_digest, encode_store

    out = encode_store(vqgan_run, data, Path(run) / "tokens.npy")
    (Path(run) / "tokens.source").write_text(f"{Path(data).resolve()} {checkpoint_digest(vqgan_run)}")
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--preset", default="tiny")
    ap.add_argument("--vqgan-steps", type=int)
    ap.add_argument("--transformer-steps", type=int)
    ap.add_argument("--gpus", type=int, default=1)
    ap.add_argument("--resume", action="store_true")
    a = ap.parse_args()
    print(train_stage1(a.data, a.out, a.preset, a.vqgan_steps, a.transformer_steps, a.gpus, a.resume))


if __name__ == "__main__":
    main()
