"""The flows under a real (temporary) Prefect server: the data build makes a valid store
and a second run takes every shard from the cache; the stage-1 flow trains both models."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")


@pytest.fixture(scope="module")
def harness(prefect_harness):
    """The session's Prefect test server (tests/conftest.py)."""


@pytest.mark.slow
def test_flow_builds_then_hits_the_cache(harness, tmp_path, monkeypatch):
    """A second run of the same build writes nothing, beside a training that reads the store;
    one that resumes a store not finalised takes every shard from the cache."""
    import zarr

    from archcomplete.store.hold import StoreHold
    from archcomplete.store.validate import validate_store
    from flows import data as flow_mod

    out = tmp_path / "ds.zarr"
    summary = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1)
    assert summary["complete"] and summary["houses_valid"] == 2
    assert validate_store(out) == []

    def must_not_run(*args, **kwargs):
        raise AssertionError("a shard was rebuilt although its cache entry is valid")

    monkeypatch.setattr(flow_mod.lib, "build_shard", must_not_run)
    with StoreHold(out, exclusive=False):    # a training reads it: a build of nothing runs beside it
        again = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1)
    assert {**again, "bytes_on_disk": 0} == {**summary, "bytes_on_disk": 0}   # with the summary's own bytes now
    zarr.open_group(str(out), mode="r+").attrs["complete"] = False     # as if its finalising had failed
    state = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1, return_state=True)
    assert state.is_completed(), state
    assert state.result()["houses_valid"] == 2 and validate_store(out) == []


@pytest.mark.slow
def test_flow_builds_its_shards_on_an_existing_dask_cluster(harness, tmp_path):
    """dask_address: every shard task submits its shard to that cluster (none built in the
    flow's own process), and the store is the same valid store."""
    from dask.distributed import Client

    from archcomplete.dataset.build import local_cluster
    from archcomplete.store.validate import validate_store
    from flows import data as flow_mod

    with local_cluster(1) as cluster, Client(cluster) as client:
        out = tmp_path / "ds.zarr"
        summary = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1,
                                      dask_address=cluster.scheduler_address)
        ran = client.run_on_scheduler(
            lambda dask_scheduler: {k: v.state_counts["memory"] for k, v in dask_scheduler.task_prefixes.items()})
    assert summary["complete"] and summary["houses_valid"] == 2
    assert validate_store(out) == []
    assert ran.get("build_shard") == 2, ran


@pytest.mark.slow
def test_stage1_flow_trains_encodes_and_trains_then_the_evaluate_flow_publishes_its_report(harness, store2, tmp_path):
    """One stage-1 flow run (VQGAN, encoding, transformer), then the evaluate flow on what it
    trained: a training subprocess costs ~6 s before its first step, so they share the runs."""
    import asyncio

    from prefect.client.orchestration import get_client

    from archcomplete.train.checkpoint import load_checkpoint
    from flows import evaluate as eval_flow
    from flows import train as train_flow

    store = store2
    runs = train_flow.train_stage1(str(store), str(tmp_path / "runs"), preset="tiny", vqgan_steps=2,
                                   transformer_steps=2)
    vq = load_checkpoint(tmp_path / "runs" / "vqgan" / "checkpoint.pt", "vqgan")
    gpt = load_checkpoint(tmp_path / "runs" / "transformer" / "checkpoint.pt", "transformer")
    assert vq["step"] == 2 and gpt["step"] == 2
    assert gpt["metadata"]["vqgan_run"] == str((tmp_path / "runs" / "vqgan").resolve())
    assert runs["transformer"].endswith("transformer")

    paths = eval_flow.evaluate(runs["transformer"], str(store), str(tmp_path / "eval"),
                               config={"samples": 2, "refs": 2, "points": 64, "completion_inputs": 1, "completions": 2})
    assert paths["markdown"].endswith("report.md")

    async def latest():
        async with get_client() as client:
            return await client.read_latest_artifacts()
    keys = {a.key for a in asyncio.run(latest())}
    assert {"evaluation-report", "evaluation-metrics"} <= keys


@pytest.mark.slow
def test_stage2_flow_trains_the_three_levels_in_parallel(harness, store1, tmp_path):
    from archcomplete.train.checkpoint import load_checkpoint
    from flows import train as train_flow

    store = store1
    runs = train_flow.train_stage2(str(store), str(tmp_path / "runs"), preset="tiny", steps=1)
    assert sorted(runs) == [1, 2, 3]
    for level, run in runs.items():
        state = load_checkpoint(f"{run}/checkpoint.pt", "upsampler")
        assert state["step"] == 1 and state["config"]["ddpm"]["level"] == level
        assert state["metadata"]["fine"] == f"l{8 << level}"


@pytest.mark.slow
def test_stage2_flow_fine_tunes_from_pretrained_or_a_runs_folder_with_overrides(harness, store1, tmp_path):
    """--init-from pretrained or a folder of the flow's own runs, and --overrides, reach every
    training the flow launches (and the run records them)."""
    from archcomplete.train.checkpoint import load_checkpoint
    from flows import train as train_flow

    (tmp_path / "o.yaml").write_text("ddpm: {lr: 3.0e-5}\n")
    first = train_flow.train_stage2(str(store1), str(tmp_path / "a"), preset="finetune", steps=1, levels=(1,),
                                    init_from="pretrained", overrides=str(tmp_path / "o.yaml"))
    state = load_checkpoint(f"{first[1]}/checkpoint.pt", "upsampler")
    assert state["init_from"]["spec"] == "pretrained" and state["config"]["ddpm"]["lr"] == 3.0e-5
    second = train_flow.train_stage2(str(store1), str(tmp_path / "b"), preset="finetune", steps=1, levels=(1,),
                                     init_from=str(tmp_path / "a"))
    state = load_checkpoint(f"{second[1]}/checkpoint.pt", "upsampler")
    assert state["init_from"]["path"] == str(tmp_path / "a" / "upsampler1" / "checkpoint.pt")
    assert state["config"]["ddpm"]["lr"] != 3.0e-5     # no overrides given this time


