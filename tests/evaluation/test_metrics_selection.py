"""Over-selection and prerequisites in the metrics: assembling what was not asked for fails a scene, a
prerequisite of a goal does not, and identical parts are interchangeable in every count."""

from __future__ import annotations

from functools import cache

import pytest

from pegboard.evaluation.association import translate_global_plan
from pegboard.evaluation.metrics import planned_assemblies, scene_metrics, selection_metrics, table2
from pegboard.model import GlobalPlan, GlobalStep, LocalPlan, Pair, PairType, PlanStep, Scene, Task, TaskMode
from pegboard.scenes import load_suite
from pegboard.world import check_global_plan, global_plan, initial_state, tok
from pegboard.world.goals import goal_spec
from pegboard.world.oracle import search_exact


@cache
def _bench() -> tuple[Scene, ...]:
    return tuple(load_suite("bench100").scenes)


def _as_task(scene: Scene, goals: list[Pair], instruction: str, mode: TaskMode) -> Scene:
    """The same scene with a task that asks only for ``goals``."""
    task = Task(instruction=instruction, mode=mode, selected_pairs=[g.id for g in goals])
    return scene.model_copy(update={"task": task})


def _plan(scene_id: str, steps: list[PlanStep]) -> GlobalPlan:
    return GlobalPlan(scene_id=scene_id, planner="test",
                      steps=[GlobalStep(gid=f"p::v{i}", pair_id="p", step=s) for i, s in enumerate(steps)])


def _plans(pairs: list[Pair]) -> list[LocalPlan]:
    return [LocalPlan(pair_id=p.id, male=p.male, female=p.female, nodes=[]) for p in pairs]


@cache
def _macro_scene_with_a_type_subset() -> tuple[Scene, Scene]:
    """A macro bench100 scene and the same scene asked for one pair type only (a strict subset)."""
    for scene in _bench():
        if scene.task.mode is not TaskMode.MACRO:
            continue
        for ptype in PairType:
            same = [g for g in scene.goal_pairs if g.type is ptype]
            if same and len(same) < len(scene.goal_pairs) and ptype is not PairType.GEAR_ON_GEAR:
                return scene, _as_task(scene, same, ptype.value, TaskMode.CATEGORY)
    raise AssertionError("no macro scene with two pair types")


def test_the_plans_inserts_are_read_from_the_action_table() -> None:
    scene = _bench()[0]
    plan = global_plan(scene)
    assert sorted(planned_assemblies([s.step for s in plan.steps])) == sorted(
        (g.male, g.female) for g in scene.goal_pairs)


def test_assembling_unasked_pairs_is_executable_but_no_success() -> None:
    scene, asked = _macro_scene_with_a_type_subset()
    plan = global_plan(scene)  # assembles every pair of the scene
    report = check_global_plan(asked, plan)
    row = scene_metrics(asked, plan, report)
    assert report.executable and row.executable
    assert row.over_selected == len(scene.goal_pairs) - len(asked.goal_pairs) and not row.success
    assert row.prerequisites_added == 0
    # The same over-selection counted on the planner's selected pairs.
    assert scene_metrics(asked, plan, report, selected=_plans(scene.goal_pairs)).over_selected == row.over_selected
    sel = selection_metrics(asked, _plans(scene.goal_pairs))
    assert (sel.correct, sel.missed, sel.spurious) == (len(asked.goal_pairs), 0, row.over_selected)
    # Planning only what was asked is a success.
    own = global_plan(asked)
    good = scene_metrics(asked, own, check_global_plan(asked, own))
    assert good.success and good.over_selected == 0
    t2 = table2([row, good])
    assert t2["success_rate_global"] == 50.0 and t2["executable_rate_global"] == 100.0
    assert t2["over_selection_scene_rate"] == 50.0 and t2["avg_over_selected"] == row.over_selected / 2


def test_a_prerequisite_of_a_goal_is_not_over_selection() -> None:
    scene = next(s for s in _bench() if s.id == "b100_d03")
    gog = [g for g in scene.goal_pairs if g.type is PairType.GEAR_ON_GEAR]
    asked = _as_task(scene, gog, "gear-on-gear", TaskMode.CATEGORY)
    s0 = initial_state(scene)
    assert any(tok("fixed", g.female) not in s0 for g in gog)  # a hub gear lies loose
    plan = global_plan(asked)  # the oracle mounts the loose hub gear first
    row = scene_metrics(asked, plan, check_global_plan(asked, plan))
    assert (row.executable, row.success, row.over_selected, row.prerequisites_added) == (True, True, 0, 1)
    # With the hub gear already mounted the same mount would be over-selection; here a further unasked pair is.
    extra = next(g for g in scene.goal_pairs if g.type is not PairType.GEAR_ON_GEAR
                 and g.type is not PairType.GEAR_ON_SHAFT)
    chosen = [*_plans(gog), *_plans([p for p in scene.pairs if p.male in {g.female for g in gog}
                                     and tok("fixed", p.male) not in s0]), *_plans([extra])]
    sel = selection_metrics(asked, chosen)
    assert (sel.correct, sel.prerequisites_added, sel.spurious) == (len(gog), 1, 1)


@cache
def _swapped() -> tuple[Scene, tuple[Pair, ...]]:
    """A bench100 scene and a reading of its goal class that swaps identical parts between goal pairs."""
    for scene in _bench():
        goal_parts = {(g.male, g.female) for g in scene.goal_pairs}
        used = {x for c in goal_parts for x in c}
        for reading in goal_spec(scene).bindings()[1:]:
            combos = {(p.male, p.female) for p in reading}
            if {x for c in combos for x in c} <= used and combos != goal_parts:
                return scene, reading
    raise AssertionError("bench100 has no scene whose goal pairs can swap identical parts")


def test_twins_are_never_over_selection_in_any_metric() -> None:
    scene, reading = _swapped()
    plan = _plan(scene.id, search_exact(scene, list(reading)))
    row = scene_metrics(scene, plan, check_global_plan(scene, plan))
    assert (row.executable, row.success, row.over_selected, row.prerequisites_added) == (True, True, 0, 0)
    row = scene_metrics(scene, plan, check_global_plan(scene, plan), selected=_plans(list(reading)))
    assert row.over_selected == 0
    sel = selection_metrics(scene, _plans(list(reading)))
    assert (sel.correct, sel.missed, sel.spurious, sel.prerequisites_added) == (len(scene.goal_pairs), 0, 0, 0)


def test_scene_metrics_go_through_the_association() -> None:
    scene, reading = _swapped()
    plan = _plan(scene.id, search_exact(scene, list(reading)))
    report = check_global_plan(scene, plan)
    rename = {p.id: f"obj{n:02d}" for n, p in enumerate(sorted(scene.parts, key=lambda p: p.id))}
    disguised = translate_global_plan(plan, rename)
    back = {v: k for k, v in rename.items()}
    assert scene_metrics(scene, disguised, report, back) == scene_metrics(scene, plan, report)
    with pytest.raises(ValueError, match="pass the association"):
        scene_metrics(scene, disguised, report)
    # An instance no scene part stands for (a hallucination) makes a pair no goal absorbs.
    partial = {k: v for k, v in back.items() if v != reading[0].male}
    assert scene_metrics(scene, disguised, report, partial).over_selected == 1
