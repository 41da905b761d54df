"""GenerateAndValidate (Algorithm 2): LLM -> chain graph -> rule prune -> dry run, with history back-injection.

Each round asks the model for a plan given w_{t,j} and the planning history h_{t,j}; parses it; prunes it
(GUIDE:); dry-runs it (FAIL:). A plan with no FAIL: is accepted (with the rule layer's edits). Otherwise the
tried plan, all FAIL: and all GUIDE: lines are appended to the history, of which the most recent
``history_window`` entries go into the next prompt. After ``max_rounds`` rejected rounds the deterministic
fallback plan is returned. Every round is recorded as an :class:`~pegboard.model.Attempt`; malformed output and
backend errors (other than an unreachable backend) are FAIL: lines, never exceptions.
"""

from __future__ import annotations

import itertools
import logging
import time
from dataclasses import dataclass, field
from enum import Enum

from pegboard.llm import LLMBackend, LLMError, LLMUnavailableError
from pegboard.model import LLM_FAILED, ActionName, Attempt, LocalPlan, PlanSource, PlanStep, WorldState
from pegboard.model.decompose import LLMCall
from pegboard.planning.decompose.parse import FAIL_MALFORMED, parse_plan
from pegboard.planning.decompose.prompt import (
    MAX_PLAN_STEPS,
    ROLE_TYPED,
    STOP_SEQUENCES,
    ActionSet,
    HistoryEntry,
    build_prompt,
    plan_json,
    plan_schema,
)
from pegboard.planning.decompose.sanity import PairContext, dry_run_check, rule_prune
from pegboard.world.actions import held_part, step_for

logger = logging.getLogger(__name__)

MAX_ROUNDS = 5
HISTORY_WINDOW = 3
MAX_NEW_TOKENS = 96
"""Enough for an 8-step compact plan with the grammar (about 9 tokens per step)."""
MAX_PLAN_STEPS_ALL_ACTIONS = 10
"""With all six actions (A2): the basic four plus up to six supportive steps (the train split's oracle local
plans need at most three)."""
MAX_NEW_TOKENS_ALL_ACTIONS = 160
"""Room for a 10-step plan (remove steps name two parts)."""
FIRST_TEMPERATURE = 0.0
RETRY_TEMPERATURE = 1.0
"""Greedy first; later rounds sample, so a repeated prompt can still yield a different plan."""
FALLBACK_MAX_LENGTH = 6
"""Longest plan the ``bfs`` fallback searches."""


class FallbackKind(str, Enum):
    """What stage D returns for a pair whose LLM rounds were all rejected.

    - ``canonical``: the paper's FallbackPlan(w), the basic template (localize f, localize m, pick m,
      insert m into f) whatever the state; supportive needs are left to stage S. The C0 default.
    - ``bfs``: the shortest basic-action plan that passes the dry run on the perceived state (a complete
      search over localize/pick/insert of the pair's two parts). It makes the LLM almost irrelevant,
      which is why C0 does not use it; kept as a named option for comparison.
    """

    CANONICAL = "canonical"
    BFS = "bfs"

FAIL_BACKEND = FAIL_MALFORMED
"""Prefix of the FAIL: line recorded when the backend raised instead of answering."""


PAIR_DEADLINE_S = 300.0
"""Default per-pair budget: five rounds at the OpenAI-compatible backend's 60 s per-call deadline."""


@dataclass(frozen=True)
class LoopConfig:
    """Knobs of the sanity loop (defaults are the paper's: 5 rounds, a window of 3 histories)."""

    max_rounds: int = MAX_ROUNDS
    history_window: int = HISTORY_WINDOW
    max_tokens: int = MAX_NEW_TOKENS
    first_temperature: float = FIRST_TEMPERATURE
    retry_temperature: float = RETRY_TEMPERATURE
    seed: int = 0
    role_typed_schema: bool = ROLE_TYPED
    max_steps: int = MAX_PLAN_STEPS
    record_prompts: bool = True
    fallback: FallbackKind = FallbackKind.CANONICAL
    pair_deadline_s: float | None = PAIR_DEADLINE_S
    """Wall-clock budget of one pair's rounds: no new round starts after it (the pair falls back, and the
    attempt says why). Each call has its own deadline in the backend; this bounds their sum. None: no budget."""
    actions: ActionSet = ActionSet.BASIC
    """``ALL`` is ablation A2: the model writes the whole local plan with all six actions, the rule layer keeps
    supportive steps, and the dry run defers nothing (no stage S follows)."""


