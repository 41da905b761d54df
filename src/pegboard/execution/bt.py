"""Compile a :class:`~pegboard.model.GlobalPlan` into a py_trees behaviour tree of force-aware skills.

Each plan step becomes::

    Retry "<gid>" (1 + re-entries)
      Selector (memory)
        SimTimeout (the skill's registered simulated-time budget)
          Parallel (success on the attempt; any failure fails it)
            ForceMonitor                      -> FAILURE on an F/T safety stop
            Sequence "attempt" (memory)
              [Repair(step)]                  -> only with repair=True: explicit, counted
              Preconditions(step)             -> derived from ACTION_TABLE, on the believed state
              Skill(step)                     -> the skill registered for the step's action
        Sequence "recover" (memory)
          SimTimeout(Recovery)                -> lift, retreat to observation pose, reset gripper
          Failure                             -> so Retry re-enters the step

under one root ``Sequence``. The skills come from :data:`pegboard.execution.skills.REGISTRY` (action,
timeout, failure causes); nothing about dispatch or budgets is restated here. Preconditions are the action
table's, grounded on the executor's symbolic *belief*: it starts from what perception reported
(:func:`pegboard.world.perceived_state`), takes the action table's effects when a skill succeeds, and after
a failure takes the gripper and localization facts the skills sensed. A step whose preconditions fail on
that belief fails (then recovery and re-entry). Nothing repairs the plan unless the explicit, named
:class:`RepairNode` is compiled in (``repair=True``, off by default), and every step it inserts is counted.

py_trees' own ``Timeout`` uses wall-clock time; :class:`SimTimeout` measures simulated time.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Generator
from dataclasses import dataclass, field
from enum import Enum

import py_trees
from py_trees.common import ParallelPolicy, Status

from pegboard.execution.skills import RECOVERY, Belief, SkillResult, Skills, skill_spec, success
from pegboard.execution.skills.base import failure
from pegboard.model import ActionName, GlobalPlan, GlobalStep, Observation, PartKind, PlanStep
from pegboard.model.trace import StepOutcome, StepStatus
from pegboard.world.actions import ACTION_TABLE, GroundingError, RoleSource, ground
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.tokens import State, Token

logger = logging.getLogger(__name__)

MAX_REENTRIES = 2
"""How many times a failed step is re-entered after recovery."""
MAX_REPAIR_DEPTH = 3


class StepFailure(str, Enum):
    """Why a step failed in the tree itself (rather than in its skill)."""

    GROUNDING = "grounding"
    PRECONDITION_UNMET = "precondition_unmet"
    REPAIR_FAILED = "repair_failed"
    INTERRUPTED = "interrupted"


def step_timeout_s(action: ActionName) -> float:
    """Simulated-time budget of one attempt of ``action`` (from the skill registry)."""
    return skill_spec(action).timeout_s


class SimTimeout(py_trees.decorators.Decorator):
    """Like py_trees' ``Timeout``, but on simulated time read from ``clock``."""

    def __init__(self, name: str, child: py_trees.behaviour.Behaviour, clock: Callable[[], float],
                 duration_s: float) -> None:
        super().__init__(name=name, child=child)
        self.clock = clock
        self.duration_s = duration_s
        self.finish_s = 0.0

    def initialise(self) -> None:
        """Start the simulated-time budget."""
        self.finish_s = self.clock() + self.duration_s
        self.feedback_message = ""

    def update(self) -> Status:
        """FAILURE (and cancel the child) once the budget is spent while the child still runs."""
        if self.decorated.status == Status.RUNNING and self.clock() > self.finish_s:
            self.feedback_message = f"timed out after {self.duration_s:.0f} s simulated"
            self.decorated.stop(Status.INVALID)
            return Status.FAILURE
        return self.decorated.status


