"""Baseline C3 (LLM-as-BT, kios-style): one whole-scene action sequence from a scripted language model, dry-run on
the perceived state, FAIL: feedback into the next prompt for up to five rounds, and a prompt that fits the
embedded model's context. The language model is a scripted fake; the real one is never run here."""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from pegboard.baselines import llm_bt_examples
from pegboard.baselines.llm_bt import (
    CONTEXT_TOKENS,
    FAIL_ROUNDS,
    MAX_ROUNDS,
    PLANNER_NAME,
    SEQUENCE_KEY,
    answer_budget,
    build_problem,
    build_prompt,
    dry_run_fail,
    estimate_tokens,
    fit_examples,
    load_examples,
    output_schema,
    parse_sequence,
    plan_llm_bt,
    prompt_prefix,
    relevant_parts,
    render_problem,
)
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.llm import CacheMissError, Completion, LLMError
from pegboard.model import Observation, Scene
from pegboard.perception import NoisyTruthPerception, oracle_observation
from pegboard.planning.decompose.loop import RETRY_TEMPERATURE
from pegboard.planning.decompose.pairs import select_pairs
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan, global_plan, perceived_kinds, perceived_state


@dataclass
class ScriptedFakeLLM:
    """A fake backend for tests: answers ``script`` in order (the last one repeated); an exception in the script
    is raised instead of answered. Records every prompt and the keyword arguments of every call."""

    script: Sequence[str | Exception]
    name: str = "fake"
    model: str = "scripted"
    prompts: list[str] = field(default_factory=list)
    kwargs: list[dict[str, Any]] = field(default_factory=list)

    def complete(self, prompt: str, **kwargs: Any) -> Completion:
        self.prompts.append(prompt)
        self.kwargs.append(kwargs)
        reply = self.script[min(len(self.prompts), len(self.script)) - 1]
        if isinstance(reply, Exception):
            raise reply
        return Completion(text=reply, backend=self.name, model=self.model, prompt_tokens=len(prompt) // 3,
                          completion_tokens=len(reply) // 3, latency_s=0.001)


def answer(*steps: list[str]) -> str:
    """An answer in the format the prompt asks for."""
    return json.dumps({SEQUENCE_KEY: list(steps)})


@pytest.fixture(scope="module")
def scenes() -> dict[str, Scene]:
    """Train and dev scenes by id (never a frozen reporting suite)."""
    return {s.id: s for name in ("train", "dev") for s in load_suite(name).scenes}


@pytest.fixture(scope="module")
def plain(scenes: dict[str, Scene]) -> tuple[Scene, Observation]:
    """train_base01 (one circle peg, one hole, nothing in the way) and its oracle observation."""
    scene = scenes["train_base01"]
    return scene, oracle_observation(scene)


def _pair(observation: Observation, scene: Scene) -> tuple[str, str]:
    (pair,) = select_pairs(observation, scene.task.instruction)
    return pair.male, pair.female


def _correct(male: str, female: str) -> str:
    return answer(["localize", female], ["localize", male], ["pick", male], ["insert", male, female])


def test_a_correct_plan_is_accepted_in_round_one(plain: tuple[Scene, Observation]) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    llm = ScriptedFakeLLM([_correct(male, female)])
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=llm)
    assert plan is not None and plan.planner == PLANNER_NAME
    assert info["rounds"] == 1 and info["accepted"] and info["llm_calls"] == 1 and info["failure"] is None
    pid = f"{male}-{female}"
    assert [s.gid for s in plan.steps] == [f"{pid}::{n}" for n in range(1, 5)]
    assert [s.step.describe() for s in plan.steps] == [
        f"localize({female})", f"localize({male})", f"pick({male})", f"insert({male}, into={female})"]
    # The benchmark's scoring: translated to scene ids, the plan is executable on the truth.
    assert check_global_plan(scene, translate_global_plan(plan, associate(obs, scene))).executable
    # One constrained call: greedy, with the answer's schema and the examples in the prompt.
    (kwargs,) = llm.kwargs
    assert kwargs["temperature"] == 0.0 and SEQUENCE_KEY in kwargs["json_schema"]["properties"]
    assert "Example 1:" in llm.prompts[0] and llm.prompts[0].rstrip().endswith("OUTPUT:")
    assert f"target: inserted({male},{female})" in llm.prompts[0]
    assert llm.prompts[0].count("feedback: none") == info["examples"] + 1


