"""The data-build flow under a real (temporary) Prefect server: it builds a valid store,
and a second run takes every shard from the cache."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")


@pytest.fixture(scope="module")
def harness(tmp_path_factory):
    home = tmp_path_factory.mktemp("prefect-home")
    os.environ["PREFECT_HOME"] = str(home)
    from prefect.testing.utilities import prefect_test_harness

    with prefect_test_harness(server_startup_timeout=120):
        yield


def test_flow_builds_then_hits_the_cache(harness, tmp_path, monkeypatch):
    from flows import data as flow_mod
    from archcomplete.store.validate import validate_store

    out = tmp_path / "ds.zarr"
    summary = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1)
    assert summary["complete"] and summary["houses_valid"] == 2
    assert validate_store(out) == []

    def must_not_run(*args, **kwargs):
        raise AssertionError("a shard was rebuilt although its cache entry is valid")

    monkeypatch.setattr(flow_mod.lib, "build_shard", must_not_run)
    state = flow_mod.data_build(out=str(out), procedural=2, houses_per_shard=1, workers=1, return_state=True)
    assert state.is_completed(), state
    assert state.result()["houses_valid"] == 2
