"""The evaluation report: the tables of ``suite.evaluate_models`` (and the memory table, when
measured) as Markdown and as a self-contained HTML page beside the figures, plus
``tables.json``. COV and 1-NNA are shown in percent as in the paper; CDs are in
design-space units squared (metres / 48). The HTML page also shows the evaluation's samples
and completions (saved in ``views/``) and, given a designs folder, its designs and detailed
designs, each as an interactive 3D model beside its PNG (``archcomplete.viewer``)."""

from __future__ import annotations

import base64
import html
import json
import os
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from archcomplete.files import make_folder, remove_dead_writers_folders, write_text_atomic
from archcomplete.folder_lock import folder_lock
from archcomplete.pretrained import run_name


def _fmt(v, digits: int = 4) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        return f"{v:.{digits}g}"
    return str(v)


def _table(header: list[str], rows: list[list]) -> list[str]:
    return ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + \
        ["| " + " | ".join(_fmt(c) for c in r) + " |" for r in rows]


def markdown(tables: dict) -> str:
    lines = ["# ArchComplete evaluation", "",
             f"Transformer `{run_name(tables['transformer_run'])}`, VQGAN `{run_name(tables['vqgan_run'])}`, "
             f"store `{tables['store']}`.", ""]
    sp = tables.get("splits")
    if sp:
        lines += [f"Trained on: transformer — {sp['transformer']}; VQGAN — {sp['vqgan']}. Held-out figures "
                  "below are computed only on houses these runs never saw (by row and by source).", ""]
    lines += _unconditional_md(tables) + _completion_md(tables.get("completion", {}))
    n = tables.get("novelty")
    if n and n.get("not_measured"):
        lines += ["", "## Novelty (paper Figure 9)", "", f"Novelty {n['not_measured']}."]
    elif n:
        lines += ["", "## Novelty (paper Figure 9)", "",
                  f"Searched: {n.get('training_set', 'the training houses')}, {_fmt(n.get('training_houses'))} houses.",
                  "",
                  f"Median CD of a generated shape to its nearest training house: {_fmt(n['median_nearest_cd'])}; "
                  f"median CD of a reference house to its nearest other reference: "
                  f"{_fmt(n['training_self_cd_median'])}.", "",
                  "![novelty](novelty.png)", "", "The generated shapes closest to a training house, beside it:", "",
                  "![pairs](novelty_pairs.png)"]
    if tables.get("reconstruction"):
        lines += _reconstruction_md(tables["reconstruction"])
    if tables.get("upsamplers"):
        lines += _upsamplers_md(tables["upsamplers"])
    if tables.get("sampler_sweep"):
        lines += _sweep_md(tables["sampler_sweep"])
    if tables.get("real_houses"):
        lines += _real_houses_md(tables["real_houses"])
    mem = tables.get("memory")
    if mem:
        lines += ["", "## Training memory, batch 32 (paper Table 3)", "", f"Measured as: {mem['measure']}.", ""]
        lines += _table(["model", "resolution", "parameters", "peak memory (GB)"],
                        [[m["model"], m["resolution"], m["parameters"],
                          f"OOM ({m['estimate_gb']:g} GB)" if m["peak"] == "OOM" and m.get("estimate_gb") else m["peak"]]
                         for m in mem["rows"]])
    return "\n".join(lines) + "\n"


def _unconditional_md(tables: dict) -> list[str]:
    from archcomplete.evaluate.metrics import nna_ideal  # of the set sizes, so older tables get it too

    s = tables.get("samples", {})
    u = tables.get("unconditional")
    lines = ["## Unconditional synthesis (paper Table 1)", ""]
    if u:
        rows = [["all (empty ones match nothing)", u["samples"], u["refs"], _pct(u["cov"]), u["mmd"], _pct(u["nna"]),
                 _pct(nna_ideal(u["samples"], u["refs"]))]]
        n = tables.get("unconditional_nonempty")
        if n and s.get("empty"):
            rows.append(["non-empty only", n["samples"], n["refs"], _pct(n["cov"]), n["mmd"], _pct(n["nna"]),
                         _pct(nna_ideal(n["samples"], n["refs"]))])
        lines += _table(["samples", "n", "references", "COV (%) ↑", "MMD ↓", "1-NNA (%) → ideal", "ideal (%)"], rows)
        if tables.get("references"):
            lines += ["", f"References: {tables['references']['kind']}."]
        lines += ["", "The ideal is the 1-NNA of a generator whose shapes are drawn from the references' own "
                      "distribution, for these set sizes: 50 % with as many samples as references, more the more "
                      "the two sizes differ (`evaluate/metrics.nna_ideal`)."]
        lines += ["", f"Empty after clean-up: {s.get('empty', 0)} of {s.get('generated', 0)} generated shapes "
                      f"({_pct(s.get('empty_rate', 0.0))} %); they are counted above, not dropped.", ""]
        if s.get("empty", 0) < s.get("generated", 0):
            lines += ["![samples](samples.png)", ""]
    return lines


