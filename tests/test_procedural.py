"""Procedural houses: deterministic per seed, closed parts, labels that survive GLB, rooms."""

from __future__ import annotations

from collections import Counter

import numpy as np
import pytest
from scipy import ndimage

from archcomplete.geometry.ingest import load_parts
from archcomplete.geometry.procedural import generate_house, generate_houses, parts_to_glb
from archcomplete.geometry.voxelize import voxelize_parts


def test_same_seed_same_bytes_other_seed_other_house():
    a, _ = generate_house(11, 2)
    b, _ = generate_house(11, 2)
    c, _ = generate_house(12, 2)
    assert parts_to_glb(a) == parts_to_glb(b)
    assert parts_to_glb(a) != parts_to_glb(c)


def test_house_i_does_not_depend_on_how_many_are_generated(tmp_path):
    few = generate_houses(2, 5, tmp_path / "few")
    many = generate_houses(4, 5, tmp_path / "many")
    assert [p.read_bytes() for p in few] == [p.read_bytes() for p in many[:2]]
    assert (tmp_path / "many" / "houses.json").exists()


def test_generating_into_a_folder_again_replaces_the_houses_it_wrote(tmp_path):
    """Three houses, then two of another seed into the same folder: the folder holds the two
    its manifest lists (a data build of it took all five), and a file of the user's stays."""
    import json

    out = tmp_path / "houses"
    generate_houses(3, 0, out)
    (out / "house_mine.glb").write_bytes(b"not ours")
    again = generate_houses(2, 5, out)
    assert sorted(p.name for p in out.glob("*.glb")) == ["house_0005_0000.glb", "house_0005_0001.glb",
                                                         "house_mine.glb"]
    assert [s["file"] for s in json.loads((out / "houses.json").read_text())] == [p.name for p in again]
    (out / "houses.json").write_text("[" * 100_000)      # a damaged manifest lists nothing: no traceback
    assert [p.name for p in generate_houses(1, 5, out)] == ["house_0005_0000.glb"]


def test_labels_and_names_survive_the_glb_round_trip(tmp_path):
    parts, _ = generate_house(4, 0)
    path = tmp_path / "h.glb"
    path.write_bytes(parts_to_glb(parts))
    loaded = sorted(load_parts(path), key=lambda p: p.name)
    parts = sorted(parts, key=lambda p: p.name)
    assert [(p.name, p.label) for p in loaded] == [(p.name, p.label) for p in parts]
    for p, q in zip(parts, loaded):
        assert np.allclose(p.mesh.bounds, q.mesh.bounds, atol=1e-5)
        assert q.closed


@pytest.mark.parametrize("index", range(6))
def test_house_is_house_like(index):
    parts, spec = generate_house(21, index)
    labels = Counter(p.label for p in parts)
    assert all(p.closed for p in parts), [p.name for p in parts if not p.closed]
    assert labels["wall"] >= 1 and labels["slab"] >= 1 and labels["roof"] + (spec.roof == "flat") >= 1
    assert labels["door"] >= 1 and labels["window"] >= 1 and labels["ground"] == 1
    assert (labels["stair"] >= 1) == (spec.storeys + spec.basement > 1)
    assert 1 <= spec.storeys <= 3 and 0.2 <= spec.wall_thickness <= 0.4
    assert all(2.6 <= h <= 3.2 for h in spec.storey_heights)
    assert max(spec.extent_m) < 40.0 and min(spec.extent_m[:2]) > 5.0


def test_variety_across_houses():
    specs = [generate_house(0, i)[1] for i in range(40)]
    assert len({s.footprint for s in specs}) >= 4
    assert len({s.roof for s in specs}) == 4
    assert {s.storeys for s in specs} == {1, 2, 3}
    assert any(s.basement for s in specs) and not all(s.basement for s in specs)


@pytest.mark.parametrize("index", range(4))
def test_rooms_are_void_inside_the_envelope(index):
    parts, spec = generate_house(8, index)
    # keep doors and windows so the rooms are closed off; enclosed void = rooms (and attics)
    g = voxelize_parts(parts, 128, drop={"ground"})
    filled = ndimage.binary_fill_holes(g.occ)
    enclosed = filled & ~g.occ
    assert enclosed.sum() > 0.3 * filled.sum(), (enclosed.sum(), filled.sum())
    for level in spec.floor_levels_m:  # every storey has rooms at head height
        k = int((level + 1.5 - g.origin_m[2]) / g.pitch_m)
        assert enclosed[k].sum() > 0.3 * filled[k].sum(), level
    # dropping doors and windows (the default) opens the rooms to the outside through
    # their openings: the doors really were set into holes in the walls
    dropped = voxelize_parts(parts, 128)
    still_enclosed = ndimage.binary_fill_holes(dropped.occ) & ~dropped.occ
    assert still_enclosed.sum() < 0.5 * enclosed.sum()


def test_openings_cut_out_no_more_than_their_own_volume(monkeypatch):
    """House 225 of seed 0 has a wall whose 14 openings manifold3d 3.5 cut wrongly: 19.7 m^3
    removed by openings of 11.96 m^3 in all (a missing stretch of wall). A cut removes at most
    the openings' volume, and never nothing when they overlap the wall."""
    import archcomplete.geometry.procedural as procedural

    cut, seen = procedural._cut, []

    def recording_cut(solid, holes):
        out = cut(solid, holes)
        seen.append((solid.volume, sum(h.volume for h in holes), out.volume, len(holes)))
        return out

    monkeypatch.setattr(procedural, "_cut", recording_cut)
    generate_house(0, 225)
    assert any(n == 14 for *_, n in seen)
    for solid, holes, out, n in seen:
        assert solid - holes - 1e-6 <= out <= solid + 1e-6
        assert n == 0 or out < solid - 1e-3
