"""Algorithm 2 with scripted models: recovery through history back-injection, window, fallback, faults."""

from __future__ import annotations

import json

import pytest

from pegboard.llm import LLMError, LLMUnavailableError
from pegboard.model import Observation, PlanSource, Scene
from pegboard.planning.decompose import LoopConfig, generate_and_validate, select_pairs
from pegboard.planning.decompose.prompt import few_shot_prefix, plan_schema
from pegboard.planning.decompose.sanity import PairContext
from pegboard.planning.decompose.stage import pair_start_state
from pegboard.planning.decompose.world_state import build_world_state
from pegboard.world import perceived_kinds, perceived_state

from .conftest import FakeLLM, correct_plan

BAD_SKIP_LOCALIZE = '{"steps":[["localize","hole_1"],["pick","peg_2"],["insert","peg_2","hole_1"]]}'


@pytest.fixture
def peg_case(bench_scenes: list[Scene],  # type: ignore[no-untyped-def]
             bench_truth_observations: dict[str, Observation]):
    scene = next(s for s in bench_scenes if s.id == "b100_i01")
    obs = bench_truth_observations[scene.id]
    pairs = select_pairs(obs, scene.task.instruction)
    pair = next(p for p in pairs if p.id == "peg_2-hole_1")
    s0, kinds = perceived_state(obs), perceived_kinds(obs)
    start = pair_start_state(pair, pairs, s0, kinds)
    return build_world_state(obs, pair, start), PairContext(pair, start, kinds)


