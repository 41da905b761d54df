"""Skills through the sensing boundary: localize, pick, insert (spiral search), release, align, remove.

Each test drives the registered skills through a :class:`RobotInterface` on the oracle observation and then
checks the outcome against the simulator's truth with the :class:`SimOracle` (the skills never see it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
import pytest

from pegboard.execution.cell import SAFE_Z_M, Cell, build_cell
from pegboard.execution.executor import believed_held
from pegboard.execution.interface import RobotInterface
from pegboard.execution.oracle import SEATED_FRACTION, SimOracle
from pegboard.execution.runtime import CellRuntime, drive
from pegboard.execution.skills import PREGRASP_MARGIN_M, REGISTRY, SERVO_TOLERANCE_M, Belief, Skills
from pegboard.execution.vision import WristCamera
from pegboard.model import ActionName, RestRelation, Scene, Shape
from pegboard.perception import oracle_observation
from pegboard.scenes.catalogue import CATALOGUE

if TYPE_CHECKING:
    from conftest import SceneFactory


@dataclass
class Rig:
    """The skills and, beside them for the test's verdicts only, the runtime, cell and oracle."""

    sk: Skills
    rt: CellRuntime
    cell: Cell
    oracle: SimOracle
    hooked: list[float] = field(default_factory=list)
    """Tick times at which a test hook moved a part (see ``_teleport_once``)."""

    def run(self, gen, timeout_s: float = 60.0):  # type: ignore[no-untyped-def]
        return drive(self.rt, gen, timeout_s=timeout_s)


def _full_depth_m(r: Rig, female_id: str) -> float:
    g = r.sk.part(female_id).geometry
    return g.height_m - g.seat_m


def _rig(scene: Scene) -> Rig:
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.3))
    obs = oracle_observation(scene)
    robot = RobotInterface.for_cell(rt, WristCamera(cell), obs)
    return Rig(Skills(robot, Belief.from_observation(obs, believed_held(obs))), rt, cell, SimOracle(scene, cell))


def test_every_action_has_a_registered_skill_with_a_timeout_and_cause_enum() -> None:
    assert set(REGISTRY) == set(ActionName)
    for action, spec in REGISTRY.items():
        assert spec.action is action and spec.timeout_s > 0
        assert issubclass(spec.causes, str) and len(list(spec.causes)) >= 2


def test_localize_servos_onto_the_target(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg())
    result = r.run(r.sk.localize("hole_1"))
    assert result.ok, result.cause
    assert result.detail["error_mm"] < SERVO_TOLERANCE_M * 1000
    loc = r.sk.belief.localized["hole_1"]
    assert r.oracle.localization_error_mm("hole_1", loc.x_m, loc.y_m) < 0.5
    assert loc.top_z_m == pytest.approx(0.030, abs=0.001)


