"""Dry-run checker: apply a step sequence to a true symbolic state and report every unmet precondition.

The dry run is optimistic after a failure: a step with unmet preconditions still applies its effects, so one
mistake is reported once rather than cascading through every later step. Steps that cannot be grounded at
all (unknown part, wrong kind of part) are reported as errors and skipped.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from pegboard.model import CheckReport, GlobalPlan, GoalStatus, Pair, PartKind, PlanStep, Scene, UnmetPrecondition
from pegboard.world.actions import ACTION_TABLE, GroundingError, RoleSource, ground
from pegboard.world.goals import goal_spec
from pegboard.world.state import goal_token, initial_state, part_kinds
from pegboard.world.tokens import State, tok


@dataclass(frozen=True)
class StepOutcome:
    """What happened to one step in a dry run."""

    index: int
    step: PlanStep
    missing: list[str]
    error: str | None
    state_after: State


def simulate(steps: Sequence[PlanStep], state: State, kinds: dict[str, PartKind]) -> list[StepOutcome]:
    """Apply ``steps`` in order from ``state``; one outcome per step (the stage-D dry-run layer uses this)."""
    outcomes: list[StepOutcome] = []
    for index, step in enumerate(steps):
        try:
            action = ground(step, state, kinds)
        except GroundingError as err:
            outcomes.append(StepOutcome(index, step, [], str(err), state))
            continue
        missing = action.missing(state)
        state = action.apply(state)
        outcomes.append(StepOutcome(index, step, missing, None, state))
    return outcomes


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
    state = initial_state(scene)
    outcomes = simulate(steps, state, part_kinds(scene))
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
        state = out.state_after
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
        for field, ref in refs:
            if ref not in known:
                problems.append(f"step {step.id}: {field} names unknown part {ref!r}")
    return problems
