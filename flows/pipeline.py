"""The whole DAG, raw files to evaluated models:

    data build -> ( train VQGAN -> encode dataset -> train transformer )   -> evaluate -> designs -> publish
               -> ( train upsampler level 1 | level 2 | level 3 )          /

``pipeline`` runs all of it; ``retrain`` everything after the data build, from an existing
store (the deployment the GPU pool runs). Every step is cached on a key made of its inputs'
content hashes (the store's plan and summary, the upstream checkpoints' sha256), the digest
of the code it runs (``archcomplete.code_digest``) and its fully resolved config — the very
config the training subprocess is launched with (``RUN/train-config.json``) — so changing
one level's config, or a function it calls, retrains that level (and what reads it) only.
Each step's cache record is kept inside the step's own output folder: delete a run and
the step runs again. A failed training step is retried, continuing from its last checkpoint
when the key is unchanged; the steps that succeeded are not redone on the next run.

Training runs as ``torchrun --nproc_per_node N -m archcomplete.train ...`` subprocesses
(``flows/launch.py``); ``parallel`` bounds how many run at once and splits the CPU threads
between them; ``devices`` pins steps to GPUs (``{"upsampler1": "0", "vqgan": "1,2"}``).

    python -m flows.pipeline --out out/pipeline --procedural 8 [--realdata DIR] [--steps vqgan=300,upsampler3=200]
        [--overrides FILE]   # settings on top of the preset in every training, part of each step's key
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import threading
import time
from contextlib import contextmanager
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Annotated, Optional

import typer
from prefect import flow, get_run_logger, task
from prefect.artifacts import create_table_artifact

from archcomplete import __version__
from archcomplete.cli.common import StoreHelp, counting
from archcomplete.cli.log_progress import LineProgress
from archcomplete.cli.train import PresetOpt
from archcomplete.design_space import DETAIL_RESOLUTIONS
from archcomplete.errors import OptionError
from flows.command import (
    DaskOpt,
    LevelsOpt,
    NprocOpt,
    ParallelOpt,
    StepsOpt,
    WorkersOpt,
    parse_levels,
    parse_steps,
    run,
)

MODELS = ("vqgan", "transformer", "upsampler1", "upsampler2", "upsampler3")
ALL_LEVELS = [1, 2, 3]
LEVELS_TO = {128: 1, 256: 2, 512: 3}   # detailing to R needs the levels up to this one
KEY_FILE = "pipeline-key"          # in a training run: the key of the step that owns it
CACHE_DIR = ".prefect-cache"       # in every step's output: its Prefect cache record


# -- keys -------------------------------------------------------------------------------
def store_fingerprint(store: str) -> str:
    """The store's content hash (``archcomplete.store.zarr_store.store_fingerprint``)."""
    from archcomplete.store.zarr_store import store_fingerprint as fingerprint

    return fingerprint(store)


def step_key(step: str, **inputs) -> str:
    """The cache key of a step: its inputs and the digest of the code it runs
    (``archcomplete.code_digest``), so editing a function a step calls runs it again."""
    from archcomplete.code_digest import step_code_digest

    code = step_code_digest(step)
    blob = json.dumps({"step": step, "code": code, "code_version": __version__, **inputs}, sort_keys=True, default=str)
    return f"archcomplete-{step}-" + hashlib.sha256(blob.encode()).hexdigest()[:32]


def init_digest(init_from: str, model: str) -> str:
    """The sha256 of the checkpoint a ``model`` step starts from under ``init_from``."""
    from archcomplete.pretrained import run_folder
    from archcomplete.train.runs import checkpoint_digest

    return checkpoint_digest(run_folder(init_from, model))


def _given_key(context, parameters) -> str:
    return parameters["key"]


