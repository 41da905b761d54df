"""The symbolic state as perception believes it: Observation -> tokens (used by stages D, S and T).

Planners must reason over this, never over the true scene; the checker and the simulator use the truth.
Each token comes from a discrete group state l* = argmax p(l), so a perception error becomes a wrong token
and can make a plan fail, which is what the paper measures.
"""

from __future__ import annotations

from pegboard.model import Category, Instance, Observation, Part, PartKind, Shape
from pegboard.world.state import fits
from pegboard.world.tokens import State, Token, tok

PERCEIVED_SIZE_TOLERANCE_MM = 0.75
"""Slack on the fit clearance window for sizes measured from RGB-D (catalogue sizes differ by >= 2 mm)."""

_SHAPES = {"circle": Shape.CIRCLE, "hexagon": Shape.HEXAGON, "square": Shape.SQUARE}


def perceived_part(inst: Instance) -> Part:
    """A Part reconstructed from an instance's category and argmax identity/state labels."""
    kind: PartKind
    shape: Shape
    if inst.category is Category.PEG:
        is_shaft = inst.label("gear_shaft_exist") == "with gear shaft"
        kind = PartKind.SHAFT if is_shaft else PartKind.PEG
        shape = Shape.CIRCLE if is_shaft else _SHAPES[inst.label("peg_identity").split()[0]]
    elif inst.category is Category.HOLE:
        kind, shape = PartKind.HOLE, _SHAPES[inst.label("hole_identity").split()[0]]
    elif inst.category is Category.GEAR:
        kind = PartKind.GEAR
        shape = Shape.HUB_GEAR if inst.label("gear_identity") == "hub gear" else Shape.SPUR_GEAR
    else:
        kind, shape = PartKind.GRIPPER, Shape.JAW
    stub = inst.stub_mm if shape is Shape.HUB_GEAR else None
    if shape is Shape.HUB_GEAR and stub is None:
        stub = 1.0  # a hub gear whose stub was not measured fits nothing
    return Part(
        id=inst.id,
        kind=kind,
        shape=shape,
        catalogue_id="perceived",
        nominal_mm=inst.size_mm or 1.0,
        stub_mm=stub,
        pose=inst.pose,
        mounted_on=inst.mounted_on if kind is PartKind.GEAR else None,
    )


def perceived_kinds(observation: Observation) -> dict[str, PartKind]:
    """Instance id -> perceived part kind, for grounding plan steps against the perceived state."""
    return {inst.id: perceived_part(inst).kind for inst in observation.instances}


def perceived_state(observation: Observation) -> State:
    """The initial symbolic state S0 as perception believes it."""
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    tokens: set[Token] = set()
    held = [i.id for i in observation.instances if "graspable" in i.groups and i.label("graspable") == "grasped"]
    gripper = [i for i in observation.instances if i.category is Category.GRIPPER]
    occupied = bool(gripper) and gripper[0].label("occupancy") == "occupied"
    if held and occupied:
        tokens.add(tok("holding", held[0]))
    elif not occupied:
        tokens.add(tok("gripper_free"))
    # occupied but no part seen grasped (or grasped seen but the gripper empty): neither token, so any
    # plan that needs the gripper fails the dry run until perception agrees with itself.
    for inst in observation.instances:
        part = parts[inst.id]
        if part.kind is PartKind.GRIPPER:
            continue
        if inst.rests_on and inst.rests_on in parts:
            tokens.add(tok("on", inst.id, inst.rests_on))
        mounted_here = any(i.mounted_on == inst.id for i in observation.instances)
        if "visibility" in inst.groups and inst.label("visibility") == "visible" and not mounted_here:
            tokens.add(tok("clear", inst.id))
        if part.kind in (PartKind.HOLE, PartKind.SHAFT) or part.mounted_on:
            tokens.add(tok("fixed", inst.id))
        elif not (inst.id in held and not occupied):
            tokens.add(tok("movable", inst.id))
        if part.mounted_on and part.mounted_on in parts:
            tokens.add(tok("inserted", inst.id, part.mounted_on))
        if part.kind is PartKind.HOLE:
            rotated = inst.label("rotation") == "misaligned" and part.shape is not Shape.CIRCLE
            tokens.add(tok("misaligned", inst.id) if rotated else tok("aligned", inst.id))
        elif part.kind in (PartKind.SHAFT, PartKind.GEAR):
            tokens.add(tok("aligned", inst.id))
    for male in parts.values():
        for female in parts.values():
            if male.id != female.id and fits(male, female, tolerance_mm=PERCEIVED_SIZE_TOLERANCE_MM):
                tokens.add(tok("fits", male.id, female.id))
    return frozenset(tokens)
