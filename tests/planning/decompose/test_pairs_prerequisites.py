"""Prerequisite pairs: a requested pair whose female is not fixed brings the pair that mounts it, reported as
added, on the perceived side (stage D) and on the truth side (goals and metrics)."""

from __future__ import annotations

from functools import cache

import pytest

from pegboard.evaluation.association import associate
from pegboard.evaluation.metrics import selection_metrics
from pegboard.model import LocalPlan, Observation, Pair, PairType, Scene, Task, TaskMode
from pegboard.perception import oracle_observation
from pegboard.planning.decompose import decompose_detailed
from pegboard.planning.decompose.pairs import select_pairs, select_pairs_detailed
from pegboard.scenes import load_suite
from pegboard.world import initial_state, perceived_state, tok
from pegboard.world.goals import prerequisite_closure, prerequisites


@cache
def loose_hub_scenes() -> tuple[tuple[Scene, Scene], ...]:
    """(bench100 scene, the same scene asked only "gear-on-gear") for every scene with a gear-on-gear goal
    whose hub gear is loose at the start: the variant's goals no longer include the hub gear's mount."""
    out = []
    for scene in load_suite("bench100").scenes:
        s0 = initial_state(scene)
        gog = [g for g in scene.goal_pairs if g.type is PairType.GEAR_ON_GEAR]
        if any(tok("fixed", g.female) not in s0 for g in gog):
            task = Task(instruction="gear-on-gear", mode=TaskMode.CATEGORY, selected_pairs=[g.id for g in gog])
            out.append((scene, scene.model_copy(update={"task": task})))
    return tuple(out)


def _mounts(scene: Scene) -> list[Pair]:
    s0 = initial_state(scene)
    loose = {g.female for g in scene.goal_pairs if tok("fixed", g.female) not in s0}
    return [p for p in scene.pairs if p.male in loose]


def test_bench100_has_loose_hub_scenes() -> None:
    # 14 bench100 scenes (all macro) put a gear onto a hub gear that lies loose.
    assert len(loose_hub_scenes()) == 14


def test_truth_closure_adds_the_mount_of_a_loose_hub() -> None:
    for scene, variant in loose_hub_scenes():
        closure = prerequisite_closure(variant)
        assert closure[:len(variant.goal_pairs)] == tuple(variant.goal_pairs)
        assert [p.id for p in closure[len(variant.goal_pairs):]] == [p.id for p in _mounts(variant)], scene.id
        # In the macro task the mount is a goal already: nothing is added.
        assert prerequisite_closure(scene) == tuple(scene.goal_pairs)


def test_the_prerequisite_walk_is_recursive_and_names_what_nothing_mounts() -> None:
    # a onto loose b, b onto loose c, c onto fixed d: both mounts are needed, in that order.
    chain = [Pair(id="g", type=PairType.GEAR_ON_GEAR, male="a", female="b"),
             Pair(id="m1", type=PairType.GEAR_ON_GEAR, male="b", female="c"),
             Pair(id="m2", type=PairType.GEAR_ON_SHAFT, male="c", female="d"),
             Pair(id="other", type=PairType.GEAR_ON_SHAFT, male="e", female="d")]
    state = frozenset({tok("fixed", "d")})
    added, unfixed = prerequisites(chain[:1], chain, state)
    assert [p.id for p in added] == ["m1", "m2"] and unfixed == []
    # Without c's mount, c stays loose and is named.
    added, unfixed = prerequisites(chain[:1], chain[:2], state)
    assert [p.id for p in added] == ["m1"] and unfixed == ["c"]
    # A chosen pair is not added again, and a fixed female needs nothing.
    assert prerequisites(chain[:2], chain, state)[0] == [chain[2]]
    assert prerequisites(chain[2:3], chain, state) == ([], [])


@pytest.mark.parametrize("perceive", ["oracle", "standin"])
def test_stage_d_adds_the_mount_and_reports_it(perceive: str, bench_observations: dict[str, Observation]) -> None:
    right = 0
    for scene, variant in loose_hub_scenes():
        obs = oracle_observation(scene) if perceive == "oracle" else bench_observations[scene.id]
        ids = associate(obs, scene)
        selection = select_pairs_detailed(obs, "gear-on-gear")
        assert all(p.type is PairType.GEAR_ON_GEAR for p in selection.requested)
        assert {p.id for p in selection.added}.isdisjoint({p.id for p in selection.requested})
        assert [p.id for p in selection.pairs] == [p.id for p in select_pairs(obs, "gear-on-gear")]
        s0 = perceived_state(obs)
        for pair in selection.requested:  # every female is fixed, mounted by a selected pair, or named unfixed
            assert tok("fixed", pair.female) in s0 or pair.female in selection.unfixed \
                or any(p.male == pair.female for p in selection.pairs), scene.id
        plans = [LocalPlan(pair_id=p.id, male=p.male, female=p.female, nodes=[]) for p in selection.pairs]
        row = selection_metrics(variant, plans, ids)
        right += (row.missed, row.spurious, row.prerequisites_added) == (0, 0, len(_mounts(variant)))
        # Without the added pairs the goals are still met, and nothing is a prerequisite.
        asked = [lp for lp in plans if lp.pair_id not in {p.id for p in selection.added}]
        assert selection_metrics(variant, asked, ids).prerequisites_added == 0
        # The macro instruction asks for the mount itself: nothing is added.
        assert select_pairs_detailed(obs, scene.task.instruction).added == ()
    # Measured at perception seed 0: 13/14 for both. In b100_d09 the loose hub gear fits a mounted hub gear's
    # stub better than its shaft, so the matching puts it there (a gear-on-gear pair, requested, not a goal).
    assert right >= 13


def test_stage_d_plans_the_prerequisite_before_the_gear_goes_on() -> None:
    scene, variant = next((s, v) for s, v in loose_hub_scenes() if s.id == "b100_d03")
    obs = oracle_observation(scene)
    result = decompose_detailed(obs, "gear-on-gear", None)
    planned = {(p.pair.male, p.pair.female) for p in result.pairs}
    assert {(p.male, p.female) for p in _mounts(variant)} <= planned
    mount = next(p for p in result.pairs if (p.pair.male, p.pair.female) in {(m.male, m.female)
                                                                               for m in _mounts(variant)})
    gog = next(p for p in result.pairs if p.pair.female == mount.pair.male)
    # The gear's local plan starts from the state with the hub gear mounted (its own plan does not mount it).
    assert not any(s.action.value == "insert" and s.target == mount.pair.male for s in gog.plan.nodes)
    assert any(s.action.value == "insert" and s.target == mount.pair.male for s in mount.plan.nodes)
