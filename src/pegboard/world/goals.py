"""Goals as equivalence classes: identical parts are interchangeable.

A task's goal pair ``(m, f)`` does not mean "this very male into this very female". It is met when *some*
male with ``m``'s catalogue id is inserted into *some* female with ``f``'s catalogue id, and the goal pairs are
met one-to-one: each assembled (male, female) combination meets at most one goal pair. Whether a set of
assembled combinations meets the goals is therefore a bipartite matching, computed here once
(:func:`assign_goals`) and used by the dry-run checker, the oracle planner (goal test and heuristic) and the
metrics, so that they agree.

One guard: an assembly that was already there when the scene started (a hub gear mounted on its shaft) only
meets a goal that names it exactly; it cannot stand in for a twin that the task asks to assemble.

A goal can depend on a pair the task does not name: a gear asked onto a hub gear that lies loose needs that hub
gear mounted first. :func:`prerequisite_closure` adds those pairs, so that metrics can tell a prerequisite a
planner rightly added from a pair nobody asked for.
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.optimize import linear_sum_assignment

from pegboard.model import Pair, Scene
from pegboard.world.state import initial_state
from pegboard.world.tokens import State, Token, tok

EXACT_COST = 0.0
"""Assignment cost of meeting a goal with exactly its own (male, female): preferred when possible."""
TWIN_COST = 1.0
"""Assignment cost of meeting a goal with an interchangeable twin (same catalogue ids)."""
MAX_GOAL_BINDINGS = 512
"""Most concrete readings of a goal class the oracle searches (bench100 has up to 192); beyond the limit its
plans still meet the class but may not be minimal."""
_INFEASIBLE = 1e6

Combination = tuple[str, str]
"""A (male id, female id) combination: an inserted token's arguments, or a planner's selected pair."""


def assign_goals(
    combos: Sequence[Combination],
    goals: Sequence[Pair],
    catalogue: Mapping[str, str],
    *,
    exact_only: frozenset[Combination] = frozenset(),
) -> dict[str, Combination]:
    """Goal pair id -> the combination that meets it, in a maximum one-to-one assignment.

    A combination meets a goal when it is the goal's own (male, female), or when its male and female have the
    goal's male's and female's catalogue ids and it is not in ``exact_only``. Among maximum assignments the one
    with the most exact matches is returned (deterministic: scipy's assignment on a fixed cost matrix).
    """
    combos = sorted(set(combos))
    if not combos or not goals:
        return {}
    cost = np.full((len(goals), len(combos)), _INFEASIBLE)
    for i, goal in enumerate(goals):
        want = (catalogue.get(goal.male), catalogue.get(goal.female))
        for j, (male, female) in enumerate(combos):
            if (male, female) == (goal.male, goal.female):
                cost[i, j] = EXACT_COST
            elif (male, female) not in exact_only and (catalogue.get(male), catalogue.get(female)) == want:
                cost[i, j] = TWIN_COST
    rows, cols = linear_sum_assignment(cost)
    pairs = zip(rows.tolist(), cols.tolist(), strict=True)
    return {goals[i].id: combos[j] for i, j in pairs if cost[i, j] < _INFEASIBLE}


def inserted_combinations(state: State) -> list[Combination]:
    """Every (male, female) that is inserted in ``state``."""
    return [(t.args[0], t.args[1]) for t in state if t.key == "inserted"]


@dataclass(frozen=True)
class GoalSpec:
    """The goal of a task on one scene, as an equivalence class (see the module docstring)."""

    goals: tuple[Pair, ...]
    catalogue: Mapping[str, str]
    """Part id -> catalogue id."""
    preassembled: frozenset[Combination]
    """Combinations already inserted when the scene starts: they meet only a goal that names them exactly."""

    def matching(self, state: State) -> dict[str, Combination]:
        """Goal pair id -> the inserted combination that meets it in ``state``."""
        return assign_goals(inserted_combinations(state), self.goals, self.catalogue, exact_only=self.preassembled)

    def met(self, state: State) -> bool:
        """Every goal pair is met in ``state``."""
        if all(Token("inserted", (g.male, g.female)) in state for g in self.goals):
            return True
        return len(self.matching(state)) == len(self.goals)

    def bindings(self, limit: int = MAX_GOAL_BINDINGS) -> list[tuple[Pair, ...]]:
        """Concrete readings of the goal: for each class of interchangeable goal pairs, which males go into
        which females (males distinct, females distinct), at most ``limit`` of them.

        Goal pairs of one class are interchangeable, so readings that differ only by which of them got which
        combination are listed once. The exact reading (the goals as named) comes first; the rest follow in a
        deterministic order (sorted part ids).
        """
        classes: dict[tuple[str | None, str | None], list[Pair]] = {}
        for goal in self.goals:
            classes.setdefault((self.catalogue.get(goal.male), self.catalogue.get(goal.female)), []).append(goal)
        per_class: list[list[tuple[Pair, ...]]] = []
        for (male_cat, female_cat), members in classes.items():
            males = sorted(p for p, c in self.catalogue.items() if c == male_cat)
            females = sorted(p for p, c in self.catalogue.items() if c == female_cat)
            exact = tuple(members)
            readings = [exact]
            seen = {frozenset((g.male, g.female) for g in exact)}
            for ms in itertools.combinations(males, len(members)):
                for fs in itertools.permutations(females, len(members)):
                    combo = list(zip(ms, fs, strict=True))
                    key = frozenset(combo)
                    exact_names = {(g.male, g.female) for g in members}
                    if key in seen or any(m == f or ((m, f) in self.preassembled and (m, f) not in exact_names)
                                          for m, f in combo):
                        continue
                    seen.add(key)
                    readings.append(tuple(g.model_copy(update={"male": m, "female": f})
                                          for g, (m, f) in zip(members, combo, strict=True)))
                    if len(readings) >= limit:
                        break
                if len(readings) >= limit:
                    break
            per_class.append(readings)
        out: list[tuple[Pair, ...]] = []
        for choice in itertools.product(*per_class):
            reading = tuple(p for part in choice for p in part)
            # Two classes may share a male (or female) catalogue id: a part still serves one goal only.
            males = [p.male for p in reading]
            females = [p.female for p in reading]
            if len(set(males)) == len(males) and len(set(females)) == len(females):
                out.append(reading)
                if len(out) >= limit:
                    break
        return out


def goal_spec(scene: Scene, goals: Sequence[Pair] | None = None) -> GoalSpec:
    """The goal class of ``goals`` (default: the task's selected pairs) on ``scene``."""
    chosen = tuple(scene.goal_pairs if goals is None else goals)
    catalogue = {p.id: p.catalogue_id for p in scene.parts}
    # The assemblies present at scene start are exactly the mounted parts (initial_state's inserted tokens),
    # read off the parts rather than by building the whole initial state (its fits facts are O(parts^2)).
    preassembled = frozenset((p.id, p.mounted_on) for p in scene.parts if p.mounted_on)
    return GoalSpec(chosen, catalogue, preassembled)


def prerequisites(
    chosen: Sequence[Pair], mounts: Sequence[Pair], state: State
) -> tuple[list[Pair], list[str]]:
    """The pairs of ``mounts`` needed first so that every female of ``chosen`` is fixed, and the females that no
    pair of ``mounts`` mounts.

    A pair whose female is not ``fixed`` in ``state`` (a hub gear loose on the table or in the gripper) can only
    be assembled once that female is mounted, so every pair of ``mounts`` whose male is that female is needed,
    and the same is asked of its own female, recursively. Pairs already in ``chosen`` are not repeated; the
    result is in the order found (``mounts`` order at each step). The truth side calls this with the scene's
    pairs and initial state (:func:`prerequisite_closure`), stage D with its perceived matching and state.
    """
    have = {p.id for p in chosen}
    added: list[Pair] = []
    unfixed: list[str] = []
    queue = list(chosen)
    while queue:
        pair = queue.pop(0)
        if tok("fixed", pair.female) in state:
            continue
        found = [m for m in mounts if m.male == pair.female]
        if not found and pair.female not in unfixed:
            unfixed.append(pair.female)
        for mount in found:
            if mount.id not in have:
                have.add(mount.id)
                added.append(mount)
                queue.append(mount)
    return added, unfixed


def prerequisite_closure(scene: Scene, goals: Sequence[Pair] | None = None) -> tuple[Pair, ...]:
    """``goals`` (default: the task's selected pairs) followed by the scene pairs they need first
    (:func:`prerequisites` on the scene's pairs and its true initial state): the pair that mounts a goal's
    female that is not fixed at scene start, recursively.

    Compare selections against the closure with :func:`assign_goals`, as classes: a twin of a prerequisite
    stands in for it as a twin stands in for a goal.
    """
    chosen = tuple(scene.goal_pairs if goals is None else goals)
    added, _ = prerequisites(chosen, scene.pairs, initial_state(scene))
    return (*chosen, *added)