def resolved_config(model: str, preset: str, max_steps: int | None, overrides: dict | None = None,
                    overrides_source: str = "overrides") -> dict:
    """The training config a step will run with (a preset, the settings of ``overrides``
    changed on top as ``train --overrides`` changes them, its steps overridden), as the JSON
    data its key is made of and the run's ``train-config.json`` holds: a change of setting is
    a new key, so that step and what depends on it run again."""
    from archcomplete.train.config import preset as named_preset
    from archcomplete.train.config import upsampler_preset
    from archcomplete.train.config_file import apply_overrides, config_dict

    cfg = upsampler_preset(preset, int(model[-1])) if model.startswith("upsampler") else named_preset(model, preset)
    if overrides:
        cfg = apply_overrides(cfg, overrides, overrides_source)
    if max_steps:
        cfg = cfg.replace(max_steps=int(max_steps))
    return config_dict(cfg)


# -- steps ------------------------------------------------------------------------------
_SLOTS: dict[tuple[str, int], threading.BoundedSemaphore] = {}
_SLOTS_LOCK = threading.Lock()


def training_lane(model: str, parallel: int) -> tuple[str, int]:
    """(lane, its slots) a training step runs in. Stage 1 is a chain (VQGAN -> encode ->
    transformer) and the longest path, so with two or more slots it keeps one lane of its own
    and the upsampler levels share the rest: a free slot never goes to a level while the
    transformer waits for its tokens. With one slot everything takes turns."""
    if parallel <= 1:
        return "all", 1
    return ("stage1", 1) if model in ("vqgan", "transformer") else ("stage2", parallel - 1)


@contextmanager
def _training_slot(lane: str, slots: int):
    """At most ``slots`` training subprocesses at once in ``lane`` of this worker process."""
    with _SLOTS_LOCK:
        sem = _SLOTS.setdefault((lane, slots), threading.BoundedSemaphore(slots))
    if not sem.acquire(blocking=False):
        get_run_logger().info("waiting for one of %d training slots (%s)", slots, lane)
        sem.acquire()
    try:
        yield
    finally:
        sem.release()


def _claim_run(run: Path, key: str) -> bool:
    """Make ``run`` this step's folder; True if it already holds this key's partial run
    (a retry, or a run killed earlier), which then continues from its checkpoint."""
    marker = run / KEY_FILE
    if marker.exists() and marker.read_text() == key:
        return True
    if run.exists():
        shutil.rmtree(run)   # another key's run: stale, its cache record goes with it
    run.mkdir(parents=True)
    marker.write_text(key)
    return False


def write_run_config(run: Path, config: dict) -> Path:
    """Write the config a step's key was made of into its run folder, as the file the
    training subprocess is launched with; refuses a config that does not read back as itself."""
    from archcomplete.train.config_file import (
        FILE_NAME,
        config_dict,
        config_from_dict,
        read_train_config,
        write_train_config,
    )

    path = write_train_config(config_from_dict(config), run / FILE_NAME)
    if config_dict(read_train_config(path)) != config:
        raise ValueError(f"{path}: the written config does not read back as the step's key config")
    return path


@task(retries=1, retry_delay_seconds=5, persist_result=True, cache_key_fn=_given_key, task_run_name="train-{name}")
def train_model(key: str, name: str, args: list[str], run: str, nproc_per_node: int = 1, devices: str | None = None,
                threads: int | None = None, parallel: int = 1, tokens: str | None = None,
                config: dict | None = None) -> dict:
    """One training run (``archcomplete.train ARGS --out RUN``) as a subprocess; returns the
    run, its checkpoint's sha256 and its last metrics (also published as artifacts). With
    ``config`` (the resolved config the key was made of) the run is launched with that config,
    written to ``RUN/train-config.json``."""
    from archcomplete.train.runs import checkpoint_digest
    from flows.launch import launch, publish_metrics

    run_dir = Path(run)
    resume = _claim_run(run_dir, key)
    if config is not None:
        args = [*args, "--config", str(write_run_config(run_dir, config))]
    if tokens:   # the transformer trains on the tokens the encode step cached
        for f in ("tokens.npy", "tokens.source"):
            shutil.copy2(Path(tokens) / f, run_dir / f)
    with _training_slot(*training_lane(name, parallel)):
        t0 = time.monotonic()
        # CPU trainings of one pipeline share its cores (the last one running takes them all)
        share = run_dir.parent / ".thread-share" if threads else None
        launch([*args, "--out", run, *(["--resume"] if resume else [])], nproc_per_node, devices, threads, share)
    last = publish_metrics(run_dir, f"{name}-metrics")
    return {"run": run, "sha256": checkpoint_digest(run_dir), "metrics": last,
            "seconds": round(time.monotonic() - t0, 1)}


