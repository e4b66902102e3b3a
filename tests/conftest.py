"""Shared fixtures: the real third-party files in ../shared/realdata, box builders, and the
stores, tiny runs and Prefect test server that several modules share (built once a session)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh

from archcomplete.geometry.part import Part

REPO = Path(__file__).resolve().parents[1]
REALDATA = REPO.parent / "shared" / "realdata"

if os.environ.get("PYTEST_XDIST_WORKER"):   # under pytest-xdist: one torch thread per worker process
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    torch.set_num_threads(1)


def pytest_collection_modifyitems(session, config, items):
    """The modules that hold a test marked slow run first, then the others by their number of
    tests, most first; each module's tests kept together (so a module's fixtures are made
    once). pytest-xdist hands the modules out in this order (``pytest_xdist_make_scheduler``
    below turns off its own reordering, by test count alone, which put the two one-test
    quality checks of about 55 s each last): a minutes-long test at the end of the list ran
    alone while the other worker sat idle, about 100 s of the suite's wall time on 2 cores."""
    from collections import Counter

    slow = {item.module.__name__ for item in items if item.get_closest_marker("slow")}
    size = Counter(item.module.__name__ for item in items)

    def rank(item) -> tuple[int, int]:
        module = item.module.__name__
        return (0, 0) if module in slow else (1, -size[module])

    items.sort(key=rank)   # stable: the order within a module stays


# modules whose tests share a session fixture that costs ~25 s a worker (the Prefect test
# server): under ``--dist loadscope`` they are one scope, so one worker starts it once
SHARED_SCOPES = {"tests/test_flows.py": "prefect-server", "tests/test_s3.py": "prefect-server"}


def pytest_xdist_make_scheduler(config, log):
    """``--dist loadscope`` (the README's test command), with the modules of SHARED_SCOPES run
    by one worker: pytest-xdist makes session fixtures once per worker, not once a session."""
    if config.getvalue("dist") != "loadscope":
        return None
    from xdist.scheduler import LoadScopeScheduling

    config.option.loadscopereorder = False       # the order pytest_collection_modifyitems made

    class SharedScopes(LoadScopeScheduling):
        def _split_scope(self, nodeid: str) -> str:
            scope = super()._split_scope(nodeid)
            return SHARED_SCOPES.get(scope, scope)

    return SharedScopes(config, log)


def benchmark(name: str):
    """The script ``benchmarks/NAME.py`` as a module: a test that checks a benchmark's claim in
    short runs the benchmark's own code."""
    import importlib.util
    import sys

    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, REPO / "benchmarks" / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        sys.modules[name] = module
    return sys.modules[name]


@pytest.fixture(scope="session")
def realdata() -> Path:
    if not REALDATA.is_dir():
        pytest.skip(f"real data folder {REALDATA} is absent (it lives in ../shared beside the checkout)")
    return REALDATA


def box(x0, y0, z0, x1, y1, z1) -> trimesh.Trimesh:
    m = trimesh.creation.box(extents=[x1 - x0, y1 - y0, z1 - z0])
    m.apply_translation([(x0 + x1) / 2, (y0 + y1) / 2, (z0 + z1) / 2])
    return m


def box_part(x0, y0, z0, x1, y1, z1, label="wall", name=None) -> Part:
    return Part(box(x0, y0, z0, x1, y1, z1), label, name or f"{label}_box")


def count_covering(lo: float, hi: float) -> int:
    """Voxels (unit cells) whose open interior meets [lo, hi]."""
    return int(np.ceil(hi) - np.floor(lo))


def store_arrays(store) -> dict[str, np.ndarray]:
    """Every array of a dataset store (a path or a URL), read whole."""
    from archcomplete.store.layout import array_specs
    from archcomplete.store.location import Location

    root = Location(store).open_group("r")
    return {s.name: root[s.name][:] for s in array_specs()}


def store_markers(store) -> dict[int, dict]:
    """The store's shard completion markers, without their timings."""
    import json

    from archcomplete.store.location import Location
    from archcomplete.store.zarr_store import done_shards

    loc = Location(store)
    return {s: {k: v for k, v in json.loads(loc.read_text(f"_build/shard_{s:05d}.json")).items() if k != "seconds"}
            for s in sorted(done_shards(store))}


# -- shared stores and tiny runs -------------------------------------------------------------
# Built once per test session and only read by the tests that take them (a test that writes
# makes its own store or run under tmp_path): a store of N procedural houses (seed 0, one shard,
# one variant each), and tiny runs trained a step or two on the 2-house store with the CLI, as
# a user would train them.
_WARM_CLUSTER: list = []    # the session's one Dask cluster for the stores a test only reads


def build_store(out, houses: int, cfg=None, sources=()) -> dict:
    """``run_build`` of ``houses`` procedural houses (and ``sources``) on one Dask worker
    process kept warm for the session: a fresh LocalCluster costs ~4 s per build (a process
    start, its imports, numba's cache), more than a few houses take. For the stores and runs
    a test only needs, not for the tests of the build itself, which start their own."""
    from archcomplete.dataset.build import BuildConfig, local_cluster, run_build

    if not _WARM_CLUSTER:
        _WARM_CLUSTER.append(local_cluster(1))
    cfg = cfg or BuildConfig(houses_per_shard=max(1, houses))
    return run_build(list(sources), out, houses, cfg, dask_address=_WARM_CLUSTER[0].scheduler_address)