@dataclass
class LoopOutcome:
    """The local plan, the LLM calls it took, and the supportive needs its accepted plan leaves to stage S."""

    plan: LocalPlan
    calls: list[LLMCall] = field(default_factory=list)
    deferred: list[str] = field(default_factory=list)


def _candidates(ctx: PairContext) -> list[PlanStep]:
    m, f = ctx.pair.male, ctx.pair.female
    return [
        step_for(ActionName.LOCALIZE, f, "c1"),
        step_for(ActionName.LOCALIZE, m, "c2"),
        step_for(ActionName.PICK, m, "c3"),
        step_for(ActionName.INSERT, m, "c4", into=f),
    ]


def canonical_plan(ctx: PairContext) -> list[PlanStep]:
    """The paper's FallbackPlan(w): localize f, localize m, pick m, insert m into f (ids ``v1`` .. ``v4``)."""
    return [s.model_copy(update={"id": f"v{i + 1}"}) for i, s in enumerate(_candidates(ctx))]


def fallback_plan(ctx: PairContext, kind: FallbackKind = FallbackKind.CANONICAL) -> list[PlanStep]:
    """The deterministic fallback of ``kind`` (see :class:`FallbackKind`); ``bfs`` returns the canonical plan
    when no basic plan passes the dry run."""
    if kind is FallbackKind.CANONICAL:
        return canonical_plan(ctx)
    candidates = _candidates(ctx)
    for length in range(1, FALLBACK_MAX_LENGTH + 1):
        for combo in itertools.product(candidates, repeat=length):
            steps = [s.model_copy(update={"id": f"v{i + 1}"}) for i, s in enumerate(combo)]
            if dry_run_check(steps, [], ctx).valid:
                return steps
    logger.warning("pair %s: no basic plan passes the dry run on the perceived state; using the canonical one",
                   ctx.pair.id)
    return canonical_plan(ctx)


def supportive_parts(ctx: PairContext) -> list[str]:
    """Parts other than the pair's that a complete local plan may act on: what rests on the pair's parts
    (recursively: a blocker's blocker must go first) and the held part (sorted, for a stable schema)."""
    on = [(t.args[0], t.args[1]) for t in ctx.start if t.key == "on" and len(t.args) == 2]
    found: set[str] = set()
    frontier = {ctx.pair.male, ctx.pair.female}
    while frontier:
        above = {b for b, x in on if x in frontier and b not in found}
        found |= above
        frontier = above
    held = held_part(ctx.start)
    if held is not None:
        found.add(held)
    return sorted(found - {ctx.pair.male, ctx.pair.female})


