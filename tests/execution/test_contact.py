"""Contact regression tests (DESIGN.md): trustworthy physics at the catalogue's 0.5 mm diametral clearance."""

from __future__ import annotations

import pytest

from pegboard.execution.rig import RIG_XY_STIFFNESS_N_M, build_rig
from pegboard.scenes.catalogue import CATALOGUE, CLEARANCE_MM

PUSH_N = 10.0
INSERTED_FRACTION = 0.6
"""A male counts as inserted once it is this fraction of the way from the female's top to its seat."""
JAMMED_DEPTH_MM = 0.2
MAX_PENETRATION_MM = 0.2
SETTLE_S = 1.5
TILT_SETTLE_S = 2.5

PAIRS = [
    ("peg_circle_S", "hole_circle_S"),
    ("peg_circle_M", "hole_circle_M"),
    ("peg_circle_L", "hole_circle_L"),
    ("peg_hexagon_M", "hole_hexagon_M"),
    ("peg_hexagon_L", "hole_hexagon_L"),
    ("peg_square_S", "hole_square_S"),
    ("peg_square_M", "hole_square_M"),
    ("gear_spur_M", "shaft_M"),
    ("gear_spur_S", "shaft_S"),
    ("gear_spur_S", "gear_hub_M"),
]
IDS = [f"{m}-in-{f}" for m, f in PAIRS]


def _depth_mm(male: str, female: str, **kw: float) -> float:
    rig = build_rig(CATALOGUE[male], CATALOGUE[female], **kw)  # type: ignore[arg-type]
    rig.push(PUSH_N)
    rig.step(TILT_SETTLE_S if kw.get("tilt_deg") else SETTLE_S)
    return rig.depth_below_top_m() * 1000.0


def _inserted_mm(female: str) -> float:
    rig = build_rig(CATALOGUE["peg_circle_S"], CATALOGUE[female])
    return INSERTED_FRACTION * (rig.female.height_m - rig.female.seat_m) * 1000.0


@pytest.mark.parametrize(("male", "female"), PAIRS, ids=IDS)
def test_aligned_male_inserts(male: str, female: str) -> None:
    assert _depth_mm(male, female) > _inserted_mm(female)


@pytest.mark.parametrize("offset_mm", [0.35, 0.6])
@pytest.mark.parametrize(("male", "female"), PAIRS, ids=IDS)
def test_offset_male_jams_on_rim(male: str, female: str, offset_mm: float) -> None:
    # Radial clearance is 0.25 mm: both offsets put the male's edge on the rim.
    assert offset_mm > CLEARANCE_MM / 2
    assert _depth_mm(male, female, offset_m=(offset_mm / 1000.0, 0.0)) < JAMMED_DEPTH_MM


@pytest.mark.parametrize(("male", "female"), PAIRS, ids=IDS)
def test_one_degree_tilt_still_inserts(male: str, female: str) -> None:
    assert _depth_mm(male, female, tilt_deg=1.0) > _inserted_mm(female)


HOLE_PAIRS = [(m, f) for m, f in PAIRS if f.startswith("hole")]
WALL_OFFSET_M = 0.008
"""How far beyond touching the rim the male is placed to land fully on the fixture's top face."""


@pytest.mark.parametrize(("male", "female"), HOLE_PAIRS, ids=[f"{m}-on-{f}" for m, f in HOLE_PAIRS])
def test_penetration_under_10n_push_on_top_face(male: str, female: str) -> None:
    # Push down on solid material beside the hole: the bottom may sink into the top face by < 0.2 mm.
    offset = CATALOGUE[male].nominal_mm / 2000 + WALL_OFFSET_M
    rig = build_rig(CATALOGUE[male], CATALOGUE[female], offset_m=(offset, 0.0))
    rig.push(PUSH_N)
    rig.step(SETTLE_S)
    assert -0.05 < rig.depth_below_top_m() * 1000.0 < MAX_PENETRATION_MM


@pytest.mark.parametrize(("male", "female"), PAIRS, ids=IDS)
def test_penetration_under_10n_push_into_wall(male: str, female: str) -> None:
    # Inserted, then pushed sideways with 10 N against the hole wall: it may sink into the wall by < 0.2 mm.
    rig = build_rig(CATALOGUE[male], CATALOGUE[female])
    rig.push(PUSH_N)
    rig.step(SETTLE_S)
    radial_clearance_m = CLEARANCE_MM / 2000.0
    rig.set_xy(radial_clearance_m + PUSH_N / RIG_XY_STIFFNESS_N_M, 0.0)
    rig.step(0.5)
    lateral = float(rig.data.xpos[rig.male_body][0])
    penetration_mm = (lateral - radial_clearance_m) * 1000.0
    assert -0.02 < penetration_mm < MAX_PENETRATION_MM
