"""One writer per output folder (archcomplete/folder_lock.py): a folder another process holds
is refused in one line naming that process, and a holder killed with SIGKILL leaves no stale
lock behind."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from archcomplete.errors import InputError
from archcomplete.folder_lock import LOCK_NAME, folder_lock

HOLD = """
import sys, time
from archcomplete.folder_lock import folder_lock
with folder_lock(sys.argv[1], "a test holder"):
    print("held", flush=True)
    time.sleep(60)
"""


def test_a_held_folder_is_refused_and_a_killed_holder_frees_it(tmp_path):
    child = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout is not None and child.stdout.readline().strip() == "held"
        with pytest.raises(InputError, match=rf"is in use by a test holder \(process {child.pid}\); wait for it"):
            with folder_lock(tmp_path, "a test holder"):
                pass
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait()
    with folder_lock(tmp_path, "this test"):   # the kernel dropped the dead holder's lock
        assert (tmp_path / LOCK_NAME).read_text().strip() == str(__import__("os").getpid())
    with folder_lock(tmp_path, "this test"):   # and a released lock is free again
        pass


def test_a_lock_held_in_this_process_is_refused_too(tmp_path):
    start = time.monotonic()
    with folder_lock(tmp_path, "the first"):
        with pytest.raises(InputError, match="is in use by the first"):
            with folder_lock(tmp_path, "the first"):
                pass
    assert time.monotonic() - start < 5   # refused at once, not waited for
