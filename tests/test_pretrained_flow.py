"""``flows/pretrained.py --from-runs --only upsamplerN``: one level shipped anew beside the other
shipped weights. The new level's weights and card come from its run and its own held-out sweep;
the other levels keep their weights and sampler, and only their whole-house figures (which the
three levels make together) are measured again. About 15 s: a 1-step tiny run, a 4-patch sweep,
one small real house."""

from __future__ import annotations

import json
import shutil
import sys

import numpy as np
import pytest
import trimesh
from conftest import train_cli

from archcomplete.files import sha256_of
from archcomplete.pretrained import SHIPPED, UPSAMPLERS


@pytest.fixture(scope="module")
def shipped_anew(store2, tmp_path_factory):
    from flows.pretrained import export_levels

    out = tmp_path_factory.mktemp("pretrained")
    train_cli("upsampler", "--level", "3", "--data", store2, "--out", out / "runs" / "upsampler3",
              "--max-steps", "1", "--holdout", "1")
    package = out / "package"
    shutil.copytree(SHIPPED, package, ignore=shutil.ignore_patterns("__pycache__", "*.py"))
    real = out / "real"
    real.mkdir()
    house = trimesh.creation.box((8.0, 6.0, 3.0))
    house.apply_translation((0.0, 0.0, 1.5))      # standing on z = 0
    house.export(real / "box-house.obj")
    export_levels(out, ("upsampler3",), str(store2), 4, real, out / "evaluation" / "levels.json", package,
                  "c0ffee", heldout=1)
    return out, package


def test_only_the_named_level_gets_new_weights_and_a_card_of_its_run(shipped_anew):
    out, package = shipped_anew
    card = json.loads((package / "upsampler3" / "card.json").read_text())
    assert card["steps"] == 1 and card["trained_at_commit"] == "c0ffee"
    assert card["source_sha256"] == sha256_of(out / "runs" / "upsampler3" / "checkpoint.pt")
    assert card["sha256"] == sha256_of(package / "upsampler3" / "checkpoint.pt") != sha256_of(
        SHIPPED / "upsampler3" / "checkpoint.pt")
    assert card["figures"]["heldout_patches"] == 4 and len(card["figures"]["sweep"]) == 10
    assert (package / "upsampler3" / "card.md").read_text().startswith("# upsampler3")
    for name in ("vqgan", "transformer"):           # not levels: untouched
        for f in ("checkpoint.pt", "card.json", "card.md"):
            assert (package / name / f).read_bytes() == (SHIPPED / name / f).read_bytes()


def test_the_other_levels_keep_their_weights_and_take_the_new_whole_house_figures(shipped_anew):
    _, package = shipped_anew
    summary = json.loads((package / "real_houses.json").read_text())["summary"]
    assert summary["houses"] == 1
    for name in UPSAMPLERS[:2]:
        assert (package / name / "checkpoint.pt").read_bytes() == (SHIPPED / name / "checkpoint.pt").read_bytes()
        old = json.loads((SHIPPED / name / "card.json").read_text())
        new = json.loads((package / name / "card.json").read_text())
        assert {k: v for k, v in new.items() if k != "figures"} == {k: v for k, v in old.items() if k != "figures"}
        whole = {k for k in new["figures"] if k.startswith("real_houses_512_")}
        assert whole and all(new["figures"][k] == pytest.approx(summary[k.removeprefix("real_houses_512_")], abs=1e-4)
                             for k in whole)
        assert {k: v for k, v in new["figures"].items() if k not in whole} == \
               {k: v for k, v in old["figures"].items() if k not in whole}
        assert f"real_houses_512_model_iou | {new['figures']['real_houses_512_model_iou']}" in \
               (package / name / "card.md").read_text()
    assert np.isfinite(summary["model_iou"])


@pytest.mark.parametrize("args", [["--only", "upsampler3"], ["--from-runs", "--only", "vqgan"],
                                  ["--from-runs", "--only", "upsampler3", "--levels-only"]])
def test_only_is_refused_without_runs_or_for_other_models(args, monkeypatch, capsys, tmp_path):
    from flows.pretrained import main

    monkeypatch.setattr(sys, "argv", ["pretrained", "--out", str(tmp_path), *args])
    with pytest.raises(SystemExit) as exc:
        main()
    assert exc.value.code == 2 and "--only" in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()
