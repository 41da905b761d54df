"""The action table and the dry-run checker: the semantics of Table II, checked on hand-built cases."""

from __future__ import annotations

import pytest

from pegboard.model import ActionName, Pair, PartKind, PlanStep, Scene, Suite, Variant
from pegboard.world import ACTION_TABLE, TOKEN_ARITY, Token, dry_run, global_plan, initial_state, tok
from pegboard.world.actions import RoleSource, step_for


def _step(i: int, action: str, target: str, **params: str) -> PlanStep:
    return PlanStep(id=f"s{i}", action=ActionName(action), target=target, params=params)


def _plan(*specs: tuple) -> list[PlanStep]:
    return [_step(i, *spec[:2], **(spec[2] if len(spec) > 2 else {})) for i, spec in enumerate(specs)]


def test_table_covers_every_action_with_known_tokens() -> None:
    assert set(ACTION_TABLE) == set(ActionName)
    for schema in ACTION_TABLE.values():
        assert sum(r.source is RoleSource.TARGET for r in schema.roles) == 1
        for tpl in (*schema.pre, *schema.add, *schema.delete):
            assert TOKEN_ARITY[tpl.key] == len(tpl.roles)
        assert schema.fail_message.startswith("FAIL:")


def test_token_parse_round_trip() -> None:
    for text in ("gripper_free", "holding(peg_1)", "inserted(peg_1,hole_1)"):
        assert str(Token.parse(text)) == text
    with pytest.raises(ValueError, match="unknown token key"):
        Token.parse("flying(peg_1)")
    with pytest.raises(ValueError, match="takes 2 arguments"):
        Token.parse("inserted(peg_1)")


def test_baseline_plan_is_executable(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    plan = _plan(
        ("localize", pair.male),
        ("pick", pair.male),
        ("localize", pair.female),
        ("insert", pair.male, {"into": pair.female}),
    )
    report = dry_run(s0_ref_scene, plan)
    assert report.executable, report
    assert report.step_count == 4 and report.unmet == []


def test_insert_without_pick_reports_holding(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    plan = _plan(("localize", pair.female), ("insert", pair.male, {"into": pair.female}))
    report = dry_run(s0_ref_scene, plan)
    assert not report.executable
    assert report.unmet[0].step_index == 1
    assert f"holding({pair.male})" in report.unmet[0].missing


def test_pick_without_localize_is_caught(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    plan = _plan(("pick", pair.male), ("localize", pair.female), ("insert", pair.male, {"into": pair.female}))
    report = dry_run(s0_ref_scene, plan)
    assert report.unmet[0].missing == [f"localized({pair.male})"]
    # The dry run is optimistic after a failure: only the faulty step is reported.
    assert len(report.unmet) == 1


def _scene_with(train: Suite, variant: Variant) -> Scene:
    return next(s for s in train.scenes if variant in s.variants)


def test_rotated_hole_needs_align_before_insert(train_suite: Suite) -> None:
    scene = _scene_with(train_suite, Variant.MISALIGNED)
    pair = scene.goal_pairs[0]
    assert tok("misaligned", pair.female) in initial_state(scene)
    base = [("localize", pair.male), ("pick", pair.male), ("localize", pair.female)]
    without = dry_run(scene, _plan(*base, ("insert", pair.male, {"into": pair.female})))
    assert not without.executable and f"aligned({pair.female})" in without.unmet[0].missing
    with_align = dry_run(scene, _plan(*base, ("align", pair.female), ("insert", pair.male, {"into": pair.female})))
    assert with_align.executable, with_align


def test_align_on_circle_hole_is_repetitive(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    plan = _plan(("localize", pair.male), ("pick", pair.male), ("localize", pair.female), ("align", pair.female))
    report = dry_run(s0_ref_scene, plan, goals=[])
    assert report.unmet and report.unmet[0].missing == [f"misaligned({pair.female})"]


def test_held_distractor_needs_release(train_suite: Suite) -> None:
    scene = _scene_with(train_suite, Variant.GRIPPER_HOLDING)
    pair = scene.goal_pairs[0]
    held = scene.held_part
    assert held is not None and held != pair.male
    tail = [
        ("localize", pair.male),
        ("pick", pair.male),
        ("localize", pair.female),
        ("insert", pair.male, {"into": pair.female}),
    ]
    assert "gripper_free" in dry_run(scene, _plan(*tail)).unmet[0].missing
    assert dry_run(scene, _plan(("release", held), *tail)).executable


def test_remove_needs_free_gripper_and_real_blocker(train_suite: Suite) -> None:
    scene = _scene_with(train_suite, Variant.STACKING)
    blocker = next(p for p in scene.parts if p.rests_on)
    under = blocker.rests_on
    assert under is not None
    ok = dry_run(scene, _plan(("remove", under, {"blocker": blocker.id})), goals=[])
    assert ok.unmet == []
    wrong = next(p.id for p in scene.parts if p.kind in (PartKind.PEG, PartKind.GEAR) and p.id != blocker.id)
    bad = dry_run(scene, _plan(("remove", under, {"blocker": wrong})), goals=[])
    assert f"on({wrong},{under})" in bad.unmet[0].missing


def test_wrong_role_kind_is_an_error_not_a_crash(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    report = dry_run(s0_ref_scene, _plan(("pick", pair.female)))
    assert not report.executable
    assert "role x must be a" in report.errors[0]


def test_missing_role_param_is_an_error(s0_ref_scene: Scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    report = dry_run(s0_ref_scene, [PlanStep(id="a", action=ActionName.INSERT, target=pair.male)])
    assert "missing param 'into'" in report.errors[0]


def test_second_insert_into_occupied_hole_fails(s0_ref_scene: Scene) -> None:
    plan = [s.step for s in global_plan(s0_ref_scene).steps]
    pair = s0_ref_scene.goal_pairs[0]
    report = dry_run(s0_ref_scene, plan + _plan(("pick", pair.male)))
    assert f"movable({pair.male})" in report.unmet[0].missing


def test_gear_chain_requires_mounting_the_hub_first(bench100: Suite) -> None:
    scene = next(s for s in bench100.scenes if Variant.GEAR_CHAIN in s.variants and s.held_part is None)
    chain = next(p for p in scene.goal_pairs if p.type.value == "gear_on_gear" and not scene.part(p.female).mounted_on)
    plan = _plan(
        ("localize", chain.male),
        ("pick", chain.male),
        ("localize", chain.female),
        ("insert", chain.male, {"into": chain.female}),
    )
    report = dry_run(scene, plan, goals=[chain])
    assert [u.missing for u in report.unmet] == [[f"fixed({chain.female})"]]


def test_step_for_rejects_unknown_roles() -> None:
    assert step_for(ActionName.INSERT, "peg_1", "v1", into="hole_1").params == {"into": "hole_1"}
    with pytest.raises(ValueError, match="takes no role params"):
        step_for(ActionName.PICK, "peg_1", "v1", into="hole_1")


def test_goal_pairs_default_to_task(s0_ref_scene: Scene) -> None:
    report = dry_run(s0_ref_scene, [])
    assert [g.pair_id for g in report.goals] == s0_ref_scene.task.selected_pairs
    assert not report.executable
    other = Pair(
        id="px", type=s0_ref_scene.pairs[0].type, male=s0_ref_scene.pairs[0].male, female=s0_ref_scene.pairs[0].female
    )
    assert dry_run(s0_ref_scene, [], goals=[other]).goals[0].pair_id == "px"
