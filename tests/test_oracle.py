"""The oracle planner: executable by construction, minimal (checked by exhaustive search), and the
dry-run checker catches every dropped or reordered required step."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pegboard.model import Dependency, PairType, Scene, Suite, TaskMode
from pegboard.scenes import SceneSpec, generate_scene
from pegboard.world import check_global_plan, dry_run, global_plan, initial_state, local_plan, search
from pegboard.world.actions import ground
from pegboard.world.goals import goal_spec
from pegboard.world.oracle import class_lower_bound, exhaustive_min_length, lower_bound, search_exact
from pegboard.world.state import part_kinds


def _random_scene(seed: int, n_pairs: int, dependent: bool) -> Scene:
    spec = SceneSpec(
        scene_id=f"h{seed}",
        n_pairs=n_pairs,
        dependency=Dependency.DEPENDENT if dependent else Dependency.INDEPENDENT,
        mode=TaskMode.MACRO,
        variant_rate=0.7,
        holding_rate=0.3,
    )
    return generate_scene(spec, seed)


scenes = st.builds(
    _random_scene,
    seed=st.integers(min_value=0, max_value=10_000),
    n_pairs=st.integers(min_value=1, max_value=3),
    dependent=st.booleans(),
).filter(lambda s: s.dependency is Dependency.INDEPENDENT or len(s.pairs) >= 2)


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scene=scenes)
def test_oracle_plans_of_random_scenes_dry_run_clean(scene: Scene) -> None:
    plan = global_plan(scene)
    report = check_global_plan(scene, plan)
    assert report.executable, report
    for pair in scene.goal_pairs:
        assert dry_run(scene, local_plan(scene, pair).nodes, goals=[pair]).goals[0].met or pair.female in {
            p.male for p in scene.goal_pairs
        }


@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(scene=scenes, data=st.data())
def test_dropping_or_reordering_a_required_step_is_caught(scene: Scene, data: st.DataObject) -> None:
    steps = [s.step for s in global_plan(scene).steps]
    # Every step of a minimal plan is required: dropping any one must break executability.
    i = data.draw(st.integers(min_value=0, max_value=len(steps) - 1))
    dropped = steps[:i] + steps[i + 1 :]
    assert not dry_run(scene, dropped).executable, f"dropping step {i} {steps[i].describe()} went unnoticed"
    # Moving a step before a step it depends on must be caught too.
    state = initial_state(scene)
    kinds = part_kinds(scene)
    needs_earlier = [k for k, s in enumerate(steps) if not ground(s, state, kinds).pre <= state]
    if needs_earlier:
        k = data.draw(st.sampled_from(needs_earlier))
        moved = [steps[k]] + steps[:k] + steps[k + 1 :]
        report = dry_run(scene, moved)
        assert not report.executable and report.unmet[0].step_index == 0


def _small_scenes(train: Suite) -> list[Scene]:
    out = list(train.scenes[::4])
    for seed in range(6):
        out.append(_random_scene(seed, 2, dependent=seed % 2 == 1))
    return out


def test_oracle_is_minimal_against_exhaustive_search(train_suite: Suite) -> None:
    for scene in _small_scenes(train_suite):
        goals = scene.goal_pairs
        best = exhaustive_min_length(scene, goals, max_depth=12)
        if best is None:  # too deep for plain BFS here; covered by larger max_depth in the slow test
            continue
        assert len(search(scene, goals)) == best, scene.id


@pytest.mark.slow
def test_oracle_is_minimal_on_two_pair_scenes_deep() -> None:
    for seed in range(20):
        scene = _random_scene(seed, 2, dependent=seed % 2 == 1)
        best = exhaustive_min_length(scene, scene.goal_pairs, max_depth=16)
        found = len(search(scene, scene.goal_pairs))
        # Dependent seeds can add a gear chain (4 pairs, optimum 17-18): then no plan within the search depth
        # exists, and the oracle's must be longer than it.
        assert found == best if best is not None else found > 16, (seed, best, found)


def test_heuristic_never_overestimates_along_the_optimal_path(bench100: Suite) -> None:
    for scene in bench100.scenes[:30]:
        steps = search(scene, scene.goal_pairs)
        spec = goal_spec(scene)
        state = initial_state(scene)
        kinds = part_kinds(scene)
        for k, step in enumerate(steps):
            assert class_lower_bound(state, spec) <= len(steps) - k, (scene.id, k)
            state = ground(step, state, kinds).apply(state)
        assert class_lower_bound(state, spec) == 0 and spec.met(state)


def test_exact_heuristic_never_overestimates_along_the_exact_optimal_path(bench100: Suite) -> None:
    for scene in bench100.scenes[:30]:
        steps = search_exact(scene, scene.goal_pairs)
        state = initial_state(scene)
        kinds = part_kinds(scene)
        for k, step in enumerate(steps):
            assert lower_bound(state, scene.goal_pairs) <= len(steps) - k, (scene.id, k)
            state = ground(step, state, kinds).apply(state)
        assert lower_bound(state, scene.goal_pairs) == 0


def test_every_bench100_oracle_plan_is_executable(bench100: Suite) -> None:
    lengths = []
    for scene in bench100.scenes:
        plan = global_plan(scene)
        report = check_global_plan(scene, plan)
        assert report.executable, (scene.id, report.unmet, report.errors)
        lengths.append(len(plan.steps))
    assert 15 <= sum(lengths) / len(lengths) <= 30


def test_baseline_pair_needs_exactly_four_steps(s0_ref_scene: Scene) -> None:
    plan = local_plan(s0_ref_scene, s0_ref_scene.goal_pairs[0])
    assert [n.action.value for n in plan.nodes] == ["localize", "pick", "localize", "insert"] or [
        n.action.value for n in plan.nodes
    ] == ["localize", "localize", "pick", "insert"]


def test_dependent_scenes_are_cheaper_globally_or_need_ordering(bench100: Suite) -> None:
    """In a dependent scene the pairs interfere: the global optimum saves steps over the per-pair local plans,
    or concatenating those local plans in some pair order is not executable."""
    for scene in (s for s in bench100.scenes if s.dependency is Dependency.DEPENDENT):
        locals_ = [local_plan(scene, p) for p in scene.goal_pairs]
        forward = [n for lp in locals_ for n in lp.nodes]
        backward = [n for lp in reversed(locals_) for n in lp.nodes]
        optimum = len(global_plan(scene).steps)
        interferes = (
            optimum < len(forward) or not dry_run(scene, forward).executable or not dry_run(scene, backward).executable
        )
        assert interferes, scene.id


def test_local_plans_of_gear_chain_exclude_prerequisite_steps(bench100: Suite) -> None:
    scene = next(
        s
        for s in bench100.scenes
        if any(p.type is PairType.GEAR_ON_GEAR and not s.part(p.female).mounted_on for p in s.goal_pairs)
    )
    pair = next(p for p in scene.goal_pairs if p.type is PairType.GEAR_ON_GEAR and not scene.part(p.female).mounted_on)
    nodes = local_plan(scene, pair).nodes
    assert all(n.target != pair.female or n.action.value == "localize" for n in nodes)
    assert nodes[-1].action.value == "insert" and nodes[-1].params["into"] == pair.female
