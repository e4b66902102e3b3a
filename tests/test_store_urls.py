"""The dataset store at fsspec URLs (file://, memory://; s3:// without s3fs is refused in one
line), and the build's "replace only a changed plan" mode."""

from __future__ import annotations

import importlib.util
import pickle
import shutil
import sys

import fsspec
import numpy as np
import pytest
import torch
import zarr
from conftest import build_store, store_arrays, store_markers
from typer.testing import CliRunner

from archcomplete.cli import app
from archcomplete.dataset.build import BuildConfig, plan_build, prepare_store, run_build
from archcomplete.errors import InputError
from archcomplete.store import open_dataset
from archcomplete.store.location import Location, is_url
from archcomplete.store.validate import validate_store
from archcomplete.store.zarr_store import PLAN_FILE, create_store, creation_stamp, done_shards, open_root
from archcomplete.train.data import StoreHouses, StorePatchPairs

CFG = BuildConfig(houses_per_shard=1)
N = 2   # procedural houses: 2 shards
runner = CliRunner()


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The same build at a local path and at a file:// URL."""
    base = tmp_path_factory.mktemp("urls")
    path = base / "local.zarr"
    url = (base / "remote.zarr").as_uri()   # file:///.../remote.zarr
    assert build_store(path, N, CFG)["complete"]
    summary = run_build([], url, N, CFG, workers=1)
    assert summary["complete"] and summary["houses_valid"] == N and summary["bytes_on_disk"] > 0
    return path, url




def _mtimes(folder) -> dict[str, int]:
    return {p.name: p.stat().st_mtime_ns for p in sorted(folder.glob("_build/*.json"))}


def test_a_build_at_a_file_url_validates_and_equals_the_local_build(built):
    path, url = built
    assert is_url(url) and not (path.parent / "s3:").exists()
    assert validate_store(url, sample=1000) == []
    a, b = store_arrays(path), store_arrays(url)
    for name in a:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name
    assert a["houses"].any() and a["l64"].any()
    assert dict(open_root(path).attrs) == dict(open_root(url).attrs)
    assert store_markers(path) == store_markers(url) and set(store_markers(url)) == {0, 1}
    assert Location(url).has(PLAN_FILE) and not list(path.parent.glob("*.creating"))
    res = runner.invoke(app, ["validate", url])
    assert res.exit_code == 0 and f"{url}: valid" in res.stdout, res.output


def test_a_url_store_missing_an_object_fails_validation(built, tmp_path):
    """A store uploaded in part: the listing of a URL store finds the missing object too."""
    import shutil
    from pathlib import Path
    from urllib.parse import urlparse

    _, url = built
    copy = tmp_path / "part.zarr"
    shutil.copytree(Path(urlparse(url).path), copy)
    (copy / "house_source" / "c" / "1").unlink()
    assert validate_store(copy.as_uri()) == [
        "house_source: the stored data of shard(s) [1] is missing although the shard holds valid houses: the store "
        "was copied or written in part; copy it again, or build it again (data build --overwrite)"]


def test_readers_take_the_url(built):
    path, url = built
    ds = open_dataset(url)
    assert ds["houses"].dims == ("house", "z", "y", "x") and ds.sizes["house"] == N
    assert np.array_equal(ds["l16"][:100].values, open_dataset(path)["l16"][:100].values)
    h_url, h_path = StoreHouses(url), StoreHouses(path)
    assert h_url.path == url and len(h_url) == len(h_path) == N
    assert torch.equal(h_url[0], h_path[0]) and h_url[0].sum() > 0
    again = pickle.loads(pickle.dumps(h_url))   # what a spawn DataLoader worker receives
    assert again._houses is None and torch.equal(again[1], h_path[1])
    p_url, p_path = StorePatchPairs(url, 3), StorePatchPairs(path, 3)
    assert len(p_url) == len(p_path) == N * 100
    for t_url, t_path in zip(p_url[5], p_path[5]):
        assert torch.equal(t_url, t_path)
    from archcomplete.apps.inputs import load_voxel_input

    assert np.array_equal(load_voxel_input(f"{url}#1").occ, load_voxel_input(f"{path}#1").occ)


def test_readers_on_a_memory_store_and_no_build_there(built):
    path, _ = built
    fs = fsspec.filesystem("memory")
    fs.put(str(path), "/copied.zarr", recursive=True)
    try:
        url = "memory://copied.zarr"
        assert validate_store(url) == []
        assert torch.equal(StoreHouses(url)[0], StoreHouses(path)[0])
        assert open_dataset(url).sizes["chunk"] == N * 100
        assert done_shards(url) == {0, 1}
        # the build's Dask workers are other processes, which cannot see this process's memory
        with pytest.raises(InputError, match="memory:// store lives in one process"):
            run_build([], "memory://built.zarr", 1, CFG, workers=1)
        assert not fs.exists("/built.zarr")
    finally:
        fs.rm("/copied.zarr", recursive=True)


@pytest.fixture
def without_s3fs(monkeypatch):
    """s3fs as if not installed (the dev extras install it): its import fails, and fsspec
    forgets the class it may have loaded already."""
    monkeypatch.setitem(sys.modules, "s3fs", None)
    for proto in ("s3", "s3a"):
        monkeypatch.delitem(sys.modules["fsspec.registry"]._registry, proto, raising=False)