@dataclass
class ExecutionContext:
    """Everything the tree's behaviours act on during one trial (no global state, no simulator truth)."""

    skills: Skills
    symbolic: State
    """The believed symbolic state."""
    kinds: dict[str, PartKind]
    """Instance id -> perceived kind, for grounding plan steps."""
    repair: bool = False
    """Whether the explicit repair node is compiled in."""
    outcomes: dict[str, StepOutcome] = field(default_factory=dict)
    recoveries: int = 0
    repairs: int = 0
    """Steps the repair node inserted."""
    last_failure: tuple[str, str, str | None] | None = None
    """(gid, cause, cause code) of the most recent failure."""

    def clock(self) -> float:
        """Simulated time."""
        return self.skills.robot.time

    @classmethod
    def from_observation(cls, observation: Observation, skills: Skills, *, repair: bool = False) -> ExecutionContext:
        """A context whose symbolic belief starts from what perception reported."""
        return cls(skills=skills, symbolic=perceived_state(observation), kinds=perceived_kinds(observation),
                   repair=repair)

    def sync_from_belief(self) -> None:
        """After a failure, make the symbolic gripper and localization tokens agree with what the skills sensed."""
        belief: Belief = self.skills.belief
        keep = {t for t in self.symbolic if t.key not in ("holding", "gripper_free", "localized")}
        keep |= {Token("localized", (p,)) for p in belief.localized}
        keep.add(Token("holding", (belief.held,)) if belief.held else Token("gripper_free"))
        self.symbolic = frozenset(keep)


def missing_preconditions(ctx: ExecutionContext, step: PlanStep) -> list[Token]:
    """The step's action-table preconditions that are false in the symbolic belief."""
    action = ground(step, ctx.symbolic, ctx.kinds)
    return sorted(action.pre - ctx.symbolic)


def repair_step(token: Token, ctx: ExecutionContext) -> PlanStep | None:
    """An action whose effect adds ``token`` for the token's own part, as a step on that part (or None).

    Found by scanning the action table's add lists for a template whose only role is the action's target.
    Used only by :class:`RepairNode`.
    """
    if len(token.args) != 1:
        return None
    for schema in ACTION_TABLE.values():
        target_roles = [r.name for r in schema.roles if r.source is RoleSource.TARGET]
        needs_param = any(r.source is RoleSource.PARAM and r.required for r in schema.roles)
        if needs_param or not target_roles:
            continue
        for tpl in schema.add:
            if tpl.key == token.key and tpl.roles == (target_roles[0],):
                step = PlanStep(id=f"repair_{schema.name.value}_{token.args[0]}", action=schema.name,
                                target=token.args[0])
                try:
                    ground(step, ctx.symbolic, ctx.kinds)
                except GroundingError:
                    continue
                return step
    return None


def run_step(ctx: ExecutionContext, step: PlanStep) -> Generator[None, None, SkillResult]:
    """Run the step's registered skill; apply the action's effects on success, sensed facts on failure."""
    result = yield from ctx.skills.run(step)
    if result.ok:
        ctx.symbolic = ground(step, ctx.symbolic, ctx.kinds).apply(ctx.symbolic)
    else:
        ctx.sync_from_belief()
    return result


def run_repairs(ctx: ExecutionContext, step: PlanStep, depth: int = 0) -> Generator[None, None, SkillResult]:
    """Run, before ``step``, a step for each missing precondition some action's effect provides (counted)."""
    try:
        missing = missing_preconditions(ctx, step)
    except GroundingError as err:
        return failure(StepFailure.GROUNDING, f"cannot ground {step.describe()}: {err}")
    for token in missing:
        fix = repair_step(token, ctx) if depth < MAX_REPAIR_DEPTH else None
        if fix is None:
            continue
        ctx.repairs += 1
        logger.info("repairing %s before %s with %s", token, step.describe(), fix.describe())
        inner = yield from run_repairs(ctx, fix, depth + 1)
        if not inner.ok:
            return inner
        result = yield from run_step(ctx, fix)
        if not result.ok:
            return failure(StepFailure.REPAIR_FAILED, f"repair {fix.describe()} failed: {result.cause}")
    return success()


class _GeneratorBehaviour(py_trees.behaviour.Behaviour):
    """A leaf that advances a skill generator by one step per tick."""

    def __init__(self, name: str, ctx: ExecutionContext | None) -> None:
        super().__init__(name=name)
        self.ctx = ctx
        self._gen: Generator[None, None, SkillResult] | None = None
        self.result: SkillResult | None = None

    def make(self) -> Generator[None, None, SkillResult]:
        """The generator to run; subclasses override."""
        raise NotImplementedError

    def initialise(self) -> None:
        """Start a fresh generator."""
        if self.ctx is None:
            raise RuntimeError(f"{self.name}: the tree was compiled without an execution context")
        self.result = None
        self._gen = self.make()

    def update(self) -> Status:
        """RUNNING while the generator yields; its SkillResult decides SUCCESS/FAILURE."""
        assert self._gen is not None
        try:
            next(self._gen)
        except StopIteration as stop:
            self.result = stop.value
            self._gen = None
            self.on_result(self.result)
            assert self.result is not None
            self.feedback_message = self.result.cause or "ok"
            return Status.SUCCESS if self.result.ok else Status.FAILURE
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        """Close an interrupted generator (force monitor, timeout)."""
        if self._gen is not None and new_status == Status.INVALID:
            self._gen.close()
            self._gen = None
            self.on_interrupted()

    def on_result(self, result: SkillResult) -> None:
        """Hook: record the result."""

    def on_interrupted(self) -> None:
        """Hook: the generator was cancelled."""


