"""The cell built from a Scene: geometry, arm kinematics, sensors, camera, build errors."""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import mujoco
import numpy as np
import pytest

from pegboard.execution.cell import OBSERVATION_TCP_M, CellBuildError, build_cell
from pegboard.execution.geometry import ROUND_RING_BOXES
from pegboard.execution.robot import TCP_OFFSET_M, UR3_A_M, UR3_ALPHA_RAD, UR3_D_M
from pegboard.execution.runtime import FT_FORCE_NOISE_N, CellRuntime, drive
from pegboard.execution.vision import WristCamera
from pegboard.model import Shape
from pegboard.scenes import load_suite

if TYPE_CHECKING:
    from conftest import SceneFactory


def _dh_frames(q: np.ndarray) -> list[np.ndarray]:
    t = np.eye(4)
    frames = []
    for i in range(6):
        ct, st = math.cos(q[i]), math.sin(q[i])
        ca, sa = math.cos(UR3_ALPHA_RAD[i]), math.sin(UR3_ALPHA_RAD[i])
        t = t @ np.array([[ct, -st * ca, st * sa, UR3_A_M[i] * ct],
                          [st, ct * ca, -ct * sa, UR3_A_M[i] * st],
                          [0, sa, ca, UR3_D_M[i]],
                          [0, 0, 0, 1]])
        frames.append(t)
    return frames


def test_arm_forward_kinematics_match_the_ur3_dh_table(scenes: SceneFactory) -> None:
    cell = build_cell(scenes.peg(), check_reach=False)
    rng = np.random.default_rng(0)
    for _ in range(5):
        q = rng.uniform(-3, 3, 6)
        cell.data.qpos[cell.arm_qpos] = q
        mujoco.mj_kinematics(cell.model, cell.data)
        frames = _dh_frames(q)
        t = frames[5]
        wrist3 = cell.data.xpos[cell.model.body("link6").id]
        np.testing.assert_allclose(wrist3, frames[4][:3, 3], atol=1e-9)
        flange = cell.data.xpos[cell.model.body("ft300").id]
        np.testing.assert_allclose(flange, t[:3, 3], atol=1e-9)
        tcp = cell.data.site_xpos[cell.tcp_site]
        np.testing.assert_allclose(tcp, t[:3, 3] + TCP_OFFSET_M * t[:3, 2], atol=1e-9)


def test_scene_parts_are_built_from_the_catalogue() -> None:
    scene = load_suite("bench100").scenes[0]
    cell = build_cell(scene)
    m = cell.model
    assert m.opt.timestep == pytest.approx(0.0005)
    assert m.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert m.opt.cone == mujoco.mjtCone.mjCONE_ELLIPTIC
    for part_ in scene.parts:
        if part_.kind.value == "gripper":
            continue
        h = cell.parts[part_.id]
        np.testing.assert_allclose(cell.data.xpos[h.body_id][:2], [part_.pose.x_m, part_.pose.y_m], atol=1e-9)
        assert h.movable == (part_.kind.value in ("peg", "gear") and part_.mounted_on is None)
        if part_.kind.value == "hole" and part_.shape is Shape.CIRCLE:
            rings = [g for g in h.geom_ids if "_ring" in m.geom(g).name]
            assert len(rings) >= ROUND_RING_BOXES
        if part_.kind.value == "hole" and part_.shape is Shape.SQUARE:
            assert len([g for g in h.geom_ids if "_ring" in m.geom(g).name]) == 4
    np.testing.assert_allclose(cell.tcp_pos(), OBSERVATION_TCP_M, atol=2e-4)


def test_held_part_starts_between_the_closed_fingers(scenes: SceneFactory) -> None:
    scene = scenes.peg(extra=[scenes.part("peg_9", "peg_square_S", 0.3, 0.0, in_gripper=True)])
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.5))
    assert rt.object_detected()
    held = cell.part_pos("peg_9")
    assert np.linalg.norm(held[:2] - cell.tcp_pos()[:2]) < 0.002
    assert cell.tcp_pos()[2] - held[2] > 0.02


def test_gripper_closing_on_nothing_reports_no_object(scenes: SceneFactory) -> None:
    rt = CellRuntime(build_cell(scenes.peg(), check_reach=False))
    rt.grip(close=True)
    drive(rt, rt.wait(0.6))
    assert not rt.object_detected()
    assert rt.cell.finger_opening_m() < 0.002


def test_ft_sensor_is_tared_noisy_and_reads_a_push(scenes: SceneFactory) -> None:
    cell = build_cell(scenes.peg(), check_reach=False)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.5))
    forces = np.array([s.force for s in rt.ft_log[-40:]])
    assert np.abs(forces.mean(axis=0)).max() < 0.3
    assert 0.5 * FT_FORCE_NOISE_N < forces[:, 2].std() < 2.5 * FT_FORCE_NOISE_N
    # Sampled at 100 Hz of simulated time.
    dt = np.diff([s.t for s in rt.ft_log[-40:]])
    np.testing.assert_allclose(dt, 0.01, atol=1e-6)
    # Press the closed fingers onto bare table with 10 N: the sensor reads +10 N (upward, on the tool).
    rt.grip(close=True)
    x, y = 0.2, -0.3
    drive(rt, rt.move(np.array([x, y, 0.02]), 0.0))
    drive(rt, rt.move(np.array([x, y, 0.0045]), 0.0, speed_m_s=0.01, settle=False))
    drive(rt, rt.wait(0.3))
    rt.controller.hold_current(cell.data)
    rt.controller.wrench_ff[2] = -10.0
    drive(rt, rt.wait(1.0))
    fz = np.mean([s.force[2] for s in rt.ft_log[-20:]])
    assert fz == pytest.approx(10.0, abs=1.5)


def test_wrist_camera_renders_rgb_depth_and_segmentation(scenes: SceneFactory) -> None:
    cell = build_cell(scenes.peg(), check_reach=False)
    cam = WristCamera(cell)
    try:
        rgb = cam.rgb()
        depth, bodies = cam.depth_and_segmentation()
    finally:
        cam.close()
    assert rgb.shape == (cam.height, cam.width, 3) and rgb.std() > 1
    assert depth.shape == bodies.shape == (cam.height, cam.width)
    assert 0.05 < float(np.median(depth)) < 1.0
    assert (bodies == 0).any()  # the table belongs to the world body
    assert (bodies == cell.parts["peg_1"].body_id).any()
    assert (bodies == cell.parts["hole_1"].body_id).any()


def test_overlapping_parts_are_rejected(scenes: SceneFactory) -> None:
    scene = scenes.peg(extra=[scenes.part("peg_9", "peg_square_S", 0.262, 0.101)])
    with pytest.raises(CellBuildError, match="overlap"):
        build_cell(scene)


def test_part_out_of_reach_is_rejected(scenes: SceneFactory) -> None:
    scene = scenes.peg(extra=[scenes.part("peg_9", "peg_square_S", 0.62, 0.0)])
    with pytest.raises(CellBuildError, match="reach"):
        build_cell(scene)


def test_unknown_catalogue_id_is_rejected(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    bad = scene.model_copy(update={"parts": [p.model_copy(update={"catalogue_id": "peg_triangle_M"})
                                             if p.id == "peg_1" else p for p in scene.parts]})
    with pytest.raises(CellBuildError, match="catalogue"):
        build_cell(bad)
