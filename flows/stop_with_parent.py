"""``python flows/stop_with_parent.py CMD [ARGS...]``: run CMD in this process (by exec) so that
it gets SIGTERM when the process that started it dies.

A flow run's process killed outright (SIGKILL after Prefect's grace period, the OOM killer, a
worker's machine lost) left its training running on, unsupervised: no one read its output, so it
died at its next log line without a checkpoint, and until then it held its run folder's lock, so
the retried run was refused. With this, the kernel sends the trainer the SIGTERM it stops on at
a checkpoint (``archcomplete/train/stopping.py``), and a retry resumes from there. Linux only
(``prctl(PR_SET_PDEATHSIG)``, which an exec keeps); elsewhere CMD runs as it is. A file run by
path, not a module of the package, so that it needs nothing importable and costs no imports.
"""

from __future__ import annotations

import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def stop_with_parent(parent: int) -> bool:
    """Ask for SIGTERM when ``parent`` (the process that started this one) dies; False if it
    already has (this process now belongs to another). True where the request is not possible
    (not Linux, or a sandbox without ``prctl``): the command then runs as it did before."""
    if not sys.platform.startswith("linux"):
        return True
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        if libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0) != 0:
            return True   # refused (a sandbox without prctl): run on as before
    except (OSError, AttributeError):
        return True
    return os.getppid() == parent   # the parent may have died before the request took


def main(argv: list[str]) -> None:
    if not argv:
        sys.exit("usage: stop_with_parent.py CMD [ARGS...]")
    if not stop_with_parent(int(os.environ.get("ARCHCOMPLETE_LAUNCHER_PID", os.getppid()))):
        sys.exit(128 + int(signal.SIGTERM))   # its launcher is gone: it would have been stopped at once
    os.execvp(argv[0], argv)


if __name__ == "__main__":
    main(sys.argv[1:])