def test_first_try_success(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    llm = FakeLLM([correct_plan("peg_2", "hole_1")])
    out = generate_and_validate(ws, ctx, llm)
    assert out.plan.source is PlanSource.LLM and len(out.plan.attempts) == 1 and out.plan.attempts[0].accepted
    assert [s.describe() for s in out.plan.nodes][-1] == "insert(peg_2, into=hole_1)"
    assert llm.prompts[0].startswith(few_shot_prefix()) and llm.prompts[0].endswith("plan: ")
    assert llm.kwargs[0]["temperature"] == 0.0 and llm.kwargs[0]["json_schema"]["required"] == ["steps"]
    assert len(out.calls) == 1 and out.calls[0].prompt_tokens > 0
    # The attempt carries the call's cost, so a LocalPlan alone says what its plan cost.
    attempt = out.plan.attempts[0]
    assert attempt.prompt_tokens == len(llm.prompts[0]) // 4 == out.calls[0].prompt_tokens
    assert attempt.completion_tokens == out.calls[0].completion_tokens > 0
    assert attempt.latency_s == 0.001 and attempt.cached is False


def test_recovery_injects_tried_plan_fail_and_guide(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    first = '{"steps":[["localize","hole_1"],["localize","hole_1"],["pick","peg_2"],["insert","peg_2","hole_1"]]}'
    llm = FakeLLM([first, correct_plan("peg_2", "hole_1")])
    out = generate_and_validate(ws, ctx, llm)
    assert out.plan.source is PlanSource.LLM and [a.accepted for a in out.plan.attempts] == [False, True]
    rejected = out.plan.attempts[0]
    assert rejected.fail == ["FAIL: Preconditions unmet: step v3 pick(peg_2) missing localized(peg_2)"]
    assert rejected.guide[0].startswith("GUIDE: remove redundant localization: step v2")
    second = llm.prompts[1]
    assert second.startswith(few_shot_prefix())
    tail = second[len(few_shot_prefix()):]
    assert f"tried plan: {first}" in tail and rejected.fail[0] in tail and rejected.guide[0] in tail
    assert llm.kwargs[1]["temperature"] > 0 and llm.kwargs[1]["seed"] != llm.kwargs[0]["seed"]


def test_window_of_three_then_fallback(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    # Five distinct wrong plans (i redundant localizes, and the male never localized).
    tail = [["pick", "peg_2"], ["insert", "peg_2", "hole_1"]]
    replies = [json.dumps({"steps": [["localize", "hole_1"]] * (i + 1) + tail}, separators=(",", ":"))
               for i in range(5)]
    llm = FakeLLM(replies)
    out = generate_and_validate(ws, ctx, llm)
    assert out.plan.source is PlanSource.FALLBACK and len(out.plan.attempts) == 5 and len(llm.prompts) == 5
    assert all(not a.accepted and a.fail for a in out.plan.attempts)
    fifth = llm.prompts[4][len(few_shot_prefix()):]
    assert fifth.count("tried plan:") == 3
    assert replies[0] not in fifth and all(r in fifth for r in replies[1:4])
    assert [s.describe() for s in out.plan.nodes] == [
        "localize(hole_1)", "localize(peg_2)", "pick(peg_2)", "insert(peg_2, into=hole_1)"]


def test_garbage_and_backend_errors_are_fail_lines_not_crashes(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    llm = FakeLLM(["I am a language model", LLMError("HTTP 500 from server"), '{"steps":[["pick","peg_99"]]}',
                   correct_plan("peg_2", "hole_1")])
    out = generate_and_validate(ws, ctx, llm)
    fails = [a.fail[0] for a in out.plan.attempts[:3]]
    assert fails[0].startswith("FAIL: Output malformed: not valid JSON")
    assert fails[1] == "FAIL: Output malformed: the language model failed: HTTP 500 from server"
    assert fails[2].startswith("FAIL: Invalid parameters: step v1: target 'peg_99'")
    assert out.plan.attempts[3].accepted and out.calls[1].error is not None


def test_unreachable_backend_is_reported(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    with pytest.raises(LLMUnavailableError, match="cannot reach"):
        generate_and_validate(ws, ctx, FakeLLM([LLMUnavailableError("cannot reach http://x")]))


def test_config_limits_rounds_and_window(peg_case) -> None:  # type: ignore[no-untyped-def]
    ws, ctx = peg_case
    llm = FakeLLM([BAD_SKIP_LOCALIZE])
    out = generate_and_validate(ws, ctx, llm, LoopConfig(max_rounds=2, history_window=0, record_prompts=False))
    assert len(out.plan.attempts) == 2 and out.plan.attempts[0].prompt is None
    assert "tried plan" not in llm.prompts[1]


def test_schema_is_role_typed_from_the_action_table(peg_case) -> None:  # type: ignore[no-untyped-def]
    _, ctx = peg_case
    schema = plan_schema("peg_2", "hole_1", ctx.kinds)
    variants = schema["properties"]["steps"]["items"]["anyOf"]
    slots = {v["prefixItems"][0]["const"]: [s["enum"] for s in v["prefixItems"][1:]] for v in variants}
    assert slots == {"localize": [["peg_2", "hole_1"]], "pick": [["peg_2"]], "insert": [["peg_2"], ["hole_1"]]}
    loose = plan_schema("peg_2", "hole_1", ctx.kinds, role_typed=False)
    assert loose["properties"]["steps"]["items"]["anyOf"][1]["prefixItems"][1]["enum"] == ["peg_2", "hole_1"]


def test_schema_compiles_to_a_llama_cpp_grammar(peg_case) -> None:  # type: ignore[no-untyped-def]
    pytest.importorskip("llama_cpp")
    from pegboard.llm.grammar import json_schema_to_gbnf

    _, ctx = peg_case
    gbnf = json_schema_to_gbnf(plan_schema("peg_2", "hole_1", ctx.kinds))
    assert "root ::=" in gbnf and '\\"pick\\"' in gbnf


def test_the_pair_budget_stops_new_rounds_and_says_so(peg_case) -> None:  # type: ignore[no-untyped-def]
    import time

    ws, ctx = peg_case

    def slow_wrong(prompt: str) -> str:
        time.sleep(0.05)
        return BAD_SKIP_LOCALIZE

    llm = FakeLLM(slow_wrong)
    out = generate_and_validate(ws, ctx, llm, LoopConfig(pair_deadline_s=0.04))
    # One round ran (it used up the budget); no second call was made; the fallback says why.
    assert len(llm.prompts) == 1 and out.plan.source is PlanSource.FALLBACK
    last = out.plan.attempts[-1]
    assert last.llm_failed and "budget of 0.04 s ran out after 1 round(s)" in last.fail[0]
    unbounded = FakeLLM([BAD_SKIP_LOCALIZE])
    generate_and_validate(ws, ctx, unbounded, LoopConfig(pair_deadline_s=None))
    assert len(unbounded.prompts) == 5
