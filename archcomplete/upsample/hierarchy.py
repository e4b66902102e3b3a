"""The hierarchical upsampler (paper §4.3, inference): a 64^3 design through the trained
levels, 64^3 -> 128^3 -> 256^3 -> 512^3 (the result's file: ``store/detail.py``).

Between levels only bool grids are held (512^3 bool is 128 MB; the float state of a level
lives in its sparse tiles).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np

from archcomplete.design_space import DETAIL_RESOLUTIONS
from archcomplete.errors import OptionError
from archcomplete.geometry.voxelize import VoxelGrid
from archcomplete.models.diffusion import Sampler
from archcomplete.upsample.level import LevelStats, upsample_level

LEVEL_INPUT = {1: 64, 2: 128, 3: 256}   # the grid size each level takes
# the share of a patch its neighbours overlap: a quarter (the paper's) or a half. Measured on
# 80 whole held-out 6 m chunks per level with the shipped levels (benchmarks/bench_levels.py
# --chunks 80): a half with the Gaussian fusion gains +0.0024 IoU at level 3 and +0.001 at
# level 2 over the paper's quarter with averaging, at 2-3x the patches; a half averaged
# uniformly loses 0.004-0.005 (more predictions from near a patch's border). The default stays
# the paper's
OVERLAPS = {"quarter": 4, "half": 2}


def level_chain(runs: Sequence, start: int, to: int) -> list:
    """The runs that take a ``start``^3 grid to ``to``^3, checked: one per level, in order."""
    if to not in DETAIL_RESOLUTIONS or to <= start:
        raise OptionError(f"--to must be 128, 256 or 512 and above the input's {start}")
    first = {v: k for k, v in LEVEL_INPUT.items()}.get(start)
    if first is None:
        raise OptionError(f"a {start}^3 input cannot be detailed: inputs are 64^3, 128^3 or 256^3")
    needed = list(range(first, first + int(np.log2(to // start))))
    by_level: dict = {}
    for r in runs:
        if r.level in by_level:
            raise OptionError(f"two runs for level {r.level} ({by_level[r.level].path} and {r.path}): "
                              "give one per level")
        by_level[r.level] = r
    missing = [lv for lv in needed if lv not in by_level]
    if missing:
        have = ", ".join(f"level {r.level} ({r.path})" for r in runs) or "none"
        raise OptionError(f"{start}^3 -> {to}^3 needs upsampler level(s) {', '.join(map(str, missing))}; given: {have}")
    return [by_level[lv] for lv in needed]


def sampler_for(sampler: Sampler | Callable[[Any], Sampler] | None, run) -> Sampler:
    """The sampler a level runs with: ``sampler`` itself, its value for the run when it is a
    function of the run, or (None) the run's own."""
    return sampler(run) if callable(sampler) else (sampler or run.default_sampler())


def detail(grid: VoxelGrid, runs: Sequence, to: int = 512, sampler: Sampler | Callable[[Any], Sampler] | None = None,
           fusion: str = "average", batch: int = 8, seed: int = 0, skip_empty: bool = True,
           device: str = "cpu", progress: Callable[[int, int, int], None] | None = None,
           overlap: str = "quarter") -> tuple[VoxelGrid, list[LevelStats]]:
    """The grid detailed to ``to``^3 and each level's statistics. ``sampler`` defaults to
    each run's own (DDIM with the step count and eta validated for it); a function of the run
    gives each level its own (``UpsamplerRun.sampler_with``: the options changed, the rest
    the level's); ``overlap``: how much of a patch its neighbours share at every level
    (``OVERLAPS``)."""
    if overlap not in OVERLAPS:
        raise OptionError(f"unknown overlap {overlap!r} ({' or '.join(OVERLAPS)})")
    chain = level_chain(runs, grid.resolution, to)
    occ, stats = np.asarray(grid.occ, bool), []
    for run in chain:
        s = sampler_for(sampler, run)
        report = (lambda done, total, lv=run.level: progress(lv, done, total)) if progress else None
        occ, st = upsample_level(occ, run.denoiser(), run.patch, run.schedule, s, fusion, batch,
                                 seed * 1000 + run.level, skip_empty, report, device,
                                 overlap=run.patch // OVERLAPS[overlap])
        stats.append(st)
    factor = occ.shape[0] / grid.resolution
    return VoxelGrid(occ, np.asarray(grid.origin_m, float), grid.pitch_m / factor), stats


def stats_table(stats: list[LevelStats]) -> list[dict]:
    return [asdict(s) for s in stats]
