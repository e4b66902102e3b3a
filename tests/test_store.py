"""The dataset store: round trip against the schema, validation, Dask parity, resume."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest
import zarr

from archcomplete.apps.inputs import store_house
from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.errors import InputError
from archcomplete.geometry.procedural import generate_house
from archcomplete.geometry.voxelize import voxelize_parts
from archcomplete.store import open_dataset
from archcomplete.store.layout import array_specs
from archcomplete.store.validate import validate_store
from archcomplete.store.zarr_store import done_shards

CFG = BuildConfig(augment=2, houses_per_shard=2, seed=1)
N_PROCEDURAL = 3  # x 2 augmentations = 6 houses in 3 shards (each build of them costs ~10 s)


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    out = tmp_path_factory.mktemp("clean") / "ds.zarr"
    summary = run_build([], out, N_PROCEDURAL, CFG, workers=1)
    assert summary["complete"] and summary["houses_valid"] == 6 and summary["chunks_written"] == 600
    return out


def _contents(path):
    root = zarr.open_group(str(path), mode="r")
    arrays = {s.name: root[s.name][:] for s in array_specs()}
    markers = {p.name: {k: v for k, v in json.loads(p.read_text()).items() if k != "seconds"}
               for p in sorted((path / "_build").glob("shard_*.json"))}
    attrs = dict(root.attrs)
    return arrays, attrs, markers


def _assert_same(a, b):
    (arr_a, attrs_a, mk_a), (arr_b, attrs_b, mk_b) = _contents(a), _contents(b)
    for name in arr_a:
        assert np.array_equal(arr_a[name], arr_b[name]), name
    assert attrs_a == attrs_b
    assert mk_a == mk_b


def test_store_round_trip_against_the_schema(clean):
    assert validate_store(clean, sample=1000) == []
    ds = open_dataset(clean)
    assert ds["houses"].dims == ("house", "z", "y", "x") and ds.sizes["house"] == 6
    assert ds["l16"].shape == (600, 16, 16, 16) and ds["l64"].dtype == bool
    assert ds.attrs["voxel_size_m"]["l64"] == 0.09375 and ds.attrs["complete"] is True
    # house 2 is procedural house 1 as modelled (augmentation 0): its 64^3 grid is the voxeliser's
    assert ds["house_source"].values[2] == "procedural:1:1" and int(ds["house_aug_id"][2]) == 0
    parts, _ = generate_house(1, 1)
    expected = voxelize_parts(parts, 512, drop=CFG.drop).pooled(8).occ
    assert np.array_equal(ds["houses"][2].values, expected)
    assert (ds["chunk_house"].values == np.repeat(np.arange(6), 100)).all()
    # aug 1 is a rigid turn: same mass up to the jitter's re-pooling, and its transform is rigid
    t = ds["house_transform"].values[3]
    assert np.allclose(t[:3, :3] @ t[:3, :3].T, np.eye(3))


def test_two_workers_equal_one_worker_bit_for_bit(clean, tmp_path):
    out = tmp_path / "two.zarr"
    run_build([], out, N_PROCEDURAL, CFG, workers=2)
    _assert_same(clean, out)
    shard_files = sorted(p.relative_to(clean) for p in clean.rglob("*") if p.is_file() and "_build" not in str(p))
    for rel in shard_files:  # even the compressed bytes agree
        assert (clean / rel).read_bytes() == (out / rel).read_bytes(), rel


def test_killed_build_resumes_to_the_same_store(clean, tmp_path):
    out = tmp_path / "killed.zarr"
    cmd = [sys.executable, "-m", "archcomplete.cli", "data", "build", "--procedural", str(N_PROCEDURAL),
           "--augment", "2", "--seed", "1", "--houses-per-shard", "2", "--workers", "1", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if out.exists() and 1 <= len(done_shards(out)) < 3:
            break
        time.sleep(0.05)
    assert proc.poll() is None, "the build finished before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert len(done_shards(out)) < 3
    assert zarr.open_group(str(out)).attrs["complete"] is False
    assert validate_store(out) != []  # an unfinished store does not pass as complete
    # an analyst's view and a design taken from it: refused, not read as empty houses
    built = sorted(done_shards(out))
    total = N_PROCEDURAL * 2 // 2                               # 6 houses, 2 a shard
    with pytest.raises(InputError, match=f"its build has not finished \\({len(built)} of {total} shards built; "
                                         "the rest read as empty houses\\): run the same data build command"):
        open_dataset(out)
    partial = open_dataset(out, complete=False)
    assert partial.attrs["complete"] is False and bool(partial["house_valid"][2 * built[0]])
    unbuilt = 2 * min(set(range(total)) - set(built))           # the first house of a shard not marked complete
    with pytest.raises(InputError, match=f"#{unbuilt}: house {unbuilt} is not built yet"):
        store_house(out, unbuilt)
    assert store_house(out, 2 * built[0]).occ.any()
    summary = run_build([], out, N_PROCEDURAL, CFG, workers=1)
    assert summary["complete"]
    _assert_same(clean, out)


def test_a_store_of_other_inputs_is_not_overwritten(clean):
    from archcomplete.errors import InputError

    with pytest.raises(InputError, match="other inputs"):
        run_build([], clean, N_PROCEDURAL + 1, CFG, workers=1)


def test_overwrite_replaces_a_store_never_a_folder_of_other_files(clean, tmp_path):
    """--out naming the sources' own folder (or any folder of files) with --overwrite once
    deleted it; a build replaces only a store, and builds into an empty folder."""
    from archcomplete.errors import InputError

    sources = tmp_path / "houses"
    sources.mkdir()
    (sources / "house.glb").write_bytes(b"the user's only copy")
    for mode in (False, True, "changed"):
        with pytest.raises(InputError, match=r"houses: holds files that are not a Zarr store; a build replaces only"):
            run_build([sources], sources, 1, CFG, workers=1, overwrite=mode)
    assert [p.name for p in sources.iterdir()] == ["house.glb"] and (sources / "house.glb").read_bytes() == b"the user's only copy"
    (tmp_path / "afile").write_text("keep")
    with pytest.raises(InputError, match=r"afile: is a file, not a folder"):
        run_build([], tmp_path / "afile", 1, CFG, workers=1, overwrite=True)
    assert (tmp_path / "afile").read_text() == "keep"
    empty = tmp_path / "empty"
    empty.mkdir()
    assert run_build([], empty, 1, CFG, workers=1)["houses_valid"] == 2
    copy = tmp_path / "copy.zarr"
    shutil.copytree(clean, copy)
    assert run_build([], copy, 1, CFG, workers=1, overwrite=True)["houses_valid"] == 2   # a store is replaced


HOLD_STORE = """
import sys, time
from archcomplete.store.hold import StoreHold
with StoreHold(sys.argv[1], exclusive=sys.argv[2] == "build"):
    print("held", flush=True)
    time.sleep(60)
