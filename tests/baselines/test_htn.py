"""Baseline C1 (HTN on GTPyhop): plans the dry run accepts on small scenes of every pair type, the supportive
actions where the scene needs them, bounded failure, and no GTPyhop global state leaking between calls."""

from __future__ import annotations

import pytest

from pegboard.baselines.htn import FAIL_BUDGET, FAIL_UNCLEARABLE, PLANNER_NAME, HtnResult, plan_htn
from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.model import ActionName, Observation, PairType, Scene
from pegboard.perception import NoisyTruthPerception
from pegboard.perception.oracle import oracle_observation
from pegboard.planning.decompose.pairs import PairSelectionError, select_pairs
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan

gtpyhop = pytest.importorskip("gtpyhop", reason="baseline C1 needs GTPyhop")


@pytest.fixture(scope="module")
def scenes() -> dict[str, Scene]:
    """Train and dev scenes by id (never a frozen reporting suite)."""
    return {s.id: s for name in ("train", "dev") for s in load_suite(name).scenes}


def _executable(scene: Scene, observation: Observation, result: HtnResult) -> bool:
    assert result.success and result.plan is not None, result.reason
    plan = translate_global_plan(result.plan, associate(observation, scene))
    report = check_global_plan(scene, plan)
    assert not report.unmet, report.unmet
    return report.executable


def _calls(result: HtnResult, action: ActionName) -> list[str]:
    assert result.plan is not None
    return [s.step.describe() for s in result.plan.steps if s.step.action is action]


@pytest.mark.parametrize(
    ("scene_id", "pair_type"),
    [
        ("train_base01", PairType.CIRCLE_PEG_IN_HOLE),
        ("train_var05", PairType.HEXAGON_PEG_IN_HOLE),
        ("train_var21", PairType.GEAR_ON_SHAFT),
        ("train_var01", PairType.GEAR_ON_GEAR),
    ],
)
def test_each_pair_type_gets_an_executable_plan(scenes: dict[str, Scene], scene_id: str, pair_type: PairType) -> None:
    scene = scenes[scene_id]
    assert {p.type for p in scene.pairs} == {pair_type}
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert result.plan is not None and result.plan.planner == PLANNER_NAME
    pair_ids = {p.id for p in select_pairs(obs, scene.task.instruction)}
    assert {s.pair_id for s in result.plan.steps} == pair_ids
    # gids are <pair_id>::<n>, n counting the pair's steps from 1
    for pid in pair_ids:
        gids = [s.gid for s in result.plan.steps if s.pair_id == pid]
        assert gids == [f"{pid}::{n}" for n in range(1, len(gids) + 1)]
    assert _calls(result, ActionName.INSERT)


