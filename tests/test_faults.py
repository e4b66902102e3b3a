"""Faults the user can act on, said in one line: a full disk (a tiny tmpfs), a read-only
folder (a read-only mount), an unreachable object store, a lost Dask worker and a killed
trainer each end a build, a training run or a detail in one line naming the store or run,
the step or shard, the cause and what to do, with the traceback in a log file the line names;
the store stays incomplete (validate says so), the last good checkpoint stays, nothing is
half-written, and the same command resumes.

The filesystem tests mount a tmpfs: they need root and mount(2), and skip otherwise."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from archcomplete.cli import app

runner = CliRunner()


def _mount(target: Path, options: str) -> None:
    target.mkdir(parents=True, exist_ok=True)
    if os.geteuid() != 0 or shutil.which("mount") is None:
        pytest.skip("needs root and mount(8) to make a small or read-only tmpfs")
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(target)], capture_output=True, text=True)
    if res.returncode:
        pytest.skip(f"cannot mount a tmpfs here ({res.stderr.strip()})")


@pytest.fixture()
def mounts(tmp_path, monkeypatch):
    """mount(name, options) -> a tmpfs under tmp_path; remount(name, options); unmounted after."""
    monkeypatch.setenv("ARCHCOMPLETE_LOG_DIR", str(tmp_path / "logs"))
    made: list[Path] = []

    def mount(name: str, options: str) -> Path:
        target = tmp_path / name
        _mount(target, options)
        made.append(target)
        return target

    def remount(target: Path, options: str) -> None:
        subprocess.run(["mount", "-o", f"remount,{options}", str(target)], check=True)

    mount.remount = remount
    yield mount
    for target in reversed(made):
        subprocess.run(["umount", "-l", str(target)], capture_output=True)


def _one_line(res, *patterns: str) -> str:
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert res.exit_code == 1, (res.exit_code, res.output)
    assert "Traceback" not in res.output, res.output
    assert len(lines) == 1, res.stderr
    for p in patterns:
        assert re.search(p, lines[0]), (p, lines[0])
    log = Path(re.search(r"the traceback is in (\S+)$", lines[0]).group(1))
    assert "Traceback" in log.read_text()
    return lines[0]


def test_a_full_disk_during_a_build_is_one_line_and_the_same_command_resumes(mounts):
    from archcomplete.store.validate import validate_store

    small = mounts("small", "size=300k")
    store = small / "ds.zarr"
    args = ["data", "build", "--procedural", "6", "--houses-per-shard", "1", "--workers", "1", "--out", str(store)]
    res = runner.invoke(app, args)
    line = _one_line(res, rf"^error: store {re.escape(str(store))}: (shard \d+|creating the store|finalising the store): "
                          r"no space left on device", "run the same command again", "resumes")
    log = Path(line.rsplit(" ", 1)[1])
    assert "OSError" in log.read_text() and "No space left on device" in log.read_text()
    problems = validate_store(store)
    assert any("are not complete" in p for p in problems), problems
    mounts.remount(small, "size=40m")
    res = runner.invoke(app, args)
    assert res.exit_code == 0, res.output
    assert validate_store(store) == []


def test_a_build_into_a_read_only_folder_is_one_line(mounts):
    ro = mounts("ro", "ro,size=1m")
    res = runner.invoke(app, ["data", "build", "--procedural", "1", "--workers", "1", "--out", str(ro / "ds.zarr")])
    _one_line(res, rf"^error: store {re.escape(str(ro / 'ds.zarr'))}: creating the store: read-only file system")
    assert list(ro.iterdir()) == []


def test_an_unreachable_object_store_is_one_line(tmp_path, monkeypatch):
    """ftp:// (fsspec's, on the standard library) to a closed port: the connection is refused."""
    monkeypatch.setenv("ARCHCOMPLETE_LOG_DIR", str(tmp_path / "logs"))
    url = "ftp://127.0.0.1:9/ds.zarr"
    res = runner.invoke(app, ["data", "build", "--procedural", "1", "--workers", "1", "--out", url])
    _one_line(res, rf"^error: store {re.escape(url)}: creating the store: .*the object store is unreachable")
    res = runner.invoke(app, ["train", "vqgan", "--data", url, "--out", str(tmp_path / "run")])
    _one_line(res, rf"^error: store {re.escape(url)}: reading: .*unreachable", "run the same command again")
    assert not (tmp_path / "run").exists()