@task(name="encode-dataset", retries=1, persist_result=True, cache_key_fn=_given_key)
def encode_dataset(key: str, data: str, vqgan_run: str, out: str) -> dict:
    """The store's houses as VQGAN tokens, stamped the way the transformer recipe checks."""
    from archcomplete.files import sha256_of
    from archcomplete.train.runs import encode_store, tokens_source

    t0 = time.monotonic()
    folder = Path(out)
    folder.mkdir(parents=True, exist_ok=True)
    path = encode_store(vqgan_run, data, folder / "tokens.npy")
    (folder / "tokens.source").write_text(tokens_source(data, vqgan_run))
    return {"tokens": str(folder), "sha256": sha256_of(path), "seconds": round(time.monotonic() - t0, 1)}


@task(name="evaluate-models", retries=1, persist_result=True, cache_key_fn=_given_key)
def evaluate_models(key: str, transformer: str, data: str, out: str, config: dict, upsamplers: list[str]) -> dict:
    from archcomplete.evaluate.report import report_paths
    from archcomplete.evaluate.suite import EvalConfig
    from archcomplete.evaluate.suite import evaluate_models as run_suite

    t0 = time.monotonic()
    log = get_run_logger()     # its sections, and a line every 30 s of its minutes of sampling and distances
    run_suite(transformer, data, out, EvalConfig(**config), upsamplers or None, progress=log.info,
              count=counting(LineProgress(log.info)))
    return {**{k: str(v) for k, v in report_paths(out).items()}, "seconds": round(time.monotonic() - t0, 1)}


@task(name="sample-designs", retries=1, persist_result=True, cache_key_fn=_given_key)
def sample_designs(key: str, transformer: str, out: str, n: int, seed: int, top_k: int | None,
                   upsamplers: list[str], detail_to: int | None, detail_designs: int | None = None) -> dict:
    """Unconditional designs as npz, .vox, GLB, IFC and PNG (and ``index.html``, all of them in
    3D); the ``detail_designs`` with the most mass (all when None) also detailed through stage 2
    to ``detail_to``, and those as IFC too."""
    from archcomplete.apps.designs import Models, sample, write_results
    from archcomplete.train.inference import load_upsampler

    t0 = time.monotonic()
    count = counting(LineProgress(get_run_logger().info))      # sampling, decoding and detailing take minutes
    models = Models(transformer, count)
    grids, ids = sample(models, n, top_k, seed)
    by_mass = sorted(range(len(grids)), key=lambda i: -int(grids[i].sum()))
    chosen = by_mass[:detail_designs] if detail_designs is not None else None
    ups = [load_upsampler(r) for r in upsamplers] if detail_to else None
    paths = write_results(grids, ids, out, "sample", {"run": transformer, "n": n, "top_k": top_k, "seed": seed,
                                                      **models.provenance()},
                          ups, detail_to, sidecar_name="samples.json", detail_only=chosen, ifc=True, progress=count)
    return {"designs": out, "files": sorted(p.name for p in Path(out).iterdir() if not p.name.startswith(".")),
            "results": [str(p) for p in paths], "seconds": round(time.monotonic() - t0, 1)}


