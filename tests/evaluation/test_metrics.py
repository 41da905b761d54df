"""Table II/III metrics against the oracle: perfect plans score perfectly, and each defect moves its metric."""

from __future__ import annotations

from pegboard.evaluation.metrics import pair_metrics, scene_metrics, table2, table3
from pegboard.model import BASIC_ACTIONS, ActionName, Attempt, LocalPlan, PlanSource, PlanStep, Suite
from pegboard.world import check_global_plan, global_plan, local_plan


def _basic(plan: LocalPlan) -> LocalPlan:
    return plan.model_copy(update={"nodes": [n for n in plan.nodes if n.action in BASIC_ACTIONS], "edges": []})


def test_oracle_local_plans_are_optimal_and_succeed(bench100: Suite) -> None:
    # Stage D's output is basic actions: the oracle's basic steps are optimal; its full plan is executable.
    rows = []
    for scene in bench100.scenes[:25]:
        for pair in scene.goal_pairs:
            oracle = local_plan(scene, pair)
            rows.append(pair_metrics(scene, _basic(oracle), final=oracle))
    t3 = table3(rows)
    total = len(rows)
    assert t3["pairs_succeeded"] == f"{total}/{total}" and t3["pairs_executable_after_s"] == f"{total}/{total}"
    assert t3["optimal_prune_rate"] == 100.0
    assert t3["avg_over_pruned_steps"] == 0.0 and t3["avg_under_pruned_steps"] == 0.0


def test_a_fallback_plan_is_a_stage_d_failure_even_when_it_is_right(s0_ref_scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    oracle = local_plan(s0_ref_scene, pair)
    fallback = oracle.model_copy(update={"source": PlanSource.FALLBACK,
                                         "attempts": [Attempt(index=i, fail=["FAIL: x"]) for i in range(1, 6)]})
    m = pair_metrics(s0_ref_scene, fallback, final=oracle)
    assert (m.succeeded, m.executable_after_s, m.optimal) == (False, True, True)


def test_extra_and_missing_steps_are_counted(s0_ref_scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    oracle = local_plan(s0_ref_scene, pair)
    extra = oracle.model_copy(
        update={"nodes": [PlanStep(id="x", action=ActionName.LOCALIZE, target=pair.female), *oracle.nodes]}
    )
    m = pair_metrics(s0_ref_scene, extra, final=extra)
    assert (m.executable_after_s, m.optimal, m.over_pruned, m.under_pruned) == (True, False, 0, 1)
    missing = oracle.model_copy(update={"nodes": oracle.nodes[1:]})
    m = pair_metrics(s0_ref_scene, missing, final=missing)
    assert (m.executable_after_s, m.over_pruned, m.under_pruned) == (False, 1, 0)


def test_attempt_bookkeeping(s0_ref_scene) -> None:
    pair = s0_ref_scene.goal_pairs[0]
    nodes = local_plan(s0_ref_scene, pair).nodes
    recovered = LocalPlan(
        pair_id=pair.id,
        nodes=nodes,
        source=PlanSource.LLM,
        attempts=[Attempt(index=1, fail=["FAIL: x"]), Attempt(index=2, accepted=True)],
    )
    fallback = recovered.model_copy(
        update={"source": PlanSource.FALLBACK, "attempts": [Attempt(index=i, fail=["FAIL: x"]) for i in range(1, 6)]}
    )
    first = recovered.model_copy(update={"attempts": [Attempt(index=1, accepted=True)]})
    rows = [pair_metrics(s0_ref_scene, p) for p in (recovered, fallback, first)]
    t3 = table3(rows)
    assert t3["first_try_success_rate"] == round(100 / 3, 2)
    assert t3["recovery_rate"] == 50.0
    assert t3["avg_extra_attempts"] == round((1 + 4 + 0) / 3, 2)


def test_table2_splits_by_dependency(bench100: Suite) -> None:
    rows = []
    for scene in bench100.scenes[70:85]:
        plan = global_plan(scene)
        rows.append(scene_metrics(scene, plan, check_global_plan(scene, plan)))
    t2 = table2(rows)
    assert t2["success_rate_global"] == 100.0 and t2["avg_unmet"] == 0.0
    assert t2["success_rate_independent"] == 100.0 and t2["success_rate_dependent"] == 100.0
    broken = bench100.scenes[0]
    plan = global_plan(broken)
    plan = plan.model_copy(update={"steps": plan.steps[1:]})
    row = scene_metrics(broken, plan, check_global_plan(broken, plan))
    assert not row.success and row.unmet >= 1
