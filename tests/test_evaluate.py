"""The evaluate command end to end on tiny runs, and shape completion's contract: the
observed tokens are kept exactly."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from conftest import build_store
from typer.testing import CliRunner

from archcomplete.apps.completion import complete_tokens, keep_cells, observed_voxels
from archcomplete.cli import app
from archcomplete.dataset.build import BuildConfig
from archcomplete.models.transformer import GPTShape, MiniGPT

runner = CliRunner()


@pytest.fixture(scope="module")
def runs(tmp_path_factory, store3):
    root = tmp_path_factory.mktemp("evaluate")
    store = store3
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
    assert u["refs"] == 3 and u["samples"] == 4 and u["empty"] == tables["samples"]["empty"]   # empties counted
    assert 0 <= u["cov"] <= 1 and 0 <= u["nna"] <= 1 and u["mmd"] >= 0
    assert tables["completion"]["k"] == 2 and tables["reconstruction"]["houses"] == 3
    md = (tmp_path / "report.md").read_text()
    assert "COV (%)" in md and "MMD" in md
    # no house is unseen (trained without --holdout): Table 2 says why it is not measured, not a row of dashes
    assert "No house of this store is unseen by both the transformer and its VQGAN" in md and "| – | – |" not in md
    # 1-NNA beside what one distribution scores at 4 samples against 3 references (not 50 %)
    assert u["nna_ideal"] == pytest.approx(18 / 42) and " | 42.86 |" in md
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


def test_novelty_searches_the_store_the_transformer_trained_on(runs, store2, tmp_path):
    """Runs of the 3-house store evaluated on the 2-house one: their split's rows (0, 1, 2) are
    rows of the other store (indexing this one with them once failed with a zarr
    BoundsCheckError); novelty searches that store while it is at hand, and says why not
    when it is not."""
    import dataclasses
    from types import SimpleNamespace

    from archcomplete.evaluate.suite import _training_houses
    from archcomplete.store.zarr_store import store_fingerprint
    from archcomplete.train.split import run_split

    _, store, vq, gpt = runs
    res = runner.invoke(app, ["evaluate", "--runs", f"{gpt},{vq}", "--data", str(store2), "--out", str(tmp_path),
                              "--samples", "2", "--refs", "2", "--points", "64", "--completion-inputs", "1",
                              "--completions", "2"])
    assert res.exit_code == 0, res.output
    novelty = json.loads((tmp_path / "tables.json").read_text())["novelty"]
    assert novelty["training_houses"] == 3 and set(novelty["nearest_row"]) <= {0, 1, 2}
    assert novelty["training_set"] == f"the transformer's training houses (in {store})"
    assert "; completion not measured" in res.stdout     # houses 0 and 1 are the runs' own sources
    reconstruction = json.loads((tmp_path / "tables.json").read_text())["reconstruction"]
    assert reconstruction["references_seen_in_training"] == 2  # by source, though the rows are another store's
    assert reconstruction["heldout_note"].startswith("no house of this store is unseen by the VQGAN run: it, or ")

    split = run_split(gpt)
    ev = SimpleNamespace(gpt_split=dataclasses.replace(split, store=str(tmp_path / "moved.zarr")), store=store2,
                         fingerprint=store_fingerprint(store2), valid=[0, 1])
    # gone, but its sources are here (houses 0 and 1 of this store): searched by source, and said so
    assert _training_houses(ev) == (store2, [0, 1], f"the transformer's training houses, found by their sources in "
                                    f"this store: 2 of the 3 it trained on (it trained on {tmp_path / 'moved.zarr'}, "
                                    "not at hand with that content)")
    ev.gpt_split = dataclasses.replace(ev.gpt_split, sources=("another", "house"))
    said = _training_houses(ev)
    assert isinstance(said, str) and said.startswith(f"not measured: the transformer trained on another store "
                                                     f"({tmp_path / 'moved.zarr'}), which is not at hand")
    assert "no house of this store is of its training sources" in said
    ev.gpt_split = split
    ev.store, ev.fingerprint = store, store_fingerprint(store)
    assert _training_houses(ev) == (store, [0, 1, 2], "the transformer's training houses")
    ev.gpt_split = dataclasses.replace(split, inherited=("a", "b"))   # fine-tuned: only its own houses searched
    assert _training_houses(ev)[2] == ("the transformer's own training houses (not the 2 sources the weights it "
                                       "was fine-tuned from had seen)")


def test_evaluate_refuses_bad_runs_and_keep(runs, tmp_path):
    _, store, vq, gpt = runs
    res = runner.invoke(app, ["evaluate", "--runs", str(vq), "--data", str(store), "--out", str(tmp_path)])
    assert res.exit_code != 0 and "must include a transformer run" in res.output
    res = runner.invoke(app, ["evaluate", "--runs", str(vq), "--data", str(store), "--out", str(tmp_path),
                              "--keep", "half-w"])
    assert res.exit_code != 0 and "--keep must be" in res.output
    res = runner.invoke(app, ["evaluate", "--runs", str(tmp_path / "nothing"), "--data", str(store)])
    assert res.exit_code != 0 and "no such checkpoint" in res.output
    (tmp_path / "notes").mkdir()
    (tmp_path / "notes" / "a.txt").write_text("not a store")
    res = runner.invoke(app, ["evaluate", "--runs", f"{gpt},{vq}", "--data", str(tmp_path / "notes"),
                              "--out", str(tmp_path / "report")])
    assert res.exit_code == 1 and "notes: not a Zarr store" in res.stderr, res.output
    assert not (tmp_path / "report").exists()          # no empty report folder left behind


def test_a_half_is_half_of_the_design_not_of_the_design_space():
    """A house stands on the cube's floor, so the cube's lower 24 m (token layers 0-3) held
    all of it, and every completion was its reconstruction: TMD 0.0007 in the demo."""
    from archcomplete.errors import OptionError

    house = np.zeros((64, 64, 64), bool)
    house[0:13, 22:42, 26:38] = True                # 9.75 m tall: token layers 0-1; y cells 2-5, x cells 3-4
    z = keep_cells("half-z", house)
    assert z[0].all() and not z[1:].any()           # the ground layer only: a prefix of the raster order
    y = keep_cells("half-y", house)
    assert y[:, :4].all() and not y[:, 4:].any()    # y cells 0-3: below the house and its cells 2 and 3
    x = keep_cells("half-x", house)
    assert x[:, :, :4].all() and not x[:, :, 4:].any()
    tall = house.copy()
    tall[13:20, 28:36, 28:36] = True                # a tower to 15 m: layers 0-2, whose lower half is layer 0
    assert keep_cells("half-z", tall).sum() == 64
    observed = observed_voxels(house, z)
    assert observed.sum() == 8 * 20 * 12 and not observed[8:].any()
    bungalow = house.copy()
    bungalow[6:] = False                            # 4.5 m tall: token layer 0 only
    with pytest.raises(OptionError, match="one token cell \\(6 m\\) deep in z, so it has no half to keep"):
        keep_cells("half-z", bungalow)
    with pytest.raises(OptionError, match="no mass voxels"):
        keep_cells("half-x", np.zeros((64, 64, 64), bool))
    assert keep_cells("1:3,0:8,0:8", house).sum() == 128       # a box is of the grid, whatever the design
    assert (keep_cells("HALF-X", house) == x).all() and keep_cells(" 1:3, 0:8, 0:8", house).sum() == 128
    given = keep_cells("input", bungalow)          # a partly modelled house, kept whole: its cells
    assert given.sum() == 8 and given[0, 2:6, 3:5].all()
    assert not keep_cells("input").any()            # checked only, without a design
    from archcomplete.evaluate.config import EvalConfig
    with pytest.raises(OptionError, match="keeps all of each house: the evaluation would complete nothing"):
        EvalConfig(keep="Input")
    assert EvalConfig(keep="Half-Y").keep == "half-y"          # as its tables and the report's protocol line read it


def test_the_evaluation_passes_over_a_house_with_no_half_for_the_next(runs, tmp_path, monkeypatch):
    """completion_inputs houses are completed whenever the store has them: a bungalow one
    token layer tall is passed over, named, and the next unseen house taken."""
    from archcomplete.evaluate import suite
    from archcomplete.evaluate.config import EvalConfig
    from archcomplete.train.inference import load_gpt, load_vqgan

    _, store, vq, gpt = runs
    bungalow = _two_storeys()
    bungalow[6:] = False
    houses = {10: _two_storeys(), 11: bungalow, 12: _two_storeys(), 13: _two_storeys()}
    monkeypatch.setattr(suite, "_grids", lambda store, rows: [houses[int(r)] for r in rows])
    ev = suite._Evaluation(EvalConfig(completion_inputs=2, completions=2, points=64), store, tmp_path, lambda m: None,
                           load_gpt(gpt)[0], load_vqgan(vq), None, None, "", [10, 11, 12, 13], [10, 11, 12, 13])
    suite._completion(ev)
    c = ev.tables["completion"]
    assert c["input_rows"] == [10, 12] and c["no_half_rows"] == [11]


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
    assert keep_cells("half-x")[:, :, :4].all() and not keep_cells("half-x")[:, :, 4:].any()   # checked, no design
    assert keep_cells("half-z").reshape(-1)[:256].all() and not keep_cells("half-z").reshape(-1)[256:].any()
    with pytest.raises(ValueError, match="within 0:8"):
        keep_cells("0:9,0:8,0:8")
    with pytest.raises(ValueError, match="keeps every cell, leaving nothing to complete"):
        keep_cells("0:8,0:8,0:8")     # was accepted: every "completion" the input's reconstruction
    assert keep_cells("0:8,0:8,0:7").sum() == 8 * 8 * 7
    occ = np.ones((64, 64, 64), bool)
    part = observed_voxels(occ, keep_cells("1:2,0:8,0:8"))
    assert part.sum() == 8 * 64 * 64 and part[8:16].all()


# -- held out means held out -------------------------------------------------------------
@pytest.fixture(scope="module")
def heldout_runs(tmp_path_factory):
    """Four houses (procedural 0..3); every run trained with --holdout 1: house 3 is unseen."""
    from conftest import tiny_runs

    root = tmp_path_factory.mktemp("heldout")
    return (root, *tiny_runs(root, 4, holdout=1))


def test_every_run_records_its_split_in_the_checkpoint(heldout_runs):
    from archcomplete.store.zarr_store import open_root, store_fingerprint
    from archcomplete.train.split import run_split

    _, store, vq, gpt, up = heldout_runs
    sha = open_root(store)["house_sha256"][:]
    for run in (vq, gpt, up):
        split = run_split(run)
        assert split.store == str(store) and split.fingerprint == store_fingerprint(store)
        assert split.holdout == 1 and split.rows == (0, 1, 2) and split.positions == (0, 1, 2)
        assert split.sources == tuple(sorted(str(sha[r]) for r in (0, 1, 2)))


def test_a_split_records_where_its_store_is_from_any_folder(store2, tmp_path, monkeypatch):
    """A run trained with --data ds.zarr recorded "ds.zarr": evaluated from another folder, its
    training store was "not at hand" (no novelty), or another store of that name was taken."""
    import shutil

    from archcomplete.train.split import make_split

    shutil.copytree(store2, tmp_path / "ds.zarr")
    monkeypatch.chdir(tmp_path)
    assert make_split("ds.zarr").store == str(tmp_path.resolve() / "ds.zarr")
    assert make_split("file://" + str(tmp_path / "ds.zarr")).store == "file://" + str(tmp_path / "ds.zarr")


def test_heldout_figures_are_computed_on_the_houses_the_runs_never_saw(heldout_runs, tmp_path):
    _, store, vq, gpt, up = heldout_runs
    res = runner.invoke(app, ["evaluate", "--runs", f"{gpt},{up}", "--data", str(store), "--out", str(tmp_path),
                              "--samples", "3", "--refs", "2", "--points", "64", "--completion-inputs", "4",
                              "--completions", "2"])
    assert res.exit_code == 0, res.output
    tables = json.loads((tmp_path / "tables.json").read_text())
    assert tables["reconstruction"]["heldout_houses"] == 1                        # house 3 only
    assert tables["completion"]["input_rows"] == [3] and tables["completion"]["unseen_houses"] == 1
    (level1,) = tables["upsamplers"]
    assert level1["heldout_houses"] == 1 and level1["patches"] > 0
    # novelty searched all 3 training houses, though only 2 are references
    assert tables["samples"]["empty"] < 3                                       # seeded: some sample has mass
    assert tables["novelty"]["training_houses"] == 3
    assert set(tables["novelty"]["nearest_row"]) <= {0, 1, 2}
    md = (tmp_path / "report.md").read_text()
    assert "held-out houses (never seen by the VQGAN run)" in md and "--holdout 1" in md
    # one unseen house is too few to compare sets with: the references are the store's first
    assert tables["references"]["rows"] == [0, 1] and "only 1 unseen" in tables["references"]["kind"]


def test_the_set_metrics_compare_with_unseen_houses_as_the_papers_test_set(heldout_runs, tmp_path):
    """On a store of other houses (procedural seed 9: sources the runs never saw) every house is
    unseen, and the references of COV / MMD / 1-NNA are those houses."""
    _, _, vq, gpt, _ = heldout_runs
    other = tmp_path / "other.zarr"
    build_store(other, 3, BuildConfig(houses_per_shard=3, seed=9))
    from archcomplete.evaluate.suite import EvalConfig, evaluate_models

    views = tmp_path / "eval" / "views"             # what an earlier evaluation of 8 samples and completions left
    views.mkdir(parents=True)
    for name in ("sample_007.npz", "sample_007.png", "completion_000.npz", "completion_000.png"):
        (views / name).write_bytes(b"earlier")
    (tmp_path / "eval" / "novelty_pairs.png").write_bytes(b"earlier")
    (tmp_path / "eval" / "notes.txt").write_text("mine")
    tables = evaluate_models(gpt, other, tmp_path / "eval", EvalConfig(samples=3, refs=3, points=64,
                                                                         completion_inputs=0, completions=2))
    kept = tables["samples"]["generated"] - tables["samples"]["empty"]
    assert sorted(p.name for p in views.glob("*.npz")) == [f"sample_{i:03d}.npz" for i in range(kept)]
    assert not (views / "completion_000.png").exists() and (tmp_path / "eval" / "notes.txt").read_text() == "mine"
    pairs = tmp_path / "eval" / "novelty_pairs.png"
    assert not pairs.exists() or pairs.read_bytes() != b"earlier"      # this run's figure, or none
    assert tables["references"]["rows"] == [0, 1, 2] and tables["references"]["kind"].startswith("unseen houses")
    assert tables["unconditional"]["refs"] == 3
    from archcomplete.evaluate.report import write_report

    md = write_report(tables, tmp_path / "eval")["markdown"].read_text()
    assert "References: unseen houses" in md
    # no completion asked for: the report says so, not a row of dashes
    assert tables["completion"]["note"] == "no input was asked for (--completion-inputs 0): completion is not measured"
    section = md.split("## Shape completion of unseen houses (paper Table 2)")[1].split("\n## ")[0]
    assert "No input was asked for (--completion-inputs 0)" in section and "| inputs |" not in section


def test_a_run_without_heldout_houses_says_so_instead_of_a_heldout_row(runs, tmp_path):
    """Trained without --holdout: no house of the store is unseen, so there is no held-out
    reconstruction, no completion of unseen shapes, and the report says why."""
    _, store, vq, gpt = runs
    res = runner.invoke(app, ["evaluate", "--runs", str(gpt), "--data", str(store), "--out", str(tmp_path),
                              "--samples", "2", "--refs", "2", "--points", "64", "--completion-inputs", "2",
                              "--completions", "2"])
    assert res.exit_code == 0, res.output
    tables = json.loads((tmp_path / "tables.json").read_text())
    assert "heldout_houses" not in tables["reconstruction"] and "heldout_note" in tables["reconstruction"]
    assert tables["completion"]["inputs"] == 0 and "not measured" in tables["completion"]["note"]
    assert "; completion not measured" in res.stdout and "on 0 unseen houses" not in res.stdout
    md = (tmp_path / "report.md").read_text()
    assert "No held-out row" in md and "unseen houses" in md
    assert "never seen" not in md


def test_an_interrupted_evaluation_leaves_the_earlier_one_as_it_was(runs, tmp_path, monkeypatch):
    """An evaluation cleared its folder's earlier report and figures as it started, so a Ctrl-C
    in its minutes of sampling left the folder with neither. Its files now wait in a hidden
    folder until it is done; a killed one's leftover is removed by the next."""
    import dataclasses

    import archcomplete.evaluate.suite as suite

    _, store, _, gpt = runs
    out = tmp_path / "eval"
    cfg = suite.EvalConfig(samples=2, refs=2, points=64, completion_inputs=0, completions=2)
    (out / ".evaluation.tmp999999999" / "views").mkdir(parents=True)     # SIGKILLed: no clean-up ran
    suite.evaluate_models(gpt, store, out, cfg, more=lambda: {"mine": [1, 2]})   # its report too, with its figures
    assert json.loads((out / "tables.json").read_text())["mine"] == [1, 2]      # a caller's tables in it (--memory)
    assert not list(out.glob(".evaluation*"))
    (out / "notes.txt").write_text("mine")
    earlier = {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()}
    assert {"report.md", "report.html", "tables.json", "samples.png"} <= {str(p) for p in earlier}

    def interrupted(ev, refs, ref_rows):
        assert (ev.out / "samples.png").is_file() and ev.out.parent == out   # this run's figures, staged
        raise KeyboardInterrupt

    monkeypatch.setattr(suite, "_reconstruction", interrupted)
    with pytest.raises(KeyboardInterrupt):
        suite.evaluate_models(gpt, store, out, dataclasses.replace(cfg, samples=3))
    assert {p.relative_to(out): p.read_bytes() for p in out.rglob("*") if p.is_file()} == earlier
    assert not list(out.glob(".evaluation*"))