@task(name="publish")
def publish(out: str, evaluation: dict, steps: list[dict]) -> str:
    """The report (its page now with the designs in 3D beside the evaluation's) and metrics as
    artifacts, and ``pipeline.json`` beside the outputs."""
    from archcomplete.evaluate.report import rewrite_report
    from flows.evaluate import publish_report

    designs = Path(out) / "designs"
    tables = rewrite_report(Path(evaluation["tables"]).parent, designs if designs.is_dir() else None)
    publish_report(tables)
    create_table_artifact(key="pipeline-steps", table=steps, description=f"the pipeline's steps into {out}")
    summary = Path(out) / "pipeline.json"
    summary.write_text(json.dumps({"out": out, "evaluation": evaluation, "steps": steps}, indent=1))
    return str(summary)


# -- the flows --------------------------------------------------------------------------
def check_parameters(preset: str, levels: list[int], steps: dict | None, detail_to: int | None,
                     devices: dict | None = None, init_from: str | None = None, realdata: str | None = None,
                     seed: int = 0, overrides: dict | None = None, overrides_source: str = "overrides") -> None:
    """Refuse a bad parameter before anything runs, with one line naming it (an overrides
    setting that any of the trainings would refuse among them)."""
    from archcomplete.realdata import realdata_folder
    from archcomplete.seeds import check_seed
    from archcomplete.train.init import check_finetune

    if realdata:   # a mistyped folder would leave every real house out
        realdata_folder(realdata)
    check_finetune(preset, init_from)
    check_seed(seed)
    if init_from not in (None, "pretrained"):   # one folder cannot be every model's source
        raise OptionError(f"init_from takes pretrained (each model starts from its shipped run), got {init_from!r}")
    if not set(levels) <= {1, 2, 3}:
        raise OptionError(f"levels must be among 1, 2, 3, got {levels}")
    for name, table in (("steps", steps or {}), ("devices", devices or {})):
        unknown = set(table) - set(MODELS)
        if unknown:
            raise OptionError(f"{name} has unknown keys {sorted(unknown)}; keys are {', '.join(MODELS)}")
    if detail_to not in (None, 0, *DETAIL_RESOLUTIONS):
        raise OptionError(f"detail_to must be 128, 256 or 512 (or 0: none), got {detail_to}")
    if detail_to and not set(range(1, LEVELS_TO[detail_to] + 1)) <= set(levels):
        raise OptionError(f"detail_to={detail_to} needs upsampler levels 1 to {LEVELS_TO[detail_to]}, got {levels}")
    if overrides is not None and not isinstance(overrides, dict):
        raise OptionError(f"overrides must be a table of settings, got {overrides!r}")
    for model in MODELS:   # an unknown preset, or a setting a training would refuse, fails here
        resolved_config(model, preset, (steps or {}).get(model), overrides, overrides_source)


def _record(name: str, key: str, state) -> dict:
    """One line of ``pipeline.json``: the step, its key, and whether it came from the cache
    (then its seconds are the original run's)."""
    result = state.result()
    return {"step": name, "key": key, "state": state.name, "cached": state.name == "Cached",
            "seconds": result.get("seconds")}


@dataclass
class _Training:
    """What every training step of one ``retrain`` shares: where runs go, how they launch, the
    store's fingerprint, and the records of the steps so far (``pipeline.json``)."""

    data: str
    runs: Path
    preset: str
    steps: dict[str, int]
    devices: dict[str, str]
    nproc_per_node: int
    parallel: int
    threads: int | None
    init_from: str | None
    overrides: dict | None          # settings changed on top of the preset (``train --overrides``)
    store: str                      # the store's fingerprint
    holdout: list[str]
    records: list[dict] = field(default_factory=list)

    def submit(self, name: str, args: list[str], inputs: dict, tokens: str | None = None):
        """Submit training step ``name`` (keyed on its resolved config and ``inputs``); returns (key, future)."""
        cfg = resolved_config(name, self.preset, self.steps.get(name), self.overrides)
        if self.init_from:   # the weights started from are an input: new shipped weights retrain
            args = [*args, "--init-from", self.init_from]
            inputs = inputs | {"init_from": self.init_from, "init_sha256": init_digest(self.init_from, name)}
        key = step_key(name, config=cfg, nproc_per_node=self.nproc_per_node, **inputs)
        run = str(self.runs / name)
        fut = train_model.with_options(result_storage=Path(run) / CACHE_DIR).submit(
            key, name, args, run, self.nproc_per_node, self.devices.get(name), self.threads, self.parallel,
            tokens, cfg)
        return key, fut

    def wait(self, step: str, key: str, fut) -> dict:
        result = fut.result()
        self.records.append(_record(step, key, fut.state))
        return result