def _completion_md(c: dict) -> list[str]:
    lines = ["## Shape completion of unseen houses (paper Table 2)", ""]
    observed = c.get("keep")
    if "prefix" in c:
        kind = "a prefix of the token order, as the paper" if c["prefix"] else "not a prefix of the token order"
        observed = f"{observed} ({kind})"
    if c.get("uhd") is not None or not c.get("note"):   # a row of dashes says less than the note
        lines += _table(["inputs", "k", "observed", "UHD ↓", "TMD ↑"], [[c.get("inputs"), c.get("k"), observed,
                                                                         c.get("uhd"), c.get("tmd")]])
    if c.get("no_half_rows"):
        lines += ["", f"{len(c['no_half_rows'])} unseen houses are one token cell (6 m) deep along the halved axis, "
                      f"so they have no half to keep and were passed over (rows "
                      f"{', '.join(str(r) for r in c['no_half_rows'])})."]
    if c.get("note"):
        lines += ["", c["note"][0].upper() + c["note"][1:] + "."]
    elif "prefix" in c and not c["prefix"]:
        lines += ["", f"With {c.get('keep')} observed, some sampled tokens come before observed ones in the raster "
                      "order and do not see them: this is not the paper's protocol (half-z is)."]
    return lines


def _reconstruction_md(r: dict) -> list[str]:
    lines = ["", "## VQGAN reconstruction", ""]
    seen = r.get("references_seen_in_training")
    label = "the reference houses" + (f" ({seen} seen in training)" if seen is not None else "")
    rows = [[label, r["houses"], r["iou_mean"], r["iou_min"]]]
    if "heldout_houses" in r:
        rows.append(["held-out houses (never seen by the VQGAN run)", r["heldout_houses"], r["heldout_iou_mean"],
                     r["heldout_iou_min"]])
    lines += _table(["houses", "n", "mean IoU", "min IoU"], rows)
    if "heldout_codes_used" in r:
        lines += ["", f"The held-out houses' tokens use {r['heldout_codes_used']} of the "
                      f"{r['codebook_size']} codebook entries."]
    if r.get("heldout_note"):
        lines += ["", f"No held-out row: {r['heldout_note']}."]
    return lines


def _upsamplers_md(ups: list[dict]) -> list[str]:
    lines = ["", "## Upsamplers on held-out patches", ""]
    measured = [x for x in ups if x.get("patches")]
    if measured:
        lines += _table(["level", "sampler", "held-out houses", "patches", "model IoU",
                         "model IoU, threshold only", "subdivision IoU"],
                        [[x["level"], x["sampler"], x.get("heldout_houses"), x["patches"], x["model_iou"],
                          x.get("model_iou_plain"), x["subdivision_iou"]] for x in measured])
        lines += ["", "Model IoU keeps at least one fine voxel of every coarse mass voxel (the pyramid is "
                      "exact); the threshold-only column is the same samples without that rule."]
    for x in ups:
        if x.get("note"):
            lines += ["", f"Level {x['level']}: {x['note']}."]
    return lines


def _sweep_md(sweep: dict) -> list[str]:
    """Per level, held-out IoU of every sampler tried (the shipped one chosen by it, marked)."""
    levels = sorted(sweep, key=int)
    samplers = [r["sampler"] for r in sweep[levels[0]]]
    lines = ["", "## Sampler per level, measured", "",
             "Held-out patch IoU of each DDIM sampler tried on the same patches; **bold**: the one the "
             "level ships with (the best; ties go to fewer steps).", ""]
    rows = []
    for level in levels:
        by = {r["sampler"]: r for r in sweep[level]}
        cells = [f"**{_fmt(by[n]['model_iou'])}**" if by[n].get("chosen") else by[n]["model_iou"] for n in samplers]
        rows.append([level, *cells, sweep[level][0]["subdivision_iou"]])
    return lines + _table(["level", *samplers, "subdivision"], rows)


