"""The paper's planning metrics (Tables II and III), computed against the true scene and the oracle.

Table II (per scene): global success = the GlobalPlan dry-runs executable on the true scene; unmet = number of
unmet precondition tokens in that dry run; out steps = plan length.

Table III (per pair) measures stage D on its own output, before stage S, so that the language model is
scored and not what JS-Trans or the fallback added:
- *succeeded*: stage D produced the pair's plan itself, i.e. an LLM attempt passed the sanity check within the
  round limit (or the plan is an oracle's); a fallback plan is a failure. This is the one definition of the
  name, shared with :class:`pegboard.planning.decompose.metrics.DecomposeMetrics`;
- *first-try success*: its first LLM attempt was accepted by the sanity check;
- *recovery*: among pairs whose first attempt failed, the share that still ended with an accepted attempt
  (not the deterministic fallback);
- *extra attempts*: attempts beyond the first;
- *optimal prune*: the stage-D plan holds exactly the basic steps of the oracle's minimal plan for the same
  parts (as a multiset of ``action(target, roles)``); *over-pruned* steps are oracle steps it lacks,
  *under-pruned* steps are steps it has beyond the oracle's;
- *executable after S* (a separate column, not an LLM metric): the pair's final, augmented local plan achieves
  its goal in a dry run on the true scene (goal pairs it structurally depends on assembled first).

Plans speak perception's instance ids. Every function that compares a plan with the scene takes the
``association`` (instance id -> scene part id, from :func:`pegboard.evaluation.association.associate`) and
translates through it first. Goals are equivalence classes (:mod:`pegboard.world.goals`): a planner pair made
of interchangeable twins of a goal pair's parts counts as that goal pair, one-to-one.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

from pegboard.evaluation.association import translate_local_plan
from pegboard.model import (
    BASIC_ACTIONS,
    CheckReport,
    Dependency,
    GlobalPlan,
    LocalPlan,
    Pair,
    PlanSource,
    PlanStep,
    Scene,
)
from pegboard.world import ground, initial_state, part_kinds, simulate
from pegboard.world.goals import assign_goals, goal_spec
from pegboard.world.oracle import prerequisite_pairs, search_exact


def _signature(step: PlanStep) -> str:
    return step.describe()


@dataclass(frozen=True)
class PairMetrics:
    """Table III quantities of one pair."""

    scene_id: str
    pair_id: str
    succeeded: bool
    """Stage D's own plan (accepted LLM attempt or oracle), not the fallback."""
    executable_after_s: bool | None
    """The final augmented plan achieves the goal on the truth (None when no final plan was given)."""
    attempts: int
    first_try: bool
    recovered: bool | None
    """None when the first try succeeded (nothing to recover from)."""
    optimal: bool
    over_pruned: int
    under_pruned: int


@dataclass(frozen=True)
class SceneMetrics:
    """Table II quantities of one scene."""

    scene_id: str
    dependency: str
    success: bool
    unmet: int
    out_steps: int


def scene_pair_of(scene: Scene, plan: LocalPlan) -> Pair | None:
    """The scene pair a local plan (in scene ids) is for: the pair with its (male, female); else a goal pair,
    then any pair, whose parts are interchangeable twins of them; else the pair with its pair id."""
    if plan.male is not None and plan.female is not None:
        exact = next((p for p in scene.pairs if (p.male, p.female) == (plan.male, plan.female)), None)
        if exact is not None:
            return exact
        catalogue = {p.id: p.catalogue_id for p in scene.parts}
        for candidates in (scene.goal_pairs, scene.pairs):
            hit = assign_goals([(plan.male, plan.female)], candidates, catalogue)
            if hit:
                return scene.pair(next(iter(hit)))
        return None
    return next((p for p in scene.pairs if p.id == plan.pair_id), None)


def pair_metrics(scene: Scene, plan: LocalPlan, association: Mapping[str, str] | None = None, *,
                 final: LocalPlan | None = None) -> PairMetrics:
    """Table III quantities of one pair: ``plan`` is stage D's output for it, ``final`` (optional) the same
    pair's plan after stage S (see the module docstring for every definition).

    ``association`` maps the plans' instance ids to scene part ids (None: they already use scene ids). The
    oracle a plan is compared with is the minimal plan for the very parts it chose (a twin may stand in for a
    goal part). Raises ``KeyError`` when the plan is for a pair the scene does not have (a pair-selection
    error; count those with :func:`selection_metrics`).
    """
    mapping = dict(association) if association is not None else None
    if mapping is not None:
        plan = translate_local_plan(plan, mapping)
        final = translate_local_plan(final, mapping) if final is not None else None
    pair = scene_pair_of(scene, plan)
    if pair is None:
        raise KeyError(f"scene {scene.id} has no pair {plan.pair_id} ({plan.male} -> {plan.female})")
    kinds = part_kinds(scene)
    start = initial_state(scene)
    prereqs = prerequisite_pairs(scene, pair)
    if prereqs:
        for step in search_exact(scene, prereqs):
            start = ground(step, start, kinds).apply(start)
    executable: bool | None = None
    if final is not None:
        outcomes = simulate(final.topological_order(), start, kinds)
        end = outcomes[-1].state_after if outcomes else start
        executable = all(not o.missing and o.error is None for o in outcomes) and goal_spec(scene, [pair]).met(end)
    chosen = pair
    if plan.male is not None and plan.female is not None:
        chosen = pair.model_copy(update={"male": plan.male, "female": plan.female})
    oracle_nodes = [s for s in search_exact(scene, [chosen], start=start) if s.action in BASIC_ACTIONS]
    attempts = len(plan.attempts)
    first_try = bool(plan.attempts) and plan.attempts[0].accepted
    recovered: bool | None = None
    if plan.attempts and not first_try:
        recovered = plan.source is PlanSource.LLM and any(a.accepted for a in plan.attempts)
    succeeded = plan.source is PlanSource.ORACLE or (
        plan.source is PlanSource.LLM and any(a.accepted for a in plan.attempts))
    oracle = Counter(_signature(s) for s in oracle_nodes)
    ours = Counter(_signature(s) for s in plan.nodes)
    over = sum((oracle - ours).values())
    under = sum((ours - oracle).values())
    return PairMetrics(
        scene_id=scene.id,
        pair_id=pair.id,
        succeeded=succeeded,
        executable_after_s=executable,
        attempts=attempts,
        first_try=first_try,
        recovered=recovered,
        optimal=over == 0 and under == 0,
        over_pruned=over,
        under_pruned=under,
    )


