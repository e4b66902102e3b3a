"""Creating, writing (one shard at a time) and opening the dataset store (Zarr v3).

Every array is chunked so that one shard's rows belong to one writer: the bool volumes are
sharded (Blosc zstd + bitshuffle inside), the metadata arrays chunked by the same rows.
Two writers in one shard lose data (DESIGN.md §4), so the build gives each shard to one
task, and a shard counts as written only once its marker exists.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import zarr
from zarr.codecs import BloscCodec

from archcomplete.errors import InputError
from archcomplete.store.layout import (
    BUILD_DIR,
    CHUNKS_PER_HOUSE,
    SCHEMA_NAME,
    SCHEMA_VERSION,
    array_specs,
    leading,
    shard_rows,
)

COMPRESSOR = BloscCodec(cname="zstd", clevel=3, shuffle="bitshuffle")


def create_store(path: str | Path, n_houses: int, houses_per_shard: int, attrs: dict) -> zarr.Group:
    """Create the empty store (overwriting nothing: the path must not hold a store)."""
    root = zarr.open_group(str(path), mode="w-", zarr_format=3)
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
    root = zarr.open_group(str(path), mode="r+")
    chunk_rows = slice(house_rows.start * CHUNKS_PER_HOUSE, house_rows.stop * CHUNKS_PER_HOUSE)
    for spec in array_specs():
        rows = house_rows if spec.per == "house" else chunk_rows
        root[spec.name][rows] = arrays[spec.name]


def marker_path(path: str | Path, shard: int) -> Path:
    return Path(path) / BUILD_DIR / f"shard_{shard:05d}.json"


def mark_done(path: str | Path, shard: int, stats: dict) -> None:
    """Atomically record a shard as complete (after all its rows are written)."""
    target = marker_path(path, shard)
    tmp = target.with_suffix(".tmp")
    tmp.write_text(json.dumps(stats, sort_keys=True))
    os.replace(tmp, target)


def done_shards(path: str | Path) -> set[int]:
    folder = Path(path) / BUILD_DIR
    if not folder.is_dir():
        return set()
    return {int(p.stem.split("_")[1]) for p in folder.glob("shard_*.json")}


def open_root(path: str | Path, mode: str = "r") -> zarr.Group:
    """Open a dataset store, refusing what is not one with a one-line reason."""
    path = Path(path)
    if not path.exists():
        raise InputError(path, "no such store")
    try:
        root = zarr.open_group(str(path), mode=mode)
    except Exception as exc:
        raise InputError(path, f"not a Zarr store ({exc.__class__.__name__}: {exc})") from None
    if root.attrs.get("schema_name") != SCHEMA_NAME:
        raise InputError(path, f"not an {SCHEMA_NAME} store (schema_name is {root.attrs.get('schema_name')!r})")
    if root.attrs.get("schema_version") != SCHEMA_VERSION:
        raise InputError(path, f"schema version {root.attrs.get('schema_version')!r}, this code reads {SCHEMA_VERSION}")
    return root


def open_dataset(path: str | Path):
    """An xarray view of the store: lazy arrays with their dimension names and attributes."""
    import xarray as xr

    open_root(path)  # refuse what is not a dataset store
    return xr.open_zarr(str(path), consolidated=False, zarr_format=3, mask_and_scale=False)
