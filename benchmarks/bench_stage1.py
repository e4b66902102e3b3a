"""Stage-1 speed, measured side by side in one run: training steps/s of the tiny presets on
this machine's CPU (the VQGAN on its training box and on whole 64^3 grids), and KV-cache
sampling of 512 tokens against full recomputation.

    python benchmarks/bench_stage1.py [--gpt-layers 8 --gpt-embd 512]
"""

from __future__ import annotations

import argparse
import dataclasses
import shutil
import tempfile
import time
from pathlib import Path

import torch

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.models.transformer import GPTShape, MiniGPT
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.config import preset
from archcomplete.train.engine import train
from archcomplete.train.transformer import transformer_recipe
from archcomplete.train.vqgan import vqgan_recipe


def steps_per_second(fn, steps: int) -> float:
    t0 = time.perf_counter()
    fn(steps)
    return steps / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=10)
    ap.add_argument("--gpt-layers", type=int, default=4)
    ap.add_argument("--gpt-embd", type=int, default=256)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench_stage1_"))
    try:
        store = tmp / "ds.zarr"
        run_build([], store, 4, BuildConfig(houses_per_shard=4), workers=1)
        vq_cfg = preset("vqgan", "tiny")
        rates = {}
        for name, cfg in (("box", vq_cfg), ("whole", vq_cfg.replace(vqgan=dataclasses.replace(vq_cfg.vqgan,
                                                                                               box_margin=None)))):
            run = tmp / f"vq-{name}"
            train(vqgan_recipe(str(store)), cfg, run, max_steps=2, progress=False)  # warm-up + a checkpoint
            rates[name] = steps_per_second(lambda n, cfg=cfg, run=run: train(
                vqgan_recipe(str(store)), cfg.replace(max_steps=2 + n), run, resume=True, progress=False), args.steps)
        vq = tmp / "vq-box"   # the preset's run: the transformer below models its tokens
        box = load_checkpoint(vq / "checkpoint.pt", "vqgan")["metadata"]["training_box"]
        print(f"VQGAN tiny     : {rates['box']:.2f} steps/s on its training box ({box['fraction']:.0%} of the grid), "
              f"{rates['whole']:.2f} on whole grids: {rates['box'] / rates['whole']:.1f}x "
              f"(batch {vq_cfg.batch_size}, {torch.get_num_threads()} threads)")
        gpt_cfg = preset("transformer", "tiny")
        train(transformer_recipe(str(store), str(vq), str(tmp / "gpt")), gpt_cfg, tmp / "gpt", max_steps=2,
              progress=False)
        rate = steps_per_second(lambda n: train(transformer_recipe(str(store), str(vq), str(tmp / "gpt")),
                                                gpt_cfg.replace(max_steps=2 + n), tmp / "gpt", resume=True,
                                                progress=False), args.steps * 3)
        print(f"transformer tiny: {rate:.2f} steps/s on CPU (batch {gpt_cfg.batch_size})")
        torch.manual_seed(0)
        gpt = MiniGPT(GPTShape(n_layer=args.gpt_layers, n_head=4, n_embd=args.gpt_embd)).eval()
        times, tokens = {}, {}
        for cache in (True, False):
            t0 = time.perf_counter()
            tokens[cache] = gpt.generate(1, length=512, top_k=100, generator=torch.Generator().manual_seed(1),
                                         use_cache=cache)
            times[cache] = time.perf_counter() - t0
        same = torch.equal(tokens[True], tokens[False])
        print(f"sampling 512 tokens ({args.gpt_layers} layers, {args.gpt_embd} wide): KV cache {times[True]:.2f} s, "
              f"recomputation {times[False]:.2f} s, speed-up {times[False] / times[True]:.1f}x, same tokens: {same}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