def _stage1(t: _Training, vq_key: str, vq) -> dict:
    """VQGAN (already submitted) -> encode the store -> transformer; returns the transformer's step result."""
    vq_run = t.wait("train-vqgan", vq_key, vq)
    enc_key = step_key("encode", store=t.store, vqgan=vq_run["sha256"])
    enc_state = encode_dataset.with_options(result_storage=t.runs / "tokens" / CACHE_DIR)(
        enc_key, t.data, vq_run["run"], str(t.runs / "tokens"), return_state=True)
    enc = enc_state.result()
    t.records.append(_record("encode-dataset", enc_key, enc_state))
    gpt_key, gpt = t.submit("transformer", ["transformer", "--data", t.data, "--vqgan", vq_run["run"], *t.holdout],
                            {"store": t.store, "vqgan": vq_run["sha256"], "tokens": enc["sha256"],
                             "holdout": t.holdout}, enc["tokens"])
    return {"vqgan": vq_run, "transformer": t.wait("train-transformer", gpt_key, gpt)}


def _evaluate(t: _Training, out: str, gpt_run: dict, up_runs: dict[int, dict], levels: list[int],
              eval_cfg: dict) -> dict:
    """The evaluation step (keyed on the store, the checkpoints and its config): the report's paths."""
    up_hashes = [up_runs[lv]["sha256"] for lv in levels]
    ev_key = step_key("evaluate", store=t.store, transformer=gpt_run["sha256"], upsamplers=up_hashes, config=eval_cfg)
    eval_dir = Path(out) / "evaluation"
    ev_state = evaluate_models.with_options(result_storage=eval_dir / CACHE_DIR)(
        ev_key, gpt_run["run"], t.data, str(eval_dir), eval_cfg, [up_runs[lv]["run"] for lv in levels],
        return_state=True)
    report = ev_state.result()
    t.records.append(_record("evaluate-models", ev_key, ev_state))
    return report


def _designs(t: _Training, out: str, gpt_run: dict, up_runs: dict[int, dict], levels: list[int], n: int,
             seed: int, top_k: int | None, detail_to: int | None, detail_designs: int) -> dict:
    """The sample-designs step: ``n`` designs, the first ``detail_designs`` detailed to ``detail_to``."""
    detail_levels = levels[:LEVELS_TO.get(detail_to or 0, 0)]
    ds_key = step_key("designs", transformer=gpt_run["sha256"], upsamplers=[up_runs[lv]["sha256"] for lv in detail_levels],
                      n=n, seed=seed, detail_to=detail_to, detail_designs=detail_designs, ifc=True)
    design_dir = Path(out) / "designs"
    ds_state = sample_designs.with_options(result_storage=design_dir / CACHE_DIR)(
        ds_key, gpt_run["run"], str(design_dir), n, seed, top_k, [up_runs[lv]["run"] for lv in detail_levels],
        detail_to, detail_designs, return_state=True)
    result = ds_state.result()
    t.records.append(_record("sample-designs", ds_key, ds_state))
    return result


