"""Stage D entry point (Algorithm 1): Observation + instruction -> one validated local plan per selected pair.

The planner sees only the Observation (through :func:`pegboard.world.perceived_state`), never the scene.
A pair whose female is the male of another selected pair (a gear onto a hub gear that another pair mounts)
is planned from the perceived state with that prerequisite pair already assembled by its own fallback plan:
a local plan owns its pair's steps, and cross-pair ordering is stage T's job (the oracle's
``local_plan`` makes the same choice).
"""

from __future__ import annotations

import logging
import time

from pegboard.llm import CachedBackend, LLMBackend, ResponseCache
from pegboard.model import LocalPlan, Observation, Pair, PartKind, TaskMode
from pegboard.model.decompose import DecomposeResult, PairDecomposition
from pegboard.planning.decompose.loop import (
    FallbackKind,
    LoopConfig,
    LoopOutcome,
    fallback_outcome,
    fallback_plan,
    generate_and_validate,
)
from pegboard.planning.decompose.pairs import parse_instruction, select_pairs_detailed
from pegboard.planning.decompose.sanity import PairContext
from pegboard.planning.decompose.world_state import build_world_state
from pegboard.world import State, perceived_kinds, perceived_state, simulate

logger = logging.getLogger(__name__)


def _with_cache(llm: LLMBackend, cache: ResponseCache | None) -> LLMBackend:
    if cache is None or isinstance(llm, CachedBackend):
        return llm
    return CachedBackend(llm, cache)


def pair_start_state(pair: Pair, pairs: list[Pair], s0: State, kinds: dict[str, PartKind]) -> State:
    """The perceived state a pair's local plan starts from: ``s0`` with prerequisite pairs assembled."""
    by_male = {p.male: p for p in pairs}
    chain: list[Pair] = []
    female = pair.female
    while female in by_male and by_male[female] not in chain and by_male[female].id != pair.id:
        chain.append(by_male[female])
        female = by_male[female].female
    state = s0
    for pre in reversed(chain):
        ctx = PairContext(pre, state, kinds)
        # A state computation, not a plan: the shortest basic plan that assembles the prerequisite pair.
        outcomes = simulate(fallback_plan(ctx, FallbackKind.BFS), state, ctx.kinds)
        if outcomes:
            state = outcomes[-1].state_after
    return state


def decompose_detailed(
    observation: Observation,
    instruction: str,
    llm: LLMBackend | None,
    *,
    cache: ResponseCache | None = None,
    mode: TaskMode | None = None,
    config: LoopConfig | None = None,
) -> DecomposeResult:
    """Stage D with everything recorded: pairs, world states, plans with attempts, LLM costs, deferred needs.

    ``llm=None`` is the no-LLM row (``D=fallback-only``): every pair gets the configured fallback plan, with
    the same pair selection, world states and dry-run bookkeeping as the LLM path. ``mode`` is a user's
    explicit override of the mode read from the instruction; evaluation never passes the scene's true mode.
    """
    started = time.perf_counter()
    cfg = config or LoopConfig()
    backend = _with_cache(llm, cache) if llm is not None else None
    intent = parse_instruction(instruction, mode)
    selection = select_pairs_detailed(observation, instruction, mode=intent.mode)
    pairs = list(selection.pairs)
    s0 = perceived_state(observation)
    kinds = perceived_kinds(observation)
    results: list[PairDecomposition] = []
    for pair in pairs:
        start = pair_start_state(pair, pairs, s0, kinds)
        ws = build_world_state(observation, pair, start)
        ctx = PairContext(pair, start, kinds)
        outcome: LoopOutcome = (generate_and_validate(ws, ctx, backend, cfg) if backend is not None
                                else fallback_outcome(ctx, cfg.fallback))
        logger.info("%s %s: %s after %d attempt(s)", observation.scene_id, pair.id, outcome.plan.source.value,
                    len(outcome.plan.attempts))
        results.append(PairDecomposition(pair=pair, world_state=ws, plan=outcome.plan, calls=outcome.calls,
                                         deferred=outcome.deferred))
    elapsed = time.perf_counter() - started
    llm_time = sum(c.latency_s for r in results for c in r.calls if not c.cached)
    return DecomposeResult(
        scene_id=observation.scene_id, instruction=instruction, mode=intent.mode,
        llm=f"{backend.name}/{backend.model}" if backend is not None else f"none/fallback-{cfg.fallback.value}",
        pairs=results,
        added_pairs=[p.id for p in selection.added],
        planning_s_excluding_llm=round(max(0.0, elapsed - llm_time), 4),
    )


def decompose(
    observation: Observation,
    instruction: str,
    llm: LLMBackend | None,
    *,
    cache: ResponseCache | None = None,
    mode: TaskMode | None = None,
    config: LoopConfig | None = None,
) -> list[LocalPlan]:
    """Stage D: the validated local task DAG of every pair the instruction selects, in planning order.

    ``llm`` is any :class:`~pegboard.llm.LLMBackend` (see :func:`pegboard.llm.make_llm`); ``cache`` wraps it
    in a response cache unless it already is one. Raises
    :class:`~pegboard.planning.decompose.pairs.PairSelectionError` for an instruction that selects nothing and
    :class:`~pegboard.llm.LLMUnavailableError` when the backend cannot be reached at all.
    """
    return decompose_detailed(observation, instruction, llm, cache=cache, mode=mode, config=config).plans
