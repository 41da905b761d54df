"""Stage T (TOPO): global graph, Algorithm 4 projection, safeguards, pruning, staged sort, cycles."""

from __future__ import annotations

from functools import cache

import pytest

from pegboard.evaluation.association import associate, translate_global_plan, translate_local_plan
from pegboard.model import ActionName, GlobalPlan, LocalPlan, PlanStep, Scene
from pegboard.perception.standin import NoisyTruthPerception
from pegboard.planning.topo import (
    ABLATIONS,
    TopoConfig,
    TopoCycleError,
    TopoInputError,
    build_global_graph,
    merge,
    topo,
)
from pegboard.planning.topo.dependencies import provides
from pegboard.planning.topo.graph import Node, find_cycle, gripper_blocks
from pegboard.planning.topo.sort import decompose_chains
from pegboard.scenes import load_suite
from pegboard.world.actions import ground
from pegboard.world.checker import dry_run
from pegboard.world.oracle import local_plan
from pegboard.world.state import initial_state, part_kinds
from pegboard.world.tokens import tok


@cache
def bench() -> dict[str, Scene]:
    return {s.id: s for s in load_suite("bench100").scenes}


@cache
def oracle_plans(scene_id: str) -> tuple[LocalPlan, ...]:
    scene = bench()[scene_id]
    return tuple(local_plan(scene, p) for p in scene.goal_pairs)


def run(scene_id: str, config: TopoConfig | None = None):  # type: ignore[no-untyped-def]
    scene = bench()[scene_id]
    return merge(list(oracle_plans(scene_id)), initial_state(scene), part_kinds(scene), scene_id, config)


def executable(scene_id: str, plan: GlobalPlan) -> bool:
    report = dry_run(bench()[scene_id], [s.step for s in plan.steps], gids=[s.gid for s in plan.steps])
    return report.executable


def contiguous_pairs(plan: GlobalPlan) -> bool:
    """Each pair's steps form one block of the sequence."""
    seen: list[str] = []
    for step in plan.steps:
        if not seen or seen[-1] != step.pair_id:
            if step.pair_id in seen:
                return False
            seen.append(step.pair_id)
    return True


def test_global_ids_implicit_chain_and_pre_eff_from_the_action_table() -> None:
    scene = bench()["b100_i12"]
    plans = list(oracle_plans("b100_i12"))
    graph, deltas = build_global_graph(plans, initial_state(scene), part_kinds(scene))
    first = plans[0]
    gids = [f"{first.pair_id}::{n.id}" for n in first.nodes]
    assert graph.pair_nodes[first.pair_id] == gids
    assert [(u, v) for u, v in graph.edges() if u in gids] == list(zip(gids, gids[1:], strict=False))
    # Pre/Eff are the action table's, grounded along the pair's own plan from S0.
    state = initial_state(scene)
    for node_id, step in zip(gids, first.nodes, strict=True):
        action = ground(step, state, part_kinds(scene))
        assert graph.nodes[node_id].pre == action.pre
        # Eff is the effective change in the pair's own state (no-op adds and deletes left out, as in
        # Delta(F_i)); every atom the action may falsify stays in ``deletes`` for threat analysis.
        assert graph.nodes[node_id].eff == {(t, True) for t in action.add - state} | {
            (t, False) for t in action.delete & state
        }
        assert graph.nodes[node_id].deletes == action.delete
        state = action.apply(state)
    # Delta(F_i) is the pair's net change: no-ops filtered, the goal token among its adds.
    male, female = first.nodes[-1].target, first.nodes[-1].params["into"]
    assert (tok("inserted", male, str(female)), True) in deltas[first.pair_id]
    assert all(value != (atom in initial_state(scene)) for atom, value in deltas[first.pair_id])


def _node(pre: set[str]) -> Node:
    step = PlanStep(id="v1", action=ActionName.PICK, target="peg_1")
    return Node("p2::v1", "p2", 1, 0, step, frozenset(tok(*t.split(":")) for t in pre), frozenset())


