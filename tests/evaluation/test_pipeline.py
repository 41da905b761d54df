"""The pipeline runner: caching per stage, replay, ablation recomputes only downstream, resume after Ctrl-C."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from pegboard.evaluation.association import associate, translate_local_plan
from pegboard.evaluation.cache import StageCache
from pegboard.evaluation.pipeline import Pipeline, PipelineConfig, PipelineError, StageChoice, StageRegistry
from pegboard.model import LLM_FAILED, Attempt, GlobalPlan, GlobalStep, LocalPlanSet, Observation, PlanSource, Scene
from pegboard.perception import NoisyTruthPerception
from pegboard.world import local_plan


class FakeStages:
    """Test doubles: perception is the real stand-in; D replays oracle local plans of a known scene; S is the
    identity; T concatenates in pair order. Counts calls so tests can see what was recomputed."""

    def __init__(self, scene: Scene) -> None:
        self.scene = scene
        self.calls: dict[str, int] = {"P": 0, "D": 0, "S": 0, "T": 0}
        self.interrupt_s = False
        self.llm_down = False

    def p(self, scene: Scene, **options: Any) -> Observation:
        self.calls["P"] += 1
        return NoisyTruthPerception(**options).observe(scene)

    def d(self, observation: Observation, instruction: str, **_: Any) -> LocalPlanSet:
        self.calls["D"] += 1
        # A planner speaks perception's instance ids: the oracle's plans, renamed into them.
        to_instance = {part: inst for inst, part in associate(observation, self.scene).items()}
        plans = [translate_local_plan(local_plan(self.scene, p), to_instance) for p in self.scene.goal_pairs]
        if self.llm_down:  # what stage D records when the backend never answered: a fallback after a failed round
            failed = Attempt(index=1, fail=[f"FAIL: Output malformed: {LLM_FAILED}: connection reset"])
            plans = [p.model_copy(update={"source": PlanSource.FALLBACK, "attempts": [failed]}) for p in plans]
        return LocalPlanSet(scene_id=observation.scene_id, stage="D", plans=plans)

    def s(self, plans: LocalPlanSet, observation: Observation, **_: Any) -> LocalPlanSet:
        self.calls["S"] += 1
        if self.interrupt_s:
            raise KeyboardInterrupt
        return plans.model_copy(update={"stage": "S"})

    def t(self, plans: LocalPlanSet, observation: Observation, *, fail: bool = False, **_: Any) -> GlobalPlan:
        self.calls["T"] += 1
        if fail:
            raise PipelineError("cycle p1::v1 -> p1::v2 -> p1::v1")
        steps = [
            GlobalStep(gid=f"{lp.pair_id}::{n.id}", pair_id=lp.pair_id, step=n) for lp in plans.plans for n in lp.nodes
        ]
        return GlobalPlan(scene_id=observation.scene_id, planner="fake-concat", steps=steps)


def _pipeline(fakes: FakeStages, cache_dir: Path, **topo_options: Any) -> Pipeline:
    registry = StageRegistry()
    for stage, fn in (("P", fakes.p), ("D", fakes.d), ("S", fakes.s), ("T", fakes.t)):
        registry.register(stage, "fake", fn)
    config = PipelineConfig(
        perception=StageChoice("fake", {"profile": "finetuned", "seed": 0}),
        decompose=StageChoice("fake"),
        augment=StageChoice("fake"),
        topo=StageChoice("fake", topo_options),
    )
    return Pipeline(config, registry, StageCache(cache_dir))


def test_second_run_replays_every_stage(tmp_path: Path, s0_ref_scene: Scene) -> None:
    fakes = FakeStages(s0_ref_scene)
    first = _pipeline(fakes, tmp_path).run(s0_ref_scene, run_dir=tmp_path / "run")
    # The plan names instance ids; the dry run on the truth goes through the association.
    assert first.global_plan is not None and all(
        s.step.target not in {p.id for p in s0_ref_scene.parts} for s in first.global_plan.steps)
    assert first.report is not None and first.report.executable
    assert not any(first.replayed.values())
    second = _pipeline(fakes, tmp_path).run(s0_ref_scene)
    assert all(second.replayed.values())
    assert second.global_plan == first.global_plan
    assert fakes.calls == {"P": 1, "D": 1, "S": 1, "T": 1}
    assert {p.name for p in (tmp_path / "run").iterdir()} == {
        "observation.json",
        "local_plans.json",
        "augmented.json",
        "global_plan.json",
        "check.json",
    }


def test_ablating_one_stage_recomputes_only_that_stage(tmp_path: Path, s0_ref_scene: Scene) -> None:
    fakes = FakeStages(s0_ref_scene)
    _pipeline(fakes, tmp_path).run(s0_ref_scene)
    result = _pipeline(fakes, tmp_path, variant="w.o. prune").run(s0_ref_scene)
    assert result.replayed == {"P": True, "D": True, "S": True, "T": False}
    assert fakes.calls["T"] == 2 and fakes.calls["D"] == 1


def test_interrupted_run_resumes_from_finished_stages(tmp_path: Path, s0_ref_scene: Scene) -> None:
    fakes = FakeStages(s0_ref_scene)
    fakes.interrupt_s = True
    with pytest.raises(KeyboardInterrupt):
        _pipeline(fakes, tmp_path).run(s0_ref_scene)
    fakes.interrupt_s = False
    result = _pipeline(fakes, tmp_path).run(s0_ref_scene)
    assert result.replayed["P"] and result.replayed["D"] and not result.replayed["S"]
    assert fakes.calls["D"] == 1


def test_topo_failure_is_recorded_not_raised(tmp_path: Path, s0_ref_scene: Scene) -> None:
    fakes = FakeStages(s0_ref_scene)
    result = _pipeline(fakes, tmp_path, fail=True).run(s0_ref_scene)
    assert result.global_plan is None and result.error is not None and "cycle" in result.error


def test_unknown_backend_names_the_known_ones(tmp_path: Path) -> None:
    registry = StageRegistry()
    registry.register("T", "topo", "pegboard.world:global_plan")
    with pytest.raises(PipelineError, match="known: topo"):
        registry.resolve("T", "nope")
    assert registry.resolve("T", "topo").__name__ == "global_plan"


def test_no_llm_and_oracle_rows_of_stage_d(tmp_path: Path) -> None:
    from pegboard.evaluation.stages import c0_config, default_registry
    from pegboard.model import PlanSource
    from pegboard.scenes import load_suite

    scene = next(s for s in load_suite("dev").scenes if s.held_part is not None)
    c0 = c0_config()
    registry = default_registry()
    results = {}
    for name in ("fallback-only", "oracle"):
        cfg = PipelineConfig(c0.perception, StageChoice(name), c0.augment, c0.topo)
        results[name] = Pipeline(cfg, registry, StageCache(tmp_path / name)).run(scene)
    fallback, oracle = results["fallback-only"], results["oracle"]
    # No language model: every pair gets the canonical four-step FallbackPlan, whatever the state.
    assert all(p.source is PlanSource.FALLBACK and [n.action.value for n in p.nodes]
               == ["localize", "localize", "pick", "insert"] for p in fallback.local_plans.plans)
    # The oracle row reads the truth (and only it is given the scene): basic steps of the oracle's plans, in
    # perception's ids.
    assert registry.reads_truth("D", "oracle") and not registry.reads_truth("D", "fallback-only")
    assert all(p.source is PlanSource.ORACLE for p in oracle.local_plans.plans)
    ids = {i.id for i in oracle.observation.instances}
    assert all(n.target in ids for p in oracle.local_plans.plans for n in p.nodes)
    assert len(oracle.local_plans.plans) == len(scene.goal_pairs)


def test_local_plans_made_while_the_language_model_was_down_are_not_cached(tmp_path: Path, s0_ref_scene: Scene) -> None:
    fakes = FakeStages(s0_ref_scene)
    fakes.llm_down = True
    _pipeline(fakes, tmp_path).run(s0_ref_scene)
    fakes.llm_down = False
    again = _pipeline(fakes, tmp_path).run(s0_ref_scene)
    # The endpoint is back: stage D is asked again (and so are the stages after it), P replays.
    assert fakes.calls["D"] == 2 and fakes.calls["S"] == 2 and again.replayed["P"] and not again.replayed["D"]
    _pipeline(fakes, tmp_path).run(s0_ref_scene)
    assert fakes.calls["D"] == 2  # an answered run is cached as usual
