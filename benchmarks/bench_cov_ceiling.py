"""The ceiling of COV / MMD / 1-NNA at the evaluation's set sizes: training houses scored as if
they were samples, raw and through the VQGAN, against the held-out references, with the same
surface points as ``evaluate/suite.py``. A generator that reproduced training houses perfectly
would score this; a sample COV near it is as good as the protocol can tell.

    python benchmarks/bench_cov_ceiling.py [--data out/pretrained/dataset.zarr] [--vqgan pretrained] [--n 100]

The held-out references are the store's last ``--n`` houses (``make pretrained``'s split); the
stand-in samples are ``--n`` training houses spread evenly over the rest.
"""

from __future__ import annotations

import argparse

import numpy as np
import zarr

from archcomplete.evaluate.config import EvalConfig
from archcomplete.evaluate.metrics import mmd_cov_1nna_from, pairwise_chamfer
from archcomplete.evaluate.points import sample_points
from archcomplete.evaluate.suite import reference_seed
from archcomplete.train.inference import load_vqgan


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default="out/pretrained/dataset.zarr")
    ap.add_argument("--vqgan", default="pretrained", help="a VQGAN run, or pretrained")
    ap.add_argument("--n", type=int, default=100, help="references (held out) and stand-in samples")
    a = ap.parse_args()
    cfg = EvalConfig()   # its points per shape and seeds, as the evaluation draws them
    houses = zarr.open_group(a.data, mode="r")["houses"]
    total = houses.shape[0]
    if total < 2 * a.n:
        raise SystemExit(f"{a.data}: {total} houses, needs at least {2 * a.n} for --n {a.n}")
    ref_rows = list(range(total - a.n, total))
    train_rows = np.linspace(0, total - a.n - 1, a.n).round().astype(int).tolist()
    refs = [np.asarray(houses[r]).astype(bool) for r in ref_rows]
    stand_ins = [np.asarray(houses[r]).astype(bool) for r in train_rows]
    ref_pts = [sample_points(g, cfg.points, seed=reference_seed(cfg, r)) for r, g in zip(ref_rows, refs)]
    rr = pairwise_chamfer(ref_pts)
    vq = load_vqgan(a.vqgan)
    decoded: list[np.ndarray] = []
    for s in range(0, len(stand_ins), 8):
        decoded += list(vq.reconstruct_grids(np.stack(stand_ins[s:s + 8])))
    print(f"{a.n} training houses as samples against the last {a.n} houses of {a.data}")
    print(f"{'stand-in samples':<28}{'COV (%)':>9}{'MMD':>11}{'1-NNA (%)':>11}")
    for label, grids in (("training houses", stand_ins), ("through the VQGAN", decoded)):
        pts = [sample_points(g, cfg.points, seed=cfg.seed + i) for i, g in enumerate(grids)]
        m = mmd_cov_1nna_from(pairwise_chamfer(pts, ref_pts), pairwise_chamfer(pts), rr)
        print(f"{label:<28}{100 * m['cov']:>9.1f}{m['mmd']:>11.6f}{100 * m['nna']:>11.1f}", flush=True)


if __name__ == "__main__":
    main()
