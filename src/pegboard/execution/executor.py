"""Run one trial: validate the inputs, build the cell, tick the compiled tree on simulated time, judge the result.

:func:`execute_plan` is stage X as a plain function ``(Scene, GlobalPlan) -> ExecutionTrace``. Bad input (a
plan naming parts the scene lacks or binding them to the wrong roles, a scene the cell cannot build) raises
:class:`pegboard.io.InputError` before any simulation. A simulation instability ends the trial as a recorded
failure, never as an exception out of this function.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import py_trees
from py_trees.common import Status

from pegboard.execution.bt import ExecutionContext, compile_tree, render_text, running_leaves
from pegboard.execution.cell import Cell, CellBuildError, build_cell
from pegboard.execution.runtime import TICK_S, CellRuntime, SimulationError
from pegboard.execution.skills import SEATED_FRACTION, Belief, Skills
from pegboard.execution.vision import WristCamera
from pegboard.io import InputError
from pegboard.model import GlobalPlan, Scene
from pegboard.model.trace import ExecutionTrace, FTRecord, PairVerdict, StepOutcome, StepStatus, TickRecord
from pegboard.world.actions import ACTION_TABLE, RoleSource

logger = logging.getLogger(__name__)

SETTLE_S = 0.3
"""Simulated time the scene settles under gravity before the first tick."""
DEFAULT_MAX_SIM_S = 900.0


@dataclass(frozen=True)
class ExecuteOptions:
    """Knobs of one trial."""

    seed: int = 0
    record_trace: bool = False
    """Keep the tick-by-tick trace and the F/T stream in the result."""
    max_sim_s: float = DEFAULT_MAX_SIM_S
    safety_force_n: float | None = None
    """Override of the F/T safety threshold (fault-injection tests)."""
    max_reentries: int | None = None


FrameHook = Callable[[Cell, float], None]
"""Called once per tick with the cell and simulated time (video recording)."""


def validate_plan(scene: Scene, plan: GlobalPlan) -> None:
    """Raise :class:`InputError` if the plan names parts the scene lacks or gives a role the wrong kind of part."""
    kinds = {p.id: p.kind for p in scene.parts}
    if plan.scene_id != scene.id:
        raise InputError(f"plan is for scene {plan.scene_id!r}, not {scene.id!r}")
    for i, gs in enumerate(plan.steps):
        step = gs.step
        schema = ACTION_TABLE[step.action]
        for role in schema.roles:
            if role.source is RoleSource.TARGET:
                value: object = step.target
            elif role.source is RoleSource.PARAM:
                value = step.params.get(role.param or role.name)
                if value is None:
                    raise InputError(f"plan.steps[{i}] ({gs.gid}) {step.describe()}: missing param {role.param!r}")
            else:
                continue
            if not isinstance(value, str) or value not in kinds:
                raise InputError(f"plan.steps[{i}] ({gs.gid}) {step.describe()}: "
                                 f"scene {scene.id} has no part {value!r}")
            if kinds[value] not in role.kinds:
                raise InputError(f"plan.steps[{i}] ({gs.gid}) {step.describe()}: {value!r} is a {kinds[value].value}, "
                                 f"role {role.name} needs {'/'.join(sorted(k.value for k in role.kinds))}")


def build_checked(scene: Scene) -> Cell:
    """Build the cell, turning a build failure into an :class:`InputError`."""
    try:
        return build_cell(scene)
    except CellBuildError as err:
        raise InputError(f"scene {scene.id}: {err}") from None


def pair_verdicts(skills: Skills, scene: Scene) -> list[PairVerdict]:
    """True-state verdict of every goal pair."""
    out = []
    for pair in scene.goal_pairs:
        frac = skills.true_insert_fraction(pair.male, pair.female)
        out.append(PairVerdict(pair_id=pair.id, male=pair.male, female=pair.female,
                               assembled=frac >= SEATED_FRACTION, seated_fraction=round(frac, 4)))
    return out


def execute_plan(scene: Scene, plan: GlobalPlan, options: ExecuteOptions = ExecuteOptions(),
                 frame_hook: FrameHook | None = None) -> ExecutionTrace:
    """Execute ``plan`` in a cell built from ``scene`` and return the trace (see module docstring)."""
    validate_plan(scene, plan)
    cell = build_checked(scene)
    wall0 = time.perf_counter()
    runtime = CellRuntime(cell, seed=options.seed)
    if options.safety_force_n is not None:
        runtime.safety_force_n = options.safety_force_n
    camera = WristCamera(cell)
    belief = Belief(held=scene.held_part)
    skills = Skills(runtime, camera, belief)
    ctx = ExecutionContext.create(scene, skills)
    kw = {} if options.max_reentries is None else {"max_reentries": options.max_reentries}
    root = compile_tree(plan, ctx, **kw)
    tree_text = render_text(root)
    ticks: list[TickRecord] = []
    cause: str | None = None
    try:
        runtime.advance(SETTLE_S)
        runtime.tare()
        root.setup_with_descendants()
        while True:
            root.tick_once()
            if options.record_trace:
                ticks.append(TickRecord(t_s=round(cell.time, 4), status=root.status.value,
                                        running=running_leaves(root)))
            if root.status in (Status.SUCCESS, Status.FAILURE):
                break
            runtime.advance(TICK_S)
            if frame_hook is not None:
                frame_hook(cell, cell.time)
            if cell.time > options.max_sim_s:
                cause = f"trial exceeded {options.max_sim_s:.0f} s of simulated time"
                root.stop(Status.INVALID)
                break
    except SimulationError as err:
        cause = f"simulation instability: {err}"
        root.stop(Status.INVALID)
    finally:
        camera.close()
    wall = time.perf_counter() - wall0
    finite = cell.finite()
    pairs = pair_verdicts(skills, scene) if finite else [
        PairVerdict(pair_id=p.id, male=p.male, female=p.female, assembled=False, seated_fraction=0.0)
        for p in scene.goal_pairs
    ]
    failed_step = None
    if cause is None and root.status == Status.FAILURE and ctx.last_failure is not None:
        failed_step, cause = ctx.last_failure
    elif cause is None and not all(p.assembled for p in pairs):
        cause = "tree succeeded but not every goal pair is assembled in the true state: " + ", ".join(
            p.pair_id for p in pairs if not p.assembled)
    outcomes = [ctx.outcomes.get(gs.gid) or StepOutcome(gid=gs.gid, action=gs.step.action.value,
                                                         description=gs.step.describe(), status=StepStatus.NOT_RUN)
                for gs in plan.steps]
    success = root.status == Status.SUCCESS and all(p.assembled for p in pairs) and cause is None
    ft = ([FTRecord(t_s=round(s.t, 4), force=_r3(s.force), torque=_r3(s.torque)) for s in runtime.ft_log]
          if options.record_trace else [])
    sim = cell.time
    return ExecutionTrace(
        scene_id=scene.id,
        planner=plan.planner,
        success=success,
        cause=None if success else cause,
        failed_step=None if success else failed_step,
        steps=outcomes,
        pairs=pairs,
        recoveries=ctx.recoveries,
        sim_time_s=round(sim, 3),
        wall_time_s=round(wall, 3),
        real_time_factor=round(sim / wall, 3) if wall > 0 else 0.0,
        peak_force_n=round(runtime.peak_force_n, 2) if math.isfinite(runtime.peak_force_n) else -1.0,
        final_state=sorted(str(t) for t in ctx.symbolic),
        tree=tree_text,
        ticks=ticks,
        ft=ft,
    )


def _r3(v: tuple[float, float, float]) -> tuple[float, float, float]:
    return (round(v[0], 3), round(v[1], 3), round(v[2], 3))


def tree_for(plan: GlobalPlan) -> py_trees.behaviour.Behaviour:
    """The compiled tree of a plan without an execution context (for rendering)."""
    return compile_tree(plan, None)

