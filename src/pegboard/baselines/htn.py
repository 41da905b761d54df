"""Baseline C1: a SHOP-style, totally ordered HTN planner on GTPyhop, with expert-written methods.

``plan_htn(observation, instruction)`` gets the same Observation and instruction as C0. It plans over the state
perception believes (:func:`pegboard.world.perceived.perceived_state`) for the pairs
:func:`pegboard.planning.decompose.pairs.select_pairs` selects (requested plus prerequisite pairs, with their ids),
and returns one :class:`~pegboard.model.GlobalPlan` (planner ``"c1-htn"``, gids ``<pair_id>::<n>`` with ``n``
counting that pair's steps from 1), in perception's ids, to be scored like every other planner.

Actions
    One GTPyhop action per entry of :data:`~pegboard.world.actions.ACTION_TABLE`, generated from the table: it
    builds the plan step (:func:`~pegboard.world.actions.step_for`), grounds it against the current token state
    (:func:`~pegboard.world.actions.ground`, which binds the support and held-part roles and applies the guard
    on ``clear``), fails when :meth:`GroundAction.missing` is non-empty, and otherwise applies the ground
    STRIPS effects. No precondition or effect is restated here. Every action also carries the id of the pair
    whose decomposition produced it (an argument the semantics ignore), which is how each step gets its gid.

Methods (tasks and their methods, tried in this order; GTPyhop's DFS backtracks over every alternative). A pair
is carried as (pair id, male, female); the methods may change its male or female to an identical part.
    ``assemble_all(remaining)``:
        1. done when nothing remains;
        2. *swap for the held male*: the gripper holds the male of a remaining pair whose female is blocked, and
           another remaining pair has an identical female (same kind and shape, both males fit both) that is
           fixed and clear: exchange the two females, so that the held male goes in at once (no release, no
           re-pick) and the other male takes the blocked female;
        3. one alternative per position ``i``: assemble the ``i``-th *ready* pair of an expert preference order,
           then the rest. A pair is ready when its female is ``fixed`` (a loose hub gear waits until the pair
           that mounts it is assembled: gear-on-gear prerequisites come first by construction). Preference: the
           pair whose male (or an identical part) is in the gripper; then pairs whose male rests on a part of
           another remaining pair, or that an identical spare part resting on such a part can serve (picking it
           clears that part for free); then select_pairs' order.
        The alternatives are refused at once when a remaining pair is hopeless in the current state (method
        preconditions, expert knowledge, not the action semantics): the gripper state is unknown (neither
        ``gripper_free`` nor ``holding``), the male is neither movable nor held, something is inserted into the
        female already, the female is not fixed and no remaining pair mounts it, or a part to be cleared (the
        female, the male, or any blocker above them) is seen covered with no part seen resting on it. They are
        also refused when the same tokens with the same remaining pairs were refined before in this search
        (duplicate detection: that subtree was searched and failed), which cuts the k! pair orders of a hopeless
        scene to at most 2^k states.
    ``assemble_pair(p, m, f)``: done if ``inserted(m, f)``; else with the held part if it is identical to ``m``
        (a part of no selected pair, same kind and shape, seen fitting ``f``: identical parts are
        interchangeable, goals are classes); else with an identical spare part that rests on a part of a
        selected pair still to be used (it would have to be removed anyway); else with ``m``. Each is
        ``assemble_with``: free the gripper, clear the male, clear the female, grasp the male, localize the
        female, align it, insert.
    ``free_gripper``: nothing if the gripper is free; keep the male if it is the held part and the female needs
        no removal; else release the held part (a distractor, or the male itself when blockers must be removed
        first: remove needs a free gripper; the male is then localized and picked again).
    ``clear(x, keep)``: nothing if ``clear(x)``, ``x`` is held, or only ``keep`` (the pair's own male, which the
        pick moves away) rests on ``x``; else clear a blocker ``b`` resting on ``x`` (recursively: stacks of any
        height), ``remove(x, blocker=b)``, and clear ``x`` again (several blockers). A blocker that is itself a
        male of a later pair is moved away and localized again when its pair comes.
    ``grasp(m)``: nothing if held; else localize if needed, pick. ``localized(x)``: localize unless localized
        (insert and pick consume a pose, so a hub gear is localized again before a gear goes on it).
        ``aligned(f)``: nothing if aligned, ``align`` if misaligned (holes; it needs the male in hand, so it
        comes after the grasp).

What the methods cover: all three pair types (peg-in-hole of every shape, gear-on-shaft, gear-on-gear with its
hub-gear prerequisite), blockers stacked on the male or the female at any depth, a distractor, an identical part
or the male in the gripper at the start, misaligned holes, pairs already assembled, cross-pair stacking where
one pair's male (or an identical spare) rests on another pair's part, and a held male whose own female is
blocked while an identical one is free. On the dev suite with exact perception every plan is as short as the
oracle's (``benchmarks/bench_htn.py``).

What they miss (honestly):
    - Optimality in general. DFS returns the first decomposition that works and the preference order is a
      heuristic: nothing compares alternatives by length. Known cases where a plan is longer than needed:
      twins are only used in the three patterns above (no general re-assignment of males to females, e.g.
      when a blocker is identical to a *selected* male, or two blocked females could trade), several
      blockers on one part are removed in id order, a removed blocker that is a later pair's male is
      localized again, and ``release`` parks a part anywhere (its own semantics) rather than somewhere useful.
    - Orders the preference does not reach first are found only by backtracking, exponential in the number of
      pairs (duplicate detection makes it 2^k states rather than k!); a scene that needs more than the
      node/time budget fails with ``failure == "budget"``.
    - No repair of perception: a part seen occluded with no perceived blocker, a blocker that is fixed or
      covered by an inserted part, an alignment state that is neither aligned nor misaligned, or a female no
      selected pair mounts all make the scene fail (the methods do not invent a mount for a loose hub gear
      that select_pairs did not pair). Wrong perception that looks consistent (a hole seen aligned that is
      not, a pair selected with the wrong female) gives a plan the truth rejects; the planner cannot know.

Isolation from GTPyhop's process-global state (GTPyhop 2.0 keeps the current domain, the list of all domains,
the verbosity, the search strategy and a structured logger as module globals, and its search reads them):
    - Each call builds a fresh ``gtpyhop.Domain`` whose actions and methods close over that call's data (the
      budget counter, the pairs, the part kinds); nothing of one call is reachable from the next.
    - :func:`_isolated` saves GTPyhop's current domain, logger, verbosity and strategy, sets the strategy to
      ``iterative_dfs_backtracking`` (DFS with full backtracking on an explicit stack, so no recursion limit;
      GTPyhop's default is greedy, without backtracking) and the verbosity (0 by default), and afterwards puts
      every one of them back exactly (a previous current domain of None included) and removes this call's
      domain from GTPyhop's list of domains, which ``Domain()`` appends to. For the duration of the call it
      also replaces GTPyhop's process-wide logger, which keeps every debug entry of every search in memory and
      is never trimmed, by one that discards entries.
    - The search is the classic ``gtpyhop.find_plan``. ``PlannerSession`` is not used: it prints a line on
      stdout on every call (``set_verbose_level``), restores the previous domain only when there was one, its
      timeout is SIGALRM (main thread, whole seconds) and ``create_session`` registers SIGINT/SIGTERM handlers
      for the whole process. Our own node/time budget stops the search instead (an exception raised from a
      callback, caught here).
    - The HTN state is a subclass of ``gtpyhop.State`` whose ``copy`` shares the immutable token set instead of
      deep-copying it (and does not bump GTPyhop's global copy counter).
    - Because GTPyhop's search reads its module globals while it runs, calls are serialised by a lock:
      threads of one process take turns (processes, the benchmark's executor, are independent).
"""