def test_the_train_flow_refuses_a_bad_start_before_anything_trains(tmp_path, monkeypatch):
    """A missing source run, a bad overrides file or the finetune preset without a source is
    one line before the first training starts (a stage-2 fault no longer waits for stage 1)."""
    from archcomplete.errors import InputError, OptionError
    from flows.train import Start

    monkeypatch.chdir(tmp_path)    # relative paths reach the trainings absolute: a task may run elsewhere
    assert Start("pretrained", "o.yaml").args("upsampler2") == ("--init-from", "pretrained", "--overrides",
                                                                str(tmp_path.resolve() / "o.yaml"))
    assert Start("runs").args("vqgan") == ("--init-from", str(tmp_path.resolve() / "runs" / "vqgan"))
    (tmp_path / "vqgan").mkdir()
    with pytest.raises(InputError, match=r"upsampler1"):
        Start(str(tmp_path)).check("tiny", ["upsampler1"])
    (tmp_path / "o.yaml").write_text("ddpm: {lrr: 1}\n")
    with pytest.raises(InputError, match=r"o.yaml: unknown setting ddpm.lrr"):
        Start(None, str(tmp_path / "o.yaml")).check("tiny", ["vqgan", "upsampler3"])
    with pytest.raises(OptionError, match=r"the finetune preset continues a trained run"):
        Start().check("finetune", ["vqgan"])
    Start("pretrained").check("finetune", ["vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3"])


@pytest.mark.slow
def test_torchrun_two_gloo_processes_from_the_flow(harness, store1, tmp_path):
    """A training task launched as `torchrun --nproc_per_node 2` (gloo on CPU) completes,
    both ranks trained (world size 2 in rank 0's metrics) and the metrics became artifacts."""
    import asyncio

    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey

    from archcomplete.train.checkpoint import load_checkpoint
    from flows import train as train_flow
    from flows.launch import read_metrics, torchrun_command

    assert torchrun_command(["vqgan"], 2)[1:4] == ["--standalone", "--nproc_per_node", "2"]
    store = store1
    runs = train_flow.train_stage2(str(store), str(tmp_path / "runs"), preset="tiny", steps=2, gpus=2, levels=(1,))
    state = load_checkpoint(f"{runs[1]}/checkpoint.pt", "upsampler")
    assert state["step"] == 2
    metrics = read_metrics(runs[1])
    assert metrics[-1]["step"] == 2 and metrics[-1]["world_size"] == 2

    async def artifact():
        async with get_client() as client:
            return await client.read_artifacts(artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=["upsampler1-metrics"])))
    found = asyncio.run(artifact())
    assert found
    latest = max(found, key=lambda a: a.created)   # earlier tests published this key too
    assert latest.type == "table"
    assert '"world_size": 2' in str(latest.data).replace("'", '"')


@pytest.mark.slow
def test_a_killed_training_step_is_retried_and_resumes_its_checkpoint(harness, store1, tmp_path):
    """The pipeline's training task, its subprocess killed (SIGKILL) once the step-4
    checkpoint is written: Prefect retries the task, the retry finds the run stamped with its
    own key and continues it with --resume (the records up to step 4 are the first attempt's),
    and the run ends at step 8 with every step's record once."""
    import threading
    import time

    import psutil
    from prefect import flow

    from archcomplete.train.checkpoint import load_checkpoint
    from flows.launch import read_metrics
    from flows.pipeline import KEY_FILE, train_model

    store = store1
    run = tmp_path / "upsampler1"
    killed, before = [], []

    def kill_at_the_first_checkpoint():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not killed:
            if (run / "checkpoint.pt").exists():
                for child in psutil.Process().children(recursive=True):
                    if "archcomplete.train" in " ".join(child.cmdline()):
                        child.kill()
                        killed.append(child.pid)
                before.extend(m for m in read_metrics(run) if m["step"] <= 4)
            time.sleep(0.05)

    @flow
    def one_step():
        return train_model("key-1", "upsampler1", ["upsampler", "--level", "1", "--data", str(store), "--preset",
                                                   "tiny", "--max-steps", "8", "--ckpt-every", "4", "--log-every", "1"],
                           str(run), threads=1, return_state=True)

    watcher = threading.Thread(target=kill_at_the_first_checkpoint, daemon=True)
    watcher.start()
    state = one_step()
    watcher.join(timeout=5)
    assert killed, "the training subprocess was never killed"
    assert state.is_completed(), state
    assert state.result()["metrics"]["step"] == 8
    assert (run / KEY_FILE).read_text() == "key-1"
    assert load_checkpoint(run / "checkpoint.pt", "upsampler")["step"] == 8
    after = read_metrics(run)
    assert [m["step"] for m in after] == list(range(1, 9))
    assert after[:4] == before   # continued from the checkpoint, not started again


def test_stage1_keeps_a_lane_of_its_own_so_the_transformer_never_waits_behind_a_level():
    from flows.pipeline import training_lane

    assert training_lane("vqgan", 2) == training_lane("transformer", 2) == ("stage1", 1)
    assert training_lane("upsampler1", 2) == training_lane("upsampler3", 2) == ("stage2", 1)
    assert training_lane("upsampler2", 4) == ("stage2", 3)
    assert training_lane("vqgan", 1) == training_lane("upsampler1", 1) == ("all", 1)
