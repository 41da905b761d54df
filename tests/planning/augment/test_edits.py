"""Table III graph edits, edge sanitisation, parameter binding, and Algorithm 3 end to end."""

from __future__ import annotations

import pytest

from pegboard.evaluation.association import associate, instances_of, translate_local_plan, translate_step
from pegboard.model import ActionName, LocalPlan, PlanStep
from pegboard.perception import oracle_observation
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.augment import AugmentError, EditTargets, Flags, apply_edits, bind_parameters, sanitise_edges
from pegboard.planning.augment.pipeline import augment_plan, edit_targets, suppress_align
from pegboard.scenes import load_suite
from pegboard.world.checker import dry_run
from pegboard.world.oracle import local_plan

CHAIN = LocalPlan(
    pair_id="p1",
    nodes=[
        PlanStep(id="v1", action=ActionName.LOCALIZE, target="hole_1"),
        PlanStep(id="v2", action=ActionName.LOCALIZE, target="peg_1"),
        PlanStep(id="v3", action=ActionName.PICK, target="peg_1"),
        PlanStep(id="v4", action=ActionName.INSERT, target="peg_1", params={"into": "hole_1"}),
    ],
)
TARGETS = EditTargets(male="peg_1", female="hole_1", held="gear_9", resting=(("hole_1", "peg_7"), ("peg_1", "peg_8")))
FREE = EditTargets(male="peg_1", female="hole_1", held=None, resting=TARGETS.resting)
CHAIN_EDGES = [("v1", "v2"), ("v2", "v3"), ("v3", "v4")]


def test_align_goes_before_the_hole_node() -> None:
    nodes, edges, added = apply_edits(CHAIN, Flags(align=True), TARGETS)
    assert added == ["aln1"]
    assert edges == [("v1", "v2"), ("v2", "v3"), ("v3", "aln1"), ("aln1", "v4")]
    assert nodes[-1] == PlanStep(id="aln1", action=ActionName.ALIGN, target="hole_1")


def test_remove_per_blocker_into_the_peg_node_and_independent() -> None:
    nodes, edges, added = apply_edits(CHAIN, Flags(remove=True), FREE)
    assert added == ["rem1", "rem2"]
    assert edges == [*CHAIN_EDGES, ("rem1", "v3"), ("rem2", "v3")]
    # Breadth-first from the male, then the female.
    assert [(n.target, n.params["blocker"]) for n in nodes[-2:]] == [("peg_1", "peg_8"), ("hole_1", "peg_7")]
    assert not any(u.startswith("rem") and v.startswith("rem") for u, v in edges)


def test_removes_bring_the_release_they_need_even_without_the_release_flag() -> None:
    # A remove needs a free gripper: with a perceived held distractor the removes are useless without it.
    _, edges, added = apply_edits(CHAIN, Flags(remove=True), TARGETS)
    assert added == ["rem1", "rem2", "rel1"]
    assert {("rel1", "rem1"), ("rel1", "rem2"), ("rel1", "v1")} <= set(edges)


def test_release_at_the_root_of_the_augmented_graph() -> None:
    _, edges, added = apply_edits(CHAIN, Flags(release=True, remove=True), TARGETS)
    assert added == ["rem1", "rem2", "rel1"]
    assert set(edges) == {*CHAIN_EDGES, ("rem1", "v3"), ("rem2", "v3"), ("rel1", "v1"), ("rel1", "rem1"),
                          ("rel1", "rem2")}


def test_all_three_edits_and_the_resulting_plan_is_a_dag() -> None:
    nodes, edges, added = apply_edits(CHAIN, Flags(release=True, remove=True, align=True), TARGETS)
    assert set(edges) == {("v1", "v2"), ("v2", "v3"), ("v3", "aln1"), ("aln1", "v4"), ("rem1", "v3"),
                          ("rem2", "v3"), ("rel1", "v1"), ("rel1", "rem1"), ("rel1", "rem2")}
    LocalPlan(pair_id="p1", nodes=nodes, edges=edges)  # validates: no cycle, known ids


def test_no_flags_no_edits_and_existing_supportive_nodes_are_not_doubled() -> None:
    nodes, edges, added = apply_edits(CHAIN, Flags(), TARGETS)
    assert (nodes, edges, added) == (CHAIN.nodes, CHAIN_EDGES, [])
    with_release = CHAIN.model_copy(update={"nodes": [PlanStep(id="r", action=ActionName.RELEASE, target="gear_9"),
                                                      *CHAIN.nodes]})
    assert apply_edits(with_release, Flags(release=True), TARGETS)[2] == []


def test_without_an_insert_the_edits_refuse() -> None:
    plan = LocalPlan(pair_id="p1", nodes=CHAIN.nodes[:3])
    with pytest.raises(AugmentError, match="no insert"):
        apply_edits(plan, Flags(align=True), TARGETS)


def test_sanitise_removes_self_loops_duplicates_and_invalid_terminals() -> None:
    edges = [("a", "b"), ("a", "a"), ("a", "b"), ("b", "zz"), ("qq", "a"), ("b", "c")]
    assert sanitise_edges(["a", "b", "c"], edges) == [("a", "b"), ("b", "c")]


def test_parameter_binding_overwrites_with_current_pose() -> None:
    scene = load_suite("train").scenes[0]
    obs = NoisyTruthPerception(seed=1).observe(scene)
    peg = obs.instances[0].id
    step = PlanStep(id="v1", action=ActionName.LOCALIZE, target=peg, params={"x_m": 9.0})
    (bound,) = bind_parameters([step], obs)
    pose = obs.instance(peg).pose
    assert bound.params == {"x_m": pose.x_m, "y_m": pose.y_m, "z_m": pose.z_m, "yaw_deg": pose.yaw_deg}
    unknown = PlanStep(id="v2", action=ActionName.LOCALIZE, target="not_seen")
    assert bind_parameters([unknown], obs) == [unknown]


