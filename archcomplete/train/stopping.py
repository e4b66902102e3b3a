"""Stopping a training on request without losing its work.

SIGTERM (what a scheduler, Kubernetes or a Prefect cancellation sends) or Ctrl-C asks the run
to stop: it finishes the step it is in, writes a checkpoint there and ends with one line
naming the step that ``--resume`` continues from. Before, everything since the last periodic
checkpoint (up to ``ckpt_every`` steps) was lost. A second signal acts at once, as it did
before. Under ``torchrun`` every process gets the signal; the engine stops them all at the
same step by reducing the request with the step's metrics.
"""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager

SIGNALS = (signal.SIGTERM, signal.SIGINT)


class StopRequest:
    """The signal that asked this process to stop (its name), or None."""

    def __init__(self) -> None:
        self.signal: str | None = None


@contextmanager
def stop_on_signal() -> Iterator[StopRequest]:
    """For the block, SIGTERM and SIGINT set the request instead of ending the process; the
    handlers before it come back on the first signal and when the block ends. Signals are
    the main thread's alone, so elsewhere the request is never set."""
    request = StopRequest()
    if threading.current_thread() is not threading.main_thread():
        yield request
        return
    previous = {s: signal.getsignal(s) for s in SIGNALS}

    def restore() -> None:
        for s, handler in previous.items():
            signal.signal(s, handler if handler is not None else signal.SIG_DFL)

    def asked(signum, frame) -> None:
        request.signal = signal.Signals(signum).name
        restore()   # a second signal acts at once

    for s in SIGNALS:
        signal.signal(s, asked)
    try:
        yield request
    finally:
        restore()
