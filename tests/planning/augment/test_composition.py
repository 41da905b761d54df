"""Stage S composes its supportive actions: recursive removes, the held male, pruning, and the FAIL report.

Scenes here are train scenes with extra blockers stacked on by hand (the generator never stacks deeper than
one), observed by the oracle perception so that the perceived relations are exactly the true ones; plans are
checked by the dry run on the true scene.
"""

from __future__ import annotations

from collections.abc import Sequence

import pytest

from pegboard.evaluation.association import associate, instances_of, translate_local_plan, translate_step
from pegboard.model import ActionName, LocalPlan, Part, PlanStep, RestRelation, Scene
from pegboard.perception import oracle_observation
from pegboard.planning.augment import EditTargets, Flags, apply_edits
from pegboard.planning.augment.edits import blocker_chain, prune_redundant
from pegboard.planning.augment.pipeline import (
    augment_argmax_rule_with_report,
    edit_plan,
    edit_targets,
    uncovered_needs,
)
from pegboard.scenes import load_suite
from pegboard.scenes.catalogue import CATALOGUE
from pegboard.world.checker import dry_run
from pegboard.world.oracle import local_plan

BASIC = (ActionName.LOCALIZE, ActionName.PICK, ActionName.INSERT)


def train_scene(scene_id: str) -> Scene:
    """A committed train scene by id."""
    return next(s for s in load_suite("train").scenes if s.id == scene_id)


def with_blockers(scene: Scene, lowers: Sequence[str]) -> Scene:
    """``scene`` with one extra small peg resting on each part in ``lowers`` (an earlier extra may be a lower:
    its id is ``xb<k>``); poses are stacked above the lower and offset, so association tells them apart."""
    parts = list(scene.parts)
    for k, lower_id in enumerate(lowers, start=1):
        lower = next(p for p in parts if p.id == lower_id)
        cat = CATALOGUE["peg_circle_S"]
        pose = lower.pose.model_copy(update={"x_m": round(lower.pose.x_m + 0.004 * k, 4),
                                             "z_m": round(lower.pose.z_m + 0.02, 4)})
        parts.append(Part(id=f"xb{k}", kind=cat.kind, shape=cat.shape, size=cat.size, catalogue_id=cat.id,
                          nominal_mm=cat.nominal_mm, pose=pose, rests_on=lower_id,
                          rest_relation=RestRelation.STACKED))
    return Scene.model_validate({**scene.model_dump(), "id": f"{scene.id}-x", "parts": [p.model_dump() for p in parts]})


def with_male_held(scene: Scene) -> Scene:
    """``scene`` with its first goal pair's male in the gripper (it must rest on nothing and carry nothing)."""
    male = scene.goal_pairs[0].male
    parts = [p.model_copy(update={"in_gripper": True, "pose": p.pose.model_copy(update={"z_m": 0.25})})
             if p.id == male else p for p in scene.parts]
    return Scene.model_validate({**scene.model_dump(), "parts": [p.model_dump() for p in parts]})


def basic(plan: LocalPlan) -> LocalPlan:
    """The plan without its supportive steps (what a basic-action stage D emits)."""
    return LocalPlan(pair_id=plan.pair_id, male=plan.male, female=plan.female,
                     nodes=[n for n in plan.nodes if n.action in BASIC])


def augmented_on_truth(scene: Scene, flags: Flags, plan: LocalPlan | None = None) -> tuple[LocalPlan, bool]:
    """Edit the pair's basic oracle plan (or ``plan``, in scene ids) with ``flags`` on the oracle observation;
    return it in scene ids and whether it dry-runs on the true scene."""
    pair = scene.goal_pairs[0]
    obs = oracle_observation(scene)
    inst = instances_of(obs, scene)
    base = translate_local_plan(plan or basic(local_plan(scene, pair)), inst)
    out = edit_plan(base, obs, flags, edit_targets(obs, inst[pair.male], inst[pair.female]))
    to_scene = associate(obs, scene)
    steps = [translate_step(n, to_scene) for n in out.topological_order()]
    return translate_local_plan(out, to_scene), dry_run(scene, steps, goals=[pair]).executable


def removes(plan: LocalPlan) -> set[tuple[str, str]]:
    """(lower, blocker) of every remove step."""
    return {(n.target, str(n.params["blocker"])) for n in plan.nodes if n.action is ActionName.REMOVE}


