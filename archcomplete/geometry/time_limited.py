"""Run a call in a forked child process with a wall-clock limit, for work in C++ that no
Python timeout reaches: ifcopenshell's geometry kernel can loop for hours on one boolean or
swept solid (IfcOpenShell issues 455, 695, 995), and crash on others. In the child, a hang is
stopped at the limit and a crash is one ``KernelFailure``; the caller's process goes on.

A fork, not a fresh interpreter: the child inherits the parsed model and the imported
libraries, so the limit costs milliseconds where a ``subprocess`` would cost the half second
of importing ifcopenshell again, at every IFC read. The child only runs ``work`` and sends its
picklable result back through a pipe; it leaves with ``os._exit``, running none of the
parent's exit handlers or buffered writes.
"""

from __future__ import annotations

import ctypes
import os
import pickle
import select
import signal
import sys
import time
import warnings
from typing import Any, Callable

from archcomplete.errors import first_line

CHUNK = 1 << 20
PR_SET_PDEATHSIG = 1


class KernelFailure(RuntimeError):
    """The child died, or ``work`` raised there; the message says which."""


def can_fork() -> bool:
    return hasattr(os, "fork")


def run_time_limited(work: Callable[[], Any], limit_s: float) -> Any:
    """``work()``'s result, made in a child process given ``limit_s`` seconds of wall time.
    Raises ``KernelTimeout`` when it runs past them (the child is killed), ``ChildRaised`` when
    ``work`` raises there (its class and first line), and ``KernelFailure`` when the child dies."""
    read_end, write_end = os.pipe()
    parent = os.getpid()
    with warnings.catch_warnings():     # Python 3.12+ warns of forking a threaded process; the child runs only work
        warnings.simplefilter("ignore", DeprecationWarning)
        pid = os.fork()
    if pid == 0:                                    # the child
        _die_with(parent)
        os.close(read_end)
        try:
            try:
                outcome: tuple[str, Any] = ("ok", work())
            except BaseException as exc:            # noqa: BLE001 - every failure goes back as one line
                outcome = ("raised", f"{exc.__class__.__name__}: {first_line(exc, None)}")
            with os.fdopen(write_end, "wb") as out:
                pickle.dump(outcome, out, protocol=pickle.HIGHEST_PROTOCOL)
        finally:
            os._exit(0)                             # a result not sent reads as none
    os.close(write_end)
    try:
        data = _read_until(read_end, time.monotonic() + limit_s)
    except BaseException:
        _kill(pid)                                  # past the limit, or the parent interrupted
        raise
    finally:
        os.close(read_end)
    _, status = os.waitpid(pid, 0)
    if os.WIFSIGNALED(status):
        name = signal.Signals(os.WTERMSIG(status)).name
        why = ", as the system's out-of-memory killer or a kill -9 ends a process" if name == "SIGKILL" else ""
        raise KernelFailure(f"died ({name}{why})")
    try:
        kind, value = pickle.loads(data)            # our own child's bytes
    except Exception:                               # noqa: BLE001 - none, or cut short
        raise KernelFailure(f"ended without a result (exit status {os.waitstatus_to_exitcode(status)})") from None
    if kind == "raised":
        raise ChildRaised(value)
    return value


class KernelTimeout(KernelFailure):
    """The child ran past its limit and was killed."""


class ChildRaised(KernelFailure):
    """``work`` raised in the child: its class and first line, as ``Class: message``."""


def _die_with(parent: int) -> None:
    """Have the kernel SIGKILL this child when the process that forked it dies (a Dask
    worker killed, a flow run cancelled, the OOM killer): an orphan kernel looping on a solid
    would spin on for hours, and no one would read its result. Linux only
    (``prctl(PR_SET_PDEATHSIG)``, as ``flows/stop_with_parent.py`` asks for a trainer);
    elsewhere the child is bounded by its work alone."""
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        except (OSError, AttributeError):    # a sandbox without prctl: as elsewhere
            pass
    if os.getppid() != parent:               # it died before the request took
        os._exit(1)


def _read_until(fd: int, deadline: float) -> bytes:
    chunks: list[bytes] = []
    while True:
        left = deadline - time.monotonic()
        if left <= 0:
            raise KernelTimeout("ran past its time limit")
        ready, _, _ = select.select([fd], [], [], left)
        if not ready:
            continue
        chunk = os.read(fd, CHUNK)
        if not chunk:
            return b"".join(chunks)
        chunks.append(chunk)


def _kill(pid: int) -> None:
    try:
        os.kill(pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    os.waitpid(pid, 0)
