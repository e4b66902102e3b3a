"""The settings of an evaluation, one definition for the library, the ``evaluate`` command (its
option defaults) and the flows (their parameters): a module of its own, light to import."""

from __future__ import annotations

from dataclasses import dataclass

from archcomplete.apps.defaults import DEFAULT_KEEP, DEFAULT_TOP_K, keep_value
from archcomplete.errors import OptionError
from archcomplete.seeds import check_seed
from archcomplete.voxels.regularise import CLEANUP_PASSES


@dataclass(frozen=True)
class EvalConfig:
    samples: int = 256            # generated shapes (the paper: 256)
    refs: int = 256               # reference houses: unseen ones (see ``references``), else the store's first
    references: str = "unseen"    # unseen: houses no run trained on, as the paper's test set, when 2 or
                                  # more exist; store: the store's first valid houses
    points: int = 2048            # per shape
    top_k: int | None = DEFAULT_TOP_K   # as `archcomplete sample`
    completion_inputs: int = 8    # unseen houses to complete
    completions: int = 10         # k per input (the paper: 10)
    keep: str = DEFAULT_KEEP      # half-z: a prefix of the token order, as the paper
    upsampler_patches: int = 64   # held-out patches per level
    heldout_houses: int = 4       # the pipeline trains every model with --holdout this many
    seed: int = 0
    cleanup: int = CLEANUP_PASSES

    def __post_init__(self) -> None:
        check_seed(self.seed)
        object.__setattr__(self, "keep", keep_value(self.keep))   # HALF-Z is half-z, as on the command line
        if self.keep == "input":   # every cell of an unseen house kept: its "completions" reconstruct it
            raise OptionError("--keep input keeps all of each house: the evaluation would complete nothing; keep a "
                              "half or a token box")


DEFAULTS = EvalConfig()
