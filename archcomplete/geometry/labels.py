"""Canonical part labels from IFC classes or from node/group/material names.

Name rules are ordered ``(regex, label)`` pairs tried on the lower-cased name; the first
match wins. User rules (from config) are tried before the defaults, so a user can both add
words and override a default. The defaults are ordered so that the specific wins over the
general: "GroundFloor_Wall" is a wall, "House02Door" a door, "Grass" ground; and every
element word (English, German, French, Spanish) beats every room or zone word, so a part
named for its room and its element ("Living_Room_Floor", "Wohnzimmer_Boden") is the element,
never a dropped space.
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from archcomplete.errors import OptionError
from archcomplete.geometry.part import LABELS


@dataclass(frozen=True)
class LabelRule:
    """Names matching ``pattern`` (a case-insensitive regex searched anywhere) get ``label``."""

    pattern: str
    label: str

    def __post_init__(self) -> None:
        if self.label not in LABELS:
            raise OptionError(f"label rule {self.pattern!r}: unknown label {self.label!r}")
        try:
            re.compile(self.pattern)
        except re.error as exc:
            raise OptionError(f"label rule {self.pattern!r}: bad regex ({exc})") from None


# A name that names an element beats one that names a room or zone: the room rule comes
# last, so "Living_Room_Floor" is a slab and only a bare "Living Room" is a space.
ROOM_WORDS = (r"ifcspace|(?<![a-z])space(?![a-z])|(?<![a-z])zone?(?![a-z])|"
              r"(?<![a-z])(bed|bath|living|dining|guest|store|storage|utility|laundry|boiler|plant|wash|rest|"
              r"cloak|play|family|sitting|drawing|dressing|changing)? ?room(?![a-z])|"
              r"zimmer(?![a-z])|raum(?![a-z])|(?<![a-z])flur(?![a-z])|"
              r"(?<![a-z])pi(è|e)ce(?![a-z])|(?<![a-z])chambre(?![a-z])|(?<![a-z])salle(?![a-z])|"
              r"(?<![a-z])s(é|e)jour(?![a-z])|(?<![a-z])salon(?![a-z])|"
              r"habitaci(ó|o)n(?![a-z])|(?<![a-z])dormitorio(?![a-z])|(?<![a-z])sala(?![a-z])|"
              r"(?<![a-z])sal(ó|o)n(?![a-z])|(?<![a-z])cuarto(?![a-z])|(?<![a-z])estancia(?![a-z])")

DEFAULT_NAME_RULES: tuple[LabelRule, ...] = (
    LabelRule(r"(?<!out)door|t(ü|ue)r(?!m)|porte(?!r)|puerta|deur\b", "door"),
    LabelRule(r"window|fenster|fen(ê|e)tre|ventana|glazing|skylight", "window"),
    LabelRule(r"opening|(?<![a-z])void(?![a-z])|(?<![a-z])hole(?![a-z])", "opening"),
    LabelRule(r"stair|(?<![a-z])steps?(?![a-z])|treppe|escalier|escalera|ramp(?![a-z])", "stair"),
    LabelRule(r"railing|handrail|balustrad|banister|gel(ä|ae)nder|parapet|barandilla", "railing"),
    LabelRule(r"roof|dach|toit|techo|tejado|cubierta|gutter|chimney|ridge", "roof"),
    LabelRule(r"wall|wand|(?<![a-z])mur|partition|facade|fassade|cloison|pared|tabique", "wall"),
    LabelRule(r"slab|floor|ceiling|decke|boden|estrich|deck(?![a-z])|plinth|foundation|footing|"
              r"(?<![a-z])sol(?![a-z])|plancher|dalle|plafond|suelo|losa|forjado", "slab"),
    LabelRule(r"column|pillar|st(ü|ue)tze|s(ä|ae)ule|(?<![a-z])post(?![a-z])|pier(?![a-z])|poteau|pilar|columna",
              "column"),
    LabelRule(r"beam|balken|tr(ä|ae)ger|joist|lintel|girder|rafter|purlin|sparren|pfette|poutre|viga", "beam"),
    LabelRule(r"furni|sofa|couch|chair|table|(?<![a-z])bed(?![a-z])|desk|cabinet|shelf|"
              r"wardrobe|kitchen|counter|toilet|bathtub|sink", "furniture"),
    LabelRule(r"ground|grass|terrain|(?<![a-z])site(?![a-z])|lawn|soil|landscape|gel(ä|ae)nde(?!r)|"
              r"gras(?![a-z])|pelouse|terreno", "ground"),
    LabelRule(ROOM_WORDS, "space"),
)

# IFC classes (IFC2X3 and IFC4), including their *Type and *StandardCase variants by prefix.
IFC_CLASS_LABELS: dict[str, str] = {
    "IfcWall": "wall", "IfcCurtainWall": "wall",
    "IfcSlab": "slab", "IfcCovering": "slab", "IfcFooting": "slab", "IfcPile": "slab",
    "IfcRoof": "roof", "IfcChimney": "roof",
    "IfcStair": "stair", "IfcStairFlight": "stair", "IfcRamp": "stair", "IfcRampFlight": "stair",
    "IfcColumn": "column",
    "IfcBeam": "beam",
    "IfcRailing": "railing",
    "IfcFurnishingElement": "furniture", "IfcFurniture": "furniture", "IfcSystemFurnitureElement": "furniture",
    "IfcDoor": "door",
    "IfcWindow": "window",
    "IfcSite": "ground", "IfcGeographicElement": "ground",
    "IfcSpace": "space",
    "IfcOpeningElement": "opening", "IfcOpeningStandardCase": "opening", "IfcVoidingFeature": "opening",
}

def ifc_class_label(ifc_class: str) -> str | None:
    """Label for an IFC class, or None for classes that say nothing on their own
    (IfcMember, IfcPlate, IfcBuildingElementProxy, ...): their aggregate parent or name decides."""
    for cls in (ifc_class, ifc_class.removesuffix("StandardCase"), ifc_class.removesuffix("ElementedCase")):
        if cls in IFC_CLASS_LABELS:
            return IFC_CLASS_LABELS[cls]
    return None


class Labeller:
    """Applies user rules, then the default rules, to candidate names."""

    def __init__(self, extra_rules: Sequence[LabelRule] = ()):
        self.rules = tuple(extra_rules) + DEFAULT_NAME_RULES
        self._compiled = [(re.compile(r.pattern, re.IGNORECASE), r.label) for r in self.rules]

    def from_names(self, names: Iterable[str | None], default: str = "other") -> str:
        """The first rule that matches any candidate name (candidates in priority order).

        Rules are tried in order across all names, so a user rule matching a material
        name beats a default rule matching the node name.
        """
        cands = [_split_camel(n).lower() for n in names if n]
        for rx, label in self._compiled:
            if any(rx.search(c) for c in cands):
                return label
        return default


def _split_camel(name: str) -> str:
    """'House02Door' -> 'House02 Door', so word-boundary rules see camel-case words."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", " ", name)