from __future__ import annotations

import contextlib
import functools
import io
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from types import ModuleType
from typing import Any

from pegboard.model import ActionName, GlobalPlan, GlobalStep, Observation, Pair, PartKind, Shape
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.world.actions import ACTION_TABLE, GroundingError, LiveState, RoleSource, ground, step_for
from pegboard.world.perceived import perceived_part, perceived_state
from pegboard.world.tokens import State, tok

PLANNER_NAME = "c1-htn"
"""The ``planner`` field of every plan this baseline writes."""
DEFAULT_MAX_SECONDS = 30.0
"""Wall-clock budget of one search (s)."""
DEFAULT_MAX_NODES = 200_000
"""Search budget in nodes (action applications plus method refinements): a 100-pair scene solved without
backtracking needs about 20 000, so this bounds the time a hopeless scene spends backtracking."""
_CLOCK_CHECK_EVERY = 64
"""Nodes between two reads of the clock (reading it every node costs more than the nodes)."""
_STRATEGY = "iterative_dfs_backtracking"
"""GTPyhop's DFS with full backtracking on an explicit stack (its default strategy is greedy, without it)."""

# Failure codes of HtnResult.failure: what kind of thing made the search fail.
FAIL_BUDGET = "budget"
FAIL_GRIPPER_UNKNOWN = "gripper_unknown"
FAIL_MALE_NOT_MOVABLE = "male_not_movable"
FAIL_FEMALE_OCCUPIED = "female_occupied"
FAIL_FEMALE_UNFIXED = "female_unfixed"
FAIL_UNCLEARABLE = "unclearable"
FAIL_ALIGNMENT_UNKNOWN = "alignment_unknown"
FAIL_ACTION = "action_failed"
FAIL_NO_PLAN = "no_plan"

