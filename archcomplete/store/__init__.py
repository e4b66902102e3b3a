"""The Zarr dataset store: layout, writing by shard, validation, and an xarray view."""


def open_dataset(path, complete: bool = True):
    """The store (a local path or an fsspec URL such as ``s3://bucket/ds.zarr``) as an
    ``xarray.Dataset`` (lazy, dask-backed): houses, l8..l64, metadata. A store whose build has
    not finished is refused unless ``complete`` is False."""
    from archcomplete.store.zarr_store import open_dataset as _open

    return _open(path, complete=complete)


__all__ = ["open_dataset"]
