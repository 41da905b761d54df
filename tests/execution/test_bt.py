"""The behaviour tree: compilation, action-table preconditions, simulated-time timeouts, recovery and faults."""

from __future__ import annotations

import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from pegboard.execution.bt import (
    ExecutionContext,
    SimTimeout,
    compile_tree,
    missing_preconditions,
    render_dot,
    render_text,
    repair_step,
)
from pegboard.execution.cell import Cell
from pegboard.execution.executor import ExecuteOptions, execute_plan
from pegboard.execution.runtime import SAFETY_FORCE_N
from pegboard.model import ActionName, PlanStep, Shape, SizeClass
from pegboard.perception import oracle_observation
from pegboard.world.actions import ACTION_TABLE
from pegboard.world.oracle import global_plan
from pegboard.world.perceived import perceived_kinds, perceived_state
from pegboard.world.tokens import tok

if TYPE_CHECKING:
    from conftest import SceneFactory


def _ctx(scene):  # type: ignore[no-untyped-def]
    # Symbolic checks need no simulator; the belief starts from the (oracle) observation.
    obs = oracle_observation(scene)
    return ExecutionContext(skills=None, symbolic=perceived_state(obs),  # type: ignore[arg-type]
                            kinds=perceived_kinds(obs))


def _run(scene, plan=None, options=None, frame_hook=None):  # type: ignore[no-untyped-def]
    return execute_plan(scene, oracle_observation(scene), plan or global_plan(scene), options or ExecuteOptions(),
                        frame_hook=frame_hook)


