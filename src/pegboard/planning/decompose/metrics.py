"""Stage-D metrics over a set of :class:`~pegboard.model.decompose.DecomposeResult` (paper Table III's LLM
columns plus cost): first-try success, recovery rate, extra attempts, fallbacks, LLM calls, tokens, latency.

Ground truth is used only here, to score pair selection and plan minimality against the oracle. Perception
names instances its own way, so scoring goes through the evaluation's association of instances to scene parts
(:func:`pegboard.evaluation.association.associate`), which needs each scene's Observation.
"""

from __future__ import annotations

import statistics
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass

from pegboard.model import BASIC_ACTIONS, Observation, PlanSource, Scene
from pegboard.model.decompose import DecomposeResult
from pegboard.world import local_plan
from pegboard.world.goals import assign_goals, goal_spec, prerequisite_closure


@dataclass(frozen=True)
class DecomposeMetrics:
    """Aggregates over all planned pairs of a run."""

    scenes: int
    pairs: int
    pairs_succeeded: int
    """Pairs whose plan came from the LLM and passed the sanity check within the round limit (no fallback)."""
    first_try_success: float
    """Share of pairs whose first LLM plan passed the sanity check."""
    recovery_rate: float
    """Of the pairs whose first plan failed, the share a later LLM round fixed (not the fallback)."""
    fallback_rate: float
    avg_attempts: float
    avg_extra_attempts: float
    """Mean attempts beyond the first, over all pairs."""
    avg_extra_attempts_when_failed: float
    """Mean attempts beyond the first, over pairs whose first plan failed."""
    llm_calls_per_pair: float
    prompt_tokens_per_pair: float
    completion_tokens_per_pair: float
    latency_per_call_mean_s: float
    latency_per_call_median_s: float
    latency_per_call_p90_s: float
    latency_per_call_max_s: float
    llm_seconds_per_pair: float
    cached_call_share: float
    planning_s_per_scene_excluding_llm: float | None = None
    """Mean stage-D time per scene without LLM time (pair selection, world states, sanity checks)."""
    pair_selection_exact: float | None = None
    """Share of scenes whose selected (male, female) set equals the task's goal pairs plus their prerequisites."""
    plan_equals_oracle: float | None = None
    """Share of correctly selected pairs whose plan has exactly the oracle's basic steps (as a multiset)."""

    def as_dict(self) -> dict[str, float | int | None]:
        """Plain dict (for JSON reports)."""
        return asdict(self)


def _ratio(num: float, den: float) -> float:
    return round(num / den, 4) if den else 0.0


def summarize(results: Sequence[DecomposeResult], scenes: Sequence[Scene] | None = None,
              observations: Mapping[str, Observation] | None = None) -> DecomposeMetrics:
    """Aggregate ``results``; with ``scenes`` and the ``observations`` they were planned from (by scene id)
    also score pair selection and oracle agreement."""
    pairs = [p for r in results for p in r.pairs]
    n = len(pairs)
    first = sum(1 for p in pairs if p.first_try)
    failed_first = [p for p in pairs if not p.first_try]
    recovered = sum(1 for p in failed_first if p.plan.source is PlanSource.LLM)
    fallback = sum(1 for p in pairs if p.plan.source is PlanSource.FALLBACK)
    attempts = [len(p.plan.attempts) for p in pairs]
    calls = [c for p in pairs for c in p.calls]
    answered = [c for c in calls if c.error is None]
    latencies = sorted(c.latency_s for c in answered)
    p90 = latencies[min(len(latencies) - 1, int(0.9 * len(latencies)))] if latencies else 0.0
    selection = oracle_equal = None
    if scenes is not None and observations is not None:
        from pegboard.evaluation.association import associate, translate_step

        by_id = {s.id: s for s in scenes}
        exact = 0
        equal = checked = 0
        for result in results:
            scene = by_id[result.scene_id]
            ids = associate(observations[result.scene_id], scene)
            # The goals plus the prerequisite pairs they need (an added hub mount is right, not spurious);
            # identical parts are interchangeable: a selected pair meets a goal of its class (one-to-one).
            spec = goal_spec(scene, prerequisite_closure(scene))
            chosen = {p.pair.id: (ids.get(p.pair.male, ""), ids.get(p.pair.female, "")) for p in result.pairs}
            met = assign_goals(list(chosen.values()), spec.goals, spec.catalogue, exact_only=spec.preassembled)
            exact += len(met) == len(spec.goals) == len(set(chosen.values()))
            goal_of = {combo: next(g for g in spec.goals if g.id == gid) for gid, combo in met.items()}
            for p in result.pairs:
                goal = goal_of.get(chosen[p.pair.id])
                if goal is None:
                    continue
                # The oracle's plan for the concrete reading the selection chose, compared by catalogue ids (the
                # oracle may pick an interchangeable twin as well).
                concrete = goal.model_copy(update={"male": chosen[p.pair.id][0], "female": chosen[p.pair.id][1]})
                cat = {q.id: q.catalogue_id for q in scene.parts}
                oracle = sorted(translate_step(s, cat).describe() for s in local_plan(scene, concrete).nodes
                                if s.action in BASIC_ACTIONS)
                checked += 1
                equal += sorted(translate_step(translate_step(s, ids), cat).describe() for s in p.plan.nodes) == oracle
        selection = _ratio(exact, len(results))
        oracle_equal = _ratio(equal, checked)
    return DecomposeMetrics(
        scenes=len(results),
        pairs=n,
        pairs_succeeded=n - fallback,
        first_try_success=_ratio(first, n),
        recovery_rate=_ratio(recovered, len(failed_first)),
        fallback_rate=_ratio(fallback, n),
        avg_attempts=round(statistics.fmean(attempts), 3) if attempts else 0.0,
        avg_extra_attempts=round(statistics.fmean(a - 1 for a in attempts), 3) if attempts else 0.0,
        avg_extra_attempts_when_failed=(
            round(statistics.fmean(len(p.plan.attempts) - 1 for p in failed_first), 3) if failed_first else 0.0
        ),
        llm_calls_per_pair=_ratio(len(calls), n),
        prompt_tokens_per_pair=_ratio(sum(c.prompt_tokens for c in calls), n),
        completion_tokens_per_pair=_ratio(sum(c.completion_tokens for c in calls), n),
        latency_per_call_mean_s=round(statistics.fmean(latencies), 3) if latencies else 0.0,
        latency_per_call_median_s=round(statistics.median(latencies), 3) if latencies else 0.0,
        latency_per_call_p90_s=round(p90, 3),
        latency_per_call_max_s=round(latencies[-1], 3) if latencies else 0.0,
        llm_seconds_per_pair=_ratio(sum(latencies), n),
        cached_call_share=_ratio(sum(1 for c in calls if c.cached), len(calls)),
        planning_s_per_scene_excluding_llm=(
            round(statistics.fmean(timed), 4) if (timed := [
                r.planning_s_excluding_llm for r in results if r.planning_s_excluding_llm is not None]) else None
        ),
        pair_selection_exact=selection,
        plan_equals_oracle=oracle_equal,
    )
