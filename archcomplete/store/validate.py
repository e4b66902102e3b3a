"""``archcomplete validate STORE``: metadata, shapes, dtypes, chunking, codecs, completeness
and the containment invariant (on a sample), each problem named in one line. A detail result
(OUT.zarr) is checked against its own schema (``store.detail.validate_detail``).

The JSON Schema (``storage_schemas/dataset.v1.json``) checks the store's description (root
attributes and per-array metadata, as ``describe_store`` reads them); the rest needs the
data: shapes against the counts, shard alignment, and that every fine patch lies inside
its subdivided coarse patch, with l8 equal to the house's 64^3 window.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.store.layout import CHUNKS_PER_HOUSE, LEVEL_SIZES, array_specs, leading, shard_rows
from archcomplete.store.location import Location
from archcomplete.voxels.subdivision import subdivided

SCHEMA_PATH = Path(__file__).resolve().parents[1] / "schemas" / "dataset.v1.json"   # storage_schemas/ links here


def describe_store(path: str | Path) -> dict:
    """Root attributes and, per array, dtype, shape, dimension names, chunks, shards, codecs."""
    loc = Location(path)
    if (why := loc.not_a_store()) is not None:
        raise InputError(path, why)
    try:
        root = loc.open_group(mode="r")
    except Exception as exc:
        raise InputError(path, f"not a Zarr store ({exc.__class__.__name__}: {exc})") from None
    arrays = {}
    for name, arr in root.arrays():
        meta = arr.metadata.to_dict()
        codecs = meta.get("codecs", [])
        inner = codecs[0]["configuration"]["codecs"] if codecs and codecs[0]["name"] == "sharding_indexed" else codecs
        arrays[name] = {
            "dtype": "str" if meta.get("data_type") == "string" else str(arr.dtype),
            "shape": list(arr.shape),
            "dimension_names": list(meta.get("dimension_names") or []),
            "chunks": list(arr.chunks),
            "shards": list(arr.shards) if arr.shards else None,
            "codecs": [c["name"] for c in inner],
            "blosc": next((c.get("configuration", {}) for c in inner if c["name"] == "blosc"), None),
        }
    return {"attributes": dict(root.attrs), "arrays": arrays}


def validate_store(path: str | Path, sample: int = 256, seed: int = 0) -> list[str]:
    """Every problem found, one line each naming what is wrong; empty if the store is good.
    ``path`` is a local path or a URL; a URL whose filesystem is not installed raises
    ``InputError`` (nothing about the store is known then)."""
    import jsonschema

    loc = Location(path)
    path = loc.path if not loc.is_url else loc.text
    if not loc.exists():
        return [f"{path}: no such store"]
    try:
        desc = describe_store(path)
    except InputError as exc:
        return [str(exc)]
    from archcomplete.store.detail import DETAIL_SCHEMA, validate_detail

    if desc["attributes"].get("schema_name") == DETAIL_SCHEMA:   # a detail result has a schema of its own
        return validate_detail(path) if not loc.is_url else [f"{path}: a detail result; validate it on local disk"]
    schema = json.loads(SCHEMA_PATH.read_text())
    problems = [f"{'/'.join(map(str, e.absolute_path)) or 'store'}: {e.message}"
                for e in sorted(jsonschema.Draft202012Validator(schema).iter_errors(desc), key=str)]
    if problems:
        return problems
    attrs, arrays = desc["attributes"], desc["arrays"]
    n, hps = int(attrs["n_houses"]), int(attrs["houses_per_shard"])
    for spec in array_specs():
        a = arrays[spec.name]
        want = [leading(spec, n), *spec.tail]
        if a["shape"] != want:
            problems.append(f"{spec.name}: shape {a['shape']}, expected {want}")
        if spec.sharded and a["shards"] != [shard_rows(spec, hps), *spec.tail]:
            problems.append(f"{spec.name}: shards {a['shards']} do not align with {hps} houses per shard")
        if not spec.sharded and a["chunks"][0] != shard_rows(spec, hps):
            problems.append(f"{spec.name}: chunks {a['chunks']} do not align with {hps} houses per shard")
    if attrs["n_chunks"] != n * CHUNKS_PER_HOUSE:
        problems.append(f"attributes: n_chunks {attrs['n_chunks']} != n_houses x {CHUNKS_PER_HOUSE}")
    from archcomplete.store.zarr_store import unbuilt_shards

    missing = unbuilt_shards(path, n, hps)
    if missing:
        problems.append(f"store: shards {missing[:10]}{' ...' if len(missing) > 10 else ''} are not complete")
    elif not attrs.get("complete"):
        problems.append("attributes: complete is false although every shard is written")
    if problems:
        return problems
    problems = _check_stored(loc, n, hps)
    if problems:
        return problems
    from archcomplete.store.zarr_store import decoding

    try:
        with decoding(path, "a sampled chunk"):
            return _check_containment(path, sample, seed)
    except InputError as exc:
        return [str(exc)]


# arrays every shard that holds a valid house has stored: mass, True, a name, a digest (others
# may be all fill values, which Zarr does not store)
STORED_WHEN_VALID = ("houses", "house_valid", "house_source", "house_sha256", "l8", "l16", "l32", "l64")


def _check_stored(loc: Location, n: int, hps: int) -> list[str]:
    """Every stored object a complete shard with a valid house must have is there: Zarr reads
    a missing one as fill values, so a store copied in part (an interrupted rsync or upload)
    read as houses without mass, and trained on them."""
    from archcomplete.store.zarr_store import read_marker

    holding = [s for s in range(-(-n // hps)) if int((read_marker(loc.store_like(), s) or {}).get("valid", 0)) > 0]
    if not holding:
        return []
    problems = []
    for spec in array_specs():
        if spec.name not in STORED_WHEN_VALID:
            continue
        present = loc.files(f"{spec.name}/c")
        missing = [s for s in holding if "/".join([str(s), *["0"] * len(spec.tail)]) not in present]
        if missing:
            problems.append(f"{spec.name}: the stored data of shard(s) {missing[:10]}{' ...' if len(missing) > 10 else ''}"
                            " is missing although the shard holds valid houses: the store was copied or written in "
                            "part; copy it again, or build it again (data build --overwrite)")
    return problems


def _check_containment(path: str | Path, sample: int, seed: int) -> list[str]:
    root = Location(path).open_group(mode="r")
    m = root["l8"].shape[0]
    if m == 0:
        return []
    # whole blocks of rows, not scattered rows: zarr reads a slice far faster
    block = 25
    n_blocks = -(-m // block)
    rng = np.random.default_rng(seed)
    chosen = np.sort(rng.choice(n_blocks, size=min(n_blocks, -(-sample // block)), replace=False))
    spans = [slice(b * block, min(m, (b + 1) * block)) for b in chosen]
    picks = np.concatenate([np.arange(sp.start, sp.stop) for sp in spans])

    def read(name: str) -> np.ndarray:
        return np.concatenate([root[name][sp] for sp in spans])

    problems = []
    levels = {s: read(f"l{s}") for s in LEVEL_SIZES}
    houses_idx = read("chunk_house")
    origins = read("chunk_origin_zyx")
    valid = root["house_valid"][:]
    for fine, coarse in ((64, 32), (32, 16), (16, 8)):
        bad = np.nonzero((levels[fine] & ~subdivided(levels[coarse])).any(axis=(1, 2, 3)))[0]
        if len(bad):
            problems.append(f"l{fine}: chunk {int(picks[bad[0]])} (and {len(bad) - 1} more sampled) has mass "
                            f"outside its subdivided l{coarse} patch")
    if (origins % 8).any():
        problems.append("chunk_origin_zyx: origins off the 8-voxel lattice")
    if (origins < 0).any() or (origins > 512 - 64).any():
        problems.append("chunk_origin_zyx: chunks outside the 512^3 cube")
    houses = root["houses"]
    spread = np.unique(np.linspace(0, len(picks) - 1, min(64, len(picks))).round().astype(int))   # across houses
    for k, c, h, (z, y, x) in zip(spread, picks[spread], houses_idx[spread], origins[spread]):
        if not valid[h]:
            continue
        window = houses[int(h), z // 8:z // 8 + 8, y // 8:y // 8 + 8, x // 8:x // 8 + 8]
        if not np.array_equal(window, levels[8][k]):
            problems.append(f"l8: chunk {int(c)} differs from its house's 64^3 window")
            break
    return problems

