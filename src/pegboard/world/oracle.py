"""Oracle planner: minimal step sequences found by A* search over symbolic states.

Successors are every applicable grounding of the action table, so an oracle plan is executable by
construction. The heuristic (:func:`lower_bound`) counts actions that any plan must still take and is
admissible, so A* returns a minimal plan; tests confirm this against exhaustive breadth-first search on small
scenes. Ties in f are broken towards deeper nodes, then by a deterministic action order, so plans are
reproducible and the search stays near-linear on independent pairs (whose interleavings all tie).

Goals are equivalence classes (:mod:`pegboard.world.goals`): every state that meets the class meets one of
its concrete readings (which male goes into which female), so :func:`search` runs A* per reading, with
:func:`lower_bound` of that reading as heuristic, and keeps the shortest plan (branch and bound on the
readings' admissible bounds at the start).
"""

from __future__ import annotations

import heapq
import itertools
import logging
from collections import deque
from collections.abc import Iterator, Sequence
from dataclasses import dataclass

from pegboard.model import ActionName, GlobalPlan, GlobalStep, LocalPlan, Pair, PartKind, PlanSource, PlanStep, Scene
from pegboard.world.actions import (
    ACTION_TABLE,
    GroundAction,
    GroundingError,
    LiveState,
    Role,
    RoleSource,
    ground,
)
from pegboard.world.goals import GoalSpec, goal_spec, prerequisites
from pegboard.world.state import goal_token, initial_state, part_kinds
from pegboard.world.tokens import State

log = logging.getLogger(__name__)

DEFAULT_MAX_EXPANSIONS = 200_000
"""Search budget; bench100 scenes need a few hundred expansions each."""


READING_MAX_EXPANSIONS = 1_000
"""Search budget of each concrete reading after the first one searched: a reading that needs more is skipped
(logged), so the result is minimal over the readings that finished (bench100 never skips the first)."""

DEAD_END = 1 << 20
"""Heuristic value of a state from which no plan can reach the goals."""


class OracleError(RuntimeError):
    """The oracle found no plan (the scene is unsolvable) or ran out of its search budget."""


class SearchBudgetError(OracleError):
    """The search ran out of its expansion budget before it found a plan or proved there is none."""


@dataclass(frozen=True)
class _Move:
    step: PlanStep
    action: GroundAction


_GUARDED_ROLES: dict[ActionName, tuple[Role, ...]] = {
    name: tuple(dict.fromkeys(schema.role(tpl.roles[0]) for tpl in schema.add if tpl.key == "clear"))
    for name, schema in ACTION_TABLE.items()
}
"""Per action, the roles whose ``clear`` it adds: the guard on clear reads the coverers of the parts they bind."""


def _role_value(role: Role, step: PlanStep, support: str | None, held: str | None) -> object:
    """The part id ``role`` binds for ``step`` in a state with this support and held part (as ground does)."""
    if role.source is RoleSource.TARGET:
        return step.target
    if role.source is RoleSource.PARAM:
        return step.params.get(role.param or role.name)
    return support if role.source is RoleSource.SUPPORT else held


