"""Run one trial: validate the inputs, build the cell, tick the compiled tree on simulated time, judge the result.

:func:`execute_plan` is stage X as a plain function ``(Scene, Observation, GlobalPlan) -> ExecutionTrace``.
The scene only builds the simulated cell and its :class:`~pegboard.execution.oracle.SimOracle`; the robot side
(the behaviour tree and its skills) gets the Observation, the plan and a
:class:`~pegboard.execution.interface.RobotInterface`, never the scene. Plan ids are Observation instance ids,
which need not equal the scene's part ids. The verdict is the oracle's, on the scene's goal pairs (any
female identical to the goal female counts).

Bad input (a plan naming instances the Observation lacks or binding them to the wrong roles, an Observation
of another scene, a scene the cell cannot build) raises :class:`pegboard.io.InputError` before any simulation.
A simulation instability ends the trial as a recorded failure, never as an exception out of this function.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import py_trees
from py_trees.common import Status

from pegboard.execution.bt import MAX_REENTRIES, ExecutionContext, compile_tree, render_text, running_leaves
from pegboard.execution.cell import Cell, CellBuildError, build_cell
from pegboard.execution.insertion.policy import InsertionActor
from pegboard.execution.interface import RobotInterface
from pegboard.execution.oracle import SimOracle
from pegboard.execution.runtime import TICK_S, CellRuntime, SimulationError
from pegboard.execution.skills import Belief, Skills
from pegboard.execution.skills.base import HandOff
from pegboard.execution.skills.insert import InsertionMode
from pegboard.execution.vision import WristCamera
from pegboard.io import InputError
from pegboard.model import Category, GlobalPlan, Observation, Scene
from pegboard.model.trace import ExecutionTrace, FTRecord, StepOutcome, StepStatus, TickRecord
from pegboard.world.actions import ACTION_TABLE, RoleSource
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.tokens import tok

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
    repair: bool = False
    """Compile the explicit repair node (missing localize/pick/align steps inserted and counted). Off: a step
    whose preconditions fail on the believed state fails."""
    insertion: InsertionMode = InsertionMode.SPIRAL
    """What inserts once the opening is captured: the compliant push, or the shipped insertion policy."""
    policy_dir: Path | None = None
    """With hybrid insertion: the policy directory (default: the shipped policy)."""
    hand_off: HandOff = HandOff.DROP
    """With hybrid insertion: where insert hands the male to the policy."""


FrameHook = Callable[[Cell, float], None]
"""Called once per tick with the cell and simulated time (video recording)."""


def validate_plan(observation: Observation, plan: GlobalPlan) -> None:
    """Raise :class:`InputError` if the plan names instances the Observation lacks or gives a role an instance
    of the wrong perceived kind."""
    kinds = perceived_kinds(observation)
    if plan.scene_id != observation.scene_id:
        raise InputError(f"plan is for scene {plan.scene_id!r}, the observation of {observation.scene_id!r}")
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
                                 f"the observation of {observation.scene_id} has no instance {value!r}")
            if kinds[value] not in role.kinds:
                raise InputError(f"plan.steps[{i}] ({gs.gid}) {step.describe()}: {value!r} is perceived as a "
                                 f"{kinds[value].value}, role {role.name} needs "
                                 f"{'/'.join(sorted(k.value for k in role.kinds))}")


def build_checked(scene: Scene) -> Cell:
    """Build the cell, turning a build failure into an :class:`InputError`."""
    try:
        return build_cell(scene)
    except CellBuildError as err:
        raise InputError(f"scene {scene.id}: {err}") from None


def believed_held(observation: Observation) -> str | None:
    """The instance perception saw in the gripper (the believed state's ``holding`` token), if any."""
    state = perceived_state(observation)
    for inst in observation.instances:
        if inst.category is not Category.GRIPPER and tok("holding", inst.id) in state:
            return inst.id
    return None


def insertion_actor(options: ExecuteOptions) -> InsertionActor | None:
    """The actor hybrid insertion hands over to (the policy at ``options.policy_dir``, default the shipped
    one); None for spiral-only."""
    if InsertionMode(options.insertion) is InsertionMode.SPIRAL:
        return None
    from pegboard.execution.insertion.policy import InsertionPolicy

    return InsertionPolicy.load(options.policy_dir)


def execute_plan(scene: Scene, observation: Observation, plan: GlobalPlan,
                 options: ExecuteOptions = ExecuteOptions(), frame_hook: FrameHook | None = None,
                 actor: InsertionActor | None = None) -> ExecutionTrace:
    """Execute ``plan`` (made from ``observation``) in a cell built from ``scene``; see the module docstring.

    ``actor`` overrides the insertion actor ``options`` name (benchmarks compare actors on one cell)."""
    if observation.scene_id != scene.id:
        raise InputError(f"observation is of scene {observation.scene_id!r}, not {scene.id!r}")
    validate_plan(observation, plan)
    cell = build_checked(scene)
    oracle = SimOracle(scene, cell)
    wall0 = time.perf_counter()
    runtime = CellRuntime(cell, seed=options.seed)
    if options.safety_force_n is not None:
        runtime.safety_force_n = options.safety_force_n
    camera = WristCamera(cell)
    robot = RobotInterface.for_cell(runtime, camera, observation, plan)
    skills = Skills(robot, Belief.from_observation(observation, believed_held(observation)),
                    insertion_actor=actor if actor is not None else insertion_actor(options),
                    hand_off=options.hand_off)
    ctx = ExecutionContext.from_observation(observation, skills, repair=options.repair)
    reentries = MAX_REENTRIES if options.max_reentries is None else options.max_reentries
    root = compile_tree(plan, ctx, reentries)
    tree_text = render_text(root)
    ticks: list[TickRecord] = []
    cause: str | None = None
    try:
        runtime.advance(SETTLE_S)
        runtime.tare()
        oracle.record_initial()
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
    pairs = oracle.pair_verdicts()
    failed_step = None
    if cause is None and root.status == Status.FAILURE and ctx.last_failure is not None:
        failed_step, cause, _ = ctx.last_failure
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
        repairs=ctx.repairs,
        observation_backend=observation.backend,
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