"""


def _holder(store, what):
    child = subprocess.Popen([sys.executable, "-c", HOLD_STORE, str(store), what], stdout=subprocess.PIPE, text=True)
    assert child.stdout is not None and child.stdout.readline().strip() == "held"
    return child


def test_a_store_in_use_is_never_replaced_under_its_user(clean, tmp_path):
    """An --overwrite beside a running build, or beside a training reading the store, deleted
    the store under it (a training then read another build's houses as the split it
    recorded); a training could read a store a build was writing. The store's folder is held:
    exclusively by a build, shared by trainings (archcomplete/store/hold.py: StoreHold)."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.dataset.build import hold_prepared, plan_build, prepare_store
    from archcomplete.errors import InputError
    from archcomplete.store.hold import StoreHold

    out = tmp_path / "ds.zarr"
    shutil.copytree(clean, out)
    built = run_build([], out, N_PROCEDURAL, CFG, workers=1)     # a build of nothing: the store's summary
    assert built["complete"] and built["houses_valid"] == 6 and built["chunks_written"] == 600
    shown: list[tuple[int, int]] = []

    def show(done, total):
        shown.append((done, total))
    for holder, refusal in (("train", "is in use by a training that reads it; wait for it to end, or build to "
                                      "another --out"),
                            ("build", "is in use by another data build; wait for it to end")):
        child = _holder(out, holder)
        try:
            for mode in (True, "changed", False):
                with pytest.raises(InputError, match=rf"ds.zarr: {refusal}"):
                    run_build([], out, N_PROCEDURAL + 1, CFG, workers=1, overwrite=mode)
            if holder == "build":
                with pytest.raises(InputError, match=r"ds.zarr: is being written by a data build; wait for it to end"):
                    with StoreHold(out, exclusive=False):
                        pass
                for model in (["vqgan"], ["upsampler", "--level", "1"]):   # the training commands hold it
                    res = CliRunner().invoke(app, ["train", *model, "--data", str(out), "--out", str(tmp_path / "run")])
                    assert res.exit_code == 1 and "is being written by a data build" in res.output, res.output
                    assert not (tmp_path / "run").exists()
                with pytest.raises(InputError, match=rf"ds.zarr: {refusal}"):     # nothing to build, yet refused
                    run_build([], out, N_PROCEDURAL, CFG, workers=1)
            else:
                with StoreHold(out, exclusive=False):   # trainings read it side by side
                    pass
                # the same build again has nothing to write: it runs beside the training, as the
                # data-build flow does (it was refused as "in use by a training")
                assert run_build([], out, N_PROCEDURAL, CFG, workers=1, progress=show) == built
                assert shown == [(3, 3)]     # every shard, as done
        finally:
            child.kill()
            child.wait()
        _assert_same(clean, out)   # untouched
    # the lock died with its holder: the store is replaced now
    assert run_build([], out, 1, CFG, workers=1, overwrite=True)["houses_valid"] == 2
    # a store another build put in place between this one's preparing and holding it is refused
    jobs_a, jobs_b = plan_build([], 1, CFG), plan_build([], 2, CFG)
    with StoreHold(tmp_path / "new.zarr", exclusive=True) as hold:
        store = prepare_store(tmp_path / "new.zarr", jobs_b, CFG)
        with pytest.raises(InputError, match="new.zarr: was replaced by another data build as this one began"):
            hold_prepared(hold, store, jobs_a, CFG)


