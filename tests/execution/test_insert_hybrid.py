"""Hybrid insertion: spiral search until capture, then an insertion actor, with the F/T hard interrupt armed."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pytest

from pegboard.execution.cell import build_cell
from pegboard.execution.executor import ExecuteOptions, believed_held, insertion_actor
from pegboard.execution.insertion.policy import PushStraightDown
from pegboard.execution.insertion.reward import RewardWeights
from pegboard.execution.insertion.spaces import hand_off_gap_m, unscale_wrench
from pegboard.execution.interface import RobotInterface
from pegboard.execution.oracle import SEATED_FRACTION, SimOracle
from pegboard.execution.runtime import CellRuntime, drive
from pegboard.execution.skills import Belief, Skills
from pegboard.execution.skills.base import HandOff
from pegboard.execution.skills.insert import (
    CAPTURE_CONFIRM_M,
    POLICY_MAX_STEPS,
    POLICY_SAMPLES_PER_STEP,
    POLICY_SEAT_TOLERANCE_M,
    InsertionMode,
)
from pegboard.execution.vision import WristCamera
from pegboard.model import Scene
from pegboard.perception import oracle_observation

if TYPE_CHECKING:
    from conftest import SceneFactory


@dataclass
class RecordingActor:
    """A test actor: a fixed action, and every observation it was shown."""

    action: np.ndarray
    name: str = "recording"
    seen: list[np.ndarray] = field(default_factory=list)

    def act(self, obs: np.ndarray) -> np.ndarray:
        self.seen.append(np.asarray(obs).copy())
        return self.action


def _held_peg(scene: Scene, actor: RecordingActor | PushStraightDown) -> tuple[Skills, CellRuntime, SimOracle]:
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.3))
    obs = oracle_observation(scene)
    robot = RobotInterface.for_cell(rt, WristCamera(cell), obs)
    sk = Skills(robot, Belief.from_observation(obs, believed_held(obs)), insertion_actor=actor)
    for gen in (sk.localize("hole_1"), sk.localize("peg_1"), sk.pick("peg_1")):
        result = drive(rt, gen, timeout_s=60)
        assert result.ok, result.cause
    return sk, rt, SimOracle(scene, cell)


def test_the_skill_decides_at_the_environments_rate_and_budget() -> None:
    from pegboard.execution.insertion.env import DEFAULT_MAX_STEPS, DEFAULT_SAMPLES_PER_STEP

    assert POLICY_SAMPLES_PER_STEP == DEFAULT_SAMPLES_PER_STEP and POLICY_MAX_STEPS == DEFAULT_MAX_STEPS
    assert POLICY_SEAT_TOLERANCE_M * 1000 == RewardWeights().seat_tolerance_mm


def test_hybrid_hands_over_after_a_spiral_capture_and_seats(scenes: SceneFactory) -> None:
    actor = RecordingActor(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    sk, rt, oracle = _held_peg(scenes.peg(), actor)
    sk.belief.localized["hole_1"].x_m += 0.003  # a 3 mm localization error: the spiral must capture first
    result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert result.detail["spiral_radius_mm"] > 2.0
    assert oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION
    # The actor decided from F/T alone: 12-D windows, and far fewer decisions than its budget.
    assert 1 <= len(actor.seen) < POLICY_MAX_STEPS and all(o.shape == (12,) for o in actor.seen)


def _first_decision_gap(scene: Scene, hand_off: HandOff) -> tuple[float, RecordingActor, Skills]:
    """Insert with a 3 mm localization error and a push-down actor handed the male at ``hand_off``; returns the
    male's bottom above the female's top (truth, m) when the actor is first asked, the actor and the skills."""
    actor = RecordingActor(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    sk, rt, oracle = _held_peg(scene, actor)
    sk.hand_off = hand_off
    sk.belief.localized["hole_1"].x_m += 0.003  # the spiral must capture first
    cell = rt.cell
    gaps: list[float] = []
    act = actor.act

    def record_gap(obs: np.ndarray) -> np.ndarray:
        if not gaps:
            top = float(cell.part_pos("hole_1")[2]) + cell.parts["hole_1"].geometry.height_m
            gaps.append(float(cell.part_pos("peg_1")[2]) - top)
        return act(obs)

    actor.act = record_gap  # type: ignore[method-assign]
    result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION
    return gaps[0], actor, sk


def test_the_lifted_hand_off_is_the_environments_free_tared_start(scenes: SceneFactory) -> None:
    # At the spiral's depth drop the male is pressed into the edge of the opening at the spiral's 10 N push. The
    # lifted hand-off gives the actor what every training episode starts from: the male hanging free just above
    # the female's top (the environment's hand-off gap), the sensor tared there.
    gap, actor, sk = _first_decision_gap(scenes.peg(), HandOff.LIFTED)
    assert 0.0 < gap <= hand_off_gap_m(sk.part("peg_1").footprint_radius_m) + 0.0005, gap
    first_force_n = unscale_wrench(actor.seen[0][:6])[:3]
    assert np.all(np.abs(first_force_n) < 1.0), first_force_n


def test_the_drop_and_confirmed_hand_offs_give_the_actor_a_male_in_the_opening(scenes: SceneFactory) -> None:
    # drop: at the depth drop, below the top by about the drop; confirmed: only once the male has sunk the
    # confirmation depth under the spiral's push.
    drop_gap, _, _ = _first_decision_gap(scenes.peg(), HandOff.DROP)
    confirmed_gap, _, _ = _first_decision_gap(scenes.peg(), HandOff.CONFIRMED)
    assert -CAPTURE_CONFIRM_M < drop_gap < 0.0, drop_gap
    assert confirmed_gap <= -CAPTURE_CONFIRM_M + 0.0005, confirmed_gap


def test_an_overload_interrupts_the_actor(scenes: SceneFactory) -> None:
    # A force breach while the actor is in control (injected by lowering the threshold under the contact force
    # at its first decision): the hard interrupt must stop the motion and the actor must not be asked again.
    actor = RecordingActor(np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0]))
    sk, rt, _ = _held_peg(scenes.peg(), actor)
    first_act = actor.act

    def breach(obs: np.ndarray) -> np.ndarray:
        if not actor.seen:
            rt.safety_force_n = 0.2
        return first_act(obs)

    actor.act = breach  # type: ignore[method-assign]
    result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert not result.ok and rt.overload is not None and result.code == "overload", result
    assert len(actor.seen) == 1


def test_a_policy_that_runs_out_of_decisions_short_of_the_seat_hands_back_to_the_push(scenes: SceneFactory) -> None:
    # An actor that holds the captured male where it is: it never seats it. After its budget the compliant push
    # seats the male (rather than the capture being judged false and the spiral resumed until it times out).
    actor = RecordingActor(np.zeros(7))
    sk, rt, oracle = _held_peg(scenes.peg(), actor)
    sk.belief.localized["hole_1"].x_m += 0.003
    result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert len(actor.seen) == POLICY_MAX_STEPS and result.detail["policy_fallback_pushes"] == 1.0
    assert oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION


def test_after_a_false_capture_under_the_policy_the_insert_runs_spiral_only(scenes: SceneFactory) -> None:
    # An actor that pushes the captured male sideways into the wall of the opening: the compliant push from
    # where it leaves it stalls short of the seat, a false capture. The policy is not asked again: the spiral
    # restarts, confirms its capture and the compliant push seats the male (asked again, this actor would jam
    # it at every capture until the insert runs out of time).
    actor = RecordingActor(np.array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]))
    sk, rt, oracle = _held_peg(scenes.peg(), actor)
    sk.belief.localized["hole_1"].x_m += 0.003
    result = drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=120)
    assert result.ok, result.cause
    assert result.detail["false_captures"] >= 1.0 and result.detail["policy_handbacks"] == 1.0
    assert len(actor.seen) == POLICY_MAX_STEPS
    assert oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION


def test_spiral_mode_needs_no_actor_and_hybrid_loads_the_policy_directory(tmp_path: Path) -> None:
    assert insertion_actor(ExecuteOptions()) is None
    with pytest.raises(FileNotFoundError, match="train insertion"):
        insertion_actor(ExecuteOptions(insertion=InsertionMode.HYBRID, policy_dir=tmp_path))


def test_execute_refuses_an_unknown_mode_and_a_missing_policy(tmp_path: Path, run_cli, scenes) -> None:  # type: ignore[no-untyped-def]
    from pegboard.io import write_model
    from pegboard.world import global_plan

    scene = scenes.peg()
    scene_file, plan_file = tmp_path / "scene.json", tmp_path / "plan.json"
    write_model(scene_file, scene)
    write_model(plan_file, global_plan(scene))
    code, output = run_cli(["execute", str(scene_file), str(plan_file), "--insertion", "wiggle"])
    assert code == 2 and "'wiggle' is not a valid InsertionMode" in output, output
    code, output = run_cli(["execute", str(scene_file), str(plan_file), "--insertion", "hybrid",
                            "--policy-dir", str(tmp_path / "none")])
    assert code == 2 and "no insertion policy here" in output and output.count("\n") <= 3, output
    code, output = run_cli(["execute", str(scene_file), str(plan_file), "--insertion", "hybrid",
                            "--hand-off", "midway"])
    assert code == 2 and "--hand-off midway" in output and "'midway' is not a valid HandOff" in output, output


def test_the_push_after_the_policy_points_the_tool_straight_down_again(scenes: SceneFactory,
                                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    # An actor that only tilts the tool: after its budget the compliant push takes over, and it must command the
    # tool straight down at the insertion yaw, not keep the policy's tilted orientation (a tilted push jams the
    # male against the wall of the opening).
    from scipy.spatial.transform import Rotation

    from pegboard.execution.robot import tool_down_quat
    from pegboard.execution.skills import insert as insert_module

    actor = RecordingActor(np.array([0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]))
    sk, rt, _ = _held_peg(scenes.peg(), actor)
    sk.belief.localized["hole_1"].x_m += 0.003
    commanded: list[tuple[np.ndarray, np.ndarray, float]] = []
    push = insert_module._push

    def recording_push(skills: Skills, bottom_target: float, yaw: float):  # type: ignore[no-untyped-def]
        tilted = np.array(rt.controller.target_quat)
        result = yield from push(skills, bottom_target, yaw)
        commanded.append((tilted, np.array(rt.controller.target_quat), yaw))
        return result

    monkeypatch.setattr(insert_module, "_push", recording_push)
    drive(rt, sk.insert("peg_1", "hole_1"), timeout_s=120)
    assert len(actor.seen) == POLICY_MAX_STEPS and commanded
    tilted, pushed, yaw = commanded[0]

    def angle_deg(a: np.ndarray, b: np.ndarray) -> float:
        ra, rb = (Rotation.from_quat([q[1], q[2], q[3], q[0]]) for q in (a, b))  # MuJoCo's w, x, y, z
        return float(np.degrees((ra.inv() * rb).magnitude()))

    assert angle_deg(tilted, tool_down_quat(yaw)) > 1.0  # the actor did tilt the commanded tool
    assert angle_deg(pushed, tool_down_quat(yaw)) < 1e-6