class Preconditions(py_trees.behaviour.Behaviour):
    """Checks the step's action-table preconditions on the believed symbolic state: FAILURE if any is false."""

    def __init__(self, step: GlobalStep, ctx: ExecutionContext | None) -> None:
        super().__init__(name=f"pre: {' '.join(str(t) for t in ACTION_TABLE[step.step.action].pre) or 'none'}")
        self.step = step
        self.ctx = ctx

    def update(self) -> Status:
        """SUCCESS when every precondition holds in the belief."""
        assert self.ctx is not None
        try:
            missing = missing_preconditions(self.ctx, self.step.step)
        except GroundingError as err:
            return self._fail(str(err), StepFailure.GROUNDING)
        if missing:
            return self._fail(f"precondition unmet: {', '.join(map(str, missing))}", StepFailure.PRECONDITION_UNMET)
        return Status.SUCCESS

    def _fail(self, cause: str, code: StepFailure) -> Status:
        assert self.ctx is not None
        self.feedback_message = cause
        self.ctx.last_failure = (self.step.gid, cause, code.value)
        out = _outcome(self.ctx, self.step)
        out.attempts += 1
        out.status = StepStatus.FAILURE
        out.cause = cause
        out.cause_code = code.value
        out.attempt_causes.append(f"{code.value}: {cause}")
        return Status.FAILURE


def _outcome(ctx: ExecutionContext, step: GlobalStep) -> StepOutcome:
    if step.gid not in ctx.outcomes:
        ctx.outcomes[step.gid] = StepOutcome(gid=step.gid, action=step.step.action.value,
                                             description=step.step.describe(), status=StepStatus.NOT_RUN)
    return ctx.outcomes[step.gid]


class RepairNode(_GeneratorBehaviour):
    """Explicit, optional plan repair: before the step, run a step for each missing precondition that some
    action's effect provides for the same part (localize, pick, align). Off by default; counted in the trace."""

    def __init__(self, step: GlobalStep, ctx: ExecutionContext | None) -> None:
        super().__init__(name=f"repair: missing preconditions of {step.step.describe()}", ctx=ctx)
        self.step = step

    def make(self) -> Generator[None, None, SkillResult]:
        """Run the repairs of :func:`run_repairs`."""
        assert self.ctx is not None
        return run_repairs(self.ctx, self.step.step)

    def on_result(self, result: SkillResult) -> None:
        """Record a failed repair as the step's failure."""
        assert self.ctx is not None
        if not result.ok:
            out = _outcome(self.ctx, self.step)
            out.status, out.cause, out.cause_code = StepStatus.FAILURE, result.cause, result.code
            out.attempt_causes.append(f"{result.code or 'repair'}: {result.cause}")
            self.ctx.last_failure = (self.step.gid, result.cause or "repair failed", result.code)


class SkillNode(_GeneratorBehaviour):
    """One plan step's registered skill, recording its outcome."""

    def __init__(self, step: GlobalStep, ctx: ExecutionContext | None) -> None:
        super().__init__(name=step.step.describe(), ctx=ctx)
        self.step = step

    def make(self) -> Generator[None, None, SkillResult]:
        """Run the step through :func:`run_step`."""
        assert self.ctx is not None
        out = _outcome(self.ctx, self.step)
        out.attempts += 1
        if out.sim_start_s is None:
            out.sim_start_s = self.ctx.clock()
        return run_step(self.ctx, self.step.step)

    def _finish(self, status: StepStatus, cause: str | None, code: str | None, detail: dict[str, float]) -> None:
        assert self.ctx is not None
        out = _outcome(self.ctx, self.step)
        out.status = status
        out.cause = cause
        out.cause_code = code
        out.detail = {k: float(v) for k, v in detail.items()}
        out.sim_duration_s = self.ctx.clock() - (out.sim_start_s or 0.0)
        if status is StepStatus.FAILURE:
            self.ctx.last_failure = (self.step.gid, cause or "failed", code)
            out.attempt_causes.append(f"{code or 'failed'}: {cause or 'failed'}")

    def on_result(self, result: SkillResult) -> None:
        """Record success or failure."""
        self._finish(StepStatus.SUCCESS if result.ok else StepStatus.FAILURE, result.cause,
                     None if result.ok else result.code, result.detail)

    def on_interrupted(self) -> None:
        """Record an interruption (F/T stop or timeout) as a failure of this step."""
        assert self.ctx is not None
        cause = self.ctx.skills.robot.overload or "interrupted (simulated-time timeout)"
        self._finish(StepStatus.FAILURE, cause, StepFailure.INTERRUPTED.value, {})
        self.ctx.sync_from_belief()


