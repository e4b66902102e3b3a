"""``make pretrained``: the package's shipped weights, from nothing, in one command.

The whole pipeline DAG with the ``cpu`` preset on a paper-scale procedural store (1500
houses, the last 100 held out of every model's training, whole sources), two trainings side
by side on a 2-core machine; then the evaluation on those held-out houses and on the real
house files beside the checkout (which no model saw), and every run exported to
``archcomplete/pretrained/NAME/`` as weights only with its model card.

    python -m flows.pretrained --out out/pretrained [--procedural 1500] [--package archcomplete/pretrained]

A run that is stopped resumes where it stopped: run the same command again (the pipeline's
steps are cached and each training continues from its last checkpoint).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

PRESET = "cpu"
HELDOUT = 100
EVALUATION = {"samples": 256, "refs": HELDOUT, "points": 2048, "completion_inputs": 8, "completions": 10,
              "upsampler_patches": 256, "heldout_houses": HELDOUT}
DESCRIPTIONS = {
    "vqgan": "3D Voxel VQGAN (paper §4.2.1): 64^3 occupancy to 8^3 tokens of a 512-code codebook and back.",
    "transformer": "Mini-GPT over the VQGAN's 512 tokens (paper §4.2.2); names its VQGAN pretrained:vqgan.",
    "upsampler1": "Stage-2 level 1 (paper §4.3): 3D conditional DDPM, 8^3 -> 16^3 patches (64^3 -> 128^3 designs).",
    "upsampler2": "Stage-2 level 2: 8^3 -> 16^3 patches (128^3 -> 256^3 designs; the cpu preset's 3 m patches).",
    "upsampler3": "Stage-2 level 3: 8^3 -> 16^3 patches (256^3 -> 512^3 designs; the cpu preset's 1.5 m patches).",
}


def model_figures(name: str, tables: dict, real: dict) -> dict:
    """The held-out figures of one model, from the evaluation tables and the real-house rows."""
    if name == "vqgan":
        rec = tables.get("reconstruction") or {}
        out = {k: rec.get(k) for k in ("heldout_houses", "heldout_iou_mean", "heldout_iou_min", "codes_used",
                                       "train_iou_mean") if k in rec}
        if "vqgan_iou" in real:
            out["real_houses_iou_mean"] = round(real["vqgan_iou"], 4)
        return out
    if name == "transformer":
        u = tables.get("unconditional") or {}
        return {k: u[k] for k in ("samples", "references", "cov", "mmd", "nna", "empty_rate", "nonempty_rate")
                if k in u}
    level = int(name[-1])
    rows = [r for r in tables.get("upsamplers") or [] if r.get("level") == level]
    out = {f"heldout_patches_{k}": v for k, v in (rows[0] if rows else {}).items() if k not in ("run", "level")}
    # the whole-house test runs the three levels together: the same figures on every level's card
    out |= {f"real_houses_512_{k}": round(v, 4) for k, v in real.items()}
    return out


def export_all(out: Path, package: Path, result: dict, real_rows: list[dict], wall: dict,
               heldout: int = HELDOUT) -> list[Path]:
    """Every run of the pipeline's result into ``package`` with its card."""
    from archcomplete.evaluate.realdata import summary
    from archcomplete.train.export import export_run

    tables = json.loads(Path(result["evaluation"]["tables"]).read_text())
    real = summary(real_rows) if real_rows else {}
    real_vq = {"vqgan_iou": real["vqgan_iou"]} if "vqgan_iou" in real else {}
    real_up = {k: v for k, v in real.items() if k.startswith(("model_", "subdivision_"))}
    build = result.get("build") or {}
    written = []
    for name, run in result["runs"].items():
        card = {"model": name, "description": DESCRIPTIONS[name], "preset": PRESET, "seed": 0,
                "reproduce": "make pretrained (python -m flows.pretrained); see flows/pretrained.py",
                "data": {"store": "procedural houses, `archcomplete data build --procedural "
                                  f"{build.get('houses_in', '?')}` (seed 0, one variant each)",
                         "houses": build.get("houses_valid")},
                "training_houses": (build.get("houses_valid") or 0) - heldout,
                "heldout": f"the store's last {heldout} valid houses (whole sources), never trained on; "
                           "real-house figures: the files in ../shared/realdata, never trained on",
                "wall_s": wall.get(name),
                "figures": model_figures(name, tables, real_vq if name == "vqgan" else real_up)}
        ref = "pretrained:vqgan" if name == "transformer" else None
        written.append(export_run(run, package / name, card, vqgan_ref=ref))
    (package / "real_houses.json").write_text(json.dumps({"rows": real_rows, "summary": real}, indent=1) + "\n")
    return written


def main() -> None:
    from archcomplete.realdata import default_realdata

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/pretrained", help="where the store, runs and report go")
    ap.add_argument("--procedural", type=int, default=1500, help="procedural houses in the store")
    ap.add_argument("--package", type=Path, default=Path(__file__).resolve().parents[1] / "archcomplete" / "pretrained",
                    help="where the shipped weights are written")
    ap.add_argument("--realdata", help="real house files for the never-seen figures (default: ../shared/realdata)")
    ap.add_argument("--smoke", action="store_true",
                    help="a check of the whole flow in minutes: 2 steps per model, 2 held-out houses, a small evaluation")
    a = ap.parse_args()
    steps, evaluation, heldout = None, EVALUATION, HELDOUT
    if a.smoke:
        steps = {m: 2 for m in ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")}
        heldout = 2
        evaluation = EVALUATION | {"samples": 4, "refs": 2, "completion_inputs": 1, "completions": 2,
                                   "upsampler_patches": 4, "heldout_houses": heldout}
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)

    from flows.server import drain_prefect_clients, local_server, server_env

    t0 = time.monotonic()
    home = out / ".prefect"
    with local_server(home) as api:
        os.environ.update(server_env(home, api))
        from flows.pipeline import pipeline

        result = pipeline(out=str(out), procedural=a.procedural, augment=1, houses_per_shard=16, workers=2,
                          preset=PRESET, parallel=2, evaluation=evaluation, designs=2 if a.smoke else 8,
                          detail_to=512, detail_designs=1, steps=steps)
        drain_prefect_clients()
    wall = {s["step"].removeprefix("train-"): s["seconds"] for s in result["steps"]}
    print(f"pipeline finished in {(time.monotonic() - t0) / 60:.1f} min", flush=True)

    from archcomplete.evaluate.realdata import evaluate_real_houses, real_house_grids
    from archcomplete.train.inference import load_upsampler, load_vqgan

    realdata = a.realdata or default_realdata()
    rows = []
    if realdata:
        runs = result["runs"]
        rows = evaluate_real_houses(real_house_grids(Path(realdata)), load_vqgan(runs["vqgan"]),
                                    [load_upsampler(runs[f"upsampler{lv}"]) for lv in (1, 2, 3)],
                                    say=lambda m: print(m, flush=True))
    for path in export_all(out, a.package, result, rows, wall, heldout):
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


if __name__ == "__main__":
    main()