def _real_houses_md(rows: list[dict]) -> list[str]:
    """The whole-house test: each real house's 64^3 grid detailed to 512^3, against the house
    voxelised at 512^3 directly, beside subdivision; and its VQGAN reconstruction."""
    lines = ["", "## Real houses never seen: 64³ → 512³ against direct 512³ voxelisation", ""]
    table = []
    for r in rows:
        m, sub = r.get("model", {}), r.get("subdivision", {})
        table.append([r["house"], r.get("vqgan_iou"), m.get("iou"), sub.get("iou"), m.get("fscore"), sub.get("fscore"),
                      None if m.get("isolated") is None else f"{100 * m['isolated']:.4f}", r.get("detail_s")])
    lines += _table(["house", "VQGAN IoU (64³)", "IoU model", "IoU subdivision", "F@2 model", "F@2 subdivision",
                     "isolated (%)", "detail (s)"], table)
    return lines + ["", "F@2: surface F-score at a tolerance of 2 fine voxels; isolated: output voxels with "
                        "no occupied 26-neighbour."]


def _pct(v):
    return None if v is None else 100 * v


def to_html(md: str, title: str = "ArchComplete evaluation", images: Path | None = None) -> str:
    """A small Markdown subset (headings, tables, images, paragraphs) as one HTML page; with
    ``images`` (the folder the figures are in) they are embedded, so the page stands alone."""
    out, table = [], []

    def flush_table():
        if not table:
            return
        rows = [r.strip().strip("|").split("|") for r in table if not set(r.replace("|", "").strip()) <= {"-"}]
        out.append("<table>")
        for i, r in enumerate(rows):
            tag = "th" if i == 0 else "td"
            out.append("<tr>" + "".join(f"<{tag}>{html.escape(c.strip())}</{tag}>" for c in r) + "</tr>")
        out.append("</table>")
        table.clear()

    for line in md.splitlines():
        if line.startswith("|"):
            table.append(line)
            continue
        flush_table()
        if line.startswith("## "):
            out.append(f"<h2>{html.escape(line[3:])}</h2>")
        elif line.startswith("# "):
            out.append(f"<h1>{html.escape(line[2:])}</h1>")
        elif line.startswith("!["):
            alt, src = line[2:].split("](", 1)
            src = src.rstrip(")")
            if images is not None and (images / src).is_file():
                src = "data:image/png;base64," + base64.b64encode((images / src).read_bytes()).decode()
            out.append(f'<p><img alt="{html.escape(alt)}" src="{html.escape(src)}"></p>')
        elif line.strip():
            out.append(f"<p>{html.escape(line).replace('`', '')}</p>")
    flush_table()
    style = ("body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#223}"
             "table{border-collapse:collapse}td,th{border:1px solid #bbc;padding:4px 10px;text-align:right}"
             "img{max-width:100%}")
    return (f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
            f"<style>{style}</style></head><body>" + "\n".join(out) + "</body></html>\n")


VIEWS_DIR = "views"


# what an evaluation writes into its folder beside views/ (write_report's three, the figures)
EVALUATION_FILES = ("report.md", "report.html", "tables.json", "samples.png", "novelty.png", "novelty_pairs.png",
                    "novelty_top5_cd.npy")


def clear_earlier_evaluation(out: str | Path) -> None:
    """Remove what an earlier evaluation left in ``out``: its report, figures and the designs of
    ``views/``. Left there, a second run with fewer samples or no completion showed the first
    run's designs in its report.html as its own. Other files stay."""
    import re

    out = Path(out)
    for name in EVALUATION_FILES:
        (out / name).unlink(missing_ok=True)
    views = out / VIEWS_DIR
    if views.is_dir():
        for f in views.iterdir():
            if re.fullmatch(r"(sample|completion)_\d{3}\.(npz|png)", f.name):
                f.unlink()


STAGE_NAME = ".evaluation"   # the running evaluation's folder inside its report folder: .evaluation.tmpPID


