"""Units, up axes and the plausibility check that catches a wrong unit.

Conventions (DESIGN.md §3): metres, Z up, right-handed. glTF is Y-up by its spec. OBJ, PLY,
STL and OFF carry neither unit nor up axis: the unit is metres unless the user says
otherwise, and the up axis is the user's ``--up`` or, failing that, :func:`guess_up_axis`.
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from archcomplete.errors import OptionError

UNIT_SCALE: dict[str, float] = {
    "m": 1.0, "mm": 1e-3, "cm": 1e-2, "dm": 0.1, "km": 1e3, "in": 0.0254, "ft": 0.3048,
}

# A house smaller or larger than this (largest extent, metres) means a wrong unit.
PLAUSIBLE_EXTENT_M = (2.0, 200.0)
TYPICAL_EXTENT_M = 12.0       # a house's largest extent, to rank the units that make one plausible
_UNIT_NAMES = {"mm": "millimetres", "cm": "centimetres", "in": "inches", "ft": "feet", "km": "kilometres"}

# Rotation taking a Y-up, right-handed frame to Z-up: (x, y, z) -> (x, -z, y).
Y_UP_TO_Z_UP = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], dtype=np.float64)
Z_UP_TO_Y_UP = np.linalg.inv(Y_UP_TO_Z_UP)

# Exporters whose unit-less mesh formats are Y-up (Blender's and Maya's defaults, game tools)
# and those that write Z-up (CAD). This project's own OBJ and PLY say which they are.
_Y_UP_WRITERS = re.compile(r"blender|maya|3ds ?max|cinema ?4d|unity|unreal|houdini|godot", re.I)
_Z_UP_WRITERS = re.compile(r"rhino|sketchup|autocad|revit|archicad|freecad|vectorworks|solidworks|archcomplete", re.I)
# formats a Y-up writer exports Z-up: Blender's PLY and STL exporters keep its Z up (axis_up
# "Z", in the legacy exporters of 3.x and the new ones of 3.6 and 4.x alike); only its OBJ
# exporter turns the scene Y up. Read off Blender 3.4's exports of a 10 x 6 x 3 m house.
_Z_UP_FORMATS_OF = {"blender": (".ply", ".stl")}


def unit_scale(unit: str) -> float:
    try:
        return UNIT_SCALE[unit.lower()]
    except KeyError:
        raise OptionError(f"unknown unit {unit!r}; use one of {', '.join(UNIT_SCALE)}") from None


def writer_of(path: Path, head_bytes: int = 2048) -> str:
    """The exporter named in the file's header comments ('' if none is recognised)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(head_bytes).decode("latin-1")
    except OSError:
        return ""
    for rx in (_Y_UP_WRITERS, _Z_UP_WRITERS):
        m = rx.search(head)
        if m:
            return m.group(0)
    return ""


# the header of an OBJ or PLY archcomplete wrote (apps/export.MESH_HEADERS): it names its up axis
_OWN_HEADER = re.compile(r"written by archcomplete: metres, ([YZ]) up")


def own_up_axis(path: Path, head_bytes: int = 2048) -> str | None:
    """The up axis ("y" or "z") an OBJ or PLY written here says it has; None for other files."""
    try:
        with open(path, "rb") as fh:
            m = _OWN_HEADER.search(fh.read(head_bytes).decode("latin-1"))
    except OSError:
        return None
    return m.group(1).lower() if m else None


def guess_up_axis(path: Path, extents: Sequence[float]) -> tuple[str, str]:
    """Decide Y-up or Z-up for a unit-less mesh file; returns (axis, why).

    The rule, in order: (0) a file written here says its axis; (1) a Y-up writer (Blender,
    Maya, game tools) named in the header means y, except in the formats it writes Z-up
    (Blender's PLY and STL); (2) a CAD writer (Rhino, SketchUp, ...) means z; (3) otherwise
    the axis of the two with the smaller extent is up, since houses are wider than tall.
    """
    own = own_up_axis(path)
    if own is not None:
        return own, f"written by archcomplete ({own.upper()}-up)"
    writer = writer_of(path)
    if writer and path.suffix.lower() in _Z_UP_FORMATS_OF.get(writer.lower(), ()):
        return "z", f"written by {writer}, whose {path.suffix.lower().lstrip('.').upper()} exporter is Z-up"
    if writer and _Y_UP_WRITERS.fullmatch(writer):
        return "y", f"written by {writer} (Y-up)"
    if writer and _Z_UP_WRITERS.fullmatch(writer):
        return "z", f"written by {writer} (Z-up)"
    ext_y, ext_z = float(extents[1]), float(extents[2])
    if ext_y < ext_z:
        return "y", f"y extent {ext_y:.2f} < z extent {ext_z:.2f}"
    return "z", f"z extent {ext_z:.2f} <= y extent {ext_y:.2f}"


def check_plausible_extent(extent_m: float, path: Path | str, force: bool = False) -> None:
    """Refuse a house whose largest extent is outside about 2-200 m, unless forced."""
    lo, hi = PLAUSIBLE_EXTENT_M
    if force or lo <= extent_m <= hi:
        return
    from archcomplete.errors import InputError

    # the units that make it a house, the likeliest first (the span nearest a house's 12 m),
    # with the span each gives: a 10 m house in inches (SketchUp's unit) spans 394 units,
    # which centimetres also make plausible (3.9 m), and the first plausible unit alone sent
    # the user to --unit cm
    units = ("mm", "cm", "in", "ft") if extent_m > hi else ("km",) if extent_m > 0 else ()
    fits = sorted(((unit, extent_m * UNIT_SCALE[unit]) for unit in units if lo <= extent_m * UNIT_SCALE[unit] <= hi),
                  key=lambda fit: abs(np.log(fit[1] / TYPICAL_EXTENT_M)))[:2]
    hint = ""
    if fits:
        spans = " or ".join(f"{_UNIT_NAMES[unit]} ({span:.3g} m)" for unit, span in fits)
        hint = f"; is it in {spans}? pass --unit {' or --unit '.join(unit for unit, _ in fits)}"
    raise InputError(path, f"house spans {extent_m:.4g} m, outside the plausible {lo:g}-{hi:g} m"
                           f"{hint} (or --force)")