@flow(name="archcomplete-retrain")
def retrain(data: str, out: str, preset: str = "tiny", levels: list[int] | None = None,
            steps: dict[str, int] | None = None, nproc_per_node: int = 1, parallel: int = 2,
            evaluation: dict | None = None, designs: int = 4, detail_to: int | None = 256,
            devices: dict[str, str] | None = None, seed: int = 0, detail_designs: int = 1,
            init_from: str | None = None, overrides: dict | None = None) -> dict:
    """Stage 1 (VQGAN -> encode -> transformer) beside stage 2 (the upsampler levels, default
    all three), then evaluation, sample designs (the first ``detail_designs`` of them detailed
    to ``detail_to``) and the published report; every step cached on its key. ``init_from``:
    ``pretrained`` fine-tunes every model from the shipped weights (``--init-from``).
    ``overrides``: settings changed on top of the preset in every training, nested as the
    resolved config nests them (``{"vqgan": {"lr": 2e-4}}``; ``train --overrides``)."""
    from archcomplete.evaluate.suite import EvalConfig

    levels = sorted(set(int(x) for x in (levels if levels is not None else ALL_LEVELS)))
    check_parameters(preset, levels, steps, detail_to, devices, init_from, seed=seed, overrides=overrides)
    # the store's last valid houses (and every other variant of their sources) stay out of
    # every model's training; each run records its split, and the report's held-out figures
    # (reconstruction, completion of unseen shapes, upsampler IoU) are measured on them
    eval_cfg = asdict(EvalConfig()) | dict(evaluation or {})
    t = _Training(data=data, runs=Path(out) / "runs", preset=preset, steps=dict(steps or {}),
                  devices=dict(devices or {}), nproc_per_node=nproc_per_node, parallel=parallel,
                  threads=None if devices else max(1, (os.cpu_count() or 1) // max(1, parallel)),
                  init_from=init_from, overrides=overrides, store=store_fingerprint(data),
                  holdout=["--holdout", str(eval_cfg["heldout_houses"])])
    # stage 1's first step and every stage-2 level start together
    vq = t.submit("vqgan", ["vqgan", "--data", data, *t.holdout], {"store": t.store, "holdout": t.holdout})
    ups = {lv: t.submit(f"upsampler{lv}", ["upsampler", "--level", str(lv), "--data", data, *t.holdout],
                        {"store": t.store, "holdout": t.holdout}) for lv in levels}
    stage1 = _stage1(t, *vq)
    up_runs = {lv: t.wait(f"train-upsampler{lv}", key, fut) for lv, (key, fut) in ups.items()}
    gpt_run = stage1["transformer"]
    report = _evaluate(t, out, gpt_run, up_runs, levels, eval_cfg)
    result = {"data": data, "runs": {"vqgan": stage1["vqgan"]["run"], "transformer": gpt_run["run"],
                                     **{f"upsampler{lv}": up_runs[lv]["run"] for lv in levels}},
              "evaluation": report}
    if designs:
        result["designs"] = _designs(t, out, gpt_run, up_runs, levels, designs, seed, eval_cfg["top_k"], detail_to,
                                     detail_designs)
    get_run_logger().info("%d of %d steps taken from the cache", sum(r["cached"] for r in t.records), len(t.records))
    result["pipeline"] = publish(out, report, t.records)
    result["steps"] = t.records
    return result


@flow(name="archcomplete-pipeline")
def pipeline(out: str = "out/pipeline", sources: list[str] | None = None, procedural: int = 8, augment: int = 2,
             seed: int = 0, houses_per_shard: int = 4, workers: int = 2, dask_address: str | None = None,
             preset: str = "tiny", levels: list[int] | None = None, steps: dict[str, int] | None = None,
             nproc_per_node: int = 1, parallel: int = 2, evaluation: dict | None = None, designs: int = 4,
             detail_to: int | None = 256, realdata: str | None = None, detail_designs: int = 1,
             init_from: str | None = None, overrides: dict | None = None) -> dict:
    """Build (or reuse) the store from ``sources``, the house files under ``realdata`` and
    ``procedural`` generated houses, then ``retrain`` from it into ``out``."""
    from archcomplete.realdata import real_house_files
    from flows.data import data_build

    check_parameters(preset, levels if levels is not None else ALL_LEVELS, steps, detail_to, init_from=init_from,
                     realdata=realdata, seed=seed, overrides=overrides)
    files = [str(p) for p in real_house_files(Path(realdata))] if realdata else []
    store = str(Path(out) / "dataset.zarr")
    summary = data_build(list(sources or []) + files, store, procedural, augment, seed, houses_per_shard, workers,
                         dask_address, overwrite="changed")
    get_run_logger().info("store %s: %d houses valid, %d chunks, %d failures", store, summary["houses_valid"],
                          summary["chunks_written"], len(summary["failures"]))
    result = retrain(store, out, preset=preset, levels=levels, steps=steps, nproc_per_node=nproc_per_node,
                     parallel=parallel, evaluation=evaluation, designs=designs, detail_to=detail_to, seed=seed,
                     detail_designs=detail_designs, init_from=init_from, overrides=overrides)
    return {"store": store, "build": {k: v for k, v in summary.items() if k != "failures"},
            "failures": summary["failures"], **result}


def main(
    sources: Annotated[Optional[list[str]], typer.Argument(help="House files or folders for the store (besides "
                                                                "--realdata and --procedural).")] = None,
    out: Annotated[str, typer.Option("--out", help="The output folder: store, runs, evaluation, designs, "
                                                   "pipeline.json.")] = "out/pipeline",
    data: Annotated[Optional[str], typer.Option("--data", help="Retrain from this existing store (a path or a URL): "
                                                               "no data build. " + StoreHelp)] = None,
    procedural: Annotated[int, typer.Option("--procedural", min=0, help="Procedural houses in the store.")] = 8,
    augment: Annotated[int, typer.Option("--augment", min=1, help="Variants per house (variant 0 is as "
                                                                  "modelled).")] = 2,
    realdata: Annotated[Optional[str], typer.Option("--realdata", help="Also every house file under this "
                                                                       "folder.")] = None,
    preset: PresetOpt = "tiny", levels: LevelsOpt = "1,2,3", steps: StepsOpt = None, nproc_per_node: NprocOpt = 1,
    parallel: ParallelOpt = 2,
    designs: Annotated[int, typer.Option("--designs", min=0, help="Sample designs written at the end (0: "
                                                                  "none).")] = 4,
    detail_to: Annotated[int, typer.Option("--detail-to", help="Detail the first design to 128, 256 or 512 through "
                                                               "stage 2 (0: no detailing).")] = 256,
    workers: WorkersOpt = 2, dask_address: DaskOpt = None,
    init_from: Annotated[Optional[str], typer.Option("--init-from", help="pretrained: start every model from the "
                                                                        "shipped weights and fine-tune it (the "
                                                                        "finetune preset).")] = None,
    overrides: Annotated[Optional[Path], typer.Option("--overrides", help="A YAML, TOML or JSON file of settings "
                                                                         "changed on top of the preset in every "
                                                                         "training (as train --overrides).")] = None,
) -> None:
    """The whole DAG: data build, both stages' training, evaluation, designs and the report,
    every step cached on its key (--data: everything after the data build)."""
    from archcomplete.train.config_file import read_overrides

    changes = read_overrides(overrides) if overrides is not None else None
    common = dict(preset=preset, levels=parse_levels(levels), steps=parse_steps(steps), nproc_per_node=nproc_per_node,
                  parallel=parallel, designs=designs, detail_to=detail_to or None, init_from=init_from,
                  overrides=changes)
    check_parameters(common["preset"], common["levels"], common["steps"], common["detail_to"],
                     init_from=init_from, realdata=realdata, overrides=changes, overrides_source=str(overrides))
    if data:
        from archcomplete.store.zarr_store import open_root

        open_root(data)   # a store that is not there: one line before a server and the flow start
        result = retrain(data, out, **common)
    else:
        result = pipeline(out, sources, procedural, augment, workers=workers, dask_address=dask_address,
                          realdata=realdata, **common)
    print(json.dumps(result.get("steps"), indent=1))


if __name__ == "__main__":
    run(main, "pipeline")
