"""Ablation A2 in stage D: the model writes whole local plans with all six actions, nothing is deferred."""

from __future__ import annotations

import json

import pytest

from pegboard.model import ActionName, Observation, PlanSource, Scene
from pegboard.planning.decompose import LoopConfig, generate_and_validate, select_pairs
from pegboard.planning.decompose.loop import supportive_parts
from pegboard.planning.decompose.prompt import ActionSet, few_shot_prefix, plan_schema
from pegboard.planning.decompose.sanity import PairContext, dry_run_check
from pegboard.planning.decompose.stage import pair_start_state
from pegboard.planning.decompose.world_state import build_world_state
from pegboard.world import perceived_kinds, perceived_state, tok
from pegboard.world.actions import step_for

from .conftest import FakeLLM, correct_plan

ALL = LoopConfig(actions=ActionSet.ALL, max_steps=10, max_tokens=160)


@pytest.fixture
def blocked_gear(bench_scenes: list[Scene],  # type: ignore[no-untyped-def]
                 bench_truth_observations: dict[str, Observation]):
    """gear_3 onto gear_2 of b100_i01, with peg_1 resting on gear_3 (the oracle observation, scene ids)."""
    scene = next(s for s in bench_scenes if s.id == "b100_i01")
    obs = bench_truth_observations[scene.id]
    pairs = select_pairs(obs, scene.task.instruction)
    pair = next(p for p in pairs if p.id == "gear_3-gear_2")
    s0, kinds = perceived_state(obs), perceived_kinds(obs)
    start = pair_start_state(pair, pairs, s0, kinds)
    assert tok("on", "peg_1", "gear_3") in start
    return build_world_state(obs, pair, start), PairContext(pair, start, kinds)


def test_supportive_parts_are_the_blockers_and_the_held_part(blocked_gear) -> None:  # type: ignore[no-untyped-def]
    _, ctx = blocked_gear
    assert supportive_parts(ctx) == ["peg_1"]
    stacked = PairContext(ctx.pair, ctx.start | {tok("on", "gear_9", "peg_1"), tok("holding", "peg_7")}, ctx.kinds)
    assert supportive_parts(stacked) == ["gear_9", "peg_1", "peg_7"]  # a blocker's blocker, and the held part


def test_the_schema_offers_all_six_actions_over_the_blocker(blocked_gear) -> None:  # type: ignore[no-untyped-def]
    _, ctx = blocked_gear
    schema = plan_schema("gear_3", "gear_2", ctx.kinds, actions=ActionSet.ALL, others=["peg_1"])
    variants = schema["properties"]["steps"]["items"]["anyOf"]
    slots = {v["prefixItems"][0]["const"]: [s["enum"] for s in v["prefixItems"][1:]] for v in variants}
    assert set(slots) == {a.value for a in ActionName}
    assert slots["remove"] == [["gear_3", "gear_2", "peg_1"], ["gear_3", "gear_2", "peg_1"]]
    basic = plan_schema("gear_3", "gear_2", ctx.kinds)
    assert len(basic["properties"]["steps"]["items"]["anyOf"]) == 3


def test_nothing_is_deferred_without_stage_s(blocked_gear) -> None:  # type: ignore[no-untyped-def]
    _, ctx = blocked_gear
    basic = [step_for(ActionName.LOCALIZE, "gear_2", "v1"), step_for(ActionName.LOCALIZE, "gear_3", "v2"),
             step_for(ActionName.PICK, "gear_3", "v3"), step_for(ActionName.INSERT, "gear_3", "v4", into="gear_2")]
    assert dry_run_check(basic, [], ctx).valid  # stage D: clear(gear_3) is stage S's job
    strict = dry_run_check(basic, [], ctx, defer_supportive=False)
    assert not strict.valid and "missing clear(gear_3)" in strict.fail[0] and not strict.deferred


def test_a_complete_plan_is_accepted_with_its_remove(blocked_gear) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = blocked_gear
    complete = json.dumps({"steps": [["localize", "gear_2"], ["localize", "gear_3"], ["remove", "gear_3", "peg_1"],
                                     ["pick", "gear_3"], ["insert", "gear_3", "gear_2"]]})
    llm = FakeLLM([correct_plan("gear_3", "gear_2"), complete])
    out = generate_and_validate(ws, ctx, llm, ALL)
    assert out.plan.source is PlanSource.LLM and [a.accepted for a in out.plan.attempts] == [False, True]
    assert "missing clear(gear_3)" in out.plan.attempts[0].fail[0]  # the basic plan fails: nothing is deferred
    assert [s.action for s in out.plan.nodes].count(ActionName.REMOVE) == 1 and not out.deferred
    assert llm.prompts[0].startswith(few_shot_prefix(ActionSet.ALL)) and '["remove", X, B]' in llm.prompts[0]
    assert '"remove"' in json.dumps(llm.kwargs[0]["json_schema"]) and llm.kwargs[0]["max_tokens"] == 160


def test_the_basic_loop_still_prunes_a_supportive_step(blocked_gear) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = blocked_gear
    complete = json.dumps({"steps": [["localize", "gear_2"], ["localize", "gear_3"], ["remove", "gear_3", "peg_1"],
                                     ["pick", "gear_3"], ["insert", "gear_3", "gear_2"]]})
    out = generate_and_validate(ws, ctx, FakeLLM([complete]))
    assert out.plan.source is PlanSource.LLM
    assert ActionName.REMOVE not in [s.action for s in out.plan.nodes] and out.deferred