class _Grounder:
    """Enumerates applicable moves for one scene, caching plan steps and groundings.

    A grounding depends on the state only through the target's support, the held part and, for the guard on
    ``clear`` (:mod:`pegboard.world.actions`), the tokens that cover the parts it binds; so it is cached under
    (step, support, held, those covering tokens). Keying on support and held alone would reuse a grounding
    made while a second blocker still rested on the support (its ``clear`` suppressed) after that blocker was
    gone, and no plan would ever clear a part two others rest on. The cache keeps A* from rebuilding the same
    objects thousands of times.
    """

    def __init__(self, scene: Scene) -> None:
        self.kinds = part_kinds(scene)
        self.parts = sorted(p.id for p in scene.parts if p.kind is not PartKind.GRIPPER)
        self._steps: dict[tuple[str, str, str], PlanStep] = {}
        self._ground: dict[tuple[object, ...], GroundAction | None] = {}

    def _step(self, action: ActionName, target: str, param: str = "", value: str = "") -> tuple[str, str, str]:
        key = (action.value, target, value)
        if key not in self._steps:
            params: dict[str, str | float | int | bool | list[float]] = {param: value} if param else {}
            self._steps[key] = PlanStep(id="s", action=action, target=target, params=params)
        return key

    def _candidates(self, state: State, held: str | None) -> Iterator[tuple[str, str, str]]:
        for x in self.parts:
            kind = self.kinds[x]
            for action in (ActionName.LOCALIZE, ActionName.PICK, ActionName.ALIGN):
                target_role = next(r for r in ACTION_TABLE[action].roles if r.source is RoleSource.TARGET)
                if kind in target_role.kinds:
                    yield self._step(action, x)
        if held is not None:
            yield self._step(ActionName.RELEASE, held)
            for f in self.parts:
                yield self._step(ActionName.INSERT, held, "into", f)
        for t in sorted(t for t in state if t.key == "on"):
            yield self._step(ActionName.REMOVE, t.args[1], "blocker", t.args[0])

    def applicable(self, state: State) -> list[_Move]:
        """All steps whose roles ground and whose preconditions hold in ``state``, in a deterministic order."""
        # One indexed view per expansion: support, held part and coverers in O(1) instead of a scan per candidate.
        view = LiveState(state)
        held = view.held_part()
        moves: list[_Move] = []
        for key in self._candidates(state, held):
            step = self._steps[key]
            support = view.support_of(step.target)
            guarded = tuple(
                view.coverers(part)
                for role in _GUARDED_ROLES[step.action]
                if isinstance(part := _role_value(role, step, support, held), str)
            )
            cache_key = (key, support, held, guarded)
            if cache_key not in self._ground:
                try:
                    self._ground[cache_key] = ground(step, view, self.kinds)
                except GroundingError:
                    self._ground[cache_key] = None
            action = self._ground[cache_key]
            if action is None or action.unbound_required or not action.pre <= state:
                continue
            moves.append(_Move(step, action))
        return moves


def lower_bound(state: State, goals: Sequence[Pair]) -> int:
    """Admissible estimate of the steps still needed to make every goal token true.

    Counts, for unmet goals: one insert each; one pick per male not in the gripper; one localize per part that
    must be localized (a male to pick, a female to insert into, and again for a female that is itself an
    unmet male, since picking consumes its pose, and one for what a loose female is mounted on unless a
    fitting one is fixed and localized); one align per misaligned female; one action per blocker
    that no counted pick will move; one release if the gripper holds a part no unmet goal inserts, and a
    release, localize and pick again if it holds a goal male whose female needs the gripper first.

    Under the guarded ``clear`` every part resting on a part that must be clear has to move, and each such
    move is its own action, so counting one per blocker stays admissible with several blockers on one part.
    """
    # One pass over the state into id sets: membership tests on strings, no Token built per goal.
    inserted: set[tuple[str, str]] = set()
    occupied: set[str] = set()
    movable: set[str] = set()
    fixed: set[str] = set()
    localized: set[str] = set()
    misaligned: set[str] = set()
    resting_on: dict[str, list[str]] = {}
    holding: list[str] = []
    fits_into: dict[str, list[str]] = {}
    for t in state:
        key = t.key
        if key == "inserted":
            inserted.add((t.args[0], t.args[1]))
            occupied.add(t.args[1])
        elif key == "movable":
            movable.add(t.args[0])
        elif key == "fixed":
            fixed.add(t.args[0])
        elif key == "localized":
            localized.add(t.args[0])
        elif key == "misaligned":
            misaligned.add(t.args[0])
        elif key == "on":
            resting_on.setdefault(t.args[1], []).append(t.args[0])
        elif key == "holding":
            holding.append(t.args[0])
        elif key == "fits":
            fits_into.setdefault(t.args[0], []).append(t.args[1])
    unmet = [p for p in goals if (p.male, p.female) not in inserted]
    if not unmet:
        return 0
    # Dead ends: a goal male fixed somewhere else, or a goal female already taken by another part. No action
    # undoes an insert, so no plan can recover; pruning these keeps A* off long plateaus of hopeless states.
    for p in unmet:
        if p.male not in movable or p.female in occupied:
            return DEAD_END
    held = min(holding, default=None)  # as held_part(state)
    males = {p.male for p in unmet}
    # A female that is not fixed yet (a hub gear still loose) must itself be mounted by some insert first:
    # count it like a male (its pick, its localizes) plus that insert.
    implied = {p.female for p in unmet if p.female not in fixed} - males
    males |= implied
    females = {p.female for p in unmet}
    count = len(unmet) + len(implied) + sum(1 for m in males if m != held)  # inserts + picks
    need_clear: list[str] = []
    for part in sorted({p.male for p in unmet} | females):
        is_male = part in males
        is_female = part in females
        if is_male and part != held and part not in localized:
            count += 1
        if is_female and (part not in localized or is_male):
            count += 1
        if (is_male and part != held) or is_female:
            need_clear.append(part)
    count += sum(1 for p in unmet if p.female in misaligned)
    # An implied female is mounted on some female f' that fits it and must be localized at that insert. f' is
    # not taken already (inserts are permanent), no goal female (that goal would be lost) and no goal male
    # (its own insert consumes its pose), so unless some such f' is fixed and localized already, that
    # localize is one more action nothing above counts; with no such f' at all the goal is out of reach.
    for part in implied:
        mounts = [f for f in fits_into.get(part, ()) if f not in occupied and f not in females]
        if not mounts:
            return DEAD_END
        if not any(f in fixed and f in localized for f in mounts):
            count += 1
    seen = set(need_clear)
    queue = deque(need_clear)
    while queue:
        lower = queue.popleft()
        for upper in resting_on.get(lower, []):
            if upper not in males:
                count += 1
            if upper not in seen:
                seen.add(upper)
                queue.append(upper)
    if held is not None and held not in males:
        count += 1
    elif held is not None and held not in implied:
        # A held goal male whose female still needs the gripper before the insert (a loose female to mount,
        # or a blocker on it to move: both pick or remove, which need gripper_free) must be released first,
        # and then localized again (release consumes its pose) and picked again: three actions nothing
        # above counts, since a held male is counted with neither a pick nor a localize.
        female = next(p.female for p in unmet if p.male == held)
        if female not in fixed or resting_on.get(female):
            count += 3
    return count