def test_projection_criterion() -> None:
    s0 = frozenset({tok("movable", "peg_1"), tok("clear", "peg_1")})
    needs_gripper = _node({"gripper_free", "movable:peg_1", "clear:peg_1"})
    gives = frozenset({(tok("gripper_free"), True), (tok("fixed", "peg_9"), True)})
    assert provides(gives, needs_gripper, s0)  # covers the unmet gripper_free
    # Nothing projects (fixed(peg_9) is not a precondition).
    assert not provides(frozenset({(tok("fixed", "peg_9"), True)}), needs_gripper, s0)
    # A projected literal that makes a needed atom false, or touches one already true in S0: no edge.
    assert not provides(frozenset({(tok("clear", "peg_1"), False)}), needs_gripper, s0)
    assert not provides(frozenset({(tok("gripper_free"), True), (tok("clear", "peg_1"), True)}), needs_gripper, s0)


def test_independent_scene_gets_sequential_safeguard_and_is_executable() -> None:
    result = run("b100_i12")
    assert not result.cross.edges
    pairs = [p.pair_id for p in oracle_plans("b100_i12")]
    assert result.cross.sequential[0] == (f"{pairs[0]}::v4", f"{pairs[1]}::v1")
    assert executable("b100_i12", result.plan)
    assert contiguous_pairs(result.plan)
    assert [s.pair_id for s in result.plan.steps][0] == pairs[0]


def test_gripper_held_scene_prunes_duplicate_releases_with_bypass() -> None:
    result = run("b100_i40")
    releases_in = sum(1 for p in oracle_plans("b100_i40") for n in p.nodes if n.action is ActionName.RELEASE)
    releases_out = sum(1 for s in result.plan.steps if s.step.action is ActionName.RELEASE)
    assert releases_in == 4 and releases_out == 1
    assert len(result.pruning.removed_nodes) == 3
    assert result.pruning.bypass_edges  # localize -> pick kept reachable around each removed release
    assert result.reduction_ratio > 0
    assert executable("b100_i40", result.plan)
    # Without pruning the duplicate releases stay and the plan fails.
    assert not executable("b100_i40", run("b100_i40", ABLATIONS["w.o. prune"]).plan)


@pytest.mark.parametrize(
    ("scene_id", "mechanism"),
    [("b100_d06", "cross-stacking"), ("b100_d12", "cross-holding"), ("b100_d05", "gear chain")],
)
def test_dependent_scenes_get_cross_edges_and_execute(scene_id: str, mechanism: str) -> None:
    result = run(scene_id)
    assert result.cross.edges, mechanism
    assert executable(scene_id, result.plan), mechanism


@pytest.mark.parametrize("scene_id", ["b100_d06", "b100_d12"])
def test_without_cross_inference_dependent_scenes_fail(scene_id: str) -> None:
    assert not executable(scene_id, run(scene_id, ABLATIONS["w.o. cross"]).plan)


def test_cross_holding_pair_goes_first() -> None:
    result = run("b100_d12")
    held = bench()["b100_d12"].held_part
    first_insert = next(s for s in result.plan.steps if s.step.action is ActionName.INSERT)
    assert first_insert.step.target == held


def test_mutual_providers_form_a_cycle_that_is_named() -> None:
    with pytest.raises(TopoCycleError) as info:
        run("b100_i40", TopoConfig(resolve_mutual=False))
    cycle = info.value.cycle
    assert cycle[0] == cycle[-1] and len(cycle) > 2
    assert len({g.split("::")[0] for g in cycle}) >= 2
    assert " -> ".join(cycle) in str(info.value)
    # The resolved default keeps the earlier pair as provider and records what it rejected.
    assert run("b100_i40").cross.rejected


def test_find_cycle_on_a_dag_is_none() -> None:
    scene = bench()["b100_d05"]
    graph, _ = build_global_graph(list(oracle_plans("b100_d05")), initial_state(scene), part_kinds(scene))
    assert find_cycle(graph) is None


