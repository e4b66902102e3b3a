"""The training engine, shared by every model: one process or ``torchrun`` DDP with the same
code (gloo on CPU, nccl on CUDA), bf16 autocast where the device runs it (``precision``), gradient accumulation to a global
batch, atomic checkpoints with every state needed to continue exactly (models, optimisers,
schedulers, step, RNG), JSON-lines metrics (and TensorBoard when installed), a progress bar.

The data order is a pure function of (seed, step): each step takes the next ``batch_size``
positions of a sequence of seeded per-epoch permutations, split over the processes. So a
resumed run sees the same batches it would have seen, and 2 processes with batch B/2 each
see exactly the samples 1 process sees with batch B.
"""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from contextlib import ExitStack, nullcontext
from dataclasses import asdict
from pathlib import Path
from typing import Protocol

import torch
import torch.distributed as dist

from archcomplete.errors import InputError, OptionError
from archcomplete.files import make_folder, refuse_inside_store, remove_stale_temporaries, write_text_atomic
from archcomplete.folder_lock import folder_lock
from archcomplete.models import precision as numerics
from archcomplete.train.checkpoint import load_checkpoint, save_checkpoint, why_it_does_not_fit
from archcomplete.train.config import TrainConfig
from archcomplete.train.split import METADATA_KEY, Split, inherited_from
from archcomplete.train.stopping import stop_on_signal
from archcomplete.train.threads import ThreadShare

CHECKPOINT = "checkpoint.pt"
METRICS = "metrics.jsonl"


class Recipe(Protocol):
    """What a model brings to the engine."""

    kind: str
    modules: dict[str, torch.nn.Module]
    optimizers: dict[str, torch.optim.Optimizer]
    schedulers: dict[str, object]

    def __len__(self) -> int: ...                         # samples in the training set
    def batch(self, indices: list[int], device) -> object: ...
    def step(self, micro_batches: list, step: int, sync: Callable) -> dict[str, float]: ...
    def metadata(self) -> dict: ...
    # optional: plan(indices, step) -> p, called with each step's whole (global) batch; then batch(indices, device, p)