_LOCK = threading.Lock()
"""Serialises searches: GTPyhop reads its module globals (current domain, strategy) while it searches."""


class HtnUnavailableError(RuntimeError):
    """GTPyhop is not installed."""


@dataclass(frozen=True)
class HtnResult:
    """The outcome of one C1 planning call."""

    success: bool
    plan: GlobalPlan | None
    """The plan (perception's ids) when the search succeeded, else None."""
    pairs: tuple[Pair, ...]
    """The pairs planned for, as select_pairs gave them."""
    seconds: float
    """Wall time of the whole call: perceived state, pair selection, domain construction and search."""
    nodes: int
    """Search nodes used (action applications plus method refinements)."""
    failure: str | None = None
    """A failure code (``FAIL_*``) when the search failed."""
    reason: str | None = None
    """Why the search failed, naming the pair and the part, for the deepest dead end it met."""


@functools.cache
def _gtpyhop() -> ModuleType:
    """Import GTPyhop once, without its import-time banner on stdout."""
    try:
        with contextlib.redirect_stdout(io.StringIO()):
            import gtpyhop  # type: ignore[import-untyped,import-not-found,unused-ignore]
            import gtpyhop.main  # type: ignore[import-untyped,import-not-found,unused-ignore]  # noqa: F401
    except ImportError as err:  # pragma: no cover - depends on the environment
        raise HtnUnavailableError("baseline C1 needs GTPyhop: pip install 'gtpyhop-core>=2.0.2'") from err
    return gtpyhop


class _DiscardLogger:
    """Stands in for GTPyhop's process-wide structured logger during a search: keeps nothing."""

    def debug(self, *args: object, **kwargs: object) -> None:
        """Discard."""

    info = warning = error = debug


@contextlib.contextmanager
def _isolated(gtp: ModuleType, verbose: int) -> Iterator[list[Any]]:
    """Save GTPyhop's globals, set the search strategy and verbosity, yield a list to put this call's domains
    in, then restore every global exactly (see the module docstring)."""
    main = gtp.main
    saved = (main.current_domain, main._global_logger, main.verbose, main._current_seek_plan)
    created: list[Any] = []
    main._global_logger = _DiscardLogger()
    # Assigned, not set_verbose_level(): that prints a line on stdout on every call.
    main.verbose = verbose
    gtp.set_recursive_planning(_STRATEGY)
    try:
        yield created
    finally:
        main.current_domain, main._global_logger, main.verbose, main._current_seek_plan = saved
        main._domains[:] = [d for d in main._domains if not any(d is c for c in created)]


class _BudgetExhausted(Exception):
    """Raised from inside a callback to stop the search when the node or time budget is spent."""


_Goal = tuple[str, str, str]
"""A pair to assemble as the methods carry it: (pair id, male, female). The male or the female can differ from
select_pairs' when the methods use an identical part instead (see ``swap_for_held``)."""


