"""bf16 against fp32 on this CPU, side by side in one run, for the five models of the ``cpu``
preset: training steps/s through the real engine (warm-up excluded), and the loss curves of
both over ``--curve-steps`` steps beside a second fp32 run with another seed, whose distance
from the first is the run-to-run noise the bf16 curve must stay within.

    python benchmarks/bench_precision.py [--data STORE] [--steps 10] [--curve-steps 300] [--threads 1]

Also where each step's time goes (``--split``, a profiled pass of its own): the matrix kernels
(convolutions, matrix products, attention) against everything else, so the ratio's ceiling on
this CPU is measured rather than guessed. Also the bare networks' step rate with
``channels_last_3d`` against the default layout, both in bf16 (the layout stays default unless
this says it pays). Prints one table and writes it as
JSON (``--json``). The target of the models issue: >= 2x per step, curves within the noise.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np
import torch

from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.models.precision import bf16_native
from archcomplete.train.config import preset, upsampler_preset
from archcomplete.train.engine import read_metrics, train
from archcomplete.train.transformer import transformer_recipe
from archcomplete.train.upsampler import upsampler_recipe
from archcomplete.train.vqgan import vqgan_recipe

MODELS = ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")


def config(model: str, precision: str, seed: int = 0):
    cfg = upsampler_preset("cpu", int(model[-1])) if model.startswith("upsampler") else preset(model, "cpu")
    # the main phase's steps: a short run with the preset's cooldown would be all cooldown
    return cfg.replace(precision=precision, seed=seed, log_every=1, ckpt_every=10 ** 9, epochs=None, cooldown_steps=0)


def factory(model: str, store: str, vqgan_run: Path, run: Path):
    if model == "vqgan":
        return vqgan_recipe(store)
    if model == "transformer":
        return transformer_recipe(store, str(vqgan_run), str(run))
    return upsampler_recipe(store)


def warm_steps(model: str, precision: str, store: str, vqgan_run: Path, run: Path, steps: int,
               around=None) -> tuple[list[float], float]:
    """(seconds of each of ``steps`` training steps after 3 of warm-up, wall seconds of them),
    in one process; ``around``: a context the timed steps run in (a profiler)."""
    cfg = config(model, precision)
    train(factory(model, store, vqgan_run, run), cfg.replace(max_steps=3), run, progress=False)
    t0 = time.perf_counter()
    with around if around is not None else nullcontext():
        train(factory(model, store, vqgan_run, run), cfg.replace(max_steps=3 + steps), run, resume=True,
              progress=False)
    return [r["seconds"] for r in read_metrics(run)[3:]], time.perf_counter() - t0


def timed(model: str, precision: str, store: str, vqgan_run: Path, tmp: Path, steps: int) -> float:
    """Steps/s of ``steps`` training steps after 3 of warm-up, in one process."""
    per_step, wall = warm_steps(model, precision, store, vqgan_run, tmp / f"time-{model}-{precision}", steps)
    return len(per_step) / sum(per_step) if per_step else steps / wall


MATRIX_OPS = ("conv", "mm", "linear", "scaled_dot_product")   # aten names of the kernels bf16 speeds up


def kernel_split(model: str, precision: str, store: str, vqgan_run: Path, tmp: Path, steps: int) -> tuple[float, float]:
    """Seconds per training step in the matrix kernels (their own CPU time, torch.profiler) and in
    everything else, over ``steps`` steps after 3 of warm-up (the construction is not counted)."""
    from torch.profiler import ProfilerActivity, profile

    prof = profile(activities=[ProfilerActivity.CPU])
    per_step, _ = warm_steps(model, precision, store, vqgan_run, tmp / f"split-{model}-{precision}", steps, prof)
    step_s = sum(per_step)
    # the profile also spans the resumed run's construction, but its ops (weight init: uniform_,
    # normal_) are not matrix kernels, so the kernels' time is all the steps'
    kernels = sum(e.self_cpu_time_total for e in prof.key_averages()
                  if any(k in e.key for k in MATRIX_OPS)) / 1e6
    return kernels / steps, max(step_s - kernels, 0.0) / steps


def curve(model: str, precision: str, seed: int, store: str, vqgan_run: Path, tmp: Path, steps: int) -> np.ndarray:
    run = tmp / f"curve-{model}-{precision}-{seed}"
    train(factory(model, store, vqgan_run, run), config(model, precision, seed).replace(max_steps=steps), run,
          progress=False)
    return np.array([r["loss"] for r in read_metrics(run)])


def smooth_tail(losses: np.ndarray, frac: float = 1 / 3) -> float:
    """The mean loss over the last third of the curve: what a curve has reached."""
    return float(losses[-max(1, int(len(losses) * frac)):].mean())


def channels_last_gain(model: str, steps: int = 6) -> float:
    """Steps/s of the bare network with ``channels_last_3d`` over the default layout, both in
    bf16 (forward + backward + Adam on random occupancy at the preset's batch and patch)."""
    import torch.nn.functional as F

    from archcomplete.models.precision import autocast
    from archcomplete.models.unet3d import UNet3D
    from archcomplete.models.vqgan import VQGAN

    cfg = config(model, "bf16")
    if model == "vqgan":
        net, size = VQGAN(cfg.vqgan.shape), (24, 40, 40)       # a typical batch box
        make = lambda: ((torch.rand(cfg.batch_size, 1, *size) > 0.9).float(),)  # noqa: E731
        run = lambda x: net(x)[0]                                                 # noqa: E731
    else:
        net, p = UNet3D(cfg.ddpm.shape), 2 * cfg.ddpm.coarse_size
        make = lambda: (torch.randn(cfg.batch_size, 1, p, p, p), torch.randn(cfg.batch_size, 1, p, p, p),  # noqa: E731
                        torch.randint(0, 1000, (cfg.batch_size,)))
        run = lambda *a: net(*a)                                                  # noqa: E731
    rates = {}
    for layout in (torch.contiguous_format, torch.channels_last_3d):
        net.to(memory_format=layout)
        opt = torch.optim.Adam(net.parameters(), 1e-4)
        times = []
        for _ in range(steps + 2):
            args = [a.contiguous(memory_format=layout) if a.dim() == 5 else a for a in make()]
            t0 = time.perf_counter()
            with autocast("bf16", "cpu"):
                out = run(*args)
            F.mse_loss(out.float(), torch.zeros_like(out, dtype=torch.float32)).backward()
            opt.step()
            opt.zero_grad(set_to_none=True)
            times.append(time.perf_counter() - t0)
        rates[layout] = 1 / float(np.median(times[2:]))
    return rates[torch.channels_last_3d] / rates[torch.contiguous_format]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", help="A store to train on (default: 24 procedural houses built here).")
    ap.add_argument("--steps", type=int, default=10, help="Timed steps per model and precision.")
    ap.add_argument("--curve-steps", type=int, default=300, help="Steps of each loss curve (0: no curves).")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--models", default=",".join(MODELS))
    ap.add_argument("--split", action="store_true", help="Also time the matrix kernels against the rest "
                                                           "(torch.profiler, a pass of its own).")
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU bf16 native (AMX / AVX-512 BF16): {bf16_native('cpu')}; {args.threads} thread(s)", flush=True)
    tmp = Path(tempfile.mkdtemp(prefix="bench_precision_"))
    try:
        store = args.data
        if store is None:
            store = str(tmp / "ds.zarr")
            run_build([], store, 24, BuildConfig(houses_per_shard=8), workers=1)
        vqgan_run = tmp / "vqgan-for-tokens"
        train(vqgan_recipe(store), config("vqgan", "auto").replace(max_steps=2), vqgan_run, progress=False)
        rows = []
        for model in args.models.split(","):
            rate = {p: timed(model, p, store, vqgan_run, tmp, args.steps) for p in ("fp32", "bf16")}
            row = {"model": model, "fp32_steps_per_s": rate["fp32"], "bf16_steps_per_s": rate["bf16"],
                   "speedup": rate["bf16"] / rate["fp32"]}
            if args.split:
                split = {p: kernel_split(model, p, store, vqgan_run, tmp, args.steps) for p in ("fp32", "bf16")}
                row |= {"kernels_gain": split["fp32"][0] / split["bf16"][0], "rest_gain": split["fp32"][1] / split["bf16"][1],
                        "kernels_share_bf16": split["bf16"][0] / sum(split["bf16"])}
            if model != "transformer":
                row["channels_last_3d_gain_bf16"] = channels_last_gain(model)
            if args.curve_steps:
                a = curve(model, "fp32", 0, store, vqgan_run, tmp, args.curve_steps)
                b = curve(model, "bf16", 0, store, vqgan_run, tmp, args.curve_steps)
                c = curve(model, "fp32", 1, store, vqgan_run, tmp, args.curve_steps)
                row |= {"fp32_final": smooth_tail(a), "bf16_final": smooth_tail(b), "fp32_seed1_final": smooth_tail(c),
                        "bf16_gap": abs(smooth_tail(b) - smooth_tail(a)), "noise": abs(smooth_tail(c) - smooth_tail(a))}
                row["within_noise"] = row["bf16_gap"] <= max(row["noise"], 1e-9)
            rows.append(row)
            print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
        print()
        print(f"{'model':12s} {'fp32 st/s':>10s} {'bf16 st/s':>10s} {'bf16/fp32':>9s}"
              + ("  loss fp32 / bf16 / fp32 seed 1 (last third)   within noise" if args.curve_steps else ""))
        for r in rows:
            line = f"{r['model']:12s} {r['fp32_steps_per_s']:10.2f} {r['bf16_steps_per_s']:10.2f} {r['speedup']:8.2f}x"
            if "kernels_gain" in r:
                line += (f"  matrix kernels {r['kernels_gain']:.2f}x ({r['kernels_share_bf16']:.0%} of a bf16 step),"
                         f" the rest {r['rest_gain']:.2f}x")
            if "channels_last_3d_gain_bf16" in r:
                line += f"  channels_last_3d on bf16 {r['channels_last_3d_gain_bf16']:.2f}x"
            if args.curve_steps:
                line += (f"  {r['fp32_final']:.4f} / {r['bf16_final']:.4f} / {r['fp32_seed1_final']:.4f}"
                         f"   gap {r['bf16_gap']:.4f} vs noise {r['noise']:.4f}: {'yes' if r['within_noise'] else 'no'}")
            print(line)
        if args.json:
            args.json.write_text(json.dumps(rows, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
