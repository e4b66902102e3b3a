"""Training as a subprocess of a Prefect task: ``torchrun --nproc_per_node N -m
archcomplete.train ...`` (or plain ``python -m archcomplete.train`` for one process), its
output streamed into the task's log, and rank 0's ``metrics.jsonl`` published as artifacts.

A subprocess, not an in-process call, so that every retry starts with a fresh CUDA context
and a crashed or killed trainer cannot take the worker down with it.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from collections import deque
from pathlib import Path

from prefect import get_run_logger
from prefect.artifacts import create_markdown_artifact, create_table_artifact

from archcomplete.faults import Fault
from flows.executables import console_script

STOP_WITH_PARENT = Path(__file__).with_name("stop_with_parent.py")


def torchrun_command(args: list[str], nproc_per_node: int = 1) -> list[str]:
    """The command line of one training run; torchrun (standalone rendezvous) when N > 1."""
    if nproc_per_node <= 1:
        return [sys.executable, "-m", "archcomplete.train", *args]
    return [*console_script("torchrun", "torch.distributed.run"), "--standalone", "--nproc_per_node",
            str(nproc_per_node), "-m", "archcomplete.train", *args]


def training_env(devices: str | None = None, threads: int | None = None, nproc_per_node: int = 1,
                 thread_share: str | Path | None = None) -> dict:
    """The subprocess environment: pinned GPUs (``CUDA_VISIBLE_DEVICES``) and CPU threads per
    process, so parallel training tasks on one machine do not oversubscribe its cores; with
    ``thread_share`` (a folder) the trainings that share it rebalance the cores as they come
    and go (archcomplete/train/threads.py)."""
    env = dict(os.environ)
    if devices is not None:
        env["CUDA_VISIBLE_DEVICES"] = devices
    if threads:
        per_proc = str(max(1, threads // max(1, nproc_per_node)))
        env.update(OMP_NUM_THREADS=per_proc, MKL_NUM_THREADS=per_proc)
    if thread_share is not None and nproc_per_node == 1:
        env["ARCHCOMPLETE_THREAD_SHARE"] = str(thread_share)
    return env


def launch(args: list[str], nproc_per_node: int = 1, devices: str | None = None, threads: int | None = None,
           thread_share: str | Path | None = None) -> None:
    """Run one training command to the end, every output line into the Prefect log. A
    trainer killed by a signal (the OOM killer, a user) raises a one-line ``Fault`` naming the
    run and its last checkpoint, which the same command (the task's retry) resumes from."""
    cmd = torchrun_command(args, nproc_per_node)
    log = get_run_logger()
    log.info("launching %s%s", " ".join(cmd), f" on CUDA_VISIBLE_DEVICES={devices}" if devices is not None else "")
    env = training_env(devices, threads, nproc_per_node, thread_share) | {"ARCHCOMPLETE_LAUNCHER_PID": str(os.getpid())}
    # stopped at a checkpoint if this process dies outright (flows/stop_with_parent.py)
    proc = subprocess.Popen([sys.executable, str(STOP_WITH_PARENT), *cmd], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True, env=env)
    tail: deque[str] = deque(maxlen=200)
    for line in proc.stdout:
        if line.strip():
            log.info(line.rstrip())
            tail.append(line)
    if proc.wait():
        killed = killed_by(proc.returncode, tail)
        if killed:
            run = _option(args, "--out")
            raise Fault(f"run {run}", "training", f"the training process was killed by {killed}",
                        _resume_advice(run))
        raise RuntimeError(f"training exited with status {proc.returncode}: {' '.join(cmd)}")


def killed_by(returncode: int, output) -> str | None:
    """The signal that ended a trainer: its own negative status, the one torchrun reports
    for a killed worker ("Signal 9 (SIGKILL) received by PID ..."), or the one a trainer
    stopped on at a checkpoint (train/stopping.py: "... stopped by SIGTERM; ...")."""
    if returncode < 0:
        try:
            return signal.Signals(-returncode).name
        except ValueError:
            return f"signal {-returncode}"
    for line in reversed(list(output)):
        m = re.search(r"Signal \d+ \((SIG\w+)\)", line) or re.search(r": stopped by (SIG\w+); ", line)
        if m:
            return m.group(1)
    return None


def _option(args: list[str], name: str) -> str:
    return args[args.index(name) + 1] if name in args[:-1] else "?"


def _resume_advice(run: str) -> str:
    from archcomplete.train.engine import resume_advice

    return resume_advice(Path(run) / "checkpoint.pt")


def read_metrics(run: str | Path) -> list[dict]:
    """The run's metric records, oldest first (the engine's reader)."""
    from archcomplete.train.engine import read_metrics as engine_read_metrics

    return engine_read_metrics(run)


def publish_metrics(run: str | Path, key: str, max_rows: int = 50) -> dict:
    """Rank 0's metrics as a table artifact (at most ``max_rows`` evenly spaced records, the
    last always included) and a Markdown summary; returns the last record."""
    rows = read_metrics(run)
    if not rows:
        return {}
    key = re.sub(r"[^a-z0-9-]+", "-", key.lower()).strip("-")   # artifact keys: lowercase, digits, dashes
    stride = max(1, -(-len(rows) // max_rows))
    shown = rows[::stride]
    if shown[-1] is not rows[-1]:
        shown.append(rows[-1])
    create_table_artifact(key=key, table=[{k: _short(v) for k, v in r.items()} for r in shown],
                          description=f"training metrics of {run}")
    last = rows[-1]
    lines = [f"# {key}", "", f"run `{run}`: {len(rows)} records, last step {int(last.get('step', 0))}", "",
             "| metric | first | last |", "| --- | --- | --- |"]
    lines += [f"| {k} | {_short(rows[0].get(k))} | {_short(v)} |" for k, v in sorted(last.items()) if k != "step"]
    create_markdown_artifact(key=f"{key}-summary", markdown="\n".join(lines), description=f"training of {run}")
    return last


def _short(v):
    return round(v, 5) if isinstance(v, float) else v
