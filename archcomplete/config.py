"""The config file: the settings of ingest (``geometry.ingest.IngestConfig``) and of
voxelisation (``geometry.voxelize.VoxelizeConfig``), each beside the code it configures,
read from a TOML or YAML file over their defaults.

A config file has one table per section, e.g.::

    [ingest]
    up = "y"
    [[ingest.label_rules]]
    pattern = "mauer"
    label = "wall"

    [voxelize]
    resolution = 128       # voxelize's grid when -r is not given (data build refuses it)
    drop = ["door", "window", "ground", "space", "opening", "furniture"]

Each setting is checked by its type (``archcomplete.settings``), so a wrong one is one line
naming it.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from archcomplete.errors import InputError, OptionError, parse_yaml
from archcomplete.files import read_config_text
from archcomplete.geometry.ingest_config import IngestConfig
from archcomplete.geometry.part import LABELS
from archcomplete.geometry.voxelize_config import VoxelizeConfig
from archcomplete.settings import from_data


@dataclass(frozen=True)
class Config:
    ingest: IngestConfig = field(default_factory=IngestConfig)
    voxelize: VoxelizeConfig = field(default_factory=VoxelizeConfig)

    def hash(self) -> str:
        """A short content hash of the config, for provenance and caching."""
        blob = json.dumps(_jsonable(dataclasses.asdict(self)), sort_keys=True).encode()
        return hashlib.sha256(blob).hexdigest()[:16]


def parse_labels(text: str | None) -> frozenset[str]:
    """'door,window' -> frozenset, refusing unknown labels."""
    if not text:
        return frozenset()
    labels = frozenset(s.strip().lower() for s in text.split(",") if s.strip())
    bad = labels - set(LABELS)
    if bad:
        raise OptionError(f"unknown labels {', '.join(sorted(bad))}; known: {', '.join(LABELS)}")
    return labels


def load_config(path: str | Path | None) -> Config:
    """Read a TOML or YAML config file over the defaults; None gives the defaults."""
    if path is None:
        return Config()
    path = Path(path)
    text = read_config_text(path)
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            data = parse_yaml(text) or {}
        else:
            data = tomllib.loads(text)
    except Exception as exc:  # parser errors of either format
        raise InputError(path, f"not valid {path.suffix.lstrip('.') or 'TOML'}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(path, "config must be a table of sections")
    unknown = set(data) - {"ingest", "voxelize"}
    if unknown:
        raise InputError(path, f"unknown config sections: {', '.join(sorted(map(str, unknown)))}")
    try:   # every setting checked by its type: a wrong kind was a traceback, or taken as it was
        return from_data(Config, data)
    except ValueError as exc:   # also the settings' own OptionErrors (an unknown unit, label or regex)
        raise InputError(path, f"bad config: {exc}") from None


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted(_jsonable(v) for v in obj)
    return obj
