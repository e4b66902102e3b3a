"""Files written whole or not at all (archcomplete.files), the one helper every writer uses."""

from __future__ import annotations

import os

import pytest

from archcomplete.errors import InputError
from archcomplete.files import (
    check_output_place,
    make_folder,
    refuse_inside_store,
    replacing,
    replacing_folder,
    sha256_of,
    write_bytes_atomic,
    write_text_atomic,
)


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    target = write_text_atomic(tmp_path / "a.txt", "old")
    with pytest.raises(RuntimeError), replacing(target) as tmp:
        tmp.write_text("half")
        raise RuntimeError("killed")
    assert target.read_text() == "old" and sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    write_bytes_atomic(target, b"new")
    assert target.read_bytes() == b"new" and len(list(tmp_path.iterdir())) == 1


def test_the_temporary_keeps_the_suffix_a_writer_needs(tmp_path):
    with replacing(tmp_path / "t.npy", suffix=".tmp.npy") as tmp:
        assert tmp.name.endswith(".tmp.npy") and tmp.parent == tmp_path and not tmp.exists()
        tmp.write_bytes(b"x")
    assert (tmp_path / "t.npy").read_bytes() == b"x"


def test_a_folder_replaces_the_old_one_or_leaves_it(tmp_path):
    target = tmp_path / "out.zarr"
    with replacing_folder(target) as tmp:
        tmp.mkdir()
        (tmp / "a").write_text("1")
    with pytest.raises(ValueError), replacing_folder(target) as tmp:
        tmp.mkdir()
        (tmp / "b").write_text("2")
        raise ValueError("bad")
    assert [p.name for p in target.iterdir()] == ["a"] and [p.name for p in tmp_path.iterdir()] == ["out.zarr"]
    with replacing_folder(target) as tmp:
        tmp.mkdir()
        (tmp / "b").write_text("2")
    assert [p.name for p in target.iterdir()] == ["b"]


def test_a_killed_writers_folder_is_removed_a_running_ones_kept(tmp_path):
    """A detail killed with SIGKILL left OUT.zarr.tmpPID (a 512^3 store's size) beside its
    output, and the next run, another PID, never removed it."""
    import subprocess
    import sys

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    running = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(60)"])
    try:
        for pid in (dead.pid, running.pid):
            (tmp_path / f"out.zarr.tmp{pid}").mkdir()
            (tmp_path / f"out.zarr.tmp{pid}" / "c").write_text("half")
        (tmp_path / "other.zarr.tmp1").mkdir()   # not this output's
        with replacing_folder(tmp_path / "out.zarr") as tmp:
            tmp.mkdir()
        assert sorted(p.name for p in tmp_path.iterdir()) == ["other.zarr.tmp1", "out.zarr", f"out.zarr.tmp{running.pid}"]
    finally:
        running.kill()
        running.wait()


def test_sha256_of_a_file():
    import hashlib
    from pathlib import Path

    path = Path(__file__)
    assert sha256_of(path) == hashlib.sha256(path.read_bytes()).hexdigest()


def test_an_output_place_that_cannot_be_a_folder_is_one_line(tmp_path):
    (tmp_path / "notes").write_text("keep me")
    assert make_folder(tmp_path / "a" / "b") == tmp_path / "a" / "b" and (tmp_path / "a" / "b").is_dir()
    with pytest.raises(InputError, match=r"notes: cannot be made a folder: it is a file; choose another"):
        make_folder(tmp_path / "notes")
    with pytest.raises(InputError, match=r"notes/x/y: cannot be made a folder: it lies under .*notes, which is a"):
        make_folder(tmp_path / "notes" / "x" / "y")
    with pytest.raises(InputError, match=r"notes: cannot be made a folder: it is a file"), \
            write_text_atomic(tmp_path / "notes" / "out.txt", "x"):
        pass
    assert (tmp_path / "notes").read_text() == "keep me"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "notes"]


@pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs Linux's /proc")
def test_a_parent_the_system_will_not_make_is_one_line():
    expected = r"^/proc/archcomplete-x/out: cannot be made a folder: /proc/archcomplete-x cannot be created \("
    with pytest.raises(InputError, match=expected):
        make_folder("/proc/archcomplete-x/out")


