"""Shared fixtures: the real third-party files in ../shared/realdata, and box builders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import trimesh

from archcomplete.geometry.part import Part

REPO = Path(__file__).resolve().parents[1]
REALDATA = REPO.parent / "shared" / "realdata"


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


def tiny_runs(root: Path, houses: int, holdout: int = 0) -> tuple[Path, Path, Path, Path]:
    """(store, VQGAN run, transformer run, level-1 upsampler run) of ``houses`` procedural
    houses, trained a step or two with the tiny presets (every run with ``--holdout``)."""
    from typer.testing import CliRunner

    from archcomplete.cli import app
    from archcomplete.dataset.build import BuildConfig, run_build

    store = root / "ds.zarr"
    run_build([], store, houses, BuildConfig(houses_per_shard=houses), workers=1)
    vq, gpt, up = root / "vq", root / "gpt", root / "up1"
    held = ["--holdout", str(holdout)]
    for args in (["train", "vqgan", "--data", str(store), "--out", str(vq), "--max-steps", "2", *held],
                 ["train", "transformer", "--data", str(store), "--vqgan", str(vq), "--out", str(gpt),
                  "--max-steps", "2", *held],
                 ["train", "upsampler", "--level", "1", "--data", str(store), "--out", str(up), "--max-steps", "1",
                  *held]):
        res = CliRunner().invoke(app, args)
        assert res.exit_code == 0, res.output
    return store, vq, gpt, up