def test_blocker_chain_follows_every_relation_above_the_pair_and_no_other() -> None:
    resting = [("hole_1", "a"), ("a", "b"), ("a", "c"), ("c", "d"), ("peg_1", "e"), ("hole_9", "z")]
    assert blocker_chain(("peg_1", "hole_1"), resting) == (
        ("peg_1", "e"), ("hole_1", "a"), ("a", "b"), ("a", "c"), ("c", "d"))
    # A perceived cycle back into the pair is not followed (no order of removes could clear it).
    assert blocker_chain(("peg_1", "hole_1"), [("hole_1", "a"), ("a", "hole_1")]) == (("hole_1", "a"),)


def test_recursive_removes_are_ordered_upper_first_and_before_the_pick() -> None:
    plan = LocalPlan(pair_id="p1", nodes=[
        PlanStep(id="v1", action=ActionName.LOCALIZE, target="hole_1"),
        PlanStep(id="v2", action=ActionName.LOCALIZE, target="peg_1"),
        PlanStep(id="v3", action=ActionName.PICK, target="peg_1"),
        PlanStep(id="v4", action=ActionName.INSERT, target="peg_1", params={"into": "hole_1"}),
    ])
    targets = EditTargets("peg_1", "hole_1", None, resting=(("hole_1", "a"), ("a", "b"), ("a", "c"), ("c", "d")))
    nodes, edges, added = apply_edits(plan, Flags(remove=True), targets)
    rem = {(n.target, n.params["blocker"]): n.id for n in nodes if n.action is ActionName.REMOVE}
    assert set(rem) == {("hole_1", "a"), ("a", "b"), ("a", "c"), ("c", "d")} and len(added) == 4
    assert {(rem[("a", "b")], rem[("hole_1", "a")]), (rem[("a", "c")], rem[("hole_1", "a")]),
            (rem[("c", "d")], rem[("a", "c")]), (rem[("hole_1", "a")], "v3")} <= set(edges)
    LocalPlan(pair_id="p1", nodes=nodes, edges=edges)  # a DAG


@pytest.mark.parametrize("depth", [1, 2, 3, 4])
def test_a_chain_of_any_depth_on_the_hole_dry_runs(depth: int) -> None:
    # train_var03: peg_2 rests on hole_1; stack `depth - 1` more pegs on top of it, one on the other.
    scene = with_blockers(train_scene("train_var03"), ["peg_2", "xb1", "xb2"][: depth - 1])
    plan, ok = augmented_on_truth(scene, Flags(remove=True))
    chain = {("hole_1", "peg_2"), *(("peg_2" if k == 1 else f"xb{k - 1}", f"xb{k}") for k in range(1, depth))}
    assert removes(plan) == chain and ok, plan.nodes


def test_several_blockers_on_one_part_each_get_a_remove() -> None:
    # Two more pegs on hole_1 beside peg_2, one on the male, and one on the first extra.
    scene = with_blockers(train_scene("train_var03"), ["hole_1", "hole_1", "peg_1", "xb1"])
    plan, ok = augmented_on_truth(scene, Flags(remove=True))
    assert removes(plan) == {("hole_1", "peg_2"), ("hole_1", "xb1"), ("hole_1", "xb2"), ("peg_1", "xb3"),
                             ("xb1", "xb4")}
    assert ok


def test_direct_removes_alone_do_not_run_on_a_chain() -> None:
    # The old, non-recursive edit: only the direct blocker. The guarded clear keeps the chain blocked.
    scene = with_blockers(train_scene("train_var03"), ["peg_2"])
    obs = oracle_observation(scene)
    targets = edit_targets(obs, "peg_1", "hole_1")
    direct = EditTargets(targets.male, targets.female, targets.held,
                         resting=tuple(r for r in targets.resting if r[0] in ("peg_1", "hole_1")))
    out = edit_plan(basic(local_plan(scene, scene.goal_pairs[0])), obs, Flags(remove=True), direct)
    assert not dry_run(scene, out.topological_order(), goals=[scene.goal_pairs[0]]).executable
    assert any("clear(peg_2)" in line for line in uncovered_needs(out, out, obs))


