"""Gaussian diffusion for the stage-2 levels (paper §4.3): noise schedules, the masked
forward process, the epsilon loss, and one DDPM or DDIM reverse step.

Occupancy is diffused as x0 in {-1, +1}. A fine patch lies inside its subdivided coarse
patch (fine ⊆ coarse, exactly, by construction of the pyramid), so the process runs only
where the subdivided coarse patch is mass: outside it every x_t is -1 (known empty), in
training and in sampling alike. The network thus learns exactly what the paper says it
does, which octants of each coarse voxel to prune, and a patch whose coarse input is empty
is -1 everywhere without running the network.

The reverse steps work on any tensor shape (patches or a fused grid's tiles), with
``alpha_bar`` values looked up per step.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import torch

from archcomplete.errors import OptionError
from archcomplete.voxels.decision import DECISIONS

EMPTY = -1.0


@dataclass(frozen=True)
class Schedule:
    """A noise schedule: ``betas`` of T steps, and the cumulative products alpha_bar."""

    betas: torch.Tensor          # (T,) float64

    @property
    def T(self) -> int:
        return len(self.betas)

    @functools.cached_property
    def alpha_bar(self) -> torch.Tensor:
        """Computed once: the samplers read it at every step of every batch."""
        return torch.cumprod(1.0 - self.betas, dim=0)


def linear_schedule(T: int = 1000, beta_start: float = 1e-4, beta_end: float = 0.02) -> Schedule:
    """The DDPM schedule (Ho et al. 2020), the paper's."""
    return Schedule(torch.linspace(beta_start, beta_end, T, dtype=torch.float64))


def cosine_schedule(T: int = 1000, s: float = 0.008) -> Schedule:
    """Nichol & Dhariwal (2021): alpha_bar(t) = cos^2(((t/T + s) / (1 + s)) pi / 2), betas <= 0.999."""
    t = torch.arange(T + 1, dtype=torch.float64) / T
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    return Schedule(torch.clamp(1 - f[1:] / f[:-1], max=0.999))


def make_schedule(name: str, T: int) -> Schedule:
    if name == "linear":
        return linear_schedule(T)
    if name == "cosine":
        return cosine_schedule(T)
    raise OptionError(f"unknown schedule {name!r} (linear or cosine)")


def to_signed(occ: torch.Tensor) -> torch.Tensor:
    """{0, 1} occupancy -> {-1, +1} floats."""
    return occ.float() * 2 - 1


def subdivide(coarse: torch.Tensor, factor: int = 2) -> torch.Tensor:
    """Nearest-neighbour subdivision of (..., S, S, S) to (..., fS, fS, fS) (the torch form of
    ``voxels.subdivision.subdivided``)."""
    for dim in (-3, -2, -1):
        coarse = coarse.repeat_interleave(factor, dim=dim)
    return coarse


