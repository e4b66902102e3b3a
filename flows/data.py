"""The data-build flow: plan -> shards (ingest, augment, voxelise, pyramid; on Dask) ->
finalise -> validate.

Tasks work at shard granularity and return paths and small dicts, never arrays. A shard
task is cached on its inputs' content hashes, the config hash, the digest of the code the
build runs (``archcomplete.code_digest``: edit a function the build calls and the shards are
built again) and the store it writes (the store's creation time included, so a store made anew is rebuilt), and
retried on transient failure. With no ``PREFECT_API_URL`` Prefect runs a temporary local
server; with one, the flow reports to that server.

    python -m flows.data --procedural 20 --out dataset.zarr
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict
from pathlib import Path
from typing import Annotated, Optional

import typer
from prefect import flow, get_run_logger, task
from prefect.artifacts import create_table_artifact

from archcomplete.cli.common import SeedOpt, StoreHelp
from archcomplete.dataset import build as lib
from archcomplete.errors import OptionError
from archcomplete.store.hold import StoreHold
from archcomplete.store.location import Location
from flows.command import DaskOpt, WorkersOpt, run


def _shard_key(context, parameters) -> str:
    from archcomplete.store.zarr_store import creation_stamp

    raw = str(parameters["store"])
    store = raw if "://" in raw else str(Path(raw).resolve())
    created = creation_stamp(parameters["store"])   # a store made anew is rebuilt
    jobs = [[j.source, j.sha256, asdict(j.aug)] for j in parameters["jobs"]]
    blob = json.dumps([store, created, parameters["shard"], jobs, parameters["cfg"].hash(), lib.build_code_digest()])
    return "archcomplete-shard-" + hashlib.sha256(blob.encode()).hexdigest()


@task(name="plan-and-create-store")
def plan_store(jobs: list, out: str, cfg: lib.BuildConfig, overwrite: bool | str):
    store = lib.prepare_store(out, jobs, cfg, overwrite)
    return store, lib.shards_of(jobs, cfg.houses_per_shard)


@task(name="build-shard", retries=2, retry_delay_seconds=2, cache_key_fn=_shard_key, persist_result=True)
def build_shard(store: str, shard: int, jobs: list, cfg: lib.BuildConfig, dask_address: str | None) -> dict:
    """Ingest, augment, voxelise and crop one shard's houses (on Dask when given); a fault the
    user can act on (a full disk, a lost worker) is one line naming the store and the shard."""
    from archcomplete.errors import OptionError
    from archcomplete.faults import Fault, fault_context

    with fault_context(f"store {store}", f"shard {shard}", lib.RESUME_ADVICE):
        if dask_address:
            from dask.distributed import Client

            try:    # a Client that fails to connect leaves its loop thread to the garbage collector
                lib.check_scheduler(dask_address)
            except OptionError as exc:
                raise Fault(f"store {store}", f"shard {shard}", f"the Dask scheduler {dask_address} stopped answering",
                            lib.RESUME_ADVICE) from exc
            with Client(dask_address) as client:
                return client.submit(lib.build_shard, store, shard, jobs, cfg, pure=False).result()
        return lib.build_shard(store, shard, jobs, cfg)


@task(name="finalise-store")
def finalise(store: str, stats: list[dict]) -> dict:
    summary = lib.finalize_store(store, stats)
    rows = [{"what": k, "value": str(v)} for k, v in summary.items() if k != "failures"]
    create_table_artifact(key="dataset-build-summary", table=rows, description=f"dataset build of {store}")
    return summary


@task(name="validate-store")
def validate(store: str) -> str:
    from archcomplete.store.validate import validate_store

    problems = validate_store(store)
    if problems:
        raise ValueError(f"{store} is invalid: " + "; ".join(problems[:5]))
    return store


@task(name="trigger-retrain")
def trigger_retrain(deployment: str, store: str, parameters: dict) -> str:
    """Schedule a run of the retrain deployment (on its GPU pool) on the new store; returns
    the flow run's id without waiting for it."""
    from prefect.deployments import run_deployment

    run = run_deployment(name=deployment, parameters={**parameters, "data": store}, timeout=0,
                         as_subflow=False)
    get_run_logger().info("scheduled %s as flow run %s (%s)", deployment, run.name, run.id)
    return str(run.id)


