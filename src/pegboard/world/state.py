"""From a ground-truth :class:`~pegboard.model.Scene` to its initial symbolic state and goal tokens."""

from __future__ import annotations

from pegboard.model import Pair, Part, PartKind, Scene, Shape
from pegboard.world.tokens import State, Token, tok

MAX_FIT_CLEARANCE_MM = 1.0
"""A male fits a female when the female's opening exceeds the male's width by (0, this] mm."""

ALIGN_TOLERANCE_DEG = 2.0
"""A non-circular hole whose yaw is within this of a symmetry angle needs no align."""

SYMMETRY_DEG: dict[Shape, float] = {Shape.SQUARE: 90.0, Shape.HEXAGON: 60.0}
"""Rotational symmetry of non-circular cross-sections; shapes absent here need no alignment."""

_PEG_SHAPES = (Shape.CIRCLE, Shape.HEXAGON, Shape.SQUARE)


def yaw_offset_deg(shape: Shape, yaw_deg: float) -> float:
    """Smallest rotation (degrees, signed) that brings ``yaw_deg`` onto a symmetry angle of ``shape``."""
    period = SYMMETRY_DEG.get(shape)
    if period is None:
        return 0.0
    r = yaw_deg % period
    return r if r <= period / 2 else r - period


def is_misaligned(part: Part) -> bool:
    """True for a non-circular hole rotated in-plane beyond :data:`ALIGN_TOLERANCE_DEG`."""
    return part.kind is PartKind.HOLE and abs(yaw_offset_deg(part.shape, part.pose.yaw_deg)) > ALIGN_TOLERANCE_DEG


def fits(male: Part, female: Part, *, tolerance_mm: float = 0.0) -> bool:
    """Static geometric compatibility of a male with a female (shape family and clearance).

    ``tolerance_mm`` widens the accepted clearance window on both sides, for sizes estimated by perception.
    """

    def clearance_ok(inner: float, outer: float) -> bool:
        return -tolerance_mm < outer - inner <= MAX_FIT_CLEARANCE_MM + tolerance_mm + 1e-9

    if male.kind is PartKind.PEG and female.kind is PartKind.HOLE:
        return (
            male.shape in _PEG_SHAPES
            and male.shape == female.shape
            and clearance_ok(male.nominal_mm, female.nominal_mm)
        )
    if male.kind is PartKind.GEAR and female.kind is PartKind.SHAFT:
        return clearance_ok(female.nominal_mm, male.nominal_mm)
    if male.kind is PartKind.GEAR and female.kind is PartKind.GEAR and female.stub_mm is not None:
        return male.id != female.id and clearance_ok(female.stub_mm, male.nominal_mm)
    return False


def goal_token(pair: Pair) -> Token:
    """The token that says a pair is assembled."""
    return tok("inserted", pair.male, pair.female)


def initial_state(scene: Scene) -> State:
    """The true symbolic state at scene start. Nothing is localized yet: localizing is a skill."""
    tokens: set[Token] = set()
    parts = [p for p in scene.parts if p.kind is not PartKind.GRIPPER]
    covered = {p.rests_on for p in parts if p.rests_on} | {p.mounted_on for p in parts if p.mounted_on}
    held = scene.held_part
    tokens.add(tok("holding", held) if held else tok("gripper_free"))
    for part in parts:
        if part.id not in covered:
            tokens.add(tok("clear", part.id))
        if part.rests_on:
            tokens.add(tok("on", part.id, part.rests_on))
        if part.kind in (PartKind.HOLE, PartKind.SHAFT) or part.mounted_on:
            tokens.add(tok("fixed", part.id))
        else:
            tokens.add(tok("movable", part.id))
        if part.mounted_on:
            tokens.add(tok("inserted", part.id, part.mounted_on))
        if part.kind in (PartKind.HOLE, PartKind.SHAFT, PartKind.GEAR):
            tokens.add(tok("misaligned", part.id) if is_misaligned(part) else tok("aligned", part.id))
    for male in parts:
        for female in parts:
            if male.id != female.id and fits(male, female):
                tokens.add(tok("fits", male.id, female.id))
    return frozenset(tokens)


def part_kinds(scene: Scene) -> dict[str, PartKind]:
    """Part id -> kind, for grounding plan steps."""
    return {p.id: p.kind for p in scene.parts}
