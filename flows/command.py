"""The command lines of the flows (``python -m flows.pipeline`` and the rest): Typer, with the
option definitions and one-line refusals of the ``archcomplete`` command
(``archcomplete/cli/common.py``, ``cli/train.py``), so ``--help`` says what every option does
and a bad value is refused in one line before anything runs."""

from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Optional

import typer

from archcomplete.cli.common import guard
from archcomplete.errors import OptionError

MODEL_NAMES = ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")

LevelsOpt = Annotated[str, typer.Option("--levels", help="The stage-2 levels to train, comma-separated: 1 (64^3 -> "
                                                         "128^3), 2 (-> 256^3), 3 (-> 512^3).")]
StepsOpt = Annotated[Optional[str], typer.Option(
    "--steps", help=f"Max training steps per model, e.g. vqgan=300,upsampler3=200 (models: {', '.join(MODEL_NAMES)}; "
                    "the others train as long as the preset says).")]
ParallelOpt = Annotated[int, typer.Option("--parallel", min=1, help="Training runs at once on this machine; the CPU "
                                                                    "threads are split between them.")]
NprocOpt = Annotated[int, typer.Option("--nproc-per-node", min=1, help="Processes per training run (torchrun DDP; "
                                                                       "one GPU each on a GPU machine).")]
WorkersOpt = Annotated[int, typer.Option("--workers", min=1, help="Local Dask workers (processes) of the data build.")]
DaskOpt = Annotated[Optional[str], typer.Option("--dask-address", help="An existing Dask scheduler for the data "
                                                                       "build, e.g. tcp://HOST:8786.")]


def parse_levels(text: str) -> list[int]:
    """'1,3' -> [1, 3], refusing anything but levels 1, 2 and 3."""
    try:
        levels = [int(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise OptionError(f"--levels must be comma-separated levels 1, 2, 3, got {text!r}") from None
    if not levels or not set(levels) <= {1, 2, 3}:
        raise OptionError(f"--levels must be comma-separated levels 1, 2, 3, got {text!r}")
    return levels


def parse_steps(text: str | None) -> dict[str, int]:
    """'vqgan=300,upsampler3=200' -> {"vqgan": 300, "upsampler3": 200}, refusing unknown models
    and counts that are not positive integers."""
    out: dict[str, int] = {}
    for item in (p.strip() for p in (text or "").split(",")):
        if not item:
            continue
        name, sep, count = item.partition("=")
        if not sep or name.strip() not in MODEL_NAMES or not count.strip().isdigit() or int(count) < 1:
            raise OptionError(f"--steps takes MODEL=N pairs (models: {', '.join(MODEL_NAMES)}; N >= 1), got {item!r}")
        out[name.strip()] = int(count)
    return out


def command(main: Callable, name: str) -> typer.Typer:
    """``main``'s options as a one-command Typer app, its refusals one line (``cli.common.guard``)."""
    app = typer.Typer(add_completion=False, pretty_exceptions_enable=False)
    app.command(name=name, help=main.__doc__)(guard(main))
    return app


def run(main: Callable, name: str) -> None:
    """``python -m flows.NAME``: ``main`` as a command; an actionable fault is one line too."""
    from archcomplete.faults import exit_on_fault

    exit_on_fault(f"flows.{name}", command(main, name))
