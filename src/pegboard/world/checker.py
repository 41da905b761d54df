"""Dry-run checker: apply a step sequence to a true symbolic state and report every unmet precondition.

The dry run is optimistic after a failure: a step with unmet preconditions still applies its effects, so one
mistake is reported once rather than cascading through every later step. Steps that cannot be grounded at
all (unknown part, wrong kind of part) are reported as errors and skipped.

The run is incremental: one mutable, indexed state (:class:`~pegboard.world.actions.LiveState`) is updated in
place and each step keeps only its delta, so a dry run costs O(total size of the steps' effects) after the
initial state is built, instead of one copy of the whole token set per step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import overload

from pegboard.model import CheckReport, GlobalPlan, GoalStatus, Pair, PartKind, PlanStep, Scene, UnmetPrecondition
from pegboard.world.actions import ACTION_TABLE, Delta, GroundingError, LiveState, RoleSource, ground
from pegboard.world.goals import goal_spec
from pegboard.world.state import goal_token, initial_state, part_kinds
from pegboard.world.tokens import State, Token, tok


@dataclass(frozen=True)
class StepOutcome:
    """What happened to one step in a dry run: its unmet preconditions or grounding error, and its effects.

    ``added``/``removed`` are the step's real changes to the state (empty for a step that did not ground).
    The state after the step is not stored; :attr:`state_after` materialises it on demand from the run.
    """

    index: int
    step: PlanStep
    missing: list[str]
    error: str | None
    added: frozenset[Token]
    removed: frozenset[Token]
    trace: DryRunTrace = field(repr=False, compare=False)

    @property
    def state_after(self) -> State:
        """The state after this step (built on demand: O(size of the state), cached for the last step)."""
        return self.trace.state_after(self.index)


class DryRunTrace(Sequence[StepOutcome]):
    """The outcomes of one dry run, in step order, with the start and final states.

    Behaves as a read-only list of :class:`StepOutcome`. Intermediate states are not kept (each step stores
    only its delta); :meth:`state_after` replays the deltas when a caller asks for one.
    """

    def __init__(self, start: State, live: LiveState) -> None:
        self.start = start
        self._live = live
        self._outcomes: list[StepOutcome] = []
        self._final: State | None = None

    @overload
    def __getitem__(self, index: int) -> StepOutcome: ...

    @overload
    def __getitem__(self, index: slice) -> Sequence[StepOutcome]: ...

    def __getitem__(self, index: int | slice) -> StepOutcome | Sequence[StepOutcome]:
        return self._outcomes[index]

    def __len__(self) -> int:
        return len(self._outcomes)

    def __repr__(self) -> str:
        return f"DryRunTrace({self._outcomes!r})"

    @property
    def final_state(self) -> State:
        """The state after the last step (the start state for an empty run); frozen once, then cached."""
        if self._final is None:
            self._final = self._live.freeze()
        return self._final

    def state_after(self, index: int) -> State:
        """The state after step ``index``: the start state with the deltas of steps 0..index replayed."""
        if index < 0:
            index += len(self._outcomes)
        if not 0 <= index < len(self._outcomes):
            raise IndexError(f"dry run has no step {index}")
        if index == len(self._outcomes) - 1:
            return self.final_state
        tokens = set(self.start)
        for out in self._outcomes[: index + 1]:
            tokens -= out.removed
            tokens |= out.added
        return frozenset(tokens)

    def _record(self, index: int, step: PlanStep, missing: list[str], error: str | None, delta: Delta) -> None:
        self._outcomes.append(StepOutcome(index, step, missing, error, delta.added, delta.removed, self))


_NO_CHANGE = Delta(added=frozenset(), removed=frozenset())


def simulate(steps: Sequence[PlanStep], state: State, kinds: dict[str, PartKind]) -> DryRunTrace:
    """Apply ``steps`` in order from ``state``; one outcome per step (the stage-D dry-run layer uses this).

    Incremental: the state is updated in place (:class:`~pegboard.world.actions.LiveState`) and each step
    records only its delta, so a step costs O(size of its effects), not O(size of the state).
    """
    live = LiveState(state)
    trace = DryRunTrace(frozenset(state), live)
    for index, step in enumerate(steps):
        try:
            action = ground(step, live, kinds)
        except GroundingError as err:
            trace._record(index, step, [], str(err), _NO_CHANGE)
            continue
        missing = action.missing(live)
        trace._record(index, step, missing, None, live.apply(action))
    return trace


def dry_run(
    scene: Scene,
    steps: Sequence[PlanStep],
    *,
    goals: Sequence[Pair] | None = None,
    gids: Sequence[str | None] | None = None,
) -> CheckReport:
    """Check ``steps`` against the true initial state of ``scene``.

    ``goals`` defaults to the task's selected pairs. ``executable`` is the paper's global executability:
    no unmet precondition, no structural error, and every goal pair assembled at the end, where goals are
    equivalence classes (:mod:`pegboard.world.goals`): an interchangeable twin may stand in for a goal's part,
    and a goal's status names the token that met it.
    """
    goal_pairs = list(scene.goal_pairs if goals is None else goals)
    gid_list = list(gids) if gids is not None else [None] * len(steps)
    outcomes = simulate(steps, initial_state(scene), part_kinds(scene))
    unmet: list[UnmetPrecondition] = []
    errors: list[str] = []
    for out in outcomes:
        if out.error:
            errors.append(f"step {out.index} ({out.step.id}): {out.error}")
        elif out.missing:
            unmet.append(
                UnmetPrecondition(
                    step_index=out.index, gid=gid_list[out.index], step=out.step.describe(), missing=out.missing
                )
            )
    state = outcomes.final_state
    matching = goal_spec(scene, goal_pairs).matching(state)
    goal_status = [
        GoalStatus(
            pair_id=p.id,
            token=str(tok("inserted", *matching[p.id]) if p.id in matching else goal_token(p)),
            met=p.id in matching,
        )
        for p in goal_pairs
    ]
    return CheckReport(
        scene_id=scene.id,
        step_count=len(steps),
        unmet=unmet,
        goals=goal_status,
        errors=errors,
        executable=not unmet and not errors and all(g.met for g in goal_status),
        final_state=sorted(str(t) for t in state),
    )


def check_global_plan(scene: Scene, plan: GlobalPlan) -> CheckReport:
    """Dry-run a :class:`GlobalPlan` against its scene."""
    return dry_run(scene, [s.step for s in plan.steps], gids=[s.gid for s in plan.steps])


def unknown_references(scene: Scene, steps: Sequence[PlanStep]) -> list[str]:
    """Part ids a plan names that the scene lacks, as ``'step ID: field -> id'`` strings (for input checks)."""
    known = {p.id for p in scene.parts}
    problems: list[str] = []
    for step in steps:
        schema = ACTION_TABLE[step.action]
        refs: list[tuple[str, str]] = [("target", step.target)]
        for role in schema.roles:
            value = step.params.get(role.param or "") if role.source is RoleSource.PARAM else None
            if isinstance(value, str):
                refs.append((f"params.{role.param}", value))
        for where, ref in refs:
            if ref not in known:
                problems.append(f"step {step.id}: {where} names unknown part {ref!r}")
    return problems
