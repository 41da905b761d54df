"""The parts catalogue: real dimensions of every part a scene can contain.

Sizes follow common peg-in-hole benchmark kits (10-22 mm pegs, 0.5 mm diametral clearance) and small
module-1 spur gears on 6-10 mm shafts. All lengths in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

from pegboard.model import PairType, PartKind, Shape, SizeClass

CLEARANCE_MM = 0.5
"""Diametral clearance between every male and its female (hole width - peg width, bore - shaft)."""

PEG_WIDTH_MM: dict[SizeClass, float] = {SizeClass.S: 10.0, SizeClass.M: 16.0, SizeClass.L: 22.0}
"""Circle diameter, hexagon across-flats, square side."""
PEG_LENGTH_MM = 40.0
HOLE_DEPTH_MM = 25.0
FIXTURE_HEIGHT_MM = 30.0
FIXTURE_MARGIN_MM = 14.0
"""Solid wall between the hole and the fixture block's edge, each side."""

SHAFT_DIAMETER_MM: dict[SizeClass, float] = {SizeClass.S: 6.0, SizeClass.M: 8.0, SizeClass.L: 10.0}
SHAFT_BASE_MM = 24.0
"""Diameter of the shaft's base flange (its footprint)."""
SHAFT_COLLAR_MM = 4.0
"""Height of the flange a mounted gear rests on."""
GEAR_OUTER_MM: dict[SizeClass, float] = {SizeClass.S: 30.0, SizeClass.M: 40.0, SizeClass.L: 50.0}
GEAR_THICKNESS_MM = 8.0
SHAFT_HEIGHT_MM = SHAFT_COLLAR_MM + GEAR_THICKNESS_MM
"""Every shaft's pin ends flush with the top of a gear disk seated on its collar. A hub gear's stub is narrower
than the shaft it sits on (HUB_STUB_SIZE), so a longer pin could never carry a hub gear; one length for every
shaft means no part's geometry depends on what the task mounts on it."""
HUB_STUB_HEIGHT_MM = 12.0
HUB_STUB_SIZE: dict[SizeClass, SizeClass] = {SizeClass.M: SizeClass.S, SizeClass.L: SizeClass.M}
"""A hub gear of size M carries an S-size stub (same width as an S shaft), L carries M."""


@dataclass(frozen=True)
class CatalogueEntry:
    """One catalogue part: identity plus the geometry a simulator needs to build it."""

    id: str
    kind: PartKind
    shape: Shape
    size: SizeClass
    nominal_mm: float
    """Peg/shaft width, hole width or gear bore."""
    height_mm: float
    footprint_mm: float
    """Width of the part's bounding square on the table."""
    depth_mm: float | None = None
    """Hole depth (hole fixtures)."""
    outer_mm: float | None = None
    """Tip diameter (gears)."""
    stub_mm: float | None = None
    """Stub width (hub gears)."""


def _build() -> dict[str, CatalogueEntry]:
    entries: list[CatalogueEntry] = []
    for shape in (Shape.CIRCLE, Shape.HEXAGON, Shape.SQUARE):
        for size, width in PEG_WIDTH_MM.items():
            # A hexagon's corners stick out 2/sqrt(3) beyond its flats; a square's by sqrt(2).
            corner = {Shape.CIRCLE: 1.0, Shape.HEXAGON: 1.1547, Shape.SQUARE: 1.4142}[shape]
            entries.append(
                CatalogueEntry(
                    id=f"peg_{shape.value}_{size.value}",
                    kind=PartKind.PEG,
                    shape=shape,
                    size=size,
                    nominal_mm=width,
                    height_mm=PEG_LENGTH_MM,
                    footprint_mm=round(width * corner, 2),
                )
            )
            hole = width + CLEARANCE_MM
            entries.append(
                CatalogueEntry(
                    id=f"hole_{shape.value}_{size.value}",
                    kind=PartKind.HOLE,
                    shape=shape,
                    size=size,
                    nominal_mm=hole,
                    height_mm=FIXTURE_HEIGHT_MM,
                    footprint_mm=round(hole * corner + 2 * FIXTURE_MARGIN_MM, 2),
                    depth_mm=HOLE_DEPTH_MM,
                )
            )
    for size, shaft in SHAFT_DIAMETER_MM.items():
        entries.append(
            CatalogueEntry(
                id=f"shaft_{size.value}",
                kind=PartKind.SHAFT,
                shape=Shape.CIRCLE,
                size=size,
                nominal_mm=shaft,
                height_mm=SHAFT_HEIGHT_MM,
                footprint_mm=SHAFT_BASE_MM,
            )
        )
        entries.append(
            CatalogueEntry(
                id=f"gear_spur_{size.value}",
                kind=PartKind.GEAR,
                shape=Shape.SPUR_GEAR,
                size=size,
                nominal_mm=shaft + CLEARANCE_MM,
                height_mm=GEAR_THICKNESS_MM,
                footprint_mm=GEAR_OUTER_MM[size],
                outer_mm=GEAR_OUTER_MM[size],
            )
        )
        if size in HUB_STUB_SIZE:
            entries.append(
                CatalogueEntry(
                    id=f"gear_hub_{size.value}",
                    kind=PartKind.GEAR,
                    shape=Shape.HUB_GEAR,
                    size=size,
                    nominal_mm=shaft + CLEARANCE_MM,
                    height_mm=GEAR_THICKNESS_MM + HUB_STUB_HEIGHT_MM,
                    footprint_mm=GEAR_OUTER_MM[size],
                    outer_mm=GEAR_OUTER_MM[size],
                    stub_mm=SHAFT_DIAMETER_MM[HUB_STUB_SIZE[size]],
                )
            )
    return {e.id: e for e in entries}


CATALOGUE: dict[str, CatalogueEntry] = _build()
"""Catalogue id -> entry. Ids: peg_<shape>_<S|M|L>, hole_<shape>_<size>, shaft_<size>, gear_spur_<size>,
gear_hub_<M|L>."""

PAIR_SHAPE: dict[PairType, Shape] = {
    PairType.CIRCLE_PEG_IN_HOLE: Shape.CIRCLE,
    PairType.HEXAGON_PEG_IN_HOLE: Shape.HEXAGON,
    PairType.SQUARE_PEG_IN_HOLE: Shape.SQUARE,
}

PAIR_PHRASE: dict[PairType, str] = {
    PairType.CIRCLE_PEG_IN_HOLE: "circle peg-in-hole",
    PairType.HEXAGON_PEG_IN_HOLE: "hexagon peg-in-hole",
    PairType.SQUARE_PEG_IN_HOLE: "square peg-in-hole",
    PairType.GEAR_ON_SHAFT: "gear-on-shaft",
    PairType.GEAR_ON_GEAR: "gear-on-gear",
}
"""How instructions name each pair type."""


def entry(catalogue_id: str) -> CatalogueEntry:
    """Look up a catalogue entry, raising ``KeyError`` that names the unknown id."""
    try:
        return CATALOGUE[catalogue_id]
    except KeyError:
        raise KeyError(f"unknown catalogue id {catalogue_id!r}") from None