@pytest.fixture()
def tampered(clean, tmp_path):
    out = tmp_path / "t.zarr"
    shutil.copytree(clean, out)
    return out


def test_validate_catches_a_wrong_dtype(tampered):
    root = zarr.open_group(str(tampered), mode="r+")
    old = root["house_aug_id"]
    root.create_array("house_aug_id", shape=old.shape, chunks=old.chunks, dtype="float64",
                      dimension_names=("house",), overwrite=True)
    problems = validate_store(tampered)
    assert any(p.startswith("arrays/house_aug_id/dtype") and "int32" in p for p in problems), problems


def test_validate_catches_a_missing_attribute(tampered):
    root = zarr.open_group(str(tampered), mode="r+")
    attrs = dict(root.attrs)
    del attrs["voxel_size_m"]
    root.attrs.clear()
    root.attrs.update(attrs)
    problems = validate_store(tampered)
    assert any("'voxel_size_m' is a required property" in p for p in problems), problems


def test_validate_catches_broken_containment(tampered):
    root = zarr.open_group(str(tampered), mode="r+")
    l32 = root["l32"][0:200]
    l64 = root["l64"][0:200]
    empty = np.argwhere(~l32[7])[0]  # an empty l32 voxel of chunk 7
    z, y, x = 2 * empty
    l64[7, z, y, x] = True
    root["l64"][0:200] = l64
    problems = validate_store(tampered, sample=10_000)
    assert any(p.startswith("l64: chunk 7") and "outside its subdivided l32" in p for p in problems), problems


