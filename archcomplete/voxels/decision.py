"""How a level's final state becomes occupancy. The state is each voxel's posterior mean
2p - 1 (p: the probability that it is mass), and two rules read it:

* ``half``: mass where p > 1/2, each voxel's most likely value (the fewest wrong voxels);
* ``iou``: the selection with the highest expected IoU against the truth under the model's
  own probabilities (Nowozin 2014, *Optimal decisions from probabilistic models: the
  intersection-over-union case*). Voxels are taken most likely first, k of them, where k
  maximises S_k / (k + P - S_k), with S_k the sum of the k largest p and P the sum of all: the
  ratio of expected intersection to expected union. IoU counts a missed voxel and a wrong one
  alike but divides by the union, so where the truth is uncertain it pays to take voxels
  below p = 1/2 (the cut sits near J / (1 + J) for an expected IoU J). It has no parameter:
  nothing is tuned on any house.

Each unit a sampler makes (a patch, or a whole grid) takes its own cut. Both rules return a
state shifted so that ``> 0`` is the decision, so ``keep_one_child`` and the plain threshold
read it as before.
"""

from __future__ import annotations

import torch

DECISIONS = ("half", "iou")


def iou_cut(p: torch.Tensor) -> float:
    """The probability above which voxels are taken so that the expected IoU is highest: half
    way between the last voxel taken and the first left out (0 takes every voxel with p > 0,
    and nothing is taken where every p is 0)."""
    ps = p.flatten().double().sort(descending=True).values
    if ps.numel() == 0 or float(ps[0]) <= 0:
        return 1.0
    taken = ps.cumsum(0)
    k = torch.arange(1, len(ps) + 1, dtype=torch.float64)
    best = int((taken / (k + taken[-1] - taken)).argmax())
    after = float(ps[best + 1]) if best + 1 < len(ps) else 0.0
    return (float(ps[best]) + after) / 2


def decided_state(state: torch.Tensor, mask: torch.Tensor, decision: str, per_unit: bool = True) -> torch.Tensor:
    """``state`` shifted so that ``> 0`` inside ``mask`` is the ``decision``'s occupancy: one cut
    per leading index (independent patches) when ``per_unit``, else one for the whole tensor
    (the tiles of one grid)."""
    if decision == "half":
        return state
    if decision not in DECISIONS:
        raise ValueError(f"unknown decision {decision!r} ({' or '.join(DECISIONS)})")
    p = ((state + 1) / 2).clamp(0, 1) * mask
    units = range(len(state)) if per_unit else [slice(None)]
    out = state.clone()
    for u in units:
        out[u] = state[u] - (2 * iou_cut(p[u][mask[u]]) - 1)
    return out
