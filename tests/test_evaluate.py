"""The evaluate command end to end on tiny runs, and shape completion's contract: the
observed tokens are kept exactly."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from typer.testing import CliRunner

from archcomplete.apps.completion import complete_tokens, keep_cells, observed_voxels
from archcomplete.cli import app
from archcomplete.dataset.build import BuildConfig, run_build
from archcomplete.models.transformer import GPTShape, MiniGPT

runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("evaluate")
    store = root / "ds.zarr"
    run_build([], store, 3, BuildConfig(houses_per_shard=3), workers=1)
    vq, gpt = root / "vq", root / "gpt"
    assert runner.invoke(app, ["train", "vqgan", "--data", str(store), "--out", str(vq), "--max-steps", "2"]).exit_code == 0
    assert runner.invoke(app, ["train", "transformer", "--data", str(store), "--vqgan", str(vq), "--out", str(gpt),
                               "--max-steps", "2"]).exit_code == 0
    return root, store, vq, gpt


def test_evaluate_writes_the_report_with_the_papers_tables(runs, tmp_path):
    _, store, vq, gpt = runs
    res = runner.invoke(app, ["evaluate", "--runs", f"{gpt},{vq}", "--data", str(store), "--out", str(tmp_path),
                              "--samples", "4", "--refs", "3", "--points", "128", "--completion-inputs", "2",
                              "--completions", "2"])
    assert res.exit_code == 0, res.output
    tables = json.loads((tmp_path / "tables.json").read_text())
    u = tables["unconditional"]
    assert u["refs"] == 3 and u["samples"] == 4 - tables["samples"]["empty"]
    assert 0 <= u["cov"] <= 1 and 0 <= u["nna"] <= 1 and u["mmd"] >= 0
    assert tables["completion"]["k"] == 2 and tables["reconstruction"]["houses"] == 3
    md = (tmp_path / "report.md").read_text()
    assert "COV (%)" in md and "UHD" in md and "TMD" in md
    html = (tmp_path / "report.html").read_text()
    assert "<table>" in html and "novelty.png" in md
    assert (tmp_path / "novelty.png").stat().st_size > 1000
    # the page stands alone: every figure is embedded, none is linked
    import base64
    import re

    embedded = re.findall(r'<img alt="([^"]+)" src="data:image/png;base64,([^"]+)"', html)
    views = sorted(p.stem for p in (tmp_path / "views").glob("*.npz"))   # the samples and completions in 3D
    assert [alt for alt, _ in embedded] == ["samples", "novelty", "pairs"] + [f"{v} preview" for v in views]
    assert html.count("<model-viewer ") == len(views) > 0
    assert base64.b64decode(embedded[1][1]) == (tmp_path / "novelty.png").read_bytes()


def test_evaluate_refuses_bad_runs_and_keep(runs, tmp_path):
    _, store, vq, _ = runs
    res = runner.invoke(app, ["evaluate", "--runs", str(vq), "--data", str(store), "--out", str(tmp_path)])
    assert res.exit_code != 0 and "must include a transformer run" in res.output
    res = runner.invoke(app, ["evaluate", "--runs", str(vq), "--data", str(store), "--out", str(tmp_path),
                              "--keep", "half-w"])
    assert res.exit_code != 0 and "--keep must be" in res.output
    res = runner.invoke(app, ["evaluate", "--runs", str(tmp_path / "nothing"), "--data", str(store)])
    assert res.exit_code != 0 and "no such checkpoint" in res.output


@pytest.mark.parametrize("keep", ["half-x", "half-y", "half-z", "0:2,3:8,1:4"])
def test_completion_keeps_the_observed_tokens_exactly(keep):
    torch.manual_seed(0)
    gpt = MiniGPT(GPTShape(n_layer=1, n_head=2, n_embd=32)).eval()
    tokens = torch.randint(0, 512, (512,))
    cells = keep_cells(keep)
    out = complete_tokens(gpt, tokens, cells, n=3, top_k=50, seed=1)
    flat = torch.from_numpy(cells.reshape(-1))
    assert out.shape == (3, 512)
    assert torch.equal(out[:, flat], tokens[flat].expand(3, -1))
    assert (out[:, ~flat] != tokens[~flat]).any()                 # the rest is sampled
    assert torch.equal(out, complete_tokens(gpt, tokens, cells, n=3, top_k=50, seed=1))   # reproducible


def test_keep_cells_and_observed_voxels():
    assert keep_cells("half-x")[:, :, :4].all() and not keep_cells("half-x")[:, :, 4:].any()
    assert keep_cells("half-z").reshape(-1)[:256].all() and not keep_cells("half-z").reshape(-1)[256:].any()
    with pytest.raises(ValueError, match="within 0:8"):
        keep_cells("0:9,0:8,0:8")
    occ = np.ones((64, 64, 64), bool)
    part = observed_voxels(occ, keep_cells("1:2,0:8,0:8"))
    assert part.sum() == 8 * 64 * 64 and part[8:16].all()
