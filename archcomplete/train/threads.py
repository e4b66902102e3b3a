"""CPU threads shared by the trainings that run side by side on one machine.

The pipeline starts two trainings at once on a 2-core machine and gives each one thread; when
one finishes, the other would go on with one core idle. With ``ARCHCOMPLETE_THREAD_SHARE`` set
to a folder (the pipeline sets it), every training registers itself there (a file named by
its process id) and, every few steps, takes ``cores // live trainings`` threads, so the one
left alone runs on both cores. Without the variable the thread count is left as it is.

More threads than free cores is far worse than fewer (OpenMP threads spin at every barrier:
measured here, two threads on a core shared with another process ran a step 5x slower), so
the share counts only the trainings that registered, and the folder belongs to one pipeline.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

ENV = "ARCHCOMPLETE_THREAD_SHARE"
CORES_ENV = "ARCHCOMPLETE_THREAD_CORES"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class ThreadShare:
    """Registration in a share folder; ``adjust()`` sets this process's threads to its share."""

    def __init__(self, folder: str | Path | None = None, cores: int | None = None, enabled: bool = True):
        folder = folder if folder is not None else os.environ.get(ENV)
        self.folder = Path(folder) if folder and enabled else None
        self.cores = cores or int(os.environ.get(CORES_ENV, "0")) or os.cpu_count() or 1
        self.me = self.folder / str(os.getpid()) if self.folder else None

    def __enter__(self) -> "ThreadShare":
        if self.me is not None:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.me.write_text("")
            self.adjust()
        return self

    def __exit__(self, *exc) -> None:
        if self.me is not None:
            self.me.unlink(missing_ok=True)

    def live(self) -> int:
        """Trainings registered and still running (a killed one's file is ignored)."""
        if self.folder is None:
            return 1
        return max(1, sum(1 for f in self.folder.iterdir() if f.name.isdigit() and _alive(int(f.name))))

    def adjust(self) -> int:
        """Take this process's share of the cores; returns the thread count."""
        if self.folder is None:
            return torch.get_num_threads()
        threads = max(1, self.cores // self.live())
        if threads != torch.get_num_threads():
            torch.set_num_threads(threads)
        return threads
