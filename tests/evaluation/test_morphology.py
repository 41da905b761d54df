"""Morphology metrics on hand-built plans and reports: switch rate, chunk length, unmet tokens, failure cells."""

from __future__ import annotations

import pytest

from pegboard.evaluation.metrics import scene_metrics
from pegboard.evaluation.morphology import (
    chunk_lengths,
    failure_cells,
    mean_chunk_length,
    plan_morphology,
    switch_count,
    switch_rate,
    unmet_tokens,
)
from pegboard.model import ActionName, CheckReport, GlobalPlan, GlobalStep, PlanStep, UnmetPrecondition
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan, global_plan


def _plan(pairs: list[str]) -> GlobalPlan:
    steps = [GlobalStep(gid=f"{p}::n{i}", pair_id=p,
                        step=PlanStep(id=f"n{i}", action=ActionName.PICK, target=f"peg_{p}"))
             for i, p in enumerate(pairs)]
    return GlobalPlan(scene_id="s", planner="test", steps=steps)


def test_pair_by_pair_plan_switches_once_per_pair_boundary() -> None:
    m = plan_morphology(_plan(["a", "a", "b", "b", "b", "c"]))
    assert (m.steps, m.switches) == (6, 2)
    assert m.switch_rate == pytest.approx(2 / 5)
    assert m.chunk_length == pytest.approx(2.0)  # chunks 2, 3, 1


def test_interleaved_plan_switches_at_every_step() -> None:
    pairs = ["a", "b", "a", "b", "a"]
    assert switch_rate(pairs) == 1.0
    assert chunk_lengths(pairs) == [1, 1, 1, 1, 1]
    assert mean_chunk_length(pairs) == 1.0


def test_returning_to_a_pair_starts_a_new_chunk() -> None:
    pairs = ["a", "a", "b", "a"]
    assert chunk_lengths(pairs) == [2, 1, 1]
    assert switch_count(pairs) == 2


def test_single_pair_and_degenerate_plans() -> None:
    assert switch_rate(["a"] * 4) == 0.0 and mean_chunk_length(["a"] * 4) == 4.0
    one = plan_morphology(_plan(["a"]))
    assert (one.switch_rate, one.chunk_length) == (None, 1.0)  # no transition to rate
    empty = plan_morphology(_plan([]))
    assert (empty.steps, empty.switches, empty.switch_rate, empty.chunk_length) == (0, 0, None, None)


def _report(unmet: list[UnmetPrecondition], errors: list[str]) -> CheckReport:
    return CheckReport(scene_id="s", step_count=4, unmet=unmet, goals=[], errors=errors, executable=False)


def test_unmet_tokens_count_every_missing_token_and_each_structural_error() -> None:
    report = _report([UnmetPrecondition(step_index=1, step="pick(peg_a)", missing=["clear(peg_a)", "gripper_free"]),
                      UnmetPrecondition(step_index=3, step="insert(peg_a, into=hole_a)", missing=["aligned(hole_a)"])],
                     ["step 2 (n2): unknown part peg_z"])
    assert unmet_tokens(report) == 4


def test_failure_cells_name_the_action_and_the_missing_token_key() -> None:
    report = _report([UnmetPrecondition(step_index=1, step="pick(peg_a)", missing=["clear(peg_a)", "gripper_free"]),
                      UnmetPrecondition(step_index=3, step="insert(peg_a, into=hole_a)", missing=["aligned(hole_a)"])],
                     ["step 2 (n2): unknown part peg_z", "no step index here"])
    cells = failure_cells(report, _plan(["a", "a", "a", "a"]))
    assert cells == [("pick: clear", 1), ("pick: gripper_free", 1), ("insert: aligned", 3), ("pick: error", 2),
                     ("step: error", -1)]


def test_unmet_tokens_is_table_two_unmet_on_a_broken_oracle_plan() -> None:
    # Drop the first pick of the oracle's plan: the dry run then misses its tokens; both counts must agree.
    scene = next(s for s in load_suite("dev").scenes if s.dependency.value == "dependent")
    plan = global_plan(scene)
    first_pick = next(i for i, s in enumerate(plan.steps) if s.step.action.value == "pick")
    broken = plan.model_copy(update={"steps": plan.steps[:first_pick] + plan.steps[first_pick + 1:]})
    report = check_global_plan(scene, broken)
    assert report.unmet_count > 0
    assert unmet_tokens(report) == scene_metrics(scene, broken, report).unmet
    assert plan_morphology(plan).switches >= len({s.pair_id for s in plan.steps}) - 1
