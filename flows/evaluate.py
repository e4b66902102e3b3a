"""The evaluation flow: evaluate-models (samples, completions, novelty, IoU and, given
upsampler runs, their held-out IoU; its report, Markdown + HTML + figures) -> publish-report:
the report and its tables as Prefect artifacts.

    python -m flows.evaluate --transformer runs/transformer --data ds.zarr --out eval/ [--upsamplers a,b,c]
"""

from __future__ import annotations

from dataclasses import asdict
from typing import Annotated, Optional

import typer
from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact, create_table_artifact

from archcomplete.cli.common import StoreHelp, counting
from archcomplete.cli.log_progress import LineProgress
from archcomplete.evaluate.config import DEFAULTS
from archcomplete.evaluate.report import markdown, report_paths
from archcomplete.evaluate.suite import EvalConfig, evaluate_models
from flows.command import run


@task(name="evaluate-models")
def evaluate_task(transformer: str, data: str, out: str, cfg: dict, upsamplers: list[str] | None) -> dict:
    log = get_run_logger()     # its sections, and a line every 30 s of its minutes of sampling and distances
    return evaluate_models(transformer, data, out, EvalConfig(**cfg), upsamplers, progress=log.info,
                           count=counting(LineProgress(log.info)))


def publish_report(tables: dict) -> None:
    """The report as the ``evaluation-report`` Markdown artifact and its headline numbers as
    the ``evaluation-metrics`` table."""
    create_markdown_artifact(key="evaluation-report", markdown=markdown(tables),
                             description=f"evaluation of {tables['transformer_run']}")
    u = tables.get("unconditional") or {}
    c = tables.get("completion") or {}
    rows = [{"metric": "COV (%)", "value": 100 * u["cov"]} if u else None,
            {"metric": "MMD", "value": u.get("mmd")} if u else None,
            {"metric": "1-NNA (%)", "value": 100 * u["nna"]} if u else None,
            {"metric": "1-NNA ideal for these set sizes (%)", "value": 100 * u["nna_ideal"]}
            if "nna_ideal" in u else None,
            {"metric": "UHD", "value": c.get("uhd")}, {"metric": "TMD", "value": c.get("tmd")}]
    rows += [{"metric": "empty samples (%)", "value": 100 * (tables.get("samples") or {}).get("empty_rate", 0.0)}]
    rows += [{"metric": f"upsampler level {x['level']} IoU (subdivision)",
              "value": f"{x['model_iou']:.3f} ({x['subdivision_iou']:.3f})"}
             for x in tables.get("upsamplers", []) if x.get("patches")]
    create_table_artifact(key="evaluation-metrics", table=[r for r in rows if r], description="the paper's metrics")


@task(name="publish-report")
def report_task(tables: dict, out: str) -> dict:
    paths = report_paths(out)      # written by evaluate-models, with its figures
    publish_report(tables)
    return {k: str(v) for k, v in paths.items()}


@flow(name="evaluate")
def evaluate(transformer: str, data: str, out: str, upsamplers: list[str] | None = None,
             config: dict | None = None) -> dict:
    cfg = asdict(EvalConfig()) | (config or {})
    tables = evaluate_task(transformer, data, out, cfg, upsamplers)
    return report_task(tables, out)


def main(
    transformer: Annotated[str, typer.Option("--transformer", help="The transformer run (it knows its VQGAN).")],
    data: Annotated[str, typer.Option("--data", help="The dataset store (its houses are the references). "
                                                     + StoreHelp)],
    out: Annotated[str, typer.Option("--out", help="The report folder.")],
    upsamplers: Annotated[Optional[str], typer.Option("--upsamplers", help="Upsampler runs, comma-separated: their "
                                                                           "held-out IoU.")] = None,
    samples: Annotated[int, typer.Option("--samples", min=2, max=10_000, help="Generated shapes.")] = DEFAULTS.samples,
    refs: Annotated[int, typer.Option("--refs", min=2, max=10_000,
                                      help="Reference houses from the store.")] = DEFAULTS.refs,
) -> None:
    """The evaluation as a Prefect flow: the report and its tables published as artifacts."""
    from archcomplete.pretrained import run_folder
    from archcomplete.store.zarr_store import open_root
    from archcomplete.train.checkpoint import existing_checkpoint

    ups = [u for u in (upsamplers or "").split(",") if u]
    # before a server and a flow start (whose failure Prefect logs with its traceback): a run
    # without a checkpoint, or a store that is not one, is one line
    for spec, model in [(transformer, "transformer"), *((u, "upsampler1") for u in ups)]:
        existing_checkpoint(run_folder(spec, model) / "checkpoint.pt")
    open_root(data)
    print(evaluate(transformer, data, out, ups or None, {"samples": samples, "refs": refs}))


if __name__ == "__main__":
    run(main, "evaluate")