def test_tree_has_one_guarded_retrying_subtree_per_step(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    plan = global_plan(scene)
    root = compile_tree(plan)
    assert len(root.children) == len(plan.steps)
    text = render_text(root)
    for gs in plan.steps:
        assert gs.step.describe() in text and gs.gid in text
    assert "force monitor" in text and "recovery" in text and "timeout" in text
    assert "digraph" in render_dot(root)


def test_preconditions_come_from_the_action_table(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    ctx = _ctx(scene)
    insert = PlanStep(id="x", action=ActionName.INSERT, target="peg_1", params={"into": "hole_1"})
    missing = missing_preconditions(ctx, insert)
    assert set(missing) == {tok("holding", "peg_1"), tok("localized", "hole_1")}
    # Exactly the action table's templates, grounded.
    assert {t.key for t in missing} <= {tpl.key for tpl in ACTION_TABLE[ActionName.INSERT].pre}


def test_tree_has_no_repair_node_unless_asked(scenes: SceneFactory) -> None:
    plan = global_plan(scenes.peg())
    assert "repair" not in render_text(compile_tree(plan))
    assert "repair: missing preconditions" in render_text(compile_tree(plan, repair=True))


def test_repairs_are_found_from_action_effects(scenes: SceneFactory) -> None:
    ctx = _ctx(scenes.peg())
    fix = repair_step(tok("localized", "hole_1"), ctx)
    assert fix is not None and fix.action is ActionName.LOCALIZE and fix.target == "hole_1"
    fix = repair_step(tok("holding", "peg_1"), ctx)
    assert fix is not None and fix.action is ActionName.PICK
    assert repair_step(tok("aligned", "hole_1"), ctx) is not None  # align adds aligned(f) for its target
    assert repair_step(tok("fits", "peg_1", "hole_1"), ctx) is None


def test_sim_timeout_reads_the_simulated_clock_not_the_wall() -> None:
    now = [0.0]
    node = SimTimeout("t", py_trees.behaviours.Running("run"), lambda: now[0], duration_s=5.0)
    node.tick_once()
    assert node.status == Status.RUNNING
    now[0] = 4.9
    node.tick_once()
    assert node.status == Status.RUNNING
    now[0] = 5.1
    node.tick_once()
    assert node.status == Status.FAILURE


def test_oracle_plan_executes_to_an_assembled_state(scenes: SceneFactory) -> None:
    scene = scenes.peg(Shape.SQUARE)
    trace = _run(scene, None, ExecuteOptions(record_trace=True))
    assert trace.success, trace.cause
    assert all(s.status.value == "success" for s in trace.steps)
    assert trace.pairs[0].assembled
    assert "inserted(peg_1,hole_1)" in trace.final_state
    assert trace.real_time_factor > 0  # recorded (how fast the cell runs is a benchmark, not a test)
    assert trace.ticks and trace.ft
    assert len(trace.ft) == pytest.approx(trace.sim_time_s / 0.01, rel=0.05)


JAM_YAW_DEG = 1.9
"""Within the planner's 2 degree align tolerance (symbolically aligned), but a 22 mm square peg with 0.5 mm
clearance only passes below about 1.3 degrees, so it lands on the rim."""


@pytest.mark.slow
def test_gear_goes_onto_a_premounted_hub_gear(scenes: SceneFactory) -> None:
    scene = scenes.gear_on_gear()
    trace = _run(scene, None, ExecuteOptions())
    assert trace.success, trace.cause
    assert trace.pairs[0].seated_fraction > 0.9


def test_ft_overload_from_a_collision_stops_the_skill_and_recovers(scenes: SceneFactory) -> None:
    # A collision while the peg is carried to the hole: 120 N on the gripper for 20 ms, sensed through the
    # flange F/T sensor at the cell's real 60 N safety threshold. The skill must stop, recovery must run, and
    # the re-entered step must still assemble the pair.
    scene = scenes.peg()
    hole = next(p for p in scene.parts if p.id == "hole_1").pose
    hit: list[float] = []

    def collide(cell: Cell, t: float) -> None:
        tcp = cell.tcp_pos()
        carrying = cell.part_pos("peg_1")[2] > 0.05
        near_hole = math.hypot(tcp[0] - hole.x_m, tcp[1] - hole.y_m) < 0.03
        if not hit and carrying and near_hole:
            hit.append(t)
        active = bool(hit) and t - hit[0] < 0.02
        cell.data.xfrc_applied[cell.gripper_body, :3] = (120.0, 0.0, 0.0) if active else (0.0, 0.0, 0.0)

    trace = _run(scene, None, ExecuteOptions(), frame_hook=collide)
    assert hit
    assert trace.success, trace.cause
    assert trace.recoveries == 1 and trace.peak_force_n > SAFETY_FORCE_N
    interrupted = [s for s in trace.steps if s.attempts == 2]
    assert len(interrupted) == 1 and interrupted[0].status.value == "success"
    assert trace.pairs[0].assembled


def test_jam_under_a_lowered_threshold_latches_the_stop_and_gives_up(scenes: SceneFactory) -> None:
    # The latch path on a sustained contact (not a spike): the peg lands on the rim of a hole turned beyond
    # the clearance, and a threshold below the push force (10 N) stops every attempt. (It must stay above the
    # grasp's transient: the fingers closing on this peg read 8.2 N once.)
    scene = scenes.peg(Shape.SQUARE, SizeClass.L, hole_yaw=JAM_YAW_DEG)
    trace = _run(scene, None, ExecuteOptions(safety_force_n=9.0, max_reentries=1))
    assert not trace.success
    insert = next(s for s in trace.steps if s.action == "insert")
    assert insert.status.value == "failure" and "F/T limit" in (insert.cause or "")
    assert insert.attempts == 2  # first try plus one re-entry after recovery
    assert trace.recoveries == 2
    assert trace.failed_step == insert.gid
    assert not trace.pairs[0].assembled


def test_knocked_out_part_is_caught_by_the_drop_guard_localized_again_and_repicked(scenes: SceneFactory) -> None:
    # After the drop the believed state has lost localized(peg_1). pick itself looks for it with the camera,
    # searching from where it was lost, and grasps again as another local attempt: no recovery and no repair
    # node (which is off) are needed.
    scene = scenes.peg()
    knocked = []

    def knock(cell: Cell, t: float) -> None:
        # Once the peg is carried high, knock it out of the fingers onto a free spot of the table.
        h = cell.parts["peg_1"]
        if not knocked and cell.part_pos("peg_1")[2] > 0.1:
            adr = h.qpos_adr
            assert adr is not None
            cell.data.qpos[adr:adr + 3] = [0.2, -0.26, 0.0]
            cell.data.qpos[adr + 3:adr + 7] = [1.0, 0.0, 0.0, 0.0]
            dof = cell.model.jnt_dofadr[cell.model.body_jntadr[h.body_id]]
            cell.data.qvel[dof:dof + 6] = 0.0
            knocked.append(t)

    trace = _run(scene, None, ExecuteOptions(), frame_hook=knock)
    assert knocked
    assert trace.success, trace.cause
    assert trace.recoveries == 0 and trace.repairs == 0
    pick = next(s for s in trace.steps if s.action == "pick")
    assert pick.status.value == "success" and pick.detail.get("attempts", 1.0) >= 2


def test_instability_ends_the_trial_as_a_recorded_failure(scenes: SceneFactory, tmp_path: Path,
                                                         monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its instability warning to ./MUJOCO_LOG.TXT

    def blow_up(cell: Cell, t: float) -> None:
        if t > 1.0:
            cell.data.qvel[0] = np.nan

    scene = scenes.peg()
    trace = _run(scene, None, ExecuteOptions(), frame_hook=blow_up)
    assert not trace.success
    assert "instability" in (trace.cause or "")
    assert trace.sim_time_s < 2.0


@pytest.mark.slow
def test_a_jam_aborts_cleanly_after_the_spiral_is_exhausted(scenes: SceneFactory) -> None:
    # The scene (and so the plan) says the square hole is aligned; the real fixture is turned 25 degrees, far
    # beyond what wrist compliance can absorb, so the peg jams on the rim wherever the spiral goes.
    scene = scenes.peg(Shape.SQUARE, SizeClass.L)
    turned = []

    def turn_hole(cell: Cell, t: float) -> None:
        if not turned:
            bid = cell.parts["hole_1"].body_id
            cell.model.body_quat[bid] = [math.cos(math.radians(12.5)), 0.0, 0.0, math.sin(math.radians(12.5))]
            turned.append(t)

    trace = _run(scene, None, ExecuteOptions(max_reentries=0), frame_hook=turn_hole)
    assert not trace.success
    insert = next(s for s in trace.steps if s.action == "insert")
    assert "spiral search found no opening" in (insert.cause or "")
    assert insert.detail["spiral_radius_mm"] >= 9.9
    assert trace.peak_force_n < 60.0
    assert not trace.pairs[0].assembled
