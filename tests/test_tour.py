"""``archcomplete tour``: procedural and real houses voxelised at 64^3 and 256^3, previewed and
built into a valid store; a real-data folder given by mistake is refused before anything is
written."""

from __future__ import annotations

import json

import numpy as np
from typer.testing import CliRunner

from archcomplete.cli import app

runner = CliRunner()


def test_the_tour_voxelises_procedural_and_real_houses_into_a_valid_store(realdata, tmp_path):
    out = tmp_path / "tour"
    # an earlier tour of 2 procedural houses and FZK-Haus wrote here: what this one does not write again goes
    earlier = ["house_0000_0000", "house_0000_0001", "real_ifc_AC20-FZK-Haus"]
    for folder, suffix in (("voxels", "npz"), ("previews", "png")):
        (out / folder).mkdir(parents=True)
        for name in earlier:
            for r in (64, 256):
                (out / folder / f"{name}_{r}.{suffix}").write_bytes(b"earlier")
    (out / "summary.json").write_text(json.dumps({"houses": [{"name": name} for name in earlier]}))
    (out / "previews" / "notes.png").write_bytes(b"mine")
    res = runner.invoke(app, ["tour", "--n", "1", "--realdata", str(realdata / "mesh"), "--out", str(out)])
    assert res.exit_code == 0, res.output
    summary = json.loads((out / "summary.json").read_text())
    assert sorted(p.name for p in (out / "previews").iterdir()) == sorted(
        [f"{row['name']}_{r}.png" for row in summary["houses"] for r in (64, 256)] + ["notes.png"])
    assert sorted(p.stem for p in (out / "voxels").iterdir()) == sorted(
        f"{row['name']}_{r}" for row in summary["houses"] for r in (64, 256))
    names = [row["name"] for row in summary["houses"]]
    assert names == ["house_0000_0000", "real_kvkh_house", "real_sketchfab_low_poly_simple_house_scene"]
    for row in summary["houses"]:
        for res_, key in ((64, "mass_64"), (256, "mass_256")):
            occ = np.load(out / "voxels" / f"{row['name']}_{res_}.npz")["occ"]
            assert occ.shape == (res_,) * 3 and int(occ.sum()) == row[key] > 0
            assert (out / "previews" / f"{row['name']}_{res_}.png").stat().st_size > 0
    assert summary["failures"] == []
    ds = summary["dataset"]
    assert ds["valid"] and ds["houses"] == 6 and ds["chunks"] == 600   # 3 houses x 2 variants x 100 chunks
    assert "dataset store" in res.stdout and "valid" in res.stdout


def test_a_real_data_folder_given_by_mistake_is_refused_before_anything_is_written(realdata, tmp_path, monkeypatch):
    out = tmp_path / "tour"
    for given in (tmp_path / "no-such-folder", realdata / "mesh" / "kvkh_house.obj"):
        res = runner.invoke(app, ["tour", "--n", "1", "--realdata", str(given), "--out", str(out)])
        found = "is a file" if given.exists() else "does not exist"
        assert res.exit_code == 1 and res.stderr.strip() == (f"error: {given}: {found}; expected a folder of real "
                                                            "house files"), res.output
    monkeypatch.setenv("ARCHCOMPLETE_REALDATA", str(tmp_path / "unset-by-mistake"))
    res = runner.invoke(app, ["tour", "--n", "1", "--out", str(out)])
    assert res.exit_code == 1 and "unset-by-mistake ($ARCHCOMPLETE_REALDATA): does not exist" in res.stderr
    assert not out.exists()