@flow(name="data-build")
def data_build(sources: list[str] | None = None, out: str = "dataset.zarr", procedural: int = 0,
               augment: int = 1, seed: int = 0, houses_per_shard: int = 16, workers: int = 2,
               dask_address: str | None = None, overwrite: bool | str = False,
               retrain_deployment: str | None = None, retrain_parameters: dict | None = None) -> dict:
    """Build (or resume) the dataset store; returns the build summary. ``overwrite="changed"``
    replaces a store of other inputs and resumes one of the same. With ``retrain_deployment``
    (e.g. ``archcomplete-retrain/retrain``) a valid store then triggers that deployment."""
    cfg = lib.BuildConfig(augment=augment, seed=seed, houses_per_shard=houses_per_shard)
    if dask_address:    # one line now, not a retried timeout per shard once the store exists
        lib.check_scheduler(dask_address)
    jobs = lib.plan_build(list(sources or []), procedural, cfg)
    if not jobs:
        raise OptionError("nothing to build: give sources or procedural > 0")
    summary = lib.built_already(out, jobs, cfg, overwrite)    # beside the trainings that read it
    if summary is not None:
        store = Location(out).text
        get_run_logger().info("%s holds this build, whole: nothing to build", store)
    else:
        with StoreHold(out, exclusive=True) as hold:   # one writer, and no reader, while it is built
            store, shards = plan_store(jobs, out, cfg, overwrite)
            lib.hold_prepared(hold, store, jobs, cfg)
            summary = _build_and_finalise(store, shards, cfg, workers, dask_address)
    validate(store)
    if retrain_deployment:
        summary["retrain_flow_run"] = trigger_retrain(retrain_deployment, store, dict(retrain_parameters or {}))
    return summary


def _build_and_finalise(store: str, shards, cfg: lib.BuildConfig, workers: int, dask_address: str | None) -> dict:
    cluster = None
    if dask_address is None and workers > 1:
        cluster = lib.local_cluster(workers)
        dask_address = cluster.scheduler_address
    try:
        futures = [build_shard.submit(store, i, jobs, cfg, dask_address) for i, jobs in enumerate(shards)]
        stats = [f.result() for f in futures]
    finally:
        if cluster is not None:
            cluster.close()
    return finalise(store, stats)


def main(
    sources: Annotated[Optional[list[str]], typer.Argument(help="House files or folders (none needed with "
                                                                "--procedural).")] = None,
    out: Annotated[str, typer.Option("--out", help="The store to write. " + StoreHelp)] = "dataset.zarr",
    procedural: Annotated[int, typer.Option("--procedural", min=0, help="Add N procedural houses.")] = 0,
    augment: Annotated[int, typer.Option("--augment", min=1, help="K variants per house (variant 0 is as "
                                                                  "modelled).")] = 1,
    seed: SeedOpt = 0,
    houses_per_shard: Annotated[int, typer.Option("--houses-per-shard", min=1, help="Houses per shard (one writer "
                                                                                    "each).")] = 16,
    workers: WorkersOpt = 2, dask_address: DaskOpt = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace whatever store is at --out.")] = False,
    retrain_deployment: Annotated[Optional[str], typer.Option(
        "--retrain-deployment", help="Then trigger this deployment on the new store, e.g. "
                                     "archcomplete-retrain/retrain.")] = None,
) -> None:
    """Build (or resume) the dataset store as a Prefect flow; prints the build summary."""
    from archcomplete.geometry.ingest import house_sources

    # before a server and a flow start (whose failure Prefect logs with its traceback): a folder
    # without a house file, or nothing at all to build, is one line
    if not house_sources(sources or []) and not procedural:
        raise OptionError("nothing to build: give sources or procedural > 0")
    summary = data_build(list(sources or []), out, procedural, augment, seed, houses_per_shard, workers, dask_address,
                         overwrite, retrain_deployment)
    print(json.dumps({k: v for k, v in summary.items() if k != "failures"}, indent=1))


if __name__ == "__main__":
    run(main, "data")
