"""What the IFC geometry kernel's time limit costs, measured side by side in one run.

For each IFC house (by default the real ones in ../shared/realdata/ifc), reads it with the
geometry kernel in this process and in the forked child that ``max_geometry_s`` bounds
(``geometry/time_limited.py``), best of N each, and prints both times, the difference, the
ratio, and whether the two give the same shapes (vertices, faces and labels).

    python benchmarks/bench_ifc_kernel.py [IFC ...] [--repeat N]
"""

from __future__ import annotations

import argparse
import time
from functools import partial
from pathlib import Path

import numpy as np

from archcomplete.geometry.ifc import read_ifc_file
from archcomplete.geometry.ingest_config import IngestConfig
from archcomplete.geometry.labels import Labeller

REALDATA = Path(__file__).resolve().parents[2] / "shared" / "realdata"


def best_of(fn, repeat: int) -> tuple[float, object]:
    result = fn()      # warm-up: the first read of a process imports the kernel
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - t0)
    return min(times), result


def same_shapes(a, b) -> bool:
    return len(a) == len(b) and all(
        np.array_equal(x.vertices, y.vertices) and np.array_equal(x.faces, y.faces) and x.label == y.label
        for x, y in zip(a, b))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args()
    files = args.files or sorted((REALDATA / "ifc").glob("*.ifc"))
    limit = IngestConfig().max_geometry_s
    print(f"{'house':<24} {'shapes':>6} {'in-process s':>12} {'child s':>9} {'child - in':>10} {'ratio':>6} same")
    for path in files:
        inside, a = best_of(partial(read_ifc_file, path, Labeller(), None), args.repeat)
        child, b = best_of(partial(read_ifc_file, path, Labeller(), limit), args.repeat)
        a, b = a[0], b[0]
        print(f"{path.name:<24} {len(a):>6} {inside:>12.3f} {child:>9.3f} {child - inside:>+10.3f} "
              f"{child / inside:>6.2f} {'yes' if same_shapes(a, b) else 'NO'}")


if __name__ == "__main__":
    main()