def test_fail_feedback_reaches_the_next_prompt_and_a_fixed_plan_is_accepted(
    plain: tuple[Scene, Observation],
) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    # Forgets to localize the male before picking it.
    wrong = answer(["localize", female], ["pick", male], ["insert", male, female])
    llm = ScriptedFakeLLM([wrong, _correct(male, female)])
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=llm)
    assert plan is not None and info["rounds"] == 2 and info["accepted"]
    (fail,) = info["fail"]
    assert fail == [f"FAIL: Preconditions unmet: step v2 pick({male}) missing localized({male})"]
    assert fail[0] in llm.prompts[1] and fail[0] not in llm.prompts[0]
    assert "failed the simulation" in llm.prompts[1]
    assert llm.kwargs[1]["temperature"] == RETRY_TEMPERATURE and llm.kwargs[1]["seed"] != llm.kwargs[0]["seed"]
    # The prefix is byte-identical across rounds (llama.cpp reuses its KV cache).
    cut = llm.prompts[0].rindex("INPUT:")
    assert llm.prompts[1][:cut] == llm.prompts[0][:cut]


def test_five_wrong_answers_give_no_plan(plain: tuple[Scene, Observation]) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    llm = ScriptedFakeLLM([answer(["localize", female], ["localize", male], ["pick", male])])  # never inserts
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=llm)
    assert plan is None
    assert info["failure"] == FAIL_ROUNDS and not info["accepted"]
    assert info["rounds"] == info["llm_calls"] == len(llm.prompts) == MAX_ROUNDS
    assert len(info["fail"]) == MAX_ROUNDS
    assert all(any(line.startswith("FAIL: Goal not reached") for line in f) for f in info["fail"])


@pytest.mark.parametrize(
    ("reply", "expected"),
    [
        ("the robot should pick the peg", "FAIL: Output malformed: not valid JSON"),
        ('{"steps": [["localize", "hole_1"]]}', 'FAIL: Output malformed: expected {"action_sequence"'),
        ('{"action_sequence": [["fly", "peg_1"]]}', "FAIL: Invalid parameters: step v1: unknown action 'fly'"),
        ('{"action_sequence": [["pick", "peg_9"]]}', "FAIL: Invalid parameters: step v1: target 'peg_9' is not"),
        ('{"action_sequence": []}', "FAIL: Output malformed: the plan has no steps"),
        ('{"action_sequence": [["localize", "hole_1"]', "FAIL: Output malformed: not valid JSON"),
    ],
)
def test_malformed_output_is_a_failed_round_with_feedback(
    plain: tuple[Scene, Observation], reply: str, expected: str,
) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    llm = ScriptedFakeLLM([reply, _correct(male, female)])
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=llm)
    assert plan is not None and info["rounds"] == 2
    (fail,) = info["fail"]
    assert fail[0].startswith(expected), fail
    assert fail[0][:60] in llm.prompts[1]


def test_a_backend_error_is_a_failed_round_but_an_unreachable_backend_raises(
    plain: tuple[Scene, Observation],
) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    llm = ScriptedFakeLLM([LLMError("bad reply"), _correct(male, female)])
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=llm)
    assert plan is not None and info["rounds"] == 2 and info["responses"][0] is None
    assert "the language model failed: bad reply" in info["fail"][0][0]
    with pytest.raises(CacheMissError):
        plan_llm_bt(obs, scene.task.instruction, llm=ScriptedFakeLLM([CacheMissError("replay: no entry")]))


def test_bad_max_rounds_is_refused(plain: tuple[Scene, Observation]) -> None:
    scene, obs = plain
    with pytest.raises(ValueError, match="max_rounds must be at least 1"):
        plan_llm_bt(obs, scene.task.instruction, llm=ScriptedFakeLLM(["{}"]), max_rounds=0)


def test_default_backend_replays_the_response_cache(plain: tuple[Scene, Observation], tmp_path: Path,
                                                    monkeypatch: pytest.MonkeyPatch) -> None:
    """With no ``llm`` the configured backend in its response cache is used: in replay mode a miss raises
    (the benchmark then skips the scene) and the model is never loaded."""
    scene, obs = plain
    monkeypatch.setenv("PEGBOARD_LLM", "embedded")
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_MODE", "replay")
    monkeypatch.setenv("PEGBOARD_LLM_CACHE_DIR", str(tmp_path / "llm"))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))
    with pytest.raises(CacheMissError, match="replay"):
        plan_llm_bt(obs, scene.task.instruction)


def test_cross_pair_plan_with_supportive_actions_is_accepted_and_attributed(scenes: dict[str, Scene]) -> None:
    """A multi-pair dev scene: the oracle's sequence (removes and cross-pair order included) as the answer."""
    scene = scenes["dev_d06"]  # dependent: parts of one pair rest on parts of another
    obs = oracle_observation(scene)
    pairs = select_pairs(obs, scene.task.instruction)
    assert len(pairs) >= 3
    steps = [s.step for s in global_plan(scene).steps]
    assert {"remove"} <= {s.action.value for s in steps}
    reply = json.dumps({SEQUENCE_KEY: [[s.action.value, s.target, *[str(v) for v in s.params.values()]]
                                       for s in steps]})
    plan, info = plan_llm_bt(obs, scene.task.instruction, llm=ScriptedFakeLLM([reply]))
    assert plan is not None and info["rounds"] == 1
    assert {s.pair_id for s in plan.steps} == {p.id for p in pairs}
    for pid in {p.id for p in pairs}:
        gids = [s.gid for s in plan.steps if s.pair_id == pid]
        assert gids == [f"{pid}::{n}" for n in range(1, len(gids) + 1)]
    assert check_global_plan(scene, translate_global_plan(plan, associate(obs, scene))).executable


