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

The instruction then filters the matching: macro ("assemble everything") keeps all pairs; category
("square peg-in-hole") keeps pairs of that type; attribute ("smallest circle peg-in-hole") keeps the one
pair of that type whose male is smallest or largest by estimated size.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from pegboard.model import Observation, Pair, PairType, Part, PartKind, Shape, TaskMode
from pegboard.scenes.catalogue import CLEARANCE_MM, PAIR_PHRASE
from pegboard.world import State, perceived_part, perceived_state, tok

NOMINAL_CLEARANCE_MM = CLEARANCE_MM
"""The catalogue's clearance between a male and its female; a pair's size-fit residual is measured from it."""
FIT_WEIGHT_MM_PER_MM = 10.0
"""Cost (mm of XY distance) of one mm of size-fit residual: fit dominates, distance breaks near-ties."""
_INFEASIBLE = 1e9

SMALLEST_WORDS = ("smallest", "smaller", "small", "tiniest", "minimum")
LARGEST_WORDS = ("largest", "biggest", "larger", "bigger", "large", "big", "maximum")
_PEG_PAIR = {Shape.CIRCLE: PairType.CIRCLE_PEG_IN_HOLE, Shape.HEXAGON: PairType.HEXAGON_PEG_IN_HOLE,
             Shape.SQUARE: PairType.SQUARE_PEG_IN_HOLE}


class PairSelectionError(ValueError):
    """The instruction cannot be understood or selects nothing in this observation."""


@dataclass(frozen=True)
class TaskIntent:
    """What an instruction asks for: a mode, optionally a pair type and a size extreme."""

    mode: TaskMode
    pair_type: PairType | None = None
    smallest: bool | None = None


def parse_instruction(instruction: str, mode: TaskMode | None = None) -> TaskIntent:
    """Read the instruction's mode, pair type and size word; ``mode`` overrides the inferred mode."""
    text = " ".join(instruction.lower().replace("_", " ").split())
    pair_type = next((t for t, phrase in PAIR_PHRASE.items() if phrase in text), None)
    if pair_type is None:
        # Looser forms: "square pegs", "gears on shafts".
        loose = {PairType.GEAR_ON_GEAR: r"gear\w* on gear", PairType.GEAR_ON_SHAFT: r"gear\w* on shaft",
                 PairType.CIRCLE_PEG_IN_HOLE: r"circ\w* peg", PairType.HEXAGON_PEG_IN_HOLE: r"hex\w* peg",
                 PairType.SQUARE_PEG_IN_HOLE: r"square peg"}
        pair_type = next((t for t, pat in loose.items() if re.search(pat, text)), None)
    words = set(re.findall(r"[a-z]+", text))
    smallest: bool | None = None
    if words & set(SMALLEST_WORDS):
        smallest = True
    elif words & set(LARGEST_WORDS):
        smallest = False
    inferred = (
        TaskMode.ATTRIBUTE if smallest is not None and pair_type is not None
        else TaskMode.CATEGORY if pair_type is not None
        else TaskMode.MACRO
    )
    chosen = mode or inferred
    if chosen is not TaskMode.MACRO and pair_type is None:
        raise PairSelectionError(f"instruction {instruction!r}: names no pair type (e.g. 'square peg-in-hole')")
    if chosen is TaskMode.ATTRIBUTE and smallest is None:
        raise PairSelectionError(f"instruction {instruction!r}: attribute mode needs 'smallest' or 'largest'")
    return TaskIntent(chosen, pair_type if chosen is not TaskMode.MACRO else None, smallest)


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


def select_pairs(observation: Observation, instruction: str, *, mode: TaskMode | None = None) -> list[Pair]:
    """The assembly pairs the instruction asks for, as :class:`~pegboard.model.Pair` (ids ``male-female``).

    Pairs are ordered by the male's position (:func:`geometric_key`), with pairs whose parts perception saw
    occluded last (the order does not constrain execution; the global stage orders steps). Neither the
    selection nor the order depends on the order or the ids of the instances.
    """
    intent = parse_instruction(instruction, mode)
    s0 = perceived_state(observation)
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    matching = match_pairs(candidate_pairs(observation, s0), parts)
    pairs: list[Pair] = []
    for male in sorted(matching, key=lambda m: geometric_key(parts[m])):
        female = matching[male]
        ptype = pair_type_of(parts[male], parts[female])
        if ptype is None:  # pragma: no cover - candidate_pairs only keeps typed combinations
            continue
        pairs.append(Pair(id=pair_id(male, female), type=ptype, male=male, female=female))
    if intent.pair_type is not None:
        pairs = [p for p in pairs if p.type is intent.pair_type]
    if intent.mode is TaskMode.ATTRIBUTE and pairs:
        size = {p.id: parts[p.male].nominal_mm for p in pairs}
        pick = min if intent.smallest else max
        pairs = [pick(pairs, key=lambda p: (size[p.id], geometric_key(parts[p.male])))]
    if not pairs:
        raise PairSelectionError(f"instruction {instruction!r} selects no assembly pair in {observation.scene_id}")
    blocked = {inst.id for inst in observation.instances if tok("clear", inst.id) not in s0}
    pairs.sort(key=lambda p: (p.male in blocked or p.female in blocked, geometric_key(parts[p.male])))
    return pairs