def distributed() -> tuple[int, int, torch.device]:
    """(rank, world size, device), joining the process group torchrun describes."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    cuda = torch.cuda.is_available()
    if world > 1 and not dist.is_initialized():
        dist.init_process_group(backend="nccl" if cuda else "gloo")
    if cuda:
        local = int(os.environ.get("LOCAL_RANK", "0"))
        torch.cuda.set_device(local)
        return rank, world, torch.device("cuda", local)
    return rank, world, torch.device("cpu")


def batch_positions(step: int, batch_size: int, n: int, seed: int) -> list[int]:
    """Sample indices of global step ``step``: positions step*B .. (step+1)*B of the
    concatenated seeded permutations of range(n)."""
    out: list[int] = []
    pos = step * batch_size
    while len(out) < batch_size:
        epoch, offset = divmod(pos, n)
        perm = torch.randperm(n, generator=torch.Generator().manual_seed(seed * 1_000_003 + epoch))
        take = perm[offset: offset + batch_size - len(out)].tolist()
        out += take
        pos += len(take)
    return out


class Engine:
    def __init__(self, recipe: Recipe, cfg: TrainConfig, run_dir: str | Path, rank: int, world: int,
                 device: torch.device):
        self.recipe, self.cfg, self.run = recipe, cfg, Path(run_dir)
        self.rank, self.world, self.device = rank, world, device
        per_rank = cfg.batch_size // world
        if cfg.batch_size % world or per_rank % cfg.grad_accum:
            raise OptionError(f"batch size {cfg.batch_size} does not split into {world} processes x "
                             f"{cfg.grad_accum} micro-batches")
        if len(recipe) < 1:
            raise OptionError("the training set is empty")
        self.micro = per_rank // cfg.grad_accum
        self.step = 0
        self.precision = numerics.resolve(cfg.precision, device)   # what this run computes in
        self.precisions = [[0, self.precision]]   # [first step, precision] of each stretch: a run resumed
                                                  # on other hardware may have computed in two
        self.init_from: dict | None = None                           # the run it started from, if any
        self.inherited: tuple[str, ...] | None = ()   # the sources those weights had seen (split.py)
        self.doing = "starting"       # what a fault interrupted, for its one-line report

    # -- state -------------------------------------------------------------------------
    def state(self) -> dict:
        return {
            "kind": self.recipe.kind,
            "step": self.step,
            "config": json.loads(json.dumps(asdict(self.cfg), default=str)),
            "precision": self.precision,
            "precisions": self.precisions,
            "init_from": self.init_from,
            "metadata": self.metadata(),
            "modules": {k: _unwrap(m).state_dict() for k, m in self.recipe.modules.items()},
            "optimizers": {k: o.state_dict() for k, o in self.recipe.optimizers.items()},
            "schedulers": {k: s.state_dict() for k, s in self.recipe.schedulers.items()},
            "rng": {"torch": torch.get_rng_state(),
                    "cuda": torch.cuda.get_rng_state() if self.device.type == "cuda" else torch.zeros(0, dtype=torch.uint8)},
        }

    def metadata(self) -> dict:
        """The recipe's metadata, its split carrying the sources the weights it started from
        had seen: a fine-tuned run has seen them too."""
        meta = self.recipe.metadata()
        if self.inherited == () or METADATA_KEY not in meta:
            return meta
        inherited = None if self.inherited is None else list(self.inherited)
        return {**meta, METADATA_KEY: {**meta[METADATA_KEY], "inherited": inherited}}

    def restore(self, state: dict) -> None:
        """The checkpoint's weights, optimiser and generator states into this run. A state that
        does not fit the recipe (a setting ``init.check_resumable`` does not know of) is refused
        in one line naming the checkpoint and the part, not a torch traceback."""
        parts = [("module", k, _unwrap(m), "modules") for k, m in self.recipe.modules.items()] + \
                [("optimiser", k, o, "optimizers") for k, o in self.recipe.optimizers.items()] + \
                [("scheduler", k, s, "schedulers") for k, s in self.recipe.schedulers.items()]
        for what, name, part, key in parts:
            try:
                part.load_state_dict(state[key][name])
            except (KeyError, RuntimeError, ValueError) as e:
                raise InputError(self.run / CHECKPOINT, f"its {what} state {name!r} does not fit the run this config "
                                 f"makes ({why_it_does_not_fit(e)}); resume it with the settings it was started with "
                                 f"(--config {self.run / 'config.json'})") from e
        torch.set_rng_state(state["rng"]["torch"])
        if self.device.type == "cuda" and len(state["rng"]["cuda"]):
            torch.cuda.set_rng_state(state["rng"]["cuda"])
        self.step = int(state["step"])
        had = state.get("precisions") or ([[0, state["precision"]]] if state.get("precision") else [])
        self.precisions = [list(x) for x in had] or [[0, self.precision]]
        if self.precisions[-1][1] != self.precision:   # resumed in another precision: the record keeps both
            self.precisions.append([self.step, self.precision])
        self.init_from = state.get("init_from")
        recorded = (state.get("metadata") or {}).get(METADATA_KEY)
        self.inherited = Split.from_dict(recorded).inherited if recorded else ()

    def checkpoint(self) -> None:
        if self.rank == 0:
            save_checkpoint(self.run / CHECKPOINT, self.state())
        if self.world > 1:
            dist.barrier()

    # -- the loop ----------------------------------------------------------------------
    def fit(self, max_steps: int | None = None, progress: bool = True) -> dict:
        total = self.cfg.steps_for(len(self.recipe))   # the schedule's length
        last = max_steps if max_steps is not None else total
        log = _MetricsLog(self.run, self.rank == 0, self.step)
        bar = _Progress(last, self.step, enabled=progress and self.rank == 0)
        metrics: dict = {"step": self.step}   # what a run already at its end reports
        share = ThreadShare(enabled=self.world == 1 and self.device.type == "cpu")
        loader = ThreadPoolExecutor(max_workers=1, thread_name_prefix="batch-prefetch")
        upcoming = None
        try:
            share.__enter__()
            with stop_on_signal() as asked:   # SIGTERM, Ctrl-C: stop at a checkpoint (stopping.py)
                while self.step < last:
                    self.doing = f"step {self.step + 1}"
                    if self.step % 20 == 0:
                        share.adjust()   # alone on the machine's cores now? then take them (train/threads.py)
                    t0 = time.perf_counter()
                    micro = upcoming.result() if upcoming is not None else self._load(self.step)
                    # the next step's batch is read while this one computes (a batch is a function of its step)
                    upcoming = loader.submit(self._load, self.step + 1) if self.step + 1 < last else None
                    with numerics.autocast(self.precision, self.device):
                        metrics = self.recipe.step(micro, self.step, self._no_sync)
                    metrics["stop_requested"] = float(asked.signal is not None)
                    metrics = self._mean_over_ranks(metrics)     # every process stops at the same step
                    stopping = metrics.pop("stop_requested") > 0
                    self.step += 1
                    metrics |= {"step": self.step, "seconds": time.perf_counter() - t0, "world_size": self.world}
                    if self.step % self.cfg.log_every == 0 or self.step == last or stopping:
                        log.write(metrics)
                    if self.step % self.cfg.ckpt_every == 0 or self.step == last or stopping:
                        self.doing = f"writing the step-{self.step} checkpoint"
                        self.checkpoint()
                    bar.update(self.step, metrics)
                    if stopping and self.step < last:
                        from archcomplete.faults import Stopped

                        raise Stopped(f"run {self.run}", f"step {self.step}",
                                      f"stopped by {asked.signal or 'a signal to another process of the run'}",
                                      f"the step-{self.step} checkpoint is saved: run the same command with --resume "
                                      "to continue")
        finally:
            loader.shutdown(wait=True, cancel_futures=True)
            share.__exit__()
            bar.close()
            log.close()
        return metrics

    def _load(self, step: int) -> list:
        """This rank's micro-batches of global step ``step``. A recipe with ``plan`` sees the
        whole global batch first and its plan goes to every micro-batch (the VQGAN's box)."""
        idx = batch_positions(step, self.cfg.batch_size, len(self.recipe), self.cfg.seed)
        extra = (self.recipe.plan(idx, step),) if hasattr(self.recipe, "plan") else ()
        per_rank = self.micro * self.cfg.grad_accum
        mine = idx[self.rank * per_rank:(self.rank + 1) * per_rank]
        return [self.recipe.batch(mine[i:i + self.micro], self.device, *extra) for i in range(0, len(mine), self.micro)]

    def _no_sync(self, module: torch.nn.Module, last_micro: bool):
        """DDP's no_sync for every micro-batch but the last of a step."""
        if self.world > 1 and not last_micro and hasattr(module, "no_sync"):
            return module.no_sync()
        return nullcontext()

    def _mean_over_ranks(self, metrics: dict) -> dict:
        if self.world == 1:
            return {k: float(v) for k, v in metrics.items()}
        keys = sorted(metrics)
        t = torch.tensor([float(metrics[k]) for k in keys], dtype=torch.float64, device=self.device)
        dist.all_reduce(t)
        return {k: float(v) / self.world for k, v in zip(keys, t.tolist())}


def train(recipe_factory: Callable, cfg: TrainConfig, run_dir: str | Path, resume: bool = False,
          max_steps: int | None = None, progress: bool = True, init_from: str | Path | None = None,
          keep: tuple[str, ...] = ()) -> dict:
    """Build the recipe, resume if asked (and a checkpoint exists), train, return the last
    metrics. ``init_from`` (a run folder or ``pretrained``): start from that run's weights, in
    its architecture (train/init.py), but for the diffusion settings named in ``keep``, which
    stay ``cfg``'s; a resumed run continues from its own checkpoint."""
    from archcomplete.train import init

    rank, world, device = distributed()
    run = Path(run_dir)
    refuse_inside_store(run)   # --out given the store --data names: a run's files would mix into it
    # one training per run folder (folder_lock.py), held from when the folder exists
    with ExitStack() as held:
        locked = rank == 0 and run.is_dir()
        if locked:
            held.enter_context(folder_lock(run, "another training"))
            remove_stale_temporaries(run)   # a killed predecessor's half-written checkpoint
        ckpt = run / CHECKPOINT
        if ckpt.exists() and not resume:
            raise _holds_a_run(run)
        resumed = load_checkpoint(ckpt, kind=cfg.model) if resume and ckpt.exists() else None
        if resumed is None:   # a resumed run starts from its own checkpoint
            init.check_start(cfg, init_from)
        source = None
        if init_from is not None:
            path, state = init.load_source(init_from, cfg)
            cfg = init.adopt_architecture(cfg, state, keep)
            source = (path, state)
        if resumed is not None:   # in the network it was started in (the source's, when it had one)
            init.check_resumable(cfg, resumed, ckpt)
        if resumed is not None and hasattr(recipe_factory, "metadata"):   # before its data work (encoding)
            init.check_same_data(resumed, recipe_factory.metadata(), ckpt)
        torch.manual_seed(cfg.seed)  # identical initial weights on every rank
        recipe = recipe_factory(cfg, device, world)    # bad data is refused before the run folder exists
        if resumed is not None:   # on the houses (and tokens) it trained on
            init.check_same_data(resumed, recipe.metadata(), ckpt)
        engine = Engine(recipe, cfg, run, rank, world, device)
        from archcomplete.faults import fault_context

        # a full disk, a read-only folder: one line naming the run, the step and the checkpoint kept
        with fault_context(f"run {run}", lambda: engine.doing, lambda: resume_advice(ckpt)):
            if rank == 0:
                make_folder(run)
                if not locked:
                    held.enter_context(folder_lock(run, "another training"))
                    if ckpt.exists() and resumed is None:   # one that started and ended meanwhile
                        raise _holds_a_run(run)
            if resumed is not None:
                engine.restore(resumed)
            elif source is not None:
                from archcomplete.files import sha256_of

                init.load_weights(recipe.modules, source[1], source[0])
                engine.inherited = inherited_from(source[1])
                engine.init_from = {"spec": str(init_from), "path": str(source[0]), "sha256": sha256_of(source[0])}
            if rank == 0:
                (run / "config.json").write_text(json.dumps(asdict(cfg), indent=1, default=str))
            if world > 1:
                recipe.wrap_ddp(device)
            return engine.fit(max_steps, progress)


def _holds_a_run(run: Path) -> OptionError:
    return OptionError(f"{run} already holds a run; pass --resume to continue it or choose another --out")


def resume_advice(ckpt: Path) -> str:
    """What to do after a fault: the checkpoint that is kept, and how to continue from it."""
    try:
        step = int(load_checkpoint(ckpt)["step"]) if ckpt.exists() else None
    except Exception:
        step = None
    if step is None:
        return "no checkpoint was written yet; fix that and run the same command again"
    return (f"the last good checkpoint (step {step}) is kept; fix that (free space, permissions) and run the same "
            "command with --resume to continue from it")


def _unwrap(m: torch.nn.Module) -> torch.nn.Module:
    return m.module if hasattr(m, "module") else m


class _MetricsLog:
    """metrics.jsonl (and TensorBoard) of a run starting at ``step``: records after that step,
    written by a process killed after its last checkpoint, are dropped first, so a resumed run's
    curve has each step once, as if it had never stopped."""

    def __init__(self, run: Path, enabled: bool, step: int = 0):
        self.enabled = enabled
        self.fh = None
        self.tb = None
        if enabled:
            _keep_records_upto(run / METRICS, step)
            self.fh = open(run / METRICS, "a")
            try:
                from torch.utils.tensorboard import SummaryWriter

                self.tb = SummaryWriter(str(run / "tensorboard"), purge_step=step + 1 if step else None)
            except Exception:  # tensorboard is optional
                self.tb = None

    def write(self, metrics: dict) -> None:
        if not self.enabled:
            return
        self.fh.write(json.dumps(metrics, sort_keys=True) + "\n")
        self.fh.flush()
        if self.tb is not None:
            for k, v in metrics.items():
                if k != "step":
                    self.tb.add_scalar(k, v, metrics["step"])

    def close(self) -> None:
        if self.fh:
            self.fh.close()
        if self.tb is not None:
            self.tb.close()


def read_metrics(run: str | Path) -> list[dict]:
    """The run's metric records (rank 0 writes them), oldest first; a line cut short by a kill
    is skipped, the rest is still good."""
    path = Path(run) / METRICS
    return _parse_records(path.read_text().splitlines()) if path.exists() else []


def _parse_records(lines: list[str]) -> list:
    rows = []
    for line in lines:
        try:
            rows.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return rows


def _keep_records_upto(path: Path, step: int) -> None:
    """Rewrite ``path`` (atomically) with its complete records of steps <= ``step``."""
    if not path.exists():
        return
    lines = [line for line in path.read_text().splitlines() if line.strip()]
    kept = [r for r in _parse_records(lines) if isinstance(r, dict) and r.get("step", step + 1) <= step]
    if len(kept) < len(lines):
        write_text_atomic(path, "".join(json.dumps(r, sort_keys=True) + "\n" for r in kept))   # as write() writes them


class _Progress:
    """A rich bar on a terminal; elsewhere (a log, a Prefect task) one plain line on stderr
    at most every ``every_s`` seconds, so progress stays visible without flooding the log."""

    def __init__(self, total: int, start: int, enabled: bool, every_s: float = 10.0):
        import sys
        import time

        self.p = None
        self.total, self.enabled, self.every_s = total, enabled, every_s
        self.plain = enabled and not sys.stderr.isatty()
        self.t0 = self.last = time.monotonic()
        self.start = start
        if enabled and not self.plain:
            from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

            self.p = Progress(TextColumn("training"), BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(),
                              TextColumn("{task.fields[info]}"))
            self.task = self.p.add_task("train", total=total, completed=start, info="")
            self.p.start()

    def update(self, step: int, metrics: dict) -> None:
        info = f"loss {metrics.get('loss', float('nan')):.4f}"
        if self.p:
            self.p.update(self.task, completed=step, info=info)
        elif self.plain:
            import sys
            import time

            now = time.monotonic()
            if now - self.last >= self.every_s or step >= self.total:
                self.last = now
                rate = (step - self.start) / max(now - self.t0, 1e-9)
                print(f"step {step}/{self.total}, {info}, {rate:.2f} steps/s", file=sys.stderr, flush=True)

    def close(self) -> None:
        if self.p:
            self.p.stop()
