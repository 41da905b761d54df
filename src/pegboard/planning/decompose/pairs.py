"""Pair selection (Algorithm 1, SelectPairs): which male goes into which female, from what perception saw.

Candidates come from the perceived state's ``fits(m, f)`` tokens (shape family and size clearance from the
category prior and the RGB-D size estimate), restricted to movable males and to females nothing is mounted
on yet. An optimal assignment (``scipy.optimize.linear_sum_assignment``) then gives every male at most one
female and vice versa: as many pairs as possible, and among those the least total cost, where a pair's cost
is its size-fit residual (how far the measured clearance is from the catalogue's nominal clearance) plus its
XY distance. Nothing depends on the instances' order or ids: rows and columns are laid out in a geometric
order, and pairs come back in a geometric order too. Geometrically identical candidates (two L hexagon holes
for two L hexagon pegs) are interchangeable, and the task's goals are equivalence classes, so either
assignment is right; the distance term makes the choice the nearer one.

The instruction (read by :mod:`pegboard.planning.decompose.instructions`) then filters the matching: macro
("assemble everything") keeps all pairs; category ("square peg-in-hole") keeps pairs of that type; attribute
("smallest circle peg-in-hole") keeps the one pair of that type whose male is smallest or largest by estimated
size. A kept pair whose female perception does not see fixed (a hub gear loose on the table, or in the
gripper) cannot be assembled until that female is mounted, so the pair of the matching that mounts it is added
as a prerequisite, recursively (:func:`pegboard.world.goals.prerequisites`, the walk the truth side's goal
closure uses too); :func:`select_pairs_detailed` says which pairs were asked for and which were added.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from pegboard.model import Observation, Pair, PairType, Part, PartKind, Shape, TaskMode
from pegboard.planning.decompose.instructions import (
    InstructionError,
    PairSelectionError,
    TaskIntent,
    parse_instruction,
)
from pegboard.scenes.catalogue import CLEARANCE_MM
from pegboard.world import State, perceived_part, perceived_state, tok
from pegboard.world.goals import prerequisites

NOMINAL_CLEARANCE_MM = CLEARANCE_MM
"""The catalogue's clearance between a male and its female; a pair's size-fit residual is measured from it."""
FIT_WEIGHT_MM_PER_MM = 10.0
"""Cost (mm of XY distance) of one mm of size-fit residual: fit dominates, distance breaks near-ties."""
_INFEASIBLE = 1e9

_PEG_PAIR = {Shape.CIRCLE: PairType.CIRCLE_PEG_IN_HOLE, Shape.HEXAGON: PairType.HEXAGON_PEG_IN_HOLE,
             Shape.SQUARE: PairType.SQUARE_PEG_IN_HOLE}


__all__ = [
    "InstructionError", "PairSelection", "PairSelectionError", "TaskIntent", "candidate_pairs", "geometric_key",
    "match_pairs", "opening_mm", "pair_cost", "pair_id", "pair_type_of", "parse_instruction",
    "select_pairs", "select_pairs_detailed",
]


def pair_type_of(male: Part, female: Part) -> PairType | None:
    """The pair type a (male, female) combination forms, or None when it forms none."""
    if male.kind is PartKind.PEG and female.kind is PartKind.HOLE and male.shape == female.shape:
        return _PEG_PAIR.get(male.shape)
    if male.kind is PartKind.GEAR and female.kind is PartKind.SHAFT:
        return PairType.GEAR_ON_SHAFT
    if male.kind is PartKind.GEAR and female.kind is PartKind.GEAR and female.shape is Shape.HUB_GEAR:
        return PairType.GEAR_ON_GEAR
    return None


def pair_id(male: str, female: str) -> str:
    """The id stage D gives a selected pair."""
    return f"{male}-{female}"


def candidate_pairs(observation: Observation, state: State | None = None) -> dict[str, list[str]]:
    """Male id -> compatible female ids from the perceived ``fits`` tokens, in geometric order of the female."""
    s0 = perceived_state(observation) if state is None else state
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    occupied = {t.args[1] for t in s0 if t.key == "inserted"}
    out: dict[str, list[str]] = {}
    for m in observation.instances:
        male = parts[m.id]
        if tok("movable", m.id) not in s0 or male.kind not in (PartKind.PEG, PartKind.GEAR):
            continue
        females = [
            f.id for f in observation.instances
            if f.id != m.id and f.id not in occupied and tok("fits", m.id, f.id) in s0
            and pair_type_of(male, parts[f.id]) is not None
        ]
        if females:
            out[m.id] = sorted(females, key=lambda f: geometric_key(parts[f]))
    return out


def geometric_key(part: Part) -> tuple[float, float, float, float, str]:
    """A sort key from what was seen (position, then size), not from ids or detection order; the id comes last
    only to make exact geometric ties deterministic."""
    return (part.pose.x_m, part.pose.y_m, part.pose.z_m, part.nominal_mm, part.id)


def opening_mm(male: Part, female: Part) -> float:
    """The width the male goes into: the hole, the gear's bore (onto a shaft) or the hub gear's stub."""
    if male.kind is PartKind.GEAR:
        inner = female.stub_mm if female.kind is PartKind.GEAR and female.stub_mm is not None else female.nominal_mm
        return male.nominal_mm - inner
    return female.nominal_mm - male.nominal_mm


def pair_cost(male: Part, female: Part) -> float:
    """Assignment cost of a candidate pair: size-fit residual (weighted) plus XY distance, both in mm."""
    residual = abs(opening_mm(male, female) - NOMINAL_CLEARANCE_MM)
    distance = 1000.0 * math.hypot(male.pose.x_m - female.pose.x_m, male.pose.y_m - female.pose.y_m)
    return FIT_WEIGHT_MM_PER_MM * residual + distance


def match_pairs(candidates: dict[str, list[str]], parts: dict[str, Part]) -> dict[str, str]:
    """A maximum matching male -> female of least total :func:`pair_cost` (``linear_sum_assignment``).

    Rows (males) and columns (females) are laid out in :func:`geometric_key` order, so the result does not
    depend on the order or the names of the instances. Deterministic.
    """
    males = sorted(candidates, key=lambda m: geometric_key(parts[m]))
    females = sorted({f for fs in candidates.values() for f in fs}, key=lambda f: geometric_key(parts[f]))
    if not males or not females:
        return {}
    col = {f: j for j, f in enumerate(females)}
    cost = np.full((len(males), len(females)), _INFEASIBLE)
    for i, m in enumerate(males):
        for f in candidates[m]:
            cost[i, col[f]] = pair_cost(parts[m], parts[f])
    rows, cols = linear_sum_assignment(cost)
    return {
        males[i]: females[j]
        for i, j in zip(rows.tolist(), cols.tolist(), strict=True)
        if cost[i, j] < _INFEASIBLE
    }


@dataclass(frozen=True)
class PairSelection:
    """The outcome of pair selection: what the instruction asked for and what its goals depend on."""

    intent: TaskIntent
    pairs: tuple[Pair, ...]
    """Every pair to plan, requested and added, in planning order."""
    added: tuple[Pair, ...]
    """The prerequisite pairs among ``pairs`` (same order): pairs of the matching that mount a selected pair's
    female that perception does not see fixed, recursively. The instruction did not ask for them."""
    unfixed: tuple[str, ...] = ()
    """Females of selected pairs that are not seen fixed and that no pair of the matching mounts (their pairs
    cannot be assembled as perceived; the dry-run check will say so)."""

    @property
    def requested(self) -> tuple[Pair, ...]:
        """The pairs the instruction asked for, in planning order."""
        added = {p.id for p in self.added}
        return tuple(p for p in self.pairs if p.id not in added)


def select_pairs_detailed(
    observation: Observation, instruction: str, *, mode: TaskMode | None = None
) -> PairSelection:
    """The pairs the instruction asks for and the prerequisite pairs they need (see the module docstring).

    Raises :class:`~pegboard.planning.decompose.instructions.InstructionError` for an instruction that cannot
    be understood and :class:`PairSelectionError` for one that selects no pair in this observation. Neither
    the selection nor the order depends on the order or the ids of the instances.
    """
    intent = parse_instruction(instruction, mode)
    s0 = perceived_state(observation)
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    matching = match_pairs(candidate_pairs(observation, s0), parts)
    every: list[Pair] = []
    for male in sorted(matching, key=lambda m: geometric_key(parts[m])):
        female = matching[male]
        ptype = pair_type_of(parts[male], parts[female])
        if ptype is None:  # pragma: no cover - candidate_pairs only keeps typed combinations
            continue
        every.append(Pair(id=pair_id(male, female), type=ptype, male=male, female=female))
    pairs = every
    if intent.pair_type is not None:
        pairs = [p for p in pairs if p.type is intent.pair_type]
    if intent.mode is TaskMode.ATTRIBUTE and pairs:
        size = {p.id: parts[p.male].nominal_mm for p in pairs}
        pick = min if intent.smallest else max
        pairs = [pick(pairs, key=lambda p: (size[p.id], geometric_key(parts[p.male])))]
    if not pairs:
        raise PairSelectionError(f"instruction {instruction!r} selects no assembly pair in {observation.scene_id}")
    added, unfixed = prerequisites(pairs, every, s0)
    blocked = {inst.id for inst in observation.instances if tok("clear", inst.id) not in s0}

    def order(p: Pair) -> tuple[bool, tuple[float, float, float, float, str]]:
        # Pairs whose parts perception saw blocked go last (the order does not constrain execution).
        return (p.male in blocked or p.female in blocked, geometric_key(parts[p.male]))

    return PairSelection(
        intent=intent,
        pairs=tuple(sorted([*pairs, *added], key=order)),
        added=tuple(sorted(added, key=order)),
        unfixed=tuple(sorted(unfixed, key=lambda f: geometric_key(parts[f]))),
    )


def select_pairs(observation: Observation, instruction: str, *, mode: TaskMode | None = None) -> list[Pair]:
    """Every pair to plan for the instruction, as :class:`~pegboard.model.Pair` (ids ``male-female``): the
    requested pairs and their prerequisite pairs (:func:`select_pairs_detailed` tells them apart).

    Pairs are ordered by the male's position (:func:`geometric_key`), with pairs whose parts perception saw
    occluded last (the order does not constrain execution; the global stage orders steps). Neither the
    selection nor the order depends on the order or the ids of the instances.
    """
    return list(select_pairs_detailed(observation, instruction, mode=mode).pairs)
