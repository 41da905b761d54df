"""Goals are equivalence classes: one definition (world.goals) shared by the checker, the oracle and metrics."""

from __future__ import annotations

from functools import cache

import pytest

from pegboard.evaluation.metrics import pair_metrics, selection_metrics
from pegboard.model import LocalPlan, Pair, PairType, PlanSource, Scene, Suite
from pegboard.scenes import load_suite
from pegboard.world import dry_run, global_plan
from pegboard.world.goals import assign_goals, goal_spec
from pegboard.world.oracle import search, search_exact

CAT = {"m1": "peg_L", "m2": "peg_L", "m3": "peg_S", "f1": "hole_L", "f2": "hole_L", "f3": "hole_S"}
G1 = Pair(id="g1", type=PairType.CIRCLE_PEG_IN_HOLE, male="m1", female="f1")
G2 = Pair(id="g2", type=PairType.CIRCLE_PEG_IN_HOLE, male="m2", female="f2")


def test_a_twin_meets_a_goal_one_to_one_and_exact_wins() -> None:
    assert assign_goals([("m2", "f1")], [G1], CAT) == {"g1": ("m2", "f1")}
    assert assign_goals([("m3", "f1")], [G1], CAT) == {}  # another size is no twin
    # One assembled combination meets one goal only.
    assert len(assign_goals([("m2", "f1")], [G1, G2], CAT)) == 1
    both = assign_goals([("m2", "f1"), ("m1", "f2")], [G1, G2], CAT)
    assert set(both) == {"g1", "g2"} and set(both.values()) == {("m2", "f1"), ("m1", "f2")}
    # Exact beats twin when both are possible.
    assert assign_goals([("m1", "f1"), ("m2", "f2")], [G1, G2], CAT) == {"g1": ("m1", "f1"), "g2": ("m2", "f2")}
    # Something assembled before the task started stands in for nothing but itself.
    assert assign_goals([("m2", "f2")], [G1], CAT, exact_only=frozenset({("m2", "f2")})) == {}


@cache
def _swapped_case() -> tuple[Scene, tuple[Pair, ...]]:
    """A bench100 scene and a reading of its goal class that swaps parts between goal pairs, with a plan."""
    for scene in load_suite("bench100").scenes:
        spec = goal_spec(scene)
        goal_parts = {(g.male, g.female) for g in scene.goal_pairs}
        for reading in spec.bindings()[1:]:
            combos = {(p.male, p.female) for p in reading}
            used = {x for c in goal_parts for x in c}
            if {x for c in combos for x in c} <= used and combos != goal_parts:
                return scene, reading
    raise AssertionError("bench100 has no scene whose goal pairs can swap identical parts")


def test_checker_accepts_twins_and_names_the_token_that_met_the_goal() -> None:
    scene, reading = _swapped_case()
    steps = search_exact(scene, list(reading))
    report = dry_run(scene, steps)
    assert report.executable and all(g.met for g in report.goals)
    tokens = {g.token for g in report.goals}
    assert tokens == {f"inserted({p.male},{p.female})" for p in reading}
    assert tokens != {f"inserted({g.male},{g.female})" for g in scene.goal_pairs}


def test_checker_needs_every_goal_of_a_class_once() -> None:
    scene, reading = _swapped_case()
    twin_pair = next(p for p in reading if (p.male, p.female) not in {(g.male, g.female) for g in scene.goal_pairs})
    steps = search_exact(scene, [twin_pair])
    report = dry_run(scene, steps)
    assert sum(g.met for g in report.goals) == 1 and not report.executable


def test_oracle_plans_meet_the_class_and_are_never_longer_than_exact(bench100: Suite) -> None:
    shorter = 0
    for scene in bench100.scenes[:40]:
        cls, exact = search(scene, scene.goal_pairs), search_exact(scene, scene.goal_pairs)
        assert len(cls) <= len(exact), scene.id
        assert dry_run(scene, cls).executable and goal_spec(scene).met(_final(scene, cls))
        shorter += len(cls) < len(exact)
    assert shorter >= 1


def _final(scene: Scene, steps):  # type: ignore[no-untyped-def]
    from pegboard.world import ground, initial_state, part_kinds

    state, kinds = initial_state(scene), part_kinds(scene)
    for step in steps:
        state = ground(step, state, kinds).apply(state)
    return state


def test_metrics_count_twins_as_the_goal_pair() -> None:
    scene, reading = _swapped_case()
    plans = [LocalPlan(pair_id=f"{p.male}-{p.female}", male=p.male, female=p.female, nodes=[]) for p in reading]
    row = selection_metrics(scene, plans)
    assert (row.correct, row.missed, row.spurious) == (len(scene.goal_pairs), 0, 0)
    pair = next(p for p in reading if (p.male, p.female) not in {(g.male, g.female) for g in scene.goal_pairs})
    nodes = search_exact(scene, [pair])
    lp = LocalPlan(pair_id="x", male=pair.male, female=pair.female, nodes=nodes, source=PlanSource.ORACLE)
    m = pair_metrics(scene, lp)
    assert m.succeeded and m.optimal
    # Through an association: the same plan under other names scores the same.
    rename = {pid: f"obj_{n}" for n, pid in enumerate(sorted(p.id for p in scene.parts))}
    from pegboard.evaluation.association import translate_local_plan

    disguised = translate_local_plan(lp, rename)
    back = {v: k for k, v in rename.items()}
    assert pair_metrics(scene, disguised, back) == m
    with pytest.raises(KeyError):
        pair_metrics(scene, disguised)


def test_global_oracle_and_checker_agree_on_bench100(bench100: Suite) -> None:
    for scene in bench100.scenes[:30]:
        report = dry_run(scene, [s.step for s in global_plan(scene).steps])
        assert report.executable, scene.id
