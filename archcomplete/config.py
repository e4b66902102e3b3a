"""Typed configuration: frozen dataclasses, overridable from a TOML or YAML file.

A config file has one table per section, e.g.::

    [ingest]
    up = "y"
    [[ingest.label_rules]]
    pattern = "mauer"
    label = "wall"

    [voxelize]
    resolution = 128
    drop = ["door", "window", "ground", "space", "opening", "furniture"]
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from archcomplete.errors import InputError
from archcomplete.geometry.labels import LabelRule
from archcomplete.geometry.part import DEFAULT_DROP, LABELS
from archcomplete.geometry.units import UNIT_SCALE

RESOLUTIONS = (64, 128, 256, 512)


@dataclass(frozen=True)
class IngestConfig:
    """How house files become parts."""

    unit: str | None = None          # None: the file's own (IFC, glTF) or metres
    up: str = "auto"                 # "auto", "y" or "z" for unit-less mesh formats
    force: bool = False              # accept a house outside the plausible 2-200 m
    repair: bool = True              # light pymeshlab repair of parts that are not closed
    label_rules: tuple[LabelRule, ...] = ()
    max_file_mb: float = 2048.0      # refuse larger files
    max_faces: int = 20_000_000      # refuse meshes with more triangles in total

    def __post_init__(self) -> None:
        if self.unit is not None and self.unit.lower() not in UNIT_SCALE:
            raise ValueError(f"unknown unit {self.unit!r}; use one of {', '.join(UNIT_SCALE)}")
        if self.up not in ("auto", "y", "z"):
            raise ValueError(f"up must be auto, y or z, not {self.up!r}")


@dataclass(frozen=True)
class VoxelizeConfig:
    """How parts become a solid voxel grid over the 48 m design space."""

    resolution: int = 64
    drop: frozenset[str] = DEFAULT_DROP
    design_space_m: float = 48.0
    touch: bool = True               # mass where a part's surface touches a voxel

    def __post_init__(self) -> None:
        if self.resolution not in RESOLUTIONS:
            raise ValueError(f"resolution must be one of {RESOLUTIONS}, not {self.resolution}")
        bad = set(self.drop) - set(LABELS)
        if bad:
            raise ValueError(f"unknown labels to drop: {', '.join(sorted(bad))}")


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
        raise ValueError(f"unknown labels {', '.join(sorted(bad))}; known: {', '.join(LABELS)}")
    return labels


def load_config(path: str | Path | None) -> Config:
    """Read a TOML or YAML config file over the defaults; None gives the defaults."""
    if path is None:
        return Config()
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(path, f"cannot read config ({exc.__class__.__name__}: {exc})") from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            data = yaml.safe_load(text) or {}
        else:
            data = tomllib.loads(text)
    except Exception as exc:  # parser errors of either format
        raise InputError(path, f"not valid {path.suffix.lstrip('.') or 'TOML'}: {exc}") from None
    if not isinstance(data, dict):
        raise InputError(path, "config must be a table of sections")
    unknown = set(data) - {"ingest", "voxelize"}
    if unknown:
        raise InputError(path, f"unknown config sections: {', '.join(sorted(unknown))}")
    try:
        ingest = dict(data.get("ingest", {}))
        ingest["label_rules"] = tuple(LabelRule(**r) for r in ingest.get("label_rules", ()))
        vox = dict(data.get("voxelize", {}))
        if "drop" in vox:
            vox["drop"] = frozenset(vox["drop"])
        return Config(ingest=IngestConfig(**ingest), voxelize=VoxelizeConfig(**vox))
    except (TypeError, ValueError) as exc:
        raise InputError(path, f"bad config: {exc}") from None


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {k: _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, (set, frozenset)):
        return sorted(_jsonable(v) for v in obj)
    return obj
