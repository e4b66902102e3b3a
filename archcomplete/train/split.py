"""The split of a training run: which houses of which store it trained on, recorded in its
checkpoint so that evaluation can tell the houses the run saw from the ones it never did.

A house counts as seen when its row is one the run trained on (in the same store, by
fingerprint) or when its source — the source file's sha256, so every augmented variant and
every copy of the file — is one the run trained on, or one the weights it was fine-tuned
from (``--init-from``) had seen: a fine-tuned run inherits its source's sources. Every
"held-out" figure of the evaluation is computed on houses unseen by the runs it uses, never
on "the store's last K".
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

METADATA_KEY = "split"


@dataclass(frozen=True)
class Split:
    """The houses one run trained on."""

    store: str                       # the store: a URL, or an absolute path (location.store_place)
    fingerprint: str                 # its content hash (store.zarr_store.store_fingerprint)
    holdout: int                     # the K of --holdout K (0: trained on every valid house)
    positions: tuple[int, ...]       # positions among the store's valid houses (what the datasets take)
    rows: tuple[int, ...]            # the same houses as store rows
    sources: tuple[str, ...]         # their source ids (sha256 of the source), sorted, unique
    # the source ids the weights it started from had seen (--init-from: the source run's own and
    # what it inherited), sorted; None when that run recorded no split, so they are unknown
    inherited: tuple[str, ...] | None = ()

    @property
    def houses(self) -> int:
        return len(self.rows)

    def seen_sources(self) -> set[str] | None:
        """Every source the run's weights have seen, its own and inherited; None: unknown."""
        return None if self.inherited is None else set(self.sources) | set(self.inherited)

    def to_dict(self) -> dict:
        return {"store": self.store, "fingerprint": self.fingerprint, "holdout": self.holdout,
                "positions": list(self.positions), "rows": list(self.rows), "sources": list(self.sources),
                "inherited": None if self.inherited is None else list(self.inherited)}

    @classmethod
    def from_dict(cls, d: dict) -> "Split":
        inherited = d.get("inherited", [])   # a run from before inheritance was recorded: none
        return cls(str(d["store"]), str(d["fingerprint"]), int(d["holdout"]), tuple(int(p) for p in d["positions"]),
                   tuple(int(r) for r in d["rows"]), tuple(str(s) for s in d["sources"]),
                   None if inherited is None else tuple(str(s) for s in inherited))


def inherited_from(source_state: dict) -> tuple[str, ...] | None:
    """What a run fine-tuned from ``source_state`` (a checkpoint) inherits: every source the
    source's weights had seen; None when it records no split (what it saw is unknown)."""
    recorded = (source_state.get("metadata") or {}).get(METADATA_KEY)
    seen = Split.from_dict(recorded).seen_sources() if recorded else None
    return None if seen is None else tuple(sorted(seen))


def source_ids(store: str | Path, rows: Sequence[int] | None = None) -> list[str]:
    """Each house row's source id: the sha256 of its source (its name when none was read)."""
    from archcomplete.store.zarr_store import open_root

    root = open_root(store)
    sha, names = root["house_sha256"][:], root["house_source"][:]
    rows = range(len(sha)) if rows is None else rows
    return [str(sha[r]) or f"source:{names[r]}" for r in rows]


def make_split(store: str | Path, holdout: int = 0) -> Split:
    """The split of a run trained with ``--holdout holdout``: the store's valid houses but the
    last ``holdout`` and every other variant of their sources (``data.training_positions``)."""
    from archcomplete.train.data import training_positions

    return split_of_positions(store, training_positions(store, holdout), holdout)


def split_of_positions(store: str | Path, positions: Sequence[int] | None, holdout: int = 0) -> Split:
    """The split of a run trained on these positions among the store's valid houses (None: all)."""
    from archcomplete.store.location import store_place
    from archcomplete.store.zarr_store import store_fingerprint
    from archcomplete.train.data import valid_houses

    _, valid = valid_houses(store, validate=False)
    positions = list(range(len(valid))) if positions is None else [int(p) for p in positions]
    rows = [int(valid[p]) for p in positions]
    return Split(store_place(store), store_fingerprint(store), int(holdout), tuple(positions), tuple(rows),
                 tuple(sorted(set(source_ids(store, rows)))))