def test_chain_decomposition_cuts_external_contacts() -> None:
    scene = bench()["b100_d05"]
    result = run("b100_d05")
    graph, _ = build_global_graph(list(oracle_plans("b100_d05")), initial_state(scene), part_kinds(scene))
    for u, v in result.cross.edges:
        graph.add_edge(u, v)
    chains = decompose_chains(graph)
    members = [g for c in chains for g in c.members]
    assert sorted(members) == sorted(graph.nodes)  # a partition
    contacts = {g for e in result.cross.edges for g in e}
    blocks = gripper_blocks(graph)
    assert any(len(b) > 1 and contacts & set(b) for b in blocks.values())  # a cross edge into a gripper block
    for chain in chains:
        if len(chain.members) > 1:
            # A chain is contact-free, or it is one whole gripper block that a cross edge points into.
            assert not contacts & set(chain.members) or blocks[chain.members[0]] == chain.members
            assert all(b in graph.succ[a] for a, b in zip(chain.members, chain.members[1:], strict=False))
        for g in chain.members:  # blocks are never split across chains
            assert set(blocks[g]) <= set(chain.members)


def test_without_staging_pairs_interleave() -> None:
    staged, plain = run("b100_d05"), run("b100_d05", ABLATIONS["w.o. stage"])
    assert {s.gid for s in staged.plan.steps} == {s.gid for s in plain.plan.steps}
    assert [s.gid for s in staged.plan.steps] != [s.gid for s in plain.plan.steps]
    def switches(plan: GlobalPlan) -> int:
        return sum(a.pair_id != b.pair_id for a, b in zip(plan.steps, plan.steps[1:], strict=False))

    assert switches(plain.plan) > switches(staged.plan)


@pytest.mark.parametrize("scene_id", ["b100_d17", "b100_d21"])
def test_initial_link_protection_fixes_what_the_paper_algorithm_misses(scene_id: str) -> None:
    # Another pair's step destroys a token this pair takes from the initial state; Algorithms 4-6 alone
    # do not order them, the initial-link protection does.
    assert not executable(scene_id, run(scene_id, ABLATIONS["T0 paper-only"]).plan)
    result = run(scene_id)
    assert result.protection.edges
    assert executable(scene_id, result.plan)


def test_oracle_local_plans_plus_topo_execute_on_all_of_bench100() -> None:
    failures = [sid for sid in bench() if not executable(sid, run(sid).plan)]
    assert failures == []


def test_topo_entry_point_uses_the_perceived_state() -> None:
    scene = bench()["b100_d06"]
    obs = NoisyTruthPerception(seed=0).observe(scene)
    # Perception names parts its own way: speak its ids to TOPO, translate back to dry-run on the truth.
    to_scene = associate(obs, scene)
    to_instance = {part: inst for inst, part in to_scene.items()}
    plans = [translate_local_plan(p, to_instance) for p in oracle_plans("b100_d06")]
    plan = topo(plans, obs, scene.id)
    assert isinstance(plan, GlobalPlan) and plan.planner == "topo" and plan.scene_id == scene.id
    assert executable("b100_d06", translate_global_plan(plan, to_scene))


def test_ungroundable_step_is_kept_or_rejected_when_strict() -> None:
    scene = bench()["b100_i12"]
    plans = list(oracle_plans("b100_i12"))
    last = plans[0].nodes[-1]
    wrong = last.model_copy(update={"params": {"into": "gripper"}})  # the gripper is no female part
    bad = plans[0].model_copy(update={"nodes": [*plans[0].nodes[:-1], wrong]})
    bad_plans = [bad, *plans[1:]]
    kinds, s0 = part_kinds(scene), initial_state(scene)
    with pytest.raises(TopoInputError, match=plans[0].pair_id):
        merge(bad_plans, s0, kinds, scene.id, TopoConfig(strict=True))
    result = merge(bad_plans, s0, kinds, scene.id)
    assert result.ungrounded


def test_duplicate_pair_is_an_input_error() -> None:
    scene = bench()["b100_i12"]
    plan = oracle_plans("b100_i12")[0]
    with pytest.raises(TopoInputError, match="two local plans"):
        merge([plan, plan], initial_state(scene), part_kinds(scene), scene.id)
