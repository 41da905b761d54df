"""Skills against the simulator's true state: localize, pick, insert (spiral search), release, align."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import pytest

from pegboard.execution.cell import build_cell
from pegboard.execution.runtime import CellRuntime, drive
from pegboard.execution.skills import PREGRASP_MARGIN_M, SEATED_FRACTION, SERVO_TOLERANCE_M, Belief, Skills
from pegboard.execution.vision import WristCamera
from pegboard.model import RestRelation, Scene, Shape
from pegboard.scenes.catalogue import CATALOGUE

if TYPE_CHECKING:
    from conftest import SceneFactory


def _skills(scene: Scene) -> Skills:
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.3))
    return Skills(rt, WristCamera(cell), Belief(held=scene.held_part))


def test_localize_servos_onto_the_target(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg())
    result = drive(sk.runtime, sk.localize("hole_1"))
    assert result.ok, result.cause
    assert result.detail["error_mm"] < SERVO_TOLERANCE_M * 1000
    assert result.detail["true_error_mm"] < 0.5
    loc = sk.belief.localized["hole_1"]
    assert loc.top_z_m == pytest.approx(0.030, abs=0.001)


def test_pick_then_insert_seats_the_peg_in_the_true_state(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg())
    for gen in (sk.localize("hole_1"), sk.localize("peg_1"), sk.pick("peg_1")):
        result = drive(sk.runtime, gen)
        assert result.ok, result.cause
    assert sk.belief.held == "peg_1" and sk.runtime.object_detected()
    result = drive(sk.runtime, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert sk.true_insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION
    assert sk.belief.held is None and not sk.runtime.object_detected()
    # The fingers let go just clear of the peg, not at the full 85 mm stroke that would sweep the neighbours.
    width = sk.cell.parts["peg_1"].geometry.grasp_width_m
    assert sk.cell.finger_opening_m() < width + PREGRASP_MARGIN_M + 0.002


def test_a_held_part_is_localized_from_the_grasp_not_the_camera(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg())
    for gen in (sk.localize("peg_1"), sk.pick("peg_1")):
        assert drive(sk.runtime, gen).ok
    result = drive(sk.runtime, sk.localize("peg_1"))
    assert result.ok and result.detail == {"in_gripper": 1.0}
    loc, true = sk.belief.localized["peg_1"], sk.cell.part_pos("peg_1")
    assert np.hypot(loc.x_m - true[0], loc.y_m - true[1]) < 0.002


def test_spiral_search_finds_the_hole_after_a_3mm_localization_error(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg())
    for gen in (sk.localize("hole_1"), sk.localize("peg_1"), sk.pick("peg_1")):
        assert drive(sk.runtime, gen).ok
    sk.belief.localized["hole_1"].x_m += 0.003  # the detector was off by 3 mm
    result = drive(sk.runtime, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause
    assert result.detail["spiral_radius_mm"] > 2.0
    assert sk.true_insert_fraction("peg_1", "hole_1") >= SEATED_FRACTION


def test_gear_mounts_on_its_shaft(scenes: SceneFactory) -> None:
    sk = _skills(scenes.gear())
    for gen in (sk.localize("gear_1"), sk.pick("gear_1"), sk.localize("shaft_1")):
        assert drive(sk.runtime, gen).ok
    result = drive(sk.runtime, sk.insert("gear_1", "shaft_1"), timeout_s=80)
    assert result.ok, result.cause


def test_align_turns_by_the_minimal_symmetric_angle_then_inserts(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg(Shape.HEXAGON, hole_yaw=40.0))
    for gen in (sk.localize("peg_1"), sk.pick("peg_1"), sk.localize("hole_1")):
        assert drive(sk.runtime, gen).ok
    result = drive(sk.runtime, sk.align("hole_1"))
    assert result.ok, result.cause
    # 40 degrees on a hexagon is -20 degrees away from the nearest symmetric copy.
    assert result.detail["rotation_deg"] == pytest.approx(-20.0, abs=1.5)
    result = drive(sk.runtime, sk.insert("peg_1", "hole_1"), timeout_s=80)
    assert result.ok, result.cause


def test_release_places_the_part_upright_in_a_free_zone(scenes: SceneFactory) -> None:
    sk = _skills(scenes.peg())
    for gen in (sk.localize("peg_1"), sk.pick("peg_1")):
        assert drive(sk.runtime, gen).ok
    result = drive(sk.runtime, sk.release("peg_1"))
    assert result.ok, result.cause
    pos = sk.cell.part_pos("peg_1")
    for other in ("hole_1",):
        assert np.linalg.norm(pos[:2] - sk.cell.part_pos(other)[:2]) > 0.04
    assert sk.cell.part_tilt_deg("peg_1") < 5.0


def test_remove_relocalizes_the_target_it_uncovered(scenes: SceneFactory) -> None:
    # A gear resting over the edge of the hole (the generator's "occluding" relation) hides part of the hole, so
    # the hole's first pose estimate is off; after the gear is removed, the estimate must be measured again.
    hole_pose = next(p for p in scenes.peg().parts if p.id == "hole_1").pose
    hole = CATALOGUE["hole_circle_M"]
    gear = scenes.part("gear_9", "gear_spur_S", hole_pose.x_m + hole.footprint_mm / 2000 * 0.6, hole_pose.y_m,
                       rests_on="hole_1", rest_relation=RestRelation.OCCLUDING)
    gear = gear.model_copy(update={"pose": gear.pose.model_copy(update={"z_m": hole.height_mm / 1000})})
    sk = _skills(scenes.peg(extra=[gear]))
    assert drive(sk.runtime, sk.localize("hole_1")).ok
    sk.belief.localized["hole_1"].x_m -= 0.006  # make the occlusion bias explicit and large
    result = drive(sk.runtime, sk.remove("hole_1", "gear_9"), timeout_s=90)
    assert result.ok, result.cause
    assert result.detail["relocalized_shift_mm"] > 5.0
    loc, true = sk.belief.localized["hole_1"], sk.cell.part_pos("hole_1")
    assert np.hypot(loc.x_m - true[0], loc.y_m - true[1]) < 0.0005
    gear_pos = sk.cell.part_pos("gear_9")
    assert np.hypot(gear_pos[0] - true[0], gear_pos[1] - true[1]) > 0.04
