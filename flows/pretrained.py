"""``make pretrained``: the package's shipped weights, from nothing, in one command.

The whole pipeline DAG with the ``cpu`` preset on a paper-scale procedural store (1500
houses, the last 100 held out of every model's training, whole sources), two trainings side
by side on a 2-core machine; then, on those held-out houses and on the real house files
beside the checkout (which no model saw): the evaluation, each level's DDIM steps and eta
chosen by a held-out sweep, the whole-house detail test; and every run exported to
``archcomplete/pretrained/NAME/`` as weights only with its model card.

    python -m flows.pretrained --out out/pretrained [--procedural 1500] [--package archcomplete/pretrained]
    python -m flows.pretrained --out out/pretrained --from-runs    # evaluate and export the runs there again
    python -m flows.pretrained --out out/pretrained --from-runs --levels-only   # the levels alone, cached
    python -m flows.pretrained --out out/pretrained --from-runs --only upsampler3   # one level anew

``--only`` ships the levels it names from OUT/runs and keeps the other shipped weights: the
way to ship a level retrained with a changed recipe (``archcomplete train upsampler --level 3
--preset cpu --holdout 100 --data OUT/dataset.zarr --out OUT/runs/upsampler3``) without
retraining the rest. The whole-house test runs the three levels together, so its figures are
measured again with the new level and rewritten on every level's card.

A run that is stopped resumes where it stopped: run the same command again (the pipeline's
steps are cached and each training continues from its last checkpoint).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import time
from pathlib import Path

PRESET = "cpu"
HELDOUT = 100
MODELS = ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")
# as many samples as references: 1-NNA's 50 % holds only for sets of equal size
EVALUATION = {"samples": HELDOUT, "refs": HELDOUT, "points": 2048, "completion_inputs": 8, "completions": 10,
              "upsampler_patches": 256, "heldout_houses": HELDOUT}
# DDIM (steps, eta) tried per level, each read by both decisions (voxels/decision.py: p > 1/2,
# or the highest expected IoU; one sampling serves both)
SWEEP = tuple((steps, eta, decision) for steps, eta in ((1, 0.0), (5, 0.0), (10, 0.0), (10, 1.0), (25, 0.0))
              for decision in ("half", "iou"))
DESCRIPTIONS = {
    "vqgan": "3D Voxel VQGAN (paper §4.2.1): 64^3 occupancy to 8^3 tokens of a 512-code codebook and back.",
    "transformer": "Mini-GPT over the VQGAN's 512 tokens (paper §4.2.2); names its VQGAN pretrained:vqgan.",
    "upsampler1": "Stage-2 level 1 (paper §4.3): 3D conditional DDPM, 8^3 -> 16^3 patches (64^3 -> 128^3 designs).",
    "upsampler2": "Stage-2 level 2: 8^3 -> 16^3 patches (128^3 -> 256^3 designs; the cpu preset's 3 m patches).",
    "upsampler3": "Stage-2 level 3: 8^3 -> 16^3 patches (256^3 -> 512^3 designs; the cpu preset's 1.5 m patches).",
}


def model_figures(name: str, tables: dict, sweep: dict, real: dict) -> dict:
    """The held-out figures of one model: the evaluation tables, its level's sampler sweep, the
    real-house summary."""
    if name == "vqgan":
        rec = tables.get("reconstruction") or {}
        out = {k: rec[k] for k in ("heldout_houses", "heldout_iou_mean", "heldout_iou_min", "heldout_codes_used",
                                   "codebook_size") if k in rec}
        if "vqgan_iou" in real:
            out["real_houses_iou_mean"] = round(real["vqgan_iou"], 4)
        return out
    if name == "transformer":
        u, s = tables.get("unconditional") or {}, tables.get("samples") or {}
        out = {f"{k}": u[k] for k in ("samples", "refs", "cov", "mmd", "nna", "nna_ideal") if k in u}
        out |= {"empty_rate": s.get("empty_rate"), "references": (tables.get("references") or {}).get("kind")}
        c = tables.get("completion") or {}
        out |= {f"completion_{k}": c.get(k) for k in ("inputs", "k", "keep", "uhd", "tmd")}
        return out
    level = int(name[-1])
    rows = sweep.get(level, [])
    chosen = next((r for r in rows if r.get("chosen")), {})
    out = {"heldout_patches": chosen.get("patches"), "sampler": chosen.get("sampler"),
           "model_iou": chosen.get("model_iou"), "model_iou_threshold_only": chosen.get("model_iou_plain"),
           "subdivision_iou": chosen.get("subdivision_iou"),
           "sweep": {r["sampler"]: round(r["model_iou"], 4) for r in rows}}
    # the whole-house test runs the three levels together: the same figures on every level's card
    out |= {f"real_houses_512_{k}": round(v, 4) for k, v in real.items() if k != "vqgan_iou" and k != "houses"}
    return out


def ensure_splits(runs: dict, store: str, heldout: int) -> None:
    """Record the split of runs trained before splits were recorded (their --holdout is known)."""
    from archcomplete.train.split import make_split, record_split, run_split

    split = None
    for name, run in runs.items():
        if run_split(run, name) is None:
            split = split or make_split(store, heldout)
            record_split(run, split)
            print(f"{run}: recorded its split (--holdout {heldout}: {split.houses} training houses)", flush=True)


def sweep_levels(runs: dict, store: str, limit: int, levels=(1, 2, 3)) -> tuple[dict, dict]:
    """Per level of ``levels``: the sampler its held-out sweep chose, and the sweep's rows; any
    other level keeps the sampler its run ships with (no rows)."""
    from archcomplete.models.diffusion import Sampler
    from archcomplete.train.inference import load_upsampler
    from archcomplete.train.split import positions_of, run_split, unseen_rows
    from archcomplete.upsample.evaluate import sampler_sweep

    chosen, rows = {}, {}
    for level in (1, 2, 3):
        name = f"upsampler{level}"
        run = load_upsampler(runs[name])
        if level not in levels:
            own = run.default_sampler()
            chosen[level] = (own.steps, own.eta, own.decision)
            continue
        held = positions_of(store, unseen_rows(store, [run_split(runs[name], name)]))
        best, table = sampler_sweep(run, store, held, [Sampler("ddim", s, e, decision=d) for s, e, d in SWEEP],
                                    limit=limit)
        for sampler, row in zip(SWEEP, table):
            row["chosen"] = sampler == (best.steps, best.eta, best.decision)
            print(f"level {level} {row['sampler']:>16}: model {row['model_iou']:.4f} (threshold only "
                  f"{row['model_iou_plain']:.4f}), subdivision {row['subdivision_iou']:.4f}", flush=True)
        chosen[level], rows[level] = (best.steps, best.eta, best.decision), table
    return chosen, rows


def real_houses(runs: dict, chosen: dict, realdata: Path | None) -> list[dict]:
    from archcomplete.evaluate.realdata import evaluate_real_houses, houses_seen_by, real_house_grids
    from archcomplete.train.inference import load_upsampler, load_vqgan
    from archcomplete.train.split import run_split

    if realdata is None:
        return []
    ups = []
    for level in (1, 2, 3):
        run = load_upsampler(runs[f"upsampler{level}"])
        steps, eta, decision = chosen[level]
        ups.append(dataclasses.replace(run, train=dataclasses.replace(run.train, sample_steps=steps, sample_eta=eta,
                                                                      sample_decision=decision)))
    seen = houses_seen_by(realdata, [run_split(runs[m], m) for m in ("vqgan", "upsampler1", "upsampler2",
                                                                    "upsampler3")])
    if seen:   # the cards' real-house figures are of houses no model saw
        print(f"real houses left out, seen in training: {', '.join(seen)}", flush=True)
    return evaluate_real_houses(real_house_grids(realdata, skip=set(seen)), load_vqgan(runs["vqgan"]), ups,
                                say=lambda m: print(m, flush=True))


def evaluate_levels(runs: dict, store: str, limit: int, realdata: Path | None, cache: Path,
                    levels=(1, 2, 3)) -> tuple[dict, dict, list]:
    """Each level's sampler sweep and the whole-house test of the real houses, cached in
    ``cache`` under the digests of the runs they measured (the slow half of the evaluation:
    it can run while the transformer still trains, ``--levels-only``, and is reused after)."""
    from archcomplete.files import write_text_atomic
    from archcomplete.train.runs import checkpoint_digest

    key = {"runs": {m: checkpoint_digest(runs[m]) for m in MODELS if m != "transformer"},
           "limit": limit, "sweep": [list(s) for s in SWEEP], "realdata": str(realdata), "levels": list(levels)}
    if cache.exists():
        saved = json.loads(cache.read_text())
        if saved.get("key") == key:
            print(f"levels: the sweep and the real houses from {cache}", flush=True)
            return ({int(k): tuple(v) for k, v in saved["chosen"].items()}, {int(k): v for k, v in saved["sweep"].items()},
                    saved["real_houses"])
    chosen, sweep = sweep_levels(runs, store, limit, levels)
    rows = real_houses(runs, chosen, realdata)
    cache.parent.mkdir(parents=True, exist_ok=True)
    write_text_atomic(cache, json.dumps({"key": key, "chosen": chosen, "sweep": sweep, "real_houses": rows}, indent=1)
                      + "\n")
    return chosen, sweep, rows


def model_card(name: str, figures: dict, build: dict, wall_s: float | None, commit: str, heldout: int) -> dict:
    """What a model card says beside the figures export_run reads from the run itself."""
    return {"model": name, "description": DESCRIPTIONS[name], "preset": PRESET, "seed": 0,
            "reproduce": "make pretrained (python -m flows.pretrained); see flows/pretrained.py",
            "trained_at_commit": commit,
            "data": {"store": f"procedural houses: `archcomplete data build --procedural {build.get('houses_in')}` "
                              "(seed 0, one variant each)", "houses": build.get("houses_valid")},
            "training_houses": (build.get("houses_valid") or 0) - heldout,
            "heldout": f"the store's last {heldout} valid houses (whole sources), never trained on; "
                       "real-house figures: the files in ../shared/realdata, never trained on",
            "wall_s": wall_s, "figures": figures}


def export_all(runs: dict, package: Path, tables: dict, sweep: dict, chosen: dict, real_rows: list[dict],
               build: dict, wall: dict, commit: str, heldout: int = HELDOUT, names=MODELS) -> list[Path]:
    """The runs of ``names`` into ``package`` with their cards. The other shipped levels keep
    their weights and cards, but take the whole-house figures, which the three levels make together."""
    from archcomplete.evaluate.realdata import summary
    from archcomplete.files import write_text_atomic
    from archcomplete.train.export import card_markdown, export_run

    real = summary(real_rows) if real_rows else {}
    written = []
    for name in names:
        card = model_card(name, model_figures(name, tables, sweep, real), build, wall.get(name), commit, heldout)
        level = int(name[-1]) if name.startswith("upsampler") else None
        written.append(export_run(runs[name], package / name, card,
                                  vqgan_ref="pretrained:vqgan" if name == "transformer" else None,
                                  sampler=chosen.get(level) if level else None))
    for name in (n for n in MODELS if n.startswith("upsampler") and n not in names):
        kept = json.loads((package / name / "card.json").read_text())
        whole = {k: v for k, v in model_figures(name, tables, {}, real).items() if k.startswith("real_houses_512_")}
        kept["figures"] = {**kept.get("figures", {}), **whole}
        write_text_atomic(package / name / "card.json", json.dumps(kept, indent=1, default=str) + "\n")
        write_text_atomic(package / name / "card.md", card_markdown(kept))
    write_text_atomic(package / "real_houses.json", json.dumps({"rows": real_rows, "summary": real}, indent=1) + "\n")
    return written


def _pipeline(out: Path, procedural: int, steps: dict | None, evaluation: dict, smoke: bool) -> dict:
    from flows.server import drain_prefect_clients, local_server, server_env

    home = out / ".prefect"
    with local_server(home) as api:
        os.environ.update(server_env(home, api))
        from flows.pipeline import pipeline

        result = pipeline(out=str(out), procedural=procedural, augment=1, houses_per_shard=16, workers=2,
                          preset=PRESET, parallel=2, evaluation=evaluation, designs=2 if smoke else 8,
                          detail_to=512, detail_designs=1, steps=steps)
        drain_prefect_clients()
    return result


def export_levels(out: Path, only: tuple[str, ...], store: str, limit: int, realdata: Path | None, cache: Path,
                  package: Path, commit: str, heldout: int) -> None:
    """``--only``: the levels named from OUT/runs, beside the other shipped models."""
    from archcomplete.pretrained import shipped_run
    from archcomplete.store.zarr_store import open_root

    runs = {m: str(out / "runs" / m) if m in only else str(shipped_run(m, package)) for m in MODELS}
    ensure_splits({m: runs[m] for m in only}, store, heldout)
    chosen, sweep, rows = evaluate_levels(runs, store, limit, realdata, cache, tuple(int(m[-1]) for m in only))
    build = dict((open_root(store).attrs.get("summary") or {}))
    wall = {m: training_seconds(runs[m]) for m in only}
    for path in export_all(runs, package, {}, sweep, chosen, rows, build, wall, commit, heldout, names=only):
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")


def training_seconds(run: str | Path) -> float | None:
    """A run's training time from its metrics log (each record's step time times the steps since
    the record before): for runs trained outside the pipeline, which has no step record of them."""
    log = Path(run) / "metrics.jsonl"
    if not log.exists():
        return None
    total, last = 0.0, 0
    for line in log.read_text().splitlines():
        rec = json.loads(line)
        total += rec["seconds"] * (rec["step"] - last)
        last = rec["step"]
    return round(total, 1)


def _commit() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True,
                              cwd=Path(__file__).resolve().parents[1], check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> None:
    from archcomplete.errors import InputError
    from archcomplete.realdata import realdata_folder

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="out/pretrained", help="where the store, runs and report go")
    ap.add_argument("--procedural", type=int, default=1500, help="procedural houses in the store")
    ap.add_argument("--package", type=Path, default=Path(__file__).resolve().parents[1] / "archcomplete" / "pretrained",
                    help="where the shipped weights are written")
    ap.add_argument("--realdata", help="real house files for the never-seen figures (default: ../shared/realdata)")
    ap.add_argument("--from-runs", action="store_true",
                    help="skip the pipeline: evaluate and export the runs already in OUT/runs (trained on OUT/dataset.zarr)")
    ap.add_argument("--trained-at", help="with --from-runs: the commit the runs were trained at (default: this checkout's)")
    ap.add_argument("--levels-only", action="store_true",
                    help="with --from-runs: only the levels' sampler sweep and the real houses (cached for the next run)")
    ap.add_argument("--only", help="with --from-runs: ship only these levels (comma-separated, e.g. upsampler3) "
                                   "from OUT/runs; the other models stay the shipped weights")
    ap.add_argument("--smoke", action="store_true",
                    help="a check of the whole flow in minutes: 2 steps per model, 2 held-out houses, a small evaluation")
    a = ap.parse_args()
    out = Path(a.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    steps, evaluation, heldout, limit = None, EVALUATION, HELDOUT, EVALUATION["upsampler_patches"]
    if a.smoke:
        steps = {m: 2 for m in MODELS}
        heldout, limit = 2, 4
        evaluation = EVALUATION | {"samples": 2, "refs": 2, "completion_inputs": 1, "completions": 2,
                                   "upsampler_patches": 4, "heldout_houses": heldout}
    commit = a.trained_at or _commit()
    t0 = time.monotonic()
    store = str(out / "dataset.zarr")
    runs = {m: str(out / "runs" / m) for m in MODELS}
    from archcomplete.evaluate.report import rewrite_report
    from archcomplete.evaluate.suite import EvalConfig, evaluate_models
    from archcomplete.store.zarr_store import open_root

    eval_dir = out / "evaluation"
    try:
        realdata = realdata_folder(a.realdata)
    except InputError as exc:
        ap.error(str(exc))
    levels_cache = eval_dir / "levels.json"
    if a.only:
        only = tuple(m.strip() for m in a.only.split(",") if m.strip())
        if not a.from_runs or a.levels_only:
            ap.error("--only goes with --from-runs (and not --levels-only)")
        if not only or any(m not in MODELS[2:] for m in only):
            ap.error(f"--only names levels: {', '.join(MODELS[2:])} (the transformer's tokens are the shipped VQGAN's)")
        export_levels(out, only, store, limit, realdata, levels_cache, a.package, commit, heldout)
        return
    if a.levels_only:
        if not a.from_runs:
            ap.error("--levels-only goes with --from-runs")
        ensure_splits({m: r for m, r in runs.items() if m != "transformer"}, store, heldout)
        evaluate_levels(runs, store, limit, realdata, levels_cache)
        return
    if a.from_runs:   # runs trained earlier (perhaps before splits were recorded): evaluate them here
        ensure_splits(runs, store, heldout)
        evaluate_models(runs["transformer"], store, eval_dir, EvalConfig(**evaluation),
                        [runs[f"upsampler{lv}"] for lv in (1, 2, 3)], progress=lambda m: print(m, flush=True))
    else:             # the pipeline evaluated them (its evaluate-models step)
        result = _pipeline(out, a.procedural, steps, evaluation, a.smoke)
        print(f"pipeline finished in {(time.monotonic() - t0) / 60:.1f} min", flush=True)
        runs = {m: result["runs"][m] for m in MODELS}
    chosen, sweep, rows = evaluate_levels(runs, store, limit, realdata, levels_cache)
    designs = out / "designs"     # the pipeline's, shown in the report's page as its publish step shows them
    tables = rewrite_report(eval_dir, designs if designs.is_dir() else None,
                            {"sampler_sweep": sweep, "real_houses": rows})
    summary_file = out / "pipeline.json"
    wall = {}
    if summary_file.exists():
        wall = {s["step"].removeprefix("train-"): s["seconds"] for s in json.loads(summary_file.read_text())["steps"]}
    wall = {m: wall.get(m) or training_seconds(runs[m]) for m in MODELS}
    build = dict((open_root(store).attrs.get("summary") or {}))
    for path in export_all(runs, a.package, tables, sweep, chosen, rows, build, wall, commit, heldout):
        print(f"wrote {path} ({path.stat().st_size / 1e6:.1f} MB)")
    print(f"report: {eval_dir / 'report.md'}")


if __name__ == "__main__":
    main()
