"""Faults the user can act on — no space left, permission denied or a read-only folder, a lost
Dask worker, a killed training process, an unreachable object store — said in one line.

The line names what was being written (the store or run), the step or shard, the cause and
what to do (as a rule: the same command again, which resumes); the traceback goes to a log
file whose path the line gives. Library code marks its steps with ``fault_context``, which
turns such a fault into a ``Fault`` chained to the original exception; the command line
(``cli._guard``) and the flows' entry points report a ``Fault`` with ``report``. Exceptions that
are not such faults (bugs) keep their traceback.
"""

from __future__ import annotations

import errno
import os
import tempfile
import time
import traceback
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

LOG_DIR_ENV = "ARCHCOMPLETE_LOG_DIR"

_ERRNO_CAUSES = {
    errno.ENOSPC: "no space left on device",
    errno.EDQUOT: "disk quota exceeded",
    errno.EROFS: "read-only file system",
    errno.EACCES: "permission denied",
    errno.EPERM: "operation not permitted",
    errno.ECONNREFUSED: "connection refused: the object store is unreachable",
    errno.EHOSTUNREACH: "host unreachable: the object store is unreachable",
    errno.ENETUNREACH: "network unreachable: the object store is unreachable",
    errno.ETIMEDOUT: "timed out: the object store is unreachable",
}
# exception classes of Dask and of the object-store clients, by name (none is a dependency here)
_NAMED_CAUSES = {
    "KilledWorker": "a Dask worker was lost (killed, out of memory or crashed) while running it",
    "CommClosedError": "the connection to a Dask worker or scheduler was lost",
    "StreamClosedError": "the connection to a Dask worker or scheduler was lost",
    "EndpointConnectionError": "the object store is unreachable",
    "ConnectTimeoutError": "the object store is unreachable (timed out)",
    "ClientConnectorError": "the object store is unreachable",
    "ServerTimeoutError": "the object store is unreachable (timed out)",
    # botocore's and google-auth's: raised before any request, and not turned into an OSError by s3fs or gcsfs
    "NoCredentialsError": "no credentials for the object store were found (set AWS_PROFILE, or AWS_ACCESS_KEY_ID "
                          "and AWS_SECRET_ACCESS_KEY, or ARCHCOMPLETE_STORAGE_OPTIONS)",
    "PartialCredentialsError": "the object store's credentials are incomplete (a key without its secret?)",
    "DefaultCredentialsError": "no credentials for the object store were found (set GOOGLE_APPLICATION_CREDENTIALS, "
                               "or ARCHCOMPLETE_STORAGE_OPTIONS)",
}


class Fault(Exception):
    """An actionable fault, in one line: ``where: step: cause; advice``."""

    def __init__(self, where: str, step: str, cause: str, advice: str):
        self.where, self.step, self.cause, self.advice = where, step, cause, advice
        super().__init__(f"{where}: {step}: {cause}; {advice}")


class Stopped(Fault):
    """A run that stopped on request (a signal) once its state was saved: one line, and no
    traceback worth keeping."""


def cause_of(exc: BaseException) -> str | None:
    """The one-phrase cause when ``exc`` (or an exception it was raised from) is a fault the
    user can act on; None otherwise."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, Fault):
            return exc.cause
        name = type(exc).__name__
        named = next((c.__name__ for c in type(exc).__mro__ if c.__name__ in _NAMED_CAUSES), None)
        if named is not None:   # by class or base class: aiohttp's ClientConnectorDNSError is a ClientConnectorError
            return _NAMED_CAUSES[named]
        if isinstance(exc, OSError) and exc.errno in _ERRNO_CAUSES:
            where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
            return _ERRNO_CAUSES[exc.errno] + where
        if isinstance(exc, ConnectionError):
            return f"the object store is unreachable ({name})"
        exc = exc.__cause__ or exc.__context__
    return None


@contextmanager
def fault_context(where: str, step: str | Callable[[], str], advice: str | Callable[[], str]) -> Iterator[None]:
    """Turn an actionable fault raised inside into a ``Fault`` naming ``where`` and ``step``
    (callables are asked when the fault happens: a training step, its last checkpoint)."""
    try:
        yield
    except Fault:
        raise
    except Exception as exc:
        cause = cause_of(exc)
        if cause is None:
            raise
        raise Fault(where, step() if callable(step) else step, cause,
                    advice() if callable(advice) else advice) from exc


def log_dir() -> Path:
    return Path(os.environ.get(LOG_DIR_ENV) or Path(tempfile.gettempdir()) / "archcomplete-logs")


def write_log(exc: BaseException, command: str) -> Path | None:
    """The full traceback (with the original exception's) in a new file under ``log_dir()``;
    None when it cannot be written either (the disk that is full may be this one)."""
    text = "".join(traceback.format_exception(type(exc), exc, exc.__traceback__))
    stamp = time.strftime("%Y%m%d-%H%M%S")
    name = "".join(c if c.isalnum() or c in "-_" else "-" for c in command)[:40] or "archcomplete"
    for folder in (log_dir(), Path(tempfile.gettempdir())):
        try:
            folder.mkdir(parents=True, exist_ok=True)
            path = folder / f"{name}-{stamp}-{os.getpid()}.log"
            path.write_text(f"archcomplete {command}\n\n{text}")
            return path
        except OSError:
            continue
    return None


def report(exc: Fault, command: str) -> str:
    """The one line for a Fault, its traceback saved to a log file the line names."""
    if isinstance(exc, Stopped):
        return str(exc)
    log = write_log(exc, command)
    where = f"the traceback is in {log}" if log else "the traceback could not be saved either"
    return f"{exc}; {where}"


def exit_on_fault(command: str, run: Callable[[], object]) -> object:
    """Run a flow's entry point; a Fault ends it in one line on stderr (the traceback in a
    log file) and exit status 1 instead of a traceback."""
    import sys

    try:
        return run()
    except Fault as exc:
        print(f"error: {report(exc, command)}", file=sys.stderr)
        raise SystemExit(1) from None
