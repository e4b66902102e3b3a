"""A real house counts as never seen only when no run's weights saw it: its file's sha256 is
not among a split's sources, own or inherited (the demo's runs train on the real houses)."""

from __future__ import annotations

from archcomplete.evaluate.realdata import houses_seen_by, real_house_grids
from archcomplete.files import sha256_of
from archcomplete.train.split import Split


def _split(sources=(), inherited=()):
    return Split("s.zarr", "f", 0, (), (), tuple(sources), inherited)


def test_the_real_houses_a_run_saw_are_named(realdata):
    root = realdata / "mesh"
    obj, gltf = root / "kvkh_house.obj", root / "sketchfab_low_poly_simple_house" / "scene.gltf"
    both = ["kvkh_house.obj", "sketchfab_low_poly_simple_house/scene.gltf"]
    assert houses_seen_by(root, []) == [] and houses_seen_by(root, [_split(["x"])]) == []
    assert houses_seen_by(root, [_split([sha256_of(obj)])]) == ["kvkh_house.obj"]
    assert houses_seen_by(root, [_split(["x"]), _split(inherited=(sha256_of(gltf),))]) == both[1:]
    assert houses_seen_by(root, [_split(), None]) == both                 # a run with no split may have seen any
    assert houses_seen_by(root, [_split(inherited=None)]) == both         # so may one fine-tuned from such a run
    kept = real_house_grids(root, say=lambda m: None, skip={"kvkh_house.obj"})
    assert [name for name, _ in kept] == both[1:]