def test_an_output_place_that_takes_no_file_is_refused_before_the_work(tmp_path, monkeypatch):
    """detail --to 512 --out /sys/x.npz (or a read-only mount, or a folder of another user's)
    did its minutes of work and failed writing the result: modes cannot tell (root passes
    them all), so the place is tried with one empty file, removed at once."""
    import errno
    import tempfile

    from typer.testing import CliRunner

    from archcomplete.cli import app

    assert check_output_place(tmp_path / "a" / "b" / "x.npz", folder=False) == tmp_path / "a" / "b" / "x.npz"
    assert check_output_place(tmp_path, folder=True) == tmp_path
    assert list(tmp_path.iterdir()) == []                                   # the probe left nothing, made no folder
    tried = []

    def read_only(prefix, dir):
        tried.append(dir)
        raise OSError(errno.EROFS, os.strerror(errno.EROFS))

    monkeypatch.setattr(tempfile, "mkstemp", read_only)
    with pytest.raises(InputError, match=rf"^{tmp_path}/a/b/x.npz: cannot be written: no file can be made in "
                                         rf"{tmp_path}/a/b \({tmp_path}, the nearest folder of it that exists\): "
                                         r"Read-only file system; choose another output place$"):
        check_output_place(tmp_path / "a" / "b" / "x.npz", folder=False)
    with pytest.raises(InputError, match=rf"^{tmp_path}/out: cannot be written: no file can be made in {tmp_path}/out "
                                         rf"\({tmp_path}, the nearest"):
        check_output_place(tmp_path / "out", folder=True)
    assert tried == [tmp_path, tmp_path]
    monkeypatch.undo()
    if os.path.isdir("/sys/kernel"):                                        # Linux: sysfs takes no file, even root's
        res = CliRunner().invoke(app, ["decode", str(tmp_path / "t.npy"), "--out", "/sys/x.npz"])
        assert res.exit_code == 1 and res.stderr.startswith("error: /sys/x.npz: cannot be written: no file can be "
                                                            "made in /sys: "), res.output


def test_an_output_in_a_zarr_store_is_refused_and_a_store_output_may_replace_one(tmp_path):
    """--out given the store that --data names would mix a run's, report's or designs' files
    into the store's; a store output (a detail result) may replace a store, not go inside one."""
    store = tmp_path / "ds.zarr"
    (store / "houses").mkdir(parents=True)
    (store / "zarr.json").write_text("{}")
    with pytest.raises(InputError, match=r"ds.zarr: is a Zarr store; this output goes outside it"):
        check_output_place(store, folder=True)
    with pytest.raises(InputError, match=r"ds.zarr/runs/vq: lies inside the Zarr store .*ds.zarr; this output goes"):
        refuse_inside_store(store / "runs" / "vq")
    with pytest.raises(InputError, match=r"d.zarr: lies inside the Zarr store"):
        check_output_place(store / "d.zarr", folder=True, store=True)
    assert check_output_place(store, folder=True, store=True) == store     # replacing it is the caller's to allow
    assert check_output_place(tmp_path / "beside" / "vq", folder=True) == tmp_path / "beside" / "vq"
    assert sorted(p.name for p in store.iterdir()) == ["houses", "zarr.json"]


def test_the_single_file_commands_never_write_into_a_store(tmp_path):
    """preview, cleanup, convert, encode, decode and reconstruct wrote their file (or, convert,
    a .zarr result) inside the dataset store --out named, which a later --overwrite deletes
    with the store."""
    import numpy as np
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.npz import save_grid

    store = tmp_path / "ds.zarr"
    store.mkdir()
    (store / "zarr.json").write_text("{}")
    occ = np.zeros((64, 64, 64), bool)
    occ[0:4, 20:30, 20:30] = True
    grid = save_grid(VoxelGrid(occ, np.zeros(3), 0.75), tmp_path / "g.npz", source="test")
    np.save(tmp_path / "t.npy", np.zeros(512, np.int64))
    for command in (["preview", grid, "--out", store / "p.png"], ["cleanup", grid, "--out", store / "c.npz"],
                    ["convert", grid, "--out", store / "c.vox"], ["convert", grid, "--out", store / "g.zarr"],
                    ["encode", grid, "--out", store / "t.npy"], ["decode", tmp_path / "t.npy", "--out", store / "d.npz"],
                    ["reconstruct", grid, "--out", store / "r.npz"]):
        res = CliRunner().invoke(app, list(map(str, command)))
        assert res.exit_code == 1 and f"{command[-1]}: lies inside the Zarr store {store}; this output goes " \
                                      "outside it" in " ".join(res.output.split()), (command, res.output)
    assert sorted(p.name for p in store.iterdir()) == ["zarr.json"]
    res = CliRunner().invoke(app, ["convert", str(grid), "--out", str(tmp_path / "g.zarr")])   # beside it: written
    assert res.exit_code == 0 and (tmp_path / "g.zarr" / "zarr.json").is_file(), res.output
