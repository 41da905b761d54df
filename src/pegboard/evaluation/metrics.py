"""The paper's planning metrics (Tables II and III), computed against the true scene and the oracle.

Table II (per scene): global success = the GlobalPlan dry-runs executable on the true scene *and* assembles
nothing the task did not ask for; unmet = number of unmet precondition tokens in that dry run; out steps =
plan length. *Over-selected* pairs are assembled (or selected) pairs that are neither a goal pair nor a
prerequisite of one in the truth (:func:`pegboard.world.goals.prerequisite_closure`: the pair that mounts a
goal's female that is not fixed at scene start); a plan that assembles 16 pairs for a 4-pair task is
executable but not a success. *Prerequisites added* are selected pairs that are such prerequisites.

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
from pegboard.world.actions import ACTION_TABLE, RoleSource
from pegboard.world.goals import Combination, assign_goals, goal_spec, prerequisite_closure
from pegboard.world.oracle import OracleError, search_exact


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
    """Executable and no over-selected pair."""
    unmet: int
    out_steps: int
    executable: bool
    """The global plan dry-runs executable on the true scene and meets the goal class."""
    over_selected: int
    """Pairs the plan assembles (or the planner selected) that are neither goals nor their prerequisites."""
    prerequisites_added: int
    """Pairs the plan assembles (or the planner selected) that are not goals but prerequisites of goals."""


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
    error; count those with :func:`selection_metrics`), and when no plan assembles the parts it chose.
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
    chosen = pair
    if plan.male is not None and plan.female is not None:
        chosen = pair.model_copy(update={"male": plan.male, "female": plan.female})
    # The pairs the chosen parts need first (a loose hub gear mounted), as stage D plans them: assembled before.
    prereqs = list(prerequisite_closure(scene, [chosen])[1:])
    try:
        if prereqs:
            for step in search_exact(scene, prereqs):
                start = ground(step, start, kinds).apply(start)
        oracle_steps = search_exact(scene, [chosen], start=start)
    except OracleError as err:
        # The plan chose parts that cannot be assembled in this scene (e.g. a twin already taken): a selection
        # error, counted by selection_metrics like a pair the scene does not have.
        raise KeyError(f"scene {scene.id}: no plan assembles {plan.male} -> {plan.female} ({err})") from None
    executable: bool | None = None
    if final is not None:
        outcomes = simulate(final.topological_order(), start, kinds)
        end = outcomes[-1].state_after if outcomes else start
        executable = all(not o.missing and o.error is None for o in outcomes) and goal_spec(scene, [pair]).met(end)
    oracle_nodes = [s for s in oracle_steps if s.action in BASIC_ACTIONS]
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
    """Goal pairs met by a selected pair (as classes, one-to-one)."""
    missed: int
    spurious: int
    """Selected pairs that are neither a goal pair nor a prerequisite of one (over-selection)."""
    prerequisites_added: int = 0
    """Selected pairs that are not goals but prerequisites of goals (see the module docstring)."""


def _scene_ids(scene: Scene, combos: Sequence[Combination], association: Mapping[str, str] | None,
               where: str) -> list[Combination]:
    """``combos`` in scene part ids, distinct and sorted; without an association they must already be."""
    if association is not None:
        mapping = dict(association)
        return sorted({(mapping.get(m, m), mapping.get(f, f)) for m, f in combos})
    known = {p.id for p in scene.parts}
    foreign = sorted({x for c in combos for x in c} - known)
    if foreign:
        raise ValueError(f"{where}: scene {scene.id} has no parts {', '.join(foreign)}; pass the association "
                         "(pegboard.evaluation.association.associate) for a plan in perception's ids")
    return sorted(set(combos))


def selection_counts(scene: Scene, combos: Sequence[Combination]) -> tuple[int, int, int]:
    """(goals met, prerequisites added, over-selected) for distinct (male, female) combinations in scene ids.

    Goals are met first, as classes and one-to-one (:func:`pegboard.world.goals.assign_goals`), so that a twin
    chosen in place of a goal part is never counted against the selection; what the goals cannot absorb is
    then matched against the goals' prerequisite closure, and the rest is over-selection.
    """
    spec = goal_spec(scene)
    closure = prerequisite_closure(scene)
    combos = sorted(set(combos))
    correct = len(assign_goals(combos, spec.goals, spec.catalogue, exact_only=spec.preassembled))
    absorbed = len(assign_goals(combos, closure, spec.catalogue, exact_only=spec.preassembled))
    return correct, absorbed - correct, len(combos) - absorbed


def planned_assemblies(steps: Sequence[PlanStep]) -> list[Combination]:
    """The (male, female) combinations a plan's steps make ``inserted``, read from the action table's add
    effects (the roles bound to the step's target and part-id params), in step order."""
    out: list[Combination] = []
    for step in steps:
        schema = ACTION_TABLE[step.action]
        binding: dict[str, str] = {}
        for role in schema.roles:
            if role.source is RoleSource.TARGET:
                binding[role.name] = step.target
            elif role.source is RoleSource.PARAM:
                value = step.params.get(role.param or role.name)
                if isinstance(value, str):
                    binding[role.name] = value
        for template in schema.add:
            if template.key == "inserted" and all(r in binding for r in template.roles):
                male, female = (binding[r] for r in template.roles)
                out.append((male, female))
    return out


def selection_metrics(
    scene: Scene, plans: Sequence[LocalPlan], association: Mapping[str, str] | None = None
) -> SelectionMetrics:
    """How the planner's selected pairs compare with the task's goal pairs, as equivalence classes.

    ``association`` maps instance ids to scene part ids (None: the plans already use scene ids). A selected
    (male, female) is correct when it is assigned to a goal pair whose parts it equals or has interchangeable
    twins of, one-to-one (:func:`pegboard.world.goals.assign_goals`); one that is not, but is a prerequisite
    of a goal (:func:`pegboard.world.goals.prerequisite_closure`), is a prerequisite added; the rest are
    spurious (over-selection).
    """
    mapping = dict(association or {})
    chosen = sorted({
        (mapping.get(lp.male, lp.male), mapping.get(lp.female, lp.female))
        for lp in plans if lp.male is not None and lp.female is not None
    })
    correct, prerequisites, over = selection_counts(scene, chosen)
    return SelectionMetrics(
        scene_id=scene.id,
        selected=len(plans),
        correct=correct,
        missed=len(scene.goal_pairs) - correct,
        spurious=over,
        prerequisites_added=prerequisites,
    )


def scene_metrics(
    scene: Scene,
    plan: GlobalPlan,
    report: CheckReport,
    association: Mapping[str, str] | None = None,
    *,
    selected: Sequence[LocalPlan] | None = None,
) -> SceneMetrics:
    """Table II quantities of one scene's global plan and its dry-run report.

    Over-selection is counted on ``selected`` (the planner's local plans, with male and female) when given,
    else on the pairs the global plan assembles (its insert steps). ``association`` maps their instance ids
    to scene part ids; without it they must name scene parts (``ValueError`` otherwise, so that a plan in
    perception's ids is never scored as all over-selected). An instance that maps to no part makes a pair
    that no goal can absorb: over-selected.
    """
    if selected is not None:
        raw = [(lp.male, lp.female) for lp in selected if lp.male is not None and lp.female is not None]
    else:
        raw = planned_assemblies([s.step for s in plan.steps])
    combos = _scene_ids(scene, raw, association, "scene_metrics")
    preassembled = goal_spec(scene).preassembled
    _, prerequisites, over = selection_counts(scene, [c for c in combos if c not in preassembled])
    return SceneMetrics(
        scene_id=scene.id,
        dependency=scene.dependency.value,
        success=report.executable and over == 0,
        unmet=report.unmet_count + len(report.errors),
        out_steps=len(plan.steps),
        executable=report.executable,
        over_selected=over,
        prerequisites_added=prerequisites,
    )


def _pct(values: Sequence[bool]) -> float:
    return round(100.0 * sum(values) / len(values), 2) if values else float("nan")


def _mean(values: Sequence[float]) -> float:
    return round(sum(values) / len(values), 2) if values else float("nan")


def table2(scenes: Sequence[SceneMetrics]) -> dict[str, float]:
    """The Table II row: success % (global, independent, dependent), avg unmet, avg out steps; then the
    executable share alone, the share of scenes with over-selection and the mean over-selected and
    prerequisite pairs per scene."""
    indep = [s.success for s in scenes if s.dependency == Dependency.INDEPENDENT.value]
    dep = [s.success for s in scenes if s.dependency == Dependency.DEPENDENT.value]
    return {
        "success_rate_global": _pct([s.success for s in scenes]),
        "avg_unmet": _mean([s.unmet for s in scenes]),
        "avg_out_steps": _mean([s.out_steps for s in scenes]),
        "success_rate_independent": _pct(indep),
        "success_rate_dependent": _pct(dep),
        "scenes": len(scenes),
        "executable_rate_global": _pct([s.executable for s in scenes]),
        "over_selection_scene_rate": _pct([s.over_selected > 0 for s in scenes]),
        "avg_over_selected": _mean([s.over_selected for s in scenes]),
        "avg_prerequisites_added": _mean([s.prerequisites_added for s in scenes]),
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
