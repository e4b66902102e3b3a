"""Creating, writing (one shard at a time) and opening the dataset store (Zarr v3).

Every array is chunked so that one shard's rows belong to one writer: the bool volumes are
sharded (Blosc zstd + bitshuffle inside), the metadata arrays chunked by the same rows.
Two writers in one shard lose data (DESIGN.md §4), so the build gives each shard to one
task, and a shard counts as written only once its marker exists.

A store is a local path or an fsspec URL (``store.location``): every function here takes
either, and Dask workers are handed the same text.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from archcomplete.errors import InputError, first_line, parse_json
from archcomplete.store.layout import (
    BUILD_DIR,
    CHUNKS_PER_HOUSE,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    array_specs,
    leading,
    shard_count,
    shard_rows,
)
from archcomplete.store.location import Location

COMPRESSOR = BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")


def create_store(path: str | Path, n_houses: int, houses_per_shard: int, attrs: dict) -> zarr.Group:
    """Create the empty store (overwriting nothing: the path must not hold a store)."""
    root = Location(path).open_group(mode="w-", zarr_format=3)
    for spec in array_specs():
        n = leading(spec, n_houses)
        rows = shard_rows(spec, houses_per_shard)
        shape = (n, *spec.tail)
        kw = dict(name=spec.name, shape=shape, dimension_names=spec.dims)
        if spec.dtype == "str":
            root.create_array(dtype=str, chunks=(rows,), fill_value="", **kw)
        elif spec.sharded:
            root.create_array(dtype=spec.dtype, chunks=(spec.inner, *spec.tail), shards=(rows, *spec.tail),
                              compressors=COMPRESSOR, fill_value=False, **kw)
        else:
            root.create_array(dtype=spec.dtype, chunks=(rows, *spec.tail), compressors=COMPRESSOR,
                              fill_value=0, **kw)
        root[spec.name].attrs.update({"description": spec.description})
    root.attrs.update(attrs)
    # the build's plan and per-shard markers live in a group of their own (plain files in
    # it), so readers listing the root see only the dataset's arrays
    root.create_group(BUILD_DIR, attributes={"description": "build plan and per-shard completion markers"})
    return root


def write_rows(path: str | Path, house_rows: slice, arrays: dict[str, np.ndarray]) -> None:
    """Write one shard's rows of every array (house arrays at ``house_rows``, chunk arrays
    at the matching chunk rows)."""
    root = Location(path).open_group(mode="r+")
    chunk_rows = slice(house_rows.start * CHUNKS_PER_HOUSE, house_rows.stop * CHUNKS_PER_HOUSE)
    for spec in array_specs():
        rows = house_rows if spec.per == "house" else chunk_rows
        root[spec.name][rows] = arrays[spec.name]


PLAN_FILE = f"{BUILD_DIR}/plan.json"
_MARKER = re.compile(r"shard_(\d+)\.json")


def _marker_rel(shard: int) -> str:
    return f"{BUILD_DIR}/shard_{shard:05d}.json"


def marker_path(path: str | Path, shard: int) -> Path | str:
    """The marker file of a shard: a Path for a local store, a URL for a remote one."""
    loc = Location(path)
    return loc.path / _marker_rel(shard) if not loc.is_url else f"{loc.text}/{_marker_rel(shard)}"


def mark_done(path: str | Path, shard: int, stats: dict) -> None:
    """Atomically record a shard as complete (after all its rows are written)."""
    Location(path).write_text(_marker_rel(shard), json.dumps(stats, sort_keys=True))


def read_marker(path: str | Path, shard: int) -> dict | None:
    """A complete shard's stats; None when it is not marked (or its marker is unreadable)."""
    try:
        return parse_json(Location(path).read_text(_marker_rel(shard)))
    except (OSError, ValueError):
        return None


def done_shards(path: str | Path) -> set[int]:
    return {int(_MARKER.fullmatch(n).group(1)) for n in Location(path).list_names(BUILD_DIR, _MARKER.pattern)}


def write_plan(path: str | Path, plan: list) -> None:
    """The build plan, ``_build/plan.json``: the last thing a creation writes."""
    Location(path).write_text(PLAN_FILE, json.dumps(plan))


def creation_stamp(path: str | Path) -> str:
    """Text that changes whenever the store is created anew (its plan file's modification
    time, or its object's ETag / last-modified on an object store); "" with no plan."""
    loc = Location(path)
    if not loc.is_url:
        plan = loc.path / PLAN_FILE
        return str(plan.stat().st_mtime_ns) if plan.is_file() else ""
    loc.refresh(BUILD_DIR)
    try:
        info = loc.fs.info(f"{loc.root}/{PLAN_FILE}")
    except FileNotFoundError:
        return ""
    for key in ("mtime", "LastModified", "last_modified", "updated", "created", "ETag", "etag"):
        if info.get(key) is not None:
            return str(info[key])
    return str(info.get("size", ""))