@dataclass(frozen=True)
class SelectionMetrics:
    """Pair selection of one scene against the task's ground truth."""

    scene_id: str
    selected: int
    correct: int
    missed: int
    spurious: int


def selection_metrics(
    scene: Scene, plans: Sequence[LocalPlan], association: Mapping[str, str] | None = None
) -> SelectionMetrics:
    """How the planner's selected pairs compare with the task's goal pairs, as equivalence classes.

    ``association`` maps instance ids to scene part ids (None: the plans already use scene ids). A selected
    (male, female) is correct when it is assigned to a goal pair whose parts it equals or has interchangeable
    twins of, one-to-one (:func:`pegboard.world.goals.assign_goals`).
    """
    mapping = dict(association or {})
    chosen = sorted({
        (mapping.get(lp.male, lp.male), mapping.get(lp.female, lp.female))
        for lp in plans if lp.male is not None and lp.female is not None
    })
    goals = scene.goal_pairs
    correct = len(assign_goals(chosen, goals, {p.id: p.catalogue_id for p in scene.parts}))
    return SelectionMetrics(
        scene_id=scene.id,
        selected=len(plans),
        correct=correct,
        missed=len(goals) - correct,
        spurious=len(chosen) - correct,
    )


def scene_metrics(scene: Scene, plan: GlobalPlan, report: CheckReport) -> SceneMetrics:
    """Table II quantities of one scene's global plan and its dry-run report."""
    return SceneMetrics(
        scene_id=scene.id,
        dependency=scene.dependency.value,
        success=report.executable,
        unmet=report.unmet_count + len(report.errors),
        out_steps=len(plan.steps),
    )


def _pct(values: Sequence[bool]) -> float:
    return round(100.0 * sum(values) / len(values), 2) if values else float("nan")


def _mean(values: Sequence[float]) -> float:
    return round(sum(values) / len(values), 2) if values else float("nan")


def table2(scenes: Sequence[SceneMetrics]) -> dict[str, float]:
    """The Table II row: success % (global, independent, dependent), avg unmet, avg out steps."""
    indep = [s.success for s in scenes if s.dependency == Dependency.INDEPENDENT.value]
    dep = [s.success for s in scenes if s.dependency == Dependency.DEPENDENT.value]
    return {
        "success_rate_global": _pct([s.success for s in scenes]),
        "avg_unmet": _mean([s.unmet for s in scenes]),
        "avg_out_steps": _mean([s.out_steps for s in scenes]),
        "success_rate_independent": _pct(indep),
        "success_rate_dependent": _pct(dep),
        "scenes": len(scenes),
    }


def table3(pairs: Sequence[PairMetrics]) -> dict[str, float | str]:
    """The Table III row: pairs succeeded, executable after S, first-try %, recovery %, extra attempts, optimal
    prune %, over/under (rates over pairs with LLM attempts are NaN for a row without any, e.g. the oracle)."""
    with_attempts = [p for p in pairs if p.attempts]
    needing_recovery = [p for p in with_attempts if p.recovered is not None]
    after_s = [p.executable_after_s for p in pairs if p.executable_after_s is not None]
    return {
        "pairs_succeeded": f"{sum(p.succeeded for p in pairs)}/{len(pairs)}",
        "pairs_executable_after_s": f"{sum(after_s)}/{len(after_s)}" if after_s else "n/a",
        "first_try_success_rate": _pct([p.first_try for p in with_attempts]),
        "recovery_rate": _pct([bool(p.recovered) for p in needing_recovery]),
        "avg_extra_attempts": _mean([p.attempts - 1 for p in with_attempts]),
        "optimal_prune_rate": _pct([p.optimal for p in pairs]),
        "avg_over_pruned_steps": _mean([p.over_pruned for p in pairs]),
        "avg_under_pruned_steps": _mean([p.under_pruned for p in pairs]),
    }


def as_rows(items: Sequence[PairMetrics] | Sequence[SceneMetrics]) -> list[dict[str, object]]:
    """Plain dicts for JSON reports."""
    return [asdict(i) for i in items]
