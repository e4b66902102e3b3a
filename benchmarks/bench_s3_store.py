"""A dataset store in S3 against the same store on local disk, side by side in one run.

Starts moto's S3 server on 127.0.0.1 (in this process, threaded; the build's Dask workers reach
it over HTTP) and points the documented variables at it (AWS_ENDPOINT_URL, the keys), then
builds the same procedural houses on the same number of Dask workers to a local folder and to
``s3://bench/ds.zarr``; prints both times and their ratio, the bytes stored, the time to
validate and to read every array back, and checks the two stores are equal array for array.

    python benchmarks/bench_s3_store.py [--houses 3] [--workers 2]
"""

from __future__ import annotations

import argparse
import os
import socket
import tempfile
import time
from pathlib import Path

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--houses", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()

    import logging

    from moto.server import ThreadedMotoServer

    logging.getLogger("werkzeug").setLevel(logging.ERROR)       # not one line per request
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    server = ThreadedMotoServer(ip_address="127.0.0.1", port=port, verbose=False)
    server.start()
    os.environ.update(AWS_ACCESS_KEY_ID="bench", AWS_SECRET_ACCESS_KEY="bench", AWS_DEFAULT_REGION="us-east-1",
                      AWS_ENDPOINT_URL=f"http://127.0.0.1:{port}", NO_PROXY="127.0.0.1")
    import s3fs

    from archcomplete.dataset.build import BuildConfig, run_build
    from archcomplete.store.layout import array_specs
    from archcomplete.store.location import Location
    from archcomplete.store.validate import validate_store

    s3fs.S3FileSystem().mkdir("bench")
    cfg = BuildConfig(houses_per_shard=1)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            stores = {"local": Path(tmp) / "ds.zarr", "s3": "s3://bench/ds.zarr"}
            seconds = {}
            for name, store in stores.items():
                t0 = time.perf_counter()
                summary = run_build([], store, a.houses, cfg, workers=a.workers)
                seconds[name] = time.perf_counter() - t0
                assert summary["complete"], summary
                t0 = time.perf_counter()
                problems = validate_store(store)
                t_valid = time.perf_counter() - t0
                t0 = time.perf_counter()
                root = Location(store).open_group("r")
                arrays = {s.name: root[s.name][:] for s in array_specs()}
                t_read = time.perf_counter() - t0
                seconds[name + "_arrays"] = arrays
                print(f"{name:>5}: build {seconds[name]:.1f} s ({a.houses} houses, {a.workers} workers), "
                      f"{summary['bytes_on_disk'] / 2**20:.1f} MiB, validate {t_valid:.1f} s "
                      f"({'valid' if not problems else problems}), read every array {t_read:.1f} s", flush=True)
            same = all(np.array_equal(v, seconds["s3_arrays"][k]) for k, v in seconds["local_arrays"].items())
            print(f"S3 / local build time: {seconds['s3'] / seconds['local']:.2f}x; equal array for array: {same}")
    finally:
        server.stop()


if __name__ == "__main__":
    main()
