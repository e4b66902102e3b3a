"""How house files become parts (``IngestConfig``): a module of its own, light to import, so
that a command reading its config does not load the mesh libraries ``ingest`` needs."""

from __future__ import annotations

from dataclasses import dataclass

from archcomplete.errors import OptionError
from archcomplete.geometry.labels import LabelRule
from archcomplete.geometry.units import UNIT_SCALE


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
    max_geometry_s: float = 600.0    # refuse an IFC whose geometry the kernel has not made by then

    def __post_init__(self) -> None:
        if self.unit is not None and self.unit.lower() not in UNIT_SCALE:
            raise OptionError(f"unknown unit {self.unit!r}; use one of {', '.join(UNIT_SCALE)}")
        if self.up not in ("auto", "y", "z"):
            raise OptionError(f"up must be auto, y or z, not {self.up!r}")
        if not self.max_geometry_s > 0:     # NaN too
            raise OptionError(f"max_geometry_s must be a positive number of seconds, not {self.max_geometry_s!r}")
