"""``archcomplete validate STORE``: metadata, shapes, dtypes, chunking, codecs, completeness
and the containment invariant (on a sample, or every chunk), each problem named in one line. A detail result
(OUT.zarr) is checked against its own schema (``store.detail.validate_detail``).

The JSON Schema (``storage_schemas/dataset.v1.json``) checks the store's description (root
attributes and per-array metadata, as ``describe_store`` reads them); the rest needs the
data: shapes against the counts, shard alignment, and that every fine patch lies inside
its subdivided coarse patch, with l8 equal to the house's 64^3 window.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np

from archcomplete.errors import InputError
from archcomplete.store.layout import CHUNKS_PER_HOUSE, LEVEL_SIZES, array_specs, leading, shard_count, shard_rows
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


def validate_store(path: str | Path, sample: int | None = 256, seed: int = 0,
                   count: Callable[[str, int, int], None] | None = None) -> list[str]:
    """Every problem found, one line each naming what is wrong; empty if the store is good.
    ``path`` is a local path or a URL; a URL whose filesystem is not installed raises
    ``InputError`` (nothing about the store is known then). The data are checked on about
    ``sample`` chunks, or on every chunk where it is None (the whole store is read, a block at
    a time: ``count(what, done, total)`` hears how far)."""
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
        with decoding(path, "a sampled chunk" if sample is not None else "a chunk"):
            return _check_containment(path, sample, seed, count or (lambda what, done, total: None))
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

    holding = [s for s in range(shard_count(n, hps)) if int((read_marker(loc.store_like(), s) or {}).get("valid", 0)) > 0]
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


def _check_containment(path: str | Path, sample: int | None, seed: int,
                       count: Callable[[str, int, int], None]) -> list[str]:
    """Every fine patch inside its subdivided coarse patch, origins on the lattice and inside
    the cube, and l8 equal to its house's 64^3 window, on whole blocks of rows (zarr reads a
    slice far faster than scattered rows), one block in memory at a time: reading every chunk
    of a paper-scale store at once would take 45 GB."""
    root = Location(path).open_group(mode="r")
    m = root["l8"].shape[0]
    if m == 0:
        return []
    block = 25 if sample is not None else CHUNKS_PER_HOUSE   # every chunk: a house's rows at a time
    n_blocks = -(-m // block)
    if sample is None:
        chosen = np.arange(n_blocks)
    else:
        rng = np.random.default_rng(seed)
        chosen = np.sort(rng.choice(n_blocks, size=min(n_blocks, -(-sample // block)), replace=False))
    spans = [slice(int(b) * block, min(m, (int(b) + 1) * block)) for b in chosen]
    total, done, what = sum(sp.stop - sp.start for sp in spans), 0, "checking chunks"
    valid, houses = root["house_valid"][:], root["houses"]
    pairs = ((64, 32), (32, 16), (16, 8))
    outside: dict[int, list[int]] = {fine: [] for fine, _ in pairs}   # chunks whose fine patch leaves its coarse one
    off_lattice = off_cube = False
    unowned: list[int] = []                           # chunks naming a house the store does not have
    window_differs: int | None = None
    house_at: tuple[int, np.ndarray] | None = None    # the last house read: a block is one or two houses
    count(what, 0, total)
    for sp in spans:
        rows = np.arange(sp.start, sp.stop)
        levels = {s: root[f"l{s}"][sp] for s in LEVEL_SIZES}
        for fine, coarse in pairs:
            bad = np.nonzero((levels[fine] & ~subdivided(levels[coarse])).any(axis=(1, 2, 3)))[0]
            outside[fine].extend(rows[bad].tolist())
        origins, owners = root["chunk_origin_zyx"][sp], root["chunk_house"][sp]
        off_lattice |= bool((origins % 8).any())
        inside = ((origins >= 0) & (origins <= 512 - 64)).all(axis=1)
        off_cube |= not inside.all()
        for k in range(len(rows)):
            h = int(owners[k])
            if not 0 <= h < len(valid):
                unowned.append(int(rows[k]))
                continue
            if window_differs is not None or not valid[h] or not inside[k]:
                continue
            if house_at is None or house_at[0] != h:
                house_at = (h, houses[h])
            z, y, x = (int(v) // 8 for v in origins[k])
            if not np.array_equal(house_at[1][z:z + 8, y:y + 8, x:x + 8], levels[8][k]):
                window_differs = int(rows[k])
        done += len(rows)
        count(what, done, total)
    more = " more sampled" if sample is not None else " more"
    problems = [f"l{fine}: chunk {bad[0]} (and {len(bad) - 1}{more}) has mass outside its subdivided l{coarse} patch"
                for (fine, coarse), bad in zip(pairs, outside.values()) if bad]
    if off_lattice:
        problems.append("chunk_origin_zyx: origins off the 8-voxel lattice")
    if off_cube:
        problems.append("chunk_origin_zyx: chunks outside the 512^3 cube")
    if unowned:
        problems.append(f"chunk_house: chunk {unowned[0]} (and {len(unowned) - 1}{more}) names a house the store "
                        f"does not have (it has {len(valid)})")
    if window_differs is not None:
        problems.append(f"l8: chunk {window_differs} differs from its house's 64^3 window")
    return problems