def test_the_dry_run_reports_every_unmet_precondition_and_unmet_goal(plain: tuple[Scene, Observation]) -> None:
    scene, obs = plain
    male, female = _pair(obs, scene)
    (pair,) = select_pairs(obs, scene.task.instruction)
    parsed = parse_sequence(answer(["pick", male], ["release", male], ["align", female]), set(perceived_kinds(obs)))
    assert parsed.ok
    fail = dry_run_fail(parsed.steps, [pair], perceived_state(obs), perceived_kinds(obs))
    assert fail[0] == f"FAIL: Preconditions unmet: step v1 pick({male}) missing localized({male})"
    assert fail[1].startswith("FAIL: Alignment sequence error: step v3 align(")
    assert fail[-1].startswith(f"FAIL: Goal not reached: inserted({male},{female}) is false at the end")


def test_the_problem_shows_stacked_blockers_and_the_grammar_types_every_slot(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_i17"]  # the dev scene with the most parts: four gears under pegs
    obs = NoisyTruthPerception(profile="finetuned", seed=0).observe(scene)
    pairs = select_pairs(obs, scene.task.instruction)
    problem = build_problem(obs, pairs)
    state = perceived_state(obs)
    blockers = {t.args[0] for t in state if t.key == "on" and t.args[1] in {p.male for p in pairs}}
    assert blockers and blockers <= set(problem.parts)
    assert problem.parts == tuple(relevant_parts(pairs, state))
    text = render_problem(problem)
    for b in blockers:
        assert re.search(rf"on\({b},\w+\)", text)
    shown = {line.split(":")[0][2:] for line in text.splitlines() if line.startswith("- ")}
    assert shown == set(problem.parts) and len(shown) < len(obs.instances) - 1  # unrelated parts left out
    schema = output_schema(problem, 8)
    variants = {v["prefixItems"][0]["const"]: v["prefixItems"][1:]
                for v in schema["properties"][SEQUENCE_KEY]["items"]["anyOf"]}
    kinds = problem.kinds
    assert "align" not in variants  # no hole among the relevant parts
    assert all(kinds[p].value in ("peg", "gear") for p in variants["pick"][0]["enum"])
    assert all(kinds[p].value in ("hole", "shaft", "gear") for p in variants["insert"][1]["enum"])
    assert set(variants["localize"][0]["enum"]) == set(problem.parts)


def test_every_dev_prompt_fits_the_context(scenes: dict[str, Scene]) -> None:
    """The prompt with the longest feedback plus the answer budget fits the embedded model's 2048 tokens
    (by the conservative estimate), and examples are dropped rather than overflowing."""
    perception = NoisyTruthPerception(profile="finetuned", seed=0)
    dropped = 0
    for scene in (s for s in scenes.values() if s.id.startswith("dev_")):
        obs = perception.observe(scene)
        pairs = select_pairs(obs, scene.task.instruction)
        problem_text = render_problem(build_problem(obs, pairs))
        _, max_tokens = answer_budget(len(pairs))
        examples = fit_examples(problem_text, max_tokens, load_examples())
        fail = ["FAIL: " + "x" * 200] * 9
        prompt = build_prompt(prompt_prefix(examples), problem_text, fail)
        assert estimate_tokens(prompt) + max_tokens <= CONTEXT_TOKENS, scene.id
        assert len(examples) >= 1, scene.id
        dropped += len(load_examples()) - len(examples)
    assert dropped > 0  # the budget binds on the largest scenes


def test_examples_come_from_the_train_split_and_match_their_generator() -> None:
    doc = json.loads(llm_bt_examples.examples_path().read_text(encoding="utf-8"))
    train = {s.id for s in load_suite("train").scenes}
    assert doc["source_suite"] == "train" and len(doc["examples"]) >= 3
    for example in doc["examples"]:
        assert example["scene_id"] in train
        assert not re.search(r"\b(peg|hole|gear|shaft)_\d", example["problem"] + example["plan"])
    assert {"remove", "align", "release"} <= {step[0] for e in doc["examples"]
                                              for step in json.loads(e["plan"])[SEQUENCE_KEY]}
    assert llm_bt_examples.examples_path().read_text(encoding="utf-8") == llm_bt_examples.examples_document(), (
        "data/prompts/llm_bt_examples.json drifted; regenerate with 'python -m pegboard.baselines.llm_bt_examples'")
