"""Baseline C2: PDDL generated from the action table, solved by Fast Downward, validated by unified-planning."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from pegboard.evaluation.association import associate, translate_global_plan
from pegboard.io import InputError
from pegboard.model import ActionName, Observation, PlanStep, Scene, Suite
from pegboard.perception.oracle import oracle_observation
from pegboard.scenes import load_suite
from pegboard.world.checker import check_global_plan, simulate
from pegboard.world.oracle import global_plan
from pegboard.world.tokens import tok

pytest.importorskip("unified_planning", reason="C2 needs unified-planning")
pytest.importorskip("up_fast_downward", reason="C2 needs up-fast-downward")

from pegboard.baselines import pddl  # noqa: E402  (after the skips: it imports unified-planning)

ROUND_TRIP_SCENES = ("dev_i01", "dev_i02", "dev_i05")
"""Small dev scenes: one plain, two with a blocker to remove and twins the oracle may swap in."""


@pytest.fixture(scope="module")
def dev_suite() -> Suite:
    return load_suite("dev")


def _scene(suite: Suite, scene_id: str) -> Scene:
    return next(s for s in suite.scenes if s.id == scene_id)


def _blocked_scene(suite: Suite) -> Scene:
    """A small train scene whose oracle plan must remove a blocker (stacking across pairs)."""
    for scene in suite.scenes:
        steps = global_plan(scene).steps
        if len(steps) <= 12 and any(s.step.action is ActionName.REMOVE for s in steps):
            return scene
    raise AssertionError("no small train scene with a remove step")


@pytest.mark.parametrize("scene_id", ROUND_TRIP_SCENES)
def test_oracle_plan_validates_under_the_exported_pddl(dev_suite: Suite, scene_id: str) -> None:
    """Round trip: export the truth's domain/problem as PDDL text, read it back, and the oracle plan is valid."""
    scene = _scene(dev_suite, scene_id)
    steps = [s.step for s in global_plan(scene).steps]
    model = pddl.model_for(scene)
    domain, problem_text = pddl.export_pddl(scene)
    parsed = pddl.read_pddl(domain, problem_text)
    plan = pddl.up_plan_from_steps(steps, model, parsed)
    ok, reason = pddl.validate(model, plan, parsed)
    assert ok, reason
    # The same plan cut short misses the goal: the validator really checks it.
    ok_short, _ = pddl.validate(model, pddl.up_plan_from_steps(steps[:-1], model, parsed), parsed)
    assert not ok_short


def test_guarded_clear_is_a_conditional_effect_and_the_validator_honours_it(train_suite: Suite) -> None:
    """The remove/pick of a blocker adds clear only when nothing else covers: skipping the remove is invalid."""
    scene = next(s for s in train_suite.scenes
                 if any(st.step.action is ActionName.REMOVE for st in global_plan(s).steps))
    steps = [s.step for s in global_plan(scene).steps]
    model = pddl.model_for(scene)
    domain, _ = pddl.export_pddl(scene)
    assert "(when" in domain and "(forall" in domain and "(exists" in domain
    without_remove = [s for s in steps if s.action is not ActionName.REMOVE]
    ok, _ = pddl.validate(model, pddl.up_plan_from_steps(without_remove, model))
    assert not ok
    assert pddl.validate(model, pddl.up_plan_from_steps(steps, model))[0]


def test_domain_is_generated_from_the_action_table() -> None:
    """Every action of the table is in the complete domain with its preconditions' predicates."""
    scene = load_suite("s0_ref").scenes[0]
    domain, _ = pddl.export_pddl(scene)
    for name, schema in pddl.ACTION_TABLE.items():
        assert f"(:action {name.value}" in domain
        for tpl in schema.pre:
            assert f"({tpl.key}" in domain


def test_plan_pddl_on_a_small_scene_is_executable(train_suite: Suite) -> None:
    scene = _blocked_scene(train_suite)
    obs = oracle_observation(scene)
    for engine in pddl.ENGINES:
        result = pddl.plan_pddl(obs, scene.task.instruction, engine=engine)
        assert result.solved and result.plan is not None, result.status
        assert result.plan.planner == f"c2-{engine}"
        assert result.valid is True, result.validation_reason
        assert all("::" in s.gid and s.gid.split("::")[0] == s.pair_id for s in result.plan.steps)
        report = check_global_plan(scene, translate_global_plan(result.plan, associate(obs, scene)))
        assert report.executable, report.unmet
        assert any(s.step.action is ActionName.REMOVE for s in result.plan.steps)
    optimal = pddl.plan_pddl(obs, scene.task.instruction, engine="astar-lmcut")
    assert optimal.status == "SOLVED_OPTIMALLY"
    assert optimal.plan is not None and len(optimal.plan.steps) >= len(global_plan(scene).steps)