def root_attributes_raw(path: str | Path) -> dict | None:
    """The root group's attributes as stored, without opening the store (None when there
    is no root ``zarr.json`` or it is not JSON)."""
    try:
        return parse_json(Location(path).read_text("zarr.json")).get("attributes") or {}
    except (OSError, ValueError, AttributeError):
        return None


def open_root(path: str | Path, mode: str = "r") -> zarr.Group:
    """Open a dataset store (a local path or a URL), refusing what is not one with a
    one-line reason."""
    loc = Location(path)
    path = loc.path if not loc.is_url else loc.text
    if not loc.exists():
        raise InputError(path, "no such store")
    if (why := loc.not_a_store()) is not None:
        raise InputError(path, why)
    try:
        root = loc.open_group(mode=mode)
    except Exception as exc:
        raise InputError(path, f"not a Zarr store ({exc.__class__.__name__}: {exc})") from None
    if root.attrs.get("schema_name") != SCHEMA_NAME:
        raise InputError(path, f"not an {SCHEMA_NAME} store (schema_name is {root.attrs.get('schema_name')!r})")
    version = root.attrs.get("schema_version")
    if version != SCHEMA_VERSION:
        newer = isinstance(version, int) and version > SCHEMA_VERSION
        raise InputError(path, f"schema version {version!r}, " + (f"newer than this code, which reads {SCHEMA_VERSION} "
                                                                 "(update archcomplete)" if newer else
                                                                 f"this code reads {SCHEMA_VERSION}"))
    return root


DAMAGED_ADVICE = "the store is damaged; build it again (data build --overwrite) or restore a copy"


@contextmanager
def decoding(store: str | Path, what: str) -> Iterator[None]:
    """Reads of ``what`` in the block: a chunk that does not decode (a damaged file; Zarr's
    codecs raise RuntimeError, ValueError and others) is one line naming the store and what
    was read. An OSError (a full disk, a lost connection) and an InputError pass as they are."""
    try:
        yield
    except (OSError, InputError):
        raise
    except Exception as exc:
        raise InputError(store, f"{what} cannot be decoded ({exc.__class__.__name__}: {first_line(exc)}): "
                                f"{DAMAGED_ADVICE}") from None


def store_fingerprint(path: str | Path) -> str:
    """The store's content hash. The build is deterministic in its plan (inputs' sha256,
    augmentations, settings, the build code's digest), so the plan hash plus the recorded
    summary identify the content without reading every chunk."""
    import hashlib

    attrs = open_root(path).attrs
    blob = [attrs.get("plan_hash"), attrs.get("code_version"), attrs.get("code_digest"), attrs.get("summary"),
            attrs.get("complete")]
    return hashlib.sha256(json.dumps(blob, sort_keys=True, default=str).encode()).hexdigest()


def shard_plan(root: zarr.Group) -> tuple[int, int]:
    """(houses, houses per shard) the store was planned with."""
    attrs: dict[str, Any] = dict(root.attrs)
    return int(attrs.get("n_houses", 0)), max(1, int(attrs.get("houses_per_shard", 1)))


def unbuilt_shards(path: str | Path, houses: int, per_shard: int) -> list[int]:
    """The shards of the plan without a completion marker: a build killed, failed or still
    running. Their rows read as empty, invalid houses."""
    return sorted(set(range(shard_count(houses, per_shard))) - done_shards(path))


def incomplete_build(path: str | Path, root: zarr.Group | None = None) -> tuple[str, list[int]] | None:
    """(why the store is not a finished build, in words; its unbuilt shards), or None when it
    is one (its markers are then not listed)."""
    root = root if root is not None else open_root(path)
    if root.attrs.get("complete") is True:
        return None
    houses, per_shard = shard_plan(root)
    missing = unbuilt_shards(path, houses, per_shard)
    total = shard_count(houses, per_shard)
    return (f"its build has not finished ({total - len(missing)} of {total} shards built; the rest read as empty "
            "houses): run the same data build command again to finish it"), missing


def open_dataset(path: str | Path, complete: bool = True):
    """An xarray view of the store: lazy arrays with their dimension names and attributes.
    A store whose build has not finished is refused unless ``complete`` is False, to look at
    the rows built so far: those of the shards ``unbuilt_shards`` does not name (a row of one
    it names may be empty or partly written)."""
    import xarray as xr

    root = open_root(path)  # refuse what is not a dataset store
    if complete and (unfinished := incomplete_build(path, root)) is not None:
        raise InputError(path, f"{unfinished[0]}, or open it with complete=False to read the rows built so far")
    loc = Location(path)
    return xr.open_zarr(loc.store_like(), consolidated=False, zarr_format=3, mask_and_scale=False, **loc.zarr_kwargs())