def test_noisy_perception_plan_is_executable_on_the_truth(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_i04"]  # four pairs of all three families
    obs = NoisyTruthPerception(profile="finetuned", seed=0).observe(scene)
    assert _executable(scene, obs, plan_htn(obs, scene.task.instruction))


def test_stacked_blocker_is_removed_before_the_insert(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_var07"]  # gear_1 rests on hole_1
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    steps = [s.step.describe() for s in result.plan.steps] if result.plan else []
    assert steps.index("remove(hole_1, blocker=gear_1)") < steps.index("insert(peg_1, into=hole_1)")


def _two_high(base: Scene) -> Scene:
    """train_var07 (gear_1 on hole_1) with a peg_9 resting on gear_1."""
    gear = next(p for p in base.parts if p.id == "gear_1")
    peg = next(p for p in base.parts if p.id == "peg_1")
    top = peg.model_copy(update={"id": "peg_9", "rests_on": "gear_1", "rest_relation": gear.rest_relation,
                                 "pose": gear.pose.model_copy(update={"z_m": gear.pose.z_m + 0.02})})
    scene = base.model_copy(update={"parts": [*base.parts[:-1], top, base.parts[-1]]})
    return Scene.model_validate(scene.model_dump())


def test_blockers_stacked_two_high_are_removed_top_first(scenes: dict[str, Scene]) -> None:
    scene = _two_high(scenes["train_var07"])
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert _calls(result, ActionName.REMOVE) == ["remove(gear_1, blocker=peg_9)", "remove(hole_1, blocker=gear_1)"]


def test_held_distractor_is_released(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_var10"]  # the gripper holds gear_1, the task is peg_1 into hole_1
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert result.plan is not None and result.plan.steps[0].step.describe() == "release(gear_1)"


def test_held_male_is_kept_not_released(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_d01"]  # the gripper holds gear_3, the male of one of the pairs
    obs = oracle_observation(scene)
    assert any(p.male == "gear_3" for p in select_pairs(obs, scene.task.instruction))
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert "release(gear_3)" not in _calls(result, ActionName.RELEASE)
    assert "pick(gear_3)" not in _calls(result, ActionName.PICK)


def test_held_twin_of_the_male_is_inserted_instead(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_var06"]  # the gripper holds gear_2, identical to the pair's male gear_1
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert result.plan is not None
    assert [s.step.describe() for s in result.plan.steps] == ["localize(shaft_1)", "insert(gear_2, into=shaft_1)"]


def test_held_male_with_a_blocked_female_goes_into_an_identical_free_one(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_d04"]  # holds peg_4, whose hole_4 has gear_1 on it; hole_2 is identical and free
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert "insert(peg_4, into=hole_2)" in _calls(result, ActionName.INSERT)
    assert not _calls(result, ActionName.RELEASE)


def test_blocker_identical_to_a_male_is_assembled_instead_of_removed(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_i16"]  # peg_3 (a distractor identical to peg_1) rests on hole_2
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert "insert(peg_3, into=hole_1)" in _calls(result, ActionName.INSERT)
    assert not _calls(result, ActionName.REMOVE)


def test_misaligned_hole_is_aligned_with_the_male_in_hand(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_var04"]
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    steps = [s.step.describe() for s in result.plan.steps] if result.plan else []
    assert steps.index("pick(peg_1)") < steps.index("align(hole_1)") < steps.index("insert(peg_1, into=hole_1)")


def test_loose_hub_gear_is_mounted_before_the_gear_on_it(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_d02"]  # gear chain: gear_4 is a loose hub gear
    obs = oracle_observation(scene)
    result = plan_htn(obs, scene.task.instruction)
    assert _executable(scene, obs, result)
    assert result.plan is not None
    inserts = [(s.step.target, s.step.params["into"]) for s in result.plan.steps if s.step.action is ActionName.INSERT]
    mount = next(i for i, (m, _) in enumerate(inserts) if m == "gear_4")
    onto = next(i for i, (_, f) in enumerate(inserts) if f == "gear_4")
    assert mount < onto


def test_no_gtpyhop_state_leaks_between_calls(scenes: dict[str, Scene]) -> None:
    main = gtpyhop.main
    before = (gtpyhop.get_current_domain(), len(main._domains), main.verbose, main._current_seek_plan,
              main._global_logger)
    a_scene, b_scene = scenes["dev_i02"], scenes["train_var10"]
    a_obs, b_obs = oracle_observation(a_scene), oracle_observation(b_scene)
    first = plan_htn(a_obs, a_scene.task.instruction)
    other = plan_htn(b_obs, b_scene.task.instruction)
    again = plan_htn(a_obs, a_scene.task.instruction)
    assert first.plan is not None and again.plan is not None and other.plan is not None
    assert again.plan.steps == first.plan.steps
    assert other.plan.scene_id == b_scene.id and {s.pair_id for s in other.plan.steps}.isdisjoint(
        {s.pair_id for s in first.plan.steps} - {s.pair_id for s in other.plan.steps}
    )
    assert other.plan.steps == plan_htn(b_obs, b_scene.task.instruction).plan.steps  # type: ignore[union-attr]
    after = (gtpyhop.get_current_domain(), len(main._domains), main.verbose, main._current_seek_plan,
             main._global_logger)
    assert after[0] is before[0] and after[1:4] == before[1:4] and after[4] is before[4]


def test_instruction_that_selects_nothing_is_a_clear_error(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_base01"]  # one circle peg-in-hole pair
    with pytest.raises(PairSelectionError, match="selects no assembly pair"):
        plan_htn(oracle_observation(scene), "gear-on-gear")


def test_occluded_part_with_no_perceived_blocker_fails_with_a_reason(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_var07"]
    obs = oracle_observation(scene)
    # Perception misses the rests-on relation: hole_1 is seen occluded but nothing is seen on it.
    instances = [i.model_copy(update={"rests_on": None}) if i.id == "gear_1" else i for i in obs.instances]
    result = plan_htn(obs.model_copy(update={"instances": instances}), scene.task.instruction)
    assert not result.success and result.plan is None
    assert result.failure == FAIL_UNCLEARABLE and result.reason is not None and "hole_1" in result.reason


def test_unclearable_blocker_under_a_blocker_is_refused_before_any_search(scenes: dict[str, Scene]) -> None:
    scene = _two_high(scenes["train_var07"])
    obs = oracle_observation(scene)
    instances = [i.model_copy(update={"rests_on": None}) if i.id == "peg_9" else i for i in obs.instances]
    result = plan_htn(obs.model_copy(update={"instances": instances}), scene.task.instruction)
    assert not result.success and result.failure == FAIL_UNCLEARABLE
    assert result.reason is not None and "gear_1" in result.reason
    assert result.nodes <= 3  # refused by assemble_all's preconditions, not by exhausting the pair orders


def test_node_budget_bounds_the_search(scenes: dict[str, Scene]) -> None:
    scene = scenes["dev_i02"]
    result = plan_htn(oracle_observation(scene), scene.task.instruction, max_nodes=20)
    assert not result.success and result.failure == FAIL_BUDGET
    assert result.nodes == 21


def test_non_positive_budget_is_rejected(scenes: dict[str, Scene]) -> None:
    scene = scenes["train_base01"]
    with pytest.raises(ValueError, match="budgets must be positive"):
        plan_htn(oracle_observation(scene), scene.task.instruction, max_seconds=0)
