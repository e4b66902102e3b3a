"""A decoder-only mini-GPT over the 8^3 = 512 codebook tokens (paper §4.2.2), after nanoGPT.

Tokens are in (z, y, x) raster order, so the lowest storey comes first; the start token
has its own id K (vocabulary K + 1) and the context is 513. The head predicts codes only.
Sampling keeps a key/value cache per layer, so each new token costs one position.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from archcomplete.models.precision import autocast


@dataclass(frozen=True)
class GPTShape:
    codebook_size: int = 512
    block_size: int = 513
    n_layer: int = 8
    n_head: int = 8
    n_embd: int = 512
    dropout: float = 0.0


class SelfAttention(nn.Module):
    def __init__(self, s: GPTShape):
        super().__init__()
        self.n_head = s.n_head
        self.qkv = nn.Linear(s.n_embd, 3 * s.n_embd)
        self.proj = nn.Linear(s.n_embd, s.n_embd)
        self.dropout = s.dropout

    def forward(self, x: torch.Tensor, cache: list | None = None) -> torch.Tensor:
        b, t, c = x.shape
        q, k, v = self.qkv(x).split(c, dim=2)
        q, k, v = (y.view(b, t, self.n_head, c // self.n_head).transpose(1, 2) for y in (q, k, v))
        if cache is not None:
            if cache and t > 1:
                raise ValueError("with a cache, feed one new position at a time")
            if cache:  # append this step's keys and values to the cached ones
                k = torch.cat([cache[0], k], dim=2)
                v = torch.cat([cache[1], v], dim=2)
            cache[:] = [k, v]
        causal = cache is None or t > 1
        y = F.scaled_dot_product_attention(q, k, v, is_causal=causal,
                                           dropout_p=self.dropout if self.training else 0.0)
        return self.proj(y.transpose(1, 2).contiguous().view(b, t, c))


class Block(nn.Module):
    def __init__(self, s: GPTShape):
        super().__init__()
        self.ln1 = nn.LayerNorm(s.n_embd)
        self.attn = SelfAttention(s)
        self.ln2 = nn.LayerNorm(s.n_embd)
        self.mlp = nn.Sequential(nn.Linear(s.n_embd, 4 * s.n_embd), nn.GELU(), nn.Linear(4 * s.n_embd, s.n_embd),
                                 nn.Dropout(s.dropout))

    def forward(self, x: torch.Tensor, cache: list | None = None) -> torch.Tensor:
        x = x + self.attn(self.ln1(x), cache)
        return x + self.mlp(self.ln2(x))


class MiniGPT(nn.Module):
    def __init__(self, shape: GPTShape = GPTShape()):
        super().__init__()
        self.shape = shape
        self.sos = shape.codebook_size
        self.tok = nn.Embedding(shape.codebook_size + 1, shape.n_embd)
        self.pos = nn.Embedding(shape.block_size, shape.n_embd)
        self.drop = nn.Dropout(shape.dropout)
        self.blocks = nn.ModuleList(Block(shape) for _ in range(shape.n_layer))
        self.ln_f = nn.LayerNorm(shape.n_embd)
        self.head = nn.Linear(shape.n_embd, shape.codebook_size, bias=False)
        self.apply(self._init)

    @staticmethod
    def _init(m: nn.Module) -> None:
        if isinstance(m, (nn.Linear, nn.Embedding)):
            nn.init.normal_(m.weight, std=0.02)
        if isinstance(m, nn.Linear) and m.bias is not None:
            nn.init.zeros_(m.bias)

    def forward(self, idx: torch.Tensor, caches: list | None = None, start: int = 0) -> torch.Tensor:
        """Logits over codes for each position of ``idx`` (B, T); with ``caches`` (one list
        per layer) only the new positions ``start .. start + T`` are computed."""
        t = idx.shape[1]
        if start + t > self.shape.block_size:
            raise ValueError(f"sequence of {start + t} exceeds the context of {self.shape.block_size}")
        pos = torch.arange(start, start + t, device=idx.device)
        x = self.drop(self.tok(idx) + self.pos(pos)[None])
        for i, block in enumerate(self.blocks):
            x = block(x, None if caches is None else caches[i])
        return self.head(self.ln_f(x))

    def loss(self, tokens: torch.Tensor, pkeep: float = 1.0, generator: torch.Generator | None = None,
             forward=None) -> torch.Tensor:
        """Next-token cross-entropy on (B, N) code sequences; with ``pkeep`` < 1 the inputs
        (not the targets) are corrupted: each token is replaced by a random code with
        probability 1 - pkeep. ``forward``: the module to run (a DDP wrapper of this one, so
        gradients synchronise); default this model."""
        inputs = tokens
        if pkeep < 1.0:
            keep = torch.rand(tokens.shape, generator=generator, device=tokens.device) < pkeep
            noise = torch.randint(0, self.shape.codebook_size, tokens.shape, generator=generator, device=tokens.device)
            inputs = torch.where(keep, tokens, noise)
        sos = torch.full((tokens.shape[0], 1), self.sos, dtype=tokens.dtype, device=tokens.device)
        logits = (forward or self)(torch.cat([sos, inputs[:, :-1]], dim=1))
        return F.cross_entropy(logits.float().reshape(-1, logits.shape[-1]), tokens.reshape(-1))   # fp32 loss

    @torch.no_grad()
    def generate(self, n: int, length: int = 512, top_k: int | None = None, temperature: float = 1.0,
                 generator: torch.Generator | None = None, use_cache: bool = True,
                 known: torch.Tensor | None = None, precision: str = "auto") -> torch.Tensor:
        """Sample ``n`` sequences of ``length`` codes (B, length). ``known`` (n or 1, length),
        -1 where free, fixes the other positions (shape completion: observed tokens are kept
        and condition everything after them; the rest is sampled). The network runs in
        ``precision`` (models/precision.py), the sampling from its logits in fp32."""
        device = self.pos.weight.device
        seq = torch.full((n, 1), self.sos, dtype=torch.long, device=device)
        caches = [[] for _ in self.blocks] if use_cache else None
        for step in range(length):
            with autocast(precision, device):
                if use_cache:
                    logits = self(seq[:, -1:], caches, start=step)[:, -1]
                else:
                    logits = self(seq)[:, -1]
            nxt = _sample(logits.float(), top_k, temperature, generator)
            if known is not None:
                k = known[:, step:step + 1].to(device).expand(n, 1)
                nxt = torch.where(k >= 0, k, nxt)
            seq = torch.cat([seq, nxt], dim=1)
        return seq[:, 1:]


def _sample(logits: torch.Tensor, top_k: int | None, temperature: float, generator) -> torch.Tensor:
    logits = logits / max(temperature, 1e-8)
    if top_k is not None and top_k < logits.shape[-1]:
        kth = torch.topk(logits, top_k, dim=-1).values[:, -1:]
        logits = logits.masked_fill(logits < kth, -math.inf)
    probs = torch.softmax(logits.float(), dim=-1)
    return torch.multinomial(probs, 1, generator=generator)
