"""Properties of TOPO on the oracle's local plans: executable, a linear extension of its own graph, gripper
blocks unsplit, and independent of the order of the pairs and of the nodes inside each local plan.

Scenes come from bench100 and from the generator's whole space (both dependency kinds, the gripper often
held, many variants); the default profile is bounded, ``make test-slow`` runs the longer one.
"""

from __future__ import annotations

from functools import cache

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from pegboard.graphs import is_linear_extension
from pegboard.model import Dependency, LocalPlan, Scene
from pegboard.planning.topo import merge
from pegboard.planning.topo.graph import gripper_blocks, uses_gripper
from pegboard.planning.topo.pipeline import TopoResult
from pegboard.scenes import load_suite
from pegboard.scenes.generator import GenerationError, SceneSpec, generate_scene
from pegboard.world.checker import dry_run
from pegboard.world.oracle import local_plan
from pegboard.world.state import initial_state, part_kinds


@cache
def bench() -> dict[str, Scene]:
    return {s.id: s for s in load_suite("bench100").scenes}


_PLANS: dict[str, tuple[LocalPlan, ...]] = {}


def oracle_plans(scene: Scene) -> tuple[LocalPlan, ...]:
    """The oracle's local plans (cached for bench100 scenes, whose ids are unique)."""
    if not scene.id.startswith("b100_"):
        return tuple(local_plan(scene, p) for p in scene.goal_pairs)
    if scene.id not in _PLANS:
        _PLANS[scene.id] = tuple(local_plan(scene, p) for p in scene.goal_pairs)
    return _PLANS[scene.id]


def shuffled(plan: LocalPlan, order: list[int]) -> LocalPlan:
    """The same local DAG with its node list permuted (edges made explicit so the DAG is unchanged)."""
    nodes = [plan.nodes[i] for i in order]
    return plan.model_copy(update={"nodes": nodes, "edges": plan.chain_edges()})


def blocks_unsplit(result: TopoResult) -> bool:
    """No other pair's gripper step runs strictly inside a pair's gripper block."""
    assert result.graph is not None
    steps = result.plan.steps
    position = {s.gid: i for i, s in enumerate(steps)}
    for block in {b for b in gripper_blocks(result.graph).values() if len(b) > 1}:
        pair = result.graph.nodes[block[0]].pair_id
        inside = steps[position[block[0]] + 1 : position[block[-1]]]
        if any(s.pair_id != pair and uses_gripper(result.graph.nodes[s.gid]) for s in inside):
            return False
    return True


def check(scene: Scene, plans: list[LocalPlan]) -> None:
    result = merge(plans, initial_state(scene), part_kinds(scene), scene.id)
    report = dry_run(scene, [s.step for s in result.plan.steps], gids=[s.gid for s in result.plan.steps])
    assert report.executable, (scene.id, [p.pair_id for p in plans], [(u.gid, u.missing) for u in report.unmet])
    assert result.graph is not None
    assert is_linear_extension([s.gid for s in result.plan.steps], result.graph.dag)
    assert blocks_unsplit(result), [s.gid for s in result.plan.steps]


def test_bench100_merges_are_linear_extensions_with_unsplit_blocks() -> None:
    for scene in bench().values():
        check(scene, list(oracle_plans(scene)))


@st.composite
def permuted_bench(draw: st.DrawFn) -> tuple[Scene, list[LocalPlan]]:
    scene = bench()[draw(st.sampled_from(sorted(bench())))]
    plans = draw(st.permutations(list(oracle_plans(scene))))
    return scene, [shuffled(p, draw(st.permutations(range(len(p.nodes))))) for p in plans]


@st.composite
def generated(draw: st.DrawFn) -> tuple[Scene, list[LocalPlan]]:
    spec = SceneSpec(
        scene_id="prop",
        n_pairs=draw(st.integers(2, 7)),
        dependency=draw(st.sampled_from(list(Dependency))),
        holding_rate=draw(st.sampled_from([0.0, 0.5, 1.0])),
        variant_rate=draw(st.sampled_from([0.45, 0.8, 1.0])),
    )
    try:
        scene = generate_scene(spec, draw(st.integers(0, 2**31 - 1)))
    except GenerationError:
        scene = generate_scene(spec.__class__(scene_id="prop", n_pairs=2), 0)
    plans = draw(st.permutations(list(oracle_plans(scene))))
    return scene, [shuffled(p, draw(st.permutations(range(len(p.nodes))))) for p in plans]


BOUNDED = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
LONG = settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@BOUNDED
@given(permuted_bench())
def test_pair_and_node_order_never_change_executability_on_bench100(case: tuple[Scene, list[LocalPlan]]) -> None:
    check(*case)


@BOUNDED
@given(generated())
def test_topo_on_oracle_locals_is_executable_on_generated_scenes(case: tuple[Scene, list[LocalPlan]]) -> None:
    check(*case)


@pytest.mark.slow
@LONG
@given(permuted_bench())
def test_pair_and_node_order_long_profile(case: tuple[Scene, list[LocalPlan]]) -> None:
    check(*case)


@pytest.mark.slow
@LONG
@given(generated())
def test_generated_scenes_long_profile(case: tuple[Scene, list[LocalPlan]]) -> None:
    check(*case)
