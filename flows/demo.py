"""The main job on the embedded defaults (``make demo``): the whole pipeline DAG on one
machine with no configuration.

A Prefect server is started on loopback for the run (its UI shows the DAG live; the console
shows every task's log), the store is built from procedural houses plus the real house
files found beside the checkout (``../shared/realdata`` or ``$ARCHCOMPLETE_REALDATA``) on a
local Dask cluster, every model starts from the package's pretrained weights and is
fine-tuned on that store (the ``finetune`` preset; ``--from-scratch`` trains the ``tiny``
preset from nothing instead), and the output folder ends up with the store, the runs, the
evaluation report and sample designs, within 15 minutes on 2 cores. Run it again and every
step comes from the cache.

    python -m flows.demo --out out/demo [--procedural 8] [--realdata DIR] [--from-scratch]
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

# fine-tuning steps from the shipped weights (the finetune preset) within the demo's time on 2 cores
FINETUNE_STEPS = {"vqgan": 150, "transformer": 100, "upsampler1": 60, "upsampler2": 60, "upsampler3": 60}
# --from-scratch: tiny-preset step counts that keep the demo within its time on 2 CPU cores
DEMO_STEPS = {"vqgan": 200, "transformer": 150, "upsampler1": 150, "upsampler2": 600, "upsampler3": 60}
# the procedural houses' seed: the shipped weights trained on seed 0's houses, so a fine-tuned
# run has seen those too and none of them could be held out (train/split.py); seed 1's are new
DEMO_SEED = 1
DEMO_EVALUATION = {"samples": 32, "refs": 32, "points": 2048, "completion_inputs": 4, "completions": 4,
                   "upsampler_patches": 32, "heldout_houses": 4}


def listing(out: Path, depth: int = 2) -> list[str]:
    """The output folder, two levels deep, with sizes (hidden cache folders left out)."""
    def size(p: Path) -> int:
        return p.stat().st_size if p.is_file() else sum(f.stat().st_size for f in p.rglob("*") if f.is_file())

    lines = []

    def walk(folder: Path, level: int) -> None:
        for p in sorted(folder.iterdir()):
            if p.name.startswith("."):
                continue
            lines.append(f"{'  ' * level}{p.name}{'/' if p.is_dir() else ''}  {size(p) / 1e6:.2f} MB")
            if p.is_dir() and level + 1 < depth and not p.name.endswith(".zarr"):
                walk(p, level + 1)
    walk(out, 0)
    return lines


def main() -> None:
    from archcomplete.errors import InputError
    from archcomplete.realdata import realdata_folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/demo")
    ap.add_argument("--procedural", type=int, default=8)
    ap.add_argument("--realdata", help="folder of real house files (default: ../shared/realdata if present)")
    ap.add_argument("--designs", type=int, default=4)
    ap.add_argument("--from-scratch", action="store_true",
                    help="train the tiny preset from nothing instead of fine-tuning the shipped weights")
    a = ap.parse_args()
    try:
        realdata = realdata_folder(a.realdata)
    except InputError as exc:   # a mistyped folder would leave every real house out
        ap.error(str(exc))
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    from flows.server import drain_prefect_clients, local_server, server_env

    t0 = time.monotonic()
    home = out / ".prefect"
    print(f"starting a Prefect server on 127.0.0.1 (PREFECT_HOME={home}) ...", flush=True)
    with local_server(home) as api:
        os.environ.update(server_env(home, api))
        print(f"Prefect UI: {api.removesuffix('/api')} — the DAG runs there while this lasts", flush=True)
        from flows.pipeline import pipeline  # prefect reads PREFECT_API_URL on import

        result = pipeline(out=str(out), procedural=a.procedural, augment=2, seed=DEMO_SEED, houses_per_shard=4,
                          workers=2, realdata=str(realdata) if realdata else None,
                          preset="tiny" if a.from_scratch else "finetune",
                          steps=DEMO_STEPS if a.from_scratch else FINETUNE_STEPS,
                          init_from=None if a.from_scratch else "pretrained",
                          parallel=2, evaluation=DEMO_EVALUATION, designs=a.designs, detail_to=256,
                          detail_designs=1)
        drain_prefect_clients()
    wall = time.monotonic() - t0
    cached = sum(s["cached"] for s in result["steps"])
    print(f"\ndemo finished in {wall / 60:.1f} min ({cached} of {len(result['steps'])} steps from the cache)")
    print(f"store: {result['store']} ({result['build']['houses_valid']} houses, {len(result['failures'])} failures)")
    print(f"report: {result['evaluation']['html']}")
    print("\n".join(listing(out)))
    (out / "demo.json").write_text(json.dumps({"wall_s": round(wall, 1), **result}, indent=1, default=str))


if __name__ == "__main__":
    main()