class _World:
    """The immutable token state inside the HTN state, with the indexes the methods read (built on demand)."""

    __slots__ = ("tokens", "steps", "_view", "ranked", "fresh", "spare_blockers")

    def __init__(self, tokens: State, steps: int) -> None:
        self.tokens = tokens
        self.steps = steps
        """Actions applied so far (the depth of this state in the plan, for reporting the deepest dead end)."""
        self._view: LiveState | None = None
        self.ranked: dict[tuple[_Goal, ...], tuple[_Goal, ...]] = {}
        """Memo of :meth:`_Search.ranked` for this state (every alternative of one refinement asks it)."""
        self.fresh: dict[tuple[_Goal, ...], bool] = {}
        """Memo of :meth:`_Search.fresh` for this state."""
        self.spare_blockers: tuple[str, ...] | None = None
        """Memo of :meth:`_Search.spare_blockers` for this state."""

    @property
    def view(self) -> LiveState:
        """An indexed view for O(1) held-part, support and coverer lookups (built once per state)."""
        if self._view is None:
            self._view = LiveState(self.tokens)
        return self._view

    def has(self, key: str, *args: str) -> bool:
        """Whether ``key(args)`` is true."""
        return tok(key, *args) in self.tokens

    def held(self) -> str | None:
        """The part in the gripper, if any."""
        return self.view.held_part()

    def blockers(self, part: str) -> list[str]:
        """Parts resting on ``part`` (``on(b, part)``), sorted."""
        return sorted(t.args[0] for t in self.view.coverers(part) if t.key == "on")

    def inserted_into(self, part: str) -> list[str]:
        """Parts inserted into ``part``, sorted."""
        return sorted(t.args[0] for t in self.view.coverers(part) if t.key == "inserted")

    def __eq__(self, other: object) -> bool:
        # GTPyhop compares states to tell an action that changed nothing (not recorded in the plan).
        return isinstance(other, _World) and self.tokens == other.tokens

    def __hash__(self) -> int:
        return hash(self.tokens)

    def __deepcopy__(self, memo: dict[int, object]) -> _World:
        return self  # immutable: sharing is safe, and copying a large token set per node is what we avoid