class ForceMonitor(py_trees.behaviour.Behaviour):
    """RUNNING while the F/T signal is within the safety thresholds; FAILURE once the runtime latched a stop."""

    def __init__(self, ctx: ExecutionContext | None) -> None:
        super().__init__(name="force monitor")
        self.ctx = ctx

    def update(self) -> Status:
        """Read the safety latch (set within the control cycle that saw the breach)."""
        assert self.ctx is not None
        overload = self.ctx.skills.robot.overload
        if overload:
            self.feedback_message = overload
            return Status.FAILURE
        return Status.RUNNING


class RecoveryNode(_GeneratorBehaviour):
    """Lift, retreat to the observation pose, reset the gripper."""

    def __init__(self, ctx: ExecutionContext | None) -> None:
        super().__init__(name="recovery: lift, retreat, reset gripper", ctx=ctx)

    def make(self) -> Generator[None, None, SkillResult]:
        """The recovery skill."""
        assert self.ctx is not None
        self.ctx.recoveries += 1
        return self._recover()

    def _recover(self) -> Generator[None, None, SkillResult]:
        assert self.ctx is not None
        result = yield from self.ctx.skills.recover()
        self.ctx.sync_from_belief()
        return result if not result.ok else success()


def compile_tree(plan: GlobalPlan, ctx: ExecutionContext | None = None,
                 max_reentries: int = MAX_REENTRIES, *, repair: bool | None = None) -> py_trees.behaviour.Behaviour:
    """The behaviour tree of ``plan`` (see the module docstring). ``ctx`` may be None to only render it.

    ``repair`` compiles the explicit :class:`RepairNode` into every attempt (default: the context's setting,
    off without a context).
    """
    clock = ctx.clock if ctx is not None else (lambda: 0.0)
    with_repair = repair if repair is not None else (ctx.repair if ctx is not None else False)
    recovery_s = RECOVERY.spec.timeout_s
    steps = []
    for gs in plan.steps:
        budget = step_timeout_s(gs.step.action)
        children: list[py_trees.behaviour.Behaviour] = [RepairNode(gs, ctx)] if with_repair else []
        children += [Preconditions(gs, ctx), SkillNode(gs, ctx)]
        attempt = py_trees.composites.Sequence("attempt", memory=True, children=children)
        guarded = py_trees.composites.Parallel(
            "force-guarded", policy=ParallelPolicy.SuccessOnSelected(children=[attempt]),
            children=[ForceMonitor(ctx), attempt],
        )
        timed = SimTimeout(f"timeout {budget:.0f} s sim", guarded, clock, budget)
        recover = py_trees.composites.Sequence(
            "recover", memory=True,
            children=[SimTimeout(f"timeout {recovery_s:.0f} s sim", RecoveryNode(ctx), clock, recovery_s),
                      py_trees.behaviours.Failure("re-enter")]
        )
        body = py_trees.composites.Selector(gs.gid, memory=True, children=[timed, recover])
        steps.append(py_trees.decorators.Retry(f"retry x{max_reentries + 1}", body, max_reentries + 1))
    return py_trees.composites.Sequence(f"execute {plan.scene_id}", memory=True, children=steps)


def render_text(root: py_trees.behaviour.Behaviour, *, status: bool = False) -> str:
    """The tree as indented unicode text."""
    return py_trees.display.unicode_tree(root, show_status=status)


def render_dot(root: py_trees.behaviour.Behaviour) -> str:
    """The tree in Graphviz dot syntax."""
    return str(py_trees.display.dot_tree(root).to_string())


def running_leaves(root: py_trees.behaviour.Behaviour) -> list[str]:
    """Names of the leaves currently RUNNING."""
    return [b.name for b in root.iterate() if not b.children and b.status == Status.RUNNING]
