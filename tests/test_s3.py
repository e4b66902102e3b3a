"""A dataset store on a real S3 server: moto's server mode on 127.0.0.1, reached by s3fs (and by
the build's Dask workers and the training subprocesses) through the environment exactly as
deploy/README.md §10 documents it: AWS_ACCESS_KEY_ID / AWS_SECRET_ACCESS_KEY for the keys,
AWS_DEFAULT_REGION, and AWS_ENDPOINT_URL=http://127.0.0.1:PORT for the endpoint (botocore reads
it; nothing in the project names the server). A 3-house build into a bucket on 2 workers is
killed midway and resumed, validates, equals the same build on local disk array for array,
trains a tiny VQGAN, feeds the pipeline's retrain, and reads back as the analysts' docs say."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

pytest.importorskip("s3fs", reason="s3:// stores need s3fs (pip install -e '.[dev]')")
pytest.importorskip("moto.server", reason="the S3 server is moto's (pip install -e '.[dev]')")

from conftest import build_store, store_arrays, store_markers  # noqa: E402

from archcomplete.cli import app  # noqa: E402
from archcomplete.dataset.build import BuildConfig  # noqa: E402
from archcomplete.store.location import Location  # noqa: E402
from archcomplete.store.zarr_store import done_shards, open_root  # noqa: E402

N = 3
CFG = BuildConfig(houses_per_shard=1)          # 3 shards
BUCKET = "archcomplete-test"
URL = f"s3://{BUCKET}/ds.zarr"
runner = CliRunner()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def s3(tmp_path_factory):
    """moto's S3 server on a free loopback port, the AWS variables pointing at it, one bucket."""
    port = _free_port()
    server = subprocess.Popen([sys.executable, "-c", "from moto.server import main; main()", "-H", "127.0.0.1",
                               "-p", str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    endpoint = f"http://127.0.0.1:{port}"
    deadline = time.time() + 60
    while True:
        try:
            urllib.request.urlopen(f"{endpoint}/moto-api/", timeout=2)
            break
        except OSError:
            if time.time() > deadline or server.poll() is not None:
                server.kill()
                pytest.fail("moto's S3 server did not start")
            time.sleep(0.2)
    mp = pytest.MonkeyPatch()
    for var in ("AWS_PROFILE", "AWS_SESSION_TOKEN", "ARCHCOMPLETE_STORAGE_OPTIONS", "FSSPEC_S3"):
        mp.delenv(var, raising=False)
    mp.setenv("AWS_ACCESS_KEY_ID", "testing")
    mp.setenv("AWS_SECRET_ACCESS_KEY", "testing")
    mp.setenv("AWS_DEFAULT_REGION", "us-east-1")
    mp.setenv("AWS_ENDPOINT_URL", endpoint)                      # the endpoint: botocore's own variable
    mp.setenv("NO_PROXY", "127.0.0.1")
    import s3fs

    s3fs.S3FileSystem.clear_instance_cache()
    s3fs.S3FileSystem().mkdir(BUCKET)
    yield endpoint
    mp.undo()
    s3fs.S3FileSystem.clear_instance_cache()
    server.terminate()
    server.wait(10)


@pytest.fixture(scope="module")
def built(s3, tmp_path_factory):
    """The same build on local disk and, killed midway and resumed, in the bucket."""
    local = tmp_path_factory.mktemp("local") / "ds.zarr"
    assert build_store(local, N, CFG)["complete"]
    cmd = [sys.executable, "-m", "archcomplete.cli", "data", "build", "--procedural", str(N), "--houses-per-shard", "1",
           "--workers", "2", "--out", URL]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240
    done: set[int] = set()
    while time.time() < deadline and proc.poll() is None:
        if Location(URL).has("_build/plan.json"):
            done = done_shards(URL)
            if 1 <= len(done) < N:
                break
        time.sleep(0.1)
    assert proc.poll() is None, "the build finished (or failed) before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    before = {s: Location(URL).read_text(f"_build/shard_{s:05d}.json") for s in done_shards(URL)}
    assert 1 <= len(before) < N and open_root(URL).attrs["complete"] is False
    res = runner.invoke(app, ["validate", URL])
    assert res.exit_code == 1, res.output                        # an unfinished store does not pass
    resumed = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    return local, before


def test_a_build_into_a_bucket_that_does_not_exist_is_one_line_and_creates_nothing(s3):
    """A build creates stores, never buckets: a mistyped bucket is named in one line, before
    any house is voxelised, and no bucket appears."""
    import s3fs

    res = runner.invoke(app, ["data", "build", "--procedural", "1", "--out", "s3://no-such-bucket/ds.zarr"])
    assert res.exit_code == 1, res.output
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == [
        "error: s3://no-such-bucket/ds.zarr: its bucket no-such-bucket does not exist (create it first; a build "
        "creates stores, not buckets)"]
    assert "Traceback" not in res.output
    assert not s3fs.S3FileSystem().exists("no-such-bucket") and s3fs.S3FileSystem().exists(BUCKET)


def test_overwrite_never_removes_objects_that_are_not_a_store(s3):
    """The bucket's other data under --out's prefix is not a store: --overwrite keeps it."""
    import s3fs

    fs = s3fs.S3FileSystem()
    fs.pipe(f"{BUCKET}/reports/summary.csv", b"someone's data")
    res = runner.invoke(app, ["data", "build", "--procedural", "1", "--overwrite", "--out", f"s3://{BUCKET}/reports"])
    assert res.exit_code == 1, res.output
    assert [ln for ln in res.stderr.splitlines() if ln.strip()] == [
        f"error: s3://{BUCKET}/reports: holds files that are not a Zarr store; a build replaces only a store (with "
        "--overwrite): choose another --out, or empty it yourself"]
    assert fs.cat(f"{BUCKET}/reports/summary.csv") == b"someone's data" and fs.ls(f"{BUCKET}/reports") == [
        f"{BUCKET}/reports/summary.csv"]


@pytest.mark.slow
def test_a_killed_build_in_a_bucket_resumes_validates_and_equals_the_local_build(built):
    local, before = built
    assert done_shards(URL) == set(range(N))
    for s, text in before.items():                               # shards done before the kill were not redone
        assert Location(URL).read_text(f"_build/shard_{s:05d}.json") == text
    res = runner.invoke(app, ["validate", URL])
    assert res.exit_code == 0 and f"{URL}: valid" in res.stdout, res.output
    a, b = store_arrays(local), store_arrays(URL)
    for name in a:
        assert a[name].dtype == b[name].dtype and np.array_equal(a[name], b[name]), name
    assert a["houses"].any() and a["l64"].any()
    assert dict(open_root(local).attrs) == dict(open_root(URL).attrs)
    assert store_markers(local) == store_markers(URL)
    # nothing went to a local folder named after the URL
    assert not Path("s3:").exists() and not Path(BUCKET).exists()


@pytest.mark.slow
def test_the_bucket_reads_back_as_the_docs_say(built):
    """storage_schemas/README.md, "Stores on object storage": open_dataset, then xarray with
    the same storage options, then Zarr directly."""
    import xarray as xr
    import zarr

    from archcomplete.store import open_dataset

    local, _ = built
    lazy = open_dataset(URL)
    plain = xr.open_zarr(URL, consolidated=False, zarr_format=3, storage_options={"anon": False})
    group = zarr.open_group(URL, mode="r", storage_options={"anon": False})
    ref = open_dataset(local)
    for name in ("houses", "l8", "l64", "chunk_origin_zyx", "house_origin_m"):
        assert np.array_equal(lazy[name].values, ref[name].values), name
        assert np.array_equal(plain[name].values, ref[name].values), name
        assert np.array_equal(group[name][:], ref[name].values), name
    assert lazy["houses"].dims == ("house", "z", "y", "x") and lazy.sizes["house"] == N


@pytest.mark.slow
def test_the_pipelines_retrain_runs_from_the_bucket(built, prefect_harness, tmp_path):
    from archcomplete.train.checkpoint import load_checkpoint
    from flows.launch import read_metrics
    from flows.pipeline import retrain

    out = tmp_path / "retrain"
    result = retrain(URL, str(out), preset="tiny", levels=[1], parallel=1, designs=0, detail_to=None,
                     steps={"vqgan": 2, "transformer": 2, "upsampler1": 1},
                     evaluation={"samples": 2, "refs": 2, "points": 64, "completion_inputs": 1,
                                 "completions": 2, "upsampler_patches": 2, "heldout_houses": 1})
    assert result["data"] == URL
    assert [r["step"] for r in result["steps"]] == ["train-vqgan", "encode-dataset", "train-transformer",
                                                    "train-upsampler1", "evaluate-models"]
    for name, steps in (("vqgan", 2), ("transformer", 2), ("upsampler1", 1)):   # each trained from the bucket
        assert load_checkpoint(out / "runs" / name / "checkpoint.pt")["step"] == steps, name
        assert read_metrics(out / "runs" / name)[-1]["step"] == steps, name
    tables = json.loads((out / "evaluation" / "tables.json").read_text())
    assert tables["store"] == URL and tables["reconstruction"]["houses"] == 2
    assert (out / "evaluation" / "report.html").exists() and (out / "pipeline.json").exists()