@dataclass
class _Search:
    """The per-call search context every action and method closes over (never shared between calls)."""

    pairs: dict[str, Pair]
    order: tuple[str, ...]
    kinds: dict[str, PartKind]
    shapes: dict[str, Shape]
    deadline: float
    max_nodes: int
    nodes: int = 0
    dead_end: tuple[int, str, str] | None = None
    pair_parts: frozenset[str] = frozenset()
    """Every male and female of the selected pairs (filled in from ``pairs``)."""
    males: frozenset[str] = frozenset()
    """The males of the selected pairs (filled in from ``pairs``)."""
    rank_of: dict[str, int] = field(default_factory=dict)
    """Pair id -> its position in select_pairs' order (filled in from ``order``)."""
    explored: set[tuple[State, frozenset[_Goal]]] = field(default_factory=set)
    """(tokens, remaining pairs) of every ``assemble_all`` refinement made so far (see :meth:`fresh`)."""

    def __post_init__(self) -> None:
        self.pair_parts = frozenset(part for p in self.pairs.values() for part in (p.male, p.female))
        self.males = frozenset(p.male for p in self.pairs.values())
        self.rank_of = {pid: i for i, pid in enumerate(self.order)}

    def tick(self) -> None:
        """Count one node; stop the search when a budget is spent."""
        self.nodes += 1
        if self.nodes > self.max_nodes or (
            self.nodes % _CLOCK_CHECK_EVERY == 0 and time.monotonic() > self.deadline
        ):
            raise _BudgetExhausted

    def fail(self, world: _World, code: str, message: str) -> None:
        """Record a dead end; the deepest one (most actions applied) is the reason reported."""
        if self.dead_end is None or world.steps > self.dead_end[0]:
            self.dead_end = (world.steps, code, message)

    def same_part_type(self, a: str, b: str) -> bool:
        """Whether perception sees ``a`` and ``b`` as the same kind and shape of part."""
        return self.kinds.get(a) is self.kinds.get(b) and self.shapes.get(a) is self.shapes.get(b)

    def twin(self, world: _World, part: str | None, male: str, female: str) -> bool:
        """Whether ``part`` can stand in for ``male``: a part of no selected pair, of the male's kind and shape,
        that perception sees fitting the female. Identical parts are interchangeable (goals are classes,
        :mod:`pegboard.world.goals`), and a fit within the perceived clearance window means the same catalogue
        size, since catalogue sizes differ by more than the window."""
        return (
            part is not None
            and part != male
            and part not in self.pair_parts
            and self.same_part_type(part, male)
            and world.has("fits", part, female)
        )

    def spare_blockers(self, world: _World) -> tuple[str, ...]:
        """Movable parts of no selected pair resting on a selected pair's part that is still to be used (a
        female nothing is inserted into, a male not mounted yet), sorted; memoised per state."""
        if world.spare_blockers is None:
            spare = {
                b
                for part in self.pair_parts
                if not world.inserted_into(part) and (part not in self.males or world.has("movable", part))
                for b in world.blockers(part)
                if b not in self.pair_parts and world.has("movable", b)
            }
            world.spare_blockers = tuple(sorted(spare))
        return world.spare_blockers

    def blocking_twin(self, world: _World, male: str, female: str) -> str | None:
        """A :meth:`spare_blockers` part that is a :meth:`twin` of ``male``: assembling with it also clears the
        part it rests on (a remove saved). The smallest id if several; None when the male itself is in the
        gripper (keeping it saves more)."""
        if world.held() == male:
            return None
        return next((b for b in self.spare_blockers(world) if self.twin(world, b, male, female)), None)

    def fresh(self, world: _World, remaining: tuple[_Goal, ...]) -> bool:
        """False when the same tokens with the same remaining pairs were refined before in this search.

        The subtree below is then the one already searched (the methods read nothing else), and it failed, or
        the search would have ended; refusing it again is duplicate detection. Different orders of
        independent pairs reach the same state, so this turns the k! orders of a hopeless scene into at most
        2^k subsets. Memoised per state, since every alternative of one refinement asks.
        """
        if remaining not in world.fresh:
            key = (world.tokens, frozenset(remaining))
            world.fresh[remaining] = key not in self.explored
            self.explored.add(key)
        return world.fresh[remaining]

    def ranked(self, world: _World, remaining: tuple[_Goal, ...]) -> tuple[_Goal, ...]:
        """The ready remaining pairs in expert preference order; () when one of them is hopeless or this
        refinement was explored before (:meth:`fresh`)."""
        if remaining not in world.ranked:
            world.ranked[remaining] = self._rank(world, remaining) if self.fresh(world, remaining) else ()
        return world.ranked[remaining]

    def _rank(self, world: _World, remaining: tuple[_Goal, ...]) -> tuple[_Goal, ...]:
        held = world.held()
        if held is None and not world.has("gripper_free"):
            self.fail(world, FAIL_GRIPPER_UNKNOWN, "perception sees the gripper neither free nor holding a part")
            return ()
        males = {m for _, m, _ in remaining}
        parts_of_others = {part for _, m, f in remaining for part in (m, f)}
        ready: list[tuple[int, int, _Goal]] = []
        for goal in remaining:
            pid, m, f = goal
            if world.has("inserted", m, f):
                ready.append((0, self.rank_of[pid], goal))
                continue
            if not world.has("movable", m) and held != m:
                self.fail(world, FAIL_MALE_NOT_MOVABLE, f"{pid}: male {m} is neither movable nor in the gripper")
                return ()
            occupant = world.inserted_into(f)
            if occupant:
                self.fail(world, FAIL_FEMALE_OCCUPIED, f"{pid}: {occupant[0]} is already inserted into {f}")
                return ()
            stuck = self.stuck(world, f, keep=m)
            if stuck is None and held != m and not (self.twin(world, held, m, f) or self.blocking_twin(world, m, f)):
                stuck = self.stuck(world, m, keep="")
            if stuck is not None:
                # Seen covered with no part seen on it: no remove can clear it, in any order of the pairs.
                self.fail(world, FAIL_UNCLEARABLE, f"{pid}: {stuck} is not clear and perception sees no part "
                          "resting on it")
                return ()
            if not world.has("fixed", f):
                if f not in males:
                    self.fail(world, FAIL_FEMALE_UNFIXED, f"{pid}: female {f} is not fixed and no pair mounts it")
                    return ()
                continue  # its prerequisite pair comes first
            support = world.view.support_of(m)
            if held == m or self.twin(world, held, m, f):
                preference = 0
            elif (support is not None and support in parts_of_others - {m, f}) or self.blocking_twin(world, m, f):
                preference = 1
            else:
                preference = 2
            ready.append((preference, self.rank_of[pid], goal))
        if remaining and not ready:
            self.fail(world, FAIL_FEMALE_UNFIXED, f"no pair is ready: the females of "
                      f"{', '.join(g[0] for g in remaining)} wait for one another")
        return tuple(goal for _, _, goal in sorted(ready))

    def stuck(self, world: _World, part: str, *, keep: str) -> str | None:
        """A part that must be cleared to clear ``part`` (itself, or a blocker above it, ``keep`` aside) but is
        seen covered with no part seen resting on it, so no remove can ever clear it; None when there is none."""
        todo = [part]
        seen: set[str] = set()
        while todo:
            x = todo.pop()
            if x in seen or x == world.held():
                continue
            seen.add(x)
            above = [b for b in world.blockers(x) if b != keep]
            if not world.has("clear", x) and not above and not (keep and world.has("on", keep, x)):
                return x
            todo.extend(above)
        return None

    def swap_for_held(self, world: _World, remaining: tuple[_Goal, ...]) -> tuple[_Goal, ...] | None:
        """``remaining`` with two females exchanged, when the gripper holds a male whose female is blocked and
        another remaining pair has an identical female that is free: the held male goes there at once (no
        release, no re-pick) and the other pair's male takes the blocked female. None when no such pair."""
        held = world.held()
        mine = next((g for g in remaining if g[1] == held), None)
        if held is None or mine is None or not world.blockers(mine[2]):
            return None
        pid, _, f = mine
        for other in remaining:
            qid, m2, f2 = other
            if (
                other is not mine
                and self.same_part_type(f, f2)
                and world.has("fits", held, f2)
                and world.has("fits", m2, f)
                and world.has("fixed", f2)
                and world.has("clear", f2)
                and not world.has("inserted", m2, f2)
            ):
                swap = {pid: (pid, held, f2), qid: (qid, m2, f)}
                return tuple(swap.get(g[0], g) for g in remaining)
        return None


