"""Stage D end to end with scripted models: decompose(), the response cache, the resumable suite run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from pegboard.llm import CachedBackend, CacheMode, ResponseCache
from pegboard.model import BASIC_ACTIONS, LocalPlan, Observation, PlanSource, Scene, TaskMode
from pegboard.model.decompose import DecomposeResult
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.decompose import decompose, decompose_detailed
from pegboard.planning.decompose.commands import format_result, plan_scene, run_suite
from pegboard.planning.decompose.metrics import summarize
from pegboard.world import dry_run, is_misaligned, local_plan

from .conftest import FakeLLM, oracle_reply


def test_decompose_returns_one_local_plan_per_selected_pair(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation], oracle_llm: FakeLLM
) -> None:
    scene = bench_scenes[0]
    plans = decompose(bench_observations[scene.id], scene.task.instruction, oracle_llm)
    assert all(isinstance(p, LocalPlan) and p.source is PlanSource.LLM for p in plans)
    assert {p.pair_id for p in plans} == {f"{g.male}-{g.female}" for g in scene.goal_pairs}
    for plan in plans:
        assert all(step.action in BASIC_ACTIONS for step in plan.nodes)
        assert LocalPlan.model_validate_json(plan.model_dump_json()) == plan


def test_gear_on_gear_prerequisite_and_oracle_agreement(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation], oracle_llm: FakeLLM
) -> None:
    # Dependent scenes: a gear goes onto a hub gear that another selected pair mounts first.
    checked = 0
    for scene in [s for s in bench_scenes if s.id.startswith("b100_d")][:8]:
        result = decompose_detailed(bench_observations[scene.id], scene.task.instruction, oracle_llm)
        truth = {(g.male, g.female): g for g in scene.goal_pairs}
        for p in result.pairs:
            goal = truth.get((p.pair.male, p.pair.female))
            assert p.first_try
            if goal is not None:
                oracle = sorted(s.describe() for s in local_plan(scene, goal).nodes if s.action in BASIC_ACTIONS)
                assert sorted(s.describe() for s in p.plan.nodes) == oracle or p.plan.nodes[0].target in oracle[0]
                checked += 1
    assert checked > 10


def test_attribute_mode_plans_one_pair(bench_scenes: list[Scene], bench_observations: dict[str, Observation],
                                       oracle_llm: FakeLLM) -> None:
    scene = next(s for s in bench_scenes if s.task.mode is TaskMode.ATTRIBUTE)
    result = decompose_detailed(bench_observations[scene.id], scene.task.instruction, oracle_llm)
    assert result.mode is TaskMode.ATTRIBUTE and len(result.pairs) == 1
    assert result.pairs[0].pair.id in format_result(result)
    again = plan_scene(scene, oracle_llm, NoisyTruthPerception().observe)
    assert again.plans == result.plans
    other = plan_scene(scene, oracle_llm, NoisyTruthPerception().observe, task="assemble everything")
    assert other.mode is TaskMode.MACRO and len(other.pairs) > 1


def test_basic_plans_plus_supportive_needs_cover_the_true_scene(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation], oracle_llm: FakeLLM
) -> None:
    # On scenes with no deviation that needs a supportive action (no blocker, nothing held, no rotated hole),
    # the concatenated basic local plans are globally executable on the TRUE scene.
    checked = 0
    for scene in bench_scenes:
        if any(p.rests_on or p.in_gripper or is_misaligned(p) for p in scene.parts):
            continue
        result = decompose_detailed(bench_observations[scene.id], scene.task.instruction, oracle_llm)
        if len(result.pairs) != len(scene.goal_pairs):
            continue  # perception changed the selection
        report = dry_run(scene, [s for p in result.plans for s in p.nodes])
        assert report.executable, (scene.id, report.unmet)
        checked += 1
    assert checked >= 1


def test_cache_makes_reruns_free_and_identical(
    tmp_path: Path, bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    scene = bench_scenes[1]
    obs = bench_observations[scene.id]
    llm = FakeLLM(oracle_reply)
    cache = ResponseCache(tmp_path / "cache")
    first = decompose_detailed(obs, scene.task.instruction, llm, cache=cache)
    calls = len(llm.prompts)
    again = decompose_detailed(obs, scene.task.instruction, llm, cache=cache)
    assert len(llm.prompts) == calls
    # Identical plans; only the provenance flag of each attempt says the second run was replayed.
    assert [_without_provenance(p.plan) for p in again.pairs] == [_without_provenance(p.plan) for p in first.pairs]
    assert not any(a.cached for p in first.pairs for a in p.plan.attempts)
    assert all(a.cached for p in again.pairs for a in p.plan.attempts)
    assert all(c.cached for p in again.pairs for c in p.calls)
    replay = CachedBackend(FakeLLM(["never"]), cache, mode=CacheMode.REPLAY)
    replay.name, replay.model = "fake", "scripted"
    replayed = decompose_detailed(obs, scene.task.instruction, replay).plans
    assert [_without_provenance(p) for p in replayed] == [_without_provenance(p) for p in first.plans]


def _without_provenance(plan: LocalPlan) -> dict[str, object]:
    return plan.model_dump(exclude={"attempts": {"__all__": {"cached"}}})


def test_run_suite_is_resumable_and_summarises(tmp_path: Path, bench_scenes: list[Scene]) -> None:
    llm = FakeLLM(oracle_reply)
    run_dir = tmp_path / "run"
    perceive = NoisyTruthPerception(profile="finetuned", seed=0).observe
    metrics = run_suite("bench100", llm, perceive, run_dir, limit=2)
    calls = len(llm.prompts)
    assert metrics.scenes == 2 and metrics.first_try_success == 1.0 and metrics.fallback_rate == 0.0
    assert metrics.pair_selection_exact == 1.0 and metrics.plan_equals_oracle is not None
    assert metrics.planning_s_per_scene_excluding_llm is not None
    files = sorted(p.name for p in run_dir.iterdir())
    assert files == sorted([f"{s.id}.json" for s in bench_scenes[:2]] + ["summary.json"])
    # Interrupted run: drop one scene's result; the rerun replans only that scene.
    (run_dir / f"{bench_scenes[1].id}.json").unlink()
    rerun = run_suite("bench100", llm, perceive, run_dir, limit=2)
    untimed = {"planning_s_per_scene_excluding_llm": None}
    assert replace(rerun, **untimed) == replace(metrics, **untimed) and len(llm.prompts) == calls + len(
        DecomposeResult.model_validate_json((run_dir / f"{bench_scenes[1].id}.json").read_text()).pairs)
    assert json.loads((run_dir / "summary.json").read_text())["pairs"] == metrics.pairs


def test_summary_counts_recovery_and_fallback(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation]
) -> None:
    scene = bench_scenes[2]
    bad = '{"steps":[["pick","nothing"]]}'
    count = {"n": 0}

    def flaky(prompt: str) -> str:
        count["n"] += 1
        # Every other pair is fixed on its second round; the rest never.
        return oracle_reply(prompt) if "tried plan" in prompt and count["n"] % 2 == 0 else bad

    result = decompose_detailed(bench_observations[scene.id], scene.task.instruction, FakeLLM(flaky))
    metrics = summarize([result])
    assert metrics.first_try_success == 0.0
    recovered = sum(p.plan.source is PlanSource.LLM for p in result.pairs)
    assert metrics.recovery_rate == round(recovered / len(result.pairs), 4)
    assert metrics.fallback_rate == round(1 - recovered / len(result.pairs), 4)
    assert metrics.llm_calls_per_pair > 1
