"""The seeds every command and config takes: 0 to 2**32 - 1. Every generator here accepts
them (torch's take 64 bits, numpy's any non-negative integer), and so do the seeds derived
from them (``(seed * 1_000_003 + step) * 1_000_033 + i`` for a stage-2 training patch), once
reduced to torch's 64 bits by ``torch_seed``. A larger or negative seed was a traceback deep
in a run (``Overflow when unpacking long long``), after its data had been read."""

from __future__ import annotations

from archcomplete.errors import OptionError

SEED_MAX = 2**32 - 1


def check_seed(value: int, name: str = "seed") -> int:
    """``value``, or a one-line refusal of a seed outside 0..SEED_MAX."""
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= SEED_MAX:
        raise OptionError(f"{name} must be an integer from 0 to {SEED_MAX}, got {value!r}")
    return value


def torch_seed(derived: int) -> int:
    """A derived seed within torch's 64 bits (``Generator.manual_seed``). One below 2**64 is
    itself, so runs seeded before this existed are unchanged (for the stage-2 patches'
    formula, every seed up to 18 million)."""
    return derived % (1 << 64)
