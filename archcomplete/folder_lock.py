"""One writer per output folder.

A training run holds an exclusive lock on a file in its folder while it writes, so a second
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
def folder_lock(folder: str | Path, holder: str) -> Iterator[None]:
    """Hold ``folder``'s lock for the block (``holder`` names what holds it, for the refusal);
    refuse, in one line, a folder another process holds. A file system without locks (some
    network mounts) runs unlocked, as before this existed."""
    import fcntl

    fd = os.open(Path(folder) / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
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


class StoreHold:
    """A local Zarr store held by this process: exclusively while a build writes it, shared
    while trainings read it. So ``data build --overwrite`` never deletes a store under a
    running build or a training that reads its rows, and no training reads a store that a
    build is writing. The lock is on the store's folder itself (``flock`` on a directory), so
    no file is added to the store; a store created or replaced in place is a new folder,
    held by calling ``hold`` again. A URL, a place that is not a folder yet, and a file
    system without locks are not held."""

    def __init__(self, store: str | Path, exclusive: bool):
        from archcomplete.store.location import Location

        self.path, self.exclusive = Location(store).path, exclusive
        self.fd: int | None = None

    def __enter__(self) -> StoreHold:
        self.hold()
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def hold(self) -> None:
        """Hold the folder at the store's place now (if it is not the one held already)."""
        import fcntl

        if self.path is None or not self.path.is_dir():
            return
        if self.fd is not None and os.fstat(self.fd).st_ino == self.path.stat().st_ino:
            return
        fd = os.open(self.path, os.O_RDONLY | os.O_DIRECTORY)
        try:
            fcntl.flock(fd, (fcntl.LOCK_EX if self.exclusive else fcntl.LOCK_SH) | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise InputError(self.path, self._busy(self.path)) from None
        except OSError:
            os.close(fd)
            return   # no locks here
        self.release()
        self.fd = fd

    def release(self) -> None:
        if self.fd is not None:
            os.close(self.fd)
            self.fd = None

    def _busy(self, path: Path) -> str:
        if not self.exclusive:
            return "is being written by a data build; wait for it to end"
        import fcntl

        probe = os.open(path, os.O_RDONLY | os.O_DIRECTORY)   # shared holders are readers
        try:
            fcntl.flock(probe, fcntl.LOCK_SH | fcntl.LOCK_NB)
            who = "a training that reads it"
        except OSError:
            who = "another data build"
        finally:
            os.close(probe)
        return f"is in use by {who}; wait for it to end, or build to another --out"