def test_an_evaluation_moves_its_files_in_while_no_other_does_and_its_report_last(tmp_path, monkeypatch):
    """Two evaluations into one folder finishing together mixed their figures and reports, and
    the report was written after the figures had moved in: for that moment (or for good, after
    a Ctrl-C) the folder held this run's figures under the earlier run's report."""
    import threading

    from archcomplete.evaluate.report import staged_evaluation
    from archcomplete.folder_lock import folder_lock

    out = tmp_path / "eval"
    out.mkdir()
    (out / "report.md").write_text("earlier")
    moved, real_replace = [], os.replace
    monkeypatch.setattr(os, "replace", lambda a, b: (moved.append(os.path.relpath(b, out)), real_replace(a, b)))
    done = threading.Event()

    def evaluation() -> None:
        with staged_evaluation(out) as stage:
            for name in ("report.md", "tables.json", "samples.png", "report.html", "views/sample_000.png"):
                (stage / name).write_text(f"this run's {name}")
        done.set()

    with folder_lock(out, "another evaluation"):
        writer = threading.Thread(target=evaluation)
        writer.start()
        assert not done.wait(1.0) and (out / "report.md").read_text() == "earlier"    # it waits, nothing mixed
    writer.join(30)
    assert done.is_set() and (out / "report.md").read_text() == "this run's report.md"
    assert moved == ["samples.png", "views/sample_000.png", "tables.json", "report.html", "report.md"]


