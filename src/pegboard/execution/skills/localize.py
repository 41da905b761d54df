"""localize(x): visual servoing on the detector's masks, associated by category and the expected pose.

The robot starts from where it believes the part is (the Observation instance's pose, or where it last saw
or put it), detects instance masks in the wrist frame, and takes the mask of the part's detector category
nearest the expected pose, provided the part is also the believed instance nearest that mask (mutual
nearest neighbours, so a same-category neighbour is not mistaken for it). It then servos until the mask's
centre is on the TCP axis, tracking the mask from frame to frame. A part the robot holds is localized from
proprioception instead (the TCP pose and the grasp): the wrist camera cannot centre on what sits between its
own fingers.
"""

from __future__ import annotations

import logging
import math
from enum import Enum

import numpy as np

from pegboard.execution.cell import OBSERVATION_TCP_M, SAFE_Z_M
from pegboard.execution.interface import MaskDetection
from pegboard.execution.skills.base import (
    BelievedPose,
    Localized,
    SkillGen,
    Skills,
    failure,
    register,
    success,
)
from pegboard.model import ActionName, PlanStep

logger = logging.getLogger(__name__)

SERVO_TOLERANCE_M = 0.0005
"""Visual servoing stops once the TCP axis is within this of the target's centre."""
SERVO_MAX_ITERS = 6
LOCALIZE_HEIGHT_M = 0.09
"""Height of the TCP above the target's top while servoing (the camera sees a ~14 cm wide field)."""
SEARCH_VIEWS_M = ((0.28, 0.0), (0.25, -0.22), (0.25, 0.22), (0.4, -0.15), (0.4, 0.15))
"""TCP positions (at the observation height) from which a part that is not where it was believed is searched."""
ASSOCIATION_GATE_M = 0.06
"""A mask farther than this (XY and top height) from the expected pose is not the target."""
SEARCH_GATE_M = 0.25
"""Gate while searching the workspace for a part that was not where it was believed (mutual nearest
neighbours keep it from taking a same-category neighbour)."""
TRACKING_GATE_M = 0.02
"""Between two servo frames the target's mask moves by less than this."""
LOCALIZE_TIMEOUT_S = 45.0


class LocalizeFailure(str, Enum):
    """Why localize failed."""

    UNKNOWN_PART = "unknown_part"
    NOT_VISIBLE = "not_visible"
    MOTION = "motion"


def _is_held_mask(sk: Skills, det: MaskDetection) -> bool:
    """A mask reaching above the held part's bottom face is the held part itself (proprioception)."""
    if sk.belief.held is None:
        return False
    held = sk.part(sk.belief.held)
    return float(det.centre[2]) > float(sk.robot.tcp_pos()[2]) - held.geometry.grasp_height_m


def _expected_top(sk: Skills, part_id: str, pose: BelievedPose) -> np.ndarray:
    return np.array([pose.x_m, pose.y_m, pose.z_m + sk.part(part_id).geometry.height_m])


def associate(sk: Skills, part_id: str, detections: list[MaskDetection], expected: np.ndarray, gate_m: float,
              *, mutual: bool) -> MaskDetection | None:
    """The mask of ``part_id``: its category, nearest ``expected`` (x, y, top) within ``gate_m``; with
    ``mutual``, only a mask whose nearest believed same-category instance is ``part_id`` itself."""
    me = sk.part(part_id)
    rivals = [(pid, _expected_top(sk, pid, b)) for pid, b in sk.belief.poses.items()
              if pid not in (part_id, sk.belief.held) and pid in sk.robot.perceived
              and sk.robot.perceived[pid].category is me.category]
    best: MaskDetection | None = None
    best_d = gate_m
    for det in detections:
        if det.category is not me.category or _is_held_mask(sk, det):
            continue
        c = det.centre
        d = float(np.linalg.norm(c - expected))
        if d >= best_d:
            continue
        if mutual and any(float(np.linalg.norm(c - where)) < d for _, where in rivals):
            continue
        best, best_d = det, d
    return best


@register(ActionName.LOCALIZE, timeout_s=LOCALIZE_TIMEOUT_S, causes=LocalizeFailure)
def localize_step(sk: Skills, step: PlanStep) -> SkillGen:
    """Localize the step's target by visual servoing (or from the grasp when held)."""
    return localize(sk, step.target)


def localize(sk: Skills, part_id: str) -> SkillGen:
    """Move above the believed pose, associate the part's mask, servo until it is centred (module docstring)."""
    if part_id not in sk.robot.perceived:
        return failure(LocalizeFailure.UNKNOWN_PART, f"localize: the observation has no part {part_id!r}")
    me = sk.part(part_id)
    robot = sk.robot
    if sk.belief.held == part_id:
        tcp = robot.tcp_pos()
        top = float(tcp[2]) - me.geometry.grasp_height_m + me.geometry.height_m
        yaw_deg = math.degrees(sk.current_yaw()) + sk.belief.held_offset_deg
        sk.belief.localized[part_id] = Localized(float(tcp[0]), float(tcp[1]), top, yaw_deg, robot.time)
        return success(in_gripper=1.0)
    prior = sk.belief.poses.get(part_id)
    if prior is None:
        return failure(LocalizeFailure.UNKNOWN_PART, f"localize: no believed pose of {part_id}")
    expected = _expected_top(sk, part_id, prior)
    yaw = sk.current_yaw()
    target = np.array([prior.x_m, prior.y_m, max(SAFE_Z_M, float(expected[2]) + LOCALIZE_HEIGHT_M)])
    cause = yield from sk.transit(target, yaw)
    if cause:
        return failure(LocalizeFailure.MOTION, cause)
    det = None
    err = math.inf
    tracked: MaskDetection | None = None
    for _ in range(SERVO_MAX_ITERS):
        if tracked is None:
            found = associate(sk, part_id, robot.detect(), expected, ASSOCIATION_GATE_M, mutual=True)
        else:
            found = associate(sk, part_id, robot.detect(), expected, TRACKING_GATE_M, mutual=False)
        if found is None:
            # Not where it was believed to be: scan the workspace from the high observation plane.
            origin = _expected_top(sk, part_id, prior)
            for vx, vy in SEARCH_VIEWS_M:
                cause = yield from sk.transit(np.array([vx, vy, OBSERVATION_TCP_M[2]]), yaw)
                if cause:
                    return failure(LocalizeFailure.MOTION, cause)
                found = associate(sk, part_id, robot.detect(), origin, SEARCH_GATE_M, mutual=True)
                if found is not None:
                    break
        if found is None:
            return failure(LocalizeFailure.NOT_VISIBLE, f"localize: {part_id} not visible from the wrist camera")
        tracked = found
        det = found.pose(me.shape)
        expected = np.array([det.x_m, det.y_m, det.top_z_m])
        tcp = robot.tcp_pos()
        err = math.hypot(det.x_m - tcp[0], det.y_m - tcp[1])
        if err < SERVO_TOLERANCE_M:
            break
        target = np.array([det.x_m, det.y_m, max(SAFE_Z_M, det.top_z_m + LOCALIZE_HEIGHT_M)])
        cause = yield from sk.move(target, yaw, speed=0.1)
        if cause:
            return failure(LocalizeFailure.MOTION, cause)
    assert det is not None
    sk.belief.localized[part_id] = Localized(det.x_m, det.y_m, det.top_z_m, det.yaw_deg, robot.time)
    sk.belief.poses[part_id] = BelievedPose(det.x_m, det.y_m, det.top_z_m - me.geometry.height_m, det.yaw_deg)
    return success(error_mm=err * 1000, mask_pixels=float(tracked.pixels if tracked else 0))