@pytest.fixture(scope="session", autouse=True)
def _close_warm_cluster():
    yield
    while _WARM_CLUSTER:
        _WARM_CLUSTER.pop().close()


def _procedural_store(root: Path, houses: int) -> Path:
    store = root / "ds.zarr"
    build_store(store, houses)
    return store


@pytest.fixture(scope="session")
def store2(tmp_path_factory) -> Path:
    """The store of procedural houses 0 and 1."""
    return _procedural_store(tmp_path_factory.mktemp("store2"), 2)


@pytest.fixture(scope="session")
def store3(tmp_path_factory) -> Path:
    """The store of procedural houses 0, 1 and 2."""
    return _procedural_store(tmp_path_factory.mktemp("store3"), 3)


def train_cli(*args: str) -> None:
    """``archcomplete train ...`` in this process, asserting it succeeds."""
    from typer.testing import CliRunner

    from archcomplete.cli import app

    res = CliRunner().invoke(app, ["train", *map(str, args)])
    assert res.exit_code == 0, res.output


@pytest.fixture(scope="session")
def tiny_stage1(store2, tmp_path_factory) -> tuple[Path, Path]:
    """(VQGAN run, transformer run) on ``store2``: 2 steps each of the tiny presets."""
    root = tmp_path_factory.mktemp("tiny-stage1")
    vq, gpt = root / "vq", root / "gpt"
    train_cli("vqgan", "--data", store2, "--out", vq, "--max-steps", "2")
    train_cli("transformer", "--data", store2, "--vqgan", vq, "--out", gpt, "--max-steps", "2")
    return vq, gpt


@pytest.fixture(scope="session")
def tiny_upsamplers(store2, tmp_path_factory) -> list[Path]:
    """The runs of stage-2 levels 1, 2 and 3 on ``store2``: 2 steps each of the tiny presets."""
    root = tmp_path_factory.mktemp("tiny-stage2")
    runs = []
    for level in (1, 2, 3):
        run = root / f"up{level}"
        train_cli("upsampler", "--level", str(level), "--data", store2, "--out", run, "--max-steps", "2")
        runs.append(run)
    return runs


@pytest.fixture(scope="session")
def store1(tmp_path_factory) -> Path:
    """The store of procedural house 0."""
    return _procedural_store(tmp_path_factory.mktemp("store1"), 1)


@pytest.fixture(scope="session")
def prefect_harness(tmp_path_factory):
    """One temporary Prefect server (and database) for every flow test of the session: starting
    one costs ~11 s. Its own PREFECT_HOME; analytics off (no network)."""
    import os

    mp = pytest.MonkeyPatch()
    mp.setenv("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    mp.setenv("DO_NOT_TRACK", "1")
    mp.setenv("PREFECT_HOME", str(tmp_path_factory.mktemp("prefect-home")))
    os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
    from prefect.testing.utilities import prefect_test_harness

    try:
        with prefect_test_harness(server_startup_timeout=120):
            yield
    finally:
        mp.undo()


def tiny_runs(root: Path, houses: int, holdout: int = 0) -> tuple[Path, Path, Path, Path]:
    """(store, VQGAN run, transformer run, level-1 upsampler run) of ``houses`` procedural
    houses, trained a step or two with the tiny presets (every run with ``--holdout``): for
    tests that need runs of their own (other houses, a held-out split)."""
    store = _procedural_store(root, houses)
    vq, gpt, up = root / "vq", root / "gpt", root / "up1"
    held = ["--holdout", str(holdout)]
    train_cli("vqgan", "--data", store, "--out", vq, "--max-steps", "2", *held)
    train_cli("transformer", "--data", store, "--vqgan", vq, "--out", gpt, "--max-steps", "2", *held)
    train_cli("upsampler", "--level", "1", "--data", store, "--out", up, "--max-steps", "1", *held)
    return store, vq, gpt, up


def ifc_with_a_broken_wall(path: Path) -> Path:
    """An IFC4 house of two 10 x 0.3 x 3 m walls, South and North, North extruded by 0 m:
    ifcopenshell's geometry iterator cannot make it and leaves it out."""
    import ifcopenshell
    import ifcopenshell.api

    f = ifcopenshell.file(schema="IFC4")
    project = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcProject", name="P")
    ifcopenshell.api.run("unit.assign_unit", f)
    model = ifcopenshell.api.run("context.add_context", f, context_type="Model")
    body = ifcopenshell.api.run("context.add_context", f, context_type="Model", context_identifier="Body",
                                target_view="MODEL_VIEW", parent=model)
    storey = project
    for cls in ("IfcSite", "IfcBuilding", "IfcBuildingStorey"):
        child = ifcopenshell.api.run("root.create_entity", f, ifc_class=cls, name=cls)
        ifcopenshell.api.run("aggregate.assign_object", f, products=[child], relating_object=storey)
        storey = child
    for name in ("South", "North"):
        wall = ifcopenshell.api.run("root.create_entity", f, ifc_class="IfcWall", name=name)
        rep = ifcopenshell.api.run("geometry.add_wall_representation", f, context=body, length=10, height=3,
                                   thickness=0.3)
        ifcopenshell.api.run("geometry.assign_representation", f, product=wall, representation=rep)
        ifcopenshell.api.run("geometry.edit_object_placement", f, product=wall)
        ifcopenshell.api.run("spatial.assign_container", f, products=[wall], relating_structure=storey)
    f.by_type("IfcExtrudedAreaSolid")[-1].Depth = 0.0                      # North can no longer be made
    f.write(str(path))
    return path