def test_paper_variant_drops_cross_pair_stacking(train_suite: Suite) -> None:
    scene = _blocked_scene(train_suite)
    domain, problem = pddl.export_pddl(scene, variant="paper")
    assert pddl.PAPER_DROPPED_FLUENTS == frozenset({"on"})
    assert "(on " not in domain and "(on " not in problem
    assert "(:action remove" not in domain
    assert "(when" not in domain and "(exists" not in domain
    # The complete model has all of them.
    full, _ = pddl.export_pddl(scene)
    assert "(on ?" in full and "(:action remove" in full
    # The paper model believes the blocked part clear, plans past the blocker, and fails on the truth.
    obs = oracle_observation(scene)
    result = pddl.plan_pddl(obs, scene.task.instruction, engine="lama-first", variant="paper")
    assert result.plan is not None and result.valid
    report = check_global_plan(scene, translate_global_plan(result.plan, associate(obs, scene)))
    assert not report.executable


def test_validator_and_dry_run_agree_on_the_plan(train_suite: Suite) -> None:
    """pegboard's dry run on the problem's own initial state agrees with unified-planning's validator."""
    scene = _blocked_scene(train_suite)
    obs = oracle_observation(scene)
    model = pddl.model_for(obs, instruction=scene.task.instruction)
    plan, _, _ = pddl.solve_model(model, engine="lama-first")
    assert plan is not None
    steps = pddl.steps_from_up_plan(plan, model)
    for cut in (len(steps), len(steps) - 1, 1):
        up_ok, _ = pddl.validate(model, pddl.up_plan_from_steps(steps[:cut], model))
        trace = simulate(steps[:cut], model.state, model.kinds)
        dry_ok = not any(o.missing or o.error for o in trace) and all(
            tok("inserted", p.male, p.female) in trace.final_state for p in model.goals)
        assert up_ok == dry_ok


def test_ground_compilation_has_no_conditional_effects(train_suite: Suite) -> None:
    scene = _blocked_scene(train_suite)
    model = pddl.model_for(oracle_observation(scene), instruction=scene.task.instruction)
    ground = pddl.ground_model(model)
    assert ground.problem.actions
    assert all(not a.parameters and not a.conditional_effects for a in ground.problem.actions)
    actions = {s.action for s in ground.steps.values()}
    assert actions >= set(ActionName) - {ActionName.ALIGN}
    # align needs misaligned(f), which no action adds: it is grounded only when some hole starts misaligned.
    assert (ActionName.ALIGN in actions) == any(t.key == "misaligned" for t in model.state)
    # remove is grounded only for the blockers that rest on something at the start (on is never added).
    removes = {(s.target, s.params["blocker"]) for s in ground.steps.values() if s.action is ActionName.REMOVE}
    assert removes == {(t.args[1], t.args[0]) for t in model.state if t.key == "on"}


def test_observation_with_no_selectable_pair_is_a_clear_error(dev_suite: Suite) -> None:
    scene = _scene(dev_suite, "dev_i01")
    obs = oracle_observation(scene)
    holes_only = Observation.model_validate(
        {**obs.model_dump(), "instances": [i.model_dump() for i in obs.instances if i.category.value != "peg"]})
    with pytest.raises(pddl.PddlInputError, match=obs.scene_id):
        pddl.plan_pddl(holes_only, scene.task.instruction)
    with pytest.raises(pddl.PddlInputError, match="instruction"):
        pddl.export_pddl(obs)


def test_unknown_engine_and_variant_are_named(dev_suite: Suite) -> None:
    obs = oracle_observation(_scene(dev_suite, "dev_i01"))
    with pytest.raises(pddl.PddlInputError, match="bogus"):
        pddl.plan_pddl(obs, "complete the assembly", engine="bogus")
    with pytest.raises(pddl.PddlInputError, match="weird"):
        pddl.export_pddl(obs, instruction="complete the assembly", variant="weird")


def test_steps_round_trip_through_up_plans(dev_suite: Suite) -> None:
    scene = _scene(dev_suite, "dev_i02")
    model = pddl.model_for(scene)
    steps = [s.step for s in global_plan(scene).steps]
    back = pddl.steps_from_up_plan(pddl.up_plan_from_steps(steps, model), model)
    assert [(s.action, s.target, s.params) for s in back] == [(s.action, s.target, s.params) for s in steps]
    with pytest.raises(pddl.PddlInputError, match="nope"):
        pddl.up_plan_from_steps([PlanStep(id="x", action=ActionName.LOCALIZE, target="nope")], model)


def test_export_pddl_files(dev_suite: Suite, tmp_path: Path) -> None:
    scene = _scene(dev_suite, "dev_i01")
    src = tmp_path / "scene.json"
    src.write_text(scene.model_dump_json(), encoding="utf-8")
    paths = pddl.export_pddl_files(src, tmp_path / "out", None)
    assert [p.name for p in paths] == ["domain.pddl", "problem.pddl"]
    assert "(:action insert" in paths[0].read_text(encoding="utf-8")
    obs_path = tmp_path / "obs.json"
    obs_path.write_text(oracle_observation(scene).model_dump_json(), encoding="utf-8")
    paths = pddl.export_pddl_files(obs_path, tmp_path / "out2", scene.task.instruction)
    assert "(:goal" in paths[1].read_text(encoding="utf-8")
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"neither": 1}), encoding="utf-8")
    with pytest.raises(InputError, match="bad.json"):
        pddl.export_pddl_files(bad, tmp_path / "out3", None)