def _bcast(values: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return values.to(like.device, like.dtype).reshape(-1, *([1] * (like.dim() - 1)))


def q_sample(x0: torch.Tensor, t: torch.Tensor, noise: torch.Tensor, sched: Schedule,
             mask: torch.Tensor) -> torch.Tensor:
    """x_t = sqrt(ab) x0 + sqrt(1 - ab) eps inside ``mask``, -1 outside."""
    ab = _bcast(sched.alpha_bar[t.cpu()], x0)
    x_t = ab.sqrt() * x0 + (1 - ab).sqrt() * noise
    return torch.where(mask, x_t, torch.full_like(x_t, EMPTY))


def masked_eps_loss(eps_pred: torch.Tensor, eps: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared epsilon error over the voxels where the process runs."""
    m = mask.to(eps_pred.dtype)
    return ((eps_pred.float() - eps.float()) ** 2 * m).sum() / m.sum().clamp(min=1.0)


def ddim_timesteps(T: int, steps: int) -> list[int]:
    """The ``steps`` diffusion steps a DDIM pass visits, from the last down: evenly spaced
    over [0, T) and always ending at 0 (Song et al. 2021, uniform skip)."""
    if not 1 <= steps <= T:
        raise OptionError(f"steps must lie in 1..{T}, got {steps}")
    return sorted({int(round(i * (T - 1) / max(1, steps - 1))) for i in range(steps)} if steps > 1 else {T - 1},
                  reverse=True)


def predict_x0(x_t: torch.Tensor, eps: torch.Tensor, ab: float) -> torch.Tensor:
    return ((x_t - math.sqrt(1 - ab) * eps) / math.sqrt(ab)).clamp(-1, 1)


def eps_from_x0(x_t: torch.Tensor, x0: torch.Tensor, ab: torch.Tensor) -> torch.Tensor:
    """The epsilon that x_t and a predicted x0 imply (``ab`` broadcast per sample): how an
    x0-predicting network feeds the epsilon samplers below."""
    ab = _bcast(ab, x_t)
    return (x_t - ab.sqrt() * x0) / (1 - ab).sqrt()


def masked_x0_loss(logits: torch.Tensor, fine: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Binary cross-entropy of x0 logits against the fine occupancy, over the voxels where the
    process runs: the loss of ``prediction = "x0"`` (the network's x0 is 2 sigmoid(logit) - 1,
    the posterior mean of a {-1, +1} voxel)."""
    m = mask.to(torch.float32)
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits.float(), fine.float(), reduction="none")
    return (bce * m).sum() / m.sum().clamp(min=1.0)


def keep_one_child(state: torch.Tensor, coarse: torch.Tensor) -> torch.Tensor:
    """Fine occupancy (N, 2s, 2s, 2s) from a final sampling state and its coarse input
    (N, s, s, s): ``state > 0`` inside the subdivided input, and wherever a coarse voxel is
    mass but none of its 8 children came out so, its child with the highest state. The
    pyramid is exact (a coarse voxel is the OR of its children), so every coarse mass voxel
    has at least one fine one; a sample that prunes all 8 has made a hole the data never has."""
    n, s = coarse.shape[0], coarse.shape[1]
    octants = state.reshape(n, s, 2, s, 2, s, 2).permute(0, 1, 3, 5, 2, 4, 6).reshape(n, s, s, s, 8)
    fine = octants > 0
    lost = coarse.bool() & ~fine.any(dim=-1)
    best = torch.nn.functional.one_hot(octants.argmax(dim=-1), 8).bool()
    fine = (fine | (lost[..., None] & best)) & coarse.bool()[..., None]
    return fine.reshape(n, s, s, s, 2, 2, 2).permute(0, 1, 4, 2, 5, 3, 6).reshape(n, 2 * s, 2 * s, 2 * s)


def ddim_step(x_t: torch.Tensor, eps: torch.Tensor, ab_t: float, ab_prev: float, eta: float,
              noise: torch.Tensor | None) -> torch.Tensor:
    """One DDIM update from alpha_bar ``ab_t`` to ``ab_prev`` (Song et al. 2021, eq. 12):
    x_prev = sqrt(ab_prev) x0 + sqrt(1 - ab_prev - sigma^2) eps + sigma z, with
    sigma = eta sqrt((1 - ab_prev) / (1 - ab_t)) sqrt(1 - ab_t / ab_prev). The predicted
    x0 is clipped to [-1, 1] and eps re-derived from it, so both stay consistent."""
    x0 = predict_x0(x_t, eps, ab_t)
    eps = (x_t - math.sqrt(ab_t) * x0) / math.sqrt(1 - ab_t)
    sigma = eta * math.sqrt((1 - ab_prev) / (1 - ab_t)) * math.sqrt(max(0.0, 1 - ab_t / ab_prev))
    out = math.sqrt(ab_prev) * x0 + math.sqrt(max(0.0, 1 - ab_prev - sigma ** 2)) * eps
    if sigma > 0:
        out = out + sigma * noise
    return out


def ddpm_step(x_t: torch.Tensor, eps: torch.Tensor, t: int, sched: Schedule, noise: torch.Tensor | None) -> torch.Tensor:
    """One ancestral DDPM step t -> t-1 with the posterior variance beta~_t (Ho et al. 2020,
    eqs. 6-7), from the clipped x0 prediction."""
    ab = sched.alpha_bar
    ab_t = float(ab[t])
    ab_prev = float(ab[t - 1]) if t > 0 else 1.0
    beta = float(sched.betas[t])
    x0 = predict_x0(x_t, eps, ab_t)
    mean = (math.sqrt(ab_prev) * beta / (1 - ab_t)) * x0 + (math.sqrt(1 - beta) * (1 - ab_prev) / (1 - ab_t)) * x_t
    if t == 0:
        return mean
    var = beta * (1 - ab_prev) / (1 - ab_t)
    return mean + math.sqrt(var) * noise


@dataclass(frozen=True)
class Sampler:
    """How to walk back from noise: ``ddim`` over ``steps`` steps with ``eta``, or ``ddpm``
    over all T steps; the final state read as occupancy by ``decision`` (``voxels/decision.py``:
    ``half``, p > 1/2, or ``iou``, the highest expected IoU)."""

    kind: str = "ddim"
    steps: int = 100
    eta: float = 0.0
    decision: str = "half"

    def __post_init__(self) -> None:
        if self.kind not in ("ddim", "ddpm"):
            raise OptionError(f"unknown sampler {self.kind!r} (ddim or ddpm)")
        if self.steps < 1:   # here, not at the first patch: a sampler is made before minutes of work
            raise OptionError(f"steps must be >= 1, got {self.steps}")
        if self.eta < 0:
            raise OptionError("eta must be >= 0")
        if self.decision not in DECISIONS:
            raise OptionError(f"decision must be {' or '.join(DECISIONS)}, got {self.decision!r}")

    def timesteps(self, sched: Schedule) -> list[int]:
        return list(range(sched.T - 1, -1, -1)) if self.kind == "ddpm" else ddim_timesteps(sched.T, self.steps)

    def stochastic(self) -> bool:
        return self.kind == "ddpm" or self.eta > 0

    def step(self, x_t: torch.Tensor, eps: torch.Tensor, i: int, ts: list[int], sched: Schedule,
             noise: torch.Tensor | None) -> torch.Tensor:
        """The update at the ``i``-th visited step ``ts[i]``."""
        t = ts[i]
        if self.kind == "ddpm":
            return ddpm_step(x_t, eps, t, sched, noise)
        ab = sched.alpha_bar
        ab_prev = float(ab[ts[i + 1]]) if i + 1 < len(ts) else 1.0
        return ddim_step(x_t, eps, float(ab[t]), ab_prev, self.eta, noise)