def test_a_report_written_again_waits_for_an_evaluation_moving_in_and_reads_its_tables(tmp_path):
    """The pipeline's publish step and the pretrained flow write the report again once their
    designs exist; outside the folder's lock, an evaluation moving in at that moment was mixed
    with it, and the tables they wrote back were those read before it moved in."""
    import json
    import threading

    from archcomplete.evaluate.report import report_paths, rewrite_report, write_report
    from archcomplete.folder_lock import folder_lock

    out = tmp_path / "evaluation"
    runs = {"transformer_run": "runs/gpt", "vqgan_run": "runs/vq", "store": "houses.zarr"}
    write_report(runs | {"samples": {"generated": 4}}, out)
    done = threading.Event()
    rewritten: dict = {}

    def rewrite() -> None:
        rewritten.update(rewrite_report(out, more={"real_houses": [{"house": "FZK"}]}))
        done.set()

    with folder_lock(out, "another evaluation"):
        writer = threading.Thread(target=rewrite)
        writer.start()
        assert not done.wait(1.0)                   # it waits for the evaluation holding the folder
        write_report(runs | {"samples": {"generated": 8}}, out)     # which moves its report in
    writer.join(30)
    assert done.is_set() and rewritten == runs | {"samples": {"generated": 8}, "real_houses": [{"house": "FZK"}]}
    assert json.loads(report_paths(out)["tables"].read_text()) == rewritten
    assert "| FZK |" in report_paths(out)["markdown"].read_text()