def test_validate_all_reads_every_chunk_a_house_at_a_time_and_names_each_fault(tampered):
    """--all finds the chunk a sample can miss; the whole store is read a block at a time,
    each chunk checked against its house's window and its house's index."""
    from typer.testing import CliRunner

    from archcomplete.cli import app

    runner = CliRunner()
    root = zarr.open_group(str(tampered), mode="r+")
    l8 = root["l8"][400:500]
    l8[51][tuple(np.argwhere(~l8[51])[0])] = True     # mass added to l8: inside everything, unlike its house
    root["l8"][400:500] = l8
    l64, l32 = root["l64"][500:600], root["l32"][500:600]
    z, y, x = 2 * np.argwhere(~l32[17])[0]
    l64[17, z, y, x] = True                            # outside its subdivided l32 patch
    root["l64"][500:600] = l64
    owners = root["chunk_house"][:]
    owners[[3, 4]] = 6                                 # a seventh house, in a store of six
    root["chunk_house"][:] = owners
    counts = []
    problems = validate_store(tampered, sample=None, count=lambda what, done, total: counts.append((what, done, total)))
    assert problems == ["l64: chunk 517 (and 0 more) has mass outside its subdivided l32 patch",
                        "chunk_house: chunk 3 (and 1 more) names a house the store does not have (it has 6)",
                        "l8: chunk 451 differs from its house's 64^3 window"]
    assert counts[0] == ("checking chunks", 0, 600) and counts[-1] == ("checking chunks", 600, 600)
    assert len(counts) == 1 + 6                        # a house's 100 rows at a time
    counts.clear()
    validate_store(tampered, sample=60, count=lambda what, done, total: counts.append((what, done, total)))
    assert counts[-1] == ("checking chunks", 75, 75)   # three blocks of 25 rows
    res = runner.invoke(app, ["validate", str(tampered), "--all"])
    assert res.exit_code == 1 and "invalid: l8: chunk 451 differs from its house's 64^3 window" in res.stderr
    res = runner.invoke(app, ["validate", str(tampered), "--all", "--sample", "10"])
    assert res.exit_code == 2 and "--all reads every chunk and --sample some of them: give one" in res.stderr


