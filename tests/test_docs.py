"""docs/reading-outputs.md runs as written: every ```python block, in order, in one namespace,
against a small output folder laid out like the pipeline's (a 2-house store, a 3-step VQGAN,
a 2-step transformer with its tokens, a small evaluation, designs, a 256^3 detail store and a
pipeline.json), and the numbers the blocks compute agree with the store read directly."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

DOC = Path(__file__).resolve().parents[1] / "docs" / "reading-outputs.md"
VOXEL_M3 = 0.75 ** 3


def python_blocks(text: str) -> list[str]:
    return re.findall(r"^```python\n(.*?)^```", text, flags=re.S | re.M)


@pytest.fixture(scope="module")
def out(tmp_path_factory) -> Path:
    import torch
    import zarr
    from conftest import build_store

    from archcomplete.apps.designs import write_results
    from archcomplete.dataset.build import BuildConfig
    from archcomplete.evaluate.report import write_report
    from archcomplete.evaluate.suite import EvalConfig, evaluate_models
    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.store.detail import write_detail
    from archcomplete.train.config import preset
    from archcomplete.train.engine import train
    from archcomplete.train.transformer import transformer_recipe
    from archcomplete.train.vqgan import vqgan_recipe

    OUT = tmp_path_factory.mktemp("demo")
    store = OUT / "dataset.zarr"
    build_store(store, 2, BuildConfig(houses_per_shard=1))
    runs = OUT / "runs"
    train(vqgan_recipe(str(store)), preset("vqgan", "tiny").replace(max_steps=3, log_every=1, ckpt_every=3),
          runs / "vqgan", progress=False)
    train(transformer_recipe(str(store), str(runs / "vqgan"), str(runs / "transformer")),
          preset("transformer", "tiny").replace(max_steps=2, log_every=1, ckpt_every=2), runs / "transformer",
          progress=False)
    tables = evaluate_models(runs / "transformer", store, OUT / "evaluation",
                             EvalConfig(samples=4, refs=2, points=256, completion_inputs=1, completions=2, top_k=20))
    write_report(tables, OUT / "evaluation")
    # designs: the store's houses stand in for samples (a 2-step transformer samples noise)
    houses = zarr.open_group(store, mode="r")["houses"][:]
    tokens = torch.from_numpy(np.load(runs / "transformer" / "tokens.npy"))
    write_results(list(houses), tokens, OUT / "designs", "sample", {"run": str(runs / "transformer"), "seed": 0},
                  exports=(".png",), sidecar_name="samples.json", ifc=True)
    # a detail store of sample_000 by plain subdivision (64^3 -> 256^3), as write_results writes it
    fine = houses[0].repeat(4, 0).repeat(4, 1).repeat(4, 2)
    write_detail(VoxelGrid(fine, np.zeros(3), 48 / 256), OUT / "designs" / "sample_000_256.zarr",
                 str(OUT / "designs" / "sample_000.npz"),
                 {"upsamplers": [], "fusion": "average", "seed": 0, "levels": []})
    # pipeline.json in the shape flows/pipeline.py's publish step writes it
    steps = [{"step": name, "key": f"{i:064x}", "state": "Completed", "cached": False, "seconds": 1.0}
             for i, name in enumerate(["train-vqgan", "encode-dataset", "train-transformer", "evaluate-models"])]
    (OUT / "pipeline.json").write_text(json.dumps({"out": str(OUT), "evaluation": {}, "steps": steps}, indent=1))
    return OUT


@pytest.mark.slow
def test_every_python_block_runs_and_computes_the_right_numbers(out, tmp_path, monkeypatch):
    import zarr

    text = DOC.read_text()
    assert (DOC.parent / "../storage_schemas/README.md").resolve().is_file()
    blocks = python_blocks(text)
    assert len(blocks) >= 9
    monkeypatch.setenv("ARCHCOMPLETE_OUT", str(out))
    monkeypatch.chdir(tmp_path)                       # the loss plot lands here
    ns: dict = {"__name__": "reading_outputs"}
    for i, block in enumerate(blocks):
        exec(compile(block, f"{DOC.name} python block {i + 1}", "exec"), ns)

    root = zarr.open_group(out / "dataset.zarr", mode="r")
    houses = root["houses"][:]
    mass = houses.sum(axis=(1, 2, 3))
    assert ns["OUT"] == out and list(ns["valid"]) == [0, 1]
    assert list(ns["steps"].index) == ["train-vqgan", "encode-dataset", "train-transformer", "evaluate-models"]

    # voxels to metres, for house 0
    k = np.flatnonzero(houses[0].any(axis=(1, 2)))
    assert ns["height_m"] == pytest.approx((k.max() + 1) * 0.75) and 2 < ns["height_m"] < 48
    assert ns["in_source"].shape == (mass[0], 3)
    assert np.allclose(ns["in_source"].min(axis=0), root["house_origin_m"][0] + ns["centres"].min(axis=0))

    # worked example 1: per-storey volumes add up to each house's mass x 0.75^3, and to the dataset's
    table, dataset_m3 = ns["table"], ns["dataset_m3"]
    assert np.allclose(table.sum(axis=1).to_numpy(), mass * VOXEL_M3)
    assert dataset_m3.sum() == pytest.approx(mass.sum() * VOXEL_M3)
    bands = houses.reshape(2, 16, 4, 64, 64).sum(axis=(2, 3, 4)) * VOXEL_M3
    assert np.allclose(ns["per_storey"].values, bands)
    assert np.allclose(dataset_m3.to_numpy(), bands.sum(axis=0))
    assert list(table.columns) == [3.0 * b for b in range(16) if bands[:, b].sum() > 0]
    assert len(ns["as_modelled"]) == 2                # augment = 1: every row is as modelled

    # designs (the store's houses) and the run folders
    assert [r["mass_m3"] for r in ns["rows"]] == pytest.approx(list(mass * VOXEL_M3))
    assert ns["state"]["step"] == 3 and ns["run_config"]["max_steps"] == 3
    assert ns["tokens"].shape == (2, 512) and 1 <= ns["codes_in_use"] <= 512

    # worked example 2: three logged steps, and the plot
    assert list(ns["metrics"].index) == [1, 2, 3] and np.isfinite(ns["metrics"]["loss"]).all()
    assert (tmp_path / "vqgan_loss.png").stat().st_size > 0

    # evaluation tables
    assert ns["tables"]["reconstruction"]["houses"] == 2

    # the design as IFC: its storeys, elements and provenance; voxelised back, the design
    assert ns["storey_m"]["Level 0"] == 0.0 and ns["design"]["Application"] == "sample"
    assert ns["design"]["MassVoxels"] == mass[0] and ns["elements"].sum() >= 3
    assert ns["ifc_back"].occ.sum() == mass[0]

    # worked example 3: the 256^3 subdivision of house 0 has house 0's band volumes and height
    assert ns["R"] == 256 and ns["slab"] == 64
    assert np.allclose(ns["detail_m3"], bands[0])
    assert (ns["top_layer"] + 1) * ns["d_pitch"] == pytest.approx(ns["height_m"])