def test_empty_samples_are_counted_not_dropped(runs, tmp_path, monkeypatch):
    """Every other sample made empty at the clean-up: the report gives the empty rate, and
    the set metrics count all samples (the drop-empties variant beside them)."""
    import archcomplete.voxels.regularise as regularise

    real = regularise.cleanup
    calls = []

    def every_other_empty(occ, iterations=32):
        calls.append(1)
        out = real(occ, iterations=iterations)
        return np.zeros_like(out) if len(calls) % 2 else out

    monkeypatch.setattr(regularise, "cleanup", every_other_empty)
    _, store, _, gpt = runs
    from archcomplete.evaluate.suite import EvalConfig, evaluate_models

    counted: dict[str, list[tuple[int, int]]] = {}    # the long steps' progress: what, then (done, total)
    tables = evaluate_models(gpt, store, tmp_path, EvalConfig(samples=4, refs=3, points=64, completion_inputs=0,
                                                              completions=2),
                             count=lambda what, done, total: counted.setdefault(what, []).append((done, total)))
    assert tables["samples"]["empty"] >= 2 and tables["samples"]["empty_rate"] == tables["samples"]["empty"] / 4
    kept = 4 - tables["samples"]["empty"]
    assert {what: steps[-1] for what, steps in counted.items()} == {
        "sampling tokens": (4, 4), "decoding and cleaning up": (4, 4),
        "distances, references to references": (3, 3), "distances, samples to references": (kept + 3, kept + 3),
        "distances, samples to samples": (kept, kept)}
    u = tables["unconditional"]
    assert u["samples"] == 4 and u["empty"] == tables["samples"]["empty"]
    if "unconditional_nonempty" in tables:
        n = tables["unconditional_nonempty"]
        assert n["samples"] == 4 - u["empty"] and n["cov"] == u["cov"]


