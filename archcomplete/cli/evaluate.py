"""The evaluation of trained runs: the paper's metrics as a report."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from archcomplete.cli.common import SeedOpt, counting, err_console, guard, out_console, progress_bar
from archcomplete.cli.designs import TopKOpt
from archcomplete.evaluate.config import DEFAULTS

commands = typer.Typer()


@commands.command("evaluate")
@guard
def evaluate_cmd(
    data: Annotated[str, typer.Option("--data", help="The dataset store (its houses are the references): a path "
                                                     "or a URL (s3://bucket/ds.zarr).")],
    runs: Annotated[str, typer.Option("--runs", help="Run folders, comma-separated: a transformer run (it knows its "
                                                     "VQGAN) and optionally upsampler runs; pretrained: the shipped "
                                                     "transformer and levels.")] = "pretrained",
    out: Annotated[Path, typer.Option("--out", help="Report folder.")] = Path("evaluation"),
    samples: Annotated[int, typer.Option("--samples", min=2, max=10_000, help="Generated shapes.")] = DEFAULTS.samples,
    refs: Annotated[int, typer.Option("--refs", min=2, max=10_000,
                                      help="Reference houses from the store.")] = DEFAULTS.refs,
    points: Annotated[int, typer.Option("--points", min=16, max=100_000,
                                        help="Surface points per shape for the Chamfer distances.")] = DEFAULTS.points,
    completion_inputs: Annotated[int, typer.Option("--completion-inputs", min=0, max=10_000,
                                                   help="Held-out houses to complete (0: no completion).")] = \
        DEFAULTS.completion_inputs,
    completions: Annotated[int, typer.Option("--completions", min=2, max=10_000,
                                             help="k completions per input.")] = DEFAULTS.completions,
    keep: Annotated[str, typer.Option("--keep", help="Observed part: half-z (the lower half of each house: a "
                                                     "prefix of the token order, as the paper), half-x, half-y "
                                                     "(halves of the house) or Z0:Z1,Y0:Y1,X0:X1.")] = DEFAULTS.keep,
    top_k: TopKOpt = DEFAULTS.top_k,
    seed: SeedOpt = DEFAULTS.seed,
    memory: Annotated[bool, typer.Option("--memory", help="Add the training-memory table (paper Table 3).")] = False,
) -> None:
    """The paper's metrics (COV, MMD, 1-NNA; UHD, TMD; novelty; IoU) as a Markdown + HTML report."""
    from archcomplete.apps.completion import keep_cells
    from archcomplete.evaluate.report import report_paths
    from archcomplete.evaluate.runs import paper_memory_table, runs_to_evaluate
    from archcomplete.evaluate.suite import evaluate_models

    keep_cells(keep)   # refuse a bad --keep before any work (it and EvalConfig read HALF-Z as half-z)
    gpt_run, ups = runs_to_evaluate(runs)
    cfg = dataclasses.replace(DEFAULTS, samples=samples, refs=refs, points=points, completion_inputs=completion_inputs,
                              completions=completions, keep=keep, top_k=top_k, seed=seed)
    def memory_table() -> dict:
        return {"memory": paper_memory_table(lambda msg: err_console.print(f"memory: {msg}", markup=False))}

    with progress_bar() as prog:   # a bar on a terminal; in a log, a line every 30 s of the long steps
        tables = evaluate_models(gpt_run, data, out, cfg, ups,
                                 progress=lambda msg: err_console.print(f"evaluate: {msg}", markup=False),
                                 count=counting(prog), more=memory_table if memory else None)
    paths = report_paths(out)
    u = tables.get("unconditional") or {}
    c = tables["completion"]

    def g(v) -> str:     # a figure, or a dash where there was nothing to measure it on
        return "–" if v is None else f"{v:.4g}"

    completion = (f"UHD {g(c['uhd'])}, TMD {g(c['tmd'])} on {c['inputs']} unseen house{'' if c['inputs'] == 1 else 's'}"
                  if c["uhd"] is not None else "completion not measured")
    out_console.print(f"COV {100 * u.get('cov', float('nan')):.1f} %, MMD {g(u.get('mmd'))}, "
                      f"1-NNA {100 * u.get('nna', float('nan')):.1f} % (ideal {100 * u.get('nna_ideal', float('nan')):.1f} %; "
                      f"{u.get('empty', 0)} of {u.get('samples', 0)} samples empty); {completion}", markup=False)
    out_console.print(f"report: {paths['markdown']} and {paths['html']}", markup=False)