def class_lower_bound(state: State, spec: GoalSpec) -> int:
    """Admissible estimate for a goal class: the least :func:`lower_bound` over its concrete readings (every
    state that meets the class meets one of them)."""
    return 0 if spec.met(state) else min(lower_bound(state, reading) for reading in spec.bindings())


def search(
    scene: Scene,
    goals: Sequence[Pair],
    *,
    start: State | None = None,
    max_expansions: int = DEFAULT_MAX_EXPANSIONS,
) -> list[PlanStep]:
    """A shortest plan from ``start`` (default: the scene's true initial state) that meets the goal class.

    Goals are equivalence classes (:mod:`pegboard.world.goals`): the plan may assemble an interchangeable twin
    of a goal's part. Each concrete reading of the class is searched by A* (:func:`search_exact`) in order of
    their admissible bounds at the start (the exact reading, the goals as named, first among equal bounds);
    the first reading that has a plan gets the whole budget, and every later one looks only for a strictly
    shorter plan, so a reading whose bound is not below the best plan found so far is skipped (branch and
    bound). The result is minimal over every reading searched (see :data:`READING_MAX_EXPANSIONS`). Among
    equally short plans the exact reading wins.
    """
    state0 = initial_state(scene) if start is None else start
    spec = goal_spec(scene, goals)
    readings = spec.bindings()
    bounds = [lower_bound(state0, reading) for reading in readings]
    # Lowest bound first: a twin reading can be cheaper than the exact one (a twin that needs no remove), and
    # searching it first makes the readings above it skip at once instead of each exhausting its budget while
    # proving it cannot beat the exact plan.
    order = sorted(range(len(readings)), key=lambda k: (bounds[k], k))
    best: list[PlanStep] | None = None
    last_error: OracleError | None = None
    for k in order:
        # The exact reading (k == 0) may also tie the best plan, and wins the tie.
        below = None if best is None else len(best) + (1 if k == 0 else 0)
        if bounds[k] >= DEAD_END or (below is not None and bounds[k] >= below):
            continue
        budget = max_expansions if best is None else min(max_expansions, READING_MAX_EXPANSIONS)
        try:
            # A* prunes every node whose admissible f reaches ``below``, so a reading without a shorter plan is
            # usually refuted in a few expansions.
            steps = search_exact(scene, readings[k], start=state0, max_expansions=budget, below=below)
        except SearchBudgetError as err:
            if best is not None:
                log.info("scene %s: skipped a goal reading after %d expansions", scene.id, budget)
            last_error = err
            continue
        except OracleError as err:
            last_error = err
            continue
        best = steps
    if best is None:
        goal_set = ", ".join(sorted(str(goal_token(p)) for p in goals))
        raise last_error or OracleError(f"scene {scene.id}: no plan reaches the class of {goal_set}")
    return best


