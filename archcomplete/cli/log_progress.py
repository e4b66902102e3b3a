"""Progress where stderr is a log, not a terminal. The progress bar draws nothing there, so
`data build --procedural 1500` (6 minutes), `voxelize` of a folder and `detail --to 512` of a
real house said nothing until they ended, under a scheduler or with `2> build.log` alike. The
flows' long steps (an evaluation's sampling, a pipeline's detailing) write the same lines to
their Prefect log.

A task that takes long writes one plain line every ``every_s`` seconds of its own, then a
last one when it completes. A task that ends sooner writes none, so short commands stay quiet
and their output is what it was, and so do the short steps of a long one (the evaluation's
distances among 4 references wrote their first and last line in one second, 80 s in).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

from rich.progress import TaskID


@dataclass
class _Task:
    description: str
    total: float | None
    completed: float = 0.0
    added_at: float = 0.0
    said_at: float | None = None     # when its last line was written (None: never)
    finished: bool = False


class LineProgress:
    """The part of ``rich.progress.Progress`` the commands use, as lines given to ``say`` (a
    console's plain print, a logger's ``info``)."""

    def __init__(self, say: Callable[[str], None], every_s: float = 30.0, clock: Callable[[], float] = time.monotonic):
        self.say, self.every_s, self.clock = say, every_s, clock
        self.start = clock()
        self.tasks: dict[TaskID, _Task] = {}

    def __enter__(self) -> LineProgress:
        return self

    def __exit__(self, *exc) -> None:
        return None

    def add_task(self, description: str, total: float | None = 100.0, **_) -> TaskID:
        task = TaskID(len(self.tasks))
        self.tasks[task] = _Task(description, total, added_at=self.clock())
        return task

    def advance(self, task_id: TaskID, advance: float = 1) -> None:
        self.update(task_id, advance=advance)

    def update(self, task_id: TaskID, *, total: float | None = None, completed: float | None = None,
               advance: float | None = None, description: str | None = None, **_) -> None:
        task = self.tasks[task_id]
        if total is not None:
            task.total = total
        if description is not None:
            task.description = description
        if completed is not None:
            task.completed = completed
        if advance is not None:
            task.completed += advance
        now = self.clock()
        done = task.total is not None and task.completed >= task.total
        last = task.said_at if task.said_at is not None else task.added_at
        if task.finished or (now - last < self.every_s and not (done and task.said_at is not None)):
            return
        task.said_at, task.finished = now, done
        of = f"/{task.total:g}" if task.total is not None else ""
        self.say(f"{task.description}: {task.completed:g}{of}, {now - self.start:.0f} s")