def _counted(search: _Search, fn: Callable[..., Any]) -> Callable[..., Any]:
    """Wrap a callback so that every call counts one search node against the budget."""

    @functools.wraps(fn)
    def wrapper(state: Any, *args: Any) -> Any:
        search.tick()
        return fn(state, *args)

    return wrapper


def _make_action(search: _Search, name: ActionName) -> Callable[..., Any]:
    """The GTPyhop action for ``name``: ground the table's schema on the current tokens and apply it."""
    params = [r.param or r.name for r in ACTION_TABLE[name].roles if r.source is RoleSource.PARAM]

    def action(state: Any, pair_id: str, target: str, *values: str) -> Any:
        world: _World = state.w
        step = step_for(name, target, "s", **dict(zip(params, values, strict=True)))
        try:
            grounded = ground(step, world.view, search.kinds)
        except GroundingError as err:
            search.fail(world, FAIL_ACTION, f"{pair_id}: {err}")
            return False
        missing = grounded.missing(world.view)
        if missing:
            search.fail(world, FAIL_ACTION, f"{pair_id}: {step.describe()} needs {', '.join(missing)}")
            return False
        state.w = _World(grounded.apply(world.tokens), world.steps + 1)
        return state

    action.__name__ = name.value
    return _counted(search, action)


