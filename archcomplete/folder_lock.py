"""One writer per output folder.

A training run (and an application writing its results) holds an exclusive lock on a file
in its folder while it writes, so a second
command started on the same folder (the same command in another terminal, a duplicate a
scheduler started) is refused in one line instead of interleaving its checkpoints and
metrics with the first one's. The operating system drops the lock when the process ends,
however it ends, so a run killed with ``kill -9`` leaves no stale lock behind. The lock file
stays: removing it would let two writers each lock a file of their own.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from archcomplete.errors import InputError

LOCK_NAME = ".archcomplete.lock"


@contextmanager
def folder_lock(folder: str | Path, holder: str, wait: bool = False) -> Iterator[None]:
    """Hold ``folder``'s lock for the block (``holder`` names what holds it, for the refusal);
    refuse, in one line, a folder another process holds, or with ``wait`` wait until it is
    free (a writer that has already done minutes of work, and whose write replaces the
    other's whole, waits rather than throwing that work away). A file system without locks
    (some network mounts) runs unlocked, as before this existed."""
    import fcntl

    fd = os.open(Path(folder) / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if wait else fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            pid = os.pread(fd, 32, 0).decode(errors="replace").strip()
            raise InputError(folder, f"is in use by {holder}{f' (process {pid})' if pid else ''}; wait for it to "
                                     "end, or choose another output place") from None
        except OSError:
            yield   # no locks here
            return
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        yield
    finally:
        os.close(fd)   # releases the lock