def test_edit_targets_and_gear_on_shaft_suppression() -> None:
    train = load_suite("train").scenes
    stacked = next(s for s in train if any(p.rests_on for p in s.parts))
    pair = stacked.goal_pairs[0]
    # Blockers are what perception reported resting on the pair's parts: exact with the oracle perception...
    exact = edit_targets(oracle_observation(stacked), pair.male, pair.female)
    assert exact.blockers == tuple(sorted((p.rests_on, p.id) for p in stacked.parts if p.rests_on))
    # ... and, with the stand-in's relation misses, never a relation the truth does not have.
    obs = NoisyTruthPerception(seed=0).observe(stacked)
    inst = _instances(obs, stacked)
    targets = edit_targets(obs, inst[pair.male], inst[pair.female])
    truth = {(inst[p.rests_on], inst[p.id]) for p in stacked.parts if p.rests_on}
    assert set(targets.blockers) <= truth
    shaft = next(s for s in train if s.goal_pairs[0].type.value == "gear_on_shaft")
    shaft_obs = NoisyTruthPerception(seed=0).observe(shaft)
    assert suppress_align(shaft_obs, _instances(shaft_obs, shaft)[shaft.goal_pairs[0].female])
    assert not suppress_align(obs, inst[pair.female]) or pair.type.value.startswith("gear")


def _instances(obs, scene) -> dict[str, str]:  # type: ignore[no-untyped-def]
    """Scene part id -> perception's instance id (the evaluation's association)."""
    return instances_of(obs, scene)


def _basic(plan: LocalPlan) -> LocalPlan:
    """What a stage D restricted to basic actions would emit: the oracle plan without supportive steps."""
    keep = [n for n in plan.nodes if n.action in (ActionName.LOCALIZE, ActionName.PICK, ActionName.INSERT)]
    return LocalPlan(pair_id=plan.pair_id, nodes=keep)


def test_shipped_model_restores_the_supportive_actions_on_train_variants() -> None:
    from pegboard.planning.augment.network import load_shipped

    model = load_shipped()
    restored = 0
    train = load_suite("train").scenes
    for scene in train:
        pair = scene.goal_pairs[0]
        oracle = local_plan(scene, pair)
        obs = NoisyTruthPerception(seed=77).observe(scene)
        to_scene = associate(obs, scene)
        augmented = augment_plan(translate_local_plan(_basic(oracle), _instances(obs, scene)), obs, model)
        want = sorted(n.action.value for n in oracle.nodes if n.action.value in ("release", "remove", "align"))
        got = sorted(n.action.value for n in augmented.nodes if n.id in augmented.supportive_added)
        if got == want:
            restored += 1
            steps = [translate_step(n, to_scene) for n in _topological(augmented)]
            assert dry_run(scene, steps, goals=[pair]).executable, scene.id
    assert restored >= len(train) - 2


def _topological(plan: LocalPlan) -> list[PlanStep]:
    from graphlib import TopologicalSorter

    by_id = {n.id: n for n in plan.nodes}
    ts: TopologicalSorter[str] = TopologicalSorter({n.id: set() for n in plan.nodes})
    for u, v in plan.chain_edges():
        ts.add(v, u)
    return [by_id[n] for n in ts.static_order()]


def test_batched_stage_equals_one_pair_at_a_time_and_marks_added_nodes() -> None:
    from pegboard.planning.augment import augment
    from pegboard.planning.augment.network import load_shipped

    model = load_shipped()
    scene = next(s for s in load_suite("bench100").scenes if s.id == "b100_i40")
    obs = NoisyTruthPerception(seed=0).observe(scene)
    inst = _instances(obs, scene)
    plans = [translate_local_plan(_basic(local_plan(scene, p)), inst) for p in scene.goal_pairs]
    batched = augment(plans, obs, model)
    assert batched == [augment_plan(p, obs, model) for p in plans]
    # The gripper holds a distractor in this scene: every pair gets a release at its root.
    for plan in batched:
        (rel,) = [n for n in plan.nodes if n.action is ActionName.RELEASE]
        assert rel.id in plan.supportive_added and rel.target == inst[str(scene.held_part)]
        assert not any(v == rel.id for _, v in plan.edges)


def test_argmax_rule_reads_the_labels_and_matches_the_oracle_on_exact_perception() -> None:
    from pegboard.planning.augment.dataset import oracle_labels
    from pegboard.planning.augment.network import ACTIONS
    from pegboard.planning.augment.pipeline import argmax_rule_flags

    agree = total = 0
    for scene in load_suite("train").scenes:
        pair = scene.goal_pairs[0]
        flags = argmax_rule_flags(oracle_observation(scene), pair.male, pair.female)
        want = oracle_labels(scene, pair)
        total += 1
        agree += [getattr(flags, a) for a in ACTIONS] == [bool(v) for v in want]
    # Exact labels make the rule right on almost every single-variant train scene; the exceptions are
    # occlusions that need no remove (a part resting on another pair's part).
    assert agree >= total - 3 and total == 53
    occluded = next(s for s in load_suite("train").scenes if any(p.rests_on for p in s.parts))
    obs = oracle_observation(occluded)
    pair = occluded.goal_pairs[0]
    assert argmax_rule_flags(obs, pair.male, pair.female).remove
