"""Stage D end to end with scripted models: decompose(), the response cache, the resumable suite run."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

from pegboard.evaluation.association import translate_step
from pegboard.llm import CachedBackend, CacheMode, ResponseCache
from pegboard.model import BASIC_ACTIONS, LocalPlan, Observation, PlanSource, Scene, TaskMode
from pegboard.model.decompose import DecomposeResult
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.decompose import decompose, decompose_detailed
from pegboard.planning.decompose.commands import format_result, plan_scene, run_suite
from pegboard.planning.decompose.metrics import summarize
from pegboard.world import dry_run, is_misaligned, local_plan
from pegboard.world.goals import assign_goals, goal_spec

from .conftest import FakeLLM, oracle_reply, scene_ids


def test_decompose_returns_one_local_plan_per_selected_pair(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation], oracle_llm: FakeLLM
) -> None:
    scene = bench_scenes[0]
    obs = bench_observations[scene.id]
    plans = decompose(obs, scene.task.instruction, oracle_llm)
    assert all(isinstance(p, LocalPlan) and p.source is PlanSource.LLM for p in plans)
    ids = scene_ids(obs, scene)
    assert {(ids[p.nodes[-1].target], ids[str(p.nodes[-1].params["into"])]) for p in plans} == {
        (g.male, g.female) for g in scene.goal_pairs}
    assert all(p.pair_id not in {g.id for g in scene.pairs} for p in plans)  # perception's ids, not the scene's
    for plan in plans:
        assert all(step.action in BASIC_ACTIONS for step in plan.nodes)
        assert LocalPlan.model_validate_json(plan.model_dump_json()) == plan


def test_gear_on_gear_prerequisite_and_oracle_agreement(
    bench_scenes: list[Scene], bench_observations: dict[str, Observation], oracle_llm: FakeLLM
) -> None:
    # Dependent scenes: a gear goes onto a hub gear that another selected pair mounts first.
    checked = 0
    for scene in [s for s in bench_scenes if s.id.startswith("b100_d")][:8]:
        obs = bench_observations[scene.id]
        ids = scene_ids(obs, scene)
        result = decompose_detailed(obs, scene.task.instruction, oracle_llm)
        spec = goal_spec(scene)
        chosen = {p.pair.id: (ids.get(p.pair.male, ""), ids.get(p.pair.female, "")) for p in result.pairs}
        # Identical parts are interchangeable: each selected pair meets a goal of its class, one-to-one.
        met = {combo for combo in assign_goals(list(chosen.values()), spec.goals, spec.catalogue).values()}
        for p in result.pairs:
            assert p.first_try
            male_cat = next(q.catalogue_id for q in scene.parts if q.id == chosen[p.pair.id][0]) if (
                chosen[p.pair.id] in met) else None
            if male_cat is None or sum(q.catalogue_id == male_cat for q in scene.parts) > 1:
                continue  # not a goal, or a male with a twin (the oracle may plan the twin, e.g. a held one)
            concrete = p.pair.model_copy(update=dict(zip(("male", "female"), chosen[p.pair.id], strict=True)))
            # The oracle may choose an interchangeable twin too: compare steps by catalogue ids.
            cat = {q.id: q.catalogue_id for q in scene.parts}
            oracle = sorted(translate_step(s, cat).describe() for s in local_plan(scene, concrete).nodes
                            if s.action in BASIC_ACTIONS)
            ours = sorted(translate_step(translate_step(s, ids), cat).describe() for s in p.plan.nodes)
            assert ours == oracle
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
        obs = bench_observations[scene.id]
        result = decompose_detailed(obs, scene.task.instruction, oracle_llm)
        if len(result.pairs) != len(scene.goal_pairs):
            continue  # perception changed the selection
        ids = scene_ids(obs, scene)
        # Prerequisite pairs first (the hub gear is mounted before a gear goes onto it): ordering across pairs
        # is stage T's job, so this test orders them by hand.
        females = {p.pair.female for p in result.pairs}
        ordered = sorted(result.pairs, key=lambda p: p.pair.male not in females)
        report = dry_run(scene, [translate_step(s, ids) for p in ordered for s in p.plan.nodes])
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
    # Scores pair selection through the evaluation's association (perception names parts its own way).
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


def test_stage_d_never_reads_the_scenes_true_task_mode(bench_scenes: list[Scene], oracle_llm: FakeLLM) -> None:
    # The mode comes from the instruction text alone: relabelling the scene's true mode changes nothing.
    scene = next(s for s in bench_scenes if s.task.mode is TaskMode.ATTRIBUTE)
    relabelled = scene.model_copy(update={"task": scene.task.model_copy(update={"mode": TaskMode.MACRO})})
    perceive = NoisyTruthPerception().observe
    a = plan_scene(scene, oracle_llm, perceive)
    b = plan_scene(relabelled, oracle_llm, perceive)
    assert a.mode is b.mode is TaskMode.ATTRIBUTE and [p.pair for p in a.pairs] == [p.pair for p in b.pairs]