def test_an_object_store_without_credentials_is_one_line(tmp_path, monkeypatch):
    """s3:// with no credentials anywhere: botocore raises NoCredentialsError before any request,
    which s3fs does not turn into an OSError, so it was a traceback from every command."""
    import s3fs

    for name in [k for k in os.environ if k.startswith("AWS_")] + ["ARCHCOMPLETE_STORAGE_OPTIONS"]:
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("AWS_EC2_METADATA_DISABLED", "true")            # no instance-metadata lookup
    monkeypatch.setenv("AWS_SHARED_CREDENTIALS_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("AWS_CONFIG_FILE", str(tmp_path / "none"))
    monkeypatch.setenv("ARCHCOMPLETE_LOG_DIR", str(tmp_path / "logs"))
    s3fs.S3FileSystem.clear_instance_cache()       # one made by an earlier test may hold credentials
    url = "s3://archcomplete-no-such-bucket/ds.zarr"
    for args in (["validate", url], ["train", "vqgan", "--data", url, "--out", str(tmp_path / "run")],
                 ["convert", f"{url}#0", "--out", str(tmp_path / "x.npz")]):
        res = runner.invoke(app, args)
        _one_line(res, r"no credentials for the object store were found \(set AWS_PROFILE")
    assert not (tmp_path / "run").exists() and not (tmp_path / "x.npz").exists()
    s3fs.S3FileSystem.clear_instance_cache()


def die(*args, **kwargs):
    """A shard task whose worker process dies (as under the OOM killer)."""
    os._exit(9)


def test_a_lost_dask_worker_is_one_line(tmp_path, monkeypatch):
    import dask

    from archcomplete.dataset import build
    from archcomplete.store.validate import validate_store

    monkeypatch.setenv("ARCHCOMPLETE_LOG_DIR", str(tmp_path / "logs"))
    monkeypatch.setattr(build, "build_shard", die)          # submitted by reference: the worker runs die()
    store = tmp_path / "ds.zarr"
    with dask.config.set({"distributed.scheduler.allowed-failures": 0}):
        res = runner.invoke(app, ["data", "build", "--procedural", "1", "--workers", "1", "--out", str(store)])
    _one_line(res, rf"^error: store {re.escape(str(store))}: shard 0: a Dask worker was lost", "resumes")
    assert any("not complete" in p for p in validate_store(store))


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    from conftest import build_store

    path = tmp_path_factory.mktemp("faults") / "ds.zarr"
    build_store(path, 1)
    return path


def test_a_checkpoint_that_cannot_be_written_keeps_the_last_good_one(mounts, store):
    """An 8 MB disk holds one 5 MB checkpoint but not a second beside it: the step-2 write
    fails, the step-1 checkpoint stays whole, and --resume continues from it."""
    from archcomplete.train.checkpoint import load_checkpoint

    small = mounts("small", "size=8m")
    run = small / "run"
    args = ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(run), "--max-steps", "2",
            "--ckpt-every", "1"]
    res = runner.invoke(app, args)
    _one_line(res, rf"^error: run {re.escape(str(run))}: writing the step-2 checkpoint: no space left on device",
              r"the last good checkpoint \(step 1\) is kept", "--resume")
    assert load_checkpoint(run / "checkpoint.pt", "upsampler")["step"] == 1
    assert sorted(p.name for p in run.iterdir()) == [".archcomplete.lock", "checkpoint.pt", "config.json",
                                                     "metrics.jsonl"]   # no .tmp
    mounts.remount(small, "size=40m")
    res = runner.invoke(app, args + ["--resume"])
    assert res.exit_code == 0, res.output
    assert load_checkpoint(run / "checkpoint.pt", "upsampler")["step"] == 2


def test_training_into_a_read_only_folder_is_one_line(mounts, store):
    ro = mounts("ro", "ro,size=1m")
    res = runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(ro / "run"),
                              "--max-steps", "1"])
    _one_line(res, rf"^error: run {re.escape(str(ro / 'run'))}: starting: read-only file system",
              "no checkpoint was written yet")


@pytest.fixture(scope="module")
def upsampler(store):
    run = store.parent / "up1"
    res = runner.invoke(app, ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(run),
                              "--max-steps", "1"])
    assert res.exit_code == 0, res.output
    return run


@pytest.mark.parametrize("options, cause", [("size=16k", "no space left on device"),
                                            ("ro,size=1m", "read-only file system")])
def test_detail_writing_zarr_to_a_full_or_read_only_disk_is_one_line(mounts, store, upsampler, options, cause):
    disk = mounts("disk", options)
    out = disk / "h128.zarr"
    res = runner.invoke(app, ["detail", f"{store}#0", "--upsamplers", str(upsampler), "--to", "128",
                              "--steps", "1", "--out", str(out)])
    if options.startswith("ro"):      # a place that takes no file is refused before the work (files.check_output_place)
        assert res.exit_code == 1 and res.stderr.strip() == (
            f"error: {out}: cannot be written: no file can be made in {out} ({disk}, the nearest folder of it that "
            "exists): Read-only file system; choose another output place"), res.output
        assert "level 64^3" not in res.stderr
    else:
        _one_line(res, rf"^error: detail {re.escape(str(out))}: writing the 128\^3 result: {cause}",
                  "nothing was left half-written", "run the same command again")
    assert list(disk.iterdir()) == []                        # no partial store, no temporary