def test_cli_build_records_a_bad_source_and_carries_on(tmp_path):
    bad = tmp_path / "broken.glb"
    bad.write_bytes(b"glTF not really")
    out = tmp_path / "ds.zarr"
    res = subprocess.run([sys.executable, "-m", "archcomplete.cli", "data", "build", str(bad), "--procedural", "1",
                          "--workers", "1", "--out", str(out)], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert f"error: {bad}: " in res.stderr and "houses written" in res.stdout
    assert "malloc" not in res.stderr  # no heap corruption reported as the workers exit
    root = zarr.open_group(str(out), mode="r")
    assert root["house_valid"][:].tolist() == [False, True]
    assert not root["houses"][0].any() and root["houses"][1].any()
    assert root.attrs["summary"]["failures"][0]["source"] == str(bad)
    assert validate_store(out) == []
    res = subprocess.run([sys.executable, "-m", "archcomplete.cli", "validate", str(out)], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0 and "valid" in res.stdout

    # every source failed: the store records why, and the command does not call that a success
    from typer.testing import CliRunner

    from archcomplete.cli import app

    only_bad = tmp_path / "bad.zarr"
    res = CliRunner().invoke(app, ["data", "build", str(bad), "--workers", "1", "--out", str(only_bad)])
    assert res.exit_code == 1, res.output
    assert res.stderr.splitlines()[-1] == (f"error: {only_bad}: no house was written: every source failed (above); "
                                           "fix them and build again with --replace-changed (the store records each "
                                           "failure)")
    assert zarr.open_group(str(only_bad), mode="r").attrs["summary"]["failures"][0]["source"] == str(bad)


def test_a_house_wider_than_the_design_space_is_not_stored_cut_off(tmp_path):
    """A 70 m building was voxelised into the 48 m cube and stored cut off at its faces with
    no word: a damaged training example. The build now records it as a failure, naming its
    span (--force keeps it, cropped), and the commands that take a design refuse it, pointing
    at voxelize, which writes the cropped grid with a note as before."""
    import trimesh
    from conftest import build_store
    from typer.testing import CliRunner

    from archcomplete.apps.inputs import load_voxel_input
    from archcomplete.cli import app
    from archcomplete.errors import InputError
    from archcomplete.geometry.ingest import IngestConfig

    hall = trimesh.creation.box((70.0, 10.0, 6.0))
    hall.apply_translation((35.0, 5.0, 3.0))
    hall.export(tmp_path / "hall.obj")
    reason = "hall.obj: spans 70.0 x 10.0 x 6.0 m, beyond the 48 m design space: what lies outside it would be cut off"
    summary = build_store(tmp_path / "ds.zarr", 1, BuildConfig(houses_per_shard=2), sources=[tmp_path / "hall.obj"])
    root = zarr.open_group(str(tmp_path / "ds.zarr"), mode="r")
    assert root["house_valid"][:].tolist() == [False, True]
    (failure,) = summary["failures"]
    assert reason.split(": ", 1)[1] + " (--force keeps it, cropped)" == failure["reason"]
    build_store(tmp_path / "forced.zarr", 0, BuildConfig(ingest=IngestConfig(force=True)), sources=[tmp_path / "hall.obj"])
    kept = zarr.open_group(str(tmp_path / "forced.zarr"), mode="r")["houses"][0]
    assert kept[:, :, 0].any() and kept[:, :, -1].any()                    # cut at both faces, as asked
    with pytest.raises(InputError, match=reason + "; archcomplete voxelize writes the cropped grid"):
        load_voxel_input(tmp_path / "hall.obj")
    res = CliRunner().invoke(app, ["reconstruct", str(tmp_path / "hall.obj"), "--out", str(tmp_path / "r.npz")])
    assert res.exit_code != 0 and reason in res.output and not (tmp_path / "r.npz").exists()
    res = CliRunner().invoke(app, ["voxelize", str(tmp_path / "hall.obj"), "--out", str(tmp_path / "vx")])
    assert res.exit_code == 0 and "geometry outside the 48 m cube was cropped" in res.output


def test_a_stored_house_that_lacks_what_its_file_holds_is_named_in_the_summary(tmp_path):
    """A house whose IFC has an element ifcopenshell cannot make is stored without it; the
    build kept no word of that. The store's summary lists it under warnings, and data build
    prints them; a house without warnings adds none."""
    from conftest import build_store, ifc_with_a_broken_wall
    from typer.testing import CliRunner

    from archcomplete.cli import app

    ifc = ifc_with_a_broken_wall(tmp_path / "walls.ifc")
    warning = "left out 1 element whose geometry could not be made: IfcWall North"
    summary = build_store(tmp_path / "ds.zarr", 1, BuildConfig(houses_per_shard=2), sources=[ifc])
    assert summary["warnings"] == [{"source": str(ifc), "warning": warning}] and not summary["failures"]
    assert zarr.open_group(str(tmp_path / "ds.zarr"), mode="r").attrs["summary"]["warnings"] == summary["warnings"]
    assert zarr.open_group(str(tmp_path / "ds.zarr"), mode="r")["house_valid"][:].tolist() == [True, True]
    res = CliRunner().invoke(app, ["data", "build", str(ifc), "--procedural", "0", "--out", str(tmp_path / "cli.zarr")])
    assert res.exit_code == 0 and f"{ifc}: {warning}" in res.stderr


def test_build_on_an_existing_scheduler_by_address(clean, tmp_path):
    from archcomplete.dataset.build import local_cluster

    with local_cluster(1) as cluster:
        out = tmp_path / "remote.zarr"
        run_build([], out, N_PROCEDURAL, CFG, dask_address=cluster.scheduler_address)
    _assert_same(clean, out)


def test_a_scheduler_address_that_is_wrong_or_silent_is_refused_in_one_line_before_the_store_exists(tmp_path, monkeypatch):
    """A mistyped --dask-address ended in Dask's traceback, and one where nothing listened in
    "the connection to a Dask worker or scheduler was lost" 30 s later; both after the store
    was made. The data-build flow would have tried each shard three times. Each refusal also
    left a failed Client's event-loop thread behind, which the garbage collector closed later
    from another thread: that stalled the next cluster's start past Dask's 10 s."""
    import socket
    import threading

    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.dataset.build import connect_scheduler
    from archcomplete.errors import OptionError
    from archcomplete.faults import Fault
    from flows.data import build_shard, data_build

    out = tmp_path / "ds.zarr"
    threads = set(threading.enumerate())
    res = CliRunner().invoke(app, ["data", "build", "--procedural", "1", "--dask-address", "127.0.0.1", "--out", str(out)])
    assert res.exit_code == 2 and res.stderr.strip().splitlines() == [
        "error: Dask scheduler 127.0.0.1: missing port number in address '127.0.0.1' "
        "(an address reads tcp://HOST:PORT)"], res.stderr
    with pytest.raises(OptionError, match="unknown address scheme 'http'"):
        data_build.fn(out=str(out), procedural=1, dask_address="http://127.0.0.1:8787")
    assert not out.exists()
    with socket.socket() as s:           # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(OptionError, match=rf"tcp://127.0.0.1:{port}: nothing answered there within 1 s; start"):
        connect_scheduler(f"tcp://127.0.0.1:{port}", timeout_s=1)
    monkeypatch.setattr("archcomplete.dataset.build.SCHEDULER_TIMEOUT_S", 1)
    with pytest.raises(Fault) as fault:        # a shard of the flow's, once the scheduler has gone
        build_shard.fn(str(out), 0, [], CFG, f"tcp://127.0.0.1:{port}")
    assert str(fault.value) == (f"store {out}: shard 0: the Dask scheduler tcp://127.0.0.1:{port} stopped answering; "
                                "fix that (free space, permissions, the connection) and run the same command again: "
                                "the build resumes at the first shard not written")
    assert [t.name for t in set(threading.enumerate()) - threads] == []


def test_a_tls_scheduler_is_asked_with_the_certificates_in_dasks_config():
    """The bare check asked a tls:// scheduler without the certificates a Client takes from
    Dask's config, and one with none configured ended in Dask's TypeError traceback."""
    import dask
    from distributed import LocalCluster
    from distributed.security import Security

    from archcomplete.dataset.build import check_scheduler
    from archcomplete.errors import OptionError

    sec = Security.temporary()
    with LocalCluster(n_workers=0, processes=False, security=sec, host="127.0.0.1", dashboard_address=None) as cluster:
        address = cluster.scheduler_address
        assert address.startswith("tls://")
        with pytest.raises(OptionError, match=r"a tls:// scheduler needs this client's certificates in Dask's config"):
            check_scheduler(address, timeout_s=5)
        with dask.config.set({"distributed.comm.tls.ca-file": sec.tls_ca_file,
                              "distributed.comm.tls.client.cert": sec.tls_client_cert,
                              "distributed.comm.tls.client.key": sec.tls_client_key}):
            check_scheduler(address, timeout_s=5)


def test_two_build_clusters_at_once_listen_on_loopback_only_and_not_on_8787():
    """The scheduler of a build's cluster serves HTTP even without a dashboard: on 8787 it made
    a second build beside the first warn that the port was taken."""
    import warnings

    import psutil

    from archcomplete.dataset.build import local_cluster

    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        with local_cluster(1), local_cluster(1):
            listening = [c.laddr for c in psutil.Process().net_connections(kind="inet") if c.status == psutil.CONN_LISTEN]
    assert not [w for w in caught if "already in use" in str(w.message)], [str(w.message) for w in caught]
    assert len(listening) >= 4                       # two schedulers: their comms and their HTTP
    assert {a.ip for a in listening} == {"127.0.0.1"} and 8787 not in {a.port for a in listening}


def test_validate_checks_a_detail_result_against_its_own_schema(tmp_path):
    """`validate OUT.zarr` on a detail result said "attributes: 'voxel_size_m' is a required
    property": it was held to the dataset store's schema."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.store.detail import validate_detail, write_detail

    occ = np.zeros((128, 128, 128), bool)
    occ[0:10, 20:90, 30:60] = True
    meta = {"upsamplers": ["a", "b"], "fusion": "average", "seed": 0, "levels": []}
    out = write_detail(VoxelGrid.design(occ), tmp_path / "d.zarr", "house.npz", meta)
    res = CliRunner().invoke(app, ["validate", str(out)])
    assert res.exit_code == 0 and res.stdout.strip() == f"{out}: valid", res.output
    root = zarr.open_group(str(out), mode="r+")
    root.attrs.update({"mass_voxels": int(occ.sum()) + 1, "pitch_m": 0.75})
    del root.attrs["fusion"]
    assert validate_detail(out) == [
        "attributes: 'fusion' is a required property",
        "attributes: pitch_m 0.75, but a 128^3 grid over 48 m has 0.375 m voxels",
        f"attributes: mass_voxels {int(occ.sum()) + 1}, but occupancy holds {int(occ.sum())}"]
    res = CliRunner().invoke(app, ["validate", str(out)])
    assert res.exit_code == 1 and res.stderr.splitlines()[0] == "invalid: attributes: 'fusion' is a required property"
    # one house of a store, as the applications take it: "invalid: ...: no such store" before
    res = CliRunner().invoke(app, ["validate", f"{out}#3"])
    assert res.exit_code == 2 and res.stderr.strip() == (f"error: {out}#3 names house 3 of {out}; validate checks a "
                                                         f"whole store: archcomplete validate {out}"), res.output


def test_a_build_beyond_one_store_is_refused_before_it_plans(tmp_path, monkeypatch):
    """--procedural 100000000 --augment 1000 planned 10^11 houses in memory, without end."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.dataset.build import MAX_HOUSES, plan_build
    from archcomplete.errors import OptionError

    start = time.monotonic()
    res = CliRunner().invoke(app, ["data", "build", "--procedural", "100000000", "--augment", "1000",
                                   "--out", str(tmp_path / "big.zarr")])
    assert res.exit_code == 2 and "a build of 100,000,000,000 houses (100,000,000 sources x 1000 variants) is more " \
                                  "than one store holds (200,000" in " ".join(res.output.split()), res.output
    assert time.monotonic() - start < 30 and not (tmp_path / "big.zarr").exists()
    assert MAX_HOUSES == 200_000
    monkeypatch.setattr("archcomplete.dataset.build.MAX_HOUSES", 10)
    assert len(plan_build([], 5, BuildConfig(augment=2))) == 10    # the limit itself is planned, one more is not
    with pytest.raises(OptionError, match="a build of 12 houses"):
        plan_build([], 6, BuildConfig(augment=2))


def test_a_store_copied_in_part_or_damaged_fails_validation(clean, tmp_path):
    """Zarr reads a missing chunk as fill values: a store copied in part (an interrupted rsync)
    validated and trained on houses without mass. A chunk that does not decode raised a raw
    codec error from validation, and so from every training's check."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.errors import InputError

    part = tmp_path / "part.zarr"
    shutil.copytree(clean, part)
    (part / "houses" / "c" / "2" / "0" / "0" / "0").unlink()      # shard 2's houses
    (part / "l32" / "c" / "1" / "0" / "0" / "0").unlink()
    assert validate_store(part) == [
        "houses: the stored data of shard(s) [2] is missing although the shard holds valid houses: the store was "
        "copied or written in part; copy it again, or build it again (data build --overwrite)",
        "l32: the stored data of shard(s) [1] is missing although the shard holds valid houses: the store was "
        "copied or written in part; copy it again, or build it again (data build --overwrite)"]
    damaged = tmp_path / "damaged.zarr"
    shutil.copytree(clean, damaged)
    shard = damaged / "houses" / "c" / "1" / "0" / "0" / "0"        # houses 2 and 3
    raw = bytearray(shard.read_bytes())
    raw[: len(raw) // 2] = b"\xff" * (len(raw) // 2)
    shard.write_bytes(bytes(raw))
    problems = validate_store(damaged, sample=1000)
    assert len(problems) == 1 and problems[0].startswith(f"{damaged}: a sampled chunk cannot be decoded ("), problems
    assert problems[0].endswith("the store is damaged; build it again (data build --overwrite) or restore a copy")
    from archcomplete.train.data import StoreHouses

    houses = StoreHouses(damaged, validate=False)      # what a training reads, past the sampled check
    assert houses[0].sum() > 0
    with pytest.raises(InputError, match=r"damaged.zarr: house row 2 cannot be decoded \(.*\): the store is damaged"):
        houses[2]
    res = CliRunner().invoke(app, ["convert", f"{part}#4", "--out", str(tmp_path / "h.npz")])
    assert res.exit_code == 1 and "part.zarr#4: a valid house without mass: its stored data is missing" in \
        " ".join(res.output.split()), res.output


def test_a_folder_or_file_given_as_a_store_says_which_in_words(tmp_path):
    """A results folder or an npz given as a store read "not a Zarr store (GroupNotFoundError:
    No group found in store 'x' at path '')"."""
    from typer.testing import CliRunner

    from archcomplete.cli import app

    (tmp_path / "samples").mkdir()
    (tmp_path / "samples" / "sample_000.npz").write_bytes(b"PK")
    said = {tmp_path / "samples": "not a Zarr store (no zarr.json)",
            tmp_path / "samples" / "sample_000.npz": "is a file (.npz), not a Zarr store (a store is a folder "
                                                     "holding zarr.json)"}
    for place, why in said.items():
        for args in (["validate", str(place)], ["train", "vqgan", "--data", str(place), "--out", str(tmp_path / "r")]):
            res = CliRunner().invoke(app, args)
            assert res.exit_code == 1 and res.output.strip().endswith(f"{place}: {why}"), (args, res.output)
    assert not (tmp_path / "r").exists()
