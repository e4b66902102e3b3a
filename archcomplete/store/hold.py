"""A local Zarr store held by the process that writes or reads it (see ``StoreHold``)."""

from __future__ import annotations

import os
from pathlib import Path

from archcomplete.errors import InputError
from archcomplete.store.location import is_url


class StoreHold:
    """A local Zarr store held by this process: exclusively while a build writes it, shared
    while trainings read it. So ``data build --overwrite`` never deletes a store under a
    running build or a training that reads its rows, and no training reads a store that a
    build is writing. The lock is on the store's folder itself (``flock`` on a directory), so
    no file is added to the store; a store created or replaced in place is a new folder,
    held by calling ``hold`` again. A URL, a place that is not a folder yet, and a file
    system without locks are not held."""

    def __init__(self, store: str | Path, exclusive: bool):
        self.path = None if is_url(store) else Path(store)   # nothing to connect to: a URL is not held
        self.exclusive = exclusive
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