def test_a_remove_that_moves_the_pairs_own_male_precedes_its_localize() -> None:
    # peg_1 (the male) on peg_2 on hole_1: the male must come off first, then be localized where it lands.
    base = train_scene("train_var03")
    parts = [p.model_copy(update={"rests_on": "peg_2", "rest_relation": RestRelation.STACKED,
                                  "pose": p.pose.model_copy(update={"z_m": 0.04})}) if p.id == "peg_1" else p
             for p in base.parts]
    scene = Scene.model_validate({**base.model_dump(), "parts": [p.model_dump() for p in parts]})
    plan, ok = augmented_on_truth(scene, Flags(remove=True))
    assert removes(plan) == {("hole_1", "peg_2"), ("peg_2", "peg_1")} and ok


def test_the_male_lying_on_its_own_female_is_lifted_off_by_its_pick() -> None:
    # peg_1 on hole_1 beside peg_2, with a peg on it: no remove of the male itself, only of what covers it.
    base = with_blockers(train_scene("train_var03"), ["peg_1"])
    parts = [p.model_copy(update={"rests_on": "hole_1", "rest_relation": RestRelation.STACKED,
                                  "pose": p.pose.model_copy(update={"z_m": 0.04})}) if p.id == "peg_1" else p
             for p in base.parts]
    scene = Scene.model_validate({**base.model_dump(), "parts": [p.model_dump() for p in parts]})
    plan, ok = augmented_on_truth(scene, Flags(remove=True))
    assert removes(plan) == {("hole_1", "peg_2"), ("peg_1", "xb1")} and ok


class TestHeldMale:
    """The pair's own male starts in the gripper."""

    def test_kept_in_hand_when_nothing_needs_the_gripper(self) -> None:
        scene = with_male_held(_hexagon_pair())
        plan, ok = augmented_on_truth(scene, Flags(release=True, align=True))
        assert not any(n.action is ActionName.RELEASE for n in plan.nodes)
        assert [n.action for n in plan.nodes if n.id in plan.supportive_added] == [ActionName.ALIGN] and ok

    def test_released_and_picked_again_when_its_removes_need_the_gripper(self) -> None:
        scene = with_male_held(train_scene("train_var03"))
        oracle_basic = basic(local_plan(scene, scene.goal_pairs[0]))
        for flags in (Flags(remove=True), Flags(release=True, remove=True)):
            # The oracle's basic steps pick the male again; a plan that never picked it gets the pick added.
            for plan in (oracle_basic, _without_pick(oracle_basic)):
                out, ok = augmented_on_truth(scene, flags, plan)
                order = [n.describe() for n in out.topological_order()]
                assert ok, order
                assert order.index("release(peg_1)") < order.index("remove(hole_1, blocker=peg_2)")
                assert order.index("release(peg_1)") < order.index("localize(peg_1)") < order.index("pick(peg_1)")

    def test_the_re_pick_precedes_an_align_the_plan_already_has(self) -> None:
        base = _hexagon_pair()
        pair = base.goal_pairs[0]
        scene = with_blockers(with_male_held(base), [pair.female])
        plan = LocalPlan(pair_id=pair.id, nodes=[
            PlanStep(id="v1", action=ActionName.LOCALIZE, target=pair.female),
            PlanStep(id="v2", action=ActionName.ALIGN, target=pair.female),
            PlanStep(id="v3", action=ActionName.INSERT, target=pair.male, params={"into": pair.female}),
        ])
        out, ok = augmented_on_truth(scene, Flags(remove=True), plan)
        order = [n.describe() for n in out.topological_order()]
        assert ok and order.index(f"pick({pair.male})") < order.index(f"align({pair.female})"), order

    def test_a_plan_that_picks_the_held_male_is_completed_by_the_release(self) -> None:
        # The stage-D fallback always picks the male; the release flag then releases it and the plan's own
        # localize and pick follow (release consumes localized(m)).
        scene = with_male_held(_hexagon_pair())
        pair = scene.goal_pairs[0]
        fallback = LocalPlan(pair_id=pair.id, nodes=[
            PlanStep(id="v1", action=ActionName.LOCALIZE, target=pair.female),
            PlanStep(id="v2", action=ActionName.LOCALIZE, target=pair.male),
            PlanStep(id="v3", action=ActionName.PICK, target=pair.male),
            PlanStep(id="v4", action=ActionName.INSERT, target=pair.male, params={"into": pair.female}),
        ])
        out, ok = augmented_on_truth(scene, Flags(release=True, align=True), fallback)
        assert ok and [n.action for n in out.nodes if n.id in out.supportive_added] == [ActionName.ALIGN,
                                                                                       ActionName.RELEASE]
        out, ok = augmented_on_truth(scene, Flags(align=True), fallback)
        assert not ok  # without the flag the pick of a held part fails, and the report says so:
        obs = oracle_observation(scene)
        lines = uncovered_needs(fallback, fallback, obs)
        assert any("pick(" in line and "gripper_free" in line for line in lines)


