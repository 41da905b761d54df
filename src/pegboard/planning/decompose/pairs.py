"""Pair selection (Algorithm 1, SelectPairs): which male goes into which female, from what perception saw.

Candidates come from the perceived state's ``fits(m, f)`` tokens (shape family and size clearance from the
category prior and the RGB-D size estimate), restricted to movable males and to females nothing is mounted
on yet. A maximum matching assigns every male at most one female and vice versa. Geometrically identical
candidates (two L hexagon holes for two L hexagon pegs) cannot be told apart by geometry; physically either
assignment assembles, but the benchmark's goals name one, so ties prefer the female nearest to the male in
detection order (which, for instances that keep the scene's part order, reproduces the intended pairing).

The instruction then filters the matching: macro ("assemble everything") keeps all pairs; category
("square peg-in-hole") keeps pairs of that type; attribute ("smallest circle peg-in-hole") keeps the one
pair of that type whose male is smallest or largest by estimated size.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

from pegboard.model import Observation, Pair, PairType, Part, PartKind, Shape, TaskMode
from pegboard.scenes.catalogue import PAIR_PHRASE
from pegboard.world import State, perceived_part, perceived_state, tok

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
    """Male id -> compatible female ids from the perceived ``fits`` tokens, nearest in detection order first."""
    s0 = perceived_state(observation) if state is None else state
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    order = {inst.id: i for i, inst in enumerate(observation.instances)}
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
            out[m.id] = sorted(females, key=lambda f: _preference(order[m.id], order[f]))
    return out


def _preference(male_index: int, female_index: int) -> tuple[int, bool, int]:
    """Sort key of a candidate female: nearest in detection order, then the one listed after the male."""
    return (abs(female_index - male_index), female_index < male_index, female_index)


def match_pairs(candidates: dict[str, list[str]], order: list[str]) -> dict[str, str]:
    """A maximum bipartite matching male -> female that prefers close (male, female) pairs in detection order.

    First a greedy pass over all candidate edges, nearest first (see :func:`_preference`), then augmenting
    paths (Kuhn) for males still unmatched, so the matching is maximum. Deterministic.
    """
    owner: dict[str, str] = {}
    matched: set[str] = set()
    index = {m: i for i, m in enumerate(order)}
    edges = sorted(
        (_preference(index[m], index[f]), index[m], m, f) for m, fs in candidates.items() for f in fs
    )
    for _, _, male, female in edges:
        if male not in matched and female not in owner:
            owner[female] = male
            matched.add(male)

    def augment(male: str, seen: set[str]) -> bool:
        for female in candidates.get(male, []):
            if female in seen:
                continue
            seen.add(female)
            if female not in owner or augment(owner[female], seen):
                owner[female] = male
                return True
        return False

    for male in order:
        if male in candidates and male not in set(owner.values()):
            augment(male, set())
    return {m: f for f, m in owner.items()}


def select_pairs(observation: Observation, instruction: str, *, mode: TaskMode | None = None) -> list[Pair]:
    """The assembly pairs the instruction asks for, as :class:`~pegboard.model.Pair` (ids ``male-female``).

    Pairs are ordered by instance order of the male, with pairs whose parts perception saw occluded last (the
    order does not constrain execution; the global stage orders steps).
    """
    intent = parse_instruction(instruction, mode)
    s0 = perceived_state(observation)
    parts = {inst.id: perceived_part(inst) for inst in observation.instances}
    male_order = [inst.id for inst in observation.instances]
    matching = match_pairs(candidate_pairs(observation, s0), male_order)
    pairs: list[Pair] = []
    for male in male_order:
        if male not in matching:
            continue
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
        pairs = [pick(pairs, key=lambda p: (size[p.id], male_order.index(p.male)))]
    if not pairs:
        raise PairSelectionError(f"instruction {instruction!r} selects no assembly pair in {observation.scene_id}")
    blocked = {inst.id for inst in observation.instances if tok("clear", inst.id) not in s0}
    pairs.sort(key=lambda p: (p.male in blocked or p.female in blocked, male_order.index(p.male)))
    return pairs
