"""What every command group shares: the consoles, one-line failures, progress (bars, or lines in a log), the
options several groups take, and ``guard``, which turns bad files and bad options into one line
(and lets a bug show its traceback)."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn
from rich.table import Table

from archcomplete.cli.log_progress import LineProgress
from archcomplete.config import Config, load_config, parse_labels
from archcomplete.errors import InputError, OptionError
from archcomplete.geometry.ingest_config import IngestConfig
from archcomplete.seeds import SEED_MAX

# soft_wrap: a line of output stays one line, whatever its length (a long path in it, a
# terminal of 80 columns or a pipe): scripts read these lines
out_console = Console(soft_wrap=True)


err_console = Console(stderr=True, highlight=False, soft_wrap=True)


def print_table(table: Table) -> None:
    """A table on stdout: a terminal's width on a terminal, and elsewhere (a log, a pipe) its
    own, since Rich's 80 columns there cut names short ("real_ifc_AC20-…" in the tour's)."""
    if out_console.is_terminal:
        out_console.print(table)
        return
    from rich.measure import Measurement

    natural = Measurement.get(out_console, out_console.options.update_width(100_000), table).maximum
    Console(soft_wrap=True, width=max(natural, out_console.width)).print(table)   # print's own width stops at 80


UnitOpt = Annotated[Optional[str], typer.Option("--unit", help="Unit of unit-less mesh files (m, mm, cm, in, ft).")]


UpOpt = Annotated[str, typer.Option("--up", help="Up axis of OBJ/PLY/STL/OFF files: auto, y or z.")]


ForceOpt = Annotated[bool, typer.Option("--force", help="Accept a house outside the plausible 2-200 m (data build: "
                                                        "also one wider than the 48 m design space, stored cropped).")]


DropOpt = Annotated[Optional[str], typer.Option("--drop", help="Also drop these labels (comma-separated).")]


KeepOpt = Annotated[Optional[str], typer.Option("--keep", help="Keep these labels, dropped by default (comma-separated).")]


ConfigOpt = Annotated[Optional[Path], typer.Option("--config", help="TOML or YAML config file.")]


# a dataset store is a local path or an fsspec URL (s3://bucket/ds.zarr): taken as text, since
# a Path would turn s3://x into s3:/x; the store layer makes local text a Path itself
StoreHelp = "A dataset store: a path, or a URL (file://, s3://, gs://; see storage_schemas/README.md)."


DataOpt = Annotated[str, typer.Option("--data", help=StoreHelp)]


SeedOpt = Annotated[int, typer.Option("--seed", min=0, max=SEED_MAX,
                                      help="Random seed: the same seed and inputs give the same results.")]


# a command that writes one grid writes it as its --out's suffix says, as convert does
GridOutputHelp = "Output grid: .npz, or .zarr, .vox, .glb, .obj, .ply, .ifc or .png (as convert writes them)."


def fail(message: str) -> None:
    err_console.print(f"error: {message}", markup=False)


def note(line: str) -> None:
    """A line on stderr about how an input was read (beside the command's own output)."""
    err_console.print(line, markup=False, highlight=False)


def progress_bar() -> Progress | LineProgress:
    """A bar on a terminal; in a log (stderr not a terminal, where the bar drew nothing), a
    line per task every 30 s once that task has taken that long (``cli/log_progress.py``)."""
    if not err_console.is_terminal:
        return LineProgress(lambda line: err_console.print(line, markup=False, highlight=False))
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                    TimeElapsedColumn(), console=err_console, transient=False)


def counting(prog: Progress | LineProgress) -> Callable[[str, int, int], None]:
    """A ``(what, done, total)`` callback (``apps.decoding.Progress``) that shows each ``what``
    as its own task of ``prog`` (``progress_bar``), made when it is first reported."""
    tasks: dict[str, TaskID] = {}

    def count(what: str, done: int, total: int) -> None:
        if what not in tasks:
            tasks[what] = prog.add_task(what, total=total)
        prog.update(tasks[what], completed=done)
    return count


def ingest_config(config: Path | None, unit, up, force) -> tuple[IngestConfig, Config]:
    cfg = load_config(config)
    ing = cfg.ingest
    overrides = {}
    if unit is not None:
        overrides["unit"] = unit
    if up != "auto":
        overrides["up"] = up
    if force:
        overrides["force"] = True
    if overrides:
        ing = dataclasses.replace(ing, **overrides)
    return ing, cfg


def house_ingest(unit: str | None, up: str, force: bool) -> IngestConfig:
    """How a command that takes a design reads a house file given as one: ``--unit``, ``--up``
    and ``--force`` as ``voxelize`` takes them (the refusal of an implausible size names them)."""
    return ingest_config(None, unit, up, force)[0]


def ingest_record(unit: str | None, up: str, force: bool) -> dict:
    """The ``--unit``, ``--up`` and ``--force`` given (not their defaults), for a sidecar."""
    return {k: v for k, v in (("unit", unit), ("up", None if up == "auto" else up), ("force", force or None))
            if v is not None}


def drop_set(cfg, drop: str | None, keep: str | None) -> frozenset[str]:
    return (frozenset(cfg.voxelize.drop) | parse_labels(drop)) - parse_labels(keep)


def guard(fn):
    """Bad files (``InputError``: exit code 1) and bad options (``OptionError``: exit code 2)
    become one line on stderr; anything else is a bug and keeps its traceback."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        from archcomplete.faults import Fault, cause_of, report

        command = fn.__name__.removesuffix("_cmd").replace("_", "-")
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            fail(str(exc))
            raise typer.Exit(1) from None
        except OptionError as exc:
            fail(str(exc))
            raise typer.Exit(2) from None
        except KeyboardInterrupt:       # typer ended such a run with exit code 130 and not a word
            fail(f"archcomplete {command}: interrupted")
            raise typer.Exit(130) from None
        except Fault as exc:            # an actionable fault: one line, the traceback in a log file
            fail(report(exc, command))
            raise typer.Exit(1) from None
        except Exception as exc:
            cause = cause_of(exc)
            if cause is None:           # a bug: its traceback is the report
                raise
            fault = Fault(f"archcomplete {command}", "running", cause, "fix that and run the same command again")
            fault.__cause__ = exc
            fail(report(fault, command))
            raise typer.Exit(1) from None
    return wrapper