def test_a_killed_trainer_is_one_line_naming_its_run_and_checkpoint(tmp_path, monkeypatch):
    from prefect.logging import disable_run_logger

    from archcomplete.faults import Fault
    from flows import launch as launch_mod

    suicide = [sys.executable, "-c", "import os, signal; print('step 1'); os.kill(os.getpid(), signal.SIGKILL)"]
    monkeypatch.setattr(launch_mod, "torchrun_command", lambda args, n=1: suicide)
    run = tmp_path / "run"
    with disable_run_logger(), pytest.raises(Fault) as info:
        launch_mod.launch(["upsampler", "--out", str(run)])
    assert str(info.value).startswith(f"run {run}: training: the training process was killed by SIGKILL; ")
    assert "no checkpoint was written yet" in str(info.value)
    # torchrun reports a killed worker in its output, exiting 1
    assert launch_mod.killed_by(1, ["...", "Signal 9 (SIGKILL) received by PID 4242"]) == "SIGKILL"
    assert launch_mod.killed_by(1, ["ValueError: bad"]) is None and launch_mod.killed_by(-15, []) == "SIGTERM"
    stopped = "error: run r: step 31: stopped by SIGINT; the step-31 checkpoint is saved: run the same command ..."
    assert launch_mod.killed_by(1, [stopped, ""]) == "SIGINT"   # a trainer that stopped at a checkpoint


@pytest.mark.parametrize("guarded", [True, False])
def test_a_trainer_whose_launcher_dies_outright_gets_the_sigterm_it_stops_on(tmp_path, guarded):
    """A flow run's process killed outright (SIGKILL after Prefect's grace period, the OOM
    killer) left its trainer running unsupervised. Started as ``launch`` starts it, through
    flows/stop_with_parent.py, the trainer gets SIGTERM when its launcher dies: the signal the
    engine stops on at a checkpoint. Without it (the second case) the trainer runs on."""
    import signal
    import time

    guard = Path(__file__).resolve().parents[1] / "flows" / "stop_with_parent.py"
    got = tmp_path / "got"
    trainer = ("import pathlib, signal, sys, time; "
               f"signal.signal(signal.SIGTERM, lambda *a: (pathlib.Path({str(got)!r}).write_text('SIGTERM'), "
               "sys.exit(0))); print('ready', flush=True); time.sleep(30)")
    cmd = [sys.executable, "-c", trainer]
    launcher = ("import os, subprocess, sys, time; "
                f"p = subprocess.Popen({([sys.executable, str(guard)] if guarded else []) + cmd!r}, "
                "env={**os.environ, 'ARCHCOMPLETE_LAUNCHER_PID': str(os.getpid())}, stdout=subprocess.PIPE, text=True); "
                "p.stdout.readline(); print(p.pid, flush=True); time.sleep(30)")
    proc = subprocess.Popen([sys.executable, "-c", launcher], stdout=subprocess.PIPE, text=True)
    child = int(proc.stdout.readline())          # the trainer is up and has its handler
    proc.kill()
    proc.wait()
    deadline = time.monotonic() + 10
    while guarded and not got.exists() and time.monotonic() < deadline:
        time.sleep(0.05)
    try:
        if guarded:
            assert got.read_text() == "SIGTERM"
        else:
            time.sleep(0.5)
            os.kill(child, 0)                     # still running, with no one reading its output
            assert not got.exists()
    finally:
        if not guarded:
            os.kill(child, signal.SIGKILL)


def test_causes_are_found_through_the_exception_chain():
    import errno

    from archcomplete.faults import Fault, cause_of, fault_context

    class KilledWorker(Exception):
        pass

    try:
        try:
            raise OSError(errno.ENOSPC, "No space left on device")
        except OSError as inner:
            raise RuntimeError("unexpected pos 704 vs 598") from inner     # as torch's writer reports it
    except RuntimeError as exc:
        assert cause_of(exc) == "no space left on device"
    assert cause_of(KilledWorker("shard-0")).startswith("a Dask worker was lost")
    from aiohttp.client_exceptions import ClientConnectorDNSError, ClientConnectorError

    assert issubclass(ClientConnectorDNSError, ClientConnectorError)   # named by its base class (a DNS failure)
    dns = ClientConnectorDNSError.__new__(ClientConnectorDNSError)
    assert cause_of(dns) == "the object store is unreachable"
    assert cause_of(ConnectionResetError()) .startswith("the object store is unreachable")
    assert cause_of(ValueError("a bug")) is None
    with pytest.raises(Fault, match=r"^store s: shard 3: permission denied \(x\); do this$"):
        with fault_context("store s", "shard 3", "do this"):
            raise PermissionError(errno.EACCES, "Permission denied", "x")
    with pytest.raises(ValueError):                              # not a fault: untouched
        with fault_context("store s", "shard 3", "do this"):
            raise ValueError("a bug")
    np.testing.assert_equal(cause_of(OSError(errno.EROFS, "ro")), "read-only file system")