def test_sample_and_the_evaluation_share_the_top_k_and_the_completion_mask(runs, tmp_path):
    from archcomplete.apps.completion import is_prefix
    from archcomplete.evaluate.suite import EvalConfig

    _, store, _, gpt = runs
    res = runner.invoke(app, ["sample", "--run", str(gpt), "--n", "1", "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    assert json.loads((tmp_path / "s" / "samples.json").read_text())["top_k"] == EvalConfig().top_k == 100
    # the default observed part is the paper's: a prefix of the (z, y, x) token order
    assert EvalConfig().keep == "half-z" and is_prefix(keep_cells(EvalConfig().keep, _two_storeys()))
    house = tmp_path / "h.npz"
    res = runner.invoke(app, ["convert", f"{store}#0", "--out", str(house)])
    assert res.exit_code == 0, res.output
    res = runner.invoke(app, ["complete", str(house), "--run", str(gpt), "--n", "1", "--out", str(tmp_path / "c")])
    assert res.exit_code == 0, res.output
    side = json.loads((tmp_path / "c" / "complete.json").read_text())
    assert side["keep"] == "half-z" and side["top_k"] == 100


@pytest.mark.parametrize("keep, prefix", [("half-z", True), ("0:3,0:8,0:8", True), ("0:1,0:1,0:8", True), ("0:1,0:8,0:4", False),
                                          ("half-x", False), ("half-y", False), ("1:3,0:8,0:8", False),
                                          ("0:2,0:8,0:4", False)])
def test_which_masks_are_a_prefix_of_the_token_order(keep, prefix):
    from archcomplete.apps.completion import is_prefix

    assert is_prefix(keep_cells(keep, _two_storeys())) is prefix


def _two_storeys() -> np.ndarray:
    house = np.zeros((64, 64, 64), bool)
    house[0:13, 16:48, 16:48] = True
    return house


def test_the_report_says_when_the_mask_is_not_a_prefix():
    from archcomplete.evaluate.report import markdown

    base = {"transformer_run": "g", "vqgan_run": "v", "store": "s"}
    for keep, prefix in (("half-x", False), ("half-z", True)):
        md = markdown(base | {"completion": {"inputs": 1, "k": 2, "keep": keep, "prefix": prefix, "uhd": 0.1,
                                             "tmd": 0.2}})
        assert ("not a prefix of the token order" in md) is (not prefix)
        assert ("a prefix of the token order, as the paper" in md) is prefix
    md = markdown(base | {"completion": {"inputs": 1, "k": 2, "keep": "half-z", "prefix": True, "uhd": 0.1, "tmd": 0.2,
                                         "input_rows": [4, 5, 6], "no_half_rows": [5, 6]}})
    assert "2 unseen houses are one token cell (6 m) deep along the halved axis" in md and "were passed over (rows 5, 6)" in md


def test_the_report_shows_the_sampler_sweep_and_the_real_houses():
    from archcomplete.evaluate.report import markdown

    sweep = {lv: [{"sampler": "ddim-1", "model_iou": 0.8 + lv / 100, "subdivision_iou": 0.6, "chosen": True},
                  {"sampler": "ddim-5", "model_iou": 0.7, "subdivision_iou": 0.6, "chosen": False}] for lv in (1, 2, 3)}
    real = [{"house": "ifc/A.ifc", "vqgan_iou": 0.81, "detail_s": 2.5,
             "model": {"iou": 0.61, "fscore": 0.93, "isolated": 2e-5}, "subdivision": {"iou": 0.35, "fscore": 0.44}}]
    md = markdown({"transformer_run": "g", "vqgan_run": "v", "store": "s", "sampler_sweep": sweep,
                   "real_houses": real})
    assert "| 3 | **0.83** | 0.7 | 0.6 |" in md
    assert "| ifc/A.ifc | 0.81 | 0.61 | 0.35 | 0.93 | 0.44 | 0.0020 | 2.5 |" in md


def test_the_report_names_shipped_runs_as_pretrained_and_others_as_given(tmp_path):
    """A shipped transformer names its VQGAN ``pretrained:vqgan``; the report names the
    transformer the same way, not by its folder inside the installed package."""
    from archcomplete.evaluate.report import markdown
    from archcomplete.pretrained import SHIPPED, run_name

    assert run_name(SHIPPED / "transformer") == "pretrained:transformer"
    assert run_name(f"{SHIPPED / 'upsampler2'}/") == "pretrained:upsampler2"
    assert run_name("pretrained:vqgan") == "pretrained:vqgan"
    assert run_name(tmp_path / "transformer") == str(tmp_path / "transformer")    # a run of one's own: its path
    md = markdown({"transformer_run": str(SHIPPED / "transformer"), "vqgan_run": "pretrained:vqgan", "store": "s.zarr"})
    assert "Transformer `pretrained:transformer`, VQGAN `pretrained:vqgan`, store `s.zarr`." in md
    measured = {"inputs": 2, "k": 10, "keep": "half-z", "prefix": True, "uhd": 0.05, "tmd": 0.005}
    md = markdown({"transformer_run": "gpt", "vqgan_run": "vq", "store": "s.zarr", "completion": measured})
    assert "| inputs | k | observed | UHD ↓ | TMD ↑ |" in md and "| 2 | 10 | half-z (a prefix of the token order" in md
