"""The motion layer between poses: arc travel about the arm's base axis keeps the UR3 on one joint branch.

Measured before the arc (trial_d_llm02): a straight safe-plane line from (140.6, -362.5) to (84.5, 189.9) mm passes
about 110 mm from the base axis, the wrist crosses the shoulder singularity and the Cartesian controller folds the
arm (shoulder -72 -> -176 deg); the next far move then stretches it into the elbow singularity (elbow 0 deg) and
it stops 26 mm short of its target.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pegboard.execution.cell import SAFE_Z_M, build_cell
from pegboard.execution.control import Segment, path_length
from pegboard.execution.executor import believed_held
from pegboard.execution.interface import RobotInterface
from pegboard.execution.runtime import CellRuntime, drive
from pegboard.execution.skills import Belief, Skills
from pegboard.execution.vision import WristCamera
from pegboard.perception import oracle_observation

if TYPE_CHECKING:
    from conftest import SceneFactory

FAR_POSES_M = ((0.1406, -0.3625), (0.0845, 0.1899), (0.330, -0.120))
"""The three safe-plane poses of the measured fold, in the order the trial visited them."""


def _closest_approach_m(seg: Segment, n: int = 400) -> float:
    axis = np.array(seg.axis_xy if seg.axis_xy is not None else (0.0, 0.0))
    return min(float(np.linalg.norm(seg.at(seg.t0 + seg.duration * k / n)[0][:2] - axis)) for k in range(n + 1))


def test_an_arc_segment_keeps_its_radius_between_its_ends_and_reaches_both() -> None:
    start, end = np.array([0.1406, -0.3625, SAFE_Z_M]), np.array([0.0845, 0.1899, SAFE_Z_M])
    arc = Segment(start, end, 0.0, math.pi / 2, 0.0, 2.0, (0.0, 0.0))
    line = Segment(start, end, 0.0, math.pi / 2, 0.0, 2.0)
    assert np.allclose(arc.at(0.0)[0], start) and np.allclose(arc.at(2.0)[0], end)
    assert arc.at(2.0)[1] == line.at(2.0)[1]
    r_min = min(float(np.linalg.norm(start[:2])), float(np.linalg.norm(end[:2])))
    assert _closest_approach_m(arc) >= r_min - 1e-9
    assert _closest_approach_m(line) < 0.12  # the straight line passes near the axis: why the arc exists
    assert all(abs(arc.at(t)[0][2] - SAFE_Z_M) < 1e-12 for t in np.linspace(0.0, 2.0, 9))
    assert path_length(start, end, (0.0, 0.0)) > path_length(start, end)


def test_transit_between_far_poses_keeps_the_arm_on_its_elbow_up_branch(scenes: SceneFactory) -> None:
    scene = scenes.peg()
    cell = build_cell(scene)
    rt = CellRuntime(cell)
    drive(rt, rt.wait(0.3))
    obs = oracle_observation(scene)
    sk = Skills(RobotInterface.for_cell(rt, WristCamera(cell), obs), Belief.from_observation(obs, believed_held(obs)))
    elbow = cell.arm_qpos[2]
    for x, y in FAR_POSES_M:
        target = np.array([x, y, SAFE_Z_M])
        cause = drive(rt, sk.transit(target, 0.0), timeout_s=30.0)
        assert cause is None, cause
        assert float(np.linalg.norm(cell.tcp_pos() - target)) < 0.002, (x, y, cell.tcp_pos())
        assert math.degrees(float(cell.data.qpos[elbow])) > 30.0, (x, y, np.degrees(cell.data.qpos[cell.arm_qpos]))