def test_s3_without_s3fs_is_one_clear_line(without_s3fs, tmp_path):
    assert importlib.util.find_spec("s3fs") is None or sys.modules["s3fs"] is None
    url = "s3://bucket/ds.zarr"
    for call in (lambda: validate_store(url), lambda: StoreHouses(url), lambda: open_dataset(url)):
        with pytest.raises(InputError) as err:
            call()
        msg = str(err.value)
        assert msg.startswith(f"{url}: ") and "pip install s3fs" in msg and "\n" not in msg
    for args in (["validate", url], ["data", "build", "--procedural", "1", "--workers", "1", "--out", url],
                 ["train", "vqgan", "--data", url, "--out", str(tmp_path / "run")]):
        res = runner.invoke(app, args)
        lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
        assert res.exit_code == 1 and len(lines) == 1, (args, res.output)
        assert lines[0].startswith(f"error: {url}: ") and "s3fs" in lines[0], lines
    res = runner.invoke(app, ["validate", "nosuchfs://bucket/ds.zarr"])
    assert res.exit_code == 1 and "no fsspec filesystem knows nosuchfs://" in res.stderr


@pytest.fixture(params=["path", "url"])
def copy(request, built, tmp_path):
    """A copy of the built store, at a path or at a file:// URL; (store, its folder)."""
    src = built[0] if request.param == "path" else Location(built[1]).root
    folder = tmp_path / "copy.zarr"
    shutil.copytree(src, folder)
    return (folder if request.param == "path" else folder.as_uri()), folder


def test_replace_changed_resumes_the_same_plan_and_replaces_another(copy):
    store, folder = copy
    before, stamp = _mtimes(folder), creation_stamp(store)
    houses = store_arrays(store)["houses"]
    summary = run_build([], store, N, CFG, workers=1, overwrite="changed")
    assert summary["complete"] and _mtimes(folder) == before   # nothing rebuilt, not even the plan
    assert creation_stamp(store) == stamp != ""
    assert np.array_equal(store_arrays(store)["houses"], houses)
    with pytest.raises(InputError, match="other inputs"):   # the default still refuses another plan
        run_build([], store, 1, CFG, workers=1)
    summary = run_build([], store, 1, CFG, workers=1, overwrite="changed")
    assert summary["complete"] and open_root(store).attrs["n_houses"] == 1 and creation_stamp(store) != stamp
    assert done_shards(store) == {0} and validate_store(store) == []
    assert np.array_equal(store_arrays(store)["houses"], houses[:1])   # procedural house 0 again
    with pytest.raises(ValueError, match="overwrite must be"):
        run_build([], store, 1, CFG, workers=1, overwrite="sometimes")


def test_cli_replace_changed(copy):
    store, folder = copy
    before = _mtimes(folder)
    args = ["data", "build", "--procedural", str(N), "--houses-per-shard", "1", "--workers", "1", "--out", str(store)]
    res = runner.invoke(app, [*args, "--replace-changed"])
    assert res.exit_code == 0, res.output
    assert _mtimes(folder) == before
    res = runner.invoke(app, [*args, "--replace-changed", "--overwrite"])
    assert res.exit_code == 2 and "exclude each other" in res.stderr


def test_an_interrupted_creation_at_a_url_is_redone_and_a_foreign_group_refused(tmp_path):
    jobs = plan_build([], 1, CFG)
    url = (tmp_path / "cut.zarr").as_uri()
    zarr.open_group(url, mode="w-", storage_options={"auto_mkdir": True})   # cut before its attributes
    create_store(url + "-2", 1, 1, {"schema_name": "archcomplete.dataset"})  # cut before its plan
    for store in (url, url + "-2"):
        for overwrite in (False, "changed"):
            assert prepare_store(store, jobs, CFG, overwrite) == store
            assert Location(store).has(PLAN_FILE) and open_root(store).attrs["plan_hash"]
            assert done_shards(store) == set()
            Location(store).fs.rm_file(Location(store).root + "/" + PLAN_FILE)   # cut again
    other = (tmp_path / "other.zarr").as_uri()
    zarr.open_group(other, mode="w-", storage_options={"auto_mkdir": True}).attrs.update({"schema_name": "theirs"})
    for overwrite in (False, "changed"):
        with pytest.raises(InputError, match="not an archcomplete.dataset store"):
            prepare_store(other, jobs, CFG, overwrite)
    assert prepare_store(other, jobs, CFG, True) == other and open_root(other).attrs["n_houses"] == 1


def test_only_a_bucket_the_store_says_is_missing_is_refused():
    """require_bucket asks for the bucket's info: 'not found' is a missing bucket (one line); no
    right to ask lets the build go on; an unreachable store stays that fault, not 'missing'
    (s3fs's exists() answers False to all three)."""
    from archcomplete.faults import cause_of

    class Asked:
        def __init__(self, error):
            self.error, self.asked = error, []

        def info(self, path):
            self.asked.append(path)
            if self.error:
                raise self.error

    loc = Location("memory://bucket/ds.zarr")
    loc.text, loc.root = "s3://my-bucket/ds.zarr", "my-bucket/ds.zarr"     # a bucketed URL, no server
    for error, outcome in ((FileNotFoundError("Not Found"), "missing"), (PermissionError("Forbidden"), "passes"),
                           (None, "passes"), (ConnectionRefusedError(111, "refused"), "unreachable")):
        loc.fs = Asked(error)
        if outcome == "missing":
            with pytest.raises(InputError, match="its bucket my-bucket does not exist"):
                loc.require_bucket()
        elif outcome == "unreachable":
            with pytest.raises(ConnectionRefusedError) as exc:
                loc.require_bucket()
            assert "unreachable" in cause_of(exc.value)
        else:
            loc.require_bucket()
        assert loc.fs.asked == ["my-bucket"]
    local = Location("memory://bucket/ds.zarr")    # memory:// has no buckets: nothing is asked
    local.fs = Asked(FileNotFoundError("x"))
    local.require_bucket()
    assert local.fs.asked == []
