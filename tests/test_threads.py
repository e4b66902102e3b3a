"""Trainings side by side share the cores: each takes cores // live trainings threads."""

from __future__ import annotations

import subprocess
import sys

import torch

from archcomplete.train.threads import ThreadShare


def test_the_last_training_running_takes_every_core(tmp_path):
    before = torch.get_num_threads()
    other = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        (tmp_path / str(other.pid)).write_text("")          # another training, alive
        (tmp_path / "999999999").write_text("")             # a killed one's leftover: ignored
        with ThreadShare(tmp_path, cores=4) as share:
            assert share.live() == 2 and torch.get_num_threads() == 2
            other.kill()
            other.wait()
            assert share.adjust() == 4 and torch.get_num_threads() == 4
        assert sorted(p.name for p in tmp_path.iterdir()) == sorted([str(other.pid), "999999999"])
    finally:
        other.kill()
        torch.set_num_threads(before)


def test_without_a_share_folder_threads_are_left_alone(monkeypatch):
    monkeypatch.delenv("ARCHCOMPLETE_THREAD_SHARE", raising=False)
    before = torch.get_num_threads()
    with ThreadShare(cores=64) as share:
        assert share.adjust() == before == torch.get_num_threads()