def generate_and_validate(
    ws: WorldState, ctx: PairContext, llm: LLMBackend, config: LoopConfig | None = None
) -> LoopOutcome:
    """Algorithm 2 for one pair. Raises :class:`LLMUnavailableError` only if the backend cannot be reached."""
    config = config or LoopConfig()
    known = set(ctx.kinds)
    complete = config.actions is ActionSet.ALL
    schema = plan_schema(ctx.pair.male, ctx.pair.female, ctx.kinds, role_typed=config.role_typed_schema,
                         max_steps=config.max_steps, actions=config.actions,
                         others=supportive_parts(ctx) if complete else ())
    history: list[HistoryEntry] = []
    attempts: list[Attempt] = []
    calls: list[LLMCall] = []
    started = time.monotonic()
    for k in range(1, config.max_rounds + 1):
        if k > 1 and config.pair_deadline_s is not None and time.monotonic() - started >= config.pair_deadline_s:
            attempts.append(Attempt(index=k, fail=[
                f"{FAIL_BACKEND}: {LLM_FAILED}: the pair's budget of {config.pair_deadline_s:g} s ran out "
                f"after {k - 1} round(s)"]))
            break
        window = history[-config.history_window:] if config.history_window > 0 else []
        prompt = build_prompt(ws, window, config.actions)
        temperature = config.first_temperature if k == 1 else config.retry_temperature
        text = ""
        try:
            completion = llm.complete(
                prompt, json_schema=schema, max_tokens=config.max_tokens, temperature=temperature,
                seed=config.seed + k - 1, stop=STOP_SEQUENCES,
            )
            text = completion.text
            calls.append(LLMCall(
                attempt=k, backend=completion.backend, model=completion.model,
                prompt_tokens=completion.prompt_tokens, completion_tokens=completion.completion_tokens,
                latency_s=completion.latency_s, cached=completion.cached,
            ))
            parsed = parse_plan(text, known, pair_id=ctx.pair.id)
        except LLMUnavailableError:
            raise
        except LLMError as err:
            calls.append(LLMCall(attempt=k, backend=llm.name, model=llm.model, prompt_tokens=0,
                                 completion_tokens=0, latency_s=0.0, error=str(err)))
            attempts.append(Attempt(index=k, prompt=prompt if config.record_prompts else None, response=None,
                                    fail=[f"{FAIL_BACKEND}: {LLM_FAILED}: {err}"]))
            continue
        guide: list[str] = []
        fail = list(parsed.fail)
        steps, edges = parsed.steps, parsed.edges
        # The rule layer rewrites chains; a model that gave its own DAG edges is dry-run as given.
        if parsed.ok and not parsed.edges:
            rules = rule_prune(parsed.steps, ctx, basic_only=not complete)
            guide, steps, edges = rules.guide, rules.steps, rules.edges
        deferred: list[str] = []
        if not fail:
            check = dry_run_check(steps, edges, ctx, defer_supportive=not complete)
            fail, deferred = check.fail, check.deferred
        accepted = not fail
        attempts.append(Attempt(
            index=k, prompt=prompt if config.record_prompts else None, response=text,
            steps=parsed.steps, guide=guide, fail=fail, accepted=accepted,
            prompt_tokens=completion.prompt_tokens, completion_tokens=completion.completion_tokens,
            latency_s=completion.latency_s, cached=completion.cached,
        ))
        if accepted:
            plan = LocalPlan(pair_id=ctx.pair.id, nodes=steps, edges=edges, source=PlanSource.LLM, attempts=attempts)
            return LoopOutcome(plan=plan, calls=calls, deferred=deferred)
        tried = plan_json(parsed.steps) if parsed.steps and not parsed.fail else text.strip() or "(empty output)"
        history.append(HistoryEntry(tried=tried, fail=tuple(fail), guide=tuple(guide)))
        logger.debug("pair %s round %d rejected: %s", ctx.pair.id, k, "; ".join(fail))
    return fallback_outcome(ctx, config.fallback, attempts, calls)


def fallback_outcome(ctx: PairContext, kind: FallbackKind, attempts: list[Attempt] | None = None,
                     calls: list[LLMCall] | None = None) -> LoopOutcome:
    """The fallback plan of a pair as a loop outcome (what a rejected LLM loop, or ``D=fallback-only``, returns)."""
    steps = fallback_plan(ctx, kind)
    check = dry_run_check(steps, [], ctx)
    plan = LocalPlan(pair_id=ctx.pair.id, nodes=steps, source=PlanSource.FALLBACK, attempts=list(attempts or []))
    return LoopOutcome(plan=plan, calls=list(calls or []), deferred=check.deferred)


__all__ = [
    "FAIL_BACKEND",
    "FallbackKind",
    "LoopConfig",
    "LoopOutcome",
    "canonical_plan",
    "fallback_outcome",
    "fallback_plan",
    "generate_and_validate",
]