def search_exact(
    scene: Scene,
    goals: Sequence[Pair],
    *,
    start: State | None = None,
    max_expansions: int = DEFAULT_MAX_EXPANSIONS,
    below: int | None = None,
) -> list[PlanStep]:
    """A* from ``start`` to a state where every goal token holds *exactly as named* (one concrete reading).

    Among equally short plans it prefers ones that finish a pair before starting the next (a step that
    continues the previous step's pair wins ties), which is both more readable and kinder to execution.
    With ``below``, only plans shorter than ``below`` are sought (nodes whose admissible f reaches it are
    pruned); :class:`OracleError` says there is none, :class:`SearchBudgetError` that the budget ran out.
    """
    state0 = initial_state(scene) if start is None else start
    grounder = _Grounder(scene)
    goal_set = frozenset(goal_token(p) for p in goals)
    pair_of_part = {pid: p.id for p in goals for pid in (p.male, p.female)}

    def pair_of(step: PlanStep) -> str | None:
        ids = [step.target, *(v for v in step.params.values() if isinstance(v, str))]
        return next((pair_of_part[i] for i in ids if i in pair_of_part), None)

    limit = DEAD_END if below is None else below
    counter = itertools.count()
    h0 = lower_bound(state0, goals)
    frontier: list[tuple[int, int, int, int, State]] = [(h0, 0, 0, next(counter), state0)] if h0 < limit else []
    parent: dict[State, tuple[State, PlanStep] | None] = {state0: None}
    focus: dict[State, str | None] = {state0: None}
    best_g: dict[State, int] = {state0: 0}
    expansions = 0
    while frontier:
        _, neg_g, _, _, state = heapq.heappop(frontier)
        g = -neg_g
        if g > best_g[state]:
            continue
        if goal_set <= state:
            return _reconstruct(parent, state)
        expansions += 1
        if expansions > max_expansions:
            raise SearchBudgetError(f"scene {scene.id}: oracle search exceeded {max_expansions} expansions")
        for move in grounder.applicable(state):
            nxt = move.action.apply(state)
            if g + 1 < best_g.get(nxt, 1 << 30):
                h = lower_bound(nxt, goals)
                if h >= DEAD_END or g + 1 + h >= limit:
                    continue
                step_pair = pair_of(move.step)
                switch = int(focus[state] is not None and step_pair is not None and step_pair != focus[state])
                best_g[nxt] = g + 1
                parent[nxt] = (state, move.step)
                focus[nxt] = step_pair or focus[state]
                heapq.heappush(frontier, (g + 1 + h, -(g + 1), switch, next(counter), nxt))
    shorter = "" if below is None else f" in fewer than {below} steps"
    raise OracleError(f"scene {scene.id}: no plan reaches {', '.join(sorted(map(str, goal_set)))}{shorter}")


def _reconstruct(parent: dict[State, tuple[State, PlanStep] | None], state: State) -> list[PlanStep]:
    steps: list[PlanStep] = []
    link = parent[state]
    while link is not None:
        prev, step = link
        steps.append(step)
        link = parent[prev]
    steps.reverse()
    return [s.model_copy(update={"id": f"v{i + 1}"}) for i, s in enumerate(steps)]


def exhaustive_min_length(scene: Scene, goals: Sequence[Pair], *, max_depth: int = 14) -> int | None:
    """Length of a shortest plan by plain breadth-first search (no heuristic); for verifying minimality."""
    state0 = initial_state(scene)
    grounder = _Grounder(scene)
    spec = goal_spec(scene, goals)
    frontier = {state0}
    seen = {state0}
    for depth in range(max_depth + 1):
        if any(spec.met(s) for s in frontier):
            return depth
        nxt_frontier: set[State] = set()
        for state in frontier:
            for move in grounder.applicable(state):
                nxt = move.action.apply(state)
                if nxt not in seen:
                    seen.add(nxt)
                    nxt_frontier.add(nxt)
        frontier = nxt_frontier
    return None