def _methods(search: _Search) -> dict[str, list[Callable[..., Any]]]:
    """Task name -> its methods in the order GTPyhop tries them (see the module docstring)."""
    def all_done(state: Any, remaining: tuple[_Goal, ...]) -> list[Any] | bool:
        return [] if not remaining else False

    def swap_for_held(state: Any, remaining: tuple[_Goal, ...]) -> list[Any] | bool:
        if not search.fresh(state.w, remaining):
            return False
        swapped = search.swap_for_held(state.w, remaining)
        return [("assemble_all", swapped)] if swapped is not None else False

    def next_pair(i: int) -> Callable[..., Any]:
        def method(state: Any, remaining: tuple[_Goal, ...]) -> list[Any] | bool:
            ranked = search.ranked(state.w, remaining)
            if i >= len(ranked):
                return False
            goal = ranked[i]
            return [("assemble_pair", *goal), ("assemble_all", tuple(g for g in remaining if g != goal))]

        method.__name__ = f"m_next_{i}"
        return method

    def pair_done(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        return [] if state.w.has("inserted", m, f) else False

    def pair_with_held_twin(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        held = state.w.held()
        return [("assemble_with", pid, held, f)] if search.twin(state.w, held, m, f) else False

    def pair_with_blocking_twin(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        twin = search.blocking_twin(state.w, m, f)
        return [("assemble_with", pid, twin, f)] if twin is not None else False

    def pair_standard(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        return [("assemble_with", pid, m, f)]

    def assemble_with(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        return [
            ("free_gripper", pid, m, f),
            ("clear", pid, m, ""),
            ("clear", pid, f, m),
            ("grasp", pid, m),
            ("localized", pid, f),
            ("aligned", pid, f),
            ("insert", pid, m, f),
        ]

    def gripper_free(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        return [] if state.w.has("gripper_free") else False

    def keep_male(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        world: _World = state.w
        return [] if world.held() == m and not world.blockers(f) else False

    def release_held(state: Any, pid: str, m: str, f: str) -> list[Any] | bool:
        held = state.w.held()
        return [("release", pid, held)] if held is not None else False

    def clear_done(state: Any, pid: str, x: str, keep: str) -> list[Any] | bool:
        world: _World = state.w
        if world.has("clear", x) or world.held() == x:
            return []
        coverers = world.view.coverers(x)
        return [] if coverers and all(t.key == "on" and t.args[0] == keep for t in coverers) else False

    def clear_remove(state: Any, pid: str, x: str, keep: str) -> list[Any] | bool:
        world: _World = state.w
        blockers = [b for b in world.blockers(x) if b != keep]
        if not blockers:
            inside = world.inserted_into(x)
            why = f"{inside[0]} is inserted into it" if inside else "perception sees no part resting on it"
            search.fail(world, FAIL_UNCLEARABLE, f"{pid}: {x} is not clear and {why}")
            return False
        b = blockers[0]
        return [("clear", pid, b, ""), ("remove", pid, x, b), ("clear", pid, x, keep)]

    def grasp_held(state: Any, pid: str, m: str) -> list[Any] | bool:
        return [] if state.w.held() == m else False

    def grasp_pick(state: Any, pid: str, m: str) -> list[Any] | bool:
        return [("localized", pid, m), ("pick", pid, m)]

    def localized_done(state: Any, pid: str, x: str) -> list[Any] | bool:
        return [] if state.w.has("localized", x) else False

    def localize(state: Any, pid: str, x: str) -> list[Any] | bool:
        return [("localize", pid, x)]

    def aligned_done(state: Any, pid: str, f: str) -> list[Any] | bool:
        return [] if state.w.has("aligned", f) else False

    def align(state: Any, pid: str, f: str) -> list[Any] | bool:
        if state.w.has("misaligned", f):
            return [("align", pid, f)]
        search.fail(state.w, FAIL_ALIGNMENT_UNKNOWN, f"{pid}: perception sees {f} neither aligned nor misaligned")
        return False

    return {
        "assemble_all": [all_done, swap_for_held, *(next_pair(i) for i in range(len(search.pairs)))],
        "assemble_pair": [pair_done, pair_with_held_twin, pair_with_blocking_twin, pair_standard],
        "assemble_with": [assemble_with],
        "free_gripper": [gripper_free, keep_male, release_held],
        "clear": [clear_done, clear_remove],
        "grasp": [grasp_held, grasp_pick],
        "localized": [localized_done, localize],
        "aligned": [aligned_done, align],
    }


def _global_plan(scene_id: str, actions: Sequence[tuple[Any, ...]]) -> GlobalPlan:
    """GTPyhop's plan (tuples ``(action, pair_id, target, *role params)``) as a GlobalPlan with gids
    ``<pair_id>::<n>``."""
    counters: dict[str, int] = {}
    steps: list[GlobalStep] = []
    for name, pair_id, target, *values in actions:
        action = ActionName(name)
        params = [r.param or r.name for r in ACTION_TABLE[action].roles if r.source is RoleSource.PARAM]
        counters[pair_id] = counters.get(pair_id, 0) + 1
        n = counters[pair_id]
        step = step_for(action, target, str(n), **dict(zip(params, values, strict=True)))
        steps.append(GlobalStep(gid=f"{pair_id}::{n}", pair_id=pair_id, step=step))
    return GlobalPlan(scene_id=scene_id, planner=PLANNER_NAME, steps=steps)


def plan_htn(
    observation: Observation,
    instruction: str,
    *,
    max_seconds: float = DEFAULT_MAX_SECONDS,
    max_nodes: int = DEFAULT_MAX_NODES,
    verbose: int = 0,
) -> HtnResult:
    """Plan the instruction on the observation with the C1 HTN (see the module docstring).

    ``max_seconds`` and ``max_nodes`` bound the search; a search that spends either fails with
    ``failure == "budget"``. ``verbose`` is GTPyhop's own verbosity (it prints to stdout; for debugging only).

    Raises :class:`~pegboard.planning.decompose.instructions.PairSelectionError` (a ValueError) when the
    instruction cannot be understood or selects no pair in the observation, ``ValueError`` for a non-positive
    budget, :class:`HtnUnavailableError` when GTPyhop is not installed.
    """
    if max_seconds <= 0 or max_nodes <= 0:
        raise ValueError(f"plan_htn: budgets must be positive (max_seconds={max_seconds}, max_nodes={max_nodes})")
    start = time.perf_counter()
    pairs = select_pairs(observation, instruction)
    tokens = perceived_state(observation)
    parts = [(inst, perceived_part(inst)) for inst in observation.instances]
    search = _Search(
        pairs={p.id: p for p in pairs},
        order=tuple(p.id for p in pairs),
        kinds={inst.id: part.kind for inst, part in parts},
        shapes={inst.id: part.shape for inst, part in parts},
        deadline=time.monotonic() + max_seconds,
        max_nodes=max_nodes,
    )
    gtp = _gtpyhop()

    class HtnState(gtp.State):  # type: ignore[name-defined]
        """GTPyhop state holding one immutable :class:`_World`; copying shares it."""

        def copy(self, new_name: str | None = None) -> HtnState:
            return HtnState(new_name or self.__name__, w=self.w)

    budget_spent = False
    with _LOCK, _isolated(gtp, verbose) as created:
        domain = gtp.Domain(f"pegboard_c1_{observation.scene_id}")
        created.append(domain)
        gtp.declare_actions(*(_make_action(search, name) for name in ACTION_TABLE))
        for task, methods in _methods(search).items():
            gtp.declare_task_methods(task, *(_counted(search, m) for m in methods))
        try:
            todo = [("assemble_all", tuple((p.id, p.male, p.female) for p in pairs))]
            found = gtp.find_plan(HtnState("s0", w=_World(tokens, 0)), todo)
        except _BudgetExhausted:
            found, budget_spent = False, True
    seconds = time.perf_counter() - start
    if found is not False and found is not None:
        return HtnResult(
            success=True, plan=_global_plan(observation.scene_id, found), pairs=tuple(pairs),
            seconds=seconds, nodes=search.nodes,
        )
    deepest = search.dead_end
    if budget_spent:
        spent = f"{search.nodes} nodes" if search.nodes > max_nodes else f"{max_seconds:g} s"
        reason = f"search budget spent ({spent})" + (f"; deepest dead end: {deepest[2]}" if deepest else "")
        failure = FAIL_BUDGET
    elif deepest is not None:
        failure, reason = deepest[1], deepest[2]
    else:  # pragma: no cover - every method that refuses records why
        failure, reason = FAIL_NO_PLAN, "no decomposition of the task network succeeded"
    return HtnResult(
        success=False, plan=None, pairs=tuple(pairs), seconds=seconds, nodes=search.nodes,
        failure=failure, reason=reason,
    )
