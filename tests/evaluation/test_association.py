"""Evaluation-side data association: instance ids -> scene part ids, and plans translated through it."""

from __future__ import annotations

import random

from pegboard.evaluation.association import (
    associate,
    translate_global_plan,
    translate_local_plan,
    translate_local_plan_set,
)
from pegboard.model import LocalPlanSet, Observation, Pose, Suite
from pegboard.perception import NoisyTruthPerception, oracle_observation
from pegboard.world import check_global_plan, global_plan, local_plan


def _disguised(obs: Observation, seed: int) -> tuple[Observation, dict[str, str]]:
    """The noise-free observation in a shuffled order under fresh ids; returns it and fresh id -> part id."""
    rng = random.Random(seed)
    instances = list(obs.instances)
    rng.shuffle(instances)
    fresh = {inst.id: f"det_{n}" for n, inst in enumerate(instances)}
    renamed = [
        i.model_copy(update={"id": fresh[i.id], "rests_on": fresh.get(i.rests_on or ""),
                             "mounted_on": fresh.get(i.mounted_on or "")})
        for i in instances
    ]
    return obs.model_copy(update={"instances": renamed}), {v: k for k, v in fresh.items()}


def test_association_recovers_the_identity_on_noise_free_observations(bench100: Suite) -> None:
    for k, scene in enumerate(bench100.scenes):
        obs, truth = _disguised(oracle_observation(scene), k)
        assert associate(obs, scene) == truth, scene.id


def test_association_of_the_stand_in_is_complete_and_geometrically_right(bench100: Suite) -> None:
    for scene in bench100.scenes:
        obs = NoisyTruthPerception(seed=0).observe(scene)
        mapping = associate(obs, scene)
        assert sorted(mapping.values()) == sorted(p.id for p in scene.parts), scene.id
        for inst_id, part_id in mapping.items():
            inst, part = obs.instance(inst_id), scene.part(part_id)
            assert abs(inst.pose.x_m - part.pose.x_m) < 0.006 and abs(inst.pose.y_m - part.pose.y_m) < 0.006
            if inst.size_mm is not None:
                assert abs(inst.size_mm - part.nominal_mm) < 1.0


def test_far_or_incompatible_instances_stay_unmatched(bench100: Suite) -> None:
    scene = bench100.scenes[0]
    obs = oracle_observation(scene)
    ghost = obs.instances[0].model_copy(update={"id": "ghost", "pose": Pose(x_m=5.0, y_m=5.0)})
    mapping = associate(obs.model_copy(update={"instances": [*obs.instances, ghost]}), scene)
    assert "ghost" not in mapping and len(mapping) == len(scene.parts)


def test_plans_translate_to_scene_ids_and_unknown_ids_stay(bench100: Suite) -> None:
    scene = bench100.scenes[5]
    obs = NoisyTruthPerception(seed=0).observe(scene)
    to_scene = associate(obs, scene)
    to_inst = {p: i for i, p in to_scene.items()}
    plan = global_plan(scene)
    in_inst = translate_global_plan(plan, to_inst)
    assert {s.step.target for s in in_inst.steps} <= set(to_scene)
    assert not check_global_plan(scene, in_inst).executable  # instance ids are no scene part ids
    back = translate_global_plan(in_inst, to_scene)
    assert back == plan and check_global_plan(scene, back).executable
    unknown = in_inst.steps[0].step.target
    partial = translate_global_plan(in_inst, {k: v for k, v in to_scene.items() if k != unknown})
    assert partial.steps[0].step.target == unknown
    report = check_global_plan(scene, partial)
    assert not report.executable and report.errors  # the unknown id is reported, not silently dropped
    local = local_plan(scene, scene.goal_pairs[0])
    assert translate_local_plan(translate_local_plan(local, to_inst), to_scene) == local
    lps = LocalPlanSet(scene_id=scene.id, stage="D", plans=[translate_local_plan(local, to_inst)])
    assert translate_local_plan_set(lps, to_scene).plans == [local]