def prerequisite_pairs(scene: Scene, pair: Pair) -> list[Pair]:
    """Scene pairs that must be assembled before ``pair`` can be, deepest first: the pair that mounts its female
    when that female is not fixed at scene start, recursively (a gear goes onto a hub gear that must be mounted
    first), whether or not the task asked for them (:func:`pegboard.world.goals.prerequisites`)."""
    added, _ = prerequisites([pair], scene.pairs, initial_state(scene))
    return list(reversed(added))


def local_plan(scene: Scene, pair: Pair) -> LocalPlan:
    """The minimal local plan of one pair, for exactly its own parts (ground truth for Table III's prune metrics).

    Planned from the true initial state for this pair's goal alone, except that the pairs it structurally
    depends on (see :func:`prerequisite_pairs`) are first assembled by their own oracle plans: a local plan
    owns its pair's steps, and cross-pair ordering is the global stage's job.
    """
    start = initial_state(scene)
    prereqs = prerequisite_pairs(scene, pair)
    if prereqs:
        kinds = part_kinds(scene)
        for step in search_exact(scene, prereqs):
            start = ground(step, start, kinds).apply(start)
    # A local plan owns its own pair's parts: it assembles exactly them (no twin), so that local plans of
    # different pairs never compete for one part when the global stage merges them.
    steps = search_exact(scene, [pair], start=start)
    return LocalPlan(pair_id=pair.id, male=pair.male, female=pair.female, nodes=steps, source=PlanSource.ORACLE)


def _achieved(
    scene: Scene, goals: Sequence[Pair], steps: Sequence[PlanStep], start: State | None = None
) -> dict[str, tuple[str, str]]:
    """Goal pair id -> the (male, female) an oracle plan actually assembled for it (a twin may stand in)."""
    state = initial_state(scene) if start is None else start
    kinds = part_kinds(scene)
    for step in steps:
        state = ground(step, state, kinds).apply(state)
    return goal_spec(scene, goals).matching(state)


def _touches(step: PlanStep, pair: Pair) -> bool:
    ids = {step.target} | {v for v in step.params.values() if isinstance(v, str)}
    return bool(ids & {pair.male, pair.female})


def attribute_steps(steps: Sequence[PlanStep], goals: Sequence[Pair]) -> list[str]:
    """Assign each step of a global sequence to a pair: the pair of the next insert that involves the step's
    parts, else the pair of the next insert at all, else the last goal pair."""
    inserts = [
        (i, next((p for p in goals if p.male == s.target and p.female == s.params.get("into")), None))
        for i, s in enumerate(steps)
        if s.action is ActionName.INSERT
    ]
    owners: list[str] = []
    for i, step in enumerate(steps):
        later = [p for j, p in inserts if j >= i and p is not None]
        owner = next((p for p in later if _touches(step, p)), later[0] if later else None)
        owners.append(owner.id if owner else goals[-1].id)
    return owners


def global_plan(scene: Scene, *, planner: str = "oracle") -> GlobalPlan:
    """The minimal global sequence for the scene's task, with global ids ``pair::v<n>``."""
    goals = scene.goal_pairs
    steps = search(scene, goals)
    # Attribute steps to the pairs as assembled: where a twin stood in for a goal's part, follow the twin.
    achieved = _achieved(scene, goals, steps)
    concrete = [
        g.model_copy(update=dict(zip(("male", "female"), achieved[g.id], strict=True))) if g.id in achieved else g
        for g in goals
    ]
    owners = attribute_steps(steps, concrete)
    counters: dict[str, int] = {}
    out: list[GlobalStep] = []
    for step, owner in zip(steps, owners, strict=True):
        counters[owner] = counters.get(owner, 0) + 1
        node = step.model_copy(update={"id": f"v{counters[owner]}"})
        out.append(GlobalStep(gid=f"{owner}::{node.id}", pair_id=owner, step=node))
    return GlobalPlan(scene_id=scene.id, planner=planner, steps=out)