@contextmanager
def staged_evaluation(out: str | Path) -> Iterator[Path]:
    """A hidden folder inside ``out`` for the figures and views of the evaluation the block
    runs. When the block ends they replace the earlier evaluation's (``clear_earlier_evaluation``);
    when it raises or is interrupted they are removed, and the earlier evaluation stays as it
    was. Cleared at the start instead, a Ctrl-C in the minutes of sampling left the folder
    without its report. The block writes its report into the stage too (``write_report``), so
    the folder never holds one evaluation's figures under another's report (or none)."""
    out = make_folder(out)
    remove_dead_writers_folders(out / STAGE_NAME)      # a killed evaluation's (SIGKILL: no clean-up ran)
    stage = out / f"{STAGE_NAME}.tmp{os.getpid()}"
    shutil.rmtree(stage, ignore_errors=True)
    (stage / VIEWS_DIR).mkdir(parents=True)
    try:
        yield stage
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    # one evaluation's files at a time: two finishing together mixed their figures and reports
    with folder_lock(out, "another evaluation", wait=True):
        clear_earlier_evaluation(out)
        make_folder(out / VIEWS_DIR)
        last = {p: i + 1 for i, p in enumerate(report_paths(stage).values())}     # the report, once its figures are in
        for f in sorted((f for f in stage.rglob("*") if f.is_file()), key=lambda f: (last.get(f, 0), str(f))):
            os.replace(f, out / f.relative_to(stage))
    shutil.rmtree(stage)


def save_views(out: str | Path, name: str, grids: list) -> None:
    """Save the designs the report shows in 3D: ``views/{name}_{i:03d}.npz`` and its PNG."""

    from archcomplete.geometry.voxelize import VoxelGrid
    from archcomplete.voxels.npz import save_grid
    from archcomplete.voxels.preview import write_preview

    folder = Path(out) / VIEWS_DIR
    for i, occ in enumerate(grids):
        grid = VoxelGrid.design(occ)
        stem = folder / f"{name}_{i:03d}"
        save_grid(grid, stem.with_suffix(".npz"))
        write_preview(grid, stem.with_suffix(".png"), title=f"{name} {i}")


def report_paths(out: str | Path) -> dict[str, Path]:
    """The report's files in ``out``, by what they are, in the order they are written and moved in."""
    out = Path(out)
    return {"tables": out / "tables.json", "html": out / "report.html", "markdown": out / "report.md"}


def rewrite_report(out: str | Path, designs: str | Path | None = None, more: dict | None = None) -> dict:
    """Write the report of the evaluation in ``out`` again, with ``designs`` (the pipeline's, once
    they exist) and ``more`` tables (the pretrained flow's sampler sweep and real houses), and
    return its tables. Read and written under the folder's lock, as an evaluation moves in, so
    an ``evaluate`` into the same folder at that moment is not mixed with it."""
    with folder_lock(out, "another evaluation", wait=True):
        tables = json.loads(report_paths(out)["tables"].read_text()) | (more or {})
        write_report(tables, out, designs)
    return tables


def write_report(tables: dict, out: str | Path, designs: str | Path | None = None) -> dict[str, Path]:
    """report.md, report.html (with the 3D views of ``views/`` and of ``designs``) and tables.json."""
    from archcomplete.viewer import GALLERY_LIMIT, design_cards, embed_gallery

    out = Path(out)
    make_folder(out)
    md = markdown(tables)
    paths = report_paths(out)
    cards = design_cards(out / VIEWS_DIR) + (design_cards(designs, limit=GALLERY_LIMIT)
                                             if designs and Path(designs).is_dir() else [])
    intro = ("Every design of this report, drawn from its voxels: drag to orbit, scroll to zoom. The samples are "
             "those of the sample sheet, the completions those of the first completion input"
             + (f"; the designs and detailed designs are those in {designs}" if designs else "") + ".")
    page = embed_gallery(to_html(md, images=out), cards, "Designs in 3D", intro)
    # each file whole or as it was: the pipeline writes the report again once its designs exist
    write_text_atomic(paths["tables"], json.dumps(tables, indent=1, default=str))
    write_text_atomic(paths["html"], page)
    write_text_atomic(paths["markdown"], md + (f"\n{len(cards)} designs are shown as interactive 3D models in "
                                               "report.html.\n" if cards else ""))
    return paths