def test_pick_then_insert_seats_the_peg_in_the_true_state(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("hole_1"), r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        result = r.run(gen)
        assert result.ok, result.cause
    assert r.sk.belief.held == "peg_1" and r.rt.object_detected()
    result = r.run(r.sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert result.detail["sensed_fraction"] >= SEATED_FRACTION and result.detail["seen_fraction"] >= SEATED_FRACTION
    assert r.oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION
    assert r.sk.belief.held is None and not r.rt.object_detected()
    # The fingers let go just clear of the peg, not at the full 85 mm stroke that would sweep the neighbours.
    width = CATALOGUE["peg_circle_M"].nominal_mm / 1000
    assert r.cell.finger_opening_m() < width + PREGRASP_MARGIN_M + 0.002


def test_a_held_part_is_localized_from_the_grasp_not_the_camera(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        assert r.run(gen).ok
    result = r.run(r.sk.localize("peg_1"))
    assert result.ok and result.detail == {"in_gripper": 1.0}
    loc = r.sk.belief.localized["peg_1"]
    assert r.oracle.localization_error_mm("peg_1", loc.x_m, loc.y_m) < 2.0


def test_spiral_search_finds_the_hole_after_a_3mm_localization_error(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("hole_1"), r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        assert r.run(gen).ok
    r.sk.belief.localized["hole_1"].x_m += 0.003  # the detector was off by 3 mm
    result = r.run(r.sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert result.detail["spiral_radius_mm"] > 2.0
    assert r.oracle.insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION


def test_gear_mounts_on_its_shaft(scenes: SceneFactory) -> None:
    r = _rig(scenes.gear())
    for gen in (r.sk.localize("gear_1"), r.sk.pick("gear_1"), r.sk.localize("shaft_1")):
        assert r.run(gen).ok
    result = r.run(r.sk.insert("gear_1", "shaft_1"), timeout_s=80)
    assert result.ok, result.cause
    assert r.oracle.insert_fraction("gear_1", "shaft_1") >= SEATED_FRACTION


def test_align_turns_by_the_minimal_symmetric_angle_then_inserts(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg(Shape.HEXAGON, hole_yaw=40.0))
    for gen in (r.sk.localize("peg_1"), r.sk.pick("peg_1"), r.sk.localize("hole_1")):
        assert r.run(gen).ok
    result = r.run(r.sk.align("hole_1"))
    assert result.ok, result.cause
    # 40 degrees on a hexagon is -20 degrees away from the nearest symmetric copy.
    assert result.detail["rotation_deg"] == pytest.approx(-20.0, abs=1.5)
    result = r.run(r.sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause


def test_release_places_the_part_upright_in_a_free_zone(scenes: SceneFactory) -> None:
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        assert r.run(gen).ok
    result = r.run(r.sk.release("peg_1"))
    assert result.ok, result.cause
    peg, hole = r.oracle.pose("peg_1"), r.oracle.pose("hole_1")
    assert np.hypot(peg.x_m - hole.x_m, peg.y_m - hole.y_m) > 0.04
    assert peg.tilt_deg < 5.0
    believed = r.sk.belief.poses["peg_1"]
    assert np.hypot(believed.x_m - peg.x_m, believed.y_m - peg.y_m) < 0.005


def test_remove_relocalizes_the_target_it_uncovered(scenes: SceneFactory) -> None:
    # A gear resting over the edge of the hole (the generator's "occluding" relation) hides part of the hole, so
    # the hole's first pose estimate is off; after the gear is removed, the estimate must be measured again.
    hole_pose = next(p for p in scenes.peg().parts if p.id == "hole_1").pose
    hole = CATALOGUE["hole_circle_M"]
    gear = scenes.part("gear_9", "gear_spur_S", hole_pose.x_m + hole.footprint_mm / 2000 * 0.6, hole_pose.y_m,
                       rests_on="hole_1", rest_relation=RestRelation.OCCLUDING)
    gear = gear.model_copy(update={"pose": gear.pose.model_copy(update={"z_m": hole.height_mm / 1000})})
    r = _rig(scenes.peg(extra=[gear]))
    assert r.run(r.sk.localize("hole_1")).ok
    r.sk.belief.localized["hole_1"].x_m -= 0.006  # make the occlusion bias explicit and large
    result = r.run(r.sk.remove("hole_1", "gear_9"), timeout_s=90)
    assert result.ok, result.cause
    assert result.detail["relocalized_shift_mm"] > 5.0
    loc = r.sk.belief.localized["hole_1"]
    assert r.oracle.localization_error_mm("hole_1", loc.x_m, loc.y_m) < 0.5
    gear_now, hole_now = r.oracle.pose("gear_9"), r.oracle.pose("hole_1")
    assert np.hypot(gear_now.x_m - hole_now.x_m, gear_now.y_m - hole_now.y_m) > 0.04


def _teleport_once(r: Rig, gen, part_id: str, qpos: list[float], when):  # type: ignore[no-untyped-def]
    """Drive ``gen``; at the first tick where ``when()`` holds, put ``part_id`` at ``qpos`` (x, y, z, quaternion
    w, x, y, z) at rest in the simulator (a test hook the skills cannot see). Returns the skill's result; the
    hook's tick times go to ``r.hooked``."""
    try:
        while True:
            next(gen)
            if not r.hooked and when():
                h = r.cell.parts[part_id]
                assert h.qpos_adr is not None
                r.cell.data.qpos[h.qpos_adr:h.qpos_adr + 7] = qpos
                dof = r.cell.model.jnt_dofadr[r.cell.model.body_jntadr[h.body_id]]
                r.cell.data.qvel[dof:dof + 6] = 0.0
                r.hooked.append(r.cell.time)
            yield
    except StopIteration as stop:
        return stop.value


def test_a_peg_lying_across_the_hole_is_not_taken_for_a_seated_one(scenes: SceneFactory) -> None:
    # After the let-go the peg is laid on its side across the hole's top (a test hook in the simulator), a few
    # mm off the hole's centre, as trial_i_mixed01's peg ended under hybrid insertion. Its top is then about
    # where a seated peg's top would be; only its outline shows that it is lying there.
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("hole_1"), r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        assert r.run(gen).ok
    peg, hole = r.sk.part("peg_1").geometry, r.sk.part("hole_1").geometry
    hx, hy, hz = r.cell.part_pos("hole_1")
    # bottom face centre at the origin, axis along +y after a quarter turn about x: centre 4 mm off the hole's
    # centre; laid once the open fingers have retreated most of the way (they must not be hit), before the look
    lying = [hx, hy + 0.004 - peg.height_m / 2, hz + hole.height_m + peg.grasp_width_m / 2 + 0.0005,
             math.cos(math.pi / 4), -math.sin(math.pi / 4), 0.0, 0.0]
    result = r.run(_teleport_once(r, r.sk.insert("peg_1", "hole_1"), "peg_1", lying,
                                  lambda: r.sk.belief.held is None and r.sk.robot.tcp_pos()[2] > SAFE_Z_M - 0.03),
                   timeout_s=80)
    assert r.hooked
    assert r.oracle.insert_fraction("peg_1", "hole_1") == 0.0  # the truth: not in the hole
    assert not result.ok and result.code == "not_seated" and "lying" in (result.cause or ""), result.cause
    # the height alone would have passed it
    assert result.detail["seen_fraction"] >= SEATED_FRACTION
    assert result.detail["seen_spread_mm"] > 1000 * peg.grasp_width_m


def test_insert_is_judged_again_by_the_camera_after_the_let_go(scenes: SceneFactory) -> None:
    # The grasp says the peg went in; after the fingers open it is knocked onto the table (a test hook moves it
    # in the simulator). The wrist camera, looking from the retreat height, sees no peg in the hole.
    r = _rig(scenes.peg())
    for gen in (r.sk.localize("hole_1"), r.sk.localize("peg_1"), r.sk.pick("peg_1")):
        assert r.run(gen).ok
    result = r.run(_teleport_once(r, r.sk.insert("peg_1", "hole_1"), "peg_1", [0.2, -0.26, 0.0, 1.0, 0.0, 0.0, 0.0],
                                  lambda: r.sk.belief.held is None), timeout_s=80)
    assert r.hooked
    assert not result.ok and result.code == "not_seated" and "not seen in hole_1" in (result.cause or "")
    # the grasp had sensed the full depth: only the camera caught it
    assert result.detail["depth_reached_mm"] >= SEATED_FRACTION * 1000 * _full_depth_m(r, "hole_1")