def as_split(store: str | Path, split: "Split | Sequence[int] | None") -> Split:
    """A recipe's split argument as a Split: a Split as it is, positions (or None: every
    valid house) as the split of those positions."""
    return split if isinstance(split, Split) else split_of_positions(store, split)


def run_split(run: str | Path, model: str = "transformer") -> Split | None:
    """The split a run's checkpoint records (``run`` a folder, or ``pretrained[:NAME]`` for a
    shipped ``model``); None for a run trained before splits were recorded."""
    from archcomplete.pretrained import run_folder
    from archcomplete.train.checkpoint import load_checkpoint
    from archcomplete.train.engine import CHECKPOINT

    meta = load_checkpoint(run_folder(run, model) / CHECKPOINT).get("metadata") or {}
    return Split.from_dict(meta[METADATA_KEY]) if METADATA_KEY in meta else None


def seen_by(splits: Sequence[Split | None]) -> set[str] | None:
    """Every source the weights of ``splits``' runs have seen, own and inherited; None when
    that is unknown for one of them (no split recorded, or unknown inheritance)."""
    seen: set[str] = set()
    for split in splits:
        known = split.seen_sources() if split is not None else None
        if known is None:
            return None
        seen |= known
    return seen


def unseen_rows(store: str | Path, splits: Sequence[Split]) -> list[int]:
    """The valid house rows of ``store`` that none of ``splits`` trained on: neither the row
    (when the split is of this very store) nor any house of a source its weights have seen
    (inherited ones included). None when a split's inheritance is unknown: nothing is unseen."""
    from archcomplete.store.zarr_store import store_fingerprint
    from archcomplete.train.data import valid_houses

    seen_sources = seen_by(splits)
    if seen_sources is None:
        return []
    _, valid = valid_houses(store, validate=False)
    fingerprint = store_fingerprint(store)
    seen_rows = {r for s in splits if s.fingerprint == fingerprint for r in s.rows}
    ids = source_ids(store)
    return [int(r) for r in valid if int(r) not in seen_rows and ids[int(r)] not in seen_sources]


def positions_of(store: str | Path, rows: Sequence[int]) -> list[int]:
    """Store rows of valid houses as positions among the valid houses (what datasets take)."""
    from archcomplete.train.data import valid_houses

    _, valid = valid_houses(store, validate=False)
    where = {int(r): i for i, r in enumerate(valid)}
    return [where[int(r)] for r in rows]


def describe(split: Split | None, store_fingerprint: str) -> str:
    """One phrase for the report: what the run trained on."""
    if split is None:
        return "no split recorded (a run from before splits were recorded): nothing counts as held out"
    where = "this store" if split.fingerprint == store_fingerprint else f"another store ({split.store})"
    held = f"--holdout {split.holdout}" if split.holdout else "no held-out houses"
    if split.inherited is None:
        held += ", fine-tuned from weights that record no split: nothing counts as held out"
    elif split.inherited:
        held += f", fine-tuned from weights that had seen {len(split.inherited)} sources (not held out either)"
    return f"{split.houses} houses of {where}, {len(split.sources)} sources, {held}"


def record_split(run: str | Path, split: Split) -> None:
    """Write ``split`` into the metadata of a run's checkpoint (atomically): for a run trained
    before splits were recorded whose training houses are known, e.g. from its ``--holdout``."""
    from archcomplete.train.checkpoint import load_checkpoint, save_checkpoint
    from archcomplete.train.engine import CHECKPOINT

    path = Path(run) / CHECKPOINT
    state = load_checkpoint(path)
    state["metadata"] = {**(state.get("metadata") or {}), METADATA_KEY: split.to_dict()}
    save_checkpoint(path, {k: v for k, v in state.items() if k != "format"})
