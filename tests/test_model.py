"""The shared data model: JSON round trips, schema export, and validation of impossible inputs."""

from __future__ import annotations

import json

import pytest
from pydantic import ValidationError

from pegboard.evaluation.association import instances_of
from pegboard.model import (
    ARTIFACTS,
    SEMANTIC_GROUPS,
    CheckReport,
    ComponentState,
    EndEffector,
    GlobalPlan,
    LocalPlan,
    Observation,
    Pose,
    Scene,
    Suite,
    WorldState,
)
from pegboard.perception import NoisyTruthPerception
from pegboard.world import check_global_plan, global_plan, local_plan


def _samples(scene: Scene) -> list:
    obs = NoisyTruthPerception().observe(scene)
    pair = scene.goal_pairs[0]
    lp = local_plan(scene, pair)
    gp = global_plan(scene)
    instance_of = instances_of(obs, scene)
    inst = obs.instance(instance_of[pair.male])
    ws = WorldState(
        pair_id=pair.id,
        pair_type=pair.type.value,
        male=ComponentState(
            id=inst.id,
            category=inst.category.value,
            shape="circle",
            pose=inst.pose,
            states={g: inst.label(g) for g in inst.groups},
        ),
        female=ComponentState(id=pair.female, category="hole", shape="circle", pose=Pose()),
        end_effector=EndEffector(),
        goal=f"insert {pair.male} into {pair.female}",
    )
    return [scene, obs, lp, gp, check_global_plan(scene, gp), ws]


@pytest.mark.parametrize("scene_index", [0, 50, 80, 99])
def test_every_artifact_round_trips_through_json(bench100: Suite, scene_index: int) -> None:
    for model in _samples(bench100.scenes[scene_index]):
        text = model.model_dump_json()
        again = type(model).model_validate_json(text)
        assert again == model
        assert again.model_dump_json() == text


def test_suite_round_trips(train_suite: Suite) -> None:
    assert Suite.model_validate_json(train_suite.model_dump_json()) == train_suite


@pytest.mark.parametrize("name", sorted(ARTIFACTS))
def test_schema_export(name: str) -> None:
    schema = ARTIFACTS[name].model_json_schema()
    assert schema["type"] == "object"
    json.dumps(schema)
    assert "schema_version" in schema["properties"]


def test_every_artifact_carries_schema_version(bench100: Suite) -> None:
    for model in _samples(bench100.scenes[0]):
        assert json.loads(model.model_dump_json())["schema_version"] == 1


def test_future_schema_version_is_rejected(s0_ref_scene: Scene) -> None:
    data = json.loads(s0_ref_scene.model_dump_json())
    data["schema_version"] = 99
    with pytest.raises(ValidationError, match="schema_version"):
        Scene.model_validate(data)


def _scene_dict(scene: Scene) -> dict:
    return json.loads(scene.model_dump_json())


def test_part_resting_on_itself_is_rejected(s0_ref_scene: Scene) -> None:
    data = _scene_dict(s0_ref_scene)
    data["parts"][0]["rests_on"] = data["parts"][0]["id"]
    data["parts"][0]["rest_relation"] = "stacked"
    with pytest.raises(ValidationError, match="cannot rest on itself"):
        Scene.model_validate(data)


def test_two_parts_in_gripper_is_rejected(s0_ref_scene: Scene) -> None:
    data = _scene_dict(s0_ref_scene)
    movable = [p for p in data["parts"] if p["kind"] in ("peg", "gear")]
    extra = dict(movable[0], id="peg_extra")
    data["parts"].append(extra)
    for p in data["parts"]:
        if p["id"] in (movable[0]["id"], "peg_extra"):
            p["in_gripper"] = True
    with pytest.raises(ValidationError, match="cannot hold two parts"):
        Scene.model_validate(data)


def test_support_cycle_is_rejected(bench100: Suite) -> None:
    scene = next(s for s in bench100.scenes if any(p.rests_on for p in s.parts))
    data = _scene_dict(scene)
    upper = next(p for p in data["parts"] if p["rests_on"])
    lower = next(p for p in data["parts"] if p["id"] == upper["rests_on"])
    if lower["kind"] not in ("peg", "gear"):
        lower["kind"], lower["shape"] = "gear", "spur_gear"
    lower["rests_on"], lower["rest_relation"] = upper["id"], "stacked"
    with pytest.raises(ValidationError, match="cycle"):
        Scene.model_validate(data)


def test_unknown_field_is_rejected(s0_ref_scene: Scene) -> None:
    data = _scene_dict(s0_ref_scene)
    data["parts"][0]["colour"] = "red"
    with pytest.raises(ValidationError, match="colour"):
        Scene.model_validate(data)


def test_cyclic_local_plan_is_rejected() -> None:
    with pytest.raises(ValidationError, match=r"cycle a -> b -> a"):
        LocalPlan(
            pair_id="p1",
            nodes=[{"id": "a", "action": "localize", "target": "x"}, {"id": "b", "action": "pick", "target": "x"}],
            edges=[("a", "b"), ("b", "a")],
        )


def test_observation_groups_must_follow_registry_order(s0_ref_scene: Scene) -> None:
    obs = NoisyTruthPerception().observe(s0_ref_scene)
    data = json.loads(obs.model_dump_json())
    inst = next(i for i in data["instances"] if i["category"] == "peg")
    vis = inst["groups"]["visibility"]
    inst["groups"]["visibility"] = dict(reversed(list(vis.items())))
    with pytest.raises(ValidationError, match="in that order"):
        Observation.model_validate(data)
    inst["groups"]["visibility"] = {"visible": 0.7, "occluded": 0.7}
    with pytest.raises(ValidationError, match="sum to"):
        Observation.model_validate(data)


def test_semantic_groups_cover_table_one() -> None:
    assert {"visibility", "graspable", "gear_shaft_exist", "rotation", "occupancy"} <= set(SEMANTIC_GROUPS)
    assert {"peg_identity", "hole_identity", "gear_identity", "gripper_identity"} <= set(SEMANTIC_GROUPS)


def test_global_plan_rejects_duplicate_gids(s0_ref_scene: Scene) -> None:
    gp = global_plan(s0_ref_scene)
    data = json.loads(gp.model_dump_json())
    data["steps"][1]["gid"] = data["steps"][0]["gid"]
    with pytest.raises(ValidationError, match="duplicate global step ids"):
        GlobalPlan.model_validate(data)


def test_check_report_counts_unmet(s0_ref_scene: Scene) -> None:
    gp = global_plan(s0_ref_scene)
    report = CheckReport.model_validate_json(check_global_plan(s0_ref_scene, gp).model_dump_json())
    assert report.unmet_count == 0 and report.executable
