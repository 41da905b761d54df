"""The two-stage plan sanity check of Table II, driven entirely by the action table.

**Rule layer** (:func:`rule_prune`): walks the plan over the pair's perceived state and removes steps whose
every add effect already holds (``align`` of an aligned hole, ``pick`` of a part already held, ``localize`` of
a part already localized, ``release`` with an empty gripper, ``remove`` of a part already clear), ``localize``
steps whose pose nothing uses (a part in the gripper, a part outside the pair) and, in stage D, supportive
actions (stage S adds those). Each removal emits a ``GUIDE:`` line. Runs of two or more independent
``remove`` steps are rewired fan-out/fan-in (they become parallel branches between their neighbours).

**Dry-run layer** (:func:`dry_run_check`): applies the pruned plan step by step with
:func:`pegboard.world.simulate` and emits one ``FAIL:`` line per step with unmet preconditions, using that
action's ``fail_message`` from the action table plus the missing tokens, and one when the goal is not reached.

**What stage D must not fail a plan for.** Stage D plans basic actions only; the supportive actions
(release / remove / align) that deal with an occupied gripper, a blocker or a rotated hole are inserted later
by stage S. So a missing precondition is *deferred to stage S*, not a ``FAIL:``, exactly when

1. its token key is one that some supportive action adds (derived: the add lists of ``SUPPORTIVE_ACTIONS``
   in the action table, i.e. ``gripper_free``, ``clear``, ``aligned``), and
2. it was already false in the pair's initial perceived state, and
3. no earlier step of this plan deleted it.

Conditions 2 and 3 keep the relaxation honest: a deviation that is in the scene is stage S's job, but a token
the plan itself destroyed (picking a second part, inserting twice) is the plan's fault and fails. With
``defer_supportive=False`` (ablation A2: the model writes the whole plan and no stage S follows) nothing is
deferred.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

from pegboard.model import BASIC_ACTIONS, SUPPORTIVE_ACTIONS, ActionName, Pair, PartKind, PlanStep
from pegboard.model.plan import topological_steps
from pegboard.world import ACTION_TABLE, GroundingError, State, Token, ground, simulate, tok
from pegboard.world.actions import held_part

SUPPORTIVE_TOKEN_KEYS: frozenset[str] = frozenset(
    tpl.key for action in SUPPORTIVE_ACTIONS for tpl in ACTION_TABLE[action].add
)
"""Token keys that a supportive action can make true (from the action table's add lists)."""

GUIDE_BY_ACTION: dict[ActionName, str] = {
    ActionName.ALIGN: "GUIDE: unnecessary align",
    ActionName.PICK: "GUIDE: avoid repetitive picking",
    ActionName.LOCALIZE: "GUIDE: remove redundant localization",
    ActionName.RELEASE: "GUIDE: supportive action redundancy",
    ActionName.REMOVE: "GUIDE: supportive action redundancy",
    ActionName.INSERT: "GUIDE: remove repeated insert",
}
"""Table II's rule-layer output per pruned action."""
GUIDE_BASIC_ONLY = "GUIDE: supportive action redundancy"
FAIL_GOAL = "FAIL: Goal not reached"
FAIL_EMPTY = "FAIL: Output malformed"


@dataclass(frozen=True)
class PairContext:
    """What the sanity check knows about one pair: the pair, its initial perceived state and part kinds."""

    pair: Pair
    start: State
    kinds: dict[str, PartKind]

    @property
    def goal(self) -> Token:
        """The pair's goal token ``inserted(m,f)``."""
        return tok("inserted", self.pair.male, self.pair.female)


@dataclass
class RuleResult:
    """Output of the rule layer: the kept steps, explicit edges (empty = chain) and GUIDE: lines."""

    steps: list[PlanStep]
    edges: list[tuple[str, str]] = field(default_factory=list)
    guide: list[str] = field(default_factory=list)
    pruned: list[str] = field(default_factory=list)


@dataclass
class DryRunResult:
    """Output of the dry-run layer."""

    fail: list[str]
    deferred: list[str]
    final_state: State

    @property
    def valid(self) -> bool:
        """No FAIL: line."""
        return not self.fail


def _label(step: PlanStep) -> str:
    return f"step {step.id} {step.describe()}"


def _fmt(tokens: frozenset[Token] | set[Token]) -> str:
    return ", ".join(sorted(map(str, tokens)))


def rule_prune(steps: Sequence[PlanStep], ctx: PairContext, *, basic_only: bool = True) -> RuleResult:
    """Apply the rule layer to a chain of steps (see the module docstring)."""
    pair_parts = {ctx.pair.male, ctx.pair.female}
    guide: list[str] = []
    pruned: list[str] = []
    kept: list[PlanStep] = []
    state = ctx.start
    states_before: list[State] = []
    for step in steps:
        if basic_only and step.action not in BASIC_ACTIONS:
            guide.append(f"{GUIDE_BASIC_ONLY}: {_label(step)}: plan basic actions only (localize, pick, insert)")
            pruned.append(step.id)
            continue
        try:
            action = ground(step, state, ctx.kinds)
        except GroundingError:
            kept.append(step)  # the dry run reports it
            states_before.append(state)
            continue
        if action.add and action.add <= state and not action.unbound_required:
            guide.append(f"{GUIDE_BY_ACTION[step.action]}: {_label(step)} ({_fmt(action.add)} already true)")
            pruned.append(step.id)
            continue
        kept.append(step)
        states_before.append(state)
        state = action.apply(state)
    # A localize whose pose no later step needs: the part is in the gripper, or is not one of this pair's parts.
    useful: list[PlanStep] = []
    for i, step in enumerate(kept):
        if step.action is ActionName.LOCALIZE:
            held = held_part(states_before[i]) == step.target
            if (held or step.target not in pair_parts) and not _pose_used(kept, states_before, i, ctx):
                why = "it is in the gripper" if held else f"it is not part of pair {ctx.pair.id}"
                guide.append(f"{GUIDE_BY_ACTION[ActionName.LOCALIZE]}: {_label(step)} ({why})")
                pruned.append(step.id)
                continue
        useful.append(step)
    return RuleResult(steps=useful, edges=fan_out_removes(useful, ctx.start), guide=guide, pruned=pruned)


def _pose_used(steps: list[PlanStep], states: list[State], index: int, ctx: PairContext) -> bool:
    """Whether a later step needs the ``localized`` token that ``steps[index]`` adds (before it is consumed)."""
    token = tok("localized", steps[index].target)
    for j in range(index + 1, len(steps)):
        try:
            later = ground(steps[j], states[j], ctx.kinds)
        except GroundingError:
            continue
        if token in later.pre:
            return True
        if token in later.delete:
            return False
    return False


def _blocker(step: PlanStep) -> str | None:
    value = step.params.get("blocker")
    return value if isinstance(value, str) else None


def fan_out_removes(steps: Sequence[PlanStep], start: State) -> list[tuple[str, str]]:
    """Explicit edges with every run of >= 2 independent consecutive removes made parallel; [] if none.

    Removes are independent when they clear different parts, move different blockers, and no blocker is
    itself a part another remove of the run clears (that one would have to wait).
    """
    runs: list[tuple[int, int]] = []
    i = 0
    while i < len(steps):
        if steps[i].action is ActionName.REMOVE:
            j = i
            while j + 1 < len(steps) and steps[j + 1].action is ActionName.REMOVE:
                j += 1
            if j > i and _independent(steps[i : j + 1]):
                runs.append((i, j))
            i = j + 1
        else:
            i += 1
    if not runs:
        return []
    edges: list[tuple[str, str]] = []
    run_at = {a: b for a, b in runs}
    i = 0
    prev: list[str] = []
    while i < len(steps):
        if i in run_at:
            group = [s.id for s in steps[i : run_at[i] + 1]]
            i = run_at[i] + 1
        else:
            group = [steps[i].id]
            i += 1
        edges.extend((a, b) for a in prev for b in group)
        prev = group
    return edges


def _independent(removes: Sequence[PlanStep]) -> bool:
    targets = [s.target for s in removes]
    blockers = [_blocker(s) for s in removes]
    if None in blockers or len(set(targets)) != len(targets) or len(set(blockers)) != len(blockers):
        return False
    return not set(targets) & {b for b in blockers if b is not None}


def topological_order(steps: Sequence[PlanStep], edges: Sequence[tuple[str, str]]) -> list[PlanStep]:
    """Steps in a topological order of ``edges`` (the chain order when there are none); ties keep step order."""
    return topological_steps(list(steps), list(edges))


def is_deferred(token_text: str, start: State, deleted: set[Token]) -> bool:
    """Whether a missing precondition is left to stage S (see the module docstring)."""
    try:
        token = Token.parse(token_text)
    except ValueError:
        return False
    if "?" in token.args:
        return False
    return token.key in SUPPORTIVE_TOKEN_KEYS and token not in start and token not in deleted


def dry_run_check(steps: Sequence[PlanStep], edges: Sequence[tuple[str, str]], ctx: PairContext, *,
                  defer_supportive: bool = True) -> DryRunResult:
    """The dry-run layer: FAIL: lines for unmet preconditions and an unreached goal, deferred supportive needs
    (none when ``defer_supportive`` is False)."""
    if not steps:
        return DryRunResult(fail=[f"{FAIL_EMPTY}: no steps left to check"], deferred=[], final_state=ctx.start)
    order = topological_order(steps, edges)
    fail: list[str] = []
    deferred: list[str] = []
    deleted: set[Token] = set()
    trace = simulate(order, ctx.start, ctx.kinds)
    for outcome in trace:
        message = ACTION_TABLE[outcome.step.action].fail_message
        if outcome.error:
            fail.append(f"{message}: {_label(outcome.step)}: {outcome.error.split(': ', 1)[-1]}")
            continue
        hard = [t for t in outcome.missing if not (defer_supportive and is_deferred(t, ctx.start, deleted))]
        soft = [t for t in outcome.missing if t not in hard]
        if hard:
            fail.append(f"{message}: {_label(outcome.step)} missing {', '.join(hard)}")
        deferred.extend(f"{t} before {outcome.step.id}" for t in soft)
        deleted |= outcome.removed
    state = trace.final_state
    if ctx.goal not in state:
        male, female = ctx.pair.male, ctx.pair.female
        fail.append(f"{FAIL_GOAL}: {ctx.goal} is false at the end; the plan must insert {male} into {female}")
    return DryRunResult(fail=fail, deferred=deferred, final_state=state)