def _hexagon_pair() -> Scene:
    """A single-pair train scene whose hole is misaligned (align needed) and nothing rests anywhere."""
    return next(s for s in load_suite("train").scenes if "misaligned" in [v.value for v in s.variants]
                and not any(p.rests_on for p in s.parts) and s.held_part is None)


def _without_pick(plan: LocalPlan) -> LocalPlan:
    return plan.model_copy(update={"nodes": [n for n in plan.nodes if n.action is not ActionName.PICK
                                             and not (n.action is ActionName.LOCALIZE and n.target == plan.male)]})


def test_stale_and_duplicate_supportive_steps_are_pruned_with_their_order_kept() -> None:
    nodes = [
        PlanStep(id="r1", action=ActionName.RELEASE, target="gear_9"),
        PlanStep(id="r2", action=ActionName.RELEASE, target="gear_9"),
        PlanStep(id="x1", action=ActionName.REMOVE, target="hole_1", params={"blocker": "peg_7"}),
        PlanStep(id="x2", action=ActionName.REMOVE, target="hole_1", params={"blocker": "peg_7"}),
        PlanStep(id="x3", action=ActionName.REMOVE, target="hole_1", params={"blocker": "peg_5"}),
        PlanStep(id="v1", action=ActionName.PICK, target="peg_1"),
    ]
    edges = [("r1", "r2"), ("r2", "x1"), ("x1", "x2"), ("x2", "x3"), ("x3", "v1")]
    targets = EditTargets("peg_1", "hole_1", "gear_9", resting=(("hole_1", "peg_7"),))
    kept, kept_edges, dropped = prune_redundant(nodes, edges, targets)
    assert dropped == ["r2", "x2", "x3"]
    assert [n.id for n in kept] == ["r1", "x1", "v1"]
    assert {("r1", "x1"), ("x1", "v1")} <= set(kept_edges)


def test_augmenting_twice_adds_nothing_new() -> None:
    scene = with_blockers(train_scene("train_var03"), ["peg_2", "hole_1"])
    once, _ = augmented_on_truth(scene, Flags(remove=True, release=True))
    obs = oracle_observation(scene)
    again = edit_plan(once, obs, Flags(remove=True, release=True), edit_targets(obs, "peg_1", "hole_1"))
    assert [n.describe() for n in again.nodes] == [n.describe() for n in once.nodes]


def test_the_report_names_an_uncovered_blocker_and_nothing_when_all_is_covered() -> None:
    scene = with_blockers(train_scene("train_var03"), ["peg_2"])
    obs = oracle_observation(scene)
    plan = basic(local_plan(scene, scene.goal_pairs[0]))
    # The argmax rule sees the occluded hole and fires remove: every need covered, no FAIL line.
    (out,), report = augment_argmax_rule_with_report([plan], obs)
    assert report.fail == [] and removes(out) == {("hole_1", "peg_2"), ("peg_2", "xb1")}
    # Without the remove, the report carries the insert's missing clear(hole_1) in Table II's words.
    lines = uncovered_needs(plan, plan, obs)
    assert lines == ["FAIL: Insert preconditions unmet: p1 insert(peg_1, into=hole_1) missing clear(hole_1)"]


def test_a_perceived_blocker_on_a_part_seen_visible_is_reported_when_left_in_place() -> None:
    # Perception believes peg_2 rests on hole_1 but also that hole_1 is visible: the dry run on the perceived
    # state sees hole_1 clear, so only the explicit blocker check can say the remove is missing.
    scene = train_scene("train_var03")
    obs = oracle_observation(scene)
    hole = obs.instance("hole_1")
    seen_visible = hole.model_copy(update={"groups": {**hole.groups, "visibility": {"visible": 1.0, "occluded": 0.0}}})
    obs = obs.model_copy(update={"instances": [seen_visible if i.id == "hole_1" else i for i in obs.instances]})
    plan = basic(local_plan(scene, scene.goal_pairs[0]))
    (out,), report = augment_argmax_rule_with_report([plan], obs)
    assert removes(out) == set()  # the rule reads visibility, which says nothing is in the way
    assert report.fail == ["FAIL: Blocker left in place: p1 on(peg_2,hole_1) is perceived and no remove clears it"]
