"""Which runs an evaluation is of: a ``--runs`` list (folders, ``pretrained``) sorted by what
their checkpoints say they are — one transformer run (which names its VQGAN) and any number
of upsampler runs."""

from __future__ import annotations

from pathlib import Path

from archcomplete.errors import OptionError
from archcomplete.pretrained import PRETRAINED, UPSAMPLERS, run_folder
from archcomplete.train.checkpoint import load_checkpoint
from archcomplete.train.engine import CHECKPOINT


def runs_to_evaluate(spec: str) -> tuple[str, list[str]]:
    """(the transformer run, the upsampler runs) a comma-separated list names; ``pretrained``
    names the shipped transformer and levels. Refuses a list without exactly one transformer
    run, or with a run of a kind that is not evaluated (a VQGAN run is known through its
    transformer)."""
    named = [x.strip() for x in spec.split(",") if x.strip()]
    named = sum(([f"{PRETRAINED}:{m}" for m in ("transformer", *UPSAMPLERS)] if x == PRETRAINED else [x]
                 for x in named), [])
    gpt_run, ups = None, []
    for r in named:
        r = str(run_folder(r, "transformer"))
        kind = load_checkpoint(Path(r) / CHECKPOINT).get("kind")
        if kind == "transformer":
            if gpt_run is not None:
                raise OptionError(f"--runs names two transformer runs: {gpt_run} and {r}")
            gpt_run = r
        elif kind == "upsampler":
            ups.append(r)
        elif kind != "vqgan":
            raise OptionError(f"{r}: a {kind} run cannot be evaluated")
    if gpt_run is None:
        raise OptionError("--runs must include a transformer run")
    return gpt_run, ups


def paper_memory_table(progress=None) -> dict:
    """Paper Table 3: the training memory of the paper-preset U-Nets of the three levels."""
    from archcomplete.evaluate.memory import memory_table
    from archcomplete.train.config import upsampler_preset

    return memory_table({lv: upsampler_preset("paper", lv).ddpm.shape for lv in (1, 2, 3)}, progress=progress)
