"""The evaluation flow: evaluate-models (samples, completions, novelty, IoU and, given
upsampler runs, their held-out IoU) -> write-report (Markdown + HTML + figures), with the
report and its tables published as Prefect artifacts.

    python -m flows.evaluate --transformer runs/transformer --data ds.zarr --out eval/ [--upsamplers a,b,c]
"""

from __future__ import annotations

import argparse
from dataclasses import asdict

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact, create_table_artifact

from archcomplete.evaluate.report import markdown, write_report
from archcomplete.evaluate.suite import EvalConfig, evaluate_models


@task(name="evaluate-models")
def evaluate_task(transformer: str, data: str, out: str, cfg: dict, upsamplers: list[str] | None) -> dict:
    log = get_run_logger()
    return evaluate_models(transformer, data, out, EvalConfig(**cfg), upsamplers, progress=log.info)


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
            {"metric": "UHD", "value": c.get("uhd")}, {"metric": "TMD", "value": c.get("tmd")}]
    rows += [{"metric": "empty samples (%)", "value": 100 * (tables.get("samples") or {}).get("empty_rate", 0.0)}]
    rows += [{"metric": f"upsampler level {x['level']} IoU (subdivision)",
              "value": f"{x['model_iou']:.3f} ({x['subdivision_iou']:.3f})"}
             for x in tables.get("upsamplers", []) if x.get("patches")]
    create_table_artifact(key="evaluation-metrics", table=[r for r in rows if r], description="the paper's metrics")


@task(name="write-report")
def report_task(tables: dict, out: str) -> dict:
    paths = write_report(tables, out)
    publish_report(tables)
    return {k: str(v) for k, v in paths.items()}


@flow(name="evaluate")
def evaluate(transformer: str, data: str, out: str, upsamplers: list[str] | None = None,
             config: dict | None = None) -> dict:
    cfg = asdict(EvalConfig()) | (config or {})
    tables = evaluate_task(transformer, data, out, cfg, upsamplers)
    return report_task(tables, out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--transformer", required=True)
    ap.add_argument("--data", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--upsamplers", help="comma-separated upsampler runs")
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--refs", type=int, default=256)
    a = ap.parse_args()
    ups = [u for u in (a.upsamplers or "").split(",") if u]
    print(evaluate(a.transformer, a.data, a.out, ups or None, {"samples": a.samples, "refs": a.refs}))


if __name__ == "__main__":
    main()
